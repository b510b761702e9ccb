"""``sindyc_ev.closed_loop``: the parts of a step (acceptance, fallback, measurement, the controller call),
the generic closed loop, its step log and tracking metrics, with stand-in controllers and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.closed_loop import (
    FAULT_COUNTERS,
    ClosedLoopResult,
    Measurement,
    PlantStepper,
    StepLog,
    accept_step,
    call_controller,
    fallback_input,
    simulate_closed_loop,
    step_metrics,
    step_plant,
    tracking_metrics,
)
from sindyc_ev.closed_loop import time_grid as loop_time_grid
from sindyc_ev.control.base import StepRecord, all_finite
from sindyc_ev.control.costs import Reference
from sindyc_ev.errors import (
    SindycEvError,
    UsageError,
)
from sindyc_ev.ev.models import make_model
from sindyc_ev.faults import FaultSchedule
from sindyc_ev.simulation import Trajectory
from tests._helpers import FakeController, _decay, _exact_decay, _no_ev


def _rec(success=True, preds=((1.0, 10.0), (2.0, 20.0), (3.0, 30.0))):
    p = np.asarray(preds, dtype=float)
    return StepRecord(0.0, success, "ok", 1, 0.0, np.zeros((p.shape[0] + 1, 1)), p)


def test_accept_step_needs_success_in_time_and_a_finite_input_of_the_right_shape():
    good = np.array([1.0, 2.0])
    assert accept_step(_rec(), good, False, 2) is True
    assert accept_step(_rec(success=False), good, False, 2) is False
    assert accept_step(_rec(), good, True, 2) is False  # timed out
    assert accept_step(_rec(), None, False, 2) is False
    assert accept_step(_rec(), np.array([1.0]), False, 2) is False  # wrong shape
    assert accept_step(_rec(), np.array([1.0, np.nan]), False, 2) is False
    assert accept_step(_rec(), np.array([np.inf, 0.0]), False, 2) is False


def test_fallback_input_shifts_the_last_good_prediction_then_holds_its_end():
    rec = _rec()
    np.testing.assert_array_equal(fallback_input(None, 3, 2), [0.0, 0.0])  # nothing good yet: zeros
    np.testing.assert_array_equal(fallback_input(rec, 1, 2), [2.0, 20.0])
    np.testing.assert_array_equal(fallback_input(rec, 2, 2), [3.0, 30.0])
    np.testing.assert_array_equal(fallback_input(rec, 9, 2), [3.0, 30.0])  # held past the horizon
    out = fallback_input(rec, 1, 2)
    out[:] = -1.0
    np.testing.assert_array_equal(rec.predicted_inputs[1], [2.0, 20.0])  # a copy, not a view


def _plant2():
    return System("two", [("p_m", "m"), ("q_m", "m")], [("u_n", "N")], lambda x, u, p: [x[1], u[0]])


def test_measurement_holds_the_last_valid_value_on_nan_and_missing():
    sched = FaultSchedule(nan_steps=((1, 0),), missing_steps=(2,))
    m = Measurement(_plant2(), faults=sched)
    y, _, faulty = m(0, np.array([1.0, 2.0]))
    np.testing.assert_array_equal(y, [1.0, 2.0])
    assert not faulty
    y, ev, faulty = m(1, np.array([3.0, 4.0]))  # state 0 is NaN: its last valid value 1 is held
    np.testing.assert_array_equal(y, [1.0, 4.0])
    assert faulty and ev["nan"] == [0]
    y, _, faulty = m(2, np.array([5.0, 6.0]))  # missing: the whole last valid measurement
    np.testing.assert_array_equal(y, [1.0, 4.0])
    assert faulty
    y, _, faulty = m(3, np.array([7.0, 8.0]))
    np.testing.assert_array_equal(y, [7.0, 8.0])
    assert not faulty
    assert (m.counts["nan"], m.counts["missing"], m.counts["held_measurement_steps"]) == (1, 1, 2)
    assert set(m.counts) == set(FAULT_COUNTERS)


def test_measurement_with_nothing_to_hold_is_none_and_a_frozen_sensor_repeats_its_value():
    m = Measurement(_plant2(), faults=FaultSchedule(nan_steps=((0, 1),)))
    y, _, faulty = m(0, np.array([1.0, 2.0]))
    assert y is None and faulty and m.counts["held_measurement_steps"] == 0
    m = Measurement(_plant2(), faults=FaultSchedule(freeze=((1, 2, 0),)))
    seen = [m(k, np.array([float(k), 10.0 + k]))[0] for k in range(4)]
    np.testing.assert_array_equal(np.array(seen), [[0, 10], [1, 11], [1, 12], [3, 13]])
    assert m.counts["freeze"] == 2


def test_measurement_noise_is_seeded_and_only_on_the_named_state():
    x = np.array([1.0, 2.0])
    a = Measurement(_plant2(), noise_std={"p_m": 0.5}, noise_seed=4)
    b = Measurement(_plant2(), noise_std={"p_m": 0.5}, noise_seed=4)
    ya = np.array([a(k, x)[0] for k in range(200)])
    yb = np.array([b(k, x)[0] for k in range(200)])
    np.testing.assert_array_equal(ya, yb)
    np.testing.assert_array_equal(ya[:, 1], 2.0)
    assert 0.35 < ya[:, 0].std() < 0.65 and abs(ya[:, 0].mean() - 1.0) < 0.15
    rng = np.random.default_rng(4)  # the draws are those of standard_normal(n_states), step by step
    np.testing.assert_array_equal(ya, [x + np.array([0.5, 0.0]) * rng.standard_normal(2) for _ in range(200)])
    m1, m2 = a(0, x)[0], a(1, x)[0]  # a fresh array each step, never the noise buffer
    assert not np.shares_memory(m1, m2) and not np.shares_memory(m1, a._noise) and not np.array_equal(m1, m2)
    with pytest.raises(UsageError, match="unknown state 'z'"):
        Measurement(_plant2(), noise_std={"z": 0.1})
    with pytest.raises(UsageError, match=">= 0"):
        Measurement(_plant2(), noise_std={"p_m": -1.0})
    with pytest.raises(UsageError, match="state index 5"):
        Measurement(_plant2(), faults=FaultSchedule(nan_steps=((0, 5),)))


def _fake(policy=lambda k, x: [0.5], **kw):
    return FakeController(_decay(), policy, **kw).setup()


def test_all_finite_is_numpys_isfinite_all():
    vectors = [
        np.array([]),
        np.array([1.0]),
        np.array([0.0, -0.0, 1e308, -1e-320]),
        np.array([1.0, np.nan]),
        np.array([np.inf, 1.0]),
        np.array([1.0, -np.inf]),
        np.array([[1.0, 2.0], [3.0, np.nan]]),
        np.array([1, 2], dtype=int),
        np.array([1.0, np.nan], dtype=np.float32),
    ]
    assert [all_finite(v) for v in vectors] == [bool(np.isfinite(v).all()) for v in vectors]
    assert [all_finite(v) for v in vectors] == [True, True, True, False, False, False, False, True, False]


def test_call_controller_returns_the_controllers_input_and_record():
    ctrl = _fake(lambda k, x: [0.25])
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 3.0, None, None, counts, 1, 1)
    np.testing.assert_array_equal(u, [0.25])
    assert rec.success and not timed_out and ctrl.calls[0][0] == 3
    assert all(v == 0 for v in counts.values())


def test_call_controller_without_measurement_does_not_call_the_controller():
    ctrl = _fake()
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, timed_out = call_controller(ctrl, None, 0.0, None, None, counts, 1, 1)
    assert u is None and not rec.success and rec.status == "no valid measurement" and not timed_out
    assert counts["no_measurement_steps"] == 1 and ctrl.calls == []
    assert rec.predicted_inputs.shape == (0, 1)


def test_call_controller_turns_exceptions_and_injected_failures_into_failed_records():
    ctrl = _fake(raise_steps={0})
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, _ = call_controller(ctrl, np.array([0.0]), 0.0, None, None, counts, 1, 1)
    assert u is None and not rec.success and "RuntimeError: solver crashed at step 0" in rec.status
    assert counts["exception_steps"] == 1
    ev = FaultSchedule(fail_steps=(1,)).at(1)
    u, rec, _ = call_controller(ctrl, np.array([0.0]), 1.0, ev, None, counts, 1, 1)
    assert u is None and rec.status.startswith("exception: InjectedFault")
    assert counts["exception_steps"] == 1 and len(ctrl.calls) == 1  # injected: not counted, not called


def test_call_controller_marks_injected_and_budget_timeouts():
    ctrl = _fake(sleep_s=0.01)
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    ev = dict(_no_ev(), timeout=True)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 0.0, ev, None, counts, 1, 1)
    assert timed_out and rec.status.startswith("timeout (injected)") and rec.info["timeout"]
    assert counts["timeout_budget"] == 0 and u is not None
    assert not accept_step(rec, u, timed_out, 1)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 1.0, None, 1e-3, counts, 1, 1)
    assert timed_out and rec.status.startswith("timeout (") and counts["timeout_budget"] == 1


def test_simulate_closed_loop_is_the_plant_driven_by_the_controllers_inputs():
    dt, x0 = 0.5, 2.0
    gain, target = 0.5, 1.0
    ctrl = _fake(lambda k, x: [target - gain * x[0]], dt=dt)
    t = np.arange(0.0, 4.0 + dt / 2, dt)
    trace = simulate_closed_loop(ctrl, _decay(), t, [x0], substeps=10, progress=False)
    # independent: x' = e^{-T} x + (1 - e^{-T}) u with u_k = 1 - 0.5 x_k
    e = math.exp(-dt)
    xs, us = [x0], []
    for _ in range(t.size - 1):
        us.append(target - gain * xs[-1])
        xs.append(e * xs[-1] + (1 - e) * us[-1])
    tr = trace.trajectory
    np.testing.assert_allclose(tr.states[:, 0], xs, atol=1e-6)  # RK4 accuracy
    np.testing.assert_allclose(tr.inputs[:-1, 0], us, atol=1e-6)
    assert tr.inputs[-1, 0] == tr.inputs[-2, 0]
    np.testing.assert_allclose([x[0] for _, x in ctrl.calls], xs[:-1], atol=1e-6)  # it saw the states
    assert len(trace.records) == t.size - 1 and not any(r.fallback for r in trace.records)
    assert tr.metadata["controller"] == "fake" and tr.metadata["dt_s"] == dt


def test_simulate_closed_loop_falls_back_to_the_shifted_prediction_and_counts():
    ctrl = _fake(lambda k, x: [float(k)], fail_steps={2, 3, 4}, raise_steps={6})
    sched = FaultSchedule(fail_steps=(8,))
    t = np.arange(10.0)
    trace = simulate_closed_loop(ctrl, _decay(), t, [0.0], substeps=20, progress=False, faults=sched)
    applied = trace.trajectory.inputs[:-1, 0]
    # steps 2-4 fail after the good step 1 (prediction 1, 1.1, 1.2): 1.1, 1.2, then 1.2 held;
    # step 6 raises after step 5: 5.1; step 8 is an injected failure after step 7: 7.1
    np.testing.assert_allclose(applied, [0, 1, 1.1, 1.2, 1.2, 5, 5.1, 7, 7.1])
    assert [r.fallback for r in trace.records] == [False, False, True, True, True, False, True, False, True]
    c = trace.fault_counts
    assert (c["exception_steps"], c["fail"], c["fallback_on_fault_steps"]) == (1, 1, 1)
    assert 8 not in [k for k, _ in ctrl.calls]  # the injected failure never reaches the controller
    np.testing.assert_allclose(trace.trajectory.states[:, 0], _exact_decay(0.0, applied, 1.0), atol=1e-5)


def test_simulate_closed_loop_rejects_a_wrong_x0():
    with pytest.raises(UsageError, match=r"x0 must have shape \(1,\)"):
        simulate_closed_loop(_fake(), _decay(), np.arange(3.0), [0.0, 1.0], progress=False)


class _VaryingFake(FakeController):
    """FakeController with iterations and solve times that change from step to step."""

    def _solve(self, x, t_s):
        u, rec = super()._solve(x, t_s)
        k = round(t_s / self.dt)
        rec.iterations, rec.solve_time_s = (7 * k) % 5, 1e-4 * (1 + (k * 37) % 11)
        return u, rec


def _step_metrics_by_record(records) -> dict:
    """The per-record computation that the step log replaced (the loop's metrics before it)."""
    times_ms = np.array([r.solve_time_s for r in records]) * 1e3
    iters = np.array([r.iterations for r in records])
    return {
        "steps": len(records),
        "fallback_steps": int(sum(r.fallback for r in records)),
        "failed_steps": int(sum(not r.success for r in records)),
        "step_time_ms": {
            "median": float(np.median(times_ms)),
            "p95": float(np.percentile(times_ms, 95)),
            "max": float(times_ms.max()),
        },
        "iterations": {"median": float(np.median(iters)), "max": int(iters.max())},
    }


def test_step_log_and_its_metrics_equal_the_per_record_computation(tmp_path):
    # step 0: no measurement (fallback without a call); 3, 4 fail; 6 raises; 9 injected failure;
    # 11 injected timeout; 13, 14 NaN measurements held (a good step); 17 fails after all that
    sched = FaultSchedule(missing_steps=(0,), fail_steps=(9,), timeout_steps=(11,), nan_steps=((13, 0), (14, 0)))
    t = np.arange(20.0)
    runs = {}
    for keep in (True, False):
        ctrl = _VaryingFake(_decay(), lambda k, x: [0.1 * k], fail_steps={3, 4, 17}, raise_steps={6}).setup()
        runs[keep] = simulate_closed_loop(ctrl, _decay(), t, [0.0], progress=False, faults=sched, keep_records=keep)
    trace = runs[True]
    log, recs = trace.log, trace.records
    assert log.n == len(recs) == t.size - 1 and recs is log.kept
    for name in ("t_s", "success", "iterations", "solve_time_s", "fallback"):
        np.testing.assert_array_equal(log.view(name), [getattr(r, name) for r in recs], err_msg=name)
    assert [log.status(k) for k in range(log.n)] == [r.status for r in recs]
    assert len(log.statuses) == len(set(r.status for r in recs)) < log.n  # a table of distinct strings
    np.testing.assert_array_equal(log.view("timeout"), [r.info.get("timeout", False) for r in recs])
    assert np.flatnonzero(log.view("fallback")).tolist() == [0, 3, 4, 6, 9, 11, 17]
    assert log.status(11).startswith("timeout (injected)") and log.status(0) == "no valid measurement"
    # the metrics from the arrays are the per-record ones, from a log or from the list
    by_record = _step_metrics_by_record(recs)
    for steps in (log, recs):
        m = tracking_metrics(trace.trajectory, steps, _decay(), Reference(t[[0, -1]], {"x": np.ones(2)}), 1.0)
        assert {k: m[k] for k in by_record} == by_record
    # without the records: the same log (solve times of the steps that never returned are wall times)
    lean = runs[False].log
    assert lean.kept is None and lean.statuses == log.statuses
    for name in ("t_s", "success", "status_code", "iterations", "fallback", "timeout"):
        np.testing.assert_array_equal(lean.view(name), log.view(name), err_msg=name)
    returned = [not r.status.startswith(("exception", "no valid")) for r in recs]
    np.testing.assert_array_equal(lean.view("solve_time_s")[returned], log.view("solve_time_s")[returned])
    np.testing.assert_array_equal(runs[False].trajectory.states, trace.trajectory.states)
    assert [r.status for r in lean.records] == [r.status for r in recs]
    rebuilt = StepLog.from_records(recs)  # what a result without a log is read from
    for name in ("t_s", "success", "status_code", "iterations", "solve_time_s", "fallback", "timeout"):
        np.testing.assert_array_equal(rebuilt.view(name), log.view(name), err_msg=name)
    # closed_loop.csv from the log is the one written from the records
    with_log = ClosedLoopResult("fake", trace.trajectory, recs, {}, log).to_csv(tmp_path / "a.csv").read_text()
    from_recs = ClosedLoopResult("fake", trace.trajectory, recs, {}).to_csv(tmp_path / "b.csv").read_text()
    assert with_log == from_recs
    rows = [line.split(",") for line in with_log.splitlines()[1:]]
    assert [r[-2] for r in rows] == [r.status for r in recs] + ["final"]
    assert [r[-1] for r in rows] == [str(int(r.fallback)) for r in recs] + [""]
    assert [r[-3] for r in rows[:-1]] == [f"{r.solve_time_s:.6g}" for r in recs]


class _TimedFake(FakeController):
    """FakeController whose steps report a solver time and, with ``functions``, a part of it in the NLP's functions."""

    def __init__(self, *args, functions=True, **kw):
        super().__init__(*args, **kw)
        self.functions = functions

    def _solve(self, x, t_s):
        u, rec = super()._solve(x, t_s)
        k = round(t_s / self.dt)
        rec.info["solver_time_s"] = 1e-3 * (2 + k % 5)
        if self.functions:
            rec.info["function_time_s"] = 1e-4 * k  # (increasing: a median with or without step 0 differs)
        return u, rec


@pytest.mark.parametrize("functions", [True, False])
def test_the_function_time_is_logged_rebuilt_and_summarised_over_the_solver_times_steps(functions):
    """``info["function_time_s"]`` goes into the step log (and the lean log's rebuilt records) and into the
    metrics' ``function_time_ms`` over the same steps as ``solver_time_ms``: the loop's own record of a step without
    a valid measurement (solver time 0) counts as 0 there; a controller that reports none has None."""
    sched = FaultSchedule(missing_steps=(0,))  # (a later missing one is held: a controller step)
    t = np.arange(12.0)
    runs = {}
    for keep in (True, False):
        ctrl = _TimedFake(_decay(), lambda k, x: [0.1], functions=functions).setup()
        runs[keep] = simulate_closed_loop(ctrl, _decay(), t, [0.0], progress=False, faults=sched, keep_records=keep)
    recs, lean = runs[True].records, runs[False].log
    assert [r.status for r in recs].count("no valid measurement") == 1 and recs[0].info == {"solver_time_s": 0.0}
    want_fn = [r.info.get("function_time_s", 0.0 if functions else np.nan) for r in recs]
    assert np.isnan(runs[True].log.view("function_time_s")[0])
    np.testing.assert_array_equal(lean.view("function_time_s"), runs[True].log.view("function_time_s"))
    assert [r.info.get("function_time_s") for r in lean.records] == [r.info.get("function_time_s") for r in recs]
    m = step_metrics(lean, 1.0)
    solver_ms = np.array([r.info["solver_time_s"] for r in recs]) * 1e3
    assert m["solver_time_ms"] == {"median": float(np.median(solver_ms)), "p95": float(np.percentile(solver_ms, 95))}
    if functions:
        fn_ms = np.array(want_fn) * 1e3
        assert m["function_time_ms"] == {"median": float(np.median(fn_ms)), "p95": float(np.percentile(fn_ms, 95))}
        assert m["function_time_ms"]["median"] < m["solver_time_ms"]["median"]
    else:
        assert m["function_time_ms"] == {"median": None, "p95": None}


class _SparseStepPlant:
    """A plant whose stepper's result is structurally sparse (row 1 is a structural zero)."""

    n_states, n_inputs = 2, 1

    def casadi_stepper(self, dt_s, substeps):
        import casadi as ca

        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        out = ca.SX(2, 1)
        out[0] = x[0] + dt_s * u[0]
        return ca.Function("F", [x, u], [out])


def test_plant_stepper_is_step_plant_to_the_bit():
    rng = np.random.default_rng(0)
    ev = make_model("general")
    x0 = ev.default_x0()
    for plant, substeps, xs, us in (
        (_decay(), 10, rng.normal(size=(20, 1)), rng.normal(size=(20, 1))),
        (ev, 10, x0 + rng.uniform(0, 5, (20, ev.n_states)), rng.uniform(0, 3000, (20, ev.n_inputs))),
        (_SparseStepPlant(), 1, rng.normal(size=(20, 2)), rng.normal(size=(20, 1))),
    ):
        stepper = PlantStepper(plant, substeps)
        out = np.empty(plant.n_states)
        for dt in (1.0, 0.5, 1.0):
            for x, u in zip(xs, us):
                stepper(x, u, dt, out)
                np.testing.assert_array_equal(out, step_plant(plant, x, u, dt, substeps))
        assert set(stepper._calls) == {1.0, 0.5}
        assert all((c is None) == isinstance(plant, _SparseStepPlant) for c in stepper._calls.values())


def test_loop_time_grid_never_runs_past_the_end():
    np.testing.assert_allclose(loop_time_grid(0.0, 10.0, None, 1.0), np.arange(11.0))
    np.testing.assert_allclose(loop_time_grid(0.0, 10.0, 4.5, 1.0), np.arange(5.0))
    np.testing.assert_allclose(loop_time_grid(2.0, 5.05, None, 0.5), 2.0 + 0.5 * np.arange(7))
    assert loop_time_grid(0.0, 0.3, None, 0.1).size == 4  # 0.3 / 0.1 = 2.9999999999999996 is 3 steps
    with pytest.raises(UsageError, match="runs past the end"):
        loop_time_grid(0.0, 10.0, 11.0, 1.0)
    with pytest.raises(UsageError, match="dt_s must be > 0"):
        loop_time_grid(0.0, 10.0, None, 0.0)


def _metrics_plant():
    return System(
        "lin2",
        [("x_m", "m"), ("y_m", "m")],
        [("u_n", "N")],
        lambda x, u, p: [x[1], u[0]],
        state_bounds={"x_m": (None, 3.0)},
    )


def test_tracking_metrics_rmse_violations_and_step_counts_by_hand():
    plant = _metrics_plant()
    tr = Trajectory(
        "lin2",
        plant.state_names,
        plant.input_names,
        np.arange(4.0),
        np.array([[5.0, 0.0], [1.0, 0.0], [2.0, 0.0], [4.0, 0.0]]),
        np.zeros((4, 1)),
        {"controller": "fake"},
    )
    recs = [
        StepRecord(0.0, True, "ok", 1, 1e-3, np.zeros((2, 2)), np.zeros((1, 1))),
        StepRecord(1.0, False, "bad", 5, 2e-3, np.zeros((2, 2)), np.zeros((1, 1)), fallback=True),
        StepRecord(2.0, True, "ok", 3, 4e-3, np.zeros((2, 2)), np.zeros((1, 1))),
    ]
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0])})  # a stem of x_m
    m = tracking_metrics(tr, recs, plant, ref, 0.5)
    # errors after t_0: 1-1, 2-1, 4-1 -> RMSE sqrt(10/3); x_m > 3 at t = 0 (by 2) and t = 3 (by 1)
    assert m["tracking_rmse"] == {"x_m": pytest.approx(math.sqrt(10.0 / 3.0))}
    assert m["constraint_violations"] == 2 and m["max_violation"] == {"x_m": pytest.approx(2.0)}
    assert (m["steps"], m["fallback_steps"], m["failed_steps"]) == (3, 1, 1)
    assert m["step_time_ms"]["median"] == pytest.approx(2.0) and m["step_time_ms"]["max"] == pytest.approx(4.0)
    assert m["iterations"] == {"median": 3.0, "max": 5}
    assert m["controller"] == "fake" and m["final_state"] == {"x_m": 4.0, "y_m": 0.0}
    ramp = Reference(np.array([0.0, 3.0]), {"x_m": np.array([0.0, 3.0])})  # ref 1, 2, 3 after t_0
    assert tracking_metrics(tr, recs, plant, ramp, 0.0)["tracking_rmse"]["x_m"] == pytest.approx(math.sqrt(1 / 3))
    m2 = tracking_metrics(tr, recs, plant, ref, 0.0, limits={"y": (None, -1.0)})  # y = 0 > -1 always
    assert m2["constraint_violations"] == 4 and m2["max_violation"]["y_m"] == pytest.approx(1.0)


def test_tracking_metrics_of_a_closed_loop_run_match_the_exact_solution():
    dt = 0.5
    ctrl = _fake(lambda k, x: [1.0], dt=dt)  # constant input: x(t) = 1 - e^{-t} from 0
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    trace = simulate_closed_loop(ctrl, _decay(), t, [0.0], progress=False)
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0])})
    m = tracking_metrics(trace.trajectory, trace.records, _decay(), ref, trace.wall_s)
    expected = math.sqrt(np.mean(np.exp(-2.0 * t[1:])))  # error e^{-t} at the samples after 0
    assert m["tracking_rmse"]["x"] == pytest.approx(expected, rel=1e-6)


def test_tracking_metrics_skip_an_input_column_given_by_its_stem():
    plant = System("lag", [("x_m", "m")], [("u_n", "N")], lambda x, u, p: [-x[0] + u[0]])
    t = np.array([0.0, 1.0, 2.0, 3.0])
    tr = Trajectory("lag", ("x_m",), ("u_n",), t, np.array([[0.0], [1.0], [1.0], [1.0]]), np.zeros((4, 1)))
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0]), "u": np.array([0.0, 0.0])})
    m = tracking_metrics(tr, [], plant, ref, 0.0)
    assert m["tracking_rmse"] == {"x_m": 0.0}
    with pytest.raises(SindycEvError, match="no signal 'y'"):
        tracking_metrics(tr, [], plant, Reference(np.array([0.0, 3.0]), {"y": np.array([1.0, 1.0])}), 0.0)


def test_loop_time_grid_rejects_a_negative_duration():
    with pytest.raises(UsageError, match="duration_s must be > 0"):
        loop_time_grid(0.0, 10.0, -1.0, 1.0)
