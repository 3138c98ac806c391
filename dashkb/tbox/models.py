"""Default trained DGSMs: the models ``dashkb build`` and ``dashkb demo`` use without ``--model``.

:func:`default_model` returns a fitted :class:`~dashkb.tbox.dgsm.DGSM` and a JSON-able info
dict for a world name, trained on known-class places only (as the paper: the novel categories
must stay unseen). **The default rule** (:func:`default_training`) depends on the world's name
only, never on which folders exist:

* ``generated[:SEED]`` and ``tiny:NAME`` (simulated floors): the **generated-floor model**
  (``dgsm-generated``: generated office floors, shipped);
* ``cold:<building>-N`` (e.g. ``cold:stockholm-5``): the **COLD model without that floor**
  (``dgsm-cold-stockholm-without-5``: the other floors, the paper's leave-one-floor-out
  protocol, so the robot is never on a floor the model was trained on; trained on first use
  from the COLD data, which the world needs anyway, and cached);
* everything else (a ``map.yaml`` of a real building, a log or bag: ``world_name=None``): the
  **COLD-Stockholm model** (``dgsm-cold-stockholm``: all four floors of COLD-Stockholm, real
  laser maps, shipped), loaded without the COLD data.

``training="generated"`` or ``"cold"`` overrides the rule (``"cold"`` on a ``cold:`` world still
leaves its floor out). Every info names the model: ``name`` and ``source`` (``shipped``,
``cache`` or ``trained``), ``path``, ``description``.

**Generated training worlds** are the floors of seeds :data:`GENERATED_TRAINING_SEEDS`
(100..107), never the demo's seeds 0..9 (:data:`DEMO_SEEDS`), so a demo or test on
``generated:0``..``generated:9`` runs on floors the model has not seen. Their places come from
:func:`~dashkb.tbox.dataset.build_world_place_dataset` (a 0.8 m lattice over free space plus
every doorway centre, polar grids by the COLD recipe).

**Labels.** The DGSM is fitted on integer labels, the index of each class in
:func:`~dashkb.tbox.ontology.known_classes` (``corridor, doorway, small_office,
large_office``), so ``model.classes_`` holds integers; ``info["class_names"]`` maps them to
the class keys, and :class:`ClassKeyModel` wraps a model so that ``classes_`` are the keys (what
:class:`~dashkb.abox.semantic.SemanticLayer` matches its columns by).

**Novelty threshold.** :func:`~dashkb.tbox.novelty.novelty_threshold_from_training` (the
semantic layer's rule, a 5 % quantile of known-class log-likelihoods) applied to the
log-likelihoods of the *training* places; it is stored as ``info["novelty_threshold"]``. No
novel place is used to choose it. Training places score higher than unseen known places, so
on new floors about twice the 5 % of known places fall below it (measured with
``benchmarks/train_default_model.py``: 11.1 % of the known places of COLD floor 7 for a model of
floors 4-6, 10.6 % of the known places of generated floors 0-4 for the generated-world model).

**Cache.** A trained model is stored under the cache folder (``cache_dir``, else
``$DASHKB_CACHE``, else ``$XDG_CACHE_HOME/dashkb``, else ``~/.cache/dashkb``) as
``models/dgsm-<key>.dgsm`` (:meth:`DGSM.save`, written to a temporary file and renamed) and
``models/dgsm-<key>.json`` (the info, with the model file's SHA-256), where ``<key>`` hashes
the training data's identity (for COLD: the SHA-256 of the building's groundtruth and topomap
files and the floors; for generated floors: the SHA-256 of the worlds' maps and room polygons
and the lattice parameters), the place recipe version :data:`RECIPE_VERSION`, the
hyper-parameters, the novelty quantile, and the dashkb and DGSM file format versions (see
:func:`model_key`). A second call with the same inputs loads the entry instead of training. An
entry that fails to load (truncated, a changed byte, a missing or mismatched info file) is
reported with a warning and retrained. The COLD place dataset (a minute to build) is cached
the same way under ``datasets/``.

**The shipped models.** ``dashkb/tbox/data/dgsm-generated.dgsm`` and
``dashkb/tbox/data/dgsm-cold-stockholm.dgsm`` (each + ``.json``, about 1.2 MB each) are the
default models of their kind with the default hyper-parameters, trained by this module's own
code (``python -m dashkb.tbox.models --train-shipped generated|cold``, written with
:func:`save_entry`). When a request's key equals a shipped model's key (same training data,
recipe, hyper-parameters and versions), it is loaded instead of training, so neither
``dashkb demo`` nor ``dashkb build --log`` trains on a fresh machine; when the data or code
change, the keys differ and the model is retrained (with a warning to re-ship it). Without the
COLD data the COLD model's data part of the key cannot be checked; its ``code_key`` (the key
without the data's digest) still is. ``tests/tbox/test_models.py`` fails while a shipped model
is stale.

**Cost** (the DGSM's default recipe, at most 30 hard-EM epochs; process CPU time on 2 shared
cores, ``benchmarks/train_default_model.py``): the leave-one-floor-out COLD model (2,069 places
of three floors) 90 s, the generated-world model (2,120 known places of 8 floors) 60 s plus
about 40 s to make its places; the authors' recipe (``DGSM.PAPER_RECIPE``, 100 epochs) takes
about 4 and 5 minutes. Loading a cached or shipped model takes seconds (its structure is
regenerated from its seed). Hence the shipped models. The shipped COLD-Stockholm model (2,693
known places of four floors) took 208 s of wall time to fit on the shared machine.

**Adaptation** (:func:`~dashkb.tbox.adaptation.adapt_model`, ``dashkb train --init MODEL --rooms ...``): a trained
model fine-tuned on a few labelled rooms of a new building, from its weights
(:meth:`DGSM.adapt <dashkb.tbox.dgsm.DGSM.adapt>`); ``benchmarks/adaptation.py`` measures it.

Examples:
    >>> spec = training_spec("generated:3", training="generated", generated_seeds=(100,))
    >>> spec.kind, spec.trained_on["seeds"]
    ('generated', [100])
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError, WorldNotFoundError
from dashkb.tbox.model_entries import (CACHE_FORMAT, CACHE_VERSION, ClassKeyModel, copy_model, entry_paths,
                                       load_entry, load_trained, save_entry)
from dashkb.tbox.novelty import novelty_threshold_from_training

__all__ = [
    "GENERATED_TRAINING_SEEDS",
    "DEMO_SEEDS",
    "DEFAULT_HYPER",
    "NOVELTY_QUANTILE",
    "RECIPE_VERSION",
    "CACHE_FORMAT",
    "CACHE_VERSION",
    "TrainingSpec",
    "ClassKeyModel",
    "default_cache_dir",
    "training_spec",
    "model_key",
    "training_dataset",
    "train_model",
    "save_entry",
    "load_entry",
    "default_model",
    "default_training",
    "model_name",
    "code_key",
    "shipped_model_path",
    "train_shipped",
    "load_trained",
    "copy_model",
    "main",
]

_log = logging.getLogger(__name__)

#: Seeds of the generated floors the default generated-world model is trained on.
GENERATED_TRAINING_SEEDS: tuple[int, ...] = tuple(range(100, 108))
#: Seeds the demo and the tests run on; never used for training.
DEMO_SEEDS: range = range(0, 10)
#: Hyper-parameters of the default model on top of the DGSM's defaults (its recommended
#: recipe; ``DGSM.PAPER_RECIPE`` is the authors'): only the seed is fixed, so training is
#: reproducible.
DEFAULT_HYPER: dict = {"random_state": 0}
#: The novelty threshold's quantile of the training log-likelihoods (the semantic layer's default).
NOVELTY_QUANTILE: float = 0.05
#: Version of the place recipe (lattice, polar grids, visibility, labels). Bump it when the
#: code that makes training places changes its output: cache keys change with it.
RECIPE_VERSION: int = 1

_TRAININGS = ("auto", "cold", "generated")
_SHIPPED_KINDS = ("generated", "cold")
_DEFAULT_BUILDING = "Stockholm"


# -- specification of the training data ------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TrainingSpec:
    """What a default model is trained on (cheap to make: no places are computed).

    Attributes:
        kind: ``"cold"`` or ``"generated"``.
        trained_on: JSON-able description and identity of the data (the cache key hashes it):
            for COLD ``building``, ``floors`` (the training floors), ``held_out`` (the world's
            floor or None), ``data`` (the folder), ``source_sha256``; for generated floors
            ``seeds``, ``spacing`` [m], ``clearance`` [m], ``resolution`` [m/cell],
            ``worlds_sha256``.
        cold_root: the COLD folder (``<data>/cold-graphspn``) for kind ``"cold"``.
        worlds: the generated worlds for kind ``"generated"``.
    """

    kind: str
    trained_on: dict
    cold_root: Path | None = None
    worlds: tuple = field(default=(), repr=False)

    def describe(self) -> str:
        """One line: what the model is trained on."""
        t = self.trained_on
        if self.kind == "cold":
            return f"COLD-{t['building']} floors {', '.join(t['floors'])} (known classes)"
        return f"generated floors, seeds {', '.join(map(str, t['seeds']))} (known classes)"


def default_cache_dir() -> Path:
    """The cache folder: ``$DASHKB_CACHE``, else ``$XDG_CACHE_HOME/dashkb``, else ``~/.cache/dashkb``."""
    env = os.environ.get("DASHKB_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "dashkb"
    return Path.home() / ".cache" / "dashkb"


def _sha256_files(folders: list[Path]) -> str:
    """SHA-256 over every file under the folders: relative path, size and bytes, sorted."""
    h = hashlib.sha256()
    for folder in folders:
        for p in sorted(q for q in folder.rglob("*") if q.is_file()):
            rel = f"{folder.name}/{p.relative_to(folder).as_posix()}"
            data = p.read_bytes()
            h.update(f"{rel}\0{len(data)}\0".encode())
            h.update(data)
    return h.hexdigest()


def _sha256_worlds(worlds) -> str:
    """SHA-256 of worlds' names, maps (cells, resolution, origin), room polygons and doorways."""
    h = hashlib.sha256()
    for w in worlds:
        m = w.map
        h.update(f"{w.name}\0{m.cells.shape}\0{m.resolution!r}\0{tuple(map(float, m.origin))!r}\0".encode())
        h.update(np.ascontiguousarray(m.cells).tobytes())
        for r in w.rooms:
            h.update(f"{r.id}\0{r.code}\0".encode())
            h.update(np.ascontiguousarray(r.polygon, dtype=np.float64).tobytes())
        doors = w.meta.get("doorways") or []
        h.update(json.dumps([list(map(float, d["centre"])) for d in doors]).encode())
    return h.hexdigest()


def _cold_world(world_name: str) -> tuple[str, str] | None:
    """(building, floor) of a ``cold:<building>-<floor>`` name, else None."""
    if not isinstance(world_name, str) or not world_name.startswith("cold:"):
        return None
    building, _, floor = world_name.partition(":")[2].rpartition("-")
    if not building or not floor:
        raise WorldNotFoundError(f"world {world_name!r}: expected cold:<building>-<floor>, e.g. cold:stockholm-5")
    return building, floor


def _cold_spec(cold_root: Path, building: str, held_out: str | None) -> TrainingSpec:
    from dashkb.tbox.dataset import cold_floor_dirs

    bdir, floors = cold_floor_dirs(cold_root, building)
    if held_out is not None:
        hits = [f for f in floors if f.lower() == str(held_out).lower()]
        if not hits:
            raise WorldNotFoundError(f"COLD building {bdir.name} has no floor {held_out!r}; floors: "
                                     f"{', '.join(floors)}")
        held_out = hits[0]
    train = [f for f in floors if f != held_out]
    if not train:
        raise DataNotFoundError(f"COLD building {bdir.name}: no floor is left to train on")
    topo = cold_root / "topomaps" / bdir.name
    if not topo.is_dir():
        raise DataNotFoundError(f"no COLD topological maps folder {topo}")
    return TrainingSpec("cold", {
        "kind": "cold", "building": bdir.name, "floors": train, "held_out": held_out,
        "data": str(cold_root), "source_sha256": _sha256_files([bdir, topo]),
    }, cold_root=cold_root)


def default_training(world_name: str | None) -> str:
    """The default rule (module docstring): ``"generated"`` for ``generated[:SEED]`` and
    ``tiny:NAME`` worlds, ``"cold"`` for everything else (``cold:`` worlds leave their floor
    out).

    Examples:
        >>> [default_training(w) for w in ("generated:3", "tiny:office_corridor", "cold:stockholm-5",
        ...                                "my/map.yaml", None)]
        ['generated', 'generated', 'cold', 'cold', 'cold']
    """
    if isinstance(world_name, str) and (world_name == "generated" or world_name.startswith(("generated:", "tiny:"))):
        return "generated"
    return "cold"


def training_spec(world_name: str | None = None, *, training: str = "auto", data_dir=None,
                  generated_seeds=None, spacing: float = 0.8, clearance: float = 0.25) -> TrainingSpec:
    """Which data the default model for a world is trained on (see the module docstring).

    Args:
        world_name: the world the model is for (None: no particular world).
        training: ``"auto"``, ``"cold"`` or ``"generated"``.
        data_dir: the shared data folder (default :func:`~dashkb.perception.io.default_data_dir`);
            COLD is read from ``<data_dir>/cold-graphspn``.
        generated_seeds: seeds of the generated training floors (default
            :data:`GENERATED_TRAINING_SEEDS`); must avoid :data:`DEMO_SEEDS`.
        spacing, clearance: the place lattice of generated floors [m]
            (:func:`~dashkb.tbox.dataset.build_world_place_dataset`).

    Raises:
        InvalidInputError: an unknown ``training``, or a demo seed among the training seeds.
        DataNotFoundError: COLD training was required (a ``cold:`` world or ``training="cold"``)
            and the data is absent.
        WorldNotFoundError: the COLD world's floor does not exist.
    """
    from dashkb.perception.io import default_data_dir

    if training not in _TRAININGS:
        raise InvalidInputError(f"training must be one of {_TRAININGS}, got {training!r}")
    if world_name is not None and (not isinstance(world_name, str) or not world_name):
        raise InvalidInputError(f"world_name must be a non-empty string or None, got {world_name!r}")
    root = (Path(data_dir) if data_dir is not None else default_data_dir()) / "cold-graphspn"
    kind = default_training(world_name) if training == "auto" else training
    cold = _cold_world(world_name) if world_name is not None else None
    if cold is not None and kind == "cold":
        building, floor = cold
        if not (root / "groundtruth").is_dir():
            raise DataNotFoundError(f"world {world_name!r} needs the COLD data in {root} (absent)")
        return _cold_spec(root, building, floor)
    if kind == "cold":
        if not (root / "groundtruth").is_dir():
            raise DataNotFoundError(f"the COLD model's training data {root} is absent (the shipped COLD model "
                                    "is used without it: see dashkb.tbox.models.default_model)")
        return _cold_spec(root, _DEFAULT_BUILDING, None)

    from dashkb.perception.generated import generated_office_floor

    seeds = list(GENERATED_TRAINING_SEEDS if generated_seeds is None else generated_seeds)
    if not seeds or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
        raise InvalidInputError(f"generated_seeds must be non-negative integers, got {seeds!r}")
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise InvalidInputError(f"generated_seeds repeat: {seeds}")
    clash = sorted(set(seeds) & set(DEMO_SEEDS))
    if clash:
        raise InvalidInputError(f"generated_seeds {clash} are demo seeds ({DEMO_SEEDS.start}..{DEMO_SEEDS.stop - 1}): "
                                "the default model must not be trained on the floors it is shown on")
    worlds = tuple(generated_office_floor(s) for s in seeds)
    return TrainingSpec("generated", {
        "kind": "generated", "seeds": seeds, "spacing": float(spacing), "clearance": float(clearance),
        "resolution": float(worlds[0].map.resolution), "worlds_sha256": _sha256_worlds(worlds),
    }, worlds=worlds)


def _hyper(hyper: dict | None) -> dict:
    """The full hyper-parameters (the DGSM's defaults, :data:`DEFAULT_HYPER`, then ``hyper``),
    JSON-able, without ``progress``."""
    from dashkb.tbox.dgsm import DGSM

    merged = {**DEFAULT_HYPER, **(hyper or {})}
    merged.pop("progress", None)
    try:
        params = DGSM(**merged).get_params()
    except TypeError as exc:
        raise InvalidInputError(f"hyper holds an unknown DGSM hyper-parameter: {exc}") from None
    params.pop("progress", None)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}


def _versions() -> dict:
    import dashkb
    from dashkb.tbox import model_file

    return {"dashkb": dashkb.__version__, "dgsm_format": [model_file.FORMAT_NAME, model_file.FORMAT_VERSION],
            "recipe": RECIPE_VERSION, "cache": [CACHE_FORMAT, CACHE_VERSION]}


def _code_ident(trained_on: dict) -> dict:
    """The training data's identity without the data's digests and folder: what the code decides."""
    return {k: v for k, v in trained_on.items() if k not in ("data", "source_sha256", "worlds_sha256")}


def code_key(trained_on: dict, hyper: dict | None = None, *, novelty_quantile: float = NOVELTY_QUANTILE) -> str:
    """The part of a model's key the code decides (the training data's description without its
    digests, the hyper-parameters, the novelty quantile, :func:`_versions`): a shipped model
    whose recorded ``code_key`` differs is stale even where its data cannot be read."""
    text = json.dumps({"data": _code_ident(trained_on), "hyper": _hyper(hyper),
                       "novelty_quantile": float(novelty_quantile), "versions": _versions()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def model_name(trained_on: dict) -> str:
    """The model's name: ``dgsm-generated`` (the default seeds; else with the seeds),
    ``dgsm-cold-<building>`` (all floors) or ``dgsm-cold-<building>-without-<floor>``."""
    if trained_on.get("kind") == "cold":
        base = f"dgsm-cold-{str(trained_on['building']).lower()}"
        return base if trained_on.get("held_out") is None else f"{base}-without-{trained_on['held_out']}"
    seeds = list(trained_on.get("seeds", []))
    return "dgsm-generated" if seeds == list(GENERATED_TRAINING_SEEDS) else \
        "dgsm-generated-" + "-".join(map(str, seeds))


def model_key(spec: TrainingSpec, hyper: dict | None = None, *, novelty_quantile: float = NOVELTY_QUANTILE) -> str:
    """The cache key of a model: the first 24 hex digits of the SHA-256 of the JSON of the
    training data's identity (``spec.trained_on`` without the data folder's path), the full
    hyper-parameters, the novelty quantile and :func:`_versions`."""
    ident = {k: v for k, v in spec.trained_on.items() if k != "data"}
    text = json.dumps({"data": ident, "hyper": _hyper(hyper), "novelty_quantile": float(novelty_quantile),
                       "versions": _versions()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# -- training data and training ---------------------------------------------------------------------

def _cold_dataset(spec: TrainingSpec, cache_dir: Path | None, progress: bool):
    from dashkb.tbox.dataset import build_cold_place_dataset
    from dashkb.tbox.dataset_file import load_dataset, save_dataset

    t = spec.trained_on
    path = None
    if cache_dir is not None:
        path = cache_dir / "datasets" / f"cold-{t['building'].lower()}-{t['source_sha256'][:16]}-r{RECIPE_VERSION}.npz"
        if path.is_file():
            try:
                return load_dataset(path)
            except (FileFormatError, DataNotFoundError, OSError) as exc:
                warnings.warn(f"cached COLD place dataset {path} is unreadable ({exc}); rebuilding it",
                              stacklevel=3)
    ds = build_cold_place_dataset(spec.cold_root, t["building"], progress=progress)
    if path is not None:
        save_dataset(ds, path)
    return ds


def training_dataset(spec: TrainingSpec, *, cache_dir=None, progress: bool = False):
    """The places a spec trains on: ``(dataset, rows)``, ``rows`` the int64 indices of the
    known-class places of the training floors (generated: of every world).

    The COLD dataset is read from (or built into) ``<cache_dir>/datasets/`` when ``cache_dir``
    is given; generated places are built afresh (seconds per floor).
    """
    from dashkb.tbox.map_dataset import build_world_place_dataset

    if spec.kind == "cold":
        ds = _cold_dataset(spec, None if cache_dir is None else Path(cache_dir), progress)
        rows = np.flatnonzero(np.isin(ds.floors, spec.trained_on["floors"]) & ds.is_known)
    else:
        t = spec.trained_on
        ds = build_world_place_dataset(spec.worlds, spacing=t["spacing"], clearance=t["clearance"], progress=progress)
        rows = np.flatnonzero(ds.is_known)
    return ds, rows.astype(np.int64)


def train_model(dataset, rows, hyper: dict | None = None, *, novelty_quantile: float = NOVELTY_QUANTILE,
                progress: bool = False):
    """Fit a DGSM on some known-class places of a dataset and choose its novelty threshold.

    Args:
        dataset: a :class:`~dashkb.tbox.dataset.PlaceDataset`.
        rows: indices of the training places (all of a known class).
        hyper: DGSM hyper-parameters over :data:`DEFAULT_HYPER` (default: the DGSM's defaults).
        novelty_quantile: see :func:`~dashkb.tbox.novelty.novelty_threshold_from_training`.
        progress: tqdm bars while fitting.

    Returns:
        ``(model, info)``: info has ``class_names``, ``n_train``, ``per_class``, ``fit_s``
        (wall time of ``fit``), ``epochs`` and ``converged`` per class, ``train_accuracy``,
        ``novelty_threshold`` (and ``novelty_quantile``, ``novelty_rule``),
        ``hyper_parameters``, ``threshold_s``.

    Raises:
        InvalidInputError: a row is not a known-class place, or fewer than 2 classes.
    """
    from dashkb.tbox.dgsm import DGSM

    rows = np.asarray(rows, dtype=np.int64)
    labels = dataset.labels[rows]
    if rows.size == 0 or (labels < 0).any():
        raise InvalidInputError("train_model needs a non-empty set of known-class places "
                                f"({int((labels < 0).sum())} of {rows.size} rows are not)")
    if len(np.unique(labels)) < 2:
        raise InvalidInputError(f"the training places hold fewer than 2 classes: {np.unique(labels).tolist()}")
    params = _hyper(hyper)
    model_kw = dict(params)
    model_kw["grid_shape"] = tuple(model_kw["grid_shape"])
    model = DGSM(**model_kw, progress=progress)
    t0 = time.perf_counter()
    model.fit(dataset.cells[rows], labels)
    fit_s = time.perf_counter() - t0
    model.progress = False
    t0 = time.perf_counter()
    # the novelty score is the one the semantic layer uses: score_samples
    loglik = np.asarray(model.score_samples(dataset.cells[rows]), dtype=float)
    joint = model.class_log_likelihood(dataset.cells[rows]) + np.log(model.class_prior_)
    pred = model.classes_[np.argmax(joint, axis=1)]
    threshold = novelty_threshold_from_training(loglik, quantile=novelty_quantile)
    # temperature scaling of the class posterior on the training places (for the planner's
    # expected categories at placeholders, whose costs are -log P): the model's temperature_
    model.calibrate(dataset.cells[rows], labels)
    names = list(dataset.class_names)
    info = {
        "class_names": names,
        "n_train": int(rows.size),
        "per_class": {names[c]: int((labels == c).sum()) for c in np.unique(labels)},
        "fit_s": round(fit_s, 3),
        "epochs": [int(r.n_epochs) for r in model.fit_results_],
        "converged": [bool(r.converged) for r in model.fit_results_],
        "train_accuracy": float((pred == labels).mean()),
        "novelty_threshold": float(threshold),
        "novelty_quantile": float(novelty_quantile),
        "temperature": float(model.temperature_),
        "temperature_rule": ("temperature scaling of p(c | x) fitted on the training places "
                             "(DGSM.calibrate, saved with the model as temperature_)"),
        "novelty_rule": (f"the {novelty_quantile:g} quantile of the log-likelihoods of the training places "
                         "(dashkb.tbox.novelty.novelty_threshold_from_training)"),
        "train_loglik_median": float(np.median(loglik)),
        "threshold_s": round(time.perf_counter() - t0, 3),
        "hyper_parameters": params,
    }
    return model, info


def shipped_model_path(kind: str = "generated") -> Path:
    """A model file the repository ships: ``dashkb/tbox/data/dgsm-generated.dgsm`` (``kind``
    ``"generated"``) or ``dashkb/tbox/data/dgsm-cold-stockholm.dgsm`` (``"cold"``)."""
    if kind not in _SHIPPED_KINDS:
        raise InvalidInputError(f"kind must be one of {_SHIPPED_KINDS}, got {kind!r}")
    name = "dgsm-generated" if kind == "generated" else f"dgsm-cold-{_DEFAULT_BUILDING.lower()}"
    return Path(__file__).resolve().parent / "data" / f"{name}.dgsm"


def _is_default_request(spec: TrainingSpec, hyper: dict | None, novelty_quantile: float) -> bool:
    t = spec.trained_on
    if _hyper(hyper) != _hyper(None) or novelty_quantile != NOVELTY_QUANTILE:
        return False
    if spec.kind == "cold":
        return t["building"].lower() == _DEFAULT_BUILDING.lower() and t["held_out"] is None
    return (t["seeds"] == list(GENERATED_TRAINING_SEEDS) and t["spacing"] == 0.8 and t["clearance"] == 0.25)


def default_model(world_name: str | None = None, *, training: str = "auto", data_dir=None, cache_dir=None,
                  hyper: dict | None = None, generated_seeds=None, spacing: float = 0.8, clearance: float = 0.25,
                  novelty_quantile: float = NOVELTY_QUANTILE, use_shipped: bool = True, progress: bool = True):
    """The default trained DGSM for a world, from the cache, the shipped file, or trained now.

    Args:
        world_name: the world the model is for (``cold:stockholm-5``, ``generated:0``, ...;
            None: no particular world). See the module docstring for what each trains on.
        training: ``"auto"`` (the rule of the module docstring), ``"generated"`` or ``"cold"``.
        data_dir: the shared data folder (default :func:`~dashkb.perception.io.default_data_dir`).
        cache_dir: the cache folder (default :func:`default_cache_dir`).
        hyper: DGSM hyper-parameters over :data:`DEFAULT_HYPER` (default: the DGSM's defaults).
        generated_seeds, spacing, clearance: the generated training floors and their lattice.
        novelty_quantile: the novelty threshold's quantile of the training log-likelihoods.
        use_shipped: load the shipped model when its key matches.
        progress: tqdm bars and a log line while building places and training.

    Returns:
        ``(model, info)``: the fitted DGSM (``classes_`` = class indices, see
        ``info["class_names"]``) and a JSON-able dict: ``key``, ``source`` (``"cache"``,
        ``"shipped"`` or ``"trained"``), ``path`` (the model file), ``trained_on`` (see
        :class:`TrainingSpec`), ``description``, ``world``, ``class_names``, ``n_train``,
        ``per_class``, ``fit_s`` (the training time), ``epochs``, ``converged``,
        ``train_accuracy``, ``novelty_threshold``, ``novelty_quantile``, ``novelty_rule``,
        ``hyper_parameters``, ``versions``, ``load_s`` (this call's wall time).

    Raises:
        DataNotFoundError: COLD data needed and absent; InvalidInputError: bad arguments.
    """
    t_start = time.perf_counter()

    def finish(model, info, source, path):
        info = dict(info)
        info.update(source=source, path=str(path), world=world_name, load_s=round(time.perf_counter() - t_start, 3))
        info.setdefault("name", model_name(info.get("trained_on", {})))
        return model, info

    kind = default_training(world_name) if training == "auto" else training
    try:
        spec = training_spec(world_name, training=training, data_dir=data_dir, generated_seeds=generated_seeds,
                             spacing=spacing, clearance=clearance)
    except DataNotFoundError:
        # the COLD-Stockholm model without its data: the shipped one, its code part checked
        shipped = shipped_model_path("cold")
        if not (kind == "cold" and _cold_world(world_name) is None and use_shipped and shipped.is_file()
                and _hyper(hyper) == _hyper(None) and novelty_quantile == NOVELTY_QUANTILE):
            raise
        model, info = load_entry(shipped)
        if info.get("code_key") != code_key(info.get("trained_on", {})):
            warnings.warn(f"the shipped model {shipped} was trained by other code (its code_key differs); "
                          "re-ship it with `python -m dashkb.tbox.models --train-shipped cold` where the COLD "
                          "data is", stacklevel=2)
        info["data_checked"] = False
        return finish(model, info, "shipped", shipped)
    key = model_key(spec, hyper, novelty_quantile=novelty_quantile)
    folder = (Path(cache_dir) if cache_dir is not None else default_cache_dir())
    model_path, _ = entry_paths(folder / "models", key)

    if model_path.exists() or model_path.with_suffix(".json").exists():
        try:
            model, info = load_entry(model_path, key)
            return finish(model, info, "cache", model_path)
        except (FileFormatError, OSError) as exc:
            # a damaged entry, or one written in an older format: it is a cache, so it goes (the
            # warning is given once), and the shipped model or a new training replaces it
            warnings.warn(f"the cached default model {model_path} is corrupt or of an older format ({exc}); "
                          "removed, to be replaced", stacklevel=2)
            for stale in entry_paths(folder / "models", key):
                stale.unlink(missing_ok=True)
    shipped = shipped_model_path(spec.kind)
    if use_shipped and shipped.is_file() and (spec.kind == "generated" or spec.trained_on["held_out"] is None):
        try:
            model, info = load_entry(shipped)
        except (FileFormatError, OSError) as exc:
            warnings.warn(f"the shipped model {shipped} does not load ({exc}); training instead", stacklevel=2)
        else:
            if info.get("key") == key:
                return finish(model, info, "shipped", shipped)
            if _is_default_request(spec, hyper, novelty_quantile):
                warnings.warn(f"the shipped model {shipped} was trained on other data or code (key "
                              f"{info.get('key')} != {key}): training one now; re-ship it with "
                              f"`python -m dashkb.tbox.models --train-shipped {spec.kind}`", stacklevel=2)

    if progress:
        print(f"training the default DGSM on {spec.describe()} (cached in {folder})", file=sys.stderr)
    ds, rows = training_dataset(spec, cache_dir=folder, progress=progress)
    model, info = train_model(ds, rows, hyper, novelty_quantile=novelty_quantile, progress=progress)
    info.update(format=CACHE_FORMAT, version=CACHE_VERSION, key=key, trained_on=spec.trained_on,
                code_key=code_key(spec.trained_on, hyper, novelty_quantile=novelty_quantile),
                name=model_name(spec.trained_on), description=spec.describe(), versions=_versions(),
                created=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    save_entry(model, info, model_path)
    info = json.loads(model_path.with_suffix(".json").read_text())
    return finish(model, info, "trained", model_path)


# -- the shipped model and the command line ------------------------------------------------------------

def train_shipped(kind: str = "generated", out=None, *, data_dir=None, progress: bool = True) -> dict:
    """Train a default model with the default hyper-parameters (``kind`` ``"generated"``: the
    default generated floors; ``"cold"``: all floors of COLD-Stockholm, from ``data_dir``) and
    write it with its info (:func:`save_entry`, the portable ``torch.save`` format) where
    :func:`shipped_model_path` says (or to ``out``). Returns the info."""
    if kind not in _SHIPPED_KINDS:
        raise InvalidInputError(f"kind must be one of {_SHIPPED_KINDS}, got {kind!r}")
    spec = training_spec(None, training=kind, data_dir=data_dir)
    key = model_key(spec, None)
    if progress:
        print(f"training the shipped DGSM on {spec.describe()}", file=sys.stderr)
    ds, rows = training_dataset(spec, progress=progress)
    model, info = train_model(ds, rows, None, progress=progress)
    trained_on = dict(spec.trained_on)
    trained_on.pop("data", None)  # no machine's path in a shipped file
    info.update(format=CACHE_FORMAT, version=CACHE_VERSION, key=key, trained_on=trained_on,
                code_key=code_key(trained_on), name=model_name(trained_on),
                description=spec.describe(), versions=_versions(), created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                trained_by=f"python -m dashkb.tbox.models --train-shipped {kind}")
    path = Path(out) if out is not None else shipped_model_path(kind)
    save_entry(model, info, path, portable=True)
    return json.loads(path.with_suffix(".json").read_text())


def main(argv=None) -> int:
    """``python -m dashkb.tbox.models --train-shipped | --show WORLD``."""
    p = argparse.ArgumentParser(prog="python -m dashkb.tbox.models", description=__doc__.split("\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--train-shipped", choices=_SHIPPED_KINDS, metavar="KIND",
                   help=f"train a shipped default model ({' or '.join(_SHIPPED_KINDS)}) and write it to "
                        f"{shipped_model_path().parent}")
    g.add_argument("--show", metavar="WORLD", help="get the default model for WORLD (cached) and print its info")
    p.add_argument("--out", help="with --train-shipped: write here instead")
    p.add_argument("--training", choices=_TRAININGS, default="auto", help="with --show: the training data rule")
    p.add_argument("--cache-dir", help="with --show: the cache folder")
    args = p.parse_args(argv)
    if args.train_shipped:
        info = train_shipped(args.train_shipped, args.out)
    else:
        _, info = default_model(args.show, training=args.training, cache_dir=args.cache_dir)
    print(json.dumps(info, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
