"""Registered systems, and users' own systems from a Python file.

:data:`SYSTEMS` holds every system sindyc-ev ships: the thesis's three EV
models (tag ``"vehicle"``: they can be planned and driven along drive cycles)
and the worked examples beyond the EV (Lotka–Volterra with control after Kaiser,
Kutz & Brunton 2018; a forced damped pendulum). A user's own system is a
:class:`~sindyc_ev.system.System` object in a Python file, named on the command
line as ``--system FILE.py:NAME`` (:func:`load_system`).

Examples
--------
>>> from sindyc_ev.systems import SYSTEMS, make_system
>>> SYSTEMS.names("vehicle")
('general', 'thermal', 'thermal-rbatt')
>>> make_system("lotka-volterra").state_names
('prey', 'predator')
"""

from __future__ import annotations

from sindyc_ev.registry import Registry
from sindyc_ev.systems.loader import load_system, resolve_system

__all__ = ["SYSTEMS", "make_system", "load_system", "resolve_system", "system_source", "rebuild_system", "file_source"]

#: Every registered system: ``factory(params=None) -> System``. The EV application's models
#: (tag ``"vehicle"``) are registered by its plugin (:data:`sindyc_ev.registry.PLUGIN_GROUP`).
SYSTEMS = Registry("system")


def _lotka_volterra(params=None):
    from sindyc_ev.systems.lotka_volterra import lotka_volterra

    return lotka_volterra(params)


def _pendulum(params=None):
    from sindyc_ev.systems.pendulum import pendulum

    return pendulum(params)


SYSTEMS.add(
    "lotka-volterra",
    _lotka_volterra,
    tags=("example",),
    description="predator-prey with control on the predator (Kaiser, Kutz & Brunton 2018)",
)
SYSTEMS.add("pendulum", _pendulum, tags=("example",), description="forced damped pendulum, torque input")


def make_system(name: str, params=None):
    """Build a registered system by name (``"thermal_rbatt"`` is read as ``"thermal-rbatt"``).

    Parameters
    ----------
    name : str
        A name of :data:`SYSTEMS`.
    params : optional
        Parameters (``EVParams`` for the EV models, a dict for the others); default the system's own.
    """
    key = str(name).lower().replace("_", "-")
    return SYSTEMS.create(key if key in SYSTEMS else name, params)


def system_source(system) -> dict:
    """How to rebuild ``system`` later: ``{"name", "source", "params"}`` (source: ``"registry"``
    or ``"file:PATH:NAME"``, or ``None`` for a system that was neither registered nor loaded)."""
    source = getattr(system, "_source", None)
    if source is None and system.name in SYSTEMS:
        source = "registry"
    return {"name": system.name, "source": source, "params": system.params_dict()}


def rebuild_system(info: dict):
    """The registered system ``{"name", "source", "params"}`` describes, or None.

    A description read from a data file (a surrogate's, a dataset's) is only data: a system of
    the registry is built by name; a ``file:`` source is **never** imported (a data file
    downloaded from someone else would otherwise run their code). Such a system is given
    explicitly — ``--system FILE.py:NAME`` on the command line, ``Surrogate.attach_system`` or
    ``load_dataset(..., system=...)`` in Python — and checked against the description.
    """
    name, source, params = info.get("name"), info.get("source"), info.get("params")
    if source in (None, "registry") and isinstance(name, str) and name in SYSTEMS:
        return make_system(name, params or None)
    return None


def file_source(info: dict) -> str | None:
    """The ``FILE.py:NAME`` a description's ``file:`` source names (None for another source)."""
    source = info.get("source")
    return source[len("file:") :] if isinstance(source, str) and source.startswith("file:") else None
