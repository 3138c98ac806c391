"""The ROS 1 / ROS 2 bag reader, on small bags written with rosbags' own writers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from dashkb.errors import FileFormatError, InvalidInputError, TopicNotFoundError
from dashkb.perception.rosbag import RosbagStream, bag_topics, read_rosbag
from dashkb.perception.sensors import LaserScan, Odometry, SensorStream

LS = "sensor_msgs/msg/LaserScan"
ODOM = "nav_msgs/msg/Odometry"
FORMATS = ["rosbag1", "rosbag2-sqlite3", "rosbag2-mcap"]

TS1 = get_typestore(Stores.ROS1_NOETIC)
TS2 = get_typestore(Stores.LATEST)


# ----------------------------------------------------------------------------- bag writing


def _typestore(fmt):
    return TS1 if fmt == "rosbag1" else TS2


def _header(ts, t, frame):
    T = ts.types
    sec = int(math.floor(t))
    nsec = int(round((t - sec) * 1e9))
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def scan_msg(ts, t, ranges, *, angle_min=-1.0, angle_max=1.0, angle_increment=0.5, range_min=0.5,
             range_max=10.0, frame="laser"):
    return ts.types[LS](
        header=_header(ts, t, frame),
        angle_min=angle_min, angle_max=angle_max, angle_increment=angle_increment,
        time_increment=0.0, scan_time=0.1, range_min=range_min, range_max=range_max,
        ranges=np.asarray(ranges, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32),
    )


def odom_msg(ts, t, x, y, quat):
    T = ts.types
    qx, qy, qz, qw = quat
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T[ODOM](
        header=_header(ts, t, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )


def yaw_quat(yaw, scale=1.0):
    return (0.0, 0.0, scale * math.sin(yaw / 2), scale * math.cos(yaw / 2))


def write_bag(path: Path, fmt: str, topics: dict[str, str], records) -> Path:
    """Write ``records`` = [(topic, receive_time_s, msg)] to a bag of format ``fmt``."""
    ts = _typestore(fmt)
    if fmt == "rosbag1":
        path = path.with_suffix(".bag")
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if fmt.endswith("mcap") else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer as w:
        conns = {name: w.add_connection(name, typ, typestore=ts) for name, typ in topics.items()}
        for topic, t, msg in records:
            typ = topics[topic]
            data = ts.serialize_ros1(msg, typ) if fmt == "rosbag1" else ts.serialize_cdr(msg, typ)
            w.write(conns[topic], int(round(t * 1e9)), data)
    return path


YAWS = [0.0, 0.7, -2.5, 3.0]


def standard_records(ts):
    """Three scans and four odometry readings; receive time 0.02 s after the stamp."""
    scans = [
        # range_min 0.5, range_max 10: NaN, inf, 0.2 (< min), 12 (> max) -> no return; 10.0 stays
        (1.0, [1.0, np.nan, 2.5, np.inf, 0.2]),
        (1.1, [12.0, 0.5, 10.0, 3.25, 4.0]),
        (1.2, [5.0, 5.0, 5.0, 5.0, 5.0]),
    ]
    odoms = [
        (0.95, 0.0, 0.0, yaw_quat(YAWS[0])),
        (1.05, 1.5, -2.0, yaw_quat(YAWS[1])),
        (1.15, 2.0, 0.25, yaw_quat(YAWS[2], scale=2.0)),  # not a unit quaternion: same yaw
        (1.25, -3.0, 4.0, yaw_quat(YAWS[3])),
    ]
    recs = [("/scan", t + 0.02, scan_msg(ts, t, r)) for t, r in scans]
    recs += [("/odom", t + 0.02, odom_msg(ts, t, x, y, q)) for t, x, y, q in odoms]
    recs.sort(key=lambda r: r[1])
    return recs


STD_TOPICS = {"/scan": LS, "/odom": ODOM, "/chatter": "std_msgs/msg/String"}


@pytest.fixture(params=FORMATS)
def std_bag(request, tmp_path):
    fmt = request.param
    ts = _typestore(fmt)
    recs = standard_records(ts)
    recs.append(("/chatter", 1.0, ts.types["std_msgs/msg/String"](data="hello")))
    return fmt, write_bag(tmp_path / "std", fmt, STD_TOPICS, recs)


# ----------------------------------------------------------------------------- reading back


def test_read_back_every_field(std_bag):
    fmt, path = std_bag
    stream = read_rosbag(path)
    assert isinstance(stream, SensorStream) and isinstance(stream, RosbagStream)
    msgs = list(stream)
    assert [type(m).__name__[0] for m in msgs] == list("OLOLOLO")
    stamps = [m.timestamp for m in msgs]
    assert stamps == pytest.approx([0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25], abs=1e-9)

    scans = [m for m in msgs if isinstance(m, LaserScan)]
    angles = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    for s in scans:
        np.testing.assert_allclose(s.angles, angles, atol=1e-7)
        assert s.range_min == pytest.approx(0.5) and s.range_max == pytest.approx(10.0)
        assert s.reference_pose is None
    inf = np.inf
    np.testing.assert_array_equal(scans[0].ranges, [1.0, inf, 2.5, inf, inf])
    np.testing.assert_array_equal(scans[1].ranges, [inf, 0.5, 10.0, 3.25, 4.0])
    np.testing.assert_array_equal(scans[2].ranges, [5.0] * 5)

    odoms = [m for m in msgs if isinstance(m, Odometry)]
    xy = [(o.pose.x, o.pose.y) for o in odoms]
    assert xy == [(0.0, 0.0), (1.5, -2.0), (2.0, 0.25), (-3.0, 4.0)]
    for o, yaw in zip(odoms, YAWS):
        assert o.pose.theta == pytest.approx(yaw, abs=1e-12)

    assert stream.problems == []
    assert stream.source == str(path)
    m = stream.meta
    assert m["format"] == ("rosbag1" if fmt == "rosbag1" else "rosbag2")
    assert m["scan_topic"] == "/scan" and m["odom_topic"] == "/odom"
    assert m["scan_messages"] == 3 and m["odometry_messages"] == 4
    assert m["message_counts"] == {"/chatter": 1, "/odom": 4, "/scan": 3}
    assert m["topics"] == dict(sorted(STD_TOPICS.items()))
    assert m["beams"] == 5
    assert m["angle_min"] == pytest.approx(-1.0) and m["angle_increment"] == pytest.approx(0.5)
    assert m["range_min"] == pytest.approx(0.5) and m["range_max"] == pytest.approx(10.0)
    assert m["scan_frame_id"] == "laser"


def test_bag_topics(std_bag):
    _, path = std_bag
    assert bag_topics(path) == {
        "/chatter": "std_msgs/msg/String",
        "/odom": "nav_msgs/msg/Odometry",
        "/scan": "sensor_msgs/msg/LaserScan",
    }
    assert list(bag_topics(path)) == ["/chatter", "/odom", "/scan"]


def test_rosbag2_metadata_yaml_and_storage_file_are_accepted(tmp_path):
    path = write_bag(tmp_path / "b", "rosbag2-sqlite3", STD_TOPICS, standard_records(TS2))
    assert len(list(read_rosbag(path / "metadata.yaml"))) == 7
    (db3,) = path.glob("*.db3")
    assert bag_topics(db3)["/scan"] == LS
    path = write_bag(tmp_path / "m", "rosbag2-mcap", STD_TOPICS, standard_records(TS2))
    (mcap,) = path.glob("*.mcap")
    assert [m.timestamp for m in read_rosbag(mcap)][:2] == pytest.approx([0.95, 1.0])


def test_named_topics_and_scans_only(tmp_path):
    ts = TS1
    recs = standard_records(ts)
    recs.append(("/scan_rear", 1.01, scan_msg(ts, 1.01, [7.0] * 3, angle_min=-0.5, angle_max=0.5)))
    recs.sort(key=lambda r: r[1])
    path = write_bag(tmp_path / "two", "rosbag1", {"/scan": LS, "/scan_rear": LS, "/odom": ODOM}, recs)
    with pytest.raises(InvalidInputError, match=r"2 topics of type sensor_msgs/msg/LaserScan: /scan, /scan_rear"):
        read_rosbag(path)
    stream = read_rosbag(path, scan_topic="/scan_rear")
    msgs = list(stream)
    assert [type(m).__name__ for m in msgs].count("LaserScan") == 1
    assert stream.meta["odom_topic"] == "/odom" and stream.meta["beams"] == 3
    rear = next(m for m in msgs if isinstance(m, LaserScan))
    np.testing.assert_allclose(rear.angles, [-0.5, 0.0, 0.5])

    scans_only = write_bag(tmp_path / "only", "rosbag1", {"/base_scan": LS},
                           [("/base_scan", 2.0, scan_msg(ts, 2.0, [1, 2, 3, 4, 5]))])
    stream = read_rosbag(scans_only)
    msgs = list(stream)
    assert len(msgs) == 1 and isinstance(msgs[0], LaserScan) and msgs[0].timestamp == 2.0
    assert stream.meta["scan_topic"] == "/base_scan"
    assert stream.meta["odom_topic"] is None and stream.meta["odometry_messages"] == 0


def test_several_odometry_topics_must_be_named(tmp_path):
    ts = TS2
    recs = standard_records(ts) + [("/odom_filtered", 1.0, odom_msg(ts, 1.0, 9.0, 9.0, yaw_quat(0.0)))]
    path = write_bag(tmp_path / "b", "rosbag2-sqlite3", {"/scan": LS, "/odom": ODOM, "/odom_filtered": ODOM}, recs)
    with pytest.raises(InvalidInputError, match=r"/odom, /odom_filtered; name one with odom_topic="):
        read_rosbag(path)
    odoms = list(read_rosbag(path, odom_topic="/odom_filtered").odometry())
    assert [(o.pose.x, o.pose.y) for o in odoms] == [(9.0, 9.0)]


def test_no_scan_topic_is_an_error(tmp_path):
    ts = TS2
    path = write_bag(tmp_path / "b", "rosbag2-mcap", {"/odom": ODOM},
                     [("/odom", 1.0, odom_msg(ts, 1.0, 0.0, 0.0, yaw_quat(0.0)))])
    with pytest.raises(TopicNotFoundError) as info:
        read_rosbag(path)
    assert str(info.value) == (
        f"bag {path} has no topic of type sensor_msgs/msg/LaserScan; its topics are: /odom (nav_msgs/msg/Odometry)"
    )


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2-sqlite3"])
def test_absent_topic_lists_the_bags_topics(tmp_path, fmt):
    path = write_bag(tmp_path / "b", fmt, STD_TOPICS, standard_records(_typestore(fmt)))
    with pytest.raises(TopicNotFoundError) as info:
        read_rosbag(path, scan_topic="/laser")
    assert isinstance(info.value, KeyError)
    assert str(info.value) == (
        f"topic '/laser' is not in bag {path}; its topics are: /chatter (std_msgs/msg/String), "
        "/odom (nav_msgs/msg/Odometry), /scan (sensor_msgs/msg/LaserScan)"
    )
    with pytest.raises(TopicNotFoundError, match=r"topic '/wheel_odom' is not in bag .*/scan \(sensor_msgs"):
        read_rosbag(path, odom_topic="/wheel_odom")


def test_wrong_type_topic(tmp_path):
    path = write_bag(tmp_path / "b", "rosbag1", STD_TOPICS, standard_records(TS1))
    with pytest.raises(InvalidInputError) as info:
        read_rosbag(path, scan_topic="/odom")
    assert str(info.value) == f"scan_topic '/odom' of bag {path} has type nav_msgs/msg/Odometry, not {LS}"
    with pytest.raises(InvalidInputError, match=r"odom_topic '/chatter' .* has type std_msgs/msg/String, not nav_msgs"):
        read_rosbag(path, odom_topic="/chatter")


# ----------------------------------------------------------------------------- not a bag


def test_not_a_bag(tmp_path):
    missing = tmp_path / "nowhere.bag"
    with pytest.raises(FileFormatError) as info:
        read_rosbag(missing)
    assert str(info.value) == f"{missing}: no such file or directory" and info.value.path == str(missing)

    text_bag = tmp_path / "notes.bag"
    text_bag.write_text("hello\n")
    with pytest.raises(FileFormatError, match=r"notes\.bag: not a ROS 1 bag \(it does not start with '#ROSBAG V2\.0'\)"):
        read_rosbag(text_bag)
    with pytest.raises(FileFormatError, match=r"notes\.bag: not a ROS 1 bag"):
        bag_topics(text_bag)

    old = tmp_path / "old.bag"
    old.write_bytes(b"#ROSBAG V1.2\n" + b"\0" * 64)
    with pytest.raises(FileFormatError, match=r"old\.bag: ROS 1 bag format version 1\.2 is not supported"):
        read_rosbag(old)

    log = tmp_path / "robot.log"
    log.write_text("FLASER 0 0 0 0 0 0 0 0 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"robot\.log: not a ROS bag"):
        read_rosbag(log)

    empty_dir = tmp_path / "folder"
    empty_dir.mkdir()
    with pytest.raises(FileFormatError, match=r"folder: a folder that is not a ROS 2 bag \(no metadata\.yaml\)"):
        read_rosbag(empty_dir)

    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("just: text\n")
    with pytest.raises(FileFormatError, match=r"broken: cannot read the bag: .*missing"):
        read_rosbag(broken)

    for name in ("junk.db3", "junk.mcap"):
        junk = tmp_path / name
        junk.write_bytes(b"this is not a database, nor an mcap file" * 10)
        with pytest.raises(FileFormatError, match=rf"{name}: cannot read the bag"):
            read_rosbag(junk)

    truncated = tmp_path / "cut.bag"
    good = write_bag(tmp_path / "good", "rosbag1", STD_TOPICS, standard_records(TS1))
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(FileFormatError, match=r"cut\.bag: cannot read the bag"):
        read_rosbag(truncated)


# ----------------------------------------------------------------------------- problems


@pytest.mark.parametrize("fmt", FORMATS)
def test_malformed_scans_are_reported_and_skipped(tmp_path, fmt):
    ts = _typestore(fmt)
    recs = [
        ("/scan", 1.00, scan_msg(ts, 1.0, [1, 2, 3, 4, 5])),        # message 1: fine
        ("/odom", 1.01, odom_msg(ts, 1.01, 1.0, 2.0, yaw_quat(0.3))),  # message 2
        ("/scan", 1.10, scan_msg(ts, 1.1, [1, 2, 3, 4])),           # message 3: 4 ranges, 5 angles
        ("/odom", 1.11, odom_msg(ts, 1.11, 1.0, 2.0, (0.0, 0.0, 0.0, 0.0))),  # message 4: zero quaternion
        ("/scan", 1.20, scan_msg(ts, 1.2, [1, 2, 3, 4, 5], range_min=5.0, range_max=2.0)),  # 5: bad limits
        ("/scan", 1.30, scan_msg(ts, 1.3, [1, 2, 3], angle_increment=0.0)),  # message 6: zero increment
        ("/scan", 1.40, scan_msg(ts, 1.4, [6, 7, 8, 9, 9.5])),      # message 7: fine
    ]
    stream = read_rosbag(path := write_bag(tmp_path / "bad", fmt, {"/scan": LS, "/odom": ODOM}, recs))
    msgs = list(stream)
    assert [round(m.timestamp, 6) for m in msgs] == [1.0, 1.01, 1.4]
    np.testing.assert_array_equal(msgs[2].ranges, [6, 7, 8, 9, 9.5])
    assert [p["line"] for p in stream.problems] == [3, 4, 5, 6]
    msg = [p["message"] for p in stream.problems]
    assert msg[0] == (
        "/scan message 2 (t=1.100000000 s): 4 ranges but the beam angles call for 5 "
        "(from angle_min=-1, angle_max=1, angle_increment=0.5); skipped"
    )
    assert msg[1] == "/odom message 2 (t=1.110000000 s): zero orientation quaternion; skipped"
    assert msg[2].startswith("/scan message 3 (t=1.200000000 s): needs 0 <= range_min < range_max")
    assert msg[3].startswith("/scan message 4 (t=1.300000000 s): 3 ranges but the beam angles call for a non-zero")
    assert read_rosbag(path).meta["beams"] == 5


def test_first_scans_malformed_meta_beams_from_first_valid(tmp_path):
    ts = TS1
    recs = [("/scan", 1.0, scan_msg(ts, 1.0, [1, 2])), ("/scan", 1.1, scan_msg(ts, 1.1, [1, 2, 3], angle_min=-0.1,
                                                                                 angle_max=0.1, angle_increment=0.1))]
    stream = read_rosbag(write_bag(tmp_path / "b", "rosbag1", {"/scan": LS}, recs))
    assert stream.meta["beams"] == 3 and stream.meta["angle_min"] == pytest.approx(-0.1)
    assert len(list(stream)) == 1 and len(stream.problems) == 1


def test_stream_is_in_stamp_order_not_receive_order(tmp_path):
    ts = TS2
    # laser latency: each scan is received 0.3 s after its stamp, odometry 0.01 s after
    recs = [("/scan", t + 0.3, scan_msg(ts, t, [1, 2, 3, 4, 5])) for t in (1.0, 1.2, 1.4)]
    recs += [("/odom", t + 0.01, odom_msg(ts, t, t, 0.0, yaw_quat(0.0))) for t in (1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 3.0)]
    recs.sort(key=lambda r: r[1])
    # received at 3.5 s, after the odometry at 3.0 s released everything stamped before 2.0 s:
    # a scan stamped 1.45 s is too late (1.5 s is out), one stamped 1.9 s still finds its place
    recs.append(("/scan", 3.5, scan_msg(ts, 1.45, [1, 2, 3, 4, 5])))
    recs.append(("/scan", 3.6, scan_msg(ts, 1.9, [1, 2, 3, 4, 5])))
    stream = read_rosbag(write_bag(tmp_path / "b", "rosbag2-sqlite3", {"/scan": LS, "/odom": ODOM}, recs))
    msgs = list(stream)
    kinds = "".join(type(m).__name__[0] for m in msgs)
    stamps = [round(m.timestamp, 6) for m in msgs]
    assert stamps == [1.0, 1.0, 1.1, 1.2, 1.2, 1.3, 1.4, 1.4, 1.5, 1.9, 3.0]
    # equal stamps keep bag order: odometry (received first) before the scan
    assert kinds == "OLOOLOOLOLO"
    assert len(stream.problems) == 1
    p = stream.problems[0]
    assert p["line"] == 11
    assert p["message"].startswith("/scan message 4 (t=1.450000000 s): stamped 0.050000 s before a message already")
    assert p["message"].endswith("out of order by more than the 1.0 s reorder window); skipped")

    # with a window of 0 s the stream is still sorted where it can be, and the rest reported
    stream = read_rosbag(write_bag(tmp_path / "c", "rosbag2-sqlite3", {"/scan": LS, "/odom": ODOM}, recs),
                         reorder_window=0.0)
    stamps = [m.timestamp for m in stream]
    assert stamps == sorted(stamps)
    assert len(stamps) + len(stream.problems) == len(recs)
    with pytest.raises(InvalidInputError, match="reorder_window must be a finite number >= 0"):
        read_rosbag(tmp_path / "b", reorder_window=-1.0)


def test_negative_increment_is_reversed_and_zero_stamp_uses_receive_time(tmp_path):
    ts = TS1
    recs = [
        ("/scan", 4.5, scan_msg(ts, 4.0, [1.0, 2.0, 3.0], angle_min=0.5, angle_max=-0.5, angle_increment=-0.5)),
        ("/scan", 5.25, scan_msg(ts, 0.0, [1.0, 1.0, 1.0, 1.0, 1.0])),
        ("/scan", 5.5, scan_msg(ts, 0.0, [2.0, 2.0, 2.0, 2.0, 2.0])),
    ]
    stream = read_rosbag(write_bag(tmp_path / "b", "rosbag1", {"/scan": LS}, recs))
    a, b, c = list(stream)
    np.testing.assert_allclose(a.angles, [-0.5, 0.0, 0.5])
    np.testing.assert_array_equal(a.ranges, [3.0, 2.0, 1.0])
    assert (a.timestamp, b.timestamp, c.timestamp) == (4.0, 5.25, 5.5)
    assert stream.problems == [{
        "line": 2,
        "message": "/scan message 2: header.stamp is zero; using the bag's receive time 5.250000000 s for it "
        "and for every later zero-stamped message of /scan",
    }]


# ----------------------------------------------------------------------------- closing


@pytest.fixture
def open_count(monkeypatch):
    from rosbags.highlevel import AnyReader

    count = {"open": 0, "close": 0}
    real_open, real_close = AnyReader.open, AnyReader.close

    def counting_open(self):
        count["open"] += 1
        real_open(self)

    def counting_close(self):
        count["close"] += 1
        real_close(self)

    monkeypatch.setattr(AnyReader, "open", counting_open)
    monkeypatch.setattr(AnyReader, "close", counting_close)
    return count


def test_reader_is_closed_when_iteration_ends(tmp_path, open_count):
    path = write_bag(tmp_path / "b", "rosbag2-mcap", STD_TOPICS, standard_records(TS2))
    stream = read_rosbag(path)
    # topics checked and meta filled; the bag is closed again until iteration starts
    assert open_count == {"open": 1, "close": 1}
    assert len(list(stream)) == 7
    assert open_count == {"open": 2, "close": 2}

    with read_rosbag(path) as stream:
        next(stream)
        assert open_count == {"open": 4, "close": 3}
    assert open_count == {"open": 4, "close": 4}
    with pytest.raises(StopIteration):
        next(stream)

    stream = read_rosbag(path)
    stream.close()  # never iterated: nothing to close, no error
    assert open_count == {"open": 5, "close": 5}
    assert bag_topics(path) and open_count == {"open": 6, "close": 6}


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2-sqlite3"])
def test_undecodable_message_is_reported_and_skipped(tmp_path, fmt):
    ts = _typestore(fmt)
    ser = ts.serialize_ros1 if fmt == "rosbag1" else ts.serialize_cdr
    path = tmp_path / ("b.bag" if fmt == "rosbag1" else "b")
    writer = Writer1(path) if fmt == "rosbag1" else Writer2(path, version=9)
    with writer as w:
        c = w.add_connection("/scan", LS, typestore=ts)
        w.write(c, 1_000_000_000, ser(scan_msg(ts, 1.0, [1, 2, 3, 4, 5]), LS))
        w.write(c, 1_100_000_000, b"\x01\x02\x03")  # truncated payload
        w.write(c, 1_200_000_000, ser(scan_msg(ts, 1.2, [2, 2, 2, 2, 2]), LS))
    stream = read_rosbag(path)
    assert [m.timestamp for m in stream] == pytest.approx([1.0, 1.2])
    assert len(stream.problems) == 1
    assert stream.problems[0]["line"] == 2
    assert stream.problems[0]["message"].startswith("/scan message 2: cannot decode: ")
    assert stream.problems[0]["message"].endswith("; skipped")


# ----------------------------------------------------------------------------- sources and the CLI


@pytest.mark.parametrize("fmt, suffix", [("rosbag2-sqlite3", "*.db3"), ("rosbag2-mcap", "*.mcap")])
def test_a_lone_ros2_storage_file_is_opened_as_a_bag(tmp_path, fmt, suffix):
    from dashkb.perception.sources import open_source, source_format

    path = write_bag(tmp_path / "b", fmt, STD_TOPICS, standard_records(TS2))
    (lone,) = path.glob(suffix)
    assert source_format(lone) == "rosbag2"
    msgs = list(open_source(lone))
    assert sum(isinstance(m, LaserScan) for m in msgs) == 3 and sum(isinstance(m, Odometry) for m in msgs) == 4


@pytest.mark.parametrize("fmt", FORMATS)
def test_map_on_a_bag_without_messages_is_a_clear_error(tmp_path, fmt, capsys):
    from dashkb.cli import main

    path = write_bag(tmp_path / "empty", fmt, {"/scan": LS, "/odom": ODOM}, [])
    assert main(["map", str(path), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (f"dashkb map: error: {path}: no laser scans to map: the source holds "
                                       "0 usable scans\n")

