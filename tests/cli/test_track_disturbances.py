"""The command line on a discrete system with a measured disturbance, defined in this file:
``identify-data`` and ``identify`` at the system's own step (a discrete surrogate by default), ``track``
with the disturbance read from the reference file, and the bad inputs (another ``--dt``, a missing or
non-finite disturbance column) refused with exit 2."""

import csv
import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.cli import main

DT = 0.1


def _msd_map(x, u, p):
    return [x[0] + DT * x[1], x[1] + DT * (-p["k"] * x[0] - p["c"] * x[1] + u[0] + u[1])]


msd = System(
    "msd_cli",
    [("x_m", "m"), ("v_mps", "m/s")],
    [("f_n", "N")],
    _msd_map,
    {"k": 1.0, "c": 0.5},
    input_bounds={"f_n": (-5.0, 5.0), "load_n": (-1.0, 1.0)},
    state_bounds={"x_m": (-10.0, 10.0), "v_mps": (-10.0, 10.0)},
    kind="discrete",
    dt_s=DT,
    disturbances=[("load_n", "N")],
)
SPEC = f"{__file__}:msd"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("discrete_cli")
    t = np.round(np.arange(0.0, 8.0 + 1e-9, DT), 10)
    rows = ["t_s,x_m,load_n"] + [f"{ti:g},{1.0 if ti > 0.5 else 0.0},{-1.0 if ti > 4 else 0.0}" for ti in t]
    (d / "ref.csv").write_text("\n".join(rows) + "\n")
    (d / "ref_missing.csv").write_text("t_s,x_m\n0,0\n8,1\n")
    (d / "ref_nan.csv").write_text("t_s,x_m,load_n\n0,0,0\n4,1,nan\n8,1,0\n")
    return d


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_track_nmpc_previews_the_disturbance_and_logs_it(workdir):
    out = workdir / "nmpc"
    assert main(["track", "--system", SPEC, "--controller", "nmpc", "--reference", str(workdir / "ref.csv"),
                 "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["dt_s"] == DT  # the system's own step
    assert m["fallback_steps"] == 0 and m["tracking_rmse"]["x_m"] < 0.1
    rows = _read(out / "closed_loop.csv")
    assert abs(float(rows[-1]["x_m"]) - 1.0) < 1e-2  # settled despite the load
    loads = {round(float(r["t_s"]), 6): float(r["load_n"]) for r in rows[:-1]}
    assert loads[3.9] == 0.0 and loads[4.1] == -1.0  # the values the plant met, from the reference


def test_identify_gives_a_discrete_surrogate_with_the_disturbance_as_regressor(workdir, capsys):
    out = workdir / "id"
    assert main(["identify", "--system", SPEC, "--quick", "--library", "linear", "--out", str(out)]) == 0
    sur = json.loads((out / "surrogate.json").read_text())
    assert sur["kind"] == "discrete" and sur["dt_s"] == DT
    assert sur["disturbance_names"] == ["load_n"] and "load_n" in sur["input_names"]
    assert main(["track", "--system", SPEC, "--controller", "qp-daqp", "--surrogate", str(out / "surrogate.json"),
                 "--reference", str(workdir / "ref.csv"), "--out", str(workdir / "qp"), "--no-progress"]) == 0  # fmt: skip
    m = json.loads((workdir / "qp" / "metrics.json").read_text())
    assert m["fallback_steps"] == 0 and m["tracking_rmse"]["x_m"] < 0.1


def test_identify_data_steps_the_systems_dt(workdir):
    out = workdir / "data"
    assert main(["identify-data", "--system", SPEC, "--quick", "--out", str(out)]) == 0
    rows = _read(out / "train_00_am-prbs.csv")
    t = np.array([float(r["t_s"]) for r in rows])
    np.testing.assert_allclose(np.diff(t), DT, rtol=1e-9)
    assert "load_n" in rows[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["identify-data", "--dt", "1", "--quick"], "--dt 1: msd_cli is a discrete system whose map steps 0.1 s"),
        (["simulate", "--signal", "prbs", "--duration", "5", "--dt", "0.5"], "--dt 0.5: msd_cli is a discrete"),
        (["identify", "--quick", "--dt", "0.05"], "--dt 0.05: msd_cli is a discrete"),
        (["track", "--controller", "nmpc", "--dt", "0.2", "--reference", "ref.csv"], "--dt 0.2: msd_cli is a discrete"),
        (["track", "--controller", "nmpc", "--reference", "ref_missing.csv"], "no column 'load_n'"),
        (["track", "--controller", "nmpc", "--reference", "ref_nan.csv"], "'load_n' must have 3 finite values"),
    ],
    ids=["identify-data-dt", "simulate-dt", "identify-dt", "track-dt", "missing-column", "nan"],
)
def test_bad_inputs_exit_2_naming_the_fix(workdir, capsys, argv, message):
    argv = [str(workdir / a) if a.endswith(".csv") else a for a in argv]
    out = workdir / "bad"
    assert main([*argv, "--system", SPEC, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
