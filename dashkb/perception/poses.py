"""External poses: a trajectory from the user's own SLAM, and mapping with those known poses.

A user who already runs a SLAM (slam_toolbox, Cartographer, AMCL on a known map) gives its
poses instead of running dashkb's filter. They come as a :class:`PoseTrack` (times and poses
in increasing time), read by :func:`read_pose_file` from a text file or by
:func:`dashkb.perception.rosbag.read_pose_topic` from a bag topic, and
:class:`KnownPoseMapper` integrates the scans at the poses interpolated to the scan times
(occupancy grid mapping with known poses, Thrun, Burgard, Fox, *Probabilistic Robotics* 9.2):
no scan matching, no particles.

Pose files (:func:`read_pose_file` tells the layouts apart by the first line holding data):

* **TUM** (the TUM RGB-D benchmark's trajectory format, written by Cartographer's and
  ORB-SLAM's exporters): ``t x y z qx qy qz qw`` separated by spaces; the heading is the yaw
  of the quaternion (the first angle of its intrinsic z-y'-x'' Euler decomposition, by
  ``scipy.spatial.transform.Rotation``; the quaternion need not be of unit length). ``z`` and
  the tilt are ignored.
* **CSV** ``t,x,y,theta`` (theta in radians), which is also what ``dashkb map`` writes as
  ``trajectory.csv``; the same four columns separated by spaces are accepted too.

Lines starting with ``#`` and blank lines are skipped; the first line holding data may be a
header (any line whose fields are not all numbers; for CSV, a header naming the columns
``t``/``time``/``timestamp``/``stamp``, ``x``, ``y``, ``theta``/``yaw`` in any order sets
their order). Units: t [s], x, y [m], theta [rad]. A malformed line (wrong number of fields,
a field that is not a finite number, a zero quaternion, a time not after the previous pose's)
is reported in ``problems`` with its 1-based line number and skipped (``strict=True``:
refused with :class:`~dashkb.errors.MalformedLineError`).

Interpolation (:meth:`PoseTrack.interpolate`): linear in x and y, along the shorter arc in
theta, between the two poses around the time; a time equal to a pose's time gets that pose
exactly. Times outside ``[times[0], times[-1]]`` have no pose: the mapper reports such scans
(``skipped``) and leaves them out.

Examples:
    >>> track = PoseTrack(np.array([0.0, 2.0]), np.array([[0.0, 0.0, 3.0], [2.0, 4.0, -3.0]]))
    >>> poses, ok = track.interpolate([1.0, 3.0])
    >>> poses[0].round(4).tolist(), ok.tolist()
    ([1.0, 2.0, 3.1416], [True, False])
"""

from __future__ import annotations

import gzip
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError, MalformedLineError
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream, feed_message, wrap_angle

__all__ = [
    "PoseTrack",
    "read_pose_file",
    "yaw_from_quaternions",
    "pose_summary",
    "KnownPoseMapper",
    "map_with_poses",
]

_TIME_NAMES = ("t", "time", "timestamp", "stamp", "sec", "secs")
_THETA_NAMES = ("theta", "yaw", "th", "heading")
_TUM_FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
_XYT_FIELDS = ("t", "x", "y", "theta")


@dataclass(frozen=True, eq=False)
class PoseTrack:
    """A robot trajectory in time.

    Attributes:
        times: (N,) [s], strictly increasing, N >= 1.
        poses: (N, 3) x [m], y [m], theta [rad] (wrapped into (-pi, pi]).
        source: where it came from (a path, ``bag:topic``).
        format: ``"tum"``, ``"csv"``, ``"xyt"`` (t x y theta with spaces), a bag message
            type, or ``""``.
        problems: lines (or messages) reported and skipped while reading:
            ``{"line": int, "message": str}``.
    """

    times: np.ndarray
    poses: np.ndarray
    source: str = ""
    format: str = ""
    problems: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        t = np.array(self.times, dtype=np.float64).reshape(-1)
        p = np.array(self.poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InvalidInputError(f"PoseTrack.poses must have shape (N, 3), got {p.shape}")
        if len(t) != len(p):
            raise InvalidInputError(f"PoseTrack has {len(t)} times but {len(p)} poses")
        if len(t) == 0:
            raise InvalidInputError("PoseTrack needs at least one pose")
        if not (np.isfinite(t).all() and np.isfinite(p).all()):
            raise InvalidInputError("PoseTrack times and poses must be finite")
        if len(t) > 1 and not (np.diff(t) > 0).all():
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InvalidInputError(f"PoseTrack times must increase strictly; times[{k + 1}] = {float(t[k + 1])!r} "
                                    f"follows times[{k}] = {float(t[k])!r}")
        p[:, 2] = wrap_angle(p[:, 2])
        t.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "poses", p)

    def __len__(self) -> int:
        return int(self.times.shape[0])

    @property
    def span(self) -> tuple[float, float]:
        """(first, last) time [s]."""
        return float(self.times[0]), float(self.times[-1])

    def interpolate(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Poses at the given times [s] (see the module docstring).

        Returns:
            ``(poses, inside)``: poses (M, 3) (NaN rows where ``inside`` is False) and the
            boolean mask (M,) of the times within the track's span.
        """
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        out = np.full((len(t), 3), np.nan)
        inside = np.isfinite(t) & (t >= self.times[0]) & (t <= self.times[-1])
        if not inside.any():
            return out, inside
        ti = t[inside]
        if len(self) == 1:
            out[inside] = self.poses[0]
            return out, inside
        k = np.clip(np.searchsorted(self.times, ti, side="right") - 1, 0, len(self) - 2)
        t0, t1 = self.times[k], self.times[k + 1]
        w = (ti - t0) / (t1 - t0)
        a, b = self.poses[k], self.poses[k + 1]
        xy = (1.0 - w)[:, None] * a[:, :2] + w[:, None] * b[:, :2]
        th = wrap_angle(a[:, 2] + w * wrap_angle(b[:, 2] - a[:, 2]))
        res = np.column_stack([xy, th])
        exact0, exact1 = ti == t0, ti == t1
        res[exact0] = a[exact0]
        res[exact1] = b[exact1]
        out[inside] = res
        return out, inside

    def pose_at(self, t: float) -> Pose2D | None:
        """The pose at time ``t`` [s], or None outside the span."""
        p, ok = self.interpolate([t])
        return Pose2D(*p[0]) if ok[0] else None


def yaw_from_quaternions(q) -> np.ndarray:
    """Yaw [rad] of quaternions (N, 4) given as ``(qx, qy, qz, qw)`` (scalar last, as in ROS
    and TUM files): the first angle of the intrinsic z-y'-x'' Euler angles. Quaternions need
    not be normalised; a zero one raises.

    Examples:
        >>> yaw_from_quaternions([[0.0, 0.0, math.sin(0.35), math.cos(0.35)]]).round(6).tolist()
        [0.7]
    """
    from scipy.spatial.transform import Rotation

    arr = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if len(arr) == 0:
        return np.zeros(0)
    norms = np.linalg.norm(arr, axis=1)
    if not (norms > 1e-12).all():
        raise InvalidInputError(f"quaternion {int(np.flatnonzero(norms <= 1e-12)[0])} has zero length")
    return Rotation.from_quat(arr).as_euler("ZYX")[:, 0]


# ---------------------------------------------------------------------------------------------
# pose files
# ---------------------------------------------------------------------------------------------

def _open_text(p: Path):
    with open(p, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(p, "rt", encoding="utf-8", errors="replace")
    return open(p, encoding="utf-8", errors="replace")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _csv_order(names: list[str]) -> list[int] | None:
    """Column indices of (t, x, y, theta) named by a CSV header, or None if it names them not."""
    low = [n.strip().lower() for n in names]
    want = [_TIME_NAMES, ("x",), ("y",), _THETA_NAMES]
    order = []
    for options in want:
        hits = [i for i, n in enumerate(low) if n in options]
        if len(hits) != 1:
            return None
        order.append(hits[0])
    return order if len(set(order)) == 4 else None


def read_pose_file(path: str | os.PathLike, *, strict: bool = False) -> PoseTrack:
    """Read a trajectory file: TUM ``t x y z qx qy qz qw`` or CSV ``t,x,y,theta`` (see the
    module docstring for the layouts, the header and what is reported).

    Args:
        path: the file (plain text, or gzip'd).
        strict: refuse the file at its first malformed line instead of reporting and
            skipping it.

    Returns:
        A :class:`PoseTrack` with ``format`` ``"tum"``, ``"csv"`` or ``"xyt"``, ``source`` the
        path and ``problems`` the lines skipped.

    Raises:
        FileFormatError: the file is missing, unreadable, or holds no valid pose.
        MalformedLineError: ``strict`` and a line is malformed.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InvalidInputError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    if not p.is_file():
        raise FileFormatError("no such file", path=str(p))
    problems: list[dict] = []
    times: list[float] = []
    rows: list[list[float]] = []
    lines: list[int] = []
    fmt: str | None = None
    order = [0, 1, 2, 3]
    seen_data = False

    def bad(lineno: int, message: str) -> None:
        if strict:
            raise MalformedLineError(message, path=str(p), line=lineno)
        problems.append({"line": lineno, "message": message})

    try:
        with _open_text(p) as f:
            for lineno, raw in enumerate(f, start=1):
                line = raw.strip()
                if not line or line.startswith("#"):
                    continue
                fields = [s.strip() for s in line.split(",")] if "," in line else line.split()
                if fmt is None:
                    if "," in line:
                        fmt = "csv"
                    elif len(fields) == 8:
                        fmt = "tum"
                    elif len(fields) == 4:
                        fmt = "xyt"
                    else:
                        raise FileFormatError(
                            f"the first line holding data has {len(fields)} fields separated by spaces; a pose "
                            "file is TUM (8 fields: t x y z qx qy qz qw) or CSV (4 fields: t,x,y,theta)",
                            path=str(p), line=lineno)
                names = _TUM_FIELDS if fmt == "tum" else _XYT_FIELDS
                if not seen_data:
                    seen_data = True
                    if not all(_is_number(s) for s in fields):  # a header line
                        if fmt == "csv" and len(fields) == 4:
                            named = _csv_order(fields)
                            if named is not None:
                                order = named
                        continue
                if ("," in line) != (fmt == "csv"):
                    bad(lineno, f"{'comma' if ',' in line else 'space'}-separated line in a "
                                f"{'CSV' if fmt == 'csv' else 'space-separated'} pose file; skipped")
                    continue
                if len(fields) != len(names):
                    bad(lineno, f"expected {len(names)} fields ({' '.join(names)}), got {len(fields)}; skipped")
                    continue
                values = []
                for k, name in enumerate(names):
                    text = fields[order[k]] if fmt != "tum" else fields[k]
                    try:
                        v = float(text)
                    except ValueError:
                        v = None
                    if v is None or not math.isfinite(v):
                        values = None
                        bad(lineno, f"field {name}: {text!r} is not a finite number; skipped")
                        break
                    values.append(v)
                if values is None:
                    continue
                if fmt == "tum" and math.fsum(v * v for v in values[4:8]) <= 1e-24:
                    bad(lineno, "zero orientation quaternion (qx qy qz qw all 0); skipped")
                    continue
                if times and values[0] <= times[-1]:
                    bad(lineno, f"time {values[0]!r} s is not after the previous pose's {times[-1]!r} s "
                                f"(line {lines[-1]}); skipped")
                    continue
                times.append(values[0])
                rows.append(values)
                lines.append(lineno)
    except UnicodeDecodeError as err:  # pragma: no cover - errors="replace" prevents it
        raise FileFormatError(f"not a text file: {err}", path=str(p)) from err
    except (OSError, EOFError) as err:
        raise FileFormatError(f"cannot read: {err}", path=str(p)) from err
    if not rows:
        what = f"; {len(problems)} lines reported, the first: line {problems[0]['line']}: {problems[0]['message']}" \
            if problems else ""
        raise FileFormatError(f"no valid pose in the file{what}", path=str(p))
    arr = np.array(rows, dtype=np.float64)
    if fmt == "tum":
        poses = np.column_stack([arr[:, 1], arr[:, 2], yaw_from_quaternions(arr[:, 4:8])])
    else:
        poses = arr[:, 1:4]
    return PoseTrack(arr[:, 0], poses, source=str(p), format=str(fmt), problems=problems)


def pose_summary(track: PoseTrack, skipped: list[dict]) -> dict:
    """What ``dashkb build`` and ``dashkb map`` report (key ``poses``) about external poses:
    ``source``, ``format``, ``poses`` (count), ``time_span_s`` ([first, last]), ``problems``
    (lines of the file or messages of the topic skipped), ``skipped_scans`` (how many scans
    lay outside the span) and ``skipped`` (those scans: ``{"scan", "time", "message"}``)."""
    return {"source": track.source, "format": track.format, "poses": len(track),
            "time_span_s": list(track.span), "problems": list(track.problems),
            "skipped_scans": len(skipped), "skipped": list(skipped)}


# ---------------------------------------------------------------------------------------------
# mapping with known poses
# ---------------------------------------------------------------------------------------------

class KnownPoseMapper:
    """Occupancy mapping at known poses, fed one message at a time like the SLAM filters (a
    map source :func:`~dashkb.perception.slam.run_slam` runs as it runs a SLAM).

    Every scan within the track's time span is integrated into one occupancy grid at the pose
    interpolated to its time (the inverse sensor model, resolution and tiles of ``config``);
    a scan outside the span is recorded in :attr:`skipped` and left out. Odometry is ignored.
    A scan is *processed* (reported by :meth:`add`, recorded in the trajectory) when the poses
    have travelled ``config.linear_update`` [m] or turned ``config.angular_update`` [rad] since
    the last processed scan (the first integrated scan always), as the filters decide it from
    the odometry.

    It offers the filters' estimate interface: :meth:`best_pose`, :meth:`best_grid`,
    :meth:`best_crop`, :meth:`best_trajectory`, and the counters ``scans``, ``processed``,
    ``slam_s`` (CPU time [s] of the integration), ``maps`` (the grid's tiles, one particle).

    Args:
        track: the poses.
        config: a :class:`~dashkb.perception.occupancy.GridMapConfig` (a
            :class:`~dashkb.perception.slam.SlamConfig` or a
            :class:`~dashkb.perception.pose_graph.GraphSlamConfig`: only ``resolution``, the
            sensor model, the update thresholds and a SlamConfig's ``tile`` are read; default
            ``SlamConfig()``).
    """

    method = "poses"

    def __init__(self, track: PoseTrack, config=None) -> None:
        from dashkb.perception.occupancy import GridMapConfig
        from dashkb.perception.particle_maps import ParticleMaps
        from dashkb.perception.slam import SlamConfig

        if not isinstance(track, PoseTrack):
            raise InvalidInputError(f"track must be a PoseTrack, got {type(track).__name__}")
        if config is not None and not isinstance(config, GridMapConfig):
            raise InvalidInputError(f"config must be a SlamConfig or a GraphSlamConfig, got {type(config).__name__}")
        self.track = track
        self.config = config if config is not None else SlamConfig()
        c = self.config
        self.model = c.sensor_model()
        self.maps = ParticleMaps(1, c.resolution, tile=c.tile if isinstance(c, SlamConfig) else 16, model=self.model)
        self.scans = 0
        self.processed = 0
        self.integrated = 0
        self.slam_s = 0.0
        self.skipped: list[dict] = []
        self.neff = 1.0          # one trajectory, as a filter of one particle
        self.resamples = 0
        self.warnings: list[dict] = []
        self.timestamps: list[float] = []
        self.scan_indices: list[int] = []
        self._trajectory: list[np.ndarray] = []
        self._pose: Pose2D | None = None
        self._prev: Pose2D | None = None
        self._travel = 0.0
        self._turn = 0.0

    def add(self, msg) -> bool:
        """Feed one message; True when it was a scan that was processed."""
        return feed_message(self, msg)

    def add_odometry(self, odom: Odometry) -> None:
        """Odometry is not used: the poses are known."""

    def add_scan(self, scan: LaserScan) -> bool:
        """Integrate one scan at its interpolated pose; returns whether it was processed."""
        t0 = time.process_time()
        index = self.scans
        self.scans += 1
        pose = self.track.pose_at(scan.timestamp)
        if pose is None:
            a, b = self.track.span
            self.skipped.append({"scan": index, "time": float(scan.timestamp),
                                 "message": f"scan {index} at t={scan.timestamp:.6f} s is outside the poses' "
                                            f"time span [{a:.6f}, {b:.6f}] s; skipped"})
            self.slam_s += time.process_time() - t0
            return False
        self.maps.integrate_all(pose, scan)
        self.integrated += 1
        if self._prev is not None:
            self._travel += math.hypot(pose.x - self._prev.x, pose.y - self._prev.y)
            self._turn += abs(float(wrap_angle(pose.theta - self._prev.theta)))
        self._prev = pose
        self._pose = pose
        c = self.config
        first = self.processed == 0
        if not first and self._travel < c.linear_update and self._turn < c.angular_update:
            self.slam_s += time.process_time() - t0
            return False
        self._travel = self._turn = 0.0
        self.processed += 1
        self.timestamps.append(float(scan.timestamp))
        self.scan_indices.append(index)
        self._trajectory.append(pose.as_array())
        self.slam_s += time.process_time() - t0
        return True

    def best_pose(self) -> Pose2D:
        """The pose of the last integrated scan."""
        if self._pose is None:
            raise InvalidInputError("no scan integrated yet")
        return self._pose

    def best_grid(self):
        """The whole map (a :class:`~dashkb.perception.occupancy.LogOddsGrid`)."""
        return self.maps.grid(0)

    def best_crop(self, x_min: float, y_min: float, x_max: float, y_max: float):
        """The map inside a world rectangle [m] (cell-aligned)."""
        return self.maps.crop(0, x_min, y_min, x_max, y_max)

    def best_trajectory(self) -> np.ndarray:
        """(K, 3) the poses of the processed scans."""
        return np.array(self._trajectory, dtype=np.float64).reshape(-1, 3)

    def stats(self) -> dict:
        """Counts of the run: scans integrated, scans skipped, tiles of the grid."""
        return {"integrated": self.integrated, "skipped": len(self.skipped), "tiles_in_use": self.maps.tiles_in_use()}

    def nothing_mapped(self, stream) -> InvalidInputError:
        """The error of a run in which no scan was processed (all outside the poses' span)."""
        a, b = self.track.span
        return InvalidInputError(f"{getattr(stream, 'source', None) or 'the stream'}: none of its {self.scans} scans "
                                 f"lies within the poses' time span [{a:.6f}, {b:.6f}] s ({self.track.source}); "
                                 "nothing to map")


def map_with_poses(stream: SensorStream, track: PoseTrack, config=None, *, progress: bool = True,
                   max_scans: int | None = None):
    """Map a whole stream at known poses (``dashkb map --poses`` / ``--pose-topic``).

    Args:
        stream: the scans (odometry and reference poses are recorded for evaluation only).
        track: the poses.
        config: a :class:`~dashkb.perception.slam.SlamConfig` for the grid (default: every scan
            processed, i.e. ``linear_update = angular_update = 0``).
        progress: a tqdm bar on stderr when it is a terminal.
        max_scans: stop after this many scans.

    Returns:
        ``(result, skipped)``: a :class:`~dashkb.perception.slam.SlamResult` whose ``poses``
        are the track's at the processed scans (``particles`` 1, no resampling), and the list
        of skipped scans ``{"scan", "time", "message"}``.
    """
    from dashkb.perception.slam import SlamConfig, run_slam

    if config is None:
        config = SlamConfig(particles=1, linear_update=0.0, angular_update=0.0)
    mapper = KnownPoseMapper(track, config)
    result = run_slam(stream, mapper, progress=progress, max_scans=max_scans)
    return result, mapper.skipped
