"""The registered state estimators: name → factory ``(model, measured, settings) -> Estimator``.

The closed loop, ``track --estimator`` (whose choices are these names and ``none``) and the
conformance test read :data:`ESTIMATORS`.

Examples
--------
>>> from sindyc_ev.estimation.registry import ESTIMATORS
>>> ESTIMATORS.names()
('ekf', 'ukf', 'mhe')
"""

from __future__ import annotations

from sindyc_ev.registry import Registry

__all__ = ["ESTIMATORS", "make_estimator"]


def _imported(module: str, cls: str):
    """A factory importing ``module`` on first use (CasADi loads only when an estimator is built)."""

    def factory(model, measured, settings=None):
        import importlib

        return getattr(importlib.import_module(f"sindyc_ev.estimation.{module}"), cls)(model, measured, settings)

    factory.__qualname__ = factory.__name__ = cls
    factory.__doc__ = f"``sindyc_ev.estimation.{module}.{cls}(model, measured, settings)``."
    return factory


ESTIMATORS = Registry("estimator")
ESTIMATORS.add(
    "ekf", _imported("ekf", "EKF"), description="extended Kalman filter, CasADi Jacobians of the model's step"
)
ESTIMATORS.add("ukf", _imported("ukf", "UKF"), description="unscented Kalman filter (scaled sigma points)")
ESTIMATORS.add(
    "mhe",
    _imported("mhe", "MHE"),
    description="moving-horizon estimation with an arrival cost and bounds, CasADi + IPOPT",
)


def make_estimator(name: str, model, measured, settings=None):
    """Estimator ``name`` on ``model`` measuring ``measured`` (an
    :class:`~sindyc_ev.estimation.base.EstimatorSettings`); call ``reset(x0)`` on it."""
    return ESTIMATORS.create(name, model, measured, settings)
