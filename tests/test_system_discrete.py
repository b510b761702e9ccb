"""Discrete-time systems (``System(kind="discrete", dt_s=...)``, the function is the step map) and the
layout of measured disturbances: simulation, linearisation, identification and every controller on the map."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.closed_loop import run_tracking
from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost
from sindyc_ev.control.qp import DAQPMPC, LTVMPC, OSQPMPC
from sindyc_ev.control.qp.assembly import discrete_affine
from sindyc_ev.errors import DataError, SystemDefinitionError
from sindyc_ev.simulation import simulate

DT = 0.1
K, C = 1.0, 0.5


def _msd_map(x, u, p):
    """Mass-spring-damper, explicit Euler at DT: x[k+1] from x[k], u[k] (force, then the measured load)."""
    return [x[0] + DT * x[1], x[1] + DT * (-p["k"] * x[0] - p["c"] * x[1] + u[0] + u[1])]


msd = System(
    "msd_discrete",
    [("x_m", "m"), ("v_mps", "m/s")],
    [("f_n", "N")],
    _msd_map,
    {"k": K, "c": C},
    input_bounds={"f_n": (-5.0, 5.0)},
    kind="discrete",
    dt_s=DT,
    disturbances=[("load_n", "N")],
)


def _logistic_map(x, u, p):
    return [p["r"] * x[0] * (1.0 - x[0]) + u[0]]


logistic = System(
    "logistic",
    [("n", "")],
    [("stock", "")],
    _logistic_map,
    {"r": 2.8},
    input_bounds={"stock": (-0.2, 0.2)},
    state_bounds={"n": (0.0, 1.0)},
    x0=[0.2],
    kind="discrete",
    dt_s=1.0,
)


def _iterate(f, p, x0, u):
    """The map applied by hand, one plain Python call per step."""
    xs = [list(map(float, x0))]
    for uk in u:
        xs.append([float(v) for v in f(np.array(xs[-1]), np.asarray(uk), p)])
    return np.array(xs)


def test_layouts_put_disturbances_after_the_controls():
    assert msd.kind == "discrete" and msd.dt_s == DT
    assert msd.inputs.names == ("f_n", "load_n")
    assert msd.controls.names == ("f_n",)
    assert msd.disturbance_names == ("load_n",) and msd.n_disturbances == 1
    assert msd.disturbance_index.tolist() == [1]
    assert "measured disturbances: load_n [N]" in msd.describe()
    assert logistic.n_disturbances == 0 and logistic.controls.names == ("stock",)


def test_simulate_is_the_map_iterated():
    t = np.arange(0.0, 3.0 + 1e-9, DT)
    rng = np.random.default_rng(0)
    u = np.column_stack([rng.uniform(-5, 5, t.size - 1), rng.uniform(-1, 1, t.size - 1)])
    traj = simulate(msd, t, [1.0, -0.5], u)
    np.testing.assert_allclose(traj.states, _iterate(_msd_map, msd.params, [1.0, -0.5], u), rtol=0, atol=1e-12)
    assert traj.metadata["substeps"] is None  # nothing is integrated
    tl = np.arange(0.0, 30.0 + 1e-9, 1.0)
    ul = 0.1 * np.sin(tl[:-1])[:, None]
    trl = simulate(logistic, tl, [0.2], ul)
    np.testing.assert_allclose(trl.states, _iterate(_logistic_map, logistic.params, [0.2], ul), rtol=0, atol=1e-12)


def test_numpy_and_casadi_maps_agree():
    x, u = np.array([0.3, -1.2]), np.array([2.0, -0.7])
    by_hand = np.array(_msd_map(x, u, msd.params))
    np.testing.assert_allclose(msd.step(x, u), by_hand, atol=1e-14)
    np.testing.assert_allclose(np.asarray(msd.casadi_step(x, u)).ravel(), by_hand, atol=1e-14)


def test_simulate_refuses_another_step_and_integration():
    with pytest.raises(DataError, match="discrete system of step 0.1 s, but time_s steps 0.2 s"):
        simulate(msd, np.arange(0.0, 2.0, 0.2), [0.0, 0.0], np.zeros((9, 2)))
    t = np.arange(0.0, 1.0 + 1e-9, DT)
    with pytest.raises(DataError, match="nothing to integrate"):
        simulate(msd, t, [0.0, 0.0], np.zeros((t.size - 1, 2)), method="adaptive")
    with pytest.raises(SystemDefinitionError, match="cannot step 0.2 s"):
        msd.step(np.zeros(2), np.zeros(2), dt_s=0.2)


def test_definition_errors():
    with pytest.raises(SystemDefinitionError, match="needs dt_s"):
        System("m", [("x", "")], [("u", "")], lambda x, u, p: [x[0] + u[0]], kind="discrete")
    with pytest.raises(SystemDefinitionError, match="kind must be"):
        System("m", [("x", "")], [("u", "")], lambda x, u, p: [u[0]], kind="hybrid")
    with pytest.raises(SystemDefinitionError, match="unique"):
        System("m", [("x", "")], [("u", "")], lambda x, u, p: [u[0]], disturbances=[("u", "")])


def test_qp_linearisation_is_the_jacobian_of_the_map():
    a, b, c = discrete_affine(msd, np.array([0.4, 0.1]), np.array([1.0, 0.5]), DT)
    np.testing.assert_allclose(a, [[1.0, DT], [-K * DT, 1.0 - C * DT]], atol=1e-14)
    np.testing.assert_allclose(b, [[0.0, 0.0], [DT, DT]], atol=1e-14)
    np.testing.assert_allclose(c, 0.0, atol=1e-14)  # the map is linear


def _reference(duration_s=8.0):
    t = np.arange(0.0, duration_s + 1e-9, DT)
    return Reference(t, {"x_m": np.where(t > 0.5, 1.0, 0.0), "load_n": np.where(t > 4.0, -1.5, 0.0)})


@pytest.mark.parametrize("cls", [NMPC, OSQPMPC, DAQPMPC, LTVMPC], ids=["nmpc", "qp-osqp", "qp-daqp", "ltv"])
def test_controllers_track_on_the_map(cls):
    ref = _reference()
    ctrl = cls(msd, TrackingCost(ref), MPCSettings(horizon_steps=20, dt_s=DT)).setup()
    res = run_tracking(ctrl, msd, progress=False)
    x = res.trajectory["x_m"]
    assert res.metrics["fallback_steps"] == 0
    # settled on the set point before and after the load step (the controller counters the load)
    assert abs(x[np.searchsorted(res.trajectory.time_s, 3.9)] - 1.0) < 1e-2
    assert abs(x[-1] - 1.0) < 1e-2
    assert res.metrics["tracking_rmse"]["x_m"] < 0.1


def test_nmpc_predicts_with_the_map_itself():
    ctrl = NMPC(msd, TrackingCost(_reference()), MPCSettings(horizon_steps=15, dt_s=DT)).setup()
    _, rec = ctrl.step(np.array([0.2, 0.0]), 1.0)
    assert rec.success
    xs, us = rec.predicted_states, rec.predicted_inputs
    by_hand = np.array([_msd_map(xs[k], us[k], msd.params) for k in range(len(us))])
    np.testing.assert_allclose(xs[1:], by_hand, atol=1e-7)  # no RK4: the map's own steps


def test_controller_refuses_another_step():
    with pytest.raises(SystemDefinitionError, match="cannot step 0.2 s"):
        NMPC(msd, TrackingCost(_reference()), MPCSettings(horizon_steps=10, dt_s=0.2)).setup()


def test_discrete_surrogate_learns_the_disturbance_as_a_regressor(tmp_path):
    from sindyc_ev.identification.datasets import generate_dataset
    from sindyc_ev.identification.estimator import SINDyCEstimator
    from sindyc_ev.identification.export import load_surrogate, save_surrogate

    plant = System(
        "msd_id",
        [("x_m", "m"), ("v_mps", "m/s")],
        [("f_n", "N")],
        _msd_map,
        {"k": K, "c": C},
        input_bounds={"f_n": (-2.0, 2.0), "load_n": (-1.0, 1.0)},
        state_bounds={"x_m": (-20.0, 20.0), "v_mps": (-20.0, 20.0)},
        kind="discrete",
        dt_s=DT,
        disturbances=[("load_n", "N")],
    )
    ds = generate_dataset(plant, seed=1, dt_s=DT, n_train=2, duration_s=40.0)
    train = ds.trajectories("train")
    assert "load_n" in train[0].input_names and np.ptp(train[0]["load_n"]) > 0.5  # excited
    est = SINDyCEstimator(library="linear", kind="discrete", dt_s=DT)
    est.fit(train, validation=ds.trajectories("validation"), system=plant)
    sur = est.surrogate_
    assert sur.kind == "discrete" and sur.disturbance_names == ("load_n",)
    x, u = np.array([0.5, -0.3]), np.array([1.0, 0.4])
    np.testing.assert_allclose(sur.step(x, u), _msd_map(x, u, plant.params), atol=1e-6)
    back = load_surrogate(save_surrogate(sur, tmp_path / "s.json"))
    assert back.disturbance_names == ("load_n",)
