"""``sindyc-ev identify-data``: simulate train / validation / test trajectories under designed excitation."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from sindyc_ev.cli._common import add_output, add_system, parse_noise, print_line, record_params, system_of

__all__ = ["register", "run", "add_dataset_args", "check_dataset_args", "dataset_of"]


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
    # a design with a test cycle (the EV's) drives FTP-75 in the test set, except in a quick run
    design = (
        {"test_cycle": None if args.quick else "ftp75"}
        if "test_cycle" in excitation_design(system).dataset_options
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
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.identification.datasets import save_dataset
    from sindyc_ev.io import check_output, run_folder

    t0 = time.perf_counter()
    check_dataset_args(args)  # every number, before the output folder is claimed
    check_output(args.out, args.force)
    ds = dataset_of(args)
    with run_folder(args.out, force=args.force) as tmp:
        save_dataset(ds, Path(tmp))
        record_params(tmp, ds.system)
    n = {role: len(getattr(ds, role)) for role in ("train", "validation", "test")}
    print_line(
        f"identify-data: {ds.model_name}, {args.signal}, {ds.n_samples} training samples "
        f"({n['train']} train / {n['validation']} validation / {n['test']} test trajectories) "
        f"-> {args.out} in {time.perf_counter() - t0:.1f} s"
    )
    return 0
