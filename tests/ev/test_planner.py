"""Full-trip planner: constraints, discretisation consistency, savings, errors."""

from __future__ import annotations

import argparse
import csv
import re

import numpy as np
import pytest

from sindyc_ev.control.transcription import build_transcription
from sindyc_ev.errors import (
    ComplementarityError,
    InfeasibleRequestError,
    SolverInfeasibleError,
    SolverLimitError,
    UsageError,
)
from sindyc_ev.ev.baseline import drive_cycle_exactly
from sindyc_ev.ev.cycles import DriveCycle, load_cycle
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.planner import Planner, SolverFailedError, _failure_class
from sindyc_ev.ev.planner_settings import PlannerSettings
from sindyc_ev.simulation import simulate

CYCLE = load_cycle("ftp75").head(120)


@pytest.fixture(scope="module")
def general():
    model = make_model("general")
    planner = Planner(model, CYCLE)
    return model, planner, planner.plan(model.default_x0())


@pytest.fixture(scope="module")
def thermal():
    model = make_model("thermal")
    planner = Planner(model, CYCLE)
    return model, planner, planner.plan(model.default_x0())


def _check_constraints(model, result, settings=PlannerSettings()):  # noqa: B008 - frozen
    v = result.states[:, 1]
    lower, upper = CYCLE.band(settings.speed_tolerance_mps, settings.max_speed_mps)
    tol = 1e-6  # IPOPT bound_relax_factor 1e-8, relative
    assert np.all(v >= lower - tol) and np.all(v <= upper + tol), (np.max(lower - v), np.max(v - upper))
    lo, hi = CYCLE.final_distance_bounds(settings.distance_tolerance_m)
    assert lo - 1e-4 <= result.distance_m <= hi + 1e-4  # 1e-8 relative on s in km
    assert np.all(result.states[:, 2] >= settings.min_soc_pct)
    f = result.inputs[:, :2]
    assert np.all(f >= 0.0) and np.all(f <= settings.max_force_n)
    np.testing.assert_allclose(result.states[0], model.default_x0(), atol=1e-9)
    if "temp_c" in result.state_names:
        temp = result.states[:, 3]
        assert np.all((temp >= settings.min_temp_c) & (temp <= settings.max_temp_c))
        p_cool = result.inputs[:, 2]
        assert np.all((p_cool >= 0.0) & (p_cool <= settings.max_cooling_w))
    for name, d in result.max_defect.items():
        assert d < 1e-6, (name, d)


@pytest.mark.parametrize("which", ["general", "thermal"])
def test_plan_satisfies_every_constraint(which, request):
    model, _, result = request.getfixturevalue(which)
    assert result.status == "Solve_Succeeded"
    _check_constraints(model, result)


def test_plan_resimulated_on_true_model_agrees(general):
    """Open-loop replay of the plan's inputs with the plant (RK4, 10 sub-steps).

    Tolerances: speed within 0.3 m/s everywhere (the midpoint rule is second
    order; the largest differences are at stops, where tanh(v/0.5) is stiff),
    distance within 0.3 %, battery energy within 0.5 %.
    """
    model, _, result = general
    replay = simulate(model, result.time_s, model.default_x0(), result.inputs)
    assert np.max(np.abs(replay.states[:, 1] - result.states[:, 1])) < 0.3
    assert abs(replay.states[-1, 0] - result.states[-1, 0]) < 3e-3 * result.distance_m
    e_replay = model.battery_energy_wh(replay.states)
    assert abs(e_replay - result.battery_energy_wh) < 5e-3 * abs(result.battery_energy_wh)


def test_energy_plan_saves_against_exact_cycle(general):
    model, _, result = general
    base = drive_cycle_exactly(model, CYCLE, model.default_x0())
    assert base.max_speed_error_mps < 0.02
    replay = simulate(model, base.time_s, model.default_x0(), base.inputs)
    np.testing.assert_allclose(replay.states, base.states, atol=1e-9)
    saving = (base.battery_energy_wh - result.battery_energy_wh) / base.battery_energy_wh
    assert saving > 0.03, saving


def test_complementarity_holds_without_constraint(general, thermal):
    for _, _, result in (general, thermal):
        assert result.complementarity_max_n <= PlannerSettings().complementarity_tol_n
        assert np.max(np.minimum(result.inputs[:, 0], result.inputs[:, 1])) <= 1.0


def test_trapezoidal_scheme_exploit_is_caught():
    """The trapezoidal rule creates energy at stops by accelerating and braking at once."""
    model = make_model("general")
    planner = Planner(model, CYCLE, PlannerSettings(discretisation="trapezoidal"))
    with pytest.raises(ComplementarityError, match="accelerates and brakes at once"):
        planner.plan()


def test_relaxed_and_penalty_complementarity_agree_with_default(general):
    model, _, ref = general
    for mode in ("relaxed", "penalty"):
        result = Planner(model, CYCLE, PlannerSettings(complementarity=mode)).plan()
        assert result.complementarity_max_n < 1.0
        assert abs(result.battery_energy_wh - ref.battery_energy_wh) < 1e-3 * ref.battery_energy_wh


def test_thesis_objective_smooths_inside_band(general):
    model, _, energy_plan = general
    result = Planner(model, CYCLE, PlannerSettings(objective="thesis")).plan()
    _check_constraints(model, result)
    base = drive_cycle_exactly(model, CYCLE, model.default_x0())
    # the quadratic force terms smooth the profile: far less Σ F² than the exact cycle
    assert np.sum(result.inputs[:, :2] ** 2) < 0.5 * np.sum(base.inputs[:, :2] ** 2)
    assert result.battery_energy_wh < base.battery_energy_wh
    assert result.battery_energy_wh > energy_plan.battery_energy_wh


def test_plan_is_repeatable_and_warm_startable(general):
    model, planner, result = general
    again = planner.plan(model.default_x0(), initial_guess=result)
    assert again.iterations <= result.iterations
    assert abs(again.objective_value - result.objective_value) < 1e-6 * abs(result.objective_value)
    lower_soc = planner.plan(model.default_x0(60.0))
    assert lower_soc.states[0, 2] == pytest.approx(60.0)
    assert lower_soc.battery_energy_wh == pytest.approx(result.battery_energy_wh, rel=1e-3)


class _Surrogate:
    """Only the protocol's parts the planner uses (names, roles, scales, casadi_rhs, energy), no EVModel."""

    def __init__(self, model):
        self.state_names, self.input_names = model.state_names, model.input_names
        self.states, self.inputs, self.roles, self.scales = model.states, model.inputs, model.roles, model.scales
        self.casadi_rhs, self.n_states = model.casadi_rhs, model.n_states
        self.battery_energy_wh = model.battery_energy_wh
        self.default_x0 = model.default_x0


def test_planner_accepts_any_model_with_the_interface(general):
    model, _, result = general
    other = Planner(_Surrogate(model), CYCLE).plan(model.default_x0())
    assert other.objective_value == pytest.approx(result.objective_value, rel=1e-8)
    with pytest.raises(TypeError, match="lacks"):
        Planner(object(), CYCLE)


def test_transcription_pack_unpack_roundtrip():
    tr = build_transcription(make_model("thermal"), 7, 1.0)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(8, 4)), rng.normal(size=(7, 3))
    x2, u2 = tr.unpack(tr.pack(x, u))
    np.testing.assert_allclose(x2, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2, u, rtol=0, atol=1e-12)


# -- bad input ------------------------------------------------------------------------------
def test_initial_soc_below_limit_names_constraint(general):
    model, planner, _ = general
    with pytest.raises(InfeasibleRequestError, match=r"initial SOC 25 % violates .*SOC"):
        planner.plan(model.default_x0(25.0))


def test_initial_speed_and_temperature_checked(thermal):
    model, planner, _ = thermal
    x0 = model.default_x0()
    x0[1] = 5.0
    with pytest.raises(InfeasibleRequestError, match="speed band"):
        planner.plan(x0)
    x0 = model.default_x0()
    x0[3] = 45.0
    with pytest.raises(InfeasibleRequestError, match="temperature"):
        planner.plan(x0)


def test_cycle_faster_than_speed_limit():
    t = np.arange(0.0, 31.0)
    fast = DriveCycle("fast", t, np.minimum(3.0 * t, 55.0))
    with pytest.raises(InfeasibleRequestError, match="speed limit"):
        Planner(make_model("general"), fast)


def test_unreachable_final_distance():
    with pytest.raises(InfeasibleRequestError, match="final distance"):
        Planner(make_model("general"), CYCLE, target_distance_m=2.0 * CYCLE.total_distance_m)


def test_band_unreachable_with_force_limit():
    planner = Planner(make_model("general"), CYCLE, PlannerSettings(max_force_n=300.0))
    with pytest.raises(InfeasibleRequestError, match="max_force_n"):
        planner.plan()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"objective": "fast"},
        {"speed_tolerance_mps": -1.0},
        {"min_soc_pct": 90.0, "max_soc_pct": 80.0},
        {"rk4_substeps": 0},
        {"max_iter": 1.5},
    ],
)
def test_settings_validation(kwargs):
    with pytest.raises(ValueError):
        PlannerSettings(**kwargs)


# -- solver failures ------------------------------------------------------------------------
def test_iteration_limit_maps_to_solver_limit_error():
    planner = Planner(make_model("general"), CYCLE, PlannerSettings(max_iter=3))
    with pytest.raises(SolverLimitError, match="Maximum_Iterations_Exceeded") as info:
        planner.plan()
    assert info.value.status == "Maximum_Iterations_Exceeded"


def test_infeasible_solve_maps_to_solver_infeasible_error():
    """Passes every pre-check, but the trip needs more than 0.01 % of SOC."""
    planner = Planner(make_model("general"), CYCLE, PlannerSettings(min_soc_pct=89.99))
    with pytest.raises(SolverInfeasibleError, match="Infeasible_Problem_Detected"):
        planner.plan()


def test_failure_status_table():
    assert _failure_class("Infeasible_Problem_Detected") is SolverInfeasibleError
    assert _failure_class("Maximum_WallTime_Exceeded") is SolverLimitError
    assert _failure_class("Restoration_Failed") is SolverFailedError
    assert _failure_class("Invalid_Number_Detected") is SolverFailedError


# -- command line ---------------------------------------------------------------------------
def _run_cli(argv):
    """The plan command's own function (errors raise; sindyc_ev.cli.main turns them into exit 2)."""
    from sindyc_ev.cli.plan import register

    parser = argparse.ArgumentParser(prog="sindyc-ev")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    finally:
        from sindyc_ev.io import release_locks

        release_locks()  # what sindyc_ev.cli.main does when a command returns


def test_cli_plan_writes_outputs(tmp_path):
    cyc = tmp_path / "short.csv"
    load_cycle("udds").head(60).to_csv(cyc)
    out = tmp_path / "run"
    assert (
        _run_cli(["plan", "--cycle", str(cyc), "--model", "thermal", "--objective", "energy", "--out", str(out)]) == 0
    )
    with open(out / "plan.csv") as fh:
        header = next(csv.reader(fh))
    assert header == ["t_s", "s_m", "v_mps", "soc_pct", "f_acc_n", "f_brake_n", "temp_c", "p_cool_w"]
    import json

    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "battery_energy_wh",
        "baseline_energy_wh",
        "saving_pct",
        "distance_m",
        "status",
        "iterations",
        "solve_time_s",
    ):
        assert key in m
    assert m["status"] == "Solve_Succeeded" and m["saving_pct"] > 0
    for name in ("speed_band.png", "forces.png", "soc.png", "temperature.png"):
        assert (out / name).stat().st_size > 1000


def test_cli_failed_request_writes_nothing(tmp_path):
    out = tmp_path / "run"
    # an initial SOC below the planner's floor: refused before any work (the planner itself would
    # raise InfeasibleRequestError, test_infeasible_* above)
    with pytest.raises(UsageError, match=r"--soc0 20 % is outside the planner's SOC range"):
        _run_cli(["plan", "--cycle", "udds", "--model", "general", "--soc0", "20", "--out", str(out)])
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_thesis_euler_scheme_undercounts_energy():
    """The thesis's explicit Euler pays traction power at the start-of-step speed: launches are free.

    The plan it returns claims far less energy than the plant needs for its inputs,
    while the default midpoint plan agrees with the plant to 0.5 % (see above).
    """
    model = make_model("general")
    result = Planner(model, CYCLE, PlannerSettings(discretisation="euler", complementarity_tol_n=1e9)).plan()
    replay = simulate(model, result.time_s, model.default_x0(), result.inputs)
    assert result.battery_energy_wh < 0.8 * model.battery_energy_wh(replay.states)


def test_cli_failed_solve_writes_nothing(tmp_path, monkeypatch, capsys):
    import functools

    from sindyc_ev.cli import main
    from sindyc_ev.ev import planner_settings as settings_module

    monkeypatch.setattr(settings_module, "PlannerSettings", functools.partial(PlannerSettings, max_iter=2))
    out = tmp_path / "run"
    with pytest.raises(SolverLimitError, match="Maximum_Iterations_Exceeded"):
        _run_cli(["plan", "--cycle", "udds", "--model", "general", "--out", str(out)])
    assert main(["plan", "--cycle", "udds", "--model", "general", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert re.search("Maximum_Iterations_Exceeded.*nothing was written", err) and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def _scalar_reachability(planner, x0):
    """The reachability check as it was before it became one CasADi call: two model calls per
    interval; returns the error message, or None when every interval is reachable."""
    m, s, sig = planner.model, planner.settings, planner.sig
    u_acc, u_brk = np.zeros(len(m.input_names)), np.zeros(len(m.input_names))
    u_acc[sig.traction] = u_brk[sig.brake] = s.max_force_n
    x, iv, dt = np.array(x0, dtype=float), sig.speed, planner.dt_s
    v_lo = v_hi = float(x0[iv])
    lower, upper = planner.band_lower_mps, planner.band_upper_mps
    for k in range(planner.n_intervals):
        x_hi, x_lo = x.copy(), x.copy()
        x_hi[iv], x_lo[iv] = v_hi, v_lo
        a_max = float(m.casadi_rhs(x_hi, u_acc)[iv])
        a_min = float(m.casadi_rhs(x_lo, u_brk)[iv])
        new_hi = min(v_hi + dt * a_max, upper[k + 1])
        new_lo = max(v_lo + dt * a_min, lower[k + 1], 0.0)
        if new_lo > new_hi + 1e-9:
            if lower[k + 1] > v_hi + dt * a_max:
                why = (
                    f"needs {(lower[k + 1] - v_hi) / dt:.2f} m/s² but max_force_n = "
                    f"{s.max_force_n:g} N gives at most {a_max:.2f} m/s²"
                )
            else:
                why = (
                    f"needs {(upper[k + 1] - v_lo) / dt:.2f} m/s² but max_force_n = "
                    f"{s.max_force_n:g} N of braking gives at most {a_min:.2f} m/s²"
                )
            return (
                f"speed band [{lower[k + 1]:.2f}, {upper[k + 1]:.2f}] m/s at t = "
                f"{planner.time_s[k + 1]:g} s cannot be reached from [{v_lo:.2f}, {v_hi:.2f}] m/s "
                f"at t = {planner.time_s[k]:g} s: it {why}"
            )
        v_lo, v_hi = new_lo, new_hi
    return None


def _hard_stop_cycle():
    t = np.arange(0.0, 61.0)
    v = np.where(t <= 40, 0.5 * t, np.maximum(20.0 - 7.0 * (t - 40), 0.0))
    return DriveCycle("hard_stop", t, v)


@pytest.mark.parametrize(
    "model_name,cycle,force",
    [
        ("general", CYCLE, 15000.0),
        ("thermal", CYCLE, 15000.0),  # feasible
        ("general", CYCLE, 300.0),  # traction cannot follow the band
        ("general", _hard_stop_cycle(), 2000.0),  # braking cannot follow the band
        ("thermal", _hard_stop_cycle(), 2500.0),
    ],
)
def test_vectorised_reachability_gives_the_scalar_verdicts(model_name, cycle, force):
    model = make_model(model_name)
    planner = Planner(model, cycle, PlannerSettings(max_force_n=force))
    for x0 in (model.default_x0(), model.default_x0(soc_pct=50.0)):
        expected = _scalar_reachability(planner, x0)
        if expected is None:
            planner._check_reachable_speeds(x0)  # no error
        else:
            with pytest.raises(InfeasibleRequestError) as err:
                planner._check_reachable_speeds(x0)
            assert str(err.value) == expected
    if force < 15000.0:
        assert expected is not None  # the infeasible cases are infeasible


def test_defect_values_equal_the_defects_of_w(general):
    """The defect function built once with the transcription evaluates the transcription's defects."""
    import casadi as ca

    model, planner, result = general
    tr = planner.transcription
    ref = np.asarray(ca.Function("d", [tr.w], [tr.defects])(tr.pack(result.states, result.inputs)))
    np.testing.assert_array_equal(
        tr.defect_values(result.states, result.inputs), ref.reshape(tr.n_intervals, tr.n_states) * tr.x_scale
    )
