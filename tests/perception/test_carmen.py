import functools
import gzip
import logging
import math

import numpy as np
import pytest

from dashkb.errors import FileFormatError, InvalidInputError, MalformedLineError
from dashkb.perception.carmen import CARMEN_RANGE_MIN, read_carmen
from dashkb.perception.io import default_data_dir
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D

FOLDER = "carmen-radish-corrected"

# SOURCE.md's table: FLASER scans, beams per scan, ODOM lines (anchors included)
SOURCE_TABLE = {
    "intel-corrected.log.gz": (910, 180, 14541),
    "freiburg-079-corrected.log.gz": (4791, 360, 9725),
    "freiburg-101-corrected.log.gz": (292, 360, 4569),
    "aces-corrected.log.gz": (440, 180, 7814),
    "csail-corrected.log.gz": (406, 361, 2394),
    "freiburg-campus-corrected.log.gz": (2008, 360, 17691),
    "fhw-corrected.log.gz": (488, 180, 13935),
    "edmonton-corrected.log.gz": (340, 180, 6351),
    "acapulco-corrected.log.gz": (861, 181, 12142),
}


def _log_path(name):
    path = default_data_dir() / FOLDER / name
    if not path.is_file():
        pytest.skip(f"{FOLDER}/{name} absent from {default_data_dir()}")
    return path


@functools.lru_cache(maxsize=None)
def _parsed(name):
    stream = read_carmen(_log_path(name))
    return stream.meta, stream.problems, list(stream)


def _intel_lines():
    with gzip.open(_log_path("intel-corrected.log.gz"), "rt") as f:
        return f.read().splitlines()


# --- independent 2-D rigid-motion arithmetic for hand computations (homogeneous matrices) ---
def _mat(x, y, th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _vec(m):
    return np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])


def _rel(a, b):
    """b relative to a, both (x, y, theta)."""
    return _vec(np.linalg.inv(_mat(*a)) @ _mat(*b))


def _close_pose(a, b, tol=1e-9):
    d = np.asarray(a, float) - np.asarray(b, float)
    d[2] = math.remainder(d[2], 2 * math.pi)
    return bool(np.all(np.abs(d) <= tol))


def _odometry_at_scans(messages):
    """For each scan, the pose of the last Odometry before it (None when there is none)."""
    out, last = [], None
    for m in messages:
        if isinstance(m, Odometry):
            last = m.pose
        else:
            out.append(last)
    return out


# --- every real log --------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SOURCE_TABLE))
def test_every_log_parses_with_source_counts(name):
    scans_expected, beams_expected, odom_lines = SOURCE_TABLE[name]
    meta, problems, messages = _parsed(name)
    scans = [m for m in messages if isinstance(m, LaserScan)]
    odometry = [m for m in messages if isinstance(m, Odometry)]
    assert len(scans) == scans_expected == meta["scans"]
    assert {s.n_beams for s in scans} == {beams_expected}
    assert meta["beams"] == beams_expected
    assert meta["lines"]["FLASER"] == scans_expected
    assert meta["lines"]["ODOM"] == odom_lines
    # every scan is re-anchored; the anchors are not odometry, every other ODOM line is
    assert meta["anchored"] and meta["anchors"] == scans_expected
    assert len(odometry) == odom_lines - scans_expected == meta["odometry"]
    assert meta["skipped_lines"] == 0 and meta["anchor_pose_mismatches"] == 0
    assert all("kept" in p["message"] for p in problems)
    assert all(s.reference_pose is not None for s in scans)
    assert all(o.reference_pose is None for o in odometry)
    assert meta["format"] == "carmen" and meta["compressed"] is True
    if name == "intel-corrected.log.gz":
        assert meta["kept_backsteps"] == {"FLASER": 4, "ODOM": 629}
        assert len(problems) == 633
    else:
        assert problems == []


def test_intel_kept_backward_steps_are_the_four_of_source_md():
    meta, problems, _ = _parsed("intel-corrected.log.gz")
    flaser = [p for p in problems if p["message"].startswith("FLASER")]
    assert [p["line"] for p in flaser] == [5647, 10805, 11190, 12936]
    assert flaser[0]["message"] == (
        "FLASER: field timestamp 940.54 is 0.114 s before the previous FLASER's 940.654; "
        "kept (within max_backstep_s=1.0)"
    )


def test_beam_angles_for_180_181_360_361_beams():
    cases = {
        "intel-corrected.log.gz": (180, -90.0, 89.0, 1.0),
        "freiburg-101-corrected.log.gz": (360, -90.0, 89.5, 0.5),
        "acapulco-corrected.log.gz": (181, -90.0, 90.0, 1.0),
        "csail-corrected.log.gz": (361, -90.0, 90.0, 0.5),
    }
    for name, (n, first, last, step) in cases.items():
        _, _, messages = _parsed(name)
        scan = next(m for m in messages if isinstance(m, LaserScan))
        deg = np.degrees(scan.angles)
        assert scan.n_beams == n
        assert deg[0] == pytest.approx(first) and deg[-1] == pytest.approx(last)
        assert np.diff(deg) == pytest.approx(np.full(n - 1, step))


def test_max_range_readings_are_no_return():
    for name, max_range in (("intel-corrected.log.gz", 81.83), ("csail-corrected.log.gz", 81.91)):
        meta, _, messages = _parsed(name)
        assert meta["max_range"] == pytest.approx(max_range)
        # SOURCE.md: about 2-3% of the beams in intel and csail
        assert 0.02 <= meta["no_return_fraction"] <= 0.03
        scans = [m for m in messages if isinstance(m, LaserScan)]
        assert all(s.range_max == pytest.approx(max_range) for s in scans)
        inf = sum(int(np.isinf(s.ranges).sum()) for s in scans)
        assert inf == meta["max_range_readings"]
        assert inf / sum(s.n_beams for s in scans) == pytest.approx(meta["no_return_fraction"])
    # by hand: the first intel FLASER line holding a max-range reading
    lines = _intel_lines()
    _, _, messages = _parsed("intel-corrected.log.gz")
    scans = [m for m in messages if isinstance(m, LaserScan)]
    flaser = [ln.split() for ln in lines if ln.startswith("FLASER")]
    k = next(i for i, tok in enumerate(flaser) if "81.83" in tok[2:182])
    raw = np.array(flaser[k][2:182], dtype=float)
    expected = np.where(raw >= 81.83 - 0.05, np.inf, raw)
    assert np.isinf(expected).any()
    assert np.array_equal(scans[k].ranges, expected)


def test_odometry_is_continuous_and_the_corrected_poses_differ_from_it():
    _, _, messages = _parsed("intel-corrected.log.gz")
    odometry = [m for m in messages if isinstance(m, Odometry)]
    poses = np.array([o.pose.as_array() for o in odometry])
    steps = np.diff(poses, axis=0)
    # the largest single step between two raw ODOM lines of intel is 0.22 m / 0.28 rad
    assert np.hypot(steps[:, 0], steps[:, 1]).max() < 0.3
    assert np.abs((steps[:, 2] + np.pi) % (2 * np.pi) - np.pi).max() < 0.35
    # before the first anchor the raw poses are the odometry: intel starts at (0, 0, 0)
    assert odometry[0].pose.as_tuple() == (0.0, 0.0, 0.0)
    # the corrected (reference) poses drift away from the odometry
    scans = [m for m in messages if isinstance(m, LaserScan)]
    at_scans = _odometry_at_scans(messages)
    gaps = [math.hypot(o.x - s.reference_pose.x, o.y - s.reference_pose.y) for o, s in zip(at_scans, scans)]
    assert max(gaps) > 1.0
    # the raw ODOM lines, without the re-anchoring, are not continuous: the stream differs
    lines = _intel_lines()
    raw, prev = [], ""
    for ln in lines:
        tok = ln.split()
        if tok[0] == "ODOM" and prev != "FLASER":
            raw.append([float(v) for v in tok[1:4]])
        prev = tok[0]
    assert len(raw) == len(odometry)
    assert np.abs(np.array(raw)[-1, :2] - poses[-1, :2]).max() > 0.5


def test_relative_motion_between_scans_is_the_odometry_measured_motion():
    lines = _intel_lines()
    # by hand from the file: anchor k (the ODOM line after FLASER k) and the last real ODOM
    # line before FLASER k+1
    anchors, last_before = [], []
    last_real, prev = None, ""
    for ln in lines:
        tok = ln.split()
        if tok[0] == "FLASER":
            last_before.append(last_real)
        elif tok[0] == "ODOM":
            pose = [float(v) for v in tok[1:4]]
            if prev == "FLASER":
                anchors.append(pose)
                last_real = None  # a new segment: only readings after the anchor count
            else:
                last_real = pose
        prev = tok[0]
    _, _, messages = _parsed("intel-corrected.log.gz")
    at_scans = _odometry_at_scans(messages)
    checked = 0
    for k in range(len(anchors) - 1):
        if last_before[k + 1] is None:  # no odometry between the two scans
            continue
        by_hand = _rel(anchors[k], last_before[k + 1])
        from_stream = at_scans[k + 1].relative_to(at_scans[k]).as_array()
        assert _close_pose(from_stream, by_hand, 1e-9), k
        checked += 1
    assert checked > 800


def test_clock_choice_per_log():
    meta, _, messages = _parsed("intel-corrected.log.gz")
    assert meta["clock"] == "timestamp"
    scans = [m for m in messages if isinstance(m, LaserScan)]
    assert scans[0].timestamp == 32.9068 and scans[1].timestamp == 35.1051
    assert meta["time_span_s"] == pytest.approx(2691.29975)
    for name in ("freiburg-campus-corrected.log.gz", "csail-corrected.log.gz"):
        meta, _, messages = _parsed(name)
        assert meta["clock"] == "synthetic" and meta["time_span_s"] is None
        assert [m.timestamp for m in messages] == list(map(float, range(len(messages))))


def test_params_go_into_meta():
    meta, _, _ = _parsed("freiburg-079-corrected.log.gz")
    assert meta["params"]["robot_frontlaser_offset"] == -0.04
    meta, _, _ = _parsed("intel-corrected.log.gz")
    assert meta["params"] == {"robot_frontlaser_offset": 0.0, "robot_rearlaser_offset": 0.0}


# --- malformed input: small logs made of real intel lines -------------------------------------
TINY_END = 235  # intel lines 1-235: five FLASER scans (175, 187, 199, 211, 223), each re-anchored


def _tiny(tmp_path, edits=(), name="tiny.log"):
    lines = _intel_lines()[:TINY_END]
    for line_no, edit in edits:
        lines[line_no - 1] = edit(lines[line_no - 1])
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _replace_field(index, value):
    def edit(line):
        tok = line.split()
        tok[index] = value
        return " ".join(tok)

    return edit


def _drop_last_range(line):
    tok = line.split()
    n = int(tok[1])
    return " ".join(tok[: 1 + n] + tok[2 + n :])


def _key(m):
    if isinstance(m, LaserScan):
        return ("scan", m.timestamp, m.reference_pose.as_tuple(), tuple(m.ranges))
    return ("odom", m.timestamp, m.pose.as_tuple())


MALFORMED = {
    "wrong count": (187, _drop_last_range, "FLASER: n=180 needs 191 fields, the line has 190"),
    "abc field": (192, _replace_field(3, "abc"), "ODOM: field theta is not a number: 'abc'"),
    "nan": (199, _replace_field(2 + 5, "nan"), "FLASER: field range[5] is NaN"),
    "negative range": (211, _replace_field(2 + 7, "-4.29"), "FLASER: field range[7] is negative: -4.29"),
    "flaser jumps back": (
        223, _replace_field(-3, "30.0"),
        "FLASER: field timestamp 30.0 is 8.441 s before the previous FLASER's 38.4407 "
        "(more than max_backstep_s=1.0)",
    ),
    "odom jumps back": (
        205, _replace_field(7, "20.0"),
        "ODOM: field timestamp 20.0 is 17.037 s before the previous ODOM's 37.0371 "
        "(more than max_backstep_s=1.0)",
    ),
    "forward spike": (
        211, _replace_field(-3, "4290000000.0"),
        "FLASER: field timestamp 4290000000.0 is out of sequence: after the previous FLASER's "
        "36.46, the next FLASER has 40.2196, 4289999959.780 s earlier (more than max_backstep_s=1.0)",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_line_is_reported_and_skipped(tmp_path, caplog, case):
    line_no, edit, message = MALFORMED[case]
    clean = read_carmen(_tiny(tmp_path, name="clean.log"), max_range=81.83)
    clean_msgs = list(clean)
    assert clean.meta["skipped_lines"] == 0 and clean.meta["scans"] == 5
    with caplog.at_level(logging.WARNING, logger="dashkb.perception.carmen"):
        bad = read_carmen(_tiny(tmp_path, [(line_no, edit)]), max_range=81.83)
    bad_msgs = list(bad)
    skipped = [p for p in bad.problems if "kept" not in p["message"]]
    assert skipped == [{"line": line_no, "message": message}]
    assert bad.meta["skipped_lines"] == 1
    assert any(f":{line_no}: {message}" in r.getMessage() for r in caplog.records)
    # exactly the message of the bad line is missing; everything before and after is intact,
    # the odometry included (the anchor after a skipped scan still re-anchors)
    original = _intel_lines()[line_no - 1].split()
    if original[0] == "FLASER":
        n = int(original[1])
        pose = Pose2D(*map(float, original[2 + n : 5 + n])).as_tuple()
        removed = [m for m in clean_msgs if isinstance(m, LaserScan) and m.reference_pose.as_tuple() == pose]
    else:
        removed = [m for m in clean_msgs if isinstance(m, Odometry) and m.timestamp == float(original[7])]
    assert len(removed) == 1
    assert [_key(m) for m in bad_msgs] == [_key(m) for m in clean_msgs if m is not removed[0]]


def test_skipped_anchor_line_keeps_the_odometry_exact(tmp_path):
    clean = list(read_carmen(_tiny(tmp_path, name="clean.log")))
    bad = read_carmen(_tiny(tmp_path, [(188, _replace_field(1, "abc"))]))
    assert [p for p in bad.problems if "kept" not in p["message"]] == [
        {"line": 188, "message": "ODOM: field x is not a number: 'abc'"}
    ]
    # the anchor's corrected pose comes from the scan line instead: nothing changes
    assert [_key(m) for m in bad] == [_key(m) for m in clean]


def test_segment_without_any_anchor_pose_is_joined_continuously(tmp_path):
    # FLASER 187 with an unreadable pose and its anchor line 188 malformed: C_k is unknown
    edits = [(187, _replace_field(-9, "abc")), (188, _replace_field(2, "nan"))]
    clean = read_carmen(_tiny(tmp_path, name="clean.log"))
    clean_odom = [m for m in clean if isinstance(m, Odometry)]
    bad = read_carmen(_tiny(tmp_path, edits))
    assert [p for p in bad.problems if "kept" not in p["message"]] == [
        {"line": 187, "message": "FLASER: field x is not a number: 'abc'"},
        {"line": 188, "message": "ODOM: field y is NaN"},
    ]
    assert bad.meta["segments_joined_without_anchor"] == 1
    odom = [m for m in list(bad) if isinstance(m, Odometry)]
    assert len(odom) == len(clean_odom)
    ts = [o.timestamp for o in odom]
    i_last, i_first = ts.index(35.1051), ts.index(35.0084)  # lines 186 and 190
    assert i_first == i_last + 1
    # joined at its first reading: no jump at all there ...
    assert odom[i_first].pose.as_tuple() == odom[i_last].pose.as_tuple()
    # ... and every step inside the segment is the odometry-measured one
    for i in range(i_first, ts.index(36.46)):
        a = odom[i + 1].pose.relative_to(odom[i].pose).as_array()
        b = clean_odom[i + 1].pose.relative_to(clean_odom[i].pose).as_array()
        assert _close_pose(a, b, 1e-9)


def test_strict_mode_raises_at_the_first_malformed_line(tmp_path):
    path = _tiny(tmp_path, [(211, _replace_field(2, "abc")), (199, _replace_field(-3, "3.0"))])
    with pytest.raises(MalformedLineError) as err:
        read_carmen(path, strict=True)
    message = (
        "FLASER: field timestamp 3.0 is 32.105 s before the previous FLASER's 35.1051 "
        "(more than max_backstep_s=1.0)"
    )
    assert str(err.value) == f"{path}:199: {message}"
    assert err.value.line == 199 and err.value.path == str(path)
    path = _tiny(tmp_path, [(192, _replace_field(3, "abc"))], name="one.log")
    with pytest.raises(MalformedLineError, match=r"one\.log:192: ODOM: field theta is not a number: 'abc'$"):
        read_carmen(path, strict=True)
    # the kept small steps back do not make a file malformed
    assert read_carmen(_tiny(tmp_path, name="clean.log"), strict=True).meta["skipped_lines"] == 0


# --- hand-written logs -------------------------------------------------------------------------
ROBOTLASER_LINE = (
    "ROBOTLASER1 0 -1.5707963267948966 3.141592653589793 0.7853981633974483 30.0 0.01 0 "
    "5 1.0 2.0 30.0 0.0 4.5 "
    "2 0.25 0.75 "
    "1.1 2.1 0.5 1.0 2.0 0.5 0.3 0.01 0.2 0.1 0.0 "
    "12.5 myhost 12.51"
)


def test_robotlaser1_line_with_known_angles(tmp_path):
    path = tmp_path / "rl.log"
    path.write_text("# robot laser\n" + ROBOTLASER_LINE + "\n")
    stream = read_carmen(path)
    assert stream.problems == []
    (scan,) = list(stream)
    assert stream.meta["laser_message"] == "ROBOTLASER1" and stream.meta["beams"] == 5
    assert np.degrees(scan.angles) == pytest.approx([-90, -45, 0, 45, 90])
    # 30.0 is its own maximum_range (no return), 0.0 is below the range minimum (no return)
    assert scan.ranges.tolist() == [1.0, 2.0, math.inf, math.inf, 4.5]
    assert scan.range_max == 30.0 and scan.range_min == CARMEN_RANGE_MIN
    assert scan.timestamp == 12.5
    assert scan.reference_pose.as_tuple() == Pose2D(1.0, 2.0, 0.5).as_tuple()
    # the laser sits at (1.1, 2.1) in the world: 0.1 m ahead-left of the robot, rotated by -0.5
    c, s = math.cos(-0.5), math.sin(-0.5)
    assert scan.sensor_offset.as_tuple() == pytest.approx((c * 0.1 - s * 0.1, s * 0.1 + c * 0.1, 0.0))
    # beam 0 (1.0 m at -90 deg from the laser heading 0.5 rad) ends at laser + 1.0 m along 0.5 - pi/2
    end = scan.end_points(scan.reference_pose)[0]
    assert end == pytest.approx([1.1 + math.cos(0.5 - math.pi / 2), 2.1 + math.sin(0.5 - math.pi / 2)])


def test_robotlaser1_wrong_count(tmp_path):
    path = tmp_path / "rl.log"
    path.write_text(ROBOTLASER_LINE.replace(" 2 0.25 0.75 ", " 3 0.25 0.75 ") + "\n")
    stream = read_carmen(path)
    assert stream.problems == [{
        "line": 1,
        "message": "ROBOTLASER1: num_readings=5 and num_remissions=3 needs 32 fields, the line has 31",
    }]
    assert list(stream) == []


def test_log_without_anchors_keeps_the_raw_odometry(tmp_path):
    path = tmp_path / "raw.log"
    path.write_text(
        "ODOM 0 0 0 0 0 0 1.0 h 1.0\n"
        "FLASER 2 1.5 8.0 0.1 0 0 0.1 0 0 1.1 h 1.1\n"
        "ODOM 0.2 0 0 0 0 0 1.2 h 1.2\n"
        "FOO 1 2 3\n"
        "NEFF 3\n"
        "ODOM 0.3 0.1 0.2 0 0 0 1.3 h 1.3\n"
    )
    stream = read_carmen(path)
    assert stream.meta["anchored"] is False and stream.meta["anchors"] == 0
    assert stream.meta["unknown_messages"] == {"FOO": 1}
    msgs = list(stream)
    assert [type(m).__name__ for m in msgs] == ["Odometry", "LaserScan", "Odometry", "Odometry"]
    assert [m.pose.as_tuple() for m in msgs if isinstance(m, Odometry)] == [
        (0.0, 0.0, 0.0), (0.2, 0.0, 0.0), (0.3, 0.1, 0.2)
    ]
    # a line of no CARMEN message is counted and reported, never dropped silently
    assert stream.problems == [{"line": 4, "message": "not a CARMEN message: the line starts with 'FOO'"}]


def test_odometry_after_a_first_anchor_starts_at_the_corrected_pose(tmp_path):
    # the log opens with a scan: O_0 = C_0, then O = C_0 (+) (C_0^-1 (+) R) = R
    path = tmp_path / "a.log"
    path.write_text(
        "FLASER 2 1.5 8.0 1 2 0.5 1 2 0.5 1.0 h 1.0\n"
        "ODOM 1 2 0.5 0 0 0 0 h 0\n"
        "ODOM 1.1 2.0 0.5 0 0 0 1.2 h 1.2\n"
        "FLASER 2 1.5 8.0 1.2 2.1 0.4 1.2 2.1 0.4 1.3 h 1.3\n"
        "ODOM 1.2 2.1 0.4 0 0 0 0 h 0\n"
        "ODOM 1.3 2.1 0.4 0 0 0 1.4 h 1.4\n"
    )
    stream = read_carmen(path)
    assert stream.meta["anchored"] and stream.meta["anchors"] == 2
    odom = [m for m in stream if isinstance(m, Odometry)]
    assert odom[0].pose.as_tuple() == Pose2D(1.1, 2.0, 0.5).as_tuple()
    # second segment: O_1 (+) (C_1^-1 (+) R), by hand with matrices
    expected = _vec(_mat(1.1, 2.0, 0.5) @ np.linalg.inv(_mat(1.2, 2.1, 0.4)) @ _mat(1.3, 2.1, 0.4))
    assert _close_pose(odom[1].pose.as_array(), expected, 1e-12)


def test_a_kind_without_clock_holds_the_latest_clocked_timestamp(tmp_path):
    # the ODOM lines all say 0 (no clock), the FLASER lines have one
    path = tmp_path / "mixed.log"
    path.write_text(
        "ODOM 0 0 0 0 0 0 0 h 0\n"
        "FLASER 2 1.5 8.0 0 0 0 0 0 0 5.0 h 5.0\n"
        "ODOM 0.1 0 0 0 0 0 0 h 0\n"
        "ODOM 0.2 0 0 0 0 0 0 h 0\n"
        "RLASER 3 1 2 3 0 0 0 0 0 0 5.1 h 5.1\n"
        "FLASER 2 1.5 8.0 0.2 0 0 0.2 0 0 6.0 h 6.0\n"
        "ODOM 0.3 0 0 0 0 0 0 h 0\n"
    )
    stream = read_carmen(path)
    assert stream.meta["clock"] == "mixed"
    assert stream.meta["clock_fields"] == {"FLASER": "timestamp", "ODOM": None}
    assert stream.meta["rear_laser"] == {"scans": 1, "beams": [3]}
    assert [m.timestamp for m in stream] == [5.0, 5.0, 5.0, 5.0, 6.0, 6.0]


def test_bad_arguments(tmp_path):
    path = tmp_path / "a.log"
    path.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n")
    with pytest.raises(InvalidInputError, match="max_backstep_s must be a finite number >= 0, got -1"):
        read_carmen(path, max_backstep_s=-1)
    with pytest.raises(InvalidInputError, match="max_range must be finite"):
        read_carmen(path, max_range=0.01)


def test_gzip_is_told_by_magic_bytes_not_by_suffix(tmp_path):
    text = "ODOM 0 0 0 0 0 0 1.0 h 1.0\nFLASER 2 1.5 8.0 0 0 0 0 0 0 1.1 h 1.1\n"
    plain_named_gz = tmp_path / "plain.log.gz"
    plain_named_gz.write_text(text)
    gz_named_log = tmp_path / "packed.log"
    gz_named_log.write_bytes(gzip.compress(text.encode()))
    a, b = read_carmen(plain_named_gz), read_carmen(gz_named_log)
    assert a.meta["compressed"] is False and b.meta["compressed"] is True
    assert [_key(m) for m in a] == [_key(m) for m in b]
    assert b.source == str(gz_named_log)


def test_missing_empty_and_foreign_files(tmp_path):
    missing = tmp_path / "nope.log"
    with pytest.raises(FileFormatError, match="nope.log: no such file"):
        read_carmen(missing)
    empty = tmp_path / "empty.log"
    empty.write_text("\n  \n")
    with pytest.raises(FileFormatError, match="empty.log: is empty, not a CARMEN log"):
        read_carmen(empty)
    foreign = tmp_path / "notes.txt"
    foreign.write_text("hello world\nthis is not a log\n")
    with pytest.raises(FileFormatError, match=r"notes.txt: is not a CARMEN log: none of its 2 lines"):
        read_carmen(foreign)
    binary = tmp_path / "img.log"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(FileFormatError, match="is binary"):
        read_carmen(binary)
    broken = tmp_path / "broken.log.gz"
    broken.write_bytes(b"\x1f\x8b\x08\x00garbage")
    with pytest.raises(FileFormatError, match="damaged gzip"):
        read_carmen(broken)
