"""LTV-QP: real-time iteration on a nonlinear model, OSQP or DAQP."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from sindyc_ev.control.casadi_eval import BufferedCall, casadi_function, compiled_function
from sindyc_ev.control.condensed import LDPHorizonQP, casadi_condensing
from sindyc_ev.control.qp.daqp_backend import DAQPBackend
from sindyc_ev.control.qp.osqp_backend import OSQPController
from sindyc_ev.control.settings import LTV_AUTO_DAQP_MAX_HORIZON, MPCSettings
from sindyc_ev.simulation import casadi_rk4_step

__all__ = ["LTVMPC"]


class LTVMPC(OSQPController):
    """Real-time-iteration LTV-MPC: linearise along the shifted prediction, solve one QP (OSQP).

    Parameters
    ----------
    model : BaseSystem
        Nonlinear prediction model with ``casadi_rhs`` (e.g. a polynomial SINDyC surrogate);
        a discrete model's ``casadi_step`` is linearised as it is.
    cost : HorizonCost
    settings : MPCSettings, default=MPCSettings()
    rk4_substeps : int, default=4
        RK4 sub-steps of the discrete prediction model that is linearised.
    """

    name = "ltv"

    def __init__(self, model, cost, settings: MPCSettings | None = None, *, rk4_substeps: int = 4):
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
        # (compiled with settings.jit once the back end is set up, _compile_step_calls, or inside _fuse_condensing's call)
        self._lin_stage = ca.Function("ltv_lin", [x, u, xr], [blocks])
        self._lin_x, self._lin_u, self._lin_xr = np.zeros((h, nx)), np.zeros((h, nu)), np.zeros(nx)
        # stage k: [Ã_k | B̃_k | c̃_k] (nx × (nx+nu+1)); as CasADi's (nx+nu+1, nx·h) column-major output
        self._lin_out = np.zeros((h, nx, nx + nu + 1))
        self._lin = self._lin_call(self._lin_stage)
        self._vectors_in_lin = False  # the step's q, l, u in the linearisation's call (_fuse_condensing)
        self._prev = None

    def _lin_call(self, stage_fn) -> BufferedCall:
        """The linearisation's call: ``stage_fn`` (one stage) ``map``ped over the horizon, x_ref shared."""
        fn = stage_fn.map("ltv_lin_map", "serial", self.lay.h, [2], [])
        return BufferedCall(fn, [self._lin_x, self._lin_u, self._lin_xr], [self._lin_out])

    def _compile_step_calls(self) -> None:
        """The base class's, and the linearisation's own call when it is not fused with the condensing (its
        per-stage function compiled, then mapped)."""
        super()._compile_step_calls()
        if self.settings.jit and not self._vectors_in_lin:
            self._lin = self._lin_call(compiled_function(self._lin_stage))

    def _reset(self) -> None:
        super()._reset()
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
        if not self._vectors_in_lin:  # (otherwise one call, from _step_vectors: linearisation, condensing, vectors)
            self._lin()
        nx, nu, out = self.lay.nx, self.lay.nu, self._lin_out
        q, lo, up = self._step_vectors(x, data)  # (reads c̃ from the linearisation's output)
        return out[:, :, :nx], out[:, :, nx : nx + nu], q, lo, up

    def _stage_affine(self, x):
        """c̃_k read from the linearisation's output array."""
        nx, nu, h = self.lay.nx, self.lay.nu, self.lay.h
        blocks = ca.SX.sym("stage_blocks", nx + nu + 1, nx * h)  # (_lin_out, (h, nx, w) row-major: the same entries)
        return [blocks], [self._lin_out], self._c_tilde(blocks)

    def _c_tilde(self, blocks):
        """c̃_k of the stage blocks (SX, (nx + nu + 1) × nx·h, the linearisation's output): their last row."""
        nx, nu, h = self.lay.nx, self.lay.nu, self.lay.h
        return [[blocks[nx + nu, k * nx + i] for i in range(nx)] for k in range(h)]

    def qp_backend(self) -> str:
        """The QP back end this controller uses: ``settings.qp_solver``, with ``"auto"`` resolved by
        the horizon (:data:`LTV_AUTO_DAQP_MAX_HORIZON`)."""
        s = self.settings
        if s.qp_solver == "auto":
            return "daqp" if s.horizon_steps <= LTV_AUTO_DAQP_MAX_HORIZON else "osqp"
        return s.qp_solver

    def _fuse_condensing(self, cond) -> bool:
        """Let the step's linearisation also condense: one CasADi call, compiled with ``settings.jit``,
        writes the stage blocks and, for DAQP's dense path (:class:`~sindyc_ev.control.condensed.CondensedHorizonQP`
        ``cond``), Γᵀ and g (the expressions of :func:`~sindyc_ev.control.condensed.casadi_condensing`), or
        for its least-distance form (:class:`~sindyc_ev.control.condensed.LDPHorizonQP`) the Riccati
        recursion's outputs (``cond.riccati``; not with ``settings.jit``), x̃_0 from the linearisation's first
        state; returns True, as :class:`DAQPBackend` then condenses nothing."""
        ldp = isinstance(cond, LDPHorizonQP)
        if ldp and self.settings.jit:
            # compiled, the least-distance form's recursion (~2·10⁵ instructions at H = 80) takes the C compiler a
            # minute; interpreted inside the fused call, it loses the compiled linearisation: the two calls stay
            return False
        lay = self.lay
        nx, nu, h = lay.nx, lay.nu, lay.h
        xs, us, xr = ca.MX.sym("x", nx, h), ca.MX.sym("u", nu, h), ca.MX.sym("x_ref", nx)
        x0 = (xs[:, 0] - xr) / ca.DM(self.x_scale)  # x̃_0 of _step_vectors: the measured x in scaled deviations
        blocks = self._lin_stage.map("ltv_lin_map", "serial", h, [2], [])(xs, us, xr)
        if ldp:
            name, condensing, outputs = "ltv_lin_riccati", cond.riccati(blocks, x0), list(cond.riccati_outputs)
        else:
            name, condensing, outputs = (
                "ltv_lin_condense",
                casadi_condensing(h, nx, nu)(blocks, x0),
                [cond.gamma, cond.g],
            )
        sx = ca.Function(name, [xs, us, xr], [blocks, *condensing]).expand()
        lin_in = sx.sx_in()
        lin_out = sx.call(lin_in)
        # the step's q, l, u in the same call, c̃_k from the blocks' expressions
        v_in, v_arrays, vectors, _, slot0 = self._vector_parts(lambda x: ([], [], self._c_tilde(lin_out[0])))
        fused = casadi_function(name, [*lin_in, *v_in], [*lin_out, *vectors], self.settings.jit)
        self._lin = BufferedCall(
            fused,
            [self._lin_x, self._lin_u, self._lin_xr, *v_arrays],
            [self._lin_out, *outputs, self._q, self._lo, self._up],
        )
        self._vector_call, self._data_slot0 = self._lin, len(lin_in) + slot0  # (_step_vectors calls it)
        self._vectors_in_lin = True
        self._lin()  # the first step's condensing (its linearisation point and data are still in the input arrays)
        return True

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        """OSQP on the sparse QP, or DAQP on the QP condensed per step (:meth:`qp_backend`)."""
        self._daqp = self.qp_backend() == "daqp"
        if self._daqp:
            self.solver = DAQPBackend(
                self.settings.max_iter,
                lti=False,
                stage_blocks=self._lin_out,
                condense_upstream=self._fuse_condensing,
                solution_upstream=self._fuse_solution,
                jit=self.settings.jit,
            )
            self.solver.setup(self.sparse_qp(), amat, q, lo, up, a, b)
        else:
            super()._setup_solver(amat, q, lo, up, a, b)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        a, b, q, lo, up = self._step_data(x, t_s)
        if self._daqp:
            moved = self._window_update() is not None
            res = self.solver.solve(q, lo, up, a, b, window_stage=self._win_stage if moved else None)
            u, rec = self._record(t_s, t0, res, x)
            self._prev = (rec.predicted_states, rec.predicted_inputs) if rec.success else None
            self._last = rec
            return u, rec
        win = self._window_update()
        if win is None:
            ax, idx = self._dyn_values(a, b), self._dyn_value_pos
        else:
            ax = np.concatenate([self._dyn_values(a, b), win[0]])
            idx = np.concatenate([self._dyn_value_pos, win[1]])
        res = self.solver.solve(q, lo, up, ax, idx, guess=self._shifted_guess(self._last, x))
        u, rec = self._record(t_s, t0, res, x)
        self._prev = (rec.predicted_states, rec.predicted_inputs) if rec.success else None
        self._last = rec
        return u, rec
