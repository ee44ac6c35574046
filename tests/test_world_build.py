"""Roadmaps built from the shipped areas by every method: geometry, connectivity, stage costs
from threats (monotone, not attackable out of reach), W_NE, and the Voronoi property."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

import planner
from planner import world as pw
from planner.edge_game import solve_edge_game
from planner.geo import geodetic_to_local
from planner.world.areas import World
from planner.world.exposure import (exposure_model, safe_matrix, stage_exposure,
                                    stage_matrices)
from planner.world.frame import LocalWorld

ROOT = Path(__file__).resolve().parents[1]
AREA = ROOT / "missions" / "area-cmac.geojson"
PLAN = ROOT / "missions" / "area-cmac.plan"
CASES = [(AREA, None, m) for m in pw.METHODS] + [(PLAN, AREA, m) for m in pw.METHODS]


@pytest.fixture(scope="module")
def built():
    out = {}
    for area, threats, method in CASES:
        w = pw.load_area(area, threats=threats)
        out[(area.name, method)] = (w, planner.roadmap_from_dict(pw.build_roadmap(w, method=method)))
    return out


def _xy(rm, latlon):
    a = np.asarray(latlon, float).reshape(-1, 2)
    e, n = geodetic_to_local(a[:, 0], a[:, 1], np.full(len(a), rm.altitude), rm.origin)
    return np.column_stack([e, n])


@pytest.mark.parametrize("area, threats, method", CASES, ids=lambda v: getattr(v, "name", v))
def test_no_edge_meets_a_no_fly_zone_nodes_in_area_start_goal_joined(built, area, threats, method):
    w, rm = built[(area.name, method)]
    assert rm.world["no_fly"] == w.no_fly and rm.world["threats"] == w.threats
    lines = shapely.linestrings(np.stack([np.column_stack([rm.east[rm.tail], rm.north[rm.tail]]),
                                          np.column_stack([rm.east[rm.head], rm.north[rm.head]])],
                                         axis=1))
    for z in w.no_fly:
        if "polygon" in z:
            zone = Polygon(_xy(rm, z["polygon"]))
            assert not shapely.intersects(lines, zone).any(), z["name"]
        else:
            c = z["circle"]
            centre = Point(_xy(rm, [[c["lat"], c["lon"]]])[0])
            assert shapely.distance(lines, centre).min() > c["radius_m"], z["name"]
    area_poly = Polygon(_xy(rm, w.area)).buffer(1e-6)
    assert shapely.covers(area_poly, shapely.points(rm.east, rm.north)).all()
    assert shapely.covers(area_poly, lines).all()
    g = rm.to_networkx()
    assert nx.is_connected(g)                      # only the start's component is kept
    assert nx.has_path(g, rm.node_ids[rm.start], rm.node_ids[rm.goal])
    assert rm.node_ids[rm.start] in (w.start["name"], "S")
    degree = np.bincount(np.concatenate([rm.tail, rm.head]), minlength=rm.n_nodes)
    others = np.ones(rm.n_nodes, bool)
    others[[rm.start, rm.goal]] = False
    assert (degree[others] >= 2).all()             # dead ends peeled


def test_stage_counts_follow_the_stage_length(built):
    _, rm = built[("area-cmac.geojson", "prm")]
    want = np.maximum(1, np.ceil(rm.length / 100.0 - 1e-6))
    assert np.array_equal(rm.stages, want)
    w = pw.load_area(AREA)
    rm2 = planner.roadmap_from_dict(pw.build_roadmap(w, method="prm", stage_length=40.0))
    assert np.array_equal(rm2.stages, np.maximum(1, np.ceil(rm2.length / 40.0 - 1e-6)))
    assert rm2.stages.sum() > rm.stages.sum()


def test_out_of_reach_stages_are_not_attackable(built):
    w, rm = built[("area-cmac.geojson", "grid")]
    S = np.array([[30, 30], [70, 10]], float)
    safe = safe_matrix(S)
    specs = [np.asarray(s) for s in rm.stage_costs]
    idx = [i for i, s in enumerate(specs) if s.ndim == 2 and np.array_equal(s, safe)]
    assert idx, "some edge lies out of every threat's reach"
    route = planner.solve(rm)
    for stop in ("zero", "mobility"):
        for L in (1, 2):
            g = solve_edge_game(safe, 4, detections=L, stop=stop)
            assert g.value == pytest.approx(4 * 10.0, abs=1e-9)      # w_e = m_e
    sel = np.isin(rm.cost_index, idx)
    assert np.allclose(route.costs.attacked[sel], route.costs.nominal[sel], atol=1e-9)
    assert np.asarray(route.meta.attack_marginals)[sel].max() <= 1e-12
    # and the exposed ones really are attackable: w_e > m_e
    assert (route.costs.attacked[~sel] > route.costs.nominal[~sel] + 1e-9).all()


def _world(sites, area=((-1000, -1000), (1000, -1000), (1000, 1000), (-1000, 1000)),
           start=(-900, -900), goal=(900, 900), radius=600.0, own=None):
    from planner.geo import local_to_geodetic

    origin = (-35.363262, 149.165237, 584.0)

    def ll(pts):
        p = np.asarray(pts, float).reshape(-1, 2)
        la, lo = local_to_geodetic(p[:, 0], p[:, 1], np.full(len(p), 50.0), origin)
        return [[a, b] for a, b in zip(la.tolist(), lo.tolist())]

    threats = []
    for i, s in enumerate(ll(sites)):
        t = {"name": f"t{i}", "lat": s[0], "lon": s[1], "radius_m": radius, "strength": 1.0}
        if own is not None and i in own:
            t["stage_cost"] = own[i]
        threats.append(t)
    (sa, so), (ga, go) = ll([start, goal])
    return World(None, "w", origin, 50.0, {"name": "S", "lat": sa, "lon": so, "label": "s"},
                 {"name": "T", "lat": ga, "lon": go, "label": "g"}, ll(area), [], threats, [],
                 {}, {})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(-900, 900), st.integers(-900, 900)), min_size=3,
                max_size=9, unique=True))
def test_voronoi_edges_are_equidistant_from_their_two_nearest_threats(sites):
    pts = np.array(sites, float)
    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    if d.min() < 30:
        return                                      # near-duplicate sites: nothing to check
    try:
        rm = planner.roadmap_from_dict(pw.build_roadmap(_world(pts), method="voronoi"))
    except planner.RoadmapError as exc:             # a Voronoi graph can miss start or goal
        assert "not connected" in str(exc)
        return
    lw = LocalWorld(_world(pts))
    sites_xy = lw.threat_xy
    inner = (rm.tail != rm.start) & (rm.tail != rm.goal) & (rm.head != rm.start) & \
        (rm.head != rm.goal)
    for e in np.flatnonzero(inner):
        a = np.array([rm.east[rm.tail[e]], rm.north[rm.tail[e]]])
        b = np.array([rm.east[rm.head[e]], rm.north[rm.head[e]]])
        for t in (0.0, 0.3, 0.5, 0.8, 1.0):
            p = a + t * (b - a)
            dist = np.sort(np.hypot(*(sites_xy - p).T))
            assert dist[1] - dist[0] < 0.05, (e, t, dist[:3])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 50), min_size=2, max_size=2),
       st.lists(st.floats(0, 50), min_size=2, max_size=2),
       st.integers(1, 4), st.sampled_from([0.0, 0.05]))
def test_stage_costs_are_monotone_in_exposure(x1, dx, K, res):
    w = _world([(0, 0), (300, 0)], own={1: [[30, 30], [120, 10]]})
    model = exposure_model(w, LocalWorld(w), resolution=res)
    lo = np.array([x1] * K, float)
    hi = lo + np.array([dx] * K, float)
    A, B = stage_matrices(model, lo), stage_matrices(model, hi)
    assert (A <= B + 1e-9).all()
    va = solve_edge_game(A, K).value
    vb = solve_edge_game(B, K).value
    assert va <= vb + 1e-7
    zero = stage_matrices(model, np.zeros((1, 2)))
    assert np.array_equal(zero[0], safe_matrix(model.base))
    assert (zero[0] <= A[0] + 1e-9).all()


def test_exposure_formula_values():
    w = _world([(0, 0)], radius=500.0)
    model = exposure_model(w, LocalWorld(w), power=2.0, resolution=0.0)
    x = stage_exposure(model, np.array([[250.0, 0.0], [0.0, 0.0], [499.0, 0.0], [501.0, 0.0]]))
    assert x[:, 0] == pytest.approx([4.0, 100.0, (500 / 499) ** 2, 0.0])    # (r/d)^2, floor r/10
    S = stage_matrices(model, x)
    assert S[0].tolist() == [[150.0, 30.0], [350.0, 10.0]]                   # attack col x (1+4)
    assert S[3].tolist() == [[30.0, 30.0], [10.0, 10.0]]                     # out of reach


def test_moving_a_threat_away_from_the_route_lowers_w_ne():
    w = pw.load_area(AREA)
    rm = planner.roadmap_from_dict(pw.build_roadmap(w, method="grid"))
    route = planner.solve(rm)
    used = np.asarray(route.meta.edge_usage) > 1e-9
    mid = np.column_stack([(rm.east[rm.tail] + rm.east[rm.head]) / 2,
                           (rm.north[rm.tail] + rm.north[rm.head]) / 2])[used]
    lw = LocalWorld(w)
    near = np.hypot(*(mid[:, None] - lw.threat_xy[None]).transpose(2, 0, 1)) <= lw.threat_radius
    i = int(np.argmax(near.sum(axis=0)))               # the threat covering most of the route
    moved = copy.deepcopy(w)
    moved.threats[i]["lat"] -= 0.03                    # ~3.3 km south, out of the area's reach
    rm2 = planner.roadmap_from_dict(pw.build_roadmap(moved, method="grid"))
    assert np.array_equal(rm2.tail, rm.tail) and np.array_equal(rm2.head, rm.head)
    assert planner.solve(rm2).value < route.value - 1e-6


def test_grid_spacing_hex_and_prm_seeds():
    w = pw.load_area(AREA)
    sq = planner.roadmap_from_dict(pw.build_roadmap(w, method="grid", spacing=150.0))
    hx = planner.roadmap_from_dict(pw.build_roadmap(w, method="grid", spacing=150.0,
                                                    lattice="hex"))
    area = Polygon(_xy(sq, w.area)).area
    assert 0.5 * area / 150**2 < sq.n_nodes < area / 150**2 + 10
    inner = lambda rm: (rm.tail > 1) & (rm.head > 1)  # noqa: E731
    assert np.allclose(np.sort(np.unique(np.round(sq.length[inner(sq)], 3))),
                       [150.0, round(150 * math.sqrt(2), 3)], atol=0.01)
    assert np.allclose(hx.length[inner(hx)], 150.0, atol=0.01)
    a = pw.build_roadmap(w, method="prm", nodes=150, seed=3)
    assert a == pw.build_roadmap(w, method="prm", nodes=150, seed=3)
    assert a["nodes"] != pw.build_roadmap(w, method="prm", nodes=150, seed=4)["nodes"]


def test_voronoi_needs_two_threats_and_visibility_hugs_the_zones():
    w = pw.load_area(PLAN)
    with pytest.raises(planner.RoadmapError, match="at least 2 distinct threat sites"):
        pw.build_roadmap(w, method="voronoi")
    rm = planner.roadmap_from_dict(pw.build_roadmap(w, method="visibility"))
    lw = LocalWorld(w)
    d = shapely.distance(shapely.points(rm.east[2:], rm.north[2:]), lw.blocked)
    assert d.min() > 1.0                                # every vertex is off the zones ...
    near = (d < 20).mean()
    assert near > 0.5                                   # ... and most hug one (5 m margin)
    path = planner.solve(rm).heuristic_path
    line = LineString([(rm.east[rm.node_index(n)], rm.north[rm.node_index(n)]) for n in path])
    straight = math.hypot(*(lw.goal_xy - lw.start_xy))
    assert straight <= line.length < 1.5 * straight
