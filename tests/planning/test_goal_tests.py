"""What a person's answer covers (goal_tests.answered_places), and what that does to the bets."""

from dashkb.planning.bets import placeholder_bets
from dashkb.planning.costs import CostModel
from dashkb.planning.goal_tests import answered_places
from dashkb.planning.view import RoomFacts, planning_view


def _office_off_a_corridor():
    """Corridor places 0-1-2, door place 3 (a doorway: in no semantic room), then a large
    office of places 4..9 that the DGSM cut into fragments: 4-5 "small office", 6-7 "large
    office", 8 "corridor" (a misread), 9 "large office" again beyond 8; placeholder 20 hangs
    from place 9 at the office's far side, placeholder 21 from the corridor's end 0."""
    places = {0: (0, 0), 1: (0.8, 0), 2: (1.6, 0), 3: (1.6, 0.8), 4: (1.6, 1.6), 5: (2.4, 1.6),
              6: (3.2, 1.6), 7: (4.0, 1.6), 8: (4.8, 1.6), 9: (5.6, 1.6)}
    paths = [(0, 1, 0.9), (1, 2, 0.9), (2, 3, 0.9), (3, 4, 0.9), (4, 5, 0.9), (5, 6, 0.9), (6, 7, 0.9),
             (7, 8, 0.9), (8, 9, 0.9), (9, 20, 0.9), (0, 21, 0.9)]
    rooms = [RoomFacts(0, (0, 1, 2), {"corridor": 0.9, "doorway": 0.1}),
             RoomFacts(4, (4, 5), {"small_office": 0.6, "large_office": 0.4}),
             RoomFacts(6, (6, 7), {"large_office": 0.7, "small_office": 0.3}),
             RoomFacts(8, (8,), {"corridor": 0.6, "large_office": 0.4}),
             RoomFacts(9, (9,), {"large_office": 0.8, "small_office": 0.2})]
    exp = {h: {"corridor": 0.1, "doorway": 0.2, "small_office": 0.3, "large_office": 0.4} for h in (20, 21)}
    return places, paths, rooms, exp


def test_a_room_answer_covers_every_fragment_of_the_room_and_stops_at_doors_and_corridors():
    places, paths, rooms, exp = _office_off_a_corridor()
    v = planning_view(places=places, placeholders={20: (6.4, 1.6), 21: (-0.8, 0)}, paths=paths, robot=4,
                      rooms=rooms, expectations=exp)
    # without the answer's category: the asked place's fragment and two paths around it
    assert answered_places(v, [4], rooms, hops=2) == {2, 3, 4, 5}
    # a room category: every room-class fragment reached from there, through 6-7 to 9 ...
    covered = answered_places(v, [4], rooms, hops=2, answers={4: "large_office"})
    assert covered == {2, 3, 4, 5, 6, 7}
    # ... but not through the misread "corridor" place 8, nor out of the door into the corridor
    assert 8 not in covered and 9 not in covered and not covered & {0, 1}
    # a corridor answer keeps the fragment-and-hops rule (corridors lead on to every room)
    assert answered_places(v, [1], rooms, hops=1, answers={1: "corridor"}) == {0, 1, 2}
    # the places of rooms only: a doorway place asked about floods nothing beyond its hops
    assert answered_places(v, [3], rooms, hops=0, answers={3: "large_office"}) == {3}


def test_the_whole_answered_room_gates_the_bets_of_its_far_placeholder():
    """A person at place 5 said "large office": the placeholder at the far fragment 6-7 is not
    a meeting room (its gates are 0: explored last), though the DGSM's own fragment of place 5
    does not reach it."""
    places, paths, rooms, exp = _office_off_a_corridor()
    places = {p: xy for p, xy in places.items() if p <= 7}
    paths = paths[:7] + [(7, 20, 0.9), (0, 21, 0.9)]  # the placeholder hangs from fragment 6-7
    rooms = rooms[:3]
    kw = dict(places=places, placeholders={20: (4.0, 2.4), 21: (-0.8, 0)}, paths=paths, robot=5, rooms=rooms,
              expectations=exp, room_prior={"small_office": 0.5, "large_office": 0.3, "meeting_room": 0.2 / 15})
    bare = planning_view(**kw)
    floor = CostModel().min_probability
    for answers, gated in ((None, False), ({5: "large_office"}, True)):
        named = {p: "large_office" for p in answered_places(bare, [5], rooms, hops=1, answers=answers)}
        b = placeholder_bets(planning_view(**kw, named=named), "meeting_room", floor)
        assert (b[20] == (0.0, 0.0)) is gated and b[21][0] > 0, answers
