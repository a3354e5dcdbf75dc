"""The pre-tuned weight of a formulation: the inverse optimization of the DP optimum, dispatched on the
formulation object (the paper's gamma(k), or the eco MPC's price of time lambda(k)).

It sits above both inverse optimizations, which know nothing of each other's formulation.
"""

from __future__ import annotations

from ..control import EcoFormulation, MPCConfig, PaperFormulation, make_formulation
from ..model import Road, VehicleParams
from ..optimal import DPBounds, DPGrid, DPSolution
from ._inverse import InverseConfig, pretuned_gamma
from ._inverse_eco import EcoInverseConfig, pretuned_lambda

__all__ = ["pretuned_weight"]


def pretuned_weight(road: Road, v_ref_mps: float, params: VehicleParams,
                    mpc_config: MPCConfig | None = None, formulation: object = None, dp: DPSolution | None = None,
                    dp_bounds: DPBounds | None = None, dp_grid: DPGrid | None = None, inverse_config: object = None,
                    dp_method: str = "lagrange"):  # noqa: ANN201 - PretunedGamma | PretunedLambda
    """The pre-tuned weight of ``formulation``'s MPC: :func:`pretuned_gamma` or the eco ``pretuned_lambda``.

    Parameters
    ----------
    formulation : "paper" (None) or a :class:`~ecocruise.control.PaperFormulation`: gamma(k) of eq. 10-14;
        "eco" or an :class:`~ecocruise.control.EcoFormulation`: the price of time lambda(k) [kg/s] of the eco QP
        (:func:`ecocruise.tuning.pretuned_lambda`)
    inverse_config : :class:`InverseConfig` (paper) or :class:`ecocruise.tuning.EcoInverseConfig` (eco)
    other parameters : as :func:`pretuned_gamma`

    Returns
    -------
    PretunedGamma or PretunedLambda
        Both carry ``dp`` and ``inverse``; ``inverse.weight`` is the weight per segment that the formulation's
        PT-MPC takes and ``inverse.weight_name`` the formulation's ``weight_name``.
    """
    form = make_formulation(formulation)
    kwargs = dict(dp=dp, dp_bounds=dp_bounds, dp_grid=dp_grid, inverse_config=inverse_config, dp_method=dp_method)
    if isinstance(form, PaperFormulation):
        if inverse_config is not None and not isinstance(inverse_config, InverseConfig):
            raise ValueError(f"the paper formulation needs an InverseConfig, got {type(inverse_config).__name__}")
        return pretuned_gamma(road, v_ref_mps, params, mpc_config, **kwargs)
    if isinstance(form, EcoFormulation):
        if inverse_config is not None and not isinstance(inverse_config, EcoInverseConfig):
            raise ValueError(f"the eco formulation needs an EcoInverseConfig, got {type(inverse_config).__name__}")
        return pretuned_lambda(road, v_ref_mps, params, mpc_config, form, **kwargs)
    raise ValueError(f"no inverse optimization for the formulation {getattr(form, 'name', form)!r}")
