"""Figures of a plan of the EV models, in the layout of the thesis's Figs. 38–44 (matplotlib, headless).

Signals are taken by their names (the EV models' ``s_m, v_mps, soc_pct, f_acc_n, f_brake_n,
temp_c, p_cool_w``). Each figure shows what its name says:

``speed_band.png`` (Figs. 38/41): planned speed, the band and the cycle.
``forces.png`` (Figs. 39/42): the planned traction and braking forces.
``soc.png`` (Figs. 40/43): the planned state of charge.
``temperature.png`` (Fig. 44, thermal models): battery temperature and cooling power.
"""

from __future__ import annotations

from pathlib import Path

from sindyc_ev.plots import plt, save_figure

__all__ = ["plot_plan", "PLOT_FILES"]

PLOT_FILES = ("speed_band.png", "forces.png", "soc.png", "temperature.png")


def _col(plan, name):
    names = list(plan.state_names) + list(plan.input_names)
    if name in plan.state_names:
        return plan.states[:, list(plan.state_names).index(name)]
    if name in plan.input_names:
        return plan.inputs[:, list(plan.input_names).index(name)]
    raise KeyError(f"no column {name!r} in {names}")


def plot_plan(plan, out_dir: str | Path, title: str = "") -> list[Path]:
    """Write the plan's figures into ``out_dir``; returns their paths.

    Parameters
    ----------
    plan : PlanResult
    out_dir : path-like
    title : str, optional
    """
    out = Path(out_dir)
    t = plan.time_s
    v = _col(plan, "v_mps")
    label = title or f"{plan.cycle_name}: {plan.model_name} model, {plan.objective} objective"
    paths = []

    fig, ax = plt.subplots(figsize=(10, 4))
    ax.fill_between(t, plan.band_lower_mps, plan.band_upper_mps, color="0.85", label="band")
    ax.plot(t, plan.cycle_speed_mps, color="k", lw=0.7, ls="--", label="cycle")
    ax.plot(t, v, color="C0", lw=1.0, label="plan")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed v [m/s]")
    ax.set_title(f"{label}: optimised speed in the band")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(save_figure(fig, out / PLOT_FILES[0], grid=[ax]))

    fig, ax = plt.subplots(figsize=(10, 4))
    ax.step(t[:-1], _col(plan, "f_acc_n") / 1000.0, where="post", color="C1", lw=0.8, label="traction force F_acc")
    ax.step(t[:-1], _col(plan, "f_brake_n") / 1000.0, where="post", color="C3", lw=0.8, label="braking force F_brake")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [kN]")
    ax.set_title(f"{label}: traction and braking forces")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(save_figure(fig, out / PLOT_FILES[1], grid=[ax]))

    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(t, _col(plan, "soc_pct"), color="C2", lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("SOC [%]")
    ax.set_title(f"{label}: state of charge ({plan.battery_energy_wh:.0f} Wh from the battery)")
    paths.append(save_figure(fig, out / PLOT_FILES[2], grid=[ax]))

    if "temp_c" in plan.state_names:
        ic = plan.input_names.index("p_cool_w") if "p_cool_w" in plan.input_names else None
        fig, axes = plt.subplots(
            2 if ic is not None else 1, 1, figsize=(10, 5.5 if ic is not None else 4), sharex=True, squeeze=False
        )
        axes = axes[:, 0]
        axes[0].plot(t, _col(plan, "temp_c"), color="C4", lw=1.2)
        axes[0].set_ylabel("battery temperature T [°C]")
        if ic is not None:
            axes[1].step(t[:-1], plan.inputs[:, ic], where="post", color="C5", lw=0.8)
            top = max(float(plan.inputs[:, ic].max()), 10.0)
            axes[1].set_ylim(-0.05 * top, 1.05 * top)
            axes[1].set_ylabel("cooling power P_cool [W]")
        axes[-1].set_xlabel("time [s]")
        axes[0].set_title(f"{label}: battery temperature and cooling")
        paths.append(save_figure(fig, out / PLOT_FILES[3], grid=axes))
    return paths
