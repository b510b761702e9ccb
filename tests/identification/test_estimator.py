"""The estimator's verbs as pysindy and scikit-learn users know them: fit(x, t, u), predict, simulate, score."""

import numpy as np
import pytest
from sklearn.metrics import r2_score

from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification import SINDyCEstimator
from sindyc_ev.simulation import simulate
from sindyc_ev.systems.lotka_volterra import kaiser_forcing, lotka_volterra

DT = 0.1


@pytest.fixture(scope="module")
def lv_data():
    lv = lotka_volterra()
    t = np.arange(0.0, 60.0, DT)
    train = simulate(lv, t, lv.default_x0(), inputs=kaiser_forcing(t)[:-1, None])
    t2 = np.arange(0.0, 30.0, DT)
    test = simulate(lv, t2, np.array([60.0, 20.0]), inputs=0.5 * kaiser_forcing(t2)[:-1, None])
    return lv, train, test


@pytest.fixture(scope="module")
def fitted(lv_data):
    lv, train, _ = lv_data
    return SINDyCEstimator(library="poly2", dt_s=DT, window_s=2.0, thresholds=(1e-3,)).fit(train, system=lv)


def test_fit_takes_arrays_as_pysindy_does(lv_data):
    lv, train, _ = lv_data
    est = SINDyCEstimator(library="poly2", dt_s=DT, window_s=2.0, thresholds=(1e-3,))
    est.fit(train.states, DT, train.inputs, feature_names=["prey", "predator", "u"])
    assert est.learned_state_names_ == ("prey", "predator")


def test_validation_is_keyword_only(lv_data):
    lv, train, test = lv_data
    est = SINDyCEstimator(library="poly2", dt_s=DT, window_s=2.0, thresholds=(1e-3,))
    with pytest.raises(IdentificationError, match="validation="):
        est.fit(train, test, system=lv)
    est.fit(train, validation=test, system=lv)
    assert est.selection_data_ == "validation"


def test_simulate_is_the_surrogates_simulation(fitted, lv_data):
    _, _, test = lv_data
    x = fitted.simulate(test.states[0], test.time_s, test.inputs)
    assert x.shape == test.states.shape
    # the same model integrated by the toolkit's simulator (RK4 with the estimator's sub-steps)
    ref = simulate(fitted.surrogate_, test.time_s, test.states[0], inputs=test.inputs, substeps=fitted.substeps)
    np.testing.assert_allclose(x, ref.states, rtol=1e-9, atol=1e-9)
    # one input row per interval is accepted too (a Trajectory holds one per sample, pysindy's
    # convention; its last row is unused)
    assert test.inputs.shape[0] == test.time_s.size
    np.testing.assert_array_equal(fitted.simulate(test.states[0], test.time_s, test.inputs[:-1]), x)


def test_simulate_refuses_a_wrong_grid(fitted, lv_data):
    _, _, test = lv_data
    with pytest.raises(IdentificationError, match="uniform time grid"):
        fitted.simulate(test.states[0], test.time_s * 2, test.inputs)
    with pytest.raises(IdentificationError, match="x0 must have 2"):
        fitted.simulate(test.states[0, :1], test.time_s, test.inputs)


def test_score_is_r2_of_the_free_run(fitted, lv_data):
    _, _, test = lv_data
    pred = fitted.simulate(test.states[0], test.time_s, test.inputs)
    expected = r2_score(test.states, pred, multioutput="uniform_average")
    assert fitted.score(test) == pytest.approx(expected, rel=1e-12)
    assert 0.9 < fitted.score(test) <= 1.0  # the noise-free LV is identified


def test_a_model_with_every_term_thresholded_away_is_refused(lv_data):
    lv, train, test = lv_data
    flat = SINDyCEstimator(library="linear", dt_s=DT, window_s=2.0, thresholds=(1e9,))
    with pytest.raises(IdentificationError):
        # thresholding away every term leaves no model: refused, never scored as a success
        flat.fit(train, system=lv)


def test_equations_are_physical_as_the_surrogates_and_the_scaled_ones_are_named_so(fitted):
    assert fitted.equations() == fitted.surrogate_.equations()
    assert fitted.equations()[0].startswith("dprey/dt = ")
    scaled = fitted.equations_scaled()
    assert len(scaled) == len(fitted.learned_state_names_) and scaled != fitted.equations()
