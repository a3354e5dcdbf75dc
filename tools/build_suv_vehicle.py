"""Write the paper vehicle's built-in file (``src/ecocruise/data/vehicles/``) and the retired 1.9 L test vehicle.

* ``suv-1p9l-map.toml`` (into ``tests/data/``; no longer a built-in, see ``src/ecocruise/data/PROVENANCE.md``): the
  paper's body and driveline (everything of ``FORD_ESCAPE_2015`` but the engine) with
  the measured map of a 1.9 L DOHC spark-ignition engine, read from the two CSV files in ``shared/engines/``
  (beside the repository; see its ``PROVENANCE.md``). Its torque axis, full-load curve and motoring curve are
  scaled to the paper engine's 249.5 Nm peak: an engine of the same brake mean effective pressure, the usual
  practice for a different engine size (the BSFC map is kept as measured).
* ``paper-escape.toml``: exactly ``FORD_ESCAPE_2015``.

Usage::

    python tools/build_suv_vehicle.py [--engines DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import textwrap
from pathlib import Path

from ecocruise.model import (
    FORD_ESCAPE_2015,
    TabulatedFuelMap,
    VehicleParams,
    parse_vehicle,
    rpm_to_rad_s,
    write_vehicle,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ENGINES = REPO.parent / "shared" / "engines"
DEFAULT_OUT = REPO / "src" / "ecocruise" / "data" / "vehicles"

BSFC_CSV = "saturn_1p9l_dohc_bsfc.csv"
FULL_LOAD_CSV = "saturn_1p9l_dohc_full_load.csv"

#: The source's top load row lies above the engine's full-load curve: padding, not a measurement.
PADDING_TORQUE_NM = 171.6
#: Displacement [L] and rated speed [rpm] of the measured engine (the source's closed-throttle correlation).
DISPLACEMENT_L = 1.9
W_MAX_RPM = 6000.0
LHV_MJ_PER_KG = 42.6
FUEL_DENSITY_KG_PER_L = 0.749

SUV_NAME = "SUV with a scaled 1.9 L engine map"

PAPER_DESCRIPTION = (
    "The paper's vehicle (Abtahi, Rabbani & Nazari, An Automatic Tuning MPC with Application to Ecological Cruise "
    "Control, Table 1): 2015 Ford Escape with the 1.6 L EcoBoost engine and the 6F35 six-speed automatic. Eq. 1 "
    "road-load coefficients, the eq. 2 polynomial fuel map, and the plant's powertrain (full-load and motoring "
    "curves, shift schedule, torque converter). Identical to ecocruise.model._vehicle.FORD_ESCAPE_2015.")

ATTRIBUTION = (
    "Measured BSFC map of a 1.9 L four-cylinder DOHC spark-ignition engine (95 kW at 6000 rpm, 165 Nm at "
    "4800 rpm): NREL data file FC_SI95.m (Tony Markel, NREL, 1998), from Reilly, D. J. et al. (1991), "
    "'Saturn DOHC and SOHC Four Cylinder Engines', SAE paper 910676, Fig. 4. Torque axis scaled by "
    "{scale!r} = 249.5 Nm / 165.36 Nm (the paper vehicle's peak full-load torque over the 1.9 L engine's).")

LICENCE = """\
The engine figures are derived from a data file of NREL's ADVISOR vehicle simulator, under this licence:
Copyright (C) 2002-2011 Alliance for Sustainable Energy, LLC, Inc. All Rights Reserved.
Permission is hereby granted, free of charge, to any person obtaining a copy of this software and associated
documentation files (the "Software"), to deal in the Software without restriction, including without limitation
the rights to use, copy, modify, merge, publish, distribute, sublicense, and/or sell copies of the Software and to
permit persons to whom the Software is furnished to do so subject to the following conditions:
* The above copyright notice and this permission notice shall be included in all copies or substantial portions
  of the Software.
* The unmodified Software shall be characterized and/or branded as the "ADVISOR (R) Software," which is a
  registered trademark of the Alliance for Sustainable Energy, LLC, the manager and operator of the National
  Renewable Energy Laboratory for the United States Department of Energy.
* Any Software which contains derivative works may be distributed. However, any Software containing derivative
  works may not be distributed using the ADVISOR trademark or brand, without the express written authorization
  of the Alliance for Sustainable Energy, LLC.
THIS SOFTWARE IS PROVIDED "AS IS" AND ANY EXPRESS OR IMPLIED WARRANTIES, INCLUDING BUT NOT LIMITED TO, THE
IMPLIED WARRANTIES OF MERCHANTABILITY AND FITNESS FOR A PARTICULAR PURPOSE ARE DISCLAIMED. IN NO EVENT SHALL THE
ALLIANCE FOR SUSTAINABLE ENERGY, LLC, THE U.S. DEPARTMENT OF ENERGY, OR THE U.S. GOVERNMENT BE LIABLE FOR ANY
SPECIAL, INDIRECT OR CONSEQUENTIAL DAMAGES OR ANY DAMAGES WHATSOEVER, INCLUDING BUT NOT LIMITED TO CLAIMS
ASSOCIATED WITH THE LOSS OF DATA OR PROFITS, WHICH MAY RESULT FROM AN ACTION IN CONTRACT, NEGLIGENCE OR OTHER
TORTIOUS CLAIM BASED UPON THE ACCESS, USE OR PERFORMANCE OF THIS SOFTWARE."""


def _rows(path: Path) -> list[dict[str, float]]:
    with path.open(newline="", encoding="utf-8") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def torque_scale(full_load_nm: list[float]) -> float:
    """The paper engine's peak full-load torque over the measured engine's [-]."""
    return FORD_ESCAPE_2015.powertrain.peak_torque_nm / max(full_load_nm)


def build_suv_vehicle(engines: Path = DEFAULT_ENGINES) -> VehicleParams:
    """The SUV with the scaled 1.9 L map, from the CSV files in ``engines``."""
    bsfc = _rows(engines / BSFC_CSV)
    full = _rows(engines / FULL_LOAD_CSV)
    speeds = sorted({r["speed_rpm"] for r in bsfc})
    torques = sorted({r["torque_nm"] for r in bsfc if r["torque_nm"] != PADDING_TORQUE_NM})
    grid = {(r["speed_rpm"], r["torque_nm"]): r["bsfc_g_per_kwh"] for r in bsfc}
    values = tuple(tuple(grid[(w, t)] for t in torques) for w in speeds)
    fl_rpm = [r["speed_rpm"] for r in full]
    fl_nm = [r["torque_nm"] for r in full]
    scale = torque_scale(fl_nm)
    fuel_map = TabulatedFuelMap(speed_rpm=tuple(speeds), torque_nm=tuple(torques), values=values,
                                quantity="bsfc_g_per_kwh", torque_scale=scale,
                                lower_heating_value_mj_per_kg=LHV_MJ_PER_KG,
                                fuel_density_kg_per_l=FUEL_DENSITY_KG_PER_L, source=ATTRIBUTION.format(scale=scale))
    # Closed-throttle torque of the source, T_ct = -K0 (9 (w/w_max)^2 + 14 (w/w_max)) with
    # K0 = 4.448/3.281 * disp_L * 61.02/24 [Nm], scaled like the torque axis (same mean effective pressure).
    w_max = float(rpm_to_rad_s(W_MAX_RPM))
    k = 4.448 / 3.281 * DISPLACEMENT_L * 61.02 / 24.0 * scale
    powertrain = dataclasses.replace(
        FORD_ESCAPE_2015.powertrain,
        full_load_rpm=tuple(fl_rpm), full_load_nm=tuple(x * scale for x in fl_nm), max_speed_rad_s=w_max,
        motoring_nm_at_idle=0.0, motoring_nm_per_rad_s=k * 14.0 / w_max, motoring_nm_per_rad_s2=k * 9.0 / w_max ** 2)
    return dataclasses.replace(FORD_ESCAPE_2015, fuel_map=fuel_map, powertrain=powertrain, name=SUV_NAME)


def suv_description(params: VehicleParams) -> str:
    """The ``description`` of the SUV's file: what it is, how it was built, the attribution and the licence."""
    fm = params.fuel_map
    assert isinstance(fm, TabulatedFuelMap)
    summary = (
        "The paper's 2015 Ford Escape body and driveline (road load alpha0..alpha4, mass, wheel, 6F35 gears, final "
        "drive, efficiency, idle speed, inertia, torque lag, shift schedule, torque converter) with a measured 1.9 L "
        f"DOHC SI engine map scaled to the paper engine's peak torque: torque_scale = {fm.torque_scale!r} = "
        "249.5 Nm / 165.36 Nm on the map's torque axis, the full-load curve and the motoring curve (a larger engine "
        "of the same BMEP, the usual fc_trq_scale practice). The BSFC values are the measured ones, 12 speeds x 10 "
        "loads (the source's 171.6 Nm row is padding above the full-load curve and is dropped). Rev limit "
        f"{W_MAX_RPM:g} rpm (the map's last speed). Motoring torque from the source's closed-throttle correlation "
        "T_ct = -4.448/3.281 * 1.9 * 61.02/24 * (9 (w/w_max)^2 + 14 (w/w_max)) Nm, w_max = 6000 rpm, times "
        f"torque_scale. Fuel: lower heating value {LHV_MJ_PER_KG:g} MJ/kg, density {FUEL_DENSITY_KG_PER_L:g} kg/L.")
    wrap = functools.partial(textwrap.fill, width=110, break_long_words=False, break_on_hyphens=False)
    return "\n".join([wrap(summary), "", wrap(fm.source), "", LICENCE])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engines", type=Path, default=DEFAULT_ENGINES, help="folder with the two engine CSV files")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder to write the vehicle files to")
    args = ap.parse_args(argv)
    suv = build_suv_vehicle(args.engines)
    for folder, name, params, description in (
            (REPO / "tests" / "data", "suv-1p9l-map", suv, suv_description(suv)),
            (args.out, "paper-escape", FORD_ESCAPE_2015, textwrap.fill(PAPER_DESCRIPTION, width=110))):
        path = write_vehicle(params, folder / f"{name}.toml", description=description)
        # What was written must read back to the same vehicle, bit for bit.
        if parse_vehicle(path.read_text(encoding="utf-8"), str(path)) != params:
            raise SystemExit(f"{path}: does not read back to the vehicle written")
        print(f"wrote {path}")
    pt = suv.powertrain
    w = pt.max_speed_rad_s
    print(f"torque_scale = {suv.fuel_map.torque_scale!r}; peak full load {pt.peak_torque_nm!r} Nm; motoring at "
          f"{W_MAX_RPM:g} rpm {pt.motoring_nm_per_rad_s * w + pt.motoring_nm_per_rad_s2 * w * w:.1f} Nm")


if __name__ == "__main__":
    main()
