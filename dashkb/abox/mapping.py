"""The mapping loop: a sensor stream in, the DASH knowledge base out.

One step per processed scan (section 4 of the paper):

1. the scan and the odometry since the last one go into the SLAM of ``MappingConfig.slam``:
   the graph SLAM (:class:`~dashkb.perception.pose_graph.GraphSlam`, what ``dashkb build``
   runs by default, :func:`mapping_config`) or the RBPF
   (:class:`~dashkb.perception.slam.RbpfSlam`); with the user's own poses, the scan is
   integrated at its interpolated pose (:class:`~dashkb.perception.poses.KnownPoseMapper`);
2. the perceptual layer is the SLAM's map (the best particle's grid, the graph's map of the
   corrected poses) in a 10 x 10 m window around the robot
   (:func:`~dashkb.abox.perceptual.perceptual_layer_from_slam`);
3. the topological layer is updated from the window (placeholders by MPE of P(E | G), paths by
   navigability, placeholders reached become places) through the knowledge base, so the RDF
   view follows (:meth:`~dashkb.abox.kb.KnowledgeBase.update_topology`). Every node is
   anchored to the trajectory pose it was made at (a place promoted from a placeholder: the
   pose at which the robot reached it), as an offset in that pose's frame; when the SLAM
   corrects that pose (the RBPF's best particle switches to another history, a pose graph
   closes a loop) the node moves with it, before the update
   (:meth:`~dashkb.abox.kb.KnowledgeBase.move_nodes`, written through);
4. every new place gets its peripersonal polar grid from the window at the place
   (:func:`~dashkb.perception.polar.polar_grid_from_occupancy_map`, visibility on, heading 0 =
   the map's x axis, as in the COLD place dataset the DGSM learns from);
5. the DGSM gives each new place its category distribution and log-likelihood; the novelty
   flag follows from the model's threshold (:meth:`~dashkb.abox.kb.KnowledgeBase.update_semantics`).

:func:`build_knowledge_base` runs the loop over a stream and :func:`run_build` is the ``dashkb
build`` job. The scoring against a world's rooms and the figures are in
:mod:`~dashkb.abox.mapping_outputs` (re-exported here: :func:`evaluate_against_world`,
:func:`place_match_rate`, :func:`draw_knowledge`, :func:`draw_perceptual_window`).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dashkb.abox.kb import KnowledgeBase
from dashkb.abox.mapping_outputs import (
    CLASS_COLOURS,
    draw_knowledge,
    draw_perceptual_window,
    evaluate_against_world,
    place_match_rate,
)
from dashkb.abox.rdf import kb_id_from_name
from dashkb.abox.topological import TopologicalLayer, TopologyParams
from dashkb.abox.semantic import UNKNOWN_READINGS
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OccupancyMap
from dashkb.perception.sensors import LaserScan, Pose2D, SensorStream
from dashkb.perception.pose_graph import GraphSlamConfig
from dashkb.perception.slam import SlamConfig, make_slam

__all__ = [
    "MappingConfig",
    "mapping_config",
    "Mapper",
    "TIMING_PARTS",
    "MappingResult",
    "build_knowledge_base",
    "evaluate_against_world",
    "draw_knowledge",
    "draw_perceptual_window",
    "place_match_rate",
    "CLASS_COLOURS",
    "run_build",
]


def _mapping_slam_config() -> SlamConfig:
    return SlamConfig(linear_update=0.25, angular_update=0.25)


#: The SLAMs the mapping loop runs (``dashkb build --slam``); the first is the default.
SLAM_METHODS = ("graph", "rbpf")


@dataclass(frozen=True)
class MappingConfig:
    """Parameters of the mapping loop.

    Attributes:
        slam: the SLAM's parameters: a :class:`~dashkb.perception.slam.SlamConfig` runs the
            RBPF, a :class:`~dashkb.perception.pose_graph.GraphSlamConfig` the graph SLAM
            (:func:`~dashkb.perception.slam.make_slam`; :func:`mapping_config` picks one by
            name). The default is the RBPF with GMapping's defaults except the update
            thresholds: a scan is processed after 0.25 m of travel or 0.25 rad of turning
            (GMapping: 1 m, 0.5 rad), so that the topological layer, whose lattice is 0.8 m,
            sees the robot reach each placeholder it passes (the graph SLAM's own node
            thresholds, 0.25 m / 0.2 rad, do the same).
        topology: the topological layer's parameters (potentials, lattice, reach distance).
        window_size: side of the perceptual window [m] (the paper's 10 m).
        flush_every: send the RDF view's changes to the store every this many updates (and at
            the end); queries always see the latest state, since the knowledge base flushes
            before any read.
        follow_corrections: move every node with the trajectory pose it is anchored to when the
            SLAM corrects that pose by more than one map cell (``slam.resolution``); False: nodes
            stay where they were made.
        semantic_unknown: how a new place's category posterior reads the UNKNOWN cells of its
            grid (:func:`~dashkb.abox.semantic.semantics_from_model`): ``"both"`` (default: the
            product of the posterior with UNKNOWN as a value, as the DGSM was trained, and the
            one with UNKNOWN marginalised; in the robot's own map an unknown cell may be a wall
            or space not yet seen), ``"value"`` or ``"marginalise"``.
    """

    slam: SlamConfig | GraphSlamConfig = field(default_factory=_mapping_slam_config)
    topology: TopologyParams = TopologyParams()
    window_size: float = 10.0
    flush_every: int = 20
    semantic_unknown: str = "both"
    follow_corrections: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.slam, (SlamConfig, GraphSlamConfig)):
            raise InvalidInputError(f"MappingConfig.slam must be a SlamConfig or a GraphSlamConfig, got "
                                    f"{type(self.slam).__name__}")
        if not (math.isfinite(self.window_size) and self.window_size > 2 * self.topology.lattice_spacing):
            raise InvalidInputError(f"MappingConfig.window_size must exceed two lattice spacings, got {self.window_size!r}")
        if self.flush_every < 1:
            raise InvalidInputError(f"MappingConfig.flush_every must be >= 1, got {self.flush_every!r}")
        if self.semantic_unknown not in UNKNOWN_READINGS:
            raise InvalidInputError(f"MappingConfig.semantic_unknown must be one of {UNKNOWN_READINGS}, got "
                                    f"{self.semantic_unknown!r}")


def mapping_config(slam: str = "graph", *, particles: int | None = None, **fields) -> MappingConfig:
    """The mapping loop's configuration with the SLAM named ``slam`` (what ``dashkb build
    --slam`` runs): ``"graph"`` (the default, as for ``dashkb map``) the
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig` defaults, ``"rbpf"`` the
    :class:`MappingConfig` default RBPF; ``particles`` (RBPF only) and the other ``fields`` of
    :class:`MappingConfig` as given.

    Raises:
        InvalidInputError: an unknown SLAM, or ``particles`` with the graph SLAM.
    """
    if slam not in SLAM_METHODS:
        raise InvalidInputError(f"slam must be one of {SLAM_METHODS}, got {slam!r}")
    if slam == "graph":
        if particles is not None:
            raise InvalidInputError("particles apply to the RBPF only (slam='rbpf'); the graph SLAM has none")
        return MappingConfig(slam=GraphSlamConfig(), **fields)
    base = _mapping_slam_config()
    if particles is not None:
        base = replace(base, particles=int(particles))
    return MappingConfig(slam=base, **fields)


@dataclass
class MappingResult:
    """The outcome of a mapping run.

    Attributes:
        kb: the knowledge base (all four layers and the RDF view).
        trajectory: the SLAM poses (K, 3) [m, m, rad] of the processed scans, as the SLAM
            has them at the end (with every correction: the RBPF's best particle's ancestry,
            the graph's optimised nodes), the trajectory the global map is made from.
        reference: the reference poses (K, 3) of those scans (None where the source has none).
        scans: scans read; processed: scans the filter processed (= topological updates).
        wall_s: wall time of the run [s]; update_ms: mean time per processed scan [ms]
            (SLAM, topological and semantic update together); slam_ms: the filter's share.
        perceptual: the last perceptual layer.
        global_map: the best particle's whole grid as a trinary map (for figures).
        skipped: with external poses, the scans outside the poses' time span (left out):
            ``{"scan": index, "time": t [s], "message": str}``; empty otherwise.
        moved: node moves made to follow SLAM corrections (one per node and correction).
        loop_closures: closures the graph SLAM accepted (0 for the RBPF and known poses).
        warnings: the SLAM's self-check, ``{"scan": int, "message": str}`` where it seemed lost.
    """

    kb: KnowledgeBase
    trajectory: np.ndarray
    reference: np.ndarray | None
    scans: int
    processed: int
    wall_s: float
    update_ms: float
    slam_ms: float
    perceptual: object
    global_map: OccupancyMap
    skipped: list = field(default_factory=list)
    moved: int = 0
    loop_closures: int = 0
    warnings: list = field(default_factory=list)


#: The parts of a processed scan that ``Mapper(timings=...)`` times [ms]: ``slam`` the filter
#: (this scan and the odometry and skipped scans since the last processed one), ``window`` the
#: perceptual window cropped from the best particle, ``topology`` the topological layer's own
#: update (potentials, MPE placement, navigability, paths), ``polar`` the new places' polar
#: grids, ``dgsm`` the model's inference on them, ``kb`` the rest (the knowledge base's
#: write-through: RDF rendering and staging of the changed nodes, paths, grids and semantics,
#: the robot pose, the periodic flush with rooms and navigation regions), ``total`` all of it.
TIMING_PARTS = ("slam", "window", "topology", "polar", "dgsm", "kb", "total")


def _timed_call(fn, clock: dict, key: str):
    """``fn`` that adds its wall-clock time [s] to ``clock[key]``."""

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            clock[key] = clock.get(key, 0.0) + time.perf_counter() - t

    return wrapper


class _TimedModel:
    """A DGSM-like model whose inference time [s] is added to ``clock["dgsm"]``."""

    def __init__(self, model, clock: dict):
        self._model = model
        self.classes_ = model.classes_
        self.predict_proba = _timed_call(model.predict_proba, clock, "dgsm")
        self.score_samples = _timed_call(model.score_samples, clock, "dgsm")

    def __getattr__(self, name):
        return getattr(self._model, name)


class Mapper:
    """The mapping loop, fed one message at a time (what a robot, or the explore loop, runs).

    Args:
        model: a fitted DGSM (or any estimator with ``classes_``, ``predict_proba`` and
            ``score_samples`` over (N, 56, 21) polar grids).
        config: loop parameters.
        kb_id: the knowledge base's id (names its IRIs); any name is made into a valid id
            (:func:`~dashkb.abox.rdf.kb_id_from_name`), so a world's path will do.
        rng: randomness of the particle filter (the graph SLAM is deterministic).
        novelty_threshold: the log-likelihood below which a place is novel (chosen on training
            data, see :mod:`dashkb.abox.semantic`); None leaves the semantic layer's default.
        poses: the user's own poses (:class:`~dashkb.perception.poses.PoseTrack`): the scans
            are then integrated at the poses interpolated to their times
            (:class:`~dashkb.perception.poses.KnownPoseMapper`, with the update thresholds of
            ``config.slam``) instead of running the filter; ``rng`` is then unused.
        timings: a dict to fill with the wall-clock time [ms] of every processed scan, split
            into the parts of :data:`TIMING_PARTS` (one list per part, one entry per processed
            scan); None (the default) times nothing. Timing changes no result.

    After the first processed scan, :attr:`kb` is the knowledge base and :attr:`layer` the
    perceptual layer; :attr:`anchors` maps each node to ``(k, dx, dy)``: the index of the
    trajectory pose it is anchored to (among the processed scans) and its offset [m] in that
    pose's frame; :attr:`moved` counts the node moves made to follow corrections.
    :meth:`feed` returns the topological layer's
    :class:`~dashkb.abox.topological.UpdateReport` for a processed scan, else None.
    :attr:`observers` (a list, empty by default) are called after every message as
    ``observer(mapper, msg, report)`` (``report`` None for a message that was not processed),
    e.g. a :class:`~dashkb.abox.recording.MappingTap` recording the run.
    """

    def __init__(self, model, *, config: MappingConfig = MappingConfig(), kb_id: str = "kb",
                 rng: np.random.Generator | int | None = 0, novelty_threshold: float | None = None,
                 timings: dict | None = None, poses=None):
        from dashkb.abox.semantic import class_keys

        if len(getattr(model, "classes_", [])) == 0:
            raise InvalidInputError("model must be fitted (it has no classes_)")
        self.model = model
        self.config = config
        self.kb_id = kb_id_from_name(kb_id)
        self.novelty_threshold = novelty_threshold
        self.classes = class_keys(list(np.asarray(model.classes_).tolist()), None)
        if poses is not None:
            from dashkb.perception.poses import KnownPoseMapper

            self.slam = KnownPoseMapper(poses, config.slam)
        else:
            self.slam = make_slam(config.slam, rng)
        self.kb: KnowledgeBase | None = None
        self.layer = None
        self.updates = 0
        self.trajectory: list[np.ndarray] = []
        self.reference: list[np.ndarray] = []
        self.any_reference = False
        if timings is not None and not isinstance(timings, dict):
            raise InvalidInputError(f"timings must be a dict or None, got {type(timings).__name__}")
        self.timings = timings
        if timings is not None:
            for part in TIMING_PARTS:
                timings.setdefault(part, [])
        self.anchors: dict[int, tuple[int, float, float]] = {}
        self.moved = 0
        self._checked = np.zeros((0, 3))  # the trajectory the nodes were last checked against
        self._clock: dict[str, float] = {}  # seconds spent in the timed calls of this scan
        self._between = 0.0  # seconds the filter spent on the messages since the last processed scan
        self.observers: list = []

    def anchor_places(self, places, clock: dict | None = None) -> None:
        """Give places their peripersonal grid from the current perceptual window and classify
        them (``MappingConfig.semantic_unknown``): what every new place gets, and what a place
        the robot looks around at again (the explore loop) gets anew. ``clock``: add the time of
        the polar transforms and of the DGSM to ``clock["polar"]`` / ``clock["dgsm"]``.

        Raises:
            InvalidInputError: no scan processed yet (no window).
        """
        from dashkb.perception.polar import polar_grid_from_occupancy_map

        if self.layer is None or self.kb is None:
            raise InvalidInputError("anchor_places needs a processed scan (the perceptual window)")
        places = [int(p) for p in places]
        kb, window = self.kb, self.layer.window
        for p in places:
            x, y = kb.topology.graph.nodes[p]["xy"]
            t = time.perf_counter()
            grid = polar_grid_from_occupancy_map(window, Pose2D(x, y, 0.0))
            if clock is not None:
                clock["polar"] = clock.get("polar", 0.0) + time.perf_counter() - t
            kb.set_grid(p, grid)
        kb.update_semantics(_TimedModel(self.model, clock) if clock is not None else self.model, places,
                            unknown=self.config.semantic_unknown)

    def feed(self, msg):
        """Feed one message (LaserScan or Odometry); a processed scan updates every layer."""
        from dashkb.abox.perceptual import perceptual_layer_from_slam
        from dashkb.abox.semantic import SemanticLayer

        timed = self.timings is not None
        t_start = time.perf_counter() if timed else 0.0
        if not self.slam.add(msg):
            if timed:
                self._between += time.perf_counter() - t_start
            for observer in self.observers:
                observer(self, msg, None)
            return None
        clock = self._clock
        if timed:
            clock.clear()
            t = time.perf_counter()
            between, self._between = self._between, 0.0
            clock["slam"] = t - t_start + between
        cfg = self.config
        pose = self.slam.best_pose()
        trajectory = self.slam.best_trajectory()
        if self.kb is not None and cfg.follow_corrections:
            self._follow_corrections(trajectory)
        self.layer = perceptual_layer_from_slam(self.slam, size=cfg.window_size, timestamp=msg.timestamp)
        window = self.layer.window
        if timed:
            clock["window"] = time.perf_counter() - t
        if self.kb is None:
            topo = TopologicalLayer(origin=(pose.x, pose.y), params=cfg.topology)
            if timed:  # time the layer's own update apart from the knowledge base's write-through
                topo.update = _timed_call(topo.update, clock, "topology")
            self.kb = KnowledgeBase(self.kb_id, topology=topo, semantics=SemanticLayer(classes=self.classes),
                                    autoflush=False)
            if self.novelty_threshold is not None:
                self.kb.set_novelty_threshold(float(self.novelty_threshold))
        kb = self.kb
        rep = kb.update_topology(window, (pose.x, pose.y))
        for n in rep.removed_placeholders:
            self.anchors.pop(int(n), None)
        self._anchor(rep.new_places + rep.new_placeholders, len(trajectory) - 1, pose)
        if rep.new_places:
            self.anchor_places(rep.new_places, clock if timed else None)
        kb.set_pose(pose)
        self.updates += 1
        if self.updates % cfg.flush_every == 0:
            kb.flush()
        self.trajectory.append(pose.as_array())
        ref = getattr(msg, "reference_pose", None)
        if ref is not None:
            self.any_reference = True
            self.reference.append(ref.as_array())
        else:
            self.reference.append(np.full(3, np.nan))
        if timed:
            self._record(clock, time.perf_counter() - t_start + between)
        for observer in self.observers:
            observer(self, msg, rep)
        return rep

    def _anchor(self, nodes, k: int, pose: Pose2D) -> None:
        """Anchor nodes to trajectory pose ``k`` (``pose``, the current estimate of it)."""
        g = self.kb.topology.graph
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        for n in nodes:
            dx, dy = g.nodes[n]["xy"][0] - pose.x, g.nodes[n]["xy"][1] - pose.y
            self.anchors[int(n)] = (int(k), c * dx + s * dy, -s * dx + c * dy)

    def _follow_corrections(self, trajectory: np.ndarray) -> None:
        """Move the nodes whose anchor pose the SLAM has corrected by more than one map cell.

        Only when the SLAM changed a pose since the last check (a loop closure, a particle
        switch) are the nodes looked at, all at once (one array operation, one
        :meth:`~dashkb.abox.kb.KnowledgeBase.move_nodes`)."""
        prev = self._checked
        self._checked = trajectory.copy()
        k = len(prev)
        if k and k <= len(trajectory) and np.array_equal(trajectory[:k], prev):
            return  # nothing corrected: the poses the nodes are anchored to are as they were
        g = self.kb.topology.graph
        for n in [n for n in self.anchors if n not in g]:
            del self.anchors[n]
        if not self.anchors:
            return
        nodes = np.fromiter(self.anchors, dtype=np.int64, count=len(self.anchors))
        a = np.array([self.anchors[int(n)] for n in nodes], dtype=np.float64)
        p = trajectory[a[:, 0].astype(np.int64)]
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        new = np.column_stack([p[:, 0] + c * a[:, 1] - s * a[:, 2], p[:, 1] + s * a[:, 1] + c * a[:, 2]])
        cur = np.array([g.nodes[int(n)]["xy"] for n in nodes], dtype=np.float64)
        moved = np.flatnonzero(np.hypot(*(new - cur).T) > self.config.slam.resolution)
        if len(moved):
            self.kb.move_nodes({int(nodes[i]): new[i] for i in moved})
            self.moved += len(moved)

    def _record(self, clock: dict, total: float) -> None:
        """Append this scan's parts [ms] to :attr:`timings` (``kb`` is the remainder of ``total``)."""
        parts = {k: clock.get(k, 0.0) for k in TIMING_PARTS[:5]}
        parts["kb"] = max(total - sum(parts.values()), 0.0)
        parts["total"] = total
        for k, v in parts.items():
            self.timings[k].append(1000.0 * v)

    def global_map(self) -> OccupancyMap:
        """The best particle's whole grid as a trinary map."""
        from dashkb.perception.occupancy import occupancy_map_from_log_odds

        return occupancy_map_from_log_odds(self.slam.best_grid(), name="slam")


def build_knowledge_base(
    stream: SensorStream,
    model,
    *,
    config: MappingConfig = MappingConfig(),
    kb_id: str = "kb",
    rng: np.random.Generator | int | None = 0,
    progress: bool = True,
    max_scans: int | None = None,
    novelty_threshold: float | None = None,
    timings: dict | None = None,
    poses=None,
    observers: list | tuple = (),
) -> MappingResult:
    """Run the mapping loop over a stream (see the module docstring and :class:`Mapper`).

    Args:
        stream: scans and odometry in time order (a log, a bag, the simulator).
        model, config, kb_id, rng, novelty_threshold, timings, poses: see :class:`Mapper`.
        progress: show a progress bar (scans read) on stderr.
        max_scans: stop after this many scans.
        observers: :attr:`Mapper.observers` of the run (e.g. a recording's tap).
    """
    from dashkb.perception.io import progress_bar

    if max_scans is not None and int(max_scans) < 1:
        raise InvalidInputError(f"max_scans must be >= 1, got {max_scans!r}")
    mapper = Mapper(model, config=config, kb_id=kb_id, rng=rng, novelty_threshold=novelty_threshold,
                    timings=timings, poses=poses)
    mapper.observers.extend(observers)
    total = stream.meta.get("scans") if isinstance(stream.meta, dict) else None
    if max_scans is not None and isinstance(total, int):
        total = min(total, int(max_scans))
    bar = progress_bar(total, unit="scan", desc="mapping", enabled=progress)
    t0 = time.perf_counter()
    try:
        for msg in stream:
            rep = mapper.feed(msg)
            if not isinstance(msg, LaserScan):
                continue
            bar.update(1)
            if rep is not None:
                bar.set_postfix(places=len(mapper.kb.topology.places()),
                                placeholders=len(mapper.kb.topology.placeholders()))
            if max_scans is not None and mapper.slam.scans >= int(max_scans):
                break
    finally:
        bar.close()
    kb = mapper.kb
    if kb is None:
        extra = ""
        if poses is not None:
            a, b = poses.span
            extra = f" (every scan lies outside the poses' time span [{a:.6f}, {b:.6f}] s of {poses.source})"
        raise InvalidInputError(f"{stream.source or 'the stream'}: no scan was processed{extra}, nothing to map")
    kb.flush()
    for observer in observers:
        if hasattr(observer, "finish"):
            observer.finish(mapper)
    wall = time.perf_counter() - t0
    slam = mapper.slam
    return MappingResult(
        kb=kb,
        trajectory=slam.best_trajectory().reshape(-1, 3),
        reference=np.array(mapper.reference).reshape(-1, 3) if mapper.any_reference else None,
        scans=slam.scans,
        processed=slam.processed,
        wall_s=wall,
        update_ms=1000.0 * wall / max(slam.processed, 1),
        slam_ms=1000.0 * slam.slam_s / max(slam.processed, 1),
        perceptual=mapper.layer,
        global_map=mapper.global_map(),
        skipped=list(getattr(slam, "skipped", [])),
        moved=mapper.moved,
        loop_closures=int(getattr(slam, "loop_closures", 0)),
        warnings=[dict(w) for w in getattr(slam, "warnings", [])],
    )


# ---------------------------------------------------------------------------------------------
# the `dashkb build` job
# ---------------------------------------------------------------------------------------------

def _authors_place_counts(world_name: str, data_dir) -> dict | None:
    """Places (non-placeholder nodes) of the authors' topological maps of a COLD floor."""
    if not world_name.startswith("cold:"):
        return None
    from dashkb.perception.cold import list_topomaps, load_topomap
    from dashkb.perception.io import default_data_dir

    building, _, floor = world_name.partition(":")[2].rpartition("-")
    root = (Path(data_dir) if data_dir is not None else default_data_dir()) / "cold-graphspn"
    try:
        seqs = list_topomaps(root, building.capitalize())
    except Exception:  # noqa: BLE001 - the comparison is optional
        return None
    counts = {}
    for name, folder in seqs.items():
        if name.startswith(f"floor{floor}_") and "_base_" not in name:
            topo = load_topomap(folder)
            counts[name] = int((~topo.placeholder).sum())
    if not counts:
        return None
    return {"sequences": counts, "mean": float(np.mean(list(counts.values())))}


def run_build(*, world: str | None = None, log: str | None = None, model_path: str | None = None,
              out_dir: str | os.PathLike, data_dir=None, seed: int = 0, route_seed: int | None = None,
              max_scans: int | None = None,
              particles: int | None = None, progress: bool = True, scan_topic: str | None = None,
              odom_topic: str | None = None, novelty_threshold: float | None = None,
              poses: str | None = None, pose_topic: str | None = None,
              record: str | os.PathLike | None = None, slam: str = "graph") -> dict:
    """Build a knowledge base from a world (the simulator drives a route through every room) or
    a recorded log / bag, and write it with its figures. Returns the summary ``dashkb build``
    prints and writes with ``--json`` (see the README for the keys).

    ``seed`` seeds the laser and odometry noise and the particle filter; ``route_seed`` the
    simulated route's start (default: ``seed``), so that two noise seeds can drive one route.
    ``poses`` (a TUM or CSV pose file, :func:`~dashkb.perception.poses.read_pose_file`) or
    ``pose_topic`` (a topic of the bag ``log``, :func:`~dashkb.perception.rosbag.read_pose_topic`)
    replace the filter by the user's own poses (with ``log`` only).
    ``record``: also write the run as an MCAP ROS 2 bag there (:mod:`dashkb.abox.recording`).
    ``slam``: the SLAM of the loop (:func:`mapping_config`): ``"graph"`` (default, as ``dashkb
    map``) or ``"rbpf"``; ``particles`` apply to the RBPF only."""
    from dashkb.perception.sources import open_source

    if (world is None) == (log is None):
        raise InvalidInputError("give exactly one of a world (--world) and a log or bag (--log)")
    config = mapping_config(slam, particles=particles)
    from dashkb.perception.poses import pose_summary
    from dashkb.perception.sources import external_poses

    track = external_poses(log, poses, pose_topic)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    w = None
    if world is not None:
        from dashkb.perception.simulator import LaserConfig, route_through_rooms, simulate_drive
        from dashkb.perception.world import world_from_name

        w = world_from_name(world, data_dir=data_dir)
        rs = seed if route_seed is None else route_seed
        route = w.meta.get("route") if w.meta.get("route") is not None else route_through_rooms(w, rng=rs)
        stream = simulate_drive(w, np.asarray(route), laser=LaserConfig(), rng=seed)
    else:
        from dashkb.perception.sources import odometry_topic_beside

        stream = open_source(log, scan_topic=scan_topic, odom_topic=odometry_topic_beside(log, pose_topic, odom_topic))
    threshold = None
    if model_path is not None:
        from dashkb.tbox.models import load_trained

        model, model_info = load_trained(model_path)  # its info (name, threshold) from MODEL.meta.json or MODEL.json
    else:
        from dashkb.tbox.models import default_model

        model, model_info = default_model(world, data_dir=data_dir, progress=progress)
    threshold = novelty_threshold if novelty_threshold is not None else model_info.get("novelty_threshold")
    if threshold is None:
        threshold = getattr(model, "novelty_threshold_", None)
    name = (world or Path(log).name).replace(":", "-").replace("/", "-")
    recorder = None
    observers = []
    if record is not None:
        from dashkb.abox.recording import MappingTap, Recorder

        recorder = Recorder(record, overwrite=True)
        observers.append(MappingTap(recorder))
    try:
        res = build_knowledge_base(stream, model, config=config, kb_id=kb_id_from_name(name), rng=seed, progress=progress,
                                   max_scans=max_scans, novelty_threshold=threshold, observers=observers,
                                   poses=track)
    finally:
        if recorder is not None:
            recorder.close()
    kb = res.kb
    kb.set_metadata("source", world or str(log))
    kb.set_metadata("model", {k: v for k, v in model_info.items() if isinstance(v, (str, int, float, bool))})
    kb_dir = kb.save(out / "kb")
    from dashkb.perception.io import atomic_write_text
    from dashkb.perception.maps import save_map_yaml

    map_yaml = save_map_yaml(res.global_map, out / "map.yaml")  # the robot's map, beside kb/ (dashkb export)
    atomic_write_text(out / "trajectory.csv", "x,y,theta\n" + "".join(f"{x!r},{y!r},{t!r}\n" for x, y, t in
                                                                      res.trajectory.tolist()))
    figures = [str(draw_knowledge(kb, out / "knowledge.png", world=w,
                                  background=None if w is not None else res.global_map,
                                  trajectory=res.trajectory, title=f"{name}: topological and semantic layers"))]
    if res.perceptual is not None:
        figures.append(str(draw_perceptual_window(kb, res.perceptual, out / "perceptual-window.png")))
    summary: dict = {
        "source": world or str(log),
        "method": "poses" if track is not None else slam,
        "scans": res.scans,
        "processed": res.processed,
        "places": len(kb.topology.places()),
        "placeholders": len(kb.topology.placeholders()),
        "components": len(kb.topology.components()),
        "moved_nodes": res.moved,
        "loop_closures": res.loop_closures,
        "warnings": [dict(w) for w in res.warnings],
        "update_ms": res.update_ms,
        "slam_ms": res.slam_ms,
        "wall_s": time.perf_counter() - t0,
        "seed": int(seed),
        "route_seed": None if w is None else int(seed if route_seed is None else route_seed),
        "kb": str(kb_dir),
        "map": str(map_yaml),
        "figures": figures,
        "model": {k: v for k, v in model_info.items() if isinstance(v, (str, int, float, bool))},
    }
    if track is not None:
        summary["poses"] = pose_summary(track, res.skipped)
    if recorder is not None:
        summary["recording"] = {"path": str(recorder.path), "topics": dict(recorder.counts)}
    if w is not None and w.rooms:
        ev = evaluate_against_world(kb, w)
        summary.update({k: ev[k] for k in ("mean_spacing_m", "coverage", "semantic_accuracy", "novelty")})
        summary["paths"] = ev["paths"]
    authors = _authors_place_counts(world, data_dir) if world else None
    if authors:
        summary["authors_places"] = authors
    return summary
