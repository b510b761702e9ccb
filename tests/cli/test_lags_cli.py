"""``identify --lags`` → ``evaluate`` on CSV logs of a known ARX system (issue 23, item 3)."""

import csv
import json

import numpy as np
import pytest

from sindyc_ev.cli import main
from tests.identification.test_lags import A1, A2, B0, B1, DT_S, SPEC, C, simulate_arx


def _log(path, n, seed):
    u, y = simulate_arx(n, seed)
    rows = np.column_stack([DT_S * np.arange(n), u, y])
    path.write_text("t_s,u_n,y_m\n" + "".join(",".join(f"{v:.17g}" for v in r) + "\n" for r in rows))
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("lags")
    train, test = _log(d / "train.csv", 400, 1), _log(d / "test.csv", 200, 2)
    argv = ["identify", "--system", SPEC, "--csv", str(train), "--test", str(test), "--library", "linear"]
    assert main(argv + ["--lags", "y=2,u=2", "--ensemble", "0", "--out", str(d / "id")]) == 0
    return d


def test_identify_writes_a_discrete_surrogate_with_exact_shifts(run):
    s = json.loads((run / "id" / "surrogate.json").read_text())
    assert s["kind"] == "discrete" and s["learned_state_names"] == ["y_m"]
    assert s["state_names"] == ["y_m", "y_m_lag1", "u_n_lag1"] and s["state_units"] == ["m", "m", "N"]
    assert s["shifts"] == {"y_m_lag1": "y_m", "u_n_lag1": "u_n"}
    assert s["info"]["lags"]["lags"] == {"y_m": 2, "u_n": 2} and s["info"]["lags"]["n_init"] == 2
    a, b = np.array(s["linear"]["discrete"]["A"]), np.array(s["linear"]["discrete"]["B"])
    assert np.allclose(a[0], [A1, A2, B1], atol=1e-9) and np.isclose(b[0, 0], B0, atol=1e-9)
    assert np.isclose(s["linear"]["discrete"]["c"][0], C, atol=1e-9)
    v = json.loads((run / "id" / "validation.json").read_text())
    assert v["lags"]["shifts"] == s["shifts"]
    assert v["free_run"]["test"]["test"]["rmse"]["y_m"] < 1e-9


def test_evaluate_round_trip_defaults_to_the_largest_lag(run, tmp_path):
    out = tmp_path / "ev"
    argv = ["evaluate", "--surrogate", str(run / "id" / "surrogate.json"), "--csv", str(run / "test.csv")]
    assert main(argv + ["--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_init"] == 2 and m["diverged"] is False and m["unit"] == {"y_m": "m"}
    with open(out / "prediction.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "y_m", "y_m_sim"]
    table = np.array(rows[1:], dtype=float)
    err = table[2:, 1] - table[2:, 2]
    assert m["rmse"]["y_m"] == pytest.approx(np.sqrt(np.mean(err**2)), abs=1e-15)
    assert m["rmse"]["y_m"] < 1e-9  # noise-free ARX data, the ARX structure
    assert main(argv + ["--init-window", "5", "--out", str(tmp_path / "ev5")]) == 0
    assert json.loads((tmp_path / "ev5" / "metrics.json").read_text())["n_scored"] == 195


def test_evaluate_refuses_a_window_shorter_than_the_largest_lag(run, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["evaluate", "--surrogate", str(run / "id" / "surrogate.json"), "--csv", str(run / "test.csv")]
    assert main(argv + ["--init-window", "1", "--out", str(out)]) == 2
    assert "--init-window 1 is shorter than the largest lag" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--lags", "y=0"], "--lags: y=0 must be an integer"),
        (["--lags", "q=2"], "--lags: 'q' is neither y, u"),
        (["--lags", "y=2", "--fit", "simulation"], "--lags with --fit simulation is not implemented"),
        (["--lags", "y=2", "--kind", "continuous"], "drop --kind continuous"),
        (["--lags", "y=2", "--derivative", "weak"], "--derivative weak is a rate estimate"),
        (["--lags", "y=3", "--init-window", "2"], "--init-window 2 is shorter than the largest lag"),
    ],
)
def test_bad_lag_options_exit_2_before_any_work(run, tmp_path, capsys, extra, words):
    out = tmp_path / "id"
    argv = ["identify", "--system", SPEC, "--csv", str(run / "train.csv"), "--library", "linear", "--out", str(out)]
    assert main(argv + extra) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_lags_without_logs_exit_2(tmp_path, capsys):
    assert main(["identify", "--model", "pendulum", "--lags", "y=2", "--out", str(tmp_path / "id")]) == 2
    assert "--lags" in capsys.readouterr().err


def test_a_latent_state_is_refused_with_lags(tmp_path, capsys):
    spec = tmp_path / "two.py"
    spec.write_text(
        "from sindyc_ev import System\n"
        "two = System('two', states=[('y_m', 'm'), ('h_m', 'm')], inputs=[('u_n', 'N')], rhs=None)\n"
    )
    log = _log(tmp_path / "log.csv", 200, 4)
    argv = ["identify", "--system", f"{spec}:two", "--csv", str(log), "--lags", "y=2", "--out", str(tmp_path / "id")]
    assert main(argv) == 2
    assert "h_m has no log column (latent)" in capsys.readouterr().err


def test_track_refuses_a_lagged_surrogate_with_the_reason(run, tmp_path, capsys):
    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,prey\n0,1\n1,1\n")
    argv = [
        "track",
        "--model",
        "lotka-volterra",
        "--controller",
        "nmpc",
        "--surrogate",
        str(run / "id" / "surrogate.json"),
    ]
    assert main(argv + ["--reference", str(ref), "--out", str(tmp_path / "tr")]) == 2
    assert "is in delay coordinates (identify --lags" in capsys.readouterr().err
