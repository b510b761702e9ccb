"""Nonlinear MPC: the horizon problem in CasADi, solved by FATROP or IPOPT, built once.

The transcription is the planner's defects (:mod:`sindyc_ev.control.transcription`,
implicit-midpoint by default; a discrete model's own steps), over H steps,
written stage by stage (:func:`~sindyc_ev.control.transcription.build_stage_transcription`):
stage k holds ``x_k``, then its controls — ``u_k``, the lifted next state ``ξ_k``
of the implicit rule and the stage's slacks — and its constraint rows follow its
variables (the gap-closing row ``x_{k+1} − ξ_k``, the defect ``d(x_k, ξ_k, u_k) = 0``,
the soft limits of x_k, the distance window's rows). Every soft limit keeps its
exact L1 penalty with per-stage slacks as stage controls, the last stage's band
and distance window included. That is the layout of an optimal-control problem,
which FATROP (CasADi's ``fatrop`` plugin, an interior-point method with a Riccati
recursion) exploits. IPOPT (the reference) solves the same problem in
the same order without the lifting (the defect ``d(x_k, x_{k+1}, u_k)`` links the
stages) and with the distance window as one slack and two rows on the state at the
window's stage (a one-hot parameter): fewer variables and rows.

The cost and constraints come from a :class:`~sindyc_ev.control.costs.HorizonCost`
(a tracking cost, the EV's economic cost, ...); an input-rate weight
carries the previous input as a state (``m_{k+1} = u_k``) so that every cost term
stays inside one stage. The NLP is built a single time in :meth:`NMPC.setup`; each
:meth:`NMPC.step` only writes numbers into arrays allocated once — the initial
state (as bounds of x_0), the soft limits and the window (as bounds of their rows),
the references and linear terms (parameters), the warm start (the previous primal
solution shifted by one stage; IPOPT also takes the multipliers as they were,
FATROP's CasADi interface takes primal values only). A warm-started solve that fails
is solved once more from the cost's guess (``info["cold_retry"]``: a warm start can leave
FATROP's barrier too small to recover, ``docs/control.md``); a step
whose solve still fails is reported failed (``success=False``), and the closed loop
falls back and counts it.

``solver="auto"`` (the default) is FATROP on every step, and on a step FATROP fails (warm,
then cold, or with an exception) IPOPT on the same lifted NLP, cold from the cost's guess — built on the first
such step. FATROP stops at tiny steps on degenerate stand-still problems from a poor first
guess where IPOPT converges; "auto" keeps IPOPT's robustness at FATROP's speed. The step
records who solved it (``info["solver"]``, FATROP's status in ``info["fatrop_status"]``),
:attr:`NMPC.ipopt_fallback_steps` counts them; if IPOPT fails too, the step is failed. A cost
FATROP cannot take (one that couples two stages) gets IPOPT for every step
(:attr:`NMPC.auto_reason` says why).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.control.casadi_eval import BufferedCall, compiled_function, compiled_nlpsol
from sindyc_ev.control.settings import NMPC_SOLVERS, MPCSettings
from sindyc_ev.control.transcription import build_stage_transcription
from sindyc_ev.errors import ControllerError

if TYPE_CHECKING:
    from sindyc_ev.control.costs import CostStructure, HorizonCost

__all__ = [
    "NMPC",
    "ipopt_options",
    "fatrop_options",
    "fatrop_status",
    "solver_status",
    "ACCEPTED",
    "FATROP_ACCEPTED",
    "FATROP_FLAGS",
    "NONFINITE_STATUS",
]

#: IPOPT statuses accepted as a usable solution.
ACCEPTED = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
#: FATROP's return flags (``IpSolverReturnFlag``, in the order of their integer codes).
FATROP_FLAGS = (
    "Success",
    "MaxIterExceeded",
    "StopAtTinyStep",
    "StopAtAcceptablePoint",
    "LocalInfeasibility",
    "FeasiblePointFound",
    "DivergingIterates",
    "ErrorInStepComputation",
    "InvalidOption",
    "InternalError",
    "Unknown",
)
#: FATROP flags accepted as a usable solution (the counterparts of :data:`ACCEPTED`).
FATROP_ACCEPTED = {"Success", "StopAtAcceptablePoint"}
#: Status of a FATROP step not attempted: the NLP's derivatives are not finite at its first guess
#: (FATROP does not stop on a NaN or an infinity; it was seen iterating without end).
NONFINITE_STATUS = "NonFiniteDerivatives"


def ipopt_options(settings: MPCSettings, warm: bool) -> dict:
    """IPOPT options of the receding-horizon solves."""
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.max_iter": settings.max_iter,
        "ipopt.tol": settings.tol,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_iter": 5,
        "ipopt.linear_solver": "mumps",
        "ipopt.hessian_approximation": "exact",
    }
    if warm:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-3,
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6,
                "ipopt.mu_strategy": "adaptive",
            }
        )
    return opts


def fatrop_options(settings: MPCSettings, nlp, warm: bool) -> dict:
    """FATROP options: the stage structure given explicitly (``structure_detection="manual"``).

    ``"auto"`` detects the same ``N``, ``nx``, ``nu``, ``ng`` from the Jacobian's sparsity and the
    ``equality`` flags (tested); the manual structure skips that search and cannot be fooled.
    """
    fat = {
        "print_level": 0,
        "max_iter": settings.max_iter,
        "tol": settings.tol,
        "tol_acceptable": 1e-4,
        "acceptable_iter": 5,
    }
    if warm:
        fat.update({"mu_init": 1e-4, "bound_push": 1e-8, "bound_frac": 1e-8})
    return {
        "print_time": False,
        "structure_detection": "manual",
        "N": len(nlp.nx) - 1,
        "nx": list(nlp.nx),
        "nu": list(nlp.nu),
        "ng": list(nlp.ng),
        "fatrop": fat,
    }


def fatrop_status(stats: dict) -> str:
    """FATROP's return flag as a name (``"fatrop_code_<n>"`` for a code outside :data:`FATROP_FLAGS`).

    The flag is ``stats["fatrop"]["return_flag"]``; CasADi's own ``return_status`` is only 0
    (success) or non-zero, used when the flag is missing.
    """
    code: Any = (stats.get("fatrop") or {}).get("return_flag", stats.get("return_status"))  # whatever CasADi put
    try:
        code = int(code)
    except (TypeError, ValueError):
        return "unknown"
    if code == -1:
        return "Exception"
    return FATROP_FLAGS[code] if 0 <= code < len(FATROP_FLAGS) else f"fatrop_code_{code}"


def _nlp_function_time_s(stats: dict) -> float:
    """Wall time a solve spent evaluating the NLP's CasADi functions (``t_wall_nlp_*`` of CasADi's stats: the
    objective, constraints and their derivatives), in s: the part of the solver's time that ``jit`` compiles."""
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))


def solver_status(solver: str, stats: dict) -> tuple[str, bool]:
    """``(status, success)`` of a solve, the same rule for both solvers: the solver's converged and
    acceptable-level statuses succeed, any other fails (the closed loop falls back and counts it)."""
    if solver == "fatrop":
        status = fatrop_status(stats)
        return status, status in FATROP_ACCEPTED
    status = str(stats.get("return_status", "unknown"))
    return status, status in ACCEPTED


class DeadlineCallback(ca.Callback):
    """IPOPT's iteration callback: stops the solve (``User_Requested_Stop``, a failed step) once the
    controller's step deadline (:class:`~sindyc_ev.control.timing.StepDeadline`) has passed.

    It takes none of the iterate (empty inputs), so an iteration pays one Python call.
    """

    def __init__(self, deadline):
        ca.Callback.__init__(self)
        self.deadline = deadline
        self.construct("nmpc_deadline", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        return [1.0 if self.deadline.spent() else 0.0]


def _stage_of(nlp) -> np.ndarray:
    """Stage of each variable of ``nlp.w``."""
    sizes = [nx + nu for nx, nu in zip(nlp.nx, nlp.nu)]
    return np.repeat(np.arange(len(sizes)), sizes)


def check_stage_separable(objective: ca.SX, nlp) -> None:
    """Raise ControllerError when the objective couples variables of two stages (FATROP keeps only
    the stage blocks of the Hessian: a coupling term would be dropped silently)."""
    hs = ca.hessian(objective, nlp.w)[0].sparsity()
    rows, cols = (np.asarray(a, dtype=int) for a in hs.get_triplet())
    stage = _stage_of(nlp)
    bad = np.flatnonzero(stage[rows] != stage[cols])
    if bad.size:
        raise ControllerError(
            "the NMPC objective couples two stages (a cost term on variables of stages "
            f"{stage[rows[bad[0]]]} and {stage[cols[bad[0]]]}); FATROP needs a stage-wise "
            "separable cost: use solver='ipopt'"
        )


class NMPC(Controller):
    """Receding-horizon NMPC with FATROP or IPOPT on any model of the system protocol.

    Parameters
    ----------
    model : BaseSystem
        Prediction model: a true system or a SINDyC surrogate (unchanged), a baseline.
    cost : HorizonCost
        Cost and constraints.
    settings : MPCSettings, default=MPCSettings()
        ``settings.solver`` chooses FATROP, IPOPT (the same NLP) or "auto" (FATROP, IPOPT on
        the steps FATROP fails).
    scheme : {"midpoint", "trapezoidal", "rk4", "euler"}, default="midpoint"
        Transcription of a continuous model (see :mod:`~sindyc_ev.control.transcription`).

    Attributes
    ----------
    nlp_solver : {"fatrop", "ipopt"}
        The solver of every step ("auto": FATROP, or IPOPT when FATROP cannot take the cost).
    ipopt_fallback_steps : int
        "auto": steps FATROP failed and IPOPT solved (or failed too) since :meth:`setup`.
    auto_reason : str or None
        "auto": why FATROP could not take the problem, None when it does.

    Examples
    --------
    >>> import numpy as np
    >>> from sindyc_ev.systems import make_system
    >>> from sindyc_ev.control import NMPC, MPCSettings, Reference, TrackingCost
    >>> pend = make_system("pendulum")
    >>> cost = TrackingCost(Reference.constant({"theta_rad": 0.5}, 10.0))
    >>> ctrl = NMPC(pend, cost, MPCSettings(horizon_steps=10, dt_s=0.1)).setup()
    >>> u, rec = ctrl.step(np.zeros(2), 0.0)
    >>> rec.success, bool(u[0] > 0)
    (True, True)
    """

    name = "nmpc"

    # set by setup(): _build() calls _require_cost(), so a built NMPC has a cost and its structure
    cost: HorizonCost
    structure: CostStructure
    _lam_x: np.ndarray | None  # IPOPT's multipliers of the last accepted step (its warm start)
    _lam_g: np.ndarray | None
    _win_stage: int | None

    def __init__(self, model, cost, settings: MPCSettings | None = None, *, scheme: str = "midpoint"):
        super().__init__(model, cost, settings)
        self.scheme = scheme
        self._solver_time_s = 0.0  # the step's time in its solvers' calls, summed over its solves (_call)
        self._function_time_s = 0.0  # ... and the part of it in the NLP's functions

    def solver_summary(self) -> dict:
        """``setting`` (``settings.solver``), ``nlp_solver`` (:attr:`nlp_solver`, the solver of every
        step), ``ipopt_fallback_steps`` (``auto``: the steps FATROP failed and IPOPT solved again, since
        :meth:`setup`) and, where ``auto`` chose IPOPT for every step, ``auto_reason``."""
        out = {
            "setting": self.settings.solver,
            "nlp_solver": self.nlp_solver,
            "ipopt_fallback_steps": int(self.ipopt_fallback_steps),
        }
        if self.auto_reason:
            out["auto_reason"] = str(self.auto_reason)
        return out

    def _reset(self) -> None:
        self._has_prev = False
        self._lam_x = self._lam_g = None

    # -- build ----------------------------------------------------------------------------------
    def _build(self) -> None:
        self._require_cost()
        s = self.settings
        if s.solver not in NMPC_SOLVERS:  # settings validate it; a guard for hand-made objects
            raise ControllerError(f"unknown NMPC solver {s.solver!r}; choose from {NMPC_SOLVERS}")
        self._ipopt_fallback, self.ipopt_fallback_steps, self.auto_reason = None, 0, None
        if s.solver != "auto":
            self._build_for(s.solver)
            return
        try:  # "auto": FATROP for every step, IPOPT for the steps FATROP fails (built on the first)
            self._build_for("fatrop")
        except ControllerError as exc:  # a problem FATROP cannot take (a cost coupling two stages):
            self.auto_reason = str(exc)  # IPOPT for every step, on its own layout
            self._build_for("ipopt")

    def _build_for(self, primary: str) -> None:
        """The NLP and its solvers for ``primary`` ("fatrop": the lifted layout; "ipopt")."""
        s, cs = self.settings, self.structure
        self._primary = self.nlp_solver = primary
        h = s.horizon_steps
        self._iq = np.flatnonzero(cs.state_weight > 0)
        self._ir = np.flatnonzero(cs.input_weight > 0)
        self._ird = np.flatnonzero(cs.rate_weight > 0)
        self._lin_idx = np.argwhere(cs.linear_mask)  # rows (stage-1, state)
        tr = build_stage_transcription(
            self.model,
            h,
            s.dt_s,
            scheme=self.scheme,
            x_scale=cs.nlp_x_scale,
            u_scale=cs.nlp_u_scale,
            memory_inputs=tuple(self._ird),
            lift=primary == "fatrop",
        )
        self.tr = tr
        ns, has_w = cs.n_soft, cs.window_state is not None
        # the distance window: FATROP gets rows and a slack at every stage, bounded only at the
        # window's stage of the step (each row is a function of one stage); IPOPT one slack and two
        # rows on the state at that stage picked by a one-hot parameter (fewer rows, the faster
        # form for IPOPT: docs/control.md)
        self._onehot_window = has_w and primary == "ipopt"
        p_win = ca.SX.sym("window_stage", h if self._onehot_window else 0)
        sig_s = [ca.SX.sym(f"sigma_{k}", ns) for k in range(h + 1)]
        sig_w = [
            ca.SX.sym(f"sigma_w_{k}", 1 if has_w and k >= 1 and (primary == "fatrop" or k == h) else 0)
            for k in range(h + 1)
        ]
        extra_vars, extra_rows = [ca.SX(0, 1)], [ca.SX(0, 1)]
        for k in range(1, h + 1):
            # soft limits x + σ ≥ lower, x − σ ≤ upper: one slack for both sides (lower ≤ upper, so
            # at most one side is violated and σ is its violation — the exact L1 penalty); the same
            # for the window
            xk = tr.states[:, k]
            soft = ca.vertcat(*[xk[int(i)] for i in cs.soft_states]) if ns else ca.SX(0, 1)
            rows = [soft + sig_s[k], soft - sig_s[k]]
            if sig_w[k].shape[0] and cs.window_state is not None:  # a window slack: has_w
                xw = (
                    ca.dot(p_win, tr.states[int(cs.window_state), 1:].T)
                    if self._onehot_window
                    else xk[int(cs.window_state)]
                )
                rows += [xw + sig_w[k], xw - sig_w[k]]
            extra_vars.append(ca.vertcat(sig_s[k], sig_w[k]))
            extra_rows.append(ca.vertcat(*rows))
        nlp = tr.assemble(extra_vars, extra_rows)
        self.nlp = nlp
        obj, p = self._objective(tr, sig_s, sig_w)
        p = ca.vertcat(p, p_win)
        self._index(nlp, ns, has_w)
        if primary == "fatrop":
            check_stage_separable(obj, nlp)
        problem = {"x": nlp.w, "p": p, "f": obj, "g": nlp.g}
        self._problem = problem if s.solver == "auto" and primary == "fatrop" else None
        self._deadline_cb = DeadlineCallback(self.deadline)  # IPOPT's time limit: the step budget
        try:
            if primary == "fatrop":
                self.solver = ca.nlpsol("nmpc", "fatrop", problem, fatrop_options(s, nlp, warm=True))
                self.solver_cold = ca.nlpsol("nmpc_cold", "fatrop", problem, fatrop_options(s, nlp, warm=False))
            else:
                self.solver = ca.nlpsol("nmpc", "ipopt", problem, self._ipopt_options(warm=True))
                self.solver_cold = ca.nlpsol("nmpc_cold", "ipopt", problem, self._ipopt_options(warm=False))
            if s.jit:  # the same solvers on the NLP's functions compiled (cached on disk by their code)
                warm_opts, cold_opts = (
                    (fatrop_options(s, nlp, warm=w) for w in (True, False))
                    if primary == "fatrop"
                    else (self._ipopt_options(warm=w) for w in (True, False))
                )
                self.solver = compiled_nlpsol("nmpc", primary, self.solver, warm_opts)
                self.solver_cold = compiled_nlpsol("nmpc_cold", primary, self.solver_cold, cold_opts)
        except RuntimeError as exc:  # e.g. a structure FATROP cannot take
            raise ControllerError(f"building the NMPC's {primary} solver failed: {exc}") from None
        self._derivatives = None
        if primary == "fatrop":  # checked at every first guess (IPOPT stops on a NaN by itself)
            w = problem["x"]
            self._derivatives = ca.Function(
                "nmpc_derivatives",
                [w, p],
                [ca.gradient(obj, w), ca.jacobian(nlp.g, w), ca.hessian(obj + ca.sum1(nlp.g), w)[0]],
            )
            if s.jit:
                self._derivatives = compiled_function(self._derivatives)
        self._allocate(nlp)
        if self._derivatives is not None:  # their nonzeros, evaluated on the guess's arrays in place
            d = self._derivatives
            self._derivatives_out = [np.zeros(d.nnz_out(i)) for i in range(d.n_out())]
            self._derivatives_call = BufferedCall(d, [self._w0, self._p], self._derivatives_out)

    def _ipopt_options(self, warm: bool) -> dict:
        """:func:`ipopt_options` with the step deadline's iteration callback."""
        return {**ipopt_options(self.settings, warm), "iteration_callback": self._deadline_cb}

    def _finite_at_guess(self) -> bool:
        """The objective's gradient, the constraints' Jacobian and the Hessian of their sum are finite
        at the first guess in place (FATROP's steps only; True otherwise)."""
        if self._derivatives is None:
            return True
        self._derivatives_call()
        return all(bool(np.isfinite(a).all()) for a in self._derivatives_out)

    def _objective(self, tr, sig_s, sig_w) -> tuple[ca.SX, ca.SX]:
        """(objective, parameter vector) on the stage transcription."""
        cs, h = self.structure, self.settings.horizon_steps
        iq, ir, ird, lin_idx = self._iq, self._ir, self._ird, self._lin_idx
        x_k, u_k = tr.states[:, 1:], tr.inputs  # (nx, h), (nu, h)
        p_r = ca.SX.sym("r", len(iq) * h)
        p_ur = ca.SX.sym("ur", len(ir) * h)
        p_lin = ca.SX.sym("lin", len(lin_idx))
        obj = ca.SX(0.0)
        for n, i in enumerate(iq):
            obj += cs.state_weight[i] * ca.sumsqr(x_k[int(i), :].T - p_r[n * h : (n + 1) * h])
        for n, j in enumerate(ir):
            obj += cs.input_weight[j] * ca.sumsqr(u_k[int(j), :].T - p_ur[n * h : (n + 1) * h])
        for n, j in enumerate(ird):  # u_k − u_{k−1} with m_0 = the previous input, m_k = u_{k−1}
            obj += cs.rate_weight[j] * ca.sumsqr(u_k[int(j), :] - tr.memory[n, :h])
        for n, (k, i) in enumerate(lin_idx):
            obj += p_lin[n] * x_k[int(i), int(k)]
        if cs.nonlinear_term is not None:
            obj += cs.nonlinear_term(tr.states, tr.inputs)
        if cs.window_state is not None:
            obj += cs.window_weight * ca.sum1(ca.vertcat(*sig_w))
        for n in range(cs.n_soft):
            obj += cs.soft_weight[n] * ca.sum1(ca.vertcat(*[s[n] for s in sig_s[1:]]))
        return obj, ca.vertcat(p_r, p_ur, p_lin)

    def _index(self, nlp, ns: int, has_w: bool) -> None:
        """Index arrays into w and g, used to write the step's numbers in place."""
        nx = self.tr.n_states
        ex, rows = nlp.iextra[1:], nlp.grows[1:]  # stages 1 … H
        self._ix, self._imem = nlp.ix[:, :nx], nlp.ix[:, nx:]
        self._iu, self._ixi = nlp.iu, nlp.ixi
        self._isl = np.array([e[:ns] for e in ex]).reshape(len(ex), ns)
        self._g_lo = np.array([r[:ns] for r in rows]).reshape(len(rows), ns)
        self._g_hi = np.array([r[ns : 2 * ns] for r in rows]).reshape(len(rows), ns)
        # window slack and rows per stage (FATROP), or at the last stage only (IPOPT, one-hot)
        with_w = [k for k, e in enumerate(ex) if e.size > ns] if has_w else []
        self._iwin = np.array([ex[k][ns] for k in with_w], dtype=int)
        self._g_wlo = np.array([rows[k][2 * ns] for k in with_w], dtype=int) if has_w else None
        self._g_whi = np.array([rows[k][2 * ns + 1] for k in with_w], dtype=int) if has_w else None
        # the shift of the warm start: stage k takes stage k+1's values, the last stage keeps its own;
        # slacks move with their stage, the last one starts at 0
        stage_blocks = [(self._ix, True), (self._imem, True), (self._iu, True), (self._ixi, True), (self._isl, False)]
        dst, src = [], []
        for idx, keep_last in stage_blocks:
            if idx.size == 0:
                continue
            dst.append(idx[:-1].ravel())
            src.append(idx[1:].ravel())
            if keep_last:
                dst.append(idx[-1].ravel())
                src.append(idx[-1].ravel())
        self._shift_dst, self._shift_src = np.concatenate(dst), np.concatenate(src)
        self._zero_on_shift = np.concatenate([self._isl[-1].ravel(), self._iwin]).astype(int)

    def _allocate(self, nlp) -> None:
        """Bounds, parameters and warm-start arrays, allocated once and overwritten each step."""
        s, cs, tr = self.settings, self.structure, self.tr
        h = s.horizon_steps
        n_w, n_g = nlp.n_w, nlp.n_g
        self._lbw, self._ubw = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        self._lbw[self._ix[1:]] = cs.hard_lower / tr.x_scale
        self._ubw[self._ix[1:]] = cs.hard_upper / tr.x_scale
        self._lbw[self._iu] = cs.input_lower / tr.u_scale
        self._ubw[self._iu] = cs.input_upper / tr.u_scale
        self._lbw[self._isl], self._lbw[self._iwin] = 0.0, 0.0
        self._lbg, self._ubg = np.full(n_g, -np.inf), np.full(n_g, np.inf)
        eq = np.flatnonzero(nlp.equality)
        self._lbg[eq], self._ubg[eq] = 0.0, 0.0
        self._win_stage = None  # the stage whose window rows are set
        n_r, n_ur = len(self._iq) * h, len(self._ir) * h
        n_lin, n_win = len(self._lin_idx), h if self._onehot_window else 0
        self._p = np.zeros(n_r + n_ur + n_lin + n_win)
        self._p_r = self._p[:n_r].reshape(len(self._iq), h)  # views: written in place
        self._p_ur = self._p[n_r : n_r + n_ur].reshape(len(self._ir), h)
        self._p_lin = self._p[n_r + n_ur : n_r + n_ur + n_lin]
        self._p_win = self._p[n_r + n_ur + n_lin :]
        self._w0 = np.zeros(n_w)
        self._w_prev = np.zeros(n_w)
        self._has_prev = False
        self._lam_x = self._lam_g = None
        self._args = {
            "x0": self._w0,
            "p": self._p,
            "lbx": self._lbw,
            "ubx": self._ubw,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        self._mem_u_scale = tr.u_scale[self._ird]
        jd = list(cs.disturbance_inputs)
        self._idist = self._iu[:, jd]  # (h, n_d) positions in w of the disturbances
        self._dist_scale = tr.u_scale[jd]

    # -- step -----------------------------------------------------------------------------------
    def _set_bounds(self, x, data) -> None:
        """x_0 fixed, the memory's m_0, the soft limits and the window of the moment, in place."""
        tr = self.tr
        xs = x / tr.x_scale
        self._lbw[self._ix[0]] = xs
        self._ubw[self._ix[0]] = xs
        if self._ird.size:
            m0 = data.u_prev[self._ird] / self._mem_u_scale
            self._lbw[self._imem[0]] = m0
            self._ubw[self._imem[0]] = m0
        if self._idist.size:  # measured disturbances: fixed at their preview, never optimised
            d = data.disturbance / self._dist_scale
            self._lbw[self._idist] = d
            self._ubw[self._idist] = d
        self._lbg[self._g_lo] = data.soft_lower
        self._ubg[self._g_hi] = data.soft_upper
        if self._g_wlo is not None and self._g_whi is not None:  # both, or neither (has_w)
            k = int(data.window_stage) - 1
            j = 0 if self._onehot_window else k  # the rows of the window
            if self._win_stage is not None and self._win_stage != k and not self._onehot_window:
                self._lbg[self._g_wlo[self._win_stage]] = -np.inf
                self._ubg[self._g_whi[self._win_stage]] = np.inf
            self._lbg[self._g_wlo[j]] = data.window_lower
            self._ubg[self._g_whi[j]] = data.window_upper
            self._win_stage = k

    def _set_params(self, data) -> None:
        if self._onehot_window:
            self._p_win[:] = 0.0
            self._p_win[int(data.window_stage) - 1] = 1.0
        self._p_r[:] = data.state_ref[:, self._iq].T
        self._p_ur[:] = data.input_ref[:, self._ir].T
        if len(self._lin_idx):
            self._p_lin[:] = data.state_linear[self._lin_idx[:, 0], self._lin_idx[:, 1]]

    def _set_initial_guess(self, x, data) -> None:
        tr, w0 = self.tr, self._w0
        if not self._has_prev:  # the cost's guess, shifted to the measured state
            states = data.guess_states + (x - data.guess_states[0])
            w0[self._ix] = states / tr.x_scale
            w0[self._iu] = data.guess_inputs / tr.u_scale
            if self._ixi.size:
                w0[self._ixi] = states[1:] / tr.x_scale
            if self._ird.size:
                w0[self._imem[0]] = data.u_prev[self._ird] / self._mem_u_scale
                w0[self._imem[1:]] = data.guess_inputs[:, self._ird] / self._mem_u_scale
            w0[self._isl] = 0.0
            w0[self._iwin] = 0.0
        else:
            w0[self._shift_dst] = self._w_prev[self._shift_src]
            w0[self._zero_on_shift] = 0.0
        w0[self._ix[0]] = x / tr.x_scale
        if self._ird.size:
            w0[self._imem[0]] = data.u_prev[self._ird] / self._mem_u_scale

    def _window_slack(self, w, data) -> list:
        """``[below, above]``: how far the window's stage misses the window (its slack, by side)."""
        if self._win_stage is None or self.structure.window_state is None:  # (set only with a window)
            return []
        k = self._win_stage
        xw = w[self.nlp.ix[k + 1, int(self.structure.window_state)]] * self.tr.x_scale[int(self.structure.window_state)]
        sigma = float(w[self._iwin[0 if self._onehot_window else k]])
        return [sigma if xw < data.window_lower else 0.0, sigma if xw > data.window_upper else 0.0]

    def _timed(self, solver, **kwargs):
        """``solver(**kwargs)``: (solution, stats), the step's solver and function times grown by this call's (its
        wall also when the solver raises)."""
        t0 = time.perf_counter()
        try:
            sol = solver(**kwargs)
        finally:
            self._solver_time_s += time.perf_counter() - t0
        stats = solver.stats()
        self._function_time_s += _nlp_function_time_s(stats)
        return sol, stats

    def _call(self, warm: bool):
        """One solve from the arrays in place: (solution, stats), timed (:meth:`_timed`)."""
        if warm and self._primary == "ipopt":
            # warm: the previous step was accepted and IPOPT's multipliers kept
            assert self._lam_x is not None and self._lam_g is not None
            return self._timed(self.solver, **self._args, lam_x0=self._lam_x, lam_g0=self._lam_g)
        return self._timed(self.solver if warm else self.solver_cold, **self._args)

    def _call_ipopt_fallback(self):
        """``solver="auto"``: the step FATROP failed, solved by IPOPT cold from the arrays in place
        (the same lifted NLP; IPOPT built on the first such step): (solution, stats), timed as :meth:`_call`."""
        if self._ipopt_fallback is None:
            self._ipopt_fallback = ca.nlpsol("nmpc_ipopt", "ipopt", self._problem, self._ipopt_options(warm=False))
        return self._timed(self._ipopt_fallback, **self._args)

    def _attempt(self, warm: bool):
        """One solve on the primary solver from the guess in place, not attempted where FATROP would
        meet a NaN or an infinity in the derivatives: (solution or None, status, success, iterations)."""
        if not self._finite_at_guess():
            return None, NONFINITE_STATUS, False, 0
        sol, stats = self._call(warm)
        status, success = solver_status(self._primary, stats)
        return sol, status, success, int(stats.get("iter_count", 0))

    def _solve_primary(self, x, data, warm: bool):
        """The step on the primary solver, a failed warm start once more cold from the cost's guess:
        (solution, status, success, iterations, retried)."""
        sol, status, success, iterations = self._attempt(warm)
        retried = False
        if warm and not success and not self.deadline.spent():  # no retry past the step budget
            self._has_prev, retried = False, True
            self._set_initial_guess(x, data)
            sol, status, success, it_cold = self._attempt(False)
            iterations += it_cold
        return sol, status, success, iterations, retried

    def _solve(self, x: np.ndarray, t_s: float) -> tuple[np.ndarray, StepRecord]:
        t0 = time.perf_counter()
        cs, tr = self.structure, self.tr
        data = self.cost.data(t_s, x, self._u_prev)
        self._set_bounds(x, data)
        self._set_params(data)
        self._set_initial_guess(x, data)
        warm, solver, failed_status = self._has_prev, self._primary, None
        self._solver_time_s = self._function_time_s = 0.0  # the step's, over its solves (_call)
        try:
            sol, status, success, iterations, retried = self._solve_primary(x, data, warm)
        except RuntimeError as exc:  # a solver's exception: the closed loop counts it as a failed
            if self._problem is None:  # step; "auto" gives the step to IPOPT first
                raise
            sol, status, success, iterations, retried = None, f"exception: {exc}", False, 0, False
        budget_spent = not success and self.deadline.spent()
        if not success and self._problem is not None and not budget_spent:  # "auto": FATROP failed; IPOPT, cold
            self._has_prev, failed_status, solver = False, status, "ipopt"
            self._set_initial_guess(x, data)
            sol, stats = self._call_ipopt_fallback()
            status, success = solver_status("ipopt", stats)
            iterations += int(stats.get("iter_count", 0))
            self.ipopt_fallback_steps += 1
        if sol is None:  # FATROP alone, not attempted (non-finite derivatives): a failed step
            sol = {"x": self._w0.copy(), "f": np.nan}
        w = np.asarray(sol["x"]).ravel()
        if success:
            self._w_prev[:] = w
            self._has_prev = True
            if self._primary == "ipopt":
                self._lam_x = np.asarray(sol["lam_x"]).ravel()
                self._lam_g = np.asarray(sol["lam_g"]).ravel()
        else:  # next step starts cold from the cost's guess
            self._has_prev = False
            self._lam_x = self._lam_g = None
        states = w[self._ix] * tr.x_scale
        inputs = w[self._iu] * tr.u_scale
        u = np.clip(inputs[0], cs.input_lower, cs.input_upper)
        names = self.model.state_names
        sl = w[self._isl]  # (h, ns)
        info = {
            "objective": float(sol["f"]),
            "warm": warm,
            "solver": solver,
            "cold_retry": retried,
            "solver_time_s": self._solver_time_s,
            "function_time_s": self._function_time_s,
            "slack_max": {names[i]: float(sl[:, n].max()) for n, i in enumerate(cs.soft_states)},
            "window_slack": self._window_slack(w, data),
        }
        if failed_status is not None:  # "auto": FATROP's status on the step IPOPT solved
            info["fatrop_status"] = failed_status
        if budget_spent:  # the step budget ended the step's solves (no retry)
            info["budget_spent"] = True
        rec = StepRecord(t_s, success, status, iterations, time.perf_counter() - t0, states, inputs, info=info)
        return u, rec
