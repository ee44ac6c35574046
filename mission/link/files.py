"""Mission files: QGroundControl ``.plan`` and ``QGC WPL 110`` (Mission Planner, MAVProxy).

The ``.plan`` reader/writer is :mod:`mission.link.plan_file` (:func:`load_plan`, :func:`read_plan`,
:func:`write_plan`, :func:`read_plan_home`, :class:`PlanFile`, :func:`fence_items`, :func:`rally_items`, ...
are re-exported here). This module holds what both formats share, the data model and JSON of the
``.plan`` ``geoFence`` / ``rallyPoints`` sections, and the WPL format.

``QGC WPL 110``: a header line, then one tab-separated line per item: seq, current, frame,
command, param1..4, lat, lon, alt, autocontinue. Line 0 is home (Mission Planner convention); a
mission without a home item gets one written from ``Mission.home``.

Frames are written without the ``_INT`` suffix (6 -> 3, 5 -> 0, 11 -> 10: these files hold
degrees, not degrees * 1e7) and read back as the ``_INT`` frames used by
:func:`mission.link.items.build_mission`. Lat/lon are written with 7 decimals (exact for ``x``/``y``).
Non-positional (DO) items keep params 5/6 as plain integers.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Sequence

from planner.errors import MissionError
from planner.roadmap_schema import fmt as show

from mission.link.items import FRAME_GLOBAL, NAV_WAYPOINT, Mission, MissionItem, is_nav_command

__all__ = [
    "write_plan", "read_plan", "load_plan", "read_plan_home", "write_wpl", "read_wpl", "PlanFile", "PlanWarning",
    "ItemAltitude", "GeoFence", "FencePolygon", "FenceCircle", "RallyPoint", "fence_items", "rally_items",
]

_PLAN_API = frozenset({"write_plan", "read_plan", "load_plan", "read_plan_home", "PlanFile", "PlanWarning",
                       "ItemAltitude", "fence_items", "rally_items"})
_TO_FLOAT_FRAME = {6: 3, 5: 0, 11: 10}
_TO_INT_FRAME = {3: 6, 0: 5, 10: 11}
_GLOBAL = frozenset({0, 3, 10, 5, 6, 11})
_ARDUPILOT, _PX4 = 3, 12


def __getattr__(name: str) -> Any:
    """The ``.plan`` API of :mod:`mission.link.plan_file`, imported on first use (it imports this module)."""
    if name in _PLAN_API:
        import mission.link.plan_file as plan_file

        return getattr(plan_file, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---- shared by both formats --------------------------------------------------------------------
def deg(v: int) -> str:
    """Exact decimal degrees of an int degrees * 1e7 (7 decimals)."""
    sign = "-" if v < 0 else ""
    a = abs(int(v))
    return f"{sign}{a // 10_000_000}.{a % 10_000_000:07d}"


def mission_parts(mission: Mission | Sequence[MissionItem], home: Sequence[float] | None,
                  home_item: bool | None) -> tuple[list[MissionItem], tuple[float, float, float], bool]:
    """(items, home (lat, lon, alt AMSL), item 0 is home) of a Mission or a list of items."""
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


_UINT = {"frame": 0xFF, "command": 0xFFFF, "current": 0xFF, "autocontinue": 0xFF}
"""MISSION_ITEM_INT field widths (uint8 / uint16): a file value beyond them cannot be sent."""
_INT32 = 2**31 - 1


def _wire_xy(v: float, scale: float, name: str, where: str) -> int:
    """``v * scale`` rounded as MISSION_ITEM_INT's int32 ``x``/``y`` (NaN: 0, unset)."""
    if math.isnan(v):
        return 0
    w = v * scale
    if not abs(w) <= _INT32:
        unit = " degrees (x 1e7)" if scale != 1 else ""
        raise MissionError(f"{where}: {name} {show(v)}{unit} does not fit MISSION_ITEM_INT (int32)")
    return int(round(w))


def make_item(seq: int, frame: int, command: int, current: int, autocontinue: int, p: Sequence[float],
              where: str = "mission item") -> MissionItem:
    """A MissionItem from file values (degrees in global frames, which become their ``_INT`` twins).

    Raises MissionError naming ``where`` for a value MISSION_ITEM_INT cannot carry (infinite or
    out-of-range coordinates, frame/command/current/autocontinue beyond their unsigned widths).
    """
    for name, v in (("frame", frame), ("command", command), ("current", current),
                    ("autocontinue", autocontinue)):
        if not 0 <= v <= _UINT[name]:
            raise MissionError(f"{where}: {name} {show(v)} outside 0..{_UINT[name]}")
    scale = 1e7 if frame in _GLOBAL else 1.0
    x = _wire_xy(p[4], scale, "x (param5)", where)
    y = _wire_xy(p[5], scale, "y (param6)", where)
    if frame in _GLOBAL:
        frame = _TO_INT_FRAME.get(frame, frame)
    return MissionItem(seq, frame, command, current, autocontinue, p[0], p[1], p[2], p[3], x, y, p[6])


def json_num(v: float) -> float | None:
    """A float for JSON: NaN as null (as QGroundControl writes it), integral values as int."""
    return None if math.isnan(v) else (int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v))


def json_float(v: Any, where: str) -> float:
    """A JSON number or null (NaN); anything else is a MissionError naming ``where``."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionError(f"{where}: expected a number or null, got {show(v)}")
    try:
        return float(v)
    except OverflowError:  # an integer beyond float range
        raise MissionError(f"{where}: number too large: {show(v)}") from None


def _num(v: Any, where: str) -> float:
    x = json_float(v, where)
    if not math.isfinite(x):
        raise MissionError(f"{where}: expected a number, got {show(v)}")
    return x


def _coords(v: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise MissionError(f"{where}: expected {'[lat, lon]' if n == 2 else '[lat, lon, alt]'}, got {show(v)}")
    return tuple(_num(c, f"{where}[{k}]") for k, c in enumerate(v))


def _key(obj: dict, key: str, kind: type | tuple, where: str) -> Any:
    if key not in obj:
        raise MissionError(f"{where}: missing {key!r}")
    if not isinstance(obj[key], kind) or (kind is not bool and isinstance(obj[key], bool)):
        wanted = "true/false" if kind is bool else "a " + getattr(kind, "__name__", "number")
        raise MissionError(f"{where}.{key}: expected {wanted}, got {show(obj[key])}")
    return obj[key]


# ---- .plan geofence and rally points (QGroundControl GeoFenceController / RallyPointController) --
@dataclass(frozen=True)
class FencePolygon:
    """A geofence polygon: ``vertices`` (lat, lon) in degrees; inclusion (stay inside) or exclusion."""

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool = True


@dataclass(frozen=True)
class FenceCircle:
    """A geofence circle: ``center`` (lat, lon) in degrees, ``radius`` in metres."""

    center: tuple[float, float]
    radius: float
    inclusion: bool = True


@dataclass(frozen=True)
class GeoFence:
    """The ``geoFence`` section; ``breach_return`` is (lat, lon, alt relative to home) or None."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    breach_return: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class RallyPoint:
    """A rally point; ``alt`` is relative to home (QGroundControl sends MAV_FRAME_GLOBAL_RELATIVE_ALT)."""

    lat: float
    lon: float
    alt: float


def _read_polygon(raw: Any, where: str, warns: list[str]) -> FencePolygon:
    """QGCFencePolygon::loadFromJson: ``version`` 1, ``inclusion``, ``polygon`` [[lat, lon], ...]."""
    if not isinstance(raw, dict):
        raise MissionError(f"{where}: not an object")
    if _key(raw, "version", (int, float), where) != 1:
        raise MissionError(f"{where}.version: {show(raw['version'])} is not supported (QGroundControl reads version 1)")
    inclusion = _key(raw, "inclusion", bool, where)
    vertices = _key(raw, "polygon", list, where)
    poly = FencePolygon(tuple(_coords(v, 2, f"{where}.polygon[{k}]") for k, v in enumerate(vertices)), inclusion)
    if len(poly.vertices) < 3:
        warns.append(f"{where}.polygon: {len(poly.vertices)} vertices, a fence polygon needs at least 3")
    return poly  # type: ignore[return-value]


def _read_circle(raw: Any, where: str) -> FenceCircle:
    """QGCFenceCircle / QGCMapCircle::loadFromJson: ``circle`` {``center`` [lat, lon], ``radius``}, ``inclusion``."""
    if not isinstance(raw, dict):
        raise MissionError(f"{where}: not an object")
    circle = _key(raw, "circle", dict, where)
    center = _coords(_key(circle, "center", list, f"{where}.circle"), 2, f"{where}.circle.center")
    radius = _num(_key(circle, "radius", (int, float), f"{where}.circle"), f"{where}.circle.radius")
    return FenceCircle((center[0], center[1]), radius, _key(raw, "inclusion", bool, where))


def _section(data: dict, name: str, path: Any, warns: list[str]) -> dict | None:
    """The section, or None if absent or old (QGroundControl ignores version 1, and an unversioned geoFence)."""
    sec = data.get(name)
    if sec is None:
        return None
    if not isinstance(sec, dict):
        raise MissionError(f"{path}: {name}: not an object")
    version = sec.get("version")
    if version == 1 or (version is None and name == "geoFence"):
        if any(sec[k] for k in sec if k != "version"):
            warns.append(f"{path}: {name}: version {version} is not read (QGroundControl ignores it too)")
        return None
    if _key(sec, "version", (int, float), f"{path}: {name}") != 2:
        raise MissionError(f"{path}: {name}.version: {show(version)} is not supported (QGroundControl reads version 2)")
    return sec


def read_fence(data: dict, path: Any, warns: list[str]) -> GeoFence:
    """The ``geoFence`` section of a parsed plan (GeoFenceController::load); warnings are appended."""
    sec = _section(data, "geoFence", path, warns)
    if sec is None:
        return GeoFence()
    where = f"{path}: geoFence"
    polygons = tuple(_read_polygon(v, f"{where}.polygons[{k}]", warns)
                     for k, v in enumerate(_key(sec, "polygons", list, where)))
    circles = tuple(_read_circle(v, f"{where}.circles[{k}]") for k, v in enumerate(_key(sec, "circles", list, where)))
    br = _coords(sec["breachReturn"], 3, f"{where}.breachReturn") if "breachReturn" in sec else None
    return GeoFence(polygons, circles, br)  # type: ignore[arg-type]


def read_rally(data: dict, path: Any, warns: list[str]) -> tuple[RallyPoint, ...]:
    """The ``rallyPoints`` section (RallyPointController::load: ``points`` [[lat, lon, alt], ...])."""
    sec = _section(data, "rallyPoints", path, warns)
    if sec is None:
        return ()
    where = f"{path}: rallyPoints"
    points = _key(sec, "points", list, where)
    return tuple(RallyPoint(*_coords(v, 3, f"{where}.points[{k}]")) for k, v in enumerate(points))


def fence_json(fence: GeoFence) -> dict[str, Any]:
    """The ``geoFence`` section as QGroundControl saves it (polygons and circles version 1, section version 2)."""
    out: dict[str, Any] = {
        "circles": [{"circle": {"center": list(c.center), "radius": c.radius}, "inclusion": c.inclusion, "version": 1}
                    for c in fence.circles],
        "polygons": [{"inclusion": p.inclusion, "polygon": [list(v) for v in p.vertices], "version": 1}
                     for p in fence.polygons],
        "version": 2,
    }
    if fence.breach_return is not None:
        out["breachReturn"] = list(fence.breach_return)
    return out


def rally_json(points: Sequence[RallyPoint]) -> dict[str, Any]:
    """The ``rallyPoints`` section as QGroundControl saves it (version 2)."""
    return {"points": [[r.lat, r.lon, r.alt] for r in points], "version": 2}


# ---- QGC WPL 110 ---------------------------------------------------------------------------------
def _wpl_num(v: float) -> str:
    if float(v).is_integer():
        return f"{v:.6f}"
    return repr(float(v))


def wpl_param(v: float, nav: bool, ardupilot: bool) -> str:
    """One param of a WPL line; a NaN is written as Mission Planner and the autopilot understand it.

    Mission Planner (ArduPilot/MissionPlanner ``GCSViews/FlightPlanner.cs``, ``readQGC110wpfile``)
    reads every column with ``double.Parse(s, new CultureInfo("en-US"))``, whose NaN symbol is
    ``NaN`` (matched case-sensitively by the .NET Framework it runs on): the ``nan`` Python writes is
    a FormatException there ("Line invalid", the line is dropped). Its ``savewaypoints`` writes the
    grid cells with ``ToString("0.000000")``: ``0.000000`` for params it has no value for (its home
    line, and cells shown as "?" are set to "0"), ``NaN`` for a NaN it downloaded.

    ArduPilot (``libraries/AP_Mission/AP_Mission.cpp``) refuses NaN (``sanity_check_params``,
    MAV_MISSION_INVALID_PARAMn) except in param4 of NAV_WAYPOINT / NAV_LAND / NAV_TAKEOFF / VTOL
    takeoff/land; ``mavlink_int_to_mission_cmd`` ignores the NAV params our missions leave NaN (yaw of
    WAYPOINT, TAKEOFF, LOITER_UNLIM) or only tests them with comparisons false for NaN and 0 alike
    (LAND ``is_negative(param4)``, LOITER ``param4 > 0``), and ``mission_cmd_to_mavlink_int`` reads
    them back as 0. So in an ArduPilot mission NaN in param1..4 of a NAV command is written as 0,
    the value with the same meaning that Mission Planner writes. Elsewhere NaN has a meaning no number
    has (DO_SET_ACTUATOR "leave unchanged", PX4's "keep heading") and is written as ``NaN``.
    """
    if not math.isnan(v):
        return _wpl_num(v)
    return _wpl_num(0.0) if nav and ardupilot else "NaN"


def write_wpl(mission: Mission | Sequence[MissionItem], path: str | os.PathLike, *,
              home: Sequence[float] | None = None, home_item: bool | None = None,
              autopilot: int | None = None) -> None:
    """Write a ``QGC WPL 110`` waypoint file (line 0 = home); no line holds ``nan`` (see :func:`wpl_param`).

    Parameters
    ----------
    mission : Mission or sequence of MissionItem
    path : output file
    home : (lat, lon, alt AMSL), optional
        Written as line 0 when the mission has no home item (default ``Mission.home``).
    home_item : bool, optional
        Item 0 already is home (default ``Mission.home_item``; False for a plain list).
    autopilot : MAV_AUTOPILOT, optional
        The autopilot the file is for: 3 (ArduPilot) writes NaN NAV params as 0. Default 3 if item 0
        is home (the ArduPilot convention), else 12 (PX4).

    Raises
    ------
    MissionError
        The file cannot be written.
    """
    items, h, has_home = mission_parts(mission, home, home_item)
    ardupilot = int(autopilot if autopilot is not None else (_ARDUPILOT if has_home else _PX4)) == _ARDUPILOT
    lines = ["QGC WPL 110"]
    rows: list[tuple] = []
    if not has_home:
        rows.append((FRAME_GLOBAL, NAV_WAYPOINT, 1, (0.0, 0.0, 0.0, 0.0), deg(int(round(h[0] * 1e7))),
                     deg(int(round(h[1] * 1e7))), h[2]))
    for it in items:
        positional = it.frame in _GLOBAL
        rows.append((_TO_FLOAT_FRAME.get(it.frame, it.frame), it.command, it.autocontinue, it.params,
                     deg(it.x) if positional else str(it.x), deg(it.y) if positional else str(it.y), it.z))
    for seq, (frame, cmd, auto, p, x, y, z) in enumerate(rows):
        nav = is_nav_command(cmd)
        lines.append("\t".join([str(seq), "1" if seq == 0 else "0", str(frame), str(cmd),
                                *(wpl_param(v, nav, ardupilot) for v in p), x, y,
                                "NaN" if math.isnan(z) else _wpl_num(z), str(int(auto))]))
    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")
    except OSError as exc:
        raise MissionError(f"{path}: cannot write: {exc.strerror or exc}") from None


def read_wpl(path: str | os.PathLike, *, home_item: bool = True) -> list[MissionItem]:
    """Read a ``QGC WPL 110`` file (as written by Mission Planner, MAVProxy, pymavlink's MAVWPLoader).

    ``nan`` and ``NaN`` both read as NaN.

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
    except UnicodeDecodeError as exc:
        raise MissionError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise MissionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not lines or lines[0].strip() != "QGC WPL 110":
        got = lines[0].strip() if lines else ""
        raise MissionError(f"{path}: line 1: expected header 'QGC WPL 110', got {show(got)}")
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
        items.append(make_item(len(items), frame, cmd, cur, auto, p, f"{path}: line {n}"))
    if not home_item and items:
        items = items[1:]
    from dataclasses import replace

    return [replace(it, seq=i, current=1 if i == 0 else 0) for i, it in enumerate(items)]
