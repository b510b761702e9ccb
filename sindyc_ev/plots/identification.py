"""Figures of the thesis's Fig. 21–23 kind and the Pareto front (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import LogFormatter

from sindyc_ev.identification.rollout import rollout, stepper, window_rollouts
from sindyc_ev.plots import _plot_inputs, axis_label, plt, save_figure
from sindyc_ev.simulation import Trajectory

__all__ = ["plot_rollout", "plot_pareto"]


def plot_rollout(
    predictor,
    traj: Trajectory,
    path: str | Path,
    *,
    title: str = "",
    window_s: float | None = 20.0,
    others: dict | None = None,
    free: np.ndarray | None = None,
) -> Path:
    """Inputs, true states and the predictor's rollouts over them (Fig. 21–23).

    Axes carry the signals' readable names and units (``speed v [m/s]``); inputs of different
    units share the input panel on two axes, with one legend.

    Parameters
    ----------
    predictor : Surrogate or baseline
    traj : Trajectory
    path : path of the PNG
    title : str
    window_s : float or None, default=20.0
        Also draw the rollouts re-initialised every ``window_s`` (dotted).
    others : dict name -> predictor, optional
        Further predictors drawn (free run) for comparison.
    free : ndarray of shape (n_samples, n_states), optional
        The predictor's free run from the first sample, when the caller has it already (not rolled
        out again).
    """
    names = predictor.learned_state_names
    units = getattr(predictor, "units", {})
    full = [traj.state_names.index(n) for n in predictor.state_names]
    x, u, t = traj.states[:, full], traj.inputs, traj.time_s
    li = [list(predictor.state_names).index(n) for n in names]
    step = stepper(predictor)
    free = rollout(step, x[0], u[:-1]) if free is None else np.asarray(free, dtype=float)[:, full]
    fig, axes = plt.subplots(len(names) + 1, 1, figsize=(9.5, 2.1 * (len(names) + 1)), sharex=True)
    _plot_inputs(axes[0], t, u, traj.input_names, units, fontsize=7)
    segs = None
    if window_s:
        w = int(round(window_s / predictor.dt_s))
        segs, _ = window_rollouts(step, x, u, w)
    for a, (i, name) in enumerate(zip(li, names)):
        ax = axes[a + 1]
        ax.plot(t, x[:, i], "k", lw=1.2, label="true model")
        ax.plot(t, free[:, i], "C1", lw=1.0, label="surrogate, free run")
        if segs is not None:  # every window as one line broken by NaN: one artist, not one per window
            k0 = np.arange(segs.shape[0])[:, None] * w + np.arange(w + 1)[None]
            gap = np.full((segs.shape[0], 1), np.nan)
            ax.plot(
                np.hstack([t[k0], gap]).ravel(),
                np.hstack([segs[:, :, i], gap]).ravel(),
                "C0:",
                lw=0.9,
                label=f"surrogate, {window_s:g}-s windows",
            )
        for k, (lab, other) in enumerate((others or {}).items()):
            ax.plot(t, rollout(stepper(other), x[0], u[:-1])[:, i], f"C{k + 2}--", lw=0.8, label=lab)
        ax.set_ylabel(axis_label(name, units))
        ax.legend(loc="best", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    return save_figure(fig, path, title=title)


class _PlainLogFormatter(LogFormatter):
    """Log-axis tick labels as plain numbers (0.6, 1, 2), on the ticks matplotlib would label."""

    def __call__(self, x, pos=None):
        return f"{x:g}" if super().__call__(x, pos) else ""


#: Offsets (points) and alignments tried, in order, for a threshold label of the Pareto plot.
_LABEL_SPOTS = (
    (5, 4, "left", "bottom"),
    (5, -4, "left", "top"),
    (-5, 4, "right", "bottom"),
    (-5, -4, "right", "top"),
    (0, 9, "center", "bottom"),
    (0, -9, "center", "top"),
    (8, 14, "left", "bottom"),
    (8, -14, "left", "top"),
    (-8, 14, "right", "bottom"),
    (-8, -14, "right", "top"),
)


def _place_labels(ax, points, texts, fontsize: float = 7.5) -> tuple[list, bool]:
    """Annotate each point with its text at the first spot of :data:`_LABEL_SPOTS` where it
    overlaps no other label and no marker and stays inside the axes (the first spot otherwise), the figure
    laid out first; returns the annotations and whether all of them are inside the axes."""
    fig = ax.figure
    get = getattr(fig.canvas, "get_renderer", None)  # Agg canvases; any other: the figure's own
    renderer = get() if get is not None else fig._get_renderer()
    fig.tight_layout()  # the axes' final place (the labels stay inside them): its transforms final
    frame = ax.get_window_extent(renderer)
    disp = ax.transData.transform(points)
    r = 6.0 * fig.dpi / 72.0  # half-size of a marker, pixels
    markers = [(px - r, py - r, px + r, py + r) for px, py in disp]
    placed: list[tuple[float, float, float, float]] = []
    out = []

    def clash(b):
        return any(b.x0 < x1 and x0 < b.x1 and b.y0 < y1 and y0 < b.y1 for x0, y0, x1, y1 in placed + markers)

    for (px, py), text in zip(points, texts):
        first = None
        for dx, dy, ha, va in _LABEL_SPOTS:
            ann = ax.annotate(
                text,
                (px, py),
                xytext=(dx, dy),
                textcoords="offset points",
                ha=ha,
                va=va,
                fontsize=fontsize,
                color="0.2",
            )
            box = ann.get_window_extent(renderer)
            inside = frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
            if inside and not clash(box):
                if first is not None:
                    first.remove()
                first = ann
                break
            if first is None:
                first, first_box = ann, box
            else:
                ann.remove()
        else:
            box = first_box
        placed.append((box.x0, box.y0, box.x1, box.y1))
        out.append(first)
    inside = all(frame.x0 <= x0 and x1 <= frame.x1 and frame.y0 <= y0 and y1 <= frame.y1 for x0, y0, x1, y1 in placed)
    return out, inside


def plot_pareto(
    sweep, path: str | Path, *, selected: float | None = None, title: str = "", window_s: float | None = None
) -> Path:
    """Complexity (non-zero terms) vs. validation window NRMSE over the threshold sweep; each point
    labelled with its threshold(s) — thresholds giving the same model share one label — placed
    where it hides no other label or point."""
    c = np.array([p.complexity for p in sweep], dtype=float)
    e = 100.0 * np.array([p.validation_window_nrmse for p in sweep], dtype=float)
    th = [p.threshold for p in sweep]
    fig, ax = plt.subplots(figsize=(6.6, 4.6))
    ok = np.isfinite(e) & (e > 0)
    order = np.argsort(c[ok], kind="stable")
    cs, es = c[ok][order], e[ok][order]
    ths = np.array(th, dtype=float)[ok][order]
    ax.semilogy(cs, es, "o-", color="C0", ms=5, label="threshold sweep (labels: threshold)")
    groups: list[tuple[float, float, list[float]]] = []
    for ci, ei, ti in zip(cs, es, ths):
        same = next((g for g in groups if g[0] == ci and abs(g[1] - ei) <= 1e-6 * max(abs(ei), 1e-300)), None)
        if same is None:
            groups.append((ci, ei, [ti]))
        else:
            same[2].append(ti)
    if selected is not None and selected in th:
        k = th.index(selected)
        if np.isfinite(e[k]) and e[k] > 0:
            ax.semilogy([c[k]], [e[k]], "r*", ms=14, label=f"selected (threshold {selected:g})", zorder=3)
    if groups:
        lo, hi = min(g[1] for g in groups), max(g[1] for g in groups)
        ax.set_ylim(lo / 1.6, hi * 1.9)
        span = max(g[0] for g in groups) - min(g[0] for g in groups)
        pad = max(0.6, 0.08 * span)
        ax.set_xlim(min(g[0] for g in groups) - pad, max(g[0] for g in groups) + pad)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("non-zero terms of the model [–]")
    horizon = f"{window_s:g}-s windows" if window_s else "windowed rollouts"
    ax.set_ylabel(f"validation NRMSE [%]\n({horizon}, mean over states)")
    ax.set_title(title or "Pareto front of the threshold sweep")
    ax.grid(alpha=0.3, which="both")
    ax.yaxis.set_major_formatter(_PlainLogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))
    ax.yaxis.set_minor_formatter(_PlainLogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))
    _, inside = _place_labels(
        ax, [(g[0], g[1]) for g in groups], [", ".join(f"{t:g}" for t in sorted(g[2], reverse=True)) for g in groups]
    )
    return save_figure(fig, path, layout=not inside)  # (laid out by _place_labels; again if a label sticks out)
