"""Campaign benchmark: robustness of the controllers over seeded scenarios, and joblib scale-out.

Run ``.venv/bin/python benchmarks/bench_campaign.py`` (about 10 minutes on 2 cores); prints the
numbers and saves ``benchmarks/results/campaign.json`` (``--results PATH``: elsewhere) plus the
full campaign folder in ``--out`` (default ``runs/bench_campaign``). A smoke run of a minute or
two: ``--scenarios 4 --speed-scenarios 2 --nmpc-scenarios 1 --duration 300 --results /tmp/c.json
--out /tmp/c``.

The controllers come from the registry (``sindyc_ev.control.registry.CONTROLLERS``): the robust
ones with their nominal variants (``X`` / ``X-robust``, the pairs the campaign summary compares;
the speed comparison runs these), plus the other controllers solved by OSQP directly, on every
scenario; the controllers on the true model (NMPC) on the first ``--nmpc-scenarios`` only.
Targets (issue #7):

* over 50 seeded scenarios on FTP-75 with the general model, ``ltv-robust`` has no band
  violation above 0.05 m/s in any scenario; the nominal ``ltv``'s worst case and the energy
  cost of robustness (in %) are reported beside it;
* a 20-scenario campaign with ``--jobs 2`` is at least 1.7× faster than ``--jobs 1`` on
  this 2-core machine, with identical results (measured side by side in this run).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from sindyc_ev.control.registry import CONTROLLERS
from sindyc_ev.ev.campaign import (
    ScenarioSettings,
    deterministic_rows,
    draw_scenarios,
    prepare_campaign,
    run_campaign,
    write_campaign,
)
from sindyc_ev.io import write_json

OUT = Path(__file__).resolve().parent / "results" / "campaign.json"


def controller_sets() -> tuple[list[str], list[str], list[str]]:
    """(speed, main, true-model) controllers, read from the registry.

    speed: each robust controller ``X-robust`` with its nominal ``X`` (the naming the campaign
    summary pairs them by); main: those plus the other controllers solved by OSQP directly;
    true-model: the controllers predicting with the plant itself (NMPC: slow, a few scenarios).
    """
    names = CONTROLLERS.names()
    speed = []
    for name in names:
        nominal = name[: -len("-robust")]
        if CONTROLLERS.get(name).robust and name.endswith("-robust") and nominal in names:
            speed += [nominal, name]
    if not speed:
        raise SystemExit(f"no robust controller with a nominal variant among {names}")
    main = speed + [
        n
        for n in names
        if n not in speed and CONTROLLERS.get(n).prediction != "true" and CONTROLLERS.get(n).solver == "OSQP"
    ]
    true_model = [n for n in names if CONTROLLERS.get(n).prediction == "true"]
    return speed, main, true_model


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=50)
    ap.add_argument("--speed-scenarios", type=int, default=20)
    ap.add_argument("--nmpc-scenarios", type=int, default=4, help="NMPC on the first N scenarios (0: none)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--cycle", default="ftp75")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/bench_campaign"))
    ap.add_argument(
        "--results",
        type=Path,
        default=OUT,
        help="where to save the JSON results (default: benchmarks/results/campaign.json)",
    )
    ap.add_argument(
        "--speed-only",
        action="store_true",
        help="re-measure only the jobs=1 / jobs=2 comparison and update its section of the "
        "saved JSON (e.g. when other processes competed for the cores the first time)",
    )
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)

    speed_ctrls, main_ctrls, slow_ctrls = controller_sets()
    nominal, robust = speed_ctrls[:2]  # the headline pair (ltv / ltv-robust)
    ss = ScenarioSettings()
    t0 = time.perf_counter()
    ctx = prepare_campaign(
        main_ctrls + (slow_ctrls if args.nmpc_scenarios and not args.speed_only else []),
        cycle=args.cycle,
        duration_s=args.duration,
        scenario_settings=ss,
    )
    prep_s = time.perf_counter() - t0
    print(
        f"prepared (plan + identification + tube margins) in {prep_s:.1f} s; "
        f"band margins {ctx.info['robust']['margins']['band_margin_mps'][0]:.3f} … "
        f"{ctx.info['robust']['margins']['band_margin_mps'][-1]:.3f} m/s"
    )

    # -- scale-out: the same 20-scenario campaign with jobs=1 and jobs=2, side by side -------------
    speed_scen = draw_scenarios(args.speed_scenarios, args.seed, ss)
    load = {"before": os.getloadavg()[0]}
    serial = run_campaign(ctx, speed_ctrls, speed_scen, jobs=1)
    load["after_jobs1"] = os.getloadavg()[0]
    par = run_campaign(ctx, speed_ctrls, speed_scen, jobs=2)
    load["after_jobs2"] = os.getloadavg()[0]
    identical = deterministic_rows(serial.rows) == deterministic_rows(par.rows)
    ratio = serial.wall_s / par.wall_s
    print(
        f"{args.speed_scenarios} scenarios × {speed_ctrls}: jobs=1 {serial.wall_s:.1f} s, jobs=2 "
        f"{par.wall_s:.1f} s, speed-up {ratio:.2f}× (target ≥ 1.7×), identical rows: {identical}; "
        f"1-min load average {load}"
    )

    scale_out = {
        "scenarios": args.speed_scenarios,
        "controllers": speed_ctrls,
        "wall_s_jobs1": serial.wall_s,
        "wall_s_jobs2": par.wall_s,
        "speedup": ratio,
        "identical_results": identical,
        "target": "jobs=2 at least 1.7x faster than jobs=1, identical",
        "load_average_1min": load,
        "note": "the machine is shared with other engineers' runs; a load average above ~1 before or "
        "during the measurement means the two workers competed with other processes",
        "target_met": bool(ratio >= 1.7 and identical),
    }
    if args.speed_only:
        import json

        saved = json.loads(args.results.read_text())
        saved.setdefault("scale_out_earlier_attempts", []).append(saved["scale_out"])
        saved["scale_out"] = scale_out
        saved["scale_out_command"] = "benchmarks/bench_campaign.py " + " ".join(argv)
        write_json(args.results, saved)
        print(f"updated the scale_out section of {args.results}")
        return 0

    # -- robustness: 50 scenarios, fast controllers, jobs=2 --------------------------------------
    scen = draw_scenarios(args.scenarios, args.seed, ss)
    res = run_campaign(ctx, main_ctrls, scen, jobs=2)
    prefix_ok = deterministic_rows(
        [r for r in res.rows if r["controller"] in speed_ctrls and r["scenario"] < args.speed_scenarios]
    ) == deterministic_rows(serial.rows)
    nmpc = None
    if args.nmpc_scenarios and slow_ctrls:
        nmpc = run_campaign(ctx, slow_ctrls, scen[: args.nmpc_scenarios], jobs=2)
        res.rows += nmpc.rows
        res.controllers += slow_ctrls
    args.out.mkdir(parents=True, exist_ok=True)
    summ = write_campaign(res, args.out)
    c = summ["controllers"]
    rob = summ["robustness"][robust]
    worst_rob = c[robust]["max_band_violation_mps"]["worst"]
    print(f"{args.scenarios} scenarios on {args.cycle}: {res.wall_s:.1f} s with jobs=2")
    for name, s in c.items():
        e = s["battery_energy_wh"]
        print(
            f"  {name:<11} energy mean {e['mean']:.1f} / p95 {e['p95']:.1f} / worst {e['worst']:.1f} Wh, "
            f"scenarios with violation {s['band_violations']['scenarios_with_violation']}/{s['scenarios']}, "
            f"worst violation {s['max_band_violation_mps']['worst']:.3f} m/s, |distance error| max "
            f"{s['abs_final_distance_error_m']['worst']:.2f} m, fallbacks {s['fallback_steps']}, step p95 "
            f"{s['step_time_ms']['p95']:.2f} ms"
        )
    print(
        f"  robustness: {robust} worst {worst_rob:.3f} m/s (target ≤ 0.05) vs {nominal} worst "
        f"{rob['nominal_worst_violation_mps']:.3f} m/s; energy cost {rob['energy_cost_pct']['mean']:+.2f} % "
        f"(mean; {rob['energy_cost_pct']['min']:+.2f} … {rob['energy_cost_pct']['max']:+.2f} %)"
    )

    result = {
        "command": ".venv/bin/python benchmarks/bench_campaign.py " + " ".join(argv),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "seed": args.seed,
        "cycle": args.cycle,
        "model": "general",
        "prepare_s": prep_s,
        "robustness": {
            "scenarios": args.scenarios,
            "controllers": res.controllers,
            "wall_s_jobs2": res.wall_s,
            "ltv_robust_worst_violation_mps": worst_rob,
            "ltv_robust_scenarios_with_violation": c[robust]["band_violations"]["scenarios_with_violation"],
            "ltv_worst_violation_mps": rob["nominal_worst_violation_mps"],
            "ltv_scenarios_with_violation": rob["nominal_scenarios_with_violation"],
            "energy_cost_of_robustness_pct": rob["energy_cost_pct"],
            "target": f"{robust}: no band violation above 0.05 m/s in any scenario",
            "target_met": bool(worst_rob <= 0.05),
            "first_scenarios_equal_the_speed_campaign": prefix_ok,
            "nmpc_scenarios": args.nmpc_scenarios,
        },
        "scale_out": scale_out,
        "error_bound": ctx.info["robust"]["error_bound"],
        "margins": ctx.info["robust"]["margins"],
        "summary": summ,
    }
    write_json(args.results, result)
    print(f"saved {args.results} and {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
