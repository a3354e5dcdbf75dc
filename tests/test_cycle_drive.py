"""The speed-tracking driver on the plant: analytic cases, the trace it follows, bad cycle files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ecocruise.evaluation import SpeedCycle, drive_cycle, load_speed_cycle
from ecocruise.model import FORD_ESCAPE_2015, steady_cruise_fuel_rate_kg_h

SHARED_CYCLES = Path(__file__).resolve().parents[2] / "shared" / "cycles"


def test_constant_speed_cycle_burns_steady_cruise_fuel() -> None:
    # A flat trace at 25 m/s for 300 s: the driver holds it and the plant burns the steady-cruise rate.
    t = np.arange(0.0, 301.0)
    cyc = SpeedCycle("const", t, np.full(t.size, 25.0), np.zeros(t.size))
    run = drive_cycle(cyc, FORD_ESCAPE_2015)
    assert run.max_speed_error_mps < 0.02
    assert run.idle_time_s == pytest.approx(0.0, abs=0.11)
    assert run.distance_m == pytest.approx(25.0 * 300.0, rel=2e-3)
    steady_kg = float(steady_cruise_fuel_rate_kg_h(25.0, FORD_ESCAPE_2015)) * 300.0 / 3600.0
    assert run.fuel_kg == pytest.approx(steady_kg, rel=5e-3)


def test_ramp_is_tracked_and_standstill_charged_at_idle() -> None:
    # 10 s standing, a 1 m/s^2 ramp to 20 m/s, 100 s at 20 m/s, a ramp down and 10 s standing.
    t = np.arange(0.0, 161.0)
    v = np.clip(np.minimum(t - 10.0, 150.0 - t), 0.0, 20.0)
    cyc = SpeedCycle("ramp", t, v, np.zeros(t.size))
    run = drive_cycle(cyc, FORD_ESCAPE_2015)
    assert not run.stalled
    assert run.rms_speed_error_mps < 0.1
    assert run.max_speed_error_mps < 0.5
    assert run.n_shifts >= 5  # through the gears and back
    # Standing and crawling below 1 m/s: 11 s at each end, charged at the idle rate.
    assert run.idle_time_s == pytest.approx(22.0, abs=0.2)
    assert run.idle_fuel_kg == pytest.approx(run.idle_time_s * FORD_ESCAPE_2015.powertrain.idle_fuel_kg_h / 3600.0)
    assert run.distance_m == pytest.approx(cyc.distance_m, rel=2e-3)


def test_bad_cycle_files(tmp_path: Path) -> None:
    f = tmp_path / "c.csv"
    f.write_text("cycSecs,speed\n0,1\n1,2\n")
    with pytest.raises(ValueError, match=r"c\.csv: no column 'cycMps' or 'speed_mps'"):
        load_speed_cycle(f)
    f.write_text("time_s,speed_mps\n0,1\n1,x\n2,3\n")
    with pytest.raises(ValueError, match=r"c\.csv: line 3: not a number"):
        load_speed_cycle(f)
    f.write_text("time_s,speed_mps\n0,1\n2,2\n1,3\n")
    with pytest.raises(ValueError, match=r"c\.csv: .*strictly increasing"):
        load_speed_cycle(f)
    with pytest.raises(ValueError, match="no such file"):
        load_speed_cycle(tmp_path / "missing.csv")


@pytest.mark.skipif(not SHARED_CYCLES.is_dir(), reason="../shared/cycles is absent (a user's clone)")
def test_hwfet_paper_vehicle_known_value() -> None:
    cyc = load_speed_cycle(SHARED_CYCLES / "hwfet.csv")
    assert cyc.distance_m == pytest.approx(16507.0, abs=1.0)  # 10.26 miles, as EPA publishes
    run = drive_cycle(cyc, FORD_ESCAPE_2015)
    assert run.max_speed_error_mps < 0.3
    # The paper's Table 1 polynomial (47 % peak efficiency) gives about 53.5 mpg raw, 19 % above the real car's 45.
    assert 52.0 < run.mpg < 55.0
