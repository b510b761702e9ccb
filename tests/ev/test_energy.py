"""Energy audit and stop handling (issue 15, items 1 and 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.errors import DataError, ParameterError
from sindyc_ev.ev.baseline import drive_cycle_exactly
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.dp_reference import dp_energy_reference
from sindyc_ev.ev.energy import AUDIT_KEYS, PART_KEYS, energy_audit, power_parts_w
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.params import EVParams
from sindyc_ev.ev.planner import Planner
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.ev.road import nominal_road, speed_band
from sindyc_ev.simulation import simulate

CYCLE = load_cycle("udds").head(300.0)


@pytest.mark.parametrize(
    "name, params",
    [
        ("general", None),
        ("thermal", None),
        ("thermal-rbatt", None),
        ("general", EVParams().replace(copper_loss_s=0.01, auxiliary_power_w=300.0, road_angle_rad=0.02)),
        ("general", EVParams(power_reading="simulink")),
    ],
)
def test_parts_add_up_to_the_battery_energy(name, params):
    model = make_model(name, params)
    x0 = model.default_x0()
    traj = drive_cycle_exactly(model, CYCLE, x0).to_trajectory()
    if model.has_temperature:  # cool part of the time
        u = traj.inputs.copy()
        u[100:200, model.inputs.index("p_cool_w")] = 600.0
        traj = simulate(model, traj.time_s, x0, u, check_power=False)
    audit = energy_audit(model, traj)
    assert set(AUDIT_KEYS) <= set(audit)
    assert abs(audit["residual_pct"]) < 0.1
    assert audit["sum_of_parts"] == pytest.approx(sum(audit[k] for k in PART_KEYS))
    assert audit["aerodynamic"] > 0 and audit["rolling"] > 0 and audit["regen_loss"] > 0
    assert audit["friction_brake"] == 0.0
    if params is not None and params.powertrain.auxiliary_power_w:
        # the auxiliary load alone over the run, by hand: 300 W for 300 s = 25 Wh (plus copper losses)
        assert audit["drivetrain_loss"] > 300.0 * 300.0 / 3600.0
        assert audit["grade"] == pytest.approx(
            params.vehicle.mass_kg * 9.81 * np.sin(0.02) * (traj.states[-1, 0] - traj.states[0, 0]) / 3600.0, rel=0.02
        )
    else:
        assert audit["drivetrain_loss"] == 0.0 and audit["grade"] == 0.0
    assert (audit["cooling"] > 0) == model.has_temperature


def test_kinetic_part_is_the_change_of_kinetic_energy():
    model = make_model("general")
    t = np.arange(0.0, 31.0)
    u = np.column_stack([np.full(t.size, 3000.0), np.zeros(t.size)])
    traj = simulate(model, t, model.default_x0(), u)
    audit = energy_audit(model, traj)
    v0, v1 = traj["v_mps"][0], traj["v_mps"][-1]
    assert audit["kinetic_change"] == pytest.approx(
        0.5 * model.params.vehicle.effective_mass_kg * (v1**2 - v0**2) / 3600.0, rel=1e-4
    )


def test_power_parts_add_up_pointwise_to_the_chemical_power():
    model = make_model("thermal-rbatt")
    rng = np.random.default_rng(3)
    x = np.column_stack([np.zeros(50), rng.uniform(0, 30, 50), rng.uniform(40, 95, 50), rng.uniform(15, 35, 50)])
    u = np.column_stack(
        [rng.uniform(0, 3000, 50) * (rng.uniform(size=50) > 0.5), np.zeros(50), rng.uniform(0, 1000, 50)]
    )
    u[:, 1] = np.where(u[:, 0] == 0, rng.uniform(0, 3000, 50), 0.0)
    p = power_parts_w(model, x, u)
    np.testing.assert_allclose(sum(p[k] for k in PART_KEYS), p["chemical"], rtol=1e-10, atol=1e-6)


def test_audit_refuses_a_failed_run_and_another_system():
    model = make_model("general")
    traj = drive_cycle_exactly(model, CYCLE).to_trajectory()
    bad = traj.replace(states=np.where(np.arange(traj.states.shape[0])[:, None] > 10, np.nan, traj.states))
    with pytest.raises(DataError, match="non-finite"):
        energy_audit(model, bad)
    from sindyc_ev.systems import make_system

    with pytest.raises(DataError, match="EV plant"):
        energy_audit(make_system("pendulum"), traj)


def test_speed_band_holds_at_the_stops():
    v = np.array([0.0, 1.0, 0.0, 0.0, 5.0])
    lo, hi = speed_band(v, 1.5, 50.0, "hold")
    assert hi.tolist() == [0.0, 2.5, 0.0, 0.0, 6.5] and lo.tolist() == [0.0, 0.0, 0.0, 0.0, 3.5]
    with pytest.raises(ParameterError, match="stops"):
        speed_band(v, 1.5, 50.0, "roll")
    road = nominal_road(CYCLE, stops="hold")
    assert np.all(road.upper_mps[CYCLE.speed_mps == 0] == 0.0)


def test_hold_plans_stand_still_at_the_stops_and_the_dp_agrees():
    model = make_model("general")
    stops = CYCLE.speed_mps == 0
    creep = Planner(model, CYCLE, PlannerSettings(stops="creep")).plan()
    hold = Planner(model, CYCLE, PlannerSettings(stops="hold")).plan()
    v_creep, v_hold = creep.states[:, model.states.index("v_mps")], hold.states[:, model.states.index("v_mps")]
    assert v_creep[stops].max() > 0.5  # the thesis's band: it creeps through the stops
    assert np.abs(v_hold[stops]).max() < 1e-6
    assert hold.battery_energy_wh > creep.battery_energy_wh  # creeping is worth something
    for settings, plan in ((PlannerSettings(stops="creep"), creep), (PlannerSettings(stops="hold"), hold)):
        dp = dp_energy_reference(model, CYCLE, settings=settings, n_speeds=41)
        assert dp.feasible
        assert abs(plan.battery_energy_wh / dp.battery_energy_wh - 1.0) < 0.005


def test_plan_and_mpc_write_the_energy_audit(tmp_path, capsys):
    assert main(["plan", "--cycle", "udds", "--stops", "hold", "--out", str(tmp_path / "plan")]) == 0
    m = json.loads((tmp_path / "plan" / "metrics.json").read_text())
    for key in ("energy_audit_wh", "baseline_energy_audit_wh"):
        assert set(AUDIT_KEYS) <= set(m[key]) and abs(m[key]["residual_pct"]) < 0.1
    assert m["settings"]["stops"] == "hold"
    assert (
        main(
            [
                "mpc",
                "--controller",
                "qp-osqp",
                "--duration",
                "120",
                "--quick",
                "--no-progress",
                "--out",
                str(tmp_path / "mpc"),
            ]
        )
        == 0
    )
    m = json.loads((tmp_path / "mpc" / "metrics.json").read_text())
    assert m["energy_audit_wh"]["battery"] == pytest.approx(m["battery_energy_wh"], rel=1e-9)
    assert abs(m["energy_audit_wh"]["residual_pct"]) < 0.1
    capsys.readouterr()


def test_the_inverse_dynamics_on_threads_is_the_serial_one_bit_for_bit(monkeypatch):
    """drive_cycle_exactly's bisection maps the step over the intervals on CasADi's threads: the same states and
    inputs as the serial map, to the bit."""
    import sindyc_ev.ev.baseline as baseline
    from sindyc_ev.parallel import map_threads

    model, cycle = make_model("thermal"), load_cycle("udds").head(300)
    threaded = drive_cycle_exactly(model, cycle)  # (on every usable core; on one, both runs are serial)
    monkeypatch.setattr(baseline, "map_threads", lambda threads, n: ())
    serial = drive_cycle_exactly(model, cycle)
    assert threaded.states.tobytes() == serial.states.tobytes()
    assert threaded.inputs.tobytes() == serial.inputs.tobytes()
    assert map_threads(2, 1) == () and map_threads(1, 10) == () and map_threads(2, 10) == ("thread", 2)
