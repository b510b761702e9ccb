"""Time in a receding-horizon loop: the step against the system's time scale, and step budgets.

A control step much longer than the fastest motion of the plant cannot act on it: one step of
7.95 s on an oscillator of period 6 s is three inputs for the whole run. :func:`time_scale_s` is
``1 / max |λ|`` over the nonzero eigenvalues of the system's linearisation (the fastest mode's
time constant, or ``1/ω`` of an oscillation), and :func:`check_control_step` says when a step is
longer than :data:`MAX_STEPS_PER_TIME_SCALE` of them. A reference file's breakpoints give a
step only when they are evenly spaced (:func:`regular_step_s`): ``0, 8, 16, 16.1, 24`` describe a
set-point sequence, not a sample time.

:class:`StepDeadline` turns a wall budget of one controller step (``step_budget_s``) into the
remaining time a solver may take: the controllers give it to their solvers as their own time limit
(IPOPT through an iteration callback, OSQP's and DAQP's ``time_limit``), so a slow solve stops at
the budget instead of being discarded after it returns. FATROP has no time limit (its iterations
are bounded by ``max_iter``); a step whose budget is spent makes no retry.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.control.timing import regular_step_s
>>> regular_step_s(np.array([0.0, 0.5, 1.0, 1.5]))
0.5
>>> regular_step_s(np.array([0.0, 8.0, 16.0, 16.1, 24.0])) is None
True
"""

from __future__ import annotations

import math
import time

import numpy as np

__all__ = [
    "MAX_STEPS_PER_TIME_SCALE",
    "StepDeadline",
    "check_control_step",
    "regular_step_s",
    "time_scale_s",
]

#: A control step longer than this many of the system's time scales (:func:`time_scale_s`) is
#: refused when it was inferred, warned about when it was given.
MAX_STEPS_PER_TIME_SCALE = 1.0
#: Breakpoints are evenly spaced when every interval is within this share of their median.
REGULAR_REL_TOL = 1e-6


def regular_step_s(time_s) -> float | None:
    """The interval of evenly spaced times (within :data:`REGULAR_REL_TOL`), else None."""
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        return None
    d = np.diff(t)
    med = float(np.median(d))
    if not (math.isfinite(med) and med > 0) or np.max(np.abs(d - med)) > REGULAR_REL_TOL * med:
        return None
    return med


def time_scale_s(system, x0=None, u0=None) -> float | None:
    """``1 / max |λ|`` of the nonzero eigenvalues of ``system``'s linearisation at ``(x0, u0)``
    (default: its default state and nominal input), in s; None for a discrete system, a system
    without a right-hand side, a non-finite linearisation or one without a nonzero eigenvalue."""
    if getattr(system, "kind", "continuous") == "discrete":
        return None
    try:
        x = system.default_x0() if x0 is None else np.asarray(x0, dtype=float)
        u = system.nominal_input() if u0 is None else np.asarray(u0, dtype=float)
        a, _, _ = system.linearize(x, u)
    except Exception:  # a data-only system, a point where the rhs is not differentiable
        return None
    if not np.all(np.isfinite(a)):
        return None
    lam = np.abs(np.linalg.eigvals(a))
    lam = lam[lam > 1e-9 * max(1.0, float(lam.max(initial=0.0)))]
    return None if lam.size == 0 else float(1.0 / lam.max())


def check_control_step(dt_s: float, tau_s: float | None) -> str | None:
    """Why ``dt_s`` is too long for the time scale ``tau_s`` (None when it is not, or unknown)."""
    if tau_s is None or dt_s <= MAX_STEPS_PER_TIME_SCALE * tau_s:
        return None
    return (
        f"the controller step {dt_s:g} s is {dt_s / tau_s:.3g} x the system's time scale {tau_s:.3g} s "
        "(1/|λ| of the fastest eigenvalue of its linearisation at x0): the controller cannot act on "
        f"that motion; give --dt {suggested_step_s(tau_s):g} or smaller"
    )


def suggested_step_s(tau_s: float) -> float:
    """A tenth of the time scale, rounded down to one significant digit."""
    target = tau_s / 10.0
    mag = 10.0 ** math.floor(math.log10(target))
    return math.floor(target / mag) * mag


class StepDeadline:
    """The wall-clock end of the current controller step (``time.perf_counter`` seconds).

    ``budget_s`` None: no deadline (:meth:`remaining_s` is inf).
    """

    def __init__(self, budget_s: float | None = None):
        self.budget_s = budget_s
        self.end = math.inf

    def start(self) -> None:
        """The step begins now."""
        self.end = math.inf if self.budget_s is None else time.perf_counter() + self.budget_s

    def remaining_s(self) -> float:
        """Seconds left in the step (<= 0: spent; inf without a budget)."""
        return self.end - time.perf_counter() if self.budget_s is not None else math.inf

    def spent(self) -> bool:
        return self.remaining_s() <= 0.0
