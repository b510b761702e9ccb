"""Estimators on nonlinear systems, with declared outputs, disturbance models and bounds."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev import smath as sm
from sindyc_ev.errors import ParameterError, UsageError
from sindyc_ev.estimation import (
    ESTIMATORS,
    EstimationModel,
    EstimatorSettings,
    make_estimator,
)

DT = 0.05


def _pend(x, u, p):
    return [x[1], -9.81 * sm.sin(x[0]) - 0.2 * x[1] + u[0]]


pendulum = System(
    "pendulum",
    states=[("theta_rad", "rad"), ("omega_radps", "rad/s")],
    inputs=[("tau_n", "N")],
    rhs=_pend,
    outputs=[("tip_x_m", "m")],
    output_fn=lambda x, u, p: [sm.sin(x[0])],
)


def _run(est, plant, n, y_of, seed=0, u_of=lambda k: np.array([0.5 * np.sin(0.1 * k)])):
    rng = np.random.default_rng(seed)
    x = np.array([0.6, 0.0])
    err = []
    for k in range(n):
        u = u_of(k)
        xh = est.update(y_of(x) + 0.01 * rng.standard_normal(), u)
        err.append(xh - x)
        est.predict(u)
        x = plant.step(x, u, dt_s=DT)
    return np.array(err)


@pytest.mark.parametrize("name", ESTIMATORS.names())
def test_a_declared_output_observes_the_pendulum(name):
    est = make_estimator(
        name, pendulum, ["tip_x_m"], EstimatorSettings(dt_s=DT, meas_std={"tip_x_m": 0.01}, mhe_horizon=8)
    )
    est.reset([0.2, 1.0])  # wrong angle and velocity
    err = _run(est, pendulum, 200, lambda x: pendulum.output(x, np.zeros(1))["tip_x_m"])
    assert np.abs(err[0]).max() > 0.3  # it started wrong ...
    assert np.sqrt(np.mean(err[-100:] ** 2, axis=0)).max() < 0.03  # ... and found the state


@pytest.mark.parametrize("name", ESTIMATORS.names())
def test_an_output_disturbance_learns_a_sensor_bias(name):
    est = make_estimator(
        name,
        pendulum,
        ["theta_rad"],
        EstimatorSettings(dt_s=DT, meas_std={"theta_rad": 0.01}, disturbance="output", mhe_horizon=8),
    )
    est.reset([0.6, 0.0])
    bias = 0.15
    err = _run(est, pendulum, 300, lambda x: x[0] + bias)
    assert est.emodel.names == ("theta_rad", "omega_radps", "d_theta_rad")
    assert abs(est.disturbance[0] - bias) < 0.03
    assert np.abs(err[-50:, 0]).max() < 0.05


def test_an_input_disturbance_learns_a_constant_torque():
    plant = System(
        "pendulum_pushed",
        states=[("theta_rad", "rad"), ("omega_radps", "rad/s")],
        inputs=[("tau_n", "N")],
        rhs=lambda x, u, p: _pend(x, [u[0] + 1.0], p),
    )
    est = make_estimator(
        "ekf", pendulum, ["theta_rad"], EstimatorSettings(dt_s=DT, disturbance="input", meas_std={"theta_rad": 0.01})
    )
    est.reset([0.6, 0.0])
    _run(est, plant, 400, lambda x: x[0])
    assert abs(est.disturbance[0] - 1.0) < 0.1


def test_mhe_keeps_its_bounds():
    tank = System(
        "tank",
        states=[("h_m", "m")],
        inputs=[("q_m3ps", "m^3/s")],
        rhs=lambda x, u, p: [u[0] - 0.5 * x[0]],
        state_bounds={"h_m": (0.0, 2.0)},
    )
    est = make_estimator("mhe", tank, ["h_m"], EstimatorSettings(dt_s=0.1, meas_std={"h_m": 0.2}, mhe_horizon=5))
    est.reset([0.05])
    rng = np.random.default_rng(1)
    lows = []
    for _ in range(30):
        lows.append(est.update([0.01 - abs(0.3 * rng.standard_normal())], [0.0])[0])  # readings below 0
        est.predict([0.0])
    assert min(lows) >= -1e-8 and est.failed_updates == 0
    ekf = make_estimator("ekf", tank, ["h_m"], EstimatorSettings(dt_s=0.1, meas_std={"h_m": 0.2})).reset([0.05])
    assert ekf.update([-0.5], [0.0])[0] == 0.0  # the EKF's estimate is clipped onto the bound


def test_bad_settings_and_names_are_refused():
    with pytest.raises(ParameterError):
        EstimatorSettings(meas_std={"x": -1.0})
    with pytest.raises(ParameterError):
        EstimatorSettings(disturbance="state")
    with pytest.raises(UsageError, match="neither a declared output nor a state"):
        EstimationModel(pendulum, ["speed"], dt_s=0.1)
    est = make_estimator("ukf", pendulum, ["theta"], EstimatorSettings(dt_s=0.1))
    assert est.emodel.measured == ("theta_rad",)
    with pytest.raises(UsageError, match="reset"):
        est.update([0.0], [0.0])


def test_the_noise_covariances_follow_the_settings():
    s = EstimatorSettings(
        dt_s=DT, disturbance="output", meas_std={"theta_rad": 0.02}, process_std={"omega_radps": 0.003}
    )
    est = make_estimator("ekf", pendulum, ["theta_rad"], s)
    np.testing.assert_allclose(np.diag(est.R), [0.02**2])
    # theta: the default 1e-3 of its scale (1); omega as named; the disturbance: 0.3 of the measurement's σ
    np.testing.assert_allclose(np.diag(est.Q), [1e-6, 0.003**2, (0.3 * 0.02) ** 2])
    named = make_estimator(
        "ekf",
        pendulum,
        ["theta_rad"],
        EstimatorSettings(dt_s=DT, disturbance="output", process_std={"d_theta_rad": 0.5}),
    )
    assert named.Q[2, 2] == 0.25
    with pytest.raises(UsageError, match="not a state or disturbance"):
        make_estimator("ekf", pendulum, ["theta_rad"], EstimatorSettings(process_std={"d_omega_radps": 0.1}))


def test_an_mhe_step_ipopt_fails_is_the_ekf_correction_and_counted(monkeypatch):
    s = EstimatorSettings(dt_s=DT, meas_std={"tip_x_m": 0.01}, mhe_horizon=4)
    mhe = make_estimator("mhe", pendulum, ["tip_x_m"], s).reset([0.2, 1.0])
    ekf = make_estimator("ekf", pendulum, ["tip_x_m"], s).reset([0.2, 1.0])
    for u in ([0.0], [0.3]):
        for est in (mhe, ekf):
            est.update([0.5], u)
            est.predict(u)
    assert mhe.failed_updates == 0 and mhe.last_status == "Solve_Succeeded"
    monkeypatch.setattr(mhe, "_solver", lambda length: _failing)  # IPOPT stops at its iteration limit
    z_prior = mhe.z.copy()
    ekf.reset(z_prior, mhe.P.copy())
    np.testing.assert_allclose(mhe.update([0.4], [0.0]), ekf.update([0.4], [0.0]), rtol=1e-12)
    assert mhe.failed_updates == 1 and mhe.last_status == "Maximum_Iterations_Exceeded"


class _Failing:
    def __call__(self, **kw):
        return {"x": kw["x0"]}

    def stats(self):
        return {"success": False, "return_status": "Maximum_Iterations_Exceeded"}


_failing = _Failing()
