"""``sindyc-ev identify``: fit a SINDyC surrogate, validate it by rollout, export it.

The data come from one of three places: CSV logs of a real system (``--csv``, read by
:mod:`sindyc_ev.identification.logs`), a dataset folder (``--data``, from
``identify-data``), or a dataset simulated on the fly (neither).

The selected model is judged before anything is written: if its validation error
(the window NRMSE of a learned state on the validation set) exceeds
``--max-validation-nrmse`` (default 10 %), the command says which state and how
large, writes nothing and exits with code 1 (a result judged bad, not bad input).

On logs (``--csv``) the model is chosen and judged on its *free run* over each
validation record (:mod:`sindyc_ev.identification.evaluation`): it is refused when
that diverges, is no better than the record's mean held constant, or exceeds
``--max-validation-nrmse``. Windows and weak-form blocks default to a number of
samples of the log's step (:data:`LOG_WINDOW_SAMPLES`, :data:`LOG_WEAK_SAMPLES`),
shortened to fit the held-out records. With ``--refit-all`` (the default when
``--test`` is given) the selected model is refitted on the whole training record
(training and validation blocks): the one-step fit at its threshold, the simulation-error
fit on the terms chosen on validation (no further pruning).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sindyc_ev.cli._common import add_no_plots, add_output, print_line, record_params, show_progress
from sindyc_ev.cli.identify_data import add_dataset_args, dataset_of
from sindyc_ev.cli.identify_lags import add_lags_arg, check_lags, finish_lags, lag_dataset, lag_n_init

__all__ = ["register", "run", "validation_errors", "check_validation"]

#: Default of ``--max-validation-nrmse``, in percent.
DEFAULT_MAX_VALIDATION_NRMSE_PCT = 10.0
#: Defaults of ``--window`` and ``--weak-window`` for simulated data, in s.
DEFAULT_WINDOW_S, DEFAULT_WEAK_WINDOW_S = 20.0, 10.0
#: ``--starts``'s default: 1, and more while no start's chosen fit has converged, up to this many in all (the
#: value of :data:`~sindyc_ev.identification.simulation_error.MAX_STARTS_UNCONVERGED`, kept here so that
#: ``--help`` does not import the fit).
MAX_STARTS_UNCONVERGED = 4
#: The most starts ``--starts`` takes (each one a whole sweep of the simulation-error fit).
MAX_STARTS = 100

#: Defaults of ``--window`` and ``--weak-window`` on logs, in samples of the log's step.
LOG_WINDOW_SAMPLES, LOG_WEAK_SAMPLES = 20, 10

#: Options that only describe a simulated dataset: refused with --csv (they would be ignored).
_SIMULATION_ONLY = (("quick", "--quick"), ("noise", "--noise"), ("n_train", "--n-train"), ("duration", "--duration"))
#: Options that only describe how logs are read: refused without --csv.
_LOG_ONLY = (
    ("validation", "--validation"),
    ("test", "--test"),
    ("columns", "--columns"),
    ("resample", "--resample"),
    ("max_gap", "--max-gap"),
    ("refit_all", "--refit-all"),
    ("init_window", "--init-window"),
    ("lags", "--lags"),
)


def register(sub) -> None:
    from sindyc_ev.identification.libraries import LIBRARIES

    p = sub.add_parser(
        "identify",
        help="identify a SINDyC surrogate",
        description="Fit a SINDyC surrogate (pysindy) with a threshold sweep, validate it by "
        "RK4 rollouts against the Jacobian linearisation and DMDc, and write "
        "surrogate.json, validation.json and plots into --out. The data: CSV logs "
        "of your own system (--csv), a dataset folder (--data, from identify-data) "
        "or simulated on the fly. With --csv, --dt is the logs' step (default: "
        "their median step).",
    )
    add_dataset_args(p)
    p.set_defaults(dt=None)  # simulated data: 1 s; logs: their own (median) step
    from sindyc_ev.identification.libraries import library_argument

    p.add_argument(
        "--library",
        type=library_argument,
        default=None,
        metavar="SPEC",
        help=f"{', '.join(LIBRARIES.names())}, or BASE[+fourierN][+features] (BASE linear or poly2..poly4, "
        "N = 1..9 Fourier frequencies of the scaled variables, features: the system's declared features "
        "and --features), e.g. poly2+fourier2; default poly2 (with --fit simulation: linear+features when "
        "the system declares features, else linear)",
    )
    p.add_argument(
        "--features",
        type=_features_argument,
        default=None,
        metavar="LIST",
        help="features added to a library with features (linear+features, physics, ...+features), e.g. "
        "'sqrt(h1_v),h1_v*u_v,exp(-x/2)': names of states and inputs, numbers, + - * / ^ and the "
        "functions of sindyc_ev.smath (sqrt, exp, log, sin, cos, tanh, smooth_sqrt(x, width), ...); "
        "parsed, never executed (without --library: poly2+features, linear+features with --fit simulation)",
    )
    p.add_argument(
        "--kind",
        choices=("continuous", "discrete"),
        default=None,
        help="surrogate kind (default: discrete for a discrete system or with --lags, else continuous)",
    )
    p.add_argument("--inputs-linear", action="store_true", help="keep inputs linear (GeneralizedLibrary; no F·v terms)")
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--data", type=Path, default=None, help="dataset folder from identify-data (default: simulate one)"
    )
    src.add_argument(
        "--csv",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="training logs: CSV files with a header row, e.g. t_s,v_mps,soc_pct,f_acc_n,f_brake_n "
        "(units recognised from the names: speed_kmh, v_mph, soc as a fraction, ...; a "
        "kinematic state such as s_m is integrated from its rate when missing)",
    )
    logs = p.add_argument_group('logs (with --csv; see docs/identification.md, "Your own logs")')
    logs.add_argument(
        "--validation",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="validation logs (default: carved from the --csv logs, whole logs or contiguous blocks)",
    )
    logs.add_argument(
        "--test",
        type=Path,
        nargs="+",
        default=None,
        metavar="FILE",
        help="held-out test logs (default: carved from the --csv logs too)",
    )
    logs.add_argument(
        "--columns",
        default=None,
        metavar="NAME=CSVCOL,...",
        help="map signals to CSV columns, e.g. v_mps=speed,t_s=time (append :UNIT to give a "
        "column's unit, e.g. v_mps=GPS speed:kmh)",
    )
    logs.add_argument(
        "--resample",
        action="store_true",
        help="resample irregular logs onto a uniform grid of step --dt (states linear, inputs "
        "held), split at gaps longer than --max-gap",
    )
    logs.add_argument(
        "--max-gap",
        type=float,
        default=None,
        metavar="S",
        help="with --resample: a longer step splits the log instead of being bridged (default 5 x dt)",
    )
    add_lags_arg(logs)
    p.add_argument(
        "--derivative",
        choices=("data", "midpoint", "weak", "auto", "smoothed", "savgol", "kalman"),
        default=None,
        help="regression targets: data (the default: decided from a noise estimate of each learned "
        "state, recorded in validation.json: midpoint when clean, weak when noisy; see "
        "benchmarks/bench_identification_noise.py), held-input midpoint pairs, their weak "
        "(integral) form over --weak-window seconds, auto (the better of the two on "
        "validation), or pysindy's smoothed sample-wise rates",
    )
    p.add_argument(
        "--allow-ill-conditioned",
        action="store_true",
        help="fit a library that is rank-deficient on the training data instead of refusing it; "
        "the warning and the condition number are kept in validation.json and the summary",
    )
    p.add_argument(
        "--weak-window",
        type=float,
        default=None,
        help="window of --derivative weak, in s (default 10 s; with --csv "
        f"{LOG_WEAK_SAMPLES} samples of the log's step)",
    )
    p.add_argument(
        "--selection",
        choices=("window", "window+full", "full"),
        default=None,
        help="threshold score on validation: --window windows (default for simulated data), "
        "windows and whole runs, or the free run of each whole validation record "
        "(full, the default with --csv)",
    )
    p.add_argument(
        "--ensemble",
        type=int,
        default=0,
        help="bagged models for the coefficients' spread and inclusion probabilities in "
        "validation.json (default 0: none; the closed-form standard errors of the selected terms, "
        "'uncertainty', are always there)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="the one-step fit: joblib worker processes of the sweep and ensemble (default 1); --fit simulation: "
        "threads of the NLP's shooting segments, the same numbers for any count (default: every core); -1: all cores",
    )
    p.add_argument(
        "--dask",
        default=None,
        metavar="ADDRESS",
        help="run the sweep's scoring and the ensemble on this Dask scheduler (e.g. tcp://host:8786; trusted clusters only)",
    )
    p.add_argument(
        "--window",
        type=float,
        default=None,
        help="rollout window of the window NRMSE, in s (default 20 s; with --csv "
        f"{LOG_WINDOW_SAMPLES} samples of the log's step, shortened to fit the held-out records)",
    )
    p.add_argument(
        "--fit",
        choices=("one-step", "simulation"),
        default=None,
        help="one-step: regress measured rates (pysindy); simulation: fit the coefficients and the "
        "latent initial states on the free-run output error (CasADi + IPOPT, multiple "
        "shooting). A state without a log column is latent with --fit simulation, and by default "
        "for a data-only system (rhs=None), which then fits by simulation; for a system with "
        "equations a missing column stays an error unless --fit simulation is given",
    )
    p.add_argument(
        "--starts",
        type=int,
        default=None,
        metavar="K",
        help="with --fit simulation: run the sweep from K starts (the latent states' first estimate as it is, "
        "then perturbed by 1 %% of its range) and keep the start whose model scores best on the validation "
        "free run: the output-error NLP is not convex (K times the time). Default: 1, and more, up to "
        f"{MAX_STARTS_UNCONVERGED} in all, while no start's chosen fit has converged in IPOPT",
    )
    p.add_argument(
        "--jit",
        action="store_true",
        help="with --fit simulation: compile the NLP's functions with the system's C compiler, the same "
        "numbers; kept on disk (~/.cache/sindyc_ev/codegen, or $SINDYC_EV_CACHE_DIR) so a second fit of "
        "the same problem compiles nothing",
    )
    logs.add_argument(
        "--init-window",
        type=int,
        default=None,
        metavar="N",
        help="samples that start the free run of a held-out record (latent states are fitted on "
        "them; default 1, 5 with latent states)",
    )
    logs.add_argument(
        "--refit-all",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="after selection, refit the chosen model on the whole training record (training "
        "and validation blocks; default: on when --test is given)",
    )
    p.add_argument(
        "--max-validation-nrmse",
        type=_percent,
        default=None,
        metavar="PCT",
        help="fail (exit 1, nothing written) when a learned state's validation NRMSE over "
        f"--window windows exceeds PCT %% (default {DEFAULT_MAX_VALIDATION_NRMSE_PCT:g}; "
        "'inf' disables the check); with --csv, when given, the free-run NRMSE of each "
        "validation record too (a free run that diverges or is no better than the record's "
        "mean always fails)",
    )
    add_output(p)
    add_no_plots(p)
    p.set_defaults(func=run)


def _features_argument(text: str) -> list:
    """``--features``: the syntax checked at once (the names once the system is known)."""
    from sindyc_ev.identification.expressions import ExpressionError, parse_list

    try:
        return [t for t, _ in parse_list(text)]
    except ExpressionError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _check_features(args) -> None:
    """``--features`` before any work: a library with features, and (when the system is named by
    --model / --system) names of its states and inputs."""
    if not args.features:
        return
    from sindyc_ev.errors import UsageError
    from sindyc_ev.identification.libraries import parse_library, with_features

    if args.library is None:  # features asked for: the default library with features
        args.library = "linear+features" if args.fit == "simulation" else "poly2+features"
    if not parse_library(args.library).products:
        raise UsageError(
            f"--features adds features to a library with features; --library {args.library} has none: use "
            "--library linear+features (or physics, poly2+features, ...)"
        )
    if args.data is None or args.system is not None:
        from sindyc_ev.cli._common import system_of

        with_features(system_of(args), args.features)


def _with_features(args, ds):
    """The dataset whose system also declares ``--features``."""
    if not args.features:
        return ds
    from dataclasses import replace

    from sindyc_ev.identification.libraries import with_features

    system = ds.system
    if system is None:
        from sindyc_ev.systems import make_system

        system = make_system(ds.model_name, None)
    return replace(ds, system=with_features(system, args.features))


def _percent(text: str) -> float:
    """A threshold in percent: a number > 0, or ``inf``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a percentage such as 10 or 'inf', got {text!r}") from None
    if not value > 0:  # also refuses NaN
        raise argparse.ArgumentTypeError(f"must be > 0 (or 'inf' to disable the check), got {text!r}")
    return value


def _nrmse(value) -> float:
    """An NRMSE entry: a number, or a metrics dict ``{"nrmse": ...}``."""
    return float(value["nrmse"] if isinstance(value, dict) else value)


def validation_errors(report: dict) -> tuple[dict, str]:
    """The selected model's window NRMSE per learned state on the validation set, and what it is.

    With a per-trajectory ``headline`` in the report, the mean over validation trajectories
    (``metrics.sindyc.validation.mean.window``) when the report has it; otherwise the pooled
    validation set (``metrics.sindyc.validation.pooled.window``).
    """
    val = report["metrics"]["sindyc"]["validation"]
    mean = val.get("mean")
    if "headline" in report and isinstance(mean, dict) and mean.get("window"):
        return {k: _nrmse(v) for k, v in mean["window"].items()}, "mean over validation trajectories"
    return {k: _nrmse(v) for k, v in val["pooled"]["window"].items()}, "pooled validation set"


def check_validation(report: dict, max_pct: float) -> str | None:
    """The reason the selected model is judged bad (a state's validation NRMSE above ``max_pct`` %), or None."""
    errors, what = validation_errors(report)
    bad = {k: v for k, v in errors.items() if not 100.0 * v <= max_pct}  # NaN and inf are bad
    if not bad or max_pct == float("inf"):
        return None
    window = report.get("window_s", 20.0)
    listed = ", ".join(f"{k} {100.0 * v:.3g} %" for k, v in bad.items())
    return (
        f"the selected model's validation error is above --max-validation-nrmse {max_pct:g} %: {listed} "
        f"(NRMSE over {window:g}-s windows, {what}); the surrogate would mislead a controller. Use cleaner "
        "or richer data, another library, or pass --max-validation-nrmse inf to write it anyway"
    )


def _free_run_summary(report: dict) -> str:
    """The free-run RMSE per output on the test records, in the outputs' units (logs only)."""
    fr = report.get("free_run", {}).get("test")
    if not fr:
        return ""
    parts = []
    for label, m in fr.items():
        if m["diverged"]:
            parts.append(f"{label}: DIVERGED")
            continue
        parts.append(
            f"{label}: "
            + ", ".join(
                f"{k} {v:.4g} {m['unit'][k]} (fit {m['fit_pct'][k]:.1f} %)".replace("  ", " ")
                for k, v in m["rmse"].items()
            )
        )
    return "; test free-run RMSE " + "; ".join(parts)


def _summary(report: dict) -> str:
    """The test errors of the summary line: the per-trajectory headline when the report has one."""
    headline = report.get("headline")
    if isinstance(headline, dict) and isinstance(headline.get("test"), dict) and headline["test"].get("window"):
        window = headline["test"]["window"]
        what = "mean over test trajectories"
    else:
        window = report["metrics"]["sindyc"]["test"]["pooled"]["window"]
        what = "pooled test set"
    line = ", ".join(f"{k} {100 * _nrmse(v):.3f} %" for k, v in window.items())
    return f"test NRMSE over {report.get('window_s', 20.0):g}-s windows ({what}): {line}"


def _derivative_summary(report: dict) -> str:
    """The regression targets and how they were chosen, e.g. ``derivative weak (noise estimate:
    soc_pct noise/step 0.37)``."""
    d = report["derivative"]
    if d["chosen_by"] == "noise estimate":
        noise = d["noise"]
        worst = max(noise, key=lambda n: noise[n]["ratio"]) if noise else None
        detail = f": {worst} noise/step {noise[worst]['ratio']:.2g}, σ {noise[worst]['sigma']:.2g} {noise[worst]['unit']}".rstrip()
        return f"derivative {d['method']} (noise estimate{detail if worst else ''})"
    return f"derivative {d['method']} ({d['chosen_by']})"


def _feature_notes(report: dict) -> list[str]:
    """Lines of the summary on features scaled or without a coefficient (validation.json ``fit``)."""
    fit = (
        report.get("fit") if isinstance(report.get("fit"), dict) else {"feature_scaling": report.get("feature_scaling")}
    )
    notes = []
    if fit.get("feature_scaling"):
        shown = ", ".join(f"{k} (gain {v:.3g})" for k, v in fit["feature_scaling"].items())
        notes.append(f"features scaled to unit RMS before the fit (none dropped): {shown}")
    if fit.get("zero_features"):
        notes.append(
            "features identically zero on the training data (no coefficient): " + ", ".join(fit["zero_features"])
        )
    return notes


def _given(value) -> bool:
    """A flag was given: its value is neither None nor False (0 and 0.0 are given values)."""
    return value is not None and value is not False


def _check_sources(args) -> None:
    """Refuse options that the chosen data source would silently ignore."""
    from sindyc_ev.errors import UsageError

    for source, flag, extra in ((args.csv, "--csv logs", ()), (args.data, "a --data folder", (("dt", "--dt"),))):
        if source is None:
            continue
        given = [flag for dest, flag in _SIMULATION_ONLY + extra if _given(getattr(args, dest))]
        if given:
            raise UsageError(f"{', '.join(given)} describe(s) simulated data; they do not apply to {flag}")
    if args.csv is None:
        given = [flag for dest, flag in _LOG_ONLY if _given(getattr(args, dest))]
        if given:
            raise UsageError(f"{', '.join(given)} appl(y/ies) to logs: give them with --csv FILE ...")


def _check_numbers(args) -> None:
    """``--window``, ``--weak-window`` finite and > 0, ``--ensemble`` >= 0; for simulated data (neither
    ``--csv`` nor ``--data``) the dataset's flags (:func:`~.identify_data.check_dataset_args`, ``--dt``
    1 s by default). ``--dt`` and ``--max-gap`` of logs are checked where the logs are read."""
    from sindyc_ev.cli._common import check_positive
    from sindyc_ev.cli.identify_data import check_dataset_args
    from sindyc_ev.errors import UsageError
    from sindyc_ev.parallel import check_jobs

    check_positive(args.window, "--window", "the rollout window in s")
    check_positive(args.weak_window, "--weak-window", "the window of --derivative weak in s")
    if args.csv is None:
        args.window = DEFAULT_WINDOW_S if args.window is None else args.window
        args.weak_window = DEFAULT_WEAK_WINDOW_S if args.weak_window is None else args.weak_window
        args.selection = args.selection or "window"
    if args.ensemble < 0:
        raise UsageError(f"--ensemble is the number of bagged models, an integer >= 0 (0: none), got {args.ensemble}")
    if args.starts is not None and (args.starts < 1 or args.starts > MAX_STARTS):
        raise UsageError(
            f"--starts is the number of starts of --fit simulation, from 1 to {MAX_STARTS}, got {args.starts}"
        )
    if args.jobs is not None:
        check_jobs(args.jobs, "--jobs")
    if args.csv is None and args.data is None:
        check_dataset_args(args)  # --dt: 1 s by default, a discrete system's own step
    elif args.csv is not None:
        check_positive(args.dt, "--dt", "the logs' sample step in s")
        check_positive(args.max_gap, "--max-gap", "the longest step --resample bridges, in s")


def _check_held_out(args) -> None:
    """Refuse a --test or --validation log that is also a training log (or both): a model scored on
    the data it was fitted or selected on reads better than it is."""
    from sindyc_ev.errors import UsageError

    def resolved(paths):
        return {Path(p).resolve(): p for p in (paths or [])}

    train, val, test = resolved(args.csv), resolved(args.validation), resolved(args.test)
    for flag, held, other, other_flag in (
        ("--test", test, train, "--csv"),
        ("--validation", val, train, "--csv"),
        ("--test", test, val, "--validation"),
    ):
        both = sorted(str(held[p]) for p in held.keys() & other.keys())
        if both:
            raise UsageError(
                f"{flag} {both[0]} is also a {other_flag} log: a model scored on data it was fitted or "
                f"selected on reads better than it is; give {flag} a held-out log"
            )


def _safe_file_stem(name: str) -> str:
    """A trajectory's name as a file name inside the run folder (no separator, no leading dot)."""
    import re

    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)).lstrip(".")
    return stem[:80] or "trajectory"


def _log_dataset(args):
    """The dataset of ``--csv`` logs, every file read and checked; notes on stdout, warnings on stderr."""
    from sindyc_ev.cli._common import system_of
    from sindyc_ev.identification.logs import check_windows, dataset_from_logs, parse_columns

    _check_held_out(args)
    system = system_of(args)
    ds = dataset_from_logs(
        args.csv,
        system,
        validation=args.validation,
        test=args.test,
        columns=parse_columns(args.columns, system),
        dt_s=args.dt,
        resample=args.resample,
        max_gap_s=args.max_gap,
        latent=args.fit == "simulation" or (args.fit is None and not getattr(system, "has_model", True)),
    )
    _check_latent(ds, args)
    log_defaults(args, ds)
    check_windows(ds, args.window)
    for note in ds.metadata["notes"]:
        print_line(f"identify: {note}")
    for warning in ds.metadata["warnings"]:
        print(f"sindyc-ev identify: warning: {warning}", file=sys.stderr, flush=True)
    return ds


def _check_latent(ds, args) -> None:
    """A latent state is latent in every log, and needs ``--fit simulation``; sets the ``--fit`` default."""
    import numpy as np

    from sindyc_ev.errors import DataError, UsageError

    latent = ds.metadata.get("latent", [])
    for name in latent:
        i = list(ds.system.state_names).index(name)
        logged = [
            n
            for role in ("train", "validation", "test")
            for n, tr in getattr(ds, role)
            if not np.all(np.isnan(tr.states[:, i]))
        ]
        if logged:
            raise DataError(
                f"{name} has a column in {', '.join(logged[:3])} but not in the other logs; a state is "
                "logged in every log or in none (then it is latent)"
            )
    if latent and args.fit == "one-step":
        raise UsageError(
            f"{', '.join(latent)} has no log column (latent); --fit one-step needs every state "
            "logged: use --fit simulation"
        )
    if args.fit is None:
        args.fit = "simulation" if latent else "one-step"
    if latent:
        print_line(
            f"identify: {', '.join(latent)} not in the logs: latent state(s), fitted with the model (--fit simulation)"
        )


def log_defaults(args, ds) -> None:
    """The defaults that follow a log's step and length: ``--window`` (:data:`LOG_WINDOW_SAMPLES`
    samples, at most half the shortest held-out record), ``--weak-window`` (:data:`LOG_WEAK_SAMPLES`
    samples, at most a quarter of the shortest training record), ``--selection full`` and
    ``--refit-all`` when ``--test`` is given."""
    dt = ds.dt_s
    held = [tr.time_s.size for role in ("validation", "test") for _, tr in getattr(ds, role)]
    train = [tr.time_s.size for _, tr in ds.train] or [LOG_WEAK_SAMPLES * 4]
    if args.window is None:
        steps = min(LOG_WINDOW_SAMPLES, max(1, (min(held) - 1) // 2)) if held else LOG_WINDOW_SAMPLES
        args.window = steps * dt
    if args.weak_window is None:
        args.weak_window = max(1, min(LOG_WEAK_SAMPLES, min(train) // 4)) * dt
    args.selection = args.selection or "full"
    if args.refit_all is None:
        args.refit_all = args.test is not None


def _n_init(args, ds) -> int:
    """The free runs' initialisation window: ``--init-window``, else the default of
    :func:`~sindyc_ev.identification.evaluation.default_init_window` (delay coordinates: :func:`lag_n_init`)."""
    from sindyc_ev.identification.evaluation import default_init_window

    if args.fit != "simulation":
        return lag_n_init(args)
    return args.init_window or default_init_window(bool(ds.metadata.get("latent")))


def _check_init_window(args, ds) -> None:
    """Every held-out record is longer than the free runs' initialisation window (checked before the fit)."""
    from sindyc_ev.errors import UsageError

    n = _n_init(args, ds)
    for role in ("validation", "test"):
        for label, tr in getattr(ds, role) or ():
            size = tr.time_s.size
            if not 1 <= n < size:
                given = f"--init-window {args.init_window}" if args.init_window else f"the default window of {n}"
                raise UsageError(
                    f"{role} record {label!r} has {size} samples: {given} leaves none to score (a free run "
                    f"starts from its first {n} samples); give --init-window {max(1, size - 1)} or less, or a "
                    "longer record"
                )


def _free_run(sur, ds, roles=("validation", "test"), runs: dict | None = None, n_init: int = 1) -> dict:
    """:func:`~.evaluation.free_run_metrics` of every record of ``roles``; each free run (full states,
    in the system's state order) kept in ``runs[(role, name)]`` when given, for the plots; the first
    ``n_init`` samples start each run (delay coordinates: the largest lag)."""
    from sindyc_ev.identification.evaluation import FREE_RUN_DEFINITION, free_run_metrics

    names = list(sur.learned_state_names)
    out: dict = {}
    for role in roles:
        kept: dict = {}
        out[role] = free_run_metrics(sur, getattr(ds, role), names, n_init=n_init, runs=kept)
        if runs is not None:
            runs.update({(role, label): x for label, x in kept.items()})
    out["definition"] = FREE_RUN_DEFINITION
    return out


def _run_simulation(args, ds, t0: float) -> int:
    """``--fit simulation``: sweep, choose and judge on the validation free run, refit, write."""
    from dataclasses import replace

    from sindyc_ev.identification.datasets import rejoined_training
    from sindyc_ev.identification.evaluation import FREE_RUN_DEFINITION, free_run_metrics, judge_free_run
    from sindyc_ev.identification.export import save_surrogate
    from sindyc_ev.identification.simulation_error import (
        IPOPT_CONVERGED,
        default_simulation_library,
        identify_simulation,
    )
    from sindyc_ev.io import run_folder, write_json

    n_init = _n_init(args, ds)
    library_note = None
    if args.library is None:
        args.library = default_simulation_library(ds.system)
        if args.library == "linear":
            library_note = (
                "library linear (the default for a system that declares no features): the model is affine in "
                "the states; for a nonlinear plant compare --library poly2 or poly3 on the validation figure, "
                "or declare the system's features"
            )
    est, report = identify_simulation(
        ds,
        library=args.library,
        n_init=n_init,
        inputs_linear=args.inputs_linear,
        jit=args.jit,
        starts=args.starts or 1,
        max_starts=args.starts or MAX_STARTS_UNCONVERGED,  # K given: exactly K
        threads=None if args.jobs in (None, -1) else args.jobs,
        progress=show_progress(args),
    )
    report["jit"] = bool(args.jit)
    if library_note is not None:
        report["library_note"] = library_note
    timing = report["timing"]
    reason = judge_free_run(report["validation_free_run"], _free_run_max(args))
    if reason is not None:
        return _refuse(
            args,
            f"the selected model fails on the validation records: {reason}. Use another "
            "library or richer data (a diverging model or one worse than a constant is never "
            "written)",
        )
    if args.refit_all:
        whole = replace(ds, train=rejoined_training(ds))
        selected = est
        t_refit = time.perf_counter()
        est = est.refit(whole.trajectories("train"), system=ds.system)
        timing["refit_all_s"] = time.perf_counter() - t_refit
        timing["fit_s"] += timing["refit_all_s"]
        timing["total_s"] += timing["refit_all_s"]
        est.sweep_, est.threshold_ = selected.sweep_, selected.threshold_
        report["refit_all"] = {
            "threshold": report["threshold"],
            "train": [n for n, _ in whole.train],
            "note": "the chosen terms refitted on the training and validation records (no further pruning)",
        }
        report["conditioning"] = est.conditioning_
        report["refit_all"]["ipopt_status"] = report["ipopt_status"] = est.solver_status_
    sur = est.surrogate_
    sur.info["n_init"] = n_init
    names = list(est.output_names_)
    t_free = time.perf_counter()
    report["free_run"] = {
        "test": free_run_metrics(sur, ds.test, names, n_init=n_init),
        "n_init": n_init,
        "definition": FREE_RUN_DEFINITION,
    }
    timing["free_run_s"] = time.perf_counter() - t_free
    timing["total_s"] += timing["free_run_s"]
    report["equations"] = sur.equations()
    report["dataset"] = ds.metadata
    from sindyc_ev.identification.libraries import feature_scaling

    report["feature_scaling"] = feature_scaling(sur)
    timing["command_s"] = time.perf_counter() - t0  # from the command's start (after Python's own start-up)
    with run_folder(args.out, force=args.force) as tmp:
        save_surrogate(sur, tmp / "surrogate.json")
        record_params(tmp, ds.system)
        write_json(tmp / "validation.json", report)
        if not args.no_plots:
            from sindyc_ev.plots.identification import plot_pareto

            plot_pareto(
                est.sweep_,
                tmp / "pareto.png",
                selected=report["threshold"],
                title=f"{ds.model_name}, {args.library}, simulation error",
            )
    print_line(
        f"identify: {sur.name}, simulation error, threshold {report['threshold']:g}, "
        f"{int((sur.coef != 0).sum())} terms, fit {timing['fit_s']:.1f} s, latent "
        f"{', '.join(est.latent_state_names_) or 'none'}{_free_run_summary(report)}"
    )
    for eq in report["equations"]:
        print_line(f"  {eq}")
    rescaled = [
        f"{k} (gain {v['first_estimate_gain']:.3g} on the first estimate, {v['fitted_gain']:.3g} fitted)"
        for k, v in report.get("rescaled_features", {}).items()
    ]
    if rescaled:
        print_line(
            f"  features of a latent state rescaled on the fitted simulation, then solved again: {', '.join(rescaled)}"
        )
    for note in _feature_notes(report) + list(report.get("hints_not_applied", [])):
        print_line(f"  {note}")
    if library_note is not None:
        print_line(f"  {library_note}")
    if "starts" in report:
        scores = ", ".join(f"{r['validation_free_run_nrmse_pct']:.3g}" for r in report["starts"])
        print_line(
            f"  {len(report['starts'])} starts, validation free-run NRMSE {scores} %: kept start {report['start_chosen']}"
            + (f" ({report['extra_starts']})" if "extra_starts" in report else "")
        )
    if est.solver_status_ not in IPOPT_CONVERGED:
        print_line(
            f"  IPOPT ended with {est.solver_status_} (not converged): the model is its last iterate, "
            "scored as printed; validation.json records it"
        )
    unconverged = unconverged_sweep_fits(report)
    if unconverged:
        print_line(
            f"  IPOPT did not converge in {len(unconverged)} of the sweep's {len(report['sweep'])} fits (threshold "
            f"{', '.join(f'{t:g}' for t in unconverged)}): the next ones start from where it stopped, so the "
            "result can turn on round-off; validation.json: sweep[].ipopt_status"
        )
    diverged = [k for k, m in report["free_run"]["test"].items() if m["diverged"]]
    if diverged:
        print(
            f"sindyc-ev identify: warning: the free run of the written model DIVERGES on the test record(s) "
            f"{', '.join(diverged)}",
            file=sys.stderr,
            flush=True,
        )
    figure = "" if args.no_plots else " and pareto.png"
    print_line(f"wrote {args.out}/surrogate.json, validation.json{figure} in {time.perf_counter() - t0:.1f} s")
    return 0


def unconverged_sweep_fits(report: dict) -> list[float]:
    """The thresholds of the simulation-error sweep's fits (the kept start's) whose IPOPT solve did not
    converge (an iteration limit, a restoration failure, ...)."""
    from sindyc_ev.identification.simulation_error import IPOPT_CONVERGED

    return [p["threshold"] for p in report.get("sweep", []) if p.get("ipopt_status", "") not in IPOPT_CONVERGED]


def _dask_client(args):
    """The ``--dask`` scheduler's client (connected once, kept on ``args``), or None."""
    if getattr(args, "dask", None) is None:
        return None
    if getattr(args, "_dask_client", None) is None:
        from sindyc_ev.parallel import connect_dask

        args._dask_client = connect_dask(args.dask)
    return args._dask_client


def _free_run_max(args) -> float:
    """The bound on the free-run NRMSE of validation records: ``--max-validation-nrmse`` when given."""
    return float("inf") if args.max_validation_nrmse is None else args.max_validation_nrmse


def _refuse(args, reason: str) -> int:
    print(
        f"sindyc-ev identify: error: {reason}; nothing was written to {args.out}"
        + (" (its previous content is intact)" if args.out.exists() else ""),
        file=sys.stderr,
        flush=True,
    )
    return 1


def run(args: argparse.Namespace) -> int:
    from sindyc_ev.identification.datasets import load_dataset, rejoined_training, save_dataset
    from sindyc_ev.identification.export import save_surrogate
    from sindyc_ev.identification.pipeline import identify
    from sindyc_ev.io import check_output, run_folder, write_json

    t0 = time.perf_counter()
    _check_sources(args)
    _check_numbers(args)  # every number, before the output folder is claimed
    check_lags(args)
    _check_features(args)
    check_output(args.out, args.force)
    _dask_client(args)  # a scheduler that cannot be reached is refused before the work
    if args.csv is not None:
        ds = lag_dataset(args, _log_dataset(args))
    elif args.data is not None:
        system = None
        if args.system is not None:
            from sindyc_ev.cli._common import system_of

            system = system_of(args)
        ds = load_dataset(args.data, system=system)
    else:
        ds = dataset_of(args)
    ds = _with_features(args, ds)
    if args.csv is not None:
        _check_init_window(args, ds)
    if args.fit == "simulation":
        from sindyc_ev.errors import UsageError

        if args.dask is not None:
            raise UsageError(
                "--dask spreads the one-step fit's sweep and ensemble; --fit simulation runs in one process "
                "(--jobs N: its NLP on N threads)"
            )
        if args.csv is None:
            raise UsageError("--fit simulation applies to logs: give them with --csv FILE ...")
        if getattr(args, "allow_ill_conditioned", False):
            raise UsageError("--allow-ill-conditioned applies to the one-step fit; --fit simulation does not take it")
        return _run_simulation(args, ds, t0)
    if getattr(args, "jit", False) or getattr(args, "starts", None) is not None:
        from sindyc_ev.errors import UsageError

        flag = "--jit compiles" if args.jit else "--starts restarts"
        raise UsageError(f"{flag} the NLP of --fit simulation; the one-step fit has none")
    if args.library is None:
        args.library = "poly2"
    if args.derivative is None:
        args.derivative = "data"
    if args.kind is None:  # a discrete system's surrogate is a step map too
        args.kind = "discrete" if getattr(ds.system, "kind", "continuous") == "discrete" else "continuous"
    fit_kw = dict(
        library=args.library,
        kind=args.kind,
        inputs_linear=args.inputs_linear,
        window_s=args.window,
        weak_window_s=args.weak_window,
        selection=args.selection,
        ensemble=args.ensemble,
        **({"shifts": args.shifts} if args.lags_spec else {}),
        allow_ill_conditioned=bool(getattr(args, "allow_ill_conditioned", False)),
        n_jobs=1 if args.jobs is None else args.jobs,
        client=_dask_client(args),
        progress=show_progress(args),
    )
    from sindyc_ev.errors import NoValidModelError

    try:
        est, report = identify(ds, derivative=args.derivative, **fit_kw)
    except NoValidModelError as exc:  # a result judged bad: exit 1, nothing written
        return _refuse(args, str(exc))
    sur = est.surrogate_
    timing = report["timing"]
    window_max = DEFAULT_MAX_VALIDATION_NRMSE_PCT if args.max_validation_nrmse is None else args.max_validation_nrmse
    reason = check_validation(report, window_max)
    if reason is not None:  # a result judged bad: exit 1, nothing written
        return _refuse(args, reason)
    runs: dict = {}  # the written model's free runs, drawn in the plots
    if args.csv is not None:
        from sindyc_ev.identification.evaluation import judge_free_run

        t_free = time.perf_counter()
        # with --refit-all the test records are run by the refitted model only (below)
        free = _free_run(
            sur,
            ds,
            roles=("validation",) if args.refit_all else ("validation", "test"),
            runs=runs,
            n_init=lag_n_init(args),
        )
        timing["free_run_s"] = time.perf_counter() - t_free
        reason = judge_free_run(free["validation"], _free_run_max(args))
        if reason is not None:
            return _refuse(
                args,
                f"the selected model fails on the validation records: {reason}. Use "
                "another library, richer data or --fit options; pass --max-validation-nrmse "
                "inf to lift the NRMSE bound (a diverging model or one worse than a constant "
                "is never written)",
            )
        if args.refit_all:
            from dataclasses import replace

            selected, chosen = est, report["derivative"]
            whole = replace(ds, train=rejoined_training(ds))
            est, report = identify(whole, derivative=selected.derivative_, thresholds=(selected.threshold_,), **fit_kw)
            report["derivative"] = dict(chosen, refit_all="the refit keeps the selected model's targets")
            timing["refit_all_s"] = report["timing"]["total_s"]
            report["timing"] = timing
            sur = est.surrogate_
            report["sweep_before_refit"], est.sweep_ = report["sweep"], selected.sweep_
            report["sweep"] = [dict(p.__dict__) for p in selected.sweep_]
            report["refit_all"] = {
                "threshold": selected.threshold_,
                "derivative": selected.derivative_,
                "selected_on": "the free run of the validation records",
                "validation_free_run_before_refit": free["validation"],
                "train": [n for n, _ in whole.train],
                "note": "the model was refitted on the training and validation records: its validation "
                "figures below are in-sample",
            }
            t_free = time.perf_counter()
            runs.clear()
            free = _free_run(sur, ds, runs=runs, n_init=lag_n_init(args))
            timing["free_run_s"] += time.perf_counter() - t_free
        report["free_run"] = free
    finish_lags(args, sur, report)
    equations = sur.equations()
    report["equations"] = equations
    report["equations_form"] = "physical units of the names, unscaled; " + (
        "d(state)/dt" if sur.kind == "continuous" else "the increment state[k+1] - state[k], right side at step k"
    )
    report["equation_terms"] = {k: [[c, m] for c, m in v] for k, v in sur.equation_terms().items()}
    with run_folder(args.out, force=args.force) as tmp:
        save_surrogate(sur, tmp / "surrogate.json")
        record_params(tmp, ds.system)
        if args.csv is not None:  # the data as fitted: converted, resampled, split (--data repeats the fit)
            save_dataset(ds, tmp / "data")
        if not args.no_plots:
            t_plot = time.perf_counter()
            from sindyc_ev.plots.identification import plot_pareto, plot_rollout

            plot_pareto(
                est.sweep_,
                tmp / "pareto.png",
                selected=est.threshold_,
                title=f"{ds.model_name}, {args.library}, {args.kind}",
            )
            for role in ("validation", "test"):
                for name, traj in getattr(ds, role):
                    plot_rollout(
                        sur,
                        traj,
                        tmp / f"rollout_{_safe_file_stem(name)}.png",
                        title=f"{sur.name} on {name}",
                        window_s=args.window,
                        free=runs.get((role, name)),
                    )
            timing["plots_s"] = time.perf_counter() - t_plot
        timing["command_s"] = time.perf_counter() - t0  # from the command's start (after Python's own start-up)
        write_json(tmp / "validation.json", report)
    print_line(
        f"identify: {sur.name}, threshold {est.threshold_:g}, {report['fit']['nonzero_terms']} terms, "
        f"{_derivative_summary(report)}, fit {est.fit_time_s_:.2f} s; {_summary(report)}{_free_run_summary(report)}"
        + "".join(
            f"; WARNING {w['what']}, condition number {w['condition_number']:.1e} (--allow-ill-conditioned)"
            for w in report["warnings"]
        )
    )
    for eq in equations:
        print_line(f"  {eq}")
    for w in report["warnings"]:
        print(f"sindyc-ev identify: warning: {w['message']}", file=sys.stderr, flush=True)
    for note in _feature_notes(report):
        print_line(f"  {note}")
    diverged = [k for k, m in report.get("free_run", {}).get("test", {}).items() if m["diverged"]]
    if diverged:
        print(
            f"sindyc-ev identify: warning: the free run of the written model DIVERGES on the test record(s) "
            f"{', '.join(diverged)}",
            file=sys.stderr,
            flush=True,
        )
    extra = (", data/" if args.csv is not None else "") + ("" if args.no_plots else " and plots")
    print_line(f"wrote {args.out}/surrogate.json, validation.json{extra} in {time.perf_counter() - t0:.1f} s")
    return 0
