"""Occupancy maps: the trinary map type, ROS map_server files (YAML + PGM/PNG), cell <-> world.

One cell-centre rule, used everywhere in dashkb:

* ``cells[row, col]`` with ``row`` growing with y and ``col`` growing with x (row 0 is the
  bottom row, at the smallest y: the order of ROS ``OccupancyGrid.data``; images are flipped
  on reading and writing, since an image's row 0 is its top).
* Cell ``(row, col)`` covers ``[ox + col*res, ox + (col+1)*res) x [oy + row*res, oy + (row+1)*res)``,
  where ``(ox, oy)`` is the map ``origin`` (the world position of the lower-left corner of
  cell (0, 0)), so its centre is at ``(ox + (col + 0.5) * res, oy + (row + 0.5) * res)``, and a
  world point falls into ``(floor((y - oy) / res), floor((x - ox) / res))``.

Examples:
    >>> import numpy as np
    >>> m = OccupancyMap(np.zeros((4, 5), np.uint8), resolution=0.5, origin=(-1.0, 2.0))
    >>> m.world_from_cell(0, 0).tolist()
    [-0.75, 2.25]
    >>> rows, cols = m.cell_from_world(np.array([[-0.75, 2.25], [1.4, 3.9]]))
    >>> rows.tolist(), cols.tolist()
    ([0, 3], [0, 4])
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.io import atomic_write, atomic_write_text

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "GridGeometry",
    "crop_cell_range",
    "OccupancyMap",
    "load_map_yaml",
    "save_map_yaml",
    "occupancy_map_from_image",
]


#: Cell states of a trinary map (uint8). The same codes are used by polar grids.
FREE: int = 0
OCCUPIED: int = 1
UNKNOWN: int = 2


def crop_cell_range(resolution: float, origin: tuple[float, float], x_min: float, y_min: float,
                    x_max: float, y_max: float) -> tuple[int, int, int, int]:
    """The cell range ``(r0, c0, r1, c1)`` (end exclusive, may lie outside a grid) of a world
    rectangle [m] on a grid of this resolution [m/cell] and origin [m]: from the cell holding
    ``(x_min, y_min)`` to the one holding ``(x_max, y_max)`` (a border exactly on a cell edge
    excluded). Raises InvalidInputError for an empty rectangle.

    Examples:
        >>> crop_cell_range(0.5, (0.0, 0.0), -1.0, 0.0, 1.0, 1.0)
        (0, -2, 2, 2)
    """
    ox, oy = origin
    c0 = int(math.floor((x_min - ox) / resolution + 1e-9))
    r0 = int(math.floor((y_min - oy) / resolution + 1e-9))
    c1 = int(math.ceil((x_max - ox) / resolution - 1e-9))
    r1 = int(math.ceil((y_max - oy) / resolution - 1e-9))
    if c1 <= c0 or r1 <= r0:
        raise InvalidInputError(f"crop rectangle is empty: ({x_min}, {y_min}) - ({x_max}, {y_max})")
    return r0, c0, r1, c1


class GridGeometry:
    """The cell geometry of a regular grid, shared by the grids of this package: a subclass
    gives ``shape`` (rows, cols), ``resolution`` [m/cell] and ``origin`` (x [m], y [m] of the
    lower-left corner of cell (0, 0)); row 0 is at the smallest y."""

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the grid's outer border (matplotlib's ``extent``)."""
        ox, oy = self.origin
        h, w = self.shape
        return (ox, ox + w * self.resolution, oy, oy + h * self.resolution)

    def cell_from_world(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (rows, cols) int arrays of the cells that points (N, 2) [m] fall into.

        Points outside the grid give indices outside ``[0, H) x [0, W)``; see :meth:`contains`.
        """
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        ox, oy = self.origin
        cols = np.floor((pts[:, 0] - ox) / self.resolution).astype(np.int64)
        rows = np.floor((pts[:, 1] - oy) / self.resolution).astype(np.int64)
        return rows, cols

    def world_from_cell(self, rows, cols) -> np.ndarray:
        """Return the centres (N, 2) [m] of cells; scalars give shape (2,)."""
        r = np.asarray(rows, dtype=float)
        c = np.asarray(cols, dtype=float)
        ox, oy = self.origin
        return np.stack([ox + (c + 0.5) * self.resolution, oy + (r + 0.5) * self.resolution], axis=-1)

    def contains(self, rows, cols) -> np.ndarray:
        """Boolean mask: which (rows, cols) lie inside the grid."""
        h, w = self.shape
        rows = np.asarray(rows)
        cols = np.asarray(cols)
        return (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)


@dataclass(frozen=True, eq=False)
class OccupancyMap(GridGeometry):
    """A trinary occupancy map on a regular grid.

    Attributes:
        cells: uint8 array (H, W) of FREE / OCCUPIED / UNKNOWN; row 0 at the smallest y.
        resolution: cell size [m/cell].
        origin: world position (x [m], y [m]) of the lower-left corner of cell (0, 0).
        name: where the map came from (a path or a world name), for messages.
    """

    cells: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    name: str = ""

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2:
            raise InvalidInputError(f"OccupancyMap.cells must be 2-D, got shape {cells.shape}")
        if cells.dtype != np.uint8:
            if not np.isin(cells, (FREE, OCCUPIED, UNKNOWN)).all():
                raise InvalidInputError("OccupancyMap.cells must hold only FREE (0), OCCUPIED (1), UNKNOWN (2)")
            cells = cells.astype(np.uint8)
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise InvalidInputError(f"OccupancyMap.resolution must be > 0, got {self.resolution!r}")
        ox, oy = (float(v) for v in self.origin)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", (ox, oy))

    # -- geometry ---------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.cells.shape  # type: ignore[return-value]

    def state_at(self, xy: np.ndarray) -> np.ndarray:
        """Cell state at points (N, 2) [m]; points outside the map are UNKNOWN."""
        rows, cols = self.cell_from_world(xy)
        inside = self.contains(rows, cols)
        out = np.full(rows.shape, UNKNOWN, dtype=np.uint8)
        out[inside] = self.cells[rows[inside], cols[inside]]
        return out

    def crop(self, x_min: float, y_min: float, x_max: float, y_max: float) -> OccupancyMap:
        """The part of the map inside a world rectangle [m], padded with UNKNOWN beyond the map.

        The crop is aligned to this map's cells (its origin is a cell corner of this map).
        """
        r0, c0, r1, c1 = crop_cell_range(self.resolution, self.origin, x_min, y_min, x_max, y_max)
        ox, oy = self.origin
        res = self.resolution
        out = np.full((r1 - r0, c1 - c0), UNKNOWN, dtype=np.uint8)
        h, w = self.shape
        sr0, sr1 = max(r0, 0), min(r1, h)
        sc0, sc1 = max(c0, 0), min(c1, w)
        if sr1 > sr0 and sc1 > sc0:
            out[sr0 - r0 : sr1 - r0, sc0 - c0 : sc1 - c0] = self.cells[sr0:sr1, sc0:sc1]
        return OccupancyMap(out, res, (ox + c0 * res, oy + r0 * res), name=self.name)

    def counts(self) -> dict[str, int]:
        """Number of free, occupied and unknown cells."""
        b = np.bincount(self.cells.ravel(), minlength=3)
        return {"free": int(b[FREE]), "occupied": int(b[OCCUPIED]), "unknown": int(b[UNKNOWN])}


# -- map_server files ------------------------------------------------------------------------

def occupancy_map_from_image(
    pixels: np.ndarray,
    resolution: float,
    origin: tuple[float, float] = (0.0, 0.0),
    *,
    negate: bool = False,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
    name: str = "",
) -> OccupancyMap:
    """Turn a grayscale image (H, W) (row 0 at the top) into a map, as ROS map_server does.

    With ``negate`` false the occupancy probability of a pixel ``v`` (0..255) is
    ``p = (255 - v) / 255``; with ``negate`` true it is ``v / 255``. ``p > occupied_thresh``
    is OCCUPIED, ``p < free_thresh`` is FREE, anything else UNKNOWN (map_server's "trinary"
    mode).
    """
    img = np.asarray(pixels)
    if img.ndim != 2:
        raise InvalidInputError(f"a map image must be grayscale (H, W), got shape {img.shape}")
    v = img.astype(np.float64)
    maxval = 255.0 if img.dtype != np.uint16 else 65535.0
    p = v / maxval if negate else (maxval - v) / maxval
    cells = np.full(img.shape, UNKNOWN, dtype=np.uint8)
    cells[p > occupied_thresh] = OCCUPIED
    cells[p < free_thresh] = FREE
    return OccupancyMap(np.ascontiguousarray(cells[::-1]), resolution, origin, name=name)


#: The range of cell sizes [m/cell] a map file may give: from a millimetre (finer than any laser
#: resolves) to 100 m. Outside it, metric margins and windows turn into absurd cell counts.
MIN_RESOLUTION: float = 1e-3
MAX_RESOLUTION: float = 100.0


def _finite(value) -> float:
    """A finite float from a YAML number (or a numeric string); TypeError/ValueError else."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise TypeError(value)
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(value)
    return out


def _number_field(meta: dict, key: str, ypath: Path, default: float | None = None) -> float:
    value = meta.get(key, default)
    try:
        return _finite(value)
    except (TypeError, ValueError, OverflowError):
        raise FileFormatError(f"field {key!r} must be a finite number, got {value!r}", path=str(ypath)) from None


def _read_image(img_path: Path) -> np.ndarray:
    """The pixels of a map image, grayscale; a damaged, unknown or oversized image is a
    FileFormatError (PIL's decompression-bomb limit holds: ``Image.MAX_IMAGE_PIXELS``)."""
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(img_path) as im:
                if im.mode not in ("L", "I;16", "I"):
                    im = im.convert("L")
                return np.array(im)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise FileFormatError(f"map image too large: {exc}", path=str(img_path)) from None
    except (OSError, ValueError, SyntaxError, EOFError, MemoryError) as exc:  # PIL's plugins raise all of these
        raise FileFormatError(f"cannot read map image: {exc}", path=str(img_path)) from exc


_IMAGE_SUFFIXES = (".png", ".pgm", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff")


def _find_image(yaml_path: Path, image: str) -> Path:
    path = Path(image)
    if not path.is_absolute():
        path = yaml_path.parent / path
    if path.is_file():
        return path
    siblings = [path.with_suffix(s) for s in _IMAGE_SUFFIXES if path.with_suffix(s) != path]
    for sib in siblings:
        if sib.is_file():
            msg = f"{yaml_path}: image {image!r} does not exist; using {sib.name} beside it"
            warnings.warn(msg, stacklevel=3)
            return sib
    raise FileFormatError(
        f"field 'image': {image!r} does not exist (nor any of "
        f"{', '.join(s.name for s in siblings)} beside it)",
        path=str(yaml_path),
    )


def load_map_yaml(path: str | os.PathLike) -> OccupancyMap:
    """Read a ROS map_server map: a YAML file and the PGM/PNG image it names.

    Fields read: ``image``, ``resolution``, ``origin`` ([x, y, yaw]; yaw must be 0),
    ``negate`` (default 0), ``occupied_thresh`` (0.65), ``free_thresh`` (0.196), ``mode``
    (only ``trinary``, the default, is supported). When the named image does not exist but an
    image of the same name with another suffix does (the COLD maps name ``map.pgm`` while
    ``map.png`` sits beside them), that one is used, with a warning.

    Raises:
        FileFormatError: naming the file and the field that is missing or wrong.
    """
    import yaml

    ypath = Path(path)
    if not ypath.is_file():
        raise FileFormatError("no such map file", path=str(ypath))
    try:
        meta = yaml.safe_load(ypath.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"not a text file ({exc.reason} at byte {exc.start})", path=str(ypath)) from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise FileFormatError(f"not valid YAML: {exc}", path=str(ypath),
                              line=None if line is None else line + 1) from exc
    if not isinstance(meta, dict):
        raise FileFormatError("expected a mapping of map_server fields", path=str(ypath))
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise FileFormatError(f"missing field {key!r}", path=str(ypath))
    resolution = _number_field(meta, "resolution", ypath)
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise FileFormatError(f"field 'resolution' must be between {MIN_RESOLUTION} and {MAX_RESOLUTION} "
                              f"m/cell, got {resolution!r}", path=str(ypath))
    origin = meta["origin"]
    if not (isinstance(origin, (list, tuple)) and len(origin) in (2, 3)):
        raise FileFormatError(f"field 'origin' must be [x, y, yaw], got {origin!r}", path=str(ypath))
    try:
        ox, oy = _finite(origin[0]), _finite(origin[1])
        yaw = _finite(origin[2]) if len(origin) == 3 else 0.0
    except (TypeError, ValueError, OverflowError):
        raise FileFormatError(f"field 'origin' must hold finite numbers, got {origin!r}", path=str(ypath)) from None
    if abs(yaw) > 1e-9:
        raise FileFormatError(f"field 'origin': a rotated map (yaw {yaw}) is not supported", path=str(ypath))
    mode = str(meta.get("mode", "trinary"))
    if mode != "trinary":
        raise FileFormatError(f"field 'mode': only 'trinary' is supported, got {mode!r}", path=str(ypath))
    negate = meta.get("negate", 0)
    if isinstance(negate, bool) or negate in (0, 1):
        negate = bool(negate)
    else:
        raise FileFormatError(f"field 'negate' must be 0 or 1, got {negate!r}", path=str(ypath))
    occ_t = _number_field(meta, "occupied_thresh", ypath, 0.65)
    free_t = _number_field(meta, "free_thresh", ypath, 0.196)
    if not (0 <= free_t <= occ_t <= 1):
        raise FileFormatError(
            f"fields 'free_thresh' {free_t} and 'occupied_thresh' {occ_t} must satisfy 0 <= free <= occupied <= 1",
            path=str(ypath))
    if not isinstance(meta["image"], str) or not meta["image"]:
        raise FileFormatError(f"field 'image' must be a file name, got {meta['image']!r}", path=str(ypath))
    img_path = _find_image(ypath, meta["image"])
    pixels = _read_image(img_path)
    return occupancy_map_from_image(
        pixels, resolution, (ox, oy), negate=negate, occupied_thresh=occ_t, free_thresh=free_t,
        name=str(ypath),
    )


def save_map_yaml(grid: OccupancyMap, path: str | os.PathLike) -> Path:
    """Write a map as a ROS map_server pair: ``<stem>.pgm`` and the YAML at ``path``.

    Pixels: occupied 0, free 254, unknown 205 (map_server's ``map_saver``). Each file is
    written to a temporary file first and renamed, so a crash never leaves half a map.
    Returns the YAML path.
    """
    from PIL import Image

    ypath = Path(path)
    ypath.parent.mkdir(parents=True, exist_ok=True)
    pgm = ypath.with_suffix(".pgm")
    pixels = np.full(grid.shape, 205, dtype=np.uint8)
    pixels[grid.cells == FREE] = 254
    pixels[grid.cells == OCCUPIED] = 0
    atomic_write(pgm, lambda f: Image.fromarray(pixels[::-1]).save(f, format="PPM"))
    text = (
        f"image: {pgm.name}\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{grid.origin[0]!r}, {grid.origin[1]!r}, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    atomic_write_text(ypath, text)
    return ypath
