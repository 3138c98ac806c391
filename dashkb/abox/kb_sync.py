"""The RDF synchronisation of a :class:`~dashkb.abox.kb.KnowledgeBase`: rendering its entities
as N-Triples lines (:mod:`dashkb.abox.rdf`), the write-through diffing, derived rooms and
navigation regions, batches, flush and :meth:`~RdfSync.sync`.

:class:`RdfSync` is a part of the knowledge base, not a class of its own: it works on the state
:class:`~dashkb.abox.kb.KnowledgeBase` sets up (the layers, the grids, the pose, the store and
the pending differences).

**Write-through.** A mutation runs inside :meth:`RdfSync._tracking` with the keys of the
entities it touches: they are rendered before and after the change, and the difference is
staged (a line deleted then inserted again cancels out). Outside a batch, with ``autoflush``,
the staged difference goes to the store at once, in one update. Rooms and regions are
recomputed only when a mutation marked them dirty, before the next write or read.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable

from dashkb.abox import rdf
from dashkb.errors import InvalidInputError

__all__ = ["RdfSync"]


class RdfSync:
    """The knowledge base's RDF view kept in step with its Python layers (see the module docstring)."""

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
            >>> from dashkb.abox.kb import KnowledgeBase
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
