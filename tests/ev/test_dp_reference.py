"""Dynamic-programming reference vs the IPOPT planner (global optimality check)."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev.control.transcription import build_transcription
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.dp_reference import dp_energy_reference
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.planner import Planner
from sindyc_ev.ev.planner_settings import PlannerSettings

CYCLE = load_cycle("ftp75").head(120)


@pytest.fixture(scope="module")
def plan():
    return Planner(make_model("general"), CYCLE).plan()


@pytest.fixture(scope="module")
def dp61():
    return dp_energy_reference(make_model("general"), CYCLE, n_speeds=61)


def test_dp_and_ipopt_agree_within_stated_gap(plan, dp61):
    """|gap| <= 0.2 % on the objective at a 0.05 m/s grid (the DP value is a grid upper bound)."""
    assert dp61.feasible
    gap = (plan.objective_value - dp61.objective_wh) / dp61.objective_wh
    assert abs(gap) < 2e-3, gap
    # IPOPT must not be worse than the global grid optimum by more than the grid error
    assert plan.objective_value <= dp61.objective_wh * (1 + 5e-4)


def test_dp_converges_towards_ipopt_as_grid_refines(plan, dp61):
    coarse = dp_energy_reference(make_model("general"), CYCLE, n_speeds=21)
    gap_coarse = coarse.objective_wh - plan.objective_value
    gap_fine = dp61.objective_wh - plan.objective_value
    assert gap_coarse > gap_fine > -1e-3 * plan.objective_value


def test_dp_path_satisfies_the_planner_defects(dp61):
    """The DP transitions are exact solutions of the midpoint defects of the speed equation."""
    model = make_model("general")
    n = len(CYCLE) - 1
    tr = build_transcription(model, n, CYCLE.dt_s)
    states = np.column_stack([dp61.distance_m, dp61.speed_mps, np.full(n + 1, 90.0)])
    d = tr.defect_values(states, dp61.inputs)
    assert np.max(np.abs(d[:, 0])) < 1e-9
    assert np.max(np.abs(d[:, 1])) < 1e-9
    lo, hi = CYCLE.final_distance_bounds()
    assert lo <= dp61.distance_m[-1] <= hi
    lower, upper = CYCLE.band()
    assert np.all(dp61.speed_mps >= lower - 1e-12) and np.all(dp61.speed_mps <= upper + 1e-12)
    assert np.all(dp61.inputs >= 0) and np.all(dp61.inputs <= PlannerSettings().max_force_n)


def test_dp_rejects_models_it_cannot_solve():
    with pytest.raises(ValueError, match="general model"):
        dp_energy_reference(make_model("thermal"), CYCLE)
    with pytest.raises(ValueError, match="n_speeds"):
        dp_energy_reference(make_model("general"), CYCLE, n_speeds=1)
