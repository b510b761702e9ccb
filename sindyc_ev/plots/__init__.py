"""Figures (matplotlib; headless unless a backend was chosen).

The Agg backend is selected only when nobody chose one: not when ``MPLBACKEND`` is set (a
Jupyter kernel sets it to its inline backend, so figures of a notebook still show) and not when
pyplot was imported already.

The toolkit's figures (any system's trajectory, states and tracking run) and the helpers
every figure uses (:func:`save_figure`, :func:`axis_label`, :func:`controller_styles`); the EV
application's figures are in :mod:`sindyc_ev.ev.plots`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import matplotlib

if "MPLBACKEND" not in os.environ and "matplotlib.pyplot" not in sys.modules:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sindyc_ev.simulation import Trajectory  # noqa: E402

__all__ = [
    "save_figure",
    "axis_label",
    "legend_all",
    "controller_styles",
    "plot_trajectory",
    "plot_states",
    "plot_tracking",
    "SIGNAL_NAMES",
]

#: Readable names of the EV models' signals for axis labels and legends (``axis_label`` adds the unit).
SIGNAL_NAMES = {
    "s_m": "distance s",
    "v_mps": "speed v",
    "soc_pct": "SOC",
    "temp_c": "temperature T",
    "f_acc_n": "traction force F_acc",
    "f_brake_n": "braking force F_brake",
    "p_cool_w": "cooling power P_cool",
}
#: Units of those signals, used when the caller gives none.
_SIGNAL_UNITS = {
    "s_m": "m",
    "v_mps": "m/s",
    "soc_pct": "%",
    "temp_c": "°C",
    "f_acc_n": "N",
    "f_brake_n": "N",
    "p_cool_w": "W",
}


#: zlib level of the PNGs: 1 writes a figure faster than Pillow's default 6, for slightly larger files (the study
#: and every command write theirs while the user waits).
PNG_COMPRESS_LEVEL = 1


def save_figure(fig, path: str | Path, *, title: str = "", grid=(), rect=None, layout: bool = True) -> Path:
    """Finish a figure the project's way and write it: grid on ``grid`` axes, optional
    suptitle, tight layout (inside ``rect`` when given, e.g. to leave room for a figure legend;
    ``layout=False``: the caller laid it out already), PNG at 110 dpi; the figure is closed. Returns the path."""
    for a in grid:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    if layout:
        fig.tight_layout(rect=rect)  # (rect None: the whole figure)
    path = Path(path)
    fmt = path.suffix[1:].lower() or str(plt.rcParams["savefig.format"])
    png = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} if fmt == "png" else {}  # (PDF and SVG take none)
    fig.savefig(path, dpi=110, **png)
    plt.close(fig)
    return path


def axis_label(name: str, units: dict | None = None) -> str:
    """The axis label of a signal: ``"speed v [m/s]"`` for ``v_mps`` — the readable name of the EV
    models' signals (:data:`SIGNAL_NAMES`), any other name as it is, with its unit (from ``units``,
    else the EV models' own) in brackets when there is one."""
    unit = (units or {}).get(name) or _SIGNAL_UNITS.get(name, "")
    text = SIGNAL_NAMES.get(name, name)
    return f"{text} [{unit}]" if unit else text


def legend_all(ax, *twins, **kwargs):
    """One legend for the lines of ``ax`` and of its twin axes (``twinx``), drawn on the top-most
    axes so that no line hides it; None when nothing is labelled."""
    handles, labels = [], []
    for a in (ax,) + twins:
        h, lab = a.get_legend_handles_labels()
        handles += h
        labels += lab
        if a.get_legend() is not None:
            a.get_legend().remove()
    if not handles:
        return None
    return (twins[-1] if twins else ax).legend(handles, labels, **kwargs)


def _plot_inputs(ax, t, inputs, names, units=None, **legend_kw) -> list:
    """The inputs as zero-order-hold steps, grouped by unit: the first unit on ``ax``, the others on a
    twin axis (a third unit is named in the legend); one legend for all. Returns the axes used."""
    groups: dict[str, list[int]] = {}
    for j, name in enumerate(names):
        groups.setdefault((units or {}).get(name) or _SIGNAL_UNITS.get(name, ""), []).append(j)
    used = [ax]
    for g, (unit, idx) in enumerate(groups.items()):
        if g == 1:
            used.append(ax.twinx())
        a = used[min(g, 1)]
        for j in idx:
            label = SIGNAL_NAMES.get(names[j], names[j]) + (f" [{unit}]" if g >= 2 and unit else "")
            a.step(t, inputs[:, j], where="post", lw=0.8, color=f"C{j % 10}", label=label)
        if g < 2:
            if len(idx) == 1:
                a.set_ylabel(axis_label(names[idx[0]], units))
            else:
                what = "force" if unit == "N" else "inputs"
                a.set_ylabel(f"{what} [{unit}]" if unit else what)
    if len(names) > 1:
        legend_all(used[0], *used[1:], **({"loc": "upper right", "fontsize": 7} | legend_kw))
    return used


def plot_trajectory(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Speed and forces, SOC, and (thermal models) temperature and cooling, like Figs. 5–13."""
    thermal = "temp_c" in traj.state_names
    fig, axes = plt.subplots(3 if thermal else 2, 1, figsize=(9, 7.5 if thermal else 5.5), sharex=True)
    t = traj.time_s
    ax = axes[0]
    ax.plot(t, traj["v_mps"], color="C0", label="speed v")
    ax.set_ylabel("speed v [m/s]")
    ax2 = ax.twinx()
    ax2.step(t, traj["f_acc_n"], where="post", color="C1", lw=0.8, label="F_acc")
    ax2.step(t, traj["f_brake_n"], where="post", color="C3", lw=0.8, label="F_brake")
    ax2.set_ylabel("force [N]")
    legend_all(ax, ax2, loc="upper right", fontsize=8)
    axes[1].plot(t, traj["soc_pct"], color="C2")
    axes[1].set_ylabel("SOC [%]")
    if thermal:
        axes[2].plot(t, traj["temp_c"], color="C4", label="battery temperature T")
        axes[2].set_ylabel("battery temperature T [°C]")
        ax3 = axes[2].twinx()
        ax3.step(t, traj["p_cool_w"], where="post", color="C5", lw=0.8, label="cooling power P_cool")
        ax3.set_ylabel("cooling power P_cool [W]")
        legend_all(axes[2], ax3, loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


# -- closed loops ----------------------------------------------------------------------------

#: Line styles and markers of the controllers, by position (colours C0, C1, ...): lines that lie on
#: top of each other stay distinguishable by their dashes and markers.
_LINESTYLES = ("-", "--", "-.", (0, (1, 1.3)), (0, (6, 2, 1, 2, 1, 2)), (0, (3, 1.5)))
_MARKERS = (None, "o", "s", "^", "D", "v", "P", "X")


def controller_styles(names) -> dict:
    """``{controller: {"color", "ls", "marker"}}`` by position in ``names`` (the same in every figure
    of one set of runs)."""
    return {
        n: {"color": f"C{i % 10}", "ls": _LINESTYLES[i % len(_LINESTYLES)], "marker": _MARKERS[i % len(_MARKERS)]}
        for i, n in enumerate(names)
    }


def plot_states(traj: Trajectory, units: dict, path: str | Path, title: str = "") -> Path:
    """Any system's trajectory: one panel per state, one for the inputs (labels with units)."""
    n = len(traj.state_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 1.9 * (n + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = traj.time_s
    for i, name in enumerate(traj.state_names):
        axes[i].plot(t, traj.states[:, i], color=f"C{i}", lw=1.0)
        axes[i].set_ylabel(axis_label(name, units))
    _plot_inputs(axes[-1], t, traj.inputs, traj.input_names, units)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


def plot_tracking(result, reference, system, path: str | Path, title: str = "") -> Path:
    """A tracking closed loop: each state against its reference (and bounds, and its estimate when an
    estimator ran), then the inputs."""
    traj = result.trajectory
    estimates = getattr(result, "estimates", None)
    units = system.units
    n = len(traj.state_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 2.0 * (n + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = traj.time_s
    refs = {system.states.resolve(c): c for c in reference.values if c not in system.input_names}
    for i, name in enumerate(traj.state_names):
        ax = axes[i]
        ax.plot(t, traj.states[:, i], color="C0", lw=1.1, label="closed loop")
        if estimates is not None:
            ax.plot(t, estimates[:, i], color="C2", lw=0.8, ls="-.", label="estimate")
        if name in refs:
            ax.plot(t, reference.at(refs[name], t), color="k", lw=0.9, ls="--", label="reference")
        lo, hi = system.state_bounds.get(name, (None, None))
        bounded = False
        for b in (lo, hi):
            if b is not None and np.isfinite(b):
                ax.axhline(b, color="r", lw=0.7, ls=":", label=None if bounded else "bound")
                bounded = True
        ax.set_ylabel(axis_label(name, units))
        if len(ax.get_legend_handles_labels()[0]) > 1:
            ax.legend(loc="upper right", fontsize=7)
    used = _plot_inputs(axes[-1], t, traj.inputs, traj.input_names, units)
    fb = [r.t_s for r in result.records if r.fallback]
    if fb:
        axes[-1].plot(fb, np.zeros(len(fb)), "rx", ms=4, label="fallback step")
        legend_all(used[0], *used[1:], loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)
