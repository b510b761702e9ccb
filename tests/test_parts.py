"""Unit tests of the parts the long functions were split into, without any solver.

Pairing and selection (``SINDyCEstimator.fit``), the closed loop's step parts
(``run_closed_loop``), the excitation's parts (``excite``) and the QP-MPC assembly
and tracking cost. No IPOPT / OSQP / CVXPY solve and no pysindy fit is made: the
plants are integrated by the project's RK4 and compared with closed forms.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.closed_loop import (
    FAULT_COUNTERS,
    ClosedLoopResult,
    Measurement,
    PlantStepper,
    StepLog,
    accept_step,
    call_controller,
    fallback_input,
    simulate_closed_loop,
    step_plant,
    tracking_metrics,
)
from sindyc_ev.closed_loop import time_grid as loop_time_grid
from sindyc_ev.control.base import Controller, StepRecord, all_finite
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.control.qp.assembly import QPLayout, discrete_affine, zoh_discretise
from sindyc_ev.control.qp.osqp_backend import OSQPMPC
from sindyc_ev.ev.models import make_model
from sindyc_ev.errors import (
    DataError,
    IdentificationError,
    MissingFileError,
    ParameterError,
    SindycEvError,
    UsageError,
)
from sindyc_ev.faults import FaultSchedule
from sindyc_ev.identification.estimator import SINDyCEstimator
from sindyc_ev.identification.pairing import (
    INPUT_HINT,
    as_trajectories,
    check_excitation,
    check_trajectory,
    pair_samples,
    scaling,
)
from sindyc_ev.identification.selection import make_optimizer, reduce_group, select
from sindyc_ev.ev.excitation import (
    InputBounds,
    SpeedFollowingDriver,
    _vehicle_x0,
    _VehiclePolicy,
)
from sindyc_ev.ev.excitation import _time_grid as signal_time_grid
from sindyc_ev.signals import excite_inputs
from sindyc_ev.simulation import Trajectory
from sindyc_ev.system import Exclusion, FitHints


# -- helpers -----------------------------------------------------------------------------------
def _traj(t, x, u, states=("a", "b"), inputs=("u",), name="data"):
    return Trajectory(name, tuple(states), tuple(inputs), np.asarray(t, float),
                      np.asarray(x, float).reshape(len(t), -1), np.asarray(u, float).reshape(len(t), -1))


def _decay(x0=0.0, **kw):
    """dx/dt = -x + u (exact ZOH step: x' = e^{-T} x + (1 - e^{-T}) u)."""
    return System("decay", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]], x0=[x0], **kw)


def _exact_decay(x0, inputs, dt):
    e = math.exp(-dt)
    xs = [x0]
    for u in inputs:
        xs.append(e * xs[-1] + (1.0 - e) * u)
    return np.array(xs)


def _no_ev():
    return {"fail": False, "timeout": False, "missing": False, "nan": [], "frozen": {}}


class FakeController(Controller):
    """Returns ``policy(k, x)`` at step k = round(t / dt); predicted inputs u, u + 0.1, u + 0.2."""

    name = "fake"

    def __init__(self, model, policy, dt=1.0, fail_steps=(), raise_steps=(), sleep_s=0.0):
        super().__init__(model, None)
        self.policy, self.dt = policy, dt
        self.fail_steps, self.raise_steps, self.sleep_s = set(fail_steps), set(raise_steps), sleep_s
        self.calls = []

    def _build(self):
        self.built = True

    def _solve(self, x, t_s):
        k = round(t_s / self.dt)
        self.calls.append((k, x.copy()))
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if k in self.raise_steps:
            raise RuntimeError(f"solver crashed at step {k}")
        u = np.atleast_1d(np.asarray(self.policy(k, x), dtype=float))
        preds = np.array([u + 0.1 * i for i in range(3)])
        ok = k not in self.fail_steps
        return u, StepRecord(t_s, ok, "ok" if ok else "Maximum_Iterations_Exceeded", 2, 1e-4,
                             np.tile(x, (4, 1)), preds)


# ================================================================================================
# pairing
# ================================================================================================
def test_pair_samples_continuous_uses_midpoints_rates_and_held_inputs():
    tr = _traj([0.0, 0.5, 1.0, 1.5], [[0, 10], [1, 10], [3, 11], [6, 13]], [10, 20, 30, 40])
    p = pair_samples([tr], ("a", "b"), ("a", "b"), "continuous", 0.5)
    assert p.n_pairs == p.n_kept == 3
    np.testing.assert_allclose(p.x[0], [[0.5, 10], [2, 10.5], [4.5, 12]])
    np.testing.assert_allclose(p.y[0], [[2, 0], [4, 2], [6, 4]])
    np.testing.assert_allclose(p.u[0], [[10], [20], [30]])  # u[k] held on [t_k, t_k+1); last row unused
    assert len(p.groups) == 1 and p.groups[0][0] == [0, 1]


def test_pair_samples_discrete_uses_first_sample_and_increment():
    tr = _traj([0, 1, 2], [[1, 0], [4, 1], [2, 3]], [5, 6, 7])
    p = pair_samples([tr], ("a", "b"), ("a", "b"), "discrete", 1.0)
    np.testing.assert_allclose(p.x[0], [[1, 0], [4, 1]])
    np.testing.assert_allclose(p.y[0], [[3, 1], [-2, 2]])
    np.testing.assert_allclose(p.u[0], [[5], [6]])


def test_pair_samples_reads_library_states_by_name_and_stacks_trajectories():
    tr1 = _traj([0, 1, 2], [[1, 100], [2, 200], [4, 300]], [0, 1, 2])
    tr2 = _traj([0, 1, 2, 3], [[0, 7], [1, 7], [1, 8], [1, 9]], [3, 4, 5, 6])
    p = pair_samples([tr1, tr2], ("a", "b"), ("b",), "discrete", 1.0)  # only b is a library state
    x, u, y = p.stacked()
    np.testing.assert_allclose(x.ravel(), [100, 200, 7, 7, 8])
    np.testing.assert_allclose(y.ravel(), [100, 100, 0, 1, 1])
    np.testing.assert_allclose(u.ravel(), [0, 1, 3, 4, 5])
    assert p.n_pairs == 5


def _ev_like_system(exclusion):
    return System(
        "evlike", [("s_m", "m"), ("v_mps", "m/s"), ("soc_pct", "%")], [("f_n", "N")],
        lambda x, u, p: [x[1], -0.1 * x[1] + u[0], -0.01 * u[0]],
        kinematics={"s_m": "v_mps"}, ignorable=("s_m",), fit_hints=FitHints(exclusion=exclusion))


def test_system_exclusion_leaves_exactly_the_low_speed_pairs_out_of_the_named_equation():
    sysm = _ev_like_system(Exclusion("v_mps", 2.0, ("v_mps",)))
    learned, library, excl, rows = SINDyCEstimator()._physics(sysm)
    assert learned == ("v_mps", "soc_pct") and library == ("v_mps", "soc_pct")  # s_m known and ignorable
    assert rows == [0]
    # v per sample: pairs (0,1) (1,3) (3,4) (4,1.5) (1.5,2) (2,2): min(v) >= 2 only in pairs 2 and 5
    v = [0.0, 1.0, 3.0, 4.0, 1.5, 2.0, 2.0]
    n = len(v)
    tr = Trajectory("evlike", sysm.state_names, sysm.input_names, np.arange(n, dtype=float),
                    np.column_stack([np.arange(n), v, np.linspace(90, 89, n)]), np.ones((n, 1)))
    p = pair_samples([tr], sysm.state_names, library, "continuous", 1.0, excl, rows)
    np.testing.assert_array_equal(p.keep[0], [False, False, True, False, False, True])
    assert (p.n_pairs, p.n_kept) == (6, 2)
    (rows_v, masks_v), (rows_soc, masks_soc) = p.groups
    assert rows_v == [0] and rows_soc == [1]  # the speed equation alone leaves them out
    np.testing.assert_array_equal(masks_v[0], p.keep[0])
    assert masks_soc[0].all()  # the SOC equation uses every pair
    x, _, y = p.stacked()
    np.testing.assert_allclose(x[:, 0], [3.5, 2.0])  # midpoints of the kept pairs
    np.testing.assert_allclose(y[:, 0], [1.0, 0.0])
    assert p.stacked(masks_soc)[0].shape == (6, 2)


def test_exclusion_without_named_equations_applies_to_every_learned_equation():
    sysm = _ev_like_system(Exclusion("v_mps", 2.0))
    _, library, excl, rows = SINDyCEstimator()._physics(sysm)
    assert rows == [0, 1]
    tr = Trajectory("evlike", sysm.state_names, sysm.input_names, np.arange(4.0),
                    np.column_stack([np.arange(4.0), [0.0, 3.0, 3.0, 5.0], [90, 89, 88, 87]]), np.ones((4, 1)))
    p = pair_samples([tr], sysm.state_names, library, "discrete", 1.0, excl, rows)
    assert len(p.groups) == 1 and p.groups[0][0] == [0, 1]
    np.testing.assert_array_equal(p.groups[0][1][0], [False, True, True])


def test_physics_rejects_an_exclusion_of_an_unlearned_equation():
    sysm = _ev_like_system(Exclusion("v_mps", 2.0, ("s_m",)))  # s_m is kinematic: not learned
    with pytest.raises(IdentificationError, match="s_m"):
        SINDyCEstimator()._physics(sysm)


def test_check_trajectory_accepts_clean_uniform_data():
    tr = _traj([0, 0.5, 1.0, 1.5], np.ones((4, 2)), np.zeros(4))
    assert check_trajectory(tr, "training trajectory 0", ("a", "b"), ("u",), 0.5) is None


@pytest.mark.parametrize("field, row, what", [("states", 2, "states"), ("inputs", 1, "inputs"),
                                              ("time_s", 3, "time_s")])
def test_check_trajectory_rejects_nan_and_names_the_first_bad_sample(field, row, what):
    tr = _traj([0, 1, 2, 3, 4], np.ones((5, 2)), np.zeros(5))
    arr = getattr(tr, field).copy()
    arr[row, ...] = np.nan if field != "time_s" else np.inf
    tr = tr.replace(**{field: arr})
    with pytest.raises(IdentificationError, match=rf"run 7: {what} contain NaN or inf \(first at sample {row}\)"):
        check_trajectory(tr, "run 7", ("a", "b"), ("u",), 1.0)


@pytest.mark.parametrize("t", [[0, 1, 1, 2], [0, 1, 3, 4], [3, 2, 1, 0]])
def test_check_trajectory_rejects_non_uniform_or_non_increasing_time(t):
    tr = _traj(t, np.ones((4, 2)), np.zeros(4))
    with pytest.raises(IdentificationError, match="uniformly spaced at dt_s = 1.0"):
        check_trajectory(tr, "training trajectory 0", ("a", "b"), ("u",), 1.0)


def test_check_trajectory_rejects_missing_columns_other_inputs_and_too_few_samples():
    tr = _traj([0, 1, 2], np.ones((3, 2)), np.zeros(3))
    with pytest.raises(IdentificationError, match=r"missing state column\(s\) \['c'\]"):
        check_trajectory(tr, "t0", ("a", "b", "c"), ("u",), 1.0)
    with pytest.raises(IdentificationError, match="inputs"):
        check_trajectory(tr, "t0", ("a", "b"), ("w",), 1.0)
    short = _traj([0, 1], np.ones((2, 2)), np.zeros(2))
    with pytest.raises(IdentificationError, match="at least 3 samples, got 2"):
        check_trajectory(short, "t0", ("a", "b"), ("u",), 1.0)
    assert issubclass(IdentificationError, ValueError)


def test_as_trajectories_arrays_equal_trajectory_objects():
    x = np.array([[0.0, 1.0], [1.0, 2.0], [3.0, 2.5], [4.0, 4.0]])
    u = np.array([1.0, -1.0, 2.0, 0.0])  # 1-D: one input
    (tr,) = as_trajectories(x, u=u, t=0.5, feature_names=["a", "b", "u"])
    assert tr.state_names == ("a", "b") and tr.input_names == ("u",)
    np.testing.assert_allclose(tr.time_s, [0.0, 0.5, 1.0, 1.5])
    np.testing.assert_allclose(tr.states, x)
    np.testing.assert_allclose(tr.inputs, u[:, None])
    ref = _traj([0.0, 0.5, 1.0, 1.5], x, u)
    pa = pair_samples([tr], ("a", "b"), ("a", "b"), "continuous", 0.5)
    pb = pair_samples(as_trajectories(ref), ("a", "b"), ("a", "b"), "continuous", 0.5)
    for got, want in zip(pa.stacked(), pb.stacked()):
        np.testing.assert_allclose(got, want)


def test_as_trajectories_lists_default_names_times_and_system_names():
    xs = [np.zeros((3, 1)), np.ones((4, 1))]
    us = [np.zeros((3, 2)), np.ones((4, 2))]
    trs = as_trajectories(xs, u=us, t=[np.array([0.0, 2.0, 4.0]), 2.0])
    assert len(trs) == 2 and trs[0].state_names == ("x0",) and trs[0].input_names == ("u0", "u1")
    np.testing.assert_allclose(trs[0].time_s, [0, 2, 4])
    np.testing.assert_allclose(trs[1].time_s, [0, 2, 4, 6])
    (one,) = as_trajectories(np.zeros((3, 1)), u=np.zeros((3, 1)))  # default dt 1
    np.testing.assert_allclose(one.time_s, [0, 1, 2])
    sysm = _decay()
    (named,) = as_trajectories(np.zeros((3, 1)), u=np.zeros((3, 1)), system=sysm)
    assert (named.model_name, named.state_names, named.input_names) == ("decay", ("x",), ("u",))
    tr = _traj([0, 1, 2], np.zeros((3, 2)), np.zeros(3))
    assert as_trajectories(tr)[0] is tr
    both = as_trajectories([tr, tr])
    assert len(both) == 2 and all(b is tr for b in both)


def test_as_trajectories_errors_say_what_is_wrong():
    x, u = np.zeros((4, 2)), np.zeros((4, 1))
    with pytest.raises(IdentificationError, match="needs the inputs"):
        as_trajectories(x)
    with pytest.raises(IdentificationError, match="2 state arrays but 1 input arrays"):
        as_trajectories([x, x], u=[u])
    with pytest.raises(IdentificationError, match="feature_names has 2 names for 2 states and 1 inputs"):
        as_trajectories(x, u=u, feature_names=["a", "b"])
    with pytest.raises(IdentificationError, match=r"x must be \(n, 1\)"):  # wrong column count
        as_trajectories(x, u=u, system=_decay())
    with pytest.raises(IdentificationError, match="got"):
        as_trajectories(x, u=np.zeros((3, 1)))  # rows differ
    with pytest.raises(IdentificationError, match="t must have 4 times"):
        as_trajectories(x, u=u, t=np.arange(3.0))
    tr = _traj([0, 1, 2], np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(IdentificationError, match="inside the Trajectory"):
        as_trajectories([tr], u=[u])


def test_scaling_standardises_states_and_inputs_and_targets():
    x = np.array([[1.0, 10.0], [3.0, 10.0 + 4.0]])
    u = np.array([[2.0], [-2.0]])
    y = np.array([[0.0, 1.0], [6.0, 1.0 + 2.0]])
    xc, xs, us, ys = scaling(x, u, y, scale_variables=True, scale_targets=True)
    np.testing.assert_allclose(xc, [2.0, 12.0])
    np.testing.assert_allclose(xs, [1.0, 2.0])
    np.testing.assert_allclose(us, [2.0])  # not centred: std of ±2 is 2
    np.testing.assert_allclose(ys, [3.0, 1.0])
    xc, xs, us, ys = scaling(x, u, y, scale_variables=False, scale_targets=False)
    np.testing.assert_array_equal(np.concatenate([xc, xs - 1, us - 1, ys - 1]), 0.0)


def test_check_excitation_names_the_constant_input_or_state():
    x = np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    y = np.array([[1.0, 0.0], [2.0, 0.0], [1.0, 0.0]])
    with pytest.raises(IdentificationError, match="input w is constant") as exc:
        check_excitation(x, np.array([[1.0, 3.0], [2.0, 3.0], [0.0, 3.0]]), y, ("a", "b"), ("u", "w"))
    assert INPUT_HINT in str(exc.value)
    with pytest.raises(IdentificationError, match="state b does not change"):
        check_excitation(x, np.array([[1.0], [2.0], [0.0]]), y, ("a", "b"), ("u",))


# ================================================================================================
# selection
# ================================================================================================
def test_select_takes_the_sparsest_model_within_the_tolerance():
    errors = [0.100, 0.104, 0.200, 0.103, 0.106]
    complexity = [10, 6, 2, 4, 3]
    # within 5 % of 0.100 (<= 0.105): candidates 0, 1, 3; the sparsest is 3 (0.106 is just out)
    assert select(errors, complexity, 0.05) == 3
    assert select(errors, complexity, 0.0) == 0   # only the best
    assert select(errors, complexity, 1.0) == 2   # everything up to 0.2 counts


def test_select_ignores_nan_and_inf_errors():
    errors = [float("nan"), float("inf"), 0.50, 0.51]
    assert select(errors, [1, 1, 5, 3], 0.05) == 3  # the sparse but broken candidates are never chosen
    assert select([float("nan"), 0.3], [0, 9], 0.0) == 1


def test_select_breaks_complexity_ties_by_error_and_raises_without_finite_errors():
    assert select([0.30, 0.29, 0.31], [3, 3, 3], 0.1) == 1
    with pytest.raises(IdentificationError, match="no candidate model has a finite"):
        select([float("nan"), float("inf")], [1, 2], 0.05)


def test_reduce_group_qr_keeps_every_subset_least_squares_problem():
    rng = np.random.default_rng(3)
    theta, y = rng.normal(size=(40, 4)), rng.normal(size=(40, 2))
    g = reduce_group([0, 1], theta, y, data=None, reduce=True)
    assert g.reduced and g.theta.shape == (4, 4) and g.y.shape == (4, 2) and g.rows == [0, 1]
    const = np.sum(y ** 2, axis=0) - np.sum(g.y ** 2, axis=0)  # ||y||² − ||Qᵀy||²
    for cols in ([0], [1, 3], [0, 1, 2, 3]):
        xi = rng.normal(size=(len(cols), 2))
        full = np.sum((theta[:, cols] @ xi - y) ** 2, axis=0)
        red = np.sum((g.theta[:, cols] @ xi - g.y) ** 2, axis=0)
        np.testing.assert_allclose(full - red, const, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(np.linalg.lstsq(g.theta[:, cols], g.y, rcond=None)[0],
                                   np.linalg.lstsq(theta[:, cols], y, rcond=None)[0], atol=1e-10)
    plain = reduce_group([1], theta, y, data=None, reduce=False)
    assert not plain.reduced and plain.theta is theta and plain.y is y


def test_make_optimizer_default_stlsq_and_a_copy_of_the_users_optimizer():
    import pysindy as ps

    opt = make_optimizer(None, 0.3, 1e-5, 7)
    assert isinstance(opt, ps.STLSQ) and (opt.threshold, opt.alpha, opt.max_iter) == (0.3, 1e-5, 7)
    user = ps.STLSQ(threshold=0.01, alpha=0.5)
    mine = make_optimizer(user, 0.2, 1e-8, 20)
    assert mine is not user and mine.threshold == 0.2 and mine.alpha == 0.5
    assert user.threshold == 0.01  # the user's optimizer is untouched


# ================================================================================================
# closed loop: the parts of a step
# ================================================================================================
def _rec(success=True, preds=((1.0, 10.0), (2.0, 20.0), (3.0, 30.0))):
    p = np.asarray(preds, dtype=float)
    return StepRecord(0.0, success, "ok", 1, 0.0, np.zeros((p.shape[0] + 1, 1)), p)


def test_accept_step_needs_success_in_time_and_a_finite_input_of_the_right_shape():
    good = np.array([1.0, 2.0])
    assert accept_step(_rec(), good, False, 2) is True
    assert accept_step(_rec(success=False), good, False, 2) is False
    assert accept_step(_rec(), good, True, 2) is False           # timed out
    assert accept_step(_rec(), None, False, 2) is False
    assert accept_step(_rec(), np.array([1.0]), False, 2) is False   # wrong shape
    assert accept_step(_rec(), np.array([1.0, np.nan]), False, 2) is False
    assert accept_step(_rec(), np.array([np.inf, 0.0]), False, 2) is False


def test_fallback_input_shifts_the_last_good_prediction_then_holds_its_end():
    rec = _rec()
    np.testing.assert_array_equal(fallback_input(None, 3, 2), [0.0, 0.0])  # nothing good yet: zeros
    np.testing.assert_array_equal(fallback_input(rec, 1, 2), [2.0, 20.0])
    np.testing.assert_array_equal(fallback_input(rec, 2, 2), [3.0, 30.0])
    np.testing.assert_array_equal(fallback_input(rec, 9, 2), [3.0, 30.0])  # held past the horizon
    out = fallback_input(rec, 1, 2)
    out[:] = -1.0
    np.testing.assert_array_equal(rec.predicted_inputs[1], [2.0, 20.0])  # a copy, not a view


def _plant2():
    return System("two", [("p_m", "m"), ("q_m", "m")], [("u_n", "N")], lambda x, u, p: [x[1], u[0]])


def test_measurement_holds_the_last_valid_value_on_nan_and_missing():
    sched = FaultSchedule(nan_steps=((1, 0),), missing_steps=(2,))
    m = Measurement(_plant2(), faults=sched)
    y, _, faulty = m(0, np.array([1.0, 2.0]))
    np.testing.assert_array_equal(y, [1.0, 2.0])
    assert not faulty
    y, ev, faulty = m(1, np.array([3.0, 4.0]))  # state 0 is NaN: its last valid value 1 is held
    np.testing.assert_array_equal(y, [1.0, 4.0])
    assert faulty and ev["nan"] == [0]
    y, _, faulty = m(2, np.array([5.0, 6.0]))  # missing: the whole last valid measurement
    np.testing.assert_array_equal(y, [1.0, 4.0])
    assert faulty
    y, _, faulty = m(3, np.array([7.0, 8.0]))
    np.testing.assert_array_equal(y, [7.0, 8.0])
    assert not faulty
    assert (m.counts["nan"], m.counts["missing"], m.counts["held_measurement_steps"]) == (1, 1, 2)
    assert set(m.counts) == set(FAULT_COUNTERS)


def test_measurement_with_nothing_to_hold_is_none_and_a_frozen_sensor_repeats_its_value():
    m = Measurement(_plant2(), faults=FaultSchedule(nan_steps=((0, 1),)))
    y, _, faulty = m(0, np.array([1.0, 2.0]))
    assert y is None and faulty and m.counts["held_measurement_steps"] == 0
    m = Measurement(_plant2(), faults=FaultSchedule(freeze=((1, 2, 0),)))
    seen = [m(k, np.array([float(k), 10.0 + k]))[0] for k in range(4)]
    np.testing.assert_array_equal(np.array(seen), [[0, 10], [1, 11], [1, 12], [3, 13]])
    assert m.counts["freeze"] == 2


def test_measurement_noise_is_seeded_and_only_on_the_named_state():
    x = np.array([1.0, 2.0])
    a = Measurement(_plant2(), noise_std={"p_m": 0.5}, noise_seed=4)
    b = Measurement(_plant2(), noise_std={"p_m": 0.5}, noise_seed=4)
    ya = np.array([a(k, x)[0] for k in range(200)])
    yb = np.array([b(k, x)[0] for k in range(200)])
    np.testing.assert_array_equal(ya, yb)
    np.testing.assert_array_equal(ya[:, 1], 2.0)
    assert 0.35 < ya[:, 0].std() < 0.65 and abs(ya[:, 0].mean() - 1.0) < 0.15
    rng = np.random.default_rng(4)  # the draws are those of standard_normal(n_states), step by step
    np.testing.assert_array_equal(ya, [x + np.array([0.5, 0.0]) * rng.standard_normal(2) for _ in range(200)])
    m1, m2 = a(0, x)[0], a(1, x)[0]  # a fresh array each step, never the noise buffer
    assert not np.shares_memory(m1, m2) and not np.shares_memory(m1, a._noise) and not np.array_equal(m1, m2)
    with pytest.raises(UsageError, match="unknown state 'z'"):
        Measurement(_plant2(), noise_std={"z": 0.1})
    with pytest.raises(UsageError, match=">= 0"):
        Measurement(_plant2(), noise_std={"p_m": -1.0})
    with pytest.raises(UsageError, match="state index 5"):
        Measurement(_plant2(), faults=FaultSchedule(nan_steps=((0, 5),)))


def _fake(policy=lambda k, x: [0.5], **kw):
    return FakeController(_decay(), policy, **kw).setup()


def test_all_finite_is_numpys_isfinite_all():
    vectors = [np.array([]), np.array([1.0]), np.array([0.0, -0.0, 1e308, -1e-320]), np.array([1.0, np.nan]),
               np.array([np.inf, 1.0]), np.array([1.0, -np.inf]), np.array([[1.0, 2.0], [3.0, np.nan]]),
               np.array([1, 2], dtype=int), np.array([1.0, np.nan], dtype=np.float32)]
    assert [all_finite(v) for v in vectors] == [bool(np.isfinite(v).all()) for v in vectors]
    assert [all_finite(v) for v in vectors] == [True, True, True, False, False, False, False, True, False]


def test_call_controller_returns_the_controllers_input_and_record():
    ctrl = _fake(lambda k, x: [0.25])
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 3.0, None, None, counts, 1, 1)
    np.testing.assert_array_equal(u, [0.25])
    assert rec.success and not timed_out and ctrl.calls[0][0] == 3
    assert all(v == 0 for v in counts.values())


def test_call_controller_without_measurement_does_not_call_the_controller():
    ctrl = _fake()
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, timed_out = call_controller(ctrl, None, 0.0, None, None, counts, 1, 1)
    assert u is None and not rec.success and rec.status == "no valid measurement" and not timed_out
    assert counts["no_measurement_steps"] == 1 and ctrl.calls == []
    assert rec.predicted_inputs.shape == (0, 1)


def test_call_controller_turns_exceptions_and_injected_failures_into_failed_records():
    ctrl = _fake(raise_steps={0})
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    u, rec, _ = call_controller(ctrl, np.array([0.0]), 0.0, None, None, counts, 1, 1)
    assert u is None and not rec.success and "RuntimeError: solver crashed at step 0" in rec.status
    assert counts["exception_steps"] == 1
    ev = FaultSchedule(fail_steps=(1,)).at(1)
    u, rec, _ = call_controller(ctrl, np.array([0.0]), 1.0, ev, None, counts, 1, 1)
    assert u is None and rec.status.startswith("exception: InjectedFault")
    assert counts["exception_steps"] == 1 and len(ctrl.calls) == 1  # injected: not counted, not called


def test_call_controller_marks_injected_and_budget_timeouts():
    ctrl = _fake(sleep_s=0.01)
    counts = dict.fromkeys(FAULT_COUNTERS, 0)
    ev = dict(_no_ev(), timeout=True)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 0.0, ev, None, counts, 1, 1)
    assert timed_out and rec.status.startswith("timeout (injected)") and rec.info["timeout"]
    assert counts["timeout_budget"] == 0 and u is not None
    assert not accept_step(rec, u, timed_out, 1)
    u, rec, timed_out = call_controller(ctrl, np.array([0.0]), 1.0, None, 1e-3, counts, 1, 1)
    assert timed_out and rec.status.startswith("timeout (") and counts["timeout_budget"] == 1


def test_simulate_closed_loop_is_the_plant_driven_by_the_controllers_inputs():
    dt, x0 = 0.5, 2.0
    gain, target = 0.5, 1.0
    ctrl = _fake(lambda k, x: [target - gain * x[0]], dt=dt)
    t = np.arange(0.0, 4.0 + dt / 2, dt)
    trace = simulate_closed_loop(ctrl, _decay(), t, [x0], substeps=10, progress=False)
    # independent: x' = e^{-T} x + (1 - e^{-T}) u with u_k = 1 - 0.5 x_k
    e = math.exp(-dt)
    xs, us = [x0], []
    for _ in range(t.size - 1):
        us.append(target - gain * xs[-1])
        xs.append(e * xs[-1] + (1 - e) * us[-1])
    tr = trace.trajectory
    np.testing.assert_allclose(tr.states[:, 0], xs, atol=1e-6)  # RK4 accuracy
    np.testing.assert_allclose(tr.inputs[:-1, 0], us, atol=1e-6)
    assert tr.inputs[-1, 0] == tr.inputs[-2, 0]
    np.testing.assert_allclose([x[0] for _, x in ctrl.calls], xs[:-1], atol=1e-6)  # it saw the states
    assert len(trace.records) == t.size - 1 and not any(r.fallback for r in trace.records)
    assert tr.metadata["controller"] == "fake" and tr.metadata["dt_s"] == dt


def test_simulate_closed_loop_falls_back_to_the_shifted_prediction_and_counts():
    ctrl = _fake(lambda k, x: [float(k)], fail_steps={2, 3, 4}, raise_steps={6})
    sched = FaultSchedule(fail_steps=(8,))
    t = np.arange(10.0)
    trace = simulate_closed_loop(ctrl, _decay(), t, [0.0], substeps=20, progress=False, faults=sched)
    applied = trace.trajectory.inputs[:-1, 0]
    # steps 2-4 fail after the good step 1 (prediction 1, 1.1, 1.2): 1.1, 1.2, then 1.2 held;
    # step 6 raises after step 5: 5.1; step 8 is an injected failure after step 7: 7.1
    np.testing.assert_allclose(applied, [0, 1, 1.1, 1.2, 1.2, 5, 5.1, 7, 7.1])
    assert [r.fallback for r in trace.records] == [False, False, True, True, True, False, True, False, True]
    c = trace.fault_counts
    assert (c["exception_steps"], c["fail"], c["fallback_on_fault_steps"]) == (1, 1, 1)
    assert 8 not in [k for k, _ in ctrl.calls]  # the injected failure never reaches the controller
    np.testing.assert_allclose(trace.trajectory.states[:, 0], _exact_decay(0.0, applied, 1.0), atol=1e-5)


def test_simulate_closed_loop_rejects_a_wrong_x0():
    with pytest.raises(UsageError, match=r"x0 must have shape \(1,\)"):
        simulate_closed_loop(_fake(), _decay(), np.arange(3.0), [0.0, 1.0], progress=False)


class _VaryingFake(FakeController):
    """FakeController with iterations and solve times that change from step to step."""

    def _solve(self, x, t_s):
        u, rec = super()._solve(x, t_s)
        k = round(t_s / self.dt)
        rec.iterations, rec.solve_time_s = (7 * k) % 5, 1e-4 * (1 + (k * 37) % 11)
        return u, rec


def _step_metrics_by_record(records) -> dict:
    """The per-record computation that the step log replaced (the loop's metrics before it)."""
    times_ms = np.array([r.solve_time_s for r in records]) * 1e3
    iters = np.array([r.iterations for r in records])
    return {"steps": len(records), "fallback_steps": int(sum(r.fallback for r in records)),
            "failed_steps": int(sum(not r.success for r in records)),
            "step_time_ms": {"median": float(np.median(times_ms)), "p95": float(np.percentile(times_ms, 95)),
                             "max": float(times_ms.max())},
            "iterations": {"median": float(np.median(iters)), "max": int(iters.max())}}


def test_step_log_and_its_metrics_equal_the_per_record_computation(tmp_path):
    # step 0: no measurement (fallback without a call); 3, 4 fail; 6 raises; 9 injected failure;
    # 11 injected timeout; 13, 14 NaN measurements held (a good step); 17 fails after all that
    sched = FaultSchedule(missing_steps=(0,), fail_steps=(9,), timeout_steps=(11,), nan_steps=((13, 0), (14, 0)))
    t = np.arange(20.0)
    runs = {}
    for keep in (True, False):
        ctrl = _VaryingFake(_decay(), lambda k, x: [0.1 * k], fail_steps={3, 4, 17}, raise_steps={6}).setup()
        runs[keep] = simulate_closed_loop(ctrl, _decay(), t, [0.0], progress=False, faults=sched, keep_records=keep)
    trace = runs[True]
    log, recs = trace.log, trace.records
    assert log.n == len(recs) == t.size - 1 and recs is log.kept
    for name in ("t_s", "success", "iterations", "solve_time_s", "fallback"):
        np.testing.assert_array_equal(log.view(name), [getattr(r, name) for r in recs], err_msg=name)
    assert [log.status(k) for k in range(log.n)] == [r.status for r in recs]
    assert len(log.statuses) == len(set(r.status for r in recs)) < log.n  # a table of distinct strings
    np.testing.assert_array_equal(log.view("timeout"), [r.info.get("timeout", False) for r in recs])
    assert np.flatnonzero(log.view("fallback")).tolist() == [0, 3, 4, 6, 9, 11, 17]
    assert log.status(11).startswith("timeout (injected)") and log.status(0) == "no valid measurement"
    # the metrics from the arrays are the per-record ones, from a log or from the list
    by_record = _step_metrics_by_record(recs)
    for steps in (log, recs):
        m = tracking_metrics(trace.trajectory, steps, _decay(), Reference(t[[0, -1]], {"x": np.ones(2)}), 1.0)
        assert {k: m[k] for k in by_record} == by_record
    # without the records: the same log (solve times of the steps that never returned are wall times)
    lean = runs[False].log
    assert lean.kept is None and lean.statuses == log.statuses
    for name in ("t_s", "success", "status_code", "iterations", "fallback", "timeout"):
        np.testing.assert_array_equal(lean.view(name), log.view(name), err_msg=name)
    returned = [not r.status.startswith(("exception", "no valid")) for r in recs]
    np.testing.assert_array_equal(lean.view("solve_time_s")[returned], log.view("solve_time_s")[returned])
    np.testing.assert_array_equal(runs[False].trajectory.states, trace.trajectory.states)
    assert [r.status for r in lean.records] == [r.status for r in recs]
    rebuilt = StepLog.from_records(recs)  # what a result without a log is read from
    for name in ("t_s", "success", "status_code", "iterations", "solve_time_s", "fallback", "timeout"):
        np.testing.assert_array_equal(rebuilt.view(name), log.view(name), err_msg=name)
    # closed_loop.csv from the log is the one written from the records
    with_log = ClosedLoopResult("fake", trace.trajectory, recs, {}, log).to_csv(tmp_path / "a.csv").read_text()
    from_recs = ClosedLoopResult("fake", trace.trajectory, recs, {}).to_csv(tmp_path / "b.csv").read_text()
    assert with_log == from_recs
    rows = [line.split(",") for line in with_log.splitlines()[1:]]
    assert [r[-2] for r in rows] == [r.status for r in recs] + ["final"]
    assert [r[-1] for r in rows] == [str(int(r.fallback)) for r in recs] + [""]
    assert [r[-3] for r in rows[:-1]] == [f"{r.solve_time_s:.6g}" for r in recs]


class _SparseStepPlant:
    """A plant whose stepper's result is structurally sparse (row 1 is a structural zero)."""

    n_states, n_inputs = 2, 1

    def casadi_stepper(self, dt_s, substeps):
        import casadi as ca

        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        out = ca.SX(2, 1)
        out[0] = x[0] + dt_s * u[0]
        return ca.Function("F", [x, u], [out])


def test_plant_stepper_is_step_plant_to_the_bit():
    rng = np.random.default_rng(0)
    ev = make_model("general")
    x0 = ev.default_x0()
    for plant, substeps, xs, us in ((_decay(), 10, rng.normal(size=(20, 1)), rng.normal(size=(20, 1))),
                                    (ev, 10, x0 + rng.uniform(0, 5, (20, ev.n_states)),
                                     rng.uniform(0, 3000, (20, ev.n_inputs))),
                                    (_SparseStepPlant(), 1, rng.normal(size=(20, 2)), rng.normal(size=(20, 1)))):
        stepper = PlantStepper(plant, substeps)
        out = np.empty(plant.n_states)
        for dt in (1.0, 0.5, 1.0):
            for x, u in zip(xs, us):
                stepper(x, u, dt, out)
                np.testing.assert_array_equal(out, step_plant(plant, x, u, dt, substeps))
        assert set(stepper._calls) == {1.0, 0.5}
        assert all((c is None) == isinstance(plant, _SparseStepPlant) for c in stepper._calls.values())


def test_loop_time_grid_never_runs_past_the_end():
    np.testing.assert_allclose(loop_time_grid(0.0, 10.0, None, 1.0), np.arange(11.0))
    np.testing.assert_allclose(loop_time_grid(0.0, 10.0, 4.5, 1.0), np.arange(5.0))
    np.testing.assert_allclose(loop_time_grid(2.0, 5.05, None, 0.5), 2.0 + 0.5 * np.arange(7))
    assert loop_time_grid(0.0, 0.3, None, 0.1).size == 4  # 0.3 / 0.1 = 2.9999999999999996 is 3 steps
    with pytest.raises(UsageError, match="runs past the end"):
        loop_time_grid(0.0, 10.0, 11.0, 1.0)
    with pytest.raises(UsageError, match="dt_s must be > 0"):
        loop_time_grid(0.0, 10.0, None, 0.0)


def _metrics_plant():
    return System("lin2", [("x_m", "m"), ("y_m", "m")], [("u_n", "N")], lambda x, u, p: [x[1], u[0]],
                  state_bounds={"x_m": (None, 3.0)})


def test_tracking_metrics_rmse_violations_and_step_counts_by_hand():
    plant = _metrics_plant()
    tr = Trajectory("lin2", plant.state_names, plant.input_names, np.arange(4.0),
                    np.array([[5.0, 0.0], [1.0, 0.0], [2.0, 0.0], [4.0, 0.0]]), np.zeros((4, 1)),
                    {"controller": "fake"})
    recs = [StepRecord(0.0, True, "ok", 1, 1e-3, np.zeros((2, 2)), np.zeros((1, 1))),
            StepRecord(1.0, False, "bad", 5, 2e-3, np.zeros((2, 2)), np.zeros((1, 1)), fallback=True),
            StepRecord(2.0, True, "ok", 3, 4e-3, np.zeros((2, 2)), np.zeros((1, 1)))]
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0])})  # a stem of x_m
    m = tracking_metrics(tr, recs, plant, ref, 0.5)
    # errors after t_0: 1-1, 2-1, 4-1 -> RMSE sqrt(10/3); x_m > 3 at t = 0 (by 2) and t = 3 (by 1)
    assert m["tracking_rmse"] == {"x_m": pytest.approx(math.sqrt(10.0 / 3.0))}
    assert m["constraint_violations"] == 2 and m["max_violation"] == {"x_m": pytest.approx(2.0)}
    assert (m["steps"], m["fallback_steps"], m["failed_steps"]) == (3, 1, 1)
    assert m["step_time_ms"]["median"] == pytest.approx(2.0) and m["step_time_ms"]["max"] == pytest.approx(4.0)
    assert m["iterations"] == {"median": 3.0, "max": 5}
    assert m["controller"] == "fake" and m["final_state"] == {"x_m": 4.0, "y_m": 0.0}
    ramp = Reference(np.array([0.0, 3.0]), {"x_m": np.array([0.0, 3.0])})  # ref 1, 2, 3 after t_0
    assert tracking_metrics(tr, recs, plant, ramp, 0.0)["tracking_rmse"]["x_m"] == pytest.approx(math.sqrt(1 / 3))
    m2 = tracking_metrics(tr, recs, plant, ref, 0.0, limits={"y": (None, -1.0)})  # y = 0 > -1 always
    assert m2["constraint_violations"] == 4 and m2["max_violation"]["y_m"] == pytest.approx(1.0)


def test_tracking_metrics_of_a_closed_loop_run_match_the_exact_solution():
    dt = 0.5
    ctrl = _fake(lambda k, x: [1.0], dt=dt)  # constant input: x(t) = 1 - e^{-t} from 0
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    trace = simulate_closed_loop(ctrl, _decay(), t, [0.0], progress=False)
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0])})
    m = tracking_metrics(trace.trajectory, trace.records, _decay(), ref, trace.wall_s)
    expected = math.sqrt(np.mean(np.exp(-2.0 * t[1:])))  # error e^{-t} at the samples after 0
    assert m["tracking_rmse"]["x"] == pytest.approx(expected, rel=1e-6)


# ================================================================================================
# signals
# ================================================================================================
def test_signal_time_grid_lengths():
    t, v = signal_time_grid("prbs", None, 10.0, 1.0)
    assert v is None and t.size == 11 and t[-1] == 10.0
    t, _ = signal_time_grid("steps", None, 3.0, 0.25)
    assert t.size == 13 and t[-1] == pytest.approx(3.0)
    with pytest.raises(UsageError, match="at least two steps of dt_s"):
        signal_time_grid("prbs", None, 1.0, 1.0)
    with pytest.raises(UsageError, match="needs cycle"):
        signal_time_grid("cycle", None, 10.0, 1.0)


def test_signal_time_grid_follows_a_cycle():
    class Cycle:
        time_s = np.array([0.0, 2.0, 4.0])
        speed_mps = np.array([0.0, 2.0, 0.0])

    t, v = signal_time_grid("cycle", Cycle(), 999.0, 1.0)  # the duration is the cycle's
    np.testing.assert_allclose(t, [0, 1, 2, 3, 4])
    np.testing.assert_allclose(v, [0, 1, 2, 1, 0])


def test_vehicle_x0_is_given_or_drawn_at_rest_inside_its_ranges():
    model = make_model("thermal")
    lay = model.states
    np.testing.assert_array_equal(_vehicle_x0(model, None, [1, 2, 3, 4]), [1.0, 2.0, 3.0, 4.0])
    a = _vehicle_x0(model, np.random.default_rng(5), None)
    b = _vehicle_x0(model, np.random.default_rng(5), None)
    np.testing.assert_array_equal(a, b)
    assert a[lay.s_m] == 0.0 and a[lay.v_mps] == 0.0
    assert 60.0 <= a[lay.soc_pct] <= 95.0 and 18.0 <= a[lay.temp_c] <= 32.0


def test_vehicle_policy_splits_the_signal_and_its_supervisor_keeps_the_guards():
    model = make_model("thermal")
    lay = model.states
    t = np.arange(5.0)
    base = np.array([0.5, -0.5, 2.0, 0.5, -3.0])
    cool = np.array([100.0, 200.0, 300.0, 400.0, 450.0])
    pol = _VehiclePolicy(model, t, 1.0, None, base, cool, SpeedFollowingDriver(),
                         InputBounds(f_max_n=1000.0, p_cool_max_w=500.0), (3.0, 42.0), 35.0, (13.0, 37.0))

    def x(v=10.0, soc=80.0, temp=25.0):
        s = np.zeros(model.n_states)
        s[lay.v_mps], s[lay.soc_pct], s[lay.temp_c] = v, soc, temp
        return s

    np.testing.assert_allclose(pol(0.0, x()), [500, 0, 100])            # F = 0.5 f_max: traction
    np.testing.assert_allclose(pol(1.0, x()), [0, 500, 200])            # braking
    np.testing.assert_allclose(pol(1.0, x(v=1.0)), [500, 0, 200])       # no braking below 3 m/s
    np.testing.assert_allclose(pol(2.0, x()), [1000, 0, 300])           # clipped to f_max
    np.testing.assert_allclose(pol(2.0, x(v=45.0)), [0, 1000, 300])     # no traction above 42 m/s
    np.testing.assert_allclose(pol(3.0, x(soc=30.0)), [0, 0, 400])      # low SOC: no traction
    np.testing.assert_allclose(pol(3.0, x(temp=38.0)), [500, 0, 500])   # hot: full cooling
    np.testing.assert_allclose(pol(3.0, x(temp=12.0)), [500, 0, 0])     # cold: no cooling
    thermo = _VehiclePolicy(model, t, 1.0, None, base, cool, SpeedFollowingDriver(),
                            InputBounds(f_max_n=1000.0, p_cool_max_w=500.0), (3.0, 42.0), 35.0, (13.0, 37.0),
                            np.array([np.nan, 25.0, 25.0, 25.0, 25.0]))
    assert thermo(0.0, x(temp=30.0))[2] == 100.0                        # no thermostat: the signal
    assert thermo(1.0, x(temp=24.0))[2] == 0.0                          # below the set point: off
    assert thermo(1.0, x(temp=26.5))[2] == pytest.approx(250.0)         # half the 3 °C band: half power
    assert thermo(1.0, x(temp=29.0))[2] == 500.0                        # above the band: saturated
    np.testing.assert_allclose(pol(2.4, x()), pol(2.0, x()))            # sample k = round(t / dt)
    np.testing.assert_allclose(pol(99.0, x()), [0, 1000, 450])          # past the end: the last sample


def _excitable(**kw):
    return System("decay2", [("x", "")], [("u", ""), ("w", "")], lambda x, u, p: [-x[0] + u[0] + 0.5 * u[1]],
                  input_bounds={"u": (-2.0, 4.0), "w": (0.0, 1.0)}, state_bounds={"x": (-10.0, 10.0)}, **kw)


def _runs(col):
    """Lengths of the constant runs of ``col``."""
    edges = np.flatnonzero(np.diff(col) != 0) + 1
    return np.diff(np.concatenate([[0], edges, [col.size]]))


def test_excite_inputs_prbs_two_levels_inside_the_bounds_held_over_each_dwell():
    dt = 0.5
    tr = excite_inputs(_excitable(), "prbs", duration_s=30.0, dt_s=dt, seed=3, amplitude=0.5, min_dwell=3,
                       substeps=10)
    assert tr.time_s.size == 61
    u = tr.inputs[:-1]
    # centre ± amplitude · half range: u in 1 ± 1.5, w in 0.5 ± 0.25
    assert set(np.round(u[:, 0], 12)) == {-0.5, 2.5}
    assert set(np.round(u[:, 1], 12)) == {0.25, 0.75}
    for j in range(2):
        changes = np.flatnonzero(np.diff(u[:, j]) != 0) + 1
        assert changes.size and np.all(changes % 3 == 0)  # a bit lasts 3 samples
    assert -5.0 <= tr.states[0, 0] <= 5.0  # x0 from the middle half of the state bounds
    np.testing.assert_allclose(tr.states[:, 0], _exact_decay(tr.states[0, 0], u[:, 0] + 0.5 * u[:, 1], dt),
                               atol=1e-6)  # the plant sees the inputs held over each interval
    assert tr.metadata["excitation"]["kind"] == "prbs"


def test_excite_inputs_steps_and_am_prbs_keep_the_dwell_and_the_range():
    sysm = _excitable(fit_hints=FitHints(excitation_bounds={"u": (0.0, 2.0)}))
    tr = excite_inputs(sysm, "steps", duration_s=200.0, dt_s=1.0, seed=1, amplitude=1.0, min_dwell=4, x0=[0.3])
    assert tr.states[0, 0] == 0.3
    u = tr.inputs[:-1]
    assert u[:, 0].min() >= 0.0 and u[:, 0].max() <= 2.0  # the excitation range, not the input bounds
    runs = _runs(u[:, 0])
    assert runs.size > 3 and np.all(runs[:-1] >= 4)  # every dwell but the cut last one lasts >= 4 samples
    tr = excite_inputs(sysm, "am-prbs", duration_s=40.0, dt_s=1.0, seed=2, amplitude=0.5, min_dwell=2)
    u = tr.inputs[:-1]
    assert u[:, 0].min() >= 0.5 - 1e-12 and u[:, 0].max() <= 1.5 + 1e-12
    assert u[:, 1].min() >= 0.25 - 1e-12 and u[:, 1].max() <= 0.75 + 1e-12
    for j in range(2):
        assert np.all((np.flatnonzero(np.diff(u[:, j]) != 0) + 1) % 2 == 0)


def test_excite_inputs_refuses_unbounded_inputs_vehicle_signals_and_leaving_the_bounds():
    free = System("free", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]])
    with pytest.raises(UsageError, match=r"input\(s\) \['u'\].*no finite bounds"):
        excite_inputs(free, "prbs", duration_s=10.0)
    with pytest.raises(UsageError, match="'driving' is not an open-loop signal"):
        excite_inputs(_excitable(), "driving", duration_s=10.0)
    tight = System("tight", [("x", "")], [("u", "")], lambda x, u, p: [u[0]],
                   input_bounds={"u": (1.0, 3.0)}, state_bounds={"x": (-1.0, 1.0)})
    with pytest.raises(UsageError, match="x = .* leaves its bounds"):
        excite_inputs(tight, "prbs", duration_s=20.0, x0=[0.0])


# ================================================================================================
# QP-MPC: layout, discretisation, assembly
# ================================================================================================
@pytest.mark.parametrize("nx, nu, h, n_soft, window", [(2, 1, 3, 2, True), (3, 2, 4, 0, False),
                                                         (1, 1, 2, 1, False), (4, 3, 5, 3, True)])
def test_qp_layout_is_a_bijection_onto_the_decision_vector(nx, nu, h, n_soft, window):
    lay = QPLayout(nx, nu, h, n_soft, window)
    idx = ([lay.x(k, j) for k in range(h + 1) for j in range(nx)]
           + [lay.u(k, j) for k in range(h) for j in range(nu)]
           + [lay.i_sig_w + i for i in range(lay.n_w)]
           + [lay.sig(n, k) for n in range(n_soft) for k in range(1, h + 1)])
    assert lay.n == nx * (h + 1) + nu * h + (2 if window else 0) + n_soft * h
    assert sorted(idx) == list(range(lay.n))


def test_qp_layout_positions_by_hand():
    lay = QPLayout(2, 1, 3, 2, True)
    assert (lay.x(0, 0), lay.x(3, 1), lay.u(0, 0), lay.u(2, 0)) == (0, 7, 8, 10)
    assert (lay.i_sig_w, lay.i_sig_s, lay.sig(0, 1), lay.sig(1, 3), lay.n) == (11, 13, 13, 18, 19)


def _affine(a=-0.7, b=2.0, c=0.3, **kw):
    return System("aff", [("x_m", "m")], [("u_n", "N")], lambda x, u, p: [p["a"] * x[0] + p["b"] * u[0] + p["c"]],
                  params={"a": a, "b": b, "c": c}, **kw)


def test_discrete_affine_of_a_scalar_system_is_the_closed_form():
    a, b, c, dt = -0.7, 2.0, 0.3, 0.5
    e = math.exp(a * dt)
    for x_op, u_op in (([0.0], [0.0]), ([3.0], [-1.0])):  # linear: any operating point
        ad, bd, cd = discrete_affine(_affine(a, b, c), np.array(x_op), np.array(u_op), dt)
        np.testing.assert_allclose(ad, [[e]], rtol=1e-12)
        np.testing.assert_allclose(bd, [[(e - 1) / a * b]], rtol=1e-12)
        np.testing.assert_allclose(cd, [(e - 1) / a * c], rtol=1e-12)


def test_zoh_discretise_double_integrator_and_pure_integrator():
    dt = 0.4
    ad, bd, cd = zoh_discretise([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [0.0, -9.81], dt)
    np.testing.assert_allclose(ad, [[1, dt], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(bd, [[dt ** 2 / 2], [dt]], atol=1e-14)
    np.testing.assert_allclose(cd, [-9.81 * dt ** 2 / 2, -9.81 * dt], atol=1e-12)
    ad, bd, cd = zoh_discretise([[0.0]], [[3.0]], [1.5], dt)  # a = 0: B = b T, c = c T
    np.testing.assert_allclose([ad[0, 0], bd[0, 0], cd[0]], [1.0, 3.0 * dt, 1.5 * dt], atol=1e-14)


class _NoSolverOSQP(OSQPMPC):
    """The OSQP controller's whole formulation, with the solver setup replaced by a record of its data."""

    def _setup_solver(self, amat, q, lo, up, *stage_matrices):
        self.setup_data = (amat, q, lo, up)


def _qp(rate_weights=None, **system_kw):
    kw = {"input_bounds": {"u_n": (-1.0, 1.0)}, "state_bounds": {"x_m": (-5.0, 5.0)},
          "scales": {"x_m": 2.0, "u_n": 0.5}, "x0": [0.8]}
    kw.update(system_kw)
    cost = TrackingCost(Reference.constant({"x": 1.0}, 10.0), rate_weights=rate_weights)
    return _NoSolverOSQP(_affine(**kw), cost, MPCSettings(horizon_steps=3, dt_s=0.5)).setup()


def test_qp_objective_weights_scaled_states_inputs_and_slacks():
    ctrl = _qp()
    sx, su, r = 2.0, 0.5, TrackingCost.DEFAULT_INPUT_WEIGHT
    lay = ctrl.lay
    assert lay.n == 10 and ctrl.P_is_diagonal  # x0..x3, u0..u2, one soft state's 3 slacks
    np.testing.assert_allclose(ctrl.P.diagonal(), [0, 8, 8, 8] + [2 * r * su ** 2] * 3 + [0, 0, 0])
    np.testing.assert_allclose(ctrl.q0, [0] * 7 + [1e4 * sx] * 3)  # ρ per metre, on σ̃ = σ / 2
    _, q, _, _ = ctrl.setup_data
    # ½ z'Pz + q'z is smallest at x̃ = -q / P, i.e. x = 2 x̃ = the reference 1
    np.testing.assert_allclose(-q[1:4] / ctrl.P.diagonal()[1:4] * sx, [1.0, 1.0, 1.0])
    # the per-step index arrays
    np.testing.assert_array_equal(ctrl._q_ix, [[1], [2], [3]])
    np.testing.assert_allclose(ctrl._q_coef, [-2 * 1.0 * sx])
    # the input is weighted but has no reference (regulated to 0): no per-step linear term
    assert ctrl._r_ix.shape == (3, 0) and ctrl._r_coef.size == 0
    assert ctrl._rd.size == 0 and ctrl._hd.size == 0


def test_qp_rate_weight_gives_the_difference_hessian_and_linear_term():
    ctrl = _qp(rate_weights={"u": 2.0})
    su, r, rd = 0.5, TrackingCost.DEFAULT_INPUT_WEIGHT, 2.0
    assert not ctrl.P_is_diagonal
    diff = np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])  # Σ (u_k - u_{k-1})², u_-1 given
    np.testing.assert_allclose(ctrl.P.toarray()[4:7, 4:7], 2 * r * su ** 2 * np.eye(3) + 2 * rd * su ** 2 * diff)
    ctrl._u_prev = np.array([0.4])
    _, _, q, _, _ = ctrl._step_data(np.array([0.8]), 0.0)
    np.testing.assert_allclose(q[4:7], [-2 * rd * su * 0.4, 0.0, 0.0])  # d/dũ0 of Rd su² (ũ0 - 0.4/su)²


def test_qp_constraints_hold_exactly_for_the_models_own_rollout():
    ctrl = _qp()
    amat, _, lo, up = ctrl.setup_data
    a, b, c, dt, sx, su = -0.7, 2.0, 0.3, 0.5, 2.0, 0.5
    e = math.exp(a * dt)
    x, us = [0.8], [0.3, -0.6, 1.0]
    for u in us:
        x.append(e * x[-1] + (e - 1) / a * (b * u + c))
    z = np.concatenate([np.array(x) / sx, np.array(us) / su, np.zeros(3)])
    az = amat @ z
    assert ctrl.m == amat.shape[0] == 16
    np.testing.assert_allclose(az[:1], lo[:1])                     # x_0 = measured
    np.testing.assert_allclose(az[1:4], lo[1:4], atol=1e-12)       # dynamics rows: equalities
    np.testing.assert_allclose(up[:4], lo[:4])
    z_bad = z.copy()
    z_bad[5] += 0.1
    assert not np.allclose((amat @ z_bad)[1:4], lo[1:4])
    np.testing.assert_allclose(az[4:7], np.array(us) / su)         # input box rows
    np.testing.assert_allclose([lo[4:7], up[4:7]], [[-2.0] * 3, [2.0] * 3])
    np.testing.assert_allclose(az[7:13], np.tile(np.array(x[1:]) / sx, 2))  # soft rows with σ = 0
    # |x| <= 5 is out of reach: |x_k| <= e^k 0.8 + (1 - e^k)(b + c) / |a| < 3.3 for inputs within ±1,
    # so the soft rows are given infinite bounds (inactive at every feasible point)
    assert np.all(np.isinf(lo[7:13])) and np.all(np.isinf(up[7:13]))
    np.testing.assert_allclose(lo[13:16], 0.0)
    np.testing.assert_allclose(az[13:16], 0.0)


def test_qp_hard_bounds_are_the_plants_enforced_bounds():
    ctrl = _qp(enforced_bounds={"x_m": (0.0, None)})
    _, _, lo, up = ctrl.setup_data
    assert ctrl.structure.hard_states == (0,) and ctrl._hard_static
    np.testing.assert_allclose(lo[ctrl.r_xbox:ctrl.r_ubox], [0.0] * 3)
    assert np.all(np.isinf(up[ctrl.r_xbox:ctrl.r_ubox]))
    assert ctrl.r_ubox - ctrl.r_xbox == 3 and ctrl.m == 19


# ================================================================================================
# tracking cost and reference
# ================================================================================================
def _tracked():
    return System("trk", [("x_m", "m"), ("v_mps", "m/s")], [("f_n", "N"), ("g_n", "N")],
                  lambda x, u, p: [x[1], u[0] + u[1] - 0.1 * x[1]],
                  state_bounds={"x_m": (-3.0, 3.0)}, input_bounds={"f_n": (-2.0, 2.0)},
                  enforced_bounds={"v_mps": (0.0, None)}, scales={"x_m": 2.0})


def test_tracking_cost_bind_default_weights_and_bounds():
    cost = TrackingCost(Reference.constant({"x": 1.0}, 5.0))  # a stem of x_m
    cs = cost.bind(_tracked(), MPCSettings(horizon_steps=4, dt_s=0.5))
    assert cost.referenced == ("x_m",)
    np.testing.assert_array_equal(cs.state_weight, [1.0, 0.0])
    np.testing.assert_array_equal(cs.input_weight, [TrackingCost.DEFAULT_INPUT_WEIGHT] * 2)
    np.testing.assert_array_equal(cs.rate_weight, [0.0, 0.0])
    assert cs.soft_states == (0,) and cs.hard_states == (1,) and cs.window_state is None
    np.testing.assert_array_equal(cs.hard_lower, [-np.inf, 0.0])
    np.testing.assert_array_equal([cs.input_lower, cs.input_upper], [[-2.0, -np.inf], [2.0, np.inf]])
    np.testing.assert_array_equal(cs.qp_x_scale, [2.0, 1.0])
    assert cs.linear_mask.shape == (4, 2) and not cs.linear_mask.any() and not cs.qp_x_offset.any()


def test_tracking_cost_bind_weights_rates_and_limits_by_stem():
    cost = TrackingCost(Reference.constant({"x_m": 1.0}, 5.0), weights={"v": 0.5, "f": 2.0},
                        rate_weights={"g_n": 3.0}, limits={"v": (None, 10.0)}, slack_weight=50.0)
    cs = cost.bind(_tracked(), MPCSettings(horizon_steps=3))
    np.testing.assert_array_equal(cs.state_weight, [1.0, 0.5])
    np.testing.assert_array_equal(cs.input_weight, [2.0, TrackingCost.DEFAULT_INPUT_WEIGHT])
    np.testing.assert_array_equal(cs.rate_weight, [0.0, 3.0])
    assert cs.soft_states == (0, 1)
    np.testing.assert_array_equal(cs.soft_weight, [50.0, 50.0])
    d = cost.data(0.0, np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(d.soft_lower, [[-3.0, -np.inf]] * 3)
    np.testing.assert_array_equal(d.soft_upper, [[3.0, 10.0]] * 3)


def test_tracking_cost_data_samples_the_reference_on_the_stages():
    ref = Reference(np.array([0.0, 10.0]), {"x": np.array([0.0, 5.0]), "f": np.array([1.0, 1.5])})
    cost = TrackingCost(ref)
    cost.bind(_tracked(), MPCSettings(horizon_steps=3, dt_s=2.0))
    d = cost.data(1.0, np.array([0.2, 0.3]), np.array([5.0, -1.0]))
    np.testing.assert_allclose(d.state_ref[:, 0], [1.5, 2.5, 3.5])   # x at t = 3, 5, 7: t / 2
    np.testing.assert_allclose(d.state_ref[:, 1], 0.0)               # unreferenced: regulated to 0
    np.testing.assert_allclose(d.input_ref[:, 0], [1.05, 1.15, 1.25])  # f at t = 1, 3, 5 (intervals 0..2)
    np.testing.assert_allclose(d.guess_states[0], [0.2, 0.3])
    np.testing.assert_allclose(d.guess_inputs, [[2.0, -1.0]] * 3)    # u_prev clipped to the bounds
    assert d.window_stage == 3


def test_tracking_cost_names_the_states_when_a_name_is_unknown():
    with pytest.raises(ParameterError, match="states: x_m, v_mps; inputs: f_n, g_n"):
        TrackingCost(Reference.constant({"speed": 1.0}, 5.0)).bind(_tracked(), MPCSettings())
    with pytest.raises(ParameterError, match="'z' is neither a state nor an input"):
        TrackingCost(Reference.constant({"x": 1.0}, 5.0), weights={"z": 1.0}).bind(_tracked(), MPCSettings())
    with pytest.raises(ParameterError, match="names no state"):
        TrackingCost(Reference.constant({"f": 1.0}, 5.0)).bind(_tracked(), MPCSettings())
    with pytest.raises(ParameterError, match="rate weights apply to inputs"):
        TrackingCost(Reference.constant({"x": 1.0}, 5.0), rate_weights={"v": 1.0}).bind(_tracked(), MPCSettings())
    with pytest.raises(ParameterError, match="limits apply to states"):
        TrackingCost(Reference.constant({"x": 1.0}, 5.0), limits={"f": (0, 1)}).bind(_tracked(), MPCSettings())
    with pytest.raises(ParameterError, match=">= 0"):
        TrackingCost(Reference.constant({"x": 1.0}, 5.0), weights={"x": -1.0})
    with pytest.raises(ParameterError, match="slack_weight"):
        TrackingCost(Reference.constant({"x": 1.0}, 5.0), slack_weight=0.0)


@pytest.mark.parametrize("text, match", [
    ("time,x\n0,1\n1,2\n", "needs a header with t_s"),
    ("t_s,x\n0,1\n1,abc\n", "not a number"),
    ("t_s,x\n0,1\n1,2\n1,3\n", "strictly increasing"),
    ("t_s,x\n0,1\n2,2\n1,3\n", "strictly increasing"),
    ("t_s\n0\n1\n", "at least one referenced signal"),
    ("", "needs a header with t_s"),
])
def test_reference_from_csv_errors_name_the_file_and_the_problem(tmp_path, text, match):
    path = tmp_path / "ref.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=match) as exc:
        Reference.from_csv(path)
    assert "ref.csv" in str(exc.value)


def test_reference_from_csv_reads_columns_and_holds_after_the_end(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("t_s,x_m,v_mps\n0,0,1\n2,4,1\n4,4,3\n")
    ref = Reference.from_csv(path)
    assert set(ref.values) == {"x_m", "v_mps"} and ref.t_end == 4.0
    np.testing.assert_allclose(ref.at("x_m", [1.0, 3.0, 9.0]), [2.0, 4.0, 4.0])
    np.testing.assert_allclose(ref.at("v_mps", [3.0, 100.0]), [2.0, 3.0])
    with pytest.raises(MissingFileError):
        Reference.from_csv(tmp_path / "nope.csv")
    with pytest.raises(DataError, match="finite"):
        Reference(np.array([0.0, 1.0]), {"x": np.array([0.0, np.nan])})


# -- regressions found while writing these tests --------------------------------------------------------
class _DiscreteAffine:
    """x[k+1] = 0.9 x + 0.2 u + 0.1 as a discrete BaseSystem (a learned discrete model's form)."""

    @staticmethod
    def make():
        from sindyc_ev.system import BaseSystem

        class Disc(BaseSystem):
            kind = "discrete"

            def __init__(self):
                self._init_metadata("disc", [("x_m", "m")], [("u_n", "N")], dt_s=0.5)

            def _numeric(self, x, u):
                return [0.9 * x[0] + 0.2 * u[0] + 0.1]

            def _symbolic(self, x, u):
                return [0.9 * x[0] + 0.2 * u[0] + 0.1]

        return Disc()


def test_discrete_affine_of_a_discrete_model_is_its_own_map():
    ad, bd, cd = discrete_affine(_DiscreteAffine.make(), np.array([2.0]), np.array([1.0]), 0.5)
    np.testing.assert_allclose(ad, [[0.9]])
    np.testing.assert_allclose(bd, [[0.2]])
    np.testing.assert_allclose(cd, [0.1], atol=1e-15)


def test_tracking_metrics_skip_an_input_column_given_by_its_stem():
    plant = System("lag", [("x_m", "m")], [("u_n", "N")], lambda x, u, p: [-x[0] + u[0]])
    t = np.array([0.0, 1.0, 2.0, 3.0])
    tr = Trajectory("lag", ("x_m",), ("u_n",), t, np.array([[0.0], [1.0], [1.0], [1.0]]), np.zeros((4, 1)))
    ref = Reference(np.array([0.0, 3.0]), {"x": np.array([1.0, 1.0]), "u": np.array([0.0, 0.0])})
    m = tracking_metrics(tr, [], plant, ref, 0.0)
    assert m["tracking_rmse"] == {"x_m": 0.0}
    with pytest.raises(SindycEvError, match="no signal 'y'"):
        tracking_metrics(tr, [], plant, Reference(np.array([0.0, 3.0]), {"y": np.array([1.0, 1.0])}), 0.0)


def test_loop_time_grid_rejects_a_negative_duration():
    with pytest.raises(UsageError, match="duration_s must be > 0"):
        loop_time_grid(0.0, 10.0, -1.0, 1.0)


def test_an_ambiguous_stem_is_reported_as_ambiguous():
    sys2 = System("two", [("f_m", "m"), ("v_mps", "m/s")], [("f_n", "N")], lambda x, u, p: [x[1], u[0]])
    cost = TrackingCost(Reference(np.array([0.0, 1.0]), {"f_m": np.array([0.0, 1.0])}), weights={"f": 1.0})
    with pytest.raises(ParameterError, match=r"'f' is ambiguous among \['f_m', 'f_n'\]"):
        cost.bind(sys2, MPCSettings(horizon_steps=3, dt_s=0.1))


def test_unreachable_soft_limits_are_screened_and_reachable_ones_kept():
    """The LTI QP drops a soft-limit row only when no input sequence within the input bounds
    reaches the limit at that stage (the reachable box computed here by hand)."""
    a, b, c, dt = -0.7, 2.0, 0.3, 0.5
    e = math.exp(a * dt)
    # from x0 = 0.8 with u = +1 every step: the largest x at stages 1..3
    x_max = [0.8]
    for _ in range(3):
        x_max.append(e * x_max[-1] + (e - 1) / a * (b + c))
    # an upper limit between the stage-1 and the stage-2 maximum: rows of stage 1 are out of reach,
    # stages 2 and 3 are kept; the lower limit -5 is out of reach everywhere
    limit = 0.5 * (x_max[1] + x_max[2])
    ctrl = _qp(state_bounds={"x_m": (-5.0, limit)})
    _, _, lo, up = ctrl.setup_data
    sx = 2.0
    assert np.all(np.isinf(lo[7:10]))
    assert np.isinf(up[10]) and np.allclose(up[11:13], limit / sx)


def test_screening_leaves_the_qp_solution_unchanged():
    """The EV's qp-osqp step with and without screening gives the same input (tight tolerance)."""
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.economic import EconomicCost
    from sindyc_ev.ev.experiments import make_road, plan_trip

    plant = make_model("general")
    cyc = load_cycle("ftp75").head(60)
    plan = plan_trip(plant, cyc).to_trajectory()
    road = make_road(cyc, None)
    ss = MPCSettings(tol=1e-10)
    inputs = []
    for screen in (True, False):
        ctrl = OSQPMPC(plant, EconomicCost(plan, road), ss).setup()  # linearised at the plan's mean
        if not screen:
            ctrl._reach_maps = None
        x = plan.states[10].copy()
        u, rec = ctrl.step(x, float(plan.time_s[10]))
        assert rec.success
        inputs.append(u)
        if screen:
            _, _, q, lo, up = ctrl._step_data(x, float(plan.time_s[10]))
            soc = ctrl.structure.soft_states.index(plant.states.soc_pct)
            h = ctrl.lay.h
            assert np.all(np.isinf(lo[ctrl.r_soft + soc * h:ctrl.r_soft + (soc + 1) * h]))  # SOC >= 30 % screened
    np.testing.assert_allclose(inputs[0], inputs[1], rtol=1e-6, atol=1e-3)



def test_a_referenced_input_gets_its_per_step_linear_term():
    kw = {"input_bounds": {"u_n": (-1.0, 1.0)}, "state_bounds": {"x_m": (-5.0, 5.0)},
          "scales": {"x_m": 2.0, "u_n": 0.5}, "x0": [0.8]}
    ref = Reference(np.array([0.0, 10.0]), {"x": np.array([1.0, 1.0]), "u": np.array([0.2, 0.2])})
    ctrl = _NoSolverOSQP(_affine(**kw), TrackingCost(ref), MPCSettings(horizon_steps=3, dt_s=0.5)).setup()
    np.testing.assert_array_equal(ctrl._r_ix, [[4], [5], [6]])
    r, su = TrackingCost.DEFAULT_INPUT_WEIGHT, 0.5
    _, q, _, _ = ctrl.setup_data
    # r (u - 0.2)² in ũ = u / 0.5: linear term -2 r 0.5 · 0.2 per stage
    np.testing.assert_allclose(q[4:7], -2 * r * su * 0.2)
