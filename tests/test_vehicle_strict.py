"""The embedded vehicle is as strict as the real autopilots (mission/vehicle*.py).

Clients are raw pymavlink written here (tests/test_vehicle.py's ``Gcs``) and mavsdk's own
GCS-side Action plugin. Expected behaviour comes from recordings of the real autopilots, copied
to ``tests/data/flightlogs/`` from ``/work/shared/flightlogs/`` (see its README):

- ``arducopter-2-verify-relaxed-no-streams.tlog`` (copied unchanged, 12 KB): ArduCopter 4.7
  SITL on a link that asks for no streams; its arming refusals.
- ``arducopter-3-streams-requested.tlog`` (copied unchanged, 340 KB): the same flight with
  SET_MESSAGE_INTERVAL on connect; MISSION_CURRENT reset to 1 after the landing, RELAY_STATUS.
- ``px4-sih-simple-first3s.tlog`` (the first 3 s of ``px4-sih-simple.tlog``, every message,
  timestamps kept): what PX4 streams unasked. Cut with pymavlink: ``recv_match()`` until 3 s
  after the first message, writing ``struct.pack(">Q", int(m._timestamp * 1e6)) +
  m.get_msgbuf()`` for each.

and from the field notes ("Flight stacks": PX4 outputs, MIS_TAKEOFF_ALT, arming delays), the
MAVLink spec (NaN = unset, one COMMAND_ACK per command) and MAVProxy's fence module (a present
geofence must be healthy or it prints "fence breach"). Never from the vehicle itself.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import asyncio
import math
import struct
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

import test_vehicle
from mission.link.param import param_name
from mission.vehicle.gnss import GnssOptions
from mission.vehicle.sim import Vehicle

pytestmark = pytest.mark.timeout(90)

LOGS = Path(__file__).parent / "data" / "flightlogs"
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
NAN = math.nan
GEOFENCE = 0x100000
INT32, REAL32 = 6, 9
STREAMED = {"MISSION_CURRENT", "GLOBAL_POSITION_INT", "SYS_STATUS", "GPS_RAW_INT", "RELAY_STATUS",
            "SERVO_OUTPUT_RAW", "EXTENDED_SYS_STATE", "ACTUATOR_OUTPUT_STATUS", "ATTITUDE",
            "VFR_HUD"}
Gcs = test_vehicle.Gcs
wp, do = test_vehicle.wp, test_vehicle.do


# ------------------------------------------------------------------------------------ helpers
def tlog(name: str) -> list:
    """Every message of a recorded flight log, in order (``_timestamp`` = wall time)."""
    log = mavutil.mavlink_connection(str(LOGS / name))
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def vehicle_types(msgs: list, seconds: float | None = None) -> set[str]:
    """Message types the vehicle (srcSystem 1) sent, in the first ``seconds`` if given."""
    t0 = msgs[0]._timestamp
    return {m.get_type() for m in msgs if m.get_srcSystem() == 1
            and (seconds is None or m._timestamp - t0 <= seconds)}


@contextmanager
def vehicle(**kw):
    """A started vehicle and a pymavlink GCS on it (errors must stay empty)."""
    kw = {"boot_seconds": 0.05, **kw}
    v = Vehicle(kw.pop("listen", "udpin:127.0.0.1:0"), **kw).start()
    g = None
    try:
        assert v.wait(lambda s: s.system_status >= 3, 3.0)
        g = Gcs(v.connect_url)
        yield v, g
    finally:
        if g is not None:
            g.close()
        v.stop()
    assert v.errors == []


def collect(g: Gcs, seconds: float, types=None, heartbeat_every: float = 1.0) -> list:
    """Every message from the vehicle for ``seconds`` (the GCS keeps sending its heartbeat)."""
    out, end, next_hb = [], time.monotonic() + seconds, time.monotonic() + heartbeat_every
    while (left := end - time.monotonic()) > 0:
        if time.monotonic() >= next_hb:
            g.heartbeat()
            next_hb += heartbeat_every
        m = g.c.recv_match(type=types, blocking=True, timeout=min(left, 0.1))
        if m is not None and m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
            out.append(m)
    return out


def count(msgs: list, mtype: str) -> int:
    return sum(m.get_type() == mtype for m in msgs)


def arm_when_ready(g: Gcs, timeout: float = 10.0):
    """Arm, retrying while refused (as a GCS must); the last ACK."""
    end = time.monotonic() + timeout
    while (ack := g.command(400, 1)).result != ACCEPTED and time.monotonic() < end:
        time.sleep(0.05)
    return ack


def int32_wire(value: int) -> float:
    """PX4's byte-wise INT32 encoding in PARAM_SET's float field (field notes)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def wire_int32(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


# ------------------------------------------------------------------------------------ streams
def test_fresh_ardupilot_link_carries_only_the_no_stream_set():
    recorded = tlog("arducopter-2-verify-relaxed-no-streams.tlog")
    allowed = vehicle_types(recorded, 2.0)   # the real set in the first 2 s of a fresh link
    assert not allowed & (STREAMED - {"SYS_STATUS"})  # (one SYS_STATUS at connect, then none)
    assert not vehicle_types(recorded) & {"MISSION_CURRENT", "GLOBAL_POSITION_INT"}
    with vehicle(speedup=1.0) as (v, g):
        msgs = collect(g, 2.2)
    seen = {m.get_type() for m in msgs}
    assert "HEARTBEAT" in seen and seen <= allowed, seen - allowed
    assert not seen & STREAMED
    assert 2 <= count(msgs, "HEARTBEAT") <= 4          # 1 Hz


def test_heartbeat_once_per_simulated_second_as_recorded():
    # ArduCopter SITL at speedup 5 (arducopter-3 transcript): a HEARTBEAT every 0.2 s wall
    recorded = tlog("arducopter-3-streams-requested.tlog")
    beats = [m._timestamp for m in recorded if m.get_type() == "HEARTBEAT"
             and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    gap = float(np.median(np.diff(beats)))
    assert abs(gap - 0.2) < 0.02
    with vehicle(speedup=5.0) as (v, g):
        msgs = collect(g, 2.0, {"HEARTBEAT"})
    assert 8 <= count(msgs, "HEARTBEAT") <= 12          # 5 per wall second, as recorded


def test_set_message_interval_streams_at_that_rate_and_off_again():
    with vehicle(speedup=1.0) as (v, g):
        assert g.command(511, 33, 100_000).result == ACCEPTED       # 10 Hz
        collect(g, 0.3)
        n = count(collect(g, 2.0, "GLOBAL_POSITION_INT"), "GLOBAL_POSITION_INT")
        assert 14 <= n <= 24, n
        assert g.command(511, 33, -1).result == ACCEPTED            # off
        collect(g, 0.2)
        assert count(collect(g, 0.8), "GLOBAL_POSITION_INT") == 0
        assert g.command(511, 33, 50_000).result == ACCEPTED
        assert g.recv("GLOBAL_POSITION_INT", 1.0) is not None
        assert g.command(511, 33, 0).result == ACCEPTED             # default: off on ArduPilot
        collect(g, 0.2)
        assert count(collect(g, 0.8), "GLOBAL_POSITION_INT") == 0
        assert g.command(511, 999_999, 100_000).result == FAILED    # no such message
        # REQUEST_MESSAGE: exactly one
        assert g.command(512, 33).result == ACCEPTED
        assert count(collect(g, 0.6), "GLOBAL_POSITION_INT") == 1


def test_mission_item_reached_streams_65535_before_any_when_asked():
    recorded = tlog("arducopter-3-streams-requested.tlog")
    asked = next(i for i, m in enumerate(recorded) if m.get_type() == "COMMAND_LONG"
                 and m.command == 511 and m.param1 == 46)
    first = next(m for m in recorded[asked:] if m.get_type() == "MISSION_ITEM_REACHED")
    assert first.seq == 65535
    with vehicle(speedup=1.0) as (v, g):
        assert g.command(511, 46, 100_000).result == ACCEPTED
        got = [m.seq for m in collect(g, 0.6, "MISSION_ITEM_REACHED")]
    assert len(got) >= 3 and set(got) == {first.seq}


def test_request_data_stream_groups():
    with vehicle(speedup=1.0) as (v, g):
        g.c.mav.request_data_stream_send(1, 1, 6, 5, 1)      # POSITION at 5 Hz
        collect(g, 0.3)
        msgs = collect(g, 2.0)
        assert 7 <= count(msgs, "GLOBAL_POSITION_INT") <= 13
        assert not {m.get_type() for m in msgs} & (STREAMED - {"GLOBAL_POSITION_INT"})
        g.c.mav.request_data_stream_send(1, 1, 2, 4, 1)      # EXTENDED_STATUS
        seen = {m.get_type() for m in collect(g, 1.0)}
        assert {"SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT"} <= seen
        g.c.mav.request_data_stream_send(1, 1, 0, 0, 0)      # ALL, stop
        collect(g, 0.3)
        assert not {m.get_type() for m in collect(g, 1.0)} & STREAMED


def test_px4_streams_unasked():
    recorded = vehicle_types(tlog("px4-sih-simple-first3s.tlog"))
    with vehicle(autopilot="px4", speedup=1.0) as (v, g):
        msgs = collect(g, 2.2)
    seen = {m.get_type() for m in msgs}
    want = {"HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT", "MISSION_CURRENT",
            "SERVO_OUTPUT_RAW", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD"}
    assert want <= recorded and want <= seen, (want - recorded, want - seen)
    assert seen - {"STATUSTEXT"} <= recorded
    assert count(msgs, "GLOBAL_POSITION_INT") >= 15
    # as recorded: ATTITUDE goes with GLOBAL_POSITION_INT, VFR_HUD at ~4 Hz (3.6 Hz there)
    rec = tlog("px4-sih-simple-first3s.tlog")
    assert count(rec, "ATTITUDE") == count(rec, "GLOBAL_POSITION_INT")
    assert abs(count(msgs, "ATTITUDE") - count(msgs, "GLOBAL_POSITION_INT")) <= 2
    assert 6 <= count(msgs, "VFR_HUD") <= 11


def test_hud_streams_asked_by_group_agree_with_the_position_in_flight():
    """QGroundControl and MAVProxy ask ArduCopter for EXTRA1 (ATTITUDE) and EXTRA2 (VFR_HUD) by
    group; in flight they must tell what GLOBAL_POSITION_INT tells: heading, ground speed,
    climb, altitude above mean sea level; the throttle is the hover throttle in the air, 0 on
    the ground."""
    with vehicle(speedup=20.0, prearm_seconds=0.05) as (v, g):
        lat0, lon0, alt0 = v.autopilot.home
        for group, hz in ((6, 10), (10, 10), (11, 10)):          # POSITION, EXTRA1, EXTRA2
            g.c.mav.request_data_stream_send(1, 1, group, hz, 1)
        ground = collect(g, 0.5, ["VFR_HUD", "ATTITUDE"])
        assert count(ground, "VFR_HUD") >= 2 and count(ground, "ATTITUDE") >= 2
        assert all(m.throttle == 0 and m.groundspeed == 0 for m in ground
                   if m.get_type() == "VFR_HUD")
        items = [wp(0, 0, 0), wp(lat0, lon0, 10, 22), wp(lat0 + 1e-3, lon0 + 1e-3, 30),
                 wp(lat0 + 1e-3, lon0 + 1e-3, 0, 21)]
        assert g.upload(items)[0].type == 0
        assert g.command(176, 1, 4).result == ACCEPTED           # GUIDED
        assert arm_when_ready(g).result == ACCEPTED
        assert g.command(300).result == ACCEPTED                 # MISSION_START -> AUTO
        msgs = collect(g, 4.0, ["VFR_HUD", "ATTITUDE", "GLOBAL_POSITION_INT"])
    bearing = math.degrees(math.atan2(1e-3 * math.cos(math.radians(lat0)), 1e-3))
    pairs = []                                  # each HUD message with the position before it
    last = None
    for m in msgs:
        if m.get_type() == "GLOBAL_POSITION_INT":
            last = m
        elif last is not None:
            pairs.append((m, last))
    cruise = [(h, p) for h, p in pairs if h.get_type() == "VFR_HUD" and h.groundspeed > 1.0]
    assert len(cruise) >= 5, len(cruise)
    for hud, pos in cruise:
        assert hud.groundspeed == pytest.approx(math.hypot(pos.vx, pos.vy) / 100, abs=0.05)
        assert hud.airspeed == hud.groundspeed
        assert abs((hud.heading - pos.hdg / 100 + 180) % 360 - 180) <= 1
        assert abs(hud.heading - bearing) <= 1                  # the leg's direction
        assert hud.throttle == 35                               # MOT_THST_HOVER's default
        assert hud.alt == pytest.approx(pos.alt / 1000, abs=0.5)
        assert hud.alt - alt0 == pytest.approx(pos.relative_alt / 1000, abs=0.5)
    assert any(h.climb > 0.5 for h, _ in pairs if h.get_type() == "VFR_HUD")
    att = [(a, p) for a, p in pairs if a.get_type() == "ATTITUDE" and math.hypot(p.vx, p.vy) > 100]
    assert len(att) >= 5
    for a, pos in att:
        assert a.roll == 0 and a.pitch == 0
        assert math.degrees(a.yaw) == pytest.approx(pos.hdg / 100, abs=1)


@pytest.mark.parametrize("second", [False, True])
def test_ardupilot_groups_carry_what_it_simulates(second):
    """As ArduCopter SITL answers REQUEST_DATA_STREAM: SIMSTATE in EXTRA1, EKF_STATUS_REPORT in
    EXTRA3, and GPS2_RAW in EXTENDED_STATUS only while a second receiver exists
    (``AP_GPS::send_mavlink_gps2_raw`` sends nothing without one)."""
    params = {"SIM_GPS2_ENABLE": 1.0, "GPS2_TYPE": 1.0} if second else {}
    with vehicle(speedup=1.0, gnss=GnssOptions(), params=params) as (v, g):
        for group in (2, 10, 12):                     # EXTENDED_STATUS, EXTRA1, EXTRA3
            g.c.mav.request_data_stream_send(1, 1, group, 5, 1)
        collect(g, 0.3)
        seen = {m.get_type() for m in collect(g, 1.0)}
    assert {"SIMSTATE", "EKF_STATUS_REPORT", "ATTITUDE", "GPS_RAW_INT", "SYS_STATUS"} <= seen
    assert ("GPS2_RAW" in seen) == second


def test_streams_by_default_option_overrides_the_personality():
    with vehicle(speedup=1.0, streams_by_default=True) as (v, g):
        assert {"GLOBAL_POSITION_INT", "MISSION_CURRENT"} <= {m.get_type() for m in collect(g, 1.5)}


# ------------------------------------------------------------------------------------ arming
def test_ardupilot_refuses_arming_with_its_texts_until_the_ekf_is_ready():
    """Default pre-arm delay (the real 41.6 s of simulated time) at speedup 20: ~2 s wall."""
    recorded = tlog("arducopter-2-verify-relaxed-no-streams.tlog")
    real_texts = {m.text for m in recorded if m.get_type() == "STATUSTEXT"
                  and m.text.startswith(("Arm: ", "PreArm: "))}
    real_acks = {m.result for m in recorded if m.get_type() == "COMMAND_ACK" and m.command == 400}
    assert real_acks == {FAILED, ACCEPTED}
    with vehicle(speedup=20.0, boot_seconds=0.0) as (v, g):
        attempts, texts = [], []
        end = time.monotonic() + 6.0
        while time.monotonic() < end:
            ack = g.command(400, 1)
            attempts.append((v.state().sim_time, ack.result))
            texts += test_vehicle.statustexts(g, 0.05)
            if ack.result == ACCEPTED:
                break
        texts += test_vehicle.statustexts(g, 0.2)
    refused = [t for t, r in attempts if r != ACCEPTED]
    assert {r for _, r in attempts[:-1]} == {FAILED} and attempts[-1][1] == ACCEPTED
    # the sim time is read after each ACK: allow 20 ms of wall-clock jitter at x20 (CPU load)
    late = 0.02 * 20.0
    assert refused and refused[-1] < 41.6 + late and 41.6 <= attempts[-1][0] < 41.6 + 3.0 + late
    arm = [t for sev, t in texts if t.startswith(("Arm: ", "PreArm: "))]
    assert real_texts <= set(arm)                        # every recorded refusal text, verbatim
    assert all(sev == 2 for sev, t in texts if t in real_texts)   # MAV_SEVERITY_CRITICAL
    order = ["Arm: Accels inconsistent", "Arm: AHRS: waiting for home", "Arm: Gyros inconsistent",
             "Arm: Need Position Estimate"]
    first = [arm.index(t) for t in order if t in arm]
    assert first == sorted(first)                        # the recorded sequence
    info = [t for _, t in texts]
    assert info.index("EKF3 IMU0 origin set") < info.index("EKF3 IMU0 is using GPS") \
        < info.index("Arming motors")


def test_px4_refuses_arming_temporarily_for_5_simulated_seconds():
    with vehicle(autopilot="px4", speedup=10.0, boot_seconds=0.0) as (v, g):
        first = g.command(400, 1)
        t_first = v.state().sim_time
        ack = arm_when_ready(g)
        t_ok = v.state().sim_time
    assert first.result == TEMP_REJECTED and t_first < 5.0
    assert ack.result == ACCEPTED and 5.0 <= t_ok < 8.0


def test_mission_current_back_to_1_after_landing_and_disarming():
    recorded = tlog("arducopter-3-streams-requested.tlog")
    last_mc = [m for m in recorded if m.get_type() == "MISSION_CURRENT"][-1]
    real_texts = [m.text for m in recorded if m.get_type() == "STATUSTEXT"][-2:]
    assert (last_mc.seq, last_mc.mission_state, last_mc.mission_mode) == (1, 3, 1)
    assert real_texts == ["Disarming motors", "Mission: 1 Takeoff"]
    with vehicle(speedup=40.0, prearm_seconds=0.05) as (v, g):
        lat0, lon0, _ = v.autopilot.home
        assert g.command(511, 42, 50_000).result == ACCEPTED
        items = [wp(0, 0, 0), wp(lat0, lon0, 10, 22), wp(lat0 + 3e-4, lon0, 10),
                 wp(lat0 + 3e-4, lon0, 0, 21)]
        assert g.upload(items)[0].type == 0
        assert g.command(176, 1, 4).result == ACCEPTED           # GUIDED
        assert arm_when_ready(g).result == ACCEPTED
        assert g.command(300).result == ACCEPTED                 # MISSION_START -> AUTO
        msgs = []
        end = time.monotonic() + 15
        while time.monotonic() < end:
            m = g.recv(["MISSION_CURRENT", "STATUSTEXT", "HEARTBEAT"], 0.5)
            if m is not None:
                msgs.append(m)
            if (m is not None and m.get_type() == "HEARTBEAT" and not m.base_mode & 128
                    and any(x.get_type() == "MISSION_CURRENT" and x.seq == 3 for x in msgs)):
                break
        msgs += collect(g, 0.3, ["MISSION_CURRENT", "STATUSTEXT"])
    mc = [m for m in msgs if m.get_type() == "MISSION_CURRENT"]
    assert 3 in [m.seq for m in mc]
    assert (mc[-1].seq, mc[-1].mission_state, mc[-1].mission_mode) == (1, 3, 1)
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts[-2:] == real_texts


# ------------------------------------------------------------------------------------ TCP
def test_second_tcp_client_waits_until_the_first_disconnects():
    with vehicle(listen="tcpin:127.0.0.1:0") as (v, first):
        assert first.recv("HEARTBEAT", 2.5) is not None
        second = Gcs(v.connect_url, sysid=254)                   # TCP connect succeeds ...
        try:
            assert second.c.recv_match(blocking=True, timeout=1.5) is None   # ... not served
            assert first.recv("HEARTBEAT", 2.5) is not None      # the first one still is
            first.c.close()
            t0 = time.monotonic()
            assert second.recv("HEARTBEAT", 3.0) is not None     # served once the first left
            assert time.monotonic() - t0 < 2.5
            assert second.command(512, 148).result == ACCEPTED   # and heard
        finally:
            second.close()


# ------------------------------------------------------------------------------------ NaN
NAN_COMMANDS = [  # (command, params): NaN wherever the spec allows "unset"
    (400, (1, NAN, NAN, NAN, NAN, NAN, NAN)),    # MAVSDK's action.arm()
    (176, (NAN,) * 7), (176, (1, 4, NAN, NAN, NAN, NAN, NAN)), (22, (NAN,) * 7),
    (21, (NAN,) * 7), (20, (NAN,) * 7), (300, (NAN,) * 7), (224, (NAN,) * 7),
    (178, (NAN, 5, NAN, NAN, NAN, NAN, NAN)), (178, (NAN,) * 7), (181, (NAN,) * 7),
    (183, (NAN,) * 7), (187, (NAN,) * 7), (410, (NAN,) * 7), (511, (NAN,) * 7),
    (511, (33, NAN, NAN, NAN, NAN, NAN, NAN)), (512, (NAN,) * 7), (520, (NAN,) * 7),
    (31999, (NAN,) * 7), (400, (0, NAN, NAN, NAN, NAN, NAN, NAN)),
]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_nan_params_always_get_a_command_ack(autopilot):
    with vehicle(autopilot=autopilot, speedup=5.0, prearm_seconds=0.05) as (v, g):
        for cmd, params in NAN_COMMANDS:
            ack = g.command(cmd, *params)
            assert ack is not None, f"no COMMAND_ACK for {cmd} {params}"
            if cmd == 400 and params[0] == 1:
                assert ack.result == ACCEPTED and v.state().armed
        g.c.mav.command_int_send(1, 1, 0, 400, 0, 0, 1, NAN, NAN, NAN, 0, 0, NAN)
        assert g.recv("COMMAND_ACK", 2.0, lambda m: m.command == 400) is not None
        assert g.command(178, 1, NAN).result == DENIED       # "no change" is not a speed
        assert g.command(511, NAN, 100_000).result == FAILED


def test_a_failing_handler_still_gets_its_ack():
    with vehicle(speedup=5.0, prearm_seconds=0.05) as (v, g):
        def broken(*a):
            raise RuntimeError("boom")
        v.autopilot.change_speed = broken
        ack = g.command(178, 1, 5)
        assert ack is not None and ack.result == FAILED
        assert g.command(512, 148).result == ACCEPTED        # still answering
        assert any("boom" in e for e in v.errors)
        v.errors.clear()


# ------------------------------------------------------------------------------------ PX4 items
def test_mis_takeoff_alt_sets_the_px4_takeoff_altitude():
    with vehicle(autopilot="px4", speedup=20.0, prearm_seconds=0.05) as (v, g):
        g.c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        m = g.recv("PARAM_VALUE", 2.0)
        assert (m.param_value, m.param_type) == (2.5, REAL32)     # PX4's default
        g.c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.0, INT32)  # wrong type: PX4 ignores
        assert g.recv("PARAM_VALUE", 0.5) is None
        g.c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.0, REAL32)
        assert g.recv("PARAM_VALUE", 2.0).param_value == 7.0
        assert arm_when_ready(g).result == ACCEPTED
        assert g.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN).result == ACCEPTED
        assert v.wait(lambda s: s.mode == "HOLD", 5.0)
        assert v.state().relative_alt == pytest.approx(7.0, abs=1e-6)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_get_home_position_410(autopilot):
    with vehicle(autopilot=autopilot, speedup=5.0, prearm_seconds=0.05) as (v, g):
        lat, lon, alt = v.autopilot.home
        collect(g, 0.1)
        g.c.mav.command_long_send(1, 1, 410, 0, 0, 0, 0, 0, 0, 0, 0)
        msgs = collect(g, 0.5, ["COMMAND_ACK", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"])
    kinds = [m.get_type() for m in msgs]
    assert kinds[0] == "COMMAND_ACK" and msgs[0].command == 410 and msgs[0].result == ACCEPTED
    home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
    assert (home.latitude, home.longitude) == (round(lat * 1e7), round(lon * 1e7))
    assert home.altitude == round(alt * 1000)
    assert ("GPS_GLOBAL_ORIGIN" in kinds) == (autopilot == "ardupilot")


def test_get_home_position_fails_before_ardupilot_has_a_home():
    with vehicle(speedup=1.0) as (v, g):                     # home is set at 20 s simulated
        assert g.command(410).result == FAILED


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_sys_status_reports_a_healthy_geofence(autopilot):
    recorded = [m for m in tlog("arducopter-2-verify-relaxed-no-streams.tlog")
                if m.get_type() == "SYS_STATUS"][0]
    assert recorded.onboard_control_sensors_present & GEOFENCE
    assert recorded.onboard_control_sensors_health & GEOFENCE
    with vehicle(autopilot=autopilot, speedup=5.0) as (v, g):
        assert g.command(511, 1, 100_000).result == ACCEPTED
        m = g.recv("SYS_STATUS", 2.0)
    assert m.onboard_control_sensors_present & GEOFENCE and m.onboard_control_sensors_health & GEOFENCE
    if autopilot == "ardupilot":  # as recorded: present and healthy, not enabled
        assert not m.onboard_control_sensors_enabled & GEOFENCE
        assert not recorded.onboard_control_sensors_enabled & GEOFENCE


def servo6(g: Gcs) -> tuple[int, float]:
    """servo6_raw of the next SERVO_OUTPUT_RAW and actuator[5] of the next
    ACTUATOR_OUTPUT_STATUS (fresh ones: what is queued is dropped first)."""
    collect(g, 0.15)
    raw = g.recv("SERVO_OUTPUT_RAW", 2.0)
    status = g.recv("ACTUATOR_OUTPUT_STATUS", 2.0)
    return raw.servo6_raw, status.actuator[5]


def test_px4_pwm_main_func6_maps_servo6_to_actuator_set_1():
    with vehicle(autopilot="px4", speedup=5.0, prearm_seconds=0.05) as (v, g):
        assert g.command(512, 148).result == ACCEPTED   # PX4 says: integers travel byte-wise
        assert g.recv("AUTOPILOT_VERSION", 2.0).capabilities & 16   # PARAM_ENCODE_BYTEWISE
        assert g.command(511, 375, 50_000).result == ACCEPTED
        listed = {}
        g.c.mav.param_request_list_send(1, 1)
        while (m := g.recv("PARAM_VALUE", 1.0)) is not None:
            listed[param_name(m.param_id)] = (m.param_type, m.param_value)
        funcs = {n: wire_int32(val) for n, (t, val) in listed.items()
                 if n.startswith("PWM_MAIN_FUNC") and t == INT32}
        assert funcs == {**{f"PWM_MAIN_FUNC{i}": 100 + i for i in range(1, 5)},
                         **{f"PWM_MAIN_FUNC{i}": 0 for i in range(5, 9)}}
        # unmapped: ACCEPTED, nothing moves
        assert arm_when_ready(g).result == ACCEPTED
        assert g.command(187, 1, NAN, NAN, NAN, NAN, NAN, 0).result == ACCEPTED
        assert servo6(g) == (900, 900.0)
        # map output 6 to "Offboard Actuator Set 1" (byte-wise INT32, as PX4 wants it)
        g.c.mav.param_set_send(1, 1, b"PWM_MAIN_FUNC6", int32_wire(301), INT32)
        echo = g.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "PWM_MAIN_FUNC6")
        assert echo.param_type == INT32 and wire_int32(echo.param_value) == 301
        assert servo6(g) == (2000, 2000.0)                    # +1 -> 2000 µs while armed
        assert g.command(187, -1, NAN, NAN, NAN, NAN, NAN, 0).result == ACCEPTED
        assert servo6(g) == (1000, 1000.0)
        assert g.command(187, 0, NAN, NAN, NAN, NAN, NAN, 0).result == ACCEPTED
        assert servo6(g) == (1500, 1500.0)
        assert g.command(400, 0).result == ACCEPTED           # disarmed: the disarmed value
        assert servo6(g) == (900, 900.0)
        assert arm_when_ready(g).result == ACCEPTED
        # restore: unmapped again, nothing moves
        g.c.mav.param_set_send(1, 1, b"PWM_MAIN_FUNC6", int32_wire(0), INT32)
        assert wire_int32(g.recv("PARAM_VALUE", 2.0).param_value) == 0
        assert g.command(187, 1, NAN, NAN, NAN, NAN, NAN, 0).result == ACCEPTED
        assert servo6(g) == (900, 900.0)
        assert v.params["PWM_MAIN_FUNC6"] == 0


# ------------------------------------------------------------------------------------ relays
def test_ardupilot_relays_from_0_and_relay_status_bitmasks():
    recorded = [m for m in tlog("arducopter-3-streams-requested.tlog")
                if m.get_type() == "RELAY_STATUS"]
    assert {(m.on, m.present) for m in recorded} == {(0, 1), (1, 1)}  # RELAY1 only, toggled
    with vehicle(speedup=5.0, relay_count=1) as (v, g):       # as configured there
        assert g.command(511, 376, 50_000).result == ACCEPTED
        assert g.recv("RELAY_STATUS", 2.0, lambda m: (m.on, m.present) == (0, 1)) is not None
        assert g.command(181, 0, 1).result == ACCEPTED
        assert g.recv("RELAY_STATUS", 2.0, lambda m: (m.on, m.present) == (1, 1)) is not None
        assert g.command(181, 1, 1).result == FAILED           # RELAY2 not configured
        assert g.command(181, 0, 0).result == ACCEPTED
        assert g.recv("RELAY_STATUS", 2.0, lambda m: (m.on, m.present) == (0, 1)) is not None


def test_px4_relay_and_servo_commands_unsupported_actuator_accepted():
    with vehicle(autopilot="px4", speedup=5.0) as (v, g):
        assert g.command(181, 0, 1).result == UNSUPPORTED
        assert g.command(183, 6, 1900).result == UNSUPPORTED
        assert g.command(187, 1, NAN, NAN, NAN, NAN, NAN, 0).result == ACCEPTED


# ------------------------------------------------------------------------------------ MAVSDK
def test_mavsdk_action_arm_and_takeoff_altitude_against_px4():
    """MAVSDK's own GCS side: arm() (COMMAND_LONG 400 with NaN params), set_takeoff_altitude
    (MIS_TAKEOFF_ALT through the parameter protocol) and takeoff()."""
    import mavsdk
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync

    mavsdk.log_subscribe(lambda *a: True)

    async def go(v):
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(v.mavsdk_url)
            system = await sdk.first_autopilot(timeout_s=5.0)
            assert system is not None
            action = ActionAsync(system)
            for _ in range(60):   # PX4 refuses (TEMPORARILY_REJECTED) for 5 s simulated
                try:
                    await action.arm()
                    break
                except Exception:  # noqa: BLE001 - mavsdk's ActionError: retry
                    await asyncio.sleep(0.1)
            await action.set_takeoff_altitude(6.5)
            alt = await action.get_takeoff_altitude()
            await action.takeoff()
            return alt

    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=10.0, boot_seconds=0.05) as v:
        alt = asyncio.run(asyncio.wait_for(go(v), 40))
        assert v.wait(lambda s: s.mode == "HOLD", 5.0)
        state = v.state()
        errors = list(v.errors)
    assert errors == []
    assert state.armed and alt == pytest.approx(6.5)
    assert state.relative_alt == pytest.approx(6.5, abs=1e-6)
    assert v.params["MIS_TAKEOFF_ALT"] == pytest.approx(6.5)
