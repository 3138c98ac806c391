"""A plan-and-explore run recorded to MCAP and streamed live: every topic read back with rosbags
and checked against the loop's events and knowledge base; a WebSocket client on loopback
subscribes to the live view and decodes the map, the places and a plan."""

import json
import struct
import threading
import time

import numpy as np
import pytest

from dashkb.abox.mapping import MappingConfig
from dashkb.abox.recording import read_recording
from dashkb.abox.ros_messages import TOPICS, typestore
from dashkb.errors import InvalidInputError
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE, OCCUPIED
from dashkb.perception.simulator import LaserConfig
from dashkb.perception.slam import SlamConfig
from dashkb.perception.simulated_robot import SimulatorConfig
from dashkb.planning.loop_config import ExploreConfig
from dashkb.planning.live import LiveServer
from dashkb.planning.recording import Fanout, LoopTap
from dashkb.simulation import simulated_loop
from tests.conftest import ReachModel

# a category the stand-in model does not know: the loop asks a person (a question), plans, moves
GOAL = "find-room:meeting_room"


def _loop(observers, max_steps=3):
    """The loop, its simulated robot and person on the tiny office corridor (run with ``_run``)."""
    return simulated_loop(tiny_world("office_corridor"), GOAL, ReachModel(), start=(2.5, 1.0, 0.0),
                          config=ExploreConfig(max_steps=max_steps),
                          simulator=SimulatorConfig(laser=LaserConfig(n_beams=181, max_range=8.0)),
                          mapping=MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25, angular_update=0.25)),
                          rng=0, novelty_threshold=-50.0, observers=observers)


def _run(parts):
    loop, robot, person = parts
    return loop, loop.run(robot, person)


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("explore") / "run.mcap"
    tap = LoopTap.to_file(out)
    loop, res = _run(_loop([tap]))
    tap.close()
    return loop, res, read_recording(out)


def _markers(msg, ns):
    return {m.id: m for m in msg.markers[1:] if m.ns == ns}


def test_the_recorded_run_holds_every_topic_and_every_event(recorded_run):
    loop, res, bag = recorded_run
    assert set(bag) == set(TOPICS)
    for topic, msgs in bag.items():
        assert type(msgs[0][1]).__msgtype__ == TOPICS[topic]
        times = [t for t, _ in msgs]
        assert times == sorted(times), topic
    # every event once, as the loop logged it, on its topic
    logged = [json.loads(json.dumps(e)) for e in res.events]
    topics = {"plan": "/dashkb/plans", "ask": "/dashkb/questions"}
    for topic in ("/dashkb/plans", "/dashkb/questions", "/dashkb/decisions"):
        want = [e for e in logged if topics.get(e["event"], "/dashkb/decisions") == topic]
        assert [json.loads(m.data) for _, m in bag[topic]] == want and want, topic
    asked = [json.loads(m.data) for _, m in bag["/dashkb/questions"]]
    assert asked and all(q["answer"] == loop.asked[q["place"]] for q in asked)
    # the run's clock: the sensors' stamps, from 0 to the end of the simulated drive
    end = bag["/dashkb/decisions"][-1][0]
    assert json.loads(bag["/dashkb/decisions"][-1][1].data)["event"] == "end"
    assert 0 < end == max(t for msgs in bag.values() for t, _ in msgs)
    assert bag["/dashkb/robot_pose"][0][0] < 1.0 < end


def test_each_plan_is_drawn_through_its_nodes_and_the_end_is_the_knowledge_base(recorded_run):
    loop, res, bag = recorded_run
    kb = res.kb
    plans = [json.loads(m.data) for _, m in bag["/dashkb/plans"]]
    drawn = [(t, json.loads(m.markers[1].text)) for t, m in bag["/dashkb/plan"] if len(m.markers) > 1]
    planner = [p for p in plans if p.get("source") == "planner"]
    assert planner, [p.get("source") for p in plans]
    first = planner[0]
    match = [d for _, d in drawn if d["actions"] == first["actions"]]
    moves = [int(a.split()[-1].strip(")")[1:]) for a in first["actions"] if a.startswith(("(move", "(explore"))]
    assert match and match[0]["nodes"][0] == first["robot"] and match[0]["nodes"][1:len(moves) + 1] == \
        [n for n in moves if n in kb.graph][:len(match[0]["nodes"]) - 1]
    # the last snapshot is the knowledge base the run ended with
    last = lambda topic: bag[topic][-1][1]  # noqa: E731
    assert set(_markers(last("/dashkb/places"), "places")) == set(kb.topology.places())
    holders = json.loads(_markers(last("/dashkb/placeholders"), "placeholders")[0].text)["placeholders"]
    assert sorted(holders) == sorted(kb.topology.placeholders())
    assert len(json.loads(_markers(last("/dashkb/paths"), "paths")[0].text)["paths"]) == kb.graph.number_of_edges()
    m = loop.mapper.global_map()
    grid = last("/map")
    assert np.array_equal(np.asarray(grid.data).reshape(m.cells.shape) == 100, m.cells == OCCUPIED)
    assert len(last("/dashkb/trajectory").poses) == len(res.trajectory)
    p = last("/dashkb/robot_pose").pose.position
    assert (p.x, p.y) == pytest.approx((kb.pose.x, kb.pose.y))


class _Client(threading.Thread):
    """A Foxglove WebSocket client (the protocol Foxglove speaks): reads the advertised
    channels, subscribes to all, and collects every message as (topic, log time [s], bytes)."""

    def __init__(self, url):
        super().__init__(daemon=True)
        self.url = url
        self.channels = {}
        self.messages = []
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.error = None

    def run(self):
        from websockets.sync.client import connect

        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
                while len(self.channels) < len(TOPICS):
                    d = json.loads(ws.recv(timeout=10))
                    if d["op"] == "advertise":
                        self.channels.update({c["id"]: c for c in d["channels"]})
                subs = {i: cid for i, cid in enumerate(self.channels)}
                ws.send(json.dumps({"op": "subscribe",
                                    "subscriptions": [{"id": i, "channelId": c} for i, c in subs.items()]}))
                time.sleep(0.5)  # let the server register the subscriptions
                self.subscribed.set()
                while not self.stop.is_set():
                    try:
                        m = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(m, bytes) and m[0] == 1:
                        _, sid, t = struct.unpack_from("<BIQ", m, 0)
                        self.messages.append((self.channels[subs[sid]]["topic"], t / 1e9, m[13:]))
        except Exception as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.subscribed.set()


def test_the_live_view_streams_map_places_and_plans_over_the_websocket(tmp_path):
    server = LiveServer(0)  # loopback, any free port
    assert server.host == "127.0.0.1" and server.url.startswith("ws://127.0.0.1:")
    client = _Client(server.url)
    client.start()
    assert client.subscribed.wait(20) and client.error is None, client.error
    for c in client.channels.values():
        assert c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg" and c["schemaName"] == TOPICS[c["topic"]]
    tap = LoopTap(Fanout([server]))
    parts = _loop([tap], max_steps=2)
    loop = parts[0]
    try:
        _, res = _run(parts)
        deadline = time.time() + 10
        while time.time() < deadline and not any(t == "/dashkb/decisions" and b"end" in raw
                                                 for t, _, raw in client.messages):
            time.sleep(0.1)
    finally:
        client.stop.set()
        client.join(5)
        tap.close()
    ts = typestore()
    got = {}
    for topic, t, raw in client.messages:
        got.setdefault(topic, []).append((t, ts.deserialize_cdr(raw, TOPICS[topic])))
    assert {"/map", "/dashkb/places", "/dashkb/plan", "/dashkb/plans"} <= set(got), sorted(got)
    assert server.counts["/map"] == len(got["/map"])  # nothing lost on loopback
    kb = res.kb
    m = loop.mapper.global_map()
    grid = got["/map"][-1][1]
    assert (grid.info.height, grid.info.width) == m.cells.shape
    assert np.array_equal(np.asarray(grid.data).reshape(m.cells.shape) == 0, m.cells == FREE)
    assert set(_markers(got["/dashkb/places"][-1][1], "places")) == set(kb.topology.places())
    plans = [json.loads(msg.data) for _, msg in got["/dashkb/plans"]]
    assert plans == [json.loads(json.dumps(e)) for e in res.events if e["event"] == "plan"]
    assert any(len(msg.markers) > 1 for _, msg in got["/dashkb/plan"])


def test_the_live_view_refuses_a_bad_port_or_host():
    with pytest.raises(InvalidInputError, match="port must be"):
        LiveServer(70000)
    with pytest.raises(InvalidInputError, match="host must be an IP address"):
        LiveServer(0, host="example.org")


def test_cli_explore_records_and_streams(tmp_path, monkeypatch, capsys):
    import dashkb.jobs as jobs
    from dashkb.cli import main

    monkeypatch.setattr(jobs, "load_model", lambda *a, **k: (ReachModel(), {"source": "test stand-in"}))
    rec, js = tmp_path / "run.mcap", tmp_path / "run.json"
    assert main(["explore", "--world", "tiny:office_corridor", "--goal", "explore", "--start", "2.5", "1.0",
                 "--out", str(tmp_path / "out"), "--max-steps", "1", "--particles", "5", "--record", str(rec),
                 "--live", "0", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["recording"]["path"] == str(rec) and d["live"]["url"].startswith("ws://127.0.0.1:")
    bag = read_recording(rec)
    assert {"/map", "/dashkb/places", "/dashkb/plans", "/dashkb/decisions", "/tf"} <= set(bag)
    assert d["recording"]["topics"]["/map"] == len(bag["/map"])
    assert "recording:" in capsys.readouterr().out
