"""Fault injection: every injected event is counted exactly, nothing reaches the controller
silently, and the loop always completes on its fallback."""

import numpy as np
import pytest

from sindyc_ev.closed_loop import FAULT_COUNTERS
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road
from sindyc_ev.faults import FaultRates, FaultSchedule
from sindyc_ev.simulation import Trajectory


class Recorder(Controller):
    """Proportional speed tracker that records every measurement it is given."""

    name = "recorder"

    def __init__(self, model, road, raise_at=()):
        super().__init__(model, None)
        self.road = road
        self.raise_at, self.seen, self.calls = set(raise_at), [], 0

    def _build(self):
        pass  # the road is all it needs

    def _solve(self, x, t_s):
        self.calls += 1
        self.seen.append((t_s, x.copy()))
        if int(round(t_s)) in self.raise_at:
            raise RuntimeError("solver crashed")
        k = min(int(round(t_s)) + 1, self.road.time_s.size - 1)
        f = 0.6 * 2228.04 * (self.road.speed_mps[k] - x[1]) + 0.5 * 1.293 * 2.22 * 0.23 * x[1] ** 2
        u = np.zeros(self.model.n_inputs)
        u[0 if f >= 0 else 1] = min(abs(f), 15000.0)
        return u, StepRecord(t_s, True, "ok", 1, 1e-5, np.tile(x, (4, 1)), np.tile(u, (3, 1)))


@pytest.fixture(scope="module")
def setup():
    model = make_model("general")
    cyc = load_cycle("udds").head(80)
    x = np.zeros((cyc.time_s.size, 3))
    x[:, 0], x[:, 1], x[:, 2] = cyc.distance_m, cyc.speed_mps, 90.0
    plan = Trajectory(model.name, model.state_names, model.input_names, cyc.time_s, x, np.zeros((cyc.time_s.size, 2)))
    return model, plan, nominal_road(cyc)


def _run(setup, sched, **kw):
    model, plan, road = setup
    ctrl = Recorder(model, road, kw.pop("raise_at", ())).setup()
    return ctrl, run_closed_loop(ctrl, model, plan, road, progress=False, faults=sched, **kw)


def test_rates_and_schedules_are_validated():
    with pytest.raises(ValueError, match="probability"):
        FaultRates(fail=1.5)
    with pytest.raises(ValueError, match="freeze_steps"):
        FaultRates(freeze_steps=(5, 2))
    with pytest.raises(ValueError, match="overlap"):
        FaultSchedule(freeze=((3, 5, 1), (6, 2, 1)))
    with pytest.raises(ValueError, match="repeated"):
        FaultSchedule(fail_steps=(2, 2))


def test_drawn_schedule_is_seeded_and_bounded():
    rates = FaultRates(fail=0.1, timeout=0.1, nan=0.1, missing=0.1, freeze=0.05, freeze_steps=(2, 6))
    a = FaultSchedule.draw(300, n_states=3, seed=4, rates=rates)
    assert a == FaultSchedule.draw(300, n_states=3, seed=4, rates=rates)
    assert a != FaultSchedule.draw(300, n_states=3, seed=5, rates=rates)
    assert all(k + n <= 300 and 2 <= n or k + n == 300 for k, n, _ in a.freeze)
    c = a.counts()
    assert c["fail"] > 10 and c["nan"] > 10 and c["freeze"] > 10


def test_every_injected_fault_is_counted_and_handled(setup):
    model, plan, road = setup
    sched = FaultSchedule(
        fail_steps=(3, 10), timeout_steps=(5,), nan_steps=((7, 1), (8, 2)), missing_steps=(12, 13), freeze=((20, 6, 1),)
    )
    ctrl, res = _run(setup, sched, raise_at=(30,))
    f = res.metrics["faults"]
    assert set(f) == set(FAULT_COUNTERS)
    assert (f["fail"], f["timeout_injected"], f["timeout"], f["nan"], f["missing"], f["freeze"]) == (2, 1, 1, 2, 2, 6)
    assert f["held_measurement_steps"] == 4  # two NaN steps, two missing steps
    assert f["exception_steps"] == 1 and f["no_measurement_steps"] == 0 and f["timeout_budget"] == 0
    # fallbacks: 2 injected failures + 1 timeout + the real exception at t = 30
    assert res.metrics["fallback_steps"] == 4 and f["fallback_on_fault_steps"] == 3
    assert res.metrics["steps"] == 80 and np.all(np.isfinite(res.trajectory.states))
    # the controller never saw a NaN; failed steps never reached it
    times = [t for t, _ in ctrl.seen]
    assert all(np.all(np.isfinite(x)) for _, x in ctrl.seen)
    assert 3.0 not in times and 10.0 not in times and 5.0 in times
    seen = dict(ctrl.seen)
    true = res.trajectory.states
    assert seen[7.0][1] == pytest.approx(seen[6.0][1]) and seen[7.0][0] == pytest.approx(true[7, 0])
    np.testing.assert_array_equal(seen[12.0], seen[11.0])
    np.testing.assert_array_equal(seen[13.0], seen[11.0])
    # the frozen speed sensor repeats its value at step 20 for 6 steps, then recovers
    for t in range(20, 26):
        assert seen[float(t)][1] == true[20, 1]
    assert seen[26.0][1] == true[26, 1] != true[20, 1]
    statuses = {r.t_s: r.status for r in res.records}
    assert statuses[3.0].startswith("exception: InjectedFault") and statuses[5.0].startswith("timeout (injected)")


def test_nan_before_any_valid_measurement_falls_back_without_calling(setup):
    ctrl, res = _run(setup, FaultSchedule(nan_steps=((0, 1),), missing_steps=(1,)))
    f = res.metrics["faults"]
    # step 0: no earlier value to hold the NaN speed with; step 1: still nothing valid to hold
    assert f["no_measurement_steps"] == 2 and f["held_measurement_steps"] == 0
    assert ctrl.calls == 78 and res.metrics["fallback_steps"] == 2
    assert res.records[0].fallback and res.records[0].status == "no valid measurement"
    assert np.all(np.isfinite(ctrl.seen[0][1]))


def test_step_budget_overrun_is_a_timeout(setup):
    _, res = _run(setup, None, step_budget_s=1e-12)  # every step takes longer than a picosecond
    f = res.metrics["faults"]
    assert f["timeout_budget"] == f["timeout"] == 80 == res.metrics["fallback_steps"]
    assert res.metrics["failed_steps"] == 0  # the solver succeeded; the deadline failed
    with pytest.raises(ValueError, match="step_budget_s"):
        _run(setup, None, step_budget_s=0.0)


def test_schedule_state_index_is_checked(setup):
    with pytest.raises(ValueError, match="state index"):
        _run(setup, FaultSchedule(nan_steps=((2, 7),)))


def test_drawn_faults_on_the_ltv_controller_complete_and_match_the_schedule(setup):
    from sindyc_ev.ev.campaign import ScenarioSettings, draw_scenarios, prepare_campaign, run_task

    rates = FaultRates(fail=0.05, timeout=0.05, nan=0.05, missing=0.05, freeze=0.02)
    ss = ScenarioSettings(faults=rates)
    ctx = prepare_campaign(["ltv"], duration_s=60, quick=True, scenario_settings=ss, keep_traces=False)
    for sc in draw_scenarios(2, 9, ss):
        row = run_task(ctx, "ltv", sc)
        assert row["steps"] == 60
        for kind in ("fail", "nan", "missing", "freeze"):
            assert row[f"faults_{kind}"] == row[f"scheduled_{kind}"]
        assert row["faults_timeout_injected"] == row["scheduled_timeout"]
        sched = FaultSchedule.draw(60, n_states=3, seed=sc.fault_seed, rates=rates)
        assert sched.counts() == {k: row[f"scheduled_{k}"] for k in sched.counts()}
        assert row["fallback_steps"] >= len(set(sched.fail_steps) | set(sched.timeout_steps))
        assert sum(row[f"scheduled_{k}"] for k in ("fail", "timeout", "nan", "missing", "freeze")) > 0
