"""Helpers shared by several test modules (``from tests._helpers import ...``): notebook execution,
the EV tests' cycle-following plan and linear model, and the stand-ins of the toolkit's unit tests."""

from __future__ import annotations

import math
import time
from pathlib import Path

import nbformat
import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.identification.baselines import LinearModel as _Affine
from sindyc_ev.simulation import Trajectory

# -- notebooks ------------------------------------------------------------------------------------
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
    nbclient.NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(workdir)}}
    ).execute()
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


# -- EV controllers: a plan that follows the cycle, the true model's linearisation ------------------
def cycle_plan(model, cycle, soc_pct=90.0):
    """A plan that follows the cycle exactly (inputs unused by the controllers but the first guess)."""
    n = cycle.time_s.size
    x = np.zeros((n, model.n_states))
    x[:, 0], x[:, 1], x[:, 2] = cycle.distance_m, cycle.speed_mps, soc_pct
    if model.has_temperature:
        x[:, 3] = 25.0
    return Trajectory(model.name, model.state_names, model.input_names, cycle.time_s, x, np.zeros((n, model.n_inputs)))


def LinearModel(true_model, x_op, u_op):
    """The true model's Jacobian linearisation at (x_op, u_op): an LTI model of the protocol."""
    return _Affine(true_model, *true_model.linearize(x_op, u_op), name="linear")


# -- stand-ins of the toolkit's unit tests (the parts of identification, closed loop and QP) ---------
def _traj(t, x, u, states=("a", "b"), inputs=("u",), name="data"):
    return Trajectory(
        name,
        tuple(states),
        tuple(inputs),
        np.asarray(t, float),
        np.asarray(x, float).reshape(len(t), -1),
        np.asarray(u, float).reshape(len(t), -1),
    )


def _decay(x0=0.0, **kw):
    """dx/dt = -x + u (exact ZOH step: x' = e^{-T} x + (1 - e^{-T}) u)."""
    return System("decay", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]], x0=[x0], **kw)


def _exact_decay(x0, inputs, dt):
    e = math.exp(-dt)
    xs = [x0]
    for u in inputs:
        xs.append(e * xs[-1] + (1.0 - e) * u)
    return np.array(xs)


def _no_ev():
    return {"fail": False, "timeout": False, "missing": False, "nan": [], "frozen": {}}


class FakeController(Controller):
    """Returns ``policy(k, x)`` at step k = round(t / dt); predicted inputs u, u + 0.1, u + 0.2."""

    name = "fake"

    def __init__(self, model, policy, dt=1.0, fail_steps=(), raise_steps=(), sleep_s=0.0):
        super().__init__(model, None)
        self.policy, self.dt = policy, dt
        self.fail_steps, self.raise_steps, self.sleep_s = set(fail_steps), set(raise_steps), sleep_s
        self.calls = []

    def _build(self):
        self.built = True

    def _solve(self, x, t_s):
        k = round(t_s / self.dt)
        self.calls.append((k, x.copy()))
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if k in self.raise_steps:
            raise RuntimeError(f"solver crashed at step {k}")
        u = np.atleast_1d(np.asarray(self.policy(k, x), dtype=float))
        preds = np.array([u + 0.1 * i for i in range(3)])
        ok = k not in self.fail_steps
        return u, StepRecord(t_s, ok, "ok" if ok else "Maximum_Iterations_Exceeded", 2, 1e-4, np.tile(x, (4, 1)), preds)
