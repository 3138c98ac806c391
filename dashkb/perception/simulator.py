"""The simulator: a robot with a 2-D laser and wheel odometry driving through a map.

Pieces, each usable alone:

* :class:`LaserConfig` — the laser (field of view, beams, range limits, Gaussian range noise,
  dropouts); ranges come from :mod:`dashkb.perception.raycast`.
* :class:`OdometryNoise` — the odometry motion model (Thrun, Burgard & Fox, *Probabilistic
  Robotics*, sec. 5.4: each motion between two odometry readings is a rotation ``rot1``, a
  translation ``trans`` and a rotation ``rot2``, each perturbed by zero-mean Gaussian noise)
  plus optional systematic drift.
* :func:`path_grid_from_map`, :func:`grid_path`, :func:`route_through_rooms`,
  :func:`route_through_points` — collision-free paths and routes for a disc-shaped robot, from
  :mod:`dashkb.perception.paths` (re-exported here).
* :func:`simulate_drive` — drive a route at constant speed and yield the sensor stream.

The stream is the same :class:`~dashkb.perception.sensors.SensorStream` the log and bag
readers yield: :class:`~dashkb.perception.sensors.Odometry` and
:class:`~dashkb.perception.sensors.LaserScan` messages in time order, each with the true pose
as ``reference_pose``.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap
    >>> cells = np.ones((40, 60), np.uint8); cells[1:-1, 1:-1] = 0     # a 5.8 m x 3.8 m room
    >>> room = OccupancyMap(cells, 0.1)
    >>> path = grid_path(room, (1.0, 1.0), (5.0, 3.0))
    >>> path[0].tolist(), path[-1].tolist()
    ([1.0, 1.0], [5.0, 3.0])
    >>> stream = simulate_drive(room, path, odometry_noise=OdometryNoise.zero(), rng=0)
    >>> msgs = list(stream)
    >>> sorted({type(m).__name__ for m in msgs})
    ['LaserScan', 'Odometry']
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OccupancyMap
from dashkb.perception.paths import (
    PathGrid, grid_path, path_grid_from_map, positive_number, route_through_points, route_through_rooms,
)
from dashkb.perception.raycast import (
    UNKNOWN_MODES,
    DistanceField,
    cast_rays_batch,
    distance_field_from_map,
)
from dashkb.perception.sensors import (
    LaserScan, Message, Odometry, Pose2D, SensorStream, beam_angles_carmen,
)

__all__ = [
    "LaserConfig",
    "OdometryNoise",
    "PathGrid",
    "path_grid_from_map",
    "grid_path",
    "route_through_points",
    "route_through_rooms",
    "simulate_drive",
]


# -- the laser ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class LaserConfig:
    """A simulated planar laser.

    The defaults are a SICK LMS-class front laser: 361 beams over 180 deg (0.5 deg apart),
    30 m range, 1 cm range noise, 1 % dropouts. Beam angles follow the CARMEN layout
    (:func:`~dashkb.perception.sensors.beam_angles_carmen`): beam 0 at ``-fov/2`` (the right);
    an odd count covers the field inclusively, an even count leaves out ``+fov/2`` (so 360 beams
    over 360 deg, ``LaserConfig(fov=2*math.pi, n_beams=360)``, has no duplicate beam).

    Attributes:
        fov: field of view [rad], in (0, 2*pi].
        n_beams: number of beams (>= 2).
        max_range: largest range [m]; a beam that travels this far without a hit has no return.
        range_min: smallest valid range [m]; nearer returns are reported as no return.
        range_sigma: standard deviation [m] of the zero-mean Gaussian noise added to each return.
        dropout: probability in [0, 1) that a beam gives no return (``inf``) whatever it hit.

    Examples:
        >>> cfg = LaserConfig()
        >>> cfg.angles.shape, round(float(np.degrees(cfg.angles[1] - cfg.angles[0])), 6)
        ((361,), 0.5)
    """

    fov: float = math.pi
    n_beams: int = 361
    max_range: float = 30.0
    range_min: float = 0.05
    range_sigma: float = 0.01
    dropout: float = 0.01

    def __post_init__(self) -> None:
        fov = positive_number("LaserConfig.fov", self.fov)
        if fov > 2 * math.pi + 1e-12:
            raise InvalidInputError(f"LaserConfig.fov must be <= 2*pi [rad], got {self.fov!r}")
        if isinstance(self.n_beams, bool) or int(self.n_beams) != self.n_beams or self.n_beams < 2:
            raise InvalidInputError(f"LaserConfig.n_beams must be an integer >= 2, got {self.n_beams!r}")
        mr = positive_number("LaserConfig.max_range", self.max_range)
        rmin = positive_number("LaserConfig.range_min", self.range_min, allow_zero=True)
        if rmin >= mr:
            raise InvalidInputError(
                f"LaserConfig needs range_min < max_range, got {self.range_min!r} >= {self.max_range!r}"
            )
        sigma = positive_number("LaserConfig.range_sigma", self.range_sigma, allow_zero=True)
        p = float(self.dropout)
        if not (0.0 <= p < 1.0):
            raise InvalidInputError(f"LaserConfig.dropout must be in [0, 1), got {self.dropout!r}")
        for name, v in (("fov", fov), ("max_range", mr), ("range_min", rmin), ("range_sigma", sigma),
                        ("dropout", p)):
            object.__setattr__(self, name, v)
        object.__setattr__(self, "n_beams", int(self.n_beams))

    @property
    def angles(self) -> np.ndarray:
        """Beam angles (n_beams,) [rad] relative to the sensor heading."""
        return beam_angles_carmen(self.n_beams, self.fov)

    def noisy_ranges(self, true_ranges: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Apply this laser's noise, dropouts and range limits to true ranges [m] (inf = no hit).

        Each finite range gets ``N(0, range_sigma**2)`` added; each beam is dropped with
        probability ``dropout``; results below ``range_min`` or at/above ``max_range`` become
        ``inf``.
        """
        g = np.random.default_rng(rng)
        r = np.array(true_ranges, dtype=np.float64)
        if self.range_sigma > 0:
            r = r + g.normal(0.0, self.range_sigma, r.shape)
        if self.dropout > 0:
            r[g.random(r.shape) < self.dropout] = np.inf
        r[(r < self.range_min) | (r >= self.max_range) | np.isnan(r)] = np.inf
        return r


# -- odometry -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class OdometryNoise:
    """Odometry error: the four noise parameters of the odometry motion model, plus drift.

    Between two odometry readings the true motion is split into ``rot1`` [rad] (turn towards
    the direction of travel), ``trans`` [m] and ``rot2`` [rad] (the rest of the heading
    change). The measured motion is::

        rot1' = rot_scale * rot1 + N(0, rot_from_rot * |rot1| + rot_from_trans * trans)
        trans' = trans_scale * trans + N(0, trans_from_trans * trans + trans_from_rot * (|rot1| + |rot2|))
        rot2' = rot_scale * rot2 + heading_drift * trans + N(0, rot_from_rot * |rot2| + rot_from_trans * trans)

    and the odometry pose integrates the measured motions. The *variances* grow linearly with
    the motion (a random walk), unlike the squared form of Probabilistic Robotics' Table 5.6,
    so that the drift over a route does not depend on the odometry rate (with the squared form
    it would vanish as the rate grows). So ``rot_from_trans = 1e-4`` means a heading error of
    0.01 rad std after 1 m and 0.1 rad after 100 m.

    Attributes:
        rot_from_rot: rotation variance per rotation [rad^2/rad] (alpha1).
        rot_from_trans: rotation variance per distance [rad^2/m] (alpha2).
        trans_from_trans: translation variance per distance [m^2/m] (alpha3).
        trans_from_rot: translation variance per rotation [m^2/rad] (alpha4).
        trans_scale: systematic factor on every translation (1.0: none; 1.01: odometry reads 1 %
            long, e.g. worn wheels).
        rot_scale: systematic factor on every rotation (1.0: none).
        heading_drift: systematic heading drift [rad/m] (e.g. unequal wheel diameters).
    """

    rot_from_rot: float = 2e-4
    rot_from_trans: float = 1e-4
    trans_from_trans: float = 1e-4
    trans_from_rot: float = 1e-5
    trans_scale: float = 1.0
    rot_scale: float = 1.0
    heading_drift: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rot_from_rot", "rot_from_trans", "trans_from_trans", "trans_from_rot"):
            object.__setattr__(self, name, positive_number(f"OdometryNoise.{name}", getattr(self, name), allow_zero=True))
        for name in ("trans_scale", "rot_scale"):
            object.__setattr__(self, name, positive_number(f"OdometryNoise.{name}", getattr(self, name)))
        hd = float(self.heading_drift)
        if not math.isfinite(hd):
            raise InvalidInputError(f"OdometryNoise.heading_drift must be finite [rad/m], got {self.heading_drift!r}")
        object.__setattr__(self, "heading_drift", hd)

    @classmethod
    def zero(cls) -> OdometryNoise:
        """Perfect odometry: no noise, no drift (the odometry pose is the true pose)."""
        return cls(0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0)


def _odometry_steps(true_xyt: np.ndarray, odo0: np.ndarray, noise: OdometryNoise,
                    g: np.random.Generator) -> np.ndarray:
    """Odometry poses (m, 3) after the true poses ``true_xyt[1:]``, from odometry pose ``odo0``
    at ``true_xyt[0]``."""
    dx = np.diff(true_xyt[:, 0])
    dy = np.diff(true_xyt[:, 1])
    dth = np.diff(true_xyt[:, 2])
    trans = np.hypot(dx, dy)
    moving = trans > 1e-12
    rot1 = np.where(moving, np.arctan2(dy, dx) - true_xyt[:-1, 2], 0.0)
    rot1 = np.mod(rot1 + np.pi, 2 * np.pi) - np.pi
    rot2 = np.mod(dth - rot1 + np.pi, 2 * np.pi) - np.pi
    m = len(trans)
    n = noise
    var_r1 = n.rot_from_rot * np.abs(rot1) + n.rot_from_trans * trans
    var_t = n.trans_from_trans * trans + n.trans_from_rot * (np.abs(rot1) + np.abs(rot2))
    var_r2 = n.rot_from_rot * np.abs(rot2) + n.rot_from_trans * trans
    z = g.standard_normal((3, m))
    r1 = n.rot_scale * rot1 + np.sqrt(var_r1) * z[0]
    t = n.trans_scale * trans + np.sqrt(var_t) * z[1]
    r2 = n.rot_scale * rot2 + n.heading_drift * trans + np.sqrt(var_r2) * z[2]
    heading_before = odo0[2] + np.concatenate([[0.0], np.cumsum(r1 + r2)[:-1]])
    travel = heading_before + r1
    out = np.empty((m, 3))
    out[:, 0] = odo0[0] + np.cumsum(t * np.cos(travel))
    out[:, 1] = odo0[1] + np.cumsum(t * np.sin(travel))
    out[:, 2] = heading_before + r1 + r2
    return out


# -- driving ------------------------------------------------------------------------------------

class _Trajectory:
    """Constant-speed motion along a polyline, turning in place at each corner."""

    def __init__(self, waypoints: np.ndarray, speed: float, turn_rate: float):
        pts = [waypoints[0]]
        for p in waypoints[1:]:
            if np.hypot(*(p - pts[-1])) > 1e-9:
                pts.append(p)
        pts = np.array(pts)
        self.points = pts
        starts, durs, x0, y0, th0, vx, vy, vth = [], [], [], [], [], [], [], []
        t = 0.0
        if len(pts) == 1:
            heading = 0.0
            self.length = 0.0
        else:
            seg = np.diff(pts, axis=0)
            lengths = np.hypot(seg[:, 0], seg[:, 1])
            heads = np.arctan2(seg[:, 1], seg[:, 0])
            self.length = float(lengths.sum())
            heading = float(heads[0])
            for i in range(len(seg)):
                turn = float(np.mod(heads[i] - heading + np.pi, 2 * np.pi) - np.pi)
                if abs(turn) > 1e-12:
                    dt = abs(turn) / turn_rate
                    starts.append(t); durs.append(dt)
                    x0.append(pts[i, 0]); y0.append(pts[i, 1]); th0.append(heading)
                    vx.append(0.0); vy.append(0.0); vth.append(turn / dt)
                    t += dt
                    heading += turn
                dt = lengths[i] / speed
                starts.append(t); durs.append(dt)
                x0.append(pts[i, 0]); y0.append(pts[i, 1]); th0.append(heading)
                vx.append(seg[i, 0] / dt); vy.append(seg[i, 1] / dt); vth.append(0.0)
                t += dt
        self.final = np.array([pts[-1, 0], pts[-1, 1], heading])
        self.duration = t
        self._s = np.array(starts)
        self._d = np.array(durs)
        self._p0 = np.array([x0, y0, th0]).T.reshape(-1, 3)
        self._v = np.array([vx, vy, vth]).T.reshape(-1, 3)

    def poses(self, times: np.ndarray) -> np.ndarray:
        """True poses (n, 3) at times [s] from the start (clamped to [0, duration])."""
        t = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        if len(self._s) == 0:
            return np.tile(self.final, (len(t), 1))
        i = np.clip(np.searchsorted(self._s, t, side="right") - 1, 0, len(self._s) - 1)
        dt = np.minimum(t - self._s[i], self._d[i])
        out = self._p0[i] + self._v[i] * dt[:, None]
        done = t >= self.duration
        out[done] = self.final
        out[:, 2] = np.mod(out[:, 2] + np.pi, 2 * np.pi) - np.pi
        return out


def _pose(p) -> Pose2D:
    return Pose2D(float(p[0]), float(p[1]), float(p[2]))


def simulate_drive(
    grid_or_world,
    waypoints,
    *,
    laser: LaserConfig = LaserConfig(),
    odometry_noise: OdometryNoise = OdometryNoise(),
    speed: float = 0.5,
    scan_rate: float = 10.0,
    odom_rate: float = 20.0,
    turn_rate: float = 1.0,
    rng: np.random.Generator | int | None = None,
    max_scans: int | None = None,
    unknown: str = "obstacle",
    field: DistanceField | None = None,
    start_time: float = 0.0,
    chunk: int = 256,
) -> SensorStream:
    """Drive a robot along waypoints through a map and stream what its sensors read.

    The robot starts at ``waypoints[0]`` facing the first segment, drives each segment at
    ``speed`` and turns in place at each corner at ``turn_rate`` (shortest way round), then
    stops at the last waypoint. Odometry readings come every ``1/odom_rate`` s and scans every
    ``1/scan_rate`` s from ``start_time`` until the robot arrives (both include the start; the
    last of each comes less than one period before the arrival); at equal times the odometry
    comes first. The odometry frame coincides with the world frame
    at the start; later the odometry pose drifts by ``odometry_noise``. Scan ranges are cast in
    the map (:func:`~dashkb.perception.raycast.cast_rays_batch`, UNKNOWN cells treated as
    ``unknown``) from the true pose, then given the laser's noise and dropouts. Every message
    carries the true pose as ``reference_pose``.

    The stream is lazy (computed ``chunk`` messages at a time), so long routes cost little
    memory; the distance field is built when this is called (pass ``field`` to reuse one).

    Args:
        grid_or_world: an :class:`OccupancyMap` or a :class:`~dashkb.perception.world.World`.
        waypoints: (K, 2) route [m] (for example from :func:`route_through_rooms`).
        laser: the laser.
        odometry_noise: the odometry error (``OdometryNoise.zero()`` for perfect odometry).
        speed: driving speed [m/s].
        scan_rate: scans per second [Hz].
        odom_rate: odometry readings per second [Hz].
        turn_rate: turning speed in place [rad/s].
        rng: randomness (noise and dropouts).
        max_scans: stop after this many scans (odometry up to the last scan's time).
        unknown: how the ray caster treats UNKNOWN cells (``"obstacle"``, ``"no_return"``,
            ``"free"``; ignored with ``field``).
        field: the map's :class:`DistanceField`, if already built.
        start_time: timestamp [s] of the first messages.
        chunk: messages computed per batch.

    Returns:
        A :class:`SensorStream` whose ``meta`` holds the configs (``laser``,
        ``odometry_noise`` as dicts), ``speed``, ``scan_rate``, ``odom_rate``, ``turn_rate``,
        ``unknown``, ``route_length_m``, ``duration_s``, ``scans`` and ``odometry`` (the
        message counts it will yield).
    """
    from dashkb.perception.world import World

    name = ""
    if isinstance(grid_or_world, World):
        name = grid_or_world.name
        grid = grid_or_world.map
    elif isinstance(grid_or_world, OccupancyMap):
        grid = grid_or_world
        name = grid.name
    else:
        raise InvalidInputError(f"expected an OccupancyMap or a World, got {type(grid_or_world).__name__}")
    if not isinstance(laser, LaserConfig):
        raise InvalidInputError(f"laser must be a LaserConfig, got {type(laser).__name__}")
    if not isinstance(odometry_noise, OdometryNoise):
        raise InvalidInputError(f"odometry_noise must be an OdometryNoise, got {type(odometry_noise).__name__}")
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 1:
        raise InvalidInputError(f"waypoints must have shape (K>=1, 2), got {wp.shape}")
    if not np.isfinite(wp).all():
        raise InvalidInputError("waypoints must be finite")
    speed = positive_number("speed", speed)
    scan_rate = positive_number("scan_rate", scan_rate)
    odom_rate = positive_number("odom_rate", odom_rate)
    turn_rate = positive_number("turn_rate", turn_rate)
    if max_scans is not None and (int(max_scans) != max_scans or max_scans < 0):
        raise InvalidInputError(f"max_scans must be an integer >= 0 or None, got {max_scans!r}")
    if not math.isfinite(float(start_time)):
        raise InvalidInputError(f"start_time must be finite [s], got {start_time!r}")
    if unknown not in UNKNOWN_MODES:
        raise InvalidInputError(f"unknown must be one of {UNKNOWN_MODES}, got {unknown!r}")
    if field is None:
        field = distance_field_from_map(grid, unknown)
    elif not isinstance(field, DistanceField):
        raise InvalidInputError(f"field must be a DistanceField, got {type(field).__name__}")
    elif (field.map_shape != grid.shape or field.resolution != grid.resolution
          or tuple(field.origin) != tuple(grid.origin)):
        raise InvalidInputError(
            f"field was built for another map: shape {field.map_shape}, resolution {field.resolution}, "
            f"origin {field.origin}; the map has {grid.shape}, {grid.resolution}, {grid.origin}"
        )
    traj = _Trajectory(wp, speed, turn_rate)
    eps = 1e-9
    scan_t = np.arange(int(math.floor(traj.duration * scan_rate + eps)) + 1) / scan_rate
    odom_t = np.arange(int(math.floor(traj.duration * odom_rate + eps)) + 1) / odom_rate
    if max_scans is not None:
        scan_t = scan_t[: int(max_scans)]
        odom_t = odom_t[odom_t <= (scan_t[-1] + eps if len(scan_t) else -1.0)]
    times = np.concatenate([odom_t, scan_t])
    kinds = np.concatenate([np.zeros(len(odom_t), np.int8), np.ones(len(scan_t), np.int8)])
    order = np.lexsort((kinds, times))
    times, kinds = times[order], kinds[order]
    meta = {
        "simulator": True,
        "world": name,
        "laser": asdict(laser),
        "odometry_noise": asdict(odometry_noise),
        "speed": speed,
        "scan_rate": scan_rate,
        "odom_rate": odom_rate,
        "turn_rate": turn_rate,
        "unknown": field.unknown,
        "route_length_m": traj.length,
        "duration_s": float(traj.duration),
        "scans": int(len(scan_t)),
        "odometry": int(len(odom_t)),
        "beams": laser.n_beams,
    }
    g = np.random.default_rng(rng)
    t0 = float(start_time)
    angles = laser.angles
    step = max(1, int(chunk))

    def messages() -> Iterator[Message]:
        prev_true = None
        prev_odo = None
        for a in range(0, len(times), step):
            tt, kk = times[a: a + step], kinds[a: a + step]
            true = traj.poses(tt)
            is_scan = kk == 1
            ranges = None
            if is_scan.any():
                ranges = laser.noisy_ranges(
                    cast_rays_batch(field, true[is_scan], angles, laser.max_range), g)
            is_odo = ~is_scan
            odo = None
            if is_odo.any():
                t_odo = true[is_odo]
                if prev_true is None:  # the first reading: odometry frame = world frame
                    prev_true, prev_odo = t_odo[0], t_odo[0].copy()
                    steps = _odometry_steps(t_odo, prev_odo, odometry_noise, g)
                    odo = np.vstack([prev_odo[None], steps])
                else:
                    odo = _odometry_steps(np.vstack([prev_true[None], t_odo]), prev_odo, odometry_noise, g)
                prev_true, prev_odo = t_odo[-1], odo[-1]
            i_scan = i_odo = 0
            for t, kind, pose in zip(tt, kk, true):
                ref = _pose(pose)
                if kind == 1:
                    yield LaserScan(t0 + t, ranges[i_scan], angles, laser.range_min, laser.max_range,
                                    reference_pose=ref)
                    i_scan += 1
                else:
                    yield Odometry(t0 + t, _pose(odo[i_odo]), reference_pose=ref)
                    i_odo += 1

    return SensorStream(messages(), source=f"simulator:{name}" if name else "simulator", meta=meta)
