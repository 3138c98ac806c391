"""Recordings: a mapping run on a tiny world written as an MCAP ROS 2 bag, read back with
rosbags, every topic checked against the knowledge base; a saved knowledge base exported."""

import json
import math

import numpy as np
import pytest

from dashkb.abox.mapping import MappingConfig, build_knowledge_base
from dashkb.abox.recording import MappingTap, Recorder, export_kb, read_recording
from dashkb.abox.ros_messages import TOPICS, occupancy_grid_msg, string_msg
from dashkb.errors import InvalidInputError
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE, OCCUPIED
from tests.conftest import ReachModel
from dashkb.perception.sensors import LaserScan, Pose2D
from dashkb.perception.simulator import LaserConfig, route_through_rooms, simulate_drive
from dashkb.perception.slam import SlamConfig


def _stream(world):
    return simulate_drive(world, route_through_rooms(world, rng=0), laser=LaserConfig(n_beams=181, max_range=8.0),
                          rng=0)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    world = tiny_world("office_corridor")
    stamps = []

    def last_scan_time(mapper, msg, report):
        if report is not None:
            stamps.append(msg.timestamp)

    with Recorder(out) as rec:
        tap = MappingTap(rec, period_s=2.0)
        res = build_knowledge_base(_stream(world), ReachModel(), progress=False, novelty_threshold=-50.0,
                                   config=MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25,
                                                                        angular_update=0.25)),
                                   observers=[tap, last_scan_time])
    return res, read_recording(out), stamps, out


def _last(bag, topic):
    return bag[topic][-1][1]


def _markers(bag, topic, ns):
    ms = _last(bag, topic).markers
    assert ms[0].action == 3  # DELETEALL first: the array is the whole state
    return {m.id: m for m in ms[1:] if m.ns == ns}


def _yaw(q):
    return 2.0 * math.atan2(q.z, q.w)


def test_every_mapping_topic_is_recorded_on_the_runs_clock(recorded):
    res, bag, stamps, out = recorded
    assert out.is_file() and out.suffix == ".mcap"
    for topic in ("/map", "/dashkb/perceptual_window", "/dashkb/places", "/dashkb/placeholders", "/dashkb/paths",
                  "/dashkb/views", "/dashkb/rooms", "/dashkb/trajectory", "/dashkb/robot_pose", "/tf"):
        assert bag.get(topic), topic
        assert type(bag[topic][0][1]).__msgtype__ == TOPICS[topic]
    # the bag's log times are the scans' own stamps: one pose per processed scan, and the last
    # snapshot at the run's end (the time of the stream's last message)
    times = [t for t, _ in bag["/dashkb/robot_pose"]]
    assert len(times) == res.processed + 1 and np.allclose(times[:-1], stamps, atol=1e-9)
    assert times[-1] >= stamps[-1]
    assert all(b >= a for a, b in zip(times, times[1:]))
    for t, m in bag["/dashkb/robot_pose"]:
        assert abs(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec - t) < 1e-9
    # the large messages: at most one per 2 s of the run's clock plus the last snapshot
    n_map = len(bag["/map"])
    assert 2 <= n_map <= (stamps[-1] - stamps[0]) / 2.0 + 2


def test_the_last_snapshot_is_the_knowledge_base(recorded):
    res, bag, _, _ = recorded
    kb = res.kb
    g = kb.topology.graph
    places = _markers(bag, "/dashkb/places", "places")
    assert set(places) == set(kb.topology.places())
    novel_seen = 0
    for p, m in places.items():
        facts = json.loads(m.text)
        s = kb.semantics.get(p)
        top = kb.semantics.top_class(p)
        assert facts["category"] == top and facts["novel"] == s.novel
        assert facts["probability"] == pytest.approx(s.probabilities[kb.semantics.classes.index(top)], abs=1e-6)
        assert facts["log_likelihood"] == pytest.approx(s.log_likelihood, abs=1e-6)
        assert (m.pose.position.x, m.pose.position.y) == pytest.approx(g.nodes[p]["xy"])
        if s.novel:
            novel_seen += 1
            assert (m.color.r, m.color.g, m.color.b) == (1.0, 1.0, 1.0)
    assert set(_markers(bag, "/dashkb/places", "novel")) == {p for p in places if kb.semantics.get(p).novel}
    holders = _markers(bag, "/dashkb/placeholders", "placeholders")[0]
    ids = json.loads(holders.text)["placeholders"]
    assert sorted(ids) == sorted(kb.topology.placeholders()) and len(holders.points) == len(ids)
    for n, pt in zip(ids, holders.points):
        assert (pt.x, pt.y) == pytest.approx(g.nodes[n]["xy"])
    line = _markers(bag, "/dashkb/paths", "paths")[0]
    segs = json.loads(line.text)["paths"]
    assert {(a, b): p for a, b, p, _ in segs} == pytest.approx(
        {(min(a, b), max(a, b)): d["probability"] for a, b, d in g.edges(data=True)})
    for i, (a, b, p, travelled) in enumerate(segs):
        assert (line.points[2 * i].x, line.points[2 * i + 1].y) == pytest.approx((g.nodes[a]["xy"][0], g.nodes[b]["xy"][1]))
        assert line.colors[2 * i].a == pytest.approx(0.25 + 0.75 * p) and travelled == g.edges[a, b]["travelled"]
    views = _markers(bag, "/dashkb/views", "views")[0]
    used = json.loads(views.text)["views_with_paths"]
    assert len(views.points) == 16 * len(kb.topology.places())
    for p in kb.topology.places():
        assert used[str(p)] == [v["view"] for v in kb.topology.views(p) if v["path"] is not None]
    rooms = _markers(bag, "/dashkb/rooms", "rooms")
    assert {r.id: list(r.places) for r in kb.rooms()} == {i: json.loads(m.text)["places"] for i, m in rooms.items()}
    assert kb.rooms() and novel_seen >= 0


def test_maps_trajectory_pose_and_transforms_match_the_run(recorded):
    res, bag, _, _ = recorded
    grid = _last(bag, "/map")
    m = res.global_map
    assert (grid.info.height, grid.info.width) == m.cells.shape and grid.info.resolution == pytest.approx(m.resolution, rel=1e-6)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == pytest.approx(m.origin)
    data = np.asarray(grid.data).reshape(m.cells.shape)
    assert np.array_equal(data == 0, m.cells == FREE) and np.array_equal(data == 100, m.cells == OCCUPIED)
    assert np.array_equal(data == -1, (m.cells != FREE) & (m.cells != OCCUPIED))
    win = _last(bag, "/dashkb/perceptual_window")
    w = res.perceptual.window
    assert np.array_equal(np.asarray(win.data).reshape(w.cells.shape) == 100, w.cells == OCCUPIED)
    assert win.info.width * w.resolution == pytest.approx(10.0, abs=0.06)
    path = _last(bag, "/dashkb/trajectory")
    xy = np.array([[p.pose.position.x, p.pose.position.y, _yaw(p.pose.orientation)] for p in path.poses])
    assert xy.shape == res.trajectory.shape and np.allclose(xy[:, :2], res.trajectory[:, :2])
    dth = np.angle(np.exp(1j * (xy[:, 2] - res.trajectory[:, 2])))
    assert np.allclose(dth, 0, atol=1e-9)
    pose = _last(bag, "/dashkb/robot_pose").pose
    kbp = res.kb.pose
    assert (pose.position.x, pose.position.y, _yaw(pose.orientation)) == pytest.approx((kbp.x, kbp.y, kbp.theta))
    # map -> odom -> base_link composes to the SLAM pose; odom -> base_link is the odometry
    tf = {(t.header.frame_id, t.child_frame_id): t.transform for t in _last(bag, "/tf").transforms}
    assert set(tf) == {("map", "odom"), ("odom", "base_link")}
    a, b = (Pose2D(t.translation.x, t.translation.y, _yaw(t.rotation)) for t in (tf["map", "odom"],
                                                                                tf["odom", "base_link"]))
    c = a.compose(b)
    assert (c.x, c.y) == pytest.approx((kbp.x, kbp.y), abs=1e-9) and abs(math.remainder(c.theta - kbp.theta,
                                                                                        2 * math.pi)) < 1e-9
    assert (b.x, b.y) != pytest.approx((kbp.x, kbp.y), abs=1e-6)  # the odometry drifts from the SLAM pose


def test_export_writes_a_saved_knowledge_base_with_the_files_beside_it(recorded, tmp_path):
    from dashkb.cli import main
    from dashkb.perception.maps import save_map_yaml

    res, _, _, _ = recorded
    run = tmp_path / "run"
    res.kb.save(run / "kb")
    save_map_yaml(res.global_map, run / "map.yaml")
    events = [{"t": 0.1, "event": "start"}, {"t": 0.5, "event": "plan", "robot": 0,
                                             "actions": ["(move n0 n1)", "(explore n1 n2)"]},
              {"t": 0.9, "event": "ask", "place": 1, "answer": "kitchen"}, {"t": 1.2, "event": "end"}]
    (run / "plans.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    js = tmp_path / "export.json"
    assert main(["export", str(run / "kb"), "--mcap", str(tmp_path / "kb.mcap"), "--json", str(js)]) == 0
    from tests.cli_docs import assert_json_documented

    assert_json_documented("export", json.loads(js.read_text()))
    bag = read_recording(tmp_path / "kb.mcap")
    assert set(bag) == set(TOPICS) - {"/dashkb/trajectory"}  # no trajectory.csv beside this one
    assert [json.loads(m.data)["event"] for _, m in bag["/dashkb/decisions"]] == ["start", "end"]
    assert [t for t, _ in bag["/dashkb/plans"]] == [0.5]
    assert json.loads(bag["/dashkb/questions"][0][1].data)["answer"] == "kitchen"
    g = res.kb.topology.graph
    plan = json.loads(_last(bag, "/dashkb/plan").markers[1].text)
    assert plan["nodes"] == [n for n in (0, 1, 2) if n in g]
    assert set(_markers(bag, "/dashkb/places", "places")) == set(res.kb.topology.places())
    assert np.asarray(_last(bag, "/map").data).size == res.global_map.cells.size
    assert json.loads(js.read_text())["topics"]["/map"] == 1
    # a directory bag (rosbag2 folder with metadata.yaml) for a name without .mcap
    assert export_kb(run / "kb", tmp_path / "bagdir")["topics"]
    assert (tmp_path / "bagdir" / "metadata.yaml").is_file() and read_recording(tmp_path / "bagdir")["/map"]


def test_bad_input_is_refused_with_the_reason(tmp_path):
    from dashkb.errors import FileFormatError
    from dashkb.perception.maps import OccupancyMap

    with Recorder(tmp_path / "a.mcap") as rec:
        with pytest.raises(InvalidInputError, match="not one of the recording's topics"):
            rec.write("/nope", string_msg("x"), 0.0)
        with pytest.raises(InvalidInputError, match="finite number of seconds"):
            rec.write("/dashkb/decisions", string_msg("x"), -1.0)
    with pytest.raises(InvalidInputError, match="exists; not overwriting"):
        Recorder(tmp_path / "a.mcap")
    with pytest.raises(InvalidInputError, match="OccupancyMap"):
        occupancy_grid_msg(np.zeros((2, 2)), 0.0)
    bad = tmp_path / "b.mcap"
    bad.write_bytes(b"not a bag")
    with pytest.raises(FileFormatError, match="b.mcap"):
        read_recording(bad)
    g = occupancy_grid_msg(OccupancyMap(np.array([[0, 1], [2, 0]], dtype=np.uint8), 0.5, (1.0, 2.0)), 3.25)
    assert list(g.data) == [0, 100, -1, 0] and g.header.stamp.sec == 3 and g.header.stamp.nanosec == 250_000_000


def test_cli_build_records_and_its_folder_exports_with_map_and_trajectory(tmp_path, monkeypatch):
    import dashkb.tbox.models as models
    from dashkb.cli import main

    monkeypatch.setattr(models, "default_model", lambda *a, **k: (ReachModel(), {"source": "test stand-in"}))
    out, js, rec = tmp_path / "build", tmp_path / "build.json", tmp_path / "build.mcap"
    assert main(["build", "--world", "tiny:office_corridor", "--out", str(out), "--max-scans", "60",
                 "--record", str(rec), "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    bag = read_recording(rec)
    from tests.cli_docs import assert_json_documented

    assert_json_documented("build", d)
    assert d["recording"]["topics"] == {t: len(m) for t, m in bag.items()}
    assert {"/map", "/dashkb/places", "/dashkb/trajectory", "/tf"} <= set(bag)
    assert (out / "map.yaml").is_file() and (out / "trajectory.csv").is_file()
    # the folder as `dashkb build` left it: the map and the trajectory beside kb/ are exported
    res = export_kb(out / "kb", tmp_path / "kb.mcap")
    assert res["map"] == str((out / "map.yaml").resolve()) and res["trajectory"] and res["events"] is None
    again = read_recording(tmp_path / "kb.mcap")
    assert len(again["/dashkb/trajectory"][0][1].poses) == len(bag["/dashkb/trajectory"][-1][1].poses) == d["processed"]
    assert np.array_equal(np.asarray(again["/map"][0][1].data), np.asarray(bag["/map"][-1][1].data))
