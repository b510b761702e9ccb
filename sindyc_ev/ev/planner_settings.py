"""Settings of the optimal-control layers, as frozen, validated dataclasses.

Examples
--------
>>> from sindyc_ev.ev.planner_settings import PlannerSettings
>>> PlannerSettings().objective, PlannerSettings().discretisation
('energy', 'midpoint')
>>> PlannerSettings(complementarity="sometimes")
Traceback (most recent call last):
...
sindyc_ev.errors.ParameterError: complementarity must be one of ('none', 'relaxed', 'exact', 'penalty'), got 'sometimes'
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from sindyc_ev.errors import ParameterError

__all__ = ["PlannerSettings", "OBJECTIVES", "DISCRETISATIONS", "COMPLEMENTARITY_MODES", "STOP_MODES"]

OBJECTIVES = ("energy", "thesis")
DISCRETISATIONS = ("midpoint", "trapezoidal", "rk4", "euler")
COMPLEMENTARITY_MODES = ("none", "relaxed", "exact", "penalty")
#: What the speed band allows where the cycle stands still (see ``PlannerSettings.stops``).
STOP_MODES = ("creep", "hold")


def _check_choice(obj, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ParameterError(f"{name} must be one of {choices}, got {value!r}")


def _check_number(obj, name: str, *, low: float | None = None, strict: bool = False, high: float | None = None) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise ParameterError(f"{name} must be {'>' if strict else '>='} {low}, got {value!r}")
    if high is not None and value > high:
        raise ParameterError(f"{name} must be <= {high}, got {value!r}")


def _check_int(obj, name: str, low: int) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ParameterError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class PlannerSettings:
    """Settings of the full-trip planner (:class:`sindyc_ev.ev.planner.Planner`).

    Problem (thesis eq. 28)
    -----------------------
    speed_tolerance_mps : float, default=1.5
        Half-width ε_v of the speed band around the cycle (clipped at 0 and at
        ``max_speed_mps``).
    distance_tolerance_m : float, default=2.0
        Final distance window ±ε_s around the cycle's distance (trip distance,
        ``s_N − s_0``).
    max_speed_mps : float, default=50.0
        Speed limit (upper bound of every speed).
    min_soc_pct, max_soc_pct : float, default=30.0, 100.0
        State-of-charge bounds, in percent.
    min_temp_c, max_temp_c : float, default=10.0, 40.0
        Battery temperature bounds (models with a temperature state).
    max_force_n : float, default=15000.0
        Upper bound of F_acc and F_brake (both ≥ 0).
    max_cooling_w : float, default=1000.0
        Upper bound of P_cool (≥ 0), models with a cooling input.
    stops : {"creep", "hold"}, default="creep"
        What the band allows where the cycle stands still. ``"creep"``: the thesis's eq. (28),
        the band ±ε_v clipped at 0 everywhere, so the vehicle may roll at up to ε_v through a
        stop to make up distance (a car at a red light does not). ``"hold"``: v = 0 wherever
        the cycle's speed is 0 (a zero-width band at the stop samples; the distance window is
        unchanged). Used by the planner, the DP reference and every low-level controller's road.

    Objective
    ---------
    objective : {"energy", "thesis"}, default="energy"
        ``"energy"``: battery energy drawn over the trip (maximise the final
        SOC), in Wh, plus ``force_regularisation_wh_per_kn2s · Σ Δt (F_acc² +
        F_brake²)`` (forces in kN) and ``cooling_regularisation_wh_per_kw2s ·
        Σ Δt P_cool²`` (kW). ``"thesis"``: eq. (26) with the listings'
        reading (Figs. 27 and 31): ``Σ_k [W2·F_acc·v + W3·F_acc² + W4·F_brake²
        + W5·P_cool²] − W1·N·SOC_N`` in the thesis's units (N, m/s, W, %).
    force_regularisation_wh_per_kn2s : float, default=1e-2
        Weight of the force regulariser of the ``energy`` objective. On
        FTP-75 it costs 0.06 % of battery energy against 1e-3 and cuts IPOPT's
        iterations from 84 to 25; smaller values make the optimum nearly
        bang-bang. See ``docs/planning.md`` for the measured sweep.
    cooling_regularisation_wh_per_kw2s : float, default=1e-3
        Weight of the cooling regulariser of the ``energy`` objective.
    thesis_soc_weight : float, default=1.0
        W1 (listings: the final SOC counted N times).
    thesis_power_weight, thesis_acc_weight, thesis_brake_weight, thesis_cooling_weight : float, default=0.01
        W2 (F_acc·v), W3 (F_acc²), W4 (F_brake²), W5 (P_cool²) of the listings.

    Transcription
    -------------
    discretisation : {"midpoint", "trapezoidal", "rk4", "euler"}, default="midpoint"
        Defect constraints between samples, inputs held over each interval
        (see :mod:`sindyc_ev.control.transcription`). ``"midpoint"``: implicit
        midpoint rule, A-stable, second order, exact discrete work balance (no
        free launch, no over-counted regeneration). ``"trapezoidal"``: creates
        energy when braking to a stop (kept for comparison);
        ``"rk4"``: multiple shooting with ``rk4_substeps`` explicit RK4 steps;
        ``"euler"``: the thesis's explicit Euler, kept only to measure how much
        energy it under-counts.
    rk4_substeps : int, default=5
        RK4 steps per interval (``discretisation="rk4"``); 5 keeps h·λ below
        RK4's stability limit 2.78 for the brake stiffness λ ≈ 13.5/s.

    Complementarity (never accelerate and brake at once)
    ----------------------------------------------------
    complementarity : {"none", "relaxed", "exact", "penalty"}, default="none"
        ``"none"``: no constraint; the optimum of both objectives never uses
        both forces (doing so wastes the share 1 − η of the overlap, see the
        docs), and every returned plan is *checked*
        (``complementarity_tol_n``). ``"relaxed"``: F_acc·F_brake ≤ ε.
        ``"exact"``: F_acc·F_brake = 0 (degenerate for interior-point
        methods; slow). ``"penalty"``: ρ·Σ F_acc·F_brake added to the objective.
    complementarity_relaxation_kn2 : float, default=1e-4
        ε of ``"relaxed"``, in kN².
    complementarity_penalty : float, default=10.0
        ρ of ``"penalty"``, in objective units per kN².
    complementarity_tol_n : float, default=1.0
        Largest ``min(F_acc, F_brake)`` accepted in a returned plan, in N.

    Solver (IPOPT through CasADi)
    -----------------------------
    tol : float, default=1e-8
        IPOPT ``tol``.
    max_iter : int, default=3000
        IPOPT ``max_iter``.
    max_wall_time_s : float, default=600.0
        IPOPT ``max_wall_time``.
    accept_acceptable : bool, default=False
        Treat IPOPT's ``Solved_To_Acceptable_Level`` as success.
    scale_variables : bool, default=True
        Solve in scaled variables (km, m/s, %, 10 °C, kN, kW): far fewer IPOPT
        iterations (``docs/planning.md``).
    mu_strategy : {"adaptive", "monotone"}, default="adaptive"
        IPOPT barrier update.
    """

    speed_tolerance_mps: float = 1.5
    distance_tolerance_m: float = 2.0
    max_speed_mps: float = 50.0
    min_soc_pct: float = 30.0
    max_soc_pct: float = 100.0
    min_temp_c: float = 10.0
    max_temp_c: float = 40.0
    max_force_n: float = 15000.0
    max_cooling_w: float = 1000.0
    stops: Literal["creep", "hold"] = "creep"

    objective: Literal["energy", "thesis"] = "energy"
    force_regularisation_wh_per_kn2s: float = 1e-2
    cooling_regularisation_wh_per_kw2s: float = 1e-3
    thesis_soc_weight: float = 1.0
    thesis_power_weight: float = 0.01
    thesis_acc_weight: float = 0.01
    thesis_brake_weight: float = 0.01
    thesis_cooling_weight: float = 0.01

    discretisation: Literal["midpoint", "trapezoidal", "rk4", "euler"] = "midpoint"
    rk4_substeps: int = 5

    complementarity: Literal["none", "relaxed", "exact", "penalty"] = "none"
    complementarity_relaxation_kn2: float = 1e-4
    complementarity_penalty: float = 10.0
    complementarity_tol_n: float = 1.0

    tol: float = 1e-8
    max_iter: int = 3000
    max_wall_time_s: float = 600.0
    accept_acceptable: bool = False
    scale_variables: bool = True
    mu_strategy: Literal["adaptive", "monotone"] = "adaptive"

    def __post_init__(self) -> None:
        _check_choice(self, "objective", OBJECTIVES)
        _check_choice(self, "discretisation", DISCRETISATIONS)
        _check_choice(self, "complementarity", COMPLEMENTARITY_MODES)
        _check_choice(self, "mu_strategy", ("adaptive", "monotone"))
        _check_choice(self, "stops", STOP_MODES)
        for name in (
            "speed_tolerance_mps",
            "distance_tolerance_m",
            "min_soc_pct",
            "force_regularisation_wh_per_kn2s",
            "cooling_regularisation_wh_per_kw2s",
            "thesis_soc_weight",
            "thesis_power_weight",
            "thesis_acc_weight",
            "thesis_brake_weight",
            "thesis_cooling_weight",
            "complementarity_relaxation_kn2",
            "complementarity_penalty",
            "complementarity_tol_n",
        ):
            _check_number(self, name, low=0.0)
        for name in ("max_speed_mps", "max_force_n", "max_cooling_w", "tol", "max_wall_time_s"):
            _check_number(self, name, low=0.0, strict=True)
        _check_number(self, "max_soc_pct", low=0.0, strict=True, high=100.0)
        _check_number(self, "min_temp_c")
        _check_number(self, "max_temp_c")
        if self.min_soc_pct >= self.max_soc_pct:
            raise ParameterError(f"min_soc_pct ({self.min_soc_pct}) must be < max_soc_pct ({self.max_soc_pct})")
        if self.min_temp_c >= self.max_temp_c:
            raise ParameterError(f"min_temp_c ({self.min_temp_c}) must be < max_temp_c ({self.max_temp_c})")
        _check_int(self, "rk4_substeps", 1)
        _check_int(self, "max_iter", 1)
        for name in ("accept_acceptable", "scale_variables"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name} must be a bool, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        """Plain dictionary (JSON-serialisable)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
