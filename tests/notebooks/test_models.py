"""Execute notebooks/01_models.ipynb with a coarser integration (nbclient, kernel python3)."""

from tests._helpers import notebook_outputs, notebook_text


def test_models_notebook_runs_and_reproduces_the_thesis(tmp_path, monkeypatch, execute_notebook):
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend shows the figures
    nb = execute_notebook("01_models.ipynb", tmp_path, parameters="SUBSTEPS = 4\nRBATT_GRID = 11")
    text = notebook_text(nb)
    # the SOC table lists every scenario with both power readings
    for name in ("thesis-3.1.4", "thesis-3.2.3", "thesis-3.2.3-cooling", "thesis-3.3.3"):
        assert f"{name}: " in text or name in text
    assert text.count("simulink reading within") == 3
    assert "R_batt on the §3.3.3 path" in text
    n_figures = sum(1 for o in notebook_outputs(nb) if "image/png" in o.get("data", {}))
    assert n_figures >= 5
