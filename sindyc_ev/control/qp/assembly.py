"""The QP shared by every QP controller: one sparse formulation from the cost's structure.

Decision vector ``z = [x_0 … x_H, u_0 … u_{H−1}, σ_w (2), σ_soft (n_soft × H)]``
in scaled units (physical = offset + scale × scaled; the cost says which states
are deviations from their measured values). Every state limit is soft (exact
L1 penalty), hard bounds are only what the plant enforces (the EV's v ≥ 0) and
the input bounds, so a step is always feasible. A rule a QP cannot carry (the
EV's "never accelerate and brake at once") is applied to the input by the
cost's ``project_input`` and recorded in the step info.

:class:`SparseQPController` builds ``½ zᵀPz + qᵀz, l ≤ Az ≤ u`` once and its vectors every
step; :class:`SparseQP` is what a back end (:mod:`.backend`) is given of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from itertools import repeat
from operator import is_
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.linalg import expm

from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.control.casadi_eval import BufferedCall, casadi_function
from sindyc_ev.control.qp.backend import ACCEPTED

if TYPE_CHECKING:
    from sindyc_ev.control.costs import CostStructure, HorizonCost

__all__ = ["zoh_discretise", "discrete_affine", "QPLayout", "SparseQP", "SparseQPController"]


def zoh_discretise(a, b, c, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A x + B u + c`` (matrix exponential)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    c = np.asarray(c, dtype=float).reshape(-1, 1)
    nx, nu = b.shape
    m = np.zeros((nx + nu + 1, nx + nu + 1))
    m[:nx, :nx], m[:nx, nx : nx + nu], m[:nx, -1:] = a, b, c
    e = expm(m * dt_s)
    return e[:nx, :nx], e[:nx, nx : nx + nu], e[:nx, -1]


def discrete_affine(model, x_op, u_op, dt_s: float):
    """``x[k+1] ≈ A x[k] + B u[k] + c`` of ``model`` at (x_op, u_op): ZOH of its Jacobian
    linearisation (continuous), or the Jacobians of its step (discrete; exact for a linear map)."""
    if getattr(model, "kind", "continuous") == "discrete":
        f = model.casadi_stepper(dt_s)
        x, u = ca.SX.sym("x", model.n_states), ca.SX.sym("u", model.n_inputs)
        xn = f(x, u)
        jac = ca.Function("step_jacobians", [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u), xn])
        a, b, f0 = (np.array(m, dtype=float) for m in jac(x_op, u_op))
        return a, b, f0.ravel() - a @ x_op - b @ u_op
    a, b, c = model.linearize(x_op, u_op)
    return zoh_discretise(a, b, c, dt_s)


class QPLayout:
    """Index map of the scaled decision vector (see the module docstring)."""

    def __init__(self, nx: int, nu: int, h: int, n_soft: int, window: bool):
        self.nx, self.nu, self.h, self.n_soft = nx, nu, h, n_soft
        self.n_x = nx * (h + 1)
        self.n_u = nu * h
        self.i_sig_w = self.n_x + self.n_u
        self.n_w = 2 if window else 0
        self.i_sig_s = self.i_sig_w + self.n_w
        self.n = self.i_sig_s + n_soft * h

    def x(self, k: int, j: int) -> int:
        return k * self.nx + j

    def u(self, k: int, j: int) -> int:
        return self.n_x + k * self.nu + j

    def sig(self, n: int, k: int) -> int:
        """Slack of soft state ``n`` at stage ``k`` (1 … H)."""
        return self.i_sig_s + n * self.h + (k - 1)


@dataclass(frozen=True, eq=False)
class SparseQP:
    """What a back end is given of the controllers' sparse QP (see the module docstring).

    Attributes
    ----------
    lay : QPLayout
    P : scipy.sparse.csc_matrix
        The constant Hessian.
    q0 : ndarray
        The constant part of the linear term (the slacks' penalties).
    rows : dict str -> int
        First row of each block of ``A``: ``dyn``, ``xbox`` (hard state bounds), ``ubox`` (input
        box), ``soft`` (soft limits: lower rows then upper rows), ``sig`` (slacks ≥ 0), ``win``
        (the two window rows), and ``m`` (the number of rows).
    row_next : ndarray of int
        Row of the same constraint one stage later (for a shifted dual warm start).
    hard_states, soft_states : tuple of int
        States with hard bounds, with soft limits (in the model's order).
    window_state : int or None
    window_scale : float
        QP scale of the window state.
    window_stage : int
        Stage of the window rows in the first step's matrix.
    """

    lay: QPLayout
    P: sp.csc_matrix
    q0: np.ndarray
    rows: dict
    row_next: np.ndarray
    hard_states: tuple
    soft_states: tuple
    window_state: int | None
    window_scale: float
    window_stage: int


class SparseQPController(Controller):
    """Shared formulation; subclasses provide the model matrices (:meth:`_prepare_model`,
    :meth:`_stage_affine`, :meth:`_step_data`) and the back end (:meth:`_setup_solver`, :meth:`_solve`).

    A step's q, l, u are one CasADi SX function of the measured state, the model's stage terms and the
    cost's step data, evaluated on bound arrays (:meth:`_build_vector_call`; compiled with
    ``settings.jit``), which a back end may extend with its own per-step data (DAQP's LTI condensing)."""

    # set by setup(): _build() calls _require_cost(), so a built controller has a cost and its structure
    cost: HorizonCost
    structure: CostStructure
    # the back end, set by the subclass's _setup_solver (each calls its own back end's setup/solve
    # signature, wider than backend.QPBackend's)
    solver: Any
    _dyn_buf: np.ndarray  # _dyn_values' buffer, allocated on first use

    if TYPE_CHECKING:  # the subclasses' hooks (see above)

        def _prepare_model(self) -> None: ...
        def _step_data(self, x, t_s): ...
        # (inputs, arrays, c): the model's extra SX inputs of the step's call with the arrays bound to them,
        # and its scaled affine terms c̃ (SX of the measured x), one row per stage (H, nx)
        def _stage_affine(self, x): ...
        def _setup_solver(self, amat, q, lo, up, a, b) -> None: ...

    def _scales(self):
        cs = self.structure
        self.x_scale, self.u_scale = cs.qp_x_scale, cs.qp_u_scale
        self._offset_mask = cs.qp_x_offset
        self._a_ratio = self.x_scale[None, :] / self.x_scale[:, None]  # Ã = A ∘ (s_j / s_i)
        self._b_ratio = self.u_scale[None, :] / self.x_scale[:, None]

    # -- the QP in OSQP form: ½ zᵀPz + qᵀz, l ≤ Az ≤ u -----------------------------------
    def _build_objective(self) -> None:
        cs, s, lay = self.structure, self.settings, self.lay
        h = s.horizon_steps
        pdiag = np.zeros(lay.n)
        for k in range(1, h + 1):
            for i in range(lay.nx):
                pdiag[lay.x(k, i)] = 2.0 * cs.state_weight[i] * self.x_scale[i] ** 2
        for k in range(h):
            for j in range(lay.nu):
                pdiag[lay.u(k, j)] = 2.0 * cs.input_weight[j] * self.u_scale[j] ** 2
        pdiag[lay.i_sig_w : lay.i_sig_w + lay.n_w] = 2.0 * cs.window_quad
        rows, cols, vals = list(range(lay.n)), list(range(lay.n)), list(pdiag)
        for j in np.flatnonzero(cs.rate_weight > 0).tolist():  # Rd Σ (u_k − u_{k−1})², u_0 against u_prev
            w = 2.0 * cs.rate_weight[j] * self.u_scale[j] ** 2
            for k in range(h):
                rows.append(lay.u(k, j))
                cols.append(lay.u(k, j))
                vals.append(w * (2.0 if k < h - 1 else 1.0))
                if k:
                    rows += [lay.u(k, j), lay.u(k - 1, j)]
                    cols += [lay.u(k - 1, j), lay.u(k, j)]
                    vals += [-w, -w]
        self.P = sp.csc_matrix((vals, (rows, cols)), shape=(lay.n, lay.n))
        self.P.sum_duplicates()
        self.P.eliminate_zeros()  # explicit zeros would enlarge OSQP's KKT factorisation
        self.P_is_diagonal = bool(np.all(cs.rate_weight == 0))
        self.q0 = np.zeros(lay.n)
        self.q0[lay.i_sig_w : lay.i_sig_w + lay.n_w] = cs.window_weight
        for n, i in enumerate(cs.soft_states):  # the penalty per physical unit, on σ̃ = σ / scale
            self.q0[lay.sig(n, 1) : lay.sig(n, 1) + h] = cs.soft_weight[n] * self.x_scale[i]
        self._ix = np.array([[lay.x(k, i) for i in range(lay.nx)] for k in range(1, h + 1)])
        self._iu = np.array([[lay.u(k, j) for j in range(lay.nu)] for k in range(h)])

    def _build_constraints(self) -> None:
        cs, s, lay = self.structure, self.settings, self.lay
        nx, nu, h = lay.nx, lay.nu, s.horizon_steps
        hard = list(cs.hard_states)
        rows, cols, vals = [], [], []
        r = 0

        def add(rr, cc, vv):
            rows.append(rr)
            cols.append(cc)
            vals.append(vv)

        for j in range(nx):  # x_0 = measured
            add(r, lay.x(0, j), 1.0)
            r += 1
        self.r_dyn = r
        for k in range(h):
            for i in range(nx):
                add(r, lay.x(k + 1, i), 1.0)
                for j in range(nx):
                    add(r, lay.x(k, j), 0.0)
                for j in range(nu):
                    add(r, lay.u(k, j), 0.0)
                r += 1
        self.r_xbox = r
        for k in range(1, h + 1):  # hard bounds the plant enforces
            for i in hard:
                add(r, lay.x(k, i), 1.0)
                r += 1
        self.r_ubox = r
        for k in range(h):
            for j in range(nu):
                add(r, lay.u(k, j), 1.0)
                r += 1
        self.r_soft = r
        # x̃ + σ̃ ≥ lower; x̃ − σ̃ ≤ upper, the slack σ̃ in the state's scaled unit (σ = scale · σ̃):
        # unit coefficients keep OSQP's equilibration (and its iteration count) as without the rows
        for sign in (1.0, -1.0):
            for n, i in enumerate(cs.soft_states):
                for k in range(1, h + 1):
                    add(r, lay.x(k, i), 1.0)
                    add(r, lay.sig(n, k), sign)
                    r += 1
        self.r_sig = r
        for j in range(lay.i_sig_w, lay.n):
            add(r, j, 1.0)
            r += 1
        self.r_win = r
        self._win_entries = []  # indices (into vals) of the window rows' stage coefficients
        if cs.window_state is not None:
            # two rows Σ_k c_k x_k,w ± σ/scale with c = one-hot at the active stage (values updated
            # when it moves, near the trip's end): 2 rows instead of one pair per stage
            iw, sw = cs.window_state, self.x_scale[cs.window_state]
            for sign, slot in ((1.0, 0), (-1.0, 1)):
                for k in range(1, h + 1):
                    self._win_entries.append(len(vals))
                    add(r, lay.x(k, iw), 1.0 if k == h else 0.0)
                add(r, lay.i_sig_w + slot, sign / sw)
                r += 1
        self._win_stage = h
        self.m = r
        self._hard = hard
        self._shift_rows(nx, nu, h, len(hard), cs.n_soft)
        self._assemble(rows, cols, vals)
        self._static_vectors()

    def _shift_rows(self, nx, nu, h, n_hard, n_soft) -> None:
        """Row of the same constraint one stage later (for the shifted dual warm start); the
        window rows keep their own duals (the active one stays at the horizon end)."""
        nxt = np.arange(self.m)
        blocks = [(self.r_dyn, nx, h), (self.r_xbox, n_hard, h), (self.r_ubox, nu, h)]
        blocks += [(self.r_soft + b * h, 1, h) for b in range(2 * n_soft)]
        blocks += [(self.r_sig + self.lay.n_w + b * h, 1, h) for b in range(n_soft)]
        for start, stride, count in blocks:
            if stride == 0:
                continue
            block = np.arange(start, start + stride * count)
            last = start + stride * (count - 1) + (block - start) % stride
            nxt[block] = np.minimum(block + stride, last)
        self._row_next = nxt

    def _assemble(self, rows, cols, vals) -> None:
        """The constant matrix, and the data positions of every dynamics coefficient."""
        lay, h = self.lay, self.settings.horizon_steps
        ids = np.arange(1, len(vals) + 1, dtype=float)
        a_ids = sp.csc_matrix((ids, (rows, cols)), shape=(self.m, lay.n))
        a_ids.sort_indices()
        pos = np.empty(len(vals), dtype=np.int64)
        pos[a_ids.data.astype(np.int64) - 1] = np.arange(a_ids.nnz)
        base = sp.csc_matrix((np.asarray(vals), (rows, cols)), shape=(self.m, lay.n))
        base.sort_indices()
        self.A0 = base
        self._win_value_pos = (
            pos[np.asarray(self._win_entries, dtype=np.int64)] if self._win_entries else np.zeros(0, dtype=np.int64)
        )
        dyn = []
        idx = lay.nx  # entries before the dynamics block
        for _ in range(h):
            for _ in range(lay.nx):
                idx += 1  # the identity on x_{k+1}
                for _ in range(lay.nx + lay.nu):
                    dyn.append(pos[idx])
                    idx += 1
        self._dyn_value_pos = np.asarray(dyn)

    def _static_vectors(self) -> None:
        cs, h = self.structure, self.settings.horizon_steps
        self.l0 = np.full(self.m, -np.inf)
        self.u0 = np.full(self.m, np.inf)
        self.l0[self.r_ubox : self.r_soft] = np.tile(cs.input_lower / self.u_scale, h)
        self.u0[self.r_ubox : self.r_soft] = np.tile(cs.input_upper / self.u_scale, h)
        self.l0[self.r_sig : self.r_win] = 0.0
        self._next_win_stage = self.settings.horizon_steps

    def _scaled_stage_matrices(self, ad, bd, cd, x_ref):
        """Scaled (Ã, B̃, c̃) of x_{k+1} = A x_k + B u_k + c in deviations from ``x_ref``.

        With x = x_ref + S x̃ and u = U ũ: x̃_{k+1} = S⁻¹AS x̃_k + S⁻¹BU ũ_k + S⁻¹(A x_ref + c − x_ref).
        Arrays carry a leading stage axis.
        """
        a = ad * self._a_ratio
        b = bd * self._b_ratio
        c = (np.einsum("kij,j->ki", ad, x_ref) + cd - x_ref) / self.x_scale
        return a, b, c

    def _dyn_values(self, a, b) -> np.ndarray:
        """Values −Ã_k, −B̃_k in the order of the fixed dynamics pattern (the same array every call)."""
        h, nx, nu = a.shape[0], self.lay.nx, self.lay.nu
        if getattr(self, "_dyn_buf", None) is None or self._dyn_buf.shape[0] != h:
            self._dyn_buf = np.empty((h, nx, nx + nu))
        np.negative(a, out=self._dyn_buf[:, :, :nx])
        np.negative(b, out=self._dyn_buf[:, :, nx:])
        return self._dyn_buf.reshape(h * nx * (nx + nu))

    def _prepare_vectors(self) -> None:
        """Index arrays of the per-step terms (only the states/inputs that carry one)."""
        cs, lay = self.structure, self.lay
        self._qs = np.flatnonzero(cs.state_weight > 0)  # tracked states
        self._q_ix = self._ix[:, self._qs]
        self._q_coef = -2.0 * cs.state_weight[self._qs] * self.x_scale[self._qs]
        k_lin, i_lin = np.nonzero(cs.linear_mask)
        self._lin_k, self._lin_i = k_lin, i_lin
        self._lin_pos = self._ix[k_lin, i_lin]
        self._lin_scale = self.x_scale[i_lin]
        referenced = np.ones(lay.nu, dtype=bool) if cs.input_referenced is None else cs.input_referenced
        self._rs = np.flatnonzero((cs.input_weight > 0) & referenced)  # inputs with a reference term
        self._r_ix = self._iu[:, self._rs]
        self._r_coef = -2.0 * cs.input_weight[self._rs] * self.u_scale[self._rs]
        self._rd = np.flatnonzero(cs.rate_weight > 0)
        self._rd_coef = -2.0 * cs.rate_weight[self._rd] * self.u_scale[self._rd]
        self._hd = np.array(self._hard, dtype=int)
        self._si = np.array(cs.soft_states, dtype=int)
        self._hard_static = not np.any(self._offset_mask[self._hd]) if self._hd.size else True
        if self._hd.size:
            self._hard_lo = np.tile(cs.hard_lower[self._hd] / self.x_scale[self._hd], lay.h)
            self._hard_hi = np.tile(cs.hard_upper[self._hd] / self.x_scale[self._hd], lay.h)
            if self._hard_static:
                self.l0[self.r_xbox : self.r_ubox] = self._hard_lo
                self.u0[self.r_xbox : self.r_ubox] = self._hard_hi
        jd = np.asarray(cs.disturbance_inputs, dtype=int)
        # input-box rows of the measured disturbances, (H, n_d): fixed to their preview every step
        self._dist_rows = self.r_ubox + lay.nu * np.arange(lay.h)[:, None] + jd[None, :]
        self._dist_scale = self.u_scale[jd]
        self._step_buffers()

    def _step_buffers(self) -> None:
        """The step's q, l, u (written by its CasADi call every step) and the warm start's arrays, allocated once."""
        nx = self.lay.nx
        self._q, self._lo, self._up = self.q0.copy(), self.l0.copy(), self.u0.copy()
        self._guess, self._guess_xr = np.zeros(self.lay.n), np.empty(nx)  # OSQP's warm start (slacks 0)
        self._y_guess = np.empty(self.m)
        self._xs_si = self.x_scale[self._si]
        self._soft_names = [self.model.state_names[i] for i in self._si]
        self._x_in = np.zeros(nx)  # the step call's inputs (a rebuild, _fuse_vectors, keeps them)
        self._vector_inputs()

    # -- the step's q, l, u: one CasADi function on bound arrays -----------------------------
    def _vector_inputs(self):
        """The step data the vectors read (only what the cost's structure uses): a list of
        (StepData attribute, its array) and the window's ``[lower, upper, stage]`` (or None)."""
        cs, lay = self.structure, self.lay
        h, nx, nu = lay.h, lay.nx, lay.nu
        used = [
            ("state_ref", (h, nx), self._qs.size),
            ("state_linear", (h, nx), self._lin_pos.size),
            ("input_ref", (h, nu), self._rs.size),
            ("u_prev", (nu,), self._rd.size),
            ("disturbance", (h, self._dist_scale.size), self._dist_rows.size),
            ("soft_lower", (h, cs.n_soft), cs.n_soft),
            ("soft_upper", (h, cs.n_soft), cs.n_soft),
        ]
        self._data_in = [(name, np.zeros(shape)) for name, shape, n in used if n]
        self._data_names = [name for name, _ in self._data_in]
        self._data_bound = [a for _, a in self._data_in]  # what the call reads: these, or the cost's own arrays
        self._data_seen: list = [None] * len(self._data_in)  # the cost's arrays of the step before
        self._win_in = np.zeros(3) if cs.window_state is not None else None

    def _vector_expressions(self, x, c, d: dict, win):
        """q, l, u (SX) of a step from the measured ``x``, the stage terms ``c`` (H, nx), the step
        data ``d`` (name -> flat row-major SX) and the window's ``[lower, upper, stage]``."""
        cs, lay = self.structure, self.lay
        h, nx, nu, ns = lay.h, lay.nx, lay.nu, cs.n_soft
        mask = self._offset_mask
        xr = [x[i] if mask[i] else 0.0 for i in range(nx)]  # the offset of the scaled states
        q = [ca.SX(v) for v in self.q0]
        for j, i in enumerate(self._qs.tolist()):  # tracked states: coef · (ref − offset)
            for k in range(h):
                q[int(self._ix[k, i])] = self._q_coef[j] * (d["state_ref"][k * nx + i] - xr[i])
        for pos, k, i, sc in zip(self._lin_pos.tolist(), self._lin_k.tolist(), self._lin_i.tolist(), self._lin_scale):
            q[pos] = q[pos] + d["state_linear"][k * nx + i] * sc
        for jj, j in enumerate(self._rs.tolist()):
            for k in range(h):
                pos = int(self._iu[k, j])
                q[pos] = q[pos] + self._r_coef[jj] * d["input_ref"][k * nu + j]
        for jj, j in enumerate(self._rd.tolist()):
            pos = int(self._iu[0, j])
            q[pos] = q[pos] + self._rd_coef[jj] * d["u_prev"][j]
        lo, up = [ca.SX(v) for v in self.l0], [ca.SX(v) for v in self.u0]

        def fix(row, value):
            lo[row] = up[row] = value

        for i in range(nx):  # x̃_0 = the measured x in scaled deviations
            fix(i, (x[i] - xr[i]) / self.x_scale[i])
        nd = self._dist_scale.size
        for k in range(h if self._dist_rows.size else 0):  # measured disturbances: known, previewed
            for j in range(nd):
                fix(int(self._dist_rows[k, j]), d["disturbance"][k * nd + j] / self._dist_scale[j])
        for k in range(h):
            for i in range(nx):
                fix(self.r_dyn + k * nx + i, c[k][i])
        nh = self._hd.size
        if nh and not self._hard_static:
            for k in range(h):
                for j, i in enumerate(self._hd.tolist()):
                    r = self.r_xbox + k * nh + j
                    shift = xr[i] / self.x_scale[i]
                    lo[r] = self._hard_lo[k * nh + j] - shift
                    up[r] = self._hard_hi[k * nh + j] - shift
        for n, i in enumerate(self._si.tolist()):
            for k in range(h):
                lo[self.r_soft + n * h + k] = (d["soft_lower"][k * ns + n] - xr[i]) / self._xs_si[n]
                up[self.r_soft + ns * h + n * h + k] = (d["soft_upper"][k * ns + n] - xr[i]) / self._xs_si[n]
        if cs.window_state is not None:
            iw = cs.window_state
            sc = self.x_scale[iw]
            lo[self.r_win] = (win[0] - xr[iw]) / sc
            up[self.r_win + 1] = (win[1] - xr[iw]) / sc
        return ca.vertcat(*q), ca.vertcat(*lo), ca.vertcat(*up)

    def _vector_parts(self, stage_affine):
        """The step's q, l, u as SX with their inputs: (SX inputs, the arrays bound to them, (q, l, u), the window's
        SX, the index among the inputs of the first step data). ``stage_affine(x)`` gives the model's part, as
        :meth:`_stage_affine` does (the default)."""
        x = ca.SX.sym("x", self.lay.nx)
        model_in, model_arrays, c = stage_affine(x)
        d = {name: ca.SX.sym(name, a.size) for name, a in self._data_in}
        win = ca.SX.sym("window", 3) if self._win_in is not None else ca.SX.zeros(3)
        vectors = self._vector_expressions(x, c, d, win)
        win_in = [win] if self._win_in is not None else []
        arrays = [self._x_in, *model_arrays, *self._data_bound] + ([self._win_in] if self._win_in is not None else [])
        return [x, *model_in, *d.values(), *win_in], arrays, vectors, win, 1 + len(model_arrays)

    def _build_vector_call(self, fuse=None, fuse_inputs=(), fuse_outputs=()) -> None:
        """The step's q, l, u as one CasADi SX function on bound arrays (:class:`~..casadi_eval.BufferedCall`),
        interpreted: with ``settings.jit`` the one in use once the back end is set up is compiled
        (:meth:`_compile_step_calls`). ``fuse(q, l, u, win, *inputs)`` lets a back end compute more from them in the
        same call (DAQP's condensing: :meth:`~.daqp_backend.DAQPBackend.setup`): its SX results are written into
        ``fuse_outputs``, its inputs read from ``fuse_inputs``."""
        inputs, arrays, (q, lo, up), win, self._data_slot0 = self._vector_parts(self._stage_affine)
        extra_in = [ca.SX.sym(f"fuse_in{i}", a.size) for i, a in enumerate(fuse_inputs)]
        extra_out = list(fuse(q, lo, up, win, *extra_in)) if fuse is not None else []
        fn = ca.Function("qp_step_vectors", [*inputs, *extra_in], [q, lo, up, *extra_out])
        self._vector_call = BufferedCall(fn, [*arrays, *fuse_inputs], [self._q, self._lo, self._up, *fuse_outputs])

    def _fuse_vectors(self, fuse, inputs, outputs) -> bool:
        """Rebuild the step's call with a back end's ``fuse`` (:meth:`_build_vector_call`) and evaluate
        it on the step data it holds (the first step's); True, as the back end then computes nothing."""
        self._build_vector_call(fuse, inputs, outputs)
        self._vector_call()
        return True

    def _step_vectors(self, x, data):
        """q, l, u of one step from measured ``x`` (after the model's own per-step call, which writes
        the stage terms the function reads), written into the same arrays every step (copy what you keep)."""
        self._x_in[...] = x
        bound = self._data_bound
        arrays = list(map(getattr, repeat(data), self._data_names))
        if not all(map(is_, arrays, bound)):  # (all bound: a cost that fills the same arrays every step, the EV's)
            self._bind_step_data(arrays)
        if self._win_in is not None:
            w = self._win_in
            w[0], w[1], w[2] = data.window_lower, data.window_upper, data.window_stage
            self._next_win_stage = int(data.window_stage)
        self._vector_call()
        return self._q, self._lo, self._up

    def _bind_step_data(self, arrays) -> None:
        """The call's step-data inputs from the cost's ``arrays`` of this step: an array bound before is read in
        place, one handed twice is bound from now on, any other is copied into the controller's own."""
        bound, seen = self._data_bound, self._data_seen
        for j, ((_, own), a) in enumerate(zip(self._data_in, arrays)):
            if a is bound[j]:  # read in place
                continue
            if (
                a is seen[j]
                and isinstance(a, np.ndarray)
                and a.dtype == np.float64
                and a.flags.c_contiguous
                and a.shape == own.shape
            ):
                self._vector_call.rebind(self._data_slot0 + j, a)  # (the same array twice: bound from now on)
                bound[j] = a
                continue
            seen[j] = a
            own[...] = a  # a new array (or a view) each step: copied
            if bound[j] is not own:
                self._vector_call.rebind(self._data_slot0 + j, own)
                bound[j] = own

    # -- soft limits no input can reach ----------------------------------------------------
    def _input_box(self):
        """Midpoint and half-width of the scaled input bounds, or None if a bound is infinite."""
        cs = self.structure
        lo, hi = cs.input_lower / self.u_scale, cs.input_upper / self.u_scale
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or cs.disturbance_inputs:
            return None  # (a previewed disturbance need not stay inside its declared range)
        return 0.5 * (lo + hi), 0.5 * (hi - lo)

    def _screen_soft_rows(self, reach, lo, up) -> None:
        """Give a soft-limit row infinite bounds (in place) when no input sequence within the input
        bounds can bring the state to its limit at that stage: the row is then inactive at every
        feasible point, so the QP's solution is unchanged, but OSQP no longer iterates on it. The
        EV's SOC and temperature limits lie far outside a 20-s horizon's reach; as finite rows they
        cost OSQP's ADMM 40 % more iterations on the LTI QP (measured on FTP-75: 128 → 89 mean).
        Used for the LTI controllers, whose reachable boxes are precomputed
        (:meth:`_LTIMixin._lti_reach_maps`); LTV-QP's iterations barely depend on these rows
        (82 → 80) and a per-step interval propagation costs more than it saves. Written here
        because OSQP has no presolve for it."""
        ns = self.structure.n_soft
        if reach is None or not ns:
            return
        cen, rad = reach
        h = self.lay.h
        tol = 1e-6
        lo_rows = lo[self.r_soft : self.r_soft + ns * h]  # views: assigned in place
        up_rows = up[self.r_soft + ns * h : self.r_sig]
        reach_lo = (cen - rad)[:, self._si].T.ravel()
        reach_hi = (cen + rad)[:, self._si].T.ravel()
        with np.errstate(invalid="ignore"):  # infinite limits compare False: left as they are
            lo_rows[reach_lo > lo_rows + tol * (1.0 + np.abs(lo_rows))] = -np.inf
            up_rows[reach_hi < up_rows - tol * (1.0 + np.abs(up_rows))] = np.inf

    def _window_values(self, stage: int) -> np.ndarray:
        """Coefficients of the two window rows for the active ``stage`` (one-hot, twice)."""
        c = np.zeros(self.lay.h)
        c[stage - 1] = 1.0
        return np.concatenate([c, c])

    def _window_update(self) -> tuple | None:
        """(values, positions) of the window coefficients if the active stage moved, else None."""
        if not len(self._win_value_pos) or self._next_win_stage == self._win_stage:
            return None
        self._win_stage = self._next_win_stage
        return self._window_values(self._win_stage), self._win_value_pos

    def _build_solution_call(self) -> None:
        """What a step's record needs of the decision vector z, as one SX call on bound arrays (compiled with
        ``settings.jit``): the predicted states x_ref + S x̃ and inputs U ũ, the first input clipped to its box,
        each soft limit's largest slack in its unit, and a flag for a non-finite z."""
        cs, lay = self.structure, self.lay
        h, nx, nu = lay.h, lay.nx, lay.nu
        z, x = ca.SX.sym("z", lay.n), ca.SX.sym("x", nx)
        xr = [x[i] if self._offset_mask[i] else 0.0 for i in range(nx)]
        states = [xr[i] + z[k * nx + i] * self.x_scale[i] for k in range(h + 1) for i in range(nx)]
        inputs = [z[lay.n_x + k * nu + j] * self.u_scale[j] for k in range(h) for j in range(nu)]
        u0 = [ca.fmin(ca.fmax(inputs[j], cs.input_lower[j]), cs.input_upper[j]) for j in range(nu)]
        slack = []
        for n in range(cs.n_soft):
            s_max = z[lay.sig(n, 1)]
            for k in range(2, h + 1):
                s_max = ca.fmax(s_max, z[lay.sig(n, k)])
            slack.append(s_max * self._xs_si[n])
        bad = 1 - (ca.fabs(ca.sum1(z)) < np.inf)  # (inf and nan compare False)
        outputs = [ca.vertcat(*states), ca.vertcat(*inputs), ca.vertcat(*u0), ca.vertcat(*slack), bad]
        self._solution_fn = ca.Function("qp_solution", [z, x], outputs)  # (SX: composed by _fuse_solution)
        self._z_in = np.zeros(lay.n)
        self._sol = (np.zeros((h + 1, nx)), np.zeros((h, nu)), np.zeros(nu), np.zeros(cs.n_soft), np.zeros(1))
        self._solution_call = BufferedCall(self._solution_fn, [self._z_in, self._x_in], list(self._sol))
        self._solution_fused = False  # (a back end's decision call reads the record: _fuse_solution)

    def _fuse_solution(self, name: str, inputs, z, arrays) -> tuple[BufferedCall, np.ndarray]:
        """One call for a back end's decision vector and the record's reading of it (:meth:`_build_solution_call`):
        ``z`` (SX) of the back end's ``inputs`` (SX symbols, read from its ``arrays``), composed with the record's
        function and compiled with ``settings.jit``. Returns the call, for the back end's solve, and the array it
        writes z into (the record's own): :meth:`_record` reads what the call wrote when it is given that array
        (any other z through its own call). The record's x is the step's measured state, which
        :meth:`_step_vectors` wrote."""
        x = ca.SX.sym("x", self.lay.nx)
        fn = casadi_function(name, [*inputs, x], [z, *self._solution_fn(z, x)], self.settings.jit)
        self._solution_fused = True
        return BufferedCall(fn, [*arrays, self._x_in], [self._z_in, *self._sol]), self._z_in

    def _compile_step_calls(self) -> None:
        """With ``settings.jit``, compile the controller's own calls a step uses, once the back end is set up: the
        step's vectors (a back end's fused call among them; LTV's fused linearisation is compiled when built), and
        the record's reading of z unless the back end's decision call does it. They are built interpreted, so that
        none a back end supersedes is compiled for nothing."""
        if not self.settings.jit:
            return
        if self._vector_call.f.is_a("SXFunction"):
            self._vector_call = self._vector_call.compiled()
        if not self._solution_fused:
            self._solution_call = self._solution_call.compiled()

    def _shifted_guess(self, rec: StepRecord | None, x) -> np.ndarray | None:
        """The previous solution shifted by one step, re-expressed around the measured ``x``."""
        if rec is None or not rec.success:
            return None
        lay, g = self.lay, self._guess  # scaled, around the measured x; slacks 0
        gs = g[: lay.n_x].reshape(lay.h + 1, lay.nx)
        gu = g[lay.n_x : lay.i_sig_w].reshape(lay.h, lay.nu)
        gs[:-1] = rec.predicted_states[1:]
        gs[-1] = rec.predicted_states[-1]
        gs[0] = x
        gs -= np.multiply(x, self._offset_mask, out=self._guess_xr)
        gs /= self.x_scale
        gu[:-1] = rec.predicted_inputs[1:]
        gu[-1] = rec.predicted_inputs[-1]
        gu /= self.u_scale
        return g

    def _record(self, t_s, t0, res, x_ref, extra=None):
        """The step's input and record from the back end's :class:`~.backend.QPResult` (the
        record's status is the solver's own; success: an accepted status and a finite ``z``)."""
        cs, lay = self.structure, self.lay
        z = res.z
        success = res.status in ACCEPTED and z is not None
        if success:
            if z is not self._z_in:  # (the record's own array: its reading already computed, _fuse_solution)
                self._z_in[...] = z
                self._x_in[...] = x_ref
                self._solution_call()
            states_, inputs_, u_, slack_, bad = self._sol
            success = not bad[0]
        if success:
            states, inputs, u = states_.copy(), inputs_.copy(), u_.copy()
            projected = False
            if cs.project_input is not None:
                u, projected = cs.project_input(u)
            slack = slack_.tolist()
            info = {
                "slack_max": dict(zip(self._soft_names, slack)),
                "window_slack": z[lay.i_sig_w : lay.i_sig_s].tolist(),
                "input_projected": projected,
            }
        else:
            states = np.full((lay.h + 1, lay.nx), np.nan)
            inputs = np.full((lay.h, lay.nu), np.nan)
            u, info = None, {}
        info["solver_time_s"] = res.solve_time_s
        if extra:
            info.update(extra)
        return u, StepRecord(
            t_s, success, res.solver_status, int(res.iterations), time.perf_counter() - t0, states, inputs, info=info
        )

    # -- lifecycle -------------------------------------------------------------------------
    def _build(self) -> None:
        self._require_cost()
        cs, s = self.structure, self.settings
        self._scales()
        self.lay = QPLayout(
            self.model.n_states, self.model.n_inputs, s.horizon_steps, cs.n_soft, cs.window_state is not None
        )
        self._build_objective()
        self._build_constraints()
        self._prepare_vectors()
        self._prepare_model()
        self._build_vector_call()  # (compiled after the back end's setup: _compile_step_calls)
        self._build_solution_call()
        self._last = None
        x_first, t_first = self._first_point()
        a, b, q, lo, up = self._step_data(x_first, t_first)
        amat = self.A0.copy()
        amat.data[self._dyn_value_pos] = self._dyn_values(a, b)
        self._win_stage = self._next_win_stage
        if len(self._win_value_pos):
            amat.data[self._win_value_pos] = self._window_values(self._win_stage)
        self._setup_solver(amat, q, lo, up, a, b)
        self._compile_step_calls()

    def sparse_qp(self) -> SparseQP:
        """The QP as a back end is given it."""
        cs = self.structure
        rows = {
            "dyn": self.r_dyn,
            "xbox": self.r_xbox,
            "ubox": self.r_ubox,
            "soft": self.r_soft,
            "sig": self.r_sig,
            "win": self.r_win,
            "m": self.m,
        }
        iw = cs.window_state
        return SparseQP(
            self.lay,
            self.P,
            self.q0,
            rows,
            self._row_next,
            tuple(self._hard),
            tuple(cs.soft_states),
            iw,
            float(self.x_scale[iw]) if iw is not None else 1.0,
            self._win_stage,
        )

    def _reset(self) -> None:
        self._last = None
        if getattr(self, "solver", None) is not None:
            self.solver.reset()

    def _first_point(self):
        """State and time of the first step's QP (OSQP is set up on it)."""
        data0 = self.cost.data(self._t0(), self.model.default_x0(), self._u_prev)
        return np.asarray(data0.guess_states[0], float), self._t0()

    def _t0(self) -> float:
        return float(self.cost.start_time_s())
