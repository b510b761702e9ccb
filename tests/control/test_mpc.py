"""Low-level controllers: agreement between formulations and solvers, and closed-loop correctness."""

import numpy as np
import pytest

from sindyc_ev.control.nmpc import NMPC
from sindyc_ev.control.qp.assembly import zoh_discretise
from sindyc_ev.control.qp.cvxpy_backend import QPMPC
from sindyc_ev.control.qp.ltv import LTVMPC
from sindyc_ev.control.qp.osqp_backend import OSQPMPC
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.economic import EconomicCost, EconomicSettings, net_force
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road, perturbed_road
from sindyc_ev.ev.windows import horizon_data
from tests._helpers import LinearModel, cycle_plan


@pytest.fixture(scope="module")
def setup125():
    model = make_model("general")
    cycle = load_cycle("ftp75").head(125)  # ends at the first stop
    return model, cycle, cycle_plan(model, cycle), nominal_road(cycle)


def test_settings_validation():
    with pytest.raises(ValueError, match="horizon_steps"):
        MPCSettings(horizon_steps=1)
    with pytest.raises(ValueError, match="track_weight"):
        EconomicSettings(track_weight_wh_per_mps2=-1.0)


def test_zoh_discretisation_matches_simulation():
    model = make_model("general")
    x0, u0 = np.array([0.0, 10.0, 80.0]), np.array([800.0, 0.0])
    a, b, c = model.linearize(x0, u0)
    ad, bd, cd = zoh_discretise(a, b, c, 1.0)
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, x: a @ x + b @ u0 + c, (0, 1), x0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ad @ x0 + bd @ u0 + cd, sol.y[:, -1], rtol=1e-10, atol=1e-9)


def test_net_force():
    u, changed = net_force(np.array([500.0, 200.0]), 0, 1)
    assert changed and u.tolist() == [300.0, 0.0]
    u, changed = net_force(np.array([0.0, 200.0]), 0, 1)
    assert not changed and u.tolist() == [0.0, 200.0]


def test_cvxpy_and_osqp_direct_solve_the_same_qp(setup125):
    model, cycle, plan, road = setup125
    lin = LinearModel(model, np.array([500.0, 10.0, 90.0]), np.array([500.0, 0.0]))
    tight = MPCSettings(tol=1e-8, max_iter=2000)  # compare the formulations, not the tolerances
    a = QPMPC(lin, EconomicCost(plan, road), tight).setup()
    b = OSQPMPC(lin, EconomicCost(plan, road), tight).setup()
    assert a.problem.is_dpp()
    for t in (10.0, 40.0, 90.0):
        x = plan.states[int(t)] + np.array([3.0, 0.4, -0.2])
        ua, ra = a.step(x, t)
        ub, rb = b.step(x, t)
        assert ra.success and rb.success
        np.testing.assert_allclose(ra.predicted_states[:, 1], rb.predicted_states[:, 1], atol=1e-3)
        np.testing.assert_allclose(ua, ub, atol=2.0)  # N, of forces up to a few kN


def test_qp_and_nmpc_agree_on_a_linear_model(setup125):
    """On an LTI model the NMPC's NLP is a QP: IPOPT and OSQP must find the same optimum."""
    model, cycle, plan, road = setup125
    lin = LinearModel(model, np.array([500.0, 10.0, 90.0]), np.array([500.0, 0.0]))
    settings = EconomicSettings(complementarity_penalty_wh_per_kn2=0.0)
    nmpc = NMPC(lin, EconomicCost(plan, road, settings), scheme="rk4").setup()
    qp = OSQPMPC(lin, EconomicCost(plan, road, settings)).setup()
    x = plan.states[30] + np.array([0.0, 0.5, 0.0])
    un, rn = nmpc.step(x, 30.0)
    uq, rq = qp.step(x, 30.0)
    assert rn.success and rq.success
    # RK4 with 5 sub-steps vs the exact ZOH discretisation: close, not identical
    np.testing.assert_allclose(rn.predicted_states[:, 1], rq.predicted_states[:, 1], atol=0.02)
    np.testing.assert_allclose(un, uq, atol=60.0)


@pytest.mark.parametrize("cls", [NMPC, LTVMPC, OSQPMPC])
def test_closed_loop_on_nominal_road(setup125, cls):
    model, cycle, plan, road = setup125
    ctrl = cls(model, EconomicCost(plan, road)).setup()
    res = run_closed_loop(ctrl, model, plan, road, progress=False)
    m = res.metrics
    assert m["fallback_steps"] == 0
    assert m["max_band_violation_mps"] <= 0.05
    assert abs(m["final_distance_error_m"]) <= 2.0 + 1e-6
    assert m["simultaneous_acc_brake_steps"] == 0
    assert res.trajectory["v_mps"][-1] <= road.upper_mps[-1] + 0.05  # the cycle ends at rest


def test_ltv_and_nmpc_reach_the_same_energy(setup125):
    model, cycle, plan, road = setup125
    e = {}
    for cls in (NMPC, LTVMPC):
        res = run_closed_loop(cls(model, EconomicCost(plan, road)).setup(), model, plan, road, progress=False)
        e[cls.name] = res.metrics["battery_energy_wh"]
    assert e["ltv"] == pytest.approx(e["nmpc"], rel=0.01)


def test_perturbed_road_band_is_respected():
    model = make_model("general")
    cycle = load_cycle("ftp75").head(125)
    plan = cycle_plan(model, cycle)
    road = perturbed_road(cycle, seed=4, max_deviation_mps=2.5)
    ctrl = LTVMPC(model, EconomicCost(plan, road)).setup()
    res = run_closed_loop(ctrl, model, plan, road, progress=False)
    assert res.metrics["max_band_violation_mps"] <= 0.05
    # the plan itself leaves the perturbed band somewhere: the low level had to deviate from it
    assert road.band_violation_mps(plan.time_s, plan.states[:, 1]).max() > 0.1


def test_thermal_model_with_cooling_input():
    model = make_model("thermal")
    cycle = load_cycle("ftp75").head(60)
    plan = cycle_plan(model, cycle)
    road = nominal_road(cycle)
    res = run_closed_loop(NMPC(model, EconomicCost(plan, road)).setup(), model, plan, road, progress=False)
    assert res.metrics["fallback_steps"] == 0 and res.metrics["max_band_violation_mps"] <= 0.05
    assert res.trajectory.states.shape[1] == 4 and np.all(res.trajectory["p_cool_w"] >= 0)


def test_horizon_data_pads_past_the_end(setup125):
    model, cycle, plan, road = setup125
    d = horizon_data(plan, road, 120.0, 20)
    assert d.v_plan_mps.shape == (20,) and d.plan_states.shape == (21, 3)
    assert d.s_target_m == pytest.approx(cycle.distance_m[-1]) and d.distance_stage == 5
    assert np.all(d.upper_mps[-15:] == road.upper_mps[-1])
    assert horizon_data(plan, road, 10.0, 20).distance_stage == 20


def test_band_margin_tightens_the_closed_loop(setup125):
    from sindyc_ev.ev.experiments import plan_trip

    model, cycle, _, road = setup125
    plan = plan_trip(model, cycle).to_trajectory()  # energy-optimal: rides the band's edges
    with pytest.raises(ValueError, match="band_margin_mps"):
        LTVMPC(model, EconomicCost(plan, road, EconomicSettings(band_margin_mps=(0.3,) * 5))).setup()
    lo, hi = road.lower_mps, road.upper_mps
    inner = (hi - lo) > 1.0  # where the tightened band stays open
    inner[0] = False  # the initial state is given, not controlled
    clearance = {}
    for margin in (0.0, 0.4):
        cost = EconomicCost(plan, road, EconomicSettings(band_margin_mps=(margin,) * 20))
        res = run_closed_loop(LTVMPC(model, cost).setup(), model, plan, road, progress=False)
        v = res.trajectory["v_mps"]
        # a lower edge at v = 0 (stops) is not tightened: only the upper edge counts there
        below = np.where(lo > 0.0, v - lo, np.inf)
        clearance[margin] = np.minimum(below, hi - v)[inner]
    # up to the prediction error of one real-time iteration near standstill (< 0.1 m/s)
    assert clearance[0.4].min() >= 0.4 - 0.1
    assert clearance[0.0].min() < 0.05  # the nominal controller rides the band's edge
    near_edge = {m: np.count_nonzero(c < 0.3) for m, c in clearance.items()}
    assert near_edge[0.4] < near_edge[0.0] / 2


def test_state_margins_raise_the_soc_floor():
    model = make_model("thermal")
    cycle = load_cycle("ftp75").head(60)
    s = EconomicSettings(soc_margin_pct=tuple(0.01 * k for k in range(1, 21)), temp_margin_c=(1.0,) * 20)
    cost = EconomicCost(cycle_plan(model, cycle), nominal_road(cycle), s)
    cs = cost.bind(model, MPCSettings())
    assert [model.state_names[i] for i in cs.soft_states] == ["v_mps", "soc_pct", "temp_c"]
    d = cost.data(0.0, model.default_x0(), np.zeros(3))
    lo, hi = d.soft_lower, d.soft_upper  # (H, soft states): band, SOC, T
    assert lo.shape == (20, 3) and lo[0, 1] == pytest.approx(30.01) and lo[-1, 1] == pytest.approx(30.2)
    assert lo[0, 2] == 11.0 and hi[0, 2] == 39.0 and hi[0, 1] == 100.0
    # only the plant's own bound is hard: v >= 0
    assert cs.hard_lower.tolist()[1] == 0.0 and np.isinf(cs.hard_lower[[0, 2, 3]]).all()


def test_horizon_windows_equal_the_reference(setup125):
    from sindyc_ev.ev.windows import HorizonWindows

    model, cycle, plan, road = setup125
    for margin in ((), (0.3,) * 20):
        win = HorizonWindows(plan, road, 20, 1.0, margin)
        # every step of the grid (prepared at construction, the trip's end among them), off the grid, past the end
        grid = plan.time_s[0] + np.arange(win.t_grid.size - 20)
        for t in [*grid.tolist(), 33.5, float(win.t_grid[-1]) + 3.0]:
            a, b = win.at(t), horizon_data(plan, road, t, 20, 1.0, margin)
            for field in ("v_plan_mps", "lower_mps", "upper_mps", "plan_states", "plan_inputs"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert (a.s_target_m, a.distance_stage) == (b.s_target_m, b.distance_stage)
        assert not win.at(17.0).v_plan_mps.flags.writeable  # views of the shared arrays: read-only
        near, on = win.at(17.0 + 1e-12), win.at(17.0)  # within rounding of the grid: the grid's step
        for field in ("v_plan_mps", "lower_mps", "upper_mps", "plan_states", "plan_inputs"):
            np.testing.assert_array_equal(getattr(near, field), getattr(on, field))
        assert (near.s_target_m, near.distance_stage) == (on.s_target_m, on.distance_stage)
