"""Execute notebooks/06_real_vehicles.ipynb on its quick path (nbclient, kernel python3): the EPA fleet,
the powertrain calibration without cross-validation, and NMPC on the first 300 s of FTP-75."""

import json

from tests._helpers import notebook_outputs, notebook_text

QUICK = (
    'VEHICLE = "Tesla Model 3 Long Range AWD"\nCYCLE_NAME = "ftp75"\nHEAD_S = 300\nCONTROLLERS = ["nmpc"]\n'
    "QUICK_IDENTIFICATION = True\nPER_VEHICLE = False\nCROSS_VALIDATE = False"
)


def test_real_vehicles_notebook_runs_on_quick_path(tmp_path, execute_notebook):
    nb = execute_notebook("06_real_vehicles.ipynb", tmp_path, timeout=120, parameters=QUICK)
    text = notebook_text(nb)
    results = json.loads(text[text.rindex('{\n "n_tests"') :])  # the last cell prints RESULTS as JSON
    assert results["n_tests"] == 206 and results["n_usable"] == 205
    assert results["n_configurations"] == 97 and results["n_makes"] == 17 and results["n_kwh_per_100mi"] == 34
    # the thesis's lossless powertrain under-predicts the wall energy on both procedures
    assert all(e < 0 for e in results["thesis_median_error_pct"].values())
    cars = results["cars"]
    assert list(cars) == ["thesis car", "Tesla Model 3 Long Range AWD"]
    for car in cars.values():
        assert car["plan_status"] == "Solve_Succeeded"
        assert car["plan_wh"] < car["baseline_wh"]
        assert car["closed_loop"]["nmpc"]["fallback_steps"] == 0
    thesis, tesla = cars.values()
    assert abs(tesla["baseline_wh_per_km"] / thesis["baseline_wh_per_km"] - 1) > 0.01
    assert "vehicle's own calibration: not run on this path" in text  # the quick path skips it
    images = [o for o in notebook_outputs(nb) if "image/png" in o.get("data", {})]
    assert len(images) == 4  # fleet scatter, parity, error histogram, plans
    assert not list(tmp_path.iterdir())  # figures go to a temporary folder, not the working directory
