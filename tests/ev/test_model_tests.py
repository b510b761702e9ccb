"""The thesis's model tests (§3.1.4, §3.2.3, §3.3.3), reproduced."""

import numpy as np
import pytest

from sindyc_ev.ev.model_tests import SCENARIOS, run_scenario
from sindyc_ev.ev.models import make_model


@pytest.fixture(scope="module")
def runs():
    return {
        (name, reading): run_scenario(name, power_reading=reading)[0]
        for name in SCENARIOS
        for reading in ("eq5", "simulink")
    }


@pytest.mark.parametrize("name", ["thesis-3.1.4", "thesis-3.2.3", "thesis-3.2.3-cooling"])
def test_simulink_reading_reproduces_the_thesis(runs, name):
    """The Simulink blocks (power scaled by m/m_e) give the SOC the thesis reports, within 0.1 pp."""
    soc = runs[(name, "simulink")].final()["soc_pct"]
    assert soc == pytest.approx(SCENARIOS[name].reported_soc_pct, abs=0.1)


def test_eq5_reading_draws_m_e_over_m_more_charge(runs):
    """Eq. (5) as written computes the power at the wheel, F·v: the SOC drop is m_e/m times the
    Simulink drop (up to the small curvature of eq. (3)), 1.4 pp below the thesis's figure."""
    drop_eq5 = 90.0 - runs[("thesis-3.1.4", "eq5")].final()["soc_pct"]
    drop_sim = 90.0 - runs[("thesis-3.1.4", "simulink")].final()["soc_pct"]
    assert drop_eq5 / drop_sim == pytest.approx(1.08, rel=5e-3)
    assert runs[("thesis-3.1.4", "eq5")].final()["soc_pct"] < 72.5755 - 1.0


def test_eq5_soc_drop_matches_the_mechanical_work(runs):
    """Independent check of eq. (5): the charge drawn equals ∫ I dt with I from the quadratic
    P = V_oc I − R I² evaluated on the simulated speed, P = F_acc·v − η·F_brake·v."""
    traj = runs[("thesis-3.1.4", "eq5")]
    v, fa, fb = traj["v_mps"], traj["f_acc_n"], traj["f_brake_n"]
    sig = np.tanh(v / 0.5)
    power = (fa - 0.75 * sig * fb) * v
    current = (400 - np.sqrt(400**2 - 4 * 0.044 * power)) / (2 * 0.044)
    charge = np.trapezoid(current, traj.time_s)  # A·s
    drop_pct = 100 * charge / 738000
    assert 90.0 - traj.final()["soc_pct"] == pytest.approx(drop_pct, rel=2e-3)


def test_vehicle_accelerates_to_steady_speed_then_stops(runs):
    traj = runs[("thesis-3.1.4", "eq5")]
    v = traj["v_mps"]
    v_ss = v[traj.time_s == 999][0]
    assert v[traj.time_s == 900][0] == pytest.approx(v_ss, rel=0.01)  # near steady state
    assert v[-1] < 1e-3 and v.min() >= 0
    # regenerative braking recharges the battery a little
    soc = traj["soc_pct"]
    assert soc[-1] > soc[traj.time_s == 1000][0]


def test_thermal_without_cooling_equals_general_soc(runs):
    for reading in ("eq5", "simulink"):
        assert runs[("thesis-3.2.3", reading)].final()["soc_pct"] == pytest.approx(
            runs[("thesis-3.1.4", reading)].final()["soc_pct"], abs=1e-9
        )


def test_cooling_costs_charge_and_lowers_temperature(runs):
    for reading in ("eq5", "simulink"):
        plain, cooled = runs[("thesis-3.2.3", reading)], runs[("thesis-3.2.3-cooling", reading)]
        # 700 s × 1000 W drawn from a 400 V, 738000 A·s battery ≈ 0.237 pp of SOC at the open-
        # circuit voltage; on top of ~60 kW of traction the marginal current is 1/sqrt(1 − 4RP/V²)
        # ≈ 1.035 times larger, so the cost is between 1.0 and 1.04 times that figure.
        extra = plain.final()["soc_pct"] - cooled.final()["soc_pct"]
        ideal = 700 * 1000 / 400 / 738000 * 100
        assert ideal < extra < 1.04 * ideal
        assert cooled.final()["temp_c"] < plain.final()["temp_c"]
        t = cooled.time_s
        rate_before = np.diff(cooled["temp_c"])[(t[:-1] > 400) & (t[:-1] < 500)].mean()
        rate_after = np.diff(cooled["temp_c"])[(t[:-1] > 500) & (t[:-1] < 600)].mean()
        assert rate_after < rate_before  # Fig. 13: the rise slows when cooling starts
        after_stop = cooled["temp_c"][t > 1000]
        assert after_stop[-1] < after_stop[0]  # and T falls once traction ends


def test_rbatt_model_heats_less(runs):
    """§3.3.3 / Fig. 19: R(SOC, T) stays below 0.044 Ω, so the battery heats less than in §3.2.3."""
    traj = runs[("thesis-3.3.3", "eq5")]
    model = make_model("thermal-rbatt")
    r = model.aux(traj.states, traj.inputs)["resistance_ohm"]
    assert r.max() < 0.044 and r.min() > 0.02
    base = runs[("thesis-3.2.3-cooling", "eq5")]
    assert traj["temp_c"].max() - 25 < base["temp_c"].max() - 25
    # SOC similar to the previous cases (C_batt(T) > C_nom above 20 °C drains a little less)
    assert abs(traj.final()["soc_pct"] - base.final()["soc_pct"]) < 1.5


def test_adaptive_and_rk4_agree_on_the_thesis_test():
    a, _ = run_scenario("thesis-3.2.3-cooling", method="rk4")
    b, _ = run_scenario("thesis-3.2.3-cooling", method="adaptive")
    np.testing.assert_allclose(a.states[-1], b.states[-1], rtol=1e-7, atol=1e-6)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="thesis-3.1.4"):
        run_scenario("thesis-9")
