"""Excitation signals: bounds, no acc/brake overlap, envelope, dwell, seeded reproducibility."""

import numpy as np
import pytest

from sindyc_ev import System
from sindyc_ev.errors import UsageError
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.excitation import (
    VEHICLE_SIGNAL_KINDS,
    Envelope,
    InputBounds,
    check_inputs,
    random_speed_targets,
    split_force,
)
from sindyc_ev.ev.models import make_model
from sindyc_ev.signals import SIGNAL_KINDS, am_prbs, chirp_signal, excite, excite_inputs, multisine, prbs, random_steps
from sindyc_ev.system import FitHints
from tests._helpers import _exact_decay


def _run_lengths(r):
    edges = np.flatnonzero(np.diff(r) != 0) + 1
    return np.diff(np.concatenate([[0], edges, [r.size]]))


def test_prbs_levels_dwell_and_seed():
    r = prbs(300, min_dwell=3, seed=4)
    assert set(np.unique(r)) == {-1.0, 1.0}
    runs = _run_lengths(r)
    assert runs[:-1].min() >= 3 and np.all(runs[:-1] % 3 == 0)
    np.testing.assert_array_equal(r, prbs(300, min_dwell=3, seed=4))
    assert not np.array_equal(r, prbs(300, min_dwell=3, seed=5))
    # a full period of a maximum-length sequence has one more +1 than -1
    full = prbs(2**7 - 1, seed=0)
    assert full.sum() == 1.0


def test_am_prbs_amplitudes():
    r = am_prbs(500, min_dwell=2, seed=1, min_amplitude=0.2)
    assert np.all(np.abs(r) <= 1.0) and np.all(np.abs(r) >= 0.2 - 1e-12)
    assert np.unique(np.abs(r)).size > 50  # many levels
    np.testing.assert_array_equal(r, am_prbs(500, min_dwell=2, seed=1, min_amplitude=0.2))


def test_multisine_schroeder_spectrum():
    n = 512
    r = multisine(n, dt_s=1.0, f_min_hz=4 / n, f_max_hz=40 / n, n_freqs=37, seed=0)
    assert np.max(np.abs(r)) == pytest.approx(1.0)
    spec = np.abs(np.fft.rfft(r))
    lines = np.flatnonzero(spec > 1e-8 * spec.max())
    assert lines.min() >= 4 and lines.max() <= 40
    # Schroeder phases give a low crest factor (sqrt(2) for a single sine)
    assert np.max(np.abs(r)) / np.sqrt(np.mean(r**2)) < 2.0


def test_chirp_and_steps():
    c = chirp_signal(400, dt_s=1.0, f0_hz=0.005, f1_hz=0.1, seed=2)
    assert np.all(np.abs(c) <= 1.0 + 1e-12)
    s = random_steps(400, min_dwell=5, max_dwell=10, seed=3)
    assert _run_lengths(s)[:-1].min() >= 5
    v = random_speed_targets(400, v_max_mps=30.0, seed=1)
    assert v.min() >= 0 and v.max() <= 30.0


def test_split_force_never_overlaps():
    fa, fb = split_force(np.array([-3.0, 0.0, 2.0]))
    np.testing.assert_array_equal(fa, [0, 0, 2])
    np.testing.assert_array_equal(fb, [3, 0, 0])


def test_check_inputs_rejects_overlap_and_bounds():
    names = ("f_acc_n", "f_brake_n")
    with pytest.raises(ValueError, match="both non-zero"):
        check_inputs(np.array([[10.0, 5.0]]), names)
    with pytest.raises(ValueError, match="forces"):
        check_inputs(np.array([[20000.0, 0.0]]), names)
    with pytest.raises(ValueError, match="p_cool_w"):
        check_inputs(np.array([[0.0, 0.0, 1500.0]]), names + ("p_cool_w",))


@pytest.mark.parametrize("model_name", ["general", "thermal-rbatt"])
@pytest.mark.parametrize("kind", SIGNAL_KINDS + tuple(k for k in VEHICLE_SIGNAL_KINDS if k != "cycle"))
def test_excite_respects_bounds_and_envelope(model_name, kind):
    model = make_model(model_name)
    tr = excite(model, kind, duration_s=400, seed=11)
    b, env = InputBounds(), Envelope()
    u = tr.inputs
    assert u[:, :2].min() >= 0 and u[:, :2].max() <= b.f_max_n
    assert not np.any((u[:, 0] > 0) & (u[:, 1] > 0))
    assert env.v_min_mps <= tr["v_mps"].min() and tr["v_mps"].max() <= env.v_max_mps
    assert env.soc_min_pct <= tr["soc_pct"].min() and tr["soc_pct"].max() <= env.soc_max_pct
    if model.has_temperature:
        assert 0 <= u[:, 2].min() and u[:, 2].max() <= b.p_cool_max_w
        assert env.temp_min_c <= tr["temp_c"].min() and tr["temp_c"].max() <= env.temp_max_c
    again = excite(model, kind, duration_s=400, seed=11)
    np.testing.assert_array_equal(tr.states, again.states)
    np.testing.assert_array_equal(tr.inputs, again.inputs)
    assert tr.metadata["excitation"]["kind"] == kind


def test_excite_cycle_follows_ftp75():
    cyc = load_cycle("ftp75").head(300)
    tr = excite(make_model("general"), "cycle", cycle=cyc, dither=0.0, seed=0)
    ref = np.interp(tr.time_s, cyc.time_s, cyc.speed_mps)
    assert np.sqrt(np.mean((tr["v_mps"] - ref) ** 2)) < 0.75  # inside the ±1.5 m/s band on average
    with pytest.raises(ValueError, match="cycle"):
        excite(make_model("general"), "cycle")


def test_bad_arguments():
    with pytest.raises(ValueError):
        prbs(0)
    with pytest.raises(ValueError):
        excite(make_model("general"), "nonsense")
    with pytest.raises(ValueError):
        InputBounds(f_max_n=-1.0)


# -- any system: excitation range and the bounds the run must stay in ---------------------------------
def _unstable_system(**kw):
    from sindyc_ev import System

    # dx/dt = x + u: leaves |x| <= 1 quickly under a large input, then grows without bound
    return System(
        "unstable",
        [("x_m", "m")],
        [("u_n", "N")],
        lambda x, u, p: [x[0] + u[0]],
        input_bounds={"u_n": (-5.0, 5.0)},
        state_bounds={"x_m": (-1.0, 1.0)},
        x0=[0.0],
        **kw,
    )


def test_excitation_stops_at_the_first_state_outside_its_bounds():
    from sindyc_ev.errors import UsageError
    from sindyc_ev.signals import excite_inputs

    with pytest.raises(
        UsageError,
        match=r"x_m = .* at t = .* leaves its bounds \[-1, 1\] under the excitation; "
        r"likely cause: an unstable equilibrium .*eigenvalue 1 1/s.*--closed-loop",
    ):
        excite_inputs(_unstable_system(), "steps", duration_s=200.0, dt_s=0.1, amplitude=0.5)


def test_excitation_bounds_narrow_the_excited_range():
    from sindyc_ev import System
    from sindyc_ev.signals import excitation_range, excite_inputs
    from sindyc_ev.system import FitHints

    stable = System(
        "lag",
        [("x_m", "m")],
        [("u_n", "N")],
        lambda x, u, p: [-x[0] + u[0]],
        input_bounds={"u_n": (-5.0, 5.0)},
        state_bounds={"x_m": (-10.0, 10.0)},
        fit_hints=FitHints(excitation_bounds={"u_n": (1.0, 3.0)}),
    )
    lo, hi = excitation_range(stable)
    assert lo.tolist() == [1.0] and hi.tolist() == [3.0]
    tr = excite_inputs(stable, "prbs", duration_s=60.0, dt_s=0.1, amplitude=1.0)
    assert tr["u_n"].min() == 1.0 and tr["u_n"].max() == 3.0  # the two PRBS levels at full amplitude


def test_excitation_bounds_must_lie_inside_the_input_bounds():
    from sindyc_ev.errors import SystemDefinitionError
    from sindyc_ev.system import FitHints

    with pytest.raises(
        SystemDefinitionError,
        match=r"excitation_bounds\['u_n'\] = \(0, 9\) must be finite and "
        r"inside the input bounds \(-5, 5\)",
    ):
        _unstable_system(fit_hints=FitHints(excitation_bounds={"u_n": (0.0, 9.0)}))


@pytest.mark.parametrize("kind", ["prbs", "am-prbs", "multisine", "chirp", "steps"])
def test_lotka_volterra_is_excited_with_a_non_negative_input(kind):
    from sindyc_ev.signals import excite_inputs
    from sindyc_ev.systems import make_system

    tr = excite_inputs(make_system("lotka-volterra"), kind, duration_s=250.0, dt_s=0.1)
    assert tr["u"].min() >= 0.0 and tr["u"].max() <= 20.0
    assert tr.states.min() > 0.0  # both populations stay positive


def test_a_users_vehicle_is_excited_by_its_roles_in_any_input_order():
    """A vehicle declared by roles and carrying the EV's excitation design, its brake listed before its
    traction, without EV parameters."""
    from sindyc_ev import System
    from sindyc_ev import smath as sm
    from sindyc_ev.ev.excitation import VEHICLE_EXCITATION
    from sindyc_ev.signals import excite

    def rhs(x, u, p):  # s, v, soc; u = (brake, traction); the brake fades out at rest, as the EV's
        return [x[1], (u[1] - u[0] * sm.tanh(x[1] / 0.5)) / 1500.0 - 0.02 * x[1], -u[1] * x[1] * 1e-7]

    car = System(
        "car",
        [("s_m", "m"), ("v_mps", "m/s"), ("soc_pct", "%")],
        [("brake_n", "N"), ("drive_n", "N")],
        rhs,
        x0=[0.0, 0.0, 80.0],
        roles={"position": "s_m", "speed": "v_mps", "soc": "soc_pct", "traction": "drive_n", "brake": "brake_n"},
        excitation=VEHICLE_EXCITATION,
    )
    tr = excite(car, "am-prbs", duration_s=300.0, seed=1)
    drive, brake = tr["drive_n"][:-1], tr["brake_n"][:-1]
    dv = np.diff(tr["v_mps"])
    assert np.all((drive == 0) | (brake == 0)) and drive.max() > 0 and brake.max() > 0
    # traction goes to the traction input: strong driving accelerates, strong braking (while moving) slows
    assert np.all(dv[drive > 3000] > 0)
    moving = tr["v_mps"][:-1] > 1.0
    assert np.all(dv[(brake > 3000) & moving] < 0)
    assert 60.0 <= tr["soc_pct"][0] <= 95.0 and tr["v_mps"][0] == 0.0


# -- the excitation design a system carries ------------------------------------------------------------
class _Hold:
    """A user's design: every input held at its upper bound times ``level``; a dataset of one run per role."""

    excite_options = ("level",)
    dataset_options = ("level",)

    def excite(self, system, kind, *, duration_s, dt_s, seed, x0, amplitude, min_dwell, substeps, level=1.0):
        from sindyc_ev.simulation import simulate

        t = np.arange(0.0, duration_s + 0.5 * dt_s, dt_s)
        u = level * system.bounds_arrays("input")[1]
        tr = simulate(system, t, system.default_x0() if x0 is None else x0, policy=lambda t_k, x: u, substeps=substeps)
        return tr.replace(metadata=dict(tr.metadata, excitation={"kind": "hold", "level": level}))

    def dataset_runs(self, system, signal, *, n_train, seed, duration_s, validation_duration_s, level=1.0):
        from sindyc_ev.signals import DatasetRun

        runs = [
            DatasetRun(f"{role}_hold", role, "hold", seed, duration_s, {"level": level})
            for role in ("train", "validation", "test")
        ]
        return runs, {"hold_level": level}


def _lag(**kw):
    from sindyc_ev import System

    return System(
        "lag", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]], input_bounds={"u": (-1.0, 2.0)}, **kw
    )


def test_excite_and_generate_dataset_run_the_design_a_system_carries():
    from sindyc_ev.identification.datasets import generate_dataset

    lag = _lag(excitation=_Hold())
    tr = excite(lag, "anything", duration_s=10.0, dt_s=0.5, level=0.5)
    assert tr.metadata["excitation"] == {"kind": "hold", "level": 0.5}
    np.testing.assert_array_equal(tr["u"], np.full(21, 1.0))  # 0.5 × the upper bound 2
    assert tr["x"][-1] == pytest.approx(1.0 - np.exp(-10.0), rel=1e-6)  # dx/dt = -x + 1 from 0
    ds = generate_dataset(lag, n_train=1, duration_s=4.0, level=0.25)
    assert [n for n, _ in ds.train + ds.validation + ds.test] == ["train_hold", "validation_hold", "test_hold"]
    assert ds.metadata["hold_level"] == 0.25 and ds.train[0][1]["u"][0] == 0.5
    with pytest.raises(ValueError, match=r"takes no option\(s\) \['cooling'\]; its options: level"):
        excite(lag, "prbs", duration_s=10.0, cooling="mixed")


def test_a_system_without_a_design_gets_the_default_and_refuses_design_options():
    from sindyc_ev.errors import SystemDefinitionError, UsageError
    from sindyc_ev.signals import DEFAULT_EXCITATION, excitation_design, excite_inputs

    lag = _lag()
    assert lag.excitation is None and excitation_design(lag) is DEFAULT_EXCITATION
    np.testing.assert_array_equal(
        excite(lag, "prbs", duration_s=20.0, seed=4).inputs, excite_inputs(lag, "prbs", duration_s=20.0, seed=4).inputs
    )
    with pytest.raises(UsageError, match=r"'lag' takes no option\(s\) \['test_cycle'\]; its options: none"):
        from sindyc_ev.identification.datasets import generate_dataset

        generate_dataset(lag, n_train=1, duration_s=10.0, test_cycle="ftp75")
    with pytest.raises(SystemDefinitionError, match="excitation must be an excitation design"):
        _lag(excitation="prbs")


def test_the_ev_models_carry_the_vehicle_design():
    from sindyc_ev.ev.excitation import VEHICLE_EXCITATION, VehicleExcitation

    model = make_model("thermal")
    assert model.excitation is VEHICLE_EXCITATION and isinstance(model.excitation, VehicleExcitation)
    assert model.replace_params(model.params).excitation is VEHICLE_EXCITATION
    with pytest.raises(ValueError, match="unknown cooling excitation 'sometimes'"):
        from sindyc_ev.identification.datasets import generate_dataset

        generate_dataset(model, n_train=1, duration_s=60.0, cooling="sometimes")


# -- excite_inputs: the generic excitation of any system with bounded inputs ---------------------------
def _excitable(**kw):
    return System(
        "decay2",
        [("x", "")],
        [("u", ""), ("w", "")],
        lambda x, u, p: [-x[0] + u[0] + 0.5 * u[1]],
        input_bounds={"u": (-2.0, 4.0), "w": (0.0, 1.0)},
        state_bounds={"x": (-10.0, 10.0)},
        **kw,
    )


def _runs(col):
    """Lengths of the constant runs of ``col``."""
    edges = np.flatnonzero(np.diff(col) != 0) + 1
    return np.diff(np.concatenate([[0], edges, [col.size]]))


def test_excite_inputs_prbs_two_levels_inside_the_bounds_held_over_each_dwell():
    dt = 0.5
    tr = excite_inputs(_excitable(), "prbs", duration_s=30.0, dt_s=dt, seed=3, amplitude=0.5, min_dwell=3, substeps=10)
    assert tr.time_s.size == 61
    u = tr.inputs[:-1]
    # centre ± amplitude · half range: u in 1 ± 1.5, w in 0.5 ± 0.25
    assert set(np.round(u[:, 0], 12)) == {-0.5, 2.5}
    assert set(np.round(u[:, 1], 12)) == {0.25, 0.75}
    for j in range(2):
        changes = np.flatnonzero(np.diff(u[:, j]) != 0) + 1
        assert changes.size and np.all(changes % 3 == 0)  # a bit lasts 3 samples
    assert -5.0 <= tr.states[0, 0] <= 5.0  # x0 from the middle half of the state bounds
    np.testing.assert_allclose(
        tr.states[:, 0], _exact_decay(tr.states[0, 0], u[:, 0] + 0.5 * u[:, 1], dt), atol=1e-6
    )  # the plant sees the inputs held over each interval
    assert tr.metadata["excitation"]["kind"] == "prbs"


def test_excite_inputs_steps_and_am_prbs_keep_the_dwell_and_the_range():
    sysm = _excitable(fit_hints=FitHints(excitation_bounds={"u": (0.0, 2.0)}))
    tr = excite_inputs(sysm, "steps", duration_s=200.0, dt_s=1.0, seed=1, amplitude=1.0, min_dwell=4, x0=[0.3])
    assert tr.states[0, 0] == 0.3
    u = tr.inputs[:-1]
    assert u[:, 0].min() >= 0.0 and u[:, 0].max() <= 2.0  # the excitation range, not the input bounds
    runs = _runs(u[:, 0])
    assert runs.size > 3 and np.all(runs[:-1] >= 4)  # every dwell but the cut last one lasts >= 4 samples
    tr = excite_inputs(sysm, "am-prbs", duration_s=40.0, dt_s=1.0, seed=2, amplitude=0.5, min_dwell=2)
    u = tr.inputs[:-1]
    assert u[:, 0].min() >= 0.5 - 1e-12 and u[:, 0].max() <= 1.5 + 1e-12
    assert u[:, 1].min() >= 0.25 - 1e-12 and u[:, 1].max() <= 0.75 + 1e-12
    for j in range(2):
        assert np.all((np.flatnonzero(np.diff(u[:, j]) != 0) + 1) % 2 == 0)


def test_excite_inputs_refuses_unbounded_inputs_vehicle_signals_and_leaving_the_bounds():
    free = System("free", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]])
    with pytest.raises(UsageError, match=r"input\(s\) \['u'\].*no finite bounds"):
        excite_inputs(free, "prbs", duration_s=10.0)
    with pytest.raises(UsageError, match="'driving' is not an open-loop signal"):
        excite_inputs(_excitable(), "driving", duration_s=10.0)
    tight = System(
        "tight",
        [("x", "")],
        [("u", "")],
        lambda x, u, p: [u[0]],
        input_bounds={"u": (1.0, 3.0)},
        state_bounds={"x": (-1.0, 1.0)},
    )
    with pytest.raises(UsageError, match="x = .* leaves its bounds"):
        excite_inputs(tight, "prbs", duration_s=20.0, x0=[0.0])
