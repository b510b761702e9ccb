"""``sindyc-ev evaluate``: score a surrogate's free run on a test log (the benchmarks' figure).

The surrogate is simulated once over the whole log under its logged inputs, started
from the log's first ``--init-window`` samples only (latent initial states are
fitted on them, :func:`~sindyc_ev.identification.evaluation.estimate_x0`), and its
outputs are scored on the samples after that window. Writes ``metrics.json``,
``prediction.csv`` and ``evaluation.png`` into ``--out``; a free run that diverges
is written, marked (``"diverged": true``) and ends the command with exit code 1.

A surrogate in delay coordinates (``identify --lags``) reads the log's own signals (its lag states
are built from them) and needs an initialisation window of at least its largest lag (the default).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sindyc_ev.cli._common import add_output, print_line

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a surrogate's free run on a test log",
        description="Simulate a surrogate (surrogate.json from identify) over a CSV log from "
        "its first --init-window samples and score the outputs after them: "
        "metrics.json (rmse per output in its unit, nrmse_pct, fit_pct, n_init, "
        "diverged), prediction.csv and evaluation.png in --out.",
    )
    p.add_argument("--surrogate", type=Path, required=True, metavar="S.json", help="a surrogate.json")
    p.add_argument(
        "--csv",
        type=Path,
        required=True,
        metavar="TEST.csv",
        help="the test log (columns as for identify --csv; latent states need no column)",
    )
    p.add_argument(
        "--init-window",
        type=int,
        default=None,
        metavar="N",
        help="samples given to the model to start (not scored; latent states are estimated from "
        "them only); default 1 (the first sample), the largest lag for a surrogate of identify "
        "--lags (which refuses fewer); the Cascaded Tanks benchmark uses 5, EMPS 20",
    )
    p.add_argument(
        "--columns", default=None, metavar="NAME=CSVCOL,...", help="map signals to CSV columns, as for identify"
    )
    add_output(p)
    p.set_defaults(func=run)


def _read(args, sur):
    from sindyc_ev.errors import DataError, UsageError
    from sindyc_ev.identification.lags import base_system, lags_of
    from sindyc_ev.identification.logs import parse_columns, read_log

    lagged = lags_of(sur) is not None
    system = base_system(sur) if lagged else sur
    if args.init_window is None:
        args.init_window = int(lags_of(sur)["n_init"]) if lagged else 1
    [traj] = read_log(args.csv, system, columns=parse_columns(args.columns, system), latent=True)
    if abs((traj.time_s[1] - traj.time_s[0]) - sur.dt_s) > 1e-6 * sur.dt_s:
        raise DataError(
            f"{args.csv}: its step is {traj.time_s[1] - traj.time_s[0]:g} s, the surrogate's "
            f"{sur.dt_s:g} s; resample the log onto the surrogate's step"
        )
    missing = [s for s in traj.metadata["latent"] if s not in sur.info.get("latent_states", ())]
    if missing:
        raise DataError(
            f"{args.csv}: no column for {', '.join(missing)}, measured when the surrogate was fitted; "
            "name it with --columns"
        )
    if lagged and args.init_window < int(lags_of(sur)["n_init"]):
        m = int(lags_of(sur)["n_init"])
        raise UsageError(
            f"--init-window {args.init_window} is shorter than the largest lag of {args.surrogate} ({m} samples): "
            f"its first state holds the {m} samples before the free run; give --init-window {m} or more"
        )
    if not 1 <= args.init_window < traj.time_s.size:
        raise UsageError(
            f"--init-window must be 1 to {traj.time_s.size - 1} samples for a log of "
            f"{traj.time_s.size}, got {args.init_window}"
        )
    return traj


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sindyc_ev.identification.evaluation import FREE_RUN_DEFINITION, free_run, latent_states, output_metrics
    from sindyc_ev.identification.export import load_surrogate
    from sindyc_ev.identification.lags import lagged_free_run, lags_of
    from sindyc_ev.io import atomic_write_text, check_output, run_folder, write_json
    from sindyc_ev.plots.evaluation import plot_evaluation

    t0 = time.perf_counter()
    check_output(args.out, args.force)
    sur = load_surrogate(args.surrogate)
    traj = _read(args, sur)
    n = int(args.init_window)
    hidden = latent_states(sur)
    units = dict(zip(sur.state_names, sur.state_units)) | dict(zip(sur.input_names, sur.input_units))
    if lags_of(sur) is not None:  # delay coordinates: the log's signals are the outputs
        outputs = list(traj.state_names)
        x_hat = lagged_free_run(sur, traj, n_init=n)
    else:
        outputs = [s for s in sur.state_names if s not in hidden]
        x_hat = free_run(sur, traj, n_init=n)
    idx = [sur.state_names.index(s) for s in outputs]
    y = traj.states[:, [list(traj.state_names).index(s) for s in outputs]]
    metrics = output_metrics(y, x_hat[:, idx], outputs, [units[s] for s in outputs], n_init=n)
    metrics.update(
        {
            "surrogate": str(args.surrogate),
            "log": str(args.csv),
            "latent_states": list(hidden),
            "definition": FREE_RUN_DEFINITION,
        }
    )
    cols = {"t_s": traj.time_s}
    for s in outputs:
        cols[s], cols[f"{s}_sim"] = traj[s], x_hat[:, sur.state_names.index(s)]
    for s in hidden:
        cols[f"{s}_sim"] = x_hat[:, sur.state_names.index(s)]
    table = np.column_stack(list(cols.values()))
    with run_folder(args.out, force=args.force) as tmp:
        write_json(tmp / "metrics.json", metrics)
        atomic_write_text(
            tmp / "prediction.csv",
            ",".join(cols) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in table),
        )
        plot_evaluation(
            traj.time_s,
            traj.inputs,
            traj.input_names,
            {s: traj[s] for s in outputs},
            {s: cols[f"{s}_sim"] for s in outputs},
            {s: cols[f"{s}_sim"] for s in hidden},
            units,
            tmp / "evaluation.png",
            n_init=n,
            title=f"{sur.name} on {Path(args.csv).name}",
        )
    if metrics["diverged"]:
        print(
            f"sindyc-ev evaluate: error: the free run of {sur.name} DIVERGES on {args.csv} (written, marked "
            f'"diverged": true, in {args.out}/metrics.json)',
            file=sys.stderr,
            flush=True,
        )
        return 1
    shown = ", ".join(
        f"{s} RMSE {metrics['rmse'][s]:.4g} {units[s]} (NRMSE {metrics['nrmse_pct'][s]:.2f} %, "
        f"fit {metrics['fit_pct'][s]:.1f} %)"
        for s in outputs
    )
    print_line(f"evaluate: {sur.name} on {args.csv}, free run from {n} sample(s): {shown}")
    print_line(f"wrote {args.out}/metrics.json, prediction.csv and evaluation.png in {time.perf_counter() - t0:.1f} s")
    return 0
