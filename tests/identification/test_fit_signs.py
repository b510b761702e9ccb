"""Physical signs of coefficients (``FitHints.signs``, ``SimulationErrorSINDyC(signs=...)``): bounds kept by
every IPOPT solve and by the one-step start; the plant's own signs are kept and fit the record, a sign the
data contradict holds its coefficient at zero; a declared sign acts as an explicit one; bad signs are refused
before any fit."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.data import systems as data_systems
from sindyc_ev.errors import IdentificationError, SystemDefinitionError
from sindyc_ev.identification.simulation_error import SimulationErrorSINDyC, identify_simulation
from sindyc_ev.system import FitHints

from .test_simulation_error_tanks import DT_S, FEATURES, TORRICELLI, _physical, _record, two_tanks

#: The cascade's own signs: the pump fills the upper tank, which drains into the lower one, which drains.
PLANT_SIGNS = {"h1_v": {"u_v": 1, "sqrt(h1_v)": -1}, "h2_v": {"sqrt(h1_v)": 1, "sqrt(h2_v)": -1}}
KW = dict(library="linear+features", dt_s=DT_S, shooting_samples=40, support=TORRICELLI)


def _coef(est, state, feature):
    sur = est.surrogate_
    return float(est.coef_[sur.learned_state_names.index(state), list(sur.feature_names).index(feature)])


def test_the_plants_own_signs_are_kept_and_fit_the_record():
    """The signs are held to, the fit converges and matches the record. The output-error NLP has more than
    one minimum on these records (signed or not, a 400-sample record's fit can reach the poorer one) and
    bounds change IPOPT's path: which minimum it reaches is not what this checks."""
    tr, _ = _record(200, 1)
    est = SimulationErrorSINDyC(**KW, signs=PLANT_SIGNS).fit([tr], system=two_tanks)
    assert est.solver_status_ == "Solve_Succeeded"
    assert est.objective_ < 1e-3  # mean squared output error over its spread: an NRMSE below 3.2 %
    assert est.signs_ == PLANT_SIGNS and est.surrogate_.info["signs"] == PLANT_SIGNS
    for state, terms in PLANT_SIGNS.items():
        for feature, sign in terms.items():
            assert sign * _coef(est, state, feature) > 0
    c1, c2 = _physical(est.surrogate_)
    assert c1[0] > 0 and c1[1] < 0 and c2[1] > 0 and c2[2] < 0  # the physical coefficients' signs too


def test_a_sign_the_data_contradict_holds_its_coefficient_at_zero_in_the_start_and_the_fit():
    tr, _ = _record(200, 1)
    free = SimulationErrorSINDyC(**KW).fit([tr], system=two_tanks)
    assert _coef(free, "h2_v", "sqrt(h2_v)") < 0  # the lower tank drains
    wrong = {"h2_v": {"sqrt(h2_v)": 1}}  # "it fills": the bound is active
    est = SimulationErrorSINDyC(**KW, signs=wrong).fit([tr], system=two_tanks)
    assert _coef(est, "h2_v", "sqrt(h2_v)") >= -1e-8
    start = est.init_surrogate_
    c = start.coef[start.learned_state_names.index("h2_v"), list(start.feature_names).index("sqrt(h2_v)")]
    assert c >= 0.0  # the bounded least squares of the start
    _, c2 = _physical(est.surrogate_)
    assert c2[2] >= -1e-6
    assert est.objective_ > 10 * free.objective_  # the contradicted sign costs fit


def test_declared_signs_act_as_explicit_ones_and_a_coarse_fit_reports_them():
    declared = System(
        "two_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(product_features=FEATURES, support=TORRICELLI, signs=PLANT_SIGNS),
    )
    tr, _ = _record(200, 1)
    kw = dict(library="linear+features", dt_s=DT_S, shooting_samples=40, max_rounds=1)
    a = SimulationErrorSINDyC(**kw).fit([tr], system=declared)
    b = SimulationErrorSINDyC(**kw, support=TORRICELLI, signs=PLANT_SIGNS).fit([tr], system=two_tanks)
    assert a.signs_ == b.signs_ == PLANT_SIGNS
    np.testing.assert_allclose(a.coef_, b.coef_, rtol=1e-8, atol=1e-10)
    coarse = SimulationErrorSINDyC(**dict(kw, shooting_samples=20), fit_every=2).fit([tr], system=declared)
    assert coarse.signs_ == PLANT_SIGNS and coarse.support_ == {k: tuple(v) for k, v in TORRICELLI.items()}


def test_the_sweep_reports_the_signs_it_kept():
    from sindyc_ev.identification.datasets import IdentificationDataset

    tr, _ = _record(200, 2)
    block = lambda a, b: tr.replace(time_s=tr.time_s[a:b], states=tr.states[a:b], inputs=tr.inputs[a:b])  # noqa: E731
    signed = System(
        "two_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(product_features=FEATURES, signs=PLANT_SIGNS),
    )
    reports = []
    for system in (two_tanks, signed):
        ds = IdentificationDataset(
            "two_tanks", None, DT_S, [("train", block(0, 160))], [("val", block(160, 200))], [], {}, system
        )
        est, rep = identify_simulation(ds, library="linear+features", support=TORRICELLI, thresholds=(0.0,), n_init=5)
        reports.append(rep)
    assert reports[0]["signs"] == "none" and reports[1]["signs"] == PLANT_SIGNS
    assert est.surrogate_.info["signs"] == PLANT_SIGNS
    assert "hints_not_applied" not in reports[1]
    _, rep = identify_simulation(ds, library="linear", thresholds=(0.0,), n_init=5)  # no square roots: said
    assert rep["signs"] == "none"
    assert rep["hints_not_applied"] == [
        "the System's signs were not applied: the library (linear) has no 'sqrt(h1_v)', 'sqrt(h2_v)'"
    ]


@pytest.mark.parametrize(
    "signs, match",
    [
        ({"y": {"u_v": 1}}, "fit_hints.signs must map a state"),
        ({"h1_v": ("u_v",)}, "fit_hints.signs must map a state"),
        ({"h1_v": {"u_v": 2}}, "fit_hints.signs must map a state"),
        ({"h1_v": {"u_v": True}}, "fit_hints.signs must map a state"),
        ({"h1_v": {"1": 1}}, "signs the constant '1'"),
    ],
)
def test_a_system_with_bad_signs_is_refused(signs, match):
    with pytest.raises(SystemDefinitionError, match=match):
        System("t", states=["h1_v"], inputs=["u_v"], rhs=None, fit_hints=FitHints(signs=signs))


@pytest.mark.parametrize(
    "signs, match",
    [
        ({"h1_v": {"1": -1}}, "the constant '1' cannot be signed"),
        ({"h1_v": {"u_v": 0}}, "must be \\+1 or -1"),
        ({"u_v": {"u_v": 1}}, "'u_v' is not a learned state"),
        ({"h1_v": ("u_v",)}, "must be a dict feature"),
    ],
)
def test_bad_explicit_signs_are_refused_before_any_solve(signs, match, monkeypatch):
    def no_solve(*a, **k):
        raise AssertionError("an NLP was built before the signs were checked")

    monkeypatch.setattr(SimulationErrorSINDyC, "_build", no_solve)
    tr, _ = _record(100, 1)
    with pytest.raises(IdentificationError, match=match):
        SimulationErrorSINDyC(**KW, signs=signs).fit([tr], system=two_tanks)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"signs": {"h1_v": {"h1_v^2": 1}}}, "signs\\['h1_v'\\]: 'h1_v\\^2' not in the library's features"),
        (
            {"support": {"h2_v": ("sqrt(h1_v)", "h2_v^3")}},
            "support\\['h2_v'\\]: 'h2_v\\^3' not in the library's features",
        ),
    ],
)
def test_a_term_the_library_lacks_is_refused_before_any_solve(kw, match, monkeypatch):
    """A sign or a support term the library does not hold is refused before the linear output-error start or
    any other NLP is built (the library's names are known before any data)."""

    def no_solve(*a, **k):
        raise AssertionError("an NLP was built before the terms were checked")

    monkeypatch.setattr(SimulationErrorSINDyC, "_build", no_solve)
    tr, _ = _record(100, 1)
    with pytest.raises(IdentificationError, match=match):
        SimulationErrorSINDyC(**dict(KW, **kw)).fit([tr], system=two_tanks)


def test_the_library_names_known_before_any_data_are_the_fitted_ones():
    from sindyc_ev.identification.estimator import SINDyCEstimator

    tr, _ = _record(100, 1)
    est = SimulationErrorSINDyC(**KW).fit([tr], system=two_tanks)
    before = SINDyCEstimator(library=KW["library"], dt_s=DT_S).library_feature_names(two_tanks)
    assert before == list(est.surrogate_.feature_names)


def test_the_shipped_tanks_sign_only_terms_of_their_structure():
    tanks = data_systems.tanks
    assert tanks.fit_hints.signs == data_systems.TANK_SIGNS
    for state, terms in data_systems.TANK_SIGNS.items():
        assert set(terms) <= set(data_systems.TANK_SUPPORT[state])
    assert data_systems.TANK_SIGNS["h1_v"]["u_v"] == 1 and data_systems.TANK_SIGNS["h1_v"]["sqrt(h1_v)"] == -1
    assert not data_systems.emps.fit_hints.signs  # not chosen on EMPS's validation block
