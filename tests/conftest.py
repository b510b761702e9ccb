"""Shared fixtures: notebook execution and the one quick study of the session.

Helpers imported by several modules live in ``tests/_helpers.py``.
"""

from __future__ import annotations

import pytest

from tests._helpers import _execute


@pytest.fixture
def execute_notebook():
    """``execute_notebook(name, workdir, parameters=None, timeout=60)`` → executed notebook."""
    return _execute
