"""Tests of the world in recordings (replay.world_log), readable labels on big roadmaps
(replay.plan_log) and ``replay.show_roadmap``.

The roadmap is synthetic (:func:`grid_world`): a square lattice inside an area polygon with three
no-fly zones (two polygons, one circle) and four threats whose reach raises the attack column of
the stage costs of the edges they cover; nodes in a zone and edges that cross one are dropped
(shapely). A plan and a flight over it are recorded and read back with rerun's own reader
(replay.summary). ``python tests/test_world_view.py docs/roadmap-100.png`` remakes the README
screenshot from the same roadmap and flight.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

import planner
from planner.geo import geodetic_to_local, local_to_geodetic
from planner.roadmap import roadmap_from_dict
from replay import entities as ent
from replay.summary import iter_chunks, read_column, summarize_rrd
from replay.world_log import CIRCLE_VERTICES, outlines

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
ORIGIN = (-35.363262, 149.165237, 584.0)
AREA = [(0, 0), (1500, -100), (1700, 900), (900, 1500), (-100, 1100)]          # ENU m
NO_FLY = [("NFZ-1", [(450, 250), (700, 300), (650, 600), (400, 550)]),
          ("NFZ-2", [(1100, 800), (1400, 850), (1300, 1100)]),
          ("NFZ-3", (500.0, 1050.0, 160.0))]                                    # circle
THREATS = [("jammer-1", 1000, 300, 350, 1.0), ("spoofer-1", 300, 800, 300, 0.8),
           ("radar-1", 1300, 450, 400, 0.6), ("jammer-2", 800, 1150, 250, 1.2)]


def _ll(points) -> list[list[float]]:
    e, n = np.asarray(points, dtype=float).T
    lat, lon = local_to_geodetic(e, n, np.zeros_like(e), ORIGIN)
    return [[float(a), float(b)] for a, b in zip(lat, lon)]


def world_dict() -> dict:
    """The world of :func:`grid_world` in the contract's shape (WGS84 degrees)."""
    no_fly = []
    for name, shape in NO_FLY:
        if isinstance(shape, tuple):
            (lat, lon), = _ll([shape[:2]])
            no_fly.append({"name": name, "circle": {"lat": lat, "lon": lon,
                                                    "radius_m": shape[2]}})
        else:
            no_fly.append({"name": name, "polygon": _ll(shape)})
    threats = []
    for name, e, n, r, s in THREATS:
        (lat, lon), = _ll([(e, n)])
        threats.append({"name": name, "lat": lat, "lon": lon, "radius_m": float(r),
                        "strength": float(s)})
    (lat, lon), = _ll([(60.0, 40.0)])
    return {"area": _ll(AREA), "no_fly": no_fly, "threats": threats,
            "rally": [{"lat": lat, "lon": lon, "alt": 30.0}]}


def _zones() -> list:
    return [Point(s[0], s[1]).buffer(s[2]) if isinstance(s, tuple) else Polygon(s)
            for _, s in NO_FLY]


def _exposure(a, b) -> float:
    """Exposure of the edge a-b to the threats: sum of strength * (1 - d/r) at its midpoint."""
    mx, my = 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])
    s = sum(st * (1.0 - math.hypot(mx - x, my - y) / r) for _, x, y, r, st in THREATS
            if math.hypot(mx - x, my - y) < r)
    return round(min(s, 1.5), 1)


def grid_world(spacing: float = 130.0) -> dict:
    """A roadmap dict: a lattice with diagonals inside AREA, no node or edge in a no-fly zone;
    edges in reach of a threat get an attack column 10 + 80 * exposure (else not attackable)."""
    area, zones = Polygon(AREA), _zones()
    inner = area.buffer(-10.0)
    nodes = {}
    for i, x in enumerate(np.arange(50.0, 1700.0, spacing)):
        for j, y in enumerate(np.arange(-50.0, 1500.0, spacing)):
            p = Point(x, y)
            if inner.contains(p) and not any(z.buffer(20.0).contains(p) for z in zones):
                nodes[(i, j)] = (float(x), float(y))
    edges = []
    for (i, j), a in nodes.items():
        for di, dj in ((1, 0), (0, 1), (1, 1)):
            b = nodes.get((i + di, j + dj))
            seg = LineString([a, b]) if b else None
            if seg is None or not area.contains(seg) or any(seg.intersects(z) for z in zones):
                continue
            edges.append({"from": f"{i}.{j}", "to": f"{i + di}.{j + dj}",
                          "stage_cost": [[30, 30], [10 + 80 * _exposure(a, b), 10]]})
    start = min(nodes, key=lambda k: sum(nodes[k]))
    goal = max(nodes, key=lambda k: sum(nodes[k]))
    return {"name": "grid-world", "origin": dict(zip(("lat", "lon", "alt"), ORIGIN)),
            "altitude": 50, "stage_length": 80, "stage_cost": [[30, 30], [70, 10]],
            "detections": 1, "attack_budget": 1, "start": f"{start[0]}.{start[1]}",
            "goal": f"{goal[0]}.{goal[1]}",
            "nodes": [{"id": f"{i}.{j}", "east": e, "north": n}
                      for (i, j), (e, n) in nodes.items()],
            "edges": edges}


def world_roadmap():
    """The grid world's roadmap with its world, validated by the planner (``"world"`` key); a
    planner without the key gets the world as an attribute."""
    from planner.roadmap_schema import TOP_KEYS

    if "world" in TOP_KEYS:
        return roadmap_from_dict({**grid_world(), "world": world_dict()})
    roadmap = roadmap_from_dict(grid_world())
    object.__setattr__(roadmap, "world", world_dict())
    return roadmap


def record_world_flight(rrd, seed: int = 1):
    """Solve the grid world, fly one sortie on the embedded vehicle, record it to ``rrd``."""
    from mission import fly

    route = planner.solve(world_roadmap())
    result = fly(route.roadmap, route=route, seed=seed, speedup=400, rrd=rrd,
                 vehicle_options=dict(boot_seconds=0.05, prearm_seconds=0.05))
    return route, result


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    rrd = tmp_path_factory.mktemp("world") / "flight.rrd"
    route, result = record_world_flight(rrd)
    return route, result, str(rrd)


def shown_labels(path) -> dict[str, int]:
    """Labels the 3D view shows: per entity under ``/world`` with labels and not
    ``show_labels=False``, the largest number of non-empty labels in one row."""
    counts: dict[str, int] = {}
    hidden: set[str] = set()
    for chunk in iter_chunks(path):
        p = str(chunk.entity_path)
        if not p.startswith("/world"):
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":show_labels") and [False] in batch.column(name).to_pylist():
                hidden.add(p)
            elif name.endswith(":labels"):
                n = max(sum(1 for x in (r or []) if x) for r in batch.column(name).to_pylist())
                counts[p] = max(counts.get(p, 0), n)
    return {p: n for p, n in counts.items() if p not in hidden}


def test_labels_stay_bounded_on_a_100_node_flight(flown):
    route, result, path = flown
    rm = route.roadmap
    assert rm.n_nodes >= 100 and result.completed
    att = np.asarray(route.meta.attack_marginals)
    attacked = int((att > 1e-12).sum())
    markers = sum(1 for e in result.events if e.kind in ("ATTACK", "DETECTED"))
    names = len(NO_FLY) + len(THREATS)
    path_nodes = len(set(result.sample.node_indices) | {rm.start, rm.goal})
    shown = shown_labels(path)
    # flown path nodes + attacked edges + event markers + the stage in force + zone names
    assert sum(shown.values()) <= path_nodes + attacked + markers + 1 + names
    assert sum(shown.values()) < rm.n_nodes                  # nowhere near one per node/edge
    labels = read_column(path, ent.WORLD_LABELS, "labels")[0]
    ids = rm.node_ids
    assert labels[:path_nodes] == [("start " if i == rm.start else "goal " if i == rm.goal
                                    else "") + str(ids[i])
                                   for i in dict.fromkeys([rm.start,
                                                           *result.sample.node_indices,
                                                           rm.goal])]
    assert labels[path_nodes:] == [f"P(att)={a:.2f}" for a in att[att > 1e-12]]
    # every edge keeps its P(use)/P(att) for hover; node ids too
    elabels = read_column(path, ent.WORLD_EDGES, "labels")[0]
    assert len(elabels) == rm.n_edges and all("P(use)=" in x and "P(att)=" in x for x in elabels)
    assert read_column(path, ent.WORLD_EDGES, "show_labels")[0] == [False]
    assert read_column(path, ent.WORLD_NODES, "show_labels")[0] == [False]
    assert read_column(path, ent.WORLD_NODES, "labels")[0] == [str(n) for n in ids]


def test_world_entities_one_strip_per_zone_in_both_frames(flown):
    route, _result, path = flown
    world = route.roadmap.world
    up = float(np.median(route.roadmap.up))
    for w_path, m_path, names in ((ent.WORLD_AREA, ent.MAP_AREA, None),
                                  (ent.WORLD_NO_FLY, ent.MAP_NO_FLY, [n for n, _ in NO_FLY]),
                                  (ent.WORLD_THREATS, ent.MAP_THREATS, [t[0] for t in THREATS])):
        strips = read_column(path, w_path, "strips")[0]
        lines = read_column(path, m_path, "line_strings")[0]
        assert len(strips) == len(lines) == (1 if names is None else len(names))
        if names is not None:
            assert read_column(path, w_path, "labels")[0] == names
            assert read_column(path, m_path, "name")[0] == names
        for s, g in zip(strips, lines):
            s, g = np.asarray(s), np.asarray(g)
            assert len(s) == len(g) >= 4 and np.allclose(s[0], s[-1]) and np.allclose(g[0], g[-1])
            np.testing.assert_allclose(s[:, 2], up)
            e, n = geodetic_to_local(g[:, 0], g[:, 1], np.zeros(len(g)), ORIGIN)
            np.testing.assert_allclose(np.column_stack([e, n]), s[:, :2], atol=0.01)
    area = np.asarray(read_column(path, ent.WORLD_AREA, "strips")[0][0])
    np.testing.assert_allclose(area[:-1, :2], AREA, atol=0.01)
    zones = read_column(path, ent.WORLD_NO_FLY, "strips")[0]
    assert [len(z) for z in zones] == [5, 4, CIRCLE_VERTICES + 1]
    np.testing.assert_allclose(np.hypot(*(np.asarray(zones[2])[:, :2] - [500, 1050]).T), 160,
                               atol=1e-3)
    for strip, (_name, x, y, r, _s) in zip(read_column(path, ent.WORLD_THREATS, "strips")[0],
                                           THREATS):
        np.testing.assert_allclose(np.hypot(*(np.asarray(strip)[:, :2] - [x, y]).T), r,
                                   atol=1e-3)
    sites = np.asarray(read_column(path, ent.WORLD_THREAT_SITES, "positions")[0])
    np.testing.assert_allclose(sites[:, :2], [t[1:3] for t in THREATS], atol=0.01)
    assert read_column(path, ent.MAP_THREAT_SITES, "radius_m")[0] == [t[3] for t in THREATS]
    np.testing.assert_allclose(read_column(path, ent.WORLD_RALLY, "positions")[0],
                               [[60.0, 40.0, 30.0]], atol=0.01)
    assert len(world["no_fly"]) == 3 and len(world["threats"]) == 4


def test_bars_are_named_in_the_legend(flown):
    route, _result, path = flown
    legend = read_column(path, ent.ROUTE_LEGEND, "text")[0][0]
    bars = np.asarray(read_column(path, ent.ROUTE_PATHS, "values")[0][0]["buffer"])
    abars = np.asarray(read_column(path, ent.ROUTE_ATTACKS, "values")[0][0]["buffer"])
    listed = legend.split("### route/paths", 1)[0]
    for i, (p, q) in enumerate(route.routes):
        assert f"- **{i}**: P={q:.3f}, {' → '.join(map(str, p))}" in listed
        assert bars[i] == pytest.approx(q, abs=1e-12)
    for i, (a, q) in enumerate(route.attacks):
        assert f"- **{i}**: P={q:.3f}, {', '.join(f'{u}-{v}' for u, v in a)}" in listed
        assert abars[i] == pytest.approx(q, abs=1e-12)


def test_small_roadmap_keeps_node_labels_and_hides_edge_labels(tmp_path):
    from replay.recorder import record_plan

    route = planner.solve(planner.load_roadmap(str(ROOT / "missions" / "sparse10.json")))
    path = tmp_path / "sparse10.rrd"
    record_plan(route, rrd=path, sample=route.sample(2))
    shown = shown_labels(path)
    att = np.asarray(route.meta.attack_marginals)
    assert shown == {"/" + ent.WORLD_NODES: route.roadmap.n_nodes,
                     "/" + ent.WORLD_LABELS: int((att > 1e-12).sum())}
    assert not any(p.startswith(("/world/area", "/world/no_fly", "/world/threats", "/map/area"))
                   for p in summarize_rrd(path).entity_paths)       # no world, nothing drawn


def test_show_roadmap_with_and_without_a_route(tmp_path):
    import replay
    from replay.roadmap_view import show_roadmap

    assert replay.show_roadmap is show_roadmap
    rm = world_roadmap()
    solved = show_roadmap(rm, rrd=tmp_path / "solved.rrd")
    assert solved.route is not None and solved.rrd == str(tmp_path / "solved.rrd")
    s = summarize_rrd(solved.rrd)
    assert s.complete and s.blueprints == 1
    assert {"/" + p for p in (ent.ROUTE_PATHS, ent.WORLD_NO_FLY, ent.MAP_THREATS,
                              ent.WORLD_LABELS)} <= set(s.entity_paths)
    assert solved.route.value == pytest.approx(planner.solve(rm).value, rel=1e-9)
    for kw, why in ((dict(solve=False), "not computed (solve=False)"),
                    (dict(max_solve_edges=10), f"{rm.n_edges} edges exceed the limit 10")):
        rec = show_roadmap(rm, rrd=tmp_path / "alone.rrd", **kw)
        assert rec.route is None and any(why in m for m in rec.messages)
        s = summarize_rrd(rec.rrd)
        assert "/" + ent.ROUTE_PATHS not in s.entity_paths and s.blueprints == 1
        assert len(read_column(rec.rrd, ent.WORLD_EDGES, "strips")[0]) == rm.n_edges
        assert len(read_column(rec.rrd, ent.WORLD_THREATS, "strips")[0]) == len(THREATS)
        texts = [r[0] for r in read_column(rec.rrd, ent.EVENTS, "text")]
        assert texts == list(rec.messages) and "3 no-fly zone(s), 4 threat(s)" in texts[1]
        assert shown_labels(rec.rrd)["/" + ent.WORLD_LABELS] == 2       # start and goal
        assert len(rec.entities) == len(set(rec.entities))


def test_show_roadmap_errors_are_one_line_and_write_nothing(tmp_path):
    from replay.errors import ReplayError
    from replay.roadmap_view import show_roadmap

    rm = roadmap_from_dict(grid_world(spacing=400.0))
    with pytest.raises(ReplayError, match="nothing to record to"):
        show_roadmap(rm)
    target = tmp_path / "missing" / "x.rrd"
    with pytest.raises(ReplayError) as err:
        show_roadmap(rm, rrd=target)
    assert "\n" not in str(err.value) and "does not exist" in str(err.value)
    assert not target.parent.exists()


@settings(max_examples=40, deadline=None)
@given(de=st.floats(-3000, 3000), dn=st.floats(-3000, 3000), r=st.floats(5, 5000),
       w=st.floats(20, 2000), h=st.floats(20, 2000))
def test_outlines_are_true_circles_and_rings_in_both_frames(de, dn, r, w, h):
    (lat, lon), = _ll([(de, dn)])
    ring = [(de, dn), (de + w, dn), (de + w, dn + h), (de, dn + h)]
    world = {"area": _ll(ring), "no_fly": [{"name": "c", "circle": {"lat": lat, "lon": lon,
                                                                      "radius_m": r}}],
             "threats": [{"name": "t", "lat": lat, "lon": lon, "radius_m": r / 2,
                          "strength": 1.0}], "rally": []}
    area, circle, threat = outlines(world, ORIGIN)
    assert (area.kind, circle.kind, threat.kind) == ("area", "no_fly", "threat")
    np.testing.assert_allclose(area.en[:-1], ring, atol=1e-3)
    for o, radius in ((circle, r), (threat, r / 2)):
        assert len(o.en) == CIRCLE_VERTICES + 1 and np.array_equal(o.en[0], o.en[-1])
        np.testing.assert_allclose(np.hypot(*(o.en - [de, dn]).T), radius, atol=1e-6)
        e, n = geodetic_to_local(o.latlon[:, 0], o.latlon[:, 1], np.zeros(len(o.en)), ORIGIN)
        np.testing.assert_allclose(np.column_stack([e, n]), o.en, atol=1e-3)


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(-5e4, 5e4), cy=st.floats(-5e4, 5e4), w=st.floats(0, 2e4),
       h=st.floats(0, 2e4), up=st.floats(0, 500))
def test_eye_looks_at_the_box_from_south_and_above(cx, cy, w, h, up):
    from replay.blueprint import eye_3d

    eye = eye_3d(np.array([cx - w / 2, cx + w / 2]), np.array([cy - h / 2, cy + h / 2]), up)
    target = np.asarray(eye.look_target.as_arrow_array().to_pylist()[0])
    pos = np.asarray(eye.position.as_arrow_array().to_pylist()[0])
    size = max(w, h, 50.0)
    assert abs(target[0] - cx) < 1e-6 * max(1, abs(cx)) + 1e-3
    assert cy - 0.1 * size <= target[1] <= cy + 1e-3 and target[2] == pytest.approx(up)
    assert pos[1] < target[1] and pos[2] > up
    dist = float(np.linalg.norm(pos - target))
    assert 0.9 * size < dist < 1.5 * size          # the whole box in view, not a speck


def main(png: str) -> None:
    """Remake the README screenshot: the grid world flown, at the end of the flight."""
    import tempfile

    from replay.screenshot import screenshot

    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "world.rrd"
        route, result = record_world_flight(rrd)
        shot = screenshot(rrd, png, size=(1600, 1000), timeout=120)
    print(f"{png}: {shot.width}x{shot.height}, {route.roadmap.n_nodes} nodes, "
          f"{route.roadmap.n_edges} edges, flight {'completed' if result.completed else 'NOT'}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "docs" / "roadmap-100.png"))


def test_labels_of_adjacent_attacked_edges_do_not_sit_on_each_other():
    from replay.plan_log import label_points

    # a star: eight 100 m edges from one node, every one attacked; their midpoints would be
    # 38 m apart at most (fine), but short spokes next to long ones put them on each other
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    a = np.zeros((16, 3))
    b = np.c_[np.r_[np.cos(ang), np.cos(ang)], np.r_[np.sin(ang), np.sin(ang)], np.zeros(16)]
    b[8:] *= 100.0 * 1.05                 # twin edges almost on top of the first eight
    b[:8] *= 100.0
    pts = label_points(a, b)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(16) * 1e9
    assert d.min() >= 100.0 / 3.0 - 1e-9            # a third of the median edge apart
    for p, u, v in zip(pts, a, b):                  # every label on its own edge
        t = np.dot(p - u, v - u) / np.dot(v - u, v - u)
        assert 0.15 < t < 0.85 and np.linalg.norm(u + t * (v - u) - p) < 1e-9
    mid = label_points(a[:1], b[:1])
    assert np.allclose(mid, 0.5 * b[:1])            # a lone edge: its midpoint
