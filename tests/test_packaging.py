"""The release (issue 13): package data, fast start, light surrogate loading, quiet logs.

Start-up is checked by what is imported, never by wall time: each check runs in a fresh
interpreter and lists the heavy libraries that ended up in ``sys.modules``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sindyc_ev.cli import COMMANDS

HEAVY = ("pysindy", "sklearn", "cvxpy", "casadi", "scipy", "matplotlib", "osqp", "daqp", "joblib", "tqdm")


def _imported_after(code: str, cwd: Path) -> list[str]:
    probe = f"{code}\nimport sys\nprint('HEAVY=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=cwd, timeout=120)
    assert out.returncode == 0, out.stderr
    line = [s for s in out.stdout.splitlines() if s.startswith("HEAVY=")][-1]
    return [m for m in line[len("HEAVY=") :].split(",") if m]


def test_help_imports_nothing_heavy(tmp_path):
    assert _imported_after("from sindyc_ev.cli import build_parser\nbuild_parser()", tmp_path) == []


@pytest.mark.parametrize("command", [c.replace("_", "-") if c != "listing" else "list" for c in COMMANDS])
def test_every_command_help_imports_nothing_heavy(command, tmp_path):
    code = (
        "import contextlib, io\nfrom sindyc_ev.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    try:\n        main([{command!r}, '--help'])\n    except SystemExit as e:\n"
        "        assert e.code == 0, e.code"
    )
    assert _imported_after(code, tmp_path) == []


def test_python_dash_m_runs_the_cli(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "sindyc_ev", "--version"], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 0
    import sindyc_ev

    assert out.stdout.strip() == f"sindyc-ev {sindyc_ev.__version__}"


@pytest.fixture(scope="module")
def surrogate_file(tmp_path_factory):
    from sindyc_ev.ev.data import small_dataset_path
    from sindyc_ev.identification import SINDyCEstimator, load_dataset, save_surrogate

    ds = load_dataset(small_dataset_path())
    est = SINDyCEstimator(library="poly2").fit(ds.trajectories("train"), validation=ds.trajectories("validation"))
    return save_surrogate(est.surrogate_, tmp_path_factory.mktemp("sur") / "surrogate.json"), est.surrogate_


def test_load_surrogate_and_step_import_no_identification_or_qp_library(surrogate_file, tmp_path):
    path, sur = surrogate_file
    x, u = [0.0, 12.0, 80.0], [800.0, 0.0]
    code = (
        f"from sindyc_ev.identification.export import load_surrogate\n"
        f"s = load_surrogate({str(path)!r})\n"
        f"print('STEP=' + repr(s.step({x!r}, {u!r}).tolist()))\n"
        f"print('RHS=' + repr(s.rhs({x!r}, {u!r}).tolist()))"
    )
    probe = f"{code}\nimport sys\nprint('HEAVY=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = dict(s.split("=", 1) for s in out.stdout.splitlines() if "=" in s)
    assert lines["HEAVY"] == ""  # neither pysindy, scikit-learn, CVXPY, CasADi nor scipy
    # the same numbers as in this process (where pysindy is loaded)
    assert json.loads(lines["STEP"]) == pytest.approx(sur.step(x, u).tolist(), rel=1e-12)
    assert json.loads(lines["RHS"]) == pytest.approx(sur.rhs(x, u).tolist(), rel=1e-12)


def test_casadi_is_imported_only_when_asked_for(surrogate_file, tmp_path):
    path, _ = surrogate_file
    code = (
        f"from sindyc_ev.identification.export import load_surrogate\n"
        f"s = load_surrogate({str(path)!r})\nf = s.casadi_rhs()"
    )
    assert "casadi" in _imported_after(code, tmp_path)


def test_shipped_data_load_from_any_working_directory(tmp_path):
    code = (
        "from sindyc_ev.ev.cycles import load_cycle\nfrom sindyc_ev.ev.epa import load_epa_tests\n"
        "from sindyc_ev.ev.data import small_dataset_path\nfrom sindyc_ev.identification import load_dataset\n"
        "c = load_cycle('ftp75'); assert c.time_s.size == 1875\n"
        "assert len(load_epa_tests()) == 206\n"
        "ds = load_dataset(small_dataset_path()); assert ds.trajectories('train')"
    )
    _imported_after(code, tmp_path)


def test_data_files_are_package_data():
    import sindyc_ev
    from sindyc_ev.ev.cycles import CYCLE_NAMES, DATA_DIR
    from sindyc_ev.ev.data import data_path

    package = Path(sindyc_ev.__file__).resolve().parent
    assert DATA_DIR == package / "ev" / "data" / "cycles"
    for name in CYCLE_NAMES:
        assert data_path("cycles", f"{name}.csv").is_file()
    assert (package / "py.typed").is_file()
    with pytest.raises(sindyc_ev.errors.MissingFileError, match="reinstall"):
        data_path("cycles", "nope.csv")


def test_pyproject_single_sources_the_version_and_lists_package_data():
    import tomllib

    root = Path(__file__).resolve().parents[1]
    meta = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "sindyc_ev.__version__"}
    assert meta["project"]["license"] == "MIT"
    assert "cvxpy" not in [d.split(">")[0].split("=")[0] for d in meta["project"]["dependencies"]]
    assert {"test", "dask", "notebooks", "docs"} <= set(meta["project"]["optional-dependencies"])


def test_progress_bars_only_on_a_terminal(monkeypatch):
    import argparse
    import io

    from sindyc_ev.cli._common import show_progress

    monkeypatch.setattr(sys, "stderr", io.StringIO())  # a log file, not a terminal
    assert show_progress(argparse.Namespace(no_progress=False)) is False

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", Tty())
    assert show_progress(argparse.Namespace(no_progress=False)) is True
    assert show_progress(argparse.Namespace(no_progress=True)) is False


def test_lazy_namespaces_give_the_functions_not_the_submodules(tmp_path):
    # ``rollout`` is both a submodule and the function it defines; importing the submodule
    # first (metrics does) must not replace the function in the package namespace
    code = (
        "import sindyc_ev.identification.metrics\nfrom sindyc_ev.identification import rollout\n"
        "assert callable(rollout) and rollout.__module__ == 'sindyc_ev.identification.rollout', rollout\n"
        "import sindyc_ev.identification as ident, sindyc_ev.control as ctl\n"
        "missing = [n for m in (ident, ctl) for n in m.__all__ if not hasattr(m, n)]\n"
        "assert not missing, missing\n"
        "assert all(not isinstance(getattr(m, n), type(ident)) for m in (ident, ctl) for n in m.__all__)"
    )
    _imported_after(code, tmp_path)
