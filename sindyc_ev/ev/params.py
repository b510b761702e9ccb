"""Physical parameters of the thesis's electric vehicle, as frozen dataclasses.

Every field carries its SI unit in its name. Defaults are the thesis's values
(§3.1.1, §3.2.1, §3.3.1); where the thesis disagrees with itself the choice is
documented in ``docs/seed_fidelity.md``.

Examples
--------
>>> from sindyc_ev.ev.params import VehicleParams
>>> VehicleParams().effective_mass_kg
2228.04
>>> VehicleParams(mass_kg=-1.0)
Traceback (most recent call last):
...
sindyc_ev.errors.ParameterError: mass_kg must be > 0, got -1.0
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Literal

from sindyc_ev.errors import ParameterError

__all__ = [
    "VehicleParams",
    "BatteryParams",
    "ThermalParams",
    "RbattRegression",
    "SmoothingParams",
    "PowertrainParams",
    "EVParams",
    "PARAM_GROUPS",
]


def _number(value) -> bool:
    """A real number (``True`` is not a mass)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (_number(value) and math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be > 0, got {value!r}")


def _nonnegative(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (_number(value) and math.isfinite(value) and value >= 0):
            raise ParameterError(f"{name} must be >= 0, got {value!r}")


def _efficiency(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (_number(value) and 0 < value <= 1):
            raise ParameterError(f"{name} must be in (0, 1], got {value!r}")


def _finite(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (_number(value) and math.isfinite(value)):
            raise ParameterError(f"{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class VehicleParams:
    """Longitudinal dynamics, eq. (1).

    Parameters
    ----------
    mass_kg : float, default=2063.0
        Vehicle mass m.
    inertia_factor : float, default=1.08
        Effective mass factor, m_e = inertia_factor * m (rotating inertia, 7–9 %).
    rolling_coeff : float, default=0.011
        Rolling resistance coefficient C_r.
    road_angle_rad : float, default=0.0
        Road grade θ (positive uphill).
    frontal_area_m2 : float, default=2.22
        Projected frontal area A.
    drag_coeff : float, default=0.23
        Aerodynamic drag coefficient C_d.
    air_density_kgpm3 : float, default=1.293
        Air density ρ.
    gravity_mps2 : float, default=9.81
        Gravitational acceleration g.
    wheel_radius_m : float, default=0.13
        Wheel radius used to turn the thesis's torques into forces (Fig. 2).
    regen_efficiency : float, default=0.75
        Share η of braking power recovered into the battery, eq. (4). With a powertrain loss
        model (:class:`PowertrainParams`) it is the share of the braking force the motor carries
        (the rest is the friction brake); the motor's losses then come on top.
    road_load : {"cr_cd", "coastdown"}, default="cr_cd"
        Form of the resisting force: ``"cr_cd"`` is eq. (1), rolling resistance C_r·m·g·cos θ plus
        drag ½ρAC_d·v²; ``"coastdown"`` is the coast-down polynomial F = A + B·v + C·v² that the
        U.S. EPA and FASTSim use (it lumps tyres, bearings, drive-line drag and aerodynamics, as
        measured on the road), with the ``coastdown_*`` coefficients; C_r, A and C_d are then unused.
    coastdown_a_n : float, default=0.0
        Coast-down coefficient A of ``road_load="coastdown"`` (vanishes at rest like rolling resistance).
    coastdown_b_n_per_mps : float, default=0.0
        Coast-down coefficient B (times v, vanishes at rest).
    coastdown_c_n_per_mps2 : float, default=0.0
        Coast-down coefficient C (times v·|v|).
    """

    mass_kg: float = 2063.0
    inertia_factor: float = 1.08
    rolling_coeff: float = 0.011
    road_angle_rad: float = 0.0
    frontal_area_m2: float = 2.22
    drag_coeff: float = 0.23
    air_density_kgpm3: float = 1.293
    gravity_mps2: float = 9.81
    wheel_radius_m: float = 0.13
    regen_efficiency: float = 0.75
    road_load: Literal["cr_cd", "coastdown"] = "cr_cd"
    coastdown_a_n: float = 0.0
    coastdown_b_n_per_mps: float = 0.0
    coastdown_c_n_per_mps2: float = 0.0

    def __post_init__(self) -> None:
        _positive(
            self, "mass_kg", "frontal_area_m2", "drag_coeff", "air_density_kgpm3", "gravity_mps2", "wheel_radius_m"
        )
        _nonnegative(self, "rolling_coeff", "coastdown_a_n", "coastdown_c_n_per_mps2")
        _finite(self, "coastdown_b_n_per_mps")
        if self.road_load not in ("cr_cd", "coastdown"):
            raise ParameterError(f"road_load must be 'cr_cd' or 'coastdown', got {self.road_load!r}")
        if self.road_load == "coastdown" and not (self.coastdown_a_n > 0 or self.coastdown_c_n_per_mps2 > 0):
            raise ParameterError(
                "road_load = 'coastdown' needs coastdown_a_n or coastdown_c_n_per_mps2 > 0 "
                "(the coefficients of F = A + B·v + C·v²)"
            )
        _finite(self, "road_angle_rad")
        if not (isinstance(self.inertia_factor, (int, float)) and 1.0 <= self.inertia_factor < 2.0):
            raise ParameterError(f"inertia_factor must be in [1, 2), got {self.inertia_factor!r}")
        if abs(self.road_angle_rad) >= math.pi / 4:
            raise ParameterError(f"road_angle_rad must be within ±π/4, got {self.road_angle_rad!r}")
        _efficiency(self, "regen_efficiency")

    @property
    def effective_mass_kg(self) -> float:
        """Effective (inertial) mass m_e = inertia_factor · m."""
        return round(self.inertia_factor * self.mass_kg, 10)


@dataclass(frozen=True)
class BatteryParams:
    """Battery electrical model, eq. (3).

    Parameters
    ----------
    open_circuit_voltage_v : float, default=400.0
        Open-circuit voltage V_oc (constant).
    resistance_ohm : float, default=0.044
        Internal resistance R_batt of the general and thermal models.
    capacity_as : float, default=738000.0
        Charge capacity C_batt (205 A·h); nominal capacity C_nom of eq. (14).
    capacity_ref_temp_c : float, default=20.0
        Reference temperature T_ref of eq. (14).
    capacity_temp_coeff_per_k : float, default=0.01
        Capacity change per kelvin in eq. (14).
    """

    open_circuit_voltage_v: float = 400.0
    resistance_ohm: float = 0.044
    capacity_as: float = 738000.0
    capacity_ref_temp_c: float = 20.0
    capacity_temp_coeff_per_k: float = 0.01

    def __post_init__(self) -> None:
        _positive(self, "open_circuit_voltage_v", "resistance_ohm", "capacity_as")
        _finite(self, "capacity_ref_temp_c")
        _nonnegative(self, "capacity_temp_coeff_per_k")

    @property
    def max_power_w(self) -> float:
        """Largest power the cell can deliver at R = resistance_ohm: V_oc² / (4 R)."""
        return self.open_circuit_voltage_v**2 / (4.0 * self.resistance_ohm)


@dataclass(frozen=True)
class ThermalParams:
    """Lumped battery thermal model, eqs. (6)–(12).

    Parameters
    ----------
    battery_mass_kg : float, default=497.0
        Battery mass m_batt.
    specific_heat_jpkgk : float, default=1000.0
        Specific heat c_th; the heat capacity is C_th = m_batt · c_th.
    ambient_temp_c : float, default=25.0
        Ambient temperature T_amb.
    cooling_efficiency : float, default=0.75
        Heat removed per watt of electrical cooling power, E in Q = E · P_cool.
    battery_surface_m2 : float, default=2.0
        Surface A_batt exchanging heat with the air stream (Fig. 9).
    convection_coeff : float, default=2.38
        Prefactor of the convection law h = c · v^exp in W/(m²·K) with v in m/s, eq. (11).
    convection_exponent : float, default=0.89
        Exponent of the convection law, eq. (11).
    """

    battery_mass_kg: float = 497.0
    specific_heat_jpkgk: float = 1000.0
    ambient_temp_c: float = 25.0
    cooling_efficiency: float = 0.75
    battery_surface_m2: float = 2.0
    convection_coeff: float = 2.38
    convection_exponent: float = 0.89

    def __post_init__(self) -> None:
        _positive(self, "battery_mass_kg", "specific_heat_jpkgk", "battery_surface_m2", "convection_exponent")
        _nonnegative(self, "convection_coeff")
        _finite(self, "ambient_temp_c")
        _efficiency(self, "cooling_efficiency")

    @property
    def heat_capacity_jpk(self) -> float:
        """Lumped heat capacity C_th = m_batt · c_th."""
        return self.battery_mass_kg * self.specific_heat_jpkgk


@dataclass(frozen=True)
class RbattRegression:
    """Internal resistance R_batt(SOC, T) of Table 2 (thesis §3.3.1).

    ``R [mΩ] = c0 + c_soc·SOC + c_soc2·SOC² + c_t·T + c_t2·T²`` with SOC in
    percent and T in °C. The defaults are the table's coefficients, not the
    rounded ones of eq. (13).
    """

    intercept_mohm: float = 41.97782
    soc_mohm_per_pct: float = -0.16152
    soc2_mohm_per_pct2: float = 0.00221
    temp_mohm_per_k: float = -0.57257
    temp2_mohm_per_k2: float = 0.003275
    min_resistance_ohm: float = 1e-3

    def __post_init__(self) -> None:
        _finite(
            self, "intercept_mohm", "soc_mohm_per_pct", "soc2_mohm_per_pct2", "temp_mohm_per_k", "temp2_mohm_per_k2"
        )
        _positive(self, "min_resistance_ohm")


@dataclass(frozen=True)
class SmoothingParams:
    """Widths of the smooth forms that replace the thesis's non-smooth terms.

    Parameters
    ----------
    standstill_speed_mps : float, default=0.5
        Rolling resistance and the brake force are multiplied by
        tanh(v / standstill_speed_mps): they vanish at v = 0, so the vehicle
        never reverses, and are at 96 % of their value at 2 × this speed.
    convection_speed_mps : float, default=0.1
        v^0.89 is replaced by (v² + w²)^(0.89/2) with this width w, which is
        differentiable at v = 0 (a tiny floor, 0.13 of h's prefactor).
    """

    standstill_speed_mps: float = 0.5
    convection_speed_mps: float = 0.1

    def __post_init__(self) -> None:
        _positive(self, "standstill_speed_mps", "convection_speed_mps")


@dataclass(frozen=True)
class PowertrainParams:
    """Drive-train (motor + inverter) losses, auxiliary load and charger, beyond the thesis.

    The thesis's powertrain is lossless in traction and recovers the share η = regen_efficiency of
    braking power (its future work asks for "a model with the vehicle motor curves"). This group
    adds the standard loss model of an electric machine with a fixed reduction (Larminie & Lowry,
    *Electric Vehicle Technology Explained*, §7.2: copper losses ∝ torque², iron losses ∝ speed,
    a constant for the inverter and controller), written with the wheel force F_m the motor
    carries (F_acc − η·F_brake) and the speed v instead of torque and shaft speed, and made
    size-independent by the vehicle mass m (a machine's resistance falls and its iron mass grows
    with its rating, which grows with the vehicle's mass)::

        P_battery = F_m·v + copper_loss_s·F_m²/m + speed_loss_w_per_kg_mps·m·v + auxiliary_power_w (+ P_cool)

    All defaults are 0 (and ``charger_efficiency`` 1): the thesis's powertrain, unchanged.
    ``sindyc-ev validate-epa`` calibrates them on the EPA's dynamometer tests.

    Parameters
    ----------
    copper_loss_s : float, default=0.0
        Coefficient k_cu of the copper (Joule) loss k_cu·F_m²/m, in s (W per N²/kg).
    speed_loss_w_per_kg_mps : float, default=0.0
        Coefficient k_fe of the iron and friction loss k_fe·m·v, in W per (kg·m/s).
    auxiliary_power_w : float, default=0.0
        Constant electrical load (inverter, controller, 12-V systems), drawn also at rest.
    charger_efficiency : float, default=1.0
        Battery energy per unit of energy taken from the wall when recharging (wall energy =
        battery energy / charger_efficiency); used for EPA's wall-to-wheel figures only.
    """

    copper_loss_s: float = 0.0
    speed_loss_w_per_kg_mps: float = 0.0
    auxiliary_power_w: float = 0.0
    charger_efficiency: float = 1.0

    def __post_init__(self) -> None:
        _nonnegative(self, "copper_loss_s", "speed_loss_w_per_kg_mps", "auxiliary_power_w")
        _efficiency(self, "charger_efficiency")

    @property
    def lossless(self) -> bool:
        """True for the thesis's powertrain (no loss term is added to the battery power)."""
        return self.copper_loss_s == 0 and self.speed_loss_w_per_kg_mps == 0 and self.auxiliary_power_w == 0


PowerReading = Literal["eq5", "simulink"]


@dataclass(frozen=True)
class EVParams:
    """All parameters of one vehicle, plus modelling options.

    Parameters
    ----------
    vehicle, battery, thermal, rbatt, smoothing, powertrain : parameter groups
        See the classes of the same name.
    power_reading : {"eq5", "simulink"}, default="eq5"
        How the battery's mechanical power is computed. ``"eq5"`` (default,
        physically sound): P = F_acc·v − η·F_brake·v, as eq. (5). ``"simulink"``:
        the thesis's Simulink blocks (Figs. 2, 4, 8) multiply the force per
        *effective* mass by the *bare* mass, so P = (m/m_e)·(F_acc·v − η·F_brake·v);
        this reading reproduces the thesis's reported SOC values.
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    thermal: ThermalParams = field(default_factory=ThermalParams)
    rbatt: RbattRegression = field(default_factory=RbattRegression)
    smoothing: SmoothingParams = field(default_factory=SmoothingParams)
    powertrain: PowertrainParams = field(default_factory=PowertrainParams)
    power_reading: PowerReading = "eq5"

    def __post_init__(self) -> None:
        for f, cls in PARAM_GROUPS.items():
            if not isinstance(getattr(self, f), cls):
                raise ParameterError(f"{f} must be a {cls.__name__}, got {type(getattr(self, f)).__name__}")
        if self.power_reading not in ("eq5", "simulink"):
            raise ParameterError(f"power_reading must be 'eq5' or 'simulink', got {self.power_reading!r}")

    def to_dict(self) -> dict:
        """Nested plain dictionary (JSON-serialisable)."""
        out: dict = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if hasattr(value, "__dataclass_fields__"):
                out[f.name] = {g.name: getattr(value, g.name) for g in fields(value)}
            else:
                out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict) -> EVParams:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        groups = PARAM_GROUPS
        if not isinstance(data, Mapping):
            raise ParameterError(f"parameters must be a table of groups, got {type(data).__name__}")
        kwargs = {}
        for key, value in data.items():
            if key in groups:
                if not isinstance(value, Mapping):
                    raise ParameterError(f"parameter group {key!r} must be a table, got {value!r}")
                known = {g.name for g in fields(groups[key])}
                unknown = set(value) - known
                if unknown:
                    raise ParameterError(f"unknown {key} parameter(s) {sorted(unknown)}; valid: {sorted(known)}")
                kwargs[key] = groups[key](**value)
            elif key == "power_reading":
                kwargs[key] = value
            else:
                raise ParameterError(f"unknown parameter group {key!r}; valid: {sorted(groups) + ['power_reading']}")
        return cls(**kwargs)

    def replace(self, **changes) -> EVParams:
        """Copy with some parameters changed.

        Keys are group names (a group object, or a dict of that group's fields to change),
        ``power_reading``, or any field by its flat name (``mass_kg``, ``resistance_ohm``…; every
        field name is unique across the groups) or as ``"group.field"`` through
        ``**{"battery.resistance_ohm": 0.05}``.

        >>> EVParams().replace(mass_kg=1600.0, resistance_ohm=0.05).vehicle.mass_kg
        1600.0
        >>> EVParams().replace(mas_kg=1.0)
        Traceback (most recent call last):
        ...
        sindyc_ev.errors.ParameterError: unknown parameter 'mas_kg'; did you mean mass_kg?
        """
        groups: dict = {}
        top: dict = {}
        for key, value in changes.items():
            if key in PARAM_GROUPS and not isinstance(value, Mapping):
                top[key] = value
                continue
            if key in PARAM_GROUPS:
                for name, v in value.items():
                    groups.setdefault(key, {})[_field_of(f"{key}.{name}")[1]] = v
                continue
            if key == "power_reading":
                top[key] = value
                continue
            group, name = _field_of(key)
            groups.setdefault(group, {})[name] = value
        for group, fields_ in groups.items():
            base = top.get(group, getattr(self, group))
            top[group] = replace(base, **fields_)
        return replace(self, **top)


#: The parameter groups of :class:`EVParams` (also the TOML sections), in file order.
PARAM_GROUPS = {
    "vehicle": VehicleParams,
    "battery": BatteryParams,
    "thermal": ThermalParams,
    "rbatt": RbattRegression,
    "smoothing": SmoothingParams,
    "powertrain": PowertrainParams,
}

#: Flat field name -> group (field names are unique across groups; checked here once).
_FLAT = {}
for _group, _cls in PARAM_GROUPS.items():
    for _f in fields(_cls):
        assert _f.name not in _FLAT, f"parameter name {_f.name} is in two groups"
        _FLAT[_f.name] = _group


def _field_of(key: str) -> tuple[str, str]:
    """``"mass_kg"`` or ``"vehicle.mass_kg"`` -> ``("vehicle", "mass_kg")`` (a clear error otherwise)."""
    import difflib

    group, dot, name = key.rpartition(".")
    if dot and group not in PARAM_GROUPS:
        raise ParameterError(f"unknown parameter group {group!r} in {key!r}; groups: {', '.join(PARAM_GROUPS)}")
    if name not in _FLAT or (dot and _FLAT[name] != group):
        pool = [f.name for f in fields(PARAM_GROUPS[group])] if dot else list(_FLAT)
        close = difflib.get_close_matches(name, pool, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; valid: {', '.join(sorted(pool))}"
        raise ParameterError(f"unknown parameter {key!r}{hint}")
    return _FLAT[name], name
