"""Sum-Product Network structure as data: nodes, scopes, validity, seeded dense generators.

This module is torch-free. It describes an SPN over categorical variables (variable ``v`` has
``n_states[v]`` states) as flat numpy arrays, builds such descriptions with :class:`SPNBuilder`,
checks them (:func:`check_structure`: completeness and decomposability) and generates them at
random with the dense generator the DGSM authors used (:func:`dense_region`,
:func:`dgsm_class_structure`). Computing with a structure is :mod:`dashkb.tbox.engine`'s job.

Node kinds:

* an *indicator* leaf ``[X_v = s]`` (value 1 when variable ``v`` is in state ``s`` or is
  missing, else 0),
* a *product* of children with pairwise disjoint scopes (decomposable),
* a *sum* of children with one and the same scope (complete); its weights live outside the
  structure, one per (sum, child) edge, in the order of :attr:`SPNStructure.child_idx`
  restricted to sums (see :meth:`SPNStructure.weight_offsets`).

Nodes are numbered in topological order (every child has a smaller id than its parent).

The dense random generator (Poon and Domingos style, as in the DGSM authors' code): at a set
of inputs, draw ``num_decomps`` distinct random partitions into ``num_subsets`` balanced blocks
(sizes differ by at most one); a block of more than one input gets ``num_mixtures`` sum nodes
over the products of its own decompositions; a block of one input contributes that input's
nodes (the indicators of a variable, or the component sums of a view); the products of a
decomposition are all combinations of one node per block, and every product of every
decomposition of a block feeds every sum of that block.

Examples:
    >>> b = SPNBuilder([2, 2])
    >>> p = [b.product([b.indicator(0, s0), b.indicator(1, s1)]) for s0 in (0, 1) for s1 in (0, 1)]
    >>> spn = b.build(b.sum(p))
    >>> spn.n_vars, spn.n_nodes, spn.n_weights
    (2, 9, 4)
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = [
    "LEAF",
    "PRODUCT",
    "SUM",
    "SPNStructure",
    "SPNBuilder",
    "check_structure",
    "node_scopes",
    "balanced_partitions",
    "dense_region",
    "dense_spn",
    "dgsm_class_structure",
    "class_mixture_structure",
]

#: Node kinds (values of :attr:`SPNStructure.kind`).
LEAF: int = 0
PRODUCT: int = 1
SUM: int = 2

_KIND_NAMES = {LEAF: "indicator", PRODUCT: "product", SUM: "sum"}


@dataclass(frozen=True, eq=False)
class SPNStructure:
    """The graph of an SPN over categorical variables, as flat arrays (no weights).

    Attributes:
        n_states: (V,) int64, number of states of each variable (>= 1).
        kind: (N,) int8, :data:`LEAF`, :data:`PRODUCT` or :data:`SUM` per node.
        leaf_var: (N,) int64, the variable of an indicator leaf (-1 for inner nodes).
        leaf_state: (N,) int64, the state of an indicator leaf (-1 for inner nodes).
        child_ptr: (N + 1,) int64, CSR offsets: the children of node ``i`` are
            ``child_idx[child_ptr[i]:child_ptr[i + 1]]``.
        child_idx: (E,) int64, child node ids (each smaller than its parent's id).
        root: id of the root node.
        groups: named arrays of node ids (for example ``"view_components"``, shape (8, 14)),
            used to read latent variables (descriptors) out of a computed network.
    """

    n_states: np.ndarray
    kind: np.ndarray
    leaf_var: np.ndarray
    leaf_state: np.ndarray
    child_ptr: np.ndarray
    child_idx: np.ndarray
    root: int
    groups: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_vars(self) -> int:
        """Number of variables V."""
        return int(self.n_states.shape[0])

    @property
    def n_nodes(self) -> int:
        """Number of nodes N."""
        return int(self.kind.shape[0])

    @property
    def n_weights(self) -> int:
        """Number of sum weights (edges from sum nodes to their children)."""
        n_children = np.diff(self.child_ptr)
        return int(n_children[self.kind == SUM].sum())

    def children(self, node: int) -> np.ndarray:
        """The child ids of ``node``."""
        return self.child_idx[self.child_ptr[node]:self.child_ptr[node + 1]]

    def weight_offsets(self) -> np.ndarray:
        """(N + 1,) int64: the weights of sum ``i`` are ``w[off[i]:off[i + 1]]`` (empty for others)."""
        n_children = np.diff(self.child_ptr)
        per = np.where(self.kind == SUM, n_children, 0)
        return np.concatenate([[0], np.cumsum(per)]).astype(np.int64)

    def weight_sum_ids(self) -> np.ndarray:
        """(W,) int64: the sum node each weight belongs to."""
        off = self.weight_offsets()
        sums = np.flatnonzero(self.kind == SUM)
        return np.repeat(sums, off[sums + 1] - off[sums]).astype(np.int64)

    def digest(self) -> str:
        """SHA-256 of the graph arrays (the same structure always has the same digest)."""
        h = hashlib.sha256()
        for a in (self.n_states, self.kind, self.leaf_var, self.leaf_state, self.child_ptr,
                  self.child_idx):
            h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
            h.update(b"|")
        h.update(str(int(self.root)).encode())
        return h.hexdigest()

    def summary(self) -> dict:
        """Counts of nodes by kind, weights and depth."""
        return {
            "n_vars": self.n_vars,
            "n_nodes": self.n_nodes,
            "n_indicators": int((self.kind == LEAF).sum()),
            "n_products": int((self.kind == PRODUCT).sum()),
            "n_sums": int((self.kind == SUM).sum()),
            "n_weights": self.n_weights,
        }


class SPNBuilder:
    """Grows an :class:`SPNStructure` node by node (ids are handed out in topological order).

    Args:
        n_states: number of states of each variable, e.g. ``[2] * 1176``.

    Indicators are created once per (variable, state); asking again returns the same id.
    """

    def __init__(self, n_states: Sequence[int]):
        n_states = np.asarray(n_states, dtype=np.int64).reshape(-1)
        if n_states.size == 0 or (n_states < 1).any():
            raise InvalidInputError(
                f"n_states must be a non-empty sequence of positive integers, got shape "
                f"{n_states.shape} with minimum {n_states.min() if n_states.size else None}")
        self.n_states = n_states
        self._kind: list[int] = []
        self._var: list[int] = []
        self._state: list[int] = []
        self._ptr: list[int] = [0]
        self._children: list[int] = []
        self._leaf: dict[tuple[int, int], int] = {}

    @property
    def n_nodes(self) -> int:
        return len(self._kind)

    def _add(self, kind: int, children: Sequence[int], var: int = -1, state: int = -1) -> int:
        node = len(self._kind)
        for c in children:
            if not 0 <= int(c) < node:
                raise InvalidInputError(
                    f"child id {c} of the new {_KIND_NAMES[kind]} node {node} must be an "
                    f"existing node id in [0, {node})")
        self._kind.append(kind)
        self._var.append(var)
        self._state.append(state)
        self._children.extend(int(c) for c in children)
        self._ptr.append(len(self._children))
        return node

    def indicator(self, var: int, state: int) -> int:
        """The id of the indicator leaf ``[X_var = state]`` (created on first use)."""
        var, state = int(var), int(state)
        if not 0 <= var < self.n_states.size:
            raise InvalidInputError(f"variable {var} must be in [0, {self.n_states.size})")
        if not 0 <= state < self.n_states[var]:
            raise InvalidInputError(
                f"state {state} of variable {var} must be in [0, {self.n_states[var]})")
        key = (var, state)
        if key not in self._leaf:
            self._leaf[key] = self._add(LEAF, (), var, state)
        return self._leaf[key]

    def indicators(self, var: int) -> list[int]:
        """The ids of all indicators of ``var``, in state order."""
        return [self.indicator(var, s) for s in range(int(self.n_states[int(var)]))]

    def product(self, children: Sequence[int]) -> int:
        """A new product node over ``children`` (ids of existing nodes)."""
        if len(children) == 0:
            raise InvalidInputError("a product node needs at least one child")
        return self._add(PRODUCT, children)

    def sum(self, children: Sequence[int]) -> int:
        """A new sum node over ``children`` (ids of existing nodes)."""
        if len(children) == 0:
            raise InvalidInputError("a sum node needs at least one child")
        return self._add(SUM, children)

    def build(self, root: int, groups: Mapping[str, np.ndarray] | None = None, *,
              check: bool = True) -> SPNStructure:
        """Freeze the nodes reachable from ``root`` into an :class:`SPNStructure`.

        Nodes not reachable from the root are dropped and ids renumbered (keeping their
        order); ``groups`` are renumbered alike (a group naming a dropped node is refused).
        With ``check`` the result goes through :func:`check_structure`.
        """
        n = len(self._kind)
        root = int(root)
        if not 0 <= root < n:
            raise InvalidInputError(f"root {root} must be an existing node id in [0, {n})")
        kind = np.asarray(self._kind, dtype=np.int8)
        ptr = np.asarray(self._ptr, dtype=np.int64)
        ch = np.asarray(self._children, dtype=np.int64)
        reach = np.zeros(n, dtype=bool)
        reach[root] = True
        for i in range(root, -1, -1):  # children have smaller ids: one reverse sweep suffices
            if reach[i]:
                reach[ch[ptr[i]:ptr[i + 1]]] = True
        new_id = np.full(n, -1, dtype=np.int64)
        keep = np.flatnonzero(reach)
        new_id[keep] = np.arange(keep.size)
        counts = np.diff(ptr)[keep]
        new_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        new_ch = new_id[np.concatenate([ch[ptr[i]:ptr[i + 1]] for i in keep])] if keep.size else ch
        new_groups = {}
        for name, ids in (groups or {}).items():
            ids = np.asarray(ids, dtype=np.int64)
            mapped = new_id[ids]
            if (mapped < 0).any():
                raise InvalidInputError(f"group {name!r} names nodes not reachable from the root")
            new_groups[name] = mapped
        s = SPNStructure(
            n_states=self.n_states.copy(),
            kind=kind[keep],
            leaf_var=np.asarray(self._var, dtype=np.int64)[keep],
            leaf_state=np.asarray(self._state, dtype=np.int64)[keep],
            child_ptr=new_ptr,
            child_idx=new_ch.astype(np.int64),
            root=int(new_id[root]),
            groups=new_groups,
        )
        if check:
            check_structure(s)
        return s


# -- validity -------------------------------------------------------------------------------

def _fmt_scope(bits: int, limit: int = 12) -> str:
    vs = []
    v = 0
    while bits and len(vs) <= limit:
        if bits & 1:
            vs.append(v)
        bits >>= 1
        v += 1
    more = ", ..." if len(vs) > limit else ""
    return "{" + ", ".join(str(x) for x in vs[:limit]) + more + "}"


def node_scopes(structure: SPNStructure) -> list[int]:
    """The scope of every node as a Python-int bitset (bit ``v`` set = variable ``v`` in scope).

    No validity check is made (see :func:`check_structure`).
    """
    s = structure
    scopes = [0] * s.n_nodes
    kind, ptr, ch, var = s.kind, s.child_ptr, s.child_idx, s.leaf_var
    for i in range(s.n_nodes):
        if kind[i] == LEAF:
            scopes[i] = 1 << int(var[i])
        else:
            acc = 0
            for c in ch[ptr[i]:ptr[i + 1]]:
                acc |= scopes[c]
            scopes[i] = acc
    return scopes


def check_structure(structure: SPNStructure) -> None:
    """Check that ``structure`` is a valid SPN; raise InvalidInputError naming the fault.

    Rules: arrays of consistent shapes; node kinds known; indicators name an existing
    variable and state; inner nodes have children, all with smaller ids (topological order);
    every product is decomposable (children scopes pairwise disjoint); every sum is complete
    (all children have the same scope); the root's scope is every variable.

    Examples:
        >>> b = SPNBuilder([2, 2])
        >>> bad = b.sum([b.indicator(0, 0), b.indicator(1, 0)])
        >>> b.build(bad)
        Traceback (most recent call last):
        ...
        dashkb.errors.InvalidInputError: sum node 2 is not complete: child 1 has scope {1} but child 0 has scope {0}
    """
    s = structure
    n = s.kind.shape[0]
    for name, a, shape in (("leaf_var", s.leaf_var, (n,)), ("leaf_state", s.leaf_state, (n,)),
                           ("child_ptr", s.child_ptr, (n + 1,))):
        if a.shape != shape:
            raise InvalidInputError(f"{name} has shape {a.shape}, expected {shape} for {n} nodes")
    if n == 0:
        raise InvalidInputError("an SPN needs at least one node")
    if s.child_ptr[0] != 0 or s.child_ptr[-1] != s.child_idx.shape[0] or (np.diff(s.child_ptr) < 0).any():
        raise InvalidInputError(
            f"child_ptr must rise from 0 to len(child_idx) = {s.child_idx.shape[0]}")
    if not 0 <= s.root < n:
        raise InvalidInputError(f"root {s.root} must be a node id in [0, {n})")
    kind, ptr, ch = s.kind, s.child_ptr, s.child_idx
    bad = np.flatnonzero(~np.isin(kind, (LEAF, PRODUCT, SUM)))
    if bad.size:
        raise InvalidInputError(f"node {bad[0]} has unknown kind {kind[bad[0]]}")
    nch = np.diff(ptr)
    for i in np.flatnonzero(kind == LEAF):
        v, st = int(s.leaf_var[i]), int(s.leaf_state[i])
        if nch[i] != 0:
            raise InvalidInputError(f"indicator node {i} must have no children, has {nch[i]}")
        if not 0 <= v < s.n_vars or not 0 <= st < s.n_states[v]:
            raise InvalidInputError(
                f"indicator node {i} names variable {v} state {st}; variables are [0, {s.n_vars})"
                + (f" and variable {v} has states [0, {s.n_states[v]})" if 0 <= v < s.n_vars else ""))
    inner = np.flatnonzero(kind != LEAF)
    empty = inner[nch[inner] == 0]
    if empty.size:
        raise InvalidInputError(f"{_KIND_NAMES[int(kind[empty[0]])]} node {empty[0]} has no children")
    parent = np.repeat(np.arange(n), nch)
    late = np.flatnonzero(ch >= parent)
    if late.size:
        e = late[0]
        raise InvalidInputError(
            f"{_KIND_NAMES[int(kind[parent[e]])]} node {parent[e]} has child {ch[e]} that is not "
            f"an earlier node (nodes must be in topological order, children first)")
    scopes = [0] * n
    for i in range(n):
        k = kind[i]
        if k == LEAF:
            scopes[i] = 1 << int(s.leaf_var[i])
            continue
        kids = ch[ptr[i]:ptr[i + 1]]
        if k == PRODUCT:
            acc = 0
            for j, c in enumerate(kids):
                sc = scopes[c]
                if acc & sc:
                    other = next(int(d) for d in kids[:j] if scopes[d] & sc)
                    raise InvalidInputError(
                        f"product node {i} is not decomposable: child {c} (scope {_fmt_scope(sc)}) "
                        f"overlaps child {other} (scope {_fmt_scope(scopes[other])}) in variables "
                        f"{_fmt_scope(acc & sc)}")
                acc |= sc
            scopes[i] = acc
        else:
            first = scopes[kids[0]]
            for c in kids[1:]:
                if scopes[c] != first:
                    raise InvalidInputError(
                        f"sum node {i} is not complete: child {c} has scope {_fmt_scope(scopes[c])} "
                        f"but child {kids[0]} has scope {_fmt_scope(first)}")
            scopes[i] = first
    full = (1 << s.n_vars) - 1
    if scopes[s.root] != full:
        missing = full & ~scopes[s.root]
        raise InvalidInputError(
            f"root node {s.root} has scope {_fmt_scope(scopes[s.root])}; it must cover every "
            f"variable, and misses {_fmt_scope(missing)}")
    for name, ids in s.groups.items():
        ids = np.asarray(ids)
        if ids.size and (ids.min() < 0 or ids.max() >= n):
            raise InvalidInputError(f"group {name!r} names node ids outside [0, {n})")


# -- the dense random generator -------------------------------------------------------------

def _n_balanced_partitions(n: int, k: int) -> int:
    """Number of distinct partitions of n labelled items into k blocks of balanced sizes."""
    q, r = divmod(n, k)
    sizes = [q + 1] * r + [q] * (k - r)
    count = math.factorial(n)
    for size in sizes:
        count //= math.factorial(size)
    count //= math.factorial(r) * math.factorial(k - r)
    return count


def balanced_partitions(items: Sequence[int], num_subsets: int, num_decomps: int,
                        rng: np.random.Generator | int | None = None) -> list[list[tuple[int, ...]]]:
    """Distinct random partitions of ``items`` into ``min(num_subsets, len(items))`` balanced blocks.

    Returns ``min(num_decomps, number of distinct balanced partitions)`` partitions, each a
    list of blocks (sorted tuples; block sizes differ by at most one), in the order drawn.

    Examples:
        >>> balanced_partitions([0, 1], 4, 3, rng=0)
        [[(0,), (1,)]]
        >>> [len(p) for p in balanced_partitions(range(8), 4, 4, rng=0)]
        [4, 4, 4, 4]
    """
    items = [int(x) for x in items]
    n = len(items)
    if n < 2:
        raise InvalidInputError(f"a partition needs at least 2 items, got {n}")
    if num_subsets < 2 or num_decomps < 1:
        raise InvalidInputError(
            f"num_subsets must be >= 2 and num_decomps >= 1, got {num_subsets} and {num_decomps}")
    gen = np.random.default_rng(rng)
    k = min(int(num_subsets), n)
    want = min(int(num_decomps), _n_balanced_partitions(n, k))
    q, r = divmod(n, k)
    sizes = [q + 1] * r + [q] * (k - r)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    seen: set[frozenset] = set()
    out: list[list[tuple[int, ...]]] = []
    arr = np.asarray(items)
    while len(out) < want:
        perm = arr[gen.permutation(n)]
        blocks = [tuple(sorted(int(x) for x in perm[bounds[j]:bounds[j + 1]])) for j in range(k)]
        key = frozenset(blocks)
        if key in seen:
            continue
        seen.add(key)
        out.append(sorted(blocks))
    return out


def dense_region(builder: SPNBuilder, inputs: Sequence[Sequence[int]], *, num_decomps: int,
                 num_subsets: int, num_mixtures: int,
                 rng: np.random.Generator | int | None = None) -> tuple[list[int], list[int]]:
    """Add a dense random sub-SPN over ``inputs`` to ``builder``; return its top products.

    Args:
        builder: the builder to add nodes to.
        inputs: one list of node ids per input (all of an input's nodes share one scope;
            inputs have disjoint scopes), e.g. the indicators of each variable.
        num_decomps: decompositions drawn at each set of more than one input.
        num_subsets: blocks per decomposition (capped by the set size).
        num_mixtures: sum nodes per block of more than one input.
        rng: randomness (``np.random.Generator | int | None``).

    Returns:
        (products, sums): the product nodes over the whole set (every combination of one
        node per block, for every decomposition), and every sum node created inside.
    """
    if len(inputs) < 2:
        raise InvalidInputError(f"dense_region needs at least 2 inputs, got {len(inputs)}")
    if num_mixtures < 1:
        raise InvalidInputError(f"num_mixtures must be >= 1, got {num_mixtures}")
    gen = np.random.default_rng(rng)
    inputs = [list(map(int, x)) for x in inputs]
    for j, x in enumerate(inputs):
        if not x:
            raise InvalidInputError(f"input {j} of dense_region has no nodes")
    created_sums: list[int] = []

    def region(items: tuple[int, ...]) -> list[int]:
        products: list[int] = []
        for blocks in balanced_partitions(items, num_subsets, num_decomps, gen):
            outs = []
            for block in blocks:
                if len(block) == 1:
                    outs.append(inputs[block[0]])
                else:
                    below = region(block)
                    sums = [builder.sum(below) for _ in range(num_mixtures)]
                    created_sums.extend(sums)
                    outs.append(sums)
            products.extend(builder.product(combo) for combo in itertools.product(*outs))
        return products

    top = region(tuple(range(len(inputs))))
    return top, created_sums


def dense_spn(n_states: Sequence[int], *, num_decomps: int = 1, num_subsets: int = 2,
              num_mixtures: int = 2, num_roots: int = 1,
              rng: np.random.Generator | int | None = None) -> SPNStructure:
    """A dense random SPN over all variables of ``n_states`` (raw indicators at the bottom).

    With ``num_roots > 1`` a top sum is placed over ``num_roots`` sums of the top products
    (group ``"top_sums"``); else the root is one sum over the top products. A single variable
    gives a sum over its indicators.

    Examples:
        >>> s = dense_spn([2, 2, 2], num_mixtures=2, rng=0)
        >>> s.summary()["n_vars"], s.n_nodes > 6
        (3, True)
    """
    b = SPNBuilder(n_states)
    if b.n_states.size == 1:
        root = b.sum(b.indicators(0))
        return b.build(root)
    top, sums = dense_region(b, [b.indicators(v) for v in range(b.n_states.size)],
                             num_decomps=num_decomps, num_subsets=num_subsets,
                             num_mixtures=num_mixtures, rng=rng)
    groups = {"inner_sums": np.asarray(sums, dtype=np.int64)}
    if num_roots > 1:
        tops = [b.sum(top) for _ in range(num_roots)]
        groups["top_sums"] = np.asarray(tops, dtype=np.int64)
        root = b.sum(tops)
    else:
        root = b.sum(top)
    return b.build(root, groups)


def dgsm_class_structure(view_variables: Sequence[Sequence[int]], n_states: int | Sequence[int], *,
                         n_view_components: int = 14, view_decomps: int = 1, view_subsets: int = 2,
                         view_mixtures: int = 4, place_decomps: int = 4, place_subsets: int = 4,
                         place_mixtures: int = 5,
                         rng: np.random.Generator | int | None = None) -> SPNStructure:
    """The sub-SPN of one DGSM place class: view sub-SPNs, then a place sub-SPN over their components.

    View level: for each view, a dense random region over its cells' indicators
    (``view_decomps`` / ``view_subsets`` / ``view_mixtures``) topped by ``n_view_components``
    sums over the view's top products (the view descriptor D^V, a latent with that many values).
    Place level: a dense random region whose inputs are the views (input ``k`` = the component
    sums of view ``k``; ``place_decomps`` / ``place_subsets`` / ``place_mixtures``), topped by
    one sum, the class's root (its latent and those of the place sums: the place descriptor).

    Args:
        view_variables: the variable ids of each view; together a partition of ``range(V)``.
        n_states: states per variable (one int for all, or a sequence of V).
        rng: randomness for the random decompositions.

    Returns:
        The structure, with groups ``"view_components"`` (n_views, n_view_components),
        ``"view_sums"`` (every sum inside the views), ``"place_sums"`` (every place-level sum,
        the root last).

    Examples:
        >>> s = dgsm_class_structure([[0, 1], [2, 3]], 2, n_view_components=3, view_mixtures=2,
        ...                          place_decomps=1, place_subsets=2, place_mixtures=2, rng=0)
        >>> s.groups["view_components"].shape, int(s.groups["place_sums"][-1]) == s.root
        ((2, 3), True)
    """
    views = [np.asarray(v, dtype=np.int64).reshape(-1) for v in view_variables]
    if len(views) < 2:
        raise InvalidInputError(f"a DGSM class needs at least 2 views, got {len(views)}")
    allv = np.concatenate(views)
    n_vars = int(allv.size)
    if np.unique(allv).size != n_vars or allv.min() != 0 or allv.max() != n_vars - 1:
        raise InvalidInputError(
            f"view_variables must partition range(V): got {n_vars} ids, {np.unique(allv).size} "
            f"distinct, from {allv.min()} to {allv.max()}")
    if any(v.size < 2 for v in views):
        raise InvalidInputError("every view needs at least 2 variables")
    if np.ndim(n_states) == 0:
        n_states = [int(n_states)] * n_vars
    if len(n_states) != n_vars:
        raise InvalidInputError(f"n_states has {len(n_states)} entries for {n_vars} variables")
    if n_view_components < 1:
        raise InvalidInputError(f"n_view_components must be >= 1, got {n_view_components}")
    gen = np.random.default_rng(rng)
    b = SPNBuilder(n_states)
    components = []
    view_sums: list[int] = []
    for v in views:
        top, sums = dense_region(b, [b.indicators(x) for x in v], num_decomps=view_decomps,
                                 num_subsets=view_subsets, num_mixtures=view_mixtures, rng=gen)
        view_sums.extend(sums)
        components.append([b.sum(top) for _ in range(n_view_components)])
    top, place_sums = dense_region(b, components, num_decomps=place_decomps,
                                   num_subsets=place_subsets, num_mixtures=place_mixtures, rng=gen)
    root = b.sum(top)
    groups = {
        "view_components": np.asarray(components, dtype=np.int64),
        "view_sums": np.asarray(view_sums, dtype=np.int64),
        "place_sums": np.asarray(place_sums + [root], dtype=np.int64),
    }
    return b.build(root, groups)


def class_mixture_structure(class_structures: Sequence[SPNStructure], *, check: bool = True) -> SPNStructure:
    """The single SPN over (cells, C): a root sum over ``[C = c] * S_c`` for each class sub-SPN.

    All class sub-SPNs must be over the same variables; the class variable C is appended as
    the last variable (with ``len(class_structures)`` states). The root's weights are the class
    priors. Groups of each class are kept as ``"<name>/<c>"``, plus ``"class_roots"``.

    Node order: the indicators (shared by the classes, by variable and state; those of C
    last), then each class's inner nodes in their own order, then the class products and the
    root, so the weights are each class's weights in order, then the root's. With ``check``
    the result goes through :func:`check_structure` (valid class structures always give a
    valid mixture; skipping the check saves a second on DGSM-sized structures).
    """
    if len(class_structures) < 1:
        raise InvalidInputError("class_mixture_structure needs at least one class structure")
    ns = class_structures[0].n_states
    for c, s in enumerate(class_structures):
        if not np.array_equal(s.n_states, ns):
            raise InvalidInputError(
                f"class structure {c} has variables {s.n_states.shape} differing from class 0's")
    n_cls = len(class_structures)
    n_vars = int(ns.shape[0])
    smax = int(max(int(ns.max()), n_cls))
    # shared indicators: every (variable, state) used by some class, then the class indicators
    keys = np.unique(np.concatenate([s.leaf_var[s.kind == LEAF] * smax + s.leaf_state[s.kind == LEAF]
                                     for s in class_structures]))
    n_leaf = keys.size + n_cls
    leaf_var = np.concatenate([keys // smax, np.full(n_cls, n_vars)])
    leaf_state = np.concatenate([keys % smax, np.arange(n_cls)])
    kinds = [np.full(n_leaf, LEAF, dtype=np.int8)]
    counts = [np.zeros(n_leaf, dtype=np.int64)]
    children: list[np.ndarray] = []
    groups: dict[str, np.ndarray] = {}
    roots = []
    at = n_leaf
    for c, s in enumerate(class_structures):
        leaf = s.kind == LEAF
        inner = ~leaf
        mapping = np.empty(s.n_nodes, dtype=np.int64)
        mapping[leaf] = np.searchsorted(keys, s.leaf_var[leaf] * smax + s.leaf_state[leaf])
        mapping[inner] = at + np.arange(int(inner.sum()))
        at += int(inner.sum())
        nch = np.diff(s.child_ptr)
        kinds.append(s.kind[inner])
        counts.append(nch[inner])
        children.append(mapping[s.child_idx])   # leaves have no children: edges of inner nodes only
        roots.append(int(mapping[s.root]))
        for name, ids in s.groups.items():
            groups[f"{name}/{c}"] = mapping[np.asarray(ids, dtype=np.int64)]
    class_roots = at + np.arange(n_cls)
    kinds += [np.full(n_cls, PRODUCT, dtype=np.int8), np.array([SUM], dtype=np.int8)]
    counts += [np.full(n_cls, 2, dtype=np.int64), np.array([n_cls], dtype=np.int64)]
    children += [np.stack([keys.size + np.arange(n_cls), np.asarray(roots)], axis=1).reshape(-1), class_roots]
    kind = np.concatenate(kinds)
    n = kind.size
    leaf_var_all = np.full(n, -1, dtype=np.int64)
    leaf_state_all = np.full(n, -1, dtype=np.int64)
    leaf_var_all[:n_leaf] = leaf_var
    leaf_state_all[:n_leaf] = leaf_state
    groups["class_roots"] = class_roots.astype(np.int64)
    out = SPNStructure(
        n_states=np.concatenate([ns, [n_cls]]).astype(np.int64),
        kind=kind,
        leaf_var=leaf_var_all,
        leaf_state=leaf_state_all,
        child_ptr=np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int64),
        child_idx=np.concatenate(children).astype(np.int64),
        root=int(n - 1),
        groups=groups,
    )
    if check:
        check_structure(out)
    return out
