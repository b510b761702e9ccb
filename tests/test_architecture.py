"""The package's layers: the toolkit below, the EV application on it, the CLI on top.

The import contracts live in ``pyproject.toml`` (``[tool.importlinter]``) and are checked by
import-linter (``lint-imports``). These tests run it on the package, check that it would
catch a forbidden import, and that every top-level module of the toolkit is under contract.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")

pytestmark = pytest.mark.skipif(not LINT.exists(), reason="import-linter is not installed (pip install -e .[test])")


def _lint(root: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin", "HOME": str(root)}
    return subprocess.run(
        [str(LINT), "--no-cache", str(root / "pyproject.toml")],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _contracts() -> dict:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["id"]: c for c in config["contracts"]}


def test_import_contracts_hold():
    run = _lint(ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 kept, 0 broken" in run.stdout


def test_a_forbidden_import_breaks_the_contract(tmp_path):
    """The contract is not vacuous: a toolkit module importing the EV application fails it."""
    shutil.copytree(ROOT / "sindyc_ev", tmp_path / "sindyc_ev", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    health = tmp_path / "sindyc_ev" / "health.py"
    health.write_text(health.read_text() + "\nfrom sindyc_ev.ev import roles  # noqa: E402,F401\n")
    run = _lint(tmp_path)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "sindyc_ev.health is not allowed to import sindyc_ev.ev" in run.stdout
    assert "1 kept, 1 broken" in run.stdout


def test_every_toolkit_module_is_under_contract():
    """A new top-level module or package of the toolkit must be added to the contract."""
    listed = set(_contracts()["toolkit-below-ev"]["source_modules"])
    layer_above = {"sindyc_ev.ev", "sindyc_ev.cli", "sindyc_ev.__main__", "sindyc_ev.__init__"}
    found = set()
    for path in (ROOT / "sindyc_ev").iterdir():
        if path.name.startswith(".") or path.name == "__pycache__":
            continue
        if path.suffix == ".py" or (path.is_dir() and (path / "__init__.py").exists()):
            found.add(f"sindyc_ev.{path.stem if path.suffix else path.name}")
    assert found - layer_above == listed


def test_the_ev_is_above_the_cli_contract():
    contract = _contracts()["ev-below-cli"]
    assert contract["source_modules"] == ["sindyc_ev.ev"] and contract["forbidden_modules"] == ["sindyc_ev.cli"]


def test_the_curated_api_is_toolkit_only():
    """``sindyc_ev/__init__.py`` (outside the contract's reach: it is the root) names no EV or CLI module."""
    import ast

    tree = ast.parse((ROOT / "sindyc_ev" / "__init__.py").read_text())
    names = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
    assert not [n for n in names if n.startswith(("sindyc_ev.ev", "sindyc_ev.cli"))]
