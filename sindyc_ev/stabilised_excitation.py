"""Closed-loop excitation of unstable and integrating plants: a stabilising LQR plus a dither.

An open-loop signal cannot excite an upright pendulum (an unstable equilibrium), a free cart (an
integrator) or a reactor near its runaway branch: the state leaves its bounds within a few
time constants. Here the plant runs under a stabilising state feedback around an equilibrium
``(x0, u0)`` and the excitation signal is added to its input as a *dither*::

    u_k = sat(u0 − K (x_k − x0) + d_k),   d_k = amplitude · half_range · r_k

with ``r_k`` an open-loop signal of :mod:`sindyc_ev.signals` (PRBS, multisine, ... held
``min_dwell`` samples) and ``sat`` the input bounds. ``K`` is the discrete-time LQR
(:func:`dlqr`) of the zero-order-hold discretisation (:func:`zoh`) of the Jacobian
linearisation at ``(x0, u0)``, with Bryson's weights (:func:`bryson_weights`): the controller
runs at the sample interval, as a real experiment's would. ``u0`` is solved for
(:func:`equilibrium_input`). Each trajectory logs ``dither_NAME`` and ``feedback_NAME`` (the
unsaturated ``u0 − K (x − x0)``) beside the applied input, and its metadata says the data are
closed-loop, with ``K``, the eigenvalues and the share of saturated samples.

SINDyC from closed-loop data: the feedback makes the input a function of the state, which
alone would make ``u`` and ``x`` collinear in the regression; the dither is independent of the
state, so the regression still separates the input's effect from the state's (the data are
informative as long as the dither is persistently exciting and not drowned by the feedback).

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.stabilised_excitation import lqr
>>> gain = lqr(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))
>>> bool(np.all(gain.closed_loop_eigenvalues.real < 0)), np.round(gain.k, 3).tolist()
(True, [[1.0, 1.732]])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import SimulationError, UsageError
from sindyc_ev.signals import (
    INPUT_SIGNAL_KINDS,
    ExcitationDesign,
    _outside,
    excitation_range,
    normalised_signal,
    sample_times,
)
from sindyc_ev.simulation import Trajectory, simulate

__all__ = [
    "LQRGain",
    "lqr",
    "dlqr",
    "zoh",
    "bryson_weights",
    "equilibrium_input",
    "stabilising_gain",
    "excite_closed_loop",
    "ClosedLoopExcitation",
    "CLOSED_LOOP_NOTE",
]

#: What ``dataset.json`` says of closed-loop data.
CLOSED_LOOP_NOTE = (
    "closed-loop data: the input is u = sat(u0 - K (x - x0) + dither), a stabilising discrete LQR "
    "around (x0, u0) plus the excitation signal as dither; each CSV logs dither_NAME and "
    "feedback_NAME (the unsaturated u0 - K (x - x0)) beside the applied input"
)


@dataclass(frozen=True)
class LQRGain:
    """A linear-quadratic regulator ``u = −K x``.

    Attributes
    ----------
    k : ndarray of shape (n_inputs, n_states)
    p : ndarray of shape (n_states, n_states)
        The Riccati solution.
    closed_loop_eigenvalues : ndarray of complex
        Eigenvalues of ``A − B K`` (continuous: real parts < 0; discrete: moduli < 1).
    discrete : bool
    """

    k: np.ndarray
    p: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    discrete: bool


def _check_weights(a, b, q, r):
    a, b, q, r = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (a, b, q, r))
    n, m = b.shape
    if a.shape != (n, n) or q.shape != (n, n) or r.shape != (m, m):
        raise UsageError(
            f"LQR needs A ({n}, {n}), B ({n}, {m}), Q ({n}, {n}), R ({m}, {m}); got {a.shape}, {q.shape}, {r.shape}"
        )
    if not all(np.all(np.isfinite(x)) for x in (a, b, q, r)):
        raise UsageError("LQR: A, B, Q and R must be finite")
    return a, b, q, r


def _riccati(solver, a, b, q, r, what: str):
    from scipy import linalg

    try:
        p = solver(a, b, q, r)
    except (linalg.LinAlgError, ValueError) as exc:
        raise UsageError(
            f"no stabilising LQR: the {what} Riccati equation has no stabilising solution ({exc}); "
            "the linearisation is not stabilisable through the inputs (a mode the inputs cannot "
            "move is unstable or a free integrator)"
        ) from None
    if not np.all(np.isfinite(p)):
        raise UsageError(f"no stabilising LQR: the {what} Riccati solution is not finite")
    return p


def lqr(a, b, q, r) -> LQRGain:
    """Continuous-time LQR: ``K = R⁻¹ Bᵀ P`` with ``P`` from :func:`scipy.linalg.solve_continuous_are`.

    Raises ``UsageError`` when ``(A, B)`` is not stabilisable or ``A − B K`` is not stable.
    """
    a, b, q, r = _check_weights(a, b, q, r)
    from scipy import linalg

    p = _riccati(linalg.solve_continuous_are, a, b, q, r, "continuous")
    k = np.linalg.solve(r, b.T @ p)
    lam = np.linalg.eigvals(a - b @ k)
    if not np.all(lam.real < 0):
        raise UsageError(f"no stabilising LQR: A − B K has eigenvalues {lam} with a real part >= 0")
    return LQRGain(k, p, lam, False)


def dlqr(a_d, b_d, q, r) -> LQRGain:
    """Discrete-time LQR: ``K = (R + Bᵀ P B)⁻¹ Bᵀ P A`` with ``P`` from
    :func:`scipy.linalg.solve_discrete_are`. Raises ``UsageError`` when it does not stabilise."""
    a, b, q, r = _check_weights(a_d, b_d, q, r)
    from scipy import linalg

    p = _riccati(linalg.solve_discrete_are, a, b, q, r, "discrete")
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    lam = np.linalg.eigvals(a - b @ k)
    if not np.all(np.abs(lam) < 1):
        raise UsageError(f"no stabilising LQR: A − B K has eigenvalues {lam} of modulus >= 1")
    return LQRGain(k, p, lam, True)


def zoh(a, b, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation ``(A_d, B_d)`` of ``xdot = A x + B u`` at ``dt_s`` (one
    matrix exponential of ``[[A, B], [0, 0]]``)."""
    from scipy.linalg import expm

    a, b = np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(b, dtype=float))
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a, b
    e = expm(block * float(dt_s))
    return e[:n, :n], e[:n, n:]


def _half_ranges(lo, hi, fallback):
    half = 0.5 * (hi - lo)
    return np.where(np.isfinite(half) & (half > 0), half, fallback)


def bryson_weights(system) -> tuple[np.ndarray, np.ndarray]:
    """Bryson's rule: ``Q = diag(1 / h_x²)``, ``R = diag(1 / h_u²)`` with ``h`` the half range of
    each state's and input's bounds (a state without two finite bounds: its :attr:`scales`).

    A deviation of half the allowed range costs the same for every signal, so the feedback keeps
    the states inside their bounds while the dither uses the input's range.
    """
    slo, shi = system.bounds_arrays("state")
    hx = _half_ranges(slo, shi, system.scale_vector(system.state_names))
    ulo, uhi = excitation_range(system)
    hu = _half_ranges(ulo, uhi, system.scale_vector(system.input_names))
    return np.diag(1.0 / hx**2), np.diag(1.0 / hu**2)


def equilibrium_input(system, x0, u_guess=None, *, tol: float = 1e-6) -> np.ndarray:
    """The input within the bounds that holds ``x0`` still: ``argmin_u ‖f(x0, u) / scale‖``
    (:func:`scipy.optimize.least_squares`, from ``u_guess`` or mid-range).

    Raises ``UsageError`` naming the fastest-moving state when no input makes ``x0`` an
    equilibrium (scaled rate above ``tol``).
    """
    from scipy.optimize import least_squares

    x0 = np.asarray(x0, dtype=float)
    lo, hi = system.bounds_arrays("input")
    u = system.nominal_input() if u_guess is None else np.asarray(u_guess, dtype=float)
    sx = system.scale_vector(system.state_names)

    def resid(uu):
        return np.asarray(system.rhs(x0, uu), dtype=float).ravel() / sx

    if not np.all(np.isfinite(resid(u))):
        raise UsageError(f"{system.name}: the right-hand side is not finite at x0 = {x0.tolist()}; choose another --x0")
    free = lo >= hi  # a fixed input
    if np.any(free):
        return np.where(free, lo, u)
    sol = least_squares(resid, np.clip(u, lo, hi), bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    rate = resid(sol.x)
    if np.max(np.abs(rate)) > tol:
        i = int(np.argmax(np.abs(rate)))
        raise UsageError(
            f"--x0 {dict(zip(system.state_names, x0.tolist()))} is not an equilibrium of {system.name} for "
            f"any input within its bounds (at best d{system.state_names[i]}/dt = {rate[i] * sx[i]:.3g}); "
            "closed-loop excitation stabilises an equilibrium: give --x0 one (e.g. velocities 0)"
        )
    return sol.x


def stabilising_gain(system, x0, u0, dt_s: float) -> tuple[LQRGain, np.ndarray]:
    """The discrete LQR of :func:`bryson_weights` on the ZOH linearisation at ``(x0, u0)``, and the
    open-loop (continuous) eigenvalues of that linearisation."""
    a, b, _ = system.linearize(np.asarray(x0, dtype=float), np.asarray(u0, dtype=float))
    q, r = bryson_weights(system)
    ad, bd = zoh(a, b, dt_s)
    try:
        gain = dlqr(ad, bd, q, r)
    except UsageError as exc:
        raise UsageError(f"{system.name} at --x0 {np.asarray(x0).tolist()}: {exc}") from None
    return gain, np.linalg.eigvals(a)


def _closed_loop_cause(name, value, t_s, lo, hi) -> str:
    return (
        f"{name} = {value:.4g} at t = {t_s:g} s leaves its bounds [{lo:g}, {hi:g}] under closed-loop "
        "excitation (LQR around --x0 plus the dither): the dither pushes it out or saturates the input; "
        "lower --amplitude (the dither's share of the input range) or shorten --dwell"
    )


def _signed(x: np.ndarray) -> list:
    return [complex(v).real if abs(complex(v).imag) == 0 else [complex(v).real, complex(v).imag] for v in x]


def excite_closed_loop(
    system,
    kind: str = "am-prbs",
    *,
    duration_s: float = 600.0,
    dt_s: float = 1.0,
    seed: int = 0,
    x0=None,
    u0=None,
    amplitude: float = 0.5,
    min_dwell: int = 2,
    substeps: int = 10,
) -> Trajectory:
    """Simulate ``system`` under a stabilising LQR around ``(x0, u0)`` with the signal as dither.

    Parameters
    ----------
    system : System
        Every input needs finite bounds (the dither's range and the saturation).
    kind : {"prbs", "am-prbs", "multisine", "chirp", "steps"}, default="am-prbs"
        The dither's signal (:data:`sindyc_ev.signals.SIGNALS`), seed ``seed + 7919 j`` for input ``j``.
    duration_s, dt_s, seed, amplitude, min_dwell, substeps
        As :func:`sindyc_ev.signals.excite`; ``amplitude`` is the dither's share of each
        input's half range and ``min_dwell`` its hold time in samples.
    x0 : array-like, optional
        The equilibrium held, also the initial state (default: the system's default state).
    u0 : array-like, optional
        Its input (default: solved, :func:`equilibrium_input`).

    Returns
    -------
    Trajectory
        With ``extras`` ``dither_NAME`` and ``feedback_NAME`` per input and
        ``metadata["excitation"]["closed_loop"]`` (gain, eigenvalues, saturation share).
    """
    if kind not in INPUT_SIGNAL_KINDS:
        raise UsageError(
            f"closed-loop excitation takes a dither signal, one of {', '.join(INPUT_SIGNAL_KINDS)}; got {kind!r}"
        )
    if not 0 < amplitude <= 1:
        raise UsageError(f"amplitude must be in (0, 1], got {amplitude!r}")
    lo, hi = excitation_range(system)
    free = [n for n, a, b in zip(system.input_names, lo, hi) if not (np.isfinite(a) and np.isfinite(b))]
    if free:
        raise UsageError(
            f"input(s) {free} of {system.name} have no finite bounds; give input_bounds={{name: (lower, upper)}} "
            "so that the dither knows their range and the feedback its saturation"
        )
    x0 = system.default_x0() if x0 is None else np.asarray(x0, dtype=float)
    u0 = equilibrium_input(system, x0) if u0 is None else np.asarray(u0, dtype=float)
    gain, open_eig = stabilising_gain(system, x0, u0, dt_s)
    t = sample_times(duration_s, dt_s)
    n = t.size
    half = 0.5 * (hi - lo)
    r = np.column_stack([normalised_signal(kind, n, dt_s, seed + 7919 * j, min_dwell) for j in range(system.n_inputs)])
    dither = amplitude * half * r
    feedback = np.empty_like(dither)
    slo, shi = system.bounds_arrays("state")
    k_step = iter(range(n - 1))

    def policy(t_k, x):
        out = np.flatnonzero(_outside(x, slo, shi))
        if out.size:
            i = int(out[0])
            raise UsageError(_closed_loop_cause(system.state_names[i], x[i], t_k, slo[i], shi[i]))
        k = next(k_step)
        feedback[k] = u0 - gain.k @ (x - x0)
        return np.clip(feedback[k] + dither[k], lo, hi)

    try:
        traj = simulate(system, t, x0, policy=policy, substeps=substeps)
    except SimulationError as exc:
        raise UsageError(f"{system.name}: {exc} under closed-loop excitation; lower --amplitude") from None
    xl = traj.states[-1]
    out = np.flatnonzero(_outside(xl, slo, shi))
    if out.size:
        i = int(out[0])
        raise UsageError(_closed_loop_cause(system.state_names[i], xl[i], t[-1], slo[i], shi[i]))
    feedback[-1] = u0 - gain.k @ (xl - x0)
    wanted = feedback + dither
    saturated = np.any(np.abs(traj.inputs[:-1] - wanted[:-1]) > 1e-12 * np.maximum(1.0, np.abs(wanted[:-1])), axis=1)
    info = {
        "kind": kind,
        "seed": int(seed),
        "dt_s": float(dt_s),
        "amplitude": float(amplitude),
        "min_dwell": int(min_dwell),
        "x0": x0.tolist(),
        "duration_s": float(t[-1] - t[0]),
        "closed_loop": {
            "controller": "discrete LQR (Bryson weights) on the ZOH linearisation at (x0, u0)",
            "u0": u0.tolist(),
            "gain": gain.k.tolist(),
            "open_loop_eigenvalues": _signed(open_eig),
            "closed_loop_eigenvalues_discrete": _signed(gain.closed_loop_eigenvalues),
            "saturation_share": float(np.mean(saturated)),
        },
    }
    extras = {}
    for j, name in enumerate(system.input_names):
        extras[f"dither_{name}"] = dither[:, j].copy()
        extras[f"feedback_{name}"] = feedback[:, j].copy()
    return traj.replace(metadata=dict(traj.metadata, excitation=info), extras=extras)


class ClosedLoopExcitation(ExcitationDesign):
    """The excitation design of closed-loop experiments: every run under :func:`excite_closed_loop`
    around one equilibrium, the dataset's runs those of the default design.

    Parameters
    ----------
    x0 : array-like, optional
        The equilibrium (default: the system's default state; the runs start there).
    u0 : array-like, optional
        Its input (default: solved).
    """

    def __init__(self, x0=None, u0=None):
        self.x0 = None if x0 is None else np.asarray(x0, dtype=float)
        self.u0 = None if u0 is None else np.asarray(u0, dtype=float)

    def check(self, system, dt_s: float) -> None:
        """Raise ``UsageError`` unless an input holds the design's ``x0`` still and the LQR at ``dt_s``
        stabilises it (what every run will need; cheap, so a command checks it before any run)."""
        x0 = system.default_x0() if self.x0 is None else self.x0
        u0 = equilibrium_input(system, x0) if self.u0 is None else self.u0
        stabilising_gain(system, x0, u0, dt_s)

    def excite(self, system, kind, *, duration_s, dt_s, seed, x0, amplitude, min_dwell, substeps) -> Trajectory:
        """:func:`excite_closed_loop` around the design's equilibrium (``x0``, if given, wins)."""
        return excite_closed_loop(
            system,
            kind,
            duration_s=duration_s,
            dt_s=dt_s,
            seed=seed,
            x0=self.x0 if x0 is None else x0,
            u0=self.u0,
            amplitude=amplitude,
            min_dwell=min_dwell,
            substeps=substeps,
        )

    def dataset_runs(self, system, signal, *, n_train, seed, duration_s, validation_duration_s):
        """The default design's runs; the metadata says the data are closed-loop."""
        runs, meta = super().dataset_runs(
            system,
            signal,
            n_train=n_train,
            seed=seed,
            duration_s=duration_s,
            validation_duration_s=validation_duration_s,
        )
        x0 = system.default_x0() if self.x0 is None else self.x0
        return runs, dict(
            meta, closed_loop={"note": CLOSED_LOOP_NOTE, "x0": dict(zip(system.state_names, x0.tolist()))}
        )
