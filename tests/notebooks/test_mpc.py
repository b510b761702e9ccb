"""Execute notebooks/04_mpc_comparison.ipynb on a short head of FTP-75 (nbclient, kernel python3)."""

from tests._helpers import notebook_outputs, notebook_text


def test_mpc_notebook_runs_on_short_cycle(tmp_path, execute_notebook):
    nb = execute_notebook(
        "04_mpc_comparison.ipynb",
        tmp_path,
        timeout=120,
        parameters='CYCLE_NAME = "ftp75"\nHEAD_S = 130\nROAD_SEED = 1\nQUICK_IDENTIFICATION = True',
    )
    outputs = notebook_text(nb)
    for name in ("| nmpc | true |", "| qp | linear |", "| qp-osqp | linear |", "| ltv | physics |"):
        assert name in outputs
    images = [o for o in notebook_outputs(nb) if "image/png" in o.get("data", {})]
    assert len(images) >= 2  # both closed-loop figures, displayed inline
    assert not list(tmp_path.iterdir())  # figures go to a temporary folder, not the working directory
