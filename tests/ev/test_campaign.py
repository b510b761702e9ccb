"""Campaigns: seeded scenarios, bit-identical results on every backend, table and CLI."""

import csv
import json

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.ev.campaign import (
    TIMING_COLUMNS,
    Scenario,
    ScenarioSettings,
    deterministic_rows,
    draw_scenarios,
    prepare_campaign,
    run_campaign,
    summarise,
    write_campaign,
)
from sindyc_ev.faults import FaultRates

CONTROLLERS = ["ltv", "ltv-robust", "qp-osqp"]


def test_scenarios_are_seeded_prefix_stable_and_in_range():
    np.random.seed(1)  # noqa: NPY002 - the global generator, to show it is not used
    a = draw_scenarios(6, seed=42)
    np.random.seed(2)  # noqa: NPY002 - no global random state is used
    assert a == draw_scenarios(6, seed=42) and a[:3] == draw_scenarios(3, seed=42)
    assert a != draw_scenarios(6, seed=43)
    assert len({s.road_seed for s in a}) == 6 and [s.index for s in a] == list(range(6))
    for s in draw_scenarios(200, seed=0):
        assert 0.9 <= s.mass_factor <= 1.1 and 0.9 <= s.drag_factor <= 1.1
        assert 0.8 <= s.resistance_factor <= 1.2 and -0.05 <= s.regen_delta <= 0.05
        assert 60 <= s.soc0_pct <= 95 and 15 <= s.temp0_c <= 35 and 5 <= s.ambient_temp_c <= 35
    with pytest.raises(ValueError, match="soc0_pct"):
        ScenarioSettings(soc0_pct=(50.0, 120.0))
    with pytest.raises(ValueError, match="positive integer"):
        draw_scenarios(0, seed=1)


@pytest.fixture(scope="module")
def ctx():
    ss = ScenarioSettings(faults=FaultRates(fail=0.02, nan=0.02, missing=0.01, freeze=0.01))
    return prepare_campaign(CONTROLLERS, duration_s=60, quick=True, scenario_settings=ss)


@pytest.fixture(scope="module")
def serial(ctx):
    return run_campaign(ctx, CONTROLLERS, draw_scenarios(3, 5, ctx.scenario_settings), jobs=1)


def test_joblib_and_dask_give_the_same_rows_bit_for_bit(ctx, serial):
    from distributed import Client, LocalCluster

    scen = serial.scenarios
    par = run_campaign(ctx, CONTROLLERS, scen, jobs=2)
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cl,
        Client(cl) as client,
    ):
        dsk = run_campaign(ctx, CONTROLLERS, scen, client=client)
    assert serial.backend == "serial" and par.backend == "joblib-loky(2)" and dsk.backend.startswith("dask(")
    ref = deterministic_rows(serial.rows)
    assert len(ref) == 9 and [(r["scenario"], r["controller"]) for r in ref][:3] == [
        (0, "ltv"),
        (0, "ltv-robust"),
        (0, "qp-osqp"),
    ]
    assert deterministic_rows(par.rows) == ref
    assert deterministic_rows(dsk.rows) == ref
    assert len({r["worker"] for r in par.rows}) == 2  # really two processes
    # and a different seed really changes the rows
    other = run_campaign(ctx, ["ltv"], draw_scenarios(1, 6, ctx.scenario_settings))
    assert deterministic_rows(other.rows)[0]["battery_energy_wh"] != ref[0]["battery_energy_wh"]


def test_rows_carry_scenarios_and_counted_faults(serial):
    for r, (s, c) in zip(serial.rows, [(s, c) for s in serial.scenarios for c in CONTROLLERS]):
        assert r["controller"] == c and r["scenario"] == s.index and r["mass_factor"] == s.mass_factor
        assert r["steps"] == 60 and r["trace_v_mps"].shape == (61,)
        for kind in ("fail", "nan", "missing", "freeze"):
            assert r[f"faults_{kind}"] == r[f"scheduled_{kind}"]
    # the same scenario gets the same faults and noise, whatever the controller
    assert len({r["scheduled_nan"] for r in serial.rows if r["scenario"] == 0}) == 1


def test_summary_aggregates_the_rows(serial):
    table = serial.table()
    summ = summarise(table, CONTROLLERS)
    for c in CONTROLLERS:
        e = [r["battery_energy_wh"] for r in table if r["controller"] == c]
        s = summ["controllers"][c]
        assert s["scenarios"] == 3
        assert s["battery_energy_wh"]["mean"] == pytest.approx(np.mean(e))
        assert s["battery_energy_wh"]["worst"] == max(e)
        assert s["fallback_steps"] == sum(r["fallback_steps"] for r in table if r["controller"] == c)
        assert s["faults"]["nan"] == sum(r["faults_nan"] for r in table if r["controller"] == c)
    rob = summ["robustness"]["ltv-robust"]
    nom = {r["scenario"]: r["battery_energy_wh"] for r in table if r["controller"] == "ltv"}
    d = [100 * (r["battery_energy_wh"] / nom[r["scenario"]] - 1) for r in table if r["controller"] == "ltv-robust"]
    assert rob["nominal"] == "ltv" and rob["energy_cost_pct"]["mean"] == pytest.approx(np.mean(d))


def test_write_campaign_files(serial, tmp_path):
    summ = write_campaign(serial, tmp_path)
    for name in ("results.csv", "scenarios.csv", "campaign.json", "distributions.png", "worst_case.png"):
        assert (tmp_path / name).stat().st_size > 0
    with open(tmp_path / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 and "trace_v_mps" not in rows[0]
    assert float(rows[4]["battery_energy_wh"]) == pytest.approx(serial.rows[4]["battery_energy_wh"], rel=1e-9)
    data = json.loads((tmp_path / "campaign.json").read_text())
    assert data["summary"] == json.loads(json.dumps(summ))
    assert data["timing_columns"] == list(TIMING_COLUMNS)
    assert len(data["info"]["robust"]["margins"]["band_margin_mps"]) == 20


def test_campaign_command(tmp_path, capsys):
    out = tmp_path / "camp"
    args = [
        "campaign",
        "--controllers",
        "ltv,ltv-robust",
        "--scenarios",
        "2",
        "--seed",
        "3",
        "--duration",
        "60",
        "--quick",
        "--no-plots",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "ltv-robust vs ltv" in text
    data = json.loads((out / "campaign.json").read_text())
    assert data["n_scenarios"] == 2 and data["campaign_seed"] == 3 and data["backend"] == "serial"
    assert main(args) == 2  # exists, no --force
    assert "exists" in capsys.readouterr().err
    assert main(["campaign", "--controllers", "ltv,mystery", "--scenarios", "1", "--out", str(tmp_path / "x")]) == 2
    assert "mystery" in capsys.readouterr().err and not (tmp_path / "x").exists()
    with pytest.raises(SystemExit):
        main(["campaign", "--jobs", "2", "--dask", "tcp://localhost:1", "--out", str(tmp_path / "y")])


def test_unprepared_controller_is_an_error(ctx):
    with pytest.raises(ValueError, match="not prepared"):
        run_campaign(ctx, ["nmpc"], [Scenario(0, 0, 1, 1, 1, 1.0, 1.0, 1.0, 0.0, 90.0, 25.0, 25.0)])


def test_campaign_command_on_a_dask_scheduler(tmp_path, serial):
    from distributed import LocalCluster

    out = tmp_path / "dask"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        assert (
            main(
                [
                    "campaign",
                    "--controllers",
                    "ltv",
                    "--scenarios",
                    "2",
                    "--seed",
                    "3",
                    "--duration",
                    "60",
                    "--quick",
                    "--no-plots",
                    "--dask",
                    cl.scheduler_address,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
    data = json.loads((out / "campaign.json").read_text())
    assert data["backend"] == f"dask({cl.scheduler_address})" and len(data["rows"]) == 2
