"""Saving and loading a :class:`~dashkb.abox.kb.KnowledgeBase`: one folder written atomically.

The folder holds ``manifest.json`` (format name and version, ids, parameters, SHA-256 of the
other files), ``layers.npz`` (the numeric layers, no pickles) and ``abox.nt`` (the RDF view as
N-Triples). It is replaced whole by :func:`dashkb.perception.io.atomic_write_dir`: a crash at
any point leaves a loadable version, and :meth:`Persistence.load` falls back to the previous one
(``.NAME.old``) that an interrupted swap left. The content checks of a loaded folder are in
:mod:`dashkb.abox.kb_checks`.

:class:`Persistence` is a part of the knowledge base, not a class of its own: it reads the
state :class:`~dashkb.abox.kb.KnowledgeBase` sets up and builds one through its ``_setup``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dashkb.abox.semantic import SemanticLayer
from dashkb.abox.topological import TopologicalLayer, TopologyParams
from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.io import atomic_write_dir, fsync_path, previous_version, sha256_file, write_synced

if TYPE_CHECKING:
    from dashkb.abox.kb import KnowledgeBase

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "Persistence", "grid_shape"]

#: The ``format`` of a saved knowledge base's manifest.
FORMAT_NAME = "dashkb.knowledge_base"
#: Its version; :meth:`Persistence.load` refuses others.
FORMAT_VERSION = 1
_MANIFEST, _LAYERS, _ABOX = "manifest.json", "layers.npz", "abox.nt"
_KINDS = ("place", "placeholder")


def grid_shape() -> tuple[int, int]:
    """The shape of a place's peripersonal grid: (angles, rings) of :mod:`dashkb.perception.polar`."""
    from dashkb.perception.polar import N_ANGLES, N_RINGS

    return (N_ANGLES, N_RINGS)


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



class Persistence:
    """Save and load of the knowledge base (see the module docstring)."""

    def _arrays(self) -> dict[str, np.ndarray]:
        g = self.topology.graph
        nodes = list(g.nodes(data=True))
        edges = list(g.edges(data=True))
        sem_ids, sem_p, sem_ll, sem_novel = self.semantics.arrays()
        grid_ids = np.array(sorted(self._grids), dtype=np.int64)
        shape = grid_shape()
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
        atomic_write_dir(target, self._write_version)
        if target.exists() and not any(target.iterdir()):  # pragma: no cover - defensive
            raise FileFormatError("the saved directory is empty", path=str(target))
        return target

    def _write_version(self, folder: Path) -> None:
        manifest = self._manifest()
        buf = io.BytesIO()
        np.savez_compressed(buf, **self._arrays())
        write_synced(folder / _LAYERS, lambda f: f.write(buf.getbuffer()))
        self.store.dump_graph(self.graph_iri, folder / _ABOX)
        fsync_path(folder / _ABOX)
        for name in (_LAYERS, _ABOX):
            manifest["files"][name] = {"sha256": sha256_file(folder / name), "bytes": (folder / name).stat().st_size}
        text = json.dumps(manifest, indent=2, allow_nan=True) + "\n"
        write_synced(folder / _MANIFEST, lambda f: f.write(text.encode("utf-8")))

    @staticmethod
    def _resolve_saved(directory: Path) -> Path:
        if (directory / _MANIFEST).is_file():
            return directory
        old = previous_version(directory)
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
            if sha256_file(p) != manifest["files"][name]["sha256"]:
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
                        grid_shape=grid_shape())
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
