"""The vehicle and its world, knowing nothing of control: units, roads and road files, vehicles and vehicle
files (TOML, EPA ALPHA, VECTO), fuel maps, the driveline and its gears, the coast physics every layer shares,
and lead vehicles (their speed over time and where they start).

Imports nothing from the other layers.
"""

from __future__ import annotations

from ._alpha_io import TIER2_GASOLINE_LHV_MJ_PER_KG, AlphaEngine, TorqueCurve, envelope_map, read_alpha_engine, scaled
from ._coasting import COAST_MODELS, HONEST_COAST, IDEAL_COAST, CoastModel, DriveMode, coast_model_named
from ._curves import VehicleFileError, motoring_quadratic
from ._driveline import ShiftSchedule, TorqueConverter, engine_speed_shift_schedule
from ._fuel_map import FUEL_MAP_QUANTITIES, FuelMap, PolynomialFuelMap, TabulatedFuelMap
from ._gears import (
    DEFAULT_MAX_ENGINE_SPEED_FRACTION,
    engine_fuel_rate_in_gear_kg_h,
    gear_for_force,
    gear_request_limits_6th_nm,
    max_sustained_speed_mps,
    max_tractive_torque_6th_nm,
    scheduled_fuel_rate_kg_h,
)
from ._lead import (
    CUT_IN_TIME_GAP_S,
    HARD_BRAKING_DECEL_MPS2,
    HARD_BRAKING_FRACTION,
    MIN_LEAD_SPEED_MPS,
    LeadFileError,
    LeadScenario,
    LeadTrajectory,
    constant_lead,
    cut_in_lead,
    cycle_lead,
    hard_braking_lead,
    load_lead_csv,
    packaged_cycle_path,
    read_speed_cycle,
)
from ._road import (
    DEFAULT_LATERAL_ACCEL_MPS2,
    MIN_SPEED_LIMIT_MPS,
    SYNTHETIC_SPECS,
    Preview,
    Road,
    RoadStats,
    SyntheticRoadSpec,
    curve_speed_mps,
    synthetic_grade,
    synthetic_road,
)
from ._road_geometry import (
    DEFAULT_CURVATURE_WINDOW_M,
    STRAIGHT_CURVATURE_PER_M,
    curvature_from_positions,
    resample_speed_limit,
)
from ._roads_io import (
    BUILTIN_ROADS,
    DEFAULT_SMOOTH_WINDOW_M,
    GRADE_ERROR_LIMIT,
    GRADE_WARN_LIMIT,
    RoadDataError,
    RoadDataWarning,
    builtin_road,
    check_preview,
    grade_from_elevation,
    load_csv_road,
    load_drive_cycle_csv,
    load_gpx_road,
    load_road,
    resample_grade,
    smooth_elevation,
    write_csv_road,
)
from ._units import (
    G_MPS2,
    GASOLINE_DENSITY_KG_PER_L,
    MILE_M,
    S_PER_H,
    US_GALLON_L,
    fuel_kg_to_l,
    kmh_to_mps,
    l_per_100km,
    mpg_us,
    mph_to_mps,
    mps_to_kmh,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from ._vecto_io import (
    DIESEL_LHV_MJ_PER_KG,
    VECTO_SOURCE,
    FullLoadCurve,
    GriddedFuelMap,
    ScatteredFuelMap,
    VectoAxle,
    VectoTruck,
    grid_fuel_map,
    read_vecto_vehicle,
    read_vfld,
    read_vmap,
)
from ._vehicle import (
    FORD_ESCAPE_2015,
    LinearModel,
    Powertrain,
    VehicleParams,
    acceleration_mps2,
    cut_torque_6th_nm,
    dv_ds,
    engine_fuel_rate_kg_h,
    engine_speed_rad_s,
    equilibrium_torque_nm,
    fuel_map_speed,
    fuel_rate_kg_h,
    full_load_torque_nm,
    kinetic_energy_j,
    least_fuel_rate_kg_h,
    linearize,
    marginal_fuel_kg_per_j,
    motoring_torque_nm,
    neutral_available,
    neutral_fuel_rate_kg_h,
    peak_brake_efficiency,
    reengage_fuel_kg,
    stage_fuel_kg,
    step_speed,
    torque_for_step_nm,
    vehicle_speed_from_engine_mps,
    zero_load_fuel_rate_kg_h,
)
from ._vehicle_io import (
    BUILTIN_VEHICLES,
    FORMAT,
    FORMAT_VERSION,
    READABLE_VERSIONS,
    builtin_vehicle,
    load_vehicle,
    parse_vehicle,
    read_vehicle,
    vehicle_key,
    vehicle_to_toml,
    write_vehicle,
)
from ._vehicle_summary import (
    CoastFigures,
    CruiseEconomy,
    VehicleSummary,
    coast_figures,
    steady_cruise_economy,
    steady_cruise_fuel_rate_kg_h,
    summarize_vehicle,
)

__all__ = [
    "VehicleFileError", "motoring_quadratic",
    "CUT_IN_TIME_GAP_S", "HARD_BRAKING_DECEL_MPS2", "HARD_BRAKING_FRACTION", "MIN_LEAD_SPEED_MPS", "LeadFileError",
    "LeadScenario", "LeadTrajectory", "constant_lead", "cut_in_lead", "cycle_lead", "hard_braking_lead",
    "load_lead_csv", "packaged_cycle_path", "read_speed_cycle",
    "AlphaEngine", "BUILTIN_ROADS", "BUILTIN_VEHICLES", "COAST_MODELS", "CoastFigures", "CoastModel",
    "CruiseEconomy", "DEFAULT_MAX_ENGINE_SPEED_FRACTION", "DEFAULT_SMOOTH_WINDOW_M", "DIESEL_LHV_MJ_PER_KG",
    "DriveMode", "FORD_ESCAPE_2015", "FORMAT", "FORMAT_VERSION", "FUEL_MAP_QUANTITIES", "FuelMap", "FullLoadCurve",
    "GASOLINE_DENSITY_KG_PER_L", "GRADE_ERROR_LIMIT", "GRADE_WARN_LIMIT", "G_MPS2", "GriddedFuelMap", "HONEST_COAST",
    "IDEAL_COAST", "LinearModel", "MILE_M", "PolynomialFuelMap", "Powertrain", "Preview", "READABLE_VERSIONS",
    "Road", "MIN_SPEED_LIMIT_MPS", "DEFAULT_LATERAL_ACCEL_MPS2", "curve_speed_mps",
    "DEFAULT_CURVATURE_WINDOW_M", "STRAIGHT_CURVATURE_PER_M", "curvature_from_positions", "resample_speed_limit",
    "RoadDataError", "RoadDataWarning", "RoadStats", "SYNTHETIC_SPECS", "S_PER_H", "ScatteredFuelMap",
    "ShiftSchedule", "SyntheticRoadSpec", "TIER2_GASOLINE_LHV_MJ_PER_KG", "TabulatedFuelMap", "TorqueConverter",
    "TorqueCurve", "US_GALLON_L", "VECTO_SOURCE", "VectoAxle", "VectoTruck", "VehicleParams", "VehicleSummary",
    "acceleration_mps2", "builtin_road", "builtin_vehicle", "check_preview", "coast_figures", "coast_model_named",
    "cut_torque_6th_nm", "dv_ds", "engine_fuel_rate_in_gear_kg_h", "engine_fuel_rate_kg_h", "engine_speed_rad_s",
    "engine_speed_shift_schedule", "envelope_map", "equilibrium_torque_nm", "fuel_kg_to_l", "fuel_map_speed",
    "fuel_rate_kg_h", "full_load_torque_nm", "gear_for_force", "gear_request_limits_6th_nm", "grade_from_elevation",
    "grid_fuel_map", "kinetic_energy_j", "kmh_to_mps", "l_per_100km", "least_fuel_rate_kg_h", "linearize",
    "load_csv_road", "load_drive_cycle_csv", "load_gpx_road", "load_road", "load_vehicle", "marginal_fuel_kg_per_j",
    "max_sustained_speed_mps", "max_tractive_torque_6th_nm", "motoring_torque_nm", "mpg_us", "mph_to_mps",
    "mps_to_kmh", "neutral_available", "neutral_fuel_rate_kg_h", "parse_vehicle", "peak_brake_efficiency",
    "rad_s_to_rpm", "read_alpha_engine", "read_vecto_vehicle", "read_vehicle", "read_vfld", "read_vmap",
    "reengage_fuel_kg", "resample_grade", "rpm_to_rad_s", "scaled", "scheduled_fuel_rate_kg_h", "smooth_elevation",
    "stage_fuel_kg", "steady_cruise_economy", "steady_cruise_fuel_rate_kg_h", "step_speed", "summarize_vehicle",
    "synthetic_grade", "synthetic_road", "torque_for_step_nm", "vehicle_key", "vehicle_speed_from_engine_mps",
    "vehicle_to_toml", "write_csv_road", "write_vehicle", "zero_load_fuel_rate_kg_h",
]
