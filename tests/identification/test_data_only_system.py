"""`System(..., rhs=None)`: a data-only system, and logs whose missing states are latent (issue 23, item 1)."""

import json

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.cli import main
from sindyc_ev.errors import DataError, SystemDefinitionError
from sindyc_ev.identification.logs import read_log
from tests.identification._lag import identify_argv
from tests.identification._lag import lag_log as _lag_log

lag = System(
    "lag_data",
    states=[("x_v", "V")],
    inputs=[("u_v", "V")],
    rhs=None,
    state_bounds={"x_v": (-5.0, 5.0)},
    input_bounds={"u_v": (-2.0, 2.0)},
)
two = System("two_data", states=[("h1_v", "V"), ("x_v", "V")], inputs=[("u_v", "V")], rhs=None)
SPEC = f"{__file__}:lag"


def test_a_data_only_system_keeps_its_names_and_refuses_evaluation():
    assert lag.has_model is False and lag.state_names == ("x_v",) and lag.units["x_v"] == "V"
    assert lag.input_bounds["u_v"] == (-2.0, 2.0)
    with pytest.raises(SystemDefinitionError, match="data-only system"):
        lag.rhs(np.zeros(1), np.zeros(1))
    with pytest.raises(SystemDefinitionError, match="data-only"):
        lag.casadi_rhs  # noqa: B018 - the property raises
    with pytest.raises(SystemDefinitionError, match="rhs must be a function"):
        System("bad", states=[("x", "m")], inputs=[("u", "N")], rhs=3.0)


def test_identify_on_a_data_only_system_runs_nothing_that_needs_a_model(tmp_path):
    train, test = _lag_log(tmp_path / "train.csv", 400, 1), _lag_log(tmp_path / "test.csv", 200, 2)
    out = tmp_path / "id"
    assert main(identify_argv(SPEC, train, test, out)) == 0
    rep = json.loads((out / "validation.json").read_text())
    assert "data-only system" in rep["baselines"]["jacobian"]["skipped"] and "jacobian" not in rep["metrics"]


def test_a_state_without_a_column_is_latent_only_when_allowed(tmp_path):
    path = _lag_log(tmp_path / "log.csv", 50, 3)
    with pytest.raises(DataError, match="no column for h1_v"):
        read_log(path, two)
    [tr] = read_log(path, two, latent=True)
    assert tr.metadata["latent"] == ["h1_v"] and np.isnan(tr["h1_v"]).all() and np.isfinite(tr["x_v"]).all()
