"""CVXPY back end: the sparse QP written with ``Parameter``s (DPP, compiled once), solved by OSQP."""

from __future__ import annotations

import time
import warnings

import numpy as np

from sindyc_ev.errors import ControllerError
from sindyc_ev.control.qp.assembly import SparseQPController
from sindyc_ev.control.qp.backend import INFEASIBLE, ITERATION_LIMIT, SOLVED, SOLVED_INACCURATE, SOLVER_ERROR, \
    QPResult
from sindyc_ev.control.qp.lti import LTIModel
from sindyc_ev.control.qp.osqp_backend import osqp_settings

__all__ = ["QPMPC", "STATUS_MAP"]

_CAP = 1e8  # stands in for an infinite bound where CVXPY needs a finite parameter value

#: CVXPY's statuses onto the shared ones (anything else: a solver error).
STATUS_MAP = {"optimal": SOLVED, "optimal_inaccurate": SOLVED_INACCURATE, "infeasible": INFEASIBLE,
              "infeasible_inaccurate": INFEASIBLE, "unbounded": INFEASIBLE, "unbounded_inaccurate": INFEASIBLE,
              "user_limit": ITERATION_LIMIT}
#: CVXPY's statuses as OSQP reports them (the record of ``qp`` says what ``qp-osqp``'s would).
_OSQP_NAMES = {"optimal": "solved", "optimal_inaccurate": "solved inaccurate"}


class QPMPC(LTIModel, SparseQPController):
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
        opts = {k: v for k, v in osqp_settings(self.settings.tol, self.settings.max_iter).items() if k != "verbose"}
        opts["max_iter"] = 10 * opts["max_iter"]
        return opts

    def _reset(self) -> None:
        super()._reset()
        self._warm = False

    def _result(self, error: str | None = None) -> QPResult:
        if error is not None:
            return QPResult(SOLVER_ERROR, f"solver error: {error}", 0, None)
        st = self.problem.status
        iters = self.problem.solver_stats.num_iters or 0
        z = self._z.value if st in _OSQP_NAMES else None
        return QPResult(STATUS_MAP.get(st, SOLVER_ERROR), _OSQP_NAMES.get(st, st), iters, z)

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        self._set_parameters(q, lo, up)
        warm, self._warm = getattr(self, "_warm", True), True
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the status is recorded below
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                self.problem.solve(solver=self._cp.OSQP, warm_start=warm, verbose=False, **self._solver_options())
        except self._cp.error.SolverError as exc:
            return self._record(t_s, t0, self._result(str(exc)), x)
        return self._record(t_s, t0, self._result(), x)

