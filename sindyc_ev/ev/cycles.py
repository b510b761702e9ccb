"""Standard drive cycles and loading of user speed traces.

Shipped cycles (package data, 1 Hz, exact regulatory values; see ``datasets/PROVENANCE.md``):

========  ==========================================  =====  ========
name      cycle                                       s      km
========  ==========================================  =====  ========
ftp75     EPA FTP-75 (UDDS + bag 1 again, no soak)    1874   17.77
udds      EPA Urban Dynamometer Driving Schedule      1369   11.99
hwfet     EPA Highway Fuel Economy Test               765    16.51
us06      EPA US06 (SFTP, aggressive/high speed)      600    12.89
wltc3b    UNECE WLTC class 3b                         1800   23.27
========  ==========================================  =====  ========

A cycle is tracked inside a speed band (thesis §4.1: speed ±1.5 m/s) and must
end within ±2 m of the reference distance; see :meth:`DriveCycle.band` and
:meth:`DriveCycle.final_distance_bounds`.

User CSVs need a ``t_s`` column (seconds) and exactly one speed column: ``speed_mps``,
``speed_kmh`` or ``speed_mph``.  Extra columns are ignored.  A file is read through
:mod:`sindyc_ev.safe_load` (at most :data:`~sindyc_ev.safe_load.MAX_CYCLE_ROWS` samples) and
checked to be a plausible car's speed trace before anything is computed from it: at least
:data:`MIN_CSV_SAMPLES` samples, strictly increasing finite time in seconds (a median step of
:data:`MAX_MEDIAN_DT_S` or more is refused as milliseconds; above :data:`WARN_MEDIAN_DT_S` a
warning says the trace is coarse), finite non-negative speeds, a peak of at most
:data:`PLAUSIBLE_MAX_SPEED_MPS` and no acceleration or deceleration above
:data:`PLAUSIBLE_MAX_ACCEL_MPS2` (both usually mean km/h in a ``speed_mps`` column).
"""

from __future__ import annotations

import functools
import math
import os
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from sindyc_ev.errors import CycleError
from sindyc_ev.safe_load import MAX_CSV_BYTES, MAX_CYCLE_ROWS, read_csv_rows, snippet

__all__ = ["CYCLE_NAMES", "CycleError", "DriveCycle", "list_cycles", "load_cycle"]

CYCLE_NAMES = ("ftp75", "udds", "hwfet", "us06", "wltc3b")
#: The shipped cycles' folder (package data, ``sindyc_ev/ev/data/cycles``; provenance in ``datasets/``).
DATA_DIR = Path(str(resources.files("sindyc_ev.ev.data").joinpath("cycles")))

# Keys are lower-case with every non-alphanumeric character removed, so
# "FTP-75", "ftp_75" and "Ftp 75" all become "ftp75".
_ALIASES = {
    "ftp75": "ftp75",
    "ftp": "ftp75",
    "udds": "udds",
    "la4": "udds",
    "fuds": "udds",
    "hwfet": "hwfet",
    "hfet": "hwfet",
    "hwy": "hwfet",
    "highway": "hwfet",
    "us06": "us06",
    "wltc3b": "wltc3b",
    "wltc": "wltc3b",
    "wltcclass3b": "wltc3b",
}

MPS_PER_KMH = 1.0 / 3.6
MPS_PER_MPH = 0.44704  # exact (1 mile = 1609.344 m)
_SPEED_COLUMNS = {"speed_mps": 1.0, "speed_kmh": MPS_PER_KMH, "speed_mph": MPS_PER_MPH}
_UNIT_LABEL = {"speed_mps": "m/s", "speed_kmh": "km/h", "speed_mph": "mph"}
PLAUSIBLE_MAX_SPEED_MPS = 60.0  # 216 km/h; above this a unit mix-up is far likelier
#: Largest |dv/dt| of a user cycle [m/s²]: 10 m/s² is beyond a road car's grip (about 1 g); the
#: shipped cycles peak at 3.8 m/s² (US06), and km/h read as m/s multiplies accelerations by 3.6.
PLAUSIBLE_MAX_ACCEL_MPS2 = 10.0
#: Fewest samples of a user cycle: 3 (two steps; a 2-sample trace is no trip to plan).
MIN_CSV_SAMPLES = 3
#: A median time step above this [s] loads with a warning (drive cycles are sampled at 1 Hz or faster).
WARN_MEDIAN_DT_S = 10.0
#: A median time step of this or more [s] is refused: the time is in milliseconds, not seconds.
MAX_MEDIAN_DT_S = 100.0
#: Shortest stretch of a cycle that is planned and driven (``--duration``, ``[study] duration_s``):
#: 20 s, the controllers' default horizon; shorter trips make every ratio of a report meaningless.
MIN_PLAN_DURATION_S = 20.0
_DT_RTOL = 1e-6  # relative tolerance on a "uniform" time step
_KMH_HINT = "if the speed is in km/h name the column speed_kmh (speed_mph for mph)"


def _sample(i: int) -> str:
    return f"sample {i}"


def _check_samples(
    time_s: np.ndarray,
    speed_mps: np.ndarray,
    where: Callable[[int], str],
    unit: str = "m/s",
    min_samples: int = 2,
) -> None:
    """Raise :class:`CycleError` unless the samples form a valid speed trace.

    Checks shape, finiteness, non-negative speed, at least ``min_samples`` samples and
    strictly increasing time.  ``where(i)`` names sample ``i`` in messages.
    """
    if time_s.ndim != 1 or time_s.shape != speed_mps.shape:
        raise CycleError(
            f"time_s and speed_mps must be 1-D arrays of equal length, got shapes {time_s.shape} and {speed_mps.shape}"
        )
    for label, arr in (("time", time_s), ("speed", speed_mps)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise CycleError(
                f"{where(bad[0])}: {label} is {arr[bad[0]]}; every value must be a finite number "
                f"(remove or fill the gap)"
            )
    neg = np.flatnonzero(speed_mps < 0)
    if neg.size:
        raise CycleError(
            f"{where(neg[0])}: negative speed {speed_mps[neg[0]]:g} {unit}; speeds must be >= 0 "
            f"(reverse driving is not supported; clip sensor noise to 0)"
        )
    if time_s.size < min_samples:
        raise CycleError(f"a drive cycle needs at least {min_samples} samples, got {time_s.size}")
    with np.errstate(over="ignore", invalid="ignore"):  # steps beyond 1.8e308 s overflow to inf (checked below)
        steps = np.diff(time_s)
    if not np.all(np.isfinite(steps)):
        raise CycleError(
            f"time values up to {np.abs(time_s).max():g} s are too large to subtract; t_s must be the time in seconds"
        )
    back = np.flatnonzero(steps <= 0)
    if back.size:
        i = back[0] + 1
        raise CycleError(
            f"{where(i)}: time {time_s[i]:g} s does not increase (previous sample is "
            f"{time_s[i - 1]:g} s); time must be strictly increasing with no duplicates"
        )


def _first_irregular_step(time_s: np.ndarray) -> int | None:
    """Index of the first sample whose step differs from the first step, else None."""
    dt = np.diff(time_s)
    off = np.flatnonzero(np.abs(dt - dt[0]) > _DT_RTOL * dt[0])
    return None if off.size == 0 else int(off[0]) + 1


def _readonly(values: np.ndarray) -> np.ndarray:
    arr = np.array(values, dtype=float)  # always a private copy
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False, repr=False)  # eq=False: arrays do not compare to a bool
class DriveCycle:
    """A uniformly sampled vehicle speed trace.

    Parameters
    ----------
    name : str
        Label used in logs and plots.
    time_s : array_like
        Sample times [s], strictly increasing with a uniform step.
    speed_mps : array_like
        Vehicle speed [m/s] at each sample, >= 0.

    Attributes
    ----------
    distance_m : numpy.ndarray
        Cumulative trapezoidal distance [m] at each sample (0 at the first).

    Notes
    -----
    Inputs are copied and every array is read-only, so a cycle can be shared
    (and cached) safely.  Invalid input raises :class:`CycleError`.
    """

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        t, v = _readonly(self.time_s), _readonly(self.speed_mps)
        _check_samples(t, v, _sample)
        irregular = _first_irregular_step(t)
        if irregular is not None:
            raise CycleError(
                f"{_sample(irregular)}: time step {t[irregular] - t[irregular - 1]:g} s differs "
                f"from the first step {t[1] - t[0]:g} s; resample to a uniform grid first"
            )
        steps_m = 0.5 * (v[1:] + v[:-1]) * np.diff(t)
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "speed_mps", v)
        object.__setattr__(self, "distance_m", _readonly(np.concatenate(([0.0], np.cumsum(steps_m)))))

    def __repr__(self) -> str:
        return (
            f"DriveCycle(name={self.name!r}, samples={self.time_s.size}, "
            f"duration_s={self.duration_s:g}, total_distance_m={self.total_distance_m:.1f}, "
            f"peak_speed_mps={self.peak_speed_mps:.2f})"
        )

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return float((self.time_s[-1] - self.time_s[0]) / (self.time_s.size - 1))

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def total_distance_m(self) -> float:
        """Trapezoidal distance over the whole cycle [m]."""
        return float(self.distance_m[-1])

    @property
    def peak_speed_mps(self) -> float:
        """Maximum speed [m/s]."""
        return float(self.speed_mps.max())

    def band(self, eps_v_mps: float = 1.5, v_max_mps: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
        """Speed-tracking corridor around the reference (thesis §4.1).

        Parameters
        ----------
        eps_v_mps : float, default 1.5
            Half-width of the band [m/s].
        v_max_mps : float, default 50.0
            Vehicle speed limit [m/s]; both bounds are clipped to ``[0, v_max_mps]``.

        Returns
        -------
        lower_mps, upper_mps : numpy.ndarray
            ``clip(speed -/+ eps_v_mps, 0, v_max_mps)``.  Where the reference
            itself exceeds ``v_max_mps`` the band lies below it.
        """
        if not eps_v_mps >= 0 or not v_max_mps > 0:
            raise ValueError(f"need eps_v_mps >= 0 and v_max_mps > 0, got {eps_v_mps}, {v_max_mps}")
        lower = np.clip(self.speed_mps - eps_v_mps, 0.0, v_max_mps)
        upper = np.clip(self.speed_mps + eps_v_mps, 0.0, v_max_mps)
        return lower, upper

    def final_distance_bounds(self, eps_s_m: float = 2.0) -> tuple[float, float]:
        """Allowed final distance ``(lo, hi)`` [m]: total distance ± ``eps_s_m`` (lo >= 0)."""
        if not eps_s_m >= 0:
            raise ValueError(f"need eps_s_m >= 0, got {eps_s_m}")
        total = self.total_distance_m
        return max(0.0, total - eps_s_m), total + eps_s_m

    def window(self, t_start_s: float, t_end_s: float) -> DriveCycle:
        """Samples with ``t_start_s <= t <= t_end_s``, re-timed to start at 0.

        Parameters
        ----------
        t_start_s, t_end_s : float
            Window limits [s] in this cycle's time axis; both must lie within the cycle.

        Returns
        -------
        DriveCycle
            A new cycle named ``"<name>[t_start_s:t_end_s]"`` whose distance restarts at 0.
        """
        t0, t1 = float(self.time_s[0]), float(self.time_s[-1])
        tol = _DT_RTOL * self.dt_s
        if not (t0 - tol <= t_start_s < t_end_s <= t1 + tol):
            raise CycleError(
                f"window [{t_start_s:g}, {t_end_s:g}] s must satisfy {t0:g} <= t_start_s < "
                f"t_end_s <= {t1:g} (the extent of cycle {self.name!r})"
            )
        keep = (self.time_s >= t_start_s - tol) & (self.time_s <= t_end_s + tol)
        if keep.sum() < 2:
            raise CycleError(
                f"window [{t_start_s:g}, {t_end_s:g}] s holds fewer than 2 samples of "
                f"{self.name!r} (dt = {self.dt_s:g} s); widen it"
            )
        t = self.time_s[keep]
        return DriveCycle(f"{self.name}[{t_start_s:g}:{t_end_s:g}]", t - t[0], self.speed_mps[keep])

    def head(self, duration_s: float) -> DriveCycle:
        """The first ``duration_s`` seconds of the cycle (see :meth:`window`)."""
        t0 = float(self.time_s[0])
        return self.window(t0, t0 + duration_s)

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write ``t_s,speed_mps`` (round-trip exact) and return the path."""
        path = Path(path)
        fmt = lambda x: np.format_float_positional(x, trim="-")  # noqa: E731
        lines = ["t_s,speed_mps"]
        lines += [f"{fmt(t)},{fmt(v)}" for t, v in zip(self.time_s, self.speed_mps)]
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path


def list_cycles() -> tuple[str, ...]:
    """Names of the shipped cycles, accepted by :func:`load_cycle`."""
    return CYCLE_NAMES


def _canonical_name(name: str) -> str | None:
    return _ALIASES.get(re.sub(r"[^0-9a-z]", "", name.lower()))


def load_cycle(name_or_path: str | os.PathLike, *, resample: bool = False) -> DriveCycle:
    """Load a shipped cycle by name or a user CSV by path.

    Parameters
    ----------
    name_or_path : str or path-like
        A shipped name (see :data:`CYCLE_NAMES`; aliases such as ``"FTP-75"``,
        ``"wltc_3b"`` or ``"WLTC"`` are accepted case-insensitively) or the path
        of a CSV with a ``t_s`` column and one of ``speed_mps``, ``speed_kmh``,
        ``speed_mph``.  km/h and mph are converted to m/s.
    resample : bool, default False
        A user CSV whose time step is not uniform is an error unless this is
        True; then it is linearly interpolated (:func:`numpy.interp`) onto a 1 s
        grid from its first time and a :class:`UserWarning` is emitted.  Uniform
        files are returned as they are.

    Returns
    -------
    DriveCycle
        Named after the canonical cycle name or the file stem.

    Raises
    ------
    CycleError
        Unknown name, missing file, a folder, an unreadable or oversized file
        (more than :data:`~sindyc_ev.safe_load.MAX_CYCLE_ROWS` samples), missing or
        ambiguous columns, non-numeric, NaN or infinite values, negative speeds,
        fewer than :data:`MIN_CSV_SAMPLES` samples, non-increasing or non-uniform
        time, time in milliseconds (median step >= :data:`MAX_MEDIAN_DT_S`), or
        speeds that look like km/h or mph: a peak above
        :data:`PLAUSIBLE_MAX_SPEED_MPS` (216 km/h) or a step with |dv/dt| above
        :data:`PLAUSIBLE_MAX_ACCEL_MPS2`.  Speeds between 50 and 60 m/s load;
        :meth:`DriveCycle.band` clips them.

    Warns
    -----
    UserWarning
        A median time step above :data:`WARN_MEDIAN_DT_S` (a coarse trace), or ``resample``
        applied.
    """
    if isinstance(name_or_path, str):
        canonical = _canonical_name(name_or_path)
        if canonical is not None:
            return _load_shipped(canonical)
    path = Path(name_or_path)
    if not _exists(path):
        what = "no such file" if path.suffix or len(path.parts) > 1 else "unknown cycle name"
        raise CycleError(
            f"{what}: {str(name_or_path)!r}. Use one of {', '.join(CYCLE_NAMES)} "
            f"or the path of a CSV with columns t_s and speed_mps (or speed_kmh / speed_mph)"
        )
    return _load_csv(path, path.stem, resample=resample)


def _exists(path: Path) -> bool:
    """Whether ``path`` exists; True when it cannot be told (a folder without permission): the
    reader then says why the file cannot be read."""
    try:
        return path.exists()
    except OSError:
        return True


@functools.cache
def _load_shipped(name: str) -> DriveCycle:
    path = DATA_DIR / f"{name}.csv"
    if not path.is_file():
        raise CycleError(
            f"shipped cycle file {path} is missing: the installation is incomplete; reinstall "
            f"sindyc-ev (pip install --force-reinstall sindyc-ev)"
        )
    return _load_csv(path, name, resample=False)


def _load_csv(path: Path, name: str, *, resample: bool) -> DriveCycle:
    """Read, check and (optionally) resample a cycle CSV (see :func:`load_cycle`)."""
    header, rows, lines = read_csv_rows(
        path, "cycle file", max_rows=MAX_CYCLE_ROWS, max_bytes=MAX_CSV_BYTES, error=CycleError
    )
    speed_col, i_t, i_v = _columns(path, header)
    t, v = _values(path, rows, lines, (("t_s", i_t), (speed_col, i_v)))
    where = lambda i: f"{path.name} line {lines[i]}"  # noqa: E731
    _check_samples(t, v, where, unit=_UNIT_LABEL[speed_col], min_samples=MIN_CSV_SAMPLES)
    v = v * _SPEED_COLUMNS[speed_col]
    if not v.any():
        raise CycleError(f"{path}: the speed is 0 in every sample; a drive cycle must move (nothing to plan or track)")
    with np.errstate(over="ignore", invalid="ignore"):  # absurd magnitudes overflow to inf: refused below
        _check_time_unit(path, t)
        _check_plausible(t, v, speed_col, where)
        irregular = _first_irregular_step(t)
    if irregular is not None and resample:
        t, v = _resample(path, t, v)
    elif irregular is not None:
        raise CycleError(
            f"{where(irregular)}: time step {t[irregular] - t[irregular - 1]:g} s differs from "
            f"the first step {t[1] - t[0]:g} s (non-uniform sampling); fix the file or pass "
            f"resample=True (on the command line: --resample) to interpolate linearly onto a 1 s grid"
        )
    return DriveCycle(name, t, v)


def _columns(path: Path, header: list[str]) -> tuple[str, int, int]:
    """The speed column and the indices of ``t_s`` and of the speed in ``header``."""
    if not header:
        raise CycleError(f"{path}: file is empty; expected a header line 't_s,speed_mps'")
    columns = [c.strip().lower() for c in header]
    speed_cols = [c for c in _SPEED_COLUMNS if c in columns]
    missing = [] if "t_s" in columns else ["t_s"]
    if not speed_cols:
        missing.append("speed_mps (or speed_kmh / speed_mph)")
    if missing:
        hint = "; t_s must be in seconds (t_s = t_ms / 1000)" if "t_ms" in columns and "t_s" in missing else ""
        raise CycleError(
            f"{path}: missing column(s) {', '.join(missing)}; found {snippet(header)}. "
            f"Expected a header with t_s and one of speed_mps, speed_kmh, speed_mph{hint}"
        )
    if len(speed_cols) > 1:
        raise CycleError(f"{path}: ambiguous speed columns {speed_cols}; keep exactly one")
    return speed_cols[0], columns.index("t_s"), columns.index(speed_cols[0])


def _values(path: Path, rows, lines, cols) -> tuple[np.ndarray, np.ndarray]:
    """The numbers of the columns ``cols`` (``(name, index)`` pairs) of every row."""
    out = [np.empty(len(rows)) for _ in cols]
    for k, row in enumerate(rows):
        for arr, (col, idx) in zip(out, cols):
            cell = row[idx].strip() if idx < len(row) else ""
            try:
                arr[k] = float(cell)
            except ValueError:
                raise CycleError(f"{path.name} line {lines[k]}: {col} = {snippet(cell)} is not a number") from None
    return out[0], out[1]


def _check_time_unit(path: Path, t: np.ndarray) -> None:
    """Refuse time that looks like milliseconds; warn about a coarse trace."""
    median = float(np.median(np.diff(t)))
    if median >= MAX_MEDIAN_DT_S:
        raise CycleError(
            f"{path}: the median time step is {median:g} s; t_s must be in seconds (drive cycles are sampled "
            f"at 1 Hz or faster) — if the time is in milliseconds, divide it by 1000"
        )
    if median > WARN_MEDIAN_DT_S:
        warnings.warn(
            f"{path.name}: the median time step is {median:g} s, a coarse trace for a drive cycle (usually "
            f"1 s); check that t_s is in seconds — the plan is discretised on the cycle's own samples",
            UserWarning,
            stacklevel=4,
        )


def _check_plausible(t: np.ndarray, v: np.ndarray, speed_col: str, where) -> None:
    """Refuse a peak speed or an acceleration no car reaches (usually km/h read as m/s)."""
    hint = _KMH_HINT if speed_col == "speed_mps" else "check that the column's unit matches its name"
    i_peak = int(np.argmax(v))
    if v[i_peak] > PLAUSIBLE_MAX_SPEED_MPS:
        if speed_col == "speed_mps":
            hint = "this looks like km/h; rename the column to speed_kmh (or speed_mph if it is mph)"
        raise CycleError(
            f"{where(i_peak)}: peak speed {v[i_peak]:.1f} m/s ({v[i_peak] * 3.6:.0f} km/h) from "
            f"column {speed_col} is implausible for a road vehicle; {hint}"
        )
    accel = np.abs(np.diff(v) / np.diff(t))
    i = int(np.argmax(accel))
    if accel[i] > PLAUSIBLE_MAX_ACCEL_MPS2:
        raise CycleError(
            f"{where(i + 1)}: the speed changes by {v[i + 1] - v[i]:+.2f} m/s in {t[i + 1] - t[i]:g} s, "
            f"|dv/dt| = {accel[i]:.1f} m/s², more than the {PLAUSIBLE_MAX_ACCEL_MPS2:g} m/s² a car reaches "
            f"(column {speed_col}, t_s in seconds); {hint}"
        )


def _resample(path: Path, t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, v)`` linearly interpolated onto a 1 s grid from the first time (said as a warning)."""
    n = math.floor(t[-1] - t[0] + 1e-9) + 1
    if n > MAX_CYCLE_ROWS:
        raise CycleError(
            f"{path}: spans {t[-1] - t[0]:g} s, more than the {MAX_CYCLE_ROWS:,} samples of a 1 s grid "
            "a cycle may have; check that t_s is in seconds"
        )
    grid = t[0] + np.arange(n, dtype=float)
    if grid.size < MIN_CSV_SAMPLES:
        raise CycleError(f"{path}: spans only {t[-1] - t[0]:g} s; resampling to 1 s needs >= {MIN_CSV_SAMPLES - 1} s")
    warnings.warn(
        f"{path.name}: resampled {t.size} samples onto a uniform 1 s grid "
        f"({grid.size} samples, t = {grid[0]:g}..{grid[-1]:g} s) by linear interpolation",
        UserWarning,
        stacklevel=4,
    )
    return grid, np.interp(grid, t, v)
