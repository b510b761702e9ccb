"""Condensing the horizon QP onto its inputs, for a dense active-set solver (DAQP).

The sparse QP of :mod:`~sindyc_ev.control.qp.assembly` is over
``z = [x_0 … x_H, u_0 … u_{H−1}, slacks]``; its first rows fix ``x_0`` and the
dynamics ``x_{k+1} = A_k x_k + B_k u_k + c_k``. Eliminating the states,

    X = [x_1 … x_H] = Γ U + g,   Γ block lower-triangular (Γ_kj = A_{k−1} ⋯ A_{j+1} B_j),
                                 g the free response from x_0 and the c_k,

leaves a QP over the inputs ``U`` alone: ``½ Uᵀ (Γᵀ P_xx Γ + P_uu) U + (Γᵀ (P_xx g + q_x) + q_u)ᵀ U``,
and every constraint row on states becomes a dense row of Γ with its bounds shifted by g.

The parts:

:func:`condense`
    the reference: any sparse QP whose first rows are equalities that determine its first
    variables, condensed with dense linear algebra (used by the tests).
:class:`CondensedHorizonQP`
    the fast path for the horizon QP's own structure (diagonal state Hessian, constraint rows
    that each read one state at one stage): Γ and g by the stage recursion into preallocated
    buffers, the Hessian, the linear term and the shifted bounds without per-step allocation.
    Γ is computed once for an LTI model and per step (same buffers) for an LTV one.
:func:`casadi_condensing`
    Γ and g of an LTV model as one CasADi function of the stage matrices (per step).
:class:`LDPHorizonQP` and :func:`casadi_riccati_condensing`
    the LTV QP in least-distance form for DAQP: a backward Riccati recursion factorises the
    condensed Hessian, ``H = TᵀT`` with ``T⁻¹`` the closed-loop map of the recursion's gains, so
    that in ``v = T U`` the Hessian is the identity and DAQP forms nothing of size H³ per step.

Examples
--------
A scalar integrator x_{k+1} = x_k + u_k over two stages, from x_0 = 1:

>>> import numpy as np
>>> from sindyc_ev.control.condensed import prediction_matrices, free_response
>>> a, b = np.ones((2, 1, 1)), np.ones((2, 1, 1))
>>> prediction_matrices(a, b).reshape(2, 2)
array([[1., 0.],
       [1., 1.]])
>>> free_response(a, np.zeros((2, 1)), np.array([1.0])).ravel()
array([1., 1.])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "DenseQP",
    "condense",
    "prediction_matrices",
    "free_response",
    "CondensedHorizonQP",
    "casadi_condensing",
    "casadi_riccati_condensing",
    "riccati_applicable",
    "LDPHorizonQP",
]


@dataclass
class DenseQP:
    """``min ½ wᵀHw + fᵀw + constant`` s.t. ``lower ≤ A w ≤ upper``, with ``x = T w + t``.

    Attributes
    ----------
    H : ndarray (n_w, n_w)
    f : ndarray (n_w,)
    A : ndarray (m, n_w)
        The rows of the sparse QP after its equalities.
    lower, upper : ndarray (m,)
    T : ndarray (n_x, n_w)
        Eliminated variables as an affine function of the remaining ones ...
    t : ndarray (n_x,)
        ... ``x = T w + t``.
    constant : float
        Objective terms that do not depend on ``w`` (the sparse objective = condensed + constant).
    """

    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    T: np.ndarray
    t: np.ndarray
    constant: float


def condense(P, q, A, lower, upper, n_x: int, n_eq: int) -> DenseQP:
    """Condense ``½ zᵀPz + qᵀz, lower ≤ A z ≤ upper`` onto ``z[n_x:]`` (reference implementation).

    Parameters
    ----------
    P, A : array-like or scipy.sparse matrix
        Hessian (n, n) and constraint matrix (m, n).
    q, lower, upper : ndarray
    n_x : int
        Number of leading variables eliminated.
    n_eq : int
        The first ``n_eq`` rows are equalities (``lower == upper``) whose block on ``z[:n_x]`` is
        square and invertible (x_0 = measured and the dynamics: ``n_eq == n_x``).

    Returns
    -------
    DenseQP
    """
    P, A = _dense(P), _dense(A)
    q, lower, upper = (np.asarray(v, dtype=float) for v in (q, lower, upper))
    if n_eq != n_x:
        raise ValueError(f"the equalities must determine the eliminated variables: n_eq = {n_eq}, n_x = {n_x}")
    if not np.array_equal(lower[:n_eq], upper[:n_eq]):
        raise ValueError("the first n_eq rows must be equalities")
    ex, ew = A[:n_eq, :n_x], A[:n_eq, n_x:]
    t_mat = -np.linalg.solve(ex, ew)
    t_vec = np.linalg.solve(ex, lower[:n_eq])
    pxx, pxw, pww = P[:n_x, :n_x], P[:n_x, n_x:], P[n_x:, n_x:]
    h = t_mat.T @ pxx @ t_mat + t_mat.T @ pxw + pxw.T @ t_mat + pww
    f = t_mat.T @ (pxx @ t_vec + q[:n_x]) + pxw.T @ t_vec + q[n_x:]
    rest = A[n_eq:]
    shift = rest[:, :n_x] @ t_vec
    const = 0.5 * t_vec @ pxx @ t_vec + q[:n_x] @ t_vec
    return DenseQP(
        0.5 * (h + h.T),
        f,
        rest[:, :n_x] @ t_mat + rest[:, n_x:],
        lower[n_eq:] - shift,
        upper[n_eq:] - shift,
        t_mat,
        t_vec,
        float(const),
    )


def _dense(m) -> np.ndarray:
    return np.asarray(m.toarray() if hasattr(m, "toarray") else m, dtype=float)


def prediction_matrices(a, b, out=None) -> np.ndarray:
    """Γ of ``x_{k+1} = a_k x_k + b_k u_k``: shape (H, nx, H·nu), stage k+1 in row block k.

    ``out`` (same shape, zero above the block diagonal) is filled in place: the stage recursion
    Γ_{k} = a_k Γ_{k−1} on the columns of the earlier inputs, b_k on the current one.
    """
    h, nx, nu = b.shape
    if out is None:
        out = np.zeros((h, nx, h * nu))
    out[0, :, :nu] = b[0]
    for k in range(1, h):
        np.matmul(a[k], out[k - 1, :, : k * nu], out=out[k, :, : k * nu])
        out[k, :, k * nu : (k + 1) * nu] = b[k]
    return out


def free_response(a, c, x0, out=None) -> np.ndarray:
    """g of ``x_{k+1} = a_k x_k + c_k`` from ``x0``: shape (H, nx), stage k+1 in row k."""
    h, nx = c.shape
    if out is None:
        out = np.empty((h, nx))
    prev = x0
    for k in range(h):
        np.matmul(a[k], prev, out=out[k])
        out[k] += c[k]
        prev = out[k]
    return out


class CondensedHorizonQP:
    """The horizon QP condensed onto the inputs, in preallocated buffers.

    Parameters
    ----------
    nx, nu, h : int
        States, inputs, horizon.
    state_hess : ndarray (h, nx)
        Diagonal of the sparse Hessian on the states of stages 1 … H.
    input_hess : ndarray (h·nu, h·nu)
        The sparse Hessian's input block (input weights and rate terms).
    row_states : ndarray of int (n_rows, 2)
        (stage 1 … H, state) read by each constraint row (hard bounds, soft limits, window).

    After :meth:`set_dynamics` (once for an LTI model, per step for an LTV one), each step
    calls :meth:`set_free_response` (or :meth:`set_free_response_lti`), then :meth:`linear_term` and
    :meth:`shift_bounds`; :attr:`hessian` and :attr:`rows` are the dense QP's matrices.
    """

    def __init__(self, nx: int, nu: int, h: int, state_hess, input_hess, row_states):
        self.nx, self.nu, self.h = nx, nu, h
        self.n_u = nu * h
        state_hess = np.asarray(state_hess, dtype=float).reshape(h * nx)
        self._wpos = np.flatnonzero(state_hess)  # weighted (stage, state) positions in X
        self._sqrt_w = np.sqrt(state_hess[self._wpos])[:, None]
        self._w = state_hess
        self._input_hess = np.asarray(input_hess, dtype=float)
        rs = np.asarray(row_states, dtype=np.int64).reshape(-1, 2)
        self.row_pos = (rs[:, 0] - 1) * nx + rs[:, 1]  # position of each row's state in X
        self.gamma3 = np.zeros((h, nx, self.n_u))
        self.gamma = self.gamma3.reshape(h * nx, self.n_u)  # view
        self.g3 = np.zeros((h, nx))
        self.g = self.g3.reshape(h * nx)  # view
        self.hessian = np.empty((self.n_u, self.n_u))
        self.rows = np.empty((self.row_pos.size, self.n_u))
        self._gw = np.empty((self._wpos.size, self.n_u))
        self._tmp = np.empty(h * nx)
        self._g_rows = np.empty(self.row_pos.size)
        self.f = np.empty(self.n_u)
        self.states = np.empty(h * nx)

    def set_dynamics(self, a, b) -> None:
        """Γ of the stage matrices a (h, nx, nx), b (h, nx, nu); the Hessian and the rows from it."""
        prediction_matrices(a, b, out=self.gamma3)
        self.from_gamma()

    def from_gamma(self) -> None:
        """The Hessian and the rows from :attr:`gamma` (after it was written, e.g. by
        :func:`casadi_condensing` through a buffer)."""
        np.take(self.gamma, self._wpos, axis=0, out=self._gw)
        self._gw *= self._sqrt_w
        np.matmul(self._gw.T, self._gw, out=self.hessian)
        self.hessian += self._input_hess
        np.take(self.gamma, self.row_pos, axis=0, out=self.rows)

    def set_row_state(self, i_row: int, stage: int, state: int) -> None:
        """Let row ``i_row`` read ``state`` at ``stage`` (the EV's window row when its stage moves)."""
        self.row_pos[i_row] = (stage - 1) * self.nx + state
        self.rows[i_row] = self.gamma[self.row_pos[i_row]]

    def set_free_response(self, a, c, x0) -> None:
        """g from x̃_0 and the affine terms c (h, nx) by the stage recursion (LTV)."""
        free_response(a, c, x0, out=self.g3)

    def set_lti(self, a) -> None:
        """Precompute the free-response maps of a constant ``a`` (nx, nx): g = Φ x̃_0 + S c for a
        constant c, Φ_k = a^k and S_k = Σ_{j<k} a^j (stages k = 1 … H)."""
        nx, h = self.nx, self.h
        powers = np.empty((h + 1, nx, nx))
        powers[0] = np.eye(nx)
        for k in range(h):
            powers[k + 1] = a @ powers[k]
        self._phi = np.ascontiguousarray(powers[1:].reshape(h * nx, nx))
        self._s = np.ascontiguousarray(np.cumsum(powers[:-1], axis=0).reshape(h * nx, nx))

    def set_free_response_lti(self, x0, c) -> None:
        """g = Φ x̃_0 + S c of :meth:`set_lti` (c the same at every stage), in place."""
        np.matmul(self._phi, x0, out=self.g)
        np.matmul(self._s, c, out=self._tmp)
        self.g += self._tmp

    def linear_term(self, q_states, q_inputs) -> np.ndarray:
        """f = Γᵀ (P_xx g + q_x) + q_u for q_x of stages 1 … H (h·nx) and q_u (h·nu); in place."""
        np.multiply(self._w, self.g, out=self._tmp)
        self._tmp += q_states
        np.matmul(self._tmp, self.gamma, out=self.f)
        self.f += q_inputs
        return self.f

    def shift_bounds(self, lower, upper) -> None:
        """``lower −= g``, ``upper −= g`` at each row's state: the sparse rows' bounds become the
        dense rows' (in place; infinite bounds stay infinite)."""
        np.take(self.g, self.row_pos, out=self._g_rows)
        lower -= self._g_rows
        upper -= self._g_rows

    def predict(self, u) -> np.ndarray:
        """X = Γ U + g (h·nx), into :attr:`states`."""
        np.matmul(self.gamma, u, out=self.states)
        self.states += self.g
        return self.states

    def solution(self, w):
        """(U, X) of the dense QP's solution ``w`` (here w = U)."""
        return w, self.predict(w)


def casadi_condensing(h: int, nx: int, nu: int):
    """Γ and g as one CasADi SX function of the stage blocks and x̃_0 (LTV: condensing per step).

    Input 0 is ``M`` of shape (nx + nu + 1, nx·h) with ``M[:, k·nx:(k+1)·nx] = [a_k | b_k | c_k]ᵀ``
    (the layout of :class:`~sindyc_ev.control.qp.ltv.LTVMPC`'s linearisation), input 1 is x̃_0;
    output 0 is Γᵀ (h·nu, h·nx) — column-major, i.e. Γ in row-major order — and output 1 is g.
    Evaluated through ``Function.buffer`` on preallocated arrays (its ~H²·nx²·nu instructions in
    one call, where :func:`prediction_matrices` and :func:`free_response` make a numpy call per
    stage; timings in ``docs/control.md``). Not compiled: its generated C code is unrolled over the
    stages, slow to build at long horizons.
    """
    import casadi as ca

    w = nx + nu + 1
    blocks = ca.SX.sym("stage_blocks", w, nx * h)
    x0 = ca.SX.sym("x0", nx)
    rows, free = [], []
    prev, g = None, x0
    for k in range(h):
        mk = blocks[:, k * nx : (k + 1) * nx].T
        ak, bk, ck = mk[:, :nx], mk[:, nx : nx + nu], mk[:, w - 1]
        tail = ca.SX.zeros(nx, (h - k - 1) * nu)
        prev = ca.horzcat(bk, tail) if prev is None else ca.horzcat(ak @ prev[:, : k * nu], bk, tail)
        rows.append(prev)
        g = ak @ g + ck
        free.append(g)
    return ca.Function(
        "condensing",
        [blocks, x0],
        [ca.densify(ca.vertcat(*rows)).T, ca.vertcat(*free)],
        ["stage_blocks", "x0"],
        ["gamma_t", "g"],
    )


def _chol_upper(s):
    """Upper-triangular L with Lᵀ L = s, for a small symbolic s (unrolled)."""
    import casadi as ca

    n = s.shape[0]
    lmat = ca.SX.zeros(n, n)
    for i in range(n):
        d = s[i, i]
        for k in range(i):
            d = d - lmat[k, i] ** 2
        lmat[i, i] = ca.sqrt(d)
        for j in range(i + 1, n):
            e = s[i, j]
            for k in range(i):
                e = e - lmat[k, i] * lmat[k, j]
            lmat[i, j] = e / lmat[i, i]
    return lmat


def _inv_upper(lmat):
    """Inverse of a small symbolic upper-triangular matrix (back substitution, unrolled)."""
    import casadi as ca

    n = lmat.shape[0]
    x = ca.SX.zeros(n, n)
    for j in range(n):
        x[j, j] = 1.0 / lmat[j, j]
        for i in range(j - 1, -1, -1):
            e = 0
            for k in range(i + 1, j + 1):
                e = e + lmat[i, k] * x[k, j]
            x[i, j] = -e / lmat[i, i]
    return x


def input_coupling(input_hess, h: int, nu: int) -> bool:
    """Whether the input Hessian couples consecutive stages (rate terms); raises ``ValueError`` if it
    couples stages further apart (no stage-wise factorisation then)."""
    blocks = np.asarray(input_hess, dtype=float).reshape(h, nu, h, nu)
    far = [blocks[k, :, j, :] for k in range(h) for j in range(h) if abs(k - j) > 1]
    if any(np.any(m != 0) for m in far):
        raise ValueError("the input Hessian couples stages more than one apart")
    return any(np.any(blocks[k, :, k - 1, :] != 0) for k in range(1, h))


def riccati_applicable(input_hess, h: int, nu: int) -> bool:
    """Whether :func:`casadi_riccati_condensing` applies: the input Hessian couples at most consecutive
    stages and each stage's own block is positive definite (then every ``R_k + G_kᵀ P_{k+1} G_k`` is,
    and its Cholesky factor exists; DAQP regularises a singular Hessian itself, the recursion would not)."""
    try:
        input_coupling(input_hess, h, nu)
    except ValueError:
        return False
    blocks = np.asarray(input_hess, dtype=float).reshape(h, nu, h, nu)
    return all(np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0.0 for m in (blocks[k, :, k, :] for k in range(h)))


def casadi_riccati_condensing(h: int, nx: int, nu: int, state_hess, input_hess):
    """The LTV horizon QP's least-distance form as one CasADi SX function of the stage blocks.

    For the homogeneous problem (x̃_0 = 0, no affine terms) the condensed cost is
    ``½ Uᵀ H U = ½ Σ_k ‖L_k (u_k − K_k z_k)‖²`` with the gains ``K_k`` and the Cholesky factors
    ``L_kᵀ L_k = R_k + G_kᵀ P_{k+1} G_k`` of the backward Riccati recursion (``z_k = x_k``, or
    ``[x_k; u_{k−1}]`` when the input Hessian has rate terms). With ``v_k = L_k (u_k − K_k z_k)``
    the cost is ``½ ‖v‖²``; the inverse map is the closed loop
    ``z_{k+1} = (F_k + G_k K_k) z_k + G_k L_k⁻¹ v_k``, ``u_k = K_k z_k + L_k⁻¹ v_k``.

    Parameters
    ----------
    h, nx, nu : int
    state_hess : ndarray (h, nx)
        Diagonal of the sparse Hessian on the states of stages 1 … H.
    input_hess : ndarray (h·nu, h·nu)
        The sparse Hessian's input block, coupling at most consecutive stages.

    Returns
    -------
    (casadi.Function, int)
        The function and ``nz``. Input 0 is the stage blocks of :func:`casadi_condensing`, input 1
        x̃_0; outputs: ``gamma_z_t`` (h·nu, h·nz) — Γ̄ᵀ, i.e. Γ̄ row-major, with row block k
        ``z_{k+1}`` as a function of v —, ``gains_t`` (nz, h·nu) — the K_k row-major —,
        ``linv_t`` (nu, h·nu) — the L_k⁻¹ row-major —, and ``g`` (h·nx), the free response.
    """
    import casadi as ca

    state_hess = np.asarray(state_hess, dtype=float).reshape(h, nx)
    rb = np.asarray(input_hess, dtype=float).reshape(h, nu, h, nu)
    coupled = input_coupling(input_hess, h, nu)
    nz = nx + nu if coupled else nx
    w = nx + nu + 1
    blocks = ca.SX.sym("stage_blocks", w, nx * h)
    x0 = ca.SX.sym("x0", nx)
    f_mat, g_mat = [], []
    for k in range(h):
        mk = blocks[:, k * nx : (k + 1) * nx].T
        ak, bk = mk[:, :nx], mk[:, nx : nx + nu]
        if coupled:  # z = [x; u_prev]: the rate terms become stage costs on (z, u)
            f_mat.append(ca.diagcat(ak, ca.SX.zeros(nu, nu)))
            g_mat.append(ca.vertcat(bk, ca.SX.eye(nu)))
        else:
            f_mat.append(ak)
            g_mat.append(bk)

    def q_stage(k):  # state cost of stage k = 1 … H
        q = np.zeros((nz, nz))
        q[:nx, :nx] = np.diag(state_hess[k - 1])
        return ca.DM(q)

    p_next = q_stage(h)
    gains: list[Any] = [None] * h  # CasADi blocks, every stage filled by the backward pass
    linvs: list[Any] = [None] * h
    for k in range(h - 1, -1, -1):
        pg = p_next @ g_mat[k]
        sig = ca.DM(rb[k, :, k, :]) + g_mat[k].T @ pg
        y = pg.T @ f_mat[k]
        if coupled and k > 0:
            cross = np.zeros((nu, nz))
            cross[:, nx:] = rb[k, :, k - 1, :]
            y = y + ca.DM(cross)
        linv = _inv_upper(_chol_upper(0.5 * (sig + sig.T)))
        e = linv.T @ y
        gains[k], linvs[k] = -linv @ e, linv
        if k:
            p_next = q_stage(k) + f_mat[k].T @ p_next @ f_mat[k] - e.T @ e
            p_next = 0.5 * (p_next + p_next.T)
    rows, free, prev, g = [], [], None, x0
    for k in range(h):
        gb = g_mat[k] @ linvs[k]
        tail = ca.SX.zeros(nz, (h - k - 1) * nu)
        if prev is None:
            prev = ca.horzcat(gb, tail)
        else:
            prev = ca.horzcat((f_mat[k] + g_mat[k] @ gains[k]) @ prev[:, : k * nu], gb, tail)
        rows.append(prev)
        mk = blocks[:, k * nx : (k + 1) * nx].T
        g = mk[:, :nx] @ g + mk[:, w - 1]
        free.append(g)
    outs = [
        ca.densify(ca.vertcat(*rows)).T,
        ca.densify(ca.horzcat(*[m.T for m in gains])),
        ca.densify(ca.horzcat(*[m.T for m in linvs])),
        ca.vertcat(*free),
    ]
    fn = ca.Function(
        "riccati_condensing", [blocks, x0], outs, ["stage_blocks", "x0"], ["gamma_z_t", "gains_t", "linv_t", "g"]
    )
    return fn, nz


class LDPHorizonQP:
    """The LTV horizon QP in DAQP's least-distance form, per step from the stage blocks.

    In ``v = T U`` (:func:`casadi_riccati_condensing`) the condensed QP is
    ``min ½ ‖v‖² + f_vᵀ v`` with ``f_v = Nᵀ f`` (N = T⁻¹), the input box becomes the rows
    ``lower ≤ N v ≤ upper`` and each state row the row of ``Γ̄ = Γ N`` (``X = Γ̄ v + g``). DAQP
    is given the identity as Hessian, so an update of the rows only scales them (its own
    Cholesky factor of H and ``A R⁻¹`` — O(H³) per step — are not needed). The same QP as
    :class:`CondensedHorizonQP`'s: DAQP's least-distance problem is the same up to a rotation of v.

    Parameters
    ----------
    nx, nu, h, state_hess, input_hess, row_states
        As for :class:`CondensedHorizonQP`.
    stage_blocks : ndarray (h, nx, nx + nu + 1)
        The array the controller writes ``[Ã_k | B̃_k | c̃_k]`` into every step.
    x0 : ndarray (nx,)
        The array holding x̃_0 every step.

    :attr:`rows` is DAQP's constraint matrix ``[N; rows of Γ̄]``, :attr:`hessian` the identity.
    Per step: :meth:`update`, then :meth:`linear_term` and :meth:`shift_bounds`.
    """

    def __init__(self, nx: int, nu: int, h: int, state_hess, input_hess, row_states, stage_blocks, x0):
        from sindyc_ev.control.casadi_eval import BufferedCall

        self.nx, self.nu, self.h = nx, nu, h
        self.n_u = n_u = nu * h
        fn, nz = casadi_riccati_condensing(h, nx, nu, state_hess, input_hess)
        self.nz = nz
        self._w = np.asarray(state_hess, dtype=float).reshape(h * nx)
        rs = np.asarray(row_states, dtype=np.int64).reshape(-1, 2)
        self.row_pos = (rs[:, 0] - 1) * nx + rs[:, 1]  # position of each row's state in X
        self._row_pos_z = (rs[:, 0] - 1) * nz + rs[:, 1]  # ... in Z = [z_1 … z_H]
        self.gamma_z3 = np.zeros((h, nz, n_u))
        self.gamma_z = self.gamma_z3.reshape(h * nz, n_u)
        self._gains = np.zeros((h, nu, nz))
        self._linv = np.zeros((h, nu, nu))
        self.g = np.zeros(h * nx)
        #: the Riccati recursion (input 0 the stage blocks, 1 x̃_0) and the arrays it writes, for a caller
        #: that evaluates it inside its own call (then ``update(recursion=False)``)
        self.riccati = fn
        self.riccati_outputs = [self.gamma_z, self._gains, self._linv, self.g]
        self._call = BufferedCall(fn, [stage_blocks, x0], self.riccati_outputs)
        self.rows = np.zeros((n_u + rs.shape[0], n_u))
        self._n3 = self.rows[:n_u].reshape(h, nu, n_u)  # N, by stage (a view)
        self._n_diag = self.rows[:n_u].reshape(h, nu, h, nu)  # its diagonal blocks: [k, :, k, :]
        self._stages = np.arange(h)
        self.hessian = np.eye(n_u)
        self._tmp = np.zeros((h, nz))
        self._tmp_x = self._tmp[:, :nx]
        self._zv = np.empty(h * nz)
        self._u = np.empty(n_u)
        self._g_rows = np.empty(rs.shape[0])
        self.f = np.empty(n_u)
        self._fu = np.empty(n_u)
        self.states = np.empty(h * nx)

    def update(self, recursion: bool = True) -> None:
        """The factorisation, Γ̄, N and g of the step's stage blocks (``recursion=False``: already written into
        :attr:`riccati_outputs` by the caller's own call); :attr:`rows` from them."""
        if recursion:
            self._call()
        np.matmul(self._gains[1:], self.gamma_z3[:-1], out=self._n3[1:])  # u_k = K_k z_k + L_k⁻¹ v_k
        self._n_diag[self._stages, :, self._stages, :] = self._linv
        np.take(self.gamma_z, self._row_pos_z, axis=0, out=self.rows[self.n_u :])

    def set_row_state(self, i_row: int, stage: int, state: int) -> None:
        """Let row ``i_row`` read ``state`` at ``stage`` (the EV's window row when its stage moves)."""
        self.row_pos[i_row] = (stage - 1) * self.nx + state
        self._row_pos_z[i_row] = (stage - 1) * self.nz + state
        self.rows[self.n_u + i_row] = self.gamma_z[self._row_pos_z[i_row]]

    def linear_term(self, q_states, q_inputs) -> np.ndarray:
        """f_v = Γ̄ᵀ (P_xx g + q_x) + Nᵀ q_u (q_x of stages 1 … H, q_u); in place."""
        np.multiply(self._w.reshape(self.h, self.nx), self.g.reshape(self.h, self.nx), out=self._tmp_x)
        self._tmp_x += q_states.reshape(self.h, self.nx)
        np.matmul(self._tmp.reshape(-1), self.gamma_z, out=self.f)
        np.matmul(q_inputs, self.rows[: self.n_u], out=self._fu)
        self.f += self._fu
        return self.f

    def shift_bounds(self, lower, upper) -> None:
        """``lower −= g``, ``upper −= g`` at each state row's state (the rows after the input box)."""
        np.take(self.g, self.row_pos, out=self._g_rows)
        lower -= self._g_rows
        upper -= self._g_rows

    def solution(self, v):
        """(U, X) of the least-distance solution ``v``: U = N v, X = Γ̄ v + g (h·nx)."""
        np.matmul(self.rows[: self.n_u], v, out=self._u)
        np.matmul(self.gamma_z, v, out=self._zv)
        h, nx = self.h, self.nx
        np.add(self._zv.reshape(h, self.nz)[:, :nx], self.g.reshape(h, nx), out=self.states.reshape(h, nx))
        return self._u, self.states
