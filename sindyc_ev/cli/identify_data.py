"""``sindyc-ev identify-data``: simulate train / validation / test trajectories under designed excitation."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ._common import add_output, add_system, parse_noise, print_line, record_params, system_of

__all__ = ["register", "run", "add_dataset_args", "dataset_of"]


def add_dataset_args(p: argparse.ArgumentParser) -> None:
    """The dataset options shared by ``identify-data`` and ``identify``."""
    from ..signals import SIGNALS

    add_system(p)
    p.add_argument("--signal", choices=[k for k in SIGNALS.names() if "reference" not in SIGNALS.get(k).tags],
                   default="am-prbs", help="training excitation (default am-prbs; driving: vehicles only)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--dt", type=float, default=1.0, help="sample interval in s (default 1)")
    p.add_argument("--n-train", type=int, default=None, help="training trajectories (default: the standard size)")
    p.add_argument("--duration", type=float, default=None, help="length of each training run in s")
    p.add_argument("--amplitude", type=float, default=0.5, help="share of the input range (default 0.5)")
    p.add_argument("--noise", default=None, help="measurement noise, e.g. v_mps=0.05,soc_pct=0.001")
    p.add_argument("--quick", action="store_true", help="small dataset (a few seconds)")


def dataset_of(args):
    """Simulate the dataset the arguments describe (the one size definition, ``dataset_size``)."""
    from ..errors import UsageError
    from ..identification.data import dataset_size, generate_dataset

    system = system_of(args)
    noise = parse_noise(args.noise, system)
    if not args.dt > 0:
        raise UsageError(f"--dt must be > 0, got {args.dt}")
    size = dataset_size(args.quick, args.dt)
    n_train = args.n_train if args.n_train is not None else size["n_train"]
    duration = args.duration if args.duration is not None else size["duration_s"]
    if n_train < 1 or not duration > 0:
        raise UsageError(f"--n-train must be >= 1 and --duration > 0; got {n_train} and {duration}")
    return generate_dataset(system, signal=args.signal, seed=args.seed, dt_s=args.dt, noise_std=noise,
                            n_train=n_train, duration_s=duration, amplitude=args.amplitude,
                            test_cycle=None if args.quick else "ftp75")


def register(sub) -> None:
    p = sub.add_parser("identify-data", help="simulate identification datasets",
                       description="Simulate train / validation / test trajectories of a system under an "
                                   "excitation and write them with their metadata (dataset.json) into --out.")
    add_dataset_args(p)
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..identification.data import save_dataset
    from ..io import check_output, run_folder

    t0 = time.perf_counter()
    check_output(args.out, args.force)
    ds = dataset_of(args)
    with run_folder(args.out, force=args.force) as tmp:
        save_dataset(ds, Path(tmp))
        record_params(tmp, ds.system)
    n = {role: len(getattr(ds, role)) for role in ("train", "validation", "test")}
    print_line(f"identify-data: {ds.model_name}, {args.signal}, {ds.n_samples} training samples "
               f"({n['train']} train / {n['validation']} validation / {n['test']} test trajectories) "
               f"-> {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
