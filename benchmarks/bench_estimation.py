"""Issue 24's estimation targets, measured and saved: offset-free tracking and output feedback.

* **Offset-free** (target: settled within 0.5 % of the set-point step): an exothermic CSTR
  (Arrhenius kinetics, the suite's ``tests/control/test_offset_free.py``, registered nowhere) on a
  17.7-K temperature step, tracked by each QP / LTV controller on a linear SINDyC surrogate fitted
  to it, and by NMPC on the CSTR with a 10 % error in its heat of reaction; without and with
  offset-free MPC (an EKF/UKF estimating the disturbance, measurement noise on both states).
  The offset is the mean temperature error over the last 2 s.
* **Output feedback** (target: tracking RMSE within 1.25 × full-state feedback): a Duffing
  oscillator (``tests/cli/test_track_estimation.py``) through ``sindyc-ev track``, NMPC and LTV-QP,
  full state against the position alone measured (noise 0.01 m) with an EKF/UKF/MHE.

    .venv/bin/python benchmarks/bench_estimation.py

Prints the tables and saves ``benchmarks/results/estimation.json``.
"""

from __future__ import annotations

import contextlib
import io
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.cli import test_track_estimation as duffing_case  # noqa: E402
from tests.control import test_offset_free as cstr_case  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "estimation.json"


def offset_free() -> dict:
    import sindyc_ev as sv

    est = sv.SINDyCEstimator(library="linear", dt_s=cstr_case.DT, window_s=3.0)  # as the suite's fixture
    recs = [cstr_case._record(0), cstr_case._record(1)]
    linear = est.fit(recs, validation=[cstr_case._record(2)], system=cstr_case.cstr).surrogate_
    wrong = cstr_case.cstr.replace_params({**cstr_case.P, "dh": 0.9 * cstr_case.P["dh"]})
    cases = [
        ("qp", "linear SINDyC", linear, "output", "ekf"),
        ("qp", "linear SINDyC", linear, "input", "ekf"),
        ("qp-daqp", "linear SINDyC", linear, "output", "ukf"),
        ("ltv", "linear SINDyC", linear, "output", "ekf"),
        ("nmpc", "CSTR, heat of reaction -10 %", wrong, "output", "ekf"),
    ]
    rows = []
    for controller, what, model, mode, estimator in cases:
        plain, _ = cstr_case._track(controller, model)
        off, res = cstr_case._track(controller, model, mode, estimator)
        rows.append(
            {
                "controller": controller,
                "model": what,
                "offset_free": mode,
                "estimator": estimator,
                "offset_without_k": plain,
                "offset_k": off,
                "offset_pct_of_step": 100 * off / cstr_case.STEP,
                "offset_without_pct_of_step": 100 * plain / cstr_case.STEP,
                "estimation_rmse": res.metrics["estimation_rmse"],
                "meets_target": bool(off < 0.005 * cstr_case.STEP),
            }
        )
        print(
            f"{controller:8s} {what:30s} {mode:6s} {estimator}: offset {plain:.3f} K -> {off:.4f} K "
            f"({100 * off / cstr_case.STEP:.3f} % of the {cstr_case.STEP:.1f} K step)"
        )
    return {"step_k": cstr_case.STEP, "target_pct": 0.5, "cases": rows}


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def output_feedback() -> dict:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        ref = d / "ref.csv"
        ref.write_text("t_s,x_m\n0,0\n2,0\n2.1,1.0\n8,1.0\n")
        for controller, estimators in (("nmpc", ("ekf", "ukf", "mhe")), ("ltv", ("ekf",))):
            full = d / f"{controller}_full"
            with contextlib.redirect_stdout(io.StringIO()):
                assert duffing_case._track(ref, full, controller=controller) == 0
            m_full = _metrics(full)
            for est in estimators:
                out = d / f"{controller}_{est}"
                extra = ["--estimator", est, "--measure", "x", "--meas-noise", "x=0.01"]
                with contextlib.redirect_stdout(io.StringIO()):
                    code = duffing_case._track(ref, out, *extra, controller=controller)
                m = _metrics(out)
                ratio = m["tracking_rmse"]["x_m"] / m_full["tracking_rmse"]["x_m"]
                rows.append(
                    {
                        "controller": controller,
                        "estimator": est,
                        "exit": code,
                        "tracking_rmse_full_state_m": m_full["tracking_rmse"]["x_m"],
                        "tracking_rmse_m": m["tracking_rmse"]["x_m"],
                        "ratio": ratio,
                        "estimation_rmse": m["estimation_rmse"],
                        "meets_target": bool(code == 0 and ratio <= 1.25),
                    }
                )
                print(
                    f"{controller:5s} {est}: RMSE x {m['tracking_rmse']['x_m']:.4f} m against "
                    f"{m_full['tracking_rmse']['x_m']:.4f} m full state ({ratio:.3f} x); estimation RMSE "
                    + ", ".join(f"{k} {v:.4f}" for k, v in m["estimation_rmse"].items())
                )
    return {"target_ratio": 1.25, "measured": "x_m (noise 0.01 m)", "cases": rows}


def main() -> int:
    result = {
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "offset_free": offset_free(),
        "output_feedback": output_feedback(),
    }
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"saved {OUT}")
    ok = all(c["meets_target"] for part in ("offset_free", "output_feedback") for c in result[part]["cases"])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
