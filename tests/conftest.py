"""Shared test helpers."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def _execute(name: str, workdir: Path, *, parameters: str | None = None, timeout: int = 60):
    """Execute ``notebooks/<name>`` in ``workdir`` (kernel python3), with the source of its single
    ``parameters``-tagged cell replaced by ``parameters`` if given; returns the executed notebook."""
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    if parameters is not None:
        cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
        assert len(cells) == 1, f"{name} must have exactly one cell tagged 'parameters'"
        cells[0].source = parameters
    before = set(Path(workdir).iterdir())
    nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(workdir)}}).execute()
    # notebooks find their data through the package and write into temporary folders
    left = sorted(str(p) for p in set(Path(workdir).iterdir()) - before)
    assert not left, f"{name} wrote into its working directory: {left}"
    return nb


def notebook_outputs(nb) -> list[dict]:
    """Every output of every code cell."""
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def notebook_text(nb) -> str:
    """The concatenated text outputs (stdout) of a notebook."""
    return "".join(o.get("text", "") for o in notebook_outputs(nb))


@pytest.fixture
def execute_notebook():
    """``execute_notebook(name, workdir, parameters=None, timeout=60)`` → executed notebook."""
    return _execute
