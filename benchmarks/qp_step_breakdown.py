"""Where a DAQP controller's step goes: each piece of one step timed alone (``timeit``, best of 7 of many
calls, µs), on the step's own QP after 150 closed-loop steps of FTP-75 (general model, its linear and physics
surrogates), for ``qp-daqp`` (interpreted and ``--jit``) and ``ltv`` DAQP (interpreted and ``--jit``).

The pieces repeat the same step, so DAQP's solve here starts from its own optimal working set (no iterations):
the bare solve of a real step is ``bench_qp.py --vs-solver``'s. ``daqp update`` is DAQP's ``update`` with what the
step changes (f and the bounds; LTV also its rows, and on the dense path its Hessian), on the controller's own
model and, beside it, on a fresh model of the same QP (no working set to re-factorise).

    .venv/bin/python benchmarks/qp_step_breakdown.py [--horizons 20,80]

Saves ``benchmarks/results/qp_step_breakdown.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_qp as B  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "qp_step_breakdown.json"
LANES = ("qp-daqp", "qp-daqp jit", "ltv daqp", "ltv daqp jit")


def _us(fn, n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=7)) / n * 1e6


def breakdown(lane, t, k: int = 150) -> dict:
    import daqp

    for i in range(k):
        lane.step(i)
    c, b = lane.ctrl, lane.ctrl.solver
    x, ts = lane.states[k - 1], float(t[k])
    n = 200 if c.lay.h > 40 else 2000
    row = {"step": _us(lambda: c.step(x, ts), n), "cost data": _us(lambda: c.cost.data(ts, x, c._u_prev), n)}
    a, bb, q, lo, up = c._step_data(x, ts)
    row["step data (cost data, model, vectors)"] = _us(lambda: c._step_data(x, ts), n)
    if getattr(c, "_vectors_in_lin", False):  # LTV on DAQP: one call linearises, condenses and forms q, l, u
        row["linearisation call (with the condensing and the vectors)"] = _us(c._lin, n)
    else:
        if hasattr(c, "_lin"):
            row["linearisation call"] = _us(c._lin, n)
        row["vector call"] = _us(c._vector_call, n)
    ltv = not b.lti
    data = {"f": b.cond.f, "bupper": b._bu, "blower": b._bl}
    if ltv:
        data["A"] = b.cond.rows
        if not b._ldp:
            data["H"] = b.cond.hessian
    row["daqp update"] = _us(lambda: b.model.update(**data), n)
    fresh = daqp.Model()
    fresh.setup(
        b.cond.hessian.copy(), b.cond.f.copy(), b.cond.rows.copy(), b._bu.copy(), b._bl.copy(), b._base_sense.copy()
    )
    fresh.soft_weights(*b._weights)
    row["daqp update, fresh model"] = _us(lambda: fresh.update(**data), n)
    row["daqp solve (warm, repeated)"] = _us(b.model.solve, n)
    u, *_ = b.model.solve()
    row["decision vector"] = _us(lambda: b._decided(u), n)
    row["back end solve (all of the above in DAQP)"] = _us(lambda: b.solve(q, lo, up, *((a, bb) if ltv else ())), n)
    res = b.solve(q, lo, up, *((a, bb) if ltv else ()))
    row["record"] = _us(lambda: c._record(ts, 0.0, res, x), n)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", default="20,80")
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    plant, _, plan, road = B.ftp75_case(300)
    models = B.surrogates(plant)
    t = plan.time_s[0] + np.arange(301) * 1.0
    out: dict = {"unit": "µs", "load_average": os.getloadavg(), "horizons": {}}
    for h in (int(v) for v in args.horizons.split(",")):
        rows = {}
        for name in LANES:
            lane = B.make_lanes(h, None, models, plant, plan, road, t, jit=True, only=(name,))[0]
            lane.floors.clear()
            rows[name] = breakdown(lane, t)
            print(f"H = {h} {name}: " + ", ".join(f"{k} {v:.1f}" for k, v in rows[name].items()), flush=True)
        out["horizons"][str(h)] = rows
    B.write_results(args.results, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
