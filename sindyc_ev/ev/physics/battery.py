"""Battery equivalent circuit: exact current of eq. (3), R_batt(SOC, T), C_batt(T)."""

from __future__ import annotations

from sindyc_ev import smath as sm
from sindyc_ev.ev.params import EVParams


def current_a(power_w, resistance_ohm, p: EVParams):
    """Exact battery current for a terminal power demand, from eq. (3).

    Solves ``P = V_oc·I − R·I²`` for the smaller root, written in the
    rationalised form ``I = 2P / (V_oc + sqrt(V_oc² − 4RP))``, which has no
    cancellation at small P. Beyond the cell's limit P_max = V_oc²/(4R) the
    discriminant is floored at 0 (the current saturates at V_oc/(2R)); the
    simulator refuses to enter that region, see
    :func:`sindyc_ev.simulation.simulate`.
    """
    voc = p.battery.open_circuit_voltage_v
    disc = sm.fmax(voc * voc - 4.0 * resistance_ohm * power_w, 0.0)
    return 2.0 * power_w / (voc + sm.sqrt(disc))


def rbatt_ohm(soc_pct, temp_c, p: EVParams):
    """Internal resistance of Table 2 (SOC in %, T in °C), floored at ``min_resistance_ohm``."""
    r = p.rbatt
    mohm = (
        r.intercept_mohm
        + r.soc_mohm_per_pct * soc_pct
        + r.soc2_mohm_per_pct2 * soc_pct**2
        + r.temp_mohm_per_k * temp_c
        + r.temp2_mohm_per_k2 * temp_c**2
    )
    return sm.fmax(mohm / 1000.0, r.min_resistance_ohm)


def capacity_as(temp_c, p: EVParams):
    """Charge capacity of eq. (14): C_nom·(1 + k·(T − T_ref))."""
    b = p.battery
    return b.capacity_as * (1.0 + b.capacity_temp_coeff_per_k * (temp_c - b.capacity_ref_temp_c))


def soc_rate_pct_per_s(current, capacity):
    """dSOC/dt in % per second for a current in A and a capacity in A·s."""
    return -100.0 * current / capacity
