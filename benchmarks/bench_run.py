"""Benchmark of the whole study: ``sindyc-ev run`` with the default configuration (FTP-75), before and
after, side by side in one run.

    .venv/bin/python benchmarks/bench_run.py [--baseline REV] [--repeats 3] [--quick]

The baseline revision (default: the last commit before ``run --jobs``) is extracted with
``git archive`` into a temporary folder. Then, alternating the order in each repeat, fresh
processes run ``python -m sindyc_ev run --no-progress --out DIR`` with ``PYTHONPATH`` at each tree:
``before`` (the baseline, serial), ``after --jobs 1`` (today's code, serial) and ``after`` (today's
default, one worker process per core). Reported: each variant's wall time (the command, measured
from outside; median over the repeats) and its stage times (``summary.json``'s ``timing_s``,
medians), the paired ratio after / before, and whether every JSON and CSV file of each run equals
the baseline's (``benchmarks/diff_study.py``, timing fields aside). Saved to
``benchmarks/results/run.json``. Target (issue #26): the default study in at most 30 s on this 2-core
machine. The load average is recorded beside the times: on a shared machine the wall time of a
CPU-bound study grows with it, and a parallel run gains only the cores that are free: each run's
CPU time over its wall time says how many it got (``RUSAGE_CHILDREN``: the command and the worker
processes it reaped; a loky worker that outlives its parent is not counted, so for the parallel
variant this is a lower bound).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _trees import compile_tree, extract  # noqa: E402 - benchmarks/_trees.py (this script's folder is on sys.path)
from diff_study import diff_studies  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "run.json"
BASELINE = "2f2efda"
TARGET_S = 30.0
VARIANTS = {"before": ("baseline", []), "after --jobs 1": ("current", ["--jobs", "1"]), "after": ("current", [])}


def run_once(tree: Path, extra: list[str], out: Path, quick: bool) -> dict:
    """One ``sindyc-ev run`` of ``tree`` into ``out``: its wall time and its summary's stage times."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "sindyc_ev", "run", "--no-progress", "--out", str(out), *extra]
    load = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd + (["--quick"] if quick else []), cwd=str(tree), env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its reaped workers
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}) in {tree}:\n{proc.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "timing_s": summary["timing_s"],
        "load_average_before": load,
        "summary": summary,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"baseline revision (default {BASELINE})")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="benchmark the quick study instead")
    ap.add_argument("--results", type=Path, default=OUT, help="where to save the JSON results")
    args = ap.parse_args(argv)

    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    diffs: dict[str, list] = {v: [] for v in VARIANTS if v != "before"}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"baseline": extract(args.baseline, Path(tmp) / "baseline"), "current": compile_tree(ROOT)}
        names = list(VARIANTS)
        for r in range(args.repeats):
            order = names if r % 2 == 0 else names[::-1]
            folders = {}
            for v in order:
                which, extra = VARIANTS[v]
                folders[v] = Path(tmp) / f"r{r}-{v.replace(' ', '_')}"
                runs[v].append(run_once(trees[which], extra, folders[v], args.quick))
                print(f"repeat {r + 1}/{args.repeats}: {v:<15s} {runs[v][-1]['wall_s']:6.1f} s", flush=True)
            for v in diffs:
                diffs[v].append(diff_studies(folders["before"], folders[v]))

    def med(xs):
        return statistics.median(xs)

    stages = list(runs["after --jobs 1"][0]["timing_s"])
    variants = {}
    for v, rs in runs.items():
        variants[v] = {
            "wall_s": [x["wall_s"] for x in rs],
            "median_wall_s": med([x["wall_s"] for x in rs]),
            "cpu_s": [x["cpu_s"] for x in rs],
            # CPU seconds per wall second: the cores the run got (2 on a free 2-core machine at best)
            "median_cores_used": med([x["cpu_s"] / x["wall_s"] for x in rs]),
            "median_stage_times_s": {s: med([x["timing_s"].get(s, float("nan")) for x in rs]) for s in stages},
            "jobs": rs[0]["summary"].get("jobs", 1),
            "load_average_before": [x["load_average_before"] for x in rs],
        }
        if v in diffs:
            variants[v]["ratio_to_before_median"] = med([x["wall_s"] / b["wall_s"] for x, b in zip(rs, runs["before"])])
            variants[v]["results_equal_before"] = all(not d for d in diffs[v])
            variants[v]["differences"] = [d[:20] for d in diffs[v] if d]
            # how many, and the values that differ (not the fields one version has and the other not)
            variants[v]["n_differences"] = [len(d) for d in diffs[v]]
            variants[v]["value_differences"] = [[x for x in d if "only in" not in x][:60] for d in diffs[v]]
    after = runs["after"][-1]["summary"]
    result = {
        "benchmark": "sindyc-ev run (default configuration)"
        + (", --quick" if args.quick else "")
        + ", before/after side by side",
        "baseline": args.baseline,
        "repeats": args.repeats,
        "cycle": after["cycle"],
        "model": after["model"],
        "variants": variants,
        "target_s": TARGET_S,
        "meets_target": variants["after"]["median_wall_s"] <= TARGET_S,
        "plan": {k: after["plan"][k] for k in ("battery_energy_wh", "baseline_energy_wh", "saving_pct", "status")},
        "closed_loop": {
            road["name"]: [
                {k: row.get(k) for k in ("controller", "prediction_model", "battery_energy_wh", "band_violations")}
                for row in road["rows"]
            ]
            for road in after["roads"]
        },
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpu_count": os.cpu_count()},
        "versions": after["versions"],
    }
    print()
    print(f"{'stage (median s)':<36s}" + "".join(f"{v:>16s}" for v in variants))
    for s in stages:
        print(f"{s:<36s}" + "".join(f"{variants[v]['median_stage_times_s'][s]:16.1f}" for v in variants))
    print(f"{'wall of the command':<36s}" + "".join(f"{variants[v]['median_wall_s']:16.1f}" for v in variants))
    print(
        f"{'cores used (CPU s / wall s)':<36s}" + "".join(f"{variants[v]['median_cores_used']:16.2f}" for v in variants)
    )
    for v in diffs:
        print(
            f"{v}: {variants[v]['ratio_to_before_median']:.2f}x the baseline's wall; results "
            f"{'identical to' if variants[v]['results_equal_before'] else 'DIFFERENT from'} the baseline's"
        )
    print(f"target <= {TARGET_S:.0f} s: {'met' if result['meets_target'] else 'MISSED'}")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(result, indent=2) + "\n")
    print(f"saved {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
