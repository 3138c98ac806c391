"""The knowledge base as ROS 2 messages, and recordings of them as MCAP bags.

Every layer of the knowledge base becomes standard ROS 2 messages (the ``rosbags`` typestore
of ROS 2 Humble, built by :mod:`dashkb.abox.ros_messages`), on fixed topics
(:data:`~dashkb.abox.ros_messages.TOPICS`), in the frames ``map`` (the SLAM map), ``odom`` and
``base_link``:

* ``/map`` (nav_msgs/msg/OccupancyGrid): the global SLAM map (free 0, occupied 100, unknown -1);
* ``/dashkb/perceptual_window`` (nav_msgs/msg/OccupancyGrid): the 10 x 10 m perceptual window;
* ``/dashkb/places`` (visualization_msgs/msg/MarkerArray): one sphere per place (marker ``id`` =
  the place id) coloured by its top category (the colours of ``knowledge.png``); a novel place
  is white, with a ``novel`` text above it;
* ``/dashkb/placeholders`` (MarkerArray): one grey sphere per placeholder;
* ``/dashkb/paths`` (MarkerArray): one line per path, its opacity and width its navigability
  probability, travelled paths dark;
* ``/dashkb/views`` (MarkerArray): the 8 views of each place (green: a path leaves through it);
* ``/dashkb/rooms`` (MarkerArray): each room's places as tiles of its category's colour, and its
  name;
* ``/dashkb/plan`` (MarkerArray): the current plan, a line from the robot's node through the
  nodes its moves and explorations go to;
* ``/dashkb/trajectory`` (nav_msgs/msg/Path): the SLAM trajectory, with its corrections so far;
* ``/dashkb/robot_pose`` (geometry_msgs/msg/PoseStamped): the robot's SLAM pose;
* ``/tf`` (tf2_msgs/msg/TFMessage): ``map -> odom -> base_link``;
* ``/dashkb/plans``, ``/dashkb/decisions``, ``/dashkb/questions`` (std_msgs/msg/String): each
  plan, each decision (start, action, confirm, bet_failed, world_changed, end) and each question
  to a person (``ask``), as the loop's JSON event (the lines of ``plans.jsonl``).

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
import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from dashkb.abox.ros_messages import (
    TOPICS,
    check_stamp,
    event_topic,
    plan_markers,
    plan_nodes,
    pose_msg,
    snapshot_messages,
    string_msg,
    tf_msg,
    typestore,
    window_from_map,
)
from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.sensors import Pose2D

__all__ = ["Recorder", "read_recording", "export_kb", "MappingTap"]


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
        check_stamp(stamp_s)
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
                nodes += plan_nodes(ev.get("actions") or ev.get("frontier") or [])
                rec.write("/dashkb/plan", plan_markers(kb, nodes, t, actions=ev.get("actions") or []), t)
        counts = dict(rec.counts)
    return {"out": str(out), "topics": counts, "map": None if mpath is None else str(mpath),
            "events": None if epath is None else str(epath), "trajectory": None if tpath is None else str(tpath)}


# ---------------------------------------------------------------------------------------------
# a running mapping loop
# ---------------------------------------------------------------------------------------------

class MappingTap:
    """Sends what a running mapping loop knows to a sink (a :class:`Recorder`, or anything with
    ``write(topic, message, stamp_s)``, such as the live view), on the run's own clock.

    Attach it with ``mapper.observers.append(tap)`` (:class:`~dashkb.abox.mapping.Mapper` calls
    it after every message with ``(mapper, msg, report)``). At every processed scan it sends the
    robot pose and the transforms (``odom -> base_link`` from the last odometry reading). The
    large messages (the global map, the perceptual window, the marker arrays and the
    trajectory) go at most once per ``period_s`` of the run's clock, and only when the wall time
    since the last ones is at least ``(1 - budget) / budget`` times what those took to build and
    write, so that they take at most a share ``budget`` of the loop's wall time however large
    the knowledge base grows; and always at :meth:`finish`. Events of a loop go through
    :meth:`event`.

    Args:
        sink: where the messages go.
        period_s: the least time [s] of the run's clock between two sends of the large messages.
        budget: the largest share of the loop's wall time the large messages may take, in (0, 1].
    """

    def __init__(self, sink, *, period_s: float = 1.0, budget: float = 0.05):
        if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s >= 0):
            raise InvalidInputError(f"period_s must be a finite number >= 0, got {period_s!r}")
        if not (isinstance(budget, (int, float)) and 0 < budget <= 1):
            raise InvalidInputError(f"budget must be a share in (0, 1], got {budget!r}")
        self.budget = float(budget)
        self._wall_done = 0.0  # perf_counter() when the last large messages were written
        self._wall_cost = 0.0  # what they took [s]
        self.full_sends = 0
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
        if self._last_full is None or (stamp - self._last_full >= self.period_s and time.perf_counter() - self._wall_done
                                       >= self._wall_cost * (1.0 - self.budget) / self.budget):
            self.send_all(mapper)
            return
        self.sink.write("/dashkb/robot_pose", pose_msg(pose, stamp), stamp)
        self.sink.write("/tf", tf_msg(pose, stamp, odom_pose=self._odom_at_kb_pose), stamp)

    def send_all(self, mapper) -> None:
        """Send every topic now (the large messages too)."""
        if mapper.kb is None:
            return
        t0 = time.perf_counter()
        stamp = self.stamp
        self._last_full = stamp
        traj = np.asarray(mapper.slam.best_trajectory(), dtype=float).reshape(-1, 3)  # with the corrections so far
        stamps = self.stamps if len(self.stamps) == len(traj) else None
        window = mapper.layer.window if mapper.layer is not None else None
        msgs = snapshot_messages(mapper.kb, stamp, global_map=mapper.global_map(), window=window, trajectory=traj,
                                 trajectory_stamps=stamps, pose=mapper.kb.pose or mapper.slam.best_pose(),
                                 odom_pose=self._odom_at_kb_pose,
                                 plan=self.plan, plan_actions=self.plan_actions)
        for topic, m in msgs:
            self.sink.write(topic, m, stamp)
        self._wall_done = time.perf_counter()
        self._wall_cost = self._wall_done - t0
        self.full_sends += 1

    def event(self, ev: Mapping, kb) -> None:
        """A loop event: its JSON on its topic (:func:`event_topic`), at the run's clock. A
        ``plan`` event also sends the plan's markers (the robot's node, then the nodes its moves
        and explorations go to; kept for the later snapshots); an ``end`` event comes after the
        last full snapshot."""
        stamp = self.stamp
        if ev.get("event") == "end" and self._mapper is not None:
            self.send_all(self._mapper)  # the knowledge as the run ends, then the end itself
        self.sink.write(event_topic(ev), string_msg(dict(ev)), stamp)
        if ev.get("event") == "plan" and kb is not None:
            actions = [str(a) for a in (ev.get("actions") or ev.get("frontier") or [])]
            nodes = ([int(ev["robot"])] if ev.get("robot") is not None else []) + plan_nodes(actions)
            self.plan, self.plan_actions = nodes, actions
            self.sink.write("/dashkb/plan", plan_markers(kb, nodes, stamp, actions=actions), stamp)

    def finish(self, mapper) -> None:
        """The last full snapshot (the knowledge as the run ends)."""
        self.send_all(mapper)
