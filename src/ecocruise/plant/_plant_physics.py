"""The plant's pure physics: road loads, torque-converter torques and shift lines, vectorized.

These are the laws of :mod:`ecocruise.plant` as functions of arrays, for analysis and tests (the cross-check
fits its road load to :func:`road_load_forces_n`); the integrator uses the scalar twins defined here
(:func:`_converter_scalar`, :func:`_interp_scalar`), which the tests check against the vectorized forms.
They hold no state, so they are kept apart from the time integration.
"""

from __future__ import annotations

from bisect import bisect_right

import numpy as np
from numpy.typing import ArrayLike

from ..model import TorqueConverter, VehicleParams

__all__ = [
    "converter_torques_nm",
    "road_load_forces_n",
    "shift_line_speed_mps",
]


def road_load_forces_n(v_mps: ArrayLike, grade: ArrayLike,
                       vehicle: VehicleParams) -> tuple[np.ndarray, ...]:
    """Road loads [N]: gravity, rolling, linear and aerodynamic, each positive when it opposes motion.

    Parameters
    ----------
    v_mps : speed [m/s]
    grade : road grade [rise/run]
    vehicle : coefficients; forces are ``Powertrain.mass_kg`` times the per-mass alphas

    Returns
    -------
    (gravity, rolling, linear, aero) in [N]

    Notes
    -----
    ``theta = atan(grade)``; ``F = m (alpha1 sin(theta), alpha2 cos(theta), alpha3 V, alpha4 V^2)``, which
    reduces to eq. 1's ``m (alpha1 phi + alpha2 + alpha3 V + alpha4 V^2)`` for small grades.
    """
    v = np.asarray(v_mps, dtype=float)
    g = np.asarray(grade, dtype=float)
    m = vehicle.powertrain.mass_kg
    inv = 1.0 / np.sqrt(1.0 + g * g)
    return (m * vehicle.alpha1 * g * inv, m * vehicle.alpha2 * inv, m * vehicle.alpha3 * v,
            m * vehicle.alpha4 * v * v)


def converter_torques_nm(omega_pump_rad_s: ArrayLike, omega_turbine_rad_s: ArrayLike,
                         converter: TorqueConverter) -> tuple[np.ndarray, np.ndarray]:
    """Pump and turbine torques [Nm] of the open torque converter.

    Parameters
    ----------
    omega_pump_rad_s : pump (engine) speed [rad/s], > 0
    omega_turbine_rad_s : turbine (transmission input) speed [rad/s], >= 0
    converter : converter parameters (a vehicle's ``Powertrain.converter``)

    Returns
    -------
    (pump torque, turbine torque) [Nm]; positive when the engine drives the turbine.

    Notes
    -----
    See :class:`TorqueConverter` for the K-factor, torque-ratio and fluid-coupling laws.
    """
    wp = np.asarray(omega_pump_rad_s, dtype=float)
    wt = np.asarray(omega_turbine_rad_s, dtype=float)
    k2 = converter.k_factor ** 2
    src = converter.coupling_speed_ratio
    trs = converter.stall_torque_ratio
    drive = wt <= wp
    with np.errstate(divide="ignore", invalid="ignore"):
        sr = np.where(drive, wt / wp, wp / wt)
    cap = np.where(sr <= src, 1.0, (1.0 - sr) / (1.0 - src))
    w_ref = np.where(drive, wp, wt)
    tp = np.where(drive, 1.0, -1.0) * w_ref * w_ref / k2 * cap
    tr = np.where(drive & (sr < src), trs + (1.0 - trs) * sr / src, 1.0)
    return tp, tr * tp


def shift_line_speed_mps(pedal: ArrayLike, light_mps: float, heavy_mps: float, pedal_light: float,
                         pedal_heavy: float) -> np.ndarray:
    """Speed [m/s] of a shift line at ``pedal`` [-]: linear between its light and heavy values."""
    f = np.clip((np.asarray(pedal, dtype=float) - pedal_light) / (pedal_heavy - pedal_light), 0.0, 1.0)
    return light_mps + (heavy_mps - light_mps) * f


def _converter_scalar(we: float, wt: float, inv_k2: float, trs: float,
                      src: float) -> tuple[float, float, float]:
    """Pump torque [Nm], its derivative with respect to pump speed [Nm s/rad] and torque ratio [-]."""
    if wt <= we:
        sr = wt / we
        if sr <= src:
            return we * we * inv_k2, 2.0 * we * inv_k2, trs + (1.0 - trs) * sr / src
        q = inv_k2 / (1.0 - src)
        return (we * we - we * wt) * q, (2.0 * we - wt) * q, 1.0
    sr = we / wt
    if sr <= src:
        return -wt * wt * inv_k2, 0.0, 1.0
    q = inv_k2 / (1.0 - src)
    return -(wt * wt - wt * we) * q, wt * q, 1.0


def _interp_scalar(x: float, xs: list[float], ys: list[float], slopes: list[float]) -> float:
    """``np.interp`` for one float (clamped at the ends) without numpy's per-call overhead."""
    j = bisect_right(xs, x)
    if j <= 0:
        return ys[0]
    if j >= len(xs):
        return ys[-1]
    return ys[j - 1] + slopes[j - 1] * (x - xs[j - 1])
