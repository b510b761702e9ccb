"""``sindyc_ev.control.costs``: the tracking cost's binding (weights, rates, limits by stem) and the
reference (sampling, CSV reading)."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import (
    DataError,
    MissingFileError,
    ParameterError,
)


def _tracked():
    return System(
        "trk",
        [("x_m", "m"), ("v_mps", "m/s")],
        [("f_n", "N"), ("g_n", "N")],
        lambda x, u, p: [x[1], u[0] + u[1] - 0.1 * x[1]],
        state_bounds={"x_m": (-3.0, 3.0)},
        input_bounds={"f_n": (-2.0, 2.0)},
        enforced_bounds={"v_mps": (0.0, None)},
        scales={"x_m": 2.0},
    )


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
    cost = TrackingCost(
        Reference.constant({"x_m": 1.0}, 5.0),
        weights={"v": 0.5, "f": 2.0},
        rate_weights={"g_n": 3.0},
        limits={"v": (None, 10.0)},
        slack_weight=50.0,
    )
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
    np.testing.assert_allclose(d.state_ref[:, 0], [1.5, 2.5, 3.5])  # x at t = 3, 5, 7: t / 2
    np.testing.assert_allclose(d.state_ref[:, 1], 0.0)  # unreferenced: regulated to 0
    np.testing.assert_allclose(d.input_ref[:, 0], [1.05, 1.15, 1.25])  # f at t = 1, 3, 5 (intervals 0..2)
    np.testing.assert_allclose(d.guess_states[0], [0.2, 0.3])
    np.testing.assert_allclose(d.guess_inputs, [[2.0, -1.0]] * 3)  # u_prev clipped to the bounds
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


@pytest.mark.parametrize(
    "text, match",
    [
        ("time,x\n0,1\n1,2\n", "needs a header with t_s"),
        ("t_s,x\n0,1\n1,abc\n", "not a number"),
        ("t_s,x\n0,1\n1,2\n1,3\n", "strictly increasing"),
        ("t_s,x\n0,1\n2,2\n1,3\n", "strictly increasing"),
        ("t_s\n0\n1\n", "at least one referenced signal"),
        ("", "needs a header with t_s"),
    ],
)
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


def test_an_ambiguous_stem_is_reported_as_ambiguous():
    sys2 = System("two", [("f_m", "m"), ("v_mps", "m/s")], [("f_n", "N")], lambda x, u, p: [x[1], u[0]])
    cost = TrackingCost(Reference(np.array([0.0, 1.0]), {"f_m": np.array([0.0, 1.0])}), weights={"f": 1.0})
    with pytest.raises(ParameterError, match=r"'f' is ambiguous among \['f_m', 'f_n'\]"):
        cost.bind(sys2, MPCSettings(horizon_steps=3, dt_s=0.1))
