"""Geometric scan features (Mozos et al.) against hand-computed values on simple shapes."""

import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.tbox.features import (FEATURE_NAMES, N_BEAMS, beam_angles, beams_from_map, feature_names,
                                  geometric_features, hu_moments, polygon_moments)


def feats(ranges, angles=None, **kw) -> dict:
    a = beam_angles(len(ranges)) if angles is None else angles
    return dict(zip(feature_names(kw.get("gap_thresholds", (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)),
                                  kw.get("relative_gap_thresholds", (0.5, 0.75, 0.9))),
                    geometric_features(ranges, a, **kw)))


def test_names_are_unique_and_match_the_vector():
    assert len(set(FEATURE_NAMES)) == len(FEATURE_NAMES)
    v = geometric_features(np.linspace(1, 2, N_BEAMS), beam_angles())
    assert v.shape == (len(FEATURE_NAMES),) and np.isfinite(v).all()


def test_circle_of_beams():
    n, r = 362, 2.0
    f = feats(np.full(n, r))
    # the polygon is the regular 362-gon inscribed in the circle
    assert f["area"] == pytest.approx(0.5 * n * r * r * math.sin(2 * math.pi / n), rel=1e-12)
    assert f["area"] == pytest.approx(math.pi * r * r, rel=1e-4)
    assert f["perimeter"] == pytest.approx(2 * n * r * math.sin(math.pi / n), rel=1e-12)
    assert f["perimeter"] == pytest.approx(2 * math.pi * r, rel=1e-4)
    assert f["form_factor"] == pytest.approx(1.0, abs=1e-4)
    assert f["compactness"] == pytest.approx(1.0, abs=1e-4)
    assert f["eccentricity"] == pytest.approx(0.0, abs=1e-12)
    assert f["area_over_perimeter"] == pytest.approx(r / 2, rel=1e-4)
    for k in ("beam_std", "diff_mean", "diff_std", "norm_beam_std", "ratio_std", "kurtosis",
              "centroid_dist_std", "minima_distance", "minima_angle"):
        assert f[k] == pytest.approx(0.0, abs=1e-9), k
    assert f["beam_mean"] == pytest.approx(r) and f["ratio_mean"] == pytest.approx(1.0)
    assert f["centroid_dist_mean"] == pytest.approx(r, abs=1e-9)
    assert f["ellipse_major"] == pytest.approx(r, rel=1e-4) and f["ellipse_minor"] == pytest.approx(r, rel=1e-4)
    assert f["ellipse_axis_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert f["hu_1"] == pytest.approx(1 / (2 * math.pi), rel=1e-4)
    assert all(abs(f[f"hu_{k}"]) < 1e-9 for k in range(2, 8))
    # the cut at 3 m does not touch a 2 m circle; a 4 m one is cut to a 3 m one
    assert f["beam_mean_cut"] == pytest.approx(2.0)
    assert feats(np.full(n, 4.0))["beam_mean_cut"] == pytest.approx(3.0)
    assert sum(f[k] for k in f if k.startswith("gaps_") or k.startswith("relative_gaps_")) == 0


def test_no_return_counts_as_max_range():
    r = np.full(362, np.inf)
    f = feats(r, max_range=3.0)
    assert f["beam_mean"] == 3.0 and f["area"] == pytest.approx(math.pi * 9, rel=1e-4)


def test_gap_counts_on_a_synthetic_pattern():
    # 1 m x 100, 3 m x 100, 1.2 m x 162: circular jumps 2.0 (1->3), 1.8 (3->1.2), 0.2 (1.2->1)
    r = np.r_[np.full(100, 1.0), np.full(100, 3.0), np.full(162, 1.2)]
    f = feats(r, gap_thresholds=(0.1, 0.5, 1.9, 2.5), relative_gap_thresholds=(0.35, 0.5, 0.9))
    assert [f["gaps_0.1"], f["gaps_0.5"], f["gaps_1.9"], f["gaps_2.5"]] == [3, 2, 1, 0]
    # neighbour ratios at the jumps: 1/3, 0.4, 1/1.2
    assert [f["relative_gaps_0.35"], f["relative_gaps_0.5"], f["relative_gaps_0.9"]] == [1, 2, 3]
    assert f["diff_mean"] == pytest.approx((2.0 + 1.8 + 0.2) / 362)
    d = np.zeros(362); d[[99, 199, 361]] = [2.0, 1.8, 0.2]
    assert f["diff_std"] == pytest.approx(d.std())
    # with the cut at 3 m nothing changes; kurtosis by its definition
    c = r - r.mean()
    assert f["kurtosis"] == pytest.approx((c ** 4).mean() / (c ** 2).mean() ** 2 - 3)
    assert f["norm_beam_std"] == pytest.approx((r / 3.0).std())


def test_two_minima_of_an_elongated_shape():
    a = beam_angles(360)
    theta0 = math.radians(30)
    r = 2.0 - np.cos(2 * (a - theta0))  # minima of 1 m at 30 and 210 degrees
    f = feats(r, a)
    assert f["minima_distance"] == pytest.approx(2.0, abs=1e-9)
    assert f["minima_angle"] == pytest.approx(math.pi, abs=1e-9)
    # a third, shallower minimum does not displace the two deepest
    r3 = np.r_[np.full(120, 2.0), np.full(120, 2.0), np.full(120, 2.0)]
    r3[[30, 150, 270]] = [0.5, 1.5, 0.8]
    g = feats(r3, a)
    p = lambda i: r3[i] * np.array([math.cos(a[i]), math.sin(a[i])])
    assert g["minima_distance"] == pytest.approx(float(np.linalg.norm(p(30) - p(270))))
    assert g["minima_angle"] == pytest.approx(math.radians(120), abs=1e-9)
    # a dent smaller than the prominence is not a minimum
    assert feats(np.r_[np.full(181, 2.0), np.full(181, 1.95)])["minima_distance"] == 0.0


def test_polygon_moments_of_a_rectangle_and_a_triangle():
    m = polygon_moments([[1, 1], [1, 3], [4, 3], [4, 1]])  # clockwise 3 x 2 rectangle
    assert (m["m00"], m["cx"], m["cy"]) == (6.0, 2.5, 2.0)
    assert m["mu20"] == pytest.approx(3 ** 3 * 2 / 12) and m["mu02"] == pytest.approx(3 * 2 ** 3 / 12)
    assert abs(m["mu11"]) < 1e-12 and all(abs(m[k]) < 1e-12 for k in ("mu30", "mu21", "mu12", "mu03"))
    # a right triangle against a fine numerical integration over its area
    tri = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    t = polygon_moments(tri)
    h = 1e-3
    xs, ys = np.meshgrid(np.arange(h / 2, 2, h), np.arange(h / 2, 1, h))
    inside = xs / 2 + ys < 1
    x, y = xs[inside] - t["cx"], ys[inside] - t["cy"]
    assert t["m00"] == pytest.approx(1.0)
    for key, v in (("mu20", x * x), ("mu11", x * y), ("mu02", y * y), ("mu30", x ** 3),
                   ("mu21", x * x * y), ("mu12", x * y * y), ("mu03", y ** 3)):
        assert t[key] == pytest.approx(float(v.sum() * h * h), abs=2e-3), key
    # Hu invariants do not change under rotation, translation and scaling
    rot = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    moved = (tri @ rot.T) * 3.0 + [5.0, -2.0]
    assert np.allclose(hu_moments(polygon_moments(moved)), hu_moments(t), rtol=1e-9, atol=1e-14)


def test_square_room_through_the_ray_caster():
    res, side = 0.02, 200  # a 4 m x 4 m room of free cells with a one-cell wall around it
    cells = np.full((side + 2, side + 2), OCCUPIED, np.uint8)
    cells[1:-1, 1:-1] = 0
    m = OccupancyMap(cells, res)
    centre = (res * (1 + side / 2), res * (1 + side / 2))
    ranges, angles = beams_from_map(m, centre, max_range=10.0)
    assert ranges.shape == (362,) and np.isfinite(ranges).all()
    assert np.allclose(ranges, 2.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles))), atol=1e-9)
    f = dict(zip(FEATURE_NAMES, geometric_features(ranges, angles, max_range=10.0)))
    # the polygon's vertices lie on the walls; only the corners are cut, between two beams: the
    # cut's legs a, b sum to at most 2 sqrt(2) m x (360 / 362) degrees / cos(45 deg) = 0.0695 m,
    # so each corner loses at most (a + b)^2 / 8 of area and (a + b)(1 - 1 / sqrt(2)) of perimeter
    s = 2 * math.sqrt(2) * (2 * math.pi / 362) / math.cos(math.pi / 4)
    assert 16.0 - 4 * s * s / 8 <= f["area"] <= 16.0
    assert 16.0 - 4 * s * (1 - 1 / math.sqrt(2)) <= f["perimeter"] <= 16.0
    assert f["compactness"] == pytest.approx(3 / math.pi, rel=2e-3)
    assert f["eccentricity"] == pytest.approx(0.0, abs=1e-4)
    assert f["form_factor"] == pytest.approx(math.pi / 4, rel=1e-2)
    assert f["beam_mean"] == pytest.approx(2.0 * 4 / (2 * math.pi) * math.log(1 + math.sqrt(2)) * 2, rel=2e-3)
    # the four wall midpoints are the minima; beams hit the east and west midpoints exactly
    # (at 0 and -180 degrees), the north and south ones half a beam step off: the deepest two
    # are opposite
    assert f["minima_angle"] == pytest.approx(math.pi, abs=1e-9)
    assert f["minima_distance"] == pytest.approx(4.0, abs=1e-9)
    # several positions at once, and an unknown wall blocks like an occupied one
    cells2 = cells.copy()
    cells2[0, :] = UNKNOWN
    r2, _ = beams_from_map(OccupancyMap(cells2, res), [centre, centre], max_range=10.0)
    assert r2.shape == (2, 362) and np.allclose(r2[0], ranges) and np.allclose(r2[1], ranges)
    # max range: beams beyond it have no return
    r3, _ = beams_from_map(m, centre, max_range=1.0)
    assert np.isinf(r3).all()


def test_input_errors():
    with pytest.raises(InvalidInputError, match="same shape"):
        geometric_features(np.ones(10), beam_angles(11))
    with pytest.raises(InvalidInputError, match=">= 0"):
        geometric_features(-np.ones(10), beam_angles(10))
    with pytest.raises(InvalidInputError, match="shape"):
        beams_from_map(OccupancyMap(np.zeros((5, 5), np.uint8), 0.1), [[1, 2, 3]])
    with pytest.raises(InvalidInputError, match="OccupancyMap"):
        beams_from_map(np.zeros((5, 5)), (0.1, 0.1))


def test_features_of_real_cold_places(cold_root):
    from dashkb.tbox.dataset import build_cold_place_dataset
    from dashkb.tbox.features import features_from_dataset

    ds = build_cold_place_dataset(cold_root, "Stockholm", sequences=["floor5_cloudy_a1"], max_places_per_sequence=6)
    ranges, f = features_from_dataset(ds, cold_root)
    assert ranges.shape == (6, N_BEAMS) and f.shape == (6, len(FEATURE_NAMES))
    assert np.isfinite(f).all()
    # the nodes stand on free pixels: every beam travels some way; no beam returns beyond 5.1 m
    finite = np.isfinite(ranges)
    assert (ranges > 0.0).all() and (ranges[finite] <= 5.1).all()
    names = list(FEATURE_NAMES)
    assert (f[:, names.index("area")] > 0.5).all()  # a place has some floor space around it
    assert (f[:, names.index("form_factor")] <= 1.0 + 1e-9).all()  # isoperimetric inequality
