"""Tests of replay.recorder (+ replay.entities, replay.blueprint, replay.viewer).

Plans are recorded to a tmp .rrd and read back with rerun's own reader (through
replay.summary); reference numbers are the issue's (V_0, W_NE, P(direct path)) or computed here
independently (pymap3d for the ENU positions, the route's own mix for bar values).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import rerun as rr
from hypothesis import given, settings
from hypothesis import strategies as st

import planner
from planner.generate import sparse_roadmap
from planner.roadmap import roadmap_from_dict
from replay import entities as ent
from replay.blueprint import build_blueprint, map_zoom, shown_policy_edges
from replay.errors import ReplayError
from replay.recorder import policy_edges, record_plan, recording_for
from replay.summary import read_column, read_scalars, summarize_rrd
from replay.viewer import rerun_binary, spawn_viewer

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
RERUN_CLI = Path(sys.executable).parent / "rerun"

# the reference numbers for the paper's simple network
V0_K3 = 73.92156862745
V0_K6 = 127.75981735886
W_NE = 86.648285585169


@pytest.fixture(scope="module")
def simple(tmp_path_factory):
    route = planner.solve(planner.load_roadmap(str(MISSIONS / "simple.json")))
    sample = route.sample(1)
    path = tmp_path_factory.mktemp("rec") / "simple.rrd"
    res = record_plan(route, rrd=path, sample=sample)
    return route, sample, str(path), res


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    route = planner.solve(roadmap_from_dict(sparse_roadmap(12, seed=5)))
    sample = route.sample(3)
    path = tmp_path_factory.mktemp("rec") / "gen.rrd"
    res = record_plan(route, rrd=path, sample=sample)
    return route, sample, str(path), res


def _legend_rows(text: str, section: str) -> dict[int, tuple[str, float]]:
    """bar index -> (description, probability) from the legend's markdown table."""
    part = text.split(section, 1)[1].split("###", 1)[0]
    rows = {}
    for m in re.finditer(r"^\| (\d+) \| (.*?) \| ([0-9.]+) \|$", part, flags=re.M):
        rows[int(m.group(1))] = (m.group(2), float(m.group(3)))
    return rows


def check_recording(path: str, route, sample=None) -> None:
    """Everything a plan recording must contain, read back from the file."""
    rm = route.roadmap
    E = rm.n_edges
    summary = summarize_rrd(path)
    assert summary.application_id == "secure-route"
    assert summary.complete and summary.blueprints == 1
    # nodes: labels = ids; ENU positions agree with an independent pymap3d conversion
    labels = read_column(path, ent.WORLD_NODES, "labels")[0]
    assert labels == [str(n) for n in rm.node_ids]
    pos = np.asarray(read_column(path, ent.WORLD_NODES, "positions")[0], dtype=float)
    lat0, lon0, h0 = rm.origin
    e_ref, n_ref, _u = pymap3d.geodetic2enu(np.asarray(rm.lat), np.asarray(rm.lon),
                                            h0 + np.asarray(rm.alt), lat0, lon0, h0)
    np.testing.assert_allclose(pos[:, 0], e_ref, atol=0.05)
    np.testing.assert_allclose(pos[:, 1], n_ref, atol=0.05)
    np.testing.assert_allclose(pos[:, 2], rm.alt, atol=1e-3)
    geo = np.asarray(read_column(path, ent.MAP_NODES, "positions")[0], dtype=float)
    np.testing.assert_array_equal(geo, np.column_stack([rm.lat, rm.lon]))
    # edges: one strip per edge from tail to head, labelled with P(use) and P(att)
    use = np.asarray(route.meta.edge_usage)
    att = np.asarray(route.meta.attack_marginals)
    strips = read_column(path, ent.WORLD_EDGES, "strips")[0]
    elabels = read_column(path, ent.WORLD_EDGES, "labels")[0]
    lines = read_column(path, ent.MAP_EDGES, "line_strings")[0]
    assert len(strips) == len(elabels) == len(lines) == E
    for e in range(E):
        u, v = int(rm.tail[e]), int(rm.head[e])
        np.testing.assert_allclose(strips[e], pos[[u, v]], atol=1e-9)
        np.testing.assert_array_equal(np.asarray(lines[e]), geo[[u, v]])
        a, b = rm.edge_nodes(e)
        assert elabels[e] == f"{a}-{b} P(use)={use[e]:.3f} P(att)={att[e]:.3f}"
    colors = np.asarray(read_column(path, ent.WORLD_EDGES, "colors")[0], dtype=np.int64)
    unused = np.flatnonzero(use <= 1e-12)
    for e in unused:     # uint32 RGBA: never-used edges have the ramp's low colour
        assert colors[e] == int.from_bytes(bytes(ent.USE_LOW), "big")
    # attack markers: exactly the edges with P(attack) > 0
    marks = read_column(path, ent.WORLD_ATTACKS, "labels")[0]
    assert marks == [f"P(att)={att[e]:.3f}" for e in np.flatnonzero(att > 1e-12)]
    # per-edge stage policies: K_e rows equal to the edge-game's y_k*[D], z_k*[A]; V_k K_e+1
    names = ent.edge_names(rm)
    assert len(set(names)) == E
    for e in range(E):
        g = route.edge_game(e)
        K = int(rm.stages[e])
        for series, want, first in (("defend", g.defend, 1), ("attack", g.attack, 1),
                                    ("value", g.values, 0)):
            t, vals = read_scalars(path, ent.policy_entity(names[e], series))
            np.testing.assert_array_equal(t, np.arange(first, K + 1))
            np.testing.assert_allclose(vals, want, rtol=0, atol=1e-12)
        assert summary.entity(ent.policy_entity(names[e], "defend")).rows == K + 1  # + style
    # bar charts: values = path / attack probabilities; the legend says which bar is which
    legend = read_column(path, ent.ROUTE_LEGEND, "text")[0][0]
    bars = np.asarray(read_column(path, ent.ROUTE_PATHS, "values")[0][0]["buffer"])
    want = {" -> ".join(map(str, p)): q for p, q in route.routes}
    rows = _legend_rows(legend, "### route/paths")
    assert sorted(rows) == list(range(len(bars))) and len(bars) == len(want)
    for i, (desc, q) in rows.items():
        assert bars[i] == pytest.approx(want[desc], abs=1e-12)
        assert q == pytest.approx(bars[i], abs=1e-6)
    assert bars.sum() == pytest.approx(1.0, abs=1e-9)
    abars = np.asarray(read_column(path, ent.ROUTE_ATTACKS, "values")[0][0]["buffer"])
    awant = {", ".join(f"{u}-{v}" for u, v in a): q for a, q in route.attacks}
    arows = _legend_rows(legend, "### route/attacks")
    assert len(arows) == len(abars) == len(awant)
    for i, (desc, _q) in arows.items():
        assert abars[i] == pytest.approx(awant[desc], abs=1e-12)
    # Algorithm 1's path
    h = read_column(path, ent.WORLD_HEURISTIC, "strips")[0][0]
    hidx = [rm.node_index(n) for n in route.heuristic_path]
    np.testing.assert_allclose(h, pos[hidx], atol=1e-9)
    # the sampled path and its stage waypoints (K_e + 1 per edge, shared nodes once)
    if sample is not None:
        s = read_column(path, ent.WORLD_SAMPLED, "strips")[0][0]
        np.testing.assert_allclose(s, pos[list(sample.node_indices)], atol=1e-9)
        wp = np.asarray(read_column(path, ent.WORLD_WAYPOINTS, "positions")[0])
        assert len(wp) == sum(int(rm.stages[e]) for e in sample.edges) + 1
        np.testing.assert_allclose(wp[0], pos[sample.node_indices[0]], atol=1e-3)
        np.testing.assert_allclose(wp[-1], pos[sample.node_indices[-1]], atol=1e-3)
        gwp = np.asarray(read_column(path, ent.MAP_WAYPOINTS, "positions")[0])
        assert gwp.shape == (len(wp), 2)
    # events: a text log on the stage timeline
    texts = [r[0] for r in read_column(path, ent.EVENTS, "text")]
    assert any(t.startswith(f"plan '{rm.name}'") for t in texts)
    assert f"stage policies logged for all {E} edges" in texts
    # rerun's own verifier accepts the file
    rc = subprocess.run([str(RERUN_CLI), "rrd", "verify", path], capture_output=True,
                        timeout=60)
    assert rc.returncode == 0, rc.stderr.decode(errors="replace")[-500:]


def test_simple_network_recording(simple):
    route, sample, path, res = simple
    check_recording(path, route, sample)
    assert res.all_policies and res.labels and res.rrd == path
    names = dict(zip(range(3), ent.edge_names(route.roadmap)))
    assert set(names.values()) == {"S-1", "1-T", "S-T"}
    # the numbers, read back from the recording
    _t, v = read_scalars(path, "policy/S-1/value")
    assert v[0] == pytest.approx(V0_K3, abs=1e-9)
    _t, v = read_scalars(path, "policy/S-T/value")
    assert v[0] == pytest.approx(V0_K6, abs=1e-9)
    legend = read_column(path, ent.ROUTE_LEGEND, "text")[0][0]
    rows = _legend_rows(legend, "### route/paths")
    bars = read_column(path, ent.ROUTE_PATHS, "values")[0][0]["buffer"]
    direct = [i for i, (desc, _q) in rows.items() if desc == "S -> T"]
    assert len(direct) == 1 and bars[direct[0]] == pytest.approx(0.393, abs=1e-3)
    assert f"W_NE = {W_NE:.10g}" in legend
    h = read_column(path, ent.WORLD_HEURISTIC, "labels")[0][0]
    assert h == f"Algorithm 1: S -> T (L_SEA={V0_K6:.6g})"   # shortest path on w_e is S-T


def test_generated_roadmap_recording(generated):
    route, sample, path, _res = generated
    assert route.roadmap.n_nodes == 12
    check_recording(path, route, sample)


@pytest.mark.parametrize("name", ["sparse10", "timevarying", "two-detections"])
def test_example_missions_record(name, tmp_path):
    route = planner.solve(planner.load_roadmap(str(MISSIONS / f"{name}.json")))
    path = str(tmp_path / f"{name}.rrd")
    record_plan(route, rrd=path)
    check_recording(path, route)


def test_large_roadmap_mode_logs_only_active_edges(generated, tmp_path):
    route = generated[0]
    use = np.asarray(route.meta.edge_usage)
    att = np.asarray(route.meta.attack_marginals)
    active = [e for e in range(route.roadmap.n_edges) if use[e] > 1e-12 or att[e] > 1e-12]
    assert 0 < len(active) < route.roadmap.n_edges
    path = str(tmp_path / "big.rrd")
    res = record_plan(route, rrd=path, max_policy_edges=3, max_labels=4)
    assert not res.all_policies and not res.labels
    assert list(res.policy_edges) == active == list(policy_edges(route, max_edges=3))
    summary = summarize_rrd(path)
    logged = {p for p in summary.entity_paths if p.startswith("/policy/")}
    names = ent.edge_names(route.roadmap)
    assert logged == {"/" + ent.policy_entity(names[e], s) for e in active
                      for s in ent.POLICY_SERIES}
    texts = [r[0] for r in read_column(path, ent.EVENTS, "text")]
    assert (f"stage policies logged for {len(active)} of {route.roadmap.n_edges} edges "
            "(those with non-zero use or attack probability; the roadmap has more than the "
            "per-edge logging limit)") in texts
    on_paths = {int(i) for p in route.meta.paths for i in p}
    node_labels = read_column(path, ent.WORLD_NODES, "labels")[0]
    ids = route.roadmap.node_ids
    assert node_labels == [str(ids[i]) if i in on_paths | {route.roadmap.start,
                           route.roadmap.goal} else "" for i in range(len(ids))]
    assert "LineStrips3D:labels" not in summary.entity(ent.WORLD_EDGES).columns


def test_edge_names_escape_and_disambiguate(tmp_path):
    data = {"name": "odd ids", "origin": {"lat": 47.0, "lon": 8.0, "alt": 400.0},
            "altitude": 30, "stage_length": 100, "start": "a", "goal": "c",
            "nodes": [{"id": "a-b", "east": 100, "north": 0}, {"id": "c", "east": 200, "north": 0},
                      {"id": "a", "east": 0, "north": 0}, {"id": "b-c", "east": 100, "north": 90},
                      {"id": "x y/z", "east": 300, "north": 50}],
            "edges": [{"from": "a-b", "to": "c"}, {"from": "a", "to": "b-c"},
                      {"from": "a", "to": "a-b"}, {"from": "b-c", "to": "c"},
                      {"from": "c", "to": "x y/z"}]}
    rm = roadmap_from_dict(data)
    names = ent.edge_names(rm)
    assert len(set(names)) == rm.n_edges
    assert names[0] == "a-b-c\\~0" and names[1] == "a-b-c\\~1"    # would coincide
    assert names[4] == "c-x\\ y\\/z"                             # rerun's escaping
    assert ent.edge_names(rm, [4, 1]) == (names[4], names[1])
    route = planner.solve(rm)
    path = str(tmp_path / "odd.rrd")
    record_plan(route, rrd=path)
    for e in range(rm.n_edges):
        t, v = read_scalars(path, ent.policy_entity(names[e], "attack"))
        np.testing.assert_allclose(v, route.edge_game(e).attack, atol=1e-12)
        assert len(t) == rm.stages[e]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(-1, 2), st.just(float("nan"))), min_size=1, max_size=30))
def test_color_ramp_is_clipped_linear_and_monotone(values):
    out = ent.color_ramp(values)
    assert out.dtype == np.uint8 and out.shape == (len(values), 4)
    lo, hi = np.asarray(ent.USE_LOW), np.asarray(ent.USE_HIGH)
    for v, c in zip(values, out.astype(int)):
        t = 0.0 if math.isnan(v) else min(max(v, 0.0), 1.0)
        assert np.all(np.abs(c - (lo + t * (hi - lo))) <= 0.5 + 1e-9)
    finite = sorted(v for v in values if not math.isnan(v))
    ramp = ent.color_ramp(finite).astype(int)
    sign = np.sign(hi - lo)
    assert np.all(np.diff(ramp, axis=0) * sign >= 0)


def test_color_ramp_endpoints():
    np.testing.assert_array_equal(ent.color_ramp([0.0, 1.0]), [ent.USE_LOW, ent.USE_HIGH])
    np.testing.assert_array_equal(ent.color_ramp([5.0], low=(0, 0, 0), high=(200, 100, 0),
                                                 vmin=0, vmax=10), [[100, 50, 0, 255]])


@settings(max_examples=50, deadline=None)
@given(st.floats(-60, 60), st.floats(-170, 170), st.floats(1e-5, 2.0), st.floats(1e-5, 2.0))
def test_map_zoom_fits_the_roadmap(lat0, lon0, dlat, dlon):
    lat = np.array([lat0, lat0 + dlat])
    lon = np.array([lon0, lon0 + dlon])
    z = map_zoom(lat, lon, width_px=500, height_px=350)      # explicit view size
    assert 1.0 <= z <= 18.0
    world = 256.0 * 2.0 ** z                      # Web Mercator pixels around the globe
    y = [math.log(math.tan(math.pi / 4 + math.radians(a) / 2)) for a in lat]
    width = world * dlon / 360.0
    height = world * abs(y[1] - y[0]) / (2 * math.pi)
    assert width <= 500 * 1.01 and height <= 350 * 1.05
    if z < 18.0:                                  # and uses the view, not a speck in it
        assert width >= 0.5 * 500 or height >= 0.5 * 350


def test_blueprint_shows_few_policies_and_flight_panels(generated):
    import rerun.blueprint as rrb

    route = generated[0]
    shown = shown_policy_edges(route, range(route.roadmap.n_edges), limit=4)
    assert len(shown) == 4
    use = np.asarray(route.meta.edge_usage)
    att = np.asarray(route.meta.attack_marginals)
    score = np.maximum(use, att)
    assert min(score[shown]) >= max(np.delete(score, shown))
    bp = build_blueprint(route, flight_panels=[rrb.TimeSeriesView(origin="/flight")])
    assert isinstance(bp, rrb.Blueprint)


def test_record_plan_errors_are_one_line(simple, tmp_path):
    route = simple[0]
    with pytest.raises(ReplayError, match="nothing to record to"):
        record_plan(route)
    bad = tmp_path / "missing-dir" / "x.rrd"
    with pytest.raises(ReplayError) as info:
        record_plan(route, rrd=bad)
    msg = str(info.value)
    assert "\n" not in msg and str(bad) in msg and "does not exist" in msg
    assert info.value.exit_code == 2
    with pytest.raises(ReplayError, match="is a directory"):
        record_plan(route, rrd=tmp_path)
    setup = recording_for(route, rrd=tmp_path / "own.rrd")
    with pytest.raises(ReplayError, match="not both"):
        record_plan(route, recording=setup.stream, rrd=tmp_path / "y.rrd")
    setup.close()


def test_record_into_callers_stream(simple, tmp_path):
    """The flight recorder's way: recording_for + record_plan(recording=...) + own close."""
    route = simple[0]
    path = tmp_path / "shared.rrd"
    setup = recording_for(route, rrd=path)
    res = record_plan(route, recording=setup.stream)
    assert res.rrd is None and ent.WORLD_NODES in res.entities
    setup.stream.log("flight/marker", rr.TextLog("after the plan"))
    setup.close()
    summary = summarize_rrd(path)
    assert {"/flight/marker", "/world/roadmap/nodes"} <= set(summary.entity_paths)


def test_spawn_without_display_is_a_clear_error(simple, monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.fail("this test is written for Linux")
    path = tmp_path / "never.rrd"
    with pytest.raises(ReplayError) as info:
        record_plan(simple[0], rrd=path, spawn=True)
    assert "no display" in str(info.value) and "\n" not in str(info.value)
    assert not path.exists()


def _listening_sockets(pid: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the LISTEN sockets owned by ``pid``."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:
                out.append(f[1])
    return out


def test_viewer_binds_loopback_only_and_receives_the_plan(simple, tmp_path):
    from rerun.experimental import ViewerClient

    route = simple[0]
    viewer = spawn_viewer(headless=True)
    try:
        assert os.path.realpath(f"/proc/{viewer.pid}/exe") == os.path.realpath(rerun_binary())
        socks = _listening_sockets(viewer.pid)
        assert socks, "the viewer listens on nothing"
        assert all(s.split(":")[0] == "0100007F" for s in socks), socks   # 127.0.0.1 only
        assert f"0100007F:{viewer.port:04X}" in socks
        res = record_plan(route, viewer=viewer, rrd=tmp_path / "both.rrd")
        assert res.viewer == viewer
        client = ViewerClient.connect(viewer.url)
        seen: list[str] = []
        for _ in range(100):
            seen = [e.entity_path for e in client.get_recording_schema(paths_only=True).entities]
            if "/route/legend" in seen:
                break
            time.sleep(0.1)
        assert {"/world/roadmap/nodes", "/map/roadmap/edges", "/route/paths",
                "/policy/S-T/defend"} <= set(seen)
        assert summarize_rrd(tmp_path / "both.rrd").complete
    finally:
        viewer.stop()
    assert not viewer.alive()

