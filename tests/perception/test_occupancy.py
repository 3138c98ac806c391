"""Log-odds grids: ray casting against hand-computed cells, the sensor model, thresholds,
likelihood fields, growth, and the copy-on-write particle maps."""

import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.occupancy import (
    InverseSensorModel,
    LogOddsGrid,
    crop_log_odds_grid,
    empty_log_odds_grid,
    grow_log_odds_grid,
    integrate_scan,
    likelihood_field,
    likelihood_field_score,
    log_odds_from_probability,
    occupancy_map_from_log_odds,
    ray_cells,
)
from dashkb.perception.particle_maps import ParticleMaps
from dashkb.perception.sensors import LaserScan, Pose2D

HIT, MISS = 0.85, -0.4


def _scan(ranges, angles, range_max=10.0):
    return LaserScan(0.0, np.array(ranges, float), np.array(angles, float), 0.0, range_max)


def _grid(shape=(6, 8), res=1.0, origin=(0.0, 0.0)):
    return empty_log_odds_grid(res, origin, shape)


# -- traversal --------------------------------------------------------------------------------

def test_ray_cells_hand_computed():
    # from the centre of cell (0, 0) to (3.5, 1.5) at 1 m cells: the segment y = 0.5 + (x-0.5)/3
    # crosses x = 1 at y = 0.667 (cell (0, 1)), then passes exactly through the corner (2, 1):
    # rows first, so (1, 1), then (1, 2), (1, 3)
    rows, cols = ray_cells(np.array([0.5, 0.5]), np.array([3.5, 1.5]), 1.0)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (0, 1), (1, 1), (1, 2), (1, 3)]
    # a shallow ray from (0.1, 0.22) to (4.1, 1.12), slope 0.225: it reaches y = 1 at
    # x = 0.1 + 0.78 / 0.225 = 3.57, in column 3
    rows, cols = ray_cells(np.array([0.1, 0.22]), np.array([4.1, 1.12]), 1.0)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 3), (1, 4)]
    # backwards and down, with an origin and 0.5 m cells
    rows, cols = ray_cells(np.array([1.2, 1.2]), np.array([-0.2, 1.2]), 0.5, origin=(-1.0, -1.0))
    assert rows.tolist() == [4, 4, 4, 4]
    assert cols.tolist() == [4, 3, 2, 1]
    # a single cell
    rows, cols = ray_cells(np.array([0.3, 0.3]), np.array([0.6, 0.7]), 1.0)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0)]


def test_ray_cells_are_connected_and_end_at_the_end_cell():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2)
        rows, cols = ray_cells(a, b, 0.3, origin=(-6.0, -6.0))
        assert (rows[0], cols[0]) == (math.floor((a[1] + 6) / 0.3), math.floor((a[0] + 6) / 0.3))
        assert (rows[-1], cols[-1]) == (math.floor((b[1] + 6) / 0.3), math.floor((b[0] + 6) / 0.3))
        steps = np.abs(np.diff(rows)) + np.abs(np.diff(cols))
        assert (steps == 1).all()  # 4-connected: every cell the segment enters
        # every visited cell is really crossed by the segment (its distance to the segment's
        # line is below half a cell diagonal)
        centres = np.stack([(cols + 0.5) * 0.3 - 6, (rows + 0.5) * 0.3 - 6], axis=1)
        d = b - a
        n = np.array([-d[1], d[0]]) / np.hypot(*d)
        assert (np.abs((centres - a) @ n) <= 0.3 * math.sqrt(0.5) + 1e-9).all()


# -- integration ------------------------------------------------------------------------------

def test_one_beam_marks_free_cells_and_the_hit_cell():
    g = integrate_scan(_grid(), Pose2D(0.5, 0.5, 0.0), _scan([3.0], [0.0]))
    expect = np.zeros((6, 8), np.float32)
    expect[0, 0:3] = MISS
    expect[0, 3] = HIT
    np.testing.assert_allclose(g.log_odds, expect, atol=1e-6)
    assert g.observed.sum() == 4 and g.observed[0, :4].all()
    m = occupancy_map_from_log_odds(g)
    assert m.cells[0, :5].tolist() == [FREE, FREE, FREE, OCCUPIED, UNKNOWN]
    assert (m.cells[1:] == UNKNOWN).all()


def test_diagonal_beam_hand_computed():
    # sensor at (0.5, 0.5) facing 45 deg; beam 45 deg left of that is straight up (+y)
    # and the other beam along +x; cells at 1 m
    pose = Pose2D(0.5, 0.5, math.pi / 4)
    g = integrate_scan(_grid(), pose, _scan([2.0, 3.0], [-math.pi / 4, math.pi / 4]))
    expect = np.zeros((6, 8), np.float32)
    expect[0, 0:2] = MISS  # along +x to (2.5, 0.5): cells (0,0), (0,1) free, (0,2) hit
    expect[0, 2] = HIT
    expect[1:3, 0] = MISS  # along +y to (0.5, 3.5): (1,0), (2,0) free, (3,0) hit
    expect[3, 0] = HIT
    np.testing.assert_allclose(g.log_odds, expect, atol=1e-6)


def test_each_cell_updated_once_per_scan_and_hits_win():
    # three beams through the same first cells; one beam ends where another passes
    pose = Pose2D(0.5, 0.5, 0.0)
    scan = _scan([4.0, 4.0, 2.0], [0.0, 0.0, 0.0])
    g = integrate_scan(_grid(), pose, scan)
    # cells 0, 1: one miss each (not three); cell 2: hit (the short beam), not a miss;
    # cell 3: a miss; cell 4: hit
    np.testing.assert_allclose(g.log_odds[0, :6], [MISS, MISS, HIT, MISS, HIT, 0.0], atol=1e-6)
    # a second scan accumulates and clamps
    model = InverseSensorModel(log_odds_min=-0.7, log_odds_max=1.0)
    for _ in range(3):
        g = integrate_scan(g, pose, _scan([4.0], [0.0]), model=model)
    # cell 2 was a hit once and is a miss three times: 0.85 - 3 * 0.4
    np.testing.assert_allclose(g.log_odds[0, :5], [-0.7, -0.7, HIT + 3 * MISS, -0.7, 1.0], atol=1e-6)


def test_no_return_and_usable_range_caps():
    pose = Pose2D(0.5, 0.5, 0.0)
    model = InverseSensorModel(max_usable_range=3.0, no_return_free_range=2.0)
    # a no-return beam: free up to 2 m (cells 0, 1, 2 -- the cap point 2.5 lies in cell 2), no hit
    g = integrate_scan(_grid(), pose, _scan([np.inf], [0.0]), model=model)
    np.testing.assert_allclose(g.log_odds[0, :5], [MISS, MISS, MISS, 0, 0], atol=1e-6)
    assert g.observed[0].tolist()[:4] == [True, True, True, False]
    # a return at 5 m beyond the usable 3 m: free up to the cut (3.5 -> cells 0..3), no hit
    g = integrate_scan(_grid(), pose, _scan([5.0], [0.0]), model=model)
    np.testing.assert_allclose(g.log_odds[0, :7], [MISS] * 4 + [0, 0, 0], atol=1e-6)
    # no_return_free_range = 0: a no-return beam changes nothing
    g = integrate_scan(_grid(), pose, _scan([np.inf], [0.0]), model=InverseSensorModel(no_return_free_range=0.0))
    assert not g.observed.any()


def test_integrate_copies_unless_told_and_grows():
    g = _grid()
    out = integrate_scan(g, Pose2D(0.5, 0.5, 0.0), _scan([3.0], [0.0]))
    assert not g.observed.any() and out is not g
    same = integrate_scan(g, Pose2D(0.5, 0.5, 0.0), _scan([3.0], [0.0]), copy=False)
    assert same is g and g.observed.any()
    # a beam beyond the grid grows it, keeping the cells (lattice and values)
    big = integrate_scan(g, Pose2D(0.5, 0.5, math.pi), _scan([7.0], [0.0]))
    assert big.shape[1] > g.shape[1]
    ox = big.origin[0]
    assert ox == pytest.approx(-64.0)  # one whole chunk of 64 cells to the left
    col0 = int(round(-ox))
    # the old cells are kept (the sensor's own cell got one more miss from the new beam)
    np.testing.assert_allclose(big.log_odds[0, col0:col0 + 4], [2 * MISS, MISS, MISS, HIT], atol=1e-6)
    hit = big.cell_from_world(np.array([[-6.5, 0.5]]))
    assert big.log_odds[hit[0][0], hit[1][0]] == pytest.approx(HIT)


def test_grow_and_crop_keep_the_lattice():
    g = LogOddsGrid(np.arange(6, dtype=np.float32).reshape(2, 3), np.ones((2, 3), bool), 0.5, (1.0, 2.0))
    assert grow_log_odds_grid(g, 1.1, 2.1, 2.0, 2.9) is g
    big = grow_log_odds_grid(g, -0.9, 2.0, 2.0, 2.9, chunk=4)
    assert big.origin == (-1.0, 2.0) and big.shape == (2, 7)
    np.testing.assert_array_equal(big.log_odds[:, 4:], g.log_odds)
    assert not big.observed[:, :4].any()
    c = crop_log_odds_grid(big, 1.0, 2.0, 2.0, 3.0)
    np.testing.assert_array_equal(c.log_odds, g.log_odds[:, :2])
    pad = crop_log_odds_grid(g, 0.0, 2.0, 1.5, 3.0)
    assert pad.shape == (2, 3) and not pad.observed[:, :2].any() and pad.log_odds[0, 2] == 0.0


def test_thresholds_and_validation():
    g = LogOddsGrid(np.array([[0.7, 0.5, -0.3, -0.1, 0.0]]), np.array([[1, 1, 1, 1, 0]], bool), 1.0)
    cells = occupancy_map_from_log_odds(g, occupied_threshold=0.65, free_threshold=0.45).cells
    # p = 0.668, 0.622, 0.426, 0.475, unobserved
    assert cells.tolist() == [[OCCUPIED, UNKNOWN, FREE, UNKNOWN, UNKNOWN]]
    with pytest.raises(InvalidInputError):
        occupancy_map_from_log_odds(g, occupied_threshold=0.3, free_threshold=0.6)
    with pytest.raises(InvalidInputError):
        LogOddsGrid(np.zeros((2, 2)), np.zeros((3, 2), bool), 1.0)
    with pytest.raises(InvalidInputError):
        InverseSensorModel(log_odds_hit=-1.0)
    assert log_odds_from_probability(0.7) == pytest.approx(math.log(0.7 / 0.3))


def test_likelihood_field_matches_brute_force():
    rng = np.random.default_rng(0)
    cells = np.where(rng.random((15, 12)) < 0.08, OCCUPIED, FREE).astype(np.uint8)
    m = OccupancyMap(cells, 0.2, (-1.0, 0.5))
    f = likelihood_field(m, max_distance=0.9)
    occ = np.argwhere(cells == OCCUPIED)
    for r in range(15):
        for c in range(12):
            d = 0.2 * np.min(np.hypot(occ[:, 0] - r, occ[:, 1] - c))
            assert f.distance[r, c] == pytest.approx(min(d, 0.9), abs=1e-5)
    # the score is maximal at the true pose of a scan whose end points lie on occupied cells
    centres = m.world_from_cell(occ[:, 0], occ[:, 1])
    pose = Pose2D(0.2, 1.7, 0.3)
    local = pose.inverse().transform_points(centres)
    scan = LaserScan(0.0, np.hypot(local[:, 0], local[:, 1]), np.arctan2(local[:, 1], local[:, 0]), 0.0, 50.0)
    order = np.argsort(scan.angles)
    scan = LaserScan(0.0, scan.ranges[order], scan.angles[order], 0.0, 50.0)
    best = likelihood_field_score(f, pose, scan)
    assert best == pytest.approx(len(occ))
    assert likelihood_field_score(f, Pose2D(0.3, 1.7, 0.3), scan) < best


# -- particle maps ----------------------------------------------------------------------------

def _random_scan(rng, n=90):
    ranges = rng.uniform(0.3, 6.0, n)
    ranges[rng.random(n) < 0.1] = np.inf
    return LaserScan(0.0, ranges, np.linspace(-math.pi / 2, math.pi / 2, n), 0.0, 8.0)


def test_particle_maps_equal_dense_integration():
    rng = np.random.default_rng(1)
    model = InverseSensorModel(max_usable_range=5.0, no_return_free_range=2.0)
    pm = ParticleMaps(2, 0.1, tile=8, capacity=16, model=model)  # a tiny pool: it must grow
    dense = empty_log_odds_grid(0.1)
    poses = [Pose2D(0.0, 0.0, 0.0), Pose2D(0.7, -0.4, 0.8), Pose2D(1.5, 0.2, -2.0), Pose2D(-3.0, 2.0, 2.5)]
    from dashkb.perception.occupancy import beam_segments

    for pose in poses:
        scan = _random_scan(rng)
        dense = integrate_scan(dense, pose, scan, model=model)
        s, e, h, _ = beam_segments(pose, scan, model)
        pm.integrate(1, s, e, h)
    x0, x1, y0, y1 = dense.extent
    got = pm.crop(1, x0, y0, x1, y1)
    # the same cells and values, up to a few cells where a beam passes within rounding error
    # of a cell corner (the two grids' origins differ, so their cell coordinates round apart)
    differ = (got.observed != dense.observed) | (np.abs(got.log_odds - dense.log_odds) > 1e-6)
    assert dense.observed.sum() > 1000
    assert differ.sum() <= 3
    assert not pm.crop(0, x0, y0, x1, y1).observed.any()  # particle 0 saw nothing


def test_particle_maps_copy_on_write():
    rng = np.random.default_rng(2)
    pm = ParticleMaps(3, 0.1, tile=16)
    pm.integrate_all(Pose2D(0.0, 0.0, 0.0), _random_scan(rng))
    shared = pm.tiles_in_use()
    assert shared == pm.tiles_referenced(0) == pm.tiles_referenced(2)  # one set for all three
    box = (-8.0, -8.0, 8.0, 8.0)
    before = [pm.crop(i, *box) for i in range(3)]
    from dashkb.perception.occupancy import beam_segments

    s, e, h, _ = beam_segments(Pose2D(0.2, 0.1, 0.3), _random_scan(rng), pm.model)
    pm.integrate(1, s, e, h)
    # particle 1 changed, 0 and 2 did not (the tiles were copied before the write)
    for i in (0, 2):
        np.testing.assert_array_equal(pm.crop(i, *box).log_odds, before[i].log_odds)
        np.testing.assert_array_equal(pm.crop(i, *box).observed, before[i].observed)
    assert not np.allclose(pm.crop(1, *box).log_odds, before[1].log_odds)
    t0, t1 = pm.tables[0], pm.tables[1]
    both = (t0 >= 0) & (t1 >= 0)
    assert (t0[both] == t1[both]).any()      # untouched tiles are still shared
    assert (t0[both] != t1[both]).any()      # touched ones were copied
    # resampling: 0 and 2 become copies of 1; the tiles only they held are freed
    pm.resample(np.array([1, 1, 1]))
    g1 = pm.crop(1, *box)
    for i in (0, 2):
        np.testing.assert_array_equal(pm.crop(i, *box).log_odds, g1.log_odds)
    assert pm.tiles_in_use() == pm.tiles_referenced(1)
    with pytest.raises(InvalidInputError):
        pm.resample(np.array([0, 1]))
