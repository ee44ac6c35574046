"""mission.link.items: items from a path, seq -> (edge, stage) map, baked DO items, capacity check."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.link.items import (DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO, NAV_LAND, NAV_LOITER_UNLIM, NAV_RTL,
                           NAV_TAKEOFF, NAV_WAYPOINT, Actuator, MissionItem, StageRef, build_mission, check_capacity,
                           default_actuator, is_nav_command)
from mission.link.results import MissionResult
from planner.errors import MissionError, TransferError
from planner.roadmap import roadmap_from_dict

ORIGIN = {"lat": -35.363262, "lon": 149.165237, "alt": 584.0}


def _roadmap(stages=(3, 3, 6), *, node_alt=None):
    nodes = [{"id": "S", "east": 0.0, "north": 0.0}, {"id": "M", "east": 300.0, "north": 400.0},
             {"id": "T", "east": 0.0, "north": 800.0}]
    if node_alt is not None:
        nodes[1]["alt"] = node_alt
    return roadmap_from_dict({
        "name": "t", "origin": ORIGIN, "altitude": 50, "start": "S", "goal": "T", "nodes": nodes,
        "edges": [{"from": "S", "to": "M", "stages": stages[0]}, {"from": "M", "to": "T", "stages": stages[1]},
                  {"from": "S", "to": "T", "stages": stages[2]}]})


def _enu(item: MissionItem):
    """East/north/up of an item relative to the origin, by pymap3d directly (independent of the code)."""
    e, n, _u = pymap3d.geodetic2enu(item.x / 1e7, item.y / 1e7, ORIGIN["alt"] + item.z, ORIGIN["lat"],
                                    ORIGIN["lon"], ORIGIN["alt"])
    return np.array([e, n, item.z])


def test_layout_and_seq_map_on_two_edge_path():
    rm = _roadmap()
    s, m_, t = rm.node_index("S"), rm.node_index("M"), rm.node_index("T")
    m = build_mission(rm, [s, m_, t])
    cmds = [it.command for it in m.items]
    # home, takeoff, 3 + 3 stage ends, land
    assert cmds == [NAV_WAYPOINT, NAV_TAKEOFF] + [NAV_WAYPOINT] * 6 + [NAV_LAND]
    assert [it.seq for it in m.items] == list(range(9))
    assert m.items[0].frame == 5 and m.items[0].z == pytest.approx(584.0)   # home, AMSL
    assert all(it.frame == 6 for it in m.items[1:])
    assert m.edges == (rm.edge_index("S", "M"), rm.edge_index("M", "T"))
    e0, e1 = m.edges
    assert m.stage_of_seq == {2: StageRef(e0, 1, 0), 3: StageRef(e0, 2, 0), 4: StageRef(e0, 3, 0),
                              5: StageRef(e1, 1, 1), 6: StageRef(e1, 2, 1), 7: StageRef(e1, 3, 1)}
    for q, ref in m.stage_of_seq.items():
        assert m.start_seq_of_stage[(ref.path_index, ref.stage)] == q
    # takeoff at the start node to the mission altitude; land at the goal
    assert (m.items[1].x, m.items[1].y, m.items[1].z) == (m.items[0].x, m.items[0].y, 50.0)
    assert np.allclose(_enu(m.items[8])[:2], [0.0, 800.0], atol=0.02)
    assert m.home == pytest.approx((ORIGIN["lat"], ORIGIN["lon"], 584.0))


def test_stage_boundaries_equally_spaced_and_on_the_edge():
    rm = _roadmap(stages=(4, 5, 6))
    m = build_mission(rm, [rm.node_index("S"), rm.node_index("M"), rm.node_index("T")])
    nav = [it for it in m.items if it.command == NAV_WAYPOINT][1:]  # skip home
    pts = [np.array([0.0, 0.0, 50.0])] + [_enu(it) for it in nav]
    legs = [np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])]
    assert legs[:4] == pytest.approx([500.0 / 4] * 4, abs=0.03)      # S-M is 500 m, 4 stages
    assert legs[4:] == pytest.approx([500.0 / 5] * 5, abs=0.03)      # M-T is 500 m, 5 stages
    assert np.allclose(pts[4][:2], [300.0, 400.0], atol=0.02)        # stage 4 of S-M ends at M
    assert np.allclose(pts[-1][:2], [0.0, 800.0], atol=0.02)


def test_reverse_direction_and_node_altitudes():
    rm = _roadmap(node_alt=80.0)
    m = build_mission(rm, [rm.node_index("T"), rm.node_index("M")], end="loiter")
    nav = [it for it in m.items if it.command == NAV_WAYPOINT][1:]
    # flown T -> M: stage ends move from T towards M, altitude interpolated 50 -> 80
    assert np.allclose(_enu(nav[0])[:2], [100.0, 800.0 - 400.0 / 3], atol=0.03)
    assert [it.z for it in nav] == pytest.approx([60.0, 70.0, 80.0], abs=1e-6)
    assert m.reversed == (True,)
    assert m.items[-1].command == NAV_LOITER_UNLIM and m.items[-1].z == pytest.approx(80.0)
    assert m.items[1].x == m.items[0].x == round(float(rm.lat[rm.node_index("T")]) * 1e7)   # home = T


def test_end_actions():
    rm = _roadmap()
    path = [rm.node_index("S"), rm.node_index("T")]
    assert build_mission(rm, path, end="rtl").items[-1].command == NAV_RTL
    assert build_mission(rm, path, end="land").items[-1].command == NAV_LAND
    with pytest.raises(MissionError, match="end action must be one of land, rtl, loiter, got 'hover'"):
        build_mission(rm, path, end="hover")


def test_bake_inserts_do_items_before_each_leg_and_off_after_each_edge():
    rm = _roadmap(stages=(3, 2, 6))
    bake = [[True, False, True], [False, True]]
    m = build_mission(rm, [rm.node_index("S"), rm.node_index("M"), rm.node_index("T")], bake=bake)
    assert m.baked
    # home, takeoff, (DO, WP) x 3, DO off, (DO, WP) x 2, DO off, land
    assert len(m.items) == 2 + 2 * 5 + 2 + 1
    for (p, k), nav_seq in m.start_seq_of_stage.items():
        do = m.items[m.do_seq_of_stage[(p, k)]]
        assert m.do_seq_of_stage[(p, k)] == nav_seq - 1
        assert do.command == DO_SET_RELAY and do.frame == 2 and do.param1 == 0.0
        assert do.param2 == (1.0 if bake[p][k - 1] else 0.0)
        assert m.items[nav_seq].command == NAV_WAYPOINT
        assert m.stage_of_seq[nav_seq].stage == k and m.stage_of_seq[nav_seq].path_index == p
    last_of_edge = [m.start_seq_of_stage[(0, 3)], m.start_seq_of_stage[(1, 2)]]
    for q in last_of_edge:
        assert m.items[q + 1].command == DO_SET_RELAY and m.items[q + 1].param2 == 0.0
    assert m.items[-2].command == DO_SET_RELAY and m.items[-2].param2 == 0.0   # off before landing
    assert m.items[-1].command == NAV_LAND


def test_px4_layout_with_actuator():
    rm = _roadmap()
    m = build_mission(rm, [rm.node_index("S"), rm.node_index("T")], home_item=False, autopilot=12,
                      bake=[[True] * 6])
    assert m.items[0].command == NAV_TAKEOFF and m.items[0].current == 1
    assert m.actuator == Actuator("actuator", 1, 1.0, -1.0)
    do = m.items[m.do_seq_of_stage[(0, 1)]]
    assert do.command == DO_SET_ACTUATOR and do.param1 == 1.0
    assert all(math.isnan(v) for v in (do.param2, do.param3, do.param4))
    assert m.items[m.start_seq_of_stage[(0, 6)] + 1].param1 == -1.0


def test_actuator_commands_and_validation():
    assert Actuator("relay", 0, 1, 0).command(True) == (DO_SET_RELAY, (0.0, 1.0, 0, 0, 0, 0, 0))
    assert Actuator("servo", 9, 1900, 1100).command(False) == (DO_SET_SERVO, (9.0, 1100.0, 0, 0, 0, 0, 0))
    cmd, p = Actuator("actuator", 3, 0.5, -1).command(True)
    assert cmd == 187 and p[2] == 0.5 and p[6] == 0.0 and all(math.isnan(p[i]) for i in (0, 1, 3, 4, 5))
    assert default_actuator(3) == Actuator("relay", 0, 1.0, 0.0)
    assert default_actuator(0).kind == "relay" and default_actuator(12).kind == "actuator"
    assert Actuator("servo", 1, 1900, 1100).is_on(1850) and not Actuator("servo", 1, 1900, 1100).is_on(1200)
    with pytest.raises(MissionError, match="actuator kind must be one of relay, servo, actuator"):
        Actuator("laser", 0, 1, 0)
    with pytest.raises(MissionError, match="DO_SET_ACTUATOR index must be 1..6, got 7"):
        Actuator("actuator", 7, 1, -1)
    with pytest.raises(MissionError, match="on value must be in -1..1"):
        Actuator("actuator", 1, 1500, -1)


def test_path_and_bake_errors_name_the_problem():
    rm = _roadmap()
    s, m_, t = rm.node_index("S"), rm.node_index("M"), rm.node_index("T")
    with pytest.raises(MissionError, match=r"path needs at least two nodes"):
        build_mission(rm, [s])
    with pytest.raises(MissionError, match=r"path\[1\]: node index 7 out of range \(roadmap has 3 nodes\)"):
        build_mission(rm, [s, 7])
    rm_dir = roadmap_from_dict({"name": "d", "origin": ORIGIN, "altitude": 50, "start": "S", "goal": "T",
                                "directed": True, "nodes": [{"id": "S", "east": 0, "north": 0},
                                                            {"id": "T", "east": 0, "north": 100}],
                                "edges": [{"from": "S", "to": "T", "stages": 2}]})
    with pytest.raises(MissionError, match=r"path\[0\]->path\[1\]: no edge from node 'T' to 'S'"):
        build_mission(rm_dir, [1, 0])
    with pytest.raises(MissionError, match=r"bake has 1 entries, the path has 2 edges"):
        build_mission(rm, [s, m_, t], bake=[[True, True, True]])
    with pytest.raises(MissionError, match=r"bake\[1\] \(edge \d+\) has 2 stages, the edge has 3"):
        build_mission(rm, [s, m_, t], bake=[[1, 1, 1], [1, 1]])
    with pytest.raises(MissionError) as ei:
        build_mission(rm, [s, 7])
    assert "\n" not in str(ei.value)


def test_capacity_check_message():
    rm = _roadmap(stages=(3, 3, 809))
    m = build_mission(rm, [rm.node_index("S"), rm.node_index("T")])
    assert len(m.items) == 812
    with pytest.raises(TransferError, match=r"^mission has 812 items; the vehicle holds at most 650 \(") as ei:
        check_capacity(m, 650)
    assert ei.value.result == MissionResult.NO_SPACE and "809 stages" in str(ei.value)
    check_capacity(m, 812)
    check_capacity(m, None)
    baked = build_mission(rm, [rm.node_index("S"), rm.node_index("T")], bake=[[False] * 809])
    with pytest.raises(TransferError, match=r"810 baked DO items.*fly without baking"):
        check_capacity(baked, 650)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 6), min_size=3, max_size=3), st.data(), st.booleans(), st.booleans())
def test_seq_map_invariants(stages, data, home, bake_it):
    rm = _roadmap(stages=tuple(stages))
    path = data.draw(st.sampled_from([[0, 1, 2], [2, 1, 0], [0, 2], [2, 0], [1, 0, 2]]))
    edges = [rm.edge_index(rm.node_ids[u], rm.node_ids[v]) for u, v in zip(path[:-1], path[1:])]
    bake = [data.draw(st.lists(st.booleans(), min_size=int(rm.stages[e]), max_size=int(rm.stages[e])))
            for e in edges] if bake_it else None
    m = build_mission(rm, path, bake=bake, home_item=home)
    k_total = sum(int(rm.stages[e]) for e in edges)
    n_do = (k_total + len(edges)) if bake_it else 0
    assert len(m.items) == int(home) + 1 + k_total + n_do + 1
    assert [it.seq for it in m.items] == list(range(len(m.items)))
    assert sum(1 for it in m.items if not is_nav_command(it.command)) == n_do
    # every stage of every path edge appears once, in flight order
    refs = [m.stage_of_seq[q] for q in sorted(m.stage_of_seq)]
    assert [(r.path_index, r.stage) for r in refs] == [(p, k) for p, e in enumerate(edges)
                                                        for k in range(1, int(rm.stages[e]) + 1)]
    assert all(r.edge == edges[r.path_index] for r in refs)
    assert all(m.items[q].command == NAV_WAYPOINT for q in m.stage_of_seq)
    # the item before each stage's leg is the previous stage end (or takeoff / a DO item)
    for (p, k), q in m.start_seq_of_stage.items():
        prev = m.items[q - 1]
        assert (prev.command == DO_SET_RELAY) if bake_it else prev.command in (NAV_WAYPOINT, NAV_TAKEOFF)
