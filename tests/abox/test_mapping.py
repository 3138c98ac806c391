"""The mapping loop end to end: the simulator through a tiny world, SLAM, topology, polar grids,
a small DGSM, the knowledge base with its RDF view in step."""

from pathlib import Path

import numpy as np
import pytest

from dashkb.abox.mapping import MappingConfig, build_knowledge_base, draw_knowledge, evaluate_against_world, place_match_rate
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE
from dashkb.perception.polar import polar_grid_from_occupancy_map
from dashkb.perception.sensors import Pose2D
from dashkb.perception.simulator import LaserConfig, OdometryNoise, route_through_rooms, simulate_drive
from dashkb.perception.slam import SlamConfig
from dashkb.tbox.ontology import dgsm_class_from_code, known_classes


@pytest.fixture(scope="module")
def small_model():
    """A small DGSM trained on polar grids of the tiny office world (a real model, reduced size)."""
    from dashkb.tbox.dgsm import DGSM

    world = tiny_world("office_corridor")
    m = world.map
    rng = np.random.default_rng(0)
    rr, cc = np.nonzero(m.cells == FREE)
    grids, labels = [], []
    for k in rng.choice(len(rr), 160, replace=False):
        xy = m.world_from_cell(rr[k], cc[k])
        room = world.room_at(xy[None])[0]
        if room is None or dgsm_class_from_code(room.code) is None:
            continue
        grids.append(polar_grid_from_occupancy_map(m, Pose2D(xy[0], xy[1], 0.0)).cells)
        labels.append(known_classes().index(dgsm_class_from_code(room.code)))
    model = DGSM(n_view_components=3, place_decomps=1, place_subsets=2, place_mixtures=2,
                 max_epochs=4, random_state=0)
    return model.fit(np.array(grids), np.array(labels))


def _stream(world, seed=0):
    route = route_through_rooms(world, rng=0)  # one route; the laser and odometry noise vary
    return simulate_drive(world, route, laser=LaserConfig(n_beams=181, max_range=8.0),
                          odometry_noise=OdometryNoise(), rng=seed)


@pytest.fixture(scope="module")
def runs(small_model):
    world = tiny_world("office_corridor")
    return [build_knowledge_base(_stream(world, seed), small_model, config=_config(), progress=False, rng=seed)
            for seed in (0, 1)]


def _config():
    return MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25, angular_update=0.25))


def test_mapping_loop_builds_all_layers_in_step(small_model, runs, tmp_path):
    world = tiny_world("office_corridor")
    res = runs[0]
    kb = res.kb
    places = kb.topology.places()
    assert res.processed > 5 and len(places) >= 4
    # every place has its peripersonal grid and its semantics; the RDF view equals the layers
    assert set(kb.grids) == set(places)
    assert set(kb.semantics.places()) == set(places)
    for p in places:
        probs = kb.semantics.get(p).probabilities
        assert probs.shape == (len(small_model.classes_),) and abs(probs.sum() - 1) < 1e-6
    assert kb.in_step()
    # places lie in the world's free space (the filter's frame is the world's)
    for p in places:
        assert world.map.state_at(np.array([kb.topology.graph.nodes[p]["xy"]]))[0] == FREE
    ev = evaluate_against_world(kb, world)
    assert ev["places"] == len(places) and ev["coverage"] > 0.3
    assert 0.4 < ev["mean_spacing_m"] < 1.6
    out = draw_knowledge(kb, tmp_path / "kb.png", world=world, trajectory=res.trajectory)
    assert out.stat().st_size > 10_000


def test_two_runs_give_matching_places(runs):
    a, b = runs[0].kb, runs[1].kb
    xa = np.array([a.topology.graph.nodes[p]["xy"] for p in a.topology.places()])
    xb = np.array([b.topology.graph.nodes[p]["xy"] for p in b.topology.places()])
    assert place_match_rate(xa, xb) >= 0.8


def test_mapping_config_names_the_slam():
    from dashkb.abox.mapping import mapping_config
    from dashkb.errors import InvalidInputError
    from dashkb.perception.pose_graph import GraphSlamConfig

    assert isinstance(mapping_config().slam, GraphSlamConfig)  # the default, as `dashkb map`
    assert mapping_config("rbpf").slam == MappingConfig().slam
    assert mapping_config("rbpf", particles=4).slam.particles == 4
    with pytest.raises(InvalidInputError, match="particles apply to the RBPF only"):
        mapping_config("graph", particles=4)
    with pytest.raises(InvalidInputError, match="slam must be one of"):
        mapping_config("ekf")
    with pytest.raises(InvalidInputError, match="MappingConfig.slam must be a SlamConfig or a GraphSlamConfig"):
        MappingConfig(slam="graph")


def test_place_match_rate_is_one_to_one():
    a = np.array([[0.0, 0.0], [0.1, 0.0]])
    b = np.array([[0.0, 0.0]])
    assert place_match_rate(a, b) == 0.5
    assert place_match_rate(b, a) == 1.0
    assert place_match_rate(a, np.array([[5.0, 5.0]])) == 0.0


def test_timings_split_every_processed_scan_and_change_nothing(small_model, runs):
    from dashkb.abox.mapping import TIMING_PARTS

    world = tiny_world("office_corridor")
    timings = {}
    res = build_knowledge_base(_stream(world, 0), small_model, config=_config(), progress=False, rng=0,
                               timings=timings)
    # the same run as the untimed one: same places at the same positions, same semantics
    ref = runs[0].kb
    assert res.processed == runs[0].processed
    g, h = res.kb.topology.graph, ref.topology.graph
    assert res.kb.topology.places() == ref.topology.places()
    assert res.kb.topology.placeholders() == ref.topology.placeholders()
    for p in res.kb.topology.places():
        assert g.nodes[p]["xy"] == h.nodes[p]["xy"]
        assert np.array_equal(res.kb.semantics.get(p).probabilities, ref.semantics.get(p).probabilities)
    assert res.kb.in_step()
    # one entry per processed scan and part; the parts add up to the whole update
    assert set(timings) == set(TIMING_PARTS)
    parts = {k: np.array(v) for k, v in timings.items()}
    assert all(len(v) == res.processed for v in parts.values())
    assert all((v >= 0).all() for v in parts.values())
    summed = sum(parts[k] for k in TIMING_PARTS if k != "total")
    assert np.allclose(summed, parts["total"], rtol=1e-9, atol=1e-6)
    # new places got grids and semantics on some scans, so those parts were timed there
    assert (parts["topology"] > 0).all() and (parts["polar"] > 0).any() and (parts["dgsm"] > 0).any()
    # the timed scans add up to (at most) the loop's wall time
    assert parts["total"].sum() / 1e3 <= res.wall_s


INTEL = Path(__file__).resolve().parents[3] / "shared" / "data" / "carmen-radish-corrected" / "intel-corrected.log.gz"


def _map_intel(mapper, scans: int):
    """Feed the first ``scans`` scans of the Intel log (and the odometry among them)."""
    from dashkb.perception.carmen import read_carmen
    from dashkb.perception.sensors import LaserScan

    n = 0
    for msg in read_carmen(INTEL):
        mapper.feed(msg)
        n += isinstance(msg, LaserScan)
        if n == scans:
            break
    return mapper


def _assert_nodes_at_their_anchors(mapper, resolution: float) -> None:
    """Every node is anchored and sits (within a map cell) at its offset from the SLAM's final
    estimate of its anchor pose."""
    traj = mapper.slam.best_trajectory()
    g = mapper.kb.topology.graph
    assert set(mapper.anchors) == set(g.nodes)
    for n, (k, dx, dy) in mapper.anchors.items():
        want = Pose2D(*traj[k]).transform_points(np.array([[dx, dy]]))[0]
        assert np.hypot(*(np.asarray(g.nodes[n]["xy"]) - want)) <= resolution + 1e-9


@pytest.mark.skipif(not INTEL.is_file(), reason=f"the Intel log is not at {INTEL}")
def test_intel_log_gives_one_connected_piece_whose_nodes_follow_the_filter(small_model):
    """The first 80 scans of the Intel log (a thinned log: about 1 m between scans, so the
    robot crosses lattice cells between updates) through the RBPF: the places form one
    connected piece, and every node sits at the final estimate of the trajectory pose it is
    anchored to (the best particle switched histories on the way, so nodes were moved)."""
    from dashkb.abox.mapping import Mapper

    cfg = MappingConfig(slam=SlamConfig(particles=10, linear_update=0.25, angular_update=0.25))
    mapper = _map_intel(Mapper(small_model, config=cfg, rng=0), 80)
    topo = mapper.kb.topology
    assert len(topo.places()) > 40
    assert len(topo.components()) == 1
    assert mapper.moved > 0
    _assert_nodes_at_their_anchors(mapper, cfg.slam.resolution)
    assert mapper.kb.in_step()


@pytest.mark.skipif(not INTEL.is_file(), reason=f"the Intel log is not at {INTEL}")
def test_intel_log_through_the_graph_slam_moves_places_with_the_loop_closures(small_model):
    """The first 120 Intel scans through the graph SLAM (the default of ``build``): loops close,
    each closure moves many trajectory poses at once, and every node follows its anchor pose
    (within a map cell) while the places stay one connected piece; the map is not rebuilt for
    every closure, yet every node's scan lies within a cell of its corrected pose."""
    from dashkb.abox.mapping import Mapper, mapping_config
    from dashkb.perception.pose_graph import GraphSlam

    cfg = mapping_config("graph")
    mapper = _map_intel(Mapper(small_model, config=cfg), 120)
    slam = mapper.slam
    assert isinstance(slam, GraphSlam)
    assert slam.loop_closures > 5 and mapper.moved > 10
    assert len(mapper.kb.topology.components()) == 1
    _assert_nodes_at_their_anchors(mapper, cfg.slam.resolution)
    assert 1 <= slam.map_rebuilds < slam.loop_closures
    slam.best_grid()  # the closures since the last rebuild moved no scan of the map by more than a cell
    assert len(slam.map_deviation()) == slam.processed and slam.map_deviation().max() <= cfg.slam.resolution
    assert mapper.kb.in_step()


@pytest.mark.skipif(not INTEL.is_file(), reason=f"the Intel log is not at {INTEL}")
def test_build_at_external_poses_follows_them(small_model, tmp_path):
    """The Intel log's reference poses given as a CSV pose file (as `build --poses` reads it):
    no filter runs, the trajectory is the poses at the processed scans, the places lie along
    it in one piece, and nothing moves (known poses are never corrected)."""
    from dashkb.perception.carmen import read_carmen
    from dashkb.perception.poses import read_pose_file
    from dashkb.perception.sensors import LaserScan

    scans = [m for m in read_carmen(INTEL) if isinstance(m, LaserScan)][:60]
    rows = [f"{s.timestamp!r},{s.reference_pose.x!r},{s.reference_pose.y!r},{s.reference_pose.theta!r}"
            for s in scans[:50]]
    (tmp_path / "poses.csv").write_text("t,x,y,theta\n" + "\n".join(rows) + "\n")
    track = read_pose_file(tmp_path / "poses.csv")
    res = build_knowledge_base(read_carmen(INTEL), small_model, config=_config(), progress=False,
                               max_scans=60, poses=track)
    assert [s["scan"] for s in res.skipped] == list(range(50, 60))
    ref = np.array([s.reference_pose.as_array() for s in scans[:50]])
    assert res.processed > 35
    for pose in res.trajectory:  # every processed pose is one of the reference poses
        assert np.abs(ref - pose).max(axis=1).min() < 1e-12
    kb = res.kb
    assert res.moved == 0 and len(kb.topology.components()) == 1
    xy = np.array([kb.topology.graph.nodes[p]["xy"] for p in kb.topology.places()])
    d = np.hypot(xy[:, None, 0] - ref[None, :, 0], xy[:, None, 1] - ref[None, :, 1]).min(axis=1)
    assert d.max() < 1.0  # places lie along the driven trajectory
    assert kb.in_step()
