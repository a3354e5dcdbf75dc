"""The built-in 40 t long-haul truck (``truck-40t``, VECTO's "Generic 40t Long Haul Truck") for the plant's tests.

The vehicle itself, and every modelling choice the VECTO files leave open (mass, rolling resistance, driveline
efficiency, torque lag, shift lines, coasting, fuel-cut speed and brakes), is documented in its vehicle file,
``src/ecocruise/data/vehicles/truck-40t.toml``. This module holds the figures the tests check it against, typed in
from the VECTO files (``shared/vehicles/vecto_40t_long_haul/``; see its PROVENANCE.md).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from scipy.optimize import nnls

from ecocruise.model import VehicleParams, builtin_vehicle
from ecocruise.plant import PlantParams

RPM = math.pi / 30.0
G = 9.81
STATIC_MASS_KG = 40_000.0
WHEEL_INERTIA_KGM2 = 14.9
N_WHEELS = 12
WHEEL_RADIUS_M = 0.4882675
GEAR_RATIOS = (14.93, 11.64, 9.02, 7.04, 5.64, 4.40, 3.39, 2.65, 2.05, 1.60, 1.28, 1.00)
FINAL_DRIVE = 2.59
ETA = 0.95
ENGINE_INERTIA_KGM2 = 5.1471
IDLE_RPM = 560.0
MAX_RPM = 2100.0
CRR = 0.0060
RHO = 1.188  # VECTO's air density
CDA_M2 = 6.2985
TRACTION_INTERRUPTION_S = 1.0
RATED_POWER_W = 350e3
FULL_LOAD = ((560, 1180), (600, 1282), (800, 1791), (1000, 2300), (1200, 2300), (1400, 2300), (1600, 2079),
             (1800, 1857), (2000, 1352), (2100, 1100))
DRAG = ((560, -149), (600, -148), (800, -149), (1000, -160), (1200, -179), (1400, -203), (1600, -235),
        (1800, -264), (2000, -301), (2100, -320))


def drag_coefficients() -> tuple[float, float, float]:
    """``(c0, c1, c2)`` >= 0 of ``T_mot(w) = -(c0 + c1 w + c2 w^2)`` fitted to the ``.vfld`` drag torque."""
    w = np.array([n for n, _ in DRAG]) * RPM
    t = -np.array([d for _, d in DRAG], dtype=float)
    coef, _ = nnls(np.column_stack([np.ones_like(w), w, w * w]), t)
    return float(coef[0]), float(coef[1]), float(coef[2])


@cache
def truck() -> VehicleParams:
    """The built-in 40 t truck (``ecocruise.model._vehicle_io.builtin_vehicle("truck-40t")``, from the VECTO files)."""
    return builtin_vehicle("truck-40t")


def truck_plant_params(**kwargs: float) -> PlantParams:
    """Plant parameters for the truck: its own fuel-cut speed (700 rpm) and brakes (150 kN) come with it."""
    return PlantParams(vehicle=truck(), **kwargs)

