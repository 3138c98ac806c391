"""Adapting a trained classifier's class weights to a new building from a few labelled places.

A DGSM classifies by ``argmax_c log p(x | c) + log p(c)``. In a new building the classes'
likelihoods shift by different amounts (a class's sub-SPN may find every place of the building
a little more or less typical), which moves the decision boundaries; a few labelled rooms
measure that shift far better than they measure the thousands of weights inside each class
model. :func:`fit_class_offsets` fits one log-offset per class, added to the log class prior
(the root sum's weights), by maximising the class-balanced conditional log-likelihood of the
labelled places under the temperature-scaled posterior, with a Gaussian prior on the offsets
in units of the temperature (a MAP fit towards the trained weights: zero offsets).
"""

from __future__ import annotations

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["CLASS_OFFSET_PRIOR_STD", "fit_class_offsets"]

#: The Gaussian prior's standard deviation of a class offset, in temperature units (calibrated
#: logits): ``docs/decisions/0011-adaptation.md``.
CLASS_OFFSET_PRIOR_STD: float = 2.0


def fit_class_offsets(joint_log, labels, *, temperature: float = 1.0,
                      prior_std: float = CLASS_OFFSET_PRIOR_STD) -> np.ndarray:
    """The (K,) log-offsets ``b`` of the classes maximising

    ``sum_c mean_{i in c} log softmax((j_i + b) / T)[c] - |b / T|^2 / (2 prior_std^2)``

    (each class present among the labels weighs the same, however many places it has; classes
    without labelled places still take part in the softmax). The objective is concave in ``b``,
    solved by L-BFGS.

    Args:
        joint_log: (N, K) ``log p(x, c)`` of the labelled places under the trained model.
        labels: (N,) column index of each place's class.
        temperature: T > 0, the trained model's calibration temperature
            (:func:`~dashkb.tbox.dgsm.fit_temperature`).
        prior_std: > 0, the prior's standard deviation of ``b / T``.

    Examples:
        >>> j = np.array([[0.0, -1.0], [0.0, -1.0], [0.0, -5.0], [-5.0, 0.0]])
        >>> b = fit_class_offsets(j, np.array([1, 1, 0, 1]))   # class 1 under-called: raised
        >>> bool(b[1] - b[0] > 1.0)
        True
    """
    from scipy.optimize import minimize
    from scipy.special import log_softmax

    j = np.asarray(joint_log, dtype=np.float64)
    y = np.asarray(labels).reshape(-1)
    if j.ndim != 2 or j.shape[0] != y.size or y.size == 0:
        raise InvalidInputError(f"fit_class_offsets wants (N, K) log-probabilities and N labels, got {j.shape} "
                                f"and {y.shape}")
    if not (np.issubdtype(y.dtype, np.integer) and y.min() >= 0 and y.max() < j.shape[1]):
        raise InvalidInputError(f"labels must be column indices in [0, {j.shape[1]})")
    if not (np.isfinite(temperature) and temperature > 0 and np.isfinite(prior_std) and prior_std > 0):
        raise InvalidInputError(f"temperature and prior_std must be finite and > 0, got {temperature!r}, "
                                f"{prior_std!r}")
    ok = np.isfinite(j).all(axis=1)
    j, y = j[ok], y[ok]
    k = j.shape[1]
    if y.size == 0:
        return np.zeros(k)
    n_per = np.bincount(y, minlength=k).astype(np.float64)
    w = 1.0 / (n_per[y] * np.count_nonzero(n_per))  # each present class weighs 1 / (classes present)
    rows = np.arange(y.size)
    t = float(temperature)
    lam = 1.0 / (2.0 * float(prior_std) ** 2)

    def objective(beta):  # beta = b / T
        lp = log_softmax(j / t + beta, axis=1)
        g = np.exp(lp)
        g[rows, y] -= 1.0
        return (-(w * lp[rows, y]).sum() + lam * beta @ beta,
                (w[:, None] * g).sum(axis=0) + 2.0 * lam * beta)

    res = minimize(objective, np.zeros(k), jac=True, method="L-BFGS-B")
    return t * res.x
