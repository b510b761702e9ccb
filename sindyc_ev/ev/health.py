"""The EV's health criteria: a vehicle run must end near the cycle's distance and use battery energy.

:class:`VehicleHealthCriteria` adds two criteria to the toolkit's
(:class:`sindyc_ev.health.HealthCriteria`: fallback share, finite values), read from a vehicle
run's metrics (:func:`sindyc_ev.ev.drive.closed_loop_metrics`):

* ``|final_distance_error_m|`` is at most ``max_final_distance_error_m`` (default 100 m:
  the worst healthy run of the robustness campaigns ends 39 m off, a failed one kilometres);
* a trip that moves (more than ``moving_distance_m``) used more than
  ``min_battery_energy_wh`` of battery energy (default 0: an EV cannot drive a level
  trip on no energy; a trip with net downhill grade may need a negative floor).

Its fields are the ``[health]`` table of a study's configuration.

Examples
--------
>>> from sindyc_ev.ev.health import VehicleHealthCriteria
>>> from sindyc_ev.health import assess
>>> m = {"steps": 10, "fallback_steps": 0, "final_distance_error_m": -3.0, "battery_energy_wh": 0.0,
...      "distance_m": 120.0}
>>> assess(m, VehicleHealthCriteria())["reasons"]
['the trip moved 120 m on 0 Wh of battery energy (at most 0 Wh: not a real run)']
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sindyc_ev.errors import ParameterError
from sindyc_ev.health import HealthCriteria

__all__ = ["VehicleHealthCriteria"]


@dataclass(frozen=True)
class VehicleHealthCriteria(HealthCriteria):
    """When a vehicle's closed-loop run counts as failed (see the module docstring).

    Parameters
    ----------
    max_fallback_share : float, default=0.5
        Largest share of steps that may fall back (the controller's input not used).
    bound_tolerance_rel : float, default=0.001
        A tracking run's state-bound tolerance (a vehicle run's band is judged by its own
        ``violation_tol_mps``).
    max_outside_envelope_share : float, default=1.0
        Largest share of steps outside the surrogate's training envelope. Not a vehicle criterion
        (1: never failed on it, the count is reported): the ``--quick`` surrogates are identified
        on a few minutes of driving, which the runs leave (every step of a 60-s ``compare
        --quick``); the distance and energy criteria judge a vehicle run.
    max_final_distance_error_m : float, default=100.0
        Largest |distance driven − cycle distance| at the end (vehicle runs).
    min_battery_energy_wh : float, default=0.0
        A trip that moves must use more battery energy than this.
    moving_distance_m : float, default=1.0
        A trip "moves" when it covers more than this.
    """

    max_outside_envelope_share: float = 1.0
    max_final_distance_error_m: float = 100.0
    min_battery_energy_wh: float = 0.0
    moving_distance_m: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_final_distance_error_m < 0 or self.moving_distance_m < 0:
            raise ParameterError("max_final_distance_error_m and moving_distance_m must be >= 0")

    def application_reasons(self, metrics: dict) -> list[str]:
        """The distance and battery-energy criteria on a vehicle run's metrics."""
        reasons = []
        err = metrics.get("final_distance_error_m")
        if err is not None and math.isfinite(err) and abs(err) > self.max_final_distance_error_m:
            reasons.append(
                f"the run ends {err:+.1f} m from the cycle's distance (more than {self.max_final_distance_error_m:g} m)"
            )
        energy, dist = metrics.get("battery_energy_wh"), metrics.get("distance_m")
        if (
            energy is not None
            and dist is not None
            and math.isfinite(energy)
            and math.isfinite(dist)
            and dist > self.moving_distance_m
            and energy <= self.min_battery_energy_wh
        ):
            reasons.append(
                f"the trip moved {dist:.0f} m on {energy:.3g} Wh of battery energy "
                f"(at most {self.min_battery_energy_wh:g} Wh: not a real run)"
            )
        return reasons
