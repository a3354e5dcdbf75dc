"""Which roads and set points a reproduction runs: the paper's cases and a vehicle's own cruise.

The paper evaluates its car on rp1 and rp2 at 30 m/s and arp at 25 m/s (:data:`PAPER_CASES`); a vehicle that cruises
elsewhere (the 40 t truck) has its own set points, training set points, formulations and PI baseline
(:class:`CruiseSetPoints`, :data:`VEHICLE_SET_POINTS`), which :func:`with_vehicle_set_points` applies to a
:class:`~ecocruise.evaluation.ReproduceConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..model import Road, VehicleParams
from ._config import FORMULATIONS, ReproduceConfig

__all__ = ["PAPER_CASES", "CruiseSetPoints", "VEHICLE_SET_POINTS", "vehicle_set_points",
           "with_vehicle_set_points", "paper_cases"]


#: The paper's test cases (section 7): road name and set point [m/s].
PAPER_CASES: tuple[tuple[str, float], ...] = (("rp1", 30.0), ("rp2", 30.0), ("arp", 25.0))


@dataclass(frozen=True)
class CruiseSetPoints:
    """How a vehicle is reproduced, where it is not the paper car's way: its set points and formulations.

    Attributes
    ----------
    road_mps : every test road's own set point [m/s] (the paper's car: rp1 and rp2 at 30, arp at 25)
    extra_mps : the further set points of every road [m/s] (the car: 20, 25, 30)
    training_mps : the networks' training set points on trp [m/s] (the car: 20, 22, 25, 28, 30, 32)
    formulations : the MPC formulations evaluated (the car: both, :data:`FORMULATIONS`)
    pi_brake_offset_mps : the downhill brake offset of the vehicle's PI baseline [m/s]
        (:attr:`~ecocruise.control.PIGains.brake_offset_mps`; the car: 0, the brakes hold Vref)
    """

    road_mps: float
    extra_mps: tuple[float, ...]
    training_mps: tuple[float, ...]
    formulations: tuple[str, ...] = ("paper", "eco")
    pi_brake_offset_mps: float = 0.0

    def __post_init__(self) -> None:
        for v in (self.road_mps, *self.extra_mps, *self.training_mps):
            if not (isinstance(v, int | float) and math.isfinite(v) and 5.0 <= v <= 50.0):
                raise ValueError(f"set points must be speeds within 5..50 m/s, got {v!r}")
        if not self.training_mps:
            raise ValueError("training_mps is empty")
        if not self.formulations or any(f not in FORMULATIONS for f in self.formulations):
            raise ValueError(f"formulations must be some of {FORMULATIONS}, got {self.formulations}")
        if (isinstance(self.pi_brake_offset_mps, bool) or not isinstance(self.pi_brake_offset_mps, int | float)
                or not math.isfinite(self.pi_brake_offset_mps) or self.pi_brake_offset_mps < 0):
            raise ValueError(f"pi_brake_offset_mps must be a finite speed >= 0 m/s, got {self.pi_brake_offset_mps!r}")


#: Vehicles (by :func:`~ecocruise.model.vehicle_key`) whose cruise is not the paper car's. The 40 t truck
#: cruises at 80 and 90 km/h (22 and 25 m/s; European trucks are limited to 90 km/h), each road's own case at
#: 80 km/h; its networks learn from trp at 19-26.5 m/s, the band of both set points. It runs the eco
#: formulation only: the paper's plans with the engine's top-gear torque (eq. 6c), with which a loaded truck cannot
#: climb trp (its DP finds no profile that stays above 1 m/s at 52.6 km, a 4.5 % grade), while the eco MPC plans
#: with the climbing force of every gear.
#:
#: Its PI baseline has a downhill speed control: a truck's cruise control does not brake at the set speed, it
#: lets the truck run on engine braking with the fuel cut up to a brake speed above it and brakes only there (the
#: driver sets the offset; 5 km/h is a common default). The offset here is 3 m/s (10.8 km/h), the overspeed the
#: eco MPC's speed band allows above Vref (``MPCConfig.band_above_mps``): neither controller may run faster than
#: the other down a descent before it brakes, so the saving is anticipation, not a wider allowance. It is a
#: choice of baseline, and the saving depends on it. A PI that brakes at the set speed throws away what each
#: descent gives (43 MJ of brake energy over rp1 at 22 m/s) and the AT-Eco-MPC saved 13-18 % against it at equal
#: speed; with a 5 km/h offset (33 MJ) it saved 8.7-12.1 % at 22 m/s on rp1, rp2 and arp (full runs); with
#: 3 m/s the PI brakes 23.5, 10.1 and 2.6 MJ on rp1, rp2 and arp.
VEHICLE_SET_POINTS: dict[str, CruiseSetPoints] = {
    "truck-40t": CruiseSetPoints(road_mps=22.0, extra_mps=(22.0, 25.0),
                                 training_mps=(19.0, 20.5, 22.0, 23.5, 25.0, 26.5), formulations=("eco",),
                                 pi_brake_offset_mps=3.0),
}


def vehicle_set_points(params: VehicleParams) -> CruiseSetPoints | None:
    """The :data:`VEHICLE_SET_POINTS` of ``params`` (matched by its vehicle key), or None for the paper car's."""
    from ..model import vehicle_key

    return VEHICLE_SET_POINTS.get(vehicle_key(params).removesuffix("-ideal-coast"))


def with_vehicle_set_points(config: ReproduceConfig,
                            cases: list[tuple[Road, float]] | None) -> tuple[ReproduceConfig, list[tuple[Road, float]]]:
    """``config`` and ``cases`` (None: :func:`paper_cases`) at the set points of ``config.vehicle``
    (:func:`vehicle_set_points`): every road at its ``road_mps``, the extra set points, the training set points,
    the formulations and the PI's brake offset replaced. Unchanged for a vehicle without its own; a quick run (the
    paper car's smoke test) keeps the car's set points and formulations but takes the vehicle's PI baseline, which
    belongs to the vehicle, not to the experiment."""
    cases = paper_cases() if cases is None else list(cases)
    sp = vehicle_set_points(config.vehicle)
    if sp is None:
        return config, cases
    config = replace(config, pi_brake_offset_mps=sp.pi_brake_offset_mps)
    if config.quick:
        return config, cases
    from ..tuning import DatasetSpec

    spec = config.dataset_spec if config.dataset_spec is not None else DatasetSpec(params=config.vehicle)
    spec = replace(spec, set_points_mps=sp.training_mps)
    return (replace(config, set_points_mps=sp.extra_mps, dataset_spec=spec, formulations=sp.formulations),
            [(road, sp.road_mps) for road, _ in cases])


def paper_cases(road_length_m: float | None = None) -> list[tuple[Road, float]]:
    """The built-in test roads with the paper's set points (rp1 and rp2 at 30 m/s, arp at 25 m/s).

    ``road_length_m`` cuts each to its first metres (the quick run).
    """
    from ..model import builtin_road

    return [(_cut(builtin_road(name), road_length_m), v) for name, v in PAPER_CASES]


def _cut(road: Road, length_m: float | None) -> Road:
    if length_m is None or road.length_m <= length_m + 1e-9 * length_m:
        return road
    return road.segment(0.0, length_m, name=road.name)
