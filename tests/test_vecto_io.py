"""VECTO truck files: the generic 40 t long-haul truck's known values, the gridded map, one-line errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ecocruise.model import (
    DIESEL_LHV_MJ_PER_KG,
    FullLoadCurve,
    ScatteredFuelMap,
    TabulatedFuelMap,
    VehicleFileError,
    grid_fuel_map,
    read_vecto_vehicle,
    read_vfld,
    read_vmap,
)

TRUCK = Path(__file__).resolve().parents[1].parent / "shared" / "vehicles" / "vecto_40t_long_haul"
STEM = "40t_Long_Haul_Truck"


@pytest.fixture(scope="module")
def truck():
    if not TRUCK.is_dir():
        pytest.skip(f"the shared VECTO data are not here ({TRUCK})")
    return read_vecto_vehicle(TRUCK)


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """A writable copy of the truck's files."""
    if not TRUCK.is_dir():
        pytest.skip(f"the shared VECTO data are not here ({TRUCK})")
    dest = tmp_path / "truck"
    shutil.copytree(TRUCK, dest)
    for p in dest.iterdir():
        p.chmod(0o644)
    return dest


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text(encoding="utf-8-sig")
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8-sig")


def read_vehicle_in(folder: Path):
    return read_vecto_vehicle(folder / f"{STEM}.vveh")


def _one_line_error(call, *fragments: str) -> str:
    with pytest.raises(VehicleFileError) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg
    for frag in fragments:
        assert frag in msg, (frag, msg)
    return msg


# -- known values ---------------------------------------------------------------------------------------------------

def test_engine_and_gearbox(truck) -> None:
    assert truck.idle_speed_rpm == 560.0
    assert truck.engine_displacement_l == pytest.approx(12.73)
    assert truck.engine_inertia_kgm2 == pytest.approx(5.1471)
    assert len(truck.gear_ratios) == 12
    assert truck.gear_ratios[0] == 14.93 and truck.gear_ratios[-1] == 1.0
    assert truck.axle_ratio == 2.59
    assert truck.traction_interruption_s == 1.0
    assert truck.gearbox_type == "AMT"
    assert "VECTO" in truck.source and "EUPL" in truck.source


def test_vehicle(truck) -> None:
    assert truck.cda_m2 == 6.2985
    assert truck.dynamic_tyre_radius_m == pytest.approx(0.48827, abs=1e-5)
    assert truck.curb_mass_kg == 7100.0
    assert truck.max_mass_kg == 40000.0  # MassMax is written in tonnes
    assert [a.rolling_resistance_coefficient for a in truck.axles] == [0.0055, 0.0065]
    assert [a.fz_iso_n for a in truck.axles] == [31300.0, 31300.0]
    assert [a.twin_tyres for a in truck.axles] == [False, True]
    assert [a.inertia_kgm2 for a in truck.axles] == [14.9, 14.9]
    assert truck.weighted_rrc() == pytest.approx(0.0060)


def test_full_load_curve(truck) -> None:
    fl = truck.full_load
    assert fl.drag_nm[0] == -149.0 and fl.speed_rpm[0] == 560.0
    assert np.all(fl.full_load_at([1000.0, 1200.0, 1400.0]) == 2300.0)
    assert fl.pt1_s is not None and fl.pt1_s[0] == 0.6
    fit = fl.motoring_fit()
    c0, c1, c2 = fit
    assert min(c0, c1, c2) >= 0
    assert fit.rms_residual_nm < 10.0  # a quadratic through 10 drag points of 149-320 Nm


def test_grid_reproduces_the_source_points(truck) -> None:
    g, pts = truck.fuel_map, truck.fuel_map_points
    assert g.fuel_g_per_s.shape == (g.speed_rpm.size, g.torque_nm.size)
    assert np.all(g.torque_nm > 0) and np.all(g.fuel_g_per_s > 0)
    assert g.max_source_deviation_rel < 1e-9
    for n, t, f in zip(pts.speed_rpm, pts.torque_nm, pts.fuel_g_per_h, strict=True):
        if t <= 0:
            continue
        i = int(np.argmin(np.abs(g.speed_rpm - n)))
        got = np.interp(t, g.torque_nm, g.fuel_g_per_s[i]) * 3600.0
        assert got == pytest.approx(f, rel=1e-9)
    # Beyond full load the rate goes on upwards along the last slope, never down.
    for row, inside in zip(g.fuel_g_per_s, g.in_envelope(), strict=True):
        last = int(np.flatnonzero(inside)[-1])
        assert np.all(np.diff(row[last:]) >= 0)


def test_peak_brake_efficiency(truck) -> None:
    # LHV 42.7 MJ/kg: VECTO's reference diesel.
    eff, n, t = truck.fuel_map.peak_brake_efficiency(DIESEL_LHV_MJ_PER_KG)
    assert 0.44 < eff < 0.47
    assert (n, t) == (1200.0, 1600.0)
    assert eff == pytest.approx(1600 * 1200 * math.pi / 30 / (36698 / 3600e3 * 42.7e6))


def test_grid_fits_tabulated_fuel_map(truck) -> None:
    g = truck.fuel_map
    TabulatedFuelMap(speed_rpm=g.speed_rpm, torque_nm=g.torque_nm, values=g.fuel_g_per_s,
                     quantity="fuel_rate_g_per_s", source=truck.source)


def test_headers_are_matched_by_name(tmp_path: Path) -> None:
    p = tmp_path / "swap.vfld"
    p.write_text(" mdrag [nm] ,N [rpm],MFULL [Nm]\n-100,600,1000\n-120,1000,1500\n", encoding="utf-8")
    fl = read_vfld(p)
    assert list(fl.speed_rpm) == [600.0, 1000.0] and list(fl.drag_nm) == [-100.0, -120.0] and fl.pt1_s is None


# -- malformed files ------------------------------------------------------------------------------------------------

def test_missing_column(copy: Path) -> None:
    _edit(copy / f"{STEM}.vfld", "Mdrag [Nm]", "Mxyz [Nm]")
    _one_line_error(lambda: read_vfld(copy / f"{STEM}.vfld"), f"{STEM}.vfld", "column 'Mdrag'", "missing")


def test_non_monotone_speed(copy: Path) -> None:
    _edit(copy / f"{STEM}.vfld", "1200,2300", "900,2300")
    _one_line_error(lambda: read_vfld(copy / f"{STEM}.vfld"), f"{STEM}.vfld", "column 'n [U/min]' row 5",
                    "not strictly increasing")


def test_not_a_number_and_nan(copy: Path) -> None:
    _edit(copy / f"{STEM}.vfld", "600,1282,-148", "600,1282,abc")
    _one_line_error(lambda: read_vfld(copy / f"{STEM}.vfld"), f"{STEM}.vfld", "column 'Mdrag [Nm]' row 2",
                    "not a number ('abc')")
    _edit(copy / f"{STEM}.vfld", "600,1282,abc", "600,1282,-148")
    _edit(copy / f"{STEM}.vmap", "1200,1600,36698", "1200,1600,nan")
    _one_line_error(lambda: read_vmap(copy / f"{STEM}.vmap"), "column 'fuel consumption [g/h]' row 52",
                    "not a finite number ('nan')")
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.vmap", "column 'fuel consumption [g/h]'",
                    "not a finite number ('nan')")


def test_map_that_stops_below_full_load(copy: Path) -> None:
    text = (copy / f"{STEM}.vmap").read_text(encoding="utf-8-sig")
    text = text.replace("1400,2200,61072\n", "").replace("1400,2300,64377\n", "")
    (copy / f"{STEM}.vmap").write_text(text, encoding="utf-8-sig")
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.vmap", "speed line 1400 rpm",
                    "does not reach full load")


def test_map_within_two_percent_of_full_load_is_accepted() -> None:
    fl = FullLoadCurve([600.0, 1000.0], [1000.0, 1000.0], [-100.0, -100.0])
    pts = ScatteredFuelMap([600.0] * 3 + [1000.0] * 3, [0.0, 500.0, 985.0] * 2, [1e3, 5e3, 9e3, 2e3, 8e3, 15e3])
    g = grid_fuel_map(pts, fl)
    # The measured 0 Nm points add a first column at 1 % of the lowest load, on the line to it, so that the map's
    # zero-torque rate (its two lowest columns extended to 0 Nm) is the measured one.
    assert list(g.torque_nm) == [5.0, 500.0, 985.0] and g.max_source_deviation_rel == 0.0
    for row, f0, f1 in zip(g.fuel_g_per_s, (1e3, 2e3), (5e3, 8e3), strict=True):
        willans0 = row[0] - 5.0 * (row[1] - row[0]) / (500.0 - 5.0)
        assert willans0 * 3600.0 == pytest.approx(f0, rel=1e-12)
        assert row[1] * 3600.0 == pytest.approx(f1, rel=1e-12)
    short = ScatteredFuelMap([600.0] * 3 + [1000.0] * 3, [0.0, 500.0, 975.0] * 2, [1e3, 5e3, 9e3, 2e3, 8e3, 15e3])
    _one_line_error(lambda: grid_fuel_map(short, fl), "<fuel map>", "speed line 600 rpm", "975 Nm")


def test_missing_key_in_vveh(copy: Path) -> None:
    _edit(copy / f"{STEM}.vveh", '"CdA": 6.2985,', "")
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.vveh", "key 'Body.CdA'", "missing")
    _edit(copy / f"{STEM}.vveh", '"RRCISO": 0.0065,', "")
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.vveh", "Body.AxleConfig.Axles[1].RRCISO", "missing")


def test_missing_referenced_file(copy: Path) -> None:
    (copy / f"{STEM}.vfld").unlink()
    msg = _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.veng", "key 'Body.FullLoadCurve'",
                          "file not found")
    assert f"{STEM}.vfld" in msg


def test_bad_json_and_bad_values(copy: Path) -> None:
    _edit(copy / f"{STEM}.vgbx", '"TracInt": 1.0', '"TracInt": "one"')
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.vgbx", "key 'Body.TracInt'", "not a finite number")
    _edit(copy / f"{STEM}.veng", '"IdlingSpeed": 560.0', '"IdlingSpeed": -560.0')
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.veng", "key 'Body.IdlingSpeed'", "must be > 0")
    (copy / f"{STEM}.veng").write_text("{ not json", encoding="utf-8")
    _one_line_error(lambda: read_vehicle_in(copy), f"{STEM}.veng", "not valid JSON")


def test_missing_file_and_folder(tmp_path: Path) -> None:
    _one_line_error(lambda: read_vfld(tmp_path / "none.vfld"), "none.vfld", "file not found")
    _one_line_error(lambda: read_vecto_vehicle(tmp_path), str(tmp_path), ".vveh file", "found 0")


def test_too_few_points(tmp_path: Path) -> None:
    p = tmp_path / "one.vfld"
    p.write_text("n [U/min],Mfull [Nm],Mdrag [Nm]\n600,1000,-100\n", encoding="utf-8")
    _one_line_error(lambda: read_vfld(p), "one.vfld", "column 'n [U/min]'", "at least 2 rows")


def test_vveh_json_is_the_shared_one() -> None:
    # The reader relies on VECTO's byte-order mark being accepted; make sure the shared files really carry one.
    if not TRUCK.is_dir():
        pytest.skip("no shared data")
    raw = (TRUCK / f"{STEM}.vveh").read_bytes()
    assert raw.startswith(b"\xef\xbb\xbf")
    assert json.loads(raw.decode("utf-8-sig"))["Body"]["MassMax"] == 40.0
