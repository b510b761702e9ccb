"""``identify --lags y=NA,u=NB``: the flag, its checks and the dataset in delay coordinates.

Kept apart from :mod:`sindyc_ev.cli.identify` so that the flag's logic is in one place; the model
is :mod:`sindyc_ev.identification.lags` (a discrete surrogate with known shifts).
"""

from __future__ import annotations

from sindyc_ev.errors import UsageError

__all__ = ["add_lags_arg", "check_lags", "lag_dataset", "lag_n_init", "finish_lags"]

#: ``--derivative`` values that are not the plain one-step pairs of a discrete model.
_NOT_ONE_STEP = ("weak", "auto", "smoothed", "savgol", "kalman")


def add_lags_arg(group) -> None:
    group.add_argument(
        "--lags",
        default=None,
        metavar="y=NA,u=NB",
        help="delay coordinates with known shifts (a discrete NARX-style SINDyC): y[k+1] = f(y[k..k-NA+1], "
        "u[k..k-NB+1]) is learned for every logged state, the lag states (h2_v_lag1, u_v_lag1, ...) "
        "are shifted exactly; y = every state, u = every input, or signal names (h2_v=3,u_v=2). "
        "The first max(NA, NB) samples of a record start its free run",
    )


def check_lags(args) -> None:
    """Parse ``--lags`` against the system and refuse the options it cannot go with (before any work);
    sets ``args.lags_spec``, ``--kind discrete`` and the one-step pairs."""
    args.lags_spec = None
    args.lags = getattr(args, "lags", None)
    if not args.lags:
        return  # --kind keeps its default (the system's kind; identify decides)
    if getattr(args, "kind", None) is None:
        args.kind = "discrete"
    from sindyc_ev.cli._common import system_of
    from sindyc_ev.identification.lags import parse_lags

    if args.kind != "discrete":
        raise UsageError(
            "--lags builds a discrete-time model (delay coordinates at the log's step); drop --kind continuous"
        )
    if args.fit == "simulation":
        raise UsageError(
            "--lags with --fit simulation is not implemented: delay coordinates are fitted one-step (their "
            "states are measured samples); drop one of them"
        )
    if args.derivative in _NOT_ONE_STEP:
        raise UsageError(
            f"--lags regresses the measured next sample y[k+1]; --derivative {args.derivative} is a rate "
            "estimate of a continuous model: drop --derivative"
        )
    if args.weak_window is not None:
        raise UsageError("--weak-window is the window of --derivative weak, which --lags does not use; drop it")
    args.derivative = "midpoint"  # the plain one-step pairs of a discrete model
    args.lags_spec = parse_lags(args.lags, system_of(args))
    m = max(args.lags_spec.values())
    if args.init_window is not None and args.init_window < m:
        raise UsageError(
            f"--init-window {args.init_window} is shorter than the largest lag of --lags ({m} samples): the "
            f"first state of a free run holds the {m} samples before it; give --init-window {m} or more"
        )


def lag_dataset(args, ds):
    """The dataset of the logs in delay coordinates (``ds`` itself without ``--lags``)."""
    if not args.lags_spec:
        return ds
    from sindyc_ev.cli._common import print_line
    from sindyc_ev.identification.lags import lagged_dataset, shift_map

    latent = ds.metadata.get("latent", [])
    if latent:
        raise UsageError(
            f"--lags: {', '.join(latent)} has no log column (latent); delay coordinates need every state "
            "measured (use --fit simulation without --lags for latent states)"
        )
    lds = lagged_dataset(ds, args.lags_spec)
    args.lags_base_system = ds.system
    args.shifts = shift_map(ds.system, args.lags_spec)
    print_line(
        f"identify: delay coordinates {args.lags_spec}: learned {', '.join(ds.system.state_names)}; known shifts "
        f"{', '.join(args.shifts)}; initialisation window {max(args.lags_spec.values())} samples"
    )
    return lds


def lag_n_init(args) -> int:
    """``n_init`` of the one-step fit's free runs: ``--init-window`` (default 1); on lagged records 1 is the
    window of max-lag samples itself."""
    if not getattr(args, "lags_spec", None):
        return args.init_window or 1
    m = max(args.lags_spec.values())
    return (args.init_window or m) - (m - 1)


def finish_lags(args, sur, report) -> None:
    """Record the lags in the surrogate's ``info`` and in ``validation.json``."""
    if not getattr(args, "lags_spec", None):
        return
    from sindyc_ev.identification.lags import lag_info

    info = lag_info(args.lags_base_system, args.lags_spec)
    sur.info["lags"] = info
    sur.info["n_init"] = args.init_window or info["n_init"]
    report["lags"] = dict(info, shifts=dict(sur.shifts))
