"""``sindyc-ev simulate``: the thesis's model tests, or any system under an excitation signal."""

from __future__ import annotations

import argparse
import time

from sindyc_ev.cli._common import add_output, add_system, parse_x0, print_line, record_params, system_of

__all__ = ["register", "run"]


def register(sub) -> None:
    from sindyc_ev.ev.model_tests import SCENARIOS
    from sindyc_ev.signals import SIGNALS

    p = sub.add_parser(
        "simulate",
        help="run a thesis model test, or a system under an excitation",
        description="Simulate one of the thesis's model tests (--scenario), or any system "
        "(--model / --system) under an excitation signal, and write "
        "trajectory.csv, summary.json and trajectory.png into --out.",
    )
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default=None, help="a thesis model test")
    add_system(p, default=None)
    p.add_argument(
        "--signal",
        choices=[k for k in SIGNALS.names() if k != "cycle"],
        default="am-prbs",
        help="excitation of --model / --system (default am-prbs)",
    )
    p.add_argument("--duration", type=float, default=600.0, help="length in s (default 600)")
    p.add_argument(
        "--dt", type=float, default=None, help="sample interval in s (default 1; a discrete system: its own dt_s)"
    )
    p.add_argument("--amplitude", type=float, default=0.5, help="share of the input range (default 0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--x0", default=None, help="initial state, e.g. x_m=0.5,v_mps=0 (others: the default)")
    p.add_argument(
        "--power",
        choices=("eq5", "simulink"),
        default="eq5",
        help="--scenario: battery power reading, eq. (5) as written (default) or the thesis's "
        "Simulink blocks, which scale it by m/m_e",
    )
    p.add_argument(
        "--method",
        choices=("rk4", "adaptive"),
        default="rk4",
        help="fixed-step RK4 with sub-steps (default) or adaptive solve_ivp",
    )
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bound on the samples of a run (--duration / --dt <= 1e7)",
    )
    add_output(p)
    p.set_defaults(func=run)


def _check_numbers(args) -> None:
    """``--duration`` and ``--dt`` finite and > 0, at most ``MAX_TRAIN_SAMPLES`` samples (unless
    ``--no-limits``), ``--amplitude`` in (0, 1], ``--seed`` >= 0."""
    import math

    from sindyc_ev.cli._common import check_positive, check_seed
    from sindyc_ev.errors import UsageError
    from sindyc_ev.identification.datasets import MAX_TRAIN_SAMPLES

    check_positive(args.duration, "--duration", "the length of the run in s")
    check_positive(args.dt, "--dt", "the sample interval in s")
    from sindyc_ev.cli._common import system_dt

    args.dt = system_dt(system_of(args), args.dt)
    if args.duration < 2 * args.dt:
        raise UsageError(
            f"--duration {args.duration:g} s must cover at least two steps of --dt {args.dt:g} s (three "
            "samples); lengthen --duration or shorten --dt"
        )
    samples = args.duration / args.dt
    if samples > MAX_TRAIN_SAMPLES and not args.no_limits:
        raise UsageError(
            f"--duration {args.duration:g} s / --dt {args.dt:g} s = {samples:.3g} samples, above the "
            f"safety bound {MAX_TRAIN_SAMPLES:.0e} (memory grows with it); pass --no-limits to go "
            "beyond it"
        )
    if not (math.isfinite(args.amplitude) and 0 < args.amplitude <= 1):
        raise UsageError(f"--amplitude is a share of the input range, in (0, 1], got {args.amplitude:g}")
    check_seed(args.seed, "--seed")


def _excited(args):
    from sindyc_ev.errors import UsageError
    from sindyc_ev.signals import excite

    system = system_of(args)
    x0 = parse_x0(args.x0, system, "x_m=0.5") if args.x0 else None
    try:
        traj = excite(
            system, args.signal, duration_s=args.duration, dt_s=args.dt, seed=args.seed, amplitude=args.amplitude, x0=x0
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    return system, traj


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.errors import UsageError
    from sindyc_ev.io import check_output, run_folder, write_json
    from sindyc_ev.plots import plot_states, plot_trajectory
    from sindyc_ev.simulation import summary_dict

    t0 = time.perf_counter()
    if (args.scenario is None) == (args.model is None and args.system is None):
        raise UsageError("give either --scenario (a thesis model test) or --model / --system with --signal")
    if args.scenario is None:
        _check_numbers(args)
    check_output(args.out, args.force)
    if args.scenario is not None:
        from sindyc_ev.ev.model_tests import run_scenario

        traj, scen = run_scenario(args.scenario, power_reading=args.power, method=args.method)
        system = None
    else:
        system, traj = _excited(args)
        scen = None
    with run_folder(args.out, force=args.force) as tmp:
        traj.to_csv(tmp / "trajectory.csv")
        summary = summary_dict(traj)
        if scen is not None:
            summary.update(
                {
                    "scenario": scen.name,
                    "thesis_section": scen.section,
                    "power_reading": args.power,
                    "thesis_reported_soc_pct": scen.reported_soc_pct,
                }
            )
            if scen.reported_soc_pct is not None:
                summary["soc_difference_pp"] = traj.final()["soc_pct"] - scen.reported_soc_pct
            plot_trajectory(
                traj, tmp / "trajectory.png", title=f"{scen.name} ({scen.model} model, power reading {args.power})"
            )
        else:
            summary.update(
                {"system": system.name, "units": system.units, "excitation": traj.metadata.get("excitation")}
            )
            plot_states(traj, system.units, tmp / "trajectory.png", title=f"{system.name} under {args.signal}")
        write_json(tmp / "summary.json", summary)
        if system is not None:
            record_params(tmp, system)
    final = traj.final()
    line = ", ".join(f"{k} = {v:.4f}" for k, v in final.items())
    name = scen.name if scen is not None else system.name
    print_line(
        f"{name}: {line} at t = {traj.time_s[-1]:.0f} s"
        + (f" (thesis: soc_pct = {scen.reported_soc_pct})" if scen is not None and scen.reported_soc_pct else "")
    )
    print_line(f"wrote {args.out}/trajectory.csv, summary.json, trajectory.png in {time.perf_counter() - t0:.2f} s")
    return 0
