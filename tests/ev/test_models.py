import casadi as ca
import numpy as np
import pytest

from sindyc_ev.ev.models import MODEL_NAMES, BatteryPowerError, make_model
from sindyc_ev.ev.params import BatteryParams, EVParams
from sindyc_ev.simulation import simulate


def _random_points(model, n, rng):
    cols = [rng.uniform(0, 2e4, n), rng.uniform(0, 50, n), rng.uniform(30, 100, n)]
    ins = [rng.uniform(0, 15000, n), rng.uniform(0, 15000, n)]
    if model.has_temperature:
        cols.append(rng.uniform(10, 40, n))
        ins.append(rng.uniform(0, 1000, n))
    return np.column_stack(cols), np.column_stack(ins)


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("reading", ["eq5", "simulink"])
def test_numpy_and_casadi_agree(name, reading):
    model = make_model(name, EVParams(power_reading=reading))
    x, u = _random_points(model, 400, np.random.default_rng(1))
    x[:20, 1] = 0.0  # standstill
    num = model.rhs(x, u)
    sym = np.array(model.casadi_rhs.map(x.shape[0])(x.T, u.T)).T
    scale = np.abs(sym).max(axis=0)
    assert np.all(np.abs(num - sym) <= 1e-12 * np.maximum(np.abs(sym), scale))
    # single-sample call has the single-sample shape
    assert model.rhs(x[0], u[0]).shape == (model.n_states,)
    aux_num = model.aux(x, u)
    aux_sym = model.casadi_aux.map(x.shape[0])(x.T, u.T)
    for k, a in zip(aux_num, aux_sym):
        np.testing.assert_allclose(aux_num[k], np.array(a).ravel(), rtol=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_linearize_matches_finite_differences(name):
    model = make_model(name)
    x0 = model.default_x0(70.0)
    x0[1] = 15.0
    u0 = np.array([1500.0, 0.0] + ([300.0] if model.has_temperature else []))
    a, b, c = model.linearize(x0, u0)
    np.testing.assert_allclose(a @ x0 + b @ u0 + c, model.rhs(x0, u0), rtol=1e-12, atol=1e-15)
    for j in range(model.n_states):
        h = 1e-4 * max(1.0, abs(x0[j]))
        e = np.zeros(model.n_states)
        e[j] = h
        fd = (model.rhs(x0 + e, u0) - model.rhs(x0 - e, u0)) / (2 * h)
        np.testing.assert_allclose(a[:, j], fd, rtol=1e-5, atol=1e-12)
    for j in range(model.n_inputs):
        h = 1e-2
        e = np.zeros(model.n_inputs)
        e[j] = h
        fd = (model.rhs(x0, u0 + e) - model.rhs(x0, u0 - e)) / (2 * h)
        np.testing.assert_allclose(b[:, j], fd, rtol=1e-5, atol=1e-14)


def test_traction_lowers_soc_and_regen_raises_it():
    model = make_model("general")
    x = np.array([0.0, 20.0, 80.0])
    assert model.rhs(x, [2000.0, 0.0])[2] < 0
    assert model.rhs(x, [0.0, 2000.0])[2] > 0
    # regeneration recovers less than traction costs at the same force and speed
    assert abs(model.rhs(x, [0.0, 2000.0])[2]) < abs(model.rhs(x, [2000.0, 0.0])[2])


@pytest.mark.parametrize("name", ["thermal", "thermal-rbatt"])
def test_cooling_lowers_soc_and_temperature(name):
    model = make_model(name)
    x = np.array([0.0, 20.0, 80.0, 30.0])
    off, on = model.rhs(x, [1000.0, 0.0, 0.0]), model.rhs(x, [1000.0, 0.0, 1000.0])
    assert on[2] < off[2] and on[3] < off[3]


@pytest.mark.parametrize("name", ["thermal", "thermal-rbatt"])
@pytest.mark.parametrize("temp_c", [15.0, 35.0])
def test_convection_moves_temperature_towards_ambient(name, temp_c):
    model = make_model(name)
    t_amb = model.params.thermal.ambient_temp_c
    xdot = model.rhs(np.array([0.0, 30.0, 80.0, temp_c]), np.zeros(3))  # no current: only convection
    assert np.sign(xdot[3]) == np.sign(t_amb - temp_c)
    faster = model.rhs(np.array([0.0, 45.0, 80.0, temp_c]), np.zeros(3))
    assert abs(faster[3]) > abs(xdot[3])  # h grows with speed


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_standstill_is_sound(name):
    model = make_model(name)
    x_rest = model.default_x0()
    u_brake = np.array([0.0, 15000.0] + ([0.0] if model.has_temperature else []))
    xdot = model.rhs(x_rest, u_brake)
    assert xdot[1] == 0.0  # braking and rolling resistance vanish at rest
    traj = simulate(model, np.arange(0.0, 101.0), x_rest, inputs=np.tile(u_brake, (100, 1)))
    assert traj["v_mps"].min() >= 0.0 and traj["s_m"].max() == 0.0
    # braking from speed stops the car and never reverses it
    x = x_rest.copy()
    x[1] = 10.0
    traj = simulate(model, np.arange(0.0, 61.0), x, inputs=np.tile(u_brake, (60, 1)))
    assert traj["v_mps"].min() >= 0.0 and traj["v_mps"][-1] < 1e-6


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_derivatives_finite_at_standstill(name):
    """The smooth forms (tanh, smoothed v^0.89) are twice differentiable at v = 0 for IPOPT."""
    model = make_model(name)
    x = ca.SX.sym("x", model.n_states)
    u = ca.SX.sym("u", model.n_inputs)
    f = model.casadi_rhs(x, u)
    hess = ca.Function("h", [x, u], [ca.hessian(ca.sum1(f), ca.vertcat(x, u))[0]])
    x0 = model.default_x0()
    u0 = np.array([100.0, 100.0] + ([100.0] if model.has_temperature else []))
    assert np.all(np.isfinite(np.array(hess(x0, u0))))


def test_rbatt_table_and_capacity():
    model = make_model("thermal-rbatt")
    r = model.aux(np.array([0.0, 0.0, 90.0, 25.0]), np.zeros(3))["resistance_ohm"]
    expected = (41.97782 - 0.16152 * 90 + 0.00221 * 90**2 - 0.57257 * 25 + 0.003275 * 25**2) / 1000
    assert float(r) == pytest.approx(expected, rel=1e-12)
    # C_batt(T) = C_nom (1 + 0.01 (T - 20)): at 30 °C the same current drains SOC 10 % slower
    x20, x30 = np.array([0.0, 20.0, 80.0, 20.0]), np.array([0.0, 20.0, 80.0, 30.0])
    u = np.array([1000.0, 0.0, 0.0])
    i20, i30 = model.aux(x20, u)["battery_current_a"], model.aux(x30, u)["battery_current_a"]
    r20 = model.rhs(x20, u)[2] / i20
    r30 = model.rhs(x30, u)[2] / i30
    assert r20 / r30 == pytest.approx(1.1, rel=1e-12)


def test_exact_current_of_eq3():
    model = make_model("general")
    x, u = np.array([0.0, 25.0, 80.0]), np.array([3000.0, 0.0])
    a = model.aux(x, u)
    voc, r = 400.0, 0.044
    power = 3000.0 * 25.0
    assert float(a["battery_current_a"]) == pytest.approx((voc - np.sqrt(voc**2 - 4 * r * power)) / (2 * r), rel=1e-12)
    assert float(a["battery_power_w"]) == pytest.approx(power, rel=1e-15)


def test_power_beyond_cell_limit_is_an_error_not_a_nan():
    model = make_model("general", EVParams(battery=BatteryParams(resistance_ohm=0.5)))  # P_max = 80 kW
    x, u = np.array([0.0, 40.0, 80.0]), np.array([15000.0, 0.0])  # 600 kW
    with pytest.raises(BatteryPowerError, match="exceeds the cell limit"):
        model.check_power(x, u)
    assert np.all(np.isfinite(model.rhs(x, u)))  # documented saturation, never NaN
    with pytest.raises(BatteryPowerError):
        simulate(model, [0.0, 1.0], x, inputs=[u])


def test_shape_errors_are_clear():
    model = make_model("thermal")
    with pytest.raises(ValueError, match="4 columns"):
        model.rhs(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="unknown system .hybrid.; choose one of: .*general"):
        make_model("hybrid")


def test_battery_energy_matches_soc_change():
    model = make_model("general")
    states = np.array([[0, 0, 90.0], [1, 1, 89.0]])
    assert model.battery_energy_wh(states) == pytest.approx(400 * 738000 * 0.01 / 3600)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_the_one_sample_power_check_decides_as_check_power(name):
    """step_checker (the CasADi outputs on bound buffers) refuses exactly the samples check_power refuses, with
    its message, also within rounding of the cell's limit."""
    model = make_model(name, EVParams(battery=BatteryParams(resistance_ohm=0.5)))  # P_max about 80 kW
    check = model.step_checker()
    assert check is not model.check_step and check.call is not None
    iv = model.state_names.index("v_mps")

    def refused(f, v, fn):
        x, u = model.default_x0(), np.zeros(model.n_inputs)
        x[iv], u[0] = v, f
        try:
            fn(x, u)
        except BatteryPowerError as exc:
            return str(exc)
        return None

    rng = np.random.default_rng(3)
    forces = [(f, v) for v, f in rng.uniform([1.0, 0.0], [40.0, 8e3], (300, 2))]
    lo, hi = 0.0, 8e4  # the force at the limit at 20 m/s, by bisection on check_power
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if refused(mid, 20.0, model.check_power) else (mid, hi)
    forces += [(hi * (1 + r), 20.0) for r in np.r_[-np.logspace(-15, -6, 10), 0.0, np.logspace(-15, -6, 10)]]
    verdicts = [refused(f, v, model.check_power) for f, v in forces]
    calls = []
    numpy_check = model.check_power
    check.model = type("Spy", (), {"check_power": lambda self, x, u: (calls.append(1), numpy_check(x, u))})()
    assert [refused(f, v, check) for f, v in forces] == verdicts
    # the fast path decides every sample clear of the limit: check_power only sees the refused ones and those
    # within its 1e-9 band below the limit (7 of the scan's offsets, 1e-15 ... 1e-9 below the limit force)
    n_refused = sum(v is not None for v in verdicts)
    assert n_refused <= len(calls) <= n_refused + 8
    assert 0 < sum(v is not None for v in verdicts) < len(forces)
    assert refused(hi, 20.0, model.check_power) and not refused(lo, 20.0, model.check_power)


def test_an_override_of_the_check_is_what_the_loop_checks_with():
    """A subclass or an object that overrides check_step or check_power gets it called at every step."""

    class Stricter(type(make_model("general"))):
        def check_power(self, x, u):
            raise BatteryPowerError("refused by the subclass")

    strict = Stricter(make_model("general").params)
    assert strict.step_checker() == strict.check_step
    with pytest.raises(BatteryPowerError, match="by the subclass"):
        simulate(strict, [0.0, 1.0], strict.default_x0(), inputs=[[100.0, 0.0]])
    model = make_model("general")
    model.check_step = lambda x, u: (_ for _ in ()).throw(BatteryPowerError("refused by the object"))
    assert model.step_checker() == model.check_step
    with pytest.raises(BatteryPowerError, match="by the object"):
        simulate(model, [0.0, 1.0], model.default_x0(), inputs=[[100.0, 0.0]])


def test_a_system_without_a_cheaper_check_checks_with_check_step():
    from sindyc_ev.system import System

    sys_ = System("decay", states=[("x", "1")], inputs=[("u", "1")], rhs=lambda x, u, p: [-x[0] + u[0]])
    assert sys_.step_checker() == sys_.check_step
