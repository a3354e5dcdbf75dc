"""Shared pieces of the engine-file readers (:mod:`ecocruise.model`, :mod:`ecocruise.model`).

Lenient CSV columns matched by header name, strict numbers, frozen read-only arrays, JSON look-ups with one-line
:class:`~ecocruise.model.VehicleFileError` messages, and the nonnegative quadratic fit of a motoring curve.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import nnls


class VehicleFileError(ValueError):
    """A vehicle file or vehicle request that cannot be used. The message is one line naming the file.

    Defined here, below every reader of vehicle data (:mod:`ecocruise.model`, :mod:`ecocruise.model`,
    :mod:`ecocruise.model`), and re-exported by :mod:`ecocruise.model`.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


def file_error(path: str | Path, field: str, problem: str) -> VehicleFileError:
    """The one-line error ``"<path>: <field>: <problem>"``."""
    return VehicleFileError(f"{path}: {field}: {problem}")


def frozen_array(values: object, name: str, ndim: int = 1) -> np.ndarray:
    """A read-only float copy of ``values`` with ``ndim`` dimensions, all finite, or ValueError naming ``name``."""
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numbers ({exc})") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr[~np.isfinite(arr)][0]!r}")
    arr.setflags(write=False)
    return arr


def check_numbers(obj: object, names: Sequence[str], *, allow_zero: bool = False) -> None:
    """ValueError unless each named attribute of ``obj`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    for name in names:
        value = getattr(obj, name)
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if not (ok and (value >= 0 if allow_zero else value > 0)):
            raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")


def check_axis(values: np.ndarray, name: str, *, min_points: int = 2) -> None:
    """ValueError unless ``values`` holds at least ``min_points`` strictly increasing entries."""
    if values.size < min_points:
        raise ValueError(f"{name} needs at least {min_points} points, got {values.size}")
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"{name} must be strictly increasing, entry {i + 1} ({values[i]:g}) follows {values[i - 1]:g}")


def parse_number(text: str) -> float:
    """``float(text)`` for a finite number, else ValueError with the reason (the caller adds the place)."""
    try:
        x = float(text.strip())
    except ValueError:
        raise ValueError(f"not a number ({text.strip()!r})") from None
    if not math.isfinite(x):
        raise ValueError(f"not a finite number ({text.strip()!r})")
    return x


def read_text(path: Path) -> str:
    """The file's text (a UTF-8 byte-order mark dropped, as VECTO writes one), or a one-line error."""
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise VehicleFileError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VehicleFileError(f"{path}: cannot be read ({exc})") from None


def header_key(name: str) -> str:
    """A header's matching key: lower case, the text before any ``[unit]``, ``<>`` dropped, spaces collapsed."""
    head = name.split("[", 1)[0].replace("<", " ").replace(">", " ")
    return " ".join(head.lower().split())


def read_csv_columns(path: Path, columns: Mapping[str, Sequence[str]], *,
                     optional: Sequence[str] = ()) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Numeric columns of a CSV file with a header row, matched by name.

    Parameters
    ----------
    path : the file
    columns : for each wanted column, its accepted keys (:func:`header_key` form); a header matches when its
        key or the key's first word is one of them, whatever its case, spacing or unit in brackets
    optional : the wanted columns that may be absent (left out of the result)

    Returns
    -------
    values : column -> (rows,) float array
    headers : column -> the header as written (for messages)

    Blank lines and lines starting with ``#`` (VECTO's comments) are skipped; rows are counted from 1 after the
    header, over the data rows only. Every cell of a wanted column must be a finite number.
    """
    lines = [ln for ln in read_text(path).splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise VehicleFileError(f"{path}: header: the file is empty")
    header = [h.strip() for h in next(csv.reader([lines[0]]))]
    keys = [header_key(h) for h in header]
    index: dict[str, int] = {}
    for col, accepted in columns.items():
        hits = [j for j, k in enumerate(keys) if k in accepted or (k.split(" ", 1)[0] if k else "") in accepted]
        if len(hits) > 1:
            names = ", ".join(header[j] for j in hits)
            raise file_error(path, f"column '{col}'", f"matched by several headers ({names})")
        if hits:
            index[col] = hits[0]
        elif col not in optional:
            raise file_error(path, f"column '{col}'", f"missing (the header has {', '.join(map(repr, header))})")
    rows = list(csv.reader(lines[1:]))
    values = {col: np.empty(len(rows)) for col in index}
    for r, row in enumerate(rows, start=1):
        if len(row) != len(header):
            raise file_error(path, f"row {r}", f"{len(row)} values, the header has {len(header)} columns")
        for col, j in index.items():
            try:
                values[col][r - 1] = parse_number(row[j])
            except ValueError as exc:
                raise file_error(path, f"column '{header[j]}' row {r}", str(exc)) from None
    return values, {col: header[j] for col, j in index.items()}


def increasing_column(path: Path, header: str, values: np.ndarray, min_points: int = 2) -> None:
    """A one-line error unless a column is strictly increasing with at least ``min_points`` rows."""
    if values.size < min_points:
        raise file_error(path, f"column '{header}'", f"needs at least {min_points} rows, got {values.size}")
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        r = int(bad[0]) + 2
        raise file_error(path, f"column '{header}' row {r}",
                         f"not strictly increasing ({values[r - 1]:g} after {values[r - 2]:g})")


# ---------------------------------------------------------------------------------------------------
# JSON (VECTO's .veng, .vgbx, .vveh)
# ---------------------------------------------------------------------------------------------------

def read_json_body(path: Path) -> dict:
    """The ``Body`` object of a VECTO JSON file."""
    try:
        doc = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise VehicleFileError(f"{path}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("Body"), dict):
        raise file_error(path, "Body", "missing (a VECTO file keeps its data in a 'Body' object)")
    return doc["Body"]


def json_get(path: Path, obj: Mapping, key: str, where: str) -> object:
    """``obj[key]`` or a one-line error naming ``where.key``."""
    if key not in obj:
        raise file_error(path, f"key '{where}.{key}'", "missing")
    return obj[key]


def json_number(path: Path, obj: Mapping, key: str, where: str = "Body", *, minimum: float | None = None,
                strict: bool = True) -> float:
    """A finite JSON number (booleans refused), above ``minimum`` (``strict``) or at least it, if given."""
    value = json_get(path, obj, key, where)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise file_error(path, f"key '{where}.{key}'", f"not a finite number ({value!r})")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        raise file_error(path, f"key '{where}.{key}'", f"must be {'>' if strict else '>='} {minimum:g}, got {value!r}")
    return float(value)


def json_str(path: Path, obj: Mapping, key: str, where: str = "Body") -> str:
    """A JSON string."""
    value = json_get(path, obj, key, where)
    if not isinstance(value, str):
        raise file_error(path, f"key '{where}.{key}'", f"not a string ({value!r})")
    return value


def json_bool(path: Path, obj: Mapping, key: str, where: str = "Body") -> bool:
    """A JSON boolean."""
    value = json_get(path, obj, key, where)
    if not isinstance(value, bool):
        raise file_error(path, f"key '{where}.{key}'", f"not true or false ({value!r})")
    return value


def json_objects(path: Path, obj: Mapping, key: str, where: str = "Body") -> list[dict]:
    """A non-empty JSON list of objects."""
    value = json_get(path, obj, key, where)
    if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
        raise file_error(path, f"key '{where}.{key}'", "not a non-empty list of objects")
    return value


# ---------------------------------------------------------------------------------------------------
# Motoring curve
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MotoringFit:
    """A motoring (closed-throttle, drag) torque curve fitted as ``T(w) = -(c0 + c1 w + c2 w^2)``.

    Parameters
    ----------
    c0_nm : magnitude at standstill [Nm], >= 0 (the Powertrain's ``motoring_nm_at_idle``)
    c1_nm_per_rad_s : linear coefficient [Nm s/rad], >= 0 (``motoring_nm_per_rad_s``)
    c2_nm_per_rad_s2 : quadratic coefficient [Nm s^2/rad^2], >= 0 (``motoring_nm_per_rad_s2``)
    rms_residual_nm : root mean square of fit minus data over the curve's points [Nm]
    max_residual_nm : largest absolute residual [Nm]

    Unpacks as ``c0, c1, c2 = fit``.
    """

    c0_nm: float
    c1_nm_per_rad_s: float
    c2_nm_per_rad_s2: float
    rms_residual_nm: float
    max_residual_nm: float

    def __post_init__(self) -> None:
        for name in ("c0_nm", "c1_nm_per_rad_s", "c2_nm_per_rad_s2", "rms_residual_nm", "max_residual_nm"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    def __iter__(self) -> Iterator[float]:
        return iter((self.c0_nm, self.c1_nm_per_rad_s, self.c2_nm_per_rad_s2))

    def torque_nm(self, speed_rad_s: np.ndarray | float) -> np.ndarray:
        """The fitted motoring torque at ``speed_rad_s`` [rad/s] [Nm] (negative)."""
        w = np.asarray(speed_rad_s, dtype=float)
        return -(self.c0_nm + w * (self.c1_nm_per_rad_s + self.c2_nm_per_rad_s2 * w))


def motoring_quadratic(speed_rad_s: Sequence[float] | np.ndarray, torque_nm: Sequence[float] | np.ndarray,
                       ) -> MotoringFit:
    """Least-squares fit of ``-(c0 + c1 w + c2 w^2)``, all ``c >= 0``, to a motoring torque curve.

    Parameters
    ----------
    speed_rad_s : (k,) engine speeds [rad/s], >= 0
    torque_nm : (k,) the motoring torques there [Nm], as the files write them (negative)

    Returns
    -------
    MotoringFit : the coefficients in the Powertrain's form and the fit's RMS and largest residual [Nm]

    Notes
    -----
    Nonnegative least squares (``scipy.optimize.nnls``) because the Powertrain stores motoring torque as three
    magnitudes that must each be >= 0; the columns are scaled by the largest speed first, for conditioning.
    """
    w = np.asarray(speed_rad_s, dtype=float).ravel()
    t = np.asarray(torque_nm, dtype=float).ravel()
    if w.size != t.size or w.size < 1:
        raise ValueError(f"speed_rad_s and torque_nm need the same nonzero length, got {w.size} and {t.size}")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(t))) or np.any(w < 0):
        raise ValueError("speed_rad_s must be finite and >= 0, torque_nm finite")
    scale = max(float(w.max()), 1.0)
    x = w / scale
    coef, _ = nnls(np.column_stack([np.ones_like(x), x, x * x]), -t)
    c0, c1, c2 = float(coef[0]), float(coef[1]) / scale, float(coef[2]) / scale**2
    resid = -(c0 + w * (c1 + c2 * w)) - t
    return MotoringFit(c0, c1, c2, float(np.sqrt(np.mean(resid**2))), float(np.max(np.abs(resid))))


def peak_efficiency(speed_rad_s: np.ndarray, torque_nm: np.ndarray, fuel_g_per_s: np.ndarray, mask: np.ndarray,
                    lower_heating_value_mj_per_kg: float) -> tuple[float, float, float]:
    """Best brake efficiency ``T w / (mdot LHV)`` over the cells in ``mask``: (efficiency, speed [rad/s], torque)."""
    if not lower_heating_value_mj_per_kg > 0:
        raise ValueError(f"lower_heating_value_mj_per_kg must be > 0, got {lower_heating_value_mj_per_kg!r}")
    power_w = speed_rad_s[:, None] * torque_nm[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        eff = np.where(mask & (fuel_g_per_s > 0),
                       power_w / (fuel_g_per_s * 1e-3 * lower_heating_value_mj_per_kg * 1e6), -np.inf)
    i, j = np.unravel_index(int(np.argmax(eff)), eff.shape)
    if not np.isfinite(eff[i, j]):
        raise ValueError("no fuelled cell lies in the envelope")
    return float(eff[i, j]), float(speed_rad_s[i]), float(torque_nm[j])
