"""Figure of one place: its visible Cartesian local grid beside its polar grid (DASH Fig. 2).

Colours: free white, occupied black, unknown grey, the robot a red dot. The Cartesian panel
is in the map frame (x to the right, y up) around the robot; the polar panel draws every
cell at its true radius and angle, with column 0 along the grid's heading, so both panels
show the place in the same orientation when the heading is 0 (the COLD place dataset's
convention).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.polar import PolarGrid

__all__ = ["STATE_COLOURS", "draw_place", "draw_places"]

#: Colours of FREE, OCCUPIED, UNKNOWN.
STATE_COLOURS: tuple[str, str, str] = ("#ffffff", "#000000", "#a8a8a8")


def _cmap():
    from matplotlib.colors import ListedColormap

    return ListedColormap(list(STATE_COLOURS))


def _reduce_for_display(cells: np.ndarray, factor: int) -> np.ndarray:
    """Shrink a grid by an integer factor so thin walls survive: a block is OCCUPIED if any of
    its cells is, else FREE if any is, else UNKNOWN."""
    if factor <= 1:
        return cells
    h, w = cells.shape
    hh, ww = -(-h // factor) * factor, -(-w // factor) * factor
    pad = np.full((hh, ww), UNKNOWN, dtype=np.uint8)
    pad[:h, :w] = cells
    blocks = pad.reshape(hh // factor, factor, ww // factor, factor)
    out = np.full((hh // factor, ww // factor), UNKNOWN, dtype=np.uint8)
    out[(blocks == FREE).any(axis=(1, 3))] = FREE
    out[(blocks == OCCUPIED).any(axis=(1, 3))] = OCCUPIED
    return out


def _draw_cartesian(ax, local: OccupancyMap, centre: tuple[float, float], radius: float,
                    display_pixels: int) -> None:
    cx, cy = centre
    win = local.crop(cx - radius, cy - radius, cx + radius, cy + radius)
    factor = max(1, int(math.ceil(max(win.shape) / max(display_pixels, 1))))
    x0, x1, y0, y1 = win.extent
    shown = _reduce_for_display(win.cells, factor)
    h, w = shown.shape
    extent = (x0, x0 + w * factor * win.resolution, y0, y0 + h * factor * win.resolution)
    ax.imshow(shown, origin="lower", cmap=_cmap(), vmin=-0.5, vmax=2.5, extent=extent,
              interpolation="nearest")
    ax.add_patch(_circle((cx, cy), radius))
    ax.set_xlim(cx - radius, cx + radius)
    ax.set_ylim(cy - radius, cy + radius)
    ax.set_aspect("equal")
    ax.plot([cx], [cy], "o", color="#d62728", ms=4)
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)


def _circle(centre, radius):
    from matplotlib.patches import Circle

    return Circle(centre, radius, fill=False, ls="--", lw=0.6, color="#1f77b4")


def draw_polar(ax, polar: PolarGrid) -> None:
    theta = polar.column_edges()
    r = polar.ring_edges
    values = polar.cells.T.astype(float)  # (rings, angles)
    ax.pcolormesh(theta, r, values, cmap=_cmap(), vmin=-0.5, vmax=2.5, shading="flat",
                  edgecolors="#c8c8c8", linewidth=0.15)
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(1)
    ax.set_ylim(0.0, float(r[-1]))
    ax.set_yticks([])
    ax.set_xticks(np.deg2rad(np.arange(0, 360, 45)))
    ax.tick_params(labelsize=7)
    ax.grid(False)
    ax.plot([0.0], [0.0], "o", color="#d62728", ms=4)


def draw_places(panels: list[tuple[OccupancyMap, PolarGrid, str]], out: str | os.PathLike, *,
                radius: float | None = None, dpi: int = 150, columns: int = 2) -> Path:
    """Draw several places, each as a (Cartesian, polar) pair, in a grid of ``columns`` pairs.

    Args:
        panels: (visible local grid, polar grid, title) per place.
        out: PNG file to write.
        radius: half-side [m] of the Cartesian panels (default: the polar grid's outer edge).
        dpi: resolution of the PNG.
        columns: places per row.

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from dashkb.perception.io import atomic_write

    if not panels:
        raise InvalidInputError("draw_places needs at least one place")
    n = len(panels)
    cols = max(1, min(columns, n))
    rows = int(math.ceil(n / cols))
    fig = plt.figure(figsize=(6.4 * cols, 3.6 * rows), layout="constrained")
    subs = np.atleast_1d(fig.subfigures(rows, cols, squeeze=False)).ravel()
    for i, (local, polar, title) in enumerate(panels):
        if not isinstance(local, OccupancyMap) or not isinstance(polar, PolarGrid):
            raise InvalidInputError(f"panel {i}: expected (OccupancyMap, PolarGrid, title)")
        rad = float(polar.ring_edges[-1]) if radius is None else float(radius)
        sub = subs[i]
        ax1 = sub.add_subplot(1, 2, 1)
        ax2 = sub.add_subplot(1, 2, 2, projection="polar")
        _draw_cartesian(ax1, local, polar.origin, rad, display_pixels=int(2.6 * dpi))
        draw_polar(ax2, polar)
        if title:
            sub.suptitle(title, fontsize=9)
    for extra in subs[n:]:
        extra.set_facecolor("none")
    path = Path(out)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))
    plt.close(fig)
    return path


def draw_place(local: OccupancyMap, polar: PolarGrid, out: str | os.PathLike, *, title: str = "",
               radius: float | None = None, dpi: int = 150) -> Path:
    """Draw one place: the visible local grid (left) beside its polar grid (right); see
    :func:`draw_places`."""
    return draw_places([(local, polar, title)], out, radius=radius, dpi=dpi, columns=1)
