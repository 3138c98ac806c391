"""Graph SLAM: correlative scan matching, loop closure, and a pose graph optimised by GTSAM.

The structure of Karto / slam_toolbox and of Cartographer's global SLAM, with GTSAM (Dellaert
and Kaess; the field's factor-graph library) as the optimiser. One step, at each laser scan:

1. **Node or not.** A scan becomes a node when the odometry has moved ``linear_update`` [m]
   or turned ``angular_update`` [rad] since the last node (the first scan always), and
   always when the odometry is not ``"ok"`` (:class:`~dashkb.perception.diagnosis.OdometryMonitor`:
   missing, stale, or the first reading after a gap).
2. **Prediction.** With good odometry, the last node's pose composed with the odometry
   motion since it. Without (``"stale"``, ``"none"``), the motion prior of the previous
   matches: the last node-to-node motion again (constant velocity); standing still is
   searched too.
3. **Sequential match.** The scan's end points (within ``max_range``, thinned to
   ``point_spacing``) are matched by correlative scan matching
   (:mod:`~dashkb.perception.scan_matching`) against the *local map*: the end points of the
   nodes within ``local_distance`` [m] of path before it (at most ``local_nodes``), at their
   current estimates. The window is ``search_linear`` x ``search_angular`` around a good
   odometry prediction, ``wide_linear`` x ``wide_angular`` otherwise, and also when the match
   at the odometry window is poor (score below ``retry_score``: the odometry disagrees with
   the scan). Every search prefers poses near the prediction, as Karto's does around the
   odometry (its deviation penalty, :data:`~dashkb.perception.scan_matching.KARTO_PENALTY`,
   :func:`~dashkb.perception.scan_matching.deviation_penalty`), and the candidates are
   compared on score times penalty from the prediction: around good odometry with Karto's
   variances (so a wide retry must match clearly better, up to twice, to move the scan far
   from the odometry), around the motion prior with variances grown as the window (the prior
   is that much less certain; along a featureless corridor, where scores are flat, the
   prediction wins over standing still). The loop-closure search has no penalty. The match
   adds a between factor from the previous node whose covariance is the match's own
   (:func:`match_covariance`: Olson 2009's covariance of the correlative response over the
   search window, so that a match along a featureless corridor is weak along it) plus the
   fixed ``edge_sigma`` (the errors the response does not see).
   A match that stays poor keeps the prediction and the factor is the odometry's (or the
   motion prior's) with ``weak_sigma``; it is reported in ``warnings``.
4. **Loop closure.** Every ``loop_every`` [m] of travel, the earlier nodes within
   ``loop_radius`` [m] of the current estimate and more than ``loop_min_chain`` [m] of path
   behind are candidates; the nearest one's neighbourhood (nodes within ``loop_map_radius``
   of it) is a local map, and the scan is matched against it over ``loop_linear`` x
   ``loop_angular`` around the current estimate. A match scoring at least ``loop_score`` adds
   a between factor with a Cauchy robust kernel (the match's covariance plus ``loop_sigma``),
   so that a false closure cannot bend the map. The graph is then optimised (iSAM2,
   relinearised until it settles) and every node takes its corrected pose. A closure whose
   whitened residual after the optimisation stays above ``loop_reject`` disagrees with the
   chain; when it matched the scan better than the node's own sequential match did (the
   older nodes' map explains the scan better than the local map: the sequential match was
   aliased), the node is re-placed at the closure's pose (its match edge is replaced by a
   ``weak_sigma`` edge to that pose), and kept so when the closure then holds. A closure
   that still fails is reported as rejected in ``warnings``.
5. **Map.** The map is rebuilt from the corrected poses (each node's scan ray cast into a
   log-odds grid at its pose) when it is asked for after a change.

The public estimate mirrors :class:`~dashkb.perception.slam.RbpfSlam`: :meth:`GraphSlam.add`,
``add_odometry``, ``add_scan``, ``best_pose``, ``best_grid``, ``best_crop``,
``best_trajectory`` (= :meth:`GraphSlam.trajectory`: the corrected pose of every processed
scan), ``processed``, ``scans``, ``slam_s``, ``warnings``.

The search windows are measured, not guessed: ``docs/decisions/slam-search-windows.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.diagnosis import OdometryMonitor
from dashkb.perception.occupancy import (
    GridMapConfig,
    LogOddsGrid,
    crop_log_odds_grid,
    empty_log_odds_grid,
    integrate_scan,
    njit,
)
from dashkb.perception.scan_matching import (
    KARTO_PENALTY,
    CorrelativeTable,
    correlative_match,
    correlative_table,
    default_angular_step,
    deviation_penalty,
    scan_points,
)
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, feed_message, wrap_angle

__all__ = ["GraphSlamConfig", "GraphSlam", "match_covariance"]


@dataclass(frozen=True)
class GraphSlamConfig(GridMapConfig):
    """Parameters of the graph SLAM (module docstring). Lengths [m], angles [rad]. The grid's
    cell size, node thresholds and log-odds are :class:`~dashkb.perception.occupancy.GridMapConfig`'s.

    Attributes:
        resolution: map cell and matcher cell [m/cell] (0.05).
        match_sigma: smoothing of the matcher's look-up table [m] (None: 1.5 cells).
        max_range: end points beyond this range are not matched (30; the scan's own
            ``range_max`` when smaller).
        point_spacing: the matched end points are thinned to this spacing (2 cells).
        linear_update, angular_update: node thresholds (0.25 m, 0.2 rad).
        search_linear, search_angular: sequential window around good odometry (0.5 m, 30 deg).
        wide_linear, wide_angular: window without trustworthy odometry (1.5 m, 60 deg).
        retry_score: a sequential match below this score is searched again in the wide
            window (0.5).
        poor_score: a match below this score is not trusted (0.25).
        local_distance, local_nodes: the local map (10 m of path, at most 40 nodes).
        edge_sigma: (x, y, theta) sigmas of a match edge (0.05 m, 0.05 m, 1 deg).
        weak_sigma: sigmas of an edge from odometry or the motion prior alone (0.5 m, 0.5 m, 30 deg).
        loop_every: travel between loop-closure searches (1 m).
        loop_radius: candidate nodes within this distance of the current estimate (6 m).
        loop_min_chain: ... and this much path behind (10 m).
        loop_map_radius: nodes within this distance of the candidate make its map (4 m).
        loop_linear, loop_angular: loop-closure window (2 m, 30 deg).
        loop_score: smallest score of an accepted closure (0.7).
        loop_sigma: sigmas of a closure edge (0.1 m, 0.1 m, 2 deg), under a Cauchy kernel.
        loop_reject: whitened residual above which a closure counts as rejected (3).
        match_covariance: match edges carry the match's own covariance (:func:`match_covariance`)
            on top of their fixed sigmas (True); False: the fixed sigmas alone.
        response_beta: the weight of a pose of the response, ``exp(response_beta * sum_k v_k)``
            (1: the end points as independent measurements, Olson's likelihood).
        override_edges: a rejected closure that matched better than the node's sequential
            match re-places the node (True).
        log_odds_hit, log_odds_miss, log_odds_min, log_odds_max, no_return_free_range: the
            inverse sensor model of the rebuilt map (as the RBPF's, :class:`GridMapConfig`).
    """

    match_sigma: float | None = None
    max_range: float = 30.0
    point_spacing: float | None = None
    linear_update: float = 0.25
    angular_update: float = 0.2
    search_linear: float = 0.5
    search_angular: float = math.radians(30.0)
    wide_linear: float = 1.5
    wide_angular: float = math.radians(60.0)
    retry_score: float = 0.5
    poor_score: float = 0.25
    local_distance: float = 10.0
    local_nodes: int = 40
    edge_sigma: tuple[float, float, float] = (0.05, 0.05, math.radians(1.0))
    weak_sigma: tuple[float, float, float] = (0.5, 0.5, math.radians(30.0))
    loop_every: float = 1.0
    loop_radius: float = 6.0
    loop_min_chain: float = 10.0
    loop_map_radius: float = 4.0
    loop_linear: float = 2.0
    loop_angular: float = math.radians(30.0)
    loop_score: float = 0.7
    loop_sigma: tuple[float, float, float] = (0.1, 0.1, math.radians(2.0))
    loop_reject: float = 3.0
    match_covariance: bool = True
    response_beta: float = 1.0
    override_edges: bool = True

    def __post_init__(self) -> None:
        need = self._need
        for name in ("max_range", "search_linear", "search_angular", "wide_linear", "wide_angular",
                     "loop_linear", "loop_angular", "local_distance", "loop_radius", "loop_map_radius",
                     "loop_every", "loop_reject", "response_beta"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("loop_min_chain", "retry_score", "poor_score", "loop_score"):
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        need(int(self.local_nodes) >= 1, f"local_nodes must be >= 1, got {self.local_nodes}")
        for name in ("edge_sigma", "weak_sigma", "loop_sigma"):
            v = getattr(self, name)
            need(len(v) == 3 and all(s > 0 for s in v), f"{name} must be three sigmas > 0, got {v}")
        super().__post_init__()  # the grid's fields and the sensor model

    def usable_range(self) -> float | None:
        """The rebuilt map's beams are cut at ``max_range``."""
        return self.max_range


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap_angle(a[2] + b[2]))])


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 (+) b``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


def _transform(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1)


@njit(cache=True, nogil=True)
def _response(values, ox, oy, res, px, py, cx, cy, cth, nt, tstep, na, dth):
    """Sum of the table's values at the points for every pose of a grid around (cx, cy, cth):
    headings ``cth + a dth`` (a = -na..na), translations ``(i tstep, j tstep)`` cells
    (i, j = -nt..nt); returns (2na+1, 2nt+1, 2nt+1) [heading, y, x]."""
    h, w = values.shape
    n = px.shape[0]
    out = np.zeros((2 * na + 1, 2 * nt + 1, 2 * nt + 1))
    qx = np.empty(n, np.int64)
    qy = np.empty(n, np.int64)
    for a in range(2 * na + 1):
        th = cth + (a - na) * dth
        co = math.cos(th)
        si = math.sin(th)
        for k in range(n):
            qx[k] = int(math.floor((cx + co * px[k] - si * py[k] - ox) / res))
            qy[k] = int(math.floor((cy + si * px[k] + co * py[k] - oy) / res))
        for i in range(2 * nt + 1):
            dy = (i - nt) * tstep
            for j in range(2 * nt + 1):
                dx = (j - nt) * tstep
                s = 0.0
                for k in range(n):
                    c = qx[k] + dx
                    r = qy[k] + dy
                    if 0 <= r < h and 0 <= c < w:
                        s += values[r, c]
                out[a, i, j] = s
    return out


def _moments(offsets: np.ndarray, log_w: np.ndarray) -> np.ndarray:
    """Olson's covariance of the poses ``offsets`` (m, d) weighted by ``exp(log_w)``:
    ``K / s - u u^T / s^2`` with ``s = sum w``, ``u = sum w x``, ``K = sum w x x^T``."""
    w = np.exp(log_w - log_w.max())
    s = w.sum()
    u = offsets.T @ w
    k = (offsets * w[:, None]).T @ offsets
    return k / s - np.outer(u, u) / (s * s)


def match_covariance(table: CorrelativeTable, points: np.ndarray, pose, linear_window: float,
                     angular_window: float, *, angular_step: float, linear_step: float | None = None, beta: float = 1.0
                     ) -> np.ndarray:
    """The (3, 3) covariance [m^2, rad^2] of a match's pose (x, y, theta in the map frame) from
    the correlative response over the search window around it (Olson 2009, section IV-C):
    every pose of the window weighted by its likelihood, the table's values at the points
    read as per-point likelihoods of independent end points, ``exp(sum_k (v_k - 1))`` (the
    first-order expansion of ``prod_k v_k`` about a perfect match), and the covariance the
    second moment of the weights about their mean. As Karto does, the translations are
    weighed at the match's heading (a grid of ``linear_step`` [m], default 2 cells, over
    ``+-linear_window``) and the headings at its position (``angular_step`` over
    ``+-angular_window``); the cross terms are zero. A flat response (an aliased corridor:
    every pose along it scores the same) gives a variance of the window's (a uniform
    distribution's ``(2 w)^2 / 12``) along the flat direction."""
    pts = np.asarray(points, float).reshape(-1, 2)
    x, y, th = (float(v) for v in (pose.as_array() if hasattr(pose, "as_array") else pose))
    res = table.resolution
    step = max(1, int(round((2.0 * res if linear_step is None else linear_step) / res)))
    nt = max(1, int(math.ceil(linear_window / (step * res) - 1e-9)))
    na = max(1, int(math.ceil(angular_window / angular_step - 1e-9)))
    px, py = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    ox, oy = table.origin
    lin = beta * _response(table.values, ox, oy, res, px, py, x, y, th, nt, step, 0, angular_step)[0]
    ang = beta * _response(table.values, ox, oy, res, px, py, x, y, th, 0, 1, na, angular_step)[:, 0, 0]
    off = (np.arange(2 * nt + 1) - nt) * step * res
    gx, gy = np.meshgrid(off, off)   # rows = y, columns = x, as the response
    cov = np.zeros((3, 3))
    cov[:2, :2] = _moments(np.stack([gx.ravel(), gy.ravel()], axis=1), lin.ravel())
    cov[2, 2] = _moments(((np.arange(2 * na + 1) - na) * angular_step)[:, None], ang)[0, 0]
    return cov


class GraphSlam:
    """The graph SLAM, fed one message at a time (module docstring).

    Args:
        config: parameters (default :class:`GraphSlamConfig()`).
        rng: unused (the method is deterministic); accepted for the SLAMs' common signature.
    """

    method = "graph"

    def __init__(self, config: GraphSlamConfig | None = None, rng=None) -> None:
        import gtsam

        self._gtsam = gtsam
        self.config = config or GraphSlamConfig()
        c = self.config
        self.model = c.sensor_model()
        self.monitor = OdometryMonitor()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._noise_edge = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(c.edge_sigma, float))
        self._noise_weak = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(c.weak_sigma, float))
        gd, ga, md, ma = KARTO_PENALTY
        self._prior_penalty = (gd * (c.search_linear / c.wide_linear) ** 2,
                               ga * (c.search_angular / c.wide_angular) ** 2, md, ma)
        self._poses: list[np.ndarray] = []        # corrected pose per node
        self._points: list[np.ndarray] = []       # matched end points per node (robot frame)
        self._scans: list[LaserScan] = []         # the node's scan (for the map)
        self._path: list[float] = []              # odometry-or-estimate path length at each node
        self._node_odom: list[np.ndarray | None] = []
        self._odom: Pose2D | None = None
        self._grid: LogOddsGrid | None = None
        self._grid_nodes = 0                      # nodes integrated into _grid
        self._grid_at: list[np.ndarray] = []      # the pose each of them was integrated at
        self._reach: list[float] = []             # a node's far range: 90th percentile of its end points' [m]
        self._corrected = False                   # a closure moved the poses since the grid was checked
        self.map_rebuilds = 0
        self._last_loop_path = -math.inf
        self._loops: list[tuple[int, int, object]] = []  # (from, to, factor)
        self.scans = 0
        self.processed = 0
        self.slam_s = 0.0
        self.match_evals = 0
        self.loop_closures = 0
        self.loop_attempts = 0
        self.loops_rejected = 0
        self.wide_searches = 0
        self.poor_matches = 0
        self.scores: list[float] = []
        self.edge_covariances: list[np.ndarray] = []
        # the newest node's match edge (closures are searched at the newest node): node ->
        # (factor index, score, motion, noise)
        self._seq_edge: dict[int, tuple] = {}
        self.edges_overridden = 0
        self.warnings: list[dict] = []
        self.neff = float("nan")   # the RBPF's figure; a graph has none
        self.resamples = 0

    # -- messages ------------------------------------------------------------------------------
    def add(self, msg: LaserScan | Odometry) -> bool:
        """Feed one message; returns True when it was a scan that became a node."""
        return feed_message(self, msg)

    def add_odometry(self, odom: Odometry) -> None:
        """Record an odometry reading."""
        self.monitor.add(odom)
        self._odom = odom.pose

    def _warn(self, message: str) -> None:
        self.warnings.append({"scan": int(self.scans - 1), "message": message})

    def add_scan(self, scan: LaserScan) -> bool:
        """Process a scan (module docstring); returns whether it became a node."""
        t0 = time.process_time()
        try:
            return self._add_scan(scan)
        finally:
            self.slam_s += time.process_time() - t0

    def _add_scan(self, scan: LaserScan) -> bool:
        c = self.config
        self.scans += 1
        self.monitor.add(scan)
        status = self.monitor.status(scan)
        odom = self._odom.as_array() if self._odom is not None else None
        spacing = c.point_spacing if c.point_spacing is not None else 2.0 * c.resolution
        if not self._poses:
            pts = scan_points(scan, max_range=min(c.max_range, scan.range_max), min_spacing=spacing)
            pose = odom.copy() if odom is not None else np.zeros(3)
            self._add_node(pose, pts, scan, odom if status == "ok" else None, None, None)
            self._isam_update_prior(pose)
            return True
        last = self._poses[-1]
        last_odom = self._node_odom[-1]
        good = status == "ok" and odom is not None and last_odom is not None
        if good:
            delta = _between(last_odom, odom)
            if math.hypot(delta[0], delta[1]) < c.linear_update and abs(delta[2]) < c.angular_update:
                return False
        pts = scan_points(scan, max_range=min(c.max_range, scan.range_max), min_spacing=spacing)
        if len(pts) < 3:
            if good:
                self._add_node(_compose(last, delta), pts, scan, odom, delta, self._noise_weak)
                return True
            return False
        table = self._local_table()
        dth = default_angular_step(pts, c.resolution)
        centres: list[np.ndarray] = []
        # candidates (merit, match): the merit is the score times the deviation penalty from
        # the prediction (centres[0]: the odometry's, else the constant-velocity one). Karto's
        # penalty around good odometry; around the motion prior its variances grow with the
        # window (the prior is that much less certain). Standing still is searched too, but
        # judged from the prediction, so that along a featureless corridor (flat scores) the
        # prediction wins
        cands: list[tuple[float, object, float, float, float]] = []  # (merit, match, window, step)
        if good:
            centres.append(_compose(last, delta))
            m = correlative_match(table, pts, centres[0], c.search_linear, c.search_angular, angular_step=dth,
                                  penalty=KARTO_PENALTY)
            self.match_evals += m.evaluations
            cands.append((m.score * deviation_penalty(m, centres[0]), m, c.search_linear, c.search_angular, dth))
            wide = m.score < c.retry_score
            pen = KARTO_PENALTY
        else:
            wide = True
            # the motion prior: the last node-to-node motion again, and standing still
            if len(self._poses) >= 2:
                centres.append(_compose(last, _between(self._poses[-2], last)))
            centres.append(last.copy())
            pen = self._prior_penalty
        if wide:
            self.wide_searches += 1
            for ctr in centres:
                # twice the angular step over the wide window; the refinement recovers it
                w = correlative_match(table, pts, ctr, c.wide_linear, c.wide_angular, angular_step=2 * dth,
                                      penalty=pen)
                self.match_evals += w.evaluations
                cands.append((w.score * deviation_penalty(w, centres[0], pen), w, c.wide_linear, c.wide_angular,
                              2 * dth))
        _, m, lin, ang, step = max(cands, key=lambda mw: mw[0])
        self.scores.append(m.score)
        if m.score < c.poor_score:
            self.poor_matches += 1
            self._warn(f"scan match score collapsed to {m.score:.2f} (status of the odometry: {status}); "
                       f"the scan is placed at the {'odometry' if good else 'motion-prior'} prediction")
            pose = centres[0]
            rel = _between(last, pose)
            noise = self._noise_weak
        else:
            pose = m.as_array()
            rel = _between(last, pose)
            noise = self._match_noise(table, pts, m, lin, ang, step, c.edge_sigma)
        self._add_node(pose, pts, scan, odom if status != "none" else None, rel, noise,
                       score=None if noise is self._noise_weak else m.score)
        self.monitor.consumed()
        self._maybe_close_loop(pts)
        return True

    # -- graph ---------------------------------------------------------------------------------
    def _match_noise(self, table, pts, m, lin, ang, step, sigma, robust=False):
        """The noise of a match edge: the match's own covariance over its search window
        (:func:`match_covariance`, turned into the frame of the matched pose, where GTSAM's
        between factor measures its error) plus the fixed ``sigma`` (the errors the response
        does not see: the map's own, correlated beams)."""
        g = self._gtsam
        base = np.diag(np.asarray(sigma, float) ** 2)
        if not self.config.match_covariance:
            cov = base
        else:
            cw = match_covariance(table, pts, m, lin, ang, angular_step=step, beta=self.config.response_beta)
            co, si = math.cos(m.theta), math.sin(m.theta)
            rot = np.array([[co, -si, 0.0], [si, co, 0.0], [0.0, 0.0, 1.0]])
            cov = rot.T @ cw @ rot + base
            self.edge_covariances.append(cov)
        noise = g.noiseModel.Gaussian.Covariance(cov)
        if robust:
            return g.noiseModel.Robust.Create(g.noiseModel.mEstimator.Cauchy.Create(1.0), noise), cov
        return noise
    def _isam_update_prior(self, pose: np.ndarray) -> None:
        g = self._gtsam
        graph = g.NonlinearFactorGraph()
        values = g.Values()
        noise = g.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
        graph.add(g.PriorFactorPose2(0, g.Pose2(*pose), noise))
        values.insert(0, g.Pose2(*pose))
        self._isam.update(graph, values)

    def _add_node(self, pose, pts, scan, odom, rel, noise, score=None) -> None:
        k = len(self._poses)
        if k:
            step = math.hypot(pose[0] - self._poses[-1][0], pose[1] - self._poses[-1][1])
            self._path.append(self._path[-1] + step)
        else:
            self._path.append(0.0)
        self._poses.append(np.asarray(pose, float).copy())
        self._points.append(pts)
        self._reach.append(float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 90)) if len(pts) else 0.0)
        self._scans.append(scan)
        self._node_odom.append(None if odom is None else np.asarray(odom, float).copy())
        self.processed += 1
        if rel is not None:
            g = self._gtsam
            graph = g.NonlinearFactorGraph()
            values = g.Values()
            graph.add(g.BetweenFactorPose2(k - 1, k, g.Pose2(*rel), noise))
            values.insert(k, g.Pose2(*pose))
            out = self._isam.update(graph, values)
            if score is not None:  # a match edge: a closure that explains the scan better may override it
                self._seq_edge = {k: (int(out.getNewFactorsIndices()[0]), float(score), np.asarray(rel, float), noise)}

    def _local_table(self):
        c = self.config
        k = len(self._poses)
        here = self._path[-1]
        sel = []
        for i in range(k - 1, -1, -1):
            if here - self._path[i] > c.local_distance or len(sel) >= c.local_nodes:
                break
            sel.append(i)
        return self._table_of(sel)

    def _table_of(self, nodes):
        c = self.config
        pts = [_transform(self._poses[i], self._points[i]) for i in nodes if len(self._points[i])]
        allp = np.vstack(pts) if pts else np.zeros((0, 2))
        return correlative_table(allp, c.resolution, sigma=c.match_sigma)

    def _optimise(self, graph, remove=()) -> list[int]:
        """Add factors (and remove others), relinearise until settled, take every node's pose;
        returns the new factors' indices."""
        g = self._gtsam
        out = self._isam.update(graph, g.Values(), list(remove))
        for _ in range(3):
            self._isam.update()
        arr = g.utilities.extractPose2(self._isam.calculateEstimate())
        for i in range(len(self._poses)):
            self._poses[i] = np.array(arr[i], float)
        return [int(i) for i in out.getNewFactorsIndices()]

    def _residual(self, j, k, rel, cov) -> float:
        """The whitened residual of a closure ``j -> k`` measuring ``rel`` at the current poses."""
        res = _between(self._poses[j], self._poses[k])
        err = np.array([*(_between(rel, res)[:2]), float(wrap_angle(res[2] - rel[2]))])
        return float(np.sqrt(err @ np.linalg.solve(cov, err)))

    def _maybe_close_loop(self, pts: np.ndarray) -> None:
        c = self.config
        k = len(self._poses) - 1
        here = self._path[-1]
        if here - self._last_loop_path < c.loop_every:
            return
        path = np.asarray(self._path)
        old = np.flatnonzero(path < here - c.loop_min_chain)
        if len(old) == 0:
            return
        poses = np.asarray(self._poses)
        cur = poses[k]
        d = np.hypot(poses[old, 0] - cur[0], poses[old, 1] - cur[1])
        near = d <= c.loop_radius
        if not near.any():
            return
        self._last_loop_path = here
        self.loop_attempts += 1
        j = int(old[near][np.argmin(d[near])])
        dj = np.hypot(poses[old, 0] - poses[j, 0], poses[old, 1] - poses[j, 1])
        nodes = old[dj <= c.loop_map_radius].tolist()
        table = self._table_of(nodes)
        m = correlative_match(table, pts, cur, c.loop_linear, c.loop_angular)
        self.match_evals += m.evaluations
        if m.score < c.loop_score:
            return
        g = self._gtsam
        rel = _between(poses[j], m.as_array())
        noise, cov = self._match_noise(table, pts, m, c.loop_linear, c.loop_angular,
                                       default_angular_step(pts, c.resolution), c.loop_sigma, robust=True)
        factor = g.BetweenFactorPose2(j, k, g.Pose2(*rel), noise)
        graph = g.NonlinearFactorGraph()
        graph.add(factor)
        self._optimise(graph)
        self.loop_closures += 1
        self._loops.append((j, k, factor))
        r = self._residual(j, k, rel, cov)
        seq = self._seq_edge.get(k)
        if r > c.loop_reject and c.override_edges and seq is not None and m.score > seq[1]:
            # the closure's map explains the scan better than the local map did: the
            # sequential match is the suspect one. The node is re-placed at the closure's
            # pose: its sequential edge is replaced by a weak one to that pose
            idx, score, seq_rel, seq_noise = self._seq_edge.pop(k)
            motion = _between(self._poses[k - 1], _compose(self._poses[j], rel))
            graph = g.NonlinearFactorGraph()
            graph.add(g.BetweenFactorPose2(k - 1, k, g.Pose2(*motion), self._noise_weak))
            weak = self._optimise(graph, [idx])
            r = self._residual(j, k, rel, cov)
            if r > c.loop_reject:  # the closure is no better at the new pose: the match edge returns
                graph = g.NonlinearFactorGraph()
                graph.add(g.BetweenFactorPose2(k - 1, k, g.Pose2(*seq_rel), seq_noise))
                self._optimise(graph, weak)
                r = self._residual(j, k, rel, cov)
            else:
                self.edges_overridden += 1
        if r > c.loop_reject:
            self.loops_rejected += 1
            self._warn(f"loop closure to scan node {j} rejected by the robust kernel "
                       f"(match score {m.score:.2f}, whitened residual {r:.1f} > {c.loop_reject:g})")
        self._corrected = True

    # -- estimates -----------------------------------------------------------------------------
    def trajectory(self) -> np.ndarray:
        """(K, 3) corrected poses [m, m, rad] of every processed scan (node), in order."""
        return np.array(self._poses, float).reshape(-1, 3)

    best_trajectory = trajectory

    def best_pose(self) -> Pose2D:
        """The current (latest node's) corrected pose."""
        if not self._poses:
            raise InvalidInputError("no scan processed yet")
        return Pose2D(*self._poses[-1])

    def best_grid(self) -> LogOddsGrid:
        """The map of the corrected poses. It grows by the new nodes' scans; after a loop
        closure it is rebuilt from all the nodes when the closure moved a node's scan by more
        than one cell from where it was integrated (the translation plus the heading change
        times the node's far range, the 90th percentile of its end points'), so every scan
        of the map lies within a cell of its corrected pose at any time, and the mapping loop,
        which asks for the map at every node, does not rebuild it for the many closures that
        only adjust the poses."""
        if self._grid is not None and self._corrected and self._grid_nodes:
            if float(self.map_deviation().max()) > self.config.resolution:
                self._grid = None
        self._corrected = False
        if self._grid is None:
            self._grid = empty_log_odds_grid(self.config.resolution)
            self._grid_nodes = 0
            self._grid_at = []
            self.map_rebuilds += 1
        for i in range(self._grid_nodes, len(self._poses)):
            self._grid = integrate_scan(self._grid, Pose2D(*self._poses[i]), self._scans[i],
                                        model=self.model, copy=False)
            self._grid_at.append(self._poses[i].copy())
        self._grid_nodes = len(self._poses)
        return self._grid

    def map_deviation(self) -> np.ndarray:
        """(k,) [m] how far the corrections since the map's last rebuild moved each of the k
        nodes integrated into it: the translation plus the heading change times the node's
        far range (:meth:`best_grid`). Empty before the map is first asked for."""
        k = self._grid_nodes if self._grid is not None else 0
        if k == 0:
            return np.zeros(0)
        now = np.asarray(self._poses[:k], float)
        then = np.asarray(self._grid_at[:k], float)
        return np.hypot(now[:, 0] - then[:, 0], now[:, 1] - then[:, 1]) \
            + np.abs(wrap_angle(now[:, 2] - then[:, 2])) * np.asarray(self._reach[:k], float)

    def best_crop(self, x_min: float, y_min: float, x_max: float, y_max: float) -> LogOddsGrid:
        """The map inside a world rectangle [m] (cell-aligned)."""
        return crop_log_odds_grid(self.best_grid(), x_min, y_min, x_max, y_max)

    def stats(self) -> dict:
        """Counts of the run: matcher evaluations, wide searches, poor matches, loop closures
        (attempted, accepted, rejected, and those that re-placed an aliased match), map rebuilds."""
        return {
            "match_evaluations": int(self.match_evals),
            "wide_searches": int(self.wide_searches),
            "poor_matches": int(self.poor_matches),
            "loop_attempts": int(self.loop_attempts),
            "loop_closures": int(self.loop_closures),
            "loops_rejected": int(self.loops_rejected),
            "edges_overridden": int(self.edges_overridden),
            "map_rebuilds": int(self.map_rebuilds),
            "median_match_score": float(np.median(self.scores)) if self.scores else float("nan"),
        }
