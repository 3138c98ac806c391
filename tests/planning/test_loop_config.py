"""The loop's mapping defaults (``loop_mapping_config``) and the layer rule they rest on."""

import numpy as np

from dashkb.abox.kb import KnowledgeBase
from dashkb.abox.mapping import MappingConfig
from dashkb.perception.maps import FREE, OccupancyMap
from dashkb.planning.loop_config import loop_mapping_config


def test_a_node_moved_out_of_its_cell_is_not_the_place_the_robot_reaches_at_it():
    # the rule the loop's nodes-stay default rests on: the robot's place is the node of the
    # lattice cell it stands in, and a node that followed a correction keeps its old cell
    kb = KnowledgeBase("cells")
    a = kb.add_place((0.0, 0.0))
    b = kb.add_placeholder((0.8, 0.0))
    kb.add_path(a, b, 1.0)
    kb.move_nodes({b: (1.3, 0.0)})  # out of its cell (1, 0), whose edge is at 1.2 m
    window = OccupancyMap(np.full((60, 80), FREE, np.uint8), resolution=0.05, origin=(-1.0, -1.5))
    rep = kb.update_topology(window, (1.3, 0.0))  # the robot drove to b's position
    g = kb.topology.graph
    here = kb.topology.current_place
    assert here != b and here in rep.new_places and g.nodes[here]["lattice"] == (2, 0)
    assert g.nodes[b]["kind"] == "placeholder"  # b was not reached: the move failed
    # at b's own cell the robot does reach it
    kb2 = KnowledgeBase("cells2")
    a2 = kb2.add_place((0.0, 0.0))
    b2 = kb2.add_placeholder((0.8, 0.0))
    kb2.add_path(a2, b2, 1.0)
    kb2.update_topology(window, (0.8, 0.0))
    assert kb2.topology.current_place == b2 and kb2.topology.graph.nodes[b2]["kind"] == "place"


def test_the_loop_keeps_nodes_where_they_were_made_and_a_built_map_follows_corrections():
    assert loop_mapping_config().follow_corrections is False
    assert MappingConfig().follow_corrections is True
    m = loop_mapping_config()
    assert (m.slam.angular_update, m.slam.no_return_free_range) == (0.5, 0.0)
