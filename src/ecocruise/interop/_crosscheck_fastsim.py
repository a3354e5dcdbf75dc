"""FASTSim for the cross-check: the lazy import, the vehicle file, the shipped and matched vehicles, one run.

Everything here speaks to FASTSim itself: finding and reading the Escape file
(:func:`default_vehicle_path`, :func:`shipped_vehicle`), fitting ecocruise's road load for the matched
vehicle (:func:`fit_road_load`, :func:`matched_vehicle`), running one FASTSim cycle with the trace-miss
check and measuring FASTSim's marginal fuel per wheel joule. Driving ecocruise's speed traces through it and
comparing the two models is in :mod:`ecocruise.interop`, which describes the method and re-exports every
public name here.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..model import FORD_ESCAPE_2015, VehicleParams

__all__ = [
    "FASTSIM_LHV_J_PER_KG", "VEHICLE_FILE_NAME", "VEHICLE_PATH_ENV", "TraceMissError",
    "default_vehicle_path", "import_fastsim", "fastsim_version", "LINE_HAUL_FILE_NAME", "line_haul_vehicle",
    "RoadLoadFit", "FastsimVehicle", "shipped_vehicle", "matched_vehicle", "fit_road_load",
    "fastsim_marginal_fuel_kg_per_j",
]

#: Lower heating value used to turn FASTSim's fuel energy into fuel mass [J/kg]: FASTSim's own gasoline
#: (``fs.specific_energy_joules_per_kilogram`` of the Escape file).
FASTSIM_LHV_J_PER_KG = 43.2e6
#: The FASTSim vehicle file under ``shared/fastsim/``.
VEHICLE_FILE_NAME = "2016_FORD_Escape_4cyl_2WD_f3.yaml"
#: FASTSim 2's class 8 line-haul truck under ``shared/fastsim/`` (read with FASTSim 3's converter).
LINE_HAUL_FILE_NAME = "Line_Haul_Conv_fastsim2.yaml"
#: Environment variable that names the vehicle file explicitly.
VEHICLE_PATH_ENV = "ECOCRUISE_FASTSIM_VEHICLE"
#: The installation hint of the lazy import.
_INSTALL_HINT = 'pip install -e ".[fastsim]"'
#: Grade of the +-grade probe of FASTSim's marginal fuel per wheel joule [rise/run].
_PROBE_GRADE = 0.005
#: Length of the probe's steady hold [s].
_PROBE_HOLD_S = 30


class TraceMissError(RuntimeError):
    """FASTSim did not follow the speed trace within the tolerance (the fuel would be of another drive)."""


# ---------------------------------------------------------------------------------------------------
# FASTSim and its vehicle file
# ---------------------------------------------------------------------------------------------------

def import_fastsim() -> Any:
    """Import and return the ``fastsim`` module (3.x).

    Raises
    ------
    ImportError
        When FASTSim is not installed, naming the extra: ``pip install -e ".[fastsim]"``.
    """
    try:
        import fastsim
    except ImportError as exc:
        raise ImportError(f"the FASTSim cross-check needs NREL FASTSim 3 (fastsim>=3.1): {_INSTALL_HINT} "
                          "(or pip install fastsim)") from exc
    return fastsim


def fastsim_version() -> str:
    """Installed FASTSim version (``importlib.metadata``), or ``""`` when it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fastsim")
    except PackageNotFoundError:
        return ""


def default_vehicle_path(file_name: str = VEHICLE_FILE_NAME) -> Path | None:
    """Where a FASTSim vehicle file (default the Escape's) is, or None when it is nowhere to be found.

    Looked up in order: for the Escape, the file named by ``$ECOCRUISE_FASTSIM_VEHICLE``; ``shared/fastsim/`` in
    the repository root of this checkout; ``shared/fastsim/`` beside it (where CI and the work tree keep
    ``shared/``).
    """
    env = os.environ.get(VEHICLE_PATH_ENV)
    if env and file_name == VEHICLE_FILE_NAME:
        p = Path(env)
        return p if p.is_file() else None
    root = Path(__file__).resolve().parents[3]
    for base in (root / "shared", root.parent / "shared"):
        p = base / "fastsim" / file_name
        if p.is_file():
            return p
    return None


@dataclass(frozen=True)
class RoadLoadFit:
    """FASTSim road-load coefficients fitted to ecocruise's road load on the flat.

    Attributes
    ----------
    mass_kg : vehicle mass the rolling resistance is computed with [kg]
    wheel_rr_coef : rolling-resistance coefficient [-]
    drag_coef : drag coefficient [-] (with ``frontal_area_m2``)
    frontal_area_m2 : frontal area, kept from the FASTSim vehicle [m^2]
    air_density_kg_m3, gravity_mps2 : FASTSim's effective air density [kg/m^3] and gravity [m/s^2], measured in
        a steady FASTSim cruise so that the fit is in FASTSim's own forces
    fit_range_mps : the speeds fitted over [m/s]
    residual_rms_n, residual_max_rel : RMS [N] and largest relative residual [-] of the fit over the range
    """

    mass_kg: float
    wheel_rr_coef: float
    drag_coef: float
    frontal_area_m2: float
    air_density_kg_m3: float
    gravity_mps2: float
    fit_range_mps: tuple[float, float]
    residual_rms_n: float
    residual_max_rel: float

    def force_n(self, v_mps: np.ndarray | float) -> np.ndarray:
        """FASTSim's road load on the flat at ``v_mps`` [N]: ``m g Crr + rho Cd A V^2 / 2``."""
        v = np.asarray(v_mps, dtype=float)
        return (self.mass_kg * self.gravity_mps2 * self.wheel_rr_coef
                + 0.5 * self.air_density_kg_m3 * self.drag_coef * self.frontal_area_m2 * v * v)

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        return {"mass_kg": self.mass_kg, "wheel_rr_coef": self.wheel_rr_coef, "drag_coef": self.drag_coef,
                "frontal_area_m2": self.frontal_area_m2, "air_density_kg_m3": self.air_density_kg_m3,
                "gravity_mps2": self.gravity_mps2, "fit_range_mps": list(self.fit_range_mps),
                "residual_rms_n": self.residual_rms_n, "residual_max_rel": self.residual_max_rel}


@dataclass(frozen=True)
class FastsimVehicle:
    """A FASTSim 3 conventional vehicle, held as its JSON text so that every run starts from a fresh copy.

    Attributes
    ----------
    name : FASTSim's vehicle name
    variant : "shipped" (the file as read, power ramp set to ``pwr_ramp_lag_s``) or "matched"
        (:func:`matched_vehicle`)
    data_json : the vehicle as FASTSim's ``to_dict()``, serialised as JSON
    source : the file it was read from
    file_pwr_ramp_lag_s : the engine power ramp the file itself had [s]
    road_load : the fit of a matched vehicle (None for the shipped one)
    """

    name: str
    variant: str
    data_json: str
    source: str
    file_pwr_ramp_lag_s: float
    road_load: RoadLoadFit | None = None

    @property
    def data(self) -> dict[str, Any]:
        """A fresh copy of the vehicle as a dict."""
        return json.loads(self.data_json)

    @property
    def fingerprint(self) -> str:
        """A hash of the vehicle data (cache key)."""
        return hashlib.sha1(self.data_json.encode()).hexdigest()

    def _conv(self) -> dict[str, Any]:
        return self.data["pt_type"]["Conv"]

    @property
    def mass_kg(self) -> float:
        """Vehicle mass [kg]."""
        return float(self.data["mass_kilograms"])

    @property
    def kinetic_mass_kg(self) -> float:
        """Mass whose ``m V^2 / 2`` is the stored kinetic energy: the mass plus the wheels' inertia [kg]."""
        d = self.data
        ch = d["chassis"]
        return float(d["mass_kilograms"]) + ch["num_wheels"] * ch["wheel_inertia_kilogram_square_meters"] / (
            ch["wheel_radius_meters"] ** 2)

    @property
    def pwr_ramp_lag_s(self) -> float:
        """Engine power ramp of the vehicle as used [s]."""
        return float(self._conv()["fc"]["pwr_ramp_lag_seconds"])

    @property
    def dfco_enabled(self) -> bool:
        """Whether FASTSim's deceleration fuel cut-off is on."""
        return bool(self._conv()["dfco_cntrl"]["dfco_enabled"])

    @property
    def fuel_specific_energy_j_per_kg(self) -> float:
        """The fuel storage's specific energy in the vehicle file [J/kg] (43.2 MJ/kg for gasoline)."""
        return float(self._conv()["fs"]["specific_energy_joules_per_kilogram"])

    def build(self) -> Any:
        """A new ``fastsim.Vehicle``."""
        return import_fastsim().Vehicle.from_dict(self.data)

    def with_data(self, data: dict[str, Any], **changes: Any) -> FastsimVehicle:
        """A copy with other vehicle data (validated by FASTSim) and other attributes."""
        import_fastsim().Vehicle.from_dict(data)
        return replace(self, data_json=json.dumps(data), **changes)

    def with_pwr_ramp(self, seconds: float) -> FastsimVehicle:
        """A copy with the engine power ramp ``seconds`` [s] (6 s is the database's; 1 s is the one to use)."""
        if not math.isfinite(seconds) or seconds <= 0:
            raise ValueError(f"the power ramp must be a positive number of seconds, got {seconds!r}")
        d = self.data
        d["pt_type"]["Conv"]["fc"]["pwr_ramp_lag_seconds"] = float(seconds)
        return self.with_data(d)

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        return {"name": self.name, "variant": self.variant, "source": self.source, "mass_kg": self.mass_kg,
                "kinetic_mass_kg": self.kinetic_mass_kg, "pwr_ramp_lag_s": self.pwr_ramp_lag_s,
                "file_pwr_ramp_lag_s": self.file_pwr_ramp_lag_s, "dfco_enabled": self.dfco_enabled,
                "road_load": None if self.road_load is None else self.road_load.summary()}


def _read_conventional(path: Path) -> tuple[dict[str, Any], float]:
    """A conventional FASTSim vehicle file (FASTSim 3, or 2 converted by FASTSim 3) as its dict, and its engine power
    ramp [s]."""
    veh = import_fastsim().Vehicle.from_file(str(path))
    if veh.veh_type() != "Conv":
        raise ValueError(f"{path}: the cross-check needs a conventional (Conv) FASTSim vehicle, got "
                         f"{veh.veh_type()!r}")
    data = veh.to_dict()
    return data, float(data["pt_type"]["Conv"]["fc"]["pwr_ramp_lag_seconds"])


def shipped_vehicle(path: str | os.PathLike[str] | None = None, pwr_ramp_lag_s: float = 1.0) -> FastsimVehicle:
    """FASTSim's 2016 Ford Escape as in the file, with a ``pwr_ramp_lag_s`` engine power ramp.

    Parameters
    ----------
    path : the FASTSim 3 vehicle YAML; None: :func:`default_vehicle_path`
    pwr_ramp_lag_s : engine power ramp to use [s]; the file's own value is kept in ``file_pwr_ramp_lag_s``
        (1 s in the shared file, changed there from the database's 6 s)

    Raises
    ------
    FileNotFoundError
        When no path is given and none of the default places has the file.
    """
    import_fastsim()  # the installation hint before any path is looked up
    if path is None:
        path = default_vehicle_path()
        if path is None:
            raise FileNotFoundError(f"FASTSim vehicle {VEHICLE_FILE_NAME} not found: set ${VEHICLE_PATH_ENV} or "
                                    "put it under shared/fastsim/ in or beside the repository")
    path = Path(path)
    data, file_ramp = _read_conventional(path)
    out = FastsimVehicle(name=str(data.get("name") or path.stem), variant="shipped", data_json=json.dumps(data),
                         source=str(path), file_pwr_ramp_lag_s=file_ramp)
    return out if file_ramp == pwr_ramp_lag_s else out.with_pwr_ramp(pwr_ramp_lag_s)


def line_haul_vehicle(path: str | os.PathLike[str] | None = None, mass_kg: float = 40_000.0,
                      pwr_ramp_lag_s: float = 1.0) -> FastsimVehicle:
    """FASTSim's class 8 line-haul tractor-trailer (a FASTSim 2 file, converted by FASTSim 3), loaded to ``mass_kg``.

    Parameters
    ----------
    path : the FASTSim 2 YAML; None: ``shared/fastsim/Line_Haul_Conv_fastsim2.yaml``
        (:func:`default_vehicle_path`)
    mass_kg : total mass [kg]: the difference to the file's (about 32 t) goes into its cargo mass (the file's
        17,236 kg), as a heavier payload would
    pwr_ramp_lag_s : engine power ramp [s] (the file's 6 s lags a speed trace; 1 s follows it, as for the Escape)

    Raises
    ------
    FileNotFoundError
        When no path is given and the file is nowhere to be found.
    """
    import_fastsim()
    if path is None:
        path = default_vehicle_path(LINE_HAUL_FILE_NAME)
        if path is None:
            raise FileNotFoundError(f"FASTSim vehicle {LINE_HAUL_FILE_NAME} not found: put it under shared/fastsim/ "
                                    "in or beside the repository")
    path = Path(path)
    data, file_ramp = _read_conventional(path)
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg must be positive, got {mass_kg!r}")
    extra = float(mass_kg) - float(data["mass_kilograms"])
    data["chassis"]["cargo_mass_kilograms"] = float(data["chassis"]["cargo_mass_kilograms"]) + extra
    data["mass_kilograms"] = float(mass_kg)
    data["name"] = f"{data.get('name') or path.stem} at {mass_kg / 1000:g} t"
    out = FastsimVehicle(name=str(data["name"]), variant="shipped", data_json=json.dumps(data), source=str(path),
                         file_pwr_ramp_lag_s=file_ramp)
    out = out.with_data(data)
    return out if file_ramp == pwr_ramp_lag_s else out.with_pwr_ramp(pwr_ramp_lag_s)


# ---------------------------------------------------------------------------------------------------
# Running FASTSim
# ---------------------------------------------------------------------------------------------------

def _sim_params(tol_mps: float, tol_dist_m: float = 1.0) -> Any:
    fsim = import_fastsim()
    d = fsim.SimParams.default().to_dict()
    d["trace_miss_opts"] = "AllowChecked"
    # FASTSim errs when either the absolute or the fractional speed tolerance is exceeded: the fractional one is
    # the absolute one per m/s, so that above 1 m/s the absolute tolerance governs.
    d["trace_miss_tol"] = {"tol_dist": float(tol_dist_m), "tol_dist_frac": max(1e-3, float(tol_dist_m) / 1000.0),
                           "tol_speed": float(tol_mps),
                           "tol_speed_frac": float(tol_mps)}
    return fsim.SimParams.from_dict(d)


def _run_cycle(vehicle: FastsimVehicle, time_s: np.ndarray, speed_mps: np.ndarray, grade: np.ndarray,
               tol_mps: float, elevation0_m: float = 0.0, tol_dist_m: float = 1.0) -> dict[str, np.ndarray]:
    """Run one FASTSim cycle; the histories that matter, one value per cycle point (index 0: the start)."""
    fsim = import_fastsim()
    cyc = fsim.Cycle.from_dict({"time_seconds": [float(x) for x in time_s],
                                "speed_meters_per_second": [float(x) for x in speed_mps],
                                "grade": [float(x) for x in grade], "init_elev_meters": float(elevation0_m)})
    sd = fsim.SimDrive(vehicle.build(), cyc, _sim_params(tol_mps, tol_dist_m))
    try:
        sd.run()
    except RuntimeError as exc:
        text = str(exc).split("Stack backtrace")[0].strip()
        if "trace miss" in text or "failed to meet speed trace" in text:
            raise TraceMissError(f"FASTSim missed the speed trace by more than {tol_mps:g} m/s:\n{text}") from None
        raise RuntimeError(f"FASTSim failed: {text}") from None
    out = sd.to_dict()
    vh = out["veh"]["history"]
    fc = out["veh"]["pt_type"]["Conv"]["fc"]["history"]
    hist = {"time_s": vh["time_seconds"], "speed_mps": vh["speed_ach_meters_per_second"],
            "dist_m": vh["dist_meters"], "energy_ascent_j": vh["energy_ascent_joules"],
            "energy_tractive_j": vh["energy_tractive_joules"], "pwr_ascent_w": vh["pwr_ascent_watts"],
            "pwr_drag_w": vh["pwr_drag_watts"], "pwr_rr_w": vh["pwr_rr_watts"],
            "energy_fuel_j": fc["energy_fuel_joules"], "fc_on": fc["fc_on"]}
    hist = {k: np.asarray(v, dtype=float) for k, v in hist.items()}
    if any(v.size != len(time_s) for v in hist.values()):
        raise RuntimeError("FASTSim's history does not have one entry per cycle point (save_interval must be 1)")
    miss = np.abs(hist["speed_mps"] - np.asarray(speed_mps, dtype=float))
    if miss.size and float(miss.max()) > tol_mps:
        i = int(np.argmax(miss))
        raise TraceMissError(f"FASTSim missed the speed trace by {miss[i]:.4f} m/s (> {tol_mps:g} m/s) at "
                             f"t = {time_s[i]:.1f} s: achieved {hist['speed_mps'][i]:.3f}, prescribed "
                             f"{speed_mps[i]:.3f} m/s")
    hist["max_miss_mps"] = np.array(float(miss.max()) if miss.size else 0.0)
    return hist


def _lead_in(v0_mps: float, accel_mps2: float, hold_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and speeds [m/s] of a flat lead-in from rest to ``v0`` in 1-s steps, then a hold."""
    if not (math.isfinite(accel_mps2) and accel_mps2 > 0):
        raise ValueError(f"lead_in_accel_mps2 must be positive, got {accel_mps2!r}")
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"lead_in_hold_s must be >= 0, got {hold_s!r}")
    n_ramp = max(int(math.ceil(v0_mps / accel_mps2 - 1e-9)), 1)
    n_hold = int(math.ceil(hold_s - 1e-9))
    v = np.concatenate([v0_mps * np.arange(n_ramp + 1) / n_ramp, np.full(n_hold, v0_mps)])
    return np.arange(v.size, dtype=float), v


_MARGINAL_CACHE: dict[tuple[str, float, float, float], float] = {}


def fastsim_marginal_fuel_kg_per_j(vehicle: FastsimVehicle, v_ref_mps: float,
                                   lhv_j_per_kg: float = FASTSIM_LHV_J_PER_KG,
                                   lead_in_accel_mps2: float = 1.0) -> float:
    """FASTSim's marginal fuel per joule of wheel work in steady cruise on the flat at ``v_ref_mps`` [kg/J].

    The price at which a run's kinetic-energy change is booked in FASTSim's fuel (ecocruise's twin is
    :func:`~ecocruise.model.marginal_fuel_kg_per_j`). Measured in FASTSim: two steady cruises at
    ``v_ref_mps`` on grades of +-0.5 %, ``k = (fuel(+) - fuel(-)) / (tractive work(+) - tractive work(-))``.
    """
    key = (vehicle.fingerprint, round(float(v_ref_mps), 9), float(lhv_j_per_kg), float(lead_in_accel_mps2))
    if key not in _MARGINAL_CACHE:
        # The lead-in's acceleration only brings the vehicle to speed (a truck needs a gentler one than 1 m/s^2).
        t_lead, v_lead = _lead_in(float(v_ref_mps), lead_in_accel_mps2, 10.0)
        n = _PROBE_HOLD_S
        t = np.concatenate([t_lead, t_lead[-1] + np.arange(1, n + 1)])
        v = np.concatenate([v_lead, np.full(n, float(v_ref_mps))])
        res = []
        for g in (_PROBE_GRADE, -_PROBE_GRADE):
            grade = np.concatenate([np.zeros(t_lead.size), np.full(n, g)])
            h = _run_cycle(vehicle, t, v, grade, 0.01)
            i0 = t_lead.size - 1
            res.append((h["energy_fuel_j"][-1] - h["energy_fuel_j"][i0],
                        h["energy_tractive_j"][-1] - h["energy_tractive_j"][i0]))
        (f_up, w_up), (f_dn, w_dn) = res
        _MARGINAL_CACHE[key] = float((f_up - f_dn) / lhv_j_per_kg / (w_up - w_dn))
    return _MARGINAL_CACHE[key]


_CONSTANTS_CACHE: dict[str, tuple[float, float]] = {}


def _fastsim_constants(vehicle: FastsimVehicle, v_mps: float = 25.0) -> tuple[float, float]:
    """FASTSim's effective air density [kg/m^3] and gravity [m/s^2] from a steady cruise of ``vehicle``."""
    if vehicle.fingerprint not in _CONSTANTS_CACHE:
        t, v = _lead_in(v_mps, 1.0, 5.0)
        h = _run_cycle(vehicle, t, v, np.zeros(t.size), 0.01)
        ch = vehicle.data["chassis"]
        rho = h["pwr_drag_w"][-1] / (0.5 * ch["drag_coef"] * ch["frontal_area_square_meters"] * v_mps ** 3)
        g = h["pwr_rr_w"][-1] / (vehicle.mass_kg * ch["wheel_rr_coef"] * v_mps)
        _CONSTANTS_CACHE[vehicle.fingerprint] = (float(rho), float(g))
    return _CONSTANTS_CACHE[vehicle.fingerprint]


def fit_road_load(base: FastsimVehicle, params: VehicleParams = FORD_ESCAPE_2015,
                  fit_range_mps: tuple[float, float] = (20.0, 34.0), n_points: int = 57) -> RoadLoadFit:
    """Least-squares FASTSim ``(Crr, Cd)`` that reproduce ecocruise's road load on the flat.

    Parameters
    ----------
    base : the FASTSim vehicle whose frontal area, air density and gravity are used
    params : ecocruise's vehicle; its road load is :func:`ecocruise.plant.road_load_forces_n` (rolling,
        linear and aerodynamic terms at zero grade) with ``Powertrain.mass_kg``
    fit_range_mps : speeds to fit over [m/s] (the cruise band)
    n_points : speeds in the range (evenly spaced)

    Returns
    -------
    RoadLoadFit
        ``m g Crr + rho Cd A V^2 / 2`` closest to ``m (alpha2 + alpha3 V + alpha4 V^2)`` in least squares.
    """
    from ..plant import road_load_forces_n

    lo, hi = (float(x) for x in fit_range_mps)
    if not (0 < lo < hi):
        raise ValueError(f"fit_range_mps must be (low, high) with 0 < low < high, got {fit_range_mps!r}")
    rho, g = _fastsim_constants(base)
    m = float(params.powertrain.mass_kg)
    area = float(base.data["chassis"]["frontal_area_square_meters"])
    v = np.linspace(lo, hi, n_points)
    _, rolling, linear, aero = road_load_forces_n(v, 0.0, params)
    target = rolling + linear + aero
    a = np.column_stack([np.full_like(v, m * g), 0.5 * rho * area * v * v])
    (crr, cd), *_ = np.linalg.lstsq(a, target, rcond=None)
    resid = a @ np.array([crr, cd]) - target
    return RoadLoadFit(mass_kg=m, wheel_rr_coef=float(crr), drag_coef=float(cd), frontal_area_m2=area,
                       air_density_kg_m3=rho, gravity_mps2=g, fit_range_mps=(lo, hi),
                       residual_rms_n=float(np.sqrt(np.mean(resid ** 2))),
                       residual_max_rel=float(np.max(np.abs(resid / target))))


def matched_vehicle(base: FastsimVehicle | None = None, params: VehicleParams = FORD_ESCAPE_2015,
                    fit_range_mps: tuple[float, float] = (20.0, 34.0)) -> FastsimVehicle:
    """FASTSim's Escape engine on ecocruise's vehicle body, with FASTSim's deceleration fuel cut on.

    Parameters
    ----------
    base : the FASTSim vehicle whose engine, transmission and auxiliary load are kept (default
        :func:`shipped_vehicle`)
    params : ecocruise's vehicle: its effective mass ``Powertrain.mass_kg`` (rotating inertia included, so
        the wheels' inertia is set to 0) and its road load (:func:`fit_road_load` over ``fit_range_mps``)
    fit_range_mps : speeds of the road-load fit [m/s]

    Returns
    -------
    FastsimVehicle
        ``variant="matched"``, with the fit in ``road_load``. The fuel cut applies whenever the vehicle
        decelerates without needing tractive power (``minimum_dfco_speed`` and ``minimum_dfco_deceleration``
        0), as ecocruise's fuel map burns nothing at ``T <= 0``.
    """
    base = shipped_vehicle() if base is None else base
    fit = fit_road_load(base, params, fit_range_mps)
    d = base.data
    d["mass_kilograms"] = fit.mass_kg
    ch = d["chassis"]
    ch["wheel_rr_coef"] = fit.wheel_rr_coef
    ch["drag_coef"] = fit.drag_coef
    ch["wheel_inertia_kilogram_square_meters"] = 0.0
    dfco = d["pt_type"]["Conv"]["dfco_cntrl"]
    dfco["dfco_enabled"] = True
    dfco["minimum_dfco_speed_meters_per_second"] = 0.0
    dfco["minimum_dfco_deceleration_meters_per_second_squared"] = 0.0
    d["name"] = f"{base.name} (engine) on {params.name} body"
    return base.with_data(d, name=d["name"], variant="matched", road_load=fit)
