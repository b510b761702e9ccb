"""The EV's excitation design: how a vehicle is excited for identification.

The EV models carry :data:`VEHICLE_EXCITATION` (``System(..., excitation=...)``), so the
toolkit's :func:`sindyc_ev.signals.excite` and
:func:`~sindyc_ev.identification.datasets.generate_dataset` run this design for them; a
user's vehicle (a system with the vehicle roles, :mod:`sindyc_ev.ev.roles`) gets it the same
way. The normalised signal ``r`` (:mod:`sindyc_ev.signals`) becomes the net force
``F = r · amplitude · f_max_n``, split into ``F_acc = max(F, 0)`` and
``F_brake = max(-F, 0)`` (never both); the cooling power is an independent signal in
``[0, p_cool_max_w]``, and a small supervisor keeps the plant inside the controllers'
:class:`Envelope` (it overrides the signal only near a bound: no traction above
``v_guard_high``, no braking below ``v_guard_low``, full cooling above
``temp_guard_high``...). ``"driving"`` replaces the open-loop signal by
:class:`SpeedFollowingDriver` on random speed targets, ``"cycle"`` by the driver along a
drive cycle.

Every run is checked against the bounds and the envelope afterwards; a violation raises
``UsageError`` (never clipped silently).

A dataset (:meth:`VehicleExcitation.dataset_runs`):

* **train**: ``n_train`` runs, seeds ``seed, seed+1, ...``: the chosen signal,
  alternating (with ``mix_driving=True``) with the speed-following driver on
  random targets, so that the data cover the regime the controllers use
  (a linear model is only as good as the regime it was fitted in);
* **validation**: one run of the signal (seed ``seed+100``) and one run of the
  speed-following driver on random targets (seed ``seed+101``);
* **test**: one driver run on new random targets (seed ``seed+200``) and one
  run along FTP-75 (``load_cycle("ftp75")``) by the driver.

Examples
--------
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.signals import excite
>>> tr = excite(make_model("general"), "driving", duration_s=60.0, seed=1)
>>> tr.metadata["excitation"]["kind"], bool(tr["v_mps"].max() > 0)
('driving', True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.ev.roles import VehicleSignals
from sindyc_ev.signals import (
    SIGNAL_KINDS,
    DatasetRun,
    ExcitationDesign,
    am_prbs,
    normalised_signal,
    random_steps,
    sample_times,
)
from sindyc_ev.simulation import Trajectory, simulate

__all__ = [
    "InputBounds",
    "Envelope",
    "VEHICLE_SIGNAL_KINDS",
    "VehicleExcitation",
    "VEHICLE_EXCITATION",
    "excite_vehicle",
    "random_speed_targets",
    "split_force",
    "SpeedFollowingDriver",
    "check_inputs",
    "check_envelope",
    "cooling_regimes",
    "COOLING_KINDS",
    "COOLING_PRBS",
    "COOLING_OFF",
    "COOLING_FULL",
    "COOLING_THERMOSTAT",
    "THERMOSTAT_BAND_C",
]

#: The EV's own signal kinds (registered in :data:`sindyc_ev.signals.SIGNALS` with
#: ``tags={"vehicle"}`` by the EV plugin): the driver on random targets, the driver along a cycle.
VEHICLE_SIGNAL_KINDS = ("driving", "cycle")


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
        for lo, hi in (("v_min_mps", "v_max_mps"), ("soc_min_pct", "soc_max_pct"), ("temp_min_c", "temp_max_c")):
            if not getattr(self, lo) < getattr(self, hi):
                raise UsageError(f"{lo} must be < {hi}")


def random_speed_targets(
    n_samples: int,
    *,
    v_max_mps: float = 40.0,
    min_dwell: int = 20,
    max_dwell: int = 90,
    stop_probability: float = 0.15,
    seed: int | None = 0,
) -> np.ndarray:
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
    levels = random_steps(n_samples, min_dwell=min_dwell, max_dwell=max_dwell, seed=seed, low=0.0, high=v_max_mps)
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

    def net_force_n(self, model, v_mps: float, v_target_mps: float, integral: float) -> float:
        """Signed net force command (before splitting and clipping)."""
        me = model.params.vehicle.effective_mass_kg
        return (
            me * (v_target_mps - v_mps) / self.time_constant_s
            + self.road_load_n(model, v_mps)
            + self.integral_gain_npms * integral
        )


def check_inputs(
    inputs: np.ndarray,
    input_names,
    bounds: InputBounds = InputBounds(),
    *,
    traction: str = "f_acc_n",
    brake: str = "f_brake_n",
    cooling: str | None = "p_cool_w",
) -> None:
    """Raise ``ValueError`` if inputs leave the bounds or traction and brake overlap (the inputs
    named by a vehicle's roles; default the EV models' names)."""
    u = np.asarray(inputs, dtype=float)
    names = list(input_names)
    fa, fb = u[:, names.index(traction)], u[:, names.index(brake)]
    tol = 1e-9 * bounds.f_max_n
    if np.any(fa < -tol) or np.any(fa > bounds.f_max_n + tol) or np.any(fb < -tol) or np.any(fb > bounds.f_max_n + tol):
        raise UsageError(f"forces must lie in [0, {bounds.f_max_n}] N")
    if np.any((fa > 0) & (fb > 0)):
        raise UsageError("F_acc and F_brake are both non-zero in some sample")
    if cooling in names:
        pc = u[:, names.index(cooling)]
        if np.any(pc < -1e-9) or np.any(pc > bounds.p_cool_max_w * (1 + 1e-9)):
            raise UsageError(f"{cooling} must lie in [0, {bounds.p_cool_max_w}] W")


def check_envelope(
    traj: Trajectory,
    envelope: Envelope = Envelope(),
    *,
    speed: str = "v_mps",
    soc: str = "soc_pct",
    temperature: str | None = "temp_c",
) -> None:
    """Raise ``ValueError`` naming the first state that leaves the envelope (the states named by a
    vehicle's roles; default the EV models' names)."""
    checks = [
        (speed, envelope.v_min_mps - 1e-6, envelope.v_max_mps),
        (soc, envelope.soc_min_pct, envelope.soc_max_pct),
        (temperature, envelope.temp_min_c, envelope.temp_max_c),
    ]
    for name, lo, hi in checks:
        if name not in traj.state_names:
            continue
        x = traj[name]
        bad = np.flatnonzero((x < lo) | (x > hi))
        if bad.size:
            raise UsageError(
                f"{name} = {x[bad[0]]:.4g} at t = {traj.time_s[bad[0]]:.0f} s leaves "
                f"the envelope [{lo:g}, {hi:g}]; lower the amplitude, shorten the run "
                "or change the initial state"
            )


def excite_vehicle(
    model,
    kind: str = "am-prbs",
    *,
    duration_s: float = 600.0,
    dt_s: float = 1.0,
    seed: int = 0,
    x0=None,
    amplitude: float = 0.5,
    min_dwell: int = 2,
    cycle=None,
    driver: SpeedFollowingDriver = SpeedFollowingDriver(),
    dither: float = 0.1,
    bounds: InputBounds = InputBounds(),
    envelope: Envelope = Envelope(),
    v_guard_mps: tuple[float, float] = (3.0, 42.0),
    soc_guard_pct: float = 35.0,
    temp_guard_c: tuple[float, float] = (13.0, 37.0),
    cooling: str = "mixed",
    substeps: int = 10,
) -> Trajectory:
    """Simulate the vehicle ``model`` under an excitation signal, inside its envelope.

    The EV design of the module docstring (what :func:`sindyc_ev.signals.excite` runs for a
    system carrying :data:`VEHICLE_EXCITATION`).

    Parameters
    ----------
    model : System
        A system with the vehicle roles (:class:`~sindyc_ev.ev.roles.VehicleSignals`).
    kind : {"prbs", "am-prbs", "multisine", "chirp", "steps", "driving", "cycle"}, default="am-prbs"
        Open-loop signal, or ``"driving"`` (the driver on :func:`random_speed_targets`) or
        ``"cycle"`` (the driver on ``cycle``).
    duration_s : float, default=600.0
        Ignored for ``"cycle"`` (the cycle's length is used).
    dt_s : float, default=1.0
        Sample (zero-order-hold) interval.
    seed : int, default=0
    x0 : array-like, optional
        Initial state; default: at rest, SOC from the seed in [60, 95] %, T from the seed
        in [18, 32] °C.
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
        Actuator limits and the state envelope kept.
    v_guard_mps : (float, float), default=(3.0, 42.0)
        Open-loop kinds: below the first no braking (traction instead), above
        the second no traction (braking instead).
    soc_guard_pct : float, default=35.0
        Below this SOC no traction.
    temp_guard_c : (float, float), default=(13.0, 37.0)
        Cooling off below the first, at full power above the second.
    cooling : {"mixed", "prbs", "thermostat"}, default="mixed"
        With a cooling input: ``"prbs"`` an AM-PRBS in ``[0, p_cool_max_w]``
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
    kinds = SIGNAL_KINDS + VEHICLE_SIGNAL_KINDS
    if kind not in kinds:
        raise UsageError(f"unknown signal kind {kind!r}; choose one of {', '.join(kinds)}")
    if not 0 < amplitude <= 1:
        raise UsageError(f"amplitude must be in (0, 1], got {amplitude!r}")
    rng = np.random.default_rng(seed)
    t, v_ref = _time_grid(kind, cycle, duration_s, dt_s)
    n = t.size
    x0 = _vehicle_x0(model, rng, x0)
    if kind == "driving":
        v_ref = random_speed_targets(n, v_max_mps=min(40.0, v_guard_mps[1]), seed=seed)
    if v_ref is not None:
        base = dither * am_prbs(n, min_dwell=min_dwell, seed=seed + 1)
    else:
        base = amplitude * normalised_signal(kind, n, dt_s, seed, min_dwell)
    cool = bounds.p_cool_max_w * 0.5 * (1.0 + am_prbs(n, min_dwell=4 * min_dwell, seed=seed + 2))
    regime, setpoint = cooling_regimes(n, dt_s, cooling, seed=seed + 3)
    cool = np.where(regime == COOLING_OFF, 0.0, np.where(regime == COOLING_FULL, bounds.p_cool_max_w, cool))
    policy = _VehiclePolicy(
        model,
        t,
        dt_s,
        v_ref,
        base,
        cool,
        driver,
        bounds,
        v_guard_mps,
        soc_guard_pct,
        temp_guard_c,
        np.where(regime == COOLING_THERMOSTAT, setpoint, np.nan),
    )
    traj = simulate(model, t, x0, policy=policy, substeps=substeps)
    names = policy.sig.names
    check_inputs(
        traj.inputs,
        model.input_names,
        bounds,
        traction=names["traction"],
        brake=names["brake"],
        cooling=names.get("cooling"),
    )
    check_envelope(traj, envelope, speed=names["speed"], soc=names["soc"], temperature=names.get("temperature"))
    info = {
        "kind": kind,
        "seed": int(seed),
        "dt_s": float(dt_s),
        "amplitude": float(amplitude),
        "min_dwell": int(min_dwell),
        "dither": float(dither) if v_ref is not None else None,
        "cycle": getattr(cycle, "name", None) if kind == "cycle" else None,
        "x0": x0.tolist(),
        "duration_s": float(t[-1] - t[0]),
        "cooling": cooling if names.get("cooling") is not None else None,
    }
    return traj.replace(metadata=dict(traj.metadata, excitation=info))


#: Cooling regimes of :func:`cooling_regimes`.
COOLING_PRBS, COOLING_OFF, COOLING_FULL, COOLING_THERMOSTAT = 0, 1, 2, 3
#: Cooling excitation designs of :func:`excite_vehicle`.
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
        regime[k : k + length] = {"mixed": r, "prbs": COOLING_PRBS, "thermostat": COOLING_THERMOSTAT}[cooling]
        setpoint[k : k + length] = rng.uniform(22.0, 32.0)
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
    return sample_times(duration_s, dt_s), None


def _vehicle_x0(model, rng, x0) -> np.ndarray:
    """At rest, SOC in [60, 95] % and T in [18, 32] °C drawn from ``rng`` (unless ``x0`` is given)."""
    if x0 is None:
        sig = VehicleSignals.of(model)
        x0 = model.default_x0()  # at rest
        x0[sig.soc] = float(rng.uniform(60.0, 95.0))
        if sig.temperature is not None:
            x0[sig.temperature] = float(rng.uniform(18.0, 32.0))
    return np.asarray(x0, dtype=float)


def _clip(a: float, lo: float, hi: float) -> float:
    """``float(np.clip(a, lo, hi))`` of one number for bounds ``lo < hi`` that are not NaN (the policy's: ``a``
    itself when it is inside, at a bound or NaN, as numpy returns it), without numpy's call on a scalar, which
    the policy pays at every simulation step."""
    return float(lo if a < lo else hi if a > hi else a)


class _VehiclePolicy:
    """The excitation's feedback ``u(t, x)``: the signal (or the driver), split into traction and
    brake, with the supervisor that keeps the vehicle inside the envelope."""

    def __init__(
        self, model, t, dt_s, v_ref, base, cool, driver, bounds, v_guard, soc_guard, temp_guard, thermostat_c=None
    ):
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
            self.integral = _clip(self.integral + err * self.dt_s, -50.0, 50.0)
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
        f = _clip(f, -f_max, f_max)
        u = np.zeros(self.model.n_inputs)  # by role: any input order
        u[sig.traction], u[sig.brake] = max(f, 0.0), max(-f, 0.0)
        if sig.cooling is not None:
            pc = self.cool[k]
            if sig.temperature is not None and np.isfinite(self.thermostat_c[k]):
                share = (x[sig.temperature] - self.thermostat_c[k]) / THERMOSTAT_BAND_C
                pc = self.bounds.p_cool_max_w * _clip(share, 0.0, 1.0)
            if sig.temperature is not None and x[sig.temperature] > self.temp_guard[1]:
                pc = self.bounds.p_cool_max_w
            elif sig.temperature is not None and x[sig.temperature] < self.temp_guard[0]:
                pc = 0.0
            u[sig.cooling] = pc
        return u


class VehicleExcitation(ExcitationDesign):
    """The EV's excitation design (module docstring): :func:`excite_vehicle` and the EV dataset.

    Attributes
    ----------
    excite_options : tuple of str
        The options of :func:`excite_vehicle` beyond the common ones (``cycle``, ``driver``,
        ``dither``, ``bounds``, ``envelope``, the guards, ``cooling``).
    dataset_options : tuple of str
        The options of :meth:`dataset_runs`.
    """

    excite_options = (
        "cycle",
        "driver",
        "dither",
        "bounds",
        "envelope",
        "v_guard_mps",
        "soc_guard_pct",
        "temp_guard_c",
        "cooling",
    )
    dataset_options = ("test_cycle", "cycle_dither", "mix_driving", "cooling")

    def kinds(self) -> tuple[str, ...]:
        return SIGNAL_KINDS + VEHICLE_SIGNAL_KINDS

    def excite(self, system, kind: str, **options) -> Trajectory:
        """:func:`excite_vehicle` (its keyword arguments)."""
        return excite_vehicle(system, kind, **options)

    def dataset_runs(
        self,
        system,
        signal: str,
        *,
        n_train: int,
        seed: int,
        duration_s: float,
        validation_duration_s: float,
        test_cycle: str | None = "ftp75",
        cycle_dither: float = 0.03,
        mix_driving: bool = True,
        cooling: str = "mixed",
    ) -> tuple[list[DatasetRun], dict]:
        """The EV dataset's runs (module docstring) and its ``generation`` metadata.

        Parameters
        ----------
        test_cycle : str or None, default="ftp75"
            Cycle driven by the driver in the test set (``None``: no cycle run).
        cycle_dither : float, default=0.03
            Dither of the driver on the test cycle.
        mix_driving : bool, default=True
            Odd-numbered training runs use the driver on random targets instead of ``signal``.
        cooling : {"mixed", "prbs", "thermostat"}, default="mixed"
            The cooling excitation of every run (:func:`excite_vehicle`).
        """
        if cooling not in COOLING_KINDS:
            raise UsageError(f"unknown cooling excitation {cooling!r}; choose one of {', '.join(COOLING_KINDS)}")
        vdur = validation_duration_s
        kw = {"cooling": cooling}
        kinds = [("driving" if mix_driving and i % 2 else signal) for i in range(int(n_train))]
        runs = [DatasetRun(f"train_{i:02d}_{k}", "train", k, seed + i, duration_s, kw) for i, k in enumerate(kinds)]
        runs += [
            DatasetRun("validation_signal", "validation", signal, seed + 100, vdur, kw),
            DatasetRun("validation_driving", "validation", "driving", seed + 101, vdur, kw),
            DatasetRun("test_driving", "test", "driving", seed + 200, vdur, kw),
        ]
        if test_cycle is not None:
            from sindyc_ev.ev.cycles import load_cycle

            runs.append(
                DatasetRun(
                    f"test_{test_cycle}",
                    "test",
                    "cycle",
                    seed + 201,
                    0.0,
                    dict(kw, cycle=load_cycle(test_cycle), dither=cycle_dither),
                )
            )
        meta = {
            "test_cycle": test_cycle,
            "cycle_dither": float(cycle_dither),
            "train_kinds": kinds,
            "cooling": cooling if "cooling" in getattr(system, "roles", {}) else None,
        }
        return runs, meta


#: The design the EV models carry.
VEHICLE_EXCITATION = VehicleExcitation()
