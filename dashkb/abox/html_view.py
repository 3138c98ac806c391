"""A knowledge base as one self-contained web page (``dashkb show kb KB --html out.html``).

The page holds everything it shows: the layers as JSON (:func:`page_data`), the map as a PNG
data URI, and its script and style, which ship with the package (``dashkb/abox/data/kbview.js``
and ``kbview.css``) and are written into the page. It loads nothing from the network and opens
from the file system in any browser.

What it shows: the global map (when one is given or found beside the knowledge base), the
places coloured by their top category (the colours of ``knowledge.png``; novel places white
with a black ring), placeholders grey, paths (opacity = navigability probability, travelled
ones dark), rooms (their places as tiles of the room's category colour) and the robot. Drag to
pan, the wheel (or the + / - buttons) to zoom. Clicking a place opens a panel with its category
distribution, its log-likelihood against the novelty threshold, its 8 views (the node each
points to and whether a path leaves through it) and its peripersonal polar grid. When the
knowledge base holds the run's history (nodes made at different update steps: ``created`` and
``visited`` in the topological layer), a slider shows the layers as of any step: a place
appears as a placeholder until the step it was reached, and only the nodes that existed then
are drawn. The semantic layer keeps no history, so categories and rooms are always the last
ones.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
from importlib import resources
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap

__all__ = ["page_data", "write_html", "show_kb"]


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(round(255 * float(c))):02x}" for c in rgb[:3])


def _map_png(m: OccupancyMap) -> str:
    from PIL import Image

    px = np.full(m.cells.shape, 190, dtype=np.uint8)
    px[m.cells == FREE] = 255
    px[m.cells == OCCUPIED] = 20
    buf = io.BytesIO()
    Image.fromarray(px[::-1]).save(buf, format="PNG", optimize=True)  # image row 0 = the largest y
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def page_data(kb, *, global_map: OccupancyMap | None = None, title: str | None = None) -> dict:
    """What the page draws, as JSON-serialisable data (see the module docstring)."""
    from dashkb.abox.ros_messages import category_colour
    from dashkb.perception.polar import ring_edges

    g = kb.topology.graph
    sem = kb.semantics
    classes = list(sem.classes)
    nodes = []
    for n, d in sorted(g.nodes(data=True)):
        item = {"id": int(n), "kind": d["kind"], "x": float(d["xy"][0]), "y": float(d["xy"][1]),
                "created": int(d["created"]), "visited": None if d["visited"] is None else int(d["visited"])}
        if d["kind"] == "place":
            s = sem.get(n)
            if s is not None:
                item["semantics"] = {"probabilities": [float(p) for p in s.probabilities],
                                     "log_likelihood": _num(s.log_likelihood), "novel": bool(s.novel),
                                     "top": sem.top_class(n)}
            item["views"] = [{"view": int(v["view"]), "node": None if v["node"] is None else int(v["node"]),
                              "path": v["path"] is not None} for v in kb.topology.views(n)]
            if n in kb.grids:
                item["grid"] = base64.b64encode(np.ascontiguousarray(kb.grids[n], dtype=np.uint8).tobytes()).decode()
                item["heading"] = float(kb.grid_headings[n])
        nodes.append(item)
    paths = [{"a": int(min(a, b)), "b": int(max(a, b)), "probability": float(d["probability"]),
              "travelled": bool(d["travelled"])} for a, b, d in g.edges(data=True)]
    rooms = [{"id": int(r.id), "category": r.category, "places": [int(p) for p in r.places], "novel": bool(r.novel),
              "novel_share": float(r.novel_share), "probabilities": [float(p) for p in r.probabilities]}
             for r in kb.rooms()]
    cats = set(classes) | {r["category"] for r in rooms}
    steps = sorted({n["created"] for n in nodes} | {n["visited"] for n in nodes if n["visited"] is not None})
    pose = kb.pose
    data = {
        "title": title or f"knowledge base {kb.kb_id}",
        "kb_id": kb.kb_id,
        "classes": classes,
        "colours": {c: _hex(category_colour(c)) for c in sorted(cats)},
        "novelty_threshold": _num(sem.novelty_threshold),
        "lattice_spacing": float(kb.topology.params.lattice_spacing),
        "nodes": nodes,
        "paths": paths,
        "rooms": rooms,
        "pose": None if pose is None else [pose.x, pose.y, pose.theta],
        "steps": steps,
        "history": len(steps) > 1,
        "polar": {"angles": 56, "rings": [float(r) for r in ring_edges()]},
        "map": None,
    }
    if global_map is not None:
        data["map"] = {"png": _map_png(global_map), "origin": [float(v) for v in global_map.origin],
                       "resolution": float(global_map.resolution), "width": int(global_map.cells.shape[1]),
                       "height": int(global_map.cells.shape[0])}
    return data


def _asset(name: str) -> str:
    return resources.files("dashkb.abox").joinpath("data", name).read_text(encoding="utf-8")


def write_html(data: dict, out: str | os.PathLike) -> Path:
    """Write the page for :func:`page_data`'s ``data`` (atomically). Returns its path."""
    from html import escape

    from dashkb.perception.io import atomic_write_text

    # JSON inside <script>: "</" must not close the element
    payload = json.dumps(data, allow_nan=False).replace("</", "<\\/")
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<title>{escape(data["title"])}</title>
<style>
{_asset("kbview.css")}
</style>
</head>
<body>
<div id="bar"><span id="title">{escape(data["title"])}</span>
<button id="zoom-in" title="zoom in">+</button><button id="zoom-out" title="zoom out">&minus;</button>
<button id="fit" title="fit the view">fit</button>
<label id="time" hidden>step <input id="slider" type="range" min="0" max="0" value="0"> <span id="step"></span></label>
<span id="counts"></span></div>
<div id="main"><canvas id="map"></canvas><div id="panel"><p class="hint">Click a place.</p></div></div>
<div id="legend"></div>
<script id="kb-data" type="application/json">{payload}</script>
<script>
{_asset("kbview.js")}
</script>
</body>
</html>
"""
    path = Path(out)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InvalidInputError(f"the page's file name must end in .html, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, page)
    return path


def show_kb(kb_dir: str | os.PathLike, out: str | os.PathLike, *, map_path: str | os.PathLike | None = None) -> dict:
    """``dashkb show kb``: the page of a saved knowledge base, with the map given or the
    ``map.yaml`` beside it (a ``dashkb build`` folder); without either, the map of the world
    the knowledge base was made in (its metadata's ``source``, when that names a world that can
    be loaded), the page's title saying so. Returns ``{"out", "map", "places", "placeholders",
    "history"}``."""
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.perception.maps import load_map_yaml

    kb_path = Path(kb_dir)
    kb = KnowledgeBase.load(kb_path, verify_rdf=False)
    if map_path is not None:
        mpath = Path(map_path)
        if not mpath.exists():
            raise DataNotFoundError(f"no map file {mpath}")
    else:
        mpath = kb_path.resolve().parent / "map.yaml"
        mpath = mpath if mpath.is_file() else None
    gmap = load_map_yaml(mpath) if mpath is not None else None
    source = kb.metadata.get("source")
    title = f"{kb.kb_id}" + (f" ({source})" if source else "")
    map_name = None if mpath is None else str(mpath)
    if gmap is None and isinstance(source, str):
        # no robot map beside it (an explore run keeps none): the map of the world it ran in,
        # said so in the title, when that world can be had
        from dashkb.errors import DashkbError
        from dashkb.perception.world import world_from_name

        try:
            gmap = world_from_name(source).map
            map_name = f"the world's map of {source} (ground truth)"
            title += ", on the world's map"
        except DashkbError:
            gmap = None
    data = page_data(kb, global_map=gmap, title=title)
    path = write_html(data, out)
    return {"out": str(path), "map": map_name,
            "places": len(kb.topology.places()), "placeholders": len(kb.topology.placeholders()),
            "history": data["history"]}
