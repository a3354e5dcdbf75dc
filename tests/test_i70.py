"""A real mountain highway (I-70 Golden -> Vail, grades -8..+7 %): every controller completes and downshifts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ecocruise.control import LMPC, PI, PTMPC, DPReplay, simulate
from ecocruise.model import FORD_ESCAPE_2015, load_road
from ecocruise.optimal import DPBounds, solve_dp
from ecocruise.plant import PlantParams
from ecocruise.tuning import pretuned_gamma

I70 = Path(__file__).resolve().parents[2] / "shared" / "roads" / "i70_golden_to_vail.csv"
pytestmark = pytest.mark.skipif(not I70.is_file(), reason="../shared/roads is absent (a user's clone)")

V_REF = 25.0
#: The plant of the paper's vehicle (the DP replay carries none).
PLANT = PlantParams(vehicle=FORD_ESCAPE_2015)


def _bounds() -> DPBounds:
    # 7 % climbs need ~310 Nm of 6th-gear-equivalent torque at 25 m/s: the plant delivers it in a lower gear, so
    # the DP gets the torque of 4th gear and a wide speed band to stay feasible on this road.
    return DPBounds.around(V_REF, speed_halfwidth_mps=10.0, avg_speed_halfwidth_mps=8.0, torque_max_nm=480.0)


def _check(res) -> None:  # noqa: ANN001
    assert res.metrics.distance_m > 0 and np.all(np.isfinite(res.v_mps))
    assert res.v_mps.min() > 5.0
    assert res.gear.min() <= 5  # downshifted on the climbs
    assert res.metrics.gear_shifts >= 2
    assert abs(res.metrics.energy_residual_rel) < 1e-3


@pytest.fixture(scope="module")
def climb():
    """The first 40 km: Golden up the Front Range, the steepest grades of the road."""
    return load_road(I70).segment(0.0, 40_000.0, name="i70_climb")


def _ptmpc(road):  # noqa: ANN001, ANN202
    pre = pretuned_gamma(road, V_REF, FORD_ESCAPE_2015, dp_bounds=_bounds())
    return PTMPC(pre.inverse.gamma, params=FORD_ESCAPE_2015)


@pytest.mark.parametrize("make", [lambda r: PI(params=FORD_ESCAPE_2015), lambda r: LMPC(0.003, params=FORD_ESCAPE_2015),
                                  lambda r: DPReplay(solve_dp(r, V_REF, FORD_ESCAPE_2015, bounds=_bounds()).torque_nm),
                                  _ptmpc],
                         ids=["pi", "lmpc", "dp", "ptmpc"])
def test_controllers_complete_the_climb(climb, make):
    _check(simulate(climb, make(climb), V_REF, plant_params=PLANT))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pi", "lmpc", "dp"])
def test_controllers_complete_whole_i70(kind):
    road = load_road(I70)
    ctrl = {"pi": PI(params=FORD_ESCAPE_2015), "lmpc": LMPC(0.003, params=FORD_ESCAPE_2015)}.get(kind) \
        or DPReplay(solve_dp(road, V_REF, FORD_ESCAPE_2015, bounds=_bounds()).torque_nm)
    _check(simulate(road, ctrl, V_REF, plant_params=PLANT))


@pytest.mark.slow
@pytest.mark.parametrize("vehicle", ["paper-escape", "crossover-1p4t"])
def test_the_eco_mpc_holds_the_set_speed_on_the_climb(climb, vehicle):
    """A cruise control holds the set speed on average, on a mountain road too: the Eco-MPC with its speed
    feedback averages within 0.1 m/s of Vref on the climb at every set point from 20 to 32 m/s."""
    from ecocruise.control import EcoLMPC
    from ecocruise.model import builtin_vehicle

    params = builtin_vehicle(vehicle)
    for v_ref in (20.0, 22.0, 24.0, 26.0, 28.0, 30.0, 32.0):
        res = simulate(climb, EcoLMPC(params=params), v_ref)
        assert res.metrics.avg_speed_mps == pytest.approx(v_ref, abs=0.1), v_ref
        assert res.metrics.solver_failures == 0
