"""Figures and the HTML report. Reads result objects only; computes nothing of its own.

Figures are drawn on :class:`matplotlib.figure.Figure` objects directly (no pyplot state), so they work
headless and in threads, and are written atomically.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .._atomic import atomic_path, write_text_atomic
from .._json import jsonable
from ..model import Road, l_per_100km, mpg_us
from ._accounting import PLANT_FRONTIER_TOLERANCE_PCT

__all__ = ["save_figure", "plot_road", "write_csv", "simulation_columns", "plot_simulation", "plot_dp", "plot_inverse",
           "jsonable", "write_json", "write_table_csv", "plot_fuel_economy", "plot_trajectories", "plot_network",
           "reproduce_html", "write_reproduce_html", "vehicles_html", "write_vehicles_html"]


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
    """The trajectory of a :class:`~ecocruise.control.SimResult` as named columns (grid points; segment values
    on the row of the segment's start)."""
    return {"position_m": res.position_m, "time_s": res.time_s, "v_mps": res.v_mps, "v_avg_mps": res.v_avg_mps,
            "gear": res.gear, "fuel_kg_cum": res.fuel_kg_cum, "torque_request_nm": res.torque_request_nm,
            "torque_delivered_nm": res.torque_delivered_nm, "engine_torque_nm": res.engine_torque_nm,
            "engine_speed_rad_s": res.engine_speed_rad_s, "fuel_rate_kg_h": res.fuel_rate_kg_h,
            "brake_force_n": res.brake_force_n, "gamma": res.gamma, "solve_ms": res.solve_ms,
            **({} if res.gap_m is None else {"gap_m": res.gap_m, "lead_speed_mps": res.lead_speed_mps,
                                             "time_gap_s": res.gap_m / np.maximum(res.v_mps, 1e-9)}),
            **({} if res.speed_cap_mps is None else {"speed_cap_mps": res.speed_cap_mps})}


def plot_simulation(results, path: str | os.PathLike[str], road: Road | None = None) -> Path:  # noqa: ANN001
    """Speed, average speed, torque and gear over distance for one or more SimResults (same road); behind a
    lead also the gap and the time gap (with ``t_gap``, the minimum gap and the share of the distance below
    ``t_gap`` in the legend), and on a road with speed caps the cap and its allowance on the speed panel."""
    results = list(results)
    following = [r for r in results if r.gap_m is not None and r.following is not None]
    fig = Figure(figsize=(10, 9 + 3 * bool(following)), layout="constrained")
    axes = fig.subplots(4 + (road is not None) + 2 * bool(following), 1, sharex=True)
    i = 0
    if road is not None:
        axes[0].plot(road.positions_m / 1000, road.elevation_m, color="tab:brown")
        axes[0].set_ylabel("elevation [m]")
        i = 1
    ax_v, ax_va, ax_t, ax_g = axes[i:i + 4]
    for res in results:
        s = res.position_m / 1000
        ax_v.plot(s, res.v_mps, lw=1.0, label=res.controller)
        ax_va.plot(s[1:], res.v_avg_mps[1:], lw=1.0)
        ax_t.step(s[:-1], res.torque_request_nm, where="post", lw=0.8)
        ax_g.step(s, res.gear, where="post", lw=0.8)
    first = results[0]
    if first.speed_cap_mps is not None and np.any(np.isfinite(first.speed_cap_mps)):
        s = first.position_m / 1000
        cap = np.append(first.speed_cap_mps, first.speed_cap_mps[-1])
        ax_v.step(s, cap, where="post", color="k", lw=0.8, label="speed cap")
        if first.limits is not None:
            ax_v.step(s, cap + first.limits.allowance_mps, where="post", color="k", lw=0.6, ls=":",
                      label="cap + allowance")
    if following:
        ax_gap, ax_tg = axes[i + 4:]
        for res in following:
            s = res.position_m / 1000
            f = res.following
            ax_gap.plot(s, res.gap_m, lw=1.0, label=f"{res.controller}: min {f.min_gap_m:.1f} m")
            ax_tg.plot(s, res.gap_m / np.maximum(res.v_mps, 1e-9), lw=1.0,
                       label=f"{res.controller}: min {f.min_time_gap_s:.2f} s, "
                             f"{f.close_time_s:.0f} s ({100 * f.close_distance_share:.1f} % of the distance) "
                             "below t_gap")
        ax_tg.axhline(following[0].following.t_gap_s, color="0.4", lw=0.6, ls="--")
        ax_gap.set_ylabel(f"gap to {following[0].following.lead} [m]")
        ax_tg.set_ylabel("time gap [s]")
        ax_tg.set_ylim(0.0, max(4.0, 2.0 * following[0].following.t_gap_s))
        ax_gap.legend(loc="best", fontsize=8)
        ax_tg.legend(loc="best", fontsize=8)
        axes[-1].set_xlabel("distance [km]")
    ref = results[0].v_ref_mps
    for ax in (ax_v, ax_va):
        ax.axhline(ref, color="0.4", lw=0.6, ls="--")
    ax_v.set_ylabel("speed [m/s]")
    ax_va.set_ylabel("average speed [m/s]")
    ax_t.set_ylabel("torque request [Nm]\n(6th-gear equiv.)")
    ax_g.set_ylabel("gear")
    if not following:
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
    ax_t.set_ylabel("torque request [Nm]\n(6th-gear eq.)")
    ax_t.set_xlabel("distance [km]")
    ax_h.set_title(f"DP ({sol.method}) on {sol.road_name}: {sol.fuel_kg:.4f} kg, avg {sol.avg_speed_mps:.3f} m/s")
    for ax in (ax_h, ax_v, ax_va, ax_t):
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_inverse(inv, road: Road, path: str | os.PathLike[str], predicted: np.ndarray | None = None) -> Path:  # noqa: ANN001
    """Elevation and the weight from inverse optimization (and optionally the tuner's prediction) over distance:
    gamma(k) for the paper's LMPC, lambda(k) [kg/s] for the eco MPC (``inv.weight_name``)."""
    fig = Figure(figsize=(10, 6), layout="constrained")
    ax_h, ax_g = fig.subplots(2, 1, sharex=True)
    ax_h.plot(road.positions_m / 1000, road.elevation_m, color="tab:brown")
    ax_h.set_ylabel("elevation [m]")
    s = inv.position_m / 1000
    valid = inv.valid
    ax_g.plot(s[valid], np.asarray(inv.weight)[valid], lw=0.9, color="tab:blue", label="inverse optimization (actual)")
    if predicted is not None:
        ax_g.plot(s, predicted, lw=0.9, color="tab:orange", label="neural network (predicted)")
    ax_g.set_ylabel("lambda [kg/s]" if getattr(inv, "weight_name", "gamma") == "lambda_kg_s" else "gamma [-]")
    ax_g.set_xlabel("distance [km]")
    ax_g.legend(loc="best", fontsize=8)
    ax_h.set_title(f"{inv.road_name}, Vref = {inv.v_ref_mps:g} m/s")
    for ax in (ax_h, ax_g):
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


# ---------------------------------------------------------------------------------------------------
# reproduce: tables, figures and the HTML report
# ---------------------------------------------------------------------------------------------------

#: ``L/100 km = K / mpg`` (both are the same fuel per distance): K = 1e5 * US gallon [L] / mile [m].
_L100_TIMES_MPG = l_per_100km(1.0, 1000.0) * mpg_us(1.0, 1000.0)


def write_json(path: str | os.PathLike[str], obj: object) -> Path:
    """Write ``obj`` as strict, indented JSON (NaN -> null) atomically."""
    return write_text_atomic(path, json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")


def _csv_cell(value: object) -> object:
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, float | np.floating):
        f = float(value)
        return "" if not math.isfinite(f) else repr(f)
    return value


def write_table_csv(path: str | os.PathLike[str], rows: Iterable[dict[str, object]],
                    columns: Sequence[str]) -> Path:
    """Write rows (mappings) as a CSV table with the given columns, atomically.

    Missing and non-finite values are empty cells, booleans ``true``/``false``, floats in full precision.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(columns))
    for row in rows:
        w.writerow([_csv_cell(row.get(c)) for c in columns])
    return write_text_atomic(path, buf.getvalue())


#: Marker styles after the paper's Fig. 6 legend.
_STYLE = {
    "DP": {"marker": "+", "color": "tab:red", "s": 140, "linewidths": 2.0, "label": "DP (replayed on the plant)"},
    "PI": {"marker": "o", "color": "tab:red", "s": 55, "label": "PI cruise control"},
    "PT-MPC": {"marker": "s", "facecolors": "none", "edgecolors": "darkgreen", "s": 90, "linewidths": 1.8,
               "label": "PT-MPC (inverse-optimization gamma)"},
    "AT-MPC": {"marker": "s", "facecolors": "none", "edgecolors": "limegreen", "s": 150, "linewidths": 1.8,
               "label": "AT-MPC (network gamma)"},
    "lmpc": {"marker": "o", "facecolors": "none", "edgecolors": "tab:blue", "s": 45, "linewidths": 1.1,
             "label": "LMPC, fixed gamma"},
    "Eco-MPC": {"marker": "*", "color": "darkviolet", "s": 170, "label": "Eco-MPC (price of time, speed feedback)"},
    "PT-Eco-MPC": {"marker": "P", "color": "violet", "s": 110, "label": "PT-Eco-MPC"},
    "AT-Eco-MPC": {"marker": "X", "color": "purple", "s": 110, "label": "AT-Eco-MPC"},
    "eco_lmpc": {"marker": "d", "facecolors": "none", "edgecolors": "darkviolet", "s": 40, "linewidths": 1.0,
                 "label": "eco MPC, fixed lambda (no feedback)"},
}


def plot_fuel_economy(roads, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001 - RoadExperiments
    """The paper's main figure: elevation (top) and fuel economy vs average speed (bottom), one column per road.

    Economy from the kinetic-energy-corrected fuel, in US mpg on the left axis and L/100 km on the right: the
    DP frontier on the model (line) and replayed on the plant (dashed), the PI line (PI at several set points,
    dotted, fitted), the DP replay, AT-MPC, PT-MPC, each fixed-gamma LMPC (labelled with gamma) and PI.
    """
    roads = list(roads)
    n = len(roads)
    fig = Figure(figsize=(5.2 * n + 0.6, 7.2), layout="constrained")
    axes = fig.subplots(2, n, gridspec_kw={"height_ratios": [1.0, 2.6]}, squeeze=False)
    for j, ex in enumerate(roads):
        ax_h, ax = axes[0, j], axes[1, j]
        road = ex.road
        s_km = road.positions_m / 1000.0
        ax_h.plot(s_km, road.elevation_m, color="tab:brown", lw=1.0)
        ax_h.fill_between(s_km, road.elevation_m, road.elevation_m.min(), color="tab:brown", alpha=0.15)
        ax_h.axvspan(ex.evaluated.length_m / 1000.0, road.length_m / 1000.0, color="0.85", alpha=0.6, lw=0)
        ax_h.set_title(f"{road.name}, Vref = {ex.v_ref_mps:g} m/s")
        ax_h.set_xlabel("distance [km]")
        ax_h.set_ylabel("elevation [m]")
        ax_h.grid(alpha=0.3)
        dist = ex.evaluated.length_m
        fr = ex.frontier
        if fr is not None:
            order = np.argsort(fr.model_avg_speed_mps)
            fr_mpg = [mpg_us(float(x), dist) for x in np.maximum.accumulate(fr.model_fuel_ke_kg[order])]
            ax.plot(fr.model_avg_speed_mps[order], fr_mpg, "-", color="k", lw=1.3, marker=".", ms=5,
                    label="DP frontier (model)")
            ok = fr.plant_ok
            if ok.sum() >= 2:
                order = np.argsort(fr.plant_avg_speed_mps[ok])
                pl_mpg = [mpg_us(float(x), dist) for x in np.maximum.accumulate(fr.plant_fuel_ke_kg[ok][order])]
                ax.plot(fr.plant_avg_speed_mps[ok][order], pl_mpg, "--", color="0.35", lw=1.1,
                        label="DP frontier replayed on the plant")
        line = ex.pi_line
        if line is not None:
            lo, hi = line.speed_range_mps
            vv = np.linspace(lo, hi, 60)
            ax.plot(vv, [mpg_us(float(x) * dist / 1000.0, dist) for x in line.fuel_ke_kg_per_km_at(vv)], ":",
                    color="tab:orange", lw=1.2, label="PI line (PI at several set points, fit)")
            ax.scatter(line.avg_speed_mps, [mpg_us(float(x) * dist / 1000.0, dist) for x in line.fuel_ke_kg_per_km],
                       s=10, color="tab:orange", zorder=2)
        lmpc_done = False
        for run in ex.runs:
            m = run.metrics
            if m is None:
                continue
            key = run.kind if run.kind in ("lmpc", "eco_lmpc") else run.label
            if key not in _STYLE:
                continue
            style = dict(_STYLE[key])
            if run.kind == "eco_lmpc":
                if any(r.kind == "eco_lmpc" for r in ex.runs[:ex.runs.index(run)]):
                    style.pop("label")
            if run.kind == "lmpc":
                if lmpc_done:
                    style.pop("label")
                lmpc_done = True
                k = sum(1 for r in ex.lmpc_runs if r.gamma < run.gamma)
                # Alternate the labels above and below the points, so that neighbouring gammas do not overlap.
                ax.annotate(f"{run.gamma:.2g}", (m.avg_speed_mps, mpg_us(m.fuel_ke_kg, m.distance_m)),
                            textcoords="offset points", xytext=(4, 4 if k % 2 == 0 else -9), fontsize=6.5,
                            color="tab:blue")
            ax.scatter([m.avg_speed_mps], [mpg_us(m.fuel_ke_kg, m.distance_m)], zorder=3, **style)
        ax.axvline(ex.v_ref_mps, color="0.5", lw=0.7, ls="--")
        ax.set_xlabel("average speed [m/s]")
        ax.set_ylabel("fuel economy, KE-corrected [mpg]")
        sec = ax.secondary_yaxis("right", functions=(lambda x: _L100_TIMES_MPG / np.maximum(x, 1e-9),
                                                     lambda x: _L100_TIMES_MPG / np.maximum(x, 1e-9)))
        sec.set_ylabel("fuel consumption [L/100 km]")
        ax.grid(alpha=0.3)
    handles: dict[str, object] = {}
    for ax in axes[1]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=min(6, len(handles)),
               fontsize=8, frameon=False)
    fig.suptitle("Fuel economy versus average speed (metrics over each road minus its last "
                 f"{(roads[0].road.length_m - roads[0].evaluated.length_m) / 1000:g} km, grey)")
    return save_figure(fig, path)


_SAVING_SERIES = (("DP", "DP replay", "tab:red", "D"), ("best LMPC", "best fixed-gamma LMPC", "tab:blue", "o"),
                  ("PT-MPC", "PT-MPC", "darkorange", "^"), ("AT-MPC", "AT-MPC", "limegreen", "s"),
                  ("Eco-MPC", "Eco-MPC", "darkviolet", "*"), ("PT-Eco-MPC", "PT-Eco-MPC", "violet", "P"),
                  ("AT-Eco-MPC", "AT-Eco-MPC", "purple", "X"))


def plot_savings_vs_set_point(experiments, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001
    """Equal-speed saving against PI versus set point, one panel per road, one line per controller.

    The saving is ``100 * (1 - fuel_ke_per_km / PI_line(v_avg))``: against a PI that drove at the run's own
    average speed on the plant. The best fixed-gamma LMPC is the one with the largest such saving.
    """
    experiments = list(experiments)
    names = list(dict.fromkeys(ex.road.name for ex in experiments))
    fig = Figure(figsize=(4.6 * len(names) + 0.6, 4.2), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    for ax, name in zip(axes, names, strict=True):
        exs = sorted((ex for ex in experiments if ex.road.name == name), key=lambda ex: ex.v_ref_mps)
        for key, label, color, marker in _SAVING_SERIES:
            xs, ys = [], []
            for ex in exs:
                run = ex.best_lmpc if key == "best LMPC" else next((r for r in ex.runs if r.label == key), None)
                if run is not None and math.isfinite(run.saving_vs_pi_equal_speed_pct):
                    xs.append(ex.v_ref_mps)
                    ys.append(run.saving_vs_pi_equal_speed_pct)
            if xs:
                ax.plot(xs, ys, marker=marker, color=color, lw=1.2, ms=6, label=label)
        ax.axhline(0.0, color="0.4", lw=0.8)
        ax.set_title(name)
        ax.set_xlabel("set point [m/s]")
        ax.set_ylabel("saving vs PI at equal speed [%]")
        ax.grid(alpha=0.3)
    handles: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=4, fontsize=8,
               frameon=False)
    fig.suptitle("Equal-speed saving against the PI line (kinetic-energy-corrected fuel, on the plant)")
    return save_figure(fig, path)


def plot_trajectories(ex, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001 - a RoadExperiment
    """Speed, average speed, torque request and driveline mode over distance: DP, AT-MPC, the best fixed-gamma
    LMPC and the eco MPC.

    The torque is the 6th-gear-equivalent request. The bottom panel shows, per run, where the plant coasted in
    gear with the injection cut (engine braking) and where in neutral (the engine idling on fuel); the rest is
    driven fuelled (:mod:`ecocruise.model`).
    """
    fig = Figure(figsize=(10, 9.5), layout="constrained")
    ax_v, ax_va, ax_t, ax_m = fig.subplots(4, 1, sharex=True, height_ratios=(3, 2, 3, 1.6))
    chosen = [(r.label, r, color) for label, color in (("DP", "tab:red"), ("AT-MPC", "limegreen"),
                                                        ("Eco-MPC", "darkviolet"), ("AT-Eco-MPC", "purple"))
              for r in ex.runs if r.label == label]
    best = ex.best_lmpc
    if best is not None:
        chosen.insert(1, (f"best fixed LMPC by equal-speed saving, gamma = {best.gamma:.3g}", best, "tab:blue"))
    rows: list[str] = []
    for label, run, color in chosen:
        res = run.sim
        if res is None:
            continue
        s = res.position_m / 1000.0
        ax_v.plot(s, res.v_mps, lw=1.0, color=color, label=label)
        ax_va.plot(s[1:], res.v_avg_mps[1:], lw=1.0, color=color)
        ax_t.step(s[:-1], res.torque_request_nm, where="post", lw=0.8, color=color)
        y = len(rows)
        rows.append(label if len(label) < 24 else "best fixed LMPC")
        seg_t = np.diff(res.time_s)
        for share, mode_color in ((res.fuel_cut_s, "tab:blue"), (res.neutral_s, "tab:orange")):
            if share is None:
                continue
            on = np.flatnonzero(np.asarray(share) > 0.5 * seg_t)
            if on.size:
                ax_m.broken_barh([(s[i], s[i + 1] - s[i]) for i in on], (y - 0.4, 0.8), color=mode_color, lw=0)
    end_km = ex.evaluated.length_m / 1000.0
    for ax in (ax_v, ax_va, ax_t, ax_m):
        ax.axvline(end_km, color="0.5", lw=0.7, ls=":")
        ax.grid(alpha=0.3)
    for ax in (ax_v, ax_va):
        ax.axhline(ex.v_ref_mps, color="0.4", lw=0.6, ls="--")
    ax_v.set_ylabel("speed [m/s]")
    ax_va.set_ylabel("average speed [m/s]")
    ax_t.set_ylabel("torque request [Nm]\n(6th-gear eq.)")
    ax_m.set_yticks(range(len(rows)), rows, fontsize=7)
    ax_m.set_ylim(-0.6, max(len(rows), 1) - 0.4)
    ax_m.set_ylabel("mode")
    from matplotlib.patches import Patch

    ax_m.legend(handles=[Patch(color="tab:blue", label="in gear, injection cut (engine braking)"),
                         Patch(color="tab:orange", label="neutral (engine idling)")], loc="lower right",
                bbox_to_anchor=(1.0, 1.0), fontsize=7, ncol=2, frameon=False)
    ax_m.set_xlabel("distance [km] (dotted: end of the evaluated stretch)")
    ax_v.legend(loc="best", fontsize=8)
    ax_v.set_title(f"{ex.road.name}, Vref = {ex.v_ref_mps:g} m/s: " + ", ".join(label for label, _, _ in chosen))
    return save_figure(fig, path)


#: Axis label of each tuner target in fig. 4.
_TARGET_LABELS = {"gamma": "gamma [-]", "lambda_ratio": "lambda / lambda0(Vref) [-]"}


def plot_network(nets, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001 - NetworkOutcome(s)
    """Per network (one row each: the paper's gamma, the eco formulation's relative price of time): training
    and validation loss per epoch, and predicted vs actual target on the test set."""
    nets = (nets,) if hasattr(nets, "tuner") else tuple(nets)
    fig = Figure(figsize=(11, 4.2 * len(nets) + 0.4), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(nets), 2))
    for (ax_l, ax_p), net in zip(axes, nets, strict=True):
        _plot_one_network(ax_l, ax_p, net)
    return save_figure(fig, path)


def _plot_one_network(ax_l, ax_p, net) -> None:  # noqa: ANN001
    target = str(getattr(net.tuner, "target", "gamma"))
    what = _TARGET_LABELS.get(target, target)
    name = f"{getattr(net, 'formulation', 'paper')} formulation"
    rep = net.report
    if rep is not None and rep.train_loss.size:
        ep = np.arange(1, rep.train_loss.size + 1)
        ax_l.semilogy(ep, rep.train_loss, lw=1.2, label="training")
        ax_l.semilogy(ep, rep.val_loss, lw=1.2, label="validation")
        ax_l.axvline(rep.best_epoch, color="0.5", lw=0.7, ls="--", label=f"kept: epoch {rep.best_epoch}")
        ax_l.legend(loc="best", fontsize=8)
    else:
        ax_l.text(0.5, 0.5, "no training curves stored with this model", ha="center", va="center",
                  transform=ax_l.transAxes)
    ax_l.set_xlabel("epoch")
    ax_l.set_ylabel("MSE (Min-Max scaled) [-]")
    ax_l.set_title(f"{name}: loss per epoch")
    ax_l.grid(alpha=0.3, which="both")
    if net.test_actual is not None and net.test_predicted is not None and net.test_actual.size:
        a, p = np.asarray(net.test_actual, dtype=float), np.asarray(net.test_predicted, dtype=float)
        # Log axes: gamma spans decades with its bulk near the bottom, the price ratio is a factor around 1.
        # gamma = 0 (its bound is active in many windows) has no place on a log axis: it is drawn at the floor.
        pos = np.concatenate([a[a > 0], p[p > 0]])
        floor = float(pos.min()) / 2.0 if pos.size else 1e-6
        hi = float(max(a.max(), p.max(), floor * 4.0)) * 1.1
        lo = floor if target == "gamma" else float(min(a.min(), p.min())) / 1.05
        n_zero = int(np.sum((a <= 0) | (p <= 0)))
        ax_p.scatter(np.maximum(a, lo), np.maximum(p, lo), s=4, alpha=0.35, color="tab:blue", lw=0,
                     label=f"test rows ({n_zero} with a zero drawn at the floor)" if n_zero else "test rows")
        ax_p.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="predicted = actual")
        ax_p.set_xscale("log")
        ax_p.set_yscale("log")
        ax_p.set_xlim(lo, hi)
        ax_p.set_ylim(lo, hi)
        ax_p.legend(loc="upper left", fontsize=8)
        m = net.tuner.metrics
        title = f"{name}: test set ({a.size} rows)"
        ax_p.set_title(title if m is None else f"{title}: MSE {m.mse_scaled:.3g} / MAE {m.mae_scaled:.3g} scaled")
    else:
        ax_p.text(0.5, 0.5, "test rows not available (model stored without its dataset)", ha="center",
                  va="center", transform=ax_p.transAxes)
        ax_p.set_title(f"{name}: test set")
    ax_p.set_xlabel(f"{what} from inverse optimization (actual)")
    ax_p.set_ylabel(f"{what} from the network (predicted)")
    ax_p.grid(alpha=0.3, which="both")


__all__ += ["plot_vehicle_map"]

#: BSFC contour levels of :func:`plot_vehicle_map` [g/kWh]: the filled bands stop here, higher values are clipped
#: into the top band (near zero load the BSFC diverges and would swamp the scale).
_BSFC_MAX_G_PER_KWH = 600.0


def plot_vehicle_map(params, path: str | os.PathLike[str],  # noqa: ANN001 - a VehicleParams
                     speeds_mps: Sequence[float] = (20.0, 25.0, 30.0)) -> Path:
    """The engine map of a vehicle: BSFC contours, full-load and motoring curves, the cruise line, as PNG.

    Parameters
    ----------
    params : the vehicle (:class:`~ecocruise.model.VehicleParams`), with either fuel map
    path : the PNG to write (atomically)
    speeds_mps : cruise speeds [m/s] marked and labelled on the top-gear cruise line

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    Over engine speed [rpm] (idle to the rev limit) and engine torque [Nm] (5 % of peak to full load):
    filled contours of the brake-specific fuel consumption ``BSFC = mdot / (T omega)`` [g/kWh] of
    :func:`~ecocruise.model.engine_fuel_rate_kg_h`, from the map's best value up to 600 g/kWh (above it
    clipped); the full-load curve and, below zero, the motoring curve (fuel cut, no BSFC; the axis stops at half
    the peak torque below zero); the best-efficiency line (the torque of least BSFC at each speed, dashed); and
    the top-gear cruise on the flat from 15 to 35 m/s (equilibrium torque at the locked top-gear engine speed),
    its ``speeds_mps`` labelled with the steady-cruise economy
    (:func:`~ecocruise.model.steady_cruise_economy`, in the scheduled gear, which is noted where it is not
    top gear).
    """
    # Imported here: the rest of the module reads result objects only, this one figure evaluates the model.
    from ..model import (
        engine_fuel_rate_kg_h,
        engine_speed_rad_s,
        equilibrium_torque_nm,
        full_load_torque_nm,
        motoring_torque_nm,
        peak_brake_efficiency,
        steady_cruise_economy,
    )

    pt = params.powertrain
    rad_to_rpm = 30.0 / math.pi
    w = np.linspace(pt.idle_speed_rad_s, pt.max_speed_rad_s, 161)
    t_full = full_load_torque_nm(w, params)
    # Each speed's torques run from 5 % of peak to its own full load, so the filled map ends on the full-load
    # curve rather than in a ragged edge of a masked rectangle. Fine in torque: the best-efficiency line is the
    # grid's argmin, and a coarse grid draws it as steps.
    t_min = 0.05 * pt.peak_torque_nm
    frac = np.linspace(0.0, 1.0, 321)
    ww = np.repeat(w[:, None], frac.size, axis=1)
    tt = t_min + np.maximum(t_full - t_min, 0.0)[:, None] * frac[None, :]
    rate_kg_h = engine_fuel_rate_kg_h(ww, tt, params)
    feasible = (tt <= t_full[:, None]) & (rate_kg_h > 0)
    # BSFC [g/kWh] = mdot [g/s] / P [kW] = 1e6 mdot [kg/h] / (T omega [W]).
    with np.errstate(divide="ignore", invalid="ignore"):
        bsfc = np.where(feasible, 1e6 * rate_kg_h / (tt * ww), np.nan)
    best = float(np.nanmin(bsfc))
    step = 10.0 if _BSFC_MAX_G_PER_KWH - 10.0 * math.floor(best / 10.0) <= 250.0 else 20.0
    lo = step * math.floor(best / step)
    levels = lo + step * np.arange(max(5, math.ceil((_BSFC_MAX_G_PER_KWH - lo) / step)) + 1)
    hi = float(levels[-1])

    fig = Figure(figsize=(9.5, 6.2), layout="constrained")
    ax = fig.subplots()
    rpm = w * rad_to_rpm
    # Above the top level the colour of extend="max", so the band next to the zero-load edge stays filled.
    shown = np.ma.masked_invalid(bsfc)
    cs = ax.contourf(ww * rad_to_rpm, tt, shown, levels=levels, cmap="viridis_r", extend="max")
    lines = ax.contour(ww * rad_to_rpm, tt, shown, levels=levels[::2 if levels.size <= 30 else 4], colors="k",
                       linewidths=0.4, alpha=0.6)
    ax.clabel(lines, fmt="%.0f", fontsize=6.5)
    fig.colorbar(cs, ax=ax, label=f"BSFC [g/kWh] (clipped at {hi:.0f})")
    t_mot = motoring_torque_nm(w, params)
    ax.plot(rpm, t_full, color="k", lw=1.8, label="full load")
    ax.plot(rpm, t_mot, color="tab:gray", lw=1.5, label="motoring (fuel cut)")
    ax.axhline(0.0, color="0.4", lw=0.6)
    # The torque of least BSFC at each speed, within full load (the grid's argmin; NaN is never the least).
    has = np.any(np.isfinite(bsfc), axis=1)
    j_best = np.argmin(np.where(np.isfinite(bsfc), bsfc, np.inf), axis=1)
    ax.plot(rpm[has], tt[has, j_best[has]], "--", color="tab:red", lw=1.4, label="best efficiency (least BSFC)")
    v_line = np.linspace(15.0, 35.0, 81)
    w_line = engine_speed_rad_s(v_line, params)
    t_line = equilibrium_torque_nm(v_line, 0.0, params)
    ok = (w_line >= pt.idle_speed_rad_s) & (w_line <= pt.max_speed_rad_s)
    ax.plot(w_line[ok] * rad_to_rpm, t_line[ok], color="tab:orange", lw=2.0,
            label="top-gear cruise on the flat, 15-35 m/s")
    if len(speeds_mps):
        top = pt.n_gears
        for c in steady_cruise_economy(params, speeds_mps):
            x = float(engine_speed_rad_s(c.speed_mps, params)) * rad_to_rpm
            y = float(equilibrium_torque_nm(c.speed_mps, 0.0, params))
            ax.plot([x], [y], "o", color="tab:orange", mec="k", ms=6, zorder=4)
            text = f"{c.speed_mps:g} m/s: {c.mpg:.1f} mpg" + ("" if c.gear == top else f" (in gear {c.gear})")
            ax.annotate(text, (x, y), textcoords="offset points", xytext=(6, -12), fontsize=8,
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.75})
    # Down to the motoring curve, but at most half the peak torque below zero: a strong motoring curve at high
    # speed would otherwise squash the fuelled map, which is what the figure is about.
    y_lo = max(1.15 * float(np.min(t_mot)), -0.5 * pt.peak_torque_nm)
    ax.set_ylim(min(y_lo, -10.0), 1.08 * pt.peak_torque_nm)
    ax.set_xlim(rpm[0], rpm[-1])
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("engine torque [Nm]")
    ax.grid(alpha=0.25)
    fig.legend(loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    ax.set_title(f"{params.name}: {params.fuel_map.kind} fuel map, peak brake efficiency "
                 f"{100.0 * peak_brake_efficiency(params):.1f} %")
    return save_figure(fig, path)


def _png_data_uri(path: str | os.PathLike[str]) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _num(value: object, fmt: str) -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, float | np.floating):
        return "&ndash;" if not math.isfinite(float(value)) else format(float(value), fmt)
    return html.escape(str(value))


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1400px;
padding:0 1em;color:#222;overflow-wrap:break-word}
.tw{overflow-x:auto;max-width:100%;max-height:85vh;margin:0.6em 0 1.4em}
table{border-collapse:separate;border-spacing:0;font-size:0.82em;border-top:1px solid #ccc;border-left:1px solid #ccc}
th,td{border-right:1px solid #ccc;border-bottom:1px solid #ccc;padding:0.25em 0.45em;text-align:right;
vertical-align:top;font-variant-numeric:tabular-nums}
th{background:#f2f2f2}
thead th{position:sticky;top:0;z-index:1;background:#e6e6e6;vertical-align:bottom;box-shadow:0 1px 0 #bbb}
td.l,th.l{text-align:left} td:not(.l){white-space:nowrap}
.held{background:#d9f2d9;font-weight:600;text-align:center} .not{background:#f8d7d7;font-weight:600;text-align:center}
.na{background:#eee;text-align:center} .flag{background:#fde2c8;font-weight:600;text-align:left}
img{max-width:100%;height:auto;border:1px solid #ddd;margin:0.3em 0 1.2em}
code{background:#f4f4f4;padding:0 0.2em} .small{font-size:0.85em;color:#555}
"""
# A table goes inside a scroll box of its own (overflow-x, so the page never scrolls sideways; max-height, so the
# sticky header also sticks in a long table); its header row in <thead>, its rows in <tbody>.
_TABLE_OPEN = "<div class='tw' style='overflow-x:auto'><table{attrs}>"
_TABLE_CLOSE = "</tbody></table></div>"


def _table_open(head: str = "", attrs: str = "") -> str:
    """Open a table: ``head`` is its header row's cells (``<th>``...), put in a sticky ``<thead>``."""
    return _TABLE_OPEN.format(attrs=attrs) + (f"<thead><tr>{head}</tr></thead>" if head else "") + "<tbody>"


def reproduce_html(result, figures: dict[str, str] | None = None) -> str:  # noqa: ANN001 - a ReproduceResult
    """One self-contained HTML page: claims, figures (inlined PNG), results, network, settings, timings.

    ``figures`` maps the figure keys of ``result.files`` to where the PNGs are now (default ``result.files``;
    ``reproduce`` passes its staging folder's).
    """
    e = html.escape
    settings = result.settings()
    f = dict(result.files) if figures is None else figures
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>ecocruise reproduce{' (quick)' if result.config.quick else ''}</title>",
             f"<style>{_CSS}</style></head><body>",
             f"<h1>AT-MPC paper, reproduced{' &mdash; quick run' if result.config.quick else ''}</h1>",
             _vehicle_line_html(result.config.vehicle),
             f"<p class='small'>ecocruise {e(str(settings['ecocruise_version']))}; "
             f"{len(result.roads)} road and set-point cases; total {result.timings_s.get('total_s', math.nan):.0f} s. "
             "Metrics cover each road up to its end minus "
             f"{result.config.eval_margin_m / 1000:g} km. Every fuel figure that is compared is kinetic-energy "
             "corrected (<code>fuel_ke</code>: the stored kinetic energy gained over the stretch is credited at "
             "the marginal fuel per wheel joule in steady cruise at Vref). Savings are against the <em>PI "
             "line</em> (PI at several set points on the same road, fitted) at each run's own average speed; "
             "gaps are to the <em>plant frontier</em> (the DP optima of the stretch, terminal speed at least "
             "Vref, replayed on the plant) at the run's own average speed (extrapolated linearly from the two "
             "nearest points and marked *). The claims use each road's own set point.</p>"]
    if result.config.pi_brake_offset_mps > 0:
        parts.append("<p class='small'>Every PI run has a downhill speed control, as a truck's cruise control does: "
                     "below Vref + "
                     f"{result.config.pi_brake_offset_mps * 3.6:.3g} km/h it brakes by the engine alone (in gear "
                     "with the fuel cut), above it the brakes hold that speed.</p>")
    parts.append("<h2>The paper's claims</h2>" + _table_open(
        "<th class='l'>claim (paper)</th><th class='l'>criterion</th><th class='l'>measured</th><th>verdict</th>",
        " id='claims'"))
    for c in result.claims:
        cls, word = (("na", "not decided by a quick run") if c.not_decided else ("na", "n/a") if c.held is None
                     else (("held", "held") if c.held else ("not", "not held")))
        parts.append(f"<tr><td class='l'>{e(c.paper)}</td><td class='l'>{e(c.criterion)}</td>"
                     f"<td class='l'>{e(c.measured)}"
                     + (f"<br><b>Not decided:</b> {e(c.not_decided)}" if c.not_decided else
                        f"<br><b>Decided by:</b> {e(c.decided_by)}" if c.decided_by else "")
                     + f"</td><td class='{cls}'>{word}</td></tr>")
    parts.append(_TABLE_CLOSE)
    figs = [("fig_fuel_economy", "Fig. 1 &mdash; fuel economy versus average speed (paper Fig. 6)"),
            ("fig_trajectories", "Fig. 2 &mdash; speed, average speed, torque request and driveline mode (in-gear "
                                 "cut, neutral) along the road (paper Fig. 5)"),
            ("fig_gamma", "Fig. 3 &mdash; elevation and gamma: inverse optimization vs network (paper Fig. 4)"),
            ("fig_network", "Fig. 4 &mdash; network training and test predictions (paper Fig. 3)"),
            ("fig_savings", "Fig. 5 &mdash; equal-speed saving against PI versus set point")]
    parts.append(f"<h2>{figs[0][1]}</h2><img alt='fuel economy' src='{_png_data_uri(f[figs[0][0]])}'>")
    parts.append("<h2>Results</h2>" + _table_open(
                 "<th class='l'>road</th><th>Vref [m/s]</th><th class='l'>controller</th><th>avg speed [m/s]</th>"
                 "<th>fuel [kg]</th><th>fuel, KE-corrected [kg]</th><th>mpg (KE)</th>"
                 "<th>saving vs PI at equal speed [%]</th><th>gap to plant frontier [%]</th>"
                 "<th>gap to model frontier [%]</th><th>saving vs PI as run, raw [%]</th>"
                 "<th>gear shifts</th><th>in-gear cut [s / km]</th><th>neutral [s / km]</th>"
                 "<th>mode switches [1/km]</th><th>brake energy [kJ]</th><th>QP solve median / p99 [ms]</th>"
                 "<th>step median [ms]</th><th>solver fallbacks</th>"))
    for row in result.rows():
        star = "*" if row["gap_extrapolated"] else ""
        pstar = "*" if row["pi_line_extrapolated"] else ""
        err = f" <span class='small'>({e(str(row['error']))})</span>" if row["error"] else ""
        parts.append(
            f"<tr><td class='l'>{e(str(row['road']))}</td><td>{_num(row['v_ref_mps'], 'g')}</td>"
            f"<td class='l'>{e(str(row['controller']))}{err}</td>"
            f"<td>{_num(row['avg_speed_mps'], '.3f')}</td><td>{_num(row['fuel_kg'], '.4f')}</td>"
            f"<td>{_num(row['fuel_ke_kg'], '.4f')}</td><td>{_num(row['mpg_ke'], '.2f')}</td>"
            f"<td>{_num(row['saving_vs_pi_equal_speed_pct'], '+.2f')}{pstar}</td>"
            f"<td>{_num(row['gap_to_plant_frontier_pct'], '+.2f')}{star}</td>"
            f"<td>{_num(row['gap_to_dp_frontier_pct'], '+.2f')}</td>"
            f"<td>{_num(row['saving_vs_pi_pct'], '+.2f')}</td><td>{_num(row['gear_shifts'], 'd')}</td>"
            f"<td>{_num(row['fuel_cut_time_s'], '.0f')} / {_num(_km(row, 'cut_distance_m'), '.2f')}</td>"
            f"<td>{_num(row['neutral_time_s'], '.0f')} / {_num(_km(row, 'neutral_distance_m'), '.2f')}</td>"
            f"<td>{_num(row['mode_switches_per_km'], '.2f')}</td>"
            f"<td>{_num(_kj(row['brake_energy_j']), '.1f')}</td>"
            f"<td>{_num(row['solve_ms_median'], '.3f')} / {_num(row['solve_ms_p99'], '.3f')}</td>"
            f"<td>{_num(row['step_ms_median'], '.3f')}</td><td>{_num(row['solver_fallbacks'], 'd')}</td></tr>")
    parts.append(_TABLE_CLOSE)
    parts.append(f"<h2>{figs[4][1]}</h2><img alt='savings' src='{_png_data_uri(f[figs[4][0]])}'>")
    if result.traffic is not None:
        from ._traffic_grid import traffic_html

        fig = f.get("fig_traffic")
        parts.append(traffic_html(result.traffic, _png_data_uri(fig) if fig and os.path.exists(fig) else None))
    parts.append(_fairness_html(result))
    if result.crosschecks:
        parts.append(_crosscheck_html(result))
    parts.append("<h3>DP frontier per road (model and plant, KE-corrected)</h3>" + _table_open(
                 "<th class='l'>road</th><th>Vref</th>"
                 "<th>target [m/s]</th><th>model avg speed [m/s]</th><th>model fuel_ke [kg]</th>"
                 "<th>plant avg speed [m/s]</th><th>plant fuel_ke [kg]</th><th>plant vs model [%]</th>"
                 "<th>plant end speed [m/s]</th>"))
    for ex in result.roads:
        for p in ex.frontier_points():
            parts.append(f"<tr><td class='l'>{e(ex.road.name)}</td><td>{ex.v_ref_mps:g}</td>"
                         f"<td>{p['target_avg_speed_mps']:.3f}</td><td>{p['avg_speed_mps']:.3f}</td>"
                         f"<td>{p['fuel_ke_kg']:.4f}</td><td>{_num(p['plant_avg_speed_mps'], '.3f')}</td>"
                         f"<td>{_num(p['plant_fuel_ke_kg'], '.4f')}</td>"
                         f"<td>{_num(p['plant_vs_model_pct'], '+.3f')}</td>"
                         f"<td>{_num(p['plant_v_end_mps'], '.2f')}</td></tr>")
    parts.append(_TABLE_CLOSE)
    parts.append("<h3>PI line per road</h3>" + _table_open(
                 "<th class='l'>road</th><th>Vref</th><th class='l'>PI set points [m/s]</th><th class='l'>fit</th>"
                 "<th>residual RMS / max [%]</th><th class='l'>monotone</th>"))
    for ex in result.roads:
        line = ex.pi_line
        if line is None:
            parts.append(f"<tr><td class='l'>{e(ex.road.name)}</td><td>{ex.v_ref_mps:g}</td>"
                         "<td class='l' colspan='4'>too few PI runs finished</td></tr>")
            continue
        parts.append(f"<tr><td class='l'>{e(ex.road.name)}</td><td>{ex.v_ref_mps:g}</td>"
                     f"<td class='l'>{', '.join(f'{x:g}' for x in line.set_points_mps)}</td>"
                     f"<td class='l'>degree {line.coefficients.size - 1} in average speed</td>"
                     f"<td>{line.residual_rms_pct:.3f} / {line.residual_max_pct:.3f}</td>"
                     f"<td class='l'>{'yes' if line.is_monotone() else 'NO'}</td></tr>")
    parts.append(_TABLE_CLOSE)
    for key, title in figs[1:4]:
        parts.append(f"<h2>{title}</h2><img alt='{e(key)}' src='{_png_data_uri(f[key])}'>")
    for form, net in result.networks.items():
        parts.append(f"<h2>Network ({e(form)} formulation)</h2>" + _table_open())
        for k, v in net.summary().items():
            if isinstance(v, dict):
                v = ", ".join(f"{a}: {b}" for a, b in v.items())
            parts.append(f"<tr><th class='l'>{e(k)}</th><td class='l'>{e(str(jsonable(v)))}</td></tr>")
        parts.append(_TABLE_CLOSE)
    parts.append("<h2>Settings</h2>" + _table_open())
    for k, v in settings.items():
        parts.append(f"<tr><th class='l'>{e(k)}</th><td class='l'>{e(json.dumps(jsonable(v)))}</td></tr>")
    for ex in result.roads:
        parts.append(f"<tr><th class='l'>road {e(ex.key)}</th><td class='l'>{e(ex.road.source)}; "
                     f"{ex.road.length_m / 1000:.2f} km driven, {ex.evaluated.length_m / 1000:.2f} km evaluated, "
                     f"Vref {ex.v_ref_mps:g} m/s; gammas {', '.join(f'{g:.3g}' for g in ex.gammas)}</td></tr>")
    parts.append(_TABLE_CLOSE + "<h2>Timings [s]</h2>" + _table_open())
    for k, v in result.timings_s.items():
        parts.append(f"<tr><th class='l'>{e(k)}</th><td>{v:.1f}</td></tr>")
    for ex in result.roads:
        parts.append(f"<tr><th class='l'>{e(ex.key)}</th><td class='l'>"
                     + ", ".join(f"{e(k)} {v:.1f}" for k, v in ex.timings_s.items()) + "</td></tr>")
    parts.append(_TABLE_CLOSE)
    warned = [(ex.key, w) for ex in result.roads for w in ex.warnings]
    if warned:
        parts.append("<h2>Warnings</h2><ul>" + "".join(f"<li>{e(n)}: {e(w)}</li>" for n, w in warned) + "</ul>")
    parts.append("<h2>Files</h2><ul>" + "".join(f"<li><code>{e(Path(p).name)}</code></li>"
                                                for p in result.files.values())
                 + "</ul></body></html>")
    return "\n".join(parts) + "\n"


def _fairness_html(result) -> str:  # noqa: ANN001 - a ReproduceResult
    """The "Is the comparison fair?" section: per run what the corrections did, and the runs to investigate."""
    e = html.escape
    parts = ["<h2>Is the comparison fair?</h2><p class='small'>Per run: where it ends (a run that ends faster "
             "than it started has fuel stored as kinetic energy, credited in <code>fuel_ke</code>), how large that "
             "correction is, how far its average speed is from PI's at the same set point (the equal-speed "
             "saving removes that difference along the PI line; * marks a speed outside the PI line's range, "
             "an extrapolation) and its gap to the plant frontier. A run more than "
             f"{PLANT_FRONTIER_TOLERANCE_PCT:g} % below the plant frontier cannot be right (the frontier is the "
             "optimum of the same vehicle) and is flagged for investigation.</p>",
             _table_open("<th class='l'>road</th><th>Vref</th><th class='l'>controller</th><th>end speed [m/s]</th>"
                         "<th>KE correction [g]</th><th>KE correction [%]</th><th>avg speed &minus; PI's [m/s]</th>"
                         "<th>gap to plant frontier [%]</th><th class='l'>flag</th>")]
    flagged = []
    for row in result.rows():
        fuel, corr = row["fuel_kg"], row["ke_correction_kg"]
        pct = 100.0 * corr / fuel if isinstance(fuel, float) and math.isfinite(fuel) and fuel > 0 else math.nan
        below = bool(row["below_plant_frontier"])
        if below:
            flagged.append(f"{row['road']}@{row['v_ref_mps']:g} {row['controller']}")
        flag = "below the plant frontier: investigate" if below else ""
        pstar = "*" if row["pi_line_extrapolated"] else ""
        parts.append(f"<tr><td class='l'>{e(str(row['road']))}</td><td>{_num(row['v_ref_mps'], 'g')}</td>"
                     f"<td class='l'>{e(str(row['controller']))}</td><td>{_num(row['v_end_mps'], '.2f')}</td>"
                     f"<td>{_num(1000.0 * corr if isinstance(corr, float) else corr, '+.1f')}</td>"
                     f"<td>{_num(pct, '+.2f')}</td><td>{_num(row['avg_speed_diff_to_pi_mps'], '+.3f')}{pstar}</td>"
                     f"<td>{_num(row['gap_to_plant_frontier_pct'], '+.2f')}</td>"
                     f"<td class='{'flag' if below else 'l'}'>{flag}</td></tr>")
    parts.append(_TABLE_CLOSE)
    if flagged:
        parts.insert(1, "<p class='flag'>Runs below the plant frontier (to investigate): " + e(", ".join(flagged))
                     + "</p>")
    return "\n".join(parts)


def _km(row: dict, key: str) -> float:
    """``row[key]`` [m] in km (nan where the run failed)."""
    value = row.get(key, math.nan)
    return value / 1000.0 if isinstance(value, float) else math.nan


def _kj(value: object) -> float:
    """An energy [J] in kJ (nan where the run failed)."""
    return value / 1000.0 if isinstance(value, float) else math.nan


def _crosscheck_html(result) -> str:  # noqa: ANN001 - a ReproduceResult
    """The FASTSim cross-check section: each run's saving under both fuel models, and their rank agreement."""
    e = html.escape
    parts = ["<h2>Cross-check with NREL FASTSim</h2><p class='small'>Every run's speed trace driven through "
             "FASTSim 3's conventional vehicle on the same road grade (its Escape engine on ecocruise's mass and "
             "road load, with the fuel cut: only the fuel model differs; <code>ecocruise.interop</code>). Fuel is "
             "kinetic-energy corrected in both models, and each model has its own PI line. Kendall's tau compares "
             "the two models' orderings. FASTSim drives the speed traces with its own engine, which has no engine "
             "drag and no neutral coasting: it cannot see the coast physics (engine braking in gear, idle fuel in "
             "neutral) that ecocruise's plant charges, only the fuel of the traces' speeds.</p>",
             _table_open("<th class='l'>case</th><th class='l'>run</th><th>FASTSim / ecocruise fuel</th>"
                         "<th>saving at equal speed, ecocruise [%]</th><th>the same, FASTSim [%]</th>"
                         "<th>saving as run, ecocruise [%]</th><th>the same, FASTSim [%]</th>")]
    taus = []
    for key, check in result.crosschecks.items():
        if "error" in check:
            parts.append(f"<tr><td class='l'>{e(key)}</td><td class='l' colspan='6'>{e(str(check['error']))}</td></tr>")
            continue
        taus.append(f"{key}: {check['kendall_tau_fuel']:.2f} (fuel), {_num(check['kendall_tau_saving'], '.2f')} "
                    "(saving)")
        for row in check["runs"]:
            if row["is_reference"]:
                continue
            parts.append(f"<tr><td class='l'>{e(key)}</td><td class='l'>{e(str(row['label']))}</td>"
                         f"<td>{_num(row['fuel_ratio'], '.3f')}</td>"
                         f"<td>{_num(row['saving_equal_speed_pct_ecocruise'], '+.2f')}</td>"
                         f"<td>{_num(row['saving_equal_speed_pct_fastsim'], '+.2f')}</td>"
                         f"<td>{_num(row['saving_as_run_pct_ecocruise'], '+.2f')}</td>"
                         f"<td>{_num(row['saving_as_run_pct_fastsim'], '+.2f')}</td></tr>")
    parts.append(_TABLE_CLOSE)
    if taus:
        parts.append("<p class='small'>Kendall's tau between the models' orderings: " + e("; ".join(taus)) + "</p>")
    return "\n".join(parts)


def _vehicle_line_html(vehicle) -> str:  # noqa: ANN001 - a VehicleParams
    """The report's vehicle line: its name, fuel map, peak brake efficiency and steady-cruise economy."""
    from ..model import summarize_vehicle  # the report reads vehicles only here

    s = summarize_vehicle(vehicle)
    cruise = ", ".join(f"{c.mpg:.1f} mpg ({c.l_per_100km:.2f} L/100 km) at {c.speed_mps:g} m/s" for c in s.cruise)
    pt = vehicle.powertrain
    if vehicle.coast_model.engine_braking:
        coast = (f"<b>coast physics: {html.escape(vehicle.coast_model.name)}</b> (in gear with the injection cut the "
                 f"engine drags at its motoring torque; neutral coasting "
                 + (f"allowed, the engine idling at {pt.idle_fuel_kg_h:.2f} kg/h" if pt.neutral_coasting
                    else "not allowed") + ")")
    else:
        coast = (f"<b>coast physics: {html.escape(vehicle.coast_model.name)}</b> (the paper model's convention: a free "
                 "coast at 0 Nm with the fuel cut and no engine drag; not a physical engine)")
    return (f"<p><b>Vehicle:</b> {html.escape(s.name)} &mdash; {html.escape(s.fuel_map_kind)} fuel map, peak brake "
            f"efficiency {100 * s.peak_brake_efficiency:.1f} %; steady cruise on the flat: {cruise}; {coast}.</p>")


def vehicles_html(results: dict, summaries: dict, rows: list[dict[str, object]],  # noqa: ANN001
                  links: dict[str, str] | None = None) -> str:
    """One HTML page comparing vehicles: each one's economy and efficiency, then the equal-speed savings of every
    controller per road and set point side by side (``rows``: :func:`ecocruise.evaluation.comparison_rows`)."""
    e = html.escape
    keys = list(results)
    links = links or {}
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             "<title>ecocruise reproduce: vehicles compared</title>", f"<style>{_CSS}</style></head><body>",
             "<h1>The same experiments on each vehicle</h1>",
             "<p class='small'>Every saving is kinetic-energy corrected and at equal average speed against that "
             "vehicle's own PI line (its PI at several set points on the same road). Each vehicle's networks are "
             "trained on its own DP optimum. Where the columns differ, a conclusion depends on the fuel map.</p>",
             "<h2>Vehicles</h2>" + _table_open("<th class='l'>vehicle</th><th class='l'>fuel map</th>"
                                               "<th>peak brake efficiency [%]</th><th class='l'>steady cruise</th>"
                                               "<th class='l'>report</th>")]
    for k in keys:
        sm = summaries[k]
        cruise = "; ".join(f"{c['speed_mps']:g} m/s: {c['mpg']:.1f} mpg" for c in sm["cruise"])
        link = f"<a href='{e(links[k])}'>{e(links[k])}</a>" if k in links else ""
        parts.append(f"<tr><td class='l'>{e(str(sm['name']))} (<code>{e(k)}</code>)</td>"
                     f"<td class='l'>{e(str(sm['fuel_map_kind']))}</td>"
                     f"<td>{_num(100 * float(sm['peak_brake_efficiency']), '.1f')}</td><td class='l'>{e(cruise)}</td>"
                     f"<td class='l'>{link}</td></tr>")
    parts.append(_TABLE_CLOSE)
    head = "<th class='l'>road</th><th>Vref [m/s]</th><th class='l'>controller</th>" + "".join(
        f"<th>{e(k)}: saving [%]</th><th>{e(k)}: avg speed [m/s]</th>" for k in keys)
    parts.append("<h2>Equal-speed savings against PI</h2>" + _table_open(head, " id='comparison'"))
    table: dict[tuple[object, object, object], dict[str, dict[str, object]]] = {}
    for r in rows:
        table.setdefault((r["road"], r["v_ref_mps"], r["controller"]), {})[str(r["vehicle_key"])] = r
    for (road, v_ref, ctrl), by in table.items():
        cells = ""
        for k in keys:
            r = by.get(k)
            star = "*" if r is not None and r["pi_line_extrapolated"] else ""
            cells += (f"<td>{_num(r['saving_vs_pi_equal_speed_pct'] if r else None, '+.2f')}{star}</td>"
                      f"<td>{_num(r['avg_speed_mps'] if r else None, '.3f')}</td>")
        parts.append(f"<tr><td class='l'>{e(str(road))}</td><td>{_num(v_ref, 'g')}</td><td class='l'>{e(str(ctrl))}"
                     f"</td>{cells}</tr>")
    parts.append(_TABLE_CLOSE)
    parts.append("<p class='small'>* the run's average speed lies outside the PI line's set points (extrapolated)."
                 "</p></body></html>")
    return "\n".join(parts)


def write_vehicles_html(results: dict, summaries: dict, rows: list[dict[str, object]],  # noqa: ANN001
                        path: str | os.PathLike[str], links: dict[str, str] | None = None) -> Path:
    """Write :func:`vehicles_html` to ``path`` atomically."""
    return write_text_atomic(path, vehicles_html(results, summaries, rows, links))


def write_reproduce_html(result, path: str | os.PathLike[str],  # noqa: ANN001 - a ReproduceResult
                         figures: dict[str, str] | None = None) -> Path:
    """Write :func:`reproduce_html` of ``result`` to ``path`` atomically."""
    return write_text_atomic(path, reproduce_html(result, figures))
