"""Every library in every controller (issue 24, item 5): accuracy and closed loop per library.

Two small systems, not registered in the package: two tanks with square-root outflows (defined here) and
the registered pendulum sampled at 0.1 s. Each is identified with every library the toolkit offers —
``linear``, ``poly2``, ``poly3``, ``physics``, ``linear+features`` (the tanks: ``sqrt(h1_m)``,
``sqrt(h2_m)`` and the product the system declares; the pendulum: ``sin(theta_rad)`` as ``--features``
would add it), the Fourier specs ``poly2+fourier1`` and ``linear+fourier2+features``. The threshold is
chosen on a validation run; a separate test run is scored once (mean NRMSE over learned states, 20-step
windows). Then the surrogate's numpy and CasADi steps are compared, and NMPC and LTV-QP track a set
point on the true plant (tanks: fill the lower tank to 2 m, 30 steps, horizon 10; pendulum: bring it from
0.8 rad to rest at 0, 80 steps, horizon 20): tracking RMSE over the
second half of the run, solved steps, median step time.

    .venv/bin/python benchmarks/bench_libraries.py

Prints a table and saves ``benchmarks/results/libraries.json``.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from sindyc_ev import System
from sindyc_ev import smath as sm
from sindyc_ev.closed_loop import run_tracking
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.registry import make_controller
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.identification import SINDyCEstimator
from sindyc_ev.identification.libraries import with_features
from sindyc_ev.identification.metrics import mean_window_nrmse
from sindyc_ev.simulation import simulate
from sindyc_ev.system import FitHints, ProductFeature
from sindyc_ev.systems import make_system

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = ("linear", "poly2", "poly3", "physics", "linear+features", "poly2+fourier1", "linear+fourier2+features")


def _tanks_rhs(x, u, p):
    q1 = 0.5 * sm.smooth_sqrt(x[0], 1e-3)
    return [u[0] - q1, q1 - 0.4 * sm.smooth_sqrt(x[1], 1e-3)]


TANKS = System(
    "tanks",
    [("h1_m", "m"), ("h2_m", "m")],
    [("u_mps", "m/s")],
    _tanks_rhs,
    input_bounds={"u_mps": (0.0, 1.5)},
    state_bounds={"h1_m": (0.0, 8.0), "h2_m": (0.0, 8.0)},
    x0=[1.0, 1.0],
    fit_hints=FitHints(
        product_features=(
            ProductFeature("h1_m h2_m u_mps", (("h1_m", 1), ("h2_m", 1), ("u_mps", 1)), uncentred=("h1_m",)),
            "sqrt(h1_m)",
            "sqrt(h2_m)",
        )
    ),
)
PENDULUM = with_features(make_system("pendulum"), ["sin(theta_rad)"])

CASES = {
    "tanks": dict(
        system=TANKS, dt=0.5, x0=[1.0, 1.0], u=(0.2, 1.2), hold=20, target=("h2_m", 2.0), n=800, steps=30, horizon=10
    ),
    "pendulum": dict(
        system=PENDULUM,
        dt=0.1,
        x0=[0.0, 0.0],
        u=(-4.0, 4.0),
        hold=15,
        target=("theta_rad", 0.0),
        start=[0.8, 0.0],
        n=600,
        steps=80,
        horizon=20,
    ),
}


def _run(case, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(case["n"]) * case["dt"]
    lo, hi = case["u"]
    u = np.repeat(rng.uniform(lo, hi, case["n"] // case["hold"] + 1), case["hold"])[: case["n"], None]
    return simulate(case["system"], t, case["x0"], inputs=u)


def _closed_loop(sur, case, controller):
    name, value = case["target"]
    weights = {name: 1.0, sur.input_names[0]: 0.01}
    cost = TrackingCost(Reference.constant({name: value}, case["steps"] * case["dt"]), weights=weights)
    settings = MPCSettings(horizon_steps=case["horizon"], dt_s=case["dt"])
    ctrl = make_controller(controller, sur, cost, settings).setup()
    start = np.asarray(case.get("start", case["x0"]), float)
    res = run_tracking(ctrl, case["system"], start, progress=False)
    j = case["system"].states.index(name)
    err = res.trajectory.states[:, j] - value
    times = [r.solve_time_s for r in res.records]
    return {
        "rmse": float(np.sqrt(np.mean(err[len(err) // 2 :] ** 2))),  # second half: after the transient
        "solved": int(sum(r.success for r in res.records)),
        "steps": len(res.records),
        "median_step_ms": 1e3 * float(np.median(times)),
    }


def main() -> None:
    rows = []
    for cname, case in CASES.items():
        train, val, test = _run(case, 1), _run(case, 2), _run(case, 3)
        window_s = 20 * case["dt"]
        for lib in LIBRARIES:
            t0 = time.perf_counter()
            est = SINDyCEstimator(library=lib, dt_s=case["dt"], window_s=window_s)
            try:
                est.fit(train, validation=val, system=case["system"])
            except Exception as exc:  # noqa: BLE001 - a library that cannot fit this system is reported as such
                rows.append({"system": cname, "library": lib, "error": f"{type(exc).__name__}: {exc}"[:200]})
                continue
            fit_s = time.perf_counter() - t0
            sur = est.surrogate_
            xs, us = test.states[::10], test.inputs[::10]
            step = sur.casadi_step
            gap = max(float(np.max(np.abs(np.asarray(step(x, u)).ravel() - sur.step(x, u)))) for x, u in zip(xs, us))
            row = {
                "system": cname,
                "library": lib,
                "terms": int(np.count_nonzero(sur.coef)),
                "validation_window_nrmse": float(sur.info["validation_window_nrmse"]),
                "test_window_nrmse": float(mean_window_nrmse(sur, [("test", test)], window_s=window_s)),
                "numpy_casadi_max_diff": gap,
                "fit_s": fit_s,
            }
            for controller in ("nmpc", "ltv"):
                row[controller] = _closed_loop(sur, case, controller)
            rows.append(row)
            print(
                f"{cname:9s} {lib:26s} terms {row['terms']:3d}  val {100 * row['validation_window_nrmse']:7.3f} %  "
                f"test {100 * row['test_window_nrmse']:7.3f} %  |np-ca| {gap:.1e}  "
                f"nmpc rmse {row['nmpc']['rmse']:.4f} ({row['nmpc']['solved']}/{row['nmpc']['steps']}, "
                f"{row['nmpc']['median_step_ms']:.1f} ms)  ltv rmse {row['ltv']['rmse']:.4f} "
                f"({row['ltv']['solved']}/{row['ltv']['steps']}, {row['ltv']['median_step_ms']:.1f} ms)",
                flush=True,
            )
    out = ROOT / "benchmarks" / "results" / "libraries.json"
    out.write_text(
        json.dumps(
            {
                "description": __doc__.split("\n\n")[0],
                "machine": platform.platform(),
                "closed_loop": {k: {"steps": c["steps"], "horizon": c["horizon"]} for k, c in CASES.items()},
                "nrmse": "mean over learned states of the window NRMSE (windows of 20 samples), fraction",
                "rows": rows,
            },
            indent=2,
        )
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
