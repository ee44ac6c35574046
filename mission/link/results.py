"""Typed results of the mission and command microservices (MAVSDK style: one enum per service).

:class:`MissionResult` holds every ``MAV_MISSION_RESULT`` wire code (0..15) plus local outcomes
(timeout, protocol error, ...) numbered from 100; :class:`MavResult` holds every ``MAV_RESULT``
plus ``TIMEOUT``. ``.wire_name`` gives the MAVLink name used in error messages
("MAV_MISSION_NO_SPACE", "MAV_RESULT_DENIED"); ``.description`` a short explanation.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from planner.errors import CommandError, LinkError, MissionError, TransferError

__all__ = ["MissionResult", "MavResult", "TransferResult", "CommandResult", "mission_result",
           "mav_result", "TransferError", "CommandError", "LinkError", "MissionError"]


class MissionResult(IntEnum):
    """Outcome of a mission transfer: ``MAV_MISSION_RESULT`` codes, then local codes >= 100."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15
    # local outcomes (never on the wire)
    TIMEOUT = 100
    PROTOCOL_ERROR = 101
    BUSY = 102
    NO_SYSTEM = 103
    VERIFY_FAILED = 104
    UNKNOWN = 105

    @property
    def wire_name(self) -> str:
        """``MAV_MISSION_<NAME>`` for wire codes, the bare name for local ones."""
        return f"MAV_MISSION_{self.name}" if self.value < 100 else self.name

    @property
    def description(self) -> str:
        return _MISSION_TEXT[self]


_MISSION_TEXT = {
    MissionResult.ACCEPTED: "mission accepted",
    MissionResult.ERROR: "generic error / not accepting mission commands at all right now",
    MissionResult.UNSUPPORTED_FRAME: "a coordinate frame is not supported",
    MissionResult.UNSUPPORTED: "a command is not supported",
    MissionResult.NO_SPACE: "mission items exceed the vehicle's storage space",
    MissionResult.INVALID: "one of the parameters has an invalid value",
    MissionResult.INVALID_PARAM1: "param1 has an invalid value",
    MissionResult.INVALID_PARAM2: "param2 has an invalid value",
    MissionResult.INVALID_PARAM3: "param3 has an invalid value",
    MissionResult.INVALID_PARAM4: "param4 has an invalid value",
    MissionResult.INVALID_PARAM5_X: "x / param5 has an invalid value",
    MissionResult.INVALID_PARAM6_Y: "y / param6 has an invalid value",
    MissionResult.INVALID_PARAM7: "z / param7 has an invalid value",
    MissionResult.INVALID_SEQUENCE: "a mission item was received out of sequence",
    MissionResult.DENIED: "not accepting any mission commands from this communication partner",
    MissionResult.OPERATION_CANCELLED: "the vehicle cancelled the current mission operation",
    MissionResult.TIMEOUT: "no answer from the vehicle after the configured retries",
    MissionResult.PROTOCOL_ERROR: "the vehicle broke the mission protocol",
    MissionResult.BUSY: "another transfer is in progress",
    MissionResult.NO_SYSTEM: "no vehicle connected",
    MissionResult.VERIFY_FAILED: "the mission read back differs from the one uploaded",
    MissionResult.UNKNOWN: "unknown result",
}


def mission_result(code: int) -> MissionResult:
    """The :class:`MissionResult` of a wire ``MAV_MISSION_RESULT`` code (UNKNOWN if not defined)."""
    try:
        return MissionResult(int(code))
    except ValueError:
        return MissionResult.UNKNOWN


class MavResult(IntEnum):
    """Outcome of a command: ``MAV_RESULT`` codes plus ``TIMEOUT`` (local, 100)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    COMMAND_UNSUPPORTED_MAV_FRAME = 9
    TIMEOUT = 100
    UNKNOWN = 101

    @property
    def wire_name(self) -> str:
        return f"MAV_RESULT_{self.name}" if self.value < 100 else self.name

    @property
    def description(self) -> str:
        return _MAV_RESULT_TEXT[self]


_MAV_RESULT_TEXT = {
    MavResult.ACCEPTED: "command accepted and executed",
    MavResult.TEMPORARILY_REJECTED: "valid, but cannot be executed now (retry later)",
    MavResult.DENIED: "supported, but a parameter value is invalid",
    MavResult.UNSUPPORTED: "command not supported",
    MavResult.FAILED: "valid, but execution failed",
    MavResult.IN_PROGRESS: "being executed",
    MavResult.CANCELLED: "cancelled",
    MavResult.COMMAND_LONG_ONLY: "only accepted as COMMAND_LONG",
    MavResult.COMMAND_INT_ONLY: "only accepted as COMMAND_INT",
    MavResult.COMMAND_UNSUPPORTED_MAV_FRAME: "frame not supported",
    MavResult.TIMEOUT: "no COMMAND_ACK after the configured retries",
    MavResult.UNKNOWN: "unknown result",
}


def mav_result(code: int) -> MavResult:
    """The :class:`MavResult` of a wire ``MAV_RESULT`` code (UNKNOWN if not defined)."""
    try:
        return MavResult(int(code))
    except ValueError:
        return MavResult.UNKNOWN


@dataclass(frozen=True)
class TransferResult:
    """Outcome of a mission upload/clear (scipy ``OptimizeResult`` style: answer + how + status).

    Attributes
    ----------
    ok : the vehicle accepted (and, with ``verify``, the read-back matched)
    verified : a download after the upload matched the items (``compare_items``)
    items : number of items transferred
    seconds : wall time of the whole operation (including verify)
    retries : messages re-sent after a timeout (both phases)
    autopilot : MAV_AUTOPILOT of the vehicle (3 ArduPilot, 12 PX4, 0 generic)
    result : MissionResult
    message : one line for humans
    opaque_id : the plan id from MISSION_ACK (0 if the vehicle does not use plan ids)
    backend : "pymavlink" or "mavsdk"
    repeats : requests answered more than once (lost/duplicated packets)
    legacy_requests : requests that came as legacy MISSION_REQUEST (id 40)
    restarts : transfers started over with a fresh MISSION_COUNT after a stall (lossy links)
    """

    ok: bool
    verified: bool
    items: int
    seconds: float
    retries: int
    autopilot: int
    result: MissionResult
    message: str
    opaque_id: int = 0
    backend: str = "pymavlink"
    mission_type: int = 0
    repeats: int = 0
    legacy_requests: int = 0
    restarts: int = 0


@dataclass(frozen=True)
class CommandResult:
    """Outcome of one COMMAND_LONG (final COMMAND_ACK).

    ``attempts`` counts COMMAND_LONG sends (confirmation = attempts - 1 on the last one);
    ``progress`` is the last IN_PROGRESS percentage seen (255 = unknown, None = none).
    """

    command: int
    result: MavResult
    attempts: int
    seconds: float
    progress: int | None = None
    result_param2: int = 0
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.result == MavResult.ACCEPTED
