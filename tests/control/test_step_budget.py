"""Step budgets bound a running solve (issue 24, item 3): the closed loop's ``step_budget_s`` is each
solver's own time limit — IPOPT through its iteration callback, OSQP's and DAQP's ``time_limit`` — so a
solve longer than the budget is stopped at it (not discarded after it returned), falls back and is
counted. The run's total time past its budgets is measured by benchmarks/bench_step_budget.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.closed_loop import run_tracking
from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost
from sindyc_ev.control.registry import make_controller
from sindyc_ev.control.timing import StepDeadline
from sindyc_ev.errors import ControllerError
from sindyc_ev.identification.baselines import JacobianBaseline
from sindyc_ev.systems import make_system

PEND = make_system("pendulum")
TINY_S = 1e-6  # far below any solve: every solver meets its limit at its first check


def _cost():
    return TrackingCost(Reference(np.array([0.0, 1.0, 2.0]), {"theta_rad": np.array([0.0, 0.8, 0.8])}))


def _run(ctrl, budget):
    return run_tracking(ctrl, PEND, progress=False, step_budget_s=budget)


def test_ipopt_is_stopped_at_the_step_budget():
    settings = MPCSettings(horizon_steps=30, dt_s=0.05, solver="ipopt")
    free = _run(NMPC(PEND, _cost(), settings).setup(), None)
    assert free.metrics["fallback_steps"] == 0 and all(r.status == "Solve_Succeeded" for r in free.records)
    assert free.metrics["iterations"]["median"] >= 2
    res = _run(NMPC(PEND, _cost(), settings).setup(), TINY_S)
    m = res.metrics
    assert m["faults"]["timeout_budget"] == m["steps"] == m["fallback_steps"] == 40
    # stopped by the callback at its first iteration, not solved to the end and discarded; no cold retry
    assert all("User_Requested_Stop" in r.status and r.iterations == 0 for r in res.records)
    assert all(r.info.get("budget_spent") and not r.info["cold_retry"] for r in res.records)


def test_fatrop_makes_no_retry_past_the_budget():
    """FATROP has no time limit (its iterations are bounded by max_iter); the step's cold retry and
    IPOPT fallback ("auto") are not started once the budget is spent."""
    ctrl = NMPC(PEND, _cost(), MPCSettings(horizon_steps=30, dt_s=0.05, solver="auto")).setup()
    ctrl.set_step_budget(TINY_S)
    ctrl.step(np.zeros(2), 0.0)
    _, rec = ctrl.step(np.array([2.5, 0.0]), 0.05)  # whatever FATROP returns, no second solve
    assert rec.info["solver"] == "fatrop" and ctrl.ipopt_fallback_steps == 0 and not rec.info["cold_retry"]


@pytest.mark.parametrize("name, qp_solver", [("qp-osqp", "osqp"), ("qp", "osqp"), ("ltv", "daqp"), ("ltv", "osqp")])
def test_qp_solvers_get_the_budget_as_their_time_limit(name, qp_solver):
    model = PEND if name == "ltv" else JacobianBaseline(PEND, np.zeros(2), np.zeros(1), dt_s=0.05)
    settings = MPCSettings(horizon_steps=30, dt_s=0.05, qp_solver=qp_solver)
    free = _run(make_controller(name, model, _cost(), settings).setup(), None)
    assert free.metrics["fallback_steps"] == 0
    ctrl = make_controller(name, model, _cost(), settings).setup()
    res = _run(ctrl, TINY_S)
    m = res.metrics
    assert m["faults"]["timeout_budget"] == m["steps"] == m["fallback_steps"]
    if qp_solver == "daqp":  # DAQP checks its clock between iterations: a warm-started solve of a few
        assert ctrl.solver.model.settings["time_limit"] == TINY_S  # finishes first; a long one stops
        return
    # OSQP's "run time limit reached" (CVXPY: "user_limit"), DAQP's "time limit"
    limit = "user_limit" if name == "qp" else {"osqp": "run time limit reached", "daqp": "time limit"}[qp_solver]
    stopped = [r for r in res.records if limit in r.status]
    assert len(stopped) >= 0.9 * m["steps"], {r.status for r in res.records}


def test_a_budget_is_a_positive_number_and_can_be_lifted():
    ctrl = NMPC(PEND, _cost(), MPCSettings(horizon_steps=10, dt_s=0.1, solver="ipopt")).setup()
    for bad in (0.0, -1.0, float("nan"), "1"):
        with pytest.raises(ControllerError, match="step budget"):
            ctrl.set_step_budget(bad)
    ctrl.set_step_budget(TINY_S).set_step_budget(None)
    _, rec = ctrl.step(np.zeros(2), 0.0)
    assert rec.success and rec.status == "Solve_Succeeded"
    d = StepDeadline()
    d.start()
    assert d.remaining_s() == float("inf") and not d.spent()


def test_track_with_a_tiny_step_budget_falls_back_counts_and_fails(tmp_path, capsys):
    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,theta_rad\n0,0\n1,0.8\n2,0.8\n")
    argv = ["track", "--model", "pendulum", "--controller", "nmpc", "--solver", "ipopt", "--reference", str(ref)]
    argv += ["--dt", "0.05", "--horizon", "30", "--step-budget", "1e-6", "--no-progress", "--out", str(tmp_path / "o")]
    assert main(argv) == 1
    out = capsys.readouterr().out
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["faults"]["timeout_budget"] == m["steps"] == 40 and "40 over the 1e-06 s step budget" in out
    assert "40 of 40 steps fell back" in m["health"]["reasons"][0]
    # a hang guard, not a timing: 40 stopped solves take milliseconds each, never seconds
    assert m["total_wall_s"] < 40 * 1e-6 + 2.0


@pytest.mark.parametrize("command", ["mpc", "compare"])
def test_mpc_and_compare_take_a_step_budget_and_fail_when_every_step_is_over_it(tmp_path, capsys, command):
    """Every closed-loop command has ``--step-budget`` (issue 24, item 3): past it a step falls back and
    is counted; a run whose steps all fell back is FAILED (exit 1)."""
    flag = ["--controller", "ltv"] if command == "mpc" else ["--controllers", "ltv"]
    argv = [command, *flag, "--quick", "--duration", "20", "--step-budget", "1e-9", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 1
    metrics = next((tmp_path / "o").rglob("metrics.json"))
    m = json.loads(metrics.read_text())
    assert m["faults"]["timeout_budget"] == m["steps"] and m["health"]["ok"] is False
    assert main([command, *flag, "--step-budget", "0", "--out", str(tmp_path / "p")]) == 2
    assert "--step-budget" in capsys.readouterr().err and not (tmp_path / "p").exists()


def test_a_run_whose_steps_pass_their_budgets_by_2_s_in_total_is_stopped_and_failed(tmp_path, capsys):
    """FATROP has no time limit: with a budget no step can meet, the overruns add up; past 2 s in
    total the loop stops and the run is FAILED (issue 24: no command runs more than 2 s past its
    step budgets), with the trajectory up to there written."""
    from sindyc_ev.closed_loop import MAX_BUDGET_OVERRUN_S

    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,theta_rad\n0,0\n1,0.8\n400,0.8\n")  # 8000 steps of 0.05 s
    argv = ["track", "--model", "pendulum", "--controller", "nmpc", "--solver", "fatrop", "--reference", str(ref)]
    argv += ["--dt", "0.05", "--step-budget", "1e-6", "--no-limits", "--no-progress", "--out", str(tmp_path / "o")]
    assert main(argv) == 1
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["stopped_over_budget_at_s"] is not None and m["steps"] < 8000
    assert MAX_BUDGET_OVERRUN_S < m["budget_overrun_s"] < MAX_BUDGET_OVERRUN_S + 1.0
    assert any("past their step budgets" in r for r in m["health"]["reasons"]), m["health"]
    assert "past their step budgets" in capsys.readouterr().out
    with open(tmp_path / "o" / "closed_loop.csv") as fh:
        assert sum(1 for _ in fh) == m["steps"] + 2  # the header and the samples up to the stop
