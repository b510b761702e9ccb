"""Measured disturbances in closed loop: the plant meets the true values, the controller previews them
over its horizon and never optimises them, and previewing tracks better than holding or ignoring them
(measured on the true plant)."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.closed_loop import reference_disturbance, run_tracking, simulate_closed_loop, time_grid
from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost
from sindyc_ev.control.qp import LTVMPC, OSQPMPC
from sindyc_ev.errors import DataError, ParameterError, UsageError

DT = 0.5
SET_POINT_C = 20.0


def _room(x, u, p):
    """A heated room: dT/dt = −a (T − T_amb) + b P; u = (heater power, then the ambient temperature)."""
    return [-p["a"] * (x[0] - u[1]) + p["b"] * u[0]]


# 250 W holds 20 °C down to 12.5 °C outside: a cold spell of −10 °C cannot be compensated when it comes,
# only by heating ahead of it — what a preview allows
room = System(
    "room",
    [("temp_c", "degC")],
    [("heat_w", "W")],
    _room,
    {"a": 0.1, "b": 0.01},
    input_bounds={"heat_w": (0.0, 250.0)},
    state_bounds={"temp_c": (-20.0, 60.0)},
    x0=[SET_POINT_C],
    disturbances=[("t_amb_c", "degC")],
)

T = np.arange(0.0, 60.0 + 1e-9, DT)
AMBIENT = np.where((T > 20.0) & (T < 40.0), -10.0, 10.0)
REF = Reference(T, {"temp_c": np.full(T.size, SET_POINT_C), "t_amb_c": AMBIENT})
#: What a controller that ignores the disturbance believes: the nominal ambient throughout
IGNORED = Reference(T, {"temp_c": np.full(T.size, SET_POINT_C), "t_amb_c": np.full(T.size, 10.0)})
WEIGHTS = {"temp_c": 1.0, "heat_w": 1e-9}
SETTINGS = MPCSettings(horizon_steps=20, dt_s=DT)


def _rmse(states):
    return float(np.sqrt(np.mean((states[1:, 0] - SET_POINT_C) ** 2)))


def _run(cls, reference, preview=True):
    ctrl = cls(room, TrackingCost(reference, weights=WEIGHTS, preview_disturbances=preview), SETTINGS).setup()
    # the plant meets the true ambient whatever the controller was told
    trace = simulate_closed_loop(
        ctrl,
        room,
        time_grid(0.0, 60.0, None, DT),
        room.x0,
        disturbance=reference_disturbance(room, REF),
        progress=False,
    )
    assert int(trace.log.view("fallback").sum()) == 0
    return trace


@pytest.mark.parametrize("cls", [NMPC, LTVMPC, OSQPMPC], ids=["nmpc", "ltv", "qp-osqp"])
def test_preview_tracks_better_than_holding_or_ignoring(cls):
    preview = _rmse(_run(cls, REF).trajectory.states)
    held = _rmse(_run(cls, REF, preview=False).trajectory.states)
    ignored = _rmse(_run(cls, IGNORED).trajectory.states)
    # measured (NMPC): 1.56 K previewing, 1.81 K holding the value measured now, 1.95 K ignoring it
    assert preview < 0.92 * held
    assert preview < 0.9 * ignored


def test_plant_meets_and_logs_the_true_disturbance():
    trace = _run(NMPC, IGNORED)
    logged = trace.trajectory["t_amb_c"]
    np.testing.assert_array_equal(logged[:-1], np.interp(trace.trajectory.time_s[:-1], T, AMBIENT))


def test_run_tracking_reads_the_disturbance_from_the_reference_and_logs_it(tmp_path):
    ctrl = NMPC(room, TrackingCost(REF, weights=WEIGHTS), SETTINGS).setup()
    res = run_tracking(ctrl, room, progress=False)
    res.write(tmp_path)
    header = (tmp_path / "closed_loop.csv").read_text().splitlines()[0].split(",")
    assert "t_amb_c" in header and "heat_w" in header
    np.testing.assert_array_equal(res.trajectory["t_amb_c"][:-1], AMBIENT[:-1])
    assert set(res.metrics["tracking_rmse"]) == {"temp_c"}  # a disturbance is no tracked signal


def test_the_controller_never_optimises_the_disturbance():
    ctrl = NMPC(room, TrackingCost(REF, weights=WEIGHTS), SETTINGS).setup()
    for t_s in (0.0, 15.0, 18.5, 39.0):
        _, rec = ctrl.step(np.array([SET_POINT_C]), t_s)
        assert rec.success
        preview = np.interp(t_s + DT * np.arange(SETTINGS.horizon_steps), T, AMBIENT)
        np.testing.assert_allclose(rec.predicted_inputs[:, 1], preview, atol=1e-9)
    qp = OSQPMPC(room, TrackingCost(REF, weights=WEIGHTS), SETTINGS).setup()
    _, rec = qp.step(np.array([SET_POINT_C]), 18.5)
    np.testing.assert_allclose(
        rec.predicted_inputs[:, 1], np.interp(18.5 + DT * np.arange(SETTINGS.horizon_steps), T, AMBIENT), atol=1e-6
    )


def test_missing_disturbance_column_is_named():
    no_d = Reference(T, {"temp_c": np.full(T.size, SET_POINT_C)})
    with pytest.raises(DataError, match="no column 't_amb_c'"):
        NMPC(room, TrackingCost(no_d), SETTINGS).setup()
    with pytest.raises(DataError, match="no column 't_amb_c'"):
        reference_disturbance(room, no_d)


def test_nan_disturbance_is_refused(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("t_s,temp_c,t_amb_c\n0,20,10\n30,20,nan\n60,20,10\n")
    with pytest.raises(DataError, match="t_amb_c.*finite"):
        Reference.from_csv(path)


def test_a_plant_with_disturbances_needs_their_values():
    ctrl = NMPC(room, TrackingCost(REF, weights=WEIGHTS), SETTINGS).setup()
    with pytest.raises(UsageError, match="measured disturbances"):
        simulate_closed_loop(ctrl, room, time_grid(0.0, 5.0, None, DT), room.x0, progress=False)


def test_no_weight_on_a_disturbance():
    with pytest.raises(ParameterError, match="measured disturbance"):
        NMPC(room, TrackingCost(REF, weights={"temp_c": 1.0, "t_amb_c": 1.0}), SETTINGS).setup()


def test_offset_free_target_holds_the_measured_disturbance():
    from sindyc_ev.control.offset_free import OffsetFreeCost, steady_target

    # 20 °C at 0 °C outside needs a·20/b = 200 W; the ambient is not the target's to choose
    x_s, u_s = steady_target(room, {0: 20.0}, [0.0, 10.0], [20.0], fixed_inputs={1: 0.0})
    np.testing.assert_allclose(u_s, [200.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(x_s, [20.0], atol=1e-9)
    cost = OffsetFreeCost(TrackingCost(REF, weights=WEIGHTS))
    cost.bind(room, SETTINGS)
    data = cost.data(25.0, np.array([20.0]), np.array([100.0, -10.0]))
    # inside the cold spell for the whole horizon: −10 °C held, the heater's target clipped at 250 W
    np.testing.assert_allclose(cost.target[1], [250.0, -10.0], atol=1e-6)
    np.testing.assert_allclose(data.disturbance[:, 0], -10.0)


def test_input_disturbance_model_leaves_the_measured_disturbance_alone():
    from sindyc_ev.estimation.model import EstimationModel

    em = EstimationModel(room, ["temp_c"], DT, disturbance="input")
    assert em.names == ("temp_c", "d_heat_w")
    z, u = np.array([20.0, 50.0]), np.array([100.0, 5.0])
    # the estimated offset adds to the heater only: the plant's step at heat 150 W, ambient 5 °C
    np.testing.assert_allclose(em.step(z, u)[:1], room.step(np.array([20.0]), np.array([150.0, 5.0]), dt_s=DT))
