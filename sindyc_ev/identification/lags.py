"""Delay coordinates with known shifts: a discrete-time NARX-style SINDyC (``identify --lags``).

With ``lags = {signal: n}`` (every state and input of a system, ``n >= 1`` samples) the model is a
discrete surrogate on the augmented state

    z[k] = (y[k], y[k-1], ..., y[k-NA+1], u[k-1], ..., u[k-NB+1])

(per signal its own count), and only the measured states' rows ``y[k+1] = f(z[k], u[k])`` are
learned (pysindy's discrete-time fit of :class:`~.estimator.SINDyCEstimator`, ``kind="discrete"``).
The rows of the lag states are the known shifts ``y_lag1[k+1] = y[k]``, ``y_lagj[k+1] =
y_lag(j-1)[k]``, ``u_lag1[k+1] = u[k]``: fixed identities of the surrogate
(:attr:`~.surrogate.Surrogate.shifts`), exact in its numpy and CasADi maps, in the exported file
and in the equations, never fitted (pysindy regresses one target per library state; the targets of
the lag states are discarded). A lag state is named after its signal, ``h2_v_lag1`` and
``u_v_lag1``, with the signal's unit.

A record of ``n`` samples gives ``n - (m - 1)`` augmented samples, ``m = max lag``: the first ``m``
samples are the **initialisation window** of the free run (``evaluate --init-window`` must be at
least ``m``). The log's step must be uniform.

Examples
--------
>>> from sindyc_ev import System
>>> tanks = System("tanks", states=[("h2_v", "V")], inputs=[("u_v", "V")], rhs=None)
>>> lags = parse_lags("y=3,u=2", tanks)
>>> lags
{'h2_v': 3, 'u_v': 2}
>>> lagged_system(tanks, lags).state_names
('h2_v', 'h2_v_lag1', 'h2_v_lag2', 'u_v_lag1')
>>> shift_map(tanks, lags)
{'h2_v_lag1': 'h2_v', 'h2_v_lag2': 'h2_v_lag1', 'u_v_lag1': 'u_v'}
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.errors import DataError, UsageError

__all__ = [
    "parse_lags",
    "lag_name",
    "shift_map",
    "lagged_system",
    "lag_trajectory",
    "lagged_dataset",
    "lag_info",
    "lags_of",
    "base_system",
    "lagged_free_run",
    "MAX_LAG",
]

#: Largest lag accepted (samples): a guard against a typo that would build a huge state.
MAX_LAG = 1000


def parse_lags(text, system, flag: str = "--lags") -> dict[str, int]:
    """``"y=NA,u=NB"`` (or signal names, ``"h2_v=3,u_v=2"``, or a dict) as ``{signal: n}`` for every
    state and input of ``system``.

    ``y`` is every state, ``u`` every input; a named signal overrides its group; a signal not given
    gets 1 (its current value only, no lag state). Bad input raises :class:`UsageError` naming
    ``flag``.
    """
    states, inputs = list(system.state_names), list(system.input_names)
    known = ", ".join(["y", "u", *states, *inputs])
    if isinstance(text, dict):
        items = [(str(k), v) for k, v in text.items()]
    else:
        parts = [p.strip() for p in str(text or "").split(",") if p.strip()]
        if not parts:
            raise UsageError(f"{flag} needs entries such as y=3,u=2 (names: {known})")
        items = []
        for part in parts:
            name, sep, value = part.partition("=")
            if not sep:
                raise UsageError(f"{flag}: {part!r} is not NAME=N (e.g. y=3,u=2; names: {known})")
            items.append((name.strip(), value.strip()))
    seen: set[str] = set()
    groups: dict[str, int] = {}
    named: dict[str, int] = {}
    for name, value in items:
        if name in seen:
            raise UsageError(f"{flag}: {name!r} is given twice")
        seen.add(name)
        if name not in ("y", "u") and name not in states and name not in inputs:
            raise UsageError(f"{flag}: {name!r} is neither y, u, a state nor an input of {system.name} ({known})")
        try:
            n = int(value) if not isinstance(value, (bool, float)) else None
        except (TypeError, ValueError):
            n = None
        if n is None or str(value).strip() not in (str(n), f"+{n}") or not 1 <= n <= MAX_LAG:
            raise UsageError(
                f"{flag}: {name}={value} must be an integer from 1 to {MAX_LAG} (the samples of {name} "
                "that enter the model: 1 is the current value only)"
            )
        (groups if name in ("y", "u") else named)[name] = n
    out = {s: named.get(s, groups.get("y", 1)) for s in states}
    out.update({s: named.get(s, groups.get("u", 1)) for s in inputs})
    if max(out.values()) < 2:
        raise UsageError(f"{flag} {text}: every lag is 1, so the model has no delay coordinates; give a lag >= 2")
    return out


def lag_name(signal: str, j: int) -> str:
    """The state holding ``signal[k - j]``: ``"h2_v_lag1"``."""
    return f"{signal}_lag{j}"


def _lag_states(system, lags) -> list[tuple[str, str, str]]:
    """``[(lag state, unit, source)]`` in the augmented state's order after the system's states."""
    out = []
    units = dict(zip(system.state_names, system.state_units)) | dict(zip(system.input_names, system.input_units))
    for s in system.state_names:
        out += [(lag_name(s, j), units[s], s if j == 1 else lag_name(s, j - 1)) for j in range(1, lags[s])]
    for s in system.input_names:
        out += [(lag_name(s, j), units[s], s if j == 1 else lag_name(s, j - 1)) for j in range(1, lags[s])]
    return out


def shift_map(system, lags) -> dict[str, str]:
    """``{lag state: source}``: ``state[k+1] = source[k]`` (the surrogate's known shifts)."""
    return {name: src for name, _, src in _lag_states(system, lags)}


def lagged_system(system, lags):
    """The data-only system of the augmented state (the system's states, then their lags, then the
    inputs' lags), with the system's inputs, units and bounds; a lag state has its signal's bounds.

    The system's equations and kinematics are not used: the model is learned from data on the delay
    coordinates (its declared product features stay available to the ``physics`` libraries).
    """
    from sindyc_ev.system import FitHints, System

    extra = _lag_states(system, lags)
    root: dict[str, str] = {}
    for name, _, src in extra:  # the signal each lag state delays
        root[name] = root.get(src, src)

    def with_lags(bounds):
        bounds = dict(bounds or {})
        return bounds | {n: bounds[root[n]] for n in root if root[n] in bounds}

    hints = getattr(system, "fit_hints", None) or FitHints()
    return System(
        f"{system.name}_lags",
        states=list(zip(system.state_names, system.state_units)) + [(n, u) for n, u, _ in extra],
        inputs=list(zip(system.input_names, system.input_units)),
        rhs=None,
        input_bounds=dict(system.input_bounds or {}),
        state_bounds=with_lags(_finite(system.state_bounds)),
        enforced_bounds=with_lags(_finite(system.enforced_bounds)),
        fit_hints=FitHints(product_features=tuple(hints.product_features)),
        description=f"{system.name} in delay coordinates {lags} (known shifts; sindyc_ev.identification.lags)",
    )


def _finite(bounds) -> dict:
    """Bounds with at least one finite side (an unbounded entry adds nothing)."""
    return {k: v for k, v in dict(bounds or {}).items() if any(b is not None and np.isfinite(b) for b in v)}


def lag_trajectory(traj, system, lags, dt_s: float, label: str = "record"):
    """The augmented trajectory of ``traj`` (a trajectory of ``system``), starting at sample
    ``max lag - 1``: row ``i`` is ``z[i + m - 1]``, the inputs ``u[i + m - 1]``."""
    from sindyc_ev.simulation import Trajectory

    m = max(lags.values())
    t = np.asarray(traj.time_s, dtype=float)
    x = np.asarray(traj.states, dtype=float)
    u = np.asarray(traj.inputs, dtype=float)
    if t.size < m + 2:
        raise DataError(
            f"{label}: {t.size} samples are too few for lags of up to {m} samples (the first {m} are the "
            "initialisation window); use a longer record or smaller --lags"
        )
    if not np.allclose(np.diff(t), dt_s, rtol=1e-6, atol=1e-9 * dt_s):
        raise DataError(f"{label}: delay coordinates need a uniform step of {dt_s:g} s; resample the log (--resample)")
    hidden = [s for j, s in enumerate(system.state_names) if np.all(np.isnan(x[:, j]))]
    if hidden:
        raise UsageError(
            f"--lags: {', '.join(hidden)} has no log column (latent); delay coordinates need every state "
            "measured (latent states: --fit simulation without --lags)"
        )
    cols = [x[:, j] for j in range(x.shape[1])]
    cols += [
        np.concatenate([np.full(j, np.nan), x[:-j, i]])
        for i, s in enumerate(system.state_names)
        for j in range(1, lags[s])
    ]
    cols += [
        np.concatenate([np.full(j, np.nan), u[:-j, i]])
        for i, s in enumerate(system.input_names)
        for j in range(1, lags[s])
    ]
    z = np.column_stack(cols)[m - 1 :]
    aug = lagged_system(system, lags)
    meta = dict(traj.metadata, lags=dict(lags), lag_offset=m - 1)
    return Trajectory.of(aug, t[m - 1 :], z, u[m - 1 :], metadata=meta)


def lagged_dataset(ds, lags):
    """An :class:`~.datasets.IdentificationDataset` in delay coordinates (every record augmented)."""
    from dataclasses import replace

    aug = lagged_system(ds.system, lags)

    def conv(items):
        return [(n, lag_trajectory(tr, ds.system, lags, ds.dt_s, n)) for n, tr in items]

    meta = dict(ds.metadata, lags=dict(lags), lag_system=ds.system.name)
    return replace(
        ds,
        model_name=aug.name,
        train=conv(ds.train),
        validation=conv(ds.validation),
        test=conv(ds.test),
        metadata=meta,
        system=aug,
    )


def lag_info(system, lags) -> dict:
    """What a lagged surrogate stores in ``info["lags"]``: the counts, the initialisation window and
    the system whose logs it reads (names and units only)."""
    return {
        "lags": dict(lags),
        "n_init": int(max(lags.values())),
        "system": {
            "name": system.name,
            "states": [[n, u] for n, u in zip(system.state_names, system.state_units)],
            "inputs": [[n, u] for n, u in zip(system.input_names, system.input_units)],
        },
        "form": "z[k] = (y[k], ..., y[k-NA+1], u[k-1], ..., u[k-NB+1]); learned y[k+1] = f(z[k], u[k]); "
        "lag states shifted exactly",
    }


def lags_of(sur) -> dict | None:
    """A surrogate's ``info["lags"]`` (None for a surrogate not in delay coordinates)."""
    info = getattr(sur, "info", {}).get("lags")
    return info if isinstance(info, dict) and getattr(sur, "shifts", None) else None


def base_system(sur):
    """The data-only system a lagged surrogate's logs are of (names, units, bounds), to read them."""
    from sindyc_ev.errors import IdentificationError
    from sindyc_ev.system import System

    info = lags_of(sur)
    if info is None:
        raise IdentificationError(f"{sur.name} is not a surrogate in delay coordinates")
    base = info["system"]
    names = [str(n) for n, _ in base["states"]] + [str(n) for n, _ in base["inputs"]]
    bounds = {k: v for k, v in sur.enforced_bounds.items() if k in names}
    return System(
        str(base["name"]),
        states=[(str(n), str(u)) for n, u in base["states"]],
        inputs=[(str(n), str(u)) for n, u in base["inputs"]],
        rhs=None,
        enforced_bounds=bounds or None,
    )


def lagged_free_run(sur, traj, *, n_init: int) -> np.ndarray:
    """The free run of a lagged surrogate on ``traj`` (a record of :func:`base_system`), on the record's
    samples: shape ``(n_samples, n_states of the surrogate)``.

    The simulation starts at sample ``n_init - 1`` from the delay coordinates of the samples before
    it (all inside the initialisation window of ``n_init >= max lag`` samples); rows before it hold
    the measured states (lag columns NaN where undefined). Non-finite rows after a divergence.
    """
    from sindyc_ev.errors import IdentificationError
    from sindyc_ev.identification.evaluation import free_run

    info = lags_of(sur)
    if info is None:
        raise IdentificationError(f"{sur.name} is not a surrogate in delay coordinates")
    lags = {str(k): int(v) for k, v in info["lags"].items()}
    m = max(lags.values())
    if n_init < m:
        raise UsageError(
            f"--init-window {n_init} is shorter than the surrogate's largest lag, {m} samples: its first "
            f"state needs the {m} samples before the free run; give --init-window {m} or more"
        )
    system = base_system(sur)
    aug = lag_trajectory(traj, system, lags, sur.dt_s)
    x_aug = free_run(sur, aug, n_init=n_init - (m - 1))
    out = np.full((traj.time_s.size, sur.n_states), np.nan)
    out[m - 1 :] = x_aug
    idx = [sur.state_names.index(s) for s in system.state_names]
    out[: m - 1, idx] = np.asarray(traj.states, dtype=float)[: m - 1]
    return out
