"""``identify --library SPEC`` and ``--features LIST`` (issues 23 and 24): Fourier and feature libraries from the
command line, exported and usable by the controllers; bad specs and expressions exit 2 naming the token."""

import json
import re

import numpy as np
import pytest

from sindyc_ev.cli import main
from sindyc_ev.identification import load_surrogate
from sindyc_ev.identification.libraries import LIBRARIES


def _identify(tmp_path, *flags):
    out = tmp_path / "id"
    argv = ["identify", "--model", "pendulum", "--quick", "--dt", "0.1", "--ensemble", "0", *flags, "--out", str(out)]
    return main(argv), out


def test_features_from_the_command_line_are_fitted_exported_and_symbolic(tmp_path, capsys):
    code, out = _identify(tmp_path, "--library", "linear+features", "--features", "sin(theta_rad), tanh(omega_radps)")
    assert code == 0
    text = capsys.readouterr().out
    assert "[sin(theta_rad)]" in text and "features scaled to unit RMS before the fit" in text
    data = json.loads((out / "surrogate.json").read_text())
    block = data["library"]["expression_features"]
    assert block["expressions"] == ["sin(theta_rad)", "tanh(omega_radps)"]
    report = json.loads((out / "validation.json").read_text())
    assert set(report["fit"]["feature_scaling"]) == {"sin(theta_rad)", "tanh(omega_radps)"}
    sur = load_surrogate(out / "surrogate.json")
    x, u = np.array([0.3, -0.2]), np.array([0.1])
    np.testing.assert_allclose(np.asarray(sur.casadi_step(x, u)).ravel(), sur.step(x, u), atol=1e-10)


def test_a_fourier_spec_from_the_command_line(tmp_path):
    code, out = _identify(tmp_path, "--library", "linear+fourier1")
    assert code == 0
    sur = load_surrogate(out / "surrogate.json")
    assert sur.library == "linear+fourier1"
    assert any(n.startswith("sin(") for n in sur.feature_names)
    x, u = np.array([0.3, -0.2]), np.array([0.1])
    np.testing.assert_allclose(np.asarray(sur.casadi_step(x, u)).ravel(), sur.step(x, u), atol=1e-10)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--library", "poly2+fourier"], "'fourier' is not a part of a library spec"),
        (["--library", "poly7"], "degree 7 is out of range"),
        (["--library", "linear+features", "--features", "sin(theta_rad"], "expected '\\)', found the end"),
        (["--library", "linear+features", "--features", "theta_rad $ 2"], "unexpected '\\$' at character 11"),
        (["--library", "linear+features", "--features", "foo(theta_rad)"], "unknown function 'foo'"),
        (["--library", "linear+features", "--features", "sqrt(h1_v)"], "unknown name 'h1_v'"),
        (["--library", "linear+features", "--features", "sin(x),,x"], "empty feature between commas"),
        (["--library", "poly2", "--features", "sin(theta_rad)"], "--library poly2 has none"),
    ],
)
def test_bad_specs_and_features_exit_2_before_any_work(tmp_path, capsys, flags, message):
    try:  # the syntax is argparse's check (its usage and one error line), the names the command's
        code, out = _identify(tmp_path, *flags)
    except SystemExit as exc:
        code, out = exc.code, tmp_path / "id"
    assert code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert re.search(message, last), err
    assert not out.exists()


def test_every_registered_name_is_still_accepted():
    from sindyc_ev.identification.libraries import library_argument

    for name in LIBRARIES.names():
        assert library_argument(name) == name


def test_features_in_the_simulation_error_fit(tmp_path, capsys):
    from tests.cli.test_identify_inputs import _log

    train, test = _log(tmp_path / "train.csv", n=600), _log(tmp_path / "test.csv", n=400, seed=1)
    out = tmp_path / "sim"
    argv = ["identify", "--model", "pendulum", "--csv", str(train), "--test", str(test), "--fit", "simulation"]
    argv += ["--library", "linear+features", "--features", "sin(theta_rad)", "--out", str(out)]
    assert main(argv) == 0
    assert "features scaled to unit RMS before the fit" in capsys.readouterr().out
    assert set(json.loads((out / "validation.json").read_text())["feature_scaling"]) == {"sin(theta_rad)"}
    sur = load_surrogate(out / "surrogate.json")
    assert "[sin(theta_rad)]" in sur.equations()[1]


def test_features_without_a_library_take_the_default_library_with_features(tmp_path):
    code, out = _identify(tmp_path, "--features", "sin(theta_rad)")
    assert code == 0
    assert load_surrogate(out / "surrogate.json").library == "poly2+features"
