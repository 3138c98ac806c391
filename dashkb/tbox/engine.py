"""A layer-wise SPN engine in PyTorch: log-space inference and learning on batches.

:func:`compile_spn` turns an :class:`~dashkb.tbox.spn.SPNStructure` into a
:class:`CompiledSPN`, a ``torch.nn.Module`` whose only state is the vector of log-weights (one
per sum edge, in the structure's edge order). The nodes are laid out in one value buffer per
batch, layer by layer (a node's layer is one more than its deepest child), and every layer is
computed by a few tensor operations, never by a Python loop over nodes. Sums are computed by
one of three kernels, chosen at compile time for each group of sums sharing one ordered child
list:

* **Cartesian (fused product-sum, as EinsumNetworks do)**: when the children are products
  used by no other node (the dense generator's products of its blocks' sums), grouped into
  blocks that are all combinations of a few *factor* node lists, the products are never
  stored. For a block with factors ``a`` and ``b`` the sum is
  ``log sum_ij w_kij exp(a_i) exp(b_j) = m_a + m_b + log sum_ij w_kij e_a,i e_b,j`` with
  ``e = exp(x - max(x))`` taken over the factors' values only (``s_a + s_b`` exponentials
  instead of ``s_a * s_b``), then an outer product and a batched matmul (or a two-stage
  contraction when that is smaller), then one log; several blocks (decompositions) are
  scaled to a common shift first. In max-product mode the products are formed by broadcast
  adds and maximised with the log-weights (in column chunks to bound memory).
* **Table**: when the children are indicators of a few variables (at most
  :data:`TABLE_MAX_CODES` joint codes, each variable in a state or missing), or products of
  such indicators, the sums' log-values are a table over the codes, computed from the weights
  (``W @ member``: 0/1 membership of each child in each code) and read by one gather per
  batch: the indicators of those variables are never evaluated.
* **Generic**: a guarded log-sum-exp matmul ``m + log(exp(x - m) @ W)`` over children rows of
  the buffer (``m = max(x)``, replaced by ``-1e30`` where all children are -inf), or in
  max-product mode ``max_c(x_c + log w_ck)``.

In sum mode consecutive layers hand values over in linear form: a sum group's outputs are
kept relative to a power of two or their max, with one log-scale per group and column, and a
factor that reads a whole group takes them as they are (no log at the producer, no exp and
max at the consumer); a pass that only needs the root (``upward(..., full=False)``, as
:meth:`CompiledSPN.log_likelihood`) writes no log-value no operation reads. Without
gradients, one-block two-factor Cartesian buckets (most of a DGSM) and the downward steps of
those and of table buckets run as numba kernels (:mod:`dashkb.tbox._kernels`; ``kernels=False``
keeps everything in torch), which keep the products in registers.

Products that feed other nodes than one sum group (and named nodes of ``groups``) are kept in
the buffer: index gathers and sums (or broadcast adds for Cartesian runs of rows). Indicator
leaves are ``log [X_v = s]``, 0 when the variable is in state ``s`` or *missing* (the mask;
all indicators of a missing variable are 1, so it is marginalised), else -inf; only the
indicators some buffer operation reads are evaluated. ``fuse=False`` compiles every node into
the buffer (the plain layer-wise engine, a reference for the fused kernels).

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
from dataclasses import dataclass, field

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
    "TABLE_MAX_CODES",
]

_NEG_INF = float("-inf")
#: Floor of the log-sum-exp shift: where all children are -inf the shift is -_GUARD instead
#: (exp(-inf - shift) = 0, so the sum is log(0) = -inf, never NaN).
_GUARD = 1e30
#: Floor of the max of a group's linear values in the sum-mode hand-off (a normal float32).
_TINY = 1e-37



def _bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Batched matmul (G, n, m) @ (G, m, B); for a few columns as a broadcast product and sum.

    The BLAS batched matmul splits even tiny products over the intra-op threads; on a busy
    machine one call on a single grid then costs tens of milliseconds (thread hand-offs),
    which the broadcast form does not.
    """
    if b.shape[2] <= 4:
        return (a.unsqueeze(-1) * b.unsqueeze(1)).sum(dim=2)
    return torch.bmm(a, b)


def _argmax_mid(v: torch.Tensor, dim: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """(max, first index of the max) over axis ``dim`` (not the last) of ``v``.

    On CPU ``amax`` over a middle axis is vectorised and ``max``/``argmax`` with indices are
    not (several times slower): the index is recovered from ``v == max`` with an int16
    reversed ramp (the first maximal index wins, as ``max`` returns it). NaN-free input.
    """
    n = v.shape[dim]
    best = v.amax(dim, keepdim=True)
    shape = [1] * v.ndim
    shape[dim] = n
    ramp = torch.arange(n, 0, -1, dtype=torch.int16 if n < 32767 else torch.int32).view(shape)
    idx = n - ((v == best) * ramp).amax(dim)
    return best.squeeze(dim), idx.to(torch.int64)



#: Two marginal child values closer than this (in log space) count as tied in unweighted hard
#: EM, and the tie goes to the child with the larger weight. Sub-networks whose variables are
#: all missing have value log(1) = 0 only up to rounding, so exact equality would let rounding
#: noise pick the winner.
TIE_TOLERANCE: float = 1e-4

#: Largest number of joint codes (product over the variables of states + 1) of a sum group
#: computed by the table kernel.
TABLE_MAX_CODES: int = 64

#: Bucket kinds beyond PRODUCT and SUM (the generic sum kernel).
_TABLE: int = 3
_CART: int = 4

#: Elements of the (G, K, C, columns) temporary of a max-product Cartesian bucket per chunk.
_MAX_CHUNK: int = 1 << 21


@dataclass(frozen=True)
class _Factor:
    """One factor of a Cartesian block: rows ``at:at + G * size`` of the bucket's gather."""

    at: int
    size: int
    leaf: bool                # every node is an indicator (values 0 / -inf: no shift needed)
    rows: torch.Tensor        # (G, size) buffer rows
    scale_rows: torch.Tensor | None = None  # linear factor: (G,) rows of the producers' scales
    table_bucket: int = -1    # linear factor of one table bucket's groups: its index, and
    table_groups: np.ndarray | None = None  # (G,) the producing group of each group


@dataclass(frozen=True)
class _Block:
    """A Cartesian block of a group's children: all combinations of its factors' nodes
    (lexicographic, the last factor fastest), children ``offset:offset + n`` of each group."""

    offset: int
    n: int
    factors: tuple            # of _Factor
    strides: tuple            # per factor: children per step of that factor
    staged: bool = False      # contract factor by factor (see CompiledSPN._contract)


@dataclass(frozen=True)
class _Bucket:
    """One vectorised operation of a layer.

    ``kind`` PRODUCT: products of one arity (``shape`` (P, a), ``child_pos`` (a * P,) rows,
    child j of every product together, ``parts`` how to compute them). Sum kinds (``shape``
    (G, C, K): G groups of K sums over one ordered list of C children; ``edge_map`` (G, K, C)
    weight ids): SUM (generic: ``child_pos`` (G * C,) rows), _TABLE (``vars`` (G, nv),
    ``radix`` (nv,), ``member`` (G, C, n_codes) 0/1, ``log_member`` its log, ``child_leaves``
    (G, C, L) leaf rows of each child) or _CART (``blocks``, ``factor_rows``).
    """

    kind: int
    start: int                # output rows of the value buffer
    stop: int
    shape: tuple
    nodes: np.ndarray         # structure ids of the outputs, in buffer order
    edge_map: torch.Tensor | None = None
    on_leaves: bool = False   # every child is an indicator (sums only)
    child_pos: torch.Tensor | None = None
    binary: bool = False      # every child is an indicator or a product of indicators
    child_range: tuple | None = None  # (first, stop) when child_pos is one ascending run
    parts: tuple = ()
    vars: torch.Tensor | None = None
    radix: torch.Tensor | None = None
    member: torch.Tensor | None = None
    log_member: torch.Tensor | None = None
    child_leaves: torch.Tensor | None = None
    blocks: tuple = ()
    factor_rows: torch.Tensor | None = None
    group_base: int = 0       # sums: first row of this bucket's groups in the scale buffer
    lin_out: bool = False     # sums: some linear factor reads the outputs (sum mode)
    table_direct: bool = False  # table: its readers are numba-kernel factors reading the table
    log_needed: bool = True   # sums: some operation (or the root) reads the log-values


def _cartesian_blocks(kids: list[np.ndarray]) -> list[tuple[tuple, list[np.ndarray]]]:
    """Split an ordered list of products (their child id arrays) into Cartesian blocks.

    Returns ``[(sizes, factors)]``: each block is the ``prod(sizes)`` next products, which are
    all combinations (lexicographic, the last child fastest) of one node of each factor (an
    array of ``sizes[j]`` node ids). A product that starts no larger block is a block of size
    one (each factor one node).
    """
    out = []
    C = len(kids)
    p = 0
    while p < C:
        a = kids[p].size
        q = p
        while q < C and kids[q].size == a:
            q += 1
        rows = np.stack(kids[p:q])                                       # (n, a)
        base = rows[0]
        sizes = [1] * a
        stride = 1
        others = np.ones(a, dtype=bool)
        for j in range(a - 1, -1, -1):
            # factor j steps every `stride` products while the other children stay those of
            # the first product, until its node comes round again
            sub = rows[::stride]
            others[:] = True
            others[j] = False
            stop = ~(sub[:, others] == base[others]).all(axis=1) | (sub[:, j] == base[j])
            stop[0] = False
            hits = np.flatnonzero(stop)
            sizes[j] = int(hits[0]) if hits.size else int(sub.shape[0])
            stride *= sizes[j]
        n = int(np.prod(sizes))
        strides = np.cumprod([1] + sizes[::-1])[:-1][::-1]
        factors = [rows[strides[j] * np.arange(sizes[j]), j] for j in range(a)]
        t = np.arange(n)
        grid = np.stack([factors[j][(t // strides[j]) % sizes[j]] for j in range(a)], axis=1)
        if n > 1 and (len({int(v) for f in factors for v in f}) != sum(sizes)
                      or not np.array_equal(rows[:n], grid)):
            sizes = [1] * a
            n = 1
            factors = [rows[0, j:j + 1] for j in range(a)]
        out.append((tuple(int(v) for v in sizes), factors))
        p += n
    return out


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
        values: (n_values, B) log-values of the nodes, node-major (row ``positions(i)`` is
            node ``i``; :meth:`CompiledSPN.node_values` reads nodes out as (B, n)).
            Indicators that no buffer operation reads have rows ``>= n_values`` and are not
            evaluated (:meth:`CompiledSPN.node_values` computes them from the evidence).
        root: (B,) log-value of the root.
        mode: ``"sum"`` (marginal values) or ``"max"`` (max-product values).
        x: (B, V) the evidence states; mask: (B, V) bool or None.
        codes: table buckets' evidence codes (bucket index -> (G, B) int64).
        choice: max-product passes only: the best child (weights included) of the sums of
            table buckets (bucket index -> (G, K, B) int64), read by the downward pass.
    """

    values: torch.Tensor
    root: torch.Tensor
    mode: str
    x: torch.Tensor | None = None
    mask: torch.Tensor | None = None
    codes: dict = field(default_factory=dict)
    choice: dict = field(default_factory=dict)

    def rows(self, idx: torch.Tensor) -> Upward:
        """The pass restricted to batch rows ``idx``."""
        return Upward(self.values[:, idx], self.root[idx], self.mode,
                      None if self.x is None else self.x[idx],
                      None if self.mask is None else self.mask[idx],
                      {i: c[:, idx] for i, c in self.codes.items()},
                      {i: c[..., idx] for i, c in self.choice.items()})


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
        fuse: compile products used by one sum group only into that group's sums (the
            Cartesian and table kernels of the module docstring); False keeps every node in
            the value buffer (the plain engine).
        kernels: use the numba kernels of :mod:`dashkb.tbox._kernels` where they apply
            (sum-mode passes without gradients); False computes everything with torch.

    Attributes:
        structure: the structure compiled.
        log_weights: ``torch.nn.Parameter`` (W,), the only state.
    """

    def __init__(self, structure: SPNStructure, *, log_weights=None,
                 rng: np.random.Generator | int | None = None, dtype: torch.dtype = torch.float32,
                 check: bool = True, fuse: bool = True, kernels: bool = True):
        super().__init__()
        self.kernels = bool(kernels)
        if check:
            check_structure(structure)
        self.structure = structure
        self.dtype = dtype
        self.fuse = bool(fuse)
        s = structure
        n = s.n_nodes
        kind, ptr, ch = s.kind, s.child_ptr, s.child_idx
        ns = s.n_states
        off = s.weight_offsets()
        nch = np.diff(ptr)
        # compact segment ids of the weights (0..n_sums-1) for normalisation
        _, seg = np.unique(s.weight_sum_ids(), return_inverse=True)
        self._seg = torch.as_tensor(seg.astype(np.int64))
        self._n_seg = int(seg.max()) + 1 if seg.size else 0
        kids_of = [ch[ptr[i]:ptr[i + 1]] for i in range(n)]

        # sum groups: sums sharing one ordered child list
        group_key: dict[tuple, int] = {}
        group_kids: list[np.ndarray] = []
        group_members: list[list[int]] = []
        sum_group = np.full(n, -1, dtype=np.int64)
        for i in np.flatnonzero(kind == SUM):
            key = tuple(kids_of[i].tolist())
            gid = group_key.get(key)
            if gid is None:
                gid = group_key[key] = len(group_kids)
                group_kids.append(kids_of[i])
                group_members.append([])
            group_members[gid].append(int(i))
            sum_group[i] = gid
        n_groups = len(group_kids)

        # products used by exactly one sum group (and nothing else) may be fused into it
        parent = np.repeat(np.arange(n), nch)
        fused = np.zeros(n, dtype=bool)
        gkind = np.full(max(n_groups, 1), SUM, dtype=np.int64)
        gvars: list[np.ndarray | None] = [None] * n_groups
        if self.fuse and n_groups:
            named = np.zeros(n, dtype=bool)
            for ids in s.groups.values():
                named[np.asarray(ids, dtype=np.int64).reshape(-1)] = True
            named[s.root] = True
            n_par = np.bincount(ch, minlength=n)
            by_sum = kind[parent] == SUM
            n_sum_par = np.bincount(ch[by_sum], minlength=n)
            big = np.iinfo(np.int64).max
            gmin = np.full(n, big, dtype=np.int64)
            gmax = np.full(n, -1, dtype=np.int64)
            np.minimum.at(gmin, ch[by_sum], sum_group[parent[by_sum]])
            np.maximum.at(gmax, ch[by_sum], sum_group[parent[by_sum]])
            fusable = ((kind == PRODUCT) & ~named & (n_par > 0) & (n_par == n_sum_par)
                       & (gmin == gmax))
            for g in range(n_groups):
                kids = group_kids[g]
                fz = fusable[kids]
                leafish = (kind[kids] == LEAF) | fz
                if leafish.all():
                    leaves = np.concatenate([kids[kind[kids] == LEAF]]
                                            + [kids_of[c] for c in kids[fz]])
                    if (kind[leaves] == LEAF).all():
                        v = np.unique(s.leaf_var[leaves])
                        if int(np.prod(ns[v] + 1)) <= TABLE_MAX_CODES:
                            gkind[g] = _TABLE
                            gvars[g] = v
                            fused[kids[fz]] = True
                            continue
                if fz.all():
                    gkind[g] = _CART
                    fused[kids] = True

        # depth by level-synchronous sweeps (children have smaller ids; one sweep per level)
        depth = np.zeros(n, dtype=np.int64)
        has = nch > 0
        step = np.where(fused, 0, 1)[has]
        starts = ptr[:-1][has]
        while True:
            new = np.maximum.reduceat(depth[ch], starts) + step if starts.size else step
            if np.array_equal(new, depth[has]):
                break
            depth[has] = new
        # indicators read by buffer operations: children of kept products, of generic sums and
        # of fused products of Cartesian groups (and a leaf root)
        leaf_edge = kind[ch] == LEAF
        pg = np.where(kind[parent] == SUM, sum_group[parent], -1)
        fused_parent_group = np.full(n, -1, dtype=np.int64)
        for g in range(n_groups):
            if gkind[g] != SUM:
                fk = group_kids[g][fused[group_kids[g]]]
                fused_parent_group[fk] = g
        reads = np.zeros(ch.shape[0], dtype=bool)
        pk = kind[parent]
        reads |= (pk == PRODUCT) & ~fused[parent]
        reads |= (pk == SUM) & (gkind[np.maximum(pg, 0)] == SUM)
        fpg = fused_parent_group[parent]
        reads |= fused[parent] & (gkind[np.maximum(fpg, 0)] == _CART)
        needed = np.zeros(n, dtype=bool)
        needed[ch[leaf_edge & reads]] = True
        if kind[s.root] == LEAF:
            needed[s.root] = True
        leaves = np.flatnonzero(kind == LEAF)
        leaves = np.concatenate([leaves[needed[leaves]], leaves[~needed[leaves]]])
        inner = (kind != LEAF) & ~fused
        nl = int(needed[leaves].sum())
        # rows: the indicators read (0..nl-1), the inner nodes, then the indicators not read
        # (rows n_values.. : they have activity rows for the downward pass but no value rows)
        self.n_values = nl + int(inner.sum())
        pos = np.full(n, -1, dtype=np.int64)
        pos[leaves[:nl]] = np.arange(nl)
        pos[leaves[nl:]] = self.n_values + np.arange(leaves.size - nl)
        self.n_leaves = int(leaves.size)
        self._n_leaf_rows = nl
        self._leaf_var = torch.as_tensor(s.leaf_var[leaves])        # in leaf order (rows above)
        self._leaf_state = torch.as_tensor(s.leaf_state[leaves]).unsqueeze(1)
        self._leaf_var_np = np.ascontiguousarray(s.leaf_var[leaves], dtype=np.int64)   # (for the numba kernel)
        self._leaf_state_np = np.ascontiguousarray(s.leaf_state[leaves], dtype=np.int64)
        n_pos = nl
        binary = kind == LEAF   # node values can only be 0 or -inf (indicators and their products)

        # layout helpers for kept products: each is placed next to the other children of its
        # first generic parent group, so that a sum bucket's children are usually one
        # contiguous block of rows (a view, not a gather)
        first_parent_group = np.full(n, -1, dtype=np.int64)
        first_parent_slot = np.zeros(n, dtype=np.int64)
        g_first = np.zeros(n_groups + 1, dtype=np.int64)
        g_first[-1] = n
        for g in range(n_groups):
            g_first[g] = group_members[g][0]
            kids = group_kids[g]
            fresh = first_parent_group[kids] < 0
            first_parent_group[kids[fresh]] = g
            first_parent_slot[kids[fresh]] = np.flatnonzero(fresh)
        g_size = np.asarray([len(m) for m in group_members] + [0], dtype=np.int64)
        g_c = np.asarray([len(k) for k in group_kids] + [0], dtype=np.int64)

        buckets: list[_Bucket] = []
        order = np.argsort(np.where(inner, depth, -1), kind="stable")
        dsorted = np.where(inner, depth, -1)[order]
        for d in range(1, int(depth.max()) + 1 if n else 1):
            layer = order[np.searchsorted(dsorted, d):np.searchsorted(dsorted, d + 1)]
            # kept products, bucketed by arity
            prods = layer[kind[layer] == PRODUCT]
            arity = nch[prods]
            for a in np.unique(arity):
                sel = prods[arity == a]
                fg = first_parent_group[sel]
                fk = kind[ch[ptr[sel]]]   # keeps blocks of one Cartesian shape together
                sel = sel[np.lexsort((sel, first_parent_slot[sel], g_first[fg], g_size[fg], fk, g_c[fg]))]
                kids = np.stack([kids_of[i] for i in sel])                      # (P, a)
                cp = pos[kids.T.reshape(-1)]                                     # child j together
                pos[sel] = n_pos + np.arange(sel.size)
                buckets.append(_Bucket(PRODUCT, n_pos, n_pos + sel.size, (int(sel.size), int(a)), sel,
                                       child_pos=torch.as_tensor(cp), binary=bool(binary[kids].all()),
                                       parts=_product_parts(pos[kids])))
                binary[sel] = binary[kids].all(axis=1)
                n_pos += sel.size
            # sums, by group; groups bucketed by kernel and shape
            sums = layer[kind[layer] == SUM]
            glist = sorted({int(sum_group[i]) for i in sums})
            shapes: dict[tuple, list[int]] = {}
            cart_blocks: dict[int, list] = {}
            for g in glist:
                C, K = len(group_kids[g]), len(group_members[g])
                if gkind[g] == SUM:
                    key = (SUM, C, K)
                elif gkind[g] == _TABLE:
                    key = (_TABLE, C, K, tuple(int(v) for v in ns[gvars[g]]))
                else:
                    blocks = _cartesian_blocks([kids_of[c] for c in group_kids[g]])
                    cart_blocks[g] = blocks
                    sig = tuple((sz, tuple(bool((kind[f] == LEAF).all()) for f in fs)) for sz, fs in blocks)
                    key = (_CART, C, K, sig)
                shapes.setdefault(key, []).append(g)
            for key, gs in shapes.items():
                kk, C, K = key[0], key[1], key[2]
                if kk == SUM:
                    gs.sort(key=lambda g: int(pos[group_kids[g][0]]))   # children in buffer order
                G = len(gs)
                members = np.asarray([group_members[g] for g in gs], dtype=np.int64)    # (G, K)
                kids = np.asarray([group_kids[g] for g in gs], dtype=np.int64)          # (G, C)
                out_nodes = members.reshape(-1)
                start = n_pos
                pos[out_nodes] = n_pos + np.arange(out_nodes.size)
                n_pos += out_nodes.size
                edge = torch.as_tensor(off[members][:, :, None] + np.arange(C)[None, None, :])  # (G, K, C)
                on_leaves = bool((kind[kids] == LEAF).all())
                common = dict(edge_map=edge, on_leaves=on_leaves)
                if kk == SUM:
                    cp = pos[kids].reshape(-1)
                    rng_ = (int(cp[0]), int(cp[-1]) + 1) if (np.diff(cp) == 1).all() else None
                    buckets.append(_Bucket(SUM, start, n_pos, (G, C, K), out_nodes, child_pos=torch.as_tensor(cp),
                                           binary=bool(binary[kids].all()), child_range=rng_, **common))
                elif kk == _TABLE:
                    buckets.append(self._table_bucket(start, n_pos, gs, group_kids, gvars, kids_of, out_nodes,
                                                      pos, K, common))
                else:
                    buckets.append(self._cart_bucket(start, n_pos, gs, cart_blocks, pos, kind, out_nodes, K,
                                                     common))
        if n_pos != self.n_values:
            raise RuntimeError(f"layout error: {n_pos} value rows, expected {self.n_values}")
        buckets, self.n_scales = self._linear_handoff(buckets, pos)
        self._buckets = buckets
        self._bucket_index = {id(bk): i for i, bk in enumerate(buckets)}
        self._sum_buckets = [i for i, bk in enumerate(buckets) if bk.kind != PRODUCT]
        self._pos = pos
        self.n_buffer = int(self.n_values + leaves.size - nl)
        self._root_pos = int(pos[s.root])
        self._has_table = any(bk.kind == _TABLE for bk in buckets)
        # leaf table (V, S_max) of leaf activity rows for reading states off active
        # indicators; row n_buffer (always inactive) stands for "no such indicator"
        smax = int(ns.max())
        table = np.full((s.n_vars, smax), self.n_buffer, dtype=np.int64)
        table[s.leaf_var[leaves], s.leaf_state[leaves]] = pos[leaves]
        self._leaf_table = torch.as_tensor(table)
        self._n_states_t = torch.as_tensor(ns, dtype=torch.int64)
        self._n_states_np = np.ascontiguousarray(ns, dtype=np.int64)
        self._small_states = bool(ns.max() < 255)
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
        self._prep_cache: dict = {}

    def _linear_handoff(self, buckets: list, pos: np.ndarray) -> tuple[list, int]:
        """Mark the Cartesian factors that read a whole sum group (its K outputs in order) as
        *linear*: in sum mode they take the group's max-normalised linear values and one
        log-scale per group and column, so neither the producer's log nor the consumer's
        exp and max are needed. Also marks which sum buckets' log-values are read at all."""
        from dataclasses import replace

        n_rows = self.n_values
        row_bucket = np.full(n_rows, -1, dtype=np.int64)
        row_group = np.full(n_rows, -1, dtype=np.int64)
        row_member = np.full(n_rows, -1, dtype=np.int64)
        base = np.zeros(len(buckets), dtype=np.int64)
        n_scales = 0
        for i, bk in enumerate(buckets):
            if bk.kind == PRODUCT:
                continue
            G, C, K = bk.shape
            base[i] = n_scales
            n_scales += G
            r = np.arange(bk.start, bk.stop)
            row_bucket[r] = i
            row_group[r] = np.repeat(np.arange(G), K)
            row_member[r] = np.tile(np.arange(K), G)
        log_read = np.zeros(n_rows + 1, dtype=bool)
        log_read[min(int(pos[self.structure.root]), n_rows)] = True
        lin_read = np.zeros(len(buckets), dtype=bool)
        direct_ok = np.ones(len(buckets), dtype=bool)     # every linear reader reads the table
        out = []
        for bk in buckets:
            if bk.kind == PRODUCT or bk.kind == SUM:
                if bk.child_pos is not None:
                    log_read[bk.child_pos.numpy()] = True
                out.append(bk)
                continue
            if bk.kind == _TABLE:
                out.append(bk)
                continue
            blocks = []
            two = len(bk.blocks) == 1 and len(bk.blocks[0].factors) == 2
            for blk in bk.blocks:
                factors = []
                for f in blk.factors:
                    rows = f.rows.numpy()                                          # (G, size)
                    pb = row_bucket[rows]
                    ok = (not f.leaf and (pb >= 0).all()
                          and (pb == pb[:, :1]).all()
                          and (row_group[rows] == row_group[rows][:, :1]).all()
                          and (row_member[rows] == np.arange(f.size)).all()
                          and all(buckets[int(b)].shape[2] == f.size for b in np.unique(pb)))
                    if ok:
                        scale_rows = base[pb[:, 0]] + row_group[rows][:, 0]
                        producers = np.unique(pb)
                        lin_read[producers] = True
                        tables = [int(b) for b in producers if buckets[int(b)].kind == _TABLE]
                        if two and len(tables) == 1:
                            # groups produced by the table read it in place, the others (-1) the
                            # hand-off buffer
                            tb = tables[0]
                            tg = np.where(pb[:, 0] == tb, row_group[rows][:, 0], -1)
                            factors.append(replace(f, scale_rows=torch.as_tensor(scale_rows), table_bucket=tb,
                                                   table_groups=np.ascontiguousarray(tg)))
                            continue
                        direct_ok[producers] = False
                        factors.append(replace(f, scale_rows=torch.as_tensor(scale_rows)))
                    else:
                        log_read[rows.reshape(-1)] = True
                        factors.append(f)
                blocks.append(replace(blk, factors=tuple(factors)))
            out.append(replace(bk, blocks=tuple(blocks)))
        final = []
        for i, bk in enumerate(out):
            if bk.kind == PRODUCT:
                final.append(bk)
                continue
            final.append(replace(bk, group_base=int(base[i]), lin_out=bool(lin_read[i]),
                                 log_needed=bool(log_read[bk.start:bk.stop].any()),
                                 table_direct=bool(bk.kind == _TABLE and lin_read[i] and direct_ok[i])))
        return final, int(n_scales)

    def _table_bucket(self, start, stop, gs, group_kids, gvars, kids_of, out_nodes, pos, K, common) -> _Bucket:
        s = self.structure
        kind = s.kind
        G, C = len(gs), len(group_kids[gs[0]])
        vars_ = np.stack([gvars[g] for g in gs])                                 # (G, nv)
        nv = vars_.shape[1]
        base = s.n_states[vars_[0]] + 1                                          # states + missing
        radix = np.cumprod(np.r_[1, base[::-1]])[:-1][::-1].astype(np.int64)      # last fastest
        n_codes = int(np.prod(base))
        digits = (np.arange(n_codes)[:, None] // radix[None, :]) % base[None, :]  # (n_codes, nv)
        kids = np.stack([group_kids[g] for g in gs])                             # (G, C)
        ptr = s.child_ptr
        nch = np.where(kind[kids] == LEAF, 1, ptr[kids + 1] - ptr[kids])         # leaves per child
        L = int(nch.max())
        # child c's leaves: itself (an indicator) or its children, padded with its first leaf
        first = np.where(kind[kids] == LEAF, -1, ptr[kids])
        slot = np.minimum(np.arange(L)[None, None, :], nch[..., None] - 1)
        leaf_ids = np.where(first[..., None] < 0, kids[..., None],
                            s.child_idx[np.maximum(first, 0)[..., None] + slot])  # (G, C, L)
        lv, ls = s.leaf_var[leaf_ids], s.leaf_state[leaf_ids]
        at = (vars_[:, None, None, :] == lv[..., None]).argmax(-1)              # (G, C, L) var slot
        d = digits[:, at]                                                         # (n_codes, G, C, L)
        miss = base[at] - 1
        ok = ((d == ls) | (d == miss)).all(axis=-1)                               # (n_codes, G, C)
        member = torch.as_tensor(np.ascontiguousarray(ok.transpose(1, 2, 0)), dtype=self.dtype)
        log_member = torch.log(member)
        return _Bucket(_TABLE, start, stop, (G, C, len(out_nodes) // G), out_nodes,
                       vars=torch.as_tensor(vars_), radix=torch.as_tensor(radix), member=member,
                       log_member=log_member, child_leaves=torch.as_tensor(pos[leaf_ids]), **common)

    def _cart_bucket(self, start, stop, gs, cart_blocks, pos, kind, out_nodes, K, common) -> _Bucket:
        G = len(gs)
        per_group = [cart_blocks[g] for g in gs]
        blocks = []
        rows_all = []
        at = 0
        offset = 0
        for q, (sizes, _) in enumerate(per_group[0]):
            factors = []
            for j, size in enumerate(sizes):
                nodes = np.stack([per_group[t][q][1][j] for t in range(G)])     # (G, size)
                rows = pos[nodes]
                factors.append(_Factor(at, int(size), bool((kind[nodes] == LEAF).all()),
                                       torch.as_tensor(rows)))
                rows_all.append(rows.reshape(-1))
                at += G * size
            nq = int(np.prod(sizes))
            strides = tuple(int(v) for v in np.cumprod([1] + list(sizes[::-1]))[:-1][::-1])
            staged = len(sizes) > 1 and K < sizes[-1]
            blocks.append(_Block(offset, nq, tuple(factors), strides, staged))
            offset += nq
        C = offset
        return _Bucket(_CART, start, stop, (G, C, K), out_nodes, blocks=tuple(blocks),
                       factor_rows=torch.as_tensor(np.concatenate(rows_all)), **common)

    # -- bookkeeping --------------------------------------------------------------------

    @property
    def n_weights(self) -> int:
        """Number of sum weights W."""
        return int(self.log_weights.shape[0])

    def positions(self, nodes) -> torch.Tensor:
        """Buffer rows of structure node ids (to index :attr:`Upward.values`).

        Products fused into their parent sums have no row (InvalidInputError).
        """
        nodes = np.asarray(nodes, dtype=np.int64)
        p = self._pos[nodes]
        if (p < 0).any():
            bad = int(nodes.reshape(-1)[np.flatnonzero(p.reshape(-1) < 0)[0]])
            raise InvalidInputError(
                f"node {bad} is a product fused into its parent sums and has no value of its "
                f"own; compile with fuse=False to read it")
        return torch.as_tensor(p)

    def node_values(self, up: Upward, nodes) -> torch.Tensor:
        """(B, *nodes.shape) log-values of structure nodes ``nodes`` from an upward pass."""
        nodes = np.asarray(nodes, dtype=np.int64)
        rows = self.positions(nodes.reshape(-1))
        lazy = rows >= self.n_values                      # indicators the pass did not read
        if bool(lazy.any()):
            if up.x is None:
                raise InvalidInputError("this upward pass carries no evidence to evaluate indicators with")
            v = torch.empty((rows.shape[0], up.values.shape[1]), dtype=up.values.dtype)
            v[~lazy] = up.values[rows[~lazy]]
            v[lazy] = self._leaf_values(up.x, up.mask, rows[lazy] - self.n_values + self._n_leaf_rows)
        else:
            v = up.values[rows]                                               # (n, B)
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

    def _leaf_values(self, x, mask, rows: torch.Tensor | slice | None = None, xe=None) -> torch.Tensor:
        """(n, B) log-values of the indicators ``rows`` in leaf order (default: those read);
        ``xe`` the evidence codes (:meth:`_codes`) if already made."""
        if rows is None:
            rows = slice(0, self._n_leaf_rows)
        lv, ls = self._leaf_var[rows], self._leaf_state[rows]
        if xe is None:
            xe = self._codes(x, mask)
        xv = xe.index_select(0, lv) if isinstance(lv, torch.Tensor) else xe[lv]    # (L, B)
        hit = xv == ls.to(xe.dtype)
        if mask is not None:      # missing: the code is n_states[v]
            hit |= xv == self._n_states_t[lv].unsqueeze(1).to(xe.dtype)
        # a table lookup: torch.where / masked_fill with -inf are several times slower on CPU
        table = torch.tensor([_NEG_INF, 0.0], dtype=self.dtype)
        return torch.take(table, hit.to(torch.int64))

    @staticmethod
    def _safe_log(lin: torch.Tensor, grad: bool) -> torch.Tensor:
        if grad:        # log(0) is fine forward, its gradient is not
            pos = lin > 0
            return torch.where(pos, torch.log(torch.where(pos, lin, torch.ones_like(lin))),
                               torch.full_like(lin, _NEG_INF))
        return torch.log(lin)

    def _table(self, bk: _Bucket, w, mode: str, grad: bool):
        """(G, K, n_codes) log-values of a table bucket's sums for every evidence code, and the
        linear values (sum mode) or the best child of each (max mode); ``w`` (G, K, C): linear
        weights in sum mode, log-weights in max mode."""
        if mode == "sum":
            lin = torch.bmm(w, bk.member)
            return self._safe_log(lin, grad), lin
        return _argmax_mid(w.unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)

    def _prepared(self, lw: torch.Tensor, mode: str, grad: bool) -> list:
        """Per bucket, the weight-derived tensors of a pass: (G, K, C) linear weights (sum
        mode) or log-weights (max mode) of sum buckets, the tables of table buckets.

        For the module's own weights outside autograd the result is cached, keyed by the
        weights' version counter (any in-place change, e.g. :meth:`set_log_weights`,
        invalidates it): a pass over one sample then costs no weight gathers.
        """
        own = lw is self.log_weights and not grad
        if own:
            hit = self._prep_cache.get(mode)
            if hit is not None and hit[0] is lw and hit[1] == lw._version:
                return hit[2]
        w_all = torch.exp(lw) if mode == "sum" else lw
        out = []
        for bk in self._buckets:
            if bk.kind == PRODUCT:
                out.append(None)
                continue
            if bk.kind == _CART and mode == "sum":     # per block (contiguous)
                out.append(tuple(w_all[bk.edge_map[:, :, b.offset:b.offset + b.n]] for b in bk.blocks))
                continue
            w = w_all[bk.edge_map]
            out.append(self._table(bk, w, mode, grad) if bk.kind == _TABLE else w)
        if own:
            self._prep_cache[mode] = (lw, lw._version, out)
        return out

    @staticmethod
    def _cart_products(buf: torch.Tensor, bk: _Bucket) -> torch.Tensor:
        """(G, C, B) log-values of a Cartesian bucket's (fused) child products."""
        G, C, K = bk.shape
        B = buf.shape[1]
        vals = buf.index_select(0, bk.factor_rows)
        outs = []
        for blk in bk.blocks:
            p = None
            for f in blk.factors:
                v = vals[f.at:f.at + G * f.size].view(G, f.size, B)
                p = v if p is None else (p.unsqueeze(2) + v.unsqueeze(1)).reshape(G, -1, B)
            outs.append(p)
        return outs[0] if len(outs) == 1 else torch.cat(outs, dim=1)

    def _cart2_kernel(self, buf, lbuf, scales, bk: _Bucket, w: torch.Tensor, write_log: bool,
                      prep: list, codes: dict) -> None:
        """A one-block, two-factor Cartesian bucket in sum mode by the numba kernel."""
        from dashkb.tbox._kernels import kernels

        f1, f2 = bk.blocks[0].factors
        dt = buf.numpy().dtype
        none = np.zeros(1, dtype=np.int64)
        no_tab = np.zeros((1, 1, 1), dtype=dt)
        no_code = np.zeros((1, 1), dtype=np.int64)

        def spec(f):
            if f.table_bucket >= 0 and self._buckets[f.table_bucket].table_direct:
                return (f.rows.numpy(), f.scale_rows.numpy(), 3, prep[f.table_bucket][1].contiguous().numpy(),
                        codes[f.table_bucket].contiguous().numpy(), f.table_groups)
            if f.scale_rows is not None and lbuf is not None:
                return f.rows.numpy(), f.scale_rows.numpy(), 0, no_tab, no_code, none
            return f.rows.numpy(), none, 1 if f.leaf else 2, no_tab, no_code, none

        dummy = np.zeros((1, 1), dtype=dt)
        kernels()["cart2_sum"](
            buf.numpy(), dummy if lbuf is None else lbuf.numpy(), dummy if scales is None else scales.numpy(),
            *spec(f1), *spec(f2), w.detach().numpy(), bk.start, bk.group_base,
            bool(bk.lin_out and lbuf is not None), bool(write_log), _TINY)

    @staticmethod
    def _contract(w: torch.Tensor, fe: list, staged: bool) -> torch.Tensor:
        """(G, K, B) ``sum_c w[g, k, c] prod_j fe_j[g, c_j, b]`` over one Cartesian block.

        ``staged``: contract the last factor by a batched matmul, then the others one by one
        (temporaries of ``K * n / s_last`` rows instead of ``n``); else form the outer
        product of the factors (``n`` rows) and multiply it by the weights.
        """
        G, K, n = w.shape
        B = fe[0].shape[2]
        if len(fe) == 1:
            return _bmm(w, fe[0])
        if staged:
            last = fe[-1].shape[1]
            rest = n // last
            t = _bmm(w.view(G, K * rest, last), fe[-1])                          # (G, K * rest, B)
            for ef in fe[-2::-1]:
                s = ef.shape[1]
                rest //= s
                t = (t.view(G, K * rest, s, B) * ef.unsqueeze(1)).sum(dim=2)
            return t
        e = fe[0]
        for ef in fe[1:]:
            e = (e.unsqueeze(2) * ef.unsqueeze(1)).reshape(G, -1, B)
        return _bmm(w, e)

    def _cart_lin(self, buf: torch.Tensor, lbuf, scales, bk: _Bucket, wq: tuple):
        """Marginal values of a Cartesian bucket's sums as (linear (G, K, B), log-shift
        (G, 1, B) or None): ``log S = log(linear) + shift``. ``wq`` the linear weights
        (G, K, n) of each block; linear factors read ``lbuf`` and ``scales``."""
        G, C, K = bk.shape
        B = buf.shape[1]
        lins, shifts = [], []
        for blk, w in zip(bk.blocks, wq):
            m_blk = None
            fe = []
            for f in blk.factors:
                if f.scale_rows is not None and lbuf is not None:      # linear hand-off
                    fe.append(lbuf.index_select(0, f.rows.view(-1)).view(G, f.size, B))
                    m = scales.index_select(0, f.scale_rows).unsqueeze(1)         # (G, 1, B)
                    m_blk = m if m_blk is None else m_blk + m
                    continue
                v = buf.index_select(0, f.rows.view(-1)).view(G, f.size, B)
                if f.leaf:      # indicators: 0 or -inf, exp is exact without a shift
                    ef = torch.exp(v)
                else:
                    m = v.detach().amax(1, keepdim=True).clamp_min_(-_GUARD)       # (G, 1, B)
                    ef = torch.exp(v - m)
                    m_blk = m if m_blk is None else m_blk + m
                fe.append(ef)
            lins.append(self._contract(w, fe, blk.staged))
            shifts.append(m_blk)
        if len(lins) == 1:
            lin, shift = lins[0], shifts[0]
        else:
            zero = torch.zeros((G, 1, B), dtype=self.dtype)
            ms = [zero if m is None else m for m in shifts]
            shift = torch.stack(ms).amax(dim=0)
            lin = None
            for lq, mq in zip(lins, ms):
                term = lq * torch.exp(mq - shift)
                lin = term if lin is None else lin + term
        return lin, shift

    @staticmethod
    def _max_children(xc: torch.Tensor, lwm: torch.Tensor) -> torch.Tensor:
        """(G, K, B) max-product sums over children ``xc`` (G, C, B) with log-weights ``lwm``
        (G, K, C), in column chunks bounding the temporary. (Values only: ``amax`` is several
        times faster than ``max`` with indices over a middle axis; the downward pass finds
        the best child of the sums it reaches.)"""
        G, K, C = lwm.shape
        B = xc.shape[2]
        lwm = lwm.unsqueeze(-1)
        step = max(1, _MAX_CHUNK // max(1, G * K * C))
        if step >= B:
            return (xc.unsqueeze(1) + lwm).amax(dim=2)
        return torch.cat([(xc[:, None, :, b:b + step] + lwm).amax(dim=2) for b in range(0, B, step)], dim=2)

    @staticmethod
    def _cart_pair_products(buf: torch.Tensor, bk: _Bucket, g: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """(n, C) log-values of the fused child products of groups ``g`` in columns ``b``."""
        outs = []
        B = buf.shape[1]
        flat = buf.reshape(-1)
        for blk in bk.blocks:
            p = None
            for f in blk.factors:
                v = torch.take(flat, f.rows.index_select(0, g) * B + b.unsqueeze(1))   # (n, size)
                p = v if p is None else (p.unsqueeze(2) + v.unsqueeze(1)).reshape(g.shape[0], -1)
            outs.append(p)
        return outs[0] if len(outs) == 1 else torch.cat(outs, dim=1)

    def _cart_unweighted(self, buf: torch.Tensor, bk: _Bucket, tol: float, hit: torch.Tensor,
                         lw: torch.Tensor, kk: torch.Tensor) -> torch.Tensor:
        """(G, B) the best child of each group of a Cartesian bucket by child value alone
        (:meth:`hard_em_counts`): the best product of a block is the best node of each
        factor. Where a reached group has children within ``tol`` of its best, its children
        are compared one by one and the tie goes to the larger weight. None when most
        reached groups are tied (then the caller compares all children of the bucket)."""
        G, C, K = bk.shape
        B = buf.shape[1]
        vals = buf.index_select(0, bk.factor_rows)
        bests, sels, ties = [], [], []
        for blk in bk.blocks:
            tot = idx = tie = None
            for f, stride in zip(blk.factors, blk.strides):
                v = vals[f.at:f.at + G * f.size].view(G, f.size, B)
                if f.size == 1:
                    b, a = v[:, 0], None
                else:
                    b, a = _argmax_mid(v)
                    t = (v >= (b - tol).unsqueeze(1)).sum(dim=1, dtype=torch.uint8) > 1
                    tie = t if tie is None else tie | t
                tot = b if tot is None else tot + b
                if a is not None:
                    a = a * stride if stride != 1 else a
                    idx = a if idx is None else idx + a
            if idx is None:
                idx = torch.zeros((G, B), dtype=torch.int64)
            bests.append(tot)
            sels.append(idx + blk.offset if blk.offset else idx)
            ties.append(tie)
        if len(bests) == 1:
            sel, tied = sels[0], ties[0]
        else:
            bb = torch.stack(bests)                                                # (nb, G, B)
            best, q = bb.max(dim=0)
            tied = (bb >= (best - tol).unsqueeze(0)).sum(dim=0, dtype=torch.uint8) > 1
            sel = torch.stack(sels).gather(0, q.unsqueeze(0)).squeeze(0)
            if any(t is not None for t in ties):
                tt = torch.stack([torch.zeros((G, B), dtype=torch.bool) if t is None else t for t in ties])
                tied = tied | tt.gather(0, q.unsqueeze(0)).squeeze(0)
        if tied is not None:
            fix = torch.nonzero((tied & hit).reshape(-1)).squeeze(1)
            n_fix = fix.shape[0]
            if 8 * n_fix > G * B:
                return None
            if n_fix:
                g, b = torch.div(fix, B, rounding_mode="floor"), fix % B
                xc = self._cart_pair_products(buf, bk, g, b)                       # (n, C)
                best = xc.max(dim=1, keepdim=True).values
                cand = xc >= best - tol
                first = bk.edge_map[:, :, 0].reshape(-1)[g * K + kk.reshape(-1)[fix]]   # (n,)
                lwk = lw[first.unsqueeze(1) + torch.arange(C)]                     # (n, C)
                neg = torch.full((), _NEG_INF, dtype=lwk.dtype)
                sel = sel.clone()
                sel.view(-1)[fix] = torch.where(cand, lwk, neg).max(dim=1).indices
        return sel

    def _codes(self, x, mask) -> torch.Tensor:
        """(V, B) evidence codes: the state, or ``n_states[v]`` for a missing variable (uint8
        when every variable has fewer than 255 states, else int64)."""
        small = self._small_states
        xs = x.to(torch.uint8) if small else x
        if mask is not None:
            xs = torch.where(mask, self._n_states_t.to(xs.dtype), xs)
        return xs.T.contiguous()

    def _table_codes(self, xe: torch.Tensor, bk: _Bucket) -> torch.Tensor:
        """(G, B) int64 joint codes of a table bucket's variables."""
        v = bk.vars
        code = xe.index_select(0, v[:, 0])
        if v.shape[1] > 1:
            code = code * int(bk.radix[0]) if int(bk.radix[0]) != 1 else code.clone()
            for j in range(1, v.shape[1]):
                r = int(bk.radix[j])
                t = xe.index_select(0, v[:, j])
                code += t * r if r != 1 else t
        return code.to(torch.int64)

    def upward(self, x, mask=None, *, mode: str = "sum", log_weights: torch.Tensor | None = None,
               validate: bool = True, full: bool = True) -> Upward:
        """One upward pass. ``mode`` ``"sum"`` gives marginal log-values, ``"max"`` max-product.

        Args:
            x: (B, V) states; mask: (B, V) bool, True = missing (marginalised / maximised).
            log_weights: (W,) log-weights to use instead of the module's (e.g. for gradients).
            validate: check the evidence (off for internal calls on checked data).
            full: write the log-value of every node (needed by downward passes and
                :meth:`node_values`); False (sum mode) writes only those some operation reads
                (the root, children of kept products and generic sums, ...): the other rows
                of :attr:`Upward.values` are then undefined.
        """
        if mode not in ("sum", "max"):
            raise InvalidInputError(f"mode must be 'sum' or 'max', got {mode!r}")
        if validate:
            x, mask = self._batch(x, mask)
        lw = self.log_weights if log_weights is None else log_weights
        B = x.shape[0]
        buf = torch.empty((self.n_values, B), dtype=self.dtype)
        xe = self._codes(x, mask) if (self._has_table or self._n_leaf_rows) else None
        codes, choice = {}, {}
        grad = torch.is_grad_enabled() and lw.requires_grad
        prep = self._prepared(lw, mode, grad)
        lin_mode = mode == "sum" and self.n_scales > 0
        # numba kernels: sum mode, no gradient (tables read in place by the kernels)
        numba_ok = self.kernels and self.dtype in (torch.float32, torch.float64)
        direct = mode == "sum" and not grad and numba_ok
        if self._n_leaf_rows:
            if numba_ok:       # (the leaves hold no weights: no gradient flows through them)
                from dashkb.tbox._kernels import kernels

                n = self._n_leaf_rows
                kernels()["leaf_fill"](xe.numpy(), self._leaf_var_np[:n], self._leaf_state_np[:n], self._n_states_np,
                                       buf.numpy()[:n])
            else:
                buf[:self._n_leaf_rows] = self._leaf_values(x, mask, xe=xe)
        lbuf = torch.empty((self.n_values, B), dtype=self.dtype) if lin_mode else None
        scales = torch.empty((self.n_scales, B), dtype=self.dtype) if lin_mode else None
        for i, bk in enumerate(self._buckets):
            if bk.kind == PRODUCT:
                self._products(buf, bk)
                continue
            G, C, K = bk.shape
            lin = shift = out = None
            if bk.kind == _TABLE:
                code = self._table_codes(xe, bk)                                   # (G, B)
                codes[i] = code
                idx = code.unsqueeze(1).expand(G, K, B)
                if mode == "sum":
                    log_tab, lin_tab = prep[i]
                    if full or bk.log_needed:
                        out = log_tab.gather(2, idx)
                    if bk.lin_out and not (direct and bk.table_direct):   # (else read in place)
                        lin = lin_tab.gather(2, idx)
                else:
                    tab, arg = prep[i]
                    out = tab.gather(2, idx)
                    choice[i] = arg.gather(2, idx)
            elif bk.kind == _CART:
                if direct and len(bk.blocks) == 1 and len(bk.blocks[0].factors) == 2:
                    self._cart2_kernel(buf, lbuf, scales, bk, prep[i][0], full or bk.log_needed, prep, codes)
                    continue
                if mode == "sum":
                    lin, shift = self._cart_lin(buf, lbuf, scales, bk, prep[i])
                else:
                    out = self._max_children(self._cart_products(buf, bk), prep[i])
            else:
                xc = self._children(buf, bk).view(G, C, B)
                if mode == "sum":
                    if bk.binary:   # children are 0 or -inf: exp is a comparison
                        e = (xc > _NEG_INF).to(self.dtype)
                    else:
                        shift = xc.detach().amax(1, keepdim=True).clamp_min_(-_GUARD)  # (G, 1, B)
                        e = torch.exp(xc - shift)                             # (G, C, B)
                    lin = _bmm(prep[i], e)                                    # (G, K, B)
                else:
                    out = self._max_children(xc, prep[i])                       # (G, K, B)
            if lin is not None and bk.lin_out and lbuf is not None:
                # hand-off: values relative to the group's max, and the group's log-scale.
                # A group whose values are all 0 gets 0s (its consumers' products are 0, so
                # their log is -inf whatever the scale): the max is floored, never divided by 0
                mx = lin.detach().amax(1, keepdim=True).clamp_min_(_TINY)           # (G, 1, B)
                dst = lbuf[bk.start:bk.stop].view(G, K, B)
                if grad:
                    lbuf[bk.start:bk.stop] = (lin * mx.reciprocal()).reshape(G * K, B)
                else:
                    torch.mul(lin, mx.reciprocal(), out=dst)
                sc = scales[bk.group_base:bk.group_base + G].view(G, 1, B)
                torch.log(mx, out=sc)
                if shift is not None:
                    sc += shift.detach()
            if out is None and lin is not None and (full or bk.log_needed):
                if grad:
                    out = self._safe_log(lin, grad)
                    if shift is not None:
                        out = out + shift
                else:
                    dst = buf[bk.start:bk.stop].view(G, K, B)
                    torch.log(lin, out=dst)
                    if shift is not None:
                        dst += shift
                    continue
            if out is not None:
                buf[bk.start:bk.stop] = out.reshape(G * K, B)
        return Upward(buf, buf[self._root_pos], mode, x, mask, codes, choice)

    def forward(self, x, mask=None, log_weights: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) log-likelihood of the evidence (missing variables marginalised)."""
        return self.upward(x, mask, mode="sum", log_weights=log_weights, full=False).root

    @torch.no_grad()
    def log_likelihood(self, x, mask=None) -> torch.Tensor:
        """(B,) ``log p(evidence)``; a fully missing row gives 0 (log 1)."""
        return self.upward(x, mask, mode="sum", full=False).root

    # -- downward passes ----------------------------------------------------------------

    def _child_values(self, up: Upward, i: int, bk: _Bucket | None = None) -> torch.Tensor:
        """(G, C, B) log-values of the children of sum bucket ``i`` (fused products computed);
        ``bk`` a restriction of it to some groups (see :meth:`_restricted`)."""
        bk = self._buckets[i] if bk is None else bk
        G, C, K = bk.shape
        B = up.values.shape[1]
        if bk.kind == _TABLE:
            return bk.log_member.gather(2, up.codes[i].unsqueeze(1).expand(G, C, B))
        if bk.kind == _CART:
            return self._cart_products(up.values, bk)
        return self._children(up.values, bk).view(G, C, B)

    def _activate(self, flat: torch.Tensor, bk: _Bucket, sel: torch.Tensor, hit: torch.Tensor, B: int) -> None:
        """Mark the nodes below the chosen children ``sel`` (G, B) of the reached sums ``hit``
        (activity is or-ed in: an index put of ``hit`` itself, no boolean indexing)."""
        G, C, K = bk.shape
        cols = torch.arange(B)
        if bk.kind == SUM:
            rows = bk.child_pos.view(G, C).gather(1, sel)                          # (G, B)
            flat.index_put_(((rows * B + cols).view(-1),), hit.reshape(-1), accumulate=True)
        elif bk.kind == _TABLE:
            L = bk.child_leaves.shape[2]
            rows = bk.child_leaves.gather(1, sel.unsqueeze(2).expand(G, B, L))     # (G, B, L)
            flat.index_put_(((rows * B + cols[None, :, None]).view(-1),),
                            hit.unsqueeze(2).expand(G, B, L).reshape(-1), accumulate=True)
        else:
            for blk in bk.blocks:
                if len(bk.blocks) > 1:
                    local = sel - blk.offset
                    within = hit & (local >= 0) & (local < blk.n)
                    local = local.clamp(0, blk.n - 1)
                else:
                    local, within = sel, hit
                w = within.reshape(-1)
                for f, stride in zip(blk.factors, blk.strides):
                    if f.size == 1:
                        rows = f.rows.expand(G, B)
                    else:
                        k = local if stride == 1 else torch.div(local, stride, rounding_mode="floor")
                        if stride * f.size != blk.n:
                            k = k % f.size
                        rows = f.rows.gather(1, k)                                  # (G, B)
                    flat.index_put_(((rows * B + cols).reshape(-1),), w, accumulate=True)

    @staticmethod
    def _restricted(bk: _Bucket, gidx: torch.Tensor) -> _Bucket:
        """Sum bucket ``bk`` restricted to its groups ``gidx`` (for the downward pass)."""
        from dataclasses import replace

        G, C, K = bk.shape
        ng = int(gidx.shape[0])
        common = dict(shape=(ng, C, K), edge_map=bk.edge_map.index_select(0, gidx))
        if bk.kind == SUM:
            return replace(bk, child_pos=bk.child_pos.view(G, C).index_select(0, gidx).reshape(-1),
                           child_range=None, **common)
        if bk.kind == _TABLE:
            return replace(bk, log_member=bk.log_member.index_select(0, gidx),
                           child_leaves=bk.child_leaves.index_select(0, gidx), **common)
        blocks, rows_all, at = [], [], 0
        for blk in bk.blocks:
            factors = []
            for f in blk.factors:
                r = f.rows.index_select(0, gidx)
                factors.append(replace(f, at=at, rows=r, scale_rows=None if f.scale_rows is None
                                       else f.scale_rows.index_select(0, gidx)))
                rows_all.append(r.reshape(-1))
                at += r.numel()
            blocks.append(replace(blk, factors=tuple(factors)))
        return replace(bk, blocks=tuple(blocks), factor_rows=torch.cat(rows_all), **common)

    def _downward(self, up: Upward, choose, *, restrict: bool = False) -> torch.Tensor:
        """Activity (n_buffer, B) bool of the nodes reached from the root.

        Every reached product passes activity to all its children, every reached sum to one
        child. In a valid SPN a node is reached at most once per sample (the explanation is a
        tree), and so is at most one sum of a group (sums of a group share their scope):
        for sum bucket ``i`` the reached sums are given to ``choose(i, bk, kk, hit)`` as
        ``kk`` (G, B), the member of each group reached in each column, and ``hit`` (G, B),
        whether any is; it returns the chosen child position (G, B) (ignored where not hit).
        With ``restrict``, a bucket of which most groups are reached by no column is given
        to ``choose`` restricted to the groups reached (a restricted bucket, and ``kk``,
        ``hit`` and the pass's codes and choices of those groups): ``choose(i, bk, kk, hit,
        up)`` always gets the pass to read, restricted or not.
        """
        B = up.values.shape[1]
        act = torch.zeros((self.n_buffer + 1, B), dtype=torch.bool)   # last row: never active
        act[self._root_pos] = True
        flat = act.view(-1)
        for i in range(len(self._buckets) - 1, -1, -1):
            bk = self._buckets[i]
            a_out = act[bk.start:bk.stop]
            if bk.kind == PRODUCT:
                P, a = bk.shape
                src = a_out.repeat(a, 1) if a > 1 else a_out.clone()
                act.index_put_((bk.child_pos,), src, accumulate=True)
                continue
            G, C, K = bk.shape
            spec = getattr(choose, "kernel", None)
            if spec is not None and self._kernel_down(up, act, bk, *spec):
                continue
            a3 = a_out.view(G, K, B)
            if K == 1:
                hit = a3[:, 0].clone()          # a copy: activity is written below
                kk = torch.zeros((G, B), dtype=torch.int64)
            else:   # at most one member of a group is reached: its index + 1, or 0
                code = (a3.to(torch.uint8) * self._ramp(K)).amax(dim=1)
                hit = code > 0
                kk = (code.to(torch.int64) - 1).clamp_min_(0)
            if restrict and G > 1:
                reached = hit.any(dim=1)
                n_reached = int(reached.sum())
                if n_reached == 0:
                    continue
                if 4 * n_reached <= 3 * G:
                    gidx = torch.nonzero(reached).squeeze(1)
                    bkr = self._restricted(bk, gidx)
                    upr = Upward(up.values, up.root, up.mode, up.x, up.mask,
                                 {i: up.codes[i].index_select(0, gidx)} if i in up.codes else {},
                                 {i: up.choice[i].index_select(0, gidx)} if i in up.choice else {})
                    kr, hr = kk.index_select(0, gidx), hit.index_select(0, gidx)
                    self._activate(flat, bkr, choose(i, bkr, kr, hr, upr), hr, B)
                    continue
            elif not bool(hit.any()):
                continue
            sel = choose(i, bk, kk, hit, up)                                  # (G, B)
            self._activate(flat, bk, sel, hit, B)
        return act

    def _kernel_down(self, up: Upward, act: torch.Tensor, bk: _Bucket, weighted: bool,
                     counts: torch.Tensor | None, tol: float) -> bool:
        """The downward step of a one-block, two-factor Cartesian bucket by the numba kernel
        (:func:`dashkb.tbox._kernels.kernels`'s ``cart2_down``); False if it does not apply."""
        if not self.kernels or self.dtype not in (torch.float32, torch.float64):
            return False
        from dashkb.tbox._kernels import kernels

        if bk.kind == _TABLE:
            i = self._bucket_index[id(bk)]
            code = up.codes[i].contiguous()
            lw = self.log_weights.detach()
            arg = _argmax_mid(lw[bk.edge_map].unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)[1]
            c = np.zeros(1, dtype=np.float64) if counts is None else counts.numpy()
            kernels()["table_down"](act.numpy(), code.numpy(), arg.contiguous().numpy(), bk.child_leaves.numpy(),
                                    bk.edge_map[:, :, 0].contiguous().numpy(), c, bk.start, counts is not None)
            return True
        if not (bk.kind == _CART and len(bk.blocks) == 1 and len(bk.blocks[0].factors) == 2
                and up.values.is_contiguous()):
            return False

        f1, f2 = bk.blocks[0].factors
        c = np.zeros(1, dtype=np.float64) if counts is None else counts.numpy()
        kernels()["cart2_down"](up.values.numpy(), act.numpy(), f1.rows.numpy(), f2.rows.numpy(),
                                bk.edge_map[:, :, 0].contiguous().numpy(), self.log_weights.detach().numpy(),
                                c, bk.start, bool(weighted), float(tol), counts is not None)
        return True

    @staticmethod
    def _ramp(k: int) -> torch.Tensor:
        return torch.arange(1, k + 1, dtype=torch.uint8).view(1, k, 1)

    @staticmethod
    def _member_weights(lw: torch.Tensor, bk: _Bucket, kk: torch.Tensor) -> torch.Tensor:
        """(G, C, B) log-weights of the reached member ``kk`` (G, B) of each group."""
        G, C, K = bk.shape
        lwm = lw[bk.edge_map]                                                 # (G, K, C)
        if K == 1:
            return lwm[:, 0, :, None].expand(G, C, kk.shape[1])
        return lwm.transpose(1, 2).gather(2, kk.unsqueeze(1).expand(G, C, kk.shape[1]))

    def _weighted_choice(self, up: Upward):
        """A ``choose`` for :meth:`_downward`: the child maximising log-weight + child value
        (read off the max-product pass when it kept its choices)."""
        lw = self.log_weights.detach()

        def choose(i, bk, kk, hit, upv):
            ch = upv.choice.get(i)
            if ch is not None:
                return ch[:, 0] if bk.shape[2] == 1 else ch.gather(1, kk.unsqueeze(1)).squeeze(1)
            return _argmax_mid(self._child_values(upv, i, bk) + self._member_weights(lw, bk, kk))[1]
        choose.kernel = (True, None, 0.0)
        return choose

    def _states_from_activity(self, act: torch.Tensor) -> torch.Tensor:
        per = act[self._leaf_table].to(torch.uint8)                           # (V, S, B)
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
        act = self._downward(up, self._weighted_choice(up), restrict=True)
        states = self._states_from_activity(act)
        states = torch.where(mask, states, x) if mask is not None else x.clone()
        on = None
        if nodes is not None:
            nodes = np.asarray(nodes, dtype=np.int64)
            on = act[self.positions(nodes.reshape(-1))].T.reshape((x.shape[0],) + nodes.shape)
        return states, on, up.root

    def _sum_bucket_of(self, nodes) -> list[tuple[int, int, int]]:
        where = {}
        for i in self._sum_buckets:
            bk = self._buckets[i]
            G, C, K = bk.shape
            for local, node in enumerate(bk.nodes):
                where[int(node)] = (i, local // K, local % K)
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
        if mode not in ("max", "sum"):
            raise InvalidInputError(f"mode must be 'max' or 'sum', got {mode!r}")
        if upward is None:
            upward = self.upward(x, mask, mode=mode, validate=False)
        elif upward.mode != mode:
            raise InvalidInputError(f"the upward pass given is in mode {upward.mode!r}, not {mode!r}")
        cols = []
        lw = self.log_weights.detach()
        cache: dict[int, torch.Tensor] = {}
        for i, g, k in where:
            if i not in cache:
                cache[i] = self._child_values(upward, i)
            bk = self._buckets[i]
            xc = cache[i][g]                                                  # (C, B)
            cols.append((xc + lw[bk.edge_map[g, k]].unsqueeze(1)).max(dim=0).indices)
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
        up = self.upward(x, mask, mode="sum", validate=False)
        B = x.shape[0]
        lw = self.log_weights.detach()
        counts = torch.zeros(self.n_weights, dtype=torch.float64)
        neg = torch.full((), _NEG_INF, dtype=self.dtype)

        def add(bk, kk, sel, hit):
            # edge ids of a group's member k are consecutive: edge_map[g, k, c] = first + c
            first = bk.edge_map[:, :, 0]
            edges = (first[:, :1] if bk.shape[2] == 1 else first.gather(1, kk)) + sel   # (G, B)
            counts.index_add_(0, edges.reshape(-1), hit.reshape(-1).to(torch.float64))

        def choose(i, bk, kk, hit, upv):
            G, C, K = bk.shape
            sel = None
            if bk.kind == _TABLE:
                # children are 0 or -inf: the unweighted choice with ties to the larger
                # weight is the weighted choice among the children consistent with the code
                arg = _argmax_mid(lw[bk.edge_map].unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)[1]
                sel = arg.gather(2, upv.codes[i].unsqueeze(1).expand(G, K, B))     # (G, K, B)
                sel = sel[:, 0] if K == 1 else sel.gather(1, kk.unsqueeze(1)).squeeze(1)
            elif bk.kind == _CART and not bk.on_leaves:
                sel = self._cart_unweighted(up.values, bk, tie_tolerance, hit, lw, kk)
            if sel is not None:
                add(bk, kk, sel, hit)
                return sel
            xc = self._child_values(upv, i, bk)
            if bk.on_leaves:
                sel = _argmax_mid(xc + self._member_weights(lw, bk, kk))[1]
            else:
                best, sel = _argmax_mid(xc)                                   # (G, B)
                cand = xc >= (best - tie_tolerance).unsqueeze(1)              # (G, C, B)
                tied = cand.sum(dim=1, dtype=torch.uint8 if C < 256 else torch.int64) > 1
                if bool((tied & hit).any()):                                  # ties: by weight
                    lwk = self._member_weights(lw, bk, kk)                    # (G, C, B)
                    sel = torch.where(tied, _argmax_mid(torch.where(cand, lwk, neg))[1], sel)
            add(bk, kk, sel, hit)
            return sel

        choose.kernel = (False, counts, float(tie_tolerance))
        self._downward(up, choose)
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
            ll = self.upward(x, mask, mode="sum", log_weights=lw, validate=False, full=False).root
            finite = torch.isfinite(ll)
            total = ll[finite].sum()
            (grad,) = torch.autograd.grad(total, lw)
        return grad.detach().to(torch.float64), ll.detach()


def compile_spn(structure: SPNStructure, *, log_weights=None,
                rng: np.random.Generator | int | None = None,
                dtype: torch.dtype = torch.float32, fuse: bool = True, kernels: bool = True) -> CompiledSPN:
    """Compile ``structure`` into a :class:`CompiledSPN` (see its arguments)."""
    return CompiledSPN(structure, log_weights=log_weights, rng=rng, dtype=dtype, fuse=fuse, kernels=kernels)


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
    from dashkb.perception.io import progress_bar

    return progress_bar(total, desc=desc)


def _end_epoch(hist: list, total: float, n: int, bar, tol: float, label: str = "ll") -> bool:
    """Record an epoch's mean objective, advance the progress bar; True when the mean changed
    by less than ``tol`` since the previous epoch (the stopping rule)."""
    hist.append(total / max(n, 1))
    if bar is not None:
        bar.update(1)
        bar.set_postfix({label: f"{hist[-1]:.3f}"})
    return len(hist) >= 2 and abs(hist[-1] - hist[-2]) < tol


def _check_fit_args(tol, max_epochs, batch_size):
    if not tol >= 0:
        raise InvalidInputError(f"tol must be >= 0, got {tol}")
    if int(max_epochs) < 1:
        raise InvalidInputError(f"max_epochs must be >= 1, got {max_epochs}")
    if batch_size is not None and int(batch_size) < 1:
        raise InvalidInputError(f"batch_size must be >= 1 or None, got {batch_size}")


def initial_counts(spn: CompiledSPN, pseudo_count: float, per: str = "weight") -> np.ndarray:
    """Start counts for hard EM: ``pseudo_count`` per weight, spread like the current weights.

    Each sum's counts total ``pseudo_count * n_children`` (``per="weight"``: on average
    ``pseudo_count`` per weight, the authors' rule) or ``pseudo_count`` (``per="sum"``: a
    prior of the same strength for every sum, whatever its number of children) and are
    proportional to its current weights, so the first update keeps the symmetry-breaking
    perturbation of the initial weights for sums that get no count.
    """
    if per not in ("weight", "sum"):
        raise InvalidInputError(f"per must be 'weight' or 'sum', got {per!r}")
    w = torch.exp(spn.log_weights.detach().to(torch.float64))
    if per == "sum":
        return (pseudo_count * w).numpy()
    n_children = torch.zeros(spn._n_seg, dtype=torch.float64).index_add(
        0, spn._seg, torch.ones_like(w))
    return (pseudo_count * n_children[spn._seg] * w).numpy()


def fit_hard_em(spn: CompiledSPN, x, mask=None, *, pseudo_count: float = 20.0, tol: float = 0.05,
                max_epochs: int = 100, batch_size: int | None = 256, counts=None,
                accumulate: bool = True, pseudo_per: str = "weight",
                rng: np.random.Generator | int | None = None, progress: bool = False) -> FitResult:
    """Hard EM as the DGSM authors did it; updates ``spn``'s weights in place.

    With ``accumulate`` (the authors' way): counts start at ``pseudo_count`` per weight (see
    :func:`initial_counts`; or continue from ``counts``) and accumulate across batches and
    epochs; after every batch the weights become ``normalise(counts)``. Without: every epoch
    is one E-step over the whole set with the weights fixed, then one M-step,
    ``w = normalise(start counts + the epoch's counts)`` (classic hard, or Viterbi, EM: the
    counts of earlier epochs are forgotten). Each batch: :meth:`CompiledSPN.hard_em_counts`.
    Stops when the mean training log-likelihood of an epoch (as measured during it) changes
    by less than ``tol`` from the epoch before, or after ``max_epochs``.

    Args:
        spn: the network to train.
        x: (N, V) training states; mask: (N, V) bool missing marks or None.
        pseudo_count: start count per weight (> 0).
        tol: stopping threshold on the change of the mean log-likelihood per sample.
        max_epochs: epoch limit.
        batch_size: samples per weight update (None: the whole set).
        counts: (W,) counts to continue from instead of the pseudo-counts.
        accumulate: keep the counts of every epoch (see above).
        pseudo_per: ``"weight"`` or ``"sum"``, how ``pseudo_count`` is spread
            (:func:`initial_counts`).
        rng: randomness of the batch order.
        progress: show a tqdm bar on stderr.
    """
    _check_fit_args(tol, max_epochs, batch_size)
    if not pseudo_count > 0:
        raise InvalidInputError(f"pseudo_count must be > 0, got {pseudo_count}")
    x, mask = spn._batch(x, mask)
    gen = _rng(rng)
    acc = torch.as_tensor(initial_counts(spn, pseudo_count, pseudo_per) if counts is None else
                          np.asarray(counts, dtype=np.float64).copy())
    if acc.shape != (spn.n_weights,):
        raise InvalidInputError(f"counts have shape {tuple(acc.shape)}, expected ({spn.n_weights},)")
    hist: list[float] = []
    converged = False
    t0 = time.perf_counter()
    bar = _progress(max_epochs, "hard EM", progress)
    start = acc.clone()
    for _ in range(int(max_epochs)):
        total, n = 0.0, 0
        if not accumulate:
            acc = start.clone()
        for idx in _batches(x.shape[0], batch_size, gen, True):
            c, ll = spn.hard_em_counts(x[idx], None if mask is None else mask[idx], validate=False)
            acc += c
            if accumulate:
                spn.set_log_weights(spn.weights_from_counts(acc))
            total += float(ll.double().sum())
            n += idx.numel()
        if not accumulate:
            spn.set_log_weights(spn.weights_from_counts(acc))
        if _end_epoch(hist, total, n, bar, tol):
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
        if _end_epoch(hist, total, n, bar, tol):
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
                ll = spn.upward(xb, mb, mode="sum", log_weights=lw, validate=False, full=False).root
                if objective == "cll":
                    mc = torch.zeros_like(xb, dtype=torch.bool) if mb is None else mb.clone()
                    mc[:, class_var] = True
                    ll = ll - spn.upward(xb, mc, mode="sum", log_weights=lw, validate=False, full=False).root
                loss = -ll.mean()
                opt.zero_grad()
                loss.backward()
            opt.step()
            total += float(ll.detach().double().sum())
            n += idx.numel()
        if _end_epoch(hist, total, n, bar, tol, "obj"):
            converged = True
            break
    if bar is not None:
        bar.close()
    spn.set_log_weights(spn.normalize(theta.detach()))
    return FitResult(np.asarray(hist), len(hist), converged, time.perf_counter() - t0, None)
