"""Comparing an uploaded mission with its read-back (:func:`compare_items`), for
:func:`mission.link.mission_transfer.upload`'s verify and its confirmation of an upload whose
final ACK was lost; also used by the MAVSDK backend and the tests.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

from mission.link.items import MissionItem, is_nav_command
from mission.link.storage import ARDUPILOT, PX4, StorageError, keeps_position, stored_form

__all__ = ["compare_items"]

_FRAME_NORMAL = {3: 6, 0: 5, 10: 11}  # non-_INT frame -> _INT twin
_ARDUPILOT = 3


def _close(a: float, b: float, *, nan_as_zero: bool) -> bool:
    if math.isnan(a):
        return math.isnan(b) or (nan_as_zero and b == 0.0)
    if math.isnan(b):
        return False
    return abs(a - b) <= 1e-6 * max(1.0, abs(a))  # float32 on the wire


def _z_close(a: float, b: float, *, nan_as_zero: bool) -> bool:
    if math.isnan(a):
        return math.isnan(b) or (nan_as_zero and b == 0.0)
    return abs(a - b) <= 0.01  # altitude stored in cm


def _stored(item: MissionItem, autopilot: int) -> MissionItem | None:
    """The autopilot's stored form of ``item`` (:mod:`mission.link.storage`), None where it has no model."""
    if int(autopilot) not in (ARDUPILOT, PX4):
        return None  # generic: the tolerant comparison
    try:
        return stored_form(item, autopilot)
    except StorageError:
        return None


def _item_diffs(i: int, e: MissionItem, a: MissionItem, s: MissionItem | None, located: bool) -> list[str]:
    """Differences of one item: read-back ``a`` against uploaded ``e`` or its stored form ``s``.

    Without a stored form (generic autopilot, unmodelled command) the tolerances are the generic
    ones (a NaN param read back as 0 on NAV items, a NaN z as 0); with one, a field must equal
    what was uploaded or what the autopilot stores (float32 / cm rounding aside).
    """
    out: list[str] = []
    nan0 = s is None and is_nav_command(e.command)

    def ok(pe: float, pa: float, ps: float | None, close: Callable[..., bool], nan_as_zero: bool) -> bool:
        return close(pe, pa, nan_as_zero=nan_as_zero) or (ps is not None and close(ps, pa, nan_as_zero=False))

    if located and _FRAME_NORMAL.get(e.frame, e.frame) != _FRAME_NORMAL.get(a.frame, a.frame) \
            and (s is None or s.frame != a.frame):
        out.append(f"item {i}: frame {e.frame} uploaded, {a.frame} read back")
    if e.autocontinue != a.autocontinue and (s is None or s.autocontinue != a.autocontinue):
        out.append(f"item {i}: autocontinue {e.autocontinue} uploaded, {a.autocontinue} read back")
    if e.mission_type != a.mission_type:
        out.append(f"item {i}: mission_type {e.mission_type} uploaded, {a.mission_type} read back")
    sp = s.params if s is not None else (None,) * 4
    for k, (pe, pa, ps) in enumerate(zip(e.params, a.params, sp), start=1):
        if not ok(pe, pa, ps, _close, nan0):
            out.append(f"item {i}: param{k} {pe!r} uploaded, {pa!r} read back")
    def near(r: MissionItem) -> bool:
        return abs(r.x - a.x) <= 1 and abs(r.y - a.y) <= 1  # 1e-7 deg

    if not (near(e) or (s is not None and near(s))):
        out.append(f"item {i}: x/y {e.x}/{e.y} uploaded, {a.x}/{a.y} read back")
    if not ok(e.z, a.z, s.z if s is not None else None, _z_close, s is None):
        out.append(f"item {i}: z {e.z!r} uploaded, {a.z!r} read back")
    return out


def compare_items(expected: Sequence[MissionItem], actual: Sequence[MissionItem], *, autopilot: int = 0,
                  skip_home: bool | None = None) -> list[str]:
    """Differences between an uploaded and a read-back mission, one line each ([] = same).

    ArduPilot (``autopilot`` = 3) and PX4 (12): each read-back field must equal the uploaded
    one or the autopilot's stored form of it (:func:`mission.link.storage.stored_form`, from
    AP_Mission.cpp ``mavlink_int_to_mission_cmd`` / ``mission_cmd_to_mavlink_int`` and PX4
    mavlink_mission.cpp ``parse_mavlink_mission_item`` / ``format_mavlink_mission_item``), within
    float32 rounding, 0.01 m of altitude (cm) and 1e-7 deg: e.g. ArduPilot's NAV_LAND param4 NaN
    read back as +-1, dropped params read back 0, integers truncated, frames without ``_INT``;
    PX4's yaw wrapped to 0..360. The frame is compared where the position is stored. A
    position, altitude, command, DO value or stored param that differs is reported.

    Generic autopilot (0) and commands the model does not cover: float32 rounding of params,
    altitude stored in cm (|dz| <= 0.01 m), lat/lon +-1e-7 deg, frame written without/with
    ``_INT`` (6<->3, 5<->0, 11<->10), the frame of non-positional (DO/condition) items, a NaN
    param read back as 0 on NAV items (on DO items NaN means "unchanged" and 0 would not).

    Always: the ``current`` flag is not compared (PX4 reports it unreliably) and, on ArduPilot
    (``autopilot`` = 3, or ``skip_home``), item 0 (home: replaced by the vehicle) is skipped.
    """
    if skip_home is None:
        skip_home = int(autopilot) == _ARDUPILOT
    diffs: list[str] = []
    if len(expected) != len(actual):
        diffs.append(f"item count: uploaded {len(expected)}, read back {len(actual)}")
        return diffs
    for i, (e, a) in enumerate(zip(expected, actual)):
        if skip_home and i == 0:
            continue
        if e.command != a.command:
            diffs.append(f"item {i}: command {e.command} uploaded, {a.command} read back")
            continue
        s = _stored(e, autopilot)
        located = is_nav_command(e.command) if s is None else keeps_position(e, autopilot)
        diffs.extend(_item_diffs(i, e, a, s, located))
    return diffs
