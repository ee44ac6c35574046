"""Telemetry streams of the simulated vehicle: what is sent, how often, on request.

Default rates (wall-clock time, so a GCS's link timeouts keep their meaning at any speedup):
HEARTBEAT, SYS_STATUS, MISSION_CURRENT, EXTENDED_SYS_STATE at 1 Hz; GLOBAL_POSITION_INT at
``position_rate * speedup`` Hz, at least ``position_rate`` (default 10 Hz) and at most 50 Hz;
HOME_POSITION, RELAY_STATUS (376), SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS and
AUTOPILOT_VERSION only when asked for (``MAV_CMD_SET_MESSAGE_INTERVAL`` /
``MAV_CMD_REQUEST_MESSAGE``). ``time_boot_ms`` fields carry *simulated* milliseconds.
GLOBAL_POSITION_INT reports the GPS-glitched fix (:mod:`mission.vehicle_params`).

References
----------
MAVLink message set (common.xml, ardupilotmega.xml); ``MAV_CMD_SET_MESSAGE_INTERVAL`` (511):
interval -1 disables, 0 restores the default.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

from mission.vehicle_types import (
    MAV_STATE_ACTIVE, MAV_STATE_BOOT, MAV_STATE_STANDBY, MAV_TYPE_QUADROTOR,
)

if TYPE_CHECKING:
    from mission.vehicle import Vehicle

HEARTBEAT, SYS_STATUS, SERVO_OUTPUT_RAW, GLOBAL_POSITION_INT, MISSION_CURRENT = 0, 1, 36, 33, 42
AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE = 148, 242, 245
ACTUATOR_OUTPUT_STATUS, RELAY_STATUS = 375, 376

# MAV_PROTOCOL_CAPABILITY: MISSION_FLOAT | MISSION_INT | COMMAND_INT | MAVLINK2
CAPABILITIES = 1 | 4 | 8 | 8192
SENSORS = 1 | 2 | 4 | 8 | 32 | 0x8000  # gyro, accel, mag, baro, GPS, motor outputs
PREARM_CHECK = 0x10000000


def _version(major: int, minor: int, patch: int) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 255  # 255 = official release


class Telemetry:
    """Sends the vehicle's messages; ``tick(now)`` sends whatever is due."""

    def __init__(self, vehicle: Vehicle, *, speedup: float, position_rate: float = 10.0):
        self.v = vehicle
        self.ap = vehicle.autopilot
        pos_hz = min(50.0, max(position_rate, position_rate * speedup))
        self.defaults: dict[int, float | None] = {
            HEARTBEAT: 1.0, SYS_STATUS: 1.0, GLOBAL_POSITION_INT: 1.0 / pos_hz,
            MISSION_CURRENT: 1.0, EXTENDED_SYS_STATE: 1.0, HOME_POSITION: None,
            RELAY_STATUS: None, SERVO_OUTPUT_RAW: None, ACTUATOR_OUTPUT_STATUS: None,
            AUTOPILOT_VERSION: None,
        }
        self.senders: dict[int, Callable[[], None]] = {
            HEARTBEAT: self.heartbeat, SYS_STATUS: self.sys_status,
            GLOBAL_POSITION_INT: self.global_position_int, MISSION_CURRENT: self.mission_current,
            EXTENDED_SYS_STATE: self.extended_sys_state, HOME_POSITION: self.home_position,
            RELAY_STATUS: self.relay_status, SERVO_OUTPUT_RAW: self.servo_output_raw,
            ACTUATOR_OUTPUT_STATUS: self.actuator_output_status,
            AUTOPILOT_VERSION: self.autopilot_version,
        }
        self.intervals = dict(self.defaults)
        self._due: dict[int, float] = {}

    # ------------------------------------------------------------------ scheduling
    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """``MAV_CMD_SET_MESSAGE_INTERVAL``; False for a message this vehicle cannot send."""
        if msg_id not in self.senders or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            self.intervals[msg_id] = self.defaults[msg_id]
        else:
            self.intervals[msg_id] = interval_us / 1e6
        self._due.pop(msg_id, None)
        return True

    def tick(self, now: float) -> float:
        """Send what is due at wall time ``now``; returns when the next message is due."""
        nxt = now + 1.0
        for msg_id, interval in self.intervals.items():
            if interval is None:
                continue
            due = self._due.get(msg_id, now)
            if now >= due:
                self.senders[msg_id]()
                due = due + interval if now - due < interval else now + interval
                self._due[msg_id] = due
            nxt = min(nxt, due)
        return nxt

    # ------------------------------------------------------------------ messages
    @property
    def _boot_ms(self) -> int:
        return int(self.ap.sim_time * 1000) & 0xFFFFFFFF

    def system_status(self) -> int:
        """MAV_STATE: BOOT during boot, ACTIVE when armed, STANDBY otherwise."""
        if self.ap.booting:
            return MAV_STATE_BOOT
        return MAV_STATE_ACTIVE if self.ap.armed else MAV_STATE_STANDBY

    def heartbeat(self) -> None:
        mode = self.ap.mode
        base = 1 | 8 | 16  # custom mode enabled, guided, stabilize
        if mode.behaviour in ("mission", "rtl", "land", "takeoff"):
            base |= 4  # auto
        if self.ap.armed:
            base |= 128
        self.v.mav.heartbeat_send(MAV_TYPE_QUADROTOR, self.ap.p.autopilot, base, mode.custom_mode,
                                  self.system_status())

    def sys_status(self) -> None:
        prearm_ok = self.ap.wall_elapsed >= max(self.ap.prearm_seconds, self.ap.boot_seconds)
        present = SENSORS | PREARM_CHECK
        health = SENSORS | (PREARM_CHECK if prearm_ok else 0)
        current = 1500 if self.ap.armed else 50
        self.v.mav.sys_status_send(present, present, health, 200, 12600, current, 100,
                                   0, 0, 0, 0, 0, 0)

    def global_position_int(self) -> None:
        lat, lon, alt, rel = self.v.param_server.reported(*self.ap.position())  # GPS glitch
        ve, vn, vu = self.ap.kin.velocity
        hdg = int(round(self.ap.kin.heading * 100)) % 36000
        self.v.mav.global_position_int_send(self._boot_ms, int(round(lat * 1e7)),
                                            int(round(lon * 1e7)), int(round(alt * 1000)),
                                            int(round(rel * 1000)), int(round(vn * 100)),
                                            int(round(ve * 100)), int(round(-vu * 100)), hdg)

    def mission_current(self) -> None:
        mode = 1 if self.ap.mode.behaviour == "mission" else 2
        self.v.mav.mission_current_send(self.ap.current, self.ap.mission_total(),
                                        self.ap.mission_state(), mode)

    def extended_sys_state(self) -> None:
        tag = self.ap.kin.tag
        if self.ap.on_ground:
            landed = 1
        elif tag and tag[0] == "touchdown":
            landed = 4
        elif tag and tag[0] == "guided_takeoff":
            landed = 3
        else:
            landed = 2
        self.v.mav.extended_sys_state_send(0, landed)

    def home_position(self) -> None:
        lat, lon, alt = self.ap.home
        self.v.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                      int(round(alt * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                      0.0, 0.0, 0.0, int(self.ap.sim_time * 1e6))

    def relay_status(self) -> None:
        relays = self.ap.outputs.relays
        on = sum(1 << i for i, val in relays.items() if val >= 1 and i < 16)
        present = sum(1 << i for i in relays if i < 16)
        self.v.mav.relay_status_send(self._boot_ms, on, present)

    def servo_output_raw(self) -> None:
        motors = 1500 if self.ap.armed else 1000
        servos = self.ap.outputs.servos
        raw = [motors] * 4 + [int(servos.get(c, 0)) for c in range(5, 17)]
        self.v.mav.servo_output_raw_send(int(self.ap.sim_time * 1e6) & 0xFFFFFFFF, 0, *raw)

    def actuator_output_status(self) -> None:
        acts = self.ap.outputs.actuators
        values = [float(acts.get(i, 0.0)) for i in range(1, 33)]
        active = sum(1 << (i - 1) for i in acts if 1 <= i <= 32)
        self.v.mav.actuator_output_status_send(int(self.ap.sim_time * 1e6), active, values)

    def autopilot_version(self) -> None:
        ver = _version(4, 7, 0) if self.ap.p.name == "ardupilot" else _version(1, 15, 0)
        self.v.mav.autopilot_version_send(CAPABILITIES, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                          0, 0, 0, [0] * 18)
