"""Other tools: the FASTSim cross-checks and the vehicle checks against independent references, the
Gymnasium environment (the ``gymnasium`` extra) and the ONNX export of a tuner (the ``onnx`` extra).

May import every layer below the command line.
"""

from __future__ import annotations

from ._crosscheck import (
    FASTSIM_GRAVITY_MPS2,
    AscentCheck,
    AscentMismatchError,
    CrossCheck,
    CrossCheckRow,
    FastsimRun,
    SpeedTrace,
    as_trace,
    crosscheck,
    fastsim_crosschecks,
    fastsim_fuel,
)
from ._crosscheck_fastsim import (
    FASTSIM_LHV_J_PER_KG,
    LINE_HAUL_FILE_NAME,
    VEHICLE_FILE_NAME,
    VEHICLE_PATH_ENV,
    FastsimVehicle,
    RoadLoadFit,
    TraceMissError,
    default_vehicle_path,
    fastsim_marginal_fuel_kg_per_j,
    fastsim_version,
    fit_road_load,
    import_fastsim,
    line_haul_vehicle,
    matched_vehicle,
    shipped_vehicle,
)
from ._export import DEFAULT_OPSET, INPUT_NAME, MIN_OPSET, export_onnx, feature_layout
from ._vehicle_checks import (
    ESCAPE_HWFET_RAW_MPG,
    REFERENCE_SETS,
    ReferenceCheck,
    ReferenceSet,
    default_cycle_path,
    reference_set_for,
    run_reference_checks,
)

# Needs an optional extra: imported on first use, so that the layer loads without it.
_LAZY = {
    "DEFAULT_SYNTHETIC_SPEC": "gym",
    "ENV_ID": "gym",
    "EcoCruiseEnv": "gym",
    "KE_CORRECTION_MODES": "gym",
    "OBSERVATION_NAMES": "gym",
    "PolicyRun": "gym",
    "RewardConfig": "gym",
    "run_policy": "gym",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "AscentCheck", "AscentMismatchError", "CrossCheck", "CrossCheckRow", "DEFAULT_OPSET", "DEFAULT_SYNTHETIC_SPEC",
    "ENV_ID", "ESCAPE_HWFET_RAW_MPG", "EcoCruiseEnv", "FASTSIM_GRAVITY_MPS2", "FASTSIM_LHV_J_PER_KG", "FastsimRun",
    "FastsimVehicle", "INPUT_NAME", "KE_CORRECTION_MODES", "LINE_HAUL_FILE_NAME", "MIN_OPSET", "OBSERVATION_NAMES",
    "PolicyRun", "REFERENCE_SETS", "ReferenceCheck", "ReferenceSet", "RewardConfig", "RoadLoadFit", "SpeedTrace",
    "TraceMissError", "VEHICLE_FILE_NAME", "VEHICLE_PATH_ENV", "as_trace", "crosscheck", "default_cycle_path",
    "default_vehicle_path", "export_onnx", "fastsim_fuel", "fastsim_marginal_fuel_kg_per_j", "fastsim_crosschecks",
    "fastsim_version",
    "feature_layout", "fit_road_load", "import_fastsim", "line_haul_vehicle", "matched_vehicle", "reference_set_for",
    "run_policy", "run_reference_checks", "shipped_vehicle",
]
