"""What ArduPilot and PX4 store of each mission item, i.e. what a correct vehicle reads back.

A pure model (no I/O) used by both sides: :func:`mission.link.mission_transfer.compare_items` compares a
read-back with :func:`stored_form` of what was uploaded, and the embedded vehicle
(:mod:`mission.vehicle.mission_server`) stores uploaded items through it, so both follow one table.

Sources
-------
ArduPilot (Copter build), ``libraries/AP_Mission/AP_Mission.cpp``:
``mavlink_int_to_mission_cmd`` (upload -> ``Mission_Command``), ``mission_cmd_to_mavlink_int``
(``Mission_Command`` -> read-back, every param defaulted to 0, frame 0, autocontinue 1),
``stored_in_location``, ``write_cmd_to_storage`` (15-byte records: ``p1`` uint16, location =
int32 lat/lng + 24-bit altitude in cm + flag bits relative_alt / loiter_ccw / terrain_alt /
loiter_xtrack); field types from ``AP_Mission.h`` (``Set_Relay_Command`` uint8 num / state,
``Set_Servo_Command`` uint8 channel / uint16 pwm, ``Jump_Command`` uint16 target / int16
num_times, ``Change_Speed_Command`` uint8 type / float speed / float throttle).

PX4, ``src/modules/mavlink/mavlink_mission.cpp``: ``parse_mavlink_mission_item`` (two
branches: global frames 0/3, and 5/6 in int mode, go to named fields of ``mission_item_s``;
frame 2 = MAV_FRAME_MISSION copies param1..7 into float ``params[7]``; anything else is
``MAV_MISSION_UNSUPPORTED`` / ``_UNSUPPORTED_FRAME``) and ``format_mavlink_mission_item``
(global items read back with param1..4 = 0 except the named fields, yaw =
``degrees(wrap_2pi(radians(param4)))``, frame 5/6 in int mode, 0/3 otherwise); field types from
``src/modules/navigator/navigation.h`` (``int16 do_jump_mission_index``, ``uint16
do_jump_repeat_count`` / ``land_precision``, 1-bit ``autocontinue`` / ``force_heading`` /
``loiter_exit_xtrack``).

Float-to-integer conversions follow C on x86-64 (the SITL builds): truncation toward zero
through int32, NaN and out-of-range values give INT32_MIN, whose low bits are 0.

Observed on the real autopilots (``tests/data/flightlogs/``): ArduCopter 4.7 reads NAV_LAND's
NaN param4 back as 1.0, NaN yaw of NAV_TAKEOFF / NAV_WAYPOINT as 0.0, frames 6 -> 3; PX4 keeps
NaN yaw and reads frame 6 back as 6. Where the field notes contradict the source read here
(ArduCopter 4.7 accepts NAV_LOITER_UNLIM with param4 NaN, which this AP_Mission's
``sanity_check_params`` would refuse), the observation wins: NaN params are not refused.

Fence (``mission_type`` 1) and rally (2) items follow :mod:`mission.link.fence`'s model
(``MissionItemProtocol_Fence.cpp`` / ``_Rally.cpp``, PX4's fence and rally branches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, TypeVar

import numpy as np

__all__ = ["ARDUPILOT", "PX4", "GENERIC", "Spec", "ARDUPILOT_STORAGE", "PX4_STORAGE", "ARDUPILOT_REFUSED",
           "PX4_REFUSED", "StorageError", "Unsupported", "NotModelled", "autopilot_id", "refusal",
           "stored_form", "keeps_position", "is_modelled", "float_mode_frame", "ardupilot_alt"]

ARDUPILOT, PX4, GENERIC = 3, 12, 0          # MAV_AUTOPILOT
UNSUPPORTED_FRAME, UNSUPPORTED = 2, 3       # MAV_MISSION_RESULT
INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 = 10, 11, 12
_NAMES = {"ardupilot": ARDUPILOT, "px4": PX4, "generic": GENERIC}
_FLT_EPSILON = float(np.finfo(np.float32).eps)

T = TypeVar("T")
Rule = Callable[[float], float]


class StorageError(ValueError):
    """The model cannot give a stored form for this item (see the subclasses)."""


class Unsupported(StorageError):
    """The autopilot refuses the item; ``result`` is the MAV_MISSION_RESULT it answers."""

    def __init__(self, result: int, text: str):
        super().__init__(text)
        self.result = int(result)


class NotModelled(StorageError):
    """A command this model has no table entry for (the autopilot may or may not take it)."""


# ------------------------------------------------------------------ C conversions (x86-64)
def f32(v: float) -> float:
    """``float`` storage (IEEE single precision; NaN stays NaN)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.float32(v))


def _c_int(v: float) -> int:
    """float -> int32 as ``cvttss2si`` does: truncate; NaN / out of range -> INT32_MIN."""
    v = f32(v)
    if not math.isfinite(v) or not -2.0 ** 31 <= v < 2.0 ** 31:
        return -2 ** 31
    return int(v)


def _c_min(a: float, b: float) -> float:
    return a if a < b else b  # ArduPilot's MIN(): NaN compares false, so MIN(255, NaN) is NaN


def zero(v: float) -> float:
    """Not stored: read back as 0."""
    return 0.0


def u8(v: float) -> float:
    return float(_c_int(v) & 0xFF)


def i8(v: float) -> float:
    x = _c_int(v) & 0xFF
    return float(x - 0x100 if x >= 0x80 else x)


def u16(v: float) -> float:
    return float(_c_int(v) & 0xFFFF)


def i16(v: float) -> float:
    x = _c_int(v) & 0xFFFF
    return float(x - 0x10000 if x >= 0x8000 else x)


def gt0(v: float) -> float:
    """A flag bit set by ``param > 0`` and read back as 0 / 1."""
    return 1.0 if f32(v) > 0 else 0.0


def ap_sign(v: float) -> float:
    """NAV_LAND param4: only ``loiter_ccw = is_negative(param4)`` is kept, read back as -1 / +1."""
    return -1.0 if f32(v) <= -_FLT_EPSILON else 1.0


def ap_direction(v: float) -> float:
    """NAV_LOITER_TIME param3: only ``loiter_ccw = param3 < 0`` is kept, read back as -1 / +1."""
    return -1.0 if f32(v) < 0 else 1.0


def ap_radius(v: float) -> float:
    """``p1 = fabsf(param)`` (uint16 m) with ``loiter_ccw = param < 0`` as its sign."""
    r = u16(abs(f32(v)))
    return -r if f32(v) < 0 else r


def ap_turns(v: float) -> float:
    """NAV_LOITER_TURNS param1: ``p1 = MIN(255, param1)``, read back as ``LOWBYTE(p1)``."""
    return float(int(u16(_c_min(255.0, f32(v)))) & 0xFF)


def ap_turns_radius(v: float) -> float:
    """NAV_LOITER_TURNS param3: uint8 m in the high byte of p1, or m / 10 with a flag above 255 m."""
    a = abs(f32(v))
    r, scale = (u8(a), 1.0) if a <= 255 else (u8(_c_min(255.0, a * 0.1)), 10.0)
    return (-r if f32(v) < 0 else r) * scale


def px4_yaw(v: float) -> float:
    """``yaw = wrap_2pi(radians(param4))`` in float, read back as ``degrees(yaw)`` (NaN kept)."""
    with np.errstate(invalid="ignore", over="ignore"):
        x = np.float32(v) * (np.float32(math.pi) / np.float32(180.0))
        two_pi = np.float32(2.0 * math.pi)
        if not (np.float32(0.0) <= x < two_pi):
            x = x - two_pi * np.floor(x * (np.float32(1.0) / two_pi))
        return float(np.float32(x) * (np.float32(180.0) / np.float32(math.pi)))


def ardupilot_alt(z: float) -> float:
    """``location.alt = packet.z * 100.0f`` (int32 cm, C truncation), read back ``alt * 0.01f``."""
    with np.errstate(over="ignore", invalid="ignore"):
        cm = _c_int(float(np.float32(z) * np.float32(100.0)))
        return float(np.float32(cm) * np.float32(0.01))


# ------------------------------------------------------------------ the tables
@dataclass(frozen=True)
class Spec:
    """How one command is stored: a rule per param1..4 and where its position goes.

    ``where``: ArduPilot ``"location"`` (``stored_in_location``: lat/lng/alt and the frame
    kept) or ``"none"`` (x/y/z and frame read back 0); PX4 ``"global"`` (a global frame
    needed; lat/lon/alt kept) or ``"mission"`` (MAV_FRAME_MISSION needed; float params[7]).
    """

    params: tuple[Rule, Rule, Rule, Rule]
    where: str
    note: str = ""


def _s(p1: Rule, p2: Rule, p3: Rule, p4: Rule, where: str, note: str = "") -> Spec:
    return Spec((p1, p2, p3, p4), where, note)


#: ArduCopter: ``mavlink_int_to_mission_cmd`` / ``mission_cmd_to_mavlink_int`` per command.
ARDUPILOT_STORAGE: Mapping[int, Spec] = {
    16: _s(u16, zero, zero, zero, "location", "NAV_WAYPOINT: p1 = hold time s (Plane packs radii instead)"),
    17: _s(zero, zero, ap_radius, zero, "location", "NAV_LOITER_UNLIM: radius uint16 m, sign = ccw"),
    18: _s(ap_turns, zero, ap_turns_radius, gt0, "location", "NAV_LOITER_TURNS: turns and radius bytes, xtrack bit"),
    19: _s(u16, zero, ap_direction, gt0, "location", "NAV_LOITER_TIME: p1 = time s, ccw bit as +-1, xtrack bit"),
    20: _s(zero, zero, zero, zero, "none", "NAV_RETURN_TO_LAUNCH: nothing stored"),
    21: _s(u16, zero, zero, ap_sign, "location", "NAV_LAND: p1 = abort alt, param4 sign only"),
    22: _s(u16, zero, zero, zero, "location", "NAV_TAKEOFF: p1 = min pitch, no yaw"),
    31: _s(zero, ap_radius, zero, gt0, "location", "NAV_LOITER_TO_ALT: radius uint16 m, sign = ccw"),
    93: _s(f32, i8, i8, i8, "none", "NAV_DELAY: float s, int8 hour/min/sec"),
    112: _s(f32, zero, zero, zero, "none", "CONDITION_DELAY: float s"),
    177: _s(u16, i16, zero, zero, "none", "DO_JUMP: uint16 target, int16 repeat"),
    178: _s(u8, f32, f32, zero, "none", "DO_CHANGE_SPEED: uint8 type, float speed, float throttle"),
    179: _s(u16, zero, zero, zero, "location", "DO_SET_HOME: p1 = use current"),
    181: _s(u8, u8, zero, zero, "none", "DO_SET_RELAY: uint8 number, uint8 state"),
    183: _s(u8, u16, zero, zero, "none", "DO_SET_SERVO: uint8 channel, uint16 PWM"),
    189: _s(zero, zero, zero, zero, "location", "DO_LAND_START: position only"),
    205: _s(f32, f32, f32, zero, "none", "DO_MOUNT_CONTROL: float pitch/roll/yaw"),
    206: _s(f32, zero, u8, zero, "none", "DO_SET_CAM_TRIGG_DIST: float m, uint8 trigger"),
}
#: Commands ``mavlink_int_to_mission_cmd`` has no case for (``MAV_MISSION_UNSUPPORTED``).
ARDUPILOT_REFUSED: Mapping[int, str] = {187: "DO_SET_ACTUATOR has no case in mavlink_int_to_mission_cmd"}
_AP_FRAMES = {0: 0, 2: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10}  # uploaded -> read back (relative/terrain bits)

_G = (f32, f32, f32, f32)
#: PX4: ``parse_mavlink_mission_item`` / ``format_mavlink_mission_item`` per command.
PX4_STORAGE: Mapping[int, Spec] = {
    16: _s(f32, f32, zero, px4_yaw, "global", "NAV_WAYPOINT: time_inside, acceptance_radius, yaw"),
    17: _s(zero, zero, f32, px4_yaw, "global", "NAV_LOITER_UNLIM: loiter_radius, yaw"),
    19: _s(f32, gt0, f32, gt0, "global", "NAV_LOITER_TIME: time_inside, force_heading bit, radius, xtrack bit"),
    21: _s(zero, u16, zero, px4_yaw, "global", "NAV_LAND: uint16 land_precision, yaw"),
    22: _s(zero, zero, zero, px4_yaw, "global", "NAV_TAKEOFF: yaw only"),
    31: _s(gt0, f32, zero, gt0, "global", "NAV_LOITER_TO_ALT: force_heading bit, radius, xtrack bit"),
    20: _s(*_G, "mission", "NAV_RETURN_TO_LAUNCH: MAV_FRAME_MISSION only"),
    93: _s(*_G, "mission", "NAV_DELAY"),
    112: _s(*_G, "mission", "CONDITION_DELAY"),
    177: _s(i16, u16, f32, f32, "mission", "DO_JUMP: int16 index, uint16 repeat count"),
    178: _s(*_G, "mission", "DO_CHANGE_SPEED"),
    179: _s(*_G, "mission", "DO_SET_HOME"),
    187: _s(*_G, "mission", "DO_SET_ACTUATOR"),
    189: _s(*_G, "mission", "DO_LAND_START"),
    205: _s(*_G, "mission", "DO_MOUNT_CONTROL"),
    206: _s(*_G, "mission", "DO_SET_CAM_TRIGG_DIST"),
}
#: Commands neither branch of ``parse_mavlink_mission_item`` takes (``MAV_MISSION_UNSUPPORTED``).
PX4_REFUSED: Mapping[int, str] = {
    18: "NAV_LOITER_TURNS is in neither branch", 181: "DO_SET_RELAY is in neither branch (field notes: refused)",
    183: "DO_SET_SERVO is in neither branch (field notes: refused)",
}
_TABLES = {ARDUPILOT: ARDUPILOT_STORAGE, PX4: PX4_STORAGE}


# ------------------------------------------------------------------ queries
def autopilot_id(autopilot: int | str) -> int:
    """MAV_AUTOPILOT number of ``3`` / ``12`` / ``0`` or ``"ardupilot"`` / ``"px4"`` / ``"generic"``."""
    if isinstance(autopilot, str):
        try:
            return _NAMES[autopilot.lower()]
        except KeyError:
            raise ValueError(f"unknown autopilot {autopilot!r}: use ardupilot, px4 or generic") from None
    return int(autopilot)


def is_modelled(command: int, autopilot: int | str) -> bool:
    """Whether the table of ``autopilot`` has ``command`` (stored or refused)."""
    ap = autopilot_id(autopilot)
    refused = ARDUPILOT_REFUSED if ap == ARDUPILOT else PX4_REFUSED if ap == PX4 else {}
    return int(command) in _TABLES.get(ap, {}) or int(command) in refused


def _px4_branch(frame: int, int_mode: bool) -> str | None:
    if frame in (0, 3) or (int_mode and frame in (5, 6)):
        return "global"
    return "mission" if frame == 2 else None


def refusal(item: Any, autopilot: int | str, *, int_mode: bool = True) -> int | None:
    """The MAV_MISSION_RESULT the autopilot answers to ``item``, or None if it takes it (or unknown).

    ArduPilot (``mavlink_int_to_mission_cmd``): no case for the command -> UNSUPPORTED; a
    position outside +-90 / +-180 deg -> INVALID_PARAM5_X / 6_Y; altitude NaN or >= 83 km
    (``LOCATION_ALT_MAX_M``) -> INVALID_PARAM7; a frame other than 0/2/3/5/6/10/11 ->
    UNSUPPORTED_FRAME. PX4 (``parse_mavlink_mission_item``): a frame outside both branches ->
    UNSUPPORTED_FRAME; a command not in the branch of its frame -> UNSUPPORTED (e.g.
    NAV_RETURN_TO_LAUNCH in frame 6, DO items in a global frame). ``int_mode``: the item came as
    MISSION_ITEM_INT (PX4 takes frames 5/6 only then).
    """
    if int(getattr(item, "mission_type", 0)) in (1, 2):  # fence / rally: mission.link.fence's model
        from mission.link.fence import geo_refusal
        return geo_refusal(item, autopilot, int_mode=int_mode)
    ap, cmd, frame = autopilot_id(autopilot), int(item.command), int(item.frame)
    if ap == ARDUPILOT:
        if cmd in ARDUPILOT_REFUSED:
            return UNSUPPORTED
        spec = ARDUPILOT_STORAGE.get(cmd)
        if spec is None or spec.where != "location":
            return None
        if abs(item.x) > 900_000_000:
            return INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return INVALID_PARAM6_Y
        if not math.isfinite(item.z) or abs(item.z) >= 83_000:
            return INVALID_PARAM7
        return None if frame in _AP_FRAMES else UNSUPPORTED_FRAME
    if ap == PX4:
        branch = _px4_branch(frame, int_mode)
        if branch is None:
            return UNSUPPORTED_FRAME
        if cmd in PX4_REFUSED:
            return UNSUPPORTED
        spec = PX4_STORAGE.get(cmd)
        return UNSUPPORTED if spec is not None and spec.where != branch else None
    return None


def keeps_position(item: Any, autopilot: int | str) -> bool:
    """Whether the autopilot stores the item's position (so its frame and x/y/z matter)."""
    if int(getattr(item, "mission_type", 0)) in (1, 2) and autopilot_id(autopilot) in _TABLES:
        return True  # fence vertices, circles, rally points (mission.link.fence)
    spec = _TABLES.get(autopilot_id(autopilot), {}).get(int(item.command))
    return spec is not None and spec.where in ("location", "global")


def float_mode_frame(frame: int, autopilot: int | str) -> int:
    """The frame of a read-back sent as legacy MISSION_ITEM (PX4 ``format_mavlink_mission_item``:
    5 -> 0, 6 -> 3 when not in int mode; ArduPilot sends the same frames either way)."""
    if autopilot_id(autopilot) == PX4:
        return {5: 0, 6: 3}.get(int(frame), int(frame))
    return int(frame)


def _position(item: Any, ap: int, spec: Spec, int_mode: bool) -> tuple[int, int, int, float]:
    """(frame, x, y, z) read back."""
    if ap == ARDUPILOT:
        if spec.where == "location":
            return _AP_FRAMES[int(item.frame)], int(item.x), int(item.y), ardupilot_alt(item.z)
        return 0, 0, 0, 0.0
    if spec.where == "global":
        relative = int(item.frame) in (3, 6)
        frame = (6 if relative else 5) if int_mode else (3 if relative else 0)
        return frame, int(item.x), int(item.y), f32(item.z)
    # MAV_FRAME_MISSION: x/y go through float params[4]/[5] and come back rounded
    x, y = (int(round(f32(float(v)))) for v in (item.x, item.y))
    return 2, x, y, f32(item.z)


def stored_form(item: T, autopilot: int | str, *, int_mode: bool = True) -> T:
    """What a correct ``autopilot`` reads back for an uploaded ``item`` (same type, e.g. MissionItem).

    Params, frame, x/y/z and autocontinue (ArduPilot: always 1; PX4: one bit) as the tables say;
    ``seq``, ``current`` (set by the vehicle at read-back) and ``mission_type`` unchanged. The
    generic autopilot (0) stores items as sent.

    Raises
    ------
    Unsupported
        The autopilot refuses the item (``.result``, see :func:`refusal`).
    NotModelled
        No table entry for the command.
    """
    ap = autopilot_id(autopilot)
    table = _TABLES.get(ap)
    if table is None:
        return item
    if int(getattr(item, "mission_type", 0)) in (1, 2):  # fence / rally: mission.link.fence's model
        from mission.link.fence import stored_geo_form
        return stored_geo_form(item, ap, int_mode=int_mode)
    res = refusal(item, ap, int_mode=int_mode)
    if res is not None:
        name = "ArduPilot" if ap == ARDUPILOT else "PX4"
        raise Unsupported(res, f"{name} refuses command {item.command} in frame {item.frame} (result {res})")
    spec = table.get(int(item.command))
    if spec is None:
        raise NotModelled(f"no storage model for command {item.command} on autopilot {ap}")
    p = [rule(float(v)) for rule, v in zip(spec.params, (item.param1, item.param2, item.param3, item.param4))]
    frame, x, y, z = _position(item, ap, spec, int_mode)
    autocontinue = 1 if ap == ARDUPILOT else int(item.autocontinue) & 1
    return replace(item, frame=frame, autocontinue=autocontinue, param1=p[0], param2=p[1], param3=p[2],
                   param4=p[3], x=x, y=y, z=z)
