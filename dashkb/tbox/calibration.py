"""Calibrating a classifier's class posterior: temperature scaling (Guo et al. 2017), and the
guarded log-sum-exp it and the DGSM's posterior share."""

from __future__ import annotations

import math

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["fit_temperature", "log_normalise", "log_sum_exp"]


def log_sum_exp(j: np.ndarray) -> np.ndarray:
    """(N, 1) ``log sum_k exp j[:, k]``, guarded (a row of -inf gives -inf, not NaN)."""
    mx = j.max(axis=1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    return mx + np.log(np.exp(j - mx).sum(axis=1, keepdims=True))


def log_normalise(j: np.ndarray) -> np.ndarray:
    """Rows of log-weights to log-probabilities."""
    return j - log_sum_exp(j)


def fit_temperature(joint_log: np.ndarray, labels: np.ndarray, *, bounds: tuple[float, float] = (1e-2, 1e4)) -> float:
    """The temperature T that calibrates a classifier's posterior (temperature scaling, Guo et
    al. 2017): the T minimising the mean negative log-likelihood of the labels under
    ``softmax(joint_log / T)``, searched on log T within ``bounds``.

    A DGSM's class posteriors are nearly one-hot (the classes' log-likelihoods over 1176 cells
    differ by tens to hundreds of nats), also where it is wrong; a calibrated posterior gives
    the planner's assumptive costs ``-log P`` their meaning.

    Args:
        joint_log: (N, K) ``log p(x, c)`` (e.g. ``class_log_likelihood + log prior``).
        labels: (N,) column index of each sample's true class.

    Examples:
        >>> j = np.array([[0.0, -40.0], [0.0, -40.0], [-40.0, 0.0], [0.0, -40.0]])
        >>> 10 < fit_temperature(j, np.array([0, 0, 1, 1])) < 100   # one in four wrong: softened
        True
    """
    from scipy.optimize import minimize_scalar

    j = np.asarray(joint_log, dtype=float)
    y = np.asarray(labels).reshape(-1)
    if j.ndim != 2 or j.shape[0] != y.size or y.size == 0:
        raise InvalidInputError(f"fit_temperature wants (N, K) log-weights and N labels, got {j.shape} and {y.shape}")
    if y.min() < 0 or y.max() >= j.shape[1]:
        raise InvalidInputError(f"labels must be column indices in [0, {j.shape[1]}), got {y.min()}..{y.max()}")
    ok = np.isfinite(j).all(axis=1)
    j, y = j[ok], y[ok]
    if y.size == 0:
        return 1.0

    def nll(log_t: float) -> float:
        return float(-log_normalise(j / math.exp(log_t))[np.arange(y.size), y].mean())

    res = minimize_scalar(nll, bounds=(math.log(bounds[0]), math.log(bounds[1])), method="bounded",
                          options={"xatol": 1e-3})
    return float(math.exp(res.x))
