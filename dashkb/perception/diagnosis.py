"""Odometry diagnosis: what is wrong with a source's odometry, for ``dashkb info`` and the SLAMs.

:func:`diagnose_odometry` reads a whole stream and returns ``problems`` entries
``{"line": int | None, "time": float | None, "message": str}`` (``line`` is None: the stream's
messages do not carry their line; ``time`` is the stream's clock [s]):

* **no odometry**: scans but not one odometry reading;
* **too few readings**: fewer odometry readings than half the scans (the filter has nothing
  to go on for most scans);
* **gaps**: consecutive odometry readings further apart in time than the *gap threshold*
  with at least one scan between them. The threshold adapts to the log: ten times the
  median interval between readings, at least :data:`MIN_GAP_S` (1 s). The message says how
  far the odometry moved across the gap;
* **jumps**: one step between consecutive readings (not across a gap) longer than ten times
  the log's 99th-percentile step and at least :data:`MIN_JUMP_M` (0.5 m), or turning more
  than ten times the 99th-percentile turn and at least :data:`MIN_JUMP_RAD` (30 deg).

:class:`OdometryMonitor` is the same rule applied online, scan by scan, as the SLAMs need it:
``status(scan)`` says whether the odometry at a scan is ``"ok"``, ``"stale"`` (no reading for
longer than the gap threshold; or no reading since the previous scan in a log where readings
come between at least 80 % of the last 50 pairs of scans; or any scan after such a gap until
the SLAM has used a reading after it, :meth:`OdometryMonitor.consumed`) or ``"none"`` (no reading yet, or too few of them so far). The filters widen their search when it is not ``"ok"`` and
predict from their previous matches when there is none.

Examples:
    >>> from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream
    >>> scans = [LaserScan(float(t), [1.0], [0.0], 0.0, 5.0) for t in range(5)]
    >>> [p["message"] for p in diagnose_odometry(SensorStream(scans))]
    ['no odometry: 0 readings for 5 scans; the map is built from the scans alone']
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, wrap_angle

__all__ = ["diagnose_odometry", "OdometryMonitor", "MIN_GAP_S", "MIN_JUMP_M", "MIN_JUMP_RAD",
           "GAP_FACTOR"]

#: The smallest odometry gap reported [s].
MIN_GAP_S = 1.0
#: A gap is longer than this many median intervals between odometry readings.
GAP_FACTOR = 10.0
#: The smallest odometry step called a jump [m] / [rad].
MIN_JUMP_M = 0.5
MIN_JUMP_RAD = math.radians(30.0)


def _gap_threshold(intervals: np.ndarray) -> float:
    pos = intervals[intervals > 0]
    if len(pos) == 0:
        return MIN_GAP_S
    return max(MIN_GAP_S, GAP_FACTOR * float(np.median(pos)))


def diagnose_odometry(stream: Iterable) -> list[dict]:
    """The odometry problems of a stream (consumed), in time order (module docstring)."""
    scan_t: list[float] = []
    odo_t: list[float] = []
    odo_p: list[tuple[float, float, float]] = []
    scans_before: list[int] = []  # scans seen before each odometry reading
    for msg in stream:
        if isinstance(msg, LaserScan):
            scan_t.append(msg.timestamp)
        elif isinstance(msg, Odometry):
            odo_t.append(msg.timestamp)
            odo_p.append((msg.pose.x, msg.pose.y, msg.pose.theta))
            scans_before.append(len(scan_t))
    n_scans, n_odo = len(scan_t), len(odo_t)
    if n_scans == 0:
        return []
    if n_odo == 0:
        return [{"line": None, "time": None,
                 "message": f"no odometry: 0 readings for {n_scans} scans; the map is built from the scans alone"}]
    problems: list[dict] = []
    if n_odo < 0.5 * n_scans:
        problems.append({"line": None, "time": None,
                         "message": f"too few odometry readings: {n_odo} for {n_scans} scans "
                                    f"({n_odo / n_scans:.2f} per scan); most scans are placed from the scans alone"})
    t = np.asarray(odo_t, float)
    p = np.asarray(odo_p, float)
    before = np.asarray(scans_before, np.int64)
    dt = np.diff(t)
    thr = _gap_threshold(dt)
    steps = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
    turns = np.abs(wrap_angle(np.diff(p[:, 2]))) if len(p) > 1 else np.zeros(0)
    scans_inside = np.diff(before)
    gap = (dt > thr) & (scans_inside > 0)
    if len(steps):
        jump_m = max(MIN_JUMP_M, 10.0 * float(np.percentile(steps, 99)))
        jump_r = max(MIN_JUMP_RAD, 10.0 * float(np.percentile(turns, 99)))
    for i in np.flatnonzero(gap | (steps > jump_m) | (turns > jump_r)) if len(steps) else []:
        if gap[i]:
            first, n = int(before[i]), int(scans_inside[i])
            which = f"scan {first}" if n == 1 else f"scans {first}-{first + n - 1}"
            msg = (f"odometry gap: no reading for {dt[i]:.2f} s (threshold {thr:.2f} s) over "
                   f"{n} scan{'s' if n != 1 else ''} ({which}); the odometry moved "
                   f"{steps[i]:.2f} m and turned {math.degrees(turns[i]):.1f} deg across it")
        else:
            msg = (f"odometry jump: {steps[i]:.2f} m and {math.degrees(turns[i]):.1f} deg between two "
                   f"readings {dt[i]:.2f} s apart (limits {jump_m:.2f} m, {math.degrees(jump_r):.1f} deg)")
        problems.append({"line": None, "time": float(t[i]), "message": msg})
    return problems


class OdometryMonitor:
    """The diagnosis online (module docstring): feed every message with :meth:`add`, ask
    :meth:`status` at each scan.

    The gap threshold is re-estimated from the intervals seen so far (the median of the
    last 200), so it adapts to the log as it is read.
    """

    def __init__(self) -> None:
        self.last_time: float | None = None
        self.last_pose: Pose2D | None = None
        self.readings = 0
        self.scans = 0
        self._intervals: list[float] = []
        self._after_gap = False
        self._stale_since_reading = False
        self._since_scan = 0           # readings since the previous scan
        self._fresh = False            # a reading arrived between the previous scan and this one
        self._fresh_history: list[bool] = []

    def gap_threshold(self) -> float:
        """The current gap threshold [s]."""
        return _gap_threshold(np.asarray(self._intervals[-200:], float))

    def add(self, msg) -> None:
        if isinstance(msg, Odometry):
            if self.last_time is not None:
                d = msg.timestamp - self.last_time
                if d > 0:
                    self._after_gap = self._after_gap or self._stale_since_reading or d > self.gap_threshold()
                    self._intervals.append(d)
            self.last_time = msg.timestamp
            self.last_pose = msg.pose
            self.readings += 1
            self._since_scan += 1
            self._stale_since_reading = False
        elif isinstance(msg, LaserScan):
            if self.scans:
                self._fresh = self._since_scan > 0
                self._fresh_history.append(self._fresh)
                del self._fresh_history[:-50]
            self._since_scan = 0
            self.scans += 1

    def status(self, scan: LaserScan) -> str:
        """``"ok"``, ``"stale"`` or ``"none"`` for the odometry at ``scan`` (call after
        :meth:`add` of the scan)."""
        if self.readings == 0 or (self.scans >= 10 and self.readings < 0.5 * self.scans):
            return "none"
        if self.last_time is not None and scan.timestamp - self.last_time > self.gap_threshold():
            self._stale_since_reading = True
            return "stale"
        hist = self._fresh_history[:-1]
        if not self._fresh and len(hist) >= 5 and sum(hist) >= 0.8 * len(hist):
            # readings come between (almost) every two scans of this log, and none came
            self._stale_since_reading = True
            return "stale"
        if self._after_gap:
            return "stale"
        return "ok"

    @property
    def after_gap(self) -> bool:
        """The latest reading ends a gap (and the SLAM has not consumed one since)."""
        return self._after_gap

    def consumed(self) -> None:
        """The SLAM used the current reading as its odometry reference: a gap before it
        no longer matters for the next scan."""
        self._after_gap = False
