"""Downward passes of a :class:`~dashkb.tbox.engine.CompiledSPN`: the MPE explanation (states,
path, latent values) and the counts of one hard- or soft-EM step."""

from __future__ import annotations

import numpy as np
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.engine.layout import CART, NEG_INF, TABLE, TIE_TOLERANCE, Bucket, Upward, argmax_mid
from dashkb.tbox.spn import PRODUCT, SUM

__all__ = ["DownwardPasses"]


class DownwardPasses:
    """The downward passes of :class:`~dashkb.tbox.engine.CompiledSPN` (mixed into it)."""


    @staticmethod
    def _cart_pair_products(buf: torch.Tensor, bk: Bucket, g: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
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

    def _cart_unweighted(self, buf: torch.Tensor, bk: Bucket, tol: float, hit: torch.Tensor,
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
                    b, a = argmax_mid(v)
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
                neg = torch.full((), NEG_INF, dtype=lwk.dtype)
                sel = sel.clone()
                sel.view(-1)[fix] = torch.where(cand, lwk, neg).max(dim=1).indices
        return sel
    def _child_values(self, up: Upward, i: int, bk: Bucket | None = None) -> torch.Tensor:
        """(G, C, B) log-values of the children of sum bucket ``i`` (fused products computed);
        ``bk`` a restriction of it to some groups (see :meth:`_restricted`)."""
        bk = self._buckets[i] if bk is None else bk
        G, C, K = bk.shape
        B = up.values.shape[1]
        if bk.kind == TABLE:
            return bk.log_member.gather(2, up.codes[i].unsqueeze(1).expand(G, C, B))
        if bk.kind == CART:
            return self._cart_products(up.values, bk)
        return self._children(up.values, bk).view(G, C, B)

    def _activate(self, flat: torch.Tensor, bk: Bucket, sel: torch.Tensor, hit: torch.Tensor, B: int) -> None:
        """Mark the nodes below the chosen children ``sel`` (G, B) of the reached sums ``hit``
        (activity is or-ed in: an index put of ``hit`` itself, no boolean indexing)."""
        G, C, K = bk.shape
        cols = torch.arange(B)
        if bk.kind == SUM:
            rows = bk.child_pos.view(G, C).gather(1, sel)                          # (G, B)
            flat.index_put_(((rows * B + cols).view(-1),), hit.reshape(-1), accumulate=True)
        elif bk.kind == TABLE:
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
    def _restricted(bk: Bucket, gidx: torch.Tensor) -> Bucket:
        """Sum bucket ``bk`` restricted to its groups ``gidx`` (for the downward pass)."""
        from dataclasses import replace

        G, C, K = bk.shape
        ng = int(gidx.shape[0])
        common = dict(shape=(ng, C, K), edge_map=bk.edge_map.index_select(0, gidx))
        if bk.kind == SUM:
            return replace(bk, child_pos=bk.child_pos.view(G, C).index_select(0, gidx).reshape(-1),
                           child_range=None, **common)
        if bk.kind == TABLE:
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

    def _kernel_down(self, up: Upward, act: torch.Tensor, bk: Bucket, weighted: bool,
                     counts: torch.Tensor | None, tol: float, sample_weight: torch.Tensor | None = None) -> bool:
        """The downward step of a one-block, two-factor Cartesian bucket by the numba kernel
        (:func:`dashkb.tbox._kernels.kernels`'s ``cart2_down``), each sample counting
        ``sample_weight[b]`` (default 1); False if it does not apply."""
        if not self.kernels or self.dtype not in (torch.float32, torch.float64):
            return False
        from dashkb.tbox._kernels import kernels

        B = act.shape[1]
        sw = (np.ones(B, dtype=np.float64) if sample_weight is None or counts is None
              else sample_weight.numpy())

        if bk.kind == TABLE:
            i = self._bucket_index[id(bk)]
            code = up.codes[i].contiguous()
            lw = self.log_weights.detach()
            arg = argmax_mid(lw[bk.edge_map].unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)[1]
            c = np.zeros(1, dtype=np.float64) if counts is None else counts.numpy()
            kernels()["table_down"](act.numpy(), code.numpy(), arg.contiguous().numpy(), bk.child_leaves.numpy(),
                                    bk.edge_map[:, :, 0].contiguous().numpy(), c, sw, bk.start, counts is not None)
            return True
        if not (bk.kind == CART and len(bk.blocks) == 1 and len(bk.blocks[0].factors) == 2
                and up.values.is_contiguous()):
            return False

        f1, f2 = bk.blocks[0].factors
        c = np.zeros(1, dtype=np.float64) if counts is None else counts.numpy()
        kernels()["cart2_down"](up.values.numpy(), act.numpy(), f1.rows.numpy(), f2.rows.numpy(),
                                bk.edge_map[:, :, 0].contiguous().numpy(), self.log_weights.detach().numpy(),
                                c, sw, bk.start, bool(weighted), float(tol), counts is not None)
        return True

    @staticmethod
    def _ramp(k: int) -> torch.Tensor:
        return torch.arange(1, k + 1, dtype=torch.uint8).view(1, k, 1)

    @staticmethod
    def _member_weights(lw: torch.Tensor, bk: Bucket, kk: torch.Tensor) -> torch.Tensor:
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
            return argmax_mid(self._child_values(upv, i, bk) + self._member_weights(lw, bk, kk))[1]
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
        x, mask = self.check_batch(x, mask)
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
        x, mask = self.check_batch(x, mask)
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

    # -- EM counts ------------------------------------------------------------------------

    @torch.no_grad()
    def hard_em_counts(self, x, mask=None, *, tie_tolerance: float = TIE_TOLERANCE,
                       validate: bool = True, sample_weight=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Counts (W,) float64 of one hard-EM step and the batch log-likelihood (B,).

        Each sample's path counts ``sample_weight[b]`` (a (B,) array of weights >= 0; default
        1 each), so the counts are ``sum_b sample_weight[b] * counts(x_b)``.

        Upward pass with marginal values; downward pass sending a count to the best child of
        each reached sum, chosen without the sum's own weights (unweighted hard EM), except for
        sums directly on indicators, which choose with their weights. Children within
        ``tie_tolerance`` of the best count as tied and the tie goes to the larger weight (so
        sums over indicator products of missing variables choose by weight as well).
        """
        if validate:
            x, mask = self.check_batch(x, mask)
        up = self.upward(x, mask, mode="sum", validate=False)
        B = x.shape[0]
        sw = None
        if sample_weight is not None:
            sw = torch.as_tensor(np.asarray(sample_weight, dtype=np.float64).reshape(-1))
            if sw.shape != (B,) or not bool(torch.isfinite(sw).all()) or bool((sw < 0).any()):
                raise InvalidInputError(f"sample_weight must be {B} finite weights >= 0, got shape {tuple(sw.shape)}")
        lw = self.log_weights.detach()
        counts = torch.zeros(self.n_weights, dtype=torch.float64)
        neg = torch.full((), NEG_INF, dtype=self.dtype)

        def add(bk, kk, sel, hit):
            # edge ids of a group's member k are consecutive: edge_map[g, k, c] = first + c
            first = bk.edge_map[:, :, 0]
            edges = (first[:, :1] if bk.shape[2] == 1 else first.gather(1, kk)) + sel   # (G, B)
            val = hit.to(torch.float64) if sw is None else hit.to(torch.float64) * sw
            counts.index_add_(0, edges.reshape(-1), val.reshape(-1))

        def choose(i, bk, kk, hit, upv):
            G, C, K = bk.shape
            sel = None
            if bk.kind == TABLE:
                # children are 0 or -inf: the unweighted choice with ties to the larger
                # weight is the weighted choice among the children consistent with the code
                arg = argmax_mid(lw[bk.edge_map].unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)[1]
                sel = arg.gather(2, upv.codes[i].unsqueeze(1).expand(G, K, B))     # (G, K, B)
                sel = sel[:, 0] if K == 1 else sel.gather(1, kk.unsqueeze(1)).squeeze(1)
            elif bk.kind == CART and not bk.on_leaves:
                sel = self._cart_unweighted(up.values, bk, tie_tolerance, hit, lw, kk)
            if sel is not None:
                add(bk, kk, sel, hit)
                return sel
            xc = self._child_values(upv, i, bk)
            if bk.on_leaves:
                sel = argmax_mid(xc + self._member_weights(lw, bk, kk))[1]
            else:
                best, sel = argmax_mid(xc)                                   # (G, B)
                cand = xc >= (best - tie_tolerance).unsqueeze(1)              # (G, C, B)
                tied = cand.sum(dim=1, dtype=torch.uint8 if C < 256 else torch.int64) > 1
                if bool((tied & hit).any()):                                  # ties: by weight
                    lwk = self._member_weights(lw, bk, kk)                    # (G, C, B)
                    sel = torch.where(tied, argmax_mid(torch.where(cand, lwk, neg))[1], sel)
            add(bk, kk, sel, hit)
            return sel

        choose.kernel = (False, counts, float(tie_tolerance), sw)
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
            x, mask = self.check_batch(x, mask)
        lw = self.log_weights.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            ll = self.upward(x, mask, mode="sum", log_weights=lw, validate=False, full=False).root
            finite = torch.isfinite(ll)
            total = ll[finite].sum()
            (grad,) = torch.autograd.grad(total, lw)
        return grad.detach().to(torch.float64), ll.detach()

