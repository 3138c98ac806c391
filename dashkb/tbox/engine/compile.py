"""Compiling an SPN structure into the layer-wise buffer layout of :class:`CompiledSPN`.

The compiler groups sums sharing one ordered child list, picks each group's kernel
(Cartesian, table or generic; see :mod:`dashkb.tbox.engine`), lays the kept nodes out in one
value buffer layer by layer and marks the linear hand-offs between layers. The passes that
compute with the layout are mixed in from :mod:`dashkb.tbox.engine.upward` and
:mod:`dashkb.tbox.engine.downward`.
"""

from __future__ import annotations

import numpy as np
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.engine.downward import DownwardPasses
from dashkb.tbox.engine.layout import (
    CART, NEG_INF, TABLE, TABLE_MAX_CODES, Block, Bucket, Factor, Upward, as_batch, cartesian_blocks,
    product_parts,
)
from dashkb.tbox.engine.upward import UpwardPasses
from dashkb.tbox.spn import LEAF, PRODUCT, SUM, SPNStructure, check_structure

__all__ = ["CompiledSPN", "compile_spn"]


class CompiledSPN(UpwardPasses, DownwardPasses, torch.nn.Module):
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
                            gkind[g] = TABLE
                            gvars[g] = v
                            fused[kids[fz]] = True
                            continue
                if fz.all():
                    gkind[g] = CART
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
        reads |= fused[parent] & (gkind[np.maximum(fpg, 0)] == CART)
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

        buckets: list[Bucket] = []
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
                buckets.append(Bucket(PRODUCT, n_pos, n_pos + sel.size, (int(sel.size), int(a)), sel,
                                       child_pos=torch.as_tensor(cp), binary=bool(binary[kids].all()),
                                       parts=product_parts(pos[kids])))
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
                elif gkind[g] == TABLE:
                    key = (TABLE, C, K, tuple(int(v) for v in ns[gvars[g]]))
                else:
                    blocks = cartesian_blocks([kids_of[c] for c in group_kids[g]])
                    cart_blocks[g] = blocks
                    sig = tuple((sz, tuple(bool((kind[f] == LEAF).all()) for f in fs)) for sz, fs in blocks)
                    key = (CART, C, K, sig)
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
                    buckets.append(Bucket(SUM, start, n_pos, (G, C, K), out_nodes, child_pos=torch.as_tensor(cp),
                                           binary=bool(binary[kids].all()), child_range=rng_, **common))
                elif kk == TABLE:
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
        self._has_table = any(bk.kind == TABLE for bk in buckets)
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
            gen = np.random.default_rng(rng)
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
            if bk.kind == TABLE:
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
                        tables = [int(b) for b in producers if buckets[int(b)].kind == TABLE]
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
                                 table_direct=bool(bk.kind == TABLE and lin_read[i] and direct_ok[i])))
        return final, int(n_scales)

    def _table_bucket(self, start, stop, gs, group_kids, gvars, kids_of, out_nodes, pos, K, common) -> Bucket:
        s = self.structure
        kind = s.kind
        G, C = len(gs), len(group_kids[gs[0]])
        vars_ = np.stack([gvars[g] for g in gs])                                 # (G, nv)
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
        return Bucket(TABLE, start, stop, (G, C, len(out_nodes) // G), out_nodes,
                       vars=torch.as_tensor(vars_), radix=torch.as_tensor(radix), member=member,
                       log_member=log_member, child_leaves=torch.as_tensor(pos[leaf_ids]), **common)

    def _cart_bucket(self, start, stop, gs, cart_blocks, pos, kind, out_nodes, K, common) -> Bucket:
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
                factors.append(Factor(at, int(size), bool((kind[nodes] == LEAF).all()),
                                       torch.as_tensor(rows)))
                rows_all.append(rows.reshape(-1))
                at += G * size
            nq = int(np.prod(sizes))
            strides = tuple(int(v) for v in np.cumprod([1] + list(sizes[::-1]))[:-1][::-1])
            staged = len(sizes) > 1 and K < sizes[-1]
            blocks.append(Block(offset, nq, tuple(factors), strides, staged))
            offset += nq
        C = offset
        return Bucket(CART, start, stop, (G, C, K), out_nodes, blocks=tuple(blocks),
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
        m = torch.full((self._n_seg,), NEG_INF, dtype=log_w.dtype)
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

    def check_batch(self, x, mask=None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Validate evidence for this SPN: (int64 states (B, V), bool mask (B, V) or None)
        (:func:`~dashkb.tbox.engine.layout.as_batch` with the structure's variables and states)."""
        s = self.structure
        return as_batch(x, mask, s.n_vars, s.n_states)

    def children_per_weight(self) -> torch.Tensor:
        """(W,) float64: the number of children of the sum each weight belongs to."""
        ones = torch.ones(self.n_weights, dtype=torch.float64)
        n_children = torch.zeros(self._n_seg, dtype=torch.float64).index_add(0, self._seg, ones)
        return n_children[self._seg]

def compile_spn(structure: SPNStructure, *, log_weights=None,
                rng: np.random.Generator | int | None = None,
                dtype: torch.dtype = torch.float32, fuse: bool = True, kernels: bool = True) -> CompiledSPN:
    """Compile ``structure`` into a :class:`CompiledSPN` (see its arguments)."""
    return CompiledSPN(structure, log_weights=log_weights, rng=rng, dtype=dtype, fuse=fuse, kernels=kernels)

