"""Map features as every reader delivers them, and the GeoJSON reader (RFC 7946).

A :class:`Feature` is one drawn object: a ``point``, ``polygon`` or ``line`` with WGS84
coordinates ``(lat, lon, alt)`` (alt as the file gave it, or None), a *role* (``area``,
``no-fly``, ``start``, ``goal``, ``threat``, ``rally``, ``node``; None when the file gave none)
and its properties. ``label`` names it in error messages: ``features[3] ('NFZ-1')``.

GeoJSON: a ``FeatureCollection`` (or one ``Feature``) of ``Point``, ``Polygon``,
``MultiPolygon``, ``LineString`` and ``MultiLineString`` geometries with the role in
``properties.role``; positions are ``[lon, lat(, alt)]`` and polygon rings closed (RFC 7946
3.1.6). The collection's own ``properties`` (a foreign member) may carry the roadmap settings
(``name``, ``origin``, ``altitude``, ``exposure``...; see :mod:`planner.world.areas`).
"""

from __future__ import annotations

import difflib
import json
import os
from dataclasses import dataclass, field

from ..errors import RoadmapError
from ..roadmap_schema import describe

__all__ = ["Feature", "ROLES", "role_of", "read_json", "read_geojson", "label"]

ROLES = ("area", "no-fly", "start", "goal", "threat", "rally", "node")
_ALIASES = {"nofly": "no-fly", "no_fly": "no-fly", "nfz": "no-fly", "exclusion": "no-fly",
            "keep-out": "no-fly", "home": "start", "takeoff": "start", "target": "goal",
            "destination": "goal", "jammer": "threat", "spoofer": "threat", "radar": "threat",
            "inclusion": "area", "boundary": "area", "waypoint": "node"}


@dataclass
class Feature:
    """One drawn object (see the module docstring)."""

    label: str
    kind: str                      # "point" | "polygon" | "line"
    coords: list                   # point: [(lat, lon, alt)]; polygon: exterior; line: vertices
    role: str | None = None
    name: str | None = None
    props: dict = field(default_factory=dict)
    holes: list = field(default_factory=list)
    closed: bool = True            # the file's ring was closed (first == last position)


def label(kind: str, index: int, name) -> str:
    """``features[3] ('NFZ-1')``: how an error names a feature."""
    return f"{kind}[{index}]" + (f" ({name!r})" if name else "")


def role_of(text, where: str, path: str | None, *, strict: bool = True) -> str | None:
    """The canonical role of ``text`` (aliases such as ``nfz``, ``home``, ``jammer`` accepted).

    With ``strict`` an unknown role is a RoadmapError (with a suggestion); otherwise None.
    """
    if text is None:
        return None
    key = str(text).strip().lower().replace(" ", "-")
    if key in ROLES:
        return key
    if key in _ALIASES:
        return _ALIASES[key]
    if not strict:
        return None
    hint = difflib.get_close_matches(key, ROLES + tuple(_ALIASES), n=1, cutoff=0.6)
    tip = f" (did you mean {hint[0]!r}?)" if hint else f"; one of {', '.join(ROLES)}"
    raise RoadmapError(f"unknown role {text!r}{tip}", path=path, field=f"{where}: role")


def read_json(path: str) -> object:
    """Parse a JSON file; RoadmapError naming the file on any read or syntax problem."""
    from ..roadmap_io import read_bytes

    raw = read_bytes(path)
    try:
        return json.loads(raw)
    except json.JSONDecodeError as err:
        raise RoadmapError(f"malformed JSON at line {err.lineno} column {err.colno}: {err.msg}",
                           path=path) from None
    except (UnicodeDecodeError, RecursionError) as err:
        raise RoadmapError(f"not a JSON text ({type(err).__name__})", path=path) from None


def _position(p, where: str, path: str | None) -> tuple:
    if type(p) is not list or not 2 <= len(p) <= 3 or \
            not all(type(v) in (int, float) for v in p):
        raise RoadmapError(f"a position must be [lon, lat] or [lon, lat, alt] numbers, got "
                           f"{describe(p)}", path=path, field=f"{where}: coordinates")
    lon, lat = float(p[0]), float(p[1])
    if not -90.0 <= lat <= 90.0:
        raise RoadmapError(f"latitude {lat:g} outside [-90, 90] (GeoJSON positions are "
                           f"[lon, lat])", path=path, field=f"{where}: coordinates")
    if not -180.0 <= lon <= 180.0:
        raise RoadmapError(f"longitude {lon:g} outside [-180, 180]", path=path,
                           field=f"{where}: coordinates")
    return (lat, lon, float(p[2]) if len(p) == 3 else None)


def _positions(ps, where: str, path: str | None) -> list:
    if type(ps) is not list:
        raise RoadmapError(f"must be an array of positions, got {describe(ps)}", path=path,
                           field=f"{where}: coordinates")
    return [_position(p, where, path) for p in ps]


def _rings(rings, where: str, path: str | None) -> tuple[list, list, bool]:
    if type(rings) is not list or not rings:
        raise RoadmapError("a Polygon needs at least its exterior ring", path=path,
                           field=f"{where}: coordinates")
    out = [_positions(r, where, path) for r in rings]
    closed = all(len(r) >= 2 and r[0][:2] == r[-1][:2] for r in out)
    return out[0], out[1:], closed


def _geojson_feature(raw, i: int, path: str | None) -> list[Feature]:
    where = f"features[{i}]"
    if type(raw) is not dict or raw.get("type") != "Feature":
        raise RoadmapError(f"must be a GeoJSON Feature object, got {describe(raw)}", path=path,
                           field=where)
    props = raw.get("properties") or {}
    if type(props) is not dict:
        raise RoadmapError(f"properties must be an object, got {describe(props)}", path=path,
                           field=where)
    if "id" in raw and "id" not in props:             # RFC 7946 3.2: the Feature's own id
        props = {**props, "id": raw["id"]}
    name = props.get("name")
    name = None if name is None else str(name)
    where = label("features", i, name)
    geom = raw.get("geometry")
    if type(geom) is not dict:
        raise RoadmapError("has no geometry", path=path, field=where)
    role = role_of(props.get("role"), where, path)
    gtype, coords = geom.get("type"), geom.get("coordinates")

    def make(kind, cs, holes=(), closed=True, part=None):
        lab = where if part is None else f"{where} part {part}"
        return Feature(lab, kind, cs, role, name, props, list(holes), closed)

    if gtype == "Point":
        return [make("point", [_position(coords, where, path)])]
    if gtype == "LineString":
        return [make("line", _positions(coords, where, path))]
    if gtype == "MultiLineString" and type(coords) is list:
        return [make("line", _positions(c, where, path), part=k) for k, c in enumerate(coords)]
    if gtype == "Polygon":
        return [make("polygon", *_rings(coords, where, path))]
    if gtype == "MultiPolygon" and type(coords) is list:
        return [make("polygon", *_rings(c, where, path), part=k) for k, c in enumerate(coords)]
    raise RoadmapError(f"unsupported geometry {describe(gtype)} (use Point, LineString, "
                       f"MultiLineString, Polygon or MultiPolygon)", path=path, field=where)


def read_geojson(path: str | os.PathLike) -> tuple[list[Feature], dict]:
    """Features and collection-level settings of a GeoJSON file.

    Returns
    -------
    (features, settings)
        ``settings`` is the FeatureCollection's ``properties`` object (``{}`` if absent).

    Raises
    ------
    RoadmapError
        Not GeoJSON, a feature without geometry, an unsupported geometry, a malformed or
        out-of-range position (naming the feature).
    """
    name = os.fspath(path)
    data = read_json(name)
    if type(data) is dict and data.get("type") == "Feature":
        data = {"type": "FeatureCollection", "features": [data]}
    if type(data) is not dict or data.get("type") != "FeatureCollection":
        raise RoadmapError("not a GeoJSON FeatureCollection (top-level \"type\" must be "
                           "\"FeatureCollection\")", path=name, field="type")
    feats = data.get("features")
    if type(feats) is not list:
        raise RoadmapError(f"must be an array, got {describe(feats)}", path=name,
                           field="features")
    settings = data.get("properties") or {}
    if type(settings) is not dict:
        raise RoadmapError(f"must be an object, got {describe(settings)}", path=name,
                           field="properties")
    out: list[Feature] = []
    for i, raw in enumerate(feats):
        out.extend(_geojson_feature(raw, i, name))
    return out, settings
