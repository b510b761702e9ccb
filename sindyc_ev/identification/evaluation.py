"""Free-run (simulation) output errors of a model on measured records.

The figures of the nonlinear-identification benchmarks: the model is started from
the record's first ``n_init`` samples only, simulated under the record's inputs,
and its outputs are compared with the measured ones on the samples after the
initialisation window. Nothing is re-initialised from the measurements on the way
(unlike the window rollouts of :mod:`.metrics`).

Definitions (per output, over the scored samples ``y[n_init:]``)
    ``rmse``: root mean square of ``y − ŷ``, in the output's unit;
    ``nrmse_pct``: ``100 · rmse / (max y − min y)`` (the toolkit's NRMSE, on the free run);
    ``fit_pct``: ``100 · (1 − ‖y − ŷ‖ / ‖y − ȳ‖)`` (MATLAB's ``compare`` fit: 0 is the constant
    ``ȳ``, negative is worse than it); ``constant_rmse``: the RMSE of the constant ``ȳ``;
    ``diverged``: the simulation left the finite numbers.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.identification.evaluation import output_metrics
>>> y = np.array([[0.0], [1.0], [2.0], [3.0]])
>>> m = output_metrics(y, y + 0.5, ["h_m"], ["m"], n_init=0)
>>> m["rmse"]["h_m"], round(m["nrmse_pct"]["h_m"], 3), m["diverged"]
(0.5, 16.667, False)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sindyc_ev.errors import UsageError

__all__ = [
    "free_run",
    "output_metrics",
    "free_run_metrics",
    "judge_free_run",
    "worse_than_constant",
    "latent_states",
    "estimate_x0",
    "FREE_RUN_DEFINITION",
    "DEFAULT_INIT_WINDOW_LATENT",
    "default_init_window",
]

#: Samples that start a free run when a state is latent (its initial value is fitted on them): the
#: Cascaded Tanks protocol's window; a fully measured record starts from its first sample.
DEFAULT_INIT_WINDOW_LATENT = 5


def default_init_window(latent: bool) -> int:
    """The initialisation window of a free run when none is given: ``identify`` and ``evaluate`` alike."""
    return DEFAULT_INIT_WINDOW_LATENT if latent else 1


FREE_RUN_DEFINITION = (
    "free run: one simulation per record from its first n_init samples under the measured inputs; "
    "per output over y[n_init:]: rmse in the output's unit, nrmse_pct = 100 rmse / (max - min of y), "
    "fit_pct = 100 (1 - ||y - yhat|| / ||y - mean(y)||), constant_rmse = rmse of the constant mean(y)"
)


def latent_states(predictor) -> tuple[str, ...]:
    """The states of ``predictor`` that were not measured when it was fitted (``info["latent_states"]``)."""
    return tuple(getattr(predictor, "info", {}).get("latent_states", ()))


def estimate_x0(predictor, traj, *, n_init: int) -> np.ndarray:
    """The initial state (sample 0) of ``traj``: measured states as logged, latent ones fitted.

    The latent initial states minimise the squared output error of the free run over the first
    ``n_init`` samples only (nothing after them is looked at), plus a small pull towards the
    latent state's typical value of the training data (``info["latent_x0_prior"]``), which decides
    when the window carries too little information (a one-sample window).
    """
    from scipy.optimize import least_squares

    from sindyc_ev.identification.rollout import rollout, stepper

    names = list(predictor.state_names)
    hidden = [names.index(n) for n in latent_states(predictor)]
    x0 = np.array(traj.states[0], dtype=float, copy=True)
    if not hidden:
        return x0
    shown = [i for i in range(len(names)) if i not in hidden]
    info = predictor.info
    prior = np.array([info.get("latent_x0_prior", {}).get(names[i], 0.0) for i in hidden], dtype=float)
    spread = np.array([info.get("latent_scale", {}).get(names[i], 1.0) for i in hidden], dtype=float)
    y = np.asarray(traj.states, dtype=float)[:n_init][:, shown]
    y_scale = np.maximum(np.std(np.asarray(traj.states, dtype=float)[:, shown], axis=0), 1e-9)
    step = stepper(predictor)
    u = np.asarray(traj.inputs, dtype=float)[: max(n_init - 1, 0)]

    def residual(z):
        x = x0.copy()
        x[hidden] = prior + spread * z
        sim = rollout(step, x, u)[:, shown] if u.shape[0] else x[None, shown]
        r = ((sim - y) / y_scale).ravel()
        r = np.where(np.isfinite(r), r, 1e6)
        return np.concatenate([r, 1e-2 * z])

    z = least_squares(residual, np.zeros(len(hidden))).x
    x0[hidden] = prior + spread * z
    return x0


def free_run(predictor, traj, *, n_init: int = 1, x0=None) -> np.ndarray:
    """The free run of ``predictor`` on ``traj``: full states, shape ``(n_samples, n_states)``.

    Parameters
    ----------
    predictor : Surrogate or any predictor of :mod:`.rollout`
    traj : Trajectory
        Its states are in the predictor's state order (its inputs are applied by ZOH).
    n_init : int, default=1
        The simulation starts from the state at sample ``n_init - 1`` (rows before it are the
        measured ones: they are the initialisation window, not predictions). With latent
        states it starts at sample 0 from :func:`estimate_x0`, fitted on the first ``n_init``.
    x0 : array-like, optional
        The state at sample ``n_init - 1`` (default: the measured one).

    Returns
    -------
    ndarray
        Non-finite rows after a divergence.
    """
    from sindyc_ev.identification.rollout import rollout, stepper

    n = traj.time_s.size
    if not 1 <= int(n_init) < n:
        raise UsageError(f"the initialisation window must hold 1 to {n - 1} samples of a record of {n}, got {n_init}")
    k0 = int(n_init) - 1
    x = np.asarray(traj.states, dtype=float)
    if latent_states(predictor) and x0 is None:  # latent states: from sample 0, fitted on the window
        k0, x0 = 0, estimate_x0(predictor, traj, n_init=int(n_init))
    start = x[k0] if x0 is None else np.asarray(x0, dtype=float)
    out = np.array(x, dtype=float, copy=True)
    out[k0:] = rollout(stepper(predictor), start, np.asarray(traj.inputs, dtype=float)[k0:-1])
    return out


def output_metrics(y, y_hat, names, units, *, n_init: int) -> dict:
    """Free-run figures (module docstring) of outputs ``y_hat`` against measured ``y`` over rows ``n_init:``.

    Parameters
    ----------
    y, y_hat : ndarray of shape (n_samples, n_outputs)
    names, units : sequence of str
    n_init : int
        Rows before it are not scored.

    Returns
    -------
    dict
        ``{"rmse", "nrmse_pct", "fit_pct", "constant_rmse", "unit"}`` (each ``{output: value}``),
        ``"n_init"``, ``"n_scored"`` and ``"diverged"`` (bool); the figures of a diverged run
        are ``inf`` (``fit_pct``: ``-inf``).
    """
    y = np.asarray(y, dtype=float)[n_init:]
    y_hat = np.asarray(y_hat, dtype=float)[n_init:]
    diverged = bool(not np.all(np.isfinite(y_hat)))
    out: dict[str, Any] = {
        "rmse": {},
        "nrmse_pct": {},
        "fit_pct": {},
        "constant_rmse": {},
        "unit": {},
        "n_init": int(n_init),
        "n_scored": int(y.shape[0]),
        "diverged": diverged,
    }
    for j, (name, unit) in enumerate(zip(names, units)):
        dev = y[:, j] - y[:, j].mean()
        const = float(np.sqrt(np.mean(dev**2)))
        out["constant_rmse"][name], out["unit"][name] = const, unit
        if diverged:
            out["rmse"][name], out["nrmse_pct"][name], out["fit_pct"][name] = np.inf, np.inf, -np.inf
            continue
        err = y[:, j] - y_hat[:, j]
        rmse = float(np.sqrt(np.mean(err**2)))
        span = float(np.ptp(y[:, j]))
        out["rmse"][name] = rmse
        out["nrmse_pct"][name] = 100.0 * rmse / span if span > 0 else (0.0 if rmse == 0 else np.inf)
        out["fit_pct"][name] = (
            100.0 * (1.0 - np.linalg.norm(err) / np.linalg.norm(dev))
            if np.linalg.norm(dev) > 0
            else (100.0 if rmse == 0 else -np.inf)
        )
    return out


def free_run_metrics(predictor, trajectories, names, *, n_init: int = 1, runs: dict | None = None) -> dict:
    """:func:`output_metrics` of the free run of ``predictor`` on each ``(name, Trajectory)``.

    ``names`` are the scored states (measured outputs). Returns ``{trajectory name: metrics}``;
    each free run (full states) is also kept in ``runs[name]`` when ``runs`` is given.
    """
    names = [n for n in names if n not in latent_states(predictor)]
    idx = [list(predictor.state_names).index(n) for n in names]
    units = [predictor.state_units[i] if getattr(predictor, "state_units", None) else "" for i in idx]
    out = {}
    for label, traj in trajectories:
        x_hat = free_run(predictor, traj, n_init=n_init)
        if runs is not None:
            runs[label] = x_hat
        out[label] = output_metrics(np.asarray(traj.states)[:, idx], x_hat[:, idx], names, units, n_init=n_init)
    return out


def worse_than_constant(metrics: dict) -> list[str]:
    """The outputs of one record's :func:`output_metrics` whose free-run RMSE is not below that of the
    constant record mean (none for a diverged run: that is its own failure)."""
    if metrics["diverged"]:
        return []
    return [name for name, rmse in metrics["rmse"].items() if not rmse < metrics["constant_rmse"][name]]


def judge_free_run(metrics: dict, max_nrmse_pct: float = float("inf")) -> str | None:
    """Why a model is not to be written, from its free-run metrics on validation records, or None.

    A model is refused when its free run diverges on a record, when an output's RMSE is not below
    that of the constant record mean (a model worse than a constant misleads more than it helps),
    or when an output's ``nrmse_pct`` exceeds ``max_nrmse_pct``.
    """
    reasons = []
    for label, m in metrics.items():
        if m["diverged"]:
            reasons.append(f"its free run diverges on {label}")
            continue
        worse = worse_than_constant(m)
        for name, rmse in m["rmse"].items():
            unit = m["unit"].get(name, "")
            if name in worse:
                reasons.append(
                    f"on {label} its free-run RMSE of {name}, {rmse:.4g} {unit}, is not below the "
                    f"{m['constant_rmse'][name]:.4g} {unit} of a constant (the record's mean)"
                )
            elif not m["nrmse_pct"][name] <= max_nrmse_pct:
                reasons.append(
                    f"on {label} the free-run NRMSE of {name} is {m['nrmse_pct'][name]:.3g} %, above "
                    f"--max-validation-nrmse {max_nrmse_pct:g} %"
                )
    return "; ".join(reasons) or None
