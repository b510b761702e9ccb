"""Data files never execute code: a surrogate or dataset naming a Python file does not import it.

A system file that would leave a marker when imported is identified once (its explicit
``--system`` is the only way any code of it may run); afterwards the marker is removed and
every command and loader is given only the data files: none may import the file again.
"""

import json

import pytest

from sindyc_ev.cli import main
from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification import load_dataset, load_surrogate

SYSTEM_FILE = """
from pathlib import Path
Path(__file__).with_name("IMPORTED").write_text("this file ran")
from sindyc_ev import System
def rhs(x, u, p):
    return [x[1], -p["k"] * x[0] - 0.3 * x[1] + u[0]]
osc = System("osc", states=[("x_m", "m"), ("v_mps", "m/s")], inputs=[("f_n", "N")], rhs=rhs,
             params={"k": 1.0}, input_bounds={"f_n": (-1.0, 1.0)}, x0=[0.0, 0.0])
"""


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    d = tmp_path_factory.mktemp("security")
    (d / "osc.py").write_text(SYSTEM_FILE)
    spec = f"{d / 'osc.py'}:osc"
    assert main(["identify-data", "--system", spec, "--dt", "0.1", "--quick", "--out", str(d / "data")]) == 0
    assert (
        main(
            [
                "identify",
                "--system",
                spec,
                "--data",
                str(d / "data"),
                "--library",
                "linear",
                "--window",
                "2",
                "--out",
                str(d / "id"),
            ]
        )
        == 0
    )
    marker = d / "IMPORTED"
    assert marker.exists()  # the explicit --system ran it, as documented
    marker.unlink()
    return d, marker


def test_the_data_files_name_the_system_file(planted):
    d, _ = planted
    assert json.loads((d / "id" / "surrogate.json").read_text())["system"]["source"].startswith("file:")


def test_loading_a_surrogate_never_imports_its_system(planted):
    d, marker = planted
    sur = load_surrogate(d / "id" / "surrogate.json")
    with pytest.raises(IdentificationError, match="never runs code"):
        sur.true_model()
    sur.default_x0()  # falls back on the stored state, without the system
    assert not marker.exists()


def test_loading_a_dataset_never_imports_its_system(planted):
    d, marker = planted
    with pytest.raises(IdentificationError, match="--system FILE.py:NAME"):
        load_dataset(d / "data")
    assert not marker.exists()


def test_commands_given_only_data_files_never_import_the_system(planted, capsys):
    d, marker = planted
    ref = d / "ref.csv"
    ref.write_text("t_s,x_m\n0,0\n2,0.5\n")
    runs = [
        ["identify", "--data", str(d / "data"), "--library", "linear", "--out", str(d / "again")],
        [
            "track",
            "--model",
            "pendulum",
            "--controller",
            "ltv",
            "--surrogate",
            str(d / "id" / "surrogate.json"),
            "--reference",
            str(ref),
            "--out",
            str(d / "track"),
        ],
    ]
    for argv in runs:
        code = main(argv)
        assert code == 2, (argv, capsys.readouterr())
        assert not marker.exists(), argv
    assert not (d / "again").exists() and not (d / "track").exists()
