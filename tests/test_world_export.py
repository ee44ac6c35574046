"""Roadmaps out (GeoJSON / KML, `plan --geojson`) and in (`roadmap import` of .plan / GeoJSON /
KML waypoint networks), the roadmap's `world` key, and the `roadmap` commands."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import planner
from mission.cli.app import build_parser, main
from planner import world as pw

ROOT = Path(__file__).resolve().parents[1]
AREA = ROOT / "missions" / "area-cmac.geojson"
PLAN = ROOT / "missions" / "area-cmac.plan"


@pytest.fixture(scope="module")
def grid_roadmap():
    return planner.roadmap_from_dict(pw.build_roadmap(pw.load_area(AREA), method="grid",
                                                      spacing=120))


@pytest.mark.parametrize("ext", ["geojson", "kml"])
def test_export_import_round_trip(tmp_path, grid_roadmap, ext):
    rm = grid_roadmap
    route = planner.solve(rm)
    out = tmp_path / f"r.{ext}"
    getattr(pw, f"export_{ext}")(rm, out, route=route)
    back = planner.roadmap_from_dict(pw.import_network(out))
    assert back.node_ids == rm.node_ids and back.start == rm.start and back.goal == rm.goal
    assert np.array_equal(back.lat, rm.lat) and np.array_equal(back.lon, rm.lon)
    assert np.array_equal(back.tail, rm.tail) and np.array_equal(back.head, rm.head)
    assert np.array_equal(back.stages, rm.stages)
    assert [np.asarray(s).tolist() for s in back.stage_costs] == \
        [np.asarray(s).tolist() for s in rm.stage_costs]
    assert back.world == rm.world and back.name == rm.name and back.origin == rm.origin
    assert planner.solve(back).value == pytest.approx(route.value, rel=1e-12)


def test_geojson_export_styles_edges_by_the_route(tmp_path, grid_roadmap):
    route = planner.solve(grid_roadmap)
    out = tmp_path / "r.geojson"
    pw.export_geojson(grid_roadmap, out, route=route)
    fc = json.loads(out.read_text())
    assert fc["properties"]["value"] == pytest.approx(route.value)
    edges = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert len(edges) == grid_roadmap.n_edges
    start = grid_roadmap.node_ids[grid_roadmap.start]
    out_of_start = sum(f["properties"]["p_use"] for f in edges
                       if start in (f["properties"]["from"], f["properties"]["to"]))
    assert out_of_start == pytest.approx(1.0, abs=1e-9)
    assert sum(f["properties"]["p_attack"] for f in edges) == pytest.approx(1.0, abs=1e-9)
    for f in edges:
        p = f["properties"]
        want = "#d62728" if p["p_attack"] > 1e-9 else "#1f77b4" if p["p_use"] > 1e-9 else "#9e9e9e"
        assert p["stroke"] == want
        assert p["stroke-width"] == pytest.approx(1 + 6 * max(p["p_use"], p["p_attack"]), abs=0.01)
    roles = {f["properties"].get("role") for f in fc["features"]}
    assert {"area", "no-fly", "threat", "rally", "start", "goal", "node"} <= roles


def test_kml_export_has_styles_google_earth_reads(tmp_path, grid_roadmap):
    from fastkml import kml

    route = planner.solve(grid_roadmap)
    out = tmp_path / "r.kml"
    pw.export_kml(grid_roadmap, out, route=route)
    doc = kml.KML.parse(str(out)).features[0]
    ids = {s.id for s in doc.styles}
    urls = [pm.style_url.url.lstrip("#") for pm in doc.features]
    assert set(urls) <= ids and len(ids) >= 3
    red = [s for s in doc.styles if s.styles[0].__class__.__name__ == "LineStyle"
           and s.styles[0].color.endswith("2827d6")]                     # aabbggrr of #d62728
    assert red


def test_plan_file_imports_as_a_waypoint_chain_with_its_geofence(tmp_path):
    data = pw.import_network(PLAN)
    plan = json.loads(PLAN.read_text())
    wps = [it["params"][4:6] for it in plan["mission"]["items"] if it["params"][4]]
    rm = planner.roadmap_from_dict(data)
    assert rm.n_nodes == 1 + len(wps) and rm.n_edges == len(wps)
    assert rm.node_ids[rm.start] == "home"
    assert (rm.lat[rm.goal], rm.lon[rm.goal]) == tuple(wps[-1])
    assert rm.origin == tuple(plan["mission"]["plannedHomePosition"])
    assert len(rm.world["no_fly"]) == 4 and len(rm.world["rally"]) == 2
    assert rm.world["area"] is not None
    out = tmp_path / "p.json"
    assert main(["roadmap", "import", str(PLAN), "-o", str(out)]) == 0
    assert planner.load_roadmap(out).n_edges == len(wps)


def test_import_snaps_polyline_vertices_to_nodes(tmp_path):
    def fc(lines):
        pts = [("S", [149.1650, -35.3630], "start"), ("T", [149.1700, -35.3600], "goal")]
        feats = [{"type": "Feature", "properties": {"id": i, "role": r},
                  "geometry": {"type": "Point", "coordinates": c}} for i, c, r in pts]
        feats += [{"type": "Feature", "properties": {}, "geometry": {"type": "LineString",
                                                                     "coordinates": ln}}
                  for ln in lines]
        return {"type": "FeatureCollection", "features": feats}

    # two polylines meet at a vertex drawn twice, 1-2 m apart; ends ~1 m off S and T
    a = [[149.16501, -35.36300], [149.1675, -35.3640], [149.17001, -35.36001]]
    b = [[149.16501, -35.36301], [149.16751, -35.36401], [149.1680, -35.3610],
         [149.16999, -35.36000]]
    path = tmp_path / "net.geojson"
    path.write_text(json.dumps(fc([a, b])))
    rm = planner.roadmap_from_dict(pw.import_network(path))
    assert rm.n_nodes == 4 and rm.n_edges == 4
    strict = planner.roadmap_from_dict(pw.import_network(path, tolerance=0.0))
    assert strict.n_nodes > rm.n_nodes
    route = planner.solve(rm)
    assert route.value > 0


def test_plan_geojson_keeps_the_json_output(tmp_path):
    rm_file = tmp_path / "r.json"
    assert main(["roadmap", "build", str(AREA), "-o", str(rm_file), "--method", "voronoi"]) == 0
    plain = subprocess.run([sys.executable, "-m", "mission.cli", "plan", str(rm_file), "--json"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    gj = tmp_path / "route.geojson"
    with_gj = subprocess.run([sys.executable, "-m", "mission.cli", "plan", str(rm_file), "--json",
                              "--geojson", str(gj)], capture_output=True, text=True, cwd=ROOT,
                             timeout=120)
    assert plain.returncode == with_gj.returncode == 0, with_gj.stderr
    a, b = json.loads(plain.stdout), json.loads(with_gj.stdout)
    assert set(a) == set(b) and a["value"] == b["value"] and a["routes"] == b["routes"]
    fc = json.loads(gj.read_text())
    assert fc["properties"]["value"] == pytest.approx(a["value"])


def test_world_key_is_validated_normalised_and_written_back(tmp_path):
    data = json.loads((ROOT / "missions" / "simple.json").read_text())
    cw = [[-35.3630, 149.1650], [-35.3620, 149.1650], [-35.3620, 149.1660],
          [-35.3630, 149.1660], [-35.3630, 149.1650]]                 # clockwise and closed
    data["world"] = {"area": cw, "no_fly": [{"circle": {"lat": -35.36, "lon": 149.16,
                                                         "radius_m": 40}}],
                     "threats": [{"lat": -35.3625, "lon": 149.1655, "radius_m": 100}]}
    rm = planner.roadmap_from_dict(data)
    w = rm.world
    assert set(w) == {"area", "no_fly", "threats", "rally"} and w["rally"] == []
    assert len(w["area"]) == 4 and w["area"][0] != w["area"][-1]
    ring = np.array(w["area"])
    x, y = ring[:, 1], ring[:, 0]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0      # CCW (lon east, lat north)
    assert w["no_fly"][0]["name"] == "no-fly-1" and w["threats"][0]["name"] == "threat-1"
    assert w["threats"][0]["strength"] == 1.0
    assert rm.to_dict()["world"] == w
    planner.save_roadmap(rm, tmp_path / "w.json")
    assert planner.load_roadmap(tmp_path / "w.json").world == w
    assert planner.load_roadmap(ROOT / "missions" / "simple.json").world is None
    data["world"]["no_fly"][0] = {"polygon": [[-35.36, 149.16], [-35.36, 149.17]]}
    with pytest.raises(planner.RoadmapError, match=r"world\.no_fly\[0\]\.polygon: a polygon needs"):
        planner.roadmap_from_dict(data, path="x.json")
    data["world"]["no_fly"][0] = {"circle": {"lat": -35.36, "lon": 149.16, "radius_m": -1}}
    with pytest.raises(planner.RoadmapError, match=r"radius_m: must be a positive radius"):
        planner.roadmap_from_dict(data)


def test_plain_roadmaps_do_not_import_shapely():
    code = ("import sys, planner\nplanner.load_roadmap('missions/simple.json')\n"
            "print('shapely' in sys.modules, 'planner.world' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=60)
    assert r.stdout.split() == ["False", "False"], r.stderr


def test_roadmap_commands_parse_and_export_refuses_unknown_types(tmp_path, capsys):
    args = build_parser("roadmap").parse_args(["roadmap", "show", "r.json", "--rrd", "x.rrd"])
    assert (args.roadmap, args.rrd, args.spawn) == ("r.json", "x.rrd", False)
    args = build_parser("roadmap").parse_args(["roadmap", "show", "r.json", "--spawn"])
    assert args.spawn and args.rrd is None
    with pytest.raises(SystemExit) as exc:
        build_parser("roadmap").parse_args(["roadmap", "show", "r.json", "--rrd", "x", "--spawn"])
    assert exc.value.code == 2
    args = build_parser("roadmap").parse_args(["roadmap", "build", "a.geojson", "-o", "r.json"])
    assert (args.method, args.spacing, args.nodes, args.seed, args.stage_length) == \
        ("voronoi", None, None, 0, None)
    rm_file = tmp_path / "r.json"
    assert main(["roadmap", "build", str(AREA), "-o", str(rm_file), "--method", "grid",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["nodes"] == planner.load_roadmap(rm_file).n_nodes and summary["threats"] == 5
    assert main(["roadmap", "export", str(rm_file), "-o", str(tmp_path / "x.shp")]) == 2
    assert "unknown output type '.shp'" in capsys.readouterr().err
    assert not (tmp_path / "x.shp").exists()
    assert main(["roadmap", "export", str(rm_file), "-o", str(tmp_path / "x.kml"), "--route"]) == 0
    assert (tmp_path / "x.kml").read_text().startswith("<?xml")


def test_example_script_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "missions" / "world_example.py"),
                        str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("W_NE =") == 3
    assert planner.load_roadmap(tmp_path / "plan-visibility.json").world["rally"]
