"""Checks of a saved knowledge base's content (used by :meth:`KnowledgeBase.load`).

The checksums in ``manifest.json`` catch damage; these checks catch content that is wrong
although its checksums match (a hand-edited or foreign folder): every manifest field has its
type, and every array of ``layers.npz`` its dtype, its shape and its range. Each failure is a
:class:`~dashkb.errors.FileFormatError` naming the file and the field.
"""

from __future__ import annotations

import math
import zipfile
import zlib
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError

__all__ = ["check_manifest", "read_layers"]

_NUMBER = (int, float)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, _NUMBER) and not isinstance(v, bool)


def _field(d: dict, key: str, where: str, mpath: Path, ok, rule: str, *, optional: bool = False):
    if key not in d:
        if optional:
            return None
        raise FileFormatError(f"field {where}{key!r} is missing", path=str(mpath))
    v = d[key]
    if not ok(v):
        raise FileFormatError(f"field {where}{key!r} must be {rule}, got {v!r:.80}", path=str(mpath))
    return v


def check_manifest(manifest, mpath: Path, files: tuple[str, ...]) -> None:
    """Check the types of a loaded manifest's fields (format and version are checked first by
    the caller)."""
    if not isinstance(manifest, dict):
        raise FileFormatError(f"the manifest must be a JSON object, got {type(manifest).__name__}", path=str(mpath))
    fs = _field(manifest, "files", "", mpath, lambda v: isinstance(v, dict), "an object of file entries")
    for name in files:
        info = _field(fs, name, "files.", mpath, lambda v: isinstance(v, dict), "an object with sha256 and bytes")
        _field(info, "sha256", f"files.{name}.", mpath, lambda v: isinstance(v, str), "text")
    _field(manifest, "kb_id", "", mpath, lambda v: isinstance(v, str), "text")
    topo = _field(manifest, "topology", "", mpath, lambda v: isinstance(v, dict), "an object")
    _field(topo, "origin", "topology.", mpath,
           lambda v: isinstance(v, list) and len(v) == 2 and all(_is_number(x) and math.isfinite(x) for x in v),
           "[x, y] (finite numbers)")
    _field(topo, "params", "topology.", mpath, lambda v: isinstance(v, dict), "an object")
    _field(topo, "step", "topology.", mpath, _is_int, "an integer")
    _field(topo, "next_id", "topology.", mpath, lambda v: _is_int(v) and v >= 0, "an integer >= 0")
    _field(topo, "current_place", "topology.", mpath, lambda v: v is None or _is_int(v), "a node id or null")
    _field(topo, "graph_attributes", "topology.", mpath, lambda v: isinstance(v, dict), "an object",
           optional=True)
    sem = _field(manifest, "semantics", "", mpath, lambda v: isinstance(v, dict), "an object")
    _field(sem, "classes", "semantics.", mpath,
           lambda v: isinstance(v, list) and all(isinstance(c, str) for c in v) and len(set(v)) == len(v),
           "a list of distinct class names")
    _field(sem, "novelty_threshold", "semantics.", mpath, lambda v: v is None or _is_number(v), "a number")
    _field(manifest, "pose", "", mpath,
           lambda v: v is None or (isinstance(v, list) and len(v) == 3
                                   and all(_is_number(x) and math.isfinite(x) for x in v)),
           "null or [x, y, theta] (finite numbers)", optional=True)
    _field(manifest, "metadata", "", mpath, lambda v: v is None or isinstance(v, dict), "an object",
           optional=True)


# name -> (dtype kinds allowed, shape with "n" nodes, "m" edges, "s" semantic rows, "g" grids, "*" any)
_ARRAYS = {
    "node_ids": ("iu", ("n",)),
    "node_kind": ("iu", ("n",)),
    "node_xy": ("f", ("n", 2)),
    "node_lattice": ("iu", ("n", 2)),
    "node_created": ("iu", ("n",)),
    "node_visited": ("iu", ("n",)),
    "edge_ends": ("iu", ("m", 2)),
    "edge_probability": ("f", ("m",)),
    "edge_travelled": ("b", ("m",)),
    "edge_length": ("f", ("m",)),
    "edge_views": ("iu", ("m", 2)),
    "sem_ids": ("iu", ("s",)),
    "sem_probabilities": ("f", ("s", "*")),
    "sem_log_likelihood": ("f", ("s",)),
    "sem_novel": ("b", ("s",)),
    "grid_ids": ("iu", ("g",)),
    "grids": ("u", ("g", "*", "*")),
    "grid_headings": ("f", ("g",)),
}
_SIZES = {"n": "node_ids", "m": "edge_ends", "s": "sem_ids", "g": "grid_ids"}


def read_layers(lpath: Path, *, n_kinds: int, n_classes: int, grid_shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """The arrays of ``layers.npz``, each checked: dtype, shape, and the ranges the loader
    relies on (node kinds, finite positions, edges between known nodes, probabilities)."""
    try:
        with np.load(lpath, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, NotImplementedError) as exc:
        raise FileFormatError(f"not a readable npz: {type(exc).__name__}: {exc}", path=str(lpath)) from None
    except AttributeError:  # np.load of a plain .npy: not an archive
        raise FileFormatError("not a readable npz: not an archive of arrays", path=str(lpath)) from None
    if not isinstance(a, dict):  # pragma: no cover - np.load of an npz is a mapping
        raise FileFormatError("not a readable npz", path=str(lpath))
    missing = [k for k in _ARRAYS if k not in a]
    if missing:
        raise FileFormatError(f"array {missing[0]!r} is missing", path=str(lpath))
    sizes = {}
    for sym, name in _SIZES.items():
        if a[name].ndim < 1:
            raise FileFormatError(f"array {name!r} must be 1-D or more, got a scalar", path=str(lpath))
        sizes[sym] = a[name].shape[0]
    for name, (kinds, shape) in _ARRAYS.items():
        arr = a[name]
        if name == "sem_probabilities" and arr.ndim == 1:  # (s * k,) is read as (s, k)
            arr = arr.reshape(-1, 1) if arr.size == 0 else arr.reshape(sizes["s"], -1) if sizes["s"] and \
                arr.size % sizes["s"] == 0 else arr
        want = tuple(sizes.get(s, s) for s in shape)
        ok = arr.ndim == len(want) and all(w == "*" or w == got for w, got in zip(want, arr.shape))
        if arr.dtype.kind not in kinds or not ok:
            shown = tuple("?" if w == "*" else w for w in want)
            raise FileFormatError(f"array {name!r} must be of kind {kinds!r} and shape {shown}, got {arr.dtype} "
                                  f"{arr.shape}", path=str(lpath))

    def bad(name: str, mask: np.ndarray, rule: str) -> None:
        if mask.any():
            i = int(np.flatnonzero(mask.reshape(len(mask), -1).any(axis=1))[0])
            raise FileFormatError(f"array {name!r} row {i} ({a[name][i].tolist()!r:.60}) breaks the rule: {rule}",
                                  path=str(lpath))

    ids = a["node_ids"]
    if len(np.unique(ids)) != len(ids):
        raise FileFormatError("array 'node_ids' holds a node id twice", path=str(lpath))
    bad("node_ids", ids < 0, "node ids are >= 0")
    bad("node_kind", a["node_kind"] >= n_kinds, f"a node kind is 0 (place) or 1 (placeholder), below {n_kinds}")
    bad("node_xy", ~np.isfinite(a["node_xy"]), "positions are finite")
    bad("edge_ends", ~np.isin(a["edge_ends"], ids), "an edge joins two nodes of node_ids")
    bad("edge_ends", a["edge_ends"][:, 0] == a["edge_ends"][:, 1], "an edge joins two different nodes")
    p = a["edge_probability"]
    bad("edge_probability", ~((p >= 0) & (p <= 1)), "a probability is in [0, 1]")
    bad("edge_views", a["edge_views"] < -1, "a view is -1 (none) or a view index")
    if a["sem_probabilities"].size != sizes["s"] * n_classes:
        raise FileFormatError(f"array 'sem_probabilities' holds {a['sem_probabilities'].size} values, expected "
                              f"{sizes['s']} places x {n_classes} classes", path=str(lpath))
    bad("sem_ids", ~np.isin(a["sem_ids"], ids), "a semantic row belongs to a node of node_ids")
    bad("grid_ids", ~np.isin(a["grid_ids"], ids), "a grid belongs to a node of node_ids")
    if a["grids"].shape[1:] != tuple(grid_shape):
        raise FileFormatError(f"array 'grids' holds grids of shape {a['grids'].shape[1:]}, expected {grid_shape}",
                              path=str(lpath))
    bad("grids", a["grids"] > 2, "a grid cell is 0 (free), 1 (occupied) or 2 (unknown)")
    bad("grid_headings", ~np.isfinite(a["grid_headings"]), "a heading is finite")
    return a
