"""A layer-wise SPN engine in PyTorch: log-space inference and learning on batches.

:func:`compile_spn` turns an :class:`~dashkb.tbox.spn.SPNStructure` into a
:class:`CompiledSPN`, a ``torch.nn.Module`` whose only state is the vector of log-weights (one
per sum edge, in the structure's edge order). The nodes are laid out in one value buffer per
batch, layer by layer (a node's layer is one more than its deepest child), and every layer is
computed by a few tensor operations, never by a Python loop over nodes:

* indicator leaves: ``log [X_v = s]`` is 0 when the variable is in state ``s`` or *missing*
  (the mask; all indicators of a missing variable are 1, so it is marginalised), else -inf;
* product buckets (products of one arity): an index gather and a sum over the last axis;
* sum buckets (groups of sums that share one ordered child list, grouped by shape
  (children C, sums K)): a guarded log-sum-exp matmul
  ``m + log(exp(x - m) @ W)`` with ``m = max(x)`` replaced by 0 where all children are -inf,
  or, in max-product mode, ``max_c(x_c + log w_ck)`` (the argmax is taken in the downward
  pass, only for the sums it reaches).

Inference: :meth:`CompiledSPN.log_likelihood` (any subset of variables missing),
:meth:`CompiledSPN.mpe` (max-product upward pass, downward argmax pass: the best child of each
sum, weights included, all children of each product; a missing variable gets the state of the
chosen indicator, i.e. the max over its states), :meth:`CompiledSPN.latent_argmax` (the value
of any sum's latent), :meth:`CompiledSPN.mpe_path` (which nodes the MPE explanation uses).

Learning (free functions; they update the module's log-weights in place and return a
:class:`FitResult`): :func:`fit_hard_em` (the DGSM authors' hard EM), :func:`fit_soft_em`,
:func:`fit_gradient` (Adam on the log-likelihood or on the conditional log-likelihood of a
class variable).

Nothing computed is kept on the module: every pass returns its values. Missing data is always
an argument (``mask``, True = missing).

Examples:
    >>> from dashkb.tbox.spn import dense_spn
    >>> spn = compile_spn(dense_spn([2, 2, 2], num_mixtures=2, rng=0), rng=0, dtype=torch.float64)
    >>> import itertools
    >>> x = torch.tensor(list(itertools.product((0, 1), repeat=3)))
    >>> round(float(spn.log_likelihood(x).exp().sum()), 6)
    1.0
    >>> float(spn.log_likelihood(x[:1], torch.ones(1, 3, dtype=torch.bool))[0])
    0.0
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.spn import LEAF, PRODUCT, SUM, SPNStructure, check_structure

__all__ = [
    "CompiledSPN",
    "Upward",
    "FitResult",
    "compile_spn",
    "fit_hard_em",
    "fit_soft_em",
    "fit_gradient",
    "as_batch",
    "Adam",
    "initial_counts",
    "TIE_TOLERANCE",
]

_NEG_INF = float("-inf")
#: Floor of the log-sum-exp shift: where all children are -inf the shift is -_GUARD instead
#: (exp(-inf - shift) = 0, so the sum is log(0) = -inf, never NaN).
_GUARD = 1e30

# Note: ``Tensor.max(dim).indices`` is used for argmax over a middle axis: on CPU it is several
# times faster than ``argmax(dim)`` there, and it also returns the first maximal index.

#: Two marginal child values closer than this (in log space) count as tied in unweighted hard
#: EM, and the tie goes to the child with the larger weight. Sub-networks whose variables are
#: all missing have value log(1) = 0 only up to rounding, so exact equality would let rounding
#: noise pick the winner.
TIE_TOLERANCE: float = 1e-4


@dataclass(frozen=True)
class _Bucket:
    """One vectorised operation of a layer: products of one arity or sums of one shape."""

    kind: int                 # PRODUCT or SUM
    start: int                # output rows of the value buffer
    stop: int
    child_pos: torch.Tensor   # products: (a * P,) child rows, child j of every product together;
                              # sums: (G * C,) child rows of each group
    shape: tuple              # (P, a) or (G, C, K)
    edge_map: torch.Tensor | None  # (G, K, C) weight ids (sums only)
    on_leaves: bool           # every child is an indicator (sums only)
    binary: bool              # every child is an indicator or a product of indicators
    nodes: np.ndarray         # structure ids of the outputs, in buffer order
    child_range: tuple | None  # (first, stop) when child_pos is one ascending run of rows
    parts: tuple = ()         # products: how to compute them (see _product_parts)


@dataclass(frozen=True)
class _ProductPart:
    """Products ``start:stop`` of a product bucket (rows relative to the bucket).

    ``sizes`` None: a gather of ``child_pos`` ((a * n,) rows, child j of every product
    together). Else ``n_blocks`` Cartesian blocks of shape ``sizes``: block ``b``'s products
    are all combinations (lexicographic, the last child fastest) of child ``j`` running over
    rows ``starts[b, j] + 0 .. sizes[j] - 1``; ``child_pos`` then holds, per child position,
    the (n_blocks * sizes[j],) rows to gather, concatenated.
    """

    start: int
    stop: int
    sizes: tuple | None
    child_pos: torch.Tensor


def _cartesian_sizes(rows: np.ndarray, p: int) -> list[int]:
    """Sizes of the largest lexicographic Cartesian block of ``rows`` (P, a) starting at ``p``."""
    P, a = rows.shape
    base = rows[p]
    sizes = [1] * a
    stride = 1
    for j in range(a - 1, -1, -1):
        n = 1
        while p + n * stride < P:
            r = rows[p + n * stride]
            if r[j] != base[j] + n or (r[:j] != base[:j]).any() or (r[j + 1:] != base[j + 1:]).any():
                break
            n += 1
        sizes[j] = n
        stride *= n
    return sizes


def _product_parts(rows: np.ndarray) -> tuple:
    """Split a product bucket (child rows (P, a), in bucket order) into gather and Cartesian parts.

    Products that are all combinations of runs of child rows (the dense generator's products
    of the blocks' sums) are computed by one broadcast add per block instead of a gather of
    every child of every product.
    """
    P, a = rows.shape
    spans: list[tuple[int, int, tuple | None]] = []
    p = 0
    while p < P:
        sizes = _cartesian_sizes(rows, p) if a > 1 else [1]
        n = int(np.prod(sizes))
        if n > 1:
            grid = np.indices(sizes).reshape(a, -1).T
            if not np.array_equal(rows[p:p + n], rows[p] + grid):
                n = 1
        spans.append((p, p + n, tuple(sizes) if n > 1 else None))
        p += n
    parts = []
    i = 0
    while i < len(spans):
        j = i
        while j + 1 < len(spans) and spans[j + 1][2] == spans[i][2]:
            j += 1
        lo, hi, sizes = spans[i][0], spans[j][1], spans[i][2]
        if sizes is None:
            cp = rows[lo:hi].T.reshape(-1)
        else:
            starts = np.stack([rows[q] for q, _, _ in spans[i:j + 1]])          # (n_blocks, a)
            cp = np.concatenate([(starts[:, k, None] + np.arange(sizes[k])).reshape(-1) for k in range(a)])
        parts.append(_ProductPart(int(lo), int(hi), sizes, torch.as_tensor(cp.astype(np.int64))))
        i = j + 1
    return tuple(parts)


@dataclass(frozen=True)
class Upward:
    """The result of an upward pass.

    Attributes:
        values: (n_buffer, B) log-values of all nodes, node-major (row ``positions(i)`` is
            node ``i``; :meth:`CompiledSPN.node_values` reads nodes out as (B, n)).
        root: (B,) log-value of the root.
        mode: ``"sum"`` (marginal values) or ``"max"`` (max-product values).
    """

    values: torch.Tensor
    root: torch.Tensor
    mode: str

    def rows(self, idx: torch.Tensor) -> Upward:
        """The pass restricted to batch rows ``idx``."""
        return Upward(self.values[:, idx], self.root[idx], self.mode)


@dataclass(frozen=True)
class FitResult:
    """What a learning run did.

    Attributes:
        objective: (epochs,) mean training objective per epoch (log-likelihood per sample,
            or conditional log-likelihood per sample for ``fit_gradient(objective="cll")``),
            computed during the epoch.
        n_epochs: epochs run.
        converged: the change of the objective fell below the tolerance.
        seconds: wall time [s].
        counts: (W,) float64 accumulated counts (hard EM: pseudo-counts plus every epoch's
            counts; soft EM: the last epoch's expected counts plus pseudo-counts); None for
            gradient descent.
    """

    objective: np.ndarray
    n_epochs: int
    converged: bool
    seconds: float
    counts: np.ndarray | None = None


def as_batch(x, mask=None, n_vars: int | None = None, n_states: np.ndarray | None = None
             ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Validate and convert an evidence batch to (int64 states (B, V), bool mask (B, V) or None).

    ``x`` holds a state per variable (any value where ``mask`` is True); ``mask`` True marks a
    missing variable. Both may be numpy arrays, torch tensors or nested sequences.
    """
    xt = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    if xt.ndim != 2:
        raise InvalidInputError(f"evidence must have shape (batch, n_vars), got {tuple(xt.shape)}")
    if xt.dtype.is_floating_point or xt.dtype == torch.bool:
        raise InvalidInputError(f"evidence must hold integer states, got dtype {xt.dtype}")
    xt = xt.to(torch.int64)
    if n_vars is not None and xt.shape[1] != n_vars:
        raise InvalidInputError(
            f"evidence has {xt.shape[1]} variables per row, the SPN has {n_vars}")
    mt = None
    if mask is not None:
        mt = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask)
        if tuple(mt.shape) != tuple(xt.shape):
            raise InvalidInputError(
                f"mask has shape {tuple(mt.shape)}, evidence has shape {tuple(xt.shape)}")
        mt = mt.to(torch.bool)
    if n_states is not None and xt.numel():
        ns = torch.as_tensor(n_states, dtype=torch.int64)
        bad = (xt < 0) | (xt >= ns)
        if mt is not None:
            bad &= ~mt
        if bool(bad.any()):
            b, v = (int(i) for i in torch.nonzero(bad)[0])
            raise InvalidInputError(
                f"evidence[{b}, {v}] = {int(xt[b, v])} is not a state of variable {v} "
                f"(states 0..{int(ns[v]) - 1}); mark missing variables in the mask")
    return xt, mt


class CompiledSPN(torch.nn.Module):
    """An SPN compiled into layers that work on batches in log space.

    Args:
        structure: a valid :class:`~dashkb.tbox.spn.SPNStructure` (checked again here).
        log_weights: (W,) initial log-weights (normalised per sum), or None for random weights
            drawn from U(10, 11) and normalised (a small perturbation of uniform, which breaks
            the symmetry of a dense structure).
        rng: randomness of the initial weights.
        dtype: floating type of values and weights (float32 is fast; float64 for checks).
        check: run :func:`~dashkb.tbox.spn.check_structure` first.

    Attributes:
        structure: the structure compiled.
        log_weights: ``torch.nn.Parameter`` (W,), the only state.
    """

    def __init__(self, structure: SPNStructure, *, log_weights=None,
                 rng: np.random.Generator | int | None = None, dtype: torch.dtype = torch.float32,
                 check: bool = True):
        super().__init__()
        if check:
            check_structure(structure)
        self.structure = structure
        self.dtype = dtype
        s = structure
        n = s.n_nodes
        kind, ptr, ch = s.kind, s.child_ptr, s.child_idx
        off = s.weight_offsets()
        # compact segment ids of the weights (0..n_sums-1) for normalisation
        _, seg = np.unique(s.weight_sum_ids(), return_inverse=True)
        self._seg = torch.as_tensor(seg.astype(np.int64))
        self._n_seg = int(seg.max()) + 1 if seg.size else 0

        depth = np.zeros(n, dtype=np.int64)
        for i in range(n):
            if kind[i] != LEAF:
                depth[i] = 1 + depth[ch[ptr[i]:ptr[i + 1]]].max()
        pos = np.full(n, -1, dtype=np.int64)
        leaves = np.flatnonzero(kind == LEAF)
        pos[leaves] = np.arange(leaves.size)
        n_pos = leaves.size
        binary = kind == LEAF   # node values can only be 0 or -inf (indicators and their products)
        self._leaf_var = torch.as_tensor(s.leaf_var[leaves])
        self._leaf_state = torch.as_tensor(s.leaf_state[leaves]).unsqueeze(1)
        self.n_leaves = int(leaves.size)
        # sum groups (sums sharing one ordered child list), and for each product the group of
        # its first sum parent: products are laid out group by group so that a sum bucket's
        # children are usually one contiguous block of rows (a view, not a gather)
        group_key: dict[tuple, int] = {}
        group_first: list[int] = []
        group_size: list[int] = []
        sum_group = np.full(n, -1, dtype=np.int64)
        first_parent_group = np.full(n, -1, dtype=np.int64)
        first_parent_slot = np.zeros(n, dtype=np.int64)
        for i in np.flatnonzero(kind == SUM):
            kids_i = ch[ptr[i]:ptr[i + 1]]
            key = tuple(kids_i.tolist())
            gid = group_key.get(key)
            if gid is None:
                gid = group_key[key] = len(group_first)
                group_first.append(int(i))
                group_size.append(0)
                fresh = first_parent_group[kids_i] < 0
                first_parent_group[kids_i[fresh]] = gid
                first_parent_slot[kids_i[fresh]] = np.flatnonzero(fresh)
            group_size[gid] += 1
            sum_group[i] = gid
        g_first = np.asarray(group_first + [n], dtype=np.int64)
        g_size = np.asarray(group_size + [0], dtype=np.int64)
        g_c = np.asarray([len(k) for k in group_key] + [0], dtype=np.int64)
        buckets: list[_Bucket] = []
        order = np.argsort(depth, kind="stable")
        bounds = np.searchsorted(depth[order], np.arange(depth.max() + 2))
        for d in range(1, int(depth.max()) + 1):
            layer = order[bounds[d]:bounds[d + 1]]
            # products, bucketed by arity
            prods = layer[kind[layer] == PRODUCT]
            arity = ptr[prods + 1] - ptr[prods]
            for a in np.unique(arity):
                sel = prods[arity == a]
                fg = first_parent_group[sel]
                fk = kind[ch[ptr[sel]]]   # keeps blocks of one Cartesian shape together
                sel = sel[np.lexsort((sel, first_parent_slot[sel], g_first[fg], g_size[fg], fk, g_c[fg]))]
                kids = np.stack([ch[ptr[i]:ptr[i + 1]] for i in sel])          # (P, a)
                cp = pos[kids.T.reshape(-1)]                                     # child j together
                pos[sel] = n_pos + np.arange(sel.size)
                buckets.append(_Bucket(PRODUCT, n_pos, n_pos + sel.size, torch.as_tensor(cp),
                                       (int(sel.size), int(a)), None, False,
                                       bool(binary[kids].all()), sel, None,
                                       _product_parts(pos[kids])))
                binary[sel] = binary[kids].all(axis=1)
                n_pos += sel.size
            # sums: groups share an ordered child list; groups bucketed by (C, K)
            sums = layer[kind[layer] == SUM]
            groups: dict[int, list[int]] = {}
            for i in sums:
                groups.setdefault(int(sum_group[i]), []).append(int(i))
            groups = {tuple(ch[ptr[m[0]]:ptr[m[0] + 1]].tolist()): m for m in groups.values()}
            shapes: dict[tuple, list[tuple]] = {}
            for kids, members in groups.items():
                shapes.setdefault((len(kids), len(members)), []).append((kids, members))
            for (C, K), glist in shapes.items():
                glist.sort(key=lambda km: int(pos[km[0][0]]))   # children in buffer order
                G = len(glist)
                members = np.asarray([m for _, m in glist], dtype=np.int64)      # (G, K)
                kids = np.asarray([k for k, _ in glist], dtype=np.int64)         # (G, C)
                out_nodes = members.reshape(-1)
                pos[out_nodes] = n_pos + np.arange(out_nodes.size)
                edge = off[members][:, :, None] + np.arange(C)[None, None, :]    # (G, K, C)
                cp = pos[kids].reshape(-1)
                rng_ = (int(cp[0]), int(cp[-1]) + 1) if (np.diff(cp) == 1).all() else None
                buckets.append(_Bucket(
                    SUM, n_pos, n_pos + out_nodes.size, torch.as_tensor(cp),
                    (G, C, K), torch.as_tensor(edge), bool((kind[kids] == LEAF).all()),
                    bool(binary[kids].all()), out_nodes, rng_))
                n_pos += out_nodes.size
        self._buckets = buckets
        self._pos = pos
        self.n_buffer = int(n_pos)
        self._root_pos = int(pos[s.root])
        # leaf table (V, S_max) of leaf rows for reading states off active indicators;
        # row n_leaves stands for "no such indicator"
        smax = int(s.n_states.max())
        table = np.full((s.n_vars, smax), leaves.size, dtype=np.int64)
        table[s.leaf_var[leaves], s.leaf_state[leaves]] = np.arange(leaves.size)
        self._leaf_table = torch.as_tensor(table)
        if log_weights is None:
            gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            raw = torch.as_tensor(gen.uniform(10.0, 11.0, size=s.n_weights), dtype=dtype)
            log_weights = self.normalize(raw.log())
        else:
            log_weights = torch.as_tensor(log_weights, dtype=dtype).detach().clone()
            if tuple(log_weights.shape) != (s.n_weights,):
                raise InvalidInputError(
                    f"log_weights has shape {tuple(log_weights.shape)}, the structure has "
                    f"{s.n_weights} weights")
        self.log_weights = torch.nn.Parameter(log_weights, requires_grad=False)

    # -- bookkeeping --------------------------------------------------------------------

    @property
    def n_weights(self) -> int:
        """Number of sum weights W."""
        return int(self.log_weights.shape[0])

    def positions(self, nodes) -> torch.Tensor:
        """Buffer rows of structure node ids (to index :attr:`Upward.values`)."""
        nodes = np.asarray(nodes, dtype=np.int64)
        return torch.as_tensor(self._pos[nodes])

    def node_values(self, up: Upward, nodes) -> torch.Tensor:
        """(B, *nodes.shape) log-values of structure nodes ``nodes`` from an upward pass."""
        nodes = np.asarray(nodes, dtype=np.int64)
        v = up.values[self.positions(nodes.reshape(-1))]                     # (n, B)
        return v.T.reshape((v.shape[1],) + nodes.shape)

    def normalize(self, log_w: torch.Tensor) -> torch.Tensor:
        """Normalise unconstrained log-weights per sum (a log-softmax per sum, differentiable)."""
        seg = self._seg
        m = torch.full((self._n_seg,), _NEG_INF, dtype=log_w.dtype)
        m = m.scatter_reduce(0, seg, log_w.detach(), reduce="amax", include_self=True)
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
        z = torch.zeros(self._n_seg, dtype=log_w.dtype).index_add(0, seg, torch.exp(log_w - m[seg]))
        return log_w - m[seg] - torch.log(z)[seg]

    def weights_from_counts(self, counts) -> torch.Tensor:
        """Log-weights ``log(normalise(counts))`` per sum, from (W,) non-negative counts."""
        c = torch.as_tensor(counts, dtype=torch.float64)
        if tuple(c.shape) != (self.n_weights,):
            raise InvalidInputError(f"counts have shape {tuple(c.shape)}, expected ({self.n_weights},)")
        z = torch.zeros(self._n_seg, dtype=torch.float64).index_add(0, self._seg, c)
        return torch.log(c / z[self._seg]).to(self.dtype)

    def set_log_weights(self, log_w) -> None:
        """Replace the log-weights (copied, as given: normalise them first)."""
        with torch.no_grad():
            self.log_weights.copy_(torch.as_tensor(log_w, dtype=self.dtype))

    def _batch(self, x, mask):
        s = self.structure
        return as_batch(x, mask, s.n_vars, s.n_states)

    # -- upward passes ------------------------------------------------------------------

    @staticmethod
    def _products(buf: torch.Tensor, bk: _Bucket) -> None:
        """Write the log-values of a product bucket into ``buf``."""
        B = buf.shape[1]
        a = bk.shape[1]
        for part in bk.parts:
            xc = buf.index_select(0, part.child_pos)
            if part.sizes is None:
                n = part.stop - part.start
                out = xc[:n]
                for j in range(1, a):
                    out = out + xc[j * n:(j + 1) * n]
            else:
                nb = (part.stop - part.start) // int(np.prod(part.sizes))
                out, at = None, 0
                for j, size in enumerate(part.sizes):
                    shape = [nb] + [1] * a + [B]
                    shape[1 + j] = size
                    v = xc[at:at + nb * size].view(shape)
                    at += nb * size
                    out = v if out is None else out + v
                out = out.reshape(part.stop - part.start, B)
            buf[bk.start + part.start:bk.start + part.stop] = out

    @staticmethod
    def _children(buf: torch.Tensor, bk: _Bucket) -> torch.Tensor:
        if bk.child_range is not None:
            return buf[bk.child_range[0]:bk.child_range[1]]
        return buf.index_select(0, bk.child_pos)

    def _leaf_values(self, x, mask) -> torch.Tensor:
        if int(self.structure.n_states.max()) <= 255:   # gather bytes, not int64s
            xt = x.to(torch.uint8).T.contiguous()
            hit = xt[self._leaf_var] == self._leaf_state.to(torch.uint8)     # (L, B)
        else:
            hit = x.T.contiguous()[self._leaf_var] == self._leaf_state
        if mask is not None:
            hit |= mask.T.contiguous()[self._leaf_var]
        # a table lookup: torch.where / masked_fill with -inf are several times slower on CPU
        table = torch.tensor([_NEG_INF, 0.0], dtype=self.dtype)
        return torch.take(table, hit.to(torch.int64))

    def upward(self, x, mask=None, *, mode: str = "sum", log_weights: torch.Tensor | None = None,
               validate: bool = True) -> Upward:
        """One upward pass. ``mode`` ``"sum"`` gives marginal log-values, ``"max"`` max-product.

        Args:
            x: (B, V) states; mask: (B, V) bool, True = missing (marginalised / maximised).
            log_weights: (W,) log-weights to use instead of the module's (e.g. for gradients).
            validate: check the evidence (off for internal calls on checked data).
        """
        if mode not in ("sum", "max"):
            raise InvalidInputError(f"mode must be 'sum' or 'max', got {mode!r}")
        if validate:
            x, mask = self._batch(x, mask)
        lw = self.log_weights if log_weights is None else log_weights
        B = x.shape[0]
        buf = torch.empty((self.n_buffer, B), dtype=self.dtype)
        buf[:self.n_leaves] = self._leaf_values(x, mask)
        w_lin = torch.exp(lw) if mode == "sum" else None
        grad = torch.is_grad_enabled() and lw.requires_grad
        for bk in self._buckets:
            if bk.kind == PRODUCT:
                self._products(buf, bk)
                continue
            xc = self._children(buf, bk)
            if True:
                G, C, K = bk.shape
                xc = xc.view(G, C, B)
                if mode == "sum":
                    if bk.binary:   # children are 0 or -inf: exp is a comparison
                        m = None
                        e = (xc > _NEG_INF).to(self.dtype)
                    else:
                        m = xc.detach().amax(1, keepdim=True).clamp_min_(-_GUARD)  # (G, 1, B)
                        e = torch.exp(xc - m)                                 # (G, C, B)
                    lin = torch.bmm(w_lin[bk.edge_map], e)                    # (G, K, B)
                    if grad:        # log(0) is fine forward, its gradient is not
                        pos = lin > 0
                        out = torch.where(pos, torch.log(torch.where(pos, lin, torch.ones_like(lin))),
                                          torch.full_like(lin, _NEG_INF))
                    else:
                        out = torch.log(lin)
                    if m is not None:
                        out = out + m
                else:
                    out = (xc.unsqueeze(1) + lw[bk.edge_map].unsqueeze(-1)).amax(dim=2)  # (G, K, B)
                out = out.reshape(G * K, B)
            buf[bk.start:bk.stop] = out
        return Upward(buf, buf[self._root_pos], mode)

    def forward(self, x, mask=None, log_weights: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log-likelihood of the evidence (missing variables marginalised)."""
        return self.upward(x, mask, mode="sum", log_weights=log_weights).root

    @torch.no_grad()
    def log_likelihood(self, x, mask=None) -> torch.Tensor:
        """(B,) ``log p(evidence)``; a fully missing row gives 0 (log 1)."""
        return self.upward(x, mask, mode="sum").root

    # -- downward passes ----------------------------------------------------------------

    def _downward(self, B: int, choose) -> torch.Tensor:
        """Activity (n_buffer, B) bool of the nodes reached from the root.

        Every reached product passes activity to all its children, every reached sum to one
        child. In a valid SPN a node is reached at most once per sample (the explanation is a
        tree), and so is at most one sum of a group (sums of a group share their scope):
        for sum bucket ``j`` the reached sums are given to ``choose(j, bk, kk, hit)`` as
        ``kk`` (G, B), the member of each group reached in each column, and ``hit`` (G, B),
        whether any is; it returns the chosen child position (G, B) (ignored where not hit).
        """
        act = torch.zeros((self.n_buffer, B), dtype=torch.bool)
        act[self._root_pos] = True
        flat = act.view(-1)
        cols = torch.arange(B)
        j = sum(1 for bk in self._buckets if bk.kind == SUM)
        for bk in reversed(self._buckets):
            a_out = act[bk.start:bk.stop]
            if bk.kind == PRODUCT:
                P, a = bk.shape
                src = a_out.repeat(a, 1) if a > 1 else a_out.clone()
                act.index_put_((bk.child_pos,), src, accumulate=True)
            else:
                j -= 1
                G, C, K = bk.shape
                a3 = a_out.view(G, K, B)
                if K == 1:
                    hit = a3[:, 0]
                    kk = torch.zeros((G, B), dtype=torch.int64)
                else:
                    hit = a3.any(dim=1)
                    kk = a3.to(torch.uint8).max(dim=1).indices
                if not bool(hit.any()):
                    continue
                sel = choose(j, bk, kk, hit)                                  # (G, B)
                rows = bk.child_pos.view(G, C).gather(1, sel)                 # (G, B)
                idx = (rows * B + cols)[hit]
                flat.index_put_((idx,), torch.ones_like(idx, dtype=torch.bool), accumulate=True)
        return act

    @staticmethod
    def _member_weights(lw: torch.Tensor, bk: _Bucket, kk: torch.Tensor) -> torch.Tensor:
        """(G, C, B) log-weights of the reached member ``kk`` (G, B) of each group."""
        G, C, K = bk.shape
        lwm = lw[bk.edge_map]                                                 # (G, K, C)
        if K == 1:
            return lwm[:, 0, :, None].expand(G, C, kk.shape[1])
        return lwm.transpose(1, 2).gather(2, kk.unsqueeze(1).expand(G, C, kk.shape[1]))

    def _weighted_choice(self, up: Upward):
        """A ``choose`` for :meth:`_downward`: the child maximising log-weight + child value."""
        B = up.values.shape[1]
        lw = self.log_weights.detach()

        def choose(j, bk, kk, hit):
            G, C, K = bk.shape
            xc = self._children(up.values, bk).view(G, C, B)
            return (xc + self._member_weights(lw, bk, kk)).max(dim=1).indices
        return choose

    def _states_from_activity(self, act: torch.Tensor) -> torch.Tensor:
        B = act.shape[1]
        leaf_act = torch.cat([act[:self.n_leaves], torch.zeros((1, B), dtype=act.dtype)], dim=0)
        per = leaf_act[self._leaf_table].to(torch.uint8)                      # (V, S, B)
        best, state = per.max(dim=1)
        return torch.where(best > 0, state, torch.full_like(state, -1)).T.contiguous()

    @torch.no_grad()
    def mpe(self, x, mask=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Most probable explanation: (states (B, V), max-product log-value (B,)).

        Observed variables keep their states; each missing variable gets the state of the
        indicator the downward pass reaches (the best child of every sum, weights included,
        and all children of every product). The log-value is the max over all latent and
        missing values of the joint log-probability.
        """
        states, _, value = self.mpe_path(x, mask, None)
        return states, value

    @torch.no_grad()
    def mpe_path(self, x, mask=None, nodes=None, *, rows: torch.Tensor | None = None,
                 upward: Upward | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """MPE states (B, V), whether each of ``nodes`` is in the MPE explanation ((B, n) bool,
        or None without ``nodes``), and the max-product log-value of the root (B,).

        ``rows`` (indices) restricts everything to those batch rows (results have
        ``len(rows)`` rows); ``upward`` reuses a max-product pass made on the whole evidence.
        """
        x, mask = self._batch(x, mask)
        up = self.upward(x, mask, mode="max", validate=False) if upward is None else upward
        if up.mode != "max":
            raise InvalidInputError("mpe_path needs a max-product upward pass (mode='max')")
        if rows is not None:
            rows = torch.as_tensor(rows, dtype=torch.int64)
            x = x[rows]
            mask = None if mask is None else mask[rows]
            up = up.rows(rows)
        act = self._downward(x.shape[0], self._weighted_choice(up))
        states = self._states_from_activity(act)
        states = torch.where(mask, states, x) if mask is not None else x.clone()
        on = None
        if nodes is not None:
            nodes = np.asarray(nodes, dtype=np.int64)
            on = act[self.positions(nodes.reshape(-1))].T.reshape((x.shape[0],) + nodes.shape)
        return states, on, up.root

    def _sum_bucket_of(self, nodes) -> list[tuple[int, int, int]]:
        where = {}
        j = 0
        for bk in self._buckets:
            if bk.kind != SUM:
                continue
            G, C, K = bk.shape
            for local, node in enumerate(bk.nodes):
                where[int(node)] = (j, local // K, local % K)
            j += 1
        out = []
        for nd in np.asarray(nodes, dtype=np.int64).reshape(-1):
            if int(nd) not in where:
                raise InvalidInputError(f"node {int(nd)} is not a sum node of this SPN")
            out.append(where[int(nd)])
        return out

    @torch.no_grad()
    def latent_argmax(self, x, mask=None, nodes=None, *, mode: str = "max",
                      upward: Upward | None = None) -> torch.Tensor:
        """(B, n) the value of each sum's latent: the position of its best child.

        ``mode="max"``: ``argmax_c log w_c + max-product value of child c``; ``"sum"``: the same
        with marginal child values (the bottom-up posterior mode of the latent). ``upward``
        reuses a pass of that mode made on the same evidence.
        """
        x, mask = self._batch(x, mask)
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        where = self._sum_bucket_of(nodes)
        sum_buckets = [bk for bk in self._buckets if bk.kind == SUM]
        if mode not in ("max", "sum"):
            raise InvalidInputError(f"mode must be 'max' or 'sum', got {mode!r}")
        if upward is None:
            upward = self.upward(x, mask, mode=mode, validate=False)
        elif upward.mode != mode:
            raise InvalidInputError(f"the upward pass given is in mode {upward.mode!r}, not {mode!r}")
        cols = []
        lw = self.log_weights.detach()
        for j, g, k in where:
            bk = sum_buckets[j]
            G, C, K = bk.shape
            xc = upward.values[bk.child_pos.view(G, C)[g]]                    # (C, B)
            cols.append((xc + lw[bk.edge_map[g, k]].unsqueeze(1)).argmax(0))
        if not cols:
            return torch.zeros((x.shape[0], 0), dtype=torch.int64)
        return torch.stack(cols, dim=1)

    # -- learning steps -----------------------------------------------------------------

    @torch.no_grad()
    def hard_em_counts(self, x, mask=None, *, tie_tolerance: float = TIE_TOLERANCE,
                       validate: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Counts (W,) float64 of one hard-EM step and the batch log-likelihood (B,).

        Upward pass with marginal values; downward pass sending a count to the best child of
        each reached sum, chosen without the sum's own weights (unweighted hard EM), except for
        sums directly on indicators, which choose with their weights. Children within
        ``tie_tolerance`` of the best count as tied and the tie goes to the larger weight (so
        sums over indicator products of missing variables choose by weight as well).
        """
        if validate:
            x, mask = self._batch(x, mask)
        B = x.shape[0]
        up = self.upward(x, mask, mode="sum", validate=False)
        lw = self.log_weights.detach()
        counts = torch.zeros(self.n_weights, dtype=torch.float64)
        neg = torch.full((), _NEG_INF, dtype=self.dtype)

        def choose(j, bk, kk, hit):
            G, C, K = bk.shape
            xc = self._children(up.values, bk).view(G, C, B)
            if bk.on_leaves:
                sel = (xc + self._member_weights(lw, bk, kk)).max(dim=1).indices
            else:
                best, sel = xc.max(dim=1)                                     # (G, B)
                cand = xc >= (best - tie_tolerance).unsqueeze(1)              # (G, C, B)
                tied = cand.sum(dim=1) > 1
                if bool((tied & hit).any()):                                  # ties: by weight
                    lwk = self._member_weights(lw, bk, kk)                    # (G, C, B)
                    sel = torch.where(tied, torch.where(cand, lwk, neg).max(dim=1).indices, sel)
            edges = bk.edge_map[torch.arange(G).unsqueeze(1), kk, sel]        # (G, B)
            counts.index_add_(0, edges[hit], torch.ones((), dtype=torch.float64).expand(int(hit.sum())))
            return sel

        self._downward(B, choose)
        return counts, up.root

    def soft_em_counts(self, x, mask=None, *, validate: bool = True
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """Expected counts (W,) float64 of one soft-EM step and the batch log-likelihood (B,).

        The expected count of edge (sum s, child c) over the batch is
        ``sum_b w_sc * S_c(x_b) * dS_root/dS_s / S_root(x_b)``, the gradient of
        ``sum_b log p(x_b)`` with respect to ``log w_sc``.
        """
        if validate:
            x, mask = self._batch(x, mask)
        lw = self.log_weights.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            ll = self.upward(x, mask, mode="sum", log_weights=lw, validate=False).root
            finite = torch.isfinite(ll)
            total = ll[finite].sum()
            (grad,) = torch.autograd.grad(total, lw)
        return grad.detach().to(torch.float64), ll.detach()


def compile_spn(structure: SPNStructure, *, log_weights=None,
                rng: np.random.Generator | int | None = None,
                dtype: torch.dtype = torch.float32) -> CompiledSPN:
    """Compile ``structure`` into a :class:`CompiledSPN` (see its arguments)."""
    return CompiledSPN(structure, log_weights=log_weights, rng=rng, dtype=dtype)


# -- learning loops -----------------------------------------------------------------------

class Adam:
    """Adam (Kingma and Ba 2015) on a list of tensors, with bias correction.

    A few lines instead of ``torch.optim.Adam``, whose first construction imports
    ``torch._dynamo`` (seconds of start-up for a step that costs microseconds here).
    """

    def __init__(self, params: Sequence[torch.Tensor], lr: float = 0.05, betas=(0.9, 0.999),
                 eps: float = 1e-8):
        self.params = list(params)
        self.lr, (self.b1, self.b2), self.eps = float(lr), betas, float(eps)
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
        for p, m, v in zip(self.params, self.m, self.v):
            if p.grad is None:
                continue
            g = p.grad
            m.mul_(self.b1).add_(g, alpha=1 - self.b1)
            v.mul_(self.b2).addcmul_(g, g, value=1 - self.b2)
            p.sub_(self.lr * (m / c1) / ((v / c2).sqrt() + self.eps))


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _batches(n: int, batch_size: int | None, gen: np.random.Generator, shuffle: bool):
    order = gen.permutation(n) if shuffle else np.arange(n)
    bs = n if not batch_size or batch_size >= n else int(batch_size)
    return [torch.as_tensor(order[i:i + bs]) for i in range(0, n, bs)]


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, leave=False)


def _check_fit_args(tol, max_epochs, batch_size):
    if not tol >= 0:
        raise InvalidInputError(f"tol must be >= 0, got {tol}")
    if int(max_epochs) < 1:
        raise InvalidInputError(f"max_epochs must be >= 1, got {max_epochs}")
    if batch_size is not None and int(batch_size) < 1:
        raise InvalidInputError(f"batch_size must be >= 1 or None, got {batch_size}")


def initial_counts(spn: CompiledSPN, pseudo_count: float) -> np.ndarray:
    """Start counts for hard EM: ``pseudo_count`` per weight, spread like the current weights.

    Each sum's counts total ``pseudo_count * n_children`` (on average ``pseudo_count`` per
    weight) and are proportional to its current weights, so the first update keeps the
    symmetry-breaking perturbation of the initial weights for sums that get no count.
    """
    w = torch.exp(spn.log_weights.detach().to(torch.float64))
    n_children = torch.zeros(spn._n_seg, dtype=torch.float64).index_add(
        0, spn._seg, torch.ones_like(w))
    return (pseudo_count * n_children[spn._seg] * w).numpy()


def fit_hard_em(spn: CompiledSPN, x, mask=None, *, pseudo_count: float = 20.0, tol: float = 0.05,
                max_epochs: int = 100, batch_size: int | None = 256, counts=None,
                rng: np.random.Generator | int | None = None, progress: bool = False) -> FitResult:
    """Hard EM as the DGSM authors did it; updates ``spn``'s weights in place.

    Counts start at ``pseudo_count`` per weight (see :func:`initial_counts`; or continue from
    ``counts``) and accumulate across batches and epochs; after every batch the weights become
    ``normalise(counts)``. Each batch: :meth:`CompiledSPN.hard_em_counts`. Stops when the mean
    training log-likelihood of an epoch changes by less than ``tol`` from the epoch before, or
    after ``max_epochs``.

    Args:
        spn: the network to train.
        x: (N, V) training states; mask: (N, V) bool missing marks or None.
        pseudo_count: start count per weight (> 0).
        tol: stopping threshold on the change of the mean log-likelihood per sample.
        max_epochs: epoch limit.
        batch_size: samples per weight update (None: the whole set).
        counts: (W,) counts to continue from instead of the pseudo-counts.
        rng: randomness of the batch order.
        progress: show a tqdm bar on stderr.
    """
    _check_fit_args(tol, max_epochs, batch_size)
    if not pseudo_count > 0:
        raise InvalidInputError(f"pseudo_count must be > 0, got {pseudo_count}")
    x, mask = spn._batch(x, mask)
    gen = _rng(rng)
    acc = torch.as_tensor(initial_counts(spn, pseudo_count) if counts is None else
                          np.asarray(counts, dtype=np.float64).copy())
    if acc.shape != (spn.n_weights,):
        raise InvalidInputError(f"counts have shape {tuple(acc.shape)}, expected ({spn.n_weights},)")
    hist: list[float] = []
    converged = False
    t0 = time.perf_counter()
    bar = _progress(max_epochs, "hard EM", progress)
    for _ in range(int(max_epochs)):
        total, n = 0.0, 0
        for idx in _batches(x.shape[0], batch_size, gen, True):
            c, ll = spn.hard_em_counts(x[idx], None if mask is None else mask[idx], validate=False)
            acc += c
            spn.set_log_weights(spn.weights_from_counts(acc))
            total += float(ll.double().sum())
            n += idx.numel()
        hist.append(total / max(n, 1))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(ll=f"{hist[-1]:.3f}")
        if len(hist) >= 2 and abs(hist[-1] - hist[-2]) < tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    return FitResult(np.asarray(hist), len(hist), converged, time.perf_counter() - t0, acc.numpy())


def fit_soft_em(spn: CompiledSPN, x, mask=None, *, pseudo_count: float = 1.0, tol: float = 0.05,
                max_epochs: int = 100, batch_size: int | None = 256,
                rng: np.random.Generator | int | None = None, progress: bool = False) -> FitResult:
    """Soft (expectation) EM; updates ``spn``'s weights in place.

    Each epoch sums the expected counts (:meth:`CompiledSPN.soft_em_counts`) of every batch
    under the epoch's fixed weights, then sets ``w = normalise(pseudo_count + counts)`` (MAP
    EM with a symmetric Dirichlet prior). Stops like :func:`fit_hard_em`.
    """
    _check_fit_args(tol, max_epochs, batch_size)
    if not pseudo_count >= 0:
        raise InvalidInputError(f"pseudo_count must be >= 0, got {pseudo_count}")
    x, mask = spn._batch(x, mask)
    gen = _rng(rng)
    hist: list[float] = []
    converged = False
    acc = None
    t0 = time.perf_counter()
    bar = _progress(max_epochs, "soft EM", progress)
    for _ in range(int(max_epochs)):
        acc = torch.full((spn.n_weights,), float(pseudo_count), dtype=torch.float64)
        total, n = 0.0, 0
        for idx in _batches(x.shape[0], batch_size, gen, False):
            c, ll = spn.soft_em_counts(x[idx], None if mask is None else mask[idx], validate=False)
            acc += c
            total += float(ll.double().sum())
            n += idx.numel()
        if float(acc.min()) <= 0:  # a sum no sample reaches and no prior: keep it as it was
            keep = acc <= 0
            acc = torch.where(keep, torch.exp(spn.log_weights.detach().double()), acc)
        spn.set_log_weights(spn.weights_from_counts(acc))
        hist.append(total / max(n, 1))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(ll=f"{hist[-1]:.3f}")
        if len(hist) >= 2 and abs(hist[-1] - hist[-2]) < tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    return FitResult(np.asarray(hist), len(hist), converged, time.perf_counter() - t0,
                     None if acc is None else acc.numpy())


def fit_gradient(spn: CompiledSPN, x, mask=None, *, objective: str = "ll", class_var: int | None = None,
                 learning_rate: float = 0.05, tol: float = 0.05, max_epochs: int = 100,
                 batch_size: int | None = 256, rng: np.random.Generator | int | None = None,
                 progress: bool = False) -> FitResult:
    """Gradient descent (Adam) on unconstrained log-weights; updates ``spn`` in place.

    Args:
        objective: ``"ll"`` maximises the mean log-likelihood; ``"cll"`` the mean conditional
            log-likelihood ``log p(x_class | rest) = log p(x) - log p(x without the class)``
            of the variable ``class_var`` (which must be observed in every row).
        learning_rate: Adam step size.
        Other arguments as :func:`fit_hard_em`.
    """
    _check_fit_args(tol, max_epochs, batch_size)
    if objective not in ("ll", "cll"):
        raise InvalidInputError(f"objective must be 'll' or 'cll', got {objective!r}")
    x, mask = spn._batch(x, mask)
    if objective == "cll":
        if class_var is None or not 0 <= int(class_var) < spn.structure.n_vars:
            raise InvalidInputError(
                f"objective 'cll' needs class_var in [0, {spn.structure.n_vars}), got {class_var}")
        if mask is not None and bool(mask[:, class_var].any()):
            raise InvalidInputError(f"class variable {class_var} must be observed in every row")
    gen = _rng(rng)
    theta = torch.nn.Parameter(spn.log_weights.detach().clone())
    opt = Adam([theta], lr=learning_rate)
    hist: list[float] = []
    converged = False
    t0 = time.perf_counter()
    bar = _progress(max_epochs, f"gradient ({objective})", progress)
    for _ in range(int(max_epochs)):
        total, n = 0.0, 0
        for idx in _batches(x.shape[0], batch_size, gen, True):
            xb = x[idx]
            mb = None if mask is None else mask[idx]
            with torch.enable_grad():
                lw = spn.normalize(theta)
                ll = spn.upward(xb, mb, mode="sum", log_weights=lw, validate=False).root
                if objective == "cll":
                    mc = torch.zeros_like(xb, dtype=torch.bool) if mb is None else mb.clone()
                    mc[:, class_var] = True
                    ll = ll - spn.upward(xb, mc, mode="sum", log_weights=lw, validate=False).root
                loss = -ll.mean()
                opt.zero_grad()
                loss.backward()
            opt.step()
            total += float(ll.detach().double().sum())
            n += idx.numel()
        hist.append(total / max(n, 1))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(obj=f"{hist[-1]:.3f}")
        if len(hist) >= 2 and abs(hist[-1] - hist[-2]) < tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    spn.set_log_weights(spn.normalize(theta.detach()))
    return FitResult(np.asarray(hist), len(hist), converged, time.perf_counter() - t0, None)
