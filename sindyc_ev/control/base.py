"""The common interface of receding-horizon controllers.

A controller is made of a prediction model (any system of the protocol), a
cost (:mod:`sindyc_ev.control.costs`: what to minimise and which limits hold)
and settings. It is built once (``setup``: the horizon problem is formulated and
compiled a single time), then stepped: ``step(measured_state, t_s)`` only sets
numbers (initial state, references, limits of the moment), warm-starts, solves
and returns the control to apply with a :class:`StepRecord` — the do-mpc
lifecycle.

A wall budget of one step (:meth:`Controller.set_step_budget`, set by the closed loop from its
``step_budget_s``) is given to the solver as its own time limit
(:class:`~sindyc_ev.control.timing.StepDeadline`): a solve that would take longer stops at the
budget, reports a failed step and the closed loop falls back.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from sindyc_ev.control.timing import StepDeadline
from sindyc_ev.errors import ControllerError
from sindyc_ev.simulation import all_finite  # noqa: F401 - the closed loop's and the tests' import of it

__all__ = ["StepRecord", "Controller", "ControllerError"]


@dataclass(slots=True)  # (slots: one is made every step)
class StepRecord:
    """What one controller step did.

    Attributes
    ----------
    t_s : float
        Time of the step.
    success : bool
        The solver converged to an acceptable solution.
    status : str
        The solver's own status (e.g. ``"Solve_Succeeded"``, ``"solved"``).
    iterations : int
        Solver iterations.
    solve_time_s : float
        Wall time of the whole step (parameter update + solve), in s.
    predicted_states : ndarray of shape (horizon + 1, n_states)
        The predicted trajectory (in the controller model's state order).
    predicted_inputs : ndarray of shape (horizon, n_inputs)
        The predicted inputs; row 0 is the control applied now.
    fallback : bool
        Set by the closed loop when this step's solution was not used.
    info : dict
        Controller-specific extras (slack, objective, ...); ``"solver_time_s"``: the wall time inside
        the solver's own solve call(s) (IPOPT/FATROP, OSQP, DAQP, CVXPY), a part of ``solve_time_s``; the NMPC's
        ``"function_time_s"``: the part of it spent evaluating the NLP's CasADi functions (what ``jit`` compiles).
    """

    t_s: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    predicted_states: np.ndarray
    predicted_inputs: np.ndarray
    fallback: bool = False
    info: dict = field(default_factory=dict)


class Controller(ABC):
    """Base class of the receding-horizon controllers.

    Parameters
    ----------
    model : BaseSystem
        Prediction model.
    cost : HorizonCost or None
        What to minimise and which limits hold (e.g. :class:`~sindyc_ev.control.costs.TrackingCost`);
        None only for a controller that needs none (a fixed policy in a test).
    settings : MPCSettings, default=MPCSettings()
        Horizon, step and solver settings.

    Subclasses implement :meth:`_build` (the problem, once, from :attr:`structure`, the
    cost's :class:`~sindyc_ev.control.costs.CostStructure`), :meth:`_solve` (one step) and,
    if they keep warm starts, :meth:`_reset`.
    """

    #: Short name used in tables and file names.
    name: str = "controller"

    def __init__(self, model, cost, settings=None) -> None:
        from sindyc_ev.control.costs import HorizonCost
        from sindyc_ev.control.settings import MPCSettings

        if cost is not None and not isinstance(cost, HorizonCost):
            raise ControllerError(f"cost must be a HorizonCost (e.g. TrackingCost), got {type(cost).__name__}")
        settings = MPCSettings() if settings is None else settings
        if not isinstance(settings, MPCSettings):
            raise ControllerError(f"settings must be an MPCSettings, got {type(settings).__name__}")
        self.model = model
        self.cost = cost
        self.settings = settings
        self._is_setup = False
        self.deadline = StepDeadline()
        self.state_names = tuple(model.state_names)
        self._state_shape = (len(self.state_names),)  # (a measured state's, checked every step)
        self.input_names = tuple(model.input_names)

    def setup(self) -> Controller:
        """Bind the cost to the model and build the horizon problem, once."""
        self.structure = self.cost.bind(self.model, self.settings) if self.cost is not None else None
        self._u_prev = self._initial_input()
        self._build()
        self._is_setup = True
        self._apply_step_budget()
        return self

    def set_step_budget(self, budget_s: float | None) -> Controller:
        """The wall budget of one :meth:`step` in s (None: none), before or after :meth:`setup`: the
        solver's time limit, so that a step ends near its budget (FATROP has none, see
        :mod:`~sindyc_ev.control.timing`)."""
        if budget_s is not None and not (
            isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0
        ):
            raise ControllerError(f"a step budget is a number of seconds > 0, got {budget_s!r}")
        self.deadline.budget_s = None if budget_s is None else float(budget_s)
        if self._is_setup:
            self._apply_step_budget()
        return self

    def _apply_step_budget(self) -> None:
        """Give the step budget to a solver with a time limit of its own (a QP back end's
        ``set_time_limit``); the NMPC reads :attr:`deadline` during its solves instead."""
        set_limit = getattr(getattr(self, "solver", None), "set_time_limit", None)
        if set_limit is not None:
            set_limit(self.deadline.budget_s)

    def _initial_input(self) -> np.ndarray:
        u0 = self.cost.initial_input() if self.cost is not None else None
        return np.zeros(self.model.n_inputs) if u0 is None else np.asarray(u0, dtype=float)

    def reset(self) -> Controller:
        """Forget the previous steps (warm starts, previous input): the next step is solved as
        the first one after :meth:`setup` was."""
        if not self._is_setup:
            raise ControllerError(f"{type(self).__name__}.reset() called before setup()")
        self._u_prev = self._initial_input()
        self._reset()
        return self

    def _reset(self) -> None:
        """Clear the subclass's warm-start state (nothing to clear by default)."""

    def step(self, measured_state, t_s: float) -> tuple[np.ndarray, StepRecord]:
        """Solve the horizon problem from ``measured_state`` at ``t_s``; return (u, record)."""
        if not self._is_setup:
            raise ControllerError(f"{type(self).__name__}.step() called before setup()")
        x = np.asarray(measured_state, dtype=float)
        if x.shape != self._state_shape or not all_finite(x):
            raise ControllerError(
                f"measured state must be {self.model.n_states} finite values {self.state_names}, got {x}"
            )
        self.deadline.start()
        u, rec = self._solve(x, float(t_s))
        if u is not None:
            self._u_prev = np.asarray(u, dtype=float)
        return u, rec

    def solver_summary(self) -> dict:
        """What the solver did beyond the step records, counted since :meth:`setup` (the closed loop
        writes it to ``metrics["solver"]``); ``{}`` for a controller with nothing to add."""
        return {}

    @abstractmethod
    def _build(self) -> None: ...

    def _require_cost(self) -> None:
        if self.structure is None:
            raise ControllerError(f"{type(self).__name__} needs a cost (e.g. TrackingCost, or the EV's EconomicCost)")

    @abstractmethod
    def _solve(self, x: np.ndarray, t_s: float) -> tuple[np.ndarray, StepRecord]: ...
