"""Identification from measured logs: CSV files of a real system instead of simulated data.

A log is a CSV file with a header row and one row per sample, e.g. a car's
``t_s,v_mps,soc_pct,f_acc_n,f_brake_n``. :func:`read_log` turns one log into
:class:`~sindyc_ev.simulation.Trajectory` objects of a system, :func:`dataset_from_logs`
makes an :class:`~.data.IdentificationDataset` (train / validation / test) of several logs,
and :func:`identify_logs` fits and validates a surrogate on them in one call
(``sindyc-ev identify --csv FILE ...`` does the same from the command line). Only the
``csv`` module and numpy are used (no pandas).

Columns and units
    The names of a system carry their units (``v_mps``, ``soc_pct``, ``f_acc_n``,
    ``temp_c``, ``p_cool_w``): a base name, ``_``, and a unit suffix of :data:`UNITS`.
    A column is found for each state and input, compared case-insensitively:

    * the exact name (``v_mps``), or
    * a column ``BASE_UNIT`` whose base is the signal's base name or one of its roles
      (the EV's ``v_mps`` has the role ``speed``) and whose unit is another unit of
      the same quantity: ``v_kmh``, ``speed_kmh``, ``speed_mph`` for ``v_mps``;
      ``soc_frac`` for ``soc_pct``; ``temp_k`` for ``temp_c``; ``f_acc_kn``;
    * for a ratio (``*_pct``), the bare base or role name, read as a fraction:
      ``soc`` (0..1) for ``soc_pct`` — the project's convention (an SOC without a
      unit is a fraction).

    Values are converted to the system's unit. Two columns that match the same
    signal are an error (name one with ``columns``), so is a signal with none.
    ``columns={"v_mps": "GPS speed"}`` (``--columns v_mps=GPS speed``) names a
    column explicitly; its unit is read from its own suffix if that is a unit of
    :data:`UNITS`, else from an explicit ``:UNIT`` (``"GPS speed:kmh"``); a time or ratio
    column without one is read in seconds or as a fraction, any other quantity without a
    unit is refused (a km/h speed must not pass as m/s). Time is the column ``t_s``
    or ``time_s`` (or ``t_ms``, ``time_min``, ...), or the one named for ``t_s``.

Derived states
    A state the system declares as kinematics (``system.kinematics``, the EV's
    ``{"s_m": "v_mps"}``: ds/dt = v) that has no column is integrated from its rate
    with the trapezoid rule (:func:`scipy.integrate.cumulative_trapezoid`) on the
    log's own time stamps, starting at 0 in every trajectory (the metadata's
    ``"derived"`` says so). The EV's position is ignorable (no equation depends on
    it), so its origin does not matter.

Checks, made on every file before anything is fitted
    numbers in every used cell (the message names file, column and row), no NaN or
    inf, strictly increasing time, at least :data:`MIN_SAMPLES` samples, a speed
    (the ``speed`` role) not below ``-SPEED_TOLERANCE_MPS``, a fraction within 0..1.

Time and resampling
    Identification pairs samples at one step ``dt_s``. A log whose steps all equal
    ``dt_s`` (default: its median step) within a relative 1e-6 is used as it is
    (time snapped onto the exact grid). Any other log is an error unless
    ``resample=True`` (``--resample``): then it is cut at every gap longer than
    ``max_gap_s`` (default :data:`MAX_GAP_STEPS` × dt: a few missing samples are
    bridged, a pause in logging is not invented) and each piece is resampled onto
    a uniform grid of step ``dt_s`` starting at its first sample: states by linear
    interpolation, inputs by zero-order hold (the value last logged before each grid
    time). The inputs are held because SINDyC's model holds them: the rollout and the
    regression apply row ``k`` of the inputs on ``[t_k, t_k+1)``, so interpolating
    them would create inputs the system never received.

Validation and test data
    ``validation`` / ``test`` files are used when given. Otherwise they are carved
    from the training logs, never as shuffled samples (neighbouring samples are
    nearly equal, so a shuffled split measures interpolation, not prediction):

    * with at least two training trajectories left after carving, whole trajectories:
      the last ``max(1, floor(HOLDOUT_SHARE_LOGS · n))`` trajectories (in the order
      given) are the test set, the ones before them the validation set;
    * otherwise contiguous blocks of every trajectory: the last
      :data:`HOLDOUT_SHARE_BLOCK` of each is the test block, the share before it the
      validation block (with ``test`` given: the last share is validation).

    The dataset's metadata (``validation.json``'s ``"dataset"``) records which.

Examples
--------
>>> import tempfile
>>> from pathlib import Path
>>> from sindyc_ev.systems import make_system
>>> from sindyc_ev.identification.logs import read_log
>>> path = Path(tempfile.mkdtemp()) / "car.csv"
>>> _ = path.write_text("t_s,speed_kmh,soc,f_acc_n,f_brake_n\\n"
...                     + "".join(f"{t},{36 + t},0.8,500,0\\n" for t in range(12)))
>>> [tr] = read_log(path, make_system("general"))
>>> tr.state_names, float(tr["v_mps"][0]), float(tr["soc_pct"][0]), round(float(tr["s_m"][1]), 3)
(('s_m', 'v_mps', 'soc_pct'), 10.0, 80.0, 10.139)
>>> tr.metadata["derived"]
{'s_m': 'integrated from v_mps with the trapezoid rule, starting at 0'}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import cumulative_trapezoid

from sindyc_ev.errors import DataError, UsageError
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.safe_load import read_csv_rows, snippet
from sindyc_ev.simulation import Trajectory

__all__ = [
    "read_log",
    "dataset_from_logs",
    "identify_logs",
    "check_windows",
    "parse_columns",
    "split_unit",
    "convert_units",
    "Unit",
    "UNITS",
    "MIN_SAMPLES",
    "MAX_GAP_STEPS",
    "SPEED_TOLERANCE_MPS",
    "HOLDOUT_SHARE_LOGS",
    "HOLDOUT_SHARE_BLOCK",
    "TIME_NAMES",
]

#: Fewest samples a log (or a piece of one cut at a gap) must have; shorter pieces are dropped.
MIN_SAMPLES = 10
#: Most samples a log may be resampled onto (``--resample``): 10⁷, about 1 GB of float64 for a few
#: columns; a log of seconds resampled at microseconds ran without end.
MAX_RESAMPLED_SAMPLES = 10_000_000
#: Default ``max_gap_s`` in steps: a step longer than 5 dt cuts the log instead of being bridged.
MAX_GAP_STEPS = 5.0
#: A logged speed down to this much below 0 (m/s) is taken as sensor noise at standstill.
SPEED_TOLERANCE_MPS = 0.1
#: Share of whole trajectories carved off per held-out set (validation, test).
HOLDOUT_SHARE_LOGS = 0.25
#: Share of every trajectory carved off per held-out set when there are too few trajectories.
HOLDOUT_SHARE_BLOCK = 0.2
#: Base names of a time column (``t_s``, ``time_s``, ``time_ms``, ...).
TIME_NAMES = ("t", "time")
_UNIFORM_RTOL = 1e-6


@dataclass(frozen=True)
class Unit:
    """A unit of :data:`UNITS`: ``value in the quantity's reference unit = value · factor + offset``."""

    quantity: str
    factor: float
    offset: float = 0.0
    label: str = ""


#: Unit suffixes recognised in column and signal names (lower case), by quantity; the reference
#: units are s, m, m/s, fraction, N, W, J, °C, rad, rad/s, N·m.
UNITS = {
    "s": Unit("time", 1.0, 0.0, "s"),
    "ms": Unit("time", 1e-3, 0.0, "ms"),
    "min": Unit("time", 60.0, 0.0, "min"),
    "h": Unit("time", 3600.0, 0.0, "h"),
    "m": Unit("length", 1.0, 0.0, "m"),
    "km": Unit("length", 1000.0, 0.0, "km"),
    "mi": Unit("length", 1609.344, 0.0, "mi"),
    "ft": Unit("length", 0.3048, 0.0, "ft"),
    "mps": Unit("speed", 1.0, 0.0, "m/s"),
    "kmh": Unit("speed", 1 / 3.6, 0.0, "km/h"),
    "kph": Unit("speed", 1 / 3.6, 0.0, "km/h"),
    "mph": Unit("speed", 0.44704, 0.0, "mph"),
    "mps2": Unit("acceleration", 1.0, 0.0, "m/s²"),
    "pct": Unit("ratio", 0.01, 0.0, "%"),
    "frac": Unit("ratio", 1.0, 0.0, "fraction"),
    "n": Unit("force", 1.0, 0.0, "N"),
    "kn": Unit("force", 1000.0, 0.0, "kN"),
    "w": Unit("power", 1.0, 0.0, "W"),
    "kw": Unit("power", 1000.0, 0.0, "kW"),
    "j": Unit("energy", 1.0, 0.0, "J"),
    "kj": Unit("energy", 1000.0, 0.0, "kJ"),
    "wh": Unit("energy", 3600.0, 0.0, "Wh"),
    "kwh": Unit("energy", 3.6e6, 0.0, "kWh"),
    "c": Unit("temperature", 1.0, 0.0, "°C"),
    "k": Unit("temperature", 1.0, -273.15, "K"),
    "f": Unit("temperature", 5 / 9, -160 / 9, "°F"),
    "rad": Unit("angle", 1.0, 0.0, "rad"),
    "deg": Unit("angle", math.pi / 180, 0.0, "deg"),
    "radps": Unit("angular speed", 1.0, 0.0, "rad/s"),
    "rpm": Unit("angular speed", math.pi / 30, 0.0, "rpm"),
    "degps": Unit("angular speed", math.pi / 180, 0.0, "deg/s"),
    "nm": Unit("torque", 1.0, 0.0, "N·m"),
}


def split_unit(name: str) -> tuple[str, str | None]:
    """``"speed_kmh"`` → ``("speed", "kmh")``; ``(name, None)`` when the name ends in no unit of :data:`UNITS`.

    >>> split_unit("v_mps"), split_unit("f_acc_n"), split_unit("soc"), split_unit("Temp_K")
    (('v', 'mps'), ('f_acc', 'n'), ('soc', None), ('Temp', 'k'))
    """
    base, sep, suffix = name.rpartition("_")
    if sep and base and suffix.lower() in UNITS:
        return base, suffix.lower()
    return name, None


def convert_units(values, from_unit: str, to_unit: str) -> np.ndarray:
    """Convert ``values`` between two units of :data:`UNITS` of the same quantity.

    >>> float(convert_units(36.0, "kmh", "mps")), float(convert_units(0.8, "frac", "pct"))
    (10.0, 80.0)
    """
    a, b = UNITS[from_unit], UNITS[to_unit]
    if a.quantity != b.quantity:
        raise UsageError(f"cannot convert {a.label} ({a.quantity}) to {b.label} ({b.quantity})")
    out = (np.asarray(values, dtype=float) * a.factor + a.offset - b.offset) / b.factor
    return out if from_unit != to_unit else np.asarray(values, dtype=float)


# -- column mapping ------------------------------------------------------------------------
def _targets(system) -> tuple[str, ...]:
    return ("t_s",) + tuple(system.state_names) + tuple(system.input_names)


def _resolve_target(name: str, system) -> str:
    key = name.strip()
    if key.lower() in ("t", "t_s", "time", "time_s"):
        return "t_s"
    if key in system.roles:
        return system.roles[key]
    for layout in (system.states, system.inputs):
        hits = layout.matches(key)
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise UsageError(f"--columns: {key!r} is ambiguous among {hits}; give the full name")
    raise UsageError(
        f"--columns: {system.name} has no state or input {key!r}; its names: {', '.join(_targets(system))}"
    )


def parse_columns(text, system) -> dict[str, str]:
    """``--columns`` (``"v_mps=speed_kmh,t_s=time"``, or a dict) → ``{signal: csv column}``, checked.

    Signal names may be abbreviated to their base (``v`` for ``v_mps``; ``t`` for ``t_s``) or given
    by role (the EV's ``speed`` for ``v_mps``).
    A column may end in ``:UNIT`` (a key of :data:`UNITS`) to give its unit. A signal or a
    column named twice is a :class:`~sindyc_ev.errors.UsageError`.

    >>> from sindyc_ev.systems import make_system
    >>> parse_columns("v=GPS speed:kmh,time=stamp", make_system("general"))
    {'v_mps': 'GPS speed:kmh', 't_s': 'stamp'}
    """
    if not text:
        return {}
    if isinstance(text, dict):
        items = [(str(k), str(v)) for k, v in text.items()]
    else:
        items = []
        for item in str(text).split(","):
            name, sep, column = item.partition("=")
            if not sep or not name.strip() or not column.strip():
                raise UsageError(
                    f"--columns expects SIGNAL=CSV_COLUMN pairs, e.g. v_mps=speed_kmh,t_s=time; got {item!r}"
                )
            items.append((name, column))
    out: dict[str, str] = {}
    used: dict[str, str] = {}
    for name, column in items:
        target, column = _resolve_target(name, system), column.strip()
        if target in out:
            raise UsageError(f"--columns maps {target} twice ({out[target]!r} and {column!r})")
        col = _column_and_unit(column)[0].lower()
        if col in used:
            raise UsageError(
                f"--columns: column {column!r} is mapped twice ({used[col]} and {target}); "
                "a column can feed one signal only"
            )
        out[target], used[col] = column, target
    return out


def _column_and_unit(spec: str) -> tuple[str, str | None]:
    """``"GPS speed:kmh"`` → ``("GPS speed", "kmh")``; a ``:`` not followed by a unit stays in the name."""
    name, sep, unit = spec.rpartition(":")
    if sep and name and unit.strip().lower() in UNITS:
        return name.strip(), unit.strip().lower()
    return spec.strip(), None


def _signal_unit(target: str) -> str | None:
    return "s" if target == "t_s" else split_unit(target)[1]


def _aliases(target: str, system) -> set[str]:
    if target == "t_s":
        return set(TIME_NAMES)
    names = {split_unit(target)[0].lower()}
    names |= {role.lower() for role, sig in system.roles.items() if sig == target}
    return names


@dataclass(frozen=True)
class _Source:
    """Where a signal comes from: a CSV column (its position and unit) and the signal's unit."""

    column: str
    index: int
    unit: str | None
    target_unit: str | None

    def describe(self) -> str:
        if self.unit is None or self.target_unit is None or self.unit == self.target_unit:
            return self.column
        return f"{self.column} ({UNITS[self.unit].label} → {UNITS[self.target_unit].label})"


def _hint(target: str, system) -> str:
    unit = _signal_unit(target)
    if unit is None:
        return target
    q = UNITS[unit].quantity
    units = [k for k, u in UNITS.items() if u.quantity == q]
    bases = sorted(_aliases(target, system))
    text = f"{target} (or {'/'.join(bases)}_UNIT, UNIT one of {', '.join(units)}"
    if q == "ratio":
        text += f"; {'/'.join(bases)} as a fraction"
    if target in system.kinematics:
        text += f"; or integrated from {system.kinematics[target]} once that has a column"
    return text + ")"


class _Header:
    """A file's column names, looked up case-insensitively."""

    def __init__(self, path: Path, names: list[str]):
        self.path, self.names = path, names
        self.lower: dict[str, list[int]] = {}
        for j, name in enumerate(names):
            if name:
                self.lower.setdefault(name.lower(), []).append(j)

    def present(self) -> str:
        """The column names for a message: at most 160 characters (a wrong file is not echoed)."""
        text = ", ".join(h for h in self.names if h)
        return text if len(text) <= 160 else f"{text[:160]}… ({len(self.names)} columns)"

    def source(self, column: str, unit, target_unit) -> _Source:
        hits = self.lower[column.lower()]
        if len(hits) > 1:
            raise DataError(f"{self.path}: the header names column {column!r} {len(hits)} times")
        return _Source(self.names[hits[0]], hits[0], unit, target_unit)


#: Quantities whose column may be mapped without a unit: time (read in s; a log in ms is caught by
#: its step) and ratios (read as a fraction; values outside 0..1 are refused). Every other quantity
#: needs the unit in the column's name or an explicit ``:UNIT``.
_PLAIN_QUANTITIES = frozenset({"time", "ratio"})


def _mapped_source(header: _Header, target: str, spec: str) -> _Source:
    """The source of a signal named in ``columns``: its unit from ``:UNIT``, its suffix or the signal's."""
    column, unit = _column_and_unit(spec)
    if column.lower() not in header.lower:
        raise DataError(
            f"{header.path}: --columns maps {target} to column {column!r}, which is not in the "
            f"file; columns present: {header.present()}"
        )
    tu = _signal_unit(target)
    if tu is None:
        return header.source(column, None, None)
    if unit is None:
        unit = split_unit(column)[1]
    if unit is None:
        q = UNITS[tu].quantity
        if q not in _PLAIN_QUANTITIES:
            others = ", ".join(f":{k}" for k, u in UNITS.items() if u.quantity == q)
            raise UsageError(
                f"--columns maps {target} ({q} in {UNITS[tu].label}) to {column!r}, whose name carries "
                f"no unit; a {q} column may be in any of several units (a km/h speed read as m/s is "
                f"3.6 times too fast), so say which: {target}={column}:{tu} (units: {others})"
            )
        unit = "frac" if q == "ratio" else tu
    if UNITS[unit].quantity != UNITS[tu].quantity:
        raise UsageError(
            f"--columns maps {target} ({UNITS[tu].quantity}) to {column!r}, whose name reads "
            f"as {UNITS[unit].label} ({UNITS[unit].quantity}); append the column's unit, e.g. "
            f"{target}={column}:{tu}"
        )
    return header.source(column, unit, tu)


def _found_source(header: _Header, target: str, system, claimed) -> _Source | None:
    """The one column matching ``target`` by name and unit (module docstring), None if none."""
    tu = _signal_unit(target)
    names = _aliases(target, system)
    cands = []
    for col in header.lower:
        if col in claimed:
            continue
        base, cu = split_unit(col)
        if col == target.lower():
            cands.append((col, tu))
        elif tu is not None and cu is not None and UNITS[cu].quantity == UNITS[tu].quantity and base in names:
            cands.append((col, cu))
        elif tu is not None and UNITS[tu].quantity == "ratio" and col in names:
            cands.append((col, "frac"))
    if len(cands) > 1:
        shown = [header.names[header.lower[c][0]] for c, _ in cands]
        raise DataError(
            f"{header.path}: columns {shown} could all be {target}; choose one with --columns {target}={shown[0]}"
        )
    return header.source(cands[0][0], cands[0][1], tu) if cands else None


def _match_columns(path: Path, names: list[str], system, columns: dict, latent: bool = False) -> tuple[dict, tuple]:
    """``({signal: _Source}, derived states)`` for one file's header (see the module docstring);
    with ``latent``, a state without a column is latent (NaN in the trajectories), not an error."""
    header = _Header(path, names)
    sources = {target: _mapped_source(header, target, spec) for target, spec in columns.items()}
    claimed = {src.column.lower() for src in sources.values()}
    for target in _targets(system):
        if target not in sources:
            src = _found_source(header, target, system, claimed)
            if src is not None:
                sources[target] = src
                claimed.add(src.column.lower())
    derived = _derivable(system, sources)
    missing = [
        t
        for t in _targets(system)
        if t not in sources and t not in derived and not (latent and t in system.state_names)
    ]
    if missing:
        raise DataError(
            f"{path}: no column for {', '.join(_hint(t, system) for t in missing)} of the "
            f"{system.name} system; columns present: {header.present()}; name them with "
            f"--columns SIGNAL=CSV_COLUMN (e.g. {missing[0]}=...)"
        )
    return sources, derived


def _derivable(system, sources) -> tuple[str, ...]:
    """Kinematic states without a column whose rate has one (or is derivable itself), in order."""
    have, out = set(sources), []
    changed = True
    while changed:
        changed = False
        for state, rate in system.kinematics.items():
            if state not in have and rate in have:
                have.add(state)
                out.append(state)
                changed = True
    return tuple(out)


# -- reading and checking ------------------------------------------------------------------
@dataclass
class _Log:
    """One file, read and checked: time, converted signals, where they came from."""

    path: Path
    time_s: np.ndarray
    values: dict
    sources: dict
    derived: tuple
    lines: np.ndarray = field(repr=False)


def _read_rows(path: Path) -> tuple[list[str], list[list[str]], list[int]]:
    """Header, non-blank rows and their line numbers (:func:`sindyc_ev.safe_load.read_csv_rows`:
    missing, folder, unreadable, oversized files and over-long fields are clear errors)."""
    header, rows, lines = read_csv_rows(path, "log file")
    if not header or not any(h.strip() for h in header):
        raise DataError(
            f"{path}: no header row (the first line names the columns, e.g. t_s,v_mps,soc_pct,f_acc_n,f_brake_n)"
        )
    return [h.strip() for h in header], rows, lines


def _numbers(path: Path, rows, lines, src: _Source) -> np.ndarray:
    j, col = src.index, src.column
    cells = []
    for k, row in enumerate(rows):
        if j >= len(row):
            raise DataError(f"{path}, row {k + 1} (line {lines[k]}): {len(row)} cell(s), no value for column {col!r}")
        cells.append(row[j].strip())
    try:
        values = np.asarray(cells, dtype=float)
    except ValueError:
        for k, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                what = "an empty cell" if not cell else f"{snippet(cell)} is not a number"
                raise DataError(f"{path}, column {col!r}, row {k + 1} (line {lines[k]}): {what}") from None
        raise  # pragma: no cover - numpy and float() agree
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        k = int(bad[0])
        raise DataError(
            f"{path}, column {col!r}, row {k + 1} (line {lines[k]}): {snippet(cells[k])} "
            f"({bad.size} non-finite value(s) in the column); drop or fill those rows"
        )
    return values


def _load(path, system, columns: dict, latent: bool = False) -> _Log:
    """Read one log, map and convert its columns, check it (nothing about its sampling yet)."""
    path = Path(path)
    header, rows, lines = _read_rows(path)
    sources, derived = _match_columns(path, header, system, columns, latent)
    if len(rows) < MIN_SAMPLES:
        raise DataError(f"{path}: {len(rows)} sample(s); a log needs at least {MIN_SAMPLES}")
    values = {}
    for target, src in sources.items():
        raw = _numbers(path, rows, lines, src)
        if src.unit is not None and src.target_unit is not None:
            if src.unit == "frac" and UNITS[src.target_unit].quantity == "ratio" and src.target_unit != "frac":
                _check_fraction(path, target, src, raw, lines)
            raw = convert_units(raw, src.unit, src.target_unit)
        values[target] = raw
    t = values.pop("t_s")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(
            f"{path}, column {sources['t_s'].column!r}, row {k + 1} (line {lines[k]}): time "
            f"{t[k]:g} s is not after {t[k - 1]:g} s (row {k}); time must increase strictly — "
            "sort the log and drop repeated rows"
        )
    _check_speed(path, system, values, sources, lines)
    return _Log(path, t, values, sources, derived, np.asarray(lines))


def _check_speed(path, system, values, sources, lines) -> None:
    """A signal with the ``speed`` role must not be negative (beyond sensor noise)."""
    speed = system.roles.get("speed")
    if speed not in values:
        return
    unit = _signal_unit(speed)
    tol = SPEED_TOLERANCE_MPS
    if unit is not None and UNITS[unit].quantity == "speed":
        tol = float(convert_units(tol, "mps", unit))
    low = np.flatnonzero(values[speed] < -tol)
    if low.size:
        k = int(low[0])
        raise DataError(
            f"{path}, column {sources[speed].column!r}, row {k + 1} (line {lines[k]}): speed "
            f"{speed} = {values[speed][k]:g} is negative ({low.size} such row(s)); {system.name}'s "
            f"speed must be >= 0 (down to -{SPEED_TOLERANCE_MPS:g} m/s is taken as sensor noise)"
        )


def _check_fraction(path, target, src, raw, lines) -> None:
    out = np.flatnonzero((raw < -0.05) | (raw > 1.05))
    if out.size:
        k = int(out[0])
        raise DataError(
            f"{path}, column {src.column!r}, row {k + 1} (line {lines[k]}): {raw[k]:g} is not a "
            f"fraction (0..1), which is how a column without a unit is read for {target}; if it "
            f"is in percent, name it {split_unit(target)[0]}_pct or use --columns "
            f"{target}={src.column}:pct"
        )


# -- sampling ------------------------------------------------------------------------------
def _check_step(value, what: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise UsageError(f"{what} must be a number > 0 (seconds), got {value!r}")
    return v


def _irregular(log: _Log, dt: float) -> DataError:
    steps = np.diff(log.time_s)
    k = int(np.flatnonzero(np.abs(steps - dt) > _UNIFORM_RTOL * dt)[0])
    return DataError(
        f"{log.path}: samples are not uniformly spaced at dt = {dt:g} s: the step from row {k + 1} to row "
        f"{k + 2} (line {log.lines[k + 1]}) is {steps[k]:g} s (t = {log.time_s[k]:g} → {log.time_s[k + 1]:g} s; "
        f"steps range {steps.min():g}..{steps.max():g} s); pass --resample (resample=True) to interpolate onto "
        f"a uniform grid (gaps longer than --max-gap, default {MAX_GAP_STEPS:g} × dt, split the log)"
    )


def _segments(log: _Log, system, dt: float, resample: bool, max_gap_s: float | None):
    """``(list of (suffix, Trajectory), info)``: the log cut at gaps, resampled, its kinematics integrated."""
    t, n = log.time_s, log.time_s.size
    steps = np.diff(t)
    if not resample:
        if max_gap_s is not None:
            raise UsageError("--max-gap (max_gap_s) applies with --resample (resample=True) only")
        if np.any(np.abs(steps - dt) > _UNIFORM_RTOL * dt):
            raise _irregular(log, dt)
        pieces, gap = [np.arange(n)], None
    else:
        gap = MAX_GAP_STEPS * dt if max_gap_s is None else max_gap_s
        pieces = np.split(np.arange(n), np.flatnonzero(steps > gap) + 1)
        n_out = sum(int((t[idx[-1]] - t[idx[0]]) / dt) + 1 for idx in pieces if idx.size)
        if n_out > MAX_RESAMPLED_SAMPLES:
            raise UsageError(
                f"{log.path}: resampling {n:,} rows onto a {dt:g}-s grid (--dt) gives {n_out:,} samples, above the "
                f"bound {MAX_RESAMPLED_SAMPLES:,} (memory and time grow with it); choose a larger --dt or cut the log"
            )
    meta_cols = {k: s.describe() for k, s in log.sources.items()}
    out, dropped = [], 0
    for idx in pieces:
        tr = _piece(log, system, idx, dt, resample)
        if tr is None:
            dropped += 1
            continue
        out.append(tr)
    if not out:
        raise DataError(
            f"{log.path}: no piece of at least {MIN_SAMPLES} samples between gaps longer than "
            f"{gap:g} s; raise --max-gap"
        )
    info = {
        "file": str(log.path),
        "samples_in": int(n),
        "samples_out": int(sum(tr.time_s.size for tr in out)),
        "dt_s": dt,
        "resampled": bool(resample),
        "max_gap_s": gap,
        "gaps": len(pieces) - 1,
        "gaps_s": [[float(t[idx[0] - 1]), float(t[idx[0]])] for idx in pieces[1:]],
        "dropped_pieces": dropped,
        "columns": meta_cols,
        "derived": list(log.derived),
    }
    named = []
    for i, tr in enumerate(out):
        meta = dict(tr.metadata, source=str(log.path), columns=meta_cols, piece=i, pieces=len(out))
        if resample:
            meta["resampled"] = {
                "dt_s": dt,
                "max_gap_s": gap,
                "states": "linear interpolation",
                "inputs": "zero-order hold",
            }
        named.append(("" if len(out) == 1 else f"_part{i + 1}", tr.replace(metadata=meta)))
    return named, info


def _piece(log: _Log, system, idx, dt: float, resample: bool):
    t = log.time_s[idx]
    if resample:
        n = int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
        grid = t[0] + dt * np.arange(n)
    else:
        grid = t[0] + dt * np.arange(t.size)
    if grid.size < MIN_SAMPLES:
        return None
    raw = {k: v[idx] for k, v in log.values.items()}
    derived = {}
    for state in log.derived:
        rate = system.kinematics[state]
        raw[state] = cumulative_trapezoid(raw[rate], t, initial=0.0)
        derived[state] = f"integrated from {rate} with the trapezoid rule, starting at 0"
    for state in system.state_names:  # latent: no column (only when the caller allows it)
        raw.setdefault(state, np.full(t.size, np.nan))
    if resample:
        held = np.clip(np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1, 0, t.size - 1)
        x = np.column_stack([np.interp(grid, t, raw[s]) for s in system.state_names])
        u = np.column_stack([raw[i][held] for i in system.input_names])
    else:
        x = np.column_stack([raw[s] for s in system.state_names])
        u = np.column_stack([raw[i] for i in system.input_names])
    rows = [int(idx[0]) + 1, int(idx[-1]) + 1]
    meta = {"rows": rows, "t_range_s": [float(t[0]), float(t[-1])]}
    if derived:
        meta["derived"] = derived
    return Trajectory.of(system, grid, x, u, meta)


def _system(system):
    from sindyc_ev.system import BaseSystem
    from sindyc_ev.systems import make_system

    return system if isinstance(system, BaseSystem) else make_system(system)


def read_log(
    path,
    system,
    columns=None,
    dt_s: float | None = None,
    resample: bool = False,
    max_gap_s: float | None = None,
    latent: bool = False,
) -> list[Trajectory]:
    """Read one CSV log of ``system`` as trajectories (one, or one per piece between gaps).

    Parameters
    ----------
    path : path-like
        A CSV file with a header row (see the module docstring for columns and units).
    system : System or str
        The system the log is of (a registered name, or a System object with its parameters).
    columns : dict or str, optional
        ``{signal: csv column}`` or ``"signal=column,..."`` (see :func:`parse_columns`).
    dt_s : float, optional
        Sample step; default the log's median step.
    resample : bool, default=False
        Resample a non-uniform log onto a uniform grid (states linear, inputs held), cut at gaps.
    max_gap_s : float, optional
        With ``resample``: steps longer than this cut the log; default ``MAX_GAP_STEPS · dt_s``.
    latent : bool, default=False
        A state without a column is latent (unmeasured: NaN in the trajectory, named in the
        metadata's ``latent``) instead of an error.

    Returns
    -------
    list of Trajectory
        Metadata: ``source``, ``columns`` (where each signal came from), ``derived``, ``rows``,
        ``t_range_s``, ``piece``, ``pieces``, ``resampled``, ``latent``.
    """
    system = _system(system)
    log = _load(path, system, parse_columns(columns, system), bool(latent))
    dt = _check_step(dt_s, "dt_s (--dt)") or float(np.median(np.diff(log.time_s)))
    named, _ = _segments(log, system, dt, bool(resample), _check_step(max_gap_s, "max_gap_s (--max-gap)"))
    hidden = latent_of(log, system)
    return [tr.replace(metadata=dict(tr.metadata, latent=hidden)) for _, tr in named]


def latent_of(log: _Log, system) -> list[str]:
    """The states of ``system`` a read log has no column for (and cannot derive)."""
    return [s for s in system.state_names if s not in log.sources and s not in log.derived]


# -- datasets ------------------------------------------------------------------------------
def _as_list(files) -> list:
    if files is None:
        return []
    if isinstance(files, (str, Path)):
        return [files]
    return list(files)


def _common_step(logs, dt_s, resample: bool) -> float:
    if dt_s is not None:
        return dt_s
    if resample:
        return float(np.median(np.concatenate([np.diff(lg.time_s) for lg in logs])))
    medians = [float(np.median(np.diff(lg.time_s))) for lg in logs]
    for lg, m in zip(logs, medians):  # a log with an irregular step is said as such, not as another step
        if np.any(np.abs(np.diff(lg.time_s) - m) > _UNIFORM_RTOL * m):
            raise _irregular(lg, m)
    if any(abs(m - medians[0]) > _UNIFORM_RTOL * medians[0] for m in medians):
        shown = ", ".join(f"{lg.path.name} {m:g} s" for lg, m in zip(logs, medians))
        raise DataError(f"the logs have different sample steps ({shown}); choose one with --dt S and pass --resample")
    return medians[0]


def _unique(name: str, taken: set) -> str:
    out, k = name, 2
    while out in taken:
        out, k = f"{name}_{k}", k + 1
    taken.add(out)
    return out


def _block(tr: Trajectory, a: int, b: int, role: str) -> Trajectory:
    meta = dict(
        tr.metadata, block={"role": role, "samples": [a, b], "t_s": [float(tr.time_s[a]), float(tr.time_s[b - 1])]}
    )
    return tr.replace(time_s=tr.time_s[a:b], states=tr.states[a:b], inputs=tr.inputs[a:b], metadata=meta)


def _holdout(named: list, roles: list[str]) -> tuple[list, dict, dict]:
    """Carve ``roles`` (validation and/or test) from the training trajectories (module docstring)."""
    out: dict[str, list] = {r: [] for r in roles}
    if not roles:
        return named, out, {}
    n, h = len(named), len(roles)
    k = max(1, int(HOLDOUT_SHARE_LOGS * n))
    if n - h * k >= 2:
        train, rest = named[: n - h * k], named[n - h * k :]
        for i, role in enumerate(roles):
            out[role] = rest[i * k : (i + 1) * k]
        last = " then ".join(f"{k} {r}" for r, k in zip(roles, [k] * h))
        how = {
            "method": "whole trajectories",
            "rule": f"of {n} trajectories in the order given, the last {h * k}: {last}",
        }
        return train, out, how
    train = []
    for name, tr in named:
        m = tr.time_s.size
        hold = math.ceil(HOLDOUT_SHARE_BLOCK * m)
        if hold < MIN_SAMPLES or m - h * hold < MIN_SAMPLES:
            train.append((name, tr))
            continue
        cut = m - h * hold
        train.append((name, _block(tr, 0, cut, "train")))
        for i, role in enumerate(roles):
            a, b = cut + i * hold, cut + (i + 1) * hold
            out[role].append((f"{name}_{role}", _block(tr, a, b, role)))
    if not all(out.values()):
        raise DataError(
            f"too little data to hold out {' and '.join(roles)} samples (each log needs "
            f"{math.ceil(MIN_SAMPLES * (h + 1) / HOLDOUT_SHARE_BLOCK)} or more); give "
            + " and ".join(f"--{r} FILE" for r in roles)
        )
    how = {
        "method": "contiguous blocks",
        "rule": f"the last {HOLDOUT_SHARE_BLOCK:.0%} of each trajectory for each held-out set in turn "
        f"({', then '.join(roles)}); samples are never shuffled",
    }
    return train, out, how


def dataset_from_logs(
    train,
    system,
    validation=None,
    test=None,
    *,
    columns=None,
    dt_s: float | None = None,
    resample: bool = False,
    max_gap_s: float | None = None,
    latent: bool = False,
) -> IdentificationDataset:
    """Train / validation / test data from CSV logs; every file is read and checked before returning.

    Parameters
    ----------
    train : path-like or list of path-like
        Training logs.
    system : System or str
        The system the logs are of, with its parameters (the Jacobian baseline and the
        controllers use them).
    validation, test : path-like or list of path-like, optional
        Held-out logs; default: carved from ``train`` (see the module docstring).
    columns, resample, max_gap_s, latent
        As :func:`read_log`, for every file (``metadata["latent"]``: the states no log has).
    dt_s : float, optional
        Common sample step; default the logs' step (their median step with ``resample``).

    Returns
    -------
    IdentificationDataset
        ``metadata``: ``source`` ("logs"), ``files`` by role, ``dt_s``, ``sampling`` (per file:
        samples in and out, gaps, columns used, derived states), ``split``, ``notes`` (what was
        done, one line each) and ``warnings``.
    """
    system = _system(system)
    columns = parse_columns(columns, system)
    files = {"train": _as_list(train), "validation": _as_list(validation), "test": _as_list(test)}
    if not files["train"]:
        raise UsageError("no training log given (--csv FILE ...)")
    dt = _check_step(dt_s, "dt_s (--dt)")
    gap = _check_step(max_gap_s, "max_gap_s (--max-gap)")
    logs = {role: [_load(p, system, columns, bool(latent)) for p in paths] for role, paths in files.items()}
    dt = _common_step([lg for lgs in logs.values() for lg in lgs], dt, bool(resample))
    taken: set = set()
    sets: dict[str, list] = {}
    sampling: list = []
    for role, lgs in logs.items():
        sets[role] = []
        for lg in lgs:
            named, info = _segments(lg, system, dt, bool(resample), gap)
            stem = _unique(lg.path.stem, taken)
            sets[role] += [(stem + suffix, tr) for suffix, tr in named]
            sampling.append(dict(info, role=role))
    carve = [r for r in ("validation", "test") if not sets[r]]
    train_set, carved, split = _holdout(sets["train"], carve)
    for role in carve:
        sets[role] = carved[role]
    pdict = system.params_dict()
    for role in ("validation", "test"):
        sets[role] = [(n, tr.replace(metadata=dict(tr.metadata, params=pdict))) for n, tr in sets[role]]
    train_set = [(n, tr.replace(metadata=dict(tr.metadata, params=pdict))) for n, tr in train_set]
    split = dict(split, given=[r for r in ("validation", "test") if r not in carve], carved=carve)
    notes = _notes(sampling, system, resample, dt, split)
    warning = system.params_warning()
    meta = {
        "source": "logs",
        "model": system.name,
        "files": {r: [str(p) for p in ps] for r, ps in files.items()},
        "dt_s": dt,
        "resample": bool(resample),
        "sampling": sampling,
        "split": split,
        "latent": sorted(
            {s for lgs in logs.values() for lg in lgs for s in latent_of(lg, system)},
            key=list(system.state_names).index,
        ),
        "trajectories": {
            "train": [n for n, _ in train_set],
            **{r: [n for n, _ in sets[r]] for r in ("validation", "test")},
        },
        "notes": notes,
        "warnings": [warning] if warning else [],
    }
    return IdentificationDataset(
        system.name, system.params, dt, train_set, sets["validation"], sets["test"], meta, system
    )


def _notes(sampling, system, resample: bool, dt: float, split: dict) -> list[str]:
    notes = []
    if resample:
        n_in = sum(s["samples_in"] for s in sampling)
        n_out = sum(s["samples_out"] for s in sampling)
        gaps = sum(s["gaps"] for s in sampling)
        dropped = sum(s["dropped_pieces"] for s in sampling)
        line = (
            f"resampled {n_in} samples onto dt = {dt:g} s ({n_out} samples, states linear, inputs held); "
            f"split at {gaps} gap(s) longer than {sampling[0]['max_gap_s']:g} s"
        )
        notes.append(line + (f"; dropped {dropped} piece(s) shorter than {MIN_SAMPLES} samples" if dropped else ""))
    conv = sorted({f"{k} ← {v}" for s in sampling for k, v in s["columns"].items() if "→" in v})
    if conv:
        notes.append("units converted: " + ", ".join(conv))
    derived = sorted({d for s in sampling for d in s["derived"]})
    for state in derived:
        notes.append(
            f"{state} not in the logs: integrated from {system.kinematics[state]} with the trapezoid "
            "rule, starting at 0 in each trajectory"
        )
    if split.get("carved"):
        notes.append(
            f"{' and '.join(split['carved'])} data carved from the training logs as {split['method']}: "
            f"{split['rule']}" + ("; no held-out test log given" if "test" in split["carved"] else "")
        )
    return notes


def check_windows(dataset: IdentificationDataset, window_s: float) -> None:
    """Raise :class:`~sindyc_ev.errors.DataError` unless every validation and test trajectory holds one
    rollout window of ``window_s`` (checked before fitting, which needs them)."""
    steps = int(round(float(window_s) / dataset.dt_s))
    for role in ("validation", "test"):
        if not getattr(dataset, role):
            raise DataError(f"no {role} data; give --{role} FILE")
        for name, tr in getattr(dataset, role):
            if tr.time_s.size <= steps:
                raise DataError(
                    f"{role} trajectory {name!r} ({tr.metadata.get('source', 'log')}) has "
                    f"{tr.time_s.size} samples, fewer than one {window_s:g}-s rollout window "
                    f"({steps + 1} samples); use longer logs or a shorter --window"
                )


def identify_logs(
    train,
    system,
    *,
    validation=None,
    test=None,
    columns=None,
    dt_s: float | None = None,
    resample: bool = False,
    max_gap_s: float | None = None,
    library: str = "poly2",
    kind: str = "continuous",
    inputs_linear: bool = False,
    window_s: float = 20.0,
    **estimator_kw,
):
    """Fit and validate a SINDyC surrogate on CSV logs in one call.

    :func:`dataset_from_logs` then :func:`~.pipeline.identify`; the parameters are theirs
    (``estimator_kw`` go to :class:`~.estimator.SINDyCEstimator`, e.g. ``thresholds``).

    Returns
    -------
    estimator : SINDyCEstimator
        ``estimator.surrogate_`` is the fitted model.
    report : dict
        As :func:`~.pipeline.identify`; ``report["dataset"]`` is the dataset's metadata
        (sampling, split, notes, warnings).
    """
    from sindyc_ev.identification.pipeline import identify

    ds = dataset_from_logs(
        train, system, validation, test, columns=columns, dt_s=dt_s, resample=resample, max_gap_s=max_gap_s
    )
    check_windows(ds, window_s)
    return identify(ds, library=library, kind=kind, inputs_linear=inputs_linear, window_s=window_s, **estimator_kw)
