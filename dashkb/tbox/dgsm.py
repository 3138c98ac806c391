"""The Deep Generative Spatial Model (DGSM; Pronobis and Rao 2017) as an estimator.

The DGSM is one SPN over the place category C, a place descriptor, 8 view descriptors and the
cells of a peripersonal polar grid (56 angles x 21 rings = 1176 cells; FREE = 0,
OCCUPIED = 1, UNKNOWN = 2). It is assembled from three levels (``../shared/paper/NOTES.md``):

1. per class and per view (45 degrees: 7 angular columns x 21 rings, view ``k`` centred at
   ``k * 45`` degrees): a dense random sub-SPN over the view's cells (1 decomposition,
   2 subsets, 4 mixtures) under ``n_view_components = 14`` sums, the view descriptor D^V;
2. per class: a dense random sub-SPN over the 8 x 14 view components (4 decompositions,
   4 subsets, 5 mixtures) whose root sum is the class's sub-SPN (place descriptor D^P);
3. a root sum over the classes whose weights are the class priors (training frequencies),
   its latent the category C, set to the label during learning.

The class sub-SPNs are compiled separately (:mod:`dashkb.tbox.engine`) for learning, so that
a training sample only runs through its own class. Inference uses the single SPN over
(cells, C) (:meth:`DGSM.to_spn`; :meth:`DGSM.joint_spn` compiles it once): one pass computes
every class's ``log S_c(x)``, and ``log p(x, c) = log prior_c + log S_c(x)``.

Cells: with ``unknown="state"`` (the default, as in the paper: "three indicators ... for
empty, occupied and unknown space"; 77,444 weights per class, NOTES.md's "about 77
thousand") UNKNOWN is a third state of every cell; with ``unknown="missing"`` cells are
binary and UNKNOWN cells are missing evidence (marginalised; 64,772 weights per class).
Either way the ``mask`` argument marks cells as missing (all their indicators 1).

Examples:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> grids = rng.integers(0, 3, size=(6, 56, 21))
    >>> model = DGSM(n_view_components=2, view_mixtures=1, place_decomps=1, place_mixtures=1,
    ...              max_epochs=2, random_state=0).fit(grids, [0, 0, 0, 1, 1, 1])
    >>> model.predict_proba(grids).shape, model.complete(grids[:1], np.ones((1, 56, 21), bool)).shape
    ((6, 2), (1, 56, 21))
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.tbox.spn import SPNStructure, class_mixture_structure, dgsm_class_structure

__all__ = [
    "fit_temperature",
    "N_ANGLES",
    "N_RINGS",
    "N_CELLS",
    "N_VIEWS",
    "view_cells",
    "DGSM",
    "DGSMDescriptors",
]

#: Polar grid size: angular columns x rings (cell index = angle * N_RINGS + ring).
N_ANGLES: int = 56
N_RINGS: int = 21
N_CELLS: int = N_ANGLES * N_RINGS
#: Views (45 degree sectors) per place.
N_VIEWS: int = 8

_FORMAT = "dashkb-dgsm"
_VERSION = 1
_LEARNING = ("hard_em", "soft_em", "gd_ll", "gd_cll")


def _log_sum_exp(j: np.ndarray) -> np.ndarray:
    """(N, 1) ``log sum_k exp j[:, k]``, guarded (a row of -inf gives -inf, not NaN)."""
    mx = j.max(axis=1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    return mx + np.log(np.exp(j - mx).sum(axis=1, keepdims=True))


def _log_normalise(j: np.ndarray) -> np.ndarray:
    """Rows of log-weights to log-probabilities."""
    return j - _log_sum_exp(j)


def fit_temperature(joint_log: np.ndarray, labels: np.ndarray, *, bounds: tuple[float, float] = (1e-2, 1e4)) -> float:
    """The temperature T that calibrates a classifier's posterior (temperature scaling, Guo et
    al. 2017): the T minimising the mean negative log-likelihood of the labels under
    ``softmax(joint_log / T)``, searched on log T within ``bounds``.

    A DGSM's class posteriors are nearly one-hot (the classes' log-likelihoods over 1176 cells
    differ by tens to hundreds of nats), also where it is wrong; a calibrated posterior gives
    the planner's assumptive costs ``-log P`` their meaning.

    Args:
        joint_log: (N, K) ``log p(x, c)`` (e.g. ``class_log_likelihood + log prior``).
        labels: (N,) column index of each sample's true class.

    Examples:
        >>> j = np.array([[0.0, -40.0], [0.0, -40.0], [-40.0, 0.0], [0.0, -40.0]])
        >>> 10 < fit_temperature(j, np.array([0, 0, 1, 1])) < 100   # one in four wrong: softened
        True
    """
    from scipy.optimize import minimize_scalar

    j = np.asarray(joint_log, dtype=float)
    y = np.asarray(labels).reshape(-1)
    if j.ndim != 2 or j.shape[0] != y.size or y.size == 0:
        raise InvalidInputError(f"fit_temperature wants (N, K) log-weights and N labels, got {j.shape} and {y.shape}")
    if y.min() < 0 or y.max() >= j.shape[1]:
        raise InvalidInputError(f"labels must be column indices in [0, {j.shape[1]}), got {y.min()}..{y.max()}")
    ok = np.isfinite(j).all(axis=1)
    j, y = j[ok], y[ok]
    if y.size == 0:
        return 1.0

    def nll(log_t: float) -> float:
        return float(-_log_normalise(j / math.exp(log_t))[np.arange(y.size), y].mean())

    res = minimize_scalar(nll, bounds=(math.log(bounds[0]), math.log(bounds[1])), method="bounded",
                          options={"xatol": 1e-3})
    return float(math.exp(res.x))


def view_cells(n_angles: int = N_ANGLES, n_rings: int = N_RINGS, n_views: int = N_VIEWS) -> list[np.ndarray]:
    """The flat cell indices of each view: view ``k`` is centred on angular column
    ``k * n_angles / n_views`` (``k * 45`` degrees when column ``j`` is centred at
    ``j * 360 / n_angles`` degrees) and spans ``n_angles / n_views`` columns, all rings.

    Examples:
        >>> v = view_cells()
        >>> len(v), v[0].size, sorted({int(c) // 21 for c in v[0]})
        (8, 147, [0, 1, 2, 3, 53, 54, 55])
    """
    if n_angles % n_views:
        raise InvalidInputError(f"n_angles {n_angles} must be a multiple of n_views {n_views}")
    w = n_angles // n_views
    out = []
    for k in range(n_views):
        cols = (k * w - w // 2 + np.arange(w)) % n_angles
        out.append((cols[:, None] * n_rings + np.arange(n_rings)[None, :]).reshape(-1).astype(np.int64))
    return out


@dataclass(frozen=True)
class DGSMDescriptors:
    """Descriptors of places, read off the MPE explanation.

    Attributes:
        category: (N,) the class of the MPE explanation (a value of ``classes_``).
        view: (N, n_views) int, the view descriptor D^V of each view: which of the
            ``n_view_components`` view components the explanation uses.
        place: (N, n_place_sums) int, the place descriptor D^P: the latent value (best child,
            weights included, max-product values) of every place-level sum of the MPE class,
            the class root last (-1 pads classes with fewer place sums).
    """

    category: np.ndarray
    view: np.ndarray
    place: np.ndarray


class DGSM(ClassifierMixin, BaseEstimator):
    """The Deep Generative Spatial Model, a scikit-learn estimator (classifier).

    ``get_params`` / ``set_params``, :func:`sklearn.base.clone` and model selection
    (``GridSearchCV`` over ``fit(X, y)`` and :meth:`score`, the accuracy) work as for any
    scikit-learn classifier; ``X`` is a stack of polar grids (N, angles, rings).

    **Default recipe** (the best we measured on COLD-Stockholm, leave-one-floor-out, see the
    table below): the authors' structure and their unweighted hard EM with counts
    accumulated across epochs, but a start count of **1** per weight instead of 20
    (``pseudo_count=1.0``), stopping at a change of the mean training log-likelihood below
    0.05 or after **30** epochs; classification by ``p(c | x)`` with all three cell states and
    the training frequencies as class priors (the authors'); novelty scored by
    :meth:`score_samples` with UNKNOWN cells **marginalised** (``score_unknown="missing"``:
    the likelihood of the cells seen FREE or OCCUPIED). The start count of 20 per weight
    keeps sums with many children near uniform for tens of epochs (the class root has 2,500
    children, 50,000 pseudo-counts against a few hundred samples per epoch): with 1 the
    upper levels learn within the epoch limit, and training is 3 times shorter.

    **The paper's recipe** is :data:`DGSM.PAPER_RECIPE` (``DGSM(**DGSM.PAPER_RECIPE)``):
    ``pseudo_count=20``, ``max_epochs=100`` (the stopping rule rarely fires before, as the
    counts accumulate), ``score_unknown="state"``.

    Measured (``dashkb evaluate cold``, COLD-Stockholm, splits test floor 4 / 5 / 6 / 7, one
    thread on a shared 2-core machine; accuracy = mean of per-class recall, mean +- std over
    the splits; novelty ROC AUC pooled over the splits, each recipe with its own score (default:
    UNKNOWN marginalised; paper: UNKNOWN as a state); completion of masked 90-degree sectors)::

        recipe                      accuracy per split         mean +- std    AUC    completion  fit
        default (pc 1, <= 30 ep.)   83.4 / 93.3 / 83.2 / 87.1  86.7 +- 4.1 %  0.845  0.78        11-17 s/split
        paper (pc 20, 100 ep.)      85.1 / 93.0 / 81.0 / 87.4  86.6 +- 4.3 %  0.764  0.78        40-54 s/split

    (Paper: 92.7 +- 6.2 %, AUC 0.81, completion 77.1 %. The shortfall in accuracy is in small
    offices taken for large ones on floor 4, large for small on floors 6 and 7.)

    What did not help (split 4, 30 epochs unless said): rotation augmentation by 8 x 45
    degrees (71 %, AUC 0.52: the map frame carries the building's axes), classic hard EM
    without accumulation (58 %: collapses in 5 epochs), soft EM from the start (76 %: stays
    near its symmetric start) or as 5 epochs of fine-tuning (76 %), discriminative
    fine-tuning by Adam on the conditional likelihood (``finetune="gd_cll"``, 6 epochs at
    0.01: 78 %; 3 epochs at 0.002: 83.6 %, no change), a start count of 0.1 (79 %), start counts per sum instead of per weight
    (84 %, as 1 per weight), balanced class priors (+- 0.5 %), max-product classification
    (80 %), UNKNOWN as missing in training (76 % mean of splits 4 and 6; better novelty),
    an ensemble of 3 structure seeds (83.5 %). All four splits, the default otherwise, on the
    dataset as the code of 2026-12-13 11:30 builds it (the default itself: 86.7 / 86.2 /
    86.7 % with ``random_state`` 0 / 1 / 2, so differences below about 1 point are seed
    noise): UNKNOWN cells marginalised at test time only, the model
    trained with UNKNOWN as a state (``predict(grids, mask=grids == 2)``: 72.7 %),
    ``pseudo_count=5`` (86.5 %), ``n_view_components=20`` (86.7 %), ``max_epochs=100`` (the
    paper's stopping rule, which then fires after 26-64 epochs: 86.9 %), training grids also
    turned by 180 degrees (``rotations=2``, which keeps the building's axes: 88.1 / 86.5 /
    86.4 % for seeds 0 / 1 / 2, +0.5 on average), or, with the training grids augmented
    before ``fit``, mirrored (x -> -x: 87.2 / 86.3 / 86.2 %) or under all four axis
    symmetries (identity, both mirrors, half turn; 4 x the data: 87.8 / 86.7 / 87.6 %, +0.8
    on average, the best we found; leave-one-floor-out inside the training floors at seed 0,
    never the test floor, prefers the half turn and the four symmetries too: 87.2 and 87.0
    against 85.9 %), dropping the ``floor6_base`` sequences from the dataset (84.2 %). Most
    remaining errors are in three rooms whose size contradicts their label (``4-1PO-1``,
    14.7 m2 and 3.1 m across y, against 2.3-2.7 m for the other small offices; ``6-MPO-1``,
    3.4 m, and ``7-2PO-1``, 2.7 m, against 3.5-4.9 m for the other large offices): 52, 14 and
    21 % of their places right; without them in the test sets the default reaches 89.5 %.
    **Grids from the robot's own map** (as COLD-PlaceScans made theirs; ``dashkb dataset cold
    --grids drive``: each sequence driven with the laser simulator, mapped by the RBPF with 10
    particles and 0.5 m / 0.5 rad updates, ``benchmarks/cold_grid_sources.py``) do not close the
    gap: on the same 966 places of the sequences ``floor*_cloudy_a1`` and ``floor*_cloudy_b``
    the four splits give 81.9 / 90.8 / 71.7 / 86.1 % (82.6 +- 7.1 %, AUC 0.822, completion
    78.1 %) with grids from the floor map and 76.1 / 88.8 / 69.1 / 83.4 % (79.4 +- 7.4 %, AUC
    0.843, completion 76.9 %) with grids from the robot's map (UNKNOWN 36.8 % of the cells
    against 31.9 %); on the ``a1`` sequences alone (481 places) 80.7 +- 7.4 % and 79.4 +- 8.3 %.

    Args (hyper-parameters, stored as given):
        n_view_components: sums at the top of each view (the view descriptor's values).
        view_decomps, view_subsets, view_mixtures: the view-level dense generator.
        place_decomps, place_subsets, place_mixtures: the place-level dense generator.
        unknown: ``"state"`` (UNKNOWN is a third cell state) or ``"missing"`` (binary cells,
            UNKNOWN marginalised).
        learning: ``"hard_em"`` (the authors' unweighted hard EM), ``"soft_em"``, ``"gd_ll"``
            (Adam on the log-likelihood of each class) or ``"gd_cll"`` (Adam on the
            conditional log-likelihood of the class, all classes jointly).
        pseudo_count: EM start count per weight (hard EM) or Dirichlet prior (soft EM).
        pseudo_per: ``"weight"`` (the authors': ``pseudo_count`` per weight) or ``"sum"``
            (``pseudo_count`` per sum, spread over its children).
        em_accumulate: hard EM keeps the counts of every epoch (the authors'); False: one
            E-step over the whole set per epoch, then one M-step.
        tol: stop when the mean training objective changes by less than this per epoch.
        max_epochs: epoch limit.
        batch_size: samples per update and per inference batch.
        learning_rate: Adam step size for the gradient options.
        finetune: a second learning stage after ``learning`` (one of its values), run for
            ``finetune_epochs`` (0: none) with ``finetune_learning_rate`` for the gradient
            options; e.g. ``finetune="gd_cll"`` is hard EM, then discriminative fine-tuning.
        rotations: train on every grid turned by ``k * angles / rotations`` columns too
            (1: no augmentation; must divide the angular columns).
        class_prior: ``"frequency"`` (the training frequencies, the authors') or
            ``"uniform"``.
        score_unknown: what :meth:`score_samples` scores: ``"missing"`` (UNKNOWN cells
            marginalised) or ``"state"`` (all cells, the paper's).
        grid_shape: (angles, rings) of the polar grids.
        n_views: views per place.
        random_state: seed of everything random (structures, initial weights, batch order).
        progress: tqdm bars on stderr while fitting.

    Learned attributes: ``classes_`` (sorted labels), ``class_prior_``, ``structure_seeds_``,
    ``spns_`` (one :class:`~dashkb.tbox.engine.CompiledSPN` per class), ``n_weights_``
    (weights per class), ``fit_results_``, ``finetune_results_`` (None without a second
    stage), ``fit_seconds_``, ``n_features_in_``. Inference runs on :meth:`joint_spn`, the
    whole model compiled as one network (built on first use and kept).
    """

    #: The authors' learning recipe (NOTES.md), for ``DGSM(**DGSM.PAPER_RECIPE)``.
    PAPER_RECIPE = {"learning": "hard_em", "pseudo_count": 20.0, "pseudo_per": "weight", "em_accumulate": True,
                    "tol": 0.05, "max_epochs": 100, "class_prior": "frequency", "score_unknown": "state",
                    "rotations": 1, "finetune_epochs": 0}

    def __init__(self, *, n_view_components: int = 14, view_decomps: int = 1, view_subsets: int = 2,
                 view_mixtures: int = 4, place_decomps: int = 4, place_subsets: int = 4,
                 place_mixtures: int = 5, unknown: str = "state", learning: str = "hard_em",
                 pseudo_count: float = 1.0, pseudo_per: str = "weight", em_accumulate: bool = True,
                 tol: float = 0.05,
                 max_epochs: int = 30,
                 batch_size: int = 256, learning_rate: float = 0.05,
                 finetune: str = "gd_cll", finetune_epochs: int = 0, finetune_learning_rate: float = 0.01,
                 rotations: int = 1, class_prior: str = "frequency", score_unknown: str = "missing",
                 grid_shape: tuple[int, int] = (N_ANGLES, N_RINGS), n_views: int = N_VIEWS,
                 random_state: int | None = None, progress: bool = False):
        self.n_view_components = n_view_components
        self.view_decomps = view_decomps
        self.view_subsets = view_subsets
        self.view_mixtures = view_mixtures
        self.place_decomps = place_decomps
        self.place_subsets = place_subsets
        self.place_mixtures = place_mixtures
        self.unknown = unknown
        self.learning = learning
        self.pseudo_count = pseudo_count
        self.pseudo_per = pseudo_per
        self.em_accumulate = em_accumulate
        self.tol = tol
        self.max_epochs = max_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.finetune = finetune
        self.finetune_epochs = finetune_epochs
        self.finetune_learning_rate = finetune_learning_rate
        self.rotations = rotations
        self.class_prior = class_prior
        self.score_unknown = score_unknown
        self.grid_shape = grid_shape
        self.n_views = n_views
        self.random_state = random_state
        self.progress = progress

    _PARAMS = ("n_view_components", "view_decomps", "view_subsets", "view_mixtures", "place_decomps",
               "place_subsets", "place_mixtures", "unknown", "learning", "pseudo_count", "pseudo_per",
               "em_accumulate", "tol",
               "max_epochs", "batch_size", "learning_rate", "finetune", "finetune_epochs",
               "finetune_learning_rate",
               "rotations", "class_prior", "score_unknown", "grid_shape", "n_views", "random_state", "progress")

    def get_params(self, deep: bool = True) -> dict:
        """The hyper-parameters, as given to the constructor (in constructor order; ``deep``
        changes nothing: no hyper-parameter is an estimator)."""
        return {k: getattr(self, k) for k in self._PARAMS}

    def __repr__(self) -> str:
        return f"DGSM({', '.join(f'{k}={getattr(self, k)!r}' for k in self._PARAMS)})"

    # -- checks and conversions -------------------------------------------------------------

    def _check_params(self) -> None:
        if self.unknown not in ("state", "missing"):
            raise InvalidInputError(f"unknown must be 'state' or 'missing', got {self.unknown!r}")
        if self.learning not in _LEARNING:
            raise InvalidInputError(f"learning must be one of {_LEARNING}, got {self.learning!r}")
        for name in ("n_view_components", "view_decomps", "view_subsets", "view_mixtures",
                     "place_decomps", "place_subsets", "place_mixtures", "max_epochs", "batch_size",
                     "n_views"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInputError(f"{name} must be a positive integer, got {v!r}")
        for name in ("view_subsets", "place_subsets"):
            if getattr(self, name) < 2:
                raise InvalidInputError(f"{name} must be >= 2, got {getattr(self, name)}")
        if not self.pseudo_count > 0:
            raise InvalidInputError(f"pseudo_count must be > 0, got {self.pseudo_count}")
        if not self.tol >= 0:
            raise InvalidInputError(f"tol must be >= 0, got {self.tol}")
        if not isinstance(self.finetune_epochs, (int, np.integer)) or self.finetune_epochs < 0:
            raise InvalidInputError(f"finetune_epochs must be an integer >= 0, got {self.finetune_epochs!r}")
        if not self.finetune_learning_rate > 0 or not self.learning_rate > 0:
            raise InvalidInputError(f"learning rates must be > 0, got {self.learning_rate!r} and "
                                    f"{self.finetune_learning_rate!r}")
        if self.finetune not in _LEARNING:
            raise InvalidInputError(f"finetune must be one of {_LEARNING}, got {self.finetune!r}")
        if self.score_unknown not in ("state", "missing"):
            raise InvalidInputError(f"score_unknown must be 'state' or 'missing', got {self.score_unknown!r}")
        if self.pseudo_per not in ("weight", "sum"):
            raise InvalidInputError(f"pseudo_per must be 'weight' or 'sum', got {self.pseudo_per!r}")
        if self.class_prior not in ("frequency", "uniform"):
            raise InvalidInputError(f"class_prior must be 'frequency' or 'uniform', got {self.class_prior!r}")
        r = self.rotations
        if not isinstance(r, (int, np.integer)) or r < 1 or int(self.grid_shape[0]) % r:
            raise InvalidInputError(f"rotations must be a positive divisor of the {self.grid_shape[0]} angular "
                                    f"columns, got {r!r}")
        shape = tuple(self.grid_shape)
        if len(shape) != 2 or min(shape) < 1:
            raise InvalidInputError(f"grid_shape must be (angles, rings), got {self.grid_shape!r}")

    @property
    def _n_cells(self) -> int:
        return int(self.grid_shape[0]) * int(self.grid_shape[1])

    @property
    def _n_states(self) -> int:
        return 3 if self.unknown == "state" else 2

    def _cells(self, grids, name: str = "grids") -> tuple[np.ndarray, tuple]:
        """(N, n_cells) int64 cells and the batch shape of the input, after checks."""
        g = np.asarray(grids)
        a, r = int(self.grid_shape[0]), int(self.grid_shape[1])
        if g.ndim == 3 and g.shape[1:] == (a, r):
            flat = g.reshape(g.shape[0], a * r)
        elif g.ndim == 2 and g.shape[1] == a * r:
            flat = g
        else:
            raise InvalidInputError(
                f"{name} must have shape (N, {a}, {r}) or (N, {a * r}), got {g.shape}")
        if g.dtype == bool or not np.issubdtype(g.dtype, np.integer):
            raise InvalidInputError(f"{name} must hold integer cell states 0/1/2, got dtype {g.dtype}")
        flat = flat.astype(np.int64, copy=False)
        if flat.size and (flat.min() < 0 or flat.max() > 2):
            bad = np.argwhere((flat < 0) | (flat > 2))[0]
            raise InvalidInputError(
                f"{name}[{bad[0]}] cell {bad[1]} = {flat[bad[0], bad[1]]}: cells must be FREE=0, "
                f"OCCUPIED=1 or UNKNOWN=2")
        return flat, g.shape

    def _mask(self, mask, shape: tuple, n: int) -> np.ndarray | None:
        if mask is None:
            return None
        m = np.asarray(mask)
        if m.shape != tuple(shape):
            raise InvalidInputError(f"mask has shape {m.shape}, grids have shape {tuple(shape)}")
        return m.reshape(n, self._n_cells).astype(bool)

    def _evidence(self, cells: np.ndarray, mask: np.ndarray | None):
        """(states, missing) for the class SPNs: UNKNOWN is a state or missing, per ``unknown``."""
        import torch

        x = cells.copy()
        miss = np.zeros(x.shape, dtype=bool) if mask is None else mask.copy()
        if self.unknown == "missing":
            unk = x == 2
            miss |= unk
            x[unk] = 0
        x[miss] = 0
        return torch.as_tensor(x), torch.as_tensor(miss)

    def _check_fitted(self) -> None:
        if not hasattr(self, "spns_"):
            raise InvalidInputError("this DGSM is not fitted yet: call fit(grids, labels) first")

    def _views(self) -> list[np.ndarray]:
        return view_cells(int(self.grid_shape[0]), int(self.grid_shape[1]), int(self.n_views))

    def _structure(self, seed: int) -> SPNStructure:
        return dgsm_class_structure(
            self._views(), self._n_states, n_view_components=self.n_view_components,
            view_decomps=self.view_decomps, view_subsets=self.view_subsets,
            view_mixtures=self.view_mixtures, place_decomps=self.place_decomps,
            place_subsets=self.place_subsets, place_mixtures=self.place_mixtures,
            rng=np.random.default_rng(seed))

    # -- learning ---------------------------------------------------------------------------

    def fit(self, grids, labels, mask=None) -> DGSM:
        """Learn the model from polar grids and their class labels.

        Args:
            grids: (N, angles, rings) or (N, cells) int cell states (0/1/2).
            labels: (N,) int class labels (any integers; ``classes_`` is their sorted set).
            mask: optional bool array of the shape of ``grids``, True = missing cell.

        Returns:
            self.
        """
        import torch

        from dashkb.tbox.engine import CompiledSPN, fit_gradient, fit_hard_em, fit_soft_em

        self._check_params()
        cells, shape = self._cells(grids)
        n = cells.shape[0]
        y = np.asarray(labels)
        if y.shape != (n,) or not (np.issubdtype(y.dtype, np.integer) and y.dtype != bool):
            raise InvalidInputError(
                f"labels must be {n} integer class labels (one per grid), got shape {y.shape} "
                f"dtype {y.dtype}")
        if n == 0:
            raise InvalidInputError("fit needs at least one grid")
        miss = self._mask(mask, shape, n)
        classes, counts = np.unique(y, return_counts=True)
        if int(self.rotations) > 1:      # every grid also turned by whole steps of columns
            a, r = int(self.grid_shape[0]), int(self.grid_shape[1])
            step = a // int(self.rotations)
            turn = (lambda g: np.concatenate([np.roll(g.reshape(n, a, r), k * step, axis=1).reshape(n, a * r)
                                              for k in range(int(self.rotations))]))
            cells = turn(cells)
            miss = None if miss is None else turn(miss)
            y = np.tile(y, int(self.rotations))
        x, m = self._evidence(cells, miss)
        rng = np.random.default_rng(self.random_state)
        seeds = rng.integers(0, 2**62, size=(classes.size, 3))
        t0 = time.perf_counter()
        spns, results = [], []
        for c, (s_struct, s_init, s_fit) in zip(classes, seeds):
            structure = self._structure(int(s_struct))
            spns.append(CompiledSPN(structure, rng=np.random.default_rng(s_init), check=False))
        self.classes_ = classes
        self.class_prior_ = counts / n if self.class_prior == "frequency" else np.full(classes.size, 1.0 / classes.size)
        self.structure_seeds_ = [int(s) for s in seeds[:, 0]]
        self.spns_ = spns
        self.n_weights_ = [s.n_weights for s in spns]
        self.n_features_in_ = self._n_cells
        if self.learning == "gd_cll":
            results = self._fit_gd_cll(x, m, y, np.random.default_rng(seeds[0, 2]))
        else:
            for k, c in enumerate(classes):
                idx = torch.as_tensor(np.flatnonzero(y == c))
                xs, ms = x[idx], m[idx]
                gen = np.random.default_rng(seeds[k, 2])
                common = dict(tol=self.tol, max_epochs=self.max_epochs, batch_size=self.batch_size,
                              rng=gen, progress=self.progress)
                if self.learning == "hard_em":
                    r = fit_hard_em(spns[k], xs, ms, pseudo_count=self.pseudo_count,
                                    accumulate=bool(self.em_accumulate), pseudo_per=self.pseudo_per,
                                    **common)
                elif self.learning == "soft_em":
                    r = fit_soft_em(spns[k], xs, ms, pseudo_count=self.pseudo_count, **common)
                else:
                    r = fit_gradient(spns[k], xs, ms, objective="ll",
                                     learning_rate=self.learning_rate, **common)
                results.append(r)
        self.finetune_results_ = None
        if int(self.finetune_epochs) > 0:
            gen = np.random.default_rng(seeds[0, 2] + 1)
            if self.finetune == "gd_cll":
                self.finetune_results_ = self._fit_gd_cll(
                    x, m, y, gen, epochs=int(self.finetune_epochs),
                    learning_rate=float(self.finetune_learning_rate))
            else:
                self.finetune_results_ = []
                for k, c in enumerate(classes):
                    idx = torch.as_tensor(np.flatnonzero(y == c))
                    common = dict(tol=self.tol, max_epochs=int(self.finetune_epochs), batch_size=self.batch_size,
                                  rng=gen, progress=self.progress)
                    if self.finetune == "hard_em":
                        r = fit_hard_em(spns[k], x[idx], m[idx], pseudo_count=self.pseudo_count,
                                        accumulate=bool(self.em_accumulate), pseudo_per=self.pseudo_per, **common)
                    elif self.finetune == "soft_em":
                        r = fit_soft_em(spns[k], x[idx], m[idx], pseudo_count=self.pseudo_count, **common)
                    else:
                        r = fit_gradient(spns[k], x[idx], m[idx], objective="ll",
                                         learning_rate=float(self.finetune_learning_rate), **common)
                    self.finetune_results_.append(r)
        self.fit_results_ = results
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def _fit_gd_cll(self, x, m, y, gen: np.random.Generator, epochs: int | None = None,
                    learning_rate: float | None = None) -> list:
        """Adam on the mean conditional log-likelihood log p(c | x) of all classes jointly
        (one pass of :meth:`joint_spn` per batch), from the current weights."""
        import torch

        from dashkb.tbox.engine import Adam, FitResult

        lab = torch.as_tensor(np.searchsorted(self.classes_, y))
        log_prior = torch.as_tensor(np.log(self.class_prior_), dtype=torch.float32)
        thetas = [torch.nn.Parameter(s.log_weights.detach().clone()) for s in self.spns_]
        opt = Adam(thetas, lr=self.learning_rate if learning_rate is None else learning_rate)
        joint_net = self.joint_spn()
        rows = self._joint_cache["rows"]
        xj, mj = self._joint_evidence(x, m)
        hist: list[float] = []
        converged = False
        t0 = time.perf_counter()
        n = x.shape[0]
        bs = min(int(self.batch_size), n)
        for _ in range(int(self.max_epochs if epochs is None else epochs)):
            order = torch.as_tensor(gen.permutation(n))
            total = 0.0
            for i in range(0, n, bs):
                idx = order[i:i + bs]
                with torch.enable_grad():
                    lw = torch.cat([s.normalize(t) for s, t in zip(self.spns_, thetas)] + [log_prior])
                    up = joint_net.upward(xj[idx], mj[idx], mode="sum", log_weights=lw, validate=False,
                                          full=False)
                    joint = up.values[rows].T + log_prior
                    cll = joint.gather(1, lab[idx].unsqueeze(1)).squeeze(1) - torch.logsumexp(joint, 1)
                    loss = -cll.mean()
                    opt.zero_grad()
                    loss.backward()
                opt.step()
                total += float(cll.detach().double().sum())
            hist.append(total / n)
            if len(hist) >= 2 and abs(hist[-1] - hist[-2]) < self.tol:
                converged = True
                break
        for s, t in zip(self.spns_, thetas):
            s.set_log_weights(s.normalize(t.detach()))
        r = FitResult(np.asarray(hist), len(hist), converged, time.perf_counter() - t0, None)
        return [r] * len(self.spns_)

    #: Ways :meth:`adapt` fine-tunes a fitted model.
    ADAPTATIONS = ("map_em", "gd_cll", "gd_ll", "soft_em")

    def adapt(self, grids, labels, mask=None, *, method: str = "map_em", epochs: int = 10,
              prior_strength: float | None = None, learning_rate: float = 0.002, rng=None) -> DGSM:
        """Fine-tune the fitted model from its weights on a few labelled grids (a new building's
        rooms), in place; structure, classes and class priors stay.

        Methods:

        * ``"map_em"``: hard EM whose start counts are the trained weights times
          ``prior_strength`` (a Dirichlet prior centred on the trained model, as MAP adaptation
          of a universal background model): every epoch ``w = normalise(prior_strength * w0 +
          counts of the new grids)``, so a sum the new grids visit moves towards them in
          proportion to how often they do, and the rest keep their trained weights;
        * ``"gd_cll"``: Adam on the conditional log-likelihood of the classes (all classes
          jointly), ``learning_rate``, from the trained weights;
        * ``"gd_ll"``: Adam on each class's log-likelihood of its new grids;
        * ``"soft_em"``: soft EM of each class from the trained weights (``pseudo_count``).

        Args:
            grids, mask: as for :meth:`fit`.
            labels: (N,) labels, each one of ``classes_``.
            method: see above.
            epochs: epoch limit (>= 1); EM stops earlier at ``tol``.
            prior_strength: ``map_em``: the trained weights' worth in samples, per sum (> 0);
                default (None) each class's number of new grids, so that the trained model
                and the new grids weigh the same.
            learning_rate: the gradient methods' Adam step (> 0).
            rng: the batch order (default from ``random_state``).

        Returns:
            self, with ``adapt_results_`` (one :class:`~dashkb.tbox.engine.FitResult` per class).

        Raises:
            InvalidInputError: not fitted, a label that is not one of ``classes_``, or a bad
                argument.
        """
        import torch

        from dashkb.tbox.engine import fit_gradient, fit_hard_em, fit_soft_em

        self._check_fitted()
        if method not in self.ADAPTATIONS:
            raise InvalidInputError(f"method must be one of {self.ADAPTATIONS}, got {method!r}")
        if not isinstance(epochs, (int, np.integer)) or epochs < 1:
            raise InvalidInputError(f"epochs must be a positive integer, got {epochs!r}")
        if not ((prior_strength is None or prior_strength > 0) and learning_rate > 0):
            raise InvalidInputError(f"prior_strength and learning_rate must be > 0, got {prior_strength!r}, "
                                    f"{learning_rate!r}")
        cells, shape = self._cells(grids)
        n = cells.shape[0]
        y = np.asarray(labels)
        if y.shape != (n,) or n == 0:
            raise InvalidInputError(f"labels must be {n} class labels (one per grid, N >= 1), got shape {y.shape}")
        unknown = sorted(set(y.tolist()) - set(np.asarray(self.classes_).tolist()))
        if unknown:
            raise InvalidInputError(f"labels {unknown} are not classes of the model ({np.asarray(self.classes_).tolist()}); "
                                    "adaptation keeps the trained classes")
        x, m = self._evidence(cells, self._mask(mask, shape, n))
        gen = np.random.default_rng(self.random_state if rng is None else rng)
        results = []
        if method == "gd_cll":
            results = self._fit_gd_cll(x, m, y, gen, epochs=int(epochs), learning_rate=float(learning_rate))
        else:
            for k, c in enumerate(np.asarray(self.classes_)):
                idx = torch.as_tensor(np.flatnonzero(y == c))
                if idx.numel() == 0:
                    continue
                spn = self.spns_[k]
                common = dict(tol=self.tol, max_epochs=int(epochs), batch_size=self.batch_size, rng=gen)
                if method == "map_em":
                    strength = float(idx.numel() if prior_strength is None else prior_strength)
                    start = strength * np.exp(spn.log_weights.detach().double().numpy())
                    r = fit_hard_em(spn, x[idx], m[idx], counts=start, accumulate=False, **common)
                elif method == "soft_em":
                    r = fit_soft_em(spn, x[idx], m[idx], pseudo_count=self.pseudo_count, **common)
                else:
                    r = fit_gradient(spn, x[idx], m[idx], objective="ll", learning_rate=float(learning_rate), **common)
                results.append(r)
        self.adapt_results_ = results
        return self

    # -- inference --------------------------------------------------------------------------

    def _batches(self, n: int):
        bs = max(1, int(self.batch_size))
        return [slice(i, min(i + bs, n)) for i in range(0, n, bs)]

    def joint_spn(self):
        """The whole model compiled as one network (:meth:`to_spn`), for inference.

        One upward pass of it computes every class's sub-SPN at once (their layers share the
        kernels), which is what :meth:`class_log_likelihood`, :meth:`complete` and
        :meth:`descriptors` use. It is compiled on first use and kept; its weights follow
        the class sub-SPNs' (``spns_``) and ``class_prior_`` whenever those change.

        Returns:
            A :class:`~dashkb.tbox.engine.CompiledSPN` over (cells, C), C the last variable.
        """
        import torch

        from dashkb.tbox.engine import CompiledSPN

        self._check_fitted()
        cache = getattr(self, "_joint_cache", None)
        spns = list(self.spns_)
        if cache is None or len(cache["spns"]) != len(spns) or any(a is not b for a, b in zip(cache["spns"], spns)):
            structure = class_mixture_structure([s.structure for s in spns], check=False)
            cache = {"spns": spns, "net": CompiledSPN(structure, log_weights=self._joint_log_weights(),
                                                      check=False)}
            cache["rows"] = cache["net"].positions(
                [int(structure.groups[f"place_sums/{k}"][-1]) for k in range(len(spns))])
            self._joint_cache = cache
        versions = ([(s.log_weights, s.log_weights._version) for s in spns],
                    np.asarray(self.class_prior_, dtype=np.float64).tobytes())
        old = cache.get("versions")
        if old is None or old[1] != versions[1] or any(
                a[0] is not b[0] or a[1] != b[1] for a, b in zip(old[0], versions[0])):
            with torch.no_grad():
                cache["net"].set_log_weights(self._joint_log_weights())
            cache["versions"] = versions
        return cache["net"]

    def _joint_log_weights(self):
        import torch

        lw = [s.log_weights.detach() for s in self.spns_]
        prior = torch.as_tensor(np.log(np.asarray(self.class_prior_, dtype=np.float64)), dtype=lw[0].dtype)
        return torch.cat(lw + [prior])

    def _joint_evidence(self, x, m):
        """Evidence for :meth:`joint_spn`: the cells, and C appended as missing."""
        import torch

        n = x.shape[0]
        return (torch.cat([x, torch.zeros((n, 1), dtype=x.dtype)], dim=1),
                torch.cat([m, torch.ones((n, 1), dtype=torch.bool)], dim=1))

    def class_log_likelihood(self, grids, mask=None) -> np.ndarray:
        """(N, n_classes) ``log p(x | c)``: each class's sub-SPN, missing cells marginalised."""
        import torch

        self._check_fitted()
        cells, shape = self._cells(grids)
        x, m = self._evidence(cells, self._mask(mask, shape, cells.shape[0]))
        joint = self.joint_spn()
        rows = self._joint_cache["rows"]
        xj, mj = self._joint_evidence(x, m)
        out = np.empty((cells.shape[0], len(self.spns_)), dtype=np.float64)
        with torch.no_grad():
            for sl in self._batches(cells.shape[0]):
                up = joint.upward(xj[sl], mj[sl], mode="sum", validate=False, full=False)
                out[sl] = up.values[rows].T.double().numpy()
        return out

    def _joint(self, grids, mask) -> np.ndarray:
        return self.class_log_likelihood(grids, mask) + np.log(self.class_prior_)

    def predict_log_proba(self, grids, mask=None, *, temperature: float = 1.0) -> np.ndarray:
        """(N, n_classes) ``log p(c | x)`` (columns in the order of ``classes_``).

        ``temperature`` T > 0 divides the joint log-probabilities before normalising
        (``p(c | x) ~ (p(x | c) p(c))^(1/T)``, temperature scaling; T from
        :func:`fit_temperature`); 1 is the model's own posterior.
        """
        if not (isinstance(temperature, (int, float)) and math.isfinite(temperature) and temperature > 0):
            raise InvalidInputError(f"temperature must be a finite number > 0, got {temperature!r}")
        j = self._joint(grids, mask) / float(temperature)
        return _log_normalise(j)

    def predict_proba(self, grids, mask=None, *, temperature: float = 1.0) -> np.ndarray:
        """(N, n_classes) ``p(c | x)``, missing cells (``mask``) marginalised (``temperature``:
        see :meth:`predict_log_proba`)."""
        return np.exp(self.predict_log_proba(grids, mask, temperature=temperature))

    def predict(self, grids, mask=None) -> np.ndarray:
        """(N,) the most probable class of each grid (a value of ``classes_``)."""
        j = self._joint(grids, mask)
        return self.classes_[np.argmax(j, axis=1)]

    def score_samples(self, grids, mask=None) -> np.ndarray:
        """(N,) ``log p(x) = log sum_c p(x | c) p(c)``, the novelty score (low = novel).

        With ``score_unknown="missing"`` (the default) ``x`` is the cells observed FREE or
        OCCUPIED: UNKNOWN cells are marginalised like masked ones (the class models still
        know UNKNOWN as a state; :meth:`predict_proba` uses it). With ``"state"`` (the
        paper's score) every cell counts, UNKNOWN as a state.
        """
        if self.score_unknown == "missing" and self.unknown == "state":
            cells, shape = self._cells(grids)
            extra = self._mask(mask, shape, cells.shape[0])
            unk = cells == 2
            j = self._joint(cells, unk if extra is None else unk | extra)
        else:
            j = self._joint(grids, mask)
        return _log_sum_exp(j)[:, 0]

    def _mpe(self, x, m, want_descriptors: bool = False):
        """MPE over class, latents and missing cells: (states, class index, view, place).

        One max-product pass of :meth:`joint_spn` with C missing gives every class's
        ``max log S_c``; the class is the best child of the root (``log prior_c + max log
        S_c``, the first on ties), and the downward pass runs on the samples of each class in
        turn (it then visits only that class's sub-network).
        """
        import torch

        joint = self.joint_spn()
        groups = joint.structure.groups
        n_cls = len(self.spns_)
        xj, mj = self._joint_evidence(x, m)
        up = joint.upward(xj, mj, mode="max", validate=False)
        root_lw = joint.log_weights.detach()[-n_cls:]
        best = (up.values[self._joint_cache["rows"]].T + root_lw).max(dim=1).indices
        states = x.clone()
        view = place = None
        if want_descriptors:
            sizes = [groups[f"place_sums/{k}"].size for k in range(n_cls)]
            view = torch.zeros((x.shape[0], int(self.n_views)), dtype=torch.int64)
            place = torch.full((x.shape[0], max(sizes)), -1, dtype=torch.int64)
        for k in range(n_cls):
            rows = torch.nonzero(best == k).squeeze(1)
            if rows.numel() == 0:
                continue
            nodes = groups[f"view_components/{k}"] if want_descriptors else None
            st, on, _ = joint.mpe_path(xj, mj, nodes, rows=rows, upward=up)
            states[rows] = st[:, :-1]
            if want_descriptors:
                view[rows] = on.to(torch.int64).argmax(dim=-1)
                place[rows, :sizes[k]] = joint.latent_argmax(
                    xj[rows], mj[rows], groups[f"place_sums/{k}"], mode="max", upward=up.rows(rows))
        return states, best, view, place

    def complete(self, grids, mask) -> np.ndarray:
        """Fill the masked cells with the MPE explanation; other cells are returned unchanged.

        The explanation maximises over the class, all latent variables and the masked cells
        (with ``unknown="missing"``, UNKNOWN cells are missing too but are left as UNKNOWN).

        Args:
            grids: (N, angles, rings) or (N, cells) cell states.
            mask: bool array of the same shape, True = cell to fill.

        Returns:
            The grids, same shape and dtype, with the masked cells filled.
        """
        import torch

        self._check_fitted()
        if mask is None:
            raise InvalidInputError("complete needs a mask (True = cell to fill)")
        g = np.asarray(grids)
        cells, shape = self._cells(g)
        msk = self._mask(mask, shape, cells.shape[0])
        x, m = self._evidence(cells, msk)
        out = cells.copy()
        with torch.no_grad():
            for sl in self._batches(cells.shape[0]):
                st, _, _, _ = self._mpe(x[sl], m[sl])
                blk = out[sl]
                mm = msk[sl]
                blk[mm] = st.numpy()[mm]
                out[sl] = blk
        return out.reshape(shape).astype(g.dtype, copy=False)

    def generate(self, category) -> np.ndarray:
        """The prototypical grid of a class: the MPE explanation with no evidence given C.

        Args:
            category: a class label (a value of ``classes_``).

        Returns:
            (angles, rings) uint8 cell states (the paper's Fig. 7).
        """
        import torch

        self._check_fitted()
        hits = np.flatnonzero(self.classes_ == category)
        if hits.size != 1:
            raise InvalidInputError(f"category {category!r} is not one of the classes {self.classes_.tolist()}")
        s = self.spns_[int(hits[0])]
        n = self._n_cells
        x = torch.zeros((1, n), dtype=torch.int64)
        m = torch.ones((1, n), dtype=torch.bool)
        st, _ = s.mpe(x, m)
        return st.numpy().reshape(int(self.grid_shape[0]), int(self.grid_shape[1])).astype(np.uint8)

    def descriptors(self, grids, mask=None) -> DGSMDescriptors:
        """View and place descriptors of each grid (the latent values of the MPE explanation)."""
        import torch

        self._check_fitted()
        cells, shape = self._cells(grids)
        x, m = self._evidence(cells, self._mask(mask, shape, cells.shape[0]))
        cats, views, places = [], [], []
        with torch.no_grad():
            for sl in self._batches(cells.shape[0]):
                _, best, view, place = self._mpe(x[sl], m[sl], want_descriptors=True)
                cats.append(self.classes_[best.numpy()])
                views.append(view.numpy())
                places.append(place.numpy())
        return DGSMDescriptors(np.concatenate(cats), np.concatenate(views), np.concatenate(places))

    def to_spn(self) -> tuple[SPNStructure, np.ndarray]:
        """The whole model as one SPN over (cells, C): its structure and log-weights.

        C is the last variable (state ``k`` = ``classes_[k]``); the root sums over
        ``[C = k] * S_k`` with weights ``class_prior_``. With ``unknown="missing"`` cells are
        binary and UNKNOWN must be given as missing.
        """
        self._check_fitted()
        structure = class_mixture_structure([s.structure for s in self.spns_])
        lw = np.concatenate([s.log_weights.detach().numpy().astype(np.float64) for s in self.spns_]
                            + [np.log(self.class_prior_)])
        return structure, lw

    # -- persistence ------------------------------------------------------------------------

    def _config(self) -> dict:
        params = self.get_params()
        params["grid_shape"] = [int(v) for v in self.grid_shape]
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "params": params,
            "classes": [int(c) for c in self.classes_],
            "structure_seeds": self.structure_seeds_,
            "structure_digests": [s.structure.digest() for s in self.spns_],
            "n_weights": self.n_weights_,
            "training": [{"epochs": int(r.n_epochs), "converged": bool(r.converged),
                          "objective": [float(v) for v in r.objective]} for r in self.fit_results_],
            "fit_seconds": float(getattr(self, "fit_seconds_", 0.0)),
        }

    def save(self, path) -> None:
        """Write the fitted model as plain tensors plus a JSON config, in one file.

        The format is safetensors when the ``safetensors`` package is installed (the JSON in
        its metadata under ``"dgsm_config"``), else a ``torch.save`` dict of tensors (the JSON
        as a uint8 tensor ``"__config__"``), read back with ``torch.load(weights_only=True)``.
        Structures are not stored: they are regenerated from their seeds and checked against
        the stored digests, so a loaded model is bit-identical. The config records the SHA-256
        of the tensors (``weights_sha256``), checked by :meth:`load`.
        """
        import torch

        from dashkb.perception.io import atomic_write

        self._check_fitted()
        tensors = {
            "classes": torch.as_tensor(np.asarray(self.classes_, dtype=np.int64)),
            "class_prior": torch.as_tensor(np.asarray(self.class_prior_, dtype=np.float64)),
        }
        for k, s in enumerate(self.spns_):
            tensors[f"log_weights.{k}"] = s.log_weights.detach().clone().contiguous()
        from dashkb.tbox.model_file import DIGEST_KEY, weights_digest

        config = self._config()
        config = json.dumps({**config, DIGEST_KEY: weights_digest(tensors, config)})
        try:
            from safetensors.torch import save as st_save
            data = st_save(tensors, metadata={"dgsm_config": config})
        except ImportError:
            import io

            buf = io.BytesIO()
            tensors["__config__"] = torch.frombuffer(bytearray(config.encode()), dtype=torch.uint8)
            torch.save(tensors, buf)
            data = buf.getvalue()
        atomic_write(path, lambda f: f.write(data))

    @classmethod
    def load(cls, path) -> DGSM:
        """Read a model written by :meth:`save` (never unpickles objects).

        Every field and tensor is checked first (see :mod:`dashkb.tbox.model_file`): a
        damaged or edited file is a FileFormatError naming the file and the field.
        """
        from dashkb.tbox.model_file import (check_config, check_digest, check_log_weights, check_structure_size,
                                            check_tensors)

        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise FileFormatError(f"cannot read DGSM model: {e.strerror or e}", path=str(p)) from None
        tensors, config = cls._read_file(raw, p)
        if not isinstance(config, dict):
            raise FileFormatError(f"the DGSM config must be a JSON object, got {type(config).__name__}", path=str(p))
        check_digest(tensors, config, p)
        params = check_config(config, p, set(cls().get_params()))
        if config.get("format") != _FORMAT or config.get("version") != _VERSION:
            raise FileFormatError(
                f"not a {_FORMAT} v{_VERSION} model (format {config.get('format')!r}, "
                f"version {config.get('version')!r})", path=str(p))
        check_tensors(tensors, config, p)
        try:
            model = cls(**params)
            model._check_params()
        except (TypeError, ValueError) as e:
            raise FileFormatError(f"the DGSM config's params are invalid: {e}", path=str(p)) from None
        for k in range(len(config["classes"])):
            check_structure_size(model.get_params(), int(tensors[f"log_weights.{k}"].shape[0]), p)
        try:
            structures = [model._structure(int(seed)) for seed in config["structure_seeds"]]
        except (TypeError, ValueError, KeyError, IndexError, OverflowError, MemoryError) as e:
            raise FileFormatError(f"the DGSM config's params do not make a model: {type(e).__name__}: {e}",
                                  path=str(p)) from None
        from dashkb.tbox.engine import CompiledSPN, FitResult

        spns = []
        for k, (structure, seed, digest) in enumerate(zip(structures, config["structure_seeds"],
                                                          config["structure_digests"])):
            if structure.digest() != digest:
                raise FileFormatError(
                    f"class {k}: the structure regenerated from seed {seed} differs from the saved "
                    f"one (digest {structure.digest()[:12]} != {digest[:12]})", path=str(p))
            key = f"log_weights.{k}"
            check_log_weights(key, tensors[key], structure, p)
            spns.append(CompiledSPN(structure, log_weights=tensors[key], check=False))
        model.classes_ = tensors["classes"].numpy().copy()
        model.class_prior_ = tensors["class_prior"].numpy().copy()
        model.structure_seeds_ = [int(s) for s in config["structure_seeds"]]
        model.spns_ = spns
        model.n_weights_ = [s.n_weights for s in spns]
        model.n_features_in_ = model._n_cells
        try:
            model.fit_results_ = [FitResult(np.asarray(t["objective"], dtype=float), int(t["epochs"]),
                                            bool(t["converged"]), 0.0) for t in config.get("training", [])]
            model.fit_seconds_ = float(config.get("fit_seconds", 0.0))
        except (TypeError, ValueError, KeyError) as e:
            raise FileFormatError(f"the DGSM config's training record is malformed: {type(e).__name__}: {e}",
                                  path=str(p)) from None
        return model

    @staticmethod
    def _read_file(raw: bytes, p: Path) -> tuple[dict, object]:
        """The tensors and the parsed JSON config of a model file's bytes."""
        import torch

        from dashkb.tbox.model_file import torch_load_message

        if raw[:2] == b"PK":
            import io

            try:
                tensors = torch.load(io.BytesIO(raw), weights_only=True)
            except Exception as e:  # noqa: BLE001 - any failure is a format error
                raise FileFormatError(f"not a DGSM model: {torch_load_message(e)}", path=str(p)) from None
            if not isinstance(tensors, dict) or not isinstance(tensors.get("__config__"), torch.Tensor):
                raise FileFormatError("not a DGSM model (no __config__ tensor)", path=str(p))
            config_text = bytes(tensors.pop("__config__").numpy().tobytes())
        else:
            try:
                from safetensors.torch import load as st_load
            except ImportError as e:
                raise FileFormatError("the model is a safetensors file and the safetensors "
                                      "package is not installed", path=str(p)) from e
            try:
                tensors = st_load(raw)
                header_len = int.from_bytes(raw[:8], "little")
                header = json.loads(raw[8:8 + header_len])
                config_text = header.get("__metadata__", {}).get("dgsm_config")
            except Exception as e:  # noqa: BLE001
                raise FileFormatError(f"not a DGSM model: {str(e).splitlines()[0] if str(e) else type(e).__name__}",
                                      path=str(p)) from None
            if not isinstance(config_text, str):
                raise FileFormatError("not a DGSM model (no dgsm_config metadata)", path=str(p))
        try:
            config = json.loads(config_text)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FileFormatError(f"DGSM config is not JSON: {e}", path=str(p)) from None
        return tensors, config
