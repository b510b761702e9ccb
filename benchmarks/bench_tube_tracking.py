"""``ltv`` against ``ltv-robust`` (the toolkit's tube on a tracking cost, :mod:`sindyc_ev.control.tube`)
on a tank whose level is driven against its 20-cm top by a biased prediction model (issue 24, item 5).

Two mismatches, each with the plant's records for the one-step error bound (max over 4 held-out
records of random inflow over its whole range 0–4: the bound holds only on the inputs it saw) and a closed loop of 80 steps of
0.5 s from 12 cm:

``leak``   the plant has an unmodelled inflow of 1 cm/s (an additive bias), set point on the top;
``gain``   the model's inflow gain is 0.7 of the plant's (a multiplicative bias), set point 19.5 cm
           plus a 1-cm sine (the reference crosses the top twice a period).

A last row per case takes its bound from records whose inflow stays <= 2.5: with a mismatch that grows
with the input, a bound measured on a narrower envelope than the loop's does not hold.

Reported per case and controller: the plant's highest level, samples above the top by more than
1e-3 cm (the QP's tolerance), the tracking RMSE against the reference clipped to the top (what a
controller that keeps the limit can reach) and against the raw reference, the median step time.

    .venv/bin/python benchmarks/bench_tube_tracking.py [--results PATH]

Prints the table and saves it to benchmarks/results/tube_tracking.json.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "tube_tracking.json"
TOP_CM, DT_S, STEPS, HORIZON = 20.0, 0.5, 80, 15


def _tank(name, k, leak_in):
    from sindyc_ev import System

    return System(
        name,
        states=[("level_cm", "cm")],
        inputs=[("inflow", "-")],
        rhs=lambda x, u, p: [p["k"] * u[0] - p["a"] * x[0] + p["leak_in"]],
        params={"k": k, "a": 0.1, "leak_in": leak_in},
        input_bounds={"inflow": (0.0, 4.0)},
        state_bounds={"level_cm": (0.0, TOP_CM)},
        x0=[12.0],
    )


CASES = {  # name: (plant (k, leak), model (k, leak), reference(t))
    "leak": ((1.0, 1.0), (1.0, 0.0), lambda t: np.full_like(t, TOP_CM)),
    "gain": ((1.0, 0.0), (0.7, 0.0), lambda t: 19.5 + np.sin(2 * np.pi * t / 20.0)),
}


def _records(plant, seed=1, n=4, steps=60, max_inflow=4.0):
    from sindyc_ev.simulation import Trajectory
    from sindyc_ev.system import rk4

    rng = np.random.default_rng(seed)
    out = []
    for r in range(n):
        x = np.array([rng.uniform(2.0, 18.0)])
        xs, us = [x], []
        for _ in range(steps):
            u = np.array([rng.uniform(0.0, max_inflow)])
            x = rk4(plant.rhs, x[None], u[None], DT_S / 10, 10)[0]
            xs.append(x)
            us.append(u)
        us.append(us[-1])
        t = DT_S * np.arange(steps + 1)
        out.append(Trajectory(f"rec{r}", plant.state_names, plant.input_names, t, np.array(xs), np.array(us)))
    return out


def run_case(name):
    from sindyc_ev.closed_loop import run_tracking
    from sindyc_ev.control.costs import Reference, TrackingCost
    from sindyc_ev.control.registry import make_controller
    from sindyc_ev.control.settings import MPCSettings
    from sindyc_ev.control.tube import TubeErrorBound, TubeTrackingCost, error_bound_from_trajectories

    (pk, pl), (mk, ml), ref_fn = CASES[name]
    plant, model = _tank("plant", pk, pl), _tank("model", mk, ml)
    t = np.linspace(0.0, STEPS * DT_S, 4 * STEPS + 1)
    ref = Reference(t, {"level_cm": ref_fn(t)})
    records = _records(plant)
    bound = error_bound_from_trajectories(model, records, DT_S, source="4 held-out plant records")
    narrow = error_bound_from_trajectories(
        model, _records(plant, max_inflow=2.5), DT_S, source="4 held-out plant records, inflow <= 2.5"
    )
    pts = (np.vstack([r.states for r in records]), np.vstack([r.inputs for r in records]))
    settings = MPCSettings(horizon_steps=HORIZON, dt_s=DT_S, tol=1e-7, qp_solver="osqp")
    rows = {}
    for label, controller, cost in (
        ("ltv", "ltv", TrackingCost(ref)),
        ("ltv-robust (zero bound)", "ltv-robust", TubeTrackingCost(TrackingCost(ref), TubeErrorBound.zero(model))),
        ("ltv-robust", "ltv-robust", TubeTrackingCost(TrackingCost(ref), bound, points=pts)),
        ("ltv-robust (records u<=2.5)", "ltv-robust", TubeTrackingCost(TrackingCost(ref), narrow, points=pts)),
    ):
        ctrl = make_controller(controller, model, cost, settings).setup()
        res = run_tracking(ctrl, plant, np.array([12.0]), progress=False)
        tr = res.trajectory
        lvl = tr.states[:, 0]
        r = ref.at("level_cm", tr.time_s)
        rows[label] = {
            "max_level_cm": float(lvl.max()),
            "samples_above_top": int(np.sum(lvl > TOP_CM + 1e-3)),
            "samples": int(lvl.size),
            "rmse_to_clipped_reference_cm": float(np.sqrt(np.mean((lvl - np.minimum(r, TOP_CM)) ** 2))),
            "rmse_to_reference_cm": float(np.sqrt(np.mean((lvl - r) ** 2))),
            "step_median_ms": float(res.metrics["step_time_ms"]["median"]),
            "fallback_steps": int(res.metrics["fallback_steps"]),
            "tube_margin_stage1_cm": (cost.info()["tube_margins"]["level_cm"][0] if hasattr(cost, "info") else None),
            "tube_margin_stageH_cm": (cost.info()["tube_margins"]["level_cm"][-1] if hasattr(cost, "info") else None),
        }
    return {"error_bound": bound.as_dict(), "error_bound_narrow_records": narrow.as_dict(), "controllers": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    out = {
        "what": "ltv vs ltv-robust on a tank driven against its top by a biased model (bench_tube_tracking.py)",
        "top_cm": TOP_CM,
        "dt_s": DT_S,
        "steps": STEPS,
        "horizon_steps": HORIZON,
        "machine": platform.platform(),
        "cases": {},
    }
    for name in CASES:
        out["cases"][name] = c = run_case(name)
        print(f"{name}: one-step error bound {c['error_bound']['one_step']['level_cm']:.4g} cm")
        print(f"  {'controller':28s} {'max cm':>8s} {'above':>6s} {'RMSE clip':>10s} {'RMSE ref':>9s} {'ms':>6s}")
        for label, r in c["controllers"].items():
            print(
                f"  {label:28s} {r['max_level_cm']:8.3f} {r['samples_above_top']:6d} "
                f"{r['rmse_to_clipped_reference_cm']:10.3f} {r['rmse_to_reference_cm']:9.3f} {r['step_median_ms']:6.2f}"
            )
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
