"""``identify``'s default regression targets follow the data, and ``--allow-ill-conditioned`` passes the
rank guard knowingly (issue 23, items 4 and 5)."""

import json

import numpy as np
import pytest

from sindyc_ev.cli import main


def _log(path, n=1200, dt=0.05, seed=0, levels=None, noise=0.0):
    """A pendulum log: a held input (uniform levels, or only the given ones), RK-Euler at dt/10,
    optional white noise on both states."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    steps = n // 20 + 1
    u = np.repeat(rng.uniform(-1, 1, steps) if levels is None else rng.choice(levels, steps), 20)[:n]
    theta, omega = np.zeros(n), np.zeros(n)
    h = dt / 10
    for k in range(n - 1):
        a, b = theta[k], omega[k]
        for _ in range(10):
            b = b + h * (-9.81 * np.sin(a) - 0.5 * b + u[k])
            a = a + h * b
        theta[k + 1], omega[k + 1] = a, b
    theta = theta + noise * rng.standard_normal(n)
    omega = omega + noise * rng.standard_normal(n)
    rows = "".join(f"{a:.3f},{b:.6f},{c:.6f},{d:.6f}\n" for a, b, c, d in zip(t, theta, omega, u))
    path.write_text("t_s,theta_rad,omega_radps,torque_nm\n" + rows)
    return path


def _identify(tmp_path, train, test, *extra):
    out = tmp_path / "id"
    argv = ["identify", "--model", "pendulum", "--csv", str(train), "--test", str(test), "--ensemble", "0"]
    return main([*argv, *extra, "--out", str(out)]), out


@pytest.mark.parametrize("noise, method", [(0.0, "midpoint"), (0.01, "weak")])
def test_the_default_derivative_follows_the_noise_of_the_log(tmp_path, capsys, noise, method):
    train = _log(tmp_path / "train.csv", noise=noise)
    test = _log(tmp_path / "test.csv", seed=5, noise=noise)
    code, out = _identify(tmp_path, train, test)
    assert code == 0
    d = json.loads((out / "validation.json").read_text())["derivative"]
    assert d["method"] == method and d["chosen_by"] == "noise estimate"
    assert d["refit_all"]  # --test: refitted on the whole record with the selected model's targets
    omega = d["noise"]["omega_radps"]
    assert omega["unit"] == "rad/s"
    if noise:
        assert omega["sigma"] == pytest.approx(noise, rel=0.2) and d["noisy_states"] == ["omega_radps"]
    else:
        assert omega["ratio"] < d["noisy_ratio"] / 10 and d["noisy_states"] == []
    line = next(s for s in capsys.readouterr().out.splitlines() if s.startswith("identify: sindyc-"))
    assert f"derivative {method} (noise estimate: omega_radps noise/step" in line
    # on logs the threshold is chosen on the validation free run, and the weak blocks are samples of the log
    report = json.loads((out / "validation.json").read_text())
    info = json.loads((out / "surrogate.json").read_text())["info"]
    assert report["fit"]["selection_criterion"] == info["selection_criterion"] == "full"
    assert info["derivative"] == method
    if method == "weak":
        assert info["weak_window_s"] == pytest.approx(10 * 0.05)  # LOG_WEAK_SAMPLES steps of 0.05 s


def test_an_explicit_derivative_is_kept(tmp_path, capsys):
    train, test = _log(tmp_path / "train.csv"), _log(tmp_path / "test.csv", seed=5)
    code, out = _identify(tmp_path, train, test, "--derivative", "weak")
    assert code == 0
    d = json.loads((out / "validation.json").read_text())["derivative"]
    assert d["method"] == "weak" and d["chosen_by"] == "given"
    assert "derivative weak (given)" in capsys.readouterr().out


def test_the_rank_guard_refuses_and_allow_ill_conditioned_passes_it_knowingly(tmp_path, capsys):
    # a two-level input: torque² is the constant, the poly2 library is rank-deficient
    train = _log(tmp_path / "train.csv", levels=[-1.0, 1.0])
    test = _log(tmp_path / "test.csv", seed=5, levels=[-1.0, 1.0])
    code, out = _identify(tmp_path, train, test)
    err = capsys.readouterr().err
    assert code == 2 and "rank-deficient" in err and "--allow-ill-conditioned" in err and "Traceback" not in err
    assert not out.exists()
    code, out = _identify(tmp_path, train, test, "--allow-ill-conditioned")
    captured = capsys.readouterr()
    assert code == 0
    warnings = json.loads((out / "validation.json").read_text())["warnings"]
    assert len(warnings) == 1 and warnings[0]["what"] == "ill-conditioned library"
    assert warnings[0]["condition_number"] > 1e9 and "torque_nm^2" in warnings[0]["message"]
    line = next(s for s in captured.out.splitlines() if s.startswith("identify: sindyc-"))
    assert "WARNING ill-conditioned library, condition number" in line
    assert "warning: the poly2 library is rank-deficient" in captured.err


def test_allow_ill_conditioned_is_refused_where_it_would_be_ignored(tmp_path, capsys):
    train, test = _log(tmp_path / "train.csv", n=300), _log(tmp_path / "test.csv", n=300, seed=5)
    code, out = _identify(tmp_path, train, test, "--fit", "simulation", "--allow-ill-conditioned")
    assert code == 2 and "--allow-ill-conditioned applies to the one-step fit" in capsys.readouterr().err
    assert not out.exists()


def test_no_valid_model_exits_1_and_writes_nothing(tmp_path, capsys):
    """Absurd noise (v 5 m/s, SOC 2 %): the default picks the weak form, and every candidate of its sweep
    diverges or loses an equation on validation: a result judged bad (exit 1), not bad input."""
    out = tmp_path / "id"
    assert main(["identify", "--noise", "v_mps=5,soc_pct=2", "--quick", "--ensemble", "0", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "every candidate model diverged" in err and "nothing was written" in err and "Traceback" not in err
    assert not out.exists()
