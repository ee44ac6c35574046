"""Vehicle side of the MAVLink command protocol for the simulated vehicle.

Every ``COMMAND_LONG`` / ``COMMAND_INT`` addressed to the vehicle gets exactly one
``COMMAND_ACK`` (unknown commands: ``MAV_RESULT_UNSUPPORTED``), even when its handler fails
(``MAV_RESULT_FAILED``, the error recorded in ``Vehicle.errors``): never silence. A
``SET_MODE`` message gets a ``COMMAND_ACK`` with ``command = 11`` as ArduPilot sends. A refused
command also gets STATUSTEXTs saying why, right *after* its ACK as recorded (arming: ArduPilot's
``Arm: ...`` texts at severity CRITICAL, :mod:`mission.vehicle.prearm`).

NaN means "unset" (MAVLink command protocol): every handler takes NaN where a param is
optional (MAVSDK's ``action.arm()`` sends COMMAND_LONG 400 with param1 = 1 and params 2..7
NaN) and reads an integer param only through :func:`_int` (NaN -> its default).

Commands: COMPONENT_ARM_DISARM (400; param2 = 21196 forces), DO_SET_MODE (176; param2 =
ArduCopter mode number or PX4 main mode, param3 = PX4 sub mode), NAV_TAKEOFF (22),
NAV_LAND (21) and NAV_RETURN_TO_LAUNCH (20) as mode switches, MISSION_START (300),
DO_SET_MISSION_CURRENT (224), DO_CHANGE_SPEED (178), DO_SET_RELAY (181), DO_SET_SERVO (183),
DO_SET_ACTUATOR (187), GET_HOME_POSITION (410: ACCEPTED, then HOME_POSITION, and on ArduPilot
GPS_GLOBAL_ORIGIN; FAILED before home is set), SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL
(510: MESSAGE_INTERVAL, then ACCEPTED, as ArduPilot's ``handle_command_get_message_interval`` and
PX4's ``get_message_interval`` send them; ArduPilot: -1 for a message not streaming, whole ms,
MESSAGE_INTERVAL 0 and FAILED for one it cannot send; PX4: 0 for both, ACCEPTED),
REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520). PX4 answers DO_SET_RELAY /
DO_SET_SERVO UNSUPPORTED (field notes).

PREFLIGHT_REBOOT_SHUTDOWN (246, ArduPilot only; PX4 here: UNSUPPORTED) as ArduPilot's
``GCS_MAVLINK::handle_preflight_reboot``: FAILED while armed ("refuse reboot when armed"),
UNSUPPORTED unless param1 = 1 (3, reboot into the bootloader, is not simulated), else ACCEPTED
and then the vehicle reboots (:meth:`mission.vehicle.sim.Vehicle.reboot`: quiet, parameters
kept, volatile state reset, a TCP client dropped).

References
----------
MAVLink command protocol (mavlink.io/en/services/command.html); ``MAV_CMD``, ``MAV_RESULT``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mission.vehicle.personality import (
    DO_CHANGE_SPEED, DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO, MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED, NAV_LAND, NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF, SEV_CRITICAL, SEV_INFO, SEV_WARNING, ModeSpec,
)

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_MISSION_START = 400, 176, 300
CMD_DO_SET_MISSION_CURRENT, CMD_SET_MESSAGE_INTERVAL, CMD_GET_MESSAGE_INTERVAL = 224, 511, 510
CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES = 512, 520
CMD_GET_HOME_POSITION = 410
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
MSG_SET_MODE = 11
FORCE_MAGIC = 21196
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def _int(value: float, default: int) -> int:
    """An integer command param; NaN / inf ("unset") gives ``default``."""
    return int(value) if math.isfinite(value) else default


class CommandServer:
    """Answers commands for one :class:`~mission.vehicle.sim.Vehicle`."""

    HANDLED = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")

    def __init__(self, vehicle: Vehicle):
        self.v = vehicle
        self.ap = vehicle.autopilot
        self.p = vehicle.autopilot.p

    def handle(self, m, peer: tuple[int, int], now: float) -> None:
        """Execute one command message from ``peer`` and send its COMMAND_ACK (always one)."""
        t = m.get_type()
        if t == "SET_MODE":
            result = self._guarded(MSG_SET_MODE, lambda: (
                self._set_mode(int(m.base_mode), int(m.custom_mode), None), None, None))[0]
            self._ack(peer, MSG_SET_MODE, result)
            return
        if t == "COMMAND_INT":
            params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        else:
            params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        command = int(m.command)
        p = [float(x) for x in params]
        result, text, after = self._guarded(command, lambda: self._execute(command, p))
        self._ack(peer, command, result)
        severity = (SEV_INFO if result == MAV_RESULT_ACCEPTED else
                    SEV_CRITICAL if command == CMD_ARM_DISARM else SEV_WARNING)
        for line in ((text,) if isinstance(text, str) else (text or ())):
            self.v.statustext(severity, line)  # after the ACK, as ArduPilot's queued texts
        if after is not None:
            after()  # e.g. REQUEST_MESSAGE: the ACK first, then the message

    def _guarded(self, command: int, run):
        """``run()``, or (FAILED, why, None) if it raised: a failing handler still gets its ACK."""
        try:
            return run()
        except Exception as exc:  # noqa: BLE001 - the ACK must go out whatever happened
            why = f"command {command}: {type(exc).__name__}: {exc}"
            self.v.errors.append(why)
            return MAV_RESULT_FAILED, why, None

    def _ack(self, peer: tuple[int, int], command: int, result: int) -> None:
        self.v.mav.command_ack_send(command, result, 0, 0, peer[0], peer[1])

    def _set_mode(self, base_mode: int, custom: int, sub: float | None) -> int:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED  # only custom modes, as ArduPilot and PX4
        if self.p.name == "px4" and sub is not None:  # DO_SET_MODE: param2 main, param3 sub
            custom = (int(custom) << 16) | (_int(sub, 0) << 24)
        spec: ModeSpec | None = self.p.mode_by_custom(int(custom))
        if spec is None:
            return MAV_RESULT_FAILED
        self.ap.set_mode(spec)
        return MAV_RESULT_ACCEPTED

    def _execute(self, c: int, p: list[float]):
        """Returns (MAV_RESULT, STATUSTEXT(s) or None, action to run after the ACK or None)."""
        if c in self.p.unsupported_commands:
            return MAV_RESULT_UNSUPPORTED, None, None
        handler = self._HANDLERS.get(c)
        if handler is None:
            return MAV_RESULT_UNSUPPORTED, None, None
        return handler(self, p)

    # ------------------------------------------------------------------ flight commands
    def _arm(self, p: list[float]):
        if p[0] not in (0.0, 1.0):
            return MAV_RESULT_DENIED, None, None
        was_armed = self.ap.armed
        result, texts = self.ap.arm(p[0] == 1.0, force=_int(p[1], 0) == FORCE_MAGIC)
        if self.p.name == "ardupilot" and self.ap.armed and not was_armed:
            return result, texts, self.v.home_changed  # ArduCopter sets home again when it arms
        return result, texts, None

    def _do_set_mode(self, p: list[float]):
        if not math.isfinite(p[0]) or not math.isfinite(p[1]):
            return MAV_RESULT_DENIED, None, None
        sub = p[2] if math.isfinite(p[2]) else 0.0
        return self._set_mode(int(p[0]), int(p[1]), sub), None, None

    def _takeoff(self, p: list[float]):
        result, text = self.ap.takeoff(p[6])
        return result, text, None

    def _land_or_rtl(self, p: list[float], land: bool):
        spec = self.p.mode("LAND" if land else "RTL")
        if not self.ap.armed:
            return MAV_RESULT_FAILED, f"{spec.name}: not armed", None
        self.ap.set_mode(spec)
        return MAV_RESULT_ACCEPTED, None, None

    def _mission_start(self, p: list[float]):
        result, text = self.ap.mission_start(p[0], p[1])
        return result, text, None

    def _set_mission_current(self, p: list[float]):
        seq = _int(p[0], -2)
        if self.ap.set_current(seq, reset_jumps=p[1] == 1.0):
            return MAV_RESULT_ACCEPTED, None, self.v.send_mission_current
        return MAV_RESULT_FAILED, f"Mission: seq {seq} out of range", None

    def _change_speed(self, p: list[float]):
        return self.ap.change_speed(p[0], p[1]), None, None

    # ------------------------------------------------------------------ outputs
    def _relay(self, p: list[float]):
        result = self.ap.outputs.set_relay(p[0], p[1], "command")
        return result, (f"Relay {p[0]:g}: not configured" if result == MAV_RESULT_FAILED else None), None

    def _servo(self, p: list[float]):
        result = self.ap.outputs.set_servo(p[0], p[1], "command")
        return result, (f"Servo {p[0]:g}: not available" if result == MAV_RESULT_FAILED else None), None

    def _actuator(self, p: list[float]):
        return self.ap.outputs.set_actuators(p[:6], p[6], "command"), None, None

    # ------------------------------------------------------------------ telemetry requests
    def _message_interval(self, p: list[float]):
        ok = self.v.set_message_interval(p[0], p[1])
        return (MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED), None, None

    def _get_message_interval(self, p: list[float]):
        """MESSAGE_INTERVAL now (before the ACK, as both autopilots send it)."""
        msg_id = _int(p[0], -1)
        us = self.v.get_message_interval(p[0])
        result = MAV_RESULT_ACCEPTED
        if self.p.name == "ardupilot":
            if us is None:
                us, result = 0, MAV_RESULT_FAILED          # "not available"
            elif us > 0:                                   # interval_ms * 1000, 1 ms .. 60 s
                us = min(max(us // 1000, 1), 60000) * 1000
        elif us is None or us < 0:
            us = 0                                         # PX4: no such stream configured
        if 0 <= msg_id <= 0xFFFF:
            self.v.mav.message_interval_send(msg_id, int(us))
        return result, None, None

    def _home_position(self, p: list[float]):
        if not self.ap.prearm.home_set:
            return MAV_RESULT_FAILED, None, None  # ArduPilot: no home yet
        return MAV_RESULT_ACCEPTED, None, self.v.send_home

    def _request_message(self, p: list[float]):
        msg_id = _int(p[0], -1)
        if not self.v.can_send_message(msg_id):
            return MAV_RESULT_UNSUPPORTED, None, None
        return MAV_RESULT_ACCEPTED, None, lambda: self.v.send_message_by_id(msg_id)

    def _capabilities(self, p: list[float]):
        return MAV_RESULT_ACCEPTED, None, lambda: self.v.send_message_by_id(148)

    # ------------------------------------------------------------------ reboot
    def _reboot(self, p: list[float]):
        """ArduPilot: FAILED while armed, UNSUPPORTED but for param1 = 1, else ACCEPTED, and the
        vehicle reboots once the ACK is out (module docstring)."""
        if self.p.name != "ardupilot":
            return MAV_RESULT_UNSUPPORTED, None, None
        if self.ap.armed:
            return MAV_RESULT_FAILED, None, None        # "refuse reboot when armed"
        if p[0] != 1.0:
            return MAV_RESULT_UNSUPPORTED, None, None
        return MAV_RESULT_ACCEPTED, None, self.v.reboot

    _HANDLERS = {
        CMD_ARM_DISARM: _arm, CMD_DO_SET_MODE: _do_set_mode, NAV_TAKEOFF: _takeoff,
        NAV_LAND: lambda self, p: self._land_or_rtl(p, True),
        NAV_RETURN_TO_LAUNCH: lambda self, p: self._land_or_rtl(p, False),
        CMD_MISSION_START: _mission_start, CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
        DO_CHANGE_SPEED: _change_speed, DO_SET_RELAY: _relay, DO_SET_SERVO: _servo,
        DO_SET_ACTUATOR: _actuator, CMD_SET_MESSAGE_INTERVAL: _message_interval,
        CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
        CMD_GET_HOME_POSITION: _home_position, CMD_REQUEST_MESSAGE: _request_message,
        CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities, CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
    }
