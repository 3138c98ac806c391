"""The knowledge base: the Python layers as the one source of truth, their RDF view in a store.

:class:`KnowledgeBase` holds the topological layer (:class:`~dashkb.abox.topological.TopologicalLayer`),
the semantic layer (:class:`~dashkb.abox.semantic.SemanticLayer`), the peripersonal grid of each
place ((56, 21) uint8, :mod:`dashkb.perception.polar`), the robot pose and free-form metadata.
Its RDF view (``ontology/dash.ttl`` terms, IRIs minted below ``https://dashkb.org/kb/{kb_id}``,
no blank nodes; :mod:`dashkb.abox.rdf`) lives in a triple store, in the named graph
``https://dashkb.org/kb/{kb_id}``, beside the TBox (both ontology files) in
``https://dashkb.org/ontology``. The store is the embedded Oxigraph
(:class:`~dashkb.abox.store.EmbeddedStore`, the default) or a SPARQL 1.1 server
(:class:`~dashkb.abox.store.RemoteStore`); queries see the union of the two graphs.

**Write-through.** Every mutation through the API (:meth:`~KnowledgeBase.add_place`,
:meth:`~KnowledgeBase.add_path`, :meth:`~KnowledgeBase.promote`,
:meth:`~KnowledgeBase.set_semantics`, :meth:`~KnowledgeBase.update_topology`, ...) re-renders the
entities it touches before and after the change and sends the difference to the store in one
transaction. Inside ``with kb.batch():`` the differences accumulate and go in one update when
the block ends (and before any query). Rooms (from the semantic layer) and navigation regions
(the components of places over navigation paths, which make "every placeholder reachable from
here" a lookup instead of a traversal) are recomputed when what they depend on changed, before
the next write. Changes made to the layers directly, bypassing the API, reach the store with
:meth:`~KnowledgeBase.sync`. Mutations use the topological layer's own ``add_node``,
``add_path`` and ``remove_node``, so ids, lattice cells and views follow its rules.

**Queries.** The named affordance queries (:mod:`dashkb.abox.queries`: places of a category,
reachable placeholders, path affordances, novel places, rooms, a place's categories) bind their
arguments as RDF terms; :meth:`~KnowledgeBase.sparql` and :meth:`~KnowledgeBase.sparql_file` run
raw SPARQL (read-only), and a malformed query raises with the parser's message and line.

**Save and load** (:meth:`~KnowledgeBase.save`, :meth:`~KnowledgeBase.load`): one directory
holding ``manifest.json`` (format name and version, ids, parameters, SHA-256 of the other
files), ``layers.npz`` (the numeric layers, no pickles) and ``abox.nt`` (the RDF view as
N-Triples). It is written atomically: the new version is written and fsynced in a sibling
folder, then swapped in with one ``renameat2(RENAME_EXCHANGE)`` where the kernel offers it,
else with two renames, the old version kept as ``.{name}.old`` in between (which
:meth:`~KnowledgeBase.load` falls back to); a crash at any point leaves a loadable version.

Examples:
    >>> kb = KnowledgeBase("doc")
    >>> a = kb.add_place((0.0, 0.0))
    >>> b = kb.add_placeholder((0.8, 0.0))
    >>> kb.add_path(a, b, probability=0.9)
    >>> kb.path_affordances(a).to_dicts()[0]["affordance"]
    'exploration'
    >>> kb.placeholders_reachable(a).column("placeholder")
    [1]
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import sys
import time
import uuid
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from dashkb.abox import rdf
from dashkb.abox.queries import run_named
from dashkb.abox.semantic import Room, SemanticLayer
from dashkb.abox.store import EmbeddedStore, QueryResult
from dashkb.abox.topological import TopologicalLayer, TopologyParams, UpdateReport
from dashkb.abox.vocab import TBOX_GRAPH
from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.sensors import Pose2D

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "KnowledgeBase"]

#: The ``format`` of a saved knowledge base's manifest.
FORMAT_NAME = "dashkb.knowledge_base"
#: Its version; :meth:`KnowledgeBase.load` refuses others.
FORMAT_VERSION = 1
_MANIFEST, _LAYERS, _ABOX = "manifest.json", "layers.npz", "abox.nt"
_KINDS = ("place", "placeholder")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def _grid_shape() -> tuple[int, int]:
    from dashkb.perception.polar import N_ANGLES, N_RINGS

    return (N_ANGLES, N_RINGS)


def _check_grid(place: int, grid) -> tuple[np.ndarray, float]:
    cells = np.asarray(getattr(grid, "cells", grid))
    heading = float(getattr(grid, "heading", 0.0))
    shape = _grid_shape()
    if cells.shape != shape:
        raise InvalidInputError(f"the peripersonal grid of place {place} must have shape {shape}, got {cells.shape}")
    if cells.dtype != np.uint8:
        if not np.isin(cells, (0, 1, 2)).all():
            raise InvalidInputError(f"the grid of place {place} must hold only FREE (0), OCCUPIED (1), UNKNOWN (2)")
        cells = cells.astype(np.uint8)
    elif cells.size and int(cells.max()) > 2:
        raise InvalidInputError(f"the grid of place {place} must hold only 0, 1, 2; found {int(cells.max())}")
    if not math.isfinite(heading):
        raise InvalidInputError(f"the grid heading of place {place} must be finite, got {heading!r}")
    out = np.array(cells, dtype=np.uint8, copy=True)
    out.setflags(write=False)
    return out, heading


def _as_pose(pose) -> Pose2D | None:
    if pose is None or isinstance(pose, Pose2D):
        return pose
    try:
        x, y, theta = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise InvalidInputError(f"pose must be a Pose2D or (x [m], y [m], theta [rad]), got {pose!r}") from None
    out = Pose2D(x, y, theta)
    if -math.pi < theta <= math.pi and out.theta != theta:
        # already in (-pi, pi]: keep the value bit for bit (wrapping may round it)
        object.__setattr__(out, "theta", theta)
    return out


def _dataclass_to_json(obj) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(obj)))


def _dataclass_from_json(default, data: dict):
    """Rebuild a (nested) frozen dataclass like ``default`` from its asdict() form."""
    kwargs = {}
    for f in dataclasses.fields(default):
        if f.name not in data:
            continue
        cur = getattr(default, f.name)
        val = data[f.name]
        kwargs[f.name] = _dataclass_from_json(cur, val) if dataclasses.is_dataclass(cur) else val
    unknown = set(data) - {f.name for f in dataclasses.fields(default)}
    if unknown:
        raise FileFormatError(f"unknown parameter(s) {sorted(unknown)} of {type(default).__name__}")
    return type(default)(**kwargs)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    if os.name == "nt":  # pragma: no cover - directories cannot be opened on Windows
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths with Linux's renameat2(RENAME_EXCHANGE); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import errno

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), str(a))


def _old_dir(target: Path) -> Path:
    return target.parent / f".{target.name}.old"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # alive, another user's
        return True
    return True


def _remove_stale_new_dirs(target: Path) -> list[Path]:
    """Remove the ``.NAME.new-PID-*`` folders of saves whose process is gone (killed before
    its swap); a save in progress in a live process is left alone. Returns what was removed."""
    removed = []
    prefix = f".{target.name}.new-"
    for d in target.parent.iterdir():
        if not d.name.startswith(prefix):
            continue
        pid_text = d.name[len(prefix):].partition("-")[0]
        if not pid_text.isdigit() or not d.is_dir():
            continue
        pid = int(pid_text)
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _swap_into_place(new: Path, target: Path) -> None:
    """Make ``new`` the directory ``target`` (see the module docstring); ``new`` is consumed."""
    parent = target.parent
    old = _old_dir(target)
    if not target.exists():
        os.rename(new, target)
        _fsync_dir(parent)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        return
    if _exchange(new, target):
        _fsync_dir(parent)
        shutil.rmtree(new, ignore_errors=True)  # now the previous version
        return
    if old.exists():  # garbage of an earlier interrupted swap: target is complete
        shutil.rmtree(old)
    os.rename(target, old)
    _fsync_dir(parent)
    os.rename(new, target)
    _fsync_dir(parent)
    shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# the knowledge base
# ---------------------------------------------------------------------------------------------

class KnowledgeBase:
    """The DASH knowledge base of one robot (see the module docstring).

    Args:
        kb_id: its id (letters, digits, ``.``, ``_``, ``-``); it names the ABox graph and every
            minted IRI.
        topology: the topological layer (default: an empty one at the origin).
        semantics: the semantic layer (default: the ontology's known classes, no threshold).
        grids: place id -> its peripersonal grid ((56, 21) uint8 array or PolarGrid).
        pose: the robot pose (Pose2D or (x [m], y [m], theta [rad])) or None.
        metadata: JSON-serialisable facts about the knowledge base (kept in the manifest).
        store: where the RDF view lives (default: a new in-memory embedded Oxigraph store).
        autoflush: send every mutation to the store at once (False: only on :meth:`flush`,
            at the end of a :meth:`batch`, and before any read of the store).
    """

    def __init__(self, kb_id: str = "kb", *, topology: TopologicalLayer | None = None,
                 semantics: SemanticLayer | None = None, grids: Mapping[int, object] | None = None,
                 pose=None, metadata: Mapping | None = None, store=None, autoflush: bool = True):
        self._setup(kb_id, topology, semantics, grids, None, pose, metadata, store, autoflush)
        self._write_all()

    # -- construction ------------------------------------------------------------------------
    def _setup(self, kb_id, topology, semantics, grids, headings, pose, metadata, store, autoflush) -> None:
        self.minter = rdf.Minter(kb_id)
        self.kb_id = kb_id
        self.topology = topology if topology is not None else TopologicalLayer()
        if not isinstance(self.topology, TopologicalLayer):
            raise InvalidInputError(f"topology must be a TopologicalLayer, got {type(self.topology).__name__}")
        self.semantics = semantics if semantics is not None else SemanticLayer()
        if not isinstance(self.semantics, SemanticLayer):
            raise InvalidInputError(f"semantics must be a SemanticLayer, got {type(self.semantics).__name__}")
        self._class_iris = rdf.class_iris_from_keys(self.semantics.classes)  # every class must be in the ontology
        for p in self.semantics.places():
            self._require_place(p, "semantics")
        self._grids: dict[int, np.ndarray] = {}
        self._headings: dict[int, float] = {}
        for p, g in (grids or {}).items():
            self._require_place(int(p), "a peripersonal grid")
            cells, heading = _check_grid(int(p), g)
            self._grids[int(p)] = cells
            self._headings[int(p)] = float(headings[p]) if headings is not None else heading
        self._pose = _as_pose(pose)
        self._metadata: dict = {}
        for k, v in (metadata or {}).items():
            self._set_meta(k, v)
        self.store = store if store is not None else EmbeddedStore()
        self.graph_iri = self.minter.kb
        self.autoflush = bool(autoflush)
        self._pending_del: set[str] = set()
        self._pending_ins: set[str] = set()
        self._batch_depth = 0
        self._rooms: list[Room] = []
        self._room_lines: dict[int, list[str]] = {}
        self._region_lines: dict[int, list[str]] = {}
        self._rooms_dirty = True
        self._regions_dirty = True

    def _derive_all(self) -> None:
        """Compute rooms and regions and their lines from scratch (no staging)."""
        g = self.topology.graph
        self._rooms = self.semantics.rooms(g)
        self._room_lines = {r.id: rdf.room_lines(self.minter, r, self.semantics.classes, self._class_iris)
                            for r in self._rooms}
        self._region_lines = {rid: rdf.region_lines(self.minter, g, rid, places)
                              for rid, places in rdf.navigation_regions(g).items()}
        self._rooms_dirty = self._regions_dirty = False

    def _write_all(self) -> None:
        """Replace the store's ABox graph by a fresh rendering (and load the TBox)."""
        self.store.load_tbox()
        self._derive_all()
        self.store.replace_graph(self.graph_iri, self._render_all())

    def __repr__(self) -> str:
        g = self.topology.graph
        return (f"KnowledgeBase({self.kb_id!r}: {len(self.topology.places())} places, "
                f"{len(self.topology.placeholders())} placeholders, {g.number_of_edges()} paths, "
                f"{len(self.semantics)} with semantics, store {self.store.name})")

    # -- read access -------------------------------------------------------------------------
    @property
    def graph(self):
        """The topological layer's networkx graph (read it; change it through the API)."""
        return self.topology.graph

    @property
    def grids(self) -> Mapping[int, np.ndarray]:
        """Place id -> its peripersonal grid ((56, 21) uint8, read-only)."""
        from types import MappingProxyType

        return MappingProxyType(self._grids)

    @property
    def grid_headings(self) -> Mapping[int, float]:
        """Place id -> the heading [rad] its grid is expressed in (column 0)."""
        from types import MappingProxyType

        return MappingProxyType(self._headings)

    @property
    def pose(self) -> Pose2D | None:
        return self._pose

    @property
    def metadata(self) -> Mapping:
        from types import MappingProxyType

        return MappingProxyType(self._metadata)

    def rooms(self) -> list[Room]:
        """The current rooms (recomputed if the layers changed)."""
        self._refresh_derived()
        return list(self._rooms)

    # -- rendering ---------------------------------------------------------------------------
    def _render(self, key: tuple) -> list[str]:
        kind = key[0]
        g = self.topology.graph
        if kind == "node":
            return rdf.node_lines(self.minter, g, key[1]) if key[1] in g else []
        if kind == "path":
            return rdf.path_lines(self.minter, g, key[1], key[2]) if g.has_edge(key[1], key[2]) else []
        if kind == "sem":
            return rdf.semantic_lines(self.minter, self.semantics, key[1], self._class_iris)
        if kind == "grid":
            cells = self._grids.get(key[1])
            return [] if cells is None else rdf.grid_lines(self.minter, key[1], cells)
        if kind == "robot":
            return rdf.robot_lines(self.minter, self._pose, self.topology.current_place)
        if kind == "kb":
            return rdf.kb_lines(self.minter, self.semantics.novelty_threshold)
        raise InvalidInputError(f"unknown entity {key!r}")  # pragma: no cover

    def _render_all(self) -> list[str]:
        out: list[str] = []
        for key in rdf.entity_keys(self.topology.graph, self.semantics, self._grids, []):
            out += self._render(key)
        for lines in self._room_lines.values():
            out += lines
        for lines in self._region_lines.values():
            out += lines
        return out

    def rendered_lines(self) -> set[str]:
        """A fresh rendering of the whole ABox from the Python layers (rooms recomputed)."""
        return set(rdf.abox_lines(self.kb_id, self.topology, self.semantics, self._grids, self._pose))

    def rdf_lines(self) -> set[str]:
        """The ABox graph as the store holds it (after a flush), as canonical N-Triples lines."""
        self.flush()
        return self.store.graph_lines(self.graph_iri)

    def in_step(self) -> bool:
        """Whether the store's ABox equals a fresh rendering of the layers."""
        return self.rdf_lines() == self.rendered_lines()

    def sync(self) -> int:
        """Bring the store in step with the layers after changes that bypassed the API.

        Returns:
            The number of triples added or removed.
        """
        self._pending_del.clear()
        self._pending_ins.clear()
        self._derive_all()
        current = self.store.graph_lines(self.graph_iri)
        fresh = set(self._render_all())
        delete, insert = current - fresh, fresh - current
        self.store.apply(self.graph_iri, sorted(delete), sorted(insert))
        return len(delete) + len(insert)

    # -- write-through machinery --------------------------------------------------------------
    def _stage(self, before: set[str], after: set[str]) -> None:
        for line in before - after:
            if line in self._pending_ins:
                self._pending_ins.discard(line)
            else:
                self._pending_del.add(line)
        for line in after - before:
            if line in self._pending_del:
                self._pending_del.discard(line)
            else:
                self._pending_ins.add(line)

    @contextlib.contextmanager
    def _tracking(self, keys: Iterable[tuple], *, rooms: bool = False, regions: bool = False):
        keys = set(keys)
        before: set[str] = set()
        for k in keys:
            before.update(self._render(k))
        extra: set[tuple] = set()
        try:
            yield extra
        finally:
            after: set[str] = set()
            for k in keys | extra:
                after.update(self._render(k))
            self._stage(before, after)
            if rooms:
                self._rooms_dirty = True
            if regions:
                self._regions_dirty = True
        if self._batch_depth == 0 and self.autoflush:
            self.flush()

    def _incident(self, n: int) -> list[tuple]:
        return [("path", *sorted((n, m))) for m in self.topology.graph.neighbors(n)]

    def _refresh_derived(self) -> None:
        """Recompute rooms and regions if what they depend on changed; stage the difference."""
        g = self.topology.graph
        if self._rooms_dirty:
            rooms = self.semantics.rooms(g)
            lines = {r.id: rdf.room_lines(self.minter, r, self.semantics.classes, self._class_iris) for r in rooms}
            self._stage({ln for ls in self._room_lines.values() for ln in ls},
                        {ln for ls in lines.values() for ln in ls})
            self._rooms, self._room_lines = rooms, lines
            self._rooms_dirty = False
        if self._regions_dirty:
            lines = {rid: rdf.region_lines(self.minter, g, rid, places)
                     for rid, places in rdf.navigation_regions(g).items()}
            self._stage({ln for ls in self._region_lines.values() for ln in ls},
                        {ln for ls in lines.values() for ln in ls})
            self._region_lines = lines
            self._regions_dirty = False

    def flush(self) -> None:
        """Send the pending changes (and recomputed rooms and regions) to the store in one update."""
        self._refresh_derived()
        if not self._pending_del and not self._pending_ins:
            return
        # sorted: deterministic update text; on a failure the changes stay pending
        self.store.apply(self.graph_iri, sorted(self._pending_del), sorted(self._pending_ins))
        self._pending_del.clear()
        self._pending_ins.clear()

    @contextlib.contextmanager
    def batch(self):
        """Group mutations: the store gets them in one update when the outermost block ends.

        Examples:
            >>> kb = KnowledgeBase("batch")
            >>> with kb.batch():
            ...     ids = [kb.add_place((0.8 * i, 0.0)) for i in range(3)]
            ...     kb.add_path(ids[0], ids[1], 1.0)
            >>> len(kb.path_affordances(ids[0]))
            1
        """
        self._batch_depth += 1
        try:
            yield self
        finally:
            self._batch_depth -= 1
        if self._batch_depth == 0:
            self.flush()

    # -- validation --------------------------------------------------------------------------
    def _require_node(self, n) -> int:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise InvalidInputError(f"a node id must be an integer, got {n!r}")
        n = int(n)
        if n not in self.topology.graph:
            raise InvalidInputError(f"node {n} is not in the topological layer")
        return n

    def _require_place(self, n, what: str) -> int:
        n = self._require_node(n)
        kind = self.topology.graph.nodes[n]["kind"]
        if kind != "place":
            raise InvalidInputError(f"{what} belongs to a place; node {n} is a {kind}")
        return n

    def _set_meta(self, key, value) -> None:
        if not isinstance(key, str):
            raise InvalidInputError(f"metadata keys must be text, got {key!r}")
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"metadata {key!r} must be JSON-serialisable: {exc}") from None
        self._metadata[key] = json.loads(json.dumps(value))

    # -- topological mutations -----------------------------------------------------------------
    def _add_node(self, kind: str, xy, lattice) -> int:
        try:
            x, y = (float(v) for v in np.asarray(xy, dtype=float).reshape(2))
        except (TypeError, ValueError):
            raise InvalidInputError(f"xy must be (x [m], y [m]), got {xy!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidInputError(f"xy must be finite, got {(x, y)}")
        if lattice is None:
            ij = tuple(int(v) for v in self.topology.lattice.index_of([[x, y]])[0])
        else:
            try:
                ij = tuple(int(v) for v in lattice)
            except (TypeError, ValueError):
                raise InvalidInputError(f"lattice must be (i, j) integers, got {lattice!r}") from None
            if len(ij) != 2:
                raise InvalidInputError(f"lattice must be (i, j), got {lattice!r}")
        other = self.topology.node_at_lattice(ij)
        if other is not None:
            raise InvalidInputError(f"lattice cell {ij} already holds node {other} (one node per cell)")
        with self._tracking((), regions=kind == "place") as extra:
            n = self.topology.add_node(kind, (x, y), ij)
            extra.add(("node", n))
        return n

    def add_place(self, xy, *, lattice=None) -> int:
        """Add a place at xy [m] (in lattice cell ``lattice``, default: the cell of xy).

        Raises:
            InvalidInputError: the cell already holds a node, or xy is not finite.
        """
        return self._add_node("place", xy, lattice)

    def add_placeholder(self, xy, *, lattice=None) -> int:
        """Add a placeholder at xy [m]; see :meth:`add_place`."""
        return self._add_node("placeholder", xy, lattice)

    def add_path(self, a: int, b: int, probability: float, *, length_m: float | None = None,
                 travelled: bool = False) -> None:
        """Add a path between two nodes of neighbouring lattice cells (not two placeholders).

        Args:
            a, b: node ids.
            probability: navigability in [0, 1].
            length_m: [m] (default: the straight-line distance).
            travelled: whether the robot drove along it.

        Raises:
            InvalidInputError: a node is missing, the cells are not neighbours, both are
                placeholders, the path exists, or a value is out of range.
        """
        a, b = self._require_node(a), self._require_node(b)
        g = self.topology.graph
        if a == b:
            raise InvalidInputError(f"a path joins two different nodes, got {a} twice")
        if g.has_edge(a, b):
            raise InvalidInputError(f"the path {a}-{b} exists already (use set_path)")
        if g.nodes[a]["kind"] == "placeholder" and g.nodes[b]["kind"] == "placeholder":
            raise InvalidInputError(f"nodes {a} and {b} are both placeholders; a path has a place at one end")
        ia, ib = g.nodes[a]["lattice"], g.nodes[b]["lattice"]
        if max(abs(ia[0] - ib[0]), abs(ia[1] - ib[1])) != 1:
            raise InvalidInputError(f"nodes {a} {ia} and {b} {ib} are not in neighbouring lattice cells")
        p = self._check_probability(probability)
        length = (float(np.linalg.norm(np.subtract(g.nodes[a]["xy"], g.nodes[b]["xy"])))
                  if length_m is None else self._check_length(length_m))
        with self._tracking([("path", *sorted((a, b)))], rooms=True, regions=True):
            self.topology.add_path(a, b, p, length)
            g.edges[a, b]["travelled"] = bool(travelled)

    @staticmethod
    def _check_probability(p) -> float:
        p = float(p)
        if not (0.0 <= p <= 1.0):
            raise InvalidInputError(f"probability must be in [0, 1], got {p!r}")
        return p

    @staticmethod
    def _check_length(v) -> float:
        v = float(v)
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInputError(f"length_m must be finite and >= 0, got {v!r}")
        return v

    def set_path(self, a: int, b: int, *, probability: float | None = None, travelled: bool | None = None,
                 length_m: float | None = None) -> None:
        """Change a path's probability, travelled flag or length."""
        a, b = self._require_node(a), self._require_node(b)
        g = self.topology.graph
        if not g.has_edge(a, b):
            raise InvalidInputError(f"there is no path {a}-{b}")
        p = None if probability is None else self._check_probability(probability)
        length = None if length_m is None else self._check_length(length_m)
        with self._tracking([("path", *sorted((a, b)))]):
            e = g.edges[a, b]
            if p is not None:
                e["probability"] = p
            if travelled is not None:
                e["travelled"] = bool(travelled)
            if length is not None:
                e["length_m"] = length

    def remove_path(self, a: int, b: int) -> None:
        """Remove a path."""
        a, b = self._require_node(a), self._require_node(b)
        if not self.topology.graph.has_edge(a, b):
            raise InvalidInputError(f"there is no path {a}-{b}")
        with self._tracking([("path", *sorted((a, b)))], rooms=True, regions=True):
            self.topology.remove_path(a, b)

    def promote(self, placeholder: int) -> None:
        """Turn a placeholder into a place (the robot reached it); its IRI stays."""
        n = self._require_node(placeholder)
        if self.topology.graph.nodes[n]["kind"] != "placeholder":
            raise InvalidInputError(f"node {n} is a place already, not a placeholder")
        with self._tracking([("node", n), *self._incident(n)], regions=True):
            self.topology.promote(n)

    def remove_node(self, n: int) -> None:
        """Remove a node with its paths, grid and semantics."""
        n = self._require_node(n)
        keys = [("node", n), ("sem", n), ("grid", n), ("robot",), *self._incident(n)]
        with self._tracking(keys, rooms=True, regions=True):
            self.semantics.remove(n)
            self._grids.pop(n, None)
            self._headings.pop(n, None)
            self.topology.remove_node(n)
            if self.topology.current_place == n:
                self.topology.current_place = None

    def move_nodes(self, positions: Mapping[int, object]) -> None:
        """Move nodes to new positions [m] (``{node: (x, y)}``; what a SLAM correction of the
        poses they are anchored to asks; :meth:`TopologicalLayer.move_node`), in one update."""
        moves = {}
        for n, xy in positions.items():
            n = self._require_node(n)
            try:
                x, y = (float(v) for v in np.asarray(xy, dtype=float).reshape(2))
            except (TypeError, ValueError):
                raise InvalidInputError(f"node {n}: xy must be (x [m], y [m]), got {xy!r}") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InvalidInputError(f"node {n}: xy must be finite, got {(x, y)}")
            moves[n] = (x, y)
        keys = {("node", n) for n in moves}
        for n in moves:
            keys.update(self._incident(n))
        with self._tracking(keys):
            for n, xy in moves.items():
                self.topology.move_node(n, xy)

    def set_current_place(self, place: int | None) -> None:
        """Set the place the robot is at (None: unknown)."""
        if place is not None:
            place = self._require_place(place, "the robot's current place")
        with self._tracking([("robot",)]):
            self.topology.current_place = place

    def update_topology(self, window, robot_xy) -> UpdateReport:
        """One update of the topological layer (:meth:`TopologicalLayer.update`), written through.

        Args:
            window: the perceptual window (an :class:`~dashkb.perception.maps.OccupancyMap`).
            robot_xy: the robot position (x [m], y [m]).
        """
        g = self.topology.graph
        x0, x1, y0, y1 = window.extent
        near = [n for n, d in g.nodes(data=True) if x0 <= d["xy"][0] <= x1 and y0 <= d["xy"][1] <= y1]
        if self.topology.current_place is not None and self.topology.current_place in g:
            near.append(self.topology.current_place)
        near += self.topology.drive_nodes(robot_xy)  # the cells the robot crossed since its place
        keys = {("robot",)}
        for n in near:
            keys.add(("node", n))
            keys.update(self._incident(n))
        with self._tracking(keys, rooms=True, regions=True) as extra:
            rep = self.topology.update(window, robot_xy)
            for n in rep.new_places + rep.new_placeholders:
                extra.add(("node", n))
                extra.update(self._incident(n))
            for a, b in rep.new_paths:
                extra.add(("path", *sorted((a, b))))
        return rep

    # -- peripersonal, semantic, robot ---------------------------------------------------------
    def set_grid(self, place: int, grid) -> None:
        """Set a place's peripersonal grid ((56, 21) uint8 array or PolarGrid)."""
        place = self._require_place(place, "a peripersonal grid")
        cells, heading = _check_grid(place, grid)
        with self._tracking([("grid", place)]):
            self._grids[place] = cells
            self._headings[place] = heading

    def set_semantics(self, place: int, probabilities, log_likelihood: float) -> None:
        """Set a place's category distribution (semantic layer's class order) and log-likelihood."""
        place = self._require_place(place, "semantics")
        with self._tracking([("sem", place)], rooms=True):
            self.semantics.set(place, probabilities, log_likelihood)

    def clear_semantics(self, place: int) -> None:
        """Forget a place's semantics."""
        place = self._require_node(place)
        with self._tracking([("sem", place)], rooms=True):
            self.semantics.remove(place)

    def update_semantics(self, model, places: Iterable[int] | None = None, *, class_names=None,
                         unknown: str = "value") -> list[int]:
        """Classify places from their grids with a DGSM-like model (duck-typed: ``classes_``,
        ``predict_proba``, ``score_samples``; see :func:`~dashkb.abox.semantic.semantics_from_model`).

        Args:
            model: the fitted model.
            places: the places (default: every place with a grid).
            class_names: the keys of integer class labels (default: the ontology's known
                classes, the DGSM's convention).
            unknown: how the posterior reads UNKNOWN cells: ``"value"`` (as trained),
                ``"marginalise"`` or ``"both"`` (see :func:`~dashkb.abox.semantic.semantics_from_model`).

        Returns:
            The ids updated.
        """
        ids = sorted(self._grids) if places is None else [self._require_place(p, "semantics") for p in places]
        missing = [p for p in ids if p not in self._grids]
        if missing:
            raise InvalidInputError(f"places {missing[:10]} have no peripersonal grid")
        with self._tracking([("sem", p) for p in ids], rooms=True):
            self.semantics.update_from_model(model, {p: self._grids[p] for p in ids}, class_names=class_names,
                                             unknown=unknown)
        return ids

    def set_novelty_threshold(self, threshold: float) -> None:
        """Change the novelty threshold (re-flags every place and room)."""
        keys = [("kb",)] + [("sem", p) for p in self.semantics.places()]
        with self._tracking(keys, rooms=True):
            self.semantics.set_novelty_threshold(threshold)

    def set_pose(self, pose) -> None:
        """Set the robot pose (Pose2D or (x [m], y [m], theta [rad]), or None)."""
        pose = _as_pose(pose)
        with self._tracking([("robot",)]):
            self._pose = pose

    def set_metadata(self, key: str, value) -> None:
        """Set one JSON-serialisable metadata entry (kept in the saved manifest, not in RDF)."""
        self._set_meta(key, value)

    # -- queries -----------------------------------------------------------------------------
    def query(self, name: str, *args, **kwargs) -> QueryResult:
        """Run a named query (:data:`~dashkb.abox.queries.NAMED_QUERIES`) with its arguments.

        Raises:
            InvalidInputError: unknown query or an argument that breaks its rule.
        """
        self.flush()
        graphs = [self.graph_iri, TBOX_GRAPH]
        return run_named(name, args, kwargs, self.minter.node,
                         lambda text: self.store.query(text, default_graphs=graphs))

    def places_of_category(self, category: str, min_probability: float = 0.5) -> QueryResult:
        """Places whose probability of ``category`` (a class key) is at least ``min_probability``:
        columns place, probability, x, y (most probable first)."""
        return self.query("places_of_category", category, min_probability)

    def placeholders_reachable(self, place: int, max_hops: int | None = None) -> QueryResult:
        """Placeholders reachable from a place over navigation paths: columns placeholder, via
        (the place the exploration path leaves from), path_probability (of that path), hops
        and probability (the best product of path probabilities over chains of at most
        ``max_hops`` paths; None when ``max_hops`` is None: any number of paths), x, y."""
        return self.query("placeholders_reachable", place, max_hops)

    def path_affordances(self, place: int) -> QueryResult:
        """The paths at a node: columns path (IRI), neighbour, kind (of the neighbour),
        affordance (navigation / exploration), probability, travelled, length, view."""
        return self.query("path_affordances", place)

    def novel_places(self) -> QueryResult:
        """Places of novel categories: columns place, log_likelihood, x, y, affordance (the IRI
        of its human-interaction affordance)."""
        return self.query("novel_places")

    def room_categories(self, category: str | None = None) -> QueryResult:
        """Rooms: columns room, category (most likely), probability, places, novel."""
        return self.query("rooms", category)

    def place_categories(self, place: int) -> QueryResult:
        """A place's category distribution: columns category, probability, most_likely."""
        return self.query("place_categories", place)

    def sparql(self, text: str, *, source: str | None = None, allow_service: bool = False) -> QueryResult:
        """Run a raw, read-only SPARQL query over the ABox and the TBox (prefixes dash, rdf,
        rdfs, owl, xsd, skos predeclared). A ``SERVICE`` clause (a request to another server)
        is refused unless ``allow_service``.

        Raises:
            RefusedError: the query calls a ``SERVICE`` and ``allow_service`` is false.
            InvalidInputError / FileFormatError (with ``source``): the query does not parse; the
                message is the parser's, with its line.
            StoreError: an allowed ``SERVICE`` call failed.
        """
        from dashkb.abox.store import refuse_service

        if not isinstance(text, str):
            raise InvalidInputError(f"a SPARQL query must be text, got {type(text).__name__}")
        if not allow_service:
            refuse_service(text, source=source)
        self.flush()
        return self.store.query(text, default_graphs=[self.graph_iri, TBOX_GRAPH], source=source)

    def sparql_file(self, path: str | os.PathLike, *, allow_service: bool = False) -> QueryResult:
        """Run the SPARQL query in a file (see :meth:`sparql`).

        Raises:
            DataNotFoundError: the file is absent.
            FileFormatError: it is not UTF-8 text or does not parse (message with file and line).
        """
        p = Path(path)
        if not p.is_file():
            raise DataNotFoundError(f"no SPARQL file {p}")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise FileFormatError(f"not UTF-8 text: {exc}", path=str(p)) from None
        return self.sparql(text, source=str(p), allow_service=allow_service)

    def rdflib_graph(self):
        """The ABox as an rdflib ``Graph`` over the embedded Oxigraph store (oxrdflib), for code
        that wants rdflib's API. Read it only: changes made through it bypass the layers."""
        if not isinstance(self.store, EmbeddedStore):
            raise InvalidInputError("rdflib_graph() needs the embedded store; use sparql() with a remote store")
        import rdflib
        from oxrdflib import OxigraphStore

        self.flush()
        return rdflib.Graph(store=OxigraphStore(store=self.store.store), identifier=rdflib.URIRef(self.graph_iri))

    # -- save / load -------------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        g = self.topology.graph
        nodes = list(g.nodes(data=True))
        edges = list(g.edges(data=True))
        sem_ids, sem_p, sem_ll, sem_novel = self.semantics.arrays()
        grid_ids = np.array(sorted(self._grids), dtype=np.int64)
        shape = _grid_shape()
        return {
            "node_ids": np.array([n for n, _ in nodes], dtype=np.int64),
            "node_kind": np.array([_KINDS.index(d["kind"]) for _, d in nodes], dtype=np.uint8),
            "node_xy": np.array([d["xy"] for _, d in nodes], dtype=np.float64).reshape(-1, 2),
            "node_lattice": np.array([d["lattice"] for _, d in nodes], dtype=np.int64).reshape(-1, 2),
            "node_created": np.array([d["created"] for _, d in nodes], dtype=np.int64),
            "node_visited": np.array([-1 if d["visited"] is None else d["visited"] for _, d in nodes], dtype=np.int64),
            "edge_ends": np.array([(a, b) for a, b, _ in edges], dtype=np.int64).reshape(-1, 2),
            "edge_probability": np.array([d["probability"] for *_, d in edges], dtype=np.float64),
            "edge_travelled": np.array([d["travelled"] for *_, d in edges], dtype=bool),
            "edge_length": np.array([d["length_m"] for *_, d in edges], dtype=np.float64),
            "edge_views": np.array([(d.get("views", {}).get(a, -1), d.get("views", {}).get(b, -1))
                                    for a, b, d in edges], dtype=np.int64).reshape(-1, 2),
            "sem_ids": sem_ids,
            "sem_probabilities": sem_p,
            "sem_log_likelihood": sem_ll,
            "sem_novel": sem_novel,
            "grid_ids": grid_ids,
            "grids": np.array([self._grids[i] for i in grid_ids], dtype=np.uint8).reshape(-1, *shape),
            "grid_headings": np.array([self._headings[i] for i in grid_ids], dtype=np.float64),
        }

    def _manifest(self) -> dict:
        t = self.topology
        s = self.semantics
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "kb_id": self.kb_id,
            "saved_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "counts": {"places": len(t.places()), "placeholders": len(t.placeholders()),
                       "paths": t.graph.number_of_edges(), "semantics": len(s), "grids": len(self._grids),
                       "rooms": len(self.rooms())},
            "topology": {"origin": list(t.lattice.origin), "params": _dataclass_to_json(t.params),
                         "step": int(t.step), "next_id": int(t.next_id),
                         "current_place": t.current_place, "graph_attributes": dict(t.graph.graph)},
            "semantics": {"classes": list(s.classes), "novelty_threshold": s.novelty_threshold,
                          "doorway_class": s.doorway_class, "room_novel_share": s.room_novel_share},
            "pose": None if self._pose is None else [self._pose.x, self._pose.y, self._pose.theta],
            "metadata": self._metadata,
            "files": {},
        }

    def save(self, directory: str | os.PathLike) -> Path:
        """Save to one directory, atomically (see the module docstring).

        Args:
            directory: the folder; an existing saved knowledge base there is replaced.

        Returns:
            The directory.

        Raises:
            InvalidInputError: ``directory`` exists and is not a saved knowledge base (it is not
                overwritten).
        """
        self.flush()
        target = Path(directory)
        if target.exists() and (not target.is_dir() or (any(target.iterdir())
                                                        and not (target / _MANIFEST).is_file())):
            raise InvalidInputError(f"{target} exists and is not a saved knowledge base; not overwriting it")
        parent = target.parent
        parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_new_dirs(target)
        new = parent / f".{target.name}.new-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        new.mkdir()
        try:
            self._write_version(new)
            _swap_into_place(new, target)
        except BaseException:
            shutil.rmtree(new, ignore_errors=True)
            raise
        if target.exists() and not any(target.iterdir()):  # pragma: no cover - defensive
            raise FileFormatError("the saved directory is empty", path=str(target))
        return target

    def _write_version(self, folder: Path) -> None:
        manifest = self._manifest()
        buf = io.BytesIO()
        np.savez_compressed(buf, **self._arrays())
        with open(folder / _LAYERS, "wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        self.store.dump_graph(self.graph_iri, folder / _ABOX)
        _fsync_file(folder / _ABOX)
        for name in (_LAYERS, _ABOX):
            manifest["files"][name] = {"sha256": _sha256(folder / name), "bytes": (folder / name).stat().st_size}
        with open(folder / _MANIFEST, "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=2, allow_nan=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(folder)

    @staticmethod
    def _resolve_saved(directory: Path) -> Path:
        if (directory / _MANIFEST).is_file():
            return directory
        old = _old_dir(directory)
        if not directory.exists() and (old / _MANIFEST).is_file():
            warnings.warn(f"{directory} is absent; loading the previous version left by an interrupted save "
                          f"({old})", RuntimeWarning, stacklevel=3)
            return old
        if directory.is_dir():
            raise FileFormatError(f"no {_MANIFEST}: not a saved knowledge base", path=str(directory))
        raise DataNotFoundError(f"no saved knowledge base at {directory}")

    @classmethod
    def load(cls, directory: str | os.PathLike, *, store=None, verify_rdf: bool = True,
             autoflush: bool = True) -> KnowledgeBase:
        """Load a saved knowledge base.

        Args:
            directory: the folder written by :meth:`save`.
            store: the store to put the RDF view in (default: a new in-memory embedded store);
                its ABox graph is replaced.
            verify_rdf: check that the saved RDF equals a fresh rendering of the saved layers.
            autoflush: see the class.

        Raises:
            DataNotFoundError: no saved knowledge base there.
            FileFormatError: the manifest's format or version is not this one, a file is missing
                or its checksum differs, an array has the wrong shape, or (``verify_rdf``) the RDF
                does not match the layers. The message names the file.
        """
        from dashkb.abox.kb_checks import check_manifest

        folder = cls._resolve_saved(Path(directory))
        mpath = folder / _MANIFEST
        try:
            manifest = json.loads(mpath.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise FileFormatError(f"not a JSON manifest: {exc}", path=str(mpath)) from None
        except OSError as exc:
            raise FileFormatError(f"cannot read the manifest: {exc.strerror or exc}", path=str(mpath)) from None
        if not isinstance(manifest, dict):
            raise FileFormatError(f"the manifest must be a JSON object, got {type(manifest).__name__}",
                                  path=str(mpath))
        if manifest.get("format") != FORMAT_NAME:
            raise FileFormatError(f"format is {manifest.get('format')!r}, expected {FORMAT_NAME!r}", path=str(mpath))
        if manifest.get("version") != FORMAT_VERSION:
            raise FileFormatError(f"version {manifest.get('version')!r} is not supported (this dashkb reads "
                                  f"version {FORMAT_VERSION})", path=str(mpath))
        for name in (_LAYERS, _ABOX):
            if not (folder / name).is_file():
                raise FileFormatError(f"{name} is missing", path=str(folder))
        check_manifest(manifest, mpath, (_LAYERS, _ABOX))
        for name in (_LAYERS, _ABOX):
            p = folder / name
            if _sha256(p) != manifest["files"][name]["sha256"]:
                raise FileFormatError("checksum differs from the manifest's: the file is damaged", path=str(p))
        try:
            kb = cls._from_saved(folder, manifest, store, autoflush)
        except FileFormatError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as exc:
            raise FileFormatError(f"inconsistent saved knowledge base: {type(exc).__name__}: {exc}",
                                  path=str(folder)) from None
        kb.store.load_tbox()
        kb.store.load_graph(kb.graph_iri, folder / _ABOX)
        if verify_rdf:
            try:
                text = (folder / _ABOX).read_text(encoding="utf-8")
            except UnicodeDecodeError as exc:
                raise FileFormatError(f"not UTF-8 N-Triples: {exc}", path=str(folder / _ABOX)) from None
            saved = {ln for ln in text.splitlines() if ln.strip()}
            fresh = set(kb._render_all())
            if saved != fresh:
                raise FileFormatError(f"the RDF view does not match the layers: {len(saved - fresh)} saved triples "
                                      f"not rendered, {len(fresh - saved)} rendered triples not saved",
                                      path=str(folder / _ABOX))
        return kb

    @classmethod
    def _from_saved(cls, folder: Path, manifest: dict, store, autoflush: bool) -> KnowledgeBase:
        from dashkb.abox.kb_checks import read_layers

        lpath = folder / _LAYERS
        a = read_layers(lpath, n_kinds=len(_KINDS), n_classes=len(manifest["semantics"]["classes"]),
                        grid_shape=_grid_shape())
        topo_m = manifest["topology"]
        params = _dataclass_from_json(TopologyParams(), topo_m["params"])
        topo = TopologicalLayer(origin=tuple(topo_m["origin"]), params=params)
        g = topo.graph
        g.graph.update(topo_m.get("graph_attributes", {}))
        n_nodes = a["node_ids"].shape[0]
        for name, shape in (("node_kind", (n_nodes,)), ("node_xy", (n_nodes, 2)), ("node_lattice", (n_nodes, 2)),
                            ("node_created", (n_nodes,)), ("node_visited", (n_nodes,))):
            if a[name].shape != shape:
                raise FileFormatError(f"{name} has shape {a[name].shape}, expected {shape}", path=str(lpath))
        for i in range(n_nodes):
            n = int(a["node_ids"][i])
            visited = int(a["node_visited"][i])
            ij = (int(a["node_lattice"][i, 0]), int(a["node_lattice"][i, 1]))
            g.add_node(n, kind=_KINDS[int(a["node_kind"][i])],
                       xy=(float(a["node_xy"][i, 0]), float(a["node_xy"][i, 1])), lattice=ij,
                       created=int(a["node_created"][i]), visited=None if visited < 0 else visited)
        n_edges = a["edge_ends"].shape[0]
        for i in range(n_edges):
            u, v = (int(x) for x in a["edge_ends"][i])
            views = {}
            for end, k in ((u, int(a["edge_views"][i, 0])), (v, int(a["edge_views"][i, 1]))):
                if k >= 0:
                    views[end] = k
            g.add_edge(u, v, probability=float(a["edge_probability"][i]), travelled=bool(a["edge_travelled"][i]),
                       length_m=float(a["edge_length"][i]), views=views)
        topo.reindex(int(topo_m["next_id"]))
        topo.step = int(topo_m["step"])
        cur = topo_m["current_place"]
        topo.current_place = None if cur is None else int(cur)
        sm = manifest["semantics"]
        k = len(sm["classes"])
        sem = SemanticLayer.from_arrays(sm["classes"], a["sem_ids"], a["sem_probabilities"].reshape(-1, k),
                                        a["sem_log_likelihood"], novelty_threshold=float(sm["novelty_threshold"]),
                                        doorway_class=sm["doorway_class"], room_novel_share=sm["room_novel_share"])
        grid_ids = [int(i) for i in a["grid_ids"]]
        grids = {i: a["grids"][k] for k, i in enumerate(grid_ids)}
        headings = {i: float(a["grid_headings"][k]) for k, i in enumerate(grid_ids)}
        kb = cls.__new__(cls)
        kb._setup(manifest["kb_id"], topo, sem, grids, headings, manifest.get("pose"),
                  manifest.get("metadata"), store, autoflush)
        kb._derive_all()
        return kb
