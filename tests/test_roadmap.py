"""Tests of planner.roadmap (file model, validation, geodesy) and planner.geo."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.errors import RoadmapError
from planner.geo import geodetic_to_local, local_to_geodetic
from planner.roadmap import (DEFAULT_STAGE_COST, Roadmap, load_roadmap, roadmap_from_dict,
                             save_roadmap)

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
ORIGIN = (-35.363262, 149.165237, 584.0)
P = "missions/x.json"

# --- an independent WGS84 reference (textbook formulas, no pymap3d) -------------------------
A_WGS = 6378137.0
F_WGS = 1 / 298.257223563
E2 = F_WGS * (2 - F_WGS)


def ref_ecef(lat, lon, h):
    la, lo = np.radians(lat), np.radians(lon)
    n = A_WGS / np.sqrt(1 - E2 * np.sin(la) ** 2)
    return np.array([(n + h) * np.cos(la) * np.cos(lo), (n + h) * np.cos(la) * np.sin(lo),
                     (n * (1 - E2) + h) * np.sin(la)])


def ref_enu(lat, lon, h, lat0=ORIGIN[0], lon0=ORIGIN[1], h0=ORIGIN[2]):
    d = ref_ecef(lat, lon, h) - ref_ecef(lat0, lon0, h0).reshape(3, *([1] * np.ndim(lat)))
    la, lo = np.radians(lat0), np.radians(lon0)
    east = -np.sin(lo) * d[0] + np.cos(lo) * d[1]
    north = -np.sin(la) * np.cos(lo) * d[0] - np.sin(la) * np.sin(lo) * d[1] + np.cos(la) * d[2]
    up = np.cos(la) * np.cos(lo) * d[0] + np.cos(la) * np.sin(lo) * d[1] + np.sin(la) * d[2]
    return east, north, up


def base() -> dict:
    """A small valid roadmap dict (mixed id types, both node forms)."""
    return {
        "name": "x", "origin": {"lat": ORIGIN[0], "lon": ORIGIN[1], "alt": ORIGIN[2]},
        "altitude": 50, "stage_length": 100, "stage_cost": [[30, 30], [70, 10]],
        "start": "S", "goal": "T",
        "nodes": [{"id": "S", "east": 0, "north": 0}, {"id": 1, "east": 200, "north": 150},
                  {"id": "T", "east": 0, "north": 400, "alt": 80},
                  {"id": "Q2", "lat": -35.3620, "lon": 149.1640}],
        "edges": [{"from": "S", "to": 1, "stages": 3}, {"from": 1, "to": "T"},
                  {"from": "S", "to": "T", "stages": 6}, {"from": "Q2", "to": "T"}],
    }


def message(data, path=P) -> str:
    with pytest.raises(RoadmapError) as info:
        roadmap_from_dict(data, path=path)
    text = str(info.value)
    assert "\n" not in text and "Traceback" not in text
    return text


def arrays_equal(a: Roadmap, b: Roadmap) -> None:
    for f in ("lat", "lon", "alt", "east", "north", "up", "tail", "head", "stages", "length",
              "cost_index"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.node_ids == b.node_ids
    assert [type(i) for i in a.node_ids] == [type(i) for i in b.node_ids]
    assert len(a.stage_costs) == len(b.stage_costs)
    for x, y in zip(a.stage_costs, b.stage_costs):
        np.testing.assert_array_equal(x, y)
    for f in ("name", "origin", "altitude", "stage_length", "detections", "attack_budget",
              "stop", "directed", "start", "goal"):
        assert getattr(a, f) == getattr(b, f), f


# --- example missions -------------------------------------------------------------------------
def test_simple_mission_is_the_papers_network():
    r = load_roadmap(MISSIONS / "simple.json")
    assert r.node_ids == ("S", 1, "T") and r.node_ids[r.start] == "S" and r.node_ids[r.goal] == "T"
    assert {r.edge_nodes(e): int(r.stages[e]) for e in range(3)} == {
        ("S", 1): 3, (1, "T"): 3, ("S", "T"): 6}
    assert len(r.stage_costs) == 1
    np.testing.assert_array_equal(r.stage_costs[0], [[30, 30], [70, 10]])
    assert r.detections == 1 and r.attack_budget == 1 and r.stop == "zero" and not r.directed
    assert np.all(np.abs(r.lat) <= 90) and r.origin[2] > 0


def test_sparse10_mission():
    r = load_roadmap(MISSIONS / "sparse10.json")
    assert r.node_ids == tuple(range(1, 11)) and r.node_ids[r.start] == 1
    assert r.node_ids[r.goal] == 10
    deg = np.bincount(np.concatenate([r.tail, r.head]), minlength=10)
    assert deg.min() >= 2 and deg.max() <= 3
    assert nx.is_connected(r.to_networkx())
    # stages by distance, recomputed independently from the file's east/north
    raw = json.loads((MISSIONS / "sparse10.json").read_text())
    xy = {n["id"]: (n["east"], n["north"]) for n in raw["nodes"]}
    for e, edge in enumerate(raw["edges"]):
        assert "stages" not in edge
        d = math.dist(xy[edge["from"]], xy[edge["to"]])
        assert r.stages[e] == max(1, math.ceil(d / raw["stage_length"]))


def test_timevarying_and_two_detection_missions():
    r = load_roadmap(MISSIONS / "timevarying.json")
    tv = [e for e in range(r.n_edges) if r.stage_costs[r.cost_index[e]].ndim == 3]
    assert tv, "timevarying.json must have an edge with a list of matrices"
    for e in tv:
        assert r.stages[e] == r.stage_costs[r.cost_index[e]].shape[0]
    r2 = load_roadmap(MISSIONS / "two-detections.json")
    assert r2.detections == 2 and r2.attack_budget == 2


@pytest.mark.parametrize("name", sorted(p.name for p in MISSIONS.glob("*.json")))
def test_missions_round_trip(name, tmp_path):
    r = load_roadmap(MISSIONS / name)
    arrays_equal(r, roadmap_from_dict(r.to_dict()))
    save_roadmap(r, tmp_path / name)
    arrays_equal(r, load_roadmap(tmp_path / name))
    assert nx.has_path(r.to_networkx(), r.node_ids[r.start], r.node_ids[r.goal])


# --- geodesy ---------------------------------------------------------------------------------
def test_node_1000m_east_and_north_are_at_the_right_lat_lon():
    d = base()
    d["nodes"] += [{"id": "E", "east": 1000, "north": 0, "alt": 0},
                   {"id": "N", "east": 0, "north": 1000, "alt": 0}]
    r = roadmap_from_dict(d)
    lat0 = math.radians(ORIGIN[0])
    w = math.sqrt(1 - E2 * math.sin(lat0) ** 2)
    n_rad, m_rad = A_WGS / w, A_WGS * (1 - E2) / w**3
    h = ORIGIN[2]
    e, n = r.node_index("E"), r.node_index("N")
    assert abs(r.lon[e] - (ORIGIN[1] + math.degrees(1000 / ((n_rad + h) * math.cos(lat0))))) < 1e-6
    assert abs(r.lat[e] - ORIGIN[0]) < 1e-6
    assert abs(r.lat[n] - (ORIGIN[0] + math.degrees(1000 / (m_rad + h)))) < 1e-6
    assert abs(r.lon[n] - ORIGIN[1]) < 1e-9


def test_latlon_nodes_get_reference_enu():
    r = roadmap_from_dict(base())
    q = r.node_index("Q2")
    e, n, _ = ref_enu(r.lat[q], r.lon[q], ORIGIN[2] + r.alt[q])
    assert abs(r.east[q] - e) < 1e-6 and abs(r.north[q] - n) < 1e-6
    assert r.up[q] == r.alt[q] == 50


@settings(max_examples=60, deadline=None)
@given(st.floats(-20000, 20000), st.floats(-20000, 20000), st.floats(-100, 500))
def test_enu_geodetic_round_trip(east, north, alt):
    lat, lon = local_to_geodetic([east], [north], [alt], ORIGIN)
    e, n, u = ref_enu(lat, lon, ORIGIN[2] + alt)
    assert abs(e[0] - east) < 1e-3 and abs(n[0] - north) < 1e-3
    e2, n2 = geodetic_to_local(lat, lon, [alt], ORIGIN)
    assert abs(e2[0] - east) < 1e-3 and abs(n2[0] - north) < 1e-3


def test_stage_waypoints_equally_spaced_and_exact_at_nodes():
    r = roadmap_from_dict(base())
    for e in range(r.n_edges):
        k = int(r.stages[e])
        for rev in (False, True):
            lat, lon, alt = r.stage_waypoints(e, reverse=rev)
            assert lat.shape == lon.shape == alt.shape == (k + 1,)
            a, b = (int(r.head[e]), int(r.tail[e])) if rev else (int(r.tail[e]), int(r.head[e]))
            assert (lat[0], lon[0], alt[0]) == (r.lat[a], r.lon[a], r.alt[a])
            assert (lat[-1], lon[-1], alt[-1]) == (r.lat[b], r.lon[b], r.alt[b])
            east, north, _ = ref_enu(lat, lon, ORIGIN[2] + alt)
            steps = np.sqrt(np.diff(east) ** 2 + np.diff(north) ** 2 + np.diff(alt) ** 2)
            np.testing.assert_allclose(steps, r.length[e] / k, atol=1e-5)
            np.testing.assert_allclose(np.diff(alt), (r.alt[b] - r.alt[a]) / k, atol=1e-9)
        fwd = r.stage_waypoints(e)
        back = r.stage_waypoints(e, reverse=True)
        for x, y in zip(fwd, back):
            np.testing.assert_allclose(x, y[::-1], atol=1e-9)


def test_stage_waypoints_errors():
    d = base()
    d["directed"] = True
    r = roadmap_from_dict(d, path=P)
    with pytest.raises(RoadmapError, match=r"^missions/x.json: edge 0 \('S' -> 1\) is directed"):
        r.stage_waypoints(0, reverse=True)
    with pytest.raises(RoadmapError, match="edge 9 out of range"):
        r.stage_waypoints(9)


# --- stages, stage costs -------------------------------------------------------------------------
def test_stages_from_stage_length():
    d = base()
    d["nodes"] = [{"id": i, "east": x, "north": y, "alt": a} for i, (x, y, a) in enumerate(
        [(0, 0, 50), (150, 200, 50), (300, 0, 50), (300.5, 0, 50), (40, 0, 50), (0, 0, 250),
         (0.0, 1e-9, 50)])]
    d["start"], d["goal"] = 0, 1
    d["edges"] = [{"from": 0, "to": j} for j in range(1, 7)] + [{"from": 1, "to": 2, "stages": 9}]
    r = roadmap_from_dict(d)
    # lengths 250, 300, 300.5, 40, 200 (vertical: up = alt counts), ~0
    np.testing.assert_allclose(r.length[:6], [250, 300, 300.5, 40, 200, 1e-9], atol=1e-9)
    assert r.stages.tolist() == [3, 3, 4, 1, 2, 1, 9]


def test_stage_cost_dedupe_by_value():
    d = base()
    d["edges"][0]["stage_cost"] = [[30.0, 30.0], [70.0, 10.0]]       # same as the roadmap's
    d["edges"][1]["stage_cost"] = [[1, 2], [3, 4]]
    d["edges"][3]["stage_cost"] = [[1.0, 2.0], [3.0, 4.0]]
    r = roadmap_from_dict(d)
    assert len(r.stage_costs) == 2
    assert r.cost_index.tolist() == [0, 1, 0, 1]
    np.testing.assert_array_equal(r.stage_costs[1], [[1, 2], [3, 4]])
    # every edge overrides with the same S: the unused roadmap-level S is dropped
    for e in d["edges"]:
        e["stage_cost"] = [[5, 5], [9, 1]]
    r = roadmap_from_dict(d)
    assert len(r.stage_costs) == 1 and r.cost_index.tolist() == [0, 0, 0, 0]
    np.testing.assert_array_equal(r.stage_costs[0], [[5, 5], [9, 1]])
    arrays_equal(r, roadmap_from_dict(r.to_dict()))


def test_many_edges_one_stage_cost():
    n = 100_001
    d = base()
    d["nodes"] = [{"id": i, "east": float(i), "north": 0.0} for i in range(n)]
    d["edges"] = [{"from": i, "to": i + 1, "stage_cost": [[30, 30], [70, 10]]} for i in range(n - 1)]
    d["start"], d["goal"] = 0, n - 1
    r = roadmap_from_dict(d)
    assert r.n_edges == 100_000 and len(r.stage_costs) == 1 and not r.cost_index.any()
    assert r.stages.tolist() == [1] * 100_000


def test_default_stage_cost_and_time_varying_rules():
    d = base()
    del d["stage_cost"]
    r = roadmap_from_dict(d)
    np.testing.assert_array_equal(r.stage_costs[0], DEFAULT_STAGE_COST)
    tv = [[[30, 30], [70, 10]], [[30, 30], [90, 10]], [[20, 30], [70, 5]]]
    d["stage_cost"] = tv            # roadmap-level time-varying: K_e = 3 unless stages agree
    d["edges"] = [{"from": "S", "to": 1}, {"from": 1, "to": "T", "stages": 3},
                  {"from": "S", "to": "T", "stage_cost": [[1, 1], [2, 0]]}]
    r = roadmap_from_dict(d)
    assert r.stages.tolist() == [3, 3, 5]
    assert r.stage_costs[0].shape == (3, 2, 2) and r.cost_index.tolist() == [0, 0, 1]
    arrays_equal(r, roadmap_from_dict(r.to_dict()))


def test_roadmap_is_read_only_and_repr_is_short():
    r = roadmap_from_dict(base())
    with pytest.raises(ValueError):
        r.stages[0] = 7
    with pytest.raises(ValueError):
        r.stage_costs[0][0, 0] = 1.0
    assert len(repr(r)) < 200 and "n_nodes=4" in repr(r)


# --- lookups and networkx --------------------------------------------------------------------
def test_edge_and_node_lookup():
    r = roadmap_from_dict(base(), path=P)
    assert r.edge_index("S", 1) == r.edge_index(1, "S") == 0
    assert r.edge_index("T", "Q2") == 3 and r.edge_nodes(3) == ("Q2", "T")
    assert r.node_index("T") == 2 and r.node_index(1) == 1
    with pytest.raises(RoadmapError, match=r"^missions/x.json: no edge 1 - 'Q2'$"):
        r.edge_index(1, "Q2")
    with pytest.raises(RoadmapError, match=r"^missions/x.json: unknown node '1'$"):
        r.node_index("1")
    d = base()
    d["directed"] = True
    rd = roadmap_from_dict(d)
    assert rd.edge_index("S", 1) == 0
    with pytest.raises(RoadmapError, match="no edge 1 -> 'S'"):
        rd.edge_index(1, "S")


def test_to_networkx():
    r = roadmap_from_dict(base())
    g = r.to_networkx()
    assert isinstance(g, nx.Graph) and not g.is_directed()
    assert g.number_of_nodes() == 4 and g.number_of_edges() == 4
    assert g.edges[1, "S"]["stages"] == 3 and g.edges["S", "T"]["index"] == 2
    assert g.nodes["Q2"]["lat"] == -35.3620
    d = base()
    d["directed"] = True
    gd = roadmap_from_dict(d).to_networkx()
    assert gd.is_directed() and gd.has_edge("S", 1) and not gd.has_edge(1, "S")


# --- round trips -------------------------------------------------------------------------------
def test_round_trip_keeps_forms(tmp_path):
    d = base()
    r = roadmap_from_dict(d)
    out = r.to_dict()
    assert out["nodes"][0] == {"id": "S", "east": 0.0, "north": 0.0}
    assert out["nodes"][2] == {"id": "T", "east": 0.0, "north": 400.0, "alt": 80.0}
    assert out["nodes"][3] == {"id": "Q2", "lat": -35.3620, "lon": 149.1640}
    save_roadmap(d, tmp_path / "x.json")
    text = (tmp_path / "x.json").read_text()
    assert text.count("\n") > len(d["nodes"]) + len(d["edges"])   # one record per line
    arrays_equal(r, load_roadmap(tmp_path / "x.json"))


_ids = st.one_of(st.integers(-10**6, 10**6), st.text(min_size=0, max_size=4))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_ids, min_size=2, max_size=8, unique_by=lambda x: (type(x), x)),
       st.data())
def test_round_trip_random_roadmaps(ids, data):
    n = len(ids)
    nodes = []
    for i in ids:
        node = {"id": i}
        if data.draw(st.booleans()):
            node.update(east=data.draw(st.floats(-3000, 3000)), north=data.draw(st.floats(-3000, 3000)))
        else:
            node.update(lat=data.draw(st.floats(-35.40, -35.33)), lon=data.draw(st.floats(149.13, 149.20)))
        if data.draw(st.booleans()):
            node["alt"] = data.draw(st.floats(0, 300))
        nodes.append(node)
    pairs = data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1))
                               .filter(lambda p: p[0] < p[1]), unique=True, max_size=12))
    edges = []
    for a, b in pairs:
        edge = {"from": ids[a], "to": ids[b]}
        if data.draw(st.booleans()):
            edge["stages"] = data.draw(st.integers(1, 20))
        if data.draw(st.booleans()):
            edge["stage_cost"] = [[data.draw(st.integers(0, 3)), 1], [2, 0]]
        edges.append(edge)
    d = {"origin": {"lat": ORIGIN[0], "lon": ORIGIN[1], "alt": ORIGIN[2]}, "altitude": 40,
         "stage_length": data.draw(st.floats(10, 500)), "start": ids[0], "goal": ids[-1],
         "directed": data.draw(st.booleans()), "nodes": nodes, "edges": edges}
    r = roadmap_from_dict(d)
    r2 = roadmap_from_dict(json.loads(json.dumps(r.to_dict())))
    arrays_equal(r, r2)
    assert r2.to_dict() == r.to_dict()


# --- validation messages: one line, naming file, field and problem ------------------------------
def _mut(fn):
    d = base()
    fn(d)
    return d


ERRORS = [
    (lambda d: d["edges"][3].update(to="Q"), "edges[3].to: unknown node 'Q'"),
    (lambda d: d["edges"][1].update({"from": "Z"}), "edges[1].from: unknown node 'Z'"),
    (lambda d: d["edges"][2].pop("from"), "edges[2].from: missing"),
    (lambda d: d["edges"][0].update({"to": True}),
     "edges[0].to: must be a node id (string or integer), got boolean true"),
    (lambda d: d.update(stage_cost=[[30, float("nan")], [70, 10]]), "stage_cost: contains NaN"),
    (lambda d: d.update(stage_cost=[[30, float("inf")], [70, 10]]),
     "stage_cost: contains infinity"),
    (lambda d: d.update(stage_cost=[[30, 30], [70]]), "stage_cost: row 1 has 1 entries, expected 2"),
    (lambda d: d.update(stage_cost=[[30, 30]]),
     "stage_cost: must be at least 2x2 (rows defend..., no-defend; columns attack..., "
     "no-attack), got 1x2"),
    (lambda d: d.update(stage_cost=[[30, "30"], [70, 10]]),
     "stage_cost: row 0 entry 1 must be a number, got '30'"),
    (lambda d: d["edges"][1].update(stage_cost=[[[1, 2], [3, 4]], [[1, 2, 3], [3, 4, 5]]]),
     "edges[1].stage_cost[1]: shape 2x3 differs from edges[1].stage_cost[0] 2x2"),
    (lambda d: d["edges"][2].update(stage_cost=[[[1, 2], [3, 4]], [[1, 2], [3, 4]]]),
     "edges[2].stages: 6 does not match the 2 matrices of its time-varying stage_cost"),
    (lambda d: d["edges"][0].update(stages=0), "edges[0].stages: must be a positive integer, got 0"),
    (lambda d: d["edges"][0].update(stages=-1),
     "edges[0].stages: must be a positive integer, got -1"),
    (lambda d: d["edges"][0].update(stages=2.5),
     "edges[0].stages: must be a positive integer, got number 2.5"),
    (lambda d: d["edges"][0].update(stages=10**7), "edges[0].stages: 10000000 exceeds the limit 1000000"),
    (lambda d: d.pop("stage_length"),
     "edges[1].stages: missing, and the roadmap has no stage_length to derive it"),
    (lambda d: d["nodes"][2].pop("north"), "nodes[2]: needs lat/lon or east/north (has only 'east')"),
    (lambda d: d["nodes"].__setitem__(2, {"id": "T", "alt": 3}), "nodes[2]: needs lat/lon or east/north"),
    (lambda d: d["nodes"][2].update(east=None), "nodes[2].east: must not be null (leave the key out instead)"),
    (lambda d: d["nodes"][1].update(lat=-35.0),
     "nodes[1]: give either lat/lon or east/north, not both"),
    (lambda d: d["nodes"][3].update(lat=91.0), "nodes[3].lat: 91.0 outside [-90, 90]"),
    (lambda d: d["nodes"][3].update(lon=-180.5), "nodes[3].lon: -180.5 outside [-180, 180]"),
    (lambda d: d["nodes"][0].update(east=float("nan")), "nodes[0].east: must be finite, got NaN"),
    (lambda d: d["nodes"][1].update(north=-2e6), "nodes[1].north: -2000000.0 outside [-1000000, 1000000]"),
    (lambda d: d["nodes"][2].update(alt=2e5), "nodes[2].alt: 200000.0 outside [-10000, 100000]"),
    (lambda d: d.update(altitude=-2e4), "altitude: -20000.0 outside [-10000, 100000]"),
    (lambda d: d["nodes"][0].update(east="12"), "nodes[0].east: must be a number, got string '12'"),
    (lambda d: d["nodes"][3].update(id="S"), "nodes[3].id: duplicate node id 'S' (also nodes[0])"),
    (lambda d: d["nodes"][1].pop("id"), "nodes[1].id: missing"),
    (lambda d: d["nodes"][1].update(id=1.0),
     "nodes[1].id: must be a node id (string or integer), got number 1.0"),
    (lambda d: d["nodes"][1].update(eats=3), "nodes[1].eats: unknown key (did you mean 'east'?)"),
    (lambda d: d["edges"].append({"from": "T", "to": 1}),
     "edges[4]: duplicate of edges[1] (reverse of it; the roadmap is undirected: 'T' - 1)"),
    (lambda d: d["edges"].append({"from": "S", "to": "T"}),
     "edges[4]: duplicate of edges[2] (same edge: 'S' - 'T')"),
    (lambda d: d["edges"].append({"from": "T", "to": "T"}), "edges[4]: self-loop at node 'T'"),
    (lambda d: d["edges"][0].update(stage=3), "edges[0].stage: unknown key (did you mean 'stages'?)"),
    (lambda d: d["edges"].__setitem__(0, ["S", 1]), "edges[0]: must be an object, got array ['S', 1]"),
    (lambda d: d.update(goal="Z"), "goal: unknown node 'Z'"),
    (lambda d: d.update(goal="S"), "goal: same node as start ('S')"),
    (lambda d: d.pop("start"), "start: missing required key"),
    (lambda d: d.update(stage_lenght=100), "stage_lenght: unknown key (did you mean 'stage_length'?)"),
    (lambda d: d.update(colour="red"), "colour: unknown key; allowed: name, origin, altitude, "
     "stage_length, stage_cost, detections, attack_budget, stop, directed, start, goal, nodes, edges, "
     "world"),
    (lambda d: d.update(stage_length=0), "stage_length: must be positive, got 0"),
    (lambda d: d.update(detections=0), "detections: must be a positive integer, got 0"),
    (lambda d: d.update(attack_budget=True),
     "attack_budget: must be a positive integer, got boolean true"),
    (lambda d: d.update(stop="mobilty"), "stop: must be 'zero' or 'mobility', got 'mobilty' "
     "(did you mean 'mobility'?)"),
    (lambda d: d.update(directed="no"), "directed: must be true or false, got 'no'"),
    (lambda d: d["origin"].update(lat=-95), "origin.lat: -95.0 outside [-90, 90]"),
    (lambda d: d["origin"].pop("lon"), "origin.lon: missing"),
    (lambda d: d.update(nodes=[]), "nodes: must not be empty"),
    (lambda d: d.update(altitude=None), "altitude: must be a number, got null"),
]


@pytest.mark.parametrize("mutate,expected", ERRORS, ids=[e[1][:40] for e in ERRORS])
def test_validation_messages(mutate, expected):
    assert message(_mut(mutate)) == f"{P}: {expected}"


def test_node_too_far_from_origin():
    e, n, _ = ref_enu(35.0, 149.1640, ORIGIN[2] + 50)
    expected = (f"{P}: nodes[3]: too far from the origin ({math.hypot(e, n) / 1e3:.0f} km in its "
                "east/north frame; at most 1000 km each way)")
    assert message(_mut(lambda d: d["nodes"][3].update(lat=35.0))) == expected


def test_error_fields_and_no_path():
    with pytest.raises(RoadmapError) as info:
        roadmap_from_dict(_mut(lambda d: d["edges"][3].update(to="Q")))
    assert str(info.value) == "edges[3].to: unknown node 'Q'"
    assert info.value.field == "edges[3].to" and info.value.path is None
    assert message([1, 2]) == f"{P}: top level must be a JSON object, got array"


def test_file_errors(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(RoadmapError) as info:
        load_roadmap(missing)
    assert str(info.value) == f"{missing}: file not found"
    bad = tmp_path / "bad.json"
    bad.write_text('{\n  "name": "x",\n    oops\n}\n')
    with pytest.raises(RoadmapError) as info:
        load_roadmap(bad)
    assert str(info.value) == (f"{bad}: malformed JSON at line 3 column 5: Expecting property "
                               "name enclosed in double quotes")
    nan = tmp_path / "nan.json"
    d = base()
    text = json.dumps(d).replace('[[30, 30], [70, 10]]', '[[30, NaN], [70, 10]]')
    nan.write_text(text)
    with pytest.raises(RoadmapError) as info:
        load_roadmap(nan)
    assert str(info.value) == f"{nan}: stage_cost: contains NaN"
    with pytest.raises(RoadmapError) as info:
        save_roadmap(_mut(lambda d: d.update(goal="Z")), tmp_path / "out.json")
    assert str(info.value) == f"{tmp_path / 'out.json'}: goal: unknown node 'Z'"
    assert not (tmp_path / "out.json").exists()


_json = st.recursive(st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=True)
                     | st.text(max_size=3),
                     lambda kids: st.lists(kids, max_size=3)
                     | st.dictionaries(st.text(max_size=3), kids, max_size=3), max_leaves=6)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_fuzz_only_roadmap_errors(data):
    """Replacing any field by any JSON value gives a valid roadmap or a one-line RoadmapError."""
    d = base()
    where = data.draw(st.sampled_from(["top", "node", "edge", "origin"]))
    value = data.draw(_json)
    if where == "top":
        d[data.draw(st.sampled_from(sorted(d) + ["stop", "detections", "directed"]))] = value
    elif where == "node":
        d["nodes"][data.draw(st.integers(0, 3))][data.draw(st.sampled_from(
            ["id", "lat", "lon", "east", "north", "alt"]))] = value
    elif where == "edge":
        d["edges"][data.draw(st.integers(0, 3))][data.draw(st.sampled_from(
            ["from", "to", "stages", "stage_cost"]))] = value
    else:
        d["origin"][data.draw(st.sampled_from(["lat", "lon", "alt"]))] = value
    try:
        r = roadmap_from_dict(copy.deepcopy(d), path=P)
    except RoadmapError as err:
        assert "\n" not in str(err) and str(err).startswith(P + ": ")
    else:
        assert r.n_nodes == 4 and np.isfinite(r.length).all() and (r.stages >= 1).all()


@settings(max_examples=60, deadline=None)
@given(st.one_of(
    st.lists(st.integers(-50, 50), min_size=1, max_size=12),                    # int ids
    st.integers(-5, 5).flatmap(lambda a: st.integers(1, 12).map(                 # consecutive
        lambda n: list(range(a, a + n)))),
    st.lists(st.one_of(st.integers(0, 9), st.sampled_from(["a", "b", "1"]),       # mixed, huge
                       st.just(2 ** 70)), min_size=1, max_size=8)),
    st.lists(st.one_of(st.integers(-60, 60), st.sampled_from(["a", "1", "z"]), st.just(2 ** 70)),
             max_size=10))
def test_id_lookup_agrees_with_a_dict(ids, queries):
    """The vectorized id lookup (consecutive ints, sorted ints, or a dict) finds what a dict
    finds, never confuses 1 with "1", and tells duplicates like a dict does."""
    from planner.roadmap_columns import IdLookup

    ref = {v: i for i, v in enumerate(ids)}
    look = IdLookup(ids)
    assert look.duplicated == (len(ref) < len(ids))
    if not look.duplicated:
        assert [look.position(q) for q in queries] == [ref.get(q) for q in queries]
        assert look.lookup(queries).tolist() == [ref.get(q, -1) for q in queries]
        assert look.lookup(list(ids)).tolist() == list(range(len(ids)))


@pytest.mark.parametrize("ids", [[5, 9, 7, 9], [3, 4, 5, 3], ["s", "t", "s"]])
def test_duplicate_ids_of_every_kind_are_named(ids):
    d = {"nodes": [{"id": v, "east": 10.0 * i, "north": 0.0} for i, v in enumerate(ids)],
         "edges": [], "start": ids[0], "goal": ids[1], "origin": {"lat": 47.0, "lon": 8.0}, "altitude": 30.0}
    j = min(i for i, v in enumerate(ids) if ids.index(v) < i)
    with pytest.raises(RoadmapError, match=rf"nodes\[{j}\]\.id: duplicate node id"):
        roadmap_from_dict(d)
