"""reproduce: the frontier gap, the claims, the evaluation grid, and a tiny end-to-end run through the API and CLI."""

from __future__ import annotations

import base64
import csv
import dataclasses
import html
import json
import math
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ecocruise.cli import main
from ecocruise.evaluation import (
    FULL_RUN_COMMAND,
    OUTPUT_FILES,
    PARTIAL_DIRNAME,
    QUICK_DECIDES,
    QUICK_ROAD_LENGTH_M,
    RESULT_COLUMNS,
    ClaimCriteria,
    ControllerRun,
    FrontierGap,
    ReproduceConfig,
    RoadExperiment,
    StepTiming,
    evaluate_claims,
    frontier_gap,
    gamma_sweep,
    reproduce,
    saving_pct,
)
from ecocruise.evaluation import _experiments as ex
from ecocruise.model import Road, builtin_road

# ---------------------------------------------------------------------------------------------------
# The gap metric, by hand
# ---------------------------------------------------------------------------------------------------

FR_V = np.array([29.0, 30.0, 31.0])
FR_F = np.array([1.0, 1.1, 1.3])


def test_gap_interpolates_between_frontier_points():
    g = frontier_gap(FR_V, FR_F, 29.5, 1.1)
    assert g.frontier_fuel_kg == pytest.approx(1.05, abs=1e-12)
    assert g.gap_pct == pytest.approx(100 * 0.05 / 1.05, abs=1e-10)  # 4.7619 %
    assert not g.extrapolated
    assert frontier_gap(FR_V, FR_F, 30.5, 1.2).gap_pct == pytest.approx(0.0, abs=1e-10)
    assert frontier_gap(FR_V, FR_F, 31.0, 1.3).extrapolated is False  # the end point is inside


def test_gap_extrapolates_from_the_two_nearest_points_and_flags_it():
    above = frontier_gap(FR_V, FR_F, 31.5, 1.33)  # slope 0.2 kg per m/s -> F = 1.4
    assert above.frontier_fuel_kg == pytest.approx(1.4, abs=1e-12)
    assert above.gap_pct == pytest.approx(-5.0, abs=1e-10)
    assert above.extrapolated
    below = frontier_gap(FR_V, FR_F, 28.5, 0.95)  # slope 0.1 -> F = 0.95
    assert below.frontier_fuel_kg == pytest.approx(0.95, abs=1e-12)
    assert below.gap_pct == pytest.approx(0.0, abs=1e-10)
    assert below.extrapolated


def test_gap_sorts_points_and_lifts_a_dip_to_the_running_maximum():
    # Unsorted, and the fastest point burns less than the middle one (grid noise): lifted to 1.1.
    g = frontier_gap([30.0, 29.0, 31.0], [1.1, 1.0, 1.05], 30.5, 1.1)
    assert g.frontier_fuel_kg == pytest.approx(1.1, abs=1e-12)
    assert g.gap_pct == pytest.approx(0.0, abs=1e-10)


def test_gap_rejects_a_degenerate_frontier_and_passes_nan_through():
    with pytest.raises(ValueError, match="at least two"):
        frontier_gap([30.0], [1.0], 30.0, 1.0)
    # Two optima at one speed (a climb caps the speed) are one point: no frontier to interpolate, a nan gap.
    assert math.isnan(frontier_gap([30.0, 30.0], [1.0, 1.1], 30.0, 1.0).gap_pct)
    assert math.isnan(frontier_gap(FR_V, FR_F, math.nan, 1.0).gap_pct)


def test_saving_against_pi():
    assert saving_pct(1.0, 0.96) == pytest.approx(4.0, abs=1e-12)
    assert saving_pct(2.0, 2.1) == pytest.approx(-5.0, abs=1e-12)


def test_gamma_sweep_spans_the_percentiles_of_the_nonzero_gammas():
    g = np.concatenate([np.zeros(50), np.geomspace(1e-4, 1e-2, 101)])
    inv = SimpleNamespace(gamma=np.append(g, 5.0), valid=np.append(np.ones(g.size, bool), False))
    sweep = gamma_sweep(inv, 8)
    nz = g[g > 0]
    assert sweep.size == 8
    assert sweep[0] == pytest.approx(np.percentile(nz, 5), rel=1e-12)
    assert sweep[-1] == pytest.approx(np.percentile(nz, 95), rel=1e-12)  # the invalid 5.0 is ignored
    assert np.allclose(np.diff(np.log(sweep)), np.log(sweep[1] / sweep[0]), rtol=1e-9)
    none = gamma_sweep(SimpleNamespace(gamma=np.zeros(10), valid=np.ones(10, bool)), 3)
    assert none == pytest.approx([3e-4, 3e-3, 3e-2], rel=1e-12)
    with pytest.raises(ValueError):
        gamma_sweep(inv, 0)


def test_config_validation():
    with pytest.raises(ValueError, match="n_gammas"):
        ReproduceConfig(n_gammas=0)
    with pytest.raises(ValueError, match="frontier_halfwidth"):
        ReproduceConfig(frontier_halfwidth_mps=1.6)
    with pytest.raises(ValueError, match="road_length_m"):
        ReproduceConfig(road_length_m=2000.0)
    with pytest.raises(ValueError, match="dp_vs_pi"):
        ClaimCriteria(dp_vs_pi_pct=(6.0, 2.0))
    q = ReproduceConfig.quick_run()
    assert q.quick and q.n_gammas == 4 and q.road_length_m == QUICK_ROAD_LENGTH_M


# ---------------------------------------------------------------------------------------------------
# The claims, on hand-made results
# ---------------------------------------------------------------------------------------------------

def _run(road: str, label: str, kind: str, gap: float, saving: float = 0.0, gamma: float = math.nan,
         step_ms: float = 0.5) -> ControllerRun:
    metrics = SimpleNamespace(step_ms_median=step_ms, solve_ms_median=step_ms / 2)
    return ControllerRun(road=road, label=label, kind=kind, gamma=gamma, sim=SimpleNamespace(metrics=metrics),
                         gap=FrontierGap(gap, 1.0, False), saving_vs_pi_pct=0.0, saving_vs_pi_equal_speed_pct=saving,
                         v_ref_mps=30.0)


def _experiment(name: str, dp_saving: float, at_gap: float, pt_gap: float, lmpc_gaps: list[float],
                gammas=(1e-3, 1e-2), step_ms: float = 0.5) -> RoadExperiment:
    runs = [_run(name, "PI", "pi", 2.0), _run(name, "DP", "dp", 0.0, saving=dp_saving)]
    runs += [_run(name, f"LMPC({g})", "lmpc", gp, gamma=g, saving=2.0 - gp)
             for g, gp in zip(gammas, lmpc_gaps, strict=True)]
    runs += [_run(name, "PT-MPC", "ptmpc", pt_gap), _run(name, "AT-MPC", "atmpc", at_gap, step_ms=step_ms)]
    road = Road(name=name, ds_m=30.0, grade=np.zeros(10))
    return RoadExperiment(road=road, v_ref_mps=30.0, evaluated=road, frontier=None, pretuned=None,
                          gammas=np.array(gammas), predicted_gamma=np.zeros(10), runs=tuple(runs), timings_s={})


def test_claims_held_on_results_that_match_the_paper():
    roads = (_experiment("a", 4.0, 1.0, 0.5, [0.0, 2.0]), _experiment("b", 4.0, 0.3, 0.2, [2.0, 0.0]))
    claims = {c.key: c for c in evaluate_claims(roads)}
    assert claims["dp_vs_pi"].value == pytest.approx(4.0, abs=1e-9) and claims["dp_vs_pi"].held
    assert claims["atmpc_close"].value == pytest.approx(0.5, abs=1e-9) and claims["atmpc_close"].held
    # Each gamma is 2 pp above the best on one road (only the swept values are candidates).
    assert claims["no_single_gamma"].value == pytest.approx(2.0, abs=1e-9) and claims["no_single_gamma"].held
    assert claims["step_time"].value == pytest.approx(0.5) and claims["step_time"].held


def test_claims_not_held_on_results_that_contradict_the_paper():
    roads = (_experiment("a", 1.0, 2.5, 0.5, [0.0, 2.0], step_ms=9.0),
             _experiment("b", 1.0, 0.3, 0.2, [0.3, 0.0]))
    claims = {c.key: c for c in evaluate_claims(roads)}
    assert claims["dp_vs_pi"].value == pytest.approx(1.0, abs=1e-9) and claims["dp_vs_pi"].held is False
    assert claims["atmpc_close"].held is False  # |gap_AT| 2.5 % > 2 % and 2.0 pp from PT-MPC on road a
    # The verdict names the parts of the criterion that decided it.
    measured = claims["atmpc_close"].measured
    assert "because |AT - PT|" in measured and "because |gap_AT|" in measured
    # gamma 1e-3 is best on road a and only 0.3 pp above road b's best: good enough on both.
    assert claims["no_single_gamma"].value == pytest.approx(0.3, abs=1e-9)
    assert claims["no_single_gamma"].held is False
    assert claims["step_time"].held is False


def test_no_single_gamma_without_overlapping_sweeps_compares_the_best_gammas():
    roads = (_experiment("a", 4.0, 1.0, 0.5, [0.0, 2.0], gammas=(1e-4, 1e-3)),
             _experiment("b", 4.0, 1.0, 0.5, [2.0, 0.0], gammas=(1e-2, 1e-1)))
    claim = {c.key: c for c in evaluate_claims(roads)}["no_single_gamma"]
    assert claim.held is True and math.isnan(claim.value) and "do not overlap" in claim.measured


# ---------------------------------------------------------------------------------------------------
# A tiny end-to-end run (two 6-km roads, rp1 also at 25 m/s, two gammas, a 16-unit network on 12 km of trp)
# ---------------------------------------------------------------------------------------------------

def _fastsim_available() -> bool:
    import importlib.util

    from ecocruise.interop import default_vehicle_path

    return importlib.util.find_spec("fastsim") is not None and default_vehicle_path() is not None


def fastsim_crosschecks(roads, say):  # noqa: ANN001, ANN201 - the runner, imported where the extra is
    from ecocruise.interop import fastsim_crosschecks as run

    return run(roads, say)


def _tiny_config(model_dir: Path) -> ReproduceConfig:
    from ecocruise.tuning import DatasetSpec, TunerConfig

    return ReproduceConfig(n_gammas=2, n_frontier=5, road_length_m=6000.0, model_dir=str(model_dir),
                           crosscheck="fastsim" if _fastsim_available() else None,
                           eco_lambda_factors=(0.985, 1.0, 1.03),
                           dataset_spec=DatasetSpec(length_m=12000.0, set_points_mps=(25.0, 30.0)),
                           tuner_config=TunerConfig(hidden_layers=(16,), max_epochs=3), dataset_executor="serial",
                           set_points_mps=(25.0,), pi_line_offsets_mps=(-1.0, -0.5, 0.0, 0.5, 1.0), traffic=True)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("reproduce")
    mp = pytest.MonkeyPatch()
    mp.setenv("ECOCRUISE_CACHE", str(root / "cache"))
    try:
        cfg = _tiny_config(root / "model")
        lines: list[str] = []
        res = reproduce(root / "out", roads=[(builtin_road("rp1"), 30.0), (builtin_road("arp"), 25.0)],
                        config=cfg, progress=False, log=lines.append,
                        crosscheck=fastsim_crosschecks if cfg.crosscheck else None)
        yield SimpleNamespace(result=res, out=root / "out", root=root, config=cfg, lines=lines)
    finally:
        mp.undo()


def test_every_output_is_written(tiny):
    for name in OUTPUT_FILES.values():
        p = tiny.out / name
        assert p.is_file() and p.stat().st_size > 0, name
    for name in ("fig1_fuel_economy.png", "fig2_trajectories.png", "fig3_gamma.png", "fig4_network.png",
                 "fig5_savings_vs_set_point.png"):
        assert (tiny.out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tiny.out.glob(".*.tmp*")), "temporary files left behind"
    log = (tiny.out / "run.log").read_text()
    assert "reproduce done" in log and "network (paper): training" in log and "network (eco): training" in log
    assert any("reproduce done" in m for m in tiny.lines)


def test_traffic_scenarios_are_run_written_and_decided(tiny):
    """Each road's own case behind each built-in lead: the ACC, the Eco-MPC and the AT-Eco-MPC."""
    import csv

    rows = list(csv.DictReader((tiny.out / "traffic.csv").open()))
    assert len(rows) == 2 * 4 * 3 + 2  # and the clairvoyant DP's replay behind the PI-cruise lead on each road
    assert {r["lead"] for r in rows} == {"pi-cruise", "hard-brake", "hwfet", "cut-in"}
    assert {r["controller"] for r in rows} == {"ACC", "Eco-MPC", "AT-Eco-MPC", "DP replay (known lead)"}
    assert all(int(r["violations"]) == 0 for r in rows)
    assert (tiny.out / "fig6_traffic.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    claims = {c.key: c for c in tiny.result.claims}
    assert claims["traffic_safe"].held is True  # a full (not quick) configuration decides them
    assert claims["traffic_gap"].held is not None and claims["traffic_saving"].held is not None
    assert claims["traffic_step"].held is True
    assert claims["limits_respected"].held is True and claims["limits_saving"].held is not None
    assert claims["limits_holds_speed"].held is not None
    limits = list(csv.DictReader((tiny.out / "speed_limits.csv").open()))
    assert len(limits) == 2 * (5 + 2)  # the PI line's five points, the Eco-MPC and the AT-Eco-MPC per road
    assert "Traffic:" in (tiny.out / "report.html").read_text()
    d = json.loads((tiny.out / "results.json").read_text())
    assert d["settings"]["traffic"] is True and len(d["traffic"]["runs"]) == len(rows)


def test_results_json_schema(tiny):
    d = json.loads((tiny.out / "results.json").read_text())  # strict JSON: NaN would not parse as null
    assert set(d) == {"settings", "results", "roads", "network", "networks", "crosscheck", "claims", "timings_s",
                      "step_timings", "traffic", "files"}
    # Every case's AT-Eco-MPC timed alone after the grid, repeating the grid's run (ecocruise.evaluation).
    assert set(d["step_timings"]) == {"rp1@30", "rp1@25", "arp@25"}
    for key, t in d["step_timings"].items():
        assert t["key"] == key and t["label"] == "AT-Eco-MPC" and t["identical"] is True
        assert 0 < t["solve_ms_median"] < t["step_ms_median"] <= t["step_ms_p99"]
        row = next(r for r in d["results"] if f"{r['road']}@{r['v_ref_mps']:g}" == key
                   and r["controller"] == "AT-Eco-MPC")
        assert t["grid_step_ms_median"] == row["step_ms_median"]
    assert "timed alone" in next(c for c in d["claims"] if c["key"] == "eco_step_time")["criterion"]
    rows = d["results"]
    labels = ["PI", "DP", "LMPC", "LMPC", "PT-MPC", "AT-MPC", "Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC", "Eco-LMPC",
              "Eco-LMPC", "Eco-LMPC"]
    assert len(rows) == 3 * len(labels)  # rp1 at 30 and 25 m/s, arp at 25 m/s
    for row in rows:
        assert tuple(row) == RESULT_COLUMNS
        assert isinstance(row["road"], str) and isinstance(row["controller"], str)
        for k in ("gap_extrapolated", "pi_line_extrapolated", "below_plant_frontier"):
            assert isinstance(row[k], bool)
        for k in ("gear_shifts", "solver_fallbacks", "solver_failures", "coast_entries"):
            assert isinstance(row[k], int) and row[k] >= 0
        assert row["formulation"] == {"pi": "", "dp": "", "lmpc": "paper", "ptmpc": "paper", "atmpc": "paper",
                                      "eco": "eco", "eco_lmpc": "eco", "eco_ptmpc": "eco",
                                      "eco_atmpc": "eco"}[row["kind"]]
        assert (row["coast_entries"] > 0) <= (row["formulation"] == "eco")  # only the eco MPC has a coast rule
        for k in ("distance_m", "time_s", "avg_speed_mps", "fuel_kg", "fuel_l_per_100km", "mpg", "fuel_ke_kg",
                  "ke_correction_kg", "v_end_mps", "gap_to_dp_frontier_pct", "gap_to_plant_frontier_pct",
                  "saving_vs_pi_pct", "saving_vs_pi_equal_speed_pct", "avg_speed_diff_to_pi_mps"):
            assert isinstance(row[k], float), (row["controller"], k)
        assert row["fuel_ke_kg"] == pytest.approx(row["fuel_kg"] + row["ke_correction_kg"], rel=1e-12)
        assert row["error"] is None
        assert (row["solve_ms_median"] is None) == (row["kind"] in ("pi", "dp"))
    assert [r["controller"].split("(")[0] for r in rows[:12]] == labels
    assert [(r["road"], r["v_ref_mps"]) for r in rows[::12]] == [("rp1", 30.0), ("rp1", 25.0), ("arp", 25.0)]
    assert any(r["coast_entries"] > 0 for r in rows if r["controller"] == "Eco-MPC")
    assert all(r["distance_m"] == pytest.approx(3000.0) for r in rows)  # 6 km minus the 3-km margin
    assert all(r["saving_vs_pi_pct"] == 0.0 for r in rows if r["kind"] == "pi")
    net = d["network"]
    for k in ("test_mse", "test_mae", "test_mse_scaled", "test_mae_scaled"):
        assert isinstance(net[k], float) and net[k] >= 0
    assert net["source"] == "trained" and isinstance(net["n_test"], int) and net["n_test"] > 0
    assert net["formulation"] == "paper" and net["target"] == "gamma"
    assert set(d["networks"]) == {"paper", "eco"} and d["networks"]["paper"] == net
    eco_net = d["networks"]["eco"]
    assert eco_net["target"] == "lambda_ratio" and eco_net["source"] == "trained" and eco_net["n_test"] > 0
    assert eco_net["model_dir"] == net["model_dir"] + "-eco"
    assert [c["key"] for c in d["claims"]] == ["dp_vs_pi", "atmpc_close", "no_single_gamma", "step_time",
                                               "eco_holds_speed", "eco_vs_pi", "eco_captures_dp", "no_single_lambda",
                                               "eco_step_time", "traffic_safe", "traffic_gap", "traffic_saving",
                                               "traffic_step", "limits_holds_speed", "limits_respected",
                                               "limits_saving"]
    criteria = d["settings"]["criteria"]
    assert d["settings"]["pi_brake_offset_mps"] == 0.0  # the car's PI brakes at Vref
    for c in d["claims"]:
        # Every claim is decided on the tiny run (None would mean it could not be evaluated).
        assert isinstance(c["held"], bool) and isinstance(c["criterion"], str) and c["measured"], c["key"]
        assert isinstance(c["value"], float) and math.isfinite(c["value"]), c["key"]
    claims = {c["key"]: c for c in d["claims"]}
    # The verdicts follow from the rows: the mean DP replay saving on the primary roads (measured 2.91 %) ...
    primary = {r["key"] for r in d["roads"] if r["primary"]}
    dp_savings = [r["saving_vs_pi_equal_speed_pct"] for r in rows
                  if r["kind"] == "dp" and f"{r['road']}@{r['v_ref_mps']:g}" in primary]
    lo, hi = criteria["dp_vs_pi_pct"]
    assert claims["dp_vs_pi"]["value"] == pytest.approx(float(np.mean(dp_savings)), abs=1e-12)
    assert claims["dp_vs_pi"]["held"] is (lo <= claims["dp_vs_pi"]["value"] <= hi)
    # ... and the largest |avg - Vref| of the eco runs with the average-speed feedback (measured 0.916 m/s).
    worst = max(abs(r["avg_speed_mps"] - r["v_ref_mps"]) for r in rows
                if r["controller"] in ("Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC"))
    assert claims["eco_holds_speed"]["value"] == pytest.approx(worst, abs=1e-12)
    assert claims["eco_holds_speed"]["held"] is (worst <= criteria["speed_tolerance_mps"])
    for k in ("network_s", "grid_s", "road_rp1@30_s", "road_rp1@25_s", "road_arp@25_s", "figures_s", "report_s",
              "total_s"):
        assert isinstance(d["timings_s"][k], float) and d["timings_s"][k] >= 0
    assert [(r["key"], r["primary"]) for r in d["roads"]] == [("rp1@30", True), ("rp1@25", False), ("arp@25", True)]
    for road in d["roads"]:
        assert len(road["frontier"]) == 5 and len(road["gammas"]) == 2
        assert road["evaluated_m"] == pytest.approx(3000.0)
        assert road["pi_line"]["monotone"] is True and len(road["pi_line"]["set_points_mps"]) == 5


def test_the_claims_use_the_roads_own_set_points(tiny):
    paper = {"dp_vs_pi", "atmpc_close", "no_single_gamma", "step_time"}
    measured = " ".join(c.measured for c in tiny.result.claims if c.key in paper)
    assert "rp1@30" in measured and "arp@25" in measured and "rp1@25" not in measured
    # The eco formulation's goals hold on every road and set point.
    speed = next(c for c in tiny.result.claims if c.key == "no_single_lambda")
    assert "(of 3)" in speed.measured


def test_pi_is_on_its_own_line(tiny):
    for e in tiny.result.roads:
        line = e.pi_line
        assert line.is_monotone()
        assert line.residual_rms_pct < 0.03  # measured 0.0100 % at most (rp1@30)
        assert line.residual_max_pct < 0.05  # measured 0.0159 % at most (rp1@30)
        # PI itself is one of the line's points: its equal-speed saving is the fit's residual there.
        assert abs(e.run("PI").saving_vs_pi_equal_speed_pct) < 0.007  # measured 0.0022 % at most (rp1@30)
        assert e.run("PI").avg_speed_diff_to_pi_mps == 0.0
        # PI holds its set point on average: measured -0.008 (rp1@30), -0.009 (rp1@25), +0.031 m/s (arp@25).
        assert e.run("PI").metrics.avg_speed_mps == pytest.approx(e.v_ref_mps, abs=0.1)


def test_the_tiny_run_is_physical(tiny):
    """The physics of the tiny run, not only its schema: the DP is the optimum the MPCs approach, the eco runs
    cruise where the DP does, and the kinetic-energy correction bills the change of kinetic energy."""
    from ecocruise.model import FORD_ESCAPE_2015

    mass = FORD_ESCAPE_2015.powertrain.mass_kg  # the effective mass in 6th gear, 2000 kg
    for e in tiny.result.roads:
        runs = {r.label: r for r in e.runs}
        assert all(r.metrics is not None and r.error is None for r in runs.values()), e.key
        dp = e.run("DP")
        # The DP replay saves against PI at equal speed: measured +3.88 (rp1@30), +7.40 (rp1@25), +1.95 % (arp@25).
        assert dp.saving_vs_pi_equal_speed_pct > 0.65, e.key
        # The DP is the optimum: no MPC saves much more at equal speed. Measured worst margin (DP minus the
        # best MPC): -0.21 pp (rp1@30, LMPC), -0.69 pp (rp1@25, LMPC gamma=0.0195), +0.10 pp (arp@25, AT-MPC);
        # the replay is open loop on the plant and the PI line is extrapolated, so the DP can trail a little.
        for label, r in runs.items():
            if r.kind in ("pi", "dp"):
                continue
            margin = dp.saving_vs_pi_equal_speed_pct - r.saving_vs_pi_equal_speed_pct
            assert margin > -2.1, (e.key, label, margin)
        # The eco runs with the average-speed feedback cruise at the DP's average speed on the evaluated
        # stretch (which on rp1 lies about 0.9 m/s above Vref: measured DP replay 30.91 and 25.89 m/s, arp
        # 24.92 m/s). Measured largest |eco - DP|: 0.186 (rp1@30), 0.139 (rp1@25), 0.117 m/s (arp@25).
        for label in ("Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC"):
            avg = runs[label].metrics.avg_speed_mps
            assert avg == pytest.approx(dp.metrics.avg_speed_mps, abs=0.55), (e.key, label)
            # ... and inside the band around Vref (measured 0.916 m/s at most, rp1@30 AT-Eco-MPC).
            assert abs(avg - e.v_ref_mps) < 1.5, (e.key, label)
        for label, r in runs.items():
            m = r.metrics
            # The run starts at Vref; the KE correction bills its change of kinetic energy m V^2 / 2 at the
            # marginal fuel per joule k, and fuel_ke = fuel + correction (measured to 1e-12 relative).
            assert m.v_start_mps == e.v_ref_mps, (e.key, label)
            dke_j = 0.5 * mass * (m.v_end_mps ** 2 - m.v_start_mps ** 2)
            assert m.ke_correction_kg == pytest.approx(-m.ke_factor_kg_per_j * dke_j, rel=1e-9, abs=1e-15)
            assert m.fuel_ke_kg == pytest.approx(m.fuel_kg + m.ke_correction_kg, rel=1e-12)
            # Ending faster than Vref is credited, ending slower billed.
            assert (m.ke_correction_kg < 0) == (m.v_end_mps > m.v_start_mps), (e.key, label)
            # The plant's energy audit closes (measured 6.0e-15 relative at most).
            assert abs(m.energy_residual_rel) < 2e-14, (e.key, label)
            assert m.time_s * m.avg_speed_mps == pytest.approx(m.distance_m, rel=1e-12)
        # k is the marginal fuel per wheel joule in steady cruise at Vref (measured 5.52e-8 kg/J at 30 m/s,
        # 5.38e-8 at 25 m/s): one value per set point, shared by every run.
        ks = {r.metrics.ke_factor_kg_per_j for r in runs.values()}
        assert len(ks) == 1 and 4e-8 < ks.pop() < 7e-8, e.key


def test_gaps_are_to_the_frontiers_of_the_evaluated_stretch(tiny):
    d = json.loads((tiny.out / "results.json").read_text())
    for road in d["roads"]:
        fr = road["frontier"]
        assert all(p["avg_speed_mps"] >= p["target_avg_speed_mps"] - 1e-6 for p in fr)
        v = [p["avg_speed_mps"] for p in fr]
        f = [p["fuel_ke_kg"] for p in fr]
        assert min(v) == pytest.approx(road["v_ref_mps"] - 1.4, abs=0.05)
        assert max(v) == pytest.approx(road["v_ref_mps"] + 1.4, abs=0.05)
        pv = [p["plant_avg_speed_mps"] for p in fr]
        pf = [p["plant_fuel_ke_kg"] for p in fr]
        for row in (r for r in d["results"] if r["road"] == road["road"] and r["v_ref_mps"] == road["v_ref_mps"]):
            g = frontier_gap(np.array(v), np.array(f), row["avg_speed_mps"], row["fuel_ke_kg"])
            assert row["gap_to_dp_frontier_pct"] == pytest.approx(g.gap_pct, abs=1e-9)
            gp = frontier_gap(np.array(pv), np.array(pf), row["avg_speed_mps"], row["fuel_ke_kg"])
            assert row["gap_to_plant_frontier_pct"] == pytest.approx(gp.gap_pct, abs=1e-9)
            assert row["gap_extrapolated"] == gp.extrapolated
            assert row["below_plant_frontier"] == (gp.gap_pct < -0.2)


def test_results_csv_matches_the_json(tiny):
    with (tiny.out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    d = json.loads((tiny.out / "results.json").read_text())
    assert len(rows) == len(d["results"]) and tuple(rows[0]) == RESULT_COLUMNS
    for a, b in zip(rows, d["results"], strict=True):
        assert a["controller"] == b["controller"]
        assert float(a["fuel_kg"]) == pytest.approx(b["fuel_kg"], rel=1e-12)
    with (tiny.out / "run_summary.csv").open(newline="") as fh:
        summary = {(r["section"], r["name"]): r["value"] for r in csv.DictReader(fh)}
    assert float(summary[("network", "test_mse")]) == pytest.approx(d["network"]["test_mse"], rel=1e-12)
    assert ("timing_s", "total_s") in summary


def test_report_html_is_self_contained_with_every_figure_and_the_claims(tiny):
    page = (tiny.out / "report.html").read_text()
    uris = re.findall(r"<img [^>]*src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(uris) == 6  # five figures and the traffic scenarios' (the configuration runs them)
    assert all(base64.b64decode(u)[:4] == b"\x89PNG" for u in uris)
    assert "src='http" not in page and 'src="http' not in page and "<link" not in page
    assert "The paper's claims" in page
    for c in tiny.result.claims:
        assert html.escape(c.criterion) in page and html.escape(c.paper) in page
    assert page.count("class='held'") + page.count("class='not'") + page.count("class='na'") == 16
    assert "LMPC(gamma=" in page and "AT-MPC" in page and "Settings" in page
    assert "Is the comparison fair?" in page and "PI line" in page and "plant frontier" in page


def test_a_road_file_flows_through_the_cli(tiny, tmp_path, monkeypatch, capsys):
    # 6 km of gentle hills as a grade CSV; the stored tiny model is reused (no training).
    s = np.arange(0.0, 6000.0 + 1.0, 30.0)
    grade_pct = 2.0 * np.sin(2 * np.pi * s / 2500.0)
    road_csv = tmp_path / "hills.csv"
    road_csv.write_text("distance_m,grade_percent\n" + "".join(f"{a:.1f},{b:.6f}\n" for a, b in
                                                            zip(s, grade_pct, strict=True)))
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tiny.root / "cache"))
    monkeypatch.setattr(ReproduceConfig, "full", classmethod(lambda cls: tiny.config))
    out = tmp_path / "repro"
    # One vehicle (a full run without --vehicle runs every built-in one).
    code = main(["reproduce", "--road", str(road_csv), "--v-ref", "27", "--out", str(out), "--vehicle", "paper-escape",
                 "--json"])
    stdout, _ = capsys.readouterr()
    assert code == 0
    assert stdout.count("\n") == 1
    d = json.loads(stdout)
    assert d["network"]["source"] == "loaded"
    # The tiny configuration also evaluates every road at 25 m/s.
    assert {r["road"] for r in d["results"]} == {"hills"} and len(d["results"]) == 24
    assert d["roads"][0]["v_ref_mps"] == 27.0 and d["roads"][0]["length_m"] == pytest.approx(6000.0)
    assert json.loads((out / "results.json").read_text()) == d
    assert (out / "report.html").is_file()


@pytest.mark.parametrize("argv,fragment", [
    (["--road", "{bad}", "--v-ref", "25"], "abc"),
    (["--road", "rp1"], "pairs"),
    (["--road", "{short}", "--v-ref", "25"], "reproduce needs at least"),
])
def test_cli_bad_road_is_one_line_and_exit_2(argv, fragment, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("distance_m,elevation_m\n0,1\n30,abc\n")
    short = tmp_path / "short.csv"
    short.write_text("distance_m,grade_percent\n0,1\n2000,1\n")
    argv = [a.format(bad=bad, short=short) for a in argv]
    code = main(["reproduce", *argv, "--out", str(tmp_path / "o"), "--json"])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("ecocruise: error:") and fragment in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------------
# The evaluation grid: the same numbers on every executor
# ---------------------------------------------------------------------------------------------------

def _grid_numbers(experiments) -> list[tuple]:  # noqa: ANN001
    out = []
    for e in experiments:
        for r in (*e.runs, *e.pi_runs):
            m = r.metrics
            out.append((e.key, r.label, m.fuel_kg, m.fuel_ke_kg, m.avg_speed_mps, r.gap.gap_pct,
                        r.saving_vs_pi_equal_speed_pct))
        out.append((e.key, "frontier", *e.frontier.plant_fuel_ke_kg, *e.frontier.model_fuel_ke_kg))
    return out


@pytest.fixture(scope="module")
def grid_serial(tiny):
    cases = ex.expand_cases([(builtin_road("arp").segment(0.0, 6000.0, name="arp"), 25.0)])
    return cases, ex.evaluate_grid(cases, tiny.result.tuners, tiny.config, executor="serial")


def test_grid_on_a_local_pool_equals_serial(tiny, grid_serial):
    cases, serial = grid_serial
    pool = ex.evaluate_grid(cases, tiny.result.tuners, dataclasses.replace(tiny.config, max_workers=2),
                            executor="local")
    assert _grid_numbers(pool) == _grid_numbers(serial)


def test_grid_on_a_dask_cluster_equals_serial(tiny, grid_serial, dask_scheduler):
    cases, serial = grid_serial
    on_dask = ex.evaluate_grid(cases, tiny.result.tuners, tiny.config, scheduler=dask_scheduler)
    assert _grid_numbers(on_dask) == _grid_numbers(serial)


def test_expand_cases_adds_each_set_point_once():
    r = Road(name="r", ds_m=30.0, grade=np.zeros(10))
    cases = ex.expand_cases([(r, 30.0)], (20.0, 25.0, 30.0, 25.0))
    assert [(c.v_ref_mps, c.primary) for c in cases] == [(30.0, True), (20.0, False), (25.0, False)]
    with pytest.raises(ValueError, match="pi_line_offsets"):
        ReproduceConfig(pi_line_offsets_mps=(-1.0, 1.0, 2.0, 3.0))  # no 0: no PI run at the set point
    with pytest.raises(ValueError, match="set_points"):
        ReproduceConfig(set_points_mps=(math.inf,))


def test_an_interrupted_rerun_leaves_the_complete_run_untouched(tiny, tmp_path, monkeypatch):
    import shutil

    from ecocruise.evaluation import _reproduce as rmod

    out = tmp_path / "out"
    shutil.copytree(tiny.out, out)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    def interrupted(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(rmod, "evaluate_grid", interrupted)
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tiny.root / "cache"))
    with pytest.raises(KeyboardInterrupt):
        reproduce(out, roads=[(builtin_road("rp1"), 30.0)], config=tiny.config, progress=False,
                  crosscheck=fastsim_crosschecks if tiny.config.crosscheck else None)
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before  # results, report and log of the complete run, byte for byte
    partial = (out / PARTIAL_DIRNAME / "run.log").read_text()
    assert "interrupted" in partial and "untouched" in partial
    assert not (out / PARTIAL_DIRNAME / "results.json").exists()


# ---------------------------------------------------------------------------------------------------
# The plant frontier: each DP optimum of the frontier, replayed on the plant, burns what the model says
# ---------------------------------------------------------------------------------------------------

def _plant_frontier(road: Road, v_ref: float, n: int):  # noqa: ANN202
    from ecocruise.model import FORD_ESCAPE_2015

    ev = ex.evaluation_stretch(road, 3000.0)
    return ex._frontier_on_plant(ex._FrontierTask(0, ev, v_ref, tuple(ex.frontier_targets(v_ref, n, 1.4)),
                                                  FORD_ESCAPE_2015))


def _check_plant_frontier(fr) -> None:  # noqa: ANN001
    assert fr.plant_ok.all()
    pointwise = 100.0 * (fr.plant_fuel_ke_kg / fr.model_fuel_ke_kg - 1.0)
    assert np.max(np.abs(pointwise)) < 0.2, pointwise  # measured 0.002-0.05 % at the paper's set points
    assert np.max(np.abs(fr.plant_avg_speed_mps - fr.model_avg_speed_mps)) < 0.1


def test_plant_frontier_matches_the_model_on_a_short_road():
    _check_plant_frontier(_plant_frontier(builtin_road("rp1").segment(0.0, 15000.0, name="rp1"), 30.0, 3))


@pytest.mark.slow
@pytest.mark.parametrize("name,v_ref", [("rp1", 30.0), ("rp2", 30.0), ("arp", 25.0)])
def test_plant_frontier_matches_the_model(name, v_ref):
    _check_plant_frontier(_plant_frontier(builtin_road(name), v_ref, 7))


def _eco_case(name: str, v_ref: float, eco_dv: float, eco_saving: float, dp_saving: float,
              sweep: dict[float, float], primary: bool = True, at_saving: float | None = None,
              at_step_ms: float = 0.4) -> RoadExperiment:
    def run(label: str, kind: str, dv: float, saving: float, gamma: float = math.nan,
            step_ms: float = 0.5) -> ControllerRun:
        m = SimpleNamespace(avg_speed_mps=v_ref + dv, step_ms_median=step_ms, solve_ms_median=0.2)
        return ControllerRun(road=name, label=label, kind=kind, gamma=gamma, sim=SimpleNamespace(metrics=m),
                             gap=FrontierGap(0.0, 1.0, False), saving_vs_pi_pct=0.0,
                             saving_vs_pi_equal_speed_pct=saving, v_ref_mps=v_ref)

    runs = [run("PI", "pi", 0.0, 0.0), run("DP", "dp", 0.0, dp_saving), run("Eco-MPC", "eco", eco_dv, eco_saving),
            run("AT-Eco-MPC", "eco_atmpc", eco_dv, eco_saving if at_saving is None else at_saving,
                step_ms=at_step_ms)]
    runs += [run(f"Eco-LMPC(lambda={f:g}*lambda0)", "eco_lmpc", dv, 1.0, gamma=f) for f, dv in sweep.items()]
    road = Road(name=name, ds_m=30.0, grade=np.zeros(10))
    return RoadExperiment(road=road, v_ref_mps=v_ref, evaluated=road, frontier=None, pretuned=None,
                          gammas=np.zeros(0), predicted_gamma=np.zeros(10), runs=tuple(runs), timings_s={},
                          primary=primary)


def test_a_set_point_the_vehicle_cannot_hold_is_reported_not_judged():
    from ecocruise.evaluation._claims import _claim_eco_holds_speed

    c = ClaimCriteria()
    flat = _eco_case("a", 22.0, 0.05, 1.5, 2.0, {})
    climb = _eco_case("climb", 22.0, -3.3, 1.0, 1.2, {})  # the eco runs 3.3 m/s below Vref ...
    pi = climb.runs[0]
    assert pi.label == "PI"
    slow_pi = dataclasses.replace(pi, sim=SimpleNamespace(metrics=SimpleNamespace(
        avg_speed_mps=18.5, step_ms_median=0.5, solve_ms_median=0.2)))
    limited = dataclasses.replace(climb, runs=(slow_pi, *climb.runs[1:]))  # ... and so does PI at full power
    claim = _claim_eco_holds_speed((flat, limited), c)
    assert claim.held and claim.value == pytest.approx(0.05) and "climb@22 18.50 m/s" in claim.measured
    # where PI holds the set point, the same eco runs are a defect
    assert not _claim_eco_holds_speed((flat, climb), c).held


def test_a_quick_run_decides_only_the_step_times():
    good = (_eco_case("a", 30.0, 0.05, 1.5, 2.0, {1.0: -0.3, 1.03: 0.05}),
            _eco_case("a", 25.0, -0.02, 3.0, 4.0, {1.0: -0.2, 1.03: 0.3}, primary=False))
    full = {c.key: c for c in evaluate_claims(good[:1], all_cases=good)}
    quick = {c.key: c for c in evaluate_claims(good[:1], all_cases=good, quick=True)}
    assert list(quick) == list(full) and "eco_step_time" in quick and "eco_holds_speed" in quick
    for key, c in quick.items():
        if key in QUICK_DECIDES:
            assert c == full[key] and not c.not_decided and c.verdict in ("held", "NOT held")
        else:
            # still measured, the verdict withheld, the full run named
            assert c.held is None and c.verdict == "not decided by a quick run"
            assert FULL_RUN_COMMAND in c.not_decided and c.measured == full[key].measured
            assert c.value == full[key].value or (math.isnan(c.value) and math.isnan(full[key].value))
    assert full["eco_holds_speed"].held and full["eco_holds_speed"].verdict == "held"


def test_eco_claims_on_hand_made_results():
    from ecocruise.evaluation._claims import (
        _claim_eco_captures_dp,
        _claim_eco_holds_speed,
        _claim_eco_step_time,
        _claim_eco_vs_pi,
        _claim_no_single_lambda,
    )

    c = ClaimCriteria()
    good = (_eco_case("a", 30.0, 0.05, 1.5, 2.0, {1.0: -0.3, 1.03: 0.05}),
            _eco_case("a", 25.0, -0.02, 3.0, 4.0, {1.0: -0.2, 1.03: 0.3}, primary=False))
    assert _claim_eco_holds_speed(good, c).held and _claim_eco_holds_speed(good, c).value == pytest.approx(0.05)
    assert _claim_eco_vs_pi(good, c).held and _claim_eco_vs_pi(good, c).value == pytest.approx(1.5)
    share = _claim_eco_captures_dp(good, c)
    assert share.held and share.value == pytest.approx(0.75)  # the primary case only: 1.5 / 2.0
    assert _claim_eco_step_time(good, c, {}).held and _claim_eco_step_time(good, c, {}).value == pytest.approx(0.4)
    no_single = _claim_no_single_lambda(good, c)
    assert no_single.held and no_single.value == 1.0  # 1.03 holds 30 m/s but not 25 m/s
    # The savings and shares are decided on the AT-Eco-MPC, not on the other eco runs.
    at_low = (_eco_case("a", 30.0, 0.05, 1.9, 2.0, {1.0: 0.0}, at_saving=1.0),)
    assert not _claim_eco_captures_dp(at_low, c).held and _claim_eco_captures_dp(at_low, c).value == pytest.approx(0.5)
    # A named road's goal: rp1 at its own set point needs 1.2 %, positive is not enough there.
    rp1 = (_eco_case("rp1", 30.0, 0.0, 1.5, 1.6, {1.0: 0.0}, at_saving=1.1),)
    assert not _claim_eco_vs_pi(rp1, c).held and "below its goal" in _claim_eco_vs_pi(rp1, c).measured
    assert _claim_eco_vs_pi((_eco_case("rp1", 20.0, 0.0, 1.5, 1.6, {1.0: 0.0}, at_saving=1.1, primary=False),),
                            c).held  # the goal is at the road's own set point
    slow_grid = (_eco_case("a", 30.0, 0.0, 1.0, 2.0, {}, at_step_ms=0.8),)
    assert not _claim_eco_step_time(slow_grid, c, {}).held
    # Timed alone, the step decides the goal; the grid's medians under load are reported beside it.
    def alone(ms: float, identical: bool = True) -> dict:
        return {"a@30": StepTiming("a@30", "AT-Eco-MPC", ms, 2 * ms, 0.2, 0.8, identical, 1.0)}

    fast = _claim_eco_step_time(slow_grid, c, alone(0.45))
    assert fast.held and fast.value == pytest.approx(0.45) and "timed alone" in fast.criterion
    assert "0.800-0.800 ms" in fast.measured and "bit for bit" in fast.measured
    assert not _claim_eco_step_time(good[:1], c, alone(0.6)).held
    assert "differed" in _claim_eco_step_time(slow_grid, c, alone(0.45, identical=False)).measured
    # Repeated runs: the fastest stands, the criterion says so and the slowest case's repeats are listed.
    repeated = {"a@30": StepTiming("a@30", "AT-Eco-MPC", 0.45, 0.9, 0.2, 0.8, True, 3.0, (0.61, 0.45, 0.52))}
    best = _claim_eco_step_time(slow_grid, c, repeated)
    assert best.held and best.value == pytest.approx(0.45) and "repeated 3 times" in best.criterion
    assert "the repeats of a@30 0.610, 0.450, 0.520 ms" in best.measured
    # Not every case timed alone: the grid's runs decide, as without timings.
    mixed = (good[0], _eco_case("b", 30.0, 0.0, 1.0, 2.0, {}, at_step_ms=0.8))
    partial = _claim_eco_step_time(mixed, c, alone(0.3))
    assert not partial.held and partial.value == pytest.approx(0.8) and "in the grid's runs" in partial.criterion
    bad = (_eco_case("a", 30.0, 0.15, -0.2, 2.0, {1.0: 0.05}), _eco_case("b", 30.0, 0.0, 0.5, 2.0, {1.0: -0.05}))
    assert not _claim_eco_holds_speed(bad, c).held and "a@30 Eco-MPC" in _claim_eco_holds_speed(bad, c).measured
    assert not _claim_eco_vs_pi(bad, c).held
    assert not _claim_eco_captures_dp(bad, c).held
    assert _claim_no_single_lambda(bad, c).held is False  # lambda0 holds both cases with a positive saving


# ---------------------------------------------------------------------------------------------------
# The quick run's report.html in a real browser (headless Chromium; skipped where none is installed)
# ---------------------------------------------------------------------------------------------------

_BROWSER_WIDTH_PX = 1280

# Injected first in <head> of a copy of the page: it records errors (script errors, resources that fail to load,
# console.error) from the start, and on load writes what it measured as JSON into a hidden <pre id="probe">,
# which --dump-dom prints.
_BROWSER_PROBE = """<script>
(() => {
  const errors = [];
  window.addEventListener("error", (ev) => {
    const t = ev.target;
    errors.push(t && t !== window && t.tagName ? `failed to load ${t.tagName} ${String(t.src || t.href).slice(0, 80)}`
                                               : `${ev.message} (${ev.filename}:${ev.lineno})`);
  }, true);
  window.addEventListener("unhandledrejection", (ev) => errors.push(`unhandled rejection: ${ev.reason}`));
  const consoleError = console.error;
  console.error = (...args) => { errors.push("console.error: " + args.join(" ")); consoleError.apply(console, args); };
  window.addEventListener("load", () => {
    const root = document.documentElement;
    const tables = [...document.querySelectorAll("table")];
    const withHead = tables.filter((t) => t.tHead);
    const number = /^[+-]?(\\d+\\.?\\d*|\\.\\d+)(e[+-]?\\d+)?\\*?( \\/ [+-]?(\\d+\\.?\\d*|\\.\\d+)(e[+-]?\\d+)?)?$/i;
    const misaligned = [];
    for (const td of withHead.flatMap((t) => [...t.querySelectorAll("tbody td")])) {
      const text = td.textContent.trim(), align = getComputedStyle(td).textAlign;
      if (number.test(text) && align !== "right") misaligned.push(`number ${text}: ${align}`);
      if (td.classList.contains("l") && align !== "left") misaligned.push(`text ${text.slice(0, 40)}: ${align}`);
    }
    const headerRows = tables.map((t) => t.rows[0]).filter((r) => r && r.cells.length > 1
      && [...r.cells].every((c) => c.tagName === "TH"));
    // Does a header stick? Scroll the first table box that scrolls vertically and see where its header is.
    let stuck = null;
    const tall = withHead.find((t) => t.parentElement.scrollHeight > t.parentElement.clientHeight + 100);
    if (tall) {
      const box = tall.parentElement;
      box.scrollTop = 100;
      stuck = Math.abs(tall.tHead.rows[0].cells[0].getBoundingClientRect().top - box.getBoundingClientRect().top) < 2;
      box.scrollTop = 0;
    }
    // The page's height with no table box capped (for a full-page screenshot).
    const caps = tables.map((t) => [t.parentElement, t.parentElement.style.maxHeight]);
    caps.forEach(([b]) => { b.style.maxHeight = "none"; });
    const fullHeight = root.scrollHeight;
    caps.forEach(([b, h]) => { b.style.maxHeight = h; });
    const first = tables[0];
    const pre = document.createElement("pre");
    pre.id = "probe";
    pre.hidden = true;
    pre.textContent = JSON.stringify({
      errors, inner_width: window.innerWidth, client_width: root.clientWidth, scroll_width: root.scrollWidth,
      full_height: fullHeight,
      images: [...document.images].map((i) => ({alt: i.alt, complete: i.complete, natural_width: i.naturalWidth})),
      external: performance.getEntriesByType("resource").map((r) => r.name).filter((n) => !n.startsWith("data:")),
      first_table: first ? {id: first.id, head: first.tHead ? first.tHead.textContent : null} : null,
      n_tables: tables.length, n_head_tables: withHead.length,
      header_rows_outside_thead: headerRows.filter((r) => r.parentElement.tagName !== "THEAD").length,
      head_cells: document.querySelectorAll("thead th").length,
      head_cells_not_sticky: [...document.querySelectorAll("thead th")]
        .filter((th) => getComputedStyle(th).position !== "sticky").length,
      stuck, misaligned,
    });
    document.body.appendChild(pre);
  });
})();
</script>"""


def _chromium_binary() -> str | None:
    import os
    import shutil

    names = [os.environ["CHROME_BIN"]] if os.environ.get("CHROME_BIN") else []
    for name in [*names, "chromium", "google-chrome", "google-chrome-stable", "chromium-browser"]:
        if path := shutil.which(name):
            return path
    return None


def _run_chromium(binary: str, profile: Path, *args: str):  # noqa: ANN202 - a CompletedProcess
    import subprocess

    cmd = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
           "--no-default-browser-check", "--disable-extensions", "--force-device-scale-factor=1",
           f"--user-data-dir={profile}", *args]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"chromium did not finish in 60 s: {' '.join(cmd)}\n{str(exc.stderr)[-2000:]}")


def test_report_html_in_a_headless_browser(request, tmp_path):
    binary = _chromium_binary()
    if binary is None:
        pytest.skip("no chromium / google-chrome binary found (apt-get install chromium)")
    report = request.getfixturevalue("tiny").out / "report.html"  # after the skip: no reproduce run for nothing
    page = report.read_text(encoding="utf-8")
    at = m.end() if (m := re.search(r"<meta charset=[^>]*>", page)) else page.index("<head>") + len("<head>")
    probe_page = tmp_path / "report_probe.html"
    probe_page.write_text(page[:at] + _BROWSER_PROBE + page[at:], encoding="utf-8")

    # (b) what the page does in the browser, at a 1280 px wide window
    dump = _run_chromium(binary, tmp_path / "profile-dom", f"--window-size={_BROWSER_WIDTH_PX},1000", "--dump-dom",
                         probe_page.as_uri())
    found = re.search(r'<pre id="probe"[^>]*>(.*?)</pre>', dump.stdout, re.S)
    assert found, f"no probe in chromium's DOM (rc {dump.returncode}): {dump.stderr[-2000:]}"
    probe = json.loads(html.unescape(found.group(1)))
    assert probe["errors"] == []
    assert probe["external"] == []  # self-contained: nothing loaded but data: URIs
    assert len(probe["images"]) == 6
    assert all(i["complete"] and i["natural_width"] > 0 for i in probe["images"]), probe["images"]
    assert probe["inner_width"] == _BROWSER_WIDTH_PX
    assert probe["scroll_width"] <= probe["client_width"] <= _BROWSER_WIDTH_PX  # no horizontal overflow
    assert probe["first_table"] == {"id": "claims", "head": "claim (paper)criterionmeasuredverdict"}
    # claims, results, fairness, DP frontier, PI line; and the FASTSim cross-check when it ran
    res = request.getfixturevalue("tiny").result
    n_tables = 5 + bool(res.crosschecks) + (res.traffic is not None) + bool(res.traffic and res.traffic.limits)
    assert probe["n_head_tables"] == n_tables and probe["header_rows_outside_thead"] == 0
    assert probe["head_cells"] > 0 and probe["head_cells_not_sticky"] == 0
    assert probe["stuck"] is True  # the results table scrolls in its box (85vh), and its header stays on top
    assert probe["misaligned"] == []  # numbers right, text left

    # (a) a full-page screenshot, 1280 px wide
    shot = tmp_path / "report.png"
    height = min(int(probe["full_height"]), 16000)
    done = _run_chromium(binary, tmp_path / "profile-shot", f"--window-size={_BROWSER_WIDTH_PX},{height}",
                         "--hide-scrollbars", f"--screenshot={shot}", report.as_uri())
    assert shot.is_file(), f"no screenshot (rc {done.returncode}): {done.stderr[-2000:]}"
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    width, png_height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert (width, png_height) == (_BROWSER_WIDTH_PX, height)


def test_the_fastsim_crosscheck_covers_every_case(tiny):
    if not _fastsim_available():
        pytest.skip("FASTSim or its vehicle file is not available")
    d = json.loads((tiny.out / "results.json").read_text())
    assert set(d["crosscheck"]) == {"rp1@30", "rp1@25", "arp@25"}
    for key, check in d["crosscheck"].items():
        assert "error" not in check, (key, check)
        assert 1.0 < check["fuel_ratio_min"] <= check["fuel_ratio_max"] < 1.7
        assert -1.0 <= check["kendall_tau_fuel"] <= 1.0
    rows = [r for r in d["results"] if r["kind"] != "pi"]
    assert all(isinstance(r["fastsim_saving_vs_pi_equal_speed_pct"], float) for r in rows)
    assert "Cross-check with NREL FASTSim" in (tiny.out / "report.html").read_text()


def test_every_claim_says_what_decided_it(tiny):
    for c in tiny.result.claims:
        if c.held is not None:
            assert c.decided_by, c.key
    rows = (tiny.out / "run_summary.csv").read_text()
    assert rows.count("claim_decided_by,") == len(tiny.result.claims)


@pytest.mark.parametrize("kwargs", [{"dp_method": "fast"}, {"dp_speed_halfwidth_mps": 0.0},
                                    {"dp_speed_halfwidth_mps": math.nan}, {"crosscheck": "advisor"}])
def test_grid_dp_options_are_validated(kwargs):
    with pytest.raises(ValueError):
        ReproduceConfig(**kwargs)


def test_the_grids_dps_take_the_speed_band_and_method():
    from ecocruise.control import MPCConfig
    from ecocruise.model import FORD_ESCAPE_2015

    road = builtin_road("rp1").segment(0.0, 6000.0, name="rp1")
    task = ex._PretuneTask(0, road, 30.0, FORD_ESCAPE_2015, MPCConfig(), eco=True, dp_speed_halfwidth_mps=1.0)
    pre, vehicle_dp, pre_eco = ex._grid_task(task).value
    for sol in (pre.dp, vehicle_dp, pre_eco.dp):
        assert np.all(np.abs(sol.v_mps - 30.0) <= 1.0 + 1e-9)
    wide = ex._grid_task(dataclasses.replace(task, eco=False, dp_speed_halfwidth_mps=3.0)).value[1]
    assert np.max(np.abs(wide.v_mps - 30.0)) > 1.0 + 1e-9  # the default band is used on these hills
    exact = ex._grid_task(dataclasses.replace(task, eco=False, dp_method="exact")).value[1]
    assert exact.method == "exact" and vehicle_dp.method == "lagrange"


# ---------------------------------------------------------------------------------------------------
# Several vehicles
# ---------------------------------------------------------------------------------------------------

def test_reproduce_vehicles_runs_each_and_compares_them(tmp_path, monkeypatch):
    from ecocruise.evaluation import COMPARISON_FILES, VEHICLES_DIRNAME, reproduce_vehicles
    from ecocruise.model import builtin_vehicle

    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "cache"))
    cfg = dataclasses.replace(_tiny_config(tmp_path / "model"), crosscheck=None, set_points_mps=())
    out = tmp_path / "out"
    comp = reproduce_vehicles(out, ["paper-escape", "crossover-1p4t"], config=cfg,
                              roads=[(builtin_road("rp1"), 30.0)], progress=False)
    assert list(comp.results) == ["paper-escape", "crossover-1p4t"]
    suv = comp.results["crossover-1p4t"]
    assert suv.config.vehicle == builtin_vehicle("crossover-1p4t")
    # Each vehicle trains its own networks, in its own model folders.
    dirs = {n.model_dir for r in comp.results.values() for n in r.networks.values()}
    assert len(dirs) == 4 and any("crossover-1p4t" in d for d in dirs)
    # The first vehicle's run is the output folder's; the other's in vehicles/<key>; the comparison beside them.
    for name in OUTPUT_FILES.values():
        assert (out / name).is_file() and (out / VEHICLES_DIRNAME / "crossover-1p4t" / name).is_file()
    for name in ("traffic.csv", "speed_limits.csv", "fig6_traffic.png"):  # the configuration runs the traffic grid
        assert (out / name).is_file() and (out / VEHICLES_DIRNAME / "crossover-1p4t" / name).is_file(), name
    page = (out / COMPARISON_FILES["comparison_html"]).read_text()
    assert "Compact crossover, 1.4 L turbo" in page and "id='comparison'" in page
    with open(out / COMPARISON_FILES["comparison_csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["vehicle_key"] for r in rows} == {"paper-escape", "crossover-1p4t"}
    assert {r["controller"] for r in rows} >= {"DP", "PT-MPC", "AT-MPC", "Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC"}
    # The savings differ between the vehicles: the fuel map is part of the result. The crossover's DP replay
    # saves more against its PI at equal speed: measured 5.38 % against the Escape's 3.88 % (1.51 pp).
    by = {(r["vehicle_key"], r["controller"]): float(r["saving_vs_pi_equal_speed_pct"]) for r in rows}
    assert by[("paper-escape", "DP")] == pytest.approx(3.88, abs=0.1)  # the tiny run's rp1@30 (3.876 %)
    assert 0.5 < by[("crossover-1p4t", "DP")] - by[("paper-escape", "DP")] < 4.5
    # Each report names its vehicle and its steady-cruise economy.
    report = (out / VEHICLES_DIRNAME / "crossover-1p4t" / OUTPUT_FILES["report_html"]).read_text()
    assert "<b>Vehicle:</b> Compact crossover, 1.4 L turbo" in report and "mpg" in report
    assert not (out / ".partial-vehicles").exists()


def test_a_vehicle_with_its_own_cruise_runs_at_its_set_points():
    from ecocruise.control import MPCConfig
    from ecocruise.evaluation import VEHICLE_SET_POINTS, vehicle_set_points, with_vehicle_set_points
    from ecocruise.model import builtin_vehicle

    truck = builtin_vehicle("truck-40t")
    sp = vehicle_set_points(truck)
    assert sp is VEHICLE_SET_POINTS["truck-40t"] and sp.road_mps == 22.0
    cfg, cases = with_vehicle_set_points(ReproduceConfig(vehicle=truck), None)
    assert [(r.name, v) for r, v in cases] == [("rp1", 22.0), ("rp2", 22.0), ("arp", 22.0)]
    assert cfg.set_points_mps == (22.0, 25.0) and cfg.formulations == ("eco",)
    # its downhill speed control brakes at the overspeed the eco MPC's band allows, no sooner and no later
    assert cfg.pi_brake_offset_mps == sp.pi_brake_offset_mps == MPCConfig.for_vehicle(truck).band_above_mps == 3.0
    assert cfg.dataset_spec.set_points_mps == sp.training_mps and cfg.dataset_spec.params == truck
    # The cars are the paper's way; a quick run is always the paper car's smoke test.
    car = builtin_vehicle("crossover-1p4t")
    assert vehicle_set_points(car) is None
    same, car_cases = with_vehicle_set_points(ReproduceConfig(vehicle=car), None)
    assert same == ReproduceConfig(vehicle=car) and [v for _, v in car_cases] == [30.0, 30.0, 25.0]
    assert same.pi_brake_offset_mps == 0.0
    quick = ReproduceConfig.quick_run()
    quick_truck = with_vehicle_set_points(dataclasses.replace(quick, vehicle=truck), None)[0]
    assert quick_truck.formulations == quick.formulations
    assert quick_truck.pi_brake_offset_mps == 3.0  # the baseline belongs to the vehicle, also in a quick run
    with pytest.raises(ValueError, match="set points"):
        type(sp)(road_mps=1.0, extra_mps=(), training_mps=(20.0,))
    for bad in (-1.0, math.nan, True):
        with pytest.raises(ValueError, match="pi_brake_offset_mps"):
            type(sp)(road_mps=22.0, extra_mps=(), training_mps=(20.0,), pi_brake_offset_mps=bad)
        with pytest.raises(ValueError, match="pi_brake_offset_mps"):
            ReproduceConfig(pi_brake_offset_mps=bad)


def test_every_pi_of_the_grid_has_the_brake_offset_of_the_config(monkeypatch):
    from ecocruise.control import PIGains
    from ecocruise.evaluation import with_vehicle_set_points
    from ecocruise.model import builtin_vehicle

    class Stop(Exception):
        pass

    seen: list[object] = []

    def capture(fn, tasks, **kwargs):  # noqa: ANN001, ANN003, ANN202 - stands in for the grid's executor
        seen.extend(tasks)
        raise Stop

    monkeypatch.setattr(ex, "run_tasks", capture)
    truck = builtin_vehicle("truck-40t")
    cfg, _ = with_vehicle_set_points(ReproduceConfig(vehicle=truck), None)
    road = builtin_road("arp")
    with pytest.raises(Stop):
        ex.evaluate_grid(ex.expand_cases([(road, 22.0)]), {"eco": object()}, cfg, executor="serial")
    pis = [t for t in seen if isinstance(t, ex._RunTask) and t.kind == "pi"]
    assert [t.label for t in pis] == ["PI(20.5)", "PI(21)", "PI(21.5)", "PI", "PI(22.5)", "PI(23)", "PI(23.5)"]
    gains = PIGains.for_vehicle(truck, brake_offset_mps=cfg.pi_brake_offset_mps)
    assert gains.brake_offset_mps == 3.0
    assert all(t.pi_gains == gains for t in pis)
    assert ex.make_controller("pi", road, 22.0, truck, pi_gains=pis[0].pi_gains).gains == gains
    # Without the vehicle's settings (the car's way) the PI brakes at Vref.
    seen.clear()
    with pytest.raises(Stop):
        ex.evaluate_grid(ex.expand_cases([(road, 22.0)]), {"eco": object()},
                         dataclasses.replace(cfg, pi_brake_offset_mps=0.0), executor="serial")
    assert {t.pi_gains for t in seen if isinstance(t, ex._RunTask)} == {PIGains.for_vehicle(truck)}


def test_claims_of_an_eco_only_run_leave_out_the_lmpc(tiny):
    # A vehicle reproduced with the eco formulation alone (the truck) has no LMPC runs: the paper's LMPC claims are
    # left out, never a KeyError.
    from ecocruise.evaluation import evaluate_claims

    eco_only = tuple(dataclasses.replace(x, runs=tuple(r for r in x.runs if r.formulation != "paper"))
                     for x in tiny.result.roads)
    names = [c.key for c in evaluate_claims(eco_only)]
    full = [c.key for c in evaluate_claims(tiny.result.roads)]
    assert "dp_vs_pi" in names and not {"atmpc_close", "no_single_gamma"} & set(names)
    assert {"atmpc_close", "no_single_gamma"} <= set(full) and set(names) < set(full)
