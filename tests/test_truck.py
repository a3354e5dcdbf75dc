"""The built-in 40 t truck against its VECTO files, and driven on the plant by PI over the I-70 climb."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ecocruise.model import builtin_vehicle, peak_brake_efficiency, read_vecto_vehicle

DATA = Path(__file__).resolve().parents[1] / "src" / "ecocruise" / "data" / "vecto_40t_long_haul"
SHARED = Path(__file__).resolve().parents[2] / "shared"
I70 = SHARED / "roads" / "i70_golden_to_vail.csv"


def test_truck_is_its_vecto_files() -> None:
    truck = builtin_vehicle("truck-40t")
    vecto = read_vecto_vehicle(DATA)
    pt = truck.powertrain
    assert pt.gear_ratios == vecto.gear_ratios and pt.final_drive == vecto.axle_ratio
    assert pt.wheel_radius_m == pytest.approx(vecto.dynamic_tyre_radius_m, rel=1e-12)
    assert pt.engine_inertia_kgm2 == vecto.engine_inertia_kgm2
    assert pt.idle_speed_rad_s == pytest.approx(vecto.idle_speed_rpm * np.pi / 30.0, rel=1e-12)
    assert pt.full_load_nm == tuple(vecto.full_load.full_load_nm)
    assert pt.converter is None and pt.shift.traction_interruption_s == vecto.traction_interruption_s == 1.0
    # Road load: rho CdA / 2 per kg of the effective mass, rolling resistance the axles' ISO-load weighting.
    m = pt.mass_kg
    assert truck.alpha4 * 2.0 * m == pytest.approx(1.188 * vecto.cda_m2, rel=1e-6)
    assert truck.alpha2 / truck.alpha1 == pytest.approx(vecto.weighted_rrc(), rel=1e-9)
    # Effective mass: VECTO's 40 t plus twelve wheels at the file's inertia and the engine reflected in 12th.
    r, c = pt.wheel_radius_m, pt.top_gear_ratio / pt.wheel_radius_m
    wheels = 12 * vecto.axles[0].inertia_kgm2 / r ** 2
    assert m == pytest.approx(vecto.max_mass_kg + wheels + pt.engine_inertia_kgm2 * c * c * 0.95, abs=0.1)
    # The measured map: about 46 % peak brake efficiency (a modern Euro VI diesel).
    assert 0.44 <= peak_brake_efficiency(truck) <= 0.47
    # The package's copy of the files is the shared one, byte for byte, with its licence.
    assert (DATA / "COPYING.txt").is_file()
    if (SHARED / "vehicles" / "vecto_40t_long_haul").is_dir():
        for f in DATA.iterdir():
            assert f.read_bytes() == (SHARED / "vehicles" / "vecto_40t_long_haul" / f.name).read_bytes(), f.name


@pytest.mark.slow
@pytest.mark.skipif(not I70.is_file(), reason="../shared/roads is absent (a user's clone)")
def test_pi_climbs_the_whole_i70_in_lower_gears() -> None:
    from ecocruise.control import PI, simulate
    from ecocruise.model import load_road

    truck = builtin_vehicle("truck-40t")
    road = load_road(I70)
    run = simulate(road, PI(params=truck), 25.0)
    v, gear, pos = np.asarray(run.v_mps), np.asarray(run.gear), np.asarray(run.position_m)
    assert not run.failed.any() if hasattr(run.failed, "any") else not run.failed
    # Up the Front Range (6.5 % at km 13) the 350 kW engine pulls the 40 t at about 10.3 m/s in 7th gear; no stall.
    assert gear.min() <= 8
    assert 9.0 < v.min() < 13.0
    # After the climb it regains its set point (within 0.5 m/s), and on the descents it holds it within 3 m/s
    # (the brakes take what engine braking cannot).
    i = int(np.argmin(v))
    assert np.any(np.abs(v[i:] - 25.0) < 0.5)
    assert v.max() < 28.0
    print(json.dumps({"v_min_mps": float(v.min()), "at_km": float(pos[i] / 1000.0), "gear_min": int(gear.min())}))

def test_a_climb_that_forces_the_truck_off_its_band_is_pulled_with_its_lower_gears() -> None:
    import dataclasses
    import warnings

    from ecocruise.model import Road
    from ecocruise.optimal import DPInfeasibleError, solve_dp
    from ecocruise.tuning import eco_dp_bounds

    truck = builtin_vehicle("truck-40t")
    # 1.5 km flat, 3 km at +4.5 %, 1.5 km flat: at 40 t the 350 kW engine holds about 14 m/s on 4.5 %, far below
    # the band's floor of 19 m/s, where the band's climbing bound (2631 Nm) would not even hold the grade.
    grade = np.concatenate([np.zeros(50), np.full(100, 0.045), np.zeros(50)])
    road = Road(name="climb", ds_m=30.0, grade=grade, elevation0_m=0.0)
    bounds = eco_dp_bounds(22.0, truck)
    assert bounds.cap_below_band is False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dp = solve_dp(road, 22.0, truck, bounds=bounds)
        assert dp.soft_band and 10.0 < dp.v_mps.min() < 19.0
        with pytest.raises(DPInfeasibleError, match="cannot be climbed"):
            solve_dp(road, 22.0, truck, bounds=dataclasses.replace(bounds, cap_below_band=True))
