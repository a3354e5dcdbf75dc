"""Independent checks of a vehicle against published figures and a second energy model (FASTSim).

A vehicle model earns trust when figures it was not fitted to come out right. The checks here drive the
vehicle on the plant and compare with

* **measurements**: the raw (unadjusted) EPA highway-cycle economy of the real 2013-2016 Ford Escape 1.6 L
  EcoBoost FWD, about 45 mpg (its 32 mpg label through EPA's ``label = 1 / (0.001376 + 1.3466 / raw)``,
  ``shared/cycles/PROVENANCE.md``);
* **FASTSim** (NREL, an independent model with its own engine-efficiency curve, no gears): its 2016 Escape on
  the trace the plant drove, and at steady cruise; its class 8 line-haul truck for a truck.

Which references apply is data: a :class:`ReferenceSet` per built-in vehicle (:data:`REFERENCE_SETS`,
:func:`reference_set_for`). The bands are the accepted ratios of ours to the reference; a check outside its band
is reported as not held, never hidden. FASTSim is optional (``pip install -e ".[fastsim]"``): without it, or
without its vehicle file, its checks are reported as skipped with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..evaluation import CycleRun, drive_cycle, load_speed_cycle
from ..model import MILE_M, US_GALLON_L, VehicleParams, steady_cruise_economy
from ..model._vehicle_summary import _fuel_density_kg_per_l

__all__ = ["ReferenceCheck", "ReferenceSet", "REFERENCE_SETS", "reference_set_for", "run_reference_checks",
           "ESCAPE_HWFET_RAW_MPG", "default_cycle_path"]

#: Raw HWFET economy of the real 2013-2016 Escape 1.6 L EcoBoost FWD [mpg] (label 32 mpg, see the module notes).
ESCAPE_HWFET_RAW_MPG = 45.0


def default_cycle_path(name: str) -> Path | None:
    """``shared/cycles/<name>.csv`` in or beside the repository of this checkout, or None."""
    root = Path(__file__).resolve().parents[3]
    for base in (root / "shared", root.parent / "shared"):
        p = base / "cycles" / f"{name}.csv"
        if p.is_file():
            return p
    return None


@dataclass(frozen=True)
class ReferenceCheck:
    """One figure of the vehicle against a reference.

    Attributes
    ----------
    name : what is compared
    value : the vehicle's figure (on the plant, or the steady-state model) in ``unit``
    reference : the reference figure in ``unit`` (nan when skipped)
    unit : unit of both
    reference_source : where the reference comes from
    band : accepted ``value / reference`` [-]
    skipped : why the check did not run ("" when it ran)
    """

    name: str
    value: float
    reference: float
    unit: str
    reference_source: str
    band: tuple[float, float]
    skipped: str = ""

    @property
    def ratio(self) -> float:
        """``value / reference`` [-] (nan when skipped)."""
        return self.value / self.reference if not self.skipped and self.reference else math.nan

    @property
    def held(self) -> bool | None:
        """The ratio lies in the band (None when skipped)."""
        if self.skipped:
            return None
        return bool(self.band[0] <= self.ratio <= self.band[1])

    def to_json(self) -> dict[str, object]:
        """JSON-ready dict (nan as None)."""
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)
        return {"name": self.name, "value": num(self.value), "reference": num(self.reference), "unit": self.unit,
                "reference_source": self.reference_source, "ratio": num(self.ratio), "band": list(self.band),
                "held": self.held, "skipped": self.skipped}


def _mpg(fuel_kg: float, distance_m: float, density_kg_per_l: float) -> float:
    return (distance_m / MILE_M) / (fuel_kg / density_kg_per_l / US_GALLON_L)


def _skipped(name: str, unit: str, source: str, band: tuple[float, float], why: str) -> ReferenceCheck:
    return ReferenceCheck(name=name, value=math.nan, reference=math.nan, unit=unit, reference_source=source,
                          band=band, skipped=why)


def _fastsim_escape():  # noqa: ANN202 - a FastsimVehicle, or the reason there is none
    try:
        from ._crosscheck_fastsim import shipped_vehicle

        return shipped_vehicle(), ""
    except ImportError:
        return None, 'FASTSim is not installed (pip install -e ".[fastsim]")'
    except FileNotFoundError as exc:
        return None, str(exc)


def _escape_checks(params: VehicleParams) -> list[ReferenceCheck]:
    checks: list[ReferenceCheck] = []
    band = (0.9, 1.1)
    path = default_cycle_path("hwfet")
    if path is None:
        why = "shared/cycles/hwfet.csv not found beside the repository"
        return [_skipped("HWFET raw economy (plant)", "mpg", "EPA label of the 2013-2016 Escape 1.6 EcoBoost",
                         band, why)]
    run: CycleRun = drive_cycle(load_speed_cycle(path), params)
    checks.append(ReferenceCheck(
        name="HWFET raw economy (plant, speed-tracking driver)", value=run.mpg, reference=ESCAPE_HWFET_RAW_MPG,
        unit="mpg", band=band,
        reference_source="real 2013-2016 Escape 1.6 L EcoBoost FWD: 32 mpg label = about 45 mpg raw (EPA)"))
    veh, why = _fastsim_escape()
    fs_name = "FASTSim 2016 Escape"
    if veh is None:
        checks.append(_skipped("HWFET raw economy against FASTSim on the same trace", "mpg", fs_name, band, why))
        for v in (25.0, 30.0):
            checks.append(_skipped(f"steady cruise {v:g} m/s against FASTSim", "mpg", fs_name, (0.85, 1.15), why))
        return checks
    from ._crosscheck_fastsim import FASTSIM_LHV_J_PER_KG, _lead_in, _run_cycle

    density = _fuel_density_kg_per_l(params, None)
    # FASTSim drives the same cycle (the plant follows it within a few tenths of a m/s, run.max_speed_error_mps).
    cyc = load_speed_cycle(path)
    h = _run_cycle(veh, cyc.time_s, cyc.speed_mps, cyc.grade, 0.05)
    fs_mpg = _mpg(float(h["energy_fuel_j"][-1]) / FASTSIM_LHV_J_PER_KG, float(h["dist_m"][-1]), density)
    checks.append(ReferenceCheck(name="HWFET raw economy against FASTSim on the same trace", value=run.mpg,
                                 reference=fs_mpg, unit="mpg", band=band, reference_source=fs_name))
    for speed in (25.0, 30.0):
        t_lead, v_lead = _lead_in(speed, 1.0, 60.0)
        h_i = _run_cycle(veh, t_lead, v_lead, np.zeros(t_lead.size), 0.01)
        i0 = int(np.searchsorted(t_lead, t_lead[-1] - 30.0))
        hold = (float(h_i["energy_fuel_j"][-1] - h_i["energy_fuel_j"][i0]) / FASTSIM_LHV_J_PER_KG,
                float(h_i["dist_m"][-1] - h_i["dist_m"][i0]))
        ours = steady_cruise_economy(params, [speed])[0].mpg
        checks.append(ReferenceCheck(name=f"steady cruise {speed:g} m/s on the flat against FASTSim", value=ours,
                                     reference=_mpg(hold[0], hold[1], density), unit="mpg", band=(0.85, 1.15),
                                     reference_source=fs_name))
    return checks


def _fastsim_line_haul():  # noqa: ANN202 - a FastsimVehicle, or the reason there is none
    try:
        from ._crosscheck_fastsim import line_haul_vehicle

        return line_haul_vehicle(mass_kg=LINE_HAUL_MASS_KG), ""
    except ImportError:
        return None, 'FASTSim is not installed (pip install -e ".[fastsim]")'
    except FileNotFoundError as exc:
        return None, str(exc)


#: The line-haul checks' speed and mass: 80 km/h, 40 t (VECTO's maximum, the truck's).
LINE_HAUL_SPEED_MPS = 80.0 / 3.6
LINE_HAUL_MASS_KG = 40_000.0


def _line_haul_checks(params: VehicleParams) -> list[ReferenceCheck]:
    """Fuel energy per km [MJ/km] against FASTSim's line-haul truck at 40 t: steady 80 km/h on the flat, and the
    trace the plant drove with PI at 80 km/h on arp (the EPA's heavy-duty highway grade route). Energy, not mass:
    the two models' fuels have their own heating values (ecocruise's map's, FASTSim's 43.2 MJ/kg)."""
    from ..control import PI, simulate
    from ..model import load_road

    band = (0.8, 1.25)
    source = "FASTSim class 8 line-haul truck loaded to 40 t"
    lhv = params.fuel_map.lower_heating_value_mj_per_kg * 1e6 if hasattr(
        params.fuel_map, "lower_heating_value_mj_per_kg") else 43.0e6
    v = LINE_HAUL_SPEED_MPS
    ours_flat = steady_cruise_economy(params, [v])[0].fuel_kg_per_100km / 100.0 * lhv / 1e6  # MJ/km
    road = load_road("arp")
    run = simulate(road, PI(params=params), v)
    ours_arp = run.metrics.fuel_kg * lhv / run.metrics.distance_m / 1e3  # MJ/km
    names = ("steady 80 km/h on the flat: fuel energy", "PI at 80 km/h on arp, the same trace: fuel energy")
    veh, why = _fastsim_line_haul()
    if veh is None:
        return [_skipped(n, "MJ/km", source, band, why) for n in names]
    from ._crosscheck import fastsim_fuel
    from ._crosscheck_fastsim import _lead_in, _run_cycle

    t, s_ = _lead_in(v, 0.15, 120.0)
    h = _run_cycle(veh, t, s_, np.zeros(t.size), 0.05)
    i0 = int(np.searchsorted(t, t[-1] - 60.0))
    fs_flat = float(h["energy_fuel_j"][-1] - h["energy_fuel_j"][i0]) / float(h["dist_m"][-1] - h["dist_m"][i0]) / 1e3
    # FASTSim's 331 kW engine cannot always follow the plant's 350 kW on the climbs: misses up to 2 m/s are
    # accepted (the fuel is compared per km of what FASTSim drove; the miss is in the check's name).
    fs_run = fastsim_fuel(run, road, veh, lead_in_accel_mps2=0.15, trace_miss_tol_mps=2.0, ascent_tol_j=None,
                          trace_miss_dist_m=200.0)
    fs_arp = fs_run.fuel_energy_j / fs_run.distance_m / 1e3
    cut = "with" if veh.dfco_enabled else "without"
    on_arp = (f"{source}, as shipped {cut} a fuel cut-off (it burns on the descents where the plant cuts); it "
              f"followed the trace within {fs_run.max_trace_miss_mps:.2f} m/s")
    return [ReferenceCheck(names[0], ours_flat, fs_flat, "MJ/km", source, band),
            ReferenceCheck(names[1], ours_arp, fs_arp, "MJ/km", on_arp, band)]


@dataclass(frozen=True)
class ReferenceSet:
    """The references that apply to a vehicle: a name and the function that runs its checks."""

    name: str
    description: str
    run: Callable[[VehicleParams], list[ReferenceCheck]] = field(repr=False, compare=False)


#: Reference sets by name.
REFERENCE_SETS: dict[str, ReferenceSet] = {
    "escape": ReferenceSet("escape", "a compact SUV in the 2013-2016 Ford Escape's class: EPA's raw HWFET economy "
                                     "and FASTSim's 2016 Escape", _escape_checks),
    "line-haul": ReferenceSet("line-haul", "a 40 t long-haul truck: FASTSim's class 8 line-haul truck loaded to "
                                           "40 t, on the flat and on arp at 80 km/h", _line_haul_checks),
}

#: The reference set of each built-in vehicle.
_BUILTIN_REFERENCES: dict[str, str] = {"paper-escape": "escape", "crossover-1p4t": "escape",
                                       "truck-40t": "line-haul"}


def reference_set_for(key: str) -> ReferenceSet | None:
    """The reference set of the built-in vehicle ``key`` (:func:`~ecocruise.model.vehicle_key`), or None."""
    name = _BUILTIN_REFERENCES.get(key)
    return REFERENCE_SETS[name] if name else None


def run_reference_checks(params: VehicleParams, reference: str | ReferenceSet) -> list[ReferenceCheck]:
    """Run the checks of ``reference`` (a :data:`REFERENCE_SETS` name or set) on the vehicle ``params``."""
    ref = REFERENCE_SETS[reference] if isinstance(reference, str) else reference
    return ref.run(params)
