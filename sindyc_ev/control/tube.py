"""Tube constraint tightening for LTV-MPC on a :class:`~sindyc_ev.control.costs.TrackingCost`.

The controller's prediction model ``F̂`` (the discrete step that LTV-MPC linearises) differs from
the plant. With a per-state bound ``w`` on its one-step error ``|x_{k+1} − F̂(x_k, u_k)|`` (in
each state's unit, per controller step), the error of a k-step open-loop prediction obeys
``e_1 = w``, ``e_{k+1} ≤ |A| e_k + w``, with ``|A|`` the element-wise largest ``|∂F̂/∂x|`` over
the linearisation points. Each soft state limit of the tracking cost (the system's
``state_bounds`` and ``TrackingCost(limits=...)``) is tightened at stage k by ``e_k`` — in the
style of the constraint-tightening tube MPC of Chisci, Rossiter & Zappa (2001) and the rigid
tube of Mayne, Seron & Raković (2005), without their feedback parameterisation: the plan is
open loop, as LTV-MPC's is. The margin of stage 1 is what keeps the *next* plant state within
the limit whenever the bound holds; the later stages keep the plan's room for the steps after.

Three steps, each usable alone (see ``docs/control.md``, "Robust LTV on a tracking cost"):

1. :class:`TubeErrorBound` — ``w`` per state, measured on held-out records
   (:func:`error_bound_from_trajectories`, a quantile of the residuals), or given
   (:func:`error_bound_from_values`), or zero (:meth:`TubeErrorBound.zero`, for the true model:
   then ``ltv-robust`` is ``ltv``).
2. :func:`tube_margins` — the per-stage, per-state margins, capped (:class:`TubeSettings`).
3. :class:`TubeTrackingCost` — the tracking cost with its soft limits tightened by the margins;
   ``ltv-robust`` runs LTV-MPC on it.

The margins hold only as far as the bound does: a quantile below 1 or records that miss the
operating region give no guarantee, and a capped margin no longer bounds the error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from sindyc_ev.control.costs import CostStructure, CostWrapper, StepData, TrackingCost, find_cost
from sindyc_ev.errors import ParameterError, SystemDefinitionError

__all__ = [
    "TubeErrorBound",
    "TubeSettings",
    "TubeTrackingCost",
    "error_bound_from_trajectories",
    "error_bound_from_values",
    "prediction_step",
    "propagate_margins",
    "step_jacobians",
    "tube_margins",
    "tracking_cost_of",
    "tube_cost_of",
    "tube_requires",
    "with_tube",
    "SURROGATE_INFO_KEY",
]


@dataclass(frozen=True)
class TubeErrorBound:
    """Per-state bound ``w`` on the one-step prediction error of a model.

    Attributes
    ----------
    state_names : tuple of str
    one_step : tuple of float
        ``w_i`` in the unit of state i per controller step (``dt_s``), >= 0.
    source : str
        Where the numbers came from (records and quantile, the user, zero for the true model).
    dt_s : float or None
        The controller step the residuals were measured at (None: given, not measured).
    quantile : float or None
        Quantile of |residual| (1.0: the maximum); None when not measured.
    n_samples : int
        State–input pairs the residuals were taken on (0 when not measured).
    """

    state_names: tuple
    one_step: tuple
    source: str
    dt_s: float | None = None
    quantile: float | None = None
    n_samples: int = 0

    def __post_init__(self) -> None:
        if len(self.state_names) != len(self.one_step):
            raise ParameterError(f"one_step has {len(self.one_step)} values for {len(self.state_names)} states")
        for name, v in zip(self.state_names, self.one_step):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"the one-step error bound of {name!r} must be a finite number >= 0, got {v!r}")

    @classmethod
    def zero(cls, model, source: str = "zero: the prediction model is the true system") -> TubeErrorBound:
        """No error (the true model predicting itself): the tube vanishes, ``ltv-robust`` is ``ltv``."""
        return cls(tuple(model.state_names), (0.0,) * model.n_states, source)

    @property
    def is_zero(self) -> bool:
        return not any(self.one_step)

    def as_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "one_step": dict(zip(self.state_names, map(float, self.one_step))),
            "unit": "each state's unit per controller step",
            "source": self.source,
            "dt_s": self.dt_s,
            "quantile": self.quantile,
            "n_samples": self.n_samples,
        }


def prediction_step(model, dt_s: float, substeps: int = 4) -> ca.Function:
    """``F̂(x, u) -> x_next``: the discrete step LTV-MPC linearises (RK4 with ``substeps``, or a
    discrete model's own step)."""
    if getattr(model, "kind", "continuous") == "discrete":
        return model.casadi_stepper(dt_s)
    from sindyc_ev.simulation import casadi_rk4_step

    return casadi_rk4_step(model.casadi_rhs, dt_s, substeps, name="tube_pred")


def _pairs(model, trajectories) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs, us, xn = [], [], []
    for tr in trajectories:
        tr = tr[1] if isinstance(tr, tuple) else tr  # a dataset's (name, trajectory) pairs
        x, u = np.asarray(tr.states, float), np.asarray(tr.inputs, float)
        if tuple(tr.state_names) != tuple(model.state_names) or tuple(tr.input_names) != tuple(model.input_names):
            raise ParameterError(
                f"the records' signals {list(tr.state_names)} / {list(tr.input_names)} are not the model's "
                f"{list(model.state_names)} / {list(model.input_names)}"
            )
        xs.append(x[:-1])
        us.append(u[:-1])
        xn.append(x[1:])
    if not xs:
        raise ParameterError("no records to measure the one-step error on")
    x, u, x_next = np.vstack(xs), np.vstack(us), np.vstack(xn)
    keep = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(u), axis=1) & np.all(np.isfinite(x_next), axis=1)
    return x[keep], u[keep], x_next[keep]


def error_bound_from_trajectories(
    model, trajectories, dt_s: float, *, quantile: float = 1.0, substeps: int = 4, source: str = "records"
) -> TubeErrorBound:
    """``w``: the ``quantile`` of ``|x_{k+1} − F̂(x_k, u_k)|`` per state over held-out ``trajectories``.

    The records must be sampled at the controller step ``dt_s`` (their time step is checked), the
    residuals are those of :func:`prediction_step` (what LTV-MPC predicts with). A non-finite
    prediction (the model diverging on a record) is refused, not skipped.
    """
    if not 0 < quantile <= 1:
        raise ParameterError(f"quantile must be in (0, 1], got {quantile}")
    trs = [tr[1] if isinstance(tr, tuple) else tr for tr in trajectories]
    for tr in trs:
        d = np.diff(np.asarray(tr.time_s, float))
        if d.size and not np.allclose(d, dt_s, rtol=1e-6, atol=1e-9):
            raise ParameterError(
                f"record {getattr(tr, 'name', '?')!r} is sampled every {np.median(d):g} s, the controller "
                f"step is {dt_s:g} s: the one-step error must be measured at the controller step"
            )
    x, u, x_next = _pairs(model, trs)
    if x.shape[0] == 0:
        raise ParameterError("no finite state-input pairs in the records")
    x_hat = np.asarray(prediction_step(model, dt_s, substeps).map(x.shape[0])(x.T, u.T)).T
    if not np.all(np.isfinite(x_hat)):
        raise ParameterError("the prediction model gives non-finite states on the records: no error bound")
    w = np.quantile(np.abs(x_next - x_hat), quantile, axis=0)
    return TubeErrorBound(
        tuple(model.state_names),
        tuple(float(v) for v in w),
        source,
        float(dt_s),
        float(quantile),
        int(x.shape[0]),
    )


def error_bound_from_values(model, values: dict, source: str = "given") -> TubeErrorBound:
    """``w`` from ``{state name or stem: value}`` (the states left out: 0)."""
    w = np.zeros(model.n_states)
    for name, v in values.items():
        try:
            full = model.states.resolve(name)
        except SystemDefinitionError as exc:  # an unknown or ambiguous name
            raise ParameterError(f"{name!r} is not a state of {model.name}: {exc}") from None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ParameterError(f"the one-step error bound of {name!r} must be a finite number >= 0, got {v!r}")
        w[model.states.index(full)] = float(v)
    return TubeErrorBound(tuple(model.state_names), tuple(float(v) for v in w), source)


@dataclass(frozen=True)
class TubeSettings:
    """How the one-step bound becomes per-stage margins.

    Parameters
    ----------
    max_margin_rel : float, default=0.25
        Cap of every margin, as a share of the limit's range (upper − lower) where both sides are
        finite, else of the state's scale. Past the cap the margin no longer bounds the error; it
        keeps a poor bound on an unstable or integrating state from closing the limits.
    substeps : int, default=4
        RK4 sub-steps of the prediction (LTV-MPC's ``rk4_substeps``).
    """

    max_margin_rel: float = 0.25
    substeps: int = 4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_margin_rel) and self.max_margin_rel > 0):
            raise ParameterError(f"max_margin_rel must be a finite number > 0, got {self.max_margin_rel!r}")


def step_jacobians(model, dt_s: float, substeps: int, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``∂F̂/∂x`` (n, n_x, n_x) and ``∂F̂/∂u`` (n, n_x, n_u) of :func:`prediction_step` at the ``n`` points
    ``x`` (n, n_x), ``u`` (n, n_u), in one mapped CasADi call (exact by AD); a non-finite one is refused."""
    x, u = np.atleast_2d(np.asarray(x, float)), np.atleast_2d(np.asarray(u, float))
    step = prediction_step(model, dt_s, substeps)
    xs, us = ca.SX.sym("x", model.n_states), ca.SX.sym("u", model.n_inputs)
    xn = step(xs, us)
    jac = ca.Function("tube_jacobians", [xs, us], [ca.jacobian(xn, xs), ca.jacobian(xn, us)]).map(x.shape[0])
    ja, jb = (np.asarray(m, float) for m in jac(x.T, u.T))
    n, nx, nu = x.shape[0], model.n_states, model.n_inputs
    a = ja.reshape(nx, n, nx).transpose(1, 0, 2)
    b = jb.reshape(nx, n, nu).transpose(1, 0, 2)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ParameterError("the prediction model's Jacobian is not finite at the linearisation points")
    return a, b


def propagate_margins(w, horizon_steps: int, growth, *, first=None, caps=None) -> np.ndarray:
    """The per-stage error bounds (H, n_x) of the tube: ``e_1 = first`` (default ``w``),
    ``e_{k+1} = growth · e_k + w`` with ``growth`` an element-wise non-negative (n_x, n_x) bound on the
    error dynamics (``|A|``, or ``|A + B K|`` under a virtual feedback); with ``caps`` (n_x,) each stage is
    capped before it is propagated (the margin of the next stage grows from the capped one)."""
    w = np.asarray(w, float)
    growth = np.asarray(growth, float)
    e = w if first is None else np.asarray(first, float)
    if caps is not None:
        e = np.minimum(e, caps)
    out = np.zeros((int(horizon_steps), w.size))
    for k in range(int(horizon_steps)):
        out[k] = e
        e = growth @ e + w
        if caps is not None:
            e = np.minimum(e, caps)
    return out


def tube_margins(
    model,
    bound: TubeErrorBound,
    horizon_steps: int,
    dt_s: float,
    points: tuple[np.ndarray, np.ndarray],
    caps: np.ndarray,
    settings: TubeSettings | None = None,
) -> dict:
    """Per-stage margins ``e_k`` (stages 1 … H, each state's unit): ``e_1 = w``,
    ``e_{k+1} = min(|A| e_k + w, cap)``, with ``|A|`` the largest ``|∂F̂/∂x|`` over ``points``
    ``(x (n, n_x), u (n, n_u))`` and ``caps`` per state. Returns the margins (H, n_x) and provenance."""
    s = settings or TubeSettings()
    if tuple(bound.state_names) != tuple(model.state_names):
        raise ParameterError(
            f"the error bound is on {list(bound.state_names)}, the model has {list(model.state_names)}"
        )
    w = np.asarray(bound.one_step, float)
    h, nx = int(horizon_steps), model.n_states
    if bound.is_zero:
        a_abs, margins = np.zeros((nx, nx)), np.zeros((h, nx))
    else:
        a_abs = np.abs(step_jacobians(model, dt_s, s.substeps, *points)[0]).max(axis=0)
        margins = propagate_margins(w, h, a_abs, caps=caps)
    return {
        "margins": margins,
        "abs_jacobian": a_abs,
        "capped": np.asarray(margins >= caps[None, :] - 1e-15, bool) & (margins > 0),
    }


def tracking_cost_of(cost) -> TrackingCost | None:
    """The :class:`TrackingCost` inside ``cost`` (itself, or under wrappers such as
    :class:`TubeTrackingCost` and :class:`~sindyc_ev.control.offset_free.OffsetFreeCost`), or None."""
    return find_cost(cost, TrackingCost)


def tube_cost_of(cost) -> TubeTrackingCost | None:
    """The :class:`TubeTrackingCost` inside ``cost`` (itself or under a wrapper), or None."""
    return find_cost(cost, TubeTrackingCost)


class TubeTrackingCost(CostWrapper):
    """A :class:`TrackingCost` whose soft state limits are tightened along the horizon by the tube
    margins of :func:`tube_margins` (lower limits raised, upper lowered by ``e_k`` at stage k).

    Hard (plant-enforced) bounds are not tightened: the plant keeps them itself. Where tightening
    would cross a limit's two sides, both meet at the middle of the range.

    Parameters
    ----------
    cost : TrackingCost
    bound : TubeErrorBound
    settings : TubeSettings, optional
    points : (x (n, n_x), u (n, n_u)), optional
        Linearisation points of ``|A|`` (e.g. the records the bound was measured on); default the
        model's initial state and the cost's initial input.
    """

    cost: TrackingCost  # (checked in __init__)

    def __init__(self, cost: TrackingCost, bound: TubeErrorBound, settings: TubeSettings | None = None, points=None):
        if not isinstance(cost, TrackingCost):
            raise ParameterError(f"cost must be a TrackingCost, got {type(cost).__name__}")
        if not isinstance(bound, TubeErrorBound):
            raise ParameterError(f"bound must be a TubeErrorBound, got {type(bound).__name__}")
        super().__init__(cost)
        self.bound, self.settings, self.points = bound, settings or TubeSettings(), points
        self.margins: np.ndarray | None = None
        self._info: dict = {}

    def bind(self, model, settings) -> CostStructure:
        cs = self.cost.bind(model, settings)
        if tuple(self.bound.state_names) != tuple(model.state_names):
            raise ParameterError(
                f"the tube's error bound is on {list(self.bound.state_names)}, the prediction model "
                f"{model.name} has {list(model.state_names)}"
            )
        soft = list(cs.soft_states)
        lo, hi = self.cost._soft_lo, self.cost._soft_hi
        scale = np.asarray(model.scale_vector(model.state_names), float)
        caps = self.settings.max_margin_rel * scale
        width = hi - lo
        finite = np.isfinite(width)
        caps[np.asarray(soft, int)[finite]] = self.settings.max_margin_rel * width[finite]
        if self.points is None:
            pts = (np.asarray(model.x0, float)[None, :], np.asarray(self.cost.initial_input(), float)[None, :])
        else:
            pts = self.points
        out = tube_margins(model, self.bound, settings.horizon_steps, settings.dt_s, pts, caps, self.settings)
        self.margins = out["margins"]
        self._soft_margin = self.margins[:, soft]
        self._mid = np.where(finite, 0.5 * (lo + hi), np.nan)
        names = model.state_names
        self._info = {
            "method": "constraint tightening of the soft state limits by the open-loop error tube "
            "e_1 = w, e_{k+1} = min(|A| e_k + w, cap) (sindyc_ev.control.tube)",
            "error_bound": self.bound.as_dict(),
            "tube_margins": {names[i]: [float(v) for v in self.margins[:, i]] for i in soft},
            "tube_margins_unit": "each state's unit, stages 1 ... H",
            "tube_margin_cap": {names[i]: float(caps[i]) for i in soft},
            "capped_stages": {names[i]: int(out["capped"][:, i].sum()) for i in soft},
            "abs_jacobian_max": [[float(v) for v in r] for r in out["abs_jacobian"]],
            "settings": {"max_margin_rel": self.settings.max_margin_rel, "substeps": self.settings.substeps},
            "untightened": "hard (plant-enforced) bounds; states without a limit",
        }
        return cs

    def data(self, t_s: float, x: np.ndarray, u_prev: np.ndarray) -> StepData:
        d = self.cost.data(t_s, x, u_prev)
        if self.bound.is_zero:
            return d
        lo = d.soft_lower + self._soft_margin
        hi = d.soft_upper - self._soft_margin
        crossed = lo > hi
        if np.any(crossed):
            mid = np.broadcast_to(self._mid, lo.shape)
            lo = np.where(crossed, mid, lo)
            hi = np.where(crossed, mid, hi)
        d.soft_lower, d.soft_upper = lo, hi
        return d

    def info(self) -> dict:
        """JSON-ready provenance of the tube (after :meth:`bind`): the bound, its source, the margins."""
        return dict(self._info)


def _is_surrogate(model) -> bool:
    from sindyc_ev.identification.surrogate import Surrogate

    return isinstance(model, Surrogate)


#: A surrogate's ``info`` key that may hold ``{state: w}`` (the one-step error bound measured on its records).
SURROGATE_INFO_KEY = "one_step_error"


def tube_requires(model, cost) -> str | None:
    """Why the generic tube cannot run on ``model`` with ``cost`` (None: it can). It needs a
    :class:`TrackingCost` and an error bound: a :class:`TubeTrackingCost` that carries one, the true
    system (bound zero), or a surrogate whose ``info["one_step_error"]`` holds one."""
    if tube_cost_of(cost) is not None or model is None:
        return None
    if tracking_cost_of(cost) is None:
        return (
            f"it tightens the state limits of a tracking cost (or the EV economic cost's band and SOC "
            f"limits) by tube margins; a {type(cost).__name__} has neither: use --controller ltv"
        )
    if _is_surrogate(model) and not isinstance(model.info.get(SURROGATE_INFO_KEY), dict):
        return (
            "its tube margins need the surrogate's one-step prediction error, which "
            f"{getattr(model, 'name', 'the surrogate')!r} does not store; give it with --tube-error "
            "NAME=VALUE,… (state units per controller step), or identify from --csv logs so that the "
            "run folder keeps its data/ to measure it on"
        )
    return None


def with_tube(model, cost, settings: TubeSettings | None = None):
    """``cost`` with the generic tube: unchanged if it already carries a :class:`TubeTrackingCost` or
    ``model`` is the true system (its one-step error is zero: no tightening, ``ltv-robust`` is
    ``ltv``; give a :class:`TubeTrackingCost` to tighten by a bound of your own); a surrogate's
    :class:`TrackingCost` (alone or directly under a wrapper) gets the bound in its
    ``info["one_step_error"]``, else the reason is raised."""
    from sindyc_ev.errors import ControllerError

    if tube_cost_of(cost) is not None:
        return cost
    reason = tube_requires(model, cost)
    if reason:
        raise ControllerError(f"ltv-robust: {reason}")
    if not _is_surrogate(model):  # the true system predicts itself: a zero tube, ltv-robust is ltv
        return cost
    bound = error_bound_from_values(model, model.info[SURROGATE_INFO_KEY], "the surrogate's info['one_step_error']")
    if isinstance(cost, TrackingCost):
        return TubeTrackingCost(cost, bound, settings)
    inner = cost.__dict__.get("cost")
    if not isinstance(inner, TrackingCost):
        raise ControllerError(
            f"ltv-robust: the tracking cost sits under more than one wrapper ({type(cost).__name__}); "
            "wrap it in a TubeTrackingCost first"
        )
    cost.cost = TubeTrackingCost(inner, bound, settings)
    return cost
