"""Baseline: the battery energy of driving the cycle exactly (inverse dynamics on the same model).

For each interval the constant (zero-order-hold) input that carries the
model from its current speed to the cycle's next speed is found by bisection
on a signed net force (traction if positive, friction brake if negative, no
cooling), integrating with the plant's own RK4 step
(:func:`sindyc_ev.simulation.casadi_rk4_step`, 10 sub-steps). All intervals
are solved at once (vectorised with ``casadi.Function.map``); the states are
then rolled out with the found inputs and the solve repeated from the rolled-out
states, so the result is the plant's own trajectory. Only ``casadi_rhs``,
``state_names``, ``input_names`` and ``battery_energy_wh`` of the model are
used, so a surrogate works too.

Where the cycle stops, the tanh(v/0.5) standstill factor makes v = 0
reachable only asymptotically; full braking then leaves a few mm/s, reported
as ``max_speed_error_mps``.

Examples
--------
>>> from sindyc_ev.ev.cycles import load_cycle
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.ev.baseline import drive_cycle_exactly
>>> base = drive_cycle_exactly(make_model("general"), load_cycle("udds").head(60))
>>> bool(base.max_speed_error_mps < 0.05 and base.battery_energy_wh > 0)
True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sindyc_ev.ev.roles import VehicleSignals
from sindyc_ev.parallel import map_threads
from sindyc_ev.simulation import Trajectory, casadi_rk4_step

__all__ = ["BaselineResult", "drive_cycle_exactly"]


@dataclass(frozen=True, eq=False)
class BaselineResult:
    """The cycle driven exactly.

    Attributes
    ----------
    model_name, cycle_name : str
    state_names, input_names : tuple of str
    time_s : ndarray of shape (N + 1,)
    states : ndarray of shape (N + 1, n_states)
    inputs : ndarray of shape (N, n_inputs)
    battery_energy_wh : float
        ``model.battery_energy_wh(states)``.
    distance_m : float
    max_speed_error_mps : float
        Largest |v − v_cycle| of the rolled-out trajectory.
    metadata : dict
    """

    model_name: str
    cycle_name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    time_s: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    battery_energy_wh: float
    distance_m: float
    max_speed_error_mps: float
    metadata: dict = field(default_factory=dict)

    def to_trajectory(self) -> Trajectory:
        """As a :class:`~sindyc_ev.simulation.Trajectory` (last input row repeated)."""
        return Trajectory(
            self.model_name,
            self.state_names,
            self.input_names,
            self.time_s,
            self.states,
            np.vstack([self.inputs, self.inputs[-1:]]),
            dict(self.metadata),
        )


def drive_cycle_exactly(
    model, cycle, x0=None, *, max_force_n: float = 15000.0, substeps: int = 10, sweeps: int = 3
) -> BaselineResult:
    """Inverse dynamics: the inputs and states that follow ``cycle``'s speed exactly.

    Parameters
    ----------
    model : object
        True model or surrogate (``casadi_rhs``, ``state_names``, ``input_names``,
        ``battery_energy_wh``).
    cycle : DriveCycle
    x0 : array-like of shape (n_states,), optional
        Default ``model.default_x0()``; its speed should be the cycle's first speed.
    max_force_n : float, default=15000.0
        Bound of both forces.
    substeps : int, default=10
        RK4 sub-steps per interval (the plant's default).
    sweeps : int, default=3
        Solve/roll-out repetitions.

    Returns
    -------
    BaselineResult
    """
    sig = VehicleSignals.of(model)
    if x0 is None:
        x0 = model.default_x0()
    x0 = np.asarray(x0, dtype=float)
    n, dt = len(cycle) - 1, cycle.dt_s
    nu = len(model.input_names)
    step = casadi_rk4_step(model.casadi_rhs, dt, substeps)
    step_map = step.map(n, *map_threads(None, n))  # (every interval alone: the serial map's numbers, on each core)
    v_target = np.asarray(cycle.speed_mps, dtype=float)
    rollout = step.mapaccum(n)

    # first guess of the states: cycle speed, x0's other states
    x = np.tile(x0, (n + 1, 1))
    x[:, sig.speed] = v_target
    u = np.zeros((n, nu))
    for _ in range(max(1, int(sweeps))):
        lo, hi = np.full(n, -max_force_n), np.full(n, max_force_n)
        xa = x[:-1].T
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            v_next = np.asarray(step_map(xa, _split(mid, nu, sig).T))[sig.speed]
            too_fast = v_next > v_target[1:]
            hi = np.where(too_fast, mid, hi)
            lo = np.where(too_fast, lo, mid)
        u = _split(0.5 * (lo + hi), nu, sig)
        xs = np.asarray(rollout(x0, u.T)).T
        x = np.vstack([x0, xs])
    return BaselineResult(
        model_name=str(getattr(model, "name", type(model).__name__)),
        cycle_name=str(cycle.name),
        state_names=tuple(model.state_names),
        input_names=tuple(model.input_names),
        time_s=np.asarray(cycle.time_s, dtype=float) - float(cycle.time_s[0]),
        states=x,
        inputs=u,
        battery_energy_wh=float(model.battery_energy_wh(x)),
        distance_m=float(x[-1, sig.position] - x[0, sig.position]),
        max_speed_error_mps=float(np.max(np.abs(x[:, sig.speed] - v_target))),
        metadata={"method": "inverse dynamics, rk4", "substeps": int(substeps), "sweeps": int(sweeps)},
    )


def _split(net_n: np.ndarray, n_inputs: int, sig: VehicleSignals) -> np.ndarray:
    u = np.zeros((net_n.size, n_inputs))
    u[:, sig.traction] = np.maximum(net_n, 0.0)
    u[:, sig.brake] = np.maximum(-net_n, 0.0)
    return u


def plan_metrics(
    plan, model, cycle, x0, settings, *, build_time_s: float | None = None, resimulate: bool = True
) -> dict:
    """The metrics every command reports for a plan: energy, the saving against driving the cycle
    exactly (:func:`drive_cycle_exactly` on the same model), distance, solver statistics and,
    with ``resimulate``, an open-loop replay of the plan's inputs on the plant.
    """
    from sindyc_ev.simulation import simulate

    baseline = drive_cycle_exactly(model, cycle, x0, max_force_n=settings.max_force_n)
    from sindyc_ev.health import percent_change

    e_plan, e_base = plan.battery_energy_wh, baseline.battery_energy_wh
    change, note = percent_change(e_plan, e_base)  # None against a near-zero or non-finite baseline
    metrics = dict(
        plan.metrics(),
        baseline_energy_wh=e_base,
        saving_pct=None if change is None else -change,
        cycle=cycle.name,
        cycle_distance_m=cycle.total_distance_m,
        cycle_duration_s=float(cycle.time_s[-1] - cycle.time_s[0]),
        build_time_s=build_time_s,
        baseline={
            "method": baseline.metadata["method"],
            "distance_m": baseline.distance_m,
            "max_speed_error_mps": baseline.max_speed_error_mps,
        },
        x0=np.asarray(x0, dtype=float),
        settings=settings.to_dict(),
    )
    if note is not None:
        metrics["saving_note"] = f"baseline {e_base:.4g} Wh: {note}"
    from sindyc_ev.ev.energy import audit_or_none

    audit = audit_or_none(model, baseline.to_trajectory(), "the cycle driven exactly, on the plant")
    if audit is not None:
        metrics["baseline_energy_audit_wh"] = audit
    if resimulate:
        replay = simulate(model, plan.time_s, x0, plan.inputs, check_power=False)
        sig = VehicleSignals.of(model)
        metrics["resimulated"] = {
            "method": "simulate(rk4, 10 substeps) of the plan's inputs, open loop",
            "battery_energy_wh": model.battery_energy_wh(replay.states),
            "distance_m": float(replay.states[-1, sig.position] - replay.states[0, sig.position]),
            "max_speed_difference_mps": float(abs(replay.states[:, sig.speed] - plan.states[:, sig.speed]).max()),
        }
        audit = audit_or_none(model, replay, "the plan's inputs replayed on the plant (resimulated)")
        if audit is not None:
            metrics["energy_audit_wh"] = audit
    return metrics
