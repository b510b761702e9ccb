"""Simulation-error SINDyC (`identify --fit simulation`): coefficients and latent states fitted on the free-run
output error with CasADi + IPOPT (issue 23, item 2)."""

import json

import numpy as np
import pytest
from sklearn.base import clone

from sindyc_ev import System
from sindyc_ev.cli import main
from sindyc_ev.errors import IdentificationError
from sindyc_ev.identification.evaluation import free_run
from sindyc_ev.identification.simulation_error import SimulationErrorSINDyC, identify_simulation, latent_columns
from sindyc_ev.simulation import Trajectory

DT_S, TAU1_S, TAU2_S = 1.0, 8.0, 5.0
cascade = System("cascade", states=[("x1_v", "V"), ("x2_v", "V")], inputs=[("u_v", "V")], rhs=None)
SPEC = f"{__file__}:cascade"


def _records(n, seed):
    """Two first-order lags in series, exact ZOH discretisation (matrix exponential); x1 is not measured."""
    from scipy.linalg import expm

    a = np.array([[-1 / TAU1_S, 0.0], [1 / TAU2_S, -1 / TAU2_S]])
    b = np.array([1 / TAU1_S, 0.0])
    big = expm(np.block([[a, b[:, None]], [np.zeros((1, 3))]]) * DT_S)
    ad, bd = big[:2, :2], big[:2, 2]
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.0, 2.0, n // 10 + 1), 10)[:n]
    x = np.zeros((n, 2))
    for k in range(n - 1):
        x[k + 1] = ad @ x[k] + bd * u[k]
    return DT_S * np.arange(n), u, x


def _traj(n, seed):
    t, u, x = _records(n, seed)
    return Trajectory.of(cascade, t, np.column_stack([np.full(n, np.nan), x[:, 1]]), u[:, None]), x


def test_a_linear_cascade_is_recovered_from_its_output_only():
    tr, _ = _traj(300, 1)
    assert latent_columns([tr], cascade.state_names) == [0]
    est = SimulationErrorSINDyC(library="linear", dt_s=DT_S).fit([tr], system=cascade)
    assert est.latent_state_names_ == ("x1_v",) and est.output_names_ == ("x2_v",)
    assert est.solver_status_ == "Solve_Succeeded"
    test, x_true = _traj(200, 2)
    y_hat = free_run(est.surrogate_, test, n_init=5)[:, 1]
    rmse = float(np.sqrt(np.mean((y_hat[5:] - x_true[5:, 1]) ** 2)))
    assert rmse < 0.01 * np.ptp(x_true[:, 1])  # noise-free data of a model in the library
    # the output's poles are the cascade's, -1/8 and -1/5 (the latent state's scale is not observable)
    a = est.surrogate_.linear_matrices()["continuous"]["A"]
    poles = np.sort(np.linalg.eigvals(np.asarray(a)).real)
    assert poles == pytest.approx(np.sort([-1 / TAU1_S, -1 / TAU2_S]), rel=0.05)
    assert est.conditioning_["active_coefficients"] == np.count_nonzero(est.coef_)
    assert clone(est).get_params() == est.get_params()


def test_thresholding_inside_the_loop_keeps_a_short_equation():
    tr, _ = _traj(300, 1)
    est = SimulationErrorSINDyC(library="linear", dt_s=DT_S, threshold=0.05).fit([tr], system=cascade)
    dense = SimulationErrorSINDyC(library="linear", dt_s=DT_S).fit([tr], system=cascade)
    assert np.count_nonzero(est.coef_) < np.count_nonzero(dense.coef_)
    assert np.all(np.abs(est.coef_[est.coef_ != 0]) >= 0.05)


def _write(path, t, u, y):
    path.write_text("t_s,u_v,x2_v\n" + "".join(f"{a:.12g},{b:.12g},{c:.12g}\n" for a, b, c in zip(t, u, y)))
    return path


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """``identify`` with its defaults on the 300-sample record (no test log), once for the module:
    ``(train_csv, out_dir, stderr)``, its standard error a pipe's (not a terminal)."""
    import contextlib
    import io

    folder = tmp_path_factory.mktemp("identified")
    t, u, x = _records(300, 1)
    train = _write(folder / "train.csv", t, u, x[:, 1])
    out, err = folder / "id", io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["identify", "--system", SPEC, "--csv", str(train), "--out", str(out)])
    assert code == 0, err.getvalue()
    return train, out, err.getvalue()


def test_identify_fits_latent_states_by_default_and_evaluate_scores_them(tmp_path, capsys):
    t, u, x = _records(300, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    t2, u2, x2 = _records(200, 2)
    test = _write(tmp_path / "test.csv", t2, u2, x2[:, 1])
    out = tmp_path / "id"
    assert (
        main(
            [
                "identify",
                "--system",
                SPEC,
                "--csv",
                str(train),
                "--test",
                str(test),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "x1_v not in the logs: latent" in text and "simulation error" in text
    rep = json.loads((out / "validation.json").read_text())
    assert rep["latent_states"] == ["x1_v"] and rep["refit_all"]["train"] == ["train"]
    assert rep["refit_all"]["ipopt_status"] == rep["ipopt_status"] == "Solve_Succeeded"
    assert "IPOPT ended with" not in text  # said only when a solve stopped unconverged
    assert rep["library"] == "linear" and rep["fit_every"] == 1  # the defaults of a data-only system without features
    assert "library linear (the default for a system that declares no features)" in text  # and it says so
    assert "compare --library poly2 or poly3" in rep["library_note"]
    assert f"fit {rep['timing']['fit_s']:.1f} s" in text  # the sweep and the refit, not the refit alone
    assert rep["free_run"]["test"]["test"]["rmse"]["x2_v"] < 0.01 * np.ptp(x2[:, 1])
    tm = rep["timing"]  # the fit's phases (issue 26, item 1), for the simulation fit too
    assert tm["fit_s"] == pytest.approx(tm["sweep_fit_s"] + tm["refit_all_s"])
    assert tm["fit_s"] < tm["total_s"] <= tm["command_s"]
    assert min(tm[k] for k in ("sweep_validation_s", "free_run_s")) > 0
    # --jobs N: the NLP on N threads, the same model to the last digit
    assert (
        main(
            ["identify", "--system", SPEC, "--csv", str(train), "--test", str(test), "--jobs", "1"]
            + ["--out", str(tmp_path / "serial")]
        )
        == 0
    )
    serial = json.loads((tmp_path / "serial" / "surrogate.json").read_text())
    assert serial["coefficients"] == json.loads((out / "surrogate.json").read_text())["coefficients"]
    ev = tmp_path / "ev"
    assert (
        main(
            [
                "evaluate",
                "--surrogate",
                str(out / "surrogate.json"),
                "--csv",
                str(test),
                "--init-window",
                "5",
                "--out",
                str(ev),
            ]
        )
        == 0
    )
    m = json.loads((ev / "metrics.json").read_text())
    assert m["latent_states"] == ["x1_v"] and m["rmse"]["x2_v"] < 0.01 * np.ptp(x2[:, 1])
    assert m["worse_than_constant"] == []
    header = (ev / "prediction.csv").read_text().splitlines()[0]
    assert header == "t_s,x2_v,x2_v_sim,x1_v_sim"
    # without --init-window, evaluate starts from identify's default window (5 with a latent state): the same figure
    ev_default = tmp_path / "ev_default"
    argv = ["evaluate", "--surrogate", str(out / "surrogate.json"), "--csv", str(test), "--out", str(ev_default)]
    assert main(argv) == 0
    m = json.loads((ev_default / "metrics.json").read_text())
    assert m["n_init"] == rep["free_run"]["n_init"] == 5
    assert m["rmse"]["x2_v"] == rep["free_run"]["test"]["test"]["rmse"]["x2_v"]


def test_a_test_log_shorter_than_the_init_window_is_refused_before_the_fit(tmp_path, capsys, monkeypatch):
    from sindyc_ev.identification import simulation_error

    def never(*a, **k):
        raise AssertionError("fitted before the held-out records were checked")

    monkeypatch.setattr(simulation_error, "identify_simulation", never)
    t, u, x = _records(300, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    t2, u2, x2 = _records(12, 2)
    short = _write(tmp_path / "short.csv", t2, u2, x2[:, 1])
    out = tmp_path / "id"
    argv = ["identify", "--system", SPEC, "--csv", str(train), "--test", str(short), "--init-window", "20"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'short' has 12 samples" in err and "--init-window 20" in err and "give --init-window 11 or less" in err
    assert not out.exists()


def test_evaluate_marks_a_model_worse_than_a_constant_and_exits_1(identified, tmp_path, capsys):
    _, out, _ = identified
    rng = np.random.default_rng(5)  # a log of another plant: the output is noise around a level
    t2, u2, _ = _records(200, 2)
    noise = _write(tmp_path / "noise.csv", t2, u2, 0.5 + 0.01 * rng.standard_normal(200))
    ev = tmp_path / "ev"
    argv = ["evaluate", "--surrogate", str(out / "surrogate.json"), "--csv", str(noise), "--out", str(ev)]
    capsys.readouterr()
    assert main(argv) == 1
    assert "no better than the log's mean for x2_v" in capsys.readouterr().err
    m = json.loads((ev / "metrics.json").read_text())  # written, and marked
    assert m["worse_than_constant"] == ["x2_v"] and not m["rmse"]["x2_v"] < m["constant_rmse"]["x2_v"]


def test_one_step_refuses_a_latent_state(tmp_path):
    t, u, x = _records(100, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    assert (
        main(["identify", "--system", SPEC, "--csv", str(train), "--fit", "one-step", "--out", str(tmp_path / "id")])
        == 2
    )


def test_the_casadi_step_the_fit_uses_is_the_numpy_step_the_simulation_uses():
    from sindyc_ev.identification.rollout import stepper

    tr, _ = _traj(300, 1)
    est = SimulationErrorSINDyC(library="poly2", dt_s=DT_S, max_rounds=1).fit([tr], system=cascade)
    sur = est.surrogate_
    lo = np.array([sur.enforced_bounds[n][0] for n in sur.state_names])
    hi = np.array([sur.enforced_bounds[n][1] for n in sur.state_names])
    F = est._step_function(sur)
    step = stepper(sur, DT_S, est.substeps)
    rng = np.random.default_rng(0)
    for x in np.vstack([rng.uniform(lo, hi, (5, 2)), hi + 5.0, lo - 5.0]):  # inside and outside the box
        u = rng.uniform(0.0, 2.0, 1)
        expected = step(x[None], u[None])[0]
        got = np.asarray(F(x, u, sur.coef.ravel()), float).ravel()
        assert np.allclose(got, expected, rtol=1e-10, atol=1e-10)
        assert np.all(got >= lo - 1e-12) and np.all(got <= hi + 1e-12)


def test_identify_says_when_the_refit_stopped_unconverged(tmp_path, capsys, monkeypatch):
    """The refit's IPOPT status is the one recorded and, when it is not a converged one, said."""
    real_refit = SimulationErrorSINDyC.refit

    def capped(self, x, *, system):
        est = real_refit(self, x, system=system)
        est.solver_status_ = "Maximum_Iterations_Exceeded"  # as an iteration cap leaves it
        return est

    monkeypatch.setattr(SimulationErrorSINDyC, "refit", capped)
    t, u, x = _records(300, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    t2, u2, x2 = _records(200, 2)
    test = _write(tmp_path / "test.csv", t2, u2, x2[:, 1])
    out = tmp_path / "id"
    argv = ["identify", "--system", SPEC, "--csv", str(train), "--test", str(test), "--out", str(out)]
    assert main(argv) == 0
    assert "IPOPT ended with Maximum_Iterations_Exceeded (not converged)" in capsys.readouterr().out
    rep = json.loads((out / "validation.json").read_text())
    assert rep["ipopt_status"] == rep["refit_all"]["ipopt_status"] == "Maximum_Iterations_Exceeded"


def test_starts_are_added_while_no_chosen_fit_converged_and_an_unconverged_fit_is_said(tmp_path, capsys, monkeypatch):
    """Each sweep fit's IPOPT status is in validation.json (``sweep[].ipopt_status``). While no start's chosen
    fit has converged, starts are added (up to MAX_STARTS_UNCONVERGED in all, ``extra_starts``); an unconverged
    fit of another threshold adds none, and is said, as the later thresholds start from where it stopped."""
    real_fit = SimulationErrorSINDyC.fit
    capped: list[float] = []

    def capping(self, x, **kw):
        est = real_fit(self, x, **kw)
        if self.threshold in capped:
            est.solver_status_ = "Maximum_Iterations_Exceeded"  # as an iteration cap leaves it
        return est

    t, u, x = _records(200, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    out = tmp_path / "id"
    argv = ["identify", "--system", SPEC, "--csv", str(train), "--out", str(out)]
    assert main(argv) == 0
    said = capsys.readouterr().out
    rep = json.loads((out / "validation.json").read_text())
    assert {p["ipopt_status"] for p in rep["sweep"]} <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
    assert "did not converge in" not in said
    chosen = rep["threshold"]
    others = [p["threshold"] for p in rep["sweep"] if p["threshold"] != chosen]
    monkeypatch.setattr(SimulationErrorSINDyC, "fit", capping)
    capped[:] = others  # every fit but the chosen one stopped at its cap: one start, the others said
    assert main([*argv[:-1], str(tmp_path / "id1")]) == 0
    said = capsys.readouterr().out
    rep = json.loads((tmp_path / "id1" / "validation.json").read_text())
    assert "starts" not in rep and "extra_starts" not in rep and rep["threshold"] == chosen
    n = len(rep["sweep"])
    listed = ", ".join(f"{v:g}" for v in sorted(others))
    assert f"IPOPT did not converge in {len(others)} of the sweep's {n} fits (threshold {listed})" in said
    capped[:] = [chosen, *others]  # every start's chosen fit stopped at its cap: starts are added
    assert main([*argv[:-1], str(tmp_path / "id2")]) == 0
    said = capsys.readouterr().out
    rep = json.loads((tmp_path / "id2" / "validation.json").read_text())
    assert [st["start_seed"] for st in rep["starts"]] == [None, 1, 2, 3]
    assert all(set(st["ipopt_status"]) == {"Maximum_Iterations_Exceeded"} for st in rep["starts"])
    assert rep["extra_starts"].startswith("3 start(s) added to the 1 asked for: no start's chosen fit")
    assert "4 starts, validation free-run NRMSE" in said and "3 start(s) added" in said
    with pytest.raises(IdentificationError, match="max_starts must be an integer >= 1"):
        identify_simulation(None, max_starts=0)
    assert main([*argv[:-2], "--starts", "1", "--out", str(tmp_path / "id3")]) == 0
    rep = json.loads((tmp_path / "id3" / "validation.json").read_text())
    assert "starts" not in rep and "extra_starts" not in rep  # --starts K given: exactly K


def test_the_cli_names_the_fit_s_start_limit():
    from sindyc_ev.cli import identify as cli
    from sindyc_ev.identification import simulation_error

    assert cli.MAX_STARTS_UNCONVERGED == simulation_error.MAX_STARTS_UNCONVERGED


@pytest.mark.skipif(
    __import__("shutil").which("cc") is None and __import__("shutil").which("gcc") is None, reason="no C compiler"
)
def test_jit_fits_the_same_model_from_a_cached_library(tmp_path, monkeypatch):
    """Compiled NLP functions round as CasADi's virtual machine: the same coefficients to the last bit; a
    second fit of the same problem loads the library built by the first."""
    monkeypatch.setenv("SINDYC_EV_CACHE_DIR", str(tmp_path / "cache"))
    tr, _ = _traj(150, 1)
    plain = SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=10).fit([tr], system=cascade)
    fast = SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=10, jit=True).fit([tr], system=cascade)
    assert np.array_equal(fast.coef_, plain.coef_) and fast.objective_ == plain.objective_
    libs = sorted((tmp_path / "cache").glob("nlp_*.so"))
    assert libs
    again = SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=10, jit=True).fit([tr], system=cascade)
    assert sorted((tmp_path / "cache").glob("nlp_*.so")) == libs and np.array_equal(again.coef_, plain.coef_)


def test_identify_jit_is_refused_for_the_one_step_fit(tmp_path, capsys):
    t, u, x = _records(100, 1)
    log = tmp_path / "full.csv"
    np.savetxt(log, np.column_stack([t, x, u]), delimiter=",", header="t_s,x1_v,x2_v,u_v", comments="")
    argv = ["identify", "--system", SPEC, "--csv", str(log), "--fit", "one-step", "--jit", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert "--jit compiles the NLP of --fit simulation" in capsys.readouterr().err
    assert main([*argv[:-3], "--starts", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--starts restarts the NLP of --fit simulation" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_several_starts_keep_the_one_best_on_validation(tmp_path, capsys):
    """--starts K runs the sweep K times from perturbed latent estimates (the first as it is) and keeps the
    start whose chosen model has the lowest validation free-run NRMSE; each is in validation.json."""
    t, u, x = _records(300, 1)
    train = _write(tmp_path / "train.csv", t, u, x[:, 1])
    out = tmp_path / "id"
    argv = ["identify", "--system", SPEC, "--csv", str(train), "--starts", "3", "--out", str(out)]
    assert main(argv) == 0
    assert "3 starts, validation free-run NRMSE" in capsys.readouterr().out
    rep = json.loads((out / "validation.json").read_text())
    starts = rep["starts"]
    assert [s["start_seed"] for s in starts] == [None, 1, 2]
    scores = [s["validation_free_run_nrmse_pct"] for s in starts]
    assert rep["start_chosen"] == int(np.argmin(scores))
    assert rep["sweep"][[p["threshold"] for p in rep["sweep"]].index(rep["threshold"])][
        "validation_free_run_nrmse_pct"
    ] == min(scores)
    bad = ["identify", "--system", SPEC, "--csv", str(train), "--starts", "0", "--out", str(tmp_path / "b")]
    assert main(bad) == 2 and "--starts is the number of starts" in capsys.readouterr().err


def test_a_start_seed_perturbs_only_the_latent_estimate():
    from sindyc_ev.identification.simulation_error import START_SPREAD, _perturbed

    states = [np.column_stack([np.linspace(0, 10, 50), np.arange(50.0)])]
    out = _perturbed(states, [0], 3)
    assert np.array_equal(out[0][:, 1], states[0][:, 1])  # the measured column untouched
    d = out[0][:, 0] - states[0][:, 0]
    assert 0 < np.std(d) < 3 * START_SPREAD * 10 and np.array_equal(_perturbed(states, [0], 3)[0], out[0])


def test_a_carved_validation_block_is_simulated_from_the_start_of_its_record():
    """The validation block carved from the end of a training record is scored on its own samples, on the free
    run of the whole record from its first n_init samples (the latent state estimated on them, as on a test
    log): a model's drift over a record's length counts, not only over the block's."""
    from sindyc_ev.identification.datasets import IdentificationDataset
    from sindyc_ev.identification.evaluation import output_metrics
    from sindyc_ev.identification.simulation_error import _validation_runs

    whole, _ = _traj(300, 1)
    cut, n_init = 240, 5
    part = lambda a, b: whole.replace(time_s=whole.time_s[a:b], states=whole.states[a:b], inputs=whole.inputs[a:b])  # noqa: E731
    ds = IdentificationDataset(
        "cascade", None, DT_S, [("r", part(0, cut))], [("r_validation", part(cut, 300))], [], {}, cascade
    )
    est = SimulationErrorSINDyC(library="linear", dt_s=DT_S).fit([part(0, cut)], system=cascade)
    got = _validation_runs(est, ds, n_init)["r_validation"]
    x_hat = free_run(est.surrogate_, whole, n_init=n_init)  # the uncarved record, run once
    want = output_metrics(whole.states[cut:, [1]], x_hat[cut:, [1]], ["x2_v"], ["V"], n_init=0)
    assert got["n_scored"] == 300 - cut and got["simulated_from"] == "the first 5 samples of training record r"
    assert got["rmse"]["x2_v"] == pytest.approx(want["rmse"]["x2_v"], rel=1e-9)
    # epoch timestamps (1.7e9 s) round far above 1e-6 of a step: within half a step the block still continues
    epoch = lambda tr, e: tr.replace(time_s=tr.time_s + 1.7e9 + e)  # noqa: E731
    late = IdentificationDataset(
        "cascade",
        None,
        DT_S,
        [("r", epoch(part(0, cut), 0.0))],
        [("r_validation", epoch(part(cut, 300), 3e-7))],
        [],
        {},
        cascade,
    )
    assert _validation_runs(est, late, n_init)["r_validation"]["n_scored"] == 300 - cut
    # a block that does not continue the record (a gap of one sample) is started from its own first samples
    gap = IdentificationDataset(
        "cascade", None, DT_S, [("r", part(0, cut - 1))], [("r_validation", part(cut, 300))], [], {}, cascade
    )
    other = _validation_runs(est, gap, n_init)["r_validation"]
    assert other["n_scored"] == 300 - cut - n_init and other["simulated_from"] == "its own first 5 samples"


def test_the_nlp_on_threads_gives_the_same_model_to_the_last_digit():
    """threads=N evaluates the shooting segments on N threads (CasADi's thread map): each segment whole on one
    thread, so the iterates and the model are the serial ones, bit for bit."""
    tr, _ = _traj(300, 1)
    fits = [
        SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=20, threads=n).fit([tr], system=cascade)
        for n in (1, 3)
    ]
    assert np.array_equal(fits[0].coef_, fits[1].coef_)
    assert np.array_equal(np.asarray(fits[0].x0_), np.asarray(fits[1].x0_))
    with pytest.raises(Exception, match="threads must be None or an integer >= 1"):
        SimulationErrorSINDyC(library="linear", dt_s=DT_S, threads=0).fit([tr], system=cascade)


def test_a_signal_swallowed_by_ipopt_is_raised_again_after_the_solve(monkeypatch):
    """CasADi catches the signal handler's exception inside IPOPT (status NonIpopt_Exception_Thrown) and
    returns; the fit raises it again after the solve, so a signalled identify ends at once rather than at
    the command's watchdog (issue 25)."""
    import signal

    from sindyc_ev import io

    tr, _ = _traj(300, 1)
    monkeypatch.setitem(io._signal_state, "signum", int(signal.SIGTERM))
    with pytest.raises(KeyboardInterrupt, match="signal"):
        SimulationErrorSINDyC(library="linear", dt_s=DT_S).fit([tr], system=cascade)


def test_a_refit_starts_ipopt_at_the_validated_solution_with_a_small_barrier(monkeypatch):
    """refit() starts at the chosen fit: IPOPT's barrier starts at WARM_MU_INIT, so it refines that model in a
    few iterations (the default mu_init 0.1 first pushes the iterate into the interior and away from it)."""
    from sindyc_ev.identification import simulation_error as se

    tr, _ = _traj(300, 1)
    more, _ = _traj(400, 1)  # the same experiment, longer: a refit on more data
    est = SimulationErrorSINDyC(library="linear", dt_s=DT_S, shooting_samples=20).fit([tr], system=cascade)

    def iterations():
        ref = est.refit([more], system=cascade)
        assert ref.solver_status_ == "Solve_Succeeded"
        return ref._problem["solver_used"].stats()["iter_count"], ref

    small, ref = iterations()
    monkeypatch.setattr(se, "WARM_MU_INIT", 0.1)
    default, ref_default = iterations()
    assert small < default
    assert np.allclose(ref.coef_, ref_default.coef_, rtol=1e-5, atol=1e-8)  # the same minimum, reached sooner


def test_on_a_terminal_identify_shows_the_simulation_sweep_s_progress(identified, tmp_path, monkeypatch):
    """Each IPOPT fit of the sweep can take seconds to minutes: on a terminal a bar counts them and shows
    the last one's threshold, terms and validation figure (a log file or pipe gets none: the module's
    ``identified`` run of the same command wrote its standard error to one)."""
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    train, _, piped = identified
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert main(["identify", "--system", SPEC, "--csv", str(train), "--out", str(tmp_path / "tty")]) == 0
    shown = terminal.getvalue()
    assert "simulation-error sweep (linear)" in shown and "3/3" in shown and "terms, validation" in shown
    assert "sweep" not in piped


@pytest.mark.parametrize(
    ("library", "shooting_samples", "lengths"), [("poly2", 1, (100, 40)), ("linear", 24, (100, 25, 22, 30))]
)
def test_the_structured_derivatives_are_casadi_s_own_to_rounding(library, shooting_samples, lengths):
    """The NLP's constraint Jacobian and Lagrangian Hessian, built segment by segment, equal the ones CasADi
    derives from the whole NLP at a point off the solution, and are the ones IPOPT is given: on records of
    different lengths; with 24-sample segments, one ending in a shorter segment, one a single segment (no
    continuity constraint), one shorter than a segment, one a full segment and a shorter one."""
    import casadi as ca

    records = [_traj(n, seed)[0] for seed, n in enumerate(lengths, start=1)]
    est = SimulationErrorSINDyC(library=library, dt_s=DT_S, shooting_samples=shooting_samples, max_rounds=1, max_iter=3)
    problem = est.fit(records, system=cascade)._problem
    ours = {"nlp_jac_g": problem["opts"]["jac_g"], "nlp_hess_l": problem["opts"]["hess_lag"]}
    for name, f in ours.items():  # the solver evaluates the functions given, not derivatives of its own
        assert problem["solver"].get_function(name).serialize() == f.serialize()
    plain = {k: v for k, v in problem["opts"].items() if k not in ("hess_lag", "jac_g")}
    reference = ca.nlpsol("reference", "ipopt", problem["nlp"], plain)
    rng = np.random.default_rng(0)
    w = problem["w0"] * (1 + 0.1 * rng.standard_normal(problem["w0"].size))
    lam_g = rng.standard_normal(problem["n_g"])
    for name, args in (("nlp_jac_g", (w, [])), ("nlp_hess_l", (w, [], 0.7, lam_g))):
        got, want = ours[name].call(list(args)), reference.get_function(name).call(list(args))
        assert len(got) == len(want)
        for a, b in zip(got, want):
            a, b = ca.DM(a), ca.DM(b)
            assert a.sparsity() == b.sparsity() and np.any(b.full() != 0)
            np.testing.assert_allclose(a.full(), b.full(), rtol=1e-12, atol=1e-12 * np.abs(b.full()).max())


def test_a_limited_memory_fit_is_given_only_the_structured_jacobian():
    """With IPOPT's quasi-Newton Hessian no Hessian is built; the constraint Jacobian is still the structured one."""
    est = SimulationErrorSINDyC(library="linear", dt_s=DT_S, hessian="limited-memory", max_rounds=1, max_iter=5)
    problem = est.fit([_traj(60, 1)[0]], system=cascade)._problem
    assert "hess_lag" not in problem["opts"] and "jac_g" in problem["opts"]
    assert problem["opts"]["ipopt.hessian_approximation"] == "limited-memory"
