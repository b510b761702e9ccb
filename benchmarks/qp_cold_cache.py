"""LTV-QP on DAQP with warm and with emptied caches: each lane's closed loop alone (FTP-75's first ``--duration`` s,
H = 20), once as it is and once with an 8-MB array summed after every step (more than the 1 MB of L2 cache per core
of the project's machine), today's lanes (interpreted and ``--jit``) against the same lanes at ``--before``.

The compiled fused call (linearisation, condensing and vectors) is unrolled over the stages, so its machine code is
large; this shows how much more its step depends on warm caches than the interpreted one's (``docs/control.md``,
"Where a step's time goes").

    .venv/bin/python benchmarks/qp_cold_cache.py [--repeats 3] [--duration 300]

Saves ``benchmarks/results/qp_cold_cache.json``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_qp as B  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "qp_cold_cache.json"
LANES = ("ltv daqp jit", "ltv daqp")
THRASH_BYTES = 8_000_000


class _Thrash:
    """Sums a large array after each step (a lane's "floor" slot): the next step finds its caches empty."""

    def __init__(self, big):
        self.big, self.times = big, []

    def __call__(self, rec) -> None:
        self.big.sum()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--before", default=B.VS_SOLVER_BEFORE)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    plant, _, plan, road = B.ftp75_case(args.duration)
    models = B.surrogates(plant)
    n = int(args.duration)
    t = plan.time_s[0] + np.arange(n + 1) * 1.0
    big = np.ones(THRASH_BYTES // 8)
    runs: dict = {}
    for _ in range(args.repeats):
        for cold in (False, True):
            for name in LANES + tuple(f"before {x}" for x in LANES):
                if name.startswith("before "):
                    lane = B.before_lanes(args.before, 20, models, plant, plan, road, t, only=(name,))[0]
                else:
                    lane = B.make_lanes(20, None, models, plant, plan, road, t, jit=True, only=(name,))[0]
                lane.floors.clear()
                if cold:
                    lane.floors.append(_Thrash(big))
                B.run_lockstep([lane], n)
                runs.setdefault(f"{name}, {'cold' if cold else 'warm'}", []).append(float(np.median(lane.times)) * 1e3)
    rows: dict = {}
    for name in LANES:
        for state in ("warm", "cold"):
            now, before = runs[f"{name}, {state}"], runs[f"before {name}, {state}"]
            rows[f"{name}, {state}"] = {
                "step_ms_median": statistics.median(now),
                "before_step_ms_median": statistics.median(before),
                "step_vs_before": statistics.median(a / b for a, b in zip(now, before)),
            }
            r = rows[f"{name}, {state}"]
            print(
                f"{name:14s} {state}: step {r['step_ms_median']:.3f} ms, before {r['before_step_ms_median']:.3f} ms, "
                f"{r['step_vs_before']:.2f}x before",
                flush=True,
            )
    out = {
        "benchmark": "LTV-QP on DAQP, warm and emptied caches (qp_cold_cache.py)",
        "horizon": 20,
        "duration_s": args.duration,
        "repeats": args.repeats,
        "before": args.before,
        "thrash_bytes": THRASH_BYTES,
        "load_average": os.getloadavg(),
        "lanes": rows,
    }
    B.write_results(args.results, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
