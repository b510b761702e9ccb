"""Energy audit: where the battery energy of a run on the EV plant goes, from the model's own equations.

The battery's chemical power is ``V_oc·I`` (what :meth:`EVModel.battery_energy_wh` integrates
through the SOC). With the terminal power ``P = V_oc·I − R·I²`` (eq. 3) and
``P = P_mech + P_drivetrain + P_cool``, and the mechanical power of eq. (4) split with the
equation of motion (eq. 1), ``m_e·dv/dt = F_acc − σ(v)·(F_brake + F_roll + F_grade) − F_drag``
(σ = tanh(v/v_s), the standstill factor)::

    V_oc·I = F_drag·v                      aerodynamic
           + σ·F_roll·v                    rolling (or the coast-down A + B·v terms)
           + σ·F_grade·v                   grade
           + m_e·v·dv/dt                   kinetic_change (integrates to ½·m_e·(v_end² − v_0²))
           + (1 − η)·σ·F_brake·v           regen_loss: braking work not returned (η: regen efficiency)
           + P_drivetrain                  drivetrain_loss (motor, inverter, auxiliaries; 0 if lossless)
           + P_cool                        cooling (thermal models)
           + R·I²                          joule_loss

(with the thesis's ``power_reading="simulink"`` the mechanical parts are scaled by m/m_e, as
eq. (4) is read there). The thesis's vehicle has one brake whose work goes back to the battery
with efficiency η, so ``friction_brake`` is 0: its whole braking loss is ``regen_loss``. A model
with a separate friction brake would report it there.

:func:`energy_audit` integrates every part along the run's zero-order-hold intervals with the
same fixed-step RK4 (the plant's sub-steps) as the state, as extra states of the ODE: RK4 is
linear in the rates, so the parts add up to the integrated ``V_oc·I`` to round-off, and to the
battery energy of the SOC (a capacity that depends on T, thermal-rbatt, is taken at each
interval's mean temperature there) within far less than 0.1 %; ``residual_pct`` says how much.

Written here because it is the model's own bookkeeping; no library has it.

Examples
--------
>>> import numpy as np
>>> from sindyc_ev.ev.models import make_model
>>> from sindyc_ev.ev.energy import energy_audit
>>> from sindyc_ev.simulation import simulate
>>> model = make_model("general")
>>> t = np.arange(0.0, 61.0)
>>> u = np.column_stack([np.where(t < 20, 2500.0, 300.0), np.where(t > 45, 1500.0, 0.0)])
>>> audit = energy_audit(model, simulate(model, t, model.default_x0(), u))
>>> abs(audit["residual_pct"]) < 0.1
True
"""

from __future__ import annotations

import math

import numpy as np

from sindyc_ev.errors import DataError
from sindyc_ev.ev.physics import battery
from sindyc_ev.ev.physics import longitudinal as vehicle

__all__ = ["AUDIT_KEYS", "PART_KEYS", "power_parts_w", "energy_audit", "audit_or_none", "audit_reading"]

#: The parts of the audit, in ``metrics.json`` order after ``battery`` (Wh).
PART_KEYS = (
    "aerodynamic",
    "rolling",
    "grade",
    "kinetic_change",
    "friction_brake",
    "regen_loss",
    "drivetrain_loss",
    "joule_loss",
    "cooling",
)
#: Every key of ``energy_audit_wh``.
AUDIT_KEYS = ("battery",) + PART_KEYS


def power_parts_w(model, x, u) -> dict:
    """Each part's power in W (see the module docstring) at states ``x`` (..., n_states) and inputs ``u``."""
    p = model.params
    sig = model.states
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    v = x[..., sig.index("v_mps")]
    soc = x[..., sig.index("soc_pct")]
    temp = x[..., sig.index("temp_c")] if model.has_temperature else p.thermal.ambient_temp_c
    f_acc, f_brake = u[..., model.inputs.index("f_acc_n")], u[..., model.inputs.index("f_brake_n")]
    p_cool = u[..., model.inputs.index("p_cool_w")] if model.has_temperature else 0.0 * v
    veh = p.vehicle
    s = vehicle.standstill_factor(v, p)
    moving, drag = vehicle.resistance_parts_n(v, p)
    grade_n = veh.mass_kg * veh.gravity_mps2 * math.sin(veh.road_angle_rad)
    scale = veh.mass_kg / veh.effective_mass_kg if p.power_reading == "simulink" else 1.0
    accel = vehicle.acceleration_mps2(v, f_acc, f_brake, p)
    drivetrain = 0.0 * v if p.powertrain.lossless else vehicle.drivetrain_loss_w(v, f_acc, f_brake, p)
    power = vehicle.battery_power_w(v, f_acc, f_brake, p) + p_cool
    resistance = model._resistance(soc, temp, p)
    current = battery.current_a(power, resistance, p)
    return {
        "aerodynamic": scale * drag * v,
        "rolling": scale * s * (moving - grade_n) * v,
        "grade": scale * s * grade_n * v + 0.0 * v,
        "kinetic_change": scale * veh.effective_mass_kg * v * accel,
        "friction_brake": 0.0 * v,
        "regen_loss": scale * (1.0 - veh.regen_efficiency) * s * f_brake * v,
        "drivetrain_loss": drivetrain + 0.0 * v,
        "joule_loss": resistance * current * current + 0.0 * v,
        "cooling": p_cool + 0.0 * v,
        "chemical": p.battery.open_circuit_voltage_v * current + 0.0 * v,
    }


def energy_audit(model, trajectory, *, substeps: int | None = None) -> dict:
    """The battery energy of ``trajectory`` (a run on ``model``, an EV plant) split into its parts, in Wh.

    Parameters
    ----------
    model : EVModel
        The plant the run was simulated on (its parameters, its equations).
    trajectory : Trajectory
        States and zero-order-hold inputs (input ``k`` acts on ``[t_k, t_{k+1})``).
    substeps : int, optional
        RK4 sub-steps per interval (default: ``trajectory.metadata["substeps"]``, else the model's).

    Returns
    -------
    dict
        ``battery`` (:meth:`battery_energy_wh` of the states) and every key of :data:`PART_KEYS`,
        plus ``sum_of_parts`` and ``residual_pct`` (100·(sum − battery)/|battery|; ``None`` when the
        battery energy is near zero).
    """
    if not all(n in model.state_names for n in ("v_mps", "soc_pct")) or not hasattr(model, "_resistance"):
        raise DataError(
            f"an energy audit needs an EV plant model (general, thermal, thermal-rbatt), got "
            f"{getattr(model, 'name', type(model).__name__)!r}"
        )
    t = np.asarray(trajectory.time_s, dtype=float)
    x = np.asarray(trajectory.states, dtype=float)
    u = np.asarray(trajectory.inputs, dtype=float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u[:-1]))):
        raise DataError("the trajectory has non-finite states or inputs: no energy audit of a failed run")
    n_sub = int(substeps or trajectory.metadata.get("substeps") or getattr(model, "substeps", 10))
    dt = np.diff(t)[:, None] / n_sub
    xs, us = x[:-1].copy(), u[:-1]
    acc = {k: np.zeros(len(xs)) for k in PART_KEYS + ("chemical",)}

    def rates(xx):
        parts = power_parts_w(model, xx, us)
        return model.rhs(xx, us), parts

    for _ in range(n_sub):  # RK4 on the state and, with the same stages, on every part's energy
        k1, p1 = rates(xs)
        k2, p2 = rates(xs + 0.5 * dt * k1)
        k3, p3 = rates(xs + 0.5 * dt * k2)
        k4, p4 = rates(xs + dt * k3)
        for key in acc:
            acc[key] += dt[:, 0] / 6.0 * (p1[key] + 2.0 * p2[key] + 2.0 * p3[key] + p4[key])
        xs = xs + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out = {"battery": float(model.battery_energy_wh(x))}
    for key in PART_KEYS:
        out[key] = float(acc[key].sum() / 3600.0)
    total = float(sum(out[k] for k in PART_KEYS))
    out["sum_of_parts"] = total
    out["residual_pct"] = (
        100.0 * (total - out["battery"]) / abs(out["battery"]) if abs(out["battery"]) >= 1e-3 else None
    )
    out["reintegration_max_state_error"] = float(np.max(np.abs(xs - x[1:]))) if len(xs) else 0.0
    return out


def audit_or_none(model, trajectory, source: str | None = None) -> dict | None:
    """:func:`energy_audit` with ``source`` recorded, or None when ``model`` is not an EV plant or the
    run has non-finite states (a failed run has no audit)."""
    if not hasattr(model, "_resistance") or not all(n in model.state_names for n in ("v_mps", "soc_pct")):
        return None
    x, u = np.asarray(trajectory.states, dtype=float), np.asarray(trajectory.inputs, dtype=float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u[:-1]))):
        return None
    out = energy_audit(model, trajectory)
    if source is not None:
        out["source"] = source
    return out


_NAMES = {
    "aerodynamic": "aerodynamic drag",
    "rolling": "rolling resistance",
    "grade": "grade",
    "kinetic_change": "kinetic energy left at the end",
    "friction_brake": "friction braking",
    "regen_loss": "braking losses",
    "drivetrain_loss": "drive-train losses",
    "joule_loss": "Joule heat",
    "cooling": "cooling",
}


def audit_reading(
    reference: dict, run: dict, reference_label: str = "driving the cycle exactly", run_label: str = "the plan"
) -> str:
    """One paragraph: how much less (or more) ``run`` uses than ``reference`` and which parts make it.

    Examples
    --------
    >>> ref = dict.fromkeys(AUDIT_KEYS, 0.0) | {"battery": 100.0, "rolling": 50.0, "regen_loss": 30.0,
    ...                                          "aerodynamic": 20.0}
    >>> run = dict(ref, battery=90.0, regen_loss=22.0, aerodynamic=18.0)
    >>> print(audit_reading(ref, run))
    the plan uses 10.0 Wh (10.0 %) less than driving the cycle exactly: braking losses −8.0 Wh, 80 % of the difference; aerodynamic drag −2.0 Wh, 20 % of the difference.
    """
    diff = {k: float(reference.get(k) or 0.0) - float(run.get(k) or 0.0) for k in PART_KEYS}
    total = float(reference["battery"]) - float(run["battery"])
    pct = f" ({100.0 * total / abs(reference['battery']):.1f} %)" if abs(reference["battery"]) >= 1.0 else ""
    order = sorted((k for k in diff if abs(diff[k]) >= 0.005 * max(abs(total), 1e-9)), key=lambda k: -abs(diff[k]))
    parts = []
    for k in order:
        share = f", {100.0 * diff[k] / total:.0f} % of the difference" if abs(total) > 1e-9 else ""
        parts.append(f"{_NAMES[k]} {'−' if diff[k] > 0 else '+'}{abs(diff[k]):.1f} Wh{share}")
    verb = "less" if total >= 0 else "more"
    return (
        f"{run_label} uses {abs(total):.1f} Wh{pct} {verb} than {reference_label}: "
        + ("; ".join(parts) if parts else "no part differs")
        + "."
    )
