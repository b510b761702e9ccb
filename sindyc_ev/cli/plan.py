"""``sindyc-ev plan``: the full-trip optimal plan of a cycle, with its baseline and figures.

Writes into ``--out`` (only if the solve succeeds, see :func:`sindyc_ev.io.run_folder`):
``plan.csv`` (``t_s, s_m, v_mps, soc_pct, f_acc_n, f_brake_n`` [``, temp_c, p_cool_w``]),
``metrics.json`` and the figures of :mod:`sindyc_ev.ev.plots.plan`.
"""

from __future__ import annotations

import argparse
import math
import time

from sindyc_ev.cli._common import add_output, add_stops, add_system, print_line, record_params, system_of

__all__ = ["register", "run"]


def register(sub) -> None:
    from sindyc_ev.ev.planner_settings import COMPLEMENTARITY_MODES, DISCRETISATIONS, OBJECTIVES

    p = sub.add_parser(
        "plan",
        help="optimal speed and control plan over a whole drive cycle (IPOPT)",
        description="Solve the full-trip optimal control problem (thesis eq. 28) inside the "
        "cycle's speed band and write plan.csv, metrics.json and figures into --out.",
    )
    p.add_argument(
        "--cycle",
        required=True,
        help="shipped cycle name (ftp75, udds, hwfet, us06, wltc3b; case, - and _ ignored: FTP-75 is ftp75) or a CSV path",
    )
    p.add_argument(
        "--resample",
        action="store_true",
        help="interpolate a non-uniformly sampled --cycle CSV onto a 1 s grid (said on stderr)",
    )
    add_system(p, vehicle=True, what="vehicle model")
    p.add_argument(
        "--objective", choices=OBJECTIVES, default="energy", help="battery energy (default) or the thesis's eq. (26)"
    )
    p.add_argument("--soc0", type=float, default=90.0, help="initial SOC in %% (default 90)")
    add_stops(p)
    p.add_argument(
        "--discretisation",
        choices=DISCRETISATIONS,
        default="midpoint",
        help="defect scheme (default midpoint; see docs/planning.md)",
    )
    p.add_argument(
        "--complementarity",
        choices=COMPLEMENTARITY_MODES,
        default="none",
        help="how F_acc·F_brake = 0 is handled (default: checked after the solve)",
    )
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bound on the cycle's samples (at most 20 000 for the planner)",
    )
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.cli._common import check_plan_samples
    from sindyc_ev.errors import UsageError
    from sindyc_ev.ev.baseline import plan_metrics
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.planner import Planner
    from sindyc_ev.ev.planner_settings import PlannerSettings
    from sindyc_ev.ev.plots.plan import plot_plan
    from sindyc_ev.ev.report import saving_text
    from sindyc_ev.ev.roles import VehicleSignals
    from sindyc_ev.io import check_output, run_folder, write_json

    t_start = time.perf_counter()
    check_output(args.out, args.force)  # before any work
    cycle = load_cycle(args.cycle, resample=args.resample)
    check_plan_samples(cycle, "--cycle", args)
    model = system_of(args)
    settings = PlannerSettings(
        objective=args.objective,
        discretisation=args.discretisation,
        stops=args.stops,
        complementarity=args.complementarity,
    )
    if not (math.isfinite(args.soc0) and settings.min_soc_pct <= args.soc0 <= settings.max_soc_pct):
        raise UsageError(
            f"--soc0 {args.soc0:g} % is outside the planner's SOC range [{settings.min_soc_pct:g}, "
            f"{settings.max_soc_pct:g}] % (min_soc_pct, max_soc_pct); give an initial SOC within it "
            "(default 90)"
        )
    x0 = model.default_x0()
    x0[VehicleSignals.of(model).soc] = args.soc0
    planner = Planner(model, cycle, settings)
    plan = planner.plan(x0)  # a PlannerError is reported by main (nothing is written)
    metrics = plan_metrics(plan, model, cycle, x0, settings, build_time_s=planner.build_time_s)
    e_plan, e_base = metrics["battery_energy_wh"], metrics["baseline_energy_wh"]
    with run_folder(args.out, force=args.force) as tmp:
        plan.to_trajectory().to_csv(tmp / "plan.csv")
        write_json(tmp / "metrics.json", metrics)
        figures = plot_plan(plan, tmp)
        record_params(tmp, model)
    print_line(
        f"{cycle.name} ({model.name} model, {settings.objective} objective): "
        f"{plan.status} in {plan.iterations} iterations, {plan.solve_time_s:.2f} s; battery "
        f"energy {e_plan:.1f} Wh vs {e_base:.1f} Wh driving the cycle exactly "
        f"({saving_text(metrics)}), distance {plan.distance_m:.1f} m"
    )
    print_line(
        f"wrote {args.out}/plan.csv, metrics.json, params.toml, {', '.join(f.name for f in figures)} "
        f"in {time.perf_counter() - t_start:.1f} s"
    )
    return 0
