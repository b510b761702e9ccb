"""Execute notebooks/05_lotka_volterra.ipynb with fewer data lengths and a short MPC run."""

import re

from tests._helpers import notebook_outputs, notebook_text


def test_lotka_volterra_notebook_runs(tmp_path, execute_notebook):
    nb = execute_notebook(
        "05_lotka_volterra.ipynb",
        tmp_path,
        timeout=300,
        parameters="LENGTHS = [30, 300]\nMPC_TRAIN_SAMPLES = 1001\nMPC_DURATION_S = 10.0",
    )
    text = notebook_text(nb)
    # the comparison table: one row per model, the true model first
    for model in ("true", "sindyc", "dmdc", "mlp"):
        assert re.search(rf"^\| {model} \|", text, flags=re.M), f"no table row for {model}"
    # SINDYc recovers the dynamics from 30 samples: its prediction error is printed below 1 %
    row = re.search(r"^\s*30\s+[\d.]+\s+([\d.]+)%", text, flags=re.M)
    assert row is not None and float(row.group(1)) < 1.0
    images = [o for o in notebook_outputs(nb) if "image/png" in o.get("data", {})]
    assert len(images) >= 2
    assert not list(tmp_path.iterdir())
