"""Execute notebooks/08_real_benchmarks.ipynb (Cascaded Tanks: one-step vs simulation-error SINDyC)."""

import re

import numpy as np

from sindyc_ev.data import data_file
from tests._helpers import notebook_outputs, notebook_text


def _val_constant_rmse() -> float:
    """The RMSE of the Est mean held constant over Val's y[5:], read from the CSV here."""
    rows = [r.split(",") for r in data_file("cascaded_tanks", "dataBenchmark.csv").read_text().splitlines()[1:] if r]
    y_est = np.array([float(r[2]) for r in rows])
    y_val = np.array([float(r[3]) for r in rows])
    return float(np.sqrt(np.mean((y_val[5:] - y_est.mean()) ** 2)))


def test_real_benchmarks_notebook_runs(tmp_path, execute_notebook):
    nb = execute_notebook(
        "08_real_benchmarks.ipynb", tmp_path, timeout=400, parameters='LIBRARY = "linear"\nTHRESHOLDS = (0.0,)'
    )
    text = notebook_text(nb)
    constant = float(re.search(r"a constant \(the training mean\) scores ([\d.]+) V", text).group(1))
    assert abs(constant - _val_constant_rmse()) < 1e-3
    sim = float(re.search(r"simulation-error linear, threshold 0: test RMSE ([\d.]+) V", text).group(1))
    # a linear output-error model of the tanks: the peers' figure on this protocol is 0.590 V (issue 23)
    assert 0.5 < sim < 0.7 and sim < constant
    assert len([o for o in notebook_outputs(nb) if "image/png" in o.get("data", {})]) == 1
