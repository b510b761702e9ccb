"""Offset-free MPC: a controller on a mismatched model reaches the plant's set point.

The plant is an exothermic CSTR (Arrhenius kinetics, Seborg's parameters) on its stable, low-temperature
branch, defined here and registered nowhere; the prediction models are a linear SINDyC surrogate fitted
to it and the CSTR itself with a 10 % error in the heat of reaction. Target of issue 24: settled within
0.5 % of the set-point step.
"""

import numpy as np
import pytest
from scipy.optimize import fsolve

import sindyc_ev as sv
from sindyc_ev import smath as sm
from sindyc_ev.closed_loop import MeasurementSpec, run_tracking
from sindyc_ev.control.offset_free import (
    OffsetFreeController,
    OffsetFreeCost,
    steady_target,
)
from sindyc_ev.estimation import EstimatorSettings, make_estimator

P = {"q": 100.0, "V": 100.0, "caf": 1.0, "tf": 350.0, "k0": 7.2e10, "er": 8750.0, "dh": 209.2, "ua": 2.092}
DT = 0.1
MEASURED = ("ca_molpl", "temp_k")
NOISE = {"ca_molpl": 1e-3, "temp_k": 0.05}


def rhs(x, u, p):
    r = p["k0"] * sm.exp(-p["er"] / x[1]) * x[0]
    return [
        p["q"] / p["V"] * (p["caf"] - x[0]) - r,
        p["q"] / p["V"] * (p["tf"] - x[1]) + p["dh"] * r + p["ua"] * (u[0] - x[1]),
    ]


cstr = sv.System(
    "cstr",
    states=[("ca_molpl", "mol/l"), ("temp_k", "K")],
    inputs=[("tc_k", "K")],
    rhs=rhs,
    params=P,
    input_bounds={"tc_k": (250.0, 298.0)},
    x0=[0.98, 300.0],
    scales={"ca_molpl": 0.5, "temp_k": 350.0, "tc_k": 300.0},
)
X0 = fsolve(lambda x: cstr.rhs(x, [275.0]), [0.98, 300.0])
T_SET = 318.0
STEP = T_SET - X0[1]


def _record(seed, n=1500):
    u = 284.0 + 13.0 * sv.am_prbs(n - 1, min_dwell=15, seed=seed)
    return sv.simulate(cstr, np.arange(n) * DT, np.array([0.97, 306.0]), inputs=u[:, None])


@pytest.fixture(scope="module")
def linear():
    est = sv.SINDyCEstimator(library="linear", dt_s=DT, window_s=3.0)
    return est.fit([_record(0), _record(1)], validation=[_record(2)], system=cstr).surrogate_


def _track(controller, model, mode=None, estimator="ekf"):
    ref = sv.Reference(np.array([0.0, 2.0, 2.1, 15.0]), {"temp_k": np.array([X0[1], X0[1], T_SET, T_SET])})
    cost = sv.TrackingCost(ref, weights={"temp_k": 1.0})
    if mode is not None:
        cost = OffsetFreeCost(cost, mode)
    ctrl = sv.make_controller(controller, model, cost, sv.MPCSettings(horizon_steps=30, dt_s=DT, tol=1e-7)).setup()
    est = meas = None
    if mode is not None:
        ctrl = OffsetFreeController(ctrl)
        est = make_estimator(estimator, model, MEASURED, EstimatorSettings(dt_s=DT, disturbance=mode, meas_std=NOISE))
        meas = MeasurementSpec(MEASURED, NOISE, seed=0)
    res = run_tracking(ctrl, cstr, X0, progress=False, estimator=est, measurement=meas)
    t, temp = res.trajectory.time_s, res.trajectory.states[:, 1]
    assert res.metrics["fallback_steps"] == 0
    return abs(np.mean(temp[t > 13.0]) - T_SET), res  # mean over the last 2 s: the offset, not the noise


def test_the_learned_linear_model_alone_leaves_an_offset(linear):
    assert linear.is_linear
    offset, _ = _track("qp", linear)
    assert offset > 0.005 * STEP  # what offset-free MPC is for (the target below is not met by chance)


@pytest.mark.parametrize(
    "controller, mode, estimator",
    [("qp", "output", "ekf"), ("qp", "input", "ekf"), ("qp-daqp", "output", "ukf"), ("ltv", "output", "ekf")],
)
def test_a_qp_on_a_learned_linear_model_settles_within_half_a_percent(linear, controller, mode, estimator):
    offset, res = _track(controller, linear, mode, estimator)
    assert offset < 0.005 * STEP, f"{offset:.3g} K from the set point after a {STEP:.3g} K step"
    assert set(res.metrics["estimation_rmse"]) == set(cstr.state_names)
    assert res.metrics["estimation_rmse"]["temp_k"] < 0.2


def test_nmpc_on_a_mismatched_model_is_offset_free():
    wrong = cstr.replace_params({**P, "dh": 0.9 * P["dh"]})
    plain, _ = _track("nmpc", wrong)
    offset, _ = _track("nmpc", wrong, "output")
    assert plain > 0.005 * STEP and offset < 0.005 * STEP


def test_the_steady_target_is_the_models_steady_state():
    x, u = steady_target(cstr, {1: 312.6566}, [280.0], X0)
    np.testing.assert_allclose(cstr.rhs(x, u), 0.0, atol=1e-6)
    fs = fsolve(lambda z: [*cstr.rhs(z[:2], z[2:]), z[1] - 312.6566], [0.95, 312.0, 290.0])
    np.testing.assert_allclose(u, fs[2:], rtol=1e-6)
