"""A user's own system, defined in this file and registered nowhere in the package, goes through
``simulate → identify-data → identify → track`` with every tracking controller."""

import csv
import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev import smath as sm
from sindyc_ev.cli import main
from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification import load_surrogate


def rhs(x, u, p):
    return [x[1], -p["k"] * x[0] - p["c"] * x[1] - p["a"] * x[0] ** 3 + u[0]]


duffing = System(
    "duffing",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=rhs,
    params={"k": 1.0, "c": 0.2, "a": 0.5},
    input_bounds={"f_n": (-2.0, 2.0)},
    state_bounds={"x_m": (-3.0, 3.0)},
    x0=[0.0, 0.0],
)

SPEC = f"{__file__}:duffing"


def _blowup_rhs(x, u, p):
    return [x[1], u[0] - 0.1 * x[1] + sm.log(1.5 - x[0])]  # log of a negative beyond x = 1.5: NaN


blowup = System(
    "blowup",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=_blowup_rhs,
    input_bounds={"f_n": (-2.0, 2.0)},
    x0=[0.0, 0.0],
)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("user_system")
    (d / "ref.csv").write_text("t_s,x_m\n0,0\n8,1.0\n16,1.0\n16.1,-0.5\n24,-0.5\n")
    return d


@pytest.fixture(scope="module")
def surrogate(workdir):
    assert main(["identify-data", "--system", SPEC, "--dt", "0.1", "--quick", "--out", str(workdir / "data")]) == 0
    assert (
        main(
            [
                "identify",
                "--system",
                SPEC,
                "--data",
                str(workdir / "data"),
                "--library",
                "poly3",
                "--window",
                "5",
                "--out",
                str(workdir / "id"),
            ]
        )
        == 0
    )
    return workdir / "id" / "surrogate.json"


def test_simulate_a_users_system(workdir):
    out = workdir / "sim"
    assert main(["simulate", "--system", SPEC, "--dt", "0.1", "--duration", "30", "--out", str(out)]) == 0
    rows = list(csv.reader(open(out / "trajectory.csv")))
    assert rows[0] == ["t_s", "x_m", "v_mps", "f_n"] and len(rows) == 302
    f = np.array([float(r[3]) for r in rows[1:]])
    assert -2.0 <= f.min() < 0 < f.max() <= 2.0  # excited within its bounds
    summary = json.loads((out / "summary.json").read_text())
    assert summary["system"] == "duffing" and summary["units"]["f_n"] == "N"


def test_identify_writes_a_full_state_surrogate_at_the_data_step(surrogate):
    sur = load_surrogate(surrogate)
    data = json.loads(surrogate.read_text())
    assert sur.state_names == ("x_m", "v_mps") and sur.dt_s == 0.1
    assert data["system"]["source"].startswith("file:") and data["system"]["source"].endswith(":duffing")
    x, u = np.array([[0.5, -0.2], [1.5, 0.7]]), np.array([[0.3], [-1.0]])
    np.testing.assert_allclose(sur.step(x, u), duffing.step(x, u, dt_s=0.1), rtol=0, atol=5e-3)
    # the surrogate found the cubic spring: its rhs is the true one
    np.testing.assert_allclose(sur.rhs(x, u), duffing.rhs(x, u), rtol=1e-2, atol=1e-3)
    # the surrogate names its system's file but never imports it: the system is given explicitly
    with pytest.raises(IdentificationError, match="never runs code"):
        sur.true_model()
    assert sur.attach_system(duffing).true_model().params == duffing.params


@pytest.mark.parametrize("controller", ["nmpc", "qp", "qp-osqp", "qp-daqp", "ltv", "ltv:daqp"])
def test_track_with_every_controller(workdir, surrogate, controller):
    out = workdir / f"track_{controller.replace(':', '_')}"
    controller, _, qp_solver = controller.partition(":")
    argv = [
        "track",
        "--system",
        SPEC,
        "--controller",
        controller,
        "--reference",
        str(workdir / "ref.csv"),
        "--weights",
        "x=1,v=0.1",
        "--horizon",
        "20",
        "--dt",
        "0.1",
        "--no-progress",
        "--out",
        str(out),
    ]
    if qp_solver:
        argv += ["--qp-solver", qp_solver]
    if controller == "ltv":
        argv += ["--surrogate", str(surrogate)]  # the identified poly3 model; the qp-* identify a linear one
    assert main(argv) == 0
    rows = list(csv.reader(open(out / "closed_loop.csv")))
    assert rows[0] == ["t_s", "x_m", "v_mps", "f_n", "solve_time_s", "status", "fallback"]
    assert len(rows) == 1 + 241
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["tracking_rmse"]) == {"x_m"} and m["tracking_rmse"]["x_m"] < 0.15
    assert m["constraint_violations"] == 0 and m["max_violation"] == {"x_m": 0.0}
    assert set(m["step_time_ms"]) == {"median", "p95", "max"} and m["fallback_steps"] == 0
    assert m["health"]["ok"] and (out / "tracking.png").stat().st_size > 10_000
    x = np.array([float(r[1]) for r in rows[1:]])
    t = np.array([float(r[0]) for r in rows[1:]])
    # settled on the first set point (the horizon sees the next step 2 s ahead); a linear model of the
    # cubic spring keeps an offset of about 1 %
    assert abs(x[(t > 11) & (t < 13.5)].mean() - 1.0) < (0.03 if controller.startswith("qp") else 0.01)


def test_bad_track_input_is_a_clear_error(workdir, capsys):
    ref = workdir / "bad_ref.csv"
    ref.write_text("t_s,speed\n0,1\n1,1\n")
    assert (
        main(
            ["track", "--system", SPEC, "--controller", "nmpc", "--reference", str(ref), "--out", str(workdir / "bad")]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "'speed' is neither a state nor an input of duffing" in err and "Traceback" not in err
    assert (
        main(
            [
                "track",
                "--system",
                f"{__file__}:nothing",
                "--controller",
                "nmpc",
                "--reference",
                str(workdir / "ref.csv"),
                "--out",
                str(workdir / "bad"),
            ]
        )
        == 2
    )
    assert "defines no 'nothing'" in capsys.readouterr().err
    assert not (workdir / "bad").exists()


def test_a_run_that_blows_up_is_reported_as_failed(workdir, capsys):
    """A reference beyond x = 1.5 drives the plant into NaN: exit 1, the reasons named, files kept."""
    (workdir / "ref_far.csv").write_text("t_s,x_m\n0,0\n2,3\n10,3\n")
    out = workdir / "blowup"
    assert (
        main(
            [
                "track",
                "--system",
                f"{__file__}:blowup",
                "--controller",
                "nmpc",
                "--reference",
                str(workdir / "ref_far.csv"),
                "--horizon",
                "10",
                "--dt",
                "0.1",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 1
    )
    text = capsys.readouterr().out
    assert "track: FAILED — " in text and "the plant state became non-finite at t = " in text
    health = json.loads((out / "metrics.json").read_text())["health"]
    assert health["ok"] is False and any("non-finite" in r for r in health["reasons"])
    assert any("steps fell back" in r for r in health["reasons"])  # IPOPT fails on the NaN model too
    assert health["criteria"]["max_fallback_share"] == 0.5  # the same verdict as mpc's (sindyc_ev.health)
