"""The MPC controller composed of a formulation and a weight source: the shorthands are exactly compositions,
and each weight source gives the weight it promises."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ecocruise.control import (
    TUNED_LAMBDA_RATIO_RANGE,
    EcoATMPC,
    EcoFormulation,
    EcoLMPC,
    EcoPTMPC,
    EcoSettings,
    FixedWeight,
    MPCController,
    PaperFormulation,
    PredictedWeight,
    WeightSchedule,
    nominal_lambda_kg_s,
    simulate,
)
from ecocruise.model import FORD_ESCAPE_2015, builtin_road

P = FORD_ESCAPE_2015
ROAD = builtin_road("rp1").segment(0, 6000.0)


def _torques(ctrl) -> np.ndarray:  # noqa: ANN001
    return simulate(ROAD, ctrl, 30.0, eval_margin_m=2000.0).torque_request_nm


def test_the_eco_shorthands_are_compositions_bit_for_bit() -> None:
    lam = 1.1 * nominal_lambda_kg_s(30.0, P)
    pred = SimpleNamespace(n_preview=100, target="lambda_ratio", predict_one=lambda g, v: 1.05)
    pairs = [
        (EcoLMPC(lam, params=P), MPCController(EcoFormulation(), FixedWeight(lam), P)),
        (EcoPTMPC(np.full(ROAD.n_segments, lam), params=P),
         MPCController(EcoFormulation(), WeightSchedule(np.full(ROAD.n_segments, lam), TUNED_LAMBDA_RATIO_RANGE), P)),
        (EcoATMPC(pred, params=P),
         MPCController(EcoFormulation(), PredictedWeight(pred, True, TUNED_LAMBDA_RATIO_RANGE), P)),
    ]
    for short, composed in pairs:
        np.testing.assert_array_equal(_torques(short), _torques(composed))
    assert [s.name for s, _ in pairs] == [f"Eco-MPC(lambda={lam:g})", "PT-Eco-MPC", "AT-Eco-MPC"]


def test_a_formulation_name_is_parsed_once_into_its_object() -> None:
    ctrl = MPCController("eco", FixedWeight(None), P)
    assert isinstance(ctrl.formulation, EcoFormulation) and ctrl.name == "LMPC"
    assert isinstance(MPCController("paper", FixedWeight(0.003), P).formulation, PaperFormulation)
    with pytest.raises(ValueError, match="unknown MPC formulation"):
        MPCController("sport", FixedWeight(0.003), P)
    with pytest.raises(ValueError, match="WeightSource"):
        MPCController("eco", 0.003, P)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="VehicleParams"):
        MPCController("eco", FixedWeight(0.003), None)  # type: ignore[arg-type]


def test_the_tuned_band_holds_a_predicted_price_and_counts_it() -> None:
    lam0 = nominal_lambda_kg_s(30.0, P)
    far = SimpleNamespace(n_preview=100, target="lambda_ratio", predict_one=lambda g, v: 5.0)
    plain = EcoFormulation(EcoSettings(speed_feedback=False))  # no trim: the law uses the source's price as it is
    ctrl = MPCController(plain, PredictedWeight(far, relative=True, ratio_range=(0.8, 1.2)), P)
    res = simulate(ROAD, ctrl, 30.0, eval_margin_m=2000.0)
    assert ctrl.weights_bounded == res.gamma.size > 0  # every update was held to the band's top
    np.testing.assert_allclose(res.gamma, 1.2 * lam0, rtol=1e-15)
    free = MPCController(EcoFormulation(), PredictedWeight(far, relative=True), P)
    simulate(ROAD, free, 30.0, eval_margin_m=2000.0)
    assert free.weights_bounded == 0


def test_weight_sources_refuse_what_they_cannot_use() -> None:
    with pytest.raises(ValueError, match="finite number >= 0"):
        FixedWeight(-1.0)
    with pytest.raises(ValueError, match="1-D array"):
        WeightSchedule(np.array([0.1, np.nan]))
    with pytest.raises(ValueError, match="ratio_range"):
        WeightSchedule(np.ones(3), ratio_range=(1.2, 1.5))
    with pytest.raises(ValueError, match="trained to predict 'gamma'"):
        PredictedWeight(SimpleNamespace(n_preview=10, target="gamma", predict_one=None), relative=True)
    short = MPCController(EcoFormulation(), WeightSchedule(np.ones(5)), P)
    with pytest.raises(ValueError, match="5 weights but road"):
        short.reset(ROAD, 30.0)
