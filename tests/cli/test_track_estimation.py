"""``track`` from measurements: --measure, --meas-noise, --process-noise, --estimator, --offset-free."""

import csv
import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.cli import main


def rhs(x, u, p):
    return [x[1], -x[0] - 0.2 * x[1] - 0.5 * x[0] ** 3 + u[0]]


duffing = System(
    "duffing",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=rhs,
    input_bounds={"f_n": (-2.0, 2.0)},
    state_bounds={"x_m": (-3.0, 3.0)},
    x0=[0.0, 0.0],
)
SPEC = f"{__file__}:duffing"


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    d = tmp_path_factory.mktemp("track_est")
    (d / "ref.csv").write_text("t_s,x_m\n0,0\n2,0\n2.1,1.0\n8,1.0\n")
    return d / "ref.csv"


def _track(ref, out, *extra, controller="nmpc"):
    return main(
        [
            "track",
            "--system",
            SPEC,
            "--controller",
            controller,
            "--reference",
            str(ref),
            "--weights",
            "x=1,v=0.1",
            "--horizon",
            "15",
            "--dt",
            "0.1",
            "--no-progress",
            "--out",
            str(out),
            *extra,
        ]
    )


def _read(out):
    rows = list(csv.reader((out / "closed_loop.csv").read_text().splitlines()))
    return (
        rows[0],
        np.array([[float(c) for c in r[: len(rows[0]) - 3]] for r in rows[1:]]),
        json.loads((out / "metrics.json").read_text()),
    )


def test_full_state_feedback_writes_no_estimate(ref, tmp_path):
    assert _track(ref, tmp_path / "full") == 0
    header, _, metrics = _read(tmp_path / "full")
    assert not [h for h in header if h.startswith("xhat_")]
    assert "estimation_rmse" not in metrics and "estimation" not in metrics


@pytest.mark.parametrize("estimator", ["ekf", "ukf", "mhe"])
def test_output_feedback_from_the_position_alone(ref, tmp_path, estimator):
    full = tmp_path / "full"
    assert _track(ref, full) == 0
    out = tmp_path / estimator
    assert (
        _track(
            ref, out, "--estimator", estimator, "--measure", "x", "--meas-noise", "x=0.01", "--process-noise", "v=0.001"
        )
        == 0
    )
    header, data, metrics = _read(out)
    assert header[:4] == ["t_s", "x_m", "v_mps", "f_n"]
    assert header[4:7] == ["xhat_x_m", "xhat_v_mps", "xhat_d_x_m"]  # offset-free by default: the disturbance too
    rmse = metrics["estimation_rmse"]
    # the logged estimates are what the metric scores (recomputed from the CSV)
    np.testing.assert_allclose(np.sqrt(np.mean((data[1:, 5] - data[1:, 2]) ** 2)), rmse["v_mps"], rtol=1e-6)
    assert rmse["x_m"] < 0.02 and rmse["v_mps"] < 0.1
    assert metrics["estimation"]["offset_free"] == "output" and metrics["estimation"]["failed_steps"] == 0
    assert metrics["estimation"]["failed_updates"] == 0
    _, _, m_full = _read(full)
    assert metrics["tracking_rmse"]["x_m"] < 1.25 * m_full["tracking_rmse"]["x_m"]  # issue 24's output-feedback target


def test_offset_free_can_be_switched_off(ref, tmp_path):
    assert _track(ref, tmp_path / "o", "--estimator", "ekf", "--measure", "x_m,v_mps", "--offset-free", "none") == 0
    header, _, metrics = _read(tmp_path / "o")
    assert [h for h in header if h.startswith("xhat_")] == ["xhat_x_m", "xhat_v_mps"]
    assert metrics["estimation"]["final_disturbance"] == {}


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--measure", "x"], "need an estimator"),
        (["--estimator", "ekf"], "needs --measure"),
        (["--estimator", "ekf", "--measure", "speed"], "neither a declared output nor a state"),
        (["--estimator", "ekf", "--measure", "x", "--meas-noise", "v=0.1"], "not measured"),
    ],
)
def test_bad_estimation_options_are_refused(ref, tmp_path, capsys, extra, message):
    assert _track(ref, tmp_path / "bad", *extra) != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_a_step_over_the_budget_falls_back_and_is_counted(ref, tmp_path, capsys):
    assert _track(ref, tmp_path / "b", "--step-budget", "1e-9", "--max-fallback-share", "1") == 0
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert metrics["faults"]["timeout_budget"] == metrics["steps"] == metrics["fallback_steps"] == 80
    assert "over the 1e-09 s step budget" in capsys.readouterr().out
    assert _track(ref, tmp_path / "c", "--step-budget", "0") != 0  # a budget is > 0


def test_the_estimator_choices_are_the_registry(capsys):
    from sindyc_ev.cli import build_parser
    from sindyc_ev.estimation import ESTIMATORS

    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    act = next(a for a in sub.choices["track"]._actions if "--estimator" in a.option_strings)
    assert tuple(act.choices) == ("none", *ESTIMATORS.names())
    assert main(["list", "estimators"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("estimators:") and all(f"  {n} " in out for n in ESTIMATORS.names())


def test_ltv_from_the_position_alone_tracks_as_well_as_from_the_state(ref, tmp_path):
    assert _track(ref, tmp_path / "full", controller="ltv") == 0
    assert (
        _track(
            ref, tmp_path / "est", "--estimator", "ekf", "--measure", "x", "--meas-noise", "x=0.01", controller="ltv"
        )
        == 0
    )
    _, _, full = _read(tmp_path / "full")
    _, _, est = _read(tmp_path / "est")
    assert est["fallback_steps"] == 0 and est["estimation_rmse"]["x_m"] < 0.02
    assert est["tracking_rmse"]["x_m"] < 1.25 * full["tracking_rmse"]["x_m"]


def test_a_negative_noise_is_refused_before_any_work(ref, tmp_path, capsys):
    assert _track(ref, tmp_path / "n", "--estimator", "ekf", "--measure", "x", "--meas-noise", "x=-1") != 0
    assert "finite numbers >= 0" in capsys.readouterr().err
