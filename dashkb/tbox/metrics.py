"""Figures of merit of the experiments: confusion matrices, class accuracy, ROC curves and AUC.

* **Class accuracy** (the DASH paper's "classification rate averaged over all classes (giving
  equal importance to each class)"): the mean of the diagonal of the row-normalised confusion
  matrix, i.e. the mean per-class recall. Classes with no true sample are left out of the
  mean (their row is undefined).
* **ROC / AUC** for novelty detection: a *higher* score means *more likely known*; known
  places are the positives, novel ones the negatives. The AUC is the probability that a random
  positive scores above a random negative, ties counting one half (the Mann-Whitney
  statistic), which is the area under the ROC curve with ties drawn as diagonal segments.

Examples:
    >>> import numpy as np
    >>> c = confusion_matrix([0, 0, 1, 1, 1, 2], [0, 1, 1, 1, 0, 2], 3)
    >>> c.tolist(), round(class_accuracy(c), 4)
    ([[1, 1, 0], [1, 2, 0], [0, 0, 1]], 0.7222)
    >>> roc_auc([0.9, 0.8, 0.4, 0.3], [True, False, True, False])
    0.75
"""

from __future__ import annotations

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["confusion_matrix", "row_normalise", "class_accuracy", "roc_curve", "roc_auc"]


def confusion_matrix(y_true, y_pred, n_classes: int) -> np.ndarray:
    """Counts (n_classes, n_classes): row = true class, column = predicted class.

    Args:
        y_true, y_pred: (N,) class indices in ``0 .. n_classes - 1``.
        n_classes: the number of classes.
    """
    t = np.asarray(y_true)
    p = np.asarray(y_pred)
    if t.shape != p.shape or t.ndim != 1:
        raise InvalidInputError(f"y_true {t.shape} and y_pred {p.shape} must be equal 1-D shapes")
    if int(n_classes) != n_classes or n_classes < 1:
        raise InvalidInputError(f"n_classes must be a positive integer, got {n_classes!r}")
    k = int(n_classes)
    for name, v in (("y_true", t), ("y_pred", p)):
        if v.size and (not np.issubdtype(v.dtype, np.integer) or v.min() < 0 or v.max() >= k):
            raise InvalidInputError(f"{name} must hold class indices in 0..{k - 1}")
    return np.bincount(t.astype(np.int64) * k + p.astype(np.int64), minlength=k * k).reshape(k, k)


def row_normalise(confusion) -> np.ndarray:
    """Each row divided by its sum (NaN for a row of zeros: a class with no true sample)."""
    c = np.asarray(confusion, dtype=float)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise InvalidInputError(f"a confusion matrix must be square, got shape {c.shape}")
    s = c.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s > 0, c / np.where(s > 0, s, 1.0), np.nan)


def class_accuracy(confusion) -> float:
    """Mean of the diagonal of the row-normalised confusion matrix (mean per-class recall),
    over the classes that have true samples.

    Raises:
        InvalidInputError: no class has a true sample.
    """
    diag = np.diag(row_normalise(confusion))
    if np.isnan(diag).all():
        raise InvalidInputError("class accuracy of an empty confusion matrix")
    return float(np.nanmean(diag))


def _check_scores(scores, positive) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=float).ravel()
    y = np.asarray(positive).ravel()
    if s.shape != y.shape:
        raise InvalidInputError(f"scores {s.shape} and labels {y.shape} must have the same length")
    if y.dtype != bool:
        if not np.isin(y, (0, 1)).all():
            raise InvalidInputError("positive must be booleans (or 0/1)")
        y = y.astype(bool)
    if np.isnan(s).any():
        raise InvalidInputError("scores must not be NaN")
    if y.all() or not y.any():
        raise InvalidInputError(f"ROC needs positives and negatives, got {int(y.sum())} positives of {y.size}")
    return s, y


def roc_curve(scores, positive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROC curve of a score (higher = positive): ``(fpr, tpr, thresholds)``.

    One point per distinct score, from the highest threshold down, starting at (0, 0):
    the point of threshold ``t`` counts the samples with score >= ``t`` as positive.
    ``-inf`` scores are allowed (they sort last); the first threshold is ``+inf``.

    Examples:
        >>> fpr, tpr, _ = roc_curve([3, 2, 2, 1], [True, True, False, False])
        >>> fpr.tolist(), tpr.tolist()
        ([0.0, 0.0, 0.5, 1.0], [0.0, 0.5, 1.0, 1.0])
    """
    s, y = _check_scores(scores, positive)
    order = np.argsort(-s, kind="mergesort")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(s[1:] != s[:-1]), s.size - 1]  # last index of each distinct score
    tp = np.cumsum(y)[last]
    fp = (last + 1) - tp
    tpr = np.r_[0.0, tp / y.sum()]
    fpr = np.r_[0.0, fp / (~y).sum()]
    return fpr, tpr, np.r_[np.inf, s[last]]


def roc_auc(scores, positive) -> float:
    """Area under the ROC curve (the Mann-Whitney probability, ties counting one half)."""
    s, y = _check_scores(scores, positive)
    from scipy.stats import rankdata

    ranks = rankdata(s)  # average ranks of ties (-inf and inf rank like any value)
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))
