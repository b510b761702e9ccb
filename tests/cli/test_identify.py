"""`identify-data` and `identify` through the command line, on a tiny configuration."""

import json

import numpy as np

from sindyc_ev.cli import main
from sindyc_ev.identification import load_dataset, load_surrogate


def test_identify_data_and_identify(tmp_path, capsys):
    data = tmp_path / "data"
    assert (
        main(
            [
                "identify-data",
                "--model",
                "general",
                "--n-train",
                "2",
                "--duration",
                "300",
                "--out",
                str(data),
                "--noise",
                "v_mps=0.01",
            ]
        )
        == 0
    )
    ds = load_dataset(data)
    assert ds.metadata["noise_std"] == {"v_mps": 0.01} and len(ds.train) == 2
    assert main(["identify-data", "--n-train", "2", "--duration", "300", "--out", str(data)]) == 2
    assert "exists already" in capsys.readouterr().err

    out = tmp_path / "id"
    assert main(["identify", "--library", "linear", "--kind", "discrete", "--data", str(data), "--out", str(out)]) == 0
    for name in ("surrogate.json", "validation.json", "pareto.png", "rollout_test_ftp75.png"):
        assert (out / name).is_file(), name
    rep = json.loads((out / "validation.json").read_text())
    assert {"sindyc", "jacobian", "dmdc", "persistence"} <= set(rep["metrics"])
    win = rep["metrics"]["sindyc"]["test"]["pooled"]["window"]
    assert set(win) == {"v_mps", "soc_pct"} and all(np.isfinite(v["nrmse"]) for v in win.values())
    assert len(rep["sweep"]) == 10 and rep["fit"]["fit_time_s"] > 0
    sur = load_surrogate(out / "surrogate.json")
    assert sur.kind == "discrete" and sur.is_linear
    lin = json.loads((out / "surrogate.json").read_text())["linear"]
    np.testing.assert_allclose(np.array(lin["discrete"]["A"]), sur.linear_matrices()["discrete"]["A"])


def test_bad_noise_argument_is_a_clear_error(tmp_path, capsys):
    assert (
        main(["identify-data", "--noise", "v_mps", "--n-train", "2", "--duration", "300", "--out", str(tmp_path / "x")])
        == 2
    )
    err = capsys.readouterr().err
    assert "NAME=VALUE" in err and "Traceback" not in err and not (tmp_path / "x").exists()
    assert main(["identify-data", "--noise", "speed=0.1", "--out", str(tmp_path / "y")]) == 2
    assert "unknown state" in capsys.readouterr().err


def test_identify_jobs_writes_the_same_surrogate_and_reports_timing(tmp_path, capsys):
    outs = {}
    for jobs in ("1", "2"):
        outs[jobs] = tmp_path / f"jobs{jobs}"
        assert main(["identify", "--quick", "--library", "linear", "--jobs", jobs, "--out", str(outs[jobs])]) == 0
    one, two = (json.loads((outs[j] / "surrogate.json").read_text()) for j in ("1", "2"))
    for info in (one["info"], two["info"]):
        info.pop("fit_time_s", None)
    assert one == two
    rep = json.loads((outs["2"] / "validation.json").read_text())
    assert "ensemble" not in rep and rep["uncertainty"]["terms"]["v_mps"]
    timing = rep["timing"]
    assert {"total_s", "fit_s", "fit_sweep_score_s", "evaluation_s", "plots_s", "command_s"} <= set(timing)
    assert timing["fit_s"] <= timing["total_s"] <= timing["command_s"]
    assert main(["identify", "--quick", "--jobs", "0", "--out", str(tmp_path / "bad")]) == 2
    assert "--jobs" in capsys.readouterr().err and not (tmp_path / "bad").exists()
