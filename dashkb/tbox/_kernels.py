"""Numba kernels of the SPN engine's fused product-sum buckets (inference without gradients).

:mod:`dashkb.tbox.engine` computes a Cartesian bucket whose groups have one block of two
factors (the dense generator's products of two blocks' sums: most of a DGSM) with
:func:`cart2_sum` when no gradient is needed: for every group ``g`` and column ``b``

``lin[k] = sum_ij w[g, k, i * s2 + j] * e1[i] * e2[j]``, then ``m = max_k lin[k]``,

with the factors' linear values ``e`` read from the hand-off buffer (``kind`` 0: values
relative to their group's max, plus that group's log-scale), from indicator rows of the
log-value buffer (``kind`` 1: 0 / -inf, so ``e = exp(x)`` is 0 or 1), from log-values
(``kind`` 2: ``e = exp(x - max x)``, the max added to the shift) or, for the sums of a table
group, straight from its table of linear values at the evidence code (``kind`` 3: sums of
weights, rescaled only when tiny; groups whose producer is no table, marked -1, as
``kind`` 0). It writes the
values rescaled by a power of two, ``lin / 2^e`` with ``2^e`` just above ``m``, and the
log-scale ``e log 2 + shift`` of each group (the
hand-off to the next layer) and, when asked, the log-values ``log lin + shift``. The torch
formulation (:meth:`dashkb.tbox.engine.upward.UpwardPasses._cart_lin`) materialises the ``s1 * s2``
products of every group and column; this one keeps them in registers, which is several times
faster. :func:`cart2_down` is the downward step of the same buckets (the MPE choice, or the
unweighted hard-EM choice with its tie rule, the counts and the activity of the chosen
factor nodes), one loop instead of a dozen tensor operations. :func:`leaf_fill` writes the
indicator leaves' log-values straight into the pass's buffer (one pass instead of a gather,
two comparisons, a table lookup and a copy). Compiled lazily on first use
(a few seconds) and cached on disk by numba.
"""

from __future__ import annotations

_KERNELS = None


def kernels():
    """Compile (once, lazily) and return the kernels as a dict of name -> function."""
    global _KERNELS
    if _KERNELS is not None:
        return _KERNELS
    import math

    import numba
    import numpy as np

    @numba.njit(cache=True, nogil=True)
    def _factor(buf, lbuf, scales, rows, srow, kind, tab, tcode, tg, g, e, m, B):
        """Linear values e (s, B) of one factor of group g; adds its log-shift to m (B,).
        Returns True when the values are the rows of lbuf, read in place (not copied)."""
        s = rows.shape[1]
        if kind == 3 and tg[g] < 0:     # a group produced by no table: as kind 0
            kind = 0
        in_place = kind == 0
        if kind == 3:           # the sums of a table group, read off its linear table
            t = tg[g]
            for b in range(B):
                c = tcode[t, b]
                mx = 0.0
                for i in range(s):
                    v = tab[t, i, c]
                    e[i, b] = v
                    if v > mx:
                        mx = v
                if mx < 1e-20:      # (sums of weights are rarely this small: then rescale)
                    if mx > 0.0:
                        r = 1.0 / mx
                        for i in range(s):
                            e[i, b] *= r
                        m[b] += math.log(mx)
                    else:
                        m[b] += -1e30
        elif kind == 0:         # (the caller reads the rows of lbuf in place)
            sr = srow[g]
            for b in range(B):
                m[b] += scales[sr, b]
        elif kind == 1:
            for i in range(s):
                r = rows[g, i]
                for b in range(B):
                    e[i, b] = 1.0 if buf[r, b] == 0.0 else 0.0
        else:
            for b in range(B):
                mx = -1e30
                for i in range(s):
                    v = buf[rows[g, i], b]
                    if v > mx:
                        mx = v
                for i in range(s):
                    e[i, b] = math.exp(buf[rows[g, i], b] - mx)
                m[b] += mx
        return in_place

    @numba.njit(cache=True, nogil=True)
    def cart2_sum(buf, lbuf, scales, rows1, srow1, kind1, tab1, tcode1, tg1,
                  rows2, srow2, kind2, tab2, tcode2, tg2, w, start, gbase, write_lin, write_log, tiny):
        G, s1 = rows1.shape
        s2 = rows2.shape[1]
        K = w.shape[1]
        B = buf.shape[1]
        dt = buf.dtype
        e1 = np.empty((s1, B), dtype=dt)
        e2 = np.empty((s2, B), dtype=dt)
        m = np.empty(B, dtype=dt)
        acc = np.empty((K, B), dtype=dt)
        mx = np.empty(B, dtype=np.float64)      # the max of each column, then 2^-exponent
        mx_bits = mx.view(np.int64)
        mx_ex = np.empty(B, dtype=np.int64)
        for g in range(G):
            m[:] = 0.0
            in1 = _factor(buf, lbuf, scales, rows1, srow1, kind1, tab1, tcode1, tg1, g, e1, m, B)
            in2 = _factor(buf, lbuf, scales, rows2, srow2, kind2, tab2, tcode2, tg2, g, e2, m, B)
            acc[:, :] = 0.0
            # four accumulators per sweep over the products (the DGSM's view mixtures are
            # four), the remaining sums one by one
            k4 = K - K % 4
            for k0 in range(0, k4, 4):
                a0, a1, a2, a3 = acc[k0], acc[k0 + 1], acc[k0 + 2], acc[k0 + 3]
                for i in range(s1):
                    x1 = lbuf[rows1[g, i]] if in1 else e1[i]
                    for j in range(s2):
                        x2 = lbuf[rows2[g, j]] if in2 else e2[j]
                        c = i * s2 + j
                        w0, w1, w2, w3 = w[g, k0, c], w[g, k0 + 1, c], w[g, k0 + 2, c], w[g, k0 + 3, c]
                        for b in range(B):
                            pv = x1[b] * x2[b]
                            a0[b] += w0 * pv
                            a1[b] += w1 * pv
                            a2[b] += w2 * pv
                            a3[b] += w3 * pv
            for k in range(k4, K):
                ak = acc[k]
                for i in range(s1):
                    x1 = lbuf[rows1[g, i]] if in1 else e1[i]
                    for j in range(s2):
                        x2 = lbuf[rows2[g, j]] if in2 else e2[j]
                        wk = w[g, k, i * s2 + j]
                        for b in range(B):
                            ak[b] += wk * (x1[b] * x2[b])
            row = start + g * K
            if write_lin:
                # rescale by a power of two (exact, no log), so that the max over the group's
                # sums lands in [0.5, 1): the max's binary exponent read off its float64 bits
                # (zero, subnormal or non-finite maxima by frexp); loops over the batch only
                for b in range(B):
                    mx[b] = acc[0, b]
                for k in range(1, K):
                    ak = acc[k]
                    for b in range(B):
                        v = ak[b]
                        mx[b] = v if v > mx[b] else mx[b]
                for b in range(B):
                    f = (mx_bits[b] >> 52) & 0x7FF
                    if f == 0 or f >= 2045 or not mx[b] > 0.0:
                        v = mx[b]
                        ex = math.frexp(v)[1] if v > 0.0 else 0
                        mx_ex[b] = ex
                        mx[b] = math.ldexp(1.0, -ex)
                    else:
                        mx_ex[b] = f - 1022
                        mx_bits[b] = (2045 - f) << 52        # 2^-(f - 1022)
                for k in range(K):
                    ak = acc[k]
                    lo = lbuf[row + k]
                    for b in range(B):
                        lo[b] = ak[b] * mx[b]
                sc = scales[gbase + g]
                for b in range(B):
                    sc[b] = m[b] + mx_ex[b] * 0.6931471805599453
            if write_log:
                for k in range(K):
                    for b in range(B):
                        a = acc[k, b]
                        buf[row + k, b] = (math.log(a) if a > 0.0 else -math.inf) + m[b]

    @numba.njit(cache=True, nogil=True)
    def _reached(act, row, K, b):
        """The first of a group's K sums (activity rows row .. row+K-1) active in column b, or -1."""
        for k in range(K):
            if act[row + k, b]:
                return k
        return -1

    @numba.njit(cache=True, nogil=True)
    def cart2_down(buf, act, rows1, rows2, edge_first, lw, counts, sw, start, weighted, tol, do_counts):
        """Downward step of a one-block, two-factor Cartesian bucket: for every reached sum
        (activity rows start + g * K + k), choose a child (i, j), mark its two factor nodes
        active and count the edge. ``weighted``: the child maximising log-weight + value
        (MPE); else the child of best value, ties (within ``tol``) to the larger weight
        (unweighted hard EM). First index wins ties in both. Each column's count is ``sw[b]``
        (its sample weight)."""
        G, s1 = rows1.shape
        s2 = rows2.shape[1]
        K = edge_first.shape[1]
        B = buf.shape[1]
        for g in range(G):
            for b in range(B):
                k = _reached(act, start + g * K, K, b)
                if k < 0:
                    continue
                ef = edge_first[g, k]
                bi = 0
                bj = 0
                if weighted:
                    bv = -math.inf
                    first = True
                    for i in range(s1):
                        x1 = buf[rows1[g, i], b]
                        for j in range(s2):
                            v = (x1 + buf[rows2[g, j], b]) + lw[ef + i * s2 + j]
                            if first or v > bv:
                                bv = v
                                bi = i
                                bj = j
                                first = False
                else:
                    m1 = buf[rows1[g, 0], b]
                    for i in range(1, s1):
                        v = buf[rows1[g, i], b]
                        if v > m1:
                            m1 = v
                            bi = i
                    m2 = buf[rows2[g, 0], b]
                    for j in range(1, s2):
                        v = buf[rows2[g, j], b]
                        if v > m2:
                            m2 = v
                            bj = j
                    best = m1 + m2
                    thr = best - tol
                    n_cand = 0
                    for i in range(s1):
                        x1 = buf[rows1[g, i], b]
                        for j in range(s2):
                            if x1 + buf[rows2[g, j], b] >= thr:
                                n_cand += 1
                    if n_cand > 1:      # ties: the candidate of largest weight
                        bw = -math.inf
                        first = True
                        for i in range(s1):
                            x1 = buf[rows1[g, i], b]
                            for j in range(s2):
                                if x1 + buf[rows2[g, j], b] >= thr:
                                    w = lw[ef + i * s2 + j]
                                    if first or w > bw:
                                        bw = w
                                        bi = i
                                        bj = j
                                        first = False
                if do_counts:
                    counts[ef + bi * s2 + bj] += sw[b]
                act[rows1[g, bi], b] = True
                act[rows2[g, bj], b] = True

    @numba.njit(cache=True, nogil=True)
    def table_down(act, codes, arg, child_leaves, edge_first, counts, sw, start, do_counts):
        """Downward step of a table bucket: the reached sum's child is ``arg[g, k, code]``
        (the weighted choice among the children consistent with the evidence code); mark
        its indicators active and count the edge (``sw[b]`` for column b)."""
        G, K, _ = arg.shape
        L = child_leaves.shape[2]
        B = codes.shape[1]
        for g in range(G):
            for b in range(B):
                k = _reached(act, start + g * K, K, b)
                if k < 0:
                    continue
                c = arg[g, k, codes[g, b]]
                if do_counts:
                    counts[edge_first[g, k] + c] += sw[b]
                for j in range(L):
                    act[child_leaves[g, c, j], b] = True

    @numba.njit(cache=True, nogil=True)
    def leaf_fill(xe, leaf_var, leaf_state, n_states, out):
        """The indicator leaves' log-values, written into ``out`` (L, B) in one pass: 0 where
        the evidence code ``xe[leaf_var[r], b]`` is the leaf's state or the variable's
        missing code (``n_states[v]``), else -inf."""
        B = xe.shape[1]
        ninf = -math.inf
        for r in range(leaf_var.shape[0]):
            v = leaf_var[r]
            s = leaf_state[r]
            miss = n_states[v]
            for b in range(B):
                c = xe[v, b]
                out[r, b] = 0.0 if (c == s or c == miss) else ninf

    _KERNELS = {"cart2_sum": cart2_sum, "cart2_down": cart2_down, "table_down": table_down, "leaf_fill": leaf_fill}
    return _KERNELS
