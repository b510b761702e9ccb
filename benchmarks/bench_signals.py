"""How long a command takes to end after SIGTERM / SIGINT, mid-solve (issue 25's target: 2 s).

Each case starts ``sindyc-ev`` in a subprocess, waits until the command is past its checks and
inside its closed loop (its output lock has existed for a few seconds), sends the signal and
measures the time to the exit; it checks the exit code (143 / 130) and that nothing is left in
the working folder. Cases: NMPC in ``track`` (SIGTERM, SIGINT), NMPC in ``mpc`` (SIGTERM), a
parallel campaign on joblib and on a local Dask cluster, an identify sweep (SIGTERM). Medians over ``--repeats`` runs.

    .venv/bin/python benchmarks/bench_signals.py [--repeats 3] [--results PATH]

Prints the table and saves it to benchmarks/results/signals.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "signals.json"


def _reference(folder: Path) -> Path:
    ref = folder / "ref.csv"
    ref.write_text("t_s,theta_rad\n" + "".join(f"{i / 10:.1f},{0.5 if (i // 50) % 2 else 0}\n" for i in range(30_001)))
    return ref


def _track_nmpc(folder: Path) -> list[str]:
    """NMPC on the pendulum along the long reference: a closed loop of a minute or more."""
    ref = str(_reference(folder))
    return [
        "track",
        "--model",
        "pendulum",
        "--controller",
        "nmpc",
        "--reference",
        ref,
        "--dt",
        "0.1",
        "--no-progress",
        "--out",
        "out",
    ]


_CAMPAIGN = ["campaign", "--controllers", "ltv", "--scenarios", "40", "--quick", "--no-plots"]
_CLUSTER: dict = {}


def _dask_cluster() -> str:
    """The address of a local Dask cluster in its own process (started once, stopped at exit)."""
    if "address" not in _CLUSTER:
        import atexit

        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "import time; from distributed import LocalCluster; "
                "c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None); "
                "print(c.scheduler_address, flush=True); time.sleep(3600)",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        atexit.register(proc.kill)
        _CLUSTER["address"] = proc.stdout.readline().strip()
    return _CLUSTER["address"]


CASES = {
    "track nmpc, SIGTERM": (
        _track_nmpc,
        signal.SIGTERM,
        143,
        "out",
        3.0,
    ),
    "track nmpc, SIGINT": (
        _track_nmpc,
        signal.SIGINT,
        130,
        "out",
        3.0,
    ),
    "mpc nmpc, SIGTERM": (
        lambda d: ["mpc", "--controller", "nmpc", "--no-progress", "--out", "out"],
        signal.SIGTERM,
        143,
        "out",
        3.0,  # the plan takes about 1 s, the whole FTP-75 closed loop about 5 s on a quiet machine
    ),
    "identify sweep, SIGTERM": (
        lambda d: ["identify", "--no-limits", "--n-train", "40", "--out", "out"],
        signal.SIGTERM,
        143,
        "out",
        3.0,
    ),
    "campaign --dask, SIGTERM": (
        lambda d: [*_CAMPAIGN, "--dask", _dask_cluster(), "--out", "out"],
        signal.SIGTERM,
        143,
        "out",
        15.0,
    ),
    "campaign --jobs 2, SIGTERM": (
        lambda d: [*_CAMPAIGN, "--jobs", "2", "--out", "out"],
        signal.SIGTERM,
        143,
        "out",
        15.0,
    ),
}


def run_case(argv_of, signum, code, name, wait_s) -> dict:
    with tempfile.TemporaryDirectory() as inputs, tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)  # the working folder: must be empty after the signal
        argv = argv_of(Path(inputs))
        proc = subprocess.Popen(
            [sys.executable, "-m", "sindyc_ev", *argv],
            cwd=d,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        seen = None
        while True:
            if proc.poll() is not None:
                raise SystemExit(f"{argv[0]} ended before the signal: {proc.communicate()[1][-500:]}")
            if (d / f".{name}.lock").exists():
                seen = seen or time.monotonic()
                if time.monotonic() - seen > wait_s:
                    break
            time.sleep(0.1)
        sent = time.monotonic()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
        took = time.monotonic() - sent
        left = sorted(p.name for p in d.iterdir())
        return {"seconds": took, "exit": proc.returncode, "expected_exit": code, "left_behind": left}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--results", type=Path, default=OUT)
    args = ap.parse_args()
    rows = {}
    for label, (argv_of, signum, code, name, wait_s) in CASES.items():
        runs = [run_case(argv_of, signum, code, name, wait_s) for _ in range(args.repeats)]
        secs = [r["seconds"] for r in runs]
        ok = all(r["exit"] == code and not r["left_behind"] for r in runs)
        rows[label] = {
            "median_s": statistics.median(secs),
            "max_s": max(secs),
            "runs": runs,
            "exit_and_cleanup_ok": ok,
            "within_2_s": max(secs) <= 2.0,
        }
        print(
            f"{label:30s} median {statistics.median(secs):5.2f} s  max {max(secs):5.2f} s  "
            f"{'ok' if ok else 'WRONG EXIT OR LEFTOVERS'}{'' if max(secs) <= 2.0 else '  (over 2 s)'}"
        )
    result = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_avg": os.getloadavg(),
        },
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "cases": rows,
    }
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(result, indent=2) + "\n")
    print(f"saved {args.results}")
    if not all(r["exit_and_cleanup_ok"] for r in rows.values()):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
