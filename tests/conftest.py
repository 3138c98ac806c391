"""Shared test helpers: a fast stand-in for the DGSM."""

import numpy as np

from dashkb.perception.maps import FREE
from dashkb.perception.polar import ring_edges


class ReachModel:
    """A fitted-model stand-in (the duck type the mapping loop reads) over the four known
    classes: the category from how far free space reaches along the map's x axis; places that
    see less than 1.5 m across are scored -100 (novel under the threshold -50)."""

    classes_ = np.array([0, 1, 2, 3])

    @staticmethod
    def _across(grids):
        g = np.asarray(grids).reshape(-1, 56, 21)
        stop = g != FREE
        first = np.where(stop.any(axis=2), stop.argmax(axis=2), 21)
        r = ring_edges()[first]
        return r[:, 0] + r[:, 28]

    def predict_proba(self, grids, mask=None, temperature=1.0):
        a = self._across(grids)
        out = np.tile([0.1, 0.1, 0.6, 0.2], (len(a), 1))
        out[a >= 3.0] = [0.7, 0.1, 0.15, 0.05]
        out[a < 1.5] = [0.1, 0.7, 0.15, 0.05]
        return out

    def score_samples(self, grids, mask=None):
        return np.where(self._across(grids) < 1.5, -100.0, 0.0)
