"""QP-MPC: the horizon problem on a linear(ised) model, as one convex QP per step.

Four controllers share one formulation (:mod:`.assembly`: decision vector, costs and
constraints in scaled units, from the cost's :class:`~sindyc_ev.control.costs.CostStructure`),
each on a back end (:mod:`.backend`: the protocol and the shared status values):

``QPMPC`` (``qp``, :mod:`.cvxpy_backend`)
    LTI model (a SINDyC linear surrogate, ZOH-discretised; a discrete linear model as it is)
    written in CVXPY with ``Parameter``s for everything that changes per step, so the problem
    is DPP: it is canonicalised once and OSQP is warm-started by CVXPY.
``OSQPMPC`` (``qp-osqp``, :mod:`.osqp_backend`)
    The same QP given to OSQP directly: ``setup`` once, ``update(q, l, u)`` per step.
``DAQPMPC`` (``qp-daqp``, :mod:`.daqp_backend`)
    The same QP condensed onto the inputs (:mod:`~sindyc_ev.control.condensed`, once for the
    LTI model) and solved exactly by DAQP's dual active-set method, hot-started from the
    previous working set.
``LTVMPC`` (``ltv``, :mod:`.ltv`)
    A real-time-iteration scheme on a nonlinear model: at each step the model's RK4 step is
    linearised along the shifted previous prediction, giving stage-wise A_k, B_k, c_k; one QP
    is solved, by OSQP (the matrix keeps its sparsity, only its values are updated) or DAQP
    (``MPCSettings.qp_solver``; ``"auto"`` takes DAQP up to ``LTV_AUTO_DAQP_MAX_HORIZON``
    stages and OSQP beyond).

The LTI prediction (ZOH discretisation, reachable boxes) is in :mod:`.lti`.
"""

from sindyc_ev._lazy import lazy_namespace

_SOURCES = {
    "sindyc_ev.control.qp.assembly": (
        "QPLayout",
        "SparseQP",
        "SparseQPController",
        "discrete_affine",
        "zoh_discretise",
    ),
    "sindyc_ev.control.qp.backend": ("QPBackend", "QPResult", "QP_STATUSES"),
    "sindyc_ev.control.qp.cvxpy_backend": ("QPMPC",),
    "sindyc_ev.control.qp.daqp_backend": ("DAQPBackend", "DAQPMPC"),
    "sindyc_ev.control.qp.ltv": ("LTVMPC",),
    "sindyc_ev.control.qp.osqp_backend": ("OSQPBackend", "OSQPMPC"),
}
__getattr__, __dir__, __all__ = lazy_namespace(__name__, _SOURCES, globals())
