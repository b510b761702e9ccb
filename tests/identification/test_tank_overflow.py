"""The Cascaded Tanks' overflow feature and the physical support a system declares (issue 23): the spill
gate is one formula for numpy and CasADi; ``FitHints.support`` restricts the simulation-error fit as an
explicit ``support=`` does, and a library without the named terms keeps every term; a latent state's
expression feature is rescaled on the fitted simulation as the same model."""

import casadi as ca
import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.data import systems as data_systems
from sindyc_ev.errors import SystemDefinitionError
from sindyc_ev.identification.simulation_error import SimulationErrorSINDyC
from sindyc_ev.system import FitHints

from .test_simulation_error_tanks import DT_S, FEATURES, TORRICELLI, _record, two_tanks


def test_the_spill_gate_is_one_formula_for_numpy_and_casadi():
    f = data_systems.tank_spill(9.5, 0.25)
    h1 = np.linspace(0.0, 10.0, 41)
    u = np.linspace(0.5, 6.5, 41)
    hand = u * 0.5 * (1.0 + np.tanh((h1 - 9.5) / 0.25))  # the gate written out here, not by the code under test
    np.testing.assert_allclose(f.tree.evaluate({"h1_v": h1, "u_v": u}), hand, rtol=1e-12, atol=1e-15)
    sym = {"h1_v": ca.SX.sym("h1"), "u_v": ca.SX.sym("u")}
    g = ca.Function("g", [sym["h1_v"], sym["u_v"]], [f.tree.evaluate(sym)])
    np.testing.assert_allclose(np.asarray(g(h1, u), float).ravel(), hand, rtol=1e-12, atol=1e-15)
    assert hand[h1 <= 8.0].max() < 1e-4 * u.max() and hand[-1] == pytest.approx(u[-1], rel=0.02)  # shut, then open


def test_the_shipped_tanks_system_declares_the_overflow_and_the_physical_structure():
    tanks = data_systems.tanks
    assert data_systems.TANK_SPILL in tanks.fit_hints.product_features
    assert data_systems.TANK_SPILL.name == "spill" and data_systems.TANK_SPILL.variables == ("h1_v", "u_v")
    assert tanks.fit_hints.support == data_systems.TANK_SUPPORT
    assert set(tanks.fit_hints.support) == {"h1_v", "h2_v"}
    assert "spill" in tanks.fit_hints.support["h1_v"] and "spill" in tanks.fit_hints.support["h2_v"]


def test_a_support_naming_no_state_is_refused():
    with pytest.raises(SystemDefinitionError, match="fit_hints.support must map a state"):
        System("t", states=["x"], inputs=["u"], rhs=None, fit_hints=FitHints(support={"y": ("u",)}))
    with pytest.raises(SystemDefinitionError, match="fit_hints.support must map a state"):
        System("t", states=["x"], inputs=["u"], rhs=None, fit_hints=FitHints(support={"x": "u"}))


def test_the_declared_support_restricts_the_fit_as_an_explicit_one_does():
    declared = System(
        "two_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(product_features=FEATURES, support=TORRICELLI),
    )
    tr, _ = _record(200, 1)
    kw = dict(library="linear+features", dt_s=DT_S, shooting_samples=40, max_rounds=1)
    a = SimulationErrorSINDyC(**kw).fit([tr], system=declared)
    b = SimulationErrorSINDyC(**kw, support=TORRICELLI).fit([tr], system=two_tanks)
    assert a.support_ == b.support_ == {k: tuple(v) for k, v in TORRICELLI.items()}
    np.testing.assert_allclose(a.coef_, b.coef_, rtol=1e-8, atol=1e-10)
    assert np.count_nonzero(a.coef_) <= 4
    lin = SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=40, max_rounds=1)
    lin.fit([tr], system=declared)  # the linear library has no sqrt terms: every term is used
    assert lin.support_ is None and np.count_nonzero(lin.coef_) > 4


def test_a_latent_expression_feature_is_rescaled_on_the_fitted_simulation_as_the_same_model():
    """A column gain taken on the first latent estimate can be far off (the tanks' spill: 1.7e8); ``_rescaled``
    takes it on the fitted simulation instead: unit RMS there, and the same right-hand side."""
    system = System(
        "two_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(product_features=("sqrt(h1_v)", "sqrt(h2_v)")),  # expression features
    )
    support = {"h1_v": ("u_v", "sqrt(h1_v)"), "h2_v": ("sqrt(h1_v)", "sqrt(h2_v)")}
    tr, _ = _record(200, 1)
    est = SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, shooting_samples=40, support=support)
    est.fit([tr], system=system)
    sur = est.surrogate_
    k = list(sur.feature_names).index("sqrt(h1_v)")
    from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

    data = surrogate_to_dict(est.init_surrogate_)  # the gain of sqrt(h1_v) made 10^4 times too large
    gains = np.asarray(data["library"]["feature_gains"], float)
    gains[k] *= 1e4
    data["library"]["feature_gains"] = gains.tolist()
    off = np.asarray(est.coef_, float).copy()
    off[:, k] /= 1e4  # the same model on the wrong gain
    data["coefficients"] = off.tolist()
    wrong = surrogate_from_dict(data, "test")
    out = est._rescaled(wrong, off, [0], [tr], est._last_nodes)
    assert out is not None
    new, coef, states = out
    x = np.random.default_rng(0).uniform(0.5, 6.0, (50, 2))
    u = np.random.default_rng(1).uniform(1.0, 4.0, (50, 1))
    fitted = est._with_coef(new, coef, [0], [tr], est._last_nodes)
    np.testing.assert_allclose(fitted.rhs(x, u), sur.rhs(x, u), rtol=1e-9, atol=1e-12)  # the same model
    col = new.features(np.vstack(states), np.asarray(tr.inputs, float))[:, k]
    assert np.sqrt(np.mean(col**2)) == pytest.approx(1.0, rel=1e-9)  # unit RMS on the fitted simulation
    assert est.rescaled_features_["sqrt(h1_v)"]["fitted_gain"] == pytest.approx(gains[k] / 1e4, rel=0.5)
    assert est._rescaled(new, coef, [0], [tr], est._last_nodes) is None  # nothing left to rescale


def test_a_square_root_at_its_zero_reads_the_level_itself_not_its_rescaled_rounding():
    """An expression feature reads the physical state, not its scaled value scaled back: for this centre and
    scale, ``(0 - c) / s * s + c`` is a rounding below zero, where ``sqrt`` is NaN; an empty tank's feature is 0
    in numpy and in CasADi."""
    from sindyc_ev.identification.estimator import SINDyCEstimator
    from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict

    system = System(
        "two_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(product_features=("sqrt(h1_v)", "sqrt(h2_v)")),
    )
    tr, x = _record(200, 1)
    full = tr.replace(states=x)
    est = SINDyCEstimator(library="linear+features", thresholds=(0.0,), dt_s=DT_S, exclusion=None)
    data = surrogate_to_dict(est.fit([full], validation=[full], system=system).surrogate_)
    c, s = 7.867217790136695, 1.8618560887866706
    assert (0.0 - c) / s * s + c < 0.0  # the round trip this test is about
    data["scaling"]["x_center"][1] = c
    data["scaling"]["x_scale"][1] = s
    data["library"]["expression_features"]["centers"][1] = c
    data["library"]["expression_features"]["scales"][1] = s
    sur = surrogate_from_dict(data, "test")
    k = list(sur.feature_names).index("sqrt(h2_v)")
    x0, u0 = np.array([[4.0, 0.0]]), np.array([[2.0]])
    assert sur.features(x0, u0)[0, k] == 0.0
    symbolic = np.asarray(sur.casadi_rhs(x0[0], u0[0]), float).ravel()
    np.testing.assert_allclose(symbolic, sur.rhs(x0[0], u0[0]), rtol=1e-12)
    assert np.all(np.isfinite(sur.rhs(x0[0], u0[0])))
