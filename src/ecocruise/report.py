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

__all__ = ["save_figure", "plot_road"]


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
