"""The data of a compiled SPN: bucket layout records, kernel constants, evidence batches.

Shared by the compiler (:mod:`dashkb.tbox.engine.compile`) and the passes
(:mod:`dashkb.tbox.engine.upward`, :mod:`dashkb.tbox.engine.downward`); :class:`Upward` is the
value an upward pass returns and :func:`as_batch` the one evidence check.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from dashkb.errors import InvalidInputError

__all__ = [
    "Upward", "FitResult", "as_batch", "TIE_TOLERANCE", "TABLE_MAX_CODES",
    # the compiled layout, shared by the compiler and the passes
    "Factor", "Block", "Bucket", "ProductPart", "cartesian_blocks", "product_parts", "bmm", "argmax_mid",
    "TABLE", "CART", "NEG_INF", "GUARD", "TINY", "MAX_CHUNK",
]

NEG_INF = float("-inf")
#: Floor of the log-sum-exp shift: where all children are -inf the shift is -GUARD instead
#: (exp(-inf - shift) = 0, so the sum is log(0) = -inf, never NaN).
GUARD = 1e30
#: Floor of the max of a group's linear values in the sum-mode hand-off (a normal float32).
TINY = 1e-37



def bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Batched matmul (G, n, m) @ (G, m, B); for a few columns as a broadcast product and sum.

    The BLAS batched matmul splits even tiny products over the intra-op threads; on a busy
    machine one call on a single grid then costs tens of milliseconds (thread hand-offs),
    which the broadcast form does not.
    """
    if b.shape[2] <= 4:
        return (a.unsqueeze(-1) * b.unsqueeze(1)).sum(dim=2)
    return torch.bmm(a, b)


def argmax_mid(v: torch.Tensor, dim: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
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
TABLE: int = 3
CART: int = 4

#: Elements of the (G, K, C, columns) temporary of a max-product Cartesian bucket per chunk.
MAX_CHUNK: int = 1 << 21


@dataclass(frozen=True)
class Factor:
    """One factor of a Cartesian block: rows ``at:at + G * size`` of the bucket's gather."""

    at: int
    size: int
    leaf: bool                # every node is an indicator (values 0 / -inf: no shift needed)
    rows: torch.Tensor        # (G, size) buffer rows
    scale_rows: torch.Tensor | None = None  # linear factor: (G,) rows of the producers' scales
    table_bucket: int = -1    # linear factor of one table bucket's groups: its index, and
    table_groups: np.ndarray | None = None  # (G,) the producing group of each group


@dataclass(frozen=True)
class Block:
    """A Cartesian block of a group's children: all combinations of its factors' nodes
    (lexicographic, the last factor fastest), children ``offset:offset + n`` of each group."""

    offset: int
    n: int
    factors: tuple            # of Factor
    strides: tuple            # per factor: children per step of that factor
    staged: bool = False      # contract factor by factor (see CompiledSPN._contract)


@dataclass(frozen=True)
class Bucket:
    """One vectorised operation of a layer.

    ``kind`` PRODUCT: products of one arity (``shape`` (P, a), ``child_pos`` (a * P,) rows,
    child j of every product together, ``parts`` how to compute them). Sum kinds (``shape``
    (G, C, K): G groups of K sums over one ordered list of C children; ``edge_map`` (G, K, C)
    weight ids): SUM (generic: ``child_pos`` (G * C,) rows), TABLE (``vars`` (G, nv),
    ``radix`` (nv,), ``member`` (G, C, n_codes) 0/1, ``log_member`` its log, ``child_leaves``
    (G, C, L) leaf rows of each child) or CART (``blocks``, ``factor_rows``).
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


def cartesian_blocks(kids: list[np.ndarray]) -> list[tuple[tuple, list[np.ndarray]]]:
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
class ProductPart:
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


def product_parts(rows: np.ndarray) -> tuple:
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
        parts.append(ProductPart(int(lo), int(hi), sizes, torch.as_tensor(cp.astype(np.int64))))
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

