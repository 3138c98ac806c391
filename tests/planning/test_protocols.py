"""What passes between the loop, a robot and a person: commands, outcomes, observations."""

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import Odometry, Pose2D
from dashkb.perception.simulated_robot import SimulatedRobot
from dashkb.planning.protocols import (Answer, AskPerson, FollowPath, Observations, Outcome, Person, Question, Robot,
                                       Stop, Turn, execute)
from dashkb.simulation import SimulatedPerson


class _Recorder:
    """A robot against the protocol alone: it records the commands."""

    def __init__(self):
        self.done = []

    def observe(self):
        return [Odometry(0.0, Pose2D(0.0, 0.0, 0.0))]

    def follow_path(self, poses):
        self.done.append(("follow", np.asarray(poses).shape))
        return "blocked", "a box"

    def turn(self, angle):
        self.done.append(("turn", angle))
        return ("reached", "")

    def stop(self):
        self.done.append(("stop",))
        return ("reached", "")


def test_robots_fit_the_protocol_structurally_and_commands_reach_them():
    r = _Recorder()
    assert isinstance(r, Robot) and not isinstance(object(), Robot)
    assert isinstance(SimulatedRobot.__new__(SimulatedRobot), Robot)       # the simulator's, importing no planning
    assert execute(r, FollowPath.from_points([[0, 0], [1, 0]])) == Outcome("blocked", "a box")
    assert execute(r, Turn(0.5)) == ("reached", "") and execute(r, Stop()).status == "reached"
    assert r.done == [("follow", (2, 3)), ("turn", 0.5), ("stop",)]
    q = Question(1, (0.0, 0.0), (), ("corridor",))
    with pytest.raises(InvalidInputError, match="not a robot command"):
        execute(r, AskPerson(q))
    assert isinstance(SimulatedPerson.__new__(SimulatedPerson), Person)


def test_outcomes_and_observations_are_checked():
    assert Outcome.of(["failed", "the nav stack aborted"]) == Outcome("failed", "the nav stack aborted")
    with pytest.raises(InvalidInputError, match="status"):
        Outcome.of(("arrived", ""))
    with pytest.raises(InvalidInputError, match=r"\(status, reason\)"):
        Outcome.of("reached")
    obs = Observations([Odometry(0.0, Pose2D(0, 0, 0))], ("reached", ""))
    assert obs.outcome == Outcome("reached", "")
    with pytest.raises(InvalidInputError, match=r"messages\[0\]"):
        Observations(["a scan"])
    with pytest.raises(InvalidInputError, match="Answer"):
        Observations(answer="corridor")
    assert Observations(answer=Answer(None, "me")).answer.category is None
    p = FollowPath.from_points([[1.0, 1.0]]).poses
    assert p.shape == (1, 3) and p[0, 2] == 0.0
    with pytest.raises(InvalidInputError):
        FollowPath.from_points(np.zeros((0, 2)))
