"""Odometry diagnosis on edited copies of a real log (ACES): no odometry, too few readings, a
gap cut into it, with the exact problem text; the online monitor; `dashkb info` lists them."""

import gzip
import json
import math

import numpy as np
import pytest

from dashkb.perception.diagnosis import OdometryMonitor, diagnose_odometry
from dashkb.perception.io import default_data_dir
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream

ACES = default_data_dir() / "carmen-radish-corrected" / "aces-corrected.log.gz"


@pytest.fixture(scope="module")
def aces_lines():
    if not ACES.is_file():
        pytest.skip(f"{ACES} absent")
    with gzip.open(ACES, "rt") as f:
        return f.read().splitlines()


def _anchor_flags(lines):
    """True for the ODOM line directly after a scan line (the log's re-anchoring lines)."""
    flags = [False] * len(lines)
    for i in range(1, len(lines)):
        if lines[i].startswith("ODOM") and lines[i - 1].startswith("FLASER"):
            flags[i] = True
    return flags


def _write(tmp_path, name, lines):
    p = tmp_path / name
    with gzip.open(p, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return p


def _read(path):
    from dashkb.perception.carmen import read_carmen

    return read_carmen(path)


def test_no_odometry_and_too_few_readings(tmp_path, aces_lines):
    scans = sum(1 for s in aces_lines if s.startswith("FLASER"))
    assert scans == 440
    none = _write(tmp_path, "none.log.gz", [s for s in aces_lines if not s.startswith("ODOM")])
    assert diagnose_odometry(_read(none)) == [{
        "line": None, "time": None,
        "message": "no odometry: 0 readings for 440 scans; the map is built from the scans alone"}]
    anchors = _anchor_flags(aces_lines)
    kept, real = [], 0
    for s, a in zip(aces_lines, anchors):
        if s.startswith("ODOM") and not a:
            real += 1
            if real > 150:
                continue
        kept.append(s)
    few = diagnose_odometry(_read(_write(tmp_path, "few.log.gz", kept)))
    assert few[0] == {"line": None, "time": None,
                      "message": "too few odometry readings: 150 for 440 scans (0.34 per scan); "
                                 "most scans are placed from the scans alone"}


def test_a_gap_cut_into_a_real_log_is_reported_exactly(tmp_path, aces_lines):
    base = diagnose_odometry(_read(ACES))
    anchors = _anchor_flags(aces_lines)

    def odom_time(s):
        return float(s.split()[7])

    # cut the real readings of 453.9-457.5 s (the anchors stay: they are not odometry)
    kept = [s for s, a in zip(aces_lines, anchors)
            if not (s.startswith("ODOM") and not a and 453.9 < odom_time(s) < 457.5)]
    path = _write(tmp_path, "gap.log.gz", kept)
    # the expected figures, from the edited text itself
    times, scans_seen, before = [], 0, []
    for s, a in zip(kept, _anchor_flags(kept)):
        if s.startswith("FLASER"):
            scans_seen += 1
        elif s.startswith("ODOM") and not a:
            times.append(odom_time(s))
            before.append(scans_seen)
    i = times.index(453.75)
    assert times[i + 1] == 457.58
    dt = np.diff(times)
    thr = max(1.0, 10.0 * float(np.median(dt[dt > 0])))
    first, n = before[i], before[i + 1] - before[i]
    odo = {m.timestamp: m.pose for m in _read(path) if isinstance(m, Odometry)}
    a, b = odo[453.75], odo[457.58]
    moved = math.hypot(b.x - a.x, b.y - a.y)
    turned = math.degrees(abs(math.remainder(b.theta - a.theta, 2 * math.pi)))
    expected = {"line": None, "time": 453.75,
                "message": f"odometry gap: no reading for 3.83 s (threshold {thr:.2f} s) over {n} scans "
                           f"(scans {first}-{first + n - 1}); the odometry moved {moved:.2f} m and "
                           f"turned {turned:.1f} deg across it"}
    assert n == 2
    problems = diagnose_odometry(_read(path))
    assert expected in problems
    assert len(problems) == len(base) + 1


def test_jump_and_monitor():
    odo = [Odometry(0.1 * i, Pose2D(0.01 * i, 0.0, 0.0)) for i in range(100)]
    odo.append(Odometry(10.0, Pose2D(5.0, 0.0, 0.0)))  # 4 m in 0.1 s
    scans = [LaserScan(0.1 * i + 0.05, [1.0], [0.0], 0.0, 5.0) for i in range(100)]
    msgs = sorted(odo + scans, key=lambda m: m.timestamp)
    problems = diagnose_odometry(SensorStream(msgs))
    assert [p["message"] for p in problems] == [
        "odometry jump: 4.01 m and 0.0 deg between two readings 0.10 s apart (limits 0.50 m, 30.0 deg)"]
    assert problems[0]["time"] == pytest.approx(9.9)
    # online: fresh odometry is ok, a scan 2 s after the last reading is stale, and so is
    # the first scan after the reading that ends the gap
    mon = OdometryMonitor()
    status = []
    for m in msgs[:40]:
        mon.add(m)
        if isinstance(m, LaserScan):
            status.append(mon.status(m))
    assert set(status) == {"ok"}
    late = LaserScan(msgs[39].timestamp + 2.0, [1.0], [0.0], 0.0, 5.0)
    mon.add(late)
    assert mon.status(late) == "stale"
    mon.add(Odometry(late.timestamp + 0.05, Pose2D(1.0, 0.0, 0.0)))
    nxt = LaserScan(late.timestamp + 0.1, [1.0], [0.0], 0.0, 5.0)
    mon.add(nxt)
    assert mon.status(nxt) == "stale"
    mon.consumed()
    assert mon.status(nxt) == "ok"
    blind = OdometryMonitor()
    blind.add(nxt)
    assert blind.status(nxt) == "none"


def test_info_lists_the_diagnosis(tmp_path, aces_lines, capsys):
    from dashkb.cli import main

    none = _write(tmp_path, "none.log.gz", [s for s in aces_lines if not s.startswith("ODOM")])
    out = tmp_path / "info.json"
    assert main(["info", str(none), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "no odometry: 0 readings for 440 scans" in text
    js = json.loads(out.read_text())
    assert {"line": None, "time": None,
            "message": "no odometry: 0 readings for 440 scans; the map is built from the scans alone"} in js["problems"]
