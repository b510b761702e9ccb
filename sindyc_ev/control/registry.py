"""The registered receding-horizon controllers: name, class, default prediction model.

Configuration validation, argparse ``choices``, campaigns, benchmarks and the
docs read :data:`CONTROLLERS`; each entry says which prediction model the
controller uses unless told otherwise (``info["prediction"]``):

``"true"``
    the true nonlinear system itself;
``"linear"``
    the linear SINDyC surrogate (the library ``linear``);
``"nonlinear"``
    the system's own nonlinear surrogate library
    (:attr:`~sindyc_ev.system.BaseSystem.default_library`: ``physics`` for the EV
    models, ``poly2`` or what a user's system declares otherwise).

``info["linear_model"]`` says the controller needs a linear prediction model,
``info["robust"]`` that it takes tube margins computed from validation data (the EV
application's ``ltv-robust``, registered by its plugin). An entry may add
``info["requires"]``: ``requires(model, cost) -> str or None``, what the controller needs that
this model or cost lacks (None: it runs); :func:`check_applicable` turns it into a refusal that
names the reason, so a command accepts every registered name and refuses only what cannot run.

Examples
--------
>>> from sindyc_ev.control.registry import CONTROLLERS, prediction_library
>>> CONTROLLERS.names()
('nmpc', 'qp', 'qp-osqp', 'qp-daqp', 'ltv', 'ltv-robust')
>>> from sindyc_ev.ev.models import make_model
>>> prediction_library("ltv", make_model("general")), prediction_library("qp", make_model("general"))
('physics', 'linear')
"""

from __future__ import annotations

from sindyc_ev.errors import ControllerError
from sindyc_ev.registry import Registry

__all__ = [
    "CONTROLLERS",
    "make_controller",
    "prediction_library",
    "controller_names",
    "check_applicable",
    "PREDICTIONS",
]

#: Prediction-model kinds a controller entry may name.
PREDICTIONS = ("true", "linear", "nonlinear")


def _imported(module: str, cls: str):
    """A factory that imports ``module`` on first use (CasADi, scipy and OSQP load only when a
    controller is built: ``sindyc-ev --help`` and the configuration checks stay fast)."""

    def factory(model, cost, settings=None):
        import importlib

        return getattr(importlib.import_module(f"{__package__}.{module}"), cls)(model, cost, settings)

    factory.__qualname__ = factory.__name__ = cls
    factory.__doc__ = f"``{__package__}.{module}.{cls}(model, cost, settings)``."
    return factory


#: ``factory(model, cost, settings=None) -> Controller``.
CONTROLLERS = Registry("controller")
CONTROLLERS.add(
    "nmpc",
    _imported("nmpc", "NMPC"),
    description="NMPC on the stage-wise implicit-midpoint transcription, FATROP with IPOPT on the "
    "steps it fails (--solver)",
    prediction="true",
    linear_model=False,
    robust=False,
    solver="IPOPT/FATROP",
)
CONTROLLERS.add(
    "qp",
    _imported("qp.cvxpy_backend", "QPMPC"),
    description="QP-MPC on an LTI model, CVXPY (DPP) with OSQP",
    prediction="linear",
    linear_model=True,
    robust=False,
    solver="CVXPY/OSQP",
)
CONTROLLERS.add(
    "qp-osqp",
    _imported("qp.osqp_backend", "OSQPMPC"),
    description="the same QP given to OSQP directly",
    prediction="linear",
    linear_model=True,
    robust=False,
    solver="OSQP",
)
CONTROLLERS.add(
    "qp-daqp",
    _imported("qp.daqp_backend", "DAQPMPC"),
    description="the same QP condensed onto the inputs, DAQP (dual active set)",
    prediction="linear",
    linear_model=True,
    robust=False,
    solver="DAQP",
)
CONTROLLERS.add(
    "ltv",
    _imported("qp.ltv", "LTVMPC"),
    description="LTV-QP, real-time iteration on a nonlinear model, OSQP or DAQP (--qp-solver)",
    prediction="nonlinear",
    linear_model=False,
    robust=False,
    solver="OSQP|DAQP",
)


def prediction_library(name: str, system) -> str:
    """The default prediction model of controller ``name`` for ``system``: ``"true"`` or a library."""
    kind = CONTROLLERS.get(name).prediction
    if kind == "nonlinear":
        return system.default_library
    return kind


def check_applicable(name: str, model, cost, flag: str = "--controller") -> None:
    """Raise :class:`~sindyc_ev.errors.UsageError` when controller ``name`` cannot run on ``model``
    with ``cost``, naming what it needs (a linear model; its entry's ``requires``). ``model`` None:
    the controller's registered default prediction model (which it can run on)."""
    from sindyc_ev.errors import UsageError

    entry = CONTROLLERS.get(name)
    if model is not None and entry.linear_model and not getattr(model, "is_linear", False):
        raise UsageError(
            f"{flag} {name} needs a linear prediction model; "
            f"{getattr(model, 'name', type(model).__name__)!r} is not (give a linear surrogate, or use ltv)"
        )
    requires = entry.info.get("requires")
    reason = requires(model, cost) if callable(requires) else None
    if reason:
        raise UsageError(f"{flag} {name}: {reason}")


def make_controller(name: str, model, cost, settings=None):
    """Controller ``name`` on the prediction ``model`` (true system or surrogate), with ``cost``
    (a :class:`~sindyc_ev.control.costs.HorizonCost`) and ``settings`` (an
    :class:`~sindyc_ev.control.settings.MPCSettings`), in the order of the controllers' own
    constructors; call ``setup()`` on it."""
    entry = CONTROLLERS.get(name)
    if entry.linear_model and not getattr(model, "is_linear", False):
        raise ControllerError(
            f"controller {name!r} needs a linear prediction model; got the nonlinear "
            f"{getattr(model, 'name', type(model).__name__)!r} model "
            "(use --prediction linear, or the ltv controller)"
        )
    if entry.factory is None:  # Registry.add allows entries without one; every controller has one
        raise ControllerError(f"controller {name!r} has no factory")
    return entry.factory(model, cost, settings)


def controller_names(spec) -> list[str]:
    """Registered controller names from ``"nmpc,qp"`` or a list (a clear error for unknown ones)."""
    from sindyc_ev.errors import UsageError

    names = [c.strip() for c in (spec.split(",") if isinstance(spec, str) else spec) if c.strip()]
    if not names:
        raise UsageError(
            f"--controllers names no controller (got {spec!r}); give a comma-separated list of "
            f"{', '.join(CONTROLLERS.names())}"
        )
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise UsageError(f"unknown controller(s) {unknown}; choose from {', '.join(CONTROLLERS.names())}")
    if len(set(names)) != len(names):
        raise UsageError(f"controllers repeated: {names}")
    return names
