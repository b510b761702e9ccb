"""Load a user's :class:`~sindyc_ev.system.System` from a Python file (``--system FILE.py:NAME``).

The file is imported as a module of its own (it may import numpy, CasADi,
``sindyc_ev`` ...); ``NAME`` is a ``System`` object defined in it, or a
function without arguments that returns one. While it is imported, its folder is
on the import path after every installed package (as a script's folder is, but
never shadowing numpy or CasADi): ``from helpers import k`` finds ``helpers.py``
beside it. Only the file named by ``--system`` runs, with the modules it imports
itself; data files (surrogates, datasets, configurations) never import anything.

Examples
--------
>>> from sindyc_ev.systems import load_system
>>> load_system("no_such_file.py:duffing")
Traceback (most recent call last):
...
sindyc_ev.errors.MissingFileError: --system no_such_file.py:duffing: no such file no_such_file.py
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import sys
from pathlib import Path

from sindyc_ev.errors import MissingFileError, SystemDefinitionError, UsageError

__all__ = ["load_system", "resolve_system"]


def _split(spec: str) -> tuple[Path, str]:
    text = str(spec)
    path, sep, name = text.rpartition(":")
    if not sep or not path or not name:
        raise UsageError(
            f"--system {text}: expected FILE.py:NAME, e.g. my_system.py:duffing "
            "(NAME is a System object defined in the file)"
        )
    return Path(path), name


@contextlib.contextmanager
def _siblings_importable(folder: Path):
    """``folder`` at the end of ``sys.path`` for the block (installed modules keep precedence).

    The sibling modules imported in the block are dropped from ``sys.modules`` afterwards (the
    system's module keeps what it bound): a ``helpers.py`` beside another system file is that
    file's own, not the first one imported under that name.
    """
    entry = str(folder)
    added = entry not in sys.path
    before = set(sys.modules)
    if added:
        sys.path.append(entry)
    try:
        yield
    finally:
        if added and entry in sys.path:
            sys.path.remove(entry)
        for name in set(sys.modules) - before:
            if name.split(".")[0] in before:  # a submodule of a package imported already (sindyc_ev.…)
                continue
            origin = getattr(sys.modules.get(name), "__file__", None) or ""
            if origin and Path(origin).resolve().is_relative_to(folder):
                del sys.modules[name]


def load_system(spec: str):
    """The ``System`` named ``NAME`` in ``FILE.py`` for ``spec = "FILE.py:NAME"``.

    Raises
    ------
    MissingFileError
        No such file.
    SystemDefinitionError
        The file cannot be imported, has no ``NAME``, or ``NAME`` is not a System.
    """
    from sindyc_ev.system import BaseSystem

    path, name = _split(spec)
    if not path.is_file():
        raise MissingFileError(f"--system {spec}: no such file {path}")
    if path.suffix != ".py":
        raise UsageError(f"--system {spec}: {path} is not a Python file (.py)")
    resolved = path.resolve()
    mod_name = "sindyc_ev_user_" + hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    module = sys.modules.get(mod_name)
    if module is None:
        loader_spec = importlib.util.spec_from_file_location(mod_name, resolved)
        if loader_spec is None or loader_spec.loader is None:  # (never for a .py file)
            raise SystemDefinitionError(f"--system {spec}: Python cannot import {path}")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[mod_name] = module
        try:
            with _siblings_importable(resolved.parent):
                loader_spec.loader.exec_module(module)
        except SystemDefinitionError as exc:
            del sys.modules[mod_name]
            raise SystemDefinitionError(f"--system {spec}: {exc}") from exc
        except Exception as exc:
            del sys.modules[mod_name]
            raise SystemDefinitionError(
                f"--system {spec}: importing {path} failed: {type(exc).__name__}: {exc}"
            ) from exc
    if not hasattr(module, name):
        found = [k for k, v in vars(module).items() if isinstance(v, BaseSystem)]
        raise SystemDefinitionError(
            f"--system {spec}: {path} defines no {name!r}; systems in it: {', '.join(found) or 'none'}"
        )
    obj = getattr(module, name)
    if callable(obj) and not isinstance(obj, BaseSystem):
        try:
            obj = obj()
        except SystemDefinitionError as exc:
            raise SystemDefinitionError(f"--system {spec}: {exc}") from exc
        except Exception as exc:  # the user's code: its problem is the file's, named with it
            raise SystemDefinitionError(
                f"--system {spec}: calling {name}() in {path} failed: {type(exc).__name__}: {str(exc)[:200]}"
            ) from exc
    if not isinstance(obj, BaseSystem):
        raise SystemDefinitionError(f"--system {spec}: {name} is a {type(obj).__name__}, not a sindyc_ev.System")
    obj._source = f"file:{resolved}:{name}"
    return obj


def resolve_system(
    model: str | None = None, system: str | None = None, params=None, *, default: str | None = "general"
):
    """The system of a command: ``--model NAME`` (registered) or ``--system FILE.py:NAME``."""
    if model is not None and system is not None:
        raise UsageError("give either --model or --system, not both")
    if system is not None:
        obj = load_system(system)
        return obj if params is None else obj.replace_params(params)
    from sindyc_ev.systems import make_system

    name = model if model is not None else default
    if name is None:
        raise UsageError("give --model NAME or --system FILE.py:NAME")
    return make_system(name, params)
