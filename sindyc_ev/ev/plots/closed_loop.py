"""The EV's closed-loop figures: low level against the plan (thesis Figs. 45–48), zoomed windows,
the energy per controller and the energy audit."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sindyc_ev.plots import controller_styles, plt, save_figure

__all__ = [
    "difference_reference",
    "zoom_windows",
    "plot_closed_loop",
    "plot_closed_loop_zoom",
    "plot_energy_by_controller",
    "plot_energy_audit",
]

_PLAN_STYLE = {"color": "k", "ls": "--", "marker": None}


def _healthy(result) -> bool:
    return bool(((getattr(result, "metrics", None) or {}).get("health") or {"ok": True}).get("ok", True))


def difference_reference(results) -> str:
    """What the difference panels of :func:`plot_closed_loop` subtract: ``"nmpc"`` (the controller
    with the true model) when it ran and is healthy, else ``"plan"``."""
    return "nmpc" if any(r.controller == "nmpc" and _healthy(r) for r in results) else "plan"


def _sig(traj, name: str) -> np.ndarray:
    """A state or input column of a trajectory-like object (``states``/``inputs`` with names)."""
    if name in traj.state_names:
        return np.asarray(traj.states)[:, list(traj.state_names).index(name)]
    return np.asarray(traj.inputs)[:, list(traj.input_names).index(name)]


def _line(
    ax, t, y, style: dict, *, i: int = 0, n: int = 1, label=None, lw: float = 1.0, step: bool = False, marks: int = 12
):
    """One line in a controller's style; about ``marks`` markers, staggered between the ``n`` lines."""
    t, y = np.asarray(t), np.asarray(y)
    kw = {"color": style["color"], "ls": style["ls"], "lw": lw, "label": label}
    if style.get("marker") and not step and t.size > 2:
        every = max(1, t.size // marks)
        kw |= {
            "marker": style["marker"],
            "ms": 3.5,
            "mfc": "none",
            "mew": 0.8,
            "markevery": (min((i * every) // max(n, 1), t.size - 1), every),
        }
    if step:
        return ax.step(t, y, where="post", **kw)
    return ax.plot(t, y, **kw)


def _cumulative_energy_wh(traj, plant=None, wh_per_pct=None) -> np.ndarray:
    """Battery energy drawn since the start at every sample: the plant's own ``battery_energy_wh``
    interval by interval, else ``wh_per_pct`` × the SOC drop."""
    if plant is not None:
        x = np.asarray(traj.states, dtype=float)
        steps = [plant.battery_energy_wh(x[k : k + 2]) for k in range(x.shape[0] - 1)]
        return np.concatenate([[0.0], np.cumsum(steps)])
    soc = _sig(traj, "soc_pct")
    return wh_per_pct * (soc[0] - soc)


def _wh_per_soc_pct(results) -> float | None:
    """Battery energy per percent of SOC, from a run's own metrics (exact for a constant capacity)."""
    for r in results:
        e = (r.metrics or {}).get("battery_energy_wh")
        soc = _sig(r.trajectory, "soc_pct")
        if e is not None and abs(soc[0] - soc[-1]) > 1e-9:
            return float(e) / float(soc[0] - soc[-1])
    return None


def _outside_legend(ax, **kw):
    """A legend right of the axes (it never hides a line)."""
    return ax.legend(
        **({"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 7.5, "borderaxespad": 0.0} | kw)
    )


def plot_closed_loop(results, plan, road, path: str | Path, title: str = "", *, plant=None) -> Path:
    """Low level against high level (thesis Figs. 45–48), every controller on the same axes,
    with difference panels that separate controllers lying on top of each other.

    Panels: speed with the road band, the nominal cycle and the plan; speed minus the reference
    run's; net force; cumulative battery energy minus the reference run's; SOC; battery
    temperature (thermal models). The reference is NMPC (true model) when it ran healthy, else
    the plan (:func:`difference_reference`). Each controller keeps one colour, dash and marker.

    Parameters
    ----------
    results : sequence of ClosedLoopResult
    plan : Trajectory-like
        The high-level plan (``time_s``, ``states``, ``inputs``, ``state_names``).
    road : Road
    plant : model, optional
        For the cumulative battery energy (its ``battery_energy_wh``); without it the energy is
        the SOC drop times each run's energy per percent of SOC (exact for a constant capacity).
    """
    results = list(results)
    styles = controller_styles([r.controller for r in results])
    n = len(results)
    thermal = "temp_c" in plan.state_names
    ref_name = difference_reference(results)
    ref = plan if ref_name == "plan" else next(r.trajectory for r in results if r.controller == ref_name)
    ref_style = _PLAN_STYLE if ref_name == "plan" else styles[ref_name]
    panels = ["speed", "dv", "force", "de", "soc"] + (["temp"] if thermal else [])
    ratios = {"speed": 1.7, "dv": 1.0, "force": 1.2, "de": 1.0, "soc": 1.0, "temp": 1.0}
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(11.5, 1.75 * sum(ratios[p] for p in panels) + 0.8),
        sharex=True,
        gridspec_kw={"height_ratios": [ratios[p] for p in panels]},
    )
    ax = dict(zip(panels, axes))
    t_plan = plan.time_s

    a = ax["speed"]
    a.fill_between(road.time_s, road.lower_mps, road.upper_mps, color="0.87", label="road band")
    a.plot(road.cycle.time_s, road.cycle.speed_mps, color="0.45", lw=0.8, ls=":", label="cycle")
    if getattr(road, "seed", None) is not None:
        a.plot(road.time_s, road.speed_mps, color="0.6", lw=0.8, ls="-", label="road (traffic) speed")
    a.plot(t_plan, _sig(plan, "v_mps"), lw=1.1, label="high-level plan", **_without_marker(_PLAN_STYLE))
    for i, r in enumerate(results):
        _line(a, r.trajectory.time_s, r.trajectory["v_mps"], styles[r.controller], i=i, n=n, label=r.controller)
    a.set_ylabel("speed v [m/s]")
    _outside_legend(a)

    t_ref = ref.time_s
    # -- speed minus the reference
    a = ax["dv"]
    a.axhline(0.0, lw=1.0, label=f"{ref_name} (reference)", **_without_marker(ref_style))
    v_ref = _sig(ref, "v_mps")
    if ref_name != "plan":
        a.plot(
            t_ref,
            np.interp(t_ref, t_plan, _sig(plan, "v_mps")) - v_ref,
            lw=1.0,
            label="high-level plan",
            **_without_marker(_PLAN_STYLE),
        )
    for i, r in enumerate(results):
        if r.controller != ref_name:
            tr = r.trajectory
            _line(
                a,
                t_ref,
                np.interp(t_ref, tr.time_s, tr["v_mps"]) - v_ref,
                styles[r.controller],
                i=i,
                n=n,
                label=r.controller,
            )
    a.set_ylabel(f"speed\n− {ref_name}'s [m/s]")
    _outside_legend(a)

    # -- net force
    a = ax["force"]
    a.step(
        t_plan,
        (_sig(plan, "f_acc_n") - _sig(plan, "f_brake_n")) / 1e3,
        where="post",
        lw=0.9,
        label="high-level plan",
        **_without_marker(_PLAN_STYLE),
    )
    for i, r in enumerate(results):
        tr = r.trajectory
        _line(
            a,
            tr.time_s,
            (tr["f_acc_n"] - tr["f_brake_n"]) / 1e3,
            styles[r.controller],
            i=i,
            n=n,
            label=r.controller,
            lw=0.8,
            step=True,
        )
    a.set_ylabel("net force\nF_acc − F_brake [kN]")
    _outside_legend(a)

    # -- cumulative battery energy minus the reference
    a = ax["de"]
    wh = None if plant is not None else _wh_per_soc_pct(results)
    a.axhline(0.0, lw=1.0, label=f"{ref_name} (reference)", **_without_marker(ref_style))
    if plant is not None or wh is not None:

        def energy(traj):
            return _cumulative_energy_wh(traj, plant, wh)

        e_ref = energy(ref)
        unit, what = "Wh", "cumulative battery energy"
    else:  # no way to turn SOC into energy: the SOC used instead

        def energy(traj):
            soc = _sig(traj, "soc_pct")
            return soc[0] - soc

        e_ref = energy(ref)
        unit, what = "%", "cumulative SOC drop"
    if ref_name != "plan":
        a.plot(
            t_ref,
            np.interp(t_ref, t_plan, energy(plan)) - e_ref,
            lw=1.0,
            label="high-level plan",
            **_without_marker(_PLAN_STYLE),
        )
    for i, r in enumerate(results):
        if r.controller != ref_name:
            tr = r.trajectory
            _line(
                a,
                t_ref,
                np.interp(t_ref, tr.time_s, energy(tr)) - e_ref,
                styles[r.controller],
                i=i,
                n=n,
                label=r.controller,
            )
    a.set_ylabel(f"{what}\n− {ref_name}'s [{unit}]")
    _outside_legend(a)

    # -- SOC, temperature
    a = ax["soc"]
    a.plot(t_plan, _sig(plan, "soc_pct"), lw=1.1, label="high-level plan", **_without_marker(_PLAN_STYLE))
    for i, r in enumerate(results):
        _line(a, r.trajectory.time_s, r.trajectory["soc_pct"], styles[r.controller], i=i, n=n, label=r.controller)
    a.set_ylabel("SOC [%]")
    _outside_legend(a)
    if thermal:
        a = ax["temp"]
        a.plot(t_plan, _sig(plan, "temp_c"), lw=1.1, label="high-level plan", **_without_marker(_PLAN_STYLE))
        for i, r in enumerate(results):
            _line(a, r.trajectory.time_s, r.trajectory["temp_c"], styles[r.controller], i=i, n=n, label=r.controller)
        a.set_ylabel("battery\ntemperature T [°C]")
        _outside_legend(a)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


def _without_marker(style: dict) -> dict:
    return {"color": style["color"], "ls": style["ls"]}


#: Titles of the zoom windows of :func:`zoom_windows`.
_WINDOW_LABELS = {"acceleration": "strong acceleration", "stop": "stop", "cruise": "cruise", "whole": "whole cycle"}


def zoom_windows(time_s, speed_mps, width_s: float | None = None, *, stop_mps: float = 0.1) -> list[dict]:
    """Up to three windows of a drive cycle to look at closely: its strongest acceleration, a stop
    (with the approach, or the start when it has only the first) and its steadiest cruise, not
    overlapping; each ``{"kind", "label", "start_s", "end_s"}`` on the cycle's samples.

    Parameters
    ----------
    time_s, speed_mps : array-like
        The cycle.
    width_s : float, optional
        Length of each window; default an eighth of the cycle, within [10, 40] s.
    stop_mps : float, default=0.1
        Speeds up to this are standing still.
    """
    t, v = np.asarray(time_s, dtype=float), np.asarray(speed_mps, dtype=float)
    n = t.size
    if n < 3:
        return []
    dt = float(np.median(np.diff(t)))
    if width_s is None:
        width_s = float(np.clip((t[-1] - t[0]) / 8.0, 10.0, 40.0))
    w = max(2, int(round(width_s / dt)))
    if w >= n - 1:
        return [{"kind": "whole", "label": _WINDOW_LABELS["whole"], "start_s": float(t[0]), "end_s": float(t[-1])}]
    spans: list[tuple[int, int]] = []
    out: list[dict] = []

    def take(kind: str, k0: int) -> bool:
        k0 = int(np.clip(k0, 0, n - 1 - w))
        k1 = k0 + w
        if any(k0 < c1 and c0 < k1 for c0, c1 in spans):
            return False
        spans.append((k0, k1))
        out.append({"kind": kind, "label": _WINDOW_LABELS[kind], "start_s": float(t[k0]), "end_s": float(t[k1])})
        return True

    # the strongest acceleration (over a few seconds), a third into the window
    m = max(1, int(round(4.0 / dt)))
    acc = np.convolve(np.gradient(v, t), np.ones(m) / m, mode="same")
    for k in np.argsort(-acc):
        if acc[k] < 0.2:
            break
        if take("acceleration", int(k) - w // 3):
            break
    # a stop: an interior one short enough to show arrival and departure, else the longest interior
    # one from its approach, else the first (its departure) or the last (its approach)
    still = v <= stop_mps
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    runs = [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]
    interior = [(a, b) for a, b in runs if a > 0 and b < n - 1]
    short = sorted((r for r in interior if r[1] - r[0] <= 0.6 * w), key=lambda r: r[0] - r[1])
    long_ = sorted((r for r in interior if r[1] - r[0] > 0.6 * w), key=lambda r: r[0] - r[1])
    candidates = (
        [(a + b) // 2 - w // 2 for a, b in short]
        + [a - w // 3 for a, b in long_]
        + [b - (2 * w) // 3 for a, b in runs if a == 0]
        + [a - w // 3 for a, b in runs if b == n - 1]
    )
    for k0 in candidates:
        if take("stop", k0):
            break
    # the steadiest cruise: least relative spread of the speed, well above walking pace
    c = np.concatenate([[0.0], np.cumsum(v)])
    c2 = np.concatenate([[0.0], np.cumsum(v * v)])
    mean = (c[w + 1 :] - c[: -(w + 1)]) / (w + 1)
    var = np.maximum((c2[w + 1 :] - c2[: -(w + 1)]) / (w + 1) - mean**2, 0.0)
    vmin = np.array([v[k : k + w + 1].min() for k in range(mean.size)])
    ok = vmin > max(2.0, 0.3 * float(v.max()))
    score = np.where(ok, np.sqrt(var) / np.maximum(mean, 1e-9), np.inf)
    for k0 in np.argsort(score):
        if not np.isfinite(score[k0]):
            break
        if take("cruise", int(k0)):
            break
    return out


def plot_closed_loop_zoom(results, plan, road, path: str | Path, title: str = "", *, windows=None) -> Path:
    """Windows of the closed loops seen closely (default :func:`zoom_windows` of the road's cycle:
    a strong acceleration, a stop, a cruise): per window, the speed in the road band with the plan
    and every controller, the speed minus the reference run's (:func:`difference_reference`) and
    the net force. One legend for the figure."""
    results = list(results)
    if windows is None:
        windows = zoom_windows(road.cycle.time_s, road.cycle.speed_mps)
    if not windows:
        windows = [
            {
                "kind": "whole",
                "label": _WINDOW_LABELS["whole"],
                "start_s": float(plan.time_s[0]),
                "end_s": float(plan.time_s[-1]),
            }
        ]
    styles = controller_styles([r.controller for r in results])
    n = len(results)
    ref_name = difference_reference(results)
    ref = plan if ref_name == "plan" else next(r.trajectory for r in results if r.controller == ref_name)
    ref_style = _PLAN_STYLE if ref_name == "plan" else styles[ref_name]
    ncol = len(windows)
    fig, axes = plt.subplots(
        3,
        ncol,
        figsize=(4.3 * ncol + 0.6, 8.4),
        sharex="col",
        squeeze=False,
        gridspec_kw={"height_ratios": [1.5, 1.0, 1.1]},
    )
    t_plan, t_ref = plan.time_s, ref.time_s
    v_ref = _sig(ref, "v_mps")

    def cut(t, *ys):
        t = np.asarray(t)
        k = np.flatnonzero((t >= a0 - 1e-9) & (t <= a1 + 1e-9))
        return (t[k],) + tuple(np.asarray(y)[k] for y in ys)

    for c, win in enumerate(windows):
        a0, a1 = float(win["start_s"]), float(win["end_s"])
        ax = axes[0, c]
        tt, lo, hi = cut(road.time_s, road.lower_mps, road.upper_mps)
        ax.fill_between(tt, lo, hi, color="0.87", label="road band")
        ax.plot(*cut(road.cycle.time_s, road.cycle.speed_mps), color="0.45", lw=0.9, ls=":", label="cycle")
        ax.plot(*cut(t_plan, _sig(plan, "v_mps")), lw=1.2, label="high-level plan", **_without_marker(_PLAN_STYLE))
        for i, r in enumerate(results):
            _line(
                ax,
                *cut(r.trajectory.time_s, r.trajectory["v_mps"]),
                styles[r.controller],
                i=i,
                n=n,
                label=r.controller,
                lw=1.1,
                marks=7,
            )
        ax.set_title(f"{win['label']}, {a0:g}–{a1:g} s", fontsize=10)
        ax.set_ylabel("speed v [m/s]")
        ax = axes[1, c]
        ax.axhline(0.0, lw=1.0, **_without_marker(ref_style))
        tr_, vr = cut(t_ref, v_ref)
        if ref_name != "plan":
            ax.plot(tr_, np.interp(tr_, t_plan, _sig(plan, "v_mps")) - vr, lw=1.1, **_without_marker(_PLAN_STYLE))
        for i, r in enumerate(results):
            if r.controller != ref_name:
                _line(
                    ax,
                    tr_,
                    np.interp(tr_, r.trajectory.time_s, r.trajectory["v_mps"]) - vr,
                    styles[r.controller],
                    i=i,
                    n=n,
                    lw=1.1,
                    marks=7,
                )
        ax.set_ylabel(f"speed − {ref_name}'s [m/s]")
        ax = axes[2, c]
        ax.step(
            *cut(t_plan, (_sig(plan, "f_acc_n") - _sig(plan, "f_brake_n")) / 1e3),
            where="post",
            lw=1.0,
            **_without_marker(_PLAN_STYLE),
        )
        for i, r in enumerate(results):
            tr = r.trajectory
            _line(
                ax,
                *cut(tr.time_s, (tr["f_acc_n"] - tr["f_brake_n"]) / 1e3),
                styles[r.controller],
                i=i,
                n=n,
                lw=0.9,
                step=True,
            )
        ax.set_ylabel("net force [kN]")
        ax.set_xlabel("time [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 8), fontsize=8.5, frameon=False)
    return save_figure(fig, path, title=title, grid=axes.ravel(), rect=(0, 0.05, 1, 1))


def plot_energy_by_controller(
    energies: dict,
    path: str | Path,
    *,
    plan_wh: float,
    baseline_wh: float | None = None,
    failed: dict | None = None,
    title: str = "",
) -> Path:
    """Battery energy of every controller on every road, beside the plan's.

    Left: grouped bars (one group per controller in its colour, one bar per road, told apart by
    hatching) with the plan and the cycle driven exactly as reference lines. Right: each run's
    energy minus the plan's, where differences of a few Wh are visible.

    Parameters
    ----------
    energies : dict
        ``{road name: {controller: battery energy [Wh]}}``.
    plan_wh : float
        The high-level plan's battery energy.
    baseline_wh : float, optional
        Driving the cycle exactly.
    failed : dict, optional
        ``{road name: [controller, ...]}`` of failed runs: drawn hollow, marked FAILED.
    """
    from matplotlib.patches import Patch

    roads = list(energies)
    ctrls = list(dict.fromkeys(c for road in roads for c in energies[road]))
    styles = controller_styles(ctrls)
    hatches = ("", "///", "...", "xxx", "\\\\\\", "++")
    fig, (ax, axd) = plt.subplots(1, 2, figsize=(max(10.0, 2.2 * len(ctrls) + 4.0), 4.8))
    x = np.arange(len(ctrls))
    width = 0.8 / max(len(roads), 1)
    for j, road in enumerate(roads):
        off = (j - (len(roads) - 1) / 2.0) * width
        for i, c in enumerate(ctrls):
            e = energies[road].get(c)
            bad = c in ((failed or {}).get(road) or ())
            if e is None or not np.isfinite(e):
                if bad:
                    for a in (ax, axd):
                        a.annotate(
                            "FAILED",
                            (x[i] + off, 0.0),
                            textcoords="offset points",
                            xytext=(0, 2),
                            ha="center",
                            va="bottom",
                            fontsize=7,
                            color="C3",
                        )
                continue
            kw = (
                {"facecolor": "none", "edgecolor": "C3", "hatch": "xx", "lw": 1.0}
                if bad
                else {
                    "facecolor": styles[c]["color"],
                    "alpha": 1.0 if j == 0 else 0.6,
                    "hatch": hatches[j % len(hatches)],
                    "edgecolor": "0.15",
                    "lw": 0.5,
                }
            )
            for a, val, fmt in ((ax, e, "{:.1f}"), (axd, e - plan_wh, "{:+.1f}")):
                a.bar(x[i] + off, val, width * 0.92, **kw)
                up = val >= 0 or a is ax
                a.annotate(
                    "FAILED" if bad else fmt.format(val),
                    (x[i] + off, max(val, 0.0) if a is ax else val),
                    textcoords="offset points",
                    xytext=(0, 2 if up else -2),
                    ha="center",
                    va="bottom" if up else "top",
                    fontsize=7,
                    color="C3" if bad else "0.1",
                )
    ax.axhline(plan_wh, color="k", ls="--", lw=1.1, label="high-level plan", zorder=3)
    if baseline_wh is not None:
        ax.axhline(baseline_wh, color="0.4", ls=":", lw=1.3, label="cycle driven exactly", zorder=3)
    axd.axhline(0.0, color="k", ls="--", lw=1.1, label="high-level plan", zorder=3)
    tops = [v for road in roads for v in energies[road].values() if v is not None and np.isfinite(v)]
    tops += [plan_wh] + ([baseline_wh] if baseline_wh is not None else [])
    ax.set_ylim(min(0.0, min(tops) * 1.1), max(tops) * 1.08)
    lo, hi = axd.get_ylim()
    pad = 0.1 * (hi - lo)
    axd.set_ylim(lo - (pad if lo < 0 else 0.0), hi + pad)
    road_patches = [
        Patch(facecolor="0.6", edgecolor="0.15", hatch=hatches[j % len(hatches)], lw=0.5, label=road)
        for j, road in enumerate(roads)
    ]
    for a in (ax, axd):
        a.set_xticks(x, ctrls)
        a.set_xlabel("controller")
    h, lab = ax.get_legend_handles_labels()
    fig.legend(
        road_patches + h,
        [p.get_label() for p in road_patches] + lab,
        loc="lower center",
        ncol=len(road_patches) + len(h),
        fontsize=8.5,
        frameon=False,
    )
    ax.set_ylabel("battery energy [Wh]")
    ax.set_title("battery energy on the plant", fontsize=10)
    axd.set_ylabel("battery energy − plan's [Wh]")
    axd.set_title("difference to the high-level plan", fontsize=10)
    return save_figure(fig, path, title=title, grid=[ax, axd], rect=(0, 0.06, 1, 1))


#: Labels and colours of the energy-audit parts (sindyc_ev.ev.energy.PART_KEYS).
_AUDIT_STYLE = {
    "aerodynamic": ("aerodynamic drag", "C0"),
    "rolling": ("rolling resistance", "C1"),
    "grade": ("grade", "C7"),
    "kinetic_change": ("change of kinetic energy", "C8"),
    "friction_brake": ("friction brake", "C5"),
    "regen_loss": ("braking loss (1 − η)", "C3"),
    "drivetrain_loss": ("drive-train losses", "C4"),
    "joule_loss": ("Joule loss R·I²", "C6"),
    "cooling": ("cooling", "C9"),
}


def plot_energy_audit(audits: dict, path: str | Path, title: str = "") -> Path:
    """Stacked bars of the battery energy's parts (Wh), one bar per run (``{label: audit}``), with
    the battery energy itself marked; a part can be negative (kinetic energy left at the end)."""
    labels = list(audits)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(labels) + 3.0), 4.6))
    x = np.arange(len(labels))
    pos, neg = np.zeros(len(labels)), np.zeros(len(labels))
    for key, (name, color) in _AUDIT_STYLE.items():
        vals = np.array([float(audits[lab].get(key) or 0.0) for lab in labels])
        if not np.any(np.abs(vals) > 1e-9):
            continue
        base = np.where(vals >= 0, pos, neg)
        ax.bar(x, vals, 0.6, bottom=base, color=color, label=name)
        pos, neg = pos + np.maximum(vals, 0), neg + np.minimum(vals, 0)
    battery = [float(audits[lab]["battery"]) for lab in labels]
    ax.plot(x, battery, "k_", ms=30, mew=2, label="battery energy")
    for xi, b in zip(x, battery):
        ax.annotate(f"{b:.0f}", (xi, b), textcoords="offset points", xytext=(0, 4), ha="center", fontsize=8)
    ax.set_xticks(x, labels, rotation=15)
    ax.set_ylabel("energy [Wh]")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return save_figure(fig, path, title=title, grid=[ax])
