"""The dynamic programs: the global fuel optimum over a road (a speed band, the paper's fixed-time
problem or a price of time, the honest coast modes) and the frontier of optima against average speed.

May import :mod:`ecocruise.model` only.
"""

from __future__ import annotations

from ._dp import dp_frontier, solve_dp
from ._dp_types import (
    GEAR_MODELS,
    SOFT_BAND_MODES,
    DPActiveBounds,
    DPBounds,
    DPBoundsViolationWarning,
    DPFallbackWarning,
    DPFrontier,
    DPGrid,
    DPInfeasibleError,
    DPSolution,
    DPSpeedBandWarning,
)

__all__ = [
    "DPActiveBounds", "DPBounds", "DPBoundsViolationWarning", "DPFallbackWarning", "DPFrontier", "DPGrid",
    "DPInfeasibleError", "DPSolution", "DPSpeedBandWarning", "GEAR_MODELS", "SOFT_BAND_MODES", "dp_frontier",
    "solve_dp",
]
