"""``sindyc-ev mpc``: one low-level controller in closed loop on the nonlinear vehicle plant."""

from __future__ import annotations

import argparse
import time

from sindyc_ev.cli._common import (
    add_output,
    add_stops,
    add_system,
    check_positive,
    parse_noise,
    print_line,
    record_params,
    show_progress,
    solver_share,
    system_of,
)

__all__ = ["register", "run", "add_scenario_args", "add_solver", "scenario_of", "write_runs", "add_qp_solver"]


#: Default wall budget of a controller step in ``mpc`` and ``compare`` (as ``track``'s): far above
#: any healthy step, so that only a hung solve meets it.
STEP_BUDGET_S = 10.0


def add_qp_solver(p: argparse.ArgumentParser) -> None:
    """``--qp-solver`` and ``--jit``: the QP back end of the LTV-QP controllers and the compilation of
    the per-step functions (``MPCSettings.qp_solver``, ``MPCSettings.jit``)."""
    from sindyc_ev.control.settings import LTV_AUTO_DAQP_MAX_HORIZON, QP_SOLVERS

    p.add_argument(
        "--qp-solver",
        choices=QP_SOLVERS,
        default="osqp",
        help="QP back end of ltv and ltv-robust: osqp (sparse QP, ADMM; default), daqp (QP condensed "
        f"onto the inputs, dual active set) or auto (daqp up to {LTV_AUTO_DAQP_MAX_HORIZON} stages, osqp "
        "beyond); qp, qp-osqp and qp-daqp name their own",
    )
    p.add_argument(
        "--jit",
        action="store_true",
        help="compile the per-step CasADi functions with the system's C compiler, the same numbers "
        "(qp-daqp's to rounding): "
        "qp, qp-osqp, qp-daqp: the step's vectors (qp-daqp: fused with its condensing); ltv, ltv-robust: "
        "the linearisation (with daqp, fused with the condensing) and the step's vectors; nmpc: the "
        "NLP's functions; kept on disk so a second run compiles nothing",
    )


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """Plant, cycle, road, horizon, noise and identification options of ``mpc`` and ``compare``."""
    add_system(p, vehicle=True, what="plant model")
    p.add_argument(
        "--cycle",
        default="ftp75",
        help="shipped cycle name or CSV path (default ftp75; names ignore case, - and _: FTP-75 is ftp75)",
    )
    p.add_argument(
        "--resample",
        action="store_true",
        help="interpolate a non-uniformly sampled --cycle CSV onto a 1 s grid (said on stderr)",
    )
    p.add_argument("--duration", type=float, default=None, help="drive only the first S seconds")
    p.add_argument("--horizon", type=int, default=20, help="prediction horizon in steps of 1 s (default 20)")
    add_qp_solver(p)
    add_solver(p)
    p.add_argument(
        "--road-seed", type=int, default=None, help="seed of the perturbed road (default: the nominal road = the cycle)"
    )
    p.add_argument(
        "--road-deviation", type=float, default=1.0, help="bound of the road perturbation in m/s (default 1.0)"
    )
    add_stops(p)
    p.add_argument("--noise", default=None, help="measurement noise, e.g. v_mps=0.05,soc_pct=0.001")
    p.add_argument("--noise-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="seed of the identification data")
    p.add_argument("--quick", action="store_true", help="identify surrogates on a small dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--step-budget",
        type=float,
        default=STEP_BUDGET_S,
        metavar="S",
        help=f"wall budget of a controller step in s (default {STEP_BUDGET_S:g}, which no healthy step "
        "reaches): the solvers stop at it and the step falls back, counted as a timeout",
    )
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bounds (--horizon <= 500 steps, cycle samples <= 20 000, surrogate features <= 5 000)",
    )
    p.add_argument(
        "--max-fallback-share",
        type=float,
        default=0.5,
        metavar="S",
        help="a closed loop with more than this share of fallback steps is FAILED (exit 1; default 0.5)",
    )
    p.add_argument(
        "--max-distance-error",
        type=float,
        default=100.0,
        metavar="M",
        help="a closed loop ending more than M metres from the cycle's distance is FAILED (exit 1; default 100)",
    )
    add_output(p)


def health_of(args):
    """The health criteria of ``mpc``/``compare`` (:class:`sindyc_ev.ev.health.VehicleHealthCriteria`)."""
    import math

    from sindyc_ev.errors import UsageError
    from sindyc_ev.ev.health import VehicleHealthCriteria

    if not (math.isfinite(args.max_distance_error) and args.max_distance_error >= 0):
        raise UsageError(
            "--max-distance-error is the largest distance in m a run may end from the cycle's, a "
            f"finite number >= 0, got {args.max_distance_error:g}"
        )
    return VehicleHealthCriteria(
        max_fallback_share=args.max_fallback_share, max_final_distance_error_m=args.max_distance_error
    )


def report_failures(command: str, runs) -> int:
    """Print one FAILED line per failed run; the exit code (1 if any failed)."""
    failed = [r for r in runs if not r.result.metrics["health"]["ok"]]
    for r in failed:
        print_line(
            f"{command}: {r.controller} FAILED — {'; '.join(r.result.metrics['health']['reasons'])} "
            "(metrics.json: health); its numbers are not results"
        )
    return 1 if failed else 0


def add_solver(p: argparse.ArgumentParser) -> None:
    """``--solver``: the NLP solver of the ``nmpc`` controller (the QP controllers ignore it)."""
    from sindyc_ev.control.settings import NMPC_SOLVERS, MPCSettings

    default = MPCSettings.solver
    p.add_argument(
        "--solver",
        choices=NMPC_SOLVERS,
        default=default,
        help=f"NLP solver of the nmpc controller: fatrop (structure-exploiting), ipopt (the "
        f"reference; both reach the same optimum) or auto (fatrop, and ipopt on a step fatrop "
        f"fails) (default {default})",
    )


def scenario_of(args):
    """Check every input, then plan; returns (plant, plan, road, settings, noise)."""
    from sindyc_ev.cli._common import check_plan_samples, check_scenario_args
    from sindyc_ev.control.settings import MPCSettings
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.experiments import make_road, plan_trip
    from sindyc_ev.ev.planner_settings import PlannerSettings
    from sindyc_ev.io import check_output

    check_scenario_args(args)  # --road-deviation, --duration, seeds: before any work (cli/_common.py)
    check_positive(args.step_budget, "--step-budget", "the wall budget of a controller step in s")
    check_output(args.out, args.force)  # before any work
    health_of(args)  # the criteria are checked before any work too
    settings = MPCSettings(
        horizon_steps=args.horizon,
        qp_solver=args.qp_solver,
        jit=args.jit,
        solver=getattr(args, "solver", MPCSettings.solver),
    )
    plant = system_of(args)
    noise = parse_noise(args.noise, plant)
    cycle = load_cycle(args.cycle, resample=args.resample)
    if args.duration is not None:
        cycle = cycle.head(args.duration)
    check_plan_samples(cycle, "--cycle", args)
    road = make_road(cycle, args.road_seed, args.road_deviation, stops=args.stops)
    t0 = time.perf_counter()
    plan = plan_trip(plant, cycle, PlannerSettings(stops=args.stops))  # a PlannerError is reported by main
    print_line(f"high-level plan: {plan.status}, {plan.battery_energy_wh:.1f} Wh, {time.perf_counter() - t0:.1f} s")
    return plant, plan, road, settings, noise


def write_runs(tmp, runs, plan, road, title: str, per_controller_dirs: bool, plant=None) -> list[dict]:
    """Each run's closed_loop.csv and metrics.json, the plan, the figure and the plant's parameters;
    returns the table rows."""
    from sindyc_ev.ev.plots.closed_loop import plot_closed_loop
    from sindyc_ev.ev.report import comparison_table

    for r in runs:
        folder = tmp / r.controller if per_controller_dirs else tmp
        folder.mkdir(parents=True, exist_ok=True)
        r.result.write(folder)
    plan.to_trajectory().to_csv(tmp / "plan.csv")
    if plant is not None:
        record_params(tmp, plant)
    plot_closed_loop([r.result for r in runs], plan.to_trajectory(), road, tmp / "closed_loop.png", title=title)
    return comparison_table(runs)


def register(sub) -> None:
    from sindyc_ev.control.registry import CONTROLLERS

    p = sub.add_parser(
        "mpc",
        help="one low-level controller in closed loop on the nonlinear plant",
        description="Plan the trip (IPOPT), then run a receding-horizon controller on the true "
        "nonlinear plant along the (optionally perturbed) road; write closed_loop.csv, "
        "metrics.json, plan.csv and closed_loop.png into --out.",
    )
    p.add_argument("--controller", required=True, choices=CONTROLLERS.names())
    p.add_argument(
        "--prediction",
        default=None,
        help="prediction model: true, a library (linear, poly2, poly3, physics) or a surrogate.json "
        "path (default: each controller's registered one — true for nmpc, linear for "
        "qp/qp-osqp, the plant's own nonlinear library for ltv)",
    )
    add_scenario_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.control.registry import prediction_library
    from sindyc_ev.ev.experiments import run_controllers
    from sindyc_ev.ev.report import energy_cell
    from sindyc_ev.io import run_folder

    plant, plan, road, settings, noise = scenario_of(args)
    pred = {args.controller: args.prediction or prediction_library(args.controller, plant)}
    runs = run_controllers(
        [args.controller],
        plant,
        plan,
        road,
        predictions=pred,
        settings=settings,
        seed=args.seed,
        quick=args.quick,
        progress=show_progress(args),
        noise_std=noise,
        noise_seed=args.noise_seed,
        health=health_of(args),
        step_budget_s=args.step_budget,
    )
    with run_folder(args.out, force=args.force) as tmp:
        rows = write_runs(tmp, runs, plan, road, f"{args.controller} on {road.name} ({plant.name} model)", False, plant)
    m = runs[0].result.metrics
    print_line(
        f"{args.controller} ({m['prediction_model']}): battery energy on the plant "
        f"{energy_cell(rows[0])} [Wh (vs plan)], distance error "
        f"{m['final_distance_error_m']:+.2f} m, {m['band_violations']} band violations "
        f"(max {m['max_band_violation_mps']:.3f} m/s), {m['fallback_steps']} fallbacks, "
        f"step median {m['step_time_ms']['median']:.2f} ms{solver_share(m)}, {m['total_wall_s']:.1f} s"
    )
    print_line(f"wrote {args.out}/closed_loop.csv, metrics.json, plan.csv, params.toml, closed_loop.png")
    return report_failures("mpc", runs)
