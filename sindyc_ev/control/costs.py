"""Horizon costs and constraints on named signals, shared by every receding-horizon controller.

A controller (NMPC, QP-MPC, LTV-QP) is built from a prediction model that
satisfies the system protocol, and a *cost*: an object that says, once
(:meth:`HorizonCost.bind` → :class:`CostStructure`), which weights, soft
limits and hard bounds the horizon problem has, and at every step
(:meth:`HorizonCost.data` → :class:`StepData`) the numbers that change — the
references, the limits of the moment, the linear terms, a first guess. The
controllers turn that into an NLP (IPOPT) or a QP (OSQP, CVXPY) without knowing
what the signals mean.

The horizon problem over stages k = 0 … H (states x_k, inputs u_k held on [k, k+1))::

    min  Σ_{k=1..H} Σ_i Q_i (x_k,i − r_k,i)²  +  Σ_{k=0..H-1} Σ_j R_j (u_k,j − ur_k,j)²
         + Σ_j Rd_j [(u_0,j − u_prev,j)² + Σ_{k≥1} (u_k,j − u_k-1,j)²]
         + Σ ℓ_k,i x_k,i  +  Σ ρ_i σ_k,i  +  ρ_w (σ_w− + σ_w+)  [+ a nonlinear term, NMPC only]
    s.t. x_0 = measured, dynamics of the model,
         lower_k,i − σ_k,i ≤ x_k,i ≤ upper_k,i + σ_k,i,  σ ≥ 0   (soft limits, exact L1 penalty)
         lo_w − σ_w− ≤ x_K,w ≤ hi_w + σ_w+                         (a soft window on one state at one stage K)
         hard bounds the plant enforces (the EV's v ≥ 0), input bounds.

Every state limit is soft with an exact (L1) penalty — the problem is always
feasible, and the slack is zero whenever the hard problem is feasible and the
weight exceeds the constraint's multiplier. Two costs are defined on this:
:class:`TrackingCost` (a reference, weights per named state and input, input-rate
weights) here, and the EV's economic cost
(:class:`~sindyc_ev.ev.economic.EconomicCost`: battery energy, speed band,
distance window).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sindyc_ev.errors import DataError, ParameterError

__all__ = [
    "CostStructure",
    "StepData",
    "HorizonCost",
    "CostWrapper",
    "find_cost",
    "Reference",
    "TrackingCost",
    "state_limits",
]


@dataclass(frozen=True, eq=False)
class CostStructure:
    """What a cost fixes once for a model and a horizon (arrays in the model's state/input order).

    Attributes
    ----------
    state_weight : ndarray (n_states,)
        Q_i of the squared error to the reference, stages 1 … H.
    input_weight : ndarray (n_inputs,)
        R_j of the squared error to the input reference, intervals 0 … H−1.
    rate_weight : ndarray (n_inputs,)
        Rd_j of the squared input change (u_0 against the previous input).
    linear_mask : ndarray of bool (H, n_states)
        Where :attr:`StepData.state_linear` may be non-zero (NMPC parameters).
    soft_states : tuple of int
        States with per-stage soft limits.
    soft_weight : ndarray (n_soft,)
        ρ_i, cost per unit of violation per stage.
    window_state : int or None
        State of the soft window (the EV's distance at the horizon end).
    window_weight : float
    window_quad : float
        Small quadratic weight on the window slacks in the QPs (ADMM converges slowly on
        LP-like, degenerate problems); not used by NMPC.
    hard_lower, hard_upper : ndarray (n_states,)
        Hard state bounds, stages 1 … H (what the plant enforces; ±inf elsewhere).
    input_lower, input_upper : ndarray (n_inputs,)
    nlp_x_scale, nlp_u_scale : ndarray
        Variable scales of the NLP (physical = scale × scaled).
    qp_x_scale, qp_u_scale : ndarray
        Variable scales of the QPs.
    qp_x_offset : ndarray of float (n_states,)
        1 where a QP state is a deviation from its measured value, 0 where absolute.
    nonlinear_term : callable or None
        ``f(states (n_x, H+1) SX, inputs (n_u, H) SX) -> SX`` added to the NMPC objective.
    project_input : callable or None
        ``f(u) -> (u, changed)`` applied to a QP controller's input (a non-convex rule the QP
        cannot carry, e.g. "never accelerate and brake at once").
    input_referenced : ndarray of bool (n_inputs,) or None
        Inputs whose :attr:`StepData.input_ref` may be non-zero (None: every input); the others
        are regulated to 0 and need no per-step term.
    disturbance_inputs : tuple of int, default=()
        Positions in ``u`` of the model's measured disturbances: fixed at every stage to
        :attr:`StepData.disturbance` (their preview), never optimised; no weight applies to them.
    """

    state_weight: np.ndarray
    input_weight: np.ndarray
    rate_weight: np.ndarray
    linear_mask: np.ndarray
    soft_states: tuple
    soft_weight: np.ndarray
    window_state: int | None
    window_weight: float
    window_quad: float
    hard_lower: np.ndarray
    hard_upper: np.ndarray
    input_lower: np.ndarray
    input_upper: np.ndarray
    nlp_x_scale: np.ndarray
    nlp_u_scale: np.ndarray
    qp_x_scale: np.ndarray
    qp_u_scale: np.ndarray
    qp_x_offset: np.ndarray
    nonlinear_term: Callable | None = None
    project_input: Callable | None = None
    input_referenced: np.ndarray | None = None
    disturbance_inputs: tuple = ()

    @property
    def n_soft(self) -> int:
        return len(self.soft_states)

    @property
    def hard_states(self) -> tuple:
        """States with a finite hard bound."""
        return tuple(int(i) for i in np.flatnonzero(np.isfinite(self.hard_lower) | np.isfinite(self.hard_upper)))


@dataclass
class StepData:
    """The numbers of one horizon problem (stages 1 … H unless said otherwise).

    Attributes
    ----------
    state_ref : ndarray (H, n_states)
    input_ref : ndarray (H, n_inputs)
        Reference of inputs 0 … H−1.
    u_prev : ndarray (n_inputs,)
        The input applied before this step (rate term).
    state_linear : ndarray (H, n_states)
        ℓ_k,i of the linear cost terms.
    soft_lower, soft_upper : ndarray (H, n_soft)
    window_stage : int
        K in 1 … H (ignored without a window).
    window_lower, window_upper : float
    guess_states : ndarray (H + 1, n_states)
        A first guess (shifted by the controllers so that row 0 is the measured state).
    guess_inputs : ndarray (H, n_inputs)
    disturbance : ndarray (H, n_disturbances) or None
        The measured disturbances over intervals 0 … H−1 (:attr:`CostStructure.disturbance_inputs`),
        None for a model without any.
    """

    state_ref: np.ndarray
    input_ref: np.ndarray
    u_prev: np.ndarray
    state_linear: np.ndarray
    soft_lower: np.ndarray
    soft_upper: np.ndarray
    window_stage: int
    window_lower: float
    window_upper: float
    guess_states: np.ndarray
    guess_inputs: np.ndarray
    disturbance: np.ndarray | None = None


class HorizonCost(ABC):
    """Base class of the costs; :meth:`bind` once, then :meth:`data` every step."""

    #: Name used in tables.
    name = "cost"

    @abstractmethod
    def bind(self, model, settings) -> CostStructure:
        """Resolve the cost's names on ``model`` for the controller's settings (an
        :class:`~sindyc_ev.control.settings.MPCSettings`: ``horizon_steps``, ``dt_s``)."""

    @abstractmethod
    def data(self, t_s: float, x: np.ndarray, u_prev: np.ndarray) -> StepData:
        """The numbers of the step at ``t_s`` from the measured state ``x``."""

    def initial_input(self) -> np.ndarray | None:
        """The input assumed before the first step (rate term), None: mid-range / zero."""
        return None

    def start_time_s(self) -> float:
        """Time of the first step (the QP controllers set their solver up on its problem)."""
        return 0.0

    def operating_point(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(x, u)`` at which an LTI controller linearises a nonlinear model; None: the model's
        default state and the initial input."""
        return None


class CostWrapper(HorizonCost):
    """A cost built on another, ``self.cost`` (the offset-free shift, the tube's tightening): what it
    does not define — references, limits, the initial input, the start time, the operating point —
    is the wrapped cost's. Subclasses set ``self.cost`` first in ``__init__`` and define :meth:`bind`
    and :meth:`data`."""

    def __init__(self, cost: HorizonCost):
        self.cost = cost
        self.name = cost.name

    def __getattr__(self, key):  # only for names this object lacks (never during unpickling: no cost yet)
        if key == "cost" or "cost" not in self.__dict__:
            raise AttributeError(key)
        return getattr(self.__dict__["cost"], key)

    def initial_input(self):
        return self.cost.initial_input()

    def start_time_s(self) -> float:
        return self.cost.start_time_s()

    def operating_point(self):
        return self.cost.operating_point()


def find_cost(cost, cls, max_depth: int = 8):
    """The cost of class ``cls`` in ``cost``: itself, or under wrappers that hold it as ``.cost``
    (at most ``max_depth`` of them); None when there is none."""
    for _ in range(max_depth):
        if cost is None or isinstance(cost, cls):
            return cost
        cost = cost.__dict__.get("cost") if hasattr(cost, "__dict__") else None
    return None


# -- tracking ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Reference:
    """A reference for some states (and optionally inputs) over time, held after its end.

    Attributes
    ----------
    time_s : ndarray (n,)
    values : dict name -> ndarray (n,)
    """

    time_s: np.ndarray
    values: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise DataError("reference time t_s must be finite and strictly increasing")
        if not self.values:
            raise DataError("a reference needs at least one referenced signal besides t_s")
        for name, v in self.values.items():
            a = np.asarray(v, dtype=float)
            if a.shape != t.shape or not np.all(np.isfinite(a)):
                raise DataError(f"reference column {name!r} must have {t.size} finite values")

    @classmethod
    def from_csv(cls, path) -> Reference:
        """Read ``t_s`` plus one numeric column per referenced signal (by name).

        Read by :func:`sindyc_ev.safe_load.read_csv_rows`, the one reader of every CSV of the
        package (missing, a folder, unreadable, oversized, not UTF-8: a clear error naming the file).
        """
        from sindyc_ev.safe_load import read_csv_rows, snippet

        header, rows, lines = read_csv_rows(path, "reference file")
        names = [h.strip() for h in header]
        if "t_s" not in names or not rows:
            raise DataError(
                f"{path}: needs a header with t_s and one column per referenced state, and data "
                f"rows; found the header {snippet(names)}" + ("" if rows else " and no data rows")
            )
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise DataError(
                f"{path}: the column(s) {snippet(repeated)} appear more than once in the header; "
                "give each referenced signal one column"
            )
        data = np.empty((len(rows), len(names)))
        for k, row in enumerate(rows):
            for j, name in enumerate(names):
                cell = row[j].strip() if j < len(row) else ""
                try:
                    data[k, j] = float(cell)
                except ValueError:
                    raise DataError(
                        f"{path}, line {lines[k]}: {snippet(name)} = {snippet(cell)} is not a number"
                    ) from None
        t = data[:, names.index("t_s")]
        try:
            return cls(t, {n: data[:, j] for j, n in enumerate(names) if n != "t_s"})
        except DataError as exc:
            raise DataError(f"{path}: {exc}") from None

    @classmethod
    def constant(cls, values: dict, duration_s: float) -> Reference:
        """A set point held for ``duration_s``."""
        return cls(np.array([0.0, float(duration_s)]), {k: np.array([v, v], dtype=float) for k, v in values.items()})

    def at(self, name: str, t_s) -> np.ndarray:
        """``name`` at times ``t_s`` (linear interpolation; the last value after the end)."""
        return np.interp(t_s, self.time_s, self.values[name])

    @property
    def t_end(self) -> float:
        return float(self.time_s[-1])


def state_limits(model, limits: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of every state: the system's ``state_bounds`` tightened by ``limits``
    ``{state name or stem: (lower or None, upper or None)}`` (what a tracking run keeps and counts)."""
    lo, hi = model.bounds_arrays("state")
    for name, (a, b) in (limits or {}).items():
        i = model.states.index(model.states.resolve(name))
        lo[i] = max(lo[i], -np.inf if a is None else float(a))
        hi[i] = min(hi[i], np.inf if b is None else float(b))
    return lo, hi


def _check_weights(weights, what: str) -> dict:
    out = {}
    for k, v in (weights or {}).items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ParameterError(f"{what} weight of {k!r} must be a number >= 0, got {v!r}")
        out[k] = float(v)
    return out


class TrackingCost(HorizonCost):
    """Quadratic tracking of a reference, with input and input-rate weights and soft state limits.

    Parameters
    ----------
    reference : Reference
        Referenced states (and optionally inputs) over time.
    weights : dict name -> float, optional
        Q per state and R per input (names or unique stems, e.g. ``{"x": 1, "v": 0.1}``). A
        weighted state that the reference does not give is regulated to 0 (``v = 0`` at a set
        point). Default: 1 for every referenced state, 0 for the others,
        :attr:`DEFAULT_INPUT_WEIGHT` for every input.
    rate_weights : dict input -> float, optional
        Rd per input (default 0).
    limits : dict state -> (lower, upper), optional
        Soft state limits beyond the system's ``state_bounds`` (``None`` for a free side),
        e.g. Kaiser et al.'s ``predator ≥ 10``.
    slack_weight : float, default=1e4
        ρ: cost per unit of limit violation per stage (the exact-penalty weight).
    preview_disturbances : bool, default=True
        The model's measured disturbances (``System(..., disturbances=...)``) are read from the
        reference's columns of their names over the whole horizon (a known load schedule, a
        weather forecast); False: the value measured at the step is held over the horizon.
    """

    name = "tracking"
    #: Default R of every input (per unit² of the input).
    DEFAULT_INPUT_WEIGHT = 1e-4

    def __init__(
        self,
        reference: Reference,
        weights: dict | None = None,
        rate_weights: dict | None = None,
        limits: dict | None = None,
        slack_weight: float = 1e4,
        preview_disturbances: bool = True,
    ):
        self.preview_disturbances = bool(preview_disturbances)
        if not isinstance(reference, Reference):
            raise ParameterError(f"reference must be a Reference, got {type(reference).__name__}")
        self.reference = reference
        self.weights = _check_weights(weights, "tracking")
        self.rate_weights = _check_weights(rate_weights, "rate")
        self.limits = dict(limits or {})
        if not (isinstance(slack_weight, (int, float)) and math.isfinite(slack_weight) and slack_weight > 0):
            raise ParameterError(f"slack_weight must be > 0, got {slack_weight!r}")
        self.slack_weight = float(slack_weight)

    def _resolve(self, model, name: str) -> tuple[str, str]:
        """('state' | 'input', full name) of a state/input name or stem."""
        exact = [(kind, name) for kind, lay in (("state", model.states), ("input", model.inputs)) if name in lay.names]
        hits = exact or [
            (kind, n) for kind, lay in (("state", model.states), ("input", model.inputs)) for n in lay.matches(name)
        ]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise ParameterError(f"{name!r} is ambiguous among {[n for _, n in hits]}; give the full name")
        raise ParameterError(
            f"{name!r} is neither a state nor an input of {model.name} "
            f"(states: {', '.join(model.state_names)}; inputs: {', '.join(model.input_names)})"
        )

    def bind(self, model, settings) -> CostStructure:
        h = settings.horizon_steps
        nx, nu = model.n_states, model.n_inputs
        self._model, self._h, self._dt = model, h, settings.dt_s
        dist = tuple(getattr(model, "disturbance_names", ()))
        missing = [d for d in dist if d not in self.reference.values]
        if missing:
            raise DataError(
                f"the reference has no column {missing[0]!r}: {model.name} measures the disturbance(s) "
                f"{list(dist)}, whose values over time the reference file must give (a column each)"
            )
        self._dist_idx = [model.inputs.index(d) for d in dist]
        self._dist_cols = list(dist)
        refs = {}
        for name in self.reference.values:
            if name in dist:
                continue
            kind, full = self._resolve(model, name)
            if full in dist:
                raise ParameterError(f"{name!r} names the measured disturbance {full!r}; give its full name")
            refs[(kind, full)] = name
        self._state_refs = {model.states.index(full): col for (k, full), col in refs.items() if k == "state"}
        self.referenced = tuple(model.state_names[i] for i in self._state_refs)
        self._input_refs = {model.inputs.index(full): col for (k, full), col in refs.items() if k == "input"}
        if not self._state_refs:
            raise ParameterError(
                f"the reference names no state of {model.name}: columns "
                f"{list(self.reference.values)}, states {list(model.state_names)}"
            )
        q, r = np.zeros(nx), np.full(nu, self.DEFAULT_INPUT_WEIGHT)
        for i in self._state_refs:
            q[i] = 1.0
        for name, w in self.weights.items():
            kind, full = self._resolve(model, name)
            if kind == "state":
                i = model.states.index(full)
                q[i] = w  # a weighted state the reference does not give is regulated to 0
            else:
                r[model.inputs.index(full)] = w
        rd = np.zeros(nu)
        for name, w in self.rate_weights.items():
            kind, full = self._resolve(model, name)
            if kind != "input":
                raise ParameterError(f"rate weights apply to inputs; {full!r} is a state")
            rd[model.inputs.index(full)] = w
        for name in list(self.weights) + list(self.rate_weights):
            _, full = self._resolve(model, name)
            if full in dist:
                raise ParameterError(
                    f"{full!r} is a measured disturbance: the controller does not choose it, so no weight applies"
                )
        r[self._dist_idx] = 0.0
        for name in self.limits:
            kind, full = self._resolve(model, name)
            if kind != "state":
                raise ParameterError(f"limits apply to states; {full!r} is an input")
        lo, hi = state_limits(model, self.limits)
        soft = tuple(i for i in range(nx) if np.isfinite(lo[i]) or np.isfinite(hi[i]))
        self._soft_lo, self._soft_hi = lo[list(soft)], hi[list(soft)]
        hl, hu = model.bounds_arrays("enforced")
        ul, uh = model.bounds_arrays("input")
        self._u_lo, self._u_hi = ul, uh
        xs = model.scale_vector(model.state_names)
        us = model.scale_vector(model.input_names)
        return CostStructure(
            state_weight=q,
            input_weight=r,
            rate_weight=rd,
            linear_mask=np.zeros((h, nx), dtype=bool),
            soft_states=soft,
            soft_weight=np.full(len(soft), self.slack_weight),
            window_state=None,
            window_weight=0.0,
            window_quad=0.0,
            hard_lower=hl,
            hard_upper=hu,
            input_lower=ul,
            input_upper=uh,
            nlp_x_scale=xs,
            nlp_u_scale=us,
            qp_x_scale=xs,
            qp_u_scale=us,
            qp_x_offset=np.zeros(nx),
            input_referenced=np.isin(np.arange(nu), list(self._input_refs)),
            disturbance_inputs=tuple(self._dist_idx),
        )

    def initial_input(self) -> np.ndarray:
        lo, hi = self._u_lo, self._u_hi
        u = np.clip(np.zeros(lo.size), lo, hi)
        if self._dist_idx:
            u[self._dist_idx] = self._disturbance_at(np.array([self.reference.time_s[0]]))[0]
        return u

    def _disturbance_at(self, t_s: np.ndarray) -> np.ndarray:
        """The measured disturbances at times ``t_s``, shape (len(t_s), n_disturbances)."""
        return np.column_stack([self.reference.at(c, t_s) for c in self._dist_cols])

    def data(self, t_s: float, x: np.ndarray, u_prev: np.ndarray) -> StepData:
        h, model = self._h, self._model
        nx, nu = model.n_states, model.n_inputs
        t_stage = t_s + self._dt * np.arange(1, h + 1)
        ref = np.zeros((h, nx))
        guess = np.tile(np.asarray(x, dtype=float), (h + 1, 1))
        for i, col in self._state_refs.items():
            ref[:, i] = self.reference.at(col, t_stage)
            guess[1:, i] = ref[:, i]
        uref = np.zeros((h, nu))
        for j, col in self._input_refs.items():
            uref[:, j] = self.reference.at(col, t_s + self._dt * np.arange(h))
        u_guess = np.tile(np.clip(u_prev, self._u_lo, self._u_hi), (h, 1))
        dist = None
        if self._dist_idx:
            t_int = t_s + self._dt * np.arange(h)
            dist = self._disturbance_at(t_int if self.preview_disturbances else np.full(h, t_s))
            u_guess[:, self._dist_idx] = dist
        return StepData(
            ref,
            uref,
            np.asarray(u_prev, dtype=float),
            np.zeros((h, nx)),
            np.tile(self._soft_lo, (h, 1)),
            np.tile(self._soft_hi, (h, 1)),
            h,
            -np.inf,
            np.inf,
            guess,
            u_guess,
            dist,
        )
