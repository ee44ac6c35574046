"""Plain data of the embedded simulated vehicle: personalities, modes, items, records.

Nothing here talks to a network; :mod:`mission.vehicle.sim` and its helper modules
(:mod:`mission.vehicle.autopilot`, :mod:`mission.vehicle.mission_server`,
:mod:`mission.vehicle.commands`) use these types.

References
----------
MAVLink common messages and enums (``MAV_CMD``, ``MAV_MISSION_RESULT``, ``MISSION_STATE``);
ArduCopter flight mode numbers; PX4 ``px4_custom_mode.h`` (main mode in bits 16-23,
sub mode in bits 24-31 of ``custom_mode``); /work/shared/field-notes.md ("Flight stacks").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Mapping

# --- MAVLink numbers used throughout (kept here so helpers need no pymavlink import) ---
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2

MAV_STATE_BOOT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 1, 3, 4
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED = 0, 1, 2
MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 3, 4

#: SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR)
MAV_SYS_STATUS_GEOFENCE, MAV_SYS_STATUS_PREARM_CHECK = 0x100000, 0x10000000

MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_PAUSED, MISSION_STATE_COMPLETE = 4, 5

# severities (MAV_SEVERITY)
SEV_ALERT, SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 1, 2, 3, 4, 5, 6

# MAV_CMD ids the vehicle understands
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT = 20, 21, 22, 31
NAV_DELAY, CONDITION_DELAY = 93, 112
DO_JUMP, DO_CHANGE_SPEED, DO_SET_RELAY, DO_SET_SERVO = 177, 178, 181, 183
DO_SET_ACTUATOR, DO_LAND_START, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE = 187, 189, 195, 197
DO_SET_ROI, DO_MOUNT_CONTROL, DO_SET_CAM_TRIGG_DIST = 201, 205, 206
IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE = 2000, 2001

#: Frames a mission item may use: global (0/5), mission (2), relative (3/6), terrain (10/11).
FRAMES_GLOBAL_AMSL = frozenset({0, 5})
FRAMES_RELATIVE = frozenset({2, 3, 6, 10, 11})
FRAMES_SUPPORTED = FRAMES_GLOBAL_AMSL | FRAMES_RELATIVE


#: ArduPilot's short item names (``AP_Mission::Mission_Command::type()``), as in its
#: ``Mission: <n> <name>`` STATUSTEXT (``Mission: 1 Takeoff``, ``Mission: 2 WP``, ``Mission: 8 Land``).
_COMMAND_NAMES = {
    NAV_WAYPOINT: "WP", NAV_LOITER_UNLIM: "LoitUnlim", NAV_LOITER_TURNS: "LoitTurns",
    NAV_LOITER_TIME: "LoitTime", NAV_RETURN_TO_LAUNCH: "RTL", NAV_LAND: "Land",
    NAV_TAKEOFF: "Takeoff", NAV_LOITER_TO_ALT: "LoitAltitude", NAV_DELAY: "Delay",
    CONDITION_DELAY: "CondDelay", DO_JUMP: "Jump", DO_CHANGE_SPEED: "ChangeSpeed",
    DO_SET_RELAY: "SetRelay", DO_SET_SERVO: "SetServo", DO_LAND_START: "LandStart",
    DO_SET_ROI_LOCATION: "SetROILocation", DO_SET_ROI_NONE: "SetROINone", DO_SET_ROI: "SetROI",
    DO_MOUNT_CONTROL: "MountControl", DO_SET_CAM_TRIGG_DIST: "SetCamTrigDst",
}


def command_name(command: int) -> str:
    """ArduPilot's short name of a mission command (``"?"`` for one it has no name for)."""
    return _COMMAND_NAMES.get(int(command), "?")


def is_nav_command(command: int) -> bool:
    """True for NAV commands (ids below ``MAV_CMD_NAV_LAST`` = 95), which the vehicle flies."""
    return command < 95


@dataclass(frozen=True)
class ModeSpec:
    """One flight mode of a personality.

    ``behaviour`` is what the simulation does in it: ``"mission"`` (fly the mission),
    ``"hold"`` (stay where it is), ``"rtl"`` (fly home and land), ``"land"`` (land here),
    ``"takeoff"`` (PX4 AUTO.TAKEOFF: climb, then hold).
    """

    name: str
    custom_mode: int
    behaviour: str
    armable: bool = True


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode``: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


ARDUCOPTER_MODES = (
    ModeSpec("STABILIZE", 0, "hold"),
    ModeSpec("ALT_HOLD", 2, "hold"),
    ModeSpec("AUTO", 3, "mission"),
    ModeSpec("GUIDED", 4, "hold"),
    ModeSpec("LOITER", 5, "hold"),
    ModeSpec("RTL", 6, "rtl", armable=False),
    ModeSpec("LAND", 9, "land", armable=False),
    ModeSpec("POSHOLD", 16, "hold"),
    ModeSpec("BRAKE", 17, "hold"),
)

PX4_MODES = (
    ModeSpec("MANUAL", px4_custom_mode(1), "hold"),
    ModeSpec("ALTCTL", px4_custom_mode(2), "hold"),
    ModeSpec("POSCTL", px4_custom_mode(3), "hold"),
    ModeSpec("READY", px4_custom_mode(4, 1), "hold"),
    ModeSpec("TAKEOFF", px4_custom_mode(4, 2), "takeoff"),
    ModeSpec("HOLD", px4_custom_mode(4, 3), "hold"),
    ModeSpec("AUTO", px4_custom_mode(4, 4), "mission"),
    ModeSpec("RTL", px4_custom_mode(4, 5), "rtl", armable=False),
    ModeSpec("LAND", px4_custom_mode(4, 6), "land", armable=False),
    ModeSpec("OFFBOARD", px4_custom_mode(6), "hold"),
    ModeSpec("STABILIZED", px4_custom_mode(7), "hold"),
)

_COMMON_MISSION_COMMANDS = frozenset({
    NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH,
    NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_DELAY, CONDITION_DELAY, DO_JUMP,
    DO_CHANGE_SPEED, DO_SET_ACTUATOR, DO_LAND_START, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE,
    DO_SET_ROI, DO_MOUNT_CONTROL, DO_SET_CAM_TRIGG_DIST, IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE,
})


@dataclass(frozen=True)
class Countermeasure:
    """The actuator that counts as the countermeasure (the paper's "Defend" action).

    "On" means: relay state 1, servo PWM >= 1500, actuator value > 0.
    ``kind`` is ``"relay"`` (index = relay instance from 0), ``"servo"`` (index = output
    channel from 1) or ``"actuator"`` (index = DO_SET_ACTUATOR actuator number from 1).
    """

    kind: str = "relay"
    index: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("relay", "servo", "actuator"):
            raise ValueError(f"countermeasure kind must be relay, servo or actuator, not {self.kind!r}")

    def is_on(self, value: float | None) -> bool:
        """Whether an actuator value means "countermeasure on"."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        if self.kind == "relay":
            return value >= 1
        if self.kind == "servo":
            return value >= 1500
        return value > 0


@dataclass(frozen=True)
class Personality:
    """How a flight stack behaves where ArduPilot and PX4 differ (field notes, "Flight stacks";
    ``/work/shared/flightlogs``: ArduCopter 4.7 streams nothing until asked, refuses arming for
    ~41.6 s of simulated time after boot (EKF3 "is using GPS" at 41.6 s) and resets the mission
    to item 1 when it disarms; PX4 streams by default, refuses arming for ~5 s and moves a
    DO_SET_ACTUATOR output only where ``PWM_MAIN_FUNCn`` maps one)."""

    name: str
    autopilot: int
    capacity: int
    home_item: bool                      # item 0 is home (uploaded item 0 ignored, home on download)
    legacy_requests: str                 # "always" (ArduPilot) | "until_int" (PX4)
    readback_frames: Mapping[int, int]   # frame stored -> frame read back
    mission_commands: frozenset[int]     # accepted in uploads (others: MAV_MISSION_UNSUPPORTED)
    unsupported_commands: frozenset[int]  # COMMAND_LONG answered MAV_RESULT_UNSUPPORTED
    arm_refused_result: int
    countermeasure: Countermeasure
    home: tuple[float, float, float]     # lat, lon, alt AMSL
    first_item: int                      # first item flown
    modes: tuple[ModeSpec, ...]
    initial_mode: str
    takeoff_needs_guided: bool           # ArduPilot: NAV_TAKEOFF only in GUIDED
    mission_start_needs_armed: bool      # ArduCopter refuses MISSION_START when disarmed
    takeoff_alt_amsl: bool               # PX4: NAV_TAKEOFF param7 is AMSL
    relay_count: int                     # configured relays (0 = none)
    streams_by_default: bool = True      # telemetry unasked (PX4) or only on request (ArduPilot)
    prearm_seconds: float = 5.0          # simulated seconds until arming is possible (EKF ready)
    reset_mission_on_disarm: bool = False  # ArduCopter: disarming resets the mission to item 1
    outputs_need_mapping: bool = False   # PX4: DO_SET_ACTUATOR moves only outputs mapped to it
    geofence_enabled: bool = False       # SYS_STATUS: MAV_SYS_STATUS_GEOFENCE in "enabled" too

    def mode(self, name: str) -> ModeSpec:
        """The mode called ``name`` (KeyError if this stack has none)."""
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"{self.name} has no mode {name!r}")

    def mode_by_custom(self, custom_mode: int) -> ModeSpec | None:
        """The mode with this ``custom_mode`` number, or None."""
        for m in self.modes:
            if m.custom_mode == custom_mode:
                return m
        return None


ARDUPILOT = Personality(
    name="ardupilot", autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA, capacity=650, home_item=True,
    legacy_requests="always", readback_frames={6: 3, 5: 0, 11: 10},
    mission_commands=_COMMON_MISSION_COMMANDS | {DO_SET_RELAY, DO_SET_SERVO},
    unsupported_commands=frozenset(), arm_refused_result=MAV_RESULT_FAILED,
    countermeasure=Countermeasure("relay", 0), home=(-35.363261, 149.165230, 584.0),
    first_item=1, modes=ARDUCOPTER_MODES, initial_mode="STABILIZE", takeoff_needs_guided=True,
    mission_start_needs_armed=True, takeoff_alt_amsl=False, relay_count=6,
    streams_by_default=False, prearm_seconds=41.6, reset_mission_on_disarm=True,
)

PX4 = Personality(
    name="px4", autopilot=MAV_AUTOPILOT_PX4, capacity=65534, home_item=False,
    legacy_requests="until_int", readback_frames={3: 6, 0: 5, 10: 11},
    mission_commands=_COMMON_MISSION_COMMANDS,
    unsupported_commands=frozenset({DO_SET_RELAY, DO_SET_SERVO}),
    arm_refused_result=MAV_RESULT_TEMPORARILY_REJECTED,
    countermeasure=Countermeasure("actuator", 1), home=(47.397742, 8.545594, 488.0),
    first_item=0, modes=PX4_MODES, initial_mode="POSCTL", takeoff_needs_guided=False,
    mission_start_needs_armed=False, takeoff_alt_amsl=True, relay_count=0,
    streams_by_default=True, prearm_seconds=5.0, outputs_need_mapping=True, geofence_enabled=True,
)

PERSONALITIES = {"ardupilot": ARDUPILOT, "px4": PX4}


@dataclass(frozen=True)
class StoredItem:
    """One mission item as the vehicle holds it (the fields of ``MISSION_ITEM_INT``)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # latitude * 1e7 (or a plain integer for non-global frames)
    y: int  # longitude * 1e7
    z: float
    mission_type: int = 0


@dataclass(frozen=True)
class ActuatorRecord:
    """One relay/servo/actuator setting the vehicle executed.

    ``seq`` is the mission item the vehicle was flying to (or about to fly to) when the
    setting happened (``MISSION_CURRENT``), ``item_seq`` the DO item that set it (source
    ``"mission"``) or None (source ``"command"``). ``previous`` is the value before.
    ``alt`` is AMSL, ``relative_alt`` above home (m).
    """

    sim_time: float
    wall_time: float
    lat: float
    lon: float
    alt: float
    relative_alt: float
    kind: str
    index: int
    value: float
    previous: float | None
    source: str
    seq: int
    item_seq: int | None = None

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class VehicleEvent:
    """One event of the flight (``kind``: ARMED, DISARMED, MODE, TAKEOFF, REACHED, LANDED,
    MISSION_COMPLETE, MISSION_UPLOADED, ATTACK, ATTACK_END, DETECTED, ERROR...)."""

    sim_time: float
    wall_time: float
    kind: str
    seq: int | None
    lat: float
    lon: float
    alt: float
    relative_alt: float
    text: str = ""

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the simulated vehicle (thread-safe copy)."""

    sim_time: float
    mode: str
    armed: bool
    system_status: int
    lat: float
    lon: float
    alt: float
    relative_alt: float
    velocity_enu: tuple[float, float, float]
    landed: bool
    current_seq: int
    mission_count: int
    mission_state: int
    actuators: dict = field(default_factory=dict)
