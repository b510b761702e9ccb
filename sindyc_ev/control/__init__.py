"""Optimal control: costs on named signals, receding-horizon controllers, the full-trip planner.

Layout: :mod:`.costs` (the horizon problem's cost and constraints; tracking),
:mod:`.economic` (the EV's economic cost), :mod:`.nmpc` (IPOPT), :mod:`.qp_mpc`
(CVXPY, OSQP, DAQP, LTV), :mod:`.condensed` (the QP condensed onto its inputs),
:mod:`.registry` (the controllers by name), :mod:`.horizon`
(MPC settings; the EV's plan and road windows), :mod:`.transcription` (shared by
NMPC and the planner), :mod:`.planner` (full trip, IPOPT), :mod:`.baseline` (the
cycle driven exactly), :mod:`.dp_reference` (dynamic-programming optimum).
"""

# Names resolve on first access (PEP 562): importing the registry or the settings does not
# import CasADi, scipy or CVXPY.
from sindyc_ev._lazy import lazy_namespace  # noqa: E402

_SOURCES = {
    "sindyc_ev.errors": ("PlannerError", "InfeasibleRequestError", "SolverInfeasibleError", "SolverLimitError",
                         "SolverFailedError", "ComplementarityError"),
    "sindyc_ev.control.base": ("Controller", "StepRecord"),
    "sindyc_ev.control.costs": ("CostStructure", "HorizonCost", "Reference", "StepData", "TrackingCost"),
    "sindyc_ev.ev.economic": ("EconomicCost",),
    "sindyc_ev.control.horizon": ("MPCSettings",),
    "sindyc_ev.control.nmpc": ("NMPC",),
    "sindyc_ev.ev.planner": ("Planner", "PlanResult"),
    "sindyc_ev.control.qp_mpc": ("DAQPMPC", "LTVMPC", "OSQPMPC", "QPMPC"),
    "sindyc_ev.control.registry": ("CONTROLLERS", "make_controller", "prediction_library"),
    "sindyc_ev.ev.planner_settings": ("PlannerSettings",),
    "sindyc_ev.control.transcription": ("Transcription", "build_transcription", "defect_function"),
}
__getattr__, __dir__, __all__ = lazy_namespace(__name__, _SOURCES, globals())
