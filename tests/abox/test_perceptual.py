"""The perceptual layer: a window centred on the robot that forgets what lies outside, and its
agreement with a reference map."""

import math

import numpy as np
import pytest

from dashkb.abox.perceptual import (
    PerceptualLayer,
    empty_perceptual_layer,
    integrate_scan_into_layer,
    perceptual_layer_from_grid,
    perceptual_layer_from_slam,
    slide_perceptual_layer,
    window_agreement,
)
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.occupancy import LogOddsGrid
from dashkb.perception.sensors import LaserScan, Pose2D


def _numbered_grid(shape=(400, 500), res=0.05, origin=(-7.013, -3.52)):
    lo = np.arange(shape[0] * shape[1], dtype=np.float32).reshape(shape) * 1e-4
    return LogOddsGrid(lo, np.ones(shape, bool), res, origin)


def test_window_is_centred_on_the_robot():
    g = _numbered_grid()
    rng = np.random.default_rng(0)
    for _ in range(50):
        pose = Pose2D(rng.uniform(-6, 17), rng.uniform(-3, 16), rng.uniform(-3, 3))
        layer = perceptual_layer_from_grid(g, pose, size=10.0)
        assert layer.grid.shape == (200, 200)
        assert layer.robot_cell == (100, 100)
        x0, y0, x1, y1 = layer.bounds
        assert x1 - x0 == pytest.approx(10.0) and y1 - y0 == pytest.approx(10.0)
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        assert np.abs(centre - [pose.x, pose.y]).max() <= 0.05 + 1e-9  # within one cell
        # aligned to the source grid's cells: the values are the grid's own
        r, c = g.cell_from_world(np.array([[x0 + 0.025, y0 + 0.025]]))
        r, c = int(r[0]), int(c[0])
        h, w = g.shape
        inside = layer.grid.observed
        if 0 <= r and 0 <= c and r + 200 <= h and c + 200 <= w:
            np.testing.assert_array_equal(layer.grid.log_odds, g.log_odds[r:r + 200, c:c + 200])
            assert inside.all()
    # another size and resolution
    layer = perceptual_layer_from_grid(LogOddsGrid(np.zeros((50, 50)), np.zeros((50, 50), bool), 0.1), Pose2D(2.5, 2.5, 0),
                                       size=3.0)
    assert layer.grid.shape == (30, 30) and layer.robot_cell == (15, 15)
    with pytest.raises(InvalidInputError):
        perceptual_layer_from_grid(g, Pose2D(0, 0, 0), size=-1.0)


def test_window_forgets_the_outside():
    g = _numbered_grid()
    a = Pose2D(2.0, 3.0, 0.0)
    layer = perceptual_layer_from_grid(g, a)
    # its own copy: changing it leaves the grid alone
    layer.grid.log_odds[:] = -9.0
    assert g.log_odds.max() > 0 and (g.log_odds >= 0).all()
    layer = perceptual_layer_from_grid(g, a)
    assert layer.grid.observed.all()
    # the layer holds exactly the window: nothing of the grid outside it
    assert layer.grid.observed.sum() == 200 * 200 < g.observed.sum()
    # slide 4 m east: the western 4 m are gone, the eastern 4 m came in unknown
    b = Pose2D(6.0, 3.0, 0.0)
    moved = slide_perceptual_layer(layer, b)
    assert moved.robot_cell == (100, 100)
    assert moved.grid.observed[:, :120].all() and not moved.grid.observed[:, 120:].any()
    np.testing.assert_array_equal(moved.grid.log_odds[:, :120], layer.grid.log_odds[:, 80:])
    # and back: what left the window is unknown now, although the robot saw it before
    back = slide_perceptual_layer(moved, a)
    assert not back.grid.observed[:, :80].any()
    assert back.grid.observed[:, 80:].all()
    # far away and back: everything forgotten
    gone = slide_perceptual_layer(slide_perceptual_layer(layer, Pose2D(40.0, 3.0, 0.0)), a)
    assert not gone.grid.observed.any()


def test_scans_into_the_layer_stay_inside_the_window():
    layer = empty_perceptual_layer(Pose2D(0.0, 0.0, 0.0), resolution=0.1, size=4.0)
    assert layer.grid.shape == (40, 40) and layer.known_fraction() == 0.0
    # one beam ending 1.5 m ahead (inside), one 3.5 m to the left (beyond the 2 m half-width)
    scan = LaserScan(1.0, np.array([1.5, 3.5]), np.array([0.0, math.pi / 2]), 0.0, 10.0)
    layer = integrate_scan_into_layer(layer, Pose2D(0.05, 0.05, 0.0), scan)
    m = layer.window
    assert m.state_at(np.array([[1.55, 0.05]])).tolist() == [OCCUPIED]
    assert m.state_at(np.array([[0.95, 0.05], [0.05, 1.85]])).tolist() == [FREE, FREE]
    assert layer.grid.shape == (40, 40) and layer.timestamp == 1.0
    # the far hit is not in the layer (the window ends at y = 2)
    assert layer.bounds[3] == pytest.approx(2.0)
    assert (layer.grid.log_odds <= 0.85 + 1e-6).all() and layer.window.counts()["occupied"] == 1


def test_window_agreement_hand_computed():
    ref_cells = np.array([[FREE, FREE, OCCUPIED, UNKNOWN],
                          [FREE, FREE, OCCUPIED, UNKNOWN],
                          [FREE, FREE, FREE, FREE],
                          [OCCUPIED, OCCUPIED, FREE, FREE]], np.uint8)
    ref = OccupancyMap(ref_cells, 1.0, (0.0, 0.0))
    lo = np.zeros((4, 4), np.float32)
    ob = np.zeros((4, 4), bool)
    # layer: FREE at (0,0) (agrees), FREE at (0,2) (the reference says OCCUPIED),
    # OCCUPIED at (1,2) (agrees), OCCUPIED at (2,2) (reference FREE, next to the occupied
    # (1,2): within a 1 m tolerance), FREE at (0,3) (reference unknown: not compared)
    for (r, c), v in {(0, 0): -2.0, (0, 2): -2.0, (1, 2): 2.0, (2, 2): 2.0, (0, 3): -2.0}.items():
        lo[r, c], ob[r, c] = v, True
    layer = PerceptualLayer(LogOddsGrid(lo, ob, 1.0, (0.0, 0.0)), Pose2D(2.0, 2.0, 0.0), size=4.0)
    a = window_agreement(layer, ref, tolerance=1.0)
    assert (a.window_cells, a.known, a.compared) == (16, 5, 4)
    assert a.agreement == pytest.approx(2 / 4)
    assert a.free_agreement == pytest.approx(1 / 2)
    assert a.occupied_agreement == pytest.approx(1 / 2)
    assert a.occupied_within_tolerance == pytest.approx(1.0)
    assert a.agreement_with_tolerance == pytest.approx(3 / 4)
    # the same layer in a frame shifted by (10, -5) and turned by 90 deg agrees the same once
    # the true pose is given
    t = Pose2D(10.0, -5.0, math.pi / 2)
    moved_pose = t.compose(layer.robot_pose)
    # rebuild the layer's cells in the moved frame: the centre of cell (r, c) goes to
    # (10 - r - 0.5, -5 + c + 0.5), i.e. cell (c, 3 - r) of a grid with origin (6, -5):
    # a clockwise quarter turn of the array
    lo2 = np.rot90(lo, k=-1).copy()
    ob2 = np.rot90(ob, k=-1).copy()
    g2 = LogOddsGrid(lo2, ob2, 1.0, (10.0 - 4.0, -5.0))
    layer2 = PerceptualLayer(g2, moved_pose, size=4.0)
    b = window_agreement(layer2, ref, reference_pose=layer.robot_pose, tolerance=1.0)
    assert b == a


def test_perceptual_layer_from_slam_and_agreement_on_a_tiny_world():
    from dashkb.perception.tiny_worlds import tiny_world
    from dashkb.perception.simulator import OdometryNoise, grid_path, simulate_drive
    from dashkb.perception.slam import RbpfSlam, SlamConfig

    world = tiny_world("office_corridor")
    start = world.meta["start_pose"]
    route = grid_path(world.map, (start.x, start.y), (6.5, 1.1))
    stream = simulate_drive(world.map, route, odometry_noise=OdometryNoise(), rng=0, scan_rate=2.0)
    slam = RbpfSlam(SlamConfig(particles=5, linear_update=0.3, angular_update=0.3), rng=0)
    with pytest.raises(InvalidInputError):
        perceptual_layer_from_slam(slam)
    last = None
    for msg in stream:
        if slam.add(msg):
            last = msg
    layer = perceptual_layer_from_slam(slam, size=4.0, timestamp=last.timestamp)
    assert layer.grid.shape == (80, 80) and layer.robot_cell == (40, 40)
    assert layer.robot_pose == slam.best_pose()
    x0, y0, x1, y1 = layer.bounds
    np.testing.assert_array_equal(layer.grid.log_odds, slam.best_crop(x0 + 0.01, y0 + 0.01, x1 - 0.01, y1 - 0.01).log_odds)
    a = window_agreement(layer, world.map, reference_pose=last.reference_pose)
    assert a.compared > 1000
    assert a.free_agreement > 0.93  # misses: free cells along walls, off by a cell
    assert a.agreement_with_tolerance > 0.93
    assert a.occupied_within_tolerance > 0.9
    # against a wrong place (the window taken 1.5 m off) the agreement drops
    off = Pose2D(last.reference_pose.x, last.reference_pose.y - 1.5, last.reference_pose.theta + 0.5)
    assert window_agreement(layer, world.map, reference_pose=off).agreement_with_tolerance < a.agreement_with_tolerance - 0.1
