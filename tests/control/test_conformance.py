"""Conformance suite every registered controller must pass (as cvxpy's ``solver_test_helpers``).

One small generic system defined here — a damped oscillator, as a discrete linear model so that
every controller's prediction is exact (NMPC's defects, the LTI ZOH, the LTV linearisation) — a
:class:`TrackingCost` and a :class:`Reference`. The expected optimum is computed independently:
the same horizon problem condensed onto the inputs, written out here and solved by SciPy's SLSQP
with the state limit as a *hard* constraint. Every controller in ``CONTROLLERS.names()`` must

- find that optimum on the same step (first input and predicted trajectory),
- hold the input bounds and, with an exact-penalty weight, a soft state limit wherever it can be held,
- report an iteration-limited step as failed with its solver's status (never a silent success),
- give the same step again when warm-started on an identical step,
- reproduce its first step after :meth:`~sindyc_ev.control.base.Controller.reset`.

A new controller or back end is added by passing this file.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import minimize

from sindyc_ev import System
from sindyc_ev.closed_loop import accept_step
from sindyc_ev.control.costs import Reference, TrackingCost
from sindyc_ev.control.registry import CONTROLLERS, make_controller
from sindyc_ev.control.settings import MPCSettings
from sindyc_ev.errors import ControllerError
from sindyc_ev.identification.baselines import LinearModel

DT_S, H = 0.2, 10
K, C = 1.0, 0.5  # spring and damping per unit mass
U_MAX = 1.0
X_LIMIT = 0.6  # below the set point 1: the limit is active within the horizon
WEIGHTS = {"x_m": 1.0, "v_mps": 0.1, "f_n": 0.01}
RATE = 0.1
#: Exact-penalty weight of the soft limit: above the limit's multiplier (so the limit is met where it
#: can be, as the hard-constrained reference checks), and small enough for ADMM: at TrackingCost's
#: default 1e4 OSQP needs thousands of iterations here and CVXPY's warm-started step does not converge.
SLACK_WEIGHT = 100.0
TIGHT = MPCSettings(horizon_steps=H, dt_s=DT_S, tol=1e-9, max_iter=500)
#: Agreement with the reference, per controller: the QPs' first-order and active-set solvers at
#: ``TIGHT``; the NMPC's IPOPT, which stops at its acceptable level (1e-4), as its fallback.
ATOL = {"nmpc": 5e-4}
ATOL_QP = 2e-4
#: Each solver's own status for an exhausted iteration limit (IPOPT and FATROP, CVXPY, OSQP, DAQP).
ITERATION_LIMIT_STATUSES = {
    "Maximum_Iterations_Exceeded",
    "MaxIterExceeded",
    "user_limit",
    "maximum iterations reached",
    "iteration limit",
}


def _rhs(x, u, p):
    return [x[1], -p["k"] * x[0] - p["c"] * x[1] + u[0]]


oscillator = System(
    "oscillator",
    states=[("x_m", "m"), ("v_mps", "m/s")],
    inputs=[("f_n", "N")],
    rhs=_rhs,
    params={"k": K, "c": C},
    input_bounds={"f_n": (-U_MAX, U_MAX)},
    state_bounds={"x_m": (-3.0, 3.0)},
    x0=[0.0, 0.0],
)


def _zoh():
    """Exact discretisation of the oscillator (matrix exponential of the augmented system)."""
    m = np.zeros((3, 3))
    m[:2, :2] = [[0.0, 1.0], [-K, -C]]
    m[:2, 2] = [0.0, 1.0]
    e = expm(m * DT_S)
    return e[:2, :2], e[:2, 2:]


AD, BD = _zoh()
MODEL = LinearModel(oscillator, AD, BD, np.zeros(2), kind="discrete", dt_s=DT_S, name="oscillator-zoh")


def _cost(limit: bool, rate: bool = True) -> TrackingCost:
    return TrackingCost(
        Reference.constant({"x_m": 1.0}, 60.0),
        weights=WEIGHTS,
        rate_weights={"f_n": RATE} if rate else None,
        limits={"x_m": (None, X_LIMIT)} if limit else None,
        slack_weight=SLACK_WEIGHT,
    )


def reference_optimum(x0, u_prev=0.0, limit=False, rate=True):
    """(u (H,), states (H + 1, 2)) of the horizon problem, condensed and solved by SLSQP.

    min Σ_{k=1..H} [q_x (x_k − 1)² + q_v v_k²] + Σ_{k<H} r u_k² + rd Σ_k (u_k − u_{k−1})², u_{−1} = u_prev,
    s.t. x_{k+1} = A x_k + B u_k, |u_k| ≤ U_MAX and (``limit``) x_k ≤ X_LIMIT, k = 1 … H (hard).
    """
    phi = np.zeros((H, 2, 2))
    gam = np.zeros((H, 2, H))
    p, g = np.eye(2), np.zeros((2, H))
    for k in range(H):  # x_{k+1} = Φ_{k+1} x0 + Γ_{k+1} u
        p, g = AD @ p, AD @ g
        g[:, k] += BD[:, 0]
        phi[k], gam[k] = p, g
    free = phi @ np.asarray(x0, dtype=float)
    q = np.array([WEIGHTS["x_m"], WEIGHTS["v_mps"]])
    target = np.array([1.0, 0.0])
    rd = RATE if rate else 0.0
    diff = np.eye(H) - np.eye(H, k=-1)

    def objective(u):
        x = free + gam @ u
        du = diff @ u - np.r_[u_prev, np.zeros(H - 1)]
        return float(np.sum(q * (x - target) ** 2) + WEIGHTS["f_n"] * u @ u + rd * du @ du)

    def gradient(u):
        x = free + gam @ u
        du = diff @ u - np.r_[u_prev, np.zeros(H - 1)]
        return 2.0 * np.einsum("ki,kij->j", q * (x - target), gam) + 2 * WEIGHTS["f_n"] * u + 2 * rd * diff.T @ du

    cons = []
    if limit:
        cons = [
            {"type": "ineq", "fun": lambda u: X_LIMIT - (free[:, 0] + gam[:, 0, :] @ u), "jac": lambda u: -gam[:, 0, :]}
        ]
    res = minimize(
        objective,
        np.zeros(H),
        jac=gradient,
        bounds=[(-U_MAX, U_MAX)] * H,
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    assert res.success, res.message
    states = np.vstack([x0, free + gam @ res.x])
    return res.x, states


NAMES = CONTROLLERS.names()
X0 = np.array([0.0, 0.0])
X1 = np.array([0.3, -0.2])  # a step from elsewhere (the set point is then approached from a start in motion)


def _controller(name, cost, settings=TIGHT):
    return make_controller(name, MODEL, cost, settings).setup()


def test_every_registered_controller_is_in_the_suite():
    assert set(NAMES) >= {"nmpc", "qp", "qp-osqp", "qp-daqp", "ltv", "ltv-robust"}


@pytest.mark.parametrize("limit", [False, True], ids=["input-box", "soft-limit"])
@pytest.mark.parametrize("name", NAMES)
def test_same_optimum_and_bounds_held(name, limit):
    ctrl, atol = _controller(name, _cost(limit)), ATOL.get(name, ATOL_QP)
    u_prev = 0.0  # the tracking cost's initial input: 0, inside the bounds
    for x, t in ((X0, 0.0), (X1, DT_S)):
        u_ref, x_ref = reference_optimum(x, u_prev=u_prev, limit=limit)
        u_prev = u_ref[0]  # what the controller applied, if it matched
        u, rec = ctrl.step(x, t)
        assert rec.success, rec.status
        np.testing.assert_allclose(u, [u_ref[0]], atol=atol)
        np.testing.assert_allclose(rec.predicted_inputs[:, 0], u_ref, atol=atol)
        np.testing.assert_allclose(rec.predicted_states, x_ref, atol=atol)
        assert np.all(np.abs(rec.predicted_inputs) <= U_MAX + 1e-6) and abs(u[0]) <= U_MAX
        if limit:  # the soft limit with an exact-penalty weight holds: it can be held here
            assert rec.predicted_states[1:, 0].max() <= X_LIMIT + atol
            assert x_ref[1:, 0].max() == pytest.approx(X_LIMIT, abs=1e-6)  # and it is active


def test_the_reference_problem_has_active_bounds():
    """The suite tests something: the input box binds on the first step, the limit within the horizon."""
    u_box, x_box = reference_optimum(X0)
    assert u_box[0] == pytest.approx(U_MAX, abs=1e-8)
    assert x_box[1:, 0].max() > X_LIMIT + 0.05
    u_lim, _ = reference_optimum(X0, limit=True)
    assert np.max(np.abs(u_lim - u_box)) > 0.05


def test_nmpc_with_ipopt_agrees_with_the_reference():
    ctrl = _controller("nmpc", _cost(True), MPCSettings(horizon_steps=H, dt_s=DT_S, tol=1e-9, solver="ipopt"))
    u, rec = ctrl.step(X0, 0.0)
    u_ref, x_ref = reference_optimum(X0, limit=True)
    assert rec.success and rec.info["solver"] == "ipopt"
    np.testing.assert_allclose(rec.predicted_states, x_ref, atol=ATOL["nmpc"])
    np.testing.assert_allclose(rec.predicted_inputs[:, 0], u_ref, atol=ATOL["nmpc"])


@pytest.mark.parametrize("name", NAMES)
def test_an_iteration_limit_is_a_failed_step_with_the_solvers_status(name):
    ctrl = _controller(name, _cost(True), MPCSettings(horizon_steps=H, dt_s=DT_S, tol=1e-12, max_iter=1))
    u, rec = ctrl.step(X1, 0.0)
    assert not rec.success and rec.status in ITERATION_LIMIT_STATUSES
    assert not accept_step(rec, u, False, MODEL.n_inputs)  # the closed loop never applies it


@pytest.mark.parametrize("name", NAMES)
def test_a_warm_started_identical_step_gives_the_same_step(name):
    """The second step is the first one again but for its previous input (the rate term's u_prev,
    now the first step's input); the warm start (the first solution shifted by a stage, and the
    solver's own state) must not move it off that problem's optimum."""
    ctrl, atol = _controller(name, _cost(True)), ATOL.get(name, ATOL_QP)
    u1, r1 = ctrl.step(X1, DT_S)
    u2, r2 = ctrl.step(X1, DT_S)
    u_ref1, x_ref1 = reference_optimum(X1, limit=True)
    u_ref2, x_ref2 = reference_optimum(X1, u_prev=u_ref1[0], limit=True)
    assert r1.success and r2.success and r2.info.get("warm", True)
    for u, rec, u_ref, x_ref in ((u1, r1, u_ref1, x_ref1), (u2, r2, u_ref2, x_ref2)):
        np.testing.assert_allclose(u, [u_ref[0]], atol=atol)
        np.testing.assert_allclose(rec.predicted_inputs[:, 0], u_ref, atol=atol)
        np.testing.assert_allclose(rec.predicted_states, x_ref, atol=atol)


@pytest.mark.parametrize("name", NAMES)
def test_reset_reproduces_the_first_step(name):
    ctrl = _controller(name, _cost(True))
    with pytest.raises(ControllerError, match="setup"):
        make_controller(name, MODEL, _cost(True), TIGHT).reset()
    u1, r1 = ctrl.step(X0, 0.0)
    ctrl.step(X1, DT_S)
    ctrl.step(X1 + 0.1, 2 * DT_S)
    u2, r2 = ctrl.reset().step(X0, 0.0)
    assert r1.success and r2.success
    np.testing.assert_allclose(u2, u1, atol=1e-6)
    np.testing.assert_allclose(r2.predicted_states, r1.predicted_states, atol=1e-6)


def test_qp_back_ends_map_their_statuses_onto_the_shared_values():
    from sindyc_ev.control.qp import backend, cvxpy_backend, daqp_backend, osqp_backend

    for mod in (osqp_backend, daqp_backend, cvxpy_backend):
        assert set(mod.STATUS_MAP.values()) <= set(backend.QP_STATUSES), mod.__name__
    assert osqp_backend.STATUS_MAP["maximum iterations reached"] == backend.ITERATION_LIMIT
    assert osqp_backend.STATUS_MAP["primal infeasible"] == backend.INFEASIBLE
    assert daqp_backend.STATUS_MAP[-4] == backend.ITERATION_LIMIT and daqp_backend.STATUS_MAP[-1] == backend.INFEASIBLE
    assert {k for k, v in daqp_backend.STATUS_MAP.items() if v in backend.ACCEPTED} == set(daqp_backend.DAQP_ACCEPTED)
    failed = backend.QPResult(backend.ITERATION_LIMIT, "maximum iterations reached", 40, np.zeros(3))
    assert not failed.ok  # a decision vector without an accepted status is never used
    assert not backend.QPResult(backend.SOLVED, "solved", 5, np.array([0.0, np.nan])).ok
    assert backend.QPResult(backend.SOLVED, "solved", 5, np.zeros(3)).ok


def test_controllers_take_their_arguments_in_one_order():
    cost = _cost(False)
    for name in NAMES:
        ctrl = make_controller(name, MODEL, cost, TIGHT)
        assert ctrl.cost is cost and ctrl.settings is TIGHT
    with pytest.raises(ControllerError, match="settings must be an MPCSettings"):
        make_controller("nmpc", MODEL, cost, {"horizon_steps": H})
    with pytest.raises(ControllerError, match="cost must be a HorizonCost"):
        make_controller("nmpc", MODEL, TIGHT)


def test_an_infeasible_qp_is_a_failure_with_the_solvers_status():
    """Every controller's limits are soft, so its QP is feasible; the back end still maps an
    infeasible problem (here u ≥ 1 and u ≤ 0) onto a failure."""
    import scipy.sparse as sp

    from sindyc_ev.control.qp.assembly import QPLayout, SparseQP
    from sindyc_ev.control.qp.backend import INFEASIBLE
    from sindyc_ev.control.qp.osqp_backend import OSQPBackend

    lay = QPLayout(1, 1, 1, 0, False)  # z = [x_0, x_1, u_0]
    amat = sp.csc_matrix(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    lo, up, q = np.array([1.0, -np.inf]), np.array([np.inf, 0.0]), np.zeros(lay.n)
    qp = SparseQP(lay, sp.identity(lay.n, format="csc"), q, {"m": 2}, np.arange(2), (), (), None, 1.0, 1)
    backend = OSQPBackend(1e-6, 100)
    backend.setup(qp, amat, q, lo, up)
    res = backend.solve(q, lo, up)
    assert res.solver_status == "primal infeasible" and res.status == INFEASIBLE and not res.ok


@pytest.mark.parametrize(
    "name, qp_solver",
    # the settings' default back end for every controller; only LTV-QP has a choice of QP back end
    [pytest.param(n, "osqp", id=n + ("-osqp" if n.startswith("ltv") else "")) for n in NAMES]
    + [pytest.param(n, "daqp", id=f"{n}-daqp") for n in NAMES if n.startswith("ltv")],
)
def test_every_step_reports_its_solver_time_within_its_step_time(name, qp_solver):
    """``info["solver_time_s"]`` (the solver's own solve call) is part of the step's time, and the
    closed loop's metrics report it as ``solver_time_ms`` beside ``step_time_ms``; the NMPC's time in the NLP's
    functions, a part of the solver's, as ``function_time_ms``."""
    from sindyc_ev.closed_loop import run_tracking

    settings = MPCSettings(horizon_steps=H, dt_s=DT_S, qp_solver=qp_solver)
    ctrl = _controller(name, _cost(True), settings)
    res = run_tracking(ctrl, MODEL, X1, duration_s=6 * DT_S, progress=False)
    assert len(res.records) == 6
    for rec in res.records:
        assert 0.0 < rec.info["solver_time_s"] <= rec.solve_time_s
    m = res.metrics
    assert set(m["solver_time_ms"]) == {"median", "p95"} and "step_time_ms" in m
    assert 0.0 < m["solver_time_ms"]["median"] <= m["step_time_ms"]["median"]
    assert m["solver_time_ms"]["median"] <= m["solver_time_ms"]["p95"] <= m["step_time_ms"]["max"]
    np.testing.assert_allclose(res.log.view("solver_time_s"), [r.info["solver_time_s"] for r in res.records])
    # the part of the solver's time in the NLP's functions: the NMPC's; the QP controllers have none
    fn = m["function_time_ms"]
    if name == "nmpc":
        assert all(0.0 < r.info["function_time_s"] < r.info["solver_time_s"] for r in res.records)
        assert 0.0 < fn["median"] <= fn["p95"] and fn["median"] < m["solver_time_ms"]["median"]
        np.testing.assert_allclose(res.log.view("function_time_s"), [r.info["function_time_s"] for r in res.records])
    else:
        assert fn == {"median": None, "p95": None}
        assert np.isnan(res.log.view("function_time_s")).all()
