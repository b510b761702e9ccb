"""``sindyc-ev track``: drive any system to a reference in closed loop, with any registered controller.

The prediction model is ``--surrogate`` (a ``surrogate.json`` from ``identify``), or each
controller's registered default: the true system for ``nmpc``; for the QP controllers the linear
SINDyC surrogate and for ``ltv`` the system's own nonlinear library, identified on the fly from a
small simulated dataset (the ``--quick`` size of ``identify-data``) at the controller's step.

Output feedback: ``--estimator ekf|ukf|mhe`` with ``--measure NAME,…`` gives the controller the
estimate (on its prediction model) from the plant's measured signals, with ``--meas-noise`` on them
and ``--process-noise`` on the plant's states; offset-free MPC (``--offset-free``, ``output`` by
default whenever an estimator runs) estimates disturbances with the state. ``--estimator none`` (the
default) is full-state feedback.

``ltv-robust`` tightens the tracking cost's state limits by a tube from the prediction model's one-step
error bound (:mod:`sindyc_ev.control.tube`): ``--tube-error NAME=VALUE,…``, else measured on validation
records (the ``data/`` folder beside ``--surrogate``, or the on-the-fly identification's); recorded in
``metrics.json["tube"]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sindyc_ev.cli._common import (
    add_output,
    add_system,
    parse_limits,
    parse_pairs,
    parse_x0,
    print_line,
    show_progress,
    solver_share,
    system_of,
)

__all__ = ["register", "run", "HEALTHY_FALLBACK_SHARE", "TRACK_TOL", "TRACK_STEP_BUDGET_S"]

#: A closed loop in which more than this share of the steps fell back is reported as failed (exit 1).
HEALTHY_FALLBACK_SHARE = 0.5
#: Default solver tolerance of ``track``. With the EV study's 1e-6 (OSQP eps 1e-4), OSQP on the LTI QP
#: stops after 20 warm-started iterations and leaves the Duffing oscillator 3.5 % short of a set point
#: where the model's own error is 1.35 % (measured: 1e-7 → 1.8 %, 1e-8 → 1.35 % at 9x the iterations).
TRACK_TOL = 1e-7
#: Default wall budget of one controller step of ``track``, in s: far beyond a healthy step (milliseconds);
#: a step past it counts as a timeout and falls back (``metrics["faults"]["timeout_budget"]``).
TRACK_STEP_BUDGET_S = 10.0


def register(sub) -> None:
    from sindyc_ev.cli.mpc import add_qp_solver, add_solver
    from sindyc_ev.control.registry import CONTROLLERS

    p = sub.add_parser(
        "track",
        help="drive any system to a reference (tracking MPC, closed loop)",
        description="Run a receding-horizon controller with a tracking cost on the true system "
        "along a reference (REF.csv: t_s plus one column per referenced state) and "
        "write closed_loop.csv, metrics.json and tracking.png into --out.",
    )
    add_system(p, default=None)
    p.add_argument(
        "--controller",
        required=True,
        choices=CONTROLLERS.names(),
        help="a registered controller; one that needs what the model or the tracking cost lacks is "
        "refused with the reason",
    )
    p.add_argument("--surrogate", type=Path, default=None, help="prediction model: a surrogate.json")
    p.add_argument("--reference", type=Path, required=True, help="REF.csv: t_s and referenced state columns")
    p.add_argument(
        "--weights",
        default=None,
        help="tracking weights per state and input, e.g. x=1,v=0.1,f=0.01 (names or stems; "
        "default 1 per referenced state, 1e-4 per input)",
    )
    p.add_argument("--rate-weights", default=None, help="input-rate weights, e.g. f=0.5")
    p.add_argument("--limits", default=None, help="soft state limits beyond the system's, e.g. predator=10:")
    p.add_argument("--horizon", type=int, default=20, help="prediction horizon in steps (default 20)")
    add_qp_solver(p)
    add_solver(p)
    p.add_argument(
        "--dt",
        type=float,
        default=None,
        help="controller step in s (default: a discrete system's own dt_s, the surrogate's, else the reference's sample time)",
    )
    p.add_argument(
        "--tol",
        type=float,
        default=TRACK_TOL,
        help=f"solver tolerance (FATROP/IPOPT tol; OSQP eps = 100 x tol; default {TRACK_TOL:g}, tighter than "
        "the EV study's 1e-6: an early-stopped, warm-started QP biases a set point by a few percent)",
    )
    p.add_argument("--x0", default=None, help="initial state, e.g. x_m=1.0 (others: the system's default)")
    p.add_argument("--seed", type=int, default=0, help="seed of the on-the-fly identification data")
    p.add_argument(
        "--step-budget",
        type=float,
        default=TRACK_STEP_BUDGET_S,
        metavar="S",
        help=f"wall budget of a controller step in s (default {TRACK_STEP_BUDGET_S:g}): a slower step "
        "counts as a timeout and falls back",
    )
    p.add_argument(
        "--max-fallback-share",
        type=float,
        default=HEALTHY_FALLBACK_SHARE,
        metavar="S",
        help="a run with more than this share of fallback steps is FAILED (exit 1; default 0.5)",
    )
    p.add_argument(
        "--tube-error",
        default=None,
        metavar="NAME=VALUE,…",
        help="ltv-robust: the prediction model's one-step error bound per state (state units per controller "
        "step; default: measured on the surrogate's records, see docs/control.md)",
    )
    add_estimation(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--no-limits",
        action="store_true",
        help="lift the safety bounds (closed-loop steps <= 100 000, surrogate features <= 5 000)",
    )
    add_output(p)
    p.set_defaults(func=run)


def add_estimation(p) -> None:
    """``--measure``, ``--meas-noise``, ``--process-noise``, ``--estimator``, ``--offset-free``, ``--mhe-horizon``."""
    from sindyc_ev.estimation.registry import ESTIMATORS

    p.add_argument(
        "--estimator",
        default="none",
        choices=("none",) + ESTIMATORS.names(),
        help="state estimator on the prediction model fed by --measure (default none: full-state feedback)",
    )
    p.add_argument(
        "--measure",
        default=None,
        metavar="NAME,…",
        help="measured signals (declared outputs or states) the estimator gets, e.g. temp_k",
    )
    p.add_argument(
        "--meas-noise",
        default=None,
        metavar="NAME=σ,…",
        help="standard deviation of each measured signal's Gaussian noise (default 0)",
    )
    p.add_argument(
        "--process-noise",
        default=None,
        metavar="NAME=σ,…",
        help="standard deviation of the Gaussian noise added to each plant state per step (default 0)",
    )
    p.add_argument(
        "--offset-free",
        default=None,
        choices=("output", "input", "none"),
        help="disturbance model of offset-free MPC (default: output with an estimator, none without)",
    )
    p.add_argument("--mhe-horizon", type=int, default=10, help="steps in the MHE window (default 10)")


def estimation_spec(args, system):
    """The command line's measurement and estimation options, checked before any work: ``None`` (the
    full state, and the plant's process noise if given, see the returned spec) or the measured signals'
    full names, their noise, the process noise and the offset-free mode, as
    ``(measured or None, MeasurementSpec or None, meas_std, offset-free mode or None)``."""
    import math

    from sindyc_ev.closed_loop import MeasurementSpec
    from sindyc_ev.errors import UsageError
    from sindyc_ev.estimation import resolve_measured

    noise, process = (
        parse_pairs(args.meas_noise, "--meas-noise", "temp_k=0.05"),
        parse_pairs(args.process_noise, "--process-noise", "temp_k=0.01"),
    )
    for flag, table in (("--meas-noise", noise), ("--process-noise", process)):
        bad = {k: v for k, v in table.items() if not (math.isfinite(v) and v >= 0)}
        if bad:
            raise UsageError(f"{flag} takes standard deviations, finite numbers >= 0; got {bad}")
    proc_std = {system.states.resolve(n): v for n, v in process.items()}
    offset = args.offset_free
    if args.estimator == "none":
        if args.measure or noise or (offset not in (None, "none")):
            raise UsageError(
                "--measure, --meas-noise and --offset-free need an estimator (--estimator ekf, ukf "
                "or mhe); without one the controller reads the full state"
            )
        return None, (MeasurementSpec(system.state_names[:1], {}, proc_std) if proc_std else None), {}, None
    if not args.measure:
        raise UsageError(f"--estimator {args.estimator} needs --measure NAME,… (the signals the plant measures)")
    if args.mhe_horizon < 1:
        raise UsageError(f"--mhe-horizon is a number of steps >= 1, got {args.mhe_horizon}")
    measured = resolve_measured(system, args.measure.split(","))
    meas_std = {}
    for name, std in noise.items():
        full = resolve_measured(system, [name])[0]
        if full not in measured:
            raise UsageError(f"--meas-noise names {name!r}, which is not measured (--measure {args.measure})")
        meas_std[full] = std
    offset = "output" if offset is None else offset
    spec = MeasurementSpec(measured, meas_std, proc_std, seed=args.seed)
    return measured, spec, meas_std, None if offset == "none" else offset


def estimator_of(args, model, dt, measured, spec, meas_std, offset):
    """The ``--estimator`` on the prediction ``model`` (None for ``none``), with the plant's noise as its own."""
    if measured is None:
        return None
    from sindyc_ev.estimation import EstimatorSettings, make_estimator

    settings = EstimatorSettings(
        dt_s=dt,
        meas_std={k: v for k, v in meas_std.items() if v > 0},
        process_std={k: v for k, v in spec.process_std.items() if v > 0},
        disturbance=offset or "none",
        mhe_horizon=args.mhe_horizon,
    )
    return make_estimator(args.estimator, model, measured, settings)


def _check_numbers(args) -> None:
    """``--dt`` and ``--tol`` finite and > 0 when given, ``--horizon`` >= 2, ``--seed`` >= 0, a share in [0, 1]."""
    from sindyc_ev.cli._common import check_positive, check_seed
    from sindyc_ev.errors import UsageError

    check_positive(args.dt, "--dt", "the controller step in s")
    check_positive(args.tol, "--tol", "the solver tolerance")
    check_positive(args.step_budget, "--step-budget", "the wall budget of a controller step in s")
    if args.horizon < 2:
        raise UsageError(f"--horizon is the prediction horizon in steps, an integer >= 2, got {args.horizon}")
    check_seed(args.seed, "--seed")
    if not 0.0 <= args.max_fallback_share <= 1.0:
        raise UsageError(
            "--max-fallback-share is the largest share of steps that may fall back, a number in "
            f"[0, 1], got {args.max_fallback_share:g}"
        )


def _check_steps(args, reference, dt) -> None:
    """Refuse more closed-loop steps than :data:`~sindyc_ev.cli._common.MAX_TRACK_STEPS` (the
    reference's span over the controller step), naming the reference, its span and the step."""
    from sindyc_ev.cli._common import MAX_TRACK_STEPS, check_size
    from sindyc_ev.errors import UsageError

    span = float(reference.t_end - reference.time_s[0])
    where = "--dt" if args.dt is not None else "the reference's sample time"
    if span < dt:
        raise UsageError(
            f"--reference {args.reference} spans {span:g} s, less than one controller step of {dt:g} s "
            f"({where}); give a longer reference or a smaller --dt"
        )
    check_size(
        span / dt,
        MAX_TRACK_STEPS,
        f"--reference {args.reference} ({span:g} s at a step of {dt:g} s, {where})",
        "closed-loop steps",
        args,
    )


def _control_step(args, system, surrogate, reference, x0) -> tuple[float, str | None]:
    """The controller step: ``--dt``, else the surrogate's, else the reference's evenly spaced
    breakpoints (irregular ones are refused: they are set points, not a sample time). A step longer
    than the system's time scale (:func:`~sindyc_ev.control.timing.time_scale_s`) is refused when
    it was taken from the reference and warned about otherwise, with the fix (``--dt``): returns
    ``(dt, warning or None)``."""
    import numpy as np

    from sindyc_ev.control.timing import check_control_step, regular_step_s, suggested_step_s, time_scale_s
    from sindyc_ev.errors import UsageError

    tau = time_scale_s(system, x0)
    if tau is None and surrogate is not None:  # a data-only system: the identified model's time scale
        tau = time_scale_s(surrogate, x0)
    hint = f"--dt {suggested_step_s(tau):g}, a tenth of {system.name}'s time scale {tau:.3g} s" if tau else "--dt S"
    if args.dt is not None or getattr(system, "kind", "continuous") == "discrete":
        from sindyc_ev.cli._common import system_dt

        dt, source = float(system_dt(system, args.dt)), None  # a discrete system's own step
    elif surrogate is not None:
        dt, source = float(surrogate.dt_s), None
    elif reference.time_s.size < 2:  # refused by _check_steps: it spans no step
        dt, source = 1.0, None
    else:
        step = regular_step_s(reference.time_s)
        if step is None:
            d = np.diff(reference.time_s)
            raise UsageError(
                f"--reference {args.reference}: its breakpoints are not evenly spaced (intervals "
                f"{d.min():g} to {d.max():g} s), so they give no controller step; give one ({hint})"
            )
        dt, source = step, "the reference's sample time"
    why = check_control_step(dt, tau)
    if why is not None and source is not None:
        raise UsageError(f"--reference {args.reference}: {why} (the step is {source})")
    return dt, why


def _prediction(args, system, dt):
    """The controller's registered default prediction model and its label (no ``--surrogate``)."""
    from sindyc_ev.control.registry import prediction_library

    spec = prediction_library(args.controller, system)
    if spec == "true":
        return system, "true", None
    from sindyc_ev.ev.experiments import fit_surrogate, identification_dataset

    ds = identification_dataset(system, seed=args.seed, quick=True, dt_s=dt)
    return fit_surrogate(ds, spec, kind=getattr(system, "kind", "continuous")), spec, ds


def _tube_bound(args, system, surrogate, dt, records=None):
    """``ltv-robust``'s one-step error bound and its linearisation points, checked before the work:
    ``--tube-error``; else the surrogate's stored bound (None: the controller reads it); else the
    one-step error on the validation records (``records``, or the ``data/`` folder beside
    ``--surrogate``); else refused with the fix. ``(bound or None, points or None)``."""
    from sindyc_ev.control.tube import SURROGATE_INFO_KEY, error_bound_from_trajectories, error_bound_from_values
    from sindyc_ev.errors import ParameterError, UsageError

    given = parse_pairs(args.tube_error, "--tube-error", "level_cm=0.5")
    if args.controller != "ltv-robust":
        if given:
            raise UsageError(f"--tube-error applies to --controller ltv-robust, not {args.controller}")
        return None, None
    model = surrogate or system
    if given:
        try:
            return error_bound_from_values(model, given, "--tube-error"), None
        except ParameterError as exc:
            raise UsageError(f"--tube-error: {exc} (e.g. --tube-error {model.state_names[0]}=0.5)") from None
    if surrogate is not None and isinstance(surrogate.info.get(SURROGATE_INFO_KEY), dict):
        return None, None
    where = "the on-the-fly identification's validation records"
    if records is None and surrogate is not None:
        folder = Path(args.surrogate).parent / "data"
        if not (folder / "dataset.json").is_file():
            raise UsageError(
                f"--controller ltv-robust needs the one-step prediction error of --surrogate {args.surrogate}: "
                f"it stores none and {folder} holds no dataset to measure it on; give --tube-error NAME=VALUE,… "
                "(state units per controller step) or use --controller ltv"
            )
        from sindyc_ev.identification.datasets import load_dataset

        records, where = load_dataset(folder, system=system).validation, f"the validation records of {folder}"
    if not records:
        raise UsageError(
            f"--controller ltv-robust: {where} are empty, no one-step error to measure; give --tube-error NAME=VALUE,…"
        )
    try:
        bound = error_bound_from_trajectories(model, records, dt, source=f"max |x[k+1] - F(x[k], u[k])| on {where}")
    except ParameterError as exc:
        raise UsageError(f"--controller ltv-robust: {exc}; give --tube-error NAME=VALUE,…") from None
    import numpy as np

    x = np.vstack([np.asarray(tr.states, float) for _, tr in records])
    u = np.vstack([np.asarray(tr.inputs, float) for _, tr in records])
    pick = np.linspace(0, x.shape[0] - 1, min(x.shape[0], 200)).astype(int)
    return bound, (x[pick], u[pick])


def _check_disturbance_columns(args, system, reference) -> None:
    """Every measured disturbance of the system is a column of ``--reference`` (the plant meets those
    values and the controller previews them)."""
    from sindyc_ev.errors import UsageError

    for name in getattr(system, "disturbance_names", ()):
        if name not in reference.values:
            raise UsageError(
                f"--reference {args.reference}: no column {name!r}; {system.name} measures the disturbance "
                f"{name!r}, so the reference file gives its value over time (add a {name} column)"
            )


def run(args: argparse.Namespace) -> int:

    from sindyc_ev.closed_loop import run_tracking
    from sindyc_ev.control.costs import Reference, TrackingCost
    from sindyc_ev.control.registry import check_applicable, make_controller
    from sindyc_ev.control.settings import MPCSettings
    from sindyc_ev.errors import UsageError
    from sindyc_ev.health import HealthCriteria, assess
    from sindyc_ev.io import check_output, run_folder
    from sindyc_ev.plots import plot_tracking

    t0 = time.perf_counter()
    _check_numbers(args)
    # the toolkit's criteria (fallbacks, bounds, the surrogate's envelope); a bad share is refused here
    criteria = HealthCriteria(max_fallback_share=args.max_fallback_share)
    check_output(args.out, args.force)  # before any work
    system = system_of(args)
    reference = Reference.from_csv(args.reference)
    _check_disturbance_columns(args, system, reference)
    cost = TrackingCost(
        reference,
        weights=parse_pairs(args.weights, "--weights", "x=1,v=0.1"),
        rate_weights=parse_pairs(args.rate_weights, "--rate-weights", "f=0.5"),
        limits=parse_limits(args.limits),
    )
    x0 = parse_x0(args.x0, system, "x_m=1.0")
    if args.x0:
        from sindyc_ev.cli._common import check_x0_in_bounds

        check_x0_in_bounds(x0, system)
    surrogate = None
    if args.surrogate is not None:
        from sindyc_ev.cli._common import check_surrogate_size
        from sindyc_ev.ev.experiments import load_surrogate_for

        check_surrogate_size(args.surrogate, "--surrogate", args)
        surrogate = load_surrogate_for(args.surrogate, system)
    dt, step_warning = _control_step(args, system, surrogate, reference, x0)
    _check_steps(args, reference, dt)
    settings = MPCSettings(
        horizon_steps=args.horizon, dt_s=dt, tol=args.tol, qp_solver=args.qp_solver, jit=args.jit, solver=args.solver
    )
    cost.bind(system, settings)  # check the names before any identification
    tube = None
    if args.controller == "ltv-robust" or args.tube_error:
        from sindyc_ev.control.tube import TubeTrackingCost

        bound, points = (
            _tube_bound(args, system, surrogate, dt) if surrogate is not None or args.tube_error else (None, None)
        )
        if bound is not None:
            cost = tube = TubeTrackingCost(cost, bound, points=points)
    # what the controller needs of the --surrogate (its default prediction model has it) and the cost
    check_applicable(args.controller, surrogate, cost)
    measured, measurement, meas_std, offset = estimation_spec(args, system)
    if step_warning is not None:  # after every check of the command line, before the work
        print(f"sindyc-ev track: warning: {step_warning}", file=sys.stderr, flush=True)
    if surrogate is not None:
        model, label = surrogate, str(args.surrogate)
    else:
        model, label, ds = _prediction(args, system, dt)
        if args.controller == "ltv-robust" and tube is None:  # measured on the identification's validation records
            from sindyc_ev.control.tube import TubeTrackingCost

            bound, points = _tube_bound(args, system, model, dt, records=ds.validation if ds is not None else [])
            cost = tube = TubeTrackingCost(cost, bound, points=points)
    if tuple(getattr(model, "disturbance_names", ())) != tuple(getattr(system, "disturbance_names", ())):
        raise UsageError(
            f"the prediction model {label} measures the disturbances {list(getattr(model, 'disturbance_names', ()))}, "
            f"the system {list(system.disturbance_names)}; identify the surrogate again from this system"
        )
    if model.kind == "discrete" and abs(model.dt_s - dt) > 1e-12:
        raise UsageError(f"the surrogate is discrete with step {model.dt_s} s; give --dt {model.dt_s}")
    estimator = estimator_of(args, model, dt, measured, measurement, meas_std, offset)
    if offset is not None:
        from sindyc_ev.control.offset_free import OffsetFreeController, OffsetFreeCost

        cost = OffsetFreeCost(cost, offset)
    ctrl = make_controller(args.controller, model, cost, settings).setup()
    if offset is not None:
        ctrl = OffsetFreeController(ctrl)
    res = run_tracking(
        ctrl,
        system,
        x0,
        progress=show_progress(args),
        estimator=estimator,
        measurement=measurement,
        step_budget_s=args.step_budget,
        bound_tolerance_rel=criteria.bound_tolerance_rel,
    )
    m = res.metrics
    m.update({"prediction_model": label, "reference": str(args.reference), "horizon_steps": args.horizon, "dt_s": dt})
    if estimator is not None:
        m["estimation"]["offset_free"] = offset or "none"
    from sindyc_ev.control.tube import tube_cost_of

    if (tc := tube_cost_of(getattr(ctrl, "cost", None)) or tube) is not None:
        m["tube"] = tc.info()
    m["health"] = assess(m, criteria, states=res.trajectory.states, time_s=res.trajectory.time_s)
    reasons, failed = m["health"]["reasons"], not m["health"]["ok"]
    with run_folder(args.out, force=args.force) as tmp:
        res.write(tmp)
        plot_tracking(
            res, reference, system, tmp / "tracking.png", title=f"{args.controller} ({label}) on {system.name}"
        )
    rmse = ", ".join(f"{k} {v:.4g}" for k, v in m["tracking_rmse"].items())
    n_over = m["faults"]["timeout_budget"]
    over = f" ({n_over} over the {args.step_budget:g} s step budget)" if n_over else ""
    if n_out := m.get("outside_training_envelope_steps"):
        n_state = m.get("state_outside_training_envelope_steps")
        over += f", {n_out} steps outside the surrogate's training envelope ({n_state} with the state)"
    print_line(
        f"track: {args.controller} ({label}) on {system.name}, {m['steps']} steps of {dt:g} s: RMSE {rmse}; "
        f"{m['constraint_violations']} samples outside a bound (by > {100 * criteria.bound_tolerance_rel:g} % of "
        f"its range), {m['fallback_steps']} fallbacks{over}, "
        f"step median {m['step_time_ms']['median']:.2f} ms{solver_share(m)}"
    )
    if "tube" in m:
        w = ", ".join(f"{k} {v:.4g}" for k, v in m["tube"]["error_bound"]["one_step"].items())
        print_line(f"track: tube from the one-step error bound {w} per step ({m['tube']['error_bound']['source']})")
    if estimator is not None:
        est = ", ".join(f"{k} {v:.4g}" for k, v in m["estimation_rmse"].items())
        print_line(
            f"track: {args.estimator} on {', '.join(estimator.emodel.measured)} (offset-free "
            f"{offset or 'none'}): estimation RMSE {est}"
        )
    print_line(f"wrote {args.out}/closed_loop.csv, metrics.json, tracking.png in {time.perf_counter() - t0:.1f} s")
    if failed:
        print_line(f"track: FAILED — {'; '.join(reasons)} (see metrics.json)")
        return 1
    return 0
