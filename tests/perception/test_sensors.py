import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream, beam_angles_carmen, wrap_angle


def test_pose_compose_inverse_roundtrip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        a = Pose2D(*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi))
        b = Pose2D(*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi))
        c = a.compose(b)
        back = c.relative_to(a)
        assert back.x == pytest.approx(b.x, abs=1e-9)
        assert back.y == pytest.approx(b.y, abs=1e-9)
        assert wrap_angle(back.theta - b.theta) == pytest.approx(0.0, abs=1e-9)
        ident = a.compose(a.inverse())
        assert ident.as_tuple() == pytest.approx((0, 0, 0), abs=1e-9)


def test_pose_compose_known_value():
    # robot at (1, 2) facing +y; a point 1 m ahead is at (1, 3)
    p = Pose2D(1, 2, math.pi / 2).compose(Pose2D(1, 0, 0))
    assert (p.x, p.y) == pytest.approx((1, 3))
    assert p.theta == pytest.approx(math.pi / 2)


def test_pose_rejects_nan():
    with pytest.raises(InvalidInputError, match="Pose2D.x must be finite"):
        Pose2D(float("nan"), 0, 0)


def test_wrap_angle_range():
    x = np.linspace(-20, 20, 1001)
    w = wrap_angle(x)
    assert np.all(w > -math.pi - 1e-12) and np.all(w <= math.pi + 1e-12)
    assert np.allclose(np.cos(w), np.cos(x)) and np.allclose(np.sin(w), np.sin(x))
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_laser_scan_no_return_is_explicit():
    angles = np.array([-0.5, 0.0, 0.5])
    s = LaserScan.from_readings(1.0, [2.0, 81.9, 0.001], angles, 0.01, 81.91)
    assert s.ranges[0] == 2.0
    assert np.isinf(s.ranges[1]) and np.isinf(s.ranges[2])
    assert s.hit_mask.tolist() == [True, False, False]
    assert not s.ranges.flags.writeable
    pts = s.end_points(Pose2D(1, 1, math.pi / 2))
    # beam at -0.5 rad relative to a robot facing +y
    assert pts[0] == pytest.approx([1 + 2 * math.cos(math.pi / 2 - 0.5), 1 + 2 * math.sin(math.pi / 2 - 0.5)])


@pytest.mark.parametrize(
    "ranges, angles, rmin, rmax, message",
    [
        ([1.0, 2.0], [0.0], 0.0, 10.0, "ranges has shape"),
        ([1.0, float("nan")], [0.0, 0.1], 0.0, 10.0, "NaN"),
        ([1.0, -1.0], [0.0, 0.1], 0.0, 10.0, ">= 0"),
        ([1.0, 2.0], [0.0, 0.1], 5.0, 1.0, "range_min < range_max"),
    ],
)
def test_laser_scan_validation(ranges, angles, rmin, rmax, message):
    with pytest.raises(InvalidInputError, match=message):
        LaserScan(0.0, np.array(ranges), np.array(angles), rmin, rmax)


@pytest.mark.parametrize("n, first, last", [(180, -90.0, 89.0), (360, -90.0, 89.5), (181, -90.0, 90.0), (361, -90.0, 90.0)])
def test_carmen_beam_conventions(n, first, last):
    a = np.degrees(beam_angles_carmen(n))
    assert a[0] == pytest.approx(first) and a[-1] == pytest.approx(last)
    assert np.allclose(np.diff(a), np.diff(a)[0])


def test_stream_filters_and_carries_problems():
    msgs = [Odometry(0.0, Pose2D(0, 0, 0)), LaserScan(0.1, [1.0, 2.0], [0.0, 0.1], 0.0, 10.0), Odometry(0.2, Pose2D(1, 0, 0))]
    s = SensorStream(msgs, source="t", problems=[{"line": 3, "message": "x"}])
    assert len(list(SensorStream(msgs).scans())) == 1
    assert len(list(SensorStream(msgs).odometry())) == 2
    assert s.problems == [{"line": 3, "message": "x"}]
    assert [type(m).__name__ for m in s] == ["Odometry", "LaserScan", "Odometry"]
