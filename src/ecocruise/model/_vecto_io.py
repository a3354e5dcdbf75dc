"""VECTO truck files: engine (.veng, .vfld, .vmap), gearbox (.vgbx) and vehicle (.vveh) into SI dataclasses.

VECTO, the European Commission's vehicle energy consumption calculation tool, describes a heavy truck in a few
files: JSON for the engine, the gearbox and the vehicle (each a ``Header`` and a ``Body``; VECTO 2.2 writes them
with a UTF-8 byte-order mark) and CSV for the full-load curve (``.vfld``) and the fuel map (``.vmap``). This
module only reads them; nothing here drives a vehicle.

* :func:`read_vfld` -> :class:`FullLoadCurve`; :func:`read_vmap` -> :class:`ScatteredFuelMap`;
* :func:`grid_fuel_map` -> :class:`GriddedFuelMap`, the scattered map on a rectangular speed x torque grid;
* :func:`read_vecto_vehicle` -> :class:`VectoTruck`, all of it, from a folder or a ``.vveh`` path.

CSV columns are matched by header name, leniently: case, spacing and the ``[unit]`` do not matter, and the first
word before the bracket is enough (``n``, ``Mfull``, ``Mdrag``, ``PT1``; ``engine speed``, ``torque``, ``fuel
consumption``); the order does not matter either. Rows in messages count the data rows from 1 (the header and
``#`` comment lines not counted). Every problem is a :class:`~ecocruise.model.VehicleFileError` whose one-line
message names the file, the column or key, and what is wrong.

Units: VECTO writes speeds in rpm, torques in Nm, fuel in g/h, the tyre radius in mm, the maximum mass in tonnes
and the displacement in cm^3; the dataclasses hold rpm (named so), Nm, g/h or g/s, m, kg and L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._curves import (
    MotoringFit,
    VehicleFileError,
    check_axis,
    check_numbers,
    file_error,
    frozen_array,
    increasing_column,
    json_bool,
    json_number,
    json_objects,
    json_str,
    motoring_quadratic,
    peak_efficiency,
    read_csv_columns,
    read_json_body,
)

#: Attribution of the generic truck data this reader was written for.
VECTO_SOURCE = "European Commission VECTO, Generic 40t Long Haul Truck test data, EUPL v1.1"
#: Lower heating value of diesel VECTO uses as its reference [MJ/kg].
DIESEL_LHV_MJ_PER_KG = 42.7

_RPM_TO_RAD_S = math.pi / 30.0
# A speed line must reach its full-load torque to within this fraction, or the map leaves loads unmeasured.
_FULL_LOAD_REACH = 0.02

_VFLD_COLUMNS = {"n": ("n", "engine speed", "speed"), "Mfull": ("mfull", "full load torque"),
                 "Mdrag": ("mdrag", "drag torque"), "PT1": ("pt1",)}
_VMAP_COLUMNS = {"engine speed": ("engine speed", "engine", "n", "speed"), "torque": ("torque", "m", "t"),
                 "fuel consumption": ("fuel consumption", "fuel", "fc")}


def _wrap(path: Path | str, exc: ValueError) -> VehicleFileError:
    """A dataclass's validation error, placed in the file it was read from."""
    return VehicleFileError(f"{path}: {exc}")


@dataclass(frozen=True, eq=False)
class FullLoadCurve:
    """VECTO's full-load and drag curve (``.vfld``).

    Parameters
    ----------
    speed_rpm : (k,) engine speeds [rpm], strictly increasing, > 0, k >= 2
    full_load_nm : (k,) full-load torque [Nm], above the drag torque
    drag_nm : (k,) drag (motoring) torque [Nm], <= 0: negative, as VECTO writes it
    pt1_s : (k,) the PT1 time constant of the torque build-up [s], >= 0, or None (a three-column file)
    source_file : the file it was read from ("" when built in code), for messages
    """

    speed_rpm: np.ndarray
    full_load_nm: np.ndarray
    drag_nm: np.ndarray
    pt1_s: np.ndarray | None = None
    source_file: str = ""

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "full_load_nm", "drag_nm") + (("pt1_s",) if self.pt1_s is not None else ()):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name))
            if getattr(self, name).shape != np.shape(self.speed_rpm):
                raise ValueError(f"{name} needs one value per speed ({np.size(self.speed_rpm)})")
        check_axis(self.speed_rpm, "speed_rpm")
        if self.speed_rpm[0] <= 0:
            raise ValueError(f"speed_rpm must be > 0, got {self.speed_rpm[0]:g}")
        if np.any(self.drag_nm > 0):
            raise ValueError("drag_nm must be <= 0 (VECTO writes the drag torque negative)")
        if np.any(self.full_load_nm <= self.drag_nm):
            i = int(np.argmax(self.full_load_nm <= self.drag_nm))
            raise ValueError(f"full_load_nm must exceed drag_nm, not at {self.speed_rpm[i]:g} rpm")
        if self.pt1_s is not None and np.any(self.pt1_s < 0):
            raise ValueError("pt1_s must be >= 0")

    def full_load_at(self, speed_rpm: np.ndarray | float) -> np.ndarray:
        """Full-load torque [Nm] at ``speed_rpm`` [rpm], linear between the points, held beyond them."""
        return np.interp(speed_rpm, self.speed_rpm, self.full_load_nm)

    def drag_at(self, speed_rpm: np.ndarray | float) -> np.ndarray:
        """Drag torque [Nm] (negative) at ``speed_rpm`` [rpm], linear between the points, held beyond them."""
        return np.interp(speed_rpm, self.speed_rpm, self.drag_nm)

    def motoring_fit(self) -> MotoringFit:
        """The drag curve as the Powertrain's ``-(c0 + c1 w + c2 w^2)``, w in rad/s (see ``motoring_quadratic``)."""
        return motoring_quadratic(self.speed_rpm * _RPM_TO_RAD_S, self.drag_nm)


@dataclass(frozen=True, eq=False)
class ScatteredFuelMap:
    """VECTO's fuel map as written (``.vmap``): scattered points, fuel cut rows included.

    Parameters
    ----------
    speed_rpm : (k,) engine speed of each point [rpm], > 0
    torque_nm : (k,) brake torque of each point [Nm] (the drag rows are negative)
    fuel_g_per_h : (k,) fuel rate [g/h], finite, >= 0 (0 at the drag torque: the fuel cut)
    source_file : the file it was read from ("" when built in code), for messages
    """

    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    fuel_g_per_h: np.ndarray
    source_file: str = ""

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "torque_nm", "fuel_g_per_h"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name))
        if not self.speed_rpm.shape == self.torque_nm.shape == self.fuel_g_per_h.shape:
            raise ValueError("speed_rpm, torque_nm and fuel_g_per_h need one value per point")
        if self.speed_rpm.size < 4:
            raise ValueError(f"a fuel map needs at least 4 points, got {self.speed_rpm.size}")
        if np.any(self.speed_rpm <= 0):
            raise ValueError("speed_rpm must be > 0")
        if np.any(self.fuel_g_per_h < 0):
            raise ValueError("fuel_g_per_h must be >= 0")


@dataclass(frozen=True, eq=False)
class GriddedFuelMap:
    """A fuel map on a rectangular grid of speeds and positive torques (see :func:`grid_fuel_map`).

    Parameters
    ----------
    speed_rpm : (n,) engine speeds [rpm], strictly increasing, > 0, n >= 2
    torque_nm : (m,) brake torques [Nm], strictly increasing, > 0, m >= 2
    fuel_g_per_s : (n, m) fuel rate [g/s], finite, > 0
    full_load_nm : (n,) full-load torque at each grid speed [Nm]: the cells above it are extrapolation
    max_source_deviation_rel : the largest ``|grid - point| / point`` over the source's positive-torque points
        (the gridding's fidelity; 0 up to rounding with the union torque axis)
    source_file : the map file it came from ("" when built in code)
    """

    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    fuel_g_per_s: np.ndarray
    full_load_nm: np.ndarray
    max_source_deviation_rel: float = 0.0
    source_file: str = ""

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "torque_nm", "full_load_nm"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name))
        object.__setattr__(self, "fuel_g_per_s", frozen_array(self.fuel_g_per_s, "fuel_g_per_s", ndim=2))
        check_axis(self.speed_rpm, "speed_rpm")
        check_axis(self.torque_nm, "torque_nm")
        if self.speed_rpm[0] <= 0 or self.torque_nm[0] <= 0:
            raise ValueError("speed_rpm and torque_nm must be > 0")
        if self.fuel_g_per_s.shape != (self.speed_rpm.size, self.torque_nm.size):
            raise ValueError(f"fuel_g_per_s must be {self.speed_rpm.size} x {self.torque_nm.size} (speed x torque), "
                             f"got {self.fuel_g_per_s.shape}")
        if np.any(self.fuel_g_per_s <= 0):
            raise ValueError("fuel_g_per_s must be > 0")
        if self.full_load_nm.shape != self.speed_rpm.shape or np.any(self.full_load_nm <= 0):
            raise ValueError("full_load_nm needs one positive torque per speed")
        if not (math.isfinite(self.max_source_deviation_rel) and self.max_source_deviation_rel >= 0):
            raise ValueError("max_source_deviation_rel must be a finite number >= 0")

    def in_envelope(self) -> np.ndarray:
        """(n, m) mask of the cells at or below the full-load torque of their speed (the ones an engine runs)."""
        return self.torque_nm[None, :] <= self.full_load_nm[:, None] * (1.0 + 1e-9)

    def peak_brake_efficiency(self, lower_heating_value_mj_per_kg: float = DIESEL_LHV_MJ_PER_KG,
                              ) -> tuple[float, float, float]:
        """Best ``T w / (mdot LHV)`` over the in-envelope cells: (efficiency [-], speed [rpm], torque [Nm]).

        ``lower_heating_value_mj_per_kg`` [MJ/kg] defaults to 42.7, VECTO's reference diesel.
        """
        eff, w, t = peak_efficiency(self.speed_rpm * _RPM_TO_RAD_S, self.torque_nm, self.fuel_g_per_s,
                                    self.in_envelope(), lower_heating_value_mj_per_kg)
        return eff, w / _RPM_TO_RAD_S, t


@dataclass(frozen=True)
class VectoAxle:
    """One axle of a VECTO vehicle (``AxleConfig.Axles``).

    Parameters
    ----------
    rolling_resistance_coefficient : the tyres' ``RRCISO`` [-], > 0
    fz_iso_n : the tyre test load ``FzISO`` of that coefficient [N], > 0
    inertia_kgm2 : the axle's wheels' rotational inertia [kg m^2], >= 0
    twin_tyres : twin (dual) tyres on this axle
    wheels : the tyre designation, e.g. ``"315/70 R22.5"``
    """

    rolling_resistance_coefficient: float
    fz_iso_n: float
    inertia_kgm2: float
    twin_tyres: bool
    wheels: str = ""

    def __post_init__(self) -> None:
        check_numbers(self, ("rolling_resistance_coefficient", "fz_iso_n"))
        check_numbers(self, ("inertia_kgm2",), allow_zero=True)


@dataclass(frozen=True, eq=False)
class VectoTruck:
    """A VECTO truck: engine, gearbox and vehicle, SI units (see :func:`read_vecto_vehicle`).

    Parameters
    ----------
    model_name : the engine file's ``ModelName``
    engine_displacement_l : displacement [L] (``Displacement`` is in cm^3)
    idle_speed_rpm : idle speed [rpm]
    engine_inertia_kgm2 : engine rotational inertia [kg m^2]
    full_load : the full-load and drag curve
    fuel_map_points : the fuel map as written
    fuel_map : the fuel map on a grid (:func:`grid_fuel_map`)
    axle_ratio : final drive ratio [-] (the first entry of the gearbox's ``Gears``)
    gear_ratios : the gear ratios [-], 1st first
    traction_interruption_s : ``TracInt``, the traction interruption of a shift [s]
    shift_time_s : ``ShiftTime``, VECTO's minimum time between shifts [s]
    gearbox_type : ``GearboxType``, e.g. ``"AMT"``
    curb_mass_kg : ``CurbWeight`` plus ``CurbWeightExtra`` [kg]
    loading_kg : ``Loading``, the payload VECTO's file carries [kg] (0 in declaration mode)
    max_mass_kg : ``MassMax`` [kg]; the file writes tonnes (40.0 -> 40 000 kg)
    cda_m2 : drag area ``CdA`` [m^2]
    dynamic_tyre_radius_m : ``rdyn`` [m]; the file writes mm
    axles : the tractor's axles, front first (a trailer's are not in the file)
    source : attribution
    """

    model_name: str
    engine_displacement_l: float
    idle_speed_rpm: float
    engine_inertia_kgm2: float
    full_load: FullLoadCurve
    fuel_map_points: ScatteredFuelMap
    fuel_map: GriddedFuelMap
    axle_ratio: float
    gear_ratios: tuple[float, ...]
    traction_interruption_s: float
    shift_time_s: float
    gearbox_type: str
    curb_mass_kg: float
    loading_kg: float
    max_mass_kg: float
    cda_m2: float
    dynamic_tyre_radius_m: float
    axles: tuple[VectoAxle, ...]
    source: str = VECTO_SOURCE
    files: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_numbers(self, ("engine_displacement_l", "idle_speed_rpm", "engine_inertia_kgm2", "axle_ratio",
                             "curb_mass_kg", "max_mass_kg", "cda_m2", "dynamic_tyre_radius_m"))
        check_numbers(self, ("traction_interruption_s", "shift_time_s", "loading_kg"), allow_zero=True)
        object.__setattr__(self, "gear_ratios", tuple(float(g) for g in self.gear_ratios))
        g = self.gear_ratios
        bad = any(not (math.isfinite(x) and x > 0) for x in g) or any(b >= a for a, b in zip(g, g[1:], strict=False))
        if not g or bad:
            raise ValueError(f"gear_ratios must be positive and decrease from 1st to top gear, got {list(g)}")
        object.__setattr__(self, "axles", tuple(self.axles))
        if not self.axles:
            raise ValueError("axles needs at least one axle")
        if self.curb_mass_kg + self.loading_kg > self.max_mass_kg:
            raise ValueError(f"curb_mass_kg + loading_kg ({self.curb_mass_kg + self.loading_kg:g}) exceeds "
                             f"max_mass_kg ({self.max_mass_kg:g})")

    def weighted_rrc(self) -> float:
        """The tractor's rolling resistance coefficient [-]: the axles' ``RRCISO`` weighted by their ``FzISO`` share.

        A stand-in for VECTO's own weighting by each axle's share of the vehicle load (``AxleWeightShare``, 0 in
        declaration-mode files, where VECTO takes it from its segment tables). With equal ``FzISO`` it is the
        plain mean (0.0060 for the generic 40 t tractor). A trailer's axles are not in the file: a caller that
        adds a trailer weights its coefficient in by the loads itself.
        """
        fz = np.array([a.fz_iso_n for a in self.axles])
        rrc = np.array([a.rolling_resistance_coefficient for a in self.axles])
        return float(np.sum(rrc * fz) / np.sum(fz))


# ---------------------------------------------------------------------------------------------------
# Readers
# ---------------------------------------------------------------------------------------------------

def read_vfld(path: str | Path) -> FullLoadCurve:
    """Read a VECTO full-load curve (``n [U/min], Mfull [Nm], Mdrag [Nm], <PT1> [s]``; PT1 optional).

    Parameters
    ----------
    path : the ``.vfld`` file

    Returns
    -------
    FullLoadCurve : speeds strictly increasing, >= 2 points, full load above drag
    """
    path = Path(path)
    cols, heads = read_csv_columns(path, _VFLD_COLUMNS, optional=("PT1",))
    increasing_column(path, heads["n"], cols["n"])
    bad = np.flatnonzero(cols["Mfull"] <= cols["Mdrag"])
    if bad.size:
        raise file_error(path, f"column '{heads['Mfull']}' row {int(bad[0]) + 1}",
                         f"full load ({cols['Mfull'][bad[0]]:g}) not above drag ({cols['Mdrag'][bad[0]]:g})")
    bad = np.flatnonzero(cols["Mdrag"] > 0)
    if bad.size:
        raise file_error(path, f"column '{heads['Mdrag']}' row {int(bad[0]) + 1}",
                         f"positive drag torque ({cols['Mdrag'][bad[0]]:g}); VECTO writes the drag negative")
    try:
        return FullLoadCurve(cols["n"], cols["Mfull"], cols["Mdrag"], cols.get("PT1"), str(path))
    except ValueError as exc:
        raise _wrap(path, exc) from None


def read_vmap(path: str | Path) -> ScatteredFuelMap:
    """Read a VECTO fuel map (``engine speed [1/min], torque [Nm], fuel consumption [g/h]``), scattered points.

    Parameters
    ----------
    path : the ``.vmap`` file

    Returns
    -------
    ScatteredFuelMap : the points as written, fuel >= 0 and finite
    """
    path = Path(path)
    cols, heads = read_csv_columns(path, _VMAP_COLUMNS)
    for col, bad, what in (("engine speed", cols["engine speed"] <= 0, "> 0"),
                           ("fuel consumption", cols["fuel consumption"] < 0, ">= 0")):
        if np.any(bad):
            r = int(np.argmax(bad))
            raise file_error(path, f"column '{heads[col]}' row {r + 1}", f"must be {what}, got {cols[col][r]:g}")
    try:
        return ScatteredFuelMap(cols["engine speed"], cols["torque"], cols["fuel consumption"], str(path))
    except ValueError as exc:
        raise _wrap(path, exc) from None


#: The first torque column of a map with measured 0 Nm points, as a fraction of its lowest positive torque.
_ZERO_LOAD_COLUMN = 0.01


def grid_fuel_map(scattered: ScatteredFuelMap, full_load: FullLoadCurve) -> GriddedFuelMap:
    """Put a scattered VECTO fuel map on a rectangular grid of speeds and positive torques.

    Parameters
    ----------
    scattered : the map's points (:func:`read_vmap`)
    full_load : the engine's full-load curve (:func:`read_vfld`), which every speed line must reach

    Returns
    -------
    GriddedFuelMap : fuel rate [g/s] over ``speed_rpm`` x ``torque_nm``, with the gridding's largest deviation from
        the source points in ``max_source_deviation_rel``

    Notes
    -----
    VECTO measures its maps along speed lines (a few torque levels per speed, the last at full load), so:

    * **speed axis**: the map's distinct speeds (points within 1e-6 relative are one line);
    * **torque axis**: the union of the points' positive torques (so every source point is a grid node and is
      reproduced exactly). The drag-torque rows (0 g/h, the fuel cut) and the 0 Nm points are not grid columns;
      the 0 Nm points still anchor the interpolation below a line's first positive torque, and where the map has
      them a first column at 1 % of the lowest positive torque (on the straight line from the 0 Nm point) makes
      the gridded map's zero-torque rate, the Willans extension of its two lowest columns, the measured one;
    * **per speed line**: the fuel rate is linear in torque between that line's points (0 Nm and up); below the
      line's first point it goes on along its first two points' slope, and above its last point (beyond full
      load at that speed, never driven, but a rectangle needs the cells) along the last two points' slope, but
      never below the last point's fuel per torque (the consumption per unit of work never falls there).

    Each line's last point must reach the full-load torque at its speed within 2 %, every map speed must lie in
    the full-load curve's speed range, and every grid cell must come out > 0; otherwise VehicleFileError.
    """
    where = scattered.source_file or "<fuel map>"
    order = np.lexsort((scattered.torque_nm, scattered.speed_rpm))
    n_all, t_all, f_all = (a[order] for a in (scattered.speed_rpm, scattered.torque_nm, scattered.fuel_g_per_h))
    # Points closer than 1e-6 relative are one speed line (VECTO writes 799.9999999 for 800 in its curves).
    starts = np.concatenate([[0], np.flatnonzero(np.diff(n_all) > 1e-6 * n_all[1:]) + 1, [n_all.size]])
    lines = [(float(np.mean(n_all[a:b])), t_all[a:b], f_all[a:b]) for a, b in zip(starts[:-1], starts[1:], strict=True)]
    if len(lines) < 2:
        raise file_error(where, "engine speed", f"needs at least 2 distinct speeds, got {len(lines)}")
    lo, hi = full_load.speed_rpm[0], full_load.speed_rpm[-1]
    torque_axis = np.unique(t_all[(t_all > 0) & (f_all > 0)])
    if torque_axis.size:
        keep = np.concatenate([[True], np.diff(torque_axis) > 1e-9 * torque_axis[1:]])
        torque_axis = torque_axis[keep]
    if torque_axis.size < 2:
        raise file_error(where, "torque", f"needs at least 2 distinct positive torques, got {torque_axis.size}")
    if np.any((np.abs(t_all) <= 1e-9) & (f_all > 0)):
        # The map measures its zero-load points (the fuel of the engine turning itself). A first column just above
        # 0 Nm, on the straight line from each line's 0 Nm point to its first load, makes the map's own zero-torque
        # rate (ecocruise.model.TabulatedFuelMap extends its two lowest columns to 0 Nm) that measured point.
        torque_axis = np.concatenate([[_ZERO_LOAD_COLUMN * torque_axis[0]], torque_axis])
    speeds, fuel_rows, fl_at = [], [], []
    worst = 0.0
    for n, t, f in lines:
        label = f"speed line {n:g} rpm"
        if not (lo * (1 - 1e-6) <= n <= hi * (1 + 1e-6)):
            raise file_error(where, label, f"outside the full-load curve's speeds {lo:g}..{hi:g} rpm "
                                           f"({full_load.source_file or 'full-load curve'})")
        load = (t >= 0) & (f > 0)
        t, f = t[load], f[load]
        if t.size < 2:
            raise file_error(where, label, f"needs at least 2 fuelled points at torque >= 0, got {t.size}")
        if np.any(np.diff(t) <= 0):
            raise file_error(where, label, f"two points at the same torque ({t[np.argmax(np.diff(t) <= 0)]:g} Nm)")
        t_fl = float(full_load.full_load_at(n))
        if t[-1] < (1 - _FULL_LOAD_REACH) * t_fl:
            raise file_error(where, label, f"the points stop at {t[-1]:g} Nm, more than 2 % below the full-load "
                                           f"torque {t_fl:g} Nm: a map that does not reach full load")
        row = np.interp(torque_axis, t, f)
        below, above = torque_axis < t[0], torque_axis > t[-1]
        row[below] = f[0] + (torque_axis[below] - t[0]) * (f[1] - f[0]) / (t[1] - t[0])
        # Never cheaper per unit of work than the last measured point (slope >= fuel / torque there), so that a
        # convex envelope in torque never sees a brake efficiency beyond full load that the engine lacks.
        slope_top = max((f[-1] - f[-2]) / (t[-1] - t[-2]), f[-1] / t[-1])
        row[above] = f[-1] + (torque_axis[above] - t[-1]) * slope_top
        if np.any(row <= 0):
            raise file_error(where, label, f"the gridded fuel rate is <= 0 at {torque_axis[np.argmax(row <= 0)]:g} Nm "
                                           "(the line's lowest points extrapolate below zero)")
        pos = t > 0
        if np.any(pos):
            worst = max(worst, float(np.max(np.abs(np.interp(t[pos], torque_axis, row) - f[pos]) / f[pos])))
        speeds.append(n)
        fuel_rows.append(row / 3600.0)
        fl_at.append(t_fl)
    try:
        return GriddedFuelMap(np.array(speeds), torque_axis, np.array(fuel_rows), np.array(fl_at), worst,
                              scattered.source_file)
    except ValueError as exc:
        raise _wrap(where, exc) from None


def _one_file(folder: Path, ext: str, stem: str | None) -> Path:
    """The folder's ``<stem><ext>`` if there is one, else its only ``*<ext>`` file."""
    if stem is not None and (folder / f"{stem}{ext}").is_file():
        return folder / f"{stem}{ext}"
    found = sorted(p for p in folder.glob(f"*{ext}") if p.is_file())
    if len(found) != 1:
        raise VehicleFileError(f"{folder}: {ext} file: expected exactly one, found {len(found)}"
                               + (f" ({', '.join(p.name for p in found)})" if found else ""))
    return found[0]


def _referenced(path: Path, body: dict, key: str) -> Path:
    """A file named in ``Body.key``, relative to the naming file's folder; it must exist."""
    name = json_str(path, body, key)
    target = (path.parent / name) if not Path(name).is_absolute() else Path(name)
    if not target.is_file():
        raise file_error(path, f"key 'Body.{key}'", f"file not found ({target})")
    return target


def read_vecto_vehicle(folder_or_vveh_path: str | Path) -> VectoTruck:
    """Read a VECTO truck: ``.vveh``, ``.veng`` (with its ``.vfld`` and ``.vmap``) and ``.vgbx``.

    Parameters
    ----------
    folder_or_vveh_path : a folder holding one ``.vveh``, one ``.veng`` and one ``.vgbx``, or a ``.vveh`` path
        (then the ``.veng`` and ``.vgbx`` of the same name beside it, or else the only ones in its folder)

    Returns
    -------
    VectoTruck : SI units; ``MassMax`` (tonnes) becomes kg, ``rdyn`` (mm) m, ``Displacement`` (cm^3) L

    Notes
    -----
    The full-load curve and fuel map are the files the ``.veng`` names (``FullLoadCurve``, ``FuelMap``),
    resolved relative to the ``.veng``'s folder. The first entry of the gearbox's ``Gears`` is the axle; the
    rest are the gears, 1st first. The gearbox and axle loss maps are not read.
    """
    given = Path(folder_or_vveh_path)
    if given.is_dir():
        vveh = _one_file(given, ".vveh", None)
    elif given.is_file():
        vveh = given
    else:
        raise VehicleFileError(f"{given}: file not found")
    veng = _one_file(vveh.parent, ".veng", vveh.stem)
    vgbx = _one_file(vveh.parent, ".vgbx", vveh.stem)

    eng = read_json_body(veng)
    vfld, vmap = _referenced(veng, eng, "FullLoadCurve"), _referenced(veng, eng, "FuelMap")
    full_load = read_vfld(vfld)
    points = read_vmap(vmap)
    gridded = grid_fuel_map(points, full_load)

    gbx = read_json_body(vgbx)
    gears = json_objects(vgbx, gbx, "Gears")
    ratios = [json_number(vgbx, g, "Ratio", f"Body.Gears[{i}]", minimum=0.0) for i, g in enumerate(gears)]
    if len(ratios) < 2:
        raise file_error(vgbx, "key 'Body.Gears'", "needs the axle and at least one gear")
    if any(b >= a for a, b in zip(ratios[1:], ratios[2:], strict=False)):
        raise file_error(vgbx, "key 'Body.Gears'", f"the gear ratios must decrease from 1st gear, got {ratios[1:]}")

    veh = read_json_body(vveh)
    axle_cfg = veh.get("AxleConfig")
    if not isinstance(axle_cfg, dict):
        raise file_error(vveh, "key 'Body.AxleConfig'", "missing or not an object")
    axles = []
    for i, a in enumerate(json_objects(vveh, axle_cfg, "Axles", "Body.AxleConfig")):
        where = f"Body.AxleConfig.Axles[{i}]"
        axles.append(VectoAxle(json_number(vveh, a, "RRCISO", where, minimum=0.0),
                               json_number(vveh, a, "FzISO", where, minimum=0.0),
                               json_number(vveh, a, "Inertia", where, minimum=0.0, strict=False),
                               json_bool(vveh, a, "TwinTyres", where), str(a.get("Wheels", ""))))
    extra = json_number(vveh, veh, "CurbWeightExtra") if "CurbWeightExtra" in veh else 0.0
    try:
        return VectoTruck(
            model_name=json_str(veng, eng, "ModelName") if "ModelName" in eng else "",
            engine_displacement_l=json_number(veng, eng, "Displacement", minimum=0.0) / 1000.0,
            idle_speed_rpm=json_number(veng, eng, "IdlingSpeed", minimum=0.0),
            engine_inertia_kgm2=json_number(veng, eng, "Inertia", minimum=0.0),
            full_load=full_load, fuel_map_points=points, fuel_map=gridded,
            axle_ratio=ratios[0], gear_ratios=tuple(ratios[1:]),
            traction_interruption_s=json_number(vgbx, gbx, "TracInt", minimum=0.0, strict=False),
            shift_time_s=json_number(vgbx, gbx, "ShiftTime", minimum=0.0, strict=False),
            gearbox_type=json_str(vgbx, gbx, "GearboxType"),
            curb_mass_kg=json_number(vveh, veh, "CurbWeight", minimum=0.0) + extra,
            loading_kg=json_number(vveh, veh, "Loading", minimum=0.0, strict=False),
            max_mass_kg=json_number(vveh, veh, "MassMax", minimum=0.0) * 1000.0,
            cda_m2=json_number(vveh, veh, "CdA", minimum=0.0),
            dynamic_tyre_radius_m=json_number(vveh, veh, "rdyn", minimum=0.0) / 1000.0,
            axles=tuple(axles),
            files={"vveh": str(vveh), "veng": str(veng), "vgbx": str(vgbx), "vfld": str(vfld), "vmap": str(vmap)},
        )
    except VehicleFileError:
        raise
    except ValueError as exc:
        # Each value was checked in its own file above; what is left is the masses' sum, a .vveh matter.
        raise _wrap(vveh, exc) from None
