"""Health of a closed-loop run: a run that failed is reported as a failure, never as a result.

A receding-horizon controller that could not solve most of its steps still "drives": the
closed loop applies its fallback input and the plant moves (or stands still), so every
metric gets a value. Without a verdict, a loop that fell back on every step of FTP-75
reads as ``0.0 Wh (-100.00 %)``. :func:`assess` gives the verdict from the run's metrics
and :class:`HealthCriteria`:

* the share of steps that fell back is at most ``max_fallback_share`` (default 0.5);
* no metric is NaN or infinite, and the plant state stayed finite;
* the run was not stopped because its controller steps ran past their step budgets by more than
  :data:`~sindyc_ev.closed_loop.MAX_BUDGET_OVERRUN_S` in total (``stopped_over_budget_at_s``);
* no state left a bound by more than ``bound_tolerance_rel`` of that bound's range (a tracking
  run's ``max_violation_rel``, :func:`bound_excess_rel`): 1e-4 rad beyond ±π is the integrator's
  rounding, 0.69 cm above a 0–20 cm tank's top is a violation;
* at most ``max_outside_envelope_share`` of the steps asked the controller's surrogate about a state
  outside its training data (``state_outside_training_envelope_steps``, counted by the closed
  loop, else ``outside_training_envelope_steps``, states and inputs; a prediction model without a
  training envelope is not checked): beyond it the run was decided by the surrogate's
  extrapolation;
* the application's own criteria hold: a subclass of :class:`HealthCriteria` adds its fields
  and their checks (:meth:`HealthCriteria.application_reasons`; the EV's distance and battery
  criteria: :class:`sindyc_ev.ev.health.VehicleHealthCriteria`).

:func:`percent_change` gives a percentage only against a reference that is not near zero
(and for a healthy run); otherwise ``None`` and the reason, so that no report prints
"-100 %" or "-4329873350 %".

Examples
--------
>>> from sindyc_ev.health import HealthCriteria, assess
>>> m = {"steps": 10, "fallback_steps": 9}
>>> h = assess(m, HealthCriteria())
>>> h["ok"], h["reasons"][0]
(False, '9 of 10 steps fell back (more than 50 %)')
>>> percent_change(5.0, 1e-9)
(None, 'the reference 1e-09 is near zero (|reference| < 1)')
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from sindyc_ev.errors import ParameterError

__all__ = [
    "HealthCriteria",
    "assess",
    "bound_excess_rel",
    "bound_ranges",
    "nonfinite_fields",
    "percent_change",
    "MIN_REFERENCE",
]

#: Smallest |reference| a percentage is computed against (in the reference's unit, Wh for energy).
MIN_REFERENCE = 1.0


@dataclass(frozen=True)
class HealthCriteria:
    """When a closed-loop run counts as failed (see the module docstring).

    Every field is a finite number (checked for a subclass's fields too). An application
    subclasses it with its own fields and overrides :meth:`application_reasons`; :func:`assess`
    applies the generic criteria, then the application's.

    Parameters
    ----------
    max_fallback_share : float, default=0.5
        Largest share of steps that may fall back (the controller's input not used).
    bound_tolerance_rel : float, default=0.001
        A state further outside a bound than this share of the bound's range (upper − lower; a
        one-sided bound: its magnitude or the state's scale, at least 1) is a violation, and a run
        with one is FAILED (tracking runs).
    max_outside_envelope_share : float, default=0.1
        Largest share of steps whose state lies outside the prediction surrogate's training
        envelope (beyond its margin); more is FAILED.
    """

    max_fallback_share: float = 0.5
    bound_tolerance_rel: float = 1e-3
    max_outside_envelope_share: float = 0.1

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(f"health criterion {f.name} must be a finite number, got {value!r}")
        for name in ("max_fallback_share", "max_outside_envelope_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ParameterError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.bound_tolerance_rel < 0:
            raise ParameterError(f"bound_tolerance_rel must be >= 0, got {self.bound_tolerance_rel}")

    def application_reasons(self, metrics: dict) -> list[str]:
        """Why ``metrics`` fail the application's own criteria (none here)."""
        return []

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict | None) -> HealthCriteria:
        """From a ``[health]`` table (unknown keys are an error naming the known ones)."""
        data = dict(data or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown health criteria {unknown}; known: {', '.join(sorted(known))}")
        return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in data.items()})


def nonfinite_fields(metrics, prefix: str = "") -> list[str]:
    """Dotted names of every NaN or infinite number in a (nested) metrics dict or list."""
    out = []
    if isinstance(metrics, dict):
        for k, v in metrics.items():
            out += nonfinite_fields(v, f"{prefix}{k}.")
    elif isinstance(metrics, (list, tuple)):
        for i, v in enumerate(metrics):
            out += nonfinite_fields(v, f"{prefix}{i}.")
    elif isinstance(metrics, (float, np.floating)) and not math.isfinite(float(metrics)):
        out.append(prefix.rstrip("."))
    return out


def assess(metrics: dict, criteria: HealthCriteria | None = None, *, states=None, time_s=None) -> dict:
    """The verdict on one closed-loop run.

    Parameters
    ----------
    metrics : dict
        The run's metrics (``steps``, ``fallback_steps``, and what the application's criteria read).
    criteria : HealthCriteria, optional
        Default: ``HealthCriteria()``.
    states, time_s : array-like, optional
        The plant's state trajectory, checked for non-finite values.

    Returns
    -------
    dict
        ``{"ok": bool, "reasons": [str, ...], "criteria": {...}}``.
    """
    c = criteria or HealthCriteria()
    reasons = []
    steps, fallbacks = int(metrics.get("steps", 0)), int(metrics.get("fallback_steps", 0))
    if metrics.get("stopped_over_budget_at_s") is not None:
        from sindyc_ev.closed_loop import MAX_BUDGET_OVERRUN_S

        reasons.append(
            f"the controller steps ran {metrics.get('budget_overrun_s', float('nan')):.3g} s past their step budgets "
            f"in total (more than {MAX_BUDGET_OVERRUN_S:g} s): the run was stopped at "
            f"t = {metrics['stopped_over_budget_at_s']:g} s; raise --step-budget or use a faster solver"
        )
    if steps == 0:
        reasons.append("the run has no controller step")
    elif fallbacks > c.max_fallback_share * steps:
        reasons.append(f"{fallbacks} of {steps} steps fell back (more than {100 * c.max_fallback_share:g} %)")
    if states is not None:
        x = np.asarray(states, dtype=float)
        bad = np.flatnonzero(~np.all(np.isfinite(x.reshape(len(x), -1)), axis=1))
        if bad.size:
            when = f"t = {float(np.asarray(time_s)[bad[0]]):g} s" if time_s is not None else f"sample {bad[0]}"
            reasons.append(f"the plant state became non-finite at {when}")
    bad_fields = [f for f in nonfinite_fields(metrics) if not f.startswith("health")]
    if bad_fields:
        reasons.append(f"non-finite metric(s): {', '.join(bad_fields[:6])}")
    reasons += _bound_reasons(metrics, c) + _envelope_reasons(metrics, c, steps)
    reasons += c.application_reasons(metrics)
    return {"ok": not reasons, "reasons": reasons, "criteria": c.to_dict()}


def _bound_reasons(metrics: dict, c: HealthCriteria) -> list[str]:
    """The states whose largest excess over a bound (``max_violation_rel``) is beyond the tolerance."""
    rel = metrics.get("max_violation_rel") or {}
    bad = {n: r for n, r in rel.items() if math.isfinite(r) and r > c.bound_tolerance_rel}
    if not bad:
        return []
    worst = max(bad, key=lambda n: bad[n])
    absolute = (metrics.get("max_violation") or {}).get(worst)
    by = f" by {absolute:.3g}" if absolute is not None else ""
    n = metrics.get("constraint_violations")
    count = f"{n} samples" if n is not None else "samples"
    return [
        f"{count} outside a state bound by more than {100 * c.bound_tolerance_rel:g} % of its range "
        f"(worst: {worst}{by}, {100 * bad[worst]:.3g} % of its range; states {', '.join(sorted(bad))})"
    ]


def _envelope_reasons(metrics: dict, c: HealthCriteria, steps: int) -> list[str]:
    outside = metrics.get("state_outside_training_envelope_steps", metrics.get("outside_training_envelope_steps"))
    if outside is None or steps == 0 or outside <= c.max_outside_envelope_share * steps:
        return []
    return [
        f"{outside} of {steps} steps with the state outside the prediction surrogate's training envelope (more than "
        f"{100 * c.max_outside_envelope_share:g} %): the run was decided by its extrapolation; identify it "
        "on data that covers the states the run reaches"
    ]


def bound_ranges(lower, upper, scales=None) -> np.ndarray:
    """The range each bound's tolerance is a share of: ``upper − lower`` where both are finite,
    otherwise the finite bound's magnitude or the state's ``scales`` entry, at least 1 (in the
    state's unit); inf for a state without a bound."""
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    sc = np.ones_like(lo) if scales is None else np.asarray(scales, dtype=float)
    both = np.isfinite(lo) & np.isfinite(hi)
    one = np.where(np.isfinite(lo), np.abs(lo), 0.0) + np.where(np.isfinite(hi), np.abs(hi), 0.0)
    span = np.where(both, hi - lo, np.maximum(np.maximum(one, sc), 1.0))
    span = np.where(np.isfinite(lo) | np.isfinite(hi), span, np.inf)
    return np.where(span > 0, span, 1.0)


def bound_excess_rel(states, lower, upper, scales=None) -> np.ndarray:
    """How far each sample of each state lies outside its bounds, as a share of the bound's range
    (:func:`bound_ranges`); 0 inside, shape of ``states``.

    >>> import numpy as np
    >>> lo, hi = np.array([-np.pi, 0.0]), np.array([np.pi, 20.0])
    >>> bound_excess_rel(np.array([[np.pi + 1e-4, 20.69]]), lo, hi).round(6).tolist()
    [[1.6e-05, 0.0345]]
    """
    x = np.asarray(states, dtype=float)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    with np.errstate(invalid="ignore"):
        excess = np.maximum(0.0, np.maximum(lo - x, x - hi))
    return np.where(np.isfinite(excess), excess, 0.0) / bound_ranges(lo, hi, scales)


def percent_change(value, reference, min_reference: float = MIN_REFERENCE):
    """``(100·(value/reference − 1), None)``, or ``(None, reason)`` when it would mislead.

    A percentage is not given against a reference whose magnitude is below
    ``min_reference``, or when either number is not finite.
    """
    if value is None or reference is None:
        return None, "no reference"
    value, reference = float(value), float(reference)
    if not (math.isfinite(value) and math.isfinite(reference)):
        return None, f"not finite (value {value}, reference {reference})"
    if abs(reference) < min_reference:
        return None, f"the reference {reference:.3g} is near zero (|reference| < {min_reference:g})"
    return 100.0 * (value / reference - 1.0), None
