"""The simulated world of the loop: start poses from the map, the simulated person's answers."""

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.world import Room, World
from dashkb.planning.protocols import Question
from dashkb.simulation import SimulatedPerson, corridor_end_pose, corridor_poses, person_answer


def test_corridor_end_pose_is_the_end_farther_from_the_centroid():
    # a corridor 10 m long that widens at its east end: its centroid lies east of the middle,
    # so the far end is the west one, and the robot faces east, back into the corridor
    cells = np.full((60, 210), OCCUPIED, np.uint8)
    cells[4:40, 4:204] = FREE                      # x 0.2..10.2, y 0.2..2.0
    cells[40:56, 160:204] = FREE                   # a bay x 8.0..10.2, y 2.0..2.8
    poly = np.array([[0.2, 0.2], [10.2, 0.2], [10.2, 2.8], [8.0, 2.8], [8.0, 2.0], [0.2, 2.0]])
    world = World("test:corridor", OccupancyMap(cells, 0.05), (Room("1-CR-1", "CR", poly),), {})
    p = corridor_end_pose(world)
    assert 0.5 <= p.x <= 1.6 and abs(p.y - 1.1) < 0.15 and abs(p.theta) < 0.2
    assert world.map.state_at(np.array([[p.x, p.y]]))[0] == FREE
    assert corridor_end_pose(world).as_tuple() == p.as_tuple()    # deterministic
    # spread along the corridor: the far end first, then eastwards, all facing east
    poses = corridor_poses(world, 4)
    assert poses[0].as_tuple() == p.as_tuple()
    xs = [q.x for q in poses]
    assert len(poses) == 4 and xs == sorted(xs) and xs[-1] > 8.5
    assert np.diff(xs).min() > 2.0 and all(abs(q.theta) < 0.2 for q in poses)
    assert (world.map.state_at(np.array([[q.x, q.y] for q in poses])) == FREE).all()
    with pytest.raises(InvalidInputError):
        corridor_poses(world, 0)


def test_person_answers_with_the_planners_category_names():
    w = tiny_world("office_corridor")
    assert person_answer(w, (3.3, 4.0)) == "small_office"           # 1PO: the DGSM's class key
    assert person_answer(w, (6.0, 1.0)) == "corridor"
    assert person_answer(w, (-5.0, -5.0)) is None


def test_the_simulated_person_answers_where_the_robot_truly_stands():
    class At:
        class pose:
            x, y = 3.3, 4.0

    person = SimulatedPerson(tiny_world("office_corridor"), At)
    q = Question(7, (0.0, 0.0), (("corridor", 0.9),), ("corridor", "small_office"))
    assert person.ask(q) == "small_office" and person.name.startswith("simulated")
