"""Learning the weights of a :class:`~dashkb.tbox.engine.CompiledSPN`: hard EM (the DGSM
authors'), soft EM and gradient descent (Adam). Each updates the module's log-weights in
place through its public methods and returns a :class:`~dashkb.tbox.engine.FitResult`."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.engine.compile import CompiledSPN
from dashkb.tbox.engine.layout import FitResult

__all__ = ["Adam", "initial_counts", "fit_hard_em", "fit_soft_em", "fit_gradient"]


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
    return (pseudo_count * spn.children_per_weight() * w).numpy()


def fit_hard_em(spn: CompiledSPN, x, mask=None, *, pseudo_count: float = 20.0, tol: float = 0.05,
                max_epochs: int = 100, batch_size: int | None = 256, counts=None,
                accumulate: bool = True, pseudo_per: str = "weight", sample_weight=None,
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
        sample_weight: (N,) weights >= 0, each sample's count (default 1 each); the reported
            mean log-likelihood is weighted by them.
        rng: randomness of the batch order.
        progress: show a tqdm bar on stderr.
    """
    _check_fit_args(tol, max_epochs, batch_size)
    if not pseudo_count > 0:
        raise InvalidInputError(f"pseudo_count must be > 0, got {pseudo_count}")
    x, mask = spn.check_batch(x, mask)
    sw = None
    if sample_weight is not None:
        sw = torch.as_tensor(np.asarray(sample_weight, dtype=np.float64).reshape(-1))
        if sw.shape != (x.shape[0],) or not bool(torch.isfinite(sw).all()) or bool((sw < 0).any()):
            raise InvalidInputError(f"sample_weight must be {x.shape[0]} finite weights >= 0, got shape "
                                    f"{tuple(sw.shape)}")
    gen = np.random.default_rng(rng)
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
            c, ll = spn.hard_em_counts(x[idx], None if mask is None else mask[idx], validate=False,
                                       sample_weight=None if sw is None else sw[idx])
            acc += c
            if accumulate:
                spn.set_log_weights(spn.weights_from_counts(acc))
            if sw is None:
                total += float(ll.double().sum())
                n += idx.numel()
            else:
                total += float(torch.where(sw[idx] > 0, ll.double() * sw[idx], 0.0).sum())
                n += float(sw[idx].sum())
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
    x, mask = spn.check_batch(x, mask)
    gen = np.random.default_rng(rng)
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
    x, mask = spn.check_batch(x, mask)
    if objective == "cll":
        if class_var is None or not 0 <= int(class_var) < spn.structure.n_vars:
            raise InvalidInputError(
                f"objective 'cll' needs class_var in [0, {spn.structure.n_vars}), got {class_var}")
        if mask is not None and bool(mask[:, class_var].any()):
            raise InvalidInputError(f"class variable {class_var} must be observed in every row")
    gen = np.random.default_rng(rng)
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
