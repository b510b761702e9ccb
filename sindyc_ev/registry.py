"""Registries: each kind of variant (system, library, controller, signal) is registered once.

A :class:`Registry` maps a name to an entry (a frozen dataclass with the
factory, a one-line description and what else that kind needs: a controller's
default prediction model, a signal's applicability). Configuration
validation, argparse ``choices``, campaigns, benchmarks and the docs read the
registries; adding a variant is one file and one ``register`` call.

Examples
--------
>>> from sindyc_ev.registry import Registry
>>> reg = Registry("colour")
>>> entry = reg.add("red", description="the warm one")
>>> entry.name, entry.description
('red', 'the warm one')
>>> reg.names(), "red" in reg
(('red',), True)
>>> reg.get("blue")
Traceback (most recent call last):
...
sindyc_ev.errors.UsageError: unknown colour 'blue'; choose one of: red
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

from sindyc_ev.errors import SindycEvError, UsageError

__all__ = ["Registry", "Entry", "PLUGIN_GROUP", "load_plugins"]

#: Entry-point group of the packages that register variants into the toolkit's registries
#: (``[project.entry-points."sindyc_ev.plugins"]``: a module whose import registers them). The
#: EV application registers its systems and its tube-robust controller this way, so the toolkit
#: never imports it.
PLUGIN_GROUP = "sindyc_ev.plugins"

_plugins_state = {"loaded": False}


def load_plugins() -> None:
    """Import every module of the :data:`PLUGIN_GROUP` entry points, once per process.

    Called by every :class:`Registry` look-up, so a registered name resolves whether or not
    its package was imported. A plugin that fails to import is an error naming it.
    """
    if _plugins_state["loaded"]:
        return
    _plugins_state["loaded"] = True  # before loading: a plugin's own look-ups must not recurse
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            ep.load()
        except Exception as exc:
            raise SindycEvError(
                f"the sindyc-ev plugin {ep.name!r} ({ep.value}) failed to import: {type(exc).__name__}: {exc}"
            ) from exc


@dataclass(frozen=True)
class Entry:
    """One registered variant.

    Attributes
    ----------
    name : str
    factory : callable or None
        Builds the variant (signature depends on the registry's kind).
    description : str
    tags : frozenset of str
        Free labels used to filter (e.g. ``"vehicle"`` for the EV systems).
    info : dict
        Kind-specific fields (a controller's ``prediction``, ``linear_model``, ...).
    """

    name: str
    factory: Callable | None = None
    description: str = ""
    tags: frozenset = frozenset()
    info: dict = field(default_factory=dict)

    def __getattr__(self, key: str) -> Any:
        info = object.__getattribute__(self, "info")
        if key in info:
            return info[key]
        raise AttributeError(f"{self.name!r} entry has no {key!r}")


class Registry:
    """Name → :class:`Entry` of one kind of variant, in registration order."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def add(self, name: str, factory: Callable | None = None, *, description: str = "", tags=(), **info) -> Entry:
        """Register ``name``; a name is registered once (a second registration is an error)."""
        if not isinstance(name, str) or not name:
            raise UsageError(f"a {self.kind} needs a non-empty name, got {name!r}")
        if name in self._entries:
            raise UsageError(f"{self.kind} {name!r} is registered already")
        entry = Entry(name, factory, description, frozenset(tags), dict(info))
        self._entries[name] = entry
        return entry

    def register(self, name: str, *, description: str = "", tags=(), **info):
        """Decorator form of :meth:`add` (the decorated callable is the factory)."""

        def deco(factory):
            self.add(name, factory, description=description, tags=tags, **info)
            return factory

        return deco

    def get(self, name: str) -> Entry:
        """The entry of ``name``; an unknown name raises :class:`UsageError` listing the choices."""
        load_plugins()
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise UsageError(f"unknown {self.kind} {name!r}; choose one of: {', '.join(self._entries)}") from None

    def create(self, name: str, *args, **kwargs):
        """Call the factory of ``name``."""
        entry = self.get(name)
        if entry.factory is None:
            raise UsageError(f"{self.kind} {name!r} has no factory")
        return entry.factory(*args, **kwargs)

    def names(self, tag: str | None = None) -> tuple[str, ...]:
        """Registered names, optionally only those carrying ``tag``."""
        load_plugins()
        return tuple(n for n, e in self._entries.items() if tag is None or tag in e.tags)

    def entries(self) -> list[Entry]:
        load_plugins()
        return list(self._entries.values())

    def __contains__(self, name) -> bool:
        load_plugins()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        load_plugins()
        return iter(self._entries)

    def __len__(self) -> int:
        load_plugins()
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self._entries)})"
