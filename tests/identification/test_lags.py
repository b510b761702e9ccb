"""Delay coordinates with known shifts (issue 23, item 3): ``sindyc_ev.identification.lags``."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.errors import DataError, IdentificationError, UsageError
from sindyc_ev.identification.datasets import IdentificationDataset
from sindyc_ev.identification.estimator import SINDyCEstimator
from sindyc_ev.identification.export import load_surrogate, save_surrogate, surrogate_from_dict, surrogate_to_dict
from sindyc_ev.identification.lags import (
    lag_info,
    lag_trajectory,
    lagged_dataset,
    lagged_free_run,
    lagged_system,
    parse_lags,
    shift_map,
)
from sindyc_ev.simulation import Trajectory

#: The simulator's own parameters: y[k+1] = A1 y[k] + A2 y[k-1] + B0 u[k] + B1 u[k-1] + C.
A1, A2, B0, B1, C = 1.2, -0.5, 0.3, 0.15, 0.02
DT_S = 0.5

arx = System("arx", states=[("y_m", "m")], inputs=[("u_n", "N")], rhs=None)
SPEC = f"{__file__}:arx"


def simulate_arx(n, seed):
    """(u, y) of the ARX system above under uniform random inputs, noise-free, from rest."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, n)
    y = np.zeros(n)
    for k in range(1, n - 1):
        y[k + 1] = A1 * y[k] + A2 * y[k - 1] + B0 * u[k] + B1 * u[k - 1] + C
    return u, y


def _traj(n, seed):
    u, y = simulate_arx(n, seed)
    return Trajectory.of(arx, DT_S * np.arange(n), y[:, None], u[:, None])


@pytest.fixture(scope="module")
def fitted():
    lags = parse_lags("y=2,u=2", arx)
    ds = IdentificationDataset("arx", None, DT_S, [("a", _traj(400, 1))], [("b", _traj(200, 2))], [], {}, arx)
    lds = lagged_dataset(ds, lags)
    est = SINDyCEstimator(
        kind="discrete", library="linear", dt_s=DT_S, selection="full", shifts=shift_map(arx, lags)
    ).fit(lds.trajectories("train"), validation=lds.trajectories("validation"), system=lds.system)
    est.surrogate_.info["lags"] = lag_info(arx, lags)
    return est


def test_parse_groups_names_and_defaults():
    two = System("two", states=[("a_m", "m"), ("b_m", "m")], inputs=[("u_n", "N"), ("w_n", "N")], rhs=None)
    assert parse_lags("y=3,u=2", two) == {"a_m": 3, "b_m": 3, "u_n": 2, "w_n": 2}
    assert parse_lags("y=3,b_m=1,w_n=4", two) == {"a_m": 3, "b_m": 1, "u_n": 1, "w_n": 4}  # a name overrides y
    assert parse_lags("a_m=2", two) == {"a_m": 2, "b_m": 1, "u_n": 1, "w_n": 1}


@pytest.mark.parametrize(
    "spec, words",
    [
        ("", "needs entries"),
        ("y3", "is not NAME=N"),
        ("y=0", "integer from 1"),
        ("y=2.5", "integer from 1"),
        ("y=-1", "integer from 1"),
        ("y=x", "integer from 1"),
        ("z_m=2", "neither y, u"),
        ("y=2,y=3", "given twice"),
        ("y=1,u=1", "no delay coordinates"),
        ("y=100000", "integer from 1"),
    ],
)
def test_bad_specs_are_refused_naming_the_flag(spec, words):
    with pytest.raises(UsageError, match="--lags") as err:
        parse_lags(spec, arx)
    assert words in str(err.value)


def test_augmented_state_names_units_and_shifts():
    lags = {"y_m": 3, "u_n": 3}
    aug = lagged_system(arx, lags)
    assert aug.state_names == ("y_m", "y_m_lag1", "y_m_lag2", "u_n_lag1", "u_n_lag2")
    assert aug.state_units == ("m", "m", "m", "N", "N")
    assert shift_map(arx, lags) == {
        "y_m_lag1": "y_m",
        "y_m_lag2": "y_m_lag1",
        "u_n_lag1": "u_n",
        "u_n_lag2": "u_n_lag1",
    }


def test_lag_trajectory_holds_the_delayed_samples():
    tr = _traj(20, 3)
    z = lag_trajectory(tr, arx, {"y_m": 3, "u_n": 2}, DT_S)
    assert z.time_s[0] == tr.time_s[2] and z.time_s.size == 18  # the first 3 samples start the first state
    y, u = tr.states[:, 0], tr.inputs[:, 0]
    assert np.array_equal(z["y_m"], y[2:]) and np.array_equal(z["y_m_lag1"], y[1:-1])
    assert np.array_equal(z["y_m_lag2"], y[:-2]) and np.array_equal(z["u_n_lag1"], u[1:-1])
    assert np.array_equal(z.inputs[:, 0], u[2:])


def test_lag_trajectory_refuses_a_nonuniform_step_and_a_short_record():
    tr = _traj(20, 3)
    t = tr.time_s.copy()
    t[10:] += 0.1
    with pytest.raises(DataError, match="uniform step"):
        lag_trajectory(tr.replace(time_s=t), arx, {"y_m": 2, "u_n": 2}, DT_S)
    with pytest.raises(DataError, match="too few"):
        lag_trajectory(_traj(4, 3), arx, {"y_m": 3, "u_n": 1}, DT_S)


def test_known_arx_system_is_recovered(fitted):
    terms = {tuple(sorted(m.items())): c for c, m in fitted.surrogate_.equation_terms()["y_m"]}
    # the learned row is the increment y[k+1] - y[k]: the y[k] coefficient is A1 - 1
    expected = {
        (): C,
        (("y_m", 1),): A1 - 1.0,
        (("y_m_lag1", 1),): A2,
        (("u_n", 1),): B0,
        (("u_n_lag1", 1),): B1,
    }
    assert set(terms) == set(expected)
    for key, value in expected.items():
        assert terms[key] == pytest.approx(value, rel=1e-6, abs=1e-9)
    assert fitted.surrogate_.learned_state_names == ("y_m",)


def _check_exact_shifts(sur):
    rng = np.random.default_rng(7)
    x, u = rng.normal(size=(50, 3)), rng.normal(size=(50, 1))
    nxt = sur.step(x, u)
    assert np.array_equal(nxt[:, 1], x[:, 0])  # y_m_lag1[k+1] = y_m[k], bit for bit
    assert np.array_equal(nxt[:, 2], u[:, 0])  # u_n_lag1[k+1] = u_n[k]
    f = sur.casadi_step
    for i in range(5):
        sym = np.asarray(f(x[i], u[i])).ravel()
        assert sym[1] == x[i, 0] and sym[2] == u[i, 0]
        assert sym[0] == pytest.approx(nxt[i, 0], rel=1e-12)
    lin = sur.linear_matrices()["discrete"]
    assert np.array_equal(lin["A"][1:], [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert np.array_equal(lin["B"][1:], [[0.0], [1.0]]) and np.array_equal(lin["c"][1:], [0.0, 0.0])
    assert sur.equations()[1:] == [
        "y_m_lag1[k+1] = y_m[k]   (known shift, not learned)",
        "u_n_lag1[k+1] = u_n[k]   (known shift, not learned)",
    ]


def test_shift_rows_are_exact_after_fit_and_after_save_load(fitted, tmp_path):
    _check_exact_shifts(fitted.surrogate_)
    path = save_surrogate(fitted.surrogate_, tmp_path / "s.json")
    back = load_surrogate(path)
    assert back.shifts == {"y_m_lag1": "y_m", "u_n_lag1": "u_n"} and back.learned_state_names == ("y_m",)
    _check_exact_shifts(back)
    assert np.array_equal(back.coef, fitted.surrogate_.coef)


def test_free_run_on_a_raw_record_from_the_initialisation_window(fitted):
    tr = _traj(120, 9)
    x_hat = lagged_free_run(fitted.surrogate_, tr, n_init=2)
    assert x_hat.shape == (120, 3)
    assert np.max(np.abs(x_hat[2:, 0] - tr.states[2:, 0])) < 1e-9  # noise-free ARX: reproduced
    with pytest.raises(UsageError, match="shorter than the surrogate's largest lag"):
        lagged_free_run(fitted.surrogate_, tr, n_init=1)


def test_surrogate_refuses_inconsistent_shifts(fitted):
    data = surrogate_to_dict(fitted.surrogate_)
    for shifts, words in (
        ({"y_m_lag1": "nope", "u_n_lag1": "u_n"}, "neither a state nor an input"),
        ({"y_m_lag1": "y_m"}, "neither learned nor kinematic nor shifted"),
        ({"y_m": "u_n", "y_m_lag1": "y_m", "u_n_lag1": "u_n"}, "also learned"),
    ):
        with pytest.raises(IdentificationError, match=words):
            surrogate_from_dict(dict(data, shifts=shifts))
    with pytest.raises(IdentificationError, match="kind='discrete'"):
        SINDyCEstimator(kind="continuous", shifts={"y_m_lag1": "y_m"}).fit(
            [lag_trajectory(_traj(100, 1), arx, {"y_m": 2, "u_n": 2}, DT_S)],
            system=lagged_system(arx, {"y_m": 2, "u_n": 2}),
        )
