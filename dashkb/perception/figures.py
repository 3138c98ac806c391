"""Figures of worlds: the occupancy map with its room outlines and names, as a PNG.

Drawn with matplotlib's object API (a :class:`matplotlib.figure.Figure` rendered by Agg), so
no pyplot state or interactive backend is touched. Files are written atomically.
"""

from __future__ import annotations

import math
import os
import textwrap
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.io import atomic_write
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.world import Room, World

__all__ = ["draw_world", "code_colours", "PALETTE", "label_point"]

#: Colours of room categories, saturated and far apart in hue so that outlines stay visible
#: on the white and grey map (red is left out: it is the doorways' colour). See
#: :func:`code_colours` for how codes get them.
PALETTE: tuple[str, ...] = (
    "#4363d8", "#3cb44b", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#9a6324", "#469990",
    "#000075", "#800000", "#c9a800", "#808000",
)

#: Doorways (code ``DW``) are drawn as solid hatched patches in this colour, above the rooms.
_DOORWAY_COLOUR = "#e41a1c"
_DOORWAY_CODE = "DW"

#: Font size [pt] of the room names.
_ROOM_FONT = 8.0

#: Map colours (RGB): free white, occupied black, unknown grey.
_MAP_RGB = {FREE: (1.0, 1.0, 1.0), OCCUPIED: (0.0, 0.0, 0.0), UNKNOWN: (0.78, 0.78, 0.78)}


def code_colours(codes) -> dict[str, str]:
    """Colours of the room category codes of one figure: a stable, collision-free assignment.

    Each code has a home slot ``crc32(code) % len(PALETTE)`` (so a code has the same colour in
    every figure unless another code of the same figure claims that slot first); codes are
    placed in sorted order, and a code whose slot is taken moves to the next free slot.
    Colours repeat only when a figure has more codes than the palette has colours. Doorways
    (``DW``) always get the doorway colour.

    Examples:
        >>> c = code_colours(["CR", "1PO", "DW", "KT"])
        >>> len(set(c.values())) == 4 and c == code_colours(["KT", "DW", "1PO", "CR"])
        True
    """
    out: dict[str, str] = {}
    taken: set[int] = set()
    n = len(PALETTE)
    for code in sorted(set(codes)):
        if code == _DOORWAY_CODE:
            out[code] = _DOORWAY_COLOUR
            continue
        slot = zlib.crc32(code.encode("utf-8")) % n
        if len(taken) < n:
            while slot in taken:
                slot = (slot + 1) % n
        taken.add(slot)
        out[code] = PALETTE[slot]
    return out


def label_point(polygon: np.ndarray, samples: int = 32) -> np.ndarray:
    """A point (2,) [m] well inside a polygon (K, 2): where to write its name.

    Among the points of a ``samples`` x ``samples`` grid over the bounding box that lie inside
    the polygon at least 90 % as far from its edges as the farthest one (an approximate pole
    of inaccessibility), the one nearest the bounding-box centre; so L-shaped rooms and
    corridors get their name inside them, rectangles in their middle. The vertex mean if no
    grid point is inside.

    Examples:
        >>> label_point(np.array([[0, 0], [4, 0], [4, 2], [0, 2]])).round(1).tolist()
        [2.0, 1.0]
    """
    from matplotlib.path import Path as MplPath

    poly = np.asarray(polygon, dtype=float)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    # cell centres of the grid, plus the exact bounding-box centre
    gx = lo[0] + (np.arange(samples) + 0.5) * (hi[0] - lo[0]) / samples
    gy = lo[1] + (np.arange(samples) + 0.5) * (hi[1] - lo[1]) / samples
    pts = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    pts = np.vstack([(lo + hi) / 2, pts])
    pts = pts[MplPath(poly).contains_points(pts)]
    if len(pts) == 0:
        return poly.mean(axis=0)
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    denom = np.maximum((ab**2).sum(axis=1), 1e-18)
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / denom[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.sqrt(((pts[:, None, :] - closest) ** 2).sum(-1)).min(axis=1)
    # of the points nearly as deep as the deepest, the one nearest the bounding-box centre
    # (a rectangle's deepest points form a line; its middle is where a name belongs)
    deep = dist >= 0.9 * dist.max()
    centre = (lo + hi) / 2
    cand = pts[deep]
    return cand[int(np.argmin(((cand - centre) ** 2).sum(axis=1)))]


def _view_bounds(world: World) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) [m] to show: the rooms with a 1.5 m margin or, for a world
    without rooms, the known cells with a 1 m margin (rays through windows make the known
    area of a SLAM map much larger than the building, so the rooms decide when there are any).
    """
    grid = world.map
    if world.rooms:
        pts = np.vstack([room.polygon for room in world.rooms])
        lo, hi = pts.min(axis=0) - 1.5, pts.max(axis=0) + 1.5
        return (lo[0], hi[0], lo[1], hi[1])
    known = grid.cells != UNKNOWN
    if not known.any():
        return grid.extent
    rows = np.flatnonzero(known.any(axis=1))
    cols = np.flatnonzero(known.any(axis=0))
    ox, oy = grid.origin
    r = grid.resolution
    return (ox + cols[0] * r - 1.0, ox + (cols[-1] + 1) * r + 1.0, oy + rows[0] * r - 1.0, oy + (rows[-1] + 1) * r + 1.0)


def _display_rgb(grid: OccupancyMap, factor: int) -> np.ndarray:
    """RGB image (h, w, 3) of a map, reduced by ``factor`` cells per pixel (row 0 = smallest y).

    A reduced pixel is occupied if any of its cells is, else free if any is, else unknown, so
    that walls one cell thick stay visible at any zoom.
    """
    cells = grid.cells
    if factor > 1:
        h, w = cells.shape
        H, W = -(-h // factor), -(-w // factor)
        pad = np.full((H * factor, W * factor), UNKNOWN, dtype=np.uint8)
        pad[:h, :w] = cells
        blocks = pad.reshape(H, factor, W, factor)
        occ = (blocks == OCCUPIED).any(axis=(1, 3))
        free = (blocks == FREE).any(axis=(1, 3))
        cells = np.full((H, W), UNKNOWN, dtype=np.uint8)
        cells[free] = FREE
        cells[occ] = OCCUPIED
    lut = np.zeros((3, 3), dtype=float)
    for state, rgb in _MAP_RGB.items():
        lut[state] = rgb
    return lut[cells]


def draw_world(
    world: World,
    out_path: str | os.PathLike | None,
    *,
    labels: bool = True,
    label_of: Callable[[Room], str] | None = None,
    ax=None,
    dpi: int = 150,
    figsize: tuple[float, float] | None = None,
    crop: bool = True,
) -> Path:
    """Draw a world's map with its room outlines and names, and write it as a PNG.

    The map is drawn free white, occupied black, unknown grey, with the axes in metres (world
    frame). Every room's outline is drawn in its category's colour (:func:`code_colours`) with
    a light fill; doorways (``DW``) are drawn above the rooms as red hatched patches. With
    ``labels``, each room's name (``label_of(room)``, default the code) is written inside it,
    wrapped to the room's width, and a legend gives one entry per code. Doorways are named by
    the legend only: they are about 1 m wide and their text would cover the rooms they join.
    The title is the world's name.

    Args:
        world: the world to draw.
        out_path: the PNG to write (atomically; parent folders are created); None: only draw
            into ``ax`` (the caller adds to the figure and saves it).
        labels: write the room names and the legend.
        label_of: the name of a room (e.g. from the ontology); default ``room.code``.
        ax: draw into this matplotlib Axes and save its figure (``figsize`` is then ignored);
            default: a new figure.
        dpi: resolution of the PNG [pixels per inch].
        figsize: (width, height) [inch] of a new figure; the PNG is then
            ``round(width * dpi) x round(height * dpi)`` pixels. Default: the map area's
            longer side 11 in (at least 3 in the shorter), plus 2.6 in for the legend.
        crop: show only the rooms (with 1.5 m margin; the known cells with 1 m margin in a
            world without rooms), not the whole grid.

    Returns:
        The path written (None when ``out_path`` is None).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Polygon

    if not isinstance(world, World):
        raise InvalidInputError(f"world must be a World, got {type(world).__name__}")
    if not (isinstance(dpi, (int, float)) and math.isfinite(dpi) and dpi > 0):
        raise InvalidInputError(f"dpi must be a positive number, got {dpi!r}")
    if figsize is not None:
        if len(figsize) != 2 or not all(math.isfinite(v) and v > 0 for v in figsize):
            raise InvalidInputError(f"figsize must be (width, height) > 0 [inch], got {figsize!r}")
    if out_path is None and ax is None:
        raise InvalidInputError("draw_world needs an out_path, an ax, or both")
    out = Path(out_path) if out_path is not None else None
    grid = world.map

    x0, x1, y0, y1 = _view_bounds(world) if crop else grid.extent
    view_w, view_h = max(x1 - x0, grid.resolution), max(y1 - y0, grid.resolution)
    legend_w = 2.6 if labels and world.rooms else 0.0
    if ax is None:
        if figsize is None:
            long_side = 11.0
            if view_w >= view_h:
                w_in, h_in = long_side, max(3.0, long_side * view_h / view_w)
            else:
                w_in, h_in = max(3.0, long_side * view_w / view_h), long_side
            figsize = (w_in + legend_w, h_in + 0.7)
        fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
        ax = fig.add_subplot()
        axes_in = max(figsize[0] - legend_w - 0.8, 0.5), max(figsize[1] - 0.9, 0.5)
    else:
        fig = ax.get_figure()
        bbox = ax.get_window_extent()
        axes_in = bbox.width / fig.dpi, bbox.height / fig.dpi

    # the map, cropped to the view and reduced to about the PNG's resolution
    view = grid.crop(x0, y0, x1, y1) if crop else grid
    h, w = view.shape
    factor = max(1, math.ceil(max(w / (axes_in[0] * dpi), h / (axes_in[1] * dpi))))
    rgb = _display_rgb(view, factor)
    vx0, _, vy0, _ = view.extent
    step = factor * view.resolution
    ax.imshow(rgb, origin="lower", interpolation="nearest", zorder=0,
              extent=(vx0, vx0 + rgb.shape[1] * step, vy0, vy0 + rgb.shape[0] * step))

    # rooms (largest first), then doorways above them
    colours = code_colours(r.code for r in world.rooms)
    name_of = label_of if label_of is not None else (lambda room: room.code)
    ordered = sorted(world.rooms, key=lambda r: (r.code == _DOORWAY_CODE, -r.area))
    for room in ordered:
        colour = colours[room.code]
        if room.code == _DOORWAY_CODE:
            ax.add_patch(Polygon(room.polygon, closed=True, facecolor=colour, edgecolor="black",
                                 alpha=0.85, hatch="////", linewidth=0.6, zorder=3))
        else:
            ax.add_patch(Polygon(room.polygon, closed=True, facecolor=colour, edgecolor="none",
                                 alpha=0.14, zorder=1))
            ax.add_patch(Polygon(room.polygon, closed=True, fill=False, edgecolor=colour,
                                 linewidth=1.6, zorder=2))
    if labels and world.rooms:
        inch_per_m = min(axes_in[0] / view_w, axes_in[1] / view_h)
        legend: dict[str, str] = {}
        for room in ordered:
            text = str(name_of(room))
            legend.setdefault(room.code, text)
            if room.code == _DOORWAY_CODE:
                continue  # doorways are named by the legend: text would cover the rooms they join
            px, py = label_point(room.polygon)
            width_in = 0.9 * float(np.ptp(room.polygon[:, 0])) * inch_per_m
            chars = max(8, int(width_in / (0.55 * _ROOM_FONT / 72.0)))
            ax.text(px, py, textwrap.fill(text, width=chars, break_long_words=False), ha="center",
                    va="center", fontsize=_ROOM_FONT, color="black", zorder=5, clip_on=True,
                    linespacing=1.0,
                    bbox=dict(boxstyle="round,pad=0.2", facecolor="white", edgecolor="none", alpha=0.75))
        handles = []
        for code in sorted(legend, key=lambda c: (c == _DOORWAY_CODE, legend[c].lower())):
            colour = colours[code]
            if code == _DOORWAY_CODE:
                handles.append(Patch(facecolor=colour, edgecolor="black", hatch="////", alpha=0.85,
                                     label=legend[code]))
            else:
                handles.append(Patch(facecolor=colour + "33", edgecolor=colour, linewidth=1.6, label=legend[code]))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                  fontsize=8, frameon=False)

    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(world.name)
    if out is None:
        return None
    atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=dpi))
    return out
