"""The perceptual layer: the occupancy grid of the last few metres, centred on the robot.

DASH's bottom layer (paper, "Perceptual Layer"): laser scans integrated into an occupancy
grid by a Rao-Blackwellized particle filter (:mod:`dashkb.perception.slam`), or at the user's
own poses (:class:`~dashkb.perception.poses.KnownPoseMapper`), cropped to a
``size`` x ``size`` window (10 x 10 m) centred on the robot. Global consistency is not
required, local correctness is; information outside the window is forgotten by the layer,
which makes it a working memory. Cells never observed stay explicit (unknown).

A :class:`PerceptualLayer` holds its own copy of the window (a
:class:`~dashkb.perception.occupancy.LogOddsGrid` of ``n x n`` cells, ``n = round(size /
resolution)``, aligned to the source grid's cells) and the robot pose in it. The robot lies in
cell ``(n // 2, n // 2)``, so the window is centred on it to within one cell.

Two ways to keep it:

* :func:`perceptual_layer_from_slam` (or :func:`perceptual_layer_from_grid`): crop the best
  particle's grid at the robot, after each filter step (the paper's way; the filter keeps the
  global grid, for export);
* :func:`slide_perceptual_layer` and :func:`integrate_scan_into_layer`: move the window with
  the robot, dropping what leaves it (new cells come in unknown), and integrate scans into
  the window alone; nothing outside it is kept anywhere.

:func:`window_agreement` compares the window's known cells with a reference map (the real
floor map under the simulator).

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.occupancy import empty_log_odds_grid
    >>> from dashkb.perception.sensors import Pose2D
    >>> g = empty_log_odds_grid(0.1, origin=(-20.0, -20.0), shape=(400, 400))
    >>> layer = perceptual_layer_from_grid(g, Pose2D(1.23, 4.56, 0.0))
    >>> layer.grid.shape, layer.robot_cell
    ((100, 100), (50, 50))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.occupancy import (
    FREE_PROBABILITY,
    OCCUPIED_PROBABILITY,
    InverseSensorModel,
    LogOddsGrid,
    crop_log_odds_grid,
    empty_log_odds_grid,
    integrate_scan,
    occupancy_map_from_log_odds,
)
from dashkb.perception.sensors import LaserScan, Pose2D

__all__ = [
    "WINDOW_SIZE",
    "PerceptualLayer",
    "perceptual_layer_from_grid",
    "perceptual_layer_from_slam",
    "empty_perceptual_layer",
    "slide_perceptual_layer",
    "integrate_scan_into_layer",
    "WindowAgreement",
    "window_agreement",
]

#: Side of the perceptual window [m] (the paper's 10 x 10 m).
WINDOW_SIZE: float = 10.0


@dataclass(frozen=True, eq=False)
class PerceptualLayer:
    """The perceptual layer.

    Attributes:
        grid: the window: a log-odds grid of ``n x n`` cells (its own arrays), in the map
            frame of the filter.
        robot_pose: the robot pose [m, m, rad] in the same frame; it lies in cell
            ``robot_cell``.
        size: the window side [m] it was made for.
        timestamp: time of the last scan behind it [s], if known.
    """

    grid: LogOddsGrid
    robot_pose: Pose2D
    size: float = WINDOW_SIZE
    timestamp: float | None = None

    @property
    def cells_per_side(self) -> int:
        """``n``, the window's side in cells."""
        return self.grid.shape[0]

    @property
    def robot_cell(self) -> tuple[int, int]:
        """(row, col) of the cell the robot is in."""
        rows, cols = self.grid.cell_from_world(np.array([[self.robot_pose.x, self.robot_pose.y]]))
        return int(rows[0]), int(cols[0])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) [m] of the window."""
        x0, x1, y0, y1 = self.grid.extent
        return (x0, y0, x1, y1)

    def occupancy_map(self, *, occupied_threshold: float = OCCUPIED_PROBABILITY,
                      free_threshold: float = FREE_PROBABILITY) -> OccupancyMap:
        """The window as a trinary map (FREE / OCCUPIED / UNKNOWN)."""
        return occupancy_map_from_log_odds(self.grid, occupied_threshold=occupied_threshold,
                                           free_threshold=free_threshold, name="perceptual")

    @property
    def window(self) -> OccupancyMap:
        """The window as a trinary map with the default thresholds (what the topological
        layer reads)."""
        return self.occupancy_map()

    def known_fraction(self) -> float:
        """Fraction of the window's cells that were observed."""
        return float(self.grid.observed.mean()) if self.grid.observed.size else 0.0


def _window_cells(resolution: float, size: float) -> int:
    if not (math.isfinite(size) and size > 0):
        raise InvalidInputError(f"window size must be > 0 [m], got {size!r}")
    n = int(round(size / resolution))
    if n < 1:
        raise InvalidInputError(f"window size {size} m is below one cell of {resolution} m")
    return n


def _window_bounds(origin: tuple[float, float], resolution: float, pose: Pose2D, n: int
                   ) -> tuple[float, float, float, float]:
    ox, oy = origin
    c = math.floor((pose.x - ox) / resolution) - n // 2
    r = math.floor((pose.y - oy) / resolution) - n // 2
    x0, y0 = ox + c * resolution, oy + r * resolution
    return x0, y0, x0 + n * resolution, y0 + n * resolution


def perceptual_layer_from_grid(grid: LogOddsGrid, pose: Pose2D, *, size: float = WINDOW_SIZE,
                               timestamp: float | None = None) -> PerceptualLayer:
    """Crop a (global) grid to the ``size`` x ``size`` m window centred on the robot.

    The window is aligned to the grid's cells, ``n = round(size / resolution)`` cells a side,
    the robot in cell ``(n // 2, n // 2)``; parts beyond the grid are unknown. The layer gets
    its own arrays.
    """
    if not isinstance(grid, LogOddsGrid):
        raise InvalidInputError(f"grid must be a LogOddsGrid, got {type(grid).__name__}")
    if not isinstance(pose, Pose2D):
        raise InvalidInputError(f"pose must be a Pose2D, got {type(pose).__name__}")
    n = _window_cells(grid.resolution, size)
    x0, y0, x1, y1 = _window_bounds(grid.origin, grid.resolution, pose, n)
    win = crop_log_odds_grid(grid, x0 + 0.25 * grid.resolution, y0 + 0.25 * grid.resolution,
                             x1 - 0.25 * grid.resolution, y1 - 0.25 * grid.resolution)
    return PerceptualLayer(win, pose, float(size), timestamp)


def perceptual_layer_from_slam(slam, *, size: float = WINDOW_SIZE, timestamp: float | None = None
                               ) -> PerceptualLayer:
    """The perceptual layer of a running filter: its best particle's grid around its pose.

    Args:
        slam: a :class:`~dashkb.perception.slam.RbpfSlam`, or any map source with its estimate
            interface (``processed``, ``best_pose()``, ``best_crop(...)``, ``config.resolution``,
            and ``maps.origin`` or ``best_grid()`` for the cell lattice, e.g. :class:`~dashkb.perception.poses.KnownPoseMapper`), after
            at least one scan.
        size: the window side [m].
        timestamp: time of the last scan [s], if known.
    """
    missing = [a for a in ("processed", "best_pose", "best_crop", "config") if not hasattr(slam, a)]
    if missing:
        raise InvalidInputError(f"slam must be a SLAM filter or a known-pose mapper (an RbpfSlam, a KnownPoseMapper); "
                                f"{type(slam).__name__} has no {', '.join(missing)}")
    if slam.processed == 0:
        raise InvalidInputError("the filter has processed no scan yet: there is no map to crop")
    pose = slam.best_pose()
    res = slam.config.resolution
    n = _window_cells(res, size)
    maps = getattr(slam, "maps", None)
    origin = maps.origin if maps is not None else slam.best_grid().origin  # the cells to align to
    x0, y0, x1, y1 = _window_bounds(origin, res, pose, n)
    q = 0.25 * res
    win = slam.best_crop(x0 + q, y0 + q, x1 - q, y1 - q)
    return PerceptualLayer(win, pose, float(size), timestamp)


def slide_perceptual_layer(layer: PerceptualLayer, pose: Pose2D, *, timestamp: float | None = None
                           ) -> PerceptualLayer:
    """Move the window to a new robot pose: cells that stay inside keep their values, cells
    that leave are forgotten, cells that enter are unknown."""
    g = layer.grid
    n = g.shape[0]
    x0, y0, x1, y1 = _window_bounds(g.origin, g.resolution, pose, n)
    q = 0.25 * g.resolution
    win = crop_log_odds_grid(g, x0 + q, y0 + q, x1 - q, y1 - q)
    return PerceptualLayer(win, pose, layer.size, layer.timestamp if timestamp is None else timestamp)


def integrate_scan_into_layer(layer: PerceptualLayer, pose: Pose2D, scan: LaserScan, *,
                              model: InverseSensorModel | None = None) -> PerceptualLayer:
    """Slide the window to ``pose`` and integrate a scan into it; what the scan sees beyond
    the window is not kept."""
    moved = slide_perceptual_layer(layer, pose, timestamp=scan.timestamp)
    g = integrate_scan(moved.grid, pose, scan, model=model, copy=True)
    x0, y0, x1, y1 = moved.bounds
    q = 0.25 * g.resolution
    win = crop_log_odds_grid(g, x0 + q, y0 + q, x1 - q, y1 - q)
    return PerceptualLayer(win, pose, layer.size, scan.timestamp)


def empty_perceptual_layer(pose: Pose2D, *, resolution: float = 0.05, size: float = WINDOW_SIZE
                           ) -> PerceptualLayer:
    """A window of unknown cells centred on ``pose``."""
    n = _window_cells(resolution, size)
    x0, y0, _, _ = _window_bounds((0.0, 0.0), resolution, pose, n)
    return PerceptualLayer(empty_log_odds_grid(resolution, (x0, y0), (n, n)), pose, float(size))


# -- agreement with a reference map ------------------------------------------------------------

@dataclass(frozen=True)
class WindowAgreement:
    """How the known cells of a perceptual window agree with a reference map.

    Attributes:
        window_cells: cells in the window.
        known: window cells the layer calls FREE or OCCUPIED.
        compared: known cells whose reference state is known too (the denominator).
        agreement: fraction of compared cells with the same state.
        free_agreement: fraction of compared FREE cells that are FREE in the reference.
        occupied_agreement: fraction of compared OCCUPIED cells that are OCCUPIED in the
            reference.
        occupied_within_tolerance: fraction of compared OCCUPIED cells with a reference
            OCCUPIED cell within ``tolerance`` [m].
        agreement_with_tolerance: as ``agreement``, an OCCUPIED cell counting as agreeing when
            within tolerance.
        tolerance: the tolerance [m].
    """

    window_cells: int
    known: int
    compared: int
    agreement: float
    free_agreement: float
    occupied_agreement: float
    occupied_within_tolerance: float
    agreement_with_tolerance: float
    tolerance: float

    def as_dict(self) -> dict:
        """The fields as a dict."""
        return dict(self.__dict__)


def window_agreement(layer: PerceptualLayer, reference: OccupancyMap, *,
                     reference_pose: Pose2D | None = None, tolerance: float = 0.1) -> WindowAgreement:
    """Agreement of the layer's known cells with a reference map at the same place.

    The window's cell centres are taken into the reference frame by the transform that maps
    the layer's robot pose onto ``reference_pose`` (the true pose; the identity when None), so
    the comparison measures local correctness, not global drift. Each known cell is compared
    with the reference cell its centre falls in.

    Args:
        layer: the perceptual layer.
        reference: the reference map (e.g. the real floor map the simulator drove through).
        reference_pose: the robot's pose in the reference frame.
        tolerance: [m] for the tolerant occupied figure.
    """
    from scipy.ndimage import distance_transform_edt

    if not isinstance(reference, OccupancyMap):
        raise InvalidInputError(f"reference must be an OccupancyMap, got {type(reference).__name__}")
    if not tolerance >= 0:
        raise InvalidInputError(f"tolerance must be >= 0 [m], got {tolerance}")
    m = layer.occupancy_map()
    rows, cols = np.nonzero(m.cells != UNKNOWN)
    states = m.cells[rows, cols]
    centres = m.world_from_cell(rows, cols).reshape(-1, 2)
    if reference_pose is not None:
        t = reference_pose.compose(layer.robot_pose.inverse())
        centres = t.transform_points(centres) if len(centres) else centres
    ref = reference.state_at(centres) if len(centres) else np.zeros(0, np.uint8)
    both = ref != UNKNOWN
    s, rf = states[both], ref[both]
    n = int(both.sum())

    def frac(num: int, den: int) -> float:
        return float(num) / den if den else math.nan

    same = s == rf
    is_free, is_occ = s == FREE, s == OCCUPIED
    occ_ref = reference.cells == OCCUPIED
    if occ_ref.any():
        dist = distance_transform_edt(~occ_ref, sampling=reference.resolution)
        rr, cc = reference.cell_from_world(centres[both])
        inside = reference.contains(rr, cc)
        d = np.full(n, np.inf)
        d[inside] = dist[rr[inside], cc[inside]]
        near = d <= tolerance + 1e-9
    else:
        near = np.zeros(n, bool)
    tol_ok = same | (is_occ & near)
    return WindowAgreement(
        window_cells=int(m.cells.size),
        known=int(len(states)),
        compared=n,
        agreement=frac(int(same.sum()), n),
        free_agreement=frac(int((is_free & (rf == FREE)).sum()), int(is_free.sum())),
        occupied_agreement=frac(int((is_occ & (rf == OCCUPIED)).sum()), int(is_occ.sum())),
        occupied_within_tolerance=frac(int((is_occ & near).sum()), int(is_occ.sum())),
        agreement_with_tolerance=frac(int(tol_ok.sum()), n),
        tolerance=float(tolerance),
    )
