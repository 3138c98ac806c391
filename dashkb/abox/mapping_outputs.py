"""What a mapping run is judged and drawn by: the knowledge base against a world's room
annotation, and its figures.

:func:`evaluate_against_world` scores a knowledge base against a world's room polygons (the
figures ``dashkb build --json`` reports); :func:`place_match_rate` compares two runs' places;
:func:`draw_knowledge` draws places coloured by category, novel places blank, placeholders
grey and paths on the map (the paper's Fig. 9/10); :func:`draw_perceptual_window` draws the
window with the potential phi_I, the lattice points and the places (the paper's Fig. 3).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dashkb.abox.kb import KnowledgeBase
from dashkb.perception.maps import FREE, OccupancyMap

__all__ = [
    "evaluate_against_world",
    "place_match_rate",
    "CLASS_COLOURS",
    "draw_knowledge",
    "draw_perceptual_window",
]


# ---------------------------------------------------------------------------------------------
# evaluation against a labelled world
# ---------------------------------------------------------------------------------------------

def evaluate_against_world(kb: KnowledgeBase, world, *, coverage_radius: float = 1.0,
                           novel_codes: set[str] | None = None) -> dict:
    """Score a knowledge base against a world's map and room polygons.

    The knowledge base's frame must be the world's (true for the simulator: the filter starts
    at the true start pose and its drift is what the figures then include).

    Returns a dict with ``places``, ``placeholders``, ``mean_spacing_m`` (mean length of the
    straight segments between neighbouring places, i.e. places joined by a path),
    ``coverage`` (share of the world's free cells inside its room polygons that lie within
    ``coverage_radius`` of a place), ``semantic_accuracy`` (share of places in rooms of a known
    class whose top category is that class), ``novelty`` (recall and precision of the novelty
    flag on the places in rooms of a novel category: the codes of ``novel_codes``, default
    every code the ontology maps to no DGSM class, except ``UN``), and counts behind them.
    """
    from scipy import ndimage

    from dashkb.tbox.ontology import dgsm_class_from_code

    g = kb.topology.graph
    places = kb.topology.places()
    xy = np.array([g.nodes[p]["xy"] for p in places]).reshape(-1, 2)
    spacing = [float(np.linalg.norm(np.subtract(g.nodes[a]["xy"], g.nodes[b]["xy"])))
               for a, b in g.edges() if g.nodes[a]["kind"] == "place" and g.nodes[b]["kind"] == "place"]
    # coverage: free cells inside the annotated rooms, within coverage_radius of a place
    m = world.map
    inside = np.zeros(m.shape, bool)
    if world.rooms:
        from matplotlib.path import Path as MplPath

        rr, cc = np.nonzero(m.cells == FREE)
        centres = m.world_from_cell(rr, cc).reshape(-1, 2)
        hit = np.zeros(len(rr), bool)
        for room in world.rooms:
            x0, y0 = room.polygon.min(axis=0)
            x1, y1 = room.polygon.max(axis=0)
            box = (centres[:, 0] >= x0) & (centres[:, 0] <= x1) & (centres[:, 1] >= y0) & (centres[:, 1] <= y1)
            idx = np.flatnonzero(box & ~hit)
            if len(idx):
                hit[idx] = MplPath(room.polygon).contains_points(centres[idx])
        inside[rr[hit], cc[hit]] = True
    else:
        inside = m.cells == FREE
    covered = 0.0
    if inside.any() and len(xy):
        seeds = np.zeros(m.shape, bool)
        pr, pc = m.cell_from_world(xy)
        ok = m.contains(pr, pc)
        seeds[pr[ok], pc[ok]] = True
        dist = ndimage.distance_transform_edt(~seeds) * m.resolution
        covered = float((dist[inside] <= coverage_radius).mean())
    # semantics against the polygons
    rooms = world.room_at(xy) if len(xy) else []
    sem = kb.semantics
    known_total = known_right = 0
    novel_truth, novel_flag = [], []
    for p, room in zip(places, rooms):
        s = sem.get(p)
        if room is None or s is None:
            continue
        cls = dgsm_class_from_code(room.code) if _code_known_to_ontology(room.code) else None
        is_novel_room = (room.code in novel_codes) if novel_codes is not None else (cls is None and room.code != "UN")
        if cls is not None:
            known_total += 1
            known_right += int(sem.top_class(p) == cls)
        if cls is not None or is_novel_room:
            novel_truth.append(is_novel_room)
            novel_flag.append(bool(s.novel))
    truth = np.array(novel_truth, bool)
    flag = np.array(novel_flag, bool)
    tp = int((truth & flag).sum())
    recall = tp / int(truth.sum()) if truth.any() else None
    precision = tp / int(flag.sum()) if flag.any() else None
    return {
        "places": len(places),
        "placeholders": len(kb.topology.placeholders()),
        "paths": g.number_of_edges(),
        "mean_spacing_m": float(np.mean(spacing)) if spacing else None,
        "coverage": covered,
        "semantic_accuracy": known_right / known_total if known_total else None,
        "places_in_known_rooms": known_total,
        "novelty": {"recall": recall, "precision": precision,
                    "novel_places": int(truth.sum()), "flagged": int(flag.sum())},
    }


def _code_known_to_ontology(code: str) -> bool:
    from dashkb.tbox.ontology import categories

    return code in categories()


def place_match_rate(a_xy: np.ndarray, b_xy: np.ndarray, *, radius: float = 0.8) -> float:
    """Share of the places of ``a`` that have a place of ``b`` within ``radius`` [m] (one-to-one:
    a greedy nearest matching, so two places of ``a`` never share one of ``b``)."""
    a = np.asarray(a_xy, float).reshape(-1, 2)
    b = np.asarray(b_xy, float).reshape(-1, 2)
    if len(a) == 0:
        return 0.0
    if len(b) == 0:
        return 0.0
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    pairs = sorted(zip(*np.nonzero(d <= radius)), key=lambda ij: d[ij])
    used_a, used_b = set(), set()
    for i, j in pairs:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
    return len(used_a) / len(a)


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------

#: The paper's colours (Fig. 9/10): corridor blue, doorway green, small office yellow, large
#: office magenta; novel places blank (white), placeholders grey.
CLASS_COLOURS = {"corridor": "#1f5fd6", "doorway": "#2ca02c", "small_office": "#f2c80f",
                 "large_office": "#d62fd6"}


def draw_knowledge(kb: KnowledgeBase, out_path: str | os.PathLike, *, world=None,
                   background: OccupancyMap | None = None, trajectory: np.ndarray | None = None,
                   title: str | None = None, dpi: int = 150) -> Path:
    """Draw the topological and semantic layers on a map (the paper's Fig. 9/10).

    Places are coloured by their top category (blue corridor, green doorway, yellow small
    office, magenta large office), novel places are blank circles, placeholders grey, paths
    grey lines (travelled ones darker). The map is the world's if given (with its room
    outlines), else ``background``.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from dashkb.perception.figures import draw_world
    from dashkb.perception.io import atomic_write

    g = kb.topology.graph
    xy_all = np.array([d["xy"] for _, d in g.nodes(data=True)]).reshape(-1, 2)
    if world is not None and world.rooms:
        pts = np.concatenate([np.concatenate([r.polygon for r in world.rooms]), xy_all])
        lo, hi = pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0
        x0, x1, y0, y1 = lo[0], hi[0], lo[1], hi[1]
    elif world is not None:
        x0, x1, y0, y1 = _bounds(world.map, xy_all)
    elif background is not None:
        x0, x1, y0, y1 = _bounds(background, xy_all)
    else:
        lo, hi = xy_all.min(axis=0) - 1, xy_all.max(axis=0) + 1
        x0, x1, y0, y1 = lo[0], hi[0], lo[1], hi[1]
    w, h = x1 - x0, y1 - y0
    scale = 10.0 / max(w, h)
    fig = Figure(figsize=(max(4.0, w * scale) + 2.5, max(4.0, h * scale)))
    ax = fig.add_subplot(111)
    if world is not None:
        draw_world(world, None, labels=False, ax=ax)
    elif background is not None:
        _draw_map(ax, background)
    for a, b, d in g.edges(data=True):
        pa, pb = g.nodes[a]["xy"], g.nodes[b]["xy"]
        ax.plot([pa[0], pb[0]], [pa[1], pb[1]], color="#444444" if d["travelled"] else "#9a9a9a",
                lw=1.4 if d["travelled"] else 0.8, alpha=0.4 + 0.6 * d["probability"], zorder=3)
    sem = kb.semantics
    for n, d in g.nodes(data=True):
        x, y = d["xy"]
        if d["kind"] == "placeholder":
            ax.scatter([x], [y], s=22, c="#9a9a9a", edgecolors="#555555", linewidths=0.5, zorder=4)
            continue
        s = sem.get(n)
        if s is None:
            ax.scatter([x], [y], s=40, c="black", marker="x", zorder=5)
        elif s.novel:
            ax.scatter([x], [y], s=46, c="white", edgecolors="black", linewidths=1.0, zorder=5)
        else:
            ax.scatter([x], [y], s=46, c=CLASS_COLOURS.get(sem.top_class(n), "black"),
                       edgecolors="black", linewidths=0.6, zorder=5)
    if trajectory is not None and len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], color="#e45756", lw=0.8, alpha=0.6, zorder=2)
    handles = [Line2D([], [], marker="o", ls="", color=c, markeredgecolor="black", label=k.replace("_", " "))
               for k, c in CLASS_COLOURS.items()]
    handles += [Line2D([], [], marker="o", ls="", color="white", markeredgecolor="black", label="novel"),
                Line2D([], [], marker="o", ls="", color="#9a9a9a", markeredgecolor="#555555", label="placeholder")]
    if trajectory is not None:
        handles.append(Line2D([], [], color="#e45756", label="trajectory (SLAM)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"knowledge base {kb.kb_id}: {len(kb.topology.places())} places, "
                 f"{len(kb.topology.placeholders())} placeholders")
    fig.tight_layout()
    out = Path(out_path)
    atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=dpi))
    return out


def _bounds(m: OccupancyMap, xy: np.ndarray, margin: float = 1.5):
    known = np.argwhere(m.cells != 2)
    if len(known):
        lo = m.world_from_cell(known[:, 0].min(), known[:, 1].min())
        hi = m.world_from_cell(known[:, 0].max(), known[:, 1].max())
    else:
        lo, hi = np.array(m.extent[::2]), np.array(m.extent[1::2])
    if len(xy):
        lo = np.minimum(lo, xy.min(axis=0))
        hi = np.maximum(hi, xy.max(axis=0))
    # with rooms, the interesting part is where the places are: clip to them plus a margin
    if len(xy):
        lo = np.maximum(lo, xy.min(axis=0) - 4 * margin)
        hi = np.minimum(hi, xy.max(axis=0) + 4 * margin)
    return lo[0] - margin, hi[0] + margin, lo[1] - margin, hi[1] + margin


def _draw_map(ax, m: OccupancyMap) -> None:
    img = np.full(m.shape + (3,), 0.75)
    img[m.cells == FREE] = 1.0
    img[m.cells == 1] = 0.0
    ax.imshow(img, origin="lower", extent=m.extent, interpolation="nearest", zorder=0)


def draw_perceptual_window(kb: KnowledgeBase, layer, out_path: str | os.PathLike, *, dpi: int = 150) -> Path:
    """The paper's Fig. 3: the perceptual window with the potential phi_I, the lattice points
    (yellow), the places and placeholders (red) and the paths (green) inside it."""
    from matplotlib.figure import Figure

    from dashkb.abox.potentials import phi_suitability
    from dashkb.perception.io import atomic_write

    window = layer.window
    phi = phi_suitability(window, kb.topology.params.placement.potentials)
    fig = Figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(111)
    _draw_map(ax, window)
    shown = np.ma.masked_where(phi <= 0, phi)
    im = ax.imshow(shown, origin="lower", extent=window.extent, cmap="viridis", alpha=0.75, vmin=0, vmax=1, zorder=1)
    fig.colorbar(im, ax=ax, label="phi_I")
    x0, x1, y0, y1 = window.extent
    lat = kb.topology.lattice
    ij0 = lat.index_of([[x0, y0]])[0]
    ij1 = lat.index_of([[x1, y1]])[0]
    ii, jj = np.meshgrid(np.arange(ij0[0], ij1[0] + 1), np.arange(ij0[1], ij1[1] + 1))
    pts = lat.point_of(np.stack([ii.ravel(), jj.ravel()], axis=1))
    ax.scatter(pts[:, 0], pts[:, 1], s=6, c="#ffd700", zorder=2)
    g = kb.topology.graph
    for a, b, d in g.edges(data=True):
        pa, pb = g.nodes[a]["xy"], g.nodes[b]["xy"]
        ax.plot([pa[0], pb[0]], [pa[1], pb[1]], color="#2ca02c", lw=1.0 + d["probability"], zorder=3)
    for n, d in g.nodes(data=True):
        x, y = d["xy"]
        ax.scatter([x], [y], s=30, c="red" if d["kind"] == "place" else "white", edgecolors="red", zorder=4)
    rp = layer.robot_pose
    ax.scatter([rp.x], [rp.y], marker="*", s=120, c="black", zorder=5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_title("perceptual window: phi_I, lattice (yellow), places (red), placeholders (white)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    out = Path(out_path)
    atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=dpi))
    return out
