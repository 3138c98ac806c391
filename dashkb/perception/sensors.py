"""Sensor data types: 2-D poses, laser scans, odometry, and the one stream type every source yields.

Every source of sensor data in dashkb (CARMEN logs, ROS bags, the laser simulator on a map)
yields a :class:`SensorStream`: an iterator of :class:`LaserScan` and :class:`Odometry`
messages in time order (file order for logs). A scan may carry a ``reference_pose``: the
SLAM-corrected pose of a CARMEN "corrected" log, or the true pose in the simulator. It is kept
apart from the odometry so that evaluations can compare against it; a mapper must not use it.

Frames and units: poses are (x [m], y [m], theta [rad]) in a world frame, theta in (-pi, pi],
counter-clockwise from the x axis. Beam angles are [rad] relative to the sensor heading,
counter-clockwise. Timestamps are [s].

Examples:
    >>> import numpy as np
    >>> p = Pose2D(1.0, 0.0, np.pi / 2)
    >>> q = p.compose(Pose2D(1.0, 0.0, 0.0))
    >>> round(q.x, 6), round(q.y, 6)
    (1.0, 1.0)
    >>> p.inverse().compose(q).as_tuple() == Pose2D(1.0, 0.0, 0.0).as_tuple()
    True
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = [
    "feed_message",
    "Pose2D",
    "wrap_angle",
    "LaserScan",
    "Odometry",
    "Message",
    "SensorStream",
    "beam_angles_carmen",
    "readonly_array",
    "ROBOT_RADIUS_M",
]

#: The robot's radius [m]: the one clearance every layer plans, places and simulates with
#: (the COLD robots and the simulator's are about 0.2 m in radius).
ROBOT_RADIUS_M: float = 0.2


def readonly_array(a, *, copy: bool = False) -> np.ndarray:
    """``a`` as a C-contiguous array with its write flag cleared.

    Without ``copy`` an array that is already C-contiguous is not copied (and becomes
    read-only itself); with ``copy`` the result is always a new array.

    Examples:
        >>> readonly_array([1, 2]).flags.writeable
        False
    """
    out = np.array(a, copy=True, order="C") if copy else np.ascontiguousarray(a)
    out.setflags(write=False)
    return out


def wrap_angle(theta: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle [rad] (or an array of them) into (-pi, pi].

    Examples:
        >>> round(wrap_angle(3 * math.pi / 2), 6) == round(-math.pi / 2, 6)
        True
    """
    wrapped = np.mod(np.asarray(theta, dtype=float) + np.pi, 2 * np.pi) - np.pi
    wrapped = np.where(wrapped == -np.pi, np.pi, wrapped)
    if np.ndim(wrapped) == 0:
        return float(wrapped)
    return wrapped


@dataclass(frozen=True)
class Pose2D:
    """A pose in the plane: x [m], y [m], theta [rad] (wrapped into (-pi, pi]).

    ``a.compose(b)`` is ``a (+) b``: the pose ``b``, given in the frame of ``a``, expressed in
    the frame ``a`` is given in. ``a.inverse().compose(b)`` is ``b`` relative to ``a``.
    """

    x: float
    y: float
    theta: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "theta"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise InvalidInputError(f"Pose2D.{name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "theta", float(wrap_angle(self.theta)))

    def compose(self, other: Pose2D) -> Pose2D:
        """Return ``self (+) other``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.theta + other.theta,
        )

    def inverse(self) -> Pose2D:
        """Return the pose ``q`` with ``self.compose(q)`` the identity."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.theta)

    def relative_to(self, base: Pose2D) -> Pose2D:
        """Return this pose expressed in the frame of ``base`` (``base^-1 (+) self``)."""
        return base.inverse().compose(self)

    def transform_points(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 2) [m] from this pose's frame into the frame the pose is given in."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise InvalidInputError(f"points must have shape (N, 2), got {pts.shape}")
        c, s = math.cos(self.theta), math.sin(self.theta)
        rot = np.array([[c, -s], [s, c]])
        return pts @ rot.T + np.array([self.x, self.y])

    def as_tuple(self) -> tuple[float, float, float]:
        """Return ``(x, y, theta)`` rounded to 1e-9 (handy for comparisons)."""
        return (round(self.x, 9), round(self.y, 9), round(self.theta, 9))

    def as_array(self) -> np.ndarray:
        """Return ``[x, y, theta]`` as a float array."""
        return np.array([self.x, self.y, self.theta])


def _frozen_array(values, dtype, name: str) -> np.ndarray:
    arr = np.array(values, dtype=dtype, copy=True)
    if arr.ndim != 1:
        raise InvalidInputError(f"{name} must be one-dimensional, got shape {arr.shape}")
    return readonly_array(arr)


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One planar laser scan.

    Attributes:
        timestamp: time of the scan [s].
        ranges: measured range per beam [m], shape (n,). A beam with no return (nothing within
            ``range_max``, a max-range reading, a dropout) is ``np.inf``: never a magic number.
        angles: beam angle per beam [rad], relative to the sensor heading, counter-clockwise,
            shape (n,), increasing.
        range_min: smallest valid range [m].
        range_max: largest valid range [m]; returns at or beyond it are "no return".
        reference_pose: the reference (ground-truth or SLAM-corrected) pose of the sensor at
            the scan, if the source has one. Evaluation only: mappers must not read it.
        sensor_offset: pose of the sensor in the robot frame (identity for the front laser of
            every source so far).
    """

    timestamp: float
    ranges: np.ndarray
    angles: np.ndarray
    range_min: float
    range_max: float
    reference_pose: Pose2D | None = None
    sensor_offset: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        ranges = _frozen_array(self.ranges, np.float64, "LaserScan.ranges")
        angles = _frozen_array(self.angles, np.float64, "LaserScan.angles")
        if ranges.shape != angles.shape:
            raise InvalidInputError(
                f"LaserScan.ranges has shape {ranges.shape} but angles has {angles.shape}"
            )
        if np.isnan(ranges).any():
            raise InvalidInputError("LaserScan.ranges must not contain NaN (use inf for no return)")
        if (ranges < 0).any():
            raise InvalidInputError("LaserScan.ranges must be >= 0")
        if not (0 <= self.range_min < self.range_max):
            raise InvalidInputError(
                f"LaserScan needs 0 <= range_min < range_max, got {self.range_min}, {self.range_max}"
            )
        if not math.isfinite(self.timestamp):
            raise InvalidInputError(f"LaserScan.timestamp must be finite, got {self.timestamp!r}")
        object.__setattr__(self, "ranges", ranges)
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "timestamp", float(self.timestamp))
        object.__setattr__(self, "range_min", float(self.range_min))
        object.__setattr__(self, "range_max", float(self.range_max))

    @property
    def n_beams(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    @property
    def hit_mask(self) -> np.ndarray:
        """Boolean mask (n,): True where the beam returned (a finite range in [range_min, range_max))."""
        return np.isfinite(self.ranges) & (self.ranges >= self.range_min) & (self.ranges < self.range_max)

    def end_points(self, pose: Pose2D | None = None) -> np.ndarray:
        """End points (k, 2) [m] of the beams that returned, in the frame of ``pose``.

        Without ``pose`` the points are in the sensor frame.
        """
        m = self.hit_mask
        r, a = self.ranges[m], self.angles[m]
        pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        if pose is None:
            return pts
        return pose.compose(self.sensor_offset).transform_points(pts)

    @classmethod
    def from_readings(
        cls,
        timestamp: float,
        readings: np.ndarray,
        angles: np.ndarray,
        range_min: float,
        range_max: float,
        *,
        max_range_tolerance: float = 0.01,
        reference_pose: Pose2D | None = None,
    ) -> LaserScan:
        """Build a scan from raw readings, turning max-range (and out-of-range) readings into inf.

        Readings at or above ``range_max - max_range_tolerance``, below ``range_min``, or not
        finite become "no return".
        """
        r = np.array(readings, dtype=np.float64)
        bad = ~np.isfinite(r) | (r >= range_max - max_range_tolerance) | (r < range_min)
        r[bad] = np.inf
        return cls(timestamp, r, angles, range_min, range_max, reference_pose=reference_pose)


@dataclass(frozen=True)
class Odometry:
    """One odometry reading: the robot pose in the odometry frame at a time.

    Attributes:
        timestamp: time of the reading [s].
        pose: x [m], y [m], theta [rad] in the odometry frame (continuous: it drifts, but never
            jumps).
        reference_pose: the reference pose at that time, if the source has one (evaluation
            only).
    """

    timestamp: float
    pose: Pose2D
    reference_pose: Pose2D | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.timestamp):
            raise InvalidInputError(f"Odometry.timestamp must be finite, got {self.timestamp!r}")
        object.__setattr__(self, "timestamp", float(self.timestamp))


Message = Union[LaserScan, Odometry]


def beam_angles_carmen(n: int, fov: float = math.pi) -> np.ndarray:
    """Beam angles [rad] of a CARMEN front laser with ``n`` beams over ``fov`` (default 180 deg).

    Beam 0 points to the robot's right (-fov/2). With an even count (180, 360) the beams are
    ``-fov/2 + i * fov / n``; with an odd count (181, 361) the field is covered inclusively,
    ``-fov/2 + i * fov / (n - 1)``.

    Examples:
        >>> a = beam_angles_carmen(181)
        >>> round(float(np.degrees(a[0])), 6), round(float(np.degrees(a[-1])), 6)
        (-90.0, 90.0)
        >>> round(float(np.degrees(beam_angles_carmen(180)[-1])), 6)
        89.0
    """
    if n < 2:
        raise InvalidInputError(f"a laser needs at least 2 beams, got {n}")
    step = fov / (n - 1) if n % 2 == 1 else fov / n
    return -fov / 2 + step * np.arange(n)


def feed_message(sink, msg) -> bool:
    """Feed one message to a map source (a SLAM, a known-pose mapper): an :class:`Odometry` to
    ``sink.add_odometry`` (returns False), a :class:`LaserScan` to ``sink.add_scan`` (returns
    its answer: whether the scan was processed).

    Raises:
        InvalidInputError: any other message.
    """
    if isinstance(msg, Odometry):
        sink.add_odometry(msg)
        return False
    if isinstance(msg, LaserScan):
        return bool(sink.add_scan(msg))
    raise InvalidInputError(f"a message must be a LaserScan or an Odometry, got {type(msg).__name__}")


class SensorStream(Iterator[Message]):
    """The one iterator type every source of sensor data yields.

    It wraps an iterable of :class:`LaserScan` and :class:`Odometry` messages, in time order
    (for logs: file order, which is what their recorders guarantee), and carries what the
    source learned while reading: ``problems`` (a list of ``{"line": int, "message": str}``
    for lines reported and skipped), ``source`` (a path or a description) and ``meta``
    (a dict of facts such as the beam layout).

    Iterating consumes it, like any iterator. ``scans()`` and ``odometry()`` filter it.

    Examples:
        >>> s = SensorStream([Odometry(0.0, Pose2D(0, 0, 0))], source="example")
        >>> [type(m).__name__ for m in s]
        ['Odometry']
    """

    def __init__(
        self,
        messages: Iterable[Message],
        *,
        source: str = "",
        meta: dict | None = None,
        problems: list[dict] | None = None,
    ) -> None:
        self._it = iter(messages)
        self.source = source
        self.meta: dict = dict(meta or {})
        self.problems: list[dict] = problems if problems is not None else []

    def __iter__(self) -> SensorStream:
        return self

    def __next__(self) -> Message:
        return next(self._it)

    def scans(self) -> Iterator[LaserScan]:
        """Iterate over the remaining laser scans only."""
        return (m for m in self if isinstance(m, LaserScan))

    def odometry(self) -> Iterator[Odometry]:
        """Iterate over the remaining odometry readings only."""
        return (m for m in self if isinstance(m, Odometry))
