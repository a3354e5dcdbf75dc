"""The `ecocruise` command: one JSON object under --json, one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ecocruise import __version__
from ecocruise.cli import main

SHARED_ROADS = Path(__file__).resolve().parents[2] / "shared" / "roads"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_roads_json_lists_builtins(capsys):
    code, out, _ = run(capsys, "roads", "--json")
    assert code == 0
    payload = json.loads(out)
    names = {r["name"] for r in payload["roads"]}
    assert {"trp", "rp1", "rp2", "arp", "flat"} <= names
    trp = next(r for r in payload["roads"] if r["name"] == "trp")
    assert trp["length_m"] == pytest.approx(270_000.0)


def test_road_json_is_one_object(capsys, tmp_path):
    png = tmp_path / "arp.png"
    code, out, _ = run(capsys, "road", "arp", "--json", "--plot", str(png))
    assert code == 0
    assert out.count("\n") == 1
    payload = json.loads(out)
    assert payload["length_m"] == pytest.approx(20_040.0, abs=60.0)
    assert -0.051 < payload["grade_min"] < 0 < payload["grade_max"] < 0.051
    assert payload["elevation_gain_m"] > 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.skipif(not SHARED_ROADS.is_dir(), reason="../shared/roads is absent (a user's clone)")
def test_road_i70_figures(capsys):
    code, out, _ = run(capsys, "road", str(SHARED_ROADS / "i70_golden_to_vail.csv"), "--json")
    assert code == 0
    payload = json.loads(out)
    assert payload["length_m"] == pytest.approx(139_700.0, rel=0.005)
    assert -0.085 < payload["grade_min"] < -0.05 and 0.05 < payload["grade_max"] < 0.085


@pytest.mark.parametrize("content,fragment", [
    ("distance_m,elevation_m\n0,1\n30,abc\n", "abc"),
    ("a,b\n0,1\n30,2\n", "distance_m"),
    ("distance_m,grade_percent\n0,1\n", "two"),
])
def test_malformed_csv_one_line_exit_2(capsys, tmp_path, content, fragment):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    code, out, err = run(capsys, "road", str(bad), "--json")
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("ecocruise: error:")
    assert "bad.csv" in err and fragment in err


def test_missing_file_and_unknown_road(capsys, tmp_path):
    code, _, err = run(capsys, "road", str(tmp_path / "nope.csv"))
    assert code == 2 and "nope.csv" in err and err.count("\n") == 1
    code, _, err = run(capsys, "road", "atlantis")
    assert code == 2 and "atlantis" in err


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["road"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.fixture(scope="module")
def short_road_csv(tmp_path_factory) -> Path:
    """A 9 km hilly road written as a grade CSV (exercises the file path of every command)."""
    from ecocruise.model import synthetic_road, write_csv_road

    path = tmp_path_factory.mktemp("roads") / "hills.csv"
    write_csv_road(synthetic_road("rp1").segment(12_000, 21_000, name="hills"), path)
    return path


DP_KEYS = {"road", "v_ref_mps", "method", "distance_m", "time_s", "avg_speed_mps", "fuel_kg", "fuel_l_per_100km",
           "mpg", "runtime_s"}
SIM_KEYS = {"road", "controller", "v_ref_mps", "distance_m", "time_s", "avg_speed_mps", "fuel_kg",
            "fuel_l_per_100km", "mpg", "gear_shifts", "solve_ms_median", "solve_ms_p99", "solver_fallbacks"}


def test_dp_json_and_frontier(capsys, short_road_csv, tmp_path):
    code, out, _ = run(capsys, "dp", "--road", str(short_road_csv), "--v-ref", "30", "--frontier", "29.5,30,30.5",
                       "--out", str(tmp_path), "--json")
    assert code == 0
    payload = json.loads(out)
    assert DP_KEYS <= payload.keys()
    assert payload["avg_speed_mps"] >= 30.0 - 1e-6
    assert payload["distance_m"] == pytest.approx(9000.0)
    fuel = [p["fuel_kg"] for p in payload["frontier"]]
    assert fuel == sorted(fuel)  # faster costs more fuel
    assert len(payload["files"]) == 2 and all(Path(f).stat().st_size > 0 for f in payload["files"])


def test_dp_impossible_bounds_exit_2(capsys, short_road_csv):
    code, out, err = run(capsys, "dp", "--road", str(short_road_csv), "--v-ref", "30", "--v-min", "31", "--json")
    assert code == 2 and out == "" and err.count("\n") == 1


def test_simulate_json_keys(capsys, short_road_csv, tmp_path):
    for controller in ("pi", "lmpc"):
        code, out, _ = run(capsys, "simulate", "--road", str(short_road_csv), "--v-ref", "30", "--controller",
                           controller, "--out", str(tmp_path), "--json")
        assert code == 0
        payload = json.loads(out)
        assert SIM_KEYS <= payload.keys()
        assert payload["distance_m"] == pytest.approx(6000.0)
        assert payload["mpg"] > 20
    assert (tmp_path / "sim_hills_lmpc.csv").stat().st_size > 0


def test_inverse_json(capsys, short_road_csv, tmp_path):
    code, out, _ = run(capsys, "inverse", "--road", str(short_road_csv), "--v-ref", "30", "--formulation", "paper",
                       "--json")
    assert code == 0
    payload = json.loads(out)
    assert payload["n_windows"] == 300 - 60 + 1
    assert 0 <= payload["gamma_zero_fraction"] <= 1 and payload["gamma_p95"] >= payload["gamma_median"] >= 0


def test_inverse_eco_is_the_default(capsys, short_road_csv, tmp_path):
    code, out, _ = run(capsys, "inverse", "--road", str(short_road_csv), "--v-ref", "30", "--out", str(tmp_path),
                       "--json")
    assert code == 0
    payload = json.loads(out)
    assert payload["formulation"] == "eco" and payload["n_windows"] == 300 - 60 + 1
    lam0 = payload["lambda0_kg_s"]
    # The recovered price of time sits near the steady-cruise price lambda0 (within the tuned band).
    assert 0.8 * lam0 < payload["lambda_median_kg_s"] < 1.5 * lam0
    assert payload["lambda_p05_kg_s"] <= payload["lambda_median_kg_s"] <= payload["lambda_p95_kg_s"]
    rows = (tmp_path / "lambda_hills.csv").read_text().splitlines()
    assert rows[0].startswith("position_m,lambda_kg_s,lambda_ratio") and len(rows) == 301
    assert (tmp_path / "lambda_hills.png").stat().st_size > 0
    code, _, err = run(capsys, "inverse", "--road", str(short_road_csv), "--v-ref", "30", "--terminal-weight", "1")
    assert code == 2 and "paper" in err and err.count("\n") == 1


def test_simulate_road_shorter_than_preview_exit_2(capsys, tmp_path):
    short = tmp_path / "short.csv"
    short.write_text("distance_m,grade_percent\n0,0\n900,1\n1500,0\n")
    code, _, err = run(capsys, "simulate", "--road", str(short), "--v-ref", "30", "--controller", "lmpc")
    assert code == 2 and "short.csv" in err and "shorter" in err and err.count("\n") == 1


def test_bench_json_keys(capsys):
    code, out, _ = run(capsys, "bench", "--steps", "20", "--no-ipopt", "--lmpc-only", "--json")
    assert code == 0
    payload = json.loads(out)
    assert {"lmpc_step_ms_median", "lmpc_step_ms_p99", "ipopt_step_ms_median", "speedup_vs_ipopt",
            "max_rel_objective_diff"} <= payload.keys()
    assert 0 < payload["lmpc_step_ms_median"] <= payload["lmpc_step_ms_p99"]
    assert payload["n_fallbacks"] == 0


# -- bad input is found before the work, in one line --------------------------------------------------------

def _one_error_line(code: int, out: str, err: str, fragment: str) -> None:
    assert code == 2, err
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("ecocruise: error:"), err
    assert fragment in err, err


@pytest.mark.parametrize("argv,fragment", [
    (["simulate", "--road", "rp1", "--v-ref", "inf", "--controller", "pi"], "must be a finite number"),
    (["simulate", "--road", "rp1", "--v-ref", "nan", "--controller", "pi"], "must be a finite number"),
    (["dp", "--road", "rp1", "--v-ref", "30", "--frontier", "29,inf"], "finite number"),
    (["reproduce", "--quick", "--set-points", "20,nan"], "finite number"),
])
def test_non_finite_numbers_are_refused(capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--json"])
    out, err = capsys.readouterr()
    _one_error_line(int(exc.value.code), out, err, fragment)


@pytest.mark.parametrize("command", [
    ["dp", "--road", "rp1", "--v-ref", "30"],
    ["inverse", "--road", "rp1", "--v-ref", "30"],
    ["simulate", "--road", "rp1", "--v-ref", "30", "--controller", "pi"],
    ["train", "--quick"],
    ["reproduce", "--quick"],
])
def test_an_output_path_that_is_a_file_fails_before_the_work(capsys, tmp_path, command):
    taken = tmp_path / "taken"
    taken.write_text("x")
    code, out, err = run(capsys, *command, "--out", str(taken), "--json")
    _one_error_line(code, out, err, "exists and is not a folder")
    assert taken.read_text() == "x"


def test_a_plot_path_that_is_a_folder_is_refused_without_a_temporary_name(capsys, tmp_path):
    code, out, err = run(capsys, "road", "arp", "--plot", str(tmp_path), "--json")
    _one_error_line(code, out, err, "is a folder")
    assert ".tmp" not in err and list(tmp_path.iterdir()) == []


def test_an_unusable_cache_folder_is_one_line_and_leaves_nothing(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("ECOCRUISE_CACHE", "/proc/ecocruise-cache")
    code, out, err = run(capsys, "simulate", "--road", "rp1", "--v-ref", "30", "--controller", "atmpc",
                         "--formulation", "paper", "--json")
    _one_error_line(code, out, err, "cache folder /proc/ecocruise-cache (ECOCRUISE_CACHE) is unusable")
    assert not Path("/proc/ecocruise-cache").exists()
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setenv("ECOCRUISE_CACHE", str(blocked / "cache"))
    code, out, err = run(capsys, "train", "--quick", "--json")
    _one_error_line(code, out, err, "is unusable")


def test_simulate_eco_formulation_holds_the_set_speed_and_coasts(capsys):
    code, out, err = run(capsys, "simulate", "--road", "arp", "--v-ref", "25", "--controller", "lmpc",
                         "--formulation", "eco", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["controller"] == "Eco-MPC" and d["solver_failures"] == 0
    assert abs(d["avg_speed_mps"] - 25.0) < 0.1 and d["coast_entries"] > 0
    assert d["neutral_time_s"] + d["fuel_cut_time_s"] > 0 and d["neutral_distance_m"] >= 0
    code, out, err = run(capsys, "simulate", "--road", "arp", "--v-ref", "25", "--controller", "lmpc", "--json")
    assert code == 0 and json.loads(out)["controller"] == "Eco-MPC", "eco is the default formulation"


def test_bench_without_casadi_says_why_ipopt_is_skipped(capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "casadi" else real(name, *a))
    code, out, err = run(capsys, "bench", "--steps", "10", "--lmpc-only", "--json")
    assert code == 0, err
    assert "IPOPT skipped: CasADi is not installed" in err
    assert "bench" in json.loads(out)["ipopt_skipped"]


@pytest.mark.parametrize("argv", [
    ["simulate", "--road", "rp1", "--v-ref", "100", "--controller", "pi"],
    ["dp", "--road", "rp1", "--v-ref", "100"],
    ["reproduce", "--quick", "--road", "rp1", "--v-ref", "60"],
    ["simulate", "--road", "rp1", "--v-ref", "-3", "--controller", "pi"],
])
def test_impossible_set_points_are_refused_before_the_work(capsys, argv):
    code, out, err = run(capsys, *argv, "--json")
    _one_error_line(code, out, err, "--v-ref")


def test_simulate_takes_the_dps_method_and_bounds(capsys, short_road_csv):
    base = ["simulate", "--road", str(short_road_csv), "--v-ref", "25", "--json"]
    code, out, err = run(capsys, *base, "--controller", "dp")
    assert code == 0, err
    lagrange = json.loads(out)
    code, out, err = run(capsys, *base, "--controller", "dp", "--dp-method", "exact")
    assert code == 0, err
    exact = json.loads(out)
    assert exact["controller"] == lagrange["controller"] == "DP"
    # --dp-method reaches the DP: the exact method (the per-step average bounds enforced, values interpolated)
    # replays 0.071 % below the Lagrange plan on this road (0.18846 against 0.18859 kg), 0.013 m/s slower.
    assert exact["fuel_kg"] < lagrange["fuel_kg"]
    assert exact["fuel_kg"] == pytest.approx(lagrange["fuel_kg"], rel=2.1e-3)
    assert exact["avg_speed_mps"] == pytest.approx(lagrange["avg_speed_mps"], abs=0.04)
    assert abs(exact["avg_speed_mps"] - 25.0) < 0.66  # measured +0.221 m/s
    # A narrower speed band reaches the DP that PT-Eco-MPC learns from.
    code, out, err = run(capsys, *base, "--controller", "ptmpc", "--v-min", "24.5", "--v-max", "25.5")
    assert code == 0, err
    assert json.loads(out)["controller"] == "PT-Eco-MPC"
    code, out, err = run(capsys, *base, "--controller", "dp", "--v-min", "26")
    _one_error_line(code, out, err, "26")


@pytest.mark.parametrize("argv,fragment", [
    (["roads", "--bogus"], "unrecognized arguments"),
    (["road", "no-such-road"], "no-such-road"),
    (["dp", "--road", "rp1", "--v-ref", "30", "--v-min", "31"], "31"),
    (["inverse", "--road", "rp1", "--v-ref", "-5"], "-5"),
    (["simulate", "--road", "rp1", "--v-ref", "30", "--controller", "lmpc", "--lambda", "-1"], "--lambda"),
    (["simulate", "--road", "rp1", "--v-ref", "100", "--controller", "pi"], "sustain"),
    (["train", "--epochs", "0", "--length-km", "12"], "max_epochs"),
    (["bench", "--steps", "3"], "--steps"),
    (["reproduce", "--road", "rp1"], "pairs"),
])
def test_every_command_reports_bad_input_in_one_line(capsys, tmp_path, monkeypatch, argv, fragment):
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "cache"))
    try:
        code = main([*argv, "--json"])
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    _one_error_line(code, out, err, fragment)


# ---------------------------------------------------------------------------------------------------
# Vehicles: the built-ins, a vehicle's figures, --vehicle on the commands
# ---------------------------------------------------------------------------------------------------

def test_vehicles_lists_the_builtins(capsys):
    code, out, _ = run(capsys, "vehicles", "--json")
    assert code == 0 and out.count("\n") == 1
    rows = {r["key"]: r for r in json.loads(out)["vehicles"]}
    assert {"paper-escape", "crossover-1p4t"} <= rows.keys()
    assert rows["paper-escape"]["fuel_map_kind"] == "polynomial"
    assert rows["crossover-1p4t"]["fuel_map_kind"] == "tabulated"


def test_vehicle_figures_plot_and_template(capsys, tmp_path):
    png, toml = tmp_path / "map.png", tmp_path / "mine.toml"
    code, out, err = run(capsys, "vehicle", "crossover-1p4t", "--plot", str(png), "--write", str(toml), "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["key"] == "crossover-1p4t" and d["peak_brake_efficiency"] < 0.38
    assert [c["speed_mps"] for c in d["cruise"]] == [20.0, 25.0, 30.0]
    # The built-in's independent checks ran (FASTSim's skipped where it or shared/ is absent, never failed).
    checks = d["checks"]["results"]
    assert d["checks"]["reference"] == "escape" and checks
    for c in checks:
        assert c["skipped"] or c["held"] in (True, False)
    assert png.read_bytes()[:4] == b"\x89PNG"
    # The written file is a vehicle file of the same vehicle: read back, it is the built-in.
    code, out, _ = run(capsys, "vehicle", str(toml), "--json", "--no-checks")
    assert code == 0 and json.loads(out)["key"] == "crossover-1p4t" and "checks" not in json.loads(out)
    code, out, err = run(capsys, "vehicle", str(toml), "--reference", "nope", "--json")
    assert code == 2 and out == "" and "unknown reference set" in err and err.count("\n") == 1


def test_a_bad_vehicle_file_is_one_line_naming_file_and_field(capsys, tmp_path, short_road_csv):
    from ecocruise.model import builtin_vehicle, vehicle_to_toml

    bad = tmp_path / "heavy.toml"
    bad.write_text(vehicle_to_toml(builtin_vehicle("paper-escape")).replace("mass_kg = 2000.0", "mass_kg = -5.0"))
    for argv in (("vehicle", str(bad)),
                 ("simulate", "--road", str(short_road_csv), "--v-ref", "30", "--controller", "pi", "--vehicle",
                  str(bad)),
                 ("dp", "--road", str(short_road_csv), "--v-ref", "30", "--vehicle", str(bad)),
                 ("reproduce", "--quick", "--out", str(tmp_path / "out"), "--vehicle", str(bad))):
        code, out, err = run(capsys, *argv, "--json")
        assert code == 2 and out == "" and err.count("\n") == 1, argv
        assert "heavy.toml" in err and "mass_kg" in err
    code, out, err = run(capsys, "simulate", "--road", str(short_road_csv), "--v-ref", "30", "--controller", "pi",
                         "--vehicle", "no-such-car", "--json")
    assert code == 2 and "paper-escape" in err


def test_simulate_and_dp_run_the_vehicle_given(capsys, short_road_csv):
    fuel = {}
    for veh in ("paper-escape", "crossover-1p4t"):
        code, out, err = run(capsys, "simulate", "--road", str(short_road_csv), "--v-ref", "25", "--controller",
                             "lmpc", "--vehicle", veh, "--json")
        assert code == 0, err
        d = json.loads(out)
        assert abs(d["avg_speed_mps"] - 25.0) < 0.1 and d["solver_failures"] == 0
        fuel[veh] = d["fuel_ke_kg"]
        code, out, err = run(capsys, "dp", "--road", str(short_road_csv), "--v-ref", "25", "--vehicle", veh, "--json")
        assert code == 0, err
        assert json.loads(out)["vehicle"].startswith("2015" if veh == "paper-escape" else "Compact crossover")
    # The measured engine (37 % peak efficiency) burns more than the paper's polynomial (47 %), even in the
    # crossover's lighter body with 9 % less road load.
    assert fuel["crossover-1p4t"] > 1.05 * fuel["paper-escape"]


def test_a_malformed_vecto_or_alpha_file_is_one_line_naming_it(capsys, tmp_path):
    # A vehicle file whose engine comes from VECTO or ALPHA files: a bad one is named, with its field, in one line.
    import shutil

    data = Path(__file__).resolve().parents[1] / "src" / "ecocruise" / "data"
    shutil.copytree(data / "vecto_40t_long_haul", tmp_path / "vecto")
    truck = (data / "vehicles" / "truck-40t.toml").read_text().replace('"../vecto_40t_long_haul"', '"vecto"')
    (tmp_path / "truck.toml").write_text(truck)
    code, out, _ = run(capsys, "vehicle", str(tmp_path / "truck.toml"), "--json", "--no-checks")
    assert code == 0 and json.loads(out)["name"].startswith("40 t long-haul truck")
    vfld = tmp_path / "vecto" / "40t_Long_Haul_Truck.vfld"
    vfld.write_text(vfld.read_text(encoding="utf-8-sig").replace("1000,2300,-160", "1000,nan,-160"))
    code, out, err = run(capsys, "vehicle", str(tmp_path / "truck.toml"), "--json")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "truck.toml: fuel_map.file" in err and "40t_Long_Haul_Truck.vfld" in err and "Mfull" in err
    shutil.copy(data / "engines" / "alpha_2016_2p5l_turbo_tier2.m", tmp_path / "engine.m")
    car = (data / "vehicles" / "crossover-1p4t.toml").read_text().replace(
        '"../engines/alpha_2016_2p5l_turbo_tier2.m"', '"engine.m"')
    (tmp_path / "car.toml").write_text(car)
    m = tmp_path / "engine.m"
    m.write_text(m.read_text().replace("engine.full_throttle_torque_Nm", "engine.full_throttle_torque_XX"))
    code, out, err = run(capsys, "vehicle", str(tmp_path / "car.toml"), "--json")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "car.toml: fuel_map.file" in err and "engine.m" in err and "full_throttle_torque_Nm" in err
