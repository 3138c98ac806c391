"""Placeholder potentials of the topological layer: the paper's equations (1) and (2).

The suitability of a location ``i`` of the perceptual grid ``G`` for a place is

    phi_I(E_i) = phi_O(E_i) * (phi_V(E_i) + phi_P(E_i) - phi_V(E_i) * phi_P(E_i))

with

* ``phi_O``: safety from collisions. With ``d_o`` the distance to the nearest obstacle (by
  default unknown cells count as obstacles here),
  ``phi_O = 0`` for ``d_o < r`` (the robot radius) and ``1 - exp(-alpha (d_o - r))`` otherwise.
* ``phi_V = exp(-gamma d_c)``: centrality. ``d_c`` is the distance to the nearest node of the
  Voronoi graph of free space (the generalised Voronoi diagram: free cells with two or more
  nearest obstacles that lie apart).
* ``phi_P``: narrow passages (doors). The local map's obstacles convolved with a disk whose
  radius is the average door width, normalised to [0, 1] by the value the two jambs of a door
  give at its centre.

and the neighbourhood potential ``phi_N(E_i) = sum_p exp(-(d(i, p) - d_n)^2 / (2 sigma^2))``
over the existing places ``p`` promotes new places at distance ``d_n`` from them.

Cells that are not FREE (occupied or unknown) get ``phi_I = 0``: a place is never put where
the robot has not seen free space. All distances are [m]; every function takes an
:class:`~dashkb.perception.maps.OccupancyMap` and returns a float array of its shape.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap, OCCUPIED
    >>> cells = np.zeros((11, 11), np.uint8); cells[:, 0] = OCCUPIED
    >>> phi = phi_obstacle(OccupancyMap(cells, 0.1), PotentialParams(robot_radius=0.2, alpha=5.0))
    >>> float(phi[5, 1]), round(float(phi[5, 5]), 4)  # 0.1 m from the wall; 0.5 m from it
    (0.0, 0.7769)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.sensors import ROBOT_RADIUS_M

__all__ = [
    "PotentialParams",
    "obstacle_distance",
    "voronoi_mask",
    "phi_obstacle",
    "phi_voronoi",
    "phi_passage",
    "phi_suitability",
    "phi_neighbourhood",
]


@dataclass(frozen=True)
class PotentialParams:
    """Parameters of the placeholder potentials.

    Attributes:
        robot_radius: r [m], the radius of the robot base; phi_O is 0 closer to an obstacle
            (default the package's one robot radius, ``perception.sensors.ROBOT_RADIUS_M``).
        alpha: [1/m], how fast phi_O rises beyond r.
        gamma: [1/m], how fast phi_V falls with the distance to the Voronoi graph.
        door_width: [m], the radius of the disk of phi_P (an average door width).
        neighbour_distance: d_n [m], the preferred distance of a new place from existing ones
            (the lattice spacing).
        neighbour_sigma: sigma [m] of phi_N.
        voronoi_min_separation: [m], two nearest obstacle points must lie at least this far
            apart for a free cell to be on the Voronoi graph (filters the spurious branches a
            discrete wall gives).
        unknown_is_obstacle: whether unknown cells count as obstacles for d_o (phi_O): a
            placeholder at the frontier then keeps the robot radius from unseen space.
    """

    robot_radius: float = ROBOT_RADIUS_M
    alpha: float = 5.0
    gamma: float = 2.0
    door_width: float = 0.9
    neighbour_distance: float = 0.8
    neighbour_sigma: float = 0.2
    voronoi_min_separation: float = 0.4
    unknown_is_obstacle: bool = True

    def __post_init__(self) -> None:
        for name in ("robot_radius", "alpha", "gamma", "door_width", "neighbour_distance",
                     "neighbour_sigma", "voronoi_min_separation"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InvalidInputError(f"PotentialParams.{name} must be a finite number >= 0, got {v!r}")
        if self.neighbour_sigma == 0:
            raise InvalidInputError("PotentialParams.neighbour_sigma must be > 0")


def obstacle_distance(grid: OccupancyMap, unknown_is_obstacle: bool = False) -> np.ndarray:
    """Distance [m] from every cell centre to the nearest occupied (or, if asked, unknown) cell
    centre (inf if there is none)."""
    occ = grid.cells == OCCUPIED
    if unknown_is_obstacle:
        occ = occ | (grid.cells == UNKNOWN)
    if not occ.any():
        return np.full(grid.shape, np.inf)
    return ndimage.distance_transform_edt(~occ) * grid.resolution


def voronoi_mask(grid: OccupancyMap, params: PotentialParams = PotentialParams()) -> np.ndarray:
    """Free cells on the generalised Voronoi graph of free space.

    A free cell is on the graph when its nearest obstacle cell and the nearest obstacle cell of
    a 4-neighbour lie more than ``voronoi_min_separation`` apart (the brushfire criterion: the
    cell is equidistant to two distinct obstacles).
    """
    occ = grid.cells == OCCUPIED
    free = grid.cells == FREE
    if not occ.any():
        return np.zeros(grid.shape, bool)
    _, (ir, ic) = ndimage.distance_transform_edt(~occ, return_indices=True)
    sep_cells = (params.voronoi_min_separation / grid.resolution) ** 2
    on = np.zeros(grid.shape, bool)
    for dr, dc in ((0, 1), (1, 0)):
        a_r, a_c = ir[: ir.shape[0] - dr, : ir.shape[1] - dc], ic[: ic.shape[0] - dr, : ic.shape[1] - dc]
        b_r, b_c = ir[dr:, dc:], ic[dr:, dc:]
        far = (a_r - b_r) ** 2 + (a_c - b_c) ** 2 > sep_cells
        on[: on.shape[0] - dr, : on.shape[1] - dc] |= far
        on[dr:, dc:] |= far
    return on & free


def phi_obstacle(grid: OccupancyMap, params: PotentialParams = PotentialParams(),
                 distance: np.ndarray | None = None) -> np.ndarray:
    """phi_O: 0 within the robot radius of an obstacle, ``1 - exp(-alpha (d_o - r))`` beyond."""
    d = obstacle_distance(grid, params.unknown_is_obstacle) if distance is None else distance
    with np.errstate(over="ignore"):
        phi = np.where(d < params.robot_radius, 0.0, 1.0 - np.exp(-params.alpha * (d - params.robot_radius)))
    return np.where(np.isinf(d), 1.0, phi)


def phi_voronoi(grid: OccupancyMap, params: PotentialParams = PotentialParams()) -> np.ndarray:
    """phi_V = exp(-gamma d_c), d_c [m] the distance to the nearest Voronoi-graph cell (0 if
    the map has no Voronoi graph)."""
    on = voronoi_mask(grid, params)
    if not on.any():
        return np.zeros(grid.shape)
    d_c = ndimage.distance_transform_edt(~on) * grid.resolution
    return np.exp(-params.gamma * d_c)


def _disk(radius_cells: float) -> np.ndarray:
    r = int(np.ceil(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx**2 + yy**2 <= radius_cells**2).astype(float)


def _convolve_same(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Zero-padded 2-D convolution, output of the image's size, by FFT (scipy.fft); the kernel
    (a disk of a door's width: 37 x 37 cells at 0.05 m) is too large for a direct convolution.
    The result is rounded: both inputs are 0/1, so the exact result is an integer count."""
    from scipy import fft

    kh, kw = kernel.shape
    h, w = image.shape
    shape = (fft.next_fast_len(h + kh - 1), fft.next_fast_len(w + kw - 1))
    full = fft.irfft2(fft.rfft2(image, shape) * fft.rfft2(kernel, shape), shape)
    r0, c0 = (kh - 1) // 2, (kw - 1) // 2
    return np.rint(full[r0 : r0 + h, c0 : c0 + w])


def phi_passage(grid: OccupancyMap, params: PotentialParams = PotentialParams()) -> np.ndarray:
    """phi_P: the obstacles convolved with a disk of radius ``door_width``, normalised.

    The convolution counts the occupied cells within ``door_width`` of a cell. It is
    normalised by the count the two jambs of a door give at the door's centre (a wall of one
    cell's thickness, each jamb ``door_width / 2`` long inside the disk: ``door_width / res``
    cells), and clipped to 1. So phi_P is 0 in open space, 1 in a doorway or any narrower
    passage, and independent of the map's resolution.
    """
    disk = _disk(params.door_width / grid.resolution)
    occ = (grid.cells == OCCUPIED).astype(float)
    count = _convolve_same(occ, disk)
    reference = max(params.door_width / grid.resolution, 1.0)
    return np.clip(count / reference, 0.0, 1.0)


def phi_suitability(grid: OccupancyMap, params: PotentialParams = PotentialParams()) -> np.ndarray:
    """phi_I = phi_O (phi_V + phi_P - phi_V phi_P), and 0 on cells that are not FREE."""
    o = phi_obstacle(grid, params)
    v = phi_voronoi(grid, params)
    p = phi_passage(grid, params)
    phi = o * (v + p - v * p)
    return np.where(grid.cells == FREE, phi, 0.0)


def phi_neighbourhood(points_xy: np.ndarray, places_xy: np.ndarray,
                      params: PotentialParams = PotentialParams()) -> np.ndarray:
    """phi_N at candidate points (N, 2) [m] given existing places (M, 2) [m].

    ``sum_p exp(-(d(i, p) - d_n)^2 / (2 sigma^2))``; with no existing place it is 1 everywhere
    (no preference), so that the first place is placed by phi_I alone.
    """
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    places = np.asarray(places_xy, dtype=float).reshape(-1, 2)
    if len(places) == 0:
        return np.ones(len(pts))
    d = np.linalg.norm(pts[:, None, :] - places[None, :, :], axis=2)
    return np.exp(-((d - params.neighbour_distance) ** 2) / (2 * params.neighbour_sigma**2)).sum(axis=1)
