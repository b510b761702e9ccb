"""Health of a closed-loop run: a run that failed is reported as a failure, never as a result.

A receding-horizon controller that could not solve most of its steps still "drives": the
closed loop applies its fallback input and the plant moves (or stands still), so every
metric gets a value. Without a verdict, a loop that fell back on every step of FTP-75
reads as ``0.0 Wh (-100.00 %)``. :func:`assess` gives the verdict from the run's metrics
and :class:`HealthCriteria`:

* the share of steps that fell back is at most ``max_fallback_share`` (default 0.5);
* no metric is NaN or infinite, and the plant state stayed finite;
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

__all__ = ["HealthCriteria", "assess", "nonfinite_fields", "percent_change", "MIN_REFERENCE"]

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
    """

    max_fallback_share: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(f"health criterion {f.name} must be a finite number, got {value!r}")
        if not 0.0 <= self.max_fallback_share <= 1.0:
            raise ParameterError(f"max_fallback_share must be in [0, 1], got {self.max_fallback_share}")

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
    reasons += c.application_reasons(metrics)
    return {"ok": not reasons, "reasons": reasons, "criteria": c.to_dict()}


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
