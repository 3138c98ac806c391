"""Upward passes of a :class:`~dashkb.tbox.engine.CompiledSPN`: marginal (sum) and
max-product values of every node, layer by layer (the kernels of :mod:`dashkb.tbox.engine`)."""

from __future__ import annotations

import numpy as np
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.engine.layout import CART, GUARD, MAX_CHUNK, NEG_INF, TABLE, TINY, Bucket, Upward, argmax_mid, bmm
from dashkb.tbox.spn import PRODUCT

__all__ = ["UpwardPasses"]


class UpwardPasses:
    """The upward passes of :class:`~dashkb.tbox.engine.CompiledSPN` (mixed into it; they read
    the layout its constructor builds)."""


    @staticmethod
    def _products(buf: torch.Tensor, bk: Bucket) -> None:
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
    def _children(buf: torch.Tensor, bk: Bucket) -> torch.Tensor:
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
        table = torch.tensor([NEG_INF, 0.0], dtype=self.dtype)
        return torch.take(table, hit.to(torch.int64))

    @staticmethod
    def _safe_log(lin: torch.Tensor, grad: bool) -> torch.Tensor:
        if grad:        # log(0) is fine forward, its gradient is not
            pos = lin > 0
            return torch.where(pos, torch.log(torch.where(pos, lin, torch.ones_like(lin))),
                               torch.full_like(lin, NEG_INF))
        return torch.log(lin)

    def _table(self, bk: Bucket, w, mode: str, grad: bool):
        """(G, K, n_codes) log-values of a table bucket's sums for every evidence code, and the
        linear values (sum mode) or the best child of each (max mode); ``w`` (G, K, C): linear
        weights in sum mode, log-weights in max mode."""
        if mode == "sum":
            lin = torch.bmm(w, bk.member)
            return self._safe_log(lin, grad), lin
        return argmax_mid(w.unsqueeze(-1) + bk.log_member.unsqueeze(1), 2)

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
            if bk.kind == CART and mode == "sum":     # per block (contiguous)
                out.append(tuple(w_all[bk.edge_map[:, :, b.offset:b.offset + b.n]] for b in bk.blocks))
                continue
            w = w_all[bk.edge_map]
            out.append(self._table(bk, w, mode, grad) if bk.kind == TABLE else w)
        if own:
            self._prep_cache[mode] = (lw, lw._version, out)
        return out

    @staticmethod
    def _cart_products(buf: torch.Tensor, bk: Bucket) -> torch.Tensor:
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

    def _cart2_kernel(self, buf, lbuf, scales, bk: Bucket, w: torch.Tensor, write_log: bool,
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
            bool(bk.lin_out and lbuf is not None), bool(write_log), TINY)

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
            return bmm(w, fe[0])
        if staged:
            last = fe[-1].shape[1]
            rest = n // last
            t = bmm(w.view(G, K * rest, last), fe[-1])                          # (G, K * rest, B)
            for ef in fe[-2::-1]:
                s = ef.shape[1]
                rest //= s
                t = (t.view(G, K * rest, s, B) * ef.unsqueeze(1)).sum(dim=2)
            return t
        e = fe[0]
        for ef in fe[1:]:
            e = (e.unsqueeze(2) * ef.unsqueeze(1)).reshape(G, -1, B)
        return bmm(w, e)

    def _cart_lin(self, buf: torch.Tensor, lbuf, scales, bk: Bucket, wq: tuple):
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
                    m = v.detach().amax(1, keepdim=True).clamp_min_(-GUARD)       # (G, 1, B)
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
        step = max(1, MAX_CHUNK // max(1, G * K * C))
        if step >= B:
            return (xc.unsqueeze(1) + lwm).amax(dim=2)
        return torch.cat([(xc[:, None, :, b:b + step] + lwm).amax(dim=2) for b in range(0, B, step)], dim=2)


    def _codes(self, x, mask) -> torch.Tensor:
        """(V, B) evidence codes: the state, or ``n_states[v]`` for a missing variable (uint8
        when every variable has fewer than 255 states, else int64)."""
        small = self._small_states
        xs = x.to(torch.uint8) if small else x
        if mask is not None:
            xs = torch.where(mask, self._n_states_t.to(xs.dtype), xs)
        return xs.T.contiguous()

    def _table_codes(self, xe: torch.Tensor, bk: Bucket) -> torch.Tensor:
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
            x, mask = self.check_batch(x, mask)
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
            if bk.kind == TABLE:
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
            elif bk.kind == CART:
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
                        e = (xc > NEG_INF).to(self.dtype)
                    else:
                        shift = xc.detach().amax(1, keepdim=True).clamp_min_(-GUARD)  # (G, 1, B)
                        e = torch.exp(xc - shift)                             # (G, C, B)
                    lin = bmm(prep[i], e)                                    # (G, K, B)
                else:
                    out = self._max_children(xc, prep[i])                       # (G, K, B)
            if lin is not None and bk.lin_out and lbuf is not None:
                # hand-off: values relative to the group's max, and the group's log-scale.
                # A group whose values are all 0 gets 0s (its consumers' products are 0, so
                # their log is -inf whatever the scale): the max is floored, never divided by 0
                mx = lin.detach().amax(1, keepdim=True).clamp_min_(TINY)           # (G, 1, B)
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

