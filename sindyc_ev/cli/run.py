"""``sindyc-ev run``: the whole study in one command (identification, plan, closed loops, report)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from sindyc_ev.cli._common import show_progress
from sindyc_ev.errors import SindycEvError

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    """Run ``sindyc-ev run`` for parsed ``args``; returns the exit code."""
    from sindyc_ev.ev.config import load_config
    from sindyc_ev.ev.study import run_study
    from sindyc_ev.io import check_output
    from sindyc_ev.parallel import check_jobs

    t0 = time.perf_counter()
    check_jobs(args.jobs, "--jobs")
    out = check_output(args.out, args.force)  # fail before any work
    base = None
    if args.vehicle is not None:
        from sindyc_ev.ev.epa import vehicle_params

        base = vehicle_params(args.vehicle)
    settings = list(args.settings) + ([f"planner.stops={args.stops}"] if args.stops else [])
    cfg = load_config(args.config, settings, base_params=base, params_file=args.params)
    if args.quick:
        cfg = cfg.with_quick(True)
    print(
        f"sindyc-ev run: {cfg.study.model} model on {cfg.study.cycle}"
        f"{f' (first {cfg.cycle_duration_s:g} s)' if cfg.cycle_duration_s else ''}, "
        f"{'quick' if cfg.study.quick else 'full'} study, controllers "
        f"{', '.join(cfg.controllers.names)} -> {out}"
    )
    extra = (
        (["--vehicle", args.vehicle] if args.vehicle else [])
        + (["--stops", args.stops] if args.stops else [])
        + (["--params", str(args.params)] if args.params else [])
        + [a for s in args.settings for a in ("--set", s)]
    )
    command = shlex.join(
        ["sindyc-ev", "run"]
        + (["--config", str(args.config)] if args.config else [])
        + extra
        + ["--out", str(out)]
        + (["--quick"] if args.quick else [])
        + (["--force"] if args.force else [])
        + ([] if args.jobs == -1 else ["--jobs", str(args.jobs)])
    )
    try:
        summary = run_study(
            cfg, out, force=args.force, progress=show_progress(args), echo=print, command=command, jobs=args.jobs
        )
    except KeyboardInterrupt as exc:
        import signal

        from sindyc_ev.cli import Terminated
        from sindyc_ev.io import signal_received

        if isinstance(exc, Terminated) or signal_received() == signal.SIGTERM:
            raise  # main reports SIGTERM (exit 143)
        print(
            f"sindyc-ev run: interrupted after {time.perf_counter() - t0:.1f} s; nothing was written "
            f"to {out}" + (" (the previous run there is intact)" if out.exists() else ""),
            file=sys.stderr,
        )
        return 130
    except SindycEvError as exc:  # a failed stage: the study writes nothing; main says so
        exc.args = (f"the study failed after {time.perf_counter() - t0:.1f} s: {exc}",) + exc.args[1:]
        raise
    print(
        f"wrote {out}/report.html, report.md, summary.json, config.toml and every stage's artefacts; "
        f"total {time.perf_counter() - t0:.1f} s"
    )
    if summary.get("failed_runs"):
        print(
            f"sindyc-ev run: FAILED — closed loop(s) {', '.join(summary['failed_runs'])} failed their health "
            "criteria (summary.json: roads[].metrics[].health); exit 1",
            file=sys.stderr,
        )
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``run`` to an argparse sub-parsers object."""
    r = subparsers.add_parser(
        "run",
        help="the whole study: identification, plan, closed loops, report",
        description="Generate identification data, fit the SINDyC surrogates (with validation), plan "
        "the trip (IPOPT), run the low-level controllers in closed loop on the nominal and "
        "perturbed roads, and write report.html (self-contained), report.md, summary.json, "
        "config.toml and every artefact into --out. The folder appears only if the whole "
        "study succeeds.",
    )
    r.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML configuration (default: the built-in one, `sindyc-ev config --default`)",
    )
    r.add_argument("--out", type=Path, default=Path("runs/study"), help="output folder (default runs/study)")
    r.add_argument(
        "--quick",
        action="store_true",
        help="quick study: the cycle's first [study] quick_duration_s, small identification "
        "data and sweep (under a minute)",
    )
    r.add_argument("--force", action="store_true", help="replace an existing output folder")
    r.add_argument(
        "--jobs",
        type=int,
        default=-1,
        metavar="N",
        help="worker processes for the stages and closed loops (default -1: one per core; 1: all in "
        "this process, one after the other, with progress bars); every result is the same for any N, "
        "only the wall times differ",
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument(
        "--stops",
        choices=("creep", "hold"),
        default=None,
        help="what the speed band allows at the cycle's stops (same as --set planner.stops=...; "
        "default: the configuration's, creep)",
    )
    g = r.add_argument_group("parameters (layers, each over the one before: --vehicle, --config, --params, --set)")
    g.add_argument(
        "--vehicle",
        default=None,
        metavar="NAME",
        help="an EPA-tested vehicle as the base parameters (`sindyc-ev list vehicles`)",
    )
    g.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="parameter file ([vehicle], [battery], [thermal], [rbatt], [smoothing], [powertrain])",
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        dest="settings",
        metavar="SECTION.KEY=VALUE",
        help="set any configuration key, e.g. --set vehicle.mass_kg=1600 --set planner.min_soc_pct=20 (repeatable)",
    )
    r.set_defaults(func=run)
