"""Automatic tuning: inverse optimization (KKT) of the MPC weight from the DP optimum, the datasets it
builds (with their executors), and the neural-network tuner that predicts the weight online.

May import the layers below: model, plant, optimal, control.
"""

from __future__ import annotations

from ._dataset import (
    QUICK_MAX_EPOCHS,
    DatasetBuildError,
    build_dataset,
    cache_dir,
    default_model_dir,
    default_tuner,
    fit_tuner,
    train_tuner,
    training_summary,
)
from ._dataset_assembly import BuildStats, GammaDataset, UnitSummary
from ._dataset_units import (
    CODE_VERSION,
    DEFAULT_SET_POINTS_MPS,
    QUICK_LENGTH_M,
    DatasetSpec,
    UnitResult,
    WorkUnit,
    code_fingerprint,
    compute_unit,
)
from ._executors import EXECUTORS, DaskUnavailableError, Progress, pool_context, resolve_executor, run_tasks
from ._formulation_tuning import FormulationTuning, tuning_of
from ._inverse import (
    InverseConfig,
    InverseResult,
    InverseStatus,
    KKTStructure,
    PretunedGamma,
    WindowFit,
    fit_window,
    inverse_gamma,
    kkt_structure,
    pretuned_gamma,
)
from ._inverse_eco import (
    EcoInverseConfig,
    EcoKKTStructure,
    EcoWindowFit,
    InverseLambdaResult,
    PretunedLambda,
    eco_dp_bounds,
    eco_kkt_structure,
    fit_eco_window,
    inverse_lambda,
    pretuned_lambda,
)
from ._pretune import pretuned_weight
from ._tuner import (
    DEFAULT_FEATURE_SPEC,
    FEATURE_DS_M,
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    N_PREVIEW,
    TARGETS,
    FeatureSpec,
    GammaTuner,
    SetPointExtrapolationWarning,
    TrainingReport,
    TunerConfig,
    TunerMetrics,
    feature_vector,
    road_features,
    target_of_formulation,
    tuner_metrics,
)

__all__ = [
    "FormulationTuning", "tuning_of",
    "BuildStats", "CODE_VERSION", "DEFAULT_FEATURE_SPEC", "DEFAULT_SET_POINTS_MPS", "DaskUnavailableError",
    "DatasetBuildError", "DatasetSpec", "EXECUTORS", "EcoInverseConfig", "EcoKKTStructure", "EcoWindowFit",
    "FEATURE_DS_M", "FeatureSpec", "GammaDataset", "GammaTuner", "InverseConfig", "InverseLambdaResult",
    "InverseResult", "InverseStatus", "KKTStructure", "MODEL_FORMAT", "MODEL_FORMAT_VERSION", "N_PREVIEW",
    "PretunedGamma", "PretunedLambda", "Progress", "QUICK_LENGTH_M", "QUICK_MAX_EPOCHS",
    "SetPointExtrapolationWarning", "TARGETS", "TrainingReport", "TunerConfig", "TunerMetrics", "UnitResult",
    "UnitSummary", "WindowFit", "WorkUnit", "build_dataset", "cache_dir", "code_fingerprint", "compute_unit",
    "default_model_dir", "default_tuner", "eco_dp_bounds", "eco_kkt_structure", "feature_vector", "fit_eco_window",
    "fit_tuner", "fit_window", "inverse_gamma", "inverse_lambda", "kkt_structure", "pool_context", "pretuned_gamma",
    "pretuned_lambda", "pretuned_weight", "resolve_executor", "road_features", "run_tasks", "target_of_formulation",
    "train_tuner", "training_summary", "tuner_metrics",
]
