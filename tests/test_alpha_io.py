"""ALPHA engine maps: the 2.5 L Mazda's known values, scaling, the envelope map, the motoring fit, one-line errors."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ecocruise.model import (
    TIER2_GASOLINE_LHV_MJ_PER_KG,
    TabulatedFuelMap,
    VehicleFileError,
    envelope_map,
    motoring_quadratic,
    read_alpha_engine,
    scaled,
)

ENGINE = Path(__file__).resolve().parents[1].parent / "shared" / "engines" / "alpha_mazda_2p5t_turbo"
M_FILE = "engine_2016_Mazda_Skyactiv_Turbo_2L5_Tier2.m"
CSVS = ("fuel_map_long.csv", "full_throttle_curve.csv", "closed_throttle_curve.csv")


def _need_data() -> None:
    if not ENGINE.is_dir():
        pytest.skip(f"the shared ALPHA data are not here ({ENGINE})")


@pytest.fixture(scope="module")
def engine():
    _need_data()
    return read_alpha_engine(ENGINE)


@pytest.fixture
def m_copy(tmp_path: Path) -> Path:
    _need_data()
    dest = tmp_path / M_FILE
    dest.write_text((ENGINE / M_FILE).read_text(encoding="utf-8"), encoding="utf-8")
    return dest


@pytest.fixture
def csv_copy(tmp_path: Path) -> Path:
    _need_data()
    dest = tmp_path / "csv_only"
    dest.mkdir()
    for name in CSVS:
        shutil.copy(ENGINE / name, dest / name)
        (dest / name).chmod(0o644)
    return dest


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")


def _one_line_error(call, *fragments: str) -> str:
    with pytest.raises(VehicleFileError) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg
    for frag in fragments:
        assert frag in msg, (frag, msg)
    return msg


# -- known values ---------------------------------------------------------------------------------------------------

def test_known_values(engine) -> None:
    assert engine.name == "2016 Mazda 2.5L Turbo Skyactiv-G Engine Tier 2 Fuel"
    assert engine.displacement_l == 2.488
    assert engine.idle_speed_rad_s == pytest.approx(57.07, abs=0.005)
    assert engine.full_throttle.torque_nm.max() == pytest.approx(441.64, abs=0.005)
    assert engine.map_speed_rad_s.size == 24 and engine.map_torque_nm.size == 28
    assert engine.fuel_g_per_s.shape == (24, 28)
    assert engine.closed_throttle.torque_nm[0] == pytest.approx(-20.5, abs=0.01)
    assert np.all(engine.closed_throttle.torque_nm < 0)
    assert "US EPA" in engine.citation and "Version 2019-02" in engine.citation


def test_m_map_equals_the_long_table(engine) -> None:
    with open(ENGINE / "fuel_map_long.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24 * 28
    w_index = {w: i for i, w in enumerate(engine.map_speed_rad_s)}
    t_index = {t: j for j, t in enumerate(engine.map_torque_nm)}
    for row in rows:
        i, j = w_index[float(row["speed_radps"])], t_index[float(row["torque_Nm"])]
        assert engine.fuel_g_per_s[i, j] == float(row["fuel_gps"])


def test_csv_tables_read_the_same(engine, csv_copy: Path) -> None:
    c = read_alpha_engine(csv_copy)
    assert c.displacement_l is None and c.idle_speed_rad_s is None and c.citation == ""
    assert np.array_equal(c.fuel_g_per_s, engine.fuel_g_per_s)
    assert np.array_equal(c.map_speed_rad_s, engine.map_speed_rad_s)
    assert np.array_equal(c.map_torque_nm, engine.map_torque_nm)
    assert np.array_equal(c.full_throttle.torque_nm, engine.full_throttle.torque_nm)
    assert np.array_equal(c.closed_throttle.speed_rad_s, engine.closed_throttle.speed_rad_s)
    with pytest.raises(ValueError, match="idle speed"):
        envelope_map(c)
    w, t, f = envelope_map(c, idle_speed_rad_s=engine.idle_speed_rad_s)
    assert np.array_equal(f, envelope_map(engine)[2])


def test_scaling_at_equal_bmep(engine) -> None:
    s = scaled(engine, 249.5)
    k = 249.5 / 441.64175257731904
    assert k == pytest.approx(0.564938, abs=1e-6)
    assert s.displacement_l == pytest.approx(2.488 * k)
    assert s.full_throttle.torque_nm.max() == pytest.approx(249.5)
    assert np.allclose(s.closed_throttle.torque_nm, engine.closed_throttle.torque_nm * k)
    assert np.array_equal(s.map_speed_rad_s, engine.map_speed_rad_s)
    i, j = 11, 13  # 2501 rpm, 190.8 Nm: near the best point

    def bsfc(e):
        return e.fuel_g_per_s[i, j] * 3.6e6 / (e.map_speed_rad_s[i] * e.map_torque_nm[j])

    assert bsfc(s) == pytest.approx(bsfc(engine), rel=1e-12)
    assert s.peak_brake_efficiency()[0] == pytest.approx(engine.peak_brake_efficiency()[0], rel=1e-12)


def test_envelope_map_fits_tabulated_fuel_map(engine) -> None:
    n, t, f = envelope_map(engine)
    assert n[0] > engine.idle_speed_rad_s * 30 / math.pi  # the 0 and 348 rpm rows are gone
    assert np.all(t > 0) and np.all(f > 0) and f.shape == (n.size, t.size)
    TabulatedFuelMap(speed_rpm=n, torque_nm=t, values=f, quantity="fuel_rate_g_per_s",
                     lower_heating_value_mj_per_kg=42.9, source=engine.citation)
    # Above full throttle each row goes on from its last in-envelope cell, never down.
    ft = engine.full_throttle.at(n * math.pi / 30)
    for row, t_max in zip(f, ft, strict=True):
        beyond = t > t_max * (1 + 1e-9)
        if beyond.any():
            k = int(np.flatnonzero(~beyond)[-1])
            assert np.all(np.diff(row[k:]) >= 0)


def test_peak_brake_efficiency(engine) -> None:
    # LHV 42.9 MJ/kg: Tier 2 certification gasoline, as the data's provenance says (the file gives none).
    eff, w, t = engine.peak_brake_efficiency(TIER2_GASOLINE_LHV_MJ_PER_KG)
    assert 0.36 < eff < 0.39
    assert w * 30 / math.pi == pytest.approx(2501.09, abs=0.01) and t == pytest.approx(190.80, abs=0.01)


def test_motoring_fit(engine) -> None:
    fit = scaled(engine, 249.5).motoring_fit()
    c0, c1, c2 = fit
    assert min(c0, c1, c2) >= 0
    assert fit.rms_residual_nm < 2.0 and fit.max_residual_nm < 2.0
    w = engine.closed_throttle.speed_rad_s
    assert np.allclose(fit.torque_nm(w), engine.closed_throttle.torque_nm * 249.5 / 441.64175257731904, atol=2.0)
    exact = motoring_quadratic([0.0, 100.0, 200.0], [-10.0, -15.0, -22.0])  # 10 + 0.04 w + 1e-4 w^2
    assert (exact.c0_nm, exact.c1_nm_per_rad_s, exact.c2_nm_per_rad_s2) == pytest.approx((10.0, 0.04, 1e-4))
    assert exact.rms_residual_nm < 1e-9


# -- malformed files ------------------------------------------------------------------------------------------------

def test_field_missing(m_copy: Path) -> None:
    _edit(m_copy, "engine.displacement_L =  2.488; ", "")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.displacement_L", "missing")


def test_non_monotone_speed_axis(m_copy: Path) -> None:
    _edit(m_copy, "72.924219471453085", "92.924219471453085")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.fuel_map_speed_radps",
                    "strictly increasing")


def test_nan_and_bad_number(m_copy: Path) -> None:
    _edit(m_copy, "0.14394763067174510", "NaN")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.fuel_map_gps", "row 3",
                    "not a finite number ('NaN')")
    _edit(m_copy, "NaN", "0.14394763067174510")
    _edit(m_copy, "engine.displacement_L =  2.488;", "engine.displacement_L =  2.4x88;")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.displacement_L",
                    "not a number ('2.4x88')")


def test_matrix_of_the_wrong_shape(m_copy: Path) -> None:
    lines = m_copy.read_text(encoding="utf-8").splitlines(keepends=True)
    start = next(k for k, ln in enumerate(lines) if ln.startswith("engine.fuel_map_gps"))
    del lines[start + 5]  # one torque row fewer: 27 x 24
    m_copy.write_text("".join(lines), encoding="utf-8")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.fuel_map_gps", "shape 27 x 24",
                    "expected 28 x 24")
    head = lines[start + 5].rsplit(";", 1)[0]
    lines[start + 5] = head.rsplit(None, 1)[0] + " ;\n"  # a ragged row: its last entry dropped
    m_copy.write_text("".join(lines), encoding="utf-8")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.fuel_map_gps", "23 entries")


def test_unclosed_bracket(m_copy: Path) -> None:
    _edit(m_copy, "    -20.500287313432832\t;", "[ -20.500287313432832\t;")
    _one_line_error(lambda: read_alpha_engine(m_copy), M_FILE, "engine.closed_throttle_torque_Nm (line 27)",
                    "unbalanced")


def test_transposed_matrix_is_refused(m_copy: Path, engine) -> None:
    # A map written speed x torque (24 x 28) is not ALPHA's orientation: refused, not silently transposed.
    text = m_copy.read_text(encoding="utf-8")
    a = text.index("engine.fuel_map_gps = [")
    b = text.index("];", a) + 2
    rows = "\n".join(" ".join(repr(float(x)) for x in r) for r in engine.fuel_g_per_s)
    m_copy.write_text(text[:a] + f"engine.fuel_map_gps = [\n{rows}\n];" + text[b:], encoding="utf-8")
    _one_line_error(lambda: read_alpha_engine(m_copy), "engine.fuel_map_gps", "shape 24 x 28")


def test_csv_errors(csv_copy: Path) -> None:
    _edit(csv_copy / "full_throttle_curve.csv", "1250.0000,130.89969389957471", "1250.0000,100.0")
    _one_line_error(lambda: read_alpha_engine(csv_copy), "full_throttle_curve.csv", "column 'speed_radps'",
                    "strictly increasing")
    _edit(csv_copy / "full_throttle_curve.csv", "1250.0000,100.0", "1250.0000,130.89969389957471")
    _edit(csv_copy / "fuel_map_long.csv", "0.005842973926422838", "nan")
    _one_line_error(lambda: read_alpha_engine(csv_copy), "fuel_map_long.csv", "column 'fuel_gps' row 2",
                    "not a finite number ('nan')")
    (csv_copy / "closed_throttle_curve.csv").unlink()
    (csv_copy / "fuel_map_long.csv").unlink()
    _one_line_error(lambda: read_alpha_engine(csv_copy), "fuel_map_long.csv", "file not found")


def test_statement_splitting(tmp_path: Path) -> None:
    # Comments, continuations, several statements on a line and a quoted ';' are handled; others ignored.
    p = tmp_path / "tiny.m"
    p.write_text(
        "% header\nengine = class_REVS_engine(); x = 3';\n"
        "engine.name = 'it''s; tiny'; engine.displacement_L = 1.0 % litres\n"
        "engine.full_throttle_speed_radps = [0 100 ...\n 200];\nengine.full_throttle_torque_Nm = [0, 100, 90];\n"
        "engine.closed_throttle_speed_radps = [0; 200]; engine.closed_throttle_torque_Nm = [-5; -10];\n"
        "engine.fuel_map_speed_radps = [50 100 200]; engine.fuel_map_torque_Nm = [10 50];\n"
        "engine.fuel_map_gps = [0.1 0.2 0.4\n 0.3 0.6 1.2];\nengine.idle_speed_radps.table = [60 60];\n",
        encoding="utf-8")
    e = read_alpha_engine(p)
    assert e.name == "it's; tiny" and e.displacement_l == 1.0 and e.idle_speed_rad_s == 60.0
    assert list(e.full_throttle.speed_rad_s) == [0.0, 100.0, 200.0]
    assert e.fuel_g_per_s.tolist() == [[0.1, 0.3], [0.2, 0.6], [0.4, 1.2]]
