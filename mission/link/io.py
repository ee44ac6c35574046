"""The I/O half of :class:`mission.link.connection.Link`: reader and heartbeat threads, sending, fast path, tlog.

Fast path (unsigned UDP links, used by the mission upload): :meth:`LinkIO.set_fast_handler` lets
a protocol read a message straight from the datagram (CRC checked with pymavlink's C CRC) and
:meth:`LinkIO.send_payload` frames a pre-packed payload, skipping pymavlink's per-message decode
and pack (about 10 us each way); a message type another subscriber also wants is always decoded
and dispatched normally instead.

This module imports no pymavlink dialect (only its CRC helper): :mod:`mission.link.connection` selects the
MAVLink 2 dialect before anything imports ``pymavlink.mavutil``.
"""

from __future__ import annotations

import os
import queue
import select
import struct
import sys
import threading
import time
from typing import Any, Callable, Iterable

try:  # the C CRC pymavlink itself uses when the fastcrc package is installed
    from pymavlink.generator.mavcrc import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover
    _mcrf4xx = None

from mission.link.items import TRANSFER_MESSAGES
from planner.errors import LinkError

__all__ = ["Subscription", "Tlog", "LinkIO", "tlog_time", "arrival_time"]

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8


class Subscription:
    """Messages of some types matching a predicate, queued for one waiter (or sent to a callback)."""

    def __init__(self, link: "LinkIO", types: frozenset[str] | None, predicate: Callable[[Any], bool] | None,
                 callback: Callable[[Any], None] | None, from_target: bool):
        self._link = link
        self.types = types
        self.predicate = predicate
        self.callback = callback
        self.from_target = from_target
        self.fast_twin = False  # set by a protocol that also reads these types via a fast handler
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.closed = False

    def _offer(self, msg: Any) -> None:
        if self.closed:
            return
        if self.from_target and not self._link.is_from_target(msg):
            return
        if self.predicate is not None and not self.predicate(msg):
            return
        if self.callback is not None:
            self.callback(msg)
        else:
            self._queue.put(msg)

    def get(self, timeout: float | None = None) -> Any | None:
        """The next matching message, or None after ``timeout`` seconds (or once closed)."""
        if self.closed and self._queue.empty():
            return None
        try:
            msg = self._queue.get(timeout=timeout) if timeout is None or timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None
        return msg

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._link._unsubscribe(self)
            self._queue.put(None)  # wake a waiter

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()



def tlog_time() -> float:
    """The wall time now as a .tlog stores it: whole microseconds, the low 2 bits clear (pymavlink
    keeps the link number there), read back as ``usec * 1e-6``, the float pymavlink gives. A
    message stamped with it carries the very time its record in the .tlog has, so a rule judged
    live on these stamps judges the same when a log is rebuilt (:mod:`replay.tlog_stages`)."""
    return (int(time.time() * 1e6) & ~3) * 1.0e-6


def arrival_time(msg: Any) -> float:
    """When ``msg`` arrived: the stamp the link gave it as it read it (``_rx_wall``, its .tlog
    record's), else now (a message made by hand), on the :func:`tlog_time` clock."""
    return getattr(msg, "_rx_wall", None) or tlog_time()


class Tlog:
    """A .tlog writer: per message an 8-byte big-endian microsecond timestamp, then the raw packet."""

    def __init__(self, path: str | os.PathLike):
        try:
            self._f = open(path, "wb")
        except OSError as exc:
            raise LinkError(f"{path}: cannot write tlog: {exc.strerror or exc}") from None
        self._lock = threading.Lock()
        self.count = 0

    def write(self, buf: bytes, t: float | None = None) -> int:
        """Append one record stamped ``t`` (a :func:`tlog_time`; now if None); its number in the
        file (1, 2, ...: the .tlog's order)."""
        usec = int(round(t * 1e6)) if t is not None else int(time.time() * 1e6) & ~3
        with self._lock:
            if not self._f.closed:
                self._f.write(struct.pack(">Q", usec) + bytes(buf))
            self.count += 1
            return self.count

    def close(self) -> None:
        with self._lock:
            self._f.close()


class LinkIO:
    """Threads and raw I/O of a link; :class:`mission.link.connection.Link` adds discovery and subscriptions.

    Subclasses provide ``conn``, ``url``, ``signed``, ``_tlog``, ``_io_lock``, ``_subs``,
    ``_stop``, ``_closed``, ``_fast``, ``_udp``, ``lost``, ``sent``, ``received`` and
    ``_dispatch(msg)``.
    """

    conn: Any
    url: Any
    signed: bool
    lost: str | None
    sent: int
    received: int
    _tlog: "Tlog | None"
    _subs: tuple
    _fast: dict
    _udp: Any

    def _dispatch(self, msg: Any) -> None:  # pragma: no cover - provided by Link
        raise NotImplementedError

    def _mavlink_map(self) -> dict:
        """msg id -> message class of the connection's dialect (MAVLink 2, chosen by mission.link.connection)."""
        m = getattr(self, "_msg_map", None)
        if m is None:
            m = self._msg_map = sys.modules[type(self.conn.mav).__module__].mavlink_map
        return m

    # -- sending -----------------------------------------------------------------------------
    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink object: use its ``*_encode`` methods to build messages for :meth:`send`."""
        return self.conn.mav

    def send(self, msg: Any) -> None:
        """Send one message (thread safe; signed if the link is)."""
        if self._closed:
            raise LinkError(f"link {self.url} is closed" + (f" ({self.lost})" if self.lost else ""))
        with self._io_lock:
            self.conn.mav.send(msg)
            self.sent += 1

    @property
    def fast_path(self) -> bool:
        """Raw fast I/O is possible: an unsigned UDP link and pymavlink's C CRC available."""
        return self._udp is not None and not self.signed and _mcrf4xx is not None and not self._closed

    def send_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> None:
        """Send a MAVLink 2 frame around an already packed (zero-trimmed) payload (unsigned links only).

        Raises
        ------
        LinkError
            The link is closed, signed or not UDP (use :meth:`send`).
        """
        if not self.fast_path:
            raise LinkError(f"link {self.url}: send_payload needs an open unsigned UDP link")
        with self._io_lock:
            mav = self.conn.mav
            head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                               msg_id & 0xFFFF, msg_id >> 16)
            crc = _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(head[1:] + payload, 0xFFFF))
            frame = head + payload + struct.pack("<H", crc)
            self.conn.write(frame)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(frame)
            self.sent += 1
        if self._tlog is not None:
            self._tlog.write(frame)

    def set_fast_handler(self, msg_ids: Iterable[int], handler: Callable[[int, bytes, int, int], bool] | None) -> None:
        """Route messages ``msg_ids`` to ``handler(msg_id, payload, src_system, src_component)`` on the
        reader thread before any decoding (CRC-checked MAVLink 2 frames only); it returns True when it
        consumed the message. ``None`` removes the handler. Ignored unless :attr:`fast_path`."""
        for i in msg_ids:
            if handler is None:
                self._fast.pop(int(i), None)
            else:
                self._fast[int(i)] = handler

    def _try_fast(self, data: bytes) -> bool:
        msg_id = data[7] | data[8] << 8 | data[9] << 16
        handler = self._fast.get(msg_id)
        if handler is None:
            return False
        cls = self._mavlink_map().get(msg_id)
        if cls is None:
            return False
        mtype = cls.msgname
        for sub in self._subs:  # someone else wants it decoded: take the normal path
            if not sub.fast_twin and (sub.types is None or mtype in sub.types):
                return False
        end = 10 + data[1]
        if len(data) < end + 2:
            return False
        crc = _mcrf4xx(bytes((cls.crc_extra,)), _mcrf4xx(data[1:end], 0xFFFF))
        if crc != data[end] | data[end + 1] << 8:
            return False
        if not handler(msg_id, data[10:end], data[5], data[6]):
            return False
        self.received += 1
        if self._tlog is not None:
            self._tlog.write(data[: end + 2 + (13 if data[2] & 1 else 0)])
        return True

    def _on_sent(self, msg: Any) -> None:
        if self._tlog is not None:
            msg._tx_wall = t = tlog_time()          # the send's time, as its .tlog record has it
            n = self._tlog.write(msg.get_msgbuf(), t)
            if msg.get_type() in TRANSFER_MESSAGES:
                self.transfer_n = n

    def _heartbeat_loop(self, rate: float) -> None:
        period = 1.0 / rate if rate > 0 else 1.0
        while not self._stop.is_set():
            try:
                self.send(self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4))
            except (LinkError, OSError):
                pass
            self._stop.wait(period)

    # -- receiving ---------------------------------------------------------------------------
    def _peer_closed(self) -> None:
        raise ConnectionResetError("connection closed by the vehicle")

    def _read_udp(self) -> None:
        """UDP reader: one recvfrom per datagram, fast handlers first, then pymavlink's parser."""
        conn, sock = self.conn, self._udp
        udpin = bool(getattr(conn, "udp_server", False))
        has_clients = hasattr(conn, "clients")
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                try:
                    select.select([sock], [], [], 0.05)
                except (OSError, ValueError):
                    if self._stop.is_set():
                        return
                    time.sleep(0.01)
                continue
            except ConnectionRefusedError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if udpin:  # what mavudp.recv does: replies go to every peer heard from
                if has_clients:
                    conn.clients.add(addr)
                    conn.clients_last_alive[addr] = time.time()
                conn.last_address = addr
            if self._fast and len(data) >= 12 and data[0] == 0xFD and not self.signed:
                try:
                    if self._try_fast(data):
                        continue
                except Exception:  # noqa: BLE001 - fall back to the normal path
                    pass
            try:
                with self._io_lock:
                    msgs = conn.mav.parse_buffer(data)
            except Exception:  # noqa: BLE001 - a bad packet must never kill the reader
                msgs = None
            for msg in msgs or ():
                if msg.get_type() != "BAD_DATA":
                    self._dispatch(msg)

    def _read_loop(self) -> None:
        if self._udp is not None:
            return self._read_udp()
        conn = self.conn
        stream = self.url.kind in ("tcp", "tcpin", "serial")
        while not self._stop.is_set():
            try:
                with self._io_lock:
                    msg = conn.recv_msg()
            except (OSError, ValueError, TypeError, struct.error) as exc:
                if self._stop.is_set():
                    return
                if stream and isinstance(exc, OSError):
                    self.lost = str(exc) or type(exc).__name__
                    self._closed = True
                    return
                msg = None
                time.sleep(0.01)
            except Exception:  # noqa: BLE001 - a bad packet must never kill the reader
                msg = None
            if msg is None:
                try:
                    conn.select(0.05)
                except (OSError, ValueError):
                    if self._stop.is_set():
                        return
                    time.sleep(0.01)
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            self._dispatch(msg)
