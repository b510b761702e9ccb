"""Every library in every controller: the conformance suite each library the toolkit offers must pass.

A small two-tank system with square-root outflows (defined here, not registered) is simulated, then
identified with each library — the registered ones, ``--library`` specs with Fourier terms, a pysindy
library instance, text features (``sqrt``, ``exp``) and a user's feature written as an smath function.
For each fitted surrogate:

- the numpy step and the CasADi step (what NMPC optimises and LTV-QP linearises) agree to 1e-10,
- the CasADi Jacobians agree with finite differences of the numpy right-hand side,
- the saved and reloaded surrogate predicts the same numbers,
- NMPC and LTV-QP run a few closed-loop steps on it, every step solved.
"""

import numpy as np
import pysindy as ps
import pytest

from sindyc_ev import System
from sindyc_ev import smath as sm
from sindyc_ev.closed_loop import run_tracking
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.registry import make_controller
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import IdentificationError, UsageError
from sindyc_ev.identification import SINDyCEstimator, load_surrogate, save_surrogate
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.features import ExpressionFeature
from sindyc_ev.identification.libraries import LIBRARIES, closed_form_problem, parse_library
from sindyc_ev.identification.pipeline import identify
from sindyc_ev.simulation import simulate
from sindyc_ev.system import FitHints, ProductFeature

DT_S = 0.5
A1, A2 = 0.5, 0.4


def _rhs(x, u, p):
    q1 = p["a1"] * sm.smooth_sqrt(x[0], 1e-3)
    q2 = p["a2"] * sm.smooth_sqrt(x[1], 1e-3)
    return [u[0] - q1, q1 - q2]


def _tanks(features=()):
    return System(
        "tanks",
        [("h1_m", "m"), ("h2_m", "m")],
        [("u_mps", "m/s")],
        _rhs,
        params={"a1": A1, "a2": A2},
        input_bounds={"u_mps": (0.0, 1.5)},
        state_bounds={"h1_m": (0.0, 8.0), "h2_m": (0.0, 8.0)},
        x0=[1.0, 1.0],
        fit_hints=FitHints(product_features=tuple(features)),
    )


#: The features the system declares: a product, text features (sqrt, a large exp) and a user's smath function.
DECLARED = (
    ProductFeature("h1_m h2_m u_mps", (("h1_m", 1), ("h2_m", 1), ("u_mps", 1)), uncentred=("h1_m",)),
    "sqrt(h1_m)",
    ExpressionFeature("sqrt(h2_m)"),
    ExpressionFeature("exp(4*h1_m)", name="exp4h1"),
    ExpressionFeature(lambda v: sm.tanh(v["h1_m"] - v["h2_m"]), name="tanh_dh"),
)
#: Only a user's smath functions (a smooth square root and a sine): the "custom library" case.
CUSTOM = (
    ExpressionFeature(lambda v: sm.smooth_sqrt(v["h1_m"], 0.05), name="ssqrt_h1"),
    ExpressionFeature(lambda v: sm.smooth_sqrt(v["h2_m"], 0.05), name="ssqrt_h2"),
)

TANKS, TANKS_CUSTOM = _tanks(DECLARED), _tanks(CUSTOM)


def _run(system, seed, n=800):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT_S
    u = np.repeat(rng.uniform(0.2, 1.2, n // 20 + 1), 20)[:n, None]
    return simulate(system, t, [1.0, 1.0], inputs=u)


#: (case id, library, system): every library the toolkit offers.
CASES = [
    ("linear", "linear", TANKS),
    ("poly2", "poly2", TANKS),
    ("poly3", "poly3", TANKS),
    ("physics", "physics", TANKS),
    ("linear+features", "linear+features", TANKS),
    ("fourier-spec", "poly2+fourier1", TANKS),
    ("linear+fourier+features", "linear+fourier2+features", TANKS),
    ("pysindy-fourier", "pysindy", TANKS),
    ("custom-smath", "linear+features", TANKS_CUSTOM),
]


def _library(name):
    if name == "pysindy":
        return ps.PolynomialLibrary(degree=1) + ps.FourierLibrary(n_frequencies=1)
    return name


@pytest.fixture(scope="module")
def fitted():
    cache = {}

    def get(case):
        if case not in cache:
            _, lib, system = next(c for c in CASES if c[0] == case)
            est = SINDyCEstimator(library=_library(lib), dt_s=DT_S, thresholds=(0.0, 1e-3, 1e-2))
            est.fit(_run(system, 1), validation=_run(system, 2), system=system)
            cache[case] = est
        return cache[case]

    return get


def test_the_suite_covers_every_registered_library():
    covered = {lib for _, lib, _ in CASES}
    # physics-convection needs the thermal EV's optional features (tests/ev/test_thermal_identification.py)
    assert set(LIBRARIES.names()) - {"physics-convection"} <= covered


@pytest.mark.parametrize("case", [c[0] for c in CASES])
def test_numpy_and_casadi_steps_agree_and_the_file_round_trips(fitted, case, tmp_path):
    est = fitted(case)
    sur = est.surrogate_
    assert sur.features_spec is not None  # every library here has a closed form
    val = _run(TANKS, 3, n=60)
    x, u = val.states, val.inputs
    # numpy step vs CasADi step, and rhs vs the pysindy model the estimator fitted
    step = sur.casadi_step
    for k in range(0, 60, 7):
        np.testing.assert_allclose(np.asarray(step(x[k], u[k])).ravel(), sur.step(x[k], u[k]), rtol=0, atol=1e-10)
    np.testing.assert_allclose(est.predict(x, u), sur.rhs(x, u)[:, :2], rtol=1e-9, atol=1e-10)
    # CasADi Jacobians (LTV-QP's linearisation) against central differences of the numpy rhs
    a, b, _ = sur.linearize(x[10], u[10])
    eps = 1e-6
    fd_a = np.column_stack(
        [(sur.rhs(x[10] + eps * e, u[10]) - sur.rhs(x[10] - eps * e, u[10])) / (2 * eps) for e in np.eye(2)]
    )
    fd_b = (sur.rhs(x[10], u[10] + eps) - sur.rhs(x[10], u[10] - eps)) / (2 * eps)
    np.testing.assert_allclose(a, fd_a, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b[:, 0], fd_b, rtol=1e-5, atol=1e-6)
    # export round trip: same predictions from the file
    back = load_surrogate(save_surrogate(sur, tmp_path / "surrogate.json"))
    np.testing.assert_allclose(back.rhs(x, u), sur.rhs(x, u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(back.casadi_step(x[5], u[5])).ravel(), sur.step(x[5], u[5]), atol=1e-10)
    assert back.equations() == sur.equations()


@pytest.mark.parametrize("controller", ["nmpc", "ltv"])
@pytest.mark.parametrize("case", [c[0] for c in CASES])
def test_nmpc_and_ltv_qp_run_closed_loop_on_every_library(fitted, case, controller):
    sur = fitted(case).surrogate_
    cost = TrackingCost(Reference.constant({"h2_m": 2.0}, 4.0), weights={"h2_m": 1.0, "u_mps": 0.01})
    settings = MPCSettings(horizon_steps=6, dt_s=DT_S)
    ctrl = make_controller(controller, sur, cost, settings).setup()
    result = run_tracking(ctrl, TANKS, np.array([1.0, 1.0]), progress=False)
    success = np.array([r.success for r in result.records], dtype=bool)
    assert success.size >= 6 and success.all()
    states = result.trajectory.states
    assert np.all(np.isfinite(states))
    assert states[-1, 1] > states[0, 1] + 0.05  # it drives the lower level towards the set point 2


def test_linear_plus_features_recovers_the_square_root_outflows(fitted):
    terms = fitted("linear+features").surrogate_.equation_terms()
    sqrt1 = {k: c for c, m in terms["h1_m"] for k in m if k == "[sqrt(h1_m)]"}
    sqrt2 = {k: c for c, m in terms["h2_m"] for k in m if k == "[sqrt(h2_m)]"}
    assert sqrt1["[sqrt(h1_m)]"] == pytest.approx(-A1, rel=2e-2)
    assert sqrt2["[sqrt(h2_m)]"] == pytest.approx(-A2, rel=2e-2)


def test_a_large_feature_is_scaled_not_dropped():
    """exp(4 h1) reaches ~1e8 here; its coefficient in physical units (~1e-9) is below every threshold
    unless the column is scaled. Scaled to unit RMS it is kept, with the true coefficient."""
    c = 2e-9

    def rhs(x, u, p):
        q1 = A1 * sm.smooth_sqrt(x[0], 1e-3)
        return [u[0] - q1 - c * sm.exp(4 * x[0]), q1 - A2 * sm.smooth_sqrt(x[1], 1e-3)]

    system = System(
        "tanks-exp",
        [("h1_m", "m"), ("h2_m", "m")],
        [("u_mps", "m/s")],
        rhs,
        x0=[1.0, 1.0],
        fit_hints=FitHints(product_features=("sqrt(h1_m)", "sqrt(h2_m)", "exp(4*h1_m)")),
    )
    est = SINDyCEstimator(library="linear+features", dt_s=DT_S, thresholds=(1e-2,))
    est.fit(_run(system, 1), validation=_run(system, 2), system=system)
    col = est.feature_names_.index("exp(4*h1_m)")
    gain = est.surrogate_.features_spec.gains[col]
    assert 0 < gain < 1e-6  # the column was scaled down by its RMS
    terms = {k: coef for coef, m in est.surrogate_.equation_terms()["h1_m"] for k in m}
    assert terms["[exp(4 * h1_m)]"] == pytest.approx(-c, rel=2e-2)


def test_a_feature_that_is_not_finite_on_the_data_is_refused_before_the_fit():
    system = _tanks(("log(h1_m - 3)",))  # h1 < 3 on most samples: log of a negative number
    with pytest.raises(IdentificationError, match=r"feature 'log\(h1_m - 3\)' is not finite on .* smooth_sqrt"):
        SINDyCEstimator(library="linear+features", dt_s=DT_S).fit(_run(system, 1), system=system)


def test_a_feature_without_closed_form_is_refused_with_the_reason():
    with pytest.raises(UsageError, match="calling it with CasADi symbols failed"):
        system = _tanks((ExpressionFeature(lambda v: v["h1_m"] if v["h1_m"] > 1 else 0.0, name="py-if"),))
        SINDyCEstimator(library="linear+features", dt_s=DT_S).fit(_run(system, 1), system=system)
    with pytest.raises(UsageError, match=r"does not depend on any variable .* float\(\)"):
        system = _tanks((ExpressionFeature(lambda v: float(v["h1_m"]) ** 0.5, name="py"),))
        SINDyCEstimator(library="linear+features", dt_s=DT_S).fit(_run(system, 1), system=system)
    with pytest.raises(UsageError, match=r"cannot write as a closed form .* if_else"):
        system = _tanks((ExpressionFeature(lambda v: sm.if_else(v["h1_m"] > 1, v["h1_m"], 0.0), name="kink"),))
        SINDyCEstimator(library="linear+features", dt_s=DT_S).fit(_run(system, 1), system=system)
    with pytest.raises(UsageError, match="unknown name 'h3_m'"):
        system = _tanks(("sqrt(h3_m)",))
        SINDyCEstimator(library="linear+features", dt_s=DT_S).fit(_run(system, 1), system=system)
    custom = ps.CustomLibrary(library_functions=[lambda a: a * np.abs(a)], function_names=[lambda a: f"{a}|{a}|"])
    assert "no closed form" in closed_form_problem(custom, 3)
    assert closed_form_problem(ps.PolynomialLibrary(degree=2), 3) is None
    ds = IdentificationDataset(
        model_name="tanks",
        params={},
        dt_s=DT_S,
        train=[("a", _run(TANKS, 1))],
        validation=[("b", _run(TANKS, 2))],
        test=[("c", _run(TANKS, 3))],
        system=TANKS,
    )
    with pytest.raises(IdentificationError, match="identify: the CustomLibrary library has no closed form"):
        identify(ds, library=custom)


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("linear", (1, 0, False)),
        ("poly3", (3, 0, False)),
        ("physics", (2, 0, True)),
        ("linear+features", (1, 0, True)),
        ("poly2+fourier2", (2, 2, False)),
        ("linear+fourier1+features", (1, 1, True)),
        ("poly4+features", (4, 0, True)),
    ],
)
def test_library_specs(spec, expected):
    got = parse_library(spec)
    assert (got.degree, got.fourier, got.products) == expected


@pytest.mark.parametrize(
    "spec, message",
    [
        ("poly2+fourier", "'fourier' is not a part"),
        ("fourier2", "must start with its polynomial base"),
        ("poly2+poly3", "must come first"),
        ("poly9", "degree 9 is out of range"),
        ("poly2+fourier0", "0 Fourier frequencies are out of range"),
        ("poly2+fourier1+fourier2", "given twice"),
        ("poly2++features", "'' is not a part"),
    ],
)
def test_bad_library_specs_name_the_part(spec, message):
    with pytest.raises(UsageError, match=message):
        parse_library(spec)
