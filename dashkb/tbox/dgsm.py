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

import math
import time

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from dashkb.errors import InvalidInputError
from dashkb.tbox.calibration import fit_temperature, log_normalise, log_sum_exp
from dashkb.tbox.dgsm_mpe import DGSMDescriptors, DGSMExplanations
from dashkb.tbox.model_file import DGSMFile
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

_LEARNING = ("hard_em", "soft_em", "gd_ll", "gd_cll")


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


class DGSM(DGSMExplanations, DGSMFile, ClassifierMixin, BaseEstimator):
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

    What else was tried: docs/decisions/0007; the grids from the robot's own map: 0015.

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
    stage), ``fit_seconds_``, ``n_features_in_``, ``temperature_`` (the temperature that
    calibrates the class posterior: 1 after :meth:`fit`, fitted on labelled grids by
    :meth:`calibrate`; saved with the model). Inference runs on :meth:`joint_spn`, the whole
    model compiled as one network (built on first use and kept).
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
        self.temperature_ = 1.0  # the model's own posterior until calibrate()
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
        (``p(c | x) ~ (p(x | c) p(c))^(1/T)``, temperature scaling); 1 (the default) is the
        model's own posterior, ``temperature=model.temperature_`` the calibrated one
        (:meth:`calibrate`).
        """
        if not (isinstance(temperature, (int, float)) and math.isfinite(temperature) and temperature > 0):
            raise InvalidInputError(f"temperature must be a finite number > 0, got {temperature!r}")
        j = self._joint(grids, mask) / float(temperature)
        return log_normalise(j)

    def predict_proba(self, grids, mask=None, *, temperature: float = 1.0) -> np.ndarray:
        """(N, n_classes) ``p(c | x)``, missing cells (``mask``) marginalised (``temperature``:
        see :meth:`predict_log_proba`)."""
        return np.exp(self.predict_log_proba(grids, mask, temperature=temperature))

    def calibrate(self, grids, labels, mask=None) -> DGSM:
        """Fit :attr:`temperature_`, the temperature that calibrates the class posterior, on
        labelled grids: the T minimising the mean negative log-likelihood of the labels under
        ``p(c | x) ~ (p(x | c) p(c))^(1/T)`` (:func:`~dashkb.tbox.calibration.fit_temperature`).
        The weights do not change. Returns the model.

        Raises:
            InvalidInputError: a label is not one of ``classes_``, or the grids and labels differ
                in number.
        """
        self._check_fitted()
        y = np.asarray(labels).reshape(-1)
        unknown = sorted(set(y.tolist()) - set(self.classes_.tolist()))
        if unknown:
            raise InvalidInputError(f"calibrate: labels {unknown[:5]} are not among the classes "
                                    f"{self.classes_.tolist()}")
        idx = np.searchsorted(self.classes_, y)
        self.temperature_ = fit_temperature(self._joint(grids, mask), idx)
        return self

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
        return log_sum_exp(j)[:, 0]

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
