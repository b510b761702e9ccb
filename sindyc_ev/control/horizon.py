"""The EV's low-level problem data: the MPC settings, and the plan and road windows of each step.

At time index k the low-level problem looks H steps ahead: it tracks the high-level
plan's speed on stages k+1 … k+H, keeps the speed inside the *current road's* band
there, and aims (softly) at the plan's distance at stage k+H. Past the end of the
trip the windows repeat the last sample and the distance window applies at the stage
where the trip ends (``distance_stage``), not at the end of the horizon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sindyc_ev.errors import ParameterError

__all__ = ["MPCSettings", "HorizonData", "horizon_data", "HorizonWindows", "margin", "QP_SOLVERS", "NMPC_SOLVERS",
           "LTV_AUTO_DAQP_MAX_HORIZON"]

#: QP back ends of the LTV-QP controllers (``MPCSettings.qp_solver``).
QP_SOLVERS = ("osqp", "daqp", "auto")
#: ``MPCSettings(qp_solver="auto")``: the LTV-QP uses DAQP up to this horizon and OSQP beyond. DAQP
#: refactorises its working set at every step (the rows change with the linearisation), O(n_active² ·
#: n_inputs); on the EV's FTP-75 QP (about 130 rows active at H = 80) both back ends take the same
#: time at H = 60 and OSQP is the faster at H = 80 (benchmarks/bench_qp.py, docs/control.md).
LTV_AUTO_DAQP_MAX_HORIZON = 50

#: NLP solvers of the NMPC (the same stage-wise NLP): FATROP exploits its optimal-control
#: structure, IPOPT is the general-purpose reference, "auto" is FATROP with IPOPT on the steps
#: FATROP fails.
NMPC_SOLVERS = ("ipopt", "fatrop", "auto")


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the receding-horizon controllers.

    Parameters
    ----------
    horizon_steps : int, default=20
        Prediction horizon H, in controller steps (the thesis's 20 s).
    dt_s : float, default=1.0
        Controller step; the control is held for it.
    track_weight_wh_per_mps2 : float, default=0.5
        Weight of the squared speed error to the high-level plan, per stage, in
        Wh per (m/s)² (the thesis listing's ``const_4`` term).
    energy_weight : float, default=1.0
        Weight of the battery energy predicted over the horizon, per Wh
        (the listing's SOC and F_acc·v terms, counted in the model's own terms).
    force_regularisation_wh_per_kn2s : float, default=1e-3
        Weight of Σ Δt (F_acc² + F_brake²), forces in kN.
    cooling_regularisation_wh_per_kw2s : float, default=1e-3
        Weight of Σ Δt P_cool², in kW.
    distance_tolerance_m : float, default=1.0
        Horizon-end distance window ±ε_s around the plan's distance: half the
        task's ±2 m, a margin for the prediction model's error (the energy cost
        pushes the vehicle to the window's near edge).
    distance_slack_weight_per_m : float, default=10.0
        Linear (exact-penalty) weight of the distance slack, in Wh per m (driving a
        metre costs about 0.1 Wh). It is 10× below ``band_slack_weight_per_mps``: when
        the road is too slow to reach the plan's distance, the vehicle arrives later
        rather than leaving the band.
    band_slack_weight_per_mps : float, default=100.0
        Linear (exact-penalty) weight of the speed-band slack, in Wh per m/s per
        stage, so that the problem is always feasible and the slack is zero
        whenever the hard band is feasible. Larger values change nothing on the
        plant (measured) but slow OSQP down (×2 iterations at 1000).
    soc_slack_weight_wh_per_pct : float, default=1e4
        Exact-penalty weight of the soft SOC limits (SOC ≥ min_soc_pct), in Wh per
        percentage point per stage: above the value of a percentage point of charge
        (about 820 Wh for the thesis's battery), so the limit holds whenever it can.
    temp_slack_weight_wh_per_c : float, default=1e4
        Exact-penalty weight of the soft temperature limits, in Wh per °C per stage
        (cooling a degree costs about 180 Wh of electrical energy).
    complementarity_penalty_wh_per_kn2 : float, default=10.0
        NMPC: weight of Σ F_acc·F_brake (kN²), the penalty form of "never accelerate
        and brake at once" (braking is free at rest in the smooth model, so without
        it the optimiser may hold the brake while launching). The QP controllers
        cannot carry this non-convex term; they apply the net force instead (see
        :func:`sindyc_ev.control.qp_mpc.net_force`).
    max_force_n : float, default=15000.0
    max_cooling_w : float, default=1000.0
    min_soc_pct : float, default=30.0
    min_temp_c, max_temp_c : float, default=10.0, 40.0
    max_speed_mps : float, default=50.0
    band_margin_mps, soc_margin_pct, temp_margin_c : tuple of float, default=()
        Constraint tightening per stage 1 … H (empty: none): the speed band shrinks by
        ``band_margin_mps[k]`` on both sides, SOC ≥ min + ``soc_margin_pct[k]`` and
        min + margin ≤ T ≤ max − margin. Tube-style robustness: the margins bound the
        prediction error accumulated over k steps (see :mod:`sindyc_ev.ev.robust`).
    max_iter : int, default=100
        Iteration limit of the solver (IPOPT; OSQP ×40; DAQP ×10).
    tol : float, default=1e-6
        Solver tolerance: IPOPT's ``tol``; OSQP's ``eps_abs`` = ``eps_rel`` = 100 × ``tol``
        (its residuals are of the scaled QP, see :mod:`~sindyc_ev.control.qp_mpc`). DAQP, an
        active-set method, solves its QP exactly and keeps its own tolerances.
    qp_solver : {"osqp", "daqp", "auto"}, default="osqp"
        QP back end of the LTV-QP controllers (``ltv``, ``ltv-robust``): OSQP on the sparse QP,
        DAQP on the QP condensed onto the inputs at every step, or ``auto``: DAQP up to 50
        stages (``LTV_AUTO_DAQP_MAX_HORIZON``), OSQP beyond (the faster one at that horizon, as
        measured by ``benchmarks/bench_qp.py``). The LTI controllers
        name their solver (``qp``, ``qp-osqp``, ``qp-daqp``) and ignore it.
    jit : bool, default=False
        LTV-QP: compile the per-step linearisation of the prediction model to machine code at
        setup, with CasADi's JIT and the system's C compiler (about 0.5 s per controller; the
        same numbers, the linearisation about 8× faster). Off by default: it needs a compiler at
        run time.
    solver : {"auto", "ipopt", "fatrop"}, default="auto"
        NLP solver of the NMPC. FATROP and IPOPT solve the same stage-wise NLP and reach the
        same optimum where both converge (tested); FATROP takes a third to a half of IPOPT's
        time but stops at tiny steps on some degenerate stand-still problems from a poor first
        guess. ``auto`` solves every step with FATROP and a step FATROP fails once more with
        IPOPT (``info["solver"]`` says which, ``NMPC.ipopt_fallback_steps`` counts them); a cost
        FATROP cannot take (coupling two stages) gets IPOPT for every step. ``ipopt`` is the
        reference (docs/control.md). The QP controllers ignore it.
    """

    horizon_steps: int = 20
    dt_s: float = 1.0
    track_weight_wh_per_mps2: float = 0.5
    energy_weight: float = 1.0
    force_regularisation_wh_per_kn2s: float = 1e-3
    cooling_regularisation_wh_per_kw2s: float = 1e-3
    distance_tolerance_m: float = 1.0
    distance_slack_weight_per_m: float = 10.0
    band_slack_weight_per_mps: float = 100.0
    soc_slack_weight_wh_per_pct: float = 1e4
    temp_slack_weight_wh_per_c: float = 1e4
    complementarity_penalty_wh_per_kn2: float = 10.0
    max_force_n: float = 15000.0
    max_cooling_w: float = 1000.0
    min_soc_pct: float = 30.0
    min_temp_c: float = 10.0
    max_temp_c: float = 40.0
    max_speed_mps: float = 50.0
    band_margin_mps: tuple = ()
    soc_margin_pct: tuple = ()
    temp_margin_c: tuple = ()
    max_iter: int = 100
    tol: float = 1e-6
    qp_solver: str = "osqp"
    jit: bool = False
    solver: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.jit, bool):
            raise ParameterError(f"jit must be a bool, got {self.jit!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ParameterError(f"qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}")
        if self.solver not in NMPC_SOLVERS:
            raise ParameterError(f"solver must be one of {', '.join(NMPC_SOLVERS)}, got {self.solver!r}")
        if isinstance(self.horizon_steps, bool) or not isinstance(self.horizon_steps, int) \
                or self.horizon_steps < 2:
            raise ParameterError(f"horizon_steps must be an integer >= 2, got {self.horizon_steps!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ParameterError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        for name in ("dt_s", "distance_tolerance_m", "max_force_n", "max_speed_mps", "tol",
                     "distance_slack_weight_per_m", "band_slack_weight_per_mps",
                     "soc_slack_weight_wh_per_pct", "temp_slack_weight_wh_per_c"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be > 0, got {v!r}")
        for name in ("track_weight_wh_per_mps2", "energy_weight", "force_regularisation_wh_per_kn2s",
                     "cooling_regularisation_wh_per_kw2s", "max_cooling_w",
                     "complementarity_penalty_wh_per_kn2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be >= 0, got {v!r}")
        if not 0 <= self.min_soc_pct < 100:
            raise ParameterError(f"min_soc_pct must be in [0, 100), got {self.min_soc_pct!r}")
        for name in ("band_margin_mps", "soc_margin_pct", "temp_margin_c"):
            m = getattr(self, name)
            if not isinstance(m, tuple) or (len(m) not in (0, self.horizon_steps)) or \
                    not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in m):
                raise ParameterError(f"{name} must be a tuple of {self.horizon_steps} non-negative numbers "
                                 f"(one per stage) or empty, got {m!r}")
        if not self.min_temp_c < self.max_temp_c:
            raise ParameterError(f"min_temp_c must be < max_temp_c, got {self.min_temp_c}, {self.max_temp_c}")

    def to_dict(self) -> dict:
        """Plain dictionary (JSON-serialisable; the margins as lists)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


@dataclass(frozen=True)
class HorizonData:
    """Numbers of one horizon problem (stages 1 … H).

    Attributes
    ----------
    v_plan_mps, lower_mps, upper_mps : ndarray of shape (H,)
        Plan speed and road band on stages k+1 … k+H.
    s_target_m : float
        Plan distance at stage ``distance_stage``; at the trip's last stage, the
        cycle's distance (the middle of the task's final window).
    distance_stage : int
        Stage (1 … H) of the distance window: H, or the last stage of the trip.
    plan_states : ndarray of shape (H + 1, n_states)
        Plan states on stages k … k+H (initial guess on the first step).
    plan_inputs : ndarray of shape (H, n_inputs)
        Plan inputs on intervals k … k+H−1.
    """

    v_plan_mps: np.ndarray
    lower_mps: np.ndarray
    upper_mps: np.ndarray
    s_target_m: float
    distance_stage: int
    plan_states: np.ndarray
    plan_inputs: np.ndarray


def margin(values: tuple, horizon: int) -> np.ndarray:
    """Per-stage tightening margins (stages 1 … H); zeros when none are given."""
    return np.asarray(values, dtype=float) if len(values) else np.zeros(horizon)


def _columns(plan, columns):
    """(position, speed) columns of the plan: given, or the EV models' ``s_m`` and ``v_mps``."""
    if columns is not None:
        return columns
    names = list(plan.state_names)
    return names.index("s_m"), names.index("v_mps")


def horizon_data(plan, road, t_s: float, horizon: int, dt_s: float = 1.0,
                 band_margin_mps: tuple = (), columns: tuple | None = None) -> HorizonData:
    """Slice the plan and the road band for the horizon starting at ``t_s``.

    ``band_margin_mps`` (one value per stage, or empty) tightens the band on both sides;
    where the tightened band would close, it shrinks to its midpoint; a lower edge at
    v = 0 stays there. This is the
    reference implementation; controllers use :class:`HorizonWindows`, which gives the
    same numbers from arrays interpolated once.
    """
    t_stage = t_s + dt_s * np.arange(horizon + 1)
    states, inputs, lower, upper = _interpolate(plan, road, t_stage)
    return _finish(plan, road, t_s, t_stage, states, inputs, lower, upper, horizon, dt_s,
                   band_margin_mps, _columns(plan, columns))


def _interpolate(plan, road, t_stage):
    t_end = plan.time_s[-1]
    tc = np.minimum(t_stage, t_end)
    lower = np.interp(tc, road.time_s, road.lower_mps)
    upper = np.interp(tc, road.time_s, road.upper_mps)
    states = np.column_stack([np.interp(tc, plan.time_s, plan.states[:, j])
                              for j in range(plan.states.shape[1])])
    inputs = np.column_stack([np.interp(tc, plan.time_s, plan.inputs[:, j], right=0.0)
                              for j in range(plan.inputs.shape[1])])
    inputs[t_stage >= t_end] = 0.0
    return states, inputs, lower, upper


def _finish(plan, road, t_s, t_stage, states, inputs, lower, upper, horizon, dt_s, band_margin_mps,
            columns):
    t_end = plan.time_s[-1]
    if len(band_margin_mps):
        m = np.concatenate([[0.0], np.asarray(band_margin_mps, dtype=float)])
        mid = 0.5 * (lower + upper)
        # a lower edge at the physical floor v = 0 (stops) is not tightened: the plant cannot
        # undershoot it (the model never reverses), and raising it would forbid stopping
        lower = np.where(lower > 0.0, np.minimum(lower + m, mid), lower)
        upper = np.maximum(upper - m, mid)
    stage = int(np.clip(np.floor((t_end - t_s) / dt_s + 1e-9), 1, horizon))
    i_s, i_v = columns
    s_target = float(states[stage, i_s])
    if t_stage[stage] >= t_end - 1e-9 and hasattr(road, "cycle"):
        # the trip's last stage: aim at the middle of the task's window (the cycle's distance
        # from the plan's start), not at the plan's end, which an energy-optimal plan puts on
        # the window's near edge
        s_target = float(plan.states[0, i_s] + road.cycle.distance_m[-1] - road.cycle.distance_m[0])
    return HorizonData(states[1:, i_v].copy(), lower[1:], upper[1:], s_target, stage, states,
                       inputs[:-1])


class HorizonWindows:
    """:func:`horizon_data` from arrays interpolated once onto the controller's time grid.

    Steps at times on the grid ``plan.time_s[0] + k·dt_s`` are sliced; any other time falls
    back to :func:`horizon_data`.
    """

    def __init__(self, plan, road, horizon: int, dt_s: float = 1.0, band_margin_mps: tuple = (),
                 columns: tuple | None = None):
        self.plan, self.road, self.horizon, self.dt_s = plan, road, horizon, dt_s
        self.band_margin_mps = band_margin_mps
        self.columns = _columns(plan, columns)
        self.t0 = float(plan.time_s[0])
        n = int(np.ceil((plan.time_s[-1] - self.t0) / dt_s - 1e-9))
        self.t_grid = self.t0 + dt_s * np.arange(n + horizon + 1)
        self._arrays = _interpolate(plan, road, self.t_grid)

    def at(self, t_s: float) -> HorizonData:
        """The horizon data at ``t_s``."""
        k = (t_s - self.t0) / self.dt_s
        i = int(round(k))
        if abs(k - i) > 1e-9 or i < 0 or i + self.horizon >= self.t_grid.size:
            return horizon_data(self.plan, self.road, t_s, self.horizon, self.dt_s, self.band_margin_mps,
                                self.columns)
        sl = slice(i, i + self.horizon + 1)
        states, inputs, lower, upper = (a[sl] for a in self._arrays)
        return _finish(self.plan, self.road, t_s, self.t_grid[sl], states, inputs, lower, upper,
                       self.horizon, self.dt_s, self.band_margin_mps, self.columns)
