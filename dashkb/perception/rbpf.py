"""Occupancy-grid SLAM with a Rao-Blackwellized particle filter (GMapping).

The method of Grisetti, Stachniss and Burgard (IEEE T-RO 2007), with GMapping's defaults
(:class:`SlamConfig`). Each particle carries a robot pose, a weight, its trajectory and its
own occupancy grid. One step, at each laser scan:

1. **Motion**: every particle's pose is moved by the odometry-measured motion since the
   previous scan, with noise drawn by :func:`sample_motion_model_odometry` (the odometry
   motion model of Thrun, Burgard, Fox, *Probabilistic Robotics* 5.4, with GMapping's four
   noise parameters ``srr, srt, str, stt``). The odometry pose at a scan is the last
   :class:`~dashkb.perception.sensors.Odometry` message before it. (With
   ``motion_per_odometry`` the particles move at every odometry reading instead.)
2. A scan is **processed** only after the odometry has travelled ``linear_update`` [m] or
   turned ``angular_update`` [rad] since the last processed scan (the first scan always);
   other scans only move the particles.
3. **Scan matching**: from its predicted pose, each particle hill-climbs the match score of
   the scan against its own map: moves of +-``match_linear_step`` in x and y and
   +-``match_angular_step`` in heading, keeping the best move while it improves, halving the
   steps when none does, ``match_refinements`` times. The score is
   ``sum_beams exp(-d^2 / (2 match_sigma^2))``, ``d`` the distance from the beam's end point
   to the nearest occupied cell within ``kernel_size`` cells (a likelihood field truncated at
   the kernel, evaluated on demand in the particle's tiles). With ``free_cell_check`` an
   occupied cell only counts when the cell one step before it along the beam is not
   occupied (so a beam does not match the far side of a wall), as GMapping does.
4. **Weights**: the particle's log weight grows by the scan's log-likelihood at the matched
   pose, ``sum_beams -d^2 / (2 likelihood_sigma^2)`` (``null_log_likelihood`` for a beam with
   no occupied cell in reach). The normalised weights are
   ``exp((l_i - l_max) / (obs_sigma_gain * N))``: GMapping's tempering, without which one
   particle would take all the weight at every step.
5. **Resampling** (low variance) when ``N_eff = 1 / sum w^2 < resample_threshold * N``;
   the children share their parent's map tiles (:class:`~dashkb.perception.particle_maps.ParticleMaps`:
   copy-on-write tiles, so resampling copies tables, never grids).
6. **Map update**: each particle ray casts the scan into its own grid at its pose.

The estimate is the trajectory and map of the particle with the highest accumulated
log-likelihood (its ancestry, kept as a tree of per-step poses).

**Bad odometry.** The filter watches its odometry
(:class:`~dashkb.perception.diagnosis.OdometryMonitor`). When there is none (no reading yet,
or fewer readings than half the scans), the scan is processed whatever the thresholds and
the *correlative proposal* moves the particle cloud:
correlative scan matching (:mod:`~dashkb.perception.scan_matching`) of the best particle's
map over a wide window around its prediction (and around its last step repeated, the motion
prior without odometry). The hill climber then refines every particle as before.
``warnings`` report a collapsed match score or an effective sample size that stays low.

The scoring kernels of step 3 are in :mod:`~dashkb.perception.rbpf_kernels`; running a
SLAM over a stream and its outputs are in :mod:`~dashkb.perception.slam`.

Thinned logs. The Radish "corrected" CARMEN logs keep only a subset of the scans (Intel: 910
of about 13.6 thousand; ACES, CSAIL: 440 and 406): consecutive scans are 0.5-1.8 m and up to
1.4 rad apart (Intel: median 1.0 m over its first 300 scans, 0.67 m over all, 0.38 rad).
FR079 is the exception (0.09 m median). What that means:

* GMapping's update thresholds (1 m, 0.5 rad) would drop about half of such a log's scans
  and leave gaps of up to 2-3 m between processed scans; each scan of a thinned log is
  already an "update-worthy" one, so :func:`thinned_log_config` processes every scan. On
  FR079 (dense, 4791 scans) that matters too: with thresholds of 0.5 m / 0.25 rad the filter
  processes one scan in five and the motion noise of five gaps piles up before a match; at a
  cluttered spot where the robot turns in place (scan 794) the matcher then locks on a
  heading 25 deg off and the relative error over the first 1000 scans is 0.43 m; processing
  every scan keeps every match within one small step and gives 0.05 m.
* GMapping moves the particles once per scan, by a draw whose noise is proportional to the
  motion. On a thinned log that is one draw per 0.5-1.8 m gap, which spreads the particles
  much more than the same motion split into the ~15 scan steps of the dense log would
  (variance ~ d^2 against ~ 15 (d / 15)^2 = d^2 / 15): with the default noise, a 1 m gap
  gives 8 deg of heading spread, about three times the actual per-gap odometry error of
  Intel and ACES (3 and 2.6 deg, measured against the corrected poses). Particles that start
  10-20 deg off are then pulled by the matcher into wrong optima, survive GMapping's tempered
  weights and occasionally win (ACES: a 25 deg heading error at scan 236 in the final
  trajectory). The thinned-log configuration applies the motion model at every odometry
  reading instead (``motion_per_odometry``): the logs keep their odometry stream between
  the scans (Intel 16, ACES 18, CSAIL 6, FR079 2 readings per scan), so the noise
  accumulates as on the dense log, per log, with GMapping's own coefficients. On ACES the
  relative error drops from 0.09-0.14 m (three seeds) to 0.077 m (two seeds).
* Even so the matcher must pull the particles back from farther than on a dense log. The
  hill climber's steps can travel any distance, but a match only scores within
  ``kernel_size`` cells of a wall; with GMapping's 1-cell kernel the matcher loses the walls
  and the error is about five times larger on Intel (0.28-0.35 m against 0.05-0.11 m over
  its first 300 scans, three seeds), so the thinned-log configuration widens the kernel to
  2 cells. GMapping's free-cell check does not help there (and costs time), so it is off.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.diagnosis import OdometryMonitor
from dashkb.perception.occupancy import GridMapConfig, LogOddsGrid, log_odds_from_probability
from dashkb.perception.particle_maps import ParticleMaps
from dashkb.perception.rbpf_kernels import ScanBeams, beams_score, climb_beams
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, feed_message, wrap_angle

__all__ = [
    "SlamConfig",
    "thinned_log_config",
    "RbpfSlam",
    "sample_motion_model_odometry",
    "odometry_motion_decomposition",
    "low_variance_resample",
    "effective_sample_size",
]


@dataclass(frozen=True)
class SlamConfig(GridMapConfig):
    """Parameters of the RBPF (GMapping's defaults where GMapping has the parameter). The grid's
    cell size, update thresholds and log-odds are :class:`~dashkb.perception.occupancy.GridMapConfig`'s.

    Attributes:
        particles: number of particles (30).
        resolution: grid cell size [m/cell] (0.05).
        srr: translation noise per translation [m/m] (0.1).
        srt: translation noise per rotation [m/rad] (0.2).
        str: rotation noise per translation [rad/m] (0.1).
        stt: rotation noise per rotation [rad/rad] (0.2). The four are standard deviations
            per unit of motion, as in GMapping; squared they are the alpha coefficients of
            Probabilistic Robotics' odometry model (alpha1 = stt^2, alpha2 = str^2,
            alpha3 = srr^2, alpha4 = srt^2).
        linear_update: process a scan after this much travel [m] (1.0).
        angular_update: ... or this much turning [rad] (0.5).
        motion_per_odometry: apply the motion model at every odometry reading instead of
            once per scan (False: GMapping, which moves the particles at each scan). On a
            thinned log this restores the noise a dense log would accumulate (see the module
            docstring).
        match_linear_step: first hill-climbing step in x and y [m] (0.05).
        match_angular_step: first hill-climbing step in heading [rad] (0.05).
        match_refinements: how many times the steps are halved (5).
        match_sigma: sigma [m] of the match score (0.05).
        likelihood_sigma: sigma [m] of the beam likelihood behind the weights (0.075).
        kernel_size: how far [cells] the search for an occupied cell around an end point
            reaches (1, GMapping's ``kernelSize``).
        free_cell_check: require the cell before a matched occupied cell to be not occupied.
        null_log_likelihood: log-likelihood of a beam with no occupied cell in reach; None:
            the value at a distance of ``kernel_size + 1`` cells.
        min_score: a match at or below this score is rejected (the particle keeps its
            predicted pose) (0, GMapping's ``minimumScore``).
        linear_odometry_reliability: [1/m^2] the matcher multiplies each score by
            ``exp(-linear_odometry_reliability * d^2)``, ``d`` the distance from the
            predicted pose (0: off, GMapping's default).
        angular_odometry_reliability: [1/rad^2] likewise for the heading change (0: off).
        obs_sigma_gain: weight tempering (3, GMapping's ``ogain``).
        resample_threshold: resample when N_eff < this fraction of the particles (0.5).
        beam_skip: use every (beam_skip + 1)-th beam for matching and weighting (0).
        max_match_beams: if set, skip beams further so that at most this many are used for
            matching and weighting (a 0.5 deg laser then matches like a 1 deg one); None: all.
        max_usable_range: beams are cut at this range [m] (GMapping's ``maxUrange``, whose
            default of 80 m is the laser's whole range; 30 m here: the logs' long returns
            are few and cost the most to ray cast).
        no_return_free_range: a beam with no return marks free up to this range [m] (5).
        match_occupied_probability: a cell counts as occupied for matching above this
            occupancy probability (0.5).
        log_odds_hit, log_odds_miss, log_odds_min, log_odds_max: the inverse sensor model
            (see :class:`~dashkb.perception.occupancy.InverseSensorModel`).
        tile: side of the copy-on-write map tiles [cells] (16).
    """

    particles: int = 30
    srr: float = 0.1
    srt: float = 0.2
    str: float = 0.1
    stt: float = 0.2
    linear_update: float = 1.0
    angular_update: float = 0.5
    motion_per_odometry: bool = False
    match_linear_step: float = 0.05
    match_angular_step: float = 0.05
    match_refinements: int = 5
    match_sigma: float = 0.05
    likelihood_sigma: float = 0.075
    kernel_size: int = 1
    free_cell_check: bool = True
    null_log_likelihood: float | None = None
    min_score: float = 0.0
    linear_odometry_reliability: float = 0.0
    angular_odometry_reliability: float = 0.0
    obs_sigma_gain: float = 3.0
    resample_threshold: float = 0.5
    beam_skip: int = 0
    max_match_beams: int | None = None
    max_usable_range: float | None = 30.0
    match_occupied_probability: float = 0.5
    tile: int = 16

    def __post_init__(self) -> None:
        need = self._need
        need(int(self.particles) >= 1, f"particles must be >= 1, got {self.particles}")
        for name in ("srr", "srt", "str", "stt", "min_score",
                     "linear_odometry_reliability", "angular_odometry_reliability"):
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("match_linear_step", "match_angular_step", "match_sigma", "likelihood_sigma",
                     "obs_sigma_gain"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        need(int(self.match_refinements) >= 0, f"match_refinements must be >= 0, got {self.match_refinements}")
        need(0 <= int(self.kernel_size) <= self.tile // 2,
             f"kernel_size must lie in [0, tile / 2 = {self.tile // 2}] cells, got {self.kernel_size}")
        need(int(self.beam_skip) >= 0, f"beam_skip must be >= 0, got {self.beam_skip}")
        need(self.max_match_beams is None or int(self.max_match_beams) >= 1,
             f"max_match_beams must be >= 1 or None, got {self.max_match_beams}")
        need(0 <= self.resample_threshold <= 1, f"resample_threshold must lie in [0, 1], got {self.resample_threshold}")
        need(0 < self.match_occupied_probability < 1,
             f"match_occupied_probability must lie in (0, 1), got {self.match_occupied_probability}")
        need(2 <= self.tile <= 32 and not (self.tile & (self.tile - 1)),
             f"tile must be a power of two in [2, 32], got {self.tile}")
        super().__post_init__()  # the grid's fields and the sensor model

    def usable_range(self) -> float | None:
        """Beams are cut at ``max_usable_range``."""
        return self.max_usable_range

    def null_ll(self) -> float:
        """The log-likelihood given to a beam with no occupied cell in reach."""
        if self.null_log_likelihood is not None:
            return float(self.null_log_likelihood)
        d = (self.kernel_size + 1) * self.resolution
        return -d * d / (2 * self.likelihood_sigma ** 2)


def thinned_log_config(**overrides) -> SlamConfig:
    """The configuration for thinned logs (the Radish corrected CARMEN logs; see the module
    docstring): GMapping's defaults except that every scan is processed (update thresholds
    0), the motion model is applied at every odometry reading, the match kernel is 2 cells
    without the free-cell check, and at most 180 beams are matched (a 0.5 deg laser is
    matched like a 1 deg one).

    Examples:
        >>> c = thinned_log_config(particles=5)
        >>> (c.particles, c.linear_update, c.angular_update, c.motion_per_odometry, c.kernel_size)
        (5, 0.0, 0.0, True, 2)
    """
    base = dict(linear_update=0.0, angular_update=0.0, motion_per_odometry=True, kernel_size=2,
                free_cell_check=False, max_match_beams=180)
    base.update(overrides)
    return SlamConfig(**base)


# -- motion model -----------------------------------------------------------------------------

def odometry_motion_decomposition(odom_from: Pose2D, odom_to: Pose2D) -> tuple[float, float, float]:
    """Split the odometry motion between two poses into (rot1 [rad], trans [m], rot2 [rad]):
    turn by rot1, drive trans, turn by rot2 (Probabilistic Robotics 5.4). Below 1 cm of
    translation rot1 is 0 (the direction of a tiny motion is noise).

    Examples:
        >>> [round(v, 6) for v in odometry_motion_decomposition(Pose2D(0, 0, 0), Pose2D(1, 1, 0))]
        [0.785398, 1.414214, -0.785398]
    """
    dx, dy = odom_to.x - odom_from.x, odom_to.y - odom_from.y
    trans = math.hypot(dx, dy)
    rot1 = float(wrap_angle(math.atan2(dy, dx) - odom_from.theta)) if trans >= 0.01 else 0.0
    rot2 = float(wrap_angle(odom_to.theta - odom_from.theta - rot1))
    return rot1, trans, rot2


def _direction_free(rot: float) -> float:
    # driving backwards is a turn by ~pi and a negative drive: the noise of the turn is
    # taken from the smaller of |rot| and |pi - |rot||
    a = abs(rot)
    return min(a, abs(math.pi - a))


def sample_motion_model_odometry(poses: np.ndarray, odom_from: Pose2D, odom_to: Pose2D, *,
                                 srr: float = 0.1, srt: float = 0.2, str_: float = 0.1,
                                 stt: float = 0.2, rng: np.random.Generator | int | None = None
                                 ) -> np.ndarray:
    """Move poses (N, 3) [m, m, rad] by the odometry motion ``odom_from -> odom_to``, with noise.

    The motion is split into rot1, trans, rot2 (:func:`odometry_motion_decomposition`) and
    each part is perturbed by zero-mean Gaussian noise with standard deviations
    ``sqrt((stt*r1)^2 + (str*t)^2)``, ``sqrt((srr*t)^2 + (srt*r1)^2 + (srt*r2)^2)``,
    ``sqrt((stt*r2)^2 + (str*t)^2)`` (``r1, r2`` the turns, taken direction-free for backward
    motion, ``t`` the drive); the noisy parts are applied in each pose's own frame.

    Returns:
        New poses (N, 3), headings wrapped into (-pi, pi].
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"poses must have shape (N, 3), got {p.shape}")
    for name, v in (("srr", srr), ("srt", srt), ("str", str_), ("stt", stt)):
        if not v >= 0:
            raise InvalidInputError(f"motion noise {name} must be >= 0, got {v}")
    rng = np.random.default_rng(rng)
    rot1, trans, rot2 = odometry_motion_decomposition(odom_from, odom_to)
    r1, r2 = _direction_free(rot1), _direction_free(rot2)
    sd_r1 = math.sqrt((stt * r1) ** 2 + (str_ * trans) ** 2)
    sd_t = math.sqrt((srr * trans) ** 2 + (srt * r1) ** 2 + (srt * r2) ** 2)
    sd_r2 = math.sqrt((stt * r2) ** 2 + (str_ * trans) ** 2)
    n = p.shape[0]
    noise = rng.standard_normal((n, 3))
    h1 = rot1 + sd_r1 * noise[:, 0]
    ht = trans + sd_t * noise[:, 1]
    h2 = rot2 + sd_r2 * noise[:, 2]
    out = np.empty_like(p)
    heading = p[:, 2] + h1
    out[:, 0] = p[:, 0] + ht * np.cos(heading)
    out[:, 1] = p[:, 1] + ht * np.sin(heading)
    out[:, 2] = wrap_angle(heading + h2)
    return out


# -- resampling -------------------------------------------------------------------------------

def effective_sample_size(weights: np.ndarray) -> float:
    """``1 / sum(w^2)`` of normalised weights.

    Examples:
        >>> effective_sample_size(np.full(4, 0.25))
        4.0
    """
    w = np.asarray(weights, dtype=float)
    s = w.sum()
    if w.ndim != 1 or len(w) == 0 or not s > 0 or (w < 0).any():
        raise InvalidInputError("weights must be a non-empty 1-D array of non-negative values with a positive sum")
    w = w / s
    return float(1.0 / np.sum(w * w))


def low_variance_resample(weights: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Indices (N,) drawn by low-variance (systematic) resampling: one uniform offset, N
    equally spaced pointers into the cumulative weights.

    Examples:
        >>> low_variance_resample(np.array([0.0, 1.0, 0.0]), rng=0).tolist()
        [1, 1, 1]
    """
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or len(w) == 0 or (w < 0).any() or not w.sum() > 0:
        raise InvalidInputError("weights must be a non-empty 1-D array of non-negative values with a positive sum")
    rng = np.random.default_rng(rng)
    n = len(w)
    cum = np.cumsum(w / w.sum())
    cum[-1] = 1.0
    pointers = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
    return np.minimum(np.searchsorted(cum, pointers, side="right"), n - 1).astype(np.int64)


# -- the filter -------------------------------------------------------------------------------

class RbpfSlam:
    """The Rao-Blackwellized particle filter, fed one message at a time.

    Args:
        config: parameters (default :class:`SlamConfig()`).
        rng: randomness of the motion model and the resampling.

    Use :meth:`add` (or :meth:`add_odometry` and :meth:`add_scan`) per message; the current
    estimate is :meth:`best_pose`, :meth:`best_grid`, :meth:`best_crop`,
    :meth:`best_trajectory` (= :meth:`trajectory`, the corrected pose of every processed scan,
    as :class:`~dashkb.perception.pose_graph.GraphSlam` has it). ``warnings`` lists
    ``{"scan", "message"}`` where the filter seemed lost.
    """

    method = "rbpf"

    def __init__(self, config: SlamConfig | None = None, rng: np.random.Generator | int | None = None) -> None:
        self.config = config or SlamConfig()
        self.rng = np.random.default_rng(rng)
        c = self.config
        self.model = c.sensor_model()
        self.n = int(c.particles)
        self.maps = ParticleMaps(self.n, c.resolution, tile=c.tile, model=self.model,
                                 occupied_log_odds=log_odds_from_probability(c.match_occupied_probability))
        self.poses = np.zeros((self.n, 3))
        self.log_w = np.zeros(self.n)
        self.cum_ll = np.zeros(self.n)
        self.weights = np.full(self.n, 1.0 / self.n)
        self._odom: Pose2D | None = None       # latest odometry pose
        self._odom_prev: Pose2D | None = None  # odometry pose at the previous scan
        self._travel = 0.0
        self._turn = 0.0
        self._node_poses: list[np.ndarray] = []
        self._node_parents: list[np.ndarray] = []
        self._last_node = np.full(self.n, -1, np.int64)
        self.scans = 0
        self.processed = 0
        self.resamples = 0
        self.match_evals = 0
        self.neff = float(self.n)
        self.slam_s = 0.0
        self.warnings: list[dict] = []
        self.monitor = OdometryMonitor()
        self.proposals = 0
        self._prev_best: np.ndarray | None = None
        self._last_step: np.ndarray | None = None
        self._low_neff_run = 0
        self._scores: list[float] = []
        self._collapsed = False

    # -- messages ------------------------------------------------------------------------------
    def add(self, msg: LaserScan | Odometry) -> bool:
        """Feed one message; returns True when it was a scan that was processed."""
        return feed_message(self, msg)

    def add_odometry(self, odom: Odometry) -> None:
        """Record an odometry reading (the pose used for the next scan); with
        ``motion_per_odometry`` (after the first scan) move the particles by it."""
        self._odom = odom.pose
        self.monitor.add(odom)
        if self.config.motion_per_odometry and self.processed > 0:
            t0 = time.process_time()
            self._move_to(odom.pose)
            self.slam_s += time.process_time() - t0

    def _move_to(self, odom: Pose2D) -> None:
        """Move the particles by the odometry motion from the last pose they were moved to."""
        c = self.config
        prev = self._odom_prev
        if prev is not None and (odom.x != prev.x or odom.y != prev.y or odom.theta != prev.theta):
            self.poses = sample_motion_model_odometry(self.poses, prev, odom, srr=c.srr, srt=c.srt,
                                                      str_=c.str, stt=c.stt, rng=self.rng)
            self._travel += math.hypot(odom.x - prev.x, odom.y - prev.y)
            self._turn += abs(float(wrap_angle(odom.theta - prev.theta)))
        self._odom_prev = odom

    def add_scan(self, scan: LaserScan) -> bool:
        """Move the particles by the odometry since the previous scan; process the scan when
        the filter has travelled or turned enough (the first scan always). Returns whether
        the scan was processed."""
        t0 = time.process_time()
        c = self.config
        self.scans += 1
        self.monitor.add(scan)
        # only a missing odometry uses the correlative proposal: treating "stale" scans so
        # (Intel's odometry pauses while the robot stands) made Intel 0.129 m against 0.057 m
        status = "none" if self.monitor.status(scan) == "none" else "ok"
        odom = self._odom if self._odom is not None else (self._odom_prev or Pose2D(0.0, 0.0, 0.0))
        first = self.processed == 0
        if first:
            self.poses[:] = odom.as_array()
            self._odom_prev = odom
            self.maps.integrate_all(Pose2D(*self.poses[0]), scan)
            self._record_nodes()
            self.processed += 1
            self.slam_s += time.process_time() - t0
            return True
        if status == "ok":
            self._move_to(odom)
            if self._travel < c.linear_update and self._turn < c.angular_update:
                self.slam_s += time.process_time() - t0
                return False
        else:
            self._odom_prev = odom
        self._travel = 0.0
        self._turn = 0.0
        beams = ScanBeams(scan, c, self.model)
        self._propose(scan, beams, status)
        self._match_and_weigh(beams)
        self.monitor.consumed()
        self._record_nodes()
        b = self.best_index
        if self._prev_best is not None:
            self._last_step = Pose2D(*self._prev_best).inverse().compose(Pose2D(*self.poses[b])).as_array()
        self._prev_best = self.poses[b].copy()
        if self.neff < c.resample_threshold * self.n:
            idx = low_variance_resample(self.weights, self.rng)
            self._resample(idx)
        sensors, ends = beams.world_many(self.poses)
        self.maps.integrate_many(sensors, ends, beams.is_hit)
        self.processed += 1
        self.slam_s += time.process_time() - t0
        return True

    # -- internals -----------------------------------------------------------------------------
    def _propose(self, scan: LaserScan, beams: ScanBeams, status: str) -> None:
        """The correlative proposal: when the odometry is missing, the best particle's map is
        searched over the wide window (:class:`~dashkb.perception.pose_graph.GraphSlamConfig`'s
        ``wide_linear`` x ``wide_angular``) around its prediction, and without odometry also
        around the motion prior (its last step again); the particle cloud is moved rigidly so
        that the best particle stands at the match. The hill climber then refines each
        particle as usual."""
        from dashkb.perception.pose_graph import GraphSlamConfig
        from dashkb.perception.scan_matching import correlative_match, correlative_table_from_grid, scan_points

        c = self.config
        b = self.best_index
        pred = self.poses[b].copy()
        if status == "ok":
            return
        g = GraphSlamConfig()
        reach = min(c.max_usable_range or 30.0, scan.range_max, 30.0) + g.wide_linear
        crop = self.maps.crop(b, pred[0] - reach, pred[1] - reach, pred[0] + reach, pred[1] + reach)
        table = correlative_table_from_grid(crop, occupied_log_odds=float(self.maps.occupied_log_odds))
        pts = scan_points(scan, max_range=min(c.max_usable_range or 30.0, 30.0), min_spacing=2 * c.resolution)
        centres = [pred]
        if status != "ok" and self._last_step is not None:
            centres.insert(0, Pose2D(*pred).compose(Pose2D(*self._last_step)).as_array())
        best = None
        for ctr in centres:
            m = correlative_match(table, pts, ctr, g.wide_linear, g.wide_angular)
            if best is None or m.score > best.score:
                best = m
        self.proposals += 1
        if best.score < g.poor_score:
            return
        # move the cloud rigidly: T = match (+) pred^-1
        t = Pose2D(*best.as_array()).compose(Pose2D(*pred).inverse())
        ct, st = math.cos(t.theta), math.sin(t.theta)
        x, y = self.poses[:, 0].copy(), self.poses[:, 1].copy()
        self.poses[:, 0] = t.x + ct * x - st * y
        self.poses[:, 1] = t.y + st * x + ct * y
        self.poses[:, 2] = wrap_angle(self.poses[:, 2] + t.theta)

    def _match_and_weigh(self, beams: ScanBeams) -> None:
        c = self.config
        res = c.resolution
        ox, oy = self.maps.origin
        inv2s2 = res * res / (2 * c.match_sigma ** 2)
        inv2l2 = res * res / (2 * c.likelihood_sigma ** 2)
        null_ll = c.null_ll()
        ll = np.zeros(self.n)
        scores = np.zeros(self.n)
        for i in range(self.n):
            table = self.maps.tables[i]
            x0 = (self.poses[i, 0] - ox) / res
            y0 = (self.poses[i, 1] - oy) / res
            th0 = self.poses[i, 2]
            if len(beams.bx) == 0:
                continue
            x, y, th, score, evals = climb_beams(
                table, self.maps.bits, self.maps.shift, beams.bx, beams.by, beams.fx, beams.fy,
                x0, y0, th0, c.match_linear_step / res, c.match_angular_step, int(c.match_refinements),
                int(c.kernel_size), bool(c.free_cell_check), inv2s2, inv2l2, null_ll,
                c.linear_odometry_reliability * res * res, c.angular_odometry_reliability)
            self.match_evals += evals
            scores[i] = score
            if score > c.min_score:
                self.poses[i] = (x * res + ox, y * res + oy, float(wrap_angle(th)))
                x0, y0, th0 = x, y, th
            _, l = beams_score(table, self.maps.bits, self.maps.shift, beams.bx, beams.by, beams.fx, beams.fy,
                          x0, y0, th0, int(c.kernel_size), bool(c.free_cell_check),
                          inv2s2, inv2l2, null_ll)
            ll[i] = l
        self.log_w += ll
        self.cum_ll += ll
        gain = 1.0 / (c.obs_sigma_gain * self.n)
        w = np.exp(gain * (self.log_w - self.log_w.max()))
        self.weights = w / w.sum()
        self.neff = float(1.0 / np.sum(self.weights ** 2))
        self._self_check(float(scores.max()) / max(len(beams.bx), 1))

    def _self_check(self, score: float) -> None:
        """Warn when the best match score collapses (below a third of the median of the
        previous scores) or N_eff stays below a quarter of the particles for 10 scans."""
        scan = int(self.scans - 1)
        if len(self._scores) >= 10:
            med = float(np.median(self._scores[-100:]))
            collapsed = score < med / 3.0
            if collapsed and not self._collapsed:
                self.warnings.append({"scan": scan, "message": f"scan match score collapsed to {score:.2f} "
                                                               f"per beam (median so far {med:.2f})"})
            self._collapsed = collapsed
        self._scores.append(score)
        self._low_neff_run = self._low_neff_run + 1 if self.neff < 0.25 * self.n else 0
        if self._low_neff_run == 10:
            self.warnings.append({"scan": scan, "message": f"effective sample size below {0.25 * self.n:.1f} "
                                                           f"for 10 processed scans (now {self.neff:.1f})"})

    def _record_nodes(self) -> None:
        self._node_poses.append(self.poses.copy())
        self._node_parents.append(self._last_node.copy())
        self._last_node = np.arange(self.n, dtype=np.int64)

    def _resample(self, idx: np.ndarray) -> None:
        self.poses = self.poses[idx].copy()
        self.cum_ll = self.cum_ll[idx].copy()
        self.log_w = np.zeros(self.n)
        self.weights = np.full(self.n, 1.0 / self.n)
        self._last_node = self._last_node[idx].copy()
        self.maps.resample(idx)
        self.resamples += 1

    # -- estimates -----------------------------------------------------------------------------
    @property
    def best_index(self) -> int:
        """The particle with the highest accumulated log-likelihood."""
        return int(np.argmax(self.cum_ll))

    def best_pose(self) -> Pose2D:
        """The best particle's current pose."""
        return Pose2D(*self.poses[self.best_index])

    def best_grid(self) -> LogOddsGrid:
        """The best particle's whole map."""
        return self.maps.grid(self.best_index)

    def best_crop(self, x_min: float, y_min: float, x_max: float, y_max: float) -> LogOddsGrid:
        """The best particle's map inside a world rectangle [m] (cell-aligned)."""
        return self.maps.crop(self.best_index, x_min, y_min, x_max, y_max)

    def stats(self) -> dict:
        """Counts of the run: tiles, copies, matcher evaluations, the final N_eff."""
        return {
            "tiles_in_use": self.maps.tiles_in_use(),
            "tiles_allocated": int(self.maps.copies),
            "map_memory_bytes": self.maps.memory_bytes(),
            "match_evaluations": int(self.match_evals),
            "final_neff": float(self.neff),
            "correlative_proposals": int(self.proposals),
        }

    def trajectory(self) -> np.ndarray:
        """(K, 3) the corrected poses of every processed scan: the best particle's ancestry."""
        return self.best_trajectory()

    def best_trajectory(self) -> np.ndarray:
        """(K, 3) poses of the best particle at every processed scan (its ancestry)."""
        k = len(self._node_poses)
        out = np.zeros((k, 3))
        node = int(self._last_node[self.best_index])
        for step in range(k - 1, -1, -1):
            out[step] = self._node_poses[step][node]
            node = int(self._node_parents[step][node])
        return out
