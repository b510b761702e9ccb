"""The upright cart-pole through the command line: closed-loop data → identify → NMPC that balances and tracks.

Issue 24's target: ``identify-data --closed-loop`` identifies the upright inverted pendulum on a cart
to <= 1 % NRMSE over 1-s windows, and NMPC on the surrogate balances the pole and tracks a cart-position
reference. Quick sizes: 2 training runs of 24 s at 0.02 s.
"""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sindyc_ev.cli import main

SYSTEM = f"{Path(__file__).with_name('cartpole.py')}:cartpole"
DT = "0.02"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("cartpole") / "data"
    argv = ["identify-data", "--system", SYSTEM, "--quick", "--dt", DT, "--duration", "24", "--closed-loop"]
    assert main(argv + ["--out", str(out)]) == 0
    return out


def test_open_loop_refused_with_the_cause_and_the_option(tmp_path, capsys):
    out = tmp_path / "open"
    assert main(["identify-data", "--system", SYSTEM, "--quick", "--dt", DT, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unstable equilibrium" in err and "--closed-loop" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--dwell", "0.03"], "--dwell 0.03 s must be a whole number"),
        (["--dwell", "0"], "--dwell"),
        (["--x0", "theta_rad=1.0"], "--x0 theta_rad=1"),
        (["--x0", "v_mps=1.0"], "not an equilibrium"),
    ],
)
def test_bad_excitation_flags_are_refused_before_any_work(tmp_path, capsys, extra, needle):
    out = tmp_path / "bad"
    argv = ["identify-data", "--system", SYSTEM, "--quick", "--dt", DT, "--closed-loop", *extra, "--out", str(out)]
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_closed_loop_refused_for_a_system_with_its_own_design(tmp_path, capsys):
    assert main(["identify-data", "--model", "general", "--quick", "--closed-loop", "--out", str(tmp_path / "o")]) == 2
    assert "carries its own" in capsys.readouterr().err


def test_closed_loop_dataset_says_so_and_logs_the_dither(dataset):
    info = json.loads((dataset / "dataset.json").read_text())
    loop = info["generation"]["closed_loop"]
    assert "closed-loop data" in loop["note"] and loop["x0"]["theta_rad"] == 0.0
    assert 0.0 <= loop["saturation_share_max"] < 0.2
    with open(dataset / "train_00_am-prbs.csv") as fh:
        rows = list(csv.DictReader(fh))
    f = np.array([float(r["f_n"]) for r in rows])
    d = np.array([float(r["dither_f_n"]) for r in rows])
    fb = np.array([float(r["feedback_f_n"]) for r in rows])
    np.testing.assert_allclose(f[:-1], np.clip(fb + d, -10.0, 10.0)[:-1], atol=1e-8)
    assert np.max(np.abs([float(r["theta_rad"]) for r in rows])) < 0.6


def test_identify_to_one_percent_then_nmpc_balances_and_tracks(dataset, tmp_path):
    ident = tmp_path / "id"
    argv = ["identify", "--system", SYSTEM, "--data", str(dataset), "--library", "poly3", "--window", "1"]
    assert main(argv + ["--ensemble", "0", "--out", str(ident)]) == 0
    report = json.loads((ident / "validation.json").read_text())
    assert report["window_s"] == 1.0
    window = report["headline"]["test"]["window"]
    assert set(window) == {"v_mps", "omega_radps"}  # x_m, theta_rad: known kinematics
    assert max(window.values()) <= 0.01, window

    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,x_m,theta_rad\n0,0,0\n1,0,0\n1.0001,0.3,0\n6,0.3,0\n")
    out = tmp_path / "track"
    argv = ["track", "--system", SYSTEM, "--controller", "nmpc", "--surrogate", str(ident / "surrogate.json")]
    argv += ["--reference", str(ref), "--dt", DT, "--horizon", "40", "--weights", "x_m=1,theta_rad=1"]
    assert main(argv + ["--no-progress", "--out", str(out)]) == 0
    with open(out / "closed_loop.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    x = np.array([float(r["x_m"]) for r in rows])
    theta = np.array([float(r["theta_rad"]) for r in rows])
    assert np.max(np.abs(theta)) < 0.25  # the pole stays up throughout
    late = t >= 4.0
    assert np.max(np.abs(x[late] - 0.3)) < 0.02  # the cart reached the new position and holds it
    assert np.max(np.abs(theta[late])) < 0.01
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["constraint_violations"] == 0 and metrics["failed_steps"] == 0
    # a 0.3-m move keeps the pole within the closed-loop data's envelope (a 0.5-m one leaves it on
    # 13 % of the steps, which track's health fails: the run would be decided by extrapolation)
    assert metrics["health"]["ok"] and metrics["state_outside_training_envelope_steps"] <= 0.1 * metrics["steps"]


def test_x0_and_dwell_set_every_open_loop_run(tmp_path):
    out = tmp_path / "pend"
    argv = ["identify-data", "--model", "pendulum", "--quick", "--dt", "0.05", "--duration", "6"]
    assert main(argv + ["--x0", "theta_rad=0.5", "--dwell", "0.25", "--out", str(out)]) == 0
    info = json.loads((out / "dataset.json").read_text())
    assert info["generation"]["min_dwell"] == 5 and "closed_loop" not in info["generation"]
    for f in info["files"]:
        assert f["metadata"]["excitation"]["x0"] == [0.5, 0.0], f["name"]
        assert f["metadata"]["excitation"]["min_dwell"] == 5
