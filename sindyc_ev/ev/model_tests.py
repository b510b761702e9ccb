"""The thesis's model tests (§3.1.4, §3.2.3, §3.3.3) as reproducible scenarios.

150 N·m of wheel torque for 1000 s from rest at SOC = 90 %, then a 100 N·m
braking torque until the vehicle stops, simulated to t = 1200 s. The thermal
variants start at T = T_amb; the cooling variants switch on 1000 W of
electrical cooling power at t = 500 s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sindyc_ev.errors import UsageError
from sindyc_ev.ev.models import EVModel, make_model
from sindyc_ev.ev.params import EVParams
from sindyc_ev.simulation import Trajectory, simulate

__all__ = ["ThesisScenario", "SCENARIOS", "run_scenario"]


@dataclass(frozen=True)
class ThesisScenario:
    """One of the thesis's torque tests.

    Attributes
    ----------
    name : str
        CLI name, e.g. ``"thesis-3.1.4"``.
    model : str
        Model name (:data:`sindyc_ev.ev.models.MODEL_NAMES`).
    section : str
        Thesis section.
    cooling_power_w : float
        Electrical cooling power switched on at ``cooling_from_s``.
    reported_soc_pct : float or None
        SOC(1200 s) reported by the thesis (None where it reports none).
    """

    name: str
    model: str
    section: str
    cooling_power_w: float = 0.0
    cooling_from_s: float = 500.0
    reported_soc_pct: float | None = None
    drive_torque_nm: float = 150.0
    brake_torque_nm: float = 100.0
    brake_from_s: float = 1000.0
    duration_s: float = 1200.0

    def policy(self, model: EVModel):
        """Feedback ``u(t, x)``: drive torque, then brake torque (fading at rest), cooling."""
        radius = model.params.vehicle.wheel_radius_m
        drive_n = self.drive_torque_nm / radius
        brake_n = self.brake_torque_nm / radius

        def u(t_s: float, x: np.ndarray) -> np.ndarray:
            forces = [drive_n, 0.0] if t_s < self.brake_from_s else [0.0, brake_n]
            if model.has_temperature:
                forces.append(self.cooling_power_w if t_s >= self.cooling_from_s else 0.0)
            return np.array(forces)

        return u


SCENARIOS = {
    s.name: s
    for s in (
        ThesisScenario("thesis-3.1.4", "general", "3.1.4", reported_soc_pct=72.5755),
        ThesisScenario("thesis-3.2.3", "thermal", "3.2.3", reported_soc_pct=72.57),
        ThesisScenario("thesis-3.2.3-cooling", "thermal", "3.2.3", cooling_power_w=1000.0, reported_soc_pct=72.33),
        ThesisScenario("thesis-3.3.3", "thermal-rbatt", "3.3.3", cooling_power_w=1000.0),
    )
}


def run_scenario(
    name: str,
    *,
    power_reading: str = "eq5",
    method: str = "rk4",
    params: EVParams | None = None,
    dt_s: float = 1.0,
    substeps: int = 10,
) -> tuple[Trajectory, ThesisScenario]:
    """Simulate a thesis scenario and return its trajectory and definition."""
    if name not in SCENARIOS:
        raise UsageError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    scen = SCENARIOS[name]
    params = (params or EVParams()).replace(power_reading=power_reading)
    model = make_model(scen.model, params)
    t = np.arange(0.0, scen.duration_s + dt_s / 2, dt_s)
    traj = simulate(model, t, model.default_x0(90.0), policy=scen.policy(model), method=method, substeps=substeps)
    return traj, scen
