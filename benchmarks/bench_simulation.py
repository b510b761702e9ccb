"""Plant simulator speed: one FTP-75-long run (1874 s, 10 RK4 sub-steps/s) per model, and the EV
identification data every command fits its surrogates on, before and after.

The models are the registered vehicle systems (``SYSTEMS.names("vehicle")``). Prints and
saves medians to benchmarks/results/simulation.json (``--results PATH`` elsewhere, e.g. for a
smoke run with ``--repeats 1``). The CasADi RK4 step (what `simulate(method="rk4")` uses) and
the numpy RK4 step are timed side by side in the same run, so their ratio is meaningful on a
noisy, shared machine.

``--before REV`` (default :data:`BEFORE`, the commit before ``simulate`` stepped the plant on bound
buffers): ``sindyc_ev.simulation`` at REV (``_before.module_at``) beside today's in this process, the same
FTP-75-long runs interleaved (also on a 0.1-s grid, one RK4 step per interval: its steps differ by rounding,
so the plant has a stepper per step length); ``drive_cycle_exactly`` (every plan's baseline: its bisection's
map over the intervals on CasADi's threads) of today and of REV alternating in this process; and
``identification_dataset`` (``sindyc_ev.ev.experiments``, the EV
excitation's twelve closed-loop simulations) in fresh processes on a ``git archive`` of REV and on this
tree, alternating, timed inside the process after a warm-up (imports aside), its arrays compared byte for
byte. ``--before none``: without.

    .venv/bin/python benchmarks/bench_simulation.py [--repeats 5] [--before REV|none] [--results PATH]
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
import time
from pathlib import Path

import numpy as np
from _before import module_at  # benchmarks/_before.py (this script's folder is on sys.path)

from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.simulation import simulate
from sindyc_ev.systems import SYSTEMS, make_system

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "simulation.json"
BEFORE = "75e1b6a"

#: Run in a fresh process on a tree: the EV identification data of each vehicle model (after a quick one as a
#: warm-up: imports, the CasADi steppers), its wall time inside the process and its arrays into argv[1].
DATASET_CHILD = """
import sys, time, numpy as np
from sindyc_ev.ev.experiments import identification_dataset
from sindyc_ev.systems import SYSTEMS, make_system
arrays, times = {}, {}
for name in SYSTEMS.names("vehicle"):
    model = make_system(name)
    identification_dataset(model, quick=True)
    t0 = time.perf_counter()
    ds = identification_dataset(model)
    times[name] = time.perf_counter() - t0
    for role in ("train", "validation", "test"):
        for i, tr in enumerate(ds.trajectories(role)):
            arrays[f"{name}/{role}/{i}/states"], arrays[f"{name}/{role}/{i}/inputs"] = tr.states, tr.inputs
np.savez(sys.argv[1], **arrays)
print(repr(times))
"""


def inverse_dynamics_before_after(rev: str, repeats: int, cycle) -> dict:
    """``drive_cycle_exactly`` (the cycle driven exactly, every plan's baseline) per vehicle model, today's and
    REV's (``_before.module_at``) alternating in this process: medians, the paired ratio; the same arrays checked."""
    from sindyc_ev.ev.baseline import drive_cycle_exactly
    from sindyc_ev.parallel import map_threads

    old = module_at(rev, "ev.baseline").drive_cycle_exactly
    out: dict = {"before": rev, "threads": (map_threads(None, len(cycle) - 1) or (None, 1))[1], "models": {}}
    for name in SYSTEMS.names("vehicle"):
        model = make_system(name)
        times: dict = {"after": [], "before": []}
        for rep in range(repeats):
            runs = {}
            for label in ("after", "before")[:: 1 if rep % 2 == 0 else -1]:
                fn = drive_cycle_exactly if label == "after" else old
                t0 = time.perf_counter()
                runs[label] = fn(model, cycle)
                times[label].append(time.perf_counter() - t0)
            a, b = runs["after"], runs["before"]
            if a.states.tobytes() != b.states.tobytes() or a.inputs.tobytes() != b.inputs.tobytes():
                raise SystemExit(f"{name}: drive_cycle_exactly at {rev} gives other states or inputs")
        out["models"][name] = {
            "after_s": statistics.median(times["after"]),
            "before_s": statistics.median(times["before"]),
            "after_over_before": statistics.median(x / y for x, y in zip(times["after"], times["before"])),
        }
    return out


def dataset_before_after(rev: str, repeats: int) -> dict:
    """``identification_dataset`` per vehicle model, REV's tree against this one (fresh processes,
    alternating): medians, the paired ratio and whether every array is byte for byte the same."""
    import ast

    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "before"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "sindyc_ev"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
        runs: dict = {"before": [], "after": []}
        same = True
        for r in range(repeats):
            order = ("before", "after") if r % 2 == 0 else ("after", "before")
            files = {}
            for label in order:
                tree = base if label == "before" else ROOT
                files[label] = Path(tmp) / f"{label}.npz"
                env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
                proc = subprocess.run(
                    [sys.executable, "-c", DATASET_CHILD, str(files[label])],
                    env=env,
                    cwd=tmp,
                    capture_output=True,
                    text=True,
                    check=True,
                )
                runs[label].append(ast.literal_eval(proc.stdout.strip().splitlines()[-1]))
            a, b = np.load(files["before"]), np.load(files["after"])
            same = same and set(a) == set(b) and all(a[k].tobytes() == b[k].tobytes() for k in a)
    out: dict = {"before": rev, "repeats": repeats, "arrays_identical": bool(same), "models": {}}
    for name in runs["after"][0]:
        b, a = [r[name] for r in runs["before"]], [r[name] for r in runs["after"]]
        out["models"][name] = {
            "before_s": statistics.median(b),
            "after_s": statistics.median(a),
            "after_over_before": statistics.median(x / y for x, y in zip(a, b)),
        }
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--results",
        type=Path,
        default=OUT,
        help="where to save the JSON results (default: benchmarks/results/simulation.json)",
    )
    ap.add_argument("--before", default=BEFORE, help=f"revision to compare with ('none': without; default {BEFORE})")
    args = ap.parse_args(argv)
    cycle = load_cycle("ftp75")
    t = cycle.time_s
    rng = np.random.default_rng(0)
    results = {
        "machine": platform.platform(),
        "python": platform.python_version(),
        "samples": int(t.size),
        "substeps": 10,
        "models": {},
    }
    before = None if args.before == "none" else module_at(args.before, "simulation").simulate
    if before is not None:
        results["before"] = args.before
    for name in SYSTEMS.names("vehicle"):
        model = make_system(name)
        u = np.zeros((t.size - 1, model.n_inputs))
        u[:, 0] = rng.uniform(0, 800, t.size - 1)
        simulate(model, t[:5], model.default_x0(), inputs=u[:4])  # build the CasADi step once
        t_fine = 0.1 * np.arange(t.size)
        simulate(model, t_fine, model.default_x0(), inputs=u, substeps=1)  # (its steppers too)
        rk4, adaptive, numpy_step, rk4_before = [], [], [], []
        fine: dict = {"after": [], "before": []}
        for rep in range(args.repeats):
            runs = {}
            for label in ("after", "before")[:: 1 if rep % 2 == 0 else -1]:  # (the order alternates)
                if label == "before" and before is None:
                    continue
                fn = simulate if label == "after" else before
                t0 = time.perf_counter()
                runs[label] = fn(model, t, model.default_x0(), inputs=u, method="rk4", substeps=10)
                (rk4 if label == "after" else rk4_before).append(time.perf_counter() - t0)
            if before is not None and runs["before"].states.tobytes() != runs["after"].states.tobytes():
                raise SystemExit(f"{name}: simulate at {args.before} gives other states")
            if before is not None:  # a 0.1-s grid, whose steps differ by rounding (12 distinct step lengths)
                for label in ("after", "before")[:: 1 if rep % 2 == 0 else -1]:
                    fn = simulate if label == "after" else before
                    t0 = time.perf_counter()
                    runs[label] = fn(model, t_fine, model.default_x0(), inputs=u, method="rk4", substeps=1)
                    fine[label].append(time.perf_counter() - t0)
                if runs["before"].states.tobytes() != runs["after"].states.tobytes():
                    raise SystemExit(f"{name}: simulate at {args.before} gives other states on the 0.1-s grid")
            t0 = time.perf_counter()
            x = model.default_x0()
            for k in range(200):
                x = model.step(x, u[k], 1.0, 10)
            numpy_step.append((time.perf_counter() - t0) / 200)
        for _ in range(max(1, args.repeats // 2)):
            t0 = time.perf_counter()
            simulate(model, t, model.default_x0(), inputs=u, method="adaptive")
            adaptive.append(time.perf_counter() - t0)
        r = {
            "rk4_casadi_s": statistics.median(rk4),
            "rk4_casadi_step_us": statistics.median(rk4) / (t.size - 1) * 1e6,
            "rk4_numpy_step_us": statistics.median(numpy_step) * 1e6,
            "adaptive_s": statistics.median(adaptive),
        }
        r["numpy_over_casadi_step"] = r["rk4_numpy_step_us"] / r["rk4_casadi_step_us"]
        if before is not None:
            r["rk4_casadi_s_before"] = statistics.median(rk4_before)
            r["rk4_after_over_before"] = statistics.median(a / b for a, b in zip(rk4, rk4_before))
            r["fine_grid_s"] = statistics.median(fine["after"])
            r["fine_grid_s_before"] = statistics.median(fine["before"])
            r["fine_grid_after_over_before"] = statistics.median(a / b for a, b in zip(fine["after"], fine["before"]))
        results["models"][name] = r
        print(
            f"{name:14s} RK4 (CasADi step) {r['rk4_casadi_s']:.3f} s for {t.size - 1} s of driving "
            f"({r['rk4_casadi_step_us']:.0f} µs/step; numpy step {r['rk4_numpy_step_us']:.0f} µs, "
            f"×{r['numpy_over_casadi_step']:.1f}); solve_ivp {r['adaptive_s']:.2f} s"
            + (
                f"; at {args.before} {r['rk4_casadi_s_before']:.3f} s ({r['rk4_after_over_before']:.2f}×); 0.1-s grid "
                f"{r['fine_grid_s']:.3f} s, at {args.before} {r['fine_grid_s_before']:.3f} s "
                f"({r['fine_grid_after_over_before']:.2f}×)"
                if before is not None
                else ""
            )
        )
    if before is not None:
        results["inverse_dynamics"] = inverse = inverse_dynamics_before_after(args.before, args.repeats, cycle)
        for name, r in inverse["models"].items():
            print(
                f"{name:14s} drive_cycle_exactly (FTP-75) {r['after_s']:.3f} s, at {args.before} {r['before_s']:.3f} s "
                f"({r['after_over_before']:.2f}×, {inverse['threads']} threads), the same states and inputs"
            )
        results["identification_dataset"] = data = dataset_before_after(args.before, args.repeats)
        for name, r in data["models"].items():
            print(
                f"{name:14s} identification data {r['after_s']:.3f} s, at {args.before} {r['before_s']:.3f} s "
                f"({r['after_over_before']:.2f}×)"
            )
        print(f"arrays byte for byte the same: {data['arrays_identical']}")
    results["load_average"] = os.getloadavg()
    out = args.results
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"saved {out}")


if __name__ == "__main__":
    main()
