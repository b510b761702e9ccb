"""The condensed QP and its DAQP back end: condensing is exact, and DAQP and OSQP solve the same QP."""

import numpy as np
import pytest
import scipy.sparse as sp

from sindyc_ev.control.condensed import CondensedHorizonQP, condense, free_response, prediction_matrices
from sindyc_ev.control.qp.daqp_backend import DAQPMPC
from sindyc_ev.control.qp.ltv import LTVMPC
from sindyc_ev.control.qp.osqp_backend import OSQPMPC
from sindyc_ev.control.registry import CONTROLLERS, make_controller
from sindyc_ev.control.settings import LTV_AUTO_DAQP_MAX_HORIZON, MPCSettings
from sindyc_ev.errors import ParameterError
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.economic import EconomicCost
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road
from tests._helpers import LinearModel, cycle_plan

TIGHT = {"tol": 1e-8, "max_iter": 2000}  # OSQP near-exact: compare the formulations, not OSQP's tolerance


# -- condensing, without a solver -------------------------------------------------------------------
def _sparse_horizon_qp(rng, nx=3, nu=2, h=5):
    """A random LTV horizon QP in the controllers' layout z = [x_0 … x_H, u_0 … u_{H−1}]: x_0 fixed,
    the dynamics as equality rows, then one bound row per (stage, state) and the input box."""
    a = np.eye(nx) + 0.3 * rng.standard_normal((h, nx, nx))
    b = rng.standard_normal((h, nx, nu))
    c = rng.standard_normal((h, nx))
    x0 = rng.standard_normal(nx)
    n_x, n_u = nx * (h + 1), nu * h
    w_x = np.concatenate([np.zeros(nx), rng.uniform(0.0, 2.0, nx * h)])  # x_0 carries no weight
    w_u = rng.uniform(0.1, 1.0, n_u)
    pmat = np.diag(np.concatenate([w_x, w_u]))
    for k in range(h - 1):  # rate terms couple consecutive inputs
        i, j = n_x + k * nu, n_x + (k + 1) * nu
        pmat[i, j] = pmat[j, i] = -0.05
    q = rng.standard_normal(n_x + n_u)
    q[:nx] = 0.0
    rows = [np.eye(nx, n_x + n_u)]  # x_0 = x0
    for k in range(h):
        r = np.zeros((nx, n_x + n_u))
        r[:, (k + 1) * nx : (k + 2) * nx] = np.eye(nx)
        r[:, k * nx : (k + 1) * nx] = -a[k]
        r[:, n_x + k * nu : n_x + (k + 1) * nu] = -b[k]
        rows.append(r)
    eq = np.concatenate([x0, c.ravel()])
    states = np.zeros((nx * h, n_x + n_u))
    states[:, nx:n_x] = np.eye(nx * h)
    amat = np.vstack(rows + [states, np.eye(n_u, n_x + n_u, n_x)])
    lo = np.concatenate([eq, rng.uniform(-3, -1, nx * h), -np.ones(n_u)])
    up = np.concatenate([eq, rng.uniform(1, 3, nx * h), np.ones(n_u)])
    return a, b, c, x0, pmat, q, amat, lo, up


def _kkt(pmat, q, arows, b):
    """Minimiser of ½ zᵀPz + qᵀz subject to arows z = b (numpy KKT solve)."""
    n, m = pmat.shape[0], arows.shape[0]
    kkt = np.block([[pmat, arows.T], [arows, np.zeros((m, m))]])
    return np.linalg.solve(kkt, np.concatenate([-q, b]))[:n]


def test_condensing_reproduces_the_sparse_optimum():
    rng = np.random.default_rng(3)
    a, b, c, x0, pmat, q, amat, lo, up = _sparse_horizon_qp(rng)
    nx, h = 3, 5
    n_eq = nx * (h + 1)
    # some inequality rows held at a bound: the same equality-constrained problem in both forms
    active = n_eq + np.array([2, 7, 11])
    target = up[active]
    z = _kkt(pmat, q, np.vstack([amat[:n_eq], amat[active]]), np.concatenate([lo[:n_eq], target]))
    d = condense(pmat, q, amat, lo, up, n_eq, n_eq)
    rows = active - n_eq
    # a condensed row reads (A z)_row minus the free response's part: its bounds are shifted alike
    w = _kkt(d.H, d.f, d.A[rows], d.upper[rows])
    np.testing.assert_allclose(w, z[n_eq:], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d.T @ w + d.t, z[:n_eq], rtol=1e-10, atol=1e-10)
    obj_sparse = 0.5 * z @ pmat @ z + q @ z
    assert 0.5 * w @ d.H @ w + d.f @ w + d.constant == pytest.approx(obj_sparse, rel=1e-12)
    np.testing.assert_allclose(d.A @ w, amat[n_eq:] @ z - (up[n_eq:] - d.upper), atol=1e-10)


def test_fast_condensing_equals_the_reference():
    rng = np.random.default_rng(7)
    nx, nu, h = 3, 2, 5
    a, b, c, x0, pmat, q, amat, lo, up = _sparse_horizon_qp(rng, nx, nu, h)
    n_eq, n_u = nx * (h + 1), nu * h
    d = condense(pmat, q, amat, lo, up, n_eq, n_eq)
    rows = [(k, i) for k in range(1, h + 1) for i in range(nx)]  # the bound rows, as in amat
    cq = CondensedHorizonQP(nx, nu, h, np.diag(pmat)[nx:n_eq].reshape(h, nx), pmat[n_eq:, n_eq:], rows)
    cq.set_dynamics(a, b)
    cq.set_free_response(a, c, x0)
    np.testing.assert_allclose(cq.gamma, d.T[nx:, :], atol=1e-12)
    np.testing.assert_allclose(cq.g, d.t[nx:], atol=1e-12)
    np.testing.assert_allclose(cq.hessian, d.H, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cq.linear_term(q[nx:n_eq], q[n_eq:]), d.f, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cq.rows, d.A[: nx * h], atol=1e-12)
    lower, upper = lo[n_eq : n_eq + nx * h].copy(), up[n_eq : n_eq + nx * h].copy()
    cq.shift_bounds(lower, upper)
    np.testing.assert_allclose(lower, d.lower[: nx * h], atol=1e-12)
    np.testing.assert_allclose(upper, d.upper[: nx * h], atol=1e-12)
    u = rng.standard_normal(n_u)
    np.testing.assert_allclose(cq.predict(u), (d.T @ u + d.t)[nx:], atol=1e-12)
    # LTI: the precomputed free-response maps give the recursion's g
    a_lti = np.repeat(a[:1], h, axis=0)
    cq.set_dynamics(a_lti, b)
    cq.set_lti(a[0])
    cq.set_free_response_lti(x0, c[0])
    np.testing.assert_allclose(cq.g, free_response(a_lti, np.repeat(c[:1], h, 0), x0).ravel(), atol=1e-12)
    np.testing.assert_allclose(cq.gamma3, prediction_matrices(a_lti, b), atol=1e-12)


def test_condense_refuses_what_it_cannot_eliminate():
    p, q = np.eye(2), np.zeros(2)
    with pytest.raises(ValueError, match="equalities"):
        condense(p, q, sp.eye(2), np.zeros(2), np.ones(2), 1, 1)


# -- DAQP against OSQP on the EV's QP --------------------------------------------------------------------
@pytest.fixture(scope="module")
def setup120():
    model = make_model("general")
    cycle = load_cycle("ftp75").head(120)
    return model, cycle, cycle_plan(model, cycle), nominal_road(cycle)


def _linear(model):
    return LinearModel(model, np.array([500.0, 10.0, 90.0]), np.array([500.0, 0.0]))


# (t, deviation of the measured state from the plan): in the band, and far above it, where the band's
# soft limit is violated over several stages; for the thermal model also 1 °C above its temperature limit
# (DAQP's soft rows against OSQP's slacks)
STEPS = [(10.0, [3.0, 0.4, -0.2]), (40.0, [3.0, 0.4, -0.2]), (90.0, [3.0, 0.4, -0.2]), (60.0, [0.0, 25.0, 0.0])]
THERMAL_STEPS = [(10.0, [3.0, 0.4, -0.2, 0.0]), (60.0, [0.0, 25.0, 0.0, 0.0]), (40.0, [0.0, 0.0, 0.0, 16.0])]


@pytest.mark.parametrize("kind", ["lti", "ltv"])
@pytest.mark.parametrize("model_name", ["general", "thermal"])
def test_daqp_and_osqp_give_the_same_step(setup120, kind, model_name):
    if model_name == "general":
        model, cycle, plan, road = setup120
        lin, steps = _linear(model), STEPS
    else:
        model = make_model("thermal")
        cycle = setup120[1]
        plan, road = cycle_plan(model, cycle), nominal_road(cycle)
        lin = LinearModel(model, np.array([500.0, 10.0, 90.0, 25.0]), np.array([500.0, 0.0, 100.0]))
        steps = THERMAL_STEPS
    cost = EconomicCost(plan, road)
    if kind == "lti":
        a, b = OSQPMPC(lin, cost, MPCSettings(**TIGHT)), DAQPMPC(lin, cost, MPCSettings(**TIGHT))
    else:
        a, b = LTVMPC(model, cost, MPCSettings(**TIGHT)), LTVMPC(model, cost, MPCSettings(**TIGHT, qp_solver="daqp"))
    a.setup(), b.setup()
    for t, dx in steps:
        x = plan.states[int(t)] + np.array(dx)
        ua, ra = a.step(x, t)
        ub, rb = b.step(x, t)
        assert ra.success and rb.success and rb.status in ("optimal", "soft optimal")
        np.testing.assert_allclose(ub, ua, atol=0.5)  # N (W for cooling), of inputs up to 15 kN
        np.testing.assert_allclose(rb.predicted_states, ra.predicted_states, atol=2e-3)
        for name, sl in ra.info["slack_max"].items():
            assert rb.info["slack_max"][name] == pytest.approx(sl, abs=1e-3)
        np.testing.assert_allclose(rb.info["window_slack"], ra.info["window_slack"], atol=1e-3)
    assert rb.status == "soft optimal" and max(rb.info["slack_max"].values()) > 0.5  # the last step violates


@pytest.mark.parametrize("kind", ["lti", "ltv"])
def test_daqp_and_osqp_closed_loops_agree(setup120, kind):
    """At OSQP's own (default) tolerance: the same energy within 0.05 %, the same band record."""
    model, cycle, plan, road = setup120
    if kind == "lti":
        pair = [make_controller(n, _linear(model), EconomicCost(plan, road)) for n in ("qp-osqp", "qp-daqp")]
    else:
        pair = [
            make_controller("ltv", model, EconomicCost(plan, road), MPCSettings(qp_solver=s)) for s in ("osqp", "daqp")
        ]
    m = [run_closed_loop(c.setup(), model, plan, road, progress=False).metrics for c in pair]
    assert m[1]["battery_energy_wh"] == pytest.approx(m[0]["battery_energy_wh"], rel=5e-4)
    assert m[1]["band_violations"] == m[0]["band_violations"] == 0
    assert m[1]["fallback_steps"] == m[0]["fallback_steps"] == 0
    assert m[1]["final_distance_error_m"] == pytest.approx(m[0]["final_distance_error_m"], abs=0.05)


# -- failures -------------------------------------------------------------------------------------------
def test_an_iteration_limit_is_a_failed_step_that_falls_back(setup120):
    model, cycle, plan, road = setup120
    ctrl = DAQPMPC(_linear(model), EconomicCost(plan, road), MPCSettings(max_iter=1)).setup()  # 10 DAQP iterations
    u, rec = ctrl.step(plan.states[0], 0.0)  # a cold start needs more
    assert u is None and not rec.success and rec.status == "iteration limit"
    res = run_closed_loop(ctrl, model, plan, road, progress=False, duration_s=20.0)
    assert res.metrics["failed_steps"] >= 1
    assert res.metrics["fallback_steps"] == res.metrics["failed_steps"]
    assert all(r.fallback for r in res.records if not r.success)


class _Flaky:
    """Wraps daqp.Model: passes everything through, but reports the infeasible exit flag while ``fail``."""

    def __init__(self, model):
        self.model, self.fail, self.updates = model, True, []

    def update(self, **kw):
        self.updates.append(kw)
        return self.model.update(**kw)

    def solve(self):
        x, fval, flag, info = self.model.solve()
        return x, fval, -1 if self.fail else flag, info


@pytest.mark.parametrize("kind", ["lti", "ltv"])
def test_an_infeasible_exit_flag_is_never_used(setup120, kind):
    model, cycle, plan, road = setup120
    cost = EconomicCost(plan, road)
    ctrl = DAQPMPC(_linear(model), cost) if kind == "lti" else LTVMPC(model, cost, MPCSettings(qp_solver="daqp"))
    ctrl.setup()
    assert ctrl.step(plan.states[0], 0.0)[1].success
    stub = ctrl.solver.model = _Flaky(ctrl.solver.model)
    u, rec = ctrl.step(plan.states[1], 1.0)
    assert u is None and not rec.success and rec.status == "infeasible"
    assert np.all(np.isnan(rec.predicted_inputs))
    assert "sense" not in stub.updates[-1]  # hot: DAQP's own working set
    stub.fail = False
    u, rec = ctrl.step(plan.states[1], 1.0)
    assert rec.success and u is not None
    sense = stub.updates[-1]["sense"]  # after the failure: restarted from an empty working set
    assert not np.any(sense & 1) and np.any(sense & 8)  # no active bit; the soft rows stay soft


class _Unused(EconomicCost):
    """A cost for a controller that is never set up."""

    def __init__(self):
        pass


_COST = _Unused()


def test_qp_solver_setting_and_registry():
    with pytest.raises(ParameterError, match="qp_solver"):
        MPCSettings(qp_solver="gurobi")
    model = make_model("general")
    for h, backend in ((10, "daqp"), (LTV_AUTO_DAQP_MAX_HORIZON, "daqp"), (LTV_AUTO_DAQP_MAX_HORIZON + 1, "osqp")):
        assert LTVMPC(model, _COST, MPCSettings(horizon_steps=h, qp_solver="auto")).qp_backend() == backend
    assert LTVMPC(model, _COST, MPCSettings(horizon_steps=80, qp_solver="daqp")).qp_backend() == "daqp"
    entry = CONTROLLERS.get("qp-daqp")
    assert entry.prediction == "linear" and entry.linear_model and entry.solver == "DAQP"


# -- the LTV-QP's CasADi evaluations ----------------------------------------------------------------------
def test_condensing_function_equals_the_stage_recursion():
    from sindyc_ev.control.casadi_eval import BufferedCall
    from sindyc_ev.control.condensed import casadi_condensing

    rng = np.random.default_rng(5)
    nx, nu, h = 3, 2, 6
    a, b, c = (
        np.eye(nx) + 0.3 * rng.standard_normal((h, nx, nx)),
        rng.standard_normal((h, nx, nu)),
        rng.standard_normal((h, nx)),
    )
    x0 = rng.standard_normal(nx)
    blocks = np.ascontiguousarray(np.concatenate([a, b, c[:, :, None]], axis=2))  # the LTV layout
    gamma, g = np.zeros((h * nx, h * nu)), np.zeros(h * nx)
    call = BufferedCall(casadi_condensing(h, nx, nu), [blocks, x0], [gamma, g])
    for fallback in (False, True):  # bound buffers, and the plain call that copies
        if fallback:
            call._eval = None
            gamma[:], g[:] = 0.0, 0.0
        call()
        np.testing.assert_allclose(gamma, prediction_matrices(a, b).reshape(h * nx, h * nu), atol=1e-12)
        np.testing.assert_allclose(g, free_response(a, c, x0).ravel(), atol=1e-12)


@pytest.mark.skipif(__import__("shutil").which("gcc") is None, reason="jit needs a C compiler")
def test_jit_linearisation_gives_the_same_step(setup120):
    model, cycle, plan, road = setup120
    x = plan.states[40] + np.array([3.0, 0.4, -0.2])
    recs = [
        LTVMPC(model, EconomicCost(plan, road), MPCSettings(qp_solver="daqp", jit=j)).setup().step(x, 40.0)[1]
        for j in (False, True)
    ]
    np.testing.assert_allclose(recs[1].predicted_inputs, recs[0].predicted_inputs, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize(
    "jit",
    [
        False,
        pytest.param(
            True,
            marks=pytest.mark.skipif(
                __import__("shutil").which("gcc") is None and __import__("shutil").which("cc") is None,
                reason="jit needs a C compiler",
            ),
        ),
    ],
)
def test_fused_linearisation_and_condensing_equal_the_separate_calls(setup120, jit):
    """LTV on DAQP's dense path: the one call (interpreted or compiled) writes the stage blocks, Γ and g
    of the linearisation followed by :func:`casadi_condensing` from the step's x̃_0, to 1e-12."""
    from sindyc_ev.control.casadi_eval import BufferedCall
    from sindyc_ev.control.condensed import casadi_condensing

    model, cycle, plan, road = setup120
    ctrl = LTVMPC(model, EconomicCost(plan, road), MPCSettings(qp_solver="daqp", jit=jit)).setup()
    assert ctrl.solver._upstream and ctrl.solver._condense is None
    lay, cond = ctrl.lay, ctrl.solver.cond
    for k, t in enumerate((40.0, 41.0, 42.0)):
        u, rec = ctrl.step(plan.states[int(t)] + np.array([3.0, 0.4, -0.2]) * k, t)
        assert rec.success
        gamma, g = np.zeros_like(cond.gamma), np.zeros_like(cond.g)
        BufferedCall(casadi_condensing(lay.h, lay.nx, lay.nu), [ctrl._lin_out, ctrl._lo[: lay.nx].copy()], [gamma, g])()
        np.testing.assert_allclose(cond.gamma, gamma, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cond.g, g, rtol=0, atol=1e-12)
        assert np.abs(gamma).max() > 0.0 and np.abs(g).max() > 0.0


@pytest.mark.parametrize("coupled", [False, True])
def test_riccati_condensing_factorises_the_condensed_hessian(coupled):
    """The least-distance form: Nᵀ H N = I for the condensed Hessian H, Γ N = Γ̄, u = N v, and g the free
    response (with rate terms the state carries the previous input)."""
    from sindyc_ev.control.condensed import LDPHorizonQP

    rng = np.random.default_rng(11)
    nx, nu, h = 3, 2, 6
    a, b, c, x0, pmat, q, amat, lo, up = _sparse_horizon_qp(rng, nx, nu, h)
    n_eq, n_u = nx * (h + 1), nu * h
    if not coupled:
        pmat[n_eq:, n_eq:] = np.diag(np.diag(pmat[n_eq:, n_eq:]))
    blocks = np.ascontiguousarray(np.concatenate([a, b, c[:, :, None]], axis=2))
    rows = [(k, i) for k in range(1, h + 1) for i in range(nx)]
    ldp = LDPHorizonQP(nx, nu, h, np.diag(pmat)[nx:n_eq].reshape(h, nx), pmat[n_eq:, n_eq:], rows, blocks, x0.copy())
    assert ldp.nz == (nx + nu if coupled else nx)
    ldp.update()
    d = condense(pmat, q, amat, lo, up, n_eq, n_eq)
    n_mat = ldp.rows[:n_u]
    np.testing.assert_allclose(n_mat.T @ d.H @ n_mat, np.eye(n_u), atol=1e-10)
    np.testing.assert_allclose(ldp.rows[n_u:], d.A[: nx * h] @ n_mat, atol=1e-10)  # the state rows, Γ N
    np.testing.assert_allclose(ldp.g, d.t[nx:], atol=1e-12)
    np.testing.assert_allclose(ldp.linear_term(q[nx:n_eq], q[n_eq:]), n_mat.T @ d.f, atol=1e-10)
    v = rng.standard_normal(n_u)
    u, states = ldp.solution(v)
    np.testing.assert_allclose(u, n_mat @ v, atol=1e-12)
    np.testing.assert_allclose(states, (d.T @ (n_mat @ v) + d.t)[nx:], atol=1e-10)
    ldp.set_row_state(4, 3, 0)  # a row moved to another stage reads that stage's state
    np.testing.assert_allclose(ldp.rows[n_u + 4], (d.T[nx:] @ n_mat)[2 * nx], atol=1e-10)


def test_riccati_applies_only_where_its_factors_exist():
    from sindyc_ev.control.condensed import riccati_applicable

    h, nu = 4, 2
    r = np.eye(h * nu)
    assert riccati_applicable(r, h, nu)
    r[0, 2] = r[2, 0] = -0.1  # consecutive stages: the state carries the previous input
    assert riccati_applicable(r, h, nu)
    far = r.copy()
    far[0, 4] = far[4, 0] = -0.1  # stages 0 and 2
    assert not riccati_applicable(far, h, nu)
    singular = np.eye(h * nu)
    singular[3, 3] = 0.0  # an input without weight: DAQP regularises the dense Hessian instead
    assert not riccati_applicable(singular, h, nu)


def test_least_distance_and_dense_hessian_paths_give_the_same_step(setup120, monkeypatch):
    """LTV-QP on DAQP: the Riccati least-distance form against DAQP factorising the condensed Hessian itself."""
    from sindyc_ev.control.qp.daqp_backend import DAQP_LDP_MIN_HORIZON, DAQPBackend

    model, cycle, plan, road = setup120
    settings = MPCSettings(qp_solver="daqp", horizon_steps=DAQP_LDP_MIN_HORIZON)
    fast = LTVMPC(model, EconomicCost(plan, road), settings).setup()
    monkeypatch.setattr(DAQPBackend, "_ldp_possible", lambda self: False)
    dense = LTVMPC(model, EconomicCost(plan, road), settings).setup()
    assert fast.solver._ldp and not dense.solver._ldp
    for t, dx in STEPS:
        x = plan.states[int(t)] + np.array(dx)
        ua, ra = dense.step(x, t)
        ub, rb = fast.step(x, t)
        assert ra.status == rb.status and ra.success and rb.success
        np.testing.assert_allclose(ub, ua, atol=1e-3)
        np.testing.assert_allclose(rb.predicted_states, ra.predicted_states, atol=1e-6)
        np.testing.assert_allclose(rb.info["window_slack"], ra.info["window_slack"], atol=1e-6)


def test_fused_linearisation_and_riccati_equal_the_separate_call(setup120):
    """LTV on DAQP's least-distance form: the step's one call writes the stage blocks and the Riccati recursion's
    outputs (Γ̄, gains, L⁻¹, g) as the recursion evaluated alone on them and x̃_0, to 1e-12; with ``jit`` the
    two calls stay (the recursion is not compiled)."""
    import dataclasses

    from sindyc_ev.control.casadi_eval import BufferedCall
    from sindyc_ev.control.qp.daqp_backend import DAQP_LDP_MIN_HORIZON

    model, cycle, plan, road = setup120
    settings = MPCSettings(qp_solver="daqp", horizon_steps=DAQP_LDP_MIN_HORIZON)
    ctrl = LTVMPC(model, EconomicCost(plan, road), settings).setup()
    cond = ctrl.solver.cond
    assert ctrl.solver._ldp and ctrl.solver._upstream
    nx = ctrl.lay.nx
    for k, t in enumerate((40.0, 41.0, 42.0)):
        u, rec = ctrl.step(plan.states[int(t)] + np.array([3.0, 0.4, -0.2]) * k, t)
        assert rec.success
        alone = [np.zeros_like(a) for a in cond.riccati_outputs]
        BufferedCall(cond.riccati, [ctrl._lin_out, ctrl._lo[:nx].copy()], alone)()
        for fused, ref in zip(cond.riccati_outputs, alone):
            np.testing.assert_allclose(fused, ref, rtol=0, atol=1e-12)
            assert np.abs(ref).max() > 0.0
    ctrl.settings = dataclasses.replace(settings, jit=True)
    assert ctrl._fuse_condensing(cond) is False


def test_jit_without_a_c_compiler_says_so_before_any_step(setup120, monkeypatch, tmp_path):
    """``jit`` compiles through :mod:`sindyc_ev.codegen` (cached on disk); with no compiler the setup raises a
    ControllerError that names the setting and the fix."""
    import shutil

    from sindyc_ev.errors import ControllerError

    model, cycle, plan, road = setup120
    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path / "empty_cache"))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    ctrl = LTVMPC(model, EconomicCost(plan, road), MPCSettings(qp_solver="daqp", jit=True))
    with pytest.raises(ControllerError, match=r"MPCSettings\(jit=True\): no C compiler .* or run without jit"):
        ctrl.setup()


def test_jit_with_an_unwritable_cache_says_where_and_how_to_fix_it(setup120, monkeypatch, tmp_path):
    """The compiled code's folder cannot be made (here: it would sit under a file): a ControllerError naming the
    folder and ``SINDYC_EV_CACHE_DIR``, not an OSError."""
    from sindyc_ev.errors import ControllerError

    model, cycle, plan, road = setup120
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(blocker / "cache"))
    ctrl = LTVMPC(model, EconomicCost(plan, road), MPCSettings(qp_solver="daqp", jit=True))
    with pytest.raises(ControllerError, match=r"cannot keep the compiled code in .*a_file.*SINDYC_EV_CACHE_DIR"):
        ctrl.setup()


def test_jit_with_a_compiler_that_cannot_run_names_the_compiler_not_the_cache(setup120, monkeypatch, tmp_path):
    """A ``cc`` found on the path but not executable: the error names the compiler (the cache folder is fine)."""
    import shutil

    from sindyc_ev.errors import ControllerError

    model, cycle, plan, road = setup120
    fake = tmp_path / "cc"
    fake.write_text("not a program\n")  # no execute bit: running it fails with EACCES
    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(shutil, "which", lambda name: str(fake))
    ctrl = LTVMPC(model, EconomicCost(plan, road), MPCSettings(qp_solver="daqp", jit=True))
    with pytest.raises(ControllerError, match=r"running the C compiler .*cc failed"):
        ctrl.setup()
