"""FASTSim cross-check: lead-in, trace misses, ascent bookkeeping, fuel band, rank agreement, CSV input."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from ecocruise._json import jsonable
from ecocruise.interop import _crosscheck as xc
from ecocruise.model import FORD_ESCAPE_2015, Road

# ---------------------------------------------------------------------------------------------------
# Fixtures: FASTSim and its vehicle file are optional; without them these tests skip.
# ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fastsim():
    return pytest.importorskip("fastsim")


@pytest.fixture(scope="module")
def vehicle_path(fastsim):  # noqa: ARG001 - needs FASTSim
    path = xc.default_vehicle_path()
    if path is None:
        pytest.skip(f"FASTSim vehicle {xc.VEHICLE_FILE_NAME} not found (shared/fastsim/ absent)")
    return path


@pytest.fixture(scope="module")
def shipped(vehicle_path):
    return xc.shipped_vehicle(vehicle_path)


@pytest.fixture(scope="module")
def matched(shipped):
    return xc.matched_vehicle(shipped)


@pytest.fixture(scope="module")
def rp1_13km():
    from ecocruise.model import load_road

    # 13 km so that the default 3-km evaluation margin leaves the first 10 km evaluated.
    return load_road("rp1").segment(0.0, 13000.0)


@pytest.fixture(scope="module")
def rp1_runs(rp1_13km, vehicle_path):  # noqa: ARG001 - only worth simulating with FASTSim there
    from ecocruise.control import PI, EcoLMPC, simulate

    runs = {f"PI @ {v:g} m/s": simulate(rp1_13km, PI(params=FORD_ESCAPE_2015), v) for v in (23.0, 25.0, 27.0)}
    runs["Eco-MPC @ 25 m/s"] = simulate(rp1_13km, EcoLMPC(params=FORD_ESCAPE_2015), 25.0)
    return runs


def _trace(v_mps: np.ndarray, ds_m: float = 30.0, v_ref_mps: float = 25.0, times: str = "trapezoid") -> xc.SpeedTrace:
    """A synthetic trace at every ``ds_m``; times from constant acceleration per segment or the end speed."""
    v = np.asarray(v_mps, dtype=float)
    pos = np.arange(v.size) * ds_m
    dt = 2.0 * ds_m / (v[:-1] + v[1:]) if times == "trapezoid" else ds_m / v[1:]
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return xc.SpeedTrace("synthetic", "synthetic", v_ref_mps, pos, t, v, math.nan, math.nan, source="test")


def _profile(pieces: list[tuple[int, float]], v0_mps: float = 25.0, ds_m: float = 30.0) -> np.ndarray:
    """Speeds at segment boundaries: ``(n_segments, acceleration [m/s^2])`` pieces from ``v0_mps``."""
    v = [v0_mps]
    for n, a in pieces:
        for _ in range(n):
            v.append(math.sqrt(v[-1] ** 2 + 2.0 * a * ds_m))
    return np.array(v)


# ---------------------------------------------------------------------------------------------------
# Without FASTSim
# ---------------------------------------------------------------------------------------------------


def test_missing_fastsim_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "fastsim", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[fastsim\]"'):
        xc.import_fastsim()


def test_non_runs_are_refused():
    with pytest.raises(TypeError, match="SpeedTrace.from_csv"):
        xc.as_trace("sim_rp1_pi.csv")


# ---------------------------------------------------------------------------------------------------
# The vehicles
# ---------------------------------------------------------------------------------------------------


def test_shipped_file_has_a_1s_power_ramp_and_the_stated_lhv(shipped):
    assert shipped.file_pwr_ramp_lag_s == 1.0
    assert shipped.pwr_ramp_lag_s == 1.0
    assert shipped.fuel_specific_energy_j_per_kg == xc.FASTSIM_LHV_J_PER_KG
    assert not shipped.dfco_enabled
    six = shipped.with_pwr_ramp(6.0)
    assert six.pwr_ramp_lag_s == 6.0 and shipped.pwr_ramp_lag_s == 1.0


def test_matched_vehicle_has_ecocruise_body_and_fuel_cut(matched, fastsim):
    from ecocruise.model import FORD_ESCAPE_2015
    from ecocruise.plant import road_load_forces_n

    assert matched.variant == "matched"
    assert matched.mass_kg == FORD_ESCAPE_2015.powertrain.mass_kg
    assert matched.kinetic_mass_kg == matched.mass_kg  # effective mass: no separate wheel inertia
    assert matched.dfco_enabled and matched.pwr_ramp_lag_s == 1.0
    assert matched.road_load is not None and matched.road_load.residual_max_rel < 0.01
    # FASTSim's own steady road load (drag + rolling power / speed) against ecocruise's, 20..34 m/s.
    for v in (20.0, 25.0, 30.0, 34.0):
        t = np.arange(int(v) + 6, dtype=float)
        speed = np.minimum(t, v)
        cyc = fastsim.Cycle.from_dict({"time_seconds": list(t), "speed_meters_per_second": list(speed),
                                       "grade": [0.0] * t.size})
        sd = fastsim.SimDrive(matched.build(), cyc)
        sd.run()
        h = sd.to_dict()["veh"]["history"]
        f_fastsim = (h["pwr_drag_watts"][-1] + h["pwr_rr_watts"][-1]) / v
        f_eco = float(sum(road_load_forces_n(v, 0.0, FORD_ESCAPE_2015)[1:]))
        assert f_fastsim == pytest.approx(f_eco, rel=0.01)


def test_steady_cruise_economy_reproduces_the_provenance_figures(shipped, matched):
    """48.9 / 44.0 / 35.2 mpg (shipped) and 44.7 / 39.9 / 32.2 mpg (matched) at 21.6 / 25 / 30 m/s."""
    from ecocruise.model import mpg_us

    road = Road("flat", 30.0, np.zeros(200))
    expected = {"shipped": (48.9, 44.0, 35.2), "matched": (44.7, 39.9, 32.2)}
    for veh in (shipped, matched):
        for v, mpg in zip((21.6, 25.0, 30.0), expected[veh.variant], strict=True):
            run = xc.fastsim_fuel(_trace(np.full(101, v), v_ref_mps=v), road, veh)
            assert mpg_us(run.fuel_kg, run.trace_distance_m) == pytest.approx(mpg, abs=0.06)


# ---------------------------------------------------------------------------------------------------
# Driving a trace
# ---------------------------------------------------------------------------------------------------


def test_lead_in_fuel_and_distance_are_subtracted(matched):
    road = Road("flat", 30.0, np.zeros(300))
    short = _trace(np.full(101, 25.0))  # 3 km
    long = _trace(np.full(201, 25.0))  # 6 km
    a = xc.fastsim_fuel(short, road, matched)
    b = xc.fastsim_fuel(short, road, matched, lead_in_accel_mps2=0.5, lead_in_hold_s=30.0)
    c = xc.fastsim_fuel(long, road, matched)
    # The lead-in burnt and covered something, and differently for the two lead-ins ...
    assert a.lead_in_fuel_kg > 0.02 and a.lead_in_distance_m > 300.0 and a.lead_in_time_s > 25.0
    assert b.lead_in_fuel_kg > a.lead_in_fuel_kg and b.lead_in_distance_m > a.lead_in_distance_m
    # ... and none of it is in the trace's figures: independent of the lead-in, and linear in the distance.
    assert b.fuel_kg == pytest.approx(a.fuel_kg, rel=1e-9)
    assert c.fuel_kg == pytest.approx(2.0 * a.fuel_kg, rel=1e-9)
    assert a.distance_m == pytest.approx(3000.0, abs=1e-6) and a.trace_distance_m == 3000.0
    assert a.time_s == pytest.approx(120.0, abs=1e-9)
    assert a.ke_correction_kg == 0.0 and a.fuel_ke_kg == a.fuel_kg
    assert a.max_trace_miss_mps == 0.0


def test_trace_miss_raises(matched):
    road = Road("flat", 30.0, np.zeros(300))
    # 3 m/s^2 at 25-30 m/s needs about 200 kW; the engine has 125 kW.
    burst = _trace(_profile([(20, 0.0), (5, 3.0), (10, 0.0)]))
    with pytest.raises(xc.TraceMissError, match="missed the speed trace"):
        xc.fastsim_fuel(burst, road, matched)
    # A coast (fuel cut) then a tip-in: followed with the 1-s power ramp, missed with the database's 6 s.
    tip_in = _trace(_profile([(20, 0.0), (10, -0.3), (15, 0.4), (10, 0.0)]))
    run = xc.fastsim_fuel(tip_in, road, matched)
    assert run.max_trace_miss_mps <= 0.01 and run.fuel_cut_time_s > 5.0
    with pytest.raises(xc.TraceMissError):
        xc.fastsim_fuel(tip_in, road, matched.with_pwr_ramp(6.0))


def test_ascent_energy_matches_m_g_dh(matched, monkeypatch):
    # A hill (4 % up for 3 km, 3 % down for 0.6 km: +102 m); the speed varies and the times come from the end speed
    # of each segment, so FASTSim's step distance v_mean dt is not 30 m: the segment grade would mis-book.
    grade = np.concatenate([np.zeros(20), np.full(100, 0.04), np.full(20, -0.03), np.zeros(10)])
    road = Road("hill", 30.0, grade, elevation0_m=100.0)
    v = 25.0 + 4.0 * np.sin(np.arange(151) / 3.0)
    tr = _trace(v, times="end")
    steps = 0.5 * (v[:-1] + v[1:]) * np.diff(tr.time_s)
    assert np.max(np.abs(steps - 30.0)) > 0.5
    run = xc.fastsim_fuel(tr, road, matched)
    dh = float(road.elevation_m[150] - road.elevation_m[0])
    assert run.ascent.elevation_change_m == pytest.approx(dh, abs=1e-9)
    assert run.ascent.expected_j == pytest.approx(matched.mass_kg * xc.FASTSIM_GRAVITY_MPS2 * dh, rel=1e-12)
    assert abs(run.ascent.error_j) < 1.0 and run.ascent.ok
    # The check bites: with the standard 9.80665 m/s^2 the expectation moves by 0.07 % (1.4 kJ here).
    monkeypatch.setattr(xc, "FASTSIM_GRAVITY_MPS2", 9.80665)
    with pytest.raises(xc.AscentMismatchError):
        xc.fastsim_fuel(tr, road, matched)
    assert xc.fastsim_fuel(tr, road, matched, ascent_tol_j=None).ascent.error_j < -1000.0


def test_trace_must_stay_on_the_road(matched):
    with pytest.raises(ValueError, match="leaves road"):
        xc.fastsim_fuel(_trace(np.full(101, 25.0)), Road("short", 30.0, np.zeros(50)), matched)


# ---------------------------------------------------------------------------------------------------
# ecocruise's runs
# ---------------------------------------------------------------------------------------------------


def test_pi_on_rp1_fuel_is_in_a_plausible_band(rp1_runs, rp1_13km, shipped, matched):
    res = rp1_runs["PI @ 25 m/s"]
    assert res.metrics.distance_m == pytest.approx(10020.0)
    ratios = {}
    for veh in (shipped, matched):
        run = xc.fastsim_fuel(res, rp1_13km, veh)
        ratios[veh.variant] = run.fuel_ke_kg / res.metrics.fuel_ke_kg
        assert run.max_trace_miss_mps <= 0.01
        assert abs(run.ascent.error_j) < 1000.0
        assert abs(run.distance_rel_error) < 1e-4
    print(f"\nFASTSim / ecocruise fuel, PI at 25 m/s on the first 10 km of rp1: {ratios}")
    # Measured: 1.204 (shipped Escape) and 1.317 (matched body); ecocruise's map gives 53.76 mpg in steady
    # cruise at 25 m/s where FASTSim's EPA-calibrated engine gives 44.0 (shipped) and 39.9 (matched): on this
    # near-steady run the ratio follows the steady-cruise economies (1.222 and 1.347), 1.4 % and 2.2 % below.
    steady = {"shipped": 53.76 / 44.0, "matched": 53.76 / 39.9}
    tolerance = {"shipped": 0.045, "matched": 0.07}
    for variant, ratio in ratios.items():
        assert ratio == pytest.approx(steady[variant], rel=tolerance[variant]), variant
    assert ratios["matched"] > ratios["shipped"]  # heavier, more road load


def test_rank_agreement_and_savings(rp1_runs, rp1_13km, matched):
    cc = xc.crosscheck(rp1_runs.values(), rp1_13km, matched)
    assert [r.label for r in cc.rows] == list(rp1_runs)
    assert cc.pi_line_ecocruise is not None and cc.pi_line_fastsim is not None
    assert cc.pi_line_fastsim.coefficients.size == 2  # three PI runs: a straight line
    assert cc.kendall_tau_fuel == pytest.approx(1.0)
    assert math.isnan(cc.kendall_tau_saving)  # one controller besides PI
    pi = cc.row("PI @ 25 m/s")
    assert pi.is_reference and pi.saving_as_run_pct_fastsim == 0.0
    eco = cc.row("Eco-MPC @ 25 m/s")
    print(f"\nEco-MPC on rp1 (10 km) at 25 m/s, saving as run / at equal speed: ecocruise "
          f"{eco.saving_as_run_pct_ecocruise:.2f} / {eco.saving_equal_speed_pct_ecocruise:.2f} %, FASTSim "
          f"{eco.saving_as_run_pct_fastsim:.2f} / {eco.saving_equal_speed_pct_fastsim:.2f} %; fuel ratios "
          f"{cc.fuel_ratio_range}")
    for s in (eco.saving_as_run_pct_ecocruise, eco.saving_as_run_pct_fastsim, eco.saving_equal_speed_pct_ecocruise,
              eco.saving_equal_speed_pct_fastsim):
        assert 1.0 < s < 10.0
    assert not eco.extrapolated
    for r in cc.rows:
        assert r.fastsim.ascent.ok and r.fastsim.max_trace_miss_mps <= 0.01
    summary = cc.summary()
    assert summary["fastsim_version"] == xc.fastsim_version() != ""
    assert summary["lhv_j_per_kg"] == xc.FASTSIM_LHV_J_PER_KG
    json.dumps(jsonable(summary), allow_nan=False)


def test_csv_input_equals_simresult_input(rp1_runs, rp1_13km, matched, tmp_path):
    from ecocruise.evaluation import simulation_columns, write_csv

    res = rp1_runs["PI @ 25 m/s"]
    path = write_csv(tmp_path / "sim_rp1_pi.csv", simulation_columns(res))
    from_csv = xc.SpeedTrace.from_csv(path, v_ref_mps=25.0)
    from_res = xc.SpeedTrace.from_sim_result(res)
    assert (from_csv.controller, from_csv.road_name, from_csv.source) == ("pi", "rp1", str(path))
    assert from_csv.position_m.size == from_res.position_m.size == res.n_eval + 1
    for name in ("position_m", "time_s", "v_mps"):
        np.testing.assert_allclose(getattr(from_csv, name), getattr(from_res, name), rtol=1e-9)
    assert from_csv.ecocruise_fuel_kg == pytest.approx(res.metrics.fuel_kg, rel=1e-9)
    assert from_csv.ecocruise_fuel_ke_kg == pytest.approx(res.metrics.fuel_ke_kg, rel=1e-9)
    a = xc.fastsim_fuel(from_csv, rp1_13km, matched)
    b = xc.fastsim_fuel(res, rp1_13km, matched)
    for key in ("fuel_kg", "fuel_ke_kg", "distance_m", "time_s", "lead_in_fuel_kg"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), rel=1e-7), key
    assert a.ascent.energy_j == pytest.approx(b.ascent.energy_j, rel=1e-7)
    # A cross-check mixing CSV PI runs ("pi" counts as the reference) gives the same savings.
    others = [rp1_runs["PI @ 23 m/s"], rp1_runs["PI @ 27 m/s"], rp1_runs["Eco-MPC @ 25 m/s"]]
    csv_pi = xc.SpeedTrace.from_csv(path, v_ref_mps=25.0, controller="pi")
    mixed = xc.crosscheck([csv_pi, *others], rp1_13km, matched)
    plain = xc.crosscheck([res, *others], rp1_13km, matched)
    r_mixed, r_plain = mixed.row("Eco-MPC @ 25 m/s"), plain.row("Eco-MPC @ 25 m/s")
    for key in ("saving_as_run_pct_ecocruise", "saving_as_run_pct_fastsim", "saving_equal_speed_pct_ecocruise",
                "saving_equal_speed_pct_fastsim"):
        assert getattr(r_mixed, key) == pytest.approx(getattr(r_plain, key), abs=1e-6), key
    assert mixed.rows[0].is_reference


def test_cli_crosscheck_reads_simulate_out_folders(rp1_13km, vehicle_path, tmp_path, capsys):
    from ecocruise.cli import main

    road_csv = tmp_path / "rp1_13km.csv"
    road_csv.write_text("distance_m,grade\n" + "".join(
        f"{i * rp1_13km.ds_m:.1f},{float(g)!r}\n" for i, g in enumerate(np.append(rp1_13km.grade, rp1_13km.grade[-1]))))
    dirs = []
    for controller, v in (("pi", 23), ("pi", 25), ("pi", 27), ("lmpc", 25)):
        d = tmp_path / f"{controller}{v}"
        assert main(["simulate", "--road", str(road_csv), "--v-ref", str(v), "--controller", controller,
                     "--out", str(d), "--json"]) == 0
        dirs.append(str(d))
    capsys.readouterr()
    assert main(["crosscheck", *dirs, "--fastsim-vehicle", str(vehicle_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (road,) = out["roads"]
    assert {r["label"] for r in road["runs"]} >= {"PI @ 25 m/s", "Eco-MPC @ 25 m/s"}
    assert 1.0 < road["fuel_ratio_min"] <= road["fuel_ratio_max"] < 1.6  # FASTSim's map burns more
    assert road["kendall_tau_fuel"] > 0.5
    # A folder without a run, and a run without its description, are one-line errors.
    (tmp_path / "empty").mkdir()
    assert main(["crosscheck", str(tmp_path / "empty"), "--json"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    (tmp_path / "pi23" / next(p.name for p in (tmp_path / "pi23").glob("*.json"))).unlink()
    assert main(["crosscheck", dirs[0], "--json"]) == 2
    assert "description" in capsys.readouterr().err
