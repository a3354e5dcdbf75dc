"""ecocruise: ecological cruise control with an automatically tuned linear MPC (AT-MPC).

Reproduces and extends Abtahi, Rabbani & Nazari, "An Automatic Tuning MPC with Application to Ecological
Cruise Control": the paper's vehicle model, the global fuel optimum by dynamic programming, inverse
optimization of the MPC weight gamma, the neural-network tuner, and the closed loop on a nonlinear plant.
"""

from ._version import __version__

# The public API: the objects a user reaches for first. Each lives in its layer's subpackage (the folder says
# the concept: model, plant, optimal, control, tuning, evaluation, interop, cli), which holds the rest.
from .control import (
    ATMPC,
    LMPC,
    PI,
    PTMPC,
    EcoATMPC,
    EcoLMPC,
    EcoPTMPC,
    EcoSettings,
    MPCConfig,
    SimResult,
    make_formulation,
    simulate,
)
from .model import (
    BUILTIN_VEHICLES,
    FORD_ESCAPE_2015,
    HONEST_COAST,
    IDEAL_COAST,
    CoastModel,
    LinearModel,
    Powertrain,
    Road,
    VehicleParams,
    builtin_road,
    builtin_vehicle,
    linearize,
    load_road,
    load_vehicle,
    synthetic_road,
)
from .optimal import DPBounds, DPSolution, dp_frontier, solve_dp
from .plant import Plant, PlantParams
from .tuning import DatasetSpec, GammaTuner, TunerConfig, default_tuner, pretuned_weight

#: Names from ecocruise.evaluation, imported on first use (it loads matplotlib for the report's figures).
_EVALUATION = ("reproduce", "ReproduceConfig", "PILine", "fit_pi_line", "saving_pct")


def __getattr__(name: str) -> object:
    if name in _EVALUATION:
        from . import evaluation

        return getattr(evaluation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "__version__",
    # model
    "Road", "synthetic_road", "load_road", "builtin_road", "VehicleParams", "Powertrain", "LinearModel",
    "linearize", "builtin_vehicle", "load_vehicle", "BUILTIN_VEHICLES", "FORD_ESCAPE_2015", "CoastModel",
    "HONEST_COAST", "IDEAL_COAST",
    # plant and optimal
    "Plant", "PlantParams", "solve_dp", "dp_frontier", "DPBounds", "DPSolution",
    # control
    "PI", "LMPC", "PTMPC", "ATMPC", "EcoLMPC", "EcoPTMPC", "EcoATMPC", "MPCConfig", "EcoSettings", "simulate",
    "SimResult", "make_formulation",
    # tuning
    "GammaTuner", "TunerConfig", "default_tuner", "pretuned_weight", "DatasetSpec",
    # evaluation
    *_EVALUATION,
]
