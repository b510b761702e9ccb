"""Vehicle parameters from the command line: ``--set``, ``--params``, ``--vehicle``; ``EVParams.replace``;
the parameter layers of :mod:`sindyc_ev.ev.config`; the coast-down road load and the powertrain losses.

The energy checks compare the CLI's output with a hand computation that uses none of the package's
model code (only the cycle's speed samples and the thesis's constants, written out below).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sindyc_ev.cli import build_parser, main
from sindyc_ev.errors import ConfigError, ParameterError
from sindyc_ev.ev.config import StudyConfig, load_config, load_params, params_toml
from sindyc_ev.ev.params import BatteryParams, EVParams, PowertrainParams, VehicleParams

# The thesis's constants, written out by hand (checked once against EVParams() below).
M_DEFAULT = 2063.0
C_R, G, RHO, AREA, C_D = 0.011, 9.81, 1.293, 2.22, 0.23
INERTIA, ETA, V_OC, R_BATT, V_S = 1.08, 0.75, 400.0, 0.044, 0.5

CYCLE_SAMPLES = 164  # UDDS t = 0..163 s: the first hill (1.08 km) and the stop after it


# -- helpers ---------------------------------------------------------------------------------------------
def _short_udds(path: Path) -> tuple[Path, np.ndarray]:
    """The first 164 s of UDDS (its first hill, ending in the stop at 125–163 s) as a CSV."""
    from sindyc_ev.ev.cycles import load_cycle

    udds = load_cycle("udds")
    t = np.asarray(udds.time_s, dtype=float)[:CYCLE_SAMPLES]
    v = np.asarray(udds.speed_mps, dtype=float)[:CYCLE_SAMPLES]
    assert udds.dt_s == 1.0 and v[0] == 0.0 and v[-1] == 0.0 and v.max() > 10.0
    path.write_text("t_s,speed_mps\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(), v.tolist())))
    return path, v


def hand_baseline_wh(speed_mps: np.ndarray, mass_kg: float, dt_s: float = 1.0) -> float:
    """Battery energy of following ``speed_mps`` exactly, by hand (midpoint force per interval).

    F = m_e·Δv/dt + C_r·m·g·tanh(v̄/0.5) + ½ρAC_d·v̄², P = F·v̄ (traction) or η·F·v̄ (braking),
    I = 2P / (V_oc + sqrt(V_oc² − 4RP)), E = V_oc·ΣI·dt / 3600.
    """
    m_e = INERTIA * mass_kg
    charge_as = 0.0
    for v0, v1 in zip(speed_mps[:-1], speed_mps[1:]):
        v_bar = 0.5 * (v0 + v1)
        force = m_e * (v1 - v0) / dt_s + C_R * mass_kg * G * math.tanh(v_bar / V_S) + 0.5 * RHO * AREA * C_D * v_bar**2
        power = force * v_bar if force > 0 else ETA * force * v_bar
        charge_as += 2.0 * power / (V_OC + math.sqrt(V_OC**2 - 4.0 * R_BATT * power)) * dt_s
    return V_OC * charge_as / 3600.0


def _stderr_of(capsys) -> str:
    return capsys.readouterr().err


def test_hand_constants_are_the_defaults():
    p = EVParams()
    v, b = p.vehicle, p.battery
    assert (v.mass_kg, v.rolling_coeff, v.gravity_mps2, v.air_density_kgpm3) == (M_DEFAULT, C_R, G, RHO)
    assert (v.frontal_area_m2, v.drag_coeff, v.inertia_factor, v.regen_efficiency) == (AREA, C_D, INERTIA, ETA)
    assert (b.open_circuit_voltage_v, b.resistance_ohm, p.smoothing.standstill_speed_mps) == (V_OC, R_BATT, V_S)
    assert p.power_reading == "eq5" and p.powertrain.lossless and v.road_load == "cr_cd"


# -- 1. plan --set vehicle.mass_kg=1600 -------------------------------------------------------------------
@pytest.fixture(scope="module")
def plan_runs(tmp_path_factory):
    """``plan`` on the short cycle with the default mass and with ``--set vehicle.mass_kg=1600``."""
    root = tmp_path_factory.mktemp("plan")
    cycle, speed = _short_udds(root / "udds164.csv")
    runs = {}
    for mass, extra in ((M_DEFAULT, []), (1600.0, ["--set", "vehicle.mass_kg=1600"])):
        out = root / f"m{int(mass)}"
        assert main(["plan", "--cycle", str(cycle), "--out", str(out), *extra]) == 0
        runs[mass] = {"out": out, "metrics": json.loads((out / "metrics.json").read_text())}
    return runs, speed


def test_plan_records_the_set_mass(plan_runs):
    runs, _ = plan_runs
    light = runs[1600.0]["out"] / "params.toml"
    assert tomllib.loads(light.read_text())["vehicle"]["mass_kg"] == 1600.0
    assert load_params(light) == EVParams().replace(mass_kg=1600.0)
    assert load_params(runs[M_DEFAULT]["out"] / "params.toml") == EVParams()


def test_plan_baseline_energy_matches_hand_computation(plan_runs):
    """The baseline (driving the cycle exactly) against the hand model, for both masses and their difference.

    The hand model takes the midpoint force of each interval instead of the plant's held input
    integrated with RK4 (and ignores the tiny speed the tanh standstill leaves at stops); on this
    cycle the two agree to ~0.01 % (measured: −0.008 % at 2063 kg, −0.014 % at 1600 kg, +0.02 % on
    the difference). 0.5 % on each energy and 1 % on the difference leave a wide margin for the
    approximation, yet catch any mass term that is dropped or not set (the 463 kg change moves the
    energy by ~20 %; dropping e.g. the inertia factor's 8 % from the 1600 kg run would move it by
    several %).
    """
    runs, speed = plan_runs
    hand = {m: hand_baseline_wh(speed, m) for m in (M_DEFAULT, 1600.0)}
    code = {m: runs[m]["metrics"]["baseline_energy_wh"] for m in (M_DEFAULT, 1600.0)}
    for m in hand:
        assert code[m] == pytest.approx(hand[m], rel=5e-3), (m, code[m], hand[m])
        assert runs[m]["metrics"]["baseline"]["max_speed_error_mps"] < 0.05
    d_hand, d_code = hand[M_DEFAULT] - hand[1600.0], code[M_DEFAULT] - code[1600.0]
    assert d_hand > 15.0  # a lighter car needs clearly less energy (~20 Wh of ~104 Wh here)
    assert d_code == pytest.approx(d_hand, rel=1e-2), (d_code, d_hand)


def test_plan_energy_moves_with_the_mass(plan_runs):
    runs, _ = plan_runs
    heavy, light = runs[M_DEFAULT]["metrics"], runs[1600.0]["metrics"]
    assert light["battery_energy_wh"] < heavy["battery_energy_wh"]
    assert light["baseline_energy_wh"] < heavy["baseline_energy_wh"]
    for m in (heavy, light):  # the plan saves against the baseline on the same (set) model
        assert 0 < m["battery_energy_wh"] < m["baseline_energy_wh"]
    # the optimised energy scales about like the baseline's (both ~ mass-dominated on this urban hill)
    ratio_plan = light["battery_energy_wh"] / heavy["battery_energy_wh"]
    ratio_base = light["baseline_energy_wh"] / heavy["baseline_energy_wh"]
    assert ratio_plan == pytest.approx(ratio_base, abs=0.05)


# -- 2. EVParams.replace ---------------------------------------------------------------------------------
def test_replace_flat_dotted_and_group_keys():
    p = EVParams()
    assert p.replace(mass_kg=1600).vehicle.mass_kg == 1600
    assert p.replace(mass_kg=1600).vehicle == dataclasses.replace(VehicleParams(), mass_kg=1600)
    q = p.replace(**{"battery.resistance_ohm": 0.05})
    assert q.battery.resistance_ohm == 0.05 and q.vehicle == p.vehicle
    both = p.replace(mass_kg=1700.0, resistance_ohm=0.06, copper_loss_s=0.01, power_reading="simulink")
    assert (both.vehicle.mass_kg, both.battery.resistance_ohm) == (1700.0, 0.06)
    assert both.powertrain.copper_loss_s == 0.01 and both.power_reading == "simulink"
    g = p.replace(vehicle={"mass_kg": 1500.0, "drag_coeff": 0.3})
    assert (g.vehicle.mass_kg, g.vehicle.drag_coeff, g.vehicle.frontal_area_m2) == (1500.0, 0.3, 2.22)
    obj = p.replace(battery=BatteryParams(resistance_ohm=0.07), capacity_as=100000.0)
    assert obj.battery == BatteryParams(resistance_ohm=0.07, capacity_as=100000.0)
    mixed = p.replace(vehicle={"mass_kg": 1500.0}, **{"vehicle.drag_coeff": 0.3})
    assert (mixed.vehicle.mass_kg, mixed.vehicle.drag_coeff) == (1500.0, 0.3)
    assert p == EVParams()  # unchanged (frozen)


def test_replace_unknown_name_suggests():
    with pytest.raises(ParameterError, match="mas_kg") as exc:
        EVParams().replace(mas_kg=1)
    assert "mass_kg" in str(exc.value)
    with pytest.raises(ParameterError, match="did you mean mass_kg"):
        EVParams().replace(vehicle={"mas_kg": 1})
    with pytest.raises(ParameterError, match="vehicle.resistance_ohm"):  # a real field, in another group
        EVParams().replace(**{"vehicle.resistance_ohm": 0.05})
    with pytest.raises(ParameterError, match="unknown parameter group 'foo'"):
        EVParams().replace(**{"foo.mass_kg": 1})


@pytest.mark.parametrize(
    "changes, name",
    [
        ({"mass_kg": -5.0}, "mass_kg"),
        ({"mass_kg": float("nan")}, "mass_kg"),
        ({"regen_efficiency": 1.5}, "regen_efficiency"),
        ({"battery.resistance_ohm": 0.0}, "resistance_ohm"),
        ({"road_load": "polynomial"}, "road_load"),
        ({"road_load": "coastdown"}, "coastdown"),  # no A or C coefficient
        ({"coastdown_a_n": -1.0}, "coastdown_a_n"),
        ({"copper_loss_s": -0.1}, "copper_loss_s"),
        ({"auxiliary_power_w": float("inf")}, "auxiliary_power_w"),
        ({"charger_efficiency": 0.0}, "charger_efficiency"),
        ({"power_reading": "other"}, "power_reading"),
        ({"vehicle": "heavy"}, "vehicle"),
    ],
)
def test_replace_bad_values_raise(changes, name):
    with pytest.raises(ParameterError, match=name):
        EVParams().replace(**changes)


# -- 3. bad --set input on plan ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory):
    return _short_udds(tmp_path_factory.mktemp("cycle") / "udds164.csv")[0]


@pytest.mark.parametrize(
    "setting, expected",
    [
        ("vehicle.mas_kg=1", ["mas_kg", "mass_kg"]),  # unknown key: named, valid keys listed
        ("vehicle.mass_kg=heavy", ["mass_kg", "must be a number", "heavy"]),
        ("vehicle.mass_kg=-5", ["mass_kg", "> 0", "-5"]),
        ("mass_kg=1600", ["SECTION.KEY=VALUE", "mass_kg=1600"]),  # malformed
        ("planner.tol=1", ["planner.tol", "only the vehicle parameters"]),
        ("vehicle.mass_kg=[1, 2]", ["mass_kg", "must be a number"]),
        ("batery.resistance_ohm=0.05", ["batery"]),  # unknown section
    ],
)
def test_plan_bad_set_exits_2(setting, expected, short_cycle, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["plan", "--cycle", str(short_cycle), "--set", setting, "--out", str(out)]) == 2
    err = _stderr_of(capsys)
    assert err.startswith("sindyc-ev plan: error:")
    for text in expected:
        assert text in err, (text, err)
    assert "nothing was written" in err
    assert not out.exists()


def test_set_error_names_the_offending_study_key():
    with pytest.raises(ConfigError) as exc:
        load_params(settings=["study.power_reading=simulink", "study.model=thermal"])
    assert "study.model" in str(exc.value)


def test_set_study_power_reading_is_a_parameter():
    assert load_params(settings=["study.power_reading=simulink"]).power_reading == "simulink"
    with pytest.raises(ConfigError, match="study.model"):
        load_params(settings=["study.model=thermal"])
    with pytest.raises(ConfigError, match="twice"):
        load_params(settings=["vehicle.mass_kg=1600", "vehicle.mass_kg=1700"])


def test_load_config_set_reaches_any_section():
    cfg = load_config(None, ["planner.min_soc_pct=20"])
    assert cfg.planner.min_soc_pct == 20
    assert cfg.params == EVParams()
    with pytest.raises(ConfigError, match="mas_kg"):
        load_config(None, ["vehicle.mas_kg=1"])


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_load_config_layers(tmp_path):
    """vehicle (base_params) < config file < params file < --set, each key from the last layer naming it."""
    base = EVParams().replace(
        mass_kg=1000.0, drag_coeff=0.30, resistance_ohm=0.030, rolling_coeff=0.020, frontal_area_m2=2.0
    )
    config = _write(
        tmp_path / "config.toml",
        "[vehicle]\nmass_kg = 1100.0\ndrag_coeff = 0.31\n"
        "rolling_coeff = 0.021\n[battery]\nresistance_ohm = 0.031\n[planner]\nmin_soc_pct = 25.0\n",
    )
    params = _write(
        tmp_path / "params.toml",
        '[vehicle]\nmass_kg = 1200.0\ndrag_coeff = 0.32\n[planner]\nmin_soc_pct = 40.0\n[study]\nmodel = "thermal"\n',
    )
    cfg = load_config(config, ["vehicle.mass_kg=1300"], base_params=base, params_file=params)
    v = cfg.params.vehicle
    assert v.mass_kg == 1300.0  # --set
    assert v.drag_coeff == 0.32  # params file
    assert v.rolling_coeff == 0.021  # config file
    assert cfg.params.battery.resistance_ohm == 0.031
    assert v.frontal_area_m2 == 2.0  # base_params (--vehicle)
    assert v.air_density_kgpm3 == RHO  # default
    # the params file gives only parameters: its [planner] and [study] model are not used
    assert cfg.planner.min_soc_pct == 25.0 and cfg.study.model == "general"
    # without the top layers
    assert load_config(config, base_params=base).params.vehicle.mass_kg == 1100.0
    assert load_config(None, base_params=base).params == base
    assert load_config(config, params_file=params).params.vehicle == dataclasses.replace(
        VehicleParams(), mass_kg=1200.0, drag_coeff=0.32, rolling_coeff=0.021
    )


def test_load_params_layers(tmp_path):
    base = EVParams().replace(mass_kg=1000.0, drag_coeff=0.30, power_reading="simulink")
    f = _write(tmp_path / "p.toml", "[vehicle]\nmass_kg = 1200.0\n[battery]\nresistance_ohm = 0.05\n")
    p = load_params(f, ["vehicle.mass_kg=1300"], base=base)
    assert (p.vehicle.mass_kg, p.vehicle.drag_coeff, p.battery.resistance_ohm) == (1300.0, 0.30, 0.05)
    assert p.power_reading == "simulink"  # base's, the file names none
    assert load_params(f, base=base).vehicle.mass_kg == 1200.0
    assert load_params() == EVParams()


def test_params_toml_round_trip_all_groups(tmp_path):
    p = EVParams().replace(
        road_load="coastdown",
        coastdown_a_n=150.0,
        coastdown_b_n_per_mps=-1.5,
        coastdown_c_n_per_mps2=0.4,
        copper_loss_s=0.01,
        auxiliary_power_w=300.0,
        charger_efficiency=0.9,
        power_reading="simulink",
        ambient_temp_c=-5.0,
    )
    f = _write(tmp_path / "params.toml", params_toml(p))
    assert load_params(f) == p
    assert load_config(None, params_file=f).params == p


# -- 4. --params FILE.toml on simulate ---------------------------------------------------------------------
SIM = ["simulate", "--model", "general", "--signal", "prbs", "--duration", "60"]


def test_simulate_params_file_is_recorded(tmp_path, capsys):
    f = _write(
        tmp_path / "f.toml",
        "[vehicle]\nmass_kg = 1750.0\n[battery]\nresistance_ohm = 0.05\n[powertrain]\nauxiliary_power_w = 250.0\n",
    )
    expected = EVParams().replace(mass_kg=1750.0, resistance_ohm=0.05, auxiliary_power_w=250.0)
    run1 = tmp_path / "run1"
    assert main([*SIM, "--params", str(f), "--out", str(run1)]) == 0
    recorded = run1 / "params.toml"
    assert tomllib.loads(recorded.read_text())["vehicle"]["mass_kg"] == 1750.0
    assert load_params(recorded) == expected

    # a run folder's own params.toml is accepted by --params, and --set goes on top of it
    run2 = tmp_path / "run2"
    assert main([*SIM, "--params", str(recorded), "--set", "vehicle.drag_coeff=0.3", "--out", str(run2)]) == 0
    assert load_params(run2 / "params.toml") == expected.replace(drag_coeff=0.3)

    # a whole study configuration (a run folder's config.toml) is accepted too
    cfg = dataclasses.replace(StudyConfig(), params=EVParams().replace(mass_kg=1800.0, rolling_coeff=0.012))
    config = _write(tmp_path / "config.toml", cfg.to_toml())
    run3 = tmp_path / "run3"
    assert main([*SIM, "--params", str(config), "--out", str(run3)]) == 0
    assert load_params(run3 / "params.toml") == cfg.params
    default_cfg = _write(tmp_path / "default.toml", StudyConfig().to_toml())
    assert load_params(default_cfg) == EVParams()
    capsys.readouterr()


@pytest.mark.parametrize("kind", ["missing", "directory", "bad-toml", "unknown-section"])
def test_simulate_bad_params_file_exits_2(kind, tmp_path, capsys):
    path = tmp_path / "nope.toml"
    if kind == "directory":
        path.mkdir()
    elif kind == "bad-toml":
        _write(path, "[vehicle\nmass_kg = 1\n")
    elif kind == "unknown-section":
        _write(path, "[params]\na = 1\n")
    out = tmp_path / "out"
    assert main([*SIM, "--params", str(path), "--out", str(out)]) == 2
    err = _stderr_of(capsys)
    assert str(path) in err
    assert {
        "missing": "not found",
        "directory": "directory",
        "bad-toml": "invalid TOML",
        "unknown-section": "[params]",
    }[kind] in err
    assert not out.exists()


# -- 5. a non-vehicle system -------------------------------------------------------------------------------
LV = ["simulate", "--model", "lotka-volterra", "--signal", "prbs", "--duration", "20"]


def test_lotka_volterra_set_is_recorded(tmp_path, capsys):
    out = tmp_path / "lv"
    assert main([*LV, "--set", "params.a=0.6", "--out", str(out)]) == 0
    data = json.loads((out / "params.json").read_text())
    assert data["system"] == "lotka-volterra"
    assert data["params"] == {"a": 0.6, "b": 0.025, "d": 0.005, "g": 0.5}
    assert not (out / "params.toml").exists()
    # a [params] file, with --set over it
    f = _write(tmp_path / "lv.toml", "[params]\nb = 0.03\ng = 0.4\n")
    out2 = tmp_path / "lv2"
    assert main([*LV, "--params", str(f), "--set", "params.g=0.45", "--out", str(out2)]) == 0
    assert json.loads((out2 / "params.json").read_text())["params"] == {"a": 0.5, "b": 0.03, "d": 0.005, "g": 0.45}
    capsys.readouterr()


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--set", "params.aa=0.6"], ["'aa'", "a, b, d, g"]),
        (["--set", "vehicle.mass_kg=1600"], ["params.KEY=VALUE", "vehicle"]),
        (["--vehicle", "Tesla Model 3"], ["--vehicle", "lotka-volterra"]),
    ],
)
def test_lotka_volterra_bad_parameters_exit_2(extra, expected, tmp_path, capsys):
    out = tmp_path / "lv"
    assert main([*LV, *extra, "--out", str(out)]) == 2
    err = _stderr_of(capsys)
    for text in expected:
        assert text in err, (text, err)
    assert not out.exists()


# -- the flags exist on every command that takes parameters -------------------------------------------------
@pytest.mark.parametrize(
    "command", ["simulate", "identify-data", "identify", "plan", "mpc", "compare", "campaign", "track", "run"]
)
def test_commands_have_parameter_flags(command):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    options = {s for a in sub.choices[command]._actions for s in a.option_strings}
    assert {"--vehicle", "--params", "--set"} <= options


# -- 6. road load and powertrain by hand -----------------------------------------------------------------------
SPEEDS = [0.0, 0.3, 1.0, 5.0, 13.4, 30.0]


def test_coastdown_road_load_by_hand():
    from sindyc_ev.ev.physics.longitudinal import resistance_parts_n, road_load_n

    a, b, c = 140.0, 2.5, 0.42
    p = EVParams().replace(road_load="coastdown", coastdown_a_n=a, coastdown_b_n_per_mps=b, coastdown_c_n_per_mps2=c)
    for v in SPEEDS:
        s = math.tanh(v / 0.5)
        expected = a * s + b * v * s + c * v * v
        assert float(road_load_n(v, p)) == pytest.approx(expected, rel=1e-12, abs=1e-12), v
    assert float(road_load_n(0.0, p)) == 0.0
    # C_r, A and C_d are unused by the coast-down form; the mass only enters through the grade
    other = p.replace(rolling_coeff=0.05, drag_coeff=0.5, frontal_area_m2=3.0, mass_kg=1000.0)
    assert float(road_load_n(20.0, other)) == pytest.approx(float(road_load_n(20.0, p)), rel=1e-12)
    # grade adds m·g·sin θ to the moving part
    th = 0.05
    graded = p.replace(road_angle_rad=th)
    moving, drag = resistance_parts_n(10.0, graded)
    assert float(moving) == pytest.approx(a + b * 10.0 + M_DEFAULT * G * math.sin(th), rel=1e-12)
    assert float(drag) == pytest.approx(c * 100.0, rel=1e-12)
    # vectorised
    vs = np.array(SPEEDS)
    np.testing.assert_allclose(road_load_n(vs, p), a * np.tanh(vs / 0.5) * (1 + b / a * vs) + c * vs**2, rtol=1e-12)


def test_default_cr_cd_road_load_by_hand():
    from sindyc_ev.ev.physics.longitudinal import road_load_n

    p = EVParams()
    for m in (M_DEFAULT, 1600.0):
        q = p.replace(mass_kg=m)
        for v in SPEEDS:
            expected = C_R * m * G * math.tanh(v / V_S) + 0.5 * RHO * AREA * C_D * v * v
            assert float(road_load_n(v, q)) == pytest.approx(expected, rel=1e-12, abs=1e-12), (m, v)
    # with a grade: C_r·m·g·cos θ + m·g·sin θ
    th = -0.03
    expected = (C_R * M_DEFAULT * G * math.cos(th) + M_DEFAULT * G * math.sin(th)) * math.tanh(
        8.0 / V_S
    ) + 0.5 * RHO * AREA * C_D * 64.0
    assert float(road_load_n(8.0, p.replace(road_angle_rad=th))) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "f_acc, f_brake, v",
    [(1200.0, 0.0, 10.0), (0.0, 3000.0, 15.0), (0.0, 2000.0, 0.2), (500.0, 800.0, 6.0), (0.0, 0.0, 0.0)],
)
def test_drivetrain_losses_by_hand(f_acc, f_brake, v):
    from sindyc_ev.ev.physics.longitudinal import battery_power_w, drivetrain_loss_w, mechanical_power_w

    k_cu, k_fe, aux, m = 0.02, 0.003, 350.0, 1800.0
    p = EVParams().replace(mass_kg=m, copper_loss_s=k_cu, speed_loss_w_per_kg_mps=k_fe, auxiliary_power_w=aux)
    f_m = f_acc - ETA * math.tanh(v / V_S) * f_brake
    loss = k_cu * f_m**2 / m + k_fe * m * v + aux
    assert float(drivetrain_loss_w(v, f_acc, f_brake, p)) == pytest.approx(loss, rel=1e-12)
    assert float(mechanical_power_w(v, f_acc, f_brake, p)) == pytest.approx(f_m * v, rel=1e-12, abs=1e-9)
    assert float(battery_power_w(v, f_acc, f_brake, p)) == pytest.approx(f_m * v + loss, rel=1e-12)
    # the defaults are lossless: no loss, battery power = mechanical power = (F_acc − η·tanh·F_brake)·v
    d = EVParams()
    assert d.powertrain == PowertrainParams() and d.powertrain.lossless
    assert float(drivetrain_loss_w(v, f_acc, f_brake, d)) == 0.0
    assert float(battery_power_w(v, f_acc, f_brake, d)) == float(mechanical_power_w(v, f_acc, f_brake, d))
    assert float(battery_power_w(v, f_acc, f_brake, d)) == pytest.approx(f_m * v, rel=1e-12, abs=1e-9)


def test_model_battery_power_with_and_without_losses():
    """Through the model's output: the default general model draws exactly (F_acc − η·tanh·F_brake)·v."""
    from sindyc_ev.ev.models import make_model

    x = np.array([0.0, 12.0, 80.0])  # s_m, v_mps, soc_pct
    for u, f_m in ((np.array([900.0, 0.0]), 900.0), (np.array([0.0, 1500.0]), -ETA * math.tanh(12.0 / V_S) * 1500.0)):
        model = make_model("general")
        assert tuple(model.state_names[:3]) == ("s_m", "v_mps", "soc_pct")
        a = model.aux(x, u)
        assert float(np.squeeze(a["battery_power_w"])) == pytest.approx(f_m * 12.0, rel=1e-12)
        p = EVParams().replace(copper_loss_s=0.02, speed_loss_w_per_kg_mps=0.003, auxiliary_power_w=350.0)
        lossy = make_model("general", p)
        loss = 0.02 * f_m**2 / M_DEFAULT + 0.003 * M_DEFAULT * 12.0 + 350.0
        assert float(np.squeeze(lossy.aux(x, u)["battery_power_w"])) == pytest.approx(f_m * 12.0 + loss, rel=1e-12)


def test_bool_is_not_a_number_for_a_parameter():
    with pytest.raises(ParameterError):
        EVParams().replace(mass_kg=True)


def test_dict_params_value_must_keep_its_type(tmp_path, capsys):
    out = tmp_path / "lv_bad"
    code = main(
        [
            "simulate",
            "--model",
            "lotka-volterra",
            "--signal",
            "prbs",
            "--duration",
            "20",
            "--set",
            "params.a=heavy",
            "--out",
            str(out),
        ]
    )
    assert code == 2 and "parameter a of lotka-volterra must be a number" in capsys.readouterr().err
    assert not out.exists()
