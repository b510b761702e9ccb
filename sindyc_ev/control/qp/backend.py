"""The protocol of a QP back end and the status values every back end maps its own onto.

A back end solves the controllers' QP (:mod:`.assembly`) in whatever form its solver takes
(sparse for OSQP, condensed onto the inputs for DAQP, a DPP problem for CVXPY) and returns a
:class:`QPResult`: the decision vector of the sparse QP, the solver's own status, and that
status mapped onto :data:`QP_STATUSES` (as cvxpy's ``STATUS_MAP`` per solver interface).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = [
    "QPBackend",
    "QPResult",
    "QP_STATUSES",
    "SOLVED",
    "SOLVED_INACCURATE",
    "INFEASIBLE",
    "ITERATION_LIMIT",
    "SOLVER_ERROR",
    "ACCEPTED",
]

SOLVED = "solved"
SOLVED_INACCURATE = "solved_inaccurate"
INFEASIBLE = "infeasible"
ITERATION_LIMIT = "iteration_limit"
SOLVER_ERROR = "solver_error"
#: The shared status values of a QP solve.
QP_STATUSES = (SOLVED, SOLVED_INACCURATE, INFEASIBLE, ITERATION_LIMIT, SOLVER_ERROR)
#: Statuses whose solution a controller applies.
ACCEPTED = (SOLVED, SOLVED_INACCURATE)


@dataclass(slots=True)
class QPResult:
    """One QP solve.

    Attributes
    ----------
    status : str
        One of :data:`QP_STATUSES`.
    solver_status : str
        The solver's own status (what :class:`~sindyc_ev.control.base.StepRecord` reports).
    iterations : int
    z : ndarray or None
        The sparse QP's decision vector (None when the solver gave none).
    solve_time_s : float, default=nan
        Wall time inside the solver's own solve call (what the step's ``info["solver_time_s"]`` reports).
    """

    status: str
    solver_status: str
    iterations: int
    z: np.ndarray | None
    solve_time_s: float = math.nan

    @property
    def ok(self) -> bool:
        """The solution is to be used (an accepted status and a finite decision vector)."""
        return self.status in ACCEPTED and self.z is not None and bool(np.isfinite(self.z.sum()))


class QPBackend(Protocol):
    """What a controller needs of a QP solver: set up once on the first step's QP, then solve
    each step's numbers."""

    #: Back-end name (``"osqp"``, ``"daqp"``, ``"cvxpy"``).
    name: str

    def setup(self, qp, amat, q, lo, up, a, b) -> None:
        """Build the solver's problem from the sparse QP ``qp`` (:class:`~.assembly.SparseQP`) and
        the first step's matrix ``amat``, vectors ``q``, ``lo``, ``up`` and scaled stage matrices."""

    def solve(self, q, lo, up, **step) -> QPResult:
        """Solve the step's QP (``step``: what changed in the matrix, a warm start)."""
