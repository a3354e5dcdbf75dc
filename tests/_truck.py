"""A 40 t long-haul truck with a 12-speed AMT for the plant's tests, from VECTO's "Generic 40t Long Haul Truck".

The numbers are those of ``shared/vehicles/vecto_40t_long_haul/`` (VECTO 2.2 test data, EUPL 1.1; see its
PROVENANCE.md). This helper is private to the tests and deliberately small: the package's own VECTO readers
(``ecocruise.vecto_io``) are written separately; the fuel map here is read from the ``.vmap`` file, everything
else is typed in from the other files.

Modelling choices (documented here, since the files leave them open):

* **Fuel map.** The ``.vmap`` rows are scattered ``rpm, Nm, g/h`` points, one line of loads per engine speed.
  The positive loads of each speed line are interpolated onto one torque grid (200 to 2200 Nm in 200 Nm
  steps, and 2300 Nm), linearly, and extended linearly along the line's last slope above its last point (the
  full-load end, 1100-2300 Nm); the map's zero-torque column is then the package's Willans extrapolation of
  the two lowest loads (the file's measured 0 Nm rates are not used). Diesel, LHV 42.7 MJ/kg, 0.832 kg/L.
* **Motoring torque.** The ``.vfld`` drag torque fitted with the package's ``-(c0 + c1 w + c2 w^2)``, w in rad/s,
  by non-negative least squares (``scipy.optimize.nnls``).
* **Torque lag.** The file's PT1 is 0.6 s up to 1400 rpm, falling to 0.25 s at 1800 rpm; the plant has one
  time constant: 0.3 s, the value in the cruise band (1100-1700 rpm) weighted toward its upper half, where a
  truck climbs and accelerates.
* **Driveline efficiency.** A constant 0.95: a direct-drive top gear (no gear mesh in the box) plus the hypoid
  axle (about 96 %) and the bearings and seals (the loss maps the ``.vgbx`` names are not copied).
* **Rolling resistance.** 0.0060, the mass-weighted coefficient of the combination: the tractor's steer axle
  0.0055 and drive axle 0.0065 from the file, the trailer's axles (not in the file) taken at the mean of the two.
* **Mass.** 40,000 kg (VECTO's maximum), plus the rotating inertia as an equivalent mass: the six tractor wheels
  (steer 2, twin drive 4) at the file's 14.9 kg m^2 each and as many trailer wheels (assumed alike), ``12 * 14.9
  / r^2`` = 750 kg, and the engine reflected in 12th gear, ``J_e (i_12 i_fd / r)^2 eta`` = 138 kg (the plant
  splits that one off again as the crank side); the gearbox inertia is 0 in the file. As in the paper's model
  every road load is the per-mass coefficient times this effective mass, so gravity and rolling resistance are
  2.2 % above the 40 t figures (the car's model does the same).
* **Road load.** ``alpha1 = g``, ``alpha2 = g C_rr``, ``alpha3 = 0``, ``alpha4 = rho CdA / (2 m)`` with
  rho = 1.18 kg/m^3 and CdA = 6.2985 m^2; ``alpha0 = i_12 i_fd eta / (r m)``.
* **Coasting.** Neutral coasting allowed (VECTO's EcoRoll); re-engagement 1.0 s, the truck's traction
  interruption (the same clutch and synchroniser action as a shift); idle fuel the map's zero-load rate at idle.
* **Shifts.** :func:`~ecocruise.driveline.engine_speed_shift_schedule` with its defaults (upshift 1200/1700 rpm,
  downshift 800/1200 rpm at light/heavy pedal) and a 1.0 s traction interruption (``TracInt``).
* **Plant.** :func:`truck_plant_params`: injection resumes at 700 rpm on a closed pedal (a diesel's
  re-engagement speed, 140 rpm above idle; the car's 1000 rpm default would end a 12th-gear cut at 19.7 m/s) and
  the service brakes deliver up to 150 kN (0.37 g).
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from ecocruise.driveline import engine_speed_shift_schedule
from ecocruise.fuel_map import TabulatedFuelMap
from ecocruise.plant import PlantParams
from ecocruise.vehicle import Powertrain, VehicleParams, zero_load_fuel_rate_kg_h

VECTO_DIR = Path(__file__).resolve().parents[1] / "shared" / "vehicles" / "vecto_40t_long_haul"
if not VECTO_DIR.is_dir():
    VECTO_DIR = Path("/work/shared/vehicles/vecto_40t_long_haul")
VMAP = VECTO_DIR / "40t_Long_Haul_Truck.vmap"

RPM = math.pi / 30.0
G = 9.81
STATIC_MASS_KG = 40_000.0
WHEEL_INERTIA_KGM2 = 14.9
N_WHEELS = 12
WHEEL_RADIUS_M = 0.48827
GEAR_RATIOS = (14.93, 11.64, 9.02, 7.04, 5.64, 4.40, 3.39, 2.65, 2.05, 1.60, 1.28, 1.00)
FINAL_DRIVE = 2.59
ETA = 0.95
ENGINE_INERTIA_KGM2 = 5.1471
IDLE_RPM = 560.0
MAX_RPM = 2100.0
CRR = 0.0060
RHO = 1.18
CDA_M2 = 6.2985
TRACTION_INTERRUPTION_S = 1.0
RATED_POWER_W = 350e3
FULL_LOAD = ((560, 1180), (600, 1282), (800, 1791), (1000, 2300), (1200, 2300), (1400, 2300), (1600, 2079),
             (1800, 1857), (2000, 1352), (2100, 1100))
DRAG = ((560, -149), (600, -148), (800, -149), (1000, -160), (1200, -179), (1400, -203), (1600, -235),
        (1800, -264), (2000, -301), (2100, -320))
TORQUE_GRID_NM = (*range(200, 2201, 200), 2300)


def read_vmap(path: Path = VMAP) -> TabulatedFuelMap:
    """The ``.vmap`` as a fuel-rate map [g/s]: each speed line's positive loads on one torque grid."""
    rows = []
    for line in path.read_text(encoding="utf-8-sig").splitlines()[1:]:
        if line.strip():
            rows.append(tuple(float(x) for x in line.split(",")))
    data = np.asarray(rows)
    grid = np.asarray(TORQUE_GRID_NM, dtype=float)
    speeds = np.unique(data[:, 0])
    values = []
    for n in speeds:
        pts = data[(data[:, 0] == n) & (data[:, 1] > 0)]
        t, f = pts[:, 1], pts[:, 2] / 3600.0
        order = np.argsort(t)
        t, f = t[order], f[order]
        row = np.interp(grid, t, f)
        above = grid > t[-1]
        row[above] = f[-1] + (f[-1] - f[-2]) / (t[-1] - t[-2]) * (grid[above] - t[-1])
        values.append(tuple(float(x) for x in row))
    return TabulatedFuelMap(speed_rpm=tuple(float(x) for x in speeds), torque_nm=tuple(float(x) for x in grid),
                            values=tuple(values), quantity="fuel_rate_g_per_s", lower_heating_value_mj_per_kg=42.7,
                            fuel_density_kg_per_l=0.832, source="VECTO Generic 40t Long Haul Truck (EUPL 1.1)")


def drag_coefficients() -> tuple[float, float, float]:
    """``(c0, c1, c2)`` >= 0 of ``T_mot(w) = -(c0 + c1 w + c2 w^2)`` fitted to the ``.vfld`` drag torque."""
    w = np.array([n for n, _ in DRAG]) * RPM
    t = -np.array([d for _, d in DRAG], dtype=float)
    coef, _ = nnls(np.column_stack([np.ones_like(w), w, w * w]), t)
    return float(coef[0]), float(coef[1]), float(coef[2])


@cache
def truck() -> VehicleParams:
    """The 40 t truck (see the module notes)."""
    c12 = GEAR_RATIOS[-1] * FINAL_DRIVE / WHEEL_RADIUS_M
    mass = STATIC_MASS_KG + N_WHEELS * WHEEL_INERTIA_KGM2 / WHEEL_RADIUS_M ** 2 + ENGINE_INERTIA_KGM2 * c12 ** 2 * ETA
    c0, c1, c2 = drag_coefficients()
    shift = engine_speed_shift_schedule(GEAR_RATIOS, FINAL_DRIVE, WHEEL_RADIUS_M,
                                        traction_interruption_s=TRACTION_INTERRUPTION_S)
    fm = read_vmap()
    pt = Powertrain(mass_kg=mass, wheel_radius_m=WHEEL_RADIUS_M, gear_ratios=GEAR_RATIOS, final_drive=FINAL_DRIVE,
                    driveline_efficiency=ETA, full_load_rpm=tuple(float(n) for n, _ in FULL_LOAD),
                    full_load_nm=tuple(float(t) for _, t in FULL_LOAD), motoring_nm_at_idle=c0,
                    motoring_nm_per_rad_s=c1, motoring_nm_per_rad_s2=c2, idle_speed_rad_s=IDLE_RPM * RPM,
                    max_speed_rad_s=MAX_RPM * RPM, engine_inertia_kgm2=ENGINE_INERTIA_KGM2,
                    torque_time_constant_s=0.3, shift=shift, converter=None, idle_fuel_kg_h=1.0,
                    neutral_coasting=True, neutral_reengage_s=TRACTION_INTERRUPTION_S)
    veh = VehicleParams(alpha0=pt.alpha0, alpha1=G, alpha2=G * CRR, alpha3=0.0, alpha4=RHO * CDA_M2 / (2.0 * mass),
                        fuel_map=fm, powertrain=pt, name="VECTO Generic 40t Long Haul Truck, 12-speed AMT")
    idle = float(zero_load_fuel_rate_kg_h(pt.idle_speed_rad_s, veh))
    from dataclasses import replace
    return replace(veh, powertrain=replace(pt, idle_fuel_kg_h=idle))


def truck_plant_params(**kwargs: float) -> PlantParams:
    """Plant parameters for the truck: injection resumes at 700 rpm, brakes up to 150 kN (module notes)."""
    kw = {"dfco_reengage_speed_rad_s": 700.0 * RPM, "brake_max_n": 150e3, **kwargs}
    return PlantParams(vehicle=truck(), **kw)
