"""EV numbers before and after a refactoring, measured side by side in one run.

The baseline revision (default: the last commit before the system-protocol refactoring of
issue 10) is extracted with ``git archive`` into a temporary folder; then, alternating
baseline and current code in fresh processes (``PYTHONPATH`` pointing at each tree, BLAS
pinned to one thread), each process plans the trip (IPOPT), identifies the linear and the
physics-informed surrogates on the same small dataset, and runs NMPC, QP-MPC (CVXPY and
OSQP) and LTV-QP in closed loop on the nominal road. Reported per controller: the median
step time of each version (median over repetitions of each run's median) and the paired
ratio current / baseline (median over repetitions), the wall time of the whole closed loop
(controller setup, plant, metrics) and its paired ratio, energies and band violations; and
the paired ratios of the plan and of the identification (both libraries, threshold sweeps).

    .venv/bin/python benchmarks/bench_before_after.py [--baseline REV] [--repeats 5] [--duration S]

Prints a table and saves it to ``benchmarks/results/before_after.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _trees import compile_tree, extract  # noqa: E402 - benchmarks/_trees.py

BASELINE = "a06c364"
CONTROLLERS = ("nmpc", "qp", "qp-osqp", "ltv")

WORKER = r"""
import json, sys, time
import numpy as np
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.experiments import make_road, plan_trip, run_controllers
from sindyc_ev.identification.datasets import generate_dataset
from sindyc_ev.identification.pipeline import identify
cfg = json.loads(sys.argv[1])
plant = make_model(cfg["model"])
cyc = load_cycle("ftp75")
if cfg["duration"]:
    cyc = cyc.head(cfg["duration"])
t0 = time.perf_counter()
plan = plan_trip(plant, cyc)
plan_s = time.perf_counter() - t0
ds = generate_dataset(cfg["model"], n_train=2, duration_s=600.0, seed=0, test_cycle=None)
t0 = time.perf_counter()
cache = {(plant.name, lib, 0, False): identify(ds, library=lib)[0].surrogate_ for lib in ("linear", "physics")}
identify_s = time.perf_counter() - t0
road = make_road(cyc, None)
out = {"plan_energy_wh": plan.battery_energy_wh, "plan_s": plan_s, "plan_iterations": plan.iterations,
       "identify_s": identify_s}
pred = {"nmpc": "true", "qp": "linear", "qp-osqp": "linear", "ltv": "physics"}
for name in cfg["controllers"]:
    t0 = time.perf_counter()
    run = run_controllers([name], plant, plan, road, predictions={name: pred[name]}, cache=cache,
                          progress=False)[0]
    loop_s = time.perf_counter() - t0
    m = run.result.metrics
    times = np.array([r.solve_time_s for r in run.result.records]) * 1e3
    out[name] = {"median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)),
                 "energy_wh": m["battery_energy_wh"], "band_violations": m["band_violations"],
                 "fallback_steps": m["fallback_steps"], "iterations": m["iterations"]["median"],
                 "loop_s": loop_s}
print("RESULT " + json.dumps(out))
"""


def run_version(tree: Path, cfg: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-c", WORKER, json.dumps(cfg)], cwd=str(tree), env=env, capture_output=True, text=True
    )
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f"worker failed in {tree}:\n{proc.stderr[-3000:]}")
    return json.loads(line[len("RESULT ") :])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"baseline revision (default {BASELINE})")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=0.0, help="first S seconds of FTP-75 (0: all)")
    ap.add_argument("--model", default="general")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "before_after.json")
    args = ap.parse_args()
    cfg = {"model": args.model, "duration": args.duration, "controllers": list(CONTROLLERS)}
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = extract(args.baseline, Path(tmp))
        compile_tree(ROOT)
        runs = {"baseline": [], "current": []}
        for r in range(args.repeats):
            order = ("baseline", "current") if r % 2 == 0 else ("current", "baseline")
            for which in order:
                tree = base_tree if which == "baseline" else ROOT
                runs[which].append(run_version(tree, cfg))
                print(f"repeat {r + 1}/{args.repeats}: {which} done", flush=True)
    table = {}
    for name in CONTROLLERS:
        b = [x[name]["median_ms"] for x in runs["baseline"]]
        c = [x[name]["median_ms"] for x in runs["current"]]
        ratios = [ci / bi for bi, ci in zip(b, c)]
        table[name] = {
            "baseline_median_ms": statistics.median(b),
            "current_median_ms": statistics.median(c),
            "ratio_median": statistics.median(ratios),
            "ratios": ratios,
            "baseline_loop_s": statistics.median(x[name]["loop_s"] for x in runs["baseline"]),
            "current_loop_s": statistics.median(x[name]["loop_s"] for x in runs["current"]),
            "loop_ratio_median": statistics.median(
                c[name]["loop_s"] / b[name]["loop_s"] for b, c in zip(runs["baseline"], runs["current"])
            ),
            "baseline_p95_ms": statistics.median([x[name]["p95_ms"] for x in runs["baseline"]]),
            "current_p95_ms": statistics.median([x[name]["p95_ms"] for x in runs["current"]]),
            "baseline_energy_wh": runs["baseline"][0][name]["energy_wh"],
            "current_energy_wh": runs["current"][0][name]["energy_wh"],
            "energy_change_pct": 100.0
            * (runs["current"][0][name]["energy_wh"] / runs["baseline"][0][name]["energy_wh"] - 1.0),
            "baseline_band_violations": runs["baseline"][0][name]["band_violations"],
            "current_band_violations": runs["current"][0][name]["band_violations"],
            "baseline_iterations": runs["baseline"][0][name]["iterations"],
            "current_iterations": runs["current"][0][name]["iterations"],
        }
    plan = {
        "baseline_energy_wh": runs["baseline"][0]["plan_energy_wh"],
        "current_energy_wh": runs["current"][0]["plan_energy_wh"],
        "baseline_plan_s": statistics.median(x["plan_s"] for x in runs["baseline"]),
        "current_plan_s": statistics.median(x["plan_s"] for x in runs["current"]),
        "plan_ratio_median": statistics.median(
            c["plan_s"] / b["plan_s"] for b, c in zip(runs["baseline"], runs["current"])
        ),
        "identify_ratio_median": statistics.median(
            c["identify_s"] / b["identify_s"] for b, c in zip(runs["baseline"], runs["current"])
        ),
    }
    print(
        f"\nplan: {plan['baseline_energy_wh']:.2f} -> {plan['current_energy_wh']:.2f} Wh; "
        f"plan() {plan['baseline_plan_s']:.3f} -> {plan['current_plan_s']:.3f} s "
        f"(ratio {plan['plan_ratio_median']:.3f}); identification ratio {plan['identify_ratio_median']:.3f}"
    )
    print(
        f"{'controller':10s} {'base ms':>8s} {'now ms':>8s} {'ratio':>6s} {'base Wh':>9s} {'now Wh':>9s} "
        f"{'dE %':>7s} {'viol':>9s} {'iters':>9s} {'loop s':>13s} {'ratio':>6s}"
    )
    for name, t in table.items():
        print(
            f"{name:10s} {t['baseline_median_ms']:8.3f} {t['current_median_ms']:8.3f} {t['ratio_median']:6.3f} "
            f"{t['baseline_energy_wh']:9.2f} {t['current_energy_wh']:9.2f} {t['energy_change_pct']:+7.3f} "
            f"{t['baseline_band_violations']:4d}/{t['current_band_violations']:<4d} "
            f"{t['baseline_iterations']:4.0f}/{t['current_iterations']:<4.0f} "
            f"{t['baseline_loop_s']:6.2f}/{t['current_loop_s']:<6.2f} {t['loop_ratio_median']:6.3f}"
        )
    result = {
        "baseline": args.baseline,
        "repeats": args.repeats,
        "model": args.model,
        "duration_s": args.duration or None,
        "plan": plan,
        "controllers": table,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
