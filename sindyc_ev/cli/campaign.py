"""``sindyc-ev campaign``: controllers × seeded uncertainty scenarios, on joblib or a Dask cluster."""

from __future__ import annotations

from sindyc_ev.cli._common import add_output, add_stops, add_system, params_of, parse_pairs, print_line, record_params

__all__ = ["register", "run", "parse_faults"]


def parse_faults(text: str | None):
    """``"fail=0.01,nan=0.02,freeze=0.005"`` -> :class:`~sindyc_ev.faults.FaultRates` (None if empty)."""
    from sindyc_ev.errors import UsageError
    from sindyc_ev.faults import FAULT_KINDS, FaultRates

    if not text:
        return None
    rates = parse_pairs(text, "--faults", "fail=0.01,nan=0.02")
    unknown = [name for name in rates if name not in FAULT_KINDS]
    if unknown:
        raise UsageError(f"--faults: unknown kind {unknown[0]!r}; kinds: {', '.join(FAULT_KINDS)}")
    return FaultRates(**rates)


def register(sub) -> None:
    from sindyc_ev.control.registry import CONTROLLERS

    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign: controllers × seeded uncertainty scenarios",
        description="Plan once on the nominal cycle and model, identify the surrogates once, then run "
        "every controller on N seeded scenarios (road perturbation, parameter mismatch, "
        "measurement noise, initial SOC / temperature, optional faults), in parallel with "
        "joblib (--jobs) or on a Dask cluster (--dask); write results.csv, scenarios.csv, "
        "campaign.json and plots into --out.",
    )
    p.add_argument(
        "--controllers",
        default="ltv,ltv-robust",
        help=f"comma-separated among {', '.join(CONTROLLERS.names())} (default ltv,ltv-robust)",
    )
    p.add_argument("--scenarios", type=int, default=10, help="number of scenarios (default 10)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    par = p.add_mutually_exclusive_group()
    par.add_argument("--jobs", type=int, default=1, help="joblib worker processes (default 1; -1: all cores)")
    par.add_argument(
        "--dask",
        default=None,
        metavar="SCHEDULER_ADDRESS",
        help="run on this Dask scheduler (e.g. tcp://10.0.0.5:8786); it runs pickled tasks, so "
        "use only a scheduler you trust (checked before any work)",
    )
    add_system(p, vehicle=True, what="plant model")
    p.add_argument(
        "--cycle",
        default="ftp75",
        help="shipped cycle name or CSV path (default ftp75; names ignore case, - and _: FTP-75 is ftp75)",
    )
    p.add_argument("--duration", type=float, default=None, help="drive only the first S seconds")
    p.add_argument("--horizon", type=int, default=20, help="prediction horizon in steps (default 20)")
    p.add_argument("--road-deviation", type=float, default=1.0, help="road perturbation bound in m/s (default 1.0)")
    add_stops(p)
    p.add_argument(
        "--faults",
        default=None,
        help="fault injection rates per step, e.g. fail=0.01,timeout=0.01,nan=0.01,missing=0.01,freeze=0.005",
    )
    p.add_argument(
        "--step-budget",
        type=float,
        default=None,
        help="controller-step budget in s: slower steps count as timeouts and fall back",
    )
    p.add_argument("--identification-seed", type=int, default=0, help="seed of the identification data")
    p.add_argument("--quick", action="store_true", help="identify surrogates on a small dataset")
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bounds (--scenarios <= 10 000, cycle samples <= 20 000)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit 1 when any scenario's run FAILED its health criteria (default: report the "
        "failed scenarios, keep the others, exit 0)",
    )
    p.add_argument(
        "--max-fallback-share",
        type=float,
        default=0.5,
        metavar="S",
        help="a run with more than this share of fallback steps is FAILED (default 0.5)",
    )
    p.add_argument(
        "--max-distance-error",
        type=float,
        default=100.0,
        metavar="M",
        help="a run ending more than M metres from the cycle's distance is FAILED (default 100)",
    )
    add_output(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from sindyc_ev.cli._common import MAX_SCENARIOS, check_plan_samples, check_positive, check_size
    from sindyc_ev.control.settings import MPCSettings
    from sindyc_ev.errors import UsageError
    from sindyc_ev.ev.campaign import ScenarioSettings, draw_scenarios, prepare_campaign, run_campaign, write_campaign
    from sindyc_ev.io import check_output, run_folder
    from sindyc_ev.parallel import check_jobs

    if args.scenarios < 1:
        raise UsageError(f"--scenarios must be >= 1, got {args.scenarios}")
    check_size(args.scenarios, MAX_SCENARIOS, "--scenarios", "scenarios", args)
    check_positive(args.step_budget, "--step-budget", "the wall budget of a controller step in s")
    check_jobs(args.jobs, "--jobs")
    check_output(args.out, args.force)  # fail before any work
    from sindyc_ev.ev.health import VehicleHealthCriteria
    from sindyc_ev.parallel import connect_dask

    health = VehicleHealthCriteria(
        max_fallback_share=args.max_fallback_share, max_final_distance_error_m=args.max_distance_error
    )
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    from sindyc_ev.ev.cycles import load_cycle

    cycle = load_cycle(args.cycle)
    check_plan_samples(cycle if args.duration is None else cycle.head(args.duration), "--cycle", args)
    ss = ScenarioSettings(road_deviation_mps=args.road_deviation, faults=parse_faults(args.faults))
    client = connect_dask(args.dask) if args.dask else None  # reachable before the preparation stage
    try:
        ctx = prepare_campaign(
            controllers,
            model=args.model or args._default_model,
            system=args.system,
            cycle=args.cycle,
            duration_s=args.duration,
            scenario_settings=ss,
            mpc_settings=MPCSettings(horizon_steps=args.horizon),
            identification_seed=args.identification_seed,
            quick=args.quick,
            step_budget_s=args.step_budget,
            params=params_of(args),
            health=health,
            stops=args.stops,
        )
        scenarios = draw_scenarios(args.scenarios, args.seed, ss)
        result = run_campaign(ctx, controllers, scenarios, jobs=args.jobs, client=client)
    finally:
        if client is not None:
            client.close()
    with run_folder(args.out, force=args.force) as tmp:
        summ = write_campaign(result, tmp, plots=not args.no_plots)
        record_params(tmp, ctx.make_plant(ctx.params))
    print_line(
        f"{len(controllers)} controllers × {len(scenarios)} scenarios on {ctx.cycle} ({ctx.model_name}), "
        f"{result.backend}, {result.wall_s:.1f} s"
    )
    print_line(
        f"{'controller':<12} {'energy mean/p95/worst [Wh]':>28} {'viol. scen.':>11} {'worst viol [m/s]':>16} "
        f"{'|dist err| max [m]':>18} {'fallbacks':>9}"
    )
    failed = {c: s["failed_scenarios"] for c, s in summ["controllers"].items() if s["failed_scenarios"]}
    for c, s in summ["controllers"].items():
        if not s["healthy_scenarios"]:
            print_line(f"{c:<12} every scenario FAILED")
            continue
        e = s["battery_energy_wh"]
        print_line(
            f"{c:<12} {e['mean']:>10.1f}/{e['p95']:>7.1f}/{e['worst']:>8.1f} "
            f"{s['band_violations']['scenarios_with_violation']:>11d} "
            f"{s['max_band_violation_mps']['worst']:>16.3f} "
            f"{s['abs_final_distance_error_m']['worst']:>18.2f} {s['fallback_steps']:>9d}"
        )
    for c, p in summ["robustness"].items():
        print_line(
            f"{c} vs {p['nominal']}: energy {p['energy_cost_pct']['mean']:+.2f} % (mean), worst violation "
            f"{p['robust_worst_violation_mps']:.3f} vs {p['nominal_worst_violation_mps']:.3f} m/s"
        )
    print_line(
        f"wrote {args.out}/results.csv, scenarios.csv, campaign.json"
        + ("" if args.no_plots else ", distributions.png, worst_case.png")
    )
    for c, rows in failed.items():
        first = rows[0]
        print_line(
            f"campaign: {c} FAILED in {len(rows)} scenario(s) (e.g. scenario {first['scenario']}: "
            f"{first['reasons']}); left out of its statistics (campaign.json: failed_scenarios)"
        )
    return 1 if failed and args.strict else 0
