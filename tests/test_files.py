"""mission.files: QGC .plan and QGC WPL 110, checked against mavsdk's importers and pymavlink's MAVWPLoader."""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from mission import transfer_mavsdk as tm
from mission.files import read_plan, read_plan_home, read_wpl, write_plan, write_wpl
from mission.items import build_mission
from mission.link import mavlink  # noqa: F401  (sets MAVLINK20 before mavwp is imported)
from mission.transfer import compare_items
from planner.errors import MissionError
from planner.roadmap import load_roadmap

try:
    from lossproxy import free_udp_port
except ImportError:  # pragma: no cover - tests run as a package
    from tests.lossproxy import free_udp_port

from pymavlink import mavutil, mavwp  # noqa: E402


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


def _import(gcs, kind: str, path):
    fn = gcs.mission.import_qgroundcontrol_mission if kind == "plan" else gcs.mission.import_mission_planner_mission
    data = asyncio.run(fn(str(path)))
    return tm._from_mavsdk(data.mission_items)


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
    assert takeoff["params"][4] == pytest.approx(ardu.items[1].x / 1e7, abs=1e-9)
    relay = items[1]
    assert relay["command"] == 181 and relay["frame"] == 2 and relay["params"][:2] == [0, 1]
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    back = read_plan(path, home_item=True)
    assert compare_items(ardu.items, back) == []
    assert [(b.x, b.y) for b in back] == [(a.x, a.y) for a in ardu.items]   # exact to 1e-7 deg
    assert read_plan_home(path) == pytest.approx(ardu.home)
    assert compare_items(ardu.items[1:], read_plan(path)) == []


def test_mavsdk_imports_our_plan(tmp_path, ardu, mavsdk_gcs):
    path = tmp_path / "m.plan"
    write_plan(ardu, path)
    got = _import(mavsdk_gcs, "plan", path)
    assert [g.command for g in got] == [a.command for a in ardu.items[1:]]
    assert [(g.x, g.y) for g in got] == [(a.x, a.y) for a in ardu.items[1:]]
    assert compare_items(ardu.items[1:], got) == []


def test_mavsdk_imports_our_wpl(tmp_path, ardu, px4, mavsdk_gcs):
    path = tmp_path / "m.waypoints"
    write_wpl(ardu, path)
    got = _import(mavsdk_gcs, "wpl", path)
    assert compare_items(ardu.items, got) == []
    assert [(g.x, g.y) for g in got] == [(a.x, a.y) for a in ardu.items]
    # a PX4 mission gets a home line 0 written from Mission.home
    write_wpl(px4, path)
    got = _import(mavsdk_gcs, "wpl", path)
    assert len(got) == len(px4.items) + 1
    assert (got[0].x, got[0].y) == (round(px4.home[0] * 1e7), round(px4.home[1] * 1e7))
    assert compare_items(px4.items, got[1:]) == []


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
        assert (math.isnan(w.param4) and math.isnan(it.param4)) or w.param4 == it.param4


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
