"""The stabilising LQR, the equilibrium input, closed-loop excitation and the open-loop cause messages."""

import numpy as np
import pytest
from scipy import linalg, signal

from sindyc_ev import System
from sindyc_ev.errors import UsageError
from sindyc_ev.signals import departure_cause, excite
from sindyc_ev.stabilised_excitation import (
    ClosedLoopExcitation,
    bryson_weights,
    dlqr,
    equilibrium_input,
    excite_closed_loop,
    lqr,
    zoh,
)
from tests.systems.cartpole import cartpole


@pytest.fixture(scope="module")
def pole():
    return cartpole()


def _lin(system):
    a, b, _ = system.linearize(system.default_x0(), np.zeros(system.n_inputs))
    return a, b


def test_lqr_stabilises_the_upright_pole_and_solves_the_care(pole):
    a, b = _lin(pole)
    assert np.max(np.linalg.eigvals(a).real) > 4.0  # the upright pole is unstable open loop
    q, r = bryson_weights(pole)
    gain = lqr(a, b, q, r)
    assert np.all(np.linalg.eigvals(a - b @ gain.k).real < 0)
    np.testing.assert_allclose(gain.closed_loop_eigenvalues, np.linalg.eigvals(a - b @ gain.k))
    p = gain.p
    residual = a.T @ p + p @ a - p @ b @ np.linalg.solve(r, b.T @ p) + q  # the CARE, written out here
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(p))
    np.testing.assert_allclose(p, linalg.solve_continuous_are(a, b, q, r), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(p, p.T, atol=1e-9 * np.max(np.abs(p)))
    assert np.all(np.linalg.eigvalsh(p) > 0)


def test_dlqr_on_the_zoh_model_solves_the_dare(pole):
    a, b = _lin(pole)
    dt = 0.02
    ad, bd = zoh(a, b, dt)
    ref = signal.cont2discrete((a, b, np.eye(4), np.zeros((4, 1))), dt, method="zoh")
    np.testing.assert_allclose(ad, ref[0], atol=1e-12)
    np.testing.assert_allclose(bd, ref[1], atol=1e-12)
    q, r = bryson_weights(pole)
    gain = dlqr(ad, bd, q, r)
    assert np.all(np.abs(np.linalg.eigvals(ad - bd @ gain.k)) < 1)
    p = gain.p
    residual = ad.T @ p @ ad - p - ad.T @ p @ bd @ np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad) + q
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(p))


def test_lqr_refuses_an_unstabilisable_plant():
    # an unstable mode the input cannot reach
    a, b = np.diag([1.0, -1.0]), np.array([[0.0], [1.0]])
    with pytest.raises(UsageError, match="stabilis"):
        lqr(a, b, np.eye(2), np.eye(1))


def _lag(bias=1.0):
    return System(
        "biased_lag",
        [("x", "")],
        [("u", "")],
        lambda x, u, p: [-x[0] + u[0] - p["bias"]],
        params={"bias": bias},
        input_bounds={"u": (-5.0, 5.0)},
        state_bounds={"x": (-3.0, 3.0)},
    )


def test_equilibrium_input_is_solved_and_a_non_equilibrium_refused():
    # dx/dt = -x + u - 1 = 0 at x = 0.5 needs u = 1.5
    assert equilibrium_input(_lag(), np.array([0.5]))[0] == pytest.approx(1.5, abs=1e-9)
    with pytest.raises(UsageError, match="not an equilibrium"):
        equilibrium_input(_lag(bias=10.0), np.array([0.5]))  # u = 10.5 is beyond the bound 5


def test_closed_loop_run_logs_dither_and_feedback_and_stays_in_bounds(pole):
    traj = excite_closed_loop(pole, "am-prbs", duration_s=12.0, dt_s=0.02, seed=3, amplitude=0.5, min_dwell=2)
    dither, fb = traj["dither_f_n"], traj["feedback_f_n"]
    lo, hi = pole.input_bounds["f_n"]
    # the applied input is the saturated sum, recomputed here from the logged columns
    np.testing.assert_allclose(traj["f_n"][:-1], np.clip(fb + dither, lo, hi)[:-1], atol=1e-12)
    info = traj.metadata["excitation"]["closed_loop"]
    k = np.array(info["gain"])
    np.testing.assert_allclose(fb, -(traj.states - pole.default_x0()) @ k.T.ravel(), atol=1e-9)
    assert info["saturation_share"] == pytest.approx(np.mean(np.abs(fb + dither)[:-1] > hi))
    slo, shi = pole.bounds_arrays("state")
    assert np.all((traj.states >= slo) & (traj.states <= shi))
    assert np.ptp(traj["theta_rad"]) > 0.05  # the dither excites the pole, not only the cart
    assert set(np.round(np.abs(dither[dither != 0]) / 5.0, 6)) != {1.0}  # am-prbs: many levels
    # the same design through excite's design protocol
    again = ClosedLoopExcitation().excite(
        pole, "am-prbs", duration_s=12.0, dt_s=0.02, seed=3, x0=None, amplitude=0.5, min_dwell=2, substeps=10
    )
    np.testing.assert_array_equal(again.states, traj.states)


def test_closed_loop_run_that_leaves_its_bounds_says_what_to_lower(pole):
    with pytest.raises(UsageError, match="closed-loop excitation.*--amplitude"):
        excite_closed_loop(pole, "prbs", duration_s=20.0, dt_s=0.02, seed=0, amplitude=1.0, min_dwell=100)


def test_open_loop_unstable_plant_names_the_cause_and_closed_loop(pole):
    with pytest.raises(UsageError) as err:
        excite(pole, "am-prbs", duration_s=30.0, dt_s=0.02, seed=0, x0=pole.default_x0())
    text = str(err.value)
    assert "unstable equilibrium" in text and "positive real eigenvalue" in text and "--closed-loop" in text
    assert "theta_rad" in text


def test_open_loop_free_integrator_names_it():
    cart = System(
        "cart",
        [("x_m", "m"), ("v_mps", "m/s")],
        [("f_n", "N")],
        lambda x, u, p: [x[1], -x[1] + u[0]],
        input_bounds={"f_n": (-1.0, 1.0)},
        state_bounds={"x_m": (-0.5, 0.5), "v_mps": (-2.0, 2.0)},
    )
    with pytest.raises(UsageError) as err:
        excite(cart, "prbs", duration_s=100.0, dt_s=0.1, seed=0, x0=[0.0, 0.0], min_dwell=30)
    text = str(err.value)
    assert "free integrator" in text and "x_m" in text and "--closed-loop" in text and "--dwell" in text


def test_open_loop_runaway_branch_names_it():
    # stable at x = 0 (eigenvalue -1), runaway beyond x = 1: dx/dt = -x + x³ + u
    runaway = System(
        "runaway",
        [("x", "")],
        [("u", "")],
        lambda x, u, p: [-x[0] + x[0] ** 3 + u[0]],
        input_bounds={"u": (-1.0, 1.0)},
        state_bounds={"x": (-3.0, 3.0)},
    )
    assert "runaway branch" in departure_cause(runaway, [0.0], [0.0])
    with pytest.raises(UsageError, match="runaway branch.*--amplitude"):
        excite(runaway, "prbs", duration_s=60.0, dt_s=0.1, seed=0, x0=[0.0], amplitude=1.0, min_dwell=20)
