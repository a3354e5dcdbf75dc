"""Independent checks of the vehicles: EPA's raw HWFET economy of the real car and FASTSim's Escape."""

from __future__ import annotations

import math

import pytest

from ecocruise.interop import (
    ESCAPE_HWFET_RAW_MPG,
    REFERENCE_SETS,
    ReferenceCheck,
    default_cycle_path,
    reference_set_for,
    run_reference_checks,
)
from ecocruise.model import FORD_ESCAPE_2015, builtin_vehicle

needs_cycles = pytest.mark.skipif(default_cycle_path("hwfet") is None, reason="shared/cycles is absent")


def test_reference_check_verdicts() -> None:
    c = ReferenceCheck("x", 46.0, 45.0, "mpg", "src", (0.9, 1.1))
    assert c.ratio == pytest.approx(46.0 / 45.0) and c.held is True
    assert ReferenceCheck("x", 52.0, 45.0, "mpg", "src", (0.9, 1.1)).held is False
    skipped = ReferenceCheck("x", math.nan, math.nan, "mpg", "src", (0.9, 1.1), skipped="no FASTSim")
    assert skipped.held is None and math.isnan(skipped.ratio)
    assert skipped.to_json()["value"] is None and skipped.to_json()["held"] is None


def test_builtins_name_their_references() -> None:
    assert reference_set_for("paper-escape") is REFERENCE_SETS["escape"]
    assert reference_set_for("crossover-1p4t") is REFERENCE_SETS["escape"]
    assert reference_set_for("custom-12345678") is None


@needs_cycles
def test_crossover_hwfet_against_the_real_car() -> None:
    checks = run_reference_checks(builtin_vehicle("crossover-1p4t"), "escape")
    hwfet = checks[0]
    assert hwfet.reference == ESCAPE_HWFET_RAW_MPG and not hwfet.skipped
    # The measured engine in the measured body: within 10 % of the real car's raw HWFET (about 45 mpg).
    assert 0.9 <= hwfet.ratio <= 1.1, hwfet


@needs_cycles
def test_paper_vehicle_is_far_above_the_real_car() -> None:
    # Its Table 1 polynomial implies 47 % peak brake efficiency: the paper's vehicle runs HWFET about 19 % better
    # than the real Escape, which is why the crossover exists. A known value, not a goal.
    hwfet = run_reference_checks(FORD_ESCAPE_2015, "escape")[0]
    assert 1.15 < hwfet.ratio < 1.23
    assert hwfet.held is False


@needs_cycles
def test_crossover_against_fastsim() -> None:
    pytest.importorskip("fastsim")
    checks = run_reference_checks(builtin_vehicle("crossover-1p4t"), "escape")[1:]
    if any(c.skipped for c in checks):
        pytest.skip(checks[0].skipped)
    by = {c.name.split(" against")[0]: c for c in checks}
    assert by["HWFET raw economy"].reference == pytest.approx(43.3, abs=0.1)  # FASTSim's Escape on HWFET
    assert by["steady cruise 25 m/s on the flat"].reference == pytest.approx(44.0, abs=0.1)
    assert by["steady cruise 30 m/s on the flat"].reference == pytest.approx(35.2, abs=0.1)
    for c in checks:
        assert c.held, c


def test_truck_against_fastsim_line_haul() -> None:
    pytest.importorskip("fastsim")
    checks = run_reference_checks(builtin_vehicle("truck-40t"), "line-haul")
    if any(c.skipped for c in checks):
        pytest.skip(checks[0].skipped)
    flat, arp = checks
    # FASTSim's line-haul truck at 40 t burns 11.0 MJ/km at a steady 80 km/h on the flat (a known value of it).
    assert flat.reference == pytest.approx(11.04, abs=0.05)
    assert flat.unit == arp.unit == "MJ/km" and flat.value > 0 and arp.value > flat.value
    for c in checks:
        assert c.held in (True, False) and math.isfinite(c.ratio)


def test_builtin_truck_names_its_references() -> None:
    assert reference_set_for("truck-40t") is REFERENCE_SETS["line-haul"]
