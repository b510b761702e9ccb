"""DAQP back end: the sparse QP condensed onto the inputs and solved by DAQP (dual active set)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from sindyc_ev.control.casadi_eval import BufferedCall, casadi_function
from sindyc_ev.control.condensed import CondensedHorizonQP, LDPHorizonQP, casadi_condensing, riccati_applicable
from sindyc_ev.control.qp.assembly import SparseQPController
from sindyc_ev.control.qp.backend import INFEASIBLE, ITERATION_LIMIT, SOLVED, SOLVER_ERROR, QPResult
from sindyc_ev.control.qp.lti import LTIModel
from sindyc_ev.errors import ControllerError

__all__ = [
    "DAQPBackend",
    "DAQPMPC",
    "DAQP_STATUS",
    "STATUS_MAP",
    "DAQP_LDP_MIN_HORIZON",
    "DAQP_COMPILED_PRODUCTS_MAX_NNZ",
]

#: DAQP's exit flags (https://darnstrom.github.io/daqp/parameters): > 0 a solution, < 0 none.
DAQP_STATUS = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial working set",
    -7: "time limit",
    -8: "unsupported",
}
#: Exit flags whose solution is used (2: optimal with a soft row violated, the exact-penalty case).
DAQP_ACCEPTED = (1, 2)
_DAQP_ACTIVE, _DAQP_LOWER, _DAQP_SOFT = 1, 2, 8  # bits of DAQP's constraint ``sense``
#: Reciprocal quadratic weight ρ of the soft-limit rows. DAQP's soft penalty is w·s + s²/(2ρ); the
#: sparse QP's limit slacks cost ρ_L1·σ only (ρ = ∞). At 1e8 a violation s adds s/ρ to the marginal
#: cost w ≥ 1 of the penalty: the solutions agree to the solvers' tolerances (measured against the
#: exact QP, benchmarks/bench_qp.py), and s = 0 exactly wherever the limit can be kept.
DAQP_SOFT_RHO = 1e8
#: DAQP iteration limit per step, per ``MPCSettings.max_iter`` (an active-set iteration adds or
#: removes one constraint; a cold start at H = 80 takes a few hundred).
DAQP_ITER_PER_MAX_ITER = 10
#: LTV: the horizon from which DAQP gets the Riccati least-distance form (:class:`~.condensed.LDPHorizonQP`)
#: instead of the condensed Hessian, which DAQP factorises itself (O(H³) per step, but fewer Python-level
#: operations). Measured interleaved on FTP-75 (whole step against today's): 0.39 against 0.42 at H = 10,
#: 0.43 against 0.44 at H = 20 for the dense Hessian; 0.48 against 0.49 at H = 30, 0.28 against 0.66 at
#: H = 40 and 1.07 against 1.6 at H = 80 for the least-distance form.
DAQP_LDP_MIN_HORIZON = 25
#: LTI with ``jit``: the products with Γ (f's, and the predicted X of the decision vector) are compiled into the
#: step's calls while Γ has at most this many nonzeros. Beyond, their unrolled code outgrows the instruction cache
#: and numpy's product is the faster one (the measurements in ``docs/control.md``); interpreted, they are numpy's.
DAQP_COMPILED_PRODUCTS_MAX_NNZ = 10_000

#: DAQP's exit flags onto the shared statuses (2 is optimal with a soft row violated: the
#: exact-penalty case, a solution).
STATUS_MAP = {
    1: SOLVED,
    2: SOLVED,
    -1: INFEASIBLE,
    -2: SOLVER_ERROR,
    -3: INFEASIBLE,
    -4: ITERATION_LIMIT,
    -5: SOLVER_ERROR,
    -6: SOLVER_ERROR,
    -7: ITERATION_LIMIT,
    -8: SOLVER_ERROR,
}


def _const(m):
    """A constant matrix for SX products, without its zero entries (no instructions for them)."""
    import casadi as ca

    return ca.sparsify(ca.DM(np.ascontiguousarray(m)))


class DAQPBackend:
    """The controllers' sparse QP condensed onto its inputs and solved by DAQP (dual active set).

    Built from the sparse QP (:class:`~.assembly.SparseQP`: its layout, ``P``, ``q0`` and row
    offsets) and the rows' bounds of every step, so that both solve the same problem: the input
    box becomes DAQP's simple bounds; every row on a state (hard bounds, soft limits, the distance
    window) a dense row of Γ (:class:`~sindyc_ev.control.condensed.CondensedHorizonQP`) with its
    bounds shifted by the free response. A soft limit's pair of rows with their shared slack (x + σ ≥ lo,
    x − σ ≤ hi, σ ≥ 0 at cost ρ σ) is one DAQP soft row with linear weight ρ on both sides
    (quadratic weight 1/:data:`DAQP_SOFT_RHO`); the window's two slacks (linear and quadratic
    cost) one soft row with the same linear and quadratic weights. The slacks of the returned
    decision vector are the rows' violations, as at the sparse QP's optimum.

    Each solve starts from the previous solve's working set, which DAQP keeps in its workspace
    (measured on FTP-75: 5 iterations median, against 14 when the working set is shifted by one
    stage through ``sense`` — presumably as DAQP then factorises it from scratch — and 56 from cold); after
    a failure the next solve starts from an empty working set.

    Parameters
    ----------
    max_iter : int
        :class:`~sindyc_ev.control.settings.MPCSettings` ``max_iter`` (DAQP's limit is
        :data:`DAQP_ITER_PER_MAX_ITER` times it).
    lti : bool
        Γ and the free-response maps are computed once (:meth:`setup`); otherwise
        :meth:`solve` takes the stage matrices of each step.
    stage_blocks : ndarray (H, nx, nx + nu + 1), optional
        LTV: the array the controller writes ``[Ã_k | B̃_k | c̃_k]`` into at every step. From
        :data:`DAQP_LDP_MIN_HORIZON` stages on, the QP is given to DAQP in least-distance form
        (:class:`~sindyc_ev.control.condensed.LDPHorizonQP`: a Riccati recursion on the stage
        blocks, one CasADi call; DAQP's Hessian is the identity and its input box general rows);
        below, Γ and g are computed by :func:`~sindyc_ev.control.condensed.casadi_condensing` on
        bound buffers and DAQP factorises the condensed Hessian (otherwise the numpy stage recursion).
    condense_upstream : callable, optional
        LTV: ``condense_upstream(cond)`` lets the controller's own per-step call (fused with its
        linearisation, see :meth:`~sindyc_ev.control.qp.ltv.LTVMPC._fuse_condensing`) write the condensing
        into the arrays of ``cond``: Γᵀ and g of a :class:`~sindyc_ev.control.condensed.CondensedHorizonQP`
        (the dense path), or the Riccati recursion's outputs of an
        :class:`~sindyc_ev.control.condensed.LDPHorizonQP` (``riccati_outputs``); True if it does, then
        the back end only forms the Hessian and the rows from them.
    vectors_upstream : callable, optional
        LTI: ``vectors_upstream(fuse, inputs, outputs)`` lets the controller's per-step call (its q, l, u,
        :meth:`~sindyc_ev.control.qp.assembly.SparseQPController._fuse_vectors`) also compute what
        :meth:`_lti_condensing` gives (g, f or its two parts, and DAQP's bounds) into this back end's arrays; True if it
        does. The l and u the back end is then given every step are the controller's own arrays.
    solution_upstream : callable, optional
        ``solution_upstream(name, inputs, z, arrays)`` lets the controller read its record from the decision
        vector in the same call that forms it (:meth:`~sindyc_ev.control.qp.assembly.SparseQPController._fuse_solution`):
        it returns that call and the array it writes z into.
    jit : bool, default=False
        The back end's own per-step call (the decision vector's, :meth:`_decision_function`) compiled; LTI, with
        ``vectors_upstream``, the products with Γ (f's and the predicted X) then inside the compiled calls up to
        :data:`DAQP_COMPILED_PRODUCTS_MAX_NNZ` nonzeros of Γ (numpy's otherwise: the same numbers to rounding).
    """

    name = "daqp"
    _decide: BufferedCall  # the decision vector's call (setup)

    def __init__(
        self,
        max_iter: int,
        lti: bool,
        stage_blocks=None,
        condense_upstream=None,
        vectors_upstream=None,
        solution_upstream=None,
        jit=False,
    ):
        self.max_iter, self.lti, self._stage_blocks, self.jit = max_iter, lti, stage_blocks, jit
        self._condense_upstream = condense_upstream
        self._vectors_upstream = vectors_upstream
        self._solution_upstream = solution_upstream
        self.model: Any = None  # the daqp.Model of setup() (daqp ships no type information)
        self.time_limit_s = 0.0  # DAQP's time_limit (0: none)

    def set_time_limit(self, seconds: float | None) -> None:
        """DAQP's ``time_limit`` (a step budget; None: none)."""
        self.time_limit_s = 0.0 if seconds is None else float(seconds)
        if self.model is not None:
            self.model.settings = {"time_limit": self.time_limit_s}

    def _formulate(self, qp) -> None:
        """DAQP's rows, bounds' sources and soft weights from the sparse QP ``qp``."""
        self.qp = qp
        lay, h, rw = qp.lay, qp.lay.h, qp.rows
        nx, nu = lay.nx, lay.nu
        pmat = qp.P.tocsr()
        pd = pmat.diagonal()
        off = (pmat - sp.diags(pd)).tocsr()
        if off[: lay.n_x].nnz or off[:, : lay.n_x].nnz or off[lay.i_sig_w :].nnz:
            raise ControllerError("DAQP back end: the QP's Hessian must be diagonal outside its input block")
        rows, lo_src, up_src, w_lo, w_up, rho_lo, rho_up, soft = [], [], [], [], [], [], [], []
        n_u = lay.n_u
        lo_src += list(range(rw["ubox"], rw["ubox"] + n_u))  # simple bounds: the input box, as U
        up_src += lo_src
        w_lo += [0.0] * n_u
        w_up += [0.0] * n_u
        rho_lo += [0.0] * n_u
        rho_up += [0.0] * n_u
        soft += [False] * n_u

        def add(stage, state, lo_row, up_row, wl=0.0, wu=0.0, rl=0.0, ru=0.0, is_soft=False):
            rows.append((stage, state))
            lo_src.append(lo_row)
            up_src.append(up_row)
            w_lo.append(wl)
            w_up.append(wu)
            rho_lo.append(rl)
            rho_up.append(ru)
            soft.append(is_soft)

        n_hard = len(qp.hard_states)
        for k in range(1, h + 1):
            for j, i in enumerate(qp.hard_states):
                r = rw["xbox"] + (k - 1) * n_hard + j
                add(k, i, r, r)
        ns = len(qp.soft_states)
        sig_pos, soft_rows = [], []
        for n, i in enumerate(qp.soft_states):
            for k in range(1, h + 1):
                wgt = float(qp.q0[lay.sig(n, k)])
                soft_rows.append(len(rows))
                add(
                    k,
                    i,
                    rw["soft"] + n * h + k - 1,
                    rw["soft"] + ns * h + n * h + k - 1,
                    wgt,
                    wgt,
                    DAQP_SOFT_RHO,
                    DAQP_SOFT_RHO,
                    True,
                )
                sig_pos.append(lay.sig(n, k))
        self._i_win = None
        if qp.window_state is not None:
            iw, sw, jw = qp.window_state, qp.window_scale, lay.i_sig_w
            # σ = sw · s for a violation s of the row in scaled units: w = q0 sw, 1/ρ = P sw²
            rl, ru = (1.0 / (pd[jw + d] * sw**2) if pd[jw + d] > 0 else DAQP_SOFT_RHO for d in (0, 1))
            self._i_win = len(rows)
            add(
                qp.window_stage,
                iw,
                rw["win"],
                rw["win"] + 1,
                float(qp.q0[jw]) * sw,
                float(qp.q0[jw + 1]) * sw,
                rl,
                ru,
                True,
            )
            self._win_scale = float(sw)
        self._soft_rows = np.asarray(soft_rows, dtype=np.int64)
        self._sig_pos = np.asarray(sig_pos, dtype=np.int64)
        self._lo_src = np.asarray(lo_src, dtype=np.int64)
        self._up_src = np.asarray(up_src, dtype=np.int64)
        self._weights = tuple(np.asarray(v, dtype=float) for v in (rho_lo, rho_up, w_lo, w_up))
        self._base_sense = np.where(np.asarray(soft), _DAQP_SOFT, 0).astype(np.intc)
        self._weights_xu = (
            pd[nx : lay.n_x].reshape(h, nx),
            pmat[lay.n_x : lay.i_sig_w, lay.n_x : lay.i_sig_w].toarray(),
        )
        self._row_states = rows
        self.cond: CondensedHorizonQP | LDPHorizonQP = CondensedHorizonQP(nx, nu, h, *self._weights_xu, rows)
        m = self._lo_src.size
        self._bl, self._bu = np.empty(m), np.empty(m)
        self._soft_state_pos = self.cond.row_pos[self._soft_rows]  # soft rows never move
        self._soft_lo_src = self._lo_src[n_u + self._soft_rows]
        self._soft_up_src = self._up_src[n_u + self._soft_rows]
        self._z = np.zeros(lay.n)
        self._cold = True
        self._condense: BufferedCall | None = None
        self._upstream = False  # Γ and g written by the controller's own call (condense_upstream)
        self._fused = False  # LTI: g, f and the bounds written by the controller's call (vectors_upstream)
        self._f_parts: np.ndarray | None = None  # LTI, fused, numpy's products: [P_xx g + q_x, q_u] from the call
        self._ldp = False
        self._compiled_products = False  # LTI, jit: the products with Γ inside the compiled calls

    def _ldp_possible(self) -> bool:
        """Whether to use the least-distance form: from :data:`DAQP_LDP_MIN_HORIZON` stages on, where
        the Riccati recursion applies (:func:`~.condensed.riccati_applicable`)."""
        lay = self.qp.lay
        return lay.h >= DAQP_LDP_MIN_HORIZON and riccati_applicable(self._weights_xu[1], lay.h, lay.nu)

    # -- per step ------------------------------------------------------------------------
    def _vectors(self, q, lo, up) -> None:
        """f, and the bounds of the simple bounds and of the dense rows, from the sparse q, l, u."""
        lay, n_u = self.qp.lay, self.cond.n_u
        self.cond.linear_term(q[lay.nx : lay.n_x], q[lay.n_x : lay.i_sig_w])
        np.take(lo, self._lo_src, out=self._bl)
        np.take(up, self._up_src, out=self._bu)
        self.cond.shift_bounds(self._bl[n_u:], self._bu[n_u:])

    def _dynamics(self, lo, a=None, b=None) -> None:
        cond, lay, r_dyn = self.cond, self.qp.lay, self.qp.rows["dyn"]
        nx = lay.nx
        if a is None:
            assert isinstance(cond, CondensedHorizonQP)  # (LTI: never the least-distance form)
            cond.set_free_response_lti(lo[:nx], lo[r_dyn : r_dyn + nx])
        elif self._ldp:  # the least-distance form from the stage blocks (the Riccati recursion's outputs)
            assert isinstance(cond, LDPHorizonQP)  # (setup() sets both)
            cond.update(recursion=not self._upstream)
        elif self._upstream or self._condense is not None:  # Γ and g straight into the condensed QP's arrays
            assert isinstance(cond, CondensedHorizonQP)
            if self._condense is not None:
                self._condense()
            cond.from_gamma()
        else:
            assert isinstance(cond, CondensedHorizonQP)
            cond.set_dynamics(a, b)
            cond.set_free_response(a, lo[r_dyn : self.qp.rows["xbox"]].reshape(lay.h, nx), lo[:nx])

    def _lti_condensing(self, q, lo, up, win):
        """f (``_compiled_products``; otherwise its two parts), the bounds and g of the LTI condensed QP as SX of the
        sparse q, l, u and the window's
        ``[lower, upper, stage]`` (what :meth:`_dynamics` and :meth:`_vectors` compute), for the
        controller's per-step call (``vectors_upstream``)."""
        import casadi as ca

        cond, lay, r_dyn = self.cond, self.qp.lay, self.qp.rows["dyn"]
        assert isinstance(cond, CondensedHorizonQP)  # (LTI)
        nx, n_u = lay.nx, cond.n_u
        g = ca.mtimes(_const(cond._phi), lo[:nx]) + ca.mtimes(_const(cond._s), lo[r_dyn : r_dyn + nx])
        f_x = ca.DM(cond._w) * g + q[nx : lay.n_x]
        if self._compiled_products:  # f = Γᵀ (P_xx g + q_x) + q_u in the (compiled) call
            f = ca.mtimes(_const(cond.gamma.T), f_x) + q[lay.n_x : lay.i_sig_w]
        else:  # f's two parts, P_xx g + q_x and q_u: its product with Γ is numpy's, after the call (_product_f)
            f = ca.vertcat(f_x, q[lay.n_x : lay.i_sig_w])
        g_rows = [g[int(p)] for p in cond.row_pos]
        if self._i_win is not None:  # the window row reads its state at the step's stage (win[2], 1 … H)
            iw = self.qp.window_state
            g_rows[self._i_win] = sum(ca.if_else(win[2] == k, g[(k - 1) * nx + iw], 0.0) for k in range(1, lay.h + 1))
        shift = ca.vertcat(*g_rows)
        lo_src, up_src = self._lo_src.tolist(), self._up_src.tolist()
        bl = ca.vertcat(lo[lo_src[:n_u]], lo[lo_src[n_u:]] - shift)
        bu = ca.vertcat(up[up_src[:n_u]], up[up_src[n_u:]] - shift)
        return f, bu, bl, g

    def setup(self, qp, amat, q, lo, up, a, b) -> None:
        """Γ, the Hessian and DAQP's workspace on the first step's QP (``amat`` is not used: the
        rows are built from ``qp`` and the stage matrices ``a``, ``b``)."""
        import daqp

        self._formulate(qp)
        cond, lay = self.cond, qp.lay
        assert isinstance(cond, CondensedHorizonQP)  # (_formulate's; the least-distance form comes below)
        cond.set_dynamics(a, b)
        if self.lti:
            cond.set_lti(a[0])
            if self._vectors_upstream is not None:
                # f = (P_xx g + q_x) Γ + q_u: compiled, in the call (_compiled_products); interpreted (an SX product
                # then costs more) or beyond DAQP_COMPILED_PRODUCTS_MAX_NNZ, the call writes its two parts and
                # numpy's product (BLAS) forms it
                self._compiled_products = bool(
                    self.jit and np.count_nonzero(cond.gamma) <= DAQP_COMPILED_PRODUCTS_MAX_NNZ
                )
                f_out = cond.f
                if not self._compiled_products:
                    f_out = self._f_parts = np.zeros(cond.g.size + cond.n_u)
                    self._f_x, self._f_u = self._f_parts[: cond.g.size], self._f_parts[cond.g.size :]
                self._fused = self._vectors_upstream(self._lti_condensing, [], [f_out, self._bu, self._bl, cond.g])
                if self._f_parts is not None:
                    self._product_f()
        elif self._stage_blocks is not None and self._ldp_possible():
            # lo[:nx] is x̃_0 of the step's vectors, written in place every step (_step_buffers)
            self.cond = cond = LDPHorizonQP(
                lay.nx, lay.nu, lay.h, *self._weights_xu, self._row_states, self._stage_blocks, lo[: lay.nx]
            )
            self._ldp = True
            self._upstream = self._condense_upstream is not None and self._condense_upstream(cond)
        elif self._stage_blocks is not None and self._condense_upstream is not None and self._condense_upstream(cond):
            self._upstream = True
        elif self._stage_blocks is not None:
            fn = casadi_condensing(lay.h, lay.nx, lay.nu)
            self._condense = BufferedCall(fn, [self._stage_blocks, lo[: lay.nx]], [cond.gamma, cond.g])
        if not self._fused:
            self._dynamics(lo, None if self.lti else a, b)
            self._vectors(q, lo, up)
        # the decision vector's call on the final condensed QP's arrays (l and u: the step's, bound here)
        self._u_in, self._stage_in = np.zeros(cond.n_u), np.array([float(qp.window_stage)])
        d_in, d_out = self._decision_function()
        d_arrays = [self._u_in, cond.g if self._compiled_products else cond.states, lo, up, self._stage_in]
        if self._solution_upstream is not None:  # z and the controller's record of it in one call
            self._decide, self._z = self._solution_upstream("daqp_decision", d_in, d_out[0], d_arrays)
        else:
            self._decide = BufferedCall(casadi_function("daqp_decision", d_in, d_out, self.jit), d_arrays, [self._z])
        self._step_update = {"f": cond.f, "bupper": self._bu, "blower": self._bl}
        self.model = daqp.Model()
        self.model.settings = {"iter_limit": DAQP_ITER_PER_MAX_ITER * self.max_iter, "time_limit": self.time_limit_s}
        flag = self.model.setup(cond.hessian, cond.f, cond.rows, self._bu, self._bl, self._base_sense.copy())
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise ControllerError(f"DAQP setup failed: {DAQP_STATUS.get(flag, f'exit flag {flag}')}")
        self.model.soft_weights(*self._weights)

    def solve(self, q, lo, up, a=None, b=None, window_stage=None):
        """Solve the step's QP (sparse q, l, u; LTV: its stage matrices a, b; the window's new
        stage if it moved); ``z`` of the result is the sparse decision vector (None on failure)."""
        cond = self.cond
        structural = a is not None
        if not self._fused:
            self._dynamics(lo, a, b)
        if window_stage is not None and self._i_win is not None:
            cond.set_row_state(self._i_win, window_stage, self.qp.window_state)
            self._stage_in[0] = window_stage
            structural = True
        if not self._fused:
            self._vectors(q, lo, up)
        elif self._f_parts is not None:
            self._product_f()
        data = self._step_update  # (f and the bounds: the same arrays every step)
        if structural or self._cold:
            data = dict(data)
            if structural:  # (the least-distance form's Hessian is the identity throughout)
                data.update(A=cond.rows) if self._ldp else data.update(H=cond.hessian, A=cond.rows)
            if self._cold:  # after a failure: an empty working set (DAQP may keep the array it is given)
                data["sense"] = self._base_sense.copy()
        self.model.update(**data)
        t0 = time.perf_counter()
        x, _, flag, info = self.model.solve()
        t_solve = time.perf_counter() - t0
        ok = flag in DAQP_ACCEPTED
        self._cold = not ok
        status = DAQP_STATUS.get(flag) or f"exit flag {flag}"
        return QPResult(
            STATUS_MAP.get(flag, SOLVER_ERROR),
            status,
            info["iterations"],
            self._decided(x) if ok else None,
            t_solve,
        )

    def reset(self) -> None:
        """The next solve starts from an empty working set, as the first one."""
        self._cold = True

    def _product_f(self) -> None:
        """f = (P_xx g + q_x) Γ + q_u from the two parts the controller's step call wrote (LTI, fused)."""
        cond = self.cond
        assert self._f_parts is not None and isinstance(cond, CondensedHorizonQP)  # (LTI, fused)
        np.matmul(self._f_x, cond.gamma, out=cond.f)
        cond.f += self._f_u

    def _decided(self, u) -> np.ndarray:
        """The sparse decision vector of DAQP's solution ``u``: X = Γ U + g by the condensed QP (numpy, BLAS) or
        in the call (LTI, compiled: ``_compiled_products``), x̃_0 and the slacks by :meth:`_decision_function`'s call."""
        # (solution() writes cond.states, which the call reads; its U is u on the dense path, N v on the LDP one)
        self._u_in[...] = u if self._compiled_products else self.cond.solution(u)[0]
        self._decide()
        return self._z

    def _decision_function(self):
        """(inputs, outputs) of the sparse decision vector as SX, from U, the predicted X (``_compiled_products``:
        g, and X = Γ U + g here), l, u and the window's stage: x̃_0, X, U, and the slacks = the rows' violations (at
        the sparse QP's optimum they are)."""
        import casadi as ca

        cond, lay, r_win = self.cond, self.qp.lay, self.qp.rows["win"]
        u, states = ca.SX.sym("u", cond.n_u), ca.SX.sym("states", cond.states.size)
        x_in = states  # (the call's input: X, or g when it forms X = Γ U + g itself)
        if self._compiled_products:
            x_in = ca.SX.sym("g", cond.g.size)
            states = ca.mtimes(_const(cond.gamma), u) + x_in
        lo, up = ca.SX.sym("l", self.qp.rows["m"]), ca.SX.sym("u", self.qp.rows["m"])
        z = [lo[i] for i in range(lay.nx)] + [states[i] for i in range(states.shape[0])]
        z += [u[i] for i in range(cond.n_u)] + [ca.SX(0.0)] * (lay.n - lay.i_sig_w)
        for pos, sp_, lsrc, usrc in zip(
            self._sig_pos.tolist(),
            self._soft_state_pos.tolist(),
            self._soft_lo_src.tolist(),
            self._soft_up_src.tolist(),
        ):
            xs = states[sp_]
            z[pos] = ca.fmax(ca.fmax(lo[lsrc] - xs, xs - up[usrc]), 0.0)
        stage = ca.SX.sym("window_stage")
        if self._i_win is not None:  # the window's state at its stage (1 … H, moved by solve(window_stage=...))
            nx, iw, sw = lay.nx, self.qp.window_state, self._win_scale
            xw = sum(ca.if_else(stage == k, states[(k - 1) * nx + iw], 0.0) for k in range(1, lay.h + 1))
            z[lay.i_sig_w] = sw * ca.fmax(lo[r_win] - xw, 0.0)
            z[lay.i_sig_w + 1] = sw * ca.fmax(xw - up[r_win + 1], 0.0)
        return [u, x_in, lo, up, stage], [ca.vertcat(*z)]


class DAQPMPC(LTIModel, SparseQPController):
    """QP-MPC on a linear model, the QP condensed onto the inputs and solved by DAQP.

    The same sparse QP as :class:`OSQPMPC`, condensed once (Γ, Hessian and rows are constant for
    an LTI model, so DAQP factorises once); per step only the linear term and the bounds change,
    and DAQP starts from the previous working set shifted by one stage (:class:`DAQPBackend`).
    """

    name = "qp-daqp"
    _screen_unreachable = False  # DAQP never adds a row that cannot be active: screening costs only

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        self.solver = DAQPBackend(
            self.settings.max_iter,
            lti=True,
            vectors_upstream=self._fuse_vectors,
            solution_upstream=self._fuse_solution,
            jit=self.settings.jit,
        )
        self.solver.setup(self.sparse_qp(), amat, q, lo, up, a, b)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        moved = self._window_update() is not None
        res = self.solver.solve(q, lo, up, window_stage=self._win_stage if moved else None)
        u, self._last = self._record(t_s, t0, res, x)
        return u, self._last
