"""Telemetry messages of the simulated vehicle: how each one is built and sent.

When they are sent (unasked, on request, at which interval) is :mod:`mission.vehicle.streams`'
business; :class:`Telemetry` holds the senders and its :attr:`Telemetry.streams` scheduler.
``time_boot_ms`` fields carry *simulated* milliseconds. GLOBAL_POSITION_INT and GPS_RAW_INT
report the GPS-glitched fix (:mod:`mission.vehicle.params`).

Message contents follow the recordings (``/work/shared/flightlogs``): SYS_STATUS has the
geofence bit (``MAV_SYS_STATUS_GEOFENCE``) present and healthy (ArduCopter: 0x5371fc2f present,
health bit set, not enabled; PX4 here also "enabled"), so MAVProxy's fence module does not
report a breach; the pre-arm bit is healthy once the pre-arm checks pass. MISSION_CURRENT's
``mission_mode`` is 1 in the mission mode, 0 otherwise on ArduPilot (as recorded) and 2 on
PX4. SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS on PX4 are its mapped outputs
(:func:`mission.vehicle.actuators.px4_outputs`; ``active`` = number of outputs, as PX4's
``actuator_outputs.noutputs``); on ArduPilot motors 1..4 plus the DO_SET_SERVO channels.

References
----------
MAVLink message set (common.xml, ardupilotmega.xml); PX4 ``ACTUATOR_OUTPUT_STATUS.hpp``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import pymap3d

from mission.vehicle.actuators import PX4_OUTPUTS, px4_outputs
from mission.vehicle.streams import (
    ACTUATOR_OUTPUT_STATUS, ATTITUDE, AUTOPILOT_VERSION, EKF_STATUS_REPORT, ESTIMATOR_STATUS,
    EXTENDED_SYS_STATE, GLOBAL_POSITION_INT, GPS2_RAW, SIMSTATE,
    GPS_GLOBAL_ORIGIN, GPS_RAW_INT, HEARTBEAT, HOME_POSITION, MISSION_CURRENT,
    MISSION_ITEM_REACHED, RELAY_STATUS, SERVO_OUTPUT_RAW, SYS_STATUS, TIMESYNC, VFR_HUD,
    StreamScheduler, default_intervals,
)
from mission.vehicle.personality import (
    MAV_STATE_ACTIVE, MAV_STATE_BOOT, MAV_STATE_STANDBY, MAV_SYS_STATUS_GEOFENCE,
    MAV_SYS_STATUS_PREARM_CHECK, MAV_TYPE_QUADROTOR,
)

from mission.vehicle.fence import FENCE_STATUS

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

__all__ = ["Telemetry", "MISSION_CURRENT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"]

# MAV_PROTOCOL_CAPABILITY: MISSION_FLOAT | MISSION_INT | COMMAND_INT | MAVLINK2, plus how the
# parameter protocol carries integers: PARAM_ENCODE_BYTEWISE (16, PX4), PARAM_ENCODE_C_CAST
# (131072, ArduPilot, whose values are all floats here)
CAPABILITIES = 1 | 4 | 8 | 8192
CAP_PARAM_BYTEWISE, CAP_PARAM_C_CAST = 16, 131072
SENSORS = 1 | 2 | 4 | 8 | 32 | 0x8000  # gyro, accel, mag, baro, GPS, motor outputs


def _version(major: int, minor: int, patch: int) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 255  # 255 = official release


class Telemetry:
    """Builds and sends the vehicle's messages; :attr:`streams` says when."""

    def __init__(self, vehicle: Vehicle, *, speedup: float, position_rate: float = 10.0,
                 streams_by_default: bool | None = None):
        self.v = vehicle
        self.ap = vehicle.autopilot
        self.ardupilot = self.ap.p.name == "ardupilot"
        pos_hz = min(50.0, max(position_rate, position_rate * speedup))
        self.senders: dict[int, Callable[[], None]] = {
            HEARTBEAT: self.heartbeat, SYS_STATUS: self.sys_status, GPS_RAW_INT: self.gps_raw_int,
            GLOBAL_POSITION_INT: self.global_position_int, MISSION_CURRENT: self.mission_current,
            MISSION_ITEM_REACHED: self.mission_item_reached, GPS_GLOBAL_ORIGIN: self.gps_origin,
            TIMESYNC: self.timesync, EXTENDED_SYS_STATE: self.extended_sys_state,
            HOME_POSITION: self.home_position, RELAY_STATUS: self.relay_status,
            SERVO_OUTPUT_RAW: self.servo_output_raw,
            ACTUATOR_OUTPUT_STATUS: self.actuator_output_status,
            AUTOPILOT_VERSION: self.autopilot_version,
            GPS2_RAW: self.gps2_raw, EKF_STATUS_REPORT: self.ekf_status_report,
            ESTIMATOR_STATUS: self.estimator_status, SIMSTATE: self.simstate,
            ATTITUDE: self.attitude, VFR_HUD: self.vfr_hud,
        }
        if self.ardupilot:  # FENCE_STATUS: asked for (MAV_CMD_SET_MESSAGE_INTERVAL), and at a new breach
            self.senders[FENCE_STATUS] = lambda: self.v.fence.send_status()
        defaults = default_intervals(self.ap.p, streams=streams_by_default, position_hz=pos_hz,
                                     speedup=speedup)
        self.streams = StreamScheduler(self.senders, defaults, data_streams=self.ardupilot,
                                       speedup=speedup)

    # ------------------------------------------------------------------ scheduling
    @property
    def intervals(self) -> dict[int, float | None]:
        """Current wall-clock interval of every message (None: not sent periodically)."""
        return self.streams.intervals

    def set_interval(self, msg_id: float, interval_us: float) -> bool:
        """``MAV_CMD_SET_MESSAGE_INTERVAL`` (:meth:`StreamScheduler.set_interval`)."""
        return self.streams.set_interval(msg_id, interval_us)

    def tick(self, now: float) -> float:
        """Send what is due at wall time ``now``; returns when the next message is due."""
        return self.streams.tick(now)

    # ------------------------------------------------------------------ messages
    @property
    def _boot_ms(self) -> int:
        return int(self.ap.sim_time * 1000) & 0xFFFFFFFF

    @property
    def _usec(self) -> int:
        return int(self.ap.sim_time * 1e6)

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
        prearm_ok = not self.ap.booting and self.ap.prearm.ready(self.ap.sim_time)
        present = SENSORS | MAV_SYS_STATUS_PREARM_CHECK | MAV_SYS_STATUS_GEOFENCE
        enabled = SENSORS | MAV_SYS_STATUS_PREARM_CHECK
        fence = self.v.fence
        if self.ap.p.geofence_enabled or fence.active:
            enabled |= MAV_SYS_STATUS_GEOFENCE
        health = SENSORS | (MAV_SYS_STATUS_GEOFENCE if fence.health_ok() else 0) | (
            MAV_SYS_STATUS_PREARM_CHECK if prearm_ok else 0)
        current = 1500 if self.ap.armed else 50
        self.v.mav.sys_status_send(present, enabled, health, 200, 12600, current, 100,
                                   0, 0, 0, 0, 0, 0)

    def _fix(self) -> tuple[float, float, float, float]:
        g = self.v.gnss
        if g is not None:                    # the estimate (mission.vehicle.gnss)
            return self._geo(g.estimate(self.ap.kin.position))
        return self.v.param_server.reported(*self.ap.position())  # GPS glitch

    def _geo(self, enu) -> tuple[float, float, float, float]:
        """(lat, lon, alt AMSL, alt above home) of a local ENU point."""
        lat, lon, alt = pymap3d.enu2geodetic(float(enu[0]), float(enu[1]), float(enu[2]),
                                             *self.ap.home)
        return float(lat), float(lon), float(alt), float(alt) - self.ap.home[2]

    def _receiver(self, i: int) -> tuple[float, float, float, float]:
        g = self.v.gnss
        if g is None:
            return self._fix()
        return self._geo(g.receiver(i, self.ap.kin.position))

    def global_position_int(self) -> None:
        lat, lon, alt, rel = self._fix()
        ve, vn, vu = self.ap.kin.velocity
        hdg = int(round(self.ap.kin.heading * 100)) % 36000
        self.v.mav.global_position_int_send(self._boot_ms, int(round(lat * 1e7)),
                                            int(round(lon * 1e7)), int(round(alt * 1000)),
                                            int(round(rel * 1000)), int(round(vn * 100)),
                                            int(round(ve * 100)), int(round(-vu * 100)), hdg)

    def attitude(self) -> None:
        """ATTITUDE (30): level (the kinematics fly constant-velocity legs: no tilt is
        simulated), yaw along the last horizontal motion, in (-pi, pi] as both stacks send it."""
        yaw = math.radians(self.ap.kin.heading)
        yaw = yaw - 2 * math.pi if yaw > math.pi else yaw
        self.v.mav.attitude_send(self._boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def vfr_hud(self) -> None:
        """VFR_HUD (74): speed over ground (no wind, so also the airspeed), heading in whole
        degrees, the hover throttle in the air (``MOT_THST_HOVER`` on ArduCopter, default 0.35;
        ``MPC_THR_HOVER`` on PX4, default 0.5), altitude above mean sea level (both stacks'
        default) and climb rate."""
        _, _, alt, _ = self._fix()
        ve, vn, vu = self.ap.kin.velocity
        speed = math.hypot(ve, vn)
        throttle = 0
        if self.ap.armed and not self.ap.on_ground:
            name, default = ("MOT_THST_HOVER", 0.35) if self.ardupilot else ("MPC_THR_HOVER", 0.5)
            throttle = int(round(100 * float(self.v.param_server.values.get(name, default))))
        self.v.mav.vfr_hud_send(speed, speed, int(self.ap.kin.heading) % 360, throttle, alt, vu)

    def gps_raw_int(self, receiver: int = 1) -> None:
        """GPS_RAW_INT: receiver 1 (ArduPilot's instance 0); GPS2_RAW with ``receiver`` 2."""
        lat, lon, alt, _ = self._receiver(receiver)
        fix = (6 if self.ardupilot else 3) if self.ap.prearm.home_set else 1
        ve, vn, _ = self.ap.kin.velocity
        vel = int(round((ve * ve + vn * vn) ** 0.5 * 100))
        cog = int(round(self.ap.kin.heading * 100)) % 36000
        send = self.v.mav.gps_raw_int_send if receiver == 1 else self.v.mav.gps2_raw_send
        args = (self._usec, fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round(alt * 1000)), 70, 110, vel, cog, 10)
        send(*args) if receiver == 1 else send(*args, 0, 0)

    def gps2_raw(self) -> None:
        """GPS2_RAW (124): the second receiver, only while it exists (SIM_GPS2_ENABLE, GPS2_TYPE)."""
        g = self.v.gnss
        if g is not None and g.second_enabled():
            self.gps_raw_int(2)

    def _ratio(self) -> float:
        g = self.v.gnss
        return float(g.ratio) if g is not None else 0.0

    def ekf_status_report(self) -> None:
        """EKF_STATUS_REPORT (193, ArduPilot): flags attitude|velocity|position ok (0x1f7 when the
        position is trusted) and ``pos_horiz_variance`` = the innovation test ratio."""
        r = self._ratio()
        flags = 0x1F7 if r <= 1.0 else 0x007
        self.v.mav.ekf_status_report_send(flags, 0.05, r, 0.05, 0.05, 0.0)

    def estimator_status(self) -> None:
        """ESTIMATOR_STATUS (230, PX4's EKF2): ``pos_horiz_ratio`` = the innovation test ratio."""
        r = self._ratio()
        self.v.mav.estimator_status_send(self._usec, 0x3FF if r <= 1.0 else 0x007, 0.05, r, 0.05,
                                         0.05, 0.0, 0.0, 0.5, 0.8)

    def simstate(self) -> None:
        """SIMSTATE (164): the simulator's true position, as ArduPilot SITL sends it."""
        g = self.v.gnss
        lat, lon, _, _ = (self._geo(g.truth(self.ap.kin.position)) if g is not None
                          else self.ap.position())
        self.v.mav.simstate_send(0.0, 0.0, 0.0, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0,
                                 int(round(lat * 1e7)), int(round(lon * 1e7)))

    def mission_current(self) -> None:
        in_mission = self.ap.mode.behaviour == "mission"
        mode = 1 if in_mission else (0 if self.ardupilot else 2)
        self.v.mav.mission_current_send(self.ap.current, self.ap.mission_total(),
                                        self.ap.mission_state(), mode)

    def mission_item_reached(self) -> None:
        self.v.mav.mission_item_reached_send(int(self.ap.last_reached) & 0xFFFF)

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
        if not self.ap.prearm.home_set:
            return  # ArduPilot / PX4 send no home before they have one
        lat, lon, alt = self.ap.home
        self.v.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                      int(round(alt * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                      0.0, 0.0, 0.0, self._usec)

    def gps_origin(self) -> None:
        if not self.ap.prearm.home_set:
            return
        lat, lon, alt = self.ap.home  # the EKF origin is set where home is
        self.v.mav.gps_global_origin_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          int(round(alt * 1000)), self._usec)

    def timesync(self, tc1: int = 0, ts1: int | None = None) -> None:
        """A TIMESYNC request (``tc1`` 0, ``ts1`` our time in ns) or, given ``ts1``, the answer
        to a GCS's request (``tc1`` our time, ``ts1`` theirs)."""
        now_ns = int(self.ap.sim_time * 1e9)
        if ts1 is None:
            self.v.mav.timesync_send(0, now_ns)
        else:
            self.v.mav.timesync_send(now_ns, int(ts1))

    def relay_status(self) -> None:
        relays = self.ap.outputs.relays
        on = sum(1 << i for i, val in relays.items() if val >= 1 and i < 16)
        present = sum(1 << i for i in relays if i < 16)
        self.v.mav.relay_status_send(self._boot_ms, on, present)

    def _outputs(self) -> list[int]:
        if self.ap.p.outputs_need_mapping:  # PX4: PWM_MAIN_FUNCn decides
            funcs = self.v.param_server.output_functions()
            return px4_outputs(funcs, self.ap.armed, self.ap.outputs.actuators)
        motors = 1500 if self.ap.armed else 1000
        servos = self.ap.outputs.servos
        return [motors] * 4 + [int(servos.get(c, 0)) for c in range(5, 17)]

    def servo_output_raw(self) -> None:
        self.v.mav.servo_output_raw_send(self._usec & 0xFFFFFFFF, 0, *self._outputs())

    def actuator_output_status(self) -> None:
        if self.ap.p.outputs_need_mapping:
            values = [float(x) for x in self._outputs()] + [0.0] * (32 - PX4_OUTPUTS)
            self.v.mav.actuator_output_status_send(self._usec, PX4_OUTPUTS, values)
            return
        acts = self.ap.outputs.actuators
        values = [float(acts.get(i, 0.0)) for i in range(1, 33)]
        active = sum(1 << (i - 1) for i in acts if 1 <= i <= 32)
        self.v.mav.actuator_output_status_send(self._usec, active, values)

    def autopilot_version(self) -> None:
        ver = _version(4, 7, 0) if self.ardupilot else _version(1, 15, 0)
        caps = CAPABILITIES | (CAP_PARAM_C_CAST if self.ardupilot else CAP_PARAM_BYTEWISE)
        self.v.mav.autopilot_version_send(caps, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                          0, 0, 0, [0] * 18)
