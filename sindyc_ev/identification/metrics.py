"""Rollout errors: one-step, 20-s windows, full trajectory, and the references that say what they mean.

Definitions (per learned state, over a group of samples: one trajectory or a
whole set):

``nrmse``
    RMSE / (max − min of the true signal over the group). The normalisation
    is the range the state actually covers in that group, e.g. about 13 % of
    SOC over the test set, not 100 %. Reported as a fraction (0.01 = 1 %).
``rel_persistence`` (one-step and windows only)
    RMSE of the prediction / RMSE of the *persistence* prediction that keeps
    the state at its window start (or previous sample). SOC moves so little
    in 20 s that its range-normalised error is always small; this ratio says
    how much of the SOC *change* is predicted (0 = perfect, 1 = no better
    than assuming SOC constant). It is the honest figure for SOC.

Groups of :func:`evaluate`:

``trajectories``
    each trajectory on its own, normalised by its own range;
``mean``
    the mean over trajectories of those per-trajectory figures (every
    trajectory counts once, each normalised by its own range): the headline;
``pooled``
    the whole set as one group, normalised by the range of the pooled set. Two
    runs at 78–83 % and 92–95 % SOC pool to a 17 % range, so a pooled SOC error
    looks 3–4× smaller than per trajectory; kept for compatibility.

Reference predictors (score them with :func:`evaluate` like any model):
:class:`Persistence` holds the state (one step: the previous sample; window:
its start; full: the first sample), and :func:`noise_floor` scores the *true*
system started from the noisy measurements against the noisy measurements —
the error a perfect model would get, when the data carry measurement noise.

A prediction that diverges has infinite error (never silently dropped).
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.identification.rollout import rollout, stepper, window_rollouts

__all__ = [
    "nrmse",
    "evaluate",
    "mean_window_nrmse",
    "Persistence",
    "TrueModel",
    "noise_std_of",
    "noise_floor",
    "NRMSE_DEFINITION",
]

#: The definitions, as written into every result of :func:`evaluate` and the identification report.
NRMSE_DEFINITION = (
    "nrmse = RMSE / (max - min of the true state over the group), as a fraction; groups: "
    "'trajectories' (each run, its own range), 'mean' (mean over runs of the per-run nrmse: the "
    "headline), 'pooled' (the whole set, the range of the pooled set: smaller when runs sit at "
    "different levels); rel_persistence = RMSE / RMSE of holding the window-start (one-step: "
    "previous) state"
)


def nrmse(pred: np.ndarray, true: np.ndarray, span: float) -> float:
    """RMSE(pred − true) / span; ``inf`` if any prediction is non-finite."""
    pred = np.asarray(pred, dtype=float)
    true = np.asarray(true, dtype=float)
    if not np.all(np.isfinite(pred)):
        return float("inf")
    if span <= 0:
        span = 1.0
    return float(np.sqrt(np.mean((pred - true) ** 2)) / span)


def _ratio(err: np.ndarray, ref: np.ndarray) -> float:
    if not np.all(np.isfinite(err)):
        return float("inf")
    den = np.sqrt(np.mean(ref**2))
    return float(np.sqrt(np.mean(err**2)) / den) if den > 0 else float("nan")


def _full(traj, predictor):
    idx = [traj.state_names.index(n) for n in predictor.state_names]
    return traj.states[:, idx], traj.inputs


class Persistence:
    """The reference that predicts no change: ``x[k+1] = x[k]``.

    Rolled out by :func:`evaluate` it holds the previous sample (one step), the
    window-start state (windows) and the first sample (full run); its
    ``rel_persistence`` is 1 by construction.

    Parameters
    ----------
    state_names : sequence of str
        The full state, in the data's names.
    learned_state_names : sequence of str
        The states it is scored on (those of the model it is a reference for).
    dt_s : float
    """

    kind = "discrete"

    def __init__(self, state_names, learned_state_names, dt_s: float):
        self.state_names = tuple(state_names)
        self.learned_state_names = tuple(learned_state_names)
        self.dt_s = float(dt_s)

    def step(self, x, u):
        """``x`` unchanged (a copy)."""
        return np.array(x, dtype=float, copy=True)


class TrueModel:
    """The true system as a discrete predictor: ``substeps`` RK4 steps of its ``rhs`` per ``dt_s``,
    no projection (the plant's own steps, as the data were simulated).

    Parameters
    ----------
    system : BaseSystem
    learned_state_names : sequence of str
        The states it is scored on.
    dt_s : float
    substeps : int, optional
        RK4 sub-steps per sample (default: the system's).
    """

    kind = "discrete"

    def __init__(self, system, learned_state_names, dt_s: float, substeps: int | None = None):
        self.system = system
        self.state_names = tuple(system.state_names)
        self.learned_state_names = tuple(learned_state_names)
        self.dt_s = float(dt_s)
        self.substeps = int(system.substeps if substeps is None else substeps)

    def step(self, x, u):
        """The system's state after ``dt_s`` with ``u`` held."""
        return self.system.step(x, u, dt_s=self.dt_s, substeps=self.substeps)


def noise_std_of(trajectories) -> dict | None:
    """The measurement noise ``{state: std}`` recorded in the trajectories' metadata (``noise_std``,
    set by :func:`~.data.generate_dataset`), or ``None`` when none of them carries noise."""
    out = {}
    for _, traj in trajectories:
        out.update({k: float(v) for k, v in (traj.metadata.get("noise_std") or {}).items() if v})
    return out or None


def noise_floor(
    system,
    learned_state_names,
    trajectories,
    *,
    window_s: float = 20.0,
    dt_s: float | None = None,
    substeps: int | None = None,
) -> dict | None:
    """:func:`evaluate` of the true ``system`` on noisy ``trajectories``, or ``None``.

    The true model starts from the noisy measurement (each sample, each window
    start, the first sample) and is scored against the noisy measurements: the
    error a perfect model gets on these data. For a state that barely moves in
    one step the one-step error is ``e[k] − e[k+1]``, i.e. an RMSE of about
    ``σ·√2``. ``None`` when ``system`` is ``None`` (data of unknown origin) or no
    trajectory records measurement noise (on noise-free data the floor is 0).

    Parameters
    ----------
    system : BaseSystem or None
        The system the data were simulated with.
    learned_state_names : sequence of str
    trajectories : list of (name, Trajectory)
    window_s : float, default=20.0
    dt_s : float, optional
        Sample interval (default: the first trajectory's).
    substeps : int, optional
        RK4 sub-steps (default: the ``substeps`` the first trajectory was simulated with, else the
        system's).

    Returns
    -------
    dict or None
        The result of :func:`evaluate`, plus ``"noise_std"``.
    """
    noise = noise_std_of(trajectories)
    if system is None or noise is None or not trajectories:
        return None
    first = trajectories[0][1]
    if dt_s is None:
        dt_s = float(first.time_s[1] - first.time_s[0])
    if substeps is None and first.metadata.get("method", "rk4") == "rk4":
        substeps = first.metadata.get("substeps")
    res = evaluate(TrueModel(system, learned_state_names, dt_s, substeps), trajectories, window_s=window_s)
    res["noise_std"] = noise
    return res


def _rollouts(predictor, trajectories, window_s, full, substeps):
    """Per trajectory: (label, true, one-step, window predictions, window truths, full run) of the
    learned states."""
    names = tuple(predictor.learned_state_names)
    li = [list(predictor.state_names).index(n) for n in names]
    step = stepper(predictor, substeps=substeps)
    dt = predictor.dt_s
    window_steps = int(round(window_s / dt))
    parts = []
    for label, traj in trajectories:
        dts = np.diff(traj.time_s)
        if not np.allclose(dts, dt, rtol=1e-9, atol=1e-9):
            raise UsageError(f"trajectory {label!r} is not sampled at the predictor's dt = {dt} s")
        x, u = _full(traj, predictor)
        with np.errstate(over="ignore", invalid="ignore"):
            one = np.where(np.isfinite(s := step(x[:-1], u[:-1])), s, np.nan)
        wp, wt = window_rollouts(step, x, u, window_steps)
        fp = rollout(step, x[0], u[:-1]) if full else None
        parts.append((label, x[:, li], one[:, li], wp[..., li], wt[..., li], None if fp is None else fp[:, li]))
    return names, parts


def _group(items, names, full):
    """The errors of the rollouts ``items`` taken as one group (one range per state)."""
    x_all = np.concatenate([p[1] for p in items])
    span = np.ptp(x_all, axis=0)
    res = {"range": {n: float(s) for n, s in zip(names, span)}, "one_step": {}, "window": {}, "full": {}}
    for i, n in enumerate(names):
        t1 = np.concatenate([p[1][1:, i] for p in items])
        p1 = np.concatenate([p[2][:, i] for p in items])
        x0 = np.concatenate([p[1][:-1, i] for p in items])
        res["one_step"][n] = {"nrmse": nrmse(p1, t1, span[i]), "rel_persistence": _ratio(p1 - t1, t1 - x0)}
        wp = np.concatenate([p[3][:, 1:, i].ravel() for p in items])
        wt = np.concatenate([p[4][:, 1:, i].ravel() for p in items])
        w0 = np.concatenate([np.broadcast_to(p[4][:, :1, i], p[4][:, 1:, i].shape).ravel() for p in items])
        res["window"][n] = {"nrmse": nrmse(wp, wt, span[i]), "rel_persistence": _ratio(wp - wt, wt - w0)}
        if full:
            fp = np.concatenate([p[5][:, i] for p in items])
            res["full"][n] = {"nrmse": nrmse(fp, x_all[:, i], span[i])}
    return res


def _mean_group(groups: list[dict]) -> dict:
    """The mean over trajectories of every figure of their groups (``inf`` if one is ``inf``)."""
    first = groups[0]
    res = {
        "range": {n: float(np.mean([g["range"][n] for g in groups])) for n in first["range"]},
        "n_trajectories": len(groups),
    }
    for horizon in ("one_step", "window", "full"):
        res[horizon] = {
            n: {k: float(np.mean([g[horizon][n][k] for g in groups])) for k in figs}
            for n, figs in first[horizon].items()
        }
    return res


def evaluate(
    predictor,
    trajectories,
    *,
    window_s: float = 20.0,
    full: bool = True,
    per_trajectory: bool = True,
    substeps: int | None = None,
) -> dict:
    """Errors of ``predictor`` on trajectories sampled at its ``dt_s``.

    Parameters
    ----------
    predictor : Surrogate, baseline or reference (:class:`Persistence`, :class:`TrueModel`)
        A full-state model (``state_names``, ``learned_state_names``, ``kind``, ``dt_s``,
        ``rhs`` or ``step``); errors are reported for the learned states.
    trajectories : list of (name, Trajectory)
    window_s : float, default=20.0
        Window length (the controller's horizon).
    full : bool, default=True
        Also free-run every trajectory from its first sample.
    per_trajectory : bool, default=True
        Also report each trajectory on its own (``"trajectories"``; the ``"mean"`` group is
        always there).
    substeps : int, optional
        RK4 sub-steps of a continuous predictor.

    Returns
    -------
    dict
        ``{"mean": group, "pooled": group, "trajectories": {name: group}, "window_s", "dt_s",
        "definition"}`` where ``group`` is ``{"range": {state: span}, "one_step": {state:
        {"nrmse", "rel_persistence"}}, "window": {...}, "full": {state: {"nrmse"}}}``.
        ``"mean"`` holds the mean over trajectories of the per-trajectory figures (its
        ``range`` is the mean per-trajectory range; it also has ``n_trajectories``);
        ``"pooled"`` takes the whole set as one group (see the module docstring).
    """
    names, parts = _rollouts(predictor, trajectories, window_s, full, substeps)
    per = {p[0]: _group([p], names, full) for p in parts}
    out = {
        "mean": _mean_group(list(per.values())),
        "pooled": _group(parts, names, full),
        "window_s": float(window_s),
        "dt_s": float(predictor.dt_s),
        "definition": NRMSE_DEFINITION,
    }
    if per_trajectory:
        out["trajectories"] = per
    return out


def mean_window_nrmse(predictor, trajectories, *, window_s: float = 20.0, group: str = "pooled") -> float:
    """Mean over learned states of the window NRMSE of ``group`` (the selection criterion).

    ``group="pooled"`` (default, the estimator's criterion) or ``"mean"`` (per-trajectory mean).
    """
    if group not in ("pooled", "mean"):
        raise UsageError(f"group must be 'pooled' or 'mean', got {group!r}")
    res = evaluate(predictor, trajectories, window_s=window_s, full=False, per_trajectory=False)
    vals = [v["nrmse"] for v in res[group]["window"].values()]
    return float(np.mean(vals)) if np.all(np.isfinite(vals)) else float("inf")
