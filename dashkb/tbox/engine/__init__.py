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

The package is split by responsibility: :mod:`~dashkb.tbox.engine.layout` (the bucket
records, :class:`Upward`, :func:`as_batch`), :mod:`~dashkb.tbox.engine.compile` (the compiler
and :class:`CompiledSPN`), :mod:`~dashkb.tbox.engine.upward` (the upward passes),
:mod:`~dashkb.tbox.engine.downward` (MPE and the EM counts) and
:mod:`~dashkb.tbox.engine.learning`.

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

import torch  # noqa: F401  (the doctest's dtype)

from dashkb.tbox.engine.compile import CompiledSPN, compile_spn
from dashkb.tbox.engine.layout import TABLE_MAX_CODES, TIE_TOLERANCE, FitResult, Upward, as_batch
from dashkb.tbox.engine.learning import Adam, fit_gradient, fit_hard_em, fit_soft_em, initial_counts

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
