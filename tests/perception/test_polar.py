import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.polar import (
    PolarGrid,
    local_grid_at,
    occupancy_map_from_polar_grid,
    polar_assignment,
    polar_grid_from_occupancy_map,
    polar_state_from_counts,
    ring_edges,
    rotate,
    view_columns,
    views,
)
from dashkb.perception.sensors import Pose2D

RES = 0.02
HALF = 260  # map half-side [pixels]: more than the window of the recipe's rings (254)


def _unknown_map(fill=UNKNOWN):
    """A (2*HALF+1)^2 map at 0.02 m whose middle pixel's centre is at (0, 0)."""
    side = 2 * HALF + 1
    return OccupancyMap(np.full((side, side), fill, np.uint8), RES, (-(HALF + 0.5) * RES, -(HALF + 0.5) * RES))


def _cell_pixels(a, j, i):
    """Map (row, col) indices of the pixels of polar cell (angle j, ring i) in a _unknown_map."""
    flat = a.pixels[a.cell == j * a.n_rings + i]
    r, c = np.divmod(flat, a.side)
    return r - a.half + HALF, c - a.half + HALF


def test_ring_edges_equal_the_recipe():
    e = ring_edges()
    assert e.shape == (22,)
    # 0.3 m, first ring 0.04 m, each ring 1.15 times wider
    expected = [0.3]
    for k in range(21):
        expected.append(expected[-1] + 0.04 * 1.15 ** k)
    np.testing.assert_allclose(e, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e[:5], [0.3, 0.34, 0.386, 0.4389, 0.499735], atol=1e-9)
    assert e[-1] == pytest.approx(0.3 + 0.04 * (1.15 ** 21 - 1) / 0.15, abs=1e-12)
    assert e[-1] == pytest.approx(5.05, abs=0.005)
    np.testing.assert_allclose(np.diff(e)[1:] / np.diff(e)[:-1], 1.15)


def test_one_percent_rule_on_counts():
    # exactly 1 % is not "more than 1 %"
    assert polar_state_from_counts(2, 0, 200) == UNKNOWN
    assert polar_state_from_counts(3, 0, 200) == OCCUPIED
    assert polar_state_from_counts(0, 2, 200) == UNKNOWN
    assert polar_state_from_counts(0, 3, 200) == FREE
    assert polar_state_from_counts(1, 0, 100) == UNKNOWN
    assert polar_state_from_counts(2, 0, 101) == OCCUPIED
    assert polar_state_from_counts(1, 0, 99) == OCCUPIED
    # occupied wins over free; free needs only more than 1 % too
    assert polar_state_from_counts(3, 197, 200) == OCCUPIED
    assert polar_state_from_counts(2, 198, 200) == FREE
    assert polar_state_from_counts(2, 2, 200) == UNKNOWN
    # a tiny cell: one pixel of four is 25 %
    assert polar_state_from_counts(1, 3, 4) == OCCUPIED
    assert polar_state_from_counts(0, 0, 0) == UNKNOWN
    with pytest.raises(InvalidInputError):
        polar_state_from_counts(3, 3, 5)


def test_one_percent_rule_on_pixel_blocks():
    a = polar_assignment(RES)
    n = a.n_pixels.reshape(56, 21)
    # a cell of exactly 500 pixels: 5 is exactly 1 %, 6 is more
    j, i = (int(v) for v in np.argwhere(n == 500)[0])
    rows, cols = _cell_pixels(a, j, i)
    assert len(rows) == 500
    for k_occ, k_free, want in ((5, 0, UNKNOWN), (6, 0, OCCUPIED), (0, 5, UNKNOWN), (0, 6, FREE),
                                (5, 6, FREE), (6, 494, OCCUPIED), (5, 495, FREE)):
        m = _unknown_map()
        cells = m.cells.copy()
        cells[rows[:k_occ], cols[:k_occ]] = OCCUPIED
        cells[rows[k_occ:k_occ + k_free], cols[k_occ:k_occ + k_free]] = FREE
        p = polar_grid_from_occupancy_map(OccupancyMap(cells, RES, m.origin), (0.0, 0.0), visible=False)
        assert p.cells[j, i] == want, (k_occ, k_free)
        others = np.ones((56, 21), bool)
        others[j, i] = False
        assert (p.cells[others] == UNKNOWN).all()
    # a cell whose pixel count is not a multiple of 100: floor(n / 100) pixels are <= 1 %
    j, i = 3, 17
    rows, cols = _cell_pixels(a, j, i)
    k = len(rows) // 100
    assert len(rows) % 100 != 0 and k >= 1
    for count, want in ((k, UNKNOWN), (k + 1, OCCUPIED)):
        cells = _unknown_map().cells.copy()
        cells[rows[:count], cols[:count]] = OCCUPIED
        p = polar_grid_from_occupancy_map(OccupancyMap(cells, RES, _unknown_map().origin), (0.0, 0.0), visible=False)
        assert p.cells[j, i] == want


def test_pixels_go_to_cells_by_their_centres():
    a = polar_assignment(RES)
    e = ring_edges()
    assert int(a.n_pixels.min()) >= 2  # every cell of the recipe has pixels at 0.02 m
    assert a.n_pixels.sum() == len(a.pixels)
    flat = np.arange(a.side * a.side)
    r, c = np.divmod(flat, a.side)
    dx, dy = (c - a.half) * RES, (r - a.half) * RES
    rad = np.hypot(dx, dy)
    inside = (rad >= e[0]) & (rad < e[-1])
    assert set(a.pixels.tolist()) == set(flat[inside].tolist())
    # brute force: ring and column of 2000 random pixels
    rng = np.random.default_rng(0)
    pick = rng.choice(len(a.pixels), 2000, replace=False)
    for p, cell in zip(a.pixels[pick], a.cell[pick]):
        ring = int(np.sum(e <= rad[p])) - 1
        ang = math.degrees(math.atan2(dy[p], dx[p])) % 360.0
        col = int(((ang + 360 / 112) % 360) // (360 / 56))
        assert cell == col * 21 + ring


def test_columns_and_heading():
    m = _unknown_map(FREE)
    cells = m.cells.copy()
    for x, y in ((1.0, 0.0), (0.0, 2.0), (-3.0, 0.0)):
        r, c = m.cell_from_world(np.array([[x, y]]))
        cells[r[0] - 2:r[0] + 3, c[0] - 2:c[0] + 3] = OCCUPIED
    grid = OccupancyMap(cells, RES, m.origin)
    e = ring_edges()
    ring = lambda d: int(np.searchsorted(e, d, side="right") - 1)  # noqa: E731
    p = polar_grid_from_occupancy_map(grid, (0.0, 0.0), visible=False)
    occ = set(map(tuple, np.argwhere(p.cells == OCCUPIED).tolist()))
    assert (0, ring(1.0)) in occ          # +x: column 0
    assert (14, ring(2.0)) in occ         # +y: column 14 (90 degrees, counter-clockwise)
    assert (28, ring(3.0)) in occ         # -x: column 28
    assert all(j in (0, 14, 28, 55, 1, 13, 15, 27, 29) for j, _ in occ)
    # heading pi/2: +y is straight ahead, +x is to the right (column 42)
    q = polar_grid_from_occupancy_map(grid, Pose2D(0.0, 0.0, math.pi / 2), visible=False)
    assert q.cells[0, ring(2.0)] == OCCUPIED and q.cells[42, ring(1.0)] == OCCUPIED
    assert q.heading == pytest.approx(math.pi / 2)
    # a heading of whole columns is the same as rotating the grid
    k = 5
    r5 = polar_grid_from_occupancy_map(grid, (0.0, 0.0), heading=k * 2 * math.pi / 56, visible=False)
    np.testing.assert_array_equal(r5.cells, rotate(p, k).cells)


def test_views_and_exact_rotation():
    rng = np.random.default_rng(1)
    p = PolarGrid(rng.integers(0, 3, (56, 21)).astype(np.uint8), ring_edges(), heading=0.3)
    v = views(p)
    assert v.shape == (8, 7, 21)
    cols = view_columns()
    assert cols[0].tolist() == [53, 54, 55, 0, 1, 2, 3]
    for k in range(8):
        assert cols[k, 3] == 7 * k
        np.testing.assert_array_equal(v[k], p.cells[cols[k]])
    for m in range(-9, 10):
        rp = rotate(p, 7 * m)
        np.testing.assert_array_equal(views(rp), np.roll(v, -m, axis=0))
        assert rp.heading == pytest.approx(math.remainder(0.3 + m * math.pi / 4, 2 * math.pi))
    for k in (-60, -1, 0, 1, 3, 55, 56, 113):
        rk = rotate(p, k)
        for j in range(56):
            np.testing.assert_array_equal(rk.cells[j], p.cells[(j + k) % 56])
        np.testing.assert_array_equal(rotate(rk, -k).cells, p.cells)
    np.testing.assert_array_equal(rotate(p, 56).cells, p.cells)
    # stacks of grids
    stack = np.stack([p.cells, rotate(p, 7).cells])
    np.testing.assert_array_equal(views(stack)[1], views(rotate(p, 7)))
    with pytest.raises(InvalidInputError):
        rotate(p, 1.5)


def test_cartesian_round_trip_is_exact():
    rng = np.random.default_rng(2)
    for heading in (0.0, 1.0):
        p = PolarGrid(rng.integers(0, 3, (56, 21)).astype(np.uint8), ring_edges(), heading, (1.23, -4.56))
        img = occupancy_map_from_polar_grid(p)
        back = polar_grid_from_occupancy_map(img, (1.23, -4.56), heading=heading, visible=False)
        np.testing.assert_array_equal(back.cells, p.cells)
        assert back.origin == pytest.approx(p.origin)


def test_visibility_comes_first():
    # a 0.2 m wall at x = 1.0 m with free space behind it
    m = _unknown_map(FREE)
    cells = m.cells.copy()
    cells[:, HALF + 50:HALF + 60] = OCCUPIED
    grid = OccupancyMap(cells, RES, m.origin)
    e = ring_edges()
    beyond = int(np.searchsorted(e, 1.6))
    blind = polar_grid_from_occupancy_map(grid, (0.0, 0.0), visible=False)
    seen = polar_grid_from_occupancy_map(grid, (0.0, 0.0))
    assert blind.cells[0, beyond] == FREE
    assert seen.cells[0, beyond] == UNKNOWN
    assert seen.cells[0, int(np.searchsorted(e, 1.0)) - 1] == OCCUPIED
    assert seen.cells[28, beyond] == FREE  # nothing occludes the other way
    # and the local grid drawn for figures is the visible part
    local = local_grid_at(grid, (0.0, 0.0))
    assert local.shape == (2 * polar_assignment().half + 1,) * 2
    assert local.state_at(np.array([[1.5, 0.0]]))[0] == UNKNOWN
    assert local.state_at(np.array([[-1.5, 0.0]]))[0] == FREE


def test_polar_grid_validation():
    with pytest.raises(InvalidInputError, match="ring_edges"):
        PolarGrid(np.zeros((56, 21), np.uint8), np.arange(21.0))
    with pytest.raises(InvalidInputError, match="2-D"):
        PolarGrid(np.zeros((56,), np.uint8), ring_edges())
    with pytest.raises(InvalidInputError, match="0, 1, 2"):
        PolarGrid(np.full((56, 21), 3, np.uint8), ring_edges())
    p = PolarGrid(np.zeros((56, 21), np.uint8), ring_edges())
    with pytest.raises(ValueError):
        p.cells[0, 0] = 1  # read-only
    with pytest.raises(InvalidInputError, match="OccupancyMap"):
        polar_grid_from_occupancy_map(np.zeros((10, 10), np.uint8), (0.0, 0.0))
