"""A user's system through simulate → identify → track with only the names of ``sindyc_ev.__all__``.

The curated top-level API is the supported surface: this file imports nothing else of the package.
"""

import subprocess
import sys

import numpy as np
import pytest

import sindyc_ev as sv

DT = 0.1


def rhs(x, u, p):
    return [x[1], -p["k"] * x[0] - p["c"] * x[1] - p["a"] * x[0] ** 3 + u[0]]


duffing = sv.System(
    "duffing",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=rhs,
    params={"k": 1.0, "c": 0.2, "a": 0.5},
    input_bounds={"f_n": (-2.0, 2.0)},
    state_bounds={"x_m": (-3.0, 3.0)},
    x0=[0.0, 0.0],
)


def _record(seed: int, n: int = 1500) -> "sv.Trajectory":
    t = np.arange(n) * DT
    u = 1.8 * sv.am_prbs(n - 1, min_dwell=10, seed=seed)  # inside the input bounds (±2 N)
    return sv.simulate(duffing, t, duffing.default_x0(), inputs=u[:, None])


@pytest.fixture(scope="module")
def estimator():
    est = sv.SINDyCEstimator(library="poly3", dt_s=DT, window_s=5.0)
    return est.fit([_record(0), _record(1)], validation=[_record(2)], system=duffing)


def test_the_curated_api_is_small_and_lazy():
    assert 15 <= len(sv.__all__) <= 30 and len(set(sv.__all__)) == len(sv.__all__)
    code = (
        "import sys, sindyc_ev; heavy = [m for m in ('casadi', 'pysindy', 'sklearn', 'cvxpy', 'scipy') "
        "if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    for name in sv.__all__:
        assert getattr(sv, name) is not None


def test_identify_finds_the_cubic_spring(estimator):
    sur = estimator.surrogate_
    assert isinstance(sur, sv.Surrogate) and sur.state_names == ("x_m", "v_mps")
    x, u = np.array([[0.5, -0.2], [1.5, 0.7]]), np.array([[0.3], [-1.0]])
    np.testing.assert_allclose(sur.rhs(x, u), duffing.rhs(x, u), rtol=1e-2, atol=1e-3)
    assert estimator.score(_record(3)) > 0.99


def test_save_and_load_give_the_same_model(estimator, tmp_path):
    path = sv.save_surrogate(estimator.surrogate_, tmp_path / "surrogate.json")
    back = sv.load_surrogate(path)
    x, u = np.array([[0.2, 0.1]]), np.array([[0.5]])
    np.testing.assert_array_equal(back.rhs(x, u), estimator.surrogate_.rhs(x, u))


@pytest.mark.parametrize("name", ["nmpc", "ltv"])
def test_track_a_set_point_with_the_identified_model(estimator, name):
    reference = sv.Reference(np.array([0.0, 3.0, 3.1, 12.0]), {"x_m": np.array([0.0, 0.0, 1.0, 1.0])})
    cost = sv.TrackingCost(reference, weights={"x": 1.0, "v": 0.1})
    model = duffing if name == "nmpc" else estimator.surrogate_
    controller = sv.make_controller(name, model, cost, sv.MPCSettings(horizon_steps=20, dt_s=DT))
    controller.setup()
    result = sv.run_tracking(controller, duffing, progress=False)
    assert isinstance(result, sv.ClosedLoopResult)
    x = result.trajectory.states[:, 0]
    t = result.trajectory.time_s
    assert result.metrics["fallback_steps"] == 0 and result.metrics["constraint_violations"] == 0
    # settled at the set point over the last 3 s (the true plant, not the model)
    assert np.max(np.abs(x[t > 9.0] - 1.0)) < 0.02
