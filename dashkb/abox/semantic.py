"""The semantic layer: category beliefs and novelty of places, and rooms as groups of places.

The paper's "Semantic Layer": per place, a probability for each category the default knowledge
(the DGSM) knows, and the likelihood of the place's peripersonal grid, which flags places of
*novel* categories (ones the DGSM was not trained on); rooms group places.

**Per place** (:class:`PlaceSemantics`): ``probabilities`` P(c | grid) over the DGSM's known
classes (column order :attr:`SemanticLayer.classes`), ``log_likelihood`` = log p(grid) =
log sum_c p(grid | c) p(c) (the DGSM's ``score_samples``: the authors' novelty score), and
``novel`` = ``log_likelihood < novelty_threshold``.

**The novelty threshold** is :func:`dashkb.tbox.novelty.novelty_threshold_from_training`: a low
quantile of the log-likelihoods of known-class places (the rule and why are there).

**Rooms** (:meth:`SemanticLayer.rooms`): the connected components, over the topological
layer's paths between places, of places with the same most likely category, split at doorway
places: a place whose most likely category is ``doorway`` belongs to no room (it separates
them). Places with no semantics yet belong to no room. A room's id is its smallest place id.

* Its category distribution is the **mean** of its places' distributions (a linear opinion
  pool), not a normalised product of experts: neighbouring places, 0.8 m apart, see largely
  the same space in their 5 m peripersonal grids, so their posteriors are far from
  independent evidence, and a product would count the same walls many times and become
  near-certain after a handful of places (and be vetoed by one place's near-zero). The mean's
  most likely category is the one its places share (each place's top class is the same, so
  it stays the top of the sum).
* A room is **novel** when more than ``room_novel_share`` (default one half: "most") of its
  places are novel.

Examples:
    >>> import numpy as np
    >>> layer = SemanticLayer(("corridor", "doorway", "small_office", "large_office"), novelty_threshold=-500.0)
    >>> layer.set(3, [0.7, 0.1, 0.1, 0.1], log_likelihood=-420.0)
    >>> layer.set(4, [0.1, 0.1, 0.2, 0.6], log_likelihood=-650.0)
    >>> layer.top_class(3), layer.get(3).novel, layer.get(4).novel
    ('corridor', False, True)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import readonly_array

__all__ = [
    "PlaceSemantics",
    "Room",
    "SemanticLayer",
    "grids_array",
    "class_keys",
    "semantics_from_model",
    "UNKNOWN_READINGS",
]


@dataclass(frozen=True)
class PlaceSemantics:
    """The semantic layer's knowledge of one place.

    Attributes:
        probabilities: (K,) float64, P(category | grid) over the layer's classes; sums to 1.
        log_likelihood: log p(grid) (natural log) under the DGSM; may be -inf.
        novel: ``log_likelihood < novelty_threshold``.
    """

    probabilities: np.ndarray
    log_likelihood: float
    novel: bool


@dataclass(frozen=True)
class Room:
    """A group of places of one most likely category (see the module docstring).

    Attributes:
        id: the smallest place id of the room.
        places: its place ids, increasing.
        probabilities: (K,) float64, the mean of its places' category distributions.
        category: the key of the most likely class of ``probabilities``.
        novel_share: the share of its places that are novel, in [0, 1].
        novel: ``novel_share > room_novel_share`` of the layer.
    """

    id: int
    places: tuple[int, ...]
    probabilities: np.ndarray
    category: str
    novel_share: float
    novel: bool


def grids_array(grids) -> np.ndarray:
    """Stack polar grids into one (N, n_angles, n_rings) uint8 array.

    Args:
        grids: an (N, A, R) array, or an iterable of (A, R) arrays or objects with a ``cells``
            attribute (:class:`~dashkb.perception.polar.PolarGrid`), all of one shape, with
            values FREE (0), OCCUPIED (1), UNKNOWN (2).

    Raises:
        InvalidInputError: shapes differ, are not 2-D per grid, or a value is not 0, 1 or 2.
    """
    if isinstance(grids, np.ndarray):
        arr = grids
    else:
        items = [np.asarray(getattr(g, "cells", g)) for g in grids]
        if not items:
            raise InvalidInputError("grids is empty")
        shapes = {a.shape for a in items}
        if len(shapes) != 1:
            raise InvalidInputError(f"all grids must have one shape, got {sorted(shapes)}")
        arr = np.stack(items)
    if arr.ndim != 3:
        raise InvalidInputError(f"grids must have shape (N, n_angles, n_rings), got {arr.shape}")
    if arr.size and (np.nanmin(arr) < 0 or np.nanmax(arr) > 2 or not np.array_equal(arr, np.round(arr))):
        raise InvalidInputError("grid cells must be FREE (0), OCCUPIED (1) or UNKNOWN (2)")
    return np.ascontiguousarray(arr, dtype=np.uint8)


def class_keys(classes, class_names=None) -> tuple[str, ...]:
    """The class keys of a model's ``classes_``: text labels as they are; integer labels as
    indices into ``class_names`` (default: the ontology's known classes in ``dash:classIndex``
    order, the labels of :class:`~dashkb.tbox.dataset.PlaceDataset` and of the DGSM).

    Examples:
        >>> class_keys([0, 2]), class_keys(["corridor", "doorway"])
        (('corridor', 'small_office'), ('corridor', 'doorway'))
    """
    out = []
    names = None
    for c in classes:
        if isinstance(c, (int, np.integer)) and not isinstance(c, (bool, np.bool_)):
            if names is None:
                if class_names is None:
                    from dashkb.tbox.ontology import known_classes

                    class_names = known_classes()
                names = tuple(str(n) for n in class_names)
            if not 0 <= int(c) < len(names):
                raise InvalidInputError(f"integer class label {int(c)} is not an index of the classes {names}")
            out.append(names[int(c)])
        else:
            out.append(str(c))
    return tuple(out)


#: How :func:`semantics_from_model` reads a grid's UNKNOWN cells (see there).
UNKNOWN_READINGS = ("value", "marginalise", "both")


def semantics_from_model(model, grids, *, class_names=None,
                         unknown: str = "value") -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Category posteriors and log-likelihoods of polar grids from a DGSM-like model.

    The model is duck-typed, shaped like a scikit-learn density estimator: ``classes_``
    (the class labels, in column order: keys, or integer indices into ``class_names``, see
    :func:`class_keys`), ``predict_proba(X) -> (N, K)`` and ``score_samples(X) -> (N,)``
    (log p(x)), with ``X`` the (N, n_angles, n_rings) uint8 grids.

    ``unknown`` says how the posterior reads the grid's UNKNOWN cells:

    * ``"value"``: as a value like FREE and OCCUPIED, as the DGSM was trained (a cell not
      visible from the place is UNKNOWN in its training grids; the COLD maps mark most walls
      unknown): ``predict_proba(X)``;
    * ``"marginalise"``: as missing, ``predict_proba(X, mask=X == UNKNOWN)``;
    * ``"both"``: the product of the two posteriors, renormalised (a product of experts). In a
      map the robot is still building, an UNKNOWN cell is either beyond a wall, as in
      training, or not yet observed; neither reading alone is right. On the places of the
      robot's own maps of COLD floor 7 (DGSM of floors 4-6) "value" gets 0.835 (explore run)
      and 0.731 (``dashkb build``) of the places in rooms of known categories right,
      "marginalise" 0.873 and 0.750, "both" 0.899 and 0.788; on floor 5's build all three
      readings but "marginalise" (0.761) give 0.913. On the ground-truth grids of the COLD
      dataset, whose UNKNOWN cells are all of the training kind, "value" is best (class-averaged
      86.7 %, "both" 82.6 %, "marginalise" 72.9 %).

    The log-likelihood is always ``score_samples(X)`` (the novelty threshold is chosen on it).

    Args:
        model: the fitted model.
        grids: see :func:`grids_array`.
        class_names: the keys of integer labels (default: the ontology's known classes).
        unknown: ``"value"`` (default), ``"marginalise"`` or ``"both"`` (:data:`UNKNOWN_READINGS`).

    Returns:
        ``(classes, probabilities (N, K) float64, log_likelihood (N,) float64)``; rows of
        ``probabilities`` are renormalised to sum to 1.

    Raises:
        InvalidInputError: the model's outputs have the wrong shape, negative or non-finite
            probabilities, rows not summing to 1 (within 1e-4), or NaN log-likelihoods.
    """
    for name in ("classes_", "predict_proba", "score_samples"):
        if not hasattr(model, name):
            raise InvalidInputError(f"the model must have {name!r} (a fitted DGSM-like estimator); "
                                    f"{type(model).__name__} has not")
    if unknown not in UNKNOWN_READINGS:
        raise InvalidInputError(f"unknown must be one of {UNKNOWN_READINGS}, got {unknown!r}")
    classes = class_keys(list(np.asarray(model.classes_).tolist()), class_names)
    x = grids_array(grids)
    n, k = x.shape[0], len(classes)

    def _posterior(**kw) -> np.ndarray:
        proba = np.asarray(model.predict_proba(x, **kw), dtype=float)
        if proba.shape != (n, k):
            raise InvalidInputError(f"model.predict_proba returned shape {proba.shape}; expected ({n}, {k})")
        if not np.isfinite(proba).all() or (proba < 0).any():
            raise InvalidInputError("model.predict_proba returned negative or non-finite probabilities")
        sums = proba.sum(axis=1)
        if n and np.abs(sums - 1.0).max() > 1e-4:
            raise InvalidInputError(f"model.predict_proba rows must sum to 1; found sums up to "
                                    f"{float(np.abs(sums - 1).max()):.3g} away")
        return proba / sums[:, None] if n else proba

    if unknown == "value":
        proba = _posterior()
    else:
        from dashkb.perception.maps import UNKNOWN

        try:
            proba = _posterior(mask=x == UNKNOWN)
        except TypeError as e:
            raise InvalidInputError(f"unknown={unknown!r} needs the model's predict_proba(X, mask=...) "
                                    f"(UNKNOWN cells marginalised); {type(model).__name__}'s failed: {e}") from None
        if unknown == "both" and n:
            # in log space: the two posteriors of a place may each be (nearly) one-hot
            log = np.log(np.maximum(_posterior(), 1e-300)) + np.log(np.maximum(proba, 1e-300))
            log -= log.max(axis=1, keepdims=True)
            proba = np.exp(log)
            proba /= proba.sum(axis=1, keepdims=True)
    ll = np.asarray(model.score_samples(x), dtype=float).reshape(-1)
    if ll.shape != (n,):
        raise InvalidInputError(f"model.score_samples returned shape {ll.shape}; expected ({n},)")
    if np.isnan(ll).any() or (ll == np.inf).any():
        raise InvalidInputError("model.score_samples returned NaN or +inf log-likelihoods")
    return classes, proba, ll


class SemanticLayer:
    """Per-place category beliefs, log-likelihoods and novelty; rooms (see the module docstring).

    Args:
        classes: the keys of the DGSM's known classes in its column order (default: the
            ontology's, :func:`dashkb.tbox.ontology.known_classes`).
        novelty_threshold: a place is novel when its log-likelihood is below this; ``-inf``
            (the default) flags nothing (no threshold chosen yet).
        doorway_class: the class whose places split rooms (None: no splitting).
        room_novel_share: a room is novel when more than this share of its places is.
    """

    def __init__(self, classes: Iterable[str] | None = None, *, novelty_threshold: float = -math.inf,
                 doorway_class: str | None = "doorway", room_novel_share: float = 0.5):
        if classes is None:
            from dashkb.tbox.ontology import known_classes

            classes = known_classes()
        self.classes: tuple[str, ...] = tuple(str(c) for c in classes)
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise InvalidInputError(f"classes must be non-empty and distinct, got {self.classes!r}")
        if doorway_class is not None and doorway_class not in self.classes:
            raise InvalidInputError(f"doorway_class {doorway_class!r} is not one of the classes {self.classes}")
        share = float(room_novel_share)
        if not (0.0 <= share < 1.0):
            raise InvalidInputError(f"room_novel_share must be in [0, 1), got {room_novel_share!r}")
        self.doorway_class = doorway_class
        self.room_novel_share = share
        self._threshold = self._check_threshold(novelty_threshold)
        self._items: dict[int, PlaceSemantics] = {}

    # -- threshold ---------------------------------------------------------------------------
    @staticmethod
    def _check_threshold(t) -> float:
        t = float(t)
        if math.isnan(t) or t == math.inf:
            raise InvalidInputError(f"novelty_threshold must be a number or -inf, got {t!r}")
        return t

    @property
    def novelty_threshold(self) -> float:
        """The log-likelihood below which a place is novel."""
        return self._threshold

    def set_novelty_threshold(self, threshold: float) -> None:
        """Change the threshold and re-flag every place."""
        self._threshold = self._check_threshold(threshold)
        self._items = {p: PlaceSemantics(s.probabilities, s.log_likelihood, s.log_likelihood < self._threshold)
                       for p, s in self._items.items()}

    # -- per place ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, place) -> bool:
        return place in self._items

    def places(self) -> list[int]:
        """Ids of the places with semantics, increasing."""
        return sorted(self._items)

    def get(self, place: int) -> PlaceSemantics | None:
        """The semantics of a place, or None."""
        return self._items.get(place)

    def set(self, place: int, probabilities, log_likelihood: float, *, normalise: bool = True) -> None:
        """Set a place's category distribution (in :attr:`classes` order) and log-likelihood.

        ``normalise`` False keeps the distribution exactly as given (it must still sum to 1
        within 1e-4), as :meth:`from_arrays` restores what :meth:`arrays` gave.

        Raises:
            InvalidInputError: the distribution has the wrong length, a negative or non-finite
                entry, or does not sum to 1 (within 1e-4); the log-likelihood is NaN or +inf.
        """
        if isinstance(place, bool) or not isinstance(place, (int, np.integer)):
            raise InvalidInputError(f"place must be an integer node id, got {place!r}")
        p = np.asarray(probabilities, dtype=float).reshape(-1)
        if p.shape != (len(self.classes),):
            raise InvalidInputError(f"probabilities of place {place} must have shape ({len(self.classes)},) "
                                    f"for classes {self.classes}, got {p.shape}")
        if not np.isfinite(p).all() or (p < 0).any() or abs(p.sum() - 1.0) > 1e-4:
            raise InvalidInputError(f"probabilities of place {place} must be >= 0, finite and sum to 1, "
                                    f"got {p.tolist()}")
        ll = float(log_likelihood)
        if math.isnan(ll) or ll == math.inf:
            raise InvalidInputError(f"log_likelihood of place {place} must be a number or -inf, got {ll!r}")
        probs = readonly_array(p / p.sum() if normalise else p, copy=True)
        self._items[int(place)] = PlaceSemantics(probs, ll, ll < self._threshold)

    def remove(self, place: int) -> None:
        """Forget a place's semantics (no error if it has none)."""
        self._items.pop(place, None)

    def top_class(self, place: int) -> str:
        """The key of the most likely class of a place (ties: the lowest index)."""
        s = self._items.get(place)
        if s is None:
            raise InvalidInputError(f"place {place} has no semantics")
        return self.classes[int(np.argmax(s.probabilities))]

    def update_from_model(self, model, grids: Mapping[int, object], *, class_names=None,
                          unknown: str = "value") -> list[int]:
        """Set the semantics of places from their polar grids with a DGSM-like model.

        Args:
            model: duck-typed (``classes_``, ``predict_proba``, ``score_samples``); its classes
                must be this layer's (in any order: columns are matched by key; integer labels
                are indices into ``class_names``, by default the ontology's known classes).
            grids: place id -> its grid ((A, R) uint8 array or PolarGrid).
            class_names: see :func:`class_keys`.
            unknown: how the posterior reads UNKNOWN cells (see :func:`semantics_from_model`).

        Returns:
            The ids updated, in the mapping's order.

        Raises:
            InvalidInputError: the model's classes are not this layer's, or see
                :func:`semantics_from_model`.
        """
        ids = [int(i) for i in grids]
        if not ids:
            return []
        classes, proba, ll = semantics_from_model(model, [grids[i] for i in grids], class_names=class_names,
                                                  unknown=unknown)
        if sorted(classes) != sorted(self.classes):
            raise InvalidInputError(f"the model's classes {classes} are not the layer's {self.classes}")
        cols = [classes.index(c) for c in self.classes]
        proba = proba[:, cols]
        for i, place in enumerate(ids):
            self.set(place, proba[i], ll[i])
        return ids

    @classmethod
    def from_arrays(cls, classes, ids, probabilities, log_likelihood, *,
                    novelty_threshold: float = -math.inf, doorway_class: str | None = "doorway",
                    room_novel_share: float = 0.5) -> SemanticLayer:
        """A layer holding exactly these values (no renormalisation: what :meth:`arrays` gave).

        Raises:
            InvalidInputError: shapes disagree, ids repeat, or a row breaks the rules of :meth:`set`.
        """
        layer = cls(classes, novelty_threshold=novelty_threshold, doorway_class=doorway_class,
                    room_novel_share=room_novel_share)
        ids = np.asarray(ids).reshape(-1)
        probs = np.asarray(probabilities, dtype=float)
        ll = np.asarray(log_likelihood, dtype=float).reshape(-1)
        k = len(layer.classes)
        if probs.shape != (ids.size, k) or ll.shape != (ids.size,):
            raise InvalidInputError(f"from_arrays: ids {ids.shape}, probabilities {probs.shape} and "
                                    f"log_likelihood {ll.shape} must be (N,), (N, {k}), (N,)")
        if len(set(ids.tolist())) != ids.size:
            raise InvalidInputError("from_arrays: ids repeat")
        for i, place in enumerate(ids.tolist()):
            layer.set(int(place), probs[i], ll[i], normalise=False)
        return layer

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ids (N,) int64, probabilities (N, K), log_likelihood (N,), novel (N,) bool)``, by id."""
        ids = np.array(self.places(), dtype=np.int64)
        k = len(self.classes)
        probs = np.array([self._items[i].probabilities for i in ids], dtype=float).reshape(-1, k)
        ll = np.array([self._items[i].log_likelihood for i in ids], dtype=float)
        novel = np.array([self._items[i].novel for i in ids], dtype=bool)
        return ids, probs, ll, novel

    # -- rooms -------------------------------------------------------------------------------
    def rooms(self, graph) -> list[Room]:
        """Rooms of the places with semantics, over the paths of a topological graph.

        Args:
            graph: the topological layer's networkx graph (node attribute ``kind``); only
                nodes of kind ``"place"`` and the paths between two of them are used.

        Returns:
            The rooms, by increasing id.
        """
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        door = None if self.doorway_class is None else self.classes.index(self.doorway_class)
        members = [p for p in self.places()
                   if p in graph and graph.nodes[p].get("kind") == "place"]
        top = {p: int(np.argmax(self._items[p].probabilities)) for p in members}
        members = [p for p in members if top[p] != door]
        if not members:
            return []
        index = {p: i for i, p in enumerate(members)}
        rows, cols = [], []
        for p in members:
            for q in graph.neighbors(p):
                j = index.get(q)
                if j is not None and top[q] == top[p]:
                    rows.append(index[p])
                    cols.append(j)
        n = len(members)
        adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
        _, labels = connected_components(adj, directed=False)
        groups: dict[int, list[int]] = {}
        for p, lab in zip(members, labels):
            groups.setdefault(int(lab), []).append(p)
        rooms = []
        for places in groups.values():
            places = sorted(places)
            probs = np.mean([self._items[p].probabilities for p in places], axis=0)
            share = sum(self._items[p].novel for p in places) / len(places)
            rooms.append(Room(id=places[0], places=tuple(places), probabilities=readonly_array(probs, copy=True),
                              category=self.classes[int(np.argmax(probs))], novel_share=float(share),
                              novel=bool(share > self.room_novel_share)))
        rooms.sort(key=lambda r: r.id)
        return rooms
