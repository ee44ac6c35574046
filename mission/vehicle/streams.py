"""Which messages the simulated vehicle sends unasked, how often, and how a GCS changes that.

Recorded behaviour (``/work/shared/flightlogs``):

- ArduCopter 4.7 (``arducopter-2-verify-relaxed-no-streams.tlog``): its stream rates default to
  0, so a fresh link carries only HEARTBEAT (1 Hz), TIMESYNC (every 10 s simulated),
  HOME_POSITION and GPS_GLOBAL_ORIGIN (when home is set, when it arms, on request), STATUSTEXT,
  PARAM_VALUE (MIS_TOTAL as an upload stores items) and the mission protocol's replies
  (MISSION_ACK, MISSION_ITEM_REACHED). Everything else only after a GCS asks:
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` (511; interval in µs, -1 off, 0 the default, which is off)
  per message, or the older ``REQUEST_DATA_STREAM`` per stream group (:data:`DATA_STREAMS`,
  from ``ArduCopter/GCS_Mavlink.cpp``), or ``MAV_CMD_REQUEST_MESSAGE`` (512) once. Asked for,
  MISSION_ITEM_REACHED streams the last reached seq (65535 before any), as recorded in
  ``arducopter-3-streams-requested.tlog``.
- PX4 (``px4-sih-simple.tlog``) streams by default: HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
  MISSION_CURRENT at ~1 Hz, GLOBAL_POSITION_INT, ATTITUDE and SERVO_OUTPUT_RAW at ~45 Hz there
  (here GLOBAL_POSITION_INT and ATTITUDE at ``position_rate * speedup`` Hz, 10..50 Hz, and
  SERVO_OUTPUT_RAW at 10 Hz), GPS_RAW_INT ~5 Hz, VFR_HUD ~4 Hz, HOME_POSITION ~0.4 Hz; interval
  0 restores these defaults. (Its other streams, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
  the setpoints, ALTITUDE, BATTERY_STATUS, ..., are not simulated.)

Default intervals are wall-clock seconds (a GCS's link timeouts keep their meaning at any
speedup); the recorded SITL rates are simulated-time rates (SITL at speedup 5 sends 5 HEARTBEATs
a wall second), which this vehicle imitates for *requested* intervals only (divided by the
speed-up, at most 50 Hz wall), so a sortie sees as many positions per leg at any speed-up, and
for ArduPilot's TIMESYNC (every 10 s simulated: 2 wall s at speedup 5 in
``arducopter-2-verify-relaxed-no-streams.tlog``), which is about the clock, not the link.

One channel, shared (documented choice): the vehicle has one MAVLink channel and one
:class:`StreamScheduler`. Every ground station on its ``udpin`` port (pymavlink's ``mavudp``
sends each packet to every peer it has heard from) sees the same streams, and an interval any
of them sets is the interval for all, as when several ground stations reach one ArduPilot serial
port or one PX4 MAVLink instance through a router (MAVProxy with QGroundControl beside it): the
autopilot keeps its rates per channel, and a router is one channel. ``tcpin`` serves one client
at a time, and the rates stay on the channel when a client reconnects (ArduPilot keeps them until
a reboot). ``MAV_CMD_GET_MESSAGE_INTERVAL`` (510) reads that shared table
(:meth:`StreamScheduler.get_interval`: the interval in µs of *vehicle* time, the units
SET_MESSAGE_INTERVAL takes, so a value read and set back gives the same rate); the command
server answers it as the autopilot does (MESSAGE_INTERVAL, then COMMAND_ACK; ArduPilot ``-1``
for a message it does not stream, PX4 ``0``).
"""

from __future__ import annotations

import math
from typing import Callable

from mission.link.stream_groups import ARDUPILOT_GROUPS, MAV_DATA_STREAM_ALL
from mission.vehicle.personality import Personality

__all__ = ["StreamScheduler", "default_intervals", "DATA_STREAMS", "MAV_DATA_STREAM_ALL"]

HEARTBEAT, SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT = 0, 1, 24, 33
SERVO_OUTPUT_RAW, MISSION_CURRENT, MISSION_ITEM_REACHED, GPS_GLOBAL_ORIGIN = 36, 42, 46, 49
TIMESYNC, AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE = 111, 148, 242, 245
ACTUATOR_OUTPUT_STATUS, RELAY_STATUS = 375, 376
GPS2_RAW, SIMSTATE, EKF_STATUS_REPORT, ESTIMATOR_STATUS = 124, 164, 193, 230
ATTITUDE, VFR_HUD = 30, 74
TIMESYNC_SIM_PERIOD = 10.0  # s of simulated time between ArduPilot's TIMESYNC requests

#: ArduCopter's REQUEST_DATA_STREAM groups as this vehicle answers them (MAV_DATA_STREAM id -> the
#: messages it turns on): :data:`~mission.link.stream_groups.ARDUPILOT_GROUPS`, EXTENDED_STATUS (2)
#: SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, GPS2_RAW (sent only with a second receiver);
#: RC_CHANNELS (3) SERVO_OUTPUT_RAW; POSITION (6) GLOBAL_POSITION_INT; EXTRA1 (10) ATTITUDE,
#: SIMSTATE; EXTRA2 (11) VFR_HUD; EXTRA3 (12) EKF_STATUS_REPORT, RELAY_STATUS (4.5 and later).
#: RAW_SENSORS (1) and RAW_CONTROLLER (4): nothing (their messages are not simulated).
#: EXTENDED_SYS_STATE is in no group.
DATA_STREAMS: dict[int, tuple[int, ...]] = dict(ARDUPILOT_GROUPS)


def default_intervals(personality: Personality, *, streams: bool | None = None,
                      position_hz: float = 10.0, speedup: float = 1.0) -> dict[int, float | None]:
    """Wall seconds between unasked messages (None: only on request) for a personality.

    ``streams`` overrides ``personality.streams_by_default`` (True: also stream the
    telemetry PX4 sends unasked; False: only HEARTBEAT, once per simulated second, and
    ArduPilot's TIMESYNC, which goes every 10 s of *simulated* time: ``10 / speedup`` wall
    seconds, as recorded at speedup 5).
    """
    streams = personality.streams_by_default if streams is None else bool(streams)
    # HEARTBEAT: 1 Hz of simulated time (ArduCopter SITL at speedup 5: every 0.2 s wall in the
    # recorded transcripts), at most 50 per wall second
    out: dict[int, float | None] = {HEARTBEAT: max(1.0 / max(1.0, float(speedup)), 0.02)}
    if personality.name == "ardupilot":
        out[TIMESYNC] = TIMESYNC_SIM_PERIOD / max(1.0, float(speedup))
    if streams:
        out.update({SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, MISSION_CURRENT: 1.0,
                    GLOBAL_POSITION_INT: 1.0 / position_hz})
        if personality.name == "px4":   # ATTITUDE at GLOBAL_POSITION_INT's rate, as recorded
            out.update({SERVO_OUTPUT_RAW: 0.1, GPS_RAW_INT: 0.2, HOME_POSITION: 2.5,
                        ATTITUDE: 1.0 / position_hz, VFR_HUD: 0.25})
    return out


class StreamScheduler:
    """Intervals and due times of every message in ``senders`` (id -> send function)."""

    def __init__(self, senders: dict[int, Callable[[], None]], defaults: dict[int, float | None],
                 *, data_streams: bool = False, speedup: float = 1.0):
        self.senders = senders
        self.speedup = max(1.0, float(speedup))
        self.defaults = {msg_id: defaults.get(msg_id) for msg_id in senders}
        self.intervals = dict(self.defaults)
        self.data_streams = data_streams   # REQUEST_DATA_STREAM understood (ArduPilot)
        self._due: dict[int, float] = {}
        self._asked: dict[int, float] = {}   # µs of vehicle time a GCS set (absent: default / off)

    def enabled(self, msg_id: int) -> bool:
        """Whether ``msg_id`` is being sent periodically."""
        return self.intervals.get(msg_id) is not None

    def set_interval(self, msg_id: float, interval_us: float) -> bool:
        """``MAV_CMD_SET_MESSAGE_INTERVAL``: False for a message this vehicle cannot send or a
        non-finite id / interval (NaN params are "unset": nothing to set)."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return False
        msg_id = int(msg_id)
        if msg_id not in self.senders:
            return False
        self._asked.pop(msg_id, None)
        if interval_us < 0:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            self.intervals[msg_id] = self.defaults[msg_id]
        else:
            self.intervals[msg_id] = self._wall(interval_us / 1e6)
            self._asked[msg_id] = float(interval_us)
        self._due.pop(msg_id, None)
        return True

    def get_interval(self, msg_id: float) -> int | None:
        """``MAV_CMD_GET_MESSAGE_INTERVAL``: µs of vehicle time between two ``msg_id`` (what a
        GCS set, by id or by group; a default as the vehicle's clock counts it), -1 when it is
        not sent periodically, None for a message this vehicle cannot send (or a NaN id)."""
        if not math.isfinite(msg_id) or int(msg_id) not in self.senders:
            return None
        msg_id = int(msg_id)
        if self.intervals.get(msg_id) is None:
            return -1
        if msg_id in self._asked:
            return int(round(self._asked[msg_id]))
        return int(round(self.intervals[msg_id] * self.speedup * 1e6))  # a wall-clock default

    def _wall(self, interval: float) -> float:
        """A requested interval is simulated time, as on SITL (whose scheduler runs at the
        speed-up), but no faster than 50 Hz wall unless asked for faster at x1."""
        return max(interval / self.speedup, min(interval, 0.02))

    def request_data_stream(self, stream_id: int, rate_hz: int, start: bool) -> bool:
        """``REQUEST_DATA_STREAM``: every message of the group (all groups for
        MAV_DATA_STREAM_ALL) at ``rate_hz`` (0 or ``start`` false: off); False if ignored."""
        if not self.data_streams:
            return False  # PX4 does not implement the deprecated message
        if stream_id == MAV_DATA_STREAM_ALL:
            groups = list(DATA_STREAMS.values())
        elif stream_id in DATA_STREAMS:
            groups = [DATA_STREAMS[stream_id]]
        else:
            return False
        interval = self._wall(1.0 / rate_hz) if start and rate_hz > 0 else None
        for msg_id in (m for g in groups for m in g):
            self.intervals[msg_id] = interval
            self._due.pop(msg_id, None)
            self._asked.pop(msg_id, None)
            if interval is not None:
                self._asked[msg_id] = 1e6 / rate_hz   # ArduPilot reports the group's rate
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
