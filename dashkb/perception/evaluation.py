"""SLAM accuracy on relative poses (Kuemmerle et al., "On measuring the accuracy of SLAM
algorithms", Autonomous Robots 2009).

Instead of comparing absolute poses (which punishes one early error everywhere after it),
the metric compares *relative* poses: for a pair of scans ``(i, j)`` the estimated motion
``d_ij = x_i^-1 (+) x_j`` against the reference motion ``d*_ij = r_i^-1 (+) r_j``; the error is
``e_ij = d*_ij^-1 (+) d_ij``, with translational part ``|e_ij.xy|`` [m] and rotational part
``|e_ij.theta|`` [deg]. Reported: the mean and (population) standard deviation of both over
the pairs.

Pairing: all pairs of processed scans ``i < j`` whose distance along the reference trajectory
(its path length, ``s_j - s_i``) lies in ``[min_distance, max_distance]`` (1 to 10 m). When
there are more than ``max_pairs`` such pairs, a deterministic sample is used: the pairs in
order of ``(i, j)``, every ``ceil(count / max_pairs)``-th one starting with the first.

Examples:
    >>> import numpy as np
    >>> ref = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    >>> est = ref + np.array([[0, 0, 0], [0, 0, 0], [0, 0.1, 0], [0, 0.1, 0]])
    >>> e = relative_pose_errors(est, ref, min_distance=1.0, max_distance=1.0)
    >>> e.pairs, round(e.trans_mean, 6)
    (3, 0.033333)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["RelativePoseError", "relative_pose_pairs", "relative_pose_errors", "path_length"]


@dataclass(frozen=True)
class RelativePoseError:
    """Relative pose error statistics.

    Attributes:
        trans_mean: mean translational error [m].
        trans_std: its standard deviation [m].
        rot_mean_deg: mean rotational error [deg].
        rot_std_deg: its standard deviation [deg].
        pairs: number of pairs evaluated.
    """

    trans_mean: float
    trans_std: float
    rot_mean_deg: float
    rot_std_deg: float
    pairs: int

    def as_dict(self) -> dict:
        """``{"trans_err_m": {"mean", "std"}, "rot_err_deg": {"mean", "std"}, "pairs"}``."""
        return {
            "trans_err_m": {"mean": self.trans_mean, "std": self.trans_std},
            "rot_err_deg": {"mean": self.rot_mean_deg, "std": self.rot_std_deg},
            "pairs": self.pairs,
        }


def path_length(poses: np.ndarray) -> np.ndarray:
    """Cumulative distance [m] along a trajectory (K, 2+), starting at 0.

    Examples:
        >>> path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])).tolist()
        [0.0, 5.0, 6.0]
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] < 2:
        raise InvalidInputError(f"poses must have shape (K, 2) or (K, 3), got {p.shape}")
    if len(p) == 0:
        return np.zeros(0)
    step = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
    return np.concatenate([[0.0], np.cumsum(step)])


def relative_pose_pairs(path: np.ndarray, *, min_distance: float = 1.0, max_distance: float = 10.0,
                        max_pairs: int | None = 200_000) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)``, ``i < j``, with ``min_distance <= path[j] - path[i] <= max_distance``
    (``path`` non-decreasing), sampled deterministically down to ``max_pairs`` (see the
    module docstring).

    Examples:
        >>> i, j = relative_pose_pairs(np.array([0.0, 0.5, 1.0, 2.5]), min_distance=1.0, max_distance=2.0)
        >>> list(zip(i.tolist(), j.tolist()))
        [(0, 2), (1, 3), (2, 3)]
    """
    s = np.asarray(path, dtype=float)
    if s.ndim != 1:
        raise InvalidInputError(f"path must be 1-D, got shape {s.shape}")
    if len(s) and (np.diff(s) < -1e-9).any():
        raise InvalidInputError("path must be non-decreasing (a cumulative path length)")
    if not 0 <= min_distance <= max_distance:
        raise InvalidInputError(f"need 0 <= min_distance <= max_distance, got {min_distance}, {max_distance}")
    if max_pairs is not None and int(max_pairs) < 1:
        raise InvalidInputError(f"max_pairs must be >= 1 or None, got {max_pairs}")
    k = len(s)
    idx = np.arange(k)
    lo = np.maximum(np.searchsorted(s, s + min_distance - 1e-12, side="left"), idx + 1)
    hi = np.searchsorted(s, s + max_distance + 1e-12, side="right")
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    i = np.repeat(idx, counts)
    starts = np.repeat(lo, counts)
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    j = starts + offsets
    if max_pairs is not None and total > int(max_pairs):
        step = math.ceil(total / int(max_pairs))
        i, j = i[::step], j[::step]
    return i.astype(np.int64), j.astype(np.int64)


def _relative(p: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    dx = p[j, 0] - p[i, 0]
    dy = p[j, 1] - p[i, 1]
    c, s = np.cos(p[i, 2]), np.sin(p[i, 2])
    out = np.empty((len(i), 3))
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = np.angle(np.exp(1j * (p[j, 2] - p[i, 2])))
    return out


def relative_pose_errors(estimated: np.ndarray, reference: np.ndarray, path: np.ndarray | None = None,
                         *, min_distance: float = 1.0, max_distance: float = 10.0,
                         max_pairs: int | None = 200_000) -> RelativePoseError:
    """Relative pose error of an estimated trajectory against a reference (module docstring).

    Args:
        estimated: (K, 3) [m, m, rad] estimated poses.
        reference: (K, 3) reference poses of the same instants (rows with NaN are left out).
        path: (K,) distance travelled along the reference [m] at each pose; default: the
            path length of ``reference`` itself (chords between its poses).
        min_distance, max_distance: the pairing window along the path [m].
        max_pairs: the sample size cap.

    Returns:
        The statistics (NaN and 0 pairs when no pair qualifies).
    """
    est = np.asarray(estimated, dtype=float)
    ref = np.asarray(reference, dtype=float)
    if est.ndim != 2 or est.shape[1] != 3 or ref.shape != est.shape:
        raise InvalidInputError(
            f"estimated and reference must both have shape (K, 3), got {est.shape} and {ref.shape}")
    ok = np.isfinite(ref).all(axis=1) & np.isfinite(est).all(axis=1)
    if path is None:
        s = path_length(ref[ok])
    else:
        s = np.asarray(path, dtype=float)
        if s.shape != (len(est),):
            raise InvalidInputError(f"path must have shape ({len(est)},), got {s.shape}")
        s = s[ok]
    est, ref = est[ok], ref[ok]
    i, j = relative_pose_pairs(s, min_distance=min_distance, max_distance=max_distance, max_pairs=max_pairs)
    if len(i) == 0:
        return RelativePoseError(math.nan, math.nan, math.nan, math.nan, 0)
    de = _relative(est, i, j)
    dr = _relative(ref, i, j)
    # e = dr^-1 (+) de
    c, s_ = np.cos(dr[:, 2]), np.sin(dr[:, 2])
    ex = c * (de[:, 0] - dr[:, 0]) + s_ * (de[:, 1] - dr[:, 1])
    ey = -s_ * (de[:, 0] - dr[:, 0]) + c * (de[:, 1] - dr[:, 1])
    et = np.abs(np.angle(np.exp(1j * (de[:, 2] - dr[:, 2]))))
    t = np.hypot(ex, ey)
    r = np.degrees(et)
    return RelativePoseError(float(t.mean()), float(t.std()), float(r.mean()), float(r.std()), int(len(i)))
