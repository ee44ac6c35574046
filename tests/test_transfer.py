"""mission.link.connection + mission.link.mission_transfer (+ transfer_mavsdk): mission protocol against independent vehicles.

Vehicles: mavsdk's autopilot-side MissionRawServer (an implementation this project did not write)
for round trips, and tests/lossproxy.py's ScriptedVehicle (spec-following, scriptable faults) for
loss, refusals, legacy requests, signing. All on 127.0.0.1 with free ports.
"""

from __future__ import annotations

import hashlib
import math
import queue
import socket
import threading
import time
from types import SimpleNamespace

import pytest

import mission.link.mission_transfer_mavsdk as tm
from mission.link.items import MissionItem
from mission.link.connection import Link, load_signing_key, open_link, parse_url
from mission.link.results import MissionResult
from mission.link.mission_transfer import clear, compare_items, download, message_to_item, set_current, upload
from planner.errors import LinkError, TransferError

try:
    from lossproxy import LossProxy, ScriptedVehicle, free_udp_port
except ImportError:  # pragma: no cover
    from tests.lossproxy import LossProxy, ScriptedVehicle, free_udp_port

from pymavlink import mavutil  # noqa: E402  (mission.link.connection set MAVLINK20 first)

NAN = float("nan")


def make_items(n: int) -> list[MissionItem]:
    """A varied mission: takeoff, waypoints (NaN yaw), relay and actuator DO items (NaN params), land."""
    out = []
    for i in range(n):
        lat, lon, alt = 473977419 + 37 * i, 85455938 - 53 * i, 20.0 + 0.37 * (i % 50)
        if i == 0:
            out.append(MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, NAN, lat, lon, alt))
        elif i == n - 1:
            out.append(MissionItem(i, 6, 21, 0, 1, 0.0, 0.0, 0.0, NAN, lat, lon, 0.0))
        elif i % 7 == 3:
            out.append(MissionItem(i, 2, 181, 0, 1, 0.0, float(i % 2), 0.0, 0.0, 0, 0, 0.0))
        elif i % 7 == 5:
            out.append(MissionItem(i, 2, 187, 0, 1, -1.0, NAN, NAN, 0.25, 0, 0, 0.0))
        else:
            out.append(MissionItem(i, 6, 16, 0, 1, 0.5 * (i % 3), 2.0, 0.0, NAN, lat, lon, alt))
    return out


def _server_mission(srv, timeout=2.0):
    result, raw = srv.incoming.get(timeout=timeout)
    return result, tm._from_mavsdk(raw)


def _mavsdk_server():
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    tm.quiet_mavsdk()
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    srv = MissionRawServer(sdk.server_component())
    ns = SimpleNamespace(port=port, sdk=sdk, srv=srv, incoming=queue.Queue(), current=queue.Queue(),
                         cleared=queue.Queue())
    srv.subscribe_incoming_mission(lambda r, plan, ud=None: ns.incoming.put((r, list(plan.mission_items))))
    srv.subscribe_current_item_changed(lambda it, ud=None: ns.current.put(it.seq))
    srv.subscribe_clear_all(lambda v, ud=None: ns.cleared.put(v))
    return ns


@pytest.fixture(scope="module")
def server_py():
    ns = _mavsdk_server()
    ns.link = open_link(f"udpout:127.0.0.1:{ns.port}", heartbeat_timeout=5)
    yield ns
    ns.link.close()
    ns.srv.destroy()
    ns.sdk.destroy()


@pytest.fixture(scope="module")
def server_sdk():
    ns = _mavsdk_server()
    ns.link = tm.open_mavsdk(f"udpout:127.0.0.1:{ns.port}", timeout=5)
    yield ns
    ns.link.close()
    ns.srv.destroy()
    ns.sdk.destroy()


@pytest.fixture
def vehicle(request):
    opts = getattr(request, "param", {})
    v = ScriptedVehicle(**opts)
    yield v
    v.close()


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 10, 1000])
def test_round_trip_pymavlink_against_mavsdk_server(server_py, n):
    items = make_items(n)
    res = upload(server_py.link, items, progress=False)
    assert res.ok and res.verified and res.items == n and res.result == MissionResult.ACCEPTED
    assert res.backend == "pymavlink" and res.autopilot == 0
    code, got = _server_mission(server_py)
    assert code.name == "SUCCESS" and compare_items(items, got) == []      # what the vehicle stored
    assert [(g.x, g.y, g.command) for g in got] == [(i.x, i.y, i.command) for i in items]
    assert compare_items(items, download(server_py.link)) == []


@pytest.mark.parametrize("n", [1, 10, 1000])
def test_round_trip_mavsdk_backend_against_mavsdk_server(server_sdk, n):
    items = make_items(n)
    res = tm.upload(server_sdk.link, items)
    assert res.ok and res.verified and res.items == n and res.backend == "mavsdk"
    code, got = _server_mission(server_sdk)
    assert code.name == "SUCCESS" and compare_items(items, got) == []
    assert compare_items(items, tm.download(server_sdk.link)) == []


def test_clear_and_set_current_on_mavsdk_server(server_py):
    items = make_items(6)
    upload(server_py.link, items, verify=False)
    _server_mission(server_py)
    while not server_py.current.empty():
        server_py.current.get_nowait()
    r = set_current(server_py.link, 4)
    assert r.seq == 4 and r.method == "MISSION_SET_CURRENT"
    seen, deadline = [], time.monotonic() + 1.0
    while 4 not in seen and time.monotonic() < deadline:
        try:
            seen.append(server_py.current.get(timeout=0.1))
        except queue.Empty:
            pass
    assert 4 in seen                                   # the server's own current item changed
    res = clear(server_py.link)
    assert res.ok and res.result == MissionResult.ACCEPTED
    server_py.cleared.get(timeout=1)
    assert download(server_py.link) == []


def test_clean_upload_waits_on_no_timer(server_py, server_sdk):
    """On a clean link every item goes once, driven by the vehicle's requests and never by a
    timer: with 20 s timeouts, one timer wait anywhere would make the upload take 20 s. (The
    speed against MAVSDK's own upload is a ratio that bench/bench_upload.py measures; a timed
    assertion here would only measure the machine's load.)"""
    items = make_items(1000)
    t0 = time.perf_counter()
    res = upload(server_py.link, items, verify=False, progress=False, timeout=20.0, item_timeout=20.0)
    elapsed = time.perf_counter() - t0
    assert res.ok and res.items == 1000 and res.retries == 0 and res.repeats == 0, res
    assert elapsed < 15.0, elapsed
    result, got = _server_mission(server_py)
    assert compare_items(items, got) == []
    tm.upload(server_sdk.link, items, verify=False)          # the reference side still takes it
    assert compare_items(items, _server_mission(server_sdk)[1]) == []


# ---------------------------------------------------------------------------------------------
def test_lossy_link_upload_still_verified():
    with ScriptedVehicle(item_timeout=0.02, item_retries=100) as veh, \
            LossProxy(veh.port, drop=0.2, dup=0.05, reorder=0.05, seed=7) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=5)
        try:
            items = make_items(200)
            res = upload(link, items, timeout=0.2, item_timeout=0.02, retries=10, progress=False)
        finally:
            link.close()
        assert res.ok and res.verified and res.items == 200
        assert compare_items(items, [message_to_item(m) for m in veh.mission]) == []
        assert proxy.stats["up"].dropped > 10 and proxy.stats["down"].dropped > 10
        assert proxy.stats["up"].duplicated + proxy.stats["down"].duplicated > 0
        assert res.retries + res.repeats > 0          # losses were actually recovered


def test_total_loss_times_out_after_the_retries():
    with ScriptedVehicle() as veh, LossProxy(veh.port) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=5)
        try:
            proxy.cut = True
            t0 = time.perf_counter()
            with pytest.raises(TransferError) as ei:
                upload(link, make_items(20), timeout=0.2, retries=3, progress=False)
            elapsed = time.perf_counter() - t0
            assert ei.value.result == MissionResult.TIMEOUT
            assert "no MISSION_REQUEST after MISSION_COUNT (4 tries, 0.2 s apart)" in str(ei.value)
            assert 0.75 <= elapsed <= 1.4, elapsed                    # 4 x 0.2 s
            assert proxy.stats["up"].cut >= 4
            # cut in the middle of a transfer: stalls after the backed-off waits (0.05 s twice, then
            # doubled, capped at timeout); a silent vehicle is not restarted, and not cleared either
            proxy.cut = False
            proxy.cut_after(60, "up")
            with pytest.raises(TransferError, match=r"upload stalled after item \d+ of 400: no request after 4 "
                                                    r"re-sends \(waits 0.05, 0.05, 0.1, 0.2, 0.4 s\)") as ei:
                upload(link, make_items(400), item_timeout=0.05, retries=4, progress=False)
            stalled = time.monotonic() - proxy.cut_time
            assert ei.value.result == MissionResult.TIMEOUT and 0.75 <= stalled <= 1.4, stalled  # 0.8 s of waits
            assert "restart" not in str(ei.value) and "not cleared (the vehicle was silent)" in str(ei.value)
            proxy.cut = False                                          # restored at run time
            assert upload(link, make_items(30), item_timeout=0.05, progress=False).verified
        finally:
            link.close()


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("vehicle", [{"capacity": 5}], indirect=True)
def test_no_space_is_named_and_old_mission_kept(vehicle):
    with open_link(vehicle.url) as link:
        assert upload(link, make_items(3)).verified
        with pytest.raises(TransferError) as ei:
            upload(link, make_items(10))
    assert ei.value.result == MissionResult.NO_SPACE
    assert str(ei.value) == ("vehicle refused the mission: MAV_MISSION_NO_SPACE (mission items exceed the "
                             "vehicle's storage space; mission has 10 items)")
    assert len(vehicle.mission) == 3


def test_every_mission_result_code_is_mapped(vehicle):
    with open_link(vehicle.url) as link:
        for code in range(1, 16):
            if code == 13:
                continue
            vehicle.count_result = code
            with pytest.raises(TransferError) as ei:
                upload(link, make_items(4), timeout=0.3, retries=1)
            wire = mavutil.mavlink.enums["MAV_MISSION_RESULT"][code].name
            assert ei.value.result == MissionResult(code) and ei.value.result.wire_name == wire
            assert str(ei.value).startswith(f"vehicle refused the mission: {wire} (")
            assert MissionResult(code).description in str(ei.value)
        vehicle.count_result = 13       # INVALID_SEQUENCE keeps the transfer open: times out, named
        with pytest.raises(TransferError, match="MAV_MISSION_INVALID_SEQUENCE") as ei:
            upload(link, make_items(4), timeout=0.1, retries=2)
        assert ei.value.result == MissionResult.TIMEOUT


@pytest.mark.parametrize("vehicle", [{"legacy_requests": True}], indirect=True)
def test_legacy_mission_request_answered_with_item_int(vehicle):
    items = make_items(25)
    with open_link(vehicle.url) as link:
        res = upload(link, items)
    assert res.verified and res.legacy_requests == 25
    assert vehicle.received.count("MISSION_ITEM_INT") == 25 and "MISSION_ITEM" not in vehicle.received
    assert compare_items(items, [message_to_item(m) for m in vehicle.mission]) == []


@pytest.mark.parametrize("vehicle", [{"repeat_requests": 2, "on_duplicate": "ignore"}], indirect=True)
def test_repeated_requests_are_answered_again(vehicle):
    items = make_items(15)
    with open_link(vehicle.url) as link:
        res = upload(link, items, verify=False)
    assert res.ok and res.repeats == 15
    assert vehicle.received.count("MISSION_ITEM_INT") == 30
    assert compare_items(items, [message_to_item(m) for m in vehicle.mission]) == []


def test_verify_skips_ardupilot_home_but_catches_a_difference_elsewhere():
    items = make_items(8)
    with ScriptedVehicle(autopilot=3, home_item=True, home_alt=611.0) as v, open_link(v.url) as link:
        assert upload(link, items).verified                 # item 0 read back as home: ignored
        assert download(link)[0].z == 611.0
    with ScriptedVehicle(autopilot=0, home_item=True, home_alt=611.0) as v, open_link(v.url) as link:
        with pytest.raises(TransferError, match=r"^mission verify failed: item 0: frame 6 uploaded, 0 read back \(\+1 more\)$") as ei:
            upload(link, items)
        assert ei.value.result == MissionResult.VERIFY_FAILED


def test_compare_items_tolerances():
    a = make_items(8)
    b = [MissionItem(it.seq, {6: 3, 5: 0}.get(it.frame, it.frame), it.command, 0, it.autocontinue,
                     it.param1, it.param2, it.param3, 0.0 if math.isnan(it.param4) else it.param4,
                     it.x + 1, it.y - 1, round(it.z, 2)) for it in a]
    assert compare_items(a, b) == []
    assert compare_items(a, b[:-1]) == ["item count: uploaded 8, read back 7"]
    c = list(b)
    c[2] = MissionItem(2, 6, 16, 0, 1, 0.0, 2.0, 0.0, 0.0, a[2].x + 5, a[2].y, a[2].z)
    assert compare_items(a, c) == ["item 2: param1 1.0 uploaded, 0.0 read back",
                                   f"item 2: x/y {a[2].x}/{a[2].y} uploaded, {a[2].x + 5}/{a[2].y} read back"]
    d = list(b)
    d[5] = MissionItem(5, 2, 187, 0, 1, -1.0, 0.0, NAN, 0.25, 0, 0, 0.0)   # NaN -> 0 on a DO item is a change
    assert compare_items(a, d) == ["item 5: param2 nan uploaded, 0.0 read back"]


@pytest.mark.parametrize("vehicle", [{"ack_opaque_id": 0xDEADBEEF}], indirect=True)
def test_opaque_id_kept_from_mission_ack(vehicle):
    with open_link(vehicle.url) as link:
        assert upload(link, make_items(3), verify=False).opaque_id == 0xDEADBEEF
        assert link.plan_ids == {0: 0xDEADBEEF}
        link.plan_ids.clear()
        assert len(download(link)) == 3 and link.plan_ids == {0: 0xDEADBEEF}   # from MISSION_COUNT


@pytest.mark.parametrize("vehicle", [{"first_request": 9, "item_retries": 0}], indirect=True)
def test_request_beyond_the_mission_is_a_protocol_error(vehicle):
    """Only requests beyond the mission, nothing of this transfer by the deadline: the vehicle's
    fault, said at the first deadline (no MISSION_COUNT re-sends)."""
    with open_link(vehicle.url) as link:
        t0 = time.perf_counter()
        with pytest.raises(TransferError, match=r"^mission upload failed: PROTOCOL_ERROR \(the vehicle requested "
                                                r"item 9 of a 4-item mission\)$") as ei:
            upload(link, make_items(4), timeout=0.3)
        assert time.perf_counter() - t0 < 2.0                   # one deadline, not 6
    assert ei.value.result == MissionResult.PROTOCOL_ERROR


@pytest.mark.parametrize("vehicle", [{"first_request": 9}], indirect=True)
def test_a_stray_request_beyond_the_mission_then_the_right_ones_uploads(vehicle):
    """A request of an earlier, abandoned transfer can cross the new MISSION_COUNT (seen under
    CPU load after a stalled upload); ignored, as MAVSDK does, when the vehicle then asks for
    this transfer's items (this vehicle re-requests item 0 after its own 50 ms)."""
    with open_link(vehicle.url) as link:
        res = upload(link, make_items(4))
    assert res.ok and res.verified and res.items == 4
    assert compare_items(make_items(4), [message_to_item(m) for m in vehicle.mission]) == []


def test_empty_upload_clears_the_mission(vehicle):
    with open_link(vehicle.url) as link:
        upload(link, make_items(3))
        res = upload(link, [])
        assert res.ok and res.verified and res.items == 0
        assert download(link) == []
    assert vehicle.mission == []


def test_progress_callback_reports_done_and_total(vehicle):
    seen_up, seen_down = [], []
    with open_link(vehicle.url) as link:
        upload(link, make_items(50), verify=False, progress=lambda d, t: seen_up.append((d, t)))
        got = download(link, progress=lambda d, t: seen_down.append((d, t)))
    assert len(got) == 50
    assert seen_up[-1] == (50, 50) and seen_down[-1] == (50, 50)
    assert all(t == 50 for _, t in seen_up) and [d for d, _ in seen_up] == sorted(d for d, _ in seen_up)
    with open_link(vehicle.url) as link:                  # a forced tqdm bar (stderr) does not get in the way
        assert upload(link, make_items(50), progress=True).verified


def test_tcp_peer_closing_is_reported_not_spun_on():
    from pymavlink.dialects.v20 import ardupilotmega as apm

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def serve():
        conn, _ = srv.accept()
        mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
        for _ in range(4):
            conn.sendall(mav.heartbeat_encode(2, 3, 0, 0, 3).pack(mav))
            time.sleep(0.03)
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    link = open_link(f"tcp:127.0.0.1:{port}", heartbeat_timeout=2)
    try:
        t.join(2)
        deadline = time.monotonic() + 2
        while not link.closed and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link.closed and link.lost == "connection closed by the vehicle"
        with pytest.raises(LinkError, match=r"is closed \(connection closed by the vehicle\)"):
            upload(link, make_items(2))
    finally:
        link.close()
        srv.close()


def test_capacity_checked_before_any_upload(vehicle):
    with open_link(vehicle.url) as link:
        with pytest.raises(TransferError, match=r"^mission has 10 items; the vehicle holds at most 5"):
            upload(link, make_items(10), capacity=5)
    assert "MISSION_COUNT" not in vehicle.received


@pytest.mark.parametrize("vehicle", [{"system_status": 1}], indirect=True)
def test_upload_waits_for_a_booting_vehicle(vehicle):
    with open_link(vehicle.url) as link:
        with pytest.raises(LinkError, match=r"still in MAV_STATE_BOOT after 0.2 s"):
            upload(link, make_items(3), ready_timeout=0.2)
        threading.Timer(0.3, setattr, (vehicle, "system_status", 3)).start()
        t0 = time.perf_counter()
        assert upload(link, make_items(3)).verified
        assert time.perf_counter() - t0 >= 0.25
    assert "MISSION_COUNT" in vehicle.received


# ---------------------------------------------------------------------------------------------
def test_no_heartbeat_link_error_within_timeout():
    port = free_udp_port()
    t0 = time.perf_counter()
    with pytest.raises(LinkError, match=rf"^no heartbeat from udpout:127.0.0.1:{port} within 0.5 s$"):
        open_link(f"udpout:127.0.0.1:{port}", heartbeat_timeout=0.5)
    assert 0.45 <= time.perf_counter() - t0 <= 1.5


def test_gcs_heartbeats_are_not_a_vehicle():
    port = free_udp_port()
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190)
    stop = threading.Event()

    def beat():
        while not stop.is_set():
            other.mav.heartbeat_send(6, 8, 0, 0, 4)
            stop.wait(0.05)

    t = threading.Thread(target=beat, daemon=True)
    t.start()
    try:
        with pytest.raises(LinkError, match=r"within 0.5 s \(only GCS heartbeats were heard\)"):
            open_link(f"udpin:127.0.0.1:{port}", heartbeat_timeout=0.5)
    finally:
        stop.set()
        t.join()
        other.close()


def test_link_discovers_vehicle_and_stops_its_threads(vehicle):
    before = threading.active_count()
    link = open_link(vehicle.url, heartbeat_timeout=2)
    assert (link.target_system, link.target_component, link.autopilot, link.system_status) == (1, 1, 3, 3)
    assert link.autopilot_name == "ArduPilot" and isinstance(link, Link)
    time.sleep(0.05)
    assert "HEARTBEAT" in vehicle.received            # our GCS heartbeat reached the vehicle
    link.close()
    link.close()
    assert threading.active_count() <= before
    with pytest.raises(LinkError, match="is closed"):
        upload(link, make_items(2))


KEY = bytes(range(1, 33))


def test_signed_link_to_signing_vehicle(tmp_path):
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(KEY)
    with ScriptedVehicle(signing_key=KEY) as v:
        with open_link(v.url, signing_key=keyfile) as link:
            assert link.peer_signed and link.signed
            assert upload(link, make_items(12)).verified
        assert v.conn.mav.signing.reject_count == 0 and v.uploads == 1


def test_unsigned_upload_to_signing_vehicle_fails_clearly():
    with ScriptedVehicle(signing_key=KEY) as v:
        with open_link(v.url) as link:          # its signed heartbeats are readable
            with pytest.raises(TransferError) as ei:
                upload(link, make_items(5), timeout=0.1, retries=2)
        assert ei.value.result == MissionResult.TIMEOUT
        assert "the vehicle signs its messages and may ignore ours: give the signing key" in str(ei.value)
        assert "MISSION_COUNT" not in v.received and v.conn.mav.signing.reject_count > 0


def test_signing_mismatches_are_explained(tmp_path):
    wrong = tmp_path / "wrong.key"
    wrong.write_text("not the passphrase\n")
    with ScriptedVehicle(signing_key=KEY) as v:
        with pytest.raises(LinkError, match=r"messages with a bad signature: wrong signing key\?"):
            open_link(v.url, signing_key=wrong, heartbeat_timeout=0.4)
    with ScriptedVehicle() as v:
        with pytest.raises(LinkError, match=r"unsigned messages rejected: the vehicle does not sign"):
            open_link(v.url, signing_key=KEY, heartbeat_timeout=0.4)


def test_load_signing_key(tmp_path):
    raw = tmp_path / "raw"
    raw.write_bytes(KEY)
    assert load_signing_key(raw) == KEY
    phrase = tmp_path / "phrase"
    phrase.write_text("correct horse battery staple\n")
    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(LinkError, match="signing key file is empty"):
        load_signing_key(tmp_path / "empty")
    with pytest.raises(LinkError, match="cannot read signing key"):
        load_signing_key(tmp_path / "nope")
    with pytest.raises(LinkError, match="must be 32 bytes, got 31"):
        load_signing_key(KEY[:31])


def test_tlog_records_both_directions(tmp_path, vehicle):
    path = tmp_path / "flight.tlog"
    with open_link(vehicle.url, tlog=path) as link:
        upload(link, make_items(10), verify=False)
    log = mavutil.mavlink_connection(str(path))
    seen, stamps = [], []
    while (m := log.recv_match()) is not None:
        seen.append((m.get_type(), m.get_srcSystem()))
        stamps.append(m._timestamp)
    assert seen.count(("MISSION_ITEM_INT", 255)) == 10          # ours, outgoing
    assert seen.count(("MISSION_REQUEST_INT", 1)) == 10         # the vehicle's, incoming
    assert ("MISSION_COUNT", 255) in seen and ("MISSION_ACK", 1) in seen
    assert abs(stamps[0] - time.time()) < 60 and stamps == sorted(stamps)


@pytest.mark.parametrize("url, kind, host, port, device, baud, pym, sdk", [
    ("udpin:127.0.0.1:14550", "udpin", "127.0.0.1", 14550, None, None, "udpin:127.0.0.1:14550", "udpin://127.0.0.1:14550"),
    ("udp:0.0.0.0:14540", "udpin", "0.0.0.0", 14540, None, None, "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpout:10.0.0.2:14550", "udpout", "10.0.0.2", 14550, None, None, "udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760, None, None, "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin:127.0.0.1:5760", "tcpin", "127.0.0.1", 5760, None, None, "tcpin:127.0.0.1:5760", "tcpin://127.0.0.1:5760"),
    ("/dev/ttyUSB0,921600", "serial", None, None, "/dev/ttyUSB0", 921600, "/dev/ttyUSB0", "serial:///dev/ttyUSB0:921600"),
    ("/dev/ttyACM0 --baud 115200", "serial", None, None, "/dev/ttyACM0", 115200, "/dev/ttyACM0", "serial:///dev/ttyACM0:115200"),
    ("/dev/ttyACM0", "serial", None, None, "/dev/ttyACM0", 57600, "/dev/ttyACM0", "serial:///dev/ttyACM0:57600"),
    ("COM3,57600", "serial", None, None, "COM3", 57600, "COM3", "serial://COM3:57600"),
    ("udp://:14540", "udpin", "0.0.0.0", 14540, None, None, "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udp://127.0.0.1:14550", "udpin", "127.0.0.1", 14550, None, None, "udpin:127.0.0.1:14550", "udpin://127.0.0.1:14550"),
    ("udpin://0.0.0.0:14550", "udpin", "0.0.0.0", 14550, None, None, "udpin:0.0.0.0:14550", "udpin://0.0.0.0:14550"),
    ("udpout://192.168.1.5:14550", "udpout", "192.168.1.5", 14550, None, None, "udpout:192.168.1.5:14550", "udpout://192.168.1.5:14550"),
    ("tcp://127.0.0.1:5760", "tcp", "127.0.0.1", 5760, None, None, "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin://0.0.0.0:5760", "tcpin", "0.0.0.0", 5760, None, None, "tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
    ("serial:///dev/ttyUSB0:57600", "serial", None, None, "/dev/ttyUSB0", 57600, "/dev/ttyUSB0", "serial:///dev/ttyUSB0:57600"),
    ("serial:///dev/ttyUSB1", "serial", None, None, "/dev/ttyUSB1", 57600, "/dev/ttyUSB1", "serial:///dev/ttyUSB1:57600"),
])
def test_parse_url_forms(url, kind, host, port, device, baud, pym, sdk):
    u = parse_url(url)
    assert (u.kind, u.host, u.port, u.device, u.baud) == (kind, host, port, device, baud)
    assert u.pymavlink() == pym and u.mavsdk() == sdk and str(u) == url


@pytest.mark.parametrize("url, message", [
    ("", "empty"),
    ("udpin:127.0.0.1", "missing :PORT"),
    ("udpout::14550", "missing host"),
    ("tcp:127.0.0.1:http", "port 'http' is not a number"),
    ("udpin:127.0.0.1:70000", "port 70000 outside 1..65535"),
    ("ftp://x:1", "unknown scheme 'ftp'"),
    ("/dev/ttyUSB0,fast", "baud rate 'fast' is not a number"),
    ("localhost:14550", "not a known form"),
])
def test_parse_url_errors(url, message):
    with pytest.raises(LinkError, match=message) as ei:
        parse_url(url)
    text = str(ei.value)
    assert "\n" not in text and text.startswith(f"bad link URL {url!r}: ")
    if "number" not in message and "outside" not in message:
        assert "udpin:HOST:PORT" in text            # form errors list the accepted forms


def test_tcp_connection_refused_is_a_link_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(LinkError, match=rf"cannot open tcp:127.0.0.1:{port}"):
        open_link(f"tcp:127.0.0.1:{port}", heartbeat_timeout=0.5)


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("vehicle", [{"capacity": 5}], indirect=True)
def test_mavsdk_backend_maps_refusals(vehicle):
    ml = tm.open_mavsdk(vehicle.url, timeout=3)
    try:
        with pytest.raises(TransferError, match=r"MAV_MISSION_NO_SPACE .*mission has 8 items") as ei:
            tm.upload(ml, make_items(8))
        assert ei.value.result == MissionResult.NO_SPACE
        res = tm.upload(ml, make_items(4))
        assert res.verified and compare_items(make_items(4), [message_to_item(m) for m in vehicle.mission]) == []
        # MAVSDK insists on exactly one current item; the backend normalises the flag
        from dataclasses import replace

        for flags in ([0, 0, 0, 0], [1, 0, 1, 1]):
            its = [replace(it, current=f) for it, f in zip(make_items(4), flags)]
            assert tm.upload(ml, its).verified
            assert [m.current for m in vehicle.mission] == [1, 0, 0, 0]
    finally:
        ml.close()
    assert tm.map_result(SimpleNamespace(name="TIMEOUT")) == MissionResult.TIMEOUT
    assert tm.map_result(SimpleNamespace(name="NEVER_HEARD_OF")) == MissionResult.UNKNOWN


def test_mavsdk_backend_no_autopilot_is_a_link_error():
    port = free_udp_port()
    with pytest.raises(LinkError, match=rf"no heartbeat from udpout:127.0.0.1:{port} within 0.5 s \(mavsdk\)"):
        tm.open_mavsdk(f"udpout:127.0.0.1:{port}", timeout=0.5)


# ---------------------------------------------------------------------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_f32 = st.floats(allow_nan=True, allow_infinity=False, width=32)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 65535), st.sampled_from([0, 2, 3, 5, 6, 11]), st.integers(0, 65535), st.integers(0, 1),
       st.integers(0, 1), _f32, _f32, _f32, _f32, st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
       _f32, st.integers(0, 2))
def test_fast_payload_is_what_pymavlink_packs(seq, frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z, mtype):
    from mission.link.mission_protocol import _item_payload

    link = SimpleNamespace(target_system=1, target_component=190)
    it = MissionItem(seq, frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z, mtype)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame_bytes = mavutil.mavlink.MAVLink_mission_item_int_message(
        1, 190, seq, frame, cmd, cur, auto, p1, p2, p3, p4, x, y, z, mtype).pack(mav)
    assert _item_payload(link, it, mtype) == bytes(frame_bytes[10:10 + frame_bytes[1]])


def test_fast_path_steps_aside_for_other_subscribers(vehicle):
    with open_link(vehicle.url) as link:
        assert link.fast_path
        with link.subscribe(None) as everything:
            assert upload(link, make_items(20), verify=False).ok
            seen = []
            while (m := everything.get(0)) is not None:
                seen.append(m.get_type())
        assert seen.count("MISSION_REQUEST_INT") == 20       # decoded and dispatched as usual
        before = link.received
        assert upload(link, make_items(20), verify=False).ok   # fast path: still counted
        assert link.received - before >= 21
    assert compare_items(make_items(20), [message_to_item(m) for m in vehicle.mission]) == []
