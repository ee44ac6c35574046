"""The roadmap's ``world`` key: area, no-fly zones, threats and rally points, validated.

Shape (WGS84 degrees; see ``/work/shared/world-contract.md``)::

    "world": {"area": [[lat, lon], ...] | null,
              "no_fly": [{"name": .., "polygon": [[lat, lon], ...]},
                         {"name": .., "circle": {"lat": .., "lon": .., "radius_m": ..}}],
              "threats": [{"name": .., "lat": .., "lon": .., "radius_m": .., "strength": ..,
                           "stage_cost": [[..]]}],            # stage_cost optional
              "rally": [{"lat": .., "lon": .., "alt": ..}]}   # alt: metres above the origin

:func:`parse_world` returns exactly that shape, normalised: rings open (last vertex != first),
counter-clockwise on the map (x = lon, y = lat), at least 3 vertices and valid (shapely: no
self-intersection); every no-fly zone and threat named (``no-fly-1``, ``threat-1``... where the
file gave none); ``no_fly``/``threats``/``rally`` always present; ``area`` present or None.
"""

from __future__ import annotations

import re

import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from ..errors import RoadmapError
from ..roadmap_schema import check_keys, describe, number, parse_stage_cost

__all__ = ["parse_world", "WORLD_KEYS", "normal_ring"]

WORLD_KEYS = ("area", "no_fly", "threats", "rally")
_NO_FLY_KEYS = ("name", "polygon", "circle")
_CIRCLE_KEYS = ("lat", "lon", "radius_m")
_THREAT_KEYS = ("name", "lat", "lon", "radius_m", "strength", "stage_cost")
_RALLY_KEYS = ("lat", "lon", "alt")


def _latlon(lat, lon, field: str, path: str | None, *, keyed: bool = True) -> tuple[float, float]:
    la = number(lat, f"{field}.lat" if keyed else field, path)
    lo = number(lon, f"{field}.lon" if keyed else field, path)
    if not -90.0 <= la <= 90.0:
        raise RoadmapError(f"latitude {la:g} outside [-90, 90]", path=path, field=field)
    if not -180.0 <= lo <= 180.0:
        raise RoadmapError(f"longitude {lo:g} outside [-180, 180]", path=path, field=field)
    return la, lo


def normal_ring(points, field: str, path: str | None) -> list[list[float]]:
    """A polygon ring ``[[lat, lon], ...]`` checked and normalised: open, CCW, >= 3, valid.

    Raises
    ------
    RoadmapError
        Not a list of [lat, lon] pairs, coordinates out of range, fewer than 3 distinct
        vertices, or a self-intersecting ring (named by shapely's reason and location).
    """
    if type(points) is not list:
        raise RoadmapError(f"must be an array of [lat, lon] vertices, got {describe(points)}",
                           path=path, field=field)
    ring = []
    for i, v in enumerate(points):
        if type(v) is not list or len(v) < 2:
            raise RoadmapError(f"vertex {i} must be [lat, lon], got {describe(v)}", path=path,
                               field=field)
        ring.append(_latlon(v[0], v[1], f"{field}[{i}]", path, keyed=False))
    if len(ring) > 1 and ring[0] == ring[-1]:
        ring.pop()
    if len(ring) < 3:
        raise RoadmapError(f"a polygon needs at least 3 distinct vertices, got {len(ring)}",
                           path=path, field=field)
    poly = Polygon([(lo, la) for la, lo in ring])
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        m = re.fullmatch(r"(.*?)\[(\S+) (\S+)\]", reason)
        if m:
            reason = f"{m.group(1).lower()} at lat {float(m.group(3)):.7f}, lon {float(m.group(2)):.7f}"
        raise RoadmapError(f"invalid polygon: {reason}", path=path, field=field)
    poly = orient(poly, 1.0)
    return [[la, lo] for lo, la in list(poly.exterior.coords)[:-1]]


def _records(value, field: str, path: str | None) -> list:
    if type(value) is not list:
        raise RoadmapError(f"must be an array of objects, got {describe(value)}", path=path,
                           field=field)
    for i, r in enumerate(value):
        if type(r) is not dict:
            raise RoadmapError(f"must be an object, got {describe(r)}", path=path,
                               field=f"{field}[{i}]")
    return value


def _name(rec: dict, default: str, field: str, path: str | None) -> str:
    name = rec.get("name", default)
    if type(name) is not str or not name:
        raise RoadmapError(f"must be a non-empty string, got {describe(name)}", path=path,
                           field=f"{field}.name")
    return name


def _radius(value, field: str, path: str | None) -> float:
    r = number(value, field, path)
    if not r > 0:
        raise RoadmapError(f"must be a positive radius in metres, got {r:g}", path=path,
                           field=field)
    return r


def _no_fly(rec: dict, i: int, path: str | None) -> dict:
    field = f"world.no_fly[{i}]"
    check_keys(rec, _NO_FLY_KEYS, field, path)
    name = _name(rec, f"no-fly-{i + 1}", field, path)
    if ("polygon" in rec) == ("circle" in rec):
        raise RoadmapError("needs exactly one of 'polygon' or 'circle'", path=path, field=field)
    if "polygon" in rec:
        return {"name": name, "polygon": normal_ring(rec["polygon"], f"{field}.polygon", path)}
    c = rec["circle"]
    if type(c) is not dict:
        raise RoadmapError(f"must be an object {{lat, lon, radius_m}}, got {describe(c)}",
                           path=path, field=f"{field}.circle")
    check_keys(c, _CIRCLE_KEYS, f"{field}.circle", path)
    for k in _CIRCLE_KEYS:
        if k not in c:
            raise RoadmapError("missing", path=path, field=f"{field}.circle.{k}")
    la, lo = _latlon(c["lat"], c["lon"], f"{field}.circle", path)
    return {"name": name, "circle": {"lat": la, "lon": lo,
                                     "radius_m": _radius(c["radius_m"], f"{field}.circle.radius_m",
                                                         path)}}


def _threat(rec: dict, i: int, path: str | None) -> dict:
    field = f"world.threats[{i}]"
    check_keys(rec, _THREAT_KEYS, field, path)
    for k in ("lat", "lon", "radius_m"):
        if k not in rec:
            raise RoadmapError("missing", path=path, field=f"{field}.{k}")
    out = {"name": _name(rec, f"threat-{i + 1}", field, path)}
    out["lat"], out["lon"] = _latlon(rec["lat"], rec["lon"], field, path)
    out["radius_m"] = _radius(rec["radius_m"], f"{field}.radius_m", path)
    strength = number(rec.get("strength", 1.0), f"{field}.strength", path)
    if strength < 0:
        raise RoadmapError(f"must be >= 0, got {strength:g}", path=path, field=f"{field}.strength")
    out["strength"] = strength
    if "stage_cost" in rec:
        arr = parse_stage_cost(rec["stage_cost"], f"{field}.stage_cost", path)
        if arr.ndim != 2:
            raise RoadmapError("must be one m x n matrix (not a list of them)", path=path,
                               field=f"{field}.stage_cost")
        out["stage_cost"] = arr.tolist()
    return out


def _rally(rec: dict, i: int, path: str | None, altitude: float | None) -> dict:
    field = f"world.rally[{i}]"
    check_keys(rec, _RALLY_KEYS, field, path)
    for k in ("lat", "lon"):
        if k not in rec:
            raise RoadmapError("missing", path=path, field=f"{field}.{k}")
    la, lo = _latlon(rec["lat"], rec["lon"], field, path)
    if "alt" not in rec and altitude is None:
        raise RoadmapError("missing", path=path, field=f"{field}.alt")
    alt = number(rec.get("alt", altitude), f"{field}.alt", path)
    return {"lat": la, "lon": lo, "alt": alt}


def _names_unique(items: list, field: str, path: str | None) -> None:
    seen: dict = {}
    for i, it in enumerate(items):
        if it["name"] in seen:
            raise RoadmapError(f"duplicate name {it['name']!r} (also {field}[{seen[it['name']]}])",
                               path=path, field=f"{field}[{i}].name")
        seen[it["name"]] = i


def parse_world(value, path: str | None = None, *, altitude: float | None = None) -> dict:
    """Validate and normalise a roadmap's ``world`` value (the world contract).

    Parameters
    ----------
    value : dict
        The JSON value of the ``world`` key.
    path : str, optional
        File name for error messages.
    altitude : float, optional
        Default rally-point altitude (metres above the origin) where a point has no ``alt``.

    Returns
    -------
    dict
        ``{"area": ring | None, "no_fly": [...], "threats": [...], "rally": [...]}``.

    Raises
    ------
    RoadmapError
        One line naming the file, the field (``world.no_fly[2].polygon``) and the problem.
    """
    if type(value) is not dict:
        raise RoadmapError(f"must be an object, got {describe(value)}", path=path, field="world")
    check_keys(value, WORLD_KEYS, "world", path)
    area = value.get("area")
    out = {"area": None if area is None else normal_ring(area, "world.area", path)}
    out["no_fly"] = [_no_fly(r, i, path) for i, r in
                     enumerate(_records(value.get("no_fly", []), "world.no_fly", path))]
    out["threats"] = [_threat(r, i, path) for i, r in
                      enumerate(_records(value.get("threats", []), "world.threats", path))]
    out["rally"] = [_rally(r, i, path, altitude) for i, r in
                    enumerate(_records(value.get("rally", []), "world.rally", path))]
    _names_unique(out["no_fly"], "world.no_fly", path)
    _names_unique(out["threats"], "world.threats", path)
    return out
