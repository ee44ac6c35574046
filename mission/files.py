"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` (Mission Planner, MAVProxy).

``.plan`` (QGC "Plan" file, version 1; mission version 2): ``mission.items`` are ``SimpleItem``s
with ``command``, ``frame``, ``params`` [p1..p4, lat/x, lon/y, alt/z] (NaN written as ``null``, as
QGC does), ``autoContinue``, ``doJumpId`` and, for positional items, ``Altitude`` /
``AltitudeMode`` / ``AMSLAltAboveTerrain: null``. Home is not an item there but
``plannedHomePosition`` [lat, lon, alt AMSL]: a mission built with a home item 0 (ArduPilot) has
that item moved to ``plannedHomePosition`` and restored by ``read_plan(..., home_item=True)``.

``QGC WPL 110``: a header line, then one tab-separated line per item: seq, current, frame,
command, param1..4, lat, lon, alt, autocontinue. Line 0 is home (Mission Planner convention); a
mission without a home item gets one written from ``Mission.home``.

Frames are written without the ``_INT`` suffix (6 -> 3, 5 -> 0, 11 -> 10: these files hold
degrees, not degrees * 1e7) and read back as the ``_INT`` frames used by
:func:`mission.items.build_mission`. Lat/lon are written with 7 decimals (exact for ``x``/``y``).
Non-positional (DO) items keep params 5/6 as plain integers.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Sequence

from planner.errors import MissionError

from .items import FRAME_GLOBAL, FRAME_GLOBAL_INT, NAV_WAYPOINT, Mission, MissionItem, is_nav_command

__all__ = ["write_plan", "read_plan", "write_wpl", "read_wpl", "read_plan_home"]

_TO_FLOAT_FRAME = {6: 3, 5: 0, 11: 10}
_TO_INT_FRAME = {3: 6, 0: 5, 10: 11}
_GLOBAL = frozenset({0, 3, 10, 5, 6, 11})
_ALT_MODE = {3: 1, 0: 2, 10: 3}  # QGC AltitudeMode: 1 relative, 2 AMSL, 3 above terrain


def _deg(v: int) -> str:
    """Exact decimal degrees of an int degrees * 1e7 (7 decimals)."""
    sign = "-" if v < 0 else ""
    a = abs(int(v))
    return f"{sign}{a // 10_000_000}.{a % 10_000_000:07d}"


def _parts(mission: Mission | Sequence[MissionItem], home: Sequence[float] | None,
           home_item: bool | None) -> tuple[list[MissionItem], tuple[float, float, float], bool]:
    if isinstance(mission, Mission):
        items = list(mission.items)
        has_home = mission.home_item if home_item is None else home_item
        h = tuple(home) if home is not None else mission.home
    else:
        items = list(mission)
        has_home = bool(home_item)
        if home is not None:
            h = tuple(home)
        elif has_home and items:
            h = (items[0].x / 1e7, items[0].y / 1e7, float(items[0].z))
        else:
            first = next((it for it in items if is_nav_command(it.command) and (it.x or it.y)), None)
            h = (first.x / 1e7, first.y / 1e7, 0.0) if first is not None else (0.0, 0.0, 0.0)
    return items, (float(h[0]), float(h[1]), float(h[2])), has_home


def _json_num(v: float) -> float | None:
    return None if math.isnan(v) else (int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v))


def write_plan(mission: Mission | Sequence[MissionItem], path: str | os.PathLike, *,
               home: Sequence[float] | None = None, home_item: bool | None = None,
               firmware: int | None = None) -> None:
    """Write a QGroundControl ``.plan`` file.

    Parameters
    ----------
    mission : Mission or sequence of MissionItem
    path : output file
    home : (lat, lon, alt AMSL), optional
        ``plannedHomePosition``; default ``Mission.home`` (or item 0 if ``home_item``).
    home_item : bool, optional
        Item 0 is home (moved to ``plannedHomePosition``); default ``Mission.home_item`` (False for
        a plain list).
    firmware : MAV_AUTOPILOT for ``firmwareType`` (default 3 with a home item, else 12)

    Raises
    ------
    MissionError
        The file cannot be written.
    """
    items, h, has_home = _parts(mission, home, home_item)
    body = items[1:] if has_home else items
    out = []
    for i, it in enumerate(body):
        frame = _TO_FLOAT_FRAME.get(it.frame, it.frame)
        positional = it.frame in _GLOBAL
        x = float(_deg(it.x)) if positional else it.x
        y = float(_deg(it.y)) if positional else it.y
        entry: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": i + 1,
            "frame": int(frame),
            "params": [_json_num(it.param1), _json_num(it.param2), _json_num(it.param3), _json_num(it.param4),
                       x, y, _json_num(it.z)],
            "type": "SimpleItem",
        }
        if positional and is_nav_command(it.command):
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": _json_num(it.z),
                          "AltitudeMode": _ALT_MODE.get(frame, 1)})
        out.append(entry)
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "secure-route",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": int(firmware if firmware is not None else (3 if has_home else 12)),
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": out,
            "plannedHomePosition": [h[0], h[1], h[2]],
            "vehicleType": 2,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(plan, f, indent=4, allow_nan=False)
            f.write("\n")
    except OSError as exc:
        raise MissionError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _load_plan(path: str | os.PathLike) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(f"{path}: malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError(f"{path}: fileType: not a QGroundControl plan (expected \"Plan\")")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError(f"{path}: mission.items: missing or not a list")
    return data


def read_plan_home(path: str | os.PathLike) -> tuple[float, float, float]:
    """``plannedHomePosition`` (lat, lon, alt AMSL) of a ``.plan`` file.

    Raises
    ------
    MissionError
    """
    data = _load_plan(path)
    h = data["mission"].get("plannedHomePosition")
    if not isinstance(h, list) or len(h) < 3 or not all(isinstance(v, (int, float)) for v in h[:3]):
        raise MissionError(f"{path}: mission.plannedHomePosition: expected [lat, lon, alt]")
    return float(h[0]), float(h[1]), float(h[2])


def _f(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionError(f"{where}: expected a number or null, got {v!r}")
    return float(v)


def _item(seq: int, frame: int, command: int, current: int, autocontinue: int, p: Sequence[float]) -> MissionItem:
    if frame in _GLOBAL:
        x = int(round(p[4] * 1e7)) if not math.isnan(p[4]) else 0
        y = int(round(p[5] * 1e7)) if not math.isnan(p[5]) else 0
        frame = _TO_INT_FRAME.get(frame, frame)
    else:
        x = int(round(p[4])) if not math.isnan(p[4]) else 0
        y = int(round(p[5])) if not math.isnan(p[5]) else 0
    return MissionItem(seq, frame, command, current, autocontinue, p[0], p[1], p[2], p[3], x, y, p[6])


def read_plan(path: str | os.PathLike, *, home_item: bool = False) -> list[MissionItem]:
    """Read the mission items of a QGroundControl ``.plan`` file.

    Parameters
    ----------
    path : the file
    home_item : bool
        Prepend ``plannedHomePosition`` as item 0 (``NAV_WAYPOINT``, ``MAV_FRAME_GLOBAL_INT``),
        as ArduPilot expects.

    Returns
    -------
    list of MissionItem (seq renumbered from 0; item 0 has ``current`` = 1)

    Raises
    ------
    MissionError
        Unreadable file, malformed JSON, not a plan, a ComplexItem (survey, structure scan), or
        a malformed item (the message names ``mission.items[i]`` and the field).
    """
    data = _load_plan(path)
    items: list[MissionItem] = []
    if home_item:
        lat, lon, alt = read_plan_home(path)
        items.append(_item(0, FRAME_GLOBAL_INT, NAV_WAYPOINT, 1, 1, [0.0, 0.0, 0.0, 0.0, lat, lon, alt]))
    for i, raw in enumerate(data["mission"]["items"]):
        where = f"{path}: mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionError(f"{where}: not an object")
        kind = raw.get("type")
        if kind != "SimpleItem":
            raise MissionError(f"{where}: type {kind!r} is not supported (only SimpleItem; "
                               "convert surveys/structure scans to waypoints in QGroundControl)")
        for key in ("command", "frame", "params"):
            if key not in raw:
                raise MissionError(f"{where}: missing {key!r}")
        params = raw["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise MissionError(f"{where}.params: expected 7 values, got {params!r}")
        p = [_f(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
        try:
            command, frame = int(raw["command"]), int(raw["frame"])
        except (TypeError, ValueError):
            raise MissionError(f"{where}: command/frame must be integers") from None
        seq = len(items)
        items.append(_item(seq, frame, command, 1 if seq == 0 else 0, 1 if raw.get("autoContinue", True) else 0, p))
    return items


def _wpl_num(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if float(v).is_integer():
        return f"{v:.6f}"
    return repr(float(v))


def write_wpl(mission: Mission | Sequence[MissionItem], path: str | os.PathLike, *,
              home: Sequence[float] | None = None, home_item: bool | None = None) -> None:
    """Write a ``QGC WPL 110`` waypoint file (line 0 = home).

    Parameters
    ----------
    mission : Mission or sequence of MissionItem
    path : output file
    home : (lat, lon, alt AMSL), optional
        Written as line 0 when the mission has no home item (default ``Mission.home``).
    home_item : bool, optional
        Item 0 already is home (default ``Mission.home_item``; False for a plain list).

    Raises
    ------
    MissionError
        The file cannot be written.
    """
    items, h, has_home = _parts(mission, home, home_item)
    lines = ["QGC WPL 110"]
    rows: list[tuple] = []
    if not has_home:
        rows.append((FRAME_GLOBAL, NAV_WAYPOINT, 1, 1, (0.0, 0.0, 0.0, 0.0), _deg(int(round(h[0] * 1e7))),
                     _deg(int(round(h[1] * 1e7))), h[2]))
    for it in items:
        positional = it.frame in _GLOBAL
        rows.append((_TO_FLOAT_FRAME.get(it.frame, it.frame), it.command, it.current, it.autocontinue, it.params,
                     _deg(it.x) if positional else str(it.x), _deg(it.y) if positional else str(it.y), it.z))
    for seq, (frame, cmd, cur, auto, p, x, y, z) in enumerate(rows):
        cur = 1 if seq == 0 else 0
        lines.append("\t".join([str(seq), str(cur), str(frame), str(cmd), *(_wpl_num(v) for v in p), x, y,
                                _wpl_num(z), str(int(auto))]))
    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")
    except OSError as exc:
        raise MissionError(f"{path}: cannot write: {exc.strerror or exc}") from None


def read_wpl(path: str | os.PathLike, *, home_item: bool = True) -> list[MissionItem]:
    """Read a ``QGC WPL 110`` file (as written by Mission Planner, MAVProxy, pymavlink's MAVWPLoader).

    Parameters
    ----------
    path : the file
    home_item : bool
        Keep line 0 (home) as item 0 (ArduPilot); False drops it and renumbers (PX4).

    Returns
    -------
    list of MissionItem (``_INT`` frames; item 0 has ``current`` = 1)

    Raises
    ------
    MissionError
        Unreadable file, wrong header, or a malformed line (the message names the line).
    """
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not lines or lines[0].strip() != "QGC WPL 110":
        got = lines[0].strip() if lines else ""
        raise MissionError(f"{path}: line 1: expected header 'QGC WPL 110', got {got!r}")
    items: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cols = line.split()
        if len(cols) != 12:
            raise MissionError(f"{path}: line {n}: expected 12 tab-separated values, got {len(cols)}")
        try:
            _seq, cur, frame, cmd = (int(c) for c in cols[:4])
            p = [float(c) for c in cols[4:11]]
            auto = int(cols[11])
        except ValueError as exc:
            raise MissionError(f"{path}: line {n}: {exc}") from None
        if cmd == 0 and not items:
            cmd = NAV_WAYPOINT  # Mission Planner writes home with command 0 sometimes
        items.append(_item(len(items), frame, cmd, cur, auto, p))
    if not home_item and items:
        items = items[1:]
    from dataclasses import replace

    return [replace(it, seq=i, current=1 if i == 0 else 0) for i, it in enumerate(items)]
