import dataclasses

import pytest

from sindyc_ev.ev.params import BatteryParams, EVParams, RbattRegression, SmoothingParams, ThermalParams, VehicleParams


def test_thesis_defaults():
    v, b, t, r = VehicleParams(), BatteryParams(), ThermalParams(), RbattRegression()
    assert (v.mass_kg, v.rolling_coeff, v.frontal_area_m2, v.drag_coeff) == (2063, 0.011, 2.22, 0.23)
    assert v.effective_mass_kg == pytest.approx(2228.04, abs=1e-9)
    assert (v.air_density_kgpm3, v.gravity_mps2, v.wheel_radius_m, v.regen_efficiency) == (1.293, 9.81, 0.13, 0.75)
    assert (b.open_circuit_voltage_v, b.resistance_ohm, b.capacity_as) == (400, 0.044, 738000)
    assert b.capacity_as == 205 * 3600
    assert (t.battery_mass_kg, t.specific_heat_jpkgk, t.ambient_temp_c, t.cooling_efficiency) == (497, 1000, 25, 0.75)
    assert (t.battery_surface_m2, t.convection_coeff, t.convection_exponent) == (2, 2.38, 0.89)
    # Table 2 coefficients, not the rounded eq. (13)
    assert (r.intercept_mohm, r.soc_mohm_per_pct, r.soc2_mohm_per_pct2) == (41.97782, -0.16152, 0.00221)
    assert (r.temp_mohm_per_k, r.temp2_mohm_per_k2) == (-0.57257, 0.003275)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        VehicleParams().mass_kg = 1.0


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (VehicleParams, "mass_kg", -1.0),
        (VehicleParams, "mass_kg", float("nan")),
        (VehicleParams, "regen_efficiency", 0.0),
        (VehicleParams, "regen_efficiency", 1.2),
        (VehicleParams, "inertia_factor", 0.9),
        (VehicleParams, "rolling_coeff", -0.01),
        (VehicleParams, "road_angle_rad", 1.0),
        (BatteryParams, "resistance_ohm", 0.0),
        (BatteryParams, "capacity_as", -5.0),
        (ThermalParams, "cooling_efficiency", 1.5),
        (ThermalParams, "battery_mass_kg", 0.0),
        (SmoothingParams, "standstill_speed_mps", 0.0),
    ],
)
def test_validation_names_the_field(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_power_reading_validated():
    with pytest.raises(ValueError, match="power_reading"):
        EVParams(power_reading="julia")


def test_dict_roundtrip_and_unknown_keys():
    p = EVParams(vehicle=VehicleParams(mass_kg=1800.0), power_reading="simulink")
    assert EVParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="unknown vehicle parameter"):
        EVParams.from_dict({"vehicle": {"mass": 1.0}})
    with pytest.raises(ValueError, match="unknown parameter group"):
        EVParams.from_dict({"engine": {}})
