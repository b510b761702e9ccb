"""Every bad input gets a clear error (issue 14): a table of bad inputs through the command line.

Each case runs ``sindyc_ev.cli.main`` in-process on files built in ``tmp_path`` and asserts exit
code 2, a message on stderr naming the problem (a regex per case), no traceback, and that the
``--out`` folder was not created. Every case fails before any long work (no plan, no fit).
"""

from __future__ import annotations

import copy
import json
import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.ev.cycles import CYCLE_NAMES, load_cycle

ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "default.toml"


def _cycle(rows) -> str:
    return "t_s,speed_mps\n" + "".join(f"{t},{v}\n" for t, v in rows)


def _surrogate_dict() -> dict:
    """A valid linear surrogate (fitted once per session) as a dict."""
    if not hasattr(_surrogate_dict, "cache"):
        from sindyc_ev.ev.data import small_dataset_path
        from sindyc_ev.identification import SINDyCEstimator, load_dataset
        from sindyc_ev.identification.export import surrogate_to_dict

        ds = load_dataset(small_dataset_path())
        est = SINDyCEstimator(library="linear", thresholds=(0.0,)).fit(
            ds.trajectories("train"), validation=ds.trajectories("validation")
        )
        _surrogate_dict.cache = surrogate_to_dict(est.surrogate_)
    return copy.deepcopy(_surrogate_dict.cache)


def _mutated(change) -> str:
    data = _surrogate_dict()
    change(data)
    return json.dumps(data)


def _set(path, value):
    def change(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return change


def _sparse(path, size=51 * 1024 * 1024):
    """A file of ``size`` bytes that uses no disk (a hole)."""
    with path.open("wb") as fh:
        fh.truncate(size)


def _dataset_without_files(folder):
    folder.mkdir()
    (folder / "dataset.json").write_text(
        json.dumps(
            {
                "schema": "sindyc-ev/identification-dataset",
                "schema_version": 1,
                "model": "general",
                "dt_s": 1.0,
                "params": {},
            }
        )
    )


def _dataset_json_folder(folder):
    (folder / "dataset.json").mkdir(parents=True)


#: Bad files: name -> how to build it in a folder (text, or a callable of the path).
FILES = {
    "folder": lambda p: p.mkdir(),
    "nope.csv": None,  # absent
    "unreadable.csv": lambda p: (p.write_text(_cycle([(0, 0), (1, 1), (2, 2)])), p.chmod(0)),
    "unreadable.json": lambda p: (p.write_text(_mutated(lambda d: None)), p.chmod(0)),
    "unreadable.toml": lambda p: (p.write_text("[mpc]\nhorizon_steps = 10\n"), p.chmod(0)),
    "big_field.csv": "t_s,speed_mps\n0," + "1" * 200_000 + "\n1,2\n2,0\n",
    "ms.csv": _cycle((1000 * i, 5 + i % 3) for i in range(50)),
    "t_ms.csv": "t_ms,speed_mps\n0,0\n1000,1\n2000,2\n",
    "kmh_as_mps.csv": _cycle((i, min(54, 15 * i)) for i in range(60)),  # 15 "m/s²": km/h read as m/s
    "fast.csv": _cycle((i, min(80, 2 * i)) for i in range(60)),  # a gentle ramp to 80 m/s = 288 km/h
    "two.csv": _cycle([(0, 0), (1, 1)]),
    "dup_time.csv": _cycle([(0, 0), (1, 1), (1, 2), (2, 0)]),
    "nan.csv": _cycle([(0, 0), (1, "nan"), (2, 0)]),
    "negative.csv": _cycle([(0, 0), (1, -3), (2, 0)]),
    "binary.csv": lambda p: p.write_bytes(b"t_s,speed_mps\n\xff\xfe\x00\x01\n"),
    "rows.csv": _cycle((i, 1) for i in range(200_001)),
    "reference.csv": "t_s,prey,predator\n0,10,5\n1,10,5\n2,10,5\n",
    "deep.json": "[" * 100_000 + "]" * 100_000,
    "huge.json": _sparse,
    "params_x.json": lambda p: p.write_text(_mutated(_set(["params"], "x"))),
    "dt0.json": lambda p: p.write_text(_mutated(_set(["dt_s"], 0))),
    "library_spaces.json": lambda p: p.write_text(_mutated(_set(["library", "name"], "poly  2"))),
    "short_scale.json": lambda p: p.write_text(_mutated(_set(["scaling", "x_scale"], [1.0]))),
    "nan_coefficient.json": lambda p: p.write_text(
        _mutated(lambda d: d["coefficients"][0].__setitem__(0, float("nan")))
    ),
    "no_files": _dataset_without_files,
    "dataset_json_folder": _dataset_json_folder,
    "soc.toml": "[mpc]\nmin_soc_pct = 95\n",  # the trip starts at 90 %
    "seed.toml": "[identification]\nseed = -1\n",
    "horizon.toml": "[mpc]\nhorizon_steps = 10000\n",
    "quick_n_train.toml": "[identification]\nquick_n_train = 1000000000\n",
    "quick_duration.toml": "[study]\nquick_duration_s = 1\n",
    "road_seed.toml": "[road]\nperturbed_seeds = [-4]\n",
    "factory.py": "def boom():\n    raise RuntimeError('the factory failed on purpose')\n",
    "big_int.toml": "[mpc]\nhorizon_steps = 1" + "0" * 400 + "\n",
    "big_int_params.toml": "[vehicle]\nmass_kg = 1" + "0" * 400 + "\n",
    "long_value.toml": "[study]\nmodel = '" + "PASSWORD" * 40 + "'\n",
    "long_key.toml": "[study]\n" + "SECRETKEY" * 40 + " = 1\n",
    "big_int.json": lambda p: p.write_text(_mutated(_set(["dt_s"], 10**400))),
    "digits_5000.json": lambda p: p.write_text('{"huge": 1' + "0" * 5000 + ", " + _mutated(lambda d: None)[1:]),
    "pendulum_ref.csv": "t_s,theta_rad\n0,0\n2,0.5\n",
    "dup_columns.csv": "t_s,theta_rad,theta_rad\n0,0,0\n2,0.5,0.5\n",
    "roads.toml": "[road]\nperturbed_seeds = [" + ", ".join(map(str, range(1000))) + "]\n",
    "rows_200000.csv": _cycle((i, 1) for i in range(200_000)),
    "ref_tiny_step.csv": "t_s,theta_rad\n0,0\n1e-6,0\n2e-6,0\n1,0\n",  # a 1e-6 s step: 1e6 steps
    "ref_1e7_s.csv": "t_s,theta_rad\n0,0\n5e6,0\n1e7,0\n",
    "features_1e5.json": lambda p: p.write_text(
        _mutated(lambda d: d.__setitem__("coefficients", [[0.0] * 100_000 for _ in d["coefficients"]]))
    ),
}

LV = ["--controller", "nmpc", "--model", "lotka-volterra"]
MPC = ["mpc", "--controller", "qp", "--duration", "20"]
SUR = ["track", *LV, "--reference", "{reference.csv}", "--surrogate"]

#: (id, argv with {file} placeholders and OUT, regex the message must match)
CASES = [
    # unreadable files, folders given as files, missing files: every file input
    ("cycle-folder", ["plan", "--cycle", "{folder}"], r"folder, not a cycle file"),
    ("cycle-missing", ["plan", "--cycle", "{nope.csv}"], r"no such file: .*nope\.csv"),
    ("cycle-unreadable", ["plan", "--cycle", "{unreadable.csv}"], r"unreadable\.csv: permission denied"),
    ("surrogate-folder", [*SUR, "{folder}"], r"folder, not a surrogate file"),
    ("surrogate-missing", [*SUR, "{nope.csv}"], r"no such surrogate file"),
    ("surrogate-unreadable", [*SUR, "{unreadable.json}"], r"permission denied"),
    ("prediction-folder", [*MPC, "--prediction", "{folder}/"], r"folder, not a surrogate file"),
    ("prediction-unreadable", [*MPC, "--prediction", "{unreadable.json}"], r"permission denied"),
    ("config-folder", ["config", "--check", "{folder}"], r"configuration file .* is a directory"),
    ("config-missing", ["config", "--check", "{nope.csv}"], r"configuration file .*nope\.csv not found"),
    ("config-unreadable", ["config", "--check", "{unreadable.toml}"], r"permission denied"),
    ("params-folder", ["plan", "--cycle", "ftp75", "--params", "{folder}"], r"parameter file .* is a directory"),
    ("params-unreadable", ["plan", "--cycle", "ftp75", "--params", "{unreadable.toml}"], r"permission denied"),
    ("data-is-a-file", ["identify", "--data", "{two.csv}"], r"is a file, not a dataset folder"),
    ("data-missing", ["identify", "--data", "{nope.csv}"], r"no such dataset folder"),
    ("data-dataset-json-folder", ["identify", "--data", "{dataset_json_folder}"], r"folder, not a dataset file"),
    ("csv-folder", ["identify", "--csv", "{folder}"], r"folder, not a log file"),
    ("csv-unreadable", ["identify", "--csv", "{unreadable.csv}"], r"permission denied"),
    ("reference-folder", ["track", *LV, "--reference", "{folder}"], r"folder, not a reference file"),
    ("reference-unreadable", ["track", *LV, "--reference", "{unreadable.csv}"], r"permission denied"),
    (
        "track-fallback-share-2",
        ["track", *LV, "--reference", "{reference.csv}", "--max-fallback-share", "2"],
        r"--max-fallback-share .* in \[0, 1\], got 2",
    ),
    # sizes, fields and nesting beyond any real file
    ("cycle-field-over-128KB", ["plan", "--cycle", "{big_field.csv}"], r"line 2: a field longer than 131,072"),
    ("log-field-over-128KB", ["identify", "--csv", "{big_field.csv}"], r"field longer than 131,072"),
    ("reference-field-over-128KB", ["track", *LV, "--reference", "{big_field.csv}"], r"field longer than"),
    ("cycle-200001-rows", ["plan", "--cycle", "{rows.csv}"], r"more than 200,000 data rows"),
    ("cycle-binary", ["plan", "--cycle", "{binary.csv}"], r"not a UTF-8 text file"),
    ("json-nested-100000", [*SUR, "{deep.json}"], r"nested deeper than 64 levels"),
    ("json-nested-100000-prediction", [*MPC, "--prediction", "{deep.json}"], r"nested deeper than 64"),
    ("json-over-50MB", [*SUR, "{huge.json}"], r"51\.0 MB is larger than the 50 MB"),
    # surrogate fields
    ("surrogate-params-x", [*MPC, "--prediction", "{params_x.json}"], r"field 'params' must be an object"),
    ("surrogate-dt-0", [*SUR, "{dt0.json}"], r"field 'dt_s' must be .* > 0, got 0"),
    (
        "surrogate-library-spaces",
        [*SUR, "{library_spaces.json}"],
        r"'poly  2' is not a library name; the registered libraries are linear, poly2, poly3, physics",
    ),
    ("surrogate-short-scaling", [*SUR, "{short_scale.json}"], r"field 'scaling.x_scale' must be a list of 2"),
    ("surrogate-nan-coefficient", [*SUR, "{nan_coefficient.json}"], r"field 'coefficients\[0\]\[0\]' .*nan"),
    (
        "prediction-library-spaces",
        [*MPC, "--prediction", "poly  2"],
        r"--prediction 'poly  2' is neither 'true', a registered library \(linear, poly2, poly3, physics",
    ),
    # dataset.json
    ("dataset-json-without-files", ["identify", "--data", "{no_files}"], r"missing 'files'"),
    # cycles that are not a car's speed trace in m/s and seconds
    ("cycle-time-in-ms", ["plan", "--cycle", "{ms.csv}"], r"median time step is 1000 s; t_s must be in seconds"),
    ("cycle-t_ms-column", ["plan", "--cycle", "{t_ms.csv}"], r"t_s must be in seconds"),
    (
        "cycle-kmh-labelled-mps",
        ["plan", "--cycle", "{kmh_as_mps.csv}"],
        r"\|dv/dt\| = 15\.0 m/s².*name the column speed_kmh",
    ),
    ("cycle-peak-288-kmh", ["plan", "--cycle", "{fast.csv}"], r"peak speed 80\.0 m/s .*speed_kmh"),
    ("cycle-2-samples", ["plan", "--cycle", "{two.csv}"], r"at least 3 samples, got 2"),
    ("cycle-duplicate-time", ["plan", "--cycle", "{dup_time.csv}"], r"line 4: time 1 s does not increase"),
    ("cycle-nan", ["plan", "--cycle", "{nan.csv}"], r"line 3: speed is nan"),
    ("cycle-negative-speed", ["plan", "--cycle", "{negative.csv}"], r"negative speed -3 m/s"),
    # flags
    ("identify-dt-0", ["identify", "--dt", "0"], r"--dt is the sample interval in s, a finite number > 0"),
    ("identify-dt-negative", ["identify", "--dt", "-1"], r"--dt .* > 0 .*got -1"),
    ("identify-dt-with-data", ["identify", "--data", "{no_files}", "--dt", "0"], r"--dt describe\(s\) simulated"),
    ("identify-n-train-0", ["identify", "--n-train", "0"], r"--n-train is the number of training runs"),
    (
        "identify-library-spaces",
        ["identify", "--library", "poly  2"],
        r"argument --library: library 'poly  2': 'poly  2' is not a part of a library spec; give a registered name",
    ),
    ("noise-without-value", ["identify-data", "--noise", "v_mps"], r"--noise expects NAME=VALUE pairs.*'v_mps'"),
    ("noise-nan", ["identify-data", "--noise", "v_mps=nan"], r"--noise v_mps=nan: .*finite number >= 0"),
    ("noise-negative", ["identify-data", "--noise", "v_mps=-1"], r"--noise v_mps=-1"),
    (
        "noise-unknown-state",
        ["identify-data", "--noise", "unknown_state=0.1"],
        r"unknown state\(s\) \['unknown_state'\]",
    ),
    ("n-train-0", ["identify-data", "--n-train", "0"], r"--n-train .* >= 1 \(leave the flag out"),
    ("n-train-huge", ["identify-data", "--n-train", "5000"], r"safety bound 1000 .*--no-limits"),
    ("duration-0", ["identify-data", "--duration", "0"], r"--duration is the length of each training run"),
    ("duration-negative", ["simulate", "--model", "general", "--duration", "-5"], r"--duration .*got -5"),
    ("seed-negative", ["identify-data", "--seed", "-1"], r"--seed must be an integer >= 0"),
    ("mpc-noise-nan", ["mpc", "--controller", "nmpc", "--noise", "v_mps=nan"], r"--noise v_mps=nan"),
    ("mpc-duration-1", ["mpc", "--controller", "nmpc", "--duration", "1"], r"--duration 1 s is too short"),
    ("mpc-duration-0", ["mpc", "--controller", "nmpc", "--duration", "0"], r"--duration .* > 0"),
    ("road-deviation-nan", ["mpc", "--controller", "nmpc", "--road-deviation", "nan"], r"--road-deviation .*nan"),
    ("road-deviation-negative", ["mpc", "--controller", "nmpc", "--road-deviation", "-1"], r"--road-deviation"),
    ("road-deviation-inf", ["compare", "--road-deviation", "inf"], r"--road-deviation .*got inf"),
    ("horizon-huge", ["mpc", "--controller", "nmpc", "--horizon", "10000"], r"--horizon 10000 is above .*--no-limits"),
    ("horizon-zero", ["compare", "--horizon", "0"], r"--horizon .*>= 1, got 0"),
    # configurations
    (
        "config-soc-floor-above-start",
        ["config", "--check", "{soc.toml}"],
        r"\[mpc\] min_soc_pct: 95 % is at or above the trip's initial SOC \(\[study\] soc0_pct = 90 %\)",
    ),
    ("config-negative-seed", ["config", "--check", "{seed.toml}"], r"\[identification\] seed: must be >= 0"),
    ("config-negative-road-seed", ["config", "--check", "{road_seed.toml}"], r"\[road\] perturbed_seeds: .*-4"),
    (
        "config-horizon-10000",
        ["config", "--check", "{horizon.toml}"],
        r"\[mpc\] horizon_steps: 10000 is above 500 .*\[limits\] lift = true",
    ),
    (
        "config-quick-n-train-1e9",
        ["config", "--check", "{quick_n_train.toml}"],
        r"\[identification\] quick_n_train: 1,000,000,000 is above 1,000",
    ),
    (
        "config-quick-duration-1",
        ["config", "--check", "{quick_duration.toml}"],
        r"\[study\] quick_duration_s: 1 s is too short for a plan",
    ),
    # issue 25's third round: flags named, silent wrongs refused
    (
        "limits-inverted",
        ["track", *LV, "--reference", "{reference.csv}", "--limits", "predator=5:1"],
        r"--limits: the lower limit of 'predator' must be below the upper one",
    ),
    (
        "limits-nan",
        ["track", *LV, "--reference", "{reference.csv}", "--limits", "predator=nan:1"],
        r"--limits: the limits of 'predator' must be finite",
    ),
    ("controllers-empty", ["compare", "--controllers", ",", "--duration", "20"], r"--controllers names no controller"),
    ("distance-error-negative", [*MPC, "--max-distance-error", "-1"], r"--max-distance-error .* >= 0, got -1"),
    # everything bounded (item 3): the number and the safety bound named, before any work
    (
        "track-step-1e-6",
        ["track", "--model", "pendulum", "--controller", "nmpc", "--reference", "{ref_tiny_step.csv}", "--dt", "1e-6"],
        r"--reference .*ref_tiny_step\.csv \(1 s at a step of 1e-06 s.*: 1,000,000 closed-loop steps is above the "
        r"safety bound 100,000 .*--no-limits",
    ),
    (
        "track-reference-1e7-s",
        ["track", "--model", "pendulum", "--controller", "nmpc", "--reference", "{ref_1e7_s.csv}", "--dt", "1"],
        r"1e\+07 s at a step of 1 s, --dt\): 10,000,000 closed-loop steps",
    ),
    (
        "surrogate-1e5-features",
        [*SUR, "{features_1e5.json}"],
        r"--surrogate .*features_1e5\.json: 100,000 library features is above the safety bound 5,000",
    ),
    (
        "prediction-1e5-features",
        [*MPC, "--prediction", "{features_1e5.json}"],
        r"--prediction .*: 100,000 library features is above the safety bound 5,000 .*--no-limits",
    ),
    (
        "campaign-scenarios-1e6",
        ["campaign", "--scenarios", "1000000"],
        r"--scenarios: 1,000,000 scenarios is above the safety bound 10,000 .*--no-limits",
    ),
    (
        "plan-cycle-200000-rows",
        ["plan", "--cycle", "{rows_200000.csv}"],
        r"--cycle rows_200000: 200,000 cycle samples for the full-trip planner is above the safety bound 20,000",
    ),
    (
        "mpc-cycle-200000-rows",
        ["mpc", "--controller", "qp", "--cycle", "{rows_200000.csv}"],
        r"--cycle rows_200000: 200,000 cycle samples .* 20,000",
    ),
    ("campaign-cycle-200000-rows", ["campaign", "--cycle", "{rows_200000.csv}"], r"--cycle rows_200000: 200,000"),
    ("campaign-step-budget-0", ["campaign", "--step-budget", "0"], r"--step-budget is the wall budget .*got 0"),
    # user problems, not bugs (item 5)
    (
        "system-factory-raises",
        ["simulate", "--system", "{factory.py}:boom", "--duration", "2"],
        r"--system .*factory\.py:boom: calling boom\(\) in .*factory\.py failed: RuntimeError: the factory failed",
    ),
    (
        "toml-integer-400-digits",
        ["config", "--check", "{big_int.toml}"],
        r"big_int\.toml: mpc\.horizon_steps is an integer of more than 19 digits",
    ),
    (
        "params-integer-400-digits",
        ["plan", "--cycle", "ftp75", "--params", "{big_int_params.toml}"],
        r"vehicle\.mass_kg is an integer of more than 19 digits",
    ),
    ("json-integer-400-digits", [*SUR, "{big_int.json}"], r"big_int\.json: dt_s is an integer of more than 19 digits"),
    ("json-integer-5000-digits", [*MPC, "--prediction", "{digits_5000.json}"], r"an integer of thousands of digits"),
    (
        "config-long-value-not-echoed",
        ["config", "--check", "{long_value.toml}"],
        r"\[study\] model: .*got 'PASSWORDPASSWORD[A-Z]{0,30}… \(322 characters\)$",
    ),
    (
        "config-long-key-not-echoed",
        ["config", "--check", "{long_key.toml}"],
        r"unknown key 'SECRETKEY[A-Z]{0,30}… \(362 characters\) in section \[study\]",
    ),
    # silent wrongs and unnamed flags (item 6)
    (
        "track-x0-outside-bounds",
        [
            "track",
            "--model",
            "pendulum",
            "--controller",
            "nmpc",
            "--reference",
            "{pendulum_ref.csv}",
            "--x0",
            "theta_rad=1e6",
        ],
        r"--x0 theta_rad=1e\+06 is outside its bounds \[-3, 3\]",
    ),
    (
        "track-x0-nan",
        [
            "track",
            "--model",
            "pendulum",
            "--controller",
            "nmpc",
            "--reference",
            "{pendulum_ref.csv}",
            "--x0",
            "theta_rad=nan",
        ],
        r"--x0 theta_rad=nan is outside its bounds .*not finite",
    ),
    (
        "track-duplicated-reference-column",
        ["track", "--model", "pendulum", "--controller", "nmpc", "--reference", "{dup_columns.csv}"],
        r"\['theta_rad'\] appear more than once",
    ),
    ("plan-soc0-150", ["plan", "--cycle", "ftp75", "--soc0", "150"], r"--soc0 150 % is outside .*\[30, 100\] %"),
    ("plan-soc0-nan", ["plan", "--cycle", "ftp75", "--soc0", "nan"], r"--soc0 nan % is outside"),
    (
        "simulate-dt-above-duration",
        ["simulate", "--model", "pendulum", "--duration", "2", "--dt", "5"],
        r"--duration 2 s must cover at least two steps of --dt 5 s",
    ),
    (
        "identify-data-dt-above-duration",
        ["identify-data", "--model", "pendulum", "--duration", "2", "--dt", "5"],
        r"--duration 2 s must cover at least two steps of --dt 5 s",
    ),
    (
        "track-dt-above-reference",
        ["track", "--model", "pendulum", "--controller", "nmpc", "--reference", "{pendulum_ref.csv}", "--dt", "5"],
        r"--reference .*pendulum_ref\.csv spans 2 s, less than one controller step of 5 s \(--dt\)",
    ),
    (
        "config-1000-roads",
        ["config", "--check", "{roads.toml}"],
        r"\[road\] perturbed_seeds: 1,000 roads are above 100; .*\[limits\] lift = true",
    ),
    (
        "track-step-budget-0",
        ["track", *LV, "--reference", "{reference.csv}", "--step-budget", "0"],
        r"--step-budget is the wall budget .*got 0",
    ),
]
_NEEDS_PERMISSIONS = {
    "cycle-unreadable",
    "surrogate-unreadable",
    "prediction-unreadable",
    "config-unreadable",
    "params-unreadable",
    "csv-unreadable",
    "reference-unreadable",
}


def _build(folder, names):
    """Build the files ``names`` in ``folder``; a ``{name: path}`` map."""
    paths = {}
    for name in names:
        path = folder / name
        make = FILES[name]
        if isinstance(make, str):
            path.write_text(make)
        elif make is not None:
            make(path)
        paths[name] = str(path)
    return paths


def _as_a_user(monkeypatch) -> None:
    """Root reads a file of mode 000; answer for it what the kernel answers any other user: ``os.access``
    says it cannot be read and opening it raises ``PermissionError``. Every other path is left as it is."""
    import builtins
    import io
    import stat

    def unreadable(path) -> bool:
        try:
            return isinstance(path, (str, bytes, os.PathLike)) and stat.S_IMODE(os.stat(path).st_mode) == 0
        except OSError:
            return False

    real_access, real_open = os.access, io.open

    def access(path, mode, *args, **kwargs):
        return False if mode & os.R_OK and unreadable(path) else real_access(path, mode, *args, **kwargs)

    def open_(file, *args, **kwargs):
        if unreadable(file):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)
    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", open_)


@pytest.mark.parametrize("argv, pattern", [pytest.param(a, p, id=c) for c, a, p in CASES])
def test_bad_input_is_a_clear_error(argv, pattern, tmp_path, capsys, monkeypatch, request):
    if ROOT and request.node.callspec.id in _NEEDS_PERMISSIONS:
        _as_a_user(monkeypatch)
    files = _build(tmp_path, sorted({m for a in argv for m in re.findall(r"\{([^}]+)\}", a)}))
    out = tmp_path / "out"
    full = [re.sub(r"\{([^}]+)\}", lambda m: files[m.group(1)], a) for a in argv]
    full += [] if argv[0] == "config" else ["--out", str(out)]
    try:
        code = main(full)
        one_line = True
    except SystemExit as exc:  # argparse's own errors (an invalid choice): usage, then the message
        code, one_line = exc.code, False
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and "internal error" not in err, err
    assert not one_line or len(err.strip().splitlines()) == 1, err
    assert re.search(pattern, err, flags=re.MULTILINE), err
    assert not out.exists()
    assert len(err) < 2000, err  # no file's content echoed


def test_case_table_is_large_enough():
    assert len(CASES) >= 30 and len({c[0] for c in CASES}) == len(CASES)


# -- controls: valid inputs load exactly as before -----------------------------------------------
@pytest.mark.parametrize("name", CYCLE_NAMES)
def test_shipped_cycles_load_by_name_and_as_user_csv(name, tmp_path):
    cycle = load_cycle(name)
    accel = np.abs(np.diff(cycle.speed_mps) / np.diff(cycle.time_s))
    assert accel.max() < 4.0 and cycle.peak_speed_mps < 40.0 and cycle.dt_s == 1.0  # US06: 3.76 m/s²
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning for a real cycle
        back = load_cycle(cycle.to_csv(tmp_path / f"{name}.csv"))
    np.testing.assert_array_equal(back.speed_mps, cycle.speed_mps)
    np.testing.assert_array_equal(back.time_s, cycle.time_s)


def test_coarse_cycle_loads_with_a_warning(tmp_path):
    path = tmp_path / "coarse.csv"
    path.write_text(_cycle((20 * i, 5 + i % 2) for i in range(30)))
    with pytest.warns(UserWarning, match="median time step is 20 s"):
        assert len(load_cycle(path)) == 30


def test_no_limits_lifts_the_size_bounds():
    import argparse

    from sindyc_ev.cli._common import MAX_SCENARIOS, check_size
    from sindyc_ev.errors import UsageError

    with pytest.raises(UsageError, match="above the safety bound"):
        check_size(MAX_SCENARIOS + 1, MAX_SCENARIOS, "--scenarios", "scenarios", argparse.Namespace())
    check_size(MAX_SCENARIOS + 1, MAX_SCENARIOS, "--scenarios", "scenarios", argparse.Namespace(no_limits=True))
    check_size(MAX_SCENARIOS, MAX_SCENARIOS, "--scenarios", "scenarios", argparse.Namespace())


def test_limits_lift(tmp_path, capsys):
    lifted = tmp_path / "lifted.toml"
    lifted.write_text("[mpc]\nhorizon_steps = 600\n[limits]\nlift = true\n")
    assert main(["config", "--check", str(lifted), "--no-comments"]) == 0
    assert "[limits]\nlift = true" in capsys.readouterr().out
    assert main(["config", "--check", str(DEFAULT_CONFIG)]) == 0


def test_force_never_replaces_a_folder_the_command_reads(tmp_path, capsys):
    """Inputs are sacred: an --out that holds, or lies inside, an input is refused before any work."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "MANIFEST.json").write_text("{}")
    ref = run / "ref.csv"
    ref.write_text("t_s,theta_rad\n0,0\n2,0.5\n")
    argv = [
        "track",
        "--model",
        "pendulum",
        "--controller",
        "nmpc",
        "--reference",
        str(ref),
        "--force",
        "--out",
        str(run),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "holds" in err and "which this command reads" in err and "--force would delete it" in err
    assert ref.read_text() == "t_s,theta_rad\n0,0\n2,0.5\n"
    # an output folder inside a dataset folder the command reads
    assert main(["identify", "--model", "pendulum", "--data", str(run), "--out", str(run / "id")]) == 2
    assert "is inside" in capsys.readouterr().err and not (run / "id").exists()


def test_a_failed_command_removes_the_parent_folders_it_created(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "run"
    assert (
        main(
            [
                "track",
                "--model",
                "pendulum",
                "--controller",
                "nmpc",
                "--reference",
                str(tmp_path / "missing.csv"),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert not (tmp_path / "a").exists()
    # a command that succeeds keeps them, with its output
    ref = tmp_path / "ref.csv"
    ref.write_text("t_s,theta_rad\n0,0\n2,0.5\n")
    assert (
        main(
            [
                "track",
                "--model",
                "pendulum",
                "--controller",
                "nmpc",
                "--reference",
                str(ref),
                "--dt",
                "0.1",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "metrics.json").is_file()


@pytest.mark.parametrize("out", ["run/sub/..", "run/.."])
def test_an_out_ending_in_dot_dot_is_refused(tmp_path, monkeypatch, capsys, out):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run" / "sub").mkdir(parents=True)
    assert main(["simulate", "--model", "pendulum", "--duration", "2", "--out", out]) == 2
    assert "names no folder of its own" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["sub"]


def test_a_full_disk_is_the_users_problem_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    import errno

    import sindyc_ev.io as io

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "run" / "MANIFEST.json"))

    monkeypatch.setattr(io, "_write_manifest", full)
    assert main(["simulate", "--model", "pendulum", "--duration", "2", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "the disk is full" in err and "Traceback" not in err and "bug" not in err
    assert not any(tmp_path.iterdir())


def _lock_held_by(tmp_path, out, argv):
    """A lock file of ``out`` naming a live process started with ``argv`` (its pid, the process)."""
    import subprocess
    import time

    proc = subprocess.Popen(argv)
    # until the child has exec'd, /proc/PID/cmdline is the forking test worker's (the lock's check reads it)
    cmdline, deadline = Path(f"/proc/{proc.pid}/cmdline"), time.monotonic() + 10.0
    while cmdline.exists() and argv[-1].encode() not in cmdline.read_bytes() and time.monotonic() < deadline:
        time.sleep(0.01)
    (tmp_path / f".{out.name}.lock").write_text(f"{proc.pid}\n")
    return proc


def test_a_lock_held_by_a_reused_pid_is_stale(tmp_path, capsys):
    """A lock's pid that now runs something else than sindyc-ev does not hold the lock."""
    out = tmp_path / "run"
    proc = _lock_held_by(tmp_path, out, ["sleep", "60"])
    try:
        assert main(["simulate", "--model", "pendulum", "--duration", "2", "--out", str(out)]) == 0
    finally:
        proc.kill()
        proc.wait()
    assert (out / "summary.json").is_file() and not (tmp_path / ".run.lock").exists()


def test_a_live_lock_says_how_to_clear_it(tmp_path, capsys):
    import sys

    out = tmp_path / "run"
    proc = _lock_held_by(tmp_path, out, [sys.executable, "-c", "import time; time.sleep(60)", "sindyc-ev"])
    try:
        assert main(["simulate", "--model", "pendulum", "--duration", "2", "--out", str(out)]) == 2
    finally:
        proc.kill()
        proc.wait()
    err = capsys.readouterr().err
    assert f"another sindyc-ev process (pid {proc.pid})" in err and f"rm {tmp_path / '.run.lock'}" in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    assert (tmp_path / ".run.lock").read_text() == f"{proc.pid}\n"  # someone else's lock is left alone
