"""The thesis's vehicle model held against real cars: EPA dynamometer tests predicted, and the
powertrain calibrated on them.

Every EPA test (:mod:`.fleet`) gives a vehicle's test weight and coast-down road load
F = A + B·v + C·v² and its measured energy consumption on a cycle (UDDS or Highway), as AC
energy from the wall per km. The prediction drives the cycle exactly on the project's own plant
model (:class:`~sindyc_ev.ev.models.GeneralModel` with ``road_load="coastdown"``) and
integrates the battery's energy ``V_oc·∫I dt`` (Joule loss included) with the drive-train loss
model of :class:`~sindyc_ev.ev.params.PowertrainParams`; the wall energy is the battery energy over
the charger efficiency.

Calibration is identification on real data: the powertrain parameters shared by the fleet
(copper loss, speed-proportional loss, auxiliary power, regenerative share of braking) are fitted
by nonlinear least squares (:func:`scipy.optimize.least_squares`, trust-region reflective,
bounds) on the relative errors of the calibration vehicles, with standard errors from the
Jacobian's covariance ``s²(JᵀJ)⁻¹``, and scored on held-out manufacturers.

Why the driving is written here and not with :func:`~sindyc_ev.ev.baseline.drive_cycle_exactly`:
that function bisects on CasADi maps per test, and the fit needs every test's energy many
times. The speed dynamics do not depend on the powertrain, so the cycle is driven once per
vehicle (a vectorised bracketed root find, :func:`scipy.optimize.elementwise.find_root`, of the
plant's own numpy step), the states at every RK4 sub-step are kept as quadrature nodes, and each
energy evaluation is the model's own battery power and current functions at the nodes,
integrated with Simpson's rule (timings: ``benchmarks/bench_epa.py``, ``docs/real_vehicles.md``).

Examples
--------
>>> from sindyc_ev.ev.epa import epa_tests_of
>>> from sindyc_ev.ev.epa.calibration import THESIS_POWERTRAIN, predict_test
>>> test = epa_tests_of("Tesla Model 3 Long Range AWD")[0]
>>> wh_per_km = predict_test(test, THESIS_POWERTRAIN)
>>> bool(0.4 * test.measured_wh_per_km < wh_per_km < test.measured_wh_per_km)
True
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.ev.params import EVParams, PowertrainParams

__all__ = [
    "PowertrainCalibration",
    "THESIS_POWERTRAIN",
    "FLEET_POWERTRAIN",
    "CHARGER_EFFICIENCY",
    "FITTED",
    "TARGETS",
    "TraceNodes",
    "drive_trace",
    "battery_energy_wh",
    "epa_params",
    "predict_test",
    "calibrate",
    "calibrate_vehicle",
    "CalibrationResult",
    "default_holdout",
    "error_table",
    "validate_epa",
    "EPAValidation",
    "vehicle_params",
]


@dataclass(frozen=True)
class PowertrainCalibration:
    """The powertrain parameters the EPA fit estimates (plus the fixed charger efficiency).

    Parameters
    ----------
    copper_loss_s : float
        k_cu of the copper loss k_cu·F_m²/m (see :class:`~sindyc_ev.ev.params.PowertrainParams`).
    speed_loss_w_per_kg_mps : float
        k_fe of the speed-proportional loss k_fe·m·v.
    auxiliary_power_w : float
        Constant electrical load.
    regen_share : float
        Share of the braking force carried by the motor (``VehicleParams.regen_efficiency``).
    charger_efficiency : float
        Battery energy per wall energy when recharging; not fitted (see :func:`calibrate`).
    """

    copper_loss_s: float = 0.0
    speed_loss_w_per_kg_mps: float = 0.0
    auxiliary_power_w: float = 0.0
    regen_share: float = 0.75
    charger_efficiency: float = 1.0

    def powertrain(self) -> PowertrainParams:
        """As :class:`~sindyc_ev.ev.params.PowertrainParams`."""
        return PowertrainParams(
            copper_loss_s=self.copper_loss_s,
            speed_loss_w_per_kg_mps=self.speed_loss_w_per_kg_mps,
            auxiliary_power_w=self.auxiliary_power_w,
            charger_efficiency=self.charger_efficiency,
        )

    def to_dict(self) -> dict:
        return asdict(self)


#: The thesis's powertrain: no drive-train losses, 75 % of braking power recovered, wall = battery.
THESIS_POWERTRAIN = PowertrainCalibration()

#: Parameters fitted, in the order of the least-squares vector, with their bounds.
FITTED = ("copper_loss_s", "speed_loss_w_per_kg_mps", "auxiliary_power_w", "regen_share")
_BOUNDS = {
    "copper_loss_s": (0.0, 10.0),
    "speed_loss_w_per_kg_mps": (0.0, 5.0),
    "auxiliary_power_w": (0.0, 3000.0),
    "regen_share": (0.0, 1.0),
}
_X0 = {"copper_loss_s": 0.1, "speed_loss_w_per_kg_mps": 0.1, "auxiliary_power_w": 300.0, "regen_share": 0.8}

#: Charger (AC wall to battery) efficiency of the prediction: a level-2 charger and the battery's
#: charging losses, about 0.85–0.92 in published measurements; fixed, because on two cycles it is
#: not separable from a drive-train loss that scales with the energy (see docs/real_vehicles.md).
CHARGER_EFFICIENCY = 0.88


def epa_params(test, calibration: PowertrainCalibration = THESIS_POWERTRAIN, base: EVParams | None = None) -> EVParams:
    """The parameters of the tested vehicle: coast-down road load, test weight, ``calibration``'s powertrain.

    The dynamometer simulates the equivalent test weight as inertia, so ``inertia_factor = 1``
    and the mass is the test weight; the rest (battery, thermal, smoothing) are ``base``'s
    (default the thesis's car).
    """
    base = EVParams() if base is None else base
    return base.replace(
        road_load="coastdown",
        coastdown_a_n=test.road_load_a_n,
        coastdown_b_n_per_mps=test.road_load_b_n_per_mps,
        coastdown_c_n_per_mps2=test.road_load_c_n_per_mps2,
        mass_kg=test.test_weight_kg,
        inertia_factor=1.0,
        regen_efficiency=calibration.regen_share,
        powertrain=calibration.powertrain(),
    )


@dataclass(frozen=True, eq=False)
class TraceNodes:
    """A cycle driven exactly on the plant: quadrature nodes of its battery energy.

    Attributes
    ----------
    states, inputs : ndarray of shape (M, n_states), (M, n_inputs)
        At every RK4 sub-step boundary of every interval (inputs held over each interval).
    weights_s : ndarray of shape (M,)
        Composite Simpson weights over each interval's sub-steps, in s.
    distance_m : float
    max_speed_error_mps : float
        Largest |v − v_cycle| at the interval ends (the stops that tanh(v/0.5) reaches only
        asymptotically).
    """

    states: np.ndarray
    inputs: np.ndarray
    weights_s: np.ndarray
    distance_m: float
    max_speed_error_mps: float


def drive_trace(model, cycle, *, substeps: int = 10, max_force_n: float | None = None) -> TraceNodes:
    """Drive ``cycle`` exactly on ``model`` (an EV model): one held net force per interval.

    Each interval starts at the cycle's speed; the force that carries the plant's own step
    (``model.step``, ``substeps`` RK4 sub-steps) to the next speed is found by a bracketed root
    find on all intervals at once; where even ``±max_force_n`` (default: the model's bounds of
    traction and brake) cannot reach it (a stop, which the tanh standstill factor reaches only
    asymptotically), the bound is used, and at rest with nothing to do the force is 0. Restarting
    every interval at the cycle's speed keeps the speed exact at every sample; the energy agrees
    with :func:`~sindyc_ev.ev.baseline.drive_cycle_exactly` (which rolls the few mm/s left
    at a stop forward) within 0.3 % on UDDS and 0.02 % on Highway. The nodes are each interval's start, middle and end
    (the plant's own sub-steps, ``substeps`` even), for Simpson's rule: the integrand is smooth
    inside an interval (the input is held), so three nodes integrate the energy to about 1e-6.
    """
    from scipy.optimize.elementwise import find_root

    from sindyc_ev.ev.roles import VehicleSignals

    if substeps < 2 or substeps % 2:
        raise UsageError(f"substeps must be even and >= 2, got {substeps}")
    sig = VehicleSignals.of(model)
    v = np.asarray(cycle.speed_mps, dtype=float)
    dt = float(cycle.dt_s)
    n = v.size - 1
    x_start = np.tile(model.default_x0(), (n, 1))
    x_start[:, sig.speed] = v[:-1]

    def inputs_of(net_n):
        u = np.zeros((np.size(net_n), model.n_inputs))
        u[:, sig.traction] = np.maximum(net_n, 0.0)
        u[:, sig.brake] = np.maximum(-net_n, 0.0)
        return u

    def speed_after(net_n, v0):
        x = np.tile(model.default_x0(), (np.size(net_n), 1))
        x[:, sig.speed] = v0
        return model.step(x, inputs_of(np.atleast_1d(net_n)), dt, substeps)[:, sig.speed]

    if max_force_n is None:
        brake_max = model.input_bounds[sig.names["brake"]][1]
        traction_max = model.input_bounds[sig.names["traction"]][1]
    else:
        brake_max = traction_max = float(max_force_n)
    lo, hi = np.full(n, -brake_max), np.full(n, traction_max)
    v_lo, v_hi = speed_after(lo, v[:-1]), speed_after(hi, v[:-1])
    target = np.clip(v[1:], v_lo, v_hi)
    inside = (target > v_lo) & (target < v_hi)
    net = np.where(v_hi - v_lo <= 0.0, 0.0, np.where(target <= v_lo, lo, hi))
    if inside.any():
        res = find_root(
            lambda f, v0, vt: speed_after(f, v0) - vt,
            (lo[inside], hi[inside]),
            args=(v[:-1][inside], target[inside]),
            tolerances={"xatol": 1e-7, "xrtol": 0.0},
        )
        net[inside] = res.x
    u = inputs_of(net)
    x_mid = model.step(x_start, u, 0.5 * dt, substeps // 2)
    x_end = model.step(x_mid, u, 0.5 * dt, substeps // 2)
    xs = np.stack([x_start, x_mid, x_end], axis=1)  # (n, 3, n_states)
    w = np.array([1.0, 4.0, 1.0]) * dt / 6.0
    return TraceNodes(
        states=xs.reshape(-1, model.n_states),
        inputs=np.repeat(u, 3, axis=0),
        weights_s=np.tile(w, n),
        distance_m=float(np.sum(x_end[:, sig.position] - x_start[:, sig.position])),
        max_speed_error_mps=float(np.max(np.abs(x_end[:, sig.speed] - v[1:]))),
    )


def battery_energy_wh(params: EVParams, nodes: TraceNodes) -> float:
    """Battery energy ``V_oc·∫I dt`` along ``nodes`` with the general model's own equations, in Wh.

    The battery power and current are :func:`sindyc_ev.ev.physics.longitudinal.battery_power_w` and
    :func:`sindyc_ev.ev.physics.battery.current_a`, the functions the model's right-hand side is
    written with, called directly (building a model per evaluation would triple the fit's time).
    """
    current = _current_a(params, nodes.states[:, 1], nodes.inputs[:, 0], nodes.inputs[:, 1])
    return float(params.battery.open_circuit_voltage_v * np.dot(nodes.weights_s, current) / 3600.0)


def _current_a(params, v_mps, f_acc_n, f_brake_n):
    """Battery current at the nodes: the model's battery power, then its current of eq. (3)."""
    from sindyc_ev.ev.physics import battery
    from sindyc_ev.ev.physics import longitudinal as vehicle

    power = vehicle.battery_power_w(v_mps, f_acc_n, f_brake_n, params)
    return battery.current_a(power, params.battery.resistance_ohm, params)


@functools.lru_cache(maxsize=512)
def _nodes_of(test) -> TraceNodes:
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.models import make_model

    return drive_trace(make_model("general", epa_params(test)), load_cycle(test.cycle_name))


def predict_test(test, calibration: PowertrainCalibration) -> float:
    """Predicted wall energy of an EPA test, in Wh per km."""
    nodes = _nodes_of(test)
    wall_wh = battery_energy_wh(epa_params(test, calibration), nodes) / calibration.charger_efficiency
    return wall_wh / (nodes.distance_m / 1000.0)


class _Fleet:
    """All tests' nodes in one array, so that a residual vector is one vectorised evaluation.

    The battery power and current are the model's own functions
    (:func:`sindyc_ev.ev.physics.longitudinal.battery_power_w`, :func:`sindyc_ev.ev.physics.battery.current_a`),
    called with a parameter view whose mass is the per-node array of the tests' masses: the only
    parameter of the power equations that differs between the vehicles (the road load enters
    through the driven nodes, which do not depend on the powertrain). Same numbers as
    :func:`predict_test` (``tests/ev/epa/test_calibration.py`` checks it), without the per-test
    parameter objects of a loop (``benchmarks/bench_epa.py`` times both).
    """

    def __init__(self, tests):
        nodes = [_nodes_of(t) for t in tests]
        self.v = np.concatenate([n.states[:, 1] for n in nodes])
        self.f_acc = np.concatenate([n.inputs[:, 0] for n in nodes])
        self.f_brake = np.concatenate([n.inputs[:, 1] for n in nodes])
        self.w = np.concatenate([n.weights_s for n in nodes])
        self.mass = np.concatenate([np.full(n.weights_s.size, t.test_weight_kg) for n, t in zip(nodes, tests)])
        self.starts = np.cumsum([0] + [n.weights_s.size for n in nodes[:-1]])
        self.km = np.array([n.distance_m / 1000.0 for n in nodes])
        self.base = epa_params(tests[0])

    def wh_per_km(self, calibration: PowertrainCalibration) -> np.ndarray:
        from types import SimpleNamespace

        p = self.base.replace(regen_efficiency=calibration.regen_share, powertrain=calibration.powertrain())
        view = SimpleNamespace(
            vehicle=SimpleNamespace(
                mass_kg=self.mass,
                regen_efficiency=p.vehicle.regen_efficiency,
                effective_mass_kg=self.mass * p.vehicle.inertia_factor,
            ),
            smoothing=p.smoothing,
            powertrain=p.powertrain,
            power_reading=p.power_reading,
            battery=p.battery,
        )
        current = _current_a(view, self.v, self.f_acc, self.f_brake)
        wh = p.battery.open_circuit_voltage_v * np.add.reduceat(self.w * current, self.starts) / 3600.0
        return wh / calibration.charger_efficiency / self.km


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A fitted powertrain.

    Attributes
    ----------
    calibration : PowertrainCalibration
    standard_errors : dict
        Standard error of each fitted parameter, ``sqrt(diag(s²·(JᵀJ)⁻¹))`` with
        ``s² = Σr²/(n − p)`` (relative residuals, Jacobian at the optimum).
    correlation : ndarray of shape (p, p)
    n_tests : int
    rms_relative_error : float
    status : str
        The optimiser's message.
    at_bound : tuple of str
        Parameters that ended on a bound (their standard error, from the unconstrained
        covariance, does not describe them).
    """

    calibration: PowertrainCalibration
    standard_errors: dict
    correlation: np.ndarray
    n_tests: int
    rms_relative_error: float
    status: str
    at_bound: tuple = ()

    def to_dict(self) -> dict:
        return {
            "parameters": {k: getattr(self.calibration, k) for k in FITTED},
            "standard_errors": dict(self.standard_errors),
            "fixed": {"charger_efficiency": self.calibration.charger_efficiency},
            "correlation": {"names": list(FITTED), "matrix": np.round(self.correlation, 4).tolist()},
            "n_tests": self.n_tests,
            "rms_relative_error": self.rms_relative_error,
            "status": self.status,
            "at_bound": list(self.at_bound),
            "estimator": "scipy.optimize.least_squares (trf, bounds) on the relative errors "
            "predicted/measured − 1; standard errors from s²·(JᵀJ)⁻¹",
        }


def _calibration_of(theta, charger_efficiency: float) -> PowertrainCalibration:
    return PowertrainCalibration(**dict(zip(FITTED, map(float, theta))), charger_efficiency=charger_efficiency)


def calibrate(
    tests,
    *,
    charger_efficiency: float = CHARGER_EFFICIENCY,
    fixed: dict | None = None,
    start: PowertrainCalibration | None = None,
) -> CalibrationResult:
    """Fit the shared powertrain parameters to ``tests`` (nonlinear least squares).

    Parameters
    ----------
    tests : sequence of EPATest
        With measured energy (``has_energy``).
    charger_efficiency : float, default=CHARGER_EFFICIENCY
        Fixed, not fitted (see :data:`CHARGER_EFFICIENCY`).
    fixed : dict, optional
        Parameters of :data:`FITTED` to hold at a value instead of fitting them.
    start : PowertrainCalibration, optional
        Starting point (default: a generic one); the optimum does not depend on it.

    Returns
    -------
    CalibrationResult
    """
    from scipy.optimize import least_squares

    tests = [t for t in tests if t.has_energy]
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed) - set(FITTED))
    if unknown:
        raise UsageError(f"cannot fix {unknown}; the fitted parameters are {', '.join(FITTED)}")
    free = [k for k in FITTED if k not in fixed]
    if len(tests) <= len(free):
        raise UsageError(f"{len(tests)} tests cannot calibrate {len(free)} parameters; give more vehicles")
    measured = np.array([t.measured_wh_per_km for t in tests])
    fleet = _Fleet(tests)

    def full(theta):
        values = dict(fixed)
        values.update(zip(free, theta))
        return _calibration_of([values[k] for k in FITTED], charger_efficiency)

    def residuals(theta):
        return fleet.wh_per_km(full(theta)) / measured - 1.0

    lo = [_BOUNDS[k][0] for k in free]
    hi = [_BOUNDS[k][1] for k in free]
    x0 = [
        float(np.clip(getattr(start, k), lo_k + 1e-9, hi_k)) if start is not None else _X0[k]
        for k, lo_k, hi_k in zip(free, lo, hi)
    ]
    sol = least_squares(residuals, x0, bounds=(lo, hi), x_scale="jac", method="trf", ftol=1e-10, xtol=1e-10)
    n, p = len(tests), len(free)
    s2 = float(sol.fun @ sol.fun) / (n - p)
    jtj = sol.jac.T @ sol.jac
    cov = s2 * np.linalg.pinv(jtj)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    corr = cov / np.outer(np.where(se > 0, se, 1.0), np.where(se > 0, se, 1.0))
    at_bound = tuple(k for k, v, a, b in zip(free, sol.x, lo, hi) if min(v - a, b - v) <= 1e-6 * (b - a))
    return CalibrationResult(
        calibration=full(sol.x),
        standard_errors={k: float(e) for k, e in zip(free, se)},
        correlation=corr,
        n_tests=n,
        rms_relative_error=float(np.sqrt(np.mean(sol.fun**2))),
        status=str(sol.message),
        at_bound=at_bound,
    )


# -- per-vehicle calibration -----------------------------------------------------------------
#: The one parameter a vehicle's own calibration fits (the others stay at the fleet's values):
#: the speed-proportional loss, which carries most of a drive-train's individual efficiency
#: (on the fleet it predicts one procedure from the other better than the copper loss, the
#: auxiliary power or the regenerative share; see docs/real_vehicles.md).
PER_VEHICLE_PARAMETER = "speed_loss_w_per_kg_mps"


def calibrate_vehicle(tests, fleet: PowertrainCalibration) -> PowertrainCalibration:
    """``fleet`` with :data:`PER_VEHICLE_PARAMETER` fitted to one vehicle's ``tests`` (least squares)."""
    from dataclasses import replace as dc_replace

    from scipy.optimize import least_squares

    tests = [t for t in tests if t.has_energy]
    if not tests:
        raise UsageError("a vehicle's calibration needs at least one test with a measured energy")
    measured = np.array([t.measured_wh_per_km for t in tests])
    lo, hi = _BOUNDS[PER_VEHICLE_PARAMETER]

    def residuals(q):
        cal = dc_replace(fleet, **{PER_VEHICLE_PARAMETER: float(q[0])})
        return np.array([predict_test(t, cal) for t in tests]) / measured - 1.0

    start = min(max(getattr(fleet, PER_VEHICLE_PARAMETER), lo + 1e-3), hi)
    sol = least_squares(residuals, [start], bounds=([lo], [hi]), method="trf")
    return dc_replace(fleet, **{PER_VEHICLE_PARAMETER: float(sol.x[0])})


# -- the validation -----------------------------------------------------------------------------
def default_holdout(makes) -> tuple[str, ...]:
    """The fixed split of ``validate-epa`` without ``--holdout``: every fourth make in alphabetical
    order, starting with the third (about a quarter of the fleet)."""
    return tuple(sorted(set(makes), key=str.lower)[2::4])


def _stats(errors_pct) -> dict:
    e = np.asarray(errors_pct, dtype=float)
    if e.size == 0:
        return {"n": 0, "median_abs_error_pct": None, "p90_abs_error_pct": None, "median_error_pct": None}
    return {
        "n": int(e.size),
        "median_abs_error_pct": float(np.median(np.abs(e))),
        "p90_abs_error_pct": float(np.percentile(np.abs(e), 90)),
        "median_error_pct": float(np.median(e)),
    }


def error_table(rows, column: str = "error_pct", where=None) -> dict:
    """``{"udds": stats, "highway": stats}`` of ``rows`` (dicts of validation.csv) selected by ``where``."""
    return {
        proc: _stats([r[column] for r in rows if r["procedure"] == proc and (where is None or where(r))])
        for proc in ("udds", "highway")
    }


@dataclass(frozen=True, eq=False)
class EPAValidation:
    """What ``sindyc-ev validate-epa`` writes.

    Attributes
    ----------
    rows : list of dict
        One per test with a measured energy: the columns of ``validation.csv``.
    summary : dict
        ``summary.json``.
    fit : CalibrationResult
        The fleet calibration on the calibration makes.
    """

    rows: list
    summary: dict
    fit: CalibrationResult


#: Targets of the model against held-out vehicles (issue 11).
TARGETS = {"median_abs_error_pct": 5.0, "p90_abs_error_pct": 10.0}


def validate_epa(
    holdout=None,
    *,
    tests=None,
    per_vehicle: bool = True,
    cross_validate: bool = True,
    charger_efficiency: float = CHARGER_EFFICIENCY,
    progress=None,
) -> EPAValidation:
    """Calibrate the powertrain on part of the fleet and score it on the held-out manufacturers.

    Parameters
    ----------
    holdout : sequence of str, optional
        Makes kept out of the calibration (case-insensitive); default :func:`default_holdout`.
    tests : sequence of EPATest, optional
        Default: every shipped test.
    per_vehicle : bool, default=True
        Also each vehicle's own calibration (:func:`calibrate_vehicle`) fitted on one procedure
        and scored on the other (columns ``per_vehicle_*``, ``summary["per_vehicle"]``).
    cross_validate : bool, default=True
        Also leave-one-make-out: every make held out once (``summary["leave_one_make_out"]``),
        which does not depend on the choice of the split.
    charger_efficiency : float, default=CHARGER_EFFICIENCY
    progress : callable, optional
        Called with a short message before each stage.
    """
    from sindyc_ev.ev.epa import load_epa_tests

    say = progress or (lambda msg: None)
    all_tests = tuple(load_epa_tests() if tests is None else tests)
    usable = [t for t in all_tests if t.has_energy]
    excluded = [
        {
            "vehicle": t.vehicle,
            "procedure": t.procedure,
            "test_number": t.test_number,
            "reason": t.note or "no measured energy",
        }
        for t in all_tests
        if not t.has_energy
    ]
    makes = sorted({t.make for t in usable}, key=str.lower)
    by_key = {m.lower(): m for m in makes}
    if holdout is None:
        held = set(default_holdout(makes))
        split_rule = "default: every fourth make in alphabetical order, starting with the third"
    else:
        names = [h.strip() for h in holdout if h.strip()]
        unknown = [h for h in names if h.lower() not in by_key]
        if unknown:
            raise UsageError(f"--holdout names unknown make(s) {unknown}; makes: {', '.join(makes)}")
        held = {by_key[h.lower()] for h in names}
        split_rule = "--holdout"
    if not held or held == set(makes):
        raise UsageError("--holdout must keep at least one make out of the calibration and leave at least one in it")
    say(f"driving {len(usable)} tests on the plant model")
    for t in usable:
        _nodes_of(t)
    calibration_tests = [t for t in usable if t.make not in held]
    say(f"calibrating on {len(calibration_tests)} tests of {len(makes) - len(held)} makes")
    fit = calibrate(calibration_tests, charger_efficiency=charger_efficiency)
    thesis = THESIS_POWERTRAIN
    rows = []
    for t in usable:
        pred = predict_test(t, fit.calibration)
        th = predict_test(t, thesis)
        rows.append(
            {
                "vehicle": t.vehicle,
                "make": t.make,
                "procedure": t.procedure,
                "split": "heldout" if t.make in held else "calibration",
                "measured_wh_per_km": t.measured_wh_per_km,
                "predicted_wh_per_km": pred,
                "error_pct": 100.0 * (pred / t.measured_wh_per_km - 1.0),
                "thesis_predicted_wh_per_km": th,
                "thesis_error_pct": 100.0 * (th / t.measured_wh_per_km - 1.0),
                "test_number": t.test_number,
                "test_weight_kg": t.test_weight_kg,
            }
        )
    summary = {
        "heldout": error_table(rows, where=lambda r: r["split"] == "heldout"),
        "calibration": error_table(rows, where=lambda r: r["split"] == "calibration"),
        "thesis_powertrain": error_table(rows, "thesis_error_pct", where=lambda r: r["split"] == "heldout"),
        "thesis_powertrain_all_tests": error_table(rows, "thesis_error_pct"),
        "heldout_makes": sorted(held, key=str.lower),
        "calibration_makes": [m for m in makes if m not in held],
        "split_rule": split_rule,
        "calibrated_parameters": fit.to_dict(),
        "thesis_parameters": thesis.to_dict(),
        "targets": {"heldout": dict(TARGETS)},
        "n_tests": len(rows),
        "excluded": excluded,
        "model": "general model, road_load='coastdown' (EPA target coefficients), mass = equivalent test weight, "
        "inertia_factor = 1, cycle driven exactly (drive_trace), battery energy V_oc·∫I dt, wall energy = "
        "battery energy / charger_efficiency",
    }
    if cross_validate:
        say(f"leave-one-make-out over {len(makes)} makes")
        lomo = {}
        for m in makes:
            f = calibrate(
                [t for t in usable if t.make != m], charger_efficiency=charger_efficiency, start=fit.calibration
            )
            for r, t in zip(rows, usable):
                if t.make == m:
                    lomo[id(r)] = 100.0 * (predict_test(t, f.calibration) / t.measured_wh_per_km - 1.0)
        for r in rows:
            r["lomo_error_pct"] = lomo[id(r)]
        summary["leave_one_make_out"] = error_table(rows, "lomo_error_pct")
    if per_vehicle:
        say("per-vehicle calibration (one procedure predicts the other)")
        by_vehicle: dict = {}
        for r, t in zip(rows, usable):
            by_vehicle.setdefault(t.vehicle, []).append((r, t))
        for items in by_vehicle.values():
            for r, t in items:
                other = [u for _, u in items if u.procedure != t.procedure]
                if not other:
                    r["per_vehicle_error_pct"] = float("nan")
                    continue
                own = calibrate_vehicle(other, fit.calibration)
                r["per_vehicle_error_pct"] = 100.0 * (predict_test(t, own) / t.measured_wh_per_km - 1.0)
        summary["per_vehicle"] = error_table(
            rows, "per_vehicle_error_pct", where=lambda r: np.isfinite(r.get("per_vehicle_error_pct", np.nan))
        )
        summary["per_vehicle"]["method"] = (
            f"{PER_VEHICLE_PARAMETER} fitted on the vehicle's other procedure, the "
            "other parameters at the fleet calibration's values"
        )
    return EPAValidation(rows=rows, summary=summary, fit=fit)


# -- presets ---------------------------------------------------------------------------------------
#: The fleet's powertrain: :func:`calibrate` on every shipped test with a measured energy
#: (``tests/ev/epa/test_calibration.py`` re-derives it). What ``--vehicle`` starts from.
FLEET_POWERTRAIN = PowertrainCalibration(
    copper_loss_s=0.3924,
    speed_loss_w_per_kg_mps=0.02909,
    auxiliary_power_w=0.0,
    regen_share=0.7381,
    charger_efficiency=CHARGER_EFFICIENCY,
)


def vehicle_params(name: str, *, calibration: str = "vehicle", base: EVParams | None = None) -> EVParams:
    """The parameters of an EPA-tested vehicle (``--vehicle NAME``).

    Parameters
    ----------
    name : str
        Matched loosely (:func:`~sindyc_ev.ev.epa.fleet.find_vehicle`).
    calibration : {"vehicle", "fleet"}, default="vehicle"
        ``"fleet"``: :data:`FLEET_POWERTRAIN`; ``"vehicle"``: the fleet's with the vehicle's own
        :data:`PER_VEHICLE_PARAMETER` fitted to its UDDS and Highway tests.
    base : EVParams, optional
        Battery, thermal and smoothing parameters (default the thesis's car).
    """
    from sindyc_ev.ev.epa import epa_tests_of, find_vehicle

    if calibration not in ("vehicle", "fleet"):
        raise UsageError(f"calibration must be 'vehicle' or 'fleet', got {calibration!r}")
    tests = epa_tests_of(find_vehicle(name))
    cal = FLEET_POWERTRAIN if calibration == "fleet" else calibrate_vehicle(tests, FLEET_POWERTRAIN)
    return epa_params(tests[0], cal, base)


# -- writing ---------------------------------------------------------------------------------------
#: Columns of validation.csv: the contract's first, then the extra ones.
CSV_COLUMNS = (
    "vehicle",
    "make",
    "procedure",
    "split",
    "measured_wh_per_km",
    "predicted_wh_per_km",
    "error_pct",
    "thesis_predicted_wh_per_km",
    "thesis_error_pct",
    "lomo_error_pct",
    "per_vehicle_error_pct",
    "test_number",
    "test_weight_kg",
)


def validation_csv(rows) -> str:
    """The rows as CSV text (:data:`CSV_COLUMNS` present in the rows, numbers at full precision)."""
    import csv
    import io

    cols = [c for c in CSV_COLUMNS if any(c in r for r in rows)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([repr(float(r[c])) if isinstance(r.get(c), (float, np.floating)) else r.get(c, "") for c in cols])
    return buf.getvalue()


def summary_markdown(summary: dict) -> str:
    """The report section of the EPA validation (markdown)."""

    def row(name, table, key="median_abs_error_pct"):
        cells = []
        for proc in ("udds", "highway"):
            s = table[proc]
            cells.append(
                "–"
                if s["n"] == 0
                else f"{s['median_abs_error_pct']:.1f} / {s['p90_abs_error_pct']:.1f} "
                f"({s['median_error_pct']:+.1f}, n = {s['n']})"
            )
        return f"| {name} | {cells[0]} | {cells[1]} |"

    lines = [
        "| model | UDDS: median / p90 abs. error % (median signed, n) | Highway |",
        "|---|---|---|",
        row("thesis powertrain (η = 0.75, lossless), held-out", summary["thesis_powertrain"]),
        row("calibrated fleet powertrain, calibration makes", summary["calibration"]),
        row("calibrated fleet powertrain, **held-out makes**", summary["heldout"]),
    ]
    if "leave_one_make_out" in summary:
        lines.append(row("fleet powertrain, leave one make out (every make)", summary["leave_one_make_out"]))
    if "per_vehicle" in summary:
        lines.append(row("vehicle's own calibration from its other procedure", summary["per_vehicle"]))
    par = summary["calibrated_parameters"]
    est = parameter_text(par, 4)
    t = summary["targets"]["heldout"]
    met = summary.get("targets_met", {})
    lines += [
        "",
        f"Held-out makes: {', '.join(summary['heldout_makes'])} ({summary['split_rule']}). "
        f"Calibrated on {par['n_tests']} tests: {est} (standard errors from the Jacobian's covariance; "
        f"charger efficiency fixed at {par['fixed']['charger_efficiency']}). Targets on held-out vehicles: "
        f"median ≤ {t['median_abs_error_pct']:g} %, p90 ≤ {t['p90_abs_error_pct']:g} % — "
        + ", ".join(f"{k}: {'met' if v else '**not met**'}" for k, v in met.items())
        + ".",
    ]
    return "\n".join(lines) + "\n"


def parameter_text(par: dict, digits: int = 3) -> str:
    """``"k = value ± se, …"`` of a calibration's ``to_dict()``; a parameter on its bound is said so."""
    bound = set(par.get("at_bound", ()))
    parts = []
    for k, v in par["parameters"].items():
        if k in bound:
            parts.append(f"{k} = {0.0 if abs(v) < 1e-6 else v:.{digits}g} (at its bound)")
        else:
            parts.append(f"{k} = {v:.{digits}g} ± {par['standard_errors'].get(k, float('nan')):.2g}")
    return ", ".join(parts)


def targets_met(summary: dict, key: str = "heldout") -> dict:
    """``{"udds": bool, "highway": bool}``: the held-out errors against :data:`TARGETS`."""
    out = {}
    for proc in ("udds", "highway"):
        s = summary[key][proc]
        out[proc] = bool(
            s["n"]
            and s["median_abs_error_pct"] <= TARGETS["median_abs_error_pct"]
            and s["p90_abs_error_pct"] <= TARGETS["p90_abs_error_pct"]
        )
    return out
