"""Source trees of ``sindyc_ev`` for the benchmarks that run commands in fresh processes.

Shared by ``bench_run.py``, ``bench_before_after.py``, ``bench_user_path.py``, ``bench_startup.py`` and
``bench_real_cli.py``: an earlier commit's tree beside this checkout, and each tree's bytecode written before
timing, as a pip install writes it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def extract(rev: str, dest: Path) -> Path:
    """The tree of ``rev`` (``sindyc_ev/`` and ``datasets/``) under ``dest``, its bytecode written."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "sindyc_ev", "datasets"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    compile_tree(dest)
    return dest


def compile_tree(tree: Path) -> Path:
    """Write ``tree``'s package bytecode (``compileall``), as a pip install does: otherwise a shell with
    ``PYTHONDONTWRITEBYTECODE`` (this machine's) has every command compile the package's sources again, which a
    user's installed package never does (the difference is in docs/identification.md)."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "sindyc_ev")], check=True, capture_output=True)
    return tree
