"""Identification from a user's own CSV logs (`identify --csv`, `sindyc_ev.identification.logs`)."""

import json

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from sindyc_ev.cli import main
from sindyc_ev.errors import DataError, MissingFileError, UsageError
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.params import EVParams
from sindyc_ev.identification import load_dataset, load_surrogate
from sindyc_ev.identification.datasets import generate_dataset, save_dataset
from sindyc_ev.identification.logs import dataset_from_logs, identify_logs, parse_columns, read_log, split_unit
from sindyc_ev.signals import excite
from sindyc_ev.systems import make_system

OWN = EVParams().replace(mass_kg=1600.0)


def _write(path, columns: dict, rows=None):
    """A CSV with ``columns`` {name: values} (all of one length), optionally only ``rows``."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    if rows is not None:
        data = data[rows]
    path.write_text(",".join(names) + "\n" + "".join(",".join(f"{v:.15g}" for v in r) + "\n" for r in data))
    return path


@pytest.fixture(scope="module")
def own_logs(tmp_path_factory):
    """Four logs of a 1600-kg car (noise: v 0.02 m/s, SOC 0.002 %), speed in km/h, no s_m; log 1 has a gap
    of 6 missing samples."""
    folder = tmp_path_factory.mktemp("own")
    car = make_model("general", OWN)
    rng = np.random.default_rng(7)
    paths = []
    for i, kind in enumerate(("am-prbs", "driving", "am-prbs", "driving")):
        tr = excite(car, kind, duration_s=800.0, dt_s=1.0, seed=30 + i)
        v = np.maximum(tr["v_mps"] + rng.normal(0.0, 0.02, tr.time_s.size), 0.0)  # a speed sensor reads |v|
        keep = np.ones(tr.time_s.size, bool)
        if i == 1:
            keep[400:406] = False
        paths.append(
            _write(
                folder / f"drive_{i}.csv",
                {
                    "t_s": tr.time_s,
                    "speed_kmh": 3.6 * v,
                    "soc_pct": tr["soc_pct"] + rng.normal(0.0, 0.002, tr.time_s.size),
                    "f_acc_n": tr["f_acc_n"],
                    "f_brake_n": tr["f_brake_n"],
                },
                keep,
            )
        )
    return paths


# -- end to end ----------------------------------------------------------------------------
def test_identify_own_vehicle_logs(own_logs, tmp_path, capsys):
    out = tmp_path / "id"
    assert (
        main(
            [
                "identify",
                "--csv",
                *map(str, own_logs),
                "--resample",
                "--set",
                "vehicle.mass_kg=1600",
                "--library",
                "poly2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    cap = capsys.readouterr()
    assert "resampled 3198 samples onto dt = 1 s (3198 samples" in cap.out and "split at 1 gap(s)" in cap.out
    assert "s_m not in the logs" in cap.out and "warning" not in cap.err
    rep = json.loads((out / "validation.json").read_text())
    meta = rep["dataset"]
    assert meta["source"] == "logs" and meta["resample"] is True and meta["warnings"] == []
    assert meta["trajectories"] == {
        "train": ["drive_0", "drive_1_part1", "drive_1_part2"],
        "validation": ["drive_2"],
        "test": ["drive_3"],
    }
    assert meta["sampling"][1]["gaps_s"] == [[399.0, 406.0]]
    nrmse = {
        role: {s: v["nrmse"] for s, v in rep["metrics"]["sindyc"][role]["pooled"]["window"].items()}
        for role in ("validation", "test")
    }
    print("window NRMSE of the surrogate on held-out logs:", nrmse)
    for role, by_state in nrmse.items():
        assert set(by_state) == {"v_mps", "soc_pct"}
        assert all(v < 0.01 for v in by_state.values()), (role, by_state)
    sur = load_surrogate(out / "surrogate.json")
    assert sur.true_model().params.vehicle.mass_kg == 1600.0
    assert "mass_kg = 1600" in (out / "params.toml").read_text()
    back = load_dataset(out / "data")  # the data as fitted: converted, resampled, split
    assert [n for n, _ in back.test] == ["drive_3"] and back.params.vehicle.mass_kg == 1600.0
    assert (out / "rollout_drive_3.png").is_file()


def test_identify_logs_in_one_python_call(own_logs):
    est, report = identify_logs(
        own_logs[:2], make_model("general", OWN), test=own_logs[3], resample=True, library="linear", thresholds=(0.0,)
    )
    assert est.surrogate_.is_linear and report["dataset"]["split"]["carved"] == ["validation"]
    assert report["dataset"]["trajectories"]["validation"] == ["drive_1_part2"]
    assert report["dataset"]["split"]["method"] == "whole trajectories"


# -- units, derived states, sampling -------------------------------------------------------
def test_units_are_recognised_from_column_names(tmp_path):
    t = np.arange(20.0)
    v = 5.0 + 0.5 * t
    p = _write(
        tmp_path / "a.csv",
        {
            "t_s": t,
            "speed_mph": v / 0.44704,
            "soc": np.full(20, 0.75),
            "f_acc_kn": np.full(20, 1.2),
            "f_brake_n": np.zeros(20),
        },
    )
    [tr] = read_log(p, "general")
    np.testing.assert_allclose(tr["v_mps"], v, rtol=1e-8)
    np.testing.assert_allclose(tr["soc_pct"], 75.0)
    np.testing.assert_allclose(tr["f_acc_n"], 1200.0)
    assert tr.metadata["columns"]["v_mps"] == "speed_mph (mph → m/s)"
    p = _write(
        tmp_path / "b.csv",
        {
            "time_s": t,
            "v_kmh": 3.6 * v,
            "soc_frac": np.full(20, 0.5),
            "f_acc_n": np.ones(20),
            "f_brake_n": np.zeros(20),
        },
    )
    [tr] = read_log(p, "general")
    np.testing.assert_allclose(tr["v_mps"], v, rtol=1e-8)
    np.testing.assert_allclose(tr["soc_pct"], 50.0)
    # the thermal model: kelvin and kilowatts, by the same rule
    p = _write(
        tmp_path / "c.csv",
        {
            "t_s": t,
            "v_mps": v,
            "soc_pct": np.full(20, 70.0),
            "temp_k": np.full(20, 298.15),
            "f_acc_n": np.ones(20),
            "f_brake_n": np.zeros(20),
            "p_cool_kw": np.full(20, 0.5),
        },
    )
    [tr] = read_log(p, "thermal")
    np.testing.assert_allclose(tr["temp_c"], 25.0)
    np.testing.assert_allclose(tr["p_cool_w"], 500.0)
    assert split_unit("speed_kmh") == ("speed", "kmh") and split_unit("prey") == ("prey", None)


def test_columns_mapping_and_its_unit(tmp_path):
    t = np.arange(15.0)
    p = _write(
        tmp_path / "a.csv",
        {
            "stamp": t,
            "GPS": np.full(15, 36.0),
            "charge": np.full(15, 0.9),
            "f_acc_n": np.ones(15),
            "f_brake_n": np.zeros(15),
        },
    )
    [tr] = read_log(p, "general", columns="t=stamp,v_mps=GPS:kmh,soc_pct=charge")
    np.testing.assert_allclose(tr["v_mps"], 10.0)
    np.testing.assert_allclose(tr["soc_pct"], 90.0)  # a column without a unit, for a ratio: a fraction
    [tr] = read_log(p, "general", columns={"time": "stamp", "speed": "GPS:kmh", "soc_pct": "charge:frac"})
    np.testing.assert_allclose(tr["v_mps"], 10.0)  # a role names its signal
    _write(
        p,
        {
            "stamp": t,
            "GPS": np.full(15, 36.0),
            "charge": np.full(15, 90.0),
            "f_acc_n": np.ones(15),
            "f_brake_n": np.zeros(15),
        },
    )
    with pytest.raises(DataError, match=r"'charge', row 1 .*not a fraction.*soc_pct=charge:pct"):
        read_log(p, "general", columns="t=stamp,v_mps=GPS:kmh,soc_pct=charge")
    [tr] = read_log(p, "general", columns="t=stamp,v_mps=GPS:kmh,soc_pct=charge:pct")
    np.testing.assert_allclose(tr["soc_pct"], 90.0)
    system = make_system("general")
    with pytest.raises(UsageError, match="column 'x' is mapped twice"):
        parse_columns("v_mps=x,soc_pct=x", system)
    with pytest.raises(UsageError, match="no state or input 'pedal'"):
        parse_columns("pedal=x", system)
    with pytest.raises(UsageError, match="SIGNAL=CSV_COLUMN"):
        parse_columns("v_mps", system)


def test_kinematic_state_is_integrated_by_the_trapezoid_rule(tmp_path):
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])
    v = np.array([0.0, 1.0, 3.0, 4.0, 4.0, 6.0, 5.0, 5.0, 2.0, 0.0, 0.0])
    p = _write(
        tmp_path / "a.csv",
        {"t_s": t, "v_mps": v, "soc_pct": np.full(11, 80.0), "f_acc_n": np.ones(11), "f_brake_n": np.zeros(11)},
    )
    [tr] = read_log(p, "general")
    np.testing.assert_allclose(tr["s_m"], cumulative_trapezoid(v, t, initial=0.0))
    assert tr["s_m"][0] == 0.0 and tr["s_m"][2] == 0.5 + 2.0
    assert "trapezoid" in tr.metadata["derived"]["s_m"] and "starting at 0" in tr.metadata["derived"]["s_m"]


def test_resampling_interpolates_states_holds_inputs_and_splits_at_gaps(tmp_path):
    rng = np.random.default_rng(0)
    t = np.round(np.cumsum(rng.uniform(0.8, 1.2, 60)), 6)
    t[40:] += 20.0  # a 20-s pause in logging
    f = np.repeat(np.arange(30.0), 2) * 100.0
    p = _write(
        tmp_path / "a.csv",
        {"t_s": t, "v_mps": 2.0 + 0.1 * t, "soc_pct": 90.0 - 0.01 * t, "f_acc_n": f, "f_brake_n": np.zeros(60)},
    )
    with pytest.raises(DataError, match="--resample"):
        read_log(p, "general")
    first, second = read_log(p, "general", dt_s=0.5, resample=True)
    for tr in (first, second):
        np.testing.assert_allclose(np.diff(tr.time_s), 0.5)
        np.testing.assert_allclose(tr["v_mps"], 2.0 + 0.1 * tr.time_s, rtol=1e-12)  # linear: exact
        held = np.searchsorted(t, tr.time_s + 1e-12, side="right") - 1
        np.testing.assert_array_equal(tr["f_acc_n"], f[held])  # zero-order hold, never interpolated
    assert first.time_s[0] == t[0] and second.time_s[0] == t[40] and first.time_s[-1] <= t[39]
    assert second.metadata["piece"] == 1 and second.metadata["resampled"]["inputs"] == "zero-order hold"
    [bridged] = read_log(p, "general", dt_s=0.5, resample=True, max_gap_s=30.0)
    assert bridged.time_s[0] == t[0] and bridged.time_s[-1] > t[40]


def test_irregular_log_without_resample_is_an_error_naming_the_flag(own_logs, tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["identify", "--csv", str(own_logs[1]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not uniformly spaced" in err and "row 400" in err and "--resample" in err
    assert "Traceback" not in err and not out.exists()
    # a jittered clock (its median step is not the test log's) beside a regular test log: said as irregular,
    # not as two logs of different steps
    rows = (own_logs[0]).read_text().splitlines()
    rng = np.random.default_rng(3)
    jittered = [rows[0]] + [
        ",".join([repr(float(r.split(",")[0]) + 0.3 * rng.uniform(-1, 1)), *r.split(",")[1:]]) for r in rows[1:]
    ]
    (tmp_path / "jitter.csv").write_text("\n".join(jittered) + "\n")
    assert main(["identify", "--csv", str(tmp_path / "jitter.csv"), "--test", str(own_logs[2]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "jitter.csv: samples are not uniformly spaced" in err and "different sample steps" not in err


def test_validation_and_test_blocks_are_contiguous(tmp_path):
    t = np.arange(200.0)
    speeds = [10.0 + np.sin(t / 9 + i) for i in range(2)]
    paths = [
        _write(
            tmp_path / f"log{i}.csv",
            {
                "t_s": t,
                "v_mps": speeds[i],
                "soc_pct": 80 - t / 100,
                "f_acc_n": np.ones(200),
                "f_brake_n": np.zeros(200),
            },
        )
        for i in range(2)
    ]
    ds = dataset_from_logs(paths, make_model("general", OWN))
    assert ds.metadata["split"]["method"] == "contiguous blocks"
    assert [n for n, _ in ds.validation] == ["log0_validation", "log1_validation"]
    for v, (_, tr), (_, va), (_, te) in zip(speeds, ds.train, ds.validation, ds.test):
        assert tr.time_s.size == 120 and va.time_s.size == 40 and te.time_s.size == 40
        # in order, no sample shared, none left out, none shuffled
        np.testing.assert_array_equal(np.concatenate([tr.time_s, va.time_s, te.time_s]), t)
        np.testing.assert_allclose(np.concatenate([tr["v_mps"], va["v_mps"], te["v_mps"]]), v, rtol=1e-8)
        assert va.metadata["block"] == {"role": "validation", "samples": [120, 160], "t_s": [120.0, 159.0]}
    ds = dataset_from_logs(paths[0], make_model("general", OWN), test=paths[1])
    assert [n for n, _ in ds.validation] == ["log0_validation"] and ds.validation[0][1].time_s.size == 40
    assert ds.train[0][1].time_s[-1] + 1.0 == ds.validation[0][1].time_s[0]
    assert [n for n, _ in ds.test] == ["log1"] and ds.test[0][1].time_s.size == 200


def test_thesis_parameters_are_warned_about_on_the_command_line(own_logs, tmp_path, capsys):
    out = tmp_path / "id"
    assert main(["identify", "--csv", str(own_logs[0]), "--library", "linear", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "sindyc-ev identify: warning: the vehicle parameters are the thesis car's" in cap.err
    assert "contiguous blocks" in cap.out and "no held-out test log given" in cap.out
    meta = json.loads((out / "validation.json").read_text())["dataset"]
    assert "thesis car" in meta["warnings"][0] and meta["resample"] is False
    assert meta["trajectories"] == {
        "train": ["drive_0"],
        "validation": ["drive_0_validation"],
        "test": ["drive_0_test"],
    }


def test_thesis_parameters_give_a_recorded_warning(tmp_path):
    t = np.arange(200.0)
    p = _write(
        tmp_path / "a.csv",
        {
            "t_s": t,
            "v_mps": np.full(200, 10.0),
            "soc_pct": np.full(200, 80.0),
            "f_acc_n": np.ones(200),
            "f_brake_n": np.zeros(200),
        },
    )
    ds = dataset_from_logs([p], make_system("general"))
    assert len(ds.metadata["warnings"]) == 1 and "thesis car" in ds.metadata["warnings"][0]
    assert "no held-out test log given" in ds.metadata["notes"][-1]
    assert dataset_from_logs([p], make_model("general", OWN)).metadata["warnings"] == []


def test_a_system_says_what_to_warn_about_its_parameters(tmp_path):
    """``params_warning`` is the system's: None by default, a user's subclass may warn (no EV knowledge in logs)."""
    from sindyc_ev import System

    class Example(System):
        def params_warning(self):
            return "k is an example value" if self.params["k"] == 1.0 else None

    def lag(k):
        return Example("lag", [("x", "")], [("u", "")], lambda x, u, p: [-p["k"] * x[0] + u[0]], params={"k": k})

    t = np.arange(200.0)
    p = _write(tmp_path / "lag.csv", {"t_s": t, "x": np.sin(0.1 * t), "u": np.cos(0.1 * t)})
    assert dataset_from_logs([p], lag(1.0)).metadata["warnings"] == ["k is an example value"]
    assert dataset_from_logs([p], lag(2.0)).metadata["warnings"] == []
    plain = System("lag", [("x", "")], [("u", "")], lambda x, u, p: [-x[0] + u[0]])
    assert plain.params_warning() is None and dataset_from_logs([p], plain).metadata["warnings"] == []


# -- bad input -----------------------------------------------------------------------------
def _good_columns(n=30):
    t = np.arange(float(n))
    return {
        "t_s": t,
        "v_kmh": np.full(n, 36.0),
        "soc_pct": np.full(n, 80.0),
        "f_acc_n": np.ones(n),
        "f_brake_n": np.zeros(n),
    }


def _edit(path, line: int, column: str, value: str):
    lines = path.read_text().splitlines()
    j = lines[0].split(",").index(column)
    cells = lines[line - 1].split(",")
    cells[j] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "edit, flags, expected",
    [
        (("soc_pct", "nan"), [], ["column 'soc_pct', row 11 (line 12)", "'nan'"]),
        (("v_kmh", "-12"), [], ["column 'v_kmh', row 11", "negative", ">= 0"]),
        (("f_acc_n", "high"), [], ["column 'f_acc_n', row 11", "'high' is not a number"]),
        (("t_s", "3"), [], ["column 't_s', row 11", "not after", "increase"]),
        (None, ["--columns", "v_mps=v_kmh,soc_pct=v_kmh"], ["column 'v_kmh' is mapped twice"]),
        (None, ["--columns", "soc_pct=charge"], ["column 'charge'", "not in the file", "columns present"]),
        ("drop-soc", [], ["no column for soc_pct", "columns present: t_s, v_kmh", "--columns"]),
        ("both-speeds", [], ["could all be v_mps", "--columns v_mps="]),
        ("short", [], ["5 sample(s)", "at least 10"]),
        ("plain-speed", ["--columns", "v_mps=speed"], ["'speed'", "no unit", "v_mps=speed:mps", ":kmh"]),
    ],
    ids=[
        "nan",
        "negative-speed",
        "text",
        "time-backwards",
        "mapped-twice",
        "mapped-missing",
        "missing-column",
        "ambiguous",
        "too-short",
        "speed-without-unit",
    ],
)
def test_bad_log_is_a_one_line_error_and_nothing_is_written(tmp_path, capsys, edit, flags, expected):
    cols = _good_columns()
    if edit == "drop-soc":
        del cols["soc_pct"]
    if edit == "both-speeds":
        cols["speed_mph"] = cols["v_kmh"] / 1.609344
    if edit == "plain-speed":  # a km/h speed under a name without a unit must not pass as m/s
        cols["speed"] = cols.pop("v_kmh")
    path = _write(tmp_path / "log.csv", cols, slice(0, 5) if edit == "short" else None)
    if isinstance(edit, tuple):
        _edit(path, 12, *edit)
    out = tmp_path / "out"
    assert main(["identify", "--csv", str(path), *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and not out.exists()
    assert all(e in err for e in expected), err
    if edit not in (None, "plain-speed"):
        assert str(path) in err


def test_flag_combinations(tmp_path, capsys):
    path = _write(tmp_path / "log.csv", _good_columns())
    with pytest.raises(SystemExit) as exc:
        main(["identify", "--csv", str(path), "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    assert main(["identify", "--validation", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "--validation" in capsys.readouterr().err
    assert main(["identify", "--csv", str(path), "--quick", "--out", str(tmp_path / "o")]) == 2
    assert "--quick" in capsys.readouterr().err
    assert main(["identify", "--csv", str(path), "--max-gap", "3", "--out", str(tmp_path / "o")]) == 2
    assert "--resample" in capsys.readouterr().err
    assert main(["identify", "--csv", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "no such log file" in capsys.readouterr().err
    with pytest.raises(MissingFileError):
        read_log(tmp_path / "nope.csv", "general")


# -- dataset.json written by hand -----------------------------------------------------------
@pytest.fixture
def dataset_folder(tmp_path):
    ds = generate_dataset("lotka-volterra", n_train=1, duration_s=20.0, dt_s=0.1)
    return save_dataset(ds, tmp_path / "ds")


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda d: d.pop("files"), "missing 'files'"),
        (lambda d: d.pop("params"), "missing 'params'"),
        (lambda d: d.update(files=[f for f in d["files"] if f["role"] != "test"]), "no trajectory with role 'test'"),
        (lambda d: d.update(files=[]), "'files' must be a non-empty list"),
        (lambda d: d["files"][0].pop("role"), "files[0] needs 'role'"),
        (lambda d: d["files"][0].update(role="training"), "has role 'training'"),
        (lambda d: d.update(dt_s="1"), "'dt_s' must be"),
        (lambda d: d.update(params=[1, 2]), "'params' must be an object"),
    ],
    ids=["no-files", "no-params", "no-test", "empty-files", "no-role", "bad-role", "bad-dt", "bad-params"],
)
def test_hand_made_dataset_json_missing_a_field(dataset_folder, change, expected):
    path = dataset_folder / "dataset.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))
    with pytest.raises(DataError) as exc:
        load_dataset(dataset_folder)
    assert expected in str(exc.value) and str(path) in str(exc.value)


def test_dataset_json_with_unknown_parameters(dataset_folder):
    path = dataset_folder / "dataset.json"
    info = json.loads(path.read_text())
    info.update(model="general", params={"vehicle": {"mass": 1600}})
    path.write_text(json.dumps(info))
    with pytest.raises(DataError, match=r"'params': unknown vehicle parameter\(s\) \['mass'\]"):
        load_dataset(dataset_folder)


def test_dataset_json_naming_a_missing_csv(dataset_folder):
    (dataset_folder / "test_steps.csv").unlink()
    with pytest.raises(MissingFileError, match=r"files\[4\] \('test_steps'\) names 'test_steps.csv'"):
        load_dataset(dataset_folder)
