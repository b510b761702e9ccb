"""The closed loop's own cost per step (issue 16, item 4): before and after the step log.

A trivial controller (``_solve`` returns a fixed input and a fresh ``StepRecord`` at once; every
50th step fails, and ``FAULTS`` adds a missing measurement and an injected timeout) drives
the one-state ``decay`` system (dx/dt = -x + u), so what is timed is the loop around the solver:
measuring, calling the controller, accepting or falling back, collecting the step's results,
stepping the plant. Two plants:

``casadi``
    the real plant step: the system's compiled RK4 stepper (1 sub-step), called by ``step_plant`` with
    numpy arguments before, on bound buffers (``PlantStepper``) after;
``stub``
    the plant step replaced in both modules by "the state stays" (``step_plant`` before,
    ``PlantStepper`` after: one row copy each), so only the loop's Python is left.

``before`` is ``sindyc_ev/closed_loop.py`` of ``--baseline`` (default: the branch point), loaded from
git into this process (``benchmarks/_before.py``); ``after`` is today's, with the controller's records
kept (the default) and without (``keep_records=False``). Runs are interleaved (the order rotates each
repetition), threads pinned to 1; per variant: median over repetitions of the loop's wall time per
step, and of the post-processing of a run: the step metrics (``tracking_metrics``) and writing
``closed_loop.csv``. Every variant's trajectory, metrics and CSV are checked equal to ``before``'s.

    .venv/bin/python benchmarks/bench_loop_overhead.py [--steps 1874] [--repeats 15] [--baseline REV]
                                                       [--results PATH]

Prints a table and saves it to benchmarks/results/loop_overhead.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from _before import ROOT, package_module_at  # benchmarks/_before.py (this script's folder is on sys.path)
from threadpoolctl import threadpool_limits

from sindyc_ev import System, closed_loop
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.control.costs import Reference
from sindyc_ev.faults import FaultSchedule

BASELINE = "37025ff"  # main when issue16-log branched off
#: a missing measurement at step 0 (fallback without a call), an injected timeout at 100 (no injected
#: failures: their records' solve times are wall times, and the CSVs are compared)
FAULTS = FaultSchedule(missing_steps=(0,), timeout_steps=(100,))


class Instant(Controller):
    """Returns u = 0.5 and a record with fixed predictions at once; fails every 50th step."""

    name = "instant"

    def _build(self):
        self.u = np.array([0.5])
        self.xs, self.us = np.zeros((4, 1)), np.full((3, 1), 0.5)
        self.k = 0

    def _solve(self, x, t_s):
        self.k += 1
        ok = self.k % 50 != 0
        return self.u, StepRecord(t_s, ok, "ok" if ok else "Maximum_Iterations_Exceeded", 1, 1e-6, self.xs, self.us)


def _decay():
    return System("decay", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]], x0=[0.0])


def _stub_step(model, x, u, dt_s, substeps=10):
    return x  # the state stays: one row copy into the states array, as below


class _StubStepper:
    """Today's loop steps the plant through ``PlantStepper(plant, substeps)(x, u, dt, out)``."""

    def __init__(self, plant, substeps):
        pass

    def __call__(self, x, u, dt_s, out):
        out[:] = x


def _run(mod, plant, t, keep):
    ctrl = Instant(plant, None).setup()
    kw = {} if keep is None else {"keep_records": keep}
    t0 = time.perf_counter()
    trace = mod.simulate_closed_loop(ctrl, plant, t, [0.0], substeps=1, progress=False, faults=FAULTS, **kw)
    loop_s = time.perf_counter() - t0
    steps = getattr(trace, "log", None) or trace.records
    ref = Reference(t[[0, -1]], {"x": np.ones(2)})
    t0 = time.perf_counter()
    m = mod.tracking_metrics(trace.trajectory, steps, plant, ref, 0.0)
    metrics_s = time.perf_counter() - t0
    res = mod.ClosedLoopResult(ctrl.name, trace.trajectory, trace.records, m)
    if hasattr(trace, "log"):
        res.log = trace.log
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        csv = res.to_csv(Path(tmp) / "c.csv").read_text()
        csv_s = time.perf_counter() - t0
    return {"loop_s": loop_s, "metrics_s": metrics_s, "csv_s": csv_s}, (trace.trajectory, m, csv)


def _strip_walls(m):
    return {k: v for k, v in m.items() if k != "total_wall_s"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1874, help="steps per run (default 1874, FTP-75 at 1 s)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "loop_overhead.json"))
    args = ap.parse_args(argv)
    before = package_module_at(args.baseline, "closed_loop")
    after = closed_loop
    variants = {"before": (before, None), "after": (after, True), "after keep_records=False": (after, False)}
    t = np.arange(args.steps + 1, dtype=float)
    table, checks = {}, {}
    with threadpool_limits(1):
        for plant_kind in ("casadi", "stub"):
            plant = _decay()
            saved = (before.step_plant, after.PlantStepper)
            if plant_kind == "stub":
                before.step_plant, after.PlantStepper = _stub_step, _StubStepper
            try:
                samples = {v: [] for v in variants}
                outputs = {}
                for _name, (mod, keep) in variants.items():  # warm-up: compile the stepper, fill caches
                    _run(mod, plant, t[:50], keep)
                names = list(variants)
                for rep in range(args.repeats):
                    for name in names[rep % len(names) :] + names[: rep % len(names)]:
                        mod, keep = variants[name]
                        times, out = _run(mod, plant, t, keep)
                        samples[name].append(times)
                        outputs.setdefault(name, out)
            finally:
                before.step_plant, after.PlantStepper = saved
            ref_traj, ref_m, ref_csv = outputs["before"]
            for name, (traj, m, csv) in outputs.items():
                checks[f"{plant_kind}: {name}"] = bool(
                    np.array_equal(traj.states, ref_traj.states)
                    and np.array_equal(traj.inputs, ref_traj.inputs)
                    and _strip_walls(m) == _strip_walls(ref_m)
                    and csv == ref_csv
                )
            rows = {}
            for name, runs in samples.items():
                rows[name] = {
                    "loop_us_per_step": 1e6 * statistics.median(r["loop_s"] for r in runs) / args.steps,
                    "metrics_ms": 1e3 * statistics.median(r["metrics_s"] for r in runs),
                    "csv_ms": 1e3 * statistics.median(r["csv_s"] for r in runs),
                }
            b = rows["before"]
            for row in rows.values():
                row["loop_ratio"] = row["loop_us_per_step"] / b["loop_us_per_step"]
                row["metrics_ratio"] = row["metrics_ms"] / b["metrics_ms"]
                row["csv_ratio"] = row["csv_ms"] / b["csv_ms"]
            table[plant_kind] = rows
    print(f"{args.steps} steps, {args.repeats} interleaved repetitions, medians; before = {args.baseline}")
    for plant_kind, rows in table.items():
        print(f"\nplant: {plant_kind}")
        print(
            f"  {'variant':26s} {'loop µs/step':>12s} {'ratio':>6s} {'metrics ms':>11s} {'ratio':>6s} "
            f"{'csv ms':>8s} {'ratio':>6s}"
        )
        for name, r in rows.items():
            print(
                f"  {name:26s} {r['loop_us_per_step']:12.2f} {r['loop_ratio']:6.3f} {r['metrics_ms']:11.3f} "
                f"{r['metrics_ratio']:6.3f} {r['csv_ms']:8.2f} {r['csv_ratio']:6.3f}"
            )
    print("\nsame trajectory, metrics (but wall time) and CSV as before:", checks)
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    out = {
        "steps": args.steps,
        "repeats": args.repeats,
        "baseline": args.baseline,
        "commit": commit,
        "machine": platform.machine(),
        "python": platform.python_version(),
        "threads": 1,
        "table": table,
        "identical_outputs": checks,
    }
    Path(args.results).write_text(json.dumps(out, indent=2) + "\n")
    print(f"saved {args.results}")


if __name__ == "__main__":
    main()
