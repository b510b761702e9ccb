"""Figures (matplotlib; headless unless a backend was chosen).

The Agg backend is selected only when nobody chose one: not when ``MPLBACKEND`` is set (a
Jupyter kernel sets it to its inline backend, so figures of a notebook still show) and not when
pyplot was imported already.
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

from .simulation import Trajectory  # noqa: E402

__all__ = ["save_figure", "plot_trajectory", "plot_closed_loop", "plot_states", "plot_tracking", "plot_energy_audit"]


def save_figure(fig, path: str | Path, *, title: str = "", grid=()) -> Path:
    """Finish a figure the project's way and write it: grid on ``grid`` axes, optional
    suptitle, tight layout, PNG at 110 dpi; the figure is closed. Returns the path."""
    for a in grid:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_trajectory(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Speed and forces, SOC, and (thermal models) temperature and cooling, like Figs. 5–13."""
    thermal = "temp_c" in traj.state_names
    fig, axes = plt.subplots(3 if thermal else 2, 1, figsize=(8, 7.5 if thermal else 5.5), sharex=True)
    t = traj.time_s
    ax = axes[0]
    ax.plot(t, traj["v_mps"], color="C0", label="speed")
    ax.set_ylabel("speed [m/s]")
    ax2 = ax.twinx()
    ax2.step(t, traj["f_acc_n"], where="post", color="C1", label="F_acc")
    ax2.step(t, traj["f_brake_n"], where="post", color="C3", label="F_brake")
    ax2.set_ylabel("force [N]")
    ax2.legend(loc="upper right")
    axes[1].plot(t, traj["soc_pct"], color="C2")
    axes[1].set_ylabel("SOC [%]")
    if thermal:
        axes[2].plot(t, traj["temp_c"], color="C4")
        axes[2].set_ylabel("battery temperature [°C]")
        ax3 = axes[2].twinx()
        ax3.step(t, traj["p_cool_w"], where="post", color="C5")
        ax3.set_ylabel("cooling power [W]")
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


def plot_closed_loop(results, plan, road, path: str | Path, title: str = "") -> Path:
    """Low level against high level (thesis Figs. 45–48), every controller on the same axes.

    Panels: speed with the road band, the nominal cycle and the plan; traction and braking
    force; SOC; battery temperature (thermal models).

    Parameters
    ----------
    results : sequence of ClosedLoopResult
    plan : Trajectory-like
        The high-level plan (``time_s``, ``states``, ``inputs``, ``state_names``).
    road : Road
    """
    thermal = "temp_c" in plan.state_names
    n = 4 if thermal else 3
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.6 * n), sharex=True)
    t_plan = plan.time_s
    col = lambda name: plan.states[:, list(plan.state_names).index(name)]  # noqa: E731
    inp = lambda name: plan.inputs[:, list(plan.input_names).index(name)]  # noqa: E731
    ax = axes[0]
    ax.fill_between(road.time_s, road.lower_mps, road.upper_mps, color="0.85", label="road band")
    ax.plot(road.cycle.time_s, road.cycle.speed_mps, color="0.5", lw=0.8, ls=":", label="cycle")
    ax.plot(t_plan, col("v_mps"), color="k", lw=1.0, ls="--", label="high-level plan")
    for i, res in enumerate(results):
        ax.plot(res.trajectory.time_s, res.trajectory["v_mps"], lw=0.9, color=f"C{i}", label=res.controller)
    ax.set_ylabel("speed [m/s]")
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    ax = axes[1]
    net_plan = inp("f_acc_n") - inp("f_brake_n")
    ax.step(t_plan, net_plan / 1e3, where="post", color="k", lw=0.8, ls="--", label="plan")
    for i, res in enumerate(results):
        tr = res.trajectory
        ax.step(tr.time_s, (tr["f_acc_n"] - tr["f_brake_n"]) / 1e3, where="post", lw=0.8, color=f"C{i}",
                label=res.controller)
    ax.set_ylabel("F_acc − F_brake [kN]")
    ax = axes[2]
    ax.plot(t_plan, col("soc_pct"), color="k", lw=1.0, ls="--", label="plan")
    for i, res in enumerate(results):
        ax.plot(res.trajectory.time_s, res.trajectory["soc_pct"], lw=0.9, color=f"C{i}", label=res.controller)
    ax.set_ylabel("SOC [%]")
    if thermal:
        ax = axes[3]
        ax.plot(t_plan, col("temp_c"), color="k", lw=1.0, ls="--", label="plan")
        for i, res in enumerate(results):
            ax.plot(res.trajectory.time_s, res.trajectory["temp_c"], lw=0.9, color=f"C{i}")
        ax.set_ylabel("battery T [°C]")
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


def _label(name: str, units: dict) -> str:
    unit = units.get(name, "")
    return f"{name} [{unit}]" if unit else name


def plot_states(traj: Trajectory, units: dict, path: str | Path, title: str = "") -> Path:
    """Any system's trajectory: one panel per state, one for the inputs (labels with units)."""
    n = len(traj.state_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 1.9 * (n + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = traj.time_s
    for i, name in enumerate(traj.state_names):
        axes[i].plot(t, traj.states[:, i], color=f"C{i}", lw=1.0)
        axes[i].set_ylabel(_label(name, units))
    for j, name in enumerate(traj.input_names):
        axes[-1].step(t, traj.inputs[:, j], where="post", lw=0.8, label=_label(name, units))
    axes[-1].set_ylabel("inputs")
    axes[-1].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


def plot_tracking(result, reference, system, path: str | Path, title: str = "") -> Path:
    """A tracking closed loop: each state against its reference (and bounds), then the inputs."""
    traj = result.trajectory
    units = system.units
    n = len(traj.state_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 2.0 * (n + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = traj.time_s
    refs = {system.states.resolve(c): c for c in reference.values if c not in system.input_names}
    for i, name in enumerate(traj.state_names):
        ax = axes[i]
        ax.plot(t, traj.states[:, i], color="C0", lw=1.1, label="closed loop")
        if name in refs:
            ax.plot(t, reference.at(refs[name], t), color="k", lw=0.9, ls="--", label="reference")
        lo, hi = system.state_bounds.get(name, (None, None))
        for b in (lo, hi):
            if b is not None and np.isfinite(b):
                ax.axhline(b, color="r", lw=0.7, ls=":")
        ax.set_ylabel(_label(name, units))
        ax.legend(loc="upper right", fontsize=7)
    for j, name in enumerate(traj.input_names):
        axes[-1].step(t, traj.inputs[:, j], where="post", lw=0.8, label=_label(name, units))
    fb = [r.t_s for r in result.records if r.fallback]
    if fb:
        axes[-1].plot(fb, np.zeros(len(fb)), "rx", ms=4, label="fallback step")
    axes[-1].set_ylabel("inputs")
    axes[-1].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title, grid=axes)


#: Labels and colours of the energy-audit parts (sindyc_ev.dynamics.energy.PART_KEYS).
_AUDIT_STYLE = {"aerodynamic": ("aerodynamic drag", "C0"), "rolling": ("rolling resistance", "C1"),
                "grade": ("grade", "C7"), "kinetic_change": ("change of kinetic energy", "C8"),
                "friction_brake": ("friction brake", "C5"), "regen_loss": ("braking loss (1 − η)", "C3"),
                "drivetrain_loss": ("drive-train losses", "C4"), "joule_loss": ("Joule loss R·I²", "C6"),
                "cooling": ("cooling", "C9")}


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
