"""CVXPY back end: the sparse QP written with ``Parameter``s (DPP, compiled once), solved by OSQP."""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp

from sindyc_ev.control.qp.assembly import SparseQPController
from sindyc_ev.control.qp.backend import INFEASIBLE, ITERATION_LIMIT, SOLVED, SOLVED_INACCURATE, SOLVER_ERROR, QPResult
from sindyc_ev.control.qp.lti import LTIModel
from sindyc_ev.control.qp.osqp_backend import osqp_settings
from sindyc_ev.errors import ControllerError

__all__ = ["CVXPYBackend", "QPMPC", "STATUS_MAP"]

_CAP = 1e8  # stands in for an infinite bound where CVXPY needs a finite parameter value

#: CVXPY's statuses onto the shared ones (anything else: a solver error).
STATUS_MAP = {
    "optimal": SOLVED,
    "optimal_inaccurate": SOLVED_INACCURATE,
    "infeasible": INFEASIBLE,
    "infeasible_inaccurate": INFEASIBLE,
    "unbounded": INFEASIBLE,
    "unbounded_inaccurate": INFEASIBLE,
    "user_limit": ITERATION_LIMIT,
}
#: CVXPY's statuses as OSQP reports them (the record of ``qp`` says what ``qp-osqp``'s would).
_OSQP_NAMES = {"optimal": "solved", "optimal_inaccurate": "solved inaccurate"}


class CVXPYBackend:
    """The sparse QP written in CVXPY with ``Parameter``s (DPP, compiled once), solved by OSQP.

    Equality rows, finite lower bounds and finite upper bounds of the shared sparse
    formulation become three vector constraints whose right-hand sides are
    parameters, and the linear cost is a parameter; CVXPY canonicalises the
    problem once and warm-starts OSQP between steps.

    Parameters
    ----------
    tol : float
    max_iter : int
        :class:`~sindyc_ev.control.settings.MPCSettings` values (OSQP's settings,
        :func:`~.osqp_backend.osqp_settings`, with ten times the iterations).
    """

    name = "cvxpy"

    def __init__(self, tol: float, max_iter: int):
        # CVXPY's canonical form is not scaled like the direct path's QP; on its rare hard steps
        # OSQP needs up to ~10x the iterations there (measured on the Duffing tracking test,
        # tests/test_user_system.py), and a slower step is better than a fallback.
        self.options = {k: v for k, v in osqp_settings(tol, max_iter).items() if k != "verbose"}
        self.options["max_iter"] = 10 * self.options["max_iter"]
        self._warm = True

    def setup(self, qp, amat, q, lo, up, a=None, b=None) -> None:
        """The DPP problem of ``qp``, its row pattern from the first step's bounds ``lo``, ``up``."""
        import cvxpy as cp

        amat = amat.tocsr()
        # Fixed pattern: x_0 and dynamics rows are equalities; a lower (upper) bound row is
        # kept where that side can ever be finite (the soft limits of the moment may become
        # finite later); the two window rows have parameter coefficients (their active stage
        # moves near the end of the trip). CVXPY parameters must be finite: infinite bounds
        # are capped.
        lay, rows = qp.lay, qp.rows
        self._h, self._r_win = lay.h, rows["win"]
        self._eq = np.arange(rows["xbox"])
        ineq = np.arange(rows["xbox"], rows["win"])
        soft_rows = np.arange(rows["soft"], rows["sig"])
        half = len(soft_rows) // 2
        self._lo_rows = np.union1d(ineq[np.isfinite(lo[ineq])], soft_rows[:half])
        self._hi_rows = np.union1d(ineq[np.isfinite(up[ineq])], soft_rows[half:])
        # One parameter vector holds the step's numbers, read through named slices: CVXPY
        # validates every parameter's value on assignment, so one vector instead of seven
        # parameters is the cheaper step.
        win = qp.window_state is not None
        sizes = {"q": lay.n, "b_eq": self._eq.size, "lower": self._lo_rows.size, "upper": self._hi_rows.size}
        if win:
            sizes.update(window_stage=lay.h, window_lower=1, window_upper=1)
        ends = np.cumsum(list(sizes.values()))
        self._slices = {name: slice(int(end - n), int(end)) for (name, n), end in zip(sizes.items(), ends)}
        self._values = np.zeros(int(ends[-1]))
        self.p_data = cp.Parameter(self._values.size, name="step_data")
        par = {name: self.p_data[sl] for name, sl in self._slices.items()}
        z = cp.Variable(lay.n, name="z")
        if sp.triu(qp.P, 1).nnz == 0:
            obj = 0.5 * cp.sum(cp.multiply(qp.P.diagonal(), cp.square(z))) + par["q"] @ z
        else:
            obj = 0.5 * cp.quad_form(z, cp.psd_wrap(qp.P)) + par["q"] @ z
        cons = [
            amat[self._eq] @ z == par["b_eq"],
            amat[self._lo_rows] @ z >= par["lower"],
            amat[self._hi_rows] @ z <= par["upper"],
        ]
        if win:
            iw, sw, h = qp.window_state, qp.window_scale, lay.h
            xw = z[[lay.x(k, iw) for k in range(1, h + 1)]]
            cons += [
                par["window_stage"] @ xw + z[lay.i_sig_w] / sw >= par["window_lower"][0],
                par["window_stage"] @ xw - z[lay.i_sig_w + 1] / sw <= par["window_upper"][0],
            ]
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        if not self.problem.is_dpp():
            raise ControllerError("the QP-MPC problem is not DPP; it would be recompiled every step")
        self._z, self._cp = z, cp

    def set_time_limit(self, seconds: float | None) -> None:
        """OSQP's ``time_limit`` through CVXPY (a step budget; None: none)."""
        if seconds is None:
            self.options.pop("time_limit", None)
        else:
            self.options["time_limit"] = float(seconds)

    def set_parameters(self, q, lo, up, window_stage: int) -> None:
        """The step's numbers, written into the preallocated vector, as the parameter's value."""
        v, sl = self._values, self._slices
        v[sl["q"]] = q
        v[sl["b_eq"]] = lo[self._eq]
        np.clip(lo[self._lo_rows], -_CAP, _CAP, out=v[sl["lower"]])
        np.clip(up[self._hi_rows], -_CAP, _CAP, out=v[sl["upper"]])
        if "window_stage" in sl:
            stage = v[sl["window_stage"]]
            stage[:] = 0.0
            stage[window_stage - 1] = 1.0
            v[sl["window_lower"]] = np.clip(lo[self._r_win], -_CAP, _CAP)
            v[sl["window_upper"]] = np.clip(up[self._r_win + 1], -_CAP, _CAP)
        self.p_data.value = v

    def reset(self) -> None:
        """The next solve starts cold (OSQP set up again by CVXPY), as the first one."""
        self._warm = False

    def solve(self, q, lo, up, window_stage: int) -> QPResult:
        """Solve the step's QP (``window_stage``: the stage of the window rows)."""
        self.set_parameters(q, lo, up, window_stage)
        warm, self._warm = self._warm, True
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the status is recorded below
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                self.problem.solve(solver=self._cp.OSQP, warm_start=warm, verbose=False, **self.options)
        except self._cp.error.SolverError as exc:
            return QPResult(SOLVER_ERROR, f"solver error: {exc}", 0, None, time.perf_counter() - t0)
        return self.result(time.perf_counter() - t0)

    def result(self, solve_time_s: float = float("nan")) -> QPResult:
        """The result of the problem's last solve (``solve_time_s``: the wall time of ``problem.solve``)."""
        st = self.problem.status
        iters = self.problem.solver_stats.num_iters or 0
        z = self._z.value if st in _OSQP_NAMES else None
        return QPResult(STATUS_MAP.get(st, SOLVER_ERROR), _OSQP_NAMES.get(st, st), iters, z, solve_time_s)


class QPMPC(LTIModel, SparseQPController):
    """QP-MPC on a linear model: the shared sparse QP through CVXPY (:class:`CVXPYBackend`)."""

    name = "qp"

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        self.solver = CVXPYBackend(self.settings.tol, self.settings.max_iter)
        self.solver.setup(self.sparse_qp(), amat, q, lo, up)

    @property
    def problem(self):
        """The CVXPY problem (DPP)."""
        return self.solver.problem

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)
        return self._record(t_s, t0, self.solver.solve(q, lo, up, self._next_win_stage), x)
