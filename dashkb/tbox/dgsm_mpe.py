"""The MPE side of the DGSM: completing masked cells, prototypes of a class, and the view and
place descriptors read off the MPE explanation.

:class:`DGSMExplanations` is a part of :class:`~dashkb.tbox.dgsm.DGSM`, not a class of its own:
it works on the fitted model's :meth:`~dashkb.tbox.dgsm.DGSM.joint_spn` and class sub-SPNs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["DGSMDescriptors", "DGSMExplanations"]


@dataclass(frozen=True)
class DGSMDescriptors:
    """Descriptors of places, read off the MPE explanation.

    Attributes:
        category: (N,) the class of the MPE explanation (a value of ``classes_``).
        view: (N, n_views) int, the view descriptor D^V of each view: which of the
            ``n_view_components`` view components the explanation uses.
        place: (N, n_place_sums) int, the place descriptor D^P: the latent value (best child,
            weights included, max-product values) of every place-level sum of the MPE class,
            the class root last (-1 pads classes with fewer place sums).
    """

    category: np.ndarray
    view: np.ndarray
    place: np.ndarray


class DGSMExplanations:
    """MPE completion, generation and descriptors of a fitted DGSM (see the module docstring)."""

    def _mpe(self, x, m, want_descriptors: bool = False):
        """MPE over class, latents and missing cells: (states, class index, view, place).

        One max-product pass of :meth:`joint_spn` with C missing gives every class's
        ``max log S_c``; the class is the best child of the root (``log prior_c + max log
        S_c``, the first on ties), and the downward pass runs on the samples of each class in
        turn (it then visits only that class's sub-network).
        """
        import torch

        joint = self.joint_spn()
        groups = joint.structure.groups
        n_cls = len(self.spns_)
        xj, mj = self._joint_evidence(x, m)
        up = joint.upward(xj, mj, mode="max", validate=False)
        root_lw = joint.log_weights.detach()[-n_cls:]
        best = (up.values[self._joint_cache["rows"]].T + root_lw).max(dim=1).indices
        states = x.clone()
        view = place = None
        if want_descriptors:
            sizes = [groups[f"place_sums/{k}"].size for k in range(n_cls)]
            view = torch.zeros((x.shape[0], int(self.n_views)), dtype=torch.int64)
            place = torch.full((x.shape[0], max(sizes)), -1, dtype=torch.int64)
        for k in range(n_cls):
            rows = torch.nonzero(best == k).squeeze(1)
            if rows.numel() == 0:
                continue
            nodes = groups[f"view_components/{k}"] if want_descriptors else None
            st, on, _ = joint.mpe_path(xj, mj, nodes, rows=rows, upward=up)
            states[rows] = st[:, :-1]
            if want_descriptors:
                view[rows] = on.to(torch.int64).argmax(dim=-1)
                place[rows, :sizes[k]] = joint.latent_argmax(
                    xj[rows], mj[rows], groups[f"place_sums/{k}"], mode="max", upward=up.rows(rows))
        return states, best, view, place

    def complete(self, grids, mask) -> np.ndarray:
        """Fill the masked cells with the MPE explanation; other cells are returned unchanged.

        The explanation maximises over the class, all latent variables and the masked cells
        (with ``unknown="missing"``, UNKNOWN cells are missing too but are left as UNKNOWN).

        Args:
            grids: (N, angles, rings) or (N, cells) cell states.
            mask: bool array of the same shape, True = cell to fill.

        Returns:
            The grids, same shape and dtype, with the masked cells filled.
        """
        import torch

        self._check_fitted()
        if mask is None:
            raise InvalidInputError("complete needs a mask (True = cell to fill)")
        g = np.asarray(grids)
        cells, shape = self._cells(g)
        msk = self._mask(mask, shape, cells.shape[0])
        x, m = self._evidence(cells, msk)
        out = cells.copy()
        with torch.no_grad():
            for sl in self._batches(cells.shape[0]):
                st, _, _, _ = self._mpe(x[sl], m[sl])
                blk = out[sl]
                mm = msk[sl]
                blk[mm] = st.numpy()[mm]
                out[sl] = blk
        return out.reshape(shape).astype(g.dtype, copy=False)

    def generate(self, category) -> np.ndarray:
        """The prototypical grid of a class: the MPE explanation with no evidence given C.

        Args:
            category: a class label (a value of ``classes_``).

        Returns:
            (angles, rings) uint8 cell states (the paper's Fig. 7).
        """
        import torch

        self._check_fitted()
        hits = np.flatnonzero(self.classes_ == category)
        if hits.size != 1:
            raise InvalidInputError(f"category {category!r} is not one of the classes {self.classes_.tolist()}")
        s = self.spns_[int(hits[0])]
        n = self._n_cells
        x = torch.zeros((1, n), dtype=torch.int64)
        m = torch.ones((1, n), dtype=torch.bool)
        st, _ = s.mpe(x, m)
        return st.numpy().reshape(int(self.grid_shape[0]), int(self.grid_shape[1])).astype(np.uint8)

    def descriptors(self, grids, mask=None) -> DGSMDescriptors:
        """View and place descriptors of each grid (the latent values of the MPE explanation)."""
        import torch

        self._check_fitted()
        cells, shape = self._cells(grids)
        x, m = self._evidence(cells, self._mask(mask, shape, cells.shape[0]))
        cats, views, places = [], [], []
        with torch.no_grad():
            for sl in self._batches(cells.shape[0]):
                _, best, view, place = self._mpe(x[sl], m[sl], want_descriptors=True)
                cats.append(self.classes_[best.numpy()])
                views.append(view.numpy())
                places.append(place.numpy())
        return DGSMDescriptors(np.concatenate(cats), np.concatenate(views), np.concatenate(places))
