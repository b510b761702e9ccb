"""Tests for sindyc_ev.ev.epa.calibration and ``sindyc-ev validate-epa``: the vehicle model held against
the EPA's dynamometer tests of real electric cars.

The prediction (:func:`drive_trace` + :func:`battery_energy_wh`) is checked against two independent
computations: the project's CasADi inverse dynamics (:func:`drive_cycle_exactly`) and a hand
calculation from the cycle's speed profile; the vectorised fleet evaluation against the per-test
one; the calibration on synthetic data of known parameters; the shipped FLEET_POWERTRAIN against a
re-fit; and the CLI's summary against the numbers recomputed from its own validation.csv.

Driving the whole fleet costs ~20 s; it happens once (``_nodes_of`` caches the driven cycle of each
test) in the module-scoped fixtures, which every later test reuses.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.ev.cycles import load_cycle
from sindyc_ev.ev.epa import epa_tests_of, load_epa_tests, vehicle_params
from sindyc_ev.ev.epa.calibration import (
    CHARGER_EFFICIENCY,
    CSV_COLUMNS,
    FITTED,
    FLEET_POWERTRAIN,
    TARGETS,
    THESIS_POWERTRAIN,
    PowertrainCalibration,
    _Fleet,
    battery_energy_wh,
    calibrate,
    default_holdout,
    drive_trace,
    epa_params,
    predict_test,
    targets_met,
    validate_epa,
)
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.params import EVParams

TESLA = "Tesla Model 3 Long Range AWD"
CONTRACT_COLUMNS = ["vehicle", "make", "procedure", "split", "measured_wh_per_km", "predicted_wh_per_km", "error_pct"]
#: A powertrain with every loss term active (interior of the bounds), for the synthetic fits.
TRUTH = PowertrainCalibration(
    copper_loss_s=0.3,
    speed_loss_w_per_kg_mps=0.04,
    auxiliary_power_w=250.0,
    regen_share=0.65,
    charger_efficiency=CHARGER_EFFICIENCY,
)


# -- fixtures ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def usable():
    """Every shipped test with a measured energy (205 of 206)."""
    tests = tuple(t for t in load_epa_tests() if t.has_energy)
    assert len(tests) == 205
    return tests


@pytest.fixture(scope="module")
def full_fit(usable):
    """calibrate() on every test with a measured energy (drives the whole fleet once: ~20 s)."""
    return calibrate(usable)


@pytest.fixture(scope="module")
def subset(usable):
    """26 tests of both procedures and 15 of the 17 makes."""
    sub = usable[::8]
    assert len(sub) == 26 and {t.procedure for t in sub} == {"udds", "highway"}
    return sub


@pytest.fixture(scope="module")
def synthetic(subset):
    """``subset`` with "measured" energies predicted by TRUTH."""
    tests = tuple(dataclasses.replace(t, measured_wh_per_km=predict_test(t, TRUTH)) for t in subset)
    assert all(t.has_energy for t in tests)
    return tests


@pytest.fixture(scope="module")
def cli_run(full_fit, tmp_path_factory):
    """``sindyc-ev validate-epa --no-cross-validation --out DIR`` (default split), once."""
    out = tmp_path_factory.mktemp("validate_epa") / "run"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main(["validate-epa", "--no-cross-validation", "--out", str(out)])
    assert rc == 0, stderr.getvalue()
    with (out / "validation.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = list(reader.fieldnames)
        rows = list(reader)
    summary = json.loads((out / "summary.json").read_text())
    return {"out": out, "header": header, "rows": rows, "summary": summary, "stdout": stdout.getvalue()}


# -- 1. drive_trace against the independent inverse dynamics -----------------------------------
@pytest.mark.parametrize("calibration", [THESIS_POWERTRAIN, FLEET_POWERTRAIN], ids=["thesis", "fleet"])
@pytest.mark.parametrize("procedure, rtol", [("highway", 5e-4), ("udds", 5e-3)])
def test_drive_trace_matches_drive_cycle_exactly(procedure, rtol, calibration):
    from sindyc_ev.ev.baseline import drive_cycle_exactly

    (test,) = [t for t in epa_tests_of(TESLA) if t.procedure == procedure]
    params = epa_params(test, calibration)
    model = make_model("general", params)
    cycle = load_cycle(test.cycle_name)
    nodes = drive_trace(model, cycle)
    energy = battery_energy_wh(params, nodes)
    ref = drive_cycle_exactly(model, cycle)
    # measured on this machine: Highway -0.004 % (thesis), +0.010 % (fleet);
    # UDDS -0.31 % (thesis), +0.22 % (fleet); distance within 0.003 % of the baseline's
    assert energy == pytest.approx(ref.battery_energy_wh, rel=rtol)
    assert nodes.distance_m == pytest.approx(ref.distance_m, rel=rtol)
    # the cycle's own distance is the trapezoid of its samples; the plant, holding the force over each
    # second, covers slightly less where it decelerates (both drivers: -0.043 % on UDDS, 1e-5 on Highway)
    assert nodes.distance_m == pytest.approx(cycle.total_distance_m, rel=1e-3)
    assert nodes.max_speed_error_mps < 0.05


def test_drive_trace_rejects_odd_substeps():
    from sindyc_ev.errors import UsageError

    test = epa_tests_of(TESLA)[0]
    with pytest.raises(UsageError, match="even"):
        drive_trace(make_model("general", epa_params(test)), load_cycle("hwfet"), substeps=3)


# -- 2. a hand calculation of one prediction ---------------------------------------------------
def hand_wh_per_km(test, cal: PowertrainCalibration) -> float:
    """Wall energy per km from the cycle's speed profile, per 1-s interval, with no model code.

    F = m·Δv/dt + A + B·v̄ + C·v̄² (m the test weight, inertia factor 1; F = 0 at rest); motor force
    F_m = F when driving, η·F when braking; battery power F_m·v̄ + k_cu·F_m²/m + k_fe·m·v̄ + P_aux;
    current from P = V_oc·I − R·I²; energy V_oc·ΣI·dt over the charger efficiency, per km of Σv̄·dt.
    """
    cycle = load_cycle(test.cycle_name)
    v = np.asarray(cycle.speed_mps, dtype=float)
    dt = np.diff(np.asarray(cycle.time_s, dtype=float))
    v_mean = 0.5 * (v[1:] + v[:-1])
    m = test.test_weight_kg
    force = (
        m * np.diff(v) / dt
        + test.road_load_a_n
        + test.road_load_b_n_per_mps * v_mean
        + test.road_load_c_n_per_mps2 * v_mean**2
    )
    force = np.where((v[1:] == 0) & (v[:-1] == 0), 0.0, force)
    f_motor = np.where(force > 0, force, cal.regen_share * force)
    power = (
        f_motor * v_mean
        + cal.copper_loss_s * f_motor**2 / m
        + cal.speed_loss_w_per_kg_mps * m * v_mean
        + cal.auxiliary_power_w
    )
    bat = EVParams().battery
    voc, r = bat.open_circuit_voltage_v, bat.resistance_ohm
    current = (voc - np.sqrt(voc**2 - 4.0 * r * power)) / (2.0 * r)
    wall_wh = voc * np.sum(current * dt) / 3600.0 / cal.charger_efficiency
    return wall_wh / (np.sum(v_mean * dt) / 1000.0)


# The hand calculation ignores the plant's tanh(v / 0.5 m/s) standstill factor (on A, B·v and the
# brake), takes the speed as linear within each second (the plant holds the force, so v is slightly
# curved) and uses one midpoint per second where predict_test uses Simpson's rule on RK4 sub-steps.
# On Highway the speed is above ~5 m/s except at the two ends, so these are tiny: measured
# |difference| <= 0.015 % on a dozen vehicles (Tesla: +0.003 % thesis, -0.015 % fleet) -> 0.1 %.
# UDDS has 17 stops, where the standstill factor matters: Tesla +0.29 % / -0.63 % -> 1.5 %.
@pytest.mark.parametrize(
    "calibration", [THESIS_POWERTRAIN, FLEET_POWERTRAIN, TRUTH], ids=["thesis", "fleet", "all-losses"]
)
@pytest.mark.parametrize(
    "vehicle, procedure, rtol",
    [
        (TESLA, "highway", 1e-3),
        ("Porsche Taycan Turbo [FE-Y1AT-21]", "highway", 1e-3),
        ("Nissan LEAF [KWC511 cfg 4]", "highway", 1e-3),
        (TESLA, "udds", 1.5e-2),
    ],
)
def test_predict_test_matches_hand_calculation(vehicle, procedure, rtol, calibration):
    (test,) = [t for t in epa_tests_of(vehicle) if t.procedure == procedure]
    assert predict_test(test, calibration) == pytest.approx(hand_wh_per_km(test, calibration), rel=rtol)


def test_thesis_powertrain_hand_numbers_are_plausible():
    """The lossless powertrain's Highway figure is below the measured wall energy (it omits every loss)."""
    (test,) = [t for t in epa_tests_of(TESLA) if t.procedure == "highway"]
    hand = hand_wh_per_km(test, THESIS_POWERTRAIN)
    assert 0.5 * test.measured_wh_per_km < hand < test.measured_wh_per_km


# -- 3. the vectorised fleet evaluation --------------------------------------------------------
@pytest.mark.parametrize(
    "calibration", [THESIS_POWERTRAIN, FLEET_POWERTRAIN, TRUTH], ids=["thesis", "fleet", "all-losses"]
)
def test_fleet_evaluation_equals_predict_test(subset, calibration):
    vectorised = _Fleet(subset).wh_per_km(calibration)
    one_by_one = np.array([predict_test(t, calibration) for t in subset])
    assert vectorised.shape == (len(subset),)
    np.testing.assert_allclose(vectorised, one_by_one, rtol=1e-9, atol=0.0)


# -- 4. calibration recovers known parameters ---------------------------------------------------
def test_calibrate_recovers_known_parameters(synthetic):
    fit = calibrate(synthetic)
    assert fit.n_tests == len(synthetic)
    assert fit.calibration.charger_efficiency == CHARGER_EFFICIENCY
    for k in FITTED:
        assert getattr(fit.calibration, k) == pytest.approx(getattr(TRUTH, k), rel=1e-5), k
        # exact data: the residuals vanish, and so do the standard errors
        assert fit.standard_errors[k] < 1e-5 * getattr(TRUTH, k), k
    assert fit.rms_relative_error < 1e-8
    again = calibrate(synthetic)
    assert again.calibration == fit.calibration  # reproducible, bit for bit
    assert again.standard_errors == fit.standard_errors
    # the optimum does not depend on the starting point (from FLEET_POWERTRAIN, whose auxiliary power
    # sits on its bound, the optimiser stops on gtol a little earlier: measured 2.9e-5 on copper_loss_s)
    other = calibrate(synthetic, start=FLEET_POWERTRAIN)
    assert other.rms_relative_error < 1e-6
    for k in FITTED:
        assert getattr(other.calibration, k) == pytest.approx(getattr(TRUTH, k), rel=2e-4), k


def test_calibrate_with_noise_standard_errors_cover_the_truth(synthetic):
    """0.1 % measurement noise: the estimates lie within a few standard errors of the truth, and the
    standard errors are small fractions of the values."""
    noise = np.random.default_rng(0).standard_normal(len(synthetic))
    noisy = [
        dataclasses.replace(t, measured_wh_per_km=t.measured_wh_per_km * (1.0 + 1e-3 * e))
        for t, e in zip(synthetic, noise)
    ]
    assert all(t.has_energy for t in noisy)
    fit = calibrate(noisy)
    assert 5e-4 < fit.rms_relative_error < 1.5e-3
    for k in FITTED:
        se = fit.standard_errors[k]
        assert 0.0 < se < 0.15 * getattr(TRUTH, k), (k, se)
        assert abs(getattr(fit.calibration, k) - getattr(TRUTH, k)) < 4.0 * se, k
    corr = fit.correlation
    np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-9)
    np.testing.assert_allclose(corr, corr.T, atol=1e-12)


def test_calibrate_fixed_parameter_and_errors(synthetic):
    from sindyc_ev.errors import UsageError

    fit = calibrate(synthetic, fixed={"auxiliary_power_w": TRUTH.auxiliary_power_w})
    assert fit.calibration.auxiliary_power_w == TRUTH.auxiliary_power_w
    assert set(fit.standard_errors) == set(FITTED) - {"auxiliary_power_w"}
    assert fit.calibration.copper_loss_s == pytest.approx(TRUTH.copper_loss_s, rel=1e-5)
    with pytest.raises(UsageError, match="cannot fix"):
        calibrate(synthetic, fixed={"mass_kg": 1.0})
    with pytest.raises(UsageError, match="cannot calibrate"):
        calibrate(synthetic[:4])


# -- 5. the shipped fleet powertrain ------------------------------------------------------------
def test_fleet_powertrain_is_the_fit_on_every_test(full_fit, usable):
    assert full_fit.n_tests == len(usable)
    fleet = _Fleet(usable)
    fitted, shipped = fleet.wh_per_km(full_fit.calibration), fleet.wh_per_km(FLEET_POWERTRAIN)
    # measured: 2.8e-5 relative at most (the shipped constants are the fit rounded to 4 digits)
    np.testing.assert_allclose(shipped, fitted, rtol=1e-3)
    assert FLEET_POWERTRAIN.charger_efficiency == CHARGER_EFFICIENCY == full_fit.calibration.charger_efficiency
    # the well-determined parameters agree to their rounding
    assert FLEET_POWERTRAIN.speed_loss_w_per_kg_mps == pytest.approx(
        full_fit.calibration.speed_loss_w_per_kg_mps, rel=1e-3
    )
    assert FLEET_POWERTRAIN.regen_share == pytest.approx(full_fit.calibration.regen_share, rel=1e-3)


# -- 6. the CLI's files and summary ---------------------------------------------------------------
def test_validate_epa_cli_writes_every_file(cli_run):
    out = cli_run["out"]
    for name in (
        "validation.csv",
        "summary.json",
        "calibration.json",
        "report.md",
        "parity.png",
        "error_histogram.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in ("parity.png", "error_histogram.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert cli_run["header"][: len(CONTRACT_COLUMNS)] == CONTRACT_COLUMNS
    assert set(cli_run["header"]) <= set(CSV_COLUMNS)
    assert "lomo_error_pct" not in cli_run["header"]  # --no-cross-validation
    assert "leave_one_make_out" not in cli_run["summary"]
    calibration = json.loads((out / "calibration.json").read_text())
    assert calibration == cli_run["summary"]["calibrated_parameters"]
    assert "held-out targets" in cli_run["stdout"]
    report = (out / "report.md").read_text()
    assert "Held-out makes: " + ", ".join(cli_run["summary"]["heldout_makes"]) in report


def test_validate_epa_cli_rows(cli_run, usable):
    rows, summary = cli_run["rows"], cli_run["summary"]
    assert len(rows) == summary["n_tests"] == len(usable)
    assert {r["test_number"] for r in rows} == {t.test_number for t in usable}
    assert {r["procedure"] for r in rows} == {"udds", "highway"}
    assert [e["test_number"] for e in summary["excluded"]] == [
        t.test_number for t in load_epa_tests() if not t.has_energy
    ]
    measured = {t.test_number: t.measured_wh_per_km for t in usable}
    held = set(summary["heldout_makes"])
    for r in rows:
        m, p = float(r["measured_wh_per_km"]), float(r["predicted_wh_per_km"])
        assert m == measured[r["test_number"]]
        assert float(r["error_pct"]) == pytest.approx(100.0 * (p / m - 1.0), rel=1e-12, abs=1e-12)
        assert float(r["thesis_error_pct"]) == pytest.approx(
            100.0 * (float(r["thesis_predicted_wh_per_km"]) / m - 1.0), rel=1e-12, abs=1e-12
        )
        assert r["split"] == ("heldout" if r["make"] in held else "calibration")
    assert set(summary["calibration_makes"]) == {r["make"] for r in rows} - held


def test_validate_epa_cli_default_split(cli_run):
    summary = cli_run["summary"]
    all_makes = {t.make for t in load_epa_tests()}
    assert summary["heldout_makes"] == list(default_holdout(all_makes))
    assert summary["heldout_makes"] == ["Chevrolet", "Kia", "Nissan", "Tesla"]
    assert summary["split_rule"].startswith("default")
    assert set(summary["heldout_makes"]).isdisjoint(summary["calibration_makes"])


def _recomputed(rows, column, split=None):
    out = {}
    for proc in ("udds", "highway"):
        e = np.array(
            [
                float(r[column])
                for r in rows
                if r["procedure"] == proc
                and (split is None or r["split"] == split)
                and r.get(column, "") not in ("", "nan")
            ]
        )
        out[proc] = {
            "n": int(e.size),
            "median_abs_error_pct": float(np.median(np.abs(e))),
            "p90_abs_error_pct": float(np.percentile(np.abs(e), 90)),
            "median_error_pct": float(np.median(e)),
        }
    return out


@pytest.mark.parametrize(
    "key, column, split",
    [
        ("heldout", "error_pct", "heldout"),
        ("calibration", "error_pct", "calibration"),
        ("thesis_powertrain", "thesis_error_pct", "heldout"),
        ("thesis_powertrain_all_tests", "thesis_error_pct", None),
        ("per_vehicle", "per_vehicle_error_pct", None),
    ],
)
def test_validate_epa_cli_summary_recomputed_from_csv(cli_run, key, column, split):
    summary = cli_run["summary"][key]
    expected = _recomputed(cli_run["rows"], column, split)
    for proc in ("udds", "highway"):
        assert summary[proc]["n"] == expected[proc]["n"] > 0
        for stat in ("median_abs_error_pct", "p90_abs_error_pct", "median_error_pct"):
            assert summary[proc][stat] == pytest.approx(expected[proc][stat], rel=1e-12, abs=1e-12), (proc, stat)


def test_validate_epa_cli_targets_and_parameters(cli_run):
    summary = cli_run["summary"]
    met = summary["targets_met"]
    assert met == targets_met(summary)
    for proc in ("udds", "highway"):
        s = summary["heldout"][proc]
        assert met[proc] == (
            s["median_abs_error_pct"] <= TARGETS["median_abs_error_pct"]
            and s["p90_abs_error_pct"] <= TARGETS["p90_abs_error_pct"]
        )
    assert summary["targets"]["heldout"] == TARGETS
    par = summary["calibrated_parameters"]
    assert set(par["parameters"]) == set(FITTED) == set(par["standard_errors"])
    assert all(v >= 0 and np.isfinite(v) for v in par["standard_errors"].values())
    assert par["n_tests"] == sum(1 for r in cli_run["rows"] if r["split"] == "calibration")
    assert par["fixed"] == {"charger_efficiency": CHARGER_EFFICIENCY}
    assert summary["thesis_parameters"] == THESIS_POWERTRAIN.to_dict()


def test_thesis_powertrain_under_predicts(cli_run):
    # measured: median signed error -27.2 % (UDDS), -19.7 % (Highway) on the held-out makes
    for key in ("thesis_powertrain", "thesis_powertrain_all_tests"):
        for proc in ("udds", "highway"):
            median = cli_run["summary"][key][proc]["median_error_pct"]
            assert -37.0 < median < -15.0, (key, proc, median)
    # the calibrated powertrain is far closer on the makes it was fitted on
    for proc in ("udds", "highway"):
        assert abs(cli_run["summary"]["calibration"][proc]["median_error_pct"]) < 5.0
        assert (
            cli_run["summary"]["calibration"][proc]["median_abs_error_pct"]
            < cli_run["summary"]["thesis_powertrain_all_tests"][proc]["median_abs_error_pct"] / 2
        )


# -- 7. an explicit split ------------------------------------------------------------------------
def test_holdout_is_case_insensitive(full_fit, usable):
    res = validate_epa(["tesla", " KIA"], per_vehicle=False, cross_validate=False)
    held_rows = [r for r in res.rows if r["split"] == "heldout"]
    assert {r["make"] for r in held_rows} == {"Tesla", "Kia"}
    assert len(held_rows) == sum(1 for t in usable if t.make in ("Tesla", "Kia"))
    assert not any(r["make"] in ("Tesla", "Kia") for r in res.rows if r["split"] == "calibration")
    assert res.summary["heldout_makes"] == ["Kia", "Tesla"]
    assert res.summary["split_rule"] == "--holdout"
    assert res.fit.n_tests == len(usable) - len(held_rows)
    assert "per_vehicle" not in res.summary and "leave_one_make_out" not in res.summary


# -- 8. bad input ---------------------------------------------------------------------------------
def _fails(argv, capsys):
    rc = main(argv)
    return rc, capsys.readouterr().err


def test_unknown_holdout_make(tmp_path, capsys):
    out = tmp_path / "run"
    rc, err = _fails(["validate-epa", "--holdout", "tesla,NotAMake", "--out", str(out)], capsys)
    assert rc == 2
    assert "NotAMake" in err and "unknown make" in err
    assert "Audi" in err and "Volvo" in err and "Mercedes-Benz" in err  # the makes are listed
    assert not out.exists()


@pytest.mark.parametrize("holdout", ["all", ","], ids=["every-make", "empty"])
def test_holdout_must_leave_makes_on_both_sides(tmp_path, capsys, holdout):
    makes = sorted({t.make for t in load_epa_tests()})
    text = ",".join(m.upper() for m in makes) if holdout == "all" else holdout
    out = tmp_path / "run"
    rc, err = _fails(["validate-epa", "--holdout", text, "--out", str(out)], capsys)
    assert rc == 2
    assert "--holdout" in err and "at least one" in err
    assert not out.exists()


def test_unknown_vehicle_exits_2(tmp_path, capsys):
    out = tmp_path / "plan"
    rc, err = _fails(["plan", "--cycle", "udds", "--vehicle", "no such car zzz", "--out", str(out)], capsys)
    assert rc == 2
    assert "no such car zzz" in err and "no EPA configuration matches" in err
    assert not out.exists()


def test_near_miss_vehicle_lists_closest(tmp_path, capsys):
    out = tmp_path / "plan"
    rc, err = _fails(["plan", "--cycle", "udds", "--vehicle", "Tesla Cybertruck", "--out", str(out)], capsys)
    assert rc == 2
    assert "closest" in err and "Tesla Model 3 RWD" in err
    assert not out.exists()


def test_unknown_vehicle_lists_candidates(tmp_path, capsys):
    out = tmp_path / "plan"
    rc, err = _fails(["plan", "--cycle", "udds", "--vehicle", "no such car zzz", "--out", str(out)], capsys)
    assert rc == 2
    assert "closest" in err and "sindyc-ev list vehicles" in err
    assert err.count("\n  ") >= 3  # names listed


def test_ambiguous_vehicle_lists_candidates(tmp_path, capsys):
    out = tmp_path / "plan"
    rc, err = _fails(["plan", "--cycle", "udds", "--vehicle", "Audi e-tron", "--out", str(out)], capsys)
    assert rc == 2
    assert "matches 10 EPA configurations" in err
    for name in ("Audi e-tron GT", "Audi e-tron S [cfg 0]", "Audi Q4 e-tron 50 [cfg 1]", "Audi RS e-tron GT"):
        assert f"  {name}\n" in err
    assert not out.exists()


# -- 9. vehicle presets ---------------------------------------------------------------------------
def test_vehicle_params_tesla_preset():
    udds, highway = epa_tests_of(TESLA)
    own = vehicle_params(TESLA)
    fleet = vehicle_params(TESLA, calibration="fleet")
    for p in (own, fleet):
        v = p.vehicle
        assert v.road_load == "coastdown"
        assert v.coastdown_a_n == udds.road_load_a_n == highway.road_load_a_n
        assert v.coastdown_b_n_per_mps == udds.road_load_b_n_per_mps == highway.road_load_b_n_per_mps
        assert v.coastdown_c_n_per_mps2 == udds.road_load_c_n_per_mps2 == highway.road_load_c_n_per_mps2
        assert v.mass_kg == udds.test_weight_kg == highway.test_weight_kg
        assert v.inertia_factor == 1.0
    # fleet: exactly FLEET_POWERTRAIN
    assert fleet.powertrain == FLEET_POWERTRAIN.powertrain()
    assert fleet.vehicle.regen_efficiency == FLEET_POWERTRAIN.regen_share
    # own calibration: the speed loss fitted, everything else the fleet's
    assert own.powertrain.speed_loss_w_per_kg_mps != pytest.approx(FLEET_POWERTRAIN.speed_loss_w_per_kg_mps, rel=1e-3)
    assert own.powertrain.copper_loss_s == FLEET_POWERTRAIN.copper_loss_s
    assert own.powertrain.auxiliary_power_w == FLEET_POWERTRAIN.auxiliary_power_w
    assert own.powertrain.charger_efficiency == FLEET_POWERTRAIN.charger_efficiency
    assert own.vehicle.regen_efficiency == FLEET_POWERTRAIN.regen_share
    # the preset, as a command receives it, predicts its own two tests within 10 %
    errors = {}
    for test in (udds, highway):
        nodes = drive_trace(make_model("general", own), load_cycle(test.cycle_name))
        wh_per_km = battery_energy_wh(own, nodes) / own.powertrain.charger_efficiency / (nodes.distance_m / 1000)
        errors[test.procedure] = wh_per_km / test.measured_wh_per_km - 1.0
        assert abs(errors[test.procedure]) < 0.10, errors
    # ... and at least as well as the fleet preset does (it is fitted to them)
    fleet_errors = [predict_test(t, FLEET_POWERTRAIN) / t.measured_wh_per_km - 1.0 for t in (udds, highway)]
    assert sum(e * e for e in errors.values()) <= sum(e * e for e in fleet_errors) + 1e-12


def test_vehicle_params_rejects_unknown_calibration():
    from sindyc_ev.errors import UsageError

    with pytest.raises(UsageError, match="calibration"):
        vehicle_params(TESLA, calibration="thesis")
