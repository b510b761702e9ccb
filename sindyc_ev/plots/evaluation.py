"""The figure of ``sindyc-ev evaluate``: inputs, each measured output with its free run, latent states."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sindyc_ev.plots import _plot_inputs, axis_label, plt, save_figure

__all__ = ["plot_evaluation"]


def plot_evaluation(
    time_s,
    inputs,
    input_names,
    measured: dict,
    simulated: dict,
    latent: dict,
    units: dict,
    path: str | Path,
    *,
    n_init: int,
    title: str = "",
) -> Path:
    """Inputs (top), each measured output against its simulation, then each latent state's simulation.

    ``measured``, ``simulated``, ``latent``: ``{name: (n,) array}``; the initialisation window
    (the first ``n_init`` samples) is shaded.
    """
    t = np.asarray(time_s, dtype=float)
    rows = 1 + len(measured) + len(latent)
    fig, axes = plt.subplots(rows, 1, figsize=(9.5, 2.0 * rows), sharex=True, squeeze=False)
    axes = axes[:, 0]
    _plot_inputs(axes[0], t, np.asarray(inputs, dtype=float), input_names, units, fontsize=7)
    for ax, name in zip(axes[1:], measured):
        ax.plot(t, measured[name], "k", lw=1.1, label="measured")
        ax.plot(t, simulated[name], "C1", lw=1.0, label="simulated (free run)")
        ax.set_ylabel(axis_label(name, units))
        ax.legend(loc="best", fontsize=7)
    for ax, name in zip(axes[1 + len(measured) :], latent):
        ax.plot(t, latent[name], "C2", lw=1.0, label="latent state, simulated")
        ax.set_ylabel(axis_label(name, units))
        ax.legend(loc="best", fontsize=7)
    if n_init > 1:
        for ax in axes[1:]:
            ax.axvspan(t[0], t[n_init - 1], color="0.85", lw=0, zorder=0)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title)
