"""Adapting a trained classifier's class weights to a new building from a few labelled places.

A DGSM classifies by ``argmax_c log p(x | c) + log p(c)``. In a new building the classes'
likelihoods shift by different amounts (a class's sub-SPN may find every place of the building
a little more or less typical), which moves the decision boundaries; a few labelled rooms
measure that shift far better than they measure the thousands of weights inside each class
model. :func:`fit_class_offsets` fits one log-offset per class, added to the log class prior
(the root sum's weights), by maximising the class-balanced conditional log-likelihood of the
labelled places under the temperature-scaled posterior, with a Gaussian prior on the offsets
in units of the temperature (a MAP fit towards the trained weights: zero offsets).

:func:`fit_root_weights` goes one layer down: the weights of each class sub-SPN's root sum
(its mixture over the place-level products, 2,500 children with the default recipe), fitted
discriminatively on the same objective, the children's values held fixed, with a Dirichlet
prior centred on the trained weights (as MAP adaptation of a mixture's weights): the classes
keep their components and learn which of them this building's places look like.

:func:`fit_all_weights` fits every sum of every class sub-SPN (the place level, the views and
the sums over the cells' indicators) on the same objective through the whole network, each sum
under a Dirichlet prior centred on its trained weights (a KL penalty per sum), by L-BFGS from
the trained weights: the only method here that changes the sub-SPNs below the class roots by
the places' labels.

:func:`fit_semi_em` is ``map_em`` with the building's unlabelled places besides the labelled
ones: EM whose E-step gives each unlabelled place its class posterior under the current model
and whose M-step is one hard-EM epoch per class from the trained weights as a Dirichlet prior,
each unlabelled place counting its posterior times a weight (the labelled places count 1 for
their own class).
"""

from __future__ import annotations

import time

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.tbox.model_entries import copy_model

__all__ = ["CLASS_OFFSET_PRIOR_STD", "ALL_WEIGHTS_MAX_ITER", "ALL_WEIGHTS_PRIOR_STRENGTH", "SEMI_EM_ROUNDS",
           "SEMI_EM_UNLABELLED_WEIGHT", "adapt_model", "all_weights_objective", "fit_all_weights", "fit_class_offsets",
           "fit_root_weights", "fit_semi_em", "root_children_values"]

#: The Gaussian prior's standard deviation of a class offset, in temperature units (calibrated
#: logits): ``docs/decisions/0011-adaptation.md``.
CLASS_OFFSET_PRIOR_STD: float = 2.0


def fit_class_offsets(joint_log, labels, *, temperature: float = 1.0,
                      prior_std: float = CLASS_OFFSET_PRIOR_STD) -> np.ndarray:
    """The (K,) log-offsets ``b`` of the classes maximising

    ``sum_c mean_{i in c} log softmax((j_i + b) / T)[c] - |b / T|^2 / (2 prior_std^2)``

    (each class present among the labels weighs the same, however many places it has; classes
    without labelled places still take part in the softmax). The objective is concave in ``b``,
    solved by L-BFGS.

    Args:
        joint_log: (N, K) ``log p(x, c)`` of the labelled places under the trained model.
        labels: (N,) column index of each place's class.
        temperature: T > 0, the trained model's calibration temperature
            (:func:`~dashkb.tbox.dgsm.fit_temperature`).
        prior_std: > 0, the prior's standard deviation of ``b / T``.

    Examples:
        >>> j = np.array([[0.0, -1.0], [0.0, -1.0], [0.0, -5.0], [-5.0, 0.0]])
        >>> b = fit_class_offsets(j, np.array([1, 1, 0, 1]))   # class 1 under-called: raised
        >>> bool(b[1] - b[0] > 1.0)
        True
    """
    from scipy.optimize import minimize
    from scipy.special import log_softmax

    j = np.asarray(joint_log, dtype=np.float64)
    y = np.asarray(labels).reshape(-1)
    if j.ndim != 2 or j.shape[0] != y.size or y.size == 0:
        raise InvalidInputError(f"fit_class_offsets wants (N, K) log-probabilities and N labels, got {j.shape} "
                                f"and {y.shape}")
    if not (np.issubdtype(y.dtype, np.integer) and y.min() >= 0 and y.max() < j.shape[1]):
        raise InvalidInputError(f"labels must be column indices in [0, {j.shape[1]})")
    if not (np.isfinite(temperature) and temperature > 0 and np.isfinite(prior_std) and prior_std > 0):
        raise InvalidInputError(f"temperature and prior_std must be finite and > 0, got {temperature!r}, "
                                f"{prior_std!r}")
    ok = np.isfinite(j).all(axis=1)
    j, y = j[ok], y[ok]
    k = j.shape[1]
    if y.size == 0:
        return np.zeros(k)
    w = _balanced_weights(y, k)
    rows = np.arange(y.size)
    t = float(temperature)
    lam = 1.0 / (2.0 * float(prior_std) ** 2)

    def objective(beta):  # beta = b / T
        lp = log_softmax(j / t + beta, axis=1)
        g = np.exp(lp)
        g[rows, y] -= 1.0
        return (-(w * lp[rows, y]).sum() + lam * beta @ beta,
                (w[:, None] * g).sum(axis=0) + 2.0 * lam * beta)

    res = minimize(objective, np.zeros(k), jac=True, method="L-BFGS-B")
    return t * res.x


def _labelled_cells(model, grids, labels, who: str):
    """``(cells, shape, labels)`` of labelled grids for a fit, checked: one label per grid (at
    least one), every label a class of the model."""
    cells, shape = model._cells(grids)
    y = np.asarray(labels).reshape(-1)
    if y.size != cells.shape[0] or y.size == 0:
        raise InvalidInputError(f"{who} wants one label per grid (N >= 1), got {y.size} labels for "
                                f"{cells.shape[0]} grids")
    missing = sorted(set(y.tolist()) - set(np.asarray(model.classes_).tolist()))
    if missing:
        raise InvalidInputError(f"labels {missing[:5]} are not classes of the model "
                                f"({np.asarray(model.classes_).tolist()})")
    return cells, shape, y


def _balanced_weights(y: np.ndarray, k: int) -> np.ndarray:
    """Per-place weights: each class present weighs 1 / (classes present), shared by its places."""
    n_per = np.bincount(y, minlength=k).astype(np.float64)
    return 1.0 / (n_per[y] * np.count_nonzero(n_per))


def root_children_values(model, grids) -> list[np.ndarray]:
    """Per class (in ``model.classes_`` order), the (N, J) log-values of the J children of its
    sub-SPN's root at ``grids`` (products: the sum of their children's values), so that
    ``logsumexp(root log-weights + values, axis=1)`` is ``model.class_log_likelihood(grids)``."""
    import torch

    cells, shape = model._cells(grids)
    x, m = model._evidence(cells, model._mask(None, shape, cells.shape[0]))
    out = []
    with torch.no_grad():
        for spn in model.spns_:
            s = spn.structure
            kids = s.children(s.root)
            if (s.kind[kids] == s.kind[s.root]).any() or len({s.children(p).size for p in kids}) != 1:
                raise InvalidInputError("root_children_values wants a root sum over products of equal arity "
                                        "(the DGSM's place region)")
            grand = np.stack([s.children(p) for p in kids])                      # (J, A)
            vals = []
            for i in range(0, cells.shape[0], max(1, int(model.batch_size))):
                up = spn.upward(x[i:i + model.batch_size], m[i:i + model.batch_size], mode="sum",
                                validate=False, full=True)
                vals.append(spn.node_values(up, grand).double().sum(dim=2).numpy())
            out.append(np.concatenate(vals) if vals else np.zeros((0, kids.size)))
    return out


def fit_root_weights(values, log_weights, log_prior, labels, *, temperature: float = 1.0,
                     prior_strength=None) -> list[np.ndarray]:
    """The classes' root log-weights ``theta_k`` (normalised) maximising

    ``sum_c mean_{i in c} log softmax_k((logsumexp_j(theta_kj + v_ikj) + log pi_k) / T)[c]
    - sum_k (a_k / N) KL(w0_k || softmax(theta_k))``

    (the class-balanced conditional log-likelihood of :func:`fit_class_offsets`, the root's
    children values ``v`` fixed; the penalty is the log-density of a Dirichlet prior with mean
    ``w0_k``, the trained weights, worth ``a_k`` places, up to a constant), by L-BFGS from the
    trained weights.

    Args:
        values: per class, the (N, J_k) children values (:func:`root_children_values`).
        log_weights: per class, the (J_k,) trained root log-weights.
        log_prior: (K,) log class priors.
        labels: (N,) column index of each place's class.
        temperature: T > 0 (the model's calibration temperature).
        prior_strength: the prior's worth in places, one number for every class or (K,);
            default each class's number of labelled places (the trained weights and the new
            places weigh the same, as ``map_em``'s default).

    Returns:
        Per class, the (J_k,) adapted root log-weights.

    Examples:
        >>> v = [np.array([[0.0, -4.0], [0.0, -4.0]]), np.array([[-4.0, 0.0], [-1.0, -1.0]])]
        >>> lw = [np.log([0.5, 0.5]), np.log([0.5, 0.5])]
        >>> new = fit_root_weights(v, lw, np.log([0.5, 0.5]), np.array([1, 1]))
        >>> bool(new[1][1] > new[1][0])    # class 1 moves to the child its places favour
        True
    """
    from scipy.optimize import minimize
    from scipy.special import log_softmax, logsumexp, softmax

    y = np.asarray(labels).reshape(-1)
    k = len(values)
    v = [np.asarray(a, dtype=np.float64) for a in values]
    w0 = [np.exp(log_softmax(np.asarray(a, dtype=np.float64))) for a in log_weights]
    lp = np.asarray(log_prior, dtype=np.float64).reshape(-1)
    if k == 0 or len(w0) != k or lp.size != k or any(a.shape != (y.size, b.size) for a, b in zip(v, w0)):
        raise InvalidInputError(f"fit_root_weights wants per class (N, J) values and (J,) weights for {y.size} "
                                f"labels and {lp.size} class priors")
    if y.size == 0 or not (np.issubdtype(y.dtype, np.integer) and y.min() >= 0 and y.max() < k):
        raise InvalidInputError(f"labels must be at least one column index in [0, {k})")
    if not (np.isfinite(temperature) and temperature > 0):
        raise InvalidInputError(f"temperature must be finite and > 0, got {temperature!r}")
    n_per = np.bincount(y, minlength=k).astype(np.float64)
    a = n_per if prior_strength is None else np.broadcast_to(np.asarray(prior_strength, dtype=np.float64), (k,))
    if not (np.isfinite(a).all() and (a >= 0).all()):
        raise InvalidInputError(f"prior_strength must be finite and >= 0, got {prior_strength!r}")
    lam = a / y.size
    w = _balanced_weights(y, k)
    rows = np.arange(y.size)
    t = float(temperature)
    sizes = [b.size for b in w0]
    cuts = np.cumsum([0] + sizes)

    def objective(theta):
        lw = [log_softmax(theta[cuts[c]:cuts[c + 1]]) for c in range(k)]
        sc = [lw[c][None] + v[c] for c in range(k)]                          # (N, J_c)
        ll = np.stack([logsumexp(s_, axis=1) for s_ in sc], axis=1)          # (N, K)
        z = log_softmax((ll + lp) / t, axis=1)
        g = np.exp(z)
        g[rows, y] -= 1.0
        g *= w[:, None] / t                                                  # d loss / d ll
        loss = -(w * z[rows, y]).sum()
        grad = np.empty_like(theta)
        for c in range(k):
            wc = np.exp(lw[c])
            r = softmax(sc[c], axis=1)                                       # responsibilities
            gl = (g[:, c:c + 1] * r).sum(axis=0)                             # d loss / d lw_c
            # through the log-softmax: d lw_j / d theta_i = [i = j] - w_i
            gt = gl - wc * gl.sum()
            loss -= lam[c] * (w0[c] * lw[c]).sum()                          # KL(w0 || w) up to a constant
            gt += lam[c] * (wc - w0[c])
            grad[cuts[c]:cuts[c + 1]] = gt
        return loss, grad

    theta0 = np.concatenate([np.log(np.maximum(b, 1e-300)) for b in w0])
    res = minimize(objective, theta0, jac=True, method="L-BFGS-B")
    return [log_softmax(res.x[cuts[c]:cuts[c + 1]]) for c in range(k)]


#: ``all_weights``: the L-BFGS iteration limit (each iteration one or a few passes over the places).
ALL_WEIGHTS_MAX_ITER: int = 30
#: ``all_weights``: the Dirichlet prior's worth of each sum's trained weights, in places; chosen
#: on generated floors no experiment tests (``docs/decisions/0018-19-adaptation-below-the-roots.md``).
ALL_WEIGHTS_PRIOR_STRENGTH: float = 0.1


class _AllWeightsObjective:
    """The objective of :func:`fit_all_weights` and its gradient at flat (unnormalised) log-weights
    ``theta`` (the classes' weights end to end), by one pass of the joint network per batch."""

    def __init__(self, model, grids, labels, *, temperature: float, prior_strength=None, mask=None):
        import torch

        model._check_fitted()
        cells, shape, y = _labelled_cells(model, grids, labels, "fit_all_weights")
        if not (np.isfinite(temperature) and temperature > 0):
            raise InvalidInputError(f"temperature must be finite and > 0, got {temperature!r}")
        x, m = model._evidence(cells, model._mask(mask, shape, cells.shape[0]))
        self.model = model
        self.net = model.joint_spn()
        self.rows = model._joint_cache["rows"]
        self.xj, self.mj = model._joint_evidence(x, m)
        k = len(model.spns_)
        self.y = torch.as_tensor(np.searchsorted(model.classes_, y))
        self.w = torch.as_tensor(_balanced_weights(self.y.numpy(), k), dtype=torch.float64)
        self.t = float(temperature)
        n_per = np.bincount(self.y.numpy(), minlength=k).astype(np.float64)
        a = n_per if prior_strength is None else np.broadcast_to(np.asarray(prior_strength, dtype=np.float64), (k,))
        if not (np.isfinite(a).all() and (a >= 0).all()):
            raise InvalidInputError(f"prior_strength must be finite and >= 0, got {prior_strength!r}")
        self.lam = a / y.size
        self.log_prior = torch.as_tensor(np.log(np.asarray(model.class_prior_, dtype=np.float64)),
                                         dtype=model.spns_[0].log_weights.dtype)
        self.lw0 = [s.log_weights.detach().double().clone() for s in model.spns_]
        self.w0 = [torch.exp(a) for a in self.lw0]
        self.sizes = [int(s.log_weights.numel()) for s in model.spns_]
        self.cuts = np.cumsum([0] + self.sizes)
        self.batch = max(1, int(model.batch_size))

    def start(self) -> np.ndarray:
        return np.concatenate([s.log_weights.detach().double().numpy() for s in self.model.spns_])

    def split(self, theta):
        import torch

        dtype = self.model.spns_[0].log_weights.dtype
        return [torch.as_tensor(theta[self.cuts[c]:self.cuts[c + 1]], dtype=dtype).clone().requires_grad_(True)
                for c in range(len(self.sizes))]

    def __call__(self, theta) -> tuple[float, np.ndarray]:
        import torch

        spns = self.model.spns_
        params = self.split(theta)
        loss = 0.0
        with torch.enable_grad():
            lws = [s.normalize(p) for s, p in zip(spns, params)]
            prior = sum(-float(a) * (w0 * lw.double()).sum() for a, w0, lw in zip(self.lam, self.w0, lws))
            prior.backward(retain_graph=True)
            loss += float(prior.detach())
            n = self.y.numel()
            for i in range(0, n, self.batch):
                sl = slice(i, min(i + self.batch, n))
                lw = torch.cat(lws + [self.log_prior])
                up = self.net.upward(self.xj[sl], self.mj[sl], mode="sum", log_weights=lw, validate=False,
                                     full=False)
                joint = (up.values[self.rows].T + self.log_prior).double() / self.t
                z = joint.gather(1, self.y[sl].unsqueeze(1)).squeeze(1) - torch.logsumexp(joint, 1)
                part = -(self.w[sl] * z).sum()
                part.backward(retain_graph=i + self.batch < n)
                loss += float(part.detach())
        grad = np.concatenate([p.grad.double().numpy() for p in params])
        return loss, grad


def all_weights_objective(model, grids, labels, theta=None, *, temperature: float = 1.0,
                          prior_strength=ALL_WEIGHTS_PRIOR_STRENGTH) -> tuple[float, np.ndarray]:
    """The objective :func:`fit_all_weights` minimises, and its gradient, at the classes'
    log-weights ``theta`` (flat, the classes' ``log_weights`` end to end, normalised per sum by a
    log-softmax; default the model's own): the negated class-balanced conditional log-likelihood
    of the labelled grids at temperature T plus ``sum_k (a_k / N) sum_{s in k} KL(w0_s || w_s)``
    without the constant entropy of ``w0`` (so the value is the cross-entropy form)."""
    f = _AllWeightsObjective(model, grids, labels, temperature=temperature, prior_strength=prior_strength)
    return f(f.start() if theta is None else np.asarray(theta, dtype=np.float64))


def fit_all_weights(model, grids, labels, *, temperature: float = 1.0, prior_strength=ALL_WEIGHTS_PRIOR_STRENGTH,
                    max_iter: int = ALL_WEIGHTS_MAX_ITER, mask=None) -> dict:
    """Fit every sum weight of every class sub-SPN of ``model`` (in place) to labelled grids, by

    ``max_w sum_c mean_{i in c} log softmax_k((log S_k(x_i; w_k) + log pi_k) / T)[c]
    - sum_k (a_k / N) sum_{s in k} KL(w0_s || w_s)``

    (the class-balanced conditional log-likelihood of :func:`fit_class_offsets`, now through the
    whole network; each sum ``s`` of class ``k`` under a Dirichlet prior with mean ``w0_s``, its
    trained weights, worth ``a_k`` places, up to a constant), by L-BFGS from the trained weights
    for at most ``max_iter`` iterations. Class priors, structure and temperature stay.

    Args:
        model: a fitted :class:`~dashkb.tbox.dgsm.DGSM`.
        grids, mask: the labelled grids (as for :meth:`DGSM.fit <dashkb.tbox.dgsm.DGSM.fit>`).
        labels: (N,) labels, each one of ``model.classes_``.
        temperature: T > 0 (the model's calibration temperature).
        prior_strength: ``a`` >= 0, one number or one per class (default
            :data:`ALL_WEIGHTS_PRIOR_STRENGTH`); None: each class's number of labelled grids (the
            trained weights and the new places weigh the same, as ``map_em``'s default).
        max_iter: L-BFGS iterations (>= 1).

    Returns:
        ``{"objective_start", "objective_end", "iterations", "evaluations", "kl_nats"}``:
        the objective before and after, the optimiser's counts, and per class index the sum
        over its sums of KL(trained || adapted) [nats].
    """
    import torch
    from scipy.optimize import minimize

    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise InvalidInputError(f"max_iter must be a positive integer, got {max_iter!r}")
    f = _AllWeightsObjective(model, grids, labels, temperature=temperature, prior_strength=prior_strength,
                             mask=mask)
    theta0 = f.start()
    f0, _ = f(theta0)
    res = minimize(f, theta0, jac=True, method="L-BFGS-B", options={"maxiter": int(max_iter)})
    kl = {}
    with torch.no_grad():
        for c, (spn, p) in enumerate(zip(model.spns_, f.split(res.x))):
            lw = spn.normalize(p.detach())
            kl[c] = float((f.w0[c] * (f.lw0[c] - lw.double())).sum())
            spn.set_log_weights(lw)
    return {"objective_start": float(f0), "objective_end": float(res.fun), "iterations": int(res.nit),
            "evaluations": int(res.nfev), "kl_nats": kl}


#: ``semi_em``: EM rounds at most (each one E-step over the unlabelled places' classes and one
#: hard-EM epoch of every class).
SEMI_EM_ROUNDS: int = 10
#: ``semi_em``: the weight of an unlabelled place (times its class posterior) against a labelled
#: one's 1; chosen on generated floors no experiment tests
#: (``docs/decisions/0019-19-semi-supervised-adaptation.md``).
SEMI_EM_UNLABELLED_WEIGHT: float = 0.3
#: ``semi_em``: whether the unlabelled places the trained model calls novel are left out.
SEMI_EM_GATE_NOVEL: bool = False
#: ``semi_em``: a (place, class) pair whose weight is below this is left out of that class's M-step.
SEMI_EM_MIN_WEIGHT: float = 1e-4


def fit_semi_em(model, grids, labels, unlabelled, *, temperature: float = 1.0,
                unlabelled_weight: float = SEMI_EM_UNLABELLED_WEIGHT, prior_strength=None,
                rounds: int = SEMI_EM_ROUNDS, mask=None, unlabelled_mask=None, novelty_threshold=None,
                rng=None) -> dict:
    """Semi-supervised ``map_em``: fit the class sub-SPNs of ``model`` (in place) to a few
    labelled grids and many unlabelled ones of the same building. Each round:

    * E-step: ``g_ik = p(k | u_i)`` of every unlabelled grid under the current weights at
      temperature T (the labelled grids keep their class: weight 1 for it, 0 for the others);
    * M-step, per class k: one epoch of ``map_em``'s hard EM,
      ``w_k = normalise(a_k w0_k + counts(labelled grids of k) + lambda sum_i g_ik counts_k(u_i))``
      (:func:`~dashkb.tbox.engine.fit_hard_em` with sample weights; ``w0_k`` the trained
      weights, a Dirichlet prior worth ``a_k`` places).

    It stops after ``rounds`` rounds or when no unlabelled posterior moved by more than 1e-3 in
    a round (without any weighed unlabelled grid it runs every round).
    Class priors, structure and temperature stay. With ``unlabelled_weight`` 0 it is ``map_em``
    (with ``tol`` 0: every round runs).

    Args:
        model: a fitted :class:`~dashkb.tbox.dgsm.DGSM`.
        grids, mask: the labelled grids; labels: (N,) labels, each one of ``model.classes_``.
        unlabelled, unlabelled_mask: the unlabelled grids (M >= 0) of the same building.
        temperature: T > 0 (the model's calibration temperature).
        unlabelled_weight: ``lambda`` >= 0 (default :data:`SEMI_EM_UNLABELLED_WEIGHT`).
        prior_strength: ``a``, one number or one per class (> 0); default (None) each class's
            number of places in the first E-step, ``n_k + lambda sum_i g_ik`` (the trained
            weights and the new places weigh the same, as ``map_em``'s default).
        rounds: EM rounds (>= 1).
        novelty_threshold: if given, the unlabelled grids the trained model scores below it
            (:meth:`~dashkb.tbox.dgsm.DGSM.score_samples`: novel, of no class) weigh 0.
        rng: the hard-EM batch order (default the model's ``random_state``).

    Returns:
        ``{"rounds", "posterior_change", "unlabelled_mass", "prior_strength", "n_novel"}``:
        rounds run, the largest posterior change of the last round, per class index
        ``sum_i g_ik`` at the last E-step (of the grids not novel), the ``a_k`` used and the
        number of unlabelled grids left out as novel.
    """
    import torch

    from dashkb.tbox.engine import fit_hard_em

    model._check_fitted()
    if not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise InvalidInputError(f"rounds must be a positive integer, got {rounds!r}")
    lam = float(unlabelled_weight)
    if not (np.isfinite(lam) and lam >= 0 and np.isfinite(temperature) and temperature > 0):
        raise InvalidInputError(f"unlabelled_weight must be >= 0 and temperature > 0, got {unlabelled_weight!r}, "
                                f"{temperature!r}")
    cells, shape, y = _labelled_cells(model, grids, labels, "fit_semi_em")
    x, m = model._evidence(cells, model._mask(mask, shape, cells.shape[0]))
    ucells, ushape = model._cells(unlabelled, "unlabelled")
    xu, mu = model._evidence(ucells, model._mask(unlabelled_mask, ushape, ucells.shape[0]))
    k_n = len(model.spns_)
    yi = np.searchsorted(model.classes_, y)
    n_per = np.bincount(yi, minlength=k_n).astype(np.float64)
    gen = np.random.default_rng(model.random_state if rng is None else rng)
    lw0 = [np.exp(spn.log_weights.detach().double().numpy()) for spn in model.spns_]

    inside = np.ones(ucells.shape[0], dtype=bool)
    if novelty_threshold is not None and ucells.shape[0]:
        inside = model.score_samples(ucells, unlabelled_mask) >= float(novelty_threshold)

    def posterior():
        if ucells.shape[0] == 0:
            return np.zeros((0, k_n))
        return model.predict_proba(ucells, unlabelled_mask, temperature=float(temperature)) * inside[:, None]

    g = posterior()
    if prior_strength is None:      # 0 only for a class without any place, which is left as it is
        a = n_per + lam * g.sum(axis=0)
    else:
        a = np.broadcast_to(np.asarray(prior_strength, dtype=np.float64), (k_n,)).copy()
        if not (np.isfinite(a).all() and (a > 0).all()):
            raise InvalidInputError(f"prior_strength must be finite and > 0, got {prior_strength!r}")
    change, done = float("inf"), 0
    weighed = lam > 0 and bool(inside.any())
    for _ in range(int(rounds)):
        for k, spn in enumerate(model.spns_):
            own = torch.as_tensor(np.flatnonzero(yi == k))
            wu = lam * g[:, k]
            keep = torch.as_tensor(np.flatnonzero(wu >= SEMI_EM_MIN_WEIGHT))
            if own.numel() + keep.numel() == 0:
                continue
            xs = torch.cat([x[own], xu[keep]])
            ms = torch.cat([m[own], mu[keep]])
            sw = np.r_[np.ones(own.numel()), wu[keep.numpy()]]
            fit_hard_em(spn, xs, ms, counts=a[k] * lw0[k], accumulate=False, tol=0.0, max_epochs=1,
                        batch_size=model.batch_size, sample_weight=sw, rng=gen)
        done += 1
        new = posterior()
        change = float(np.abs(new - g).max()) if g.size else 0.0
        g = new
        if weighed and change < 1e-3:
            break
    return {"rounds": done, "posterior_change": change,
            "unlabelled_mass": {c: float(v) for c, v in enumerate(g.sum(axis=0))},
            "prior_strength": {c: float(v) for c, v in enumerate(a)}, "n_novel": int((~inside).sum())}


def _adapt_root_weights(model, grids, labels, *, temperature: float, prior_strength) -> dict:
    """:func:`fit_root_weights` on ``model`` (in place): its class roots' weights. Returns the
    mean KL(w0 || w) per class [nats], by class index."""
    import torch

    y = np.searchsorted(model.classes_, labels)
    values = root_children_values(model, grids)
    starts = []
    for spn in model.spns_:
        s = spn.structure
        off = s.weight_offsets()
        starts.append((int(off[s.root]), int(off[s.root + 1])))
    lw0 = [spn.log_weights.detach().double().numpy()[a:b].copy() for spn, (a, b) in zip(model.spns_, starts)]
    new = fit_root_weights(values, lw0, np.log(np.asarray(model.class_prior_, dtype=np.float64)), y,
                           temperature=temperature, prior_strength=prior_strength)
    kl = {}
    with torch.no_grad():
        for c, (spn, (a, b)) in enumerate(zip(model.spns_, starts)):
            spn.log_weights[a:b] = torch.as_tensor(new[c], dtype=spn.log_weights.dtype)
            kl[c] = float(np.sum(np.exp(lw0[c]) * (lw0[c] - new[c])))
    return kl


def adapt_model(model, info: dict, dataset, rows, *, method: str | None = None, epochs: int | None = None,
                learning_rate: float | None = None, prior_strength: float | None = None,
                offset_prior_std: float | None = None, unlabelled_rows=None, unlabelled_weight: float | None = None,
                gate_novel: bool | None = None):
    """Fine-tune a trained model (from :func:`~dashkb.tbox.model_entries.load_trained`) on a few labelled places of a new
    building (:meth:`DGSM.adapt <dashkb.tbox.dgsm.DGSM.adapt>`), on a copy.

    The places' classes are read against the model's class names (``info["class_names"]``);
    the novelty threshold and the temperature stay the trained model's (the threshold was
    chosen on the training places).

    Methods: :meth:`DGSM.adapt <dashkb.tbox.dgsm.DGSM.adapt>`'s (the class sub-SPNs' weights;
    ``map_em`` the default), or ``"class_prior"``: only the root's class weights, each log class
    prior shifted by the offset :func:`~dashkb.tbox.adaptation.fit_class_offsets` fits on the
    places (temperature ``info["temperature"]``), or ``"root_weights"``: only the weights of
    each class sub-SPN's root (:func:`fit_root_weights`, the Dirichlet prior worth
    ``prior_strength`` places), or ``"all_weights"``: every sum weight of the class sub-SPNs
    (:func:`fit_all_weights`, the same prior per sum, ``epochs`` L-BFGS iterations, default
    :data:`ALL_WEIGHTS_MAX_ITER`), or ``"semi_em"``: ``map_em`` on the labelled places plus the
    building's unlabelled places ``unlabelled_rows`` weighed by their class posteriors
    (:func:`fit_semi_em`, ``epochs`` rounds, default :data:`SEMI_EM_ROUNDS`), or
    ``"M+class_prior"``: method M, then the offsets on the adapted model. Measured choices: ``docs/decisions/0011-adaptation.md``,
    ``docs/decisions/0018-19-adaptation-below-the-roots.md``.

    Args:
        model, info: the trained model and its info.
        dataset: a :class:`~dashkb.tbox.dataset.PlaceDataset` (any building).
        rows: the adaptation places (each of one of the model's classes).
        method: see above (default ``"map_em"``).
        epochs, learning_rate, prior_strength: :meth:`DGSM.adapt`'s (defaults 10 epochs,
            0.002, each class's number of adaptation places); ``prior_strength`` is also
            ``root_weights``' prior worth (same default) and ``all_weights``' (default
            :data:`ALL_WEIGHTS_PRIOR_STRENGTH`).
        offset_prior_std: ``class_prior``: the offsets' prior standard deviation in
            temperature units (default :data:`~dashkb.tbox.adaptation.CLASS_OFFSET_PRIOR_STD`).
        unlabelled_rows: ``semi_em``: the building's unlabelled places (their labels are not
            read; none of ``rows``).
        unlabelled_weight: ``semi_em``'s ``lambda`` (default :data:`SEMI_EM_UNLABELLED_WEIGHT`).
        gate_novel: ``semi_em``: leave out the unlabelled places the trained model calls novel
            (below ``info["novelty_threshold"]``; default :data:`SEMI_EM_GATE_NOVEL`).

    Returns:
        ``(adapted model, info)``: info as the trained model's with ``n_train``, ``per_class``,
        ``fit_s`` of the adaptation and ``adaptation`` (``init``, ``method``, ``epochs``,
        ``learning_rate``, ``prior_strength``, ``n_places``, ``rooms``, and for ``class_prior``
        ``class_offsets``: the fitted offsets in nats, by class name; for ``root_weights``
        ``root_kl_nats``: KL(trained || adapted) of each class root's weights; for
        ``all_weights`` ``objective_start``, ``objective_end``, ``iterations`` and ``kl_nats``,
        the sum over each class's sums of KL(trained || adapted); for ``semi_em``
        ``n_unlabelled``, ``unlabelled_weight``, ``rounds`` and ``unlabelled_mass``, the
        unlabelled places' summed posterior per class).
    """
    from dashkb.tbox.dataset import with_classes

    names = list(info.get("class_names") or dataset.class_names)
    if tuple(names) != dataset.class_names:
        dataset = with_classes(dataset, names, strict=False)
    rows = np.asarray(rows, dtype=np.int64)
    labels = dataset.labels[rows]
    if rows.size == 0 or (labels < 0).any():
        raise InvalidInputError(f"adaptation needs places of the model's classes {names} "
                                f"({int((labels < 0).sum())} of {rows.size} are not)")
    method = method or "map_em"
    inner = method[: -len("+class_prior")] if method.endswith("+class_prior") else (
        None if method == "class_prior" else method)
    inner_methods = tuple(getattr(model, "ADAPTATIONS", ())) + ("root_weights", "all_weights", "semi_em")
    if inner is not None and inner not in inner_methods:
        raise InvalidInputError(f"adaptation method must be class_prior, one of {inner_methods} "
                                f"or one of them +class_prior, got {method!r}")
    epochs = ({"all_weights": ALL_WEIGHTS_MAX_ITER, "semi_em": SEMI_EM_ROUNDS}.get(inner, 10) if epochs is None
              else int(epochs))
    unl = np.zeros(0, dtype=np.int64) if unlabelled_rows is None else np.asarray(unlabelled_rows, dtype=np.int64)
    if inner == "semi_em":
        if unl.size == 0:
            raise InvalidInputError("semi_em needs the building's unlabelled places (none given)")
        if np.isin(unl, rows).any() or unl.min() < 0 or unl.max() >= dataset.labels.size:
            raise InvalidInputError(f"unlabelled places must be rows of the dataset [0, {dataset.labels.size}) and "
                                    f"none of the {rows.size} labelled ones")
    elif unl.size:
        raise InvalidInputError(f"unlabelled places are for semi_em only, not {method!r}")
    lam = SEMI_EM_UNLABELLED_WEIGHT if unlabelled_weight is None else float(unlabelled_weight)
    lr = 0.002 if learning_rate is None else float(learning_rate)
    strength = None if prior_strength is None else float(prior_strength)
    std = CLASS_OFFSET_PRIOR_STD if offset_prior_std is None else float(offset_prior_std)
    adapted = copy_model(model)
    t0 = time.perf_counter()
    root_kl = all_fit = semi_fit = None
    if inner == "semi_em":
        gate = SEMI_EM_GATE_NOVEL if gate_novel is None else bool(gate_novel)
        if gate and info.get("novelty_threshold") is None:
            raise InvalidInputError("gate_novel needs the model's novelty_threshold (its info has none)")
        semi_fit = fit_semi_em(adapted, dataset.cells[rows], labels, dataset.cells[unl],
                               temperature=float(info.get("temperature", 1.0)), unlabelled_weight=lam,
                               prior_strength=strength, rounds=epochs,
                               novelty_threshold=float(info["novelty_threshold"]) if gate else None)
    elif inner == "all_weights":
        all_fit = fit_all_weights(adapted, dataset.cells[rows], labels, temperature=float(info.get("temperature", 1.0)),
                                  prior_strength=ALL_WEIGHTS_PRIOR_STRENGTH if strength is None else strength,
                                  max_iter=epochs)
    elif inner == "root_weights":
        root_kl = _adapt_root_weights(adapted, dataset.cells[rows], labels,
                                      temperature=float(info.get("temperature", 1.0)), prior_strength=strength)
    elif inner is not None:
        adapted.adapt(dataset.cells[rows], labels, method=inner, epochs=epochs, learning_rate=lr,
                      prior_strength=strength)
    offsets = None
    if inner is None or method.endswith("+class_prior"):
        prior = np.asarray(adapted.class_prior_, dtype=np.float64)
        joint = adapted.class_log_likelihood(dataset.cells[rows]) + np.log(prior)
        b = fit_class_offsets(joint, np.searchsorted(adapted.classes_, labels),
                              temperature=float(info.get("temperature", 1.0)), prior_std=std)
        new_prior = prior * np.exp(b - b.max())
        adapted.class_prior_ = new_prior / new_prior.sum()
        offsets = {names[int(c)]: round(float(v), 3) for c, v in zip(adapted.classes_, b)}
    fit_s = time.perf_counter() - t0
    # what still holds of the trained model: its classes, threshold, temperature, hyper-parameters
    kept = ("class_names", "novelty_threshold", "novelty_quantile", "novelty_rule", "temperature",
            "temperature_rule", "hyper_parameters", "versions")
    out = {k: info[k] for k in kept if k in info}
    out.update(description=f"{info.get('name', 'a model')} adapted to {rows.size} places of "
                           f"{len(set(dataset.room_ids[rows].tolist()))} rooms ({method})",
               n_train=int(rows.size), per_class={names[c]: int((labels == c).sum()) for c in np.unique(labels)},
               fit_s=round(fit_s, 3), class_names=names,
               adaptation={"init": info.get("path"), "init_name": info.get("name"),
                           "init_trained_on": info.get("trained_on"), "method": method,
                           "epochs": epochs, "learning_rate": lr, "prior_strength": strength,
                           "n_places": int(rows.size), "rooms": sorted(set(dataset.room_ids[rows].tolist()))})
    if offsets is not None:
        out["adaptation"].update(class_offsets=offsets, offset_prior_std=std)
    if all_fit is not None:
        out["adaptation"].update(
            prior_strength=ALL_WEIGHTS_PRIOR_STRENGTH if strength is None else strength,
            objective_start=round(all_fit["objective_start"], 4), objective_end=round(all_fit["objective_end"], 4),
            iterations=all_fit["iterations"],
            kl_nats={names[int(adapted.classes_[c])]: round(v, 4) for c, v in all_fit["kl_nats"].items()})
    if semi_fit is not None:
        out["adaptation"].update(
            n_unlabelled=int(unl.size), unlabelled_weight=lam, rounds=semi_fit["rounds"], gate_novel=gate,
            n_novel=semi_fit["n_novel"],
            unlabelled_mass={names[int(adapted.classes_[c])]: round(v, 2) for c, v in semi_fit["unlabelled_mass"].items()})
    if root_kl is not None:
        out["adaptation"]["root_kl_nats"] = {names[int(adapted.classes_[c])]: round(v, 4) for c, v in root_kl.items()}
    return adapted, out
