"""Benchmark of the EPA validation (issue 11): accuracy against the targets, and its speed.

Run::

    .venv/bin/python benchmarks/bench_epa.py [--repeats 3] [--results PATH]

Prints and writes ``benchmarks/results/epa.json``:

* **accuracy**: the full ``validate_epa()`` (default split, leave-one-make-out, per-vehicle
  calibration) — median / p90 absolute errors per procedure against the targets (held-out makes:
  median ≤ 5 %, p90 ≤ 10 %), and the thesis's powertrain on the same table;
* **agreement**: ``drive_trace`` against the project's CasADi inverse dynamics
  ``drive_cycle_exactly`` on the same plant, battery energy, for the first vehicles;
* **speed, side by side in one run** (medians of ``--repeats``): one test driven by ``drive_trace``
  vs ``drive_cycle_exactly`` (the ratio is why the calibration has its own driver), one evaluation of
  every test's energy (``_Fleet.wh_per_km``) vs the per-test loop of ``predict_test``, one fleet fit.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from sindyc_ev.ev.baseline import drive_cycle_exactly
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.epa import load_epa_tests
from sindyc_ev.ev.epa.calibration import (
    FLEET_POWERTRAIN,
    TARGETS,
    THESIS_POWERTRAIN,
    _Fleet,
    battery_energy_wh,
    calibrate,
    drive_trace,
    epa_params,
    predict_test,
    targets_met,
    validate_epa,
)
from sindyc_ev.ev.models import make_model
from sindyc_ev.io import write_json

OUT = Path(__file__).resolve().parent / "results" / "epa.json"


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    tests = [t for t in load_epa_tests() if t.has_energy]

    t0 = time.perf_counter()
    res = validate_epa()
    wall_validate = time.perf_counter() - t0
    summary = dict(res.summary, targets_met=targets_met(res.summary))

    agreement = []
    for t in tests[:6]:
        for cal in (THESIS_POWERTRAIN, FLEET_POWERTRAIN):
            p = epa_params(t, cal)
            model, cycle = make_model("general", p), load_cycle(t.cycle_name)
            ref = drive_cycle_exactly(model, cycle).battery_energy_wh
            ours = battery_energy_wh(p, drive_trace(model, cycle))
            agreement.append(
                {
                    "vehicle": t.vehicle,
                    "procedure": t.procedure,
                    "losses": cal is FLEET_POWERTRAIN,
                    "drive_cycle_exactly_wh": ref,
                    "drive_trace_wh": ours,
                    "difference_pct": 100.0 * (ours / ref - 1.0),
                }
            )

    t = tests[0]
    model, cycle = make_model("general", epa_params(t)), load_cycle(t.cycle_name)
    speed = {
        "drive_trace_s": _median_time(lambda: drive_trace(model, cycle), args.repeats),
        "drive_cycle_exactly_s": _median_time(lambda: drive_cycle_exactly(model, cycle), args.repeats),
    }
    fleet = _Fleet(tests)
    speed["fleet_energy_eval_s"] = _median_time(lambda: fleet.wh_per_km(FLEET_POWERTRAIN), args.repeats)
    speed["per_test_loop_eval_s"] = _median_time(
        lambda: [predict_test(x, FLEET_POWERTRAIN) for x in tests], args.repeats
    )
    speed["fleet_fit_s"] = _median_time(lambda: calibrate(tests), args.repeats)
    speed["drive_ratio"] = speed["drive_cycle_exactly_s"] / speed["drive_trace_s"]
    speed["eval_ratio"] = speed["per_test_loop_eval_s"] / speed["fleet_energy_eval_s"]
    speed["validate_epa_wall_s"] = wall_validate

    print(
        f"EPA validation: {summary['n_tests']} tests, held-out makes {', '.join(summary['heldout_makes'])}; "
        f"targets median <= {TARGETS['median_abs_error_pct']:g} %, p90 <= {TARGETS['p90_abs_error_pct']:g} %"
    )
    print(f"{'':>28} {'UDDS median/p90 [%]':>22} {'Highway median/p90 [%]':>24}")
    for key in ("thesis_powertrain", "calibration", "heldout", "leave_one_make_out", "per_vehicle"):
        s = summary[key]
        print(
            f"{key:>28} {s['udds']['median_abs_error_pct']:>10.2f}/{s['udds']['p90_abs_error_pct']:<11.2f}"
            f" {s['highway']['median_abs_error_pct']:>11.2f}/{s['highway']['p90_abs_error_pct']:<12.2f}"
        )
    print(f"held-out targets met: {summary['targets_met']}")
    worst = max(abs(a["difference_pct"]) for a in agreement)
    print(f"drive_trace vs drive_cycle_exactly: worst energy difference {worst:.3f} % over {len(agreement)} runs")
    print(
        f"one test driven: drive_trace {1e3 * speed['drive_trace_s']:.0f} ms, drive_cycle_exactly "
        f"{1e3 * speed['drive_cycle_exactly_s']:.0f} ms (x{speed['drive_ratio']:.1f}); every test's energy: "
        f"{1e3 * speed['fleet_energy_eval_s']:.1f} ms vectorised vs {1e3 * speed['per_test_loop_eval_s']:.1f} ms "
        f"per-test loop (x{speed['eval_ratio']:.1f}); one fleet fit {speed['fleet_fit_s']:.1f} s; "
        f"validate_epa {wall_validate:.1f} s"
    )
    out = {
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor(),
            "machine": platform.machine(),
        },
        "summary": {
            k: summary[k]
            for k in (
                "thesis_powertrain",
                "thesis_powertrain_all_tests",
                "calibration",
                "heldout",
                "leave_one_make_out",
                "per_vehicle",
                "heldout_makes",
                "targets",
                "targets_met",
                "calibrated_parameters",
                "n_tests",
            )
        },
        "agreement": agreement,
        "speed": speed,
        "repeats": args.repeats,
    }
    write_json(args.results, out)
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
