"""EPA certification data of electric vehicles (the 2022 test-car list, :mod:`.fleet`) and the vehicle
model held against it (:mod:`.calibration`: prediction, powertrain calibration, presets)."""

from __future__ import annotations

from sindyc_ev.ev.epa.calibration import validate_epa, vehicle_params
from sindyc_ev.ev.epa.fleet import (
    EPA_CSV,
    EPA_DATA_DIR,
    KG_PER_LB,
    M_PER_MILE,
    MPS_PER_MPH,
    N_PER_LBF,
    PROCEDURES,
    WH_PER_GALLON_EQUIVALENT,
    EPATest,
    epa_tests_of,
    epa_vehicles,
    find_vehicle,
    load_epa_tests,
)

__all__ = [
    "EPA_CSV",
    "EPA_DATA_DIR",
    "KG_PER_LB",
    "M_PER_MILE",
    "MPS_PER_MPH",
    "N_PER_LBF",
    "PROCEDURES",
    "WH_PER_GALLON_EQUIVALENT",
    "EPATest",
    "epa_tests_of",
    "epa_vehicles",
    "find_vehicle",
    "load_epa_tests",
    "validate_epa",
    "vehicle_params",
]
