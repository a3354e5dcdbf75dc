"""Vehicle files: a versioned TOML format that loads into :class:`~ecocruise.model.VehicleParams`, and the built-ins.

A vehicle file (format version 2) holds every parameter of :class:`~ecocruise.model.VehicleParams` but the
coast model, SI units throughout::

    format = "ecocruise-vehicle"
    version = 2
    name = "2015 Ford Escape 1.6 L EcoBoost"
    description = "..."        # optional free text, not part of the vehicle

    [road_load]                # the paper's eq. 1 coefficients alpha0 .. alpha4 ...
    alpha0 = 0.00315           # 1/(kg m)
    alpha1 = 9.81              # m/s^2
    alpha2 = 0.05536           # m/s^2
    alpha3 = 0.00229           # 1/s
    alpha4 = 0.00028272        # 1/m
    # ... or the physical quantities they come from (not both):
    # gravity_mps2, rolling_resistance, linear_loss_n_per_mps, rho_cd_a_kg_per_m

    [powertrain]               # the scalar fields of Powertrain by name, gear_ratios an array
    [powertrain.full_load]     # speed_rpm, torque_nm
    [powertrain.motoring]      # T_mot(w) = -(nm_at_idle + nm_per_rad_s*w + nm_per_rad_s2*w^2)
    [powertrain.coasting]      # how the vehicle coasts (ecocruise.model), version 2 on:
    idle_fuel_kg_h = 0.5       # > 0: the warm engine idling, what a neutral coast burns
    neutral_coasting = true    # may the driveline open to coast in neutral
    neutral_reengage_s = 0.5   # > 0: time to re-engage a gear after a neutral coast (only with neutral_coasting)
    [shift_schedule]           # every ShiftSchedule field by name
    [torque_converter]         # every TorqueConverter field by name (``inf``: never locks)
    [fuel_map]                 # kind = "polynomial" (lambda0..lambda5) or "tabulated" (TabulatedFuelMap's fields)

With the physical road-load form ``alpha1 = g``, ``alpha2 = g * C_rr``, ``alpha3 = linear / m``,
``alpha4 = rho_cd_a / (2 m)`` and ``alpha0`` is the driveline's ``i_top * i_fd * eta / (r * m)``, with ``m`` the
powertrain's ``mass_kg``.

Every section and every field in it is required (``description`` excepted) and an unknown key is an error, so that
a typo never falls back to a default silently. Integers are accepted for floats; booleans and strings are not.
Every problem is a :class:`VehicleFileError` whose message is one line, ``"<file>: <field path>: <problem>"``.
:func:`vehicle_to_toml` writes floats with ``repr``, so a vehicle round-trips bit for bit.

The one exception to "every field is required" is ``neutral_reengage_s``: it is required where
``neutral_coasting = true`` and an error where ``neutral_coasting = false`` (a re-engagement time asks for the
neutral coast the file forbids). A file that forbids neutral loads with the ``Powertrain`` default 0.5 s, which
nothing reads (there is no neutral coast to re-engage from), and :func:`vehicle_to_toml` omits it there; so a
vehicle that forbids neutral round-trips exactly when its re-engagement time is that default.

The coast model (``VehicleParams.coast_model``, honest or ideal) is not in the file: it is a modelling convention
chosen by the caller (the CLI's ``--coast-model``), not a property of the vehicle. :func:`vehicle_key` tells the
models apart.

**Version 1** files (no ``[powertrain.coasting]``; the table is an error there) still load, and mean what they
said: they stated neither an idle fuel rate nor that the driveline may open, so they load with

* ``neutral_coasting = False``: the file never said the driveline may open, so neutral is not assumed;
* ``idle_fuel_kg_h`` = the file's own fuel map at the idle speed and zero load, the map's ``T = 0+`` rate at
  ``idle_speed_rad_s`` (:func:`~ecocruise.model.zero_load_fuel_rate_kg_h`): the only idle figure the file
  implies (a file whose map gives no positive rate there is refused). For the paper's eq. 2 polynomial that
  is 0.36 kg/h, an extrapolation the polynomial was not fit for, which is why the built-in files are version 2
  and state their own;
* ``neutral_reengage_s = 0.5`` (the ``Powertrain`` default; unused without neutral).

Any other version is refused with a message naming the versions this module reads.

``shift_schedule.traction_interruption_s`` (an automated manual transmission's shift, see
:class:`~ecocruise.model.ShiftSchedule`) is optional: absent means 0 (a powershift), and
:func:`vehicle_to_toml` leaves it out at 0, so the files of every automatic, and the keys of
:func:`vehicle_key`, are what they were before the field existed. A driveline without a torque converter
(``Powertrain.converter = None``, a dry clutch) has no file form yet: :func:`vehicle_to_toml` refuses it.

The package ships its vehicles as files (:data:`BUILTIN_VEHICLES`, in ``ecocruise/data/vehicles/``): the paper's
(exactly :data:`~ecocruise.model.FORD_ESCAPE_2015`) and a compact crossover with a measured modern engine map.

**ALPHA fuel maps.** ``[fuel_map] kind = "alpha"`` reads a US EPA ALPHA engine definition (the ``.m`` file, or a
folder of its CSV tables; :mod:`ecocruise.model`) named by ``file``, relative to the vehicle file::

    [fuel_map]
    kind = "alpha"
    file = "../engines/alpha_2016_2p5l_turbo_tier2.m"
    target_peak_torque_nm = 249.5          # ALPHA's displacement scaling at equal BMEP to this peak
    lower_heating_value_mj_per_kg = 42.9
    fuel_density_kg_per_l = 0.745

The map is clipped to the measured envelope (:func:`~ecocruise.model.envelope_map`, from the powertrain's idle
speed up) and scaled by ``target / peak full-throttle torque`` (``TabulatedFuelMap.torque_scale``). With it,
``[powertrain.full_load]`` and ``[powertrain.motoring]`` may both be left out: they then come from the ALPHA file,
scaled the same way (the full-throttle points with positive torque; the nonnegative quadratic fit of the
closed-throttle curve, :func:`~ecocruise.model.motoring_quadratic`). :func:`vehicle_to_toml` writes such a
vehicle with its map as a table (``kind = "tabulated"``), which reads back to the same vehicle.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import math
import os
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import write_text_atomic
from ._coasting import COAST_MODELS, HONEST_COAST
from ._curves import VehicleFileError
from ._driveline import ShiftSchedule, TorqueConverter
from ._fuel_map import PolynomialFuelMap, TabulatedFuelMap
from ._vehicle import Powertrain, VehicleParams, zero_load_fuel_rate_kg_h

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "READABLE_VERSIONS",
    "VehicleFileError",
    "BUILTIN_VEHICLES",
    "read_vehicle",
    "parse_vehicle",
    "vehicle_to_toml",
    "write_vehicle",
    "builtin_vehicle",
    "load_vehicle",
    "vehicle_key",
]

#: The ``format`` string of a vehicle file.
FORMAT = "ecocruise-vehicle"
#: The format version this module writes (it reads :data:`READABLE_VERSIONS`).
FORMAT_VERSION = 2
#: The format versions this module reads (version 1: before ``[powertrain.coasting]``, see the module notes).
READABLE_VERSIONS = (1, 2)

#: Built-in vehicle name -> one-line description.
BUILTIN_VEHICLES: dict[str, str] = {
    "paper-escape": ("the paper's vehicle (Abtahi, Rabbani & Nazari, Table 1): 2015 Ford Escape 1.6 L EcoBoost, "
                     "6F35 six-speed automatic, eq. 2 polynomial fuel map"),
    "crossover-1p4t": ("compact crossover with a measured modern engine: EPA ALPHA 2.5 L turbo map scaled to 1.4 L "
                       "(249.5 Nm), FASTSim's 2016 Escape body (mass, Cd A, rolling resistance), the paper's "
                       "six-speed automatic"),
    "truck-40t": ("40 t long-haul tractor-semitrailer (VECTO's generic truck): 12.7 L diesel with its measured map, "
                  "12-speed automated manual with a dry clutch, neutral coasting"),
}

_VEHICLE_DATA = ("data", "vehicles")

_TOP_KEYS = ("format", "version", "name", "description", "road_load", "powertrain", "shift_schedule",
             "torque_converter", "clutch", "fuel_map")
_ALPHA_KEYS = ("alpha0", "alpha1", "alpha2", "alpha3", "alpha4")
_PHYSICAL_KEYS = ("gravity_mps2", "rolling_resistance", "linear_loss_n_per_mps", "rho_cd_a_kg_per_m")
_POWERTRAIN_SCALARS = ("mass_kg", "wheel_radius_m", "final_drive", "driveline_efficiency", "idle_speed_rad_s",
                       "max_speed_rad_s", "engine_inertia_kgm2", "torque_time_constant_s")
_POWERTRAIN_KEYS_V1 = (*_POWERTRAIN_SCALARS[:3], "gear_ratios", *_POWERTRAIN_SCALARS[3:], "full_load", "motoring")
_POWERTRAIN_KEYS = (*_POWERTRAIN_KEYS_V1, "coasting")
_COASTING_KEYS = ("idle_fuel_kg_h", "neutral_coasting", "neutral_reengage_s")
_FULL_LOAD_KEYS = ("speed_rpm", "torque_nm")
_MOTORING_KEYS = ("nm_at_idle", "nm_per_rad_s", "nm_per_rad_s2")
_POLYNOMIAL_KEYS = ("kind", "lambda0", "lambda1", "lambda2", "lambda3", "lambda4", "lambda5")
_TABULATED_KEYS = ("kind", "quantity", "torque_scale", "lower_heating_value_mj_per_kg", "fuel_density_kg_per_l",
                   "source", "speed_rpm", "torque_nm", "values")
_ALPHA_MAP_KEYS = ("kind", "file", "target_peak_torque_nm", "lower_heating_value_mj_per_kg", "fuel_density_kg_per_l")
_VECTO_MAP_KEYS = ("kind", "file", "lower_heating_value_mj_per_kg", "fuel_density_kg_per_l")
_FUEL_MAP_KINDS = {"polynomial": _POLYNOMIAL_KEYS, "tabulated": _TABULATED_KEYS, "alpha": _ALPHA_MAP_KEYS,
                   "vecto": _VECTO_MAP_KEYS}
#: Powertrain fields a file may leave out, with their defaults (written only where they differ, so that older files
#: and their vehicle keys stay as they were).
_OPTIONAL_POWERTRAIN = {"fuel_cut_min_speed_rad_s": Powertrain().fuel_cut_min_speed_rad_s,
                        "brake_max_n": Powertrain().brake_max_n}

#: Powertrain field -> its key in the file (below ``powertrain``), where they differ.
_POWERTRAIN_RENAMES = {
    "full_load_rpm": "full_load.speed_rpm",
    "full_load_nm": "full_load.torque_nm",
    "motoring_nm_at_idle": "motoring.nm_at_idle",
    "motoring_nm_per_rad_s2": "motoring.nm_per_rad_s2",
    "motoring_nm_per_rad_s": "motoring.nm_per_rad_s",
    **{k: f"coasting.{k}" for k in _COASTING_KEYS},
}

#: Units written as comments beside the keys (the key names of the other fields carry their units).
_UNIT_COMMENTS = {
    "alpha0": "1/(kg m)", "alpha1": "m/s^2", "alpha2": "m/s^2", "alpha3": "1/s", "alpha4": "1/m",
    "gear_ratios": "1st .. top gear [-]", "final_drive": "[-]", "driveline_efficiency": "[-]",
    "nm_at_idle": "Nm", "nm_per_rad_s": "Nm s/rad", "nm_per_rad_s2": "Nm s^2/rad^2",
    "lambda0": "kg/h", "lambda1": "kg/h per m/s", "lambda2": "kg/h per Nm", "lambda3": "kg/h per Nm^2",
    "lambda4": "kg/h per Nm m/s", "lambda5": "kg/h per (m/s)^2", "torque_scale": "[-] on the torque axis",
}


def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def _is_tuple_field(cls: type, name: str) -> bool:
    # The dataclasses annotate with strings (postponed evaluation); their tuples are all tuples of floats.
    ftype = {f.name: f.type for f in dataclasses.fields(cls)}[name]
    return str(ftype).startswith("tuple")


# ---------------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------------

def _describe(value: object) -> str:
    """How a TOML value reads in an error message."""
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, int | float):
        return repr(value)
    return f"a {type(value).__name__}"


class _Table:
    """One TOML table being read: its values, its dotted path and the file it came from."""

    def __init__(self, data: dict[str, Any], path: str, source: str) -> None:
        self.data = data
        self.path = path
        self.source = source

    def at(self, key: str) -> str:
        """Dotted path of ``key`` in this table."""
        return f"{self.path}.{key}" if self.path else key

    def error(self, path: str, problem: str) -> VehicleFileError:
        return VehicleFileError(f"{self.source}: {path}: {problem}")

    def expect_keys(self, allowed: tuple[str, ...]) -> None:
        """Refuse keys outside ``allowed`` (typos must not pass for a default)."""
        for key in self.data:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"did you mean {close[0]!r}?" if close else f"expected one of {', '.join(allowed)}"
                raise self.error(self.at(key), f"unknown key ({hint})")

    def raw(self, key: str) -> Any:
        if key not in self.data:
            raise self.error(self.at(key), "missing (every field is required)")
        return self.data[key]

    def table(self, key: str) -> _Table:
        value = self.raw(key)
        if not isinstance(value, dict):
            raise self.error(self.at(key), f"must be a table ([{self.at(key)}]), got {_describe(value)}")
        return _Table(value, self.at(key), self.source)

    def _as_float(self, path: str, value: object, allow_inf: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(path, f"must be a number, got {_describe(value)}")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            raise self.error(path, f"must be {'a number or inf' if allow_inf else 'a finite number'}, got {x!r}")
        return x

    def number(self, key: str) -> float:
        return self._as_float(self.at(key), self.raw(key), allow_inf=False)

    def numbers(self, key: str, allow_inf: bool = False) -> tuple[float, ...]:
        value = self.raw(key)
        if not isinstance(value, list):
            raise self.error(self.at(key), f"must be an array of numbers, got {_describe(value)}")
        return tuple(self._as_float(f"{self.at(key)}[{i}]", x, allow_inf) for i, x in enumerate(value))

    def rows(self, key: str) -> tuple[tuple[float, ...], ...]:
        value = self.raw(key)
        if not isinstance(value, list):
            raise self.error(self.at(key), f"must be an array of arrays of numbers, got {_describe(value)}")
        out = []
        for i, row in enumerate(value):
            if not isinstance(row, list):
                raise self.error(f"{self.at(key)}[{i}]", f"must be an array of numbers, got {_describe(row)}")
            out.append(tuple(self._as_float(f"{self.at(key)}[{i}][{j}]", x, False) for j, x in enumerate(row)))
        return tuple(out)

    def boolean(self, key: str) -> bool:
        value = self.raw(key)
        if not isinstance(value, bool):
            raise self.error(self.at(key), f"must be a boolean (true or false), got {_describe(value)}")
        return value

    def string(self, key: str) -> str:
        value = self.raw(key)
        if not isinstance(value, str):
            raise self.error(self.at(key), f"must be a string, got {_describe(value)}")
        return value

    def construct(self, cls: type, renames: dict[str, str] | None = None, **kwargs: Any) -> Any:
        """``cls(**kwargs)``, its ``ValueError`` re-raised as a :class:`VehicleFileError` at this table."""
        try:
            return cls(**kwargs)
        except ValueError as exc:
            raise self._dataclass_error(str(exc), cls, renames or {}) from None

    def _dataclass_error(self, message: str, cls: type, renames: dict[str, str]) -> VehicleFileError:
        # The dataclasses name their fields; say it with the file's keys, and where the message starts with a
        # field ("mass_kg must be ..."), put that field into the path.
        for old, new in renames.items():
            message = re.sub(rf"\b{old}\b", new, message)
        known = {renames.get(name, name) for name in _field_names(cls)}
        m = re.match(r"([A-Za-z_][\w.]*)((?:\[\d+\])*)( \([^)]*\))? ((?:must|is|needs|has) .*)$", message, re.S)
        if m and m.group(1) in known:
            problem = m.group(4) + (m.group(3) or "")
            return self.error(f"{self.path}.{m.group(1)}{m.group(2)}", problem)
        return self.error(self.path, message)


@dataclasses.dataclass(frozen=True)
class _EngineFile:
    """An engine read from a file a fuel map names (``kind = "alpha"`` or ``"vecto"``): the Powertrain fields it
    gives (full load, motoring) and how to build its map for the powertrain's idle speed [rad/s]."""

    curves: dict[str, Any]
    build_map: Any  # Callable[[float], TabulatedFuelMap]


def _named_file(t: _Table, base_dir: Path | None) -> Path:
    path = Path(t.string("file"))
    return path if path.is_absolute() or base_dir is None else base_dir / path


def _motoring_fields(fit: Any) -> dict[str, float]:
    return {"motoring_nm_at_idle": float(fit.c0_nm), "motoring_nm_per_rad_s": float(fit.c1_nm_per_rad_s),
            "motoring_nm_per_rad_s2": float(fit.c2_nm_per_rad_s2)}


def _alpha_source(t: _Table, base_dir: Path | None) -> _EngineFile:
    """The ALPHA engine a ``kind = "alpha"`` fuel map names (module notes), scaled to ``target_peak_torque_nm``."""
    from ._alpha_io import envelope_map, motoring_quadratic, read_alpha_engine

    t.expect_keys(_ALPHA_MAP_KEYS)
    try:
        engine = read_alpha_engine(_named_file(t, base_dir))
    except VehicleFileError as exc:
        raise t.error(t.at("file"), str(exc)) from None
    target = t.number("target_peak_torque_nm")
    if not target > 0:
        raise t.error(t.at("target_peak_torque_nm"), f"must be > 0, got {target!r}")
    factor = target / float(np.max(engine.full_throttle.torque_nm))
    ft = engine.full_throttle
    keep = ft.torque_nm > 0  # ALPHA's curve starts at 0 Nm at 0 rpm and ends at 0 Nm at the rev limit
    fit = motoring_quadratic(engine.closed_throttle.speed_rad_s, engine.closed_throttle.torque_nm * factor)
    curves = {"full_load_rpm": tuple(float(x) for x in ft.speed_rad_s[keep] * 30.0 / math.pi),
              "full_load_nm": tuple(float(x) for x in ft.torque_nm[keep] * factor), **_motoring_fields(fit)}
    cite = (engine.citation or engine.name).rstrip(".")
    source = (f"{cite}; US EPA ALPHA map, scaled at equal BMEP by {factor!r} to {target!r} Nm peak torque (torque "
              "axis and fuel rate; the same fuel per unit of work), clipped to the measured envelope")

    def build(idle_speed_rad_s: float) -> TabulatedFuelMap:
        try:
            speed, torque, values = envelope_map(engine, idle_speed_rad_s=idle_speed_rad_s)
        except ValueError as exc:
            raise t.error(t.at("file"), str(exc)) from None
        return t.construct(TabulatedFuelMap, speed_rpm=tuple(float(x) for x in speed),
                           torque_nm=tuple(float(x) for x in torque), values=values, quantity="fuel_rate_g_per_s",
                           torque_scale=factor,
                           lower_heating_value_mj_per_kg=t.number("lower_heating_value_mj_per_kg"),
                           fuel_density_kg_per_l=t.number("fuel_density_kg_per_l"), source=source)

    return _EngineFile(curves, build)


def _vecto_source(t: _Table, base_dir: Path | None) -> _EngineFile:
    """The engine of the VECTO vehicle a ``kind = "vecto"`` fuel map names (module notes)."""
    from ._vecto_io import VECTO_SOURCE, read_vecto_vehicle

    t.expect_keys(_VECTO_MAP_KEYS)
    try:
        truck = read_vecto_vehicle(_named_file(t, base_dir))
    except VehicleFileError as exc:
        raise t.error(t.at("file"), str(exc)) from None
    fl = truck.full_load
    curves = {"full_load_rpm": tuple(float(x) for x in fl.speed_rpm),
              "full_load_nm": tuple(float(x) for x in fl.full_load_nm), **_motoring_fields(fl.motoring_fit())}
    grid = truck.fuel_map
    source = (f"{truck.model_name or 'VECTO engine'}: {VECTO_SOURCE}; the .vmap's scattered points gridded as "
              "ecocruise.model.grid_fuel_map documents")

    def build(idle_speed_rad_s: float) -> TabulatedFuelMap:
        return t.construct(TabulatedFuelMap, speed_rpm=tuple(float(x) for x in grid.speed_rpm),
                           torque_nm=tuple(float(x) for x in grid.torque_nm), values=grid.fuel_g_per_s,
                           quantity="fuel_rate_g_per_s", torque_scale=1.0,
                           lower_heating_value_mj_per_kg=t.number("lower_heating_value_mj_per_kg"),
                           fuel_density_kg_per_l=t.number("fuel_density_kg_per_l"), source=source)

    return _EngineFile(curves, build)


def _read_fuel_map(t: _Table, engine: _EngineFile | None = None,
                   idle_speed_rad_s: float | None = None) -> PolynomialFuelMap | TabulatedFuelMap:
    kind = t.string("kind")
    if kind not in _FUEL_MAP_KINDS:
        raise t.error(t.at("kind"), f"unknown fuel map kind {kind!r} (expected one of "
                                    f"{', '.join(repr(k) for k in _FUEL_MAP_KINDS)})")
    t.expect_keys(_FUEL_MAP_KINDS[kind])
    if kind == "polynomial":
        return t.construct(PolynomialFuelMap, **{k: t.number(k) for k in _POLYNOMIAL_KEYS[1:]})
    if engine is not None:
        return engine.build_map(idle_speed_rad_s)
    speed = t.numbers("speed_rpm")
    torque = t.numbers("torque_nm")
    values = t.rows("values")
    if len(values) != len(speed):
        raise t.error(t.at("values"), f"has {len(values)} rows, but speed_rpm has {len(speed)} speeds "
                                      "(one row per speed)")
    for i, row in enumerate(values):
        if len(row) != len(torque):
            raise t.error(f"{t.at('values')}[{i}]", f"has {len(row)} values, but torque_nm has {len(torque)} "
                                                    "torques (one column per torque)")
    return t.construct(TabulatedFuelMap, speed_rpm=speed, torque_nm=torque, values=values,
                       quantity=t.string("quantity"), torque_scale=t.number("torque_scale"),
                       lower_heating_value_mj_per_kg=t.number("lower_heating_value_mj_per_kg"),
                       fuel_density_kg_per_l=t.number("fuel_density_kg_per_l"), source=t.string("source"))


#: Schedule fields a file may leave out, with the value that means (see the module notes).
_OPTIONAL_SCHEDULE_FIELDS = {"traction_interruption_s": 0.0}


def _read_schedule(t: _Table, cls: type, inf_ok: tuple[str, ...] = ()) -> Any:
    names = _field_names(cls)
    t.expect_keys(names)
    kwargs = {name: t.numbers(name, allow_inf=name in inf_ok) if _is_tuple_field(cls, name) else t.number(name)
              for name in names if name not in _OPTIONAL_SCHEDULE_FIELDS or name in t.data}
    return t.construct(cls, **kwargs)


def _read_coasting(t: _Table) -> dict[str, Any]:
    """The ``[powertrain.coasting]`` table (version 2) as Powertrain keyword arguments."""
    t.expect_keys(_COASTING_KEYS)
    kwargs: dict[str, Any] = {"idle_fuel_kg_h": t.number("idle_fuel_kg_h"),
                              "neutral_coasting": t.boolean("neutral_coasting")}
    if kwargs["neutral_coasting"]:
        kwargs["neutral_reengage_s"] = t.number("neutral_reengage_s")
    elif "neutral_reengage_s" in t.data:
        # A re-engagement time only means something after a neutral coast: neutral requested where it is forbidden.
        raise t.error(t.at("neutral_reengage_s"),
                      "neutral_reengage_s is set but neutral_coasting = false forbids neutral coasting")
    return kwargs


def _read_powertrain(top: _Table, version: int, engine: _EngineFile | None = None) -> Powertrain:
    t = top.table("powertrain")
    if version < 2 and "coasting" in t.data:
        raise t.error(t.at("coasting"), f"is a version-2 table, but the file says version = {version} "
                                        f"(write version = {FORMAT_VERSION})")
    keys = _POWERTRAIN_KEYS if version >= 2 else _POWERTRAIN_KEYS_V1
    derived = engine is not None and "full_load" not in t.data and "motoring" not in t.data
    if engine is not None and not derived and ("full_load" not in t.data or "motoring" not in t.data):
        raise t.error(t.path, "with an engine file (an ALPHA or VECTO fuel map) give both full_load and motoring, "
                              "or neither (then both come from the engine file)")
    t.expect_keys(tuple(k for k in (*keys, *_OPTIONAL_POWERTRAIN) if not (derived and k in ("full_load", "motoring"))))
    kwargs: dict[str, Any] = {name: t.number(name) for name in _POWERTRAIN_SCALARS}
    kwargs.update({name: t.number(name) for name in _OPTIONAL_POWERTRAIN if name in t.data})
    gears = t.numbers("gear_ratios")
    kwargs["gear_ratios"] = gears
    if derived:
        kwargs.update(engine.curves)
    else:
        fl = t.table("full_load")
        fl.expect_keys(_FULL_LOAD_KEYS)
        kwargs["full_load_rpm"] = fl.numbers("speed_rpm")
        kwargs["full_load_nm"] = fl.numbers("torque_nm")
        if len(kwargs["full_load_nm"]) != len(kwargs["full_load_rpm"]):
            raise fl.error(fl.at("torque_nm"), f"has {len(kwargs['full_load_nm'])} torques, but speed_rpm has "
                                               f"{len(kwargs['full_load_rpm'])} speeds (one torque per speed)")
        mot = t.table("motoring")
        mot.expect_keys(_MOTORING_KEYS)
        for key in _MOTORING_KEYS:
            kwargs[f"motoring_{key}"] = mot.number(key)
    if version >= 2:
        kwargs.update(_read_coasting(t.table("coasting")))
    else:
        # A version-1 file never said the driveline may open (see the module notes); its idle fuel rate is set
        # from its own fuel map once the vehicle exists (_version1_idle_fuel).
        kwargs["neutral_coasting"] = False
    shift_t = top.table("shift_schedule")
    shift = _read_schedule(shift_t, ShiftSchedule)
    if ("clutch" in top.data) == ("torque_converter" in top.data):
        raise top.error("torque_converter", "give either [torque_converter] (an automatic) or [clutch] with "
                                            "kind = \"dry\" (an automated manual), " +
                        ("not both" if "clutch" in top.data else "found neither"))
    if "clutch" in top.data:
        clutch = top.table("clutch")
        clutch.expect_keys(("kind",))
        if clutch.string("kind") != "dry":
            raise clutch.error(clutch.at("kind"), f"unknown clutch kind {clutch.string('kind')!r} (expected 'dry')")
        return t.construct(Powertrain, _POWERTRAIN_RENAMES, shift=shift, converter=None, **kwargs)
    conv_t = top.table("torque_converter")
    converter = _read_schedule(conv_t, TorqueConverter, inf_ok=("lockup_speed_mps",))
    # Powertrain checks these counts too, but only the file knows which section is off.
    n = len(gears)
    if len(shift.upshift_light_mps) != n - 1:
        m = len(shift.upshift_light_mps)
        raise shift_t.error(shift_t.at("upshift_light_mps"), f"has {m} shift speeds per line ({m + 1} gears), but "
                                                             f"powertrain.gear_ratios has {n} gears (needs {n - 1})")
    if len(converter.lockup_speed_mps) != n:
        raise conv_t.error(conv_t.at("lockup_speed_mps"),
                           f"has {len(converter.lockup_speed_mps)} speeds, but powertrain.gear_ratios has {n} gears "
                           "(one lock-up speed per gear)")
    return t.construct(Powertrain, _POWERTRAIN_RENAMES, shift=shift, converter=converter, **kwargs)


def _read_road_load(top: _Table, pt: Powertrain) -> dict[str, float]:
    t = top.table("road_load")
    has_alpha = any(k in t.data for k in _ALPHA_KEYS)
    has_physical = any(k in t.data for k in _PHYSICAL_KEYS)
    if has_alpha == has_physical:
        found = "not both" if has_alpha else "found neither"
        raise t.error(t.path, f"give either the eq. 1 coefficients ({', '.join(_ALPHA_KEYS)}) or the physical "
                              f"quantities ({', '.join(_PHYSICAL_KEYS)}), {found}")
    if has_alpha:
        t.expect_keys(_ALPHA_KEYS)
        return {k: t.number(k) for k in _ALPHA_KEYS}
    t.expect_keys(_PHYSICAL_KEYS)
    phys = {k: t.number(k) for k in _PHYSICAL_KEYS}
    if phys["gravity_mps2"] <= 0:
        raise t.error(t.at("gravity_mps2"), f"must be positive, got {phys['gravity_mps2']!r}")
    for k in _PHYSICAL_KEYS[1:]:
        if phys[k] < 0:
            raise t.error(t.at(k), f"is a resistance and must be >= 0, got {phys[k]!r}")
    m = pt.mass_kg
    return {"alpha0": pt.alpha0, "alpha1": phys["gravity_mps2"],
            "alpha2": phys["gravity_mps2"] * phys["rolling_resistance"],
            "alpha3": phys["linear_loss_n_per_mps"] / m, "alpha4": phys["rho_cd_a_kg_per_m"] / (2.0 * m)}


def parse_vehicle(text: str, source: str = "<string>", base_dir: str | os.PathLike[str] | None = None
                  ) -> VehicleParams:
    """A vehicle from the text of a vehicle file.

    Parameters
    ----------
    text : the file's TOML text
    source : what the messages call the file (its path)
    base_dir : the folder that files named in it (an ALPHA fuel map) are relative to; None: the working directory

    Returns
    -------
    VehicleParams

    Raises
    ------
    VehicleFileError
        For a TOML syntax error, a wrong format or version, a missing or unknown key, a value of the wrong type
        or an invalid vehicle; the message is one line, ``"<source>: <field path>: <problem>"``.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VehicleFileError(f"{source}: TOML syntax error: {exc}") from None
    top = _Table(data, "", source)
    fmt = top.raw("format")
    if fmt != FORMAT:
        raise top.error("format", f"must be {FORMAT!r}, got {_describe(fmt)} (not an ecocruise vehicle file)")
    version = top.raw("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise top.error("version", f"must be an integer, got {_describe(version)}")
    if version not in READABLE_VERSIONS:
        raise top.error("version", f"unsupported version {version} (this ecocruise reads versions "
                                   f"{', '.join(str(v) for v in READABLE_VERSIONS)})")
    top.expect_keys(_TOP_KEYS)
    name = top.string("name")
    if "description" in data:
        top.string("description")
    fm_t = top.table("fuel_map")
    sources = {"alpha": _alpha_source, "vecto": _vecto_source}
    kind = fm_t.data.get("kind")
    engine = sources[kind](fm_t, None if base_dir is None else Path(base_dir)) if kind in sources else None
    pt = _read_powertrain(top, version, engine)
    fuel_map = _read_fuel_map(fm_t, engine, pt.idle_speed_rad_s)
    alphas = _read_road_load(top, pt)
    road = top.table("road_load")
    try:
        params = VehicleParams(fuel_map=fuel_map, powertrain=pt, name=name, **alphas)
    except ValueError as exc:
        msg = str(exc)
        if msg.startswith("powertrain implies alpha0"):
            raise road.error(road.at("alpha0"), msg) from None
        raise road._dataclass_error(msg, VehicleParams, {}) from None
    return params if version >= 2 else _version1_idle_fuel(params, top)


def _version1_idle_fuel(params: VehicleParams, top: _Table) -> VehicleParams:
    """``params`` (read from a version-1 file with the placeholder idle fuel rate) with the idle fuel rate its own
    fuel map implies: the ``T = 0+`` rate at the idle speed."""
    pt = params.powertrain
    rate = float(zero_load_fuel_rate_kg_h(pt.idle_speed_rad_s, params))
    if not math.isfinite(rate) or rate <= 0:
        raise top.error("fuel_map", f"gives {rate!r} kg/h at the idle speed and zero load, and a version-1 file "
                                    "states no idle fuel rate; write version 2 with [powertrain.coasting] "
                                    "idle_fuel_kg_h")
    return dataclasses.replace(params, powertrain=dataclasses.replace(pt, idle_fuel_kg_h=rate))


def read_vehicle(path: str | os.PathLike[str]) -> VehicleParams:
    """A vehicle from a vehicle file (UTF-8 TOML, format version 1 or 2; see the module notes on version 1).

    Raises
    ------
    VehicleFileError
        For a missing or unreadable file, or invalid content (see :func:`parse_vehicle`).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise VehicleFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise VehicleFileError(f"{p}: is a directory, not a vehicle file") from None
    except OSError as exc:
        raise VehicleFileError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise VehicleFileError(f"{p}: not UTF-8 text (bad byte at offset {exc.start})") from None
    return parse_vehicle(text, source=str(p), base_dir=p.parent)


# ---------------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------------

def _toml_float(x: float) -> str:
    x = float(x)
    if math.isnan(x):
        raise ValueError("a vehicle has no NaN parameters")
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    # repr is the shortest string that reads back to the same double, and valid TOML.
    return repr(x)


def _toml_floats(xs: tuple[float, ...]) -> str:
    return "[" + ", ".join(_toml_float(x) for x in xs) + "]"


def _escape(s: str, multiline: bool) -> str:
    out = []
    run = 0  # quotes written bare just before this character
    for i, ch in enumerate(s):
        if ch == '"' and multiline and run < 2 and i < len(s) - 1:
            # A multi-line string takes bare quotes, but three in a row, or one before the closing """, would end it.
            out.append(ch)
            run += 1
            continue
        run = 0
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ch == "\n" and multiline:
            out.append("\n")
        elif ch == "\t":
            out.append(ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return "".join(out)


def _toml_string(s: str) -> str:
    if "\n" in s:
        # The newline after the opening quotes is not part of the string (TOML trims it).
        return '"""\n' + _escape(s, multiline=True) + '"""'
    return '"' + _escape(s, multiline=False) + '"'


def _line(key: str, value: str) -> str:
    unit = _UNIT_COMMENTS.get(key)
    return f"{key} = {value}" + (f"  # {unit}" if unit else "")


def vehicle_to_toml(params: VehicleParams, description: str = "") -> str:
    """The vehicle file (format version 2) of ``params``, with the road load as eq. 1's alphas.

    The coast model is not written (it is no property of the vehicle; see the module notes), nor
    ``neutral_reengage_s`` where ``neutral_coasting`` is False.

    Parameters
    ----------
    params : the vehicle
    description : free text written as the file's ``description`` (omitted when empty)

    Returns
    -------
    str
        TOML text; :func:`parse_vehicle` reads it back to a vehicle equal to ``params`` (floats bit for bit).
    """
    pt = params.powertrain
    lines = [
        "# ecocruise vehicle file (SI units); see ecocruise.model for the format.",
        f"format = {_toml_string(FORMAT)}",
        f"version = {FORMAT_VERSION}",
        f"name = {_toml_string(params.name)}",
    ]
    if description:
        lines.append(f"description = {_toml_string(description)}")
    lines += ["", "# Eq. 1: a = alpha0*Te - alpha1*grade - alpha2 - alpha3*V - alpha4*V^2", "[road_load]"]
    lines += [_line(k, _toml_float(getattr(params, k))) for k in _ALPHA_KEYS]
    lines += ["", "[powertrain]"]
    for key in _POWERTRAIN_KEYS_V1[:-2]:
        value = pt.gear_ratios if key == "gear_ratios" else getattr(pt, key)
        lines.append(_line(key, _toml_floats(value) if key == "gear_ratios" else _toml_float(value)))
    for key, default in _OPTIONAL_POWERTRAIN.items():
        if getattr(pt, key) != default:
            lines.append(_line(key, _toml_float(getattr(pt, key))))
    lines += ["", "[powertrain.full_load]", f"speed_rpm = {_toml_floats(pt.full_load_rpm)}",
              f"torque_nm = {_toml_floats(pt.full_load_nm)}",
              "", "# Motoring (fuel cut) torque: T_mot(w) = -(nm_at_idle + nm_per_rad_s*w + nm_per_rad_s2*w^2)",
              "[powertrain.motoring]"]
    lines += [_line(k, _toml_float(getattr(pt, f"motoring_{k}"))) for k in _MOTORING_KEYS]
    lines += ["", "# Coasting: the warm engine's idle fuel rate (what a neutral coast burns), whether the driveline",
              "# may open to coast in neutral, and the time to re-engage a gear after a neutral coast",
              "[powertrain.coasting]", f"idle_fuel_kg_h = {_toml_float(pt.idle_fuel_kg_h)}",
              f"neutral_coasting = {'true' if pt.neutral_coasting else 'false'}"]
    if pt.neutral_coasting:
        lines.append(f"neutral_reengage_s = {_toml_float(pt.neutral_reengage_s)}")
    sections: list[tuple[str, Any]] = [("shift_schedule", pt.shift)]
    if pt.converter is not None:
        sections.append(("torque_converter", pt.converter))
    for section, obj in sections:
        lines += ["", f"[{section}]"]
        for name in _field_names(type(obj)):
            value = getattr(obj, name)
            if _OPTIONAL_SCHEDULE_FIELDS.get(name, math.nan) == value:
                continue  # left out at the value that means "absent", so older files and their keys stay as they were
            lines.append(f"{name} = {_toml_floats(value) if _is_tuple_field(type(obj), name) else _toml_float(value)}")
    if pt.converter is None:
        lines += ["", "# No torque converter: a dry clutch (an automated manual transmission)", "[clutch]",
                  'kind = "dry"']
    fm = params.fuel_map
    lines += ["", "[fuel_map]", f"kind = {_toml_string(fm.kind)}"]
    if isinstance(fm, PolynomialFuelMap):
        lines.append("# Eq. 2: mdot = l0 + l1*V + l2*Te + l3*Te^2 + l4*Te*V + l5*V^2 (V in top gear)")
        lines += [_line(k, _toml_float(getattr(fm, k))) for k in _POLYNOMIAL_KEYS[1:]]
    else:
        lines += [f"quantity = {_toml_string(fm.quantity)}", _line("torque_scale", _toml_float(fm.torque_scale)),
                  f"lower_heating_value_mj_per_kg = {_toml_float(fm.lower_heating_value_mj_per_kg)}",
                  f"fuel_density_kg_per_l = {_toml_float(fm.fuel_density_kg_per_l)}",
                  f"source = {_toml_string(fm.source)}",
                  f"speed_rpm = {_toml_floats(fm.speed_rpm)}", f"torque_nm = {_toml_floats(fm.torque_nm)}",
                  "# one row per speed_rpm, one column per torque_nm", "values = ["]
        lines += [f"    {_toml_floats(row)}," for row in fm.values]
        lines.append("]")
    return "\n".join(lines) + "\n"


def write_vehicle(params: VehicleParams, path: str | os.PathLike[str], description: str = "") -> Path:
    """Write the vehicle file of ``params`` to ``path`` atomically (:func:`vehicle_to_toml`); returns the path."""
    return write_text_atomic(path, vehicle_to_toml(params, description=description))


# ---------------------------------------------------------------------------------------------------
# Built-ins and dispatch
# ---------------------------------------------------------------------------------------------------

@functools.cache
def builtin_vehicle(name: str) -> VehicleParams:
    """A built-in vehicle (:data:`BUILTIN_VEHICLES`), read once from the package data and cached.

    Raises
    ------
    VehicleFileError
        If ``name`` is not a built-in vehicle (the message lists the known ones).
    """
    if name not in BUILTIN_VEHICLES:
        raise VehicleFileError(f"{name}: unknown built-in vehicle (known: {', '.join(BUILTIN_VEHICLES)})")
    folder = resources.files("ecocruise").joinpath(*_VEHICLE_DATA)
    ref = folder.joinpath(f"{name}.toml")
    # A built-in names its engine files relative to its folder (the package data, a real folder when installed).
    with resources.as_file(folder) as base:
        return parse_vehicle(ref.read_text(encoding="utf-8"), source="/".join((*_VEHICLE_DATA, f"{name}.toml")),
                             base_dir=base)


def load_vehicle(name_or_path: str | os.PathLike[str] | VehicleParams) -> VehicleParams:
    """A vehicle from a built-in name, a vehicle file, or a :class:`~ecocruise.model.VehicleParams` (as is).

    A built-in name wins over a file of the same name in the working directory (write ``./paper-escape`` for
    the file).

    Raises
    ------
    VehicleFileError
        For an unknown name that is no file (the message lists the built-ins), or a bad file.
    """
    if isinstance(name_or_path, VehicleParams):
        return name_or_path
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_VEHICLES:
        return builtin_vehicle(name_or_path)
    path = Path(name_or_path)
    if not path.exists():
        raise VehicleFileError(f"{path}: no such file, and not a built-in vehicle "
                               f"(known: {', '.join(BUILTIN_VEHICLES)})")
    return read_vehicle(path)


def vehicle_key(params: VehicleParams) -> str:
    """A short stable key of a vehicle and its coast model (the cache folders of networks and datasets).

    The vehicle's part is its built-in name, else ``"custom-"`` and 8 hex digits of its file's sha256 (over
    :func:`vehicle_to_toml` without description, so two vehicles share it exactly when all their parameters, name
    included, are equal). The file holds no coast model, so a model other than the default
    :data:`~ecocruise.model.HONEST_COAST` is appended: ``"-ideal-coast"`` for
    :data:`~ecocruise.model.IDEAL_COAST` (``"paper-escape-ideal-coast"``), ``"-<name>-coast-"`` and 8 hex
    digits of its settings for any other, so that the honest and the ideal model never share a trained network.
    """
    model = params.coast_model
    honest = params if model == HONEST_COAST else dataclasses.replace(params, coast_model=HONEST_COAST)
    key = next((name for name in BUILTIN_VEHICLES if honest == builtin_vehicle(name)), None)
    if key is None:
        key = "custom-" + hashlib.sha256(vehicle_to_toml(honest).encode("utf-8")).hexdigest()[:8]
    if model == HONEST_COAST:
        return key
    key += f"-{model.name}-coast"
    if COAST_MODELS.get(model.name) != model:
        # A model of its own under a known (or new) name: its settings tell it apart.
        key += "-" + hashlib.sha256(repr(model).encode("utf-8")).hexdigest()[:8]
    return key
