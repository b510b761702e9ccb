"""Lumped battery temperature, thesis eqs. (7), (11), (12)."""

from __future__ import annotations

from sindyc_ev.ev.params import EVParams


def convection_w_per_k(v_mps, p: EVParams):
    """h·A_batt of eqs. (11)–(12), with v^0.89 smoothed to (v² + w²)^(0.89/2)."""
    th = p.thermal
    w = p.smoothing.convection_speed_mps
    return th.convection_coeff * (v_mps * v_mps + w * w) ** (0.5 * th.convection_exponent) * th.battery_surface_m2


def temp_rate_c_per_s(v_mps, temp_c, current, resistance_ohm, p_cool_w, p: EVParams):
    """dT/dt = (I²R + h·A·(T_amb − T) − E·P_cool) / (m_batt·c_th).

    All three heat flows are divided by the heat capacity; the ambient term
    drives T towards T_amb and forced cooling removes E watts of heat per
    watt of electrical power.
    """
    th = p.thermal
    joule_w = current * current * resistance_ohm
    ambient_w = convection_w_per_k(v_mps, p) * (th.ambient_temp_c - temp_c)
    cooling_w = th.cooling_efficiency * p_cool_w
    return (joule_w + ambient_w - cooling_w) / th.heat_capacity_jpk
