"""The figures users look at first: each plotting function on small synthetic inputs writes a PNG,
and the matplotlib objects it built have what the figure promises — difference panels that separate
controllers lying on top of each other, zoom windows, labelled axes with units, legends, labels
that do not overlap. Properties of the objects are checked, never pixels."""

from __future__ import annotations

import re
from itertools import combinations
from types import SimpleNamespace

import numpy as np
import pytest

import sindyc_ev.ev.plots.closed_loop as loop_plots
import sindyc_ev.ev.plots.plan as control_plots
import sindyc_ev.plots as plotting
import sindyc_ev.plots.identification as ident_plots
from sindyc_ev.ev.cycles import DriveCycle
from sindyc_ev.ev.models import make_model
from sindyc_ev.ev.road import nominal_road
from sindyc_ev.simulation import Trajectory

UNIT = re.compile(r"\[[^\]]+\]")


@pytest.fixture
def figures(monkeypatch):
    """Every figure saved through ``save_figure`` (kept for inspection after it is written)."""
    seen = []
    original = plotting.save_figure

    def spy(fig, path, **kw):
        seen.append(fig)
        return original(fig, path, **kw)

    for module in (plotting, loop_plots, control_plots, ident_plots):
        monkeypatch.setattr(module, "save_figure", spy)
    return seen


def _labelled(ax) -> list[str]:
    return [lab for lab in ax.get_legend_handles_labels()[1] if not lab.startswith("_")]


def _check_axes(fig, *, legend_on_figure: bool = False):
    """Every axes: a y label with a unit in brackets; the bottom axes of a column an x label with
    a unit; an axes with several labelled lines a legend (on it, a twin, or the figure)."""
    for ax in fig.axes:
        assert UNIT.search(ax.get_ylabel()), f"y label without unit: {ax.get_ylabel()!r}"
    primary = [
        ax
        for k, ax in enumerate(fig.axes)  # twin axes (same place as an earlier one) excluded
        if not any(a.get_position().bounds == ax.get_position().bounds for a in fig.axes[:k])
    ]
    bottoms = [ax for ax in primary if ax.get_subplotspec() is not None and ax.get_subplotspec().is_last_row()]
    assert bottoms
    for ax in bottoms:
        assert ax.get_xlabel() and (UNIT.search(ax.get_xlabel()) or ax.get_xlabel() == "controller"), ax.get_xlabel()
    for ax in fig.axes:
        if len(_labelled(ax)) > 1:
            twins = [a for a in fig.axes if a is not ax and a.get_position().bounds == ax.get_position().bounds]
            assert (
                ax.get_legend() is not None or any(t.get_legend() for t in twins) or (legend_on_figure and fig.legends)
            ), f"no legend on {ax.get_ylabel()!r}"


# -- synthetic drive: a stop, an acceleration, a cruise, a braking, a stop, another start -------------


def _cycle() -> DriveCycle:
    t = np.arange(0.0, 120.0)
    v = np.interp(t, [0, 9, 19, 59, 69, 84, 94, 119], [0, 0, 15, 15, 0, 0, 10, 10])
    return DriveCycle("synthetic", t, v)


def _trajectory(model, t, v, soc_rate, temp=25.0) -> Trajectory:
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))])
    soc = 90.0 - soc_rate * s
    states = {"s_m": s, "v_mps": v, "soc_pct": soc, "temp_c": np.full_like(v, temp) + 1e-4 * s}
    a = np.gradient(v, t)
    inputs = {
        "f_acc_n": np.maximum(1500 * a, 0) + 200,
        "f_brake_n": np.maximum(-1500 * a, 0),
        "p_cool_w": np.zeros_like(v),
    }
    return Trajectory.of(
        model,
        t,
        np.column_stack([states[n] for n in model.state_names]),
        np.column_stack([inputs[n] for n in model.input_names]),
    )


def _runs(model_name="general", *, nmpc_ok=True, with_nmpc=True):
    """A plan and four closed loops: qp-osqp lies exactly on qp, ltv slightly off."""
    plant = make_model(model_name)
    cycle = _cycle()
    road = nominal_road(cycle)
    t, v = cycle.time_s, np.clip(np.asarray(cycle.speed_mps), 1.5, None)
    plan = _trajectory(plant, t, v, 1e-4)
    speeds = {"nmpc": v + 0.02 * np.sin(t / 5), "qp": v + 0.05, "qp-osqp": v + 0.05, "ltv": v - 0.03}
    rates = {"nmpc": 1.01e-4, "qp": 1.02e-4, "qp-osqp": 1.02e-4, "ltv": 1.03e-4}
    results = []
    for name in speeds if with_nmpc else ("qp", "qp-osqp", "ltv"):
        traj = _trajectory(plant, t, speeds[name], rates[name])
        ok = nmpc_ok or name != "nmpc"
        results.append(
            SimpleNamespace(
                controller=name,
                trajectory=traj,
                records=[],
                metrics={
                    "battery_energy_wh": plant.battery_energy_wh(traj.states),
                    "health": {"ok": ok, "reasons": [] if ok else ["diverged"]},
                },
            )
        )
    return plant, plan, road, results


def _axis(fig, text):
    return next(ax for ax in fig.axes if text in ax.get_ylabel())


def _line(ax, label):
    return next(line for line in ax.get_lines() if line.get_label() == label)


# -- closed loop ------------------------------------------------------------------------------------


@pytest.mark.parametrize("model_name", ["general", "thermal"])
def test_closed_loop_has_difference_panels_that_separate_overlapping_controllers(tmp_path, figures, model_name):
    plant, plan, road, results = _runs(model_name)
    path = loop_plots.plot_closed_loop(results, plan, road, tmp_path / "closed_loop.png", title="t", plant=plant)
    assert path.stat().st_size > 10_000
    fig = figures[-1]
    assert len(fig.axes) == (6 if model_name == "thermal" else 5)
    _check_axes(fig)
    for ax in fig.axes:  # a legend on every panel with several lines, not only the first
        assert ax.get_legend() is not None
    speed, dv, de = _axis(fig, "speed v"), _axis(fig, "speed\n− nmpc's"), _axis(fig, "energy\n− nmpc's")
    # qp and qp-osqp overlap in the speed panel; the difference panel shows each against nmpc
    t = results[0].trajectory.time_s
    v = {r.controller: r.trajectory["v_mps"] for r in results}
    for name in ("qp", "qp-osqp", "ltv"):
        np.testing.assert_allclose(_line(dv, name).get_ydata(), v[name] - v["nmpc"], atol=1e-12)
    assert "nmpc (reference)" in _labelled(dv) and "high-level plan" in _labelled(dv)
    # the energy panel ends at each run's battery energy minus nmpc's, as the metrics give it
    e = {r.controller: r.metrics["battery_energy_wh"] for r in results}
    for name in ("qp", "ltv"):
        assert _line(de, name).get_ydata()[-1] == pytest.approx(e[name] - e["nmpc"], rel=1e-9)
    assert np.asarray(_line(de, "qp").get_xdata()) == pytest.approx(t)
    # each controller keeps its own colour and marker (and dash), the same in every panel
    assert len({_line(speed, n).get_color() for n in v}) == 4
    assert len({_line(speed, n).get_marker() for n in v}) == 4
    for name in ("qp", "ltv"):
        assert _line(dv, name).get_color() == _line(speed, name).get_color()
        assert _line(dv, name).get_marker() == _line(speed, name).get_marker()


def test_closed_loop_energy_without_the_plant_comes_from_the_runs_metrics(tmp_path, figures):
    plant, plan, road, results = _runs()
    loop_plots.plot_closed_loop(results, plan, road, tmp_path / "closed_loop.png")  # as `sindyc-ev mpc` calls it
    de = _axis(figures[-1], "energy\n− nmpc's")
    e = {r.controller: r.metrics["battery_energy_wh"] for r in results}
    assert "[Wh]" in de.get_ylabel()
    assert _line(de, "ltv").get_ydata()[-1] == pytest.approx(e["ltv"] - e["nmpc"], rel=1e-6)


@pytest.mark.parametrize("case", ["no nmpc", "nmpc failed"])
def test_differences_are_to_the_plan_without_a_healthy_nmpc(tmp_path, figures, case):
    plant, plan, road, results = _runs(nmpc_ok=case != "nmpc failed", with_nmpc=case != "no nmpc")
    assert loop_plots.difference_reference(results) == "plan"
    loop_plots.plot_closed_loop(results, plan, road, tmp_path / "closed_loop.png", plant=plant)
    dv = _axis(figures[-1], "speed\n− plan's")
    assert "plan (reference)" in _labelled(dv)
    qp = next(r for r in results if r.controller == "qp")
    np.testing.assert_allclose(_line(dv, "qp").get_ydata(), qp.trajectory["v_mps"] - plan["v_mps"], atol=1e-12)


# -- zoom windows -----------------------------------------------------------------------------------


def test_zoom_windows_find_an_acceleration_a_stop_and_a_cruise():
    cyc = _cycle()
    t, v = np.asarray(cyc.time_s), np.asarray(cyc.speed_mps)
    windows = loop_plots.zoom_windows(t, v)
    assert [w["kind"] for w in windows] == ["acceleration", "stop", "cruise"]
    for w in windows:
        assert t[0] <= w["start_s"] < w["end_s"] <= t[-1] and w["start_s"] in t and w["end_s"] in t
    for a, b in combinations(windows, 2):
        assert a["end_s"] <= b["start_s"] or b["end_s"] <= a["start_s"], "windows overlap"
    inside = {w["kind"]: (t >= w["start_s"]) & (t <= w["end_s"]) for w in windows}
    assert np.gradient(v, t)[inside["acceleration"]].max() == pytest.approx(1.5)
    assert (v[inside["stop"]] == 0).any() and (v[inside["stop"]] > 0).any()  # the stop and its approach
    assert v[inside["cruise"]].min() > 2.0 and np.ptp(v[inside["cruise"]]) == 0.0
    # a cycle too short for windows is one window; a cycle that never stops has no stop window
    assert [w["kind"] for w in loop_plots.zoom_windows(t[:8], v[:8] + 1)] == ["whole"]
    assert "stop" not in [w["kind"] for w in loop_plots.zoom_windows(t, v + 3.0)]


def test_zoom_figure_shows_every_controller_in_each_window(tmp_path, figures):
    plant, plan, road, results = _runs()
    windows = loop_plots.zoom_windows(road.cycle.time_s, road.cycle.speed_mps)
    path = loop_plots.plot_closed_loop_zoom(results, plan, road, tmp_path / "closed_loop_zoom.png", windows=windows)
    assert path.stat().st_size > 10_000
    fig = figures[-1]
    assert len(fig.axes) == 3 * len(windows) == 9
    _check_axes(fig, legend_on_figure=True)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["road band", "cycle", "high-level plan", "nmpc", "qp", "qp-osqp", "ltv"]
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert [s.split(",")[0] for s in titles] == ["strong acceleration", "stop", "cruise"]
    for ax, w in zip((ax for ax in fig.axes if ax.get_title()), windows):
        for line in ax.get_lines():  # each window shows its own samples only (y scaled to them)
            x = np.asarray(line.get_xdata())
            assert x.min() >= w["start_s"] and x.max() <= w["end_s"]


# -- energy bars ------------------------------------------------------------------------------------


def test_energy_bar_chart_has_every_controller_on_every_road(tmp_path, figures):
    energies = {
        "nominal": {"nmpc": 499.2, "qp": 499.4, "qp-osqp": 499.4, "ltv": 499.5},
        "road1": {"nmpc": 505.7, "qp": 505.8, "qp-osqp": 505.9, "ltv": 612.0},
    }
    path = loop_plots.plot_energy_by_controller(
        energies, tmp_path / "energy_by_controller.png", plan_wh=497.7, baseline_wh=560.6, failed={"road1": ["ltv"]}
    )
    assert path.stat().st_size > 10_000
    fig = figures[-1]
    ax, axd = fig.axes
    _check_axes(fig, legend_on_figure=True)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["nmpc", "qp", "qp-osqp", "ltv"]
    assert len(ax.patches) == len(axd.patches) == 8
    heights = sorted(p.get_height() for p in axd.patches)
    assert heights[0] == pytest.approx(499.2 - 497.7) and heights[-1] == pytest.approx(612.0 - 497.7)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["nominal", "road1", "high-level plan", "cycle driven exactly"]
    assert [line.get_ydata()[0] for line in ax.get_lines()] == [497.7, 560.6]
    assert sum(t.get_text() == "FAILED" for t in ax.texts + axd.texts) == 2


def test_energy_comparison_stage_writes_the_figure(tmp_path):
    from sindyc_ev.ev.study import energy_comparison_stage

    roads = [
        {
            "name": n,
            "failed": [],
            "rows": [{"controller": c, "battery_energy_wh": e + k} for k, c in enumerate(("nmpc", "qp"))],
        }
        for n, e in (("a-nominal", 500.0), ("a-road1", 505.0))
    ]
    entry = energy_comparison_stage({"battery_energy_wh": 498.0, "baseline_energy_wh": 560.0}, roads, tmp_path)
    assert entry == {"figure": "energy_by_controller.png", "roads": ["a-nominal", "a-road1"]}
    assert (tmp_path / "energy_by_controller.png").stat().st_size > 10_000


# -- plan figures -----------------------------------------------------------------------------------


def _plan(model_name):
    plant, plan, road, _ = _runs(model_name)
    return SimpleNamespace(
        time_s=plan.time_s,
        states=plan.states,
        inputs=plan.inputs[:-1],
        state_names=plan.state_names,
        input_names=plan.input_names,
        band_lower_mps=road.lower_mps,
        band_upper_mps=road.upper_mps,
        cycle_speed_mps=road.speed_mps,
        battery_energy_wh=123.4,
        cycle_name="synthetic",
        model_name=model_name,
        objective="energy",
    )


@pytest.mark.parametrize("model_name", ["general", "thermal"])
def test_each_plan_figure_shows_what_its_name_says(tmp_path, figures, model_name):
    paths = control_plots.plot_plan(_plan(model_name), tmp_path)
    assert [p.name for p in paths] == list(control_plots.PLOT_FILES[: 4 if model_name == "thermal" else 3])
    ylabels = {p.name: [ax.get_ylabel() for ax in fig.axes] for p, fig in zip(paths, figures)}
    assert ylabels["speed_band.png"] == ["speed v [m/s]"]
    assert ylabels["forces.png"] == ["force [kN]"]
    assert ylabels["soc.png"] == ["SOC [%]"]  # no speed or force panels repeated
    if model_name == "thermal":
        assert ylabels["temperature.png"] == ["battery temperature T [°C]", "cooling power P_cool [W]"]
    for p, fig in zip(paths, figures):
        assert p.stat().st_size > 5_000
        _check_axes(fig)


# -- identification figures -------------------------------------------------------------------------


def test_pareto_labels_do_not_overlap_and_the_y_label_is_not_cut(tmp_path, figures):
    from sindyc_ev.identification.selection import SweepPoint

    points = [
        (0.0, 19, 0.0040),
        (1e-4, 18, 0.0041),
        (3e-4, 18, 0.0041),
        (1e-3, 16, 0.0042),
        (3e-3, 15, 0.0043),
        (0.01, 12, 0.005),
        (0.03, 10, 0.009),
        (0.1, 8, 0.02),
        (0.2, 8, 0.02),
        (0.3, 5, 0.2),
    ]
    sweep = [SweepPoint(threshold=t, complexity=c, validation_window_nrmse=e, status="ok") for t, c, e in points]
    path = ident_plots.plot_pareto(sweep, tmp_path / "pareto.png", selected=1e-3, title="sweep", window_s=20.0)
    assert path.stat().st_size > 10_000
    fig = figures[-1]
    (ax,) = fig.axes
    _check_axes(fig)
    texts = [t.get_text() for t in ax.texts]
    assert "0.0003, 0.0001" in texts and "0.2, 0.1" in texts and len(texts) == 8  # one label per distinct model
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()  # the figure is closed: a canvas of its own
    fig.draw(renderer)
    boxes = [t.get_window_extent(renderer) for t in ax.texts]
    for a, b in combinations(boxes, 2):
        assert not a.overlaps(b), "threshold labels overlap"
    label = ax.yaxis.label.get_window_extent(renderer)
    assert label.x0 >= 0 and label.y0 >= 0 and label.y1 <= fig.bbox.height, "y label cut"
    assert "20-s windows" in ax.get_ylabel() and "[%]" in ax.get_ylabel()


class _Predictor:
    """A discrete predictor of speed and SOC (and temperature) from the inputs."""

    kind = "discrete"
    dt_s = 1.0

    def __init__(self, thermal: bool):
        self.state_names = ("v_mps", "soc_pct") + (("temp_c",) if thermal else ())
        self.learned_state_names = self.state_names
        self.units = {"v_mps": "m/s", "soc_pct": "%", "temp_c": "°C", "f_acc_n": "N", "f_brake_n": "N", "p_cool_w": "W"}

    def step(self, x, u):  # batched: rows of states and inputs
        x, u = np.atleast_2d(x).astype(float), np.atleast_2d(u)
        nxt = [x[:, 0] + (u[:, 0] - u[:, 1]) / 1500.0 - 0.01 * x[:, 0], x[:, 1] - 1e-5 * u[:, 0]]
        if x.shape[1] > 2:
            nxt.append(x[:, 2] + 1e-4 * u[:, 0] - 1e-6 * u[:, 2])
        return np.column_stack(nxt)


@pytest.mark.parametrize("model_name", ["general", "thermal"])
def test_rollout_axes_have_readable_labels_with_units(tmp_path, figures, model_name):
    plant, plan, _, _ = _runs(model_name)
    path = ident_plots.plot_rollout(
        _Predictor(model_name == "thermal"), plan, tmp_path / "rollout.png", title="rollout", window_s=20.0
    )
    assert path.stat().st_size > 10_000
    fig = figures[-1]
    _check_axes(fig)
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert "speed v [m/s]" in ylabels and "SOC [%]" in ylabels and not any("v_mps" in y for y in ylabels)
    assert ylabels[0] == "force [N]"  # the input panel has its unit
    if model_name == "thermal":  # the cooling power on a twin axis, in the same legend as the forces
        assert "temperature T [°C]" in ylabels and "cooling power P_cool [W]" in ylabels
        legend = next(
            ax.get_legend()
            for ax in fig.axes
            if ax.get_legend() and "force" in " ".join(t.get_text() for t in ax.get_legend().get_texts())
        )
        assert [t.get_text() for t in legend.get_texts()] == [
            "traction force F_acc",
            "braking force F_brake",
            "cooling power P_cool",
        ]
    assert "time [s]" in [ax.get_xlabel() for ax in fig.axes]


# -- simulate's trajectory figure: twin axes with one legend ------------------------------------------


def test_twin_axis_legends_combine_both_axes(tmp_path, figures):
    plant, plan, _, _ = _runs("thermal")
    plotting.plot_trajectory(plan, tmp_path / "trajectory.png")
    fig = figures[-1]
    _check_axes(fig)
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes if ax.get_legend()]
    assert ["speed v", "F_acc", "F_brake"] in legends
    assert ["battery temperature T", "cooling power P_cool"] in legends


def test_axis_label_is_readable():
    assert plotting.axis_label("v_mps") == "speed v [m/s]"
    assert plotting.axis_label("temp_c", {"temp_c": "°C"}) == "temperature T [°C]"
    assert plotting.axis_label("theta_rad", {"theta_rad": "rad"}) == "theta_rad [rad]"
    assert plotting.axis_label("x") == "x"


# -- report -----------------------------------------------------------------------------------------


def test_identification_table_shows_the_full_run_error_beside_the_window_error():
    from sindyc_ev.ev.report import _identification_rows

    def entry(window, full):
        preds = ("sindyc", "jacobian", "dmdc", "persistence", "noise_floor")
        return {
            "test_window_nrmse_mean_pct": {p: {"v_mps": window} for p in preds},
            "test_full_nrmse_mean_pct": {p: {"v_mps": full} for p in preds},
            "test_window_nrmse_pct": {p: {"v_mps": 9.0} for p in preds},
            "test_full_nrmse_pct": {p: {"v_mps": 8.0} for p in preds},
        }

    rows = _identification_rows({"linear": entry(0.584, 1.992)})
    assert rows[0] == ["speed v", "SINDyC linear", "0.584", "1.992", "9.000", "8.000"]


def test_report_captions_of_the_new_figures_use_summary_numbers_only():
    from sindyc_ev.ev.report import _closed_loop_caption, _energy_audit_blocks, _zoom_caption

    road = {
        "name": "r",
        "difference_reference": "plan",
        "zoom_windows": [{"kind": "stop", "label": "stop", "start_s": 113.0, "end_s": 151.0}],
    }
    assert "stop (113–151 s)" in _zoom_caption(road) and "the plan's" in _zoom_caption(road)
    assert "battery temperature" in _closed_loop_caption(road, True)
    assert not re.search(r"\d", _closed_loop_caption(road, False))
    blocks = _energy_audit_blocks(None, {"figure": "energy_by_controller.png", "roads": ["r"]})
    assert blocks[0] == ("h2", "Where the energy goes") and blocks[1][:2] == ("figure", "energy_by_controller.png")


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg", ".jpg"])
def test_save_figure_writes_every_format_matplotlib_writes(tmp_path, suffix):
    """The PNG's compression level is given to the PNG writer only (PDF and SVG take no such argument)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    path = plotting.save_figure(fig, tmp_path / f"f{suffix}")
    head = path.read_bytes()[:8]
    assert {".png": head.startswith(b"\x89PNG"), ".pdf": head.startswith(b"%PDF"), ".svg": b"<?xml" in head}.get(
        suffix, len(head) == 8
    )
