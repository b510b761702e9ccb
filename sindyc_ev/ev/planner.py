"""High-level planner: the full-trip nonlinear optimal control problem, solved with IPOPT.

The problem of thesis eq. (28) over the whole cycle: speed inside the band
around the cycle, final distance within ±ε_s, SOC, temperature, speed, force
and cooling bounds, and a battery-energy (``"energy"``) or thesis eq. (26)
(``"thesis"``) objective. The NLP is transcribed once
(:mod:`sindyc_ev.control.transcription`) and handed to IPOPT through
``casadi.nlpsol`` with exact, sparse derivatives by AD; :meth:`Planner.plan`
only sets numbers (initial state, bounds, initial guess) and solves.

Examples
--------
>>> from sindyc_ev.ev.cycles import load_cycle
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.ev.planner import Planner
>>> model = make_model("general")
>>> planner = Planner(model, load_cycle("udds").head(60))
>>> result = planner.plan(model.default_x0())
>>> result.status
'Solve_Succeeded'
>>> bool(result.battery_energy_wh > 0)
True
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from sindyc_ev.control.transcription import Transcription, build_transcription
from sindyc_ev.errors import (
    ComplementarityError,
    InfeasibleRequestError,
    PlannerError,
    SolverFailedError,
    SolverInfeasibleError,
    SolverLimitError,
)
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.ev.road import speed_band
from sindyc_ev.ev.roles import VehicleSignals, battery_energy_wh, wh_per_soc_pct
from sindyc_ev.simulation import Trajectory

__all__ = [
    "Planner",
    "PlanResult",
    "PlannerError",
    "InfeasibleRequestError",
    "SolverInfeasibleError",
    "SolverLimitError",
    "SolverFailedError",
    "ComplementarityError",
    "check_model_interface",
]


# -- errors (defined in sindyc_ev.errors; re-exported here) ------------------------------------
_FAILURES = {
    "Infeasible_Problem_Detected": SolverInfeasibleError,
    "Maximum_Iterations_Exceeded": SolverLimitError,
    "Maximum_CpuTime_Exceeded": SolverLimitError,
    "Maximum_WallTime_Exceeded": SolverLimitError,
}


def _failure_class(status: str) -> type[PlannerError]:
    return _FAILURES.get(status, SolverFailedError)


# -- result --------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PlanResult:
    """A solved plan.

    Attributes
    ----------
    model_name, cycle_name, objective : str
    state_names, input_names : tuple of str
    time_s : ndarray of shape (N + 1,)
    states : ndarray of shape (N + 1, n_states)
    inputs : ndarray of shape (N, n_inputs)
        Zero-order hold: row k applies on [t_k, t_{k+1}).
    cycle_speed_mps, band_lower_mps, band_upper_mps : ndarray of shape (N + 1,)
    objective_value : float
        The objective in its own units (Wh for ``energy``; thesis units otherwise).
    battery_energy_wh : float
        ``model.battery_energy_wh(states)``: energy drawn from the battery (negative: charged).
    distance_m : float
        ``s_N − s_0``.
    status : str
        IPOPT's return status.
    iterations : int
    solve_time_s : float
        Wall time of the IPOPT call.
    complementarity_max_n : float
        ``max_k min(F_acc,k, F_brake,k)``, in N.
    max_defect : dict
        Largest |defect| of each state equation, physical units.
    settings : dict
    """

    model_name: str
    cycle_name: str
    objective: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    time_s: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    cycle_speed_mps: np.ndarray
    band_lower_mps: np.ndarray
    band_upper_mps: np.ndarray
    objective_value: float
    battery_energy_wh: float
    distance_m: float
    status: str
    iterations: int
    solve_time_s: float
    complementarity_max_n: float
    max_defect: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    soc_name: str = "soc_pct"
    column_order: tuple = ()

    def __getitem__(self, name: str) -> np.ndarray:
        return self.to_trajectory()[name]

    def to_trajectory(self) -> Trajectory:
        """The plan as a :class:`~sindyc_ev.simulation.Trajectory` (last input row repeated)."""
        inputs = np.vstack([self.inputs, self.inputs[-1:]])
        return Trajectory(
            self.model_name,
            self.state_names,
            self.input_names,
            self.time_s,
            self.states,
            inputs,
            {
                "source": "planner",
                "status": self.status,
                "objective": self.objective,
                "discretisation": self.settings.get("discretisation"),
            },
            tuple(self.column_order),
        )

    def metrics(self) -> dict:
        """JSON-ready summary (without the trajectories)."""
        soc = self.states[-1, list(self.state_names).index(self.soc_name)]
        return {
            "model": self.model_name,
            "cycle": self.cycle_name,
            "objective": self.objective,
            "objective_value": self.objective_value,
            "battery_energy_wh": self.battery_energy_wh,
            "distance_m": self.distance_m,
            "final_soc_pct": float(soc),
            "status": self.status,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
            "complementarity_max_n": self.complementarity_max_n,
            "max_defect": self.max_defect,
        }


# -- the planner ---------------------------------------------------------------------------
_INTERFACE = ("state_names", "input_names", "casadi_rhs", "n_states", "roles")


def check_model_interface(model) -> None:
    """Raise ``TypeError`` unless ``model`` is a vehicle with the attributes the planner uses."""
    missing = [a for a in _INTERFACE if not hasattr(model, a)]
    if missing:
        raise TypeError(f"model {model!r} lacks {missing}; the planner needs {_INTERFACE}")
    if not (hasattr(model, "battery_energy_wh") or hasattr(model, "true_model")):
        raise TypeError(
            f"model {model!r} lacks ['battery_energy_wh']: the planner needs the vehicle's energy "
            "(battery_energy_wh, or a learned model's true_model())"
        )
    VehicleSignals.of(model)
    f = model.casadi_rhs
    if (
        not isinstance(f, ca.Function)
        or f.n_in() != 2
        or f.size1_in(0) != len(model.state_names)
        or f.size1_in(1) != len(model.input_names)
    ):
        raise TypeError(
            "model.casadi_rhs must be a casadi.Function f(x, u) -> xdot with "
            f"x of {len(model.state_names)} and u of {len(model.input_names)} rows"
        )


class Planner:
    """Full-trip optimal speed and control profile over a drive cycle.

    Parameters
    ----------
    model : object
        A true model (:func:`sindyc_ev.ev.models.make_model`) or a surrogate with
        the same interface (``state_names``, ``input_names``, ``casadi_rhs``,
        ``n_states``, ``roles``; the energy of :func:`~sindyc_ev.ev.roles.battery_energy_wh`).
    cycle : DriveCycle
        The reference cycle (uniform time step); the plan has one interval per step.
    settings : PlannerSettings, default=PlannerSettings()
    target_distance_m : float, optional
        Trip distance to reach (± ``distance_tolerance_m``); default the cycle's
        own distance.

    Attributes
    ----------
    transcription : Transcription
        The symbolic NLP pieces (reusable by other controllers).
    build_time_s : float
        Time spent building the NLP and IPOPT instance.

    Raises
    ------
    InfeasibleRequestError
        The cycle exceeds the speed limit, or the band cannot cover the final
        distance window.
    """

    def __init__(
        self, model, cycle, settings: PlannerSettings | None = None, *, target_distance_m: float | None = None
    ):
        if settings is None:
            settings = PlannerSettings()
        if not isinstance(settings, PlannerSettings):
            raise TypeError(f"settings must be a PlannerSettings, got {type(settings).__name__}")
        check_model_interface(model)
        self.model = model
        self.sig = VehicleSignals.of(model)
        self.cycle = cycle
        self.settings = settings
        self.n_intervals = len(cycle) - 1
        self.dt_s = cycle.dt_s
        self.time_s = np.asarray(cycle.time_s, dtype=float) - float(cycle.time_s[0])
        self.band_lower_mps, self.band_upper_mps = speed_band(
            cycle.speed_mps, settings.speed_tolerance_mps, settings.max_speed_mps, settings.stops
        )
        if target_distance_m is None:
            self.distance_bounds_m = cycle.final_distance_bounds(settings.distance_tolerance_m)
        else:
            if not np.isfinite(target_distance_m) or target_distance_m < 0:
                raise ValueError(f"target_distance_m must be finite and >= 0, got {target_distance_m!r}")
            eps = settings.distance_tolerance_m
            self.distance_bounds_m = (max(0.0, target_distance_m - eps), target_distance_m + eps)
        self._check_cycle()
        t0 = time.perf_counter()
        self.transcription = build_transcription(
            model,
            self.n_intervals,
            self.dt_s,
            scheme=settings.discretisation,
            rk4_substeps=settings.rk4_substeps,
            scale_variables=settings.scale_variables,
        )
        self._build_nlp()
        self._reach = self._reachability()
        self._guess = self._initial_guess()
        self.build_time_s = time.perf_counter() - t0

    # -- checks that need no solve ----------------------------------------------------------
    def _check_cycle(self) -> None:
        s, c = self.settings, self.cycle
        if c.peak_speed_mps > s.max_speed_mps:
            k = int(np.argmax(c.speed_mps))
            raise InfeasibleRequestError(
                f"cycle {c.name!r} reaches {c.peak_speed_mps:.2f} m/s at t = {self.time_s[k]:g} s, "
                f"above the speed limit 0 <= v <= max_speed_mps = {s.max_speed_mps:g} m/s"
            )
        lo, hi = self.distance_bounds_m
        dt = self.dt_s
        reach_max = float(np.sum(0.5 * (self.band_upper_mps[1:] + self.band_upper_mps[:-1])) * dt)
        reach_min = float(np.sum(0.5 * (self.band_lower_mps[1:] + self.band_lower_mps[:-1])) * dt)
        if reach_max < lo:
            raise InfeasibleRequestError(
                f"final distance constraint s_N in [{lo:.1f}, {hi:.1f}] m cannot be met: driving "
                f"at the top of the speed band covers only {reach_max:.1f} m"
            )
        if reach_min > hi:
            raise InfeasibleRequestError(
                f"final distance constraint s_N in [{lo:.1f}, {hi:.1f}] m cannot be met: driving "
                f"at the bottom of the speed band already covers {reach_min:.1f} m"
            )

    def _check_x0(self, x0) -> np.ndarray:
        s, m = self.settings, self.model
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (len(m.state_names),) or not np.all(np.isfinite(x0)):
            raise InfeasibleRequestError(
                f"x0 must be {len(m.state_names)} finite values {tuple(m.state_names)}, got {x0}"
            )
        sig = self.sig
        soc = x0[sig.soc]
        if not s.min_soc_pct <= soc <= s.max_soc_pct:
            raise InfeasibleRequestError(
                f"initial SOC {soc:g} % violates the constraint {s.min_soc_pct:g} <= SOC <= "
                f"{s.max_soc_pct:g} % (min_soc_pct, max_soc_pct)"
            )
        v0 = x0[sig.speed]
        if not self.band_lower_mps[0] - 1e-9 <= v0 <= self.band_upper_mps[0] + 1e-9:
            raise InfeasibleRequestError(
                f"initial speed {v0:g} m/s is outside the speed band [{self.band_lower_mps[0]:g}, "
                f"{self.band_upper_mps[0]:g}] m/s at t = 0"
            )
        if sig.has_temperature:
            temp = x0[sig.temperature]
            if not s.min_temp_c <= temp <= s.max_temp_c:
                raise InfeasibleRequestError(
                    f"initial battery temperature {temp:g} °C violates the constraint "
                    f"{s.min_temp_c:g} <= T <= {s.max_temp_c:g} °C (min_temp_c, max_temp_c)"
                )
        self._check_reachable_speeds(x0)
        return x0

    def _check_reachable_speeds(self, x0) -> None:
        """Forward reachable speed interval with full traction / full braking (explicit Euler).

        Explicit Euler over-estimates what the A-stable schemes can reach when
        the acceleration limits shrink in magnitude towards the target, so an
        empty interval proves infeasibility; a non-empty one proves nothing.
        The whole recursion is one call of :meth:`_reachability` (the other states held
        at ``x0``); the first empty interval is reported.
        """
        s, dt = self.settings, self.dt_s
        lower, upper = self.band_lower_mps, self.band_upper_mps
        x0 = np.asarray(x0, dtype=float)
        data = np.vstack([lower[1:], upper[1:], np.tile(x0[:, None], (1, self.n_intervals))])
        v_next, acc = (np.asarray(a) for a in self._reach(np.array([x0[self.sig.speed]] * 2), data))
        empty = np.flatnonzero(v_next[0] > v_next[1] + 1e-9)
        if not empty.size:
            return
        k = int(empty[0])
        v_lo, v_hi = v_next[:, k - 1] if k else np.array([x0[self.sig.speed]] * 2)
        a_min, a_max = acc[:, k]
        if lower[k + 1] > v_hi + dt * a_max:
            why = (
                f"needs {(lower[k + 1] - v_hi) / dt:.2f} m/s² but max_force_n = "
                f"{s.max_force_n:g} N gives at most {a_max:.2f} m/s²"
            )
        else:
            why = (
                f"needs {(upper[k + 1] - v_lo) / dt:.2f} m/s² but max_force_n = "
                f"{s.max_force_n:g} N of braking gives at most {a_min:.2f} m/s²"
            )
        raise InfeasibleRequestError(
            f"speed band [{lower[k + 1]:.2f}, {upper[k + 1]:.2f}] m/s at t = "
            f"{self.time_s[k + 1]:g} s cannot be reached from [{v_lo:.2f}, {v_hi:.2f}] m/s "
            f"at t = {self.time_s[k]:g} s: it {why}"
        )

    def _reachability(self) -> ca.Function:
        """``F(v0 (2,), [lower; upper; x0] (2 + n_x, N)) -> (v (2, N), a (2, N))``, built once.

        Step k maps ``(v_lo, v_hi)`` to ``(max(v_lo + Δt·a_min, lower_{k+1}, 0),
        min(v_hi + Δt·a_max, upper_{k+1}))`` with ``a_min``/``a_max`` the speed rates at full
        braking / full traction (the model's ``casadi_rhs``; the other states at ``x0``);
        ``mapaccum`` chains the N steps in one call.
        """
        m, s, sig = self.model, self.settings, self.sig
        nx, nu, iv = len(m.state_names), len(m.input_names), sig.speed
        u_acc, u_brk = np.zeros(nu), np.zeros(nu)
        u_acc[sig.traction] = s.max_force_n
        u_brk[sig.brake] = s.max_force_n
        v = ca.SX.sym("v", 2)
        d = ca.SX.sym("data", 2 + nx)
        x = d[2:]

        def with_speed(value):
            return ca.vertcat(x[:iv], value, x[iv + 1 :])

        f = m.casadi_rhs
        a_min = f(with_speed(v[0]), ca.DM(u_brk))[iv]
        a_max = f(with_speed(v[1]), ca.DM(u_acc))[iv]
        v_next = ca.vertcat(
            ca.fmax(ca.fmax(v[0] + self.dt_s * a_min, d[0]), 0.0), ca.fmin(v[1] + self.dt_s * a_max, d[1])
        )
        step = ca.Function("reach_step", [v, d], [v_next, ca.vertcat(a_min, a_max)])
        return step.mapaccum("reach", self.n_intervals)

    # -- NLP ----------------------------------------------------------------------------------
    def _vehicle_terms(self, tr: Transcription) -> dict:
        """The EV's objective pieces on the transcription, reached through the vehicle roles."""
        sig, dt, n = self.sig, tr.dt_s, tr.n_intervals
        f_acc_kn = tr.inputs[sig.traction, :] / 1000.0
        f_brake_kn = tr.inputs[sig.brake, :] / 1000.0
        cool = dt * ca.sumsqr(tr.inputs[sig.cooling, :] / 1000.0) if sig.cooling is not None else ca.SX(0.0)
        return {
            "soc_drop_pct": tr.states[sig.soc, 0] - tr.states[sig.soc, n],
            "force_square_kn2s": dt * ca.sumsqr(f_acc_kn) + dt * ca.sumsqr(f_brake_kn),
            "cooling_square_kw2s": cool,
            "force_product_kn2": (f_acc_kn * f_brake_kn).T,
        }

    def _objective(self, tr: Transcription):
        """Return (scaled objective for IPOPT, objective in its own units, scale)."""
        s, n, sig = self.settings, self.n_intervals, self.sig
        terms = self._terms = self._vehicle_terms(tr)
        if s.objective == "energy":
            x_ref = self.model.default_x0()
            self.wh_per_pct = wh_per_soc_pct(self.model, x_ref)
            j = (
                self.wh_per_pct * terms["soc_drop_pct"]
                + s.force_regularisation_wh_per_kn2s * terms["force_square_kn2s"]
                + s.cooling_regularisation_wh_per_kw2s * terms["cooling_square_kw2s"]
            )
            scale = 1.0
        else:
            dt = tr.dt_s
            v = tr.states[sig.speed, :-1]
            f_acc = tr.inputs[sig.traction, :]
            f_brk = tr.inputs[sig.brake, :]
            j = dt * (
                s.thesis_power_weight * ca.sum2(f_acc * v)
                + s.thesis_acc_weight * ca.sumsqr(f_acc)
                + s.thesis_brake_weight * ca.sumsqr(f_brk)
            )
            if sig.cooling is not None:
                j = j + dt * s.thesis_cooling_weight * ca.sumsqr(tr.inputs[sig.cooling, :])
            j = j - s.thesis_soc_weight * n * tr.states[sig.soc, n]
            scale = 1.0 / (100.0 * n)
        return j, scale

    def _build_nlp(self) -> None:
        s, tr = self.settings, self.transcription
        j, scale = self._objective(tr)
        self._objective_value_fn = ca.Function("objective", [tr.w], [j])
        j_ipopt = scale * j
        g = [tr.defects]
        lbg = [np.zeros(tr.defects.shape[0])]
        ubg = [np.zeros(tr.defects.shape[0])]
        n = self.n_intervals
        if s.complementarity == "relaxed":
            g.append(self._terms["force_product_kn2"])
            lbg.append(np.full(n, -np.inf))
            ubg.append(np.full(n, s.complementarity_relaxation_kn2))
        elif s.complementarity == "exact":
            g.append(self._terms["force_product_kn2"])
            lbg.append(np.zeros(n))
            ubg.append(np.zeros(n))
        elif s.complementarity == "penalty":
            j_ipopt = j_ipopt + s.complementarity_penalty * ca.sum1(self._terms["force_product_kn2"])
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": s.tol,
            "ipopt.max_iter": s.max_iter,
            "ipopt.max_wall_time": s.max_wall_time_s,
            "ipopt.mu_strategy": s.mu_strategy,
            "ipopt.linear_solver": "mumps",
        }
        nlp = {"x": tr.w, "f": j_ipopt, "g": ca.vertcat(*g)}
        self.solver = ca.nlpsol("planner", "ipopt", nlp, opts)

    def _bounds(self, x0) -> tuple[np.ndarray, np.ndarray]:
        s, tr, n, sig = self.settings, self.transcription, self.n_intervals, self.sig
        xl = np.full((n + 1, tr.n_states), -np.inf)
        xu = np.full((n + 1, tr.n_states), np.inf)
        xl[:, sig.speed], xu[:, sig.speed] = self.band_lower_mps, self.band_upper_mps
        xl[:, sig.soc], xu[:, sig.soc] = s.min_soc_pct, s.max_soc_pct
        if sig.has_temperature:
            xl[:, sig.temperature], xu[:, sig.temperature] = s.min_temp_c, s.max_temp_c
        lo, hi = self.distance_bounds_m
        ip = sig.position
        xl[n, ip], xu[n, ip] = x0[ip] + lo, x0[ip] + hi
        xl[0], xu[0] = x0, x0
        ul = np.zeros((n, tr.n_inputs))
        uu = np.full((n, tr.n_inputs), np.inf)
        uu[:, sig.traction] = uu[:, sig.brake] = s.max_force_n
        if sig.cooling is not None:
            uu[:, sig.cooling] = s.max_cooling_w
        return tr.bounds(xl, xu, ul, uu)

    def _initial_guess(self) -> tuple[np.ndarray, np.ndarray]:
        """Cycle speed and distance, inputs inverting the speed defect, SOC/T integrated.

        Built for the model's default initial state; :meth:`plan` shifts SOC
        and T to the requested ``x0``.
        """
        tr, n, dt = self.transcription, self.n_intervals, self.dt_s
        m, s, sig = self.model, self.settings, self.sig
        nx, nu = tr.n_states, tr.n_inputs
        v = np.clip(self.cycle.speed_mps, self.band_lower_mps, self.band_upper_mps)
        x = np.tile(np.asarray(m.default_x0(), dtype=float), (n + 1, 1))
        x[:, sig.position] = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        x[:, sig.speed] = v
        dfun = _defect_numeric(m, dt, s.discretisation, s.rk4_substeps, n)
        lo, hi = np.full(n, -s.max_force_n), np.full(n, s.max_force_n)
        xa, xb = x[:-1].T, x[1:].T
        for _ in range(48):
            mid = 0.5 * (lo + hi)
            dv = np.asarray(dfun(xa, xb, _net_to_inputs(mid, nu, sig).T))[sig.speed]
            # the speed defect decreases with the net force
            hi = np.where(dv < 0, mid, hi)
            lo = np.where(dv < 0, lo, mid)
        u = _net_to_inputs(0.5 * (lo + hi), nu, sig)
        # integrate SOC (and T) with the guessed inputs (one explicit pass over the defect)
        f = m.casadi_rhs.map(n)
        ra = np.asarray(f(xa, u.T))
        rb = np.asarray(f(xb, u.T))
        weight = 0.5 * dt if s.discretisation != "euler" else dt
        rates = weight * (ra + (rb if s.discretisation != "euler" else 0.0))
        for i in range(nx):
            if i not in (sig.position, sig.speed):
                x[1:, i] = x[0, i] + np.cumsum(rates[i])
        return x, u

    # -- solve ----------------------------------------------------------------------------
    def plan(self, x0=None, *, initial_guess: PlanResult | None = None) -> PlanResult:
        """Solve for the initial state ``x0`` (default: ``model.default_x0()``).

        Parameters
        ----------
        x0 : array-like of shape (n_states,), optional
        initial_guess : PlanResult, optional
            Warm start from an earlier plan of the same shape.

        Returns
        -------
        PlanResult

        Raises
        ------
        InfeasibleRequestError
            Bad initial state (SOC or temperature out of bounds, speed outside the band)
            or a band whose speeds cannot be reached with ``max_force_n``.
        SolverInfeasibleError, SolverLimitError, SolverFailedError
            IPOPT did not converge (the message carries its status).
        ComplementarityError
            The solution accelerates and brakes at once (``complementarity_tol_n``).
        """
        if x0 is None:
            x0 = self.model.default_x0()
        x0 = self._check_x0(x0)
        tr, s = self.transcription, self.settings
        if initial_guess is not None:
            xg, ug = np.array(initial_guess.states), np.array(initial_guess.inputs)
        else:
            xg, ug = self._guess[0].copy(), self._guess[1]
            others = [i for i in range(xg.shape[1]) if i not in (self.sig.position, self.sig.speed)]
            xg[:, others] += x0[others] - xg[0, others]
            xg[:, self.sig.position] += x0[self.sig.position]
        lbw, ubw = self._bounds(x0)
        w0 = np.clip(tr.pack(xg, ug), lbw, ubw)
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._ubg)
        solve_time = time.perf_counter() - t0
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        ok = status == "Solve_Succeeded" or (s.accept_acceptable and status == "Solved_To_Acceptable_Level")
        if not ok:
            cls = _failure_class(status)
            raise cls(
                f"IPOPT did not solve the plan for cycle {self.cycle.name!r} "
                f"({getattr(self.model, 'name', type(self.model).__name__)} model, "
                f"{s.objective} objective): return status {status!r} after {iters} "
                f"iterations in {solve_time:.2f} s",
                status=status,
                iterations=iters,
            )
        w = np.asarray(sol["x"]).ravel()
        states, inputs = tr.unpack(w)
        # IPOPT may leave variables up to bound_relax_factor (1e-8) outside their bounds;
        # the inputs go to a plant, so they are put back inside (a change of ~1e-5 N)
        _, u_lo = tr.unpack(lbw)
        _, u_hi = tr.unpack(ubw)
        inputs = np.clip(inputs, u_lo, u_hi)
        ia, ib = self.sig.traction, self.sig.brake
        comp = float(np.max(np.minimum(inputs[:, ia], inputs[:, ib])))
        if comp > s.complementarity_tol_n:
            k = int(np.argmax(np.minimum(inputs[:, ia], inputs[:, ib])))
            raise ComplementarityError(
                f"the plan accelerates and brakes at once at t = {self.time_s[k]:g} s "
                f"(F_acc = {inputs[k, ia]:.1f} N, F_brake = {inputs[k, ib]:.1f} N; "
                f"complementarity_tol_n = {s.complementarity_tol_n:g} N)",
                status=status,
                iterations=iters,
            )
        defects = tr.defect_values(states, inputs)
        max_defect = {name: float(np.max(np.abs(defects[:, i]))) for i, name in enumerate(tr.state_names)}
        return PlanResult(
            model_name=str(getattr(self.model, "name", type(self.model).__name__)),
            cycle_name=str(self.cycle.name),
            objective=s.objective,
            state_names=tr.state_names,
            input_names=tr.input_names,
            time_s=self.time_s.copy(),
            states=states,
            inputs=inputs,
            cycle_speed_mps=np.array(self.cycle.speed_mps),
            band_lower_mps=np.array(self.band_lower_mps),
            band_upper_mps=np.array(self.band_upper_mps),
            objective_value=float(self._objective_value_fn(w)),
            battery_energy_wh=float(battery_energy_wh(self.model, states)),
            distance_m=float(states[-1, self.sig.position] - states[0, self.sig.position]),
            status=status,
            iterations=iters,
            solve_time_s=solve_time,
            complementarity_max_n=max(comp, 0.0),
            max_defect=max_defect,
            settings=s.to_dict(),
            soc_name=self.sig.names["soc"],
            column_order=tuple(getattr(self.model, "column_order", ())),
        )


def _net_to_inputs(net_n: np.ndarray, n_inputs: int, sig: VehicleSignals) -> np.ndarray:
    """Split a signed net force into traction / brake rows (no cooling), shape (len, n_inputs)."""
    u = np.zeros((net_n.size, n_inputs))
    u[:, sig.traction] = np.maximum(net_n, 0.0)
    u[:, sig.brake] = np.maximum(-net_n, 0.0)
    return u


def _defect_numeric(model, dt_s: float, scheme: str, substeps: int, n: int) -> ca.Function:
    from sindyc_ev.control.transcription import defect_function, discrete_defect_function

    if getattr(model, "kind", "continuous") == "discrete":
        return discrete_defect_function(model, dt_s).map(n)
    return defect_function(model.casadi_rhs, dt_s, scheme, substeps).map(n)
