"""The MAVLink parameter microservice, GCS side: read and set one parameter, with retries.

``PARAM_REQUEST_READ`` is answered by a ``PARAM_VALUE``; ``PARAM_SET`` is acknowledged by the
``PARAM_VALUE`` echo of the same ``param_id`` carrying the value now in force (a vehicle may clamp
it). Neither has another acknowledgement, and an unknown name gets no answer at all (ArduPilot,
PX4), so both are re-sent after ``timeout`` s up to ``retries`` times, as QGroundControl's
parameter manager does.

References
----------
MAVLink parameter protocol, https://mavlink.io/en/services/parameter.html ("Read Single
Parameter", "Write Parameters", "Timeouts/Retries").
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any

from planner.errors import CommandError, LinkError

__all__ = ["ParamValue", "read_param", "set_param", "param_name", "MAV_PARAM_TYPE_REAL32",
           "MAV_PARAM_TYPE_INT32", "PARAM_ID_LEN", "GLITCH_NAMES", "LEGACY_GLITCH_NAMES"]

#: ArduPilot SITL's GPS glitch offsets (latitude deg, longitude deg, altitude m): 4.5 and later
GLITCH_NAMES = ("SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y", "SIM_GPS1_GLTCH_Z")
#: ... and before 4.5 (the GCS's physical attack and the embedded vehicle use the same names)
LEGACY_GLITCH_NAMES = ("SIM_GPS_GLITCH_X", "SIM_GPS_GLITCH_Y", "SIM_GPS_GLITCH_Z")
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_LEN = 16


@dataclass(frozen=True)
class ParamValue:
    """One ``PARAM_VALUE`` answer."""

    name: str
    value: float
    type: int
    index: int
    count: int
    attempts: int
    seconds: float


def param_name(raw: str | bytes) -> str:
    """A ``param_id`` field (str or bytes, up to 16 characters) as a str without NULs."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", errors="replace")
    return raw.split("\0", 1)[0][:PARAM_ID_LEN]


def _check(link: Any, name: str) -> bytes:
    if link.closed:
        raise LinkError(f"link {link.url} is closed")
    if not link.target_system:
        raise LinkError(f"no vehicle on {link.url} yet (no heartbeat)")
    if not name or len(name) > PARAM_ID_LEN or not name.isascii():
        raise CommandError(f"parameter name {name!r}: must be 1-{PARAM_ID_LEN} ASCII characters")
    return name.encode("ascii")


def _exchange(link: Any, name: str, send: Any, timeout: float, retries: int, what: str
              ) -> ParamValue:
    t0 = time.perf_counter()
    attempts = 0
    with link.subscribe({"PARAM_VALUE"}, lambda m: param_name(m.param_id) == name) as sub:
        for _ in range(int(retries) + 1):
            send()
            attempts += 1
            m = sub.get(timeout)
            if m is not None:
                return ParamValue(name, _decode(link, m), int(m.param_type),
                                  int(m.param_index), int(m.param_count), attempts,
                                  time.perf_counter() - t0)
    raise CommandError(f"{what}: no PARAM_VALUE for {name} after {attempts} attempts "
                       f"({timeout:g} s each): the vehicle has no such parameter")


#: integer MAV_PARAM_TYPEs (UINT8..INT32): PX4 sends them byte-wise in the float field
_INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
_PX4 = 12


def _bytewise(link: Any) -> bool:
    """PX4 encodes integer parameters byte-wise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE);
    ArduPilot casts them to float (C_CAST)."""
    return int(getattr(link, "autopilot", 0)) == _PX4


def _decode(link: Any, m: Any) -> float:
    """A PARAM_VALUE's value as a number (an integer sent byte-wise unpacked)."""
    fmt = _INT_TYPES.get(int(m.param_type))
    if fmt is None or not _bytewise(link):
        return float(m.param_value)
    raw = struct.pack("<f", float(m.param_value))
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def read_param(link: Any, name: str, *, timeout: float = 0.5, retries: int = 3) -> ParamValue:
    """Read one parameter by name (``PARAM_REQUEST_READ`` with ``param_index = -1``).

    Raises
    ------
    CommandError
        No answer after the retries (unknown parameter) or a bad name.
    LinkError
        The link is closed or no vehicle is known yet.

    References
    ----------
    MAVLink parameter protocol, "Read Single Parameter".
    """
    pid = _check(link, name)

    def send() -> None:
        link.send(link.mav.param_request_read_encode(link.target_system, link.target_component,
                                                     pid, -1))
    return _exchange(link, name, send, timeout, retries, "read parameter")


def set_param(link: Any, name: str, value: float, *, type: int = MAV_PARAM_TYPE_REAL32,
              timeout: float = 0.5, retries: int = 3) -> ParamValue:
    """Set one parameter (``PARAM_SET``) and wait for its ``PARAM_VALUE`` echo.

    ``type`` is the parameter's MAV_PARAM_TYPE; an INT32 value is sent byte-wise in the float
    field to PX4 (its PARAM_ENCODE_BYTEWISE) and as a float to ArduPilot (C_CAST); answers are
    decoded the same way.

    Returns
    -------
    ParamValue
        The value the vehicle now holds (it may differ from ``value`` if the vehicle clamped it).

    Raises
    ------
    CommandError
        No echo after the retries (unknown parameter), a bad name or a non-finite value.
    LinkError
        The link is closed or no vehicle is known yet.

    References
    ----------
    MAVLink parameter protocol, "Write Parameters".
    """
    pid = _check(link, name)
    v = float(value)
    if not math.isfinite(v):
        raise CommandError(f"parameter {name}: value {value!r} is not finite")
    wire = v
    if type == MAV_PARAM_TYPE_INT32 and _bytewise(link):
        wire = struct.unpack("<f", struct.pack("<i", int(round(v))))[0]

    def send() -> None:
        link.send(link.mav.param_set_encode(link.target_system, link.target_component, pid,
                                            wire, int(type)))
    return _exchange(link, name, send, timeout, retries, "set parameter")
