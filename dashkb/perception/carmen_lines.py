"""One line of a CARMEN log to its fields: the ``FLASER``, ``ROBOTLASER1`` and ``ODOM``
messages (:mod:`dashkb.perception.carmen` reads whole logs with them and describes the format).
A malformed line raises :class:`BadLine`, whose message names the message and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.perception.sensors import Pose2D, beam_angles_carmen

__all__ = ["CARMEN_RANGE_MIN", "BadLine", "OdomLine", "Pose", "ScanLine", "param_value", "parse_flaser", "parse_odom",
           "parse_robotlaser", "same_pose", "scan_pose_best_effort"]

#: Smallest range [m] a CARMEN reading counts as a distance; below it (a 0) is "no return".
CARMEN_RANGE_MIN = 0.001

_FLASER_TAIL = ("x", "y", "theta", "odom_x", "odom_y", "odom_theta", "timestamp", "hostname",
                "logger_timestamp")
_ODOM_FIELDS = ("x", "y", "theta", "tv", "rv", "accel", "timestamp", "hostname", "logger_timestamp")
_RL_HEAD = ("laser_type", "start_angle", "field_of_view", "angular_resolution", "maximum_range",
            "accuracy", "remission_mode")
_RL_TAIL = ("laser_pose_x", "laser_pose_y", "laser_pose_theta", "robot_pose_x", "robot_pose_y",
            "robot_pose_theta", "laser_tv", "laser_rv", "forward_safety_dist", "side_safety_dist",
            "turn_axis", "timestamp", "hostname", "logger_timestamp")
Pose = tuple  # (x [m], y [m], theta [rad]) as plain floats inside the reader
_POSE_MATCH_TOL = 1e-9  # [m], [rad]: an anchor line repeats the scan pose digit for digit


class BadLine(Exception):
    """A malformed line: the message names the field."""


@dataclass
class ScanLine:
    line: int
    message: str  # "FLASER" or "ROBOTLASER1"
    readings: np.ndarray  # raw readings [m]
    angles: np.ndarray  # [rad]
    pose: Pose  # robot pose at the scan (the reference pose)
    times: tuple[float, float]  # (timestamp, logger_timestamp) [s]
    range_max: float | None = None  # ROBOTLASER1's own maximum_range [m]
    sensor_offset: Pose2D | None = None
    odom_pose_differs: bool = False


@dataclass
class OdomLine:
    line: int
    pose: Pose  # raw pose
    times: tuple[float, float]


def same_pose(a: Pose, b: Pose) -> bool:
    return (
        abs(a[0] - b[0]) <= _POSE_MATCH_TOL
        and abs(a[1] - b[1]) <= _POSE_MATCH_TOL
        and abs(math.remainder(a[2] - b[2], 2 * math.pi)) <= _POSE_MATCH_TOL
    )


def _number(token: str, name: str, message: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise BadLine(f"{message}: field {name} is not a number: {token!r}") from None
    if math.isnan(value):
        raise BadLine(f"{message}: field {name} is NaN")
    if math.isinf(value):
        raise BadLine(f"{message}: field {name} is not finite: {token!r}")
    return value


def _integer(token: str, name: str, message: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise BadLine(f"{message}: field {name} is not an integer: {token!r}") from None


def _numbers(tokens: list[str], names: tuple[str, ...], message: str) -> dict:
    """Parse the named fields (all numeric but ``hostname``) into a dict."""
    return {n: _number(t, n, message) for t, n in zip(tokens, names) if n != "hostname"}


def _ranges(tokens: list[str], message: str, label: str = "range") -> np.ndarray:
    """Parse range readings [m]; the first bad one (in field order) raises ``BadLine``."""
    try:
        r = np.array(tokens, dtype=np.float64)
    except ValueError:
        r = None
    if r is not None:
        bad = ~np.isfinite(r) | (r < 0)
        if not bad.any():
            return r
        first = int(np.argmax(bad))
    else:
        first = 0
    for i in range(first, len(tokens)):
        v = _number(tokens[i], f"{label}[{i}]", message)
        if v < 0:
            raise BadLine(f"{message}: field {label}[{i}] is negative: {tokens[i]}")
    raise BadLine(f"{message}: a {label} field is malformed")  # pragma: no cover - not reached


def _count_error(message: str, what: str, needed: int, got: int) -> BadLine:
    return BadLine(f"{message}: {what} needs {needed} fields, the line has {got}")


def parse_flaser(tok: list[str], line: int, angle_cache: dict) -> ScanLine:
    m = "FLASER"
    if len(tok) < 2:
        raise BadLine(f"{m}: field n is missing")
    n = _integer(tok[1], "n", m)
    if n < 2:
        raise BadLine(f"{m}: field n={n} is too small (a scan needs at least 2 ranges)")
    if len(tok) != n + 11:
        raise _count_error(m, f"n={n}", n + 11, len(tok))
    readings = _ranges(tok[2 : 2 + n], m)
    v = _numbers(tok[2 + n :], _FLASER_TAIL, m)
    if n not in angle_cache:
        angle_cache[n] = beam_angles_carmen(n)
    pose = (v["x"], v["y"], v["theta"])
    odom = (v["odom_x"], v["odom_y"], v["odom_theta"])
    return ScanLine(
        line, m, readings, angle_cache[n], pose, (v["timestamp"], v["logger_timestamp"]),
        odom_pose_differs=not same_pose(pose, odom),
    )


def parse_robotlaser(tok: list[str], line: int) -> ScanLine:
    m = "ROBOTLASER1"
    if len(tok) < 9:
        raise _count_error(m, "the header", 9, len(tok))
    head = {name: _number(t, name, m) for t, name in zip(tok[1:8], _RL_HEAD)}
    n = _integer(tok[8], "num_readings", m)
    if n < 2:
        raise BadLine(f"{m}: field num_readings={n} is too small (a scan needs at least 2 ranges)")
    if len(tok) < 10 + n:
        raise _count_error(m, f"num_readings={n}", n + 24, len(tok))
    k = _integer(tok[9 + n], "num_remissions", m)
    if k < 0:
        raise BadLine(f"{m}: field num_remissions={k} is negative")
    if len(tok) != n + k + 24:
        raise _count_error(m, f"num_readings={n} and num_remissions={k}", n + k + 24, len(tok))
    readings = _ranges(tok[9 : 9 + n], m)
    if k:
        _ranges(tok[10 + n : 10 + n + k], m, label="remission")
    v = _numbers(tok[10 + n + k :], _RL_TAIL, m)
    if head["angular_resolution"] <= 0:
        raise BadLine(f"{m}: field angular_resolution must be > 0, got {tok[4]}")
    if head["maximum_range"] <= CARMEN_RANGE_MIN:
        raise BadLine(f"{m}: field maximum_range must be > {CARMEN_RANGE_MIN} m, got {tok[5]}")
    angles = head["start_angle"] + head["angular_resolution"] * np.arange(n)
    laser = Pose2D(v["laser_pose_x"], v["laser_pose_y"], v["laser_pose_theta"])
    robot = Pose2D(v["robot_pose_x"], v["robot_pose_y"], v["robot_pose_theta"])
    return ScanLine(
        line, m, readings, angles, (robot.x, robot.y, robot.theta),
        (v["timestamp"], v["logger_timestamp"]),
        range_max=head["maximum_range"], sensor_offset=laser.relative_to(robot),
    )


def parse_odom(tok: list[str], line: int) -> OdomLine:
    m = "ODOM"
    if len(tok) != 10:
        raise BadLine(
            f"{m}: needs 10 fields (ODOM x y theta tv rv accel timestamp hostname "
            f"logger_timestamp), the line has {len(tok)}"
        )
    v = _numbers(tok[1:], _ODOM_FIELDS, m)
    return OdomLine(line, (v["x"], v["y"], v["theta"]), (v["timestamp"], v["logger_timestamp"]))


def scan_pose_best_effort(tok: list[str]) -> Pose | None:
    """The robot pose of a (possibly malformed) scan line, read from the line's end."""
    if len(tok) < 12:
        return None
    sl = slice(-9, -6) if tok[0] == "FLASER" else slice(-11, -8)
    try:
        pose = tuple(float(t) for t in tok[sl])
    except ValueError:
        return None
    return pose if all(math.isfinite(v) for v in pose) else None


def param_value(token: str):
    """A PARAM value: int or float when it reads as one, else the text (``on``, ``/dev/ttyS0``)."""
    for conv in (int, float):
        try:
            return conv(token)
        except ValueError:
            pass
    return token
