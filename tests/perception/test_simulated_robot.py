"""The simulated robot: paths cut where the true map blocks them, the robot protocol's outcomes,
and observations since the last call."""

import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import OCCUPIED, OccupancyMap
from dashkb.perception.sensors import LaserScan, Odometry
from dashkb.perception.simulated_robot import SimulatedRobot, SimulatorConfig, free_prefix


def test_free_prefix_stops_short_of_the_first_blocked_cell():
    cells = np.zeros((20, 60), np.uint8)
    cells[:, 40:] = OCCUPIED                       # a wall from x = 2.0 m (0.05 m cells)
    m = OccupancyMap(cells, 0.05)
    path = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5]])
    pre, blocked = free_prefix(path, m, margin_m=0.2)
    assert blocked and np.allclose(pre[-1], [1.8, 0.5], atol=0.026) and np.allclose(pre[:2], path[:2])
    pre, blocked = free_prefix(path[:2], m)
    assert not blocked and np.array_equal(pre, path[:2])
    pre, blocked = free_prefix(np.array([[1.9, 0.5], [2.5, 0.5]]), m, margin_m=0.2)
    assert blocked and np.allclose(pre, [[1.9, 0.5], [1.9, 0.5]])   # it does not move at all


def test_the_robot_reports_outcomes_and_observations_since_the_last_call():
    world = tiny_world("blocked_door")
    robot = SimulatedRobot(world.map, (3.6, 1.7, 0.0), SimulatorConfig(), rng=0)
    assert robot.observe() == []
    assert robot.turn(math.pi / 2) == ("reached", "")
    msgs = robot.observe()
    assert msgs and {type(m) for m in msgs} == {LaserScan, Odometry} and robot.observe() == []
    # the last message comes less than one odometry period (0.05 s at 1 rad/s) before the arrival
    assert abs(robot.pose.theta - math.pi / 2) < 0.06 and robot.distance_m < 1e-3
    # a path in the body frame (x ahead: now +y of the world) driven in the true world
    status, reason = robot.follow_path(np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]))
    assert status == "reached" and reason == ""
    assert robot.pose.y == pytest.approx(2.2, abs=0.03) and robot.pose.x == pytest.approx(3.6, abs=0.03)
    ts = [m.timestamp for m in robot.observe()]
    assert ts == sorted(ts) and ts[0] > msgs[-1].timestamp          # one continuous stream
    # the box behind the door (x > 4.35 m) blocks a path east: the robot stops short of it
    robot.turn(-math.pi / 2)
    robot.observe()
    status, reason = robot.follow_path(np.array([[0.0, 0.0], [3.0, 0.0]]))
    assert status == "blocked" and "blocks" in reason and robot.pose.x < 4.35
    assert world.map.state_at(np.array([[robot.pose.x, robot.pose.y]]))[0] == 0
    assert robot.stop() == ("reached", "")
    with pytest.raises(InvalidInputError):
        robot.follow_path(np.zeros((3, 4)))
    with pytest.raises(InvalidInputError, match="speed"):
        SimulatorConfig(speed=0.0)
