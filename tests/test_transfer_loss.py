"""Mission upload and download over a bad link (issue 20): the embedded ArduPilot vehicle behind
tests/frameproxy.py, which drops whole MAVLink frames at 30 % both ways (seeded).

- the frame proxy itself: whole frames, the rate, the seed, the cut;
- the vehicle's mission server behaves as ArduCopter 4.7 does under loss (field notes "Under
  frame loss", "Uploads at 30 % frame loss"; flightlog arducopter-5): re-request about once a
  second of *vehicle* time, INVALID_SEQUENCE for an item it has, MAV_MISSION_ERROR for a stray
  item, an idle upload cancelled 8 s after the last accepted item, a partial mission left;
- 20 uploads in a row of missions/simple.json's 9-item mission at 30 %, each verified and
  checked against what the vehicle stores; downloads at 30 %; the default timers at 30 %;
- the rules of mission.link.mission_transfer (timeouts, restarts, deadline, stray ERROR, the
  clean-up after a failed upload), each with one chosen loss.

The vehicle runs at speed-up 10 (its 1 s / 8 s timers are 0.1 / 0.8 s of wall time, as SITL's
speed-up makes them), the station with loopback-tuned timers (``FAST``) except where the
defaults are the point.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import pytest

from mission.link.connection import open_link
from mission.link.items import MissionItem, build_mission
from mission.link.mission_transfer import compare_items, download, upload
from mission.link.results import MissionResult
from mission.link.transfer_timing import RoundTrip, Timing
from mission.vehicle.sim import Vehicle
from planner.errors import TransferError
from planner.roadmap import load_roadmap

try:
    from frameproxy import FrameSplitter, TcpFrameProxy, decode, frame_proxy
    from lossproxy import free_udp_port
except ImportError:  # pragma: no cover
    from tests.frameproxy import FrameSplitter, TcpFrameProxy, decode, frame_proxy
    from tests.lossproxy import free_udp_port

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 10.0
VEHICLE = dict(speedup=SPEEDUP, boot_seconds=0.05, prearm_seconds=0.05)
FAST = dict(timeout=0.1, item_timeout=0.03)          # loopback-tuned station timers
MAV_MISSION_ERROR, MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_DENIED = 1, 13, 14
MAV_MISSION_OPERATION_CANCELLED = 15


@pytest.fixture(scope="module")
def mission():
    rm = load_roadmap(ROOT / "missions" / "simple.json")
    m = build_mission(rm, [rm.node_index("S"), rm.node_index("T")])
    assert len(m.items) == 9
    return m


def stored(v: Vehicle) -> list[MissionItem]:
    """What the vehicle holds, read from its own state (not over the lossy link)."""
    return [MissionItem(s.seq, s.frame, s.command, s.current, s.autocontinue, s.param1, s.param2, s.param3,
                        s.param4, s.x, s.y, s.z) for s in v.mission()]


def other_mission(mission) -> list[MissionItem]:
    """The same 9 items 1 m higher: a different mission of the same length."""
    return [MissionItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3,
                        i.param4, i.x, i.y, i.z + (1.0 if i.seq else 0.0)) for i in mission.items]


def is_msg(frame: bytes, mtype: str, **fields) -> bool:
    m = decode(frame)
    return m is not None and m.get_type() == mtype and all(getattr(m, k) == v for k, v in fields.items())


@pytest.fixture
def lossy():
    """(vehicle, proxy, link): ArduPilot personality on tcpin, 30 % frame loss both ways."""
    v = Vehicle("tcpin:127.0.0.1:0", **VEHICLE).start()
    proxy = TcpFrameProxy(v.port, drop=0.3, seed=20)
    link = open_link(proxy.url, heartbeat_timeout=10)
    try:
        yield v, proxy, link
    finally:
        link.close()
        proxy.close()
        v.stop()


class Gcs:
    """A bare pymavlink station straight to the vehicle (no loss), for the server's behaviour."""

    def __init__(self, url: str):
        self.c = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.c.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert self.c.wait_heartbeat(timeout=5) is not None

    def recv(self, types, timeout: float = 2.0):
        return self.c.recv_match(type=types, blocking=True, timeout=timeout)

    def item(self, seq: int, z: float = 20.0) -> None:
        self.c.mav.mission_item_int_send(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, -353620000 + seq, 1491650000, z, 0)

    def close(self) -> None:
        self.c.close()


# ------------------------------------------------------------------------------ the frame proxy
def test_frame_splitter_cuts_any_chunking_into_whole_frames():
    mav2 = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    from pymavlink.dialects.v10 import ardupilotmega as v1

    mav1 = v1.MAVLink(None, srcSystem=1, srcComponent=1)
    signer = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing, signer.signing.timestamp = bytes(32), True, 1
    frames = [mav2.heartbeat_encode(2, 3, 0, 0, 3).pack(mav2),
              mav2.mission_item_int_encode(1, 1, 3, 6, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3, 0).pack(mav2),
              mav1.heartbeat_encode(2, 3, 0, 0, 3).pack(mav1),                  # MAVLink 1: len + 8
              signer.mission_count_encode(1, 1, 9, 0).pack(signer)]             # signed: len + 12 + 13
    # MAVLink 2 trims trailing zero bytes: MISSION_COUNT (5) ends in mission_type 0, 4 are sent
    assert [len(f) for f in frames] == [9 + 12, 37 + 12, 9 + 8, 4 + 12 + 13]
    stream = b"\x00\xfd\x01noise" + b"".join(frames) + b"\xfe"
    for step in (1, 3, 7, len(stream)):
        split, out = FrameSplitter(), []
        for i in range(0, len(stream), step):
            out += split.feed(stream[i:i + step])
        assert out == frames and split.garbage == 8 and bytes(split.buf) == b"\xfe"


def _echo_pair(proxy_kind: str, drop: float, seed: int, n: int, cut_between: tuple[int, int] | None = None):
    """Send ``n`` numbered frames GCS -> vehicle through a frame proxy (TCP); the vehicle side's
    received sequence numbers (frame seq field, 0..255 wrapping, so the payload carries i)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    got: list[int] = []
    done = threading.Event()

    def vehicle():
        conn, _ = srv.accept()
        split = FrameSplitter()
        conn.settimeout(2.0)
        try:
            while not done.is_set():
                data = conn.recv(65536)
                if not data:
                    break
                for f in split.feed(data):
                    got.append(decode(f).seq)             # MISSION_ITEM_INT's seq = our counter
        except OSError:
            pass
        conn.close()

    t = threading.Thread(target=vehicle, daemon=True)
    t.start()
    proxy = frame_proxy(srv.getsockname()[1], kind=proxy_kind, drop=drop, seed=seed)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    c = socket.create_connection(("127.0.0.1", proxy.port))
    try:
        for i in range(n):
            if cut_between and i in cut_between:
                time.sleep(0.2)                   # what was sent before has gone through
                proxy.cut_for(3600 if i == cut_between[0] else 0)
            frame = mav.mission_item_int_encode(1, 1, i, 6, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3, 0).pack(mav)
            for k in range(0, len(frame), 5):   # the stream cut across frame boundaries
                c.sendall(frame[k:k + 5])
            time.sleep(0.0002)
        time.sleep(0.3)
    finally:
        done.set()
        c.close()
        t.join(3)
        proxy.close()
        srv.close()
    return got, proxy


def test_tcp_frame_proxy_drops_whole_frames_at_the_rate_reproducibly():
    got, proxy = _echo_pair("tcp", 0.3, seed=5, n=1000)
    st = proxy.stats["up"]
    assert st.received == 1000 and st.forwarded == len(got) and proxy.garbage == 0   # no half frames
    assert 0.26 < st.dropped / 1000 < 0.34, st
    assert got == sorted(got) and len(set(got)) == len(got)
    again, _ = _echo_pair("tcp", 0.3, seed=5, n=1000)
    other, _ = _echo_pair("tcp", 0.3, seed=6, n=1000)
    assert again == got and other != got                          # the seed decides which frames go
    cut, proxy = _echo_pair("tcp", 0.0, seed=1, n=300, cut_between=(100, 200))
    assert cut == list(range(100)) + list(range(200, 300)) and proxy.stats["up"].cut == 100


def test_udp_frame_proxy_drops_frames_not_datagrams():
    """Two frames in one datagram are two chances to be dropped, forwarded as two datagrams."""
    port = free_udp_port()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", port))
    vehicle.settimeout(0.5)
    proxy = frame_proxy(port, kind="udp", drop=0.5, seed=3)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        for i in range(0, 400, 2):
            pair = b"".join(mav.mission_item_int_encode(1, 1, s, 6, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3, 0).pack(mav)
                            for s in (i, i + 1))
            gcs.sendto(pair, ("127.0.0.1", proxy.port))
        seqs = []
        try:
            while True:
                data = vehicle.recv(65536)
                frames = FrameSplitter().feed(data)
                assert len(frames) == 1                              # one frame per datagram
                seqs.append(decode(frames[0]).seq)
        except socket.timeout:
            pass
        st = proxy.stats["up"]
        assert st.received == 400 and st.forwarded == len(seqs) and 0.42 < st.dropped / 400 < 0.58
        assert any(s % 2 == 0 and s + 1 not in seqs for s in seqs)  # a pair split by the loss
    finally:
        proxy.close()
        gcs.close()
        vehicle.close()


# ------------------------------------------------------------------------------ the vehicle (ArduCopter)
def test_vehicle_mission_server_behaves_as_arducopter_under_loss(mission):
    with Vehicle("udpin:127.0.0.1:0", **VEHICLE) as v:
        g = Gcs(v.connect_url)
        try:
            assert v.wait(lambda s: s.system_status >= 3, 3.0)
            g.c.mav.mission_count_send(1, 1, 9, 0)                  # an old mission: 9 items
            for seq in range(9):
                assert g.recv("MISSION_REQUEST").seq == seq
                g.item(seq, z=30.0)
            assert g.recv("MISSION_ACK").type == 0
            # re-request about once a second of vehicle time (0.1 s of wall time at x10)
            g.c.mav.mission_count_send(1, 1, 3, 0)
            stamps = []
            while len(stamps) < 4:
                r = g.recv("MISSION_REQUEST")
                assert r.seq == 0
                stamps.append(time.monotonic())
            gaps = [b - a for a, b in zip(stamps, stamps[1:])]
            assert all(0.08 <= d <= 0.2 for d in gaps), gaps
            # an item it already has: INVALID_SEQUENCE, the transfer stays open
            g.item(0)
            assert g.recv("MISSION_REQUEST").seq == 1
            g.item(0)
            assert g.recv("MISSION_ACK").type == MAV_MISSION_INVALID_SEQUENCE
            g.item(1)
            accepted = time.monotonic()
            assert g.recv("MISSION_REQUEST").seq == 2
            # no download while an upload is open
            g.c.mav.mission_request_list_send(1, 1, 0)
            assert g.recv("MISSION_ACK").type == MAV_MISSION_DENIED
            # an idle upload is cancelled 8 s of vehicle time after the last *accepted* item
            # (a wrong-seq item does not count)
            time.sleep(0.4)
            g.item(1)
            assert g.recv("MISSION_ACK", timeout=0.5).type == MAV_MISSION_INVALID_SEQUENCE
            ack = g.recv("MISSION_ACK", timeout=2.0)
            cancelled = time.monotonic()
            assert ack.type == MAV_MISSION_OPERATION_CANCELLED
            assert 0.75 <= cancelled - accepted <= 1.05, cancelled - accepted
            # it wrote what it took: MISSION_COUNT 3 truncated the old mission, items 0-1 are new
            held = stored(v)
            assert len(held) == 3 and held[1].z == pytest.approx(20.0) and held[2].z == pytest.approx(30.0)
            # an item after the transfer ended is a stray: MAV_MISSION_ERROR
            g.item(2)
            assert g.recv("MISSION_ACK").type == MAV_MISSION_ERROR
            # and so is a re-sent last item after a complete upload (its ACCEPTED lost)
            g.c.mav.mission_count_send(1, 1, 2, 0)
            for seq in range(2):
                assert g.recv("MISSION_REQUEST").seq == seq
                g.item(seq)
            assert g.recv("MISSION_ACK").type == 0
            g.item(1)
            assert g.recv("MISSION_ACK").type == MAV_MISSION_ERROR
            assert len(stored(v)) == 2
        finally:
            g.close()


# ------------------------------------------------------------------------------ 30 % both ways
def test_twenty_uploads_at_30_percent_frame_loss(lossy, mission):
    v, proxy, link = lossy
    results = []
    t0 = time.perf_counter()
    for k in range(20):
        items = mission.items if k % 2 == 0 else other_mission(mission)
        res = upload(link, items, verify=True, progress=False, **FAST)
        assert res.ok and res.verified, (k, res)
        assert compare_items(items, stored(v), autopilot=3) == [], k   # what the vehicle holds
        results.append(res)
    elapsed = time.perf_counter() - t0
    for d in ("up", "down"):
        st = proxy.stats[d]
        assert 0.25 <= st.dropped / st.received <= 0.35, (d, st)
    assert sum(r.retries for r in results) > 20            # losses were there, and recovered
    assert elapsed < 45.0, elapsed


def test_downloads_at_30_percent_frame_loss(lossy, mission):
    v, proxy, link = lossy
    upload(link, mission.items, progress=False, **FAST)
    want = stored(v)
    for _ in range(6):
        got = download(link, progress=False, **FAST)
        assert compare_items(want, got, autopilot=3) == [] and got[0].command == 16
    assert proxy.stats["down"].dropped > 15


def test_default_timers_hold_at_30_percent(lossy, mission):
    """QGroundControl's timers (1.5 s, 0.25 s, 5 retries) with the restarts and the stray-ERROR
    rule: an upload and its verifying download (same timers) succeed at 30 %
    (bench/bench_upload.py measures how long: about 8 s with the vehicle at x10, 11 s at x1)."""
    v, proxy, link = lossy
    res = upload(link, other_mission(mission), progress=False)
    assert res.ok and res.verified
    assert compare_items(other_mission(mission), stored(v), autopilot=3) == []


# ------------------------------------------------------------------------------ one chosen loss each
def test_lost_accepted_ack_is_told_by_a_download(mission):
    """ArduCopter stores the mission, its ACCEPTED is lost; the re-sent last item gets
    MAV_MISSION_ERROR (flightlog arducopter-5): not a refusal, a download says it is there."""
    with Vehicle("tcpin:127.0.0.1:0", **VEHICLE) as v, TcpFrameProxy(v.port) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=10)
        try:
            proxy.drop_if = lambda d, f: d == "down" and is_msg(f, "MISSION_ACK", type=0)
            res = upload(link, mission.items, verify=False, progress=False, **FAST)
            assert res.ok and res.verified
            assert "MAV_MISSION_ERROR to a re-sent item; the download matches" in res.message
            assert compare_items(mission.items, stored(v), autopilot=3) == []
            proxy.drop_if = None
        finally:
            link.close()


def test_a_stall_restarts_with_a_fresh_mission_count(mission):
    """Item 4 does not get through for 1 s: the vehicle cancels (8 s of its time, 0.8 s here),
    the station starts over with a fresh MISSION_COUNT and the upload completes."""
    with Vehicle("tcpin:127.0.0.1:0", **VEHICLE) as v, TcpFrameProxy(v.port) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=10)
        try:
            until = time.monotonic() + 1.0
            proxy.drop_if = lambda d, f: (time.monotonic() < until and d == "up"
                                          and is_msg(f, "MISSION_ITEM_INT", seq=4))
            res = upload(link, mission.items, progress=False, **FAST)
            assert res.ok and res.verified and res.restarts >= 1
            assert compare_items(mission.items, stored(v), autopilot=3) == []
        finally:
            link.close()


def test_a_cut_link_fails_without_restarts_and_says_the_mission_may_be_partial(mission):
    with Vehicle("tcpin:127.0.0.1:0", **VEHICLE) as v, TcpFrameProxy(v.port) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=10)
        try:
            def cut_at_item_3(d, f):
                if d == "up" and is_msg(f, "MISSION_ITEM_INT", seq=3):
                    proxy.cut_for(30)             # silence both ways from item 3 on
                    return True
                return False

            proxy.drop_if = cut_at_item_3
            t0 = time.perf_counter()
            with pytest.raises(TransferError) as ei:
                upload(link, mission.items, progress=False, **FAST)
            assert time.perf_counter() - t0 < 2.0
            msg = str(ei.value)
            assert ei.value.result == MissionResult.TIMEOUT and "upload stalled after item 3 of 9" in msg
            assert "restart" not in msg and "not cleared (the vehicle was silent): it may hold a partial mission" in msg
            assert len(stored(v)) == 3          # what ArduCopter does: items 0-2 written, the rest gone
        finally:
            link.close()


@pytest.mark.parametrize("on_failure", ["clear", "restore", "keep"])
def test_a_refused_item_leaves_no_partial_mission(mission, on_failure):
    """ArduPilot refuses DO_SET_ACTUATOR (187) at item 5 after writing items 0-4 over the old
    mission: the station clears it or puts the old one back, and says which."""
    bad = list(mission.items)
    bad[5] = MissionItem(5, 2, 187, 0, 1, 1.0, float("nan"), float("nan"), float("nan"), 0, 0, 0.0)
    with Vehicle("udpin:127.0.0.1:0", **VEHICLE) as v:
        link = open_link(v.connect_url, heartbeat_timeout=10)
        try:
            old = other_mission(mission)
            upload(link, old, progress=False, **FAST)
            with pytest.raises(TransferError) as ei:
                upload(link, bad, progress=False, on_failure=on_failure, **FAST)
            msg = str(ei.value)
            assert ei.value.result == MissionResult.UNSUPPORTED and "\n" not in msg
            assert msg.startswith("vehicle refused the mission: MAV_MISSION_UNSUPPORTED")
            held = stored(v)
            if on_failure == "clear":
                assert msg.endswith("; the partial mission was cleared") and len(held) == 1   # home only
            elif on_failure == "restore":
                assert msg.endswith("; the previous mission (9 items) was put back")
                assert compare_items(old, held, autopilot=3) == []
            else:                                                    # what ArduCopter is left with
                assert len(held) == 9 and compare_items(bad[1:5], held[1:5], autopilot=3, skip_home=False) == []
                assert compare_items(old[5:], held[5:], autopilot=3, skip_home=False) == []
        finally:
            link.close()


def test_the_whole_transfer_deadline_ends_it_and_cleans_up(mission):
    """Requests for item 5 never arrive (the vehicle keeps asking: no silence, no stall yet):
    the 0.3 s deadline ends the upload, and the partial mission it left is cleared."""
    with Vehicle("tcpin:127.0.0.1:0", **VEHICLE) as v, TcpFrameProxy(v.port) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=10)
        try:
            upload(link, mission.items, progress=False, **FAST)
            proxy.drop_if = lambda d, f: d == "down" and is_msg(f, "MISSION_REQUEST", seq=5)
            t0 = time.perf_counter()
            with pytest.raises(TransferError) as ei:
                upload(link, other_mission(mission), progress=False, deadline=0.3, **FAST)
            assert time.perf_counter() - t0 < 1.5
            msg = str(ei.value)
            assert ei.value.result == MissionResult.TIMEOUT and "not done within its 0.3 s deadline" in msg
            assert "item 4 of 9 requested last" in msg
            assert msg.endswith("; the partial mission was cleared") and len(stored(v)) == 1
        finally:
            link.close()


def test_round_trip_and_backoff_rules():
    rt = RoundTrip()
    for x in [0.01] * 10 + [0.5] * 4:            # answers the vehicle had to re-send: late outliers
        rt.sample(x)
    assert rt.rto == pytest.approx(0.02)
    t = Timing.make(1.5, 0.25, 5, 2, None, 9)
    t.rtt = rt
    assert [round(t.wait("item"), 3) for t.misses in range(6)] == [0.25, 0.25, 0.5, 1.0, 1.5, 1.5]
    assert t.wait("count") == 1.5 and t.deadline == pytest.approx(3 * (6 * 1.5 + 8 * 0.25 * 9))
    slow = RoundTrip()
    for _ in range(5):
        slow.sample(0.6)                          # a slow link: every answer takes 0.6 s
    t.rtt, t.misses = slow, 0
    assert t.wait("item") == pytest.approx(1.2) and t.wait("count") == pytest.approx(1.5)
    t.misses = 5
    assert t.wait("item") == pytest.approx(2.4)   # the cap follows the round trip too
