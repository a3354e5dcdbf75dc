"""AT-MPC in closed loop: small tuners trained in the test drive the paper LMPC and the eco MPC on rp1 and arp."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ecocruise.cli import main
from ecocruise.control import ATMPC, simulate
from ecocruise.model import FORD_ESCAPE_2015, builtin_road
from ecocruise.tuning import DatasetSpec, GammaTuner, TunerConfig, train_tuner

V_REF_MPS = 25.0


def _train_small(tmp_path_factory: pytest.TempPathFactory, formulation: str) -> tuple[GammaTuner, Path]:
    """The paper's architecture, trained briefly on 12 km of trp at three set points around V_REF_MPS."""
    spec = DatasetSpec(length_m=12_000.0, set_points_mps=(20.0, 25.0, 30.0), formulation=formulation)
    out = tmp_path_factory.mktemp(f"{formulation}_model")
    tuner, _, _ = train_tuner(spec, TunerConfig(max_epochs=8), out_dir=out, executor="serial", progress=False,
                              cache_dir=tmp_path_factory.mktemp(f"{formulation}_cache"), log=lambda m: None)
    return tuner, out


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> tuple[GammaTuner, Path]:
    """The paper formulation's gamma network."""
    return _train_small(tmp_path_factory, "paper")


def test_tuner_is_a_gamma_predictor(model: tuple[GammaTuner, Path]) -> None:
    tuner, _ = model
    assert tuner.n_preview == tuner.spec.n_preview == 100


@pytest.mark.parametrize("road_name", ["rp1", "arp"])
def test_atmpc_runs_and_uses_the_tuners_gamma(model: tuple[GammaTuner, Path], road_name: str) -> None:
    tuner, _ = model
    road = builtin_road(road_name)
    res = simulate(road, ATMPC(tuner, params=FORD_ESCAPE_2015), V_REF_MPS)
    m = res.metrics
    assert res.controller == "AT-MPC"
    assert m.solver_failures == 0
    assert np.all(np.isfinite(res.solve_ms)), "every step must solve a QP"
    assert np.all(np.isfinite(res.gamma)) and np.all(res.gamma >= 0)
    # gamma at segment k is the network's output for the preview starting at k (no off-by-one).
    for k in range(0, road.n_segments, 97):
        expected = tuner.predict_one(road.preview(k, tuner.n_preview).grade, V_REF_MPS)
        assert res.gamma[k] == pytest.approx(expected, rel=1e-9, abs=1e-15)
    # The step time (features + network + QP) is recorded, and covers the QP solve.
    assert np.all(res.compute_ms > 0) and np.isfinite(m.step_ms_median) and np.isfinite(m.step_ms_p99)
    assert np.all(res.compute_ms >= res.solve_ms)
    assert m.step_ms_median >= m.solve_ms_median
    # A working cruise controller: it holds the average speed and keeps the band. Measured +0.007 m/s on rp1,
    # +0.327 m/s on arp.
    assert m.avg_speed_mps == pytest.approx(V_REF_MPS, abs={"rp1": 0.025, "arp": 0.98}[road_name])
    assert m.speed_violation_max_mps < 0.015  # measured 0.0048 m/s on rp1, 0 on arp


def test_cli_simulate_atmpc_with_model(model: tuple[GammaTuner, Path], capsys: pytest.CaptureFixture[str]) -> None:
    _, out = model
    code = main(["simulate", "--road", "arp", "--v-ref", str(V_REF_MPS), "--controller", "atmpc", "--model",
                 str(out), "--formulation", "paper", "--json"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    payload = json.loads(stdout)
    assert payload["controller"] == "AT-MPC" and payload["solver_failures"] == 0
    assert payload["step_ms_median"] > 0


def test_cli_atmpc_outside_the_trained_range_needs_allow_extrapolation(model: tuple[GammaTuner, Path],
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    _, out = model  # trained on 20..30 m/s
    argv = ["simulate", "--road", "arp", "--v-ref", "33", "--controller", "atmpc", "--model", str(out),
            "--formulation", "paper", "--json"]
    code = main(argv)
    stdout, stderr = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1 and "outside the 20..30 m/s" in stderr and "--allow-extrapolation" in stderr
    assert main([*argv, "--allow-extrapolation"]) == 0
    assert json.loads(capsys.readouterr().out)["v_ref_mps"] == 33.0


# ---------------------------------------------------------------------------------------------------
# AT-Eco-MPC: the network predicts the relative price of time
# ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def eco_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[GammaTuner, Path]:
    """The eco formulation's network of the relative price of time."""
    return _train_small(tmp_path_factory, "eco")


def test_at_eco_mpc_prices_time_by_the_network_and_holds_the_speed(eco_model: tuple[GammaTuner, Path]) -> None:
    from ecocruise.control import TUNED_LAMBDA_RATIO_RANGE, EcoATMPC, nominal_lambda_kg_s

    tuner, _ = eco_model
    road = builtin_road("arp")
    ctrl = EcoATMPC(tuner, speed_feedback=False, params=FORD_ESCAPE_2015)
    res = simulate(road, ctrl, V_REF_MPS)
    lam0 = nominal_lambda_kg_s(V_REF_MPS, FORD_ESCAPE_2015)
    lo, hi = TUNED_LAMBDA_RATIO_RANGE
    # Without the trim, lambda at segment k is lambda0 times the network's ratio there, held to the band.
    for k in range(0, road.n_segments, 89):
        ratio = tuner.predict_one(road.preview(k, tuner.n_preview).grade, V_REF_MPS)
        assert res.gamma[k] == pytest.approx(lam0 * min(max(ratio, lo), hi), rel=1e-9)
    assert res.metrics.solver_failures == 0 and ctrl.coast_entries > 0
    held = simulate(road, EcoATMPC(tuner, params=FORD_ESCAPE_2015), V_REF_MPS)
    assert held.metrics.avg_speed_mps == pytest.approx(V_REF_MPS, abs=0.1)
    assert held.metrics.solver_failures == 0


def test_cli_simulate_at_eco_mpc_is_the_default(eco_model: tuple[GammaTuner, Path],
                                               model: tuple[GammaTuner, Path],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    _, out = eco_model
    code = main(["simulate", "--road", "arp", "--v-ref", str(V_REF_MPS), "--controller", "atmpc", "--model",
                 str(out), "--json"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    payload = json.loads(stdout)
    assert payload["controller"] == "AT-Eco-MPC" and payload["coast_entries"] > 0
    assert abs(payload["avg_speed_mps"] - V_REF_MPS) < 0.1
    # A paper (gamma) network is refused by the eco controller, in one line.
    code = main(["simulate", "--road", "arp", "--v-ref", str(V_REF_MPS), "--controller", "atmpc", "--model",
                 str(model[1]), "--json"])
    stdout, stderr = capsys.readouterr()
    assert code == 2 and stdout == "" and stderr.count("\n") == 1 and "gamma" in stderr
