"""A module of ``sindyc_ev`` as it was at an earlier commit, for before/after benchmarks.

Shared by ``bench_planner.py``, ``bench_peers.py``, ``bench_qp.py`` and ``bench_loop_overhead.py``: the
module's source is read with ``git show COMMIT:sindyc_ev/.../MODULE.py`` and executed as
``sindyc_ev[...]._before_MODULE``, so its relative imports resolve to today's package (the
pieces the benchmarked change did not touch) and both versions run side by side in one process.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def module_at(commit: str, dotted: str, rename: dict | None = None):
    """``sindyc_ev.<dotted>`` (e.g. ``closed_loop`` or ``control.nmpc``) at ``commit``, executed as the
    module ``_before_<name>`` of the same package, so that its relative imports resolve to today's
    package (``rename``: source replacements applied first).

    Raises ``subprocess.CalledProcessError`` (or ``OSError`` without git) when the file is not there.
    """
    *pkg, module = ["sindyc_ev", *dotted.split(".")]
    path = "/".join(pkg + [module]) + ".py"
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{commit}:{path}"], check=True, capture_output=True, text=True
    ).stdout
    for old, new in (rename or {}).items():
        src = src.replace(old, new)
    package = ".".join(pkg)
    name = f"{package}._before_{module}"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = package
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:{path}", "exec"), mod.__dict__)
    return mod


def control_module_at(commit: str, module: str, rename: dict | None = None):
    """``sindyc_ev.control.<module>`` at ``commit`` (see :func:`module_at`)."""
    return module_at(commit, f"control.{module}", rename)


def package_module_at(commit: str, module: str):
    """``sindyc_ev.<module>`` (a module directly in the package, e.g. ``closed_loop``) at ``commit``
    (see :func:`module_at`)."""
    return module_at(commit, module)
