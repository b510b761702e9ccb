"""The test suite's wall time against issue 26's 4 minutes, and where it goes.

Runs the README's test suite (``pytest -q``, as ``make unit`` does: every core with pytest-xdist, the
shipped provenance wheel in ``SINDYC_EV_PROVENANCE_DIR``) on this checkout and, with ``--baseline REV``,
on ``git archive REV`` beside it, alternating the two trees ``--repeats`` times; both trees' bytecode is
written first (``_trees.compile_tree``). For each run: the wall, the CPU time of pytest and its workers
(``RUSAGE_CHILDREN``: on a 2-core machine the wall is about half of it), the load average before, the
outcome counts, and from pytest's JUnit report (each test's setup, call and teardown) the seconds per test
module and the slowest tests. A run with a failed or skipped test is reported as such and makes the
script exit 1.

    .venv/bin/python benchmarks/bench_suite.py [--baseline REV] [--repeats 1]

Saves ``benchmarks/results/suite.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from _trees import ROOT, compile_tree  # benchmarks/_trees.py (this script's folder is on sys.path)

OUT = ROOT / "benchmarks" / "results" / "suite.json"
TARGET_S = 240.0  # issue 26: the test suite in at most 4 minutes on this machine, nothing skipped
SLOWEST = 25


def _module(classname: str) -> str:
    """The test module of a JUnit ``classname`` (``tests.cli.test_run`` or ``tests.x.test_y.TestZ``)."""
    parts = classname.split(".")
    while len(parts) > 1 and parts[-1][:1].isupper():  # a test class
        parts.pop()
    return ".".join(parts)


def read_report(junit: Path) -> tuple[dict[str, float], collections.Counter]:
    """Each test's seconds (setup, call and teardown) and the outcome counts of pytest's JUnit report."""
    per_test: dict[str, float] = {}
    outcome: dict[str, str] = {}  # a test failed in its call and errored in teardown has two entries: one outcome
    for case in ET.parse(junit).getroot().iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        per_test[name] = per_test.get(name, 0.0) + float(case.get("time") or 0.0)
        kinds = {child.tag: child for child in case}
        if kinds.keys() & {"failure", "error"}:
            outcome[name] = "failed"
        elif "skipped" in kinds and outcome.get(name) != "failed":
            xfail = kinds["skipped"].get("type") == "pytest.xfail"
            outcome[name] = "xfailed" if xfail else "skipped"
        else:
            outcome.setdefault(name, "passed")
    counts = collections.Counter(outcome.values())
    return per_test, counts


def run_suite(tree: Path, junit: Path) -> dict:
    """One ``pytest -q`` of ``tree``'s suite: wall, CPU, outcomes and the JUnit report's times."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.setdefault("SINDYC_EV_PROVENANCE_DIR", str(ROOT / ".venv" / "provenance"))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={junit}"]
    load = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=str(tree), env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if not junit.is_file():  # pytest ended before its report (a usage error, a crash)
        raise RuntimeError(f"pytest wrote no report in {tree} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    per_test, counts = read_report(junit)
    modules: dict[str, float] = collections.defaultdict(float)
    for name, seconds in per_test.items():
        modules[_module(name.split("::", 1)[0])] += seconds
    slowest = sorted(per_test.items(), key=lambda kv: -kv[1])[:SLOWEST]
    return {
        "wall_s": wall,
        "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
        "load_average_before": load,
        "returncode": proc.returncode,
        "summary_line": (proc.stdout.strip().splitlines() or [""])[-1],
        "counts": dict(counts),
        "test_s": sum(per_test.values()),
        "modules_s": dict(sorted(modules.items(), key=lambda kv: -kv[1])),
        "slowest_s": dict(slowest),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="also the suite of this revision, alternating")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be at least 1, got {args.repeats}")
    runs: dict[str, list[dict]] = {"after": []}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        trees = {"after": ROOT}
        if args.baseline:
            base = tmp / "baseline"
            base.mkdir()
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.baseline], check=True, capture_output=True
            )
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
            trees = {"before": base, "after": ROOT}
            runs = {"before": [], "after": []}
        for tree in trees.values():
            compile_tree(tree)
        names = list(trees)
        for r in range(args.repeats):
            for label in names if r % 2 == 0 else names[::-1]:
                run = run_suite(trees[label], tmp / f"junit-{label}-{r}.xml")
                runs[label].append(run)
                print(
                    f"repeat {r + 1}/{args.repeats} {label}: {run['wall_s']:.1f} s wall, {run['cpu_s']:.1f} s CPU, "
                    f"{run['summary_line']}",
                    flush=True,
                )
    summary = {}
    for label, rs in runs.items():
        wall = statistics.median(r["wall_s"] for r in rs)
        summary[label] = {
            "wall_s": wall,
            "cpu_s": statistics.median(r["cpu_s"] for r in rs),
            "meets_target": wall <= TARGET_S
            and all(r["returncode"] == 0 and not r["counts"].get("skipped") for r in rs),
        }
    if "before" in summary:
        summary["after_over_before"] = {k: summary["after"][k] / summary["before"][k] for k in ("wall_s", "cpu_s")}
    result = {
        "benchmark": "the test suite (pytest -q, every core), issue 26's 4-minute target",
        "target_s": TARGET_S,
        "baseline": args.baseline,
        "repeats": args.repeats,
        "summary": summary,
        "runs": runs,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
    }
    args.results.write_text(json.dumps(result, indent=2) + "\n")
    for label in runs:
        s = summary[label]
        print(
            f"{label}: median {s['wall_s']:.1f} s wall ({s['cpu_s']:.1f} s CPU), target {TARGET_S:.0f} s: "
            f"{'met' if s['meets_target'] else 'MISSED'}"
        )
        last = runs[label][-1]
        for name, seconds in list(last["modules_s"].items())[:8]:
            print(f"    {seconds:7.1f} s  {name}")
    if "after_over_before" in summary:
        print(
            f"after / before: wall {summary['after_over_before']['wall_s']:.3f}, "
            f"CPU {summary['after_over_before']['cpu_s']:.3f}"
        )
    print(f"wrote {args.results}")
    bad = [label for label, rs in runs.items() for r in rs if r["returncode"] != 0 or r["counts"].get("skipped")]
    if bad:
        print(f"FAILED: a run of {sorted(set(bad))} had failed or skipped tests", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
