"""Adapting a trained classifier's class weights to a new building from a few labelled places.

A DGSM classifies by ``argmax_c log p(x | c) + log p(c)``. In a new building the classes'
likelihoods shift by different amounts (a class's sub-SPN may find every place of the building
a little more or less typical), which moves the decision boundaries; a few labelled rooms
measure that shift far better than they measure the thousands of weights inside each class
model. :func:`fit_class_offsets` fits one log-offset per class, added to the log class prior
(the root sum's weights), by maximising the class-balanced conditional log-likelihood of the
labelled places under the temperature-scaled posterior, with a Gaussian prior on the offsets
in units of the temperature (a MAP fit towards the trained weights: zero offsets).
"""

from __future__ import annotations

import time

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.tbox.model_entries import copy_model

__all__ = ["CLASS_OFFSET_PRIOR_STD", "adapt_model", "fit_class_offsets"]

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
    n_per = np.bincount(y, minlength=k).astype(np.float64)
    w = 1.0 / (n_per[y] * np.count_nonzero(n_per))  # each present class weighs 1 / (classes present)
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


def adapt_model(model, info: dict, dataset, rows, *, method: str | None = None, epochs: int | None = None,
                learning_rate: float | None = None, prior_strength: float | None = None,
                offset_prior_std: float | None = None):
    """Fine-tune a trained model (from :func:`~dashkb.tbox.model_entries.load_trained`) on a few labelled places of a new
    building (:meth:`DGSM.adapt <dashkb.tbox.dgsm.DGSM.adapt>`), on a copy.

    The places' classes are read against the model's class names (``info["class_names"]``);
    the novelty threshold and the temperature stay the trained model's (the threshold was
    chosen on the training places).

    Methods: :meth:`DGSM.adapt <dashkb.tbox.dgsm.DGSM.adapt>`'s (the class sub-SPNs' weights;
    ``map_em`` the default), or ``"class_prior"``: only the root's class weights, each log class
    prior shifted by the offset :func:`~dashkb.tbox.adaptation.fit_class_offsets` fits on the
    places (temperature ``info["temperature"]``), or ``"M+class_prior"``: method M, then the
    offsets on the adapted model. Measured choice: ``docs/decisions/0011-adaptation.md``.

    Args:
        model, info: the trained model and its info.
        dataset: a :class:`~dashkb.tbox.dataset.PlaceDataset` (any building).
        rows: the adaptation places (each of one of the model's classes).
        method: see above (default ``"map_em"``).
        epochs, learning_rate, prior_strength: :meth:`DGSM.adapt`'s (defaults 10 epochs,
            0.002, each class's number of adaptation places).
        offset_prior_std: ``class_prior``: the offsets' prior standard deviation in
            temperature units (default :data:`~dashkb.tbox.adaptation.CLASS_OFFSET_PRIOR_STD`).

    Returns:
        ``(adapted model, info)``: info as the trained model's with ``n_train``, ``per_class``,
        ``fit_s`` of the adaptation and ``adaptation`` (``init``, ``method``, ``epochs``,
        ``learning_rate``, ``prior_strength``, ``n_places``, ``rooms``, and for ``class_prior``
        ``class_offsets``: the fitted offsets in nats, by class name).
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
    if inner is not None and inner not in getattr(model, "ADAPTATIONS", ()):
        raise InvalidInputError(f"adaptation method must be class_prior, one of {getattr(model, 'ADAPTATIONS', ())} "
                                f"or one of them +class_prior, got {method!r}")
    epochs = 10 if epochs is None else int(epochs)
    lr = 0.002 if learning_rate is None else float(learning_rate)
    strength = None if prior_strength is None else float(prior_strength)
    std = CLASS_OFFSET_PRIOR_STD if offset_prior_std is None else float(offset_prior_std)
    adapted = copy_model(model)
    t0 = time.perf_counter()
    if inner is not None:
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
    return adapted, out
