"""Physical constants and unit conversions.

Everything inside ecocruise is SI (m, s, kg, N, Nm, rad/s). The functions here convert at the
edges only: km/h and mph for speeds, L/100 km and US mpg for fuel economy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

#: Standard gravity [m/s^2] (the paper's alpha1 = 9.81).
G_MPS2 = 9.81
#: Gasoline density used for volume figures [kg/L].
GASOLINE_DENSITY_KG_PER_L = 0.745
#: One US liquid gallon [L].
US_GALLON_L = 3.785411784
#: One statute mile [m].
MILE_M = 1609.344
#: Seconds per hour [s/h].
S_PER_H = 3600.0


def kmh_to_mps(speed_kmh: ArrayLike) -> np.ndarray | float:
    """Convert a speed from km/h to m/s."""
    return np.asarray(speed_kmh, dtype=float) / 3.6


def mps_to_kmh(speed_mps: ArrayLike) -> np.ndarray | float:
    """Convert a speed from m/s to km/h."""
    return np.asarray(speed_mps, dtype=float) * 3.6


def mph_to_mps(speed_mph: ArrayLike) -> np.ndarray | float:
    """Convert a speed from mph to m/s."""
    return np.asarray(speed_mph, dtype=float) * MILE_M / S_PER_H


def rpm_to_rad_s(speed_rpm: ArrayLike) -> np.ndarray | float:
    """Convert a rotational speed from rev/min to rad/s."""
    return np.asarray(speed_rpm, dtype=float) * (2.0 * np.pi / 60.0)


def rad_s_to_rpm(speed_rad_s: ArrayLike) -> np.ndarray | float:
    """Convert a rotational speed from rad/s to rev/min."""
    return np.asarray(speed_rad_s, dtype=float) * (60.0 / (2.0 * np.pi))


def fuel_kg_to_l(fuel_kg: ArrayLike) -> np.ndarray | float:
    """Convert a gasoline mass [kg] to a volume [L] at 0.745 kg/L."""
    return np.asarray(fuel_kg, dtype=float) / GASOLINE_DENSITY_KG_PER_L


def l_per_100km(fuel_kg: float, distance_m: float) -> float:
    """Fuel consumption [L/100 km] of ``fuel_kg`` [kg] gasoline burnt over ``distance_m`` [m]."""
    if distance_m <= 0:
        raise ValueError(f"distance_m must be positive, got {distance_m}")
    return float(fuel_kg_to_l(fuel_kg)) / (distance_m / 1000.0) * 100.0


def mpg_us(fuel_kg: float, distance_m: float) -> float:
    """Fuel economy [US miles per gallon] of ``fuel_kg`` [kg] gasoline over ``distance_m`` [m].

    Returns ``inf`` when no fuel was burnt (a pure coast-down).
    """
    if distance_m <= 0:
        raise ValueError(f"distance_m must be positive, got {distance_m}")
    gallons = float(fuel_kg_to_l(fuel_kg)) / US_GALLON_L
    if gallons <= 0:
        return float("inf")
    return (distance_m / MILE_M) / gallons
