"""The thesis's three nested EV models, as :class:`~sindyc_ev.system.System` objects.

``GeneralModel`` (eq. 5): states (s, v, SOC), inputs (F_acc, F_brake).
``ThermalModel`` (eqs. 6–12): adds the battery temperature T and the cooling power P_cool.
``ThermalRbattModel`` (eqs. 13–15): R_batt(SOC, T) and C_batt(T).

The right-hand side of each model is one Python function written with
:mod:`sindyc_ev.smath`, evaluated both as vectorised numpy (:meth:`EVModel.rhs`)
and as a CasADi function (:attr:`EVModel.casadi_rhs`); the simulator, the
identification data, the planners and linearisation all use it. Each model
also declares what the toolkit needs to treat it well: ``ds/dt = v`` is known
(kinematics) and s enters no equation (ignorable), the vehicle stops instead of
reversing (``v ≥ 0`` is enforced by the plant), the standstill pairs that the
speed equation's ``tanh(v / 0.5)`` smoothing makes unlearnable, the physical
power products of the ``"physics"`` library, solver scales and the vehicle
roles (:mod:`sindyc_ev.ev.roles`).

Units: s in m, v in m/s, SOC in percent, T in °C, forces in N, cooling in W.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.ev.models import make_model
>>> model = make_model("general")
>>> model.state_names, model.states.soc_pct
(('s_m', 'v_mps', 'soc_pct'), 2)
>>> xdot = model.rhs(np.array([0.0, 10.0, 90.0]), np.array([1000.0, 0.0]))
>>> bool(xdot[0] == 10.0 and xdot[1] > 0 and xdot[2] < 0)
True
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sindyc_ev.errors import BatteryPowerError, SystemDefinitionError
from sindyc_ev.ev.excitation import VEHICLE_EXCITATION
from sindyc_ev.ev.params import EVParams
from sindyc_ev.ev.physics import battery, thermal
from sindyc_ev.ev.physics import longitudinal as vehicle
from sindyc_ev.system import Exclusion, FitHints, ProductFeature, System

__all__ = [
    "EVModel",
    "GeneralModel",
    "ThermalModel",
    "ThermalRbattModel",
    "make_model",
    "MODEL_NAMES",
    "AUX_NAMES",
    "BatteryPowerError",
    "EV_FIT_HINTS",
    "PHYSICS_FEATURES",
    "convection_features",
    "ev_fit_hints",
]

_AUX = (("battery_power_w", "W"), ("battery_current_a", "A"), ("resistance_ohm", "ohm"), ("power_limit_w", "W"))
#: Auxiliary outputs of every model, in the order of ``casadi_aux``.
AUX_NAMES = tuple(name for name, _ in _AUX)

#: Physical features of ``library="physics"`` added to the degree-2 polynomial. The speed
#: enters uncentred (``v / σ_v``), the inputs are only divided by their scale, so each is
#: one physical product. The battery current is I = 2P/(V_oc + √(V_oc² − 4RP)) ≈ P/V_oc +
#: R·P²/V_oc³ with P = F_acc·v − η·F_brake·v + P_cool, and the Joule heat I²R ≈ R·P²/V_oc²:
#: P² needs (F_acc·v)², (F_brake·v)² and the cross terms with P_cool (F_acc·F_brake = 0 and
#: P_cool² is in the polynomial). Convection h(v)·(T_amb − T), h ∝ v^0.89, is covered by the
#: polynomial's v·T, v², T terms; with its real exponent it is the library ``physics-convection``
#: (:func:`convection_features`). R depends on SOC and T (thermal-rbatt, Table 2), so the two P² terms
#: also appear multiplied by the (centred) SOC and T: a first-order expansion of
#: R(SOC, T)·P². The capacity depends on T (eq. 14), dSOC/dt ∝ −I/C(T), so the traction and
#: brake power also appear multiplied by T (P_cool·T is in the polynomial). Features of a
#: state the model does not have are left out.
PHYSICS_FEATURES = tuple(
    ProductFeature(name, tuple(powers.items()), uncentred=("v_mps",))
    for name, powers in (
        ("(f_acc_n v_mps)^2", {"v_mps": 2, "f_acc_n": 2}),
        ("(f_brake_n v_mps)^2", {"v_mps": 2, "f_brake_n": 2}),
        ("f_acc_n v_mps p_cool_w", {"v_mps": 1, "f_acc_n": 1, "p_cool_w": 1}),
        ("f_brake_n v_mps p_cool_w", {"v_mps": 1, "f_brake_n": 1, "p_cool_w": 1}),
        ("(f_acc_n v_mps)^2 soc_pct", {"v_mps": 2, "f_acc_n": 2, "soc_pct": 1}),
        ("(f_brake_n v_mps)^2 soc_pct", {"v_mps": 2, "f_brake_n": 2, "soc_pct": 1}),
        ("(f_acc_n v_mps)^2 temp_c", {"v_mps": 2, "f_acc_n": 2, "temp_c": 1}),
        ("(f_brake_n v_mps)^2 temp_c", {"v_mps": 2, "f_brake_n": 2, "temp_c": 1}),
        ("f_acc_n v_mps temp_c", {"v_mps": 1, "f_acc_n": 1, "temp_c": 1}),
        ("f_brake_n v_mps temp_c", {"v_mps": 1, "f_brake_n": 1, "temp_c": 1}),
    )
)

#: The EV's identification choices: standstill pairs (v < 2 m/s at either end; tanh(2/0.5) =
#: 0.9993, so above it the smoothing is negligible) are left out of the speed equation only —
#: SOC and temperature keep evolving at rest — and the physics library's power products.
#: The EV models' nonlinear surrogate library (what ``ltv`` predicts with unless told).
EV_DEFAULT_LIBRARY = "physics"
EV_FIT_HINTS = FitHints(exclusion=Exclusion("v_mps", 2.0, ("v_mps",)), product_features=PHYSICS_FEATURES)


def convection_features(params: EVParams) -> tuple:
    """The convection law of eq. (11) as physics features: h(v) and h(v)·T.

    ``h(v) = (v² + w²)^(exp/2)`` with the exponent (0.89) and the smoothing width of
    ``params`` — the real exponent, smooth at v = 0 as in :func:`thermal.convection_w_per_k`.
    ``h(v)·(T_amb − T)`` is a combination of the two (T enters centred). A degree-2
    polynomial can only approximate v^0.89 by v and v², which is where the temperature
    equation lost most of its accuracy.
    """
    smooth = (("v_mps", float(params.thermal.convection_exponent), float(params.smoothing.convection_speed_mps)),)
    return (
        ProductFeature("h(v_mps)", (), uncentred=("v_mps",), smooth=smooth),
        ProductFeature("h(v_mps) temp_c", (("temp_c", 1),), uncentred=("v_mps",), smooth=smooth),
    )


def ev_fit_hints(params: EVParams, has_temperature: bool) -> FitHints:
    """:data:`EV_FIT_HINTS`; a model with a battery temperature offers the convection features
    (:func:`convection_features`) as ``optional_features["convection"]``, which the
    ``physics-convection`` library adds. They are not in ``physics`` itself: measured on the
    noise benchmark's hidden runs (``benchmarks/bench_thermal_ablation.py``) they do not improve
    the temperature model (T full run 0.81 → 0.85 % noise-free, 2.07 → 3.43 % with realistic
    noise): the degree-2 polynomial's v, v², v·T already carry most of h(v)·(T_amb − T), and the
    near-collinear extra columns cost accuracy under noise."""
    if not has_temperature:
        return EV_FIT_HINTS
    return FitHints(
        exclusion=EV_FIT_HINTS.exclusion,
        product_features=PHYSICS_FEATURES,
        optional_features={"convection": convection_features(params)},
    )


_SCALES = {
    "s_m": 1000.0,
    "v_mps": 1.0,
    "soc_pct": 1.0,
    "temp_c": 10.0,
    "f_acc_n": 1000.0,
    "f_brake_n": 1000.0,
    "p_cool_w": 1000.0,
}


class EVModel(System):
    """Base class of the EV models: a :class:`~sindyc_ev.system.System` with EVParams.

    Parameters
    ----------
    params : EVParams, default=EVParams()
        Vehicle, battery and thermal parameters.
    """

    name: str = ""
    has_temperature: bool = False
    variable_resistance: bool = False

    def __init__(self, params: EVParams | Mapping | None = None):
        if params is None:
            params = EVParams()
        elif isinstance(params, Mapping):  # as saved (EVParams.to_dict): datasets, surrogates, metadata
            params = EVParams.from_dict(params)
        if not isinstance(params, EVParams):
            raise SystemDefinitionError(f"params must be an EVParams or its dict, got {type(params).__name__}")
        states = [("s_m", "m"), ("v_mps", "m/s"), ("soc_pct", "%")]
        inputs = [("f_acc_n", "N"), ("f_brake_n", "N")]
        state_bounds = {"v_mps": (0.0, 50.0), "soc_pct": (30.0, 100.0)}
        input_bounds = {"f_acc_n": (0.0, 15000.0), "f_brake_n": (0.0, 15000.0)}
        roles = {"position": "s_m", "speed": "v_mps", "soc": "soc_pct", "traction": "f_acc_n", "brake": "f_brake_n"}
        x0 = [0.0, 0.0, 90.0]
        if self.has_temperature:
            states.append(("temp_c", "°C"))
            inputs.append(("p_cool_w", "W"))
            state_bounds["temp_c"] = (10.0, 40.0)
            input_bounds["p_cool_w"] = (0.0, 1000.0)
            roles.update(temperature="temp_c", cooling="p_cool_w")
            x0.append(params.thermal.ambient_temp_c)
        names = [n for n, _ in states] + [n for n, _ in inputs]
        super().__init__(
            type(self).name,
            states,
            inputs,
            self._ev_rhs,
            params,
            input_bounds,
            state_bounds,
            x0,
            outputs=_AUX,
            output_fn=self._ev_aux,
            kinematics={"s_m": "v_mps"},
            ignorable=("s_m",),
            enforced_bounds={"v_mps": (0.0, None)},
            scales={k: v for k, v in _SCALES.items() if k in names},
            roles=roles,
            fit_hints=ev_fit_hints(params, self.has_temperature),
            default_library=EV_DEFAULT_LIBRARY,
            substeps=10,
            column_order=("s_m", "v_mps", "soc_pct", "f_acc_n", "f_brake_n")
            + (("temp_c", "p_cool_w") if self.has_temperature else ()),
            description=next(iter((type(self).__doc__ or "").strip().splitlines()), self.name),
            excitation=VEHICLE_EXCITATION,
        )

    # -- the equations, written once ------------------------------------------------------
    def _resistance(self, soc_pct, temp_c, p):
        if self.variable_resistance:
            return battery.rbatt_ohm(soc_pct, temp_c, p)
        return p.battery.resistance_ohm

    def _capacity(self, temp_c, p=None):
        p = self.params if p is None else p
        if self.variable_resistance:
            return battery.capacity_as(temp_c, p)
        return p.battery.capacity_as

    def _equations(self, x, u, p):
        """(derivatives, aux) for state rows ``x`` and input rows ``u`` (numpy or CasADi)."""
        v, soc = x[1], x[2]
        temp = x[3] if self.has_temperature else p.thermal.ambient_temp_c
        f_acc, f_brake = u[0], u[1]
        p_cool = u[2] if self.has_temperature else 0.0
        resistance = self._resistance(soc, temp, p)
        power = vehicle.battery_power_w(v, f_acc, f_brake, p) + p_cool
        current = battery.current_a(power, resistance, p)
        derivs = [
            v,
            vehicle.acceleration_mps2(v, f_acc, f_brake, p),
            battery.soc_rate_pct_per_s(current, self._capacity(temp, p)),
        ]
        if self.has_temperature:
            derivs.append(thermal.temp_rate_c_per_s(v, temp, current, resistance, p_cool, p))
        voc = p.battery.open_circuit_voltage_v
        aux = [power, current, resistance + 0.0 * v, voc * voc / (4.0 * resistance) + 0.0 * v]
        return derivs, aux

    def _ev_rhs(self, x, u, p):
        return self._equations(x, u, p)[0]

    def _ev_aux(self, x, u, p):
        return self._equations(x, u, p)[1]

    # -- EV conveniences ------------------------------------------------------------------
    def aux(self, x, u) -> dict[str, np.ndarray]:
        """Auxiliary signals: battery power (W), current (A), resistance (Ω), power limit (W)."""
        return self.output(x, u)

    @property
    def casadi_aux(self):
        """CasADi function ``aux(x, u) -> (battery_power_w, battery_current_a, resistance_ohm, power_limit_w)``."""
        return self.casadi_outputs

    def check_power(self, x, u) -> None:
        """Raise :class:`BatteryPowerError` if any sample asks more than the cell can give."""
        a = self.aux(x, u)
        power = np.atleast_1d(a["battery_power_w"])
        limit = np.atleast_1d(a["power_limit_w"])
        bad = np.flatnonzero(power > limit)
        if bad.size:
            i = bad[0]
            pw, lim = power[i], limit[i]
            raise BatteryPowerError(
                f"battery power {pw / 1e3:.1f} kW exceeds the cell limit V_oc²/(4R) = "
                f"{lim / 1e3:.1f} kW (sample {i}); the square root of eq. (3) would be "
                "negative. Reduce the traction force or speed, or the internal resistance."
            )

    def check_step(self, x, u) -> None:
        """The plant refuses an input that asks more battery power than the cell can deliver."""
        self.check_power(x, u)

    def step_checker(self):
        """:meth:`check_power` for one sample at a time (:class:`_PowerCheck`); ``check_step`` itself where a
        subclass or the object overrides ``check_step`` or ``check_power``."""
        own = type(self).check_step is EVModel.check_step and type(self).check_power is EVModel.check_power
        if not own or {"check_step", "check_power"} & set(vars(self)):
            return self.check_step
        check = _PowerCheck(self)
        return check if check.call is not None else self.check_step

    def battery_energy_wh(self, states) -> float:
        """Energy drawn from the battery along a state trajectory, in Wh (negative: charged).

        ``V_oc × charge``, the charge being ``Σ C_batt(T) · (SOC_k − SOC_{k+1}) / 100`` with
        C_batt at the interval's mean temperature (constant for the general and thermal
        models). This is the one definition every command reports.

        Parameters
        ----------
        states : array-like of shape (n_samples, n_states)
        """
        x = np.asarray(states, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_states or x.shape[0] < 1:
            raise SystemDefinitionError(f"states must have shape (n_samples, {self.n_states}), got {x.shape}")
        soc = x[:, self.states.soc_pct]
        if self.has_temperature:
            it = self.states.temp_c
            cap = self._capacity(0.5 * (x[1:, it] + x[:-1, it]))
        else:
            cap = self._capacity(None)
        charge_as = np.sum(cap * (soc[:-1] - soc[1:]) / 100.0)
        return float(self.params.battery.open_circuit_voltage_v * charge_as / 3600.0)

    def params_warning(self) -> str | None:
        """A warning when the parameters are the thesis car's (:class:`EVParams` defaults)."""
        if self.params == EVParams():
            return (
                "the vehicle parameters are the thesis car's (EVParams defaults): the Jacobian baseline "
                "linearises that car and the QP controller's energy weights use its parameters; give your "
                "vehicle's with --vehicle NAME, --params FILE.toml or --set vehicle.mass_kg=... "
                "(system.replace_params in Python)"
            )
        return None

    def default_x0(self, soc_pct: float = 90.0) -> np.ndarray:
        """Initial state at rest at s = 0, with the given SOC and T = T_amb."""
        x0 = self.x0.copy()
        x0[self.states.soc_pct] = soc_pct
        return x0

    def replace_params(self, params) -> EVModel:
        """The same model with other :class:`EVParams`."""
        return type(self)(params)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(power_reading={self.params.power_reading!r})"


class _PowerCheck:
    """:meth:`EVModel.check_power` of one sample: the battery power and its limit by the CasADi outputs on
    bound buffers (numpy's vectorised evaluation costs far more on one sample, and a simulation checks every
    step); a sample at or above ``1 - 1e-9`` of its limit, or not finite, is decided by ``check_power`` itself,
    so the decisions and the messages are its own."""

    def __init__(self, model: EVModel):
        from sindyc_ev.codegen import BufferedCall  # (CasADi on first use: a CLI's start-up imports this module)

        self.model, f = model, model.casadi_outputs
        names = list(model.outputs.names)
        self.x, self.u = np.zeros(model.n_states), np.zeros(model.n_inputs)
        self.out = [np.zeros(1) for _ in names]
        dense = (
            f.nnz_in(0) == self.x.size
            and f.nnz_in(1) == self.u.size
            and all(f.nnz_out(i) == 1 for i in range(len(names)))
        )
        self.call = BufferedCall(f, [self.x, self.u], self.out) if dense else None
        self.power, self.limit = self.out[names.index("battery_power_w")], self.out[names.index("power_limit_w")]

    def __call__(self, x, u) -> None:
        self.x[:] = x
        self.u[:] = u
        self.call()  # type: ignore[misc]  # (step_checker hands this object out only with a call)
        power, limit = self.power[0], self.limit[0]
        if not power <= limit - 1e-9 * abs(limit):
            self.model.check_power(x, u)


class GeneralModel(EVModel):
    """Longitudinal dynamics and battery SOC, eq. (5)."""

    name = "general"


class ThermalModel(EVModel):
    """Adds the battery temperature and forced cooling, eqs. (6)–(12)."""

    name = "thermal"
    has_temperature = True


class ThermalRbattModel(ThermalModel):
    """Thermal model with R_batt(SOC, T) of Table 2 and C_batt(T) of eq. (14)."""

    name = "thermal-rbatt"
    variable_resistance = True


#: Names of the EV models (the systems registered with ``tags={"vehicle"}``).
MODEL_NAMES = tuple(cls.name for cls in (GeneralModel, ThermalModel, ThermalRbattModel))


def make_model(name: str, params=None):
    """Build a registered system by name (the EV models: ``"general"``, ``"thermal"``, ``"thermal-rbatt"``).

    Same as :func:`sindyc_ev.systems.make_system`.
    """
    from sindyc_ev.systems import make_system

    return make_system(name, params)
