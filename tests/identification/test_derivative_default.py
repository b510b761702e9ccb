"""The default regression targets follow the data (issue 23, item 4): a noise estimate of each learned
state decides between the midpoint pairs (clean) and the weak form (noisy)."""

import numpy as np
import pytest
from scipy.linalg import expm

from sindyc_ev.ev.models import make_model
from sindyc_ev.identification import SINDyCEstimator, generate_dataset
from sindyc_ev.identification.baselines import learned_states
from sindyc_ev.identification.noise import NOISY_RATIO, choose_derivative, noise_estimate
from sindyc_ev.identification.pipeline import identify
from sindyc_ev.simulation import Trajectory

REALISTIC = {"v_mps": 0.05, "soc_pct": 0.01}


def _zoh_system(n=3000, dt=0.1, seed=0):
    """A damped oscillator driven by a held random input, sampled exactly (ZOH discretisation)."""
    rng = np.random.default_rng(seed)
    a = np.array([[0.0, 1.0], [-4.0, -0.6]])
    b = np.array([[0.0], [1.0]])
    m = expm(np.block([[a, b], [np.zeros((1, 3))]]) * dt)
    ad, bd = m[:2, :2], m[:2, 2:]
    u = np.repeat(rng.uniform(-2.0, 2.0, n // 7 + 1), 7)[:n, None]
    x = np.zeros((n, 2))
    for k in range(n - 1):
        x[k + 1] = ad @ x[k] + bd @ u[k]
    return np.arange(n) * dt, x, u


def _traj(t, x, u):
    return Trajectory("osc", ("pos_m", "vel_mps"), ("force_n",), t, x, u, {})


@pytest.mark.parametrize("sigma", [0.002, 0.01, 0.03])
def test_noise_estimate_recovers_a_known_sigma(sigma):
    t, x, u = _zoh_system()
    rng = np.random.default_rng(1)
    noisy = x + rng.normal(0.0, sigma, x.shape)
    est = noise_estimate([_traj(t, noisy, u)])
    for name in ("pos_m", "vel_mps"):
        assert est[name]["sigma"] == pytest.approx(sigma, rel=0.15), (name, est[name])
        assert est[name]["step_std"] == pytest.approx(np.std(np.diff(noisy[:, 0 if name == "pos_m" else 1])))


def _pendulum(n=3000, dt=0.1, seed=0):
    """A damped pendulum (sin: no polynomial of the estimate's degree) with a held input, RK4 at dt/20."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-3.0, 3.0, n // 7 + 1), 7)[:n, None]

    def f(x, uk):
        return np.array([x[1], -9.81 * np.sin(x[0]) - 0.3 * x[1] + uk[0]])

    x = np.zeros((n, 2))
    h = dt / 20
    for k in range(n - 1):
        y = x[k]
        for _ in range(20):
            k1 = f(y, u[k])
            k2 = f(y + h / 2 * k1, u[k])
            k3 = f(y + h / 2 * k2, u[k])
            k4 = f(y + h * k3, u[k])
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k + 1] = y
    return np.arange(n) * dt, x, u


def test_noise_estimate_of_clean_nonlinear_data_is_far_below_the_noisy_ratio():
    t, x, u = _pendulum()
    assert np.ptp(x[:, 0]) > 1.0  # well into the nonlinear range of sin
    clean = noise_estimate([_traj(t, x, u)])
    for name, v in clean.items():  # the polynomial's model error mostly cancels in the residuals' difference
        assert v["ratio"] < NOISY_RATIO / 5, (name, v)
    noisy = noise_estimate([_traj(t, x + np.random.default_rng(3).normal(0.0, 0.03, x.shape), u)])
    for name, v in noisy.items():
        assert v["sigma"] == pytest.approx(0.03, rel=0.15), (name, v)


def test_noise_estimate_pools_trajectories_and_skips_latent_states():
    t, x, u = _zoh_system(n=1500)
    rng = np.random.default_rng(2)
    latent = x.copy()
    latent[:, 0] = np.nan  # pos_m has no column: latent
    parts = [_traj(t, latent + [0, 0.02] * rng.standard_normal(x.shape), u) for _ in range(2)]
    est = noise_estimate(parts)
    assert set(est) == {"vel_mps"}
    assert est["vel_mps"]["sigma"] == pytest.approx(0.02, rel=0.2)


@pytest.fixture(scope="module")
def ev_clean():
    return generate_dataset("general", seed=0, n_train=2, duration_s=600.0)


@pytest.fixture(scope="module")
def ev_noisy():
    return generate_dataset("general", seed=0, n_train=2, duration_s=600.0, noise_std=REALISTIC)


def test_the_ev_noise_is_recovered_and_decides_weak(ev_noisy):
    model = make_model("general")
    choice = choose_derivative(ev_noisy.trajectories("train"), learned_states(model))
    assert choice["method"] == "weak" and choice["chosen_by"] == "noise estimate"
    assert "soc_pct" in choice["noisy_states"]
    for name, sigma in REALISTIC.items():
        assert choice["noise"][name]["sigma"] == pytest.approx(sigma, rel=0.15)
    assert set(choice["noise"]) == {"v_mps", "soc_pct"}  # s_m is kinematic: not learned, not judged


def test_clean_ev_data_decide_midpoint_and_a_discrete_fit_keeps_increments(ev_clean, ev_noisy):
    model = make_model("general")
    clean = choose_derivative(ev_clean.trajectories("train"), learned_states(model))
    assert clean["method"] == "midpoint" and clean["noisy_states"] == []
    assert max(v["ratio"] for v in clean["noise"].values()) < NOISY_RATIO
    discrete = choose_derivative(ev_noisy.trajectories("train"), learned_states(model), kind="discrete")
    assert discrete["method"] == "midpoint" and discrete["noisy_states"] and "continuous" in discrete["reason"]


def test_estimator_data_fits_what_it_chose(ev_noisy):
    kw = dict(library="linear", thresholds=(1e-3,), weak_window_s=10.0)
    train, val = ev_noisy.trajectories("train"), ev_noisy.trajectories("validation")
    auto = SINDyCEstimator(derivative="data", **kw).fit(train, validation=val)
    weak = SINDyCEstimator(derivative="weak", **kw).fit(train, validation=val)
    assert auto.derivative == "data" and auto.derivative_ == "weak"
    assert auto.derivative_choice_["method"] == "weak"
    np.testing.assert_array_equal(auto.coef_, weak.coef_)
    assert auto.surrogate_.info["derivative"] == "weak"


def test_pipeline_records_the_choice(ev_clean):
    est, report = identify(ev_clean, library="linear", thresholds=(1e-3,))
    d = report["derivative"]
    assert d["method"] == est.derivative_ == "midpoint" and d["chosen_by"] == "noise estimate"
    assert report["fit"]["selection_criterion"] == "window"  # simulated data: the estimator's default
    assert set(d["noise"]["soc_pct"]) >= {"sigma", "unit", "step_std", "ratio"} and d["noise"]["soc_pct"]["unit"]
    _, given = identify(ev_clean, library="linear", thresholds=(1e-3,), derivative="weak")
    assert given["derivative"] == {"method": "weak", "chosen_by": "given"}


@pytest.mark.parametrize("quick", [True, False])
def test_the_ev_study_identification_keeps_the_midpoint_pairs(quick):
    """The EV study's data are simulated noise-free: the default must pick what it always used, so its
    surrogates (and the closed-loop energies) do not move."""
    from sindyc_ev.ev import study
    from sindyc_ev.ev.config import StudyConfig

    cfg = StudyConfig().with_quick(quick)
    ds = study.generate_data(cfg)
    model = make_model(cfg.study.model, cfg.params)
    choice = choose_derivative(ds.trajectories("train"), learned_states(model))
    assert choice["method"] == "midpoint", choice["reason"]
