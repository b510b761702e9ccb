"""Longitudinal vehicle dynamics, thesis eq. (1), with a sound standstill."""

from __future__ import annotations

import math

from sindyc_ev import smath as sm
from sindyc_ev.ev.params import EVParams


def standstill_factor(v_mps, p: EVParams):
    """tanh(v / v_s): 0 at rest, → 1 when moving; scales rolling, grade and brake forces."""
    return sm.tanh(v_mps / p.smoothing.standstill_speed_mps)


def resistance_parts_n(v_mps, p: EVParams):
    """(moving, drag): the resisting force is ``tanh(v/v_s)·moving + drag``, in N.

    ``road_load="cr_cd"`` (eq. 1): moving = C_r·m·g·cos θ + m·g·sin θ, drag = ½ρAC_d·v·|v|.
    ``road_load="coastdown"``: moving = A + B·v + m·g·sin θ, drag = C·v·|v| (EPA's road-load
    polynomial; its A and B terms vanish at rest like rolling resistance).
    """
    veh = p.vehicle
    grade_n = veh.mass_kg * veh.gravity_mps2 * math.sin(veh.road_angle_rad)
    if veh.road_load == "coastdown":
        moving = veh.coastdown_a_n + veh.coastdown_b_n_per_mps * v_mps + grade_n
        return moving, veh.coastdown_c_n_per_mps2 * v_mps * sm.fabs(v_mps)
    drag_n = 0.5 * veh.air_density_kgpm3 * veh.frontal_area_m2 * veh.drag_coeff * v_mps * sm.fabs(v_mps)
    roll_n = veh.rolling_coeff * veh.mass_kg * veh.gravity_mps2 * math.cos(veh.road_angle_rad)
    return roll_n + grade_n, drag_n


def road_load_n(v_mps, p: EVParams):
    """The force that holds speed ``v_mps`` (rolling or coast-down terms, grade, drag), in N."""
    moving, drag = resistance_parts_n(v_mps, p)
    return standstill_factor(v_mps, p) * moving + drag


def acceleration_mps2(v_mps, f_acc_n, f_brake_n, p: EVParams):
    """dv/dt of eq. (1).

    Rolling resistance, grade force and the brake act only while the vehicle
    moves (they are multiplied by :func:`standstill_factor`), so braking at
    rest cannot push the vehicle backwards; drag is ``½ρAC_d·v·|v|`` (or the
    coast-down form, :func:`resistance_parts_n`).
    """
    sig = standstill_factor(v_mps, p)
    moving_n, drag_n = resistance_parts_n(v_mps, p)
    return (f_acc_n - sig * (f_brake_n + moving_n) - drag_n) / p.vehicle.effective_mass_kg


def mechanical_power_w(v_mps, f_acc_n, f_brake_n, p: EVParams):
    """Battery-side mechanical power P_acc − P_reg of eq. (4), in W.

    With ``p.power_reading == "simulink"`` the thesis's Simulink scaling by
    m / m_e is applied (see :class:`sindyc_ev.ev.params.EVParams`).
    """
    sig = standstill_factor(v_mps, p)
    power = (f_acc_n - p.vehicle.regen_efficiency * sig * f_brake_n) * v_mps
    if p.power_reading == "simulink":
        power = power * (p.vehicle.mass_kg / p.vehicle.effective_mass_kg)
    return power


def motor_force_n(v_mps, f_acc_n, f_brake_n, p: EVParams):
    """Wheel force the motor carries, F_m = F_acc − η·tanh(v/v_s)·F_brake (negative: regenerating)."""
    return f_acc_n - p.vehicle.regen_efficiency * standstill_factor(v_mps, p) * f_brake_n


def drivetrain_loss_w(v_mps, f_acc_n, f_brake_n, p: EVParams):
    """Motor + inverter losses and the auxiliary load, in W (see :class:`~sindyc_ev.ev.params.PowertrainParams`).

    ``copper_loss_s·F_m²/m + speed_loss_w_per_kg_mps·m·v + auxiliary_power_w``; exactly 0 for
    the thesis's (lossless) powertrain.
    """
    pt, m = p.powertrain, p.vehicle.mass_kg
    loss = 0.0 * v_mps
    if pt.copper_loss_s:
        f_m = motor_force_n(v_mps, f_acc_n, f_brake_n, p)
        loss = loss + (pt.copper_loss_s / m) * f_m * f_m
    if pt.speed_loss_w_per_kg_mps:
        loss = loss + pt.speed_loss_w_per_kg_mps * m * v_mps
    if pt.auxiliary_power_w:
        loss = loss + pt.auxiliary_power_w
    return loss


def battery_power_w(v_mps, f_acc_n, f_brake_n, p: EVParams):
    """Electrical power the drive draws from the battery (without cooling), in W.

    :func:`mechanical_power_w` plus, with a powertrain loss model, :func:`drivetrain_loss_w`
    (the thesis's powertrain adds nothing, so its expression is unchanged).
    """
    power = mechanical_power_w(v_mps, f_acc_n, f_brake_n, p)
    if not p.powertrain.lossless:
        power = power + drivetrain_loss_w(v_mps, f_acc_n, f_brake_n, p)
    return power
