"""Novelty of places under the default knowledge: the threshold rule on log-likelihoods.

A place is *novel* when the DGSM's log-likelihood of its peripersonal grid (``score_samples``)
is below a threshold learned with the model. The novelty threshold is a low quantile (5 % by
default) of the log-likelihoods of known-class places: the places of novel categories are, by
definition, not available when the model is trained, so the rule may only use known-class
data, and a quantile ``q`` fixes the share of known places wrongly flagged novel at about
``q`` (the false-novelty rate), whatever the scale of the log-likelihoods (they are hundreds
below zero and shift with the grid's content). A rule that needs novel examples, such as the
threshold maximising Youden's J (TPR - FPR) on a split with novel places, would tune on the very
categories it must later discover, and its novel categories need not be the test's. Training
samples score higher than unseen known places (the model has fitted them); pass the
log-likelihoods of *held-out* known-class places (for COLD, the floor left out of training, or
a cross-validation over floors) when they are available.

Examples:
    >>> import numpy as np
    >>> round(novelty_threshold_from_training(np.arange(1.0, 101.0)), 2)
    5.95
"""

from __future__ import annotations

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["novelty_threshold_from_training"]


def novelty_threshold_from_training(train_loglik, *, quantile: float = 0.05) -> float:
    """The novelty threshold: the ``quantile`` of known-class log-likelihoods.

    A place is novel when its log-likelihood is *below* the threshold, so about a share
    ``quantile`` of places like the ones given is flagged novel (with linear interpolation
    between order statistics, ``numpy.quantile``'s default). Prefer
    held-out known-class places (a floor left out of training) to the training places
    themselves, which the model scores optimistically.

    Args:
        train_loglik: (N,) log-likelihoods (``score_samples``) of known-class places, N >= 2,
            all finite.
        quantile: the target false-novelty rate, in (0, 1).

    Returns:
        The threshold (a log-likelihood).

    Raises:
        InvalidInputError: ``train_loglik`` is not 1-D with at least 2 finite values, or
            ``quantile`` is outside (0, 1).

    Examples:
        >>> novelty_threshold_from_training([-10.0, -20.0, -30.0, -40.0, -50.0], quantile=0.25)
        -40.0
    """
    q = float(quantile)
    if not (0.0 < q < 1.0):
        raise InvalidInputError(f"quantile must be in (0, 1), got {quantile!r}")
    x = np.asarray(train_loglik, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise InvalidInputError(f"train_loglik must be 1-D with at least 2 values, got shape {x.shape}")
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x)).sum())
        raise InvalidInputError(f"train_loglik must be finite; {bad} of its {x.size} values are not")
    return float(np.quantile(x, q))
