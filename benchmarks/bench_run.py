"""Benchmark of the whole study: ``sindyc-ev run`` with the default configuration (FTP-75).

Run ``.venv/bin/python benchmarks/bench_run.py [--out DIR] [--quick]``; prints the stage
times and saves ``benchmarks/results/run.json``. Target (issue #26): the default study
completes in 30 s on this 2-core machine (issue #6's was 3 minutes). The machine's load average
is recorded beside the times: on a shared machine the wall time of a CPU-bound study grows with it.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from sindyc_ev.ev.config import StudyConfig
from sindyc_ev.ev.study import package_versions, run_study
from sindyc_ev.io import write_json

OUT = Path(__file__).resolve().parent / "results" / "run.json"
TARGET_S = 30.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=None, help="keep the study folder here (default: a temp dir)")
    ap.add_argument("--quick", action="store_true", help="benchmark the quick study instead")
    ap.add_argument("--results", type=Path, default=OUT, help="where to save the JSON results")
    args = ap.parse_args(argv)

    cfg = StudyConfig().with_quick(args.quick)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "study"
        load_before = os.getloadavg()
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        summary = run_study(cfg, out, force=True, progress=False, echo=print, command="benchmarks/bench_run.py")
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
    stages = summary["timing_s"]
    rows = {road["name"]: road["rows"] for road in summary["roads"]}
    result = {
        "benchmark": "sindyc-ev run (default configuration)" + (", --quick" if args.quick else ""),
        "cycle": summary["cycle"],
        "model": summary["model"],
        "stage_times_s": {k: v for k, v in stages.items() if k != "total"},
        "stages_total_s": stages["total"],
        "wall_s": wall,
        "cpu_s": cpu,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "target_s": TARGET_S,
        "meets_target": wall < TARGET_S,
        "plan": {
            k: summary["plan"][k]
            for k in ("battery_energy_wh", "baseline_energy_wh", "saving_pct", "status", "iterations", "solve_time_s")
        },
        "identification": {
            lib: {k: s[k] for k in ("threshold", "nonzero_terms", "fit_time_s", "test_window_nrmse_pct")}
            for lib, s in summary["identification"]["libraries"].items()
        },
        "closed_loop": rows,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpu_count": os.cpu_count()},
        "versions": package_versions(),
    }
    print()
    print(f"{'stage':<40s} {'wall [s]':>9s}")
    for name, sec in result["stage_times_s"].items():
        print(f"{name:<40s} {sec:9.1f}")
    print(
        f"{'total (wall, incl. report)':<40s} {wall:9.1f}   target < {TARGET_S:.0f} s: "
        f"{'met' if result['meets_target'] else 'MISSED'}"
    )
    write_json(args.results, result)
    print(f"saved {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
