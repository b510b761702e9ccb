"""How far past its step budgets a closed loop runs, with and without the solvers' own time limits
(issue 24's target: no command more than 2 s past its step budgets in total).

Each controller drives the pendulum (``track``'s loop, :func:`sindyc_ev.closed_loop.run_tracking`)
with a budget of a quarter of its own median free step, so that most steps are over budget. The
overrun of a run is the sum over its steps of ``max(0, step time − budget)``. "limited": the budget
is each solver's time limit (IPOPT's iteration callback, OSQP's and DAQP's ``time_limit``; FATROP
has none, its retries are skipped); "after": the same budget only judged after the solver returned
(the controller is not told it, as before issue 24). Medians over ``--repeats`` runs, side by side.

    .venv/bin/python benchmarks/bench_step_budget.py [--repeats 3] [--steps 60] [--results PATH]

Prints the table and saves it to benchmarks/results/step_budget.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "step_budget.json"

CASES = {  # name: (registry name, MPCSettings overrides)
    "nmpc ipopt": ("nmpc", {"solver": "ipopt"}),
    "nmpc auto (FATROP)": ("nmpc", {"solver": "auto"}),
    "qp-osqp": ("qp-osqp", {}),
    "qp (CVXPY/OSQP)": ("qp", {}),
    "qp-daqp": ("qp-daqp", {}),
    "ltv osqp": ("ltv", {"qp_solver": "osqp"}),
    "ltv daqp": ("ltv", {"qp_solver": "daqp"}),
}


def _run(case, steps, budget, limited):
    from sindyc_ev.closed_loop import run_tracking
    from sindyc_ev.control import MPCSettings, Reference, TrackingCost
    from sindyc_ev.control.registry import make_controller
    from sindyc_ev.identification.baselines import JacobianBaseline
    from sindyc_ev.systems import make_system

    pend = make_system("pendulum")
    name, extra = CASES[case]
    dt = 0.05
    model = pend if name in ("nmpc", "ltv") else JacobianBaseline(pend, np.zeros(2), np.zeros(1), dt_s=dt)
    t_end = steps * dt
    cost = TrackingCost(Reference(np.array([0.0, t_end / 2, t_end]), {"theta_rad": np.array([0.0, 0.8, 0.8])}))
    ctrl = make_controller(name, model, cost, MPCSettings(horizon_steps=60, dt_s=dt, **extra)).setup()
    if not limited:
        ctrl.set_step_budget = lambda b: ctrl  # the loop judges the budget; the solver is not told it
    res = run_tracking(ctrl, pend, progress=False, step_budget_s=budget)
    times = res.log.view("solve_time_s")
    over = float(np.maximum(0.0, times - budget).sum()) if budget is not None else 0.0
    return {
        "median_step_ms": float(np.median(times) * 1e3),
        "overrun_s": over,
        "timeouts": int(res.metrics["faults"]["timeout_budget"]),
        "steps": int(res.metrics["steps"]),
        "wall_s": float(res.metrics["total_wall_s"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args()
    rows = []
    for case in CASES:
        free = _run(case, args.steps, None, True)
        budget = 0.25 * free["median_step_ms"] / 1e3
        runs = {"limited": [], "after": []}
        for _ in range(args.repeats):  # interleaved, so that a change of the machine's load hits both
            for kind in runs:
                runs[kind].append(_run(case, args.steps, budget, kind == "limited"))
        row = {"case": case, "free_median_step_ms": free["median_step_ms"], "budget_ms": budget * 1e3}
        for kind, rs in runs.items():
            row[f"{kind}_overrun_s"] = statistics.median(r["overrun_s"] for r in rs)
            row[f"{kind}_median_step_ms"] = statistics.median(r["median_step_ms"] for r in rs)
            row[f"{kind}_timeouts"] = statistics.median(r["timeouts"] for r in rs)
        row["steps"] = args.steps
        rows.append(row)
        print(
            f"{case:20s} free {row['free_median_step_ms']:7.2f} ms, budget {row['budget_ms']:6.2f} ms: overrun "
            f"{row['limited_overrun_s']:.3f} s limited vs {row['after_overrun_s']:.3f} s after "
            f"(median step {row['limited_median_step_ms']:.2f} vs {row['after_median_step_ms']:.2f} ms; "
            f"timeouts {row['limited_timeouts']:g} / {row['after_timeouts']:g} of {args.steps})",
            flush=True,
        )
    out = {
        "target": "no command runs more than 2 s past its step budgets in total (issue 24)",
        "machine": platform.platform(),
        "repeats": args.repeats,
        "rows": rows,
        "worst_limited_overrun_s": max(r["limited_overrun_s"] for r in rows),
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(out, indent=2) + "\n")
    print(f"worst overrun with the solvers' limits: {out['worst_limited_overrun_s']:.3f} s; wrote {args.results}")


if __name__ == "__main__":
    main()
