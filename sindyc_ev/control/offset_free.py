"""Offset-free MPC for every controller: disturbance estimates and a steady-state target.

A model that differs from the plant settles away from a set point. Offset-free MPC
(Pannocchia & Rawlings, 2003; Muske & Badgwell, 2002) estimates constant disturbances with the
state (:class:`~sindyc_ev.estimation.model.EstimationModel`, ``disturbance="output"`` or
``"input"``) and lets every controller act on the model corrected by them, without changing the
controller:

``"output"`` (``y = x + d`` on the measured states)
    the references and soft limits of a disturbed state are shifted by ``−d`` (the model must
    reach ``r − d`` for the plant to be at ``r``);
``"input"`` (the plant is the model driven by ``u + d``)
    the controller's input is the model's, the plant gets ``u − d`` (clipped onto its bounds);
    the input bounds of the horizon problem stay the model's.

Both compute a *steady-state target*: the model input ``u_s`` that holds the weighted states at
their (shifted) references at the end of the horizon, by Gauss–Newton on
``f(x_s, u_s) = 0`` with CasADi's Jacobians (:func:`steady_target`); it becomes every input's
reference, so the input weight no longer pulls the steady state off the set point.
:class:`OffsetFreeCost` wraps any :class:`~sindyc_ev.control.costs.HorizonCost`;
:class:`OffsetFreeController` wraps a controller set up on one and takes the estimates
(:meth:`~OffsetFreeController.set_disturbance`, called by the closed loop).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sindyc_ev.control.costs import CostStructure, CostWrapper, HorizonCost, StepData
from sindyc_ev.errors import ControllerError, ParameterError

__all__ = ["OFFSET_FREE_MODES", "OffsetFreeController", "OffsetFreeCost", "steady_target"]

#: Disturbance models of offset-free MPC.
OFFSET_FREE_MODES = ("output", "input")


def steady_target(
    model, fixed: dict, u_guess, x_guess, *, iterations: int = 30, reg: float = 1e-6, fixed_inputs: dict | None = None
):
    """A steady state ``(x_s, u_s)`` of ``model`` with the states of ``fixed`` ``{index: value}``.

    Gauss–Newton on the residuals ``f(x_s, u_s)`` (the right-hand side; a discrete model's secant
    rate), ``x_s,i − value`` and a small pull ``reg · (u_s − u_guess)`` that picks one solution
    when there are more inputs than fixed states; scaled by the model's :attr:`scales`, clipped onto
    the input bounds. ``fixed_inputs`` ``{index: value}``: inputs held at a value, not solved for
    (measured disturbances). Returns None when no finite target is found.
    """
    nx, nu = model.n_states, model.n_inputs
    xs_scale = model.scale_vector(model.state_names)
    us_scale = model.scale_vector(model.input_names)
    lo, hi = model.bounds_arrays("input")
    x = np.array(x_guess, dtype=float)
    u = np.clip(np.array(u_guess, dtype=float), lo, hi)
    held_at = dict(fixed_inputs or {})
    held = np.array(sorted(held_at), dtype=int)
    held_val = np.array([held_at[j] for j in held], dtype=float)
    u[held] = held_val
    idx = np.array(sorted(fixed), dtype=int)
    val = np.array([fixed[i] for i in idx], dtype=float)
    u_ref = u.copy()
    for i, v in zip(idx, val):
        x[i] = v
    for _ in range(iterations):
        a, b, f = (np.array(m, dtype=float) for m in model.casadi_jacobians(x, u))
        f = f.ravel()
        res = np.concatenate([f / xs_scale, (x[idx] - val) / xs_scale[idx], reg * (u - u_ref) / us_scale])
        jac = np.zeros((res.size, nx + nu))
        jac[:nx, :nx] = a * xs_scale[None, :] / xs_scale[:, None]
        jac[:nx, nx:] = b * us_scale[None, :] / xs_scale[:, None]
        jac[nx + np.arange(idx.size), idx] = 1.0
        jac[nx + idx.size :, nx:] = reg * np.eye(nu)
        jac[:, nx + held] = 0.0  # held inputs do not move (the minimum-norm step leaves them)
        step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        if not np.all(np.isfinite(step)):
            return None
        x = x + step[:nx] * xs_scale
        u = np.clip(u + step[nx:] * us_scale, lo, hi)
        u[held] = held_val
        if np.max(np.abs(step)) < 1e-9:
            break
    return (x, u) if np.all(np.isfinite(x)) and np.all(np.isfinite(u)) else None


class OffsetFreeCost(CostWrapper):
    """``cost`` with its references shifted by the disturbance estimates and a steady-state target.

    Parameters
    ----------
    cost : HorizonCost
        The cost to make offset-free (e.g. a :class:`~sindyc_ev.control.costs.TrackingCost`).
    mode : {"output", "input"}
        The disturbance model (see the module docstring).
    """

    def __init__(self, cost: HorizonCost, mode: str = "output"):
        if not isinstance(cost, HorizonCost):
            raise ParameterError(f"cost must be a HorizonCost, got {type(cost).__name__}")
        if mode not in OFFSET_FREE_MODES:
            raise ParameterError(f"mode must be one of {', '.join(OFFSET_FREE_MODES)}, got {mode!r}")
        super().__init__(cost)
        self.mode = mode
        self.disturbance: dict = {}
        self.target = None

    def bind(self, model, settings) -> CostStructure:
        cs = self.cost.bind(model, settings)
        self._model, self._cs = model, cs
        return dataclasses.replace(cs, input_referenced=None)  # every input tracks the target's

    def _state_shift(self) -> np.ndarray:
        """``d`` per state of the model (output mode; 0 where a state has no disturbance)."""
        model = self._model
        shift = np.zeros(model.n_states)
        if self.mode == "output":
            for name, d in self.disturbance.items():
                if name in model.state_names:
                    shift[model.states.index(name)] = d
        return shift

    def input_shift(self) -> np.ndarray:
        """``d`` per input of the model (input mode; zeros otherwise)."""
        model = self._model
        shift = np.zeros(model.n_inputs)
        if self.mode == "input":
            for name, d in self.disturbance.items():
                if name in model.input_names:
                    shift[model.inputs.index(name)] = d
        return shift

    def data(self, t_s: float, x: np.ndarray, u_prev: np.ndarray) -> StepData:
        data = self.cost.data(t_s, x, u_prev)
        shift = self._state_shift()
        cs = self._cs
        if np.any(shift):
            data.state_ref = data.state_ref - shift
            data.guess_states = data.guess_states.copy()
            data.guess_states[1:] -= shift
            soft = list(cs.soft_states)
            if soft:
                data.soft_lower = data.soft_lower - shift[soft]
                data.soft_upper = data.soft_upper - shift[soft]
        fixed = {int(i): float(data.state_ref[-1, i]) for i in np.flatnonzero(cs.state_weight > 0)}
        u_guess = u_prev if self.target is None else self.target[1]
        x_guess = x if self.target is None else self.target[0]
        held = None
        if cs.disturbance_inputs and data.disturbance is not None:  # measured: the horizon's last value
            held = {int(j): float(v) for j, v in zip(cs.disturbance_inputs, data.disturbance[-1])}
        target = steady_target(self._model, fixed, u_guess, x_guess, fixed_inputs=held) if fixed else None
        if target is not None:
            self.target = target
            data.input_ref = np.tile(target[1], (data.input_ref.shape[0], 1))
        else:
            data.input_ref = np.tile(np.asarray(u_prev, dtype=float), (data.input_ref.shape[0], 1))
        return data


class OffsetFreeController:
    """A controller set up on an :class:`OffsetFreeCost`, told the disturbance estimates.

    Parameters
    ----------
    controller : Controller
        Built on an :class:`OffsetFreeCost` (set up here if it was not).

    Attributes
    ----------
    name, model, cost, settings
        The wrapped controller's.
    """

    def __init__(self, controller):
        if not isinstance(controller.cost, OffsetFreeCost):
            raise ControllerError("offset-free MPC needs a controller built on an OffsetFreeCost")
        self.inner = controller
        if not controller._is_setup:
            controller.setup()
        self.name, self.model, self.cost, self.settings = (
            controller.name,
            controller.model,
            controller.cost,
            controller.settings,
        )
        self._lo, self._hi = controller.model.bounds_arrays("input")

    def set_disturbance(self, disturbance: dict) -> None:
        """The current estimates ``{signal name: d}`` (measured signals or inputs, per the mode)."""
        self.cost.disturbance = {str(k): float(v) for k, v in disturbance.items()}

    def setup(self) -> OffsetFreeController:
        self.inner.setup()
        return self

    def reset(self) -> OffsetFreeController:
        self.inner.reset()
        self.cost.target = None
        return self

    def solver_summary(self) -> dict:
        return self.inner.solver_summary()

    def set_step_budget(self, budget_s: float | None) -> OffsetFreeController:
        self.inner.set_step_budget(budget_s)
        return self

    def step(self, measured_state, t_s: float):
        """The wrapped controller's step; in input mode the plant's input is the model's minus ``d``."""
        u, rec = self.inner.step(measured_state, t_s)
        if self.cost.mode == "input":
            d = self.cost.input_shift()
            if u is not None:
                u = np.clip(np.asarray(u, dtype=float) - d, self._lo, self._hi)
            if rec.predicted_inputs.size:
                rec.predicted_inputs = np.clip(rec.predicted_inputs - d, self._lo, self._hi)
        return u, rec
