"""Open any recorded source of sensor data by its file, and summarise a stream.

:func:`open_source` tells the formats apart by their content, not their names:

* a folder holding ``metadata.yaml``: a ROS 2 bag;
* a file starting with ``#ROSBAG``: a ROS 1 bag;
* a lone SQLite (``.db3``) or MCAP file: one storage file of a ROS 2 bag;
* anything else (plain or gzip'd text): a CARMEN log.

:func:`summarize` consumes a stream and returns the facts ``dashkb info`` prints (and writes
with ``--json``): ``format``, ``scans``, ``odometry``, ``beams``, ``time_span_s``,
``reference_poses``, ``problems`` and the source's ``meta``. ``time_span_s`` is None when the
source has no clock (CARMEN logs whose timestamps are all equal).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.poses import PoseTrack, read_pose_file
from dashkb.perception.sensors import LaserScan, Odometry, SensorStream

__all__ = ["source_format", "open_source", "summarize", "external_poses", "odometry_topic_beside"]


def source_format(path: str | os.PathLike) -> str:
    """The format of a recorded source: ``"rosbag2"``, ``"rosbag1"`` or ``"carmen"``, told apart
    by content (a ROS 2 storage file by its SQLite or MCAP magic bytes).

    Raises:
        FileFormatError: the path does not exist.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return "rosbag2"
        raise FileFormatError("a folder that is not a ROS 2 bag (no metadata.yaml)", path=str(p))
    if not p.is_file():
        raise FileFormatError("no such file", path=str(p))
    with open(p, "rb") as f:
        head = f.read(16)
    if head.startswith(b"#ROSBAG"):
        return "rosbag1"
    if head.startswith(_SQLITE_MAGIC) or head.startswith(_MCAP_MAGIC):
        return "rosbag2"
    return "carmen"


_SQLITE_MAGIC = b"SQLite format 3\x00"
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def open_source(
    path: str | os.PathLike,
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    strict: bool = False,
) -> SensorStream:
    """Open a CARMEN log or a ROS 1/2 bag as a :class:`SensorStream`.

    Args:
        path: the log file or the bag (a ROS 2 bag is a folder).
        scan_topic: bag topic of ``sensor_msgs/LaserScan`` (default: the bag's only one).
        odom_topic: bag topic of ``nav_msgs/Odometry`` (default: the bag's only one).
        strict: CARMEN only: refuse the file at its first malformed line instead of
            reporting and skipping it.
    """
    fmt = source_format(path)
    if fmt == "carmen":
        from dashkb.perception.carmen import read_carmen

        return read_carmen(path, strict=strict)
    from dashkb.perception.rosbag import read_rosbag

    return read_rosbag(path, scan_topic=scan_topic, odom_topic=odom_topic)


def summarize(stream: SensorStream) -> dict:
    """Consume a stream and return what it held (see the module docstring for the keys)."""
    n_scans = n_odom = 0
    t_min, t_max = math.inf, -math.inf
    beam_counts: dict[int, int] = {}
    angle_min, angle_max = math.inf, -math.inf
    range_min, range_max = math.inf, -math.inf
    no_return = total_beams = 0
    has_ref = False
    for msg in stream:
        t_min = min(t_min, msg.timestamp)
        t_max = max(t_max, msg.timestamp)
        if isinstance(msg, LaserScan):
            n_scans += 1
            beam_counts[msg.n_beams] = beam_counts.get(msg.n_beams, 0) + 1
            angle_min = min(angle_min, float(msg.angles[0]))
            angle_max = max(angle_max, float(msg.angles[-1]))
            range_min = min(range_min, msg.range_min)
            range_max = max(range_max, msg.range_max)
            no_return += int(np.count_nonzero(~msg.hit_mask))
            total_beams += msg.n_beams
            has_ref = has_ref or msg.reference_pose is not None
        elif isinstance(msg, Odometry):
            n_odom += 1
    beams: dict = {}
    if n_scans:
        common = max(beam_counts, key=beam_counts.get)
        beams = {
            "count": common,
            "counts": {str(k): v for k, v in sorted(beam_counts.items())},
            "angle_min_deg": math.degrees(angle_min),
            "angle_max_deg": math.degrees(angle_max),
            "range_min_m": range_min,
            "range_max_m": range_max,
            "no_return_fraction": no_return / total_beams if total_beams else 0.0,
        }
    meta = {k: v for k, v in stream.meta.items() if isinstance(v, (str, int, float, bool))}
    span: float | None = (t_max - t_min) if n_scans + n_odom else 0.0
    if "time_span_s" in stream.meta:  # the source knows better (e.g. a log without a clock: None)
        span = stream.meta["time_span_s"]
    return {
        "source": stream.source,
        "format": str(stream.meta.get("format", "unknown")),
        "scans": n_scans,
        "odometry": n_odom,
        "beams": beams,
        "time_span_s": span,
        "reference_poses": has_ref,
        "problems": [{"line": int(p["line"]), "message": str(p["message"])} for p in stream.problems],
        "meta": meta,
    }


def external_poses(source: str | os.PathLike | None, poses: str | os.PathLike | None = None,
                   pose_topic: str | None = None) -> PoseTrack | None:
    """The user's poses for a recorded ``source`` (what ``--poses`` / ``--pose-topic`` give):
    a pose file (:func:`read_pose_file`), or a topic of the bag ``source``
    (:func:`~dashkb.perception.rosbag.read_pose_topic`); None when neither is given.

    Raises:
        InvalidInputError: both given, no recorded source, or a pose topic for a CARMEN log.
    """
    if poses is None and pose_topic is None:
        return None
    if poses is not None and pose_topic is not None:
        raise InvalidInputError("give at most one of a pose file (--poses) and a pose topic (--pose-topic)")
    if source is None:
        raise InvalidInputError("external poses (--poses, --pose-topic) go with a recorded log or bag, not a world")
    if poses is not None:
        return read_pose_file(poses)
    if source_format(source) == "carmen":
        raise InvalidInputError(f"--pose-topic needs a ROS bag; {source} is a CARMEN log (give its poses with --poses)")
    from dashkb.perception.rosbag import read_pose_topic

    return read_pose_topic(source, pose_topic)


def odometry_topic_beside(source: str | os.PathLike, pose_topic: str | None, odom_topic: str | None) -> str | None:
    """The odometry topic to read from a bag beside a pose topic: ``odom_topic`` if named;
    else, when the pose topic is itself a ``nav_msgs/Odometry`` topic (a filter's output beside
    the wheel odometry), the bag's only other one (None: let the reader choose)."""
    if odom_topic is not None or pose_topic is None:
        return odom_topic
    from dashkb.perception.rosbag import ODOMETRY_TYPE, bag_topics

    others = [t for t, typ in bag_topics(source).items() if typ == ODOMETRY_TYPE and t != pose_topic]
    return others[0] if len(others) == 1 else None
