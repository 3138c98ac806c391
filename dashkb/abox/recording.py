"""The knowledge base as ROS 2 messages, and recordings of them as MCAP bags.

Every layer of the knowledge base becomes standard ROS 2 messages (the ``rosbags`` typestore
of ROS 2 Humble), on fixed topics (:data:`TOPICS`), in the frames ``map`` (the SLAM map),
``odom`` and ``base_link``:

============================== ================================ ==================================
topic                          type                             content
============================== ================================ ==================================
``/map``                       nav_msgs/msg/OccupancyGrid       the global SLAM map (free 0,
                                                                occupied 100, unknown -1)
``/dashkb/perceptual_window``  nav_msgs/msg/OccupancyGrid       the 10 x 10 m perceptual window
``/dashkb/places``             visualization_msgs/msg/MarkerArray one sphere per place (``id`` = the
                                                                place id), coloured by its top
                                                                category; a novel place is white
                                                                with a ``novel`` text above it
``/dashkb/placeholders``       visualization_msgs/msg/MarkerArray one grey sphere per placeholder
``/dashkb/paths``              visualization_msgs/msg/MarkerArray one line per path, opacity = its
                                                                navigability probability
``/dashkb/views``              visualization_msgs/msg/MarkerArray the 8 views of each place (green:
                                                                a path leaves through it)
``/dashkb/rooms``              visualization_msgs/msg/MarkerArray each room's places as tiles of its
                                                                category's colour and its name
``/dashkb/plan``               visualization_msgs/msg/MarkerArray the current plan through its nodes
``/dashkb/trajectory``         nav_msgs/msg/Path                the SLAM trajectory
``/dashkb/robot_pose``         geometry_msgs/msg/PoseStamped    the robot's SLAM pose
``/tf``                        tf2_msgs/msg/TFMessage           ``map -> odom -> base_link``
``/dashkb/plans``              std_msgs/msg/String              each plan, as the loop's JSON event
``/dashkb/decisions``          std_msgs/msg/String              each decision (start, action,
                                                                confirm, bet_failed, end, ...)
``/dashkb/questions``          std_msgs/msg/String              each question to a person (``ask``)
============================== ================================ ==================================

Each marker's ``text`` carries its facts as JSON (a place: id, top category, its probability,
log-likelihood, novel; a path: its ends and probability), so that tools that read the bag get
the numbers and not only the colours. Every marker array starts with a ``DELETEALL`` marker: a
viewer shows the knowledge as of the last message (nodes removed since are gone).

:class:`Recorder` writes these messages to an MCAP file (one ``.mcap`` file that Foxglove and
``ros2 bag play`` open; a path without the ``.mcap`` suffix gets a rosbag2 folder with its
``metadata.yaml``). Time stamps are the caller's clock in seconds (the run's sensor clock),
both the bag's log time and each header's stamp. :func:`export_kb` writes a saved knowledge base
with the map and the event log found beside it. :func:`read_recording` reads a recording back
(what the tests and ``benchmarks/record.py`` check it with).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.sensors import Pose2D

__all__ = [
    "TOPICS",
    "FRAMES",
    "EVENT_TOPICS",
    "category_colour",
    "Recorder",
    "typestore",
    "occupancy_grid_msg",
    "kb_marker_arrays",
    "plan_markers",
    "trajectory_msg",
    "pose_msg",
    "tf_msg",
    "string_msg",
    "event_topic",
    "snapshot_messages",
    "export_kb",
    "read_recording",
    "window_from_map",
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


def _time(stamp_s: float):
    if not (isinstance(stamp_s, (int, float)) and math.isfinite(stamp_s) and stamp_s >= 0):
        raise InvalidInputError(f"a time stamp must be a finite number of seconds >= 0, got {stamp_s!r}")
    ns = int(round(float(stamp_s) * 1e9))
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
    """The marker arrays of a knowledge base: topic -> ``MarkerArray`` for places,
    placeholders, paths, views and rooms (see the module docstring)."""
    g = kb.topology.graph
    places, holders, novel_text = [], [], []
    for n, d in g.nodes(data=True):
        x, y = d["xy"]
        if d["kind"] == "placeholder":
            holders.append(_marker(stamp_s, "placeholders", n, SPHERE, pose=_pose(x, y), scale=(0.2, 0.2, 0.2),
                                   colour=_colour(_PLACEHOLDER, 0.9), text=json.dumps({"placeholder": int(n)})))
            continue
        facts = _place_facts(kb, n)
        rgb = _NOVEL if facts.get("novel") else category_colour(facts.get("category"))
        places.append(_marker(stamp_s, "places", n, SPHERE, pose=_pose(x, y), scale=(0.35, 0.35, 0.35),
                              colour=_colour(rgb), text=json.dumps(facts)))
        if facts.get("novel"):
            novel_text.append(_marker(stamp_s, "novel", n, TEXT, pose=_pose(x, y, z=0.45), scale=(0.3, 0.3, 0.3),
                                      colour=_colour((0.0, 0.0, 0.0)), text="novel"))
    paths = []
    for i, (a, b, d) in enumerate(sorted(g.edges(data=True), key=lambda e: (min(e[0], e[1]), max(e[0], e[1])))):
        a, b = min(a, b), max(a, b)
        p = float(d["probability"])
        rgb = (0.15, 0.15, 0.15) if d["travelled"] else (0.17, 0.63, 0.17)
        paths.append(_marker(stamp_s, "paths", i, LINE_STRIP, scale=(0.04 + 0.06 * p, 0.0, 0.0),
                             colour=_colour(rgb, 0.25 + 0.75 * p),
                             points=[_point(*g.nodes[a]["xy"]), _point(*g.nodes[b]["xy"])],
                             text=json.dumps({"a": int(a), "b": int(b), "probability": round(p, 6),
                                              "travelled": bool(d["travelled"])})))
    views = []
    for n in kb.topology.places():
        x, y = g.nodes[n]["xy"]
        pts, cols, used = [], [], []
        for v in kb.topology.views(n):
            k = v["view"]
            ang = k * math.pi / 4.0
            pts += [_point(x, y, 0.05), _point(x + 0.35 * math.cos(ang), y + 0.35 * math.sin(ang), 0.05)]
            c = _colour((0.17, 0.63, 0.17)) if v["path"] is not None else _colour((0.55, 0.55, 0.55), 0.6)
            cols += [c, c]
            if v["path"] is not None:
                used.append(k)
        views.append(_marker(stamp_s, "views", n, LINE_LIST, scale=(0.02, 0.0, 0.0), colour=_colour((1, 1, 1)),
                             points=pts, colours=cols, text=json.dumps({"place": int(n), "views_with_paths": used})))
    rooms = []
    classes = list(kb.semantics.classes)
    for r in kb.rooms():
        xy = np.array([g.nodes[p]["xy"] for p in r.places if p in g], dtype=float).reshape(-1, 2)
        if not len(xy):
            continue
        rgb = _NOVEL if r.novel else category_colour(r.category)
        step = kb.topology.params.lattice_spacing
        facts = {"room": int(r.id), "category": r.category, "places": [int(p) for p in r.places],
                 "novel": bool(r.novel),
                 "probabilities": {c: round(float(v), 6) for c, v in zip(classes, r.probabilities)}}
        rooms.append(_marker(stamp_s, "rooms", r.id, CUBE_LIST, scale=(step, step, 0.02), colour=_colour(rgb, 0.25),
                             points=[_point(px, py, -0.02) for px, py in xy], text=json.dumps(facts)))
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


# ---------------------------------------------------------------------------------------------
# the recorder
# ---------------------------------------------------------------------------------------------

class Recorder:
    """Writes messages to an MCAP ROS 2 bag (see the module docstring).

    Args:
        path: ``NAME.mcap`` for one MCAP file, any other name for a rosbag2 folder (holding
            ``metadata.yaml`` and the MCAP file).
        overwrite: replace an existing file or folder there (default: refuse).

    Use as a context manager, or call :meth:`close`; messages must come in time order per
    topic. Examples:
        >>> import tempfile, pathlib
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "r.mcap"
        >>> with Recorder(out) as rec:
        ...     rec.write("/dashkb/decisions", string_msg({"event": "start"}), 0.5)
        >>> read_recording(out)["/dashkb/decisions"][0][0]
        0.5
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        self.single_file = self.path.suffix == ".mcap"
        if self.path.exists():
            if not overwrite:
                raise InvalidInputError(f"{self.path} exists; not overwriting it (remove it, or record elsewhere)")
            if self.path.is_dir():
                shutil.rmtree(self.path)
            else:
                self.path.unlink()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._bag = (self.path.parent / f".{self.path.stem}.bag-{os.getpid()}-{uuid.uuid4().hex[:8]}"
                     if self.single_file else self.path)
        self._writer = Writer(self._bag, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.last_stamp: dict[str, float] = {}
        self.closed = False

    def _connection(self, topic: str):
        conn = self._connections.get(topic)
        if conn is None:
            if topic not in TOPICS:
                raise InvalidInputError(f"topic {topic!r} is not one of the recording's topics {sorted(TOPICS)}")
            conn = self._writer.add_connection(topic, TOPICS[topic], typestore=typestore())
            self._connections[topic] = conn
        return conn

    def write(self, topic: str, msg, stamp_s: float) -> None:
        """Write one message at time ``stamp_s`` [s] (the bag's log time)."""
        if self.closed:
            raise InvalidInputError(f"the recording {self.path} is closed")
        conn = self._connection(topic)
        _time(stamp_s)  # validates
        data = typestore().serialize_cdr(msg, TOPICS[topic])
        self._writer.write(conn, int(round(float(stamp_s) * 1e9)), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.last_stamp[topic] = float(stamp_s)

    def write_all(self, messages: Iterable[tuple[str, object]], stamp_s: float) -> None:
        for topic, msg in messages:
            self.write(topic, msg, stamp_s)

    def write_event(self, ev: Mapping, stamp_s: float) -> None:
        """A loop event as JSON on its topic (:func:`event_topic`)."""
        self.write(event_topic(ev), string_msg(dict(ev)), stamp_s)

    def close(self) -> Path:
        """Finish the bag (and, for one ``.mcap`` file, move it into place). Returns the path."""
        if self.closed:
            return self.path
        self.closed = True
        self._writer.close()
        if self.single_file:
            files = sorted(self._bag.glob("*.mcap"))
            if len(files) != 1:  # pragma: no cover - rosbags writes one storage file
                raise FileFormatError(f"expected one MCAP file in {self._bag}, found {len(files)}")
            os.replace(files[0], self.path)
            shutil.rmtree(self._bag, ignore_errors=True)
        return self.path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_recording(path: str | os.PathLike) -> dict[str, list[tuple[float, object]]]:
    """A recording read back with rosbags: topic -> [(log time [s], message), ...] in time order.

    Raises:
        DataNotFoundError: no such file or folder.
        FileFormatError: rosbags cannot read it.
    """
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise DataNotFoundError(f"no recording at {p}")
    out: dict[str, list[tuple[float, object]]] = {}
    ts = typestore()
    try:
        with Reader(p) as reader:
            for conn, t, raw in reader.messages():
                out.setdefault(conn.topic, []).append((t / 1e9, ts.deserialize_cdr(raw, conn.msgtype)))
    except (OSError, ValueError, KeyError) as exc:
        raise FileFormatError(f"not a readable ROS 2 bag: {exc}", path=str(p)) from None
    except Exception as exc:  # rosbags' ReaderError and its kin
        raise FileFormatError(f"not a readable ROS 2 bag: {exc}", path=str(p)) from None
    return out


# ---------------------------------------------------------------------------------------------
# a saved knowledge base
# ---------------------------------------------------------------------------------------------

def _load_events(path: Path) -> list[dict]:
    events = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            ev = json.loads(line)
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"not a JSON line: {exc.msg}", path=str(path), line=i) from None
        if not isinstance(ev, dict) or "event" not in ev:
            raise FileFormatError("an event must be a JSON object with an 'event' key", path=str(path), line=i)
        events.append(ev)
    return events


def _load_trajectory(path: Path) -> tuple[np.ndarray, list[float] | None]:
    """A trajectory CSV (``t,x,y,theta`` or ``x,y,theta`` columns, one header line allowed)."""
    rows, stamps = [], []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        parts = [s.strip() for s in line.split(",")]
        if not line.strip():
            continue
        try:
            vals = [float(s) for s in parts]
        except ValueError:
            if i == 1:
                continue  # a header
            raise FileFormatError(f"not numbers: {line!r}", path=str(path), line=i) from None
        if len(vals) == 4:
            stamps.append(vals[0])
            rows.append(vals[1:])
        elif len(vals) == 3:
            rows.append(vals)
        else:
            raise FileFormatError(f"expected t,x,y,theta or x,y,theta, got {len(vals)} columns", path=str(path), line=i)
    traj = np.array(rows, dtype=float).reshape(-1, 3)
    return traj, (stamps if len(stamps) == len(rows) and stamps else None)


def export_kb(kb_dir: str | os.PathLike, out: str | os.PathLike, *, map_path: str | os.PathLike | None = None,
              events_path: str | os.PathLike | None = None, trajectory_path: str | os.PathLike | None = None,
              overwrite: bool = False) -> dict:
    """Write a saved knowledge base as a recording (``dashkb export KB --mcap OUT``).

    The knowledge base's layers are written at time 0 (a saved knowledge base keeps no clock):
    places, placeholders, paths, views, rooms, the robot pose and its transforms. Beside them,
    when found (arguments, else the files a ``dashkb build`` / ``explore`` folder holds next to
    its ``kb/``): the global map (``map.yaml``, a ROS map_server map) and the perceptual window
    cut from it at the robot pose; the trajectory (``trajectory.csv``); the loop's events
    (``plans.jsonl``) at their times ``t``, each plan also as a ``/dashkb/plan`` marker array.

    Returns:
        ``{"out", "topics": {topic: count}, "map", "events", "trajectory"}`` (the files used).
    """
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.perception.maps import load_map_yaml

    kb_path = Path(kb_dir)
    kb = KnowledgeBase.load(kb_path, verify_rdf=False)
    base = kb_path.resolve().parent

    def beside(given, name):
        if given is not None:
            p = Path(given)
            if not p.exists():
                raise DataNotFoundError(f"no file {p}")
            return p
        p = base / name
        return p if p.is_file() else None

    mpath, epath, tpath = beside(map_path, "map.yaml"), beside(events_path, "plans.jsonl"), \
        beside(trajectory_path, "trajectory.csv")
    gmap = load_map_yaml(mpath) if mpath is not None else None
    events = _load_events(epath) if epath is not None else []
    traj, stamps = _load_trajectory(tpath) if tpath is not None else (None, None)
    window = window_from_map(gmap, kb.pose) if gmap is not None and kb.pose is not None else None
    with Recorder(out, overwrite=overwrite) as rec:
        rec.write_all(snapshot_messages(kb, 0.0, global_map=gmap, window=window, trajectory=traj,
                                        trajectory_stamps=stamps), 0.0)
        for ev in sorted(events, key=lambda e: float(e.get("t", 0.0))):
            t = max(float(ev.get("t", 0.0)), 0.0)
            rec.write_event(ev, t)
            if ev.get("event") == "plan":
                nodes = [ev["robot"]] if ev.get("robot") is not None else []
                nodes += _plan_nodes(ev.get("actions") or ev.get("frontier") or [])
                rec.write("/dashkb/plan", plan_markers(kb, nodes, t, actions=ev.get("actions") or []), t)
        counts = dict(rec.counts)
    return {"out": str(out), "topics": counts, "map": None if mpath is None else str(mpath),
            "events": None if epath is None else str(epath), "trajectory": None if tpath is None else str(tpath)}


def _plan_nodes(actions: Sequence[str]) -> list[int]:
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


# ---------------------------------------------------------------------------------------------
# a running mapping loop
# ---------------------------------------------------------------------------------------------

class MappingTap:
    """Sends what a running mapping loop knows to a sink (a :class:`Recorder`, or anything with
    ``write(topic, message, stamp_s)``, such as the live view), on the run's own clock.

    Attach it with ``mapper.observers.append(tap)`` (:class:`~dashkb.abox.mapping.Mapper` calls
    it after every message with ``(mapper, msg, report)``). At every processed scan it sends the
    robot pose and the transforms (``odom -> base_link`` from the last odometry reading); the
    global map, the perceptual window, the marker arrays and the trajectory at most once per
    ``period_s`` of the run's clock (they are the large messages), and always at
    :meth:`finish`. Events of a loop go through :meth:`event`.

    Args:
        sink: where the messages go.
        period_s: the least time [s] of the run's clock between two sends of the large messages.
    """

    def __init__(self, sink, *, period_s: float = 1.0):
        if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s >= 0):
            raise InvalidInputError(f"period_s must be a finite number >= 0, got {period_s!r}")
        self.sink = sink
        self.period_s = float(period_s)
        self.stamp = 0.0
        self.odom_pose: Pose2D | None = None
        self._odom_at_kb_pose: Pose2D | None = None  # the odometry when the last scan was processed
        self.stamps: list[float] = []
        self._last_full: float | None = None
        self.plan: list[int] | None = None
        self.plan_actions: list[str] = []
        self._mapper = None

    def _clock(self, t) -> float:
        """The run's clock at a message: its time stamp, never going back, 0 for the first
        message without one."""
        if isinstance(t, (int, float)) and math.isfinite(t) and t >= 0:
            self.stamp = max(self.stamp, float(t))
        return self.stamp

    def __call__(self, mapper, msg, report) -> None:
        from dashkb.perception.sensors import Odometry

        self._mapper = mapper
        stamp = self._clock(getattr(msg, "timestamp", None))
        if isinstance(msg, Odometry):
            self.odom_pose = msg.pose
            return
        if report is None or mapper.kb is None:
            return
        self.stamps.append(stamp)
        self._odom_at_kb_pose = self.odom_pose
        pose = mapper.slam.best_pose()
        if self._last_full is None or stamp - self._last_full >= self.period_s:
            self.send_all(mapper)
            return
        self.sink.write("/dashkb/robot_pose", pose_msg(pose, stamp), stamp)
        self.sink.write("/tf", tf_msg(pose, stamp, odom_pose=self._odom_at_kb_pose), stamp)

    def send_all(self, mapper) -> None:
        """Send every topic now (the large messages too)."""
        if mapper.kb is None:
            return
        stamp = self.stamp
        self._last_full = stamp
        traj = np.array(mapper.trajectory, dtype=float).reshape(-1, 3)
        stamps = self.stamps if len(self.stamps) == len(traj) else None
        window = mapper.layer.window if mapper.layer is not None else None
        msgs = snapshot_messages(mapper.kb, stamp, global_map=mapper.global_map(), window=window, trajectory=traj,
                                 trajectory_stamps=stamps, pose=mapper.kb.pose or mapper.slam.best_pose(),
                                 odom_pose=self._odom_at_kb_pose,
                                 plan=self.plan, plan_actions=self.plan_actions)
        for topic, m in msgs:
            self.sink.write(topic, m, stamp)

    def event(self, ev: Mapping, kb) -> None:
        """A loop event: its JSON on its topic (:func:`event_topic`), at the run's clock. A
        ``plan`` event also sends the plan's markers (the robot's node, then the nodes its moves
        and explorations go to; kept for the later snapshots); an ``end`` event the last full
        snapshot."""
        stamp = self.stamp
        self.sink.write(event_topic(ev), string_msg(dict(ev)), stamp)
        if ev.get("event") == "plan" and kb is not None:
            actions = [str(a) for a in (ev.get("actions") or ev.get("frontier") or [])]
            nodes = ([int(ev["robot"])] if ev.get("robot") is not None else []) + _plan_nodes(actions)
            self.plan, self.plan_actions = nodes, actions
            self.sink.write("/dashkb/plan", plan_markers(kb, nodes, stamp, actions=actions), stamp)
        elif ev.get("event") == "end" and self._mapper is not None:
            self.send_all(self._mapper)

    def finish(self, mapper) -> None:
        """The last full snapshot (the knowledge as the run ends)."""
        self.send_all(mapper)
