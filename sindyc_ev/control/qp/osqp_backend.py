"""OSQP back end: the sparse QP given to OSQP as it is (setup once, ``update`` per step)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from sindyc_ev.control.qp.assembly import SparseQPController
from sindyc_ev.control.qp.backend import INFEASIBLE, ITERATION_LIMIT, SOLVED, SOLVED_INACCURATE, SOLVER_ERROR, QPResult
from sindyc_ev.control.qp.lti import LTIModel
from sindyc_ev.errors import ControllerError

__all__ = ["OSQPBackend", "OSQPController", "OSQPMPC", "STATUS_MAP", "osqp_settings"]

#: OSQP's status strings onto the shared statuses (anything else: a solver error).
STATUS_MAP = {
    "solved": SOLVED,
    "solved inaccurate": SOLVED_INACCURATE,
    "primal infeasible": INFEASIBLE,
    "primal infeasible inaccurate": INFEASIBLE,
    "dual infeasible": INFEASIBLE,
    "dual infeasible inaccurate": INFEASIBLE,
    "maximum iterations reached": ITERATION_LIMIT,
    "run time limit reached": ITERATION_LIMIT,
}


def osqp_settings(tol: float, max_iter: int) -> dict:
    """OSQP's settings for an :class:`~sindyc_ev.control.settings.MPCSettings` ``tol`` and ``max_iter``."""
    return {
        "verbose": False,
        "warm_starting": True,
        "polishing": False,
        "eps_abs": 100 * tol,
        "eps_rel": 100 * tol,
        "max_iter": 40 * max_iter,
        "adaptive_rho": True,
        "check_termination": 10,
    }


class OSQPBackend:
    """The sparse QP given to OSQP as it is: set up once, then ``update`` (vectors, and the matrix
    values that changed) and solve, warm-started from the previous primal and dual solution
    shifted by one stage.

    Parameters
    ----------
    tol : float
    max_iter : int
        :class:`~sindyc_ev.control.settings.MPCSettings` values (see :func:`osqp_settings`).
    name : str, default="qp-osqp"
        The controller's name, in error messages.
    """

    name = "osqp"

    def __init__(self, tol: float, max_iter: int, owner: str = "qp-osqp"):
        self.settings = osqp_settings(tol, max_iter)
        self.owner = owner
        self.raw: Any = None  # the osqp.OSQP of setup() (osqp ships no type information)
        self._y_prev = None

    def setup(self, qp, amat, q, lo, up, a=None, b=None, model_name: str = "?") -> None:
        """OSQP set up on the first step's QP (OSQP's own exception becomes a ControllerError)."""
        for name, value in (("P", qp.P.data), ("A", amat.data), ("q", q), ("l", lo), ("u", up)):
            bad = np.isnan(value) if name in ("l", "u") else ~np.isfinite(value)
            if np.any(bad):
                raise ControllerError(
                    f"{self.owner}: the QP's {name} has NaN/inf entries: the prediction model "
                    f"({model_name}) gives non-finite matrices (a surrogate "
                    "with dt_s <= 0 or non-finite coefficients?); check it with sindyc-ev identify"
                )
        self._row_next = qp.row_next
        self._y_guess = np.empty(qp.rows["m"])
        self._problem = (sp.triu(qp.P, format="csc"), q.copy(), amat.copy(), lo.copy(), up.copy())
        self._setup_raw()

    def _setup_raw(self) -> None:
        self.raw = osqp.OSQP()
        try:
            self.raw.setup(*self._problem, **self.settings)
        except Exception as exc:  # noqa: BLE001 - osqp raises its own ValueError/OSQPException types
            raise ControllerError(
                f"{self.owner}: OSQP refused the QP ({type(exc).__name__}: {exc}); the "
                "prediction model or the settings give an invalid problem"
            ) from exc

    def set_time_limit(self, seconds: float | None) -> None:
        """OSQP's ``time_limit`` (a step budget; None or 0: none), kept across :meth:`reset`."""
        limit = 0.0 if seconds is None else float(seconds)
        if self.settings.get("time_limit", 0.0) == limit:
            return
        self.settings["time_limit"] = limit
        if self.raw is not None:
            self.raw.update_settings(time_limit=limit)

    def reset(self) -> None:
        """Set OSQP up again on the first step's QP: the next solve is the first one's (OSQP keeps
        its iterate and adapted step size ρ between solves)."""
        self._y_prev = None
        self._setup_raw()

    def solve(self, q, lo, up, ax=None, ax_idx=None, guess=None) -> QPResult:
        """Update the vectors (and the matrix values ``ax`` at ``ax_idx``), warm-start from the
        primal ``guess`` with the previous dual shifted by a stage (when both exist), solve."""
        if ax is None:
            self.raw.update(q=q, l=lo, u=up)
        else:
            self.raw.update(q=q, l=lo, u=up, Ax=ax, Ax_idx=ax_idx)
        if guess is not None and self._y_prev is not None:
            self.raw.warm_start(x=guess, y=np.take(self._y_prev, self._row_next, out=self._y_guess))
        t0 = time.perf_counter()
        res = self.raw.solve(raise_error=False)
        t_solve = time.perf_counter() - t0
        status = STATUS_MAP.get(res.info.status, SOLVER_ERROR)
        self._y_prev = res.y if status in (SOLVED, SOLVED_INACCURATE) else None
        return QPResult(status, res.info.status, res.info.iter, res.x, t_solve)


class OSQPController(SparseQPController):
    """A sparse-QP controller on :class:`OSQPBackend` (the default back end)."""

    def _setup_solver(self, amat, q, lo, up, a, b) -> None:
        self.solver = OSQPBackend(self.settings.tol, self.settings.max_iter, self.name)
        self.solver.setup(self.sparse_qp(), amat, q, lo, up, model_name=getattr(self.model, "name", "?"))

    def _osqp_settings(self) -> dict:
        return osqp_settings(self.settings.tol, self.settings.max_iter)


class OSQPMPC(LTIModel, OSQPController):
    """QP-MPC on a linear model through OSQP directly (setup once, ``update`` per step)."""

    name = "qp-osqp"

    def _solve(self, x, t_s):
        t0 = time.perf_counter()
        _, _, q, lo, up = self._step_data(x, t_s)  # LTI: the matrix changes only with the window
        win = self._window_update()
        ax, idx = (None, None) if win is None else win
        res = self.solver.solve(q, lo, up, ax, idx, guess=self._shifted_guess(self._last, x))
        u, self._last = self._record(t_s, t0, res, x)
        return u, self._last
