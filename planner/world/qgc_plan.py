"""QGroundControl ``.plan`` files (plan format v1), read strictly, without mission.link.

The planner may not import ``mission`` (the rooms import downwards only), so this is a small,
strict reader of the parts a world needs, following QGC's documented format and its checks:
``fileType`` must be ``"Plan"`` and ``version`` 1; ``mission.version`` 2 with
``plannedHomePosition`` [lat, lon, alt AMSL] and ``SimpleItem`` items (``params[4..6]`` = lat,
lon, alt); ``geoFence.version`` 2 with ``polygons`` [{``polygon`` [[lat, lon], ...],
``inclusion``, ``version`` 1}] and ``circles`` [{``circle`` {``center`` [lat, lon], ``radius``},
``inclusion``, ``version`` 1}]; ``rallyPoints.version`` 2 with ``points`` [[lat, lon, alt]].
Anything else is refused in one line naming the file and the field.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

from ..errors import RoadmapError
from ..roadmap_schema import describe
from .features import read_json

__all__ = ["PlanFile", "read_plan", "NAV_POSITION_COMMANDS"]

#: MAV_CMDs whose params 5-7 are a position: WAYPOINT, LOITER_UNLIM/TURNS/TIME, LAND, TAKEOFF,
#: LOITER_TO_ALT, SPLINE_WAYPOINT
NAV_POSITION_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82})
MAV_FRAME_GLOBAL_RELATIVE_ALT = (3, 6)


@dataclass
class PlanFile:
    """What a world or a waypoint network needs from a ``.plan``."""

    path: str
    home: tuple[float, float, float]                     # lat, lon, alt AMSL
    waypoints: list = field(default_factory=list)        # [(lat, lon, alt, relative, where)]
    polygons: list = field(default_factory=list)         # [(ring [[lat, lon]], inclusion, where)]
    circles: list = field(default_factory=list)          # [(lat, lon, radius, inclusion, where)]
    rally: list = field(default_factory=list)            # [(lat, lon, alt)]


def _obj(value, where: str, path: str) -> dict:
    if type(value) is not dict:
        raise RoadmapError(f"must be an object, got {describe(value)}", path=path, field=where)
    return value


def _list(obj: dict, key: str, where: str, path: str) -> list:
    v = obj.get(key, [])
    if type(v) is not list:
        raise RoadmapError(f"must be an array, got {describe(v)}", path=path,
                           field=f"{where}.{key}")
    return v


def _version(sec: dict, want: int, where: str, path: str) -> None:
    v = sec.get("version")
    if type(v) is not int or v != want:
        raise RoadmapError(f"{describe(v)} is not supported (QGroundControl writes "
                           f"version {want})", path=path,
                           field=f"{where}.version" if where else "version")


def _num(v, where: str, path: str) -> float:
    if type(v) not in (int, float) or not math.isfinite(v):
        raise RoadmapError(f"must be a number, got {describe(v)}", path=path, field=where)
    return float(v)


def _latlon(v, where: str, path: str, n: int = 2) -> tuple:
    if type(v) is not list or len(v) < n:
        raise RoadmapError(f"must be [lat, lon{', alt' if n == 3 else ''}], got {describe(v)}",
                           path=path, field=where)
    lat, lon = _num(v[0], where, path), _num(v[1], where, path)
    if not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise RoadmapError(f"coordinates ({lat:g}, {lon:g}) out of range (lat in [-90, 90], "
                           f"lon in [-180, 180])", path=path, field=where)
    return (lat, lon) + tuple(_num(x, where, path) for x in v[2:n])


def _items(mission: dict, path: str) -> list:
    out = []
    for i, it in enumerate(_list(mission, "items", "mission", path)):
        where = f"mission.items[{i}]"
        it = _obj(it, where, path)
        if it.get("type") == "ComplexItem":
            raise RoadmapError(f"complex item {it.get('complexItemType', '?')!r} is not "
                               f"supported (use simple waypoints)", path=path, field=where)
        if it.get("type") != "SimpleItem":
            raise RoadmapError(f"type {describe(it.get('type'))}: expected \"SimpleItem\"",
                               path=path, field=f"{where}.type")
        cmd = it.get("command")
        params = it.get("params")
        if cmd not in NAV_POSITION_COMMANDS:
            continue
        if type(params) is not list or len(params) != 7:
            raise RoadmapError(f"must be an array of 7 params, got {describe(params)}",
                               path=path, field=f"{where}.params")
        lat, lon, alt = params[4], params[5], params[6]
        if lat in (None, 0) and lon in (None, 0):
            continue                                   # e.g. a TAKEOFF at the current position
        la, lo = _latlon([lat, lon], f"{where}.params", path)
        frame = it.get("frame", 3)
        out.append((la, lo, 0.0 if alt is None else _num(alt, f"{where}.params[6]", path),
                    frame in MAV_FRAME_GLOBAL_RELATIVE_ALT, where))
    return out


def _fence(data: dict, plan: PlanFile, path: str) -> None:
    if "geoFence" not in data:
        return
    sec = _obj(data["geoFence"], "geoFence", path)
    _version(sec, 2, "geoFence", path)
    for i, p in enumerate(_list(sec, "polygons", "geoFence", path)):
        where = f"geoFence.polygons[{i}]"
        p = _obj(p, where, path)
        _version(p, 1, where, path)
        inc = p.get("inclusion", True)
        if type(inc) is not bool:
            raise RoadmapError(f"must be true or false, got {describe(inc)}", path=path,
                               field=f"{where}.inclusion")
        ring = [list(_latlon(v, f"{where}.polygon[{k}]", path))
                for k, v in enumerate(_list(p, "polygon", where, path))]
        plan.polygons.append((ring, inc, where))
    for i, c in enumerate(_list(sec, "circles", "geoFence", path)):
        where = f"geoFence.circles[{i}]"
        c = _obj(c, where, path)
        _version(c, 1, where, path)
        inc = c.get("inclusion", True)
        if type(inc) is not bool:
            raise RoadmapError(f"must be true or false, got {describe(inc)}", path=path,
                               field=f"{where}.inclusion")
        circle = _obj(c.get("circle"), f"{where}.circle", path)
        lat, lon = _latlon(circle.get("center"), f"{where}.circle.center", path)
        radius = _num(circle.get("radius"), f"{where}.circle.radius", path)
        if not radius > 0:
            raise RoadmapError(f"must be a positive radius in metres, got {radius:g}",
                               path=path, field=f"{where}.circle.radius")
        plan.circles.append((lat, lon, radius, inc, where))


def read_plan(path: str | os.PathLike) -> PlanFile:
    """Read a QGroundControl ``.plan`` (see the module docstring for what is checked).

    Raises
    ------
    RoadmapError
        Another file type or version, a malformed section, coordinates out of range.
    """
    name = os.fspath(path)
    data = read_json(name)
    if type(data) is not dict or data.get("fileType") != "Plan":
        got = data.get("fileType") if type(data) is dict else None
        raise RoadmapError(f"not a QGroundControl plan: fileType {describe(got)} (expected "
                           f"\"Plan\")", path=name, field="fileType")
    _version(data, 1, "", name)
    mission = _obj(data.get("mission"), "mission", name)
    _version(mission, 2, "mission", name)
    home = _latlon(mission.get("plannedHomePosition"), "mission.plannedHomePosition", name, 3)
    plan = PlanFile(name, home, _items(mission, name))
    _fence(data, plan, name)
    if "rallyPoints" in data:
        sec = _obj(data["rallyPoints"], "rallyPoints", name)
        _version(sec, 2, "rallyPoints", name)
        plan.rally = [_latlon(p, f"rallyPoints.points[{i}]", name, 3)
                      for i, p in enumerate(_list(sec, "points", "rallyPoints", name))]
    return plan
