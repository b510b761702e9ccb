"""``sindyc-ev identify``: fit a SINDyC surrogate, validate it by rollout, export it."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ._common import add_output, print_line, record_params
from .identify_data import add_dataset_args, dataset_of

__all__ = ["register", "run"]


def register(sub) -> None:
    from ..identification.libraries import LIBRARIES

    p = sub.add_parser("identify", help="identify a SINDyC surrogate",
                       description="Fit a SINDyC surrogate (pysindy) with a threshold sweep, validate it by "
                                   "RK4 rollouts against the Jacobian linearisation and DMDc, and write "
                                   "surrogate.json, validation.json and plots into --out. The data: a dataset "
                                   "folder (--data, from identify-data) or simulated on the fly.")
    add_dataset_args(p)
    p.add_argument("--library", choices=LIBRARIES.names(), default="poly2")
    p.add_argument("--kind", choices=("continuous", "discrete"), default="continuous")
    p.add_argument("--inputs-linear", action="store_true",
                   help="keep inputs linear (GeneralizedLibrary; no F·v terms)")
    p.add_argument("--data", type=Path, default=None,
                   help="dataset folder from identify-data (default: simulate one)")
    p.add_argument("--window", type=float, default=20.0,
                   help="rollout window of the selection and of the reported NRMSE, in s (default 20)")
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..identification.data import load_dataset
    from ..identification.export import save_surrogate
    from ..identification.pipeline import identify
    from ..identification.plots import plot_pareto, plot_rollout
    from ..io import check_output, run_folder, write_json

    t0 = time.perf_counter()
    check_output(args.out, args.force)
    if args.data is not None:
        system = None
        if args.system is not None:
            from ._common import system_of
            system = system_of(args)
        ds = load_dataset(args.data, system=system)
    else:
        ds = dataset_of(args)
    est, report = identify(ds, library=args.library, kind=args.kind, inputs_linear=args.inputs_linear,
                           window_s=args.window)
    sur = est.surrogate_
    with run_folder(args.out, force=args.force) as tmp:
        save_surrogate(sur, tmp / "surrogate.json")
        record_params(tmp, ds.system)
        write_json(tmp / "validation.json", report)
        plot_pareto(est.sweep_, tmp / "pareto.png", selected=est.threshold_,
                    title=f"{ds.model_name}, {args.library}, {args.kind}")
        for role in ("validation", "test"):
            for name, traj in getattr(ds, role):
                plot_rollout(sur, traj, tmp / f"rollout_{name}.png", title=f"{sur.name} on {name}",
                             window_s=args.window)
    test = report["metrics"]["sindyc"]["test"]["pooled"]["window"]
    line = ", ".join(f"{k} {100 * v['nrmse']:.3f} %" for k, v in test.items())
    print_line(f"identify: {sur.name}, threshold {est.threshold_:g}, {report['fit']['nonzero_terms']} terms, "
               f"fit {est.fit_time_s_:.2f} s; test NRMSE over {args.window:g}-s windows: {line}")
    print_line(f"wrote {args.out}/surrogate.json, validation.json and plots in {time.perf_counter() - t0:.1f} s")
    return 0
