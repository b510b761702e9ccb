import numpy as np
import pytest

from sindyc_ev.errors import DataError
from sindyc_ev.ev.models import MODEL_NAMES, make_model
from sindyc_ev.simulation import Trajectory, casadi_rk4_step, simulate


def _inputs(model, n, seed=0):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0, 3000, n)
    acc = np.where(np.arange(n) % 40 < 25, f, 0.0)
    brk = np.where(np.arange(n) % 40 >= 25, f, 0.0)
    cols = [acc, brk] + ([rng.uniform(0, 1000, n)] if model.has_temperature else [])
    return np.column_stack(cols)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_rk4_agrees_with_adaptive(name):
    model = make_model(name)
    t = np.arange(0.0, 201.0)
    u = _inputs(model, 200)
    a = simulate(model, t, model.default_x0(), inputs=u, method="rk4", substeps=10)
    b = simulate(model, t, model.default_x0(), inputs=u, method="adaptive", rtol=1e-10, atol=1e-10)
    scale = np.ptp(b.states, axis=0) + 1e-12
    assert np.max(np.abs(a.states - b.states) / scale) < 1e-6


def test_numpy_and_casadi_rk4_steps_agree():
    model = make_model("thermal-rbatt")
    step = casadi_rk4_step(model.casadi_rhs, 1.0, 10)
    rng = np.random.default_rng(3)
    x = np.column_stack(
        [rng.uniform(0, 1e3, 20), rng.uniform(0, 40, 20), rng.uniform(30, 100, 20), rng.uniform(10, 40, 20)]
    )
    u = _inputs(model, 20, 4)
    batch = model.step(x, u, 1.0, 10)  # the public step: vectorised over the batch
    for i in range(20):
        np.testing.assert_allclose(np.array(step(x[i], u[i])).ravel(), batch[i], rtol=1e-13, atol=1e-11)


def test_zero_order_hold_and_last_row():
    model = make_model("general")
    u = _inputs(model, 10)
    traj = simulate(model, np.arange(11.0), model.default_x0(), inputs=u)
    np.testing.assert_array_equal(traj.inputs[:-1], u)
    np.testing.assert_array_equal(traj.inputs[-1], u[-1])
    # a policy gives the same as the array
    traj2 = simulate(model, np.arange(11.0), model.default_x0(), policy=lambda t, x: u[int(t)])
    np.testing.assert_array_equal(traj.states, traj2.states)


def test_named_columns_and_csv_roundtrip(tmp_path):
    model = make_model("thermal")
    traj = simulate(model, np.arange(21.0), model.default_x0(), inputs=_inputs(model, 20))
    assert traj.columns == ("t_s", "s_m", "v_mps", "soc_pct", "f_acc_n", "f_brake_n", "temp_c", "p_cool_w")
    path = traj.to_csv(tmp_path / "t.csv")
    assert path.read_text().splitlines()[0] == ",".join(traj.columns)
    back = Trajectory.from_csv(path, model)
    np.testing.assert_allclose(back.states, traj.states, rtol=1e-9)
    with pytest.raises(KeyError, match="available"):
        traj["speed"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"inputs": np.zeros((5, 2))}, "inputs must have shape"),
        ({"inputs": np.full((10, 2), np.nan)}, "NaN"),
        ({}, "exactly one"),
        ({"inputs": np.zeros((10, 2)), "method": "euler"}, "method"),
        ({"inputs": np.zeros((10, 2)), "substeps": 0}, "substeps"),
    ],
)
def test_bad_arguments(kwargs, match):
    model = make_model("general")
    with pytest.raises(ValueError, match=match):
        simulate(model, np.arange(11.0), model.default_x0(), **kwargs)


def test_bad_grid_and_x0():
    model = make_model("general")
    with pytest.raises(ValueError, match="strictly increasing"):
        simulate(model, [0.0, 2.0, 1.0], model.default_x0(), inputs=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="x0 must have shape"):
        simulate(model, [0.0, 1.0], np.zeros(4), inputs=np.zeros((1, 2)))


def test_the_old_argument_order_fails_loudly():
    """simulate(model, time_s, x0, inputs): x0 given first is refused with the order, never run."""
    model = make_model("general")
    t = np.arange(11.0)
    with pytest.raises(DataError, match=r"simulate\(model, time_s, x0, inputs\)"):
        simulate(model, model.default_x0(), t, inputs=np.zeros((10, 2)))


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_simulate_steps_as_step_plant_does_to_the_bit(name):
    """simulate's loop (its PlantStepper on bound buffers, the power check on one sample) gives the states of
    step_plant called interval by interval, bit for bit, on a non-uniform grid and under a feedback policy."""
    from sindyc_ev.simulation import step_plant

    model = make_model(name)
    rng = np.random.default_rng(1)
    t = np.cumsum(np.r_[0.0, rng.choice([0.5, 1.0, 1.5], 40)])
    u = np.zeros((t.size - 1, model.n_inputs))
    u[:, 0] = rng.uniform(0.0, 2500.0, t.size - 1)
    x0 = model.default_x0()
    for traj in (
        simulate(model, t, x0, u),
        simulate(model, t, x0, policy=lambda tk, x: u[int(np.searchsorted(t, tk))]),
    ):
        x = x0.copy()
        for k in range(t.size - 1):
            x = step_plant(model, x, u[k], t[k + 1] - t[k], 10)
            assert traj.states[k + 1].tobytes() == x.tobytes(), k


def test_simulate_steps_a_discrete_map_as_step_plant_does():
    from sindyc_ev.simulation import step_plant
    from sindyc_ev.system import System

    sys_ = System(
        "logistic", states=[("x", "1")], inputs=[("r", "1")], rhs=lambda x, u, p: [u[0] * x[0] * (1 - x[0])],
        kind="discrete", dt_s=0.5,
    )  # fmt: skip
    t = 0.5 * np.arange(30)
    u = np.full((29, 1), 3.7)
    traj = simulate(sys_, t, [0.3], u)
    x = np.array([0.3])
    for k in range(29):
        x = step_plant(sys_, x, u[k], 0.5, 10)
        assert traj.states[k + 1].tobytes() == x.tobytes()
