"""Low-level controllers in closed loop over the whole of FTP-75 (issue 5's targets).

For the general model (and, with --thermal, the thermal model): plan the trip once (IPOPT),
identify the SINDyC surrogates the controllers predict with once, then run every registered
controller (``sindyc_ev.control.registry.CONTROLLERS``, each on its registered prediction
model: NMPC on the true model, QP-MPC through CVXPY and through OSQP directly on the linear
surrogate, LTV-QP and its tube-robust variant on the physics-informed polynomial surrogate)
on the true nonlinear plant, on the nominal road and on a perturbed road.
All controllers run one after the other in the same process, so the printed ratios of
their step times are measured side by side.

    .venv/bin/python benchmarks/bench_mpc.py [--thermal] [--duration S] [--results PATH]

Prints a table and the targets, and saves everything to benchmarks/results/mpc.json
(``--results PATH``: elsewhere, e.g. for a smoke run with ``--duration 300``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from sindyc_ev.control.registry import CONTROLLERS, prediction_library
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.experiments import make_road, plan_trip, prediction_model, run_controllers
from sindyc_ev.systems import make_system

OUT = Path(__file__).resolve().parent / "results" / "mpc.json"


def run_model(model_name: str, cycle, road_seeds, cache) -> dict:
    plant = make_system(model_name)
    names = CONTROLLERS.names()
    t0 = time.perf_counter()
    plan = plan_trip(plant, cycle)
    plan_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for spec in sorted({prediction_library(c, plant) for c in names} - {"true"}):
        prediction_model(spec, plant, cache=cache)
    ident_s = time.perf_counter() - t0
    out = {
        "model": model_name,
        "plan_energy_wh": plan.battery_energy_wh,
        "plan_status": plan.status,
        "plan_wall_s": plan_s,
        "identification_wall_s": ident_s,
        "roads": {},
    }
    for seed in road_seeds:
        road = make_road(cycle, seed)
        runs = run_controllers(names, plant, plan, road, cache=cache, progress=False)
        rows = {}
        for r in runs:
            m = dict(r.result.metrics)
            rows[r.controller] = m
        out["roads"][road.name] = rows
    return out


def print_table(res: dict) -> None:
    print(
        f"\n{res['model']} model — plan {res['plan_energy_wh']:.1f} Wh ({res['plan_status']}, "
        f"{res['plan_wall_s']:.1f} s); surrogates identified in {res['identification_wall_s']:.1f} s"
    )
    for road, rows in res["roads"].items():
        print(f"  road {road}")
        w = max([10] + [len(n) for n in rows])
        print(
            f"    {'controller':{w}s} {'pred':7s} {'energy Wh':>10s} {'vs plan':>8s} {'dist err':>8s} "
            f"{'viol':>5s} {'max viol':>8s} {'fallb':>5s} {'med ms':>7s} {'p95 ms':>7s} {'total s':>7s}"
        )
        for name, m in rows.items():
            print(
                f"    {name:{w}s} {m['prediction_model']:7s} {m['battery_energy_wh']:10.1f} "
                f"{m['energy_vs_plan_pct']:+7.2f}% {m['final_distance_error_m']:+8.2f} "
                f"{m['band_violations']:5d} {m['max_band_violation_mps']:8.3f} {m['fallback_steps']:5d} "
                f"{m['step_time_ms']['median']:7.2f} {m['step_time_ms']['p95']:7.2f} {m['total_wall_s']:7.1f}"
            )


def targets(res: dict) -> list[dict]:
    """Issue 5's targets on the nominal road of the general model."""
    rows = next(iter(res["roads"].values()))
    med = {k: v["step_time_ms"]["median"] for k, v in rows.items()}
    e = {k: v["battery_energy_wh"] for k, v in rows.items()}
    checks = []
    for name, m in rows.items():
        checks.append(
            {
                "target": f"{name}: no band violation > 0.05 m/s, |final distance error| <= 2 m",
                "measured": f"max violation {m['max_band_violation_mps']:.3f} m/s, "
                f"error {m['final_distance_error_m']:+.2f} m",
                "met": m["max_band_violation_mps"] <= 0.05 and abs(m["final_distance_error_m"]) <= 2.0,
            }
        )
    checks += [
        {"target": "qp (CVXPY) median step < 2 ms", "measured": f"{med['qp']:.2f} ms", "met": med["qp"] < 2.0},
        {"target": "qp-osqp median step < 0.5 ms", "measured": f"{med['qp-osqp']:.2f} ms", "met": med["qp-osqp"] < 0.5},
        {
            "target": "QP whole cycle < 10 s",
            "measured": f"qp {rows['qp']['total_wall_s']:.1f} s, qp-osqp {rows['qp-osqp']['total_wall_s']:.1f} s",
            "met": max(rows["qp"]["total_wall_s"], rows["qp-osqp"]["total_wall_s"]) < 10.0,
        },
        {"target": "nmpc median step < 10 ms", "measured": f"{med['nmpc']:.2f} ms", "met": med["nmpc"] < 10.0},
        {
            "target": "nmpc whole cycle < 40 s",
            "measured": f"{rows['nmpc']['total_wall_s']:.1f} s",
            "met": rows["nmpc"]["total_wall_s"] < 40.0,
        },
        {
            "target": "nmpc energy within 3 % of the plan",
            "measured": f"{rows['nmpc']['energy_vs_plan_pct']:+.2f} %",
            "met": abs(rows["nmpc"]["energy_vs_plan_pct"]) <= 3.0,
        },
        {
            "target": "ltv energy within 1 % of nmpc",
            "measured": f"{100 * (e['ltv'] / e['nmpc'] - 1):+.2f} %",
            "met": abs(e["ltv"] / e["nmpc"] - 1) <= 0.01,
        },
        {
            "target": "linear QP energy gap to nmpc (reported)",
            "measured": f"{100 * (e['qp-osqp'] / e['nmpc'] - 1):+.2f} %",
            "met": None,
        },
    ]
    ratios = {
        "nmpc_over_qp_osqp_step": med["nmpc"] / med["qp-osqp"],
        "qp_cvxpy_over_qp_osqp_step": med["qp"] / med["qp-osqp"],
        "ltv_over_qp_osqp_step": med["ltv"] / med["qp-osqp"],
    }
    print("\nratios of median step times (same run):", ", ".join(f"{k} = {v:.1f}" for k, v in ratios.items()))
    for c in checks:
        flag = "n/a " if c["met"] is None else ("MET " if c["met"] else "MISS")
        print(f"  [{flag}] {c['target']}: {c['measured']}")
    return checks, ratios


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--thermal", action="store_true", help="also run the thermal model")
    ap.add_argument("--duration", type=float, default=None, help="first S seconds only (smoke run)")
    ap.add_argument("--road-seed", type=int, default=1, help="seed of the perturbed road")
    ap.add_argument(
        "--results",
        type=Path,
        default=OUT,
        help="where to save the JSON results (default: benchmarks/results/mpc.json)",
    )
    args = ap.parse_args(argv)
    cycle = load_cycle("ftp75")
    if args.duration:
        cycle = cycle.head(args.duration)
    cache: dict = {}
    t0 = time.perf_counter()
    general = run_model("general", cycle, [None, args.road_seed], cache)
    print_table(general)
    checks, ratios = targets(general)
    out = {
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cycle": cycle.name,
        "general": general,
        "targets": checks,
        "step_time_ratios": ratios,
    }
    if args.thermal:
        thermal = run_model("thermal", cycle, [None], cache)
        print_table(thermal)
        out["thermal"] = thermal
    out["total_wall_s"] = time.perf_counter() - t0
    path = args.results
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nsaved {path} ({out['total_wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
