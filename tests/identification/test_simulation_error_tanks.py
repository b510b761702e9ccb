"""Simulation-error SINDyC on a simulated two-tank plant (Torricelli outflows), the upper level latent:
the fit recovers the plant's own parameters up to the latent level's unobservable scale; the coarse-grid
fit (``fit_every``) recovers them too and simulates at the records' own step; the defaults a data-only
system gets (issue 23)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sindyc_ev import System
from sindyc_ev.data import systems as data_systems
from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification.simulation_error import (
    SimulationErrorSINDyC,
    auto_fit_every,
    default_simulation_library,
)
from sindyc_ev.simulation import Trajectory
from sindyc_ev.system import FitHints, ProductFeature

DT_S = 2.0
K_IN, K_OUT1, K_12, K_OUT2 = 0.08, 0.10, 0.10, 0.07  # dh1 = K_IN u - K_OUT1 √h1; dh2 = K_12 √h1 - K_OUT2 √h2
WIDTH_V = 1e-3  # the features' smoothing width, negligible at the levels simulated (≥ 0.5 V)
FEATURES = tuple(
    ProductFeature(f"sqrt({h})", (), uncentred=(h,), smooth=((h, 0.5, WIDTH_V),)) for h in ("h1_v", "h2_v")
)
two_tanks = System(
    "two_tanks",
    states=[("h1_v", "V"), ("h2_v", "V")],
    inputs=[("u_v", "V")],
    rhs=None,
    fit_hints=FitHints(product_features=FEATURES),
)
TORRICELLI = {"h1_v": ("u_v", "sqrt(h1_v)"), "h2_v": ("sqrt(h1_v)", "sqrt(h2_v)")}


def _record(n, seed):
    """The plant integrated accurately (solve_ivp, tight tolerances) under a piecewise-constant pump voltage."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(1.0, 4.0, n // 25 + 1), 25)[:n]

    def f(t, h):
        uk = u[min(int(t // DT_S), n - 1)]
        s1, s2 = np.sqrt(np.maximum(h, 0.0))
        return [K_IN * uk - K_OUT1 * s1, K_12 * s1 - K_OUT2 * s2]

    x = np.zeros((n, 2))
    x[0] = [2.0, 3.0]
    for k in range(n - 1):
        x[k + 1] = solve_ivp(f, (k * DT_S, (k + 1) * DT_S), x[k], rtol=1e-10, atol=1e-12).y[:, -1]
    t = DT_S * np.arange(n)
    return Trajectory.of(two_tanks, t, np.column_stack([np.full(n, np.nan), x[:, 1]]), u[:, None]), x


def _physical(sur):
    """The fitted right-hand sides' coefficients on (u, √h1, √h2), by least squares on the surrogate's own
    rates at sampled states (the surrogate's coefficients are in scaled coordinates)."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0.5, 6.0, (200, 2))
    u = rng.uniform(1.0, 4.0, (200, 1))
    rates = np.asarray(sur.rhs(x, u), float)
    basis = np.column_stack([u[:, 0], (x[:, 0] ** 2 + WIDTH_V**2) ** 0.25, (x[:, 1] ** 2 + WIDTH_V**2) ** 0.25])
    c1 = np.linalg.lstsq(basis, rates[:, 0], rcond=None)[0]
    c2 = np.linalg.lstsq(basis, rates[:, 1], rcond=None)[0]
    return c1, c2


def _check_invariants(sur):
    """h1 → c·h1 leaves the output unchanged and maps (k_in, k_out1, k_12) to (c k_in, √c k_out1, k_12/√c):
    k_out2, k_out1·k_12 and k_in·k_12² are what the output determines."""
    c1, c2 = _physical(sur)
    assert c1[2] == pytest.approx(0.0, abs=1e-6) and c2[0] == pytest.approx(0.0, abs=1e-6)  # the support
    assert -c2[2] == pytest.approx(K_OUT2, rel=0.03)
    assert -c1[1] * c2[1] == pytest.approx(K_OUT1 * K_12, rel=0.03)
    assert c1[0] * c2[1] ** 2 == pytest.approx(K_IN * K_12**2, rel=0.03)


def test_the_torricelli_cascade_is_recovered_from_the_lower_level_only():
    tr, _ = _record(400, 1)
    est = SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, shooting_samples=40, support=TORRICELLI)
    est.fit([tr], system=two_tanks)
    assert est.latent_state_names_ == ("h1_v",)
    assert est.solver_status_ == "Solve_Succeeded"
    _check_invariants(est.surrogate_)
    assert np.count_nonzero(est.coef_) == 4


def test_a_coarse_grid_fit_recovers_the_same_plant_and_simulates_at_the_records_step():
    tr, x = _record(400, 1)
    est = SimulationErrorSINDyC(
        library="linear+features", dt_s=DT_S, shooting_samples=20, support=TORRICELLI, fit_every=2
    ).fit([tr], system=two_tanks)
    assert est.surrogate_.dt_s == DT_S and est.surrogate_.info["fit_every"] == 2
    assert est.states_[0].shape == (400, 2)  # the simulation at the record's own step
    _check_invariants(est.surrogate_)
    rmse = float(np.sqrt(np.mean((est.states_[0][:, 1] - x[:, 1]) ** 2)))
    assert rmse < 0.01 * np.ptp(x[:, 1])


def test_support_and_fit_every_are_checked():
    tr, _ = _record(60, 2)
    with pytest.raises(IdentificationError, match="not in the library's features"):
        SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, support={"h1_v": ("u_v^2",)}).fit(
            [tr], system=two_tanks
        )
    with pytest.raises(IdentificationError, match="fit_every must be an integer >= 1"):
        SimulationErrorSINDyC(dt_s=DT_S, fit_every=0).fit([tr], system=two_tanks)


def test_a_data_only_system_gets_its_features_and_a_grid_that_fits_its_records():
    assert default_simulation_library(data_systems.tanks) == "linear+features"
    assert default_simulation_library(System("s", states=[("x", "V")], inputs=[("u", "V")], rhs=None)) == "linear"
    short, _ = _record(60, 2)
    assert auto_fit_every([short]) == 1
    long = short.replace(time_s=np.arange(24841) * 1e-3, states=np.zeros((24841, 2)), inputs=np.zeros((24841, 1)))
    assert auto_fit_every([long], max_samples=3000) == 9


def test_refit_keeps_the_terms_chosen_and_warm_starts_from_them():
    """A refit on more data re-estimates the chosen structure; it never prunes it again (a plain warm-started
    fit at a large threshold would)."""
    short, _ = _record(200, 1)
    whole, x = _record(400, 1)
    est = SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, shooting_samples=40, support=TORRICELLI)
    est.fit([short], system=two_tanks)
    assert np.count_nonzero(est.coef_) == 4
    est.threshold = 1e3  # every scaled coefficient is below it
    pruned = SimulationErrorSINDyC(**est.get_params()).fit([whole], system=two_tanks, init=est)
    assert np.count_nonzero(pruned.coef_) == 2  # one term per equation left
    refit = est.refit([whole], system=two_tanks)
    assert refit is not est and np.array_equal(refit.coef_ != 0, est.coef_ != 0)
    _check_invariants(refit.surrogate_)
    rmse = float(np.sqrt(np.mean((refit.states_[0][:, 1] - x[:, 1]) ** 2)))
    assert rmse < 0.01 * np.ptp(x[:, 1])
    with pytest.raises(IdentificationError, match="keep_support needs init"):
        SimulationErrorSINDyC(dt_s=DT_S).fit([whole], system=two_tanks, keep_support=True)


def test_with_a_support_the_rank_guard_checks_the_support_not_the_whole_library():
    """Two gated copies of the input sum to the input itself: the library is rank-deficient, a support
    using the gated copies without u is not; one using all three is refused, naming its terms."""
    from sindyc_ev.identification.features import ExpressionFeature

    gate = "0.5*(1 + tanh((h1_v - 3)/0.5))"
    gated = System(
        "gated_tanks",
        states=[("h1_v", "V"), ("h2_v", "V")],
        inputs=[("u_v", "V")],
        rhs=None,
        fit_hints=FitHints(
            product_features=(
                *FEATURES,
                ExpressionFeature(f"u_v*{gate}", name="u_hi"),
                ExpressionFeature(f"u_v*(1 - {gate})", name="u_lo"),
            )
        ),
    )
    tr, _ = _record(200, 1)
    ok = {"h1_v": ("u_hi", "u_lo", "sqrt(h1_v)"), "h2_v": ("sqrt(h1_v)", "sqrt(h2_v)")}
    est = SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, shooting_samples=40, support=ok)
    est.fit([tr], system=gated)
    assert np.count_nonzero(est.coef_) == 5
    bad = dict(ok, h1_v=("u_v", "u_hi", "u_lo", "sqrt(h1_v)"))
    with pytest.raises(IdentificationError, match=r"support\['h1_v'\].*rank-deficient"):
        SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, support=bad).fit([tr], system=gated)
    with pytest.raises(IdentificationError, match="rank-deficient"):  # no support: the library's own guard
        SimulationErrorSINDyC(library="linear+features", dt_s=DT_S).fit([tr], system=gated)
