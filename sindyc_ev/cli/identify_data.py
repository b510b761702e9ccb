"""``sindyc-ev identify-data``: simulate train / validation / test trajectories under designed excitation."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from sindyc_ev.cli._common import add_output, add_system, parse_noise, print_line, record_params, system_of

__all__ = ["register", "run", "add_dataset_args", "add_excitation_args", "check_dataset_args", "dataset_of"]


def add_dataset_args(p: argparse.ArgumentParser) -> None:
    """The dataset options shared by ``identify-data`` and ``identify``."""
    from sindyc_ev.signals import SIGNALS

    add_system(p)
    p.add_argument(
        "--signal",
        choices=[k for k in SIGNALS.names() if "reference" not in SIGNALS.get(k).tags],
        default="am-prbs",
        help="training excitation (default am-prbs; driving: vehicles only)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--dt", type=float, default=None, help="sample interval in s (default 1; a discrete system: its own dt_s)"
    )
    p.add_argument("--n-train", type=int, default=None, help="training trajectories (default: the standard size)")
    p.add_argument("--duration", type=float, default=None, help="length of each training run in s")
    p.add_argument("--amplitude", type=float, default=0.5, help="share of the input range (default 0.5)")
    p.add_argument("--noise", default=None, help="measurement noise, e.g. v_mps=0.05,soc_pct=0.001")
    p.add_argument("--quick", action="store_true", help="small dataset (a few seconds)")
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bounds on the dataset's size (--n-train <= 1000, --duration <= 1e5 s, "
        "1e7 training samples in all)",
    )


def add_excitation_args(p: argparse.ArgumentParser) -> None:
    """``--closed-loop``, ``--x0`` and ``--dwell``: how the runs are excited (``identify-data``)."""
    g = p.add_argument_group("excitation of unstable and integrating plants")
    g.add_argument(
        "--closed-loop",
        action="store_true",
        help="run the plant under a stabilising LQR around --x0 (from its linearisation there, the "
        "input solved for the equilibrium) with the signal as dither on the input, saturated at the "
        "input bounds; the CSVs log dither_NAME and feedback_NAME, dataset.json says closed-loop "
        "(for an upright pendulum, a free cart, a runaway reactor)",
    )
    g.add_argument(
        "--x0",
        default=None,
        metavar="NAME=VALUE,…",
        help="initial state of every run, e.g. theta_rad=0,x_m=0 (others: the system's default); "
        "with --closed-loop the equilibrium the LQR holds (default: the system's default state); "
        "open loop default: drawn from the middle of the bounds",
    )
    g.add_argument(
        "--dwell",
        type=float,
        default=None,
        metavar="S",
        help="hold time of the PRBS / step levels (the dither's with --closed-loop) in s, a multiple "
        "of --dt (default 2 samples); multisine and chirp: it sets their top frequency",
    )


def _excitation_of(args, system) -> dict:
    """``generate_dataset``'s ``x0``, ``min_dwell`` and ``design`` from ``--x0``, ``--dwell`` and
    ``--closed-loop`` (checked: a state inside its bounds, a dwell of whole samples >= 1)."""
    from sindyc_ev.cli._common import check_positive, check_x0_in_bounds, parse_x0
    from sindyc_ev.errors import UsageError

    out: dict = {}
    if getattr(args, "x0", None):
        out["x0"] = parse_x0(args.x0, system, "theta_rad=0")
        check_x0_in_bounds(out["x0"], system)
    dwell = getattr(args, "dwell", None)
    if dwell is not None:
        check_positive(dwell, "--dwell", "the hold time of the signal's levels in s")
        samples = dwell / args.dt
        if round(samples) < 1 or abs(samples - round(samples)) > 1e-6 * max(1.0, samples):
            raise UsageError(
                f"--dwell {dwell:g} s must be a whole number (>= 1) of --dt {args.dt:g} s samples, "
                f"e.g. --dwell {max(1, round(samples)) * args.dt:g}"
            )
        out["min_dwell"] = int(round(samples))
    if getattr(args, "closed_loop", False):
        from sindyc_ev.signals import DEFAULT_EXCITATION, excitation_design
        from sindyc_ev.stabilised_excitation import ClosedLoopExcitation

        if excitation_design(system) is not DEFAULT_EXCITATION:
            raise UsageError(
                f"--closed-loop replaces the excitation design of the system, and {system.name} carries "
                "its own (e.g. a driver that keeps it within its bounds): leave --closed-loop out"
            )
        out["design"] = ClosedLoopExcitation(out.pop("x0", None))
        out["design"].check(system, args.dt)  # an equilibrium the inputs can stabilise, before any run
    return out


def check_dataset_args(args) -> tuple[int, float]:
    """``(n_train, duration_s)`` of the simulated dataset once every size flag is checked.

    ``--dt``, ``--duration`` finite and > 0, ``--n-train`` >= 1 (0 never means "the default":
    leave the flag out), ``--amplitude`` in (0, 1], ``--seed`` >= 0, and the safety bounds of
    :mod:`sindyc_ev.identification.datasets` (``MAX_N_TRAIN``, ``MAX_RUN_DURATION_S``,
    ``MAX_TRAIN_SAMPLES``) unless ``--no-limits``.
    """
    from sindyc_ev.cli._common import check_positive, check_seed, system_dt
    from sindyc_ev.errors import UsageError
    from sindyc_ev.identification.datasets import MAX_N_TRAIN, MAX_RUN_DURATION_S, MAX_TRAIN_SAMPLES, dataset_size

    lifted = getattr(args, "no_limits", False)
    check_positive(args.dt, "--dt", "the sample interval in s")
    args.dt = system_dt(system_of(args), args.dt)
    check_positive(
        args.duration,
        "--duration",
        "the length of each training run in s",
        maximum=None if lifted else MAX_RUN_DURATION_S,
        lift="--no-limits",
    )
    if args.n_train is not None and args.n_train < 1:
        raise UsageError(
            f"--n-train is the number of training runs, an integer >= 1 (leave the flag out for the "
            f"standard size), got {args.n_train}"
        )
    if args.n_train is not None and not lifted and args.n_train > MAX_N_TRAIN:
        raise UsageError(
            f"--n-train {args.n_train} is above the safety bound {MAX_N_TRAIN} training runs (memory "
            "and time grow with it); pass --no-limits to go beyond it"
        )
    if not (math.isfinite(args.amplitude) and 0 < args.amplitude <= 1):
        raise UsageError(f"--amplitude is a share of the input range, in (0, 1], got {args.amplitude:g}")
    check_seed(args.seed, "--seed")
    size = dataset_size(args.quick, args.dt)
    n_train = args.n_train if args.n_train is not None else size["n_train"]
    duration = args.duration if args.duration is not None else size["duration_s"]
    if duration < 2 * args.dt:
        raise UsageError(
            f"--duration {duration:g} s{'' if args.duration is not None else ' (the default)'} must cover "
            f"at least two steps of --dt {args.dt:g} s (three samples); lengthen --duration or shorten "
            "--dt"
        )
    samples = n_train * duration / args.dt
    if not lifted and samples > MAX_TRAIN_SAMPLES:
        raise UsageError(
            f"--n-train {n_train} × --duration {duration:g} s / --dt {args.dt:g} s = {samples:.3g} "
            f"training samples, above the safety bound {MAX_TRAIN_SAMPLES:.0e} (memory grows with "
            "it); pass --no-limits to go beyond it"
        )
    return n_train, duration


def dataset_of(args):
    """Simulate the dataset the arguments describe (the one size definition, ``dataset_size``)."""
    from sindyc_ev.identification.datasets import generate_dataset
    from sindyc_ev.signals import excitation_design

    n_train, duration = check_dataset_args(args)
    system = system_of(args)
    noise = parse_noise(args.noise, system)
    excitation = _excitation_of(args, system)
    # a design with a test cycle (the EV's) drives FTP-75 in the test set, except in a quick run
    design = (
        {"test_cycle": None if args.quick else "ftp75"}
        if "test_cycle" in excitation_design(system).dataset_options and "design" not in excitation
        else {}
    )
    return generate_dataset(
        system,
        signal=args.signal,
        seed=args.seed,
        dt_s=args.dt,
        noise_std=noise,
        n_train=n_train,
        duration_s=duration,
        amplitude=args.amplitude,
        **excitation,
        **design,
    )


def register(sub) -> None:
    p = sub.add_parser(
        "identify-data",
        help="simulate identification datasets",
        description="Simulate train / validation / test trajectories of a system under an "
        "excitation and write them with their metadata (dataset.json) into --out.",
    )
    add_dataset_args(p)
    add_excitation_args(p)
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.identification.datasets import save_dataset
    from sindyc_ev.io import check_output, run_folder

    t0 = time.perf_counter()
    check_dataset_args(args)  # every number, before the output folder is claimed
    _excitation_of(args, system_of(args))
    check_output(args.out, args.force)
    ds = dataset_of(args)
    with run_folder(args.out, force=args.force) as tmp:
        save_dataset(ds, Path(tmp))
        record_params(tmp, ds.system)
    n = {role: len(getattr(ds, role)) for role in ("train", "validation", "test")}
    loop = ds.metadata.get("closed_loop")
    how = (
        f"closed loop (LQR + {args.signal} dither, input saturated on at most "
        f"{100 * loop.get('saturation_share_max', 0.0):.1f} % of a run's samples)"
        if isinstance(loop, dict)
        else args.signal
    )
    print_line(
        f"identify-data: {ds.model_name}, {how}, {ds.n_samples} training samples "
        f"({n['train']} train / {n['validation']} validation / {n['test']} test trajectories) "
        f"-> {args.out} in {time.perf_counter() - t0:.1f} s"
    )
    return 0
