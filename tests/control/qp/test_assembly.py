"""``sindyc_ev.control.qp.assembly`` and the LTI QP it builds: the decision-vector layout, the
discretisation, the objective and constraints by hand, soft-limit screening."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.qp.assembly import QPLayout, discrete_affine, zoh_discretise
from sindyc_ev.control.qp.osqp_backend import OSQPMPC
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.ev.models import make_model


@pytest.mark.parametrize(
    "nx, nu, h, n_soft, window", [(2, 1, 3, 2, True), (3, 2, 4, 0, False), (1, 1, 2, 1, False), (4, 3, 5, 3, True)]
)
def test_qp_layout_is_a_bijection_onto_the_decision_vector(nx, nu, h, n_soft, window):
    lay = QPLayout(nx, nu, h, n_soft, window)
    idx = (
        [lay.x(k, j) for k in range(h + 1) for j in range(nx)]
        + [lay.u(k, j) for k in range(h) for j in range(nu)]
        + [lay.i_sig_w + i for i in range(lay.n_w)]
        + [lay.sig(n, k) for n in range(n_soft) for k in range(1, h + 1)]
    )
    assert lay.n == nx * (h + 1) + nu * h + (2 if window else 0) + n_soft * h
    assert sorted(idx) == list(range(lay.n))


def test_qp_layout_positions_by_hand():
    lay = QPLayout(2, 1, 3, 2, True)
    assert (lay.x(0, 0), lay.x(3, 1), lay.u(0, 0), lay.u(2, 0)) == (0, 7, 8, 10)
    assert (lay.i_sig_w, lay.i_sig_s, lay.sig(0, 1), lay.sig(1, 3), lay.n) == (11, 13, 13, 18, 19)


def _affine(a=-0.7, b=2.0, c=0.3, **kw):
    return System(
        "aff",
        [("x_m", "m")],
        [("u_n", "N")],
        lambda x, u, p: [p["a"] * x[0] + p["b"] * u[0] + p["c"]],
        params={"a": a, "b": b, "c": c},
        **kw,
    )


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
    np.testing.assert_allclose(bd, [[dt**2 / 2], [dt]], atol=1e-14)
    np.testing.assert_allclose(cd, [-9.81 * dt**2 / 2, -9.81 * dt], atol=1e-12)
    ad, bd, cd = zoh_discretise([[0.0]], [[3.0]], [1.5], dt)  # a = 0: B = b T, c = c T
    np.testing.assert_allclose([ad[0, 0], bd[0, 0], cd[0]], [1.0, 3.0 * dt, 1.5 * dt], atol=1e-14)


class _NoSolverOSQP(OSQPMPC):
    """The OSQP controller's whole formulation, with the solver setup replaced by a record of its data."""

    def _setup_solver(self, amat, q, lo, up, *stage_matrices):
        self.setup_data = (amat, q, lo, up)


def _qp(rate_weights=None, **system_kw):
    kw = {
        "input_bounds": {"u_n": (-1.0, 1.0)},
        "state_bounds": {"x_m": (-5.0, 5.0)},
        "scales": {"x_m": 2.0, "u_n": 0.5},
        "x0": [0.8],
    }
    kw.update(system_kw)
    cost = TrackingCost(Reference.constant({"x": 1.0}, 10.0), rate_weights=rate_weights)
    return _NoSolverOSQP(_affine(**kw), cost, MPCSettings(horizon_steps=3, dt_s=0.5)).setup()


def test_qp_objective_weights_scaled_states_inputs_and_slacks():
    ctrl = _qp()
    sx, su, r = 2.0, 0.5, TrackingCost.DEFAULT_INPUT_WEIGHT
    lay = ctrl.lay
    assert lay.n == 10 and ctrl.P_is_diagonal  # x0..x3, u0..u2, one soft state's 3 slacks
    np.testing.assert_allclose(ctrl.P.diagonal(), [0, 8, 8, 8] + [2 * r * su**2] * 3 + [0, 0, 0])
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
    np.testing.assert_allclose(ctrl.P.toarray()[4:7, 4:7], 2 * r * su**2 * np.eye(3) + 2 * rd * su**2 * diff)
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
    np.testing.assert_allclose(az[:1], lo[:1])  # x_0 = measured
    np.testing.assert_allclose(az[1:4], lo[1:4], atol=1e-12)  # dynamics rows: equalities
    np.testing.assert_allclose(up[:4], lo[:4])
    z_bad = z.copy()
    z_bad[5] += 0.1
    assert not np.allclose((amat @ z_bad)[1:4], lo[1:4])
    np.testing.assert_allclose(az[4:7], np.array(us) / su)  # input box rows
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
    np.testing.assert_allclose(lo[ctrl.r_xbox : ctrl.r_ubox], [0.0] * 3)
    assert np.all(np.isinf(up[ctrl.r_xbox : ctrl.r_ubox]))
    assert ctrl.r_ubox - ctrl.r_xbox == 3 and ctrl.m == 19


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
            assert np.all(np.isinf(lo[ctrl.r_soft + soc * h : ctrl.r_soft + (soc + 1) * h]))  # SOC >= 30 % screened
    np.testing.assert_allclose(inputs[0], inputs[1], rtol=1e-6, atol=1e-3)


def test_a_referenced_input_gets_its_per_step_linear_term():
    kw = {
        "input_bounds": {"u_n": (-1.0, 1.0)},
        "state_bounds": {"x_m": (-5.0, 5.0)},
        "scales": {"x_m": 2.0, "u_n": 0.5},
        "x0": [0.8],
    }
    ref = Reference(np.array([0.0, 10.0]), {"x": np.array([1.0, 1.0]), "u": np.array([0.2, 0.2])})
    ctrl = _NoSolverOSQP(_affine(**kw), TrackingCost(ref), MPCSettings(horizon_steps=3, dt_s=0.5)).setup()
    np.testing.assert_array_equal(ctrl._r_ix, [[4], [5], [6]])
    r, su = TrackingCost.DEFAULT_INPUT_WEIGHT, 0.5
    _, q, _, _ = ctrl.setup_data
    # r (u - 0.2)² in ũ = u / 0.5: linear term -2 r 0.5 · 0.2 per stage
    np.testing.assert_allclose(q[4:7], -2 * r * su * 0.2)
