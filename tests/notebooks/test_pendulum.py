"""Execute notebooks/07_pendulum.ipynb (pendulum: three libraries, tracking with every controller)."""

import re

from tests._helpers import notebook_outputs, notebook_text


def test_pendulum_notebook_runs(tmp_path, execute_notebook):
    nb = execute_notebook(
        "07_pendulum.ipynb",
        tmp_path,
        timeout=300,
        parameters="TRAIN_RUNS = 2\nTRAIN_DURATION_S = 60.0\nDT_S = 0.05\nHOLDS = [(0.0, 0.5), (0.8, 2.5), (2.5, 3.0)]",
    )
    text = notebook_text(nb)
    # the Fourier library recovers the true omega equation in physical terms
    row = re.search(r"^fourier" + r"\s+(-?[\d.]+)" * 6, text, flags=re.M)
    assert row is not None
    one, theta, omega, torque, sin, cos = map(float, row.groups())
    assert abs(sin + 9.81) < 0.1 and abs(omega + 0.5) < 0.01 and abs(torque - 1.0) < 0.01
    assert abs(theta) < 1e-3 and abs(one) < 1e-3 and abs(cos) < 1e-3
    # the tracking table has a row for every run; NMPC on the Fourier model holds 2.5 rad
    for run in ("| nmpc | true |", "| nmpc | fourier |", "| ltv | poly3 |", "| qp | linear |", "| qp-osqp | linear |"):
        assert run in text
    fourier = re.search(r"^\| nmpc \| fourier \| [\d.]+ \| ([\d.]+) \| ([\d.]+) \| 0 \| 0 \|", text, flags=re.M)
    assert fourier is not None and float(fourier.group(2)) < 0.01
    assert len([o for o in notebook_outputs(nb) if "image/png" in o.get("data", {})]) == 3
    assert not list(tmp_path.iterdir())
