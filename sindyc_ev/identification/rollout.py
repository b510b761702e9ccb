"""Fixed-step rollouts with zero-order-hold inputs (the package's one RK4, :func:`sindyc_ev.system.rk4`; the thesis's ``rk4u``).

Everything here works on the *full* state of the system (the one state
convention of :class:`~sindyc_ev.system.BaseSystem`) and is vectorised over a
batch of initial states, so that all 20-s windows of a data set are rolled out
at once. Nothing goes through ``SINDy.simulate`` (which interpolates the inputs
cubically and drops the last sample).

A *predictor* is any object with ``kind`` and ``dt_s`` and either
``rhs(x, u)`` (continuous) or ``step(x, u)`` (discrete) on arrays whose last
axis is the state / input: a :class:`~.surrogate.Surrogate`, the baselines of
:mod:`.baselines`, or any system.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.system import rk4

__all__ = ["stepper", "rollout", "window_rollouts"]

Stepper = Callable[[np.ndarray, np.ndarray], np.ndarray]


def stepper(predictor, dt_s: float | None = None, substeps: int | None = None) -> Stepper:
    """A function ``(x, u) -> x_next`` advancing the state by one step ``dt_s``.

    Continuous predictors take ``substeps`` RK4 steps of ``rhs`` (default: the
    predictor's ``substeps`` or 2); discrete predictors require ``dt_s`` to be
    their own step. Every predictor gets the same known physics of the plant:
    the state is projected onto the predictor's ``enforced_bounds`` after each
    step (the EV's ``v ≥ 0``: the vehicle stops instead of reversing), so
    surrogates and baselines are compared on equal terms.
    """
    dt = predictor.dt_s if dt_s is None else float(dt_s)
    if predictor.kind == "discrete":
        if abs(dt - predictor.dt_s) > 1e-12:
            raise UsageError(f"a discrete predictor steps {predictor.dt_s} s, asked for {dt} s")
        raw = predictor.step
    else:
        n = int(substeps if substeps is not None else getattr(predictor, "substeps", 2))
        raw = lambda x, u: rk4(predictor.rhs, x, u, dt / n, n)  # noqa: E731
    bounds = [
        (predictor.states.index(name), lo, hi) for name, (lo, hi) in getattr(predictor, "enforced_bounds", {}).items()
    ]
    if not bounds:
        return raw

    def step(x, u):
        xn = np.array(raw(x, u), dtype=float, copy=True)
        for i, lo, hi in bounds:
            xn[..., i] = np.clip(xn[..., i], lo, hi)
        return xn

    return step


def rollout(step: Stepper, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Free-run ``step`` from ``x0`` under ZOH ``inputs``.

    Parameters
    ----------
    step : callable ``(x, u) -> x_next``
    x0 : ndarray of shape (n_states,) or (batch, n_states)
    inputs : ndarray of shape (n_steps, n_inputs) or (batch, n_steps, n_inputs)

    Returns
    -------
    ndarray of shape (n_steps + 1, n_states) or (batch, n_steps + 1, n_states)
        Non-finite once a rollout diverges (no warning is raised for that).
    """
    x0 = np.asarray(x0, dtype=float)
    u = np.asarray(inputs, dtype=float)
    single = x0.ndim == 1
    if single:
        x0, u = x0[None], u[None]
    out = np.empty((x0.shape[0], u.shape[1] + 1, x0.shape[1]))
    out[:, 0] = x0
    x = x0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(u.shape[1]):
            x = step(x, u[:, k])
            x = np.where(np.isfinite(x) & (np.abs(x) < 1e12), x, np.nan)
            out[:, k + 1] = x
    return out[0] if single else out


def window_rollouts(
    step: Stepper, states: np.ndarray, inputs: np.ndarray, window_steps: int, stride: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Roll out every window of ``window_steps`` steps, re-initialised from the true state.

    Parameters
    ----------
    step : callable ``(x, u) -> x_next``
    states : ndarray of shape (n_samples, n_states)
        True states.
    inputs : ndarray of shape (n_samples, n_inputs)
        ZOH inputs (row k applies on [t_k, t_{k+1})).
    window_steps : int
    stride : int, optional
        Steps between window starts; default ``window_steps`` (non-overlapping).

    Returns
    -------
    predicted, true : ndarray of shape (n_windows, window_steps + 1, n_states)
    """
    n = states.shape[0]
    stride = window_steps if stride is None else int(stride)
    starts = np.arange(0, n - window_steps, stride)
    if starts.size == 0:
        raise UsageError(f"a trajectory of {n} samples is shorter than one window of {window_steps} steps")
    idx = starts[:, None] + np.arange(window_steps + 1)[None]
    true = states[idx]
    pred = rollout(step, true[:, 0], inputs[idx[:, :-1]])
    return pred, true
