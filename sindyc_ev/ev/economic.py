"""The EV's economic cost: battery energy, tracking of the plan's speed, speed band, distance window.

At time index k the low-level problem looks H steps ahead (see
:mod:`sindyc_ev.control.horizon`): it tracks the high-level plan's speed on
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

import numpy as np

from sindyc_ev.ev.roles import VehicleSignals, wh_per_soc_pct
from sindyc_ev.control.costs import CostStructure, HorizonCost, StepData
from sindyc_ev.control.horizon import HorizonWindows, MPCSettings, margin

__all__ = ["EconomicCost", "net_force", "QP_STATE_SCALES"]

#: Scales of the QP's states by vehicle role. Position, SOC and temperature enter as
#: deviations from their measured values: SOC and T move by hundredths of a unit over a
#: horizon while sitting near 90 % and 25 °C, and s in km would make the distance window's
#: multipliers 10⁵ (each metre of slack costs 100 Wh) — both stall a first-order solver
#: such as OSQP (measured: thousands of iterations and 'maximum iterations reached').
QP_STATE_SCALES = {"position": 1.0, "speed": 1.0, "soc": 0.01, "temperature": 0.01}
_QP_OFFSET_ROLES = ("position", "soc", "temperature")
_INPUT_SCALE = 1000.0  # forces in kN, cooling in kW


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
    settings : MPCSettings, optional
        Weights and limits (default: the controller's settings).
    """

    name = "economic"

    def __init__(self, plan, road, settings: MPCSettings | None = None):
        self.plan, self.road, self.settings = plan, road, settings

    def bind(self, model, settings) -> CostStructure:
        s = self.settings or settings
        self._s = s
        h, nx, nu = s.horizon_steps, model.n_states, model.n_inputs
        sig = self.sig = VehicleSignals.of(model)
        self.model = model
        plan_names = list(self.plan.state_names) if hasattr(self.plan, "state_names") else list(model.state_names)
        self._windows = HorizonWindows(self.plan, self.road, h, s.dt_s, s.band_margin_mps,
                                       columns=(plan_names.index(sig.names["position"]),
                                                plan_names.index(sig.names["speed"])))
        q = np.zeros(nx)
        q[sig.speed] = s.track_weight_wh_per_mps2
        r = np.zeros(nu)
        r[[sig.traction, sig.brake]] = s.force_regularisation_wh_per_kn2s * s.dt_s / _INPUT_SCALE ** 2
        if sig.cooling is not None:
            r[sig.cooling] = s.cooling_regularisation_wh_per_kw2s * s.dt_s / _INPUT_SCALE ** 2
        linear = np.zeros((h, nx), dtype=bool)
        linear[h - 1, sig.soc] = True
        soft = [sig.speed, sig.soc] + ([sig.temperature] if sig.has_temperature else [])
        weights = [s.band_slack_weight_per_mps, s.soc_slack_weight_wh_per_pct] + (
            [s.temp_slack_weight_wh_per_c] if sig.has_temperature else [])
        hl, hu = model.bounds_arrays("enforced")
        ul, uh = np.zeros(nu), np.zeros(nu)
        uh[[sig.traction, sig.brake]] = s.max_force_n
        if sig.cooling is not None:
            uh[sig.cooling] = s.max_cooling_w
        role_of = {i: role for role, i in (("position", sig.position), ("speed", sig.speed), ("soc", sig.soc),
                                           ("temperature", sig.temperature)) if i is not None}
        qp_xs = np.array([QP_STATE_SCALES.get(role_of.get(i), 1.0) for i in range(nx)])
        offset = np.array([1.0 if role_of.get(i) in _QP_OFFSET_ROLES else 0.0 for i in range(nx)])
        self._soft_tables(s, h)
        self._wh_const = None
        self._buf = None
        ia, ib = sig.traction, sig.brake
        pen = s.complementarity_penalty_wh_per_kn2

        def complementarity(states, inputs):
            import casadi as ca

            return pen * ca.sum2(inputs[ia, :] / _INPUT_SCALE * inputs[ib, :] / _INPUT_SCALE)
        return CostStructure(
            state_weight=q, input_weight=r, rate_weight=np.zeros(nu), linear_mask=linear,
            soft_states=tuple(soft), soft_weight=np.array(weights, dtype=float), window_state=sig.position,
            window_weight=s.distance_slack_weight_per_m, window_quad=0.01 * s.distance_slack_weight_per_m,
            hard_lower=hl, hard_upper=hu, input_lower=ul, input_upper=uh,
            nlp_x_scale=model.scale_vector(model.state_names), nlp_u_scale=model.scale_vector(model.input_names),
            qp_x_scale=qp_xs, qp_u_scale=np.full(nu, _INPUT_SCALE), qp_x_offset=offset,
            nonlinear_term=complementarity if pen > 0 else None,
            project_input=lambda u: net_force(u, ia, ib), input_referenced=np.zeros(nu, dtype=bool))

    def _soft_tables(self, s: MPCSettings, h: int) -> None:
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
        buf = self._buffers(x)
        buf.state_ref[:, sig.speed] = d.v_plan_mps
        buf.state_linear[-1, sig.soc] = -s.energy_weight * self.wh_per_soc(x)
        buf.soft_lower[:, 0] = d.lower_mps
        buf.soft_upper[:, 0] = d.upper_mps
        buf.u_prev = u_prev
        xs = x[sig.position]
        buf.window_stage = d.distance_stage
        buf.window_lower = max(xs, d.s_target_m - s.distance_tolerance_m)
        buf.window_upper = max(xs, d.s_target_m + s.distance_tolerance_m)
        buf.guess_states, buf.guess_inputs = d.plan_states, d.plan_inputs
        return buf

    def _buffers(self, x) -> StepData:
        """The StepData filled in place each step (the constant limits written once)."""
        if getattr(self, "_buf", None) is None:
            s, sig = self._s, self.sig
            h, nx, nu = s.horizon_steps, self.model.n_states, self.model.n_inputs
            lows = [np.zeros(h), self._soc_lo] + ([self._t_lo] if sig.has_temperature else [])
            highs = [np.zeros(h), self._soc_hi] + ([self._t_hi] if sig.has_temperature else [])
            self._buf = StepData(np.zeros((h, nx)), np.zeros((h, nu)), np.zeros(nu), np.zeros((h, nx)),
                                 np.column_stack(lows), np.column_stack(highs), h, -np.inf, np.inf,
                                 np.zeros((h + 1, nx)), np.zeros((h, nu)))
        return self._buf
