"""The threshold sweep and the choice of model.

:func:`reduce_group` and :func:`sweep_coefficients` fit every threshold;
:func:`select` picks the sparsest candidate whose validation error is within a
tolerance of the best. None of them rolls anything out — the estimator passes
the validation error of each candidate in — so each is testable on small arrays.

The QR reduction: STLSQ only sees the regression through Θ and y; with
``Θ = Q R`` (thin QR), ``||Θ_S ξ − y||² = ||R_S ξ − Qᵀy||² + const`` for every
column subset ``S``, so pysindy's STLSQ on ``(R, Qᵀy)`` gives the coefficients
of ``(Θ, y)`` at ``n_features`` rows instead of ``n_samples``. It holds for
pysindy's ``STLSQ`` (also with ``normalize_columns``: the columns of ``R`` have
the norms of Θ's), not for optimizers that look at rows (bagging ensembles,
SSR, FROLS), which get the full Θ.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import IdentificationError

__all__ = [
    "SweepPoint",
    "Group",
    "reduce_group",
    "make_optimizer",
    "sweep_coefficients",
    "select",
    "DEFAULT_THRESHOLDS",
]

#: Ten STLSQ thresholds (scaled coordinates): 0 (least squares) and 1e-4 ... 0.3.
DEFAULT_THRESHOLDS = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.2, 0.3)


@dataclass(frozen=True)
class SweepPoint:
    """One threshold of the sweep: complexity and validation error."""

    threshold: float
    complexity: int
    validation_window_nrmse: float
    status: str


@dataclass
class Group:
    """The regression of some equations (rows) on one sample set.

    Attributes
    ----------
    rows : list of int
        Target columns (library-state rows) this group provides.
    theta : ndarray (n, n_features) or None
        Library matrix (None when reduced).
    y : ndarray
        Targets (all rows; only ``rows`` are kept).
    reduced : bool
        ``theta``/``y`` are the QR-reduced ``(R, Qᵀy)``.
    data : tuple
        ``(z, w, y)`` lists per trajectory, for the pysindy refit.
    """

    rows: list
    theta: np.ndarray
    y: np.ndarray
    reduced: bool
    data: tuple


def reduce_group(rows, theta: np.ndarray, y: np.ndarray, data, reduce: bool) -> Group:
    """A :class:`Group`, QR-reduced when ``reduce``."""
    if reduce:
        q_mat, r_mat = np.linalg.qr(theta)
        return Group(list(rows), r_mat, q_mat.T @ y, True, data)
    return Group(list(rows), theta, y, False, data)


def make_optimizer(optimizer, threshold: float, alpha: float, max_iter: int):
    """pysindy's STLSQ at ``threshold`` (``optimizer=None``), or a copy of the user's optimizer
    with its ``threshold`` set where it has one."""
    import pysindy as ps

    if optimizer is None:
        return ps.STLSQ(threshold=float(threshold), alpha=alpha, max_iter=max_iter)
    opt = copy.deepcopy(optimizer)
    if "threshold" in opt.get_params():
        opt.set_params(threshold=float(threshold))
    return opt


def sweep_coefficients(
    groups,
    thresholds,
    n_rows: int,
    n_features: int,
    *,
    optimizer=None,
    alpha: float = 1e-8,
    max_iter: int = 20,
    progress=None,
):
    """Coefficients (n_rows, n_features) for every threshold; each group provides its rows."""
    out = []
    for thr in thresholds:
        coef = np.zeros((n_rows, n_features))
        for g in groups:
            opt = make_optimizer(optimizer, thr, alpha, max_iter)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", category=UserWarning, module="pysindy")
                warnings.filterwarnings("ignore", category=RuntimeWarning, module="pysindy")
                opt.fit(g.theta, g.y)
            c = np.atleast_2d(np.asarray(opt.coef_, dtype=float))
            coef[g.rows] = c[g.rows]
        out.append(coef)
        if progress is not None:
            progress.update()
    return out


def select(errors, complexities, tolerance: float) -> int:
    """Index of the sparsest candidate within ``tolerance`` (relative) of the best finite error.

    Ties in complexity go to the lower error. Raises if no candidate has a finite error.
    """
    errors = np.asarray(errors, dtype=float)
    if not np.any(np.isfinite(errors)):
        raise IdentificationError("no candidate model has a finite validation error")
    best = np.nanmin(errors[np.isfinite(errors)])
    ok = [i for i, e in enumerate(errors) if np.isfinite(e) and e <= best * (1.0 + tolerance)]
    return min(ok, key=lambda i: (complexities[i], errors[i]))
