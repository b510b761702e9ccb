"""The plan and road windows of the EV's horizon problem.

At time index k the low-level problem looks H steps ahead: it tracks the high-level
plan's speed on stages k+1 … k+H, keeps the speed inside the *current road's* band
there, and aims (softly) at the plan's distance at stage k+H. Past the end of the
trip the windows repeat the last sample and the distance window applies at the stage
where the trip ends (``distance_stage``), not at the end of the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HorizonData", "horizon_data", "HorizonWindows", "margin"]


@dataclass(frozen=True)
class HorizonData:
    """Numbers of one horizon problem (stages 1 … H).

    Attributes
    ----------
    v_plan_mps, lower_mps, upper_mps : ndarray of shape (H,)
        Plan speed and road band on stages k+1 … k+H.
    s_target_m : float
        Plan distance at stage ``distance_stage``; at the trip's last stage, the
        cycle's distance (the middle of the task's final window).
    distance_stage : int
        Stage (1 … H) of the distance window: H, or the last stage of the trip.
    plan_states : ndarray of shape (H + 1, n_states)
        Plan states on stages k … k+H (initial guess on the first step).
    plan_inputs : ndarray of shape (H, n_inputs)
        Plan inputs on intervals k … k+H−1.
    """

    v_plan_mps: np.ndarray
    lower_mps: np.ndarray
    upper_mps: np.ndarray
    s_target_m: float
    distance_stage: int
    plan_states: np.ndarray
    plan_inputs: np.ndarray


def margin(values: tuple, horizon: int) -> np.ndarray:
    """Per-stage tightening margins (stages 1 … H); zeros when none are given."""
    return np.asarray(values, dtype=float) if len(values) else np.zeros(horizon)


def _columns(plan, columns):
    """(position, speed) columns of the plan: given, or the EV models' ``s_m`` and ``v_mps``."""
    if columns is not None:
        return columns
    names = list(plan.state_names)
    return names.index("s_m"), names.index("v_mps")


def horizon_data(
    plan, road, t_s: float, horizon: int, dt_s: float = 1.0, band_margin_mps: tuple = (), columns: tuple | None = None
) -> HorizonData:
    """Slice the plan and the road band for the horizon starting at ``t_s``.

    ``band_margin_mps`` (one value per stage, or empty) tightens the band on both sides;
    where the tightened band would close, it shrinks to its midpoint; a lower edge at
    v = 0 stays there. This is the
    reference implementation; controllers use :class:`HorizonWindows`, which gives the
    same numbers from arrays interpolated once.
    """
    t_stage = t_s + dt_s * np.arange(horizon + 1)
    states, inputs, lower, upper = _interpolate(plan, road, t_stage)
    return _finish(
        plan, road, t_s, t_stage, states, inputs, lower, upper, horizon, dt_s, band_margin_mps, _columns(plan, columns)
    )


def _interpolate(plan, road, t_stage):
    t_end = plan.time_s[-1]
    tc = np.minimum(t_stage, t_end)
    lower = np.interp(tc, road.time_s, road.lower_mps)
    upper = np.interp(tc, road.time_s, road.upper_mps)
    states = np.column_stack([np.interp(tc, plan.time_s, plan.states[:, j]) for j in range(plan.states.shape[1])])
    inputs = np.column_stack(
        [np.interp(tc, plan.time_s, plan.inputs[:, j], right=0.0) for j in range(plan.inputs.shape[1])]
    )
    inputs[t_stage >= t_end] = 0.0
    return states, inputs, lower, upper


def _tightened(lower, upper, band_margin_mps):
    """The band tightened on both sides by the per-stage margins (stage 0 by none), along the last axis (one
    horizon, or every horizon of the grid at once): where it would close, its midpoint."""
    if not len(band_margin_mps):
        return lower, upper
    m = np.concatenate([[0.0], np.asarray(band_margin_mps, dtype=float)])
    mid = 0.5 * (lower + upper)
    # a lower edge at the physical floor v = 0 (stops) is not tightened: the plant cannot
    # undershoot it (the model never reverses), and raising it would forbid stopping
    return np.where(lower > 0.0, np.minimum(lower + m, mid), lower), np.maximum(upper - m, mid)


def _distance_window(plan, road, t_s, horizon: int, dt_s: float, stage_time, stage_position, columns):
    """Stage (1 … H) and target position of the distance window of horizons starting at ``t_s`` (a time, or an
    array of them): H, or the trip's last stage; ``stage_time(stage)`` and ``stage_position(stage)`` read the
    grid's time and the plan's position at that stage."""
    t_end = float(plan.time_s[-1])
    stage = np.clip(np.floor((t_end - np.asarray(t_s, dtype=float)) / dt_s + 1e-9), 1, horizon).astype(np.int64)
    target = np.array(stage_position(stage), dtype=float)
    if hasattr(road, "cycle"):
        # the trip's last stage: aim at the middle of the task's window (the cycle's distance
        # from the plan's start), not at the plan's end, which an energy-optimal plan puts on
        # the window's near edge
        cyc = road.cycle.distance_m
        target[stage_time(stage) >= t_end - 1e-9] = float(plan.states[0, columns[0]] + cyc[-1] - cyc[0])
    return stage, target


def _finish(plan, road, t_s, t_stage, states, inputs, lower, upper, horizon, dt_s, band_margin_mps, columns):
    lower, upper = _tightened(lower, upper, band_margin_mps)
    i_s, i_v = columns
    stage, target = _distance_window(
        plan, road, t_s, horizon, dt_s, lambda k: t_stage[k], lambda k: states[k, i_s], columns
    )
    return HorizonData(states[1:, i_v].copy(), lower[1:], upper[1:], float(target), int(stage), states, inputs[:-1])


class HorizonWindows:
    """:func:`horizon_data` from arrays interpolated once onto the controller's time grid.

    Every step on the grid ``plan.time_s[0] + k·dt_s`` is prepared once, at construction, for all k
    together (one small object per step, kept): its windows are read-only views of those arrays (the
    band tightened for every k at once), its distance window's stage and target come from one numpy pass,
    and :meth:`at` hands out the step's :class:`HorizonData`, made then. Any other time falls back to
    :func:`horizon_data`.
    """

    def __init__(
        self, plan, road, horizon: int, dt_s: float = 1.0, band_margin_mps: tuple = (), columns: tuple | None = None
    ):
        self.plan, self.road, self.horizon, self.dt_s = plan, road, horizon, dt_s
        self.band_margin_mps = band_margin_mps
        self.columns = _columns(plan, columns)
        self.t0 = float(plan.time_s[0])
        n = int(np.ceil((plan.time_s[-1] - self.t0) / dt_s - 1e-9))
        self.t_grid = self.t0 + dt_s * np.arange(n + horizon + 1)
        self._arrays = _interpolate(plan, road, self.t_grid)
        for a in (self.t_grid, *self._arrays):
            a.setflags(write=False)
        self._t_list, self._n_grid = self.t_grid.tolist(), self.t_grid.size  # (at(): floats, not numpy scalars)
        self._prepare()

    def _prepare(self) -> None:
        """Each grid step's :class:`HorizonData` (what :func:`_finish` gives at ``t_grid[k]``), for all k at
        once: rows of sliding views (the tightened band computed for every row), stage and target in one pass."""
        from numpy.lib.stride_tricks import sliding_window_view as windows

        h, t, plan = self.horizon, self.t_grid, self.plan
        states, inputs, lower, upper = self._arrays
        i_s, i_v = self.columns
        n_starts = t.size - h
        v = windows(np.ascontiguousarray(states[:, i_v]), h + 1)
        lo, up = _tightened(windows(lower, h + 1), windows(upper, h + 1), self.band_margin_mps)  # (every row)
        lo.setflags(write=False)
        up.setflags(write=False)
        first = np.arange(n_starts)
        stage, target = _distance_window(
            plan,
            self.road,
            t[:n_starts],
            h,
            self.dt_s,
            lambda k: t[first + k],
            lambda k: states[first + k, i_s],
            self.columns,
        )
        self._at = [
            HorizonData(v[i, 1:], lo[i, 1:], up[i, 1:], s_i, k_i, states[i : i + h + 1], inputs[i : i + h])
            for i, (s_i, k_i) in enumerate(zip(target.tolist(), stage.tolist()))
        ]

    def at(self, t_s: float) -> HorizonData:
        """The horizon data at ``t_s`` (its arrays are read-only views)."""
        k = (t_s - self.t0) / self.dt_s
        i = int(round(k))
        h = self.horizon
        if abs(k - i) > 1e-9 or i < 0 or i + h >= self._n_grid:
            return horizon_data(self.plan, self.road, t_s, h, self.dt_s, self.band_margin_mps, self.columns)
        if t_s != self._t_list[i]:  # within rounding of the grid: sliced, its own stage and target
            states, inputs, lower, upper = self._arrays
            sl = slice(i, i + h + 1)
            return _finish(
                self.plan,
                self.road,
                t_s,
                self.t_grid[sl],
                states[sl],
                inputs[sl],
                lower[sl],
                upper[sl],
                h,
                self.dt_s,
                self.band_margin_mps,
                self.columns,
            )
        return self._at[i]
