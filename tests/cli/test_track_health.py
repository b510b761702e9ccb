"""``track``'s verdict (issue 24, items 3 and 5): bound violations beyond a tolerance relative to the
bound's range, steps outside the surrogate's training envelope, the controller step against the
system's time scale, solver time limits from the step budget, and a system file importing its
siblings. The systems are defined here, registered nowhere in the package."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.cli import main
from sindyc_ev.system import FitHints


def _tank_rhs(x, u, p):
    return [p["k"] * u[0] - p["a"] * x[0]]  # a tank's level in cm, inflow u, linear outflow


def _tank(name: str, excitation=None) -> System:
    return System(
        name,
        states=[("level_cm", "cm")],
        inputs=[("inflow", "-")],
        rhs=_tank_rhs,
        params={"k": 1.0, "a": 0.1},
        input_bounds={"inflow": (0.0, 3.0)},
        state_bounds={"level_cm": (0.0, 20.0)},
        x0=[2.0],
        fit_hints=FitHints(excitation_bounds=excitation or {}),
        default_library="linear",
    )


#: The plant (levels 0–20 cm reachable) and the same tank identified on a trickle (inflow <= 0.3, a
#: steady level of 3 cm: the runs only drain from where they start), whose surrogate is asked about
#: 15 cm in closed loop.
tank = _tank("tank")
tank_trickle = _tank("tank_trickle", {"inflow": (0.0, 0.3)})


def _drift_rhs(x, u, p):
    return [p["k"] * u[0] - p["a"] * x[0] + 3.0]  # an inflow of 3 cm/s the surrogate does not know


#: The plant with an unmodelled inflow that even a closed valve cannot offset (its level rises towards
#: 30 cm): a QP on the tank's surrogate predicts the level kept below the 20-cm top, the plant overflows.
tank_drift = System(
    "tank_drift",
    states=[("level_cm", "cm")],
    inputs=[("inflow", "-")],
    rhs=_drift_rhs,
    params={"k": 1.0, "a": 0.1},
    input_bounds={"inflow": (0.0, 3.0)},
    state_bounds={"level_cm": (0.0, 20.0)},
    x0=[12.0],
)

HERE = __file__


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("track_health")
    (d / "ref15.csv").write_text("t_s,level_cm\n0,15\n30,15\n")
    for name in ("tank", "tank_trickle"):
        spec = f"{HERE}:{name}"
        argv = ["identify-data", "--system", spec, "--dt", "0.5", "--quick", "--out", str(d / f"data_{name}")]
        assert main(argv) == 0
        argv = ["identify", "--system", spec, "--data", str(d / f"data_{name}"), "--library", "linear"]
        assert main([*argv, "--out", str(d / f"id_{name}")]) == 0
    return d


def _track(work, out: str, surrogate: str, *extra: str, plant="tank", reference="ref15.csv") -> tuple[int, dict]:
    argv = [
        "track",
        "--system",
        f"{HERE}:{plant}",
        "--controller",
        "qp-osqp",
        "--surrogate",
        str(work / f"id_{surrogate}" / "surrogate.json"),
        "--reference",
        str(work / reference),
        "--no-progress",
        "--out",
        str(work / out),
        *extra,
    ]
    code = main(argv)
    return code, json.loads((work / out / "metrics.json").read_text())


def test_a_surrogate_driven_outside_its_training_envelope_fails_the_run(work, capsys):
    sur = json.loads((work / "id_tank_trickle" / "surrogate.json").read_text())
    lo, hi = sur["training_envelope"]["level_cm"]
    assert hi + 0.1 * (hi - lo) < 14.0  # the runs start anywhere and drain: 15 cm was never seen
    code, m = _track(work, "trickle", "tank_trickle")
    out = capsys.readouterr().out
    assert code == 1
    assert not m["health"]["ok"] and m["state_outside_training_envelope_steps"] > 0.1 * m["steps"]
    assert any("training envelope" in r for r in m["health"]["reasons"])
    assert "FAILED" in out and "training envelope" in out


def test_the_same_run_on_a_surrogate_of_the_whole_range_is_healthy(work, capsys):
    # from a level the identification saw (its quick runs cover about 10–17 cm and inflows 0.75–2.25):
    # the first steps' full inflow lies outside the inputs it saw, not the states
    code, m = _track(work, "whole", "tank", "--x0", "level_cm=12")
    assert code == 0, capsys.readouterr().out
    assert m["health"]["ok"] and m["state_outside_training_envelope_steps"] <= 0.1 * m["steps"]
    assert m["outside_training_envelope_steps"] > 0  # (inputs beyond the excitation's are counted apart)
    assert m["constraint_violations"] == 0 and m["bound_tolerance_rel"] == 1e-3
    assert abs(m["final_state"]["level_cm"] - 15.0) < 0.3  # it tracks: a result, not a pass by default


def test_a_plant_pushed_over_its_bound_fails_the_run(work, capsys):
    (work / "ref195.csv").write_text("t_s,level_cm\n0,19.5\n30,19.5\n")
    code, m = _track(work, "drift", "tank", plant="tank_drift", reference="ref195.csv")
    out = capsys.readouterr().out
    assert code == 1 and not m["health"]["ok"]
    assert m["constraint_violations"] > 0 and m["max_violation"]["level_cm"] > 1.0
    assert any("outside a state bound" in r and "level_cm" in r for r in m["health"]["reasons"]), out


def test_bound_excess_counts_relative_to_the_bounds_range():
    """1e-4 rad beyond ±π is not a violation; 0.69 cm above a 0–20 cm tank is, and fails the run."""
    from sindyc_ev.closed_loop import tracking_metrics
    from sindyc_ev.control.costs import Reference
    from sindyc_ev.health import HealthCriteria, assess
    from sindyc_ev.simulation import Trajectory

    plant = System(
        "arm_tank",
        states=[("angle_rad", "rad"), ("level_cm", "cm")],
        inputs=[("u", "-")],
        rhs=lambda x, u, p: [u[0], -x[1]],
        state_bounds={"angle_rad": (-np.pi, np.pi), "level_cm": (0.0, 20.0)},
    )
    t = np.arange(4.0)
    ref = Reference(t[[0, -1]], {"angle_rad": np.zeros(2)})

    def verdict(states):
        tr = Trajectory("arm_tank", plant.state_names, plant.input_names, t, np.asarray(states), np.zeros((4, 1)))
        m = tracking_metrics(tr, [], plant, ref, 0.0)
        m.update(steps=3, fallback_steps=0)
        return m, assess(m, HealthCriteria())

    m, h = verdict([[0.0, 5.0], [np.pi + 1e-4, 5.0], [-np.pi - 1e-4, 5.0], [0.0, 20.0]])
    assert m["constraint_violations"] == 0 and m["max_violation"]["angle_rad"] == pytest.approx(1e-4)
    assert h["ok"], h["reasons"]
    m, h = verdict([[0.0, 5.0], [0.0, 20.69], [0.0, 20.3], [0.0, 19.0]])
    assert m["constraint_violations"] == 2 and m["max_violation_rel"]["level_cm"] == pytest.approx(0.69 / 20)
    assert not h["ok"] and "level_cm by 0.69, 3.45 % of its range" in h["reasons"][0]
    # the tolerance is a [health] setting: at 5 % of the range the same excess passes
    assert assess(m, HealthCriteria(bound_tolerance_rel=0.05))["ok"]


def test_the_tolerances_are_health_settings_of_the_config_dump(capsys):
    assert main(["config", "--default"]) == 0
    text = capsys.readouterr().out
    assert "bound_tolerance_rel = 0.001" in text and "max_outside_envelope_share = 1.0" in text


def test_track_accepts_every_registered_controller_and_names_what_one_lacks(tmp_path, capsys):
    """``ltv-robust`` (registered by the EV plugin) is a choice of ``track``; on a tracking cost it runs
    the toolkit's tube (margins from the on-the-fly surrogate's validation records, in metrics.json) and
    gets ltv's verdict here (the linear tank's linear surrogate: a bound near zero; both runs leave the
    trickle of the quick excitation's training envelope); a malformed ``--tube-error`` is refused before
    any work (exit 2)."""
    (tmp_path / "ref.csv").write_text("t_s,level_cm\n0,15\n30,15\n")
    codes, metrics = {}, {}
    for c in ("ltv", "ltv-robust"):
        argv = ["track", "--system", f"{HERE}:tank", "--controller", c, "--reference", str(tmp_path / "ref.csv")]
        codes[c] = main([*argv, "--dt", "0.5", "--no-progress", "--out", str(tmp_path / c)])
        metrics[c] = json.loads((tmp_path / c / "metrics.json").read_text())
    assert codes["ltv-robust"] == codes["ltv"] != 2
    tube = metrics["ltv-robust"]["tube"]
    assert tube["error_bound"]["n_samples"] > 0 and len(tube["tube_margins"]["level_cm"]) == 20
    assert "tube" not in metrics["ltv"]
    capsys.readouterr()
    argv = ["track", "--system", f"{HERE}:tank", "--controller", "ltv-robust", "--reference", str(tmp_path / "ref.csv")]
    code = main([*argv, "--dt", "0.5", "--tube-error", "level_cm", "--out", str(tmp_path / "o2")])
    err = capsys.readouterr().err
    assert code == 2 and "--tube-error expects NAME=VALUE" in err
    assert "Traceback" not in err and not (tmp_path / "o2").exists()


def test_a_system_file_imports_a_module_beside_it(tmp_path, capsys):
    """``from helpers import K`` in a --system file finds helpers.py beside it; another folder's helpers.py is
    that folder's own (the first one is not cached under the name), and nothing stays on sys.path."""
    import sys

    from sindyc_ev.systems import load_system

    for folder, gain in (("a", 2.0), ("b", 5.0)):
        d = tmp_path / folder
        d.mkdir()
        (d / "helpers.py").write_text(f"K = {gain}\n")
        (d / "mysys.py").write_text(
            "from helpers import K\n"
            "from sindyc_ev import System\n"
            "lag = System('lag', states=[('x_m', 'm')], inputs=[('u_n', 'N')],\n"
            "             rhs=lambda x, u, p: [-K * x[0] + u[0]], input_bounds={'u_n': (-1.0, 1.0)}, x0=[0.0])\n"
        )
    a, b = (load_system(f"{tmp_path / f / 'mysys.py'}:lag") for f in ("a", "b"))
    assert a.rhs(np.array([1.0]), np.array([0.0]))[0] == -2.0 and b.rhs(np.array([1.0]), np.array([0.0]))[0] == -5.0
    assert "helpers" not in sys.modules and str(tmp_path / "a") not in sys.path
    # through the command line
    code = main(
        [
            "simulate",
            "--system",
            f"{tmp_path / 'a' / 'mysys.py'}:lag",
            "--duration",
            "2",
            "--dt",
            "0.1",
            "--out",
            str(tmp_path / "sim"),
        ]
    )
    assert code == 0, capsys.readouterr().err


def _osc_rhs(x, u, p):
    return [x[1], -x[0] - 0.2 * x[1] + u[0]]  # |λ| = 1 rad/s: a time scale of 1 s


oscillator = System(
    "oscillator",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=_osc_rhs,
    input_bounds={"f_n": (-2.0, 2.0)},
    state_bounds={"x_m": (-3.0, 3.0)},
    x0=[0.0, 0.0],
)


def test_time_scale_of_a_linearisation():
    from sindyc_ev.control.timing import check_control_step, suggested_step_s, time_scale_s
    from sindyc_ev.systems import make_system

    assert time_scale_s(oscillator) == pytest.approx(1.0, rel=1e-12)  # det = 1: |λ|² = 1
    assert time_scale_s(make_system("pendulum")) == pytest.approx(1.0 / np.sqrt(9.81), rel=1e-3)
    assert time_scale_s(tank) == pytest.approx(10.0)  # 1/a
    assert suggested_step_s(1.0) == 0.1 and suggested_step_s(0.319) == pytest.approx(0.03)
    assert check_control_step(0.5, 1.0) is None and "--dt 0.1" in check_control_step(7.95, 1.0)


def test_the_step_is_not_taken_from_irregular_breakpoints_nor_longer_than_the_time_scale(tmp_path, capsys):
    """The README's reference (set points at 0, 8, 16, 16.1, 24 s) once gave nmpc three steps of 7.95 s."""
    spec = f"{HERE}:oscillator"
    base = ["track", "--system", spec, "--controller", "nmpc", "--horizon", "10", "--no-progress", "--reference"]
    (tmp_path / "readme.csv").write_text("t_s,x_m\n0,0\n8,1\n16,1\n16.1,-0.5\n24,-0.5\n")
    (tmp_path / "coarse.csv").write_text("t_s,x_m\n0,0\n8,1\n16,1\n")
    assert main([*base, str(tmp_path / "readme.csv"), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "breakpoints are not evenly spaced (intervals 0.1 to 8 s)" in err and "--dt 0.1" in err
    assert main([*base, str(tmp_path / "coarse.csv"), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "the controller step 8 s is 8 x the system's time scale 1 s" in err and "give --dt 0.1" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # given explicitly, a long step runs, with the warning and the fix
    assert main([*base, str(tmp_path / "coarse.csv"), "--dt", "2", "--out", str(tmp_path / "c")]) == 0
    err = capsys.readouterr().err
    assert "warning: the controller step 2 s is 2 x the system's time scale 1 s" in err
    assert main([*base, str(tmp_path / "readme.csv"), "--dt", "0.1", "--out", str(tmp_path / "d")]) == 0
    assert "warning" not in capsys.readouterr().err
