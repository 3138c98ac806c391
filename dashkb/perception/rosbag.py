"""Read laser scans and odometry from ROS 1 and ROS 2 bags, through the ``rosbags`` library.

No ROS installation is needed: `rosbags <https://gitlab.com/ternaris/rosbags>`_ parses the
bag formats and the message encodings (ROS 1 serialisation, CDR) itself.

What is read:

* ``sensor_msgs/LaserScan``: beam ``i`` has angle ``angle_min + i * angle_increment`` [rad];
  ranges that are NaN, infinite, below ``range_min`` or above ``range_max`` become ``np.inf``
  (no return). A scan recorded with a negative ``angle_increment`` (a laser mounted upside
  down) is reversed so that its angles increase, as :class:`LaserScan` requires. The laser's
  mounting pose (tf) is not read: ``sensor_offset`` stays the identity.
* ``nav_msgs/Odometry``: x [m], y [m] of ``pose.pose.position`` and the yaw [rad] of the
  orientation quaternion (``atan2(2(wz + xy), w^2 + x^2 - y^2 - z^2)``, which does not need a
  unit quaternion). The covariance and the twist are not read.

Timestamps are the messages' ``header.stamp`` [s] (``sec + nanosec * 1e-9``). A message whose
stamp is exactly zero (a driver that never set it) gets the bag's receive time instead, which is
reported once per topic.

Bag layouts accepted by :func:`read_rosbag` and :func:`bag_topics`:

* a ROS 1 bag: a file named ``*.bag`` starting with ``#ROSBAG V2.0``;
* a ROS 2 bag: a folder holding ``metadata.yaml`` and its sqlite3 (``.db3``) or MCAP files
  (``metadata.yaml`` itself may be given), or a single ``.db3`` / ``.mcap`` file.

Message definitions embedded in the bag are used; a ROS 2 bag without them (sqlite3 bags
before Iron) is decoded with rosbags' typestore of the latest ROS 2 LTS, a ROS 1 bag with Noetic's.

Problems and their ``line``: a bag has no lines, so the ``line`` of a problem is the 1-based
index of the message among the messages read (those of the scan topic and, when used, the
odometry topic) in the bag's storage order (receive time). The message text also names the
topic, the message's index within its topic and its time, which do not depend on which topics
were read.

Time order: bags store messages in receive order, while the stream is ordered by header stamp.
A reorder buffer holds every message until a message stamped more than ``reorder_window``
seconds later has been read, then releases them in stamp order (ties in bag order). A message
that arrives after a later-stamped one has already been released (more than the window late) is
reported and skipped.

Examples:
    >>> import tempfile, pathlib
    >>> from rosbags.rosbag1 import Writer
    >>> from rosbags.typesys import Stores, get_typestore
    >>> ts = get_typestore(Stores.ROS1_NOETIC)
    >>> T = ts.types
    >>> msg = T["sensor_msgs/msg/LaserScan"](
    ...     header=T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=0),
    ...                                     frame_id="laser"),
    ...     angle_min=-0.5, angle_max=0.5, angle_increment=0.5, time_increment=0.0, scan_time=0.1,
    ...     range_min=0.1, range_max=10.0, ranges=np.array([1.0, np.nan, 20.0], dtype=np.float32),
    ...     intensities=np.zeros(0, dtype=np.float32))
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "demo.bag"
    >>> with Writer(path) as w:
    ...     c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
    ...     w.write(c, 3_000_000_000, ts.serialize_ros1(msg, "sensor_msgs/msg/LaserScan"))
    >>> bag_topics(path)
    {'/scan': 'sensor_msgs/msg/LaserScan'}
    >>> with read_rosbag(path) as stream:
    ...     scan = next(stream)
    >>> scan.timestamp, scan.ranges.tolist(), scan.angles.tolist()
    (3.0, [1.0, inf, inf], [-0.5, 0.0, 0.5])
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError, TopicNotFoundError
from dashkb.perception.sensors import LaserScan, Message, Odometry, Pose2D, SensorStream

__all__ = [
    "LASER_SCAN_TYPE",
    "ODOMETRY_TYPE",
    "RosbagStream",
    "bag_topics",
    "read_rosbag",
    "POSE_TYPES",
    "read_pose_topic",
]

LASER_SCAN_TYPE = "sensor_msgs/msg/LaserScan"
"""The message type of laser scans, as rosbags names it for ROS 1 and ROS 2 bags alike."""

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
"""The message type of odometry, as rosbags names it for ROS 1 and ROS 2 bags alike."""

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped", ODOMETRY_TYPE)
"""The message types :func:`read_pose_topic` reads poses from."""

_ROS2_FILE_SUFFIXES = (".db3", ".mcap")
_PEEK_SCANS = 10  # scans tried when read_rosbag fills meta["beams"] before iterating


class RosbagStream(SensorStream):
    """The :class:`SensorStream` of a bag, which also holds the bag open while it is read.

    The bag is opened at the first ``next()`` and closed when the messages are exhausted,
    when reading fails, when :meth:`close` is called, or when the stream is garbage-collected.
    Use it as a context manager (``with read_rosbag(p) as s:``) to close it at a known point
    when not reading to the end.

    ``problems`` grows while the stream is read: it is complete once the stream is exhausted.
    """

    def close(self) -> None:
        """Stop reading and close the bag (harmless if it is closed or was never opened)."""
        close = getattr(self._it, "close", None)
        if close is not None:
            close()

    def __enter__(self) -> RosbagStream:
        return self

    def __exit__(self, *exc_info) -> bool:
        self.close()
        return False


def bag_topics(path: str | os.PathLike) -> dict[str, str]:
    """The topics of a ROS 1 or ROS 2 bag and their message types, sorted by topic.

    Types are named the ROS 2 way for both formats (``'sensor_msgs/msg/LaserScan'``). A topic
    recorded with several types (rare) maps to those types joined with ``' | '``.

    Raises:
        FileFormatError: the path is missing or is not a bag rosbags can read.
    """
    bag, is_ros1 = _bag_path(path)
    with _open_reader(bag, is_ros1) as reader:
        return _topic_types(reader)


def read_rosbag(
    path: str | os.PathLike,
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    reorder_window: float = 1.0,
) -> RosbagStream:
    """Read the laser scans and odometry of a ROS 1 or ROS 2 bag as a :class:`SensorStream`.

    The stream is lazy: the bag is read message by message while it is iterated and closed
    when iteration ends (see :class:`RosbagStream`). The topics are checked, and ``meta`` is
    filled, before this function returns.

    Args:
        path: a ROS 1 ``.bag`` file, a ROS 2 bag folder (or its ``metadata.yaml``), or a
            single ROS 2 ``.db3`` / ``.mcap`` file.
        scan_topic: the ``sensor_msgs/LaserScan`` topic. ``None``: the bag's only one.
        odom_topic: the ``nav_msgs/Odometry`` topic. ``None``: the bag's only one, or no
            odometry (scans only) if the bag has none.
        reorder_window: how far [s] (in header stamps) a message may arrive out of stamp
            order and still be put in its place; see the module docstring.

    Returns:
        A :class:`RosbagStream` of :class:`LaserScan` and :class:`Odometry` in stamp order,
        with ``source`` the bag's path and ``meta`` holding: ``format`` (``"rosbag1"`` or
        ``"rosbag2"``), ``scan_topic``, ``odom_topic`` (``None`` for scans only),
        ``scan_messages`` and ``odometry_messages`` (counts in the bag's index),
        ``topics`` (every topic -> type), ``message_counts`` (every topic -> count), and the
        layout of the first valid scan (among the first few): ``beams``, ``angle_min``,
        ``angle_increment`` [rad], ``range_min``, ``range_max`` [m], ``scan_frame_id``
        (``beams`` is ``None`` if none of them is valid).

    Raises:
        FileFormatError: the path is missing, is not a bag, or cannot be read.
        TopicNotFoundError: a named topic is not in the bag, or the bag has no laser scan
            topic; the message lists the bag's topics and their types.
        InvalidInputError: a named topic has another type, a topic is left to be found and the
            bag has several of that type, or ``reorder_window`` is negative.
    """
    if not (isinstance(reorder_window, (int, float)) and math.isfinite(reorder_window) and reorder_window >= 0):
        raise InvalidInputError(f"reorder_window must be a finite number >= 0 [s], got {reorder_window!r}")
    bag, is_ros1 = _bag_path(path)
    fmt = "rosbag1" if is_ros1 else "rosbag2"
    with _open_reader(bag, is_ros1) as reader:
        topics = _topic_types(reader)
        try:
            counts = {name: int(info.msgcount) for name, info in _topic_infos(reader)}
        except (TypeError, ValueError, OverflowError) as err:
            raise FileFormatError(f"a message count of the bag is not a number: {_describe(err)}",
                                  path=str(bag)) from err
        scan = _choose_topic(bag, topics, scan_topic, LASER_SCAN_TYPE, "scan_topic", required=True)
        odom = _choose_topic(bag, topics, odom_topic, ODOMETRY_TYPE, "odom_topic", required=False)
        layout = _peek_layout(reader, bag, scan)
    meta = {
        "format": fmt,
        "scan_topic": scan,
        "odom_topic": odom,
        "scan_messages": counts[scan],
        "odometry_messages": counts[odom] if odom is not None else 0,
        "topics": topics,
        "message_counts": counts,
        **layout,
    }
    problems: list[dict] = []
    messages = _messages(bag, is_ros1, scan, odom, float(reorder_window), problems)
    return RosbagStream(messages, source=str(bag), meta=meta, problems=problems)


# --------------------------------------------------------------------------- opening


def _bag_path(path: str | os.PathLike) -> tuple[Path, bool]:
    """Check that ``path`` looks like a bag; return the path to open and whether it is ROS 1."""
    if not isinstance(path, (str, os.PathLike)):
        raise InvalidInputError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    if not p.exists():
        raise FileFormatError("no such file or directory", path=str(p))
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise FileFormatError("a folder that is not a ROS 2 bag (no metadata.yaml)", path=str(p))
        if p.suffix == ".bag":
            raise FileFormatError(
                "a ROS 2 bag folder whose name ends in '.bag' is taken for a ROS 1 bag by rosbags; "
                "rename the folder",
                path=str(p),
            )
        return p, False
    try:
        with open(p, "rb") as f:
            head = f.read(13)
    except OSError as err:
        raise FileFormatError(f"cannot read: {err}", path=str(p)) from err
    if p.suffix == ".bag":
        if head != b"#ROSBAG V2.0\n":
            if head.startswith(b"#ROSBAG V"):
                version = head[len(b"#ROSBAG V"):].strip().decode("ascii", "replace")
                raise FileFormatError(f"ROS 1 bag format version {version} is not supported (only 2.0)", path=str(p))
            raise FileFormatError("not a ROS 1 bag (it does not start with '#ROSBAG V2.0')", path=str(p))
        return p, True
    if head.startswith(b"#ROSBAG"):
        raise FileFormatError("a ROS 1 bag must be named '*.bag' for rosbags to read it; rename it", path=str(p))
    if p.suffix in _ROS2_FILE_SUFFIXES:
        return p, False
    raise FileFormatError(
        "not a ROS bag: expected a ROS 1 '.bag' file, a ROS 2 bag folder with metadata.yaml, "
        "or a ROS 2 '.db3' / '.mcap' file",
        path=str(p),
    )


def _reader_errors() -> tuple[type[BaseException], ...]:
    import sqlite3
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    extra: tuple[type[BaseException], ...] = ()
    try:  # rosbags reads sqlite3 bags through apsw where installed: "database disk image is malformed"
        import apsw

        extra += (apsw.Error,)
    except ImportError:
        pass
    try:  # MCAP chunks may be zstd- or lz4-compressed; a damaged chunk raises their errors
        import zstandard

        extra += (zstandard.ZstdError,)
    except ImportError:
        pass
    # a damaged length field makes a reader ask for an absurd allocation (MemoryError,
    # OverflowError) or misparse a structure (TypeError, AssertionError, RuntimeError from lz4)
    return (
        AnyReaderError, ReaderError1, ReaderError2, SerdeError, TypesysError, sqlite3.Error,
        struct.error, OSError, EOFError, ValueError, KeyError, IndexError, UnicodeDecodeError,
        MemoryError, OverflowError, TypeError, AssertionError, RuntimeError, *extra,
    )


class _open_reader:
    """Context manager: an open rosbags ``AnyReader`` whose failures become FileFormatError."""

    def __init__(self, bag: Path, is_ros1: bool) -> None:
        self.bag = bag
        self.is_ros1 = is_ros1
        self.reader = None

    def __enter__(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        store = Stores.ROS1_NOETIC if self.is_ros1 else Stores.LATEST
        try:
            reader = AnyReader([self.bag], default_typestore=get_typestore(store))
            reader.open()
        except _reader_errors() as err:
            raise FileFormatError(f"cannot read the bag: {_describe(err)}", path=str(self.bag)) from err
        self.reader = reader
        return reader

    def __exit__(self, *exc_info) -> bool:
        reader, self.reader = self.reader, None
        if reader is not None and reader.stack is not None:
            reader.close()
        return False


def _describe(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return text if type(err).__name__ in text else f"{type(err).__name__}: {text}"


def _topic_infos(reader) -> list:
    """``reader.topics`` sorted; a bag whose index cannot be read (a damaged metadata.yaml:
    a message count that is not a number) is a FileFormatError."""
    try:
        return sorted(reader.topics.items())
    except _reader_errors() as err:
        raise FileFormatError(f"cannot read the bag's topics: {_describe(err)}",
                              path=str(getattr(reader, "paths", ["?"])[0])) from err


def _topic_types(reader) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, info in _topic_infos(reader):
        if info.msgtype is not None:
            out[name] = info.msgtype
        else:
            out[name] = " | ".join(sorted({c.msgtype for c in info.connections}))
    return out


def _topic_list(topics: dict[str, str]) -> str:
    if not topics:
        return "it has no topics"
    return "its topics are: " + ", ".join(f"{name} ({typ})" for name, typ in topics.items())


def _choose_topic(
    bag: Path, topics: dict[str, str], wanted: str | None, msgtype: str, arg: str, *, required: bool
) -> str | None:
    if wanted is not None:
        if not isinstance(wanted, str):
            raise InvalidInputError(f"{arg} must be a topic name (str) or None, got {type(wanted).__name__}")
        if wanted not in topics:
            raise TopicNotFoundError(f"topic {wanted!r} is not in bag {bag}; {_topic_list(topics)}")
        if topics[wanted] != msgtype:
            raise InvalidInputError(
                f"{arg} {wanted!r} of bag {bag} has type {topics[wanted]}, not {msgtype}"
            )
        return wanted
    found = [name for name, typ in topics.items() if typ == msgtype]
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        raise InvalidInputError(
            f"bag {bag} has {len(found)} topics of type {msgtype}: {', '.join(found)}; name one with {arg}="
        )
    if required:
        raise TopicNotFoundError(f"bag {bag} has no topic of type {msgtype}; {_topic_list(topics)}")
    return None


def _connections(reader, topics: list[str]):
    return [c for c in reader.connections if c.topic in topics]


# --------------------------------------------------------------------------- conversion


class _Skip(Exception):
    """A message that cannot be converted; the text says why."""


def _stamp(msg) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _scan_from_msg(msg, timestamp: float) -> LaserScan:
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    n = int(ranges.shape[0])
    a0, a1, inc = float(msg.angle_min), float(msg.angle_max), float(msg.angle_increment)
    rmin, rmax = float(msg.range_min), float(msg.range_max)
    if not all(math.isfinite(v) for v in (a0, a1, inc)):
        raise _Skip(f"non-finite beam layout (angle_min={a0}, angle_max={a1}, angle_increment={inc})")
    if not (math.isfinite(rmin) and math.isfinite(rmax) and 0.0 <= rmin < rmax):
        raise _Skip(f"needs 0 <= range_min < range_max, both finite; got range_min={rmin}, range_max={rmax}")
    if n == 0:
        raise _Skip("no ranges")
    if inc == 0.0:
        expected = 1 if a0 == a1 else None
    else:
        expected = round((a1 - a0) / inc) + 1
    if expected != n:
        want = (
            f"{expected} (from angle_min={a0:.6g}, angle_max={a1:.6g}, angle_increment={inc:.6g})"
            if expected is not None
            else f"a non-zero angle_increment (angle_min={a0:.6g}, angle_max={a1:.6g})"
        )
        raise _Skip(f"{n} ranges but the beam angles call for {want}")
    angles = a0 + inc * np.arange(n, dtype=np.float64)
    bad = ~np.isfinite(ranges) | (ranges < rmin) | (ranges > rmax)
    ranges[bad] = np.inf
    if inc < 0.0:
        angles, ranges = angles[::-1], ranges[::-1]
    return LaserScan(timestamp, ranges, angles, rmin, rmax)


def _odometry_from_msg(msg, timestamp: float) -> Odometry:
    pos = msg.pose.pose.position
    q = msg.pose.pose.orientation
    x, y = float(pos.x), float(pos.y)
    qx, qy, qz, qw = float(q.x), float(q.y), float(q.z), float(q.w)
    if not all(math.isfinite(v) for v in (x, y, qx, qy, qz, qw)):
        raise _Skip(f"non-finite pose (x={x}, y={y}, quaternion x={qx}, y={qy}, z={qz}, w={qw})")
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-12:
        raise _Skip("zero orientation quaternion")
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)
    return Odometry(timestamp, Pose2D(x, y, yaw))


def _peek_layout(reader, bag: Path, scan_topic: str) -> dict:
    """Beam layout of the first valid scan among the first few (``beams`` None if none)."""
    layout = {
        "beams": None, "angle_min": None, "angle_increment": None,
        "range_min": None, "range_max": None, "scan_frame_id": None,
    }
    try:
        for k, (conn, bag_ns, raw) in enumerate(reader.messages(_connections(reader, [scan_topic]))):
            if k >= _PEEK_SCANS:
                break
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                scan = _scan_from_msg(msg, _stamp(msg) or bag_ns * 1e-9)
            except (_Skip, AttributeError, InvalidInputError, *_reader_errors()):
                continue
            layout.update(
                beams=scan.n_beams,
                angle_min=float(scan.angles[0]),
                angle_increment=float(scan.angles[1] - scan.angles[0]) if scan.n_beams > 1 else 0.0,
                range_min=scan.range_min,
                range_max=scan.range_max,
                scan_frame_id=str(msg.header.frame_id),
            )
            break
    except _reader_errors() as err:
        raise FileFormatError(f"cannot read the messages of {scan_topic}: {_describe(err)}", path=str(bag)) from err
    return layout


# --------------------------------------------------------------------------- the stream


def _read_raw(reader, topics: list[str], bag: Path, errors: tuple, of: str = "") -> Iterator[tuple]:
    """The ``(connection, bag time [ns], raw bytes)`` of the topics' messages in bag order; a
    reader error stops it with a :class:`FileFormatError` naming the message it could not read
    (``of``: what the messages are of, for the text)."""
    it = reader.messages(_connections(reader, topics))
    index = 0
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except errors as err:
            raise FileFormatError(f"cannot read past message {index}{of}: {_describe(err)}",
                                  path=str(bag), line=index + 1) from err
        index += 1
        yield item


def _messages(
    bag: Path,
    is_ros1: bool,
    scan_topic: str,
    odom_topic: str | None,
    window: float,
    problems: list[dict],
) -> Iterator[Message]:
    """Yield the converted messages in stamp order; the bag is open only while this runs."""
    topics = [scan_topic] if odom_topic is None else [scan_topic, odom_topic]
    errors = _reader_errors()
    with _open_reader(bag, is_ros1) as reader:
        per_topic = dict.fromkeys(topics, 0)
        zero_stamp_reported: set[str] = set()
        heap: list[tuple[float, int, Message]] = []
        newest = -math.inf  # newest stamp read so far
        released = -math.inf  # stamp of the last message yielded
        for index, (conn, bag_ns, raw) in enumerate(_read_raw(reader, topics, bag, errors), start=1):
            topic = conn.topic
            per_topic[topic] += 1
            where = f"{topic} message {per_topic[topic]}"
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = _stamp(msg)
                if stamp == 0.0:
                    stamp = bag_ns * 1e-9
                    if topic not in zero_stamp_reported:
                        zero_stamp_reported.add(topic)
                        problems.append({
                            "line": index,
                            "message": f"{where}: header.stamp is zero; using the bag's receive time "
                            f"{stamp:.9f} s for it and for every later zero-stamped message of {topic}",
                        })
                where += f" (t={stamp:.9f} s)"
                if topic == scan_topic:
                    out: Message = _scan_from_msg(msg, stamp)
                else:
                    out = _odometry_from_msg(msg, stamp)
            except _Skip as why:
                problems.append({"line": index, "message": f"{where}: {why}; skipped"})
                continue
            except (AttributeError, InvalidInputError, *errors) as err:
                problems.append({"line": index, "message": f"{where}: cannot decode: {_describe(err)}; skipped"})
                continue
            if stamp < released:
                problems.append({
                    "line": index,
                    "message": f"{where}: stamped {released - stamp:.6f} s before a message already "
                    f"yielded (out of order by more than the {window} s reorder window); skipped",
                })
                continue
            heapq.heappush(heap, (stamp, index, out))
            newest = max(newest, stamp)
            while heap and heap[0][0] < newest - window:
                released, _, ready = heapq.heappop(heap)
                yield ready
        while heap:
            released, _, ready = heapq.heappop(heap)
            yield ready


# --------------------------------------------------------------------------- external poses


def read_pose_topic(path: str | os.PathLike, topic: str):
    """Read a topic of poses (a SLAM's or a localiser's output) from a ROS 1 or ROS 2 bag.

    The topic's type must be one of :data:`POSE_TYPES`: ``geometry_msgs/PoseStamped``
    (``pose``), ``geometry_msgs/PoseWithCovarianceStamped`` or ``nav_msgs/Odometry``
    (``pose.pose``; the covariance is not read). Each message gives x [m], y [m] of the
    position and the yaw [rad] of the orientation
    (:func:`~dashkb.perception.poses.yaw_from_quaternions`) at its ``header.stamp`` (zero
    stamps: the receive time, reported once). The poses are put in stamp order; a message with
    a non-finite pose, a zero quaternion or the stamp of an earlier one is reported (``line``:
    its 1-based index among the topic's messages) and skipped. The frame is whatever the
    messages' ``header.frame_id`` is (usually ``map``); the laser's mounting offset is not
    read, as for the scans.

    Returns:
        A :class:`~dashkb.perception.poses.PoseTrack` (``source`` ``"BAG:TOPIC"``, ``format``
        the message type).

    Raises:
        FileFormatError: not a bag, unreadable, or no valid pose on the topic.
        TopicNotFoundError: the topic is not in the bag (the message lists its topics).
        InvalidInputError: the topic has another type.
    """
    from dashkb.perception.poses import PoseTrack, yaw_from_quaternions

    if not isinstance(topic, str) or not topic:
        raise InvalidInputError(f"topic must be a topic name, got {topic!r}")
    bag, is_ros1 = _bag_path(path)
    errors = _reader_errors()
    problems: list[dict] = []
    rows: list[tuple[float, int, float, float, float, float, float, float]] = []
    with _open_reader(bag, is_ros1) as reader:
        topics = _topic_types(reader)
        if topic not in topics:
            raise TopicNotFoundError(f"topic {topic!r} is not in bag {bag}; {_topic_list(topics)}")
        if topics[topic] not in POSE_TYPES:
            raise InvalidInputError(f"pose topic {topic!r} of bag {bag} has type {topics[topic]}, not one of "
                                    f"{', '.join(POSE_TYPES)}")
        msgtype = topics[topic]
        zero_reported = False
        index = 0
        for index, (conn, bag_ns, raw) in enumerate(_read_raw(reader, [topic], bag, errors, f" of {topic}"),
                                                    start=1):
            where = f"{topic} message {index}"
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = _stamp(msg)
                pose = msg.pose if msgtype == POSE_TYPES[0] else msg.pose.pose
                vals = (float(pose.position.x), float(pose.position.y), float(pose.orientation.x),
                        float(pose.orientation.y), float(pose.orientation.z), float(pose.orientation.w))
            except (AttributeError, InvalidInputError, *errors) as err:
                problems.append({"line": index, "message": f"{where}: cannot decode: {_describe(err)}; skipped"})
                continue
            if stamp == 0.0:
                stamp = bag_ns * 1e-9
                if not zero_reported:
                    zero_reported = True
                    problems.append({"line": index, "message": f"{where}: header.stamp is zero; using the bag's "
                                     f"receive time {stamp:.9f} s for it and every later zero-stamped pose"})
            if not all(math.isfinite(v) for v in vals):
                problems.append({"line": index, "message": f"{where} (t={stamp:.9f} s): non-finite pose "
                                 f"(x={vals[0]}, y={vals[1]}, quaternion {vals[2:]}); skipped"})
                continue
            if sum(v * v for v in vals[2:]) < 1e-12:
                problems.append({"line": index, "message": f"{where} (t={stamp:.9f} s): zero orientation quaternion; "
                                 "skipped"})
                continue
            rows.append((stamp, index, *vals))
    rows.sort(key=lambda r: (r[0], r[1]))
    kept: list[tuple] = []
    for r in rows:
        if kept and r[0] <= kept[-1][0]:
            problems.append({"line": r[1], "message": f"{topic} message {r[1]} (t={r[0]:.9f} s): the same stamp as "
                             f"message {kept[-1][1]}; skipped"})
            continue
        kept.append(r)
    problems.sort(key=lambda d: d["line"])
    if not kept:
        raise FileFormatError(f"no valid pose on topic {topic} ({index} messages, {len(problems)} reported)",
                              path=str(bag))
    arr = np.array([r[2:] for r in kept], dtype=np.float64)
    poses = np.column_stack([arr[:, 0], arr[:, 1], yaw_from_quaternions(arr[:, 2:6])])
    return PoseTrack(np.array([r[0] for r in kept]), poses, source=f"{bag}:{topic}", format=msgtype,
                     problems=problems)
