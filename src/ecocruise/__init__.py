"""ecocruise: ecological cruise control with an automatically tuned linear MPC (AT-MPC).

Reproduces and extends Abtahi, Rabbani & Nazari, "An Automatic Tuning MPC with Application to Ecological
Cruise Control": the paper's vehicle model, the global fuel optimum by dynamic programming, inverse
optimization of the MPC weight gamma, the neural-network tuner, and the closed loop on a nonlinear plant.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ecocruise")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from .model import FORD_ESCAPE_2015, LinearModel, Powertrain, Road, VehicleParams, linearize, synthetic_road

__all__ = ["__version__", "Road", "synthetic_road", "VehicleParams", "Powertrain", "LinearModel",
           "FORD_ESCAPE_2015", "linearize"]
