"""Area files (GeoJSON, KML, QGroundControl .plan) as users write them, and every bad input:
one line naming the file, the feature and the problem, exit code 2, nothing written."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from mission.cli.app import main
from planner import world as pw
from planner.errors import RoadmapError

ROOT = Path(__file__).resolve().parents[1]
AREA = ROOT / "missions" / "area-cmac.geojson"
PLAN = ROOT / "missions" / "area-cmac.plan"


def _geojson():
    return json.loads(AREA.read_text())


def _feature(fc, name):
    return next(f for f in fc["features"] if f["properties"].get("name") == name)


def _fail(tmp_path, capsys, name, payload, *extra):
    """Run `roadmap build` on ``payload`` written as ``name``: exit 2, one line, no output."""
    src = tmp_path / name
    src.write_text(payload if isinstance(payload, str) else json.dumps(payload))
    out = tmp_path / "out.json"
    capsys.readouterr()
    rc = main(["roadmap", "build", str(src), "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(src) in lines[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]      # nothing written
    return lines[0]


def test_shipped_geojson_loads_with_every_role():
    w = pw.load_area(AREA)
    assert w.start["name"] == "Home" and w.goal["name"] == "Survey site"
    assert len(w.no_fly) == 4 and sum("circle" in z for z in w.no_fly) == 1
    assert 3 <= len(w.threats) <= 6 and any("stage_cost" in t for t in w.threats)
    assert w.origin == (-35.363262, 149.165237, 584.0) and w.altitude == 50
    assert w.settings["exposure"]["power"] == 2
    assert len(w.area) == 8 and w.rally[0]["alt"] == 30


def test_shipped_plan_loads_geofence_rally_home_and_last_waypoint():
    w = pw.load_area(PLAN)
    plan = json.loads(PLAN.read_text())
    assert w.origin == tuple(plan["mission"]["plannedHomePosition"])
    last = plan["mission"]["items"][-1]["params"]
    assert (w.goal["lat"], w.goal["lon"]) == (last[4], last[5]) and w.altitude == 50
    assert len(w.area) == len(plan["geoFence"]["polygons"][0]["polygon"])
    assert [("polygon" in z) for z in w.no_fly] == [True, True, True, False]
    assert w.no_fly[3]["circle"]["radius_m"] == 80.0
    assert [(r["lat"], r["lon"], r["alt"]) for r in w.rally] == \
        [tuple(p) for p in plan["rallyPoints"]["points"]]
    assert w.threats == []
    both = pw.load_area(PLAN, threats=AREA)
    assert [t["name"] for t in both.threats] == [t["name"] for t in pw.load_area(AREA).threats]


KML = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>kml-area</name>
<ExtendedData><Data name="altitude"><value>40</value></Data></ExtendedData>
<Folder><name>drawn in Google Earth</name>
<Placemark><name>Sortie area</name><Polygon><outerBoundaryIs><LinearRing><coordinates>
149.160,-35.368 149.176,-35.368 149.176,-35.356 149.160,-35.356 149.160,-35.368
</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>
<Placemark><name>Tower</name><description>role: no-fly</description><Polygon><outerBoundaryIs>
<LinearRing><coordinates>149.167,-35.363 149.169,-35.363 149.169,-35.361 149.167,-35.361
149.167,-35.363</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>
<Placemark><name>J1</name><ExtendedData><Data name="role"><value>threat</value></Data>
<Data name="radius_m"><value>400</value></Data><Data name="strength"><value>1.5</value></Data>
<Data name="stage_cost"><value>[[30, 30], [90, 10]]</value></Data></ExtendedData>
<Point><coordinates>149.166,-35.359</coordinates></Point></Placemark>
<Placemark><name>Jammer 2</name><ExtendedData><Data name="radius_m"><value>300</value></Data>
</ExtendedData><Point><coordinates>149.172,-35.365</coordinates></Point></Placemark>
<Placemark><name>Home</name><Point><coordinates>149.162,-35.366</coordinates></Point></Placemark>
<Placemark><name>Goal</name><Point><coordinates>149.174,-35.357</coordinates></Point></Placemark>
<Placemark><name>empty, skipped</name></Placemark>
</Folder></Document></kml>"""


def test_kml_roles_from_extended_data_names_and_descriptions(tmp_path):
    src = tmp_path / "area.kml"
    src.write_text(KML)
    w = pw.load_area(src)
    assert w.name == "kml-area" and w.altitude == 40
    assert [z["name"] for z in w.no_fly] == ["Tower"]
    assert [(t["name"], t["radius_m"], t["strength"]) for t in w.threats] == \
        [("J1", 400, 1.5), ("Jammer 2", 300, 1.0)]
    assert w.threats[0]["stage_cost"] == [[30, 30], [90, 10]]
    assert (w.start["name"], w.goal["name"]) == ("Home", "Goal")
    out = tmp_path / "r.json"
    assert main(["roadmap", "build", str(src), "-o", str(out), "--method", "grid"]) == 0
    assert json.loads(out.read_text())["world"]["no_fly"][0]["name"] == "Tower"


def test_self_intersecting_polygon(tmp_path, capsys):
    fc = _geojson()
    ring = _feature(fc, "Clubhouse")["geometry"]["coordinates"][0]
    ring[1], ring[2] = ring[2], ring[1]                                  # bow-tie
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Clubhouse'" in line and "invalid polygon: self-intersection at lat -35.36" in line


def test_open_polygon_ring(tmp_path, capsys):
    fc = _geojson()
    _feature(fc, "Residential")["geometry"]["coordinates"][0].pop()
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Residential'" in line and "open polygon ring" in line


def test_polygon_with_two_vertices(tmp_path, capsys):
    fc = _geojson()
    ring = _feature(fc, "Residential")["geometry"]["coordinates"][0]
    _feature(fc, "Residential")["geometry"]["coordinates"][0] = [ring[0], ring[1], ring[0]]
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Residential'" in line and "at least 3 distinct vertices, got 2" in line


def test_start_inside_a_no_fly_zone(tmp_path, capsys):
    fc = _geojson()
    c = _feature(fc, "Water tank")["geometry"]["coordinates"]
    _feature(fc, "Home")["geometry"]["coordinates"] = list(c)
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Home'" in line and "start lies inside no-fly zone 'Water tank'" in line


def test_goal_outside_the_area(tmp_path, capsys):
    fc = _geojson()
    _feature(fc, "Survey site")["geometry"]["coordinates"] = [149.20, -35.36]
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Survey site'" in line and "goal lies outside the area" in line


def test_negative_threat_radius(tmp_path, capsys):
    fc = _geojson()
    _feature(fc, "Jammer north")["properties"]["radius_m"] = -50
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Jammer north'" in line and "radius_m must be positive, got -50" in line


def test_coordinates_out_of_range(tmp_path, capsys):
    fc = _geojson()
    _feature(fc, "Spoofer east")["geometry"]["coordinates"] = [-35.36, 149.17]   # lat/lon swapped
    line = _fail(tmp_path, capsys, "a.geojson", fc)
    assert "'Spoofer east'" in line and "latitude 149.17 outside [-90, 90]" in line


def test_feature_without_role_and_unknown_role(tmp_path, capsys):
    fc = _geojson()
    del _feature(fc, "Jammer west")["properties"]["role"]
    assert "'Jammer west'" in _fail(tmp_path, capsys, "a.geojson", fc)
    fc = _geojson()
    _feature(fc, "Jammer west")["properties"]["role"] = "thret"
    (tmp_path / "a.geojson").unlink()
    line = _fail(tmp_path, capsys, "b.geojson", fc)
    assert "unknown role 'thret' (did you mean 'threat'?)" in line


def test_kml_without_usable_geometry(tmp_path, capsys):
    text = ('<kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark><name>x</name>'
            '</Placemark></Document></kml>')
    line = _fail(tmp_path, capsys, "a.kml", text)
    assert "no usable geometry" in line


def test_malformed_kml(tmp_path, capsys):
    assert "not a readable KML file" in _fail(tmp_path, capsys, "a.kml", "<kml><Placemark>")
    (tmp_path / "a.kml").unlink()
    bad = ('<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><name>x</name><Point>'
           '<coordinates>abc</coordinates></Point></Placemark></kml>')
    assert "Invalid coordinates" in _fail(tmp_path, capsys, "a.kml", bad)


@pytest.mark.parametrize("edit, words", [
    (lambda p: p.update(fileType="Mission"), "not a QGroundControl plan: fileType string 'Mission'"),
    (lambda p: p.update(version=2), "version: integer 2 is not supported (QGroundControl writes version 1)"),
    (lambda p: p["mission"].update(version=1), "mission.version"),
    (lambda p: p["geoFence"].update(version=1), "geoFence.version"),
    (lambda p: p["geoFence"]["polygons"][1].update(version=3), "geoFence.polygons[1].version"),
    (lambda p: p["rallyPoints"].update(version=1), "rallyPoints.version"),
    (lambda p: p["geoFence"]["circles"][0]["circle"].update(radius=-3), "circle.radius"),
    (lambda p: p["mission"]["items"][2]["params"].__setitem__(4, 95.0), "mission.items[2].params"),
])
def test_plan_of_another_type_or_version(tmp_path, capsys, edit, words):
    plan = json.loads(PLAN.read_text())
    edit(plan)
    line = _fail(tmp_path, capsys, "a.plan", plan, "--method", "grid")
    assert words in line


def test_start_and_goal_not_connected(tmp_path, capsys):
    fc = _geojson()
    wall = copy.deepcopy(_feature(fc, "Powerline corridor"))
    ring = wall["geometry"]["coordinates"][0]                     # stretch it across the area
    for k, lon in ((0, 149.150), (1, 149.185), (2, 149.185), (3, 149.150), (4, 149.150)):
        ring[k][0] = lon
    wall["properties"]["name"] = "Wall"
    fc["features"].append(wall)
    for method in ("grid", "visibility"):
        line = _fail(tmp_path, capsys, "a.geojson", fc, "--method", method)
        assert "'Home' and goal 'Survey site' are not connected" in line
        (tmp_path / "a.geojson").unlink()


def test_missing_start_second_area_and_bad_options(tmp_path, capsys):
    fc = _geojson()
    fc["features"] = [f for f in fc["features"] if f["properties"]["role"] != "start"]
    assert "no start point" in _fail(tmp_path, capsys, "a.geojson", fc)
    (tmp_path / "a.geojson").unlink()
    fc = _geojson()
    fc["features"].append(copy.deepcopy(fc["features"][0]))
    assert "a second area polygon" in _fail(tmp_path, capsys, "a.geojson", fc)
    (tmp_path / "a.geojson").unlink()
    line = _fail(tmp_path, capsys, "a.geojson", _geojson(), "--stage-length", "-5")
    assert "--stage-length: must be positive" in line
    (tmp_path / "a.geojson").unlink()
    line = _fail(tmp_path, capsys, "a.geojson", _geojson(), "--base-stage-cost", "30,30;5,10")
    assert "--base-stage-cost" in line and "attack column" in line


def test_load_area_errors_are_roadmap_errors_naming_the_file(tmp_path):
    with pytest.raises(RoadmapError, match="file not found"):
        pw.load_area(tmp_path / "none.geojson")
    (tmp_path / "x.shp").write_text("")
    with pytest.raises(RoadmapError, match=r"unknown file type '\.shp'"):
        pw.load_area(tmp_path / "x.shp")


def test_bad_kml_coordinates_one_line_on_a_real_stderr(tmp_path):
    import subprocess
    import sys

    src = tmp_path / "a.kml"
    src.write_text('<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><name>x</name><Point>'
                   '<coordinates>abc</coordinates></Point></Placemark></kml>')
    r = subprocess.run([sys.executable, "-m", "mission.cli", "roadmap", "build", str(src), "-o",
                        str(tmp_path / "o.json")], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o.json").exists()
