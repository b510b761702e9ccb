"""`identify --csv` chooses and judges on the free run of the validation records, with windows in samples
of the log's step, and says the free-run error in the output's unit (issue 23, item 4)."""

import json
import math

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.identification.evaluation import judge_free_run, output_metrics
from tests.identification._lag import DT_S, SPEC, identify_argv
from tests.identification._lag import lag_log as _lag_log
from tests.identification._lag import write_log as _write


def test_output_metrics_closed_forms():
    y = np.array([[1.0], [3.0], [1.0], [3.0], [9.0]])
    m = output_metrics(y[:4], np.full((4, 1), 2.0), ["y"], ["V"], n_init=0)  # the mean of [1, 3, 1, 3]
    assert m["rmse"]["y"] == pytest.approx(1.0) and m["constant_rmse"]["y"] == pytest.approx(1.0)
    assert m["fit_pct"]["y"] == pytest.approx(0.0) and m["nrmse_pct"]["y"] == pytest.approx(50.0)
    assert m["n_scored"] == 4 and not m["diverged"]
    bad = output_metrics(y, np.where(np.arange(5)[:, None] > 2, np.nan, y), ["y"], ["V"], n_init=1)
    assert bad["diverged"] and bad["rmse"]["y"] == math.inf and bad["n_init"] == 1


def test_judge_refuses_divergence_and_a_model_no_better_than_a_constant():
    y = np.array([[0.0], [2.0], [0.0], [2.0]])
    no_better = {"v": output_metrics(y, np.full_like(y, 1.0), ["y"], ["V"], n_init=0)}
    assert "is not below" in judge_free_run(no_better) and "constant" in judge_free_run(no_better)
    diverged = {"v": output_metrics(y, np.full_like(y, np.inf), ["y"], ["V"], n_init=0)}
    assert "diverges on v" in judge_free_run(diverged)
    good = {"v": output_metrics(y, y + 0.1, ["y"], ["V"], n_init=0)}  # nrmse 5 %
    assert judge_free_run(good) is None and judge_free_run(good, 10.0) is None
    assert "above --max-validation-nrmse 4 %" in judge_free_run(good, 4.0)


def test_windows_follow_the_log_step_and_the_free_run_error_is_said_in_the_unit(tmp_path, capsys):
    train = _lag_log(tmp_path / "train.csv", 400, 1)
    test = _lag_log(tmp_path / "test.csv", 200, 2)
    out = tmp_path / "id"
    assert main(identify_argv(SPEC, train, test, out)) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("identify: sindyc")][0]
    assert "80-s windows" in line  # 20 samples of 4 s, not a 20-s (5-sample) window
    rmse = float(line.split("test free-run RMSE test: x_v ")[1].split(" V")[0])
    assert rmse < 0.01  # a linear model of a linear lag, noise-free
    rep = json.loads((out / "validation.json").read_text())
    assert rep["window_s"] == 80.0
    assert rep["fit"]["selection"] == "validation"
    # --refit-all is the default with --test: the final fit uses all 400 samples of train.csv (399 pairs)
    assert rep["refit_all"]["train"] == ["train"] and rep["fit"]["n_samples"] == 399
    assert rep["free_run"]["test"]["test"]["rmse"]["x_v"] == pytest.approx(rmse, rel=1e-3)


def test_the_one_step_fit_s_free_runs_start_from_the_init_window(tmp_path):
    train = _lag_log(tmp_path / "train.csv", 400, 1)
    test = _lag_log(tmp_path / "test.csv", 200, 2)
    out = tmp_path / "id"
    assert main(identify_argv(SPEC, train, test, out, "--init-window", "7")) == 0
    free = json.loads((out / "validation.json").read_text())["free_run"]
    assert free["test"]["test"]["n_init"] == 7 and free["test"]["test"]["n_scored"] == 200 - 7
    assert [(m["n_init"], m["n_scored"]) for m in free["validation"].values()] == [(7, 80 - 7)]  # the last 20 %


def test_no_refit_all_fits_the_training_block_only(tmp_path):
    train = _lag_log(tmp_path / "train.csv", 400, 1)
    test = _lag_log(tmp_path / "test.csv", 200, 2)
    out = tmp_path / "id"
    assert main(identify_argv(SPEC, train, test, out, "--no-refit-all")) == 0
    rep = json.loads((out / "validation.json").read_text())
    assert "refit_all" not in rep and rep["fit"]["n_samples"] == 320 - 1  # the first 80 % of 400 samples


def test_a_model_no_better_than_a_constant_exits_1_and_writes_nothing(tmp_path, capsys):
    rng = np.random.default_rng(3)
    n = 400
    t = DT_S * np.arange(n)
    path = _write(
        tmp_path / "noise.csv", t, {"u_v": np.repeat(rng.uniform(-2, 2, n // 5), 5), "x_v": rng.normal(0.0, 1.0, n)}
    )  # x does not depend on u
    out = tmp_path / "id"
    assert (
        main(
            [
                "identify",
                "--system",
                SPEC,
                "--csv",
                str(path),
                "--library",
                "linear",
                "--ensemble",
                "0",
                "--max-validation-nrmse",
                "inf",
                "--out",
                str(out),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "nothing was written" in err and ("constant" in err or "diverges" in err)
    assert not out.exists()
