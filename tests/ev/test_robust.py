"""Tube-style tightening: the error bound, its propagation, and the tightened LTV controller."""

import numpy as np
import pytest

from sindyc_ev.ev.campaign import Scenario, ScenarioSettings, prepare_campaign, run_task
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.robust import (
    ErrorBound,
    ParameterBox,
    TubeLTVMPC,
    TubeSettings,
    one_step_error_bound,
    parameter_corners,
    perturbed_params,
    tube_margins,
)
from sindyc_ev.signals import excite


@pytest.fixture(scope="module")
def data():
    model = make_model("general")
    return model, [excite(model, "driving", duration_s=300.0, dt_s=1.0, seed=3)]


def test_settings_are_validated():
    with pytest.raises(ValueError, match="mass_rel"):
        ParameterBox(mass_rel=-0.1)
    with pytest.raises(ValueError, match="speed_contraction"):
        TubeSettings(speed_contraction=1.5)
    with pytest.raises(ValueError, match="noise_bound"):
        TubeSettings(noise_bound={"v_mps": -1.0})


def test_perturbed_params_and_corners():
    p = make_model("general").params
    q = perturbed_params(
        p, mass_factor=1.1, drag_factor=0.9, resistance_factor=1.2, regen_delta=-0.05, ambient_temp_c=5.0
    )
    assert q.vehicle.mass_kg == pytest.approx(1.1 * p.vehicle.mass_kg)
    assert q.vehicle.drag_coeff == pytest.approx(0.9 * p.vehicle.drag_coeff)
    assert q.battery.resistance_ohm == pytest.approx(1.2 * p.battery.resistance_ohm)
    assert q.vehicle.regen_efficiency == pytest.approx(p.vehicle.regen_efficiency - 0.05)
    assert q.thermal.ambient_temp_c == 5.0 and p.vehicle.mass_kg == 2063.0  # nominal untouched
    corners = parameter_corners(p, ParameterBox())
    assert len(corners) == 17 and corners[0] is p
    assert {round(c.vehicle.mass_kg / p.vehicle.mass_kg, 6) for c in corners[1:]} == {0.9, 1.1}


def test_the_true_model_has_no_error_on_its_own_data_and_mismatch_adds_error(data):
    model, trajs = data
    exact = one_step_error_bound(model, trajs, substeps=10)
    assert max(exact.one_step) < 1e-8  # same model, same RK4 step as the data
    small = one_step_error_bound(model, trajs, box=ParameterBox(0.05, 0.05, 0.1, 0.02))
    big = one_step_error_bound(model, trajs, box=ParameterBox())
    assert big.n_corners == 18 and max(big.per_corner_max[0]) < 1e-3  # row 0: the data (RK4 4 vs 10 sub-steps)
    assert all(b > s > 0 for b, s in zip(big.one_step, small.one_step))
    # a heavier vehicle accelerates less: the speed error is about 10 % of the speed change per step
    dv = max(np.abs(np.diff(t["v_mps"])).max() for t in trajs)
    assert 0.05 * dv < big.one_step[1] < 0.2 * dv
    # the force envelope keeps only the gentle samples, hence a smaller bound
    env = one_step_error_bound(model, trajs, box=ParameterBox(), max_force_n=3000.0)
    assert env.n_samples < big.n_samples and env.one_step[1] < big.one_step[1]


def test_margins_accumulate_and_contract(data):
    model, trajs = data
    b = ErrorBound(("s_m", "v_mps", "soc_pct"), (0.1, 0.2, 0.001), 1.0, 10, 1, 1.0)
    m = tube_margins(b, 5, settings=TubeSettings(noise_bound={"v_mps": 0.05}, max_band_margin_mps=0.9))
    # without dynamics: e_k = n̄ + k w, capped at max_band_margin_mps
    np.testing.assert_allclose(m["band_margin_mps"], [0.25, 0.45, 0.65, 0.85, 0.9])
    np.testing.assert_allclose(m["soc_margin_pct"], 0.001 * np.arange(1, 6))
    capped = tube_margins(b, 5, settings=TubeSettings(max_soc_margin_pct=0.0025))
    np.testing.assert_allclose(capped["soc_margin_pct"], [0.001, 0.002, 0.0025, 0.0025, 0.0025])
    assert np.array(capped["stage_bounds"])[-1, 2] == pytest.approx(0.005)  # the bound itself is not capped
    open_loop = tube_margins(b, 20, model=model, trajectories=trajs, settings=TubeSettings(speed_contraction=1.0))
    tube = tube_margins(b, 20, model=model, trajectories=trajs, settings=TubeSettings(speed_contraction=0.5))
    ol, tb = np.array(open_loop["band_margin_mps"]), np.array(tube["band_margin_mps"])
    assert np.all(np.diff(tb) >= -1e-12) and np.all(tb <= ol + 1e-12)
    assert tb[0] == pytest.approx(0.2, rel=1e-9)  # stage 1 is the one-step bound itself
    assert tb[-1] == pytest.approx(0.2 / (1 - 0.5), rel=0.05)  # geometric limit w / (1 − ρ)
    assert tube["feedback_gain_n_per_mps"] < 0  # more force when slower than the nominal


@pytest.fixture(scope="module")
def ctx():
    # noise-free scenarios: the constructed case isolates model mismatch
    return prepare_campaign(
        ["ltv", "ltv-robust"],
        duration_s=200,
        quick=True,
        keep_traces=False,
        scenario_settings=ScenarioSettings(noise_std=()),
    )


def test_robust_settings_carry_margins_and_the_force_envelope(ctx):
    s = ctx.economic["ltv-robust"]
    assert len(s.band_margin_mps) == ctx.settings["ltv-robust"].horizon_steps and s.band_margin_mps[0] > 0
    assert s.max_force_n == 6000.0 and ctx.economic["ltv"].band_margin_mps == ()
    assert ctx.info["robust"]["error_bound"]["one_step"]["v_mps"] == pytest.approx(s.band_margin_mps[0])


@pytest.mark.parametrize("mass, drag, regen", [(1.1, 1.1, -0.05), (0.9, 0.9, 0.05)])
def test_tightened_controller_stays_inside_the_band_where_the_nominal_one_does_not(ctx, mass, drag, regen):
    sc = Scenario(0, 0, 11, 0, 0, mass, drag, 1.2, regen, 90.0, 25.0, 25.0)
    nominal, robust = run_task(ctx, "ltv", sc), run_task(ctx, "ltv-robust", sc)
    assert nominal["max_band_violation_mps"] > 0.08 and nominal["band_violations"] >= 5
    assert robust["band_violations"] == 0 and robust["max_band_violation_mps"] < 0.05
    assert robust["fallback_steps"] == 0 and abs(robust["final_distance_error_m"]) < 2.0
    assert robust["battery_energy_wh"] > nominal["battery_energy_wh"]  # robustness is paid in energy


def test_stops_are_not_tightened(ctx):
    from sindyc_ev.ev.campaign import _controller
    from sindyc_ev.ev.road import nominal_road
    from sindyc_ev.simulation import Trajectory

    model = make_model("general")
    plan = Trajectory(
        model.name, model.state_names, model.input_names, ctx.plan_time_s, ctx.plan_states, ctx.plan_inputs, {}
    )
    road = nominal_road(load_cycle("ftp75").head(200))
    ctrl = _controller(ctx, "ltv-robust", plan, road).setup()
    x = np.array(ctx.plan_states[0])
    _, _, _, lo, up = ctrl._step_data(x, 0.0)  # the FTP-75 starts with a 20-s stop
    h, m = ctrl.lay.h, np.array(ctrl.cost.settings.band_margin_mps)
    ns = ctrl.structure.n_soft  # soft rows: lower rows of every soft state, then upper rows
    assert ctrl.structure.soft_states[0] == model.states.v_mps
    band_lo, band_hi = lo[ctrl.r_soft : ctrl.r_soft + h], up[ctrl.r_soft + ns * h : ctrl.r_soft + ns * h + h]
    assert np.all(band_lo[:10] == 0.0)  # the floor v = 0 stays the lower edge
    np.testing.assert_allclose(band_hi[:10], np.maximum(1.5 - m[:10], 0.75))
    assert isinstance(ctrl, TubeLTVMPC) and ctrl.name == "ltv-robust"
