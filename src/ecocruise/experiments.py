"""The paper's experiments: building controllers from the offline pipeline, gamma sweeps, the DP frontier.

This is the layer that chains the modules (DP -> inverse optimization -> PT-MPC; tuner -> AT-MPC) so that the
CLI and the report never compute anything of their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import ATMPC, LMPC, PI, PTMPC, Controller, DPReplay
from .dp import DPBounds, DPGrid, DPSolution, solve_dp
from .inverse import InverseConfig, InverseResult, inverse_gamma, kkt_structure
from .mpc import LinearMPC, MPCConfig
from .road import Road
from .vehicle import FORD_ESCAPE_2015, VehicleParams

__all__ = ["CONTROLLER_KINDS", "PretunedGamma", "pretuned_gamma", "make_controller"]

#: Controller names accepted by :func:`make_controller` and the CLI.
CONTROLLER_KINDS = ("pi", "lmpc", "dp", "ptmpc", "atmpc")


@dataclass(frozen=True)
class PretunedGamma:
    """The DP optimum of a road and the gamma(k) recovered from it by inverse optimization."""

    dp: DPSolution
    inverse: InverseResult


def pretuned_gamma(road: Road, v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
                   mpc_config: MPCConfig | None = None, dp: DPSolution | None = None,
                   dp_bounds: DPBounds | None = None, dp_grid: DPGrid | None = None,
                   inverse_config: InverseConfig | None = None) -> PretunedGamma:
    """DP on ``road`` at ``v_ref_mps`` (unless given), then gamma(k) by inverse optimization (paper section 5).

    The KKT structure is that of the LMPC built with ``mpc_config``, i.e. exactly the controller that will
    use the gammas (PT-MPC) or learn from them (the tuner).
    """
    cfg = mpc_config if mpc_config is not None else MPCConfig()
    sol = dp if dp is not None else solve_dp(road, v_ref_mps, params, bounds=dp_bounds, grid=dp_grid)
    kkt = kkt_structure(LinearMPC(params, v_ref_mps, cfg))
    inv = inverse_gamma(kkt, sol.v_mps, sol.torque_nm, ds_m=road.ds_m, road_name=road.name, config=inverse_config)
    return PretunedGamma(dp=sol, inverse=inv)


def make_controller(kind: str, road: Road, v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
                    gamma: float = 0.003, mpc_config: MPCConfig | None = None,
                    pretuned: PretunedGamma | None = None, tuner=None) -> Controller:  # noqa: ANN001
    """Build a controller by name (see :data:`CONTROLLER_KINDS`).

    Parameters
    ----------
    kind : "pi", "lmpc" (fixed ``gamma``), "dp" (DP replay), "ptmpc" (gamma from inverse optimization of the
        DP of this road), "atmpc" (gamma from ``tuner``, a :class:`~ecocruise.tuner.GammaTuner`)
    road, v_ref_mps : road and set point [m/s]
    gamma : the LMPC's fixed weight
    pretuned : DP + inverse result to reuse for "dp" and "ptmpc" (computed if None)
    """
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {kind!r}; choose from {', '.join(CONTROLLER_KINDS)}")
    if kind == "pi":
        return PI(params=params)
    if kind == "lmpc":
        return LMPC(gamma, params=params, config=mpc_config)
    if kind == "atmpc":
        if tuner is None:
            raise ValueError("AT-MPC needs a trained tuner (see 'ecocruise train')")
        return ATMPC(tuner, params=params, config=mpc_config)
    if kind == "dp":
        sol = pretuned.dp if pretuned is not None else solve_dp(road, v_ref_mps, params)
        return DPReplay(sol.torque_nm)
    pre = pretuned if pretuned is not None else pretuned_gamma(road, v_ref_mps, params, mpc_config)
    return PTMPC(np.asarray(pre.inverse.gamma), params=params, config=mpc_config)
