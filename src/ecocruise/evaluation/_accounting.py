"""How runs are compared: kinetic-energy-corrected fuel, the PI line, frontiers and savings at equal speed.

Three things bias a naive fuel comparison by more than the savings being measured (0-3 %): runs end at
different speeds (stored kinetic energy booked as burnt), they run at different average speeds (fuel per
km rises 3-6 % per m/s here), and the DP frontier is the *model's* optimum while the runs are on the plant.
This module holds the arithmetic that removes them; :mod:`ecocruise.evaluation` applies it to every run.

* **Kinetic-energy-corrected fuel** ``fuel_ke_kg`` (:func:`ecocruise.control.ke_corrected_fuel_kg`): the
  fuel minus the stored kinetic energy gained, at the marginal fuel per wheel joule in steady cruise at Vref.
* **The PI line** (:class:`PILine`): PI at several set points on the same road, ``fuel_ke`` per km against
  its average speed, fitted by a low-order polynomial. A run's *equal-speed saving* is
  ``100 * (1 - fuel_ke_per_km / PI_line(v_avg))``: the saving against a PI that drove at the run's own
  average speed, measured on the plant, never extrapolated along a model.
* **The plant frontier** (:class:`Frontier` of the DP optima replayed on the plant): the reference of
  ``gap_to_plant_frontier_pct``. The model frontier (the DP's own fuel) stays alongside; with a plant that
  honours the model's fuel cut-off the two agree within 0.2 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FrontierGap", "frontier_gap", "saving_pct", "PILine", "fit_pi_line", "Frontier",
           "PLANT_FRONTIER_TOLERANCE_PCT"]

#: A run more than this far below the plant frontier [%] is a defect to investigate, not a result.
PLANT_FRONTIER_TOLERANCE_PCT = 0.2


@dataclass(frozen=True)
class FrontierGap:
    """Fuel of a run against a frontier at the run's own average speed.

    Attributes
    ----------
    gap_pct : ``100*(fuel - F(v))/F(v)`` [%], ``F`` the frontier fuel at the run's average speed ``v``
    frontier_fuel_kg : ``F(v)`` [kg]
    extrapolated : ``v`` lay outside the frontier's speed range; ``F`` was extended linearly from the two
        nearest frontier points
    """

    gap_pct: float
    frontier_fuel_kg: float
    extrapolated: bool


def frontier_gap(frontier_speed_mps: np.ndarray, frontier_fuel_kg: np.ndarray, avg_speed_mps: float,
                 fuel_kg: float) -> FrontierGap:
    """Gap [%] of a run (``avg_speed_mps`` [m/s], ``fuel_kg`` [kg]) to a frontier given as points.

    Parameters
    ----------
    frontier_speed_mps : average speeds the frontier's optima achieve [m/s] (any order; optima at the same speed
        count once, with their least fuel; with fewer than 2 distinct speeds the gap is nan)
    frontier_fuel_kg : their fuel [kg]
    avg_speed_mps, fuel_kg : the run's average speed [m/s] and fuel [kg] over the same stretch

    Notes
    -----
    The frontier is piecewise linear between its points, sorted by speed, through the running maximum of
    the fuel (least fuel for an average speed *at least* ``v``: a point that grid noise puts below a slower
    one is lifted to it, as :meth:`~ecocruise.optimal.DPFrontier.fuel_at` does). Outside the range the two
    nearest points are extended linearly and the result is flagged ``extrapolated``.
    """
    v = np.asarray(frontier_speed_mps, dtype=float).ravel()
    f = np.asarray(frontier_fuel_kg, dtype=float).ravel()
    if v.shape != f.shape or v.size < 2 or not (np.all(np.isfinite(v)) and np.all(np.isfinite(f))):
        raise ValueError("the frontier needs at least two finite (speed, fuel) points of equal count")
    order = np.argsort(v, kind="stable")
    v, f = v[order], f[order]
    # Optima that reach the same average speed (on a climb the vehicle cannot drive faster, every target above
    # that speed ends at it) are one point: the least fuel for that speed.
    v, first = np.unique(v, return_index=True)
    f = np.minimum.reduceat(f, first)
    f = np.maximum.accumulate(f)
    if v.size < 2 or not (math.isfinite(avg_speed_mps) and math.isfinite(fuel_kg)):
        return FrontierGap(math.nan, math.nan, False)
    x = float(avg_speed_mps)
    extrapolated = x < v[0] or x > v[-1]
    if extrapolated:
        i = 0 if x < v[0] else v.size - 2
        ref = float(f[i] + (f[i + 1] - f[i]) * (x - v[i]) / (v[i + 1] - v[i]))
    else:
        ref = float(np.interp(x, v, f))
    return FrontierGap(gap_pct=100.0 * (float(fuel_kg) - ref) / ref, frontier_fuel_kg=ref,
                       extrapolated=bool(extrapolated))


def saving_pct(fuel_ref_kg: float, fuel_kg: float) -> float:
    """Fuel saved against a reference run [%]: ``100*(fuel_ref - fuel)/fuel_ref``."""
    return 100.0 * (fuel_ref_kg - fuel_kg) / fuel_ref_kg


@dataclass(frozen=True)
class PILine:
    """PI's kinetic-energy-corrected fuel per km against average speed on one road: the equal-speed reference.

    Attributes
    ----------
    set_points_mps : PI's set points [m/s], increasing
    avg_speed_mps : the average speed PI achieved at each [m/s]
    fuel_ke_kg_per_km : its kinetic-energy-corrected fuel per km [kg/km]
    coefficients : the fitted polynomial in ``(v - v_center)``, highest power first (:func:`numpy.polyval`)
    v_center_mps : centre of the fit's speed variable [m/s] (conditioning)
    residual_rms_pct, residual_max_pct : RMS and largest absolute residual of the fit relative to the fit [%]
    """

    set_points_mps: np.ndarray
    avg_speed_mps: np.ndarray
    fuel_ke_kg_per_km: np.ndarray
    coefficients: np.ndarray
    v_center_mps: float
    residual_rms_pct: float
    residual_max_pct: float

    @property
    def speed_range_mps(self) -> tuple[float, float]:
        """The average speeds the line was measured over [m/s]."""
        return float(self.avg_speed_mps.min()), float(self.avg_speed_mps.max())

    def fuel_ke_kg_per_km_at(self, avg_speed_mps: float | np.ndarray) -> np.ndarray:
        """PI's fitted kinetic-energy-corrected fuel per km at ``avg_speed_mps`` [kg/km]."""
        return np.polyval(self.coefficients, np.asarray(avg_speed_mps, dtype=float) - self.v_center_mps)

    def slope_kg_per_km_per_mps(self, avg_speed_mps: float | np.ndarray) -> np.ndarray:
        """d(fuel_ke per km)/d(average speed) of the fit [kg/km per m/s]."""
        return np.polyval(np.polyder(self.coefficients), np.asarray(avg_speed_mps, dtype=float) - self.v_center_mps)

    def is_monotone(self, n: int = 101) -> bool:
        """Whether the fit rises with speed over the whole measured range."""
        lo, hi = self.speed_range_mps
        return bool(np.all(self.slope_kg_per_km_per_mps(np.linspace(lo, hi, n)) > 0.0))

    def extrapolated(self, avg_speed_mps: float) -> bool:
        """Whether ``avg_speed_mps`` lies outside the measured range (the saving is then an extrapolation)."""
        lo, hi = self.speed_range_mps
        return not lo - 1e-9 <= avg_speed_mps <= hi + 1e-9

    def saving_pct(self, avg_speed_mps: float, fuel_ke_kg_per_km: float) -> float:
        """Equal-speed saving against PI [%]: ``100 * (1 - fuel_ke_per_km / PI_line(v_avg))``."""
        if not (math.isfinite(avg_speed_mps) and math.isfinite(fuel_ke_kg_per_km)):
            return math.nan
        ref = float(self.fuel_ke_kg_per_km_at(avg_speed_mps))
        return 100.0 * (1.0 - float(fuel_ke_kg_per_km) / ref)

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        return {"set_points_mps": [float(x) for x in self.set_points_mps],
                "avg_speed_mps": [float(x) for x in self.avg_speed_mps],
                "fuel_ke_kg_per_km": [float(x) for x in self.fuel_ke_kg_per_km],
                "coefficients": [float(x) for x in self.coefficients], "v_center_mps": self.v_center_mps,
                "degree": int(self.coefficients.size - 1), "residual_rms_pct": self.residual_rms_pct,
                "residual_max_pct": self.residual_max_pct, "monotone": self.is_monotone()}


def fit_pi_line(set_points_mps: np.ndarray, avg_speed_mps: np.ndarray, fuel_ke_kg_per_km: np.ndarray,
                degree: int = 2) -> PILine:
    """Least-squares polynomial fit of PI's ``fuel_ke`` per km over its average speed.

    Parameters
    ----------
    set_points_mps, avg_speed_mps, fuel_ke_kg_per_km : one value per PI run [m/s], [m/s], [kg/km]
    degree : polynomial degree (2: fuel per km is close to quadratic in speed over a few m/s, as the drag and
        the fuel map are); needs at least ``degree + 2`` runs so that the residual says something

    Returns
    -------
    PILine
    """
    sp = np.asarray(set_points_mps, dtype=float).ravel()
    v = np.asarray(avg_speed_mps, dtype=float).ravel()
    f = np.asarray(fuel_ke_kg_per_km, dtype=float).ravel()
    if isinstance(degree, bool) or not isinstance(degree, int) or degree < 1:
        raise ValueError(f"degree must be a positive integer, got {degree!r}")
    if not (sp.shape == v.shape == f.shape) or v.size < degree + 2:
        raise ValueError(f"the PI line needs at least {degree + 2} runs of equal-length speed and fuel arrays, "
                         f"got {v.size}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(f)) and np.all(f > 0)):
        raise ValueError("the PI line needs finite speeds and positive finite fuel")
    if np.ptp(v) <= 0:
        raise ValueError("the PI runs must span a range of average speeds")
    order = np.argsort(v, kind="stable")
    sp, v, f = sp[order], v[order], f[order]
    center = float(np.mean(v))
    coef = np.polyfit(v - center, f, degree)
    rel = (f - np.polyval(coef, v - center)) / np.polyval(coef, v - center)
    return PILine(set_points_mps=sp, avg_speed_mps=v, fuel_ke_kg_per_km=f, coefficients=coef, v_center_mps=center,
                  residual_rms_pct=float(100.0 * np.sqrt(np.mean(rel ** 2))),
                  residual_max_pct=float(100.0 * np.max(np.abs(rel))))


@dataclass(frozen=True)
class Frontier:
    """Kinetic-energy-corrected DP frontier on the evaluated stretch, on the model and replayed on the plant.

    Attributes
    ----------
    target_avg_speed_mps : the DP's terminal average-speed targets [m/s]
    model_avg_speed_mps, model_fuel_kg, model_fuel_ke_kg : the DP optima on the model: average speed [m/s],
        fuel and kinetic-energy-corrected fuel [kg]
    plant_avg_speed_mps, plant_fuel_kg, plant_fuel_ke_kg : the same optima's torque replayed open loop on
        the plant (nan where a replay failed)
    plant_v_end_mps : the replays' end speeds [m/s]
    """

    target_avg_speed_mps: np.ndarray
    model_avg_speed_mps: np.ndarray
    model_fuel_kg: np.ndarray
    model_fuel_ke_kg: np.ndarray
    plant_avg_speed_mps: np.ndarray
    plant_fuel_kg: np.ndarray
    plant_fuel_ke_kg: np.ndarray
    plant_v_end_mps: np.ndarray

    @property
    def plant_ok(self) -> np.ndarray:
        """Which replays finished."""
        return np.isfinite(self.plant_fuel_ke_kg) & np.isfinite(self.plant_avg_speed_mps)

    def model_gap(self, avg_speed_mps: float, fuel_ke_kg: float) -> FrontierGap:
        """Gap of a run to the model frontier (both kinetic-energy corrected)."""
        return frontier_gap(self.model_avg_speed_mps, self.model_fuel_ke_kg, avg_speed_mps, fuel_ke_kg)

    def plant_gap(self, avg_speed_mps: float, fuel_ke_kg: float) -> FrontierGap:
        """Gap of a run to the plant frontier (nan if fewer than two replays finished)."""
        ok = self.plant_ok
        if ok.sum() < 2:
            return FrontierGap(math.nan, math.nan, False)
        return frontier_gap(self.plant_avg_speed_mps[ok], self.plant_fuel_ke_kg[ok], avg_speed_mps, fuel_ke_kg)

    @property
    def plant_vs_model_pct(self) -> np.ndarray:
        """Each replay's ``fuel_ke`` against the model frontier at the replay's own average speed [%]."""
        out = np.full(self.target_avg_speed_mps.shape, math.nan)
        for i in np.flatnonzero(self.plant_ok):
            out[i] = self.model_gap(float(self.plant_avg_speed_mps[i]), float(self.plant_fuel_ke_kg[i])).gap_pct
        return out

    def points(self, distance_m: float) -> list[dict[str, float]]:
        """The frontier as JSON-ready rows."""
        from ..model import l_per_100km, mpg_us

        rows = []
        for i, t in enumerate(self.target_avg_speed_mps):
            f, fke = float(self.model_fuel_kg[i]), float(self.model_fuel_ke_kg[i])
            rows.append({"target_avg_speed_mps": float(t), "avg_speed_mps": float(self.model_avg_speed_mps[i]),
                         "fuel_kg": f, "fuel_ke_kg": fke, "fuel_l_per_100km": l_per_100km(f, distance_m),
                         "mpg": mpg_us(f, distance_m), "mpg_ke": mpg_us(fke, distance_m),
                         "plant_avg_speed_mps": float(self.plant_avg_speed_mps[i]),
                         "plant_fuel_kg": float(self.plant_fuel_kg[i]),
                         "plant_fuel_ke_kg": float(self.plant_fuel_ke_kg[i]),
                         "plant_v_end_mps": float(self.plant_v_end_mps[i]),
                         "plant_vs_model_pct": float(self.plant_vs_model_pct[i])})
        return rows
