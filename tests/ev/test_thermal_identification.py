"""Temperature identification (issue 12, item 3): the convection law's real exponent in the
closed-form features, and cooling excitation that covers what a thermostat does."""

from __future__ import annotations

import numpy as np
import pytest

from sindyc_ev.errors import UsageError
from sindyc_ev.ev.excitation import (
    COOLING_FULL,
    COOLING_OFF,
    COOLING_PRBS,
    COOLING_THERMOSTAT,
    THERMOSTAT_BAND_C,
    cooling_regimes,
)
from sindyc_ev.ev.models import make_model
from sindyc_ev.identification.features import FeatureSpec
from sindyc_ev.signals import excite


def _smooth_spec():
    # feature 0: ((q0)^2 + 0.5^2)^(0.89/2); feature 1: q1 * ((q0 + 1)^2 + 0.2^2)^(-0.5)
    powers = np.array([[0, 0], [0, 1]])
    offsets = np.array([[0.0, 0.0], [1.0, 0.0]])
    zero = np.zeros((2, 2), dtype=int)
    return FeatureSpec(
        powers, offsets, zero, zero.copy(), np.array([[0.89, 0.0], [-1.0, 0.0]]), np.array([[0.5, 0.0], [0.2, 0.0]])
    )


def test_smooth_power_factor_evaluates_the_formula_and_round_trips():
    spec = _smooth_spec()
    spec.check()
    q = np.array([[0.0, 2.0], [-3.0, 0.5], [1.5, -1.0]])
    want = np.column_stack([(q[:, 0] ** 2 + 0.25) ** 0.445, q[:, 1] * ((q[:, 0] + 1) ** 2 + 0.04) ** -0.5])
    np.testing.assert_allclose(spec.evaluate(q), want, rtol=1e-14)
    assert not spec.is_polynomial and not spec.is_linear
    back = FeatureSpec.from_dict(spec.to_dict(), 2)
    np.testing.assert_allclose(back.evaluate(q), want, rtol=1e-14)
    # concatenation keeps the factors
    both = FeatureSpec.concat([spec, FeatureSpec.polynomial([[1, 0]])])
    np.testing.assert_allclose(both.evaluate(q)[:, :2], want, rtol=1e-14)
    np.testing.assert_allclose(both.evaluate(q)[:, 2], q[:, 0])


def test_smooth_power_factor_needs_a_width():
    zero = np.zeros((1, 1), dtype=int)
    spec = FeatureSpec(zero, np.zeros((1, 1)), zero, zero.copy(), np.array([[0.89]]), np.array([[0.0]]))
    with pytest.raises(ValueError, match="width"):
        spec.check()


def test_cooling_regimes_cover_every_regime_in_60_to_240_s_segments():
    regime, setpoint = cooling_regimes(3000, 1.0, "mixed", seed=4)
    assert set(np.unique(regime)) == {COOLING_PRBS, COOLING_OFF, COOLING_FULL, COOLING_THERMOSTAT}
    edges = np.flatnonzero(np.diff(regime) != 0) + 1
    lengths = np.diff(np.concatenate([[0], edges]))
    assert lengths.min() >= 60 and lengths.max() <= 2 * 240  # two segments may share a regime
    assert np.all((setpoint >= 22.0) & (setpoint <= 32.0))
    assert set(np.unique(cooling_regimes(500, 1.0, "prbs", seed=1)[0])) == {COOLING_PRBS}
    assert set(np.unique(cooling_regimes(500, 1.0, "thermostat", seed=1)[0])) == {COOLING_THERMOSTAT}
    with pytest.raises(UsageError, match="cooling"):
        cooling_regimes(10, 1.0, "sometimes")


def test_thermostat_excitation_cools_as_a_proportional_thermostat():
    model = make_model("thermal")
    x0 = model.default_x0()
    x0[list(model.state_names).index("temp_c")] = 34.0
    x0[list(model.state_names).index("soc_pct")] = 80.0
    tr = excite(model, "driving", duration_s=600.0, seed=3, x0=x0, cooling="thermostat")
    regime, setpoint = cooling_regimes(tr.time_s.size, 1.0, "thermostat", seed=3 + 3)
    temp, pc = tr["temp_c"], tr["p_cool_w"]
    share = np.clip((temp - setpoint) / THERMOSTAT_BAND_C, 0.0, 1.0)
    inside = (temp > 13.0) & (temp < 37.0)  # the supervisor's guards override outside
    # the input applied on [t_k, t_k+1) is the thermostat of the state at t_k
    np.testing.assert_allclose(pc[:-1][inside[:-1]], 1000.0 * share[:-1][inside[:-1]], atol=1e-6)
    assert tr.metadata["excitation"]["cooling"] == "thermostat"
    assert np.any((pc > 0) & (pc < 1000.0))  # modulating, not only on/off


def test_mixed_cooling_is_the_default_and_holds_off_and_saturated_segments():
    model = make_model("thermal")
    tr = excite(model, "am-prbs", duration_s=900.0, seed=2)
    assert tr.metadata["excitation"]["cooling"] == "mixed"
    pc, temp = tr["p_cool_w"][:-1], tr["temp_c"][:-1]
    regime, _ = cooling_regimes(tr.time_s.size, 1.0, "mixed", seed=2 + 3)
    regime = regime[:-1]
    guard_free = (temp > 13.0) & (temp < 37.0)
    assert np.all(pc[(regime == COOLING_OFF) & guard_free] == 0.0)
    assert np.all(pc[(regime == COOLING_FULL) & guard_free] == 1000.0)
    prbs = pc[regime == COOLING_PRBS]
    assert prbs.size and len(np.unique(prbs)) > 3  # independent amplitude-modulated levels
