"""How sensitive the Cascaded Tanks' simulation-error fit is to rounding: the shipped protocol's sweep on
the training record with its measured level perturbed far below the sensor's resolution.

Each run adds Gaussian noise of ``--sigma`` volts (default 1e-9 V; the record has four decimals, 1e-4 V)
to the training record's measured level, with its own seed, and runs the sweep of ``bench_real.py``'s
shipped candidate (:func:`~sindyc_ev.identification.simulation_error.identify_simulation` on Est with
its last 20 % held out). Only the validation block is scored — the test record is not read. A spread
of the validation figures far beyond the perturbation's size says the fit's result is decided by
rounding (the machine, the BLAS, the order of a sum), not by the data.

Usage::

    python benchmarks/tanks_sensitivity.py [--runs 4] [--sigma 1e-9]

Writes ``benchmarks/results/tanks_sensitivity.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_real as br  # noqa: E402

from sindyc_ev.data import cascaded_tanks  # noqa: E402
from sindyc_ev.identification.simulation_error import identify_simulation  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "tanks_sensitivity.json"


def run(seed: int | None, sigma: float) -> dict:
    b = cascaded_tanks()
    system = br._tanks_system()
    train = br._trajectory(system, b.train, 0)
    if seed is not None:
        x = train.states.copy()
        x[:, 1] += np.random.default_rng(seed).normal(0.0, sigma, x.shape[0])
        train = train.replace(states=x)
    t0 = time.perf_counter()
    est, rep = identify_simulation(br._dataset(system, train), library="linear+features", n_init=b.n_init)
    chosen = next(p for p in rep["sweep"] if p["threshold"] == rep["threshold"])
    return {
        "seed": seed,
        "sigma_v": 0.0 if seed is None else sigma,
        "threshold": rep["threshold"],
        "terms": int(np.count_nonzero(est.coef_)),
        "validation_free_run_nrmse_pct": chosen["validation_free_run_nrmse_pct"],
        "sweep": rep["sweep"],
        "ipopt_status": rep["ipopt_status"],
        "wall_s": time.perf_counter() - t0,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=4, help="perturbed runs besides the unperturbed one")
    p.add_argument("--sigma", type=float, default=1e-9, help="the perturbation's standard deviation in V")
    p.add_argument("--results", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    rows = [run(None, args.sigma)] + [run(seed, args.sigma) for seed in range(args.runs)]
    for r in rows:
        print(
            f"seed {r['seed']}: threshold {r['threshold']:g}, {r['terms']} terms, validation free-run NRMSE "
            f"{r['validation_free_run_nrmse_pct']:.3f} % ({r['wall_s']:.0f} s)"
        )
    vals = [r["validation_free_run_nrmse_pct"] for r in rows]
    out = {
        "what": __doc__.split("\n\n")[0],
        "sigma_v": args.sigma,
        "runs": rows,
        "validation_nrmse_pct_min": min(vals),
        "validation_nrmse_pct_max": max(vals),
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(out, indent=2, default=float) + "\n")
    print(f"validation NRMSE {min(vals):.3f}–{max(vals):.3f} % under a {args.sigma:g}-V perturbation")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
