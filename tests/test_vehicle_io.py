"""Vehicle files: the format's round trip, the built-in vehicles and one-line errors for bad files."""

from __future__ import annotations

import csv
import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecocruise.model import (
    BUILTIN_VEHICLES,
    FORD_ESCAPE_2015,
    FORMAT_VERSION,
    HONEST_COAST,
    IDEAL_COAST,
    CoastModel,
    PolynomialFuelMap,
    Powertrain,
    ShiftSchedule,
    TabulatedFuelMap,
    TorqueConverter,
    VehicleFileError,
    VehicleParams,
    builtin_vehicle,
    engine_fuel_rate_kg_h,
    load_vehicle,
    parse_vehicle,
    read_vehicle,
    rpm_to_rad_s,
    vehicle_key,
    vehicle_to_toml,
    write_vehicle,
)

ENGINES = Path(__file__).resolve().parents[1].parent / "shared" / "engines"

PAPER_TEXT = vehicle_to_toml(FORD_ESCAPE_2015)


#: The retired built-in "SUV with a scaled 1.9 L engine map", kept as a test file: a measured BSFC map table.
SUV_FILE = Path(__file__).resolve().parent / "data" / "suv-1p9l-map.toml"


def _suv() -> VehicleParams:
    return read_vehicle(SUV_FILE)


def _suv_text() -> str:
    return vehicle_to_toml(_suv())


# ---------------------------------------------------------------------------------------------------
# Round trip
# ---------------------------------------------------------------------------------------------------

def test_builtin_paper_escape_is_the_paper_vehicle() -> None:
    assert builtin_vehicle("paper-escape") == FORD_ESCAPE_2015
    assert load_vehicle("paper-escape") is builtin_vehicle("paper-escape")  # cached


def test_paper_vehicle_round_trips() -> None:
    assert parse_vehicle(PAPER_TEXT) == FORD_ESCAPE_2015
    assert parse_vehicle(vehicle_to_toml(FORD_ESCAPE_2015, description='a "quoted"\nmulti-line text""')) \
        == FORD_ESCAPE_2015


def test_file_covers_every_dataclass_field() -> None:
    # A field added to a dataclass must get a key, or the file would silently load its default.
    data = tomllib.loads(_suv_text())
    pt = data["powertrain"]
    keys = {k for k in pt if k not in ("full_load", "motoring", "coasting")}
    keys |= {{"speed_rpm": "full_load_rpm", "torque_nm": "full_load_nm"}[k] for k in pt["full_load"]}
    keys |= {f"motoring_{k}" for k in pt["motoring"]}
    keys |= set(pt["coasting"])
    # fuel_cut_min_speed_rad_s and brake_max_n are left out at their defaults (the car's), like the interruption.
    assert keys | {"shift", "converter", "fuel_cut_min_speed_rad_s", "brake_max_n"} == {
        f.name for f in dataclasses.fields(Powertrain)}
    # traction_interruption_s is left out at 0 (a powershift), so the files of automatics stay as they were.
    assert set(data["shift_schedule"]) | {"traction_interruption_s"} == {
        f.name for f in dataclasses.fields(ShiftSchedule)}
    assert set(data["torque_converter"]) == {f.name for f in dataclasses.fields(TorqueConverter)}
    assert set(data["fuel_map"]) - {"kind"} == {f.name for f in dataclasses.fields(TabulatedFuelMap)}
    poly = tomllib.loads(PAPER_TEXT)["fuel_map"]
    assert set(poly) - {"kind"} == {f.name for f in dataclasses.fields(PolynomialFuelMap)}
    top = {k for k in tomllib.loads(PAPER_TEXT)["road_load"]} | {"fuel_map", "powertrain", "name"}
    # The coast model is a modelling convention, not a property of the vehicle: never in the file.
    assert top | {"coast_model"} == {f.name for f in dataclasses.fields(VehicleParams)}


_text = st.text(max_size=40)


@st.composite
def _tabulated(draw: st.DrawFn) -> TabulatedFuelMap:
    n = draw(st.integers(2, 5))
    m = draw(st.integers(2, 5))
    w0 = draw(st.floats(300.0, 1000.0))
    speeds = [w0]
    for _ in range(n - 1):
        speeds.append(speeds[-1] + draw(st.floats(100.0, 1500.0)))
    t0 = draw(st.floats(5.0, 40.0))
    torques = [t0]
    for _ in range(m - 1):
        torques.append(torques[-1] + draw(st.floats(5.0, 60.0)))
    quantity = draw(st.sampled_from(["bsfc_g_per_kwh", "fuel_rate_g_per_s"]))
    rows = []
    for w in speeds:
        # BSFC = a/T + b: the fuel rate (a + b T) w is a Willans line, positive at zero torque; the loads above the
        # two lowest, which the zero-torque extrapolation does not use, get some noise.
        a = draw(st.floats(500.0, 20000.0))
        b = draw(st.floats(150.0, 400.0))
        row = []
        for j, t in enumerate(torques):
            bsfc = (a / t + b) * (draw(st.floats(0.8, 1.25)) if j >= 2 else 1.0)
            row.append(bsfc if quantity == "bsfc_g_per_kwh" else bsfc * t * w * math.pi / 30.0 / 3.6e6)
        rows.append(tuple(row))
    return TabulatedFuelMap(speed_rpm=tuple(speeds), torque_nm=tuple(torques), values=tuple(rows), quantity=quantity,
                            torque_scale=draw(st.floats(0.3, 3.0)),
                            lower_heating_value_mj_per_kg=draw(st.floats(38.0, 46.0)),
                            fuel_density_kg_per_l=draw(st.floats(0.7, 0.85)), source=draw(_text))


@st.composite
def _polynomial(draw: st.DrawFn) -> PolynomialFuelMap:
    coef = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
    return PolynomialFuelMap(lambda0=draw(coef), lambda1=draw(coef), lambda2=draw(coef),
                             lambda3=draw(st.floats(1e-300, 1.0)), lambda4=draw(coef), lambda5=draw(coef))


@st.composite
def _vehicles(draw: st.DrawFn) -> VehicleParams:
    base = FORD_ESCAPE_2015.powertrain
    mass = draw(st.floats(800.0, 4000.0))
    radius = draw(st.floats(0.25, 0.45))
    eta = draw(st.floats(0.7, 1.0))
    alpha0 = draw(st.floats(0.001, 0.01))
    # final_drive so that the driveline implies alpha0 (the vehicle checks it to 0.1 %).
    final_drive = alpha0 * radius * mass / (base.gear_ratios[-1] * eta)
    load_scale = draw(st.floats(1.0, 2.0))
    pt = dataclasses.replace(
        base, mass_kg=mass, wheel_radius_m=radius, driveline_efficiency=eta, final_drive=final_drive,
        full_load_nm=tuple(x * load_scale for x in base.full_load_nm),
        motoring_nm_at_idle=draw(st.floats(0.0, 20.0)), motoring_nm_per_rad_s=draw(st.floats(0.0, 0.1)),
        motoring_nm_per_rad_s2=draw(st.floats(0.0, 1e-4)), engine_inertia_kgm2=draw(st.floats(0.05, 0.5)),
        torque_time_constant_s=draw(st.floats(0.01, 0.5)),
        converter=dataclasses.replace(base.converter, k_factor=draw(st.floats(8.0, 25.0))),
        shift=dataclasses.replace(base.shift, min_time_in_gear_s=draw(st.floats(0.0, 5.0))),
        idle_fuel_kg_h=draw(st.floats(0.05, 3.0)), neutral_coasting=(neutral := draw(st.booleans())),
        # A file that forbids neutral states no re-engagement time: it loads with the default (unused).
        neutral_reengage_s=draw(st.floats(0.05, 3.0)) if neutral else base.neutral_reengage_s)
    resist = st.floats(0.0, 1.0)
    return VehicleParams(alpha0=alpha0, alpha1=draw(st.floats(1.0, 20.0)), alpha2=draw(resist), alpha3=draw(resist),
                         alpha4=draw(st.floats(0.0, 1e-2)), fuel_map=draw(st.one_of(_polynomial(), _tabulated())),
                         powertrain=pt, name=draw(_text))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(vehicle=_vehicles(), description=st.text(max_size=60))
def test_random_vehicles_round_trip(vehicle: VehicleParams, description: str) -> None:
    text = vehicle_to_toml(vehicle, description=description)
    assert parse_vehicle(text) == vehicle
    assert vehicle_key(vehicle).startswith("custom-")


def test_write_and_read_vehicle(tmp_path: Path) -> None:
    suv = builtin_vehicle("crossover-1p4t")
    path = write_vehicle(suv, tmp_path / "sub" / "suv.toml", description="copy")
    assert read_vehicle(path) == suv
    assert load_vehicle(path) == suv
    assert load_vehicle(str(path)) == suv
    assert load_vehicle(suv) is suv
    assert [p.name for p in path.parent.iterdir()] == ["suv.toml"]  # no temporary file left behind


# ---------------------------------------------------------------------------------------------------
# Built-ins
# ---------------------------------------------------------------------------------------------------

def test_builtin_names_and_keys() -> None:
    assert set(BUILTIN_VEHICLES) == {"paper-escape", "crossover-1p4t", "truck-40t"}
    for name in BUILTIN_VEHICLES:
        assert vehicle_key(builtin_vehicle(name)) == name
        assert vehicle_key(load_vehicle(name)) == name
    assert vehicle_key(FORD_ESCAPE_2015) == "paper-escape"
    custom = dataclasses.replace(FORD_ESCAPE_2015, alpha2=0.06)
    key = vehicle_key(custom)
    assert key.startswith("custom-") and len(key) == len("custom-") + 8
    int(key.removeprefix("custom-"), 16)
    assert vehicle_key(dataclasses.replace(FORD_ESCAPE_2015, alpha2=0.06)) == key  # stable
    assert vehicle_key(dataclasses.replace(FORD_ESCAPE_2015, alpha2=0.061)) != key


def test_suv_vehicle_loads() -> None:
    suv = _suv()
    paper = FORD_ESCAPE_2015
    assert isinstance(suv.fuel_map, TabulatedFuelMap)
    assert suv.name == "SUV with a scaled 1.9 L engine map"
    assert suv.fuel_map.quantity == "bsfc_g_per_kwh"
    assert suv.fuel_map.torque_scale == 249.5 / 165.36
    assert "ADVISOR" not in suv.name and "FC_SI95" in suv.fuel_map.source
    # Everything but the engine is the paper's.
    assert [getattr(suv, f"alpha{i}") for i in range(5)] == [getattr(paper, f"alpha{i}") for i in range(5)]
    engine = ("full_load_rpm", "full_load_nm", "max_speed_rad_s", "motoring_nm_at_idle", "motoring_nm_per_rad_s",
              "motoring_nm_per_rad_s2", "idle_fuel_kg_h")
    assert dataclasses.replace(suv.powertrain, **{k: getattr(paper.powertrain, k) for k in engine}) \
        == paper.powertrain
    assert suv.powertrain.peak_torque_nm == pytest.approx(249.5, rel=1e-12)
    assert suv.powertrain.max_speed_rad_s == pytest.approx(float(rpm_to_rad_s(6000.0)), rel=1e-15)
    # The vehicle works: a sane fuel rate at 25 m/s on the level.
    rate = suv.fuel_rate_kg_h(25.0, suv.equilibrium_torque_nm(25.0))
    assert 2.0 < float(rate) < 10.0


@pytest.mark.skipif(not ENGINES.is_dir(), reason="shared/engines (the measured 1.9 L map) is not present")
def test_suv_map_is_the_measured_csv() -> None:
    with (ENGINES / "saturn_1p9l_dohc_bsfc.csv").open(newline="") as f:
        bsfc = list(csv.DictReader(f))
    with (ENGINES / "saturn_1p9l_dohc_full_load.csv").open(newline="") as f:
        full = list(csv.DictReader(f))
    speeds = sorted({float(r["speed_rpm"]) for r in bsfc})
    torques = sorted({float(r["torque_nm"]) for r in bsfc})
    assert torques[-1] == 171.6  # the padding row, above the full-load curve
    torques = torques[:-1]
    grid = {(float(r["speed_rpm"]), float(r["torque_nm"])): float(r["bsfc_g_per_kwh"]) for r in bsfc}
    fm = _suv().fuel_map
    assert fm.speed_rpm == tuple(speeds) and len(speeds) == 12
    assert fm.torque_nm == tuple(torques) and len(torques) == 10
    assert fm.values == tuple(tuple(grid[(w, t)] for t in torques) for w in speeds)
    fl_nm = [float(r["torque_nm"]) for r in full]
    scale = 249.5 / max(fl_nm)
    assert fm.torque_scale == scale
    pt = _suv().powertrain
    assert pt.full_load_rpm == tuple(float(r["speed_rpm"]) for r in full)
    assert pt.full_load_nm == tuple(x * scale for x in fl_nm)
    w_max = 6000.0 * math.pi / 30.0
    k = 4.448 / 3.281 * 1.9 * 61.02 / 24.0 * scale
    assert pt.motoring_nm_at_idle == 0.0
    assert pt.motoring_nm_per_rad_s == pytest.approx(k * 14.0 / w_max, rel=1e-15)
    assert pt.motoring_nm_per_rad_s2 == pytest.approx(k * 9.0 / w_max ** 2, rel=1e-15)


# ---------------------------------------------------------------------------------------------------
# The physical road-load form
# ---------------------------------------------------------------------------------------------------

def test_physical_road_load_form() -> None:
    p = FORD_ESCAPE_2015
    m = p.powertrain.mass_kg
    g = p.alpha1
    physical = (f"gravity_mps2 = {g!r}\nrolling_resistance = {p.alpha2 / g!r}\n"
                f"linear_loss_n_per_mps = {p.alpha3 * m!r}\nrho_cd_a_kg_per_m = {2 * m * p.alpha4!r}\n")
    head, rest = PAPER_TEXT.split("[road_load]\n")
    rest = rest[rest.index("\n[powertrain]"):]
    v = parse_vehicle(head + "[road_load]\n" + physical + rest)
    for i in range(5):
        assert getattr(v, f"alpha{i}") == pytest.approx(getattr(p, f"alpha{i}"), rel=1e-12, abs=0.0)
    assert v.powertrain == p.powertrain and v.fuel_map == p.fuel_map


# ---------------------------------------------------------------------------------------------------
# Bad files
# ---------------------------------------------------------------------------------------------------

def _edit(text: str, old: str, new: str, after: str = "") -> str:
    """``text`` with the first ``old`` after ``after`` replaced by ``new`` (which must be there)."""
    start = text.index(after) if after else 0
    i = text.index(old, start)
    return text[:i] + new + text[i + len(old):]


_SHIFT_LINES = ("upshift_light_mps = [4.5, 7.5, 11.0, 14.5, 18.0]",
                "upshift_heavy_mps = [13.0, 20.0, 30.0, 38.0, 45.0]",
                "downshift_light_mps = [2.5, 5.0, 8.0, 10.5, 13.0]",
                "downshift_heavy_mps = [6.0, 11.0, 17.0, 20.0, 18.5]")


def _five_gear_shift_schedule(text: str) -> str:
    for line in _SHIFT_LINES:
        text = _edit(text, line, line[: line.rindex(",")] + "]")
    return text


def _no_alphas(text: str) -> str:
    head, rest = text.split("[road_load]\n")
    return head + "[road_load]\n" + rest[rest.index("\n[powertrain]"):]


def _drop_table(text: str, header: str) -> str:
    """``text`` without the table ``header`` (and the comment lines just above it)."""
    i = text.index(header)
    i = text.rindex("\n\n", 0, i) + 2
    j = text.index("\n\n", i)
    return text[:i] + text[j + 2:]


def _full_load_not_a_table(text: str) -> str:
    i = text.index("[powertrain.full_load]")
    j = text.index("\n\n", i)
    text = text[:i] + text[j + 2:]
    return _edit(text, "mass_kg = 2000.0\n", "mass_kg = 2000.0\nfull_load = [1.0, 2.0]\n")


# (id, base: "paper"/"suv", edit, field path expected in the message, a word of the problem)
BAD_FILES = [
    ("missing-field", "paper", lambda t: _edit(t, "mass_kg = 2000.0\n", ""), "powertrain.mass_kg", "missing"),
    ("unknown-key", "paper", lambda t: _edit(t, "mass_kg = 2000.0\n", "mass_kg = 2000.0\nmas_kg = 1.0\n"),
     "powertrain.mas_kg", "unknown key"),
    ("unknown-section", "paper", lambda t: _edit(t, "[torque_converter]", "[torque_convertor]"),
     "torque_convertor", "did you mean"),
    ("negative-mass", "paper", lambda t: _edit(t, "mass_kg = 2000.0", "mass_kg = -5.0"), "powertrain.mass_kg",
     "must be a finite positive number, got -5.0"),
    ("infinite-mass", "paper", lambda t: _edit(t, "mass_kg = 2000.0", "mass_kg = inf"), "powertrain.mass_kg",
     "finite"),
    ("speed-axis-not-increasing", "suv", lambda t: _edit(t, "[500.0, 1000.0, 1500.0", "[500.0, 1500.0, 1000.0",
                                                         after="[fuel_map]"), "fuel_map.speed_rpm", "increasing"),
    ("nan-in-map", "suv", lambda t: _edit(t, "[594.0, 396.0, 334.8", "[594.0, 396.0, nan"), "fuel_map.values[3][2]",
     "finite"),
    ("negative-value-in-map", "suv", lambda t: _edit(t, "[594.0, 396.0, 334.8", "[594.0, 396.0, -334.8"),
     "fuel_map.values[3][2]", "must be a finite positive number, got -334.8 (at 2000 rpm, 46.8 Nm)"),
    ("non-positive-full-load", "paper", lambda t: _edit(t, "torque_nm = [125.0", "torque_nm = [-125.0"),
     "powertrain.full_load.torque_nm", "positive"),
    ("full-load-length", "paper", lambda t: _edit(t, "torque_nm = [125.0, ", "torque_nm = ["),
     "powertrain.full_load.torque_nm", "one torque per speed"),
    ("unknown-version", "paper", lambda t: _edit(t, "version = 2", "version = 3"), "version",
     "unsupported version 3 (this ecocruise reads versions 1, 2)"),
    ("version-not-integer", "paper", lambda t: _edit(t, "version = 2", 'version = "2"'), "version", "integer"),
    ("wrong-format", "paper", lambda t: _edit(t, 'format = "ecocruise-vehicle"', 'format = "ecocruise-road"'),
     "format", "not an ecocruise vehicle file"),
    ("string-for-number", "paper", lambda t: _edit(t, "mass_kg = 2000.0", 'mass_kg = "2000"'),
     "powertrain.mass_kg", "must be a number, got a string"),
    ("boolean-for-number", "paper", lambda t: _edit(t, "pedal_light = 0.2", "pedal_light = true"),
     "shift_schedule.pedal_light", "boolean"),
    ("string-in-array", "paper", lambda t: _edit(t, "[4.584, 2.964", '[4.584, "2.964"'),
     "powertrain.gear_ratios[1]", "must be a number"),
    ("values-row-length", "suv", lambda t: _edit(t, "324.0, 288.0, 288.0],", "324.0, 288.0],"),
     "fuel_map.values[0]", "one column per torque"),
    ("values-row-count", "suv", lambda t: _edit(t, "    [756.0, 529.2, 432.0, 374.4, 334.8, 313.2, 298.8, 295.2, "
                                                   "291.6, 288.0],\n", ""), "fuel_map.values", "one row per speed"),
    ("unknown-fuel-map-kind", "paper", lambda t: _edit(t, 'kind = "polynomial"', 'kind = "cubic"'), "fuel_map.kind",
     "unknown fuel map kind"),
    ("unknown-quantity", "suv", lambda t: _edit(t, 'quantity = "bsfc_g_per_kwh"', 'quantity = "bsfc"'),
     "fuel_map.quantity", "must be one of"),
    ("polynomial-key-in-tabulated", "suv", lambda t: _edit(t, 'kind = "tabulated"', 'kind = "tabulated"\nlambda0 = 1'),
     "fuel_map.lambda0", "unknown key"),
    ("non-convex-polynomial", "paper", lambda t: _edit(t, "lambda3 = 5.503e-05", "lambda3 = 0"), "fuel_map.lambda3",
     "convex"),
    ("both-road-load-forms", "paper",
     lambda t: _edit(t, "alpha4 = 0.00028272", "alpha4 = 0.00028272\ngravity_mps2 = 9.81"), "road_load", "not both"),
    ("neither-road-load-form", "paper", _no_alphas, "road_load", "found neither"),
    ("missing-alpha", "paper", lambda t: _edit(t, "alpha3 = 0.00229  # 1/s\n", ""), "road_load.alpha3", "missing"),
    ("negative-rolling-resistance", "paper",
     lambda t: _no_alphas(t).replace("[road_load]\n", "[road_load]\ngravity_mps2 = 9.81\nrolling_resistance = -0.01\n"
                                     "linear_loss_n_per_mps = 4.58\nrho_cd_a_kg_per_m = 1.131\n"),
     "road_load.rolling_resistance", ">= 0"),
    ("gears-not-decreasing", "paper", lambda t: _edit(t, "[4.584, 2.964, 1.912, 1.446", "[4.584, 2.964, 1.446, 1.912"),
     "powertrain.gear_ratios", "must decrease"),
    ("alpha0-inconsistent", "paper", lambda t: _edit(t, "alpha0 = 0.00315", "alpha0 = 0.004"), "road_load.alpha0",
     "final_drive"),
    ("toml-syntax", "paper", lambda t: _edit(t, "mass_kg = 2000.0", "mass_kg = = 2000.0"), "line ", "TOML syntax"),
    ("non-positive-torque-scale", "suv", lambda t: _edit(t, "torque_scale = 1.5088292210933718", "torque_scale = 0"),
     "fuel_map.torque_scale", "positive"),
    ("shift-schedule-gear-count", "paper", _five_gear_shift_schedule, "shift_schedule.upshift_light_mps",
     "6 gears"),
    ("shift-lines-differ", "paper", lambda t: _edit(t, _SHIFT_LINES[0], "upshift_light_mps = [4.5, 7.5, 11.0, 14.5]"),
     "shift_schedule", "same length"),
    ("lockup-speed-count", "paper", lambda t: _edit(t, "[inf, inf, 8.0", "[inf, 8.0"),
     "torque_converter.lockup_speed_mps", "one lock-up speed per gear"),
    ("nan-lockup-speed", "paper", lambda t: _edit(t, "[inf, inf, 8.0", "[inf, nan, 8.0"),
     "torque_converter.lockup_speed_mps[1]", "must be a number or inf, got nan"),
    ("section-not-a-table", "paper", _full_load_not_a_table, "powertrain.full_load", "must be a table"),
    ("idle-fuel-zero", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = 0"),
     "powertrain.coasting.idle_fuel_kg_h", "must be a finite positive number, got 0.0"),
    ("idle-fuel-negative", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = -0.5"),
     "powertrain.coasting.idle_fuel_kg_h", "must be a finite positive number, got -0.5"),
    ("idle-fuel-nan", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = nan"),
     "powertrain.coasting.idle_fuel_kg_h", "must be a finite number, got nan"),
    ("idle-fuel-string", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5", 'idle_fuel_kg_h = "0.5"'),
     "powertrain.coasting.idle_fuel_kg_h", "must be a number, got a string"),
    ("idle-fuel-missing", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5\n", ""),
     "powertrain.coasting.idle_fuel_kg_h", "missing"),
    ("neutral-not-a-bool", "paper", lambda t: _edit(t, "neutral_coasting = true", "neutral_coasting = 1"),
     "powertrain.coasting.neutral_coasting", "must be a boolean (true or false), got 1"),
    ("neutral-a-string", "paper", lambda t: _edit(t, "neutral_coasting = true", 'neutral_coasting = "yes"'),
     "powertrain.coasting.neutral_coasting", "must be a boolean"),
    ("reengage-while-neutral-forbidden", "paper",
     lambda t: _edit(t, "neutral_coasting = true", "neutral_coasting = false"),
     "powertrain.coasting.neutral_reengage_s",
     "neutral_reengage_s is set but neutral_coasting = false forbids neutral coasting"),
    ("reengage-missing", "paper", lambda t: _edit(t, "neutral_reengage_s = 0.5\n", ""),
     "powertrain.coasting.neutral_reengage_s", "missing"),
    ("reengage-zero", "suv", lambda t: _edit(t, "neutral_reengage_s = 0.5", "neutral_reengage_s = 0.0"),
     "powertrain.coasting.neutral_reengage_s", "must be a finite positive number, got 0.0"),
    ("reengage-inf", "paper", lambda t: _edit(t, "neutral_reengage_s = 0.5", "neutral_reengage_s = inf"),
     "powertrain.coasting.neutral_reengage_s", "finite"),
    ("coasting-unknown-key", "paper", lambda t: _edit(t, "idle_fuel_kg_h = 0.5", "idle_fuel_kg_hr = 0.5"),
     "powertrain.coasting.idle_fuel_kg_hr", "did you mean 'idle_fuel_kg_h'?"),
    ("coasting-missing", "paper", lambda t: _drop_table(t, "[powertrain.coasting]"), "powertrain.coasting",
     "missing"),
    ("coasting-in-version-1", "paper", lambda t: _edit(t, "version = 2", "version = 1"), "powertrain.coasting",
     "is a version-2 table"),
    ("missing-name", "paper", lambda t: _edit(t, 'name = "2015 Ford Escape 1.6 L EcoBoost"\n', ""), "name", "missing"),
]


@pytest.mark.parametrize("base, edit, field, problem", [b[1:] for b in BAD_FILES], ids=[b[0] for b in BAD_FILES])
def test_bad_file(tmp_path: Path, base: str, edit, field: str, problem: str) -> None:  # noqa: ANN001
    text = edit(PAPER_TEXT if base == "paper" else _suv_text())
    path = tmp_path / "bad-vehicle.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        read_vehicle(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert field in msg
    assert problem in msg
    with pytest.raises(VehicleFileError):
        load_vehicle(path)


def test_bad_file_message_format(tmp_path: Path) -> None:
    path = tmp_path / "my.toml"
    path.write_text(_edit(PAPER_TEXT, "mass_kg = 2000.0", "mass_kg = -5.0"), encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        read_vehicle(path)
    assert str(info.value) == f"{path}: powertrain.mass_kg: must be a finite positive number, got -5.0"
    with pytest.raises(VehicleFileError, match=r"^<string>: powertrain\.gear_ratios: must decrease"):
        parse_vehicle(_edit(PAPER_TEXT, "[4.584, 2.964", "[2.964, 4.584"))


def test_missing_file_and_unknown_name(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(VehicleFileError) as info:
        read_vehicle(missing)
    assert "nope.toml" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(str(missing))
    assert "nope.toml" in str(info.value) and "paper-escape" in str(info.value)
    with pytest.raises(VehicleFileError, match="paper-escape, crossover-1p4t, truck-40t"):
        load_vehicle("no-such-vehicle")
    with pytest.raises(VehicleFileError, match="unknown built-in vehicle"):
        builtin_vehicle("no-such-vehicle")
    with pytest.raises(VehicleFileError, match="directory"):
        read_vehicle(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(PAPER_TEXT.replace("2015 Ford", "2015 F\xf6rd").encode("latin-1"))
    with pytest.raises(VehicleFileError, match="UTF-8"):
        read_vehicle(bad)


# ---------------------------------------------------------------------------------------------------
# Coasting (version 2), version-1 files, the coast model in the key
# ---------------------------------------------------------------------------------------------------

def _as_version_1(text: str) -> str:
    """A version-2 file as its version-1 form: no ``[powertrain.coasting]``."""
    return _edit(_drop_table(text, "[powertrain.coasting]"), "version = 2", "version = 1")


def test_version_2_is_written_with_the_coasting_table() -> None:
    assert FORMAT_VERSION == 2
    data = tomllib.loads(PAPER_TEXT)
    assert data["version"] == 2
    assert data["powertrain"]["coasting"] == {"idle_fuel_kg_h": 0.5, "neutral_coasting": True,
                                              "neutral_reengage_s": 0.5}
    for name in BUILTIN_VEHICLES:
        ref = Path(__file__).resolve().parents[1] / "src" / "ecocruise" / "data" / "vehicles" / f"{name}.toml"
        assert tomllib.loads(ref.read_text(encoding="utf-8"))["version"] == 2, name


def test_coasting_round_trips() -> None:
    pt = dataclasses.replace(FORD_ESCAPE_2015.powertrain, idle_fuel_kg_h=0.61, neutral_reengage_s=0.8)
    veh = dataclasses.replace(FORD_ESCAPE_2015, powertrain=pt)
    assert parse_vehicle(vehicle_to_toml(veh)) == veh
    # Neutral forbidden: the file has no re-engagement time, and reads back the same vehicle.
    closed = dataclasses.replace(FORD_ESCAPE_2015, powertrain=dataclasses.replace(pt, neutral_coasting=False,
                                                                                  neutral_reengage_s=0.5))
    text = vehicle_to_toml(closed)
    assert "neutral_coasting = false" in text and "neutral_reengage_s" not in text
    assert parse_vehicle(text) == closed


def test_traction_interruption_is_optional_and_round_trips() -> None:
    # An automatic's file has no traction_interruption_s (0: a powershift) and keeps its key; an AMT's shift time
    # is written and read back.
    paper = vehicle_to_toml(FORD_ESCAPE_2015)
    assert "traction_interruption_s" not in paper
    assert vehicle_key(FORD_ESCAPE_2015) == "paper-escape"
    shift = dataclasses.replace(FORD_ESCAPE_2015.powertrain.shift, traction_interruption_s=1.0)
    amt = dataclasses.replace(FORD_ESCAPE_2015, powertrain=dataclasses.replace(FORD_ESCAPE_2015.powertrain,
                                                                               shift=shift))
    text = vehicle_to_toml(amt)
    assert "traction_interruption_s = 1.0" in text
    assert parse_vehicle(text) == amt
    bad = text.replace("traction_interruption_s = 1.0", "traction_interruption_s = -1.0")
    with pytest.raises(VehicleFileError, match="traction_interruption_s"):
        parse_vehicle(bad)


def test_dry_clutch_and_the_optional_powertrain_keys_round_trip(tmp_path: Path) -> None:
    pt = dataclasses.replace(FORD_ESCAPE_2015.powertrain, converter=None, brake_max_n=9000.0,
                             fuel_cut_min_speed_rad_s=90.0)
    veh = dataclasses.replace(FORD_ESCAPE_2015, powertrain=pt)
    text = vehicle_to_toml(veh)
    assert "[clutch]" in text and "[torque_converter]" not in text
    assert "brake_max_n = 9000.0" in text and "fuel_cut_min_speed_rad_s = 90.0" in text
    assert parse_vehicle(text) == veh
    # The car's defaults are left out, so its file is what it was.
    assert "brake_max_n" not in PAPER_TEXT and "fuel_cut_min_speed_rad_s" not in PAPER_TEXT
    both = PAPER_TEXT + '\n[clutch]\nkind = "dry"\n'
    with pytest.raises(VehicleFileError, match=r"torque_converter: give either .* not both"):
        parse_vehicle(both, "v.toml")
    with pytest.raises(VehicleFileError, match=r"v\.toml: clutch\.kind: unknown clutch kind 'wet'"):
        parse_vehicle(text.replace('kind = "dry"', 'kind = "wet"'), "v.toml")
    with pytest.raises(VehicleFileError, match=r"v\.toml: powertrain\.brake_max_n"):
        parse_vehicle(text.replace("brake_max_n = 9000.0", "brake_max_n = -1.0"), "v.toml")


def test_builtin_coasting() -> None:
    paper = builtin_vehicle("paper-escape").powertrain
    assert (paper.idle_fuel_kg_h, paper.neutral_coasting, paper.neutral_reengage_s) == (0.5, True, 0.5)
    for veh, idle in ((builtin_vehicle("crossover-1p4t"), 0.310), (_suv(), 0.723)):
        pt = veh.powertrain
        # The idle is the measured map's own zero-load rate at idle, stated to 3 significant digits.
        own = float(engine_fuel_rate_kg_h(pt.idle_speed_rad_s, np.nextafter(0.0, 1.0), veh))
        assert pt.idle_fuel_kg_h == float(f"{own:.3g}") == idle
        assert pt.neutral_coasting and pt.neutral_reengage_s == 0.5


@pytest.mark.parametrize("name", list(BUILTIN_VEHICLES))
def test_version_1_file_loads_with_the_documented_defaults(tmp_path: Path, name: str) -> None:
    v2 = builtin_vehicle(name)
    path = tmp_path / f"{name}-v1.toml"
    path.write_text(_as_version_1(vehicle_to_toml(v2)), encoding="utf-8")
    v1 = read_vehicle(path)
    pt = v1.powertrain
    # Never assumed to open the driveline; idle = its own map's T = 0+ rate at idle; the default re-engagement time.
    assert pt.neutral_coasting is False
    assert pt.neutral_reengage_s == 0.5
    placeholder = dataclasses.replace(v1, powertrain=dataclasses.replace(pt, idle_fuel_kg_h=0.5))
    expected = float(engine_fuel_rate_kg_h(pt.idle_speed_rad_s, np.nextafter(0.0, 1.0), placeholder))
    assert pt.idle_fuel_kg_h == expected
    # Everything else is the file's.
    assert dataclasses.replace(pt, idle_fuel_kg_h=v2.powertrain.idle_fuel_kg_h, neutral_coasting=True,
                               neutral_reengage_s=v2.powertrain.neutral_reengage_s) == v2.powertrain
    assert v1.fuel_map == v2.fuel_map and v1.name == v2.name and v1.coast_model == HONEST_COAST
    # The paper's polynomial extrapolated to idle; the crossover's scaled ALPHA map; the truck's measured 0 Nm point.
    own = {"paper-escape": 0.36, "crossover-1p4t": 0.3105, "truck-40t": 1.256}[name]
    assert pt.idle_fuel_kg_h == pytest.approx(own, abs=0.005 if name == "paper-escape" else 5e-5)
    # Written again it is a version-2 file of the same vehicle (neutral still forbidden).
    again = vehicle_to_toml(v1)
    assert "version = 2" in again and "neutral_coasting = false" in again
    assert parse_vehicle(again) == v1


def test_version_1_file_whose_map_gives_no_idle_rate(tmp_path: Path) -> None:
    # eq. 2 with lambda0 so low that the polynomial (clamped at zero) burns nothing at idle and zero load.
    text = _edit(_as_version_1(PAPER_TEXT), "lambda0 = 0.5352", "lambda0 = -5.0")
    path = tmp_path / "v1.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(VehicleFileError) as info:
        read_vehicle(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: fuel_map: ") and "idle_fuel_kg_h" in msg and "\n" not in msg


def test_vehicle_key_tells_the_coast_models_apart() -> None:
    for name in BUILTIN_VEHICLES:
        ideal = dataclasses.replace(builtin_vehicle(name), coast_model=IDEAL_COAST)
        assert vehicle_key(ideal) == f"{name}-ideal-coast"
        assert vehicle_key(dataclasses.replace(ideal, coast_model=HONEST_COAST)) == name
    custom = dataclasses.replace(FORD_ESCAPE_2015, alpha2=0.06)
    key = vehicle_key(custom)
    assert vehicle_key(dataclasses.replace(custom, coast_model=IDEAL_COAST)) == key + "-ideal-coast"
    # A model of its own under a registered name is not the registered one.
    odd = CoastModel("ideal", engine_braking=True, fuelled_bridge=False, neutral=False)
    odd_key = vehicle_key(dataclasses.replace(custom, coast_model=odd))
    assert odd_key.startswith(key + "-ideal-coast-") and odd_key != key + "-ideal-coast"


# ---------------------------------------------------------------------------------------------------
# ALPHA fuel maps
# ---------------------------------------------------------------------------------------------------

ALPHA_M = Path(__file__).resolve().parents[1] / "src" / "ecocruise" / "data" / "engines" / \
    "alpha_2016_2p5l_turbo_tier2.m"
ALPHA_CSVS = ENGINES / "alpha_mazda_2p5t_turbo"


def _crossover_text(file: str) -> str:
    text = (Path(__file__).resolve().parents[1] / "src" / "ecocruise" / "data" / "vehicles"
            / "crossover-1p4t.toml").read_text(encoding="utf-8")
    return _edit(text, 'file = "../engines/alpha_2016_2p5l_turbo_tier2.m"', f"file = {file!r}")


def test_alpha_fuel_map_is_the_scaled_envelope() -> None:
    from ecocruise.model import envelope_map, motoring_quadratic, read_alpha_engine

    car = builtin_vehicle("crossover-1p4t")
    engine = read_alpha_engine(ALPHA_M)
    factor = 249.5 / float(np.max(engine.full_throttle.torque_nm))
    fm = car.fuel_map
    assert isinstance(fm, TabulatedFuelMap) and fm.quantity == "fuel_rate_g_per_s"
    assert fm.torque_scale == factor
    speed, torque, values = envelope_map(engine, idle_speed_rad_s=car.powertrain.idle_speed_rad_s)
    assert fm.speed_rpm == tuple(speed) and fm.torque_nm == tuple(torque)
    np.testing.assert_array_equal(np.asarray(fm.values), values)
    assert "ALPHA Map Package" in fm.source and "scaled at equal BMEP" in fm.source
    pt = car.powertrain
    assert pt.peak_torque_nm == pytest.approx(249.5, rel=1e-12)
    assert min(pt.full_load_nm) > 0
    fit = motoring_quadratic(engine.closed_throttle.speed_rad_s, engine.closed_throttle.torque_nm * factor)
    assert (pt.motoring_nm_at_idle, pt.motoring_nm_per_rad_s, pt.motoring_nm_per_rad_s2) == \
        (fit.c0_nm, fit.c1_nm_per_rad_s, fit.c2_nm_per_rad_s2)
    # Written out, the map is a table that reads back to the same vehicle.
    text = vehicle_to_toml(car)
    assert 'kind = "tabulated"' in text and parse_vehicle(text) == car


@pytest.mark.skipif(not ALPHA_CSVS.is_dir(), reason="shared/engines/alpha_mazda_2p5t_turbo is not present")
def test_alpha_fuel_map_from_the_csv_tables_and_an_absolute_path(tmp_path: Path) -> None:
    # The .m and EPA's CSV tables are the same numbers; a vehicle file may name either, relative or absolute.
    car = builtin_vehicle("crossover-1p4t")
    folder = tmp_path / "alpha"
    folder.mkdir()
    for name in ("fuel_map_long.csv", "full_throttle_curve.csv", "closed_throttle_curve.csv"):
        (folder / name).write_bytes((ALPHA_CSVS / name).read_bytes())
    path = tmp_path / "car.toml"
    path.write_text(_crossover_text("alpha"), encoding="utf-8")
    from_csv = read_vehicle(path)
    # The CSV tables carry no citation: only the map's attribution differs.
    assert "ALPHA map" in from_csv.fuel_map.source
    assert dataclasses.replace(from_csv, fuel_map=dataclasses.replace(from_csv.fuel_map, source=car.fuel_map.source)) \
        == car
    path.write_text(_crossover_text(str(ALPHA_M)), encoding="utf-8")
    assert read_vehicle(path) == car


def test_alpha_fuel_map_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "car.toml"
    path.write_text(_crossover_text("missing.m"), encoding="utf-8")
    with pytest.raises(VehicleFileError, match=r"car\.toml: fuel_map\.file: .*missing\.m"):
        read_vehicle(path)
    bad = tmp_path / "bad.m"
    bad.write_text(ALPHA_M.read_text().replace("engine.fuel_map_torque_Nm", "engine.fuel_map_torque_XX"))
    path.write_text(_crossover_text("bad.m"), encoding="utf-8")
    with pytest.raises(VehicleFileError, match=r"car\.toml: fuel_map\.file: .*bad\.m: .*fuel_map_torque_Nm") as e:
        read_vehicle(path)
    assert "\n" not in str(e.value)
    # Only one of full_load and motoring given: ambiguous.
    text = _crossover_text(str(ALPHA_M)).replace("[powertrain.coasting]", "[powertrain.motoring]\nnm_at_idle = 1.0\n"
                                                  "nm_per_rad_s = 0.0\nnm_per_rad_s2 = 0.0\n\n[powertrain.coasting]")
    path.write_text(text, encoding="utf-8")
    with pytest.raises(VehicleFileError, match="give both full_load and motoring, or neither"):
        read_vehicle(path)
    path.write_text(_edit(_crossover_text(str(ALPHA_M)), "target_peak_torque_nm = 249.5",
                          "target_peak_torque_nm = -1.0"), encoding="utf-8")
    with pytest.raises(VehicleFileError, match=r"fuel_map\.target_peak_torque_nm: must be > 0"):
        read_vehicle(path)
