"""``sindyc_ev.ev.excitation``'s parts: the signal time grid, the vehicle's initial state and its policy
and supervisor."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev.errors import (
    UsageError,
)
from sindyc_ev.ev.excitation import (
    InputBounds,
    SpeedFollowingDriver,
    _vehicle_x0,
    _VehiclePolicy,
)
from sindyc_ev.ev.excitation import _time_grid as signal_time_grid
from sindyc_ev.ev.models import make_model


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
    pol = _VehiclePolicy(
        model,
        t,
        1.0,
        None,
        base,
        cool,
        SpeedFollowingDriver(),
        InputBounds(f_max_n=1000.0, p_cool_max_w=500.0),
        (3.0, 42.0),
        35.0,
        (13.0, 37.0),
    )

    def x(v=10.0, soc=80.0, temp=25.0):
        s = np.zeros(model.n_states)
        s[lay.v_mps], s[lay.soc_pct], s[lay.temp_c] = v, soc, temp
        return s

    np.testing.assert_allclose(pol(0.0, x()), [500, 0, 100])  # F = 0.5 f_max: traction
    np.testing.assert_allclose(pol(1.0, x()), [0, 500, 200])  # braking
    np.testing.assert_allclose(pol(1.0, x(v=1.0)), [500, 0, 200])  # no braking below 3 m/s
    np.testing.assert_allclose(pol(2.0, x()), [1000, 0, 300])  # clipped to f_max
    np.testing.assert_allclose(pol(2.0, x(v=45.0)), [0, 1000, 300])  # no traction above 42 m/s
    np.testing.assert_allclose(pol(3.0, x(soc=30.0)), [0, 0, 400])  # low SOC: no traction
    np.testing.assert_allclose(pol(3.0, x(temp=38.0)), [500, 0, 500])  # hot: full cooling
    np.testing.assert_allclose(pol(3.0, x(temp=12.0)), [500, 0, 0])  # cold: no cooling
    thermo = _VehiclePolicy(
        model,
        t,
        1.0,
        None,
        base,
        cool,
        SpeedFollowingDriver(),
        InputBounds(f_max_n=1000.0, p_cool_max_w=500.0),
        (3.0, 42.0),
        35.0,
        (13.0, 37.0),
        np.array([np.nan, 25.0, 25.0, 25.0, 25.0]),
    )
    assert thermo(0.0, x(temp=30.0))[2] == 100.0  # no thermostat: the signal
    assert thermo(1.0, x(temp=24.0))[2] == 0.0  # below the set point: off
    assert thermo(1.0, x(temp=26.5))[2] == pytest.approx(250.0)  # half the 3 °C band: half power
    assert thermo(1.0, x(temp=29.0))[2] == 500.0  # above the band: saturated
    np.testing.assert_allclose(pol(2.4, x()), pol(2.0, x()))  # sample k = round(t / dt)
    np.testing.assert_allclose(pol(99.0, x()), [0, 1000, 450])  # past the end: the last sample


def test_the_policys_clip_is_numpys():
    from sindyc_ev.ev.excitation import _clip

    for a in (-2.0, -1.0, -0.0, 0.0, 0.5, 1.0, 3.0, float("inf"), float("-inf"), float("nan")):
        for lo, hi in ((-1.0, 1.0), (0.0, 1.0), (-0.0, 0.0)):
            want = float(np.clip(a, lo, hi))
            got = _clip(a, lo, hi)
            assert type(got) is float and np.float64(got).tobytes() == np.float64(want).tobytes(), (a, lo, hi)
