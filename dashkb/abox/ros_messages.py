"""The knowledge base as standard ROS 2 messages (the ``rosbags`` typestore of ROS 2 Humble).

The topics (:data:`TOPICS`) and what each carries are listed in :mod:`dashkb.abox.recording`,
which writes them to MCAP bags; the frames are ``map`` (the SLAM map), ``odom`` and
``base_link``. The builders here are pure: a knowledge base (or a map, a pose, an event) and a
time stamp [s] in, message objects out (:func:`snapshot_messages` gives every message of one
moment). The same messages, serialised as CDR, go to the live view
(:mod:`dashkb.planning.live`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.sensors import Pose2D

__all__ = [
    "TOPICS",
    "FRAMES",
    "EVENT_TOPICS",
    "category_colour",
    "typestore",
    "occupancy_grid_msg",
    "kb_marker_arrays",
    "plan_markers",
    "plan_nodes",
    "trajectory_msg",
    "pose_msg",
    "tf_msg",
    "string_msg",
    "event_topic",
    "snapshot_messages",
    "window_from_map",
    "check_stamp",
]

OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
PATH = "nav_msgs/msg/Path"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

#: Topic -> ROS 2 message type of everything a recording holds (see the module docstring).
TOPICS: dict[str, str] = {
    "/map": OCCUPANCY_GRID,
    "/dashkb/perceptual_window": OCCUPANCY_GRID,
    "/dashkb/places": MARKER_ARRAY,
    "/dashkb/placeholders": MARKER_ARRAY,
    "/dashkb/paths": MARKER_ARRAY,
    "/dashkb/views": MARKER_ARRAY,
    "/dashkb/rooms": MARKER_ARRAY,
    "/dashkb/plan": MARKER_ARRAY,
    "/dashkb/trajectory": PATH,
    "/dashkb/robot_pose": POSE_STAMPED,
    "/tf": TF_MESSAGE,
    "/dashkb/plans": STRING,
    "/dashkb/decisions": STRING,
    "/dashkb/questions": STRING,
}

#: The frames: the SLAM map, the odometry frame, the robot.
FRAMES = ("map", "odom", "base_link")

#: Loop events by topic: ``plan`` events on /dashkb/plans, ``ask`` on /dashkb/questions, every
#: other event (start, action, confirm, bet_failed, world_changed, end) on /dashkb/decisions.
EVENT_TOPICS = {"plan": "/dashkb/plans", "ask": "/dashkb/questions"}

_NOVEL = (1.0, 1.0, 1.0)
_NO_SEMANTICS = (0.1, 0.1, 0.1)
_PLACEHOLDER = (0.6, 0.6, 0.6)


def category_colour(category: str | None) -> tuple[float, float, float]:
    """The RGB [0, 1] of a category: the paper's for the known classes (the colours of
    ``knowledge.png``, :data:`dashkb.abox.mapping.CLASS_COLOURS`), else one from a hash of its
    name (stable across runs), near-black for None."""
    from dashkb.abox.mapping import CLASS_COLOURS

    if category is None:
        return _NO_SEMANTICS
    if category in CLASS_COLOURS:
        h = CLASS_COLOURS[category].lstrip("#")
        return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
    import colorsys
    import zlib

    h = (zlib.crc32(category.encode("utf-8")) % 360) / 360.0
    return colorsys.hsv_to_rgb(h, 0.55, 0.85)


@lru_cache(maxsize=1)
def typestore():
    """The rosbags typestore of the messages (ROS 2 Humble's definitions)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


# ---------------------------------------------------------------------------------------------
# message builders
# ---------------------------------------------------------------------------------------------

def _t(name: str):
    return typestore().types[name]


def check_stamp(stamp_s) -> float:
    """A time stamp [s] checked: a finite number >= 0."""
    if not (isinstance(stamp_s, (int, float)) and math.isfinite(stamp_s) and stamp_s >= 0):
        raise InvalidInputError(f"a time stamp must be a finite number of seconds >= 0, got {stamp_s!r}")
    return float(stamp_s)


def _time(stamp_s: float):
    ns = int(round(check_stamp(stamp_s) * 1e9))
    return _t("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(stamp_s: float, frame: str = "map"):
    return _t("std_msgs/msg/Header")(stamp=_time(stamp_s), frame_id=frame)


def _point(x: float, y: float, z: float = 0.0):
    return _t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z))


def _quaternion(theta: float):
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float = 0.0, z: float = 0.0):
    return _t("geometry_msgs/msg/Pose")(position=_point(x, y, z), orientation=_quaternion(theta))


def _colour(rgb, a: float = 1.0):
    return _t("std_msgs/msg/ColorRGBA")(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def _marker(stamp_s: float, ns: str, mid: int, mtype: int, *, pose=None, scale=(0.1, 0.1, 0.1), colour=None,
            points=(), colours=(), text: str = "", action: int = 0):
    T = _t
    return T("visualization_msgs/msg/Marker")(
        header=_header(stamp_s), ns=ns, id=int(mid), type=int(mtype), action=int(action),
        pose=pose if pose is not None else _pose(0.0, 0.0),
        scale=T("geometry_msgs/msg/Vector3")(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
        color=colour if colour is not None else _colour((1.0, 1.0, 1.0)),
        lifetime=T("builtin_interfaces/msg/Duration")(sec=0, nanosec=0), frame_locked=False,
        points=list(points), colors=list(colours), texture_resource="",
        texture=T("sensor_msgs/msg/CompressedImage")(header=_header(stamp_s), format="", data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=T("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)


# Marker types and actions (visualization_msgs/Marker constants)
ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP, LINE_LIST, CUBE_LIST, SPHERE_LIST, POINTS, TEXT = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
DELETEALL = 3


def _marker_array(stamp_s: float, markers: list):
    return _t(MARKER_ARRAY)(markers=[_marker(stamp_s, "", 0, SPHERE, action=DELETEALL), *markers])


def occupancy_grid_msg(grid: OccupancyMap, stamp_s: float, *, frame: str = "map"):
    """A trinary map as ``nav_msgs/OccupancyGrid``: free 0, occupied 100, unknown -1, row-major
    from the lower-left corner (the same cell convention as :class:`OccupancyMap`)."""
    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")
    data = np.full(grid.cells.shape, -1, dtype=np.int8)
    data[grid.cells == FREE] = 0
    data[grid.cells == OCCUPIED] = 100
    h, w = grid.cells.shape
    info = _t("nav_msgs/msg/MapMetaData")(map_load_time=_time(stamp_s), resolution=float(grid.resolution),
                                          width=int(w), height=int(h), origin=_pose(grid.origin[0], grid.origin[1]))
    return _t(OCCUPANCY_GRID)(header=_header(stamp_s, frame), info=info, data=data.ravel())


def _place_facts(kb, p: int) -> dict:
    s = kb.semantics.get(p)
    facts: dict = {"place": int(p)}
    if s is not None:
        top = kb.semantics.top_class(p)
        facts.update(category=top, probability=round(float(s.probabilities[kb.semantics.classes.index(top)]), 6),
                     log_likelihood=round(float(s.log_likelihood), 6), novel=bool(s.novel))
    return facts


def kb_marker_arrays(kb, stamp_s: float) -> dict[str, object]:
    """The marker arrays of a knowledge base: topic -> ``MarkerArray`` (each starting with a
    ``DELETEALL``):

    * ``/dashkb/places``: one sphere per place, marker ``id`` = place id, its ``text`` the JSON
      ``{"place", "category", "probability", "log_likelihood", "novel"}``; novel places white,
      with a ``novel`` text marker (namespace ``novel``) above;
    * ``/dashkb/placeholders``: one sphere list, ``text`` ``{"placeholders": [ids]}`` in the
      order of its points;
    * ``/dashkb/paths``: one line list (two points per path, colour alpha = probability),
      ``text`` ``{"paths": [[a, b, probability, travelled], ...]}`` in the order of its segments;
    * ``/dashkb/views``: one line list of 8 short segments per place (green: a path leaves
      through that view), ``text`` ``{"views_with_paths": {place: [view, ...]}}``;
    * ``/dashkb/rooms``: per room a cube list of its places' lattice tiles (``id`` = room id,
      ``text`` its category, places, probabilities, novel) and its name (namespace ``room_names``).
    """
    g = kb.topology.graph
    places, novel_text = [], []
    holder_ids, holder_pts = [], []
    used: dict[int, set] = {}
    for n, d in g.nodes(data=True):
        x, y = d["xy"]
        if d["kind"] == "placeholder":
            holder_ids.append(int(n))
            holder_pts.append(_point(x, y))
            continue
        used[int(n)] = set()
        facts = _place_facts(kb, n)
        rgb = _NOVEL if facts.get("novel") else category_colour(facts.get("category"))
        places.append(_marker(stamp_s, "places", n, SPHERE, pose=_pose(x, y), scale=(0.35, 0.35, 0.35),
                              colour=_colour(rgb), text=json.dumps(facts)))
        if facts.get("novel"):
            novel_text.append(_marker(stamp_s, "novel", n, TEXT, pose=_pose(x, y, z=0.45), scale=(0.3, 0.3, 0.3),
                                      colour=_colour((0.0, 0.0, 0.0)), text="novel"))
    holders = [_marker(stamp_s, "placeholders", 0, SPHERE_LIST, scale=(0.2, 0.2, 0.2), colour=_colour(_PLACEHOLDER, 0.9),
                       points=holder_pts, text=json.dumps({"placeholders": holder_ids}))] if holder_ids else []
    facts, pts, cols = [], [], []
    green, dark = (0.17, 0.63, 0.17), (0.15, 0.15, 0.15)
    for a, b, d in sorted(g.edges(data=True), key=lambda e: (min(e[0], e[1]), max(e[0], e[1]))):
        a, b = min(a, b), max(a, b)
        p = float(d["probability"])
        c = _colour(dark if d["travelled"] else green, 0.25 + 0.75 * p)
        pts += [_point(*g.nodes[a]["xy"]), _point(*g.nodes[b]["xy"])]
        cols += [c, c]
        facts.append([int(a), int(b), round(p, 6), bool(d["travelled"])])
        for end, k in d.get("views", {}).items():
            if int(end) in used:
                used[int(end)].add(int(k))
    paths = [_marker(stamp_s, "paths", 0, LINE_LIST, scale=(0.05, 0.0, 0.0), points=pts, colours=cols,
                     text=json.dumps({"paths": facts}))] if facts else []
    vpts, vcols = [], []
    on, off = _colour(green), _colour((0.55, 0.55, 0.55), 0.6)
    for n in sorted(used):
        x, y = g.nodes[n]["xy"]
        for k in range(8):
            ang = k * math.pi / 4.0
            vpts += [_point(x, y, 0.05), _point(x + 0.35 * math.cos(ang), y + 0.35 * math.sin(ang), 0.05)]
            c = on if k in used[n] else off
            vcols += [c, c]
    views = [_marker(stamp_s, "views", 0, LINE_LIST, scale=(0.02, 0.0, 0.0), points=vpts, colours=vcols,
                     text=json.dumps({"views_with_paths": {str(n): sorted(v) for n, v in sorted(used.items())}}))] \
        if used else []
    rooms = []
    classes = list(kb.semantics.classes)
    step = kb.topology.params.lattice_spacing
    for r in kb.rooms():
        xy = np.array([g.nodes[p]["xy"] for p in r.places if p in g], dtype=float).reshape(-1, 2)
        if not len(xy):
            continue
        rgb = _NOVEL if r.novel else category_colour(r.category)
        info = {"room": int(r.id), "category": r.category, "places": [int(p) for p in r.places], "novel": bool(r.novel),
                "probabilities": {c: round(float(v), 6) for c, v in zip(classes, r.probabilities)}}
        rooms.append(_marker(stamp_s, "rooms", r.id, CUBE_LIST, scale=(step, step, 0.02), colour=_colour(rgb, 0.25),
                             points=[_point(px, py, -0.02) for px, py in xy], text=json.dumps(info)))
        cx, cy = xy.mean(axis=0)
        label = ("novel " if r.novel else "") + r.category.replace("_", " ")
        rooms.append(_marker(stamp_s, "room_names", r.id, TEXT, pose=_pose(cx, cy, 0.6), scale=(0.4, 0.4, 0.4),
                             colour=_colour((0.0, 0.0, 0.0)), text=label))
    return {"/dashkb/places": _marker_array(stamp_s, places + novel_text),
            "/dashkb/placeholders": _marker_array(stamp_s, holders),
            "/dashkb/paths": _marker_array(stamp_s, paths),
            "/dashkb/views": _marker_array(stamp_s, views),
            "/dashkb/rooms": _marker_array(stamp_s, rooms)}


def plan_markers(kb, nodes: Sequence[int], stamp_s: float, *, actions: Sequence[str] = ()):
    """The current plan as a ``MarkerArray``: a line from the robot's place through the plan's
    nodes (``nodes``, in order; ids the knowledge base no longer holds are skipped) and a
    sphere at its last node. The line's ``text`` holds ``{"nodes": [...], "actions": [...]}``."""
    g = kb.topology.graph
    nodes = [int(n) for n in nodes if int(n) in g]
    markers = []
    if nodes:
        pts = [_point(*g.nodes[n]["xy"], 0.1) for n in nodes]
        if len(pts) == 1:
            pts = pts * 2
        markers.append(_marker(stamp_s, "plan", 0, LINE_STRIP, scale=(0.08, 0.0, 0.0), colour=_colour((0.9, 0.1, 0.1)),
                               points=pts, text=json.dumps({"nodes": nodes, "actions": [str(a) for a in actions]})))
        x, y = g.nodes[nodes[-1]]["xy"]
        markers.append(_marker(stamp_s, "plan_goal", 0, SPHERE, pose=_pose(x, y, 0.1), scale=(0.5, 0.5, 0.1),
                               colour=_colour((0.9, 0.1, 0.1), 0.6)))
    return _marker_array(stamp_s, markers)


def _as_pose2d(p) -> Pose2D:
    if isinstance(p, Pose2D):
        return p
    v = [float(x) for x in p]
    if len(v) != 3:
        raise InvalidInputError(f"a pose must be (x, y, theta), got {p!r}")
    return Pose2D(*v)


def pose_msg(pose, stamp_s: float, *, frame: str = "map"):
    """The robot pose (x [m], y [m], theta [rad]) as ``geometry_msgs/PoseStamped``."""
    p = _as_pose2d(pose)
    return _t(POSE_STAMPED)(header=_header(stamp_s, frame), pose=_pose(p.x, p.y, p.theta))


def trajectory_msg(poses: np.ndarray, stamp_s: float, *, stamps: Sequence[float] | None = None):
    """The SLAM trajectory ((K, 3) poses [m, m, rad]) as ``nav_msgs/Path``; each pose stamped
    with ``stamps[i]`` when given, else ``stamp_s``."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if stamps is not None and len(stamps) != len(poses):
        raise InvalidInputError(f"stamps has {len(stamps)} entries for {len(poses)} poses")
    msgs = [pose_msg(Pose2D(*row), stamp_s if stamps is None else stamps[i]) for i, row in enumerate(poses)]
    return _t(PATH)(header=_header(stamp_s), poses=msgs)


def tf_msg(map_pose, stamp_s: float, *, odom_pose=None):
    """``map -> odom -> base_link`` as one ``tf2_msgs/TFMessage``: ``odom -> base_link`` is the
    odometry pose, ``map -> odom`` the correction that puts it on the SLAM pose ``map_pose``
    (``map_pose (+) odom_pose^-1``). Without odometry ``odom`` coincides with ``map``."""
    m = _as_pose2d(map_pose)
    o = m if odom_pose is None else _as_pose2d(odom_pose)
    corr = m.compose(o.inverse())
    T = _t

    def tf(parent, child, p: Pose2D):
        tr = T("geometry_msgs/msg/Transform")(
            translation=T("geometry_msgs/msg/Vector3")(x=float(p.x), y=float(p.y), z=0.0),
            rotation=_quaternion(p.theta))
        return T("geometry_msgs/msg/TransformStamped")(header=_header(stamp_s, parent), child_frame_id=child,
                                                       transform=tr)

    return T(TF_MESSAGE)(transforms=[tf("map", "odom", corr), tf("odom", "base_link", o)])


def string_msg(payload) -> object:
    """A JSON-serialisable payload as ``std_msgs/String`` (its JSON text)."""
    from dashkb.perception.io import json_default

    return _t(STRING)(data=payload if isinstance(payload, str) else json.dumps(payload, default=json_default))


def event_topic(ev: Mapping) -> str:
    """The topic of a loop event (:data:`EVENT_TOPICS`)."""
    return EVENT_TOPICS.get(str(ev.get("event")), "/dashkb/decisions")


def window_from_map(global_map: OccupancyMap, pose, size: float = 10.0) -> OccupancyMap:
    """The ``size`` x ``size`` m window of a map centred on a pose (as the perceptual layer is
    cut from the SLAM grid), for a saved knowledge base whose window was not kept."""
    p = _as_pose2d(pose)
    half = size / 2.0
    return global_map.crop(p.x - half, p.y - half, p.x + half, p.y + half)


def snapshot_messages(kb, stamp_s: float, *, global_map: OccupancyMap | None = None,
                      window: OccupancyMap | None = None, trajectory: np.ndarray | None = None,
                      trajectory_stamps: Sequence[float] | None = None, pose=None, odom_pose=None,
                      plan: Sequence[int] | None = None, plan_actions: Sequence[str] = ()) -> list[tuple[str, object]]:
    """Every message of one moment of a knowledge base, as (topic, message) pairs: the maps
    (when given), the marker arrays, the plan (when given), the trajectory (when given), the
    robot pose and its transforms (``pose``, default the knowledge base's)."""
    out: list[tuple[str, object]] = []
    if global_map is not None:
        out.append(("/map", occupancy_grid_msg(global_map, stamp_s)))
    if window is not None:
        out.append(("/dashkb/perceptual_window", occupancy_grid_msg(window, stamp_s)))
    out += list(kb_marker_arrays(kb, stamp_s).items())
    if plan is not None:
        out.append(("/dashkb/plan", plan_markers(kb, plan, stamp_s, actions=plan_actions)))
    if trajectory is not None and len(trajectory):
        out.append(("/dashkb/trajectory", trajectory_msg(trajectory, stamp_s, stamps=trajectory_stamps)))
    pose = pose if pose is not None else kb.pose
    if pose is not None:
        out.append(("/dashkb/robot_pose", pose_msg(pose, stamp_s)))
        out.append(("/tf", tf_msg(pose, stamp_s, odom_pose=odom_pose)))
    return out


def plan_nodes(actions: Sequence[str]) -> list[int]:
    """The nodes a plan's actions go to, in order, from their PDDL text (``(move n3 n7)``,
    ``(explore n7 n12)``: the last node argument of a move or an explore)."""
    nodes = []
    for a in actions:
        parts = str(a).strip("()").split()
        if parts and parts[0] in ("move", "explore"):
            ids = [int(s[1:]) for s in parts[1:] if len(s) > 1 and s[0] == "n" and s[1:].isdigit()]
            if ids:
                nodes.append(ids[-1])
    return nodes
