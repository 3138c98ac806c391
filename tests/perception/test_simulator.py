import json
import math
import warnings

import numpy as np
import pytest

from dashkb.errors import InvalidInputError, NoPathError
from dashkb.perception.demo import png_name_from_world, simulate_world_drive
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, load_map_yaml, save_map_yaml
from dashkb.perception.raycast import cast_rays_batch, distance_field_from_map
from dashkb.perception.sensors import LaserScan, Odometry
from dashkb.perception.simulator import (
    LaserConfig,
    OdometryNoise,
    grid_path,
    path_grid_from_map,
    route_through_rooms,
    simulate_drive,
)
from dashkb.perception.world import Room, World

RES = 0.05
CHEAP_LASER = LaserConfig(fov=0.2, n_beams=2, range_sigma=0.0, dropout=0.0)


def _rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _free(cells, x0, y0, x1, y1):
    cells[int(round(y0 / RES)): int(round(y1 / RES)), int(round(x0 / RES)): int(round(x1 / RES))] = FREE


def _world(door_b=1.0):
    """12 m x 6 m: a corridor along the bottom, rooms A and B above it, each with a door.

    Walls are a ring of OCCUPIED cells around the free space; beyond them UNKNOWN.
    """
    cells = np.full((120, 240), UNKNOWN, np.uint8)
    _free(cells, 0.5, 0.5, 11.5, 2.5)   # corridor
    _free(cells, 0.5, 3.0, 5.5, 5.5)    # room A
    _free(cells, 6.0, 3.0, 11.5, 5.5)   # room B
    _free(cells, 2.0, 2.5, 3.0, 3.0)    # door A (1 m)
    if door_b > 0:
        _free(cells, 8.0, 2.5, 8.0 + door_b, 3.0)
    free = cells == FREE
    ring = np.zeros_like(free)
    ring[1:-1, 1:-1] = (free[:-2, 1:-1] | free[2:, 1:-1] | free[1:-1, :-2] | free[1:-1, 2:]) & ~free[1:-1, 1:-1]
    cells[ring] = OCCUPIED
    rooms = (
        Room("1-CR-1", "CR", _rect(0.5, 0.5, 11.5, 2.5)),
        Room("1-1PO-1", "1PO", _rect(0.5, 3.0, 5.5, 5.5)),
        Room("1-1PO-2", "1PO", _rect(6.0, 3.0, 11.5, 5.5)),
        Room("1-DW-1", "DW", _rect(2.0, 2.4, 3.0, 3.1)),
    )
    return World("test-two-rooms", OccupancyMap(cells, RES, (0.0, 0.0), name="test"), rooms)


def _clearance(grid: OccupancyMap, pts: np.ndarray) -> np.ndarray:
    """Brute force: distance [m] from each point to the nearest non-free cell square (or the
    map's outside)."""
    rows, cols = np.nonzero(grid.cells != FREE)
    x0 = grid.origin[0] + cols * grid.resolution
    y0 = grid.origin[1] + rows * grid.resolution
    out = np.empty(len(pts))
    ex0, ex1, ey0, ey1 = grid.extent
    for i, (x, y) in enumerate(pts):
        dx = np.maximum(np.maximum(x0 - x, x - (x0 + grid.resolution)), 0.0)
        dy = np.maximum(np.maximum(y0 - y, y - (y0 + grid.resolution)), 0.0)
        out[i] = min(np.hypot(dx, dy).min(), x - ex0, ex1 - x, y - ey0, ey1 - y)
    return out


def _dense(path: np.ndarray, step: float = 0.01) -> np.ndarray:
    pts = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / step)))
        pts.append(a + (np.arange(1, n + 1)[:, None] / n) * (b - a))
    return np.vstack(pts)


# -- laser ---------------------------------------------------------------------------------------

def test_laser_config_defaults_and_layout():
    cfg = LaserConfig()
    assert (cfg.fov, cfg.n_beams, cfg.max_range, cfg.range_sigma, cfg.dropout) == (math.pi, 361, 30.0, 0.01, 0.01)
    a = cfg.angles
    assert a[0] == pytest.approx(-math.pi / 2) and a[-1] == pytest.approx(math.pi / 2)
    omni = LaserConfig(fov=2 * math.pi, n_beams=360)
    step = np.diff(omni.angles)
    assert np.allclose(step, math.radians(1.0)) and omni.angles[-1] == pytest.approx(math.pi - math.radians(1))
    for bad in (dict(n_beams=1), dict(fov=7.0), dict(dropout=1.0), dict(range_min=40.0), dict(range_sigma=-1.0)):
        with pytest.raises(InvalidInputError, match="LaserConfig"):
            LaserConfig(**bad)


def test_range_noise_statistics():
    sigma = 0.03
    cfg = LaserConfig(range_sigma=sigma, dropout=0.0)
    true = np.full(40_000, 3.0)
    err = cfg.noisy_ranges(true, rng=1) - true
    assert abs(err.mean()) < 4 * sigma / math.sqrt(true.size)
    assert err.std() == pytest.approx(sigma, rel=0.03)
    # the limits: below range_min and at/after max_range become no return
    near = cfg.noisy_ranges(np.array([0.01, 29.999999, np.inf]), rng=2)
    assert np.isinf(near[0]) and np.isinf(near[2])


def test_scan_noise_in_a_drive_has_the_configured_statistics():
    w = _world()
    sigma = 0.02
    laser = LaserConfig(range_sigma=sigma, dropout=0.0)
    route = np.array([[1.0, 1.5], [11.0, 1.5]])
    scans = [m for m in simulate_drive(w, route, laser=laser, rng=5, max_scans=60) if isinstance(m, LaserScan)]
    poses = np.array([s.reference_pose.as_array() for s in scans])
    true = cast_rays_batch(w.map, poses, laser.angles, laser.max_range)
    got = np.array([s.ranges for s in scans])
    both = np.isfinite(true) & np.isfinite(got)
    assert both.mean() > 0.95
    err = (got - true)[both]
    assert abs(err.mean()) < 4 * sigma / math.sqrt(err.size)
    assert err.std() == pytest.approx(sigma, rel=0.05)


def test_dropout_fraction():
    w = _world()
    laser = LaserConfig(range_sigma=0.0, dropout=0.2)
    route = np.array([[1.0, 1.5], [11.0, 1.5]])
    scans = [m for m in simulate_drive(w, route, laser=laser, rng=3, max_scans=60) if isinstance(m, LaserScan)]
    poses = np.array([s.reference_pose.as_array() for s in scans])
    true = cast_rays_batch(w.map, poses, laser.angles, laser.max_range)
    got = np.array([s.ranges for s in scans])
    hit = np.isfinite(true)
    frac = np.isinf(got[hit]).mean()
    n = hit.sum()
    assert abs(frac - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    # beams not dropped return the true range exactly (no noise configured)
    kept = hit & np.isfinite(got)
    np.testing.assert_allclose(got[kept], true[kept], atol=1e-12)


# -- odometry -------------------------------------------------------------------------------------

def test_zero_noise_odometry_equals_true_pose():
    w = _world()
    route = grid_path(w.map, (1.0, 1.0), (9.0, 4.5))
    msgs = list(simulate_drive(w, route, laser=CHEAP_LASER, odometry_noise=OdometryNoise.zero(), rng=0))
    odo = [m for m in msgs if isinstance(m, Odometry)]
    assert len(odo) > 100
    for m in odo:
        assert m.pose.x == pytest.approx(m.reference_pose.x, abs=1e-9)
        assert m.pose.y == pytest.approx(m.reference_pose.y, abs=1e-9)
        assert abs(math.remainder(m.pose.theta - m.reference_pose.theta, 2 * math.pi)) < 1e-9


def _final_error(route, noise, seed, world=None, laser=CHEAP_LASER):
    w = world or _world()
    odo = [m for m in simulate_drive(w, route, laser=laser, odometry_noise=noise, rng=seed)
           if isinstance(m, Odometry)]
    return odo


def test_systematic_drift_grows_with_distance_as_computed():
    w = _world()
    route = np.array([[1.0, 1.5], [11.0, 1.5]])  # 10 m straight
    kappa = 0.01  # [rad/m]
    noise = OdometryNoise(0, 0, 0, 0, heading_drift=kappa)
    odo = _final_error(route, noise, 0, w)
    s = np.array([m.reference_pose.x - 1.0 for m in odo])
    err = np.array([math.hypot(m.pose.x - m.reference_pose.x, m.pose.y - m.reference_pose.y) for m in odo])
    assert (np.diff(err) >= -1e-12).all() and err[-1] > 0.4
    # a constant curvature kappa: after L metres the error is |(L - sin(kL)/k, (1 - cos(kL))/k)|
    L = s[-1]
    expected = math.hypot(L - math.sin(kappa * L) / kappa, (1 - math.cos(kappa * L)) / kappa)
    assert err[-1] == pytest.approx(expected, rel=0.01)
    assert abs(math.remainder(odo[-1].pose.theta - odo[-1].reference_pose.theta, 2 * math.pi)) == pytest.approx(kappa * L, rel=1e-6)
    # a scale error: odometry reads 5 % long
    odo = _final_error(route, OdometryNoise(0, 0, 0, 0, trans_scale=1.05), 0, w)
    assert odo[-1].pose.x - 1.0 == pytest.approx(1.05 * 10.0, abs=1e-9)


def test_random_drift_grows_with_distance():
    w = _world()
    route = np.array([[1.0, 1.5], [11.0, 1.5]])
    near, far = [], []
    for seed in range(30):
        odo = _final_error(route, OdometryNoise(), seed, w)
        errs = [math.hypot(m.pose.x - m.reference_pose.x, m.pose.y - m.reference_pose.y) for m in odo]
        near.append(errs[len(errs) // 4])  # after 2.5 m
        far.append(errs[-1])               # after 10 m
    assert np.mean(far) > 2.0 * np.mean(near) > 0


def test_translation_noise_variance_matches_the_model():
    # only trans_from_trans: along-track error ~ N(0, alpha3 * L), independent of the rate
    w = _world()
    route = np.array([[1.0, 1.5], [11.0, 1.5]])
    alpha3 = 4e-4
    errs = []
    for seed in range(80):
        odo = _final_error(route, OdometryNoise(0, 0, alpha3, 0), seed, w)
        errs.append(odo[-1].pose.x - odo[-1].reference_pose.x)
    assert np.var(errs) == pytest.approx(alpha3 * 10.0, rel=0.4)
    assert abs(np.mean(errs)) < 4 * math.sqrt(alpha3 * 10.0 / 80)


# -- paths ----------------------------------------------------------------------------------------

def test_grid_path_is_collision_free_and_joins_start_and_goal():
    w = _world()
    start, goal = (1.0, 4.5), (10.5, 4.0)  # room A to room B, through the corridor
    path = grid_path(w.map, start, goal, robot_radius=0.2, resolution=0.1)
    assert path[0].tolist() == list(start) and path[-1].tolist() == list(goal)
    assert _clearance(w.map, _dense(path)).min() >= 0.2
    # the path must go down through door A and up through door B
    assert _dense(path)[:, 1].min() < 2.5
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert 10.0 < length < 16.0  # shortcut: not much longer than the way through both doors
    # the same with a prebuilt grid
    pg = path_grid_from_map(w.map, robot_radius=0.2, resolution=0.1)
    np.testing.assert_allclose(grid_path(pg, start, goal), path)


def test_grid_path_errors_name_start_and_goal():
    w = _world(door_b=0.0)  # room B is closed
    with pytest.raises(NoPathError, match=r"start \(1\.000, 4\.500\).*goal \(10\.500, 4\.000\)"):
        grid_path(w.map, (1.0, 4.5), (10.5, 4.0))
    with pytest.raises(NoPathError, match=r"start \(5\.750, 4\.000\) m is not in free space"):
        grid_path(w.map, (5.75, 4.0), (1.0, 1.0))  # inside the wall between A and B
    with pytest.raises(NoPathError, match=r"goal \(1\.000, 0\.550\) m is not in free space"):
        grid_path(w.map, (1.0, 1.5), (1.0, 0.55))  # 5 cm from the wall: no room for the robot
    narrow = _world(door_b=0.3)
    with pytest.raises(NoPathError, match="separate free regions"):
        grid_path(narrow.map, (1.0, 4.5), (10.5, 4.0), robot_radius=0.2)
    with pytest.raises(InvalidInputError, match="start_xy"):
        grid_path(w.map, (1.0,), (1.0, 1.0))


def test_route_visits_every_room_collision_free():
    w = _world()
    route = route_through_rooms(w, start_xy=(1.0, 1.0))
    assert route[0].tolist() == [1.0, 1.0]
    dense = _dense(route)
    for room in w.rooms:
        assert room.contains(dense).any(), room.id
    assert _clearance(w.map, dense).min() >= 0.2
    # a default start is drawn with rng: reproducible
    np.testing.assert_allclose(route_through_rooms(w, rng=4), route_through_rooms(w, rng=4))


def test_route_warns_about_unreachable_rooms():
    w = _world(door_b=0.0)
    with pytest.warns(UserWarning, match="1-1PO-2"):
        route = route_through_rooms(w, start_xy=(1.0, 1.0))
    dense = _dense(route)
    assert w.rooms[1].contains(dense).any() and not w.rooms[2].contains(dense).any()


# -- the stream -----------------------------------------------------------------------------------

def test_stream_is_time_ordered_with_both_types_and_meta():
    w = _world()
    route = grid_path(w.map, (1.0, 1.0), (4.0, 4.5))
    laser = LaserConfig(n_beams=181)
    stream = simulate_drive(w, route, laser=laser, speed=0.8, scan_rate=5.0, odom_rate=25.0, rng=0)
    meta = stream.meta
    assert meta["laser"] == {"fov": math.pi, "n_beams": 181, "max_range": 30.0, "range_min": 0.05,
                             "range_sigma": 0.01, "dropout": 0.01}
    assert set(meta["odometry_noise"]) >= {"rot_from_rot", "rot_from_trans", "trans_from_trans", "trans_from_rot"}
    assert meta["route_length_m"] == pytest.approx(np.hypot(*np.diff(route, axis=0).T).sum())
    msgs = list(stream)
    times = [m.timestamp for m in msgs]
    assert times == sorted(times)
    scans = [m for m in msgs if isinstance(m, LaserScan)]
    odo = [m for m in msgs if isinstance(m, Odometry)]
    assert len(scans) == meta["scans"] == int(math.floor(meta["duration_s"] * 5.0 + 1e-9)) + 1
    assert len(odo) == meta["odometry"] == int(math.floor(meta["duration_s"] * 25.0 + 1e-9)) + 1
    assert isinstance(msgs[0], Odometry) and msgs[0].timestamp == 0.0 and isinstance(msgs[1], LaserScan)
    assert scans[1].timestamp == pytest.approx(0.2)
    assert all(s.n_beams == 181 and s.reference_pose is not None for s in scans)
    # the robot starts at the first waypoint facing the first segment and ends at the last
    first, last = odo[0].reference_pose, odo[-1].reference_pose
    seg = route[1] - route[0]
    assert (first.x, first.y) == pytest.approx(tuple(route[0]))
    assert first.theta == pytest.approx(math.atan2(seg[1], seg[0]))
    assert math.hypot(last.x - route[-1][0], last.y - route[-1][1]) <= 0.8 / 25.0 + 1e-9  # within a period
    # constant speed while driving: consecutive odometry positions at most speed/rate apart
    ref = np.array([[m.reference_pose.x, m.reference_pose.y] for m in odo])
    assert np.hypot(*np.diff(ref, axis=0).T).max() <= 0.8 / 25.0 + 1e-9
    assert stream.source == "simulator:test-two-rooms"


def test_max_scans_and_validation():
    w = _world()
    route = np.array([[1.0, 1.5], [11.0, 1.5]])
    msgs = list(simulate_drive(w, route, laser=CHEAP_LASER, max_scans=7, rng=0))
    scans = [m for m in msgs if isinstance(m, LaserScan)]
    assert len(scans) == 7 and msgs[-1] is scans[-1]
    assert max(m.timestamp for m in msgs) == pytest.approx(0.6)
    with pytest.raises(InvalidInputError, match=r"waypoints must have shape \(K>=1, 2\)"):
        simulate_drive(w, np.zeros((3, 3)))
    with pytest.raises(InvalidInputError, match="speed"):
        simulate_drive(w, route, speed=0.0)
    with pytest.raises(InvalidInputError, match="unknown must be one of"):
        simulate_drive(w, route, unknown="sometimes")
    with pytest.raises(InvalidInputError, match="OdometryNoise.trans_scale"):
        OdometryNoise(trans_scale=0.0)
    other = distance_field_from_map(OccupancyMap(np.zeros((10, 10), np.uint8), RES))
    with pytest.raises(InvalidInputError, match="field was built for another map"):
        simulate_drive(w, route, field=other)


def test_stream_is_lazy():
    w = _world()
    route = np.array([[1.0, 1.5], [11.0, 1.5], [1.0, 1.5]] * 20)  # a long back-and-forth
    stream = simulate_drive(w, route, laser=CHEAP_LASER, rng=0, chunk=16)
    first = [next(stream) for _ in range(5)]
    assert [type(m).__name__ for m in first][:2] == ["Odometry", "LaserScan"]
    assert stream.meta["scans"] > 7000  # planned, not computed


# -- real data ------------------------------------------------------------------------------------

def _floor5():
    yaml = default_data_dir() / "cold-graphspn" / "groundtruth" / "Stockholm" / "floor5" / "map.yaml"
    if not yaml.is_file():
        pytest.skip(f"COLD floor 5 map absent ({yaml})")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # map.yaml names map.pgm; map.png is used
        return load_map_yaml(yaml)


def test_real_cold_floor5_short_drive_stays_on_free_cells():
    grid = _floor5()
    field = distance_field_from_map(grid)
    pg = path_grid_from_map(grid, field=field)
    # the traversable points nearest to two points of the corridor, 8 m apart
    centres = pg.centres(np.arange(pg.graph.shape[0]))
    start, goal = (centres[np.argmin(np.hypot(*(centres - p).T))] for p in ((-3.0, 0.0), (-3.0, 8.0)))
    assert np.hypot(*(start - (-3.0, 0.0))) < 0.5 and np.hypot(*(goal - (-3.0, 8.0))) < 0.5
    path = grid_path(pg, start, goal)
    laser = LaserConfig(fov=2 * math.pi, n_beams=360, range_sigma=0.0)
    stream = simulate_drive(grid, path, laser=laser, field=field, rng=0, max_scans=40)
    msgs = list(stream)
    scans = [m for m in msgs if isinstance(m, LaserScan)]
    assert len(scans) == 40
    poses = np.array([[m.reference_pose.x, m.reference_pose.y] for m in msgs])
    assert (grid.state_at(poses) == FREE).all()
    assert (grid.state_at(_dense(path)) == FREE).all()
    hits = np.array([s.hit_mask.mean() for s in scans])
    assert hits.mean() > 0.9  # a corridor: walls all round within 30 m
    # every return ends where its beam reaches a non-free cell (one of the cells touching the
    # end point; a beam through a cell corner counts as hitting it), and just before, it was free
    for s in scans[::5]:
        m = s.hit_mask
        p = s.reference_pose
        a = p.theta + s.angles[m]
        d = np.stack([np.cos(a), np.sin(a)], axis=1)
        r = s.ranges[m][:, None]
        end = np.array([p.x, p.y]) + r * d
        touching = np.zeros(len(end), bool)
        for off in ((1e-6, 1e-6), (1e-6, -1e-6), (-1e-6, 1e-6), (-1e-6, -1e-6)):
            touching |= grid.state_at(end + off) != FREE
        assert touching.all()
        assert (grid.state_at(np.array([p.x, p.y]) + (r - 1e-6) * d) == FREE).all()


def test_simulate_world_drive_writes_the_png(tmp_path):
    w = _world()
    yaml = save_map_yaml(w.map, tmp_path / "floor" / "map.yaml")
    seg = lambda a, b: [[float(a[0]), float(a[1]), 0.0], [float(b[0]), float(b[1]), 0.0]]
    rooms = {r.id: {"outline": [seg(r.polygon[i], r.polygon[(i + 1) % len(r.polygon)])
                                for i in range(len(r.polygon))]} for r in w.rooms}
    (yaml.parent / "labels.json").write_text(json.dumps({"rooms": rooms}))
    out = tmp_path / "out"
    summary = simulate_world_drive(str(yaml), out, seed=1, max_scans=30)
    png = out / png_name_from_world(str(yaml))
    assert summary["png"] == str(png) and png.is_file() and png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["scans"] == 30 and summary["odometry"] == 59 and summary["rooms"] == 4
    assert summary["distance_m"] == pytest.approx(2.9 * 0.5, rel=0.05) or summary["distance_m"] < 1.45
    for key in ("world", "wall_s", "scans_per_s", "final_odometry_drift_m", "route_length_m"):
        assert key in summary
    assert summary["final_odometry_drift_m"] >= 0.0
    # a map without labels: the drive visits a few random points instead
    bare = save_map_yaml(w.map, tmp_path / "bare" / "map.yaml")
    s2 = simulate_world_drive(str(bare), out, seed=2, max_scans=5)
    assert s2["rooms"] == 0 and s2["scans"] == 5


def test_path_grid_nearest_node_is_the_nearest_clear_cell_within_reach():
    """Two 1 m free squares 0.5 m apart: from a point in the wall between them, the nearest
    clear cell is in the left square; limited to the right square's component, it is farther."""
    from dashkb.perception.simulator import path_grid_from_map

    cells = np.full((20, 50), OCCUPIED, np.uint8)
    cells[:, :20] = FREE       # x in [0, 1) m
    cells[:, 30:] = FREE       # x in [1.5, 2.5) m
    pg = path_grid_from_map(OccupancyMap(cells, 0.05), robot_radius=0.1, resolution=0.1)
    point = np.array([1.1, 0.5])
    assert pg.node_at(point) < 0
    n = pg.nearest_node(point, 1.0)
    c = pg.centres([n])[0]
    every = np.linalg.norm(pg.centres(np.arange(pg.cell_of_node.size)) - point, axis=1)
    assert c[0] < 1.0 and np.linalg.norm(c - point) == pytest.approx(every.min())  # brute force
    right = pg.component[pg.node_at([2.0, 0.5])]
    m = pg.nearest_node(point, 1.0, component=int(right))
    assert pg.component[m] == right and pg.centres([m])[0][0] > 1.5
    assert pg.nearest_node(point, 0.05) == -1
