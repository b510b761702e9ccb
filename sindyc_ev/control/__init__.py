"""Optimal control: costs on named signals, receding-horizon controllers, the full-trip planner.

Layout: :mod:`.base` (the controller interface), :mod:`.settings` (horizon, step,
solver), :mod:`.costs` (the horizon problem's cost and constraints; tracking),
:mod:`.nmpc` (FATROP / IPOPT), :mod:`.qp` (the shared QP and its back ends: CVXPY,
OSQP, DAQP; LTV), :mod:`.condensed` (the QP condensed onto its inputs),
:mod:`.registry` (the controllers by name), :mod:`.transcription` (shared by NMPC
and the EV's planner). The EV's economic cost, planner and windows are in
:mod:`sindyc_ev.ev`.
"""

# Names resolve on first access (PEP 562): importing the registry or the settings does not
# import CasADi, scipy or CVXPY.
from sindyc_ev._lazy import lazy_namespace  # noqa: E402

_SOURCES = {
    "sindyc_ev.errors": (
        "PlannerError",
        "InfeasibleRequestError",
        "SolverInfeasibleError",
        "SolverLimitError",
        "SolverFailedError",
        "ComplementarityError",
    ),
    "sindyc_ev.control.base": ("Controller", "StepRecord"),
    "sindyc_ev.control.costs": ("CostStructure", "HorizonCost", "Reference", "StepData", "TrackingCost"),
    "sindyc_ev.control.settings": ("MPCSettings",),
    "sindyc_ev.control.nmpc": ("NMPC",),
    "sindyc_ev.control.qp.cvxpy_backend": ("QPMPC",),
    "sindyc_ev.control.qp.osqp_backend": ("OSQPMPC",),
    "sindyc_ev.control.qp.daqp_backend": ("DAQPMPC",),
    "sindyc_ev.control.qp.ltv": ("LTVMPC",),
    "sindyc_ev.control.registry": ("CONTROLLERS", "make_controller", "prediction_library"),
    "sindyc_ev.control.transcription": ("Transcription", "build_transcription", "defect_function"),
}
__getattr__, __dir__, __all__ = lazy_namespace(__name__, _SOURCES, globals())
