"""RBPF SLAM: the motion model's statistics, resampling, scan matching on a simulated scan,
the filter on a real log (SLAM beats odometry), the evaluation metric, and `dashkb map`."""

import json
import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.evaluation import relative_pose_errors, relative_pose_pairs
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE, OCCUPIED
from dashkb.perception.occupancy import LogOddsGrid
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream
from dashkb.perception.slam import (
    RbpfSlam,
    SlamConfig,
    effective_sample_size,
    low_variance_resample,
    match_scan,
    odometry_motion_decomposition,
    run_slam,
    sample_motion_model_odometry,
    thinned_log_config,
)

INTEL = default_data_dir() / "carmen-radish-corrected" / "intel-corrected.log.gz"


# -- motion model -----------------------------------------------------------------------------

def _analytic_moments(p0, rot1, trans, rot2, s1, st, s2):
    """Exact mean and covariance of (x, y, theta) after the noisy motion (independent
    Gaussian rot1, trans, rot2)."""
    mu = p0[2] + rot1
    e1, e2 = math.exp(-s1 ** 2 / 2), math.exp(-2 * s1 ** 2)
    ex = trans * math.cos(mu) * e1
    ey = trans * math.sin(mu) * e1
    et2 = trans ** 2 + st ** 2
    cc = (1 + math.cos(2 * mu) * e2) / 2
    ss = (1 - math.cos(2 * mu) * e2) / 2
    sc = math.sin(2 * mu) * e2 / 2
    cov = np.empty((3, 3))
    cov[0, 0] = et2 * cc - ex ** 2
    cov[1, 1] = et2 * ss - ey ** 2
    cov[0, 1] = cov[1, 0] = et2 * sc - ex * ey
    cov[2, 2] = s1 ** 2 + s2 ** 2
    # Stein's lemma: E[cos(mu + e) e] = -s^2 sin(mu) exp(-s^2 / 2)
    cov[0, 2] = cov[2, 0] = -trans * s1 ** 2 * math.sin(mu) * e1
    cov[1, 2] = cov[2, 1] = trans * s1 ** 2 * math.cos(mu) * e1
    mean = np.array([p0[0] + ex, p0[1] + ey, p0[2] + rot1 + rot2])
    return mean, cov


def test_motion_decomposition():
    r1, t, r2 = odometry_motion_decomposition(Pose2D(1, 2, 0.1), Pose2D(2.0, 2.8, 0.9))
    assert t == pytest.approx(math.hypot(1.0, 0.8))
    assert r1 == pytest.approx(math.atan2(0.8, 1.0) - 0.1)
    assert r1 + r2 == pytest.approx(0.8)
    # a pure turn has no rot1, a tiny move neither
    assert odometry_motion_decomposition(Pose2D(0, 0, 0), Pose2D(0, 0, 1.0)) == (0.0, 0.0, pytest.approx(1.0))
    assert odometry_motion_decomposition(Pose2D(0, 0, 0), Pose2D(0.005, 0.005, 0))[0] == 0.0


def test_motion_model_noise_statistics():
    srr, srt, str_, stt = 0.1, 0.2, 0.1, 0.2
    a, b = Pose2D(1, 2, 0.1), Pose2D(2.0, 2.8, 0.9)
    rot1, trans, rot2 = odometry_motion_decomposition(a, b)
    s1 = math.hypot(stt * rot1, str_ * trans)
    st = math.sqrt((srr * trans) ** 2 + (srt * rot1) ** 2 + (srt * rot2) ** 2)
    s2 = math.hypot(stt * rot2, str_ * trans)
    p0 = np.array([0.5, -1.0, 0.3])
    n = 200_000
    out = sample_motion_model_odometry(np.tile(p0, (n, 1)), a, b, srr=srr, srt=srt, str_=str_, stt=stt, rng=7)
    mean, cov = _analytic_moments(p0, rot1, trans, rot2, s1, st, s2)
    got_mean = out.mean(axis=0)
    se = np.sqrt(np.diag(cov) / n)
    assert (np.abs(got_mean - mean) < 5 * se).all(), (got_mean, mean)
    got_cov = np.cov(out.T)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert (np.abs(got_cov - cov) / scale < 0.02).all(), (got_cov, cov)
    # the motion is applied in each pose's own frame: a pose turned by pi moves the other way
    q = sample_motion_model_odometry(np.array([[0.0, 0.0, math.pi]]), Pose2D(0, 0, 0), Pose2D(1, 0, 0),
                                     srr=0, srt=0, str_=0, stt=0, rng=0)
    np.testing.assert_allclose(q[0, :2], [-1.0, 0.0], atol=1e-12)


def test_motion_model_backward_motion_is_not_a_half_turn_of_noise():
    # driving 1 m backwards: rot1 = pi geometrically, but the noise of the turns must be the
    # noise of a straight drive, not of a half turn
    n = 50_000
    out = sample_motion_model_odometry(np.zeros((n, 3)), Pose2D(0, 0, 0), Pose2D(-1, 0, 0), rng=1)
    assert out[:, 0].mean() == pytest.approx(-1.0, abs=0.01)
    # heading noise: two turns of sd str * 1 m = 0.1 each
    assert np.std(out[:, 2]) == pytest.approx(math.sqrt(2) * 0.1, rel=0.05)
    with pytest.raises(InvalidInputError):
        sample_motion_model_odometry(np.zeros((2, 2)), Pose2D(0, 0, 0), Pose2D(1, 0, 0))


def test_resampling():
    w = np.array([0.1, 0.2, 0.0, 0.7])
    idx = low_variance_resample(w, rng=3)
    counts = np.bincount(idx, minlength=4)
    # low-variance resampling: each count is floor or ceil of N * w
    for c, x in zip(counts, 4 * w):
        assert math.floor(x) <= c <= math.ceil(x)
    assert counts[2] == 0
    assert effective_sample_size(np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert effective_sample_size(np.full(5, 3.0)) == pytest.approx(5.0)
    with pytest.raises(InvalidInputError):
        low_variance_resample(np.array([0.0, 0.0]))


# -- scan matching ----------------------------------------------------------------------------

def _grid_from_world_map(m):
    lo = np.zeros(m.shape, np.float32)
    lo[m.cells == OCCUPIED] = 2.0
    lo[m.cells == FREE] = -2.0
    return LogOddsGrid(lo, m.cells != 2, m.resolution, m.origin)


def test_scan_matching_recovers_a_known_offset():
    from dashkb.perception.tiny_worlds import tiny_world
    from dashkb.perception.occupancy import empty_log_odds_grid, integrate_scan
    from dashkb.perception.raycast import cast_rays

    world = tiny_world("pillar")
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)

    def scan_at(pose):
        ranges = cast_rays(world.map, (pose.x, pose.y), angles + pose.theta, 20.0)
        return LaserScan(0.0, ranges, angles, 0.0, 20.0)

    # the map: scans from known poses, integrated as the filter does
    grid = empty_log_odds_grid(0.05)
    for k in range(8):
        pose = Pose2D(1.0 + 0.5 * k, 1.0 + 0.2 * (k % 3), 0.8 * k)
        grid = integrate_scan(grid, pose, scan_at(pose), copy=False)
    true = Pose2D(2.1, 1.45, 0.4)
    scan = scan_at(true)
    config = SlamConfig(kernel_size=2, free_cell_check=False)
    # distances are to cell centres, and the walls of this world lie on cell edges, so the
    # match is exact to within about half a cell (0.025 m) along a wall's normal
    for dx, dy, dth in [(0.08, -0.06, 0.04), (-0.1, 0.05, -0.05), (0.0, 0.0, 0.08)]:
        start = Pose2D(true.x + dx, true.y + dy, true.theta + dth)
        got, score = match_scan(grid, scan, start, config)
        assert math.hypot(got.x - true.x, got.y - true.y) < 0.035, (dx, dy, dth, got)
        assert abs(got.theta - true.theta) < 0.01
        assert score > 0.5 * np.isfinite(scan.ranges).sum()
    # with GMapping's free-cell check too, to within a cell
    got, _ = match_scan(grid, scan, Pose2D(true.x + 0.05, true.y - 0.04, true.theta + 0.03),
                        SlamConfig(kernel_size=2))
    assert math.hypot(got.x - true.x, got.y - true.y) < 0.05
    assert abs(got.theta - true.theta) < 0.03


# -- the filter -------------------------------------------------------------------------------

def _synthetic_stream(n=12):
    from dashkb.perception.tiny_worlds import tiny_world
    from dashkb.perception.raycast import cast_rays

    world = tiny_world("pillar")
    angles = np.linspace(-math.pi / 2, math.pi / 2, 91)
    msgs = []
    for k in range(n):
        pose = Pose2D(1.0 + 0.25 * k, 1.3 + 0.02 * k, 0.05 * k)
        msgs.append(Odometry(float(k), pose))
        r = cast_rays(world.map, (pose.x, pose.y), angles + pose.theta, 20.0)
        msgs.append(LaserScan(k + 0.5, r, angles, 0.0, 20.0, reference_pose=pose))
    return SensorStream(msgs, source="synthetic")


def test_filter_processes_after_enough_motion_and_shares_maps():
    slam = RbpfSlam(SlamConfig(particles=4, linear_update=0.6, angular_update=10.0), rng=0)
    msgs = list(_synthetic_stream(8))
    processed = []
    for m in msgs:
        processed.append(slam.add(m))
        if slam.scans == 1:
            # after the first scan every particle holds the same map: one set of tiles
            assert slam.maps.tiles_in_use() == slam.maps.tiles_referenced(0) == slam.maps.tiles_referenced(3)
    scans = [p for p, m in zip(processed, msgs) if isinstance(m, LaserScan)]
    # the first scan always; then every third one (0.25 m steps, 0.6 m threshold)
    assert scans == [True, False, False, True, False, False, True, False]
    assert slam.processed == 3 and slam.scans == 8
    assert slam.best_trajectory().shape == (3, 3)
    assert slam.maps.tiles_in_use() <= 4 * max(slam.maps.tiles_referenced(i) for i in range(4))
    slam._resample(np.zeros(4, np.int64))
    assert slam.maps.tiles_in_use() == slam.maps.tiles_referenced(0)


def test_motion_per_odometry_moves_at_each_reading_and_accumulates_less_noise():
    scan = LaserScan(0.0, np.full(5, np.inf), np.linspace(-1, 1, 5), 0.0, 10.0)
    steps = [Odometry(0.1 * k, Pose2D(0.1 * k, 0.0, 0.0)) for k in range(1, 11)]
    # noise-free: the particles follow every reading
    quiet = RbpfSlam(SlamConfig(particles=3, motion_per_odometry=True, srr=0, srt=0, str=0, stt=0,
                                linear_update=100.0), rng=0)
    quiet.add(Odometry(0.0, Pose2D(0, 0, 0)))
    quiet.add(scan)
    quiet.add(steps[0])
    np.testing.assert_allclose(quiet.poses[:, 0], 0.1)
    # with noise: ten 0.1 m draws spread the heading by sqrt(10) * 0.1 * str less than one 1 m draw
    spread = {}
    for per_odometry in (False, True):
        slam = RbpfSlam(SlamConfig(particles=4000, motion_per_odometry=per_odometry, linear_update=100.0), rng=1)
        slam.add(Odometry(0.0, Pose2D(0, 0, 0)))
        slam.add(scan)
        for o in steps:
            slam.add(o)
        slam.add(LaserScan(1.1, np.full(5, np.inf), np.linspace(-1, 1, 5), 0.0, 10.0))
        spread[per_odometry] = float(np.std(slam.poses[:, 2]))
    # rot1 and rot2 each have sd str * d: one draw over 1 m gives sqrt(2) * 0.1, ten draws
    # over 0.1 m give sqrt(20) * 0.01
    assert spread[False] == pytest.approx(math.sqrt(2) * 0.1, rel=0.06)
    assert spread[True] == pytest.approx(math.sqrt(20) * 0.01, rel=0.06)


def test_run_slam_on_synthetic_stream_follows_the_truth():
    result = run_slam(_synthetic_stream(12), SlamConfig(particles=5, linear_update=0.0, angular_update=0.0,
                                                        kernel_size=2), progress=False)
    assert result.scans == result.processed == 12
    assert result.reference is not None and result.reference_path[-1] == pytest.approx(
        np.hypot(np.diff(result.reference[:, 0]), np.diff(result.reference[:, 1])).sum())
    # noise-free odometry and scans: the estimate stays on the truth
    err = np.abs(result.poses[:, :2] - result.reference[:, :2]).max()
    assert err < 0.05
    assert result.grid.observed.sum() > 1000


def test_slam_beats_odometry_on_the_first_scans_of_intel():
    if not INTEL.is_file():
        pytest.skip(f"{INTEL} absent")
    from dashkb.perception.carmen import read_carmen

    config = thinned_log_config(particles=8)
    result = run_slam(read_carmen(INTEL), config, rng=0, progress=False, max_scans=120)
    assert result.scans == 120 and result.processed > 90
    slam = relative_pose_errors(result.poses, result.reference, result.reference_path)
    odo = relative_pose_errors(result.odometry, result.reference, result.reference_path)
    assert slam.pairs == odo.pairs > 500
    assert slam.trans_mean < 0.5 * odo.trans_mean
    assert slam.rot_mean_deg < 0.5 * odo.rot_mean_deg
    assert slam.trans_mean < 0.2


# -- evaluation -------------------------------------------------------------------------------

def test_relative_pose_pairs_brute_force():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.uniform(0, 0.7, 60))
    i, j = relative_pose_pairs(path, min_distance=1.0, max_distance=3.0)
    brute = [(a, b) for a in range(60) for b in range(a + 1, 60) if 1.0 <= path[b] - path[a] <= 3.0]
    assert list(zip(i.tolist(), j.tolist())) == brute
    i2, j2 = relative_pose_pairs(path, min_distance=1.0, max_distance=3.0, max_pairs=50)
    step = math.ceil(len(brute) / 50)
    assert list(zip(i2.tolist(), j2.tolist())) == brute[::step]


def test_relative_pose_error_known_answer():
    # the reference drives along x; the estimate has a 1 deg heading error from pose 2 on,
    # so every pair that starts before 2 and ends after it sees that error
    ref = np.array([[k * 1.0, 0.0, 0.0] for k in range(5)])
    est = ref.copy()
    est[2:, 2] = math.radians(1.0)
    e = relative_pose_errors(est, ref, min_distance=1.0, max_distance=1.0)
    # pairs (0,1) (1,2) (2,3) (3,4): only (1,2) has a relative heading error (1 deg), with an
    # exact translation; (2,3) and (3,4) are seen from a pose turned by 1 deg, so their 1 m
    # steps are off by 2 sin(0.5 deg) each, with no heading error
    assert e.pairs == 4
    assert e.rot_mean_deg == pytest.approx(0.25)
    assert e.trans_mean == pytest.approx(math.sin(math.radians(0.5)), rel=1e-6)
    assert e.trans_std == pytest.approx(math.sin(math.radians(0.5)), rel=1e-6)
    # NaN reference rows are left out
    ref2 = ref.copy()
    ref2[4] = np.nan
    assert relative_pose_errors(est, ref2, min_distance=1.0, max_distance=1.0).pairs == 3


# -- CLI --------------------------------------------------------------------------------------

def test_cli_map_writes_the_files_and_json(tmp_path):
    if not INTEL.is_file():
        pytest.skip(f"{INTEL} absent")
    from dashkb.cli import main
    from dashkb.perception.maps import load_map_yaml

    out = tmp_path / "out"
    js = tmp_path / "map.json"
    rc = main(["map", str(INTEL), "--out", str(out), "--slam", "rbpf", "--particles", "3", "--max-scans", "25",
               "--linear-update", "0", "--angular-update", "0", "--json", str(js), "--seed", "1"])
    assert rc == 0
    for name in ("map.yaml", "map.pgm", "map.png", "trajectory.csv"):
        assert (out / name).is_file(), name
    m = load_map_yaml(out / "map.yaml")
    assert m.counts()["occupied"] > 100 and m.resolution == pytest.approx(0.05)
    rows = (out / "trajectory.csv").read_text().strip().splitlines()
    assert rows[0] == "timestamp,x,y,theta" and len(rows) == 26
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert traj.shape == (25, 4) and np.isfinite(traj).all() and (np.diff(traj[:, 0]) > 0).all()
    data = json.loads(js.read_text())
    for key in ("scans", "processed", "wall_s", "ms_per_scan", "slam", "odometry"):
        assert key in data
    assert data["scans"] == data["processed"] == 25
    for key in ("slam", "odometry"):
        assert set(data[key]) >= {"trans_err_m", "rot_err_deg"}
        assert set(data[key]["trans_err_m"]) == {"mean", "std"}
        assert set(data[key]["rot_err_deg"]) == {"mean", "std"}
