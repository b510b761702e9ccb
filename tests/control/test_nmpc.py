"""NMPC on FATROP against IPOPT on the same stage-wise NLP: the same optimum, failures reported;
``solver="auto"`` (FATROP, IPOPT on the steps FATROP fails) as robust as IPOPT."""

import casadi as ca
import numpy as np
import pytest

from sindyc_ev.closed_loop import step_plant
from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost
from sindyc_ev.control import nmpc as nmpc_module
from sindyc_ev.control.costs import CostStructure
from sindyc_ev.control.nmpc import FATROP_ACCEPTED, fatrop_status, solver_status
from sindyc_ev.control.transcription import build_stage_transcription, build_transcription
from sindyc_ev.errors import ControllerError, ParameterError
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.economic import EconomicCost, EconomicSettings
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.planner import Planner
from sindyc_ev.ev.road import nominal_road, perturbed_road
from sindyc_ev.simulation import Trajectory
from sindyc_ev.systems import make_system

pytestmark = pytest.mark.skipif(not ca.has_nlpsol("fatrop"), reason="CasADi without the fatrop plugin")


@pytest.fixture(scope="module")
def ev():
    model = make_model("general")
    cycle = load_cycle("ftp75").head(200)
    plan = Planner(model, cycle).plan(model.default_x0())
    return model, plan.to_trajectory(), nominal_road(cycle), perturbed_road(cycle, 3)


@pytest.fixture(scope="module")
def standstill():
    """FTP-75's first 125 s (it starts and ends at rest) with a plan that only follows the cycle
    (no planner, zero inputs) as the first guess: degenerate stand-still problems from a poor guess."""
    model = make_model("general")
    cycle = load_cycle("ftp75").head(125)
    n = cycle.time_s.size
    x = np.zeros((n, model.n_states))
    x[:, 0], x[:, 1], x[:, 2] = cycle.distance_m, cycle.speed_mps, 90.0
    plan = Trajectory(model.name, model.state_names, model.input_names, cycle.time_s, x, np.zeros((n, 2)))
    return model, plan, nominal_road(cycle)


def _pair(model, plan, road, **kw):
    return [NMPC(model, EconomicCost(plan, road), MPCSettings(solver=s, **kw)).setup() for s in ("ipopt", "fatrop")]


@pytest.mark.parametrize("horizon", [10, 20])
def test_fatrop_and_ipopt_reach_the_same_optimum(ev, horizon):
    """Same step, same state, same NLP: the first input within a few N, the objective within 1e-6."""
    model, plan, _, road = ev
    ipopt, fatrop = _pair(model, plan, road, horizon_steps=horizon)
    x = plan.states[0].copy()
    for k in range(40):  # cold first step, then warm-started steps along IPOPT's closed loop
        u_i, rec_i = ipopt.step(x, float(k))
        u_f, rec_f = fatrop.step(x, float(k))
        assert rec_i.success and rec_f.success, (k, rec_i.status, rec_f.status)
        assert rec_f.status == "Success" and rec_f.info["solver"] == "fatrop"
        j_i, j_f = rec_i.info["objective"], rec_f.info["objective"]
        assert abs(j_f - j_i) <= 1e-6 * max(abs(j_i), 1.0), (k, j_i, j_f)
        assert np.max(np.abs(u_f - u_i)) < 5.0, (k, u_i, u_f)  # N, of forces up to 15 kN
        np.testing.assert_allclose(rec_f.predicted_states[:, 1], rec_i.predicted_states[:, 1], atol=1e-2)
        x = step_plant(model, x, u_i, 1.0, 10)


def test_closed_loops_on_fatrop_and_ipopt_agree(ev):
    """The closed loops of both solvers: energies within 0.05 %, the same band violations."""
    model, plan, road, _ = ev
    res = [
        run_closed_loop(c, model, plan, road, progress=False, duration_s=150)
        for c in _pair(model, plan, road, horizon_steps=15)
    ]
    e_i, e_f = (r.metrics["battery_energy_wh"] for r in res)
    assert abs(e_f / e_i - 1.0) < 5e-4, (e_i, e_f)
    assert res[0].metrics["band_violations"] == res[1].metrics["band_violations"]
    assert res[0].metrics["fallback_steps"] == res[1].metrics["fallback_steps"] == 0


def test_a_fatrop_failure_is_a_failed_step_and_the_loop_falls_back(ev):
    model, plan, road, _ = ev
    ctrl = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="fatrop", horizon_steps=10, max_iter=1)).setup()
    u, rec = ctrl.step(plan.states[0], 0.0)
    assert not rec.success and rec.status == "MaxIterExceeded"
    assert not ctrl._has_prev  # the next step starts cold
    res = run_closed_loop(ctrl, model, plan, road, progress=False, duration_s=5)
    assert res.metrics["fallback_steps"] == 5 and all(r.fallback for r in res.records)


def test_auto_fails_no_more_steps_than_ipopt_at_standstill(standstill):
    """The stand-still test: FATROP alone stops at tiny steps on some of its 125 steps, IPOPT on none;
    "auto" solves those steps with IPOPT (counted, recorded) and fails none, at IPOPT's energy."""
    model, plan, road = standstill
    res, ctrls = {}, {}
    for solver in ("ipopt", "fatrop", "auto"):
        ctrls[solver] = NMPC(model, EconomicCost(plan, road), MPCSettings(solver=solver)).setup()
        res[solver] = run_closed_loop(ctrls[solver], model, plan, road, progress=False)
    fails = {k: sum(not r.success for r in v.records) for k, v in res.items()}
    assert fails["ipopt"] == 0 and fails["fatrop"] > 0, fails  # the degenerate steps are still there
    assert fails["auto"] <= fails["ipopt"] and res["auto"].metrics["fallback_steps"] == 0
    by_ipopt = [r for r in res["auto"].records if r.info["solver"] == "ipopt"]
    assert 0 < len(by_ipopt) == ctrls["auto"].ipopt_fallback_steps < 10
    assert res["auto"].metrics["solver"] == {
        "setting": "auto",
        "nlp_solver": "fatrop",
        "ipopt_fallback_steps": len(by_ipopt),
    }
    assert res["ipopt"].metrics["solver"] == {"setting": "ipopt", "nlp_solver": "ipopt", "ipopt_fallback_steps": 0}
    assert all(r.info["fatrop_status"] not in FATROP_ACCEPTED and r.success for r in by_ipopt)
    assert all(
        r.info["solver"] == "fatrop" and "fatrop_status" not in r.info for r in res["auto"].records if r not in by_ipopt
    )
    m_a, m_i = res["auto"].metrics, res["ipopt"].metrics
    assert abs(m_a["battery_energy_wh"] / m_i["battery_energy_wh"] - 1.0) < 5e-4
    assert m_a["band_violations"] == m_i["band_violations"]
    assert abs(m_a["final_distance_error_m"]) <= 2.0 + 1e-6 and m_a["simultaneous_acc_brake_steps"] == 0


def test_auto_on_a_step_ipopt_solves_equals_ipopt(standstill):
    """The first step at rest, which FATROP fails: "auto" returns IPOPT's optimum of the same step
    (IPOPT on the lifted NLP): the objective within 1e-6. The problem is degenerate (at rest the
    brake does nothing and a creep of a few tens of N barely moves the car), both IPOPTs stop at
    the acceptable level (tol 1e-4) on a flat optimum, so the first inputs differ by up to 20 N
    (of 15 kN) and the predicted speeds by 0.01 m/s (measured 18 N, 0.007 m/s)."""
    model, plan, road = standstill
    x0 = plan.states[0]
    (u_i, rec_i), (u_f, rec_f), (u_a, rec_a) = (
        NMPC(model, EconomicCost(plan, road), MPCSettings(solver=s)).setup().step(x0, 0.0)
        for s in ("ipopt", "fatrop", "auto")
    )
    assert rec_i.success and not rec_f.success and rec_a.success
    assert rec_a.info["solver"] == "ipopt" and rec_a.info["fatrop_status"] == rec_f.status
    assert rec_a.iterations > rec_f.iterations  # FATROP's iterations and IPOPT's
    assert abs(rec_a.info["objective"] - rec_i.info["objective"]) <= 1e-6 * max(abs(rec_i.info["objective"]), 1.0)
    assert np.max(np.abs(u_a - u_i)) < 25.0
    np.testing.assert_allclose(rec_a.predicted_states[:, 1], rec_i.predicted_states[:, 1], atol=0.02)


def test_auto_failure_when_both_solvers_fail_is_a_failed_step(ev):
    """A failure stays a failure: FATROP and IPOPT both at their iteration limit, the step failed
    (IPOPT's status, FATROP's recorded), the next step cold, the closed loop falls back."""
    model, plan, road, _ = ev
    ctrl = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="auto", horizon_steps=10, max_iter=1)).setup()
    u, rec = ctrl.step(plan.states[0], 0.0)
    assert not rec.success and rec.status == "Maximum_Iterations_Exceeded"
    assert rec.info["solver"] == "ipopt" and rec.info["fatrop_status"] == "MaxIterExceeded"
    assert not ctrl._has_prev and ctrl.ipopt_fallback_steps == 1
    res = run_closed_loop(ctrl, model, plan, road, progress=False, duration_s=5)
    assert res.metrics["fallback_steps"] == 5 and all(r.fallback for r in res.records)


def test_a_step_records_the_time_its_solves_spent_in_the_nlp_functions(ev, monkeypatch):
    """``info["function_time_s"]`` sums CasADi's ``t_wall_nlp_*`` over every solve of the step (here FATROP's
    failed solve and IPOPT's), and is a part of the solver's time; a step of one solve has its own."""
    model, plan, road, _ = ev
    seen = []
    orig = nmpc_module._nlp_function_time_s

    def spy(stats):
        seen.append((sorted(k for k in stats if k.startswith("t_wall_nlp_")), orig(stats)))
        return seen[-1][1]

    monkeypatch.setattr(nmpc_module, "_nlp_function_time_s", spy)
    auto = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="auto", horizon_steps=10, max_iter=1)).setup()
    _, rec = auto.step(plan.states[0], 0.0)
    assert rec.info["solver"] == "ipopt" and len(seen) == 2  # FATROP's solve, then IPOPT's
    assert all("t_wall_nlp_hess_l" in keys and "t_wall_nlp_jac_g" in keys for keys, _ in seen)
    assert rec.info["function_time_s"] == seen[0][1] + seen[1][1]
    assert 0.0 < rec.info["function_time_s"] < rec.info["solver_time_s"]
    seen.clear()
    fat = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="fatrop", horizon_steps=10)).setup()
    _, rec = fat.step(plan.states[0], 0.0)
    assert rec.success and len(seen) == 1 and rec.info["function_time_s"] == seen[0][1]
    assert 0.0 < rec.info["function_time_s"] < rec.info["solver_time_s"]


class _Solver:
    """A CasADi solver stand-in: the real solve (``fail``: its stats say FATROP stopped at a tiny step), or
    (``raises``) a RuntimeError after some time in the call."""

    def __init__(self, real, fail=False, raises=False):
        self.real, self.fail, self.raises = real, fail, raises

    def __call__(self, **kw):
        if self.raises:
            import time

            time.sleep(0.01)
            raise RuntimeError("the solver crashed")
        return self.real(**kw)

    def stats(self):
        st = dict(self.real.stats())
        if self.fail:
            st.update(return_status=1, fatrop={**st.get("fatrop", {}), "return_flag": 2})
        return st


@pytest.mark.parametrize("cold_raises", [False, True])
def test_a_steps_times_sum_every_solve_also_one_that_raises(ev, monkeypatch, cold_raises):
    """A failed warm start, then its cold retry (``cold_raises``: which raises, and ``auto`` hands the step to
    IPOPT): ``solver_time_s`` holds every solver call's wall, the raising one's too, and ``function_time_s`` the
    NLP functions' time of every solve that returned, so it stays a part of it."""
    model, plan, road, _ = ev
    ctrl = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="auto", horizon_steps=10)).setup()
    x = plan.states[0].copy()
    _, first = ctrl.step(x, 0.0)
    assert first.success and ctrl._has_prev  # the next step starts warm
    # per solver call that returned: (what it added to the step's solver time, its wall seen from outside); and
    # the function times of their stats
    walls, fns = [], []
    orig_call, orig_ipopt, orig_fn = ctrl._call, ctrl._call_ipopt_fallback, nmpc_module._nlp_function_time_s

    def spied(orig):
        def call(*args):
            before, t0 = ctrl._solver_time_s, __import__("time").perf_counter()
            out = orig(*args)
            walls.append((ctrl._solver_time_s - before, __import__("time").perf_counter() - t0))
            return out

        return call

    monkeypatch.setattr(ctrl, "_call", spied(orig_call))
    monkeypatch.setattr(ctrl, "_call_ipopt_fallback", spied(orig_ipopt))
    monkeypatch.setattr(nmpc_module, "_nlp_function_time_s", lambda st: fns.append(orig_fn(st)) or fns[-1])
    ctrl.solver = _Solver(ctrl.solver, fail=True)
    ctrl.solver_cold = _Solver(ctrl.solver_cold, raises=cold_raises)
    _, rec = ctrl.step(step_plant(model, x, first.predicted_inputs[0], 1.0, 10), 1.0)
    assert rec.success and rec.info["solver"] == ("ipopt" if cold_raises else "fatrop")
    assert len(walls) == len(fns) == 2  # the warm solve's, then the cold retry's or (it raised) IPOPT's
    assert rec.info["function_time_s"] == fns[0] + fns[1]
    assert 0.0 < rec.info["function_time_s"] < rec.info["solver_time_s"] <= rec.solve_time_s
    assert all(0.0 < added <= outside for added, outside in walls)  # each call's own wall, once
    returned = walls[0][0] + walls[1][0]
    if cold_raises:  # the raising call's wall (its 10 ms sleep) is counted too
        assert rec.info["solver_time_s"] - returned >= 0.01
    else:
        assert rec.info["solver_time_s"] == pytest.approx(returned, rel=1e-12)  # (differences of a running sum)


def test_auto_gives_a_step_fatrop_raises_on_to_ipopt(ev, monkeypatch):
    """A FATROP exception (here an option FATROP rejects when called) is a FATROP failure: "auto"
    solves the step with IPOPT and records the exception; "fatrop" alone raises it (the closed loop
    counts it as a failed step)."""
    model, plan, road, _ = ev
    orig = nmpc_module.fatrop_options

    def bad(settings, nlp, warm):
        opts = orig(settings, nlp, warm)
        return {**opts, "fatrop": {**opts["fatrop"], "no_such_option": 1.0}}

    monkeypatch.setattr(nmpc_module, "fatrop_options", bad)
    auto, fat = (
        NMPC(model, EconomicCost(plan, road), MPCSettings(solver=s, horizon_steps=10)).setup()
        for s in ("auto", "fatrop")
    )
    ipopt = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="ipopt", horizon_steps=10)).setup()
    (_, rec_a), (_, rec_i) = auto.step(plan.states[0], 0.0), ipopt.step(plan.states[0], 0.0)
    assert rec_a.success and rec_a.info["solver"] == "ipopt" and auto.ipopt_fallback_steps == 1
    assert rec_a.info["fatrop_status"].startswith("exception:") and "no_such_option" in rec_a.info["fatrop_status"]
    assert abs(rec_a.info["objective"] - rec_i.info["objective"]) <= 1e-6 * abs(rec_i.info["objective"])
    with pytest.raises(RuntimeError, match="no_such_option"):
        fat.step(plan.states[0], 0.0)


def test_auto_equals_fatrop_where_fatrop_converges(ev):
    """Where FATROP succeeds "auto" is FATROP: the same numbers, IPOPT never built."""
    model, plan, _, road = ev
    fat, auto = (
        NMPC(model, EconomicCost(plan, road), MPCSettings(solver=s, horizon_steps=10)).setup()
        for s in ("fatrop", "auto")
    )
    x = plan.states[0].copy()
    for k in range(10):
        (u_f, rec_f), (u_a, rec_a) = fat.step(x, float(k)), auto.step(x, float(k))
        assert rec_f.success and rec_a.info["solver"] == "fatrop"
        np.testing.assert_array_equal(u_a, u_f)
        assert rec_a.info["objective"] == rec_f.info["objective"]
        x = step_plant(model, x, u_f, 1.0, 10)
    assert auto.ipopt_fallback_steps == 0 and auto._ipopt_fallback is None


def test_solver_status_maps_both_solvers_alike():
    assert solver_status("fatrop", {"return_status": 1, "fatrop": {"return_flag": 2}}) == ("StopAtTinyStep", False)
    assert solver_status("fatrop", {"return_status": 0, "fatrop": {"return_flag": 0}}) == ("Success", True)
    assert solver_status("fatrop", {"return_status": 0}) == ("Success", True)
    assert solver_status("fatrop", {"return_status": 3}) == ("StopAtAcceptablePoint", True)
    assert solver_status("fatrop", {"return_status": 1}) == ("MaxIterExceeded", False)
    assert solver_status("fatrop", {"return_status": 4}) == ("LocalInfeasibility", False)
    assert solver_status("fatrop", {"return_status": -1}) == ("Exception", False)
    assert fatrop_status({"return_status": 42}) == "fatrop_code_42"
    assert solver_status("ipopt", {"return_status": "Solve_Succeeded"}) == ("Solve_Succeeded", True)
    assert solver_status("ipopt", {"return_status": "Solved_To_Acceptable_Level"})[1]
    assert solver_status("ipopt", {"return_status": "Maximum_Iterations_Exceeded"})[1] is False


def test_tracking_with_rate_weights_on_fatrop_equals_ipopt(monkeypatch):
    """An input-rate weight couples u_k and u_{k-1}: carried as a state, FATROP still solves it.

    IPOPT runs without its gradient-based objective scaling here: with the slack weight 1e4 it
    scales the objective by 1e-2 and stops 4e-6 (relative) above the optimum at tol 1e-8;
    unscaled, both agree to 1e-15 on the cold first step and to 3e-7 on the warm-started ones.
    """
    orig = nmpc_module.ipopt_options
    monkeypatch.setattr(
        nmpc_module, "ipopt_options", lambda s, warm: {**orig(s, warm), "ipopt.nlp_scaling_method": "none"}
    )
    pend = make_system("pendulum")
    ctrls = [
        NMPC(
            pend,
            TrackingCost(Reference.constant({"theta_rad": 0.5}, 3.0), rate_weights={"torque_nm": 0.5}),
            MPCSettings(horizon_steps=15, dt_s=0.1, solver=solver, tol=1e-8),
        ).setup()
        for solver in ("ipopt", "fatrop")
    ]
    x = np.zeros(2)
    for k in range(30):  # both from the same state, along IPOPT's closed loop
        (u_a, rec_a), (u_b, rec_b) = (c.step(x, 0.1 * k) for c in ctrls)
        assert rec_a.success and rec_b.success
        j_a, j_b = rec_a.info["objective"], rec_b.info["objective"]
        # near the set point the objective falls to 0.03: compared with the problem's scale (j ≈ 1.9
        # on the first step), 1e-6 absolute is the stopping tolerances' level
        assert abs(j_b - j_a) <= 1e-6 * max(abs(j_a), 1.0), (k, j_a, j_b)
        np.testing.assert_allclose(u_b, u_a, atol=1e-4)
        x = step_plant(pend, x, u_a, 0.1, 10)


def test_a_cost_coupling_two_stages_is_refused_for_fatrop():
    pend = make_system("pendulum")

    class Coupled(TrackingCost):
        def bind(self, model, settings):
            cs = super().bind(model, settings)
            return CostStructure(**{**cs.__dict__, "nonlinear_term": lambda x, u: ca.sumsqr(x[0, 0] - x[0, -1])})

    cost = Coupled(Reference.constant({"theta_rad": 0.5}, 3.0))
    with pytest.raises(ControllerError, match="couples two stages"):
        NMPC(pend, cost, MPCSettings(horizon_steps=5, dt_s=0.1, solver="fatrop")).setup()
    ipopt = NMPC(pend, cost, MPCSettings(horizon_steps=5, dt_s=0.1, solver="ipopt")).setup()  # IPOPT takes it
    auto = NMPC(pend, cost, MPCSettings(horizon_steps=5, dt_s=0.1, solver="auto")).setup()  # and "auto" uses it
    assert auto.nlp_solver == "ipopt" and "couples two stages" in auto.auto_reason and ipopt.auto_reason is None
    (u_i, rec_i), (u_a, rec_a) = (c.step(np.zeros(2), 0.0) for c in (ipopt, auto))
    assert rec_a.success and rec_a.info["solver"] == "ipopt" and rec_a.info["objective"] == rec_i.info["objective"]


def test_auto_structure_detection_finds_the_stages(ev, monkeypatch):
    """FATROP's own detection from the Jacobian and the equality flags gives the manual structure."""
    model, plan, road, _ = ev
    manual = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="fatrop", horizon_steps=8)).setup()
    orig = nmpc_module.fatrop_options

    def auto(settings, nlp, warm):
        opts = {k: v for k, v in orig(settings, nlp, warm).items() if k not in ("N", "nx", "nu", "ng")}
        return {**opts, "structure_detection": "auto", "equality": list(nlp.equality)}

    monkeypatch.setattr(nmpc_module, "fatrop_options", auto)
    detected = NMPC(model, EconomicCost(plan, road), MPCSettings(solver="fatrop", horizon_steps=8)).setup()
    stats = []
    for c in (manual, detected):
        u, rec = c.step(plan.states[0], 0.0)
        assert rec.success
        stats.append(c.solver_cold.stats())
    for key in ("N", "nx", "nu", "ng"):
        assert stats[0][key] == stats[1][key], key
    assert stats[0]["nx"] == manual.nlp.nx and stats[0]["nu"] == manual.nlp.nu


@pytest.mark.parametrize("scheme", ["midpoint", "trapezoidal", "euler", "rk4"])
def test_stage_transcription_has_the_defects_of_the_interleaved_one(scheme):
    """On any trajectory whose lifted next states are the next states, the stage-wise rows are the
    interleaved transcription's defects (the implicit schemes) or equivalent to them (explicit)."""
    model = make_model("general")
    n, rng = 6, np.random.default_rng(0)
    ref = build_transcription(model, n, 1.0, scheme=scheme)
    tr = build_stage_transcription(model, n, 1.0, scheme=scheme)
    nlp = tr.assemble()
    x = np.column_stack(
        [np.cumsum(rng.uniform(5, 10, n + 1)), rng.uniform(1, 20, n + 1), 90 - np.cumsum(rng.uniform(0, 0.01, n + 1))]
    )
    u = rng.uniform(0, 3000, (n, 2))
    w = np.zeros(nlp.n_w)
    w[nlp.ix] = x / tr.x_scale
    w[nlp.iu] = u / tr.u_scale
    g = np.asarray(ca.Function("g", [nlp.w], [nlp.g])(w)).ravel()
    d_ref = ref.defect_values(x, u) / tr.x_scale  # scaled, (n, nx)
    if tr.lifted:
        w[nlp.ixi] = x[1:] / tr.x_scale
        g = np.asarray(ca.Function("g", [nlp.w], [nlp.g])(w)).ravel()
        gap = g[np.arange(n)[:, None] * 2 * 3 + np.arange(3)]
        defect = g[np.arange(n)[:, None] * 2 * 3 + 3 + np.arange(3)]
        np.testing.assert_allclose(gap, 0.0, atol=1e-15)
        np.testing.assert_allclose(defect, d_ref, rtol=1e-12, atol=1e-12)
    else:  # x_{k+1} − F(x_k, u_k) is the defect of an explicit scheme
        np.testing.assert_allclose(g.reshape(n, 3), d_ref, rtol=1e-10, atol=1e-12)
    assert sum(nlp.nx) + sum(nlp.nu) == nlp.n_w and len(nlp.equality) == nlp.n_g
    plain = build_stage_transcription(model, n, 1.0, scheme=scheme, lift=False).assemble()  # IPOPT's
    w = np.zeros(plain.n_w)
    w[plain.ix] = x / tr.x_scale
    w[plain.iu] = u / tr.u_scale
    g = np.asarray(ca.Function("g", [plain.w], [plain.g])(w)).ravel()
    np.testing.assert_allclose(g.reshape(n, 3), d_ref, rtol=1e-10, atol=1e-12)


def test_settings_solver_is_validated_and_serialised():
    assert MPCSettings().to_dict()["solver"] == MPCSettings.solver
    assert EconomicSettings(band_margin_mps=(0.1, 0.2)).to_dict()["band_margin_mps"] == [0.1, 0.2]
    assert MPCSettings(solver="auto").to_dict()["solver"] == "auto"
    with pytest.raises(ParameterError, match="solver"):
        MPCSettings(solver="snopt")


def test_cli_solver_flag(tmp_path):
    import argparse

    from sindyc_ev.cli import mpc, track

    sub = argparse.ArgumentParser().add_subparsers()
    mpc.register(sub)
    track.register(sub)
    a = sub.choices["mpc"].parse_args(["--controller", "nmpc", "--solver", "fatrop", "--out", str(tmp_path)])
    assert a.solver == "fatrop"
    a = sub.choices["mpc"].parse_args(["--controller", "nmpc", "--out", str(tmp_path)])
    assert a.solver == MPCSettings.solver
    a = sub.choices["track"].parse_args(
        ["--controller", "nmpc", "--reference", "r.csv", "--solver", "ipopt", "--out", str(tmp_path)]
    )
    assert a.solver == "ipopt"
    for cmd, extra in (("mpc", []), ("track", ["--reference", "r.csv"])):
        a = sub.choices[cmd].parse_args(["--controller", "nmpc", "--solver", "auto", "--out", str(tmp_path), *extra])
        assert a.solver == "auto"
    with pytest.raises(SystemExit):
        sub.choices["mpc"].parse_args(["--controller", "nmpc", "--solver", "snopt", "--out", str(tmp_path)])


def test_economic_cost_reuse_between_solvers(ev):
    """One EconomicCost object bound by both controllers gives both the same numbers."""
    model, plan, road, _ = ev
    cost = EconomicCost(plan, road)
    recs = []
    for solver in ("ipopt", "fatrop"):
        c = NMPC(model, cost, MPCSettings(solver=solver, horizon_steps=10)).setup()
        recs.append(c.step(plan.states[0], 0.0)[1])
    assert abs(recs[0].info["objective"] - recs[1].info["objective"]) <= 1e-6 * abs(recs[0].info["objective"])


@pytest.mark.skipif(
    __import__("shutil").which("cc") is None and __import__("shutil").which("gcc") is None,
    reason="jit needs a C compiler",
)
def test_compiled_nlp_takes_the_same_iterates_and_is_cached_on_disk(tmp_path, monkeypatch):
    """MPCSettings(jit=True): the NLP's functions compiled once into the cache (one library for the warm
    and the cold solver, one for the derivatives' check), loaded by a second setup without compiling;
    the same steps as interpreted."""
    from sindyc_ev.control.casadi_eval import codegen_cache_dir
    from sindyc_ev.control.registry import make_controller
    from tests.control.test_conformance import MODEL, _cost

    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path / "cache"))
    assert codegen_cache_dir() == tmp_path / "cache"
    ctrls = [
        make_controller("nmpc", MODEL, _cost(True), MPCSettings(horizon_steps=10, dt_s=0.2, jit=j)).setup()
        for j in (False, True)
    ]
    libs = sorted((tmp_path / "cache").glob("nlp_*.so"))
    assert len(libs) == 2  # the NLP of the warm and the cold solver, and the derivatives' finiteness check
    mtime = [lib.stat().st_mtime_ns for lib in libs]
    again = make_controller("nmpc", MODEL, _cost(True), MPCSettings(horizon_steps=10, dt_s=0.2, jit=True)).setup()
    assert sorted((tmp_path / "cache").glob("nlp_*.so")) == libs and [lib.stat().st_mtime_ns for lib in libs] == mtime
    for x, t in (([0.0, 0.0], 0.0), ([0.3, -0.2], 0.2), ([0.5, 0.1], 0.4)):
        (u0, r0), (u1, r1), (u2, r2) = (c.step(np.array(x), t) for c in (*ctrls, again))
        assert r0.success and r1.success and r1.iterations == r0.iterations == r2.iterations
        np.testing.assert_allclose(r1.predicted_states, r0.predicted_states, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r2.predicted_inputs, r0.predicted_inputs, rtol=0, atol=1e-12)
        np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-12)
