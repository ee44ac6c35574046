"""Loopback test helpers: a lossy UDP proxy and free-port picking (127.0.0.1 only).

``LossProxy`` sits between a GCS and a vehicle that listens on UDP (``udpin``)::

    GCS (udpout:127.0.0.1:proxy.port) <-> proxy <-> vehicle (udpin:127.0.0.1:vehicle_port)

It drops, duplicates and reorders datagrams with a seeded RNG (one per direction), can be "cut"
(100 % loss) and restored at run time, and runs one daemon thread that stops on :meth:`close`
(or at interpreter exit). ``up`` = GCS -> vehicle, ``down`` = vehicle -> GCS.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass

__all__ = ["LossProxy", "free_udp_port", "free_tcp_port", "DirectionStats"]

HOST = "127.0.0.1"


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


@dataclass
class DirectionStats:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    cut: int = 0


class LossProxy:
    """A lossy loopback UDP proxy.

    Parameters
    ----------
    vehicle_port : int
        The UDP port the vehicle listens on (127.0.0.1).
    drop : float or (up, down)
        Drop probability per datagram, per direction.
    dup : float
        Probability a forwarded datagram is sent twice.
    reorder : float
        Probability a datagram is held back (by up to ``reorder_delay`` s) so later ones overtake it.
    reorder_delay : float
        Maximum hold time of a reordered datagram.
    seed : int
        RNG seed (direction up uses ``seed``, down ``seed + 1``).
    port : int
        GCS-facing port (0: pick a free one; read :attr:`port`).
    """

    def __init__(self, vehicle_port: int, *, drop: float | tuple[float, float] = 0.0, dup: float = 0.0,
                 reorder: float = 0.0, reorder_delay: float = 0.003, seed: int = 0, port: int = 0):
        self.vehicle_addr = (HOST, int(vehicle_port))
        self.set_loss(drop)
        self.dup = float(dup)
        self.reorder = float(reorder)
        self.reorder_delay = float(reorder_delay)
        self._rng = {"up": random.Random(seed), "down": random.Random(seed + 1)}
        self.stats = {"up": DirectionStats(), "down": DirectionStats()}
        self._cut = False
        self._cut_after: tuple[str, int] | None = None
        self.cut_time: float | None = None
        self._gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs.bind((HOST, int(port)))
        self._veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._veh.bind((HOST, 0))
        self.port = self._gcs.getsockname()[1]
        self.gcs_addr: tuple[str, int] | None = None
        self._held: list[tuple[float, int, str, bytes]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"lossproxy:{self.port}", daemon=True)
        self._thread.start()

    # -- control ------------------------------------------------------------------------------
    def set_loss(self, drop: float | tuple[float, float]) -> None:
        """Set the drop probability (one value for both directions, or ``(up, down)``)."""
        if isinstance(drop, (tuple, list)):
            self.drop = {"up": float(drop[0]), "down": float(drop[1])}
        else:
            self.drop = {"up": float(drop), "down": float(drop)}

    @property
    def cut(self) -> bool:
        """True while the proxy drops everything (100 % loss)."""
        return self._cut

    @cut.setter
    def cut(self, value: bool) -> None:
        self._cut = bool(value)

    def cut_after(self, n: int, direction: str = "up") -> None:
        """Cut (100 % loss) once ``n`` more datagrams have been forwarded in ``direction``;
        :attr:`cut_time` (monotonic) records when."""
        self._cut_after = (direction, self.stats[direction].forwarded + int(n))

    @property
    def url(self) -> str:
        """The pymavlink URL a GCS uses to talk through the proxy."""
        return f"udpout:{HOST}:{self.port}"

    def close(self) -> None:
        """Stop the thread and close both sockets (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._gcs.close()
        self._veh.close()

    def __enter__(self) -> "LossProxy":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- forwarding -----------------------------------------------------------------------------
    def _send(self, direction: str, data: bytes) -> None:
        try:
            if direction == "up":
                self._veh.sendto(data, self.vehicle_addr)
            elif self.gcs_addr is not None:
                self._gcs.sendto(data, self.gcs_addr)
        except OSError:
            pass

    def _handle(self, direction: str, data: bytes) -> None:
        st = self.stats[direction]
        st.received += 1
        if self._cut_after is not None and self._cut_after[0] == direction and st.forwarded >= self._cut_after[1]:
            self._cut_after = None
            self._cut = True
            self.cut_time = time.monotonic()
        if self._cut:
            st.cut += 1
            return
        rng = self._rng[direction]
        if rng.random() < self.drop[direction]:
            st.dropped += 1
            return
        copies = 2 if rng.random() < self.dup else 1
        if copies == 2:
            st.duplicated += 1
        for _ in range(copies):
            if self.reorder and rng.random() < self.reorder:
                st.reordered += 1
                self._n += 1
                heapq.heappush(self._held, (time.monotonic() + rng.uniform(0, self.reorder_delay),
                                            self._n, direction, data))
            else:
                st.forwarded += 1
                self._send(direction, data)

    def _run(self) -> None:
        socks = [self._gcs, self._veh]
        while not self._stop.is_set():
            timeout = 0.05
            if self._held:
                timeout = max(0.0, min(timeout, self._held[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self._gcs:
                    self.gcs_addr = addr
                    self._handle("up", data)
                else:
                    self._handle("down", data)
            now = time.monotonic()
            while self._held and self._held[0][0] <= now:
                _, _, direction, data = heapq.heappop(self._held)
                if not self._cut:
                    self.stats[direction].forwarded += 1
                    self._send(direction, data)


# ----------------------------------------------------------------------------------------------
# A scripted, spec-following vehicle for protocol tests (mission + command microservices).
# mavsdk's MissionRawServer appends every MISSION_ITEM_INT it receives without checking seq
# (duplicates corrupt the mission), so lossy-link tests use this one instead.

import os as _os
import struct as _struct

_os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil as _mavutil  # noqa: E402

_mav = _mavutil.mavlink


class ScriptedVehicle:
    """A minimal vehicle on ``udpin:127.0.0.1:<port>`` following the MAVLink mission protocol.

    Parameters
    ----------
    autopilot : MAV_AUTOPILOT to report (3 ArduPilot, 12 PX4, 0 generic)
    capacity : items it stores; a larger MISSION_COUNT gets MISSION_ACK NO_SPACE
    legacy_requests : request items with the deprecated MISSION_REQUEST (id 40), as ArduPilot does
    repeat_requests : send every request this many times (tests that repeats are answered)
    on_duplicate : "rerequest" (the spec: drop an out-of-sequence item, re-request the expected one)
        or "ignore" (drop a repeat of the previous item silently, as ArduPilot does)
    count_result : if set, answer every MISSION_COUNT with this MISSION_ACK code
    ack_opaque_id : send MISSION_ACK (upload) and MISSION_COUNT (download) with this opaque_id
        extension (raw-packed: pymavlink 2.4.50's dialects lack the field)
    first_request : request this seq first instead of 0 (a protocol violation when >= count)
    home_item : item 0 is home (reported as frame 0 at ``home_alt`` on download), as ArduPilot
    signing_key : 32 bytes: sign output, ignore unsigned / wrongly signed input
    silent : receive but never answer (heartbeats still go out)
    heartbeat_rate : Hz; item_timeout / item_retries : vehicle-side re-request timing
    system_status : MAV_STATE to report; command_handler(vehicle, msg) -> list of (result, progress) acks
    """

    def __init__(self, port: int | None = None, *, autopilot: int = 3, capacity: int = 65534,
                 legacy_requests: bool = False, repeat_requests: int = 1, on_duplicate: str = "rerequest",
                 count_result: int | None = None,
                 ack_opaque_id: int | None = None, first_request: int = 0, home_item: bool = False, home_alt: float = 100.0,
                 signing_key: bytes | None = None, silent: bool = False, heartbeat_rate: float = 20.0,
                 item_timeout: float = 0.05, item_retries: int = 50, system_status: int = 3,
                 command_handler=None, sysid: int = 1, compid: int = 1):
        self.port = port or free_udp_port()
        self.conn = _mavutil.mavlink_connection(f"udpin:{HOST}:{self.port}", source_system=sysid,
                                                source_component=compid)
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda mav, msg_id: False)
        self.autopilot, self.capacity = autopilot, capacity
        self.legacy_requests, self.repeat_requests = legacy_requests, repeat_requests
        self.on_duplicate = on_duplicate
        self.count_result, self.ack_opaque_id = count_result, ack_opaque_id
        self.first_request = first_request
        self.home_item, self.home_alt = home_item, home_alt
        self.silent, self.heartbeat_rate = silent, heartbeat_rate
        self.item_timeout, self.item_retries = item_timeout, item_retries
        self.system_status = system_status
        self.command_handler = command_handler
        self.mission: list = []
        self.uploads = 0
        self.received: list = []          # every message type received (for assertions)
        self.commands: list = []          # COMMAND_LONG messages received
        self.requests_sent = 0
        self.current = 0
        self._rx = None                   # upload in progress: dict(count, items, deadline, retries)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=f"scripted-vehicle:{self.port}", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpout:{HOST}:{self.port}"

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=2.0)
            self.conn.close()

    def __enter__(self) -> "ScriptedVehicle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- helpers ----------------------------------------------------------------------------------
    def send(self, msg) -> None:
        with self._lock:
            self.conn.mav.send(msg)

    def statustext(self, text: str, severity: int = 4) -> None:
        self.send(self.conn.mav.statustext_encode(severity, text.encode()[:50]))

    def _request(self, seq: int, gcs) -> None:
        mav = self.conn.mav
        for _ in range(self.repeat_requests):
            if self.legacy_requests:
                self.send(mav.mission_request_encode(gcs[0], gcs[1], seq, 0))
            else:
                self.send(mav.mission_request_int_encode(gcs[0], gcs[1], seq, 0))
            self.requests_sent += 1

    def _ack(self, gcs, code: int, mission_type: int = 0) -> None:
        msg = self.conn.mav.mission_ack_encode(gcs[0], gcs[1], code, mission_type)
        if self.ack_opaque_id is not None and code == 0:
            oid = int(self.ack_opaque_id)
            base = msg.unpacker.pack(gcs[0], gcs[1], code, mission_type)
            msg.pack = lambda mav, force_mavlink1=False: msg._pack(
                mav, msg.crc_extra, base + _struct.pack("<I", oid), force_mavlink1=force_mavlink1)
        self.send(msg)

    # -- loop -------------------------------------------------------------------------------------
    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self.send(self.conn.mav.heartbeat_encode(2, self.autopilot, 0, 0, self.system_status))
                next_hb = now + 1.0 / self.heartbeat_rate
            rx = self._rx
            if rx is not None and now > rx["deadline"]:
                if rx["retries"] >= self.item_retries:
                    self._rx = None
                else:
                    rx["retries"] += 1
                    rx["deadline"] = now + self.item_timeout
                    self._request(len(rx["items"]), rx["gcs"])
            try:
                msg = self.conn.recv_msg()
            except Exception:  # noqa: BLE001
                msg = None
            if msg is None:
                try:
                    self.conn.select(0.01)
                except (OSError, ValueError):
                    return
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg.get_type())
            if not self.silent:
                self._handle(msg)

    def _handle(self, msg) -> None:
        t = msg.get_type()
        gcs = (msg.get_srcSystem(), msg.get_srcComponent())
        mav = self.conn.mav
        if t == "MISSION_COUNT":
            if self.count_result is not None:
                self._ack(gcs, self.count_result)
            elif msg.count > self.capacity or self.system_status == 1:
                self._ack(gcs, _mav.MAV_MISSION_NO_SPACE)
            elif msg.count == 0:
                self.mission = []
                self._ack(gcs, 0)
            else:
                self._rx = {"count": msg.count, "items": [], "gcs": gcs, "retries": 0,
                            "deadline": time.monotonic() + self.item_timeout}
                self._request(self.first_request, gcs)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            rx = self._rx
            if rx is None:
                return
            if msg.seq != len(rx["items"]):  # out of sequence: drop it, re-request the expected one
                if not (self.on_duplicate == "ignore" and msg.seq == len(rx["items"]) - 1):
                    self._request(len(rx["items"]), gcs)
                return
            rx["items"].append(msg)
            rx["retries"] = 0
            rx["deadline"] = time.monotonic() + self.item_timeout
            if len(rx["items"]) == rx["count"]:
                self.mission = rx["items"]
                self._rx = None
                self.uploads += 1
                self._ack(gcs, 0)
            else:
                self._request(len(rx["items"]), gcs)
        elif t == "MISSION_REQUEST_LIST":
            cnt = mav.mission_count_encode(gcs[0], gcs[1], len(self.mission), 0)
            if self.ack_opaque_id is not None:  # the plan id rides in MISSION_COUNT on download
                base = cnt.unpacker.pack(len(self.mission), gcs[0], gcs[1], 0)
                oid = int(self.ack_opaque_id)
                cnt.pack = lambda mav, force_mavlink1=False: cnt._pack(
                    mav, cnt.crc_extra, base + _struct.pack("<I", oid), force_mavlink1=force_mavlink1)
            self.send(cnt)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < len(self.mission):
                it = self.mission[msg.seq]
                frame, z = it.frame, it.z
                if self.home_item and msg.seq == 0:
                    frame, z = 0, self.home_alt
                self.send(mav.mission_item_int_encode(gcs[0], gcs[1], it.seq, frame, it.command, it.current,
                                                       it.autocontinue, it.param1, it.param2, it.param3,
                                                       it.param4, it.x, it.y, z, 0))
        elif t == "MISSION_CLEAR_ALL":
            self.mission = []
            self._ack(gcs, 0)
        elif t == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.mission):
                self.current = msg.seq
                self.send(mav.mission_current_encode(msg.seq, len(self.mission), 0, 0))
        elif t == "COMMAND_LONG":
            self.commands.append(msg)
            acks = [(0, 0)] if self.command_handler is None else self.command_handler(self, msg)
            for result, progress in acks:
                self.send(mav.command_ack_encode(msg.command, result, progress, 0, gcs[0], gcs[1]))
