"""From trajectories to regression data: checks, sample pairing with held inputs, scaling.

The pieces of :meth:`SINDyCEstimator.fit <sindyc_ev.identification.estimator.SINDyCEstimator.fit>`
before any regression, each testable on its own:

* :func:`as_trajectories` — Trajectory objects, or arrays with names as pysindy takes them
  (``x``, ``u``, ``t``; lists for several trajectories);
* :func:`check_trajectory` — finite, long enough, uniformly sampled, the right columns;
* :func:`pair_samples` — continuous kind: the target ``(x[k+1] − x[k]) / dt`` with the
  midpoint state ``(x[k] + x[k+1]) / 2`` and the input ``u[k]`` held over the interval
  (second-order accurate, never straddling an input step — pysindy's centred difference
  smears across steps); discrete kind: the increment ``x[k+1] − x[k]`` with ``x[k], u[k]``;
  pairs inside the system's :class:`~sindyc_ev.system.Exclusion` region are masked out of
  the equations it names;
* noise-robust alternatives (:data:`DERIVATIVES`, chosen per fit): ``"weak"`` keeps the
  midpoint pairs and lets the estimator sum them over windows (the integral form
  ``x(t+T) − x(t) = ∫ f dt`` with the held inputs, :func:`block_means`), which averages the
  measurement noise of the targets down by the window length while staying exact for the
  midpoint discretisation; ``"smoothed"``, ``"savgol"``, ``"kalman"`` estimate the rate at each
  sample with pysindy's ``SmoothedFiniteDifference`` or ``SINDyDerivative`` (the ``derivative``
  package) and pair it with ``x[k], u[k]`` (they smooth across input steps, which biases fast
  states: kept for comparison);
* :func:`check_excitation` and :func:`scaling`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import IdentificationError
from sindyc_ev.simulation import Trajectory

__all__ = [
    "as_trajectories",
    "check_trajectory",
    "PairedData",
    "pair_samples",
    "check_excitation",
    "scaling",
    "INPUT_HINT",
    "DERIVATIVES",
    "block_means",
    "differentiation_method",
]

#: How the regression targets are formed (``SINDyCEstimator(derivative=...)``).
DERIVATIVES = ("midpoint", "weak", "smoothed", "savgol", "kalman")


def differentiation_method(name: str, dt_s: float):
    """The pysindy differentiation object of a sample-wise ``derivative`` (``smoothed``, ``savgol``,
    ``kalman``), with windows of about 5 s either side and a mild Kalman smoothing."""
    import pysindy as ps

    half = max(2, int(round(5.0 / dt_s)))
    if name == "smoothed":
        return ps.SmoothedFiniteDifference(smoother_kws={"window_length": 2 * half + 1, "polyorder": 3})
    if name == "savgol":
        return ps.SINDyDerivative(kind="savitzky_golay", left=half * dt_s, right=half * dt_s, order=3)
    if name == "kalman":
        return ps.SINDyDerivative(kind="kalman", alpha=0.05)
    raise IdentificationError(f"derivative {name!r} has no differentiation method; choose one of {DERIVATIVES}")


def block_means(theta: np.ndarray, y: np.ndarray, keep: np.ndarray, length: int):
    """Means of ``theta`` and ``y`` rows over consecutive blocks of ``length`` kept pairs.

    Blocks never straddle a left-out pair (a run of ``keep``); the shorter last block of each run
    is kept. With the midpoint pairs, the mean rate over a block is exactly
    ``(x[k+L] − x[k]) / (L·dt)`` and the mean library row is the midpoint quadrature of
    ``(1/T)∫Θ(x, u) dt`` with the held inputs: the weak (integral) form of the equations.
    ``length = 1`` returns the kept rows unchanged.
    """
    idx = np.flatnonzero(keep)
    if length <= 1 or idx.size == 0:
        return theta[idx], y[idx]
    # split the kept indices into runs of consecutive pairs, then each run into blocks
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    labels = np.zeros(idx.size, dtype=int)
    start = 0
    block = 0
    for stop in breaks.tolist() + [idx.size]:
        n = stop - start
        labels[start:stop] = block + np.arange(n) // length
        block += -(-n // length)
        start = stop
    counts = np.bincount(labels)
    t_sum = np.zeros((block, theta.shape[1]))
    y_sum = np.zeros((block, y.shape[1]))
    np.add.at(t_sum, labels, theta[idx])
    np.add.at(y_sum, labels, y[idx])
    return t_sum / counts[:, None], y_sum / counts[:, None]


INPUT_HINT = (
    "excite it with a multi-level signal, e.g. sindyc_ev.signals.am_prbs or "
    "multisine (`sindyc-ev identify-data --signal am-prbs`)"
)


def _listify(a):
    if a is None:
        return None
    if isinstance(a, (list, tuple)):
        return list(a)
    return [a]


def as_trajectories(x, u=None, t=None, *, feature_names=None, system=None, label: str = "training"):
    """Trajectory objects from ``x`` (Trajectory / list of them) or arrays.

    Parameters
    ----------
    x : Trajectory, list of Trajectory, array (n_samples, n_states) or list of arrays
    u : array (n_samples, n_inputs) or list of arrays, optional
        Inputs (zero-order hold: row k applies on [t_k, t_{k+1})); required with arrays.
    t : float, array (n_samples,) or list of arrays, optional
        Sample time or times (default 1.0).
    feature_names : list of str, optional
        State names then input names (as pysindy's ``feature_names``); default the
        system's names, or ``x0, x1, …, u0, …``.
    system : BaseSystem, optional
        Names the columns.
    """
    if isinstance(x, Trajectory):
        return [x]
    if isinstance(x, (list, tuple)) and x and all(isinstance(tr, Trajectory) for tr in x):
        if u is not None:
            raise IdentificationError(f"{label}: give inputs inside the Trajectory objects, not as u=")
        return list(x)
    xs = _listify(x)
    if not xs:
        raise IdentificationError(f"{label}: give a Trajectory, a list of them, or arrays x, u")
    us = _listify(u)
    if us is None:
        raise IdentificationError(f"{label}: SINDyC needs the inputs; pass u= (n_samples, n_inputs)")
    if len(us) != len(xs):
        raise IdentificationError(f"{label}: {len(xs)} state arrays but {len(us)} input arrays")
    xs = [np.atleast_2d(np.asarray(a, dtype=float)) for a in xs]
    us = [np.asarray(a, dtype=float).reshape(len(a), -1) for a in us]
    nx, nu = xs[0].shape[1], us[0].shape[1]
    if system is not None:
        s_names, i_names = tuple(system.state_names), tuple(system.input_names)
    elif feature_names is not None:
        names = list(feature_names)
        if len(names) != nx + nu:
            raise IdentificationError(f"{label}: feature_names has {len(names)} names for {nx} states and {nu} inputs")
        s_names, i_names = tuple(names[:nx]), tuple(names[nx:])
    else:
        s_names = tuple(f"x{i}" for i in range(nx))
        i_names = tuple(f"u{j}" for j in range(nu))
    ts = t if isinstance(t, (list, tuple)) else [t] * len(xs)
    out = []
    for k, (xa, ua, ta) in enumerate(zip(xs, us, ts)):
        if xa.shape[1] != len(s_names) or ua.shape[1] != len(i_names) or ua.shape[0] != xa.shape[0]:
            raise IdentificationError(
                f"{label} trajectory {k}: x must be (n, {len(s_names)}) {s_names} and u (n, "
                f"{len(i_names)}) {i_names}; got {xa.shape} and {ua.shape}"
            )
        if ta is None or np.isscalar(ta):
            dt = 1.0 if ta is None else float(ta)  # type: ignore[arg-type]  # a number: np.isscalar admits str too
            time = np.arange(xa.shape[0]) * dt
        else:
            time = np.asarray(ta, dtype=float)
            if time.shape != (xa.shape[0],):
                raise IdentificationError(
                    f"{label} trajectory {k}: t must have {xa.shape[0]} times, got shape {time.shape}"
                )
        name = system.name if system is not None else "data"
        out.append(Trajectory(name, s_names, i_names, time, xa, ua, {}, tuple(getattr(system, "column_order", ()))))
    return out


def check_trajectory(tr: Trajectory, label: str, state_names, input_names, dt_s: float) -> None:
    """Raise :class:`IdentificationError` unless ``tr`` can be used as regression data."""
    missing = [n for n in state_names if n not in tr.state_names]
    if missing:
        raise IdentificationError(f"{label}: missing state column(s) {missing}")
    if tuple(tr.input_names) != tuple(input_names):
        raise IdentificationError(f"{label}: inputs {tr.input_names} differ from {tuple(input_names)}")
    for what, arr in (("states", tr.states), ("inputs", tr.inputs), ("time_s", tr.time_s)):
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise IdentificationError(
                f"{label}: {what} contain NaN or inf (first at sample {row}); drop or "
                "interpolate the bad samples, or split the trajectory there"
            )
    if tr.time_s.size < 3:
        raise IdentificationError(f"{label}: needs at least 3 samples, got {tr.time_s.size}")
    dts = np.diff(tr.time_s)
    if not np.allclose(dts, dt_s, rtol=1e-9, atol=1e-9):
        raise IdentificationError(
            f"{label}: samples must be uniformly spaced at dt_s = {dt_s} s (got steps "
            f"{dts.min():g}..{dts.max():g} s); resample the data or set dt_s"
        )


@dataclass
class PairedData:
    """Regression pairs of several trajectories (one list entry per trajectory).

    Attributes
    ----------
    x : list of ndarray (n_pairs, n_library_states)
        Paired library states (midpoints, or the interval's first sample).
    u : list of ndarray (n_pairs, n_inputs)
        Held inputs.
    y : list of ndarray (n_pairs, n_library_states)
        Targets (rate or increment) of every library state.
    keep : list of ndarray of bool (n_pairs,)
        False where the exclusion region leaves the pair out.
    groups : list of (rows, masks)
        Equations (library-state rows) and the per-trajectory masks their regression uses.
    """

    x: list
    u: list
    y: list
    keep: list
    groups: list

    @property
    def n_pairs(self) -> int:
        return int(sum(k.size for k in self.keep))

    @property
    def n_kept(self) -> int:
        return int(sum(int(k.sum()) for k in self.keep))

    def stacked(self, masks=None):
        """``(x, u, y)`` of the pairs selected by ``masks`` (default: ``keep``), concatenated."""
        masks = self.keep if masks is None else masks
        sel = [(x[m], u[m], y[m]) for x, u, y, m in zip(self.x, self.u, self.y, masks)]
        return tuple(np.concatenate([s[i] for s in sel]) for i in range(3))


def pair_samples(
    trajectories,
    state_names,
    library_states,
    kind: str,
    dt_s: float,
    exclusion=None,
    excluded_rows=(),
    derivative: str = "midpoint",
) -> PairedData:
    """Pair samples with their held inputs (see the module docstring).

    Parameters
    ----------
    trajectories : list of Trajectory
    state_names : sequence of str
        All states of the system (the columns read from each trajectory).
    library_states : sequence of str
        States paired (and regressed): the library's states.
    kind : {"continuous", "discrete"}
    dt_s : float
    exclusion : Exclusion, optional
    excluded_rows : sequence of int
        Rows of ``library_states`` whose regression leaves the excluded pairs out.
    derivative : str, default="midpoint"
        One of :data:`DERIVATIVES` (``"weak"`` pairs like ``"midpoint"``; the blocks are formed
        after the library, by the estimator).
    """
    sample_wise = derivative not in ("midpoint", "weak")
    if sample_wise and kind != "continuous":
        raise IdentificationError(f"derivative={derivative!r} estimates rates: it needs kind='continuous'")
    method = differentiation_method(derivative, dt_s) if sample_wise else None
    xa, ua, ya, keeps = [], [], [], []
    for tr in trajectories:
        idx = [tr.state_names.index(n) for n in library_states]
        x = tr.states[:, idx]
        keep = np.ones(x.shape[0] - 1, dtype=bool)
        if exclusion is not None and exclusion.below > 0:
            e = tr.states[:, tr.state_names.index(exclusion.state)]
            keep = np.minimum(e[:-1], e[1:]) >= exclusion.below
        if method is not None:
            rates = np.asarray(method(x, t=dt_s), dtype=float)
            xa.append(x[:-1])
            ya.append(rates[:-1])
            if exclusion is not None and exclusion.below > 0:
                keep = e[:-1] >= exclusion.below
        elif kind == "continuous":
            xa.append(0.5 * (x[:-1] + x[1:]))
            ya.append((x[1:] - x[:-1]) / dt_s)
        else:
            xa.append(x[:-1])
            ya.append(x[1:] - x[:-1])
        ua.append(tr.inputs[:-1])
        keeps.append(keep)
    n_rows = len(library_states)
    excl = list(excluded_rows)
    other = [i for i in range(n_rows) if i not in excl]
    if all(k.all() for k in keeps) or not other:
        groups = [(list(range(n_rows)), keeps)]
    else:
        groups = [(excl, keeps), (other, [np.ones_like(k) for k in keeps])]
    return PairedData(xa, ua, ya, keeps, groups)


def check_excitation(x_all, u_all, y_all, state_names, input_names) -> None:
    """Every input and every paired state must vary in the data (else nothing can be identified)."""
    for j, name in enumerate(input_names):
        col = u_all[:, j]
        if np.ptp(col) == 0.0:
            raise IdentificationError(
                f"input {name} is constant ({col[0]:g}) in the training data, so its effect "
                f"cannot be identified; {INPUT_HINT}"
            )
    for j, name in enumerate(state_names):
        if np.ptp(x_all[:, j]) == 0.0 or np.ptp(y_all[:, j]) == 0.0:
            raise IdentificationError(
                f"state {name} does not change in the training data; use longer or more strongly excited trajectories"
            )


def scaling(x_all, u_all, y_all, *, scale_variables: bool, scale_targets: bool):
    """``(x_center, x_scale, u_scale, y_scale)``: standardise states (centred), inputs (not centred)
    and targets; identity where not scaled."""
    ns, nu = x_all.shape[1], u_all.shape[1]
    if scale_variables:
        xc, xs, us = x_all.mean(axis=0), x_all.std(axis=0), u_all.std(axis=0)
    else:
        xc, xs, us = np.zeros(ns), np.ones(ns), np.ones(nu)
    ys = y_all.std(axis=0) if scale_targets else np.ones(y_all.shape[1])
    return xc, xs, us, ys
