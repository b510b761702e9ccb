"""``sindyc_ev.identification.selection``: model selection along the sweep, the QR group reduction and
the optimiser factory, without any pysindy fit."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev.errors import (
    IdentificationError,
)
from sindyc_ev.identification.selection import make_optimizer, reduce_group, select


def test_select_takes_the_sparsest_model_within_the_tolerance():
    errors = [0.100, 0.104, 0.200, 0.103, 0.106]
    complexity = [10, 6, 2, 4, 3]
    # within 5 % of 0.100 (<= 0.105): candidates 0, 1, 3; the sparsest is 3 (0.106 is just out)
    assert select(errors, complexity, 0.05) == 3
    assert select(errors, complexity, 0.0) == 0  # only the best
    assert select(errors, complexity, 1.0) == 2  # everything up to 0.2 counts


def test_select_ignores_nan_and_inf_errors():
    errors = [float("nan"), float("inf"), 0.50, 0.51]
    assert select(errors, [1, 1, 5, 3], 0.05) == 3  # the sparse but broken candidates are never chosen
    assert select([float("nan"), 0.3], [0, 9], 0.0) == 1


def test_select_breaks_complexity_ties_by_error_and_raises_without_finite_errors():
    assert select([0.30, 0.29, 0.31], [3, 3, 3], 0.1) == 1
    with pytest.raises(IdentificationError, match="no candidate model has a finite"):
        select([float("nan"), float("inf")], [1, 2], 0.05)


def test_reduce_group_qr_keeps_every_subset_least_squares_problem():
    rng = np.random.default_rng(3)
    theta, y = rng.normal(size=(40, 4)), rng.normal(size=(40, 2))
    g = reduce_group([0, 1], theta, y, data=None, reduce=True)
    assert g.reduced and g.theta.shape == (4, 4) and g.y.shape == (4, 2) and g.rows == [0, 1]
    const = np.sum(y**2, axis=0) - np.sum(g.y**2, axis=0)  # ||y||² − ||Qᵀy||²
    for cols in ([0], [1, 3], [0, 1, 2, 3]):
        xi = rng.normal(size=(len(cols), 2))
        full = np.sum((theta[:, cols] @ xi - y) ** 2, axis=0)
        red = np.sum((g.theta[:, cols] @ xi - g.y) ** 2, axis=0)
        np.testing.assert_allclose(full - red, const, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(
            np.linalg.lstsq(g.theta[:, cols], g.y, rcond=None)[0],
            np.linalg.lstsq(theta[:, cols], y, rcond=None)[0],
            atol=1e-10,
        )
    plain = reduce_group([1], theta, y, data=None, reduce=False)
    assert not plain.reduced and plain.theta is theta and plain.y is y


def test_make_optimizer_default_stlsq_and_a_copy_of_the_users_optimizer():
    import pysindy as ps

    opt = make_optimizer(None, 0.3, 1e-5, 7)
    assert isinstance(opt, ps.STLSQ) and (opt.threshold, opt.alpha, opt.max_iter) == (0.3, 1e-5, 7)
    user = ps.STLSQ(threshold=0.01, alpha=0.5)
    mine = make_optimizer(user, 0.2, 1e-8, 20)
    assert mine is not user and mine.threshold == 0.2 and mine.alpha == 0.5
    assert user.threshold == 0.01  # the user's optimizer is untouched
