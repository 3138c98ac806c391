"""External poses: pose files and bag topics read back, interpolation, and mapping at known
poses against the map made at the log's reference poses (the Intel log's first scans)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dashkb.errors import FileFormatError, InvalidInputError, MalformedLineError, TopicNotFoundError
from dashkb.perception.occupancy import empty_log_odds_grid, integrate_scan, occupancy_map_from_log_odds
from dashkb.perception.poses import KnownPoseMapper, PoseTrack, map_with_poses, read_pose_file, yaw_from_quaternions
from dashkb.perception.sensors import LaserScan, Pose2D, SensorStream
from dashkb.perception.slam import SlamConfig

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "carmen-radish-corrected"
INTEL = DATA / "intel-corrected.log.gz"
N_SCANS = 120  # the Intel log's timestamps are increasing over its first 294 scans

needs_intel = pytest.mark.skipif(not INTEL.is_file(), reason=f"the Intel log is not at {INTEL}")


# ----------------------------------------------------------------------------- interpolation

def test_interpolation_is_linear_and_takes_the_shorter_arc():
    track = PoseTrack([10.0, 12.0, 13.0], [[0.0, 0.0, 3.0], [2.0, -4.0, -3.0], [2.0, -4.0, -2.0]])
    poses, ok = track.interpolate([9.99, 10.0, 11.0, 11.5, 12.0, 12.5, 13.0, 13.01])
    assert ok.tolist() == [False, True, True, True, True, True, True, False]
    assert np.isnan(poses[~ok]).all()
    # knots are returned exactly
    assert poses[1].tolist() == [0.0, 0.0, 3.0]
    assert poses[4].tolist() == [2.0, -4.0, -3.0]
    assert poses[6].tolist() == [2.0, -4.0, -2.0]
    # 3 rad -> -3 rad goes through pi (2 pi - 6 = 0.283 rad), not through 0 (6 rad)
    arc = 2 * math.pi - 6.0
    np.testing.assert_allclose(poses[2], [1.0, -2.0, math.pi], atol=1e-12)
    np.testing.assert_allclose(poses[3], [1.5, -3.0, 3.0 + 0.75 * arc - 2 * math.pi], atol=1e-12)
    np.testing.assert_allclose(poses[5], [2.0, -4.0, -2.5], atol=1e-12)
    assert track.pose_at(14.0) is None
    assert track.pose_at(11.0).as_tuple() == Pose2D(1.0, -2.0, math.pi).as_tuple()


def test_track_rejects_times_that_do_not_increase():
    with pytest.raises(InvalidInputError, match=r"times\[2\] = 1.0 follows times\[1\] = 2.0"):
        PoseTrack([0.0, 2.0, 1.0], np.zeros((3, 3)))
    with pytest.raises(InvalidInputError, match="shape"):
        PoseTrack([0.0], np.zeros((1, 2)))


def test_yaw_from_quaternions_matches_the_closed_form():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    x, y, z, w = q.T
    expected = np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)
    np.testing.assert_allclose(yaw_from_quaternions(q), expected, atol=1e-9)
    with pytest.raises(InvalidInputError, match="zero length"):
        yaw_from_quaternions([[0.0, 0.0, 0.0, 0.0]])


# ----------------------------------------------------------------------------- pose files

def _quat(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def write_tum(path: Path, times, poses) -> Path:
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, (x, y, th) in zip(np.asarray(times).tolist(), np.asarray(poses).tolist()):
        qx, qy, qz, qw = _quat(th)
        lines.append(f"{t!r} {x!r} {y!r} 0.0 {qx!r} {qy!r} {qz!r} {qw!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


def write_csv(path: Path, times, poses) -> Path:
    lines = ["timestamp,x,y,theta"]  # what `dashkb map` writes as trajectory.csv
    lines += [f"{t!r},{x!r},{y!r},{th!r}" for t, (x, y, th) in zip(np.asarray(times).tolist(), np.asarray(poses).tolist())]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_malformed_lines_are_reported_with_their_line_numbers(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text(
        "# a TUM trajectory\n"                       # 1
        "1.0 0 0 0 0 0 0 1\n"                        # 2
        "\n"                                         # 3
        "2.0 1 0 0 0 0 0.7071 0.7071\n"              # 4
        "3.0 1 0 0 0 0\n"                            # 5 too few fields
        "4.0 1 abc 0 0 0 0 1\n"                      # 6 not a number
        "5.0 1 2 0 0 0 0 0\n"                        # 7 zero quaternion
        "1.5 1 2 0 0 0 0 1\n"                        # 8 back in time
        "6.0,1,2,0\n"                                # 9 a CSV line
        "7.0 1 nan 0 0 0 0 1\n"                      # 10 not finite
        "8.0 3 4 0 0 0 1 0\n"                        # 11 yaw pi
    )
    track = read_pose_file(p)
    assert track.format == "tum"
    assert track.times.tolist() == [1.0, 2.0, 8.0]
    np.testing.assert_allclose(track.poses, [[0, 0, 0], [1, 0, math.pi / 2], [3, 4, math.pi]], atol=1e-4)
    assert track.problems == [
        {"line": 5, "message": "expected 8 fields (t x y z qx qy qz qw), got 6; skipped"},
        {"line": 6, "message": "field y: 'abc' is not a finite number; skipped"},
        {"line": 7, "message": "zero orientation quaternion (qx qy qz qw all 0); skipped"},
        {"line": 8, "message": "time 1.5 s is not after the previous pose's 2.0 s (line 4); skipped"},
        {"line": 9, "message": "comma-separated line in a space-separated pose file; skipped"},
        {"line": 10, "message": "field y: 'nan' is not a finite number; skipped"},
    ]
    with pytest.raises(MalformedLineError) as err:
        read_pose_file(p, strict=True)
    assert err.value.line == 5 and str(err.value).startswith(f"{p}:5: expected 8 fields")


def test_csv_header_sets_the_column_order_and_garbage_is_refused(tmp_path):
    p = tmp_path / "poses.csv"
    p.write_text("x, y, yaw, stamp\n1,2,0.5,10\n3,4,-0.5,11\n5,6\n")
    track = read_pose_file(p)
    assert track.format == "csv"
    assert track.times.tolist() == [10.0, 11.0]
    assert track.poses.tolist() == [[1.0, 2.0, 0.5], [3.0, 4.0, -0.5]]
    assert track.problems == [{"line": 4, "message": "expected 4 fields (t x y theta), got 2; skipped"}]
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 2.0 3.0 4.0 5.0\n")
    with pytest.raises(FileFormatError, match=r"bad.txt:1: the first line holding data has 5 fields"):
        read_pose_file(bad)
    empty = tmp_path / "empty.csv"
    empty.write_text("t,x,y,theta\n1,2,3\n")
    with pytest.raises(FileFormatError, match="no valid pose in the file; 1 lines reported, the first: line 2"):
        read_pose_file(empty)
    with pytest.raises(FileFormatError, match="no such file"):
        read_pose_file(tmp_path / "absent.txt")


# ----------------------------------------------------------------------------- the Intel log

@pytest.fixture(scope="module")
def intel():
    """The first scans of the Intel log with their reference (SLAM-corrected) poses."""
    from dashkb.perception.carmen import read_carmen

    stream = read_carmen(INTEL)
    scans = []
    for msg in stream:
        if isinstance(msg, LaserScan):
            scans.append(msg)
            if len(scans) == N_SCANS:
                break
    times = np.array([s.timestamp for s in scans])
    assert (np.diff(times) > 0).all()
    ref = np.array([s.reference_pose.as_array() for s in scans])
    return scans, times, ref


def _map_at(scans, track, config=None):
    m = KnownPoseMapper(track, config or SlamConfig(linear_update=0.0, angular_update=0.0))
    for s in scans:
        m.add(s)
    return m


def _same_grid(a, b):
    assert a.resolution == b.resolution and a.origin == b.origin and a.shape == b.shape
    np.testing.assert_array_equal(a.observed, b.observed)
    np.testing.assert_array_equal(a.log_odds, b.log_odds)


@needs_intel
def test_known_pose_map_is_the_dense_map_at_the_reference_poses(intel):
    """Brute force: every scan integrated into one dense grid at its reference pose."""
    scans, times, ref = intel
    c = SlamConfig(linear_update=0.0, angular_update=0.0)
    m = _map_at(scans, PoseTrack(times, ref), c)
    assert (m.scans, m.processed, m.integrated, m.skipped) == (N_SCANS, N_SCANS, N_SCANS, [])
    np.testing.assert_array_equal(m.best_trajectory(), PoseTrack(times, ref).poses)
    dense = empty_log_odds_grid(c.resolution, origin=m.maps.origin, shape=(0, 0))
    for s, p in zip(scans, ref):
        dense = integrate_scan(dense, Pose2D(*p), s, model=c.sensor_model(), copy=False)
    got = occupancy_map_from_log_odds(m.best_grid())
    want = occupancy_map_from_log_odds(dense)
    x0, x1, y0, y1 = want.extent
    crop = occupancy_map_from_log_odds(m.best_crop(x0 + 0.01, y0 + 0.01, x1 - 0.01, y1 - 0.01))
    assert crop.shape == want.shape and crop.extent == pytest.approx(want.extent)
    np.testing.assert_array_equal(crop.cells, want.cells)
    assert (got.cells != 2).sum() == (want.cells != 2).sum() > 10000


@needs_intel
@pytest.mark.parametrize("writer", [write_tum, write_csv], ids=["tum", "csv"])
def test_pose_file_gives_the_map_of_the_reference_poses(intel, tmp_path, writer):
    scans, times, ref = intel
    track = read_pose_file(writer(tmp_path / "poses.txt", times, ref))
    assert track.problems == [] and len(track) == N_SCANS
    np.testing.assert_allclose(track.poses, PoseTrack(times, ref).poses, atol=1e-12)
    _same_grid(_map_at(scans, track).best_grid(), _map_at(scans, PoseTrack(times, ref)).best_grid())


@needs_intel
def test_scans_outside_the_poses_span_are_reported_and_skipped(intel):
    scans, times, ref = intel
    track = PoseTrack(times[10:100], ref[10:100])
    stream = SensorStream(scans, source="intel")
    result, skipped = map_with_poses(stream, track, progress=False)
    assert result.processed == 90 and result.scans == N_SCANS
    assert [s["scan"] for s in skipped] == list(range(10)) + list(range(100, N_SCANS))
    assert skipped[0]["message"] == (f"scan 0 at t={times[0]:.6f} s is outside the poses' time span "
                                     f"[{times[10]:.6f}, {times[99]:.6f}] s; skipped")
    np.testing.assert_array_equal(result.scan_indices, np.arange(10, 100))
    _same_grid(result.grid, _map_at(scans[10:100], PoseTrack(times, ref)).best_grid())
    # the reference poses are the poses used: zero relative error
    from dashkb.perception.slam import slam_summary

    assert slam_summary(result)["slam"]["trans_err_m"]["mean"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InvalidInputError, match="none of its 5 scans lies within"):
        map_with_poses(SensorStream(scans[:5]), track, progress=False)


# ----------------------------------------------------------------------------- bag topics

POSE_TYPES = ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "nav_msgs/msg/Odometry"]


def _pose_msg(ts, msgtype, t, x, y, th):
    from test_rosbag import _header, odom_msg

    T = ts.types
    if msgtype.endswith("Odometry"):
        return odom_msg(ts, t, x, y, _quat(th))
    qx, qy, qz, qw = _quat(th)
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    if msgtype.endswith("PoseStamped"):
        return T[msgtype](header=_header(ts, t, "map"), pose=pose)
    cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
    return T[msgtype](header=_header(ts, t, "map"), pose=cov)


def _bag_of(tmp_path, fmt, scans, times, ref, msgtype, *, every=1):
    """A bag with the scans on /scan and the reference poses on /slam_pose (every ``every``-th
    scan's pose, so that the others are interpolated); receive times 0.01 s after the stamps."""
    from test_rosbag import LS, _typestore, scan_msg, write_bag

    ts = _typestore(fmt)
    recs = []
    for s, t in zip(scans, times):
        inc = float(s.angles[1] - s.angles[0])
        ranges = np.where(np.isfinite(s.ranges), s.ranges, np.inf)
        recs.append(("/scan", t + 0.01, scan_msg(ts, t, ranges, angle_min=float(s.angles[0]),
                                                 angle_max=float(s.angles[-1]), angle_increment=inc,
                                                 range_min=s.range_min, range_max=s.range_max)))
    for k in range(0, len(times), every):
        recs.append(("/slam_pose", times[k] + 0.01, _pose_msg(ts, msgtype, times[k], *ref[k])))
    if (len(times) - 1) % every:
        recs.append(("/slam_pose", times[-1] + 0.01, _pose_msg(ts, msgtype, times[-1], *ref[-1])))
    recs.sort(key=lambda r: r[1])
    return write_bag(tmp_path / "run", fmt, {"/scan": LS, "/slam_pose": msgtype}, recs)


@needs_intel
@pytest.mark.parametrize("fmt,msgtype", [("rosbag1", POSE_TYPES[0]), ("rosbag2-sqlite3", POSE_TYPES[1]),
                                         ("rosbag2-mcap", POSE_TYPES[2])])
def test_bag_pose_topic_gives_the_map_of_the_reference_poses(intel, tmp_path, fmt, msgtype):
    from dashkb.perception.rosbag import read_pose_topic, read_rosbag

    scans, times, ref = intel
    scans, times, ref = scans[:60], times[:60], ref[:60]
    bag = _bag_of(tmp_path, fmt, scans, times, ref, msgtype)
    bag_scans = list(read_rosbag(bag).scans())
    stamps = np.array([s.timestamp for s in bag_scans])
    track = read_pose_topic(bag, "/slam_pose")
    assert track.format == msgtype and track.problems == [] and len(track) == 60
    np.testing.assert_array_equal(track.times, stamps)  # the same stamps: poses taken at the knots
    np.testing.assert_allclose(track.poses, PoseTrack(times, ref).poses, atol=1e-9)
    _same_grid(_map_at(bag_scans, track).best_grid(), _map_at(bag_scans, PoseTrack(stamps, ref)).best_grid())


@needs_intel
def test_bag_pose_topic_is_interpolated_between_poses(intel, tmp_path):
    """Poses at every third scan only: the map matches the reference one within the
    interpolation's error, and the interpolated poses lie on the segments between poses."""
    from dashkb.perception.rosbag import read_pose_topic, read_rosbag

    scans, times, ref = intel
    scans, times, ref = scans[:60], times[:60], ref[:60]
    bag = _bag_of(tmp_path, "rosbag1", scans, times, ref, POSE_TYPES[0], every=3)
    bag_scans = list(read_rosbag(bag).scans())
    track = read_pose_topic(bag, "/slam_pose")
    assert len(track) == 21
    m = _map_at(bag_scans, track)
    traj = m.best_trajectory()
    np.testing.assert_allclose(traj[::3], ref[::3], atol=1e-9)
    k = 4  # between scans 3 and 6
    w = (times[k] - times[3]) / (times[6] - times[3])
    np.testing.assert_allclose(traj[k, :2], (1 - w) * ref[3, :2] + w * ref[6, :2], atol=1e-6)
    want = occupancy_map_from_log_odds(_map_at(bag_scans, PoseTrack(times, ref)).best_grid())
    got = occupancy_map_from_log_odds(m.best_grid())
    rows, cols = np.nonzero(want.cells != 2)
    centres = want.world_from_cell(rows, cols).reshape(-1, 2)
    theirs = got.state_at(centres)
    known = theirs != 2
    assert known.mean() > 0.9
    assert (theirs[known] == want.cells[rows, cols][known]).mean() > 0.9


def test_pose_topic_errors_name_the_topic(tmp_path):
    from test_rosbag import LS, _typestore, scan_msg, write_bag

    from dashkb.perception.rosbag import read_pose_topic

    ts = _typestore("rosbag1")
    recs = [("/scan", 1.0, scan_msg(ts, 1.0, [1.0, 2.0, 3.0, 4.0, 5.0])),
            ("/pose", 1.0, _pose_msg(ts, POSE_TYPES[0], 1.0, 0.0, 0.0, 0.0)),
            ("/pose", 2.0, _pose_msg(ts, POSE_TYPES[0], 1.0, 1.0, 0.0, 0.0))]
    bag = write_bag(tmp_path / "b", "rosbag1", {"/scan": LS, "/pose": POSE_TYPES[0]}, recs)
    with pytest.raises(TopicNotFoundError, match=r"topic '/nope' is not in bag .*/pose \(geometry_msgs/msg/PoseStamped\)"):
        read_pose_topic(bag, "/nope")
    with pytest.raises(InvalidInputError, match="pose topic '/scan' .* has type sensor_msgs/msg/LaserScan"):
        read_pose_topic(bag, "/scan")
    track = read_pose_topic(bag, "/pose")
    assert len(track) == 1
    assert track.problems == [{"line": 2, "message": "/pose message 2 (t=1.000000000 s): the same stamp as "
                                                     "message 1; skipped"}]


# ----------------------------------------------------------------------------- the command

@needs_intel
def test_map_command_with_poses(intel, tmp_path):
    from dashkb.cli import main

    import json

    scans, times, ref = intel
    tum = write_tum(tmp_path / "poses.tum", times[5:40], ref[5:40])
    out = tmp_path / "out"
    assert main(["map", str(INTEL), "--poses", str(tum), "--out", str(out), "--max-scans", "45",
                 "--json", str(tmp_path / "s.json")]) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["processed"] == 35 and s["scans"] == 45 and s["particles"] == 1
    assert s["poses"]["skipped_scans"] == 10 and s["poses"]["format"] == "tum" and s["poses"]["poses"] == 35
    assert s["slam"]["trans_err_m"]["mean"] == pytest.approx(0.0, abs=1e-6)
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 36
    back = read_pose_file(out / "trajectory.csv")  # what map writes, --poses reads
    np.testing.assert_allclose(back.poses, PoseTrack(times[5:40], ref[5:40]).poses, atol=1e-5)
    assert main(["map", str(INTEL), "--pose-topic", "/x", "--out", str(out)]) == 2


def test_external_poses_picks_the_file_or_the_bag_topic(tmp_path):
    from test_rosbag import LS, _typestore, scan_msg, write_bag

    from dashkb.perception.sources import external_poses

    ts = _typestore("rosbag2-mcap")
    recs = [("/scan", 1.0, scan_msg(ts, 1.0, [1.0, 2.0, 3.0, 4.0, 5.0])),
            ("/pose", 1.0, _pose_msg(ts, POSE_TYPES[0], 1.0, 0.5, 0.25, 1.0)),
            ("/pose", 2.0, _pose_msg(ts, POSE_TYPES[0], 2.0, 1.5, 0.25, -1.0))]
    bag = write_bag(tmp_path / "b", "rosbag2-mcap", {"/scan": LS, "/pose": POSE_TYPES[0]}, recs)
    track = external_poses(bag, pose_topic="/pose")
    np.testing.assert_allclose(track.poses, [[0.5, 0.25, 1.0], [1.5, 0.25, -1.0]], atol=1e-12)
    assert track.pose_at(1.5).as_tuple() == Pose2D(1.0, 0.25, 0.0).as_tuple()
    csv = write_csv(tmp_path / "p.csv", [1.0, 2.0], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert external_poses(bag, csv).format == "csv"
    assert external_poses(bag) is None
    with pytest.raises(InvalidInputError, match="at most one"):
        external_poses(bag, csv, "/pose")
    with pytest.raises(InvalidInputError, match="not a world"):
        external_poses(None, csv)


def test_odometry_topic_beside_an_odometry_pose_topic(tmp_path):
    from test_rosbag import LS, ODOM, _typestore, scan_msg, write_bag

    from dashkb.perception.sources import odometry_topic_beside
    from dashkb.perception.rosbag import read_pose_topic, read_rosbag

    ts = _typestore("rosbag1")
    recs = [("/scan", 1.0, scan_msg(ts, 1.0, [1.0, 2.0, 3.0, 4.0, 5.0])),
            ("/odom", 1.0, _pose_msg(ts, ODOM, 1.0, 9.0, 9.0, 0.0)),
            ("/odometry/filtered", 1.0, _pose_msg(ts, ODOM, 1.0, 0.5, 0.0, 0.0))]
    bag = write_bag(tmp_path / "b", "rosbag1", {"/scan": LS, "/odom": ODOM, "/odometry/filtered": ODOM}, recs)
    with pytest.raises(InvalidInputError, match="2 topics of type nav_msgs/msg/Odometry"):
        read_rosbag(bag)
    assert odometry_topic_beside(bag, "/odometry/filtered", None) == "/odom"
    assert odometry_topic_beside(bag, "/odometry/filtered", "/x") == "/x"
    assert odometry_topic_beside(bag, None, None) is None
    assert read_rosbag(bag, odom_topic="/odom").meta["odom_topic"] == "/odom"
    assert read_pose_topic(bag, "/odometry/filtered").poses.tolist() == [[0.5, 0.0, 0.0]]
