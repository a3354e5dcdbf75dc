"""Figures and the HTML report. Reads result objects only; computes nothing of its own.

Figures are drawn on :class:`matplotlib.figure.Figure` objects directly (no pyplot state), so they work
headless and in threads, and are written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ._atomic import atomic_path
from .road import Road

__all__ = ["save_figure", "plot_road", "write_csv", "simulation_columns", "plot_simulation", "plot_dp", "plot_inverse"]


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Save ``fig`` as PNG to ``path`` atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    return Path(path)


def plot_road(road: Road, path: str | os.PathLike[str]) -> Path:
    """Plot elevation [m] and grade [%] over distance [km] and save it as PNG."""
    fig = Figure(figsize=(9, 5), layout="constrained")
    ax_h, ax_g = fig.subplots(2, 1, sharex=True)
    s_km = road.positions_m / 1000.0
    ax_h.plot(s_km, road.elevation_m, color="tab:brown", lw=1.2)
    ax_h.fill_between(s_km, road.elevation_m, road.elevation_m.min(), color="tab:brown", alpha=0.15)
    ax_h.set_ylabel("elevation [m]")
    ax_h.set_title(f"road {road.name}: {road.length_m / 1000:.1f} km")
    ax_g.step(s_km[:-1], 100.0 * road.grade, where="post", color="tab:blue", lw=0.9)
    ax_g.axhline(0.0, color="0.5", lw=0.6)
    ax_g.set_ylabel("grade [%]")
    ax_g.set_xlabel("distance [km]")
    for ax in (ax_h, ax_g):
        ax.grid(alpha=0.3)
    lim = max(1.0, float(np.max(np.abs(100.0 * road.grade))) * 1.1)
    ax_g.set_ylim(-lim, lim)
    return save_figure(fig, path)


def write_csv(path: str | os.PathLike[str], columns: dict[str, np.ndarray]) -> Path:
    """Write equal-length 1-D arrays as CSV columns (header = the keys) atomically; shorter arrays pad with NaN."""
    n = max(len(v) for v in columns.values())
    data = np.full((n, len(columns)), np.nan)
    for j, v in enumerate(columns.values()):
        arr = np.asarray(v, dtype=float)
        data[: arr.size, j] = arr
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(columns), comments="", fmt="%.10g")
    return Path(path)


def simulation_columns(res) -> dict[str, np.ndarray]:  # noqa: ANN001 - a SimResult
    """The trajectory of a :class:`~ecocruise.simulate.SimResult` as named columns (grid points; segment values
    on the row of the segment's start)."""
    return {"position_m": res.position_m, "time_s": res.time_s, "v_mps": res.v_mps, "v_avg_mps": res.v_avg_mps,
            "gear": res.gear, "fuel_kg_cum": res.fuel_kg_cum, "torque_request_nm": res.torque_request_nm,
            "torque_delivered_nm": res.torque_delivered_nm, "engine_torque_nm": res.engine_torque_nm,
            "engine_speed_rad_s": res.engine_speed_rad_s, "fuel_rate_kg_h": res.fuel_rate_kg_h,
            "brake_force_n": res.brake_force_n, "gamma": res.gamma, "solve_ms": res.solve_ms}


def plot_simulation(results, path: str | os.PathLike[str], road: Road | None = None) -> Path:  # noqa: ANN001
    """Speed, average speed, torque and gear over distance for one or more SimResults (same road)."""
    results = list(results)
    fig = Figure(figsize=(10, 9), layout="constrained")
    axes = fig.subplots(4 + (road is not None), 1, sharex=True)
    i = 0
    if road is not None:
        axes[0].plot(road.positions_m / 1000, road.elevation_m, color="tab:brown")
        axes[0].set_ylabel("elevation [m]")
        i = 1
    ax_v, ax_va, ax_t, ax_g = axes[i:]
    for res in results:
        s = res.position_m / 1000
        ax_v.plot(s, res.v_mps, lw=1.0, label=res.controller)
        ax_va.plot(s[1:], res.v_avg_mps[1:], lw=1.0)
        ax_t.step(s[:-1], res.torque_request_nm, where="post", lw=0.8)
        ax_g.step(s, res.gear, where="post", lw=0.8)
    ref = results[0].v_ref_mps
    for ax in (ax_v, ax_va):
        ax.axhline(ref, color="0.4", lw=0.6, ls="--")
    ax_v.set_ylabel("speed [m/s]")
    ax_va.set_ylabel("average speed [m/s]")
    ax_t.set_ylabel("torque request [Nm]\n(6th-gear equiv.)")
    ax_g.set_ylabel("gear")
    ax_g.set_xlabel("distance [km]")
    ax_v.legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{results[0].road_name}, Vref = {ref:g} m/s")
    return save_figure(fig, path)


def plot_dp(sol, road: Road, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001 - a DPSolution
    """Elevation, speed, average speed and torque over distance of a DP solution."""
    fig = Figure(figsize=(10, 8), layout="constrained")
    ax_h, ax_v, ax_va, ax_t = fig.subplots(4, 1, sharex=True)
    s = sol.position_m / 1000
    ax_h.plot(road.positions_m / 1000, road.elevation_m, color="tab:brown")
    ax_h.set_ylabel("elevation [m]")
    ax_v.plot(s, sol.v_mps, color="tab:red", lw=1.0)
    ax_v.axhline(sol.v_ref_mps, color="0.4", lw=0.6, ls="--")
    ax_v.axhline(sol.bounds.v_min_mps, color="0.6", lw=0.6, ls=":")
    ax_v.axhline(sol.bounds.v_max_mps, color="0.6", lw=0.6, ls=":")
    ax_v.set_ylabel("speed [m/s]")
    ax_va.plot(s[1:], sol.v_avg_mps[1:], color="tab:red", lw=1.0)
    ax_va.axhline(sol.bounds.v_avg_target_mps, color="0.4", lw=0.6, ls="--")
    ax_va.set_ylabel("average speed [m/s]")
    ax_t.step(s[:-1], sol.torque_nm, where="post", color="tab:red", lw=0.8)
    ax_t.set_ylabel("engine torque [Nm]")
    ax_t.set_xlabel("distance [km]")
    ax_h.set_title(f"DP ({sol.method}) on {sol.road_name}: {sol.fuel_kg:.4f} kg, avg {sol.avg_speed_mps:.3f} m/s")
    for ax in (ax_h, ax_v, ax_va, ax_t):
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_inverse(inv, road: Road, path: str | os.PathLike[str], predicted: np.ndarray | None = None) -> Path:  # noqa: ANN001
    """Elevation and gamma(k) from inverse optimization (and optionally the tuner's prediction) over distance."""
    fig = Figure(figsize=(10, 6), layout="constrained")
    ax_h, ax_g = fig.subplots(2, 1, sharex=True)
    ax_h.plot(road.positions_m / 1000, road.elevation_m, color="tab:brown")
    ax_h.set_ylabel("elevation [m]")
    s = inv.position_m / 1000
    valid = inv.valid
    ax_g.plot(s[valid], inv.gamma[valid], lw=0.9, color="tab:blue", label="inverse optimization (actual)")
    if predicted is not None:
        ax_g.plot(s, predicted, lw=0.9, color="tab:orange", label="neural network (predicted)")
    ax_g.set_ylabel("gamma [-]")
    ax_g.set_xlabel("distance [km]")
    ax_g.legend(loc="best", fontsize=8)
    ax_h.set_title(f"{inv.road_name}, Vref = {inv.v_ref_mps:g} m/s")
    for ax in (ax_h, ax_g):
        ax.grid(alpha=0.3)
    return save_figure(fig, path)
