"""A categorical naive Bayes over polar cells: a small real model with the DGSM's estimator API,
for fast tests of the evaluation harness (not a mock: it learns, classifies, scores and fills)."""

from __future__ import annotations

import numpy as np


class CategoricalNaiveBayes:
    """p(c) prod_cells p(x_cell | c), Laplace-smoothed; MPE fill and prototypes per class."""

    def __init__(self, alpha: float = 1.0, n_states: int = 3):
        self.alpha = alpha
        self.n_states = n_states

    def get_params(self) -> dict:
        return {"alpha": self.alpha, "n_states": self.n_states}

    def fit(self, grids, labels):
        x = np.asarray(grids).reshape(len(grids), -1)
        y = np.asarray(labels)
        self.classes_ = np.unique(y)
        self.shape_ = np.asarray(grids).shape[1:]
        counts = np.stack([np.stack([(x[y == c] == s).sum(axis=0) for s in range(self.n_states)], axis=-1)
                           for c in self.classes_]).astype(float) + self.alpha
        self.log_p_ = np.log(counts / counts.sum(axis=-1, keepdims=True))  # (C, cells, S)
        self.log_prior_ = np.log(np.array([(y == c).mean() for c in self.classes_]))
        return self

    def _joint(self, grids, mask=None):
        x = np.asarray(grids).reshape(len(grids), -1)
        ll = np.take_along_axis(self.log_p_[:, None], x[None, :, :, None], axis=-1)[..., 0]  # (C, N, cells)
        if mask is not None:
            ll = np.where(np.asarray(mask).reshape(len(grids), -1)[None], 0.0, ll)
        return ll.sum(axis=-1).T + self.log_prior_

    def predict(self, grids):
        return self.classes_[np.argmax(self._joint(grids), axis=1)]

    def score_samples(self, grids):
        j = self._joint(grids)
        m = j.max(axis=1, keepdims=True)
        return (m + np.log(np.exp(j - m).sum(axis=1, keepdims=True)))[:, 0]

    def complete(self, grids, mask):
        g = np.asarray(grids)
        msk = np.asarray(mask).reshape(len(g), -1)
        x = g.reshape(len(g), -1)
        # MPE over (c, missing cells): observed cells' likelihood + the best state of each missing cell
        j = self._joint(g, mask) + (np.where(msk[None], self.log_p_.max(axis=-1)[:, None], 0.0)).sum(-1).T
        best = np.argmax(j, axis=1)
        fill = np.argmax(self.log_p_, axis=-1)[best]  # (N, cells)
        return np.where(msk, fill, x).reshape(g.shape).astype(g.dtype)

    def generate(self, category):
        k = int(np.flatnonzero(self.classes_ == category)[0])
        return np.argmax(self.log_p_[k], axis=-1).reshape(self.shape_).astype(np.uint8)
