"""Noise-robust SINDyC: the weak (integral) form with held inputs, sample-wise derivatives, ``auto``."""

import warnings

import numpy as np
import pytest

from sindyc_ev.ev.models import make_model
from sindyc_ev.identification import IdentificationError, SINDyCEstimator
from sindyc_ev.identification.datasets import generate_dataset
from sindyc_ev.identification.pairing import block_means

# the general model's parameters (EVParams defaults), by hand
M_E = 1.08 * 2063.0
DRAG = 0.5 * 1.293 * 2.22 * 0.23 / M_E
ROLL = 0.011 * 9.81 * 2063.0 / M_E


def test_block_means_by_hand():
    theta = np.arange(14.0).reshape(7, 2)
    y = np.arange(7.0)[:, None]
    keep = np.array([True, True, True, False, True, True, True])
    t_b, y_b = block_means(theta, y, keep, 2)
    # runs [0, 1, 2] and [4, 5, 6]: blocks {0, 1}, {2}, {4, 5}, {6}
    np.testing.assert_allclose(y_b[:, 0], [0.5, 2.0, 4.5, 6.0])
    np.testing.assert_allclose(t_b, [[1.0, 2.0], [4.0, 5.0], [9.0, 10.0], [12.0, 13.0]])
    t1, y1 = block_means(theta, y, keep, 1)
    np.testing.assert_array_equal(y1[:, 0], [0, 1, 2, 4, 5, 6])


def test_block_mean_of_midpoint_rates_is_the_window_rate():
    x = np.cumsum(np.random.default_rng(0).normal(size=21))[:, None]
    rates = np.diff(x, axis=0)  # dt = 1
    _, y_b = block_means(np.ones((20, 1)), rates, np.ones(20, bool), 5)
    np.testing.assert_allclose(y_b[:, 0], (x[5::5, 0] - x[:-5:5, 0]) / 5.0)


@pytest.fixture(scope="module")
def noisy():
    return generate_dataset(
        make_model("general"),
        seed=1,
        n_train=4,
        duration_s=1500.0,
        noise_std={"v_mps": 0.05, "soc_pct": 0.01},
        test_cycle=None,
    )


def _fit(ds, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return SINDyCEstimator(library="poly2", dt_s=ds.dt_s, **kw).fit(
            ds.trajectories("train"), validation=ds.trajectories("validation"), system=ds.system
        )


def _speed_terms(est):
    terms = est.surrogate_.equation_terms()["v_mps"]
    return {tuple(sorted(m.items())): c for c, m in terms}


@pytest.mark.parametrize("derivative", ["midpoint", "weak"])
def test_noisy_fit_recovers_the_speed_equation(noisy, derivative):
    """The speed equation is exactly representable in poly2 (standstill pairs out). From data with
    v noise 0.05 m/s and SOC noise 0.01 %: the force coefficients (1/m_e) within 1 %, and the
    identified rate within 1 % of the true one (RMS, relative to the RMS rate) over the moving
    training states. The drag and rolling terms individually are not recovered to 1 % (a spurious
    v-linear term trades with v² and the constant: the standstill cut on the noisy speed biases
    the low-speed pairs), which docs/identification.md reports."""
    est = _fit(noisy, derivative=derivative, weak_window_s=10.0)
    c = _speed_terms(est)
    assert c[(("f_acc_n", 1),)] == pytest.approx(1.0 / M_E, rel=0.01)
    assert c[(("f_brake_n", 1),)] == pytest.approx(-1.0 / M_E, rel=0.01)
    model = make_model("general")
    tr = noisy.trajectories("train")[1]
    clean_x = tr.states[:-1].copy()
    moving = clean_x[:, 1] > 2.0
    x, u = clean_x[moving], tr.inputs[:-1][moving]
    true = model.rhs(x, u)[:, 1]
    got = est.surrogate_.rhs(x, u)[:, 1]
    assert np.sqrt(np.mean((got - true) ** 2)) / np.sqrt(np.mean(true**2)) < 0.01
    assert est.derivative_ == derivative
    assert est.surrogate_.info["derivative"] == derivative


def test_auto_keeps_the_better_by_validation(noisy):
    est = _fit(noisy, derivative="auto")
    assert set(est.derivative_scores_) == {"midpoint", "weak"}
    assert est.derivative_ == min(est.derivative_scores_, key=est.derivative_scores_.get)
    assert est.surrogate_.info["derivative"] == est.derivative_


def test_sample_wise_derivative_fits(noisy):
    est = _fit(noisy, derivative="smoothed", thresholds=(0.001,))
    assert np.isfinite(est.surrogate_.coef).all() and est.derivative_ == "smoothed"


def test_bad_derivative_settings(noisy):
    with pytest.raises(IdentificationError, match="derivative must be one of"):
        _fit(noisy, derivative="fancy")
    with pytest.raises(IdentificationError, match="weak_window_s"):
        _fit(noisy, derivative="weak", weak_window_s=0.0)
    with pytest.raises(IdentificationError, match="kind='continuous'"):
        _fit(noisy, derivative="weak", kind="discrete")
    with pytest.raises(IdentificationError, match="selection"):
        _fit(noisy, selection="best")


def test_ensemble_reports_inclusion_and_uncertainty(noisy):
    est = _fit(noisy)
    ens = est.ensemble(n_models=10, seed=0)
    assert ens["n_models"] == 10 and ens["threshold"] == est.threshold_
    v = {r["term"]: r for r in ens["terms"]["v_mps"]}
    acc = v["f_acc_n"]
    assert acc["inclusion_probability"] == 1.0
    assert acc["mean"] == pytest.approx(1.0 / M_E, rel=0.01) and 0 < acc["std"] < 0.01 * acc["mean"]
    assert acc["selected"] == pytest.approx(acc["mean"], rel=0.01)
    for state in ("v_mps", "soc_pct"):
        probs = [r["inclusion_probability"] for r in ens["features"][state]]
        assert all(0.0 <= p <= 1.0 for p in probs) and len(probs) == len(est.feature_names_)
    assert est.ensemble(n_models=10, seed=0)["terms"] == ens["terms"]  # reproducible with a seed
