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

The other SLAM of the package is the pose graph of :mod:`~dashkb.perception.pose_graph`;
:func:`run_slam` runs either, :func:`default_slam_config` is what ``dashkb map`` runs.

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
from dataclasses import dataclass, field, replace

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.diagnosis import OdometryMonitor
from dashkb.perception.occupancy import (
    GridMapConfig,
    InverseSensorModel,
    LogOddsGrid,
    log_odds_from_probability,
    njit,
)
from dashkb.perception.particle_maps import ParticleMaps
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream, wrap_angle

__all__ = [
    "SlamConfig",
    "thinned_log_config",
    "SlamResult",
    "RbpfSlam",
    "run_slam",
    "make_slam",
    "default_slam_config",
    "sample_motion_model_odometry",
    "odometry_motion_decomposition",
    "low_variance_resample",
    "effective_sample_size",
    "match_scan",
    "slam_summary",
    "draw_slam_map",
    "write_slam_outputs",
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
        raise InvalidInputError(f"weights must be a non-empty 1-D array of non-negative values with a positive sum")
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


# -- scan matching kernels ---------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _row_bits_slow(table, bits, shift, mask, r, c0, w):
    """:func:`_row_bits` cell by cell (for windows at the border of the map)."""
    out = np.int64(0)
    if r < 0 or (r >> shift) >= table.shape[0]:
        return out
    ty = r >> shift
    lr = r & mask
    for i in range(w):
        c = c0 + i
        if c < 0 or (c >> shift) >= table.shape[1]:
            continue
        t = table[ty, c >> shift]
        if t >= 0 and (np.int64(bits[t, lr]) >> (c & mask)) & 1:
            out |= np.int64(1) << i
    return out


@njit(cache=True, nogil=True, inline="always")
def _row_bits(table, bits, shift, mask, r, c0, w):
    """Occupancy bits of the cells (r, c0 .. c0 + w - 1) of one particle's map: bit i for
    cell (r, c0 + i); cells outside the map or never observed are 0. ``w <= tile + 1``: the
    window spans at most two tiles, whose bit rows are joined without branches."""
    if r < 0:
        return np.int64(0)
    ty = r >> shift
    if ty >= table.shape[0]:
        return np.int64(0)
    tx = c0 >> shift
    if c0 < 0 or tx + 1 >= table.shape[1]:
        return _row_bits_slow(table, bits, shift, mask, r, c0, w)
    lr = r & mask
    t = table[ty, tx]
    lo = np.int64(bits[t, lr]) if t >= 0 else np.int64(0)
    t2 = table[ty, tx + 1]
    hi = np.int64(bits[t2, lr]) if t2 >= 0 else np.int64(0)
    both = lo | (hi << (mask + 1))
    return (both >> (c0 & mask)) & ((np.int64(1) << w) - 1)


@njit(cache=True, nogil=True, inline="always")
def _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, k):
    """Smallest squared distance [cells^2] from (px, py) to the centre of a matching cell in
    the (2k+1) x (2k+1) block around cell (ir, ic) (1e30 if none). A cell matches when it is
    occupied and, with ``check``, the cell (dfr, dfc) from it is not."""
    best = 1e30
    w = 2 * k + 1
    for dr in range(-k, k + 1):
        r = ir + dr
        row = _row_bits(table, bits, shift, mask, r, ic - k, w)
        if row == 0:
            continue
        ddy = r + 0.5 - py
        for i in range(w):
            if (row >> i) & 1:
                c = ic - k + i
                if check and _row_bits(table, bits, shift, mask, r + dfr, c + dfc, 1) != 0:
                    continue
                ddx = c + 0.5 - px
                d2 = ddx * ddx + ddy * ddy
                if d2 < best:
                    best = d2
    return best


@njit(cache=True, nogil=True)
def _score(table, bits, shift, bx, by, fx, fy, x, y, th, kernel, free_check,
           inv2s2, inv2l2, null_ll):
    """(score, log-likelihood) of beams (robot frame, cell units) at pose (cell units, rad).

    For each end point the nearest matching cell (occupied, and with ``free_check`` the cell
    one step before it along the beam not occupied) is searched in the 3 x 3 cells around
    the end point's cell, then in the 5 x 5 block, ... up to (2 kernel + 1)^2 cells, a wider
    block only when the best so far is farther than any cell outside the previous one can
    be (k - 0.5 cells for block k), so the search is exact. The occupancy comes from the
    maps' bit rows, a row of the block at a time."""
    mask = (1 << shift) - 1
    co = math.cos(th)
    si = math.sin(th)
    score = 0.0
    ll = 0.0
    n = bx.shape[0]
    for j in range(n):
        px = x + co * bx[j] - si * by[j]
        py = y + si * bx[j] + co * by[j]
        ic = int(math.floor(px))
        ir = int(math.floor(py))
        dfc = 0
        dfr = 0
        if free_check:
            qx = x + co * fx[j] - si * fy[j]
            qy = y + si * fx[j] + co * fy[j]
            dfc = int(math.floor(qx)) - ic
            dfr = int(math.floor(qy)) - ir
        check = free_check and (dfc != 0 or dfr != 0)
        best = _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, 1 if kernel >= 1 else 0)
        for k in range(2, kernel + 1):
            lim = k - 0.5
            if best <= lim * lim:
                break
            d2 = _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, k)
            if d2 < best:
                best = d2
        if best < 1e29:
            score += math.exp(-best * inv2s2)
            ll += -best * inv2l2
        else:
            ll += null_ll
    return score, ll


@njit(cache=True, nogil=True)
def _optimize(table, bits, shift, bx, by, fx, fy, x, y, th, lstep, astep, refinements,
              kernel, free_check, inv2s2, inv2l2, null_ll, lin_rel, ang_rel):
    """Hill climbing from (x, y, th) (cell units, rad). Returns (x, y, th, score, evals).

    Each score is multiplied by GMapping's odometry gain
    ``exp(-ang_rel dth^2 - lin_rel dxy^2)`` of the deviation from the start (``lin_rel`` per
    cell^2 here)."""
    x0, y0, th0 = x, y, th
    cur_s, _ = _score(table, bits, shift, bx, by, fx, fy, x, y, th, kernel, free_check,
                      inv2s2, inv2l2, null_ll)
    evals = 1
    best_s = -1.0
    ref = 0
    skip = -1
    it = 0
    while True:
        if best_s >= cur_s:
            ref += 1
            lstep *= 0.5
            astep *= 0.5
        best_s = cur_s
        moved = -1
        bxp, byp, btp = x, y, th
        for m in range(6):
            if m == skip:
                continue  # the move back to where the last accepted move came from
            cx, cy, ct = x, y, th
            if m == 0:
                cx += lstep
            elif m == 1:
                cx -= lstep
            elif m == 2:
                cy += lstep
            elif m == 3:
                cy -= lstep
            elif m == 4:
                ct += astep
            else:
                ct -= astep
            s, _ = _score(table, bits, shift, bx, by, fx, fy, cx, cy, ct, kernel, free_check,
                          inv2s2, inv2l2, null_ll)
            if lin_rel > 0 or ang_rel > 0:
                s *= math.exp(-ang_rel * (ct - th0) ** 2 - lin_rel * ((cx - x0) ** 2 + (cy - y0) ** 2))
            evals += 1
            if s > cur_s:
                cur_s = s
                bxp, byp, btp = cx, cy, ct
                moved = m
        skip = -1 if moved < 0 else moved ^ 1
        x, y, th = bxp, byp, btp
        it += 1
        if not (cur_s > best_s or ref < refinements) or it > 500:
            break
    return x, y, th, cur_s, evals


# -- the filter -------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SlamResult:
    """What :func:`run_slam` returns.

    Attributes:
        timestamps: (K,) [s] of the processed scans.
        poses: (K, 3) [m, m, rad] the estimated robot poses at the processed scans (the best
            particle's trajectory, in the map frame = the odometry frame at the first scan).
        odometry: (K, 3) the odometry poses at the processed scans.
        reference: (K, 3) the reference poses at the processed scans, or None when the source
            has none (rows are NaN for scans without one).
        reference_path: (K,) [m] distance travelled along the reference trajectory (over
            every scan of the stream) up to each processed scan, or None.
        scan_indices: (K,) index of each processed scan among all scans of the stream.
        grid: the best particle's map.
        scans: number of scans read.
        processed: number of scans processed (matched and integrated).
        wall_s: wall time of the whole run [s] (reading the source included).
        slam_s: CPU time (of the process) spent in the filter [s].
        ms_per_scan: filter CPU time per processed scan [ms] (motion-only scans included in
            the time, not in the count).
        resamples: how many times the filter resampled.
        neff: (K,) effective sample size after each processed scan.
        config: the configuration used (a :class:`SlamConfig` or a
            :class:`~dashkb.perception.pose_graph.GraphSlamConfig`).
        stats: further counts (tiles, copies, matcher evaluations; loop closures).
        warnings: ``{"scan": int, "message": str}`` where the SLAM seemed lost (match scores
            collapsed, the effective sample size stayed low, a closure was rejected).
        method: ``"rbpf"``, ``"graph"``, or ``"poses"`` (the user's own poses, no SLAM).
    """

    timestamps: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray
    reference: np.ndarray | None
    reference_path: np.ndarray | None
    scan_indices: np.ndarray
    grid: LogOddsGrid
    scans: int
    processed: int
    wall_s: float
    slam_s: float
    ms_per_scan: float
    resamples: int
    neff: np.ndarray
    config: SlamConfig
    stats: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    method: str = "rbpf"


class _ScanBeams:
    """The beams of one scan in the robot frame: for matching (cell units) and integration."""

    def __init__(self, scan: LaserScan, config: SlamConfig, model: InverseSensorModel) -> None:
        from dashkb.perception.occupancy import beam_segments

        origin = Pose2D(0.0, 0.0, 0.0)
        sensor, ends, is_hit, idx = beam_segments(origin, scan, model)
        self.sensor = sensor  # sensor position in the robot frame
        self.ends = ends
        self.is_hit = is_hit
        self.sensor_theta = scan.sensor_offset.theta
        # matching beams: the returned, uncut ones, every (beam_skip + 1)-th
        hit_idx = np.flatnonzero(is_hit)
        step = int(config.beam_skip) + 1
        if config.max_match_beams is not None:
            step = max(step, -(-len(hit_idx) // int(config.max_match_beams)))
        sel = hit_idx[::step]
        res = config.resolution
        e = ends[sel]
        d = e - sensor[None, :]
        norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        f = e - d / norm[:, None] * res
        self.bx = np.ascontiguousarray(e[:, 0] / res)
        self.by = np.ascontiguousarray(e[:, 1] / res)
        self.fx = np.ascontiguousarray(f[:, 0] / res)
        self.fy = np.ascontiguousarray(f[:, 1] / res)

    def world_many(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor positions (n, 2) and beam ends (n, k, 2) [m] for robot poses (n, 3)."""
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        sx, sy = self.sensor
        sensors = np.stack([poses[:, 0] + c * sx - s * sy, poses[:, 1] + s * sx + c * sy], axis=1)
        ex, ey = self.ends[:, 0][None, :], self.ends[:, 1][None, :]
        ends = np.stack([poses[:, 0:1] + c[:, None] * ex - s[:, None] * ey,
                         poses[:, 1:2] + s[:, None] * ex + c[:, None] * ey], axis=2)
        return sensors, ends

    def world(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])
        sensor = rot @ self.sensor + pose[:2]
        ends = self.ends @ rot.T + pose[:2]
        return sensor, ends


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
        if isinstance(msg, Odometry):
            self.add_odometry(msg)
            return False
        if isinstance(msg, LaserScan):
            return self.add_scan(msg)
        raise InvalidInputError(f"a message must be a LaserScan or an Odometry, got {type(msg).__name__}")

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
        beams = _ScanBeams(scan, c, self.model)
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
    def _propose(self, scan: LaserScan, beams: _ScanBeams, status: str) -> None:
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

    def _match_and_weigh(self, beams: _ScanBeams) -> None:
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
            x, y, th, score, evals = _optimize(
                table, self.maps.bits, self.maps.shift, beams.bx, beams.by, beams.fx, beams.fy,
                x0, y0, th0, c.match_linear_step / res, c.match_angular_step, int(c.match_refinements),
                int(c.kernel_size), bool(c.free_cell_check), inv2s2, inv2l2, null_ll,
                c.linear_odometry_reliability * res * res, c.angular_odometry_reliability)
            self.match_evals += evals
            scores[i] = score
            if score > c.min_score:
                self.poses[i] = (x * res + ox, y * res + oy, float(wrap_angle(th)))
                x0, y0, th0 = x, y, th
            _, l = _score(table, self.maps.bits, self.maps.shift, beams.bx, beams.by, beams.fx, beams.fy,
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


def default_slam_config(method: str = "graph", **overrides):
    """The configuration ``dashkb map --slam METHOD`` runs with no preset: ``"graph"``, the
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig` defaults; ``"rbpf"``,
    :func:`thinned_log_config` (every scan processed: right for thinned logs and dense ones
    alike, see the module docstring)."""
    from dashkb.perception.pose_graph import GraphSlamConfig

    if method == "graph":
        return GraphSlamConfig(**overrides)
    if method == "rbpf":
        return thinned_log_config(**overrides)
    raise InvalidInputError(f"method must be 'graph' or 'rbpf', got {method!r}")


def make_slam(config=None, rng: np.random.Generator | int | None = 0):
    """The SLAM a configuration describes: :class:`RbpfSlam` for a :class:`SlamConfig` (or
    None), :class:`~dashkb.perception.pose_graph.GraphSlam` for a
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig`."""
    from dashkb.perception.pose_graph import GraphSlam, GraphSlamConfig

    if isinstance(config, GraphSlamConfig):
        return GraphSlam(config, rng)
    if config is not None and not isinstance(config, SlamConfig):
        raise InvalidInputError(f"config must be a SlamConfig or a GraphSlamConfig, got {type(config).__name__}")
    return RbpfSlam(config, rng)


def run_slam(stream: SensorStream, config=None, *,
             rng: np.random.Generator | int | None = 0, progress: bool = True,
             max_scans: int | None = None) -> SlamResult:
    """Run a SLAM over a whole stream: the RBPF, or the graph SLAM for a
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig` (:func:`make_slam`).

    Args:
        stream: the source (scans and odometry in time order). Reference poses of the scans
            are recorded for evaluation only; the filter never reads them.
        config: parameters (default GMapping's, :class:`SlamConfig()`).
        rng: randomness (default seed 0, so runs repeat).
        progress: show a tqdm progress bar on stderr (scans read) when stderr is a terminal.
        max_scans: stop after this many scans.

    Returns:
        A :class:`SlamResult`.
    """
    from dashkb.perception.io import progress_bar

    if max_scans is not None and int(max_scans) < 1:
        raise InvalidInputError(f"max_scans must be >= 1, got {max_scans}")
    slam = make_slam(config, rng)
    t0 = time.perf_counter()
    total = stream.meta.get("scans") if isinstance(getattr(stream, "meta", None), dict) else None
    if max_scans is not None and isinstance(total, int):
        total = min(total, int(max_scans))
    bar = progress_bar(total, unit="scan", desc="slam", enabled=progress)
    ts, odo, ref, path_at, idxs, neffs = [], [], [], [], [], []
    path = 0.0
    prev_ref: Pose2D | None = None
    any_ref = False
    last_odom: Pose2D | None = None
    try:
        for msg in stream:
            if isinstance(msg, Odometry):
                slam.add_odometry(msg)
                last_odom = msg.pose
                continue
            if not isinstance(msg, LaserScan):
                continue
            if msg.reference_pose is not None:
                if prev_ref is not None:
                    path += math.hypot(msg.reference_pose.x - prev_ref.x, msg.reference_pose.y - prev_ref.y)
                prev_ref = msg.reference_pose
            index = slam.scans
            if slam.add_scan(msg):
                ts.append(msg.timestamp)
                o = last_odom if last_odom is not None else Pose2D(0.0, 0.0, 0.0)
                odo.append(o.as_array())
                if msg.reference_pose is not None:
                    any_ref = True
                    ref.append(msg.reference_pose.as_array())
                else:
                    ref.append(np.full(3, np.nan))
                path_at.append(path)
                idxs.append(index)
                neffs.append(slam.neff)
                bar.set_postfix(processed=slam.processed, neff=f"{slam.neff:.1f}", refresh=False)
            bar.update(1)
            if max_scans is not None and slam.scans >= max_scans:
                break
    finally:
        bar.close()
    if slam.processed == 0:
        problems = len(getattr(stream, "problems", ()) or ())
        skipped = f" ({problems} malformed message{'s' * (problems != 1)} skipped)" if problems else ""
        raise FileFormatError(f"no laser scans to map: the source holds {slam.scans} usable scans{skipped}",
                              path=str(getattr(stream, "source", "") or "") or None)
    poses = slam.best_trajectory()
    neff_hist = np.array(neffs, float)
    t_map = time.process_time()
    grid = slam.best_grid()  # the graph rebuilds its map here: counted in the SLAM's time
    slam.slam_s += time.process_time() - t_map
    wall = time.perf_counter() - t0
    stats = slam.stats()
    k = len(ts)
    return SlamResult(
        timestamps=np.array(ts, float),
        poses=poses,
        odometry=np.array(odo, float).reshape(k, 3),
        reference=np.array(ref, float).reshape(k, 3) if any_ref else None,
        reference_path=np.array(path_at, float) if any_ref else None,
        scan_indices=np.array(idxs, np.int64),
        grid=grid,
        scans=slam.scans,
        processed=slam.processed,
        wall_s=wall,
        slam_s=slam.slam_s,
        ms_per_scan=1000.0 * slam.slam_s / max(slam.processed, 1),
        resamples=slam.resamples,
        neff=neff_hist,
        config=slam.config,
        stats=stats,
        warnings=list(slam.warnings),
        method=slam.method,
    )


def match_scan(grid: LogOddsGrid, scan: LaserScan, initial: Pose2D, config: SlamConfig | None = None
               ) -> tuple[Pose2D, float]:
    """Hill-climb the pose of one scan against a fixed grid from ``initial`` (the matcher of
    the filter, on its own). Returns ``(pose, score)``.
    """
    c = config or SlamConfig()
    if abs(grid.resolution - c.resolution) > 1e-12:
        c = replace(c, resolution=grid.resolution)
    pm = ParticleMaps(1, grid.resolution, tile=c.tile, model=c.sensor_model(),
                      occupied_log_odds=log_odds_from_probability(c.match_occupied_probability))
    pm.load_grid(grid)
    beams = _ScanBeams(scan, c, c.sensor_model())
    res = grid.resolution
    ox, oy = pm.origin
    if len(beams.bx) == 0:
        return initial, 0.0
    x, y, th, score, _ = _optimize(
        pm.tables[0], pm.bits, pm.shift, beams.bx, beams.by, beams.fx, beams.fy,
        (initial.x - ox) / res, (initial.y - oy) / res, initial.theta, c.match_linear_step / res,
        c.match_angular_step, int(c.match_refinements), int(c.kernel_size), bool(c.free_cell_check),
        res * res / (2 * c.match_sigma ** 2), res * res / (2 * c.likelihood_sigma ** 2), c.null_ll(),
        c.linear_odometry_reliability * res * res, c.angular_odometry_reliability)
    return Pose2D(x * res + ox, y * res + oy, th), float(score)


# -- outputs (what `dashkb map` writes) --------------------------------------------------------

def slam_summary(result: SlamResult, *, min_distance: float = 1.0, max_distance: float = 10.0) -> dict:
    """The figures of a run, as ``dashkb map --json`` writes them: ``method`` (``"rbpf"`` or
    ``"graph"``), ``scans``, ``processed``,
    ``wall_s``, ``ms_per_scan`` (filter CPU time per processed scan [ms]), ``ms_per_scan_wall``
    (wall time of the whole run per processed scan), ``particles``, ``resolution``,
    ``resamples``, ``stats``, ``warnings`` (``{"scan", "message"}``), and, when the source has reference poses, ``slam`` and
    ``odometry``: ``{"trans_err_m": {"mean", "std"}, "rot_err_deg": {"mean", "std"}, "pairs"}``
    (relative pose errors on pairs of processed scans 1 to 10 m apart along the reference
    path; :mod:`dashkb.perception.evaluation`)."""
    from dashkb.perception.evaluation import relative_pose_errors

    out = {
        "method": result.method,
        "scans": int(result.scans),
        "processed": int(result.processed),
        "wall_s": float(result.wall_s),
        "ms_per_scan": float(result.ms_per_scan),
        "ms_per_scan_wall": 1000.0 * float(result.wall_s) / max(int(result.processed), 1),
        "particles": int(result.config.particles) if hasattr(result.config, "particles") else None,
        "resolution": float(result.config.resolution),
        "resamples": int(result.resamples),
        "stats": dict(result.stats),
        "warnings": [dict(w) for w in result.warnings],
    }
    if result.reference is not None:
        kw = dict(min_distance=min_distance, max_distance=max_distance)
        out["slam"] = relative_pose_errors(result.poses, result.reference, result.reference_path, **kw).as_dict()
        out["odometry"] = relative_pose_errors(result.odometry, result.reference, result.reference_path, **kw).as_dict()
    return out


def _aligned_reference(result: SlamResult) -> np.ndarray | None:
    """The reference trajectory moved rigidly so that its first pose is the estimate's."""
    if result.reference is None or len(result.poses) == 0:
        return None
    ref = result.reference
    ok = np.flatnonzero(np.isfinite(ref).all(axis=1))
    if len(ok) == 0:
        return None
    k = ok[0]
    t = Pose2D(*result.poses[k]).compose(Pose2D(*ref[k]).inverse())
    out = np.full_like(ref, np.nan)
    out[ok, :2] = t.transform_points(ref[ok, :2])
    out[ok, 2] = wrap_angle(ref[ok, 2] + t.theta)
    return out


def draw_slam_map(result: SlamResult, path, *, dpi: int = 100) -> None:
    """Draw the best particle's map with the estimated trajectory (and the reference one,
    aligned at the first processed scan, where the source has it) as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from dashkb.perception.io import atomic_write
    from dashkb.perception.occupancy import occupancy_map_from_log_odds

    grid = occupancy_map_from_log_odds(result.grid)
    rgb = np.full(grid.shape + (3,), 0.78)
    rgb[grid.cells == 0] = 1.0
    rgb[grid.cells == 1] = 0.0
    h, w = grid.shape
    scale = max(w, h) / 1200.0 if max(w, h) > 1200 else 1.0
    fig = Figure(figsize=(max(4.0, w / 100.0 / scale), max(4.0, h / 100.0 / scale)), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0.02, 0.02, 0.96, 0.96])
    if h and w:
        ax.imshow(rgb, origin="lower", extent=grid.extent, interpolation="nearest")
    ref = _aligned_reference(result)
    if ref is not None:
        ax.plot(ref[:, 0], ref[:, 1], "-", color="#3cb44b", lw=1.0, label="reference")
    if len(result.poses):
        ax.plot(result.poses[:, 0], result.poses[:, 1], "-", color="#e41a1c", lw=1.0, label="SLAM")
        ax.plot(result.poses[:1, 0], result.poses[:1, 1], "o", color="#e41a1c", ms=4)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if ref is not None:
        ax.legend(loc="upper right", fontsize=8)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))


def write_slam_outputs(result: SlamResult, out_dir, *, stem: str = "map") -> dict:
    """Write a run's map (ROS map_server pair ``<stem>.yaml`` + ``<stem>.pgm``), the PNG
    ``<stem>.png`` with the trajectory drawn, and the estimated trajectory
    ``trajectory.csv`` (``timestamp,x,y,theta``, one row per processed scan) into a folder.
    Returns the paths written."""
    from pathlib import Path

    from dashkb.perception.io import atomic_write_text
    from dashkb.perception.maps import save_map_yaml
    from dashkb.perception.occupancy import occupancy_map_from_log_odds

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = occupancy_map_from_log_odds(result.grid, name=stem)
    yaml_path = save_map_yaml(grid, out / f"{stem}.yaml")
    png = out / f"{stem}.png"
    draw_slam_map(result, png)
    lines = ["timestamp,x,y,theta"]
    for t, (x, y, th) in zip(result.timestamps.tolist(), result.poses.tolist()):
        lines.append(f"{t!r},{x:.6f},{y:.6f},{th:.6f}")
    csv = atomic_write_text(out / "trajectory.csv", "\n".join(lines) + "\n")
    return {"yaml": yaml_path, "pgm": yaml_path.with_suffix(".pgm"), "png": png, "csv": csv}
