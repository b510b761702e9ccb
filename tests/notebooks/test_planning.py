"""Execute notebooks/03_planning.ipynb on a short head of FTP-75 (nbclient, kernel python3)."""

from tests._helpers import notebook_text


def test_planning_notebook_runs_on_short_cycle(tmp_path, execute_notebook):
    nb = execute_notebook(
        "03_planning.ipynb", tmp_path, parameters='CYCLE_NAME = "ftp75"\nHEAD_S = 120\nDP_SPEEDS = 31'
    )
    outputs = notebook_text(nb)
    assert "Solve_Succeeded" in outputs
    assert "gap" in outputs
