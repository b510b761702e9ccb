"""The closed loop from measurements: plant noise, estimator calls and failures, logged estimates."""

import numpy as np

from sindyc_ev import System
from sindyc_ev.closed_loop import MeasurementSpec, simulate_closed_loop
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.estimation import EstimatorSettings
from sindyc_ev.estimation.ekf import EKF

DT = 0.1
walker = System(
    "walker",
    states=[("x_m", "m"), ("y_m", "m")],
    inputs=[("f_n", "N")],
    rhs=lambda x, u, p: [0.0 * x[0] + u[0], 0.0 * x[1]],
)


class Hold(Controller):
    """Applies 0 and remembers what it was told."""

    name = "hold"

    def __init__(self, model):
        super().__init__(model, None)
        self.seen = []

    def _build(self):
        pass

    def _solve(self, x, t_s):
        self.seen.append(x.copy())
        return np.zeros(1), StepRecord(t_s, True, "ok", 0, 0.0, np.tile(x, (2, 1)), np.zeros((1, 1)))


class FlakyEKF(EKF):
    """An EKF whose third update raises."""

    calls = 0

    def _update(self, y, u):
        self.calls += 1
        if self.calls == 3:
            raise FloatingPointError("injected")
        super()._update(y, u)


def test_process_noise_is_a_random_walk_of_the_stated_sigma():
    t = DT * np.arange(801)
    spec = MeasurementSpec(("x_m",), process_std={"y_m": 0.02}, seed=4)
    trace = simulate_closed_loop(Hold(walker).setup(), walker, t, np.zeros(2), progress=False, measurement=spec)
    steps = np.diff(trace.trajectory.states, axis=0)
    np.testing.assert_allclose(steps[:, 0], 0.0, atol=1e-15)  # no noise on x_m
    assert abs(steps[:, 1].std() / 0.02 - 1.0) < 0.1 and abs(steps[:, 1].mean()) < 0.005
    assert trace.estimates is None  # no estimator: nothing estimated, the state fed back


def test_the_controller_gets_the_estimate_and_a_failed_update_falls_back():
    ctrl = Hold(walker).setup()
    est = FlakyEKF(walker, ["x_m"], EstimatorSettings(dt_s=DT, meas_std={"x_m": 0.1}))
    t = DT * np.arange(11)
    x0 = np.array([1.0, 2.0])
    trace = simulate_closed_loop(
        ctrl, walker, t, x0, progress=False, estimator=est, measurement=MeasurementSpec(("x_m",), {"x_m": 0.1}, seed=1)
    )
    assert trace.estimator_failures == 1 and trace.log.view("fallback").tolist().count(True) == 1
    assert trace.log.records[2].status == "no valid measurement"
    assert len(ctrl.seen) == 9  # the step without an estimate did not call the controller
    # the unmeasured y_m keeps its initial estimate (x0): nothing observes it
    np.testing.assert_allclose([s[1] for s in ctrl.seen], 2.0)
    # what the controller saw is what was logged
    np.testing.assert_allclose(ctrl.seen[0], trace.estimates[0])
    assert trace.estimate_names == ("x_m", "y_m")
    assert np.all(np.isfinite(trace.estimates[[0, 1, 3, 10]]))


def test_a_declared_output_is_what_the_plant_measures():
    from sindyc_ev import smath as sm

    pend = System(
        "pend",
        states=[("theta_rad", "rad"), ("omega_radps", "rad/s")],
        inputs=[("tau_n", "N")],
        rhs=lambda x, u, p: [x[1], -9.81 * sm.sin(x[0]) - 0.3 * x[1] + u[0]],
        outputs=[("tip_x_m", "m")],
        output_fn=lambda x, u, p: [sm.sin(x[0])],
    )
    spec = MeasurementSpec(("tip_x_m",), {"tip_x_m": 0.001}, seed=2)
    names, measure, _ = spec.sensor(pend)
    x = np.array([0.4, -1.0])
    ys = np.array([measure(x, np.zeros(1), np.random.default_rng(k))[0] for k in range(400)])
    assert names == ("tip_x_m",) and abs(ys.mean() - np.sin(0.4)) < 2e-4 and abs(ys.std() - 0.001) < 2e-4
    ctrl = Hold(pend).setup()
    est = EKF(pend, ["tip_x_m"], EstimatorSettings(dt_s=0.05, meas_std={"tip_x_m": 0.001})).reset([0.1, 0.5])
    trace = simulate_closed_loop(
        ctrl, pend, 0.05 * np.arange(121), np.array([0.4, 0.0]), progress=False, estimator=est, measurement=spec
    )
    err = trace.estimates[60:] - trace.trajectory.states[60:]
    assert np.abs(err).max() < 0.02  # the swinging pendulum's angle and rate, from the tip's position alone
