"""The EV's economic cost: battery energy, tracking of the plan's speed, speed band, distance window.

At time index k the low-level problem looks H steps ahead (see
:mod:`sindyc_ev.ev.windows`): it tracks the high-level plan's speed on
stages k+1 … k+H, keeps the speed inside the *current road's* band there
(soft, exact penalty), aims (softly) at the plan's distance at stage k+H, keeps
SOC and temperature in their limits (soft), and pays for the battery energy of
the horizon (``w_e · Wh/% · (SOC_0 − SOC_H)``, the Wh per SOC point from the
model's own energy definition) plus force and cooling regularisers. NMPC adds
the penalty form of "never accelerate and brake at once"; the QPs apply the net
force instead (:func:`net_force`). The signals are reached through the vehicle
roles (:class:`~sindyc_ev.ev.roles.VehicleSignals`), so any vehicle model —
true or learned — takes the same cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sindyc_ev.control.costs import CostStructure, HorizonCost, StepData
from sindyc_ev.errors import ParameterError
from sindyc_ev.ev.roles import VehicleSignals, wh_per_soc_pct
from sindyc_ev.ev.windows import HorizonWindows, margin

__all__ = ["EconomicSettings", "EconomicCost", "net_force", "QP_STATE_SCALES"]

#: Scales of the QP's states by vehicle role. Position, SOC and temperature enter as
#: deviations from their measured values: SOC and T move by hundredths of a unit over a
#: horizon while sitting near 90 % and 25 °C, and s in km would make the distance window's
#: multipliers 10⁵ (each metre of slack costs 100 Wh) — both stall a first-order solver
#: such as OSQP (it then stops at its iteration limit).
QP_STATE_SCALES = {"position": 1.0, "speed": 1.0, "soc": 0.01, "temperature": 0.01}
_QP_OFFSET_ROLES = ("position", "soc", "temperature")
_INPUT_SCALE = 1000.0  # forces in kN, cooling in kW


@dataclass(frozen=True)
class EconomicSettings:
    """Weights, limits and tube margins of the EV's economic cost (``[mpc]`` of the study
    configuration, with the controller's :class:`~sindyc_ev.control.settings.MPCSettings`).

    Parameters
    ----------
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
        plant but slow OSQP down (``docs/control.md``).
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
        :func:`sindyc_ev.ev.economic.net_force`).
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
    """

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

    def __post_init__(self) -> None:
        for name in (
            "distance_tolerance_m",
            "max_force_n",
            "max_speed_mps",
            "distance_slack_weight_per_m",
            "band_slack_weight_per_mps",
            "soc_slack_weight_wh_per_pct",
            "temp_slack_weight_wh_per_c",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be > 0, got {v!r}")
        for name in (
            "track_weight_wh_per_mps2",
            "energy_weight",
            "force_regularisation_wh_per_kn2s",
            "cooling_regularisation_wh_per_kw2s",
            "max_cooling_w",
            "complementarity_penalty_wh_per_kn2",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be >= 0, got {v!r}")
        if not 0 <= self.min_soc_pct < 100:
            raise ParameterError(f"min_soc_pct must be in [0, 100), got {self.min_soc_pct!r}")
        for name in ("band_margin_mps", "soc_margin_pct", "temp_margin_c"):
            m = getattr(self, name)
            if not isinstance(m, tuple) or not all(
                isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in m
            ):
                raise ParameterError(
                    f"{name} must be a tuple of non-negative numbers (one per stage) or empty, got {m!r}"
                )
        if not self.min_temp_c < self.max_temp_c:
            raise ParameterError(f"min_temp_c must be < max_temp_c, got {self.min_temp_c}, {self.max_temp_c}")

    def check_horizon(self, horizon_steps: int) -> None:
        """Raise :class:`~sindyc_ev.errors.ParameterError` unless every margin has ``horizon_steps``
        values (one per stage) or none."""
        for name in ("band_margin_mps", "soc_margin_pct", "temp_margin_c"):
            m = getattr(self, name)
            if len(m) not in (0, horizon_steps):
                raise ParameterError(
                    f"{name} must be a tuple of {horizon_steps} non-negative numbers "
                    f"(one per stage) or empty, got {m!r}"
                )

    def to_dict(self) -> dict:
        """Plain dictionary (JSON-serialisable; the margins as lists)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


def net_force(u: np.ndarray, traction: int, brake: int) -> tuple[np.ndarray, bool]:
    """Replace simultaneous traction and braking by their net force; return (u, changed)."""
    if u[traction] > 1.0 and u[brake] > 1.0:
        out = u.copy()
        net = u[traction] - u[brake]
        out[traction], out[brake] = max(net, 0.0), max(-net, 0.0)
        return out, True
    return u, False


class EconomicCost(HorizonCost):
    """The EV's energy-management cost over a high-level plan on a road.

    Parameters
    ----------
    plan : Trajectory-like
        The high-level plan (``time_s``, ``states``, ``inputs``, ``state_names``).
    road : Road
        The current road (its band is the constraint).
    settings : EconomicSettings, optional
        Weights, limits and margins (default: ``EconomicSettings()``).
    """

    name = "economic"

    def __init__(self, plan, road, settings: EconomicSettings | None = None):
        if settings is not None and not isinstance(settings, EconomicSettings):
            raise ParameterError(f"settings must be an EconomicSettings, got {type(settings).__name__}")
        self.plan, self.road, self.settings = plan, road, settings or EconomicSettings()

    def start_time_s(self) -> float:
        """The plan's first time."""
        return float(self.plan.time_s[0])

    def operating_point(self):
        """The plan's mean state and input."""
        return np.asarray(self.plan.states).mean(axis=0), np.asarray(self.plan.inputs).mean(axis=0)

    def bind(self, model, settings) -> CostStructure:
        s = self.settings
        self._s = s
        h, nx, nu = settings.horizon_steps, model.n_states, model.n_inputs
        self._h, dt_s = h, settings.dt_s
        s.check_horizon(h)
        sig = self.sig = VehicleSignals.of(model)
        self.model = model
        plan_names = list(self.plan.state_names) if hasattr(self.plan, "state_names") else list(model.state_names)
        self._windows = HorizonWindows(
            self.plan,
            self.road,
            h,
            dt_s,
            s.band_margin_mps,
            columns=(plan_names.index(sig.names["position"]), plan_names.index(sig.names["speed"])),
        )
        q = np.zeros(nx)
        q[sig.speed] = s.track_weight_wh_per_mps2
        r = np.zeros(nu)
        r[[sig.traction, sig.brake]] = s.force_regularisation_wh_per_kn2s * dt_s / _INPUT_SCALE**2
        if sig.cooling is not None:
            r[sig.cooling] = s.cooling_regularisation_wh_per_kw2s * dt_s / _INPUT_SCALE**2
        linear = np.zeros((h, nx), dtype=bool)
        linear[h - 1, sig.soc] = True
        soft = [sig.speed, sig.soc] + ([sig.temperature] if sig.has_temperature else [])
        weights = [s.band_slack_weight_per_mps, s.soc_slack_weight_wh_per_pct] + (
            [s.temp_slack_weight_wh_per_c] if sig.has_temperature else []
        )
        hl, hu = model.bounds_arrays("enforced")
        ul, uh = np.zeros(nu), np.zeros(nu)
        uh[[sig.traction, sig.brake]] = s.max_force_n
        if sig.cooling is not None:
            uh[sig.cooling] = s.max_cooling_w
        role_of = {
            i: role
            for role, i in (
                ("position", sig.position),
                ("speed", sig.speed),
                ("soc", sig.soc),
                ("temperature", sig.temperature),
            )
            if i is not None
        }
        qp_xs = np.array([QP_STATE_SCALES.get(role_of.get(i), 1.0) for i in range(nx)])
        offset = np.array([1.0 if role_of.get(i) in _QP_OFFSET_ROLES else 0.0 for i in range(nx)])
        self._soft_tables(s, h)
        self._wh_const = None
        self._buf = self._buffers()
        ia, ib = sig.traction, sig.brake
        pen = s.complementarity_penalty_wh_per_kn2

        def complementarity(states, inputs):
            import casadi as ca

            return pen * ca.sum2(inputs[ia, :] / _INPUT_SCALE * inputs[ib, :] / _INPUT_SCALE)

        return CostStructure(
            state_weight=q,
            input_weight=r,
            rate_weight=np.zeros(nu),
            linear_mask=linear,
            soft_states=tuple(soft),
            soft_weight=np.array(weights, dtype=float),
            window_state=sig.position,
            window_weight=s.distance_slack_weight_per_m,
            window_quad=0.01 * s.distance_slack_weight_per_m,
            hard_lower=hl,
            hard_upper=hu,
            input_lower=ul,
            input_upper=uh,
            nlp_x_scale=model.scale_vector(model.state_names),
            nlp_u_scale=model.scale_vector(model.input_names),
            qp_x_scale=qp_xs,
            qp_u_scale=np.full(nu, _INPUT_SCALE),
            qp_x_offset=offset,
            nonlinear_term=complementarity if pen > 0 else None,
            project_input=lambda u: net_force(u, ia, ib),
            input_referenced=np.zeros(nu, dtype=bool),
        )

    def _soft_tables(self, s: EconomicSettings, h: int) -> None:
        """Per-stage SOC and temperature limits with the tube margins (stages 1 … H)."""
        self._soc_lo = s.min_soc_pct + margin(s.soc_margin_pct, h)
        self._soc_hi = np.full(h, 100.0)
        if self.sig.has_temperature:
            m = np.minimum(margin(s.temp_margin_c, h), 0.5 * (s.max_temp_c - s.min_temp_c))
            self._t_lo, self._t_hi = s.min_temp_c + m, s.max_temp_c - m

    def wh_per_soc(self, x) -> float:
        """Wh per SOC percentage point at ``x`` (constant unless the capacity depends on T)."""
        if self.sig.has_temperature or self._wh_const is None:
            value = wh_per_soc_pct(self.model, x)
            if not self.sig.has_temperature:
                self._wh_const = value
            return value
        return self._wh_const

    def data(self, t_s: float, x: np.ndarray, u_prev: np.ndarray) -> StepData:
        """The step's numbers (its arrays are reused from step to step: copy what you keep)."""
        s, sig = self._s, self.sig
        d = self._windows.at(t_s)
        buf = self._buf
        buf.state_ref[:, sig.speed] = d.v_plan_mps
        wh = self._wh_const if self._wh_const is not None else self.wh_per_soc(x)
        buf.state_linear[-1, sig.soc] = -s.energy_weight * wh
        buf.soft_lower[:, 0] = d.lower_mps
        buf.soft_upper[:, 0] = d.upper_mps
        buf.u_prev = u_prev
        xs = x.item(sig.position)
        buf.window_stage = d.distance_stage
        buf.window_lower = max(xs, d.s_target_m - s.distance_tolerance_m)
        buf.window_upper = max(xs, d.s_target_m + s.distance_tolerance_m)
        buf.guess_states, buf.guess_inputs = d.plan_states, d.plan_inputs
        return buf

    def _buffers(self) -> StepData:
        """The StepData that :meth:`data` fills in place each step (the constant limits written here, once)."""
        sig = self.sig
        h, nx, nu = self._h, self.model.n_states, self.model.n_inputs
        lows = [np.zeros(h), self._soc_lo] + ([self._t_lo] if sig.has_temperature else [])
        highs = [np.zeros(h), self._soc_hi] + ([self._t_hi] if sig.has_temperature else [])
        return StepData(
            np.zeros((h, nx)),
            np.zeros((h, nu)),
            np.zeros(nu),
            np.zeros((h, nx)),
            np.column_stack(lows),
            np.column_stack(highs),
            h,
            -np.inf,
            np.inf,
            np.zeros((h + 1, nx)),
            np.zeros((h, nu)),
        )
