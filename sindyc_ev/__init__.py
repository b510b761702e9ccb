"""sindyc-ev: SINDyC system identification and model predictive control.

Any controlled system written once as a :class:`System` (numpy and CasADi from one
right-hand side); SINDyC surrogates identified with pysindy and validated by rollout;
NMPC, QP-MPC and LTV-QP in closed loop on the true system. The electric vehicle of the
thesis is the flagship application, in :mod:`sindyc_ev.ev`.

The names below are the supported surface (``__all__``); they resolve on first use, so
``import sindyc_ev`` loads neither pysindy nor CasADi. Everything else is reachable from its
module (:mod:`sindyc_ev.identification`, :mod:`sindyc_ev.control`, ...).

Examples
--------
>>> import sindyc_ev
>>> "SINDyCEstimator" in sindyc_ev.__all__ and "System" in sindyc_ev.__all__
True
"""

__version__ = "0.1.0"

from sindyc_ev import smath  # noqa: E402  (numpy/CasADi elementary functions; numpy only)
from sindyc_ev._lazy import lazy_namespace  # noqa: E402
from sindyc_ev.errors import SindycEvError  # noqa: E402
from sindyc_ev.system import Layout, System  # noqa: E402

_SOURCES = {
    "sindyc_ev.simulation": ("simulate", "Trajectory"),
    "sindyc_ev.systems": ("make_system",),
    "sindyc_ev.signals": ("excite", "prbs", "am_prbs", "multisine", "chirp_signal", "random_steps"),
    "sindyc_ev.identification.estimator": ("SINDyCEstimator",),
    "sindyc_ev.identification.surrogate": ("Surrogate",),
    "sindyc_ev.identification.export": ("load_surrogate", "save_surrogate"),
    "sindyc_ev.control.costs": ("TrackingCost", "Reference"),
    "sindyc_ev.control.settings": ("MPCSettings",),
    "sindyc_ev.control.registry": ("make_controller",),
    "sindyc_ev.closed_loop": ("simulate_closed_loop", "run_tracking", "ClosedLoopResult", "MeasurementSpec"),
    "sindyc_ev.estimation.registry": ("make_estimator",),
    "sindyc_ev.estimation.base": ("EstimatorSettings",),
}
__getattr__, __dir__, _lazy_all = lazy_namespace(__name__, _SOURCES, globals())

__all__ = ["System", "Layout", "smath", "SindycEvError", *_lazy_all, "__version__"]
