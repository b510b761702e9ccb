"""The EV's closed loop: a controller drives a vehicle plant along a road.

:func:`run_closed_loop` runs the toolkit's loop (:func:`sindyc_ev.closed_loop.simulate_closed_loop`)
on the road's time grid and measures what the EV study reports (:func:`closed_loop_metrics`:
battery energy, distance, band violations, the energy audit), with the loop's generic step
counts (:func:`sindyc_ev.closed_loop.step_metrics`).
"""

from __future__ import annotations

import numpy as np

from sindyc_ev.closed_loop import (
    ClosedLoopResult,
    StepLog,
    budget_metrics,
    simulate_closed_loop,
    step_metrics,
    time_grid,
)
from sindyc_ev.control.base import Controller, StepRecord
from sindyc_ev.ev.energy import audit_or_none
from sindyc_ev.ev.roles import VehicleSignals
from sindyc_ev.faults import FaultSchedule
from sindyc_ev.simulation import Trajectory

__all__ = ["run_closed_loop", "closed_loop_metrics"]


def run_closed_loop(
    controller: Controller,
    plant,
    plan,
    road,
    *,
    x0=None,
    duration_s: float | None = None,
    dt_s: float = 1.0,
    substeps: int = 10,
    noise_std: dict[str, float] | None = None,
    noise_seed: int = 0,
    violation_tol_mps: float = 0.05,
    progress: bool = True,
    faults: FaultSchedule | None = None,
    step_budget_s: float | None = None,
    keep_records: bool = True,
) -> ClosedLoopResult:
    """Run ``controller`` (already :meth:`~Controller.setup`) on a vehicle ``plant`` along ``road``.

    Parameters
    ----------
    controller : Controller
        Set up on ``plan`` and ``road``.
    plant : BaseSystem
        The true nonlinear vehicle model.
    plan : Trajectory-like
        The high-level plan (for ``x0`` and reporting).
    road : Road
        The road whose band the metrics check.
    x0 : array-like, optional
        Initial plant state (default: the plan's first state).
    duration_s : float, optional
        How long to run (default: the whole road).
    dt_s : float, default=1.0
        Controller step; the control is held for it.
    substeps : int, default=10
        RK4 sub-steps of the plant per controller step.
    noise_std : dict, optional
        Standard deviation of Gaussian measurement noise per state name, e.g.
        ``{"v_mps": 0.05, "soc_pct": 0.01}``; seeded by ``noise_seed``.
    violation_tol_mps : float, default=0.05
        A sample counts as a band violation when it lies further than this outside the band.
    progress : bool, default=True
        Show a tqdm progress bar.
    faults : FaultSchedule, optional
        Faults to inject (see :mod:`sindyc_ev.faults`); counted in ``metrics["faults"]``.
    step_budget_s : float, optional
        Wall-time budget of a controller step; a step that takes longer is a timeout:
        its result is discarded and the loop falls back.
    keep_records : bool, default=True
        Keep the controller's :class:`StepRecord` of every step (predicted trajectories, ``info``)
        in ``records``; with False, ``records`` holds only the logged scalars.
    """
    t = time_grid(road.time_s[0], road.time_s[-1], duration_s, dt_s)
    x = np.array(plan.states[0] if x0 is None else x0, dtype=float)
    trace = simulate_closed_loop(
        controller,
        plant,
        t,
        x,
        substeps=substeps,
        noise_std=noise_std,
        noise_seed=noise_seed,
        progress=progress,
        faults=faults,
        step_budget_s=step_budget_s,
        metadata={"road": road.name},
        keep_records=keep_records,
    )
    metrics = closed_loop_metrics(trace.trajectory, trace.log, plant, road, trace.wall_s, violation_tol_mps)
    metrics["energy_audit_wh"] = audit_or_none(plant, trace.trajectory, "the closed loop on the plant")
    metrics["faults"] = trace.fault_counts
    metrics["step_budget_s"] = step_budget_s
    metrics.update(budget_metrics(trace.trajectory))
    metrics["outside_training_envelope_steps"] = trace.outside_envelope_steps
    if summary := controller.solver_summary():
        metrics["solver"] = summary
    return ClosedLoopResult(controller.name, trace.trajectory, trace.records, metrics, trace.log)


def closed_loop_metrics(
    traj: Trajectory,
    records: StepLog | list[StepRecord],
    plant,
    road,
    total_wall_s: float,
    violation_tol_mps: float = 0.05,
) -> dict:
    """Metrics of a vehicle's closed-loop run, measured on the plant.

    ``battery_energy_wh`` (the plant's ``battery_energy_wh``), ``distance_m``,
    ``final_distance_error_m`` (against the cycle's distance at the last time),
    ``band_violations`` (samples further than ``violation_tol_mps`` outside the
    road band), ``max_band_violation_mps``, ``fallback_steps``, ``step_time_ms``
    (median / p95 / max over steps), ``solver_time_ms`` (median / p95 inside the solver's call),
    ``function_time_ms`` (median / p95 of the NMPC's time in the NLP's functions; None for the QP controllers),
    ``iterations`` (median / max), ``total_wall_s``.
    The step counts and times come from ``records``: a :class:`StepLog` or a list of records.
    """
    sig = VehicleSignals.of(plant)
    v = traj.states[:, sig.speed]
    s = traj.states[:, sig.position]
    fa, fb = traj.inputs[:, sig.traction], traj.inputs[:, sig.brake]
    viol = road.band_violation_mps(traj.time_s, v)
    cycle_dist = float(np.interp(traj.time_s[-1], road.cycle.time_s, road.cycle.distance_m))
    distance = float(s[-1] - s[0])
    both = (fa > 1.0) & (fb > 1.0)
    out = {
        "controller": traj.metadata.get("controller", ""),
        "road": road.name,
        "battery_energy_wh": plant.battery_energy_wh(traj.states),
        "final_soc_pct": float(traj.states[-1, sig.soc]),
        "distance_m": distance,
        "cycle_distance_m": cycle_dist,
        "final_distance_error_m": distance - cycle_dist,
        "band_violations": int(np.count_nonzero(viol > violation_tol_mps)),
        "max_band_violation_mps": float(viol.max()),
        "violation_tol_mps": violation_tol_mps,
        "simultaneous_acc_brake_steps": int(np.count_nonzero(both[:-1])),
    }
    common = step_metrics(records, total_wall_s)
    order = (
        "controller",
        "road",
        "steps",
        "battery_energy_wh",
        "final_soc_pct",
        "distance_m",
        "cycle_distance_m",
        "final_distance_error_m",
        "band_violations",
        "max_band_violation_mps",
        "violation_tol_mps",
        "simultaneous_acc_brake_steps",
        "fallback_steps",
        "failed_steps",
        "step_time_ms",
        "solver_time_ms",
        "function_time_ms",
        "iterations",
        "total_wall_s",
    )
    merged = {**out, **common}
    return {k: merged[k] for k in order}
