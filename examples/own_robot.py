"""Drive the plan-and-explore loop from your own robot, through ``loop.step``.

The loop owns no robot. It needs four methods from one (``dashkb.planning.protocols.Robot``):

* ``observe()``: the laser scans and odometry since the last call (``LaserScan``, ``Odometry``
  of ``dashkb.perception.sensors``);
* ``follow_path(poses)``: drive along poses (K, 3) [m, m, rad] given in the robot's body frame
  at the time of the command (x ahead, y to the left);
* ``turn(angle)``: turn in place by ``angle`` [rad], counter-clockwise;
* ``stop()``;

each command returning ``(status, reason)``, status ``"reached"``, ``"blocked"`` or
``"failed"``. A robot stack with its own control loop (a ROS 2 node) does not hand the loop a
robot at all: it calls ``loop.step(Observations(messages, outcome))`` from its callbacks and
executes the command that comes back (``FollowPath``, ``Turn``, ``AskPerson``), until a result
comes back instead. That is what :func:`run` below does.

The robot here is a toy written against the protocol alone (it imports nothing of the
simulator): it moves exactly as commanded through an occupancy map held in memory, stops
where the map is not free, and reads a laser by marching rays through the map. A real robot
sends the path to its navigation stack and returns what its sensors read.

Run it: ``python examples/own_robot.py`` (the default DGSM for generated floors, on the tiny
"office_corridor" world, finding the small office).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dashkb.perception.tiny_worlds import tiny_world  # noqa: E402
from dashkb.perception.maps import FREE, OccupancyMap  # noqa: E402
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D  # noqa: E402
from dashkb.planning.explore import ExploreLoop, ExploreResult  # noqa: E402
from dashkb.planning.loop_config import ExploreConfig  # noqa: E402
from dashkb.planning.protocols import Answer, AskPerson, FollowPath, Observations, Turn  # noqa: E402


class ToyRobot:
    """A robot that moves exactly as commanded in ``true_map``, with a 180-degree laser."""

    step_m = 0.05          # [m] odometry every 5 cm of travel
    turn_step = 0.1        # [rad] and every 0.1 rad of turning
    speed = 0.5            # [m/s]
    n_beams, max_range = 181, 8.0

    def __init__(self, true_map: OccupancyMap, start: Pose2D):
        self.map = true_map
        self.pose = start
        self.time = 0.0
        self.messages: list = []
        self.angles = np.linspace(-math.pi / 2, math.pi / 2, self.n_beams)
        self._emit()

    # -- the protocol ------------------------------------------------------------------------
    def observe(self) -> list:
        out, self.messages = self.messages, []
        return out

    def follow_path(self, poses: np.ndarray) -> tuple[str, str]:
        for x, y in self.pose.transform_points(np.asarray(poses, dtype=float)[:, :2])[1:]:
            x0, y0 = self.pose.x, self.pose.y
            d = math.hypot(x - x0, y - y0)
            if d < 1e-9:
                continue
            heading = math.atan2(y - y0, x - x0)
            self.turn(math.remainder(heading - self.pose.theta, 2 * math.pi))
            n = int(math.ceil(d / self.step_m))
            for k in range(1, n + 1):
                px, py = x0 + k / n * (x - x0), y0 + k / n * (y - y0)
                if self.map.state_at(np.array([[px, py]]))[0] != FREE:
                    return "blocked", f"the map is not free at ({px:.2f}, {py:.2f}) m"
                self.time += d / n / self.speed
                self.pose = Pose2D(px, py, heading)
                self._emit()
        return "reached", ""

    def turn(self, angle: float) -> tuple[str, str]:
        n = max(1, int(math.ceil(abs(angle) / self.turn_step)))
        for _ in range(n):
            self.time += abs(angle) / n
            self.pose = Pose2D(self.pose.x, self.pose.y, self.pose.theta + angle / n)
            self._emit()
        return "reached", ""

    def stop(self) -> tuple[str, str]:
        return "reached", ""

    # -- the toy's sensors -------------------------------------------------------------------
    def _emit(self) -> None:
        """An odometry reading (perfect here) and a scan at the current pose."""
        self.messages.append(Odometry(self.time, self.pose))
        a = self.pose.theta + self.angles
        r = np.arange(0.05, self.max_range, 0.5 * self.map.resolution)
        pts = np.stack([self.pose.x + np.outer(np.cos(a), r), self.pose.y + np.outer(np.sin(a), r)], axis=-1)
        hit = self.map.state_at(pts.reshape(-1, 2)).reshape(len(a), len(r)) != FREE
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
        ranges = np.where(first >= 0, r[np.maximum(first, 0)], np.inf)
        self.messages.append(LaserScan(self.time, ranges, self.angles, 0.05, self.max_range))


def run(model, *, goal: str = "find-room:small_office", start=(2.5, 1.0, 0.0), mapping=None,
        novelty_threshold=None, max_steps: int = 30) -> ExploreResult:
    """Find ``goal`` in the tiny office world with :class:`ToyRobot`, stepping the loop."""
    true_map = tiny_world("office_corridor").map
    robot = ToyRobot(true_map, Pose2D(*start))
    loop = ExploreLoop(goal, model, config=ExploreConfig(max_steps=max_steps, ask_person=False), mapping=mapping,
                       novelty_threshold=novelty_threshold)
    obs = Observations(robot.observe())
    while True:
        command = loop.step(obs)               # never blocks on the robot
        if isinstance(command, ExploreResult):
            robot.stop()
            return command
        if isinstance(command, FollowPath):
            outcome = robot.follow_path(command.poses)
        elif isinstance(command, Turn):
            outcome = robot.turn(command.angle)
        elif isinstance(command, AskPerson):   # not with ask_person=False; a real person would answer here
            obs = Observations(answer=Answer(None, "nobody"))
            continue
        else:
            outcome = robot.stop()
        obs = Observations(robot.observe(), outcome)


if __name__ == "__main__":
    from dashkb.tbox.models import default_model

    model, info = default_model("generated:0", training="generated")
    res = run(model, novelty_threshold=info.get("novelty_threshold"))
    print(f"{res.goal}: {res.status} ({res.reason}); {res.steps} actions, {res.distance_m:.1f} m by odometry")
