"""A MAVLink connection to one vehicle: URL parsing, GCS heartbeat, discovery, signing, tlog.

One reader thread receives and parses every message and dispatches it to subscribers (a queue
each, or a callback run on the reader thread for latency-critical protocol code), so the mission
transfer, the command client and the scheduler can share one link concurrently::

    with open_link("udpin:127.0.0.1:14550") as link:
        with link.subscribe({"COMMAND_ACK"}) as sub:
            link.send(link.mav.command_long_encode(...))
            ack = sub.get(timeout=1.5)

Sending is serialised by a lock (pymavlink's sequence number and signing timestamp are not thread
safe). A background thread sends our GCS HEARTBEAT at 1 Hz (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID).

The threads, raw I/O and the upload fast path live in :mod:`mission.link.io`; URL parsing and
signing key files in :mod:`mission.link.url` (re-exported here).

Signing key files (``signing_key``): exactly 32 bytes = the raw secret key; anything else = a
passphrase (first line, surrounding whitespace stripped) hashed with SHA-256, as MAVProxy's
``signing setup <passphrase>`` does. A signed link signs everything it sends and rejects every
unsigned or wrongly signed message.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported anywhere: MAVLink 2 dialect

import collections
import logging
import threading
import time
from typing import Any, Callable, Iterable

from pymavlink import mavutil

from planner.errors import LinkError

from mission.link.items import TRANSFER_MESSAGES
from mission.link.statustext import TextChunks
from mission.link.io import MAV_AUTOPILOT_INVALID, MAV_TYPE_GCS, LinkIO, Subscription, Tlog, tlog_time
from mission.link.url import LinkURL, load_signing_key, parse_url

__all__ = ["LinkURL", "parse_url", "open_link", "Link", "Subscription", "load_signing_key",
           "mavlink", "mavutil", "MAV_STATE_NAMES", "AUTOPILOT_NAMES"]

mavlink = mavutil.mavlink
if not mavlink.__name__.startswith("pymavlink.dialects.v20"):  # pragma: no cover
    raise ImportError("pymavlink.mavutil was imported before MAVLINK20=1 was set (MAVLink 1 dialect "
                      f"{mavlink.__name__}); import mission.link.connection first")

MAV_STATE_NAMES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE",
                   5: "CRITICAL", 6: "EMERGENCY", 7: "POWEROFF", 8: "FLIGHT_TERMINATION"}
AUTOPILOT_NAMES = {0: "generic", 3: "ArduPilot", 12: "PX4"}
_BOOTING = (1, 2)  # MAV_STATE_BOOT, MAV_STATE_CALIBRATING
_log = logging.getLogger("mission.link.connection")


class Link(LinkIO):
    """One MAVLink connection to one vehicle (create it with :func:`open_link`).

    Attributes (updated from the vehicle's HEARTBEAT by the reader thread)
    ----------
    target_system, target_component : the vehicle's ids (0 until discovered)
    autopilot : MAV_AUTOPILOT (3 ArduPilot, 12 PX4, 0 generic); vehicle_type : MAV_TYPE
    system_status : MAV_STATE; base_mode, custom_mode : flight mode fields
    peer_signed : the vehicle's messages carry a MAVLink 2 signature
    statustexts : the last STATUSTEXT lines from the vehicle (deque of str; chunks joined)
    plan_ids : mission_type -> opaque_id from the last MISSION_ACK (upload) / MISSION_COUNT
        (download); compare with MISSION_CURRENT.mission_id to detect plan changes (0 = unused)
    """

    def __init__(self, conn: Any, url: LinkURL, *, source_system: int, source_component: int,
                 signing_key: bytes | None = None, tlog: Tlog | None = None,
                 target_system: int | None = None, heartbeat_rate: float = 1.0):
        self.conn = conn
        self.url = url
        self.source_system = int(source_system)
        self.source_component = int(source_component)
        self.signed = signing_key is not None
        self.target_system = int(target_system or 0)
        self.target_component = 0
        self._want_system = target_system
        self.autopilot = 0
        self.vehicle_type = 0
        self.system_status = 0
        self.base_mode = 0
        self.custom_mode = 0
        self.last_heartbeat = 0.0
        self.peer_signed = False
        self.statustexts: collections.deque[str] = collections.deque(maxlen=50)
        self._texts = TextChunks()        # long texts arrive in chunks (PX4)
        self.plan_ids: dict[int, int] = {}  # mission_type -> opaque_id of the last upload/download
        self.received = 0
        self.last_rx_wall: float | None = None   # arrival stamp of the vehicle's last message
        self.sent = 0
        self.gcs_heartbeats_seen = 0
        self.transfer_n = 0   # .tlog record number of the last mission-transfer message
        self._tlog = tlog
        self._owns_tlog = True          # open_link: False for a shared Tlog
        self._io_lock = threading.Lock()
        self._subs_lock = threading.Lock()
        self._subs: tuple[Subscription, ...] = ()
        self._stop = threading.Event()
        self._vehicle = threading.Event()
        self._status_cv = threading.Condition()
        self._closed = False
        self._fast: dict[int, Callable[[int, bytes, int, int], bool]] = {}
        self._udp = conn.port if url.kind in ("udpin", "udpout") and hasattr(conn, "port") else None
        self.lost: str | None = None  # why the connection died (stream links), None while alive
        for hook in ("handle_eof", "handle_disconnect"):  # pymavlink would print and spin on TCP EOF
            if hasattr(conn, hook):
                setattr(conn, hook, self._peer_closed)
        if tlog is not None:
            conn.mav.send_callback = self._on_sent
            conn.mav.send_callback_args = ()
            conn.mav.send_callback_kwargs = {}
        self._reader = threading.Thread(target=self._read_loop, name=f"mavlink-rx {url}", daemon=True)
        self._heart = threading.Thread(target=self._heartbeat_loop, args=(heartbeat_rate,),
                                       name=f"mavlink-hb {url}", daemon=True)
        self._reader.start()
        self._heart.start()

    def _dispatch(self, msg: Any) -> None:
        self.received += 1
        mtype = msg.get_type()
        msg._rx_wall = t = tlog_time()  # the arrival's time, as its .tlog record has it
        if self.is_from_target(msg):    # (at once: a silence check must not miss an arrival
            self.last_rx_wall = t       # whose subscribers have not run yet)
        if self._tlog is not None:   # the record number orders the flight's start (transfer_n)
            msg._tlog_n = self._tlog.write(msg.get_msgbuf(), t)
            if mtype in TRANSFER_MESSAGES:
                self.transfer_n = msg._tlog_n
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif mtype == "STATUSTEXT" and self.is_from_target(msg):
            self.statustexts.extend(self._texts.feed(msg))
        for sub in self._subs:
            if sub.types is None or mtype in sub.types:
                try:
                    sub._offer(msg)
                except Exception:  # noqa: BLE001 - a subscriber's bug must not stop the link
                    _log.exception("subscriber of %s failed on %s", self.url, mtype)

    def _on_heartbeat(self, msg: Any) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.type == MAV_TYPE_GCS or src == self.source_system and comp == self.source_component:
            self.gcs_heartbeats_seen += 1
            return
        if msg.autopilot == MAV_AUTOPILOT_INVALID:
            return  # a camera, gimbal, companion...: not a flight controller
        if self.target_component == 0:
            if self._want_system not in (None, 0) and src != self._want_system:
                return
            self.target_system, self.target_component = src, comp
        if (src, comp) != (self.target_system, self.target_component):
            return
        with self._status_cv:
            self.autopilot = msg.autopilot
            self.vehicle_type = msg.type
            self.system_status = msg.system_status
            self.base_mode = msg.base_mode
            self.custom_mode = msg.custom_mode
            self.last_heartbeat = time.monotonic()
            self.peer_signed = bool(msg._header.incompat_flags & 1)
            self._status_cv.notify_all()
        self._vehicle.set()

    def is_from_target(self, msg: Any) -> bool:
        """The message comes from the vehicle and is addressed to us (or broadcast)."""
        if msg.get_srcSystem() != self.target_system:
            return False
        if self.target_component and msg.get_srcComponent() != self.target_component:
            return False
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.source_system):
            return False
        tc = getattr(msg, "target_component", 0)
        return tc in (0, self.source_component)

    def subscribe(self, types: Iterable[str] | str | None = None, predicate: Callable[[Any], bool] | None = None,
                  *, callback: Callable[[Any], None] | None = None, from_target: bool = True) -> Subscription:
        """Receive messages of ``types`` (None: all) for which ``predicate(msg)`` holds.

        Parameters
        ----------
        types : message type names, e.g. ``{"MISSION_ACK"}``
        predicate : extra filter, run on the reader thread
        callback : if given, called with each message ON THE READER THREAD (keep it short and
            non-blocking); otherwise messages are queued for :meth:`Subscription.get`
        from_target : only messages from the vehicle addressed to us (or broadcast)

        Subscribe BEFORE sending the request whose answer you wait for.
        """
        if isinstance(types, str):
            types = {types}
        sub = Subscription(self, frozenset(types) if types is not None else None, predicate, callback, from_target)
        with self._subs_lock:
            self._subs = self._subs + (sub,)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._subs_lock:
            self._subs = tuple(s for s in self._subs if s is not sub)

    def wait(self, types: Iterable[str] | str | None, predicate: Callable[[Any], bool] | None = None,
             timeout: float = 1.0, *, from_target: bool = True) -> Any | None:
        """The next matching message within ``timeout`` s, or None (only messages arriving after the call)."""
        with self.subscribe(types, predicate, from_target=from_target) as sub:
            return sub.get(timeout)

    # -- vehicle state -----------------------------------------------------------------------
    def wait_heartbeat(self, timeout: float) -> bool:
        """Wait until a vehicle heartbeat has been seen; True if one was."""
        return self._vehicle.wait(timeout)

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Wait while the vehicle reports MAV_STATE_BOOT / CALIBRATING (ArduPilot refuses missions then).

        MAV_STATE_UNINIT (0) counts as ready: mavsdk's server components report it all the time.

        Raises
        ------
        LinkError
            Still booting after ``timeout`` s, or no vehicle heartbeat at all.
        """
        if not self._vehicle.wait(timeout):
            raise LinkError(f"no heartbeat from {self.url} within {timeout:.1f} s")
        deadline = time.monotonic() + timeout
        with self._status_cv:
            while self.system_status in _BOOTING:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"vehicle {self.target_system} still in MAV_STATE_"
                                    f"{MAV_STATE_NAMES.get(self.system_status, self.system_status)} "
                                    f"after {timeout:.1f} s")
                self._status_cv.wait(left)

    @property
    def autopilot_name(self) -> str:
        return AUTOPILOT_NAMES.get(self.autopilot, f"autopilot {self.autopilot}")

    def signing_counts(self) -> dict[str, int]:
        """Rejected input so far: unsigned messages and messages with a bad signature."""
        s = self.conn.mav.signing
        return {"unsigned_rejected": int(s.reject_count), "bad_signature": int(s.badsig_count)}

    def silence_hint(self) -> str:
        """Why the vehicle may be silent (signing mismatch hints), '' if nothing to say."""
        hints = []
        if self.signed:
            c = self.signing_counts()
            if c["unsigned_rejected"]:
                hints.append(f"{c['unsigned_rejected']} unsigned messages rejected: the vehicle does not sign")
            if c["bad_signature"]:
                hints.append(f"{c['bad_signature']} messages with a bad signature: wrong signing key?")
        elif self.peer_signed:
            hints.append("the vehicle signs its messages and may ignore ours: give the signing key")
        return "; ".join(hints)

    # -- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the reader and heartbeat threads and close the connection (idempotent)."""
        if self._stop.is_set():
            return
        self._closed = True
        self._stop.set()
        for t in (self._heart, self._reader):
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        for sub in self._subs:
            sub.close()
        try:
            self.conn.close()
        except OSError:
            pass
        if self._tlog is not None and self._owns_tlog:
            self._tlog.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"<Link {self.url} target={self.target_system}/{self.target_component} "
                f"{self.autopilot_name} {MAV_STATE_NAMES.get(self.system_status, self.system_status)}>")


def open_link(url: str, *, source_system: int = 255, source_component: int = 190,
              signing_key: str | bytes | os.PathLike | None = None, tlog: str | os.PathLike | None = None,
              heartbeat_timeout: float | None = 5.0, baud: int | None = None,
              target_system: int | None = None) -> Link:
    """Open a MAVLink connection, start our GCS heartbeat and wait for the vehicle's.

    Parameters
    ----------
    url : str
        See :func:`parse_url` (pymavlink and MAVSDK forms).
    source_system, source_component : int
        Our ids (255/190 = a GCS, MAV_COMP_ID_MISSIONPLANNER).
    signing_key : path or 32 bytes, optional
        MAVLink 2 signing (see :func:`load_signing_key`): sign all output, reject unsigned input.
    tlog : path or :class:`mission.link.io.Tlog`, optional
        Write all traffic in and out as a .tlog (8-byte big-endian usec timestamp + raw packet).
        A Tlog object is shared, not owned: closing the link leaves it open (a reopened link
        goes on writing the same file, in order).
    heartbeat_timeout : float or None
        Seconds to wait for the first vehicle heartbeat (None: do not wait).
    baud : int, optional
        Serial baud rate if the URL gives none.
    target_system : int, optional
        Only accept this system id as the vehicle (default: the first autopilot heard).

    Returns
    -------
    Link

    Raises
    ------
    LinkError
        Bad URL, cannot open/connect, no vehicle heartbeat within the timeout (with signing hints).

    References
    ----------
    MAVLink heartbeat/connection protocol (https://mavlink.io/en/services/heartbeat.html) and
    message signing (https://mavlink.io/en/guide/message_signing.html).
    """
    parsed = parse_url(url, baud=baud)
    key = load_signing_key(signing_key) if signing_key is not None else None
    owned = tlog is not None and not isinstance(tlog, Tlog)
    log = Tlog(tlog) if owned else tlog
    try:
        kw: dict[str, Any] = {}
        if parsed.kind == "serial":
            kw["baud"] = parsed.baud
        if parsed.kind == "tcp":
            kw["retries"] = 1
        conn = mavutil.mavlink_connection(parsed.pymavlink(), source_system=source_system,
                                          source_component=source_component, **kw)
    except (OSError, ValueError) as exc:
        if owned:
            log.close()
        text = getattr(exc, "strerror", None) or str(exc)
        raise LinkError(f"cannot open {url}: {text}") from None
    except Exception as exc:  # pymavlink raises odd types (serial.SerialException...)
        if owned:
            log.close()
        raise LinkError(f"cannot open {url}: {exc}") from None
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
    link = Link(conn, parsed, source_system=source_system, source_component=source_component,
                signing_key=key, tlog=log, target_system=target_system)
    link._owns_tlog = owned
    if heartbeat_timeout is not None and not link.wait_heartbeat(heartbeat_timeout):
        hint = link.silence_hint()
        if not hint and link.gcs_heartbeats_seen:
            hint = "only GCS heartbeats were heard"
        link.close()
        raise LinkError(f"no heartbeat from {url} within {heartbeat_timeout:.1f} s" + (f" ({hint})" if hint else ""))
    return link
