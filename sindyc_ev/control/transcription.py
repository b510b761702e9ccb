"""Direct transcription of the EV optimal-control problem, shared by the planner and the NMPC.

The decision vector ``w`` holds, in scaled units, the states at the ``N + 1``
samples and the inputs of the ``N`` intervals, interleaved per sample
(``x_0, u_0, x_1, u_1, …, x_N``) so that the KKT matrix is banded. Inputs are
held constant over each interval (zero-order hold, as the plant
:func:`sindyc_ev.simulation.simulate`). The dynamics become defect
constraints ``d_k(x_k, x_{k+1}, u_k) = 0``:

``midpoint`` (default)
    ``x_{k+1} − x_k − Δt · f((x_k + x_{k+1})/2, u_k)``, the implicit midpoint
    rule (one-stage Gauss collocation): implicit, A-stable (the stiff brake
    term near rest, λ ≈ F_brake/(m_e·0.5) up to 13.5/s, h·λ = 13.5 at
    Δt = 1 s, cannot make it diverge), second order, one model evaluation per
    interval. It keeps the discrete work balance exact: with
    Δs = v̄·Δt and m_e·Δv·v̄ = Δ(½ m_e v²), every force's work F·v̄·Δt equals
    what it does to the kinetic energy, whatever tanh(v/0.5) does inside the
    interval. So traction is paid for in full (a launch from rest costs
    F·v_{k+1}/2·Δt, exact for a ramp) and regeneration never recovers more
    than η times the kinetic energy the brake removes.
``trapezoidal``
    ``x_{k+1} − x_k − Δt/2 · (f(x_k, u_k) + f(x_{k+1}, u_k))``: also A-stable
    and second order, but it *creates* energy at stops: braking from V to 0
    in one interval recovers η·m_e·V² = 2η × the kinetic energy (the brake
    power at the start is counted for the whole half interval while
    tanh(0) = 0 removes it at the end), and the optimiser exploits it by
    oscillating 0 → 1.5 → 0 m/s at every stop. Kept to document the flaw.
``rk4``
    Multiple shooting, ``x_{k+1} − RK4^m(x_k, u_k)`` with ``m`` sub-steps;
    needs m ≥ 5 at Δt = 1 s to stay inside RK4's stability region
    (h·λ ≤ 2.78), i.e. 20 model evaluations per interval against 2.
``euler``
    ``x_{k+1} − x_k − Δt·f(x_k, u_k)``, the thesis's scheme: power at the
    start-of-interval speed, so accelerating from v = 0 is free. Kept only to
    measure that bias.

The model enters only through ``model.casadi_rhs`` (``f(x, u) -> xdot``; a
discrete model's one-step map ``casadi_step`` instead, ``x_{k+1} − F(x_k, u_k)``),
``model.state_names``, ``model.input_names`` and ``model.scales``, so any
system of the protocol — a SINDyC surrogate, a baseline — works unchanged.

Examples
--------
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.control.transcription import build_transcription
>>> tr = build_transcription(make_model("general"), 10, 1.0)
>>> tr.w.shape, tr.defects.shape
((53, 1), (30, 1))
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.simulation import casadi_rk4_step

SCHEMES = ("midpoint", "trapezoidal", "rk4", "euler")

__all__ = [
    "SCHEMES",
    "IMPLICIT_SCHEMES",
    "Transcription",
    "build_transcription",
    "defect_function",
    "discrete_defect_function",
    "StageTranscription",
    "StageNLP",
    "build_stage_transcription",
    "step_function",
]


def defect_function(f: ca.Function, dt_s: float, scheme: str = "midpoint", rk4_substeps: int = 5) -> ca.Function:
    """Per-interval defect ``d(x_k, x_next, u) -> defect`` (physical units) of ``xdot = f(x, u)``.

    Parameters
    ----------
    f : casadi.Function
        ``f(x, u) -> xdot`` (a model's ``casadi_rhs`` or a surrogate's).
    dt_s : float
        Interval length.
    scheme : {"midpoint", "trapezoidal", "rk4", "euler"}, default="midpoint"
    rk4_substeps : int, default=5
    """
    nx, nu = f.size1_in(0), f.size1_in(1)
    x = ca.SX.sym("x", nx)
    xn = ca.SX.sym("x_next", nx)
    u = ca.SX.sym("u", nu)
    if scheme == "midpoint":
        d = xn - x - dt_s * f(0.5 * (x + xn), u)
    elif scheme == "trapezoidal":
        d = xn - x - 0.5 * dt_s * (f(x, u) + f(xn, u))
    elif scheme == "euler":
        d = xn - x - dt_s * f(x, u)
    elif scheme == "rk4":
        d = xn - casadi_rk4_step(f, dt_s, rk4_substeps)(x, u)
    else:
        raise UsageError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    return ca.Function(f"defect_{scheme}", [x, xn, u], [d], ["x", "x_next", "u"], ["defect"])


@dataclass(frozen=True, eq=False)
class Transcription:
    """Symbolic transcription over ``n_intervals`` intervals of ``dt_s``.

    Attributes
    ----------
    n_intervals : int
        N; states at N + 1 samples, inputs on N intervals.
    dt_s : float
    scheme : str
    state_names, input_names : tuple of str
    w : casadi.SX, shape (N·(n_x + n_u) + n_x, 1)
        Scaled decision vector (interleaved ``x_0, u_0, …, x_N``).
    states : casadi.SX, shape (n_x, N + 1)
        States in physical units (expressions of ``w``); column k is x_k.
    inputs : casadi.SX, shape (n_u, N)
        Inputs in physical units; column k applies on [t_k, t_{k+1}).
    defects : casadi.SX, shape (n_x·N, 1)
        Dynamics defects divided by the state scales; constrain to 0.
    x_scale, u_scale : ndarray
        Physical = scale × scaled.
    defect_fn : casadi.Function, optional
        ``w -> defects``, built once with the transcription (what :meth:`defect_values`
        evaluates; built on first use when not given).
    """

    n_intervals: int
    dt_s: float
    scheme: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    w: ca.SX
    states: ca.SX
    inputs: ca.SX
    defects: ca.SX
    x_scale: np.ndarray
    u_scale: np.ndarray
    defect_fn: ca.Function | None = None

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    def state(self, name: str) -> ca.SX:
        """Row of :attr:`states` for ``name`` (shape (1, N + 1))."""
        return self.states[self.state_names.index(name), :]

    def input(self, name: str) -> ca.SX:
        """Row of :attr:`inputs` for ``name`` (shape (1, N))."""
        return self.inputs[self.input_names.index(name), :]

    def pack(self, states, inputs) -> np.ndarray:
        """Scaled decision vector from physical ``states`` (N+1, n_x) and ``inputs`` (N, n_u).

        ``inputs`` may also have N + 1 rows (a trajectory's repeated last row, ignored).
        """
        n, nx, nu = self.n_intervals, self.n_states, self.n_inputs
        x = np.asarray(states, dtype=float)
        u = np.asarray(inputs, dtype=float)
        if x.shape != (n + 1, nx):
            raise UsageError(f"states must have shape ({n + 1}, {nx}), got {x.shape}")
        if u.shape not in ((n, nu), (n + 1, nu)):
            raise UsageError(f"inputs must have shape ({n}, {nu}), got {u.shape}")
        xs = x / self.x_scale
        us = u[:n] / self.u_scale
        body = np.hstack([xs[:n], us]).ravel()
        return np.concatenate([body, xs[n]])

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Physical ``(states (N+1, n_x), inputs (N, n_u))`` from a scaled vector ``w``."""
        n, nx, nu = self.n_intervals, self.n_states, self.n_inputs
        w = np.asarray(w, dtype=float).ravel()
        body = w[: n * (nx + nu)].reshape(n, nx + nu)
        states = np.vstack([body[:, :nx], w[n * (nx + nu) :][None, :]]) * self.x_scale
        inputs = body[:, nx:] * self.u_scale
        return states, inputs

    def bounds(self, x_lower, x_upper, u_lower, u_upper) -> tuple[np.ndarray, np.ndarray]:
        """Scaled ``(lbw, ubw)`` from physical bounds (arrays shaped like :meth:`pack`'s inputs)."""
        return self.pack(x_lower, u_lower), self.pack(x_upper, u_upper)

    def defect_values(self, states, inputs) -> np.ndarray:
        """Defects in physical units, shape (N, n_x), for numeric trajectories."""
        fn = self.defect_fn
        if fn is None:  # a transcription made by hand: built on first use
            fn = ca.Function("defects", [self.w], [self.defects])
            object.__setattr__(self, "defect_fn", fn)
        d = np.asarray(fn(self.pack(states, inputs))).reshape(self.n_intervals, self.n_states)
        return d * self.x_scale


def build_transcription(
    model,
    n_intervals: int,
    dt_s: float,
    *,
    scheme: str = "midpoint",
    rk4_substeps: int = 5,
    scale_variables: bool = True,
    x_scale=None,
    u_scale=None,
) -> Transcription:
    """Build the symbolic transcription of ``model`` over ``n_intervals`` intervals of ``dt_s``.

    Parameters
    ----------
    model : BaseSystem
        Any system (a true model, a surrogate, a baseline): ``state_names``, ``input_names``
        and ``casadi_rhs`` — or, for a discrete model (``kind="discrete"``), its
        ``casadi_step``, whose steps become the defects (``scheme`` is then ``"discrete"``).
    n_intervals : int
    dt_s : float
    scheme : {"midpoint", "trapezoidal", "rk4", "euler"}, default="midpoint"
    rk4_substeps : int, default=5
    scale_variables : bool, default=True
        Scale the variables by ``x_scale``/``u_scale`` (default: the model's
        :attr:`~sindyc_ev.system.BaseSystem.scales`, e.g. km, kN for the EV); otherwise all 1.

    Returns
    -------
    Transcription
    """
    state_names = tuple(model.state_names)
    input_names = tuple(model.input_names)
    if int(n_intervals) != n_intervals or n_intervals < 1:
        raise UsageError(f"n_intervals must be a positive integer, got {n_intervals!r}")
    if not dt_s > 0:
        raise UsageError(f"dt_s must be > 0, got {dt_s!r}")
    n = int(n_intervals)
    nx, nu = len(state_names), len(input_names)
    if scale_variables:
        x_scale = (
            np.asarray(x_scale, dtype=float)
            if x_scale is not None
            else np.array([getattr(model, "scales", {}).get(n_, 1.0) for n_ in state_names])
        )
        u_scale = (
            np.asarray(u_scale, dtype=float)
            if u_scale is not None
            else np.array([getattr(model, "scales", {}).get(n_, 1.0) for n_ in input_names])
        )
    else:
        x_scale, u_scale = np.ones(nx), np.ones(nu)

    z = ca.SX.sym("z", nx + nu, n)
    x_last = ca.SX.sym("x_N", nx)
    w = ca.vertcat(ca.vec(z), x_last)
    xs = ca.horzcat(z[:nx, :], x_last)
    states = ca.diag(ca.DM(x_scale)) @ xs
    inputs = ca.diag(ca.DM(u_scale)) @ z[nx:, :]

    if getattr(model, "kind", "continuous") == "discrete":
        scheme = "discrete"
        d = discrete_defect_function(model, float(dt_s))
    else:
        d = defect_function(model.casadi_rhs, float(dt_s), scheme, rk4_substeps)
    dmat = d.map(n)(states[:, :-1], states[:, 1:], inputs)  # (nx, n), physical
    defects = ca.vec(ca.diag(ca.DM(1.0 / x_scale)) @ dmat)
    return Transcription(
        n_intervals=n,
        dt_s=float(dt_s),
        scheme=scheme,
        state_names=state_names,
        input_names=input_names,
        w=w,
        states=states,
        inputs=inputs,
        defects=defects,
        x_scale=x_scale,
        u_scale=u_scale,
        defect_fn=ca.Function("defects", [w], [defects]),
    )


def discrete_defect_function(model, dt_s: float) -> ca.Function:
    """``d(x_k, x_next, u) = x_next − F(x_k, u)`` of a discrete model's one-step map."""
    f = model.casadi_stepper(dt_s)
    nx, nu = f.size1_in(0), f.size1_in(1)
    x = ca.SX.sym("x", nx)
    xn = ca.SX.sym("x_next", nx)
    u = ca.SX.sym("u", nu)
    return ca.Function("defect_discrete", [x, xn, u], [xn - f(x, u)], ["x", "x_next", "u"], ["defect"])


# -- stage-wise transcription (structure-exploiting solvers) -------------------------------------
#: Schemes whose step is implicit in x_{k+1}: the next state is lifted into the stage's controls.
IMPLICIT_SCHEMES = ("midpoint", "trapezoidal")


def step_function(model, dt_s: float, scheme: str = "midpoint", rk4_substeps: int = 5) -> ca.Function | None:
    """Explicit one-step map ``F(x, u) -> x_next`` of an explicit scheme; None for an implicit one.

    ``euler``: ``x + Δt·f(x, u)``; ``rk4``: ``rk4_substeps`` RK4 steps; a discrete model: its own
    ``casadi_stepper``. The implicit schemes (:data:`IMPLICIT_SCHEMES`) have no such map.
    """
    if getattr(model, "kind", "continuous") == "discrete":
        return model.casadi_stepper(dt_s)
    if scheme in IMPLICIT_SCHEMES:
        return None
    f = model.casadi_rhs
    if scheme == "rk4":
        return casadi_rk4_step(f, dt_s, rk4_substeps)
    if scheme != "euler":
        raise UsageError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    return ca.Function("step_euler", [x, u], [x + dt_s * f(x, u)], ["x", "u"], ["x_next"])


@dataclass(frozen=True, eq=False)
class StageNLP:
    """The decision vector and constraints of a :class:`StageTranscription`, in stage order.

    Stage k holds the variables ``[x_k, u_k, ξ_k, extra_k]`` (``[x_N, extra_N]`` at the end) and
    the constraint rows ``[gap_k, defect_k, rows_k]`` (``[rows_N]``): the gap-closing rows
    ``x_{k+1} − ξ_k`` (or ``x_{k+1} − F(x_k, u_k)``) first, then the stage's own rows — the
    layout of a structure-exploiting OCP solver (FATROP's ``N``, ``nx``, ``nu``, ``ng``).

    Attributes
    ----------
    w, g : casadi.SX
    equality : list of bool
        Per row of ``g``: always an equality (gap-closing and defect rows); the other rows'
        bounds are set per solve.
    ix : ndarray of int (N + 1, n_x + n_memory)
        Positions in ``w`` of the scaled stage states (the model's, then the input memory).
    iu, ixi : ndarray of int (N, n_u), (N, n_ξ)
    iextra : list of ndarray of int
        Per stage, the positions of its extra variables (in the order given).
    grows : list of ndarray of int
        Per stage, the rows of its extra constraints.
    nx, nu, ng : list of int (N + 1)
        States, controls and non-dynamic rows per stage.
    """

    w: ca.SX
    g: ca.SX
    equality: list
    ix: np.ndarray
    iu: np.ndarray
    ixi: np.ndarray
    iextra: list
    grows: list
    nx: list
    nu: list
    ng: list

    @property
    def n_w(self) -> int:
        return int(self.w.shape[0])

    @property
    def n_g(self) -> int:
        return int(self.g.shape[0])


@dataclass(frozen=True, eq=False)
class StageTranscription:
    """The transcription of :func:`build_transcription` written stage by stage.

    The defects are the same (the implicit midpoint rule by default); an implicit scheme's next
    state is lifted into the stage's controls as ``ξ_k``, with the defect ``d(x_k, ξ_k, u_k) = 0``
    as a stage equality and the explicit gap-closing row ``x_{k+1} − ξ_k = 0`` (unit coefficient,
    as FATROP requires). Inputs listed in ``memory_inputs`` are also carried as states
    ``m_{k+1} = u_k`` (``m_0`` = the input applied before), so that an input-rate cost
    ``(u_k − m_k)²`` stays inside stage k.

    Attributes
    ----------
    n_intervals : int
    dt_s : float
    scheme : str
    state_names, input_names : tuple of str
    memory_inputs : tuple of int
    x, u, xi, m : list of casadi.SX
        Scaled symbols per stage: states (N + 1), inputs (N), lifted next states (N; empty for
        an explicit scheme), input memory (N + 1).
    states, inputs, memory : casadi.SX
        Physical (n_x, N + 1), (n_u, N), (n_memory, N + 1).
    x_scale, u_scale : ndarray
    """

    n_intervals: int
    dt_s: float
    scheme: str
    state_names: tuple
    input_names: tuple
    memory_inputs: tuple
    x: list
    u: list
    xi: list
    m: list
    states: ca.SX
    inputs: ca.SX
    memory: ca.SX
    x_scale: np.ndarray
    u_scale: np.ndarray
    _gap: list
    _defect: list

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    @property
    def lifted(self) -> bool:
        """The next states are lifted (an implicit scheme)."""
        return bool(self.xi) and self.xi[0].shape[0] > 0

    def assemble(self, extra_vars=None, extra_rows=None) -> StageNLP:
        """``w`` and ``g`` in stage order, with ``extra_vars[k]`` (SX columns: e.g. slacks) and
        ``extra_rows[k]`` (the stage's other constraints, functions of stage-k variables only)."""
        n = self.n_intervals
        ev = list(extra_vars) if extra_vars is not None else [ca.SX(0, 1)] * (n + 1)
        er = list(extra_rows) if extra_rows is not None else [ca.SX(0, 1)] * (n + 1)
        if len(ev) != n + 1 or len(er) != n + 1:
            raise UsageError(f"extra_vars and extra_rows need {n + 1} entries (one per stage)")
        w_parts, g_parts, equality = [], [], []
        ix, iu, ixi, iextra, grows = [], [], [], [], []
        nxs, nus, ngs = [], [], []
        pos = row = 0

        def take(size):
            nonlocal pos
            idx = np.arange(pos, pos + size)
            pos += size
            return idx

        for k in range(n + 1):
            xk = ca.vertcat(self.x[k], self.m[k])
            w_parts.append(xk)
            ix.append(take(xk.shape[0]))
            nu_k = 0
            if k < n:
                w_parts += [self.u[k], self.xi[k]]
                iu.append(take(self.u[k].shape[0]))
                ixi.append(take(self.xi[k].shape[0]))
                nu_k += self.u[k].shape[0] + self.xi[k].shape[0]
            w_parts.append(ev[k])
            iextra.append(take(ev[k].shape[0]))
            nu_k += ev[k].shape[0]
            ng_k = er[k].shape[0]
            if k < n:
                gap, dfc = self._gap[k], self._defect[k]
                g_parts += [gap, dfc]
                equality += [True] * (gap.shape[0] + dfc.shape[0])
                row += gap.shape[0] + dfc.shape[0]
                ng_k += dfc.shape[0]
            g_parts.append(er[k])
            equality += [False] * er[k].shape[0]
            grows.append(np.arange(row, row + er[k].shape[0]))
            row += er[k].shape[0]
            nxs.append(int(xk.shape[0]))
            nus.append(int(nu_k))
            ngs.append(int(ng_k))
        return StageNLP(
            w=ca.vertcat(*w_parts),
            g=ca.vertcat(*g_parts),
            equality=equality,
            ix=np.array(ix),
            iu=np.array(iu).reshape(n, -1),
            ixi=np.array(ixi).reshape(n, -1),
            iextra=iextra,
            grows=grows,
            nx=nxs,
            nu=nus,
            ng=ngs,
        )


def build_stage_transcription(
    model,
    n_intervals: int,
    dt_s: float,
    *,
    scheme: str = "midpoint",
    rk4_substeps: int = 5,
    x_scale=None,
    u_scale=None,
    memory_inputs: tuple = (),
    lift: bool = True,
) -> StageTranscription:
    """The stage-wise transcription of ``model`` (see :class:`StageTranscription`).

    Parameters are those of :func:`build_transcription` (variables always scaled, by the model's
    scales unless given), plus ``memory_inputs``: indices of inputs carried as states, and
    ``lift``: lift an implicit scheme's next state (FATROP needs it); without, the rows between
    stages are the defects ``d(x_k, x_{k+1}, u_k)`` themselves (a general NLP solver's choice:
    fewer variables).

    Examples
    --------
    >>> from sindyc_ev.ev.models import make_model
    >>> tr = build_stage_transcription(make_model("general"), 10, 1.0)
    >>> nlp = tr.assemble()
    >>> nlp.w.shape, nlp.g.shape, nlp.nu[:2], nlp.ng[:2]
    ((83, 1), (60, 1), [5, 5], [3, 3])
    """
    state_names, input_names = tuple(model.state_names), tuple(model.input_names)
    if int(n_intervals) != n_intervals or n_intervals < 1:
        raise UsageError(f"n_intervals must be a positive integer, got {n_intervals!r}")
    if not dt_s > 0:
        raise UsageError(f"dt_s must be > 0, got {dt_s!r}")
    n, nx, nu = int(n_intervals), len(state_names), len(input_names)
    scales = getattr(model, "scales", {})
    xs = (
        np.asarray(x_scale, dtype=float) if x_scale is not None else np.array([scales.get(s, 1.0) for s in state_names])
    )
    us = (
        np.asarray(u_scale, dtype=float) if u_scale is not None else np.array([scales.get(s, 1.0) for s in input_names])
    )
    mem = tuple(int(j) for j in memory_inputs)
    discrete = getattr(model, "kind", "continuous") == "discrete"
    if discrete:
        scheme = "discrete"
    F = step_function(model, float(dt_s), scheme, rk4_substeps)
    d = None if F is not None else defect_function(model.casadi_rhs, float(dt_s), scheme, rk4_substeps)
    lifted = F is None and lift
    x = [ca.SX.sym(f"x_{k}", nx) for k in range(n + 1)]
    m = [ca.SX.sym(f"m_{k}", len(mem)) for k in range(n + 1)]
    u = [ca.SX.sym(f"u_{k}", nu) for k in range(n)]
    xi = [ca.SX.sym(f"xi_{k}", nx if lifted else 0) for k in range(n)]
    dx, du = ca.DM(xs), ca.DM(us)
    inv_x = ca.DM(1.0 / xs)
    mem_scale = ca.DM(us[list(mem)]) if mem else ca.DM(0, 1)
    gap, defect = [], []
    for k in range(n):
        xk, uk = x[k] * dx, u[k] * du
        if lifted:  # x_{k+1} − ξ_k, and d(x_k, ξ_k, u_k) = 0 in scaled units
            assert d is not None  # (lifted: an implicit scheme, F is None)
            g_x = x[k + 1] - xi[k]
            defect.append(d(xk, xi[k] * dx, uk) * inv_x)
        elif F is None:  # the defect itself links the stages
            assert d is not None  # (built when F is None)
            g_x = d(xk, x[k + 1] * dx, uk) * inv_x
            defect.append(ca.SX(0, 1))
        else:  # x_{k+1} − F(x_k, u_k)/scale: the unit coefficient on x_{k+1}, exactly
            g_x = x[k + 1] - F(xk, uk) * inv_x
            defect.append(ca.SX(0, 1))
        # the memory is scaled as its input: the copy has unit coefficients
        g_m = m[k + 1] - u[k][list(mem)] if mem else ca.SX(0, 1)
        gap.append(ca.vertcat(g_x, g_m))
    states = ca.horzcat(*x) * ca.repmat(dx, 1, n + 1)
    inputs = ca.horzcat(*u) * ca.repmat(du, 1, n)
    memory = ca.horzcat(*m) * ca.repmat(mem_scale, 1, n + 1) if mem else ca.SX(0, n + 1)
    return StageTranscription(
        n_intervals=n,
        dt_s=float(dt_s),
        scheme=scheme,
        state_names=state_names,
        input_names=input_names,
        memory_inputs=mem,
        x=x,
        u=u,
        xi=xi,
        m=m,
        states=states,
        inputs=inputs,
        memory=memory,
        x_scale=xs,
        u_scale=us,
        _gap=gap,
        _defect=defect,
    )
