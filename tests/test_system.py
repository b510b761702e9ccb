"""The system protocol: System, Layout, sindyc_ev.smath, registries, the one state convention, loaders."""

import argparse

import casadi as ca
import numpy as np
import pysindy as ps
import pytest

from sindyc_ev import System
from sindyc_ev import smath as sm
from sindyc_ev.errors import MissingFileError, SindycEvError, SystemDefinitionError, UsageError
from sindyc_ev.identification import SINDyCEstimator, generate_dataset
from sindyc_ev.system import Layout
from sindyc_ev.systems import SYSTEMS, load_system, make_system


def duffing_rhs(x, u, p):
    return [x[1], -p["k"] * x[0] - p["c"] * x[1] - p["a"] * x[0] ** 3 + u[0]]


def make_duffing(**kw):
    return System(
        "duffing",
        states=[("x_m", "m"), ("v_mps", "m/s")],
        inputs=[("f_n", "N")],
        rhs=duffing_rhs,
        params={"k": 1.0, "c": 0.2, "a": 0.5},
        input_bounds={"f_n": (-2.0, 2.0)},
        state_bounds={"x_m": (-3.0, 3.0)},
        x0=[0.0, 0.0],
        **kw,
    )


# -- System -----------------------------------------------------------------------------------------
def test_numpy_and_casadi_agree_and_broadcast():
    sys_ = make_duffing()
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(50, 2)), rng.normal(size=(50, 1))
    f = sys_.rhs(x, u)
    fc = np.array([np.asarray(sys_.casadi_rhs(a, b)).ravel() for a, b in zip(x, u)])
    np.testing.assert_allclose(f, fc, rtol=1e-12, atol=1e-14)
    # hand-written values, and broadcasting of one input over many states
    np.testing.assert_allclose(sys_.rhs(np.array([1.0, 2.0]), np.array([0.5])), [2.0, -1.0 - 0.4 - 0.5 + 0.5])
    assert sys_.rhs(x, np.zeros(1)).shape == (50, 2)
    xn = sys_.step(x, u, dt_s=0.1, substeps=4)
    xc = np.array([np.asarray(sys_.casadi_stepper(0.1, 4)(a, b)).ravel() for a, b in zip(x, u)])
    np.testing.assert_allclose(xn, xc, rtol=1e-12, atol=1e-14)


def test_linearize_is_the_exact_jacobian():
    sys_ = make_duffing()
    a, b, c = sys_.linearize([1.0, 0.5], [0.3])
    np.testing.assert_allclose(a, [[0.0, 1.0], [-1.0 - 1.5, -0.2]], rtol=1e-12)
    np.testing.assert_allclose(b, [[0.0], [1.0]])
    np.testing.assert_allclose(a @ [1.0, 0.5] + b @ [0.3] + c, sys_.rhs([1.0, 0.5], [0.3]), rtol=1e-12)


def test_layout_reaches_signals_by_name():
    sys_ = make_duffing()
    assert sys_.states.v_mps == 1 and sys_.states["x_m"] == 0 and sys_.inputs.f_n == 0
    assert sys_.states.resolve("v") == "v_mps" and sys_.states.unit("x_m") == "m"
    with pytest.raises(SystemDefinitionError, match="no signal 'speed'"):
        sys_.states.index("speed")
    lay = Layout(["v_mps", "v_max"])  # two stems 'v': ambiguous
    with pytest.raises(SystemDefinitionError, match="ambiguous"):
        lay.resolve("v")


def test_math_dispatches_on_its_arguments():
    x = ca.SX.sym("x")
    assert isinstance(sm.sin(x), ca.SX) and isinstance(sm.fmax(x, 0.0), ca.SX)
    assert sm.if_else(np.array([1.0, -1.0]) > 0, 1.0, 2.0).tolist() == [1.0, 2.0]
    f = ca.Function("f", [x], [sm.if_else(x > 0, sm.sqrt(x), -x)])
    assert float(f(4.0)) == 2.0 and float(f(-3.0)) == 3.0
    for fn in (sm.sin, sm.cos, sm.exp, sm.tanh, sm.fabs):
        assert float(ca.Function("g", [x], [fn(x)])(0.3)) == pytest.approx(float(fn(0.3)), rel=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(states=[("x m", "m")]), "identifier"),
        (dict(states=[("x_m", "m"), ("x_m", "m")]), "unique"),
        (dict(states="x_m"), "list of"),
        (dict(inputs=[("x_m", "m")]), "both as state and as input"),
        (dict(state_bounds={"y": (0, 1)}), "not one of"),
        (dict(state_bounds={"x_m": (1, 0)}), "lower < upper"),
        (dict(x0=[0.0]), "x0 must be 2"),
        (dict(kinematics={"x_m": "speed"}), "kinematics"),
        (dict(rhs=lambda x, u, p: [x[1]]), "returns 1 values for 2 states"),
        (dict(rhs=lambda x, u, p: [x[1], x[9]]), "fails at x0"),
        (dict(rhs=lambda x, u, p: [x[1], np.log(x[0] - 1.0)]), "not finite"),
    ],
)
def test_bad_definitions_are_clear_errors(kwargs, match):
    base = dict(
        name="d",
        states=[("x_m", "m"), ("v_mps", "m/s")],
        inputs=[("f_n", "N")],
        rhs=duffing_rhs,
        params={"k": 1.0, "c": 0.2, "a": 0.5},
    )
    base.update(kwargs)
    with pytest.raises(SystemDefinitionError, match=match):
        System(**base)


def test_python_if_on_a_symbol_is_explained():
    def rhs(x, u, p):
        return [x[1], -x[0] if x[0] > 0 else x[0]]  # fine on numbers, not on CasADi symbols

    sys_ = System("branchy", [("x_m", "m"), ("v_mps", "m/s")], [("f_n", "N")], rhs, x0=[0.5, 0.0])
    with pytest.raises(SystemDefinitionError, match="sindyc_ev.smath"):
        sys_.casadi_rhs  # noqa: B018 - the property raises


def test_errors_share_one_base_with_the_builtin_mixins():
    sys_ = make_duffing()
    with pytest.raises(SindycEvError):
        sys_.rhs(np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError):
        sys_.rhs(np.zeros(3), np.zeros(1))


# -- registries --------------------------------------------------------------------------------------
def test_registries_feed_the_command_line_choices():
    from sindyc_ev.cli import build_parser
    from sindyc_ev.cli.listing import registries

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))

    def choices(cmd, flag):
        act = next(a for a in sub.choices[cmd]._actions if flag in a.option_strings)
        return tuple(act.choices)

    regs = registries()
    # identify --library takes a spec (BASE[+fourierN][+features]); every registered name is one
    library = next(a for a in sub.choices["identify"]._actions if "--library" in a.option_strings)
    assert all(library.type(name) == name for name in regs["libraries"].names())
    assert choices("mpc", "--controller") == regs["controllers"].names()
    assert choices("plan", "--model") == regs["systems"].names("vehicle")
    assert choices("identify-data", "--model") == regs["systems"].names()
    # every registered controller; one that cannot run on the tracking cost is refused with the reason
    assert choices("track", "--controller") == regs["controllers"].names()


def test_docs_name_every_registered_variant():
    from pathlib import Path

    from sindyc_ev.cli.listing import registries

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text(encoding="utf-8") + (root / "docs" / "systems.md").read_text(encoding="utf-8")
    for kind, reg in registries().items():
        for name in reg.names():
            assert f"`{name}`" in text, f"{kind} {name!r} is not documented in README.md or docs/systems.md"


def test_make_system_and_unknown_names():
    assert make_system("thermal_rbatt").name == "thermal-rbatt"
    with pytest.raises(UsageError, match="unknown system 'lv'; choose one of"):
        make_system("lv")
    assert SYSTEMS.get("pendulum").factory().kinematics == {"theta_rad": "omega_radps"}


# -- loading a user's system -------------------------------------------------------------------------
def test_load_system_from_a_file(tmp_path):
    f = tmp_path / "mine.py"
    f.write_text(
        "from sindyc_ev import System\n"
        "def rhs(x, u, p):\n    return [x[1], -x[0] + u[0]]\n"
        "osc = System('osc', [('x_m', 'm'), ('v_mps', 'm/s')], [('f_n', 'N')], rhs)\n"
        "def factory():\n    return osc\n"
        "not_a_system = 3\n"
    )
    assert load_system(f"{f}:osc").state_names == ("x_m", "v_mps")
    assert load_system(f"{f}:factory").name == "osc"
    with pytest.raises(SystemDefinitionError, match="defines no 'nope'; systems in it: osc"):
        load_system(f"{f}:nope")
    with pytest.raises(SystemDefinitionError, match="not a sindyc_ev.System"):
        load_system(f"{f}:not_a_system")
    with pytest.raises(MissingFileError, match="no such file"):
        load_system(f"{tmp_path / 'absent.py'}:osc")
    with pytest.raises(UsageError, match="FILE.py:NAME"):
        load_system(str(f))
    bad = tmp_path / "broken.py"
    bad.write_text("import not_a_module_anywhere\n")
    with pytest.raises(SystemDefinitionError, match="importing .* failed: ModuleNotFoundError"):
        load_system(f"{bad}:osc")


# -- the one state convention of every surrogate ----------------------------------------------------
def _check_convention(sur, x, u):
    f = sur.rhs(x, u)
    xn = sur.step(x, u)
    fc = np.array([np.asarray(sur.casadi_rhs(a, b)).ravel() for a, b in zip(x, u)])
    xc = np.array([np.asarray(sur.casadi_step(a, b)).ravel() for a, b in zip(x, u)])
    assert f.shape == xn.shape == x.shape and tuple(sur.state_names) == tuple(sur.states.names)
    scale = np.abs(x).max() / sur.dt_s if sur.kind == "discrete" else 0.0
    np.testing.assert_allclose(fc, f, rtol=1e-12, atol=1e-14 + 1e-13 * scale)
    np.testing.assert_allclose(xc, xn, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def ev_data():
    return {
        m: generate_dataset(m, n_train=2, duration_s=400.0, seed=11, test_cycle=None)
        for m in ("general", "thermal-rbatt")
    }


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
@pytest.mark.parametrize("library", ["linear", "poly2", "physics"])
@pytest.mark.parametrize("model", ["general", "thermal-rbatt"])
def test_every_ev_surrogate_keeps_one_state_convention(ev_data, model, library, kind):
    ds = ev_data[model]
    sur = (
        SINDyCEstimator(library=library, kind=kind, thresholds=(1e-3,))
        .fit(ds.trajectories("train"), validation=ds.trajectories("validation"))
        .surrogate_
    )
    assert sur.state_names == make_system(model).state_names and sur.learned_state_names[0] == "v_mps"
    tr = ds.trajectories("validation")[1]
    _check_convention(sur, tr.states[::37], tr.inputs[::37])


def test_user_systems_and_other_libraries_keep_one_state_convention():
    duff = make_duffing()
    ds = generate_dataset(duff, n_train=2, duration_s=60.0, dt_s=0.1)
    sur = (
        SINDyCEstimator(library="poly3", dt_s=0.1, window_s=5.0)
        .fit(ds.trajectories("train"), validation=ds.trajectories("validation"))
        .surrogate_
    )
    assert sur.learned_state_names == ("x_m", "v_mps")  # no kinematics declared: both learned
    _check_convention(sur, ds.train[0][1].states[::50], ds.train[0][1].inputs[::50])
    pend = make_system("pendulum")
    ds = generate_dataset(pend, n_train=2, duration_s=60.0, dt_s=0.05, amplitude=0.4)
    lib = ps.PolynomialLibrary(degree=1) + ps.FourierLibrary(n_frequencies=1)
    est = SINDyCEstimator(library=lib, dt_s=0.05, window_s=2.0).fit(
        ds.trajectories("train"), validation=ds.trajectories("validation")
    )
    sur = est.surrogate_
    assert sur.learned_state_names == ("omega_radps",) and sur.library_state_names == ("theta_rad", "omega_radps")
    _check_convention(sur, ds.train[0][1].states[::40], ds.train[0][1].inputs[::40])
    # the Fourier library holds the pendulum exactly: -g/L sin(theta), -c omega, torque/(m L^2)
    coef = dict(zip(est.feature_names_, est.coef_[0] * est.y_scale_[0]))
    assert coef["sin(1 theta_rad)"] == pytest.approx(-9.81, rel=0.01)
    assert coef["omega_radps"] == pytest.approx(-0.5, rel=0.01) and coef["torque_nm"] == pytest.approx(1.0, rel=0.01)


def test_estimator_takes_plain_arrays_as_pysindy_does():
    duff = make_duffing()
    ds = generate_dataset(duff, n_train=2, duration_s=60.0, dt_s=0.1)
    xs = [tr.states for tr in ds.trajectories("train")]
    us = [tr.inputs for tr in ds.trajectories("train")]
    est = SINDyCEstimator(library="poly3", dt_s=0.1, window_s=5.0).fit(
        xs, u=us, t=0.1, feature_names=["x_m", "v_mps", "f_n"]
    )
    ref = SINDyCEstimator(library="poly3", dt_s=0.1, window_s=5.0).fit(ds.trajectories("train"), system=duff)
    np.testing.assert_allclose(est.coef_, ref.coef_, rtol=1e-12, atol=1e-15)
    assert est.surrogate_.state_names == ("x_m", "v_mps") and est.system_.name == "data"
    with pytest.raises(SindycEvError, match="needs the inputs"):
        SINDyCEstimator().fit(xs, t=0.1)
