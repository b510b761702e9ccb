"""The code style gates of the test command: ruff's lint rules and its formatter ([tool.ruff] in pyproject.toml)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUFF = Path(sys.executable).with_name("ruff")
TARGETS = ["sindyc_ev", "tests", "benchmarks", "docs/conf.py", "datasets"]

pytestmark = pytest.mark.skipif(not RUFF.exists(), reason="ruff is not installed (pip install -e .[test])")


def _ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(RUFF), *args, *TARGETS], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_ruff_lint_passes():
    run = _ruff("check", "--no-cache")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]


def test_ruff_format_has_nothing_to_change():
    run = _ruff("format", "--check", "--no-cache")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
