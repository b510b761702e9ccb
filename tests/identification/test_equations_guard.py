"""Surrogate equations in physical units, the validation guard of `identify`, the training envelope."""

import json
import re
import warnings

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.cli.identify import check_validation, validation_errors
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.data import small_dataset_path
from sindyc_ev.ev.drive import run_closed_loop
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road
from sindyc_ev.identification import IdentificationError, SINDyCEstimator, Surrogate, load_dataset, load_surrogate
from sindyc_ev.identification.export import surrogate_from_dict, surrogate_to_dict
from sindyc_ev.identification.features import FeatureSpec
from sindyc_ev.identification.surrogate import training_envelope
from sindyc_ev.simulation import Trajectory

SMALL = small_dataset_path()

# the general model's parameters (EVParams defaults, the shipped dataset's), by hand
M_KG, INERTIA, RHO, AREA, CD, CR, G = 2063.0, 1.08, 1.293, 2.22, 0.23, 0.011, 9.81
M_E = INERTIA * M_KG


@pytest.fixture(scope="module")
def small():
    return load_dataset(SMALL)


def _fit(ds, **kw):
    return (
        SINDyCEstimator(dt_s=ds.dt_s, **kw)
        .fit(ds.trajectories("train"), validation=ds.trajectories("validation"), system=ds.system)
        .surrogate_
    )


@pytest.fixture(scope="module")
def poly2(small):
    return _fit(small, library="poly2")


def _coefficient(terms, monomial):
    hits = [c for c, m in terms if m == monomial]
    assert len(hits) == 1, (monomial, terms)
    return hits[0]


def test_the_dataset_has_the_parameters_used_by_hand(small):
    veh = small.system.params.vehicle
    assert (
        veh.mass_kg,
        veh.inertia_factor,
        veh.air_density_kgpm3,
        veh.frontal_area_m2,
        veh.drag_coeff,
        veh.rolling_coeff,
        veh.gravity_mps2,
    ) == (M_KG, INERTIA, RHO, AREA, CD, CR, G)


def test_speed_equation_reproduces_the_physical_coefficients(small, poly2):
    v = poly2.equation_terms()["v_mps"]
    expected = {
        ("f_acc_n", 1): 1.0 / M_E,  # traction / effective mass
        ("f_brake_n", 1): -1.0 / M_E,  # the brake (tanh(v/0.5) = 1 above 2 m/s)
        ("v_mps", 2): -0.5 * RHO * AREA * CD / M_E,  # aerodynamic drag
        None: -CR * G / INERTIA,
    }  # rolling resistance (standstill pairs excluded)
    for key, want in expected.items():
        got = _coefficient(v, {} if key is None else {key[0]: key[1]})
        assert got == pytest.approx(want, rel=0.01), (key, got, want)
    # what is left (the centring's lower-order terms, any spurious term) changes dv/dt by less than
    # 1 % of the rolling resistance anywhere in the training data
    known = [{"f_acc_n": 1}, {"f_brake_n": 1}, {"v_mps": 2}, {}]
    rest = [(c, m) for c, m in v if m not in known]
    for tr in small.trajectories("train"):
        env = dict(zip(tr.state_names, tr.states.T)) | dict(zip(tr.input_names, tr.inputs.T))
        assert np.max(np.abs(_evaluate_terms(rest, env))) < 0.01 * CR * G / INERTIA


def test_equations_text_units_and_kinematics(poly2):
    eqs = poly2.equations()
    assert eqs[0] == "ds_m/dt = v_mps   (known kinematics)"
    assert eqs[1].startswith("dv_mps/dt = ") and eqs[1].endswith("[m/s/s]")
    assert "0.0004488*f_acc_n" in eqs[1] and "- 0.0001481*v_mps^2" in eqs[1]
    assert eqs[2].startswith("dsoc_pct/dt = ") and eqs[2].endswith("[%/s]")
    assert set(poly2.equation_terms()) == {"v_mps", "soc_pct"}


def _points(sur, n=200, seed=1):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(0, 1e4, n), rng.uniform(0.0, 40.0, n), rng.uniform(20.0, 95.0, n)])
    u = np.column_stack([rng.uniform(0, 15000, n), rng.uniform(0, 15000, n)])
    return x, u


def _evaluate_terms(terms, env):
    out = 0.0
    for c, mono in terms:
        term = c
        for name, p in mono.items():
            value = env[name] if name in env else eval(name, {"sin": np.sin, "cos": np.cos}, env)  # noqa: S307
            term = term * value**p
        out = out + term
    return out


def _learned_map(sur, x, u):
    """What the learned equations give: the rate (continuous) or the increment (discrete; before
    ``step`` projects onto v >= 0), on the full state."""
    if sur.kind == "continuous":
        return sur.rhs(x, u)
    out = np.full(x.shape, np.nan)
    out[:, [sur.state_names.index(n) for n in sur.learned_state_names]] = sur.predict_scaled(x, u) * sur.y_scale
    step = sur.step(x, u) - x
    kept = step[:, 1] + x[:, 1] > 0  # where no projection happened, the step is the increment
    np.testing.assert_allclose(step[kept][:, 1:], out[kept][:, 1:], rtol=1e-12, atol=1e-12)
    return out


@pytest.mark.parametrize(
    "library,kind", [("poly2", "continuous"), ("poly2", "discrete"), ("physics", "continuous"), ("poly3", "continuous")]
)
def test_unscaled_equations_evaluate_to_the_surrogate(small, poly2, library, kind):
    sur = poly2 if (library, kind) == ("poly2", "continuous") else _fit(small, library=library, kind=kind)
    x, u = _points(sur)
    env = dict(zip(sur.state_names, x.T)) | dict(zip(sur.input_names, u.T))
    want = _learned_map(sur, x, u)
    for state, terms in sur.equation_terms().items():
        i = sur.state_names.index(state)
        scale = np.max(np.abs(want[:, i]))
        np.testing.assert_allclose(_evaluate_terms(terms, env), want[:, i], rtol=0, atol=1e-10 * scale)
    # the text too: at full precision, '^' read as '**', it evaluates to the same numbers
    for line in sur.equations(precision=17):
        lhs, rhs = line.split(" = ", 1)
        state = re.match(r"d?(\w+?)(/dt|\[k\+1\])", lhs).group(1)
        if "known kinematics" in rhs:
            continue
        got = eval(rhs.split("   [")[0].replace("^", "**"), {}, env)  # noqa: S307
        i = sur.state_names.index(state)
        np.testing.assert_allclose(got, want[:, i], rtol=0, atol=1e-10 * np.max(np.abs(want[:, i])))


def test_fourier_factors_stay_named_functions_of_raw_variables():
    # one state z (centre 3, scale 2), one input w (scale 4): features 1, (q_z + 0.5)^2 q_w, sin(2 q_z) cos(q_w)
    spec = FeatureSpec(
        np.array([[0, 0], [2, 1], [0, 0]]),
        np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0]]),
        np.array([[0, 0], [0, 0], [2, 0]]),
        np.array([[0, 0], [0, 0], [0, 1]]),
    )
    sur = Surrogate(
        kind="continuous",
        dt_s=0.1,
        state_names=["z"],
        input_names=["w"],
        learned_state_names=["z"],
        library_state_names=["z"],
        features=spec,
        coef=[[0.3, -1.5, 0.7]],
        x_center=[3.0],
        x_scale=[2.0],
        u_scale=[4.0],
        y_scale=[5.0],
        library="custom",
    )
    terms = sur.equation_terms()["z"]
    names = {n for _, m in terms for n in m}
    assert {"sin(z - 3)", "cos(0.25*w)"} <= names  # sin(2 (z - 3)/2), cos(w/4)
    # (q_z + 0.5)^2 q_w = ((z - 2)/2)^2 w/4: the w z^2 coefficient is 5 * -1.5 / 16
    assert _coefficient(terms, {"z": 2, "w": 1}) == pytest.approx(5 * -1.5 / 16)
    rng = np.random.default_rng(0)
    x, u = rng.uniform(-5, 5, (50, 1)), rng.uniform(-8, 8, (50, 1))
    got = _evaluate_terms(terms, {"z": x[:, 0], "w": u[:, 0]})
    np.testing.assert_allclose(got, sur.rhs(x, u)[:, 0], rtol=1e-9, atol=1e-9)


# -- the guard of `identify` ------------------------------------------------------------------
def test_identify_on_absurd_noise_exits_1_naming_the_state(tmp_path, capsys):
    out = tmp_path / "id"
    # the midpoint pairs fit a model, which the guard refuses (the default's weak form finds none at all:
    # tests/cli/test_identify_derivative.py::test_no_valid_model_exits_1_and_writes_nothing)
    argv = ["identify", "--noise", "v_mps=5,soc_pct=2", "--quick", "--derivative", "midpoint", "--out", str(out)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    found = dict((k, float(v)) for k, v in re.findall(r"(v_mps|soc_pct) ([0-9.]+(?:e[+-]?\d+)?) %", err))
    assert found and all(v > 10.0 for v in found.values()), err
    assert "validation" in err and "--max-validation-nrmse" in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []  # nothing written, no partial folder


def _report(pooled, mean=None, headline=True):
    val = {"pooled": {"window": {k: {"nrmse": v} for k, v in pooled.items()}}}
    if mean is not None:
        val["mean"] = {"window": {k: {"nrmse": v, "rel_persistence": 0.5} for k, v in mean.items()}}
    rep = {"window_s": 20.0, "metrics": {"sindyc": {"validation": val}}}
    if headline:
        rep["headline"] = {"test": {"window": dict(pooled), "full": dict(pooled)}}
    return rep


def test_guard_reads_the_per_trajectory_mean_when_there_is_a_headline():
    rep = _report({"v_mps": 0.02, "soc_pct": 0.03}, mean={"v_mps": 0.02, "soc_pct": 0.25})
    assert validation_errors(rep)[0] == {"v_mps": 0.02, "soc_pct": 0.25}
    reason = check_validation(rep, 10.0)
    assert "soc_pct 25 %" in reason and "v_mps" not in reason.split("(")[0]
    assert check_validation(rep, 30.0) is None and check_validation(rep, float("inf")) is None
    # without a headline, or without the mean group: the pooled numbers
    assert (
        check_validation(_report({"v_mps": 0.02, "soc_pct": 0.03}, mean={"soc_pct": 0.25}, headline=False), 10.0)
        is None
    )
    assert check_validation(_report({"v_mps": 0.5, "soc_pct": 0.03}), 10.0).count("v_mps 50 %") == 1
    # a diverged model (inf) or a NaN fails unless the check is disabled
    assert check_validation(_report({"v_mps": float("inf")}), 10.0) is not None
    assert check_validation(_report({"v_mps": float("nan")}), 10.0) is not None
    assert check_validation(_report({"v_mps": float("inf")}), float("inf")) is None


@pytest.mark.parametrize("value", ["0", "-3", "nan", "ten"])
def test_bad_threshold_is_a_usage_error(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["identify", "--quick", "--max-validation-nrmse", value, "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "--max-validation-nrmse" in capsys.readouterr().err


def test_identify_writes_equations_and_envelope(tmp_path, capsys):
    out = tmp_path / "id"
    assert main(["identify", "--data", str(SMALL), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("identify: ") and lines[1] == "  ds_m/dt = v_mps   (known kinematics)"
    assert lines[2].startswith("  dv_mps/dt = ") and lines[-1].startswith("wrote ")
    rep = json.loads((out / "validation.json").read_text())
    assert [f"  {e}" for e in rep["equations"]] == lines[1:4]
    terms = rep["equation_terms"]
    assert set(terms) == {"v_mps", "soc_pct"}
    acc = [c for c, m in terms["v_mps"] if m == {"f_acc_n": 1}]
    assert acc and acc[0] == pytest.approx(1.0 / M_E, rel=0.01)
    sur = load_surrogate(out / "surrogate.json")
    ds = load_dataset(SMALL)
    assert sur.envelope == training_envelope(ds.trajectories("train"))
    assert sur.equations() == rep["equations"]


# -- the training envelope ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def enveloped(small, poly2):
    sur = surrogate_from_dict(surrogate_to_dict(poly2))
    sur.set_envelope(training_envelope(small.trajectories("train")))
    return sur


def test_envelope_flags_far_points_not_the_training_data(small, enveloped):
    sur = enveloped
    for tr in small.trajectories("train"):
        assert not sur.outside_envelope(tr.states, tr.inputs, margin=0.0).any()
    (_, v_hi), (_, soc_hi) = sur.envelope["v_mps"], sur.envelope["soc_pct"]
    soc_lo = sur.envelope["soc_pct"][0]
    x = np.array([[0.0, 10.0, 0.5 * (soc_lo + soc_hi)]] * 6)
    u = np.zeros((6, 2))
    x[1, 1] = 80.0  # far too fast
    x[2, 2] = soc_hi + 0.05 * (soc_hi - soc_lo)  # within the 10 % margin
    x[3, 2] = soc_hi + 0.2 * (soc_hi - soc_lo)  # beyond it
    u[4, 0] = 40000.0  # a force never applied
    x[5, 0] = 1e7  # s_m is not in the equations: not flagged
    np.testing.assert_array_equal(sur.outside_envelope(x, u), [False, True, False, True, True, False])
    assert sur.outside_envelope(x[1], u[1]).shape == ()
    assert v_hi < 80.0


def test_envelope_round_trips_and_old_files_load_without_it(enveloped, tmp_path):
    data = surrogate_to_dict(enveloped)
    again = surrogate_from_dict(json.loads(json.dumps(data)))
    assert again.envelope == enveloped.envelope
    del data["training_envelope"]  # a file written before the envelope was stored
    old = surrogate_from_dict(data)
    assert old.envelope is None
    with pytest.raises(IdentificationError, match="no training envelope"):
        old.outside_envelope(np.zeros(3), np.zeros(2))
    with pytest.raises(IdentificationError, match="neither a state"):
        old.set_envelope({"speed": (0, 1)})


def test_step_and_rhs_stay_silent_outside_the_envelope(enveloped, capsys):
    x, u = np.array([0.0, 90.0, 99.0]), np.array([50000.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        enveloped.step(x, u)
        enveloped.rhs(x, u)
    assert capsys.readouterr() == ("", "")


class _Hold(Controller):
    """Applies one constant input."""

    name = "hold"

    def __init__(self, model, u):
        super().__init__(model, None)
        self.u = np.asarray(u, dtype=float)

    def _build(self):
        pass

    def _solve(self, x, t_s):
        return self.u.copy(), StepRecord(t_s, True, "ok", 1, 1e-5, np.tile(x, (2, 1)), np.tile(self.u, (1, 1)))


def _loop(model, soc_pct, u=(1500.0, 0.0), n=30):
    plant = make_model("general")
    cycle = load_cycle("udds").head(n)
    road = nominal_road(cycle)
    x = np.zeros((cycle.time_s.size, 3))
    x[:, 0], x[:, 1], x[:, 2] = cycle.distance_m, cycle.speed_mps, soc_pct
    plan = Trajectory(
        plant.name, plant.state_names, plant.input_names, cycle.time_s, x, np.zeros((cycle.time_s.size, 2))
    )
    return run_closed_loop(_Hold(model, u).setup(), plant, plan, road, progress=False)


def test_closed_loop_counts_steps_outside_the_envelope(enveloped):
    soc_lo, soc_hi = enveloped.envelope["soc_pct"]
    inside = _loop(enveloped, 0.5 * (soc_lo + soc_hi))
    m = inside.metrics
    traj = inside.trajectory
    expected = int(np.count_nonzero(enveloped.outside_envelope(traj.states[:-1], traj.inputs[:-1])))
    assert m["outside_training_envelope_steps"] == expected
    assert expected < m["steps"]  # from rest at a trained SOC, accelerating gently: mostly inside
    far = _loop(enveloped, 99.0)  # a SOC the surrogate never saw: every step
    assert far.metrics["outside_training_envelope_steps"] == far.metrics["steps"] == 30
    json.dumps(far.metrics)  # a plain int in the metrics file
    assert _loop(make_model("general"), 99.0).metrics["outside_training_envelope_steps"] is None
