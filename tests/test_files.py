"""mission.link.files / mission.link.plan_file: QGC .plan and QGC WPL 110, checked against mavsdk's importers,
pymavlink's MAVWPLoader and hand-built plans in QGroundControl's format (tests/data/plans/).

The numbers asserted for AltitudeMode are QGroundControl's (QGroundControlQmlGlobal.h, enum AltMode:
0 Mixed, 1 Relative, 2 Absolute, 3 CalcAboveTerrain, 4 TerrainFrame, 5 None), the fence/rally items
those of its GeoFenceManager / RallyPointManager (MAV_CMD 5000..5004, 5100; mission_type 1 / 2).
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import warnings
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mission.link.plan_file as pf
import mission.link.mission_transfer_mavsdk as tm
from mission.link.files import (FenceCircle, FencePolygon, GeoFence, PlanWarning, RallyPoint, fence_items, load_plan,
                           rally_items, read_plan, read_plan_home, read_wpl, write_plan, write_wpl)
from mission.link.items import MissionItem, build_mission, is_nav_command
from mission.link.connection import mavlink  # noqa: F401  (sets MAVLINK20 before mavwp is imported)
from mission.link.mission_transfer import compare_items
from planner.errors import MissionError
from planner.roadmap import load_roadmap

try:
    from lossproxy import free_udp_port
except ImportError:  # pragma: no cover - tests run as a package
    from tests.lossproxy import free_udp_port

from pymavlink import mavutil, mavwp  # noqa: E402

PLANS = Path(__file__).parent / "data" / "plans"


@pytest.fixture(scope="module")
def roadmap():
    return load_roadmap("missions/simple.json")


@pytest.fixture(scope="module")
def ardu(roadmap):
    return build_mission(roadmap, [0, 1, 2], bake=[[True, False, True], [False, False, True]])


@pytest.fixture(scope="module")
def px4(roadmap):
    return build_mission(roadmap, [0, 2], home_item=False, autopilot=12, end="rtl")


@pytest.fixture(scope="module")
def px4_baked(roadmap):
    return build_mission(roadmap, [0, 2], home_item=False, autopilot=12, bake=[[True, False, True, False, False, True]])


@pytest.fixture(scope="module")
def mavsdk_gcs():
    """A mavsdk ground station connected to mavsdk's autopilot server: its importers need a System."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    tm.quiet_mavsdk()
    port = free_udp_port()
    server = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    server.add_any_connection(f"udpin://127.0.0.1:{port}")
    gcs = tm.open_mavsdk(f"udpout:127.0.0.1:{port}", timeout=5)
    yield gcs
    gcs.close()
    server.destroy()


def _import_data(gcs, kind: str, path):
    fn = gcs.mission.import_qgroundcontrol_mission if kind == "plan" else gcs.mission.import_mission_planner_mission
    return asyncio.run(fn(str(path)))


def _import(gcs, kind: str, path):
    return tm._from_mavsdk(_import_data(gcs, kind, path).mission_items)


def _key(it: MissionItem) -> tuple:
    """Everything but seq/current, NaN made comparable."""
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                 for v in (it.frame, it.command, it.autocontinue, *it.params, it.x, it.y, it.z, it.mission_type))


def _wpl_meaning(expected: MissionItem, got: MissionItem, ardupilot: bool) -> list[str]:
    """Differences in meaning: a NaN param of a NAV item may read back 0 on ArduPilot only."""
    out = []
    for k, (e, g) in enumerate(zip(expected.params, got.params), start=1):
        if math.isnan(e):
            ok = (g == 0.0) if (ardupilot and is_nav_command(expected.command)) else math.isnan(g)
        else:
            ok = e == g
        if not ok:
            out.append(f"item {expected.seq} param{k}: {e!r} -> {g!r}")
    fields = lambda it: (it.command, it.x, it.y, it.autocontinue)  # noqa: E731
    if fields(expected) != fields(got):
        out.append(f"item {expected.seq}: {expected} -> {got}")
    if not (expected.z == got.z or (math.isnan(expected.z) and math.isnan(got.z))):
        out.append(f"item {expected.seq} z: {expected.z!r} -> {got.z!r}")
    return out


# ---- .plan: what we write ----------------------------------------------------------------------
def test_plan_round_trip_and_structure(tmp_path, ardu):
    path = tmp_path / "m.plan"
    write_plan(ardu, path)
    data = json.loads(path.read_text())
    assert data["fileType"] == "Plan" and data["version"] == 1 and data["mission"]["version"] == 2
    items = data["mission"]["items"]
    assert len(items) == len(ardu.items) - 1                          # home is plannedHomePosition
    assert data["mission"]["plannedHomePosition"] == pytest.approx(list(ardu.home))
    assert all(it["type"] == "SimpleItem" for it in items)
    takeoff = items[0]
    assert takeoff["command"] == 22 and takeoff["frame"] == 3 and takeoff["params"][3] is None  # NaN yaw
    assert takeoff["AMSLAltAboveTerrain"] is None and takeoff["Altitude"] == 50 and takeoff["AltitudeMode"] == 1
    assert data["mission"]["globalPlanAltitudeMode"] == 1             # all relative: QGC's Relative (1)
    assert takeoff["params"][4] == pytest.approx(ardu.items[1].x / 1e7, abs=1e-9)
    relay = items[1]
    assert relay["command"] == 181 and relay["frame"] == 2 and relay["params"][:2] == [0, 1]
    assert "AltitudeMode" not in relay
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    assert data["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert data["rallyPoints"] == {"points": [], "version": 2}
    back = read_plan(path, home_item=True)
    assert compare_items(ardu.items, back) == []
    assert [(b.x, b.y) for b in back] == [(a.x, a.y) for a in ardu.items]   # exact to 1e-7 deg
    assert read_plan_home(path) == pytest.approx(ardu.home)
    assert compare_items(ardu.items[1:], read_plan(path)) == []


def _pos(seq, frame, z, command=16):
    return MissionItem(seq, frame, command, 0, 1, 0.0, 0.0, 0.0, math.nan, 473977419 + seq, 85455938, z)


@pytest.mark.parametrize("frames, modes, plan_mode", [
    ((6, 6, 6), [1, 1, 1], 1),          # MAV_FRAME_GLOBAL_RELATIVE_ALT -> AltitudeModeRelative
    ((5, 5, 5), [2, 2, 2], 2),          # MAV_FRAME_GLOBAL -> AltitudeModeAbsolute
    ((11, 11, 11), [4, 4, 4], 4),       # MAV_FRAME_GLOBAL_TERRAIN_ALT -> AltitudeModeTerrainFrame (not 3)
    ((10, 3, 0), [4, 1, 2], 0),         # float frames too; different modes -> AltitudeModeMixed
    ((6, 11, 11), [1, 4, 4], 4),        # a relative takeoff does not make a terrain plan mixed
])
def test_altitude_modes_are_qgcs_numbers(tmp_path, frames, modes, plan_mode):
    items = [_pos(i, f, 30.0 + i, command=22 if i == 0 else 16) for i, f in enumerate(frames)]
    write_plan(items, tmp_path / "m.plan", home=(47.39, 8.54, 480.0))
    mission = json.loads((tmp_path / "m.plan").read_text())["mission"]
    assert [it["AltitudeMode"] for it in mission["items"]] == modes
    assert [it["frame"] for it in mission["items"]] == [{6: 3, 5: 0, 11: 10}.get(f, f) for f in frames]
    assert mission["globalPlanAltitudeMode"] == plan_mode
    assert [it["Altitude"] for it in mission["items"]] == [30, 31, 32]


def test_qgc_altmode_constants():
    assert (pf.ALT_MIXED, pf.ALT_RELATIVE, pf.ALT_ABSOLUTE, pf.ALT_CALC_ABOVE_TERRAIN, pf.ALT_TERRAIN_FRAME,
            pf.ALT_NONE) == (0, 1, 2, 3, 4, 5)
    assert (pf.MISSION_TYPE_FENCE, pf.MISSION_TYPE_RALLY) == (1, 2)


def test_mavsdk_imports_our_plan(tmp_path, ardu, mavsdk_gcs):
    path = tmp_path / "m.plan"
    write_plan(ardu, path)
    got = _import(mavsdk_gcs, "plan", path)
    assert [g.command for g in got] == [a.command for a in ardu.items[1:]]
    assert [(g.x, g.y) for g in got] == [(a.x, a.y) for a in ardu.items[1:]]
    assert compare_items(ardu.items[1:], got) == []


def test_mavsdk_reads_our_fence_and_rally_as_we_convert_them(tmp_path, mavsdk_gcs):
    plan = load_plan(PLANS / "fence_rally_mixed.plan")
    path = tmp_path / "f.plan"
    write_plan(plan, path)
    data = _import_data(mavsdk_gcs, "plan", path)
    fence = tm._from_mavsdk(data.geofence_items)
    ours = [it for it in fence_items(plan.geofence) if it.command != 5000]   # mavsdk drops breachReturn
    assert [(f.command, f.frame, f.x, f.y, f.mission_type) for f in fence] == \
        [(o.command, o.frame, o.x, o.y, o.mission_type) for o in ours]
    assert [f.param1 for f in fence] == pytest.approx([o.param1 for o in ours])
    rally = tm._from_mavsdk(data.rally_items)
    assert [(r.command, r.frame, r.x, r.y, r.z, r.mission_type) for r in rally] == \
        [(o.command, o.frame, o.x, o.y, o.z, o.mission_type) for o in rally_items(plan.rally_points)]


# ---- .plan: what QGroundControl writes ---------------------------------------------------------
def test_we_read_a_plan_as_qgc_writes_it(tmp_path):
    plan = {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "cruiseSpeed": 15, "firmwareType": 12, "globalPlanAltitudeMode": 1, "hoverSpeed": 5,
            "plannedHomePosition": [47.3977419, 8.5455938, 487.9], "vehicleType": 2, "version": 2,
            "items": [
                {"AMSLAltAboveTerrain": None, "Altitude": 50, "AltitudeMode": 1, "autoContinue": True,
                 "command": 22, "doJumpId": 1, "frame": 3, "params": [15, 0, 0, None, 47.3977419, 8.5455938, 50],
                 "type": "SimpleItem"},
                {"AMSLAltAboveTerrain": None, "Altitude": 50, "AltitudeMode": 1, "autoContinue": True,
                 "command": 16, "doJumpId": 2, "frame": 3, "params": [0, 0, 0, None, 47.3985, 8.5461, 50],
                 "type": "SimpleItem"},
                {"autoContinue": True, "command": 187, "doJumpId": 3, "frame": 2,
                 "params": [1, None, None, None, 0, 0, 0], "type": "SimpleItem"},
                {"autoContinue": True, "command": 20, "doJumpId": 4, "frame": 2,
                 "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem"},
            ],
        },
    }
    path = tmp_path / "qgc.plan"
    path.write_text(json.dumps(plan))
    items = read_plan(path)
    assert [(it.command, it.frame) for it in items] == [(22, 6), (16, 6), (187, 2), (20, 2)]
    assert (items[1].x, items[1].y) == (473985000, 85461000) and items[1].z == 50
    assert items[0].param1 == 15 and math.isnan(items[0].param4)
    assert items[2].param1 == 1 and math.isnan(items[2].param2)
    home = read_plan(path, home_item=True)
    assert (home[0].x, home[0].y, home[0].z, home[0].frame) == (473977419, 85455938, 487.9, 5)
    assert [it.seq for it in home] == [0, 1, 2, 3, 4]


def test_fence_and_rally_are_read():
    plan = load_plan(PLANS / "fence_rally_mixed.plan")
    fence = plan.geofence
    assert [p.inclusion for p in fence.polygons] == [True, False]
    assert fence.polygons[0].vertices[0] == (47.39807773798406, 8.543834631785785)
    assert [len(p.vertices) for p in fence.polygons] == [4, 3]
    assert fence.circles == (FenceCircle((47.39756763610029, 8.544649762407738), 319.85, True),
                             FenceCircle((47.3988213, 8.5481204), 45.0, False))
    assert fence.breach_return == (47.3979301, 8.5457612, 25.0)
    assert plan.rally_points == (RallyPoint(47.3982101, 8.5450002, 20.0), RallyPoint(47.3970033, 8.5466008, 35.5))
    assert [(it.command, it.frame, it.z) for it in plan.items] == \
        [(22, 6, 30.0), (16, 5, 520.5), (16, 11, 40.0), (178, 2, 0.0), (20, 2, 0.0)]
    assert plan.items[2].param1 == 2 and plan.warnings == ()
    assert (plan.firmware_type, plan.vehicle_type, plan.global_altitude_mode) == (3, 2, 0)


def test_rewrite_keeps_fence_rally_and_every_item(tmp_path):
    src = PLANS / "fence_rally_mixed.plan"
    original = json.loads(src.read_text())
    plan = load_plan(src)
    out = tmp_path / "again.plan"
    write_plan(plan, out)
    written = json.loads(out.read_text())
    assert written["geoFence"] == original["geoFence"]                 # written back unchanged
    assert written["rallyPoints"] == original["rallyPoints"]
    assert written["mission"]["items"] == original["mission"]["items"]  # incl. AltitudeMode 1, 2, 4
    assert written["mission"]["globalPlanAltitudeMode"] == 0           # Mixed, as in the QGC file
    assert written["mission"]["plannedHomePosition"] == original["mission"]["plannedHomePosition"]
    again = load_plan(out)
    assert (again.geofence, again.rally_points) == (plan.geofence, plan.rally_points)
    assert [_key(a) for a in again.items] == [_key(b) for b in plan.items]


def test_calc_above_terrain_is_flown_at_its_amsl_altitude_with_a_warning(tmp_path):
    path = PLANS / "calc_above_terrain.plan"
    plan = load_plan(path)
    wp = plan.items[1]
    assert (wp.frame, wp.z) == (5, 2140.25)                    # MAV_FRAME_GLOBAL, AMSL = terrain + 40 m
    assert plan.altitudes[1] == pf.ItemAltitude(3, 40.0, 2140.25)
    assert len(plan.warnings) == 2 and all("AltitudeMode 3" in w and "terrain" in w for w in plan.warnings)
    assert "mission.items[1]" in plan.warnings[0] and "2140.25 m AMSL" in plan.warnings[0]
    with pytest.warns(PlanWarning, match=r"calculated above terrain"):
        read_plan(path)
    out = tmp_path / "again.plan"
    write_plan(plan, out)
    items = json.loads(out.read_text())["mission"]["items"]
    got = [(i["AltitudeMode"], i["Altitude"], i["AMSLAltAboveTerrain"], i["frame"], i["params"][6]) for i in items]
    assert got == [(1, 30, None, 3, 30), (3, 40, 2140.25, 0, 2140.25), (3, 40, 2187, 0, 2187)]
    assert json.loads(out.read_text())["mission"]["globalPlanAltitudeMode"] == 3   # takeoff stays relative
    moved = replace(plan, items=(*plan.items[:2], replace(plan.items[2], z=2200.0)))
    write_plan(moved, out)                    # no longer at the computed altitude: plain absolute (2)
    assert [i["AltitudeMode"] for i in json.loads(out.read_text())["mission"]["items"]] == [1, 3, 2]


def test_calc_above_terrain_without_any_amsl_altitude_is_refused():
    with pytest.raises(MissionError) as info:
        load_plan(PLANS / "calc_above_terrain_no_terrain.plan")
    msg = str(info.value)
    assert "calc_above_terrain_no_terrain.plan: mission.items[0]" in msg and "no AMSL altitude" in msg
    assert "\n" not in msg


def test_old_item_formats_load_as_qgc_converts_them():
    plan = load_plan(PLANS / "old_item_formats.plan")
    nan = math.nan
    expected = [  # V1 (param1..4 + coordinate), V2 (4 params + coordinate) x2, V3
        (6, 22, 1, (15.0, 0.0, 0.0, 0.0), 473977419, 85455938, 50.0),
        (6, 16, 1, (1.5, 2.0, 0.0, nan), 473985099, 85451002, 60.0),
        (5, 16, 0, (0.0, 0.0, 0.0, 90.0), 473990012, 85440051, 512.5),
        (6, 21, 1, (0.0, 0.0, 0.0, nan), 473977419, 85455938, 0.0),
    ]
    got = [(it.frame, it.command, it.autocontinue, it.params, it.x, it.y, it.z) for it in plan.items]
    assert [str(g) for g in got] == [str(e) for e in expected]
    assert [it.seq for it in plan.items] == [0, 1, 2, 3] and plan.warnings == ()


def test_old_fence_and_rally_sections_are_ignored_with_a_warning():
    plan = load_plan(PLANS / "old_fence_rally_sections.plan")
    assert plan.geofence == GeoFence() and plan.rally_points == ()
    assert [w.split(": ")[1] for w in plan.warnings] == ["geoFence", "rallyPoints"]
    assert all("version 1 is not read" in w for w in plan.warnings)
    assert len(plan.items) == 1


def test_fence_and_rally_items_as_qgc_sends_them():
    plan = load_plan(PLANS / "fence_rally_mixed.plan")
    items = fence_items(plan.geofence)
    assert [it.command for it in items] == [5001] * 4 + [5002] * 3 + [5003, 5004, 5000]
    assert [it.param1 for it in items] == [4.0] * 4 + [3.0] * 3 + [319.85, 45.0, 0.0]
    assert [it.seq for it in items] == list(range(10)) and {it.mission_type for it in items} == {1}
    assert {it.frame for it in items[:-1]} == {0} and items[-1].frame == 3 and items[-1].z == 25.0
    assert (items[4].x, items[4].y) == (473981000, 85462000)
    assert {(it.autocontinue, it.current) for it in items} == {(0, 0)}
    rally = rally_items(plan.rally_points)
    assert [(r.command, r.frame, r.mission_type, r.x, r.y, r.z) for r in rally] == \
        [(5100, 3, 2, 473982101, 85450002, 20.0), (5100, 3, 2, 473970033, 85466008, 35.5)]
    assert fence_items(GeoFence()) == [] and rally_items(()) == []


# ---- one-line errors -----------------------------------------------------------------------------
def test_file_errors_are_one_line_and_name_the_place(tmp_path):
    bad = tmp_path / "bad.plan"
    bad.write_text('{"fileType": "Plan",\n "mission": {"items": [}')
    with pytest.raises(MissionError, match=r"bad.plan: malformed JSON at line 2 column \d+"):
        read_plan(bad)
    survey = tmp_path / "survey.plan"
    survey.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0, 0, 0, 1, 2, 3]},
        {"type": "ComplexItem", "complexItemType": "survey"}]}}))
    with pytest.raises(MissionError, match=r"survey.plan: mission.items\[1\]: type 'ComplexItem' is not supported"):
        read_plan(survey)
    short = tmp_path / "short.plan"
    short.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0, 0]}]}}))
    with pytest.raises(MissionError, match=r"mission.items\[0\].params: expected 7 values"):
        read_plan(short)
    with pytest.raises(MissionError, match=r"fileType: not a QGroundControl plan"):
        bad.write_text('{"fileType": "Mission"}')
        read_plan(bad)
    wpl = tmp_path / "x.waypoints"
    wpl.write_text("QGC WPL 100\n")
    with pytest.raises(MissionError, match=r"x.waypoints: line 1: expected header 'QGC WPL 110', got 'QGC WPL 100'"):
        read_wpl(wpl)
    wpl.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\n")
    with pytest.raises(MissionError, match=r"line 2: expected 12 tab-separated values, got 6"):
        read_wpl(wpl)
    with pytest.raises(MissionError, match=r"missing.plan: cannot read"):
        read_plan(tmp_path / "missing.plan")
    with pytest.raises(MissionError) as ei:
        read_wpl(tmp_path / "missing.waypoints")
    assert "\n" not in str(ei.value)


def _set(path: str, value):
    def edit(d):
        *keys, last = path.split("/")
        node = d
        for k in keys:
            node = node[int(k)] if k.isdigit() else node[k]
        if value is KeyError:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return edit


@pytest.mark.parametrize("edit, where, what", [
    (_set("geoFence/polygons/0/polygon/1", [47.39]), r"geoFence.polygons\[0\].polygon\[1\]", r"expected \[lat, lon\]"),
    (_set("geoFence/polygons/1/inclusion", "yes"), r"geoFence.polygons\[1\].inclusion", "expected true/false"),
    (_set("geoFence/polygons/0/version", 2), r"geoFence.polygons\[0\].version", "not supported"),
    (_set("geoFence/circles/1/circle/radius", KeyError), r"geoFence.circles\[1\].circle", "missing 'radius'"),
    (_set("geoFence/circles/0/circle/center", [47.3, "8.5"]), r"circles\[0\].circle.center\[1\]", "expected a number"),
    (_set("geoFence/version", 3), "geoFence.version", "3 is not supported"),
    (_set("geoFence/polygons", KeyError), "geoFence", "missing 'polygons'"),
    (_set("rallyPoints/points/1", [47.39, 8.54]), r"rallyPoints.points\[1\]", r"expected \[lat, lon, alt\]"),
    (_set("rallyPoints/version", 5), "rallyPoints.version", "5 is not supported"),
    (_set("mission/items/1/AltitudeMode", 7), r"mission.items\[1\].AltitudeMode", "expected 0..5"),
    (_set("mission/items/2/Altitude", KeyError), r"mission.items\[2\]", "missing 'Altitude'"),
    (_set("mission/items/0/params", [0, 0, 0, 0]), r"mission.items\[0\].params", "expected 7 values"),
    (_set("mission/items/0/coordinate", [47.3, 8.5]), r"mission.items\[0\].coordinate", r"expected \[lat, lon, alt\]"),
    (_set("mission/plannedHomePosition", [47.3]), "mission.plannedHomePosition", "expected"),
])
def test_bad_fence_rally_and_items_are_one_line_errors(tmp_path, edit, where, what):
    data = json.loads((PLANS / "fence_rally_mixed.plan").read_text())
    edit(data)
    path = tmp_path / "edited.plan"
    path.write_text(json.dumps(data))
    with pytest.raises(MissionError) as info:
        load_plan(path, home_item=True)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    assert re.search(where, msg) and re.search(what, msg), msg


def test_old_item_format_missing_params_is_a_clear_error(tmp_path):
    data = json.loads((PLANS / "old_item_formats.plan").read_text())
    del data["mission"]["items"][0]["param3"]
    path = tmp_path / "v1.plan"
    path.write_text(json.dumps(data))
    with pytest.raises(MissionError, match=r"mission.items\[0\]: missing 'params' \(or, in the old format, 'param3'\)"):
        load_plan(path)


# ---- WPL ---------------------------------------------------------------------------------------
_DOTNET_DOUBLE = re.compile(r"-?\d+(\.\d+)?([eE][-+]?\d+)?|NaN")   # what double.Parse(en-US) accepts here


def _columns(text: str) -> list[list[str]]:
    return [line.split("\t") for line in text.splitlines()[1:]]


def test_wpl_has_no_nan_and_keeps_the_meaning_for_ardupilot(tmp_path, ardu):
    path = tmp_path / "m.waypoints"
    write_wpl(ardu, path)
    text = path.read_text()
    assert "nan" not in text.lower()                     # relay DO items have no NaN: nothing to keep
    nan_params = [(it.seq, k) for it in ardu.items for k, v in enumerate(it.params) if math.isnan(v)]
    assert nan_params and all(is_nav_command(ardu.items[s].command) for s, _ in nan_params)
    cols = _columns(text)
    assert all(cols[s][4 + k] == "0.000000" for s, k in nan_params)   # Mission Planner's unset value
    assert all(_DOTNET_DOUBLE.fullmatch(c) for row in cols for c in row[4:11])
    back = read_wpl(path)
    assert [d for e, g in zip(ardu.items, back) for d in _wpl_meaning(e, g, ardupilot=True)] == []


def test_wpl_for_px4_keeps_nan_as_mission_planner_spells_it(tmp_path, px4_baked):
    path = tmp_path / "p.waypoints"
    write_wpl(px4_baked, path)
    text = path.read_text()
    assert "nan" not in text                             # the spelling Mission Planner rejects
    cols = _columns(text)
    assert all(_DOTNET_DOUBLE.fullmatch(c) for row in cols for c in row[4:11])
    actuator_rows = [row for row in cols if row[3] == "187"]
    assert actuator_rows and all(row[5:8] == ["NaN"] * 3 for row in actuator_rows)   # actuators 2-4 unchanged
    back = read_wpl(path, home_item=False)
    assert [d for e, g in zip(px4_baked.items, back) for d in _wpl_meaning(e, g, ardupilot=False)] == []
    write_wpl(px4_baked, path, autopilot=3)              # forced ArduPilot: NAV NaN -> 0, DO NaN kept
    back = read_wpl(path, home_item=False)
    assert [d for e, g in zip(px4_baked.items, back) for d in _wpl_meaning(e, g, ardupilot=True)] == []
    assert any(math.isnan(v) for it in back if it.command == 187 for v in it.params)


def test_we_still_read_wpl_with_lowercase_nan(tmp_path):
    path = tmp_path / "old.waypoints"
    path.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3977419\t8.5455938\t487.9\t1\n"
                    "1\t0\t3\t22\t0\t0\t0\tnan\t47.3977419\t8.5455938\t30\t1\n"
                    "2\t0\t2\t187\t1\tnan\tNaN\tnan\t0\t0\t0\t1\n")
    items = read_wpl(path)
    assert math.isnan(items[1].param4) and items[1].z == 30.0
    assert items[2].param1 == 1 and all(math.isnan(v) for v in items[2].params[1:])


def test_mavsdk_imports_our_wpl(tmp_path, ardu, px4, mavsdk_gcs):
    path = tmp_path / "m.waypoints"
    write_wpl(ardu, path)
    got = _import(mavsdk_gcs, "wpl", path)
    assert [d for e, g in zip(ardu.items, got) for d in _wpl_meaning(e, g, ardupilot=True)] == []
    assert len(got) == len(ardu.items)
    # a PX4 mission gets a home line 0 written from Mission.home
    write_wpl(px4, path)
    got = _import(mavsdk_gcs, "wpl", path)
    assert len(got) == len(px4.items) + 1
    assert (got[0].x, got[0].y) == (round(px4.home[0] * 1e7), round(px4.home[1] * 1e7))
    assert compare_items(px4.items, got[1:]) == []                     # NaN read back as NaN


def test_mavwploader_reads_our_wpl(tmp_path, ardu):
    path = tmp_path / "m.waypoints"
    write_wpl(ardu, path)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(ardu.items)
    for it in ardu.items:
        w = loader.wp(it.seq)
        assert w.command == it.command and w.seq == it.seq
        assert w.frame == {6: 3, 5: 0}.get(it.frame, it.frame)
        if it.frame != 2:
            assert w.x == pytest.approx(it.x / 1e7, abs=1e-6) and w.y == pytest.approx(it.y / 1e7, abs=1e-6)
        assert w.z == pytest.approx(it.z, abs=1e-6)
        assert w.param4 == (0.0 if math.isnan(it.param4) else it.param4)   # NAV yaw NaN -> 0 for ArduPilot


def test_we_read_what_mavwploader_writes(tmp_path):
    loader = mavwp.MAVWPLoader()
    rows = [(0, 0, 16, 0, -35.3632621, 149.1652373, 584.0), (1, 3, 22, 0, -35.3632621, 149.1652373, 30.0),
            (2, 3, 16, 2.5, -35.3612345, 149.1665432, 40.0), (3, 2, 183, 9, 0, 0, 0), (4, 3, 20, 0, 0, 0, 0)]
    for seq, frame, cmd, p1, lat, lon, alt in rows:
        loader.add(mavutil.mavlink.MAVLink_mission_item_message(1, 1, seq, frame, cmd, int(seq == 0), 1, p1,
                                                                1900.0 if cmd == 183 else 0.0, 0, 0, lat, lon,
                                                                alt, 0))
    path = tmp_path / "mp.waypoints"
    loader.save(str(path))
    items = read_wpl(path)
    assert [it.command for it in items] == [16, 22, 16, 183, 20]
    assert [it.frame for it in items] == [5, 6, 6, 2, 6]          # read back as _INT frames
    assert items[2].lat == pytest.approx(-35.3612345, abs=1.1e-6)  # MAVWPLoader writes 6 decimals
    assert items[2].param1 == 2.5 and items[3].param1 == 9 and items[3].param2 == 1900
    assert items[0].current == 1 and items[0].z == 584.0
    px4 = read_wpl(path, home_item=False)
    assert [it.seq for it in px4] == [0, 1, 2, 3] and px4[0].command == 22 and px4[0].current == 1


# ---- properties --------------------------------------------------------------------------------
_lat = st.floats(-89.9, 89.9, allow_nan=False)
_lon = st.floats(-179.9, 179.9, allow_nan=False)
_param = st.one_of(st.just(math.nan), st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False))
_fences = st.builds(
    GeoFence,
    st.lists(st.builds(FencePolygon, st.lists(st.tuples(_lat, _lon), min_size=3, max_size=6).map(tuple),
                       st.booleans()), max_size=3).map(tuple),
    st.lists(st.builds(FenceCircle, st.tuples(_lat, _lon), st.floats(1, 1e5), st.booleans()), max_size=3).map(tuple),
    st.one_of(st.none(), st.tuples(_lat, _lon, st.floats(-100, 1000))))
_rally = st.lists(st.builds(RallyPoint, _lat, _lon, st.floats(-100, 1000)), max_size=4).map(tuple)


@st.composite
def _items(draw, min_size=1):
    out = []
    for seq in range(draw(st.integers(min_size, 8))):
        command = draw(st.sampled_from([16, 17, 21, 22, 178, 181, 183, 187]))
        nav = is_nav_command(command)
        frame = draw(st.sampled_from([5, 6, 11])) if nav else 2
        x, y = (round(draw(_lat) * 1e7), round(draw(_lon) * 1e7)) if nav else (0, 0)
        p = [draw(_param) for _ in range(4)]
        z = draw(st.floats(-500, 5000)) if nav else 0.0
        out.append(MissionItem(seq, frame, command, int(seq == 0), draw(st.integers(0, 1)), *p, x, y, z))
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=_items(), fence=_fences, rally=_rally)
def test_plan_round_trip_property(tmp_path, items, fence, rally):
    path = tmp_path / "p.plan"
    write_plan(items, path, home=(1.0, 2.0, 3.0), geofence=fence, rally_points=rally)
    plan = load_plan(path)
    assert plan.geofence == fence and plan.rally_points == rally
    assert [_key(a) for a in plan.items] == [_key(b) for b in items]
    with warnings.catch_warnings():
        warnings.simplefilter("error")                   # nothing to warn about in what we write
        read_plan(path)
    assert fence_items(plan.geofence) == fence_items(fence)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=_items(), ardupilot=st.booleans())
def test_wpl_round_trip_property(tmp_path, items, ardupilot):
    path = tmp_path / "p.waypoints"
    items[0] = replace(items[0], frame=5, command=16)    # home
    write_wpl(items, path, home_item=True, autopilot=3 if ardupilot else 12)
    text = path.read_text()
    assert "nan" not in text
    assert all(_DOTNET_DOUBLE.fullmatch(c) for row in _columns(text) for c in row[4:11])
    back = read_wpl(path)
    assert [d for e, g in zip(items, back) for d in _wpl_meaning(e, g, ardupilot)] == []
    assert [b.frame for b in back] == [it.frame for it in items]
