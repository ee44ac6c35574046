"""QGroundControl ``.plan`` files: mission items, geofence and rally points, read as QGroundControl does.

Plan ``version`` 1, ``mission.version`` 2: ``mission.items`` are ``SimpleItem``s with ``command``,
``frame``, ``params`` [p1..p4, lat/x, lon/y, alt/z] (NaN as ``null``), ``autoContinue``, ``doJumpId``
and, for positional items, ``Altitude`` / ``AltitudeMode`` / ``AMSLAltAboveTerrain``. Home is
``plannedHomePosition`` [lat, lon, alt AMSL], not an item (``home_item=True`` makes it item 0, as
ArduPilot expects). ``geoFence`` / ``rallyPoints``: :mod:`mission.link.files`.

Decisions follow QGroundControl's source (mavlink/qgroundcontrol, ``src/MissionManager``):

- older item formats (``MissionItem.cc`` ``_convertJsonV1ToV2`` / ``_convertJsonV2ToV3``): V1 has
  ``param1``..``param4`` keys (type ``missionItem``), V2 has 4 ``params`` plus ``coordinate``
  [lat, lon, alt]; both become the 7 ``params`` of V3.
- ``AltitudeMode`` is ``QGroundControlQmlGlobal::AltMode`` (``QmlControls/QGroundControlQmlGlobal.h``):
  0 mixed (plan-wide only), 1 relative (frame 3), 2 absolute (frame 0), 3 calculated above terrain
  (frame 0, ``params[6]`` = ``AMSLAltAboveTerrain`` = terrain + ``Altitude``), 4 terrain frame
  (frame 10), 5 none; frame -> mode as ``SimpleMissionItem.cc`` (``rgMavFrame2AltMode``).
- ``globalPlanAltitudeMode``: ``MissionController.cc`` saves its plan-wide mode, Mixed (0) unless
  the plan was made in one mode; written here as the items' common mode, else Mixed.
- mode 3: QGroundControl queries terrain on load and recomputes ``params[6]``
  (``SimpleMissionItem::_terrainAltChanged``). There is no terrain data here: the AMSL value in the
  file is flown and a :class:`PlanWarning` says so; with no AMSL value at all the item is refused
  (QGroundControl will not save it either: ``readyForSaveState`` ``NotReadyForSaveTerrain``).
- :func:`fence_items` / :func:`rally_items`: :mod:`mission.link.fence_items` (re-exported here).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from planner.errors import MissionError

from mission.link.files import (_GLOBAL, _TO_FLOAT_FRAME, FenceCircle, FencePolygon, GeoFence, RallyPoint, deg, fence_json,
                    json_float, json_num, make_item, mission_parts, rally_json, read_fence, read_rally, show)
from mission.link.fence_items import (FENCE_CIRCLE_EXCLUSION, FENCE_CIRCLE_INCLUSION, FENCE_POLYGON_EXCLUSION,
                    FENCE_POLYGON_INCLUSION, FENCE_RETURN_POINT, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, RALLY_POINT,
                    fence_items, rally_items)  # re-exported: the geofence and rally points as MAVLink items
from mission.link.items import FRAME_GLOBAL_INT, NAV_WAYPOINT, Mission, MissionItem, is_nav_command

__all__ = [
    "ItemAltitude", "PlanFile", "PlanWarning", "load_plan", "read_plan", "read_plan_home", "write_plan",
    "fence_items", "rally_items", "FencePolygon", "FenceCircle", "GeoFence", "RallyPoint",
    "ALT_MIXED", "ALT_RELATIVE", "ALT_ABSOLUTE", "ALT_CALC_ABOVE_TERRAIN", "ALT_TERRAIN_FRAME", "ALT_NONE",
    "MISSION_TYPE_FENCE", "MISSION_TYPE_RALLY", "FENCE_RETURN_POINT", "FENCE_POLYGON_INCLUSION",
    "FENCE_POLYGON_EXCLUSION", "FENCE_CIRCLE_INCLUSION", "FENCE_CIRCLE_EXCLUSION", "RALLY_POINT",
]

# QGroundControlQmlGlobal::AltMode
ALT_MIXED, ALT_RELATIVE, ALT_ABSOLUTE, ALT_CALC_ABOVE_TERRAIN, ALT_TERRAIN_FRAME, ALT_NONE = range(6)
_MODE_OF_FRAME = {3: ALT_RELATIVE, 0: ALT_ABSOLUTE, 10: ALT_TERRAIN_FRAME}


class PlanWarning(UserWarning):
    """Something in a plan that is used as written but could not be checked (e.g. terrain heights)."""


@dataclass(frozen=True)
class ItemAltitude:
    """QGroundControl's altitude data of one item: ``AltitudeMode``, ``Altitude`` (as entered; above
    terrain for modes 3 and 4) and ``AMSLAltAboveTerrain`` (NaN when unknown)."""

    mode: int
    altitude: float
    amsl_above_terrain: float = math.nan


@dataclass(frozen=True)
class PlanFile:
    """A ``.plan`` file as read by :func:`load_plan` (and written back by :func:`write_plan`).

    ``altitudes`` maps an index into ``items`` to the item's :class:`ItemAltitude` as read (kept so
    that calculated-above-terrain items are written back as mode 3); ``warnings`` are one line each.
    """

    items: tuple[MissionItem, ...]
    home: tuple[float, float, float] | None
    home_item: bool = False
    geofence: GeoFence = GeoFence()
    rally_points: tuple[RallyPoint, ...] = ()
    altitudes: Mapping[int, ItemAltitude] = field(default_factory=dict)
    firmware_type: int | None = None
    vehicle_type: int | None = None
    cruise_speed: float | None = None
    hover_speed: float | None = None
    global_altitude_mode: int | None = None
    warnings: tuple[str, ...] = ()


# ---- reading ---------------------------------------------------------------------------------------
def _load_json(path: str | os.PathLike) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MissionError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(f"{path}: malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise MissionError(f"{path}: malformed JSON: nested too deeply") from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise MissionError(f"{path}: malformed JSON: {' '.join(str(exc).split()[:8])}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError(f"{path}: fileType: not a QGroundControl plan (expected \"Plan\")")
    if "version" in data and data["version"] != 1:
        raise MissionError(f"{path}: version: {show(data['version'])} is not supported "
                           "(QGroundControl reads plan version 1)")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError(f"{path}: mission.items: missing or not a list")
    return data


def _home(mission: dict, path: Any) -> tuple[float, float, float]:
    h = mission.get("plannedHomePosition")
    if not isinstance(h, list) or len(h) != 3 or not all(isinstance(v, (int, float)) for v in h):
        raise MissionError(f"{path}: mission.plannedHomePosition: expected [lat, lon, alt], got {show(h)}")
    return tuple(json_float(v, f"{path}: mission.plannedHomePosition[{k}]") for k, v in enumerate(h))


def read_plan_home(path: str | os.PathLike) -> tuple[float, float, float]:
    """``plannedHomePosition`` (lat, lon, alt AMSL) of a ``.plan`` file (MissionError if missing)."""
    return _home(_load_json(path)["mission"], path)


def _v3_item(raw: dict, where: str) -> dict:
    """QGroundControl's ``_convertJsonV1ToV2`` then ``_convertJsonV2ToV3`` (MissionItem.cc)."""
    item = dict(raw)
    if "params" not in item:
        missing = [k for k in ("param1", "param2", "param3", "param4") if k not in item]
        if missing:
            raise MissionError(f"{where}: missing 'params' (or, in the old format, {', '.join(map(repr, missing))})")
        item["params"] = [item.pop(k) for k in ("param1", "param2", "param3", "param4")]
        if item.get("type") == "missionItem":
            item["type"] = "SimpleItem"
    if "coordinate" in item:
        coord = item.pop("coordinate")
        if not isinstance(coord, list) or len(coord) != 3:
            raise MissionError(f"{where}.coordinate: expected [lat, lon, alt], got {show(coord)}")
        if not isinstance(item["params"], list):
            raise MissionError(f"{where}.params: expected a list, got {show(item['params'])}")
        item["params"] = [*item["params"], *coord]
    return item


def _altitude(raw: dict, frame: int, p: list[float], where: str, warns: list[str]) -> ItemAltitude | None:
    """The item's QGroundControl altitude keys (all three or none, as SimpleMissionItem::load)."""
    keys = ("AltitudeMode", "Altitude", "AMSLAltAboveTerrain")
    if not any(k in raw for k in keys):
        return None
    missing = [k for k in keys if k not in raw]
    if missing:
        raise MissionError(f"{where}: missing {', '.join(map(repr, missing))} (QGroundControl needs "
                           "AltitudeMode, Altitude and AMSLAltAboveTerrain together)")
    mode = raw["AltitudeMode"]
    if isinstance(mode, bool) or not isinstance(mode, (int, float)) or mode not in range(6):
        raise MissionError(f"{where}.AltitudeMode: expected 0..5 (QGroundControl AltMode), got {show(mode)}")
    info = ItemAltitude(int(mode), json_float(raw["Altitude"], f"{where}.Altitude"),
                        json_float(raw["AMSLAltAboveTerrain"], f"{where}.AMSLAltAboveTerrain"))
    if info.mode == ALT_CALC_ABOVE_TERRAIN:
        return _calc_above_terrain(info, frame, p, where, warns)
    if _MODE_OF_FRAME.get(frame) != info.mode:
        warns.append(f"{where}: AltitudeMode {info.mode} does not match frame {frame}; "
                     "the frame is used (QGroundControl uploads the frame)")
    elif not (math.isnan(info.altitude) or math.isnan(p[6]) or abs(info.altitude - p[6]) <= 0.01):
        warns.append(f"{where}: Altitude {info.altitude:g} differs from params[6] {p[6]:g}; "
                     "params[6] is used (QGroundControl uploads params[6])")
    return info


def _calc_above_terrain(info: ItemAltitude, frame: int, p: list[float], where: str,
                        warns: list[str]) -> ItemAltitude:
    """Mode 3: ``params[6]`` (else ``AMSLAltAboveTerrain``) is the AMSL altitude flown."""
    amsl = info.amsl_above_terrain
    if frame != 0:
        warns.append(f"{where}: AltitudeMode 3 (calculated above terrain) with frame {frame}, "
                     "QGroundControl writes frame 0 (MAV_FRAME_GLOBAL); the frame is used")
    if math.isnan(p[6]):
        if math.isnan(amsl):
            raise MissionError(f"{where}: AltitudeMode 3 (calculated above terrain) has no AMSL altitude "
                               "(params[6] and AMSLAltAboveTerrain are null): its terrain height was never "
                               "computed; open the plan in QGroundControl with terrain data and save it again")
        p[6] = amsl
    elif not (math.isnan(amsl) or abs(amsl - p[6]) <= 0.01):
        warns.append(f"{where}: AMSLAltAboveTerrain {amsl:g} differs from params[6] {p[6]:g}; params[6] is used")
    warns.append(f"{where}: AltitudeMode 3 (calculated above terrain): flown at {p[6]:g} m AMSL, computed by "
                 f"the planner that wrote the file for {info.altitude:g} m above terrain; terrain is not "
                 "queried again here (QGroundControl does on load): check the terrain before flight")
    return ItemAltitude(info.mode, info.altitude, p[6])


def _read_item(raw: Any, seq: int, where: str, warns: list[str]) -> tuple[MissionItem, ItemAltitude | None]:
    if not isinstance(raw, dict):
        raise MissionError(f"{where}: not an object")
    if raw.get("type") not in ("SimpleItem", "missionItem") or (raw.get("type") == "missionItem" and "params" in raw):
        raise MissionError(f"{where}: type {show(raw.get('type'))} is not supported (only SimpleItem; "
                           "convert surveys/structure scans to waypoints in QGroundControl)")
    for key in ("command", "frame"):
        if key not in raw:
            raise MissionError(f"{where}: missing {key!r}")
    item = _v3_item(raw, where)
    params = item["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise MissionError(f"{where}.params: expected 7 values, got {show(params)}")
    p = [json_float(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
    try:
        command, frame = int(raw["command"]), int(raw["frame"])
    except (TypeError, ValueError, OverflowError):
        raise MissionError(f"{where}: command/frame must be integers") from None
    info = _altitude(raw, _TO_FLOAT_FRAME.get(frame, frame), p, where, warns) if frame in _GLOBAL else None
    auto = 1 if raw.get("autoContinue", True) else 0
    return make_item(seq, frame, command, 1 if seq == 0 else 0, auto, p, where), info


def _opt(mission: dict, key: str, kind: type) -> Any:
    v = mission.get(key)
    try:
        return kind(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    except (OverflowError, ValueError):  # beyond float range, or an infinite integer field
        return None


def load_plan(path: str | os.PathLike, *, home_item: bool = False) -> PlanFile:
    """Read a QGroundControl ``.plan`` file: mission items, geofence, rally points.

    Parameters
    ----------
    path : the file
    home_item : bool
        Prepend ``plannedHomePosition`` as item 0 (``NAV_WAYPOINT``, ``MAV_FRAME_GLOBAL_INT``), as
        ArduPilot expects.

    Returns
    -------
    PlanFile
        ``items`` numbered from 0 (item 0 ``current`` = 1); ``warnings``: what is used as written but
        could not be checked (calculated-above-terrain altitudes, ignored old sections), not issued.

    Raises
    ------
    MissionError
        Unreadable file, malformed JSON, not a plan, a ComplexItem, a malformed item, fence or rally
        point (the message names the file and the field, e.g. ``mission.items[2].params``).
    """
    data = _load_json(path)
    mission = data["mission"]
    warns: list[str] = []
    items: list[MissionItem] = []
    altitudes: dict[int, ItemAltitude] = {}
    try:
        home: tuple[float, float, float] | None = _home(mission, path)
    except MissionError:
        if home_item:
            raise
        home = None
    if home is not None and home_item:
        items.append(make_item(0, FRAME_GLOBAL_INT, NAV_WAYPOINT, 1, 1, [0.0, 0.0, 0.0, 0.0, *home],
                               f"{path}: mission.plannedHomePosition"))
    for i, raw in enumerate(mission["items"]):
        item, info = _read_item(raw, len(items), f"{path}: mission.items[{i}]", warns)
        if info is not None:
            altitudes[len(items)] = info
        items.append(item)
    return PlanFile(tuple(items), home, home_item, read_fence(data, path, warns), read_rally(data, path, warns),
                    altitudes, _opt(mission, "firmwareType", int), _opt(mission, "vehicleType", int),
                    _opt(mission, "cruiseSpeed", float), _opt(mission, "hoverSpeed", float),
                    _opt(mission, "globalPlanAltitudeMode", int), tuple(warns))


def read_plan(path: str | os.PathLike, *, home_item: bool = False) -> list[MissionItem]:
    """The mission items of a ``.plan`` file (:func:`load_plan`); its warnings are issued as
    :class:`PlanWarning` warnings. Raises MissionError as :func:`load_plan`."""
    import warnings

    plan = load_plan(path, home_item=home_item)
    for message in plan.warnings:
        warnings.warn(message, PlanWarning, stacklevel=2)
    return list(plan.items)


# ---- writing ---------------------------------------------------------------------------------------
def _altitude_keys(z: float, frame: int, info: ItemAltitude | None) -> dict[str, Any]:
    """``AltitudeMode`` / ``Altitude`` / ``AMSLAltAboveTerrain`` as QGroundControl saves them."""
    mode, alt, amsl = _MODE_OF_FRAME.get(frame, ALT_RELATIVE), z, math.nan
    if info is not None and info.mode == ALT_CALC_ABOVE_TERRAIN and frame == 0 and \
            abs(info.amsl_above_terrain - z) <= 0.01:
        mode, alt, amsl = ALT_CALC_ABOVE_TERRAIN, info.altitude, info.amsl_above_terrain
    elif info is not None and info.mode == ALT_TERRAIN_FRAME and frame == 10 and abs(info.altitude - z) <= 0.01:
        amsl = info.amsl_above_terrain
    return {"AMSLAltAboveTerrain": json_num(amsl), "Altitude": json_num(alt), "AltitudeMode": mode}


def _item_json(it: MissionItem, jump_id: int, info: ItemAltitude | None) -> dict[str, Any]:
    frame = _TO_FLOAT_FRAME.get(it.frame, it.frame)
    positional = it.frame in _GLOBAL
    entry: dict[str, Any] = {
        "autoContinue": bool(it.autocontinue), "command": int(it.command), "doJumpId": jump_id, "frame": int(frame),
        "params": [json_num(it.param1), json_num(it.param2), json_num(it.param3), json_num(it.param4),
                   float(deg(it.x)) if positional else it.x, float(deg(it.y)) if positional else it.y, json_num(it.z)],
        "type": "SimpleItem",
    }
    if positional and is_nav_command(it.command):
        entry.update(_altitude_keys(float(it.z), frame, info))
    return entry


def _global_mode(entries: Sequence[dict]) -> int:
    """The items' common AltitudeMode, Mixed (0) if they differ, Relative (QGroundControl's default) if none.

    Takeoffs do not count when other items do: QGroundControl keeps them relative whatever the plan's
    mode (SimpleMissionItem::_setDefaultsForCommand).
    """
    modes = {e["AltitudeMode"] for e in entries if "AltitudeMode" in e and e["command"] not in (22, 84)} or \
        {e["AltitudeMode"] for e in entries if "AltitudeMode" in e}
    return modes.pop() if len(modes) == 1 else (ALT_MIXED if modes else ALT_RELATIVE)


def write_plan(mission: PlanFile | Mission | Sequence[MissionItem], path: str | os.PathLike, *,
               home: Sequence[float] | None = None, home_item: bool | None = None, firmware: int | None = None,
               geofence: GeoFence | None = None, rally_points: Sequence[RallyPoint] | None = None,
               altitudes: Mapping[int, ItemAltitude] | None = None) -> None:
    """Write a QGroundControl ``.plan`` file.

    Parameters
    ----------
    mission : PlanFile, Mission or sequence of MissionItem
        A PlanFile (from :func:`load_plan`) supplies everything below that is not given.
    path : output file
    home : (lat, lon, alt AMSL), optional
        ``plannedHomePosition``; default ``Mission.home`` (or item 0 if ``home_item``).
    home_item : bool, optional
        Item 0 is home (moved to ``plannedHomePosition``); default ``Mission.home_item`` (False for a list).
    firmware : MAV_AUTOPILOT for ``firmwareType`` (default 3 with a home item, else 12)
    geofence, rally_points : written as the ``geoFence`` / ``rallyPoints`` sections (default empty)
    altitudes : index into the items -> ItemAltitude, optional
        Altitude data read with the items; an item still at the altitude it was read with keeps a
        calculated-above-terrain mode (3). Other items get the mode of their frame (1, 2 or 4).

    Raises
    ------
    MissionError
        The file cannot be written.
    """
    extra: dict[str, Any] = {}
    if isinstance(mission, PlanFile):
        plan = mission
        home = plan.home if home is None else home
        home_item = plan.home_item if home_item is None else home_item
        firmware = plan.firmware_type if firmware is None else firmware
        geofence = plan.geofence if geofence is None else geofence
        rally_points = plan.rally_points if rally_points is None else rally_points
        altitudes = plan.altitudes if altitudes is None else altitudes
        extra = {k: v for k, v in (("cruiseSpeed", plan.cruise_speed), ("hoverSpeed", plan.hover_speed),
                                   ("vehicleType", plan.vehicle_type)) if v is not None}
        mission = list(plan.items)
    items, h, has_home = mission_parts(mission, home, home_item)
    altitudes = altitudes or {}
    start = 1 if has_home else 0
    out = [_item_json(it, i - start + 1, altitudes.get(i)) for i, it in enumerate(items) if i >= start]
    firmware = firmware if firmware is not None else (3 if has_home else 12)
    body: dict[str, Any] = {"cruiseSpeed": 15, "firmwareType": int(firmware),
                            "globalPlanAltitudeMode": _global_mode(out), "hoverSpeed": 5, "items": out,
                            "plannedHomePosition": [h[0], h[1], h[2]], "vehicleType": 2, "version": 2}
    body.update(extra)
    plan_json = {"fileType": "Plan", "geoFence": fence_json(geofence or GeoFence()), "groundStation": "secure-route",
                 "mission": body, "rallyPoints": rally_json(rally_points or ()), "version": 1}
    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(plan_json, f, indent=4, allow_nan=False)
            f.write("\n")
    except (OSError, ValueError) as exc:
        raise MissionError(f"{path}: cannot write: {getattr(exc, 'strerror', None) or exc}") from None
