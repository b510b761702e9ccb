"""identify's inputs, checked before any work (issue 25): held-out logs are held out, resampling is bounded,
trajectory names never leave the run folder."""

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.cli.identify import _safe_file_stem


def _log(path, n=400, dt=0.1, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u = np.repeat(rng.uniform(-1, 1, n // 20 + 1), 20)[:n]
    theta, omega = np.zeros(n), np.zeros(n)
    for k in range(n - 1):
        omega[k + 1] = omega[k] + dt * (-9.81 * np.sin(theta[k]) - 0.5 * omega[k] + u[k])
        theta[k + 1] = theta[k] + dt * omega[k + 1]
    rows = "".join(f"{a:.3f},{b:.6f},{c:.6f},{d:.6f}\n" for a, b, c, d in zip(t, theta, omega, u))
    path.write_text("t_s,theta_rad,omega_radps,torque_nm\n" + rows)
    return path


@pytest.mark.parametrize("flag", ["--test", "--validation"])
def test_a_training_log_is_not_its_own_held_out_log(tmp_path, capsys, flag):
    train = _log(tmp_path / "train.csv")
    other = _log(tmp_path / "other.csv", seed=1)
    argv = [
        "identify",
        "--model",
        "pendulum",
        "--csv",
        str(train),
        str(other),
        flag,
        str(train),
        "--out",
        str(tmp_path / "id"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{flag} {train} is also a --csv log" in err and "Traceback" not in err
    assert not (tmp_path / "id").exists()


def test_resampling_onto_too_many_samples_is_refused_before_the_work(tmp_path, capsys):
    log = tmp_path / "long.csv"
    rows = [f"{k},0,0,{0.1 * (k % 2)}" for k in range(12)] + ["20000,0,0,0"]  # 12 s of log, then a jump
    log.write_text("t_s,theta_rad,omega_radps,torque_nm\n" + "\n".join(rows) + "\n")
    argv = [
        "identify",
        "--model",
        "pendulum",
        "--csv",
        str(log),
        "--resample",
        "--dt",
        "0.001",
        "--max-gap",
        "1e9",
        "--out",
        str(tmp_path / "id"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "above the bound 10,000,000" in err and "--dt" in err
    assert not (tmp_path / "id").exists()


@pytest.mark.parametrize(
    "name, stem", [("../../etc/x", "_.._etc_x"), (".hidden", "hidden"), ("run 1", "run_1"), ("", "trajectory")]
)
def test_trajectory_names_stay_inside_the_run_folder(name, stem):
    assert _safe_file_stem(name) == stem
    assert "/" not in _safe_file_stem(name) and not _safe_file_stem(name).startswith(".")
