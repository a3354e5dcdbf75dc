"""The controllers and the closed loop: the QP layer (DAQP first, with counted fallbacks), the paper's
and the eco formulation, the convex fuel hull, the PI and MPC controllers, :func:`simulate` on the plant, and
traffic: the spacing policy, the safety filter no controller can bypass, the baseline ACC and the built-in leads.

May import :mod:`ecocruise.model`, :mod:`ecocruise.plant` and :mod:`ecocruise.optimal`.
"""

from __future__ import annotations

from ._controllers import PI, Controller, ControlOutput, DPReplay, Observation, PIGains
from ._eco import EcoFormulation, EcoMPC, EcoSolution, eco_formulation
from ._eco_qp import CondensedEco, condense_eco, plan_torque_max_nm
from ._eco_settings import CoastRule, CoastState, EcoSettings, FeedbackState, FollowSettings, SpeedFeedback
from ._formulations import FORMULATION_NAMES, make_formulation
from ._fuel_hull import (
    CoastGeometry,
    FuelHull,
    SteadyCruise,
    best_efficiency_torque_at_nm,
    best_efficiency_torque_nm,
    coast_geometry,
    fuel_hull,
    nominal_lambda_kg_s,
    steady_cruise,
)
from ._guard import LimitMetrics, PlantGuard
from ._limits import (
    RoutePreview,
    SpeedCeiling,
    SpeedLimitPolicy,
    band_top_profile,
    plant_ceiling,
    set_speed_profile,
)
from ._mpc import (
    ControlLaw,
    LinearMPC,
    MPCConfig,
    MPCFormulation,
    MPCSolution,
    MPCStep,
    PaperFormulation,
    ValidatedQPSolver,
)
from ._mpc_controller import (
    ATMPC,
    LMPC,
    PTMPC,
    TUNED_LAMBDA_RATIO_RANGE,
    EcoATMPC,
    EcoLMPC,
    EcoPTMPC,
    FixedWeight,
    GammaPredictor,
    MPCController,
    PredictedWeight,
    WeightSchedule,
    WeightSource,
)
from ._qp import (
    CondensedLMPC,
    DAQPBackend,
    PredictionMatrices,
    QPBackend,
    QPResult,
    SoftQP,
    checked_objective,
    condense,
    prediction_matrices,
    validate_result,
)
from ._qp_fallback import BACKEND_NAMES, QuadprogBackend, ScipyBackend, SLSQPBackend, make_backend
from ._safety import (
    EGO_BRAKE_CAP_MPS2,
    T_GAP_RANGE_S,
    FollowingMetrics,
    LeadTracker,
    SafetyFilter,
    SpacingPolicy,
    ego_brake_limit_mps2,
    safe_distance_m,
    stopping_distance_m,
)
from ._simulate import DEFAULT_EVAL_MARGIN_M, SimMetrics, SimResult, ke_corrected_fuel_kg, simulate
from ._traffic import ACC, BUILTIN_LEADS, ACCGains, builtin_lead, pi_cruise_lead

__all__ = [
    "ACC", "ACCGains", "BUILTIN_LEADS", "EGO_BRAKE_CAP_MPS2", "FollowingMetrics", "LeadTracker", "SafetyFilter",
    "SpacingPolicy", "T_GAP_RANGE_S", "builtin_lead", "ego_brake_limit_mps2", "pi_cruise_lead", "safe_distance_m",
    "stopping_distance_m",
    "PredictedWeight",
    "WeightSchedule",
    "FixedWeight",
    "WeightSource",
    "MPCController",
    "ATMPC", "BACKEND_NAMES", "CoastGeometry", "CoastRule", "CoastState", "CondensedEco", "CondensedLMPC",
    "FollowSettings", "RoutePreview", "SpeedCeiling", "SpeedLimitPolicy", "band_top_profile", "plant_ceiling",
    "set_speed_profile", "LimitMetrics", "PlantGuard",
    "ControlLaw", "ControlOutput", "Controller", "DAQPBackend", "DEFAULT_EVAL_MARGIN_M", "DPReplay", "EcoATMPC",
    "EcoFormulation", "EcoLMPC", "EcoMPC", "EcoPTMPC", "EcoSettings", "EcoSolution", "FORMULATION_NAMES",
    "FeedbackState", "FuelHull", "GammaPredictor", "LMPC", "LinearMPC", "MPCConfig", "MPCFormulation", "MPCSolution",
    "MPCStep", "Observation", "PI", "PIGains", "PTMPC", "PaperFormulation", "PredictionMatrices", "QPBackend",
    "QPResult", "QuadprogBackend", "SLSQPBackend", "ScipyBackend", "SimMetrics", "SimResult", "SoftQP",
    "SpeedFeedback", "SteadyCruise", "TUNED_LAMBDA_RATIO_RANGE", "ValidatedQPSolver", "best_efficiency_torque_at_nm",
    "best_efficiency_torque_nm", "checked_objective", "coast_geometry", "condense", "condense_eco",
    "eco_formulation", "fuel_hull", "ke_corrected_fuel_kg", "make_backend", "make_formulation",
    "nominal_lambda_kg_s", "plan_torque_max_nm", "prediction_matrices", "simulate", "steady_cruise",
    "validate_result",
]
