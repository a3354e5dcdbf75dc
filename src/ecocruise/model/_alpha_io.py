"""US EPA ALPHA engine maps: the MATLAB engine definition (or its CSV tables) into an SI dataclass.

EPA's ALPHA map packages define an engine in a MATLAB script of ``engine.<field> = ...;`` assignments: the
full-throttle and closed-throttle (motoring) torque curves over speed and a fuel map ``fuel_map_gps`` [g/s] over
``fuel_map_speed_radps`` x ``fuel_map_torque_Nm``. This module only reads them; nothing here drives a vehicle.

* :func:`read_alpha_engine` -> :class:`AlphaEngine` from the ``.m`` file or a folder (the ``.m``, else the three
  CSV tables ``fuel_map_long.csv``, ``full_throttle_curve.csv``, ``closed_throttle_curve.csv``);
* :func:`scaled`: ALPHA's displacement scaling at equal BMEP;
* :func:`envelope_map`: the map clipped to the measured envelope, ready for
  :class:`~ecocruise.model.TabulatedFuelMap` (``quantity="fuel_rate_g_per_s"``);
* :func:`motoring_quadratic`: a closed-throttle curve as the Powertrain's ``-(c0 + c1 w + c2 w^2)``.

The ``.m`` parser is small and strict: statements are split at ``;`` and line ends outside brackets and quotes
(``%`` comments and ``...`` continuations dropped), and only ``engine.<field> = [ ... ]``, ``= number`` and
``= 'string'`` assignments are read (a later assignment of a field wins, as in MATLAB); every other statement is
ignored. A field missing, a malformed number, NaN or inf, an axis that is not strictly increasing or a matrix of
the wrong shape is a :class:`~ecocruise.model.VehicleFileError` whose one-line message names the file and
the field.

ALPHA writes ``fuel_map_gps`` with one row per torque and one column per speed (28 x 24 for the 2.5 L Mazda;
checked against EPA's long table, whose rows run over the speeds at each torque); :class:`AlphaEngine` holds it
speed x torque, like :class:`~ecocruise.model.TabulatedFuelMap`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ._curves import (
    MotoringFit,
    VehicleFileError,
    check_axis,
    file_error,
    frozen_array,
    motoring_quadratic,
    parse_number,
    peak_efficiency,
    read_csv_columns,
    read_text,
)

__all__ = ["TIER2_GASOLINE_LHV_MJ_PER_KG", "AlphaEngine", "MotoringFit", "TorqueCurve", "envelope_map",
           "motoring_quadratic", "read_alpha_engine", "scaled"]

#: Lower heating value of EPA's Tier 2 certification gasoline (FTAG 26864) [MJ/kg]; not in ALPHA's file.
TIER2_GASOLINE_LHV_MJ_PER_KG = 42.9

_RAD_S_TO_RPM = 30.0 / math.pi
_ASSIGN = re.compile(r"engine\.([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)\s*=(.*)", re.S)
_STRING = re.compile(r"'((?:[^']|'')*)'")
_VECTORS = ("full_throttle_speed_radps", "full_throttle_torque_Nm", "closed_throttle_speed_radps",
            "closed_throttle_torque_Nm", "fuel_map_speed_radps", "fuel_map_torque_Nm", "idle_speed_radps.table")


@dataclass(frozen=True, eq=False)
class TorqueCurve:
    """A torque curve over engine speed, linear between its points.

    Parameters
    ----------
    speed_rad_s : (k,) engine speeds [rad/s], strictly increasing, >= 0, k >= 2
    torque_nm : (k,) torques [Nm]
    """

    speed_rad_s: np.ndarray
    torque_nm: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed_rad_s", frozen_array(self.speed_rad_s, "speed_rad_s"))
        object.__setattr__(self, "torque_nm", frozen_array(self.torque_nm, "torque_nm"))
        if self.torque_nm.shape != self.speed_rad_s.shape:
            raise ValueError(f"torque_nm needs one value per speed ({self.speed_rad_s.size}), "
                             f"got {self.torque_nm.size}")
        check_axis(self.speed_rad_s, "speed_rad_s")
        if self.speed_rad_s[0] < 0:
            raise ValueError("speed_rad_s must be >= 0")

    def at(self, speed_rad_s: np.ndarray | float) -> np.ndarray:
        """The torque [Nm] at ``speed_rad_s`` [rad/s], linear between the points, held beyond them."""
        return np.interp(speed_rad_s, self.speed_rad_s, self.torque_nm)


@dataclass(frozen=True, eq=False)
class AlphaEngine:
    """An ALPHA engine map, SI units (see :func:`read_alpha_engine`).

    Parameters
    ----------
    name : the engine's name
    displacement_l : displacement [L], or None (the CSV tables do not carry it: the caller gives it)
    idle_speed_rad_s : idle speed [rad/s] (ALPHA's idle table at standstill), or None (CSV tables)
    full_throttle : full-throttle torque curve [rad/s, Nm], torques >= 0
    closed_throttle : closed-throttle (motoring) torque curve [rad/s, Nm], torques <= 0
    map_speed_rad_s : (n,) fuel map speeds [rad/s], strictly increasing, >= 0
    map_torque_nm : (m,) fuel map torques [Nm], strictly increasing (negative ones included)
    fuel_g_per_s : (n, m) fuel rate [g/s] at ``(map_speed_rad_s[i], map_torque_nm[j])``, finite, >= 0; the cells
        below idle and above full throttle are EPA's extrapolation
    citation : the citation EPA asks for ("" where the source carries none)
    source_file : the file it was read from ("" when built in code)
    """

    name: str
    displacement_l: float | None
    idle_speed_rad_s: float | None
    full_throttle: TorqueCurve
    closed_throttle: TorqueCurve
    map_speed_rad_s: np.ndarray
    map_torque_nm: np.ndarray
    fuel_g_per_s: np.ndarray
    citation: str = ""
    source_file: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not isinstance(self.citation, str):
            raise ValueError("name and citation must be strings")
        for name in ("displacement_l", "idle_speed_rad_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0 or None, got {value!r}")
        if np.any(self.full_throttle.torque_nm < 0) or np.any(self.closed_throttle.torque_nm > 0):
            raise ValueError("full-throttle torques must be >= 0 and closed-throttle torques <= 0")
        object.__setattr__(self, "map_speed_rad_s", frozen_array(self.map_speed_rad_s, "map_speed_rad_s"))
        object.__setattr__(self, "map_torque_nm", frozen_array(self.map_torque_nm, "map_torque_nm"))
        object.__setattr__(self, "fuel_g_per_s", frozen_array(self.fuel_g_per_s, "fuel_g_per_s", ndim=2))
        check_axis(self.map_speed_rad_s, "map_speed_rad_s")
        check_axis(self.map_torque_nm, "map_torque_nm")
        if self.map_speed_rad_s[0] < 0:
            raise ValueError("map_speed_rad_s must be >= 0")
        if self.fuel_g_per_s.shape != (self.map_speed_rad_s.size, self.map_torque_nm.size):
            raise ValueError(f"fuel_g_per_s must be {self.map_speed_rad_s.size} x {self.map_torque_nm.size} "
                             f"(speed x torque), got {self.fuel_g_per_s.shape}")
        if np.any(self.fuel_g_per_s < 0):
            raise ValueError("fuel_g_per_s must be >= 0")

    def peak_brake_efficiency(self, lower_heating_value_mj_per_kg: float = TIER2_GASOLINE_LHV_MJ_PER_KG,
                              idle_speed_rad_s: float | None = None) -> tuple[float, float, float]:
        """Best ``T w / (mdot LHV)`` over the measured envelope: (efficiency [-], speed [rad/s], torque [Nm]).

        The envelope is that of :func:`envelope_map` (speeds from idle, 0 < T <= full throttle);
        ``lower_heating_value_mj_per_kg`` [MJ/kg] defaults to 42.9, Tier 2 certification gasoline.
        """
        w, t, f, inside = _envelope(self, idle_speed_rad_s)
        return peak_efficiency(w, t, f, inside, lower_heating_value_mj_per_kg)

    def motoring_fit(self) -> MotoringFit:
        """The closed-throttle curve as the Powertrain's ``-(c0 + c1 w + c2 w^2)`` (:func:`motoring_quadratic`)."""
        return motoring_quadratic(self.closed_throttle.speed_rad_s, self.closed_throttle.torque_nm)


# ---------------------------------------------------------------------------------------------------
# The MATLAB definition
# ---------------------------------------------------------------------------------------------------

def _statements(text: str) -> list[tuple[int, str]]:
    """MATLAB statements with the line each starts on: split at ``;``/newline outside ``[]`` and strings."""
    out: list[tuple[int, str]] = []
    buf: list[str] = []
    depth, in_str, line, start, i = 0, False, 1, 1, 0
    while i < len(text):
        c = text[i]
        if in_str and c != "\n":
            buf.append(c)
            if c == "'" and text[i + 1:i + 2] == "'":
                buf.append("'")
                i += 1
            elif c == "'":
                in_str = False
        elif c == "%" or text.startswith("...", i):
            # A comment, or a continuation: drop the rest of the line; a continuation joins the next line.
            j = text.find("\n", i)
            j = len(text) if j < 0 else j
            if c != "%":
                buf.append(" ")
                line += 1
                j += 1
            i = j
            continue
        elif c == "'":
            # MATLAB's rule: a quote right after a name, a number, a bracket or a quote is a transpose.
            in_str = not (buf and (buf[-1].isalnum() or buf[-1] in "_)]}.'"))
            buf.append(c)
        elif c == "[":
            depth += 1
            buf.append(c)
        elif c == "]":
            depth -= 1
            buf.append(c)
        elif (c == ";" or c == "\n") and (depth <= 0 or in_str):
            # A string ends at its line's end at the latest (MATLAB strings do not span lines): a malformed
            # one then fails its own field's parse instead of swallowing the next statements.
            in_str = False
            if "".join(buf).strip():
                out.append((start, "".join(buf).strip()))
            buf, depth = [], 0
            line += c == "\n"
            start = line
        else:
            if c == "\n":
                line += 1
            buf.append(c)
        i += 1
    if "".join(buf).strip():
        out.append((start, "".join(buf).strip()))
    return out


def _parse_matrix(path: Path, field: str, rhs: str) -> np.ndarray:
    """``[ a b ; c d ]`` (rows split by ``;`` or newlines, entries by spaces or commas) as a 2-D array."""
    if not (rhs.startswith("[") and rhs.endswith("]")):
        raise file_error(path, field, f"expected a matrix [ ... ], got {rhs[:40]!r}")
    rows = [r for r in re.split(r"[;\n]", rhs[1:-1]) if r.strip()]
    values: list[list[float]] = []
    for r, row in enumerate(rows, start=1):
        tokens = [t for t in re.split(r"[\s,]+", row.strip()) if t]
        try:
            values.append([parse_number(t) for t in tokens])
        except ValueError as exc:
            raise file_error(path, f"{field} row {r}", str(exc)) from None
        if len(values[-1]) != len(values[0]):
            raise file_error(path, f"{field} row {r}", f"{len(values[-1])} entries, row 1 has {len(values[0])}")
    if not values:
        raise file_error(path, field, "an empty matrix")
    return np.array(values)


def _parse_value(path: Path, field: str, rhs: str, kind: str) -> object:
    """A field's value: ``"number"``, ``"string"``, ``"vector"`` (1-D) or ``"matrix"`` (2-D)."""
    if kind == "string":
        m = _STRING.fullmatch(rhs)
        if not m:
            raise file_error(path, field, f"expected a 'string', got {rhs[:40]!r}")
        return m.group(1).replace("''", "'")
    if kind == "number":
        try:
            return parse_number(rhs)
        except ValueError as exc:
            raise file_error(path, field, str(exc)) from None
    arr = _parse_matrix(path, field, rhs)
    if kind == "vector":
        if min(arr.shape) != 1:
            raise file_error(path, field, f"expected a vector, got a {arr.shape[0]} x {arr.shape[1]} matrix")
        return arr.ravel()
    return arr


def _read_m(path: Path) -> AlphaEngine:
    text = read_text(path)
    fields: dict[str, tuple[int, str]] = {}
    for line, stmt in _statements(text):
        m = _ASSIGN.fullmatch(stmt)
        if m and not m.group(2).lstrip().startswith("="):  # ``engine.x == y`` is a comparison, not ours
            rhs = m.group(2).strip()
            if rhs.count("[") != rhs.count("]"):
                # Report it here: an unclosed bracket swallows the rest of the file, which would otherwise
                # surface as some later field "missing".
                raise file_error(path, f"engine.{m.group(1)} (line {line})", "unbalanced '[' ... ']'")
            fields[m.group(1)] = (line, rhs)

    def get(name: str, kind: str) -> object:
        if name not in fields:
            raise file_error(path, f"engine.{name}", "missing")
        line, rhs = fields[name]
        return _parse_value(path, f"engine.{name} (line {line})", rhs, kind)

    vec = {name: get(name, "vector") for name in _VECTORS}
    fuel = get("fuel_map_gps", "matrix")
    speed, torque = vec["fuel_map_speed_radps"], vec["fuel_map_torque_Nm"]
    for name in ("full_throttle_speed_radps", "closed_throttle_speed_radps", "fuel_map_speed_radps",
                 "fuel_map_torque_Nm"):
        _increasing(path, f"engine.{name}", vec[name])
    if fuel.shape != (torque.size, speed.size):
        raise file_error(path, "engine.fuel_map_gps", f"shape {fuel.shape[0]} x {fuel.shape[1]}, expected "
                         f"{torque.size} x {speed.size} (a row per torque, a column per speed, as ALPHA writes it)")
    idle = vec["idle_speed_radps.table"]
    if np.any(idle <= 0):
        raise file_error(path, "engine.idle_speed_radps.table", "idle speeds must be > 0")
    curves = [_curve(path, vec, kind) for kind in ("full_throttle", "closed_throttle")]
    return _build(path, name=get("name", "string"), displacement_l=get("displacement_L", "number"),
                  idle_speed_rad_s=float(idle[0]), full_throttle=curves[0], closed_throttle=curves[1],
                  map_speed_rad_s=speed, map_torque_nm=torque, fuel_g_per_s=fuel.T, citation=_citation(text))


def _citation(text: str) -> str:
    """The comment lines after ``% SUGGESTED CITATION:``, joined ("" if none)."""
    lines = text.splitlines()
    for k, ln in enumerate(lines):
        if "SUGGESTED CITATION" in ln.upper():
            out = []
            for nxt in lines[k + 1:]:
                body = nxt.strip().lstrip("%").strip()
                if not nxt.strip().startswith("%") or not body:
                    break
                out.append(body)
            return " ".join(out)
    return ""


def _increasing(path: Path, field: str, values: np.ndarray) -> None:
    try:
        check_axis(values, "the axis")
    except ValueError as exc:
        raise file_error(path, field, str(exc).replace("the axis ", "")) from None


def _curve(path: Path, vec: dict, kind: str) -> TorqueCurve:
    speed, torque = vec[f"{kind}_speed_radps"], vec[f"{kind}_torque_Nm"]
    field = f"engine.{kind}_torque_Nm"
    if torque.size != speed.size:
        raise file_error(path, field, f"{torque.size} values for {speed.size} speeds")
    if (kind == "full_throttle" and np.any(torque < 0)) or (kind == "closed_throttle" and np.any(torque > 0)):
        raise file_error(path, field, "full-throttle torques must be >= 0, closed-throttle torques <= 0")
    return TorqueCurve(speed, torque)


def _build(path: Path, **kwargs: object) -> AlphaEngine:
    fuel = kwargs["fuel_g_per_s"]
    if np.any(fuel < 0):
        raise file_error(path, "fuel map", f"negative fuel rate ({fuel[fuel < 0][0]:g} g/s)")
    try:
        return AlphaEngine(source_file=str(path), **kwargs)
    except ValueError as exc:
        raise VehicleFileError(f"{path}: {exc}") from None


# ---------------------------------------------------------------------------------------------------
# The CSV tables
# ---------------------------------------------------------------------------------------------------

_SPEED, _TORQUE = ("speed_radps", "speed_rad_s"), ("torque_nm",)


def _read_csv_curve(path: Path, kind: str) -> TorqueCurve:
    cols, heads = read_csv_columns(path, {"speed_radps": _SPEED, "torque_Nm": _TORQUE})
    _increasing(path, f"column '{heads['speed_radps']}'", cols["speed_radps"])
    return _curve(path, {f"{kind}_speed_radps": cols["speed_radps"], f"{kind}_torque_Nm": cols["torque_Nm"]}, kind)


def _read_csvs(folder: Path) -> AlphaEngine:
    path = folder / "fuel_map_long.csv"
    cols, _ = read_csv_columns(path, {"speed_radps": _SPEED, "torque_Nm": _TORQUE,
                                      "fuel_gps": ("fuel_gps", "fuel_g_per_s")})
    speed, i = np.unique(cols["speed_radps"], return_inverse=True)
    torque, j = np.unique(cols["torque_Nm"], return_inverse=True)
    counts = np.zeros((speed.size, torque.size), dtype=int)
    np.add.at(counts, (i, j), 1)
    if np.any(counts != 1):
        a, b = np.argwhere(counts != 1)[0]
        raise file_error(path, "fuel_gps", f"{counts[a, b]} rows at {speed[a]:g} rad/s, {torque[b]:g} Nm "
                         "(the long table needs each speed-torque pair exactly once)")
    fuel = np.empty((speed.size, torque.size))
    fuel[i, j] = cols["fuel_gps"]
    _increasing(path, "speed_radps", speed)  # >= 2 distinct values
    _increasing(path, "torque_Nm", torque)
    return _build(path, name=folder.name, displacement_l=None, idle_speed_rad_s=None,
                  full_throttle=_read_csv_curve(folder / "full_throttle_curve.csv", "full_throttle"),
                  closed_throttle=_read_csv_curve(folder / "closed_throttle_curve.csv", "closed_throttle"),
                  map_speed_rad_s=speed, map_torque_nm=torque, fuel_g_per_s=fuel)


def read_alpha_engine(path: str | Path) -> AlphaEngine:
    """Read an ALPHA engine from its MATLAB definition or from its folder.

    Parameters
    ----------
    path : the ``.m`` file, or a folder: its one ``.m`` file if it has one, else its CSV tables
        (``fuel_map_long.csv``, ``full_throttle_curve.csv``, ``closed_throttle_curve.csv``; speeds in rad/s,
        torques in Nm, fuel in g/s)

    Returns
    -------
    AlphaEngine : read from the ``.m``, every field set; from the CSVs, ``displacement_l`` and
        ``idle_speed_rad_s`` are None (the tables carry neither: the caller must give them), ``citation`` is ""
        and ``name`` is the folder's name
    """
    path = Path(path)
    if path.is_dir():
        scripts = sorted(p for p in path.glob("*.m") if p.is_file())
        if len(scripts) > 1:
            raise VehicleFileError(f"{path}: .m file: expected at most one, found {', '.join(p.name for p in scripts)}")
        return _read_m(scripts[0]) if scripts else _read_csvs(path)
    return _read_m(path)


# ---------------------------------------------------------------------------------------------------
# Scaling and the envelope
# ---------------------------------------------------------------------------------------------------

def scaled(engine: AlphaEngine, target_peak_torque_nm: float) -> AlphaEngine:
    """ALPHA's displacement scaling at equal BMEP: the engine resized to a given peak torque.

    Parameters
    ----------
    engine : the engine to scale
    target_peak_torque_nm : the scaled engine's peak full-throttle torque [Nm], > 0

    Returns
    -------
    AlphaEngine : with ``factor = target / peak full-throttle torque``, the map's torque axis, the full- and
        closed-throttle torques, the displacement and the fuel rates all times ``factor``; the speeds are kept.
        Equal BMEP means the same fuel per unit of work, so the BSFC at a scaled point (speed, factor * T) is the
        original's at (speed, T).
    """
    if not (math.isfinite(target_peak_torque_nm) and target_peak_torque_nm > 0):
        raise ValueError(f"target_peak_torque_nm must be a finite number > 0, got {target_peak_torque_nm!r}")
    k = target_peak_torque_nm / float(np.max(engine.full_throttle.torque_nm))
    return replace(
        engine,
        name=f"{engine.name} (scaled to {target_peak_torque_nm:g} Nm peak)",
        displacement_l=None if engine.displacement_l is None else engine.displacement_l * k,
        full_throttle=TorqueCurve(engine.full_throttle.speed_rad_s, engine.full_throttle.torque_nm * k),
        closed_throttle=TorqueCurve(engine.closed_throttle.speed_rad_s, engine.closed_throttle.torque_nm * k),
        map_torque_nm=engine.map_torque_nm * k,
        fuel_g_per_s=engine.fuel_g_per_s * k,
    )


def _envelope(engine: AlphaEngine, idle_speed_rad_s: float | None,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(speeds [rad/s], positive torques [Nm], fuel [g/s] with the cells beyond full throttle extended, mask)."""
    idle = engine.idle_speed_rad_s if idle_speed_rad_s is None else idle_speed_rad_s
    if idle is None or not (math.isfinite(idle) and idle > 0):
        raise ValueError(f"the idle speed is needed (the engine has none; give idle_speed_rad_s), got {idle!r}")
    cols = engine.map_torque_nm > 0
    t = engine.map_torque_nm[cols]
    w = engine.map_speed_rad_s
    inside = t[None, :] <= engine.full_throttle.at(w)[:, None] * (1.0 + 1e-9)
    # Rows below idle are EPA's extrapolation; rows with under two in-envelope loads (the rev limit, where
    # full throttle falls to 0 Nm) cannot carry a row.
    rows = (w >= idle * (1.0 - 1e-9)) & (inside.sum(axis=1) >= 2)
    if np.count_nonzero(rows) < 2:
        raise ValueError("fewer than 2 map speeds from idle up have 2 loads within full throttle")
    w, inside = w[rows], inside[rows]
    fuel = np.array(engine.fuel_g_per_s[np.ix_(rows, cols)])
    for r in range(w.size):
        k = int(np.flatnonzero(inside[r])[-1])
        # Beyond full throttle the row goes on along its last slope, but never cheaper per unit of work than the
        # last measured cell (slope >= fuel / torque there): at low speed most of a turbo engine's row lies above
        # its full-throttle curve, and a flatter extension would let the row's convex envelope in torque (the eco
        # MPC's hull) promise a brake efficiency the engine never reaches anywhere.
        slope = max((fuel[r, k] - fuel[r, k - 1]) / (t[k] - t[k - 1]), fuel[r, k] / t[k])
        fuel[r, k + 1:] = fuel[r, k] + slope * (t[k + 1:] - t[k])
    return w, t, fuel, inside


def envelope_map(engine: AlphaEngine, *, idle_speed_rad_s: float | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fuel map clipped to the measured envelope, as ``TabulatedFuelMap`` takes it.

    Parameters
    ----------
    engine : the engine
    idle_speed_rad_s : idle speed [rad/s]; None: the engine's own (required for an engine read from CSVs)

    Returns
    -------
    speed_rpm : (n,) [rpm], torque_nm : (m,) [Nm] (> 0), fuel_g_per_s : (n, m) [g/s] (> 0) — for
        ``TabulatedFuelMap(speed_rpm=..., torque_nm=..., values=..., quantity="fuel_rate_g_per_s")``

    Notes
    -----
    * speed rows below the idle speed are dropped (ALPHA's 0 and 348 rpm rows are EPA's extrapolation), as are
      rows with fewer than two positive map torques within full throttle (the rev limit, where ALPHA's
      full-throttle curve falls to 0 Nm);
    * only the positive torque columns are kept (at and below 0 Nm the injection is cut);
    * every cell above the full-throttle torque at its speed (linear on the full-throttle curve) is replaced by the
      linear extension in torque of its row's last two in-envelope cells, with a slope of at least the last
      in-envelope cell's fuel per torque (so that the brake-specific consumption never falls beyond full
      throttle): those cells are never driven but a rectangular grid needs them, and a convex envelope in torque
      sees them.

    Raises ValueError when a cell or the map's extrapolation to 0 Nm (TabulatedFuelMap's Willans line through the
    two lowest loads) is not > 0.
    """
    w, t, fuel, _ = _envelope(engine, idle_speed_rad_s)
    f0 = fuel[:, 0] - t[0] * (fuel[:, 1] - fuel[:, 0]) / (t[1] - t[0])
    if np.any(fuel <= 0) or np.any(f0 <= 0):
        raise ValueError(f"{engine.source_file or engine.name}: the envelope map is not positive at every cell "
                         "and at 0 Nm (TabulatedFuelMap needs both)")
    return w * _RAD_S_TO_RPM, t, fuel
