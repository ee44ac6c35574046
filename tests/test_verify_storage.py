"""Mission verify against what ArduPilot / PX4 really store (mission.link.storage, compare_items, vehicle).

Ground truth: the MISSION_ITEM_INTs uploaded (src 255) and read back after MISSION_REQUEST_LIST
(src 1) in tlogs recorded against ArduCopter 4.7 SITL and PX4 SITL (tests/data/flightlogs/,
see its README), so the storage model is checked against real read-backs, not only against
itself. Expected conversions elsewhere are worked out by hand from AP_Mission.cpp
(``mavlink_int_to_mission_cmd`` / ``mission_cmd_to_mavlink_int``) and PX4 mavlink_mission.cpp
(``parse_mavlink_mission_item`` / ``format_mavlink_mission_item``).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import math
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pymavlink import mavutil

import mission.link.storage as storage
from mission.link.items import MissionItem
from mission.flight.session import open_vehicle_link
from mission.link.results import MissionResult
from mission.link.storage import stored_form
from mission.link.mission_transfer import compare_items, download, message_to_item, upload
from mission.vehicle.sim import Vehicle
from planner.errors import TransferError

pytestmark = pytest.mark.timeout(120)

DATA = Path(__file__).parent / "data" / "flightlogs"
AP1, AP4, PX4LOG = ("arducopter-1-landed-code-verify-fails.tlog", "arducopter-4-mission.tlog",
                    "px4-sih-simple-mission.tlog")
LOGS = [AP1, AP4, PX4LOG]
NAN = float("nan")
FIELDS = ("frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z")


def load(name: str):
    """(autopilot, uploaded items, read-back items, legacy requests, HOME_POSITION or None)."""
    log = mavutil.mavlink_connection(str(DATA / name))
    autopilot, up, back, listed, legacy, home = None, [], [], False, 0, None
    while (m := log.recv_match(blocking=False)) is not None:
        t, src = m.get_type(), m.get_srcSystem()
        if t == "HEARTBEAT" and src == 1:
            autopilot = m.autopilot
        elif t == "HOME_POSITION" and home is None:
            home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000)
        elif t == "MISSION_REQUEST_LIST":
            listed = True
        elif t == "MISSION_REQUEST" and src == 1:
            legacy += 1
        elif t == "MISSION_ITEM_INT" and src == 255:
            up.append(message_to_item(m))
        elif t == "MISSION_ITEM_INT" and src == 1 and listed:
            back.append(message_to_item(m))
    assert autopilot in (3, 12) and up and len(up) == len(back)
    return autopilot, up, back, legacy, home


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def field_diffs(a, b) -> list[str]:
    return [f"{k}: {getattr(a, k)!r} != {getattr(b, k)!r}" for k in FIELDS
            if not same(float(getattr(a, k)), float(getattr(b, k)))]


def first_index(items, command: int) -> int:
    return next(i for i, it in enumerate(items) if it.command == command and i > 0)


# ------------------------------------------------------------------ the recorded read-backs
@pytest.mark.parametrize("name", LOGS)
def test_recorded_readback_verifies(name):
    autopilot, up, back, _, _ = load(name)
    assert compare_items(up, back, autopilot=autopilot) == []


def test_generic_comparison_reproduces_the_field_failure():
    autopilot, up, back, _, _ = load(AP1)
    assert autopilot == 3 and up[8].command == 21 and math.isnan(up[8].param4) and back[8].param4 == 1.0
    assert compare_items(up, back, skip_home=True) == ["item 8: param4 nan uploaded, 1.0 read back"]


@pytest.mark.parametrize("name", LOGS)
def test_stored_form_is_what_the_autopilot_read_back(name):
    autopilot, up, back, _, _ = load(name)
    first = 1 if autopilot == 3 else 0           # ArduPilot's item 0 is its home, not ours
    for u, b in zip(up[first:], back[first:]):
        assert field_diffs(stored_form(u, autopilot), b) == [], u


@pytest.mark.parametrize("name", LOGS)
def test_changes_that_matter_are_caught_on_recorded_readbacks(name):
    autopilot, up, back, _, _ = load(name)
    wp, land = first_index(up, 16), first_index(up, 21)

    def diffs(i, **change):
        b = list(back)
        b[i] = replace(b[i], **change)
        return compare_items(up, b, autopilot=autopilot)

    b = back[wp]
    assert diffs(wp, x=b.x + 1000) == [f"item {wp}: x/y {up[wp].x}/{up[wp].y} uploaded, {b.x + 1000}/{b.y} read back"]
    assert diffs(wp, z=b.z + 1.0) == [f"item {wp}: z {up[wp].z!r} uploaded, {b.z + 1.0!r} read back"]
    assert diffs(wp, command=19) == [f"item {wp}: command 16 uploaded, 19 read back"]
    assert diffs(land, y=back[land].y - 1000) != []
    assert diffs(wp, frame=5) == [f"item {wp}: frame 6 uploaded, 5 read back"]   # AMSL, not relative
    if autopilot == 3:   # NaN is stored as "not negative": -1 would be a different yaw direction
        assert diffs(land, param4=-1.0) == [f"item {land}: param4 nan uploaded, -1.0 read back"]
    else:                # PX4 stores the yaw: 0 (north) is not NaN (keep heading mode)
        assert diffs(land, param4=0.0) == [f"item {land}: param4 nan uploaded, 0.0 read back"]
        assert diffs(wp, param2=5.0) == [f"item {wp}: param2 0.0 uploaded, 5.0 read back"]


# ------------------------------------------------------------------ conversions worked out by hand
def item(command, p=(0.0, 0.0, 0.0, 0.0), frame=6, x=-353602879, y=1491656771, z=50.0, seq=1, ac=1):
    return MissionItem(seq, frame, command, 0, ac, *map(float, p), int(x), int(y), float(z))


def test_ardupilot_conversions_from_ap_mission_source():
    s = lambda *a, **k: stored_form(item(*a, **k), "ardupilot")  # noqa: E731
    assert s(21, (0, 0, 0, NAN)).params == (0.0, 0.0, 0.0, 1.0)            # loiter_ccw = is_negative(NaN)
    assert s(21, (0, 0, 0, -30.0)).param4 == -1.0 and s(21, (0, 0, 0, 250.0)).param4 == 1.0
    assert s(16, (2.7, 3.0, 4.0, 90.0)).params == (2.0, 0.0, 0.0, 0.0)     # Copter: uint16 hold time only
    assert s(19, (30.5, 1.0, 0.0, 1.0)).params == (30.0, 0.0, 1.0, 1.0)    # ccw bit read back as +1
    assert s(19, (30.0, 0.0, -80.0, 0.0)).params == (30.0, 0.0, -1.0, 0.0)
    assert s(17, (0, 0, -25.9, NAN)).params == (0.0, 0.0, -25.0, 0.0)      # uint16 radius, sign = ccw
    assert s(18, (3.0, 0, 300.0, 1.0)).params == (3.0, 0.0, 300.0, 1.0)    # 30 m * 10 above 255 m
    assert s(18, (3.0, 0, 304.0, 0.0)).param3 == 300.0
    relay = s(181, (0, 1, 0, 0), frame=2, x=0, y=0, z=0)
    assert relay.params == (0.0, 1.0, 0.0, 0.0) and (relay.frame, relay.x, relay.y, relay.z) == (0, 0, 0, 0.0)
    assert s(183, (9, 1900.7, 5, 5), frame=2).params == (9.0, 1900.0, 0.0, 0.0)
    assert s(177, (3, -1, 7, 7), frame=2).params == (3.0, -1.0, 0.0, 0.0)  # int16 -1 = for ever
    assert s(178, (1, 7.5, 40, 9), frame=2).params == (1.0, 7.5, 40.0, 0.0)
    for frame in (6, 2):   # no position: the frame is neither checked nor kept
        rtl = s(20, (1, 2, 3, 4), frame=frame, x=5, y=5, z=5)
        assert rtl.params == (0.0,) * 4 and (rtl.frame, rtl.x, rtl.y, rtl.z) == (0, 0, 0, 0.0)
    assert [s(16, frame=f).frame for f in (6, 3, 5, 0, 2, 11, 10)] == [3, 3, 0, 0, 0, 10, 10]
    assert s(16, z=10.013).z == pytest.approx(10.01, abs=1e-6)              # int32 cm, truncated
    assert s(16, z=-0.019).z == pytest.approx(-0.01, abs=1e-6)              # toward zero
    assert s(16, ac=0).autocontinue == 1
    with pytest.raises(storage.Unsupported) as ei:
        s(187, (1.0, NAN, NAN, NAN), frame=2, x=0, y=0, z=0)
    assert ei.value.result == MissionResult.UNSUPPORTED
    assert storage.refusal(item(16, x=910_000_000), 3) == MissionResult.INVALID_PARAM5_X
    assert storage.refusal(item(16, z=NAN), 3) == MissionResult.INVALID_PARAM7
    assert storage.refusal(item(16, frame=1), 3) == MissionResult.UNSUPPORTED_FRAME


def test_px4_conversions_from_mavlink_mission_source():
    s = lambda *a, **k: stored_form(item(*a, **k), "px4")  # noqa: E731
    assert math.isnan(s(21, (0, 0, 0, NAN)).param4)
    assert s(16, (2.7, 3.0, 4.0, -90.0)).params == (pytest.approx(2.7), 3.0, 0.0, pytest.approx(270.0))
    assert s(22, (15.0, 1, 1, 45.0)).params == (0.0, 0.0, 0.0, pytest.approx(45.0))
    assert s(21, (10.0, 2.9, 1, 0.0)).params == (0.0, 2.0, 0.0, 0.0)       # uint16 land_precision
    assert s(19, (30.5, 3.0, 80.0, 0.5)).params[:3] == (30.5, 1.0, 80.0)   # force_heading bit
    assert s(19, (30.5, 3.0, 80.0, 0.5)).param4 == 1.0                     # loiter_exit_xtrack bit
    assert s(177, (3, -1, 0, 0), frame=2).params[:2] == (3.0, 65535.0)     # uint16 repeat count
    act = s(187, (-1.0, NAN, NAN, 0.25), frame=2, x=0, y=0, z=0.0)
    assert act.frame == 2 and act.param1 == -1.0 and math.isnan(act.param2) and act.param4 == 0.25
    assert [s(16, frame=f).frame for f in (3, 6, 0, 5)] == [6, 6, 5, 5]
    with pytest.raises(storage.Unsupported):            # frames 5/6 only in MISSION_ITEM_INT
        stored_form(item(16, frame=6), "px4", int_mode=False)
    assert stored_form(item(16, frame=3), 12, int_mode=False).frame == 3
    assert s(16, z=10.013).z == pytest.approx(10.013, abs=1e-6)
    assert s(16, ac=2).autocontinue == 0                                    # a 1-bit field
    for cmd, frame in ((181, 2), (183, 2), (18, 6), (187, 6), (20, 6), (16, 2)):
        assert storage.refusal(item(cmd, frame=frame), "px4") == MissionResult.UNSUPPORTED, cmd
    assert storage.refusal(item(20, frame=2), "px4") is None
    assert storage.refusal(item(16, frame=11), "px4") == MissionResult.UNSUPPORTED_FRAME
    assert storage.refusal(item(16, frame=6), "px4", int_mode=False) == MissionResult.UNSUPPORTED_FRAME


def test_do_item_and_loiter_changes_are_caught():
    items = [item(16, seq=0), item(22, (0, 0, 0, NAN)), item(181, (0, 1, 0, 0), frame=2, x=0, y=0, z=0),
             item(19, (30, 0, 0, 0)), item(183, (9, 1900, 0, 0), frame=2, x=0, y=0, z=0), item(21, (0, 0, 0, NAN))]
    items = [replace(it, seq=i) for i, it in enumerate(items)]
    back = [stored_form(it, 3) for it in items]
    assert compare_items(items, back, autopilot=3) == []
    for i, change, text in ((2, dict(param2=0.0), "item 2: param2 1.0 uploaded, 0.0 read back"),
                            (2, dict(param1=1.0), "item 2: param1 0.0 uploaded, 1.0 read back"),
                            (3, dict(param1=45.0), "item 3: param1 30.0 uploaded, 45.0 read back"),
                            (4, dict(param2=1100.0), "item 4: param2 1900.0 uploaded, 1100.0 read back")):
        b = list(back)
        b[i] = replace(b[i], **change)
        assert compare_items(items, b, autopilot=3) == [text]
    px = [item(22, (0, 0, 0, NAN), seq=0), item(187, (1.0, NAN, NAN, NAN), seq=1, frame=2, x=0, y=0, z=0),
          item(19, (30, 0, 0, 0), seq=2)]
    back = [stored_form(it, 12) for it in px]
    assert compare_items(px, back, autopilot=12) == []
    b = [back[0], replace(back[1], param1=-1.0), replace(back[2], param1=31.0)]
    assert compare_items(px, b, autopilot=12) == ["item 1: param1 1.0 uploaded, -1.0 read back",
                                                  "item 2: param1 30.0 uploaded, 31.0 read back"]


def test_unchanged_readback_is_accepted_and_generic_keeps_its_tolerance():
    items = [item(16, seq=0), item(16, (2.5, 0, 0, NAN), seq=1), item(21, (0, 0, 0, NAN), seq=2)]
    assert compare_items(items, items, autopilot=3) == [] and compare_items(items, items, autopilot=12) == []
    zeroed = [replace(it, param4=0.0) for it in items]          # NaN yaw read back 0: generic accepts it
    assert compare_items(items, zeroed) == []
    assert compare_items(items, zeroed, autopilot=12) == ["item 1: param4 nan uploaded, 0.0 read back",
                                                          "item 2: param4 nan uploaded, 0.0 read back"]


# ------------------------------------------------------------------ the embedded vehicle vs the real one
def open_embedded(v: Vehicle):
    """The link to the embedded vehicle as ``fly`` opens it: a HEARTBEAT asked for at once
    (MAV_CMD_REQUEST_MESSAGE) instead of waiting up to 1 s for the vehicle's next one."""
    return open_vehicle_link(v.connect_url, None, None, poke=True, timeout=5.0)


def vehicle_readback(autopilot: str, items, home, **kw):
    v = Vehicle("udpin:127.0.0.1:0", autopilot=autopilot, home=home, boot_seconds=0.05, prearm_seconds=0.05,
                **kw).start()
    try:
        with open_embedded(v) as link:
            res = upload(link, items, verify=True, progress=False)
            got = download(link, progress=False)
            again = upload(link, items, verify=True, progress=False)
    finally:
        v.stop()
    assert v.errors == []
    return res, got, again


@pytest.mark.parametrize("name", LOGS)
def test_embedded_vehicle_reads_back_what_the_real_autopilot_did(name):
    autopilot, up, back, legacy, home = load(name)
    if autopilot == 3 and back[0].x:   # ArduPilot: item 0 = its home; make ours the same
        home = (back[0].x / 1e7, back[0].y / 1e7, back[0].z)
    res, got, again = vehicle_readback("ardupilot" if autopilot == 3 else "px4", up, home)
    assert res.verified and res.autopilot == autopilot
    assert res.legacy_requests == legacy                       # ArduPilot: all; PX4: the first one only
    assert again.legacy_requests == (legacy if autopilot == 3 else 0)   # PX4 stays in int mode
    first = 1 if autopilot == 3 and not back[0].x else 0       # home not set yet on that flight
    for g, b in zip(got[first:], back[first:]):
        assert field_diffs(g, b) == [], b


def test_embedded_vehicles_store_and_refuse_like_the_autopilots():
    lat, lon = -353602879, 1491656771
    items = [item(16, seq=0, frame=5, z=584.0), item(22, (0, 0, 0, NAN), seq=1, z=20),
             item(181, (0, 1, 0, 0), seq=2, frame=2, x=0, y=0, z=0), item(19, (5.5, 0, 0, 0), seq=3),
             item(183, (9, 1900, 0, 0), seq=4, frame=2, x=0, y=0, z=0), item(17, (0, 0, 0, NAN), seq=5, x=lat, y=lon),
             item(21, (0, 0, 0, NAN), seq=6, z=0)]
    res, got, _ = vehicle_readback("ardupilot", items, None)
    assert res.verified
    assert [field_diffs(g, stored_form(i, 3)) for g, i in zip(got[1:], items[1:])] == [[]] * 6
    assert (got[2].frame, got[3].param1, got[3].param3, got[6].param4) == (0, 5.0, 1.0, 1.0)
    bad = list(items)
    bad[3] = item(187, (1.0, NAN, NAN, NAN), seq=3, frame=2, x=0, y=0, z=0)
    with pytest.raises(TransferError) as ei:
        vehicle_readback("ardupilot", bad, None)
    assert ei.value.result == MissionResult.UNSUPPORTED
    px = [replace(it, seq=i) for i, it in enumerate(items[1:]) if it.command not in (181, 183)]
    res, got, _ = vehicle_readback("px4", px, None)
    assert res.verified and [field_diffs(g, stored_form(i, 12)) for g, i in zip(got, px)] == [[]] * len(px)
    rtl = item(20, seq=len(px), frame=6, x=0, y=0, z=0)
    assert storage.refusal(rtl, "px4") == MissionResult.UNSUPPORTED   # PX4: MAV_FRAME_MISSION only
    with pytest.raises(TransferError) as ei:
        vehicle_readback("px4", px + [rtl], None)                       # and so does the vehicle
    assert ei.value.result == MissionResult.UNSUPPORTED
    rtl = replace(rtl, frame=2)                                         # as build_mission sends it
    res, got, _ = vehicle_readback("px4", px + [rtl], None)
    assert res.verified and field_diffs(got[-1], rtl) == [] and got[-1].frame == 2
    res, got, _ = vehicle_readback("ardupilot", items + [replace(rtl, seq=len(items))], None)
    assert res.verified and (got[-1].command, got[-1].frame) == (20, 0)  # ArduPilot: frame 0
    for cmd, p in ((181, (0, 1, 0, 0)), (183, (9, 1900, 0, 0))):
        with pytest.raises(TransferError) as ei:
            vehicle_readback("px4", px + [item(cmd, p, seq=len(px), frame=2, x=0, y=0, z=0)], None)
        assert ei.value.result == MissionResult.UNSUPPORTED


# ------------------------------------------------------------------ property
def _items(autopilot: int):
    table = storage.ARDUPILOT_STORAGE if autopilot == 3 else storage.PX4_STORAGE
    frames = {"location": [0, 2, 3, 5, 6, 10, 11], "none": [0, 2, 3, 6], "global": [0, 3, 5, 6], "mission": [2]}
    param = st.one_of(st.floats(-1e5, 1e5, width=32), st.just(NAN), st.integers(-300, 70000).map(float))

    @st.composite
    def one(draw, seq):
        cmd = draw(st.sampled_from(sorted(table)))
        frame = draw(st.sampled_from(frames[table[cmd].where]))
        lat, lon = draw(st.integers(-900_000_000, 900_000_000)), draw(st.integers(-1_800_000_000, 1_800_000_000))
        return MissionItem(seq, frame, cmd, 0, draw(st.integers(0, 1)), draw(param), draw(param), draw(param),
                           draw(param), lat, lon, draw(st.floats(-1000, 82_000, width=32)))

    return st.integers(1, 12).flatmap(lambda n: st.tuples(*(one(i) for i in range(n)))).map(list)


@pytest.mark.parametrize("autopilot", [3, 12])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_stored_form_verifies_and_moves_are_caught(autopilot, data):
    items = data.draw(_items(autopilot))
    back = [stored_form(it, autopilot) for it in items]
    assert compare_items(items, back, autopilot=autopilot, skip_home=False) == []
    located = [i for i, it in enumerate(items) if storage.keeps_position(it, autopilot)]
    if located:
        i = data.draw(st.sampled_from(located))
        dx = data.draw(st.integers(2, 100_000) | st.integers(-100_000, -2))
        moved = list(back)
        moved[i] = replace(back[i], x=back[i].x + dx)
        assert f"item {i}: x/y" in " ".join(compare_items(items, moved, autopilot=autopilot, skip_home=False))
        moved[i] = replace(back[i], z=back[i].z + data.draw(st.floats(0.05, 500)))
        assert f"item {i}: z" in " ".join(compare_items(items, moved, autopilot=autopilot, skip_home=False))


def test_px4_legacy_download_reads_float_frames_and_leaves_int_mode():
    """PX4 mavlink_mission.cpp: a MISSION_REQUEST clears ``_int_mode`` (MISSION_ITEM in frame 3 back,
    and the next upload starts with MISSION_REQUEST again); MISSION_REQUEST_INT sets it."""
    items = [item(22, (0, 0, 0, NAN), seq=0, z=20), item(16, (0, 0, 0, NAN), seq=1)]
    v = Vehicle("udpin:127.0.0.1:0", autopilot="px4", boot_seconds=0.05, prearm_seconds=0.05).start()
    try:
        with open_embedded(v) as link:
            assert upload(link, items, progress=False).legacy_requests == 1
            with link.subscribe({"MISSION_ITEM", "MISSION_COUNT"}) as sub:
                link.send(link.mav.mission_request_list_encode(1, 1, 0))
                assert sub.get(2.0).count == 2
                link.send(link.mav.mission_request_encode(1, 1, 1, 0))
                legacy = sub.get(2.0)
            link.send(link.mav.mission_ack_encode(1, 1, 0, 0))
            assert legacy.get_type() == "MISSION_ITEM" and legacy.frame == 3 and legacy.x == pytest.approx(-35.3602879)
            assert upload(link, items, progress=False).legacy_requests == 1   # back to the legacy request
    finally:
        v.stop()
    assert v.errors == []
