"""Figures of the EPA validation: parity plot and error histogram (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sindyc_ev.plots import plt, save_figure

__all__ = ["plot_parity", "plot_error_histogram"]

_STYLE = {
    ("calibration", "udds"): ("C0", "o"),
    ("calibration", "highway"): ("C0", "s"),
    ("heldout", "udds"): ("C3", "o"),
    ("heldout", "highway"): ("C3", "s"),
}


def plot_parity(rows, path: str | Path, *, thesis: bool = True) -> Path:
    """Predicted against measured wall energy per km, one marker per test (calibration / held-out,
    UDDS / Highway), the ±5 % and ±10 % bands, and the thesis's powertrain in grey."""
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    meas = np.array([r["measured_wh_per_km"] for r in rows])
    preds = [r["predicted_wh_per_km"] for r in rows] + (
        [r["thesis_predicted_wh_per_km"] for r in rows] if thesis else []
    )
    lo, hi = 0.9 * min(meas.min(), min(preds)), 1.05 * max(meas.max(), max(preds))
    line = np.array([lo, hi])
    ax.plot(line, line, color="k", lw=0.8)
    for f, ls in ((0.05, "--"), (0.10, ":")):
        ax.plot(line, line * (1 + f), color="0.5", lw=0.7, ls=ls, label=f"±{100 * f:.0f} %")
        ax.plot(line, line * (1 - f), color="0.5", lw=0.7, ls=ls)
    if thesis:
        ax.scatter(
            meas,
            [r["thesis_predicted_wh_per_km"] for r in rows],
            s=10,
            color="0.7",
            marker=".",
            label="thesis powertrain (η = 0.75, lossless)",
        )
    for (split, proc), (color, marker) in _STYLE.items():
        sel = [r for r in rows if r["split"] == split and r["procedure"] == proc]
        if sel:
            ax.scatter(
                [r["measured_wh_per_km"] for r in sel],
                [r["predicted_wh_per_km"] for r in sel],
                s=18,
                color=color,
                marker=marker,
                alpha=0.8 if split == "heldout" else 0.5,
                facecolors="none" if split == "calibration" else color,
                label=f"{'held-out' if split == 'heldout' else 'calibration'} {proc.upper() if proc == 'udds' else 'Highway'}",
            )
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal")
    ax.set_xlabel("measured (EPA, wall energy) [Wh/km]")
    ax.set_ylabel("predicted [Wh/km]")
    ax.set_title("EPA dynamometer tests: model against measurement")
    ax.legend(loc="upper left", fontsize=7)
    return save_figure(fig, path)


def plot_error_histogram(rows, path: str | Path) -> Path:
    """Histogram of the relative error per procedure, calibration and held-out makes."""
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), sharey=True)
    bins = np.arange(-30, 31, 2.5)
    for ax, proc in zip(axes, ("udds", "highway")):
        for split, color in (("calibration", "C0"), ("heldout", "C3")):
            e = [
                np.clip(r["error_pct"], bins[0], bins[-1])
                for r in rows
                if r["procedure"] == proc and r["split"] == split
            ]
            if e:
                ax.hist(
                    e,
                    bins=bins,
                    color=color,
                    alpha=0.55,
                    label=f"{'held-out' if split == 'heldout' else 'calibration'} (n = {len(e)})",
                )
        ax.axvspan(-5, 5, color="0.9", zorder=0)
        ax.set_title("UDDS" if proc == "udds" else "Highway")
        ax.set_xlabel("prediction error [%] (clipped at ±30)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("tests")
    return save_figure(fig, path)
