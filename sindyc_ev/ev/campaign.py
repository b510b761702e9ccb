"""Monte Carlo campaigns: controllers × seeded scenarios, in parallel on joblib or Dask.

A *scenario* (:class:`Scenario`) is a small frozen record of drawn numbers: the
road perturbation's seed, the plant's parameter mismatch against the nominal
model the controllers use (mass, C_d, R_batt, regeneration efficiency), the
measurement-noise and fault seeds, and the initial SOC, temperature and the
ambient temperature. :func:`draw_scenarios` draws them from
``numpy.random.SeedSequence(seed).spawn(n)`` — scenario *i* depends only on
``(seed, i)``, so a 20-scenario campaign is the prefix of a 50-scenario one.

The expensive shared pieces are made once in the parent (:func:`prepare_campaign`):
the high-level plan on the nominal cycle and model (shipped as arrays), the SINDyC
surrogates (shipped as JSON dictionaries), and the tube margins of ``ltv-robust``
(:mod:`sindyc_ev.ev.robust`). Each work unit (:func:`run_task`) rebuilds plant, road
and controller from those and returns one row of plain numbers; BLAS is pinned to
one thread. There is no global random state, so the rows are the same bit for bit
with ``jobs=1``, ``jobs=N`` (joblib/loky) and a Dask cluster — except the wall-time
columns (:data:`TIMING_COLUMNS`).

Examples
--------
>>> from sindyc_ev.ev.campaign import draw_scenarios
>>> a = draw_scenarios(3, seed=7)
>>> a == draw_scenarios(3, seed=7) and a[:2] == draw_scenarios(2, seed=7)
True
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sindyc_ev.control.registry import CONTROLLERS, controller_names, prediction_library
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import ParameterError, UsageError
from sindyc_ev.ev.economic import EconomicCost, EconomicSettings
from sindyc_ev.ev.health import VehicleHealthCriteria
from sindyc_ev.ev.robust import ParameterBox, TubeSettings, perturbed_params
from sindyc_ev.faults import FaultRates, FaultSchedule
from sindyc_ev.health import assess, percent_change
from sindyc_ev.parallel import cancel_dask, check_jobs, map_tasks

__all__ = [
    "ScenarioSettings",
    "Scenario",
    "draw_scenarios",
    "CampaignContext",
    "prepare_campaign",
    "run_task",
    "run_campaign",
    "CampaignResult",
    "summarise",
    "TIMING_COLUMNS",
    "CAMPAIGN_CONTROLLERS",
    "deterministic_rows",
    "write_campaign",
]

#: Controllers a campaign can run: every registered one (:data:`~sindyc_ev.control.registry.CONTROLLERS`),
#: each on its registered prediction model.
CAMPAIGN_CONTROLLERS = CONTROLLERS.names()
#: Row columns that are wall times (they differ from run to run; all others are bit-identical).
TIMING_COLUMNS = (
    "step_median_ms",
    "step_p95_ms",
    "step_max_ms",
    "total_wall_s",
    "setup_time_s",
    "task_wall_s",
    "worker",
)


def _range(obj, name: str, lo: float | None = None, hi: float | None = None) -> None:
    v = getattr(obj, name)
    if not (
        isinstance(v, tuple)
        and len(v) == 2
        and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)
        and v[0] <= v[1]
    ):
        raise ParameterError(f"{name} must be a (min, max) tuple of finite numbers, got {v!r}")
    if (lo is not None and v[0] < lo) or (hi is not None and v[1] > hi):
        raise ParameterError(f"{name} must lie within [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class ScenarioSettings:
    """What a scenario draws, and from which ranges.

    Parameters
    ----------
    box : ParameterBox, default=ParameterBox()
        Plant-parameter mismatch: mass ±10 %, C_d ±10 %, R_batt ±20 %, regen ±0.05,
        each uniform in its range.
    road_deviation_mps : float, default=1.0
        Bound of the road perturbation (slower / faster traffic segments).
    slowdown_prob : float, default=0.1
        Probability that a traffic segment is a sudden slow-down to −deviation.
    noise_std : tuple of (str, float), default=(("v_mps", 0.02), ("soc_pct", 0.001))
        Gaussian measurement noise per state name.
    soc0_pct : tuple, default=(60.0, 95.0)
        Initial SOC, uniform.
    temp0_c : tuple, default=(15.0, 35.0)
        Initial battery temperature, uniform (thermal models).
    ambient_temp_c : tuple, default=(5.0, 35.0)
        Ambient temperature of the plant, uniform (thermal models).
    faults : FaultRates or None, default=None
        Fault injection per scenario (a seeded :class:`~sindyc_ev.faults.FaultSchedule`).
    """

    box: ParameterBox = field(default_factory=ParameterBox)
    road_deviation_mps: float = 1.0
    slowdown_prob: float = 0.1
    noise_std: tuple = (("v_mps", 0.02), ("soc_pct", 0.001))
    soc0_pct: tuple = (60.0, 95.0)
    temp0_c: tuple = (15.0, 35.0)
    ambient_temp_c: tuple = (5.0, 35.0)
    faults: FaultRates | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.box, ParameterBox):
            raise ParameterError(f"box must be a ParameterBox, got {type(self.box).__name__}")
        if not (isinstance(self.road_deviation_mps, (int, float)) and 0 <= self.road_deviation_mps < 10):
            raise ParameterError(f"road_deviation_mps must be in [0, 10), got {self.road_deviation_mps!r}")
        if not (isinstance(self.slowdown_prob, (int, float)) and 0 <= self.slowdown_prob <= 1):
            raise ParameterError(f"slowdown_prob must be in [0, 1], got {self.slowdown_prob!r}")
        if not isinstance(self.noise_std, tuple) or not all(
            isinstance(e, tuple)
            and len(e) == 2
            and isinstance(e[0], str)
            and isinstance(e[1], (int, float))
            and e[1] >= 0
            for e in self.noise_std
        ):
            raise ParameterError(f"noise_std must be a tuple of (state_name, std >= 0), got {self.noise_std!r}")
        _range(self, "soc0_pct", 0.0, 100.0)
        _range(self, "temp0_c")
        _range(self, "ambient_temp_c")
        if self.faults is not None and not isinstance(self.faults, FaultRates):
            raise ParameterError(f"faults must be FaultRates or None, got {type(self.faults).__name__}")

    @property
    def noise(self) -> dict:
        """``noise_std`` as a dictionary."""
        return dict(self.noise_std)


@dataclass(frozen=True)
class Scenario:
    """One draw of the uncertainty (all the numbers a worker needs besides the campaign context).

    Attributes
    ----------
    index : int
    campaign_seed : int
    road_seed, noise_seed, fault_seed : int
    mass_factor, drag_factor, resistance_factor : float
        Plant parameter / nominal parameter.
    regen_delta : float
        Plant regen efficiency − nominal.
    soc0_pct, temp0_c, ambient_temp_c : float
    """

    index: int
    campaign_seed: int
    road_seed: int
    noise_seed: int
    fault_seed: int
    mass_factor: float
    drag_factor: float
    resistance_factor: float
    regen_delta: float
    soc0_pct: float
    temp0_c: float
    ambient_temp_c: float

    def as_dict(self) -> dict:
        return asdict(self)


def draw_scenarios(n: int, seed: int, settings: ScenarioSettings | None = None) -> list[Scenario]:
    """``n`` scenarios from ``SeedSequence(seed).spawn(n)``; scenario *i* depends on ``(seed, i)`` only."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n must be a positive integer, got {n!r}")
    s = settings or ScenarioSettings()
    b = s.box
    out = []
    for i, child in enumerate(np.random.SeedSequence(int(seed)).spawn(n)):
        rng = np.random.default_rng(child)
        seeds = rng.integers(0, 2**31 - 1, size=3)
        u = rng.uniform(-1.0, 1.0, size=4)
        out.append(
            Scenario(
                index=i,
                campaign_seed=int(seed),
                road_seed=int(seeds[0]),
                noise_seed=int(seeds[1]),
                fault_seed=int(seeds[2]),
                mass_factor=float(1 + b.mass_rel * u[0]),
                drag_factor=float(1 + b.drag_rel * u[1]),
                resistance_factor=float(1 + b.resistance_rel * u[2]),
                regen_delta=float(b.regen_abs * u[3]),
                soc0_pct=float(rng.uniform(*s.soc0_pct)),
                temp0_c=float(rng.uniform(*s.temp0_c)),
                ambient_temp_c=float(rng.uniform(*s.ambient_temp_c)),
            )
        )
    return out


@dataclass(frozen=True)
class CampaignContext:
    """Everything shared by the work units, made once in the parent; plain, picklable data.

    Attributes
    ----------
    model_name : str
        Plant (and nominal) model.
    params : dict
        Nominal ``EVParams.to_dict()``.
    cycle : str
        Cycle name or CSV path.
    duration_s : float or None
        Drive only the first ``duration_s`` seconds.
    plan_time_s, plan_states, plan_inputs : ndarray
        The high-level plan on the nominal cycle and model.
    plan_energy_wh : float
    predictions : dict
        Controller name -> ``"true"`` or a surrogate dictionary
        (:func:`~sindyc_ev.identification.export.surrogate_to_dict`).
    settings : dict
        Controller name -> :class:`MPCSettings`.
    scenario_settings : ScenarioSettings
    violation_tol_mps : float
    step_budget_s : float or None
    keep_traces : bool
        Return the plant speed per task (for the worst-case plot).
    info : dict
        Provenance (identification, error bound, margins), JSON-ready.
    economic : dict
        Controller name -> :class:`~sindyc_ev.ev.economic.EconomicSettings` of its economic cost
        (``ltv-robust``'s carries the margins).
    system_file : str or None
        ``FILE.py:NAME`` of a user's vehicle model (its parameters must be ``EVParams``: the
        mismatch box perturbs them), None for a registered model.
    """

    model_name: str
    params: dict
    cycle: str
    duration_s: float | None
    plan_time_s: np.ndarray
    plan_states: np.ndarray
    plan_inputs: np.ndarray
    plan_energy_wh: float
    predictions: dict
    settings: dict
    scenario_settings: ScenarioSettings
    violation_tol_mps: float = 0.05
    step_budget_s: float | None = None
    keep_traces: bool = True
    info: dict = field(default_factory=dict)
    system_file: str | None = None
    health: VehicleHealthCriteria = field(default_factory=VehicleHealthCriteria)
    stops: str = "creep"
    economic: dict = field(default_factory=dict)

    def make_plant(self, params):
        """The plant with ``params`` (a registered vehicle, or the user's file ``system_file``)."""
        if self.system_file is not None:
            from sindyc_ev.systems import load_system

            return load_system(self.system_file).replace_params(params)
        from sindyc_ev.ev.models import make_model

        return make_model(self.model_name, params)


def _cycle(name: str, duration_s: float | None):
    from sindyc_ev.ev.cycles import load_cycle

    cyc = load_cycle(name)
    return cyc if duration_s is None else cyc.head(duration_s)


def _load_cycle(ctx: CampaignContext):
    return _cycle(ctx.cycle, ctx.duration_s)


def prepare_campaign(
    controllers,
    *,
    model: str = "general",
    system: str | None = None,
    cycle: str = "ftp75",
    duration_s: float | None = None,
    scenario_settings: ScenarioSettings | None = None,
    mpc_settings: MPCSettings | None = None,
    economic_settings: EconomicSettings | None = None,
    tube_settings: TubeSettings | None = None,
    force_envelope_n: float = 6000.0,
    identification_seed: int = 0,
    quick: bool = False,
    violation_tol_mps: float = 0.05,
    step_budget_s: float | None = None,
    keep_traces: bool = True,
    params=None,
    health: VehicleHealthCriteria | None = None,
    stops: str = "creep",
) -> CampaignContext:
    """Plan, identify and compute the tube margins once; return the shared context.

    Parameters
    ----------
    controllers : sequence of str
        Among :data:`CAMPAIGN_CONTROLLERS`.
    model : str, default="general"
        A registered vehicle model.
    system : str, optional
        ``FILE.py:NAME`` of a user's vehicle model instead (its parameters must be ``EVParams``).
    cycle : str, default="ftp75"
    duration_s : float, optional
    scenario_settings : ScenarioSettings, optional
    mpc_settings : MPCSettings, optional
        Settings of every controller.
    economic_settings : EconomicSettings, optional
        Settings of every controller's economic cost (``ltv-robust``: plus the margins).
    tube_settings : TubeSettings, optional
        Default: ρ = 0.5 and the noise bound 3σ of ``scenario_settings.noise_std``.
    force_envelope_n : float, default=6000.0
        Input envelope of the error bound, also ``ltv-robust``'s force limit
        (see :func:`sindyc_ev.ev.robust.one_step_error_bound`).
    identification_seed : int, default=0
    quick : bool, default=False
        Identify on a small dataset (tests).
    violation_tol_mps : float, default=0.05
    step_budget_s : float, optional
        Controller-step budget (timeouts fall back; wall-time dependent, so not bit-reproducible).
    keep_traces : bool, default=True
    params : EVParams, optional
        The plant's parameters (default: the model's own); the scenarios perturb them.
    """
    from sindyc_ev.ev.experiments import fit_surrogate, identification_dataset, plan_trip
    from sindyc_ev.ev.models import make_model
    from sindyc_ev.ev.robust import tubes_for
    from sindyc_ev.identification.export import surrogate_to_dict

    names = controller_names(controllers)
    ss = scenario_settings or ScenarioSettings()
    base = mpc_settings or MPCSettings()
    econ = economic_settings or EconomicSettings()
    if system is not None:
        from sindyc_ev.ev.params import EVParams
        from sindyc_ev.ev.roles import VehicleSignals
        from sindyc_ev.systems import load_system

        plant = load_system(system)
        if params is not None:
            plant = plant.replace_params(params)
        VehicleSignals.of(plant)
        if not isinstance(plant.params, EVParams):
            raise UsageError(
                f"--system {system}: a campaign perturbs EVParams (mass, C_d, R_batt, regen); "
                f"this system's parameters are a {type(plant.params).__name__}"
            )
        model = plant.name
    else:
        plant = make_model(model, params)
    cyc = _cycle(cycle, duration_s)
    t0 = time.perf_counter()
    from sindyc_ev.ev.planner_settings import PlannerSettings

    plan = plan_trip(plant, cyc, PlannerSettings(stops=stops))
    traj = plan.to_trajectory()
    info: dict = {
        "plan": {
            "status": plan.status,
            "battery_energy_wh": float(plan.battery_energy_wh),
            "wall_s": time.perf_counter() - t0,
        }
    }
    libs = sorted({prediction_library(n, plant) for n in names} - {"true"})
    surrogates, dataset = {}, None
    if libs:
        dataset = identification_dataset(plant, seed=identification_seed, quick=quick, dt_s=base.dt_s)
        for lib in libs:
            t0 = time.perf_counter()
            surrogates[lib] = fit_surrogate(dataset, lib)
            info.setdefault("identification", {})[lib] = {
                "wall_s": time.perf_counter() - t0,
                "seed": identification_seed,
                "quick": quick,
            }
    predictions, settings, economic = {}, {}, {}
    for n in names:
        spec = prediction_library(n, plant)
        predictions[n] = "true" if spec == "true" else surrogate_to_dict(surrogates[spec])
        settings[n], economic[n] = base, econ
        if CONTROLLERS.get(n).robust:
            economic[n], info["robust"] = tubes_for(
                surrogates[spec],
                dataset.trajectories("validation"),
                base,
                econ,
                box=ss.box,
                noise_std=ss.noise,
                force_envelope_n=force_envelope_n,
                tube_settings=tube_settings,
            )
    return CampaignContext(
        model,
        plant.params.to_dict(),
        cycle,
        duration_s,
        np.asarray(traj.time_s),
        np.asarray(traj.states),
        np.asarray(traj.inputs),
        float(plan.battery_energy_wh),
        predictions,
        settings,
        ss,
        violation_tol_mps,
        step_budget_s,
        keep_traces,
        info,
        system,
        health or VehicleHealthCriteria(),
        stops,
        economic,
    )


def scenario_plant(ctx: CampaignContext, scenario: Scenario):
    """The perturbed plant of ``scenario``."""
    from sindyc_ev.ev.params import EVParams

    p = perturbed_params(
        EVParams.from_dict(ctx.params),
        mass_factor=scenario.mass_factor,
        drag_factor=scenario.drag_factor,
        resistance_factor=scenario.resistance_factor,
        regen_delta=scenario.regen_delta,
        ambient_temp_c=scenario.ambient_temp_c,
    )
    return ctx.make_plant(p)


def scenario_road(ctx: CampaignContext, scenario: Scenario, cycle=None):
    """The perturbed road of ``scenario``."""
    from sindyc_ev.ev.road import perturbed_road

    ss = ctx.scenario_settings
    return perturbed_road(
        cycle if cycle is not None else _load_cycle(ctx),
        scenario.road_seed,
        max_deviation_mps=ss.road_deviation_mps,
        slowdown_prob=ss.slowdown_prob,
        stops=ctx.stops,
    )


def _controller(ctx: CampaignContext, name: str, plan, road):
    """Controller ``name`` of the campaign on the economic cost of ``plan`` and ``road``."""
    from sindyc_ev.control.registry import make_controller
    from sindyc_ev.ev.params import EVParams
    from sindyc_ev.identification.export import surrogate_from_dict

    spec = ctx.predictions[name]
    model = (
        ctx.make_plant(EVParams.from_dict(ctx.params))
        if spec == "true"
        else surrogate_from_dict(spec, source=f"{name} prediction model")
    )
    cost = EconomicCost(plan, road, ctx.economic.get(name))
    return make_controller(name, model, cost, ctx.settings[name])


def run_task(ctx: CampaignContext, controller: str, scenario: Scenario) -> dict:
    """One closed loop: ``controller`` on ``scenario``; returns a row of plain numbers.

    Runs with BLAS pinned to one thread. The row holds the scenario's numbers, the
    closed-loop metrics (flattened; fault counts as ``faults_<kind>``) and, with
    ``ctx.keep_traces``, ``trace_v_mps`` (the plant speed) — not a table column.
    """
    import os

    from threadpoolctl import threadpool_limits

    from sindyc_ev.ev.drive import run_closed_loop
    from sindyc_ev.ev.roles import VehicleSignals
    from sindyc_ev.simulation import Trajectory

    t_task = time.perf_counter()
    with threadpool_limits(limits=1):
        cyc = _load_cycle(ctx)
        road = scenario_road(ctx, scenario, cyc)
        plant = scenario_plant(ctx, scenario)
        plan = Trajectory(
            plant.name,
            plant.state_names,
            plant.input_names,
            ctx.plan_time_s,
            ctx.plan_states,
            ctx.plan_inputs,
            {"source": "campaign plan"},
        )
        x0 = np.array(ctx.plan_states[0], dtype=float)
        sig = VehicleSignals.of(plant)
        x0[sig.soc] = scenario.soc0_pct
        if sig.has_temperature:
            x0[sig.temperature] = scenario.temp0_c
        ss = ctx.scenario_settings
        t0 = time.perf_counter()
        ctrl = _controller(ctx, controller, plan, road).setup()
        setup_s = time.perf_counter() - t0
        dt = ctx.settings[controller].dt_s
        n_steps = int(round((road.time_s[-1] - road.time_s[0]) / dt))
        faults = None
        if ss.faults is not None and ss.faults.any:
            faults = FaultSchedule.draw(n_steps, n_states=plant.n_states, seed=scenario.fault_seed, rates=ss.faults)
        res = run_closed_loop(
            ctrl,
            plant,
            plan,
            road,
            x0=x0,
            dt_s=dt,
            noise_std=ss.noise or None,
            noise_seed=scenario.noise_seed,
            violation_tol_mps=ctx.violation_tol_mps,
            progress=False,
            faults=faults,
            step_budget_s=ctx.step_budget_s,
        )
    m = res.metrics
    verdict = assess(m, ctx.health, states=res.trajectory.states, time_s=res.trajectory.time_s)
    pct, _ = percent_change(m["battery_energy_wh"], ctx.plan_energy_wh)
    row = {"controller": controller, "scenario": scenario.index}
    row.update({k: v for k, v in scenario.as_dict().items() if k != "index"})
    row.update(
        {
            "health_ok": bool(verdict["ok"]),
            "health_reasons": "; ".join(verdict["reasons"]) or None,
            "battery_energy_wh": m["battery_energy_wh"],
            "energy_vs_plan_pct": pct if verdict["ok"] else None,
            "final_soc_pct": m["final_soc_pct"],
            "distance_m": m["distance_m"],
            "final_distance_error_m": m["final_distance_error_m"],
            "band_violations": m["band_violations"],
            "max_band_violation_mps": m["max_band_violation_mps"],
            "fallback_steps": m["fallback_steps"],
            "failed_steps": m["failed_steps"],
            "steps": m["steps"],
            "simultaneous_acc_brake_steps": m["simultaneous_acc_brake_steps"],
        }
    )
    if sig.has_temperature:
        row["max_temp_c"] = float(res.trajectory.states[:, sig.temperature].max())
    row.update({f"faults_{k}": int(v) for k, v in m["faults"].items()})
    if faults is not None:
        row.update({f"scheduled_{k}": int(v) for k, v in faults.counts().items()})
    row.update(
        {
            "step_median_ms": m["step_time_ms"]["median"],
            "step_p95_ms": m["step_time_ms"]["p95"],
            "step_max_ms": m["step_time_ms"]["max"],
            "total_wall_s": m["total_wall_s"],
            "setup_time_s": setup_s,
            "task_wall_s": time.perf_counter() - t_task,
            "worker": os.getpid(),
        }
    )
    if ctx.keep_traces:
        row["trace_v_mps"] = np.asarray(res.trajectory.states[:, sig.speed], dtype=float)
    return row


@dataclass
class CampaignResult:
    """Rows of a campaign (one per controller × scenario) and how it ran.

    Attributes
    ----------
    rows : list of dict
        :func:`run_task` rows, ordered by scenario then controller.
    scenarios : list of Scenario
    controllers : list of str
    context : CampaignContext
    backend : str
        ``"serial"``, ``"joblib-loky(N)"`` or ``"dask(ADDRESS)"``.
    wall_s : float
        Wall time of :func:`run_campaign`.
    """

    rows: list
    scenarios: list
    controllers: list
    context: CampaignContext
    backend: str
    wall_s: float

    def table(self) -> list[dict]:
        """Rows without the speed traces."""
        return [{k: v for k, v in r.items() if not k.startswith("trace_")} for r in self.rows]

    def summary(self) -> dict:
        """See :func:`summarise`."""
        return summarise(self.table(), self.controllers)


def run_campaign(
    ctx: CampaignContext, controllers, scenarios, *, jobs: int = 1, dask_address: str | None = None, client=None
) -> CampaignResult:
    """Run every controller on every scenario.

    Parameters
    ----------
    ctx : CampaignContext
        From :func:`prepare_campaign`.
    controllers : sequence of str
    scenarios : sequence of Scenario
    jobs : int, default=1
        ``1``: in this process, one task after the other; ``N > 1``: joblib's loky
        process pool with N workers (``-1``: one per core).
    dask_address : str, optional
        Scheduler address of a Dask cluster (``dask.distributed.Client(address)``).
    client : distributed.Client, optional
        An existing Dask client (e.g. on a ``LocalCluster``); wins over ``jobs``.
    """
    names = controller_names(controllers)
    missing = [n for n in names if n not in ctx.predictions]
    if missing:
        raise ParameterError(f"controller(s) {missing} were not prepared in this campaign context")
    check_jobs(jobs)
    tasks = [(c, s) for s in scenarios for c in names]
    t0 = time.perf_counter()
    if client is not None or dask_address is not None:
        from distributed import Client

        own = client is None
        cl = Client(dask_address) if own else client
        try:
            ctx_f = cl.scatter(ctx, broadcast=True)
            futures = [cl.submit(run_task, ctx_f, c, s, pure=False) for c, s in tasks]
            try:
                rows = cl.gather(futures)
            except BaseException:  # Ctrl-C, SIGTERM, a failed task: the cluster stops this campaign's tasks
                cancel_dask(cl, futures)
                raise
        finally:
            if own:
                cl.close()
        backend = f"dask({dask_address or cl.scheduler.address})"
    elif jobs == 1:
        rows = [run_task(ctx, c, s) for c, s in tasks]
        backend = "serial"
    else:  # joblib's loky pool (its workers stopped on an interrupt: sindyc_ev.parallel)
        rows = map_tasks(run_task, [(ctx, c, s) for c, s in tasks], jobs=jobs)
        backend = f"joblib-loky({jobs})"
    return CampaignResult(list(rows), list(scenarios), names, ctx, backend, time.perf_counter() - t0)


def deterministic_rows(rows) -> list[dict]:
    """Rows without :data:`TIMING_COLUMNS` (traces as lists): what must agree bit for bit."""
    out = []
    for r in rows:
        out.append(
            {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items() if k not in TIMING_COLUMNS}
        )
    return out


def _stats(values) -> dict | None:
    """mean, p95, worst (max), min of the values given (``None`` entries left out; ``None`` if none)."""
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return None
    return {"mean": float(a.mean()), "p95": float(np.percentile(a, 95)), "worst": float(a.max()), "min": float(a.min())}


def summarise(table, controllers) -> dict:
    """Aggregates per controller and the cost of robustness.

    Per controller: ``failed_scenarios`` (the scenarios whose run failed its health criteria,
    :mod:`sindyc_ev.health`: their numbers are not results and are left out of every statistic),
    ``battery_energy_wh`` and ``energy_vs_plan_pct`` (mean, p95, worst = max,
    min, over the healthy scenarios; ``None`` when none is), ``max_band_violation_mps`` (mean, p95, worst), ``band_violations`` (total, worst,
    scenarios with any), ``abs_final_distance_error_m`` (mean, p95, worst), ``fallback_steps``
    and ``failed_steps`` totals, fault totals, step times (median of medians, p95 of p95s,
    max). For each ``X``/``X-robust`` pair present: the paired energy difference in %
    (mean, min, max over scenarios) and the violations of both.
    """
    out: dict = {"controllers": {}}
    for c in controllers:
        every = [r for r in table if r["controller"] == c]
        if not every:
            continue
        rows = [r for r in every if r.get("health_ok", True)]
        failed = [
            {"scenario": int(r["scenario"]), "reasons": r.get("health_reasons")}
            for r in every
            if not r.get("health_ok", True)
        ]
        if not rows:
            out["controllers"][c] = {"scenarios": len(every), "failed_scenarios": failed, "healthy_scenarios": 0}
            continue
        col = lambda k, rows=rows: [r[k] for r in rows]  # noqa: E731
        viol = np.array(col("band_violations"))
        faults = {k[len("faults_") :]: int(sum(r[k] for r in rows)) for k in rows[0] if k.startswith("faults_")}
        out["controllers"][c] = {
            "scenarios": len(every),
            "healthy_scenarios": len(rows),
            "failed_scenarios": failed,
            "battery_energy_wh": _stats(col("battery_energy_wh")),
            "energy_vs_plan_pct": _stats(col("energy_vs_plan_pct")),
            "max_band_violation_mps": _stats(col("max_band_violation_mps")),
            "band_violations": {
                "total": int(viol.sum()),
                "worst": int(viol.max()),
                "scenarios_with_violation": int(np.count_nonzero(viol)),
            },
            "abs_final_distance_error_m": _stats(np.abs(col("final_distance_error_m"))),
            "fallback_steps": int(sum(col("fallback_steps"))),
            "failed_steps": int(sum(col("failed_steps"))),
            "faults": faults,
            "step_time_ms": {
                "median": float(np.median(col("step_median_ms"))),
                "p95": float(np.percentile(col("step_p95_ms"), 95)),
                "max": float(max(col("step_max_ms"))),
            },
            "worst_scenario": int(rows[int(np.argmax(col("max_band_violation_mps")))]["scenario"]),
        }
    pairs = {}
    for c in controllers:
        if c.endswith("-robust") and c[: -len("-robust")] in controllers:
            nom = {
                r["scenario"]: r for r in table if r["controller"] == c[: -len("-robust")] and r.get("health_ok", True)
            }
            rob = {r["scenario"]: r for r in table if r["controller"] == c and r.get("health_ok", True)}
            common = sorted(set(nom) & set(rob))
            if not common:
                continue
            d = np.array([100.0 * (rob[k]["battery_energy_wh"] / nom[k]["battery_energy_wh"] - 1.0) for k in common])
            pairs[c] = {
                "nominal": c[: -len("-robust")],
                "scenarios": len(common),
                "energy_cost_pct": {"mean": float(d.mean()), "min": float(d.min()), "max": float(d.max())},
                "nominal_worst_violation_mps": float(max(nom[k]["max_band_violation_mps"] for k in common)),
                "robust_worst_violation_mps": float(max(rob[k]["max_band_violation_mps"] for k in common)),
                "nominal_scenarios_with_violation": int(sum(nom[k]["band_violations"] > 0 for k in common)),
                "robust_scenarios_with_violation": int(sum(rob[k]["band_violations"] > 0 for k in common)),
            }
    out["robustness"] = pairs
    return out


def _csv(rows, path: Path) -> Path:
    from sindyc_ev.io import atomic_write_text

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    fmt = lambda v: "" if v is None else (f"{v:.10g}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = [",".join(cols)] + [",".join(fmt(r.get(c)) for c in cols) for r in rows]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def plot_campaign(result: CampaignResult, out_dir: str | Path) -> list[Path]:
    """``distributions.png`` (energy, worst violation, distance error per controller) and
    ``worst_case.png`` (each controller's worst scenario: plant speed against the road band)."""
    from sindyc_ev.plots import plt, save_figure

    out = Path(out_dir)
    table = result.table()
    names = result.controllers
    keys = (
        ("energy_vs_plan_pct", "energy vs plan [%]"),
        ("max_band_violation_mps", "max band violation [m/s]"),
        ("final_distance_error_m", "final distance error [m]"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, (k, label) in zip(axes, keys):
        # healthy runs only: a failed run's numbers are not results (they are listed in campaign.json)
        data = [
            [r[k] for r in table if r["controller"] == c and r.get("health_ok", True) and r[k] is not None]
            for c in names
        ]
        ax.boxplot([d if d else [np.nan] for d in data], whis=(0, 100))
        for i, d in enumerate(data):
            ax.plot(np.full(len(d), i + 1) + np.linspace(-0.15, 0.15, len(d)), d, ".", ms=3, alpha=0.6)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
        ax.set_ylabel(label)
        if k == "max_band_violation_mps":
            ax.axhline(result.context.violation_tol_mps, color="r", ls=":", lw=0.8, label="tolerance")
            ax.legend(fontsize=8)
    paths = [
        save_figure(
            fig,
            out / "distributions.png",
            title=f"{len(result.scenarios)} scenarios on {result.context.cycle} ({result.context.model_name})",
        )
    ]
    if result.context.keep_traces and all("trace_v_mps" in r for r in result.rows):
        summ = result.summary()["controllers"]
        fig, axes = plt.subplots(len(names), 1, figsize=(11, 2.6 * len(names)), squeeze=False)
        cyc = _load_cycle(result.context)
        by_index = {s.index: s for s in result.scenarios}
        for ax, c in zip(axes[:, 0], names):
            if "worst_scenario" not in summ[c]:  # every scenario of c failed
                ax.set_title(f"{c}: every scenario FAILED (campaign.json: failed_scenarios)", fontsize=9)
                continue
            k = summ[c]["worst_scenario"]
            road = scenario_road(result.context, by_index[k], cyc)
            row = next(r for r in result.rows if r["controller"] == c and r["scenario"] == k)
            tv = road.time_s[0] + np.arange(row["trace_v_mps"].size) * result.context.settings[c].dt_s
            ax.fill_between(road.time_s, road.lower_mps, road.upper_mps, color="0.85", label="road band")
            ax.plot(tv, row["trace_v_mps"], lw=0.8, color="C0", label=c)
            viol = road.band_violation_mps(tv, row["trace_v_mps"])
            bad = viol > result.context.violation_tol_mps
            ax.plot(tv[bad], row["trace_v_mps"][bad], "r.", ms=3, label="violation")
            ax.set_ylabel("speed [m/s]")
            ax.set_title(f"{c}: worst scenario {k} (max violation {row['max_band_violation_mps']:.3f} m/s)", fontsize=9)
            ax.legend(fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel("time [s]")
        paths.append(save_figure(fig, out / "worst_case.png"))
    return paths


def write_campaign(result: CampaignResult, out_dir: str | Path, *, plots: bool = True) -> dict:
    """Write ``scenarios.csv``, ``results.csv``, ``campaign.json`` (summary, context info,
    rows) and the plots into ``out_dir``; return the summary."""
    from sindyc_ev.io import write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = result.table()
    _csv([s.as_dict() for s in result.scenarios], out / "scenarios.csv")
    _csv(table, out / "results.csv")
    summ = result.summary()
    ctx = result.context
    write_json(
        out / "campaign.json",
        {
            "controllers": result.controllers,
            "n_scenarios": len(result.scenarios),
            "campaign_seed": result.scenarios[0].campaign_seed if result.scenarios else None,
            "model": ctx.model_name,
            "cycle": ctx.cycle,
            "duration_s": ctx.duration_s,
            "backend": result.backend,
            "wall_s": result.wall_s,
            "scenario_settings": asdict(ctx.scenario_settings),
            "mpc_settings": {
                c: {**asdict(s), **asdict(ctx.economic.get(c) or EconomicSettings())} for c, s in ctx.settings.items()
            },
            "plan_energy_wh": ctx.plan_energy_wh,
            "info": ctx.info,
            "summary": summ,
            "rows": table,
            "timing_columns": list(TIMING_COLUMNS),
        },
    )
    if plots:
        plot_campaign(result, out)
    return summ
