"""The whole study in one pipeline: data → surrogates → plan → closed loops → summary → report.

One function per stage; each returns plain data and writes its artefacts into a
folder it is given. :func:`run_study` chains them inside a
:func:`sindyc_ev.io.run_folder`, so an interrupted or failed study leaves no
half-written output. Every number of the report comes from ``summary.json``,
which gathers the dictionaries the stages wrote (the same objects, written once).

Layout of a study folder::

    config.toml            the configuration as used, every key resolved
    summary.json           every metric below, the stage times and package versions
    report.md, report.html the report (rendered from summary.json; HTML self-contained)
    identification/<library>/surrogate.json, validation.json, pareto.png, rollout_<set>.png
    plan/plan.csv, metrics.json, plan_*.png
    closed_loop/<nominal|perturbed-seed<N>>/closed_loop.png, closed_loop_zoom.png,
                           <controller>/closed_loop.csv, metrics.json
    energy_by_controller.png, energy_audit.png   battery energy of every run; where it goes
    real_vehicles/validation.csv, summary.json, parity.png, error_histogram.png (EPA tests; not in quick runs)
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from sindyc_ev.ev.config import StudyConfig

__all__ = [
    "StudyLog",
    "IdentifiedSurrogate",
    "package_versions",
    "load_inputs",
    "generate_data",
    "identify_surrogates",
    "plan_stage",
    "closed_loop_stage",
    "energy_comparison_stage",
    "energy_audit_stage",
    "real_vehicles_stage",
    "run_study",
    "resolve_jobs",
    "SUMMARY_SCHEMA",
]

SUMMARY_SCHEMA = "sindyc-ev/study-summary"
_PACKAGES = ("numpy", "scipy", "casadi", "pysindy", "cvxpy", "osqp", "scikit-learn", "matplotlib", "sindyc-ev")


@dataclass
class StudyLog:
    """Stage times and one-line summaries of a study.

    Parameters
    ----------
    echo : callable or None, default=print
        Called with each stage's summary line (``None``: silent).
    """

    echo: object = print
    times_s: dict = field(default_factory=dict)
    lines: list = field(default_factory=list)

    def done(self, stage: str, seconds: float, line: str) -> None:
        """Record ``stage``'s wall time and print its summary line."""
        self.times_s[stage] = seconds
        self.lines.append((stage, seconds, line))
        if self.echo is not None:
            self.echo(f"[{stage}] {line} ({seconds:.1f} s)")

    def replay(self, lines) -> None:
        """Record and print the ``(stage, seconds, line)`` entries another log (a worker's) holds."""
        for stage, seconds, line in lines:
            self.done(stage, seconds, line)


@dataclass
class IdentifiedSurrogate:
    """One identified library: the estimator, its validation report and its summary entry."""

    library: str
    estimator: object
    report: dict
    summary: dict


def package_versions() -> dict:
    """Versions of Python and of the packages a study depends on."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        out[name] = None
        # CVXPY ships as "cvxpy" (with SCS, Clarabel, HiGHS) or "cvxpy-base" (the project's, no solvers)
        for dist in (name + "-base", name) if name == "cvxpy" else (name,):
            try:
                out[name] = importlib.metadata.version(dist)
                break
            except importlib.metadata.PackageNotFoundError:  # pragma: no cover
                continue
    return out


def load_inputs(cfg: StudyConfig):
    """The plant model and the (possibly shortened) drive cycle of ``cfg``."""
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.models import make_model

    cycle = load_cycle(cfg.study.cycle)
    if cfg.cycle_duration_s is not None and cfg.cycle_duration_s < cycle.time_s[-1] - cycle.time_s[0]:
        cycle = cycle.head(cfg.cycle_duration_s)
    return make_model(cfg.study.model, cfg.params), cycle


def generate_data(cfg: StudyConfig, log: StudyLog | None = None, *, progress: bool = False):
    """Simulate the identification dataset (:func:`~sindyc_ev.identification.datasets.generate_dataset`)."""
    from sindyc_ev.identification.datasets import generate_dataset

    t0 = time.perf_counter()
    kw = cfg.dataset_kwargs()
    ds = generate_dataset(cfg.study.model, params=cfg.params, progress=progress, **kw)
    if log is not None:
        n = {role: len(getattr(ds, role)) for role in ("train", "validation", "test")}
        log.done(
            "data",
            time.perf_counter() - t0,
            f"{ds.n_samples} training samples ({n['train']} train / {n['validation']} validation / "
            f"{n['test']} test trajectories, {kw['signal']}, seed {kw['seed']})",
        )
    return ds


#: Predictors of the identification summary: the surrogate, the baselines, the references.
_SUMMARY_PREDICTORS = ("sindyc", "jacobian", "dmdc", "persistence", "noise_floor")

#: What the NRMSE entries of a library's summary hold (written into the summary beside them).
_NRMSE_KEYS = {
    "test_window_nrmse_mean_pct": "headline: rollouts re-started every window_s, NRMSE of each test "
    "trajectory (its own range), averaged over the test trajectories, in %",
    "test_full_nrmse_mean_pct": "headline: full free run from each test trajectory's first sample, "
    "per-trajectory NRMSE averaged over the test trajectories, in %",
    "test_window_nrmse_pct": "windows of window_s, NRMSE of the pooled test set (range of the pooled set: "
    "smaller when runs sit at different levels), in %",
    "test_full_nrmse_pct": "full free runs, NRMSE of the pooled test set, in %",
    "predictors": "sindyc = the surrogate; jacobian, dmdc = baselines; persistence = hold the state "
    "(window start / first sample); noise_floor = the true model on the noisy measurements "
    "(null: the test data are noise-free, the floor is 0)",
}


def _nrmse_pct(
    report: dict, predictor: str, role: str = "test", horizon: str = "window", group: str = "pooled"
) -> dict | None:
    """``{state: 100 × nrmse}`` of one predictor, set, horizon and group; ``None`` when the
    predictor was not evaluated on that set (a skipped Jacobian, a noise-free set's noise floor)."""
    res = report["metrics"].get(predictor, {}).get(role)
    if res is None:
        return None
    return {state: 100.0 * v["nrmse"] for state, v in res[group][horizon].items()}


def _nrmse_summary(report: dict) -> dict:
    """The NRMSE entries of a library's summary (see :data:`_NRMSE_KEYS`)."""
    spec = {
        "test_window_nrmse_pct": ("window", "pooled"),
        "test_full_nrmse_pct": ("full", "pooled"),
        "test_window_nrmse_mean_pct": ("window", "mean"),
        "test_full_nrmse_mean_pct": ("full", "mean"),
    }
    out = {
        key: {name: _nrmse_pct(report, name, "test", h, g) for name in _SUMMARY_PREDICTORS}
        for key, (h, g) in spec.items()
    }
    out["nrmse_keys"] = dict(_NRMSE_KEYS)
    return out


def identify_surrogates(
    cfg: StudyConfig, dataset, folder: str | Path, *, progress: bool = True, log: StudyLog | None = None
) -> dict[str, IdentifiedSurrogate]:
    """Fit one SINDyC surrogate per ``[identification] libraries`` and write its artefacts.

    Writes ``folder/<library>/surrogate.json``, ``validation.json``, ``pareto.png`` and
    ``rollout_<test set>.png`` (the last test trajectory: the test cycle in a full run).
    """
    from sindyc_ev.identification.export import save_surrogate
    from sindyc_ev.identification.pipeline import identify
    from sindyc_ev.io import write_json
    from sindyc_ev.plots.identification import plot_pareto, plot_rollout

    t0 = time.perf_counter()
    ident = cfg.identification
    out: dict[str, IdentifiedSurrogate] = {}
    test_name, test_traj = dataset.test[-1]
    bar = tqdm(ident.libraries, desc="identify", unit="library", disable=not progress, leave=False)
    shared: dict = {}  # the baselines and references, evaluated once for every library (same dataset)
    for lib in bar:
        bar.set_postfix_str(f"{lib}, {len(cfg.thresholds)} thresholds")
        est, report = identify(
            dataset,
            library=lib,
            kind=ident.kind,
            window_s=ident.window_s,
            thresholds=cfg.thresholds,
            progress=progress,
            baseline_cache=shared,
        )
        sub = Path(folder) / lib
        sub.mkdir(parents=True, exist_ok=True)
        save_surrogate(est.surrogate_, sub / "surrogate.json")
        write_json(sub / "validation.json", report)
        plot_pareto(
            est.sweep_,
            sub / "pareto.png",
            selected=est.threshold_,
            title=f"{dataset.model_name}, {lib}: threshold sweep",
            window_s=ident.window_s,
        )
        plot_rollout(
            est.surrogate_,
            test_traj,
            sub / f"rollout_{test_name}.png",
            title=f"{est.surrogate_.name} on {test_name}",
            window_s=ident.window_s,
        )
        rel = Path(folder).name
        summary = {
            "library": lib,
            "surrogate": f"{rel}/{lib}/surrogate.json",
            "validation": f"{rel}/{lib}/validation.json",
            "figures": [f"{rel}/{lib}/pareto.png", f"{rel}/{lib}/rollout_{test_name}.png"],
            "threshold": est.threshold_,
            "nonzero_terms": report["fit"]["nonzero_terms"],
            "n_features": report["fit"]["n_features"],
            "fit_time_s": est.fit_time_s_,
            "n_samples": est.n_samples_,
            "equations": est.surrogate_.equations(),
            **_nrmse_summary(report),
        }
        out[lib] = IdentifiedSurrogate(lib, est, report, summary)
    if log is not None:
        parts = ", ".join(
            f"{lib}: {s.summary['nonzero_terms']} terms, v "
            f"{s.summary['test_window_nrmse_mean_pct']['sindyc']['v_mps']:.2f} % NRMSE"
            for lib, s in out.items()
        )
        parts += f" ({ident.window_s:g}-s windows, mean over the test runs)"
        log.done("identification", time.perf_counter() - t0, parts)
    return out


def plan_stage(cfg: StudyConfig, plant, cycle, folder: str | Path, *, log: StudyLog | None = None):
    """The high-level plan, its exact-cycle baseline and figures, written into ``folder``.

    Returns
    -------
    plan : PlanResult
    metrics : dict
        :meth:`PlanResult.metrics` plus the baseline energy and the saving; also
        written as ``folder/metrics.json``.
    """
    from sindyc_ev.ev.baseline import plan_metrics
    from sindyc_ev.ev.planner import Planner
    from sindyc_ev.ev.plots.plan import plot_plan
    from sindyc_ev.ev.report import saving_text
    from sindyc_ev.io import write_json

    t0 = time.perf_counter()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    x0 = plant.default_x0(cfg.study.soc0_pct)
    planner = Planner(plant, cycle, cfg.planner)
    plan = planner.plan(x0)
    metrics = plan_metrics(plan, plant, cycle, x0, cfg.planner, build_time_s=planner.build_time_s)
    e_plan, e_base = metrics["battery_energy_wh"], metrics["baseline_energy_wh"]
    metrics["stops"] = _stops_comparison(plant, cycle, x0, cfg.planner, plan, e_base)
    plan.to_trajectory().to_csv(folder / "plan.csv")
    write_json(folder / "metrics.json", metrics)
    figures = plot_plan(plan, folder, title=f"{cycle.name}, {plant.name} model: high-level plan")
    metrics_out = dict(metrics)
    metrics_out["figures"] = [f"{folder.name}/{Path(f).name}" for f in figures]
    if log is not None:
        log.done(
            "plan",
            time.perf_counter() - t0,
            f"{plan.status} in {plan.iterations} iterations; {e_plan:.1f} Wh vs {e_base:.1f} Wh "
            f"driving the cycle exactly ({saving_text(metrics)})",
        )
    return plan, metrics_out


def _stops_comparison(plant, cycle, x0, settings, plan, baseline_wh: float) -> dict:
    """The plan's energy and saving with both stop handlings (the configured plan and one more
    plan with the other; see ``PlannerSettings.stops``)."""
    from dataclasses import replace

    from sindyc_ev.errors import PlannerError
    from sindyc_ev.ev.planner import Planner
    from sindyc_ev.health import percent_change

    out = {"configured": settings.stops}
    for mode in ("creep", "hold"):
        if mode == settings.stops:
            energy, status = plan.battery_energy_wh, plan.status
        else:
            try:
                other = Planner(plant, cycle, replace(settings, stops=mode)).plan(x0)
            except PlannerError as exc:
                out[mode] = {"battery_energy_wh": None, "saving_pct": None, "status": f"failed: {exc}"}
                continue
            energy, status = other.battery_energy_wh, other.status
        change, _ = percent_change(energy, baseline_wh)
        out[mode] = {
            "battery_energy_wh": float(energy),
            "saving_pct": None if change is None else -change,
            "status": status,
        }
    return out


def _study_road(cfg: StudyConfig, cycle, road_seed: int | None):
    """The study's road of ``road_seed`` (None: the nominal road)."""
    from sindyc_ev.ev.experiments import make_road

    return make_road(cycle, road_seed, cfg.road.max_deviation_mps, cfg.planner.speed_tolerance_mps, cfg.planner.stops)


def _road_runs(cfg: StudyConfig, plant, plan, road, names, models: dict, dataset, *, progress: bool = False):
    """The closed loops of the controllers ``names`` on ``road``, their prediction models taken from
    ``models`` (``{library: surrogate}``, handed to
    :func:`~sindyc_ev.ev.experiments.run_controllers` through its cache: nothing is identified again)."""
    from sindyc_ev.ev.experiments import dataset_key, run_controllers, surrogate_key

    predictions = {n: cfg.controllers.prediction[n] for n in names}
    seed, quick = cfg.identification.seed, cfg.study.quick
    cache = {surrogate_key(plant, lib, seed, quick): sur for lib, sur in models.items()}
    if dataset is not None:  # the tube margins of a robust controller use its validation data
        cache[dataset_key(plant, seed, quick)] = dataset
    missing = [p for p in predictions.values() if p != "true" and p not in models]
    if missing:
        raise ValueError(f"prediction model(s) {missing} were not identified; add them to [identification] libraries")
    runs = run_controllers(
        names,
        plant,
        plan,
        road,
        predictions=predictions,
        settings=cfg.mpc,
        economic=cfg.economic,
        seed=seed,
        quick=quick,
        progress=progress,
        cache=cache,
        health=getattr(cfg, "health", None),
    )
    if sum(k != dataset_key(plant, seed, quick) for k in cache) != len(models):  # pragma: no cover - guarded above
        raise RuntimeError("run_controllers identified a surrogate again")
    return runs


def closed_loop_stage(
    cfg: StudyConfig,
    plant,
    plan,
    cycle,
    road_seed: int | None,
    surrogates: dict[str, IdentifiedSurrogate],
    folder: str | Path,
    *,
    progress: bool = True,
    log: StudyLog | None = None,
    dataset=None,
    runs=None,
) -> dict:
    """Every configured controller in closed loop on one road; writes ``folder/<road>/``.

    The prediction models are the surrogates of :func:`identify_surrogates`, handed to
    :func:`sindyc_ev.ev.experiments.run_controllers` through its cache (nothing is identified
    twice). ``runs``: the road's closed loops already run (one
    :class:`~sindyc_ev.ev.experiments.LowLevelRun` per controller, in the configured order, as
    the parallel study's workers return them); only the files, figures and entry are made here.

    Returns
    -------
    dict
        ``name``, ``kind``, ``seed``, ``folder``, ``figure`` (``closed_loop.png``), ``zoom_figure``
        (``closed_loop_zoom.png``) with its ``zoom_windows``, ``figures`` (both),
        ``difference_reference`` (what the figures' difference panels subtract: ``"nmpc"`` or
        ``"plan"``), ``rows`` (the comparison table, :func:`~sindyc_ev.ev.report.comparison_table`)
        and ``metrics`` (each controller's ``metrics.json``), ``wall_s``.
    """
    from sindyc_ev.ev.plots.closed_loop import (
        difference_reference,
        plot_closed_loop,
        plot_closed_loop_zoom,
        zoom_windows,
    )
    from sindyc_ev.ev.report import comparison_table, energy_cell

    t0 = time.perf_counter()
    road = _study_road(cfg, cycle, road_seed)
    if runs is None:
        models = {lib: s.estimator.surrogate_ for lib, s in surrogates.items()}
        runs = _road_runs(cfg, plant, plan, road, list(cfg.controllers.names), models, dataset, progress=progress)
        loops_s = time.perf_counter() - t0
    else:  # the workers' own times (setup and closed loop of each run), which overlapped in parallel
        loops_s = sum(r.setup_time_s + r.result.metrics["total_wall_s"] for r in runs)
    t_files = time.perf_counter()
    slug = "nominal" if road_seed is None else f"perturbed-seed{road_seed}"
    out = Path(folder) / slug
    for r in runs:
        (out / r.controller).mkdir(parents=True, exist_ok=True)
        r.result.write(out / r.controller)
    title = f"low level vs high level on {road.name} ({plant.name} model)"
    results, plan_traj = [r.result for r in runs], plan.to_trajectory()
    plot_closed_loop(results, plan_traj, road, out / "closed_loop.png", title=title, plant=plant)
    windows = zoom_windows(cycle.time_s, cycle.speed_mps)  # from the nominal cycle: the same on every road
    plot_closed_loop_zoom(
        results,
        plan_traj,
        road,
        out / "closed_loop_zoom.png",
        windows=windows,
        title=f"windows of {road.name} seen closely ({plant.name} model)",
    )
    rel = f"{Path(folder).name}/{slug}"
    entry = {
        "name": road.name,
        "kind": "nominal" if road_seed is None else "perturbed",
        "seed": road_seed,
        "max_deviation_mps": None if road_seed is None else cfg.road.max_deviation_mps,
        "folder": rel,
        "figure": f"{rel}/closed_loop.png",
        "zoom_figure": f"{rel}/closed_loop_zoom.png",
        "figures": [f"{rel}/closed_loop.png", f"{rel}/closed_loop_zoom.png"],
        "zoom_windows": windows,
        "difference_reference": difference_reference(results),
        "rows": comparison_table(runs),
        "failed": [r.controller for r in runs if not r.result.metrics["health"]["ok"]],
        "metrics": {r.controller: r.result.metrics for r in runs},
        "metrics_files": {r.controller: f"{rel}/{r.controller}/metrics.json" for r in runs},
        "wall_s": loops_s + time.perf_counter() - t_files,
    }
    if log is not None:
        parts = ", ".join(f"{row['controller']} {energy_cell(row)}" for row in entry["rows"])
        log.done(f"closed loop {road.name}", entry["wall_s"], parts)
    return entry


def energy_comparison_stage(plan_metrics: dict, roads: list[dict], folder: str | Path) -> dict:
    """The battery energy of every controller on every road against the plan's: the grouped bars
    ``energy_by_controller.png`` (:func:`~sindyc_ev.ev.plots.closed_loop.plot_energy_by_controller`); failed
    runs are drawn hollow and marked. Returns ``{"figure", "roads"}``."""
    from sindyc_ev.ev.plots.closed_loop import plot_energy_by_controller

    energies = {road["name"]: {row["controller"]: row["battery_energy_wh"] for row in road["rows"]} for road in roads}
    failed = {road["name"]: list(road["failed"]) for road in roads}
    path = plot_energy_by_controller(
        energies,
        Path(folder) / "energy_by_controller.png",
        plan_wh=plan_metrics["battery_energy_wh"],
        baseline_wh=plan_metrics.get("baseline_energy_wh"),
        failed=failed,
        title="Battery energy of every controller on every road (on the plant)",
    )
    return {"figure": path.name, "roads": list(energies)}


def energy_audit_stage(plan_metrics: dict, road: dict, folder: str | Path) -> dict | None:
    """Where the energy goes: the audits of the cycle driven exactly, the plan and each healthy
    controller on ``road`` (:mod:`sindyc_ev.ev.energy`), the stacked-bar figure
    ``energy_audit.png`` and the reading; None when the plant has no audit."""
    from sindyc_ev.ev.energy import audit_reading
    from sindyc_ev.ev.plots.closed_loop import plot_energy_audit

    base, plan = plan_metrics.get("baseline_energy_audit_wh"), plan_metrics.get("energy_audit_wh")
    if base is None or plan is None:
        return None
    runs = {"cycle driven exactly": base, "plan": plan}
    for name, m in road["metrics"].items():
        if m.get("energy_audit_wh") is not None and m["health"]["ok"]:
            runs[f"{name} ({road['name']})"] = m["energy_audit_wh"]
    path = plot_energy_audit(
        runs, Path(folder) / "energy_audit.png", title="Where the battery energy goes (Wh, on the plant)"
    )
    return {
        "figure": path.name,
        "runs": runs,
        "reading": audit_reading(base, plan, run_label="The plan (its inputs replayed on the plant)"),
    }


def real_vehicles_stage(folder: str | Path, *, log: StudyLog | None = None) -> dict:
    """The EPA validation (:func:`sindyc_ev.ev.epa.calibration.validate_epa`, per-vehicle calibration
    included, no cross-validation) written into ``folder``; returns its summary entry."""
    from sindyc_ev.ev.epa.calibration import targets_met, validate_epa, validation_csv
    from sindyc_ev.ev.plots.epa import plot_error_histogram, plot_parity
    from sindyc_ev.io import atomic_write_text, write_json

    t0 = time.perf_counter()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    res = validate_epa(per_vehicle=True, cross_validate=False)
    summary = dict(res.summary, targets_met=targets_met(res.summary))
    atomic_write_text(folder / "validation.csv", validation_csv(res.rows))
    write_json(folder / "summary.json", summary)
    rel = folder.name
    plot_parity(res.rows, folder / "parity.png")
    plot_error_histogram(res.rows, folder / "error_histogram.png")
    entry = dict(
        summary,
        figures=[f"{rel}/parity.png", f"{rel}/error_histogram.png"],
        files={"validation": f"{rel}/validation.csv", "summary": f"{rel}/summary.json"},
        wall_s=time.perf_counter() - t0,
    )
    if log is not None:
        h = summary["heldout"]
        log.done(
            "real vehicles",
            entry["wall_s"],
            f"EPA tests, held-out makes: UDDS median |error| {h['udds']['median_abs_error_pct']:.1f} %, "
            f"Highway {h['highway']['median_abs_error_pct']:.1f} %",
        )
    return entry


# -- the parallel study (run_study(jobs > 1)): stages and closed loops as tasks of a loky pool -------
def _task(kind: str, *args):
    """One task of the parallel study, run in a loky worker with BLAS pinned to one thread.

    Returns ``(result, log lines)``; the lines are replayed into the study's log (see
    :meth:`StudyLog.replay`).
    """
    from threadpoolctl import threadpool_limits

    log = StudyLog(echo=None)
    with threadpool_limits(limits=1):
        if kind == "identify":
            cfg, folder = args
            ds = generate_data(cfg, log)
            out = identify_surrogates(cfg, ds, folder, progress=False, log=log)
            result = (ds, out)
        elif kind == "plan":
            cfg, folder = args
            plant, cycle = load_inputs(cfg)
            result = plan_stage(cfg, plant, cycle, folder, log=log)
        elif kind == "real vehicles":
            (folder,) = args
            result = real_vehicles_stage(folder, log=log)
        elif kind == "closed loop":
            cfg, plan, road_seed, name, models, dataset = args
            plant, cycle = load_inputs(cfg)
            road = _study_road(cfg, cycle, road_seed)
            result = _road_runs(cfg, plant, plan, road, [name], models, dataset)[0]
        else:  # pragma: no cover - the scheduler below names only these
            raise ValueError(f"unknown study task {kind!r}")
    return result, log.lines


def resolve_jobs(jobs: int) -> int:
    """The number of worker processes ``jobs`` means: ``-1`` one per core, ``N >= 1`` N."""
    from sindyc_ev.parallel import check_jobs, usable_cores

    check_jobs(jobs)
    return usable_cores() if jobs == -1 else jobs


def _stop_workers(executor) -> None:
    """Kill the study's loky workers and wait for them to be gone (so that none writes into the run
    folder after it is removed)."""
    try:
        executor.shutdown(wait=True, kill_workers=True)
    except Exception:  # noqa: BLE001 - best effort while the study is stopping anyway
        pass


def _parallel_stages(cfg: StudyConfig, tmp: Path, plant, cycle, log: StudyLog, jobs: int, *, epa: bool):
    """Identification, plan, EPA validation and every closed loop on a pool of ``jobs`` loky workers.

    The dependencies are kept (a closed loop starts when its plan and prediction model exist:
    NMPC on the true model right after the plan, the others after the identification); each task
    is the serial code on the same inputs, so the numbers are the serial run's. This process
    writes each road's files and figures as soon as its closed loops are back.

    Returns ``(dataset, surrogates, plan, plan_metrics, roads, real)``.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    from joblib.externals.loky import ProcessPoolExecutor

    from sindyc_ev.control.registry import CONTROLLERS

    names = list(cfg.controllers.names)
    seeds = list(cfg.roads())
    n_tasks = 2 + int(epa) + len(names) * len(seeds)
    # a pool of the study's own, not loky's process-wide reusable executor: joblib's Parallel (the
    # identification's --jobs, campaigns) reuses that one and needs it to be joblib's own kind
    executor = ProcessPoolExecutor(max_workers=max(1, min(jobs, n_tasks)))
    pending: dict = {}
    try:

        def submit(kind, *args, key=None):
            pending[executor.submit(_task, kind, *args)] = (kind, key)

        submit("identify", cfg, tmp / "identification")
        submit("plan", cfg, tmp / "plan")
        if epa:
            submit("real vehicles", tmp / "real_vehicles")
        ds = surrogates = plan = plan_metrics = real = None
        runs: dict = {seed: {} for seed in seeds}
        roads: dict = {}
        started: set = set()

        def start_loops():
            for name in names:  # NMPC on the true model needs only the plan
                robust = CONTROLLERS.get(name).robust  # its tubes use the identification's validation data
                needs_ident = robust or cfg.controllers.prediction[name] != "true"
                if name in started or plan is None or (needs_ident and surrogates is None):
                    continue
                started.add(name)
                models = {} if surrogates is None else {lib: s.estimator.surrogate_ for lib, s in surrogates.items()}
                for seed in seeds:
                    submit("closed loop", cfg, plan, seed, name, models, ds if robust else None, key=(seed, name))

        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=lambda f: list(pending).index(f)):
                kind, key = pending.pop(fut)
                result, lines = fut.result()
                log.replay(lines)
                if kind == "identify":
                    ds, surrogates = result
                elif kind == "plan":
                    plan, plan_metrics = result
                elif kind == "real vehicles":
                    real = result
                else:
                    seed, name = key
                    runs[seed][name] = result
                    if len(runs[seed]) == len(names):  # the road is complete: its files and figures
                        roads[seed] = closed_loop_stage(
                            cfg,
                            plant,
                            plan,
                            cycle,
                            seed,
                            surrogates,
                            tmp / "closed_loop",
                            log=log,
                            runs=[runs[seed][n] for n in names],
                        )
                start_loops()
    except BaseException:  # Ctrl-C, SIGTERM (raised as KeyboardInterrupt), a failed task
        _stop_workers(executor)
        raise
    executor.shutdown(wait=True)
    return ds, surrogates, plan, plan_metrics, [roads[seed] for seed in seeds], real


def _ordered_times(times_s: dict, roads: list[dict]) -> dict:
    """The stage times in the serial run's order (a parallel run's stages finish in any order)."""
    order = ["data", "identification", "plan", *(f"closed loop {r['name']}" for r in roads), "real vehicles"]
    return {k: times_s[k] for k in sorted(times_s, key=lambda k: order.index(k) if k in order else len(order))}


def _dataset_summary(ds) -> dict:
    return {
        "model": ds.model_name,
        "n_samples": ds.n_samples,
        "dt_s": ds.dt_s,
        "train": [n for n, _ in ds.train],
        "validation": [n for n, _ in ds.validation],
        "test": [n for n, _ in ds.test],
        "metadata": ds.metadata,
    }


def run_study(
    cfg: StudyConfig,
    out_dir: str | Path,
    *,
    force: bool = False,
    progress: bool = True,
    echo=print,
    command: str | None = None,
    jobs: int = 1,
) -> dict:
    """Run the whole study of ``cfg`` into ``out_dir`` (see the module docstring for the layout).

    Parameters
    ----------
    cfg : StudyConfig
    out_dir : path-like
        Run folder; it appears only when the whole study succeeded.
    force : bool, default=False
        Replace an existing ``out_dir`` (otherwise :class:`~sindyc_ev.io.OutputExistsError`
        is raised before any work).
    progress : bool, default=True
        Progress bars (identification, closed loops).
    echo : callable or None, default=print
        Receives the one-line summary of each stage.
    command : str, optional
        The command line, recorded in ``summary.json``.
    jobs : int, default=1
        ``1``: every stage in this process, one after the other. ``N > 1`` (``-1``: one per
        core): the identification, the plan, the EPA validation and each controller's closed
        loop on each road run as tasks of a pool of N loky worker processes (BLAS pinned to one
        thread), as soon as what they need exists; the results are the serial run's, only the
        wall times differ (a stage's time is then its own, and the stages overlap). No progress
        bars then.

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    from sindyc_ev.ev.report import write_report
    from sindyc_ev.io import atomic_write_text, run_folder, write_json

    jobs = resolve_jobs(jobs)
    t_start = time.perf_counter()
    log = StudyLog(echo)
    epa = bool(cfg.study.epa_validation and not cfg.study.quick)
    with run_folder(out_dir, force=force) as tmp:
        atomic_write_text(tmp / "config.toml", cfg.to_toml())
        plant, cycle = load_inputs(cfg)
        if jobs > 1:
            ds, surrogates, plan, plan_metrics, roads, real = _parallel_stages(
                cfg, tmp, plant, cycle, log, jobs, epa=epa
            )
        else:
            ds = generate_data(cfg, log, progress=progress)
            surrogates = identify_surrogates(cfg, ds, tmp / "identification", progress=progress, log=log)
            plan, plan_metrics = plan_stage(cfg, plant, cycle, tmp / "plan", log=log)
            roads = [
                closed_loop_stage(
                    cfg,
                    plant,
                    plan,
                    cycle,
                    seed,
                    surrogates,
                    tmp / "closed_loop",
                    progress=progress,
                    log=log,
                    dataset=ds,
                )
                for seed in cfg.roads()
            ]
            real = real_vehicles_stage(tmp / "real_vehicles", log=log) if epa else None
        audit = energy_audit_stage(plan_metrics, roads[0], tmp)
        comparison = energy_comparison_stage(plan_metrics, roads, tmp)
        summary = {
            "schema": SUMMARY_SCHEMA,
            "schema_version": 1,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
            "command": command,
            "quick": cfg.study.quick,
            "model": plant.name,
            "power_reading": cfg.params.power_reading,
            "cycle": {
                "name": cycle.name,
                "duration_s": float(cycle.time_s[-1] - cycle.time_s[0]),
                "distance_m": cycle.total_distance_m,
            },
            "config_file": "config.toml",
            "versions": package_versions(),
            "identification": {
                "dataset": _dataset_summary(ds),
                "window_s": cfg.identification.window_s,
                "test_set": [n for n, _ in ds.test],
                "libraries": {lib: s.summary for lib, s in surrogates.items()},
            },
            "plan": plan_metrics,
            "roads": roads,
            "real_vehicles": real,
            "energy_audit": audit,
            "energy_comparison": comparison,
            "timing_s": dict(_ordered_times(log.times_s, roads), total=time.perf_counter() - t_start),
            "jobs": jobs,
            "failed_runs": [f"{c} on {r['name']}" for r in roads for c in r["failed"]],
        }
        write_json(tmp / "summary.json", summary)
        write_report(tmp)
    if echo is not None:
        echo(f"study finished in {time.perf_counter() - t_start:.1f} s -> {out_dir}/report.html")
        if summary["failed_runs"]:
            echo(
                f"FAILED closed loop(s): {', '.join(summary['failed_runs'])} (the report marks them; "
                "their numbers are not results)"
            )
    return summary
