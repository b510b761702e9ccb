"""Assembling the low-level study: plan, prediction models, controllers, closed loops.

One place that turns names (``"nmpc"``, ``"linear"``, ``"ftp75"``…) into objects,
used by the ``mpc``, ``compare``, ``campaign`` and ``run`` commands and by the
benchmarks; the names themselves come from the registries
(:data:`~sindyc_ev.control.registry.CONTROLLERS`,
:data:`~sindyc_ev.identification.libraries.LIBRARIES`).

Prediction models: ``"true"`` (the nonlinear model itself), a library name
(a SINDyC surrogate identified from simulated data of the plant, on the one
dataset of :func:`identification_dataset`), or the path of an exported
surrogate JSON file. Each controller's default comes from its registry entry:
NMPC on the nonlinear model, QP-MPC on the learned linear model, LTV-QP on the
system's own nonlinear library (the EV's ``"physics"``: degree 2 plus the power
products of the battery current and Joule heat, see ``docs/identification.md``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from sindyc_ev.closed_loop import ClosedLoopResult
from sindyc_ev.control.registry import CONTROLLERS, make_controller, prediction_library
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import IdentificationError, MissingFileError, UsageError
from sindyc_ev.ev.cycles import DriveCycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.economic import EconomicCost, EconomicSettings
from sindyc_ev.ev.health import VehicleHealthCriteria
from sindyc_ev.ev.planner import Planner, PlanResult
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.ev.road import Road, nominal_road, perturbed_road
from sindyc_ev.health import assess, percent_change
from sindyc_ev.identification.libraries import LIBRARIES

__all__ = [
    "identification_dataset",
    "fit_surrogate",
    "dataset_key",
    "surrogate_key",
    "plant_key",
    "cached_dataset",
    "load_surrogate_for",
    "prediction_model",
    "plan_trip",
    "make_road",
    "LowLevelRun",
    "run_controllers",
]


def identification_dataset(
    model,
    *,
    seed: int = 0,
    quick: bool = False,
    dt_s: float = 1.0,
    signal: str = "am-prbs",
    amplitude: float = 0.5,
    test_cycle: str | None = "ftp75",
):
    """The identification data every command fits its surrogates on (the one definition of its size,
    :func:`~sindyc_ev.identification.datasets.dataset_size`; ``quick``: the small one, no test cycle)."""
    from sindyc_ev.identification.datasets import dataset_size, generate_dataset
    from sindyc_ev.signals import excitation_design

    size = dataset_size(quick, dt_s)
    design = (
        {"test_cycle": None if quick else test_cycle}
        if "test_cycle" in excitation_design(model).dataset_options
        else {}
    )
    return generate_dataset(model, seed=seed, dt_s=dt_s, signal=signal, amplitude=amplitude, **design, **size)


def fit_surrogate(dataset, library: str, *, kind: str = "continuous", **estimator_kw):
    """The SINDyC surrogate of ``library`` fitted on ``dataset`` (threshold chosen on its validation
    trajectories), without the validation report of :func:`~sindyc_ev.identification.pipeline.identify`."""
    from sindyc_ev.identification.estimator import SINDyCEstimator

    est = SINDyCEstimator(library=library, kind=kind, dt_s=dataset.dt_s, **estimator_kw)
    est.fit(dataset.trajectories("train"), validation=dataset.trajectories("validation"), system=dataset.system)
    return est.surrogate_


def plant_key(plant) -> tuple:
    """What identifies a plant in a cache: its name and its parameters (two cars built from the same
    model with other parameters are two plants)."""
    import json

    return (plant.name, json.dumps(plant.params_dict(), sort_keys=True, default=str))


def surrogate_key(plant, library: str, seed: int, quick: bool) -> tuple:
    """The key of a surrogate in a cache: ``(plant_key, library, seed, quick)``."""
    return (plant_key(plant), library, seed, quick)


def dataset_key(plant, seed: int, quick: bool) -> tuple:
    """The key of the identification dataset in a surrogate cache (beside :func:`surrogate_key`);
    the study puts its dataset there."""
    return ("dataset", plant_key(plant), seed, quick)


def cached_dataset(plant, seed: int, quick: bool, cache: dict | None):
    """The identification dataset of ``plant`` from ``cache``, simulated (and stored) if absent."""
    key = dataset_key(plant, seed, quick)
    if cache is not None and key in cache:
        return cache[key]
    dataset = identification_dataset(plant, seed=seed, quick=quick)
    if cache is not None:
        cache[key] = dataset
    return dataset


def prediction_model(spec: str, true_model, *, seed: int = 0, quick: bool = False, cache: dict | None = None):
    """Resolve a prediction-model spec: ``"true"``, a library name
    (:data:`sindyc_ev.identification.libraries.LIBRARIES`), or a surrogate JSON path."""
    if spec == "true":
        return true_model
    if spec in LIBRARIES:
        key = surrogate_key(true_model, spec, seed, quick)
        if cache is not None and key in cache:
            return cache[key]
        sur = fit_surrogate(cached_dataset(true_model, seed, quick, cache), spec)
        if cache is not None:
            cache[key] = sur
        return sur
    path = Path(spec)
    if not path.exists():
        raise MissingFileError(
            f"prediction model {spec!r} is neither 'true', a library "
            f"({', '.join(LIBRARIES)}) nor an existing surrogate file"
        )
    return load_surrogate_for(path, true_model)


def load_surrogate_for(path, system):
    """The surrogate saved at ``path``, checked to have ``system``'s states and inputs."""
    from sindyc_ev.identification.export import load_surrogate
    from sindyc_ev.systems import file_source

    sur = load_surrogate(path)
    if sur.shifts:
        raise UsageError(
            f"surrogate {path} is in delay coordinates (identify --lags: states {sur.state_names}); a closed "
            "loop on it would need the past samples of the plant as the controller's state, which track does "
            "not keep yet: identify without --lags for control"
        )
    if tuple(sur.state_names) != tuple(system.state_names) or tuple(sur.input_names) != tuple(system.input_names):
        raise UsageError(
            f"surrogate {path} has states {sur.state_names} and inputs {sur.input_names}, "
            f"the plant has {system.state_names} and {system.input_names}: identify "
            f"it on the {system.name} model"
        )
    if file_source(sur.system_info) is not None and system.name == sur.model_name:
        try:  # the system of a user's file, given on the command line (never imported from the JSON)
            sur.attach_system(system)
        except IdentificationError as exc:
            raise UsageError(f"{path}: {exc}") from None
    return sur


def _robust_settings(plant, model, settings, economic, seed, quick, noise_std, cache):
    """The economic settings of a robust controller: ``economic`` with tube margins from the
    validation data of the identification dataset."""
    from sindyc_ev.ev.robust import tubes_for

    base = settings or MPCSettings()
    validation = cached_dataset(plant, seed, quick, cache).trajectories("validation")
    tightened, _ = tubes_for(model, validation, base, economic, noise_std=noise_std)
    return tightened


def mark_health(metrics: dict, criteria: VehicleHealthCriteria | None = None, trajectory=None) -> dict:
    """Add ``health`` and the plan comparison (``energy_vs_plan_pct`` or a note) to a vehicle
    run's ``metrics``, in place; returns the health verdict."""
    verdict = assess(
        metrics,
        criteria or VehicleHealthCriteria(),
        states=None if trajectory is None else trajectory.states,
        time_s=None if trajectory is None else trajectory.time_s,
    )
    metrics["health"] = verdict
    pct, why = percent_change(metrics.get("battery_energy_wh"), metrics.get("plan_energy_wh"))
    if not verdict["ok"]:
        pct, why = None, "the run failed: " + "; ".join(verdict["reasons"])
    metrics["energy_vs_plan_pct"] = pct
    if why is not None:
        metrics["energy_vs_plan_note"] = why
    return verdict


def plan_trip(model, cycle: DriveCycle, settings: PlannerSettings | None = None, x0=None) -> PlanResult:
    """The high-level plan over the whole cycle (energy objective by default)."""
    return Planner(model, cycle, settings).plan(x0)


def make_road(
    cycle: DriveCycle, seed: int | None, max_deviation_mps: float = 1.0, eps_v_mps: float = 1.5, stops: str = "creep"
) -> Road:
    """The nominal road (``seed=None``) or a seeded perturbation of it; ``stops="hold"``: v = 0 at
    the road's stops (see :attr:`~sindyc_ev.ev.planner_settings.PlannerSettings.stops`)."""
    if seed is None:
        return nominal_road(cycle, eps_v_mps, stops=stops)
    return perturbed_road(cycle, int(seed), max_deviation_mps=max_deviation_mps, eps_v_mps=eps_v_mps, stops=stops)


@dataclass
class LowLevelRun:
    """One controller's closed loop with the names it was built from."""

    controller: str
    prediction: str
    result: ClosedLoopResult
    setup_time_s: float


def run_controllers(
    names,
    plant,
    plan: PlanResult,
    road: Road,
    *,
    predictions: dict[str, str] | None = None,
    settings: MPCSettings | None = None,
    economic: EconomicSettings | None = None,
    seed: int = 0,
    quick: bool = False,
    progress: bool = True,
    noise_std: dict | None = None,
    noise_seed: int = 0,
    duration_s: float | None = None,
    cache: dict | None = None,
    health: VehicleHealthCriteria | None = None,
    step_budget_s: float | None = None,
) -> list[LowLevelRun]:
    """Run each controller in ``names`` in closed loop on ``plant`` along ``road``.

    Each controller has the settings ``settings`` and the economic cost on ``plan`` and ``road``
    with ``economic`` (a robust controller's with its tube margins added).

    Every run's ``metrics["health"]`` is the verdict of :func:`sindyc_ev.health.assess`
    under ``health``; ``energy_vs_plan_pct`` is given only for a healthy run against a plan
    that is not near zero (else ``None`` and ``energy_vs_plan_note`` says why). A step slower
    than ``step_budget_s`` (the solvers stop at it) falls back and counts as a timeout.
    """
    traj = plan.to_trajectory() if hasattr(plan, "to_trajectory") else plan
    cache = {} if cache is None else cache
    runs = []
    for name in names:
        spec = (predictions or {}).get(name) or prediction_library(name, plant)
        model = prediction_model(spec, plant, seed=seed, quick=quick, cache=cache)
        t0 = time.perf_counter()
        econ = economic
        if CONTROLLERS.get(name).robust:
            econ = _robust_settings(plant, model, settings, economic, seed, quick, noise_std, cache)
        ctrl = make_controller(name, model, EconomicCost(traj, road, econ), settings).setup()
        setup_s = time.perf_counter() - t0
        res = run_closed_loop(
            ctrl,
            plant,
            traj,
            road,
            progress=progress,
            noise_std=noise_std,
            noise_seed=noise_seed,
            duration_s=duration_s,
            dt_s=ctrl.settings.dt_s,
            step_budget_s=step_budget_s,
        )
        res.metrics.update(
            {
                "prediction_model": spec if spec == "true" or spec in LIBRARIES else str(spec),
                "setup_time_s": setup_s,
                "plan_energy_wh": float(plan.battery_energy_wh) if hasattr(plan, "battery_energy_wh") else None,
            }
        )
        mark_health(res.metrics, health, res.trajectory)
        runs.append(LowLevelRun(name, spec, res, setup_s))
    return runs
