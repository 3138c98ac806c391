"""A small stand-in for the DGSM, and the fast settings of the simulated runs of the loop's tests.

:class:`GeometryModel` is the duck type the mapping loop and the explore loop read, with
categories from the free extent of a polar grid, so that the loop's tests run in seconds; the
DGSM itself is tested in tests/tbox.
"""

import numpy as np

from dashkb.abox.mapping import MappingConfig
from dashkb.perception.maps import FREE
from dashkb.perception.polar import ring_edges
from dashkb.perception.simulated_robot import SimulatorConfig
from dashkb.perception.simulator import LaserConfig
from dashkb.perception.slam import SlamConfig

#: A filter of 5 particles that processes a scan every 0.25 m or 0.25 rad.
MAPPING = MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25, angular_update=0.25))
#: A laser of 181 beams to 8 m.
SIMULATOR = SimulatorConfig(laser=LaserConfig(n_beams=181, max_range=8.0))


class GeometryModel:
    """A stand-in for a fitted DGSM over the ontology's classes (indices 0..3: corridor, doorway,
    small office, large office). A grid's category follows from how far free space reaches from
    its centre along the map's axes (column 0 = +x, 14 = +y, 28 = -x, 42 = -y): less than 1.2 m
    across x is a doorway, 3 m or more a corridor, else 2.5 m or more along y a small office.
    A partial grid (with a mask) that sees 3 m or more along y looks into a room. With
    ``novel``, small-office grids have log-likelihood -100 (novel below a threshold of -50)."""

    classes_ = np.array([0, 1, 2, 3])

    def __init__(self, novel: bool = False):
        self.novel = novel
        self.calls = []

    @staticmethod
    def _reach(grids, mask):
        g = np.asarray(grids).reshape(-1, 56, 21)
        stop = g != FREE
        if mask is not None:
            stop = stop | np.asarray(mask).reshape(g.shape)
        first = np.where(stop.any(axis=2), stop.argmax(axis=2), 21)
        return ring_edges()[first]

    def predict_proba(self, grids, mask=None, temperature=1.0):   # (the DGSM's signature; no tempering here)
        self.calls.append((np.asarray(grids).copy(), None if mask is None else np.asarray(mask).copy()))
        r = self._reach(grids, mask)
        across, along = r[:, 0] + r[:, 28], r[:, 14] + r[:, 42]
        out = np.tile([0.45, 0.35, 0.1, 0.1], (len(r), 1))
        out[(across < 3.0) & (along >= 2.5)] = [0.1, 0.1, 0.7, 0.1]
        out[across >= 3.0] = [0.7, 0.1, 0.15, 0.05]
        out[across < 1.2] = [0.1, 0.7, 0.15, 0.05]
        if mask is not None:
            out[np.maximum(r[:, 14], r[:, 42]) >= 3.0] = [0.2, 0.1, 0.6, 0.1]
        return out

    def score_samples(self, grids, mask=None):
        if not self.novel:
            return np.zeros(len(np.asarray(grids)))
        return np.where(self.predict_proba(grids)[:, 2] > 0.5, -100.0, 0.0)
