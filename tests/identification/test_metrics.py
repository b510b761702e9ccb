"""Honest metrics (issue 12, item 4): per-trajectory NRMSE averaged, persistence and noise-floor
references, the full run beside the 20-s windows, checked against hand computations."""

import numpy as np
import pytest

from sindyc_ev.errors import UsageError
from sindyc_ev.ev import report as report_mod
from sindyc_ev.ev import study
from sindyc_ev.ev.data import small_dataset_path
from sindyc_ev.identification import evaluate, load_dataset, mean_window_nrmse
from sindyc_ev.identification.metrics import Persistence, TrueModel, noise_floor, noise_std_of
from sindyc_ev.identification.pipeline import identify, summary_table
from sindyc_ev.simulation import Trajectory

SMALL = small_dataset_path()
WINDOW = 5.0  # 5 steps of 1 s: an 11-sample run holds the windows [0, 5] and [5, 10]


def _traj(x, u, metadata=None):
    x = np.asarray(x, dtype=float)
    return Trajectory(
        "toy",
        ("x",),
        ("u",),
        np.arange(x.size, dtype=float),
        x[:, None],
        np.asarray(u, dtype=float)[:, None],
        dict(metadata or {}),
    )


class _Biased:
    """x[k+1] = x[k] + u[k] + bias: on integrator data every step is off by exactly ``bias``."""

    kind = "discrete"
    state_names = ("x",)
    learned_state_names = ("x",)
    dt_s = 1.0

    def __init__(self, bias):
        self.bias = bias

    def step(self, x, u):
        return x + u + self.bias


class _Decay:
    """A known true system for the noise floor: x[k+1] = phi x[k] + u[k] (TrueModel's interface)."""

    state_names = ("x",)
    substeps = 1

    def __init__(self, phi):
        self.phi = phi

    def step(self, x, u, dt_s=None, substeps=None):
        return self.phi * np.asarray(x) + np.asarray(u)


@pytest.fixture(scope="module")
def two_runs():
    """Two integrator runs of 11 samples at different levels: a ramp 0 → 10 (range 10) and
    50 → 52 (range 2); the pooled set spans 0 → 52 (range 52)."""
    a = _traj(np.arange(11.0), np.ones(11))
    b = _traj(50.0 + 0.2 * np.arange(11.0), np.full(11, 0.2))
    return [("low", a), ("high", b)]


def test_per_trajectory_mean_differs_from_pooled_by_the_ratio_of_ranges(two_runs):
    d = 0.1
    res = evaluate(_Biased(d), two_runs, window_s=WINDOW)
    ranges = {"low": 10.0, "high": 2.0}
    pooled_range = 52.0
    # hand RMSEs: one step d; windows j·d for j = 1..5; full run k·d for k = 0..10
    rmse = {
        "one_step": d,
        "window": d * np.sqrt(np.mean(np.arange(1, 6) ** 2)),  # d·√11
        "full": d * np.sqrt(np.mean(np.arange(11) ** 2)),
    }  # d·√35
    assert rmse["window"] == pytest.approx(d * np.sqrt(11)) and rmse["full"] == pytest.approx(d * np.sqrt(35))
    assert res["pooled"]["range"]["x"] == pytest.approx(pooled_range)
    for h, e in rmse.items():
        pooled = res["pooled"][h]["x"]["nrmse"]
        assert pooled == pytest.approx(e / pooled_range, rel=1e-9)
        for name, r in ranges.items():
            per = res["trajectories"][name][h]["x"]["nrmse"]
            assert per == pytest.approx(e / r, rel=1e-9)
            assert per / pooled == pytest.approx(pooled_range / r, rel=1e-9)  # 5.2 and 26
        assert res["mean"][h]["x"]["nrmse"] == pytest.approx(0.5 * (e / 10.0 + e / 2.0), rel=1e-9)
    assert res["mean"]["window"]["x"]["nrmse"] == pytest.approx(0.03 * np.sqrt(11), rel=1e-9)
    assert res["mean"]["n_trajectories"] == 2 and res["mean"]["range"]["x"] == pytest.approx(6.0)
    # the selection criterion: pooled by default, the per-trajectory mean on request
    assert mean_window_nrmse(_Biased(d), two_runs, window_s=WINDOW) == pytest.approx(d * np.sqrt(11) / 52)
    assert mean_window_nrmse(_Biased(d), two_runs, window_s=WINDOW, group="mean") == pytest.approx(
        0.03 * np.sqrt(11), rel=1e-9
    )
    with pytest.raises(UsageError, match="group"):
        mean_window_nrmse(_Biased(d), two_runs, window_s=WINDOW, group="median")
    # the "mean" group is there without the per-trajectory groups too
    lean = evaluate(_Biased(d), two_runs, window_s=WINDOW, per_trajectory=False)
    assert "trajectories" not in lean and lean["mean"] == res["mean"]


def test_a_diverging_run_makes_the_mean_infinite(two_runs):
    class Blow(_Biased):
        def step(self, x, u):
            return x * 1e7 + 1.0

    res = evaluate(Blow(0.0), two_runs, window_s=WINDOW)
    assert res["mean"]["full"]["x"]["nrmse"] == float("inf")


def test_persistence_on_a_ramp():
    a, n, w = 0.3, 11, 5
    ramp = [("ramp", _traj(a * np.arange(n), np.zeros(n)))]
    res = evaluate(Persistence(("x",), ("x",), 1.0), ramp, window_s=float(w))
    span = a * (n - 1)
    # one step: error a every step; windows: a·j, j = 1..w; full: a·k, k = 0..n-1
    one = a / span  # 1/10
    window = a * np.sqrt((w + 1) * (2 * w + 1) / 6) / span  # √11/10
    full = a * np.sqrt((n - 1) * (2 * n - 1) / 6) / span  # √35/10
    assert (one, window, full) == pytest.approx((0.1, np.sqrt(11) / 10, np.sqrt(35) / 10))
    for group in ("mean", "pooled", "trajectories"):
        g = res[group] if group != "trajectories" else res[group]["ramp"]
        assert g["one_step"]["x"]["nrmse"] == pytest.approx(one, rel=1e-12)
        assert g["window"]["x"]["nrmse"] == pytest.approx(window, rel=1e-12)
        assert g["full"]["x"]["nrmse"] == pytest.approx(full, rel=1e-12)
        assert g["one_step"]["x"]["rel_persistence"] == pytest.approx(1.0)
        assert g["window"]["x"]["rel_persistence"] == pytest.approx(1.0)


def test_noise_floor_of_a_known_system_by_hand():
    """x[k+1] = φ x[k] + u[k] measured with noise e: the true model's error is φ e[k] − e[k+1]
    (one step), φ^j e[s] − e[s+j] (windows), φ^k e[0] − e[k] (full run)."""
    phi, sigma, n, w = 0.99, 0.05, 4001, 20
    rng = np.random.default_rng(7)
    u = 0.5 * rng.standard_normal(n)
    x = np.empty(n)
    x[0] = 3.0
    for k in range(n - 1):
        x[k + 1] = phi * x[k] + u[k]
    e = sigma * rng.standard_normal(n)
    noisy = [("noisy", _traj(x + e, u, {"noise_std": {"x": sigma}}))]
    assert noise_std_of(noisy) == {"x": sigma}
    res = noise_floor(_Decay(phi), ("x",), noisy, window_s=float(w))
    g = res["trajectories"]["noisy"]
    span = np.ptp(x + e)
    one = np.sqrt(np.mean((phi * e[:-1] - e[1:]) ** 2))
    starts = np.arange(0, n - w, w)
    j = np.arange(1, w + 1)
    window = np.sqrt(np.mean((phi ** j[None] * e[starts, None] - e[starts[:, None] + j[None]]) ** 2))
    k = np.arange(n)
    full = np.sqrt(np.mean((phi**k * e[0] - e) ** 2))
    assert g["one_step"]["x"]["nrmse"] * span == pytest.approx(one, rel=1e-6)
    assert g["window"]["x"]["nrmse"] * span == pytest.approx(window, rel=1e-6)
    assert g["full"]["x"]["nrmse"] * span == pytest.approx(full, rel=1e-6)
    # what it means: one step ≈ σ·√(1 + φ²) ≈ σ·√2; a long free run forgets e[0]: ≈ σ
    assert one == pytest.approx(sigma * np.sqrt(1 + phi**2), rel=0.03)
    assert one == pytest.approx(sigma * np.sqrt(2), rel=0.03)
    assert full == pytest.approx(sigma, rel=0.05)
    assert res["noise_std"] == {"x": sigma}
    # no noise recorded, or no known system: no floor
    clean = [("clean", _traj(x, u))]
    assert noise_floor(_Decay(phi), ("x",), clean) is None
    assert noise_floor(None, ("x",), noisy) is None


def test_true_model_is_the_plant_step():
    from sindyc_ev.systems import make_system

    model = make_system("general")
    true = TrueModel(model, ("v_mps", "soc_pct"), 1.0, substeps=10)
    x, u = model.default_x0(80.0), np.array([2000.0, 0.0])
    np.testing.assert_array_equal(true.step(x, u), model.step(x, u, dt_s=1.0, substeps=10))
    assert true.kind == "discrete" and true.learned_state_names == ("v_mps", "soc_pct")


@pytest.fixture(scope="module")
def small():
    return load_dataset(SMALL)


@pytest.fixture(scope="module")
def small_report(small):
    return identify(small, library="linear")[1]


def test_identify_reports_references_mean_and_headline(small_report):
    rep = small_report
    metrics = rep["metrics"]
    assert {"sindyc", "jacobian", "dmdc", "persistence", "noise_floor"} == set(metrics)
    assert metrics["noise_floor"] == {}  # the shipped dataset is noise-free
    assert set(rep["references"]["noise_floor"]["skipped"]) == {"validation", "test"}
    states = rep["fit"]["learned_states"]
    for pred in ("sindyc", "jacobian", "dmdc", "persistence"):
        for role in ("validation", "test"):
            res = metrics[pred][role]
            assert {"mean", "pooled", "trajectories"} <= set(res)
            for h in ("one_step", "window", "full"):
                for s in states:
                    per = [g[h][s]["nrmse"] for g in res["trajectories"].values()]
                    assert res["mean"][h][s]["nrmse"] == pytest.approx(np.mean(per), rel=1e-12)
    assert metrics["persistence"]["test"]["mean"]["window"]["soc_pct"]["rel_persistence"] == pytest.approx(1.0)
    head = rep["headline"]
    assert head["predictor"] == "sindyc" and head["group"] == "mean" and head["noise_floor"] is None
    for h in ("window", "full"):
        for s in states:
            assert head["test"][h][s] == metrics["sindyc"]["test"]["mean"][h][s]["nrmse"]
            assert head["persistence"]["test"][h][s] == metrics["persistence"]["test"]["mean"][h][s]["nrmse"]
    # the surrogate does much better than holding the state
    assert all(head["test"]["window"][s] < 0.5 * head["persistence"]["test"]["window"][s] for s in states)
    # pooling the driver run (≈ 82 % SOC) with FTP-75 (≈ 94 %) hides most of the SOC error
    pooled = metrics["sindyc"]["test"]["pooled"]["window"]["soc_pct"]["nrmse"]
    assert head["test"]["window"]["soc_pct"] > 3 * pooled
    rows = summary_table(metrics)
    assert {r["predictor"] for r in rows} == {"sindyc", "jacobian", "dmdc", "persistence"}
    mean_row = next(
        r
        for r in rows
        if r["predictor"] == "sindyc" and r["set"] == "test" and r["group"] == "mean" and r["state"] == "soc_pct"
    )
    assert mean_row["window"] == head["test"]["window"]["soc_pct"]
    assert mean_row["full"] == head["test"]["full"]["soc_pct"]


def test_noise_floor_through_identify(small):
    """σ added to the validation runs of the shipped data: the true model's one-step error ≈ σ·√2."""
    sigma = {"v_mps": 0.01, "soc_pct": 0.001}
    rng = np.random.default_rng(0)
    noisy = []
    for name, tr in small.validation:
        x = tr.states.copy()
        for s, std in sigma.items():
            x[:, tr.state_names.index(s)] += std * rng.standard_normal(x.shape[0])
        noisy.append((name, tr.replace(states=x, metadata=dict(tr.metadata, noise_std=sigma))))
    ds = type(small)(
        small.model_name,
        small.params,
        small.dt_s,
        small.train,
        noisy,
        small.test,
        dict(small.metadata, noise_std=sigma),
        small.system,
    )
    rep = identify(ds, library="linear")[1]
    floor = rep["metrics"]["noise_floor"]
    assert set(floor) == {"validation"} and floor["validation"]["noise_std"] == sigma
    assert rep["references"]["noise_floor"]["noise_std"] == {"validation": sigma}
    model = small.system
    for name, tr in noisy:
        g = floor["validation"]["trajectories"][name]
        by_hand = model.step(tr.states[:-1], tr.inputs[:-1], dt_s=1.0, substeps=10)  # the data's RK4 x 10
        for s, std in sigma.items():
            i = tr.state_names.index(s)
            rmse = g["one_step"][s]["nrmse"] * g["range"][s]
            assert rmse == pytest.approx(np.sqrt(np.mean((by_hand[:, i] - tr.states[1:, i]) ** 2)), rel=1e-9)
            # error F(x + e[k]) − F(x) − e[k+1]: between σ (dynamics that forget e[k], the brake
            # holding the car at standstill) and σ·√2 (a state that keeps it, like SOC over 1 s)
            assert 0.9 * std < rmse < 1.1 * std * np.sqrt(2), s
        assert g["one_step"]["soc_pct"]["nrmse"] * g["range"]["soc_pct"] == pytest.approx(
            sigma["soc_pct"] * np.sqrt(2), rel=0.1
        )
    assert {r["predictor"] for r in summary_table(rep["metrics"])} >= {"noise_floor", "persistence"}


def test_study_summary_and_report_carry_the_references_and_full_runs(small_report):
    entry = study._nrmse_summary(small_report)
    for key in (
        "test_window_nrmse_pct",
        "test_full_nrmse_pct",
        "test_window_nrmse_mean_pct",
        "test_full_nrmse_mean_pct",
    ):
        assert set(entry[key]) == {"sindyc", "jacobian", "dmdc", "persistence", "noise_floor"}
        assert entry[key]["noise_floor"] is None
    m = small_report["metrics"]
    assert (
        entry["test_window_nrmse_pct"]["sindyc"]["v_mps"]
        == 100 * m["sindyc"]["test"]["pooled"]["window"]["v_mps"]["nrmse"]
    )
    assert (
        entry["test_full_nrmse_mean_pct"]["persistence"]["soc_pct"]
        == 100 * small_report["headline"]["persistence"]["test"]["full"]["soc_pct"]
    )
    rows = report_mod._identification_rows({"linear": entry, "physics": entry})
    models = [r[1] for r in rows if r[0] == "SOC"]
    assert models == [
        "SINDyC linear",
        "SINDyC physics",
        "Jacobian linearisation",
        "DMDc",
        "persistence (hold the state)",
        "noise floor (true model, noisy data)",
    ]
    soc = {r[1]: r[2:] for r in rows if r[0] == "SOC"}
    nr = lambda key, p: f"{entry[key][p]['soc_pct']:.3f}"  # noqa: E731
    assert soc["SINDyC linear"] == [
        nr("test_window_nrmse_mean_pct", "sindyc"),
        nr("test_full_nrmse_mean_pct", "sindyc"),
        nr("test_window_nrmse_pct", "sindyc"),
        nr("test_full_nrmse_pct", "sindyc"),
    ]
    assert soc["noise floor (true model, noisy data)"] == ["–"] * 4
    # a summary.json of an older run (pooled windows only) still renders
    old = {"test_window_nrmse_pct": {p: entry["test_window_nrmse_pct"][p] for p in ("sindyc", "jacobian", "dmdc")}}
    old_rows = report_mod._identification_rows({"linear": old})
    v_pooled = f"{old['test_window_nrmse_pct']['sindyc']['v_mps']:.3f}"
    assert old_rows[0] == ["speed v", "SINDyC linear", "–", "–", v_pooled, "–"]
