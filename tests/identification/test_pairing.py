"""``sindyc_ev.identification.pairing``: sample pairing, exclusions, trajectory checks, scaling and the
excitation check, by hand and without any fit."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.errors import (
    IdentificationError,
)
from sindyc_ev.identification.estimator import SINDyCEstimator
from sindyc_ev.identification.pairing import (
    INPUT_HINT,
    as_trajectories,
    check_excitation,
    check_trajectory,
    pair_samples,
    scaling,
)
from sindyc_ev.simulation import Trajectory
from sindyc_ev.system import Exclusion, FitHints
from tests._helpers import _decay, _traj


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
        "evlike",
        [("s_m", "m"), ("v_mps", "m/s"), ("soc_pct", "%")],
        [("f_n", "N")],
        lambda x, u, p: [x[1], -0.1 * x[1] + u[0], -0.01 * u[0]],
        kinematics={"s_m": "v_mps"},
        ignorable=("s_m",),
        fit_hints=FitHints(exclusion=exclusion),
    )


def test_system_exclusion_leaves_exactly_the_low_speed_pairs_out_of_the_named_equation():
    sysm = _ev_like_system(Exclusion("v_mps", 2.0, ("v_mps",)))
    learned, library, excl, rows = SINDyCEstimator()._physics(sysm)
    assert learned == ("v_mps", "soc_pct") and library == ("v_mps", "soc_pct")  # s_m known and ignorable
    assert rows == [0]
    # v per sample: pairs (0,1) (1,3) (3,4) (4,1.5) (1.5,2) (2,2): min(v) >= 2 only in pairs 2 and 5
    v = [0.0, 1.0, 3.0, 4.0, 1.5, 2.0, 2.0]
    n = len(v)
    tr = Trajectory(
        "evlike",
        sysm.state_names,
        sysm.input_names,
        np.arange(n, dtype=float),
        np.column_stack([np.arange(n), v, np.linspace(90, 89, n)]),
        np.ones((n, 1)),
    )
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
    tr = Trajectory(
        "evlike",
        sysm.state_names,
        sysm.input_names,
        np.arange(4.0),
        np.column_stack([np.arange(4.0), [0.0, 3.0, 3.0, 5.0], [90, 89, 88, 87]]),
        np.ones((4, 1)),
    )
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


@pytest.mark.parametrize(
    "field, row, what", [("states", 2, "states"), ("inputs", 1, "inputs"), ("time_s", 3, "time_s")]
)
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
