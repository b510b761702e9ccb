"""Measured disturbances previewed, held or ignored, and tracking on a discrete system (issue 24, item 6).

Run::

    .venv/bin/python benchmarks/bench_disturbance_preview.py [--results PATH]

A heated room (``dT/dt = −a (T − T_amb) + b P``, P ≤ 250 W, which holds 20 °C down to 12.5 °C
outside) meets a cold spell of −10 °C from 20 s to 40 s; the ambient temperature is a measured
disturbance. Each controller (H = 20 steps of 0.5 s) runs three ways against the true plant, which
always meets the true ambient: *preview* (the controller reads the ambient over its horizon from the
reference), *hold* (the value measured now, held over the horizon) and *ignore* (the controller is
told the nominal 10 °C throughout). Then the same controllers track a set-point step with a load step
on a discrete mass-spring-damper (the function is the step map, ``System(kind="discrete")``). Prints
the tracking RMSEs and writes ``benchmarks/results/disturbance_preview.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_identification_noise import _git_commit, _versions  # noqa: E402

from sindyc_ev import System  # noqa: E402
from sindyc_ev.closed_loop import reference_disturbance, run_tracking, simulate_closed_loop, time_grid  # noqa: E402
from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost  # noqa: E402
from sindyc_ev.control.qp import DAQPMPC, LTVMPC, OSQPMPC  # noqa: E402
from sindyc_ev.io import write_json  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "disturbance_preview.json"
CONTROLLERS = {"nmpc": NMPC, "ltv": LTVMPC, "qp-osqp": OSQPMPC, "qp-daqp": DAQPMPC}


def _room(x, u, p):
    return [-p["a"] * (x[0] - u[1]) + p["b"] * u[0]]


def _msd(x, u, p):
    dt = 0.1
    return [x[0] + dt * x[1], x[1] + dt * (-p["k"] * x[0] - p["c"] * x[1] + u[0] + u[1])]


def room_study() -> dict:
    room = System(
        "room",
        [("temp_c", "degC")],
        [("heat_w", "W")],
        _room,
        {"a": 0.1, "b": 0.01},
        input_bounds={"heat_w": (0.0, 250.0)},
        state_bounds={"temp_c": (-20.0, 60.0)},
        x0=[20.0],
        disturbances=[("t_amb_c", "degC")],
    )
    t = np.arange(0.0, 60.0 + 1e-9, 0.5)
    ambient = np.where((t > 20.0) & (t < 40.0), -10.0, 10.0)
    true_ref = Reference(t, {"temp_c": np.full(t.size, 20.0), "t_amb_c": ambient})
    told = {
        "preview": (true_ref, True),
        "hold": (true_ref, False),
        "ignore": (Reference(t, {"temp_c": np.full(t.size, 20.0), "t_amb_c": np.full(t.size, 10.0)}), True),
    }
    settings = MPCSettings(horizon_steps=20, dt_s=0.5)
    out = {}
    for name, cls in CONTROLLERS.items():
        row = {}
        for mode, (ref, preview) in told.items():
            cost = TrackingCost(ref, weights={"temp_c": 1.0, "heat_w": 1e-9}, preview_disturbances=preview)
            ctrl = cls(room, cost, settings).setup()
            trace = simulate_closed_loop(
                ctrl,
                room,
                time_grid(0.0, 60.0, None, 0.5),
                room.x0,
                disturbance=reference_disturbance(room, true_ref),
                progress=False,
            )
            err = trace.trajectory.states[1:, 0] - 20.0
            row[mode] = {
                "rmse_k": float(np.sqrt(np.mean(err**2))),
                "fallback_steps": int(trace.log.view("fallback").sum()),
            }
        out[name] = row
        print(
            f"room  {name:8s} RMSE preview {row['preview']['rmse_k']:.3f} K, hold {row['hold']['rmse_k']:.3f} K, "
            f"ignore {row['ignore']['rmse_k']:.3f} K",
            flush=True,
        )
    return out


def discrete_study() -> dict:
    msd = System(
        "msd",
        [("x_m", "m"), ("v_mps", "m/s")],
        [("f_n", "N")],
        _msd,
        {"k": 1.0, "c": 0.5},
        input_bounds={"f_n": (-5.0, 5.0)},
        kind="discrete",
        dt_s=0.1,
        disturbances=[("load_n", "N")],
    )
    t = np.arange(0.0, 8.0 + 1e-9, 0.1)
    ref = Reference(t, {"x_m": np.where(t > 0.5, 1.0, 0.0), "load_n": np.where(t > 4.0, -1.5, 0.0)})
    out = {}
    for name, cls in CONTROLLERS.items():
        ctrl = cls(msd, TrackingCost(ref), MPCSettings(horizon_steps=20, dt_s=0.1)).setup()
        res = run_tracking(ctrl, msd, progress=False)
        m = res.metrics
        out[name] = {
            "rmse_m": m["tracking_rmse"]["x_m"],
            "final_error_m": abs(float(res.trajectory["x_m"][-1]) - 1.0),
            "fallback_steps": m["fallback_steps"],
            "step_time_ms_median": m["step_time_ms"]["median"],
        }
        print(
            f"msd   {name:8s} RMSE {out[name]['rmse_m']:.4f} m, final error {out[name]['final_error_m']:.1e} m, "
            f"{out[name]['fallback_steps']} fallbacks, step median {out[name]['step_time_ms_median']:.2f} ms",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    data = {
        "room_disturbance_preview": room_study(),
        "discrete_msd_tracking": discrete_study(),
        "packages": _versions(),
        "git_commit": _git_commit(),
    }
    write_json(args.results, data)
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
