"""The EMPS system's friction terms (issue 23): Janot's model with a direction-dependent viscous friction and a
Stribeck term, fitted from the position alone, the velocity latent."""

import numpy as np
import pytest

from sindyc_ev.data import systems as data_systems
from sindyc_ev.errors import SystemDefinitionError
from sindyc_ev.identification.evaluation import free_run
from sindyc_ev.identification.simulation_error import SimulationErrorSINDyC
from sindyc_ev.simulation import Trajectory

DT_S, W_MPS, VS_MPS = 1e-3, 1e-3, data_systems.EMPS_STRIBECK_MPS
#: dv/dt = a + b·vir − c·v + e·|v| − d·sign(v) − f·sign(v)·exp(−(v/vs)²), m/s²
TRUE = {"1": 0.02, "vir_v": 0.4, "v_mps": -2.0, "abs(v_mps)": 0.4, "sign(v_mps)": -0.25, "stribeck(v_mps)": -0.3}


def _basis(v, vir):
    """The friction laws written out here, not by the code under test (smoothed below W_MPS)."""
    sign = v / np.sqrt(v**2 + W_MPS**2)
    return np.column_stack(
        [np.ones_like(v), vir, v, np.sqrt(v**2 + W_MPS**2), sign, sign * np.exp(-((v / VS_MPS) ** 2))]
    )


def _rate(v, vir):
    return _basis(np.atleast_1d(v), np.atleast_1d(vir)) @ np.array(list(TRUE.values()))


def _axis(z, vir):
    """dq/dt = v and the true dv/dt."""
    return np.array([z[1], _rate(z[1], vir)[0]])


def _record(n, seed):
    """The axis under a PD position loop around a random staircase reference, integrated by RK4 with 5
    substeps per sample (the drive's voltage held over each sample)."""
    rng = np.random.default_rng(seed)
    ref = np.repeat(rng.uniform(-0.03, 0.03, n // 400 + 1), 400)[:n]
    x = np.zeros((n, 2))
    vir = np.zeros(n)
    h = DT_S / 5
    for k in range(n - 1):
        q, v = x[k]
        vir[k] = 60.0 * (ref[k] - q) - 3.0 * v + 0.3 * rng.standard_normal()
        s = x[k].copy()
        for _ in range(5):
            k1 = _axis(s, vir[k])
            k2 = _axis(s + 0.5 * h * k1, vir[k])
            k3 = _axis(s + 0.5 * h * k2, vir[k])
            k4 = _axis(s + h * k3, vir[k])
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k + 1] = s
    vir[-1] = vir[-2]
    t = DT_S * np.arange(n)
    return Trajectory.of(data_systems.emps, t, np.column_stack([x[:, 0], np.full(n, np.nan)]), vir[:, None]), x


def test_the_stribeck_feature_is_sign_times_a_gaussian_of_the_speed():
    f = data_systems.emps_stribeck(0.02)
    v = np.linspace(-0.1, 0.1, 41)
    hand = v / np.sqrt(v**2 + 1e-6) * np.exp(-((v / 0.02) ** 2))
    np.testing.assert_allclose(f.tree.evaluate({"v_mps": v}), hand, rtol=1e-12, atol=1e-15)
    assert f.name == "stribeck(v_mps)" and f.variables == ("v_mps",)
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(SystemDefinitionError, match="positive speed"):
            data_systems.emps_stribeck(bad)


def test_the_shipped_emps_system_declares_janot_s_model_and_the_two_friction_terms():
    hints = data_systems.emps.fit_hints
    assert {f.name for f in hints.product_features} == {"sign(v_mps)", "abs(v_mps)", "stribeck(v_mps)"}
    assert set(hints.support["v_mps"]) == set(TRUE)
    assert set(data_systems.EMPS_SUPPORT_JANOT["v_mps"]) < set(hints.support["v_mps"])


def test_the_friction_terms_are_recovered_from_the_position_alone():
    tr, _ = _record(3000, 1)
    # the NLP on every 5-th sample, the inputs averaged over each coarse step, as EMPS's 1-kHz record is fitted
    est = SimulationErrorSINDyC(library="linear+features", dt_s=DT_S, fit_every=5)
    est.fit([tr], system=data_systems.emps)
    assert est.latent_state_names_ == ("v_mps",) and est.support_ == data_systems.EMPS_SUPPORT
    rng = np.random.default_rng(2)
    v = np.concatenate([rng.uniform(-0.15, 0.15, 300), rng.uniform(-0.02, 0.02, 300)])
    vir = rng.uniform(-2.0, 2.0, v.size)
    x = np.column_stack([np.zeros_like(v), v])
    rates = np.asarray(est.surrogate_.rhs(x, vir[:, None]), float)[:, 1]
    fitted = np.linalg.lstsq(_basis(v, vir), rates, rcond=None)[0]
    for (name, true), got in zip(TRUE.items(), fitted):
        assert got == pytest.approx(true, rel=0.1, abs=0.01), name
    test, x_true = _record(2000, 3)
    q_hat = free_run(est.surrogate_, test, n_init=20)[:, 0]
    rmse = float(np.sqrt(np.mean((q_hat[20:] - x_true[20:, 0]) ** 2)))
    assert rmse < 0.02 * np.ptp(x_true[:, 0])
