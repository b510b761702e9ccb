"""QP-MPC: the horizon problem on a linear(ised) model, as one convex QP per step.

Four controllers share one formulation (decision vector, costs and
constraints in scaled units, from the cost's :class:`~.costs.CostStructure`):

``QPMPC`` (``qp``)
    LTI model (a SINDyC linear surrogate, ZOH-discretised; a discrete linear
    model as it is) written in CVXPY with ``Parameter``s for everything that
    changes per step, so the problem is DPP: it is canonicalised once and OSQP
    is warm-started by CVXPY.
``OSQPMPC`` (``qp-osqp``)
    The same QP given to OSQP directly: ``setup`` once, ``update(q, l, u)`` per step.
``DAQPMPC`` (``qp-daqp``)
    The same QP condensed onto the inputs (:mod:`.condensed`, once for the LTI model) and
    solved exactly by DAQP's dual active-set method, hot-started from the previous working set
    (:class:`DAQPBackend`).
``LTVMPC`` (``ltv``)
    A real-time-iteration scheme on a nonlinear (e.g. polynomial SINDyC) model:
    at each step the model's RK4 step is linearised along the shifted previous
    prediction, giving stage-wise A_k, B_k, c_k; OSQP's constraint matrix keeps
    its sparsity and only its values are updated; one QP is solved. It keeps QP
    speed while seeing the nonlinear coupling (the EV's F·v in the battery
    power), which a single linear model cannot. With ``MPCSettings.qp_solver = "daqp"`` the
    QP is condensed at every step (into the same buffers; from :data:`DAQP_LDP_MIN_HORIZON`
    stages on in the least-distance form of a Riccati recursion) and solved by DAQP instead;
    ``"auto"`` takes DAQP up to ``LTV_AUTO_DAQP_MAX_HORIZON`` stages and OSQP beyond.

Decision vector ``z = [x_0 … x_H, u_0 … u_{H−1}, σ_w (2), σ_soft (n_soft × H)]``
in scaled units (physical = offset + scale × scaled; the cost says which states
are deviations from their measured values). Every state limit is soft (exact
L1 penalty), hard bounds are only what the plant enforces (the EV's v ≥ 0) and
the input bounds, so a step is always feasible. A rule a QP cannot carry (the
EV's "never accelerate and brake at once") is applied to the input by the
cost's ``project_input`` and recorded in the step info.
"""

from __future__ import annotations

import math
import time
import warnings

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import expm

from sindyc_ev.errors import ControllerError
from sindyc_ev.simulation import casadi_rk4_step
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.control.casadi_eval import BufferedCall, casadi_function
from sindyc_ev.control.condensed import CondensedHorizonQP, LDPHorizonQP, casadi_condensing, riccati_applicable
from sindyc_ev.control.horizon import LTV_AUTO_DAQP_MAX_HORIZON, MPCSettings

__all__ = ["zoh_discretise", "discrete_affine", "QPMPC", "OSQPMPC", "DAQPMPC", "LTVMPC", "QPLayout",
           "DAQPBackend", "DAQP_STATUS"]

OSQP_ACCEPTED = {"solved", "solved inaccurate"}
_CAP = 1e8  # stands in for an infinite bound where CVXPY needs a finite parameter value


def zoh_discretise(a, b, c, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A x + B u + c`` (matrix exponential)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    c = np.asarray(c, dtype=float).reshape(-1, 1)
    nx, nu = b.shape
    m = np.zeros((nx + nu + 1, nx + nu + 1))
    m[:nx, :nx], m[:nx, nx:nx + nu], m[:nx, -1:] = a, b, c
    e = expm(m * dt_s)
    return e[:nx, :nx], e[:nx, nx:nx + nu], e[:nx, -1]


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


def _as_index(idx):
    """A slice for a contiguous increasing index array (basic indexing: views, no copies), else it."""
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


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


class _QPBase(Controller):
    """Shared formulation; subclasses provide the model matrices and the solver."""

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
        pdiag[lay.i_sig_w:lay.i_sig_w + lay.n_w] = 2.0 * cs.window_quad
        rows, cols, vals = list(range(lay.n)), list(range(lay.n)), list(pdiag)
        for j in np.flatnonzero(cs.rate_weight > 0):  # Rd Σ (u_k − u_{k−1})², u_0 against u_prev
            w = 2.0 * cs.rate_weight[j] * self.u_scale[j] ** 2
            for k in range(h):
                rows.append(lay.u(k, j)); cols.append(lay.u(k, j)); vals.append(w * (2.0 if k < h - 1 else 1.0))
                if k:
                    rows += [lay.u(k, j), lay.u(k - 1, j)]; cols += [lay.u(k - 1, j), lay.u(k, j)]; vals += [-w, -w]
        self.P = sp.csc_matrix((vals, (rows, cols)), shape=(lay.n, lay.n))
        self.P.sum_duplicates()
        self.P.eliminate_zeros()  # explicit zeros would enlarge OSQP's KKT factorisation
        self.P_is_diagonal = bool(np.all(cs.rate_weight == 0))
        self.q0 = np.zeros(lay.n)
        self.q0[lay.i_sig_w:lay.i_sig_w + lay.n_w] = cs.window_weight
        for n, i in enumerate(cs.soft_states):  # the penalty per physical unit, on σ̃ = σ / scale
            self.q0[lay.sig(n, 1):lay.sig(n, 1) + h] = cs.soft_weight[n] * self.x_scale[i]
        self._ix = np.array([[lay.x(k, i) for i in range(lay.nx)] for k in range(1, h + 1)])
        self._iu = np.array([[lay.u(k, j) for j in range(lay.nu)] for k in range(h)])

    def _build_constraints(self) -> None:
        cs, s, lay = self.structure, self.settings, self.lay
        nx, nu, h = lay.nx, lay.nu, s.horizon_steps
        hard = list(cs.hard_states)
        rows, cols, vals = [], [], []
        r = 0

        def add(rr, cc, vv):
            rows.append(rr); cols.append(cc); vals.append(vv)
        for j in range(nx):  # x_0 = measured
            add(r, lay.x(0, j), 1.0); r += 1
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
                add(r, lay.x(k, i), 1.0); r += 1
        self.r_ubox = r
        for k in range(h):
            for j in range(nu):
                add(r, lay.u(k, j), 1.0); r += 1
        self.r_soft = r
        # x̃ + σ̃ ≥ lower; x̃ − σ̃ ≤ upper, the slack σ̃ in the state's scaled unit (σ = scale · σ̃):
        # unit coefficients keep OSQP's equilibration (and its iteration count) as without the rows
        for sign in (1.0, -1.0):
            for n, i in enumerate(cs.soft_states):
                for k in range(1, h + 1):
                    add(r, lay.x(k, i), 1.0); add(r, lay.sig(n, k), sign); r += 1
        self.r_sig = r
        for j in range(lay.i_sig_w, lay.n):
            add(r, j, 1.0); r += 1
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
                add(r, lay.i_sig_w + slot, sign / sw); r += 1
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
        self._win_value_pos = pos[np.asarray(self._win_entries, dtype=np.int64)] if self._win_entries \
            else np.zeros(0, dtype=np.int64)
        dyn = []
        idx = lay.nx  # entries before the dynamics block
        for _ in range(h):
            for _ in range(lay.nx):
                idx += 1  # the identity on x_{k+1}
                for _ in range(lay.nx + lay.nu):
                    dyn.append(pos[idx]); idx += 1
        self._dyn_value_pos = np.asarray(dyn)

    def _static_vectors(self) -> None:
        cs, h = self.structure, self.settings.horizon_steps
        self.l0 = np.full(self.m, -np.inf)
        self.u0 = np.full(self.m, np.inf)
        self.l0[self.r_ubox:self.r_soft] = np.tile(cs.input_lower / self.u_scale, h)
        self.u0[self.r_ubox:self.r_soft] = np.tile(cs.input_upper / self.u_scale, h)
        self.l0[self.r_sig:self.r_win] = 0.0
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

    def _ref(self, x):
        """Offset of the scaled variables: the measured value where the cost asks for deviations."""
        return x * self._offset_mask

    def _prepare_vectors(self) -> None:
        """Index arrays of the per-step terms (only the states/inputs that carry one)."""
        cs, lay = self.structure, self.lay
        self._qs = np.flatnonzero(cs.state_weight > 0)            # tracked states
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
                self.l0[self.r_xbox:self.r_ubox] = self._hard_lo
                self.u0[self.r_xbox:self.r_ubox] = self._hard_hi
        self._step_buffers()

    def _step_buffers(self) -> None:
        """The step's q, l, u and their work arrays, allocated once (filled in place every step)."""
        h, nx, ns = self.lay.h, self.lay.nx, self.structure.n_soft
        self._q, self._lo, self._up = self.q0.copy(), self.l0.copy(), self.u0.copy()
        self._xr, self._x0s = np.empty(nx), np.empty(nx)
        self._guess, self._guess_xr = np.zeros(self.lay.n), np.empty(nx)  # OSQP's warm start (slacks 0)
        self._y_guess = np.empty(self.m)
        self._lo_dyn = self._lo[self.r_dyn:self.r_xbox].reshape(h, nx)  # views into l and u
        self._up_dyn = self._up[self.r_dyn:self.r_xbox].reshape(h, nx)
        self._lo_soft = self._lo[self.r_soft:self.r_soft + ns * h].reshape(ns, h).T
        self._up_soft = self._up[self.r_soft + ns * h:self.r_sig].reshape(ns, h).T
        self._xs_si = self.x_scale[self._si]
        self._soft_names = [self.model.state_names[i] for i in self._si]
        self._q_states = self._q[nx:self.lay.n_x].reshape(h, nx)  # q of the states of stages 1 … H
        self._qs_index = _as_index(self._qs)

    def _step_vectors(self, x, data, c):
        """q, l, u of one step from measured ``x`` (c: scaled affine terms, shape (H, nx), or (nx,)
        for every stage), written into the same arrays every step (copy what you keep)."""
        cs, lay = self.structure, self.lay
        h, nx, ns = lay.h, lay.nx, cs.n_soft
        xr = np.multiply(x, self._offset_mask, out=self._xr)
        q = self._q
        np.copyto(q, self.q0)
        if self._qs.size:
            qs = self._qs_index
            self._q_states[:, qs] = self._q_coef * (data.state_ref[:, qs] - xr[qs])
        if self._lin_pos.size:
            q[self._lin_pos] += data.state_linear[self._lin_k, self._lin_i] * self._lin_scale
        if self._rs.size:
            q[self._r_ix] += self._r_coef * data.input_ref[:, self._rs]
        if self._rd.size:
            q[self._iu[0, self._rd]] += self._rd_coef * data.u_prev[self._rd]
        lo, up = self._lo, self._up
        np.copyto(lo, self.l0)
        np.copyto(up, self.u0)
        np.subtract(x, xr, out=self._x0s)
        self._x0s /= self.x_scale
        lo[:nx] = self._x0s
        up[:nx] = self._x0s
        self._lo_dyn[...] = c
        self._up_dyn[...] = c
        if self._hd.size and not self._hard_static:
            shift = np.tile(xr[self._hd] / self.x_scale[self._hd], h)
            lo[self.r_xbox:self.r_ubox] = self._hard_lo - shift
            up[self.r_xbox:self.r_ubox] = self._hard_hi - shift
        if ns:
            xr_si = xr[self._si]
            np.subtract(data.soft_lower, xr_si, out=self._lo_soft)
            self._lo_soft /= self._xs_si
            np.subtract(data.soft_upper, xr_si, out=self._up_soft)
            self._up_soft /= self._xs_si
        if cs.window_state is not None:
            iw = cs.window_state
            sc = self.x_scale[iw]
            lo[self.r_win] = (data.window_lower - xr[iw]) / sc
            up[self.r_win + 1] = (data.window_upper - xr[iw]) / sc
            self._next_win_stage = int(data.window_stage)
        return q, lo, up

    # -- soft limits no input can reach ----------------------------------------------------
    def _input_box(self):
        """Midpoint and half-width of the scaled input bounds, or None if a bound is infinite."""
        cs = self.structure
        lo, hi = cs.input_lower / self.u_scale, cs.input_upper / self.u_scale
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return None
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
        lo_rows = lo[self.r_soft:self.r_soft + ns * h]  # views: assigned in place
        up_rows = up[self.r_soft + ns * h:self.r_sig]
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

    def _unpack(self, z, x_ref):
        lay = self.lay
        xs = x_ref + z[:lay.n_x].reshape(lay.h + 1, lay.nx) * self.x_scale
        us = z[lay.n_x:lay.i_sig_w].reshape(lay.h, lay.nu) * self.u_scale
        return xs, us

    def _shifted_guess(self, rec: StepRecord | None, x) -> np.ndarray | None:
        """The previous solution shifted by one step, re-expressed around the measured ``x``."""
        if rec is None or not rec.success:
            return None
        lay, g = self.lay, self._guess  # scaled, around the measured x; slacks 0
        gs = g[:lay.n_x].reshape(lay.h + 1, lay.nx)
        gu = g[lay.n_x:lay.i_sig_w].reshape(lay.h, lay.nu)
        gs[:-1] = rec.predicted_states[1:]
        gs[-1] = rec.predicted_states[-1]
        gs[0] = x
        gs -= np.multiply(x, self._offset_mask, out=self._guess_xr)
        gs /= self.x_scale
        gu[:-1] = rec.predicted_inputs[1:]
        gu[-1] = rec.predicted_inputs[-1]
        gu /= self.u_scale
        return g

    def _osqp_solve(self, x, rec_prev):
        """Warm-start OSQP from the shifted previous primal and dual solution and solve."""
        guess = self._shifted_guess(rec_prev, x)
        if guess is not None and self._y_prev is not None:
            self.solver.warm_start(x=guess, y=np.take(self._y_prev, self._row_next, out=self._y_guess))
        res = self.solver.solve(raise_error=False)
        self._y_prev = res.y if res.info.status in OSQP_ACCEPTED else None
        return res

    def _record(self, t_s, t0, status, iters, z, x_ref, extra=None, ok=None):
        """The step's input and record from the sparse decision vector ``z`` (``ok``: the solver
        accepted its solution; default: ``status`` is an accepted OSQP status)."""
        cs, lay = self.structure, self.lay
        ok = status in OSQP_ACCEPTED if ok is None else ok
        success = ok and z is not None and math.isfinite(z.sum())  # a NaN or inf anywhere fails
        if success:
            states, inputs = self._unpack(z, self._ref(x_ref))
            u = np.minimum(np.maximum(inputs[0], cs.input_lower), cs.input_upper)
            projected = False
            if cs.project_input is not None:
                u, projected = cs.project_input(u)
            slack = (z[lay.i_sig_s:].reshape(cs.n_soft, lay.h).max(axis=1) * self._xs_si).tolist()
            info = {"slack_max": dict(zip(self._soft_names, slack)),
                    "window_slack": z[lay.i_sig_w:lay.i_sig_s].tolist(), "input_projected": projected}
        else:
            states = np.full((lay.h + 1, lay.nx), np.nan)
            inputs = np.full((lay.h, lay.nu), np.nan)
            u, info = None, {}
        info.update(extra or {})
        return u, StepRecord(t_s, success, status, int(iters), time.perf_counter() - t0, states, inputs,
                             info=info)

    # -- lifecycle -------------------------------------------------------------------------
    def _build(self) -> None:
        self._require_cost()
        cs, s = self.structure, self.settings
        self._scales()
        self.lay = QPLayout(self.model.n_states, self.model.n_inputs, s.horizon_steps, cs.n_soft,
                            cs.window_state is not None)
        self._build_objective()
        self._build_constraints()
        self._prepare_vectors()
        self._prepare_model()
        self._last = self._y_prev = None
        x_first, t_first = self._first_point()
        a, b, q, lo, up = self._step_data(x_first, t_first)
        amat = self.A0.copy()
        amat.data[self._dyn_value_pos] = self._dyn_values(a, b)
        self._win_stage = self._next_win_stage
        if len(self._win_value_pos):
            amat.data[self._win_value_pos] = self._window_values(self._win_stage)
        self._setup_solver(amat, q, lo, up, a, b)

    def _first_point(self):
        """State and time of the first step's QP (OSQP is set up on it)."""
        data0 = self.cost.data(self._t0(), self.model.default_x0(), self._u_prev)
        return np.asarray(data0.guess_states[0], float), self._t0()

    def _t0(self) -> float:
        return float(self.plan.time_s[0]) if self.plan is not None else 0.0

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        """OSQP set up once on the first step's QP (``a``, ``b``: its scaled stage matrices; OSQP's own
        exception becomes a ControllerError)."""
        for name, value in (("P", self.P.data), ("A", amat.data), ("q", q), ("l", lo), ("u", up)):
            bad = np.isnan(value) if name in ("l", "u") else ~np.isfinite(value)
            if np.any(bad):
                raise ControllerError(f"{self.name}: the QP's {name} has NaN/inf entries: the prediction model "
                                      f"({getattr(self.model, 'name', '?')}) gives non-finite matrices (a surrogate "
                                      "with dt_s <= 0 or non-finite coefficients?); check it with sindyc-ev identify")
        self.solver = osqp.OSQP()
        try:
            self.solver.setup(sp.triu(self.P, format="csc"), q, amat, lo, up, **self._osqp_settings())
        except Exception as exc:  # noqa: BLE001 - osqp raises its own ValueError/OSQPException types
            raise ControllerError(f"{self.name}: OSQP refused the QP ({type(exc).__name__}: {exc}); the "
                                  "prediction model or the settings give an invalid problem") from exc

    def _osqp_settings(self) -> dict:
        return {"verbose": False, "warm_starting": True, "polishing": False,
                "eps_abs": 100 * self.settings.tol, "eps_rel": 100 * self.settings.tol,
                "max_iter": 40 * self.settings.max_iter,
                "adaptive_rho": True, "check_termination": 10}


#: DAQP's exit flags (https://darnstrom.github.io/daqp/parameters): > 0 a solution, < 0 none.
DAQP_STATUS = {1: "optimal", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
               -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial working set",
               -7: "time limit", -8: "unsupported"}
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


class DAQPBackend:
    """The controller's sparse QP condensed onto its inputs and solved by DAQP (dual active set).

    Built from the controller's own sparse formulation — its layout, ``P``, ``q0`` and the rows'
    bounds of every step — so that both solve the same problem: the input box becomes DAQP's
    simple bounds; every row on a state (hard bounds, soft limits, the distance window) a dense
    row of Γ (:class:`~sindyc_ev.control.condensed.CondensedHorizonQP`) with its bounds shifted
    by the free response. A soft limit's pair of rows with their shared slack (x + σ ≥ lo,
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
    ctrl : _QPBase
        The controller, after its sparse QP is built (``lay``, ``P``, ``q0``, row offsets).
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
    """

    def __init__(self, ctrl, lti: bool, stage_blocks=None):
        self.ctrl, self.lti, self._stage_blocks = ctrl, lti, stage_blocks
        lay, cs, h = ctrl.lay, ctrl.structure, ctrl.lay.h
        nx, nu = lay.nx, lay.nu
        pmat = ctrl.P.tocsr()
        pd = pmat.diagonal()
        off = (pmat - sp.diags(pd)).tocsr()
        if off[:lay.n_x].nnz or off[:, :lay.n_x].nnz or off[lay.i_sig_w:].nnz:
            raise ControllerError("DAQP back end: the QP's Hessian must be diagonal outside its input block")
        rows, lo_src, up_src, w_lo, w_up, rho_lo, rho_up, soft = [], [], [], [], [], [], [], []
        n_u = lay.n_u
        lo_src += list(range(ctrl.r_ubox, ctrl.r_ubox + n_u))  # simple bounds: the input box, as U
        up_src += lo_src
        w_lo += [0.0] * n_u; w_up += [0.0] * n_u; rho_lo += [0.0] * n_u; rho_up += [0.0] * n_u
        soft += [False] * n_u

        def add(stage, state, lo_row, up_row, wl=0.0, wu=0.0, rl=0.0, ru=0.0, is_soft=False):
            rows.append((stage, state)); lo_src.append(lo_row); up_src.append(up_row)
            w_lo.append(wl); w_up.append(wu); rho_lo.append(rl); rho_up.append(ru); soft.append(is_soft)
        n_hard = len(ctrl._hard)
        for k in range(1, h + 1):
            for j, i in enumerate(ctrl._hard):
                r = ctrl.r_xbox + (k - 1) * n_hard + j
                add(k, i, r, r)
        ns = cs.n_soft
        self._sig_pos, soft_rows = [], []
        for n, i in enumerate(cs.soft_states):
            for k in range(1, h + 1):
                wgt = float(ctrl.q0[lay.sig(n, k)])
                soft_rows.append(len(rows))
                add(k, i, ctrl.r_soft + n * h + k - 1, ctrl.r_soft + ns * h + n * h + k - 1,
                    wgt, wgt, DAQP_SOFT_RHO, DAQP_SOFT_RHO, True)
                self._sig_pos.append(lay.sig(n, k))
        self._i_win = None
        if cs.window_state is not None:
            iw, sw, jw = cs.window_state, ctrl.x_scale[cs.window_state], lay.i_sig_w
            # σ = sw · s for a violation s of the row in scaled units: w = q0 sw, 1/ρ = P sw²
            rl, ru = (1.0 / (pd[jw + d] * sw ** 2) if pd[jw + d] > 0 else DAQP_SOFT_RHO for d in (0, 1))
            self._i_win = len(rows)
            add(ctrl._win_stage, iw, ctrl.r_win, ctrl.r_win + 1,
                float(ctrl.q0[jw]) * sw, float(ctrl.q0[jw + 1]) * sw, rl, ru, True)
            self._win_scale = float(sw)
        self._soft_rows = np.asarray(soft_rows, dtype=np.int64)
        self._sig_pos = np.asarray(self._sig_pos, dtype=np.int64)
        self._lo_src = np.asarray(lo_src, dtype=np.int64)
        self._up_src = np.asarray(up_src, dtype=np.int64)
        self._weights = tuple(np.asarray(v, dtype=float) for v in (rho_lo, rho_up, w_lo, w_up))
        self._base_sense = np.where(np.asarray(soft), _DAQP_SOFT, 0).astype(np.intc)
        self._weights_xu = (pd[nx:lay.n_x].reshape(h, nx), pmat[lay.n_x:lay.i_sig_w, lay.n_x:lay.i_sig_w].toarray())
        self._row_states = rows
        self.cond = CondensedHorizonQP(nx, nu, h, *self._weights_xu, rows)
        m = self._lo_src.size
        self._bl, self._bu = np.empty(m), np.empty(m)
        self._soft_state_pos = self.cond.row_pos[self._soft_rows]  # soft rows never move
        self._soft_lo_src = self._lo_src[n_u + self._soft_rows]
        self._soft_up_src = self._up_src[n_u + self._soft_rows]
        self._z = np.zeros(lay.n)
        self._cold = True
        self.model = None
        self._condense = None
        self._ldp = False

    def _ldp_possible(self) -> bool:
        """Whether to use the least-distance form: from :data:`DAQP_LDP_MIN_HORIZON` stages on, where
        the Riccati recursion applies (:func:`~.condensed.riccati_applicable`)."""
        lay = self.ctrl.lay
        return lay.h >= DAQP_LDP_MIN_HORIZON and riccati_applicable(self._weights_xu[1], lay.h, lay.nu)

    # -- per step ------------------------------------------------------------------------
    def _vectors(self, q, lo, up) -> None:
        """f, and the bounds of the simple bounds and of the dense rows, from the sparse q, l, u."""
        ctrl, n_u = self.ctrl, self.cond.n_u
        lay = ctrl.lay
        self.cond.linear_term(q[lay.nx:lay.n_x], q[lay.n_x:lay.i_sig_w])
        np.take(lo, self._lo_src, out=self._bl)
        np.take(up, self._up_src, out=self._bu)
        self.cond.shift_bounds(self._bl[n_u:], self._bu[n_u:])

    def _dynamics(self, lo, a=None, b=None) -> None:
        ctrl, cond = self.ctrl, self.cond
        nx = ctrl.lay.nx
        if a is None:
            cond.set_free_response_lti(lo[:nx], lo[ctrl.r_dyn:ctrl.r_dyn + nx])
        elif self._ldp:  # the least-distance form from the stage blocks (one CasADi call)
            cond.update()
        elif self._condense is not None:  # Γ and g straight into the condensed QP's arrays
            self._condense()
            cond.from_gamma()
        else:
            cond.set_dynamics(a, b)
            cond.set_free_response(a, lo[ctrl.r_dyn:ctrl.r_xbox].reshape(ctrl.lay.h, nx), lo[:nx])

    def setup(self, a, b, q, lo, up) -> None:
        """Γ, the Hessian and DAQP's workspace on the first step's QP."""
        import daqp

        cond, lay = self.cond, self.ctrl.lay
        cond.set_dynamics(a, b)
        if self.lti:
            cond.set_lti(a[0])
        elif self._stage_blocks is not None and self._ldp_possible():
            # lo[:nx] is x̃_0 of the step's vectors, written in place every step (_step_buffers)
            self.cond = cond = LDPHorizonQP(lay.nx, lay.nu, lay.h, *self._weights_xu, self._row_states,
                                            self._stage_blocks, lo[:lay.nx])
            self._ldp = True
        elif self._stage_blocks is not None:
            fn = casadi_condensing(lay.h, lay.nx, lay.nu)
            self._condense = BufferedCall(fn, [self._stage_blocks, lo[:lay.nx]], [cond.gamma, cond.g])
        self._dynamics(lo, None if self.lti else a, b)
        self._vectors(q, lo, up)
        self.model = daqp.Model()
        self.model.settings = {"iter_limit": DAQP_ITER_PER_MAX_ITER * self.ctrl.settings.max_iter}
        flag = self.model.setup(cond.hessian, cond.f, cond.rows, self._bu, self._bl, self._base_sense.copy())
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise ControllerError(f"DAQP setup failed: {DAQP_STATUS.get(flag, f'exit flag {flag}')}")
        self.model.soft_weights(*self._weights)

    def solve(self, q, lo, up, a=None, b=None, window_stage=None):
        """Solve the step's QP (sparse q, l, u; LTV: its stage matrices a, b; the window's new
        stage if it moved). Returns ``(status, iterations, ok, z)`` with ``z`` the sparse
        decision vector (None on failure)."""
        cond = self.cond
        structural = a is not None
        self._dynamics(lo, a, b)
        if window_stage is not None and self._i_win is not None:
            cond.set_row_state(self._i_win, window_stage, self.ctrl.structure.window_state)
            structural = True
        self._vectors(q, lo, up)
        data = {"f": cond.f, "bupper": self._bu, "blower": self._bl}
        if structural:  # (the least-distance form's Hessian is the identity throughout)
            data.update(A=cond.rows) if self._ldp else data.update(H=cond.hessian, A=cond.rows)
        if self._cold:  # after a failure: an empty working set (DAQP may keep the array it is given)
            data["sense"] = self._base_sense.copy()
        self.model.update(**data)
        x, _, flag, info = self.model.solve()
        ok = flag in DAQP_ACCEPTED
        self._cold = not ok
        status = DAQP_STATUS.get(flag, f"exit flag {flag}")
        if not ok:
            return status, info["iterations"], False, None
        return status, info["iterations"], True, self._decision(x, lo, up)

    def _decision(self, u, lo, up) -> np.ndarray:
        """The sparse decision vector: x̃_0, X = Γ U + g, U, and the slacks = the rows' violations."""
        ctrl, z = self.ctrl, self._z
        lay = ctrl.lay
        u, states = self.cond.solution(u)
        z[:lay.nx] = lo[:lay.nx]
        z[lay.nx:lay.n_x] = states
        z[lay.n_x:lay.i_sig_w] = u
        states = z[lay.nx:lay.n_x]
        if self._soft_rows.size:
            xs = states[self._soft_state_pos]
            viol = np.maximum(lo[self._soft_lo_src] - xs, xs - up[self._soft_up_src])
            z[self._sig_pos] = np.maximum(viol, 0.0, out=viol)
        if self._i_win is not None:
            xw = float(states[self.cond.row_pos[self._i_win]])
            z[lay.i_sig_w] = self._win_scale * max(float(lo[ctrl.r_win]) - xw, 0.0)
            z[lay.i_sig_w + 1] = self._win_scale * max(xw - float(up[ctrl.r_win + 1]), 0.0)
        return z


class _LTIMixin:
    """ZOH-discretised linear model: exact for a linear model (a linear surrogate), the Jacobian
    linearisation at the plan's (or the default) operating point otherwise (the registry's
    :func:`~sindyc_ev.control.registry.make_controller` refuses a nonlinear model for ``qp``)."""

    #: Give out-of-reach soft-limit rows infinite bounds (:meth:`_QPBase._screen_soft_rows`): an
    #: ADMM iteration pays for every finite row; an active-set method never adds an inactive one.
    _screen_unreachable = True

    def _prepare_model(self):
        m = self.model
        if self.plan is not None:
            x_op = np.asarray(self.plan.states).mean(axis=0)
            u_op = np.asarray(self.plan.inputs).mean(axis=0)
        else:
            x_op, u_op = m.default_x0(), self._u_prev
        ad, bd, cd = discrete_affine(m, x_op, u_op, self.settings.dt_s)
        h = self.settings.horizon_steps
        self._ad, self._bd, self._cd = ad, bd, cd
        # c̃ = (A x_ref + c − x_ref) / scale with x_ref = mask ∘ x: an affine map of the measured x
        self._c_gain = (ad - np.eye(ad.shape[0])) * self._offset_mask[None, :] / self.x_scale[:, None]
        self._c_offset = cd / self.x_scale
        self._c = np.empty(ad.shape[0])
        self._a_scaled, self._b_scaled, _ = self._scaled_stage_matrices(ad[None], bd[None], cd[None],
                                                                       np.zeros(ad.shape[0]))
        self._reach_maps = self._lti_reach_maps(self._a_scaled[0], self._b_scaled[0], h)
        self._a_scaled = np.repeat(self._a_scaled, h, 0)
        self._b_scaled = np.repeat(self._b_scaled, h, 0)

    def _lti_reach_maps(self, a, b, h):
        """(Φ, S, R, m) with the reachable box of stage k = Φ_k x̃_0 + S_k c̃ + m_k ± R_k: Φ_k = Ã^k,
        S_k = Σ_{j<k} Ã^j, m_k = S_k B̃ ũ_mid, R_k = Σ_{j<k} |Ã^j B̃| ũ_half (exact for box inputs)."""
        box = self._input_box()
        if box is None:
            return None
        umid, uhalf = box
        powers = [np.eye(a.shape[0])]
        for _ in range(h):
            powers.append(a @ powers[-1])
        phi = np.stack(powers[1:])
        s_cum = np.cumsum(np.stack(powers[:-1]), axis=0)
        radius = np.cumsum(np.stack([np.abs(p @ b) @ uhalf for p in powers[:-1]]), axis=0)
        return phi, s_cum, radius, s_cum @ (b @ umid)

    def _step_data(self, x, t_s):
        """Scaled dynamics and q, l, u of the step at ``t_s`` from measured ``x``."""
        data = self.cost.data(t_s, x, self._u_prev)
        c = np.matmul(self._c_gain, x, out=self._c)  # the same for every stage
        c += self._c_offset
        q, lo, up = self._step_vectors(x, data, c)
        if self._reach_maps is not None and self._screen_unreachable:
            phi, s_cum, radius, m = self._reach_maps
            self._screen_soft_rows((phi @ lo[:self.lay.nx] + s_cum @ c + m, radius), lo, up)
        return self._a_scaled, self._b_scaled, q, lo, up


class OSQPMPC(_LTIMixin, _QPBase):
    """QP-MPC on a linear model through OSQP directly (setup once, ``update`` per step)."""

    name = "qp-osqp"

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)  # LTI: the matrix changes only with the window
        win = self._window_update()
        if win is not None:
            self.solver.update(q=q, l=lo, u=up, Ax=win[0], Ax_idx=win[1])
        else:
            self.solver.update(q=q, l=lo, u=up)
        res = self._osqp_solve(x, self._last)
        u, self._last = self._record(t_s, t0, res.info.status, res.info.iter, res.x, x)
        return u, self._last


class DAQPMPC(_LTIMixin, _QPBase):
    """QP-MPC on a linear model, the QP condensed onto the inputs and solved by DAQP.

    The same sparse QP as :class:`OSQPMPC`, condensed once (Γ, Hessian and rows are constant for
    an LTI model, so DAQP factorises once); per step only the linear term and the bounds change,
    and DAQP starts from the previous working set shifted by one stage (:class:`DAQPBackend`).
    """

    name = "qp-daqp"
    _screen_unreachable = False  # DAQP never adds a row that cannot be active: screening costs only

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        self.solver = DAQPBackend(self, lti=True)
        self.solver.setup(a, b, q, lo, up)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        moved = self._window_update() is not None
        status, iters, ok, z = self.solver.solve(q, lo, up, window_stage=self._win_stage if moved else None)
        u, self._last = self._record(t_s, t0, status, iters, z, x, ok=ok)
        return u, self._last


class QPMPC(_LTIMixin, _QPBase):
    """The same QP written in CVXPY with ``Parameter``s (DPP, compiled once), solved by OSQP.

    Equality rows, finite lower bounds and finite upper bounds of the shared sparse
    formulation become three vector constraints whose right-hand sides are
    parameters, and the linear cost is a parameter; CVXPY canonicalises the
    problem once and warm-starts OSQP between steps.
    """

    name = "qp"

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        import cvxpy as cp

        amat = amat.tocsr()
        # Fixed pattern: x_0 and dynamics rows are equalities; a lower (upper) bound row is
        # kept where that side can ever be finite (the soft limits of the moment may become
        # finite later); the two window rows have parameter coefficients (their active stage
        # moves near the end of the trip). CVXPY parameters must be finite: infinite bounds
        # are capped.
        cs, lay = self.structure, self.lay
        self._eq = np.arange(self.r_xbox)
        ineq = np.arange(self.r_xbox, self.r_win)
        soft_rows = np.arange(self.r_soft, self.r_sig)
        half = len(soft_rows) // 2
        self._lo_rows = np.union1d(ineq[np.isfinite(lo[ineq])], soft_rows[:half])
        self._hi_rows = np.union1d(ineq[np.isfinite(up[ineq])], soft_rows[half:])
        # One parameter vector holds the step's numbers, read through named slices: CVXPY
        # validates every parameter's value on assignment (about 0.07 ms each), so one vector
        # instead of seven parameters cuts 12 % of the step (measured, H = 20, FTP-75).
        win = cs.window_state is not None
        sizes = {"q": lay.n, "b_eq": self._eq.size, "lower": self._lo_rows.size, "upper": self._hi_rows.size}
        if win:
            sizes.update(window_stage=lay.h, window_lower=1, window_upper=1)
        ends = np.cumsum(list(sizes.values()))
        self._slices = {name: slice(int(end - n), int(end)) for (name, n), end in zip(sizes.items(), ends)}
        self._values = np.zeros(int(ends[-1]))
        self.p_data = cp.Parameter(self._values.size, name="step_data")
        par = {name: self.p_data[sl] for name, sl in self._slices.items()}
        z = cp.Variable(lay.n, name="z")
        if self.P_is_diagonal:
            obj = 0.5 * cp.sum(cp.multiply(self.P.diagonal(), cp.square(z))) + par["q"] @ z
        else:
            obj = 0.5 * cp.quad_form(z, cp.psd_wrap(self.P)) + par["q"] @ z
        cons = [amat[self._eq] @ z == par["b_eq"], amat[self._lo_rows] @ z >= par["lower"],
                amat[self._hi_rows] @ z <= par["upper"]]
        if win:
            iw, sw, h = cs.window_state, self.x_scale[cs.window_state], lay.h
            xw = z[[lay.x(k, iw) for k in range(1, h + 1)]]
            cons += [par["window_stage"] @ xw + z[lay.i_sig_w] / sw >= par["window_lower"][0],
                     par["window_stage"] @ xw - z[lay.i_sig_w + 1] / sw <= par["window_upper"][0]]
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        if not self.problem.is_dpp():
            raise ControllerError("the QP-MPC problem is not DPP; it would be recompiled every step")
        self._z, self._cp = z, cp

    def _set_parameters(self, q, lo, up) -> None:
        """The step's numbers, written into the preallocated vector, as the parameter's value."""
        v, sl = self._values, self._slices
        v[sl["q"]] = q
        v[sl["b_eq"]] = lo[self._eq]
        np.clip(lo[self._lo_rows], -_CAP, _CAP, out=v[sl["lower"]])
        np.clip(up[self._hi_rows], -_CAP, _CAP, out=v[sl["upper"]])
        if "window_stage" in sl:
            v[sl["window_stage"]] = self._window_values(self._next_win_stage)[:self.lay.h]
            v[sl["window_lower"]] = np.clip(lo[self.r_win], -_CAP, _CAP)
            v[sl["window_upper"]] = np.clip(up[self.r_win + 1], -_CAP, _CAP)
        self.p_data.value = v

    def _solver_options(self) -> dict:
        # CVXPY's canonical form is not scaled like the direct path's QP; on its rare hard steps
        # OSQP needs up to ~10x the iterations there (measured on the Duffing tracking test,
        # tests/test_user_system.py), and a slower step is better than a fallback.
        opts = {k: v for k, v in self._osqp_settings().items() if k != "verbose"}
        opts["max_iter"] = 10 * opts["max_iter"]
        return opts

    def _status(self) -> str:
        return {"optimal": "solved", "optimal_inaccurate": "solved inaccurate"}.get(self.problem.status,
                                                                                  self.problem.status)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        self._set_parameters(q, lo, up)
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the status is recorded below
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                self.problem.solve(solver=self._cp.OSQP, warm_start=True, verbose=False, **self._solver_options())
        except self._cp.error.SolverError as exc:
            return self._record(t_s, t0, f"solver error: {exc}", 0, None, x)
        iters = self.problem.solver_stats.num_iters or 0
        return self._record(t_s, t0, self._status(), iters, self._z.value, x)


class LTVMPC(_QPBase):
    """Real-time-iteration LTV-MPC: linearise along the shifted prediction, solve one QP (OSQP).

    Parameters
    ----------
    model : BaseSystem
        Nonlinear prediction model with ``casadi_rhs`` (e.g. a polynomial SINDyC surrogate);
        a discrete model's ``casadi_step`` is linearised as it is.
    cost : HorizonCost, optional
    settings : MPCSettings, default=MPCSettings()
    rk4_substeps : int, default=4
        RK4 sub-steps of the discrete prediction model that is linearised.
    """

    name = "ltv"

    def __init__(self, model, cost=None, settings: MPCSettings | None = None, rk4_substeps: int = 4):
        super().__init__(model, cost, settings)
        self.rk4_substeps = rk4_substeps

    def _prepare_model(self) -> None:
        s, lay = self.settings, self.lay
        nx, nu, h = lay.nx, lay.nu, lay.h
        if getattr(self.model, "kind", "continuous") == "discrete":
            step = self.model.casadi_stepper(s.dt_s)
        else:
            step = casadi_rk4_step(self.model.casadi_rhs, s.dt_s, self.rk4_substeps, name="ltv_step")
        x, u, xr = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x_ref", nx)
        xn = step(x, u)
        # [A | B] in reverse mode (nx adjoint sweeps; 1789 instead of 2239 SX instructions per stage
        # for the EV's physics surrogate, the same numbers)
        jac = ca.jtimes(xn, ca.vertcat(x, u), ca.DM.eye(nx), True).T
        ad, bd = jac[:, :nx], jac[:, nx:]
        # the scaled stage matrices of _scaled_stage_matrices, computed with the Jacobians: with
        # c = x_next − A x − B u, x̃_{k+1} = Ã x̃_k + B̃ ũ_k + c̃, c̃ = (A x_ref + c − x_ref) / scale
        ct = (ad @ xr + xn - ad @ x - bd @ u - xr) / ca.DM(self.x_scale)
        blocks = ca.densify(ca.horzcat(ad * ca.DM(self._a_ratio), bd * ca.DM(self._b_ratio), ct).T)
        if hasattr(ca, "cse"):  # common subexpressions once (CasADi >= 3.6)
            blocks = ca.cse(blocks)
        lin = casadi_function("ltv_lin", [x, u, xr], [blocks], s.jit)
        self._lin_fn = lin.map("ltv_lin_map", "serial", h, [2], [])  # x_ref shared by the stages
        self._lin_x, self._lin_u, self._lin_xr = np.zeros((h, nx)), np.zeros((h, nu)), np.zeros(nx)
        # stage k: [Ã_k | B̃_k | c̃_k] (nx × (nx+nu+1)); as CasADi's (nx+nu+1, nx·h) column-major output
        self._lin_out = np.zeros((h, nx, nx + nu + 1))
        self._lin = BufferedCall(self._lin_fn, [self._lin_x, self._lin_u, self._lin_xr], [self._lin_out])
        self._prev = None

    def _reference(self, x, data) -> None:
        """Linearisation trajectory, into the linearisation's input arrays: the previous prediction
        shifted by one step (or the cost's guess)."""
        xs, us = self._lin_x, self._lin_u
        if self._prev is None:
            xs[:] = data.guess_states[:-1]
            xs += x - xs[0]
            us[:] = data.guess_inputs
        else:
            xs_prev, us_prev = self._prev
            xs[:] = xs_prev[1:]
            xs[0] = x
            us[:-1] = us_prev[1:]
            us[-1] = us_prev[-1]

    def _step_data(self, x, t_s):
        data = self.cost.data(t_s, x, self._u_prev)
        self._reference(x, data)
        np.multiply(x, self._offset_mask, out=self._lin_xr)
        self._lin()
        nx, nu, out = self.lay.nx, self.lay.nu, self._lin_out
        a, b, c = out[:, :, :nx], out[:, :, nx:nx + nu], out[:, :, -1]
        q, lo, up = self._step_vectors(x, data, c)
        return a, b, q, lo, up

    def qp_backend(self) -> str:
        """The QP back end this controller uses: ``settings.qp_solver``, with ``"auto"`` resolved by
        the horizon (:data:`LTV_AUTO_DAQP_MAX_HORIZON`)."""
        s = self.settings
        if s.qp_solver == "auto":
            return "daqp" if s.horizon_steps <= LTV_AUTO_DAQP_MAX_HORIZON else "osqp"
        return s.qp_solver

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        """OSQP on the sparse QP, or DAQP on the QP condensed per step (:meth:`qp_backend`)."""
        self._daqp = self.qp_backend() == "daqp"
        if self._daqp:
            self.solver = DAQPBackend(self, lti=False, stage_blocks=self._lin_out)
            self.solver.setup(a, b, q, lo, up)
        else:
            super()._setup_solver(amat, q, lo, up, a, b)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        a, b, q, lo, up = self._step_data(x, t_s)
        if self._daqp:
            moved = self._window_update() is not None
            status, iters, ok, z = self.solver.solve(q, lo, up, a, b,
                                                     window_stage=self._win_stage if moved else None)
            u, rec = self._record(t_s, t0, status, iters, z, x, ok=ok)
            self._prev = (rec.predicted_states, rec.predicted_inputs) if rec.success else None
            self._last = rec
            return u, rec
        win = self._window_update()
        if win is None:
            self.solver.update(q=q, l=lo, u=up, Ax=self._dyn_values(a, b), Ax_idx=self._dyn_value_pos)
        else:
            self.solver.update(q=q, l=lo, u=up, Ax=np.concatenate([self._dyn_values(a, b), win[0]]),
                               Ax_idx=np.concatenate([self._dyn_value_pos, win[1]]))
        res = self._osqp_solve(x, self._last)
        u, rec = self._record(t_s, t0, res.info.status, res.info.iter, res.x, x)
        self._prev = (rec.predicted_states, rec.predicted_inputs) if rec.success else None
        self._last = rec
        return u, rec

