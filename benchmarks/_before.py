"""A module of ``sindyc_ev.control`` as it was at an earlier commit, for before/after benchmarks.

Shared by ``bench_planner.py``, ``bench_peers.py`` and ``bench_qp.py``: the module's source is read
with ``git show COMMIT:sindyc_ev/control/MODULE.py`` and executed as
``sindyc_ev.control._before_MODULE``, so its relative imports resolve to today's package (the
pieces the benchmarked change did not touch) and both versions run side by side in one process.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def control_module_at(commit: str, module: str, rename: dict | None = None):
    """``sindyc_ev.control.<module>`` at ``commit`` (``rename``: source replacements applied first).

    Raises ``subprocess.CalledProcessError`` (or ``OSError`` without git) when the file is not there.
    """
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:sindyc_ev/control/{module}.py"],
                         check=True, capture_output=True, text=True).stdout
    for old, new in (rename or {}).items():
        src = src.replace(old, new)
    name = f"sindyc_ev.control._before_{module}"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "sindyc_ev.control"
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:sindyc_ev/control/{module}.py", "exec"), mod.__dict__)
    return mod


def package_module_at(commit: str, module: str):
    """``sindyc_ev.<module>`` (a module directly in the package, e.g. ``closed_loop``) at ``commit``,
    executed as ``sindyc_ev._before_<module>``; its relative imports resolve to today's package."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:sindyc_ev/{module}.py"],
                         check=True, capture_output=True, text=True).stdout
    name = f"sindyc_ev._before_{module}"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "sindyc_ev"
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:sindyc_ev/{module}.py", "exec"), mod.__dict__)
    return mod
