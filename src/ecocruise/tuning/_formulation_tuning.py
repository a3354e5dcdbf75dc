"""What the tuning layer does differently per formulation, in one strategy object per formulation.

The paper's LMPC learns gamma, recovered by the inverse optimization of eqs. 10-14 on DP bounds around Vref; the
eco MPC learns its relative price of time ``lambda / lambda0(Vref)``, recovered by its own inverse optimization on
DP bounds with the MPC's climbing torque, from recovered windows only. :func:`tuning_of` is the one place where a
formulation (its object, or the name a stored unit carries) becomes that strategy; the dataset code asks it.
"""

from __future__ import annotations

import numpy as np

from ..control import TUNED_LAMBDA_RATIO_RANGE, MPCConfig, MPCFormulation
from ..model import VehicleParams
from ..optimal import DPBounds
from ._inverse import InverseConfig, InverseStatus
from ._inverse_eco import EcoInverseConfig, eco_dp_bounds

__all__ = ["FormulationTuning", "tuning_of"]


class FormulationTuning:
    """The paper's formulation: gamma, :class:`InverseConfig`, DP bounds around Vref, every identifiable window."""

    name = "paper"
    inverse_config_type: type = InverseConfig

    def dp_bounds(self, v_ref_mps: float, params: VehicleParams, mpc_config: MPCConfig, formulation: MPCFormulation,
                  speed_halfwidth_mps: float, avg_speed_halfwidth_mps: float) -> DPBounds:
        """The DP bounds of a unit at ``v_ref_mps`` [m/s]: the MPC's torque bounds and the speed widths [m/s]."""
        return DPBounds.around(v_ref_mps, speed_halfwidth_mps=speed_halfwidth_mps,
                               avg_speed_halfwidth_mps=avg_speed_halfwidth_mps,
                               torque_min_nm=mpc_config.torque_min_nm, torque_max_nm=mpc_config.torque_max_nm)

    def identifiable(self, status: np.ndarray, poor_fit: np.ndarray, identifiable: np.ndarray,
                     preview_ok: np.ndarray) -> tuple[np.ndarray, int]:
        """The windows whose weight is a training target, and how many full-preview ones fit poorly (0 here)."""
        return identifiable, 0

    def targets(self, weight: np.ndarray, nominal_weight: float, rows: np.ndarray) -> np.ndarray:
        """The training target of every step: the recovered gamma itself."""
        return weight


class _EcoTuning(FormulationTuning):
    """The eco formulation: lambda / lambda0 over its geometric mean, recovered windows only."""

    name = "eco"
    inverse_config_type = EcoInverseConfig

    def dp_bounds(self, v_ref_mps: float, params: VehicleParams, mpc_config: MPCConfig, formulation: MPCFormulation,
                  speed_halfwidth_mps: float, avg_speed_halfwidth_mps: float) -> DPBounds:
        """The eco MPC's climbing bound (:func:`ecocruise.tuning.eco_dp_bounds`) and the speed widths [m/s]."""
        return eco_dp_bounds(v_ref_mps, params, mpc_config, formulation,  # type: ignore[arg-type]
                             speed_halfwidth_mps=speed_halfwidth_mps, avg_speed_halfwidth_mps=avg_speed_halfwidth_mps)

    def identifiable(self, status: np.ndarray, poor_fit: np.ndarray, identifiable: np.ndarray,
                     preview_ok: np.ndarray) -> tuple[np.ndarray, int]:
        # Only recovered lambdas are targets: the eco inverse fills every other window from its neighbours.
        recovered = status == InverseStatus.OK
        return recovered & ~poor_fit, int(np.sum(recovered & poor_fit & preview_ok))

    def targets(self, weight: np.ndarray, nominal_weight: float, rows: np.ndarray) -> np.ndarray:
        """lambda / lambda0(Vref) over its geometric mean on ``rows`` (the unit's dataset rows), held to the tuned
        band :data:`~ecocruise.control.TUNED_LAMBDA_RATIO_RANGE`."""
        lo, hi = TUNED_LAMBDA_RATIO_RANGE
        ratio = weight / nominal_weight
        level = float(np.exp(np.mean(np.log(ratio[rows])))) if rows.size else 1.0
        return np.clip(ratio / level, lo, hi)


_BY_NAME = {t.name: t for t in (FormulationTuning(), _EcoTuning())}


def tuning_of(formulation: MPCFormulation | str) -> FormulationTuning:
    """The tuning strategy of ``formulation`` (an :class:`~ecocruise.control.MPCFormulation` or the name a stored
    unit carries)."""
    name = formulation if isinstance(formulation, str) else formulation.name
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"no tuning for the formulation {name!r}; known: {sorted(_BY_NAME)}") from None
