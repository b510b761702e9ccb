"""Excitation signals for system identification, and the plant runs they drive.

Two layers:

* **Normalised signals** ``r[k] ∈ [-1, 1]`` on a uniform sample grid (one value
  per zero-order-hold interval): :func:`prbs`, :func:`am_prbs`,
  :func:`multisine` (Schroeder phases), :func:`chirp_signal`,
  :func:`random_steps`. They are pure functions of their arguments and a seed,
  registered in :data:`SIGNALS`.
* :func:`excite` turns a signal into inputs of a system and simulates it, as the
  system's **excitation design** says (:class:`ExcitationDesign`). The default
  design serves any system: every input is excited independently within its
  bounds (:func:`excite_inputs`), and every run is checked against the state
  bounds (a violation raises ``UsageError``, never clipped silently). A system
  whose experiments need more carries its own design
  (``System(..., excitation=design)``); the EV models carry the EV's
  (:mod:`sindyc_ev.ev.excitation`: force split, supervisor, speed-following driver,
  drive cycles), which also registers its signal kinds (``driving``, ``cycle``).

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

from typing import NamedTuple

import numpy as np

from sindyc_ev.errors import SimulationError, UsageError
from sindyc_ev.registry import Registry
from sindyc_ev.simulation import Trajectory, simulate

__all__ = [
    "SIGNALS",
    "SIGNAL_KINDS",
    "INPUT_SIGNAL_KINDS",
    "prbs",
    "am_prbs",
    "multisine",
    "chirp_signal",
    "random_steps",
    "excite",
    "excite_inputs",
    "excitation_range",
    "ExcitationDesign",
    "DatasetRun",
    "DEFAULT_EXCITATION",
    "excitation_design",
    "check_options",
    "normalised_signal",
    "sample_times",
    "check_state_bounds",
    "departure_cause",
]

#: Excitation signals. The open-loop ones (every system takes them) have
#: ``factory(n, dt_s, seed, min_dwell) -> ndarray`` in [-1, 1]; an application registers the
#: kinds its own excitation design understands (the EV's ``driving`` and ``cycle``, with
#: ``tags={"vehicle"}``) without a factory.
SIGNALS = Registry("signal")
SIGNALS.add(
    "prbs",
    lambda n, dt_s, seed, min_dwell: prbs(n, min_dwell=min_dwell, seed=seed),
    description="two-level pseudo-random binary sequence (maximum-length LFSR)",
)
SIGNALS.add(
    "am-prbs",
    lambda n, dt_s, seed, min_dwell: am_prbs(n, min_dwell=min_dwell, seed=seed),
    description="PRBS with a random amplitude per dwell (many levels)",
)
SIGNALS.add(
    "multisine",
    lambda n, dt_s, seed, min_dwell: multisine(
        n, dt_s=dt_s, f_max_hz=min(0.5 / dt_s, 0.5 / (min_dwell * dt_s)), n_freqs=40, seed=seed
    ),
    description="Schroeder-phased multisine",
)
SIGNALS.add(
    "chirp",
    lambda n, dt_s, seed, min_dwell: chirp_signal(
        n, dt_s=dt_s, f1_hz=min(0.5 / dt_s, 0.25 / (min_dwell * dt_s)), seed=seed
    ),
    description="logarithmic swept sine",
)
SIGNALS.add(
    "steps",
    lambda n, dt_s, seed, min_dwell: random_steps(
        n, min_dwell=min_dwell, max_dwell=max(min_dwell, 8 * min_dwell), seed=seed
    ),
    description="random steps of random dwell",
)
#: The open-loop signal kinds, understood by every excitation design.
SIGNAL_KINDS = ("prbs", "am-prbs", "multisine", "chirp", "steps")
#: Open-loop kinds :func:`excite_inputs` understands (the same as :data:`SIGNAL_KINDS`).
INPUT_SIGNAL_KINDS = SIGNAL_KINDS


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


def am_prbs(n_samples: int, *, min_dwell: int = 1, seed: int | None = 0, min_amplitude: float = 0.1) -> np.ndarray:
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


def multisine(
    n_samples: int,
    *,
    dt_s: float = 1.0,
    f_min_hz: float | None = None,
    f_max_hz: float | None = None,
    n_freqs: int = 20,
    seed: int | None = 0,
) -> np.ndarray:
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
        raise UsageError(f"need 0 < f_min_hz <= f_max_hz <= Nyquist {0.5 / dt_s} Hz, got {f_min}, {f_max}")
    k_lo, k_hi = max(1, int(round(f_min / f0))), max(1, int(round(f_max / f0)))
    harmonics = np.unique(np.linspace(k_lo, k_hi, max(1, int(n_freqs))).round().astype(int))
    m = harmonics.size
    phases = -np.pi * np.arange(1, m + 1) * np.arange(m) / m
    t = np.arange(n) * dt_s
    r = np.sum(np.cos(2 * np.pi * np.outer(t, harmonics * f0) + phases), axis=1)
    shift = int(np.random.default_rng(seed).integers(0, n))
    r = np.roll(r, shift)
    return r / np.max(np.abs(r))


def chirp_signal(
    n_samples: int,
    *,
    dt_s: float = 1.0,
    f0_hz: float = 0.002,
    f1_hz: float | None = None,
    method: str = "logarithmic",
    seed: int | None = 0,
) -> np.ndarray:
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


def random_steps(
    n_samples: int,
    *,
    min_dwell: int = 5,
    max_dwell: int = 30,
    seed: int | None = 0,
    low: float = -1.0,
    high: float = 1.0,
) -> np.ndarray:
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
        out[k : k + d] = rng.uniform(low, high)
        k += d
    return out


def normalised_signal(kind: str, n: int, dt_s: float, seed: int, min_dwell: int) -> np.ndarray:
    """The open-loop signal ``kind`` in [-1, 1], ``n`` samples (its registered factory)."""
    entry = SIGNALS.get(kind)
    if entry.factory is None:
        raise UsageError(f"signal {kind!r} is not an open-loop signal; choose one of {', '.join(INPUT_SIGNAL_KINDS)}")
    return entry.factory(n, dt_s, seed, min_dwell)


def sample_times(duration_s: float, dt_s: float) -> np.ndarray:
    """Sample times ``0, dt_s, ..., duration_s`` of an excitation run (at least three samples)."""
    if not duration_s >= 2 * dt_s:
        raise UsageError(f"duration_s = {duration_s} must cover at least two steps of dt_s = {dt_s} (three samples)")
    return np.arange(0.0, duration_s + 0.5 * dt_s, dt_s)


class DatasetRun(NamedTuple):
    """One simulated run of an identification dataset (see :meth:`ExcitationDesign.dataset_runs`).

    ``options`` are keyword options of the design's :meth:`~ExcitationDesign.excite`.
    """

    name: str
    role: str
    kind: str
    seed: int
    duration_s: float
    options: dict


class ExcitationDesign:
    """How a system is excited for identification: the signals it takes and its dataset's runs.

    This base design serves any system: every input is excited independently within its
    bounds (:func:`excite_inputs`), and a dataset (:meth:`dataset_runs`) holds the train runs
    of the signal (seeds ``seed, seed+1, ...``), two validation runs of the signal
    (``seed+100``, ``seed+101``) and two test runs, of the signal (``seed+200``) and of
    another input shape (random steps, ``seed+201``; a multisine when the signal is steps).

    An application whose systems need a different experiment subclasses it and overrides
    :meth:`excite`, :meth:`dataset_runs` and the option names (the EV's
    :class:`sindyc_ev.ev.excitation.VehicleExcitation`: a driver, a supervisor, a drive cycle
    in the test set); a system carries its design as ``System(..., excitation=design)``
    (:attr:`~sindyc_ev.system.BaseSystem.excitation`). :func:`excite` and
    :func:`~sindyc_ev.identification.datasets.generate_dataset` ask the system's design, so
    the toolkit never branches on what kind of system it is.

    Attributes
    ----------
    excite_options : tuple of str
        Keyword options :meth:`excite` takes beyond the common ones (none here).
    dataset_options : tuple of str
        Keyword options :meth:`dataset_runs` takes (none here).

    Examples
    --------
    A design that excites the one input with a plain PRBS whatever signal is asked for:

    >>> from sindyc_ev import System
    >>> from sindyc_ev.signals import ExcitationDesign, excite, excite_inputs
    >>> class AlwaysPRBS(ExcitationDesign):
    ...     def excite(self, system, kind, **common):
    ...         return excite_inputs(system, "prbs", **common)
    >>> lag = System("lag", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]],
    ...              input_bounds={"u": (-1.0, 1.0)}, excitation=AlwaysPRBS())
    >>> sorted(set(excite(lag, "multisine", duration_s=20.0).inputs[:, 0].tolist()))
    [-0.5, 0.5]
    """

    excite_options: tuple = ()
    dataset_options: tuple = ()

    def kinds(self) -> tuple[str, ...]:
        """The signal kinds :meth:`excite` understands."""
        return SIGNAL_KINDS

    def excite(
        self,
        system,
        kind: str,
        *,
        duration_s: float,
        dt_s: float,
        seed: int,
        x0,
        amplitude: float,
        min_dwell: int,
        substeps: int,
    ) -> Trajectory:
        """Simulate ``system`` under the signal ``kind`` (:func:`excite_inputs`)."""
        return excite_inputs(
            system,
            kind,
            duration_s=duration_s,
            dt_s=dt_s,
            seed=seed,
            x0=x0,
            amplitude=amplitude,
            min_dwell=min_dwell,
            substeps=substeps,
        )

    def dataset_runs(
        self, system, signal: str, *, n_train: int, seed: int, duration_s: float, validation_duration_s: float
    ) -> tuple[list[DatasetRun], dict]:
        """The runs of an identification dataset, and what to add to its ``generation`` metadata."""
        kinds = [signal] * int(n_train)
        vdur = validation_duration_s
        runs = [DatasetRun(f"train_{i:02d}_{k}", "train", k, seed + i, duration_s, {}) for i, k in enumerate(kinds)]
        runs += [
            DatasetRun("validation_signal", "validation", signal, seed + 100, vdur, {}),
            DatasetRun("validation_signal_2", "validation", signal, seed + 101, vdur, {}),
            DatasetRun("test_signal", "test", signal, seed + 200, vdur, {}),
            DatasetRun("test_steps", "test", "steps" if signal != "steps" else "multisine", seed + 201, vdur, {}),
        ]
        return runs, {"train_kinds": kinds}


#: The design of a system that carries none.
DEFAULT_EXCITATION = ExcitationDesign()


def excitation_design(system) -> ExcitationDesign:
    """The excitation design ``system`` carries (its ``excitation``), else :data:`DEFAULT_EXCITATION`."""
    design = getattr(system, "excitation", None)
    return DEFAULT_EXCITATION if design is None else design


def check_options(design, options: dict, which: str, system) -> None:
    """Raise ``UsageError`` naming the options ``design`` does not take (``which``: ``"excite"`` or
    ``"dataset"``)."""
    known = tuple(getattr(design, f"{which}_options", ()))
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise UsageError(
            f"the excitation design of {getattr(system, 'name', system)!r} takes no option(s) "
            f"{unknown}; its options: {', '.join(known) or 'none'}"
        )


def excite(
    model,
    kind: str = "am-prbs",
    *,
    duration_s: float = 600.0,
    dt_s: float = 1.0,
    seed: int = 0,
    x0=None,
    amplitude: float = 0.5,
    min_dwell: int = 2,
    substeps: int = 10,
    **options,
) -> Trajectory:
    """Simulate ``model`` under an excitation signal, as its excitation design says.

    Any system without a design of its own gets every input excited independently by the
    signal within its bounds (:func:`excite_inputs`); a system carrying a design
    (:class:`ExcitationDesign`, e.g. the EV models: :mod:`sindyc_ev.ev.excitation`) gets that
    design's run, with its own signal kinds and ``options``.

    Parameters
    ----------
    model : System
    kind : str, default="am-prbs"
        An open-loop signal (:data:`SIGNAL_KINDS`) or a kind of the system's design.
    duration_s : float, default=600.0
        Length of the run.
    dt_s : float, default=1.0
        Sample (zero-order-hold) interval.
    seed : int, default=0
    x0 : array-like, optional
        Initial state (default: the design's; see :func:`excite_inputs`).
    amplitude : float, default=0.5
        Share of the input range used by the open-loop signals.
    min_dwell : int, default=2
        Minimum dwell in samples of the PRBS / step signals.
    substeps : int, default=10
        RK4 sub-steps of the plant per sample.
    **options
        Options of the system's design (its ``excite_options``; e.g. the EV's ``cycle``,
        ``driver``, ``cooling``); an option the design does not take is a ``UsageError``.

    Returns
    -------
    Trajectory
        With ``metadata["excitation"]`` describing how it was made.
    """
    if not 0 < amplitude <= 1:
        raise UsageError(f"amplitude must be in (0, 1], got {amplitude!r}")
    design = excitation_design(model)
    check_options(design, options, "excite", model)
    return design.excite(
        model,
        kind,
        duration_s=duration_s,
        dt_s=dt_s,
        seed=seed,
        x0=x0,
        amplitude=amplitude,
        min_dwell=min_dwell,
        substeps=substeps,
        **options,
    )


def excite_inputs(
    model,
    kind: str = "am-prbs",
    *,
    duration_s: float = 600.0,
    dt_s: float = 1.0,
    seed: int = 0,
    x0=None,
    amplitude: float = 0.5,
    min_dwell: int = 2,
    substeps: int = 10,
) -> Trajectory:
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
        what = (
            f"is not an open-loop signal ({SIGNALS.get(kind).description}; it belongs to an application's "
            "excitation design)"
            if kind in SIGNALS
            else "is not a registered signal"
        )
        raise UsageError(f"signal {kind!r} {what}; {model.name} takes one of {', '.join(INPUT_SIGNAL_KINDS)}")
    lo, hi = excitation_range(model)
    free = [n for n, a, b in zip(model.input_names, lo, hi) if not (np.isfinite(a) and np.isfinite(b))]
    if free:
        raise UsageError(
            f"input(s) {free} of {model.name} have no finite bounds; give "
            "input_bounds={name: (lower, upper)} so that the excitation knows their range"
        )
    t = sample_times(duration_s, dt_s)
    n = t.size
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    r = np.column_stack([normalised_signal(kind, n, dt_s, seed + 7919 * j, min_dwell) for j in range(model.n_inputs)])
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

    def cause() -> str:
        return departure_cause(model, x0, centre) or "lower the amplitude, shorten the run or change the initial state"

    def policy(t_k, x):  # the inputs above, held; the run stops at the first state outside its bounds
        _check_state(model, x, t_k, slo, shi, cause)
        return next(held)

    try:
        traj = simulate(model, t, x0, policy=policy, substeps=substeps)
    except SimulationError as exc:
        raise UsageError(f"{model.name}: {exc} under the excitation; {cause()}") from None
    _check_state(model, traj.states[-1], traj.time_s[-1], slo, shi, cause)  # the policy saw every other sample
    info = {
        "kind": kind,
        "seed": int(seed),
        "dt_s": float(dt_s),
        "amplitude": float(amplitude),
        "min_dwell": int(min_dwell),
        "x0": x0.tolist(),
        "duration_s": float(t[-1] - t[0]),
    }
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


def _bound_message(name, value, t_s, lo, hi, cause: str = "") -> str:
    return f"{name} = {value:.4g} at t = {t_s:g} s leaves its bounds [{lo:g}, {hi:g}] under the excitation; " + (
        cause or "lower the amplitude, shorten the run or change the initial state"
    )


def _dominant(model, vector) -> str:
    """The state with the largest scaled share of an eigenvector."""
    w = np.abs(np.asarray(vector)) / model.scale_vector(model.state_names)
    return model.state_names[int(np.argmax(w))]


def departure_cause(model, x0, u) -> str:
    """Why an open-loop run from ``x0`` under inputs around ``u`` likely left the state bounds, and
    the option that helps: read from the eigenvalues of the linearisation at ``(x0, u)``.

    * a positive real part: an **unstable equilibrium** (the upright pendulum) — only feedback
      keeps it; ``--closed-loop`` (a stabilising LQR with the signal as dither) helps;
    * a zero eigenvalue: a **free integrator** (a cart's position, a tank without outflow) — the
      input's mean drives it away; ``--closed-loop``, a shorter ``--dwell`` or a lower
      ``--amplitude`` help;
    * otherwise the linearisation is stable, so the run went over a **runaway branch** (a
      nonlinearity far from ``x0``: ignition, a stall) — a lower ``--amplitude``, an ``--x0``
      nearer a stable operating point, or ``--closed-loop``.

    Returns "" when the system has no equations (a data-only system) or the linearisation
    cannot be evaluated at ``(x0, u)``.
    """
    try:
        a, _, _ = model.linearize(np.asarray(x0, dtype=float), np.asarray(u, dtype=float))
        lam, vec = np.linalg.eig(a)
    except Exception:  # a data-only system, a rhs CasADi cannot differentiate there: no diagnosis,
        # and the bound failure it would explain is still raised
        return ""
    if not np.all(np.isfinite(lam)):
        return ""
    size = max(1.0, float(np.max(np.abs(lam))))
    k = int(np.argmax(lam.real))
    if lam[k].real > 1e-6 * size:
        kind = "real" if abs(lam[k].imag) <= 1e-9 * size else "complex"
        return (
            f"likely cause: an unstable equilibrium (the linearisation at x0 has a positive {kind} "
            f"eigenvalue {lam[k].real:.3g}{f' ± {abs(lam[k].imag):.3g}j' if kind == 'complex' else ''} 1/s, "
            f"mostly {_dominant(model, vec[:, k])}): only feedback keeps it; use `identify-data "
            "--closed-loop` (a stabilising LQR around --x0 with the signal as dither on the input)"
        )
    zero = np.flatnonzero(np.abs(lam) <= 1e-9 * size)
    if zero.size:
        names = sorted({_dominant(model, vec[:, j]) for j in zero})
        return (
            f"likely cause: a free integrator (a zero eigenvalue of the linearisation at x0, in "
            f"{', '.join(names)}): the input's mean drives it away; use `identify-data --closed-loop` "
            "(a stabilising LQR around --x0), a shorter --dwell or a lower --amplitude"
        )
    return (
        "likely cause: a runaway branch (the linearisation at x0 is stable, eigenvalues' largest real "
        f"part {lam[k].real:.3g} 1/s, so a nonlinearity away from x0 took the state out); lower "
        "--amplitude, start nearer a stable operating point (--x0) or use `identify-data --closed-loop`"
    )


def _outside(x, lo, hi) -> np.ndarray:
    """Where ``x`` (a state or rows of states) lies outside ``[lo, hi]`` beyond rounding (NaN too)."""
    with np.errstate(invalid="ignore"):  # an infinite bound's tolerance
        return ~((x >= lo - 1e-9 * np.maximum(1.0, np.abs(lo))) & (x <= hi + 1e-9 * np.maximum(1.0, np.abs(hi))))


def _check_state(model, x, t_s, lo, hi, cause=None) -> None:
    """Raise ``UsageError`` naming the first state of ``x`` outside ``[lo, hi]``; ``cause()`` (if
    given) says why and what helps (:func:`departure_cause`)."""
    out = np.flatnonzero(_outside(x, lo, hi))
    if out.size:
        i = int(out[0])
        raise UsageError(_bound_message(model.state_names[i], x[i], t_s, lo[i], hi[i], cause() if cause else ""))


def check_state_bounds(traj: Trajectory, model) -> None:
    """Raise ``UsageError`` naming the first sample and state outside ``model.state_bounds``."""
    lo, hi = model.bounds_arrays("state")
    rows = np.flatnonzero(_outside(traj.states, lo, hi).any(axis=1))
    if rows.size:
        _check_state(model, traj.states[rows[0]], traj.time_s[rows[0]], lo, hi)
