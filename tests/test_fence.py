"""Geofence and rally points of a roadmap's world: items, upload + verify by download against the
embedded ArduPilot / PX4 and mavsdk's MissionRawServer, the storage model, pre-arm refusal and a
breach in flight (mission.link.fence, mission.vehicle.fence, the sortie's FENCE_BREACH event)."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from types import SimpleNamespace

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import planner
from mission.cli.app import main
from mission.flight.fly import FlightOptions, Sortie
from mission.flight.session import open_vehicle_link
from mission.link.command import arm
from mission.link.connection import open_link
from mission.link.fence import (FENCE, RALLY, BreachWatch, stored_geo_form, upload_world, world_geofence,
                                world_items)
from mission.link.items import MissionItem
from mission.link.mission_transfer import compare_items, download, upload
from mission.link.plan_file import fence_items
from mission.link.results import MissionResult
from mission.vehicle.sim import Vehicle
from planner.errors import CommandError, TransferError

pytestmark = pytest.mark.timeout(60)

HOME = (-35.363262, 149.165237, 584.0)            # missions/simple.json's start S
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
WORLD = {"area": [[-35.3645, 149.1630], [-35.3645, 149.1690], [-35.3595, 149.1690], [-35.3595, 149.1630]],
         "no_fly": [{"name": "NFZ-1", "polygon": [[-35.3630, 149.1660], [-35.3630, 149.1665], [-35.3626, 149.1665]]},
                    {"name": "NFZ-2", "circle": {"lat": -35.3625, "lon": 149.1685, "radius_m": 30.0}}],
         "threats": [], "rally": [{"lat": -35.3631, "lon": 149.1651, "alt": 40.0}]}
#: an area that holds the start but not the goal: every path leaves it
SHORT_AREA = {"area": [[-35.3645, 149.1630], [-35.3645, 149.1690], [-35.3620, 149.1690], [-35.3620, 149.1630]],
              "no_fly": [], "threats": [], "rally": []}


def _roadmap(world):
    with open(os.path.join(os.path.dirname(__file__), "..", "missions", "simple.json")) as f:
        data = json.load(f)
    data["world"] = world
    return planner.roadmap_from_dict(data)


@pytest.fixture(params=["ardupilot", "px4"])
def linked(request):
    with Vehicle("udpin:127.0.0.1:0", autopilot=request.param, speedup=20, home=HOME, **FAST) as v:
        link = open_vehicle_link(v.connect_url, None, None, poke=True)
        yield SimpleNamespace(v=v, link=link, name=request.param)
        link.close()


def _mission(n=4):
    lat, lon = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    items = [MissionItem(0, 5, 16, 1, 1, 0, 0, 0, 0, lat, lon, 584.0),
             MissionItem(1, 6, 22, 0, 1, 0, 0, 0, 0, lat, lon, 30.0)]
    items += [MissionItem(i, 6, 16, 0, 1, 0, 0, 0, 0, lat + 300 * i, lon, 30.0) for i in range(2, n)]
    return items


# ------------------------------------------------------------------ items and the storage model
def test_world_items_are_qgroundcontrol_fence_and_rally_items():
    fence, rally = world_items(WORLD, HOME[:2], 50.0)
    assert fence == fence_items(world_geofence(WORLD))            # folded into plan_file's layout
    assert [i.command for i in fence] == [5001] * 4 + [5002] * 3 + [5004]
    assert {(i.frame, i.mission_type, i.autocontinue) for i in fence} == {(0, FENCE, 0)}
    assert [i.param1 for i in fence] == [4.0] * 4 + [3.0] * 3 + [30.0]
    assert (fence[4].x, fence[4].y) == (-353630000, 1491660000)
    assert [(r.command, r.frame, r.mission_type, r.z) for r in rally] == [(5100, 3, RALLY, 40.0)]
    _, default = world_items({**WORLD, "rally": []}, HOME[:2], 50.0)   # no rally: the start at altitude
    assert (default[0].lat, default[0].lon, default[0].z) == pytest.approx((HOME[0], HOME[1], 50.0))


@settings(max_examples=60, deadline=None)
@given(n=st.integers(3, 255), radius=st.floats(0.5, 5e4), alt=st.floats(-100, 500),
       ap=st.sampled_from([3, 12]), dx=st.integers(2, 10 ** 5))
def test_stored_form_verifies_and_a_changed_item_does_not(n, radius, alt, ap, dx):
    items = [MissionItem(0, 0, 5002, 0, 0, float(n), 0, 0, 0, -353630000, 1491660000, 0.0, FENCE),
             MissionItem(1, 0, 5004, 0, 0, radius, 0, 0, 0, -353625000, 1491685000, 0.0, FENCE),
             MissionItem(0, 3, 5100, 0, 0, 0, 0, 0, 0, -353631000, 1491651000, alt, RALLY)]
    got = [stored_geo_form(i, ap) for i in items]
    assert compare_items(items, got, autopilot=ap, skip_home=False) == []
    moved = [replace(got[0], x=got[0].x + dx)] + got[1:]
    assert "x/y" in compare_items(items, moved, autopilot=ap, skip_home=False)[0]
    if ap == 3:   # ArduPilot drops the fence altitude, keeps the rally one as int16 m (of the
        # float32 that MAVLink carries: 1.9999999999999858 arrives as 2.0)
        assert got[0].z == 0.0 and got[0].frame == 0 and got[2].z == float(int(np.float32(alt)))


# ------------------------------------------------------------------ upload + verify on the embedded vehicle
def test_fence_and_rally_round_trip_and_the_mission_stays(linked):
    v, link = linked.v, linked.link
    mission = _mission()
    upload(link, mission, progress=False)
    res = upload_world(link, WORLD, start=HOME[:2], altitude=50.0)
    assert res.fence.verified and res.rally.verified and (res.fence_items, res.rally_items) == (8, 1)
    assert res.enabled is (True if linked.name == "ardupilot" else None)
    fence, rally = world_items(WORLD, HOME[:2], 50.0)
    got = download(link, mission_type=FENCE)
    assert compare_items(fence, got, autopilot=link.autopilot, skip_home=False) == []
    assert {g.mission_type for g in got} == {FENCE} and v.geo.count(FENCE) == 8
    assert [(g.frame, g.z) for g in download(link, mission_type=RALLY)] == [(3 if linked.name == "ardupilot" else 6,
                                                                              40.0)]
    back = download(link)                                     # the mission is stored apart
    assert compare_items(mission, back, autopilot=link.autopilot) == [] and len(back) == len(mission)
    assert v.fence.active


def test_corrupted_read_back_fails_verify(linked):
    real = linked.v.geo.item
    linked.v.geo.item = lambda mt, seq: (replace(real(mt, seq), x=real(mt, seq).x + 500)
                                         if (mt, seq) == (FENCE, 2) else real(mt, seq))
    with pytest.raises(TransferError, match=r"geofence verify failed: item 2: x/y") as exc:
        upload_world(linked.link, WORLD, start=HOME[:2], altitude=50.0)
    assert exc.value.result == MissionResult.VERIFY_FAILED and exc.value.mission_type == FENCE


def test_a_refused_fence_loses_nothing_on_the_vehicle(linked):
    link, v = linked.link, linked.v
    mission = _mission()
    upload(link, mission, progress=False)
    upload_world(link, WORLD, start=HOME[:2], altitude=50.0)
    before = download(link, mission_type=FENCE)
    bad = [MissionItem(i, 0, 5001, 0, 0, 2.0, 0, 0, 0, -353640000 + 1000 * i, 1491640000 + 700 * (i % 2), 0.0)
           for i in range(2)]                                   # two vertices: not a polygon
    with pytest.raises(TransferError, match="geofence") as exc:
        upload(link, bad, mission_type=FENCE, progress=False)
    assert exc.value.result == MissionResult.ERROR
    if linked.name == "ardupilot":
        assert "Invalid vertex count (2)" in link.statustexts and "Fence validation failed" in link.statustexts
        with pytest.raises(TransferError) as exc2:              # a vertex count that is no uint8
            upload(link, [replace(b, param1=300.0) for b in bad], mission_type=FENCE, progress=False)
        assert exc2.value.result == MissionResult.INVALID_PARAM1
    assert compare_items(before, download(link, mission_type=FENCE), autopilot=link.autopilot, skip_home=False) == []
    assert compare_items(mission, download(link), autopilot=link.autopilot) == []
    assert v.geo.count(FENCE) == 8 and v.fence.active              # the old fence is still enforced


def test_round_trip_against_mavsdk_mission_raw_server():
    """mavsdk 4.1's autopilot side (MissionRawServer) takes mission types 1 and 2 and keeps them apart."""
    from test_transfer import _mavsdk_server

    ns = _mavsdk_server()
    link = open_link(f"udpout:127.0.0.1:{ns.port}", heartbeat_timeout=5)
    try:
        res = upload_world(link, WORLD, start=HOME[:2], altitude=50.0)
        assert res.fence.verified and res.rally.verified and res.enabled is None   # generic autopilot
        fence, rally = world_items(WORLD, HOME[:2], 50.0)
        for expected in (fence, rally):
            code, raw = ns.incoming.get(timeout=2)
            got = [MissionItem(r.seq, r.frame, r.command, r.current, r.autocontinue, r.param1, r.param2, r.param3,
                               r.param4, r.x, r.y, r.z, r.mission_type) for r in raw]
            assert code.name == "SUCCESS" and compare_items(expected, got, skip_home=False) == []
        assert [i.command for i in download(link, mission_type=FENCE)] == [i.command for i in fence]
        assert download(link) == []                             # the mission (type 0) untouched
    finally:
        link.close()
        ns.srv.destroy()
        ns.sdk.destroy()


# ------------------------------------------------------------------ pre-arm and breaches
def test_arming_refused_inside_an_exclusion_zone(linked):
    link, v = linked.link, linked.v
    world = {"area": None, "no_fly": [{"name": "home", "circle": {"lat": HOME[0], "lon": HOME[1], "radius_m": 20}}],
             "threats": [], "rally": []}
    if linked.name == "ardupilot":          # FENCE_ENABLE = 0 (Copter's default): stored, not enforced
        upload_world(link, world, start=HOME[:2], altitude=50.0, enable=False)
        assert not v.fence.active and v.fence.prearm_refusal() == ()
    upload_world(link, world, start=HOME[:2], altitude=50.0)
    text = "Arm: Vehicle breaching Polygon fence" if linked.name == "ardupilot" else \
        "Geofence: approaching or outside geofence"
    with pytest.raises(CommandError, match="refused|denied|FAILED|REJECTED"):
        arm(link, prearm_timeout=0.3, retry_interval=0.1)
    assert text in link.statustexts and not v.state().armed
    with link.subscribe({"SYS_STATUS"}) as sub:         # ArduPilot streams it only when asked
        link.send(link.mav.command_long_encode(link.target_system, link.target_component, 512, 0, 1, 0, 0, 0, 0, 0, 0))
        m = sub.get(2.0)
    if linked.name == "ardupilot":          # enabled, and unhealthy while breached
        assert m.onboard_control_sensors_enabled & 0x100000 and not m.onboard_control_sensors_health & 0x100000


def test_breach_watch_reports_each_new_breach_once():
    out = []
    w = BreachWatch(lambda: None, out.append)
    w.feed_status(0, 0, 0)
    w.feed_status(1, 1, 3)
    w.feed_status(1, 1, 3)                                     # still the same breach
    w.feed_text("Polygon fence breached")                      # ArduPilot's text of that breach
    w.feed_status(0, 1, 0)
    w.feed_status(1, 2, 3)
    w.feed_text("EKF3 IMU0 is using GPS")
    assert out == ["FENCE_STATUS breach_status 1, breach_count 1, breach_type boundary",
                   "FENCE_STATUS breach_status 1, breach_count 2, breach_type boundary"]
    w2 = BreachWatch(lambda: None, out.append)
    w2.feed_text("Geofence: approaching or outside geofence")
    assert out[-1] == "Geofence: approaching or outside geofence"


#: simple.json's goal is 332 m from home: ArduCopter's default 300 m circle fence would stop it
WIDE = dict(FAST, params={"FENCE_RADIUS": 1000})


def _fly(world, fence=None, **kw):
    opts = FlightOptions.from_kwargs(seed=1, speedup=60, vehicle_options=WIDE, **kw)
    return Sortie(_roadmap(world), opts, fence=fence).run()


def test_breach_in_flight_is_a_fence_breach_event_ardupilot():
    r = _fly(SHORT_AREA)
    breaches = [e for e in r.events if e.kind == "FENCE_BREACH"]
    assert len(breaches) == 1 and "breach_status 1" in breaches[0].text
    assert breaches[0].lat == pytest.approx(-35.3620, abs=2e-4)       # where it left the area
    assert r.upload["fence_items"] == 4 and r.upload["rally_items"] == 1
    kinds = [(e["kind"], e["text"]) for e in r.vehicle_log["event_log"]]
    assert ("MODE", "RTL") in kinds and not r.completed              # FENCE_ACTION 1: RTL, then lands


def test_breach_in_flight_px4_with_gf_action_rtl():
    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=60, home=HOME, **FAST) as v:
        v.param_server.set("GF_ACTION", 3)
        r = Sortie(_roadmap(SHORT_AREA), FlightOptions.from_kwargs(seed=1, connect=v.connect_url, timeout=20)).run()
        modes = [e.text for e in v.event_log if e.kind == "MODE"]
    assert [e.text for e in r.events if e.kind == "FENCE_BREACH"] == ["Geofence: approaching or outside geofence"]
    assert "RTL" in modes and not r.completed


def test_no_fence_skips_the_fence(tmp_path, capsys):
    path = tmp_path / "fenced.json"
    path.write_text(json.dumps(_roadmap(SHORT_AREA).to_dict()))
    with Vehicle("udpin:127.0.0.1:0", speedup=20, home=HOME, **WIDE) as v:
        assert main(["upload", str(path), "--seed", "1", "--connect", v.connect_url, "--json", "--no-fence"]) == 0
        skipped = json.loads(capsys.readouterr().out)
        assert v.geo.count(FENCE) == 0 and v.geo.count(RALLY) == 0
        assert main(["upload", str(path), "--seed", "1", "--connect", v.connect_url, "--json"]) == 0
        done = json.loads(capsys.readouterr().out)
        assert v.geo.count(FENCE) == 4 and v.geo.count(RALLY) == 1
    assert "fence_items" not in skipped and set(skipped) < set(done)
    assert (done["fence_items"], done["rally_items"], done["verified"]) == (4, 1, True)
    assert main(["fly", str(path), "--seed", "1", "--speedup", "60", "--json", "--no-fence"]) == 0
    flown = json.loads(capsys.readouterr().out)
    assert flown["completed"] and not any(e["kind"].startswith("FENCE") for e in flown["events"])


# ------------------------------------------------------------------ ArduPilot's ceiling and home circle
def test_fence_names_follow_ardupilot():
    from mission.vehicle.fence import ALT_MAX, CIRCLE, POLYGON, fence_names

    assert fence_names(POLYGON) == "Polygon fence"
    assert fence_names(ALT_MAX | CIRCLE) == "Max Alt and Circle fences"
    assert fence_names(ALT_MAX | CIRCLE | POLYGON) == "Max Alt, Circle and Polygon fences"


def _fly_with_params(params: dict, timeout: float = 25.0, speedup: float = 60.0):
    """simple.json (no world) on an embedded ArduCopter whose fence parameters were set by hand."""
    with Vehicle("udpin:127.0.0.1:0", autopilot="ardupilot", speedup=speedup, home=HOME, **FAST) as v:
        for name, value in params.items():
            v.param_server.set(name, value)
        link = open_link(v.connect_url)
        try:
            statuses = []
            link.subscribe({"FENCE_STATUS"}, callback=statuses.append)
            plain = planner.load_roadmap(os.path.join(os.path.dirname(__file__), "..", "missions",
                                                       "simple.json"))
            r = Sortie(plain, FlightOptions.from_kwargs(seed=1, connect=v.connect_url,
                                                                  timeout=timeout)).run()
        finally:
            link.close()
        return r, [(e.kind, e.text) for e in v.event_log], statuses, v.fence


def test_home_circle_breach_with_fence_enable_and_no_stored_fence():
    # FENCE_ENABLE 1 enforces FENCE_TYPE's circle around home even without any stored fence
    r, log, statuses, fence = _fly_with_params({"FENCE_ENABLE": 1, "FENCE_RADIUS": 150})
    assert [t for k, t in log if k == "FENCE_BREACH"] == ["Circle fence breached"]
    assert ("MODE", "RTL") in log and not r.completed
    assert any(s.breach_status == 1 and s.breach_type == 3 for s in statuses)   # BOUNDARY
    assert fence.breach_count >= 1


def test_ceiling_breach_on_the_climb_is_max_alt():
    # the mission climbs to 50 m: a 30 m ceiling is breached on the way up (MAXALT), then RTL;
    # the GCS sees the vehicle armed and disarmed (HEARTBEAT once per simulated second)
    r, log, statuses, fence = _fly_with_params({"FENCE_ENABLE": 1, "FENCE_ALT_MAX": 30,
                                                "FENCE_TYPE": 1})
    assert [t for k, t in log if k == "FENCE_BREACH"][:1] == ["Max Alt fence breached"]
    assert any(s.breach_status == 1 and s.breach_type == 2 for s in statuses)   # MAXALT
    assert ("MODE", "RTL") in log and not r.completed
    assert r.message == "the vehicle disarmed before the end of the mission"     # seen, no timeout


def test_ceiling_and_circle_off_without_fence_enable():
    # Copter's defaults: FENCE_ENABLE 0, so neither the 100 m ceiling nor the 300 m circle acts
    r, log, statuses, fence = _fly_with_params({"FENCE_RADIUS": 50, "FENCE_ALT_MAX": 10})
    assert r.completed and not any(k == "FENCE_BREACH" for k, _ in log) and not statuses


def test_a_mission_beyond_the_home_circle_is_refused_before_any_fence_upload(tmp_path, capsys):
    # Copter's defaults: FENCE_TYPE 7, FENCE_RADIUS 300 m; simple.json's goal is 332 m away.
    # Enabling the fence would enable that circle too: refused in one line, nothing replaced
    path = tmp_path / "fenced.json"
    path.write_text(json.dumps(_roadmap(SHORT_AREA).to_dict()))
    with Vehicle("udpin:127.0.0.1:0", speedup=20, home=HOME, **FAST) as v:
        assert main(["upload", str(path), "--seed", "1", "--connect", v.connect_url]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert v.geo.count(FENCE) == 0 and v.param_server.values["FENCE_ENABLE"] == 0
        assert len(v.mission()) == 9                # the mission itself went up (and stays)
    assert len(err) == 1 and "FENCE_RADIUS 300 m" in err[0] and "332 m" in err[0]
    assert "set FENCE_RADIUS above 332 or FENCE_TYPE 5" in err[0]
    with Vehicle("udpin:127.0.0.1:0", speedup=20, home=HOME,
                 **dict(FAST, params={"FENCE_ALT_MAX": 40, "FENCE_RADIUS": 1000})) as v:  # at 50 m
        assert main(["upload", str(path), "--seed", "1", "--connect", v.connect_url]) == 1
        err = capsys.readouterr().err.strip()
        assert v.geo.count(FENCE) == 0
    assert "FENCE_ALT_MAX 40 m" in err and "set FENCE_ALT_MAX above 50" in err


def test_embedded_ardupilot_for_a_world_enforces_the_world_fence_only():
    from mission.link.fence_params import embedded_world_params, mission_extent

    assert embedded_world_params(_roadmap(SHORT_AREA), "ardupilot") == {"FENCE_TYPE": 4.0}
    assert embedded_world_params(_roadmap(SHORT_AREA), "px4") == {}
    plain = planner.load_roadmap(os.path.join(os.path.dirname(__file__), "..", "missions", "simple.json"))
    assert embedded_world_params(plain, "ardupilot") == {}
    far, high = mission_extent(_mission(5), HOME)          # items 300e-7 deg of latitude apart
    assert far == pytest.approx(4 * 300e-7 * 110_940, rel=2e-3) and high == 30.0   # item 4
    # flown by fly's own vehicle: no refusal, and the polygon breach is what stops it
    r = Sortie(_roadmap(SHORT_AREA), FlightOptions.from_kwargs(seed=1, speedup=60,
                                                               vehicle_options=FAST)).run()
    assert [e.kind for e in r.events if e.kind == "FENCE_BREACH"] == ["FENCE_BREACH"]


def _landing(rally, autopilot="ardupilot", texts=None, **params):
    """Where the SHORT_AREA breach flight (RTL at the area's north edge, 140 m from home) lands
    (``texts``, a list, receives the vehicle's STATUSTEXTs)."""
    world = dict(SHORT_AREA, rally=rally)
    opts = FlightOptions.from_kwargs(seed=1, speedup=60, autopilot=autopilot,
                                     vehicle_options=dict(FAST, params=params) if params else FAST)
    r = Sortie(_roadmap(world), opts).run()
    assert not r.completed and any(e.kind == "FENCE_BREACH" for e in r.events)
    if texts is not None:
        texts += [e.text.strip() for e in r.events if e.kind == "STATUSTEXT"]
    lat, lon = r.positions[-1][1:3]
    e, n = planner.geo.geodetic_to_local([lat], [lon], [0.0], (HOME[0], HOME[1], 0.0))
    return float(e[0]), float(n[0])


def test_rtl_lands_at_the_closest_rally_point_as_ardupilot():
    near = {"lat": -35.3622, "lon": 149.1655, "alt": 40.0}     # ~25 m from where it turns back
    e, n = _landing([near])
    assert abs(n - 118.0) < 8 and abs(e - 24.0) < 8, (e, n)      # landed at the rally point
    # RALLY_LIMIT_KM: a rally point 0.3+ km from the vehicle is not used (home is)
    e, n = _landing([{"lat": -35.3595, "lon": 149.1690, "alt": 40.0}])
    assert np.hypot(e, n) < 8, (e, n)
    # home closer than the rally point: home, unless RALLY_INCL_HOME = 0
    behind = {"lat": -35.3640, "lon": 149.1652, "alt": 40.0}   # 80 m south of home
    assert np.hypot(*_landing([behind])) < 8
    e, n = _landing([behind], RALLY_INCL_HOME=0)
    assert abs(n + 82.0) < 8, (e, n)


def test_px4_rtl_goes_to_the_closest_of_home_and_the_rally_points():
    """PX4's RTL_TYPE (RTL::findRtlDestination): 0, a multicopter's default, the closest of home
    and the rally points; 1 a rally point even when home is closer; 2 home; with its texts."""
    near = {"lat": -35.3622, "lon": 149.1655, "alt": 40.0}     # ~25 m from where it turns back
    behind = {"lat": -35.3640, "lon": 149.1652, "alt": 40.0}   # 80 m south of home
    texts: list = []
    e, n = _landing([near], "px4", texts, GF_ACTION=3)
    assert abs(n - 118.0) < 8 and abs(e - 24.0) < 8, (e, n)
    start = [t for t in texts if t.startswith("RTL: start return at ")]
    assert len(start) == 1 and start[0].endswith(" m above destination)"), texts
    assert texts.index(start[0]) < texts.index("RTL: land at destination")
    assert np.hypot(*_landing([behind], "px4", GF_ACTION=3)) < 8              # home is closer
    e, n = _landing([behind], "px4", GF_ACTION=3, RTL_TYPE=1)
    assert abs(n + 82.0) < 8, (e, n)
    assert np.hypot(*_landing([near], "px4", GF_ACTION=3, RTL_TYPE=2)) < 8
