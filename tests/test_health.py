"""A failed closed loop is a failure (issue 14, item 1): health criteria, exit codes, reports,
strict JSON, and output folders that are never replaced by a concurrent run."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.errors import OutputExistsError, ParameterError
from sindyc_ev.ev.health import VehicleHealthCriteria
from sindyc_ev.health import HealthCriteria, assess, nonfinite_fields, percent_change
from sindyc_ev.io import MANIFEST, check_output, run_folder, write_json

GOOD = {
    "steps": 100,
    "fallback_steps": 3,
    "final_distance_error_m": 0.8,
    "battery_energy_wh": 250.0,
    "distance_m": 1500.0,
    "step_time_ms": {"median": 2.0, "p95": 4.0},
}


def test_a_healthy_run_passes():
    generic = {"max_fallback_share": 0.5, "bound_tolerance_rel": 1e-3, "max_outside_envelope_share": 0.1}
    assert assess(GOOD) == {"ok": True, "reasons": [], "criteria": generic}
    # the EV's criteria: the [health] keys of configs/default.toml, in their order
    assert assess(GOOD, VehicleHealthCriteria()) == {
        "ok": True,
        "reasons": [],
        "criteria": {
            **generic,
            "max_outside_envelope_share": 1.0,  # reported, not a vehicle criterion
            "max_final_distance_error_m": 100.0,
            "min_battery_energy_wh": 0.0,
            "moving_distance_m": 1.0,
        },
    }


def test_the_generic_criteria_know_no_distance_or_energy():
    bad_trip = dict(GOOD, final_distance_error_m=-17500.0, battery_energy_wh=0.0)
    assert assess(bad_trip)["ok"] and not assess(bad_trip, VehicleHealthCriteria())["ok"]
    with pytest.raises(ParameterError, match="unknown health criteria"):
        HealthCriteria.from_dict({"max_final_distance_error_m": 20})

    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Tank(HealthCriteria):  # a user's application adds its own criterion the same way
        max_level_m: float = 2.0

        def application_reasons(self, metrics):
            return [f"level {metrics['level_m']} m"] if metrics.get("level_m", 0.0) > self.max_level_m else []

    assert assess({"steps": 4, "fallback_steps": 0, "level_m": 3.0}, Tank())["reasons"] == ["level 3.0 m"]
    with pytest.raises(ParameterError, match="health criterion max_level_m must be a finite number"):
        Tank(max_level_m=float("nan"))


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"fallback_steps": 51}, "51 of 100 steps fell back"),
        ({"final_distance_error_m": -17500.0}, "ends -17500.0 m from the cycle's distance"),
        ({"battery_energy_wh": 0.0}, "moved 1500 m on 0 Wh"),
        ({"step_time_ms": {"median": float("nan"), "p95": 4.0}}, "non-finite metric.*step_time_ms.median"),
        ({"steps": 0, "fallback_steps": 0}, "no controller step"),
    ],
)
def test_each_criterion_fails_a_run(change, reason):
    h = assess(dict(GOOD, **change), VehicleHealthCriteria())
    assert not h["ok"]
    assert any(__import__("re").search(reason, r) for r in h["reasons"]), h["reasons"]


def test_criteria_are_configurable_and_checked():
    assert assess(dict(GOOD, fallback_steps=60), HealthCriteria(max_fallback_share=0.7))["ok"]
    assert not assess(GOOD, VehicleHealthCriteria(max_final_distance_error_m=0.5))["ok"]
    with pytest.raises(ParameterError, match="max_fallback_share"):
        VehicleHealthCriteria(max_fallback_share=1.5)
    with pytest.raises(ParameterError, match="moving_distance_m must be >= 0"):
        VehicleHealthCriteria(moving_distance_m=-1.0)
    with pytest.raises(ParameterError, match="unknown health criteria"):
        VehicleHealthCriteria.from_dict({"max_fallbacks": 3})
    assert VehicleHealthCriteria.from_dict({"max_final_distance_error_m": 20}).max_final_distance_error_m == 20.0


def test_nonfinite_state_fails_and_names_the_time():
    states = np.zeros((5, 2))
    states[3, 1] = np.nan
    h = assess(GOOD, states=states, time_s=np.arange(5.0))
    assert "the plant state became non-finite at t = 3 s" in h["reasons"]


def test_percentages_only_against_a_real_reference():
    assert percent_change(110.0, 100.0) == (pytest.approx(10.0), None)
    assert percent_change(5.0, 0.0)[0] is None and "near zero" in percent_change(5.0, 0.0)[1]
    assert percent_change(float("nan"), 100.0)[0] is None
    assert percent_change(5.0, None) == (None, "no reference")


def test_nonfinite_fields_walks_nested_metrics():
    assert nonfinite_fields({"a": 1.0, "b": {"c": float("inf"), "d": [0.0, np.float64("nan")]}}) == ["b.c", "b.d.1"]


def test_write_json_is_strict_and_says_what_was_missing(tmp_path):
    path = write_json(tmp_path / "m.json", {"x": float("nan"), "y": [1.0, np.inf], "z": np.float32(2.0)})
    text = path.read_text()
    assert ": NaN" not in text and "Infinity" not in text
    data = json.loads(text)  # strict JSON parses
    assert data["x"] is None and data["y"] == [1.0, None] and data["z"] == 2.0
    assert data["nonfinite_values"]["fields"] == ["x", "y.1"]


# -- the closed loop end to end ---------------------------------------------------------------------
def _failing_step(self, x, t_s):
    raise RuntimeError("solver unavailable (test)")


def test_mpc_whose_every_step_fell_back_exits_1_and_says_failed(tmp_path, capsys, monkeypatch):
    from sindyc_ev.control.qp import osqp_backend

    monkeypatch.setattr(osqp_backend.OSQPMPC, "step", _failing_step)
    out = tmp_path / "mpc"
    code = main(["mpc", "--controller", "qp-osqp", "--duration", "60", "--quick", "--no-progress", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 1
    assert "FAILED" in captured.out + captured.err
    assert "-100.00 %" not in captured.out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["health"]["ok"] is False
    assert any("fell back" in r for r in metrics["health"]["reasons"])
    assert metrics["energy_vs_plan_pct"] is None and "failed" in metrics["energy_vs_plan_note"]


def test_compare_marks_the_failed_controller_in_its_table(tmp_path, capsys, monkeypatch):
    from sindyc_ev.control.qp import osqp_backend

    monkeypatch.setattr(osqp_backend.OSQPMPC, "step", _failing_step)
    out = tmp_path / "cmp"
    code = main(
        ["compare", "--controllers", "qp-osqp,ltv", "--duration", "60", "--quick", "--no-progress", "--out", str(out)]
    )
    assert code == 1
    table = (out / "comparison.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| qp-osqp"))
    assert "FAILED" in row and "%" not in row.split("|")[4]
    ltv = next(line for line in table.splitlines() if line.startswith("| ltv"))
    assert "| ok |" in ltv
    rows = {r["controller"]: r for r in json.loads((out / "comparison.json").read_text())["rows"]}
    assert rows["qp-osqp"]["status"] == "FAILED" and rows["ltv"]["status"] == "ok"
    capsys.readouterr()


def test_campaign_keeps_the_healthy_scenarios_and_exits_1_only_with_strict(tmp_path, capsys):
    base = [
        "campaign",
        "--controllers",
        "qp-osqp",
        "--scenarios",
        "2",
        "--duration",
        "40",
        "--quick",
        "--no-plots",
        "--faults",
        "fail=1.0",
    ]
    assert main(base + ["--out", str(tmp_path / "c1")]) == 0
    summary = json.loads((tmp_path / "c1" / "campaign.json").read_text())["summary"]["controllers"]["qp-osqp"]
    assert len(summary["failed_scenarios"]) == 2 and summary["healthy_scenarios"] == 0
    assert "FAILED" in capsys.readouterr().out
    assert main(base + ["--strict", "--out", str(tmp_path / "c2")]) == 1


# -- output folders ---------------------------------------------------------------------------------
def test_force_replaces_only_a_sindyc_ev_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plain = tmp_path / "mine"
    plain.mkdir()
    (plain / "thesis.tex").write_text("precious")
    with pytest.raises(OutputExistsError, match="not a sindyc-ev output folder"):
        check_output(plain, force=True)
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(OutputExistsError, match="never a file"):
        check_output(tmp_path / "a_file", force=True)
    with pytest.raises(OutputExistsError, match="is a file, not a folder"):
        check_output(tmp_path / "a_file" / "run", force=False)
    with pytest.raises(OutputExistsError, match="current directory"):
        check_output(".", force=True)
    with pytest.raises(OutputExistsError, match="too long"):
        check_output(tmp_path / ("x" * 240))
    with run_folder(tmp_path / "run") as tmp:
        (tmp / "a.txt").write_text("1")
    assert (tmp_path / "run" / MANIFEST).is_file()
    with run_folder(tmp_path / "run", force=True) as tmp:  # a previous run: replaced
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == sorted([MANIFEST, "b.txt"])
    assert (plain / "thesis.tex").read_text() == "precious"
    assert not list(tmp_path.glob(".*.lock")) and not list(tmp_path.glob(".*partial"))


def test_a_concurrent_run_on_the_same_out_is_refused(tmp_path):
    out = tmp_path / "same"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom sindyc_ev.io import run_folder\n"
            f"with run_folder({str(out)!r}) as tmp:\n    print('holding', flush=True)\n    time.sleep(30)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(OutputExistsError, match=f"pid {holder.pid}"):
            check_output(out)
    finally:
        holder.kill()
        holder.wait()
    # the holder died: its lock and its temporary folder are stale, and the next run takes over
    assert list(tmp_path.glob(".same.*.partial"))
    with run_folder(out) as tmp:
        (tmp / "x").write_text("ok")
    assert (out / "x").read_text() == "ok"
    assert not list(tmp_path.glob(".same.*.partial")) and not (tmp_path / ".same.lock").exists()


def test_an_out_that_appeared_meanwhile_is_not_replaced(tmp_path):
    out = tmp_path / "late"
    with pytest.raises(OutputExistsError, match="was\\s+not replaced"):
        with run_folder(out) as tmp:
            (tmp / "result.txt").write_text("mine")
            out.mkdir()  # another program creates it while this run works
    kept = tmp_path / f"late.new-{os.getpid()}"
    assert (kept / "result.txt").read_text() == "mine" and list(out.iterdir()) == []
    assert math.isfinite(time.time())


def test_run_with_failed_closed_loops_exits_1_and_its_report_says_failed(tmp_path, capsys):
    out = tmp_path / "study"
    # every closed loop ends a few decimetres off the cycle's distance: with a zero tolerance, all fail
    code = main(
        [
            "run",
            "--quick",
            "--no-progress",
            "--set",
            "health.max_final_distance_error_m=0",
            "--set",
            "road.perturbed_seeds=[]",
            "--out",
            str(out),
        ]
    )
    assert code == 1
    assert "FAILED" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_runs"] and all(not m["health"]["ok"] for m in summary["roads"][0]["metrics"].values())
    report = (out / "report.md").read_text()
    for ctrl in summary["roads"][0]["metrics"]:
        rows = [line for line in report.splitlines() if line.startswith(f"| {ctrl} |")]
        assert rows and all("FAILED" in line and "%" not in line for line in rows), rows
