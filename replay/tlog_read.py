"""Reading MAVLink telemetry logs (.tlog): framing check, messages, the vehicle in them.

A .tlog is a sequence of records: an 8-byte big-endian microsecond timestamp, then one raw
MAVLink 1 or 2 packet (what ``secure-route fly --tlog``, QGroundControl and MAVProxy write, both
directions). :func:`check_tlog` walks the framing so that a file cut short or damaged is a
one-line :class:`~replay.errors.ReplayError` (pymavlink itself skips a cut tail silently), as
is a record whose timestamp is not a time between 1970 and 2100 or lies hours away from both
its neighbours (a damaged timestamp: MAVLink's CRC does not cover it);
:func:`read_messages` reads the packets with pymavlink (``mavutil.mavlink_connection`` on the
file, MAVLink 2 dialect). The reader is ``mavutil.mavmmaplog``, the class
``mavutil.mavlink_connection`` picks for an existing .tlog file, opened directly: that function
guesses from the name (a name with ``:`` can become a UDP socket, a path containing ``/bin/`` is
executed).
"""

from __future__ import annotations

import os
import struct
from typing import Any

import numpy as np

from mission.link.items import MissionItem

from .errors import ReplayError, read_file_start

__all__ = ["check_tlog", "read_messages", "is_rrd", "mission_item", "find_vehicle", "KEEP"]

KEEP = frozenset({"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_CURRENT", "MISSION_ITEM_REACHED",
                  "STATUSTEXT", "NAMED_VALUE_INT", "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK",
                  "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK",
                  "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST",
                  # the vehicle's own report of the countermeasure output (replay.tlog_outputs)
                  "RELAY_STATUS", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "PARAM_VALUE"})
_GCS_TYPE, _INVALID_AUTOPILOT = 6, 8
MAX_TIMESTAMP_US = 4_102_444_800_000_000
"""2100-01-01 in microseconds since the epoch: a record stamped later (or at 0) is damaged. The
window also keeps every flight time (a difference of two stamps) inside rerun's int64
nanosecond durations (292 years); logs of a vehicle without a clock (1970) stay readable."""
STAMP_JUMP_US = 3_600_000_000
"""A record stamped more than an hour away from both its neighbours, which agree with each other
within the hour, is damaged (a clock step moves every later record, not one)."""


def _mavutil():
    os.environ["MAVLINK20"] = "1"    # before pymavlink.mavutil is imported: MAVLink 2 dialect
    from pymavlink import mavutil

    if not mavutil.mavlink.__name__.startswith("pymavlink.dialects.v20"):
        mavutil.set_dialect(getattr(mavutil, "current_dialect", None) or "ardupilotmega")
    return mavutil


def is_rrd(path: str | os.PathLike) -> bool:
    """The file starts like a rerun recording (``RRF``), not a telemetry log."""
    try:
        with open(os.fspath(path), "rb") as fh:
            return fh.read(3) == b"RRF"
    except OSError:
        return False


def check_tlog(path: str | os.PathLike) -> int:
    """Walk the records of a .tlog (8-byte timestamp + one MAVLink 1/2 packet each).

    Returns
    -------
    int : number of records.

    Raises
    ------
    ReplayError
        Missing, empty, not a telemetry log, cut short (truncated) or damaged (one line, with
        the byte offset).
    """
    p, data = read_file_start(path, "a MAVLink telemetry log", dir_what="a telemetry log")
    off = n = 0
    size = len(data)
    starts: list[int] = []
    while off < size:
        if size - off < 9:
            raise _cut(p, off, n)
        magic = data[off + 8]
        if magic == 0xFD:
            if size - off < 18:
                raise _cut(p, off, n)
            length = 8 + 12 + data[off + 9] + (13 if data[off + 10] & 1 else 0)
        elif magic == 0xFE:
            if size - off < 10:
                raise _cut(p, off, n)
            length = 8 + 8 + data[off + 9]
        else:
            what = "not a MAVLink telemetry log" if n == 0 else "corrupt telemetry log"
            raise ReplayError(f"{p}: {what} (record {n + 1} at byte {off} does not hold a "
                              f"MAVLink packet: byte 0x{magic:02x} where 0xFD/0xFE belongs)")
        if off + length > size:
            raise _cut(p, off, n)
        starts.append(off)
        off += length
        n += 1
    if n and struct.unpack(">Q", data[:8])[0] == 0:
        raise ReplayError(f"{p}: not a timestamped telemetry log (first timestamp is 0)")
    _check_stamps(p, data, np.asarray(starts, dtype=np.int64))
    return n


def _check_stamps(p: str, data: bytes, starts: np.ndarray) -> None:
    """Every record's timestamp lies in 1970..2100 and is no lone outlier (:data:`STAMP_JUMP_US`)."""
    raw = np.frombuffer(data, dtype=np.uint8)[starts[:, None] + np.arange(8)]
    stamps = np.ascontiguousarray(raw).view(">u8").ravel()
    bad = (stamps == 0) | (stamps >= MAX_TIMESTAMP_US)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ReplayError(f"{p}: corrupt telemetry log (record {i + 1} at byte {starts[i]}: "
                          f"timestamp {int(stamps[i])} us is not a time between 1970 and 2100)")
    s = stamps.astype(np.int64)
    if s.size < 3:
        return
    far = np.abs(np.diff(s)) > STAMP_JUMP_US                 # record i vs i + 1
    agree = np.abs(s[2:] - s[:-2]) <= STAMP_JUMP_US          # records i - 1 and i + 1
    lone = np.zeros(s.size, dtype=bool)
    lone[1:-1] = far[:-1] & far[1:] & agree
    lone[0] = far[0] and not far[1]
    lone[-1] = far[-1] and not far[-2]
    if lone.any():
        i = int(np.flatnonzero(lone)[0])
        j = i + 1 if i == 0 else i - 1
        raise ReplayError(f"{p}: corrupt telemetry log (record {i + 1} at byte {starts[i]}: "
                          f"timestamp {(s[i] - s[j]) / 3.6e9:+.1f} h away from its neighbours)")


def _cut(p: str, off: int, n: int) -> ReplayError:
    return ReplayError(f"{p}: truncated telemetry log (record {n + 1} at byte {off} is cut short "
                       f"after {n} complete records)")


def read_messages(path: str, strict: bool = True, keep: frozenset = KEEP) -> list:
    """(t seconds since the epoch, message) of the types ``keep``, in file order.

    Raises
    ------
    ReplayError
        See :func:`check_tlog` (``strict``); a packet with a bad CRC (``strict``).
    """
    if strict:
        check_tlog(path)
    elif not os.path.isfile(path):
        raise ReplayError(f"{path}: no such file")
    mavutil = _mavutil()
    try:       # what mavutil.mavlink_connection(path) opens for a .tlog, without its guesses
        conn = mavutil.mavmmaplog(path)     # (a path containing "/bin/" would be executed!)
    except Exception as exc:
        raise ReplayError(f"{path}: cannot open the telemetry log: "
                          f"{' '.join(str(exc).split())[:200]}") from None
    out = []
    try:
        while True:
            try:
                msg = conn.recv_msg()
            except Exception as exc:                 # pymavlink on a damaged tail
                if strict:
                    raise ReplayError(f"{path}: corrupt telemetry log "
                                      f"({' '.join(str(exc).split())[:200]})") from None
                break
            if msg is None:
                break
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if strict and "CRC" in reason.upper() or strict and "signature" in reason:
                    raise ReplayError(f"{path}: corrupt telemetry log (message {len(out) + 1}: "
                                      f"{' '.join(reason.split())[:120]})")
                continue
            t = float(getattr(msg, "_timestamp", 0.0))
            if not 0.0 < t < MAX_TIMESTAMP_US / 1e6:     # damaged stamp (lenient: skipped)
                if strict:
                    raise ReplayError(f"{path}: corrupt telemetry log (message {len(out) + 1}: "
                                      f"timestamp {t:.6g} s is not a time between 1970 and 2100)")
                continue
            if mtype in keep:
                out.append((t, msg))
    finally:
        try:
            conn.close()
        except Exception:        # noqa: BLE001 - nothing to do about a reader that cannot close
            pass
    return out


def mission_item(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT / MISSION_ITEM (float degrees) message as a MissionItem."""
    if msg.get_type() == "MISSION_ITEM":                       # float lat/lon degrees
        x, y = int(round(float(msg.x) * 1e7)), int(round(float(msg.y) * 1e7))
    else:
        x, y = int(msg.x), int(msg.y)
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                       int(msg.autocontinue), float(msg.param1), float(msg.param2),
                       float(msg.param3), float(msg.param4), x, y, float(msg.z),
                       int(getattr(msg, "mission_type", 0) or 0))


def find_vehicle(msgs: list, path: str) -> tuple[int, int, int]:
    """(sysid, compid, MAV_AUTOPILOT) of the flight controller."""
    for _t, m in msgs:
        if m.get_type() == "HEARTBEAT" and m.type != _GCS_TYPE and \
                m.autopilot != _INVALID_AUTOPILOT:
            return m.get_srcSystem(), m.get_srcComponent(), int(m.autopilot)
    for _t, m in msgs:
        if m.get_type() in ("GLOBAL_POSITION_INT", "MISSION_CURRENT"):
            return m.get_srcSystem(), m.get_srcComponent(), 0
    raise ReplayError(f"{path}: no vehicle in the telemetry log (no HEARTBEAT of a flight "
                      "controller, no position)")
