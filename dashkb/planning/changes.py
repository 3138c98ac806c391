"""Knowledge-base change detection: what changed since a snapshot that matters to a plan.

The loop replans when :func:`kb_changes` reports something: new placeholders or places, a
path of the remaining plan removed or its probability changed by at least
``probability_change``, a node of the remaining plan gone, or the semantics of a place of the
remaining plan changed.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from dashkb.planning.solve import PlanStep
from dashkb.planning.view import node_name

__all__ = ["KbSnapshot", "kb_snapshot", "kb_changes"]


@dataclass(frozen=True)
class KbSnapshot:
    """What :func:`kb_changes` compares: node kinds, path probabilities, top categories and novelty."""

    kinds: dict
    paths: dict
    semantics: dict


def kb_snapshot(kb) -> KbSnapshot:
    """The knowledge base's state as :func:`kb_changes` compares it."""
    g = kb.topology.graph
    sem = kb.semantics
    kinds = {int(n): d["kind"] for n, d in g.nodes(data=True)}
    paths = {(min(a, b), max(a, b)): float(d["probability"]) for a, b, d in g.edges(data=True)}
    tops = {}
    for p in sem.places():
        s = sem.get(p)
        tops[int(p)] = (int(np.argmax(s.probabilities)), bool(s.novel))
    return KbSnapshot(kinds, paths, tops)


def kb_changes(before: KbSnapshot, kb, remaining: Iterable[PlanStep] = (), *, target: int | None = None,
               probability_change: float = 0.3, new_nodes: bool = True) -> list[str]:
    """What changed in the knowledge base since a snapshot that matters to a plan (see the
    module docstring); [] when nothing did. ``target`` is the node the last action went to
    (its promotion from placeholder to place is expected). Paths count when the remaining
    plan uses them (a path removed elsewhere leaves the plan as good as it was)."""
    after = kb_snapshot(kb)
    out = []
    if new_nodes:
        new = [n for n in after.kinds if n not in before.kinds]
        n_new_ph = sum(1 for n in new if after.kinds[n] == "placeholder")
        promoted = [n for n, k in after.kinds.items() if k == "place" and before.kinds.get(n) == "placeholder"
                    and n != target]
        n_new_pl = sum(1 for n in new if after.kinds[n] == "place") + len(promoted)
        if n_new_ph:
            out.append(f"{n_new_ph} new placeholders")
        if n_new_pl:
            out.append(f"{n_new_pl} new places")
    rem = list(remaining)
    plan_paths = {(min(s.source, s.target), max(s.source, s.target)) for s in rem
                  if s.source is not None and s.target is not None}
    removed = [e for e in before.paths if e not in after.paths and e in plan_paths]
    if removed:
        out.append(f"{len(removed)} plan paths removed")
    plan_nodes = {s.target for s in rem if s.target is not None} | {s.source for s in rem if s.source is not None}
    plan_nodes |= {s.node for s in rem if s.node is not None}
    gone = [n for n in plan_nodes if n not in after.kinds]
    if gone:
        out.append(f"plan nodes gone: {', '.join(node_name(n) for n in sorted(gone))}")
    moved = []
    for s in rem:
        if s.source is None or s.target is None:
            continue
        e = (min(s.source, s.target), max(s.source, s.target))
        if e in before.paths and e in after.paths and abs(after.paths[e] - before.paths[e]) >= probability_change:
            moved.append(e)
    if moved:
        out.append(f"{len(moved)} plan paths changed probability")
    sem_changed = [n for n in plan_nodes if n in before.semantics and after.semantics.get(n) != before.semantics[n]]
    if sem_changed:
        out.append(f"semantics of plan places changed: {', '.join(node_name(n) for n in sorted(sem_changed))}")
    return out
