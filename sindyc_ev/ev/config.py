"""Configuration of a whole study (``sindyc-ev run``), read from and written to TOML.

A configuration file has one table per section; every key is optional and
defaults to the value printed by ``sindyc-ev config --default``:

``[study]``
    plant model, drive cycle, quick mode (:class:`StudySection`).
``[vehicle]``, ``[battery]``, ``[thermal]``, ``[rbatt]``, ``[smoothing]``, ``[powertrain]``
    the vehicle's physical parameters (:class:`sindyc_ev.ev.params.EVParams`); the same sections
    are what every command's ``--params FILE.toml`` reads (:func:`load_params`).
``[identification]``
    dataset, excitation, libraries and sweep of the SINDyC fits
    (:class:`IdentificationSection`).
``[planner]``
    the high-level IPOPT plan (:class:`sindyc_ev.ev.planner_settings.PlannerSettings`).
``[mpc]``
    the receding-horizon controllers: horizon, step and solver
    (:class:`sindyc_ev.control.settings.MPCSettings`), and the weights, limits and margins of
    their economic cost (:class:`sindyc_ev.ev.economic.EconomicSettings`).
``[controllers]``, ``[controllers.prediction]``
    which controllers run and on which prediction model (:class:`ControllersSection`).
``[road]``
    the perturbed road (:class:`RoadSection`).
``[limits]``
    ``lift = true`` lifts the safety bounds on sizes (:class:`LimitsSection`, checked by
    :meth:`StudyConfig.check_limits`); printed only when set.

Beyond each value on its own, a configuration is checked as a whole before any work
(:meth:`StudyConfig.check_initial_state`, :meth:`StudyConfig.check_limits`): the trip's
initial state within every controller's bounds, a cycle long enough for a plan, and sizes
within the limits below — what ``sindyc-ev config --check`` and ``run`` refuse.

Unknown sections or keys and values of the wrong type raise :class:`ConfigError`
naming the section and the key and listing the valid ones. Single values are
overridden from the command line with ``--set section.key=value``
(:func:`parse_settings`), applied after the file.

Examples
--------
>>> from sindyc_ev.ev.config import StudyConfig, loads_config
>>> cfg = loads_config('[vehicle]\\nmass_kg = 1800.0\\n[mpc]\\nhorizon_steps = 15\\n')
>>> cfg.params.vehicle.mass_kg, cfg.mpc.horizon_steps
(1800.0, 15)
>>> loads_config(cfg.to_toml()) == cfg
True
>>> loads_config('[vehicle]\\nmas_kg = 1800.0\\n')
Traceback (most recent call last):
...
sindyc_ev.errors.ConfigError: unknown key 'mas_kg' in section [vehicle]; valid keys: air_density_kgpm3, coastdown_a_n, coastdown_b_n_per_mps, coastdown_c_n_per_mps2, drag_coeff, frontal_area_m2, gravity_mps2, inertia_factor, mass_kg, regen_efficiency, road_angle_rad, road_load, rolling_coeff, wheel_radius_m
>>> load_params(settings=["vehicle.mass_kg=1600", "battery.resistance_ohm=0.05"]).vehicle.mass_kg
1600.0
"""

from __future__ import annotations

import inspect
import json
import math
import os
import re
import textwrap
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from sindyc_ev.control.registry import CONTROLLERS
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import ConfigError, DataError, MissingFileError, ParameterError
from sindyc_ev.ev.cycles import MIN_PLAN_DURATION_S as _MIN_PLAN_DURATION_S
from sindyc_ev.ev.economic import EconomicSettings
from sindyc_ev.ev.health import VehicleHealthCriteria as HealthCriteria
from sindyc_ev.ev.models import EV_DEFAULT_LIBRARY
from sindyc_ev.ev.params import (
    PARAM_GROUPS,
    BatteryParams,
    EVParams,
    PowertrainParams,
    RbattRegression,
    SmoothingParams,
    ThermalParams,
    VehicleParams,
)
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.identification.datasets import MAX_N_TRAIN, MAX_RUN_DURATION_S, MAX_TRAIN_SAMPLES, dataset_size
from sindyc_ev.identification.libraries import LIBRARIES
from sindyc_ev.safe_load import MAX_TOML_BYTES, check_integers, read_text, snippet
from sindyc_ev.signals import SIGNALS
from sindyc_ev.systems import SYSTEMS

__all__ = [
    "ConfigError",
    "StudySection",
    "IdentificationSection",
    "ControllersSection",
    "RoadSection",
    "LimitsSection",
    "StudyConfig",
    "MAX_HORIZON_STEPS",
    "MIN_PLAN_DURATION_S",
    "load_config",
    "loads_config",
    "default_config_toml",
    "PREDICTION_LIBRARIES",
    "parse_settings",
    "apply_settings",
    "load_params",
    "params_toml",
]

#: Surrogate libraries a controller may predict with (besides ``"true"``): the registered ones.
PREDICTION_LIBRARIES = LIBRARIES.names()
#: Plant models of a study: the registered vehicles.
_MODELS = SYSTEMS.names("vehicle")
#: Training signals (the test-only ``cycle`` excluded).
_SIGNALS = tuple(k for k in SIGNALS.names() if "reference" not in SIGNALS.get(k).tags)
#: Longest MPC horizon without ``[limits] lift = true``: 500 steps (8 min at 1 s), 25 times the
#: default of 20. Every step's problem grows with the horizon (variables and constraints ∝ H, a
#: QP's factorisation faster than that).
MAX_HORIZON_STEPS = 500
#: Most perturbed roads of a study without ``[limits] lift = true``: 100. Every road is a closed
#: loop per controller and a figure; a list of 10⁶ seeds ran for days.
MAX_ROADS = 100
#: Shortest stretch of cycle a study plans (``[study] duration_s`` when not 0, ``quick_duration_s``):
#: :data:`sindyc_ev.ev.cycles.MIN_PLAN_DURATION_S`, 20 s (``quick_duration_s = 1`` divided by zero).
MIN_PLAN_DURATION_S = _MIN_PLAN_DURATION_S


def _default_predictions() -> dict:
    """Each registered controller's default prediction model for the EV study (``"nonlinear"``:
    the EV models' ``default_library``, without building a model)."""
    return {
        name: EV_DEFAULT_LIBRARY
        if CONTROLLERS.get(name).prediction == "nonlinear"
        else CONTROLLERS.get(name).prediction
        for name in CONTROLLERS.names()
    }


def _fail(section: str, key: str, msg: str) -> None:
    raise ConfigError(f"[{section}] {key}: {msg}")


@dataclass(frozen=True)
class StudySection:
    """The ``[study]`` section.

    Parameters
    ----------
    model : {"general", "thermal", "thermal-rbatt"}, default="general"
        Plant model (the thesis's vehicle, §3.1–§3.3).
    cycle : str, default="ftp75"
        Shipped cycle name (ftp75, udds, hwfet, us06, wltc3b) or a CSV path.
    duration_s : float, default=0.0
        Drive only the first seconds of the cycle; 0 drives the whole cycle.
    soc0_pct : float, default=90.0
        Initial state of charge in percent.
    power_reading : {"eq5", "simulink"}, default="eq5"
        Battery power as eq. (5) or as the thesis's Simulink blocks (see docs/seed_fidelity.md).
    quick : bool, default=False
        Quick run: the cycle's first quick_duration_s and the quick_* identification sizes.
    quick_duration_s : float, default=300.0
        Cycle length of a quick run.
    epa_validation : bool, default=True
        Hold the vehicle model against the EPA's dynamometer tests of 97 real electric cars
        (``sindyc-ev validate-epa`` without its cross-validation, about 25 s; a section of the
        report). Quick runs skip it.
    """

    model: str = "general"
    cycle: str = "ftp75"
    duration_s: float = 0.0
    soc0_pct: float = 90.0
    power_reading: str = "eq5"
    quick: bool = False
    quick_duration_s: float = 300.0
    epa_validation: bool = True

    def __post_init__(self) -> None:
        if self.model not in _MODELS:
            _fail("study", "model", f"must be one of {', '.join(_MODELS)}, got {snippet(self.model)}")
        if not self.cycle:
            _fail("study", "cycle", "must be a cycle name or a CSV path")
        for name in ("duration_s", "quick_duration_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                _fail("study", name, f"must be >= 0, got {snippet(v)}")
        if self.quick_duration_s <= 0:
            _fail("study", "quick_duration_s", f"must be > 0, got {snippet(self.quick_duration_s)}")
        if not 0 < self.soc0_pct <= 100:
            _fail("study", "soc0_pct", f"must be in (0, 100], got {snippet(self.soc0_pct)}")
        if self.power_reading not in ("eq5", "simulink"):
            _fail("study", "power_reading", f"must be 'eq5' or 'simulink', got {snippet(self.power_reading)}")


@dataclass(frozen=True)
class IdentificationSection:
    """The ``[identification]`` section: data and SINDyC fits.

    Parameters
    ----------
    libraries : list of {"linear", "poly2", "poly3", "physics"}, default=["linear", "physics"]
        Surrogates identified (one SINDyC fit each, on the same dataset).
    signal : str, default="am-prbs"
        Training excitation (prbs, am-prbs, multisine, chirp, steps, driving).
    n_train : int, default=8
        Training trajectories (odd ones driven by the random-target driver); the standard size
        of every command (``dataset_size``).
    duration_s : float, default=2500.0
        Length of each training trajectory in s.
    amplitude : float, default=0.5
        Excitation amplitude (share of the input range).
    dt_s : float, default=1.0
        Sample interval in s (the controllers' step).
    seed : int, default=0
        Seed of the identification data.
    test_cycle : str, default="ftp75"
        Cycle driven in the test set; "" for none.
    kind : {"continuous", "discrete"}, default="continuous"
        Continuous-time (RK4 rollouts) or discrete-time surrogate.
    window_s : float, default=20.0
        Rollout window of the threshold selection and of the reported NRMSE.
    thresholds : list of float, default=[0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.2, 0.3]
        STLSQ thresholds swept (one value: no sweep).
    quick_n_train : int, default=2
        n_train of a quick run.
    quick_duration_s : float, default=600.0
        duration_s of a quick run (a quick run has no test cycle).
    quick_thresholds : list of float, default=[0.0, 1e-3, 0.01, 0.1]
        thresholds of a quick run.
    """

    libraries: tuple = ("linear", "physics")
    signal: str = "am-prbs"
    n_train: int = dataset_size()["n_train"]
    duration_s: float = dataset_size()["duration_s"]
    amplitude: float = 0.5
    dt_s: float = 1.0
    seed: int = 0
    test_cycle: str = "ftp75"
    kind: str = "continuous"
    window_s: float = 20.0
    thresholds: tuple = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.2, 0.3)
    quick_n_train: int = dataset_size(quick=True)["n_train"]
    quick_duration_s: float = dataset_size(quick=True)["duration_s"]
    quick_thresholds: tuple = (0.0, 1e-3, 0.01, 0.1)

    def __post_init__(self) -> None:
        s = "identification"
        if not self.libraries:
            _fail(s, "libraries", "needs at least one library")
        bad = [lib for lib in self.libraries if lib not in PREDICTION_LIBRARIES]
        if bad:
            _fail(s, "libraries", f"unknown {bad}; valid: {', '.join(PREDICTION_LIBRARIES)}")
        if len(set(self.libraries)) != len(self.libraries):
            _fail(s, "libraries", f"lists a library twice: {list(self.libraries)}")
        if self.signal not in _SIGNALS:
            _fail(s, "signal", f"must be one of {', '.join(_SIGNALS)}, got {snippet(self.signal)}")
        if self.kind not in ("continuous", "discrete"):
            _fail(s, "kind", f"must be 'continuous' or 'discrete', got {snippet(self.kind)}")
        if self.seed < 0:
            _fail(
                s, "seed", f"must be >= 0 (numpy's random generators take no negative seed), got {snippet(self.seed)}"
            )
        for name in ("n_train", "quick_n_train"):
            if getattr(self, name) < 1:
                _fail(s, name, f"must be >= 1, got {snippet(getattr(self, name))}")
        for name in ("duration_s", "dt_s", "window_s", "quick_duration_s", "amplitude"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                _fail(s, name, f"must be > 0, got {snippet(v)}")
        for name in ("thresholds", "quick_thresholds"):
            th = getattr(self, name)
            if not th or not all(
                isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t >= 0 for t in th
            ):
                _fail(s, name, f"must be a non-empty list of numbers >= 0, got {snippet(list(th))}")


@dataclass(frozen=True)
class ControllersSection:
    """The ``[controllers]`` section and its ``[controllers.prediction]`` table.

    Parameters
    ----------
    names : list of str, default=["nmpc", "qp", "qp-osqp", "ltv"]
        Low-level controllers run in closed loop on every road (registered names, see
        `sindyc-ev list controllers`).
    prediction : table controller -> model, default={nmpc = "true", qp = "linear", qp-osqp = "linear", qp-daqp = "linear", ltv = "physics", ltv-robust = "physics"}
        Prediction model per controller: "true" (the nonlinear model) or an identified library.
    """

    names: tuple = ("nmpc", "qp", "qp-osqp", "ltv")
    prediction: dict = field(default_factory=_default_predictions)

    def __post_init__(self) -> None:
        valid = CONTROLLERS.names()
        if not self.names:
            _fail("controllers", "names", "needs at least one controller")
        bad = [n for n in self.names if n not in valid]
        if bad:
            _fail("controllers", "names", f"unknown {bad}; valid: {', '.join(valid)}")
        if len(set(self.names)) != len(self.names):
            _fail("controllers", "names", f"lists a controller twice: {list(self.names)}")
        for key, value in self.prediction.items():
            if key not in valid:
                raise ConfigError(
                    f"unknown key {snippet(key)} in section [controllers.prediction]; valid keys: {', '.join(valid)}"
                )
            if value not in ("true",) + PREDICTION_LIBRARIES:
                _fail(
                    "controllers.prediction",
                    key,
                    f"must be one of true, {', '.join(PREDICTION_LIBRARIES)}, got {snippet(value)}",
                )
            if CONTROLLERS.get(key).linear_model and value != "linear":
                _fail(
                    "controllers.prediction", key, f"the QP controller needs the linear surrogate, got {snippet(value)}"
                )
        missing = [n for n in self.names if n not in self.prediction]
        if missing:
            _fail("controllers.prediction", missing[0], "no prediction model given for this controller")

    def __hash__(self) -> int:
        return hash((self.names, tuple(sorted(self.prediction.items()))))


@dataclass(frozen=True)
class RoadSection:
    """The ``[road]`` section: the roads every controller drives.

    Parameters
    ----------
    nominal : bool, default=true
        Drive the nominal road (band = the cycle ± the planner's speed_tolerance_mps).
    perturbed_seeds : list of int, default=[1]
        Seeds of perturbed roads (the traffic deviates from the cycle the plan was made for).
    max_deviation_mps : float, default=1.0
        Bound of the perturbation of the road's speed in m/s.
    """

    nominal: bool = True
    perturbed_seeds: tuple = (1,)
    max_deviation_mps: float = 1.0

    def __post_init__(self) -> None:
        if not self.nominal and not self.perturbed_seeds:
            _fail("road", "perturbed_seeds", "is empty and nominal = false: no road to drive")
        if len(set(self.perturbed_seeds)) != len(self.perturbed_seeds):
            _fail("road", "perturbed_seeds", f"lists a seed twice: {snippet(list(self.perturbed_seeds))}")
        negative = [k for k in self.perturbed_seeds if k < 0]
        if negative:
            _fail(
                "road",
                "perturbed_seeds",
                f"seeds must be >= 0 (numpy's random generators take no negative seed), got {snippet(negative[0])}",
            )
        if not (math.isfinite(self.max_deviation_mps) and self.max_deviation_mps >= 0):
            _fail("road", "max_deviation_mps", f"must be >= 0, got {snippet(self.max_deviation_mps)}")


@dataclass(frozen=True)
class LimitsSection:
    """The ``[limits]`` section: the safety bounds on sizes.

    Parameters
    ----------
    lift : bool, default=false
        Accept sizes beyond the safety bounds (``[mpc] horizon_steps`` <= 500, ``n_train`` and
        ``quick_n_train`` <= 1000, ``duration_s`` and ``quick_duration_s`` <= 1e5 s per run, at
        most 1e7 training samples): set it to true, or pass ``--set limits.lift=true``, for a
        study that really needs them (memory and time grow with each).
    """

    lift: bool = False


# -- sections, in file order: (section name, class, attribute of StudyConfig, sub-attribute); a
# section of several classes (``[mpc]``) has one row per class, its keys split between them
_SECTIONS = (
    ("study", StudySection, "study", None),
    ("vehicle", VehicleParams, "params", "vehicle"),
    ("battery", BatteryParams, "params", "battery"),
    ("thermal", ThermalParams, "params", "thermal"),
    ("rbatt", RbattRegression, "params", "rbatt"),
    ("smoothing", SmoothingParams, "params", "smoothing"),
    ("powertrain", PowertrainParams, "params", "powertrain"),
    ("identification", IdentificationSection, "identification", None),
    ("planner", PlannerSettings, "planner", None),
    ("mpc", MPCSettings, "mpc", None),
    ("mpc", EconomicSettings, "economic", None),
    ("controllers", ControllersSection, "controllers", None),
    ("road", RoadSection, "road", None),
    ("health", HealthCriteria, "health", None),
    ("limits", LimitsSection, "limits", None),
)
_SECTION_TITLES = {
    "study": "What is studied",
    "vehicle": "Vehicle, eq. (1)",
    "battery": "Battery, eq. (3)",
    "thermal": "Battery thermal model, eqs. (6)-(12)",
    "rbatt": "R_batt(SOC, T) regression of Table 2 (thermal-rbatt model), mOhm with SOC in % and T in degC",
    "smoothing": "Widths of the smooth forms replacing non-smooth terms",
    "powertrain": "Drive-train losses, auxiliary load and charger (all 0 / 1: the thesis's lossless powertrain)",
    "identification": "SINDyC identification: data, libraries, threshold sweep",
    "planner": "High-level plan over the whole cycle (IPOPT)",
    "mpc": "Low-level receding-horizon controllers",
    "controllers": "Which controllers run, and their prediction models",
    "road": "Roads driven in closed loop",
    "health": "When a closed loop counts as FAILED (exit 1, marked in the report, never a result)",
    "limits": "Safety bounds on sizes (horizon, dataset): lift = true accepts larger values",
}


@dataclass(frozen=True)
class StudyConfig:
    """The whole configuration of ``sindyc-ev run``.

    Parameters
    ----------
    study : StudySection
    params : EVParams
        ``[vehicle]``, ``[battery]``, ``[thermal]``, ``[rbatt]``, ``[smoothing]``, ``[powertrain]``
        and ``[study] power_reading``.
    identification : IdentificationSection
    planner : PlannerSettings
    mpc : MPCSettings
        ``[mpc]`` horizon, step and solver keys.
    economic : EconomicSettings
        ``[mpc]`` weights, limits and margins of the economic cost.
    controllers : ControllersSection
    road : RoadSection
    health : HealthCriteria
        ``[health]``: when a closed loop counts as failed (:mod:`sindyc_ev.health`).
    limits : LimitsSection
    """

    study: StudySection = field(default_factory=StudySection)
    params: EVParams = field(default_factory=EVParams)
    identification: IdentificationSection = field(default_factory=IdentificationSection)
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    mpc: MPCSettings = field(default_factory=MPCSettings)
    economic: EconomicSettings = field(default_factory=EconomicSettings)
    controllers: ControllersSection = field(default_factory=ControllersSection)
    road: RoadSection = field(default_factory=RoadSection)
    health: HealthCriteria = field(default_factory=HealthCriteria)
    limits: LimitsSection = field(default_factory=LimitsSection)

    def __post_init__(self) -> None:
        if self.params.power_reading != self.study.power_reading:
            _fail(
                "study",
                "power_reading",
                f"is {snippet(self.study.power_reading)} but params.power_reading "
                f"is {snippet(self.params.power_reading)}; set it in [study] only",
            )
        libs = set(self.identification.libraries)
        for name in self.controllers.names:
            spec = self.controllers.prediction[name]
            if spec != "true" and spec not in libs:
                _fail(
                    "controllers.prediction",
                    name,
                    f"predicts with {snippet(spec)}, which [identification] libraries "
                    f"({', '.join(self.identification.libraries)}) does not identify",
                )
        try:
            self.economic.check_horizon(self.mpc.horizon_steps)
        except ParameterError as exc:
            _fail("mpc", str(exc).split(" ")[0], str(exc))
        if self.mpc.dt_s != self.identification.dt_s:
            _fail(
                "mpc",
                "dt_s",
                f"must equal [identification] dt_s = {self.identification.dt_s} "
                f"(the surrogates' step), got {self.mpc.dt_s}",
            )
        self.check_initial_state()
        self.check_limits()

    def check_initial_state(self) -> None:
        """Refuse a trip that starts outside a controller's bounds or is too short to plan.

        The initial SOC (``[study] soc0_pct``) must lie strictly above the SOC floors of the
        planner and of the MPC (``[planner] min_soc_pct``, ``[mpc] min_soc_pct``) and at most at
        ``[planner] max_soc_pct``; for a thermal model the initial temperature (the ambient,
        ``[thermal] ambient_temp_c``) within ``[planner]`` and ``[mpc]`` ``min_temp_c``..``max_temp_c``;
        the cycle driven (``[study] duration_s`` when not 0, ``quick_duration_s``) at least
        :data:`MIN_PLAN_DURATION_S`. These are not safety bounds: ``[limits] lift`` does not lift them.
        """
        soc0 = self.study.soc0_pct
        for section, floor in (("planner", self.planner.min_soc_pct), ("mpc", self.economic.min_soc_pct)):
            if floor >= soc0:
                _fail(
                    section,
                    "min_soc_pct",
                    f"{floor:g} % is at or above the trip's initial SOC ([study] "
                    f"soc0_pct = {soc0:g} %): the trip would start below the floor and every step would fail; "
                    f"lower min_soc_pct or raise soc0_pct",
                )
        if soc0 > self.planner.max_soc_pct:
            _fail(
                "planner",
                "max_soc_pct",
                f"{self.planner.max_soc_pct:g} % is below the trip's initial SOC "
                f"([study] soc0_pct = {soc0:g} %); raise max_soc_pct or lower soc0_pct",
            )
        if self.study.model != "general":
            temp0 = self.params.thermal.ambient_temp_c
            for section, obj in (("planner", self.planner), ("mpc", self.economic)):
                if not obj.min_temp_c <= temp0 <= obj.max_temp_c:
                    _fail(
                        section,
                        "min_temp_c",
                        f"with max_temp_c, {obj.min_temp_c:g}..{obj.max_temp_c:g} °C does "
                        f"not contain the initial battery temperature ([thermal] ambient_temp_c = {temp0:g} °C)",
                    )
        for key in ("duration_s", "quick_duration_s"):
            v = getattr(self.study, key)
            if v and v < MIN_PLAN_DURATION_S:
                _fail(
                    "study",
                    key,
                    f"{v:g} s is too short for a plan: at least {MIN_PLAN_DURATION_S:g} s "
                    "(the controllers' default horizon)" + (" or 0 for the whole cycle" if key == "duration_s" else ""),
                )

    def check_limits(self) -> None:
        """Refuse sizes beyond the safety bounds unless ``[limits] lift = true``.

        Bounds: ``[mpc] horizon_steps`` <= :data:`MAX_HORIZON_STEPS`; ``[road] perturbed_seeds`` at most
        :data:`MAX_ROADS` seeds; ``[identification]``
        ``n_train`` and ``quick_n_train`` <= :data:`~sindyc_ev.identification.datasets.MAX_N_TRAIN`,
        ``duration_s`` and ``quick_duration_s`` <= :data:`~sindyc_ev.identification.datasets.MAX_RUN_DURATION_S`,
        and n_train × duration_s / dt_s <= :data:`~sindyc_ev.identification.datasets.MAX_TRAIN_SAMPLES`
        (each reason is in its constant's comment). Lift them with ``[limits] lift = true`` (on the
        command line ``--set limits.lift=true``).
        """
        if self.limits.lift:
            return
        lift = "; a safety bound (memory and time grow with it): set [limits] lift = true to go beyond it"
        if self.mpc.horizon_steps > MAX_HORIZON_STEPS:
            _fail("mpc", "horizon_steps", f"{self.mpc.horizon_steps} is above {MAX_HORIZON_STEPS} steps" + lift)
        if len(self.road.perturbed_seeds) > MAX_ROADS:
            _fail("road", "perturbed_seeds", f"{len(self.road.perturbed_seeds):,} roads are above {MAX_ROADS}" + lift)
        ident = self.identification
        for key, limit in (
            ("n_train", MAX_N_TRAIN),
            ("quick_n_train", MAX_N_TRAIN),
            ("duration_s", MAX_RUN_DURATION_S),
            ("quick_duration_s", MAX_RUN_DURATION_S),
        ):
            if getattr(ident, key) > limit:
                _fail("identification", key, f"{getattr(ident, key):,} is above {limit:,.0f}" + lift)
        for n, d, keys in (
            (ident.n_train, ident.duration_s, "n_train × duration_s"),
            (ident.quick_n_train, ident.quick_duration_s, "quick_n_train × quick_duration_s"),
        ):
            samples = n * d / ident.dt_s
            if samples > MAX_TRAIN_SAMPLES:
                _fail(
                    "identification",
                    keys.split(" ")[0],
                    f"{keys} / dt_s = {samples:.3g} training samples, above {MAX_TRAIN_SAMPLES:.0e}" + lift,
                )

    # -- what a run uses
    @property
    def cycle_duration_s(self) -> float | None:
        """Seconds of the cycle driven (``None``: the whole cycle)."""
        if self.study.quick:
            return self.study.quick_duration_s
        return self.study.duration_s or None

    def dataset_kwargs(self) -> dict:
        """Keyword arguments of :func:`sindyc_ev.identification.datasets.generate_dataset`."""
        ident = self.identification
        quick = self.study.quick
        return {
            "signal": ident.signal,
            "seed": ident.seed,
            "dt_s": ident.dt_s,
            "amplitude": ident.amplitude,
            "n_train": ident.quick_n_train if quick else ident.n_train,
            "duration_s": ident.quick_duration_s if quick else ident.duration_s,
            "test_cycle": None if quick or not ident.test_cycle else ident.test_cycle,
        }

    @property
    def thresholds(self) -> tuple:
        """STLSQ thresholds swept."""
        ident = self.identification
        return tuple(float(t) for t in (ident.quick_thresholds if self.study.quick else ident.thresholds))

    def roads(self) -> list[int | None]:
        """Road seeds driven (``None``: the nominal road)."""
        return ([None] if self.road.nominal else []) + list(self.road.perturbed_seeds)

    def with_quick(self, quick: bool = True) -> StudyConfig:
        """Copy with ``[study] quick`` set."""
        return replace(self, study=replace(self.study, quick=bool(quick)))

    # -- TOML
    def to_dict(self) -> dict:
        """``{section: {key: value}}`` as in the TOML file (tuples as lists)."""
        out: dict = {}
        for name, _, attr, sub in _SECTIONS:
            obj = getattr(self, attr)
            obj = getattr(obj, sub) if sub else obj
            out.setdefault(name, {}).update(
                {
                    f.name: (
                        list(v)
                        if isinstance(v := getattr(obj, f.name), tuple)
                        else dict(v)
                        if isinstance(v, dict)
                        else v
                    )
                    for f in fields(obj)
                }
            )
        return out

    def to_toml(self, comments: bool = True) -> str:
        """The configuration as a TOML document every key of which is set (fully resolved).

        The ``[limits]`` section appears only when it differs from its default (limits not
        lifted), so that a study's file says so when its safety bounds were lifted."""
        lines = [
            "# sindyc-ev study configuration (`sindyc-ev run --config FILE`).",
            "# Every key is optional; omitted keys take the values shown here.",
            "",
        ]
        data = self.to_dict()
        for name in data:
            if name == "limits" and self.limits == LimitsSection():
                continue
            docs = (
                {k: v for row in _SECTIONS if row[0] == name for k, v in _param_docs(row[1]).items()}
                if comments
                else {}
            )
            if comments:
                lines.append(f"# -- {_SECTION_TITLES[name]}")
            lines.append(f"[{name}]")
            tables = []
            for key, value in data[name].items():
                if isinstance(value, dict):
                    tables.append((key, value))
                    continue
                if comments and docs.get(key):
                    lines.extend(_comment(docs[key]))
                lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
            for key, value in tables:
                lines.append("")
                if comments and docs.get(key):
                    lines.extend(_comment(docs[key]))
                lines.append(f"[{name}.{key}]")
                lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
            lines.append("")
        return "\n".join(lines)

    @classmethod
    def from_dict(cls, data: dict, source: str = "configuration") -> StudyConfig:
        """Build from ``{section: {key: value}}``; raises :class:`ConfigError` naming bad keys."""
        valid = list(dict.fromkeys(s[0] for s in _SECTIONS))
        for name in data:
            if name not in valid:
                raise ConfigError(
                    f"{source}: unknown section [{snippet(name)[1:-1]}]; valid sections: {', '.join(valid)}"
                )
        default = cls()
        parts: dict = {}
        groups: dict = {}
        for name, section_cls, attr, sub in _SECTIONS:
            table = data.get(name, {})
            if not isinstance(table, dict):
                raise ConfigError(f"{source}: [{name}] must be a table, got {snippet(table)}")
            base = getattr(default, attr)
            base = getattr(base, sub) if sub else base
            shared = [row[1] for row in _SECTIONS if row[0] == name]
            if len(shared) > 1:  # keep this class's keys; an unknown key is refused by the first class
                others = {f.name for c in shared if c is not section_cls for f in fields(c)}
                table = {k: v for k, v in table.items() if k not in others}
                if section_cls is not shared[0]:
                    own = {f.name for f in fields(section_cls)}
                    table = {k: v for k, v in table.items() if k in own}
            obj = _build_section(name, section_cls, base, table, shared)
            if sub:
                groups[sub] = obj
            else:
                parts[attr] = obj
        parts["params"] = EVParams(**groups, power_reading=parts["study"].power_reading)
        return cls(**parts)


def _build_section(name: str, cls, default, table: dict, shared=()):
    known = {f.name: getattr(default, f.name) for f in fields(cls)}
    kwargs = {}
    for key, value in table.items():
        if key not in known:
            valid = {f.name for c in (shared or (cls,)) for f in fields(c)}
            raise ConfigError(f"unknown key {snippet(key)} in section [{name}]; valid keys: {', '.join(sorted(valid))}")
        kwargs[key] = _coerce(name, key, value, known[key])
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        key = next((k for k in sorted(known, key=len, reverse=True) if re.search(rf"\b{k}\b", msg)), None)
        where = f"[{name}] {key}" if key else f"[{name}]"
        raise ConfigError(f"{where}: {msg}") from None


def _coerce(section: str, key: str, value, default):
    """Check ``value`` against the type of ``default``; TOML arrays become tuples."""

    def kind(v):
        return type(v).__name__

    if isinstance(default, bool):
        if not isinstance(value, bool):
            _fail(section, key, f"must be true or false, got {snippet(value)} ({kind(value)})")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(section, key, f"must be an integer, got {snippet(value)} ({kind(value)})")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(section, key, f"must be a number, got {snippet(value)} ({kind(value)})")
        return float(value)
    elif isinstance(default, str):
        if not isinstance(value, str):
            _fail(section, key, f"must be a string, got {snippet(value)} ({kind(value)})")
    elif isinstance(default, tuple):
        if not isinstance(value, list):
            _fail(section, key, f"must be an array, e.g. {_toml_value(list(default))}, got {snippet(value)}")
        item = default[0] if default else None
        if isinstance(item, str) and not all(isinstance(v, str) for v in value):
            _fail(section, key, f"must be an array of strings, got {snippet(value)}")
        if (
            isinstance(item, int)
            and not isinstance(item, bool)
            and not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        ):
            _fail(section, key, f"must be an array of integers, got {snippet(value)}")
        if (item is None or isinstance(item, float)) and not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            _fail(section, key, f"must be an array of numbers, got {snippet(value)}")
        return tuple(float(v) if isinstance(item, float) or item is None else v for v in value)
    elif isinstance(default, dict):
        if not isinstance(value, dict):
            _fail(section, key, f"must be a table [{section}.{key}], got {snippet(value)}")
        return {**default, **value}
    return value


def _comment(text: str) -> list[str]:
    return ["# " + line for line in textwrap.wrap(text.replace("``", "'"), 94)]


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _param_docs(cls) -> dict[str, str]:
    """First sentence of each parameter's description in a numpydoc docstring."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    out: dict[str, str] = {}
    lines = doc.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"^([a-z_][\w]*(?:, [a-z_][\w]*)*) : (.*)$", line)
        if not m:
            continue
        desc = []
        for nxt in lines[i + 1 :]:
            if not nxt.startswith("    "):
                break
            desc.append(nxt.strip())
        text = " ".join(desc) or m.group(2)
        if desc and "{" in m.group(2):
            text += f" One of {m.group(2).split('}')[0].strip('{')}" + "."
        for name in m.group(1).split(", "):
            out[name] = text
    return out


def parse_settings(items, flag: str = "--set") -> dict:
    """``["vehicle.mass_kg=1600", "planner.objective=thesis"]`` -> ``{"vehicle": {"mass_kg": 1600}, …}``.

    A value is read as a TOML value (``1600``, ``1.5e3``, ``true``, ``[1, 2]``, ``"text"``); a
    bare word that is not one (``thesis``) is taken as a string. ``controllers.prediction.ltv=poly2``
    reaches a sub-table. Raises :class:`ConfigError` naming the item.
    """
    out: dict = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key = key.strip()
        path = key.split(".")
        if not sep or len(path) < 2 or not all(path):
            raise ConfigError(
                f"{flag} expects SECTION.KEY=VALUE, e.g. {flag} vehicle.mass_kg=1600; got {snippet(item)}"
            )
        text = text.strip()
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            if not re.fullmatch(r"[A-Za-z_][\w\-]*", text):
                raise ConfigError(
                    f"{flag} {key}: cannot read the value {snippet(text)} (a number, true/false, "
                    f"a word or a quoted string)"
                ) from None
            value = text
        node = out
        for part in path[:-2]:
            node = node.setdefault(part, {})
        node = node.setdefault(path[-2], {})
        if not isinstance(node, dict):
            raise ConfigError(f"{flag} {key}: {'.'.join(path[:-1])} is not a table")
        if path[-1] in node:
            raise ConfigError(f"{flag} sets {key} twice")
        node[path[-1]] = value
    return out


def apply_settings(data: dict, settings: dict) -> dict:
    """``data`` (``{section: {key: value}}``) with ``settings`` merged in (a new dict; sub-tables merged)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for key, value in settings.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = apply_settings(out[key], value)
        else:
            out[key] = value
    return out


#: The sections of a configuration that are the vehicle's parameters (what ``--params`` reads).
PARAM_SECTIONS = tuple(PARAM_GROUPS)


def _read_toml(path: Path, what: str) -> dict:
    """A TOML file as a dict: read by :func:`sindyc_ev.safe_load.read_text` (a missing file or a
    folder raises :class:`~sindyc_ev.errors.MissingFileError`; unreadable, larger than 1 MB, not
    UTF-8 or not TOML: :class:`ConfigError`)."""
    path = Path(path)
    try:
        text = read_text(path, what, max_bytes=MAX_TOML_BYTES)
    except MissingFileError:
        if os.path.isdir(path):
            raise MissingFileError(
                f"{what} {path} is a directory, not a file; give the path of the TOML file itself"
            ) from None
        raise MissingFileError(f"{what} {path} not found") from None
    except DataError as exc:
        raise ConfigError(str(exc)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: invalid TOML: nested too deeply") from None
    except ValueError:  # an integer of more than 4300 digits (sys.get_int_max_str_digits)
        raise ConfigError(f"{path}: invalid TOML: an integer of thousands of digits (TOML's are 64-bit)") from None
    check_integers(data, path, ConfigError)
    return data


def load_params(path: str | Path | None = None, settings=(), *, base: EVParams | None = None) -> EVParams:
    """The vehicle parameters of a command's ``--params FILE.toml`` and ``--set section.key=value``.

    Layers, each overriding the one before: ``base`` (default: the thesis's car; an EPA preset
    with ``--vehicle``), the file's ``[vehicle]``, ``[battery]``, ``[thermal]``, ``[rbatt]``,
    ``[smoothing]``, ``[powertrain]`` sections and ``[study] power_reading``, then ``settings``.
    The file may be a whole study configuration (``run --config`` or a run folder's
    ``config.toml``): it is checked as one, and its other sections are not used here.
    ``settings`` may only name the parameter sections (and ``study.power_reading``).

    Raises
    ------
    ConfigError
        A bad file, an unknown section or key (named), or a value of the wrong type.
    """
    base = EVParams() if base is None else base
    data = _read_toml(Path(path), "parameter file") if path is not None else {}
    source = str(path) if path is not None else "--set"
    sets = parse_settings(settings) if not isinstance(settings, dict) else settings
    for section, table in sets.items():
        keys = table if isinstance(table, dict) else {}
        refused = [
            k for k in keys if section not in PARAM_SECTIONS and not (section == "study" and k == "power_reading")
        ]
        if refused:
            raise ConfigError(
                f"--set {section}.{refused[0]}: only the vehicle parameters "
                f"({', '.join(PARAM_SECTIONS)}, study.power_reading) can be set on this command; "
                "study settings go into `sindyc-ev run --config FILE --set ...`"
            )
    base_dict = base.to_dict()
    layered = {name: dict(base_dict[name]) for name in PARAM_SECTIONS}
    layered = apply_settings(layered, {k: v for k, v in data.items() if k in PARAM_SECTIONS})
    study = {"power_reading": base.power_reading}
    study.update(
        {k: v for k, v in (data.get("study") or {}).items() if k == "power_reading"}
        if isinstance(data.get("study"), dict)
        else {}
    )
    full = apply_settings(apply_settings(data, layered), {"study": study})
    full = apply_settings(full, sets)
    return StudyConfig.from_dict(full, source).params


def params_toml(params: EVParams) -> str:
    """The parameter sections of ``params`` as TOML (what a run folder records as ``params.toml``;
    ``--params`` reads it back)."""
    cfg = StudyConfig(study=StudySection(power_reading=params.power_reading), params=params)
    text = cfg.to_toml(comments=False)
    keep, out = False, ["# Vehicle parameters of this run (read back with --params FILE.toml).", ""]
    for line in text.splitlines()[3:]:
        if line.startswith("["):
            keep = line.strip("[]") in PARAM_SECTIONS
        if keep:
            out.append(line)
    out += ["[study]", f"power_reading = {_toml_value(params.power_reading)}", ""]
    return "\n".join(out)


def loads_config(text: str, source: str = "configuration", settings=()) -> StudyConfig:
    """Parse a TOML configuration from a string (see :func:`load_config`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: invalid TOML: nested too deeply") from None
    if settings:
        data = apply_settings(data, parse_settings(settings))
    return StudyConfig.from_dict(data, source)


def load_config(
    path: str | Path | None = None,
    settings=(),
    *,
    base_params: EVParams | None = None,
    params_file: str | Path | None = None,
) -> StudyConfig:
    """Read a TOML configuration file; ``None`` gives the defaults.

    Layers, each over the one before: ``base_params`` (an EPA preset, ``--vehicle``), the file,
    the parameter sections of ``params_file`` (``--params``) and ``settings``
    (``["section.key=value", …]``, the ``--set`` options).

    Raises
    ------
    MissingFileError
        No such file (a ``FileNotFoundError``).
    ConfigError
        Invalid TOML, an unknown section or key (the message names it), or a bad value.
    """
    data = _read_toml(Path(path), "configuration file") if path is not None else {}
    if base_params is not None:
        base_dict = base_params.to_dict()
        layered = {name: base_dict[name] for name in PARAM_SECTIONS}
        layered["study"] = {"power_reading": base_params.power_reading}
        data = apply_settings(layered, data)
    if params_file is not None:
        table = _read_toml(Path(params_file), "parameter file")
        StudyConfig.from_dict(table, str(params_file))  # checked on its own first, so that an error names that file
        data = apply_settings(data, {k: v for k, v in table.items() if k in PARAM_SECTIONS})
        if isinstance(table.get("study"), dict) and "power_reading" in table["study"]:
            data = apply_settings(data, {"study": {"power_reading": table["study"]["power_reading"]}})
    if settings:
        data = apply_settings(data, parse_settings(settings))
    return StudyConfig.from_dict(data, str(path) if path is not None else "configuration")


def default_config_toml() -> str:
    """The full default configuration, commented (``sindyc-ev config --default``)."""
    return StudyConfig().to_toml(comments=True)
