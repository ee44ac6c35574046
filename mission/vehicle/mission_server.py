"""Vehicle side of the MAVLink mission protocol for the simulated vehicle.

Upload (``MISSION_COUNT`` -> the vehicle requests each item -> ``MISSION_ACK``), download
(``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> items on request), ``MISSION_CLEAR_ALL``,
``MISSION_SET_CURRENT``; ``mission_type`` 0 (the mission), 1 (geofence) and 2 (rally points) are
held apart, the last two by :class:`mission.vehicle.fence.GeoStore` (same protocol, their own
storage model and validation); any other type is answered ``MAV_MISSION_UNSUPPORTED`` (255 is
accepted by MISSION_CLEAR_ALL and clears all three).

Quirks imitated (field notes, "Flight stacks"):

- ArduPilot requests items with the legacy ``MISSION_REQUEST`` (id 40) always; PX4 until the
  peer has sent a ``MISSION_ITEM_INT`` or ``MISSION_REQUEST_INT`` (or answered a legacy request
  with a MISSION_ACK ``MAV_MISSION_UNSUPPORTED``, as MAVSDK does for non-ArduPilot vehicles),
  then ``MISSION_REQUEST_INT``, until a legacy ``MISSION_ITEM`` / ``MISSION_REQUEST`` switches
  it back (PX4 mavlink_mission.cpp ``_int_mode``).
- Items are stored as the autopilot stores them (:mod:`mission.link.storage`, one table for this
  vehicle and the GCS's verify): ArduPilot keeps NAV_LAND's param4 as its sign (read back
  +-1), drops the params it has no room for (read back 0), truncates integer fields (relay,
  servo, jump, hold times), stores altitudes in cm and frames without ``_INT`` (6->3, 5->0,
  11->10), reads DO items back in frame 0 with x/y/z 0, and refuses DO_SET_ACTUATOR; PX4 keeps
  NaN yaw (wrapped to 0..360 otherwise), drops unused params of NAV items, reads frames with
  ``_INT`` (3->6, 0->5; without on a legacy MISSION_REQUEST), and refuses DO items and the
  NAV items without a position (NAV_RETURN_TO_LAUNCH, NAV_DELAY) in global frames, the other
  NAV items in MAV_FRAME_MISSION, and NAV_LOITER_TURNS (``parse_mavlink_mission_item``).
  Commands the model does not cover are stored as sent. The executed mission is the stored one.
- ArduPilot: item 0 is home (the uploaded one is ignored; a download shows the current home
  in frame 0 / AMSL). PX4: item 0 is a normal item.
- During boot a ``MISSION_COUNT`` gets ``MAV_MISSION_NO_SPACE``, as does one above the
  capacity; the old mission stays.
- An item with a wrong seq gets ``MAV_MISSION_INVALID_SEQUENCE`` and the transfer stays open
  (an item the vehicle already has, too: ArduCopter sends it in successful uploads at 30 %
  frame loss); the request is re-sent after ``request_resend`` s without an item; an idle upload
  is cancelled after ``upload_timeout`` s (``MAV_MISSION_OPERATION_CANCELLED``; ArduPilot counts
  from the last *accepted* item, PX4 from the last item); a new ``MISSION_COUNT`` from the same
  peer restarts the upload; another peer gets ``MAV_MISSION_DENIED`` while an upload is open.
  An unsupported command (e.g. DO_SET_RELAY on PX4) or frame aborts the upload with
  ``MAV_MISSION_UNSUPPORTED`` / ``_UNSUPPORTED_FRAME``. Both timers run on *vehicle* time (wall
  time x speedup), as ArduCopter's 1 s and 8 s do (``MissionItemProtocol::update``) under SITL.
- ArduPilot (``MissionItemProtocol`` / ``_Waypoints``): an item while no upload of its type is
  open (a re-sent item after the vehicle stored the mission and its ACCEPTED was lost, or after
  the idle cancel) gets ``MAV_MISSION_ERROR`` (flightlog ``arducopter-5``); PX4 repeats its
  ACCEPTED for a repeat of the last item. While an upload is open a download of that type
  (REQUEST_LIST, REQUEST(_INT)) is ``MAV_MISSION_DENIED`` and MISSION_CLEAR_ALL ``MAV_MISSION_ERROR``.
  The mission is written as it arrives: ``MISSION_COUNT`` truncates it to the count and each
  accepted item replaces (or appends) its slot, so a failed upload leaves a partial mission (field
  notes: 2-8 of 9 items, the previous mission gone). PX4, and ArduPilot's fence and rally here,
  keep the old list until an upload completes.
- ArduPilot follows every accepted upload with the STATUSTEXT ``Flight plan received`` and
  announces MIS_TOTAL (PARAM_VALUE, index 65535) each time a stored item raises it, as
  recorded (``arducopter-2-verify-relaxed-no-streams.tlog``); PX4 says nothing
  (``px4-sih-simple-first3s.tlog``).

pymavlink 2.4.50's dialect has no ``opaque_id`` in MISSION_COUNT / MISSION_ACK, so plan ids
are not supported (0, as the spec allows).

References
----------
MAVLink mission protocol (mavlink.io/en/services/mission.html); ``MAV_MISSION_RESULT``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import mission.link.storage as storage
from mission.vehicle.personality import (
    FRAMES_GLOBAL_AMSL, FRAMES_SUPPORTED, NAV_WAYPOINT, SEV_INFO, SEV_WARNING, StoredItem,
    is_nav_command,
)

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

MAV_MISSION_ACCEPTED, MAV_MISSION_ERROR, MAV_MISSION_UNSUPPORTED_FRAME = 0, 1, 2
MAV_MISSION_UNSUPPORTED, MAV_MISSION_NO_SPACE = 3, 4
MAV_MISSION_INVALID_PARAM5_X, MAV_MISSION_INVALID_PARAM6_Y, MAV_MISSION_INVALID_PARAM7 = 10, 11, 12
MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_DENIED, MAV_MISSION_OPERATION_CANCELLED = 13, 14, 15
MAV_PARAM_TYPE_INT16 = 4

Peer = tuple[int, int]

@dataclass
class _Upload:
    peer: Peer
    count: int
    last_rx: float
    last_req: float
    received: list[StoredItem] = field(default_factory=list)
    mis_total: int = 0  # ArduPilot's MIS_TOTAL as the items are written (home included)
    mission_type: int = 0

    @property
    def expected(self) -> int:
        return len(self.received)


class MissionServer:
    """Answers mission-protocol messages for one :class:`~mission.vehicle.sim.Vehicle`."""

    HANDLED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
               "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
               "MISSION_SET_CURRENT")

    def __init__(self, vehicle: Vehicle, *, capacity: int, upload_timeout: float = 8.0,
                 request_resend: float = 1.0):
        self.v = vehicle
        self.ap = vehicle.autopilot
        self.p = vehicle.autopilot.p
        self.capacity = int(capacity)
        self.upload_timeout = float(upload_timeout)
        self.request_resend = float(request_resend)
        self._up: _Upload | None = None
        self._int_peers: set[Peer] = set()
        self._last_done: tuple[Peer, int, float] | None = None

    # ---------------------------------------------------------------- helpers
    @property
    def _ardupilot(self) -> bool:
        return self.p.name == "ardupilot"

    def _vt(self, now: float) -> float:
        """Vehicle time of wall time ``now`` (the protocol timers run on the vehicle's clock)."""
        return now * float(getattr(self.v, "speedup", 1.0))

    def _receiving(self, mission_type: int) -> bool:
        """ArduPilot: an upload of this type is open (its downloads and clears are refused)."""
        return self._ardupilot and self._up is not None and self._up.mission_type == mission_type

    def _write_through(self, up: _Upload) -> bool:
        """ArduPilot writes mission items to storage as they arrive (not while flying one here)."""
        return self._ardupilot and up.mission_type == 0 and not self.ap.mission_running()

    def _ack(self, peer: Peer, result: int, mission_type: int = 0) -> None:
        self.v.mav.mission_ack_send(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload, now: float) -> None:
        up.last_req = now
        legacy = self.p.legacy_requests == "always" or up.peer not in self._int_peers
        send = self.v.mav.mission_request_send if legacy else self.v.mav.mission_request_int_send
        send(up.peer[0], up.peer[1], up.expected, up.mission_type)

    def download_count(self, mission_type: int = 0) -> int:
        """How many items a download shows (ArduPilot: home at 0 even with no mission)."""
        if mission_type:
            return self.v.geo.count(mission_type)
        n = len(self.ap.items)
        return max(n, 1) if self.p.home_item else n

    def download_item(self, seq: int, mission_type: int = 0) -> StoredItem:
        """Item ``seq`` as a download shows it (readback frame; home at 0 on ArduPilot)."""
        if mission_type:
            return self.v.geo.item(mission_type, seq)
        current = int(seq == self.ap.current)
        if self.p.home_item and seq == 0:
            lat, lon, alt = self.ap.home
            return StoredItem(0, 0, NAV_WAYPOINT, current, 1, 0.0, 0.0, 0.0, 0.0,
                              int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt), 0)
        it = self.ap.items[seq]
        return StoredItem(it.seq, self.p.readback_frames.get(it.frame, it.frame), it.command,
                          current, it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                          it.x, it.y, it.z, 0)

    def download_items(self) -> list[StoredItem]:
        """The whole mission as a download shows it."""
        return [self.download_item(s) for s in range(self.download_count())]

    def _validate(self, it: StoredItem, is_int: bool) -> int | None:
        if it.mission_type:
            return self.v.geo.refusal(it, is_int)
        if self.p.home_item and it.seq == 0:
            return None  # ArduPilot ignores item 0 (home)
        if it.command not in self.p.mission_commands:
            return MAV_MISSION_UNSUPPORTED
        refused = storage.refusal(it, self.p.name, int_mode=is_int)
        if refused is not None:
            return refused
        if it.frame not in FRAMES_SUPPORTED:
            return MAV_MISSION_UNSUPPORTED_FRAME
        if is_nav_command(it.command):
            if abs(it.x) > 900_000_000:
                return MAV_MISSION_INVALID_PARAM5_X
            if abs(it.y) > 1_800_000_000:
                return MAV_MISSION_INVALID_PARAM6_Y
            if not math.isfinite(it.z):
                return MAV_MISSION_INVALID_PARAM7
        return None

    @staticmethod
    def _received(m, is_int: bool) -> StoredItem:
        """The item as sent (MISSION_ITEM's float lat/lon scaled to degrees * 1e7)."""
        if is_int:
            x, y = int(m.x), int(m.y)
        elif m.frame in FRAMES_GLOBAL_AMSL or m.frame in (3, 6, 10, 11):
            x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
        else:
            x, y = int(round(m.x)), int(round(m.y))
        return StoredItem(int(m.seq), int(m.frame), int(m.command), int(m.current),
                          int(m.autocontinue), float(m.param1), float(m.param2), float(m.param3),
                          float(m.param4), x, y, float(m.z), int(getattr(m, "mission_type", 0)))

    def _stored(self, it: StoredItem, is_int: bool) -> StoredItem:
        """What this autopilot keeps of an accepted item (:func:`mission.link.storage.stored_form`)."""
        if it.mission_type:
            return self.v.geo.stored(it, is_int)
        if self.p.home_item and it.seq == 0:
            return it  # replaced by home on download
        try:
            return storage.stored_form(it, self.p.name, int_mode=is_int)
        except storage.StorageError:  # not modelled: as sent
            pass
        if self.p.name == "ardupilot" and math.isfinite(it.z) and abs(it.z) < 2e7:
            return replace(it, z=storage.ardupilot_alt(it.z))  # int32 cm, as for every location
        return it

    # ---------------------------------------------------------------- dispatch
    def handle(self, m, peer: Peer, now: float) -> None:
        """Handle one mission-protocol message from ``peer`` = (sysid, compid) at wall time ``now``."""
        now = self._vt(now)
        t = m.get_type()
        mt = int(getattr(m, "mission_type", 0))
        if t == "MISSION_ACK":
            up = self._up
            if up is None or up.peer != peer or mt != up.mission_type:
                return  # e.g. the ACK that ends a download
            if (int(m.type) == MAV_MISSION_UNSUPPORTED and self.p.legacy_requests == "until_int"
                    and peer not in self._int_peers):
                # PX4: a GCS refusing the legacy MISSION_REQUEST switches it to _INT requests
                self._int_peers.add(peer)
                self._request(up, now)
                return
            self._up = None  # the GCS cancelled its upload (ArduPilot keeps what it wrote)
            return
        if t == "MISSION_SET_CURRENT":
            if not self.ap.set_current(int(m.seq)):
                self.v.statustext(SEV_WARNING, f"Mission: seq {m.seq} out of range")
            self.v.send_mission_current()
            return
        if t == "MISSION_CLEAR_ALL":
            if self._receiving(mt) or (mt == 255 and self._ardupilot and self._up is not None):
                self._ack(peer, MAV_MISSION_ERROR, mt)        # ArduPilot: not while receiving
                return
            if mt in (1, 2, 255):
                for kind in ((1, 2) if mt == 255 else (mt,)):
                    self.v.geo.clear(kind)
            if mt in (1, 2):
                self._ack(peer, MAV_MISSION_ACCEPTED, mt)
            elif mt not in (0, 255):
                self._ack(peer, MAV_MISSION_UNSUPPORTED, mt)
            elif self.ap.clear_mission():
                self._ack(peer, MAV_MISSION_ACCEPTED, mt)
            else:
                self.v.statustext(SEV_WARNING, "Mission: cannot clear a mission being flown")
                self._ack(peer, MAV_MISSION_ERROR, mt)
            return
        if mt not in (0, 1, 2):
            self._ack(peer, MAV_MISSION_UNSUPPORTED, mt)
            return
        if t == "MISSION_COUNT":
            self._on_count(m, peer, now)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(m, t == "MISSION_ITEM_INT", peer, now)
        elif self._receiving(mt):
            self._ack(peer, MAV_MISSION_DENIED, mt)           # ArduPilot: no download during an upload
        elif t == "MISSION_REQUEST_LIST":
            self.v.mav.mission_count_send(peer[0], peer[1], self.download_count(mt), mt)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(int(m.seq), t == "MISSION_REQUEST_INT", peer, mt)

    def _on_count(self, m, peer: Peer, now: float) -> None:
        count, mt = int(m.count), int(getattr(m, "mission_type", 0))
        if self.ap.booting:
            self._ack(peer, MAV_MISSION_NO_SPACE, mt)
            return
        if self._up is not None and self._up.peer != peer:
            self._ack(peer, MAV_MISSION_DENIED, mt)
            return
        if count > self.capacity:
            self._up = None
            self._ack(peer, MAV_MISSION_NO_SPACE, mt)
            return
        if count == 0:
            self._up = None
            if mt:
                self._ack(peer, self.v.geo.complete(mt, []), mt)
                return
            self._ack(peer, MAV_MISSION_ACCEPTED)
            self.ap.replace_mission([])
            return
        self._up = _Upload(peer, count, now, now, mis_total=max(1, len(self.ap.items)), mission_type=mt)
        if self._write_through(self._up):
            del self.ap.items[count:]     # AP_Mission::truncate: the new mission's length
        self._request(self._up, now)

    def _on_item(self, m, is_int: bool, peer: Peer, now: float) -> None:
        self._int_mode(peer, is_int)
        up, mt = self._up, int(getattr(m, "mission_type", 0))
        if up is not None and up.peer == peer and up.mission_type != mt:
            if self._ardupilot:   # it goes to the other type's protocol, which is not receiving
                self._ack(peer, MAV_MISSION_ERROR, mt)
            return
        if up is None or up.peer != peer:
            if up is not None:
                self._ack(peer, MAV_MISSION_DENIED, mt)
            elif self._ardupilot:
                self._ack(peer, MAV_MISSION_ERROR, mt)   # a stray item (GCS_MAVLINK::handle_mission_item)
            elif (self._last_done is not None and self._last_done[0] == peer
                  and int(m.seq) == self._last_done[1] - 1 and now - self._last_done[2] < 10.0):
                self._ack(peer, MAV_MISSION_ACCEPTED, mt)  # PX4: our final ACK was lost, repeat it
            return
        if not self._ardupilot:
            up.last_rx = now          # PX4: any item keeps the transfer alive
        if int(m.seq) != up.expected:
            self._ack(peer, MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        up.last_rx = now              # ArduPilot: timelast_receive_ms, set by an accepted item
        item = self._received(m, is_int)
        error = self._validate(item, is_int)
        if error is not None:
            self._up = None
            self._ack(peer, error, mt)
            self.v.statustext(SEV_WARNING, f"Mission: item {item.seq} (cmd {item.command}) "
                                           f"rejected, result {error}")
            return
        up.received.append(self._stored(item, is_int))
        if self._write_through(up):   # replace_item / append_item
            items = self.ap.items
            if item.seq < len(items):
                items[item.seq] = up.received[-1]
            else:
                items.append(up.received[-1])
        if mt:
            if up.expected < up.count:
                self._request(up, now)
                return
            self._up = None
            self._last_done = (peer, up.count, now)
            self._ack(peer, self.v.geo.complete(mt, up.received), mt)
            return
        grown = self.p.name == "ardupilot" and item.seq >= up.mis_total
        up.mis_total = max(up.mis_total, item.seq + 1)
        if up.expected < up.count:
            self._request(up, now)
            if grown:
                self._announce_total(up.mis_total)
            return
        self._up = None
        self._last_done = (peer, up.count, now)
        self._ack(peer, MAV_MISSION_ACCEPTED)
        self.ap.replace_mission(up.received)
        if self.p.name == "ardupilot":
            self.v.statustext(SEV_INFO, "Flight plan received")
            if grown or up.count < up.mis_total:
                self._announce_total(up.count)

    def _announce_total(self, total: int) -> None:
        """ArduPilot: MIS_TOTAL changed (``AP_Mission`` adds each new item to storage as it
        arrives and saves the count), announced as an unsolicited PARAM_VALUE: INT16, index
        65535 (recorded: 2, 3, ... 9 while 9 items are uploaded, the last after the ACK)."""
        self.v.param_server.announce("MIS_TOTAL", float(total), MAV_PARAM_TYPE_INT16)

    def _int_mode(self, peer: Peer, is_int: bool) -> None:
        """PX4's ``_int_mode``: set by MISSION_ITEM_INT / _REQUEST_INT, cleared by the legacy ones."""
        if is_int:
            self._int_peers.add(peer)
        else:
            self._int_peers.discard(peer)

    def _on_request(self, seq: int, as_int: bool, peer: Peer, mt: int = 0) -> None:
        self._int_mode(peer, as_int)
        if not 0 <= seq < self.download_count(mt):
            self._ack(peer, MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = self.download_item(seq, mt)
        if not as_int:
            it = replace(it, frame=storage.float_mode_frame(it.frame, self.p.name))
        if as_int:
            self.v.mav.mission_item_int_send(peer[0], peer[1], it.seq, it.frame, it.command,
                                             it.current, it.autocontinue, it.param1, it.param2,
                                             it.param3, it.param4, it.x, it.y, it.z, mt)
            return
        scale = 1e-7 if it.frame in FRAMES_GLOBAL_AMSL or it.frame in (3, 6, 10, 11) else 1.0
        self.v.mav.mission_item_send(peer[0], peer[1], it.seq, it.frame, it.command, it.current,
                                     it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                     it.x * scale, it.y * scale, it.z, mt)

    def tick(self, now: float) -> None:
        """Re-request a missing item, or cancel an idle upload (wall time ``now``)."""
        now = self._vt(now)
        up = self._up
        if up is None:
            return
        if now - up.last_rx > self.upload_timeout:
            self._up = None
            self._ack(up.peer, MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            what = {1: "Fence", 2: "Rally"}.get(up.mission_type, "Mission")  # ArduPilot's timeout() texts
            self.v.statustext(SEV_WARNING, f"{what} upload timeout")
        elif now - up.last_req > self.request_resend:
            self._request(up, now)
