"""What the plan-and-explore loop needs from a robot and from a person, and what passes between them.

The loop (:class:`~dashkb.planning.explore.ExploreLoop`) owns no robot. Each call of
``loop.step(observations)`` takes what happened since the last call and returns the next
command, or the run's result when it is over; the loop never waits on the robot, so a robot
stack with its own control loop (a ROS 2 node) calls it from its callbacks.
``loop.run(robot, person)`` is the convenience that alternates the two for a robot and a
person implementing the protocols below.

Commands (values the loop returns):

* :class:`FollowPath`: drive along a path of poses given in the robot's body frame at the time
  of the command (x ahead, y to the left; [m, m, rad]);
* :class:`Turn`: turn in place by an angle [rad] (counter-clockwise);
* :class:`Stop`: stop (``run`` sends it when the run is over);
* :class:`AskPerson`: ask a person what the robot's place is (a :class:`Question`).

What comes back (:class:`Observations`): the scans and odometry since the last call (the
types of :mod:`dashkb.perception.sensors`; a ``reference_pose`` on them, a simulator's true
pose, goes to the run's log and distance only, never to the mapping), the :class:`Outcome` of a
robot command (``reached``, ``blocked``, ``failed``, each with a reason) and the
:class:`Answer` to a question (a category key, or None for "don't know", and who gave it).

A robot and a person fit the protocols structurally: :class:`Robot` and :class:`Person` are
``typing.Protocol`` classes, and an implementation needs no import of dashkb.planning (the
simulated robot, :class:`dashkb.perception.simulated_robot.SimulatedRobot`, has none). A robot's
command methods return the outcome as a plain ``(status, reason)`` pair.

Examples:
    >>> cmd = FollowPath.from_points([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    >>> cmd.poses.round(3).tolist()
    [[0.0, 0.0, 0.0], [1.0, 0.0, 1.571], [1.0, 1.0, 1.571]]
    >>> Outcome.of(("blocked", "a box in the door"))
    Outcome(status='blocked', reason='a box in the door')
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol, Union, runtime_checkable

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import LaserScan, Odometry

__all__ = [
    "Robot",
    "Person",
    "FollowPath",
    "Turn",
    "Stop",
    "AskPerson",
    "Command",
    "Outcome",
    "OUTCOMES",
    "Question",
    "Answer",
    "Observations",
    "execute",
]

#: The statuses of a robot command's outcome.
OUTCOMES = ("reached", "blocked", "failed")


class Outcome(NamedTuple):
    """The outcome of a robot command: ``status`` one of :data:`OUTCOMES`, ``reason`` in words
    ("" when reached)."""

    status: str
    reason: str = ""

    @classmethod
    def of(cls, value) -> Outcome:
        """An outcome from a robot's ``(status, reason)`` pair (or an Outcome).

        Raises:
            InvalidInputError: not a pair, or the status is not one of :data:`OUTCOMES`.
        """
        try:
            status, reason = value
        except (TypeError, ValueError):
            raise InvalidInputError(f"a robot command must return (status, reason), got {value!r}") from None
        if status not in OUTCOMES:
            raise InvalidInputError(f"a robot command's status must be one of {OUTCOMES}, got {status!r}")
        return cls(str(status), str(reason))


@dataclass(frozen=True)
class FollowPath:
    """Drive along ``poses`` (K, 3) [m, m, rad], in the robot's body frame when the command was
    given (the first pose is where the robot is, or the first step towards a clear cell)."""

    poses: np.ndarray

    @classmethod
    def from_points(cls, points) -> FollowPath:
        """Poses from points (K, 2) [m], each heading towards the next point (the last keeps
        the heading of the last segment)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) == 0 or not np.isfinite(pts).all():
            raise InvalidInputError(f"a path needs at least one finite point, got shape {pts.shape}")
        d = np.diff(pts, axis=0)
        theta = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        theta = np.concatenate([theta, theta[-1:]]) if len(theta) else np.zeros(1)
        return cls(np.column_stack([pts, theta]))


@dataclass(frozen=True)
class Turn:
    """Turn in place by ``angle`` [rad], counter-clockwise."""

    angle: float


@dataclass(frozen=True)
class Stop:
    """Stop the robot."""


@dataclass(frozen=True)
class Question:
    """What the loop asks a person about the place where the robot stands.

    Attributes:
        place: the place's node id.
        xy: [m] its position in the robot's map.
        categories: its most likely categories by the DGSM, ``(category key, P)``, best first.
        choices: the category keys a person may answer with (the ontology's).
        hoping_for: the category the planner hopes for, if any.
        figure: the path of a figure of the knowledge base with the robot, or None.
    """

    place: int
    xy: tuple[float, float]
    categories: tuple[tuple[str, float], ...]
    choices: tuple[str, ...]
    hoping_for: str | None = None
    figure: str | None = None


@dataclass(frozen=True)
class AskPerson:
    """Ask a person the :class:`Question`; the answer comes back in ``Observations.answer``."""

    question: Question


@dataclass(frozen=True)
class Answer:
    """A person's answer: a category key, or None for "don't know"; ``who`` gave it."""

    category: str | None
    who: str


Command = Union[FollowPath, Turn, Stop, AskPerson]


@dataclass(frozen=True)
class Observations:
    """What happened since the last ``step``: sensor messages, the outcome of a robot command
    (None when there was none), the answer to a question (None when none was asked)."""

    messages: Sequence[LaserScan | Odometry] = ()
    outcome: Outcome | None = None
    answer: Answer | None = None

    def __post_init__(self) -> None:
        for i, m in enumerate(self.messages):
            if not isinstance(m, (LaserScan, Odometry)):
                raise InvalidInputError(f"Observations.messages[{i}] must be a LaserScan or an Odometry, got "
                                        f"{type(m).__name__}")
        if self.outcome is not None:
            object.__setattr__(self, "outcome", Outcome.of(self.outcome))
        if self.answer is not None and not isinstance(self.answer, Answer):
            raise InvalidInputError(f"Observations.answer must be an Answer, got {type(self.answer).__name__}")


@runtime_checkable
class Robot(Protocol):
    """What the loop needs from a robot (see the module docstring). Each command method carries
    the command out (``run`` waits for it) and returns ``(status, reason)``."""

    def observe(self) -> Sequence[LaserScan | Odometry]:
        """The scans and odometry since the last call, in time order."""
        ...

    def follow_path(self, poses: np.ndarray) -> tuple[str, str]:
        """Drive along poses (K, 3) [m, m, rad] in the body frame at the time of the call."""
        ...

    def turn(self, angle: float) -> tuple[str, str]:
        """Turn in place by ``angle`` [rad]."""
        ...

    def stop(self) -> tuple[str, str]:
        """Stop."""
        ...


@runtime_checkable
class Person(Protocol):
    """Someone who answers what a place is: ``name`` (who, stored with each answer) and
    ``ask(question) -> category key or None`` ("don't know")."""

    name: str

    def ask(self, question: Question) -> str | None:
        ...



def execute(robot: Robot, command: Command) -> Outcome:
    """Carry a robot command out (FollowPath, Turn, Stop) and return its outcome.

    Raises:
        InvalidInputError: not a robot command (an AskPerson goes to a person), or the robot
            returned no ``(status, reason)`` pair.
    """
    if isinstance(command, FollowPath):
        return Outcome.of(robot.follow_path(command.poses))
    if isinstance(command, Turn):
        return Outcome.of(robot.turn(command.angle))
    if isinstance(command, Stop):
        return Outcome.of(robot.stop())
    raise InvalidInputError(f"not a robot command: {type(command).__name__}")
