"""Graph SLAM: GTSAM closes a simulated loop; a drive without odometry is followed from the
scans alone; a false closure is kept from bending the map; `dashkb map --slam graph`."""

import json
import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.pose_graph import GraphSlam, GraphSlamConfig
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream, wrap_angle
from dashkb.perception.slam import run_slam


def _loop_world() -> OccupancyMap:
    """A 2 m wide corridor around a 10 x 10 m block, with alcoves and pillars along the walls
    (so that a corridor is not the same everywhere)."""
    res = 0.05
    n = int(16 / res)
    cells = np.full((n, n), OCCUPIED, np.uint8)

    def box(x0, y0, x1, y1, v):
        cells[int(y0 / res):int(y1 / res), int(x0 / res):int(x1 / res)] = v

    box(1.0, 1.0, 15.0, 15.0, FREE)
    box(3.0, 3.0, 13.0, 13.0, OCCUPIED)
    rng = np.random.default_rng(5)
    for _ in range(30):  # alcoves in the inner block
        x, y = rng.uniform(3.0, 12.5, 2)
        side = rng.integers(4)
        if side == 0:
            box(x, 3.0, x + 0.5, 3.4, FREE)
        elif side == 1:
            box(x, 12.6, x + 0.5, 13.0, FREE)
        elif side == 2:
            box(3.0, y, 3.4, y + 0.5, FREE)
        else:
            box(12.6, y, 13.0, y + 0.5, FREE)
    for x, y in [(1.0, 6.0), (1.0, 10.0), (14.7, 8.0), (14.7, 11.5), (6.0, 1.0), (9.0, 14.7), (9.0, 1.0)]:
        box(x, y, x + 0.3, y + 0.3, OCCUPIED)
    return OccupancyMap(cells, res, (0.0, 0.0), name="loop")


def _path(laps, step):
    """Poses along the corridor's centre line, counter-clockwise, turning at each corner in
    three 30-degree steps on the spot."""
    corners = [(2.0, 2.0), (14.0, 2.0), (14.0, 14.0), (2.0, 14.0)]
    out = []
    total = laps * 48.0
    s, th = 0.0, 0.0
    while s <= total + 1e-9:
        seg = int(s // 12.0)
        a, b = np.array(corners[seg % 4]), np.array(corners[(seg + 1) % 4])
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        while abs(wrap_angle(heading - th)) > 1e-6:
            th = float(wrap_angle(th + math.copysign(min(math.radians(30), abs(wrap_angle(heading - th))),
                                                     wrap_angle(heading - th))))
            out.append((*out[-1][:2], th) if out else (a[0], a[1], th))
        xy = a + (s - 12.0 * seg) / 12.0 * (b - a)
        out.append((xy[0], xy[1], th))
        s += step
    return out


def _drive(world, *, laps=1.25, step=0.5, drift_deg_per_m=3.0, noise=0.02, seed=0):
    """Truth along :func:`_path`; odometry with heading drift; noisy ranges."""
    from dashkb.perception.raycast import cast_rays

    rng = np.random.default_rng(seed)
    path = _path(laps, step)
    angles = np.radians(np.arange(-90.0, 90.5, 1.0))
    msgs = []
    odo = np.array(path[0])
    prev = np.array(path[0])
    for k, p in enumerate(path):
        p = np.array(p)
        if k:
            d = Pose2D(*prev).inverse().compose(Pose2D(*p))
            dist = math.hypot(d.x, d.y)
            d = Pose2D(d.x, d.y, d.theta + math.radians(drift_deg_per_m) * dist)
            odo = Pose2D(*odo).compose(d).as_array()
        prev = p
        msgs.append(Odometry(float(k), Pose2D(*odo)))
        r = cast_rays(world, (p[0], p[1]), angles + p[2], 20.0)
        r = np.where(np.isfinite(r), r + rng.normal(0.0, noise, r.shape), r)
        msgs.append(LaserScan(k + 0.5, np.maximum(r, 0.0), angles, 0.0, 20.0, reference_pose=Pose2D(*p)))
    return msgs


def _end_error(result):
    est, ref = result.poses, result.reference
    # the estimate starts at the first odometry pose = the truth
    return float(np.hypot(*(est[-1, :2] - ref[-1, :2])))


@pytest.fixture(scope="module")
def world():
    return _loop_world()


@pytest.fixture(scope="module")
def closed_loop(world):
    """The drive of :func:`_drive` and the graph SLAM that ran it, with its result."""
    msgs = _drive(world)
    slam = GraphSlam(GraphSlamConfig())
    return msgs, slam, run_slam(SensorStream(list(msgs)), slam, progress=False)


def test_gtsam_closes_a_simulated_loop(closed_loop):
    msgs, _, closed = closed_loop
    assert closed.method == "graph"
    assert closed.stats["loop_closures"] >= 1
    assert closed.stats["loops_rejected"] == 0
    # without loop closure (no candidate is ever near enough) the same drive drifts further
    open_ = run_slam(SensorStream(list(msgs)), GraphSlamConfig(loop_radius=1e-6), progress=False)
    assert open_.stats["loop_closures"] == 0
    e_closed, e_open = _end_error(closed), _end_error(open_)
    assert e_closed < 0.15
    assert e_closed < e_open
    # the odometry's own error at the end is metres
    assert float(np.hypot(*(closed.odometry[-1, :2] - closed.reference[-1, :2]))) > 1.5


def test_scans_alone_follow_a_drive_without_odometry(world):
    msgs = [m for m in _drive(world, laps=0.6) if isinstance(m, LaserScan)]
    slam = GraphSlam()
    for m in msgs:
        slam.add(m)
    assert slam.processed == len(msgs)  # no odometry: every scan is a node
    traj = slam.trajectory()
    ref = np.array([m.reference_pose.as_array() for m in msgs])
    # the estimate starts at the origin: compare in the frame of the first pose
    est = np.array([Pose2D(*traj[0]).inverse().compose(Pose2D(*p)).as_array() for p in traj])
    tru = np.array([Pose2D(*ref[0]).inverse().compose(Pose2D(*p)).as_array() for p in ref])
    assert np.hypot(*(est[:, :2] - tru[:, :2]).T).max() < 0.3
    assert np.abs(wrap_angle(est[:, 2] - tru[:, 2])).max() < math.radians(3.0)
    assert slam.best_grid().observed.sum() > 10000


def test_config_is_validated():
    with pytest.raises(InvalidInputError, match="search_linear"):
        GraphSlamConfig(search_linear=0.0)
    with pytest.raises(InvalidInputError, match="edge_sigma"):
        GraphSlamConfig(edge_sigma=(0.1, 0.1))


def test_cli_map_graph_is_the_default(tmp_path, capsys):
    from dashkb.cli import main
    from dashkb.perception.io import default_data_dir

    log = default_data_dir() / "carmen-radish-corrected" / "aces-corrected.log.gz"
    if not log.is_file():
        pytest.skip(f"{log} absent")
    js = tmp_path / "map.json"
    assert main(["map", str(log), "--out", str(tmp_path / "out"), "--max-scans", "40", "--json", str(js)]) == 0
    data = json.loads(js.read_text())
    assert data["method"] == "graph" and data["particles"] is None
    from tests.cli_docs import assert_json_documented

    assert_json_documented("map", data)
    assert data["scans"] == 40 and 30 <= data["processed"] <= 40
    assert data["slam"]["trans_err_m"]["mean"] < 0.5 * data["odometry"]["trans_err_m"]["mean"]
    assert isinstance(data["warnings"], list) and set(data["stats"]) >= {"loop_closures", "loops_rejected"}
    assert (tmp_path / "out" / "map.pgm").is_file()
    assert "graph SLAM" in capsys.readouterr().out
    assert main(["map", str(log), "--out", str(tmp_path / "x"), "--particles", "3"]) != 0
    assert "--particles apply to --slam rbpf only" in capsys.readouterr().err


def _olson_by_hand(poses, log_w):
    """Olson's K / s - u u^T / s^2 written out over the poses, one at a time."""
    w = [math.exp(v - max(log_w)) for v in log_w]
    s = sum(w)
    u = [sum(wi * p[d] for wi, p in zip(w, poses)) for d in range(len(poses[0]))]
    return np.array([[sum(wi * p[a] * p[b] for wi, p in zip(w, poses)) / s - u[a] * u[b] / (s * s)
                      for b in range(len(u))] for a in range(len(u))])


def test_match_covariance_of_a_known_response_by_hand():
    from dashkb.perception.pose_graph import match_covariance
    from dashkb.perception.scan_matching import CorrelativeTable

    # one end point at the robot: the response at a translation is the table value of that
    # cell. The table: 0.9 at the match's cell, 0.6 one step (2 cells) to the right, 0.3 one
    # step up and to the left, 0 elsewhere
    res = 0.05
    values = np.zeros((40, 40), np.float32)
    values[20, 20], values[20, 22], values[22, 18] = 0.9, 0.6, 0.3
    table = CorrelativeTable(values, values, 8, res, (0.0, 0.0), 0.075)
    pose = (20.5 * res, 20.5 * res, 0.0)
    cov = match_covariance(table, np.zeros((1, 2)), pose, 0.2, math.radians(2.0),
                           angular_step=math.radians(1.0), beta=3.0)
    # the 5 x 5 grid of translations (-2..2 steps of 0.1 m), the heading at the match
    grid = [(i * 0.1, j * 0.1) for j in range(-2, 3) for i in range(-2, 3)]
    table_at = {(0.0, 0.0): 0.9, (0.1, 0.0): 0.6, (-0.1, 0.1): 0.3}
    log_w = [3.0 * table_at.get((round(x, 1), round(y, 1)), 0.0) for x, y in grid]
    np.testing.assert_allclose(cov[:2, :2], _olson_by_hand(grid, log_w), rtol=1e-6, atol=1e-12)
    # the headings at the match's position: a single point at the robot scores the same at
    # every heading, a uniform distribution over the 5 headings
    np.testing.assert_allclose(cov[2, 2], math.radians(1.0) ** 2 * 2.0, rtol=1e-9)
    assert cov[0, 2] == cov[1, 2] == 0.0


def test_match_covariance_is_long_along_a_corridor():
    from dashkb.perception.pose_graph import match_covariance
    from dashkb.perception.scan_matching import correlative_match, correlative_table

    # two walls along x, 2 m apart and 20 m long: the response is flat along the corridor
    xs = np.arange(-10.0, 10.0, 0.05)
    walls = np.concatenate([np.stack([xs, np.full_like(xs, 1.0)], 1), np.stack([xs, np.full_like(xs, -1.0)], 1)])
    table = correlative_table(walls, 0.05)
    scan = walls[np.abs(walls[:, 0]) < 4.0]
    m = correlative_match(table, scan, (0.0, 0.0, 0.0), 0.5, math.radians(10.0))
    cov = match_covariance(table, scan, m, 0.5, math.radians(10.0), angular_step=math.radians(0.5))
    # along x: the 11 translations of the window equally likely, (11^2 - 1) / 12 steps^2
    assert cov[0, 0] == pytest.approx(0.1 ** 2 * 120 / 12, rel=1e-3)
    # across: a sharp peak, well under a cell; heading: sharp too (the walls are 8 m long)
    assert cov[1, 1] < (0.05 / 3) ** 2 and cov[2, 2] < math.radians(0.5) ** 2


def test_a_closure_that_matches_better_replaces_an_aliased_sequential_match(closed_loop, monkeypatch):
    """One sequential match is made wrong by 0.6 m along the corridor with a poorer score
    than the closure found at the same node (as an aliased corridor match is): the closure
    re-places the node; without the override it is rejected and the error stays."""
    import dashkb.perception.pose_graph as pg
    from dashkb.perception.scan_matching import MatchResult

    msgs, plain, _ = closed_loop
    k = plain._loops[len(plain._loops) // 2][1]  # a node with a closure, well into the second lap
    target = int(k)  # every scan moves on by 0.5 m or turns 30 deg: node k is scan k
    real = pg.correlative_match

    def aliased(table, pts, centre, *a, **kw):
        m = real(table, pts, centre, *a, **kw)
        if slam.scans - 1 == target and "penalty" in kw:  # the sequential search of that scan
            th = m.theta
            return MatchResult(m.x + 0.6 * math.cos(th), m.y + 0.6 * math.sin(th), th, 0.55, m.evaluations)
        return m

    monkeypatch.setattr(pg, "correlative_match", aliased)
    out = {}
    for override in (True, False):
        slam = GraphSlam(GraphSlamConfig(override_edges=override))
        res = run_slam(SensorStream(list(msgs)), slam, progress=False, max_scans=target + 3)
        i = int(np.flatnonzero(res.scan_indices == target)[0])
        err = [float(np.hypot(*(res.poses[j, :2] - res.reference[j, :2]))) for j in (i - 1, i)]
        out[override] = (slam.stats(), err)
    (on, err_on), (off, err_off) = out[True], out[False]
    assert on["edges_overridden"] >= 1 and off["edges_overridden"] == 0
    assert off["loops_rejected"] >= 1
    # the step into the node: right with the override, 0.6 m wrong without
    assert err_on[1] < 0.1 and err_off[1] > 0.3
