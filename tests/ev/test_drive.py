"""The closed-loop machinery (plant, fallback, metrics, road) with simple stand-in controllers."""

import numpy as np
import pytest

from sindyc_ev.control.base import Controller, ControllerError, StepRecord
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road, perturbed_road
from sindyc_ev.simulation import Trajectory, simulate


class SpeedTracker(Controller):
    """Under-relaxed dead-beat tracking of the road speed; fails on chosen steps."""

    name = "p-tracker"

    def __init__(self, model, road, relax=0.65, fail_every=0, raise_every=0):
        super().__init__(model, None)
        self.road = road
        self.relax = relax
        self.fail_every, self.raise_every = fail_every, raise_every
        self.calls = 0

    def _build(self):
        pass  # the road is all it needs

    def _solve(self, x, t_s):
        self.calls += 1
        if self.raise_every and self.calls % self.raise_every == 0:
            raise RuntimeError("solver crashed")
        k = min(int(round(t_s)) + 1, self.road.time_s.size - 1)
        v_ref = self.road.speed_mps[k]
        drag = 0.5 * 1.293 * 2.22 * 0.23 * x[1] ** 2 + 0.011 * 2063 * 9.81 * np.tanh(x[1] / 0.5)
        f = self.relax * 2228.04 * (v_ref - x[1]) + drag
        u = np.zeros(self.model.n_inputs)
        u[0 if f >= 0 else 1] = min(abs(f), 15000.0)
        ok = not (self.fail_every and self.calls % self.fail_every == 0)
        preds = np.tile(u, (5, 1))
        return (u if ok else np.full_like(u, np.nan)), StepRecord(
            t_s, ok, "ok" if ok else "Maximum_Iterations_Exceeded", 3, 1e-4, np.tile(x, (6, 1)), preds
        )


@pytest.fixture(scope="module")
def cycle():
    return load_cycle("udds").head(200)


def _plan(model, cycle):
    zeros = np.zeros((cycle.time_s.size, model.n_inputs))
    x = np.zeros((cycle.time_s.size, model.n_states))
    x[:, 0], x[:, 1], x[:, 2] = cycle.distance_m, cycle.speed_mps, 90.0
    return Trajectory(model.name, model.state_names, model.input_names, cycle.time_s, x, zeros)


def test_step_before_setup_is_an_error():
    with pytest.raises(ControllerError, match="setup"):
        SpeedTracker(make_model("general"), None).step(np.zeros(3), 0.0)


def test_tracking_loop_runs_and_measures(cycle):
    model = make_model("general")
    road = nominal_road(cycle)
    ctrl = SpeedTracker(model, road).setup()
    res = run_closed_loop(ctrl, model, _plan(model, cycle), road, progress=False)
    m = res.metrics
    assert m["steps"] == 200 and res.trajectory.time_s.size == 201
    assert m["fallback_steps"] == 0 and m["failed_steps"] == 0
    assert m["max_band_violation_mps"] < 1.5
    assert m["battery_energy_wh"] == pytest.approx(model.battery_energy_wh(res.trajectory.states))
    assert m["distance_m"] == pytest.approx(res.trajectory["s_m"][-1])
    assert abs(m["final_distance_error_m"]) < 30
    # the plant trajectory is the simulator's for the applied inputs
    again = simulate(model, res.trajectory.time_s, res.trajectory.states[0], inputs=res.trajectory.inputs[:-1])
    np.testing.assert_allclose(again.states, res.trajectory.states, rtol=1e-12, atol=1e-9)


def test_failures_fall_back_and_are_counted(cycle):
    model = make_model("general")
    road = nominal_road(cycle)
    ctrl = SpeedTracker(model, road, fail_every=7, raise_every=11).setup()
    res = run_closed_loop(ctrl, model, _plan(model, cycle), road, progress=False)
    fails = sum(1 for k in range(1, 201) if k % 7 == 0 or k % 11 == 0)
    assert res.metrics["fallback_steps"] == fails == res.metrics["failed_steps"]
    assert np.all(np.isfinite(res.trajectory.inputs))
    statuses = [r.status for r in res.records]
    assert any(s.startswith("exception: RuntimeError") for s in statuses)
    # the fallback applies the previous good prediction, shifted
    k = next(i for i, r in enumerate(res.records) if r.fallback)
    np.testing.assert_array_equal(res.trajectory.inputs[k], res.records[k - 1].predicted_inputs[1])


def test_csv_has_plan_columns_plus_step_columns(cycle, tmp_path):
    model = make_model("thermal")
    road = nominal_road(cycle.head(20))
    ctrl = SpeedTracker(model, road).setup()
    res = run_closed_loop(ctrl, model, _plan(model, cycle.head(20)), road, progress=False)
    res.write(tmp_path)
    lines = (tmp_path / "closed_loop.csv").read_text().splitlines()
    assert lines[0] == "t_s,s_m,v_mps,soc_pct,f_acc_n,f_brake_n,temp_c,p_cool_w,solve_time_s,status,fallback"
    assert len(lines) == 22
    assert (tmp_path / "metrics.json").exists()


def test_measurement_noise_is_seeded(cycle):
    model = make_model("general")
    road = nominal_road(cycle.head(50))
    runs = []
    for seed in (1, 1, 2):
        ctrl = SpeedTracker(model, road).setup()
        runs.append(
            run_closed_loop(
                ctrl,
                model,
                _plan(model, cycle.head(50)),
                road,
                progress=False,
                noise_std={"v_mps": 0.2},
                noise_seed=seed,
            ).trajectory.states
        )
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    with pytest.raises(ValueError, match="unknown state"):
        run_closed_loop(
            SpeedTracker(model, road).setup(),
            model,
            _plan(model, cycle.head(50)),
            road,
            noise_std={"speed": 0.1},
            progress=False,
        )


def test_perturbed_road_is_bounded_seeded_and_keeps_stops():
    cyc = load_cycle("ftp75")
    a, b, c = perturbed_road(cyc, 5), perturbed_road(cyc, 5), perturbed_road(cyc, 6)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert not np.array_equal(a.speed_mps, c.speed_mps)
    dev = a.speed_mps - cyc.speed_mps
    assert np.abs(dev).max() <= 1.0 + 1e-12 and np.abs(dev).max() > 0.3
    assert (dev > 0.2).any() and (dev < -0.2).any()  # faster and slower traffic
    assert np.all(a.speed_mps[cyc.speed_mps == 0] == 0)
    assert np.all(a.lower_mps >= 0) and np.all(a.upper_mps <= 50)
    assert a.band_violation_mps(a.time_s, a.speed_mps).max() == 0.0


def test_status_with_commas_and_newlines_stays_one_csv_field(cycle, tmp_path):
    import csv as csvmod

    class CrashesWithCommas(SpeedTracker):
        def _solve(self, x, t_s):
            if self.calls == 1:  # the second step
                self.calls += 1
                raise RuntimeError("a, b\nc")
            return super()._solve(x, t_s)

    model = make_model("general")
    road = nominal_road(cycle.head(5))
    res = run_closed_loop(
        CrashesWithCommas(model, road).setup(), model, _plan(model, cycle.head(5)), road, progress=False
    )
    assert res.records[1].status == "exception: RuntimeError: a, b\nc"
    res.to_csv(tmp_path / "c.csv")
    with open(tmp_path / "c.csv", newline="") as fh:
        rows = list(csvmod.reader(fh))
    assert len(rows) == 7 and all(len(r) == len(rows[0]) for r in rows)
    assert rows[2][-2] == "exception: RuntimeError: a, b\nc"
