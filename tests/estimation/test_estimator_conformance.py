"""Every registered estimator agrees with a textbook Kalman filter on a linear system.

The Kalman filter here is written in numpy on the exact discretisation (matrix exponential) of the
continuous system, independently of the estimators' CasADi machinery (RK4 steps, AD Jacobians).
"""

import numpy as np
import pytest
from scipy.linalg import expm

from sindyc_ev import System
from sindyc_ev.estimation import ESTIMATORS, EstimatorSettings, make_estimator

A = np.array([[0.0, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.0]])
DT = 0.1
osc = System(
    "osc",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=lambda x, u, p: [x[1], -2.0 * x[0] - 0.3 * x[1] + u[0]],
    substeps=20,
)


def discretise():
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2:] = A, B
    e = expm(m * DT)
    return e[:2, :2], e[:2, 2:]


def kalman_filter(ys, us, x0, P0, Q, R, C):
    """Filtered estimates x̂[k|k] of the textbook Kalman filter."""
    Ad, Bd = discretise()
    x, P, out = x0.copy(), P0.copy(), []
    for k, y in enumerate(ys):
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x)
        P = (np.eye(2) - K @ C) @ P
        out.append(x.copy())
        x = Ad @ x + Bd @ us[k]
        P = Ad @ P @ Ad.T + Q
    return np.array(out)


def simulate(n, seed=3):
    Ad, Bd = discretise()
    rng = np.random.default_rng(seed)
    us = np.sin(0.3 * np.arange(n))[:, None]
    x, ys = np.array([1.0, 0.0]), []
    for k in range(n):
        ys.append(np.array([x[0] + 0.05 * rng.standard_normal()]))
        x = Ad @ x + Bd @ us[k] + 0.01 * rng.standard_normal(2)
    return np.array(ys), us


@pytest.mark.parametrize("name", ESTIMATORS.names())
def test_every_estimator_is_the_kalman_filter_on_a_linear_system(name):
    settings = EstimatorSettings(
        dt_s=DT, meas_std={"x_m": 0.05}, process_std={"x_m": 0.01, "v_mps": 0.01}, mhe_horizon=5
    )
    est = make_estimator(name, osc, ["x_m"], settings)
    x0, P0 = np.array([0.5, 0.3]), np.diag([0.4, 0.9])
    est.reset(x0, P0)
    ys, us = simulate(40)
    got = []
    for y, u in zip(ys, us):
        got.append(est.update(y, u))
        est.predict(u)
    ref = kalman_filter(ys, us, x0, P0, np.diag([1e-4, 1e-4]), np.array([[0.05**2]]), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(np.array(got), ref, rtol=0, atol=1e-6)
    assert abs(ref[-1, 1]) > 0.05  # the velocity, never measured, is estimated (not trivially zero)
    if name == "mhe":
        assert est.failed_updates == 0


def test_the_kalman_covariance_is_the_ekfs():
    settings = EstimatorSettings(dt_s=DT, meas_std={"x_m": 0.05}, process_std={"x_m": 0.01, "v_mps": 0.01})
    ekf = make_estimator("ekf", osc, ["x_m"], settings).reset([0.0, 0.0], np.eye(2))
    Ad, _ = discretise()
    P = np.eye(2)
    C, R, Q = np.array([[1.0, 0.0]]), np.array([[0.05**2]]), 1e-4 * np.eye(2)
    for _ in range(5):
        ekf.update([0.1], [0.0])
        ekf.predict([0.0])
        K = P @ C.T / (C @ P @ C.T + R)
        P = Ad @ ((np.eye(2) - K @ C) @ P) @ Ad.T + Q
    np.testing.assert_allclose(ekf.P, P, rtol=1e-6, atol=1e-12)
