"""The QP controllers' per-step data come from CasADi calls on bound arrays: the vectors
(``SparseQPController._step_vectors``, fused with DAQP's LTI condensing), the record's reading of z
(``_build_solution_call``) and DAQP's decision vector (``DAQPBackend._decision_function``). Each is checked against the numpy formulation it
replaced, written out here as the reference, on every branch (tracked states, linear terms, referenced inputs,
rate terms, measured disturbances, hard bounds in deviation form, soft limits, the window), and on every way a
cost may hand its step data."""

from __future__ import annotations

import dataclasses
from functools import partial

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.control.costs import CostWrapper, Reference, TrackingCost
from sindyc_ev.control.qp import LTVMPC, OSQPMPC
from sindyc_ev.control.qp.daqp_backend import DAQPMPC, DAQPBackend
from sindyc_ev.control.settings import MPCSettings


def reference_vectors(ctrl, x, data):
    """q, l, u of the step, by the numpy formulation of ``SparseQPController._step_vectors`` before it
    became one CasADi function (independent of it: only the controller's index arrays are shared)."""
    cs, lay = ctrl.structure, ctrl.lay
    h, nx, ns = lay.h, lay.nx, cs.n_soft
    if hasattr(ctrl, "_lin_out"):  # LTV: c̃_k from the linearisation
        c = ctrl._lin_out[:, :, -1]
    else:
        c = np.broadcast_to(ctrl._c_gain @ x + ctrl._c_offset, (h, nx))
    xr = x * ctrl._offset_mask
    q = ctrl.q0.copy()
    qs = ctrl._qs
    if qs.size:
        q[nx : lay.n_x].reshape(h, nx)[:, qs] = ctrl._q_coef * (data.state_ref[:, qs] - xr[qs])
    if ctrl._lin_pos.size:
        q[ctrl._lin_pos] += data.state_linear[ctrl._lin_k, ctrl._lin_i] * ctrl._lin_scale
    if ctrl._rs.size:
        q[ctrl._r_ix] += ctrl._r_coef * data.input_ref[:, ctrl._rs]
    if ctrl._rd.size:
        q[ctrl._iu[0, ctrl._rd]] += ctrl._rd_coef * data.u_prev[ctrl._rd]
    lo, up = ctrl.l0.copy(), ctrl.u0.copy()
    lo[:nx] = up[:nx] = (x - xr) / ctrl.x_scale
    if ctrl._dist_rows.size:
        lo[ctrl._dist_rows] = up[ctrl._dist_rows] = data.disturbance / ctrl._dist_scale
    lo[ctrl.r_dyn : ctrl.r_xbox] = up[ctrl.r_dyn : ctrl.r_xbox] = np.asarray(c).ravel()
    hd = ctrl._hd
    if hd.size and not ctrl._hard_static:
        shift = np.tile(xr[hd] / ctrl.x_scale[hd], h)
        lo[ctrl.r_xbox : ctrl.r_ubox] = ctrl._hard_lo - shift
        up[ctrl.r_xbox : ctrl.r_ubox] = ctrl._hard_hi - shift
    if ns:
        si = ctrl._si
        lo[ctrl.r_soft : ctrl.r_soft + ns * h] = ((data.soft_lower - xr[si]) / ctrl.x_scale[si]).T.ravel()
        up[ctrl.r_soft + ns * h : ctrl.r_sig] = ((data.soft_upper - xr[si]) / ctrl.x_scale[si]).T.ravel()
    if cs.window_state is not None:
        iw = cs.window_state
        lo[ctrl.r_win] = (data.window_lower - xr[iw]) / ctrl.x_scale[iw]
        up[ctrl.r_win + 1] = (data.window_upper - xr[iw]) / ctrl.x_scale[iw]
    return q, lo, up


def reference_decision(backend, u, lo, up):
    """The sparse decision vector of DAQP's solution ``u`` by the numpy formulation of
    ``DAQPBackend._decided``'s call before it became one: x̃_0, X = Γ U + g, U, the slacks = the rows'
    violations (the window's at its row's state)."""
    lay, r_win = backend.qp.lay, backend.qp.rows["win"]
    u, states = backend.cond.solution(u)
    z = np.zeros(lay.n)
    z[: lay.nx] = lo[: lay.nx]
    z[lay.nx : lay.n_x] = states
    z[lay.n_x : lay.i_sig_w] = u
    states = z[lay.nx : lay.n_x]
    if backend._soft_rows.size:
        xs = states[backend._soft_state_pos]
        viol = np.maximum(lo[backend._soft_lo_src] - xs, xs - up[backend._soft_up_src])
        z[backend._sig_pos] = np.maximum(viol, 0.0)
    if backend._i_win is not None:
        xw = float(states[backend.cond.row_pos[backend._i_win]])
        z[lay.i_sig_w] = backend._win_scale * max(float(lo[r_win]) - xw, 0.0)
        z[lay.i_sig_w + 1] = backend._win_scale * max(xw - float(up[r_win + 1]), 0.0)
    return z


def _assert_same(got, want):
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.isinf(g), np.isinf(w))
        fin = np.isfinite(w)
        np.testing.assert_allclose(g[fin], w[fin], rtol=1e-13, atol=1e-13)
        np.testing.assert_array_equal(g[~fin], w[~fin])


# -- a toolkit system with every per-step term ---------------------------------------------------------
def _room(x, u, p):
    return [-p["a"] * (x[0] - u[1]) + p["b"] * u[0], x[0] - p["c"] * x[1] ** 3]


ROOM = System(
    "room2",
    [("temp_c", "degC"), ("mass_kg", "kg")],
    [("heat_w", "W")],
    _room,
    {"a": 0.1, "b": 0.01, "c": 0.02},
    input_bounds={"heat_w": (0.0, 250.0)},
    state_bounds={"temp_c": (-20.0, 60.0), "mass_kg": (-50.0, 50.0)},
    enforced_bounds={"mass_kg": (-40.0, 40.0)},
    x0=[20.0, 1.0],
    disturbances=[("t_amb_c", "degC")],
)
T = np.arange(0.0, 30.0 + 1e-9, 0.5)
REF = Reference(
    T,
    {
        "temp_c": 20.0 + np.sin(T),
        "t_amb_c": np.where(T > 5.0, -10.0, 10.0),
        "heat_w": 100.0 + 10 * np.cos(T),
    },
)


class _DeviationForm(CostWrapper):
    """The tracking cost with its QP states in deviation form (as the EV's economic cost has some): the
    hard bounds then move with the measured state every step."""

    def bind(self, model, settings):
        cs = self.cost.bind(model, settings)
        return dataclasses.replace(cs, qp_x_offset=np.ones(model.n_states))

    def data(self, t_s, x, u_prev):
        return self.cost.data(t_s, x, u_prev)


def _tracking(deviation: bool):
    cost = TrackingCost(
        REF,
        weights={"temp_c": 1.0, "heat_w": 1e-4},
        rate_weights={"heat_w": 1e-3},
        limits={"temp_c": (15.0, 25.0)},
    )
    return _DeviationForm(cost) if deviation else cost


#: The controllers whose step vectors are checked: LTV-QP on DAQP computes them in its linearisation's call
#: (fused with the dense condensing here; the least-distance form's on the EV below, where it applies).
CASES = [(OSQPMPC, {}), (DAQPMPC, {}), (LTVMPC, {}), (LTVMPC, {"qp_solver": "daqp"})]


def _settings(kw):
    return MPCSettings(**{"horizon_steps": 6, "dt_s": 0.5, **kw})


@pytest.mark.parametrize("cls, kw", CASES)
@pytest.mark.parametrize("deviation", [False, True])
def test_step_vectors_equal_the_numpy_formulation_on_every_term(cls, kw, deviation):
    ctrl = cls(ROOM, _tracking(deviation), _settings(kw)).setup()
    assert getattr(ctrl, "_vectors_in_lin", False) is ("qp_solver" in kw)  # (the fused path is the one checked)
    assert ctrl._qs.size and ctrl._rs.size and ctrl._rd.size and ctrl._dist_rows.size and ctrl.structure.n_soft
    assert ctrl._hd.size and ctrl._hard_static is not deviation
    rng = np.random.default_rng(1)
    for t_s in (0.0, 4.0, 9.5):
        x = np.array([20.0, 1.0]) + rng.normal(0, 2.0, 2)
        ctrl._u_prev = rng.uniform(0.0, 250.0, 1)
        data = ctrl.cost.data(t_s, x, ctrl._u_prev)
        if isinstance(ctrl, LTVMPC):
            ctrl._reference(x, data)
            np.multiply(x, ctrl._offset_mask, out=ctrl._lin_xr)
            if not ctrl._vectors_in_lin:
                ctrl._lin()
        got = [v.copy() for v in ctrl._step_vectors(x, data)]
        _assert_same(got, reference_vectors(ctrl, x, data))


@pytest.fixture(scope="module")
def ev_case():
    from sindyc_ev.ev.cycles import load_cycle
    from sindyc_ev.ev.economic import EconomicCost
    from sindyc_ev.ev.experiments import make_road, plan_trip
    from sindyc_ev.ev.models import make_model

    plant = make_model("general")
    cyc = load_cycle("ftp75").head(80)
    plan = plan_trip(plant, cyc).to_trajectory()
    return plant, plan, (lambda: EconomicCost(plan, make_road(cyc, None)))


_GCC = __import__("shutil").which("gcc") is not None


@pytest.mark.parametrize(
    "cls, kw",
    [
        (OSQPMPC, {}),
        (DAQPMPC, {}),
        pytest.param(DAQPMPC, {"jit": True}, marks=pytest.mark.skipif(not _GCC, reason="jit needs a C compiler")),
        (LTVMPC, {"qp_solver": "daqp", "horizon_steps": 30}),
    ],
    ids=["qp-osqp", "qp-daqp", "qp-daqp-jit", "ltv-daqp"],
)
def test_ev_step_vectors_and_daqp_condensing_equal_the_numpy_path(ev_case, cls, kw):
    """On the EV's economic cost (soft limits, the distance window, a linear term), the fused call's q, l, u
    and, for DAQP, its f, bounds and free response equal the numpy path: the reference vectors above fed
    to the back end's own numpy condensing (LTV-QP: its vectors from the linearisation's call, fused with
    the least-distance form's recursion at 30 stages; ``qp-daqp`` with ``jit``: its products with Γ, f's and the
    decision vector's X, in the compiled calls, the window's stage moving among the steps)."""
    plant, plan, cost = ev_case
    ctrl = cls(plant, cost(), MPCSettings(**{"horizon_steps": 20, **kw})).setup()
    cs = ctrl.structure
    if cls is LTVMPC:
        assert ctrl._vectors_in_lin and type(ctrl.solver.cond).__name__ == "LDPHorizonQP"
    assert cs.n_soft and cs.window_state is not None and ctrl._lin_pos.size
    if cls is DAQPMPC:
        assert ctrl.solver._fused and ctrl.solver._compiled_products == bool(kw.get("jit"))
        ref = DAQPBackend(ctrl.settings.max_iter, lti=True)  # the numpy path: no vectors_upstream
        ref._formulate(ctrl.sparse_qp())
        ref.cond.set_dynamics(ctrl._a_scaled, ctrl._b_scaled)
        ref.cond.set_lti(ctrl._a_scaled[0])
    active = np.zeros(ctrl.lay.n - ctrl.lay.i_sig_w, dtype=bool)
    for k in (5, 30, 70, 79):  # 70 and 79: the window's stage moves near the trip's end (stages 10, 1)
        x, t_s = plan.states[k], float(plan.time_s[k])
        data = ctrl.cost.data(t_s, x, ctrl._u_prev)
        if cls is LTVMPC:  # (the linearisation's trajectory first: the call linearises, then forms the vectors)
            ctrl._reference(x, data)
            np.multiply(x, ctrl._offset_mask, out=ctrl._lin_xr)
        got = [v.copy() for v in ctrl._step_vectors(x, data)]
        want = reference_vectors(ctrl, x, data)
        if cls is LTVMPC:  # the decision vector's call on the least-distance form (its X from the recursion)
            b = ctrl.solver
            b.cond.set_row_state(b._i_win, int(data.window_stage), cs.window_state)
            b._stage_in[0] = data.window_stage
            v = np.random.default_rng(k).normal(0.0, 3.0, b.cond.n_u)
            z = b._decided(v).copy()
            _assert_same([z], [reference_decision(b, v, *want[1:])])
        if cls is not DAQPMPC:
            _assert_same(got, want)
            continue
        _assert_same(got, want)
        b = ctrl.solver
        if b._f_parts is not None:  # (interpreted, f's product with Γ is numpy's, after the call: DAQPBackend.solve)
            b._product_f()
        if ref._i_win is not None:
            ref.cond.set_row_state(ref._i_win, int(data.window_stage), cs.window_state)
        ref._dynamics(want[1])
        ref._vectors(*want)
        _assert_same([b.cond.f, b._bl, b._bu, b.cond.g], [ref.cond.f, ref._bl, ref._bu, ref.cond.g])
        # the decision vector's call (X by numpy, slacks and window slacks by SX) against the numpy one
        b.cond.set_row_state(b._i_win, int(data.window_stage), cs.window_state)
        b._stage_in[0] = data.window_stage
        full_drive, full_brake = np.zeros((2, b.cond.n_u))
        full_drive[0::2] = full_brake[1::2] = 15.0  # (scaled: the box's 15 kN on f_acc, on f_brake)
        for u in (np.random.default_rng(k).uniform(0.0, 15.0, b.cond.n_u), full_drive, full_brake):
            z = b._decided(u).copy()
            _assert_same([z], [reference_decision(ref, u, *want[1:])])  # (g by SX and by numpy: to rounding)
            active |= z[b.qp.lay.i_sig_w :] > 0
    if cls is DAQPMPC:  # both window slacks and the speed band's were active: each rule is exercised (SOC's cannot)
        assert active[:2].all() and active[2 : 2 + ctrl.lay.h].any()


@pytest.mark.skipif(not _GCC, reason="jit needs a C compiler")
def test_compiled_step_call_gives_the_same_closed_loop(ev_case):
    """``MPCSettings(jit=True)`` compiles qp-daqp's per-step calls (``-ffp-contract=off``), the products with Γ in
    them (numpy's interpreted): the same inputs and predictions to rounding over a stretch of closed loop, and the
    same numbers of DAQP iterations."""
    plant, plan, cost = ev_case
    ctrls = [DAQPMPC(plant, cost(), MPCSettings(horizon_steps=20, jit=j)).setup() for j in (False, True)]
    assert not ctrls[0].solver._compiled_products and ctrls[1].solver._compiled_products
    x = plan.states[0].copy()
    for k in range(40):
        (u0, r0), (u1, r1) = (c.step(x, float(plan.time_s[k])) for c in ctrls)
        assert r0.success and r1.success and r0.iterations == r1.iterations
        np.testing.assert_allclose(u1, u0, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(r1.predicted_states, r0.predicted_states, rtol=1e-12, atol=1e-9)
        x = r0.predicted_states[1]


@pytest.mark.skipif(not _GCC, reason="jit needs a C compiler")
@pytest.mark.parametrize(
    "cls, kw, libraries",
    [
        (OSQPMPC, {}, {"qp_step_vectors", "qp_solution"}),
        (DAQPMPC, {}, {"qp_step_vectors", "daqp_decision"}),  # (both fused: the back end's condensing, the record)
        (LTVMPC, {}, {"ltv_lin", "qp_step_vectors", "qp_solution"}),
        (LTVMPC, {"qp_solver": "daqp"}, {"ltv_lin_condense", "daqp_decision"}),
    ],
    ids=["qp-osqp", "qp-daqp", "ltv-osqp", "ltv-daqp"],
)
def test_jit_compiles_the_calls_a_step_uses_and_none_a_back_end_supersedes(
    cls, kw, libraries, ev_case, tmp_path, monkeypatch
):
    """With ``jit`` every call a step makes is compiled, and only those: a call the back end replaces by one of its
    own (DAQP's fused condensing, its decision vector that also reads the record, LTV's linearisation fused with the
    condensing) is never compiled. Counted as the libraries written into an empty cache; the compiled controller
    steps as the interpreted one does, bit for bit (qp-daqp to rounding; the LTI ones on the EV, where their steps succeed; LTV-QP on
    the room model, at 6 stages, so that the fused call compiles in a second)."""
    import ctypes

    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path))
    if cls is LTVMPC:
        make = lambda jit: cls(ROOM, _tracking(False), _settings({**kw, "jit": jit})).setup()  # noqa: E731
        points = [(np.array(x), 0.5 * k) for k, x in enumerate(([21.0, 0.5], [19.0, 1.5], [22.5, 0.0]))]
    else:
        plant, plan, cost = ev_case
        make = lambda jit: cls(plant, cost(), MPCSettings(horizon_steps=20, jit=jit)).setup()  # noqa: E731
        points = [(plan.states[k], float(plan.time_s[k])) for k in (3, 4, 5)]
    ctrl = make(True)
    calls = [ctrl._vector_call, ctrl._lin] if cls is LTVMPC else [ctrl._vector_call]
    calls.append(ctrl.solver._decide if isinstance(ctrl.solver, DAQPBackend) else ctrl._solution_call)
    for c in calls:  # compiled: an external, or the map of one (LTV's per-stage linearisation)
        assert c.f.is_a("External") or (c.f.name() == "ltv_lin_map" and not kw), c.f.name()
    names = ("qp_step_vectors", "qp_solution", "daqp_decision", "ltv_lin", "ltv_lin_condense")
    built = [n for lib in tmp_path.rglob("*.so") for n in names if hasattr(ctypes.CDLL(str(lib)), n)]
    assert sorted(built) == sorted(libraries)  # (each once)
    plain = make(False)
    # (qp-daqp's compiled calls also form its products with Γ, numpy's interpreted: the same to rounding)
    same = (
        np.testing.assert_array_equal
        if cls is not DAQPMPC
        else partial(np.testing.assert_allclose, rtol=1e-12, atol=1e-9)
    )
    for x, t_s in points:
        (u0, r0), (u1, r1) = (c.step(x, t_s) for c in (ctrl, plain))
        assert r0.success and r1.success
        same(u0, u1)
        same(r0.predicted_states, r1.predicted_states)


@pytest.mark.parametrize("cls", [OSQPMPC, DAQPMPC, LTVMPC])
def test_record_from_the_solution_call_equals_the_numpy_unpacking(cls):
    """The record's predictions, first input (clipped to its box) and largest slacks from one call on z, against
    numpy on the same z; a z with a NaN or an infinity is a failed step whatever the solver's status."""
    from sindyc_ev.control.qp.backend import SOLVED, QPResult

    ctrl = cls(ROOM, _tracking(True), MPCSettings(horizon_steps=6, dt_s=0.5)).setup()
    cs, lay = ctrl.structure, ctrl.lay
    rng = np.random.default_rng(3)
    x = np.array([21.0, 0.5])
    z = rng.normal(0.0, 3.0, lay.n)
    u, rec = ctrl._record(1.0, 0.0, QPResult(SOLVED, "solved", 4, z.copy(), 1e-5), x)
    assert rec.success and rec.iterations == 4 and rec.status == "solved"
    x_ref = x * ctrl._offset_mask
    states = x_ref + z[: lay.n_x].reshape(lay.h + 1, lay.nx) * ctrl.x_scale
    inputs = z[lay.n_x : lay.i_sig_w].reshape(lay.h, lay.nu) * ctrl.u_scale
    np.testing.assert_allclose(rec.predicted_states, states, rtol=1e-15)
    np.testing.assert_allclose(rec.predicted_inputs, inputs, rtol=1e-15)
    np.testing.assert_allclose(u, np.clip(inputs[0], cs.input_lower, cs.input_upper), rtol=1e-15)
    slack = z[lay.i_sig_s :].reshape(cs.n_soft, lay.h).max(axis=1) * ctrl.x_scale[ctrl._si]
    assert list(rec.info["slack_max"].values()) == pytest.approx(slack.tolist(), rel=1e-15)
    assert rec.info["window_slack"] == []
    states_kept = rec.predicted_states.copy()
    for bad in (np.nan, np.inf, -np.inf):
        zb = z.copy()
        zb[lay.n - 1] = bad
        u, rec_b = ctrl._record(1.5, 0.0, QPResult(SOLVED, "solved", 4, zb, 1e-5), x)
        assert u is None and not rec_b.success and np.isnan(rec_b.predicted_states).all()
    np.testing.assert_array_equal(rec.predicted_states, states_kept)  # a record keeps its own arrays


@pytest.mark.parametrize(
    "kw", [{}, {"qp_solver": "daqp"}, {"qp_solver": "daqp", "horizon_steps": 30}], ids=["qp-daqp", "ltv", "ltv-ldp"]
)
def test_daqp_record_read_in_the_decision_call_equals_its_own_reading(ev_case, kw):
    """On DAQP the decision vector's call also reads the record (``_fuse_solution``): the same record, bit for bit,
    as the record's own call on a copy of z; a NaN in DAQP's solution is a failed step."""
    from sindyc_ev.control.qp.backend import SOLVED, QPResult

    plant, plan, cost = ev_case
    cls = DAQPMPC if not kw else LTVMPC
    ctrl = cls(plant, cost(), MPCSettings(**{"horizon_steps": 20, **kw})).setup()
    b = ctrl.solver
    for k in (3, 40, 77):
        x, t_s = plan.states[k], float(plan.time_s[k])
        a, bb, q, lo, up = ctrl._step_data(x, t_s)
        res = b.solve(q, lo, up, *((a, bb) if cls is LTVMPC else ()))
        assert res.z is ctrl._z_in  # (the record's own array: read by the decision vector's call)
        u, rec = ctrl._record(t_s, 0.0, res, x)
        u2, rec2 = ctrl._record(t_s, 0.0, QPResult(SOLVED, res.solver_status, res.iterations, res.z.copy(), 0.0), x)
        assert rec.success and rec2.success
        np.testing.assert_array_equal(u, u2)
        np.testing.assert_array_equal(rec.predicted_states, rec2.predicted_states)
        np.testing.assert_array_equal(rec.predicted_inputs, rec2.predicted_inputs)
        assert rec.info == {**rec2.info, "solver_time_s": rec.info["solver_time_s"]}
    w = np.zeros(b.cond.n_u)
    w[1] = np.nan
    z = b._decided(w)
    u, rec = ctrl._record(t_s, 0.0, QPResult(SOLVED, "optimal", 1, z, 0.0), x)
    assert u is None and not rec.success and np.isnan(rec.predicted_states).all()


class _Handing(CostWrapper):
    """The tracking cost's step data handed over as the same arrays every step (filled in place), as strided
    views, or as fresh arrays: the step call reads the first in place and copies the others."""

    def __init__(self, cost, mode):
        super().__init__(cost)
        self.mode, self._kept = mode, {}

    def bind(self, model, settings):
        return self.cost.bind(model, settings)

    def data(self, t_s, x, u_prev):
        d = self.cost.data(t_s, x, u_prev)
        out = {}
        for name in ("state_ref", "state_linear", "input_ref", "soft_lower", "soft_upper", "disturbance"):
            a = np.asarray(getattr(d, name), dtype=float)
            if self.mode == "same":
                kept = self._kept.setdefault(name, np.empty_like(a))
                kept[...] = a
                out[name] = kept
            elif self.mode == "strided":
                wide = np.empty((a.shape[0], 2 * a.shape[1]))
                wide[:, ::2] = a
                out[name] = wide[:, ::2]
            else:
                out[name] = a.copy()
        return dataclasses.replace(d, **out)


@pytest.mark.parametrize("cls, kw", CASES[:1] + CASES[3:4])
@pytest.mark.parametrize("modes", [("same",), ("strided",), ("fresh",), ("same", "strided", "fresh", "same")])
def test_step_vectors_read_every_way_a_cost_hands_its_data(modes, cls, kw):
    ctrl = cls(ROOM, _Handing(_tracking(False), modes[0]), _settings(kw)).setup()
    rng = np.random.default_rng(2)
    for k in range(8):
        ctrl.cost.mode = modes[k % len(modes)]
        x = np.array([20.0, 1.0]) + rng.normal(0, 2.0, 2)
        data = ctrl.cost.data(0.5 * k, x, ctrl._u_prev)
        if isinstance(ctrl, LTVMPC):
            ctrl._reference(x, data)
            np.multiply(x, ctrl._offset_mask, out=ctrl._lin_xr)
        got = [v.copy() for v in ctrl._step_vectors(x, data)]
        _assert_same(got, reference_vectors(ctrl, x, data))
