"""State estimation on any system or surrogate: EKF, UKF and moving-horizon estimation.

Every estimator has the interface of :class:`~sindyc_ev.estimation.base.Estimator`:
``reset(x0)``, then ``update(y, u)`` with each measurement and ``predict(u)`` over each step,
on the model's own compiled step (:mod:`sindyc_ev.estimation.model`), with an optional
disturbance model for offset-free MPC. :data:`~sindyc_ev.estimation.registry.ESTIMATORS` lists
them.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev import System
>>> from sindyc_ev.estimation import EstimatorSettings, make_estimator
>>> osc = System("osc", states=[("x_m", "m"), ("v_mps", "m/s")], inputs=[("f_n", "N")],
...              rhs=lambda x, u, p: [x[1], -x[0] + u[0]])
>>> ekf = make_estimator("ekf", osc, ["x_m"], EstimatorSettings(dt_s=0.1)).reset([0.0, 0.0])
>>> x_hat = ekf.update([0.5], [0.0])
>>> x_hat.shape, bool(0.0 < x_hat[0] <= 0.5)
((2,), True)
"""

from sindyc_ev.estimation.base import Estimator, EstimatorSettings
from sindyc_ev.estimation.model import (
    DISTURBANCE_MODELS,
    EstimationModel,
    resolve_measured,
)
from sindyc_ev.estimation.registry import ESTIMATORS, make_estimator

__all__ = [
    "DISTURBANCE_MODELS",
    "ESTIMATORS",
    "EstimationModel",
    "Estimator",
    "EstimatorSettings",
    "make_estimator",
    "resolve_measured",
]
