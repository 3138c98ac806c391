"""The DASH paper's experiments on COLD-Stockholm (section 6; the DGSM paper's protocol).

:func:`evaluate_cold` runs the four leave-one-floor-out splits (train on three of floors 4-7,
test on the fourth) and measures, for the DGSM and for the baselines of
:mod:`dashkb.tbox.baselines`:

* **Class accuracy** per split and mean +- std over the splits: the mean of the diagonal of
  the row-normalised confusion matrix on the test floor's known places (each class weighs
  the same; :func:`dashkb.tbox.metrics.class_accuracy`), for the DGSM and the SVM. The std is
  the population standard deviation over the splits (``ddof = 0``). The *mean confusion
  matrix* is the average over the splits of the row-normalised matrices.
* **Novelty ROC AUC**: the DGSM's score is ``score_samples`` = ``log sum_c p(x | c) p(c)``, the
  one-class SVM's its decision function; the known test places are the positives, the
  *novel* test places the negatives. The headline figure is *cumulative*, over the scores of
  all splits pooled (the paper's Fig. 6b); the per-split AUCs are given too.
  **Which places are novel.** The authors used the categories meeting room, large meeting
  room, elevator, kitchen and living room (codes ``MR, LMR, EV, KT, LR``:
  :data:`AUTHORS_NOVEL_CODES`). COLD-Stockholm holds other categories that are not known
  classes either (printer area ``PT``, robot lab ``RL``, anteroom ``AT``, bathroom ``BA``,
  workshop ``WS``, and ``UN`` = no annotated room). They are **excluded** from the novelty
  evaluation (neither positives nor negatives) and from everything else, so that the figure
  is the authors' experiment; ``novel_codes`` changes the set (``None``: every labelled place
  that is not of a known class is novel).
* **Completion**: in each known test grid 14 consecutive angular columns (90 degrees, all 21
  rings: 25 % of the cells) starting at a random column (wrapping around) are masked, filled
  by MPE (``complete``), and a masked cell is correct when its fill equals its true state.
  The ratio is over all masked cells of a split, **UNKNOWN cells of the truth included**
  (UNKNOWN is one of the three states the DGSM models, as in the paper); the ratio over the
  masked cells whose truth is FREE or OCCUPIED is reported as well (``known_cells_only``).
  Mean +- std over the splits.

**The baselines' hyper-parameters are chosen on the test sets**, as the paper did "to ensure
the best SVM result": per split, (C, gamma) of the SVM for the best test class accuracy and
(nu, gamma) of the one-class SVM for the best test AUC. Their figures are optimistic for that
reason; the DGSM's hyper-parameters are fixed (the authors').

The results are one JSON-able dict (keys in :func:`evaluate_cold`; fractions in [0, 1]), with
the paper's figures beside ours under ``paper`` (:data:`PAPER_FIGURES`).
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.tbox.metrics import class_accuracy, confusion_matrix, roc_auc, roc_curve, row_normalise

__all__ = [
    "AUTHORS_NOVEL_CODES",
    "STOCKHOLM_FLOORS",
    "SECTOR_COLUMNS",
    "PAPER_FIGURES",
    "novelty_groups",
    "sector_mask",
    "completion_ratio",
    "default_model_factory",
    "evaluate_cold",
    "evaluate_model",
    "write_figures",
    "format_table",
]

#: The novel categories of the authors' novelty experiment (NOTES.md).
AUTHORS_NOVEL_CODES: tuple[str, ...] = ("MR", "LMR", "EV", "KT", "LR")
#: The floors of the four leave-one-floor-out splits.
STOCKHOLM_FLOORS: tuple[str, ...] = ("4", "5", "6", "7")
#: Angular columns of a masked sector (90 degrees of 56 columns).
SECTOR_COLUMNS: int = 14
#: The published figures (DASH section 6), as fractions, in the layout of our results.
PAPER_FIGURES: dict = {
    "dgsm": {"accuracy": {"mean": 0.927, "std": 0.062}, "novelty_auc": 0.81,
             "completion": {"mean": 0.7714, "std": 0.0104}},
    "svm": {"accuracy": {"mean": 0.859, "std": 0.054}},
    "ocsvm": {"novelty_auc": 0.76},
}


# -- protocol pieces ---------------------------------------------------------------------------

def novelty_groups(dataset, novel_codes: Sequence[str] | None = AUTHORS_NOVEL_CODES
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(known, novel) boolean masks (N,) of a place dataset for the novelty evaluation.

    Known: the place's category is a known class. Novel: its code is in ``novel_codes``
    (default the authors' ``MR, LMR, EV, KT, LR``), or, with ``novel_codes=None``, it is any
    labelled place (not ``UN``) of no known class. Places in neither mask are excluded.
    """
    known = np.asarray(dataset.is_known, dtype=bool)
    if novel_codes is None:
        novel = np.asarray(dataset.is_novel, dtype=bool)
    else:
        codes = [str(c) for c in novel_codes]
        novel = np.isin(dataset.codes, codes) & ~known
    return known, novel


def sector_mask(n: int, *, n_angles: int = 56, n_rings: int = 21, width: int = SECTOR_COLUMNS,
                rng: np.random.Generator | int | None = None) -> np.ndarray:
    """(n, n_angles, n_rings) bool masks: per grid, ``width`` consecutive columns (all rings)
    from a random start column, wrapping around (the authors' 90-degree masking rule).

    Examples:
        >>> m = sector_mask(3, rng=0)
        >>> m.shape, m.sum(axis=(1, 2)).tolist(), bool(m.any(axis=2).sum(axis=1).min() == 14)
        ((3, 56, 21), [294, 294, 294], True)
    """
    if int(n) != n or n < 0:
        raise InvalidInputError(f"n must be an integer >= 0, got {n!r}")
    if not (1 <= int(width) <= int(n_angles)):
        raise InvalidInputError(f"width must be in 1..{n_angles} columns, got {width!r}")
    gen = np.random.default_rng(rng)
    starts = gen.integers(0, n_angles, size=int(n))
    cols = (starts[:, None] + np.arange(int(width))[None, :]) % n_angles
    mask = np.zeros((int(n), int(n_angles), int(n_rings)), dtype=bool)
    mask[np.arange(int(n))[:, None], cols, :] = True
    return mask


def completion_ratio(truth, filled, mask, *, count_unknown: bool = True) -> float:
    """Fraction of masked cells whose fill equals the true state.

    Args:
        truth, filled: (N, A, R) cell states (FREE 0, OCCUPIED 1, UNKNOWN 2).
        mask: (N, A, R) bool, the filled cells.
        count_unknown: count masked cells whose truth is UNKNOWN (default, as the paper's
            three-state cells); with False only FREE / OCCUPIED truths are counted.

    Returns:
        The ratio in [0, 1] (NaN when no cell counts).

    Examples:
        >>> import numpy as np
        >>> t = np.array([[[0, 1, 2, 2]]]); f = np.array([[[0, 0, 2, 1]]]); m = np.ones((1, 1, 4), bool)
        >>> completion_ratio(t, f, m), completion_ratio(t, f, m, count_unknown=False)
        (0.5, 0.5)
    """
    t, f, m = np.asarray(truth), np.asarray(filled), np.asarray(mask, dtype=bool)
    if not (t.shape == f.shape == m.shape):
        raise InvalidInputError(f"truth {t.shape}, filled {f.shape} and mask {m.shape} must have one shape")
    counted = m if count_unknown else (m & (t != 2))
    total = int(counted.sum())
    return float((counted & (t == f)).sum() / total) if total else float("nan")


def default_model_factory(**hyper) -> Callable[[], object]:
    """A factory of DGSMs with the given hyper-parameters (defaults: the authors')."""
    def make():
        from dashkb.tbox.dgsm import DGSM

        return DGSM(**hyper)

    return make


def _mean_std(values: Sequence[float]) -> dict:
    v = np.asarray(values, dtype=float)
    ok = v[np.isfinite(v)]
    if ok.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "per_split": v.tolist()}
    return {"mean": float(ok.mean()), "std": float(ok.std()), "per_split": v.tolist()}


def _nanmean_rows(mats: list[np.ndarray]) -> np.ndarray:
    stack = np.stack(mats)
    with np.errstate(invalid="ignore"):
        present = ~np.isnan(stack)
        total = np.where(present, stack, 0.0).sum(axis=0)
        count = present.sum(axis=0)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _rows(mat: np.ndarray) -> list:
    return [[None if not math.isfinite(v) else float(v) for v in row] for row in mat]


def _progress(total: int, desc: str, enabled: bool):
    from dashkb.perception.io import progress_bar

    return progress_bar(total, desc=desc, unit="split", enabled=enabled)


# -- the experiment ----------------------------------------------------------------------------

def evaluate_cold(
    dataset,
    *,
    features: np.ndarray | None = None,
    cold_root: str | os.PathLike | None = None,
    make_model: Callable[[], object] | None = None,
    floors: Sequence[str] = STOCKHOLM_FLOORS,
    novel_codes: Sequence[str] | None = AUTHORS_NOVEL_CODES,
    svm_grid: tuple[Sequence[float], Sequence[float]] | None = None,
    ocsvm_grid: tuple[Sequence[float], Sequence[float]] | None = None,
    svm_class_weight: str | None = "balanced",
    completion_rng: np.random.Generator | int | None = 0,
    figures_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> dict:
    """Run the leave-one-floor-out experiments (see the module docstring).

    Args:
        dataset: a :class:`~dashkb.tbox.dataset.PlaceDataset` (``dashkb dataset cold``).
        features: (N, F) geometric features of its places (row ``i`` = place ``i``); default
            computed with :func:`dashkb.tbox.features.features_from_dataset` from ``cold_root``.
        cold_root: the COLD folder the dataset was built from (for the features).
        make_model: a function returning a new, unfitted estimator with ``fit(grids, labels)``,
            ``predict``, ``score_samples``, ``complete(grids, mask)`` and ``generate(label)``
            (default: the DGSM with the authors' hyper-parameters).
        floors: the floors to split over (default ``4, 5, 6, 7``).
        novel_codes: the novel categories (default the authors'; None = every labelled place
            of no known class); see :func:`novelty_groups`.
        svm_grid, ocsvm_grid: ``(Cs, gammas)`` and ``(nus, gammas)`` of the grid searches on
            the test sets (default the grids of :mod:`dashkb.tbox.baselines`).
        svm_class_weight: the SVM's class weighting (``"balanced"`` or None).
        completion_rng: seed of the masked sectors.
        figures_dir: if given, the figures are written there (:func:`write_figures`).
        progress: a progress bar over the splits (stderr).

    Returns:
        A JSON-able dict, fractions in [0, 1]:

        * ``dgsm.accuracy.{mean,std,per_split}``, ``dgsm.novelty_auc`` (cumulative),
          ``dgsm.novelty_auc_per_split``, ``dgsm.completion.{mean,std,per_split}``,
          ``dgsm.completion.known_cells_only.{mean,std,per_split}``, ``dgsm.hyper_parameters``;
        * ``svm.accuracy.{mean,std,per_split}``, ``svm.params_per_split``;
        * ``ocsvm.novelty_auc`` (cumulative), ``ocsvm.novelty_auc_per_split``,
          ``ocsvm.params_per_split``;
        * ``confusion``: ``{"classes": [...], "dgsm": rows, "svm": rows}``, the mean
          row-normalised confusion matrices (row = true class);
        * ``paper``: the published figures in the same layout; ``protocol``: the floors, the
          known classes, the novel and the excluded codes, the masking rule, how the
          baselines' parameters were chosen; ``counts``; ``splits``: per split the test floor,
          the numbers of places, each model's figures and confusion counts, the seconds taken;
          ``figures`` (paths, when written); ``wall_s``.
    """
    from dashkb.tbox.baselines import (DEFAULT_CS, DEFAULT_GAMMAS, DEFAULT_NUS, DEFAULT_OC_GAMMAS,
                                       OneClassSVMNovelty, SVMBaseline)
    from dashkb.tbox.dataset import PlaceDataset, leave_one_floor_out

    t_start = time.perf_counter()
    if not isinstance(dataset, PlaceDataset):
        raise InvalidInputError(f"evaluate_cold needs a PlaceDataset, got {type(dataset).__name__}")
    if features is None:
        if cold_root is None:
            raise InvalidInputError("evaluate_cold needs the geometric features or the cold_root to compute them")
        from dashkb.tbox.features import features_from_dataset

        _, features = features_from_dataset(dataset, cold_root, progress=progress)
    feats = np.asarray(features, dtype=float)
    if feats.ndim != 2 or feats.shape[0] != len(dataset):
        raise InvalidInputError(f"features must have shape ({len(dataset)}, F), got {feats.shape}")
    make = make_model if make_model is not None else default_model_factory()
    cs, gs = svm_grid if svm_grid is not None else (DEFAULT_CS, DEFAULT_GAMMAS)
    nus, ogs = ocsvm_grid if ocsvm_grid is not None else (DEFAULT_NUS, DEFAULT_OC_GAMMAS)

    labels = dataset.labels
    classes = list(dataset.class_names)
    k = len(classes)
    known, novel = novelty_groups(dataset, novel_codes)
    excluded_codes = sorted(set(dataset.codes[~known & ~novel].tolist()))
    novel_present = sorted(set(dataset.codes[novel].tolist()))
    splits = leave_one_floor_out(dataset, [str(f) for f in floors])
    gen = np.random.default_rng(completion_rng)

    per_split = []
    dgsm_conf, svm_conf = [], []
    pooled = {"dgsm": ([], []), "ocsvm": ([], [])}
    examples = None
    last_model = None
    bar = _progress(len(splits), "leave-one-floor-out", progress)
    try:
        for tr, te, floor in splits:
            t_split = time.perf_counter()
            trk, tek = tr[known[tr]], te[known[te]]
            ten = te[novel[te]]
            if len(np.unique(labels[trk])) < 2 or len(tek) == 0:
                raise InvalidInputError(f"split test floor {floor}: needs known training places of >= 2 classes "
                                        f"and known test places (got {len(trk)} and {len(tek)})")
            entry: dict = {"test_floor": floor, "n_train": int(len(trk)), "n_test_known": int(len(tek)),
                           "n_test_novel": int(len(ten))}
            # DGSM (or the given model)
            bar.set_postfix_str(f"floor {floor}: fit")
            t0 = time.perf_counter()
            model = make().fit(dataset.cells[trk], labels[trk])
            fit_s = time.perf_counter() - t0
            bar.set_postfix_str(f"floor {floor}: classify")
            pred = np.asarray(model.predict(dataset.cells[tek]))
            conf = confusion_matrix(labels[tek], pred.astype(np.int64), k)
            acc = class_accuracy(conf)
            dgsm_conf.append(row_normalise(conf))
            d = {"accuracy": acc, "confusion_counts": conf.tolist(), "fit_s": fit_s}
            if len(ten):
                s_known = np.asarray(model.score_samples(dataset.cells[tek]), dtype=float)
                s_novel = np.asarray(model.score_samples(dataset.cells[ten]), dtype=float)
                sc = np.r_[s_known, s_novel]
                pos = np.r_[np.ones(len(tek), bool), np.zeros(len(ten), bool)]
                d["novelty_auc"] = roc_auc(sc, pos)
                pooled["dgsm"][0].append(sc)
                pooled["dgsm"][1].append(pos)
            else:
                d["novelty_auc"] = None
            bar.set_postfix_str(f"floor {floor}: complete")
            mask = sector_mask(len(tek), n_angles=dataset.cells.shape[1], n_rings=dataset.cells.shape[2], rng=gen)
            truth = dataset.cells[tek]
            filled = np.asarray(model.complete(truth, mask))
            d["completion"] = completion_ratio(truth, filled, mask)
            d["completion_known_cells_only"] = completion_ratio(truth, filled, mask, count_unknown=False)
            entry["dgsm"] = d
            # example completions: one test place per class, from the last split
            ex_idx = []
            for c in range(k):
                hits = np.flatnonzero(labels[tek] == c)
                if hits.size:
                    ex_idx.append(int(gen.choice(hits)))
            examples = {"truth": truth[ex_idx], "mask": mask[ex_idx], "filled": filled[ex_idx],
                        "labels": labels[tek][ex_idx], "floor": floor}
            last_model = model
            # SVM on the geometric features, (C, gamma) chosen on the test floor
            bar.set_postfix_str(f"floor {floor}: SVM")
            svm = SVMBaseline(class_weight=svm_class_weight)
            r = svm.fit_grid_search_on_test(feats[trk], labels[trk], feats[tek], labels[tek], Cs=cs, gammas=gs)
            spred = svm.predict(feats[tek])
            sconf = confusion_matrix(labels[tek], spred.astype(np.int64), k)
            svm_conf.append(row_normalise(sconf))
            entry["svm"] = {"accuracy": r.score, "params": r.params, "confusion_counts": sconf.tolist()}
            # one-class SVM, (nu, gamma) chosen on the test floor
            if len(ten):
                bar.set_postfix_str(f"floor {floor}: one-class SVM")
                oc = OneClassSVMNovelty()
                idx = np.r_[tek, ten]
                pos = np.r_[np.ones(len(tek), bool), np.zeros(len(ten), bool)]
                ro = oc.fit_grid_search_on_test(feats[trk], feats[idx], pos, nus=nus, gammas=ogs)
                pooled["ocsvm"][0].append(oc.score_samples(feats[idx]))
                pooled["ocsvm"][1].append(pos)
                entry["ocsvm"] = {"novelty_auc": ro.score, "params": ro.params}
            else:
                entry["ocsvm"] = {"novelty_auc": None, "params": None}
            entry["seconds"] = time.perf_counter() - t_split
            per_split.append(entry)
            bar.update(1)
    finally:
        bar.close()

    def cumulative(name: str):
        s, y = pooled[name]
        if not s:
            return None, None
        s, y = np.concatenate(s), np.concatenate(y)
        return roc_auc(s, y), roc_curve(s, y)

    dgsm_auc, dgsm_roc = cumulative("dgsm")
    oc_auc, oc_roc = cumulative("ocsvm")
    hyper = last_model.get_params() if hasattr(last_model, "get_params") else {}
    result = {
        "dgsm": {
            "accuracy": _mean_std([e["dgsm"]["accuracy"] for e in per_split]),
            "novelty_auc": dgsm_auc,
            "novelty_auc_per_split": [e["dgsm"]["novelty_auc"] for e in per_split],
            "completion": {
                **_mean_std([e["dgsm"]["completion"] for e in per_split]),
                "known_cells_only": _mean_std([e["dgsm"]["completion_known_cells_only"] for e in per_split]),
            },
            "model": type(last_model).__name__,
            "hyper_parameters": {key: (list(v) if isinstance(v, tuple) else v) for key, v in hyper.items()},
        },
        "svm": {
            "accuracy": _mean_std([e["svm"]["accuracy"] for e in per_split]),
            "params_per_split": [e["svm"]["params"] for e in per_split],
            "class_weight": svm_class_weight,
        },
        "ocsvm": {
            "novelty_auc": oc_auc,
            "novelty_auc_per_split": [e["ocsvm"]["novelty_auc"] for e in per_split],
            "params_per_split": [e["ocsvm"]["params"] for e in per_split],
        },
        "confusion": {"classes": classes, "dgsm": _rows(_nanmean_rows(dgsm_conf)),
                      "svm": _rows(_nanmean_rows(svm_conf))},
        "paper": copy.deepcopy(PAPER_FIGURES),
        "protocol": {
            "floors": [str(f) for f in floors],
            "known_classes": classes,
            "novel_codes": list(novel_codes) if novel_codes is not None else None,
            "novel_codes_present": novel_present,
            "excluded_codes": excluded_codes,
            "completion": {"columns": SECTOR_COLUMNS, "rings": "all", "start": "uniform random column",
                           "count_unknown_truth": True},
            "accuracy": "mean of the diagonal of the row-normalised confusion matrix; std over splits (ddof 0)",
            "novelty_auc": "cumulative ROC over all splits' scores (known test places positive, novel negative)",
            "baseline_selection": "SVM (C, gamma) and one-class SVM (nu, gamma) chosen on each test split, "
                                  "as the paper did for its SVM",
            "svm_grid": {"C": [float(c) for c in cs], "gamma_times_n_features": [float(g) for g in gs]},
            "ocsvm_grid": {"nu": [float(v) for v in nus], "gamma_times_n_features": [float(g) for g in ogs]},
        },
        "counts": {"places": len(dataset), "known": int(known.sum()), "novel": int(novel.sum()),
                   "excluded": int((~known & ~novel).sum()), "features": int(feats.shape[1])},
        "splits": per_split,
    }
    if figures_dir is not None:
        name = type(last_model).__name__
        result["figures"] = write_figures(
            figures_dir, classes=classes, confusion=_nanmean_rows(dgsm_conf),
            svm_confusion=_nanmean_rows(svm_conf),
            rocs={name: (dgsm_roc, dgsm_auc), "one-class SVM": (oc_roc, oc_auc)},
            model=last_model, examples=examples, ring_edges=dataset.ring_edges, model_name=name)
    result["wall_s"] = time.perf_counter() - t_start
    return result


def evaluate_model(model, dataset, *, model_classes: Sequence[str] | None = None,
                   novel_codes: Sequence[str] | None = None) -> dict:
    """Accuracy, confusion and novelty AUC of a trained model on any place dataset.

    Places of a category the model does not know count as novel: with ``novel_codes=None``
    (the default) every labelled place (not ``UN``) that is not of one of the model's classes;
    else only the places with those codes. Unlabelled places are left out.

    Args:
        model: a fitted estimator (``predict``, ``score_samples``, ``classes_`` = its labels,
            indices into ``model_classes``).
        dataset: the places.
        model_classes: the class keys of the model's labels (default the dataset's
            ``class_names``, i.e. the ontology's order).
        novel_codes: see above.

    Returns:
        ``{"accuracy", "confusion": {"classes", "matrix" (row-normalised), "counts"},
        "novelty_auc", "counts": {"known", "novel", "excluded"}, "per_class_recall"}``
        (``novelty_auc`` is None without novel places; ``accuracy`` None without known ones).
    """
    names = list(model_classes) if model_classes is not None else list(dataset.class_names)
    model_labels = [int(c) for c in np.asarray(model.classes_).tolist()]
    bad = [c for c in model_labels if not 0 <= c < len(names)]
    if bad:
        raise InvalidInputError(f"model labels {bad} have no class name (class names: {names})")
    known_names = [names[c] for c in model_labels]
    known = np.isin(dataset.classes, known_names)
    if novel_codes is None:
        novel = ~known & ~np.asarray(dataset.is_unlabelled, dtype=bool)
    else:
        novel = ~known & np.isin(dataset.codes, [str(c) for c in novel_codes])
    k = len(names)
    out: dict = {"counts": {"known": int(known.sum()), "novel": int(novel.sum()),
                            "excluded": int((~known & ~novel).sum())}}
    idx = np.flatnonzero(known)
    lookup = {n: i for i, n in enumerate(names)}
    if idx.size:
        truth = np.array([lookup[c] for c in dataset.classes[idx].tolist()], dtype=np.int64)
        pred = np.asarray(model.predict(dataset.cells[idx])).astype(np.int64)
        conf = confusion_matrix(truth, pred, k)
        rn = row_normalise(conf)
        out["accuracy"] = class_accuracy(conf)
        out["per_class_recall"] = {names[i]: (None if math.isnan(rn[i, i]) else float(rn[i, i])) for i in range(k)}
        out["confusion"] = {"classes": names, "matrix": _rows(rn), "counts": conf.tolist()}
    else:
        out["accuracy"] = None
        out["per_class_recall"] = {}
        out["confusion"] = {"classes": names, "matrix": None, "counts": None}
    nidx = np.flatnonzero(novel)
    if idx.size and nidx.size:
        sc = np.r_[np.asarray(model.score_samples(dataset.cells[idx]), float),
                   np.asarray(model.score_samples(dataset.cells[nidx]), float)]
        out["novelty_auc"] = roc_auc(sc, np.r_[np.ones(idx.size, bool), np.zeros(nidx.size, bool)])
    else:
        out["novelty_auc"] = None
    return out


# -- figures -------------------------------------------------------------------------------------

def _pretty(name: str) -> str:
    return name.replace("_", " ")


def _polar(cells: np.ndarray, edges: np.ndarray):
    from dashkb.perception.polar import PolarGrid

    return PolarGrid(np.ascontiguousarray(cells, dtype=np.uint8), edges)


def _outline_sector(ax, grid, mask: np.ndarray) -> None:
    """Draw the outline of the masked columns of a polar grid (red) on a polar axes."""
    cols = np.flatnonzero(mask.any(axis=1))
    if cols.size == 0 or cols.size == grid.n_angles:
        return
    # the first masked column: the one whose predecessor is not masked (the sector may wrap)
    first = int(next(c for c in cols if (c - 1) % grid.n_angles not in set(cols.tolist())))
    step = grid.angle_step
    t0 = grid.heading + step * (first - 0.5)
    t1 = t0 + step * cols.size
    r0, r1 = float(grid.ring_edges[0]), float(grid.ring_edges[-1])
    arc = np.linspace(t0, t1, 50)
    style = {"color": "#d62728", "lw": 1.2}
    ax.plot([t0, t0], [r0, r1], **style)
    ax.plot([t1, t1], [r0, r1], **style)
    ax.plot(arc, np.full_like(arc, r1 * 0.995), **style)
    ax.plot(arc, np.full_like(arc, r0), **style)


def write_figures(out_dir: str | os.PathLike, *, classes: Sequence[str], confusion: np.ndarray,
                  svm_confusion: np.ndarray | None = None, rocs: dict | None = None, model=None,
                  examples: dict | None = None, ring_edges: np.ndarray | None = None,
                  model_name: str = "DGSM") -> dict:
    """Write the experiment's figures as PNGs (matplotlib, Agg) and return their paths.

    * ``confusion.png``: the mean row-normalised confusion matrix of the DGSM (the paper's
      Fig. 6a), beside the SVM's when given;
    * ``roc.png``: the cumulative novelty ROC curves (Fig. 6b), ``rocs`` = ``{name: ((fpr, tpr,
      thresholds), auc)}``;
    * ``prototypes.png``: ``model.generate(c)`` for each class, drawn as polar grids (Fig. 7);
    * ``completions.png``: example test grids, their masked sector and the MPE fill (Fig. 8).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from dashkb.perception.io import atomic_write
    from dashkb.perception.place_figure import draw_polar
    from dashkb.perception.polar import ring_edges as default_edges

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    edges = default_edges() if ring_edges is None else np.asarray(ring_edges)
    names = [_pretty(c) for c in classes]
    paths: dict[str, str] = {}

    def save(fig, name: str) -> None:
        p = out / name
        atomic_write(p, lambda f: fig.savefig(f, format="png", dpi=130))
        plt.close(fig)
        paths[name.rsplit(".", 1)[0]] = str(p)

    mats = [(model_name, confusion)] + ([("SVM", svm_confusion)] if svm_confusion is not None else [])
    fig, axes = plt.subplots(1, len(mats), figsize=(4.6 * len(mats), 4.2), layout="constrained", squeeze=False)
    for ax, (title, mat) in zip(axes[0], mats):
        m = np.asarray(mat, dtype=float)
        ax.imshow(np.nan_to_num(m), cmap="Blues", vmin=0.0, vmax=1.0)
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                v = m[i, j]
                ax.text(j, i, "-" if not np.isfinite(v) else f"{100 * v:.1f}", ha="center", va="center",
                        fontsize=8, color="white" if np.isfinite(v) and v > 0.6 else "black")
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{title}: mean normalised confusion [%]", fontsize=9)
    save(fig, "confusion.png")

    if rocs:
        fig, ax = plt.subplots(figsize=(4.4, 4.2), layout="constrained")
        for name, (curve, auc) in rocs.items():
            if curve is None:
                continue
            fpr, tpr, _ = curve
            ax.plot(fpr, tpr, lw=1.4, label=f"{name} (AUC {auc:.3f})")
        ax.plot([0, 1], [0, 1], ls="--", lw=0.8, color="#888888")
        ax.set_xlabel("false positive rate (novel taken as known)")
        ax.set_ylabel("true positive rate (known taken as known)")
        ax.set_title("novelty detection, cumulative over splits", fontsize=9)
        ax.legend(fontsize=8, loc="lower right")
        save(fig, "roc.png")

    if model is not None and hasattr(model, "generate"):
        labels = [int(c) for c in np.asarray(model.classes_).tolist()]
        fig = plt.figure(figsize=(3.0 * len(labels), 3.3), layout="constrained")
        for i, c in enumerate(labels):
            ax = fig.add_subplot(1, len(labels), i + 1, projection="polar")
            draw_polar(ax, _polar(model.generate(c), edges))
            ax.set_title(names[c] if 0 <= c < len(names) else str(c), fontsize=9)
        fig.suptitle("prototypical polar grids (MPE given the class)", fontsize=9)
        save(fig, "prototypes.png")

    if examples is not None and len(examples["truth"]):
        from dashkb.perception.maps import UNKNOWN

        n = len(examples["truth"])
        fig = plt.figure(figsize=(8.4, 2.9 * n), layout="constrained")
        for i in range(n):
            truth, mask, filled = examples["truth"][i], examples["mask"][i], examples["filled"][i]
            masked = np.where(mask, np.uint8(UNKNOWN), truth)
            ok = (filled == truth)[mask].mean() if mask.any() else float("nan")
            c = int(examples["labels"][i])
            for j, (cells, title) in enumerate(((truth, "true"), (masked, "90-degree sector removed"),
                                                (filled, f"completed ({100 * ok:.0f} % right)"))):
                ax = fig.add_subplot(n, 3, 3 * i + j + 1, projection="polar")
                grid = _polar(cells, edges)
                draw_polar(ax, grid)
                if j > 0:
                    _outline_sector(ax, grid, mask)
                ax.set_title(f"{names[c] if 0 <= c < len(names) else c}: {title}", fontsize=8)
        fig.suptitle(f"completions of test places (test floor {examples['floor']})", fontsize=9)
        save(fig, "completions.png")
    return paths


# -- a text table ------------------------------------------------------------------------------

def format_table(result: dict) -> str:
    """The headline figures of :func:`evaluate_cold` beside the paper's, as a text table."""
    paper = PAPER_FIGURES

    def pct(ms: dict | None) -> str:
        if not ms or ms.get("mean") is None or not math.isfinite(ms["mean"]):
            return "-"
        return f"{100 * ms['mean']:.1f} +- {100 * ms['std']:.1f} %"

    def num(v) -> str:
        return "-" if v is None else f"{v:.3f}"

    rows = [
        ("DGSM class accuracy", pct(result["dgsm"]["accuracy"]), pct(paper["dgsm"]["accuracy"])),
        ("SVM class accuracy (params on test)", pct(result["svm"]["accuracy"]), pct(paper["svm"]["accuracy"])),
        ("DGSM novelty AUC", num(result["dgsm"]["novelty_auc"]), num(paper["dgsm"]["novelty_auc"])),
        ("one-class SVM novelty AUC (params on test)", num(result["ocsvm"]["novelty_auc"]),
         num(paper["ocsvm"]["novelty_auc"])),
        ("DGSM completion of a 90-degree sector", pct(result["dgsm"]["completion"]),
         f"{100 * paper['dgsm']['completion']['mean']:.2f} +- {100 * paper['dgsm']['completion']['std']:.2f} %"),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"{'figure':<{w}}  {'measured':>18}  {'paper':>18}", "-" * (w + 40)]
    lines += [f"{a:<{w}}  {b:>18}  {c:>18}" for a, b, c in rows]
    splits = result.get("splits", [])
    if splits:
        lines.append("")
        lines.append(f"{'test floor':<11}{'DGSM acc':>10}{'SVM acc':>10}{'DGSM AUC':>10}{'OCSVM AUC':>11}"
                     f"{'completion':>12}{'seconds':>9}")
        for e in splits:
            lines.append(f"{e['test_floor']:<11}{100 * e['dgsm']['accuracy']:>9.1f}%{100 * e['svm']['accuracy']:>9.1f}%"
                         f"{num(e['dgsm']['novelty_auc']):>10}{num(e['ocsvm']['novelty_auc']):>11}"
                         f"{100 * e['dgsm']['completion']:>11.1f}%{e['seconds']:>9.1f}")
    return "\n".join(lines)
