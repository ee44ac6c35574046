"""Vehicle side of the MAVLink command protocol for the simulated vehicle.

Every ``COMMAND_LONG`` / ``COMMAND_INT`` addressed to the vehicle gets exactly one
``COMMAND_ACK`` (unknown commands: ``MAV_RESULT_UNSUPPORTED``); a ``SET_MODE`` message gets
a ``COMMAND_ACK`` with ``command = 11`` as ArduPilot sends. A refused command also gets a
STATUSTEXT saying why (e.g. ``PreArm: Need Position Estimate``).

Commands: COMPONENT_ARM_DISARM (400; param2 = 21196 forces), DO_SET_MODE (176; param2 =
ArduCopter mode number or PX4 main mode, param3 = PX4 sub mode), NAV_TAKEOFF (22),
NAV_LAND (21) and NAV_RETURN_TO_LAUNCH (20) as mode switches, MISSION_START (300),
DO_SET_MISSION_CURRENT (224), DO_CHANGE_SPEED (178), DO_SET_RELAY (181), DO_SET_SERVO (183),
DO_SET_ACTUATOR (187), SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE (512),
REQUEST_AUTOPILOT_CAPABILITIES (520). PX4 answers DO_SET_RELAY / DO_SET_SERVO
UNSUPPORTED (field notes).

References
----------
MAVLink command protocol (mavlink.io/en/services/command.html); ``MAV_CMD``, ``MAV_RESULT``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mission.vehicle_types import (
    DO_CHANGE_SPEED, DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO, MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED, NAV_LAND, NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF, SEV_WARNING, ModeSpec,
)

if TYPE_CHECKING:
    from mission.vehicle import Vehicle

CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_MISSION_START = 400, 176, 300
CMD_DO_SET_MISSION_CURRENT, CMD_SET_MESSAGE_INTERVAL = 224, 511
CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES = 512, 520
MSG_SET_MODE = 11
FORCE_MAGIC = 21196
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


class CommandServer:
    """Answers commands for one :class:`~mission.vehicle.Vehicle`."""

    HANDLED = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")

    def __init__(self, vehicle: Vehicle):
        self.v = vehicle
        self.ap = vehicle.autopilot
        self.p = vehicle.autopilot.p

    def handle(self, m, peer: tuple[int, int], now: float) -> None:
        """Execute one command message from ``peer`` and send its COMMAND_ACK."""
        t = m.get_type()
        if t == "SET_MODE":
            result = self._set_mode(int(m.base_mode), int(m.custom_mode), None)
            self._ack(peer, MSG_SET_MODE, result)
            return
        if t == "COMMAND_INT":
            params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        else:
            params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        command = int(m.command)
        result, text, after = self._execute(command, [float(p) for p in params])
        if text:
            self.v.statustext(SEV_WARNING, text)
        self._ack(peer, command, result)
        if after is not None:
            after()  # e.g. REQUEST_MESSAGE: the ACK first, then the message

    def _ack(self, peer: tuple[int, int], command: int, result: int) -> None:
        self.v.mav.command_ack_send(command, result, 0, 0, peer[0], peer[1])

    def _set_mode(self, base_mode: int, custom: int, sub: float | None) -> int:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED  # only custom modes, as ArduPilot and PX4
        if self.p.name == "px4" and sub is not None:  # DO_SET_MODE: param2 main, param3 sub
            custom = (int(custom) << 16) | (int(sub) << 24)
        spec: ModeSpec | None = self.p.mode_by_custom(int(custom))
        if spec is None:
            return MAV_RESULT_FAILED
        self.ap.set_mode(spec)
        return MAV_RESULT_ACCEPTED

    def _execute(self, c: int, p: list[float]):
        """Returns (MAV_RESULT, STATUSTEXT or None, action to run after the ACK or None)."""
        ap, v = self.ap, self.v
        if c in self.p.unsupported_commands:
            return MAV_RESULT_UNSUPPORTED, None, None
        if c == CMD_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return MAV_RESULT_DENIED, None, None
            result, text = ap.arm(p[0] == 1.0, force=int(p[1]) == FORCE_MAGIC)
            return result, text, None
        if c == CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not math.isfinite(p[1]):
                return MAV_RESULT_DENIED, None, None
            sub = p[2] if math.isfinite(p[2]) else 0.0
            return self._set_mode(int(p[0]), int(p[1]), sub), None, None
        if c == NAV_TAKEOFF:
            result, text = ap.takeoff(p[6])
            return result, text, None
        if c in (NAV_LAND, NAV_RETURN_TO_LAUNCH):
            spec = self.p.mode("LAND" if c == NAV_LAND else "RTL")
            if not ap.armed:
                return MAV_RESULT_FAILED, f"{spec.name}: not armed", None
            ap.set_mode(spec)
            return MAV_RESULT_ACCEPTED, None, None
        if c == CMD_MISSION_START:
            result, text = ap.mission_start(p[0], p[1])
            return result, text, None
        if c == CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0]) if math.isfinite(p[0]) else -2
            ok = ap.set_current(seq, reset_jumps=p[1] == 1.0)
            return ((MAV_RESULT_ACCEPTED, None, v.send_mission_current) if ok
                    else (MAV_RESULT_FAILED, f"Mission: seq {seq} out of range", None))
        if c == DO_CHANGE_SPEED:
            return ap.change_speed(p[0], p[1]), None, None
        if c == DO_SET_RELAY:
            result = ap.outputs.set_relay(p[0], p[1], "command")
            text = f"Relay {p[0]:g}: not configured" if result == MAV_RESULT_FAILED else None
            return result, text, None
        if c == DO_SET_SERVO:
            result = ap.outputs.set_servo(p[0], p[1], "command")
            text = f"Servo {p[0]:g}: not available" if result == MAV_RESULT_FAILED else None
            return result, text, None
        if c == DO_SET_ACTUATOR:
            return ap.outputs.set_actuators(p[:6], p[6], "command"), None, None
        if c == CMD_SET_MESSAGE_INTERVAL:
            ok = v.set_message_interval(int(p[0]), p[1])
            return (MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED), None, None
        if c == CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if not v.can_send_message(msg_id):
                return MAV_RESULT_UNSUPPORTED, None, None
            return MAV_RESULT_ACCEPTED, None, lambda: v.send_message_by_id(msg_id)
        if c == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return MAV_RESULT_ACCEPTED, None, lambda: v.send_message_by_id(148)
        return MAV_RESULT_UNSUPPORTED, None, None
