"""Lotka–Volterra with control (Kaiser, Kutz & Brunton 2018): coefficients, the data-length ordering, MPC."""

import itertools

import numpy as np
import pytest

from sindyc_ev.examples import kaiser2018 as k18
from sindyc_ev.identification import SINDyCEstimator
from sindyc_ev.systems.lotka_volterra import EQUILIBRIUM, PARAMS, lotka_volterra


def physical_coefficients(sur, degree=2, n=200, seed=0):
    """Coefficients of the surrogate's rhs on the monomials of (prey, predator, u) in physical units.

    The surrogate is a polynomial of this degree in scaled variables, hence in physical ones too: a
    least-squares fit on random points recovers its expansion exactly (to rounding)."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(10, 90, n), rng.uniform(10, 50, n)])
    u = rng.uniform(0, 20, (n, 1))
    z = np.hstack([x, u])
    terms = [()] + [c for d in range(1, degree + 1) for c in itertools.combinations_with_replacement(range(3), d)]
    basis = np.column_stack([np.prod(z[:, list(c)], axis=1) if c else np.ones(n) for c in terms])
    coef, *_ = np.linalg.lstsq(basis, sur.rhs(x, u), rcond=None)
    names = ["1" if not c else " ".join(("prey", "predator", "u")[i] for i in c) for c in terms]
    return {name: coef[i] for i, name in enumerate(names)}


@pytest.fixture(scope="module")
def run():
    return k18.truth(400.0)


def test_sindyc_recovers_the_true_coefficients_within_one_percent(run):
    est = SINDyCEstimator(library="poly2", dt_s=0.1, thresholds=(0.0, 0.01, 0.03, 0.1), window_s=5.0)
    sur = est.fit(k18.head(run, 1001), system=lotka_volterra()).surrogate_
    c = physical_coefficients(sur)
    a, b, d, g = PARAMS["a"], PARAMS["b"], PARAMS["d"], PARAMS["g"]
    true = {
        ("prey", "prey"): a,
        ("prey", "prey predator"): -b,
        ("predator", "prey predator"): d,
        ("predator", "predator"): -g,
        ("predator", "u"): 1.0,
    }
    rows = {"prey": 0, "predator": 1}
    for (state, term), value in true.items():
        assert c[term][rows[state]] == pytest.approx(value, rel=0.01), (state, term)
    # and nothing else: every other term is (numerically) zero
    for term, col in c.items():
        for state, i in rows.items():
            if (state, term) not in true:
                assert abs(col[i]) < 1e-3 * max(abs(v) for v in true.values()) * (100.0 if term == "1" else 1.0)


def test_data_length_reproduces_the_papers_ordering():
    rows = k18.data_length_table([30, 100, 300, 1000, 3000])
    err = {name: np.array([r[name] for r in rows]) for name in k18.MODELS}
    # SINDYc is accurate (< 1 %) from 30 samples (3 time units)
    assert np.all(err["sindyc"] < 0.01)
    # the network needs about ten times more data to be as good, and stays behind SINDYc on little data
    assert err["mlp"][0] > 0.5 and err["mlp"][1] > 0.1 and err["mlp"][-1] < 0.01
    assert np.all(err["sindyc"][:3] < err["mlp"][:3] / 10)
    # DMDc is biased: a linear model of the nonlinear oscillation stays off whatever the length
    assert np.all(err["dmdc"] > 0.1)


def test_mpc_with_the_sindyc_model_reaches_the_equilibrium(run):
    models = k18.fit_models(run, 1001)
    x0 = run.states[2000]  # the state the forcing leaves at t = 200
    rows, results = k18.mpc_table(models, x0, duration_s=20.0)
    by = {r["model"]: r for r in rows}
    # with the paper's horizon (10 steps, 1 time unit): within 1 % of (100, 20) and staying there
    sindy = by["sindyc"]
    assert sindy["settling_time_s"] is not None and sindy["settling_time_s"] < 10.0
    assert sindy["final_error_pct"] < 1.0 and sindy["fallback_steps"] == 0
    # as good as MPC on the true model, better than on DMDc
    assert sindy["cost"] == pytest.approx(by["true"]["cost"], rel=0.02)
    assert sindy["cost"] < by["dmdc"]["cost"]
    x = results["sindyc"].trajectory.states
    np.testing.assert_allclose(x[-1], EQUILIBRIUM, rtol=0.01)
