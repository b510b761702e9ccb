"""Settings of the receding-horizon controllers: horizon, step, solver and its limits.

What a controller needs whatever it controls. Weights, limits and constraint margins belong
to the cost (e.g. the EV's :class:`~sindyc_ev.ev.economic.EconomicSettings`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from sindyc_ev.errors import ParameterError

__all__ = ["MPCSettings", "QP_SOLVERS", "NMPC_SOLVERS", "LTV_AUTO_DAQP_MAX_HORIZON"]

#: QP back ends of the LTV-QP controllers (``MPCSettings.qp_solver``).
QP_SOLVERS = ("osqp", "daqp", "auto")
#: ``MPCSettings(qp_solver="auto")``: the LTV-QP uses DAQP up to this horizon and OSQP beyond. DAQP
#: refactorises its working set at every step (the rows change with the linearisation), O(n_active² ·
#: n_inputs), and is overtaken by OSQP on long horizons (benchmarks/bench_qp.py, docs/control.md).
LTV_AUTO_DAQP_MAX_HORIZON = 50

#: NLP solvers of the NMPC (the same stage-wise NLP): FATROP exploits its optimal-control
#: structure, IPOPT is the general-purpose reference, "auto" is FATROP with IPOPT on the steps
#: FATROP fails.
NMPC_SOLVERS = ("ipopt", "fatrop", "auto")


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the receding-horizon controllers.

    Parameters
    ----------
    horizon_steps : int, default=20
        Prediction horizon H, in controller steps (the thesis's 20 s).
    dt_s : float, default=1.0
        Controller step; the control is held for it.
    max_iter : int, default=100
        Iteration limit of the solver (IPOPT; OSQP ×40; DAQP ×10).
    tol : float, default=1e-6
        Solver tolerance: IPOPT's ``tol``; OSQP's ``eps_abs`` = ``eps_rel`` = 100 × ``tol``
        (its residuals are of the scaled QP, see :mod:`~sindyc_ev.control.qp`). DAQP, an
        active-set method, solves its QP exactly and keeps its own tolerances.
    qp_solver : {"osqp", "daqp", "auto"}, default="osqp"
        QP back end of the LTV-QP controllers (``ltv``, ``ltv-robust``): OSQP on the sparse QP,
        DAQP on the QP condensed onto the inputs at every step, or ``auto``: DAQP up to 50
        stages (``LTV_AUTO_DAQP_MAX_HORIZON``), OSQP beyond (the faster one at that horizon,
        ``benchmarks/bench_qp.py``). The LTI controllers
        name their solver (``qp``, ``qp-osqp``, ``qp-daqp``) and ignore it.
    jit : bool, default=False
        Compile the per-step CasADi functions to machine code with the system's C compiler, the
        same numbers (``qp-daqp``'s to rounding: its compiled calls also form its products with Γ):
        every QP controller's step vectors (q, l, u; for ``qp-daqp`` fused with its condensing),
        LTV-QP's linearisation (and, on DAQP's dense path, the condensing fused with it); the NMPC's
        NLP functions. Each is generated once and kept on disk by a hash of its
        code (:mod:`sindyc_ev.codegen`), so a second run compiles nothing. Off by default: it needs
        a compiler at run time.
    solver : {"auto", "ipopt", "fatrop"}, default="auto"
        NLP solver of the NMPC. FATROP and IPOPT solve the same stage-wise NLP and reach the
        same optimum where both converge (tested); FATROP takes a third to a half of IPOPT's
        time but stops at tiny steps on some degenerate stand-still problems from a poor first
        guess. ``auto`` solves every step with FATROP and a step FATROP fails once more with
        IPOPT (``info["solver"]`` says which, ``NMPC.ipopt_fallback_steps`` counts them); a cost
        FATROP cannot take (coupling two stages) gets IPOPT for every step. ``ipopt`` is the
        reference (docs/control.md). The QP controllers ignore it.
    """

    horizon_steps: int = 20
    dt_s: float = 1.0
    max_iter: int = 100
    tol: float = 1e-6
    qp_solver: str = "osqp"
    jit: bool = False
    solver: str = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.jit, bool):
            raise ParameterError(f"jit must be a bool, got {self.jit!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ParameterError(f"qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}")
        if self.solver not in NMPC_SOLVERS:
            raise ParameterError(f"solver must be one of {', '.join(NMPC_SOLVERS)}, got {self.solver!r}")
        if isinstance(self.horizon_steps, bool) or not isinstance(self.horizon_steps, int) or self.horizon_steps < 2:
            raise ParameterError(f"horizon_steps must be an integer >= 2, got {self.horizon_steps!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ParameterError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        for name in ("dt_s", "tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be > 0, got {v!r}")

    def to_dict(self) -> dict:
        """Plain dictionary (JSON-serialisable)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
