"""Physics library (polynomial + electrical-power products), per-equation standstill, schema v2."""

import json

import numpy as np
import pytest
from sklearn.base import clone

from sindyc_ev.ev.data import small_dataset_path
from sindyc_ev.ev.models import PHYSICS_FEATURES, convection_features
from sindyc_ev.ev.params import EVParams
from sindyc_ev.identification import (
    IdentificationError,
    SINDyCEstimator,
    generate_dataset,
    load_dataset,
    load_surrogate,
    save_surrogate,
)
from sindyc_ev.identification.export import SCHEMA_VERSION, surrogate_from_dict, surrogate_to_dict
from sindyc_ev.system import Exclusion


@pytest.fixture(scope="module")
def thermal():
    return generate_dataset("thermal-rbatt", n_train=2, duration_s=500.0, seed=5)


@pytest.fixture(scope="module")
def physics(thermal):
    return SINDyCEstimator(library="physics", thresholds=(0.0, 1e-3)).fit(
        thermal.trajectories("train"), validation=thermal.trajectories("validation")
    )


def _test_data(ds):
    """Full states (the one convention of every surrogate method), inputs, the trajectory."""
    tr = ds.trajectories("test")[0]
    return tr.states, tr.inputs, tr


def test_physics_library_has_the_power_products(physics):
    names = physics.feature_names_
    expected = PHYSICS_FEATURES
    for feat in expected:
        assert feat.name in names
    assert physics.powers_.shape == physics.offsets_.shape == (len(names), 6)
    # only the physics rows are shifted, and only in v
    shifted = np.flatnonzero(np.any(physics.offsets_ != 0, axis=1))
    assert [names[i] for i in shifted] == [f.name for f in expected]
    assert np.all(physics.offsets_[:, 1:] == 0)


@pytest.fixture(scope="module")
def convection(thermal):
    return SINDyCEstimator(library="physics-convection", thresholds=(0.0, 1e-3)).fit(
        thermal.trajectories("train"), validation=thermal.trajectories("validation")
    )


def test_convection_library_adds_the_optional_features(convection, physics):
    names = convection.feature_names_
    assert [n for n in names if n not in physics.feature_names_] == [f.name for f in convection_features(EVParams())]
    with pytest.raises(IdentificationError, match="optional 'convection' features"):
        general = load_dataset(small_dataset_path())
        SINDyCEstimator(library="physics-convection").fit(
            general.trajectories("train"), validation=general.trajectories("validation")
        )


def test_convection_feature_has_the_real_exponent(convection, thermal):
    """h(v)·T of eq. (11): (v² + w²)^(0.89/2) · (T − μ_T)/σ_T, exactly, in numpy and CasADi."""
    import casadi as ca

    physics = convection
    x, u, _ = _test_data(thermal)
    sur = physics.surrogate_
    k = physics.feature_names_.index("h(v_mps) temp_c")
    j_v, j_t = sur.library_state_names.index("v_mps"), sur.library_state_names.index("temp_c")
    sv, st = sur.x_scale[j_v], sur.x_scale[j_t]
    w = EVParams().smoothing.convection_speed_mps
    v, temp = x[:, 1], x[:, 3]
    want = ((v / sv) ** 2 + (w / sv) ** 2) ** (0.89 / 2) * (temp - sur.x_center[j_t]) / st
    np.testing.assert_allclose(sur.features(x, u)[:, k], want, rtol=1e-12)
    q = ca.SX.sym("q", sur.features_spec.n_variables)
    f = ca.Function("f", [q], [sur.features_spec.casadi(q)])
    qs = np.concatenate([(x[5, [1, 2, 3]] - sur.x_center) / sur.x_scale, u[5] / sur.u_scale])
    np.testing.assert_allclose(np.asarray(f(qs)).ravel(), sur.features_spec.evaluate(qs), rtol=1e-12)
    # smooth at rest: finite derivative in v at v = 0
    dfdq = ca.Function("d", [q], [ca.jacobian(sur.features_spec.casadi(q)[k], q)])
    qs0 = qs.copy()
    qs0[j_v] = -sur.x_center[j_v] / sv  # v = 0
    assert np.all(np.isfinite(np.asarray(dfdq(qs0))))
    # in the equations, as a named function of v in physical units
    terms = sur.equation_terms()["temp_c"]
    assert any(any(name.startswith("(v_mps^2 + 0.01)^0.445") for name in mono) for _, mono in terms)


def test_physics_feature_is_the_physical_product(physics, thermal):
    x, u, _ = _test_data(thermal)
    k = physics.feature_names_.index("(f_acc_n v_mps)^2")
    theta = physics.surrogate_.features(x, u)[:, k]
    want = (u[:, 0] / physics.u_scale_[0] * x[:, 1] / physics.x_scale_[0]) ** 2
    np.testing.assert_allclose(theta, want, rtol=1e-12, atol=1e-12 * want.max())


def test_surrogate_reproduces_pysindy_predict(physics, thermal):
    x, u, _ = _test_data(thermal)
    z, w = physics.scale_states(x), physics.scale_inputs(u)
    sur = physics.surrogate_
    got = sur.predict_scaled(x, u)
    # each pysindy fit (speed without standstill pairs; SOC, T with every pair), on its rows
    parts = physics.model_.parts
    assert [rows for rows, _ in parts] == [[0], [1, 2]]
    for rows, model in parts:
        ref = np.asarray(model.predict(z, u=w))
        np.testing.assert_allclose(got[:, rows], ref[:, rows], rtol=0, atol=1e-10 * max(1.0, np.abs(ref).max()))
        lib_theta = np.asarray(model.feature_library.transform(np.hstack([z, w])))
        np.testing.assert_allclose(sur.features(x, u), lib_theta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(physics.predict(x, u), got * physics.y_scale_, rtol=1e-12)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_casadi_equals_numpy(thermal, kind):
    est = SINDyCEstimator(library="physics", kind=kind, thresholds=(1e-3,)).fit(
        thermal.trajectories("train"), validation=thermal.trajectories("validation")
    )
    sur = est.surrogate_
    _, _, tr = _test_data(thermal)
    xf, u = tr.states[::25], tr.inputs[::25]
    nxt = np.array([np.asarray(sur.casadi_step(a, b)).ravel() for a, b in zip(xf, u)])
    np.testing.assert_allclose(nxt, sur.step(xf, u), rtol=1e-12, atol=1e-12)
    f = np.array([np.asarray(sur.casadi_rhs(a, b)).ravel() for a, b in zip(xf, u)])
    # a discrete surrogate's rate is the secant (F(x) − x)/dt: rounding of order eps·|x|/dt
    atol = 1e-15 if kind == "continuous" else 1e-13 * np.abs(xf).max() / sur.dt_s
    np.testing.assert_allclose(f, sur.rhs(xf, u), rtol=1e-12, atol=atol)
    if kind == "continuous":
        a, b, c = sur.linearize(xf[3], u[3])
        eps = 1e-6 * np.maximum(np.abs(xf[3]), 1.0)
        col = (sur.rhs(xf[3] + eps * np.eye(4)[2], u[3]) - sur.rhs(xf[3], u[3])) / eps[2]
        np.testing.assert_allclose(a[:, 2], col, rtol=1e-4, atol=1e-9)


def test_json_round_trip(physics, thermal, tmp_path):
    path = save_surrogate(physics, tmp_path / "phys.json")
    data = json.loads(path.read_text())
    assert data["schema_version"] == SCHEMA_VERSION == 3
    assert data["library"]["name"] == "physics" and data["linear"] is None
    sur = load_surrogate(path)
    np.testing.assert_array_equal(sur.offsets, physics.offsets_)
    np.testing.assert_array_equal(sur.powers, physics.powers_)
    x, u, _ = _test_data(thermal)
    np.testing.assert_allclose(sur.predict_scaled(x, u), physics.surrogate_.predict_scaled(x, u), rtol=0, atol=1e-14)
    # the offsets matter: without them the file would predict something else
    bad = json.loads(path.read_text())
    bad["library"]["offsets"] = np.zeros_like(physics.offsets_).tolist()
    off = surrogate_from_dict(bad)
    assert np.max(np.abs(off.predict_scaled(x, u) - sur.predict_scaled(x, u))) > 1e-3


def test_version_1_file_still_loads(thermal, tmp_path):
    est = SINDyCEstimator(library="poly2", thresholds=(1e-3,)).fit(
        thermal.trajectories("train"), validation=thermal.trajectories("validation")
    )
    v1 = surrogate_to_dict(est.surrogate_)
    v1["schema_version"] = 1
    for key in ("offsets", "form"):  # what version 1 did not write
        del v1["library"][key]
    for key in (
        "system",
        "state_units",
        "library_state_names",
        "input_units",
        "state_bounds",
        "input_bounds",
        "enforced_bounds",
        "kinematics",
        "scales",
        "roles",
        "x0",
        "column_order",
    ):
        v1.pop(key, None)  # nor the system's description (version 3)
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(v1))
    sur = load_surrogate(path)
    assert np.all(sur.offsets == 0)
    x, u, _ = _test_data(thermal)
    ref = np.asarray(est.model_.predict(est.scale_states(x), u=est.scale_inputs(u)))
    np.testing.assert_allclose(sur.predict_scaled(x, u), ref, rtol=0, atol=1e-10 * max(1.0, np.abs(ref).max()))
    v1["schema_version"] = 4
    with pytest.raises(IdentificationError, match="versions 1, 2, 3"):
        surrogate_from_dict(v1)


def test_clone_physics_estimator(physics):
    c = clone(physics)
    assert c.get_params() == physics.get_params() and not hasattr(c, "model_")
    assert c.get_params()["exclusion"] == "auto"


def test_standstill_left_out_of_the_speed_equation_only(thermal):
    kw = dict(library="poly2", thresholds=(1e-3,))
    per_eq = SINDyCEstimator(**kw).fit(thermal.trajectories("train"), validation=thermal.trajectories("validation"))
    every = SINDyCEstimator(exclusion=Exclusion("v_mps", 2.0, ("v_mps", "soc_pct", "temp_c")), **kw).fit(
        thermal.trajectories("train"), validation=thermal.trajectories("validation")
    )
    n = per_eq.n_samples_by_state_
    assert per_eq.n_excluded_ > 0
    assert n["v_mps"] == per_eq.n_samples_ == every.n_samples_by_state_["temp_c"]
    assert n["soc_pct"] == n["temp_c"] == n["v_mps"] + per_eq.n_excluded_
    # STLSQ solves each equation on its own: the speed row is the same fit
    np.testing.assert_allclose(per_eq.coef_[0], every.coef_[0], rtol=1e-10, atol=1e-14)
    assert not np.allclose(per_eq.coef_[2], every.coef_[2])
    with pytest.raises(IdentificationError, match="not learned states"):
        SINDyCEstimator(exclusion=Exclusion("v_mps", 2.0, ("s_m",)), **kw).fit(thermal.trajectories("train"))


def test_physics_on_the_general_model_drops_absent_variables():
    ds = generate_dataset("general", n_train=2, duration_s=400.0, seed=8)
    est = SINDyCEstimator(library="physics", thresholds=(1e-3,)).fit(
        ds.trajectories("train"), validation=ds.trajectories("validation")
    )
    extra = [n for n in est.feature_names_ if n in {f.name for f in PHYSICS_FEATURES}]
    assert extra == [
        "(f_acc_n v_mps)^2",
        "(f_brake_n v_mps)^2",
        "(f_acc_n v_mps)^2 soc_pct",
        "(f_brake_n v_mps)^2 soc_pct",
    ]
    with pytest.raises(IdentificationError, match="inputs_linear=False"):
        SINDyCEstimator(library="physics", inputs_linear=True).fit(ds.trajectories("train"))
