"""Geometric features of a 360-degree range scan (Mozos, Stachniss, Burgard, ICRA 2005).

The SVM baseline of the DASH paper (section 6) classifies places from "laser scans raytraced
in the same local Cartesian grid maps used to form polar grids", at 0.02 m/pixel, "to obtain
362 beams around the robot", described by the geometric features of Mozos et al. This module
computes those beams (:func:`beams_from_map`, through :mod:`dashkb.perception.raycast`) and
features (:func:`geometric_features`, one named value per entry of :data:`FEATURE_NAMES`).

**Beams.** ``n_beams`` (362) directions evenly spread over the full circle,
``-pi + 2 pi k / n_beams`` [rad] from the map's x axis (:func:`beam_angles`), traced in the
floor map with UNKNOWN cells blocking like walls (the ray caster's ``"obstacle"`` mode: in the
COLD maps walls are often unknown, and a beam must not pass through them). A beam that meets
nothing within ``max_range`` has no return; the features treat it as a reading of
``max_range`` (the usual convention for max-range readings). The default ``max_range``
(:data:`DEFAULT_MAX_RANGE`, 5.1 m) is the radius of the local grid a polar grid is made from
(the visibility range of :mod:`dashkb.perception.visibility`), so the SVM sees the same
neighbourhood as the DGSM.

**Features from the beams** (``l_i`` the ranges, differences taken circularly, ``l_n = l_0``):

* ``beam_mean``, ``beam_std``: mean and standard deviation of ``l`` [m];
* ``diff_mean``, ``diff_std``: of ``|l_{i+1} - l_i|`` [m];
* ``beam_mean_cut``, ``beam_std_cut``, ``diff_mean_cut``, ``diff_std_cut``: the same four with
  every range cut at ``range_cut`` (``min(l_i, range_cut)``; default 3 m);
* ``gaps_<t>``: the number of consecutive beam pairs whose ranges differ by more than ``t``
  [m], for each of ``gap_thresholds``;
* ``norm_beam_std``: standard deviation of ``l / max(l)``;
* ``ratio_mean``, ``ratio_std``: of the neighbour ratio ``min(l_i, l_{i+1}) / max(l_i, l_{i+1})``
  (1 when both are 0);
* ``relative_gaps_<t>``: the number of neighbour ratios below ``t``, for each of
  ``relative_gap_thresholds``;
* ``kurtosis``: excess kurtosis of ``l``, ``m4 / m2^2 - 3`` (0 when every beam is equally long);
* ``minima_distance`` [m], ``minima_angle`` [rad, in [0, pi]]: between the end points of the two
  deepest local minima of ``l``, circularly. A local minimum must stand out by at least
  ``minima_prominence`` (0.1 m: the range rises that much on both sides before any deeper
  beam; :func:`scipy.signal.find_peaks`' prominence), so that the pixel noise of a wall
  does not make two neighbouring beams the "two minima"; a flat minimum's beam is its middle
  one. Both features are 0 when the scan has fewer than two such minima.

**Features from the polygon** of the beam end points ``l_i (cos a_i, sin a_i)`` in angle order
(its moments are exact, by Green's theorem):

* ``area`` [m^2], ``perimeter`` [m], ``area_over_perimeter`` [m];
* ``centroid_dist_mean``, ``centroid_dist_std`` [m]: distance from the polygon's centroid to its
  vertices;
* ``ellipse_major``, ``ellipse_minor`` [m]: semi-axes of the ellipse with the polygon's second
  moments (``sqrt(2 (mu20 + mu02 +- sqrt((mu20 - mu02)^2 + 4 mu11^2)) / mu00)``; ``r`` for a
  disc of radius ``r``), and ``ellipse_axis_ratio`` = minor / major (in [0, 1]);
* ``hu_1`` .. ``hu_7``: Hu's seven moment invariants of the normalised central moments
  ``eta_pq = mu_pq / mu00^(1 + (p + q) / 2)``;
* ``compactness``: ``mu00^2 / (2 pi (mu20 + mu02))`` = ``1 / (2 pi hu_1)``, 1 for a disc and
  smaller for any other shape (3 / pi for a square);
* ``eccentricity``: ``((mu20 - mu02)^2 + 4 mu11^2) / (mu20 + mu02)^2`` = ``hu_2 / hu_1^2``, 0 for
  a disc or a square, towards 1 for an elongated shape;
* ``form_factor``: ``4 pi area / perimeter^2``, 1 for a disc.

A degenerate polygon (zero area) gets 0 for every polygon feature that would divide by it.

Examples:
    >>> import numpy as np
    >>> a = beam_angles(362)
    >>> f = dict(zip(FEATURE_NAMES, geometric_features(np.full(362, 2.0), a)))
    >>> [round(float(f[k]), 4) for k in ("area", "form_factor", "beam_std", "compactness")]
    [12.5657, 1.0, 0.0, 1.0]
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = [
    "N_BEAMS",
    "DEFAULT_MAX_RANGE",
    "RANGE_CUT",
    "GAP_THRESHOLDS",
    "RELATIVE_GAP_THRESHOLDS",
    "MINIMA_PROMINENCE",
    "FEATURE_NAMES",
    "feature_names",
    "beam_angles",
    "beams_from_map",
    "geometric_features",
    "polygon_moments",
    "hu_moments",
    "features_from_dataset",
]

#: Beams of a scan (DASH section 6: "362 beams around the robot").
N_BEAMS: int = 362
#: Default beam range [m]: the radius of the local grid of a polar grid (the visibility range).
DEFAULT_MAX_RANGE: float = 5.1
#: Ranges are cut at this length [m] for the ``*_cut`` features.
RANGE_CUT: float = 3.0
#: Thresholds [m] of the ``gaps_<t>`` features.
GAP_THRESHOLDS: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
#: Thresholds of the ``relative_gaps_<t>`` features (on the neighbour ratio).
RELATIVE_GAP_THRESHOLDS: tuple[float, ...] = (0.5, 0.75, 0.9)
#: How far [m] a local minimum of the ranges must stand out to count (``minima_*`` features).
MINIMA_PROMINENCE: float = 0.1


def _fmt(t: float) -> str:
    return f"{t:g}"


def feature_names(gap_thresholds: Sequence[float] = GAP_THRESHOLDS,
                  relative_gap_thresholds: Sequence[float] = RELATIVE_GAP_THRESHOLDS) -> tuple[str, ...]:
    """The names of :func:`geometric_features`' entries, in order, for the given thresholds.

    Examples:
        >>> feature_names((0.5,), (0.5,))[:10]
        ('beam_mean', 'beam_std', 'diff_mean', 'diff_std', 'beam_mean_cut', 'beam_std_cut', 'diff_mean_cut', 'diff_std_cut', 'gaps_0.5', 'norm_beam_std')
    """
    names = ["beam_mean", "beam_std", "diff_mean", "diff_std",
             "beam_mean_cut", "beam_std_cut", "diff_mean_cut", "diff_std_cut"]
    names += [f"gaps_{_fmt(t)}" for t in gap_thresholds]
    names += ["norm_beam_std", "ratio_mean", "ratio_std"]
    names += [f"relative_gaps_{_fmt(t)}" for t in relative_gap_thresholds]
    names += ["kurtosis", "minima_distance", "minima_angle"]
    names += ["area", "perimeter", "area_over_perimeter", "centroid_dist_mean", "centroid_dist_std",
              "ellipse_major", "ellipse_minor", "ellipse_axis_ratio"]
    names += [f"hu_{k}" for k in range(1, 8)]
    names += ["compactness", "eccentricity", "form_factor"]
    return tuple(names)


#: Names of the features with the default thresholds (the baseline's feature vector).
FEATURE_NAMES: tuple[str, ...] = feature_names()


def beam_angles(n_beams: int = N_BEAMS) -> np.ndarray:
    """``n_beams`` directions [rad] evenly over the circle: ``-pi + 2 pi k / n_beams``.

    Examples:
        >>> beam_angles(4).round(4).tolist()
        [-3.1416, -1.5708, 0.0, 1.5708]
    """
    if int(n_beams) != n_beams or n_beams < 3:
        raise InvalidInputError(f"n_beams must be an integer >= 3, got {n_beams!r}")
    return -math.pi + 2.0 * math.pi * np.arange(int(n_beams)) / int(n_beams)


def beams_from_map(grid, xy, n_beams: int = N_BEAMS, max_range: float = DEFAULT_MAX_RANGE
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Ray-trace a full-circle scan from one or many positions of a map.

    Args:
        grid: an :class:`~dashkb.perception.maps.OccupancyMap`, or a
            :class:`~dashkb.perception.raycast.DistanceField` built from one (build the field
            once per map when tracing many positions: it takes about a second on a COLD floor).
            UNKNOWN cells block beams (the field's ``"obstacle"`` mode).
        xy: a position (x [m], y [m]) or (P, 2) positions in the map's frame.
        n_beams: beams per scan (default 362), at :func:`beam_angles`.
        max_range: beams that meet nothing within this distance [m] have no return (``inf``).

    Returns:
        ``(ranges, angles)``: ranges [m] of shape (n_beams,) for one position or
        (P, n_beams) for many (``inf`` = no return), and the beam angles (n_beams,) [rad] from
        the map's x axis.

    Examples:
        >>> import numpy as np
        >>> from dashkb.perception.maps import OccupancyMap
        >>> cells = np.ones((12, 12), np.uint8); cells[1:11, 1:11] = 0   # a 1 m room at 0.1 m
        >>> r, a = beams_from_map(OccupancyMap(cells, 0.1), (0.6, 0.6), n_beams=4)
        >>> r.round(6).tolist()
        [0.5, 0.5, 0.5, 0.5]
    """
    from dashkb.perception.maps import OccupancyMap
    from dashkb.perception.raycast import DistanceField, cast_rays_batch, distance_field_from_map

    if isinstance(grid, OccupancyMap):
        field = distance_field_from_map(grid, "obstacle")
    elif isinstance(grid, DistanceField):
        field = grid
    else:
        raise InvalidInputError(f"grid must be an OccupancyMap or a DistanceField, got {type(grid).__name__}")
    pts = np.asarray(xy, dtype=float)
    single = pts.ndim == 1
    pts = pts.reshape(1, -1) if single else pts
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InvalidInputError(f"xy must be (x, y) or of shape (P, 2), got shape {np.shape(xy)}")
    angles = beam_angles(n_beams)
    poses = np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
    ranges = cast_rays_batch(field, poses, angles, max_range)
    return (ranges[0] if single else ranges), angles


# -- polygon moments ---------------------------------------------------------------------------

def polygon_moments(vertices) -> dict[str, float]:
    """Exact area moments of a simple polygon (Green's theorem), about its centroid.

    Args:
        vertices: (V, 2) vertices [m] in order (either orientation; the polygon is closed
            implicitly).

    Returns:
        ``{"m00", "cx", "cy", "mu20", "mu11", "mu02", "mu30", "mu21", "mu12", "mu03"}``: the
        area [m^2] (``m00``, positive for either orientation), the centroid [m] and the central
        moments ``mu_pq = integral (x - cx)^p (y - cy)^q dA``. A zero-area polygon has its
        vertex mean as centroid and all moments 0.

    Examples:
        >>> m = polygon_moments([[0, 0], [2, 0], [2, 1], [0, 1]])   # a 2 x 1 rectangle
        >>> m["m00"], m["cx"], m["cy"], round(m["mu20"], 6), round(m["mu02"], 6), m["mu11"]
        (2.0, 1.0, 0.5, 0.666667, 0.166667, 0.0)
    """
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        raise InvalidInputError(f"vertices must have shape (V >= 3, 2), got {v.shape}")
    if not np.isfinite(v).all():
        raise InvalidInputError("vertices must be finite")
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    c = x0 * y1 - x1 * y0
    a = 0.5 * c.sum()
    zero = {"m00": 0.0, "cx": float(x0.mean()), "cy": float(y0.mean()),
            **{k: 0.0 for k in ("mu20", "mu11", "mu02", "mu30", "mu21", "mu12", "mu03")}}
    scale = float(np.abs(v).max()) or 1.0
    if abs(a) <= 1e-12 * scale * scale:
        return zero
    cx = float((c * (x0 + x1)).sum() / (6.0 * a))
    cy = float((c * (y0 + y1)).sum() / (6.0 * a))
    # moments about the centroid: the raw moments of the translated polygon
    x0, x1, y0, y1 = x0 - cx, x1 - cx, y0 - cy, y1 - cy
    c = x0 * y1 - x1 * y0
    sign = 1.0 if a > 0 else -1.0  # clockwise vertices give negative signed integrals
    m20 = (c * (x0 * x0 + x0 * x1 + x1 * x1)).sum() / 12.0
    m02 = (c * (y0 * y0 + y0 * y1 + y1 * y1)).sum() / 12.0
    m11 = (c * (x0 * y1 + 2.0 * x0 * y0 + 2.0 * x1 * y1 + x1 * y0)).sum() / 24.0
    m30 = (c * (x0 ** 3 + x0 * x0 * x1 + x0 * x1 * x1 + x1 ** 3)).sum() / 20.0
    m03 = (c * (y0 ** 3 + y0 * y0 * y1 + y0 * y1 * y1 + y1 ** 3)).sum() / 20.0
    m21 = (c * (x0 * x0 * (3.0 * y0 + y1) + 2.0 * x0 * x1 * (y0 + y1) + x1 * x1 * (y0 + 3.0 * y1))).sum() / 60.0
    m12 = (c * (y0 * y0 * (3.0 * x0 + x1) + 2.0 * y0 * y1 * (x0 + x1) + y1 * y1 * (x0 + 3.0 * x1))).sum() / 60.0
    return {"m00": abs(float(a)), "cx": cx, "cy": cy,
            "mu20": sign * float(m20), "mu11": sign * float(m11), "mu02": sign * float(m02),
            "mu30": sign * float(m30), "mu21": sign * float(m21), "mu12": sign * float(m12),
            "mu03": sign * float(m03)}


def hu_moments(moments: dict[str, float]) -> np.ndarray:
    """Hu's seven invariants (7,) from :func:`polygon_moments` (zeros for a zero-area shape).

    Examples:
        >>> import numpy as np
        >>> t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
        >>> h = hu_moments(polygon_moments(np.c_[np.cos(t), np.sin(t)]))
        >>> round(float(h[0] * 2 * np.pi), 6), bool(np.abs(h[1:]).max() < 1e-9)
        (1.0, True)
    """
    m00 = moments["m00"]
    if m00 <= 0:
        return np.zeros(7)

    def eta(key: str, order: int) -> float:
        return moments[key] / m00 ** (1.0 + order / 2.0)

    n20, n11, n02 = eta("mu20", 2), eta("mu11", 2), eta("mu02", 2)
    n30, n21, n12, n03 = eta("mu30", 3), eta("mu21", 3), eta("mu12", 3), eta("mu03", 3)
    a, b = n30 + n12, n21 + n03
    h1 = n20 + n02
    h2 = (n20 - n02) ** 2 + 4.0 * n11 ** 2
    h3 = (n30 - 3.0 * n12) ** 2 + (3.0 * n21 - n03) ** 2
    h4 = a ** 2 + b ** 2
    h5 = (n30 - 3.0 * n12) * a * (a ** 2 - 3.0 * b ** 2) + (3.0 * n21 - n03) * b * (3.0 * a ** 2 - b ** 2)
    h6 = (n20 - n02) * (a ** 2 - b ** 2) + 4.0 * n11 * a * b
    h7 = (3.0 * n21 - n03) * a * (a ** 2 - 3.0 * b ** 2) - (n30 - 3.0 * n12) * b * (3.0 * a ** 2 - b ** 2)
    return np.array([h1, h2, h3, h4, h5, h6, h7])


# -- the features --------------------------------------------------------------------------------

def _local_minima(values: np.ndarray, prominence: float) -> np.ndarray:
    """Indices of the circular local minima of ``values`` that stand out by >= ``prominence``
    (a flat minimum gives its middle index)."""
    from scipy.signal import find_peaks

    n = len(values)
    if np.ptp(values) == 0 or np.ptp(values) < prominence:
        return np.zeros(0, dtype=np.int64)
    tiled = -np.concatenate([values, values, values])  # circular: look at the middle copy
    peaks, _ = find_peaks(tiled, prominence=max(float(prominence), 1e-12))
    mid = peaks[(peaks >= n) & (peaks < 2 * n)] - n
    return np.unique(mid)


def geometric_features(
    ranges,
    angles,
    *,
    max_range: float = DEFAULT_MAX_RANGE,
    range_cut: float = RANGE_CUT,
    gap_thresholds: Sequence[float] = GAP_THRESHOLDS,
    relative_gap_thresholds: Sequence[float] = RELATIVE_GAP_THRESHOLDS,
    minima_prominence: float = MINIMA_PROMINENCE,
) -> np.ndarray:
    """The Mozos et al. geometric features of one full-circle scan (see the module docstring).

    Args:
        ranges: (B,) beam ranges [m], ``inf`` (or anything beyond ``max_range``) = no return.
        angles: (B,) beam directions [rad]; the beams are put in angle order for the polygon
            and the consecutive-beam features (the last beam neighbours the first).
        max_range: no-return beams count as this range [m].
        range_cut: the range cut [m] of the ``*_cut`` features.
        gap_thresholds: thresholds [m] of the gap counts.
        relative_gap_thresholds: thresholds of the relative gap counts.
        minima_prominence: how far [m] a local minimum must stand out (``minima_*``).

    Returns:
        float64 (F,) features named by :func:`feature_names` of the thresholds
        (:data:`FEATURE_NAMES` with the defaults).

    Raises:
        InvalidInputError: shapes differ, fewer than 3 beams, a negative or NaN range, or a
            non-finite angle.
    """
    r = np.asarray(ranges, dtype=float).ravel()
    a = np.asarray(angles, dtype=float).ravel()
    if r.shape != a.shape:
        raise InvalidInputError(f"ranges {r.shape} and angles {a.shape} must have the same shape")
    if len(r) < 3:
        raise InvalidInputError(f"a scan needs >= 3 beams, got {len(r)}")
    if np.isnan(r).any() or (r < 0).any():
        raise InvalidInputError("ranges must be >= 0 (inf for no return), found a negative or NaN range")
    if not np.isfinite(a).all():
        raise InvalidInputError("angles must be finite [rad]")
    if not (math.isfinite(max_range) and max_range > 0):
        raise InvalidInputError(f"max_range must be finite and > 0 [m], got {max_range!r}")
    order = np.argsort(np.mod(a, 2.0 * math.pi), kind="stable")
    a = a[order]
    l = np.minimum(r[order], float(max_range))
    n = len(l)

    out: list[float] = []
    d = np.abs(np.roll(l, -1) - l)
    lc = np.minimum(l, float(range_cut))
    dc = np.abs(np.roll(lc, -1) - lc)
    out += [l.mean(), l.std(), d.mean(), d.std(), lc.mean(), lc.std(), dc.mean(), dc.std()]
    out += [float((d > t).sum()) for t in gap_thresholds]
    lmax = l.max()
    out.append(float((l / lmax).std()) if lmax > 0 else 0.0)
    lo, hi = np.minimum(l, np.roll(l, -1)), np.maximum(l, np.roll(l, -1))
    ratio = np.divide(lo, hi, out=np.ones_like(lo), where=hi > 0)
    out += [ratio.mean(), ratio.std()]
    out += [float((ratio < t).sum()) for t in relative_gap_thresholds]
    centred = l - l.mean()
    m2 = float((centred ** 2).mean())
    out.append(float((centred ** 4).mean()) / m2 ** 2 - 3.0 if m2 > 1e-24 else 0.0)
    minima = _local_minima(l, minima_prominence)
    if len(minima) >= 2:
        two = minima[np.lexsort((minima, l[minima]))[:2]]
        p = l[two, None] * np.c_[np.cos(a[two]), np.sin(a[two])]
        out.append(float(np.hypot(*(p[0] - p[1]))))
        out.append(abs(math.remainder(float(a[two[0]] - a[two[1]]), 2.0 * math.pi)))
    else:
        out += [0.0, 0.0]

    pts = l[:, None] * np.c_[np.cos(a), np.sin(a)]
    mom = polygon_moments(pts)
    area = mom["m00"]
    perimeter = float(np.hypot(*(np.roll(pts, -1, axis=0) - pts).T).sum())
    dist = np.hypot(pts[:, 0] - mom["cx"], pts[:, 1] - mom["cy"])
    out += [area, perimeter, area / perimeter if perimeter > 0 else 0.0, dist.mean(), dist.std()]
    mu20, mu11, mu02 = mom["mu20"], mom["mu11"], mom["mu02"]
    if area > 0:
        root = math.sqrt((mu20 - mu02) ** 2 + 4.0 * mu11 ** 2)
        major = math.sqrt(max(2.0 * (mu20 + mu02 + root) / area, 0.0))
        minor = math.sqrt(max(2.0 * (mu20 + mu02 - root) / area, 0.0))
        out += [major, minor, minor / major if major > 0 else 0.0]
    else:
        out += [0.0, 0.0, 0.0]
    hu = hu_moments(mom)
    out += hu.tolist()
    if area > 0 and hu[0] > 0:
        out += [1.0 / (2.0 * math.pi * hu[0]), hu[1] / hu[0] ** 2]
    else:
        out += [0.0, 0.0]
    out.append(4.0 * math.pi * area / perimeter ** 2 if perimeter > 0 else 0.0)
    return np.asarray(out, dtype=float)


def features_from_dataset(dataset, cold_root: str | os.PathLike, *, n_beams: int = N_BEAMS,
                          max_range: float = DEFAULT_MAX_RANGE, progress: bool = False
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Beams and features of every place of a COLD place dataset, traced in its floor's map.

    Each place's scan starts at the centre of the map pixel holding its pose, the very point
    its polar grid is centred on (``dataset.params["origin"]``), so the SVM and the DGSM
    describe the same places from the same points. Row ``i`` of the results is place ``i``
    (the dataset's ``(sequences[i], node_ids[i])``).

    Args:
        dataset: a :class:`~dashkb.tbox.dataset.PlaceDataset` (its ``building`` and ``floors``
            name the maps: ``<cold_root>/groundtruth/<building>/floor<floor>/map.yaml``).
        cold_root: the COLD data folder (``<data>/cold-graphspn``).
        n_beams: beams per scan (362).
        max_range: beam range [m] (see :func:`beams_from_map`).
        progress: show a tqdm bar over the floors.

    Returns:
        ``(ranges, features)``: float64 (N, n_beams) [m] (``inf`` = no return) and float64
        (N, len(FEATURE_NAMES)).

    Raises:
        WorldNotFoundError: a floor map is absent.
    """
    import logging
    import warnings

    from dashkb.perception.io import progress_bar

    from dashkb.perception.cold import cold_floor_world
    from dashkb.perception.raycast import distance_field_from_map

    n = len(dataset)
    ranges = np.full((n, int(n_beams)), np.inf)
    feats = np.zeros((n, len(FEATURE_NAMES)))
    floors = sorted(set(dataset.floors.tolist()))
    maps_log = logging.getLogger("dashkb.perception.maps")
    for floor in progress_bar(iterable=floors, desc="beams", unit="floor", enabled=progress):
        rows = np.flatnonzero(dataset.floors == floor)
        level = maps_log.level
        maps_log.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                grid = cold_floor_world(Path(cold_root), dataset.building, floor).map
        finally:
            maps_log.setLevel(level)
        res = grid.resolution
        ox, oy = grid.origin
        xy = dataset.poses[rows]
        centre = np.c_[ox + (np.floor((xy[:, 0] - ox) / res) + 0.5) * res,
                       oy + (np.floor((xy[:, 1] - oy) / res) + 0.5) * res]
        field = distance_field_from_map(grid, "obstacle")
        r, angles = beams_from_map(field, centre, n_beams=n_beams, max_range=max_range)
        ranges[rows] = r
        for k, i in enumerate(rows):
            feats[i] = geometric_features(r[k], angles, max_range=max_range)
        del grid, field
    return ranges, feats
