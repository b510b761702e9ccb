"""The EV application's registrations into the toolkit's registries.

Loaded through the ``sindyc_ev.plugins`` entry point (:func:`sindyc_ev.registry.load_plugins`)
the first time a registry is read; it imports only the registries, each factory imports its
model or controller when called.
"""

from __future__ import annotations

from sindyc_ev.control.registry import CONTROLLERS
from sindyc_ev.signals import SIGNALS
from sindyc_ev.systems import SYSTEMS

__all__: list[str] = []


def _ev(cls_name: str):
    def factory(params=None):
        from sindyc_ev.ev import models

        return getattr(models, cls_name)(params)

    factory.__qualname__ = factory.__name__ = cls_name
    return factory


def _robust_requires(model, cost) -> str | None:
    """``ltv-robust`` tightens the EV economic cost's band, SOC and temperature limits by its tube
    margins, and a tracking cost's state limits by the toolkit's generic tube
    (:func:`sindyc_ev.control.tube.tube_requires`: it needs a one-step error bound)."""
    from sindyc_ev.control.tube import tube_requires
    from sindyc_ev.ev.economic import EconomicCost

    if isinstance(cost, EconomicCost):
        return None
    return tube_requires(model, cost)


def _ltv_robust(model, cost, settings=None):
    from sindyc_ev.ev.robust import TubeLTVMPC

    return TubeLTVMPC(model, cost, settings)


SYSTEMS.add(
    "general",
    _ev("GeneralModel"),
    tags=("vehicle",),
    description="EV longitudinal dynamics and battery SOC (thesis eq. 5)",
)
SYSTEMS.add(
    "thermal",
    _ev("ThermalModel"),
    tags=("vehicle",),
    description="+ battery temperature and forced cooling (eqs. 6-12)",
)
SYSTEMS.add(
    "thermal-rbatt",
    _ev("ThermalRbattModel"),
    tags=("vehicle",),
    description="+ R_batt(SOC, T) of Table 2 and C_batt(T) of eq. (14)",
)
CONTROLLERS.add(
    "ltv-robust",
    _ltv_robust,
    tags=("robust",),
    description="LTV-QP with tube margins from identified one-step error bounds",
    prediction="nonlinear",
    linear_model=False,
    robust=True,
    solver="OSQP|DAQP",
    requires=_robust_requires,
)
# the EV excitation design's own kinds (sindyc_ev.ev.excitation); they drive a speed reference
SIGNALS.add("driving", tags=("vehicle",), description="speed-following driver on random targets, dithered")
SIGNALS.add("cycle", tags=("vehicle", "reference"), description="the driver along a drive cycle (test data)")
