"""The mission protocol state machines behind :mod:`mission.link.mission_transfer` (upload and download).

Each transfer is driven from the link's reader thread: a subscription callback (or, on unsigned
UDP links, a fast handler reading the request straight from the datagram) answers every request
the moment it arrives; the caller's thread only sleeps until done or the deadline, then re-sends
the last message, restarts a stalled transfer, or gives up (:class:`mission.link.transfer_timing.Machine`;
the rules are in :mod:`mission.link.mission_transfer`'s docstring), and updates the progress bar.
"""

from __future__ import annotations

import struct
import sys
import time
from typing import Any, Callable, Sequence

from mission.link.items import MissionItem
from mission.link.connection import Link, mavlink
from mission.link.results import MissionResult, mission_result
from mission.link.transfer_timing import Machine, Timing

__all__ = ["item_to_message", "message_to_item", "ProgressBar", "Machine", "Upload", "Download", "opaque_id"]

_REQUESTS = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST"})
_ITEMS = frozenset({"MISSION_ITEM_INT", "MISSION_ITEM"})
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})


def item_to_message(link: Link, item: MissionItem, *, mission_type: int | None = None) -> Any:
    """The ``MISSION_ITEM_INT`` message for ``item`` addressed to the link's vehicle."""
    return link.mav.mission_item_int_encode(
        link.target_system, link.target_component, item.seq, item.frame, item.command, item.current,
        item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
        item.mission_type if mission_type is None else mission_type)


def message_to_item(msg: Any) -> MissionItem:
    """A :class:`MissionItem` from a received ``MISSION_ITEM_INT`` or legacy float ``MISSION_ITEM``."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        if msg.frame in _GLOBAL_FRAMES:
            x, y = int(round(x * 1e7)), int(round(y * 1e7))
        else:
            x, y = int(round(x)), int(round(y))
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                       float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                       int(x), int(y), float(msg.z), int(getattr(msg, "mission_type", 0)))


def _ext_u32(msg: Any, offset: int) -> int:
    """A uint32 MAVLink-2 extension field at ``offset`` of the raw payload (0 if absent/truncated)."""
    buf = msg.get_msgbuf()
    if not buf or buf[0] != 0xFD:
        return 0
    payload = bytes(buf[10:10 + buf[1]]) + bytes(8)
    return struct.unpack_from("<I", payload, offset)[0]


def opaque_id(msg: Any) -> int:
    mtype = msg.get_type()
    if mtype == "MISSION_ACK":
        return _ext_u32(msg, 4)
    if mtype == "MISSION_COUNT":
        return _ext_u32(msg, 5)
    return 0


class ProgressBar:
    """Progress reporting: a tqdm bar on stderr (shown only after ``delay`` s, tty only unless
    forced) and/or a callback ``fn(done, total)``; updated from the waiting thread, never from
    the reader thread, so it costs the protocol nothing."""

    def __init__(self, progress: bool | Callable[[int, int], None] | None, desc: str, delay: float = 1.0):
        self.fn = progress if callable(progress) else None
        self.show = sys.stderr.isatty() if progress is None else progress is True
        self.desc, self.delay = desc, delay
        self.bar: Any = None
        self.t0 = time.monotonic()

    def update(self, done: int, total: int) -> None:
        if self.fn is not None:
            self.fn(done, total)
        if not self.show or total <= 0:
            return
        if self.bar is None:
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self.show = False
                return
            left = max(0.0, self.delay - (time.monotonic() - self.t0))
            self.bar = tqdm(total=total, desc=self.desc, unit="item", delay=left, file=sys.stderr, leave=False)
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


_ITEM_INT = mavlink.MAVLink_mission_item_int_message
_ITEM_ORDER = tuple(_ITEM_INT.ordered_fieldnames)
_REQ_IDS = (mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST)
_REQ_FMT = struct.Struct("<HBBB")  # seq, target_system, target_component, mission_type


def _item_payload(link: Link, item: MissionItem, mission_type: int) -> bytes:
    """The MAVLink 2 payload of the item's MISSION_ITEM_INT, trailing zeros trimmed (as on the wire)."""
    v = {"target_system": link.target_system, "target_component": link.target_component,
         "mission_type": mission_type, **{f: getattr(item, f) for f in _ITEM_ORDER
                                          if f not in ("target_system", "target_component", "mission_type")}}
    raw = _ITEM_INT.unpacker.pack(*(v[f] for f in _ITEM_ORDER))
    return raw.rstrip(b"\0") or raw[:1]



class Upload(Machine):
    """MISSION_COUNT -> answer each request at once -> MISSION_ACK (rules: mission_transfer)."""

    types = _REQUESTS | {"MISSION_ACK"}
    verb = "upload"

    def __init__(self, link: Link, items: Sequence[MissionItem], mission_type: int, timing: Timing):
        super().__init__(link, timing, mission_type)
        self.n = len(items)
        self.fast = link.fast_path
        if self.fast:  # pre-packed payloads, framed per request by Link.send_payload
            cx = _ITEM_INT.crc_extra
            payloads = [_item_payload(link, it, mission_type) for it in items]
            self.msgs: list[Any] = [(lambda p=p: link.send_payload(73, cx, p)) for p in payloads]
        else:
            self.msgs = [item_to_message(link, it, mission_type=mission_type) for it in items]
        self.repeats = 0
        self.legacy = 0
        self.nack: MissionResult | None = None    # INVALID_SEQUENCE seen (the transfer stays open)
        self.stale_acks = 0
        self.late_acks = 0          # ERROR / CANCELLED of an abandoned attempt, after a restart
        self.ack_missing = False    # every item went out, no ACCEPTED came: only a download tells
        self.ever_requested = False  # the vehicle took a MISSION_COUNT of ours (and may hold part of it)
        self.reset()

    def reset(self) -> None:
        self.highest = -1
        self.answered = bytearray(self.n)
        self.stray: int | None = None      # an out-of-range seq requested since the last good one

    def attach(self, sub: Any) -> None:
        if self.fast:
            sub.fast_twin = True
            self.link.set_fast_handler(_REQ_IDS, self.on_fast)

    def detach(self) -> None:
        if self.fast:
            self.link.set_fast_handler(_REQ_IDS, None)

    def start(self) -> None:
        self.arm(self.link.mav.mission_count_encode(self.link.target_system, self.link.target_component,
                                                    self.n, self.mission_type), "count")

    def progress(self) -> tuple[int, int]:
        return self.highest + 1, self.n

    def where(self) -> str:
        return f"item {self.highest} of {self.n} requested last{self.restarted('MISSION_COUNT')}"

    def on_fast(self, msg_id: int, payload: bytes, src_system: int, src_component: int) -> bool:
        """A request read straight from the datagram (reader thread): answer it, as :meth:`on_msg`."""
        ln = self.link
        if src_system != ln.target_system or src_component != ln.target_component:
            return False
        seq, ts, tc, mtype = _REQ_FMT.unpack_from(payload + bytes(5))
        if ts not in (0, ln.source_system) or tc not in (0, ln.source_component) or mtype != self.mission_type:
            return False
        with self.lock:
            if not self.done.is_set():
                self._request(seq, msg_id == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST)
        return True

    def _request(self, seq: int, legacy: bool) -> None:
        """Answer a request for ``seq`` (call with ``lock`` held)."""
        self.heard = time.monotonic()
        if not 0 <= seq < self.n:
            # a late request of an earlier, abandoned transfer (it crossed our MISSION_COUNT) is
            # ignored, as MAVSDK does; if no request of this transfer follows before the next
            # deadline, the vehicle is at fault (give_up)
            self.stray = seq
            return
        self.stray = None
        self.ever_requested = True
        if legacy:
            self.legacy += 1
        if self.answered[seq]:
            self.repeats += 1
        self.answered[seq] = 1
        fresh = seq > self.highest
        if fresh:
            self.highest = seq
            self.progressed()
        self.arm(self.msgs[seq], "item", fresh)

    def on_msg(self, msg: Any) -> None:
        if self.wrong_type(msg):
            return
        mtype = msg.get_type()
        with self.lock:
            if self.done.is_set():
                return
            if mtype != "MISSION_ACK":
                self._request(int(msg.seq), mtype == "MISSION_REQUEST")
                return
            self.heard = time.monotonic()
            code = mission_result(msg.type)
            if code == MissionResult.ACCEPTED:
                if self.highest == self.n - 1:
                    self.opaque_id = opaque_id(msg)
                    self.finish(code, "accepted")
                else:
                    self.stale_acks += 1  # e.g. a late/duplicated ACK of an earlier operation
            elif code == MissionResult.INVALID_SEQUENCE:
                self.nack = code  # the transfer stays open; the vehicle re-requests
            elif code in (MissionResult.ERROR, MissionResult.OPERATION_CANCELLED):
                self._ended(code)
            else:
                self.finish(code, "refused")

    def _ended(self, code: MissionResult) -> None:
        """ERROR / OPERATION_CANCELLED: the vehicle's side of the transfer has ended (lock held)."""
        if code == MissionResult.ERROR and self.highest == self.n - 1:
            # ArduPilot's answer to an item it did not expect: after it stored the mission (its
            # ACCEPTED lost) as well as when it refused the last item; only a download tells
            self.ack_missing = True
            self.finish(code, "MAV_MISSION_ERROR after the last item (a stray-item answer, or a refusal)")
        elif self.highest < 0 and self.restarts_done == 0:
            self.finish(code, "refused")                      # the answer to our MISSION_COUNT
        elif self.highest < 0:
            self.late_acks += 1                               # an answer to the abandoned attempt's items
        elif self.restarts_done >= self.t.restarts:
            self.finish(code, "refused")                      # no restart left
        else:
            # ArduPilot cancels an upload idle for 8 s (OPERATION_CANCELLED) and answers the next
            # item with ERROR: start over with a fresh MISSION_COUNT
            self.restart()

    def give_up(self) -> bool:
        return self.stray is not None

    def on_timeout(self) -> None:
        if self.stray is not None:
            self.finish(MissionResult.PROTOCOL_ERROR,
                        f"the vehicle requested item {self.stray} of a {self.n}-item mission")
            return
        hint = self.link.silence_hint()
        hint = f" ({hint})" if hint else ""
        if self.highest < 0:
            msg = (f"no MISSION_REQUEST after MISSION_COUNT ({self.retries + 1} tries, "
                   f"{self.t.describe('count')}){hint}")
        elif self.highest == self.n - 1:
            self.ack_missing = True
            msg = f"no MISSION_ACK after the last item ({self.retries} retries, {self.t.describe('item')}){hint}"
        else:
            msg = (f"upload stalled after item {self.highest} of {self.n}: no request after "
                   f"{self.retries} re-sends ({self.t.describe('item')}){hint}")
        msg += self.restarted("MISSION_COUNT") + self.silence()
        if self.nack is not None:
            msg += f"; the vehicle answered {self.nack.wire_name}"
        self.finish(MissionResult.TIMEOUT, msg)


class Download(Machine):
    """MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ACK."""

    types = _ITEMS | {"MISSION_COUNT", "MISSION_ACK"}
    verb = "download"

    def __init__(self, link: Link, mission_type: int, timing: Timing):
        super().__init__(link, timing, mission_type)
        self.n: int | None = None
        self.items: list[MissionItem] = []
        self.counted = False    # MISSION_COUNT seen in this attempt

    def reset(self) -> None:
        self.counted = False    # the items so far are kept unless the count changes

    def start(self) -> None:
        ln = self.link
        self.arm(ln.mav.mission_request_list_encode(ln.target_system, ln.target_component, self.mission_type),
                 "count")

    def progress(self) -> tuple[int, int]:
        return len(self.items), self.n or 0

    def where(self) -> str:
        n = self.n if self.n is not None else "?"
        return f"{len(self.items)} of {n} items{self.restarted('MISSION_REQUEST_LIST')}"

    def _request(self, seq: int) -> None:
        ln = self.link
        self.arm(ln.mav.mission_request_int_encode(ln.target_system, ln.target_component, seq, self.mission_type),
                 "item")

    def _ack(self) -> None:
        ln = self.link
        ln.send(ln.mav.mission_ack_encode(ln.target_system, ln.target_component, 0, self.mission_type))

    def on_msg(self, msg: Any) -> None:
        if self.wrong_type(msg):
            return
        mtype = msg.get_type()
        with self.lock:
            if self.done.is_set():
                return
            self.heard = time.monotonic()
            if mtype == "MISSION_COUNT":
                if self.counted:
                    return      # a duplicate (our REQUEST_LIST was re-sent)
                self.counted = True
                if self.n is not None and int(msg.count) != self.n:
                    self.items = []     # the vehicle's list changed between attempts: start over
                self.n = int(msg.count)
                self.t.fit(self.n)
                self.opaque_id = opaque_id(msg)
                self.progressed()
                if self.n == len(self.items):
                    self._ack()
                    self.finish(MissionResult.ACCEPTED, "empty" if not self.n else "complete")
                else:
                    self._request(len(self.items))
                return
            if mtype == "MISSION_ACK":
                code = mission_result(msg.type)
                if not self.counted and code in (MissionResult.ERROR, MissionResult.INVALID_SEQUENCE):
                    return   # ArduCopter's answer to a stray item of the upload just before
                if code != MissionResult.ACCEPTED:
                    self.finish(code, "refused")
                return
            if self.n is None or not self.counted or int(msg.seq) != len(self.items):
                return  # duplicate or early item
            self.items.append(message_to_item(msg))
            self.progressed()
            if len(self.items) == self.n:
                self._ack()
                self.finish(MissionResult.ACCEPTED, "complete")
            else:
                self._request(len(self.items))

    def on_timeout(self) -> None:
        hint = self.link.silence_hint()
        hint = f" ({hint})" if hint else ""
        if self.n is None:
            msg = (f"no MISSION_COUNT after MISSION_REQUEST_LIST ({self.retries + 1} tries, "
                   f"{self.t.describe('count')}){hint}")
        else:
            msg = (f"download stalled at item {len(self.items)} of {self.n} ({self.retries} retries, "
                   f"{self.t.describe('item')}){hint}")
        self.finish(MissionResult.TIMEOUT, msg + self.restarted("MISSION_REQUEST_LIST") + self.silence())
