"""Reader of CARMEN laser logs (plain or gzip'd text): ``FLASER``, ``ROBOTLASER1`` and ``ODOM``.

The format and the conventions followed here are those of
``../shared/data/carmen-radish-corrected/SOURCE.md``:

* ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta timestamp hostname logger_timestamp``:
  the front laser. Beam angles are not in the file: the field of view is 180 deg from the
  robot's right (:func:`~dashkb.perception.sensors.beam_angles_carmen`: 180/360 beams
  ``-90 + i*180/n`` deg, 181/361 beams ``-90 + i*180/(n-1)`` deg). ``x y theta`` is the
  (SLAM-corrected, in these logs) pose of the robot at the scan: it becomes the scan's
  ``reference_pose`` and is kept out of the odometry.
* ``ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range accuracy
  remission_mode n r_1 .. r_n m e_1 .. e_m laser_x laser_y laser_theta robot_x robot_y
  robot_theta tv rv forward_safety_dist side_safety_dist turn_axis timestamp hostname
  logger_timestamp``: a laser with its own beam layout (beam ``i`` at ``start_angle + i *
  angular_resolution``) and range limit. The robot pose becomes ``reference_pose``; the laser
  pose relative to it becomes ``sensor_offset``. When a log holds both ``FLASER`` and
  ``ROBOTLASER1`` (the same front laser twice), the stream carries ``FLASER``.
* ``ODOM x y theta tv rv accel timestamp hostname logger_timestamp``: odometry.
* ``PARAM name value [timestamp hostname logger_timestamp]`` goes into ``meta["params"]``;
  ``RLASER`` (rear laser) is counted in ``meta["rear_laser"]``; ``NEFF``, ``SYNC``,
  ``TRUEPOS`` and ``#`` comments are ignored; other messages of the CARMEN logger (``RAWLASER1``,
  ``GPSNMEA``, ...) are counted in ``meta["unknown_messages"]``; a line that starts with no
  CARMEN message name (garbage) is counted there too and reported in ``problems``. A file cut
  inside the last field of its last line gets a problem on that line (see ``_cut_last_line``).

**Max range.** A log's max range is its largest laser reading (SOURCE.md); a reading at or
above ``max_range - max_range_tolerance`` is "no return" (``np.inf``), and so is a reading
below :data:`CARMEN_RANGE_MIN` (a 0 is an error code, not a distance). Every ``FLASER`` scan
gets ``range_max`` = the log's max range; a ``ROBOTLASER1`` scan uses its own
``maximum_range`` field.

**Re-anchoring and continuous odometry.** In a "corrected" log each scan line is followed by
an ``ODOM`` line with the scan's pose (and timestamp 0, or garbage: 1e-42, negative, ...), and
the ``ODOM`` lines after it dead-reckon from that corrected pose. A log is *anchored* when at
least half of its scan lines are followed directly (comments aside) by an ``ODOM`` line with
the same pose; in an anchored log the ``ODOM`` line directly after every scan line is an
anchor, not odometry, and its timestamp is ignored. The stream's odometry is continuous:
before the first anchor the raw poses are the odometry; after anchor ``k`` (corrected pose
``C_k``) a raw pose ``R`` becomes ``O_k (+) (C_k^-1 (+) R)`` with ``O_k`` the last odometry
pose emitted before the anchor (``C_k`` itself when none was). So the odometry never jumps,
and between the last odometry before scan ``k`` and the last one before scan ``k+1`` it moves
by exactly ``C_k^-1 (+) R_last``, the odometry-measured motion of SOURCE.md. ``C_k`` is the
anchor line's pose, else (anchor line malformed) the scan line's pose, else (both unreadable)
the segment is joined at its first reading: ``C_k := R_first``, losing one odometry step
(counted in ``meta["segments_joined_without_anchor"]``).

**Timestamps.** In every log of the folder ``logger_timestamp`` equals ``timestamp``. Each
message kind (the carried laser message, the real ``ODOM`` lines) uses the ``timestamp``
field if it carries a clock (at least half of the kind's values distinct), else
``logger_timestamp`` if that does. freiburg-campus (all 0) and csail (Unix time printed with
six digits: 2 and 3 distinct values over 406 scans and 1988 odometry lines) carry none; a
kind without a clock takes the timestamp of the latest clocked message before it (the first
one when there is none yet), and when no kind has a clock every message gets its 0-based
position in the stream as a synthetic timestamp, so the stream stays strictly time-ordered.
``meta["clock"]`` says which (``"timestamp"``, ``"logger_timestamp"``, ``"synthetic"``, or
``"mixed"``). Unix times are kept as they are. On a clocked kind, a timestamp more than
``max_backstep_s`` before the previous accepted one of the same kind is malformed, and so is a
single forward spike (a value the next line of the kind jumps back from by more than
``max_backstep_s`` while agreeing with the one before); smaller steps back are kept and
recorded in ``problems`` with a message saying so (intel: 4 among ``FLASER``, 629 among
``ODOM``). The stream is in file order.

**Malformed lines** (wrong field count, non-numeric field, NaN or infinite value, negative
range, a timestamp that jumps backwards) are recorded in ``problems`` as ``{"line": <1-based
line number>, "message": <what was wrong, naming the field>}``, logged as a warning and
skipped; every other line is kept. With ``strict=True`` the first one raises
:class:`~dashkb.errors.MalformedLineError`.

Examples:
    >>> import os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "tiny.log")
    >>> with open(path, "w") as f:
    ...     _ = f.write("ODOM 0 0 0 0 0 0 1.0 h 1.0\\nFLASER 2 1.5 8.0 0 0 0 0 0 0 1.1 h 1.1\\n")
    >>> stream = read_carmen(path)
    >>> stream.meta["max_range"], stream.meta["beams"]
    (8.0, 2)
    >>> odom, scan = list(stream)
    >>> scan.ranges.tolist()  # the largest reading of the log is "no return"
    [1.5, inf]
"""

from __future__ import annotations

import dataclasses
import gzip
import logging
import math
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError, MalformedLineError
from dashkb.perception.carmen_lines import (CARMEN_RANGE_MIN, BadLine, OdomLine, Pose, ScanLine, param_value,
                                            parse_flaser, parse_odom, parse_robotlaser, same_pose,
                                            scan_pose_best_effort)
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream

__all__ = ["read_carmen", "CARMEN_RANGE_MIN"]

_LOG = logging.getLogger(__name__)

_SCAN_MESSAGES = ("FLASER", "ROBOTLASER1")
_IGNORED = ("NEFF", "SYNC", "TRUEPOS")
# Other message names of the CARMEN logger: a file holding only these is still a CARMEN log.
_OTHER_CARMEN = (
    "ROBOTLASER2", "ROBOTLASER0", "RAWLASER1", "RAWLASER2", "RAWLASER3", "RAWLASER4",
    "LASER1", "LASER2", "LASER3", "LASER4", "GPSNMEA", "GPSGGA", "GPSRMC", "SONAR",
    "BUMPER", "SCANMARK", "POSITIONLASER", "IMU", "VECTORMOVE", "ROBOTVELOCITY",
    "FOLLOWTRAJECTORY", "BASEVELOCITY", "ARM", "PANTILT", "LOCALIZEPOS", "SIMPOS",
)
_CLOCK_FIELDS = ("timestamp", "logger_timestamp")


@dataclass
class _Candidate:
    """An ODOM line directly after a scan line: an anchor or plain odometry, decided later."""

    line: int
    odom: OdomLine | None  # None: the ODOM line was malformed
    scan_pose: Pose | None  # None: the scan line's pose was unreadable

    @property
    def confirmed(self) -> bool:
        return (
            self.odom is not None
            and self.scan_pose is not None
            and same_pose(self.odom.pose, self.scan_pose)
        )


@dataclass
class _Anchor:
    line: int
    pose: Pose | None  # C_k; None: unknown, join at the next reading


@dataclass
class _State:
    problems: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)


def _compose(a: Pose, b: Pose) -> Pose:
    """``a (+) b`` on plain tuples (Pose2D's rule, without its per-object checks: this runs
    once per ODOM line)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def _read_text(path: Path) -> tuple[str, bool]:
    if not path.exists():
        raise FileFormatError("no such file", path=str(path))
    if path.is_dir():
        raise FileFormatError("is a folder, not a CARMEN log file", path=str(path))
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot be read: {exc.strerror or exc}", path=str(path)) from exc
    compressed = data[:2] == b"\x1f\x8b"
    if compressed:
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise FileFormatError(f"is a damaged gzip file: {exc}", path=str(path)) from exc
    if not data.strip():
        raise FileFormatError("is empty, not a CARMEN log", path=str(path))
    if b"\x00" in data[:65536]:
        raise FileFormatError(
            "is binary (it holds NUL bytes), not a CARMEN text log", path=str(path)
        )
    return data.decode("utf-8", errors="replace"), compressed


def _cut_last_line(text: str) -> str | None:
    """What shows that a file was cut in its last line's last field, or None.

    A log may end without a newline (freiburg-101 does, intact), so that alone proves nothing;
    but the logger writes ``timestamp hostname logger_timestamp`` at the end of every message
    line, and a ``logger_timestamp`` that is a strict prefix of the line's ``timestamp`` is
    one cut short."""
    if text.endswith(("\n", "\r")):
        return None
    tok = text[text.rfind("\n") + 1:].split()
    if len(tok) >= 4 and tok[0] in (*_SCAN_MESSAGES, "ODOM") and tok[-1] != tok[-3] and tok[-3].startswith(tok[-1]):
        return (f"the file ends in the middle of this line: field logger_timestamp {tok[-1]!r} is cut short "
                f"of the timestamp {tok[-3]!r}; the line was read as it stands")
    return None


def _has_clock(values: list[float]) -> bool:
    if len(values) < 2:
        return True
    return len(set(values)) * 2 >= len(values)


def _check_clock(
    items: list, field_index: int, name: str, kind: str, tol: float, state: _State
) -> set[int]:
    """Check the timestamps of one message kind; return the lines to skip."""
    skip: set[int] = set()
    times = [it.times[field_index] for it in items]
    last: float | None = None
    for i, (it, t) in enumerate(zip(items, times)):
        nxt = times[i + 1] if i + 1 < len(times) else None
        if last is not None and t < last - tol:
            state.skipped.append({
                "line": it.line,
                "message": f"{kind}: field {name} {t!r} is {last - t:.3f} s before the previous "
                           f"{kind}'s {last!r} (more than max_backstep_s={tol!r})",
            })
            skip.add(it.line)
            continue
        # a forward spike: the next value jumps back from t, agrees with the one before t, and
        # the value after it does not vouch for t either
        after = times[i + 2] if i + 2 < len(times) else None
        spike = nxt is not None and nxt < t - tol and (after is None or after < t - tol)
        if spike:
            spike = nxt >= last - tol if last is not None else after is not None
        if spike:
            where = f"after the previous {kind}'s {last!r}" if last is not None else "at the start"
            state.skipped.append({
                "line": it.line,
                "message": f"{kind}: field {name} {t!r} is out of sequence: {where}, the next "
                           f"{kind} has {nxt!r}, {t - nxt:.3f} s earlier (more than "
                           f"max_backstep_s={tol!r})",
            })
            skip.add(it.line)
            continue
        if last is not None and t < last:
            state.problems.append({
                "line": it.line,
                "message": f"{kind}: field {name} {t!r} is {last - t:.3f} s before the previous "
                           f"{kind}'s {last!r}; kept (within max_backstep_s={tol!r})",
            })
        last = t
    return skip


@dataclass
class _Parsed:
    items: list = field(default_factory=list)  # ScanLine, OdomLine, _Candidate, in file order
    lines: dict = field(default_factory=dict)  # count per message name ("#": comments)
    unknown: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    rear: dict = field(default_factory=dict)  # RLASER beam count -> lines
    carmen_lines: int = 0
    n_lines: int = 0


def _parse_lines(text: str, state: _State) -> _Parsed:
    """Parse every line; malformed ones go to ``state.skipped``."""
    out = _Parsed()
    lines, items = out.lines, out.items
    angle_cache: dict[int, np.ndarray] = {}
    # (pose or None,) while the previous message line was a scan line, else None
    prev_scan: tuple[Pose | None] | None = None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        out.n_lines = lineno
        tok = raw.split()
        if not tok:
            continue
        head = tok[0]
        if head.startswith("#"):
            lines["#"] = lines.get("#", 0) + 1
            continue
        lines[head] = lines.get(head, 0) + 1
        after_scan, prev_scan = prev_scan, None
        if head in _SCAN_MESSAGES or head in _IGNORED or head in ("ODOM", "PARAM", "RLASER"):
            out.carmen_lines += 1
        try:
            if head in _SCAN_MESSAGES:
                try:
                    if head == "FLASER":
                        scan = parse_flaser(tok, lineno, angle_cache)
                    else:
                        scan = parse_robotlaser(tok, lineno)
                except BadLine:
                    prev_scan = (scan_pose_best_effort(tok),)
                    raise
                prev_scan = (scan.pose,)
                items.append(scan)
            elif head == "ODOM":
                try:
                    odom = parse_odom(tok, lineno)
                except BadLine:
                    if after_scan is not None:
                        items.append(_Candidate(lineno, None, after_scan[0]))
                    raise
                if after_scan is not None:
                    items.append(_Candidate(lineno, odom, after_scan[0]))
                else:
                    items.append(odom)
            elif head == "PARAM":
                if len(tok) < 3:
                    missing = "param_value" if len(tok) == 2 else "param_name"
                    raise BadLine(f"PARAM: field {missing} is missing")
                out.params[tok[1]] = param_value(tok[2])
            elif head == "RLASER":
                try:
                    nb = int(tok[1])
                except (IndexError, ValueError):
                    nb = -1
                out.rear[nb] = out.rear.get(nb, 0) + 1
            elif head not in _IGNORED:
                out.unknown[head] = out.unknown.get(head, 0) + 1
                if head in _OTHER_CARMEN:
                    out.carmen_lines += 1
                else:
                    raise BadLine(f"not a CARMEN message: the line starts with {head[:24]!r}")
        except BadLine as bad:
            state.skipped.append({"line": lineno, "message": str(bad)})
    return out


def _resolve_anchors(items: list, scan_lines: int) -> tuple[list, bool, int, int]:
    """Turn each ``_Candidate`` into an ``_Anchor`` (anchored log) or plain ``OdomLine``.

    Returns the items, whether the log is anchored, the number of anchors with a timestamp
    other than 0, and the number whose pose differs from their scan's.
    """
    candidates = [it for it in items if isinstance(it, _Candidate)]
    confirmed = sum(c.confirmed for c in candidates)
    anchored = confirmed > 0 and 2 * confirmed >= scan_lines
    ts_nonzero = mismatches = 0
    resolved: list = []
    for it in items:
        if not isinstance(it, _Candidate):
            resolved.append(it)
        elif anchored:
            if it.odom is not None:
                ts_nonzero += it.odom.times[0] != 0.0
                if it.scan_pose is not None and not it.confirmed:
                    mismatches += 1
            pose = it.odom.pose if it.odom is not None else it.scan_pose
            resolved.append(_Anchor(it.line, pose))
        elif it.odom is not None:
            resolved.append(it.odom)
    return resolved, anchored, ts_nonzero, mismatches


def _assign_times(
    kinds: list[str], raw_times: list[float | None], clock_field: dict
) -> tuple[list[float], str]:
    """Timestamps [s] of the messages (kinds "scan"/"odom", raw time None without a clock).

    A kind without a clock holds the latest clocked timestamp before it (the first one when
    there is none yet); with no clock at all the timestamps are the positions 0, 1, 2, ...
    Returns the times and the clock's name.
    """
    present = set(kinds)
    clocked = {k for k in present if clock_field[k] is not None}
    if present and not clocked:
        return [float(i) for i in range(len(kinds))], "synthetic"
    hold = next((t for t in raw_times if t is not None), 0.0)
    times = []
    for t in raw_times:
        if t is not None:
            hold = t
        times.append(hold)
    fields = {_CLOCK_FIELDS[clock_field[k]] for k in clocked}
    return times, (fields.pop() if len(fields) == 1 and present == clocked else "mixed")


def read_carmen(
    path: str | os.PathLike,
    *,
    strict: bool = False,
    max_backstep_s: float = 1.0,
    max_range_tolerance: float = 0.05,
    max_range: float | None = None,
) -> SensorStream:
    """Read a CARMEN log (plain or gzip'd, told apart by its magic bytes) into a stream.

    The file is parsed eagerly; see the module docstring for the conventions (beam angles,
    max range, re-anchoring and the continuous odometry, timestamps, malformed lines).

    Args:
        path: the log file.
        strict: refuse the file at its first malformed line (by line number) instead of
            reporting and skipping it.
        max_backstep_s: largest step back [s] of a message kind's timestamps that is kept
            (and reported); a larger one makes the line malformed.
        max_range_tolerance: readings at or above ``max_range - max_range_tolerance`` [m]
            are "no return".
        max_range: the laser's max range [m] for ``FLASER`` scans; default: the largest
            ``FLASER`` reading of the log (SOURCE.md's rule).

    Returns:
        A :class:`SensorStream` of :class:`LaserScan` (the front laser, with the log's pose
        at the scan as ``reference_pose``) and :class:`Odometry` (continuous odometry frame,
        no ``reference_pose``) in file order, with ``source = str(path)``, ``problems`` (a
        list of ``{"line", "message"}``: skipped lines and kept steps back in time) and
        ``meta``: ``format`` ("carmen"), ``compressed``, ``laser_message``, ``beams`` (the
        beam count, or a list when several), ``beam_counts``, ``max_range`` [m],
        ``max_range_tolerance``, ``max_range_readings``, ``no_return_fraction``, ``params``
        (PARAM name -> value), ``lines`` (count per message name, comments under "#"),
        ``scans``, ``odometry``, ``anchored``, ``anchors``, ``anchor_timestamps_nonzero``,
        ``anchor_pose_mismatches``, ``segments_joined_without_anchor``, ``skipped_lines``,
        ``kept_backsteps`` (count per kind), ``clock`` and ``clock_fields`` (per kind),
        ``time_span_s`` (None with a synthetic clock), ``rear_laser``, ``unknown_messages``,
        ``flaser_odom_pose_differs``.

    Raises:
        FileFormatError: the file is missing, empty, binary, a damaged gzip file, or holds no
            CARMEN message at all.
        MalformedLineError: ``strict`` and a line is malformed; its text is
            ``"<path>:<line>: <message>"``.
        InvalidInputError: a bad argument.
    """
    for name, value in (
        ("max_backstep_s", max_backstep_s), ("max_range_tolerance", max_range_tolerance)
    ):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InvalidInputError(f"{name} must be a finite number >= 0, got {value!r}")
    lowest = CARMEN_RANGE_MIN + max_range_tolerance
    if max_range is not None and not (math.isfinite(max_range) and max_range > lowest):
        raise InvalidInputError(
            f"max_range must be finite and > {lowest} m "
            f"(range min + tolerance), got {max_range!r}"
        )
    path_s = str(path)
    text, compressed = _read_text(Path(path))
    state = _State()
    parsed = _parse_lines(text, state)
    if parsed.carmen_lines == 0:
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        raise FileFormatError(
            f"is not a CARMEN log: none of its {parsed.n_lines} lines is a CARMEN message "
            f"(FLASER, ROBOTLASER1, ODOM, PARAM, ...); the first line reads {first[:60]!r}",
            path=path_s,
        )
    cut = _cut_last_line(text)
    if cut is not None and parsed.n_lines not in {p["line"] for p in state.skipped}:
        state.problems.append({"line": parsed.n_lines, "message": cut})
    lines = parsed.lines
    laser_message = next((m for m in _SCAN_MESSAGES if lines.get(m)), None)
    items, anchored, anchor_ts_nonzero, mismatches = _resolve_anchors(
        parsed.items, lines.get("FLASER", 0) + lines.get("ROBOTLASER1", 0)
    )

    # --- clocks and steps back in time ---------------------------------------------------
    kinds = {
        "scan": [it for it in items if isinstance(it, ScanLine) and it.message == laser_message],
        "odom": [it for it in items if isinstance(it, OdomLine)],
    }
    kind_names = {"scan": laser_message or "FLASER", "odom": "ODOM"}
    clock_field: dict[str, int | None] = {}
    skip_lines: set[int] = set()
    kept: dict[str, int] = {}
    for kind, members in kinds.items():
        clock_field[kind] = None
        for fi in range(2):
            if _has_clock([m.times[fi] for m in members]):
                clock_field[kind] = fi
                break
        if clock_field[kind] is not None and members:
            before = len(state.problems)
            skip_lines |= _check_clock(
                members, clock_field[kind], _CLOCK_FIELDS[clock_field[kind]], kind_names[kind],
                float(max_backstep_s), state,
            )
            kept[kind_names[kind]] = len(state.problems) - before

    state.skipped.sort(key=lambda p: p["line"])
    if strict and state.skipped:
        first = state.skipped[0]
        raise MalformedLineError(first["message"], path=path_s, line=first["line"])
    for p in state.skipped:
        _LOG.warning("%s:%d: %s (line skipped)", path_s, p["line"], p["message"])
    for kind_name, count in kept.items():
        if count:
            _LOG.info("%s: %d %s timestamps step back (by at most max_backstep_s=%s); kept",
                      path_s, count, kind_name, max_backstep_s)

    # --- max range ------------------------------------------------------------------------
    flaser_scans = [s for s in kinds["scan"] if s.message == "FLASER"]
    largest = max((float(s.readings.max()) for s in flaser_scans), default=None)
    log_max_range = float(max_range) if max_range is not None else largest
    flaser_range_max = log_max_range
    if flaser_range_max is not None and flaser_range_max <= CARMEN_RANGE_MIN + max_range_tolerance:
        flaser_range_max = CARMEN_RANGE_MIN + max_range_tolerance + 1.0  # no reading is a distance
    if laser_message == "ROBOTLASER1":
        log_max_range = max((s.range_max for s in kinds["scan"]), default=None)

    # --- the messages (in file order), then their timestamps --------------------------------
    specs: list[tuple] = []  # ("scan", ScanLine, range_max) or ("odom", pose); raw time per spec
    raw_times: list[float | None] = []
    last_emitted: Pose | None = None
    o_k: Pose | None = None  # O_k: the odometry pose at the last anchor
    c_k: Pose | None = None  # C_k: the corrected pose of the last anchor
    in_segment = join_pending = False
    joined = 0
    for it in items:
        if isinstance(it, _Anchor):
            in_segment = True
            c_k = it.pose
            o_k = last_emitted if last_emitted is not None else c_k
            join_pending = c_k is None
            continue
        if it.line in skip_lines:
            continue
        if isinstance(it, ScanLine):
            if it.message != laser_message:
                continue
            rmax = it.range_max if it.range_max is not None else flaser_range_max
            specs.append(("scan", it, rmax))
            fi = clock_field["scan"]
        elif isinstance(it, OdomLine):
            if in_segment:
                if join_pending:  # C_k unknown: join the segment at its first reading
                    c_k, join_pending = it.pose, False
                    joined += 1
                if o_k is None:
                    o_k = c_k
                pose = _compose(o_k, _compose(_inverse(c_k), it.pose))
            else:
                pose = it.pose
            last_emitted = pose
            specs.append(("odom", pose))
            fi = clock_field["odom"]
        else:  # pragma: no cover - items hold only the three types
            continue
        raw_times.append(it.times[fi] if fi is not None else None)

    times, clock = _assign_times([spec[0] for spec in specs], raw_times, clock_field)

    final: list = []
    max_readings = total_beams = no_return = 0
    for spec, t in zip(specs, times):
        if spec[0] == "odom":
            final.append(Odometry(t, Pose2D(*spec[1])))
            continue
        it, rmax = spec[1], spec[2]
        scan = LaserScan.from_readings(
            t, it.readings, it.angles, CARMEN_RANGE_MIN, rmax,
            max_range_tolerance=max_range_tolerance, reference_pose=Pose2D(*it.pose),
        )
        if it.sensor_offset is not None and it.sensor_offset.as_tuple() != (0.0, 0.0, 0.0):
            scan = dataclasses.replace(scan, sensor_offset=it.sensor_offset)
        max_readings += int(np.count_nonzero(it.readings >= rmax - max_range_tolerance))
        no_return += int(np.count_nonzero(~scan.hit_mask))
        total_beams += scan.n_beams
        final.append(scan)

    beam_counts: dict[int, int] = {}
    for msg in final:
        if isinstance(msg, LaserScan):
            beam_counts[msg.n_beams] = beam_counts.get(msg.n_beams, 0) + 1
    beams = sorted(beam_counts)
    n_scans = sum(beam_counts.values())
    problems = sorted(state.problems + state.skipped, key=lambda p: p["line"])
    meta = {
        "format": "carmen",
        "compressed": compressed,
        "laser_message": laser_message,
        "beams": beams[0] if len(beams) == 1 else beams,
        "beam_counts": {str(k): v for k, v in sorted(beam_counts.items())},
        "max_range": log_max_range,
        "max_range_tolerance": float(max_range_tolerance),
        "max_range_readings": max_readings,
        "no_return_fraction": no_return / total_beams if total_beams else 0.0,
        "params": parsed.params,
        "lines": dict(sorted(lines.items())),
        "scans": n_scans,
        "odometry": len(final) - n_scans,
        "anchored": anchored,
        "anchors": sum(isinstance(it, _Anchor) for it in items),
        "anchor_timestamps_nonzero": anchor_ts_nonzero,
        "anchor_pose_mismatches": mismatches,
        "segments_joined_without_anchor": joined,
        "skipped_lines": len(state.skipped),
        "kept_backsteps": kept,
        "clock": clock,
        "clock_fields": {
            kind_names[k]: (_CLOCK_FIELDS[clock_field[k]] if clock_field[k] is not None else None)
            for k in ("scan", "odom") if kinds[k]
        },
        "time_span_s": (max(times) - min(times)) if times and clock != "synthetic" else None,
        "rear_laser": (
            {"scans": sum(parsed.rear.values()), "beams": sorted(parsed.rear)}
            if parsed.rear else None
        ),
        "unknown_messages": dict(sorted(parsed.unknown.items())),
        "flaser_odom_pose_differs": sum(s.odom_pose_differs for s in flaser_scans),
    }
    return SensorStream(final, source=path_s, meta=meta, problems=problems)
