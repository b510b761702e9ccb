"""The "current road velocity": a seeded, bounded perturbation of a drive cycle.

The high-level plan is made on the nominal cycle; the low-level controller sees
the current road — slower and faster traffic segments around the cycle — and
must keep the vehicle inside *that* band (thesis §4.3, after Sotoudeh &
HomChaudhuri 2022, whose traffic-speed uncertainty is bounded).

Examples
--------
>>> from sindyc_ev.ev.cycles import load_cycle
>>> from sindyc_ev.ev.road import perturbed_road
>>> cyc = load_cycle("udds")
>>> road = perturbed_road(cyc, seed=3)
>>> bool(abs(road.speed_mps - cyc.speed_mps).max() <= road.max_deviation_mps + 1e-12)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import ParameterError
from sindyc_ev.ev.cycles import DriveCycle

__all__ = ["Road", "nominal_road", "perturbed_road"]


@dataclass(frozen=True, eq=False)
class Road:
    """A road speed profile with its constraint band.

    Attributes
    ----------
    name : str
    time_s, speed_mps : ndarray of shape (n_samples,)
        The road's (traffic) speed, on the cycle's time grid.
    cycle : DriveCycle
        The nominal cycle it perturbs.
    eps_v_mps : float
        Half-width of the speed band around the road speed.
    v_max_mps : float
        Upper speed limit of the band.
    max_deviation_mps : float
        Bound on |road speed − cycle speed|.
    seed : int or None
        Seed of the perturbation (None: the nominal road).
    """

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    cycle: DriveCycle
    eps_v_mps: float = 1.5
    v_max_mps: float = 50.0
    max_deviation_mps: float = 0.0
    seed: int | None = None
    stops: str = "creep"

    @property
    def lower_mps(self) -> np.ndarray:
        """Lower edge of the band: road speed − eps, clipped to [0, v_max] (:func:`speed_band`)."""
        return speed_band(self.speed_mps, self.eps_v_mps, self.v_max_mps, self.stops)[0]

    @property
    def upper_mps(self) -> np.ndarray:
        """Upper edge of the band: road speed + eps, clipped to [0, v_max]; 0 at stops with ``stops="hold"``."""
        return speed_band(self.speed_mps, self.eps_v_mps, self.v_max_mps, self.stops)[1]

    @property
    def distance_m(self) -> np.ndarray:
        """Cumulative trapezoidal distance of the road speed."""
        return np.concatenate(
            [[0.0], np.cumsum(0.5 * (self.speed_mps[1:] + self.speed_mps[:-1]) * np.diff(self.time_s))]
        )

    def band_violation_mps(self, time_s, speed_mps) -> np.ndarray:
        """How far each speed sample lies outside the band (0 inside), interpolated in time."""
        lo = np.interp(time_s, self.time_s, self.lower_mps)
        hi = np.interp(time_s, self.time_s, self.upper_mps)
        v = np.asarray(speed_mps, dtype=float)
        return np.maximum(0.0, np.maximum(lo - v, v - hi))


def speed_band(
    speed_mps, eps_v_mps: float = 1.5, v_max_mps: float = 50.0, stops: str = "creep"
) -> tuple[np.ndarray, np.ndarray]:
    """The speed band around a reference speed: ``clip(v ∓ ε, 0, v_max)``, and with
    ``stops="hold"`` a zero-width band (upper edge 0) wherever the reference stands still.

    >>> lo, hi = speed_band(np.array([0.0, 0.0, 5.0]), 1.5, 50.0, "hold")
    >>> hi.tolist(), speed_band(np.array([0.0, 0.0, 5.0]), 1.5)[1].tolist()
    ([0.0, 0.0, 6.5], [1.5, 1.5, 6.5])
    """
    if stops not in ("creep", "hold"):
        raise ParameterError(f"stops must be 'creep' or 'hold', got {stops!r}")
    v = np.asarray(speed_mps, dtype=float)
    lower = np.clip(v - eps_v_mps, 0.0, v_max_mps)
    upper = np.clip(v + eps_v_mps, 0.0, v_max_mps)
    if stops == "hold":
        upper = np.where(v <= 0.0, 0.0, upper)
    return lower, upper


def nominal_road(cycle: DriveCycle, eps_v_mps: float = 1.5, v_max_mps: float = 50.0, stops: str = "creep") -> Road:
    """The road equals the cycle (the thesis's experiment)."""
    speed_band(np.zeros(1), eps_v_mps, v_max_mps, stops)  # checks ``stops``
    return Road(
        f"{cycle.name}-nominal",
        np.asarray(cycle.time_s),
        np.asarray(cycle.speed_mps),
        cycle,
        eps_v_mps,
        v_max_mps,
        0.0,
        None,
        stops,
    )


def perturbed_road(
    cycle: DriveCycle,
    seed: int,
    *,
    max_deviation_mps: float = 1.0,
    segment_s: tuple[float, float] = (40.0, 160.0),
    smooth_s: float = 10.0,
    slowdown_prob: float = 0.0,
    eps_v_mps: float = 1.5,
    v_max_mps: float = 50.0,
    stops: str = "creep",
) -> Road:
    """Slower and faster traffic segments around ``cycle``, bounded by ``max_deviation_mps``.

    The deviation is piecewise constant over segments of random length (uniform in
    ``segment_s``) with amplitudes uniform in [−1, 1]·``max_deviation_mps``, smoothed by a
    moving average of ``smooth_s`` seconds, faded out where the cycle is slow (so stops
    stay stops) and clipped so the road speed stays in [0, v_max]. With probability
    ``slowdown_prob`` a segment is a sudden slow-down to −``max_deviation_mps``.

    Parameters
    ----------
    cycle : DriveCycle
    seed : int
        Seed of ``numpy.random.default_rng``; the same seed gives the same road.
    max_deviation_mps : float, default=1.0
        Bound on |road speed − cycle speed|.
    """
    if max_deviation_mps < 0:
        raise ParameterError(f"max_deviation_mps must be >= 0, got {max_deviation_mps}")
    lo_seg, hi_seg = segment_s
    if not 0 < lo_seg <= hi_seg:
        raise ParameterError(f"segment_s must be (min, max) with 0 < min <= max, got {segment_s}")
    if not 0.0 <= slowdown_prob <= 1.0:
        raise ParameterError(f"slowdown_prob must be in [0, 1], got {slowdown_prob}")
    rng = np.random.default_rng(seed)
    t = np.asarray(cycle.time_s, dtype=float)
    v = np.asarray(cycle.speed_mps, dtype=float)
    level = np.empty_like(t)
    start = t[0]
    while start <= t[-1]:
        length = rng.uniform(lo_seg, hi_seg)
        amp = -1.0 if rng.uniform() < slowdown_prob else rng.uniform(-1.0, 1.0)
        level[(t >= start) & (t < start + length)] = amp
        start += length
    dt = float(np.median(np.diff(t)))
    width = max(1, int(round(smooth_s / dt)))
    kernel = np.ones(width) / width
    level = np.convolve(np.pad(level, (width // 2, width - 1 - width // 2), mode="edge"), kernel, "valid")
    fade = np.clip(v / 5.0, 0.0, 1.0)
    speed = np.clip(v + max_deviation_mps * level * fade, 0.0, v_max_mps)
    speed_band(np.zeros(1), eps_v_mps, v_max_mps, stops)  # checks ``stops``
    return Road(
        f"{cycle.name}-road{seed}", t, speed, cycle, eps_v_mps, v_max_mps, float(max_deviation_mps), int(seed), stops
    )
