"""Closed-loop excitation of the upright cart-pole (issue 24, item 4): identification NRMSE and NMPC.

The system is the test suite's (``tests/systems/cartpole.py``, not registered in the package). Each
case runs the command line as a user would:

1. ``identify-data`` open loop (it must fail, naming the cause);
2. ``identify-data --closed-loop`` (LQR around the upright equilibrium, am-prbs dither) →
   ``identify --library poly3 --window 1`` → the test NRMSE over 1-s windows (the threshold chosen on
   the validation runs, the test runs used once, for this number);
3. ``track --controller nmpc --surrogate`` on the true plant along a 0.5-m cart step: the largest
   pole angle, the final cart error and the tracking RMSE.

Cases: the test suite's size (2 training runs of 24 s at 0.02 s; seeds 0, 1, 2, medians), the same
at 0.05 s (the midpoint derivative's error grows with the step over the pole's 0.2-s time
constant), and the standard size (8 runs of 2500 samples at 0.02 s, seed 0).

    .venv/bin/python benchmarks/bench_closed_loop_excitation.py [--results PATH]

Prints the table and saves it to benchmarks/results/closed_loop_excitation.json.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

from sindyc_ev.cli import main

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "closed_loop_excitation.json"
SYSTEM = f"{ROOT / 'tests' / 'systems' / 'cartpole.py'}:cartpole"
REFERENCE = "t_s,x_m,theta_rad\n0,0,0\n1,0,0\n1.0001,0.5,0\n6,0.5,0\n"
CASES = {
    "quick, dt 0.02 s": {"dt": "0.02", "size": ["--quick", "--duration", "24"], "seeds": (0, 1, 2)},
    "quick, dt 0.05 s": {"dt": "0.05", "size": ["--quick"], "seeds": (0, 1, 2)},
    "standard, dt 0.02 s": {"dt": "0.02", "size": [], "seeds": (0,)},
}


def _cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def _open_loop(folder: Path) -> dict:
    code, err = _cli(["identify-data", "--system", SYSTEM, "--quick", "--dt", "0.02", "--out", str(folder / "ol")])
    return {"exit": code, "message": err.strip().splitlines()[-1] if err.strip() else ""}


def _one(folder: Path, case: dict, seed: int) -> dict:
    data, ident, track = folder / f"d{seed}", folder / f"i{seed}", folder / f"t{seed}"
    base = ["--system", SYSTEM, "--dt", case["dt"]]
    t0 = time.perf_counter()
    code, err = _cli(["identify-data", *base, *case["size"], "--closed-loop", "--seed", str(seed), "--out", str(data)])
    if code:
        return {"seed": seed, "failed": "identify-data: " + err.strip()}
    loop = json.loads((data / "dataset.json").read_text())["generation"]["closed_loop"]
    argv = ["identify", *base[:2], "--data", str(data), "--library", "poly3", "--window", "1", "--ensemble", "0"]
    code, err = _cli(argv + ["--out", str(ident)])
    if code:
        return {"seed": seed, "failed": "identify: " + err.strip()}
    window = json.loads((ident / "validation.json").read_text())["headline"]["test"]["window"]
    ref = folder / "ref.csv"
    ref.write_text(REFERENCE)
    argv = ["track", *base, "--controller", "nmpc", "--surrogate", str(ident / "surrogate.json"), "--reference"]
    argv += [str(ref), "--horizon", str(round(0.8 / float(case["dt"]))), "--weights", "x_m=1,theta_rad=1"]
    code, err = _cli(argv + ["--no-progress", "--out", str(track)])
    out = {
        "seed": seed,
        "saturation_share_max": loop["saturation_share_max"],
        "test_window_nrmse_pct": {k: 100 * v for k, v in window.items()},
        "test_window_nrmse_max_pct": 100 * max(window.values()),
        "track_exit": code,
    }
    if code == 0:
        with open(track / "closed_loop.csv") as fh:
            rows = list(csv.DictReader(fh))
        metrics = json.loads((track / "metrics.json").read_text())
        out |= {
            "max_abs_theta_rad": max(abs(float(r["theta_rad"])) for r in rows),
            "final_cart_error_m": abs(float(rows[-1]["x_m"]) - 0.5),
            "tracking_rmse_x_m": metrics["tracking_rmse"]["x_m"],
            "constraint_violations": metrics["constraint_violations"],
        }
    else:
        out["track_error"] = err.strip()
    out["wall_s"] = time.perf_counter() - t0
    return out


def _median(runs: list[dict], key: str):
    vals = [r[key] for r in runs if key in r]
    return statistics.median(vals) if vals else None


def run() -> dict:
    results: dict = {
        "system": "tests/systems/cartpole.py:cartpole (upright pole on a cart, force within ±10 N)",
        "target": "identify-data --closed-loop: <= 1 % NRMSE over 1-s windows; NMPC balances and tracks",
        "python": platform.python_version(),
        "cases": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        results["open_loop"] = _open_loop(Path(tmp))
        for name, case in CASES.items():
            runs = [_one(Path(tmp) / f"{name.replace(' ', '_').replace(',', '')}", case, s) for s in case["seeds"]]
            results["cases"][name] = {
                "seeds": list(case["seeds"]),
                "median_test_window_nrmse_max_pct": _median(runs, "test_window_nrmse_max_pct"),
                "median_max_abs_theta_rad": _median(runs, "max_abs_theta_rad"),
                "median_final_cart_error_m": _median(runs, "final_cart_error_m"),
                "runs": runs,
            }
    return results


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args(argv)
    res = run()
    print(f"open loop: exit {res['open_loop']['exit']}: {res['open_loop']['message']}")
    print(f"{'case':<22} {'NRMSE 1-s max %':>16} {'max |theta| rad':>16} {'final cart err m':>17}")
    for name, case in res["cases"].items():
        for r in case["runs"]:
            if "failed" in r:
                print(f"{name:<22} seed {r['seed']}: FAILED {r['failed']}")
        fmt = [case["median_test_window_nrmse_max_pct"], case["median_max_abs_theta_rad"]]
        fmt.append(case["median_final_cart_error_m"])
        cells = [f"{v:.3g}" if v is not None else "-" for v in fmt]
        print(f"{name:<22} {cells[0]:>16} {cells[1]:>16} {cells[2]:>17}")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(res, indent=2) + "\n")
    print(f"saved {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
