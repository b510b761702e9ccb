"""SINDyC estimator, surrogate export/load, rollouts, baselines and bad input."""

import json

import numpy as np
import pytest
from scipy.linalg import expm
from sklearn.base import clone

from sindyc_ev.errors import SystemDefinitionError
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.params import EVParams
from sindyc_ev.ev.roles import VehicleSignals, battery_energy_wh
from sindyc_ev.identification import (
    DMDcBaseline,
    IdentificationError,
    JacobianBaseline,
    SINDyCEstimator,
    Surrogate,
    evaluate,
    generate_dataset,
    load_dataset,
    load_surrogate,
    make_trajectory,
    rollout,
    save_dataset,
    save_surrogate,
    stepper,
)
from sindyc_ev.identification.export import SCHEMA_VERSION, surrogate_to_dict
from sindyc_ev.signals import am_prbs, excite
from sindyc_ev.system import rk4


@pytest.fixture(scope="module")
def dataset():
    return generate_dataset("general", n_train=2, duration_s=500.0, seed=3)


@pytest.fixture(scope="module")
def poly2(dataset):
    return SINDyCEstimator(library="poly2").fit(
        dataset.trajectories("train"), validation=dataset.trajectories("validation")
    )


# -- a linear test system with the general model's names ----------------------------------
A_TRUE = np.array([[-0.01, 0.0], [-2e-4, -1e-3]])  # (v, soc)
B_TRUE = np.array([[4.5e-4, -4.0e-4], [-3e-6, 2e-6]])  # (f_acc, f_brake)
C_TRUE = np.array([0.05, 0.06])


def _linear_data(n=600, seed=0, dt=1.0):
    r = 0.5 * am_prbs(n, min_dwell=2, seed=seed) + 0.2 * am_prbs(n, min_dwell=5, seed=seed + 9)
    u = np.column_stack([np.maximum(r, 0), np.maximum(-r, 0)]) * 15000.0
    big = np.zeros((5, 5))
    big[:2, :2], big[:2, 2:4], big[:2, 4] = A_TRUE, B_TRUE, C_TRUE
    phi = expm(big * dt)
    x = np.empty((n, 2))
    x[0] = [10.0, 80.0]
    for k in range(n - 1):
        x[k + 1] = phi[:2, :2] @ x[k] + phi[:2, 2:4] @ u[k] + phi[:2, 4]
    s = np.concatenate([[0.0], np.cumsum(x[:-1, 0] * dt)])
    t = np.arange(n) * dt
    return make_trajectory(t, np.column_stack([s, x]), u, model_name="general"), phi


def test_linear_fit_recovers_exact_discrete_coefficients():
    traj, phi = _linear_data()
    est = SINDyCEstimator(library="linear", kind="discrete", thresholds=(0.0,), exclusion=None)
    est.fit([traj], params=EVParams())
    disc = est.surrogate_.linear_matrices()["discrete"]
    np.testing.assert_allclose(disc["A"][1:, 1:], phi[:2, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(disc["B"][1:], phi[:2, 2:4], rtol=1e-7, atol=1e-13)
    np.testing.assert_allclose(disc["c"][1:], phi[:2, 4], rtol=1e-7, atol=1e-10)


def test_linear_fit_recovers_continuous_coefficients():
    traj, _ = _linear_data()
    est = SINDyCEstimator(library="linear", kind="continuous", thresholds=(0.0,), exclusion=None).fit([traj])
    cont = est.surrogate_.linear_matrices()["continuous"]
    # midpoint pairing is second-order in dt: relative error ~ (|λ| dt)² / 12
    np.testing.assert_allclose(cont["A"][1:, 1:], A_TRUE, rtol=0, atol=1e-6)
    np.testing.assert_allclose(cont["B"][1:], B_TRUE, rtol=1e-4)
    np.testing.assert_allclose(cont["c"][1:], C_TRUE, rtol=1e-4)
    assert cont["A"][0, 1] == 1.0  # known kinematics ds/dt = v
    # ZOH discretisation of the continuous model matches the exact one
    disc = est.surrogate_.linear_matrices()["discrete"]
    np.testing.assert_allclose(disc["B"][1:], expm(np.block([[A_TRUE, B_TRUE], [np.zeros((2, 4))]]))[:2, 2:], rtol=1e-4)


def test_clone_and_hyperparameters(poly2):
    c = clone(poly2)
    assert c.get_params() == poly2.get_params()
    assert not hasattr(c, "surrogate_") and hasattr(poly2, "surrogate_")
    assert SINDyCEstimator(library="poly3", alpha=1e-5).get_params()["alpha"] == 1e-5


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
@pytest.mark.parametrize("library", ["linear", "poly2", "poly3", "physics"])
def test_reloaded_surrogate_reproduces_pysindy_predict(dataset, tmp_path, kind, library):
    est = SINDyCEstimator(library=library, kind=kind, thresholds=(0.0, 0.01)).fit(
        dataset.trajectories("train"), validation=dataset.trajectories("validation")
    )
    path = save_surrogate(est, tmp_path / "s.json")
    sur = load_surrogate(path)
    tr = dataset.trajectories("test")[0]
    x, u = tr.states, tr.inputs  # full states: the one convention of every surrogate method
    ref = np.asarray(est.model_.predict(est.scale_states(x), u=est.scale_inputs(u)))
    np.testing.assert_allclose(sur.predict_scaled(x, u), ref, rtol=0, atol=1e-10 * max(1, np.abs(ref).max()))
    np.testing.assert_allclose(est.predict(x, u), ref * est.y_scale_, rtol=1e-12)
    if kind == "continuous":
        np.testing.assert_allclose(sur.rhs(x, u)[:, 1:], ref * est.y_scale_, rtol=1e-10, atol=1e-14)
        np.testing.assert_array_equal(sur.rhs(x, u)[:, 0], x[:, 1])  # ds/dt = v
    else:
        np.testing.assert_allclose(sur.step(x, u)[:, 2:], x[:, 2:] + (ref * est.y_scale_)[:, 1:], rtol=1e-12)
    # the JSON loads without pysindy: plain lists only
    data = json.loads(path.read_text())
    assert data["schema_version"] == SCHEMA_VERSION and data["model_name"] == "general"
    assert data["params"] == EVParams().to_dict() == data["system"]["params"]
    assert data["system"]["source"] == "registry" and data["kinematics"] == {"s_m": "v_mps"}
    assert (data["linear"] is not None) == (library == "linear")


def test_surrogate_has_the_evmodel_interface(poly2):
    sur = poly2.surrogate_
    true = make_model("general")
    assert sur.state_names == true.state_names and sur.input_names == true.input_names
    assert sur.learned_state_names == ("v_mps", "soc_pct")
    assert (sur.n_states, sur.n_inputs, VehicleSignals.of(sur).has_temperature) == (3, 2, False)
    np.testing.assert_array_equal(sur.default_x0(80.0), true.default_x0(80.0))
    x = np.array([100.0, 15.0, 70.0])
    u = np.array([1200.0, 0.0])
    xdot = np.asarray(sur.casadi_rhs(x, u)).ravel()
    np.testing.assert_allclose(xdot, sur.rhs(x, u), rtol=1e-12)
    assert xdot[0] == 15.0
    # the surrogate is close to the true model
    np.testing.assert_allclose(xdot[1:], true.rhs(x, u)[1:], rtol=0.02, atol=1e-4)
    a, b, c = sur.linearize(x, u)
    h = 1e-4
    fd = np.column_stack([(sur.rhs(x + h * e, u) - sur.rhs(x - h * e, u)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(a, fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(a @ x + b @ u + c, xdot, rtol=1e-10)
    xn = np.asarray(sur.casadi_step(x, u)).ravel()
    np.testing.assert_allclose(xn, sur.step(x, u), rtol=1e-12)
    states = np.array([[0, 10, 80.0], [10, 10, 79.9]])
    assert not hasattr(sur, "battery_energy_wh")  # an EV idea: the EV layer asks the identified system
    assert battery_energy_wh(sur, states) == true.battery_energy_wh(states)
    with pytest.raises(SystemDefinitionError, match="defines no battery energy"):
        battery_energy_wh(object(), states)


def test_rk4_and_rollout_match_matrix_exponential():
    a = np.array([[-0.1, 0.02], [0.0, -0.05]])
    b = np.array([[1.0], [0.5]])
    lin_rhs = lambda x, u: x @ a.T + u @ b.T  # noqa: E731
    x0 = np.array([[1.0, -1.0]])
    u = np.array([[0.3]])
    big = np.zeros((3, 3))
    big[:2, :2], big[:2, 2:] = a, b
    exact = expm(big * 1.0)[:2] @ np.array([1.0, -1.0, 0.3])
    np.testing.assert_allclose(rk4(lin_rhs, x0, u, 0.25, 4)[0], exact, rtol=1e-8)

    class P:
        kind, dt_s, substeps, learned_state_names = "continuous", 1.0, 4, ("a", "b")
        rhs = staticmethod(lin_rhs)

    out = rollout(stepper(P), np.array([1.0, -1.0]), np.full((5, 1), 0.3))
    assert out.shape == (6, 2)
    np.testing.assert_allclose(out[1], exact, rtol=1e-8)


def test_polynomial_beats_baselines_on_windows(dataset, poly2):
    model = make_model("general")
    res = {
        name: evaluate(p, dataset.test, full=False)["pooled"]["window"]
        for name, p in [
            ("sindyc", poly2.surrogate_),
            ("jacobian", JacobianBaseline(model)),
            ("dmdc", DMDcBaseline().fit(dataset.trajectories("train"), model)),
        ]
    }
    for state in ("v_mps", "soc_pct"):
        assert res["sindyc"][state]["nrmse"] < 0.01
        assert res["sindyc"][state]["nrmse"] < res["jacobian"][state]["nrmse"]
        assert res["sindyc"][state]["nrmse"] < res["dmdc"][state]["nrmse"]
    assert poly2.sweep_ and len(poly2.sweep_) == 10


def test_dataset_roundtrip(dataset, tmp_path):
    save_dataset(dataset, tmp_path / "ds")
    back = load_dataset(tmp_path / "ds")
    assert [n for n, _ in back.train] == [n for n, _ in dataset.train]
    assert [n for n, _ in back.test][-1] == "test_ftp75"
    np.testing.assert_allclose(back.train[0][1].states, dataset.train[0][1].states, rtol=1e-9)
    assert back.params == dataset.params and back.metadata["seed"] == 3


# -- bad input --------------------------------------------------------------------------
def _with(tr, states=None, inputs=None):
    from sindyc_ev.simulation import Trajectory

    return Trajectory(
        tr.model_name,
        tr.state_names,
        tr.input_names,
        tr.time_s,
        tr.states if states is None else states,
        tr.inputs if inputs is None else inputs,
        tr.metadata,
    )


def test_nan_in_data_is_rejected(dataset):
    tr = dataset.trajectories("train")[0]
    x = tr.states.copy()
    x[17, 2] = np.nan
    with pytest.raises(IdentificationError, match="NaN or inf.*sample 17"):
        SINDyCEstimator().fit([_with(tr, states=x)])
    u = tr.inputs.copy()
    u[3, 0] = np.inf
    with pytest.raises(IdentificationError, match="NaN or inf"):
        SINDyCEstimator().fit([_with(tr, inputs=u)])


def test_too_few_samples(dataset):
    tr = dataset.trajectories("train")[0]
    from sindyc_ev.simulation import Trajectory

    short = Trajectory(
        tr.model_name, tr.state_names, tr.input_names, tr.time_s[:30], tr.states[:30] + [0, 5, 0], tr.inputs[:30], {}
    )
    with pytest.raises(IdentificationError, match="too few"):
        SINDyCEstimator(library="poly3", exclusion=None).fit([short])


def test_unexcited_input_is_named(dataset):
    tr = dataset.trajectories("train")[0]
    u = tr.inputs.copy()
    u[:, 1] = 0.0
    with pytest.raises(IdentificationError, match="f_brake_n.*am_prbs"):
        SINDyCEstimator().fit([_with(tr, inputs=u)])


def test_rank_deficient_library_names_the_weak_input():
    # a two-level PRBS force: F_acc takes values {0, a} only, so F_acc² = a·F_acc
    model = make_model("general")
    tr = excite(model, "prbs", duration_s=400, seed=2, amplitude=0.4)
    with pytest.raises(IdentificationError, match="rank-deficient.*f_acc_n"):
        SINDyCEstimator(library="poly2").fit([tr])


def test_all_zero_fit_in_raw_si_units(dataset):
    with pytest.raises(IdentificationError, match="raw SI"):
        SINDyCEstimator(library="linear", scale=False, thresholds=(0.05, 0.1)).fit(dataset.trajectories("train"))


def test_bad_hyperparameters(dataset):
    with pytest.raises(IdentificationError, match="library"):
        SINDyCEstimator(library="poly9").fit(dataset.trajectories("train"))
    with pytest.raises(IdentificationError, match="dt_s"):
        SINDyCEstimator(dt_s=0.5).fit(dataset.trajectories("train"))


def test_bad_surrogate_files(poly2, tmp_path):
    good = surrogate_to_dict(poly2.surrogate_)
    cases = {
        "schema": dict(good, schema="something-else"),
        "schema_version": dict(good, schema_version=99),
        "missing": {k: v for k, v in good.items() if k != "coefficients"},
        "must have shape": dict(good, coefficients=[[1.0, 2.0]]),
    }
    for match, data in cases.items():
        p = tmp_path / f"{match.replace(' ', '_')}.json"
        p.write_text(json.dumps(data))
        with pytest.raises(IdentificationError, match=match):
            load_surrogate(p)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(IdentificationError, match="not valid JSON"):
        load_surrogate(tmp_path / "bad.json")
    with pytest.raises(IdentificationError, match="no such"):
        load_surrogate(tmp_path / "absent.json")


def test_discrete_surrogate_rhs_is_the_secant_of_its_step(dataset):
    est = SINDyCEstimator(library="linear", kind="discrete", thresholds=(0.0,)).fit(dataset.trajectories("train"))
    sur = est.surrogate_
    assert isinstance(sur, Surrogate)
    x, u = np.array([10.0, 12.0, 80.0]), np.array([900.0, 0.0])
    np.testing.assert_allclose(sur.rhs(x, u), (sur.step(x, u) - x) / sur.dt_s, rtol=1e-12)
    with pytest.raises(ValueError, match="3 columns"):
        sur.rhs(np.zeros(2), np.zeros(2))


def test_kinematics_can_be_learned():
    traj, phi = _linear_data()
    est = SINDyCEstimator(
        library="linear", kind="discrete", thresholds=(0.0,), exclusion=None, known_kinematics=False
    ).fit([traj])
    sur = est.surrogate_
    assert sur.learned_state_names == ("s_m", "v_mps", "soc_pct") and not sur.known_kinematics
    disc = sur.linear_matrices()["discrete"]
    # the data were made with s[k+1] = s[k] + dt·v[k]
    np.testing.assert_allclose(disc["A"][0], [1.0, 1.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(disc["A"][1:, 1:], phi[:2, :2], atol=1e-9)
    x, u = traj.states[5], traj.inputs[5]
    np.testing.assert_allclose(np.asarray(sur.casadi_step(x, u)).ravel(), sur.step(x, u), rtol=1e-12)


def test_the_compiled_free_run_of_an_ev_surrogate_is_the_numpy_one(poly2, dataset):
    """Known kinematics (ds/dt = v), the standstill bound v >= 0 and a 500-step record: the compiled
    loop (identification.rollout.Stepper) and the numpy loop give the same free run."""
    sur = poly2.surrogate_
    assert sur.kinematics and sur.enforced_bounds
    tr = dataset.trajectories("test")[0]
    x0, u = np.asarray(tr.states[0], float), np.asarray(tr.inputs[:-1], float)
    step = stepper(sur)
    assert step.compilable and u.shape[0] >= 200
    got = rollout(step, x0, u)
    ref = rollout(lambda x, uk: step(x, uk), x0, u)  # a plain function: the numpy loop
    assert np.all(np.isfinite(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
