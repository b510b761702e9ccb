"""Health of a closed-loop run: a run that failed is reported as a failure, never as a result.

A receding-horizon controller that could not solve most of its steps still "drives": the
closed loop applies its fallback input and the plant moves (or stands still), so every
metric gets a value. Without a verdict, a loop that fell back on every step of FTP-75
reads as ``0.0 Wh (-100.00 %)``. :func:`assess` gives the verdict from the run's metrics
and :class:`HealthCriteria`:

* the share of steps that fell back is at most ``max_fallback_share`` (default 0.5);
* ``|final_distance_error_m|`` is at most ``max_final_distance_error_m`` (default 100 m:
  the worst healthy run of the robustness campaigns ends 39 m off, a failed one kilometres);
* no metric is NaN or infinite, and the plant state stayed finite;
* a trip that moves (more than ``moving_distance_m``) used more than
  ``min_battery_energy_wh`` of battery energy (default 0: an EV cannot drive a level
  trip on no energy; a trip with net downhill grade may need a negative floor).

:func:`percent_change` gives a percentage only against a reference that is not near zero
(and for a healthy run); otherwise ``None`` and the reason, so that no report prints
"-100 %" or "-4329873350 %".

Examples
--------
>>> from sindyc_ev.health import HealthCriteria, assess
>>> m = {"steps": 10, "fallback_steps": 9, "final_distance_error_m": -3.0, "battery_energy_wh": 0.0,
...      "distance_m": 120.0}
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

    Parameters
    ----------
    max_fallback_share : float, default=0.5
        Largest share of steps that may fall back (the controller's input not used).
    max_final_distance_error_m : float, default=100.0
        Largest |distance driven − cycle distance| at the end (vehicle runs).
    min_battery_energy_wh : float, default=0.0
        A trip that moves must use more battery energy than this.
    moving_distance_m : float, default=1.0
        A trip "moves" when it covers more than this.
    """

    max_fallback_share: float = 0.5
    max_final_distance_error_m: float = 100.0
    min_battery_energy_wh: float = 0.0
    moving_distance_m: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(f"health criterion {f.name} must be a finite number, got {value!r}")
        if not 0.0 <= self.max_fallback_share <= 1.0:
            raise ParameterError(f"max_fallback_share must be in [0, 1], got {self.max_fallback_share}")
        if self.max_final_distance_error_m < 0 or self.moving_distance_m < 0:
            raise ParameterError("max_final_distance_error_m and moving_distance_m must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict | None) -> "HealthCriteria":
        """From a ``[health]`` table (unknown keys are an error naming the known ones)."""
        data = dict(data or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown health criteria {unknown}; known: {', '.join(sorted(known))}")
        return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                      for k, v in data.items()})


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
        The run's metrics (``steps``, ``fallback_steps``; for vehicles ``final_distance_error_m``,
        ``battery_energy_wh``, ``distance_m``).
    criteria : HealthCriteria, optional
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
    err = metrics.get("final_distance_error_m")
    if err is not None and math.isfinite(err) and abs(err) > c.max_final_distance_error_m:
        reasons.append(f"the run ends {err:+.1f} m from the cycle's distance (more than "
                       f"{c.max_final_distance_error_m:g} m)")
    energy, dist = metrics.get("battery_energy_wh"), metrics.get("distance_m")
    if (energy is not None and dist is not None and math.isfinite(energy) and math.isfinite(dist)
            and dist > c.moving_distance_m and energy <= c.min_battery_energy_wh):
        reasons.append(f"the trip moved {dist:.0f} m on {energy:.3g} Wh of battery energy "
                       f"(at most {c.min_battery_energy_wh:g} Wh: not a real run)")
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
