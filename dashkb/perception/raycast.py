"""2-D laser ray casting in an occupancy map: sphere tracing on a distance field, exact at the wall.

A beam is a ray from a point in the map. Its range is the distance from the origin to the
boundary of the first *obstacle* cell the ray enters, exact to floating-point precision for
the map's cell geometry (cell ``(row, col)`` is the square of the cell-centre rule in
:mod:`dashkb.perception.maps`). The ray is marched in two regimes:

* **sphere tracing** far from obstacles: a precomputed Euclidean distance field ``D`` (the
  distance [cells] from each cell centre to the nearest obstacle cell centre,
  :func:`scipy.ndimage.distance_transform_edt`) bounds the distance from *any* point of a
  cell to *any* point of an obstacle cell from below by ``D - sqrt(2)``, so the ray may safely
  jump that far;
* **exact grid traversal** (Amanatides & Woo, 1987) near obstacles (``D < 4`` cells): the ray
  steps cell by cell through every cell it crosses, and the range is the ray parameter at which
  it enters the first obstacle cell.

What counts as an obstacle, and what a beam reports, is decided once per
:class:`DistanceField` by ``unknown``:

* ``"obstacle"`` (the default): UNKNOWN cells block beams like OCCUPIED ones and return a
  range. This is what a map built by SLAM needs: the COLD floors mark most walls as unknown
  (beyond the wall nothing was seen), and a beam must not pass through them.
* ``"no_return"``: UNKNOWN cells stop a beam, but it reports no return (``inf``): nothing is
  known to have reflected it.
* ``"free"``: UNKNOWN cells are traversed like FREE ones; only OCCUPIED cells return.

A ray that leaves the map, or travels ``max_range`` without a hit, has no return (``inf``).
A ray through the exact corner shared by four cells steps to the cell beside it in y first
(a measure-zero case, but a real one for 45-degree beams from cell centres): if that cell is
an obstacle, the ray stops at the corner.
A ray whose origin lies in an obstacle cell has range 0 (in ``"no_return"`` mode an origin in
an unknown cell gives ``inf``); an origin outside the map sees nothing (``inf`` for every
beam). Ranges are [m]; angles [rad], counter-clockwise from the world x axis for
:func:`cast_rays`, from the pose heading for :func:`cast_rays_batch`.

To save memory and time the field covers only the part of the map where rays can travel: the
bounding box of the FREE cells plus one cell (``"obstacle"``, ``"no_return"``; every cell
outside it is an obstacle and the one-cell ring holds beams in), or the bounding box of the
OCCUPIED cells (``"free"``; nothing outside it can be hit). It is float32.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap, OCCUPIED
    >>> cells = np.zeros((20, 20), np.uint8)
    >>> cells[:, 15] = OCCUPIED                     # a wall: x in [1.5, 1.6) m
    >>> field = distance_field_from_map(OccupancyMap(cells, 0.1))
    >>> r = cast_rays(field, (0.25, 0.5), np.array([0.0, np.pi / 4, np.pi]), 10.0)
    >>> [round(float(v), 9) for v in r[:2]], bool(np.isinf(r[2]))
    ([1.25, 1.767766953], True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap

__all__ = [
    "UNKNOWN_MODES",
    "DistanceField",
    "distance_field_from_map",
    "cast_rays",
    "cast_rays_batch",
]

#: The ways UNKNOWN cells can be treated by the ray caster (see the module docstring).
UNKNOWN_MODES: tuple[str, ...] = ("obstacle", "no_return", "free")
_MODE_CODE = {"obstacle": 0, "no_return": 1, "free": 2}


@dataclass(frozen=True, eq=False)
class DistanceField:
    """A map prepared for ray casting (build it once per map with :func:`distance_field_from_map`).

    Attributes:
        distance: float32 (h, w) [cells], read-only: distance from each cell centre of the
            covered window to the nearest obstacle cell centre (0 on obstacle cells).
        offset: (row, col) of the window's first cell in the map.
        cells: the map's uint8 cells (H, W) (a reference, not a copy).
        resolution: cell size [m/cell].
        origin: world position (x [m], y [m]) of the lower-left corner of map cell (0, 0).
        unknown: how UNKNOWN cells are treated: ``"obstacle"``, ``"no_return"`` or ``"free"``.
    """

    distance: np.ndarray
    offset: tuple[int, int]
    cells: np.ndarray
    resolution: float
    origin: tuple[float, float]
    unknown: str = "obstacle"

    @property
    def map_shape(self) -> tuple[int, int]:
        """(rows, cols) of the whole map."""
        return self.cells.shape  # type: ignore[return-value]

    @property
    def nbytes(self) -> int:
        """Memory held by the distance window [bytes] (the map cells are shared, not counted)."""
        return int(self.distance.nbytes)


def distance_field_from_map(grid: OccupancyMap, unknown: str = "obstacle") -> DistanceField:
    """Build the :class:`DistanceField` of a map for ray casting.

    Args:
        grid: the occupancy map.
        unknown: how UNKNOWN cells are treated (``"obstacle"``, ``"no_return"``, ``"free"``;
            see the module docstring).

    Cost: one Euclidean distance transform of the covered window (about 1 s and 4 bytes per
    cell kept, 24 bytes per cell while building, for a 3850 x 1990 window of a COLD floor).

    Examples:
        >>> import numpy as np
        >>> from dashkb.perception.maps import OccupancyMap
        >>> f = distance_field_from_map(OccupancyMap(np.array([[0, 0, 1]], np.uint8), 1.0))
        >>> f.distance.tolist(), f.offset
        ([[2.0, 1.0, 0.0]], (0, 0))
    """
    from scipy import ndimage

    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")
    if unknown not in _MODE_CODE:
        raise InvalidInputError(f"unknown must be one of {UNKNOWN_MODES}, got {unknown!r}")
    cells = grid.cells
    h_map, w_map = cells.shape
    if unknown == "free":
        obstacle = cells == OCCUPIED
        anchor = obstacle
        pad = 0
    else:
        obstacle = cells != FREE
        anchor = cells == FREE
        pad = 1
    rows = np.flatnonzero(anchor.any(axis=1))
    if rows.size == 0:
        dist = np.zeros((0, 0), np.float32)
        offset = (0, 0)
    else:
        cols = np.flatnonzero(anchor.any(axis=0))
        r0, r1 = max(int(rows[0]) - pad, 0), min(int(rows[-1]) + 1 + pad, h_map)
        c0, c1 = max(int(cols[0]) - pad, 0), min(int(cols[-1]) + 1 + pad, w_map)
        window = obstacle[r0:r1, c0:c1]
        if window.any():
            dist = ndimage.distance_transform_edt(~window).astype(np.float32)
        else:  # no obstacle at all in the window: any jump that leaves the window is safe
            dist = np.full(window.shape, float(window.shape[0] + window.shape[1] + 2), np.float32)
        offset = (r0, c0)
    dist.setflags(write=False)
    return DistanceField(dist, offset, cells, grid.resolution, grid.origin, unknown)


# -- the numba kernels ----------------------------------------------------------------------

_kernels = None


def _get_kernels():
    """Compile (or load from numba's cache) the kernels on first use: no numba at import."""
    global _kernels
    if _kernels is None:
        from dashkb.perception import _raycast_kernels

        _kernels = _raycast_kernels
    return _kernels


def _as_field(grid_or_field, unknown: str) -> DistanceField:
    if isinstance(grid_or_field, DistanceField):
        return grid_or_field
    if isinstance(grid_or_field, OccupancyMap):
        return distance_field_from_map(grid_or_field, unknown)
    raise InvalidInputError(
        f"expected an OccupancyMap or a DistanceField, got {type(grid_or_field).__name__}"
    )


def _check_max_range(max_range: float) -> float:
    try:
        mr = float(max_range)
    except (TypeError, ValueError):
        raise InvalidInputError(f"max_range must be a number [m], got {max_range!r}") from None
    if not (math.isfinite(mr) and mr > 0):
        raise InvalidInputError(f"max_range must be finite and > 0 [m], got {max_range!r}")
    return mr


def _check_angles(angles, name: str) -> np.ndarray:
    a = np.ascontiguousarray(angles, dtype=np.float64)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise InvalidInputError(f"{name} must be one-dimensional, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InvalidInputError(f"{name} must be finite")
    return a


def cast_rays(
    grid_or_field: OccupancyMap | DistanceField,
    origin_xy,
    angles_world,
    max_range: float,
    *,
    unknown: str = "obstacle",
) -> np.ndarray:
    """Ranges [m] of beams from one point, ``inf`` where a beam has no return.

    Args:
        grid_or_field: a :class:`DistanceField` (build it once with
            :func:`distance_field_from_map`), or an :class:`OccupancyMap`, for which a field is
            built on every call (fine for small maps only).
        origin_xy: the beams' origin (x [m], y [m]).
        angles_world: beam directions (B,) [rad], counter-clockwise from the world x axis.
        max_range: beams travelling this far [m] without a hit have no return.
        unknown: how UNKNOWN cells are treated when a map is given (a field carries its own).

    Returns:
        float64 (B,) ranges [m]: the distance to the boundary of the first obstacle cell hit,
        or ``inf``.
    """
    field = _as_field(grid_or_field, unknown)
    o = np.asarray(origin_xy, dtype=np.float64).reshape(-1)
    if o.shape != (2,) or not np.isfinite(o).all():
        raise InvalidInputError(f"origin_xy must be a finite (x, y) [m], got {origin_xy!r}")
    a = _check_angles(angles_world, "angles_world")
    mr = _check_max_range(max_range)
    poses = np.array([[o[0], o[1], 0.0]])
    return _cast(field, poses, a, mr)[0]


def cast_rays_batch(
    grid_or_field: OccupancyMap | DistanceField,
    poses,
    beam_angles,
    max_range: float,
    *,
    unknown: str = "obstacle",
) -> np.ndarray:
    """Ranges [m] of whole scans from many poses (one numba call): ``inf`` for no return.

    Args:
        grid_or_field: a :class:`DistanceField` or an :class:`OccupancyMap` (see :func:`cast_rays`).
        poses: (P, 3) sensor poses (x [m], y [m], theta [rad]) in the map's world frame.
        beam_angles: (B,) beam angles [rad] relative to the sensor heading, counter-clockwise.
        max_range: [m], as in :func:`cast_rays`.
        unknown: how UNKNOWN cells are treated when a map is given.

    Returns:
        float64 (P, B) ranges [m].

    Examples:
        >>> import numpy as np
        >>> from dashkb.perception.maps import OccupancyMap
        >>> cells = np.ones((10, 10), np.uint8); cells[1:9, 1:9] = 0   # a walled 0.8 m box
        >>> r = cast_rays_batch(OccupancyMap(cells, 0.1), [[0.5, 0.5, 0.0], [0.3, 0.5, np.pi]],
        ...                     np.array([0.0, np.pi / 2]), 5.0)
        >>> np.round(r, 9).tolist()
        [[0.4, 0.4], [0.2, 0.4]]
    """
    field = _as_field(grid_or_field, unknown)
    p = np.ascontiguousarray(poses, dtype=np.float64)
    if p.ndim == 1 and p.shape == (3,):
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"poses must have shape (P, 3) of (x, y, theta), got {p.shape}")
    if not np.isfinite(p).all():
        raise InvalidInputError("poses must be finite")
    a = _check_angles(beam_angles, "beam_angles")
    mr = _check_max_range(max_range)
    return _cast(field, p, a, mr)


def _cast(field: DistanceField, poses: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    k = _get_kernels()
    out = np.empty((poses.shape[0], angles.shape[0]), np.float64)
    res = field.resolution
    k.cast_batch(
        field.distance,
        field.cells,
        field.offset[0],
        field.offset[1],
        _MODE_CODE[field.unknown],
        (poses[:, 0] - field.origin[0]) / res,
        (poses[:, 1] - field.origin[1]) / res,
        poses[:, 2].copy(),
        np.cos(angles),
        np.sin(angles),
        max_range / res,
        res,
        out,
    )
    return out
