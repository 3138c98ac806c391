"""Correlative scan matching: the branch-and-bound search equals brute force, and on real
Intel scans it recovers known offsets up to the window (0.5 m, 45 deg)."""

import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.io import default_data_dir
from dashkb.perception.scan_matching import (
    KARTO_PENALTY,
    correlative_match,
    correlative_table,
    correlative_table_from_grid,
    default_angular_step,
    deviation_penalty,
    match_score,
    scan_points,
)
from dashkb.perception.sensors import LaserScan, Pose2D

INTEL = default_data_dir() / "carmen-radish-corrected" / "intel-corrected.log.gz"


@pytest.fixture(scope="module")
def intel_scans():
    if not INTEL.is_file():
        pytest.skip(f"{INTEL} absent")
    from dashkb.perception.carmen import read_carmen

    out = []
    for m in read_carmen(INTEL):
        if isinstance(m, LaserScan):
            out.append(m)
            if len(out) >= 140:
                break
    return out


def _map_of(scans, skip):
    pts = [s.reference_pose.transform_points(scan_points(s, max_range=30.0))
           for i, s in enumerate(scans) if i != skip]
    return np.vstack(pts)


def _brute_force(table, pts, centre, nt, na, dth, penalty=None):
    """Every (dx, dy, dtheta) of the grid scored directly (times the deviation penalty)."""
    res = table.resolution
    ox, oy = table.origin
    h, w = table.values.shape
    best = (-1.0, None)
    for a in range(-na, na + 1):
        th = centre[2] + a * dth
        c, s = math.cos(th), math.sin(th)
        wx = centre[0] + c * pts[:, 0] - s * pts[:, 1]
        wy = centre[1] + s * pts[:, 0] + c * pts[:, 1]
        qc = np.floor((wx - ox) / res).astype(int)
        qr = np.floor((wy - oy) / res).astype(int)
        for dy in range(-nt, nt + 1):
            for dx in range(-nt, nt + 1):
                cc, rr = qc + dx, qr + dy
                ok = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
                score = float(table.values[rr[ok], cc[ok]].astype(np.float64).sum())
                if penalty is not None:
                    score *= deviation_penalty((centre[0] + dx * res, centre[1] + dy * res, th), centre, penalty)
                if score > best[0] + 1e-9:
                    best = (score, (dx, dy, a))
    return best


def test_branch_and_bound_equals_brute_force(intel_scans):
    scans = intel_scans[40:60]
    table = correlative_table(_map_of(scans, 10), 0.05)
    pts = scan_points(scans[10], max_range=30.0, min_spacing=0.2)
    ref = scans[10].reference_pose
    rng = np.random.default_rng(3)
    dth = math.radians(1.0)
    for _ in range(3):
        centre = (ref.x + rng.uniform(-0.3, 0.3), ref.y + rng.uniform(-0.3, 0.3),
                  ref.theta + rng.uniform(-0.1, 0.1))
        m = correlative_match(table, pts, centre, 0.4, math.radians(8), angular_step=dth, refine=False)
        score, (dx, dy, a) = _brute_force(table, pts, centre, 8, 8, dth)
        assert m.score * len(pts) == pytest.approx(score, rel=1e-5)
        assert (m.x, m.y, m.theta) == pytest.approx((centre[0] + dx * 0.05, centre[1] + dy * 0.05,
                                                     centre[2] + a * dth), abs=1e-9)


def test_penalised_search_equals_brute_force_of_score_times_penalty(intel_scans):
    assert deviation_penalty((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == 1.0
    # Karto's floors: far away in both, the factor is 0.5 * 0.9
    assert deviation_penalty((3.0, 0.0, 2.0), (0.0, 0.0, 0.0)) == pytest.approx(0.45)
    gd, ga, md, ma = KARTO_PENALTY
    assert deviation_penalty((0.3, 0.4, 0.1), (0.0, 0.0, 2 * math.pi)) == pytest.approx(
        (1 - gd * 0.25) * (1 - ga * 0.01))
    scans = intel_scans[40:60]
    table = correlative_table(_map_of(scans, 10), 0.05)
    pts = scan_points(scans[10], max_range=30.0, min_spacing=0.2)
    ref = scans[10].reference_pose
    dth = math.radians(1.0)
    # a strong penalty (a 0.3 m deviation halves the score) against an offset of 0.25 m
    strong = (1 / 0.18, 1 / 0.03, 0.2, 0.5)
    for pen in (KARTO_PENALTY, strong):
        centre = (ref.x + 0.25, ref.y - 0.1, ref.theta + 0.05)
        m = correlative_match(table, pts, centre, 0.4, math.radians(8), angular_step=dth, refine=False, penalty=pen)
        merit, (dx, dy, a) = _brute_force(table, pts, centre, 8, 8, dth, penalty=pen)
        assert (m.x, m.y, m.theta) == pytest.approx((centre[0] + dx * 0.05, centre[1] + dy * 0.05,
                                                     centre[2] + a * dth), abs=1e-9)
        # the returned score is the match's own, without the penalty
        assert m.score * len(pts) * deviation_penalty(m, centre, pen) == pytest.approx(merit, rel=1e-5)
    # the strong penalty keeps the match nearer the centre than the plain search
    plain = correlative_match(table, pts, centre, 0.4, math.radians(8), angular_step=dth, refine=False)
    assert math.hypot(m.x - centre[0], m.y - centre[1]) < math.hypot(plain.x - centre[0], plain.y - centre[1])


def test_recovers_known_offsets_up_to_the_window_on_real_scans(intel_scans):
    window_m, window_rad = 0.5, math.radians(45.0)
    rng = np.random.default_rng(0)
    offsets = [(0.5, 0.5, window_rad), (-0.5, -0.5, -window_rad), (0.5, -0.5, 0.0), (0.0, 0.0, -window_rad)]
    offsets += [tuple(rng.uniform(-1, 1, 3) * (window_m, window_m, window_rad)) for _ in range(4)]
    for k in (30, 75, 120):
        scans = intel_scans[k - 8:k + 8]
        table = correlative_table(_map_of(scans, 8), 0.05)
        pts = scan_points(intel_scans[k], max_range=30.0, min_spacing=0.1)
        ref = intel_scans[k].reference_pose
        for ox, oy, oth in offsets:
            # the window is centred on the truth moved by the offset: the truth lies inside it
            centre = (ref.x - ox, ref.y - oy, ref.theta - oth)
            m = correlative_match(table, pts, centre, window_m, window_rad)
            err = math.hypot(m.x - ref.x, m.y - ref.y)
            assert err < 0.06, (k, ox, oy, oth, err)
            assert abs(math.degrees(m.theta - ref.theta)) < 1.0, (k, ox, oy, oth)
            assert m.score > 0.8


def test_table_values_and_scores():
    table = correlative_table(np.array([[0.0, 0.0]]), 0.1, sigma=0.1)
    r, c = np.unravel_index(np.argmax(table.values), table.values.shape)
    centre = (table.origin[0] + (c + 0.5) * 0.1, table.origin[1] + (r + 0.5) * 0.1)
    d2 = centre[0] ** 2 + centre[1] ** 2
    assert table.values.max() == pytest.approx(math.exp(-d2 / (2 * 0.01)), rel=1e-5)
    # the bound table bounds every fine cell of its block and the block's neighbours
    b = table.block
    for (rr, cc), v in np.ndenumerate(table.values):
        assert table.bound[rr // b, cc // b] >= v
    assert match_score(table, np.array([[0.0, 0.0]]), (0.0, 0.0, 0.0)) > 0.5
    assert match_score(table, np.array([[0.0, 0.0]]), (5.0, 0.0, 0.0)) == 0.0
    with pytest.raises(InvalidInputError, match="resolution"):
        correlative_table(np.zeros((1, 2)), 0.0)
    with pytest.raises(InvalidInputError, match="windows"):
        correlative_match(table, np.zeros((1, 2)), (0, 0, 0), -1.0, 0.1)


def test_table_from_grid_and_angular_step():
    from dashkb.perception.occupancy import empty_log_odds_grid, integrate_scan

    scan = LaserScan(0.0, np.full(180, 3.0), np.radians(np.arange(-90, 90)), 0.0, 10.0)
    grid = integrate_scan(empty_log_odds_grid(0.05), Pose2D(0, 0, 0), scan)
    table = correlative_table_from_grid(grid)
    pts = scan_points(scan)
    m = correlative_match(table, pts, (0.2, -0.15, 0.1), 0.3, 0.2)
    assert math.hypot(m.x, m.y) < 0.03 and abs(m.theta) < math.radians(1.0)
    # 3 m: one cell (0.05 m) of arc is about 0.95 deg
    assert math.degrees(default_angular_step(pts, 0.05)) == pytest.approx(math.degrees(0.05 / 3.0), rel=1e-3)
