"""The study configuration: TOML round trip, defaults, and errors that name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from sindyc_ev.cli import main
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.ev.config import ConfigError, StudyConfig, default_config_toml, load_config, loads_config
from sindyc_ev.ev.economic import EconomicSettings
from sindyc_ev.ev.params import EVParams
from sindyc_ev.ev.planner_settings import PlannerSettings

ROOT = Path(__file__).resolve().parents[2]


def test_default_file_parses_to_the_defaults():
    cfg = loads_config(default_config_toml())
    assert cfg == StudyConfig()
    assert cfg.params == EVParams()
    assert cfg.planner == PlannerSettings()
    assert cfg.mpc == MPCSettings() and cfg.economic == EconomicSettings()


def test_shipped_default_file_equals_config_default(capsys):
    assert main(["config", "--default"]) == 0
    printed = capsys.readouterr().out
    assert printed == default_config_toml()
    assert (ROOT / "configs" / "default.toml").read_text(encoding="utf-8") == printed


def test_default_file_is_commented_and_lists_every_section():
    text = default_config_toml()
    for section in (
        "study",
        "vehicle",
        "battery",
        "thermal",
        "rbatt",
        "smoothing",
        "identification",
        "planner",
        "mpc",
        "controllers",
        "controllers.prediction",
        "road",
    ):
        assert f"\n[{section}]\n" in text
    assert "# Vehicle mass m." in text
    assert "# Prediction horizon H" in text


def test_partial_file_overrides_only_its_keys():
    cfg = loads_config(
        '[vehicle]\nmass_kg = 1800\n[study]\npower_reading = "simulink"\n'
        "[mpc]\nhorizon_steps = 12\nband_margin_mps = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, "
        '0.7, 0.8, 0.9, 1.0, 1.1, 1.2]\n[controllers.prediction]\nltv = "linear"\n'
    )
    assert cfg.params.vehicle.mass_kg == 1800.0 and isinstance(cfg.params.vehicle.mass_kg, float)
    assert cfg.params.vehicle.drag_coeff == EVParams().vehicle.drag_coeff
    assert cfg.params.power_reading == "simulink"
    assert cfg.mpc.horizon_steps == 12 and cfg.economic.band_margin_mps[-1] == 1.2
    assert cfg.economic.track_weight_wh_per_mps2 == EconomicSettings().track_weight_wh_per_mps2
    # a partial prediction table keeps the other controllers' defaults
    assert cfg.controllers.prediction == {
        "nmpc": "true",
        "qp": "linear",
        "qp-osqp": "linear",
        "qp-daqp": "linear",
        "ltv": "linear",
        "ltv-robust": "physics",
    }
    assert loads_config(cfg.to_toml()) == cfg
    assert loads_config(cfg.to_toml(comments=False)) == cfg


def test_quick_mode_shrinks_the_study():
    full, quick = StudyConfig(), StudyConfig().with_quick()
    assert full.cycle_duration_s is None and quick.cycle_duration_s == 300.0
    assert quick.dataset_kwargs()["n_train"] < full.dataset_kwargs()["n_train"]
    assert quick.dataset_kwargs()["test_cycle"] is None and full.dataset_kwargs()["test_cycle"] == "ftp75"
    assert len(quick.thresholds) < len(full.thresholds)
    assert loads_config(quick.to_toml()) == quick  # config.toml of a quick run repeats it


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[vehicle]\nmas_kg = 1800.0\n", ["unknown key 'mas_kg'", "[vehicle]", "valid keys:", "mass_kg"]),
        ("[vehicel]\nmass_kg = 1800.0\n", ["unknown section [vehicel]", "valid sections:", "vehicle"]),
        ('[vehicle]\nmass_kg = "heavy"\n', ["[vehicle] mass_kg", "must be a number", "heavy"]),
        ("[vehicle]\nmass_kg = -5.0\n", ["[vehicle] mass_kg", "> 0"]),
        ("[mpc]\nhorizon_steps = 1\n", ["[mpc] horizon_steps", ">= 2"]),
        ("[mpc]\nhorizon_steps = 2.5\n", ["[mpc] horizon_steps", "integer"]),
        ('[planner]\nobjective = "fast"\n', ["[planner] objective", "energy"]),
        ('[study]\nmodel = "tesla"\n', ["[study] model", "thermal-rbatt"]),
        ('[identification]\nlibraries = ["linear", "poly9"]\n', ["[identification] libraries", "poly9"]),
        ('[controllers]\nnames = ["nmpc", "pid"]\n', ["[controllers] names", "pid", "qp-osqp"]),
        (
            '[controllers.prediction]\nltv = "poly2"\n',
            ["[controllers.prediction] ltv", "poly2", "[identification] libraries"],
        ),
        ('[controllers.prediction]\nqp = "poly3"\n', ["[controllers.prediction] qp", "linear"]),
        ('[controllers.prediction]\nmpc = "true"\n', ["unknown key 'mpc'", "[controllers.prediction]"]),
        ("[road]\nperturbed_seeds = 1\n", ["[road] perturbed_seeds", "array"]),
        ("[road]\nnominal = 1\n", ["[road] nominal", "true or false"]),
        ("[mpc]\ndt_s = 2.0\n", ["[mpc] dt_s", "[identification] dt_s"]),
        ("[study\nmodel = 1\n", ["invalid TOML"]),
        ("study = 3\n", ["[study] must be a table"]),
    ],
)
def test_bad_input_names_the_key(text, expected):
    with pytest.raises(ConfigError) as err:
        loads_config(text, "my.toml")
    for piece in expected:
        assert piece in str(err.value), (piece, str(err.value))


def test_load_config_file_and_missing_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[road]\nperturbed_seeds = [3, 4]\n", encoding="utf-8")
    assert load_config(path).roads() == [None, 3, 4]
    assert load_config(None) == StudyConfig()
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        load_config(tmp_path / "nope.toml")


def test_config_check_command(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text("[mpc]\nhorizon_steps = 10\n", encoding="utf-8")
    assert main(["config", "--check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "horizon_steps = 10" in out and loads_config(out).mpc.horizon_steps == 10
    bad = tmp_path / "bad.toml"
    bad.write_text("[thermal]\nambient_temp = 30.0\n", encoding="utf-8")
    assert main(["config", "--check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'ambient_temp' in section [thermal]" in err and "ambient_temp_c" in err


def test_run_rejects_bad_config_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[mpc]\nhorizon = 10\n", encoding="utf-8")
    out = tmp_path / "run"
    assert main(["run", "--config", str(bad), "--out", str(out), "--quick"]) == 2
    assert "unknown key 'horizon' in section [mpc]" in capsys.readouterr().err
    assert not out.exists()


def test_mpc_section_keys_are_the_contract():
    """``[mpc]`` is read into two dataclasses (the controllers' MPCSettings, the economic cost's
    EconomicSettings); its keys, those of every user's file, stay the same."""
    keys = {
        "horizon_steps",
        "dt_s",
        "track_weight_wh_per_mps2",
        "energy_weight",
        "force_regularisation_wh_per_kn2s",
        "cooling_regularisation_wh_per_kw2s",
        "distance_tolerance_m",
        "distance_slack_weight_per_m",
        "band_slack_weight_per_mps",
        "soc_slack_weight_wh_per_pct",
        "temp_slack_weight_wh_per_c",
        "complementarity_penalty_wh_per_kn2",
        "max_force_n",
        "max_cooling_w",
        "min_soc_pct",
        "min_temp_c",
        "max_temp_c",
        "max_speed_mps",
        "band_margin_mps",
        "soc_margin_pct",
        "temp_margin_c",
        "max_iter",
        "tol",
        "qp_solver",
        "jit",
        "solver",
    }
    assert set(StudyConfig().to_dict()["mpc"]) == keys
    cfg = loads_config("[mpc]\nhorizon_steps = 3\nmax_force_n = 9000.0\nsoc_margin_pct = [0.1, 0.2, 0.3]\ntol = 1e-7\n")
    assert (cfg.mpc.horizon_steps, cfg.mpc.tol) == (3, 1e-7)
    assert cfg.economic.max_force_n == 9000.0 and cfg.economic.soc_margin_pct == (0.1, 0.2, 0.3)
    with pytest.raises(ConfigError, match=r"\[mpc\] soc_margin_pct: .*3 non-negative numbers"):
        loads_config("[mpc]\nhorizon_steps = 3\nsoc_margin_pct = [0.1, 0.2]\n")
    with pytest.raises(
        ConfigError,
        match=r"unknown key 'horizon' in section \[mpc\]; valid keys: .*band_margin_mps.*"
        r"horizon_steps",
    ):
        loads_config("[mpc]\nhorizon = 3\n")
