"""The plan-and-explore loop in a simulated world, and the world's ground truth.

A simulated run (:func:`explore`, :func:`simulated_loop`) puts the
:class:`~dashkb.planning.explore.ExploreLoop` together with the simulator's robot on the
world's *true* map (:class:`~dashkb.perception.simulated_robot.SimulatedRobot`) and the
simulated person (:class:`SimulatedPerson`: the world's room annotation where the robot truly
stands, :func:`person_answer`); it runs through the loop's ``step`` like any robot. The world
also gives the start poses (:func:`default_start_pose`: a generated or tiny world's
``meta["start_pose"]``; on a COLD floor the far end of the corridor, :func:`corridor_end_pose`)
and the check of a run's end against the annotation (:func:`true_outcome`, :func:`goal_true`).

This module sits above planning (it imports the simulator and the world); planning itself
imports from perception only the sensor and map types.

Examples:
    >>> from dashkb.perception.tiny_worlds import tiny_world
    >>> default_start_pose(tiny_world("corridor")).as_tuple()
    (0.7, 1.1, 0.0)
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.path import Path as MplPath
from scipy import ndimage

from dashkb.abox.mapping import MappingConfig
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE
from dashkb.perception.sensors import Pose2D
from dashkb.perception.simulated_robot import SimulatedRobot, SimulatorConfig
from dashkb.perception.world import World
from dashkb.planning.explore import ExploreLoop, ExploreResult
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.loop_config import ExploreConfig
from dashkb.planning.protocols import Question
from dashkb.planning.view import category_key
from dashkb.tbox.ontology import categories

__all__ = [
    "explore",
    "simulated_loop",
    "SimulatedPerson",
    "person_answer",
    "default_start_pose",
    "corridor_end_pose",
    "corridor_poses",
    "true_outcome",
    "goal_true",
    "true_room",
]


# ---------------------------------------------------------------------------------------------
# a run in a simulated world
# ---------------------------------------------------------------------------------------------

def _start_pose(world: World, start) -> Pose2D:
    if start is None:
        return default_start_pose(world)
    if isinstance(start, Pose2D):
        return start
    v = [float(x) for x in start]
    if len(v) not in (2, 3):
        raise InvalidInputError(f"start must be (x, y) or (x, y, theta), got {start!r}")
    return Pose2D(*v) if len(v) == 3 else Pose2D(v[0], v[1], 0.0)


def simulated_loop(world: World, goal: str | Goal, model, *, start=None, config: ExploreConfig = ExploreConfig(),
                   simulator: SimulatorConfig = SimulatorConfig(), mapping: MappingConfig | None = None,
                   rng: np.random.Generator | int | None = 0, **loop_kwargs):
    """The loop, the simulated robot and the simulated person of a run in a world.

    Args:
        world: the world (its map is the true map; its annotation answers as the person).
        goal: the loop's goal.
        model: a fitted DGSM.
        start: the start pose (Pose2D or (x, y[, theta])); default :func:`default_start_pose`.
        config: the loop's configuration.
        simulator: the simulated robot's sensors and motion.
        mapping: the mapping loop's parameters (default the loop's).
        rng: one seed for the sensors and the particle filter.
        **loop_kwargs: more :class:`~dashkb.planning.explore.ExploreLoop` arguments.

    Returns:
        ``(loop, robot, person)``; ``loop.run(robot, person)`` runs it.
    """
    start = _start_pose(world, start)
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    robot = SimulatedRobot(world.map, start, simulator, rng=g.integers(2**63))
    info = {"world": world.name, **dict(loop_kwargs.pop("log_info", None) or {})}
    loop = ExploreLoop(goal, model, config=config, mapping=mapping, rng=g, start=start, log_info=info, **loop_kwargs)
    return loop, robot, SimulatedPerson(world, robot)


def explore(world: World, goal: str | Goal, model, **kwargs) -> ExploreResult:
    """Run one plan-and-explore loop in a simulated world (:func:`simulated_loop` arguments)."""
    loop, robot, person = simulated_loop(world, goal, model, **kwargs)
    return loop.run(robot, person)


class SimulatedPerson:
    """The person of a simulated run: answers with the world's room annotation where the robot
    truly stands (:func:`person_answer`)."""

    name = "simulated:annotation"

    def __init__(self, world: World, robot: SimulatedRobot):
        self.world = world
        self.robot = robot

    def ask(self, question: Question) -> str | None:
        return person_answer(self.world, (self.robot.pose.x, self.robot.pose.y))


def person_answer(world, xy) -> str | None:
    """What the simulated person says a place is: the category of the world's room annotation
    at a true position (x, y) [m], as the planner names it: the DGSM class key for a known
    class (``small_office`` for ``1PO``), else its label as a category key (``meeting_room``
    for ``MR``); None where no room is annotated or the code is not in the ontology."""
    room = world.room_at(np.asarray(xy, dtype=float).reshape(1, 2))[0]
    if room is None:
        return None
    cat = categories().get(room.code)
    if cat is None:
        return None
    return cat.dgsm_class if cat.dgsm_class is not None else category_key(cat.label)


# ---------------------------------------------------------------------------------------------
# start poses
# ---------------------------------------------------------------------------------------------

def default_start_pose(world):
    """The start pose of a run in a world: ``meta["start_pose"]`` when the world has one
    (generated and tiny worlds), else :func:`corridor_end_pose` (COLD floors).

    Raises:
        InvalidInputError: the world has neither a start pose nor a corridor (give a start).
    """
    sp = world.meta.get("start_pose") if isinstance(world.meta, dict) else None
    if sp is not None:
        return sp if isinstance(sp, Pose2D) else Pose2D(*[float(v) for v in sp])
    return corridor_end_pose(world)


def _corridor_cells(world, clearance_m: float):
    """The free cells of a world's corridor with ``clearance_m`` to the walls, on its long axis.

    Returns ``(xy (N, 2) [m], clearance (N,) [m], axis (2,), s (N,) [m])``: the cells' centres,
    their distance to the nearest non-free cell, the corridor's principal axis (a fixed sign)
    and each cell's coordinate along it about the centroid.

    Raises:
        InvalidInputError: the world has no corridor room, or no free cell in it with the clearance.
    """
    rooms = [r for r in world.rooms if r.code == "CR"]
    if not rooms:
        raise InvalidInputError(f"world {world.name!r} has no start pose and no corridor (CR) room: give a start "
                                f"pose (--start X Y)")
    room = max(rooms, key=lambda r: r.area)
    m = world.map
    x0, y0 = room.polygon.min(axis=0)
    x1, y1 = room.polygon.max(axis=0)
    pad = clearance_m + 2 * m.resolution
    crop = m.crop(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    dist = ndimage.distance_transform_edt(crop.cells == FREE) * crop.resolution
    rr, cc = np.nonzero(dist >= clearance_m)
    xy = crop.world_from_cell(rr, cc).reshape(-1, 2)
    inside = MplPath(room.polygon).contains_points(xy) if rr.size else np.zeros(0, dtype=bool)
    if not inside.any():
        raise InvalidInputError(f"corridor {room.id} of {world.name!r} has no free cell {clearance_m} m from the walls")
    xy, d = xy[inside], dist[rr[inside], cc[inside]]
    c = xy.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((xy - c).T))
    axis = v[:, int(np.argmax(w))]
    axis = axis if (axis[0], axis[1]) > (0.0, 0.0) else -axis  # a fixed sign: deterministic
    return xy, d, axis, (xy - c) @ axis


def _pose_in_band(xy, d, axis, far, lo: float, hi: float, sign: float):
    """The cell farthest from the walls among those with ``lo <= far <= hi``, heading along
    ``-sign * axis`` (or None when the band is empty)."""
    band = (far >= lo) & (far <= hi)
    if not band.any():
        return None
    k = int(np.flatnonzero(band)[np.argmax(d[band])])
    return Pose2D(float(xy[k, 0]), float(xy[k, 1]), math.atan2(-sign * axis[1], -sign * axis[0]))


def corridor_end_pose(world, *, clearance_m: float = 0.35, end_band_m: float = 1.0):
    """The far end of a world's corridor, chosen from the map and the corridor polygon only.

    The corridor is the largest room of code ``CR``. Its free cells with at least
    ``clearance_m`` to the nearest non-free cell are projected on their principal axis (the
    corridor's long axis) about their mean (the centroid); of the two ends, the one farther from
    the centroid is chosen (ties: the end in the positive axis direction), and in the band of
    ``end_band_m`` [m] at that end, the cell farthest from the walls. The heading points back
    along the axis, into the corridor. Deterministic; it does not look at any goal.

    Raises:
        InvalidInputError: the world has no corridor room, or no free cell in it with the clearance.
    """
    xy, d, axis, s = _corridor_cells(world, clearance_m)
    sign = 1.0 if s.max() >= -s.min() else -1.0
    far = sign * s
    return _pose_in_band(xy, d, axis, far, far.max() - end_band_m, far.max(), sign)


def corridor_poses(world, n: int, *, clearance_m: float = 0.35, band_m: float = 1.0) -> list:
    """``n`` start poses spread evenly along a world's corridor, from the far end
    (:func:`corridor_end_pose`, the first) to the other end: along the long axis at ``n``
    evenly spaced positions, in a band of ``band_m`` [m] around each, the cell farthest from
    the walls; headings point from the far end towards the other. Positions whose band holds no
    cell are left out. Deterministic; it does not look at any goal.

    Raises:
        InvalidInputError: ``n < 1``, or the world has no corridor (see :func:`corridor_end_pose`).
    """
    if not (isinstance(n, int) and n >= 1):
        raise InvalidInputError(f"n must be an int >= 1, got {n!r}")
    xy, d, axis, s = _corridor_cells(world, clearance_m)
    sign = 1.0 if s.max() >= -s.min() else -1.0
    far = sign * s
    hi, lo = far.max(), far.min() + band_m
    out = []
    for t in ([0.0] if n == 1 else np.linspace(0.0, 1.0, n)):
        top = hi - t * (hi - lo)
        p = _pose_in_band(xy, d, axis, far, top - band_m, top, sign)
        if p is not None:
            out.append(p)
    return out


# ---------------------------------------------------------------------------------------------
# the ground truth of a run's end
# ---------------------------------------------------------------------------------------------

def true_outcome(world, goal: str | Goal, res: ExploreResult) -> dict:
    """A run's end checked against the world's annotation: ``{"final_true_room": the annotated
    room at the robot's last true position (id, code, category) or None, "goal_true":
    :func:`goal_true`}``."""
    room = true_room(world, res.true_trajectory[-1] if len(res.true_trajectory) else None)
    return {"final_true_room": room, "goal_true": goal_true(goal, res.status, room)}


def goal_true(goal: str | Goal, status: str, true_room: dict | None) -> bool | None:
    """Whether a find goal's success holds in the world's annotation: the run succeeded and
    the annotated room where the robot stopped is of the goal's category (a doorway is not its
    room). False for a success in a room of another category (the DGSM took it for the goal's,
    and its novelty flag missed it) and for a run that did not succeed; None for goals that
    are not ``find-place`` / ``find-room`` and where the robot stopped outside every annotated
    room.

    Examples:
        >>> goal_true("find-room:small_office", "succeeded", {"id": "7-WS-1", "code": "WS", "category": "workshop"})
        False
        >>> goal_true("find-room:small_office", "succeeded", {"id": "5-1PO-2", "code": "1PO", "category": "small_office"})
        True
    """
    g = parse_goal(goal)
    if g.kind not in ("find-place", "find-room"):
        return None
    if status != "succeeded":
        return False
    if true_room is None:
        return None
    return true_room.get("category") == g.category


def true_room(world, xy) -> dict | None:
    """The world's annotated room at a true position (for checking a run's end against the
    ground truth): id, code and the category as the planner names it."""
    if xy is None:
        return None
    room = world.room_at(np.asarray(xy, dtype=float).reshape(1, 2))[0]
    if room is None:
        return None
    return {"id": room.id, "code": room.code, "category": person_answer(world, xy)}
