import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.visibility import (
    VisibilityParams,
    small_obstacle_mask,
    visibility_mask,
    visible_map,
)


def _tiny(name):
    return tiny_world(name)


def _visible_at(grid, mask, points):
    rows, cols = grid.cell_from_world(np.asarray(points, dtype=float))
    return mask[rows, cols]


def _segment_hits_rect(p, q, rect):
    """Liang-Barsky: does the segment p-q meet the closed rectangle (x0, y0, x1, y1)?"""
    x0, y0, x1, y1 = rect
    t0, t1 = 0.0, 1.0
    d = (q[0] - p[0], q[1] - p[1])
    for pk, qk in ((-d[0], p[0] - x0), (d[0], x1 - p[0]), (-d[1], p[1] - y0), (d[1], y1 - p[1])):
        if pk == 0:
            if qk < 0:
                return False
        else:
            t = qk / pk
            if pk < 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 > t1:
                return False
    return True


def test_room_behind_a_wall_is_invisible():
    world = _tiny("wall_behind")
    start = world.meta["start_pose"]
    known = world.meta["known"]
    mask = visibility_mask(world.map, start)
    assert _visible_at(world.map, mask, known["visible_from_start"]).all()
    assert not _visible_at(world.map, mask, known["hidden_from_start"]).any()
    # no cell of the hidden room's interior is visible
    hidden = next(r for r in world.rooms if r.id == known["hidden_room"])
    rows, cols = np.nonzero(world.map.cells == FREE)
    centres = world.map.world_from_cell(rows, cols)
    inside = hidden.contains(centres)
    assert inside.sum() > 1000
    assert not mask[rows[inside], cols[inside]].any()
    # while every free cell of the robot's own room within range is visible
    own = next(r for r in world.rooms if r.id != known["hidden_room"])
    mine = own.contains(centres)
    assert mask[rows[mine], cols[mine]].all()
    # and visible_map turns the hidden room UNKNOWN, keeping the rest
    vis = visible_map(world.map, start)
    assert (vis.cells[rows[inside], cols[inside]] == UNKNOWN).all()
    assert (vis.cells[mask] == world.map.cells[mask]).all()


def test_pillar_casts_a_shadow():
    world = _tiny("pillar")
    start = world.meta["start_pose"]
    known = world.meta["known"]
    grid = world.map
    mask = visibility_mask(grid, start)
    assert _visible_at(grid, mask, known["visible_from_start"]).all()
    assert not _visible_at(grid, mask, known["hidden_from_start"]).any()
    # brute force over the free cells: a cell whose sight line clearly crosses the pillar is
    # hidden, one whose sight line clearly misses it (by a cell) is visible
    res = grid.resolution
    x0, y0, x1, y1 = known["pillar"]
    shrunk = (x0 + res, y0 + res, x1 - res, y1 - res)
    grown = (x0 - 1.5 * res, y0 - 1.5 * res, x1 + 1.5 * res, y1 + 1.5 * res)
    rows, cols = np.nonzero(grid.cells == FREE)
    centres = grid.world_from_cell(rows, cols)
    p = (start.x, start.y)
    n_shadow = n_clear = 0
    for (cx, cy), r, c in zip(centres, rows, cols):
        if math.hypot(cx - p[0], cy - p[1]) > 5.0:
            continue
        if _segment_hits_rect(p, (cx, cy), shrunk):
            assert not mask[r, c], f"cell at ({cx:.3f}, {cy:.3f}) is behind the pillar but visible"
            n_shadow += 1
        elif not _segment_hits_rect(p, (cx, cy), grown):
            assert mask[r, c], f"cell at ({cx:.3f}, {cy:.3f}) has a clear sight line but is hidden"
            n_clear += 1
    assert n_shadow > 300 and n_clear > 5000
    # the shadow's half-angle seen from the start matches the known answer
    half = known["shadow_half_angle"]
    for ang, hidden in ((0.8 * half, True), (1.25 * half, False)):
        q = (p[0] + 4.0 * math.cos(ang), p[1] + 4.0 * math.sin(ang))
        assert bool(_visible_at(grid, mask, [q])[0]) is (not hidden)


def _wall_map():
    """1 m x 2 m at 0.02 m, free; a one-cell wall at column 50 (x = 1.00-1.02 m)."""
    cells = np.zeros((50, 100), np.uint8)
    cells[:, 50] = OCCUPIED
    return cells


def test_vicinity_rule():
    cells = _wall_map()
    cells[25, 53] = OCCUPIED   # 3 cells (0.06 m) behind the wall: inside the 0.1 m vicinity
    cells[25, 56] = OCCUPIED   # 6 cells (0.12 m) behind: outside it
    grid = OccupancyMap(cells, 0.02)
    robot = (0.51, 0.51)       # the centre of cell (25, 25)
    mask = visibility_mask(grid, robot, VisibilityParams(vicinity_radius=0.1))
    assert mask[25, 50] and mask[25, 53] and not mask[25, 56]
    # only occupied cells are revealed by default: the free cells behind the wall stay hidden
    assert not mask[25, 51] and not mask[25, 52]
    # the vicinity is a disc of 0.1 m = 5 cells around each visible occupied cell (centre to
    # centre): one visible occupied cell with unknown space behind it, hidden cells around
    cells2 = np.zeros((50, 100), np.uint8)
    cells2[:, 51:] = UNKNOWN
    cells2[25, 50] = OCCUPIED
    for rc in ((25, 55), (28, 54), (28, 55), (25, 56)):
        cells2[rc] = OCCUPIED
    m2 = visibility_mask(OccupancyMap(cells2, 0.02), robot, VisibilityParams(vicinity_radius=0.1))
    assert m2[25, 50] and not m2[25, 52]
    assert m2[25, 55] and m2[28, 54]              # 5 cells, and 3-4-5
    assert not m2[28, 55] and not m2[25, 56]      # sqrt(34) and 6 cells
    # every vicinity cell, free included, when asked
    all_states = visibility_mask(grid, robot, VisibilityParams(vicinity_radius=0.1, vicinity_occupied_only=False))
    assert all_states[25, 51] and all_states[25, 55] and not all_states[25, 56]
    # no vicinity: the cell behind the wall is hidden
    none = visibility_mask(grid, robot, VisibilityParams(vicinity_radius=0.0))
    assert mask[25, 50] and not none[25, 53]


def test_small_obstacles_are_seen_through():
    cells = np.zeros((50, 100), np.uint8)
    cells[24:26, 40:42] = OCCUPIED          # a 0.04 m speck (a chair leg) on the robot's row
    grid = OccupancyMap(cells, 0.02)
    robot = (0.51, 0.51)
    mask = visibility_mask(grid, robot)
    assert mask[24:26, 40:42].all()          # the speck itself is visible
    assert mask[24:26, 60:100].all()         # and what lies behind it
    opaque = visibility_mask(grid, robot, VisibilityParams(small_obstacle_size=0.0))
    assert not opaque[25, 60:100].any()
    # an obstacle larger than small_obstacle_size occludes
    big = np.zeros((50, 100), np.uint8)
    big[20:31, 40:42] = OCCUPIED            # 0.22 m long
    m_big = visibility_mask(OccupancyMap(big, 0.02), robot, VisibilityParams(small_obstacle_size=0.2))
    assert not m_big[25, 60:100].any()
    m_big2 = visibility_mask(OccupancyMap(big, 0.02), robot, VisibilityParams(small_obstacle_size=0.25))
    assert m_big2[25, 60:100].all()


def test_small_obstacle_mask_sizes():
    cells = np.zeros((20, 20), np.uint8)
    cells[1, 1] = OCCUPIED                  # 1 cell: 0.02 m
    cells[5:10, 5] = OCCUPIED               # 5 cells tall: 0.10 m
    cells[12, 12] = cells[13, 13] = OCCUPIED  # diagonal neighbours: one 8-connected group, 0.04 m
    m = small_obstacle_mask(cells, 0.02, 0.04)
    assert m[1, 1] and m[12, 12] and m[13, 13] and not m[5:10, 5].any()
    assert small_obstacle_mask(cells, 0.02, 0.10)[5:10, 5].all()
    assert not small_obstacle_mask(cells, 0.02, 0.0).any()


def test_unknown_occludes_by_default_and_range_is_a_disc():
    cells = np.zeros((50, 100), np.uint8)
    cells[:, 50] = UNKNOWN                  # an unobserved gap in a wall
    grid = OccupancyMap(cells, 0.02)
    robot = (0.51, 0.51)
    assert not visibility_mask(grid, robot)[25, 60:].any()
    assert visibility_mask(grid, robot, VisibilityParams(unknown_occludes=False))[25, 60:].all()
    # max range: a free cell whose centre is within range is visible, one beyond it is not
    free = OccupancyMap(np.zeros((50, 100), np.uint8), 0.02)
    m = visibility_mask(free, robot, VisibilityParams(max_range=1.0))
    rows, cols = np.nonzero(np.ones((50, 100), bool))
    d = np.hypot(*(free.world_from_cell(rows, cols) - np.array(robot)).T)
    inside = d <= 1.0 - 1e-9
    assert m[rows[inside], cols[inside]].all()
    assert not m[rows[d > 1.0 + 1e-9], cols[d > 1.0 + 1e-9]].any()


def test_robot_cell_never_blocks_and_outside_the_grid_is_unknown():
    cells = np.zeros((50, 100), np.uint8)
    cells[25, 25] = OCCUPIED
    cells[24:27, 24:27] = OCCUPIED          # the robot stands on a 3 x 3 occupied block
    grid = OccupancyMap(cells, 0.02)
    m = visibility_mask(grid, (0.51, 0.51), VisibilityParams(small_obstacle_size=0.0))
    assert m[25, 25]
    # the rest of the block blocks (only the robot's own cell is passable)
    assert not m[25, 30:].any()
    # beyond the grid is unknown: a robot outside sees nothing, one inside sees all of it
    empty = OccupancyMap(np.zeros((10, 10), np.uint8), 0.1, (0.0, 0.0))
    assert not visibility_mask(empty, (-0.5, 0.5)).any()
    assert visibility_mask(empty, (0.5, 0.5)).all()


def test_validation():
    with pytest.raises(InvalidInputError, match="max_range"):
        VisibilityParams(max_range=0.0)
    with pytest.raises(InvalidInputError, match="vicinity_radius"):
        VisibilityParams(vicinity_radius=-0.1)
    with pytest.raises(InvalidInputError, match="OccupancyMap"):
        visibility_mask(np.zeros((3, 3), np.uint8), (0.0, 0.0))
    with pytest.raises(InvalidInputError, match="pose"):
        visibility_mask(OccupancyMap(np.zeros((3, 3), np.uint8), 0.1), (0.0, 0.0, 0.0, 1.0))
