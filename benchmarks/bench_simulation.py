"""Plant simulator speed: one FTP-75-long run (1874 s, 10 RK4 sub-steps/s) per model.

The models are the registered vehicle systems (``SYSTEMS.names("vehicle")``). Prints and
saves medians to benchmarks/results/simulation.json (``--results PATH`` elsewhere, e.g. for a
smoke run with ``--repeats 1``). The CasADi RK4 step (what `simulate(method="rk4")` uses) and
the numpy RK4 step are timed side by side in the same run, so their ratio is meaningful on a
noisy, shared machine.

    .venv/bin/python benchmarks/bench_simulation.py [--repeats 5] [--results PATH]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.simulation import simulate
from sindyc_ev.systems import SYSTEMS, make_system

OUT = Path(__file__).resolve().parent / "results" / "simulation.json"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--results",
        type=Path,
        default=OUT,
        help="where to save the JSON results (default: benchmarks/results/simulation.json)",
    )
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
    for name in SYSTEMS.names("vehicle"):
        model = make_system(name)
        u = np.zeros((t.size - 1, model.n_inputs))
        u[:, 0] = rng.uniform(0, 800, t.size - 1)
        simulate(model, t[:5], model.default_x0(), inputs=u[:4])  # build the CasADi step once
        rk4, adaptive, numpy_step = [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            simulate(model, t, model.default_x0(), inputs=u, method="rk4", substeps=10)
            rk4.append(time.perf_counter() - t0)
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
        results["models"][name] = r
        print(
            f"{name:14s} RK4 (CasADi step) {r['rk4_casadi_s']:.3f} s for {t.size - 1} s of driving "
            f"({r['rk4_casadi_step_us']:.0f} µs/step; numpy step {r['rk4_numpy_step_us']:.0f} µs, "
            f"×{r['numpy_over_casadi_step']:.1f}); solve_ivp {r['adaptive_s']:.2f} s"
        )
    out = args.results
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"saved {out}")


if __name__ == "__main__":
    main()
