"""Tests of the embedded simulated vehicle (mission/vehicle*.py).

Clients are independent of the vehicle's code: mavsdk's GCS-side MissionRawAsync (the MAVSDK C++
library) and raw pymavlink messages written here. Expected values come from the MAVLink spec,
the field notes (ArduPilot / PX4 behaviour) or independent arithmetic (flat-earth geometry with
WGS84 radii, leg times from distance / speed), never from the vehicle itself.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import asyncio
import json
import math
import socket
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink import mavutil

from mission.vehicle.sim import Vehicle, parse_listen
from mission.vehicle.kinematics import Kinematics, SpeedLimits
from mission.vehicle.personality import Countermeasure
from planner.errors import VehicleError

pytestmark = pytest.mark.timeout(60)

MAV_MISSION_ACCEPTED, MAV_MISSION_UNSUPPORTED, MAV_MISSION_NO_SPACE = 0, 3, 4
MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_OPERATION_CANCELLED = 13, 15
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF = 16, 21, 22
DO_SET_RELAY, DO_SET_SERVO, DO_SET_ACTUATOR = 181, 183, 187
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)


# ------------------------------------------------------------------------------------ helpers
class Gcs:
    """A minimal pymavlink ground station written for these tests."""

    def __init__(self, url: str, key: bytes | None = None, sysid: int = 255):
        self.c = mavutil.mavlink_connection(url, source_system=sysid, source_component=190)
        self.texts: list = []   # STATUSTEXTs that came while waiting for something else
        if key is not None:
            self.c.setup_signing(key, sign_outgoing=True)
        self.heartbeat()

    def heartbeat(self) -> None:
        self.c.mav.heartbeat_send(6, 8, 0, 0, 0)

    def recv(self, types, timeout: float = 2.0, cond=None):
        """The next message of ``types`` (meeting ``cond``); a STATUSTEXT passed on the way is
        kept for :func:`statustexts` (a vehicle often says why right next to its ACK)."""
        want = {types} if isinstance(types, str) else (set(types) if types is not None else None)
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            m = self.c.recv_match(blocking=True, timeout=left)
            if m is None:
                continue
            t = m.get_type()
            if want is None or t in want:
                if cond is None or cond(m):
                    return m
            elif t == "STATUSTEXT":
                self.texts.append(m)
        return None

    def command(self, cmd: int, *params: float, timeout: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.c.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def upload(self, items, mission_type: int = 0, timeout: float = 3.0):
        """items: (frame, command, p1, p2, p3, p4, x, y, z); returns (ack, request types seen)."""
        self.c.mav.mission_count_send(1, 1, len(items), mission_type)
        kinds = []
        while True:
            m = self.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], timeout)
            if m is None or m.get_type() == "MISSION_ACK":
                return m, kinds
            kinds.append(m.get_type())
            f, c, p1, p2, p3, p4, x, y, z = items[m.seq]
            self.c.mav.mission_item_int_send(1, 1, m.seq, f, c, 0, 1, p1, p2, p3, p4, x, y, z, 0)

    def download(self):
        self.c.mav.mission_request_list_send(1, 1, 0)
        count = self.recv("MISSION_COUNT").count
        out = []
        for seq in range(count):
            self.c.mav.mission_request_int_send(1, 1, seq, 0)
            out.append(self.recv("MISSION_ITEM_INT", cond=lambda m, s=seq: m.seq == s))
        self.c.mav.mission_ack_send(1, 1, 0, 0)
        return out

    def close(self) -> None:
        self.c.close()


@contextmanager
def running(wait_ready: bool = True, **kw):
    kw = {**FAST, **kw}
    v = Vehicle("udpin:127.0.0.1:0", **kw).start()
    gcs = []
    try:
        def connect(key=None):
            g = Gcs(v.connect_url, key)
            gcs.append(g)
            return g
        if wait_ready:
            assert v.wait(lambda s: s.system_status >= 3, 3.0)
        yield v, connect
    finally:
        for g in gcs:
            g.close()
        v.stop()
    assert v.errors == []


def statustexts(g: Gcs, seconds: float) -> list[tuple[int, str]]:
    """(severity, text) of the STATUSTEXTs received for ``seconds``, chunks (MAVLink 2 ``id`` /
    ``chunk_seq``, a text is complete at a chunk shorter than 50 characters) reassembled."""
    out, parts = [], {}
    kept, g.texts = list(getattr(g, "texts", ())), []
    end = time.monotonic() + seconds
    while kept or (left := end - time.monotonic()) > 0:
        m = kept.pop(0) if kept else g.c.recv_match(type="STATUSTEXT", blocking=True, timeout=left)
        if m is None:
            continue
        if not m.id:
            out.append((m.severity, m.text))
            continue
        parts.setdefault(m.id, []).append(m.text)
        if len(m.text) < 50:
            out.append((m.severity, "".join(parts.pop(m.id))))
    return out


def wp(lat: float, lon: float, alt: float, cmd: int = NAV_WAYPOINT, frame: int = 6):
    return (frame, cmd, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt)


def do(cmd: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0):
    return (2, cmd, p1, p2, p3, p4, 0, 0, 0.0)


def local_en(lat, lon, lat0, lon0):
    """Flat-earth east/north (m) with the WGS84 meridian and prime-vertical radii at lat0."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(lat0)) ** 2
    m_rad = a * (1 - e2) / (1 - e2 * s) ** 1.5
    n_rad = a / math.sqrt(1 - e2 * s)
    return (math.radians(lon - lon0) * n_rad * math.cos(math.radians(lat0)),
            math.radians(lat - lat0) * m_rad)


def seg_dist(p, a, b):
    ab = [bi - ai for ai, bi in zip(a, b)]
    ap = [pi - ai for ai, pi in zip(a, p)]
    L2 = sum(c * c for c in ab)
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, sum(x * y for x, y in zip(ab, ap)) / L2))
    return math.dist(p, [ai + t * c for ai, c in zip(a, ab)])


def mavsdk_roundtrip(v: Vehicle, sizes, make_items, over_capacity=None):
    """Upload/download with mavsdk's MissionRawAsync; returns {size: downloaded items}."""
    import mavsdk
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync, MissionRawError

    mavsdk.log_subscribe(lambda *a: True)

    async def go():
        out = {}
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(v.mavsdk_url)
            system = await sdk.first_autopilot(timeout_s=5.0)
            assert system is not None
            mr = MissionRawAsync(system)
            for n in sizes:
                await mr.upload_mission(make_items(n))
                out[n] = await mr.download_mission()
            if over_capacity is not None:
                with pytest.raises(MissionRawError) as err:
                    await mr.upload_mission(make_items(over_capacity))
                out["error"] = err.value.result
                out["after"] = await mr.download_mission()
        return out
    return asyncio.run(go())


# ------------------------------------------------------------------------------------ transfer
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_upload_download_1_10_1000(autopilot):
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawResult

    def make(n):  # alternate frames 6 and 3, altitudes off the cm grid
        return [MissionItem(i, 6 if i % 2 else 3, NAV_WAYPOINT, int(i == 0), 1, 0.0, 0.0, 0.0, 0.0,
                            int((47.0 + i * 1e-5) * 1e7), int(8.0 * 1e7), 10.0 + 0.013 * i, 0)
                for i in range(n)]

    with running(autopilot=autopilot, capacity=1000) as (v, _):  # default: 650 ArduPilot
        home = v.autopilot.home
        t0 = time.monotonic()
        got = mavsdk_roundtrip(v, [1, 10, 1000], make, over_capacity=1001)
        elapsed = time.monotonic() - t0
    assert elapsed < 15
    for n in (1, 10, 1000):
        sent, back = make(n), got[n]
        assert len(back) == n
        for s, b in zip(sent, back):
            assert b.seq == s.seq and b.command == NAV_WAYPOINT
            if autopilot == "ardupilot" and s.seq == 0:  # item 0 is home, reported AMSL in frame 0
                assert (b.frame, b.x, b.y) == (0, round(home[0] * 1e7), round(home[1] * 1e7))
                assert b.z == pytest.approx(home[2], abs=1e-3)
                continue
            assert (b.x, b.y) == (s.x, s.y)
            if autopilot == "ardupilot":  # frames without _INT, altitude in cm
                assert b.frame == 3
                # ArduPilot: int32 cm = (float) z * 100.0f, truncated as C does
                cm = int(np.float32(s.z) * np.float32(100.0))
                assert b.z == pytest.approx(cm / 100, abs=2e-4)
                assert abs(b.z - s.z) < 0.0101
            else:  # PX4: frames with _INT, altitude as sent
                assert b.frame == 6
                assert b.z == pytest.approx(s.z, abs=1e-4)
    # NO_SPACE over capacity keeps the old mission (field notes: ArduPilot / PX4 limits)
    assert got["error"] == MissionRawResult.TOO_MANY_MISSION_ITEMS
    assert len(got["after"]) == 1000 and got["after"][999].x == make(1000)[999].x


def test_no_space_over_capacity_keeps_old_mission():
    with running(capacity=12) as (v, connect):
        g = connect()
        old = [wp(0, 0, 0)] + [wp(47 + i * 1e-4, 8, 20) for i in range(1, 12)]
        ack, kinds = g.upload(old)
        assert ack.type == MAV_MISSION_ACCEPTED and set(kinds) == {"MISSION_REQUEST"}  # ArduPilot
        ack, kinds = g.upload([wp(48, 9, 30)] * 13)
        assert ack.type == MAV_MISSION_NO_SPACE and kinds == []
        back = g.download()
        assert [m.x for m in back[1:]] == [x[6] for x in old[1:]]


def test_boot_refuses_missions_then_standby():
    with running(wait_ready=False, boot_seconds=0.8, prearm_seconds=0.8) as (v, connect):
        g = connect()
        g.c.mav.command_long_send(1, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE HEARTBEAT
        hb = g.recv("HEARTBEAT")
        assert hb.system_status == 1 and hb.autopilot == 3 and hb.type == 2
        ack, kinds = g.upload([wp(0, 0, 0), wp(47, 8, 10)])
        assert ack.type == MAV_MISSION_NO_SPACE and kinds == []
        assert v.wait(lambda s: s.system_status == 3, 2.0)
        hb = g.recv("HEARTBEAT", cond=lambda m: m.system_status == 3, timeout=2.5)
        assert hb is not None
        ack, _ = g.upload([wp(0, 0, 0), wp(47, 8, 10)])
        assert ack.type == MAV_MISSION_ACCEPTED
        assert g.recv("STATUSTEXT", cond=lambda m: "Flight plan received" in m.text) is not None


@pytest.mark.parametrize("autopilot,refusal", [("ardupilot", FAILED), ("px4", TEMP_REJECTED)])
def test_arm_refused_during_prearm_then_accepted(autopilot, refusal):
    with running(autopilot=autopilot, prearm_seconds=0.6) as (v, connect):
        g = connect()
        t_start = time.monotonic()
        ack = g.command(400, 1)
        assert ack.result == refusal and not v.state().armed
        texts = statustexts(g, 0.5)  # the reasons follow the ACK (queued, as recorded)
        refusals = [(sev, t) for sev, t in texts if t.startswith(("Arm", "PreArm"))]
        if autopilot == "ardupilot":  # ArduCopter 4.7's own texts (flightlogs), severity CRITICAL
            assert refusals and all(sev == 2 for sev, _ in refusals)
            assert {t for _, t in refusals} <= {
                "Arm: Accels inconsistent", "Arm: Gyros inconsistent", "Arm: AHRS: waiting for home",
                "Arm: Need Position Estimate", "PreArm: Need Position Estimate"}
        else:  # 51 characters: two STATUSTEXT chunks, reassembled
            assert [t for _, t in refusals] == ["Arming denied: Resolve system health failures first"]
        deadline = t_start + 3.0
        while (ack := g.command(400, 1)).result != ACCEPTED and time.monotonic() < deadline:
            time.sleep(0.05)  # clients must retry, as on a real vehicle
        assert ack.result == ACCEPTED
        assert g.recv("HEARTBEAT", cond=lambda m: m.base_mode & 128, timeout=2.5) is not None
        assert g.command(400, 0).result == ACCEPTED and not v.state().armed


def test_protocol_errors_and_mission_types():
    with running(upload_timeout=0.4, request_resend=0.1) as (v, connect):
        g = connect()
        assert g.upload([wp(0, 0, 0), wp(47, 8, 10), wp(47.001, 8, 10)])[0].type == 0
        # wrong seq: INVALID_SEQUENCE and the transfer stays open
        g.c.mav.mission_count_send(1, 1, 2, 0)
        assert g.recv("MISSION_REQUEST").seq == 0
        g.c.mav.mission_item_int_send(1, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 1, 1, 5, 0)
        assert g.recv("MISSION_ACK").type == MAV_MISSION_INVALID_SEQUENCE
        for seq in (0, 1):
            g.c.mav.mission_item_int_send(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, 470000000, 80000000, 5, 0)
        assert g.recv("MISSION_ACK").type == MAV_MISSION_ACCEPTED
        # an idle upload is re-requested, then cancelled; the old mission stays
        g.c.mav.mission_count_send(1, 1, 5, 0)
        t0 = time.monotonic()
        first = g.recv("MISSION_REQUEST")
        again = g.recv("MISSION_REQUEST", timeout=1.0)
        assert first.seq == again.seq == 0
        assert g.recv("MISSION_ACK", timeout=2.0).type == MAV_MISSION_OPERATION_CANCELLED
        assert 0.3 < time.monotonic() - t0 < 1.5
        assert len(g.download()) == 2
        # fence and rally are stores of their own: a waypoint is no fence item (ArduPilot:
        # UNSUPPORTED, the command is not a fence command), an empty rally list is served empty
        g.c.mav.mission_count_send(1, 1, 1, 1)
        assert g.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT"],
                      cond=lambda m: m.mission_type == 1) is not None
        g.c.mav.mission_item_int_send(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 470000000, 80000000, 0, 1)
        ack = g.recv("MISSION_ACK", cond=lambda m: m.mission_type == 1)
        assert (ack.type, ack.mission_type) == (MAV_MISSION_UNSUPPORTED, 1)
        g.c.mav.mission_request_list_send(1, 1, 2)
        count = g.recv("MISSION_COUNT", cond=lambda m: m.mission_type == 2)
        assert (count.count, count.mission_type) == (0, 2)
        assert len(g.download()) == 2          # the mission is untouched
        # set current: message and command; out of range -> FAILED (MAVLink spec)
        g.c.mav.mission_set_current_send(1, 1, 1)
        assert g.recv("MISSION_CURRENT", cond=lambda m: m.seq == 1) is not None
        assert g.command(224, 9).result == FAILED
        assert g.command(31999).result == UNSUPPORTED
        # clear: ArduPilot keeps only home (count 1)
        g.c.mav.mission_clear_all_send(1, 1, 0)
        assert g.recv("MISSION_ACK").type == MAV_MISSION_ACCEPTED
        back = g.download()
        assert len(back) == 1 and back[0].frame == 0 and back[0].z == pytest.approx(v.autopilot.home[2])


def test_px4_requests_int_after_first_item_int():
    with running(autopilot="px4") as (v, connect):
        g = connect()
        ack, kinds = g.upload([wp(47, 8, 10), wp(47.001, 8, 10), wp(47.002, 8, 10)])
        assert ack.type == 0
        assert kinds == ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_INT"]
        back = g.download()
        assert [m.x for m in back] == [470000000, 470010000, 470020000]  # item 0 is a normal item


# ------------------------------------------------------------------------------------ flight
def collect_flight(g: Gcs, until, timeout: float = 15.0, on_msg=None):
    msgs = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = g.recv(["MISSION_ITEM_REACHED", "GLOBAL_POSITION_INT", "STATUSTEXT", "NAMED_VALUE_INT",
                    "MISSION_CURRENT", "HEARTBEAT", "COMMAND_ACK"], timeout=0.5)
        if m is None:
            continue
        msgs.append(m)
        if on_msg is not None:
            on_msg(m)
        if until(m):
            break
    return msgs


def test_full_flight_ardupilot():
    speedup = 25.0  # enough position samples per leg on a busy machine
    with running(speedup=speedup) as (v, connect):
        lat0, lon0, _ = v.autopilot.home
        d = 1e-3
        A, B, C = (lat0 + d, lon0, 20.0), (lat0 + d, lon0 + d, 30.0), (lat0, lon0 + d, 20.0)
        items = [wp(0, 0, 0), wp(lat0, lon0, 20, NAV_TAKEOFF), wp(*A), do(DO_SET_RELAY, 0, 1),
                 wp(*B), wp(*C), do(DO_SET_RELAY, 0, 0), wp(lat0, lon0, 0, NAV_LAND)]
        nav = [1, 2, 4, 5, 7]
        g = connect()
        # ArduCopter streams nothing unasked: ask as a GCS must (50 Hz positions, 10 Hz current)
        assert g.command(511, 33, 20_000).result == ACCEPTED
        assert g.command(511, 42, 100_000).result == ACCEPTED
        assert g.upload(items)[0].type == 0
        assert g.recv("STATUSTEXT", cond=lambda m: "Flight plan received" in m.text) is not None
        assert g.command(176, 1, 4).result == ACCEPTED  # GUIDED
        assert g.command(400, 1).result == ACCEPTED
        assert g.command(300).result == ACCEPTED  # MISSION_START -> AUTO
        sent = []

        def on_msg(m):  # switch relay 1 by COMMAND_LONG while flying to C (ACK collected below)
            if m.get_type() == "MISSION_CURRENT" and m.seq == 5 and not sent:
                sent.append(g.c.mav.command_long_send(1, 1, DO_SET_RELAY, 0, 1, 1, 0, 0, 0, 0, 0))
        t0 = time.monotonic()
        msgs = collect_flight(g, lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128
                              and time.monotonic() - t0 > 0.3, on_msg=on_msg)
    reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == nav  # NAV items only, each once, in order
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == DO_SET_RELAY]
    assert len(sent) == 1 and [m.result for m in acks] == [ACCEPTED]
    # positions stay on the straight legs (independent flat-earth geometry)
    pts = [(*local_en(m.lat / 1e7, m.lon / 1e7, lat0, lon0), m.relative_alt / 1000)
           for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    P = [(0, 0, 0), (0, 0, 20)] + [(*local_en(p[0], p[1], lat0, lon0), p[2]) for p in (A, B, C)] \
        + [(0, 0, 20), (0, 0, 0)]
    assert len(pts) > 50
    assert max(min(seg_dist(p, P[i], P[i + 1]) for i in range(len(P) - 1)) for p in pts) < 0.5
    for a, b in zip(P[2:5], P[3:6]):  # samples strictly inside every horizontal leg
        inside = [p for p in pts if seg_dist(p, a, b) < 0.5 and math.dist(p, a) > 10 and math.dist(p, b) > 10]
        assert len(inside) >= 3
    # actuator records: DO item at A (leg to B), the command during the leg to C, DO item before LAND
    log = v.actuator_log
    assert [(r.kind, r.index, r.value, r.source, r.seq, r.item_seq) for r in log] == [
        ("relay", 0, 1.0, "mission", 4, 3), ("relay", 1, 1.0, "command", 5, None),
        ("relay", 0, 0.0, "mission", 7, 6)]
    e, n = local_en(log[0].lat, log[0].lon, lat0, lon0)
    assert math.dist((e, n, log[0].relative_alt), P[2]) < 0.5
    # flight time: sum of leg times max(h / 10, |dz| / 3), in sim seconds
    legs = [max(math.hypot(b[0] - a[0], b[1] - a[1]) / 10, abs(b[2] - a[2]) / 3) for a, b in zip(P, P[1:])]
    t_auto = [e.sim_time for e in v.event_log if e.kind == "MODE" and e.text == "AUTO"]
    t_land = [e.sim_time for e in v.event_log if e.kind == "LANDED"]
    assert len(t_auto) == 1 and len(t_land) == 1
    assert t_land[0] - t_auto[0] == pytest.approx(sum(legs), abs=0.01)
    st_ = v.state()
    # ArduCopter disarmed after the landing resets the mission to item 1, still ACTIVE in AUTO
    assert not st_.armed and st_.landed and (st_.current_seq, st_.mission_state) == (1, 3)
    assert math.hypot(*local_en(st_.lat, st_.lon, lat0, lon0)) < 0.01


def test_guided_takeoff_and_rtl():
    with running(speedup=40) as (v, connect):
        g = connect()
        assert g.command(400, 1).result == ACCEPTED
        assert g.command(NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15).result == FAILED  # STABILIZE
        g.c.mav.set_mode_send(1, 1, 4)  # SET_MODE message, GUIDED
        assert g.recv("COMMAND_ACK", cond=lambda m: m.command == 11).result == ACCEPTED
        assert g.command(NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15).result == ACCEPTED
        assert v.wait(lambda s: abs(s.relative_alt - 15) < 1e-6, 3.0)
        assert g.command(176, 1, 99).result == FAILED  # no such ArduCopter mode
        assert g.command(176, 1, 6).result == ACCEPTED  # RTL: home, land, disarm
        assert v.wait(lambda s: not s.armed and s.landed, 5.0)
        kinds = [e.kind for e in v.event_log]
        assert kinds.index("TAKEOFF_DONE") < kinds.index("LANDED") < kinds.index("DISARMED")


def test_px4_takeoff_is_amsl_then_hold():
    with running(autopilot="px4", speedup=40) as (v, connect):
        g = connect()
        assert g.command(NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 12).result == FAILED
        assert g.command(400, 1).result == ACCEPTED
        home_alt = v.autopilot.home[2]
        assert g.command(NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home_alt + 12).result == ACCEPTED
        hb = g.recv("HEARTBEAT", cond=lambda m: m.custom_mode == (4 << 16) | (3 << 24), timeout=3)
        assert hb is not None  # AUTO.LOITER once there
        assert v.state().relative_alt == pytest.approx(12, abs=1e-6)
        assert g.command(176, 1, 4, 6).result == ACCEPTED  # AUTO.LAND
        assert v.wait(lambda s: not s.armed, 3.0)
        assert g.command(400, 1).result == FAILED  # LAND is not armable
        assert g.command(176, 1, 4, 3).result == ACCEPTED and g.command(400, 1).result == ACCEPTED
        assert g.command(NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == ACCEPTED
        assert v.wait(lambda s: s.mode == "HOLD", 3.0) and v.state().relative_alt == pytest.approx(2.5)


def test_px4_relay_servo_unsupported_actuator_accepted():
    with running(autopilot="px4") as (v, connect):
        g = connect()
        good = [wp(47, 8, 10, NAV_TAKEOFF), wp(47.001, 8, 10), do(DO_SET_ACTUATOR, 0.5, math.nan,
                math.nan, math.nan)]
        assert g.upload(good)[0].type == 0
        assert g.command(DO_SET_RELAY, 0, 1).result == UNSUPPORTED
        assert g.command(DO_SET_SERVO, 5, 1900).result == UNSUPPORTED
        assert g.command(DO_SET_ACTUATOR, 0.7, math.nan, math.nan, math.nan, math.nan, math.nan, 0).result == ACCEPTED
        assert g.command(DO_SET_ACTUATOR, 2.0).result == DENIED  # outside -1..1
        ack, _ = g.upload([wp(47, 8, 10, NAV_TAKEOFF), do(DO_SET_RELAY, 0, 1)])
        assert ack.type == MAV_MISSION_UNSUPPORTED
        ack, _ = g.upload([wp(47, 8, 10, NAV_TAKEOFF), do(DO_SET_SERVO, 5, 1900)])
        assert ack.type == MAV_MISSION_UNSUPPORTED
        assert [m.command for m in g.download()] == [NAV_TAKEOFF, NAV_WAYPOINT, DO_SET_ACTUATOR]
        assert [(r.kind, r.index, r.value, r.source) for r in v.actuator_log] == [
            ("actuator", 1, pytest.approx(0.7), "command")]


def test_attack_and_detection_px4():
    calls = []

    def attack(seq, sim_time):
        calls.append((seq, sim_time))
        return seq in (3, 5)

    with running(autopilot="px4", speedup=25, attack=attack) as (v, connect):
        lat0, lon0, _ = v.autopilot.home
        d = 1e-3
        items = [wp(lat0, lon0, 20, NAV_TAKEOFF), wp(lat0 + d, lon0, 20),
                 do(DO_SET_ACTUATOR, 1.0, math.nan, math.nan, math.nan), wp(lat0 + d, lon0 + d, 20),
                 do(DO_SET_ACTUATOR, -1.0, math.nan, math.nan, math.nan), wp(lat0, lon0 + d, 20),
                 wp(lat0, lon0, 0, NAV_LAND)]
        g = connect()
        assert g.upload(items)[0].type == 0
        assert g.command(400, 1).result == ACCEPTED
        assert g.command(176, 1, 4, 4).result == ACCEPTED  # PX4 AUTO.MISSION
        def on_msg(m):  # leg 5 is attacked with the countermeasure off: switch it on by command
            if m.get_type() == "STATUSTEXT" and m.text == "ATTACK seq=5":
                g.c.mav.command_long_send(1, 1, DO_SET_ACTUATOR, 0, 1.0, math.nan, math.nan,
                                          math.nan, math.nan, math.nan, 0)
        msgs = collect_flight(g, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 6,
                              on_msg=on_msg)
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"
             and m.text.split(" ")[0] in ("ATTACK", "DETECTED")]
    assert texts == ["ATTACK seq=3", "DETECTED seq=3", "ATTACK seq=5", "DETECTED seq=5"]
    named = [(m.name, m.value) for m in msgs if m.get_type() == "NAMED_VALUE_INT"]
    assert named == [("ATTACK", 3), ("DETECT", 3), ("ATTACK", 5), ("DETECT", 5)]
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == DO_SET_ACTUATOR]
    assert [m.result for m in acks] == [ACCEPTED]
    assert [c[0] for c in calls] == [0, 1, 3, 5, 6]  # once per NAV leg, in order
    assert all(t1 < t2 for (_, t1), (_, t2) in zip(calls, calls[1:]))
    ev = [(e.kind, e.seq) for e in v.event_log if e.kind in ("ATTACK", "DETECTED", "REACHED")]
    assert ev.index(("DETECTED", 5)) < ev.index(("REACHED", 5))
    cmd = [r for r in v.actuator_log if r.source == "command"]
    assert len(cmd) == 1 and cmd[0].seq == 5


def test_attack_without_countermeasure_is_not_detected():
    with running(speedup=50, attack=lambda seq, t: True,
                 countermeasure=Countermeasure("servo", 9)) as (v, connect):
        lat0, lon0, _ = v.autopilot.home
        items = [wp(0, 0, 0), wp(lat0, lon0, 10, NAV_TAKEOFF), do(DO_SET_RELAY, 0, 1),
                 wp(lat0 + 5e-4, lon0, 10), do(DO_SET_SERVO, 9, 1900), wp(lat0, lon0, 10)]
        g = connect()
        assert g.upload(items)[0].type == 0
        g.command(176, 1, 4)
        g.command(400, 1)
        g.command(300)
        assert v.wait(lambda s: s.mission_state == 5, 5.0)
    ev = [(e.kind, e.seq) for e in v.event_log if e.kind in ("ATTACK", "DETECTED")]
    assert ev == [("ATTACK", 1), ("ATTACK", 3), ("ATTACK", 5), ("DETECTED", 5)]  # relay is not it


# ------------------------------------------------------------------------------------ signing
def test_signing_ignores_unsigned_and_wrong_key():
    key = bytes(range(32))
    with running(signing_key=key) as (v, connect):
        plain, wrong, good = connect(), connect(bytes(32)), connect(key)
        assert plain.command(512, 148, timeout=0.6) is None
        assert wrong.command(512, 148, timeout=0.6) is None
        assert v.rejected_packets >= 4  # heartbeats + commands of both
        ack = good.command(512, 148)
        assert ack is not None and ack.result == ACCEPTED
        ver = good.recv("AUTOPILOT_VERSION")
        assert ver is not None and ver._signed  # signed with our key, checked by pymavlink
        assert ver.get_header().incompat_flags & 1


# ------------------------------------------------------------------------------------ misc
def test_message_interval_relay_status_and_json(tmp_path):
    with running() as (v, connect):
        g = connect()
        assert g.command(511, 376, 50_000).result == ACCEPTED
        assert g.command(511, 999_999, 50_000).result == FAILED
        assert g.command(DO_SET_RELAY, 2, 1).result == ACCEPTED
        assert g.command(DO_SET_RELAY, 9, 1).result == FAILED  # unconfigured relay (ArduPilot)
        rs = g.recv("RELAY_STATUS", cond=lambda m: m.on & 4)
        assert rs is not None and rs.present == 0b111111
        assert g.command(DO_SET_SERVO, 3, 1500).result == FAILED  # a motor output
        assert g.command(DO_SET_SERVO, 9, 1900).result == ACCEPTED
        path = tmp_path / "log.json"
        v.dump_logs(path)
    data = json.loads(path.read_text())
    assert [(r["kind"], r["index"], r["value"]) for r in data["actuator_log"]] == [
        ("relay", 2, 1.0), ("servo", 9, 1900.0)]
    assert data["countermeasure"] == {"kind": "relay", "index": 0}


def vehicle_threads():
    return [t for t in threading.enumerate() if t.name.startswith("vehicle-")]


def test_lifecycle_tcp_run_and_errors():
    before = len(vehicle_threads())
    v = Vehicle("tcpin:127.0.0.1:0", **FAST).start()
    try:
        tcp = Gcs(v.connect_url)
        assert tcp.recv("HEARTBEAT", timeout=2.5).autopilot == 3
        tcp.close()
        with pytest.raises(VehicleError, match="cannot listen"):
            Vehicle(f"tcpin:127.0.0.1:{v.port}").start()
    finally:
        v.stop()
    assert len(vehicle_threads()) == before
    # run() in a thread of ours, stopped from outside
    r = Vehicle("udpin:127.0.0.1:0", **FAST)
    t = threading.Thread(target=r.run)
    t.start()
    assert r.wait(lambda s: s.system_status == 3, 2.0)
    r.stop()
    t.join(2.0)
    assert not t.is_alive()
    with pytest.raises(VehicleError, match="loopback"):
        parse_listen("udpin:0.0.0.0:14560")
    with pytest.raises(VehicleError, match="must listen"):
        parse_listen("udpout:127.0.0.1:14560")
    assert parse_listen("udp://:14540") == ("udpin", "127.0.0.1", 14540)
    assert (Vehicle().capacity, Vehicle(autopilot="px4").capacity) == (650, 65534)
    with pytest.raises(VehicleError, match="px5"):
        Vehicle(autopilot="px5")
    with pytest.raises(VehicleError, match="home"):
        Vehicle(home=(47.0, 8.0))
    with pytest.raises(VehicleError, match="32 bytes"):
        Vehicle(signing_key=b"short")
    # the port is really free again
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.close()


# ------------------------------------------------------------------------------------ kinematics
leg = st.tuples(*[st.floats(-500, 500, allow_nan=False)] * 2, st.floats(0, 120, allow_nan=False))


@settings(max_examples=60, deadline=None)
@given(targets=st.lists(leg, min_size=1, max_size=6),
       steps=st.lists(st.floats(0.001, 20.0, allow_nan=False), min_size=1, max_size=40),
       vh=st.floats(0.5, 30), vv=st.floats(0.5, 10))
def test_kinematics_legs_end_exactly_whatever_the_steps(targets, steps, vh, vv):
    k = Kinematics(limits=SpeedLimits(vh, vv))
    queue = list(targets)
    done = []

    def on_done(tag):
        done.append((tag, k.time, k.position))
        if queue:
            k.goto(queue.pop(0), len(done))
    k.goto(queue.pop(0), 0)
    expected_t, pos = [], (0.0, 0.0, 0.0)
    for tgt in targets:  # independent: leg time = max(horizontal / vh, vertical / vv)
        h = math.hypot(tgt[0] - pos[0], tgt[1] - pos[1])
        expected_t.append((expected_t[-1] if expected_t else 0.0) + max(h / vh, abs(tgt[2] - pos[2]) / vv))
        pos = tgt
    total = 0.0
    for s in steps:
        k.step(s, on_done)
        total += s
        assert k.time == pytest.approx(total, rel=1e-9)
    n_done = sum(1 for t in expected_t if t <= total * (1 - 1e-9))
    assert n_done <= len(done) <= len(targets)
    for (tag, t, p), t_exp, tgt in zip(done, expected_t, targets):
        assert t == pytest.approx(t_exp, rel=1e-9, abs=1e-9)
        assert p == pytest.approx(tgt, abs=1e-9)
    if len(done) < len(targets):  # still flying: on the segment of the current leg
        a = done[-1][2] if done else (0.0, 0.0, 0.0)
        assert seg_dist(k.position, a, targets[len(done)]) < 1e-6


# ------------------------------------------------------------------------------------ brain only
class FakeSink:
    def __init__(self):
        self.reached, self.texts, self.named, self.current_changes = [], [], [], 0

    def statustext(self, severity, text):
        self.texts.append(text)

    def named_int(self, name, value):
        self.named.append((name, value))

    def item_reached(self, seq):
        self.reached.append(seq)

    def mission_current_changed(self):
        self.current_changes += 1


def item(seq, cmd, lat=0.0, lon=0.0, z=0.0, p1=0.0, p2=0.0, frame=6):
    from mission.vehicle.personality import StoredItem
    return StoredItem(seq, frame, cmd, 0, 1, p1, p2, 0.0, 0.0, int(round(lat * 1e7)),
                      int(round(lon * 1e7)), z, 0)


def test_autopilot_jump_hold_speed_rtl_loiter_without_network():
    from mission.vehicle.autopilot import Autopilot
    from mission.vehicle.personality import ARDUPILOT

    sink = FakeSink()
    ap = Autopilot(ARDUPILOT, sink, boot_seconds=0, prearm_seconds=0)
    ap.wall_elapsed = 1.0
    lat0, lon0, _ = ap.home
    A, B = (lat0 + 5e-4, lon0), (lat0 + 5e-4, lon0 + 5e-4)
    ap.replace_mission([item(0, 16), item(1, NAV_TAKEOFF, z=10), item(2, 16, *A, 10, p1=5.0),
                        item(3, 177, p1=2, p2=1), item(4, 178, p1=1, p2=5.0), item(5, 16, *B, 10),
                        item(6, 20)])
    assert ap.set_mode(ARDUPILOT.mode("AUTO")) and ap.arm(True)[0] == ACCEPTED
    ap.advance(10.0)
    assert ap.clear_mission() is False  # being flown
    assert ap.arm(False)[0] == FAILED  # in the air
    for _ in range(400):
        ap.advance(0.37)
    assert sink.reached == [1, 2, 2, 5, 6]  # DO_JUMP repeated the leg to A (with its hold) once
    # independent time: climb 10/3, A at 10 m/s, 2 holds of 5 s, B and home at 5 m/s, descent 10/3
    eA = local_en(*A, lat0, lon0)
    eB = local_en(*B, lat0, lon0)
    t = 10 / 3 + math.hypot(*eA) / 10 + 5 + 5 + math.dist(eA, eB) / 5 + math.hypot(*eB) / 5 + 10 / 3
    landed = [e.sim_time for e in ap.event_log if e.kind == "LANDED"]
    assert landed == [pytest.approx(t, rel=1e-4)]
    # disarmed after the landing: ArduCopter resets the mission to item 1 (ACTIVE in AUTO)
    assert not ap.armed and ap.on_ground and (ap.current, ap.mission_state()) == (1, 3)
    assert sink.texts[-1] == "Mission: 1 Takeoff"
    # LOITER_UNLIM: reached on arrival, mission complete, still flying; a forced disarm drops it
    ap.replace_mission([item(0, 16), item(1, NAV_TAKEOFF, z=10), item(2, 17, *A, 10)])
    assert ap.mission_start(0, 0)[0] == FAILED  # ArduCopter: disarmed
    assert ap.arm(True)[0] == ACCEPTED and ap.mission_start(0, 0)[0] == ACCEPTED
    ap.advance(100.0)
    assert sink.reached[-2:] == [1, 2] and ap.mission_state() == 5 and ap.armed
    assert not ap.on_ground and ap.position()[3] == pytest.approx(10)
    assert ap.clear_mission() is True
    assert ap.arm(False, force=True)[0] == ACCEPTED
    assert [e.kind for e in ap.event_log][-2:] == ["CRASH", "DISARMED"]


def test_cli_main_runs_until_ctrl_c_and_writes_log(tmp_path):
    import re
    import signal
    import subprocess
    import sys

    log = tmp_path / "sim.json"
    proc = subprocess.Popen([sys.executable, "-m", "mission.vehicle.sim", "--listen", "udpin:127.0.0.1:0",
                             "--autopilot", "px4", "--speedup", "5", "--boot-seconds", "0.05",
                             "--log", str(log)], cwd=os.path.dirname(os.path.dirname(__file__)),
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        url = re.search(r"connect with (udpout:127\.0\.0\.1:\d+)", line).group(1)
        g = Gcs(url)
        hb = g.recv("HEARTBEAT", timeout=2.5)
        assert hb.autopilot == 12 and hb.custom_mode == 3 << 16  # PX4 POSCTL
        assert g.command(DO_SET_ACTUATOR, 0.25, math.nan, math.nan, math.nan, math.nan,
                         math.nan, 0).result == ACCEPTED
        g.close()
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert proc.wait(5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    data = json.loads(log.read_text())
    assert data["autopilot"] == "px4"
    assert [(r["kind"], r["index"], r["source"]) for r in data["actuator_log"]] == [("actuator", 1, "command")]


def test_cli_main_refuses_non_loopback(capsys):
    from mission.vehicle.sim import main

    assert main(["--listen", "udpin:10.1.2.3:5"]) == 2
    err = capsys.readouterr().err
    assert "loopback" in err and len(err.strip().splitlines()) == 1


def test_tcp_client_that_hung_up_is_dropped():
    import socket

    from mission.vehicle.address import drop_closed_client

    class Conn:
        pass

    listen = socket.socket()
    listen.bind(("127.0.0.1", 0))
    a, b = socket.socketpair()
    try:
        a.setblocking(False)
        c = Conn()
        c.port, c.listen, c.fd = a, listen, a.fileno()
        assert not drop_closed_client(c) and c.port is a        # open, no data: kept
        b.sendall(b"x")
        assert not drop_closed_client(c) and c.port is a        # data waiting: kept
        a.recv(1)
        b.close()
        assert drop_closed_client(c)                             # EOF: back to listening
        assert c.port is None and c.fd == listen.fileno()
        assert not drop_closed_client(c)
    finally:
        listen.close()
        b.close()
