"""The simulated robot: a laser and wheel odometry driving through a world's true map.

:class:`SimulatedRobot` is one implementation of the robot the plan-and-explore loop drives
(:class:`dashkb.planning.protocols.Robot`). It fits that protocol structurally and imports
nothing of planning:

* :meth:`SimulatedRobot.observe` returns the scans and odometry since the last call
  (:class:`~dashkb.perception.sensors.LaserScan`, :class:`~dashkb.perception.sensors.Odometry`,
  each with the true pose as ``reference_pose``);
* :meth:`SimulatedRobot.follow_path`, :meth:`SimulatedRobot.turn` and :meth:`SimulatedRobot.stop`
  carry out a command and return its outcome ``(status, reason)``, status ``"reached"``,
  ``"blocked"`` or ``"failed"``.

A path is given in the robot's body frame at the time of the command (x ahead, y to the left):
the robot drives it from where it truly is, in the true map, and stops ``stop_margin_m``
before the first point the true map blocks (:func:`free_prefix`). Each drive is one
:func:`~dashkb.perception.simulator.simulate_drive` call; the odometry is chained from drive to
drive (its frame is the world's at the start and drifts by the odometry noise, never jumping),
and every drive starts with the robot's current heading (a stub segment of 0.1 mm), so that a
filter sees one continuous motion.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap
    >>> cells = np.ones((40, 60), np.uint8); cells[1:-1, 1:-1] = 0     # a 5.8 m x 3.8 m room
    >>> robot = SimulatedRobot(OccupancyMap(cells, 0.1), (1.0, 1.0, 0.0), rng=0)
    >>> robot.follow_path(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    ('reached', '')
    >>> msgs = robot.observe()
    >>> round(robot.pose.x, 2), len(msgs) > 0, robot.observe()
    (3.0, True, [])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OccupancyMap
from dashkb.perception.raycast import distance_field_from_map
from dashkb.perception.sensors import Message, Odometry, Pose2D
from dashkb.perception.simulator import LaserConfig, OdometryNoise, simulate_drive

__all__ = ["SimulatorConfig", "SimulatedRobot", "free_prefix"]

_EPS = 1e-4  # [m] the length of the stub segments that set the robot's heading in the simulator


@dataclass(frozen=True)
class SimulatorConfig:
    """The simulated robot's sensors and motion.

    Attributes:
        laser: the laser.
        odometry_noise: the odometry error.
        speed: [m/s] driving speed.
        turn_rate: [rad/s] turning speed in place.
        scan_rate: [Hz] scans per second.
        odom_rate: [Hz] odometry readings per second.
        stop_margin_m: [m] the robot stops this far before the first blocked point of a path
            (its bumper).
    """

    laser: LaserConfig = field(default_factory=LaserConfig)
    odometry_noise: OdometryNoise = field(default_factory=OdometryNoise)
    speed: float = 0.5
    turn_rate: float = 1.0
    scan_rate: float = 10.0
    odom_rate: float = 20.0
    stop_margin_m: float = 0.2

    def __post_init__(self) -> None:
        if not isinstance(self.laser, LaserConfig):
            raise InvalidInputError(f"SimulatorConfig.laser must be a LaserConfig, got {type(self.laser).__name__}")
        if not isinstance(self.odometry_noise, OdometryNoise):
            raise InvalidInputError(f"SimulatorConfig.odometry_noise must be an OdometryNoise, got "
                                    f"{type(self.odometry_noise).__name__}")
        for name in ("speed", "turn_rate", "scan_rate", "odom_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInputError(f"SimulatorConfig.{name} must be a finite number > 0, got {v!r}")
        v = self.stop_margin_m
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise InvalidInputError(f"SimulatorConfig.stop_margin_m must be finite and >= 0 [m], got {v!r}")


def free_prefix(path_xy: np.ndarray, true_map: OccupancyMap, *, margin_m: float = 0.2) -> tuple[np.ndarray, bool]:
    """The part of a path (K, 2) [m] a robot can drive in the true map.

    The path is sampled every half cell; at the first sample whose cell is not FREE, the
    robot stops ``margin_m`` before it (its bumper). Returns ``(prefix, blocked)``: the prefix
    (at least the start point) and whether the path was cut.

    Examples:
        >>> cells = np.zeros((10, 40), np.uint8); cells[:, 30:] = 1     # a wall at x = 3 m
        >>> pre, blocked = free_prefix(np.array([[0.5, 0.5], [3.5, 0.5]]), OccupancyMap(cells, 0.1))
        >>> blocked, pre[-1].round(2).tolist()
        (True, [2.8, 0.5])
    """
    pts = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return pts, False
    step = 0.5 * true_map.resolution
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(cum[-1])
    if total <= 0:
        return pts[:1], False
    s = np.arange(0.0, total + step, step)
    s[-1] = min(s[-1], total)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = np.where(lengths[i] > 0, (s - cum[i]) / np.maximum(lengths[i], 1e-12), 0.0)
    samples = pts[i] + f[:, None] * seg[i]
    bad = np.flatnonzero(true_map.state_at(samples) != FREE)
    if bad.size == 0:
        return pts, False
    stop = max(0.0, float(s[bad[0]]) - margin_m)
    keep = cum < stop
    j = int(np.clip(np.searchsorted(cum, stop, side="right") - 1, 0, len(seg) - 1))
    end = pts[j] + (stop - cum[j]) / max(lengths[j], 1e-12) * seg[j] if lengths[j] > 0 else pts[j]
    prefix = np.vstack([pts[keep], end[None]])
    return prefix, True


class SimulatedRobot:
    """A simulated robot in a true map (see the module docstring).

    Args:
        true_map: the world's map (:class:`~dashkb.perception.maps.OccupancyMap`).
        start: the start pose (Pose2D or (x, y, theta)).
        config: the sensors and the motion.
        rng: randomness of the sensors.

    Attributes:
        pose: the true pose (Pose2D).
        distance_m: [m] the distance travelled (true poses).
        positions: the true positions [m], one per message that moved the robot.
    """

    def __init__(self, true_map: OccupancyMap, start, config: SimulatorConfig = SimulatorConfig(),
                 rng: np.random.Generator | int | None = None):
        if not isinstance(config, SimulatorConfig):
            raise InvalidInputError(f"config must be a SimulatorConfig, got {type(config).__name__}")
        self.config = config
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.pose = start if isinstance(start, Pose2D) else Pose2D(*[float(v) for v in start])
        self.odom = self.pose
        self.time = 0.0
        self.distance_m = 0.0
        self.positions: list[tuple[float, float]] = [(self.pose.x, self.pose.y)]
        self._pending: list[Message] = []
        self.set_map(true_map)

    def set_map(self, true_map: OccupancyMap) -> None:
        """Change the true world (a door closes): later drives and scans use this map."""
        self.map = true_map
        self.field = distance_field_from_map(true_map, "obstacle")
        if true_map.state_at(np.array([[self.pose.x, self.pose.y]]))[0] != FREE:
            raise InvalidInputError(f"the robot's position ({self.pose.x:.2f}, {self.pose.y:.2f}) m is not in free "
                                    f"space of the map {true_map.name or ''}".rstrip())

    # -- the robot protocol ------------------------------------------------------------------
    def observe(self) -> list[Message]:
        """The scans and odometry since the last call, in time order."""
        out, self._pending = self._pending, []
        return out

    def follow_path(self, poses: np.ndarray) -> tuple[str, str]:
        """Drive a path of poses (K, 3) [m, m, rad] (or points (K, 2)) given in the robot's body
        frame now, cut where the true map blocks it (:func:`free_prefix`). Returns
        ``("reached", "")`` or ``("blocked", reason)``."""
        rel = np.asarray(poses, dtype=float)
        if rel.ndim != 2 or rel.shape[1] not in (2, 3) or not np.isfinite(rel).all():
            raise InvalidInputError(f"follow_path: poses must be finite with shape (K, 3) or (K, 2), got {rel.shape}")
        path = self.pose.transform_points(rel[:, :2])
        prefix, blocked = free_prefix(path, self.map, margin_m=self.config.stop_margin_m)
        self._drive(prefix[1:] if len(prefix) > 1 else prefix)
        if blocked:
            return "blocked", (f"the true map blocks the path {self.config.stop_margin_m:g} m beyond "
                               f"({self.pose.x:.2f}, {self.pose.y:.2f}) m")
        return "reached", ""

    def turn(self, angle: float) -> tuple[str, str]:
        """Turn in place by ``angle`` [rad] (counter-clockwise), in quarter turns at most."""
        n = max(1, int(math.ceil(abs(angle) / (math.pi / 2) - 1e-9)))
        step = angle / n
        p = np.array([self.pose.x, self.pose.y])
        pts = []
        h = self.pose.theta
        for k in range(1, n + 1):
            a = h + k * step
            p = p + _EPS * np.array([math.cos(a), math.sin(a)])
            pts.append(p)
        self._drive(np.array(pts))
        return "reached", ""

    def stop(self) -> tuple[str, str]:
        """Stop (the simulated robot is at rest between commands)."""
        return "reached", ""

    # -- driving -----------------------------------------------------------------------------
    def _drive(self, waypoints: np.ndarray) -> None:
        c = self.config
        h = self.pose.theta
        d = np.array([math.cos(h), math.sin(h)])
        p0 = np.array([self.pose.x, self.pose.y])
        wps = [p0 - _EPS * d, p0]
        for p in np.asarray(waypoints, dtype=float).reshape(-1, 2):
            if np.hypot(*(p - wps[-1])) > 1e-9:
                wps.append(p)
        wps = np.array(wps)
        leg_start = Pose2D(float(wps[0, 0]), float(wps[0, 1]), h)
        to_odom = self.odom.compose(leg_start.inverse())
        stream = simulate_drive(self.map, wps, laser=c.laser, odometry_noise=c.odometry_noise, speed=c.speed,
                                scan_rate=c.scan_rate, odom_rate=c.odom_rate, turn_rate=c.turn_rate,
                                rng=self.rng, field=self.field, start_time=self.time + 1.0 / c.odom_rate)
        for msg in stream:
            if isinstance(msg, Odometry):
                msg = Odometry(msg.timestamp, to_odom.compose(msg.pose), reference_pose=msg.reference_pose)
                self.odom = msg.pose
            ref = msg.reference_pose
            if ref is not None:
                step = math.hypot(ref.x - self.pose.x, ref.y - self.pose.y)
                if step > 0:
                    self.distance_m += step
                    self.positions.append((ref.x, ref.y))
                self.pose = ref
            self.time = msg.timestamp
            self._pending.append(msg)
