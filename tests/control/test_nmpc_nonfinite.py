"""A NaN or an infinity in the NMPC's derivatives ends the step at once: the next solver, or a failure.

A tank with a square-root outflow has an infinite derivative at an empty tank; FATROP, given it, was
seen iterating without end (issue 24). Run in a child process with a time limit, so a regression fails
instead of hanging the suite.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

CODE = """
import json, sys, time
import numpy as np
import sindyc_ev as sv
from sindyc_ev import smath as sm
tank = sv.System("tank", states=[("h_m", "m")], inputs=[("q_m3ps", "m^3/s")],
                 rhs=lambda x, u, p: [u[0] - 0.5 * sm.sqrt(x[0])], input_bounds={"q_m3ps": (0.0, 1.0)},
                 state_bounds={"h_m": (0.0, 2.0)}, x0=[0.0])
ref = sv.Reference(np.array([0.0, 5.0]), {"h_m": np.array([0.0, 0.0])})
ctrl = sv.make_controller("nmpc", tank, sv.TrackingCost(ref),
                          sv.MPCSettings(horizon_steps=10, dt_s=0.5, solver=sys.argv[1])).setup()
out = []
for k in range(2):
    u, rec = ctrl.step(np.array([0.0]), 0.5 * k)
    out.append({"success": rec.success, "status": rec.status, "solver": rec.info["solver"],
                "fatrop_status": rec.info.get("fatrop_status"), "u": [float(v) for v in u]})
print(json.dumps(out))
"""


def _steps(solver):
    run = subprocess.run(
        [sys.executable, "-c", CODE, solver],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_fatrop_alone_fails_the_step_without_iterating():
    steps = _steps("fatrop")
    assert all(not s["success"] and s["status"] == "NonFiniteDerivatives" for s in steps)


@pytest.mark.parametrize("solver", ["auto", "ipopt"])
def test_ipopt_gets_the_step_and_reports_its_own_failure(solver):
    steps = _steps(solver)
    for s in steps:
        assert not s["success"] and s["solver"] == "ipopt" and s["status"] == "Invalid_Number_Detected"
        assert s["fatrop_status"] == ("NonFiniteDerivatives" if solver == "auto" else None)
