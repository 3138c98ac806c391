"""A trained model on disk with its info: default-model cache entries and shipped models
(:func:`save_entry`, :func:`load_entry`), the files of ``dashkb train`` (:func:`load_trained`,
the one reader of a model and its info), an independent copy of a model (:func:`copy_model`)
and a model whose classes are class keys (:class:`ClassKeyModel`). What a default model is
trained on, and its key, is :mod:`dashkb.tbox.models`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError

__all__ = ["CACHE_FORMAT", "CACHE_VERSION", "ClassKeyModel", "copy_model", "entry_paths", "load_entry", "load_trained", "save_entry",
           "without_safetensors"]

#: Name and version of the cache entries' info files.
CACHE_FORMAT: str = "dashkb.default_model"
CACHE_VERSION: int = 2


def entry_paths(folder: Path, key: str) -> tuple[Path, Path]:
    return folder / f"dgsm-{key}.dgsm", folder / f"dgsm-{key}.json"


@contextlib.contextmanager
def without_safetensors():
    """Hide the safetensors package, so that :meth:`DGSM.save` writes the ``torch.save`` format,
    which every dashkb installation reads (safetensors is optional)."""
    saved = {k: sys.modules.get(k) for k in ("safetensors", "safetensors.torch")}
    try:
        for k in saved:
            sys.modules[k] = None  # an import of a None entry raises ImportError
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def save_entry(model, info: dict, model_path, *, portable: bool = False) -> Path:
    """Write a model (:meth:`DGSM.save`, atomic) and then its info (with the model file's
    SHA-256, atomic) beside it as ``<model_path minus suffix>.json``. With ``portable`` the
    model is written in the ``torch.save`` format even when safetensors is installed."""
    from dashkb.perception.io import atomic_write_text

    model_path = Path(model_path)
    model_path.parent.mkdir(parents=True, exist_ok=True)
    with without_safetensors() if portable else contextlib.nullcontext():
        model.save(model_path)
    info = dict(info)
    info["model_sha256"] = hashlib.sha256(model_path.read_bytes()).hexdigest()
    atomic_write_text(model_path.with_suffix(".json"), json.dumps(info, indent=2, sort_keys=True) + "\n")
    return model_path


def load_entry(model_path, key: str | None = None):
    """Read a model written by :func:`save_entry`: ``(model, info)``.

    Raises:
        FileFormatError: the info file is missing or not JSON, its key is not ``key`` (when
            given), the model file's SHA-256 differs from the recorded one, or the model does
            not load.
    """
    from dashkb.tbox.dgsm import DGSM

    model_path = Path(model_path)
    info_path = model_path.with_suffix(".json")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"unreadable model info: {exc}", path=str(info_path)) from None
    if not isinstance(info, dict) or info.get("format") != CACHE_FORMAT or info.get("version") != CACHE_VERSION:
        raise FileFormatError(f"not a {CACHE_FORMAT} v{CACHE_VERSION} info file", path=str(info_path))
    if key is not None and info.get("key") != key:
        raise FileFormatError(f"info key {info.get('key')!r} is not {key!r}", path=str(info_path))
    try:
        raw = model_path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read the model: {exc}", path=str(model_path)) from None
    digest = hashlib.sha256(raw).hexdigest()
    if digest != info.get("model_sha256"):
        raise FileFormatError(f"model file SHA-256 {digest[:12]} differs from the recorded "
                              f"{str(info.get('model_sha256'))[:12]} (corrupt or replaced)", path=str(model_path))
    model = DGSM.load(model_path, temperature=info.get("temperature"))  # older files: the info's
    return model, info


def load_trained(path):
    """A trained model file and its info: ``(model, info)``.

    The info is the one beside the model: ``MODEL.meta.json`` (``dashkb train``) or
    ``MODEL minus suffix .json`` (a default-model entry or a shipped model, checked by
    :func:`load_entry`); without either, ``{}`` plus the path. ``info["class_names"]`` defaults to
    the ontology's known classes; ``name`` to the file's stem.

    Raises:
        DataNotFoundError: no model file; FileFormatError: the model or its info is malformed.
    """
    from dashkb.tbox.dgsm import DGSM
    from dashkb.tbox.ontology import known_classes

    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"no model file {path}")
    meta = Path(str(path) + ".meta.json")
    entry = path.with_suffix(".json")
    if meta.is_file():
        try:
            info = json.loads(meta.read_text())
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"not JSON: {exc.msg}", path=str(meta), line=exc.lineno) from None
        if not isinstance(info, dict):
            raise FileFormatError("expected a JSON object", path=str(meta))
        model = DGSM.load(path, temperature=info.get("temperature"))  # older files: the info's
    elif entry.is_file():
        model, info = load_entry(path)
    else:
        model, info = DGSM.load(path), {}
    info = dict(info)
    info.setdefault("class_names", list(known_classes()))
    info.setdefault("name", path.stem)
    info.setdefault("source", "file")
    info["path"] = str(path)
    return model, info


def copy_model(model):
    """An independent copy of a fitted DGSM (through its file format: a compiled network is not
    deep-copyable)."""
    import tempfile

    from dashkb.tbox.dgsm import DGSM

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.dgsm"
        with without_safetensors():
            model.save(path)
        return DGSM.load(path)


class ClassKeyModel:
    """A fitted DGSM whose ``classes_`` are class keys (``corridor``, ...) instead of indices.

    The semantic layer (:class:`~dashkb.abox.semantic.SemanticLayer`) matches a model's columns
    to its classes by key; a default model is fitted on indices into ``class_names``. This
    wrapper maps them and delegates everything else (``predict_proba``, ``score_samples``,
    ``complete``, ``descriptors``, ...) to the model.

    Args:
        model: a fitted DGSM with integer ``classes_``.
        class_names: the key of each index (``info["class_names"]``).

    Examples:
        >>> import numpy as np
        >>> from dashkb.tbox.dgsm import DGSM
        >>> g = np.random.default_rng(0).integers(0, 3, size=(4, 56, 21))
        >>> m = DGSM(n_view_components=1, view_mixtures=1, place_decomps=1, place_mixtures=1,
        ...          max_epochs=1, random_state=0).fit(g, [0, 0, 2, 2])
        >>> ClassKeyModel(m, ("corridor", "doorway", "small_office", "large_office")).classes_.tolist()
        ['corridor', 'small_office']
    """

    def __init__(self, model, class_names):
        labels = np.asarray(model.classes_)
        names = tuple(str(c) for c in class_names)
        if labels.dtype.kind not in "iu" or labels.min() < 0 or labels.max() >= len(names):
            raise InvalidInputError(f"the model's classes {labels.tolist()} are not indices into {names}")
        self.model = model
        self.class_names = names
        self.classes_ = np.array([names[int(c)] for c in labels])

    def __getattr__(self, name):
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def predict(self, grids, mask=None) -> np.ndarray:
        """(N,) the key of the most probable class of each grid."""
        labels = np.asarray(self.model.predict(grids, mask))
        return np.array([self.class_names[int(c)] for c in labels])

    def generate(self, category) -> np.ndarray:
        """The prototypical grid of a class given by its key (or its index)."""
        if isinstance(category, str):
            if category not in self.classes_.tolist():
                raise InvalidInputError(f"category {category!r} is not one of {self.classes_.tolist()}")
            category = self.class_names.index(category)
        return self.model.generate(category)

    def __repr__(self) -> str:
        return f"ClassKeyModel({self.model!r}, {self.class_names!r})"
