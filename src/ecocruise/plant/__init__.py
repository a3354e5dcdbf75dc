"""The nonlinear time-domain vehicle: engine lag and maps, torque converter or dry clutch, shift schedule,
fuel cut and neutral coasting, brakes, and the energy audit of every run.

May import :mod:`ecocruise.model` only.
"""

from __future__ import annotations

from ._plant import Plant
from ._plant_physics import converter_torques_nm, road_load_forces_n, shift_line_speed_mps
from ._plant_types import (
    GASOLINE_LHV_J_PER_KG,
    STALL_SPEED_MPS,
    EnergyAudit,
    PlantParams,
    PlantStalled,
    PlantState,
    SegmentLog,
)

__all__ = [
    "EnergyAudit", "GASOLINE_LHV_J_PER_KG", "Plant", "PlantParams", "PlantStalled", "PlantState", "STALL_SPEED_MPS",
    "SegmentLog", "converter_torques_nm", "road_load_forces_n", "shift_line_speed_mps",
]
