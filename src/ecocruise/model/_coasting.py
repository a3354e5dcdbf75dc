"""How an engine and a driveline coast: the driveline modes and the coast model every layer shares.

A car that lifts off the pedal can do one of two things, and neither is free:

* **In gear with the injection cut** (:attr:`DriveMode.CUT`, deceleration fuel cut-off): no fuel, no
  combustion, and the crank delivers the engine's *motoring torque* ``T_mot(w) = -(c0 + c1 w + c2 w^2)``
  (friction and pumping), which brakes the car through the driveline. In 6th-gear-equivalent terms the wheel
  sees ``T6_cut(V) = T_mot(w6) / eta^2`` (:func:`~ecocruise.model.cut_torque_6th_nm`): the motoring power
  flows from the wheels to the crank, so the driveline loss adds to it.
* **In neutral** (:attr:`DriveMode.NEUTRAL`, "EcoRoll", sailing): the driveline is open, the wheels see no
  engine torque, and the engine idles *on fuel* at its idle fuel rate (``Powertrain.idle_fuel_kg_h``). Only
  a vehicle whose driveline may coast in neutral (``Powertrain.neutral_coasting``) offers it.

Between the motoring torque and zero an engine in gear is fuelled (:attr:`DriveMode.DRIVE`): the least fuel
that delivers a torque ``T_mot < T <= 0`` is the map's lowest-load Willans line extended down to the motoring
torque. The package takes the straight *bridge* from zero fuel at ``T_mot`` to the map's ``T = 0+`` rate
(for the paper's polynomial, eq. 2 at ``T = 0``): a Willans line ``mdot = m0 + (T - 0) dmdot/dT`` is
straight in the torque, and the bridge is the one straight line through the two ends every map defines (the
measured maps hold no cell below zero torque). Above zero the map itself. Below the motoring torque the
friction brakes add what the engine cannot.

:class:`CoastModel` says which of these physics a model uses. :data:`HONEST_COAST` (the default of every
vehicle) is the above. :data:`IDEAL_COAST` is the convention of the paper's model, kept only as a labelled
option so the published figures can be shown beside the honest ones: the cut engine delivers exactly 0 Nm,
every ``T <= 0`` burns nothing, and there is no neutral (it would never pay). The plant, the DPs, the eco MPC
and the inverse optimization all read the model from the vehicle (``VehicleParams.coast_model``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["DriveMode", "CoastModel", "HONEST_COAST", "IDEAL_COAST", "COAST_MODELS", "coast_model_named"]


class DriveMode(enum.IntEnum):
    """The driveline mode a controller commands with its torque request.

    DRIVE : in gear, the engine fuelled as the request needs (a request at or below the motoring torque
        closes the pedal: the injection is cut and the brakes add the rest, as a cruise control does)
    CUT : in gear with the injection cut (closed pedal, engine braking at the motoring torque); a request
        below the engine-braking force adds the friction brakes, one above it is not delivered
    NEUTRAL : driveline open, the engine idling on fuel; the wheels see no engine torque, a negative request
        is braked
    """

    DRIVE = 0
    CUT = 1
    NEUTRAL = 2


@dataclass(frozen=True)
class CoastModel:
    """Which coast physics a model uses (data passed along with the vehicle).

    Parameters
    ----------
    name : ``"honest"`` or ``"ideal"``, the label in results and reports
    engine_braking : the cut engine delivers its motoring torque (True) or exactly 0 Nm (False, ideal)
    fuelled_bridge : torques between the motoring torque and zero burn the bridge's fuel (True) or nothing
        (False, ideal: the map's zero at ``T <= 0``)
    neutral : neutral coasting exists in this model (it is still offered only where the vehicle's driveline
        allows it, ``Powertrain.neutral_coasting``)
    """

    name: str
    engine_braking: bool
    fuelled_bridge: bool
    neutral: bool

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("CoastModel.name must be a non-empty string")
        for field in ("engine_braking", "fuelled_bridge", "neutral"):
            if not isinstance(getattr(self, field), bool):
                raise ValueError(f"CoastModel.{field} must be a bool, got {getattr(self, field)!r}")
        if self.fuelled_bridge and not self.engine_braking:
            # The bridge runs from zero fuel at the motoring torque: without engine braking it has no lower end.
            raise ValueError("CoastModel.fuelled_bridge needs engine_braking (the bridge ends at the motoring torque)")


#: The physics of a real engine and driveline (the default everywhere).
HONEST_COAST = CoastModel("honest", engine_braking=True, fuelled_bridge=True, neutral=True)
#: The paper model's convention: a free coast at 0 Nm with the fuel cut and no engine drag (labelled option).
IDEAL_COAST = CoastModel("ideal", engine_braking=False, fuelled_bridge=False, neutral=False)
#: The coast models by name (the CLI's ``--coast-model``).
COAST_MODELS: dict[str, CoastModel] = {m.name: m for m in (HONEST_COAST, IDEAL_COAST)}


def coast_model_named(name: str) -> CoastModel:
    """The coast model called ``name`` (``"honest"`` or ``"ideal"``); ValueError for any other."""
    try:
        return COAST_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown coast model {name!r} (known: {', '.join(COAST_MODELS)})") from None
