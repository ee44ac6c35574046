"""Geofence and rally points of a roadmap's ``world`` (MAVLink mission protocol, ``mission_type`` 1 and 2).

As MAVSDK's geofence plugin and QGroundControl's ``GeoFenceManager`` / ``RallyPointManager``: the
world's area becomes an inclusion polygon (``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION``, 5001),
each no-fly polygon an exclusion polygon (5002) and each no-fly circle an exclusion circle (5004),
all ``MAV_FRAME_GLOBAL`` with param1 = vertex count / radius, x/y as degE7
(:func:`mission.link.plan_file.fence_items`, QGroundControl's layout); the world's rally points (or,
when it has none, the start node at the roadmap altitude) become ``MAV_CMD_NAV_RALLY_POINT`` (5100)
items in ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (:func:`mission.link.plan_file.rally_items`).
:func:`upload_world` sends both with :func:`mission.link.mission_transfer.upload` (MISSION_COUNT /
REQUEST / ITEM_INT / ACK with the mission_type) and verifies each by download against what the
autopilot stores (:func:`stored_geo_form`, used by :mod:`mission.link.storage` for mission types 1 and 2).

What ArduPilot and PX4 store (the storage model)
------------------------------------------------
ArduPilot (``GCS_MAVLink/MissionItemProtocol_Fence.cpp`` ``convert_MISSION_ITEM_INT_to_AC_PolyFenceItem``
/ ``get_item_as_mission_item``; ``AC_Fence/AC_PolyFence_loader.cpp`` ``write_fence``): a fence item in
a frame other than 0/5/3/6/10/11 is ``MAV_MISSION_UNSUPPORTED_FRAME``, a non-finite param1 or a polygon
vertex count outside 0..255 ``MAV_MISSION_INVALID_PARAM1``, another command ``MAV_MISSION_UNSUPPORTED``;
the vertex count is kept as uint8, a circle radius as float, lat/lon as int32; everything reads back
in frame 0 with params 2..4, z, autocontinue 0 (the return point's altitude is dropped).
``MissionItemProtocol_Rally.cpp``: only ``NAV_RALLY_POINT`` in frame 3/6, altitude int16 m; read back
in frame 3 with params 0. PX4 (``mavlink_mission.cpp``): fence and rally items go through the global
branch of ``parse_mavlink_mission_item`` (frames 0/3, and 5/6 in int mode; frame 2 is
``MAV_MISSION_UNSUPPORTED``), vertex count ``(uint16)(param1 + 0.5)`` (fewer than 3: ``MAV_MISSION_ERROR``),
circle radius float, altitude float; a fence point reads back in frame 5 (0 outside int mode: it keeps
no relative flag), a rally point as a mission item (frame 6 / 3), params 0 but the fence param1.

In flight: :class:`BreachWatch` turns the vehicle's reports into one line per new breach:
ArduPilot's ``FENCE_STATUS`` (``breach_status`` 0 -> 1, or ``breach_count`` up; ``AC_Fence::record_breach``
sends it at once) and its STATUSTEXT ``Polygon fence breached``; PX4's ``Geofence violation`` (navigator)
/ ``Geofence: approaching or outside geofence`` (commander ``geofenceCheck.cpp``).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

from planner.errors import CommandError, TransferError

from mission.link import storage
from mission.link.files import FenceCircle, FencePolygon, GeoFence, RallyPoint
from mission.link.items import MissionItem
from mission.link.plan_file import fence_items, rally_items

__all__ = ["FENCE", "RALLY", "world_geofence", "world_rally", "world_items", "upload_world", "FenceUpload",
           "stored_geo_form", "geo_refusal", "BreachWatch", "GEO_COMMANDS"]

FENCE, RALLY = 1, 2                                           # MAV_MISSION_TYPE
RETURN_POINT, POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT = 5000, 5001, 5002, 5003, 5004
HOME_CIRCLE_IN, RALLY_POINT = 5005, 5100
FENCE_COMMANDS = frozenset({RETURN_POINT, POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT, HOME_CIRCLE_IN})
GEO_COMMANDS = FENCE_COMMANDS | {RALLY_POINT}
_ERROR, _UNSUPPORTED_FRAME, _UNSUPPORTED, _INVALID_PARAM1 = 1, 2, 3, 6
_PARAM5_X, _PARAM6_Y, _PARAM7 = 10, 11, 12
_AP_FENCE_FRAMES = frozenset({0, 5, 3, 6, 10, 11})
_BREACH_TEXT = re.compile(r"(fence(s)? breached|Geofence violation|Geofence: approaching or outside)", re.I)
_BREACH_TYPES = {0: "none", 1: "min alt", 2: "max alt", 3: "boundary"}


# ------------------------------------------------------------------ world -> items
def world_geofence(world: dict) -> GeoFence:
    """The world's fence (contract of :mod:`planner.world`): area -> inclusion polygon, no-fly
    polygons -> exclusion polygons, no-fly circles -> exclusion circles."""
    polygons = []
    if world.get("area"):
        polygons.append(FencePolygon(tuple((float(a), float(b)) for a, b in world["area"]), True))
    circles = []
    for zone in world.get("no_fly") or ():
        if "polygon" in zone:
            polygons.append(FencePolygon(tuple((float(a), float(b)) for a, b in zone["polygon"]), False))
        else:
            c = zone["circle"]
            circles.append(FenceCircle((float(c["lat"]), float(c["lon"])), float(c["radius_m"]), False))
    return GeoFence(tuple(polygons), tuple(circles))


def world_rally(world: dict, start: tuple[float, float], altitude: float) -> tuple[RallyPoint, ...]:
    """The world's rally points (alt above the origin = above home), or the start at ``altitude``."""
    points = world.get("rally") or ()
    if points:
        return tuple(RallyPoint(float(p["lat"]), float(p["lon"]), float(p.get("alt", altitude))) for p in points)
    return (RallyPoint(float(start[0]), float(start[1]), float(altitude)),)


def world_items(world: dict, start: tuple[float, float], altitude: float
                ) -> tuple[list[MissionItem], list[MissionItem]]:
    """(fence items, rally items) of ``world`` as QGroundControl uploads them (module docstring)."""
    return fence_items(world_geofence(world)), rally_items(world_rally(world, start, altitude))


# ------------------------------------------------------------------ what the autopilots store
def geo_refusal(item: Any, autopilot: int | str, *, int_mode: bool = True) -> int | None:
    """The MAV_MISSION_RESULT the autopilot answers to a fence (mission_type 1) or rally (2)
    item, or None if it takes it (module docstring)."""
    ap, cmd, frame = storage.autopilot_id(autopilot), int(item.command), int(item.frame)
    rally = int(item.mission_type) == RALLY
    if ap == storage.ARDUPILOT:
        if rally:
            if cmd != RALLY_POINT:
                return _UNSUPPORTED
            if frame not in (3, 6):
                return _UNSUPPORTED_FRAME
            if abs(item.x) > 900_000_000:
                return _PARAM5_X
            if abs(item.y) > 1_800_000_000:
                return _PARAM6_Y
            return None if -32768 <= item.z <= 32767 else _PARAM7
        if frame not in _AP_FENCE_FRAMES:
            return _UNSUPPORTED_FRAME
        if not math.isfinite(item.param1):
            return _INVALID_PARAM1
        if cmd not in FENCE_COMMANDS:
            return _UNSUPPORTED
        if cmd in (POLY_IN, POLY_OUT) and not 0 <= item.param1 <= 255:
            return _INVALID_PARAM1
        return None
    if ap == storage.PX4:
        if not (frame in (0, 3) or (int_mode and frame in (5, 6))):
            return _UNSUPPORTED if frame == 2 else _UNSUPPORTED_FRAME
        if cmd not in GEO_COMMANDS:
            return _UNSUPPORTED
        if not rally and cmd in (POLY_IN, POLY_OUT) and storage.u16(item.param1 + 0.5) < 3:
            return _ERROR  # "Fence: too few vertices"
        return None
    return None


def stored_geo_form(item: Any, autopilot: int | str, *, int_mode: bool = True) -> Any:
    """What ``autopilot`` reads back for an accepted fence / rally ``item`` (module docstring).

    Raises
    ------
    mission.link.storage.Unsupported
        The autopilot refuses the item (:func:`geo_refusal`).
    """
    ap = storage.autopilot_id(autopilot)
    if ap not in (storage.ARDUPILOT, storage.PX4):
        return item
    res = geo_refusal(item, ap, int_mode=int_mode)
    if res is not None:
        raise storage.Unsupported(res, f"autopilot {ap} refuses command {item.command} in frame {item.frame} "
                                       f"as mission type {item.mission_type} (result {res})")
    cmd, rally = int(item.command), int(item.mission_type) == RALLY
    p1 = 0.0
    if cmd in (POLY_IN, POLY_OUT):
        p1 = storage.u8(item.param1) if ap == storage.ARDUPILOT else storage.u16(item.param1 + 0.5)
    elif cmd in (CIRCLE_IN, CIRCLE_OUT, HOME_CIRCLE_IN):
        p1 = storage.f32(item.param1)
    if ap == storage.ARDUPILOT:
        frame, z = (3, float(storage.i16(item.z))) if rally else (0, 0.0)
        return replace(item, frame=frame, autocontinue=0, param1=0.0 if rally else p1, param2=0.0,
                       param3=0.0, param4=0.0, z=z)
    relative = rally and int(item.frame) in (3, 6)
    frame = (6 if relative else 5) if int_mode else (3 if relative else 0)
    return replace(item, frame=frame, autocontinue=(int(item.autocontinue) & 1) if rally else 0,
                   param1=0.0 if rally else p1, param2=0.0, param3=0.0, param4=0.0, z=storage.f32(item.z))


# ------------------------------------------------------------------ upload
@dataclass(frozen=True)
class FenceUpload:
    """Outcome of :func:`upload_world`: the two transfers (``TransferResult``), how many items each
    carried, and ``enabled`` (ArduPilot: FENCE_ENABLE set to 1 after the upload; None: not asked
    or no fence) with a one-line ``note`` when enabling could not be done."""

    fence: Any
    rally: Any
    fence_items: int
    rally_items: int
    enabled: bool | None = None
    note: str = ""

    @property
    def message(self) -> str:
        """One line for the record."""
        out = (f"geofence {self.fence_items} items ({self.fence.message}), rally points "
               f"{self.rally_items} items ({self.rally.message})")
        if self.enabled:
            out += ", FENCE_ENABLE = 1"
        return out + (f"; {self.note}" if self.note else "")


def upload_world(link: Any, world: dict, *, start: tuple[float, float], altitude: float, enable: bool = True,
                 uploader: Callable[..., Any] | None = None, mission: Any = None,
                 **transfer: Any) -> FenceUpload:
    """Upload ``world``'s geofence (mission_type 1) then its rally points (2), each verified by download.

    Parameters
    ----------
    link : mission.link.connection.Link (or a MavsdkLink with ``uploader``)
    world : the roadmap's ``world`` dict (:mod:`planner.world` contract)
    start : (lat, lon) of the start node (the rally point when the world has none)
    altitude : rally altitude above home (m) for that default point
    enable : ArduPilot: set ``FENCE_ENABLE`` = 1 once a non-empty fence is stored (its default is 0:
        a stored fence is not enforced); PX4 enforces any stored fence (``GF_ACTION``)
    uploader : ``uploader(link, items, mission_type=..., verify=True)``; default
        :func:`mission.link.mission_transfer.upload` (``transfer`` keywords: its timeouts, retries)
    mission : the :class:`mission.link.items.Mission` to be flown; with ``enable`` on ArduPilot it
        is checked first against the ceiling and home circle that ``FENCE_ENABLE`` switches on too
        (:func:`mission.link.fence_params.fence_conflict`)

    Raises
    ------
    TransferError
        A refusal or a failed verify of either type (the message names it: "geofence", "rally
        points"), or a ceiling / circle the mission would breach (nothing uploaded); the
        mission already on the vehicle is not touched.
    """
    ardupilot = int(getattr(link, "autopilot", 0)) == storage.ARDUPILOT and hasattr(link, "mav")
    if enable and ardupilot and mission is not None:
        from mission.link.fence_params import fence_conflict

        conflict = fence_conflict(link, mission.items, mission.home)
        if conflict is not None:
            raise TransferError(f"geofence not uploaded: {conflict}", mission_type=FENCE)
    if uploader is None:
        from mission.link.mission_transfer import upload as uploader  # type: ignore[no-redef]
        transfer.setdefault("progress", False)
    fence, rally = world_items(world, start, altitude)
    res_f = uploader(link, fence, mission_type=FENCE, verify=True, **transfer)
    res_r = uploader(link, rally, mission_type=RALLY, verify=True, **transfer)
    enabled, note = None, ""
    if enable and fence and ardupilot:
        from mission.link.param import set_param

        try:
            enabled = set_param(link, "FENCE_ENABLE", 1.0).value == 1.0
        except CommandError as exc:
            enabled, note = False, f"FENCE_ENABLE not set: {exc}"
    return FenceUpload(res_f, res_r, len(fence), len(rally), enabled, note)


# ------------------------------------------------------------------ in flight
class BreachWatch:
    """New fence breaches from the vehicle's FENCE_STATUS and STATUSTEXT (module docstring).

    A flight observer (``on_position`` / ``on_stage`` / ``on_event``, called on the flight's
    thread): FENCE_STATUS is queued from ``link()`` (re-subscribed when the link changes, e.g.
    after a reconnect) and read on each call; each new breach is passed to ``report(text)`` once.
    A breach text within ``dedupe`` s of a FENCE_STATUS breach is the same breach.
    """

    def __init__(self, link: Callable[[], Any], report: Callable[[str], None], *, dedupe: float = 2.0):
        self._link, self._report, self.dedupe = link, report, float(dedupe)
        self._sub, self._on = None, None
        self.breached, self.count, self._last = False, 0, -math.inf
        self._busy = False
        self.breaches: list[str] = []

    def _poll(self) -> None:
        link = self._link()
        if link is not self._on:
            if self._sub is not None:
                self._sub.close()
            self._sub, self._on = (link.subscribe({"FENCE_STATUS"}) if link is not None else None), link
        while self._sub is not None:
            m = self._sub.get(0)
            if m is None:
                break
            self.feed_status(int(m.breach_status), int(m.breach_count), int(m.breach_type))

    def feed_status(self, status: int, count: int, kind: int) -> None:
        """One FENCE_STATUS: a breach when ``breach_status`` turns 1 or ``breach_count`` grows."""
        new = status == 1 and (not self.breached or count > self.count)
        self.breached, self.count = status == 1, max(self.count, count)
        if new:
            self._last = time.monotonic()
            self._emit(f"FENCE_STATUS breach_status 1, breach_count {count}, "
                       f"breach_type {_BREACH_TYPES.get(kind, kind)}")

    def feed_text(self, text: str) -> None:
        """One STATUSTEXT: a breach text not already reported by FENCE_STATUS."""
        if _BREACH_TEXT.search(text or "") and time.monotonic() - self._last > self.dedupe:
            self._last = time.monotonic()
            self._emit(text.strip())

    def _emit(self, text: str) -> None:
        self.breaches.append(text)
        self._report(text)

    def _guarded(self, fn: Callable[[], None]) -> None:
        if self._busy:  # report() logs an event, which comes back here
            return
        self._busy = True
        try:
            fn()
        finally:
            self._busy = False

    def on_position(self, *args: Any) -> None:
        """Observer hook: read the queued FENCE_STATUS."""
        self._guarded(self._poll)

    def on_stage(self, decision: Any) -> None:
        """Observer hook: read the queued FENCE_STATUS."""
        self._guarded(self._poll)

    def on_event(self, event: Any) -> None:
        """Observer hook: FENCE_STATUS, then a STATUSTEXT event's text."""
        def go() -> None:
            self._poll()
            if getattr(event, "kind", "") == "STATUSTEXT":
                self.feed_text(str(event.text))
        self._guarded(go)

    def close(self) -> None:
        """Stop listening."""
        if self._sub is not None:
            self._sub.close()
        self._sub = self._on = None

