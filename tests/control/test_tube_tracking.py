"""``ltv-robust`` on a tracking cost (issue 24, item 5): the toolkit's generic tube tightens the
tracking cost's state limits by the prediction model's one-step error propagated along the horizon.
The plant and its biased model are defined here, registered nowhere in the package."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.cli import main
from sindyc_ev.closed_loop import run_tracking
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.registry import check_applicable, make_controller
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.control.tube import (
    TubeErrorBound,
    TubeTrackingCost,
    error_bound_from_trajectories,
    error_bound_from_values,
    tube_requires,
)
from sindyc_ev.errors import ControllerError, ParameterError, UsageError
from sindyc_ev.simulation import Trajectory
from sindyc_ev.system import FitHints, rk4

TOP_CM = 20.0
DT_S = 0.5


def _tank_rhs(x, u, p):
    return [p["k"] * u[0] - p["a"] * x[0] + p["leak_in"]]


def _tank(name: str, leak_in: float, excitation=None) -> System:
    """A tank's level (cm) with inflow u and linear outflow; ``leak_in`` cm/s of inflow no valve closes."""
    return System(
        name,
        states=[("level_cm", "cm")],
        inputs=[("inflow", "-")],
        rhs=_tank_rhs,
        params={"k": 1.0, "a": 0.1, "leak_in": leak_in},
        input_bounds={"inflow": (0.0, 4.0)},
        state_bounds={"level_cm": (0.0, TOP_CM)},
        x0=[12.0],
        default_library="poly2",
        fit_hints=FitHints(excitation_bounds=excitation or {}),
    )


#: The plant has an unmodelled inflow of 1 cm/s; the model (the "biased surrogate") does not know it.
plant = _tank("tank_leaky", 1.0)
model = _tank("tank_model", 0.0)
#: The plant for the command line, excited on inflow <= 0.8 (steady levels below the top) when
#: ``track`` identifies its surrogate on the fly.
plant_cli = _tank("tank_leaky_cli", 1.0, {"inflow": (0.0, 0.8)})
HERE = __file__


def _records(n=4, steps=60, seed=1) -> list[Trajectory]:
    """Held-out records of the plant under random inputs, sampled at the controller step."""
    rng = np.random.default_rng(seed)
    out = []
    for r in range(n):
        x = np.array([rng.uniform(2.0, 18.0)])
        xs, us = [x], []
        for _ in range(steps):
            u = np.array([rng.uniform(0.0, 2.5)])
            x = rk4(plant.rhs, x[None], u[None], DT_S / 10, 10)[0]
            xs.append(x)
            us.append(u)
        us.append(us[-1])
        t = DT_S * np.arange(steps + 1)
        out.append(Trajectory(f"rec{r}", plant.state_names, plant.input_names, t, np.array(xs), np.array(us)))
    return out


def _cost():
    # the set point sits on the tank's top: the plant is driven against the bound
    return TrackingCost(Reference.constant({"level_cm": TOP_CM}, 40.0))


def _run(controller: str, cost):
    settings = MPCSettings(horizon_steps=15, dt_s=DT_S, tol=1e-7, qp_solver="osqp")
    ctrl = make_controller(controller, model, cost, settings).setup()
    res = run_tracking(ctrl, plant, np.array([12.0]), progress=False)
    return ctrl, res


@pytest.fixture(scope="module")
def bound():
    return error_bound_from_trajectories(model, _records(), DT_S, source="test records")


def test_error_bound_measures_the_unmodelled_inflow(bound):
    # the exact one-step effect of the 1 cm/s inflow through the outflow's lag: (1 - e^{-a dt}) / a
    expected = (1 - np.exp(-0.1 * DT_S)) / 0.1
    assert bound.one_step[0] == pytest.approx(expected, rel=1e-4)
    assert bound.n_samples == 4 * 60 and bound.quantile == 1.0


def test_ltv_robust_keeps_the_plant_below_the_top_where_ltv_overflows(bound):
    _, plain = _run("ltv", _cost())
    tube = TubeTrackingCost(_cost(), bound)
    ctrl, robust = _run("ltv-robust", tube)
    top_plain = plain.trajectory.states[:, 0].max()
    top_robust = robust.trajectory.states[:, 0].max()
    # ltv plans the level at the top, the unmodelled inflow carries the plant over it
    assert top_plain > TOP_CM + 0.3
    # the tube keeps the true plant inside (1e-3 cm: the QP's tolerance), close to the top
    assert top_robust <= TOP_CM + 1e-3
    assert robust.trajectory.states[-10:, 0].min() > TOP_CM - 1.0
    info = tube.info()
    m = info["tube_margins"]["level_cm"]
    assert len(m) == 15 and m[0] == pytest.approx(bound.one_step[0])
    assert all(b >= a for a, b in zip(m, m[1:]))  # the tube widens along the horizon
    assert max(m) <= 0.25 * TOP_CM + 1e-12  # capped at a quarter of the range
    assert info["error_bound"]["source"] == "test records"


def test_zero_bound_reproduces_ltv_inputs_exactly():
    _, plain = _run("ltv", _cost())
    zero = TubeTrackingCost(_cost(), TubeErrorBound.zero(model))
    _, robust = _run("ltv-robust", zero)
    np.testing.assert_array_equal(robust.trajectory.inputs, plain.trajectory.inputs)
    assert not any(zero.info()["tube_margins"]["level_cm"])


def test_a_plain_tracking_cost_on_the_true_model_runs_untightened():
    settings = MPCSettings(horizon_steps=10, dt_s=DT_S, qp_solver="osqp")
    check_applicable("ltv-robust", plant, _cost())  # no refusal
    cost = _cost()
    ctrl = make_controller("ltv-robust", plant, cost, settings).setup()
    assert ctrl.cost is cost  # nothing to tighten: ltv-robust is ltv


def test_refusals_name_the_reason():
    from sindyc_ev.control.costs import HorizonCost

    class OtherCost(HorizonCost):
        def bind(self, model, settings):  # pragma: no cover - never bound
            raise AssertionError

        def data(self, t_s, x, u_prev):  # pragma: no cover
            raise AssertionError

    assert "use --controller ltv" in tube_requires(plant, OtherCost())
    with pytest.raises(UsageError, match="--controller ltv-robust: .*OtherCost"):
        check_applicable("ltv-robust", plant, OtherCost())
    with pytest.raises(ParameterError, match="'volume' is not a state"):
        error_bound_from_values(model, {"volume": 1.0})
    with pytest.raises(ParameterError, match="finite number >= 0"):
        error_bound_from_values(model, {"level_cm": -1.0})
    with pytest.raises(ParameterError, match="sampled every"):
        error_bound_from_trajectories(model, _records(n=1), 1.0)


# -- the command line -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("tube_track")
    (d / "ref.csv").write_text("t_s,level_cm\n0,15\n20,15\n")
    spec = f"{HERE}:plant_cli"
    argv = ["identify-data", "--system", spec, "--dt", str(DT_S), "--quick", "--out", str(d / "data")]
    assert main(argv) == 0
    argv = ["identify", "--system", spec, "--data", str(d / "data"), "--library", "poly2", "--out", str(d / "id")]
    assert main(argv) == 0
    return d


def _track(work, out: str, *extra: str) -> tuple[int, dict | None]:
    argv = ["track", "--system", f"{HERE}:plant_cli", "--controller", "ltv-robust", "--reference"]
    argv += [str(work / "ref.csv"), "--dt", str(DT_S), "--no-progress", "--out", str(work / out), *extra]
    rc = main(argv)
    path = work / out / "metrics.json"
    return rc, json.loads(path.read_text()) if path.is_file() else None


def test_track_ltv_robust_on_the_fly_surrogate_measures_its_error_on_the_validation_records(work):
    rc, m = _track(work, "fly")
    assert rc == 0
    tube = m["tube"]
    assert "on-the-fly identification's validation records" in tube["error_bound"]["source"]
    assert tube["error_bound"]["n_samples"] > 0 and len(tube["tube_margins"]["level_cm"]) == 20
    assert m["constraint_violations"] == 0


def test_track_ltv_robust_with_given_error_records_it(work):
    rc, m = _track(work, "given", "--tube-error", "level=0.4")
    assert rc == 0
    assert m["tube"]["error_bound"] == {
        "one_step": {"level_cm": 0.4},
        "unit": "each state's unit per controller step",
        "source": "--tube-error",
        "dt_s": None,
        "quantile": None,
        "n_samples": 0,
    }
    assert m["tube"]["tube_margins"]["level_cm"][0] == 0.4


def test_track_ltv_robust_on_a_surrogate_reads_the_data_folder_beside_it_or_refuses(work, capsys):
    sur = str(work / "id" / "surrogate.json")
    rc, m = _track(work, "nodata", "--surrogate", sur)
    assert rc == 2 and m is None
    err = capsys.readouterr().err
    assert "--tube-error" in err and "one-step prediction error" in err
    import shutil

    shutil.copytree(work / "data", work / "id" / "data")
    rc, m = _track(work, "withdata", "--surrogate", sur)
    assert rc == 0
    assert str(work / "id" / "data") in m["tube"]["error_bound"]["source"]


@pytest.mark.parametrize(
    "value, words",
    [
        ("level_cm", "NAME=VALUE"),
        ("volume=1", "'volume' is not a state"),
        ("level_cm=-1", "finite number >= 0"),
        ("level_cm=nan", "finite number >= 0"),
    ],
)
def test_bad_tube_error_exits_2_naming_the_flag(work, capsys, value, words):
    rc, m = _track(work, f"bad_{abs(hash(value))}", "--tube-error", value)
    err = capsys.readouterr().err
    assert rc == 2 and m is None
    assert "--tube-error" in err and words in err


def test_tube_error_with_another_controller_is_refused(work, capsys):
    argv = ["track", "--system", f"{HERE}:plant_cli", "--controller", "ltv", "--reference", str(work / "ref.csv")]
    rc = main([*argv, "--dt", str(DT_S), "--tube-error", "level_cm=0.1", "--no-progress", "--out", str(work / "other")])
    assert rc == 2 and "--tube-error applies to --controller ltv-robust" in capsys.readouterr().err


def test_a_surrogate_needs_a_stored_bound_in_python(work):
    from sindyc_ev.ev.experiments import load_surrogate_for

    sur = load_surrogate_for(work / "id" / "surrogate.json", plant_cli)
    settings = MPCSettings(horizon_steps=10, dt_s=DT_S, qp_solver="osqp")
    cost = TrackingCost(Reference.constant({"level_cm": 15.0}, 10.0))
    with pytest.raises(UsageError, match="does not store; give it with --tube-error"):
        check_applicable("ltv-robust", sur, cost)
    with pytest.raises(ControllerError, match="ltv-robust: its tube margins need"):
        make_controller("ltv-robust", sur, cost, settings)
    sur.info["one_step_error"] = {"level_cm": 0.3}
    ctrl = make_controller("ltv-robust", sur, cost, settings).setup()
    assert ctrl.cost.bound.one_step == (0.3,) and ctrl.cost.info()["tube_margins"]["level_cm"][0] == 0.3


def test_margins_propagate_through_the_error_dynamics_and_their_caps():
    from sindyc_ev.control.tube import propagate_margins

    w, growth = np.array([1.0, 0.5]), np.array([[0.5, 0.0], [0.1, 1.0]])
    # by hand: e1 = w, e2 = G e1 + w, e3 = G e2 + w
    np.testing.assert_allclose(propagate_margins(w, 3, growth), [[1.0, 0.5], [1.5, 1.1], [1.75, 1.75]])
    # capped before each propagation: e2 = min((1.5, 1.1), caps), e3 = min(G e2 + w, caps)
    np.testing.assert_allclose(
        propagate_margins(w, 3, growth, caps=np.array([1.6, 1.0])), [[1.0, 0.5], [1.5, 1.0], [1.6, 1.0]]
    )
    np.testing.assert_allclose(propagate_margins(w, 2, growth, first=np.array([2.0, 0.0])), [[2.0, 0.0], [2.0, 0.7]])


def test_step_jacobians_are_the_prediction_step_s_derivatives():
    from sindyc_ev.control.tube import prediction_step, step_jacobians

    x = np.array([[3.0], [11.0], [17.5]])
    u = np.array([[0.2], [1.5], [3.0]])
    a, b = step_jacobians(model, DT_S, 4, x, u)
    assert a.shape == (3, 1, 1) and b.shape == (3, 1, 1)
    step = prediction_step(model, DT_S, 4)
    h = 1e-6
    for i in range(3):
        fd_x = (float(step(x[i] + h, u[i])) - float(step(x[i] - h, u[i]))) / (2 * h)
        fd_u = (float(step(x[i], u[i] + h)) - float(step(x[i], u[i] - h))) / (2 * h)
        assert a[i, 0, 0] == pytest.approx(fd_x, rel=1e-7) and b[i, 0, 0] == pytest.approx(fd_u, rel=1e-7)
    # the linear tank: ∂F/∂x = e^{-a dt} to RK4's accuracy, the same at every point
    assert a[:, 0, 0] == pytest.approx(np.exp(-0.1 * DT_S), rel=1e-7)
