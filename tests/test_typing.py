"""The ``py.typed`` promise: mypy passes on the toolkit layer (``[tool.mypy]`` in pyproject.toml)."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed (the test extra)")
def test_mypy_passes_on_the_toolkit():
    # the files, the exclusions and the options are pyproject.toml's; run from the repository root
    # so that mypy finds them (and checks the source tree, not an installed copy)
    res = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"mypy found type errors:\n{res.stdout}{res.stderr}"
