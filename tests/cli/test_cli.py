import csv
import json

import pytest

from sindyc_ev.cli import main


def test_simulate_writes_trajectory_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", "thesis-3.2.3-cooling", "--power", "simulink", "--out", str(out)]) == 0
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "s_m", "v_mps", "soc_pct", "f_acc_n", "f_brake_n", "temp_c", "p_cool_w"]
    assert len(rows) == 1202
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["final"]) == {"s_m", "v_mps", "soc_pct", "temp_c"}
    assert summary["final"]["soc_pct"] == pytest.approx(72.33, abs=0.1)
    assert summary["final"]["soc_pct"] == pytest.approx(float(rows[-1][3]), rel=1e-9)
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert "72.3" in capsys.readouterr().out


def test_simulate_general_columns(tmp_path):
    out = tmp_path / "g"
    assert main(["simulate", "--scenario", "thesis-3.1.4", "--out", str(out)]) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t_s,s_m,v_mps,soc_pct,f_acc_n,f_brake_n"
    assert "temp_c" not in json.loads((out / "summary.json").read_text())["final"]


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("earlier run")
    assert main(["simulate", "--scenario", "thesis-3.1.4", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "earlier run"
    # --force replaces only a previous sindyc-ev output folder (it has the manifest), never the user's
    assert main(["simulate", "--scenario", "thesis-3.1.4", "--out", str(out), "--force"]) == 2
    assert "not a sindyc-ev output folder" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "earlier run"
    run = tmp_path / "run2"
    assert main(["simulate", "--scenario", "thesis-3.1.4", "--out", str(run)]) == 0
    (run / "stale.txt").write_text("from the earlier run")
    assert main(["simulate", "--scenario", "thesis-3.1.4", "--out", str(run), "--force"]) == 0
    assert not (run / "stale.txt").exists() and (run / "trajectory.csv").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftovers, no lock


def test_bad_scenario_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--scenario", "nope", "--out", "x"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_mpc_command_writes_closed_loop(tmp_path):
    out = tmp_path / "mpc"
    assert (
        main(
            ["mpc", "--controller", "nmpc", "--cycle", "ftp75", "--duration", "60", "--out", str(out), "--no-progress"]
        )
        == 0
    )
    lines = (out / "closed_loop.csv").read_text().splitlines()
    assert lines[0] == "t_s,s_m,v_mps,soc_pct,f_acc_n,f_brake_n,solve_time_s,status,fallback"
    assert len(lines) == 62
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "battery_energy_wh",
        "distance_m",
        "band_violations",
        "max_band_violation_mps",
        "fallback_steps",
        "step_time_ms",
        "total_wall_s",
    ):
        assert key in m
    assert set(m["step_time_ms"]) == {"median", "p95", "max"}
    assert set(m["solver_time_ms"]) == {"median", "p95"}  # the EV's metrics.json too
    assert 0.0 < m["solver_time_ms"]["median"] <= m["step_time_ms"]["median"]
    assert 0.0 < m["function_time_ms"]["median"] < m["solver_time_ms"]["median"]  # (the NMPC's NLP functions)
    assert m["max_band_violation_mps"] <= 0.05 and m["fallback_steps"] == 0


def test_solver_share_names_the_nlp_functions_only_where_the_metrics_have_them():
    from sindyc_ev.cli._common import solver_share

    none = {"median": None, "p95": None}
    assert solver_share({"solver_time_ms": {"median": 2.144, "p95": 3.0}, "function_time_ms": none}) == (
        " (solver 2.14 ms)"
    )
    assert solver_share({"solver_time_ms": {"median": 2.144}, "function_time_ms": {"median": 0.312}}) == (
        " (solver 2.14 ms, NLP functions 0.31 ms)"
    )
    assert solver_share({"solver_time_ms": none, "function_time_ms": none}) == ""


def test_compare_command_table(tmp_path):
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                "--controllers",
                "qp-osqp,ltv",
                "--duration",
                "60",
                "--quick",
                "--road-seed",
                "3",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    rows = json.loads((out / "comparison.json").read_text())["rows"]
    assert [r["controller"] for r in rows] == ["qp-osqp", "ltv"]
    md = (out / "comparison.md").read_text()
    assert "| qp-osqp | linear |" in md and "| ltv | physics |" in md
    for name in ("qp-osqp", "ltv"):
        assert json.loads((out / name / "metrics.json").read_text())["road"].endswith("road3")
    assert (out / "closed_loop.png").stat().st_size > 10_000


def test_compare_rejects_unknown_controller(tmp_path, capsys):
    assert main(["compare", "--controllers", "nmpc,pid", "--out", str(tmp_path / "x")]) == 2
    assert "pid" in capsys.readouterr().err


def test_mpc_fails_fast_on_bad_input(tmp_path, capsys, monkeypatch):
    import sindyc_ev.ev.experiments as ex

    def no_plan(*a, **k):
        raise AssertionError("planned before checking the input")

    monkeypatch.setattr(ex, "plan_trip", no_plan)
    out = tmp_path / "exists"
    out.mkdir()
    assert main(["mpc", "--controller", "nmpc", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["mpc", "--controller", "nmpc", "--horizon", "1", "--out", str(tmp_path / "a")]) == 2
    assert "horizon_steps" in capsys.readouterr().err
    assert main(["mpc", "--controller", "nmpc", "--noise", "speed=0.1", "--out", str(tmp_path / "b")]) == 2
    assert "speed" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_failed_plan_is_a_clear_error_not_a_traceback(tmp_path, capsys, monkeypatch):
    import sindyc_ev.ev.experiments as ex
    from sindyc_ev.ev.planner import SolverFailedError

    def failing(*a, **k):
        raise SolverFailedError("IPOPT: Restoration_Failed", status="Restoration_Failed", iterations=3)

    monkeypatch.setattr(ex, "plan_trip", failing)
    out = tmp_path / "x"
    assert main(["mpc", "--controller", "nmpc", "--duration", "30", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Restoration_Failed" in err and "nothing was written" in err
    assert not out.exists()


def test_qp_controllers_refuse_a_nonlinear_prediction_model(tmp_path, capsys):
    assert (
        main(
            ["mpc", "--controller", "qp-osqp", "--prediction", "true", "--duration", "30", "--out", str(tmp_path / "q")]
        )
        == 2
    )
    assert "linear prediction model" in capsys.readouterr().err
