"""``sindyc-ev run --quick``: the whole study once per session (the ``quick_study`` fixture), its folder,
report and summary."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from sindyc_ev.cli import main
from sindyc_ev.ev import study
from sindyc_ev.ev.config import StudyConfig, load_config
from sindyc_ev.ev.report import write_report

# a number not glued to a word (the 3 of poly3 and the 75 of ftp75 are not numbers of the report)
NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


@pytest.fixture(scope="module")
def run_dir(quick_study):
    """The session's quick study (``tests/conftest.py``)."""
    return quick_study


@pytest.fixture(scope="module")
def summary(run_dir):
    return json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))


def test_folder_holds_every_artefact(run_dir, summary):
    for name in (
        "report.html",
        "report.md",
        "summary.json",
        "config.toml",
        "identification/linear/surrogate.json",
        "identification/physics/surrogate.json",
        "identification/linear/validation.json",
        "identification/physics/pareto.png",
        "plan/plan.csv",
        "plan/metrics.json",
        "plan/speed_band.png",
    ):
        assert (run_dir / name).is_file(), name
    assert [r["folder"] for r in summary["roads"]] == ["closed_loop/nominal", "closed_loop/perturbed-seed1"]
    for road in summary["roads"]:
        assert (run_dir / road["figure"]).is_file()
        for ctrl in StudyConfig().controllers.names:
            assert (run_dir / road["folder"] / ctrl / "closed_loop.csv").is_file()
    assert not list(run_dir.parent.glob(".*partial"))


def test_per_controller_metrics_files_equal_the_summary(run_dir, summary):
    for road in summary["roads"]:
        assert set(road["metrics"]) == set(StudyConfig().controllers.names)
        for ctrl, rel in road["metrics_files"].items():
            on_disk = json.loads((run_dir / rel).read_text(encoding="utf-8"))
            assert on_disk == road["metrics"][ctrl]
            row = next(r for r in road["rows"] if r["controller"] == ctrl)
            assert row["battery_energy_wh"] == on_disk["battery_energy_wh"]
            assert row["step_median_ms"] == on_disk["step_time_ms"]["median"]
    plan = json.loads((run_dir / "plan" / "metrics.json").read_text(encoding="utf-8"))
    assert plan == {k: v for k, v in summary["plan"].items() if k != "figures"}
    for _lib, entry in summary["identification"]["libraries"].items():
        validation = json.loads((run_dir / entry["validation"]).read_text(encoding="utf-8"))
        assert validation["fit"]["threshold"] == entry["threshold"]
        assert validation["fit"]["nonzero_terms"] == entry["nonzero_terms"]


def _numbers(obj, out):
    if isinstance(obj, bool) or obj is None:
        return out
    if isinstance(obj, (int, float)):
        out.append(abs(float(obj)))
    elif isinstance(obj, str):
        out.extend(abs(float(m)) for m in NUMBER.findall(obj))
    elif isinstance(obj, dict):
        for v in obj.values():
            _numbers(v, out)
    elif isinstance(obj, list):
        for v in obj:
            _numbers(v, out)
    return out


def test_every_number_of_the_report_is_in_the_summary(run_dir, summary):
    known = [v for v in _numbers(summary, []) if math.isfinite(v)]
    text = (run_dir / "report.md").read_text(encoding="utf-8")
    text = re.sub(r"\]\([^)]*\)", "]", text)  # figure paths are not numbers of the report
    found = NUMBER.findall(text)
    assert len(found) > 100
    missing = []
    for token in found:
        x = abs(float(token))
        decimals = len(token.split(".")[1].split("e")[0]) if "." in token and "e" not in token else 0
        tol = 0.5 * 10.0**-decimals * (1 + 1e-9) if "e" not in token else 1e-3 * x
        if not any(abs(v - x) <= tol for v in known):
            missing.append(token)
    assert not missing, f"numbers of report.md not in summary.json: {missing}"


def test_report_shows_the_summary_tables(run_dir, summary):
    md = (run_dir / "report.md").read_text(encoding="utf-8")
    for road in summary["roads"]:
        assert road["name"] in md
        for row in road["rows"]:
            assert f"| {row['controller']} | {row['prediction_model']} | {row['battery_energy_wh']:.1f} |" in md
    assert f"{summary['plan']['saving_pct']:.2f} % less" in md
    nr = summary["identification"]["libraries"]["physics"]["test_window_nrmse_pct"]
    assert f"{nr['sindyc']['v_mps']:.3f}" in md and f"{nr['dmdc']['v_mps']:.3f}" in md
    # the report is a function of summary.json alone: rendering it again changes nothing
    before = (run_dir / "report.md").read_text(encoding="utf-8"), (run_dir / "report.html").read_text()
    write_report(run_dir)
    assert ((run_dir / "report.md").read_text(encoding="utf-8"), (run_dir / "report.html").read_text()) == before


def test_html_is_self_contained(run_dir):
    page = (run_dir / "report.html").read_text(encoding="utf-8")
    md = (run_dir / "report.md").read_text(encoding="utf-8")
    n_figures = md.count("![")
    assert n_figures >= 8
    sources = re.findall(r'<img[^>]*src="([^"]*)"', page)
    assert len(sources) == n_figures
    assert all(s.startswith("data:image/png;base64,") and len(s) > 5000 for s in sources)
    assert "<link" not in page and "<script" not in page


def test_config_and_versions_are_recorded(run_dir, summary):
    assert load_config(run_dir / "config.toml") == StudyConfig().with_quick()
    for pkg in ("python", "numpy", "scipy", "casadi", "pysindy", "cvxpy", "osqp", "sindyc-ev"):
        assert summary["versions"][pkg], pkg
    assert summary["quick"] is True and summary["cycle"]["duration_s"] == 300.0
    stages = summary["timing_s"]
    assert {"data", "identification", "plan"} <= set(stages)
    parts = [v for k, v in stages.items() if k != "total"]
    if summary["jobs"] == 1:  # one stage after the other
        assert stages["total"] >= sum(parts) - 1e-6
    else:  # the stages overlap on the workers: each one is within the whole
        assert all(0.0 < v <= stages["total"] for v in parts)


def test_existing_folder_is_kept_without_force(run_dir, capsys):
    before = (run_dir / "summary.json").read_bytes()
    assert main(["run", "--quick", "--no-progress", "--out", str(run_dir)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert (run_dir / "summary.json").read_bytes() == before


def test_failed_run_leaves_previous_run_intact(run_dir, monkeypatch, capsys):
    before = (run_dir / "summary.json").read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(study, "plan_stage", boom)  # in this process: --jobs 1
    # not a sindyc-ev error: an internal one (exit 3), one line, the traceback saved to a file
    assert main(["run", "--quick", "--no-progress", "--jobs", "1", "--force", "--out", str(run_dir)]) == 3
    err = capsys.readouterr().err
    assert "solver exploded" in err and "nothing was written" in err and "intact" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    saved = Path(err.split("the full traceback is in ")[1].split(";")[0])
    assert "RuntimeError: solver exploded" in saved.read_text()
    saved.unlink()
    assert (run_dir / "summary.json").read_bytes() == before
    assert not list(run_dir.parent.glob(".*partial"))


def test_interrupted_run_writes_nothing(tmp_path, monkeypatch, capsys):
    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(study, "generate_data", interrupt)  # in this process: --jobs 1
    out = tmp_path / "run"
    assert main(["run", "--quick", "--no-progress", "--jobs", "1", "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_surrogates_are_identified_once(monkeypatch, tmp_path):
    """The closed loops use the surrogates of the identification stage, never identify again."""
    import sindyc_ev.ev.experiments as experiments

    def no_identify(*args, **kwargs):
        raise AssertionError("identified twice")

    monkeypatch.setattr(experiments, "identification_dataset", no_identify)
    monkeypatch.setattr(experiments, "fit_surrogate", no_identify)
    cfg = StudyConfig().with_quick()
    plant, cycle = study.load_inputs(cfg)
    cycle = cycle.head(30.0)
    ds = study.generate_data(cfg)
    surs = study.identify_surrogates(cfg, ds, tmp_path / "identification", progress=False)
    plan, _ = study.plan_stage(cfg, plant, cycle, tmp_path / "plan")
    entry = study.closed_loop_stage(cfg, plant, plan, cycle, None, surs, tmp_path / "closed_loop", progress=False)
    assert [r["prediction_model"] for r in entry["rows"]] == ["true", "linear", "linear", "physics"]


# -- run --jobs N (issue 26): the stages and closed loops on N worker processes, the same results ---------
def _diff_study():
    """``benchmarks/diff_study.py`` (the comparison of two study folders), imported from its file."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "diff_study.py"
    spec = importlib.util.spec_from_file_location("diff_study", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_parallel_and_serial_studies_write_the_same_results(run_dir, summary, tmp_path):
    """Every JSON and CSV file of ``run --quick`` is the same, bit for bit, with one worker process and
    with two (timing fields aside): the session's study ran with one per core; this one with the other."""
    jobs = 1 if summary["jobs"] > 1 else 2
    out = tmp_path / f"jobs{jobs}"
    assert main(["run", "--quick", "--no-progress", "--jobs", str(jobs), "--out", str(out)]) == 0
    other = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert {summary["jobs"], other["jobs"]} >= {1} and max(summary["jobs"], other["jobs"]) >= 2
    assert _diff_study().diff_studies(run_dir, out) == []
    # the same figures and report sections too (the numbers are compared above)
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.png")) == sorted(
        p.relative_to(run_dir).as_posix() for p in run_dir.rglob("*.png")
    )


def test_diff_study_reports_a_changed_result_and_ignores_times(run_dir, tmp_path):
    import shutil

    diff = _diff_study()
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    metrics = copy / "closed_loop" / "nominal" / "qp" / "metrics.json"
    data = json.loads(metrics.read_text(encoding="utf-8"))
    data["total_wall_s"] += 1.0
    data["step_time_ms"] = {"median": -1.0}
    metrics.write_text(json.dumps(data), encoding="utf-8")
    assert diff.diff_studies(run_dir, copy) == []
    data["battery_energy_wh"] = math.nextafter(data["battery_energy_wh"], math.inf)  # one ulp
    metrics.write_text(json.dumps(data), encoding="utf-8")
    (copy / "plan" / "plan.csv").write_text(
        (copy / "plan" / "plan.csv").read_text(encoding="utf-8").replace(",", ";", 1), encoding="utf-8"
    )
    found = diff.diff_studies(run_dir, copy)
    assert any(d.startswith("closed_loop/nominal/qp/metrics.json.battery_energy_wh") for d in found), found
    assert any(d.startswith("plan/plan.csv") for d in found), found


@pytest.mark.parametrize("jobs", ["0", "-2"])
def test_bad_jobs_exit_2_before_any_work(tmp_path, capsys, jobs):
    out = tmp_path / "run"
    assert main(["run", "--quick", "--no-progress", "--jobs", jobs, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--jobs" in err and jobs in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_joblib_parallel_works_after_a_parallel_study_in_the_same_process(summary, tmp_path):
    """The study's pool is its own: after ``run --jobs 2`` in a process, joblib's loky pool (identify's
    ``--jobs``) still works there (a study on loky's shared executor broke it: AttributeError). The
    session's study, made in this process, is that study when it ran on two or more workers."""
    from sindyc_ev.parallel import map_tasks, stop_loky_workers

    if summary["jobs"] < 2:  # one core: the session's study ran serially, so a parallel one runs here
        assert main(["run", "--quick", "--no-progress", "--jobs", "2", "--out", str(tmp_path / "run")]) == 0
    assert map_tasks(pow, [(2, 3), (3, 2)], jobs=2) == [8, 9]
    stop_loky_workers()  # with or without a pool, never one of another kind
    assert map_tasks(pow, [(2, 5), (5, 2)], jobs=2) == [32, 25]
