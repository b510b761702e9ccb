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

Long free runs of a continuous system (a surrogate, a true model) are one call of
a CasADi ``mapaccum`` over the same RK4 of its ``casadi_rhs`` instead of a Python
loop of numpy steps (a 1-kHz record of 25 000 samples is that many steps, each a
handful of small numpy calls): the same arithmetic to round-off, the same
projection and divergence rule. Batches of many short windows stay in numpy,
which is vectorised over the batch; so do discrete predictors and systems whose
right-hand side has no CasADi form.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from sindyc_ev.errors import SindycEvError, UsageError
from sindyc_ev.system import BaseSystem, rk4

__all__ = ["stepper", "rollout", "window_rollouts", "COMPILED_MIN_STEPS", "COMPILED_MAX_BATCH"]

StepFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: Rollouts of at least this many steps of a continuous system go through the compiled loop.
COMPILED_MIN_STEPS = 200
#: ... when the batch holds at most this many initial states (one call each); wider batches of
#: short windows are cheaper vectorised in numpy.
COMPILED_MAX_BATCH = 8
#: A state beyond this magnitude (or non-finite) is a divergence: NaN from there on.
DIVERGED_ABOVE = 1e12


class Stepper:
    """``(x, u) -> x_next`` over one step (numpy, vectorised over leading axes), and, for a continuous
    :class:`~sindyc_ev.system.BaseSystem`, the same step as a CasADi function for long rollouts.

    Made by :func:`stepper`; :func:`rollout` picks the path.
    """

    def __init__(self, numeric: StepFn, predictor=None, dt_s: float = 0.0, substeps: int = 1, bounds=()):
        self._numeric, self._predictor = numeric, predictor
        self._dt, self._n, self._bounds = dt_s, substeps, tuple(bounds)
        self._symbolic = None  # built on first use; False: the predictor has no CasADi form
        self._loops: dict[int, Any] = {}  # mapaccum per number of steps

    def __call__(self, x, u):
        return self._numeric(x, u)

    @property
    def compilable(self) -> bool:
        return self._predictor is not None and self._step_function() is not None

    def _step_function(self):
        """CasADi ``G(x, u) -> x_next``: RK4 substeps of ``casadi_rhs``, the projection (NaN kept, unlike
        ``fmax``) and the divergence rule of :func:`rollout`; None without a CasADi form."""
        if self._symbolic is None:
            try:
                import casadi as ca

                with warnings.catch_warnings():  # a numpy call on a symbol: casadi's notice, then numpy here
                    warnings.simplefilter("ignore", FutureWarning)
                    f = self._predictor.casadi_rhs
                x = ca.SX.sym("x", self._predictor.n_states)
                u = ca.SX.sym("u", self._predictor.n_inputs)
                xn = rk4(f, x, u, self._dt / self._n, self._n)
                rows = [xn[i] for i in range(xn.shape[0])]
                for i, lo, hi in self._bounds:
                    if np.isfinite(lo):
                        rows[i] = ca.if_else(rows[i] < lo, lo, rows[i])
                    if np.isfinite(hi):
                        rows[i] = ca.if_else(rows[i] > hi, hi, rows[i])
                rows = [ca.if_else(ca.fabs(r) < DIVERGED_ABOVE, r, np.nan) for r in rows]
                self._symbolic = ca.Function("rollout_step", [x, u], [ca.vertcat(*rows)])
            except SindycEvError:  # no closed form (a library without one, a numpy-only rhs): numpy
                self._symbolic = False
        return self._symbolic or None

    def trajectory(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The compiled free run from one state ``x0`` (n_states,) under ``inputs`` (n_steps, n_inputs):
        shape (n_steps + 1, n_states)."""
        n = inputs.shape[0]
        loop = self._loops.get(n)
        if loop is None:
            loop = self._loops[n] = self._step_function().mapaccum("rollout", n)
        out = np.empty((n + 1, x0.size))
        out[0] = x0
        out[1:] = np.asarray(loop(x0, inputs.T)).T
        return out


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
    n = 1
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
    compiled = predictor if predictor.kind == "continuous" and isinstance(predictor, BaseSystem) else None
    if not bounds:
        return Stepper(raw, compiled, dt, n)

    def step(x, u):
        xn = np.array(raw(x, u), dtype=float, copy=True)
        for i, lo, hi in bounds:
            xn[..., i] = np.clip(xn[..., i], lo, hi)
        return xn

    return Stepper(step, compiled, dt, n, bounds)


def rollout(step: StepFn, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Free-run ``step`` from ``x0`` under ZOH ``inputs``.

    A :class:`Stepper` of a continuous system runs :data:`COMPILED_MIN_STEPS` or more steps of a batch
    of at most :data:`COMPILED_MAX_BATCH` states through its compiled loop (module docstring).

    Parameters
    ----------
    step : callable ``(x, u) -> x_next`` (a :class:`Stepper` from :func:`stepper`)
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
    if (
        isinstance(step, Stepper)
        and u.shape[1] >= COMPILED_MIN_STEPS
        and x0.shape[0] <= COMPILED_MAX_BATCH
        and step.compilable
    ):
        for b in range(x0.shape[0]):
            out[b] = step.trajectory(x0[b], u[b])
        return out[0] if single else out
    out[:, 0] = x0
    x = x0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(u.shape[1]):
            x = step(x, u[:, k])
            x = np.where(np.isfinite(x) & (np.abs(x) < DIVERGED_ABOVE), x, np.nan)
            out[:, k + 1] = x
    return out[0] if single else out


def window_rollouts(
    step: StepFn, states: np.ndarray, inputs: np.ndarray, window_steps: int, stride: int | None = None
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
