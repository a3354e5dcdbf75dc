"""The powertrain in every gear: tractive capability, the gear the shift schedule holds, and its fuel.

Every controller and the DP speak in the 6th-gear-equivalent (top-gear) torque ``T6`` of eq. 1: the wheel force
``F = T6 * i_top * i_fd * eta / r``. The plant delivers that force in whatever gear its schedule engages, with the
engine torque ``T6 * i_top / i_g`` at the engine speed ``omega_g = V * i_g * i_fd / r``. The functions here give
what that means for the force available (:func:`max_tractive_torque_6th_nm`), the gear
(:func:`gear_request_limits_6th_nm`, :func:`gear_for_force`) and the fuel (:func:`engine_fuel_rate_in_gear_kg_h`,
:func:`scheduled_fuel_rate_kg_h`); :func:`max_sustained_speed_mps` is the speed the powertrain holds on a grade.
They build on the vehicle model of :mod:`ecocruise.model` and know nothing of control.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._units import rpm_to_rad_s
from ._vehicle import (
    Powertrain,
    VehicleParams,
    engine_fuel_rate_kg_h,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
)

__all__ = [
    "DEFAULT_MAX_ENGINE_SPEED_FRACTION",
    "max_tractive_torque_6th_nm",
    "gear_request_limits_6th_nm",
    "gear_for_force",
    "engine_fuel_rate_in_gear_kg_h",
    "scheduled_fuel_rate_kg_h",
    "max_sustained_speed_mps",
]

#: Fraction of the rev limit a gear may run at [-]; the default of the plant's
#: ``ShiftSchedule.max_engine_speed_fraction`` (rev protection upshifts above it, a downshift never targets it).
DEFAULT_MAX_ENGINE_SPEED_FRACTION = 0.95


#: Full-load tables per powertrain (a frozen, hashable dataclass): the gear functions evaluate the curve for
#: many small arrays, and converting the table each time would cost more than the interpolation.
_FULL_LOAD_TABLES: dict[Powertrain, tuple[np.ndarray, np.ndarray]] = {}


def _full_load_table(pt: Powertrain) -> tuple[np.ndarray, np.ndarray]:
    """The full-load curve of ``pt`` as engine speeds [rad/s] and torques [Nm], the table of
    :func:`full_load_torque_nm`."""
    table = _FULL_LOAD_TABLES.get(pt)
    if table is None:
        if len(_FULL_LOAD_TABLES) > 64:
            _FULL_LOAD_TABLES.clear()
        table = (rpm_to_rad_s(np.asarray(pt.full_load_rpm)), np.asarray(pt.full_load_nm, dtype=float))
        _FULL_LOAD_TABLES[pt] = table
    return table


def _full_load(w: np.ndarray, pt: Powertrain) -> np.ndarray:
    """:func:`full_load_torque_nm` [Nm] at engine speeds ``w`` [rad/s], from the cached table."""
    w_tab, t_tab = _full_load_table(pt)
    return np.interp(w, w_tab, t_tab)


def _gear_speeds_rad_s(v: np.ndarray, pt: Powertrain) -> np.ndarray:
    """Locked engine speed of every gear, shape ``(n_gears,) + v.shape`` [rad/s]."""
    ratios = np.asarray(pt.gear_ratios, dtype=float).reshape((-1,) + (1,) * v.ndim)
    return v[None, ...] * ratios * pt.final_drive / pt.wheel_radius_m


def max_tractive_torque_6th_nm(v_mps: ArrayLike, params: VehicleParams,
                               max_engine_speed_fraction: float = DEFAULT_MAX_ENGINE_SPEED_FRACTION
                               ) -> np.ndarray:
    """Largest wheel force the powertrain delivers at speed ``v_mps``, as a 6th-gear-equivalent torque [Nm].

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    params : vehicle coefficients and powertrain
    max_engine_speed_fraction : a gear counts only while its engine speed is at most this fraction of
        ``Powertrain.max_speed_rad_s`` [-]; the default is the plant's
        ``ShiftSchedule.max_engine_speed_fraction`` (0.95), above which it upshifts

    Returns
    -------
    numpy.ndarray
        ``T6_max(V)`` [Nm], the shape of ``v_mps``.

    Notes
    -----
    ``T6_max(V) = max_g T_full(omega_g(V)) * i_g / i6`` over the gears whose locked engine speed
    ``omega_g = V i_g i_fd / r`` lies within ``[omega_idle, fraction * omega_max]``: the wheel force of full
    load in gear ``g``, ``T_full i_g i_fd eta / r``, written as the eq. 1 torque that gives the same force in
    6th (``T6 = F r / (i6 i_fd eta)``). Eq. 1 with ``Te = T6_max(V)`` is then the most the vehicle can
    accelerate or climb with a kickdown to the best gear; a fixed bound ``T6 <= 249.5`` Nm (the engine's
    peak torque in 6th) caps the force at about 1.57 kN whatever gear the transmission picks.

    * Below first gear's idle speed (``omega_1 < omega_idle``, under about 1.8 m/s for the Escape) the
      value is first gear's full load at idle speed, ``T_full(omega_idle) i_1 / i6``. The open torque
      converter would multiply the torque there (up to its stall ratio), so this is conservative: the plant
      can deliver more, never less.
    * Above the speed at which even 6th gear exceeds the speed fraction (about 92 m/s for the Escape) no gear
      is within limits; the value is then 6th gear's own full load ``T_full(omega_6)`` (the table's last
      value beyond its end), the floor the engine's rev limiter cuts into.

    The plant delivers this force only up to its own request path: it clips the engine torque request to the
    full load of the gear engaged and kicks down when the request exceeds it (see
    :func:`gear_for_force`).
    """
    if not 0 < max_engine_speed_fraction <= 1:
        raise ValueError(f"max_engine_speed_fraction must be in (0, 1], got {max_engine_speed_fraction}")
    v = np.asarray(v_mps, dtype=float)
    pt = params.powertrain
    w = _gear_speeds_rad_s(v, pt)
    ratios = np.asarray(pt.gear_ratios, dtype=float).reshape((-1,) + (1,) * v.ndim)
    force = _full_load(w, pt) * ratios / pt.gear_ratios[-1]
    within = (w >= pt.idle_speed_rad_s) & (w <= max_engine_speed_fraction * pt.max_speed_rad_s)
    best = np.where(within, force, -np.inf).max(axis=0)
    # Below first gear's idle speed: first gear at idle (the converter slips; its multiplication is ignored).
    first_at_idle = float(_full_load(pt.idle_speed_rad_s, pt)) * pt.gear_ratios[0] / pt.gear_ratios[-1]
    best = np.where(w[0] < pt.idle_speed_rad_s, np.maximum(best, first_at_idle), best)
    # No gear within limits at the top: 6th gear's own full load.
    return np.where(np.isfinite(best), best, force[-1])


def _request_limits_one_gear(v: np.ndarray, g: int, params: VehicleParams, sh) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Requests ``lo <= T6 <= hi`` [Nm] for which the schedule keeps gear ``g`` (1-based) at speed ``v``."""
    pt = params.powertrain
    i6 = pt.gear_ratios[-1]
    ig = pt.gear_ratios[g - 1]
    w = v * (ig * pt.final_drive / pt.wheel_radius_m)
    t_full = _full_load(np.maximum(w, pt.idle_speed_rad_s), pt)
    # Pedal = engine torque request / full load: T6 / q for T6 >= 0 and T6 eta^2 / q below, q = T_full i_g / i6
    # (on overrun the plant requests T6 eta^2 i6 / i_g, the driveline loss then being on the other side).
    q = t_full * (ig / i6)
    q_neg = q / pt.driveline_efficiency ** 2
    hi = sh.kickdown_pedal * q  # pedal <= kickdown_pedal (> 0)
    lo = None
    if g > 1:
        # At or above the downshift line of the pair (g-1, g) at the pedal p:
        # v >= L + (H - L) * clip((p - pl) / (ph - pl), 0, 1).
        light, heavy = sh.downshift_light_mps[g - 2], sh.downshift_heavy_mps[g - 2]
        pl, ph = sh.pedal_light, sh.pedal_heavy
        if heavy != light:
            p_edge = pl + (ph - pl) * (v - light) / (heavy - light)
        if heavy > light:  # the line rises with pedal: v >= line(p) <=> p <= p_edge
            p_edge = np.where(v >= heavy, np.inf, np.where(v < light, -np.inf, p_edge))
            hi = np.minimum(hi, p_edge * np.where(p_edge >= 0, q, q_neg))
        elif heavy < light:  # the line falls with pedal: v >= line(p) <=> p >= p_edge
            p_edge = np.where(v >= light, -np.inf, np.where(v < heavy, np.inf, p_edge))
            lo = p_edge * np.where(p_edge >= 0, q, q_neg)
        else:
            hi = np.where(v >= light, hi, -np.inf)
    # Rev protection: a gear above the speed fraction is never held (nor any lower gear, which spins faster).
    hi = np.where(w > sh.max_engine_speed_fraction * pt.max_speed_rad_s, -np.inf, hi)
    return (np.full_like(hi, -np.inf) if lo is None else lo), hi


def gear_request_limits_6th_nm(v_mps: ArrayLike, params: VehicleParams,
                               schedule=None, gear: int | None = None  # noqa: ANN001
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Range of 6th-gear-equivalent requests [Nm] for which the shift schedule keeps each gear at ``v_mps``.

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    params : vehicle coefficients and powertrain
    schedule : the plant's :class:`~ecocruise.plant.ShiftSchedule` (or any object with its attributes);
        None: the vehicle's, ``params.powertrain.shift``
    gear : only this gear (1-based); None: every gear

    Returns
    -------
    (lo, hi) : numpy.ndarray, each of shape ``(n_gears,) + v.shape`` (``v.shape`` for one ``gear``) [Nm]
        Gear ``g`` (row ``g - 1``) qualifies for the request ``T6`` iff ``lo <= T6 <= hi``; ``hi = -inf``
        where it never does (above the rev limit's speed fraction, or below its downshift line at any pedal).

    Notes
    -----
    The conditions of ``Plant._initial_gear``, written as bounds on ``T6`` (pedal = engine torque request
    over the full load at ``max(omega_g, omega_idle)``, the request ``T6 i6 / i_g``, or ``T6 eta^2 i6 / i_g``
    on overrun):

    * kickdown: pedal ``<= kickdown_pedal``, i.e. ``T6 <= kickdown_pedal * T_full * i_g / i6``;
    * downshift line (gears above 1st): ``V`` at or above the ``g -> g-1`` line at that pedal; the line is
      linear in pedal between ``pedal_light`` and ``pedal_heavy``, so this is one more bound on ``T6``;
    * rev limit: ``omega_g <= max_engine_speed_fraction * omega_max``.
    """
    sh = params.powertrain.shift if schedule is None else schedule
    v = np.asarray(v_mps, dtype=float)
    if gear is not None:
        if not 1 <= gear <= params.powertrain.n_gears:
            raise ValueError(f"gear must be in 1..{params.powertrain.n_gears}, got {gear!r}")
        return _request_limits_one_gear(v, gear, params, sh)
    pairs = [_request_limits_one_gear(v, g, params, sh) for g in range(1, params.powertrain.n_gears + 1)]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def gear_for_force(v_mps: ArrayLike, t6_nm: ArrayLike, params: VehicleParams,
                   schedule=None) -> np.ndarray:  # noqa: ANN001
    """Gear (1-based) the plant's shift schedule holds to deliver the request ``t6_nm`` at ``v_mps`` in steady state.

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    t6_nm : 6th-gear-equivalent torque request ``T6`` [Nm] (the wheel force ``T6 i6 i_fd eta / r``)
    params : vehicle coefficients and powertrain
    schedule : the plant's :class:`~ecocruise.plant.ShiftSchedule`; None: the vehicle's,
        ``params.powertrain.shift``

    Returns
    -------
    numpy.ndarray
        Integer gears, the broadcast shape of ``v_mps`` and ``t6_nm``.

    Notes
    -----
    The rule of ``Plant._initial_gear``, the gear a cruise in top gear ends up in when it holds ``T6``:
    the highest gear that delivers the request within the kickdown pedal (engine torque request
    ``T6 i6 / i_g`` at most ``kickdown_pedal`` times the full load at ``max(omega_g, omega_idle)``), whose
    engine speed is within ``max_engine_speed_fraction`` of the rev limit, and (above 1st) at or above its
    downshift line at that pedal (:func:`gear_request_limits_6th_nm`). When no gear qualifies (a request
    beyond :func:`max_tractive_torque_6th_nm`), the lowest gear within the rev limit, or top gear if none is.
    Hysteresis is the plant's: a vehicle already in a lower gear upshifts only once the next gear carries the
    request below ``upshift_max_pedal`` (0.9) and above its upshift line, so between the two it keeps the
    lower gear; this function gives the gear reached from above.
    """
    sh = params.powertrain.shift if schedule is None else schedule
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(t6_nm, dtype=float)
    v, t = np.broadcast_arrays(v, t)
    shape = v.shape
    v, t = v.ravel(), t.ravel()
    pt = params.powertrain
    n = pt.n_gears
    gear = np.zeros(v.size, dtype=np.int64)
    todo = np.arange(v.size)
    # Top gear first: at cruise it is nearly always the answer, and the lower gears are then never evaluated.
    for g in range(n, 0, -1):
        if todo.size == 0:
            break
        lo, hi = _request_limits_one_gear(v[todo], g, params, sh)
        tg = t[todo]
        ok = (tg >= lo) & (tg <= hi)
        gear[todo[ok]] = g
        todo = todo[~ok]
    if todo.size:
        w = _gear_speeds_rad_s(v[todo], pt)
        within = w <= sh.max_engine_speed_fraction * pt.max_speed_rad_s
        gear[todo] = np.where(within.any(axis=0), np.argmax(within, axis=0) + 1, n)
    gear = gear.reshape(shape)
    return gear


def engine_fuel_rate_in_gear_kg_h(v_mps: ArrayLike, t6_nm: ArrayLike, gear: ArrayLike,
                                  params: VehicleParams) -> np.ndarray:
    """Fuel rate [kg/h] of delivering the wheel force of ``t6_nm`` at ``v_mps`` in ``gear`` (1-based).

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    t6_nm : 6th-gear-equivalent torque request ``T6`` [Nm]
    gear : gear(s) 1..n_gears, broadcast against the other two
    params : vehicle coefficients and powertrain

    Returns
    -------
    numpy.ndarray
        :func:`engine_fuel_rate_kg_h` at the engine torque ``T6 i6 / i_g`` and the locked engine speed
        ``omega_g = V i_g i_fd / r`` [kg/h] (on overrun, ``T6 < 0``, the engine torque ``T6 eta^2 i6 / i_g``: the
        coast model's bridge, zero at or below the motoring torque).

    Notes
    -----
    Same wheel force in every gear (``T_e i_g = T6 i6``): a lower gear runs the engine faster at a lower
    torque. The converter is taken as locked; below the lock-up speed of the gear (or below idle) the plant's
    converter slips and the engine turns faster than ``omega_g``. In 6th gear this is eq. 2 at
    ``(V, T6)`` up to rounding (:func:`fuel_rate_kg_h`).
    """
    pt = params.powertrain
    g = np.asarray(gear)
    if not np.issubdtype(g.dtype, np.integer) or np.any((g < 1) | (g > pt.n_gears)):
        raise ValueError(f"gear must be integers in 1..{pt.n_gears}, got {gear!r}")
    ratios = np.asarray(pt.gear_ratios, dtype=float)[g - 1]
    w = np.asarray(v_mps, dtype=float) * ratios * pt.final_drive / pt.wheel_radius_m
    t6 = np.asarray(t6_nm, dtype=float)
    # On overrun the power flows from the wheels to the crank: the engine torque is T6 eta^2 i6 / i_g.
    eta = pt.driveline_efficiency
    te = np.where(t6 >= 0.0, t6, t6 * (eta * eta)) * pt.gear_ratios[-1] / ratios
    return engine_fuel_rate_kg_h(w, te, params)


def scheduled_fuel_rate_kg_h(v_mps: ArrayLike, t6_nm: ArrayLike, params: VehicleParams,
                             schedule=None) -> np.ndarray:  # noqa: ANN001
    """Fuel rate [kg/h] of the request ``t6_nm`` at ``v_mps`` in the gear the plant's schedule holds for it.

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    t6_nm : 6th-gear-equivalent torque request ``T6`` [Nm]
    params : vehicle coefficients and powertrain
    schedule : the plant's :class:`~ecocruise.plant.ShiftSchedule`; None: the vehicle's,
        ``params.powertrain.shift``

    Returns
    -------
    numpy.ndarray
        Where :func:`gear_for_force` gives top gear, exactly :func:`fuel_rate_kg_h` (eq. 2, bit for bit);
        elsewhere :func:`engine_fuel_rate_in_gear_kg_h` in the scheduled gear [kg/h].
    """
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(t6_nm, dtype=float)
    rate = np.array(fuel_rate_kg_h(v, t, params), dtype=float, copy=True)
    gear = gear_for_force(v, t, params, schedule)
    low = gear != params.powertrain.n_gears
    if low.any():
        vb, tb = np.broadcast_arrays(v, t)
        rate = np.broadcast_to(rate, low.shape).copy()
        rate[low] = engine_fuel_rate_in_gear_kg_h(vb[low], tb[low], gear[low], params)
    return rate


def max_sustained_speed_mps(params: VehicleParams, grade: float = 0.0,
                            v_hi_mps: float = 120.0) -> float:
    """Highest steady speed [m/s] the vehicle can hold on ``grade`` [rise/run] in any gear.

    The largest ``V`` with ``T6_max(V) >= Te_eq(V, grade)`` (:func:`max_tractive_torque_6th_nm`,
    :func:`equilibrium_torque_nm`), searched on a 0.01 m/s grid up to ``v_hi_mps``. A cruise set point above it
    cannot be held: it is refused as bad input.
    """
    v = np.arange(0.5, v_hi_mps, 0.01)
    ok = max_tractive_torque_6th_nm(v, params) >= equilibrium_torque_nm(v, grade, params)
    return float(v[ok].max()) if ok.any() else 0.0
