"""Excitation signals for system identification, and the plant runs they drive.

Two layers:

* **Normalised signals** ``r[k] ∈ [-1, 1]`` on a uniform sample grid (one value
  per zero-order-hold interval): :func:`prbs`, :func:`am_prbs`,
  :func:`multisine` (Schroeder phases), :func:`chirp_signal`,
  :func:`random_steps`, :func:`random_speed_targets`. They are pure functions
  of their arguments and a seed.
* :func:`excite` turns a signal into inputs of a model and simulates it. The
  net force ``F = r · amplitude · f_max_n`` is split into ``F_acc = max(F, 0)``
  and ``F_brake = max(-F, 0)`` (never both), the cooling power is an
  independent signal in ``[0, p_cool_max_w]``, and a small supervisor keeps the
  plant inside the controllers' :class:`Envelope` (it overrides the signal only
  near a bound: no traction above ``v_guard_high``, no braking below
  ``v_guard_low``, full cooling above ``temp_guard_high``...). ``"driving"``
  replaces the open-loop signal by :class:`SpeedFollowingDriver` on random speed
  targets or on a drive cycle.

Every run is checked against the bounds and the envelope afterwards; a
violation raises ``ValueError`` (never clipped silently).

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.signals import prbs
>>> r = prbs(40, min_dwell=4, seed=1)
>>> sorted(set(r.tolist()))
[-1.0, 1.0]
>>> bool(np.array_equal(r, prbs(40, min_dwell=4, seed=1)))
True
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from sindyc_ev.errors import SimulationError, UsageError
from sindyc_ev.registry import Registry
from sindyc_ev.simulation import Trajectory, simulate
from sindyc_ev.ev.roles import VEHICLE_ROLES, VehicleSignals

__all__ = ["InputBounds", "Envelope", "SIGNALS", "SIGNAL_KINDS", "INPUT_SIGNAL_KINDS", "prbs", "am_prbs",
           "multisine", "chirp_signal", "random_steps", "random_speed_targets", "split_force",
           "SpeedFollowingDriver", "excite", "excite_inputs", "is_vehicle", "check_inputs",
           "check_envelope", "check_state_bounds", "cooling_regimes", "COOLING_KINDS"]

#: Excitation signals (``tags={"vehicle"}``: they drive a speed reference and need a vehicle). The
#: open-loop ones have ``factory(n, dt_s, seed, min_dwell) -> ndarray`` in [-1, 1].
SIGNALS = Registry("signal")
SIGNALS.add("prbs", lambda n, dt_s, seed, min_dwell: prbs(n, min_dwell=min_dwell, seed=seed),
            description="two-level pseudo-random binary sequence (maximum-length LFSR)")
SIGNALS.add("am-prbs", lambda n, dt_s, seed, min_dwell: am_prbs(n, min_dwell=min_dwell, seed=seed),
            description="PRBS with a random amplitude per dwell (many levels)")
SIGNALS.add("multisine", lambda n, dt_s, seed, min_dwell: multisine(
    n, dt_s=dt_s, f_max_hz=min(0.5 / dt_s, 0.5 / (min_dwell * dt_s)), n_freqs=40, seed=seed),
    description="Schroeder-phased multisine")
SIGNALS.add("chirp", lambda n, dt_s, seed, min_dwell: chirp_signal(
    n, dt_s=dt_s, f1_hz=min(0.5 / dt_s, 0.25 / (min_dwell * dt_s)), seed=seed),
    description="logarithmic swept sine")
SIGNALS.add("steps", lambda n, dt_s, seed, min_dwell: random_steps(
    n, min_dwell=min_dwell, max_dwell=max(min_dwell, 8 * min_dwell), seed=seed),
    description="random steps of random dwell")
SIGNALS.add("driving", tags=("vehicle",), description="speed-following driver on random targets, dithered")
SIGNALS.add("cycle", tags=("vehicle", "reference"), description="the driver along a drive cycle (test data)")
#: Signal kinds understood by :func:`excite`.
SIGNAL_KINDS = SIGNALS.names()


@dataclass(frozen=True)
class InputBounds:
    """Actuator limits.

    Parameters
    ----------
    f_max_n : float, default=15000.0
        Largest traction and braking force; 0 ≤ F_acc, F_brake ≤ f_max_n.
    p_cool_max_w : float, default=1000.0
        Largest cooling power; 0 ≤ P_cool ≤ p_cool_max_w.
    """

    f_max_n: float = 15000.0
    p_cool_max_w: float = 1000.0

    def __post_init__(self) -> None:
        for name in ("f_max_n", "p_cool_max_w"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise UsageError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Envelope:
    """State envelope used by the controllers (and kept by every excitation).

    Parameters
    ----------
    v_min_mps, v_max_mps : float, default=0.0, 50.0
    soc_min_pct, soc_max_pct : float, default=30.0, 100.0
    temp_min_c, temp_max_c : float, default=10.0, 40.0
    """

    v_min_mps: float = 0.0
    v_max_mps: float = 50.0
    soc_min_pct: float = 30.0
    soc_max_pct: float = 100.0
    temp_min_c: float = 10.0
    temp_max_c: float = 40.0

    def __post_init__(self) -> None:
        for lo, hi in (("v_min_mps", "v_max_mps"), ("soc_min_pct", "soc_max_pct"),
                       ("temp_min_c", "temp_max_c")):
            if not getattr(self, lo) < getattr(self, hi):
                raise UsageError(f"{lo} must be < {hi}")


# ---------------------------------------------------------------------------------------
# normalised signals
# ---------------------------------------------------------------------------------------
def _check_n(n_samples: int) -> int:
    if int(n_samples) != n_samples or n_samples < 1:
        raise UsageError(f"n_samples must be a positive integer, got {n_samples!r}")
    return int(n_samples)


def _check_dwell(min_dwell: int) -> int:
    if int(min_dwell) != min_dwell or min_dwell < 1:
        raise UsageError(f"min_dwell must be a positive integer (samples), got {min_dwell!r}")
    return int(min_dwell)


def prbs(n_samples: int, *, min_dwell: int = 1, seed: int | None = 0) -> np.ndarray:
    """Pseudo-random binary sequence in {-1, +1} from a maximum-length LFSR.

    Uses :func:`scipy.signal.max_len_seq`; each bit is held ``min_dwell``
    samples (the minimum dwell), so the spectrum is flat up to about
    ``1 / (2 · min_dwell · dt)``. The register length is the smallest that
    does not repeat within ``n_samples``; the seed picks the initial register
    state (a random, non-zero one).

    Parameters
    ----------
    n_samples : int
    min_dwell : int, default=1
        Samples each bit is held.
    seed : int or None, default=0

    Returns
    -------
    ndarray of shape (n_samples,)
    """
    n = _check_n(n_samples)
    dwell = _check_dwell(min_dwell)
    n_bits = -(-n // dwell)
    nbits = max(4, int(np.ceil(np.log2(n_bits + 1))))
    rng = np.random.default_rng(seed)
    state = rng.integers(0, 2, nbits)
    if not state.any():
        state[0] = 1
    from scipy import signal as _sps

    seq = _sps.max_len_seq(nbits, state=state, length=n_bits)[0]
    return np.repeat(2.0 * seq - 1.0, dwell)[:n]


def am_prbs(n_samples: int, *, min_dwell: int = 1, seed: int | None = 0,
            min_amplitude: float = 0.1) -> np.ndarray:
    """Amplitude-modulated PRBS: each dwell of :func:`prbs` gets a random amplitude.

    Amplitudes are uniform in ``[min_amplitude, 1]``, so the signal visits
    many levels (needed to identify nonlinear, e.g. polynomial, terms; a plain
    PRBS only has two levels).

    Parameters
    ----------
    n_samples : int
    min_dwell : int, default=1
    seed : int or None, default=0
    min_amplitude : float, default=0.1

    Returns
    -------
    ndarray of shape (n_samples,) in [-1, 1]
    """
    n = _check_n(n_samples)
    dwell = _check_dwell(min_dwell)
    if not 0.0 <= min_amplitude <= 1.0:
        raise UsageError(f"min_amplitude must be in [0, 1], got {min_amplitude!r}")
    base = prbs(n, min_dwell=dwell, seed=seed)
    rng = np.random.default_rng(None if seed is None else seed + 7919)
    amp = rng.uniform(min_amplitude, 1.0, -(-n // dwell))
    return base * np.repeat(amp, dwell)[:n]


def multisine(n_samples: int, *, dt_s: float = 1.0, f_min_hz: float | None = None,
              f_max_hz: float | None = None, n_freqs: int = 20, seed: int | None = 0) -> np.ndarray:
    """Schroeder-phased multisine, scaled to a peak of exactly 1.

    Equal-amplitude harmonics of the base frequency ``1 / (n_samples · dt_s)``
    between ``f_min_hz`` and ``f_max_hz``; the Schroeder phases
    ``φ_k = -π k (k - 1) / K`` give a low crest factor. The seed adds a random
    circular shift (so that several runs differ while keeping the spectrum).

    Parameters
    ----------
    n_samples : int
    dt_s : float, default=1.0
    f_min_hz, f_max_hz : float, optional
        Band; defaults: the base frequency and a fifth of the Nyquist frequency.
    n_freqs : int, default=20
        Number of harmonics (spread evenly over the band, at least one).
    seed : int or None, default=0

    Returns
    -------
    ndarray of shape (n_samples,) in [-1, 1]
    """
    n = _check_n(n_samples)
    f0 = 1.0 / (n * dt_s)
    f_min = f0 if f_min_hz is None else f_min_hz
    f_max = 0.1 / dt_s if f_max_hz is None else f_max_hz
    if not 0 < f_min <= f_max <= 0.5 / dt_s:
        raise UsageError(f"need 0 < f_min_hz <= f_max_hz <= Nyquist {0.5 / dt_s} Hz, "
                         f"got {f_min}, {f_max}")
    k_lo, k_hi = max(1, int(round(f_min / f0))), max(1, int(round(f_max / f0)))
    harmonics = np.unique(np.linspace(k_lo, k_hi, max(1, int(n_freqs))).round().astype(int))
    m = harmonics.size
    phases = -np.pi * np.arange(1, m + 1) * np.arange(m) / m
    t = np.arange(n) * dt_s
    r = np.sum(np.cos(2 * np.pi * np.outer(t, harmonics * f0) + phases), axis=1)
    shift = int(np.random.default_rng(seed).integers(0, n))
    r = np.roll(r, shift)
    return r / np.max(np.abs(r))


def chirp_signal(n_samples: int, *, dt_s: float = 1.0, f0_hz: float = 0.002,
                 f1_hz: float | None = None, method: str = "logarithmic",
                 seed: int | None = 0) -> np.ndarray:
    """Swept sine from ``f0_hz`` to ``f1_hz`` (:func:`scipy.signal.chirp`).

    Parameters
    ----------
    n_samples : int
    dt_s : float, default=1.0
    f0_hz : float, default=0.002
    f1_hz : float, optional
        Default: a fifth of the Nyquist frequency.
    method : {"linear", "quadratic", "logarithmic", "hyperbolic"}, default="logarithmic"
    seed : int or None, default=0
        Picks a random initial phase.

    Returns
    -------
    ndarray of shape (n_samples,) in [-1, 1]
    """
    n = _check_n(n_samples)
    f1 = 0.1 / dt_s if f1_hz is None else f1_hz
    t = np.arange(n) * dt_s
    phi = float(np.random.default_rng(seed).uniform(0, 360))
    from scipy import signal as _sps

    return _sps.chirp(t, f0=f0_hz, t1=max(t[-1], dt_s), f1=f1, method=method, phi=phi)


def random_steps(n_samples: int, *, min_dwell: int = 5, max_dwell: int = 30,
                 seed: int | None = 0, low: float = -1.0, high: float = 1.0) -> np.ndarray:
    """Piecewise-constant signal with uniform random levels and random dwells.

    Parameters
    ----------
    n_samples : int
    min_dwell, max_dwell : int, default=5, 30
        Dwell range in samples (inclusive).
    seed : int or None, default=0
    low, high : float, default=-1.0, 1.0
        Level range.

    Returns
    -------
    ndarray of shape (n_samples,)
    """
    n = _check_n(n_samples)
    lo_d, hi_d = _check_dwell(min_dwell), _check_dwell(max_dwell)
    if hi_d < lo_d:
        raise UsageError("max_dwell must be >= min_dwell")
    rng = np.random.default_rng(seed)
    out = np.empty(n)
    k = 0
    while k < n:
        d = int(rng.integers(lo_d, hi_d + 1))
        out[k:k + d] = rng.uniform(low, high)
        k += d
    return out


def random_speed_targets(n_samples: int, *, v_max_mps: float = 40.0, min_dwell: int = 20,
                         max_dwell: int = 90, stop_probability: float = 0.15,
                         seed: int | None = 0) -> np.ndarray:
    """Random speed targets (m/s) for :class:`SpeedFollowingDriver`: steps with stops.

    Parameters
    ----------
    n_samples : int
    v_max_mps : float, default=40.0
    min_dwell, max_dwell : int, default=20, 90
    stop_probability : float, default=0.15
        Share of segments whose target is a stop (0 m/s).
    seed : int or None, default=0

    Returns
    -------
    ndarray of shape (n_samples,) in [0, v_max_mps]
    """
    levels = random_steps(n_samples, min_dwell=min_dwell, max_dwell=max_dwell, seed=seed,
                          low=0.0, high=v_max_mps)
    rng = np.random.default_rng(None if seed is None else seed + 104729)
    # turn some segments into stops
    edges = np.flatnonzero(np.diff(levels) != 0) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [levels.size]])
    for a, b in zip(starts, stops):
        if rng.uniform() < stop_probability:
            levels[a:b] = 0.0
    return levels


def split_force(net_force_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a signed net force into (F_acc, F_brake), never both non-zero."""
    f = np.asarray(net_force_n, dtype=float)
    return np.maximum(f, 0.0), np.maximum(-f, 0.0)


# ---------------------------------------------------------------------------------------
# driver and supervisor
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpeedFollowingDriver:
    """A simple driver: feed-forward of the road load plus a PI on the speed error.

    ``F = m_e · (v_ref[k+1] − v) / τ + F_road(v) + K_i · ∫e dt``, then split into
    traction and brake and clipped to the actuator limits.

    Parameters
    ----------
    time_constant_s : float, default=1.5
        τ, how fast the speed error is closed.
    integral_gain_npms : float, default=50.0
        K_i in N per (m/s · s).
    """

    time_constant_s: float = 1.5
    integral_gain_npms: float = 50.0

    def __post_init__(self) -> None:
        if not self.time_constant_s > 0 or not self.integral_gain_npms >= 0:
            raise UsageError("time_constant_s must be > 0 and integral_gain_npms >= 0")

    def road_load_n(self, model, v_mps: float) -> float:
        """Force that holds speed ``v_mps`` (drag + rolling + grade)."""
        from sindyc_ev.ev.physics.longitudinal import road_load_n

        return float(road_load_n(v_mps, model.params))

    def net_force_n(self, model, v_mps: float, v_target_mps: float,
                    integral: float) -> float:
        """Signed net force command (before splitting and clipping)."""
        me = model.params.vehicle.effective_mass_kg
        return (me * (v_target_mps - v_mps) / self.time_constant_s
                + self.road_load_n(model, v_mps) + self.integral_gain_npms * integral)


def check_inputs(inputs: np.ndarray, input_names, bounds: InputBounds = InputBounds(), *,
                 traction: str = "f_acc_n", brake: str = "f_brake_n", cooling: str | None = "p_cool_w") -> None:
    """Raise ``ValueError`` if inputs leave the bounds or traction and brake overlap (the inputs
    named by a vehicle's roles; default the EV models' names)."""
    u = np.asarray(inputs, dtype=float)
    names = list(input_names)
    fa, fb = u[:, names.index(traction)], u[:, names.index(brake)]
    tol = 1e-9 * bounds.f_max_n
    if np.any(fa < -tol) or np.any(fa > bounds.f_max_n + tol) or np.any(fb < -tol) \
            or np.any(fb > bounds.f_max_n + tol):
        raise UsageError(f"forces must lie in [0, {bounds.f_max_n}] N")
    if np.any((fa > 0) & (fb > 0)):
        raise UsageError("F_acc and F_brake are both non-zero in some sample")
    if cooling in names:
        pc = u[:, names.index(cooling)]
        if np.any(pc < -1e-9) or np.any(pc > bounds.p_cool_max_w * (1 + 1e-9)):
            raise UsageError(f"{cooling} must lie in [0, {bounds.p_cool_max_w}] W")


def check_envelope(traj: Trajectory, envelope: Envelope = Envelope(), *, speed: str = "v_mps",
                   soc: str = "soc_pct", temperature: str | None = "temp_c") -> None:
    """Raise ``ValueError`` naming the first state that leaves the envelope (the states named by a
    vehicle's roles; default the EV models' names)."""
    checks = [(speed, envelope.v_min_mps - 1e-6, envelope.v_max_mps),
              (soc, envelope.soc_min_pct, envelope.soc_max_pct),
              (temperature, envelope.temp_min_c, envelope.temp_max_c)]
    for name, lo, hi in checks:
        if name not in traj.state_names:
            continue
        x = traj[name]
        bad = np.flatnonzero((x < lo) | (x > hi))
        if bad.size:
            raise UsageError(f"{name} = {x[bad[0]]:.4g} at t = {traj.time_s[bad[0]]:.0f} s leaves "
                             f"the envelope [{lo:g}, {hi:g}]; lower the amplitude, shorten the run "
                             "or change the initial state")


def _base_signal(kind: str, n: int, dt_s: float, seed: int, min_dwell: int) -> np.ndarray:
    """The open-loop signal ``kind`` (its registered factory)."""
    entry = SIGNALS.get(kind)
    if entry.factory is None:
        raise UsageError(f"signal {kind!r} is not an open-loop signal; choose one of {', '.join(INPUT_SIGNAL_KINDS)}")
    return entry.factory(n, dt_s, seed, min_dwell)


def is_vehicle(model) -> bool:
    """True if ``model`` declares the vehicle roles the driver and force signals need."""
    roles = getattr(model, "roles", {})
    return all(r in roles for r in VEHICLE_ROLES)


def excite(model, kind: str = "am-prbs", *, duration_s: float = 600.0,
           dt_s: float = 1.0, seed: int = 0, x0=None, amplitude: float = 0.5,
           min_dwell: int = 2, cycle=None, driver: SpeedFollowingDriver = SpeedFollowingDriver(),
           dither: float = 0.1, bounds: InputBounds = InputBounds(),
           envelope: Envelope = Envelope(), v_guard_mps: tuple[float, float] = (3.0, 42.0),
           soc_guard_pct: float = 35.0, temp_guard_c: tuple[float, float] = (13.0, 37.0),
           cooling: str = "mixed", substeps: int = 10) -> Trajectory:
    """Simulate ``model`` under an excitation signal, inside its bounds.

    A vehicle (a system with the vehicle roles, e.g. the EV models) gets the EV
    design of the module docstring; any other system gets every input excited
    independently by the signal within its ``input_bounds`` (see
    :func:`excite_inputs`).

    Parameters
    ----------
    model : System
    kind : {"prbs", "am-prbs", "multisine", "chirp", "steps", "driving", "cycle"}, default="am-prbs"
        Open-loop signal, or (vehicles only) ``"driving"`` (the driver on
        :func:`random_speed_targets`) or ``"cycle"`` (the driver on ``cycle``).
    duration_s : float, default=600.0
        Ignored for ``"cycle"`` (the cycle's length is used).
    dt_s : float, default=1.0
        Sample (zero-order-hold) interval.
    seed : int, default=0
    x0 : array-like, optional
        Initial state; default for a vehicle: at rest, SOC from the seed in [60, 95] %,
        T from the seed in [18, 32] °C; otherwise see :func:`excite_inputs`.
    amplitude : float, default=0.5
        Share of the input range used by the open-loop signals.
    min_dwell : int, default=2
        Minimum dwell in samples of the PRBS / step signals.
    cycle : DriveCycle, optional
        Required for ``kind="cycle"`` (e.g. ``load_cycle("ftp75")``).
    driver : SpeedFollowingDriver
    dither : float, default=0.1
        For the driver kinds: an AM-PRBS of this share of ``f_max_n`` added to the
        driver's force (it decorrelates the inputs from the state, §3.4.2).
    bounds, envelope : InputBounds, Envelope
        Vehicles: actuator limits and the state envelope kept.
    v_guard_mps : (float, float), default=(3.0, 42.0)
        Open-loop kinds: below the first no braking (traction instead), above
        the second no traction (braking instead).
    soc_guard_pct : float, default=35.0
        Below this SOC no traction.
    temp_guard_c : (float, float), default=(13.0, 37.0)
        Cooling off below the first, at full power above the second.
    cooling : {"mixed", "prbs", "thermostat"}, default="mixed"
        Vehicles with a cooling input: ``"prbs"`` an AM-PRBS in ``[0, p_cool_max_w]``
        independent of everything; ``"thermostat"`` the proportional thermostat a car
        runs (off below its set point, modulating over a 3 °C band, saturated above;
        set point drawn per segment in [22, 32] °C), so cooling correlates with T as it
        does in real logs; ``"mixed"`` segments of 60–240 s each in one of the regimes
        off, saturated, thermostat and PRBS (:func:`cooling_regimes`), which covers
        what a thermostat produces and keeps independent excitation.
    substeps : int, default=10
        RK4 sub-steps of the plant per sample.

    Returns
    -------
    Trajectory
        With ``metadata["excitation"]`` describing how it was made.
    """
    if kind not in SIGNAL_KINDS:
        raise UsageError(f"unknown signal kind {kind!r}; choose one of {', '.join(SIGNAL_KINDS)}")
    if not 0 < amplitude <= 1:
        raise UsageError(f"amplitude must be in (0, 1], got {amplitude!r}")
    if not is_vehicle(model):
        return excite_inputs(model, kind, duration_s=duration_s, dt_s=dt_s, seed=seed, x0=x0,
                             amplitude=amplitude, min_dwell=min_dwell, substeps=substeps)
    rng = np.random.default_rng(seed)
    t, v_ref = _time_grid(kind, cycle, duration_s, dt_s)
    n = t.size
    x0 = _vehicle_x0(model, rng, x0)
    if kind == "driving":
        v_ref = random_speed_targets(n, v_max_mps=min(40.0, v_guard_mps[1]), seed=seed)
    if v_ref is not None:
        base = dither * am_prbs(n, min_dwell=min_dwell, seed=seed + 1)
    else:
        base = amplitude * _base_signal(kind, n, dt_s, seed, min_dwell)
    cool = bounds.p_cool_max_w * 0.5 * (1.0 + am_prbs(n, min_dwell=4 * min_dwell, seed=seed + 2))
    regime, setpoint = cooling_regimes(n, dt_s, cooling, seed=seed + 3)
    cool = np.where(regime == COOLING_OFF, 0.0, np.where(regime == COOLING_FULL, bounds.p_cool_max_w, cool))
    policy = _VehiclePolicy(model, t, dt_s, v_ref, base, cool, driver, bounds, v_guard_mps,
                            soc_guard_pct, temp_guard_c, np.where(regime == COOLING_THERMOSTAT, setpoint, np.nan))
    traj = simulate(model, x0, t, policy=policy, substeps=substeps)
    names = policy.sig.names
    check_inputs(traj.inputs, model.input_names, bounds, traction=names["traction"], brake=names["brake"],
                 cooling=names.get("cooling"))
    check_envelope(traj, envelope, speed=names["speed"], soc=names["soc"], temperature=names.get("temperature"))
    info = {"kind": kind, "seed": int(seed), "dt_s": float(dt_s), "amplitude": float(amplitude),
            "min_dwell": int(min_dwell), "dither": float(dither) if v_ref is not None else None,
            "cycle": getattr(cycle, "name", None) if kind == "cycle" else None,
            "x0": x0.tolist(), "duration_s": float(t[-1] - t[0]),
            "cooling": cooling if names.get("cooling") is not None else None}
    return traj.replace(metadata=dict(traj.metadata, excitation=info))


#: Cooling regimes of :func:`cooling_regimes`.
COOLING_PRBS, COOLING_OFF, COOLING_FULL, COOLING_THERMOSTAT = 0, 1, 2, 3
#: Cooling excitation designs of :func:`excite`.
COOLING_KINDS = ("mixed", "prbs", "thermostat")
#: Modulation band of the excitation's thermostat: off at the set point, full power 3 °C above.
THERMOSTAT_BAND_C = 3.0


def cooling_regimes(n: int, dt_s: float, cooling: str = "mixed", *, seed: int = 0):
    """Per-sample cooling regime and thermostat set point of an excitation.

    Returns
    -------
    regime : ndarray of int, shape (n,)
        :data:`COOLING_PRBS`, :data:`COOLING_OFF`, :data:`COOLING_FULL` or
        :data:`COOLING_THERMOSTAT`. ``"mixed"``: segments of 60–240 s, each regime in
        turn in a seeded random order (every regime appears in a run of 4 segments).
    setpoint_c : ndarray, shape (n,)
        The thermostat's set point per sample (drawn per segment in [22, 32] °C).

    Examples
    --------
    >>> regime, sp = cooling_regimes(1200, 1.0, "mixed", seed=1)
    >>> sorted(set(regime.tolist()))
    [0, 1, 2, 3]
    >>> bool(((sp >= 22) & (sp <= 32)).all())
    True
    """
    if cooling not in COOLING_KINDS:
        raise UsageError(f"unknown cooling excitation {cooling!r}; choose one of {', '.join(COOLING_KINDS)}")
    rng = np.random.default_rng(seed)
    regime = np.empty(n, dtype=int)
    setpoint = np.empty(n)
    k, order = 0, []
    while k < n:
        length = max(1, int(round(rng.uniform(60.0, 240.0) / dt_s)))
        if not order:
            order = list(rng.permutation([COOLING_PRBS, COOLING_OFF, COOLING_FULL, COOLING_THERMOSTAT]))
        r = order.pop()
        regime[k:k + length] = {"mixed": r, "prbs": COOLING_PRBS, "thermostat": COOLING_THERMOSTAT}[cooling]
        setpoint[k:k + length] = rng.uniform(22.0, 32.0)
        k += length
    return regime, setpoint


def _time_grid(kind: str, cycle, duration_s: float, dt_s: float):
    """Sample times, and the cycle's speed on them for ``kind="cycle"`` (else None)."""
    if kind == "cycle":
        if cycle is None:
            raise UsageError('kind="cycle" needs cycle=..., e.g. load_cycle("ftp75")')
        t_cyc = np.asarray(cycle.time_s, dtype=float)
        t = np.arange(t_cyc[0], t_cyc[-1] + 0.5 * dt_s, dt_s)
        return t, np.interp(t, t_cyc, np.asarray(cycle.speed_mps, dtype=float))
    if not duration_s >= 2 * dt_s:
        raise UsageError(f"duration_s = {duration_s} must cover at least two steps of dt_s = {dt_s} "
                         "(three samples)")
    return np.arange(0.0, duration_s + 0.5 * dt_s, dt_s), None


def _vehicle_x0(model, rng, x0) -> np.ndarray:
    """At rest, SOC in [60, 95] % and T in [18, 32] °C drawn from ``rng`` (unless ``x0`` is given)."""
    if x0 is None:
        sig = VehicleSignals.of(model)
        x0 = model.default_x0()  # at rest
        x0[sig.soc] = float(rng.uniform(60.0, 95.0))
        if sig.temperature is not None:
            x0[sig.temperature] = float(rng.uniform(18.0, 32.0))
    return np.asarray(x0, dtype=float)


class _VehiclePolicy:
    """The excitation's feedback ``u(t, x)``: the signal (or the driver), split into traction and
    brake, with the supervisor that keeps the vehicle inside the envelope."""

    def __init__(self, model, t, dt_s, v_ref, base, cool, driver, bounds, v_guard, soc_guard, temp_guard,
                 thermostat_c=None):
        self.model, self.t, self.dt_s, self.v_ref = model, t, dt_s, v_ref
        # the set point where a thermostat drives the cooling, NaN where the signal does
        self.thermostat_c = np.full(t.size, np.nan) if thermostat_c is None else np.asarray(thermostat_c, float)
        self.base, self.cool, self.driver, self.bounds = base, cool, driver, bounds
        self.v_guard, self.soc_guard, self.temp_guard = v_guard, soc_guard, temp_guard
        self.integral = 0.0
        self.sig = VehicleSignals.of(model)

    def net_force(self, k: int, v: float) -> float:
        n, f_max = self.t.size, self.bounds.f_max_n
        if self.v_ref is not None:
            target = self.v_ref[min(k + 1, n - 1)]
            err = target - v
            f = self.driver.net_force_n(self.model, v, target, self.integral)
            self.integral = float(np.clip(self.integral + err * self.dt_s, -50.0, 50.0))
            if target <= 0.0 and v < 0.3:
                f = 0.0  # stopped: hold (the brake is pointless at rest)
            f = f + f_max * self.base[k]
            if target <= 0.0:
                f = min(f, 0.0)
            return f
        f = f_max * self.base[k]
        if v < self.v_guard[0] and f < 0:
            f = -f
        elif v > self.v_guard[1] and f > 0:
            f = -f
        return f

    def __call__(self, t_k: float, x: np.ndarray) -> np.ndarray:
        k = min(int(round((t_k - self.t[0]) / self.dt_s)), self.t.size - 1)
        sig = self.sig
        f = self.net_force(k, x[sig.speed])
        if x[sig.soc] < self.soc_guard:
            f = min(f, 0.0)
        f_max = self.bounds.f_max_n
        f = float(np.clip(f, -f_max, f_max))
        u = np.zeros(self.model.n_inputs)  # by role: any input order
        u[sig.traction], u[sig.brake] = max(f, 0.0), max(-f, 0.0)
        if sig.cooling is not None:
            pc = self.cool[k]
            if sig.temperature is not None and np.isfinite(self.thermostat_c[k]):
                share = (x[sig.temperature] - self.thermostat_c[k]) / THERMOSTAT_BAND_C
                pc = self.bounds.p_cool_max_w * float(np.clip(share, 0.0, 1.0))
            if sig.temperature is not None and x[sig.temperature] > self.temp_guard[1]:
                pc = self.bounds.p_cool_max_w
            elif sig.temperature is not None and x[sig.temperature] < self.temp_guard[0]:
                pc = 0.0
            u[sig.cooling] = pc
        return u


#: Open-loop kinds :func:`excite_inputs` understands (the others need a vehicle).
INPUT_SIGNAL_KINDS = tuple(n for n in SIGNAL_KINDS if "vehicle" not in SIGNALS.get(n).tags)


def excite_inputs(model, kind: str = "am-prbs", *, duration_s: float = 600.0, dt_s: float = 1.0,
                  seed: int = 0, x0=None, amplitude: float = 0.5, min_dwell: int = 2,
                  substeps: int = 10) -> Trajectory:
    """Excite every input of any system independently within its bounds, and simulate.

    Input ``j`` is ``centre_j + amplitude · half_range_j · r_j(t)`` with ``r_j`` the
    normalised signal of ``kind`` (seed ``seed + 7919 j``), zero-order hold, over the
    input's excitation range (:func:`excitation_range`: the system's
    ``fit_hints.excitation_bounds``, else its input bounds). The initial
    state is ``x0``, else the system's default state with every state bounded on both
    sides drawn from the middle half of its bounds (seeded). The run stops at the first
    state outside the state bounds (or non-finite) with a ``UsageError`` saying what to
    change.

    Parameters
    ----------
    model : System
        Every input needs finite ``input_bounds``.
    kind : {"prbs", "am-prbs", "multisine", "chirp", "steps"}, default="am-prbs"
    duration_s, dt_s, seed, x0, amplitude, min_dwell, substeps
        As :func:`excite`.
    """
    if kind not in INPUT_SIGNAL_KINDS:
        raise UsageError(f"signal {kind!r} needs a vehicle (it drives a speed reference); "
                         f"{model.name} takes one of {', '.join(INPUT_SIGNAL_KINDS)}")
    lo, hi = excitation_range(model)
    free = [n for n, a, b in zip(model.input_names, lo, hi) if not (np.isfinite(a) and np.isfinite(b))]
    if free:
        raise UsageError(f"input(s) {free} of {model.name} have no finite bounds; give "
                         "input_bounds={name: (lower, upper)} so that the excitation knows their range")
    t, _ = _time_grid(kind, None, duration_s, dt_s)
    n = t.size
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    r = np.column_stack([_base_signal(kind, n, dt_s, seed + 7919 * j, min_dwell)
                         for j in range(model.n_inputs)])
    u = np.clip(centre + amplitude * half * r, lo, hi)
    slo, shi = model.bounds_arrays("state")
    if x0 is None:
        x0 = model.default_x0()
        rng = np.random.default_rng(seed)
        for i in range(model.n_states):
            if np.isfinite(slo[i]) and np.isfinite(shi[i]):
                m, w = 0.5 * (slo[i] + shi[i]), 0.25 * (shi[i] - slo[i])
                x0[i] = float(rng.uniform(m - w, m + w))
    x0 = np.asarray(x0, dtype=float)
    held = iter(u[:-1])

    def policy(t_k, x):  # the inputs above, held; the run stops at the first state outside its bounds
        _check_state(model, x, t_k, slo, shi)
        return next(held)

    try:
        traj = simulate(model, x0, t, policy=policy, substeps=substeps)
    except SimulationError as exc:
        raise UsageError(f"{model.name}: {exc} under the excitation; lower the amplitude, shorten the run "
                         "or change the initial state") from None
    _check_state(model, traj.states[-1], traj.time_s[-1], slo, shi)  # the policy saw every other sample
    info = {"kind": kind, "seed": int(seed), "dt_s": float(dt_s), "amplitude": float(amplitude),
            "min_dwell": int(min_dwell), "x0": x0.tolist(), "duration_s": float(t[-1] - t[0])}
    return traj.replace(metadata=dict(traj.metadata, excitation=info))


def excitation_range(model) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of the inputs for designed excitation: the system's
    ``fit_hints.excitation_bounds`` where given, else its input bounds."""
    lo, hi = model.bounds_arrays("input")
    hints = getattr(getattr(model, "fit_hints", None), "excitation_bounds", None) or {}
    for name, (a, b) in hints.items():
        j = model.inputs.index(name)
        lo[j], hi[j] = a, b
    return lo, hi


def _bound_message(name, value, t_s, lo, hi) -> str:
    return (f"{name} = {value:.4g} at t = {t_s:g} s leaves its bounds [{lo:g}, {hi:g}] under the excitation; "
            "lower the amplitude, shorten the run or change the initial state")


def _outside(x, lo, hi) -> np.ndarray:
    """Where ``x`` (a state or rows of states) lies outside ``[lo, hi]`` beyond rounding (NaN too)."""
    with np.errstate(invalid="ignore"):  # an infinite bound's tolerance
        return ~((x >= lo - 1e-9 * np.maximum(1.0, np.abs(lo))) & (x <= hi + 1e-9 * np.maximum(1.0, np.abs(hi))))


def _check_state(model, x, t_s, lo, hi) -> None:
    out = np.flatnonzero(_outside(x, lo, hi))
    if out.size:
        i = int(out[0])
        raise UsageError(_bound_message(model.state_names[i], x[i], t_s, lo[i], hi[i]))


def check_state_bounds(traj: Trajectory, model) -> None:
    """Raise ``UsageError`` naming the first sample and state outside ``model.state_bounds``."""
    lo, hi = model.bounds_arrays("state")
    rows = np.flatnonzero(_outside(traj.states, lo, hi).any(axis=1))
    if rows.size:
        _check_state(model, traj.states[rows[0]], traj.time_s[rows[0]], lo, hi)
