"""Smooth guards for √ and |·|: closed forms, finite derivatives at 0, and an NMPC they make solvable."""

import casadi as ca
import numpy as np
import pytest

import sindyc_ev as sv
from sindyc_ev import smath as sm
from sindyc_ev.errors import ParameterError


def test_closed_forms_on_numpy_and_casadi():
    x = np.array([-4.0, -0.01, 0.0, 0.02, 9.0])
    w = 0.05
    np.testing.assert_allclose(sm.smooth_abs(x, w), np.hypot(x, w) - w, rtol=1e-13)
    np.testing.assert_allclose(sm.smooth_sqrt(x, w), x / (x**2 + w**2) ** 0.25, rtol=1e-13)
    s = ca.SX.sym("s")
    f = ca.Function("f", [s], [sm.smooth_abs(s, w), sm.smooth_sqrt(s, w)])
    for xi in x:
        a, b = (float(v) for v in f(xi))
        assert a == pytest.approx(np.hypot(xi, w) - w, rel=1e-14, abs=1e-15)
        assert b == pytest.approx(xi / (xi**2 + w**2) ** 0.25, rel=1e-14, abs=1e-15)
    big = np.array([10 * w, 100.0])
    assert np.all(np.abs(sm.smooth_sqrt(big, w) / np.sqrt(big) - 1) < 2.5e-3)  # the stated accuracy


def test_derivatives_are_finite_at_zero():
    s = ca.SX.sym("s")
    w = 0.01
    d = ca.Function(
        "d",
        [s],
        [
            ca.jacobian(sm.smooth_sqrt(s, w), s),
            ca.jacobian(sm.smooth_abs(s, w), s),
            ca.hessian(sm.smooth_abs(s, w), s)[0],
            ca.jacobian(sm.sqrt(s), s),
        ],
    )
    slope_sqrt, slope_abs, curv_abs, slope_raw = (float(v) for v in d(0.0))
    assert slope_sqrt == pytest.approx(w**-0.5) and slope_abs == 0.0 and curv_abs == pytest.approx(1 / w)
    assert not np.isfinite(slope_raw)  # what the guard is for


def test_a_width_is_a_positive_number():
    for bad in (0.0, -1.0, float("nan"), True, "0.1"):
        with pytest.raises(ParameterError):
            sm.smooth_sqrt(1.0, bad)


def test_fatrop_solves_the_empty_tank_written_with_the_guard():
    tank = sv.System(
        "tank",
        states=[("h_m", "m")],
        inputs=[("q_m3ps", "m^3/s")],
        rhs=lambda x, u, p: [u[0] - 0.5 * sm.smooth_sqrt(x[0], 1e-3)],
        input_bounds={"q_m3ps": (0.0, 1.0)},
        state_bounds={"h_m": (0.0, 2.0)},
        x0=[0.0],
    )
    ref = sv.Reference(np.array([0.0, 20.0]), {"h_m": np.array([0.5, 0.5])})  # fill it from empty
    ctrl = sv.make_controller(
        "nmpc", tank, sv.TrackingCost(ref), sv.MPCSettings(horizon_steps=10, dt_s=0.5, solver="fatrop")
    ).setup()
    u, rec = ctrl.step(np.array([0.0]), 0.0)
    assert rec.success and rec.info["solver"] == "fatrop" and u[0] == pytest.approx(1.0, abs=1e-4)  # full inflow
