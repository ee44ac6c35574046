"""Area files (GeoJSON, KML, QGroundControl ``.plan``) read into a validated :class:`World`.

Roles (GeoJSON ``properties.role``, KML ExtendedData ``role`` or a role word in the name):

- ``area``: the Polygon to stay in (at most one; its holes become no-fly zones);
- ``no-fly``: a Polygon, or a Point with ``radius_m`` (a circle);
- ``start``, ``goal``: Points (exactly one each);
- ``threat``: a Point with ``radius_m`` (reach, metres), ``strength`` (default 1) and an
  optional own ``stage_cost`` matrix;
- ``rally``: a Point (``alt`` property: metres above the origin; default the roadmap altitude).

A ``.plan``: the inclusion geofence polygon (or circle) is the area, exclusion polygons and
circles are no-fly zones, ``plannedHomePosition`` the start (and the origin), the last waypoint
the goal, ``rallyPoints`` the rally points; a ``.plan`` has no threats (``threats=`` adds the
threat points of another area file).

Settings (GeoJSON: the FeatureCollection's ``properties``; KML: the Document's ExtendedData):
``name``, ``origin`` {lat, lon, alt}, ``altitude`` (m above the origin, default 50),
``detections``, ``attack_budget``, ``stop`` and ``exposure`` (see :mod:`planner.world.exposure`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

from ..errors import RoadmapError
from ..roadmap_schema import check_keys, describe, number
from .features import Feature, read_geojson
from .schema import normal_ring

__all__ = ["World", "load_area", "SETTING_KEYS", "DEFAULT_ALTITUDE"]

SETTING_KEYS = ("name", "origin", "altitude", "detections", "attack_budget", "stop", "exposure")
DEFAULT_ALTITUDE = 50.0
_POINT_ROLES = ("start", "goal", "threat", "rally")


@dataclass
class World:
    """An operator's picture of a sortie: area, no-fly zones, threats, start and goal.

    ``area``/``no_fly``/``threats``/``rally`` are in the roadmap's ``world`` contract shape
    (:mod:`planner.world.schema`); ``start``/``goal`` are ``{"name", "lat", "lon", "label"}``;
    ``settings`` holds the file's roadmap settings (``exposure``, ``detections``...).
    """

    path: str | None
    name: str
    origin: tuple[float, float, float]
    altitude: float
    start: dict
    goal: dict
    area: list | None = None
    no_fly: list = field(default_factory=list)
    threats: list = field(default_factory=list)
    rally: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)       # no-fly/threat name -> feature label

    def contract(self) -> dict:
        """The roadmap's ``world`` value (area, no_fly, threats, rally)."""
        return {"area": self.area, "no_fly": self.no_fly, "threats": self.threats,
                "rally": self.rally}


def _unique(name: str, taken: set) -> str:
    out, k = name, 2
    while out in taken:
        out, k = f"{name}-{k}", k + 1
    taken.add(out)
    return out


def _radius(props: dict, f: Feature, path: str) -> float:
    if "radius_m" not in props:
        raise RoadmapError("needs radius_m (metres)", path=path, field=f.label)
    r = number(props["radius_m"], f"{f.label}: radius_m", path)
    if not r > 0:
        raise RoadmapError(f"radius_m must be positive, got {r:g}", path=path, field=f.label)
    return r


def _threat(f: Feature, name: str, path: str) -> dict:
    p = f.props
    out = {"name": name, "lat": f.coords[0][0], "lon": f.coords[0][1],
           "radius_m": _radius(p, f, path)}
    s = number(p.get("strength", 1.0), f"{f.label}: strength", path)
    if s < 0:
        raise RoadmapError(f"strength must be >= 0, got {s:g}", path=path, field=f.label)
    out["strength"] = s
    if "stage_cost" in p:
        from ..roadmap_schema import parse_stage_cost

        arr = parse_stage_cost(p["stage_cost"], f"{f.label}: stage_cost", path)
        if arr.ndim != 2:
            raise RoadmapError("stage_cost must be one m x n matrix", path=path, field=f.label)
        out["stage_cost"] = arr.tolist()
    return out


class _Collect:
    """Sort features by role into the pieces of a World (with the checks per role)."""

    def __init__(self, path: str, altitude: float):
        self.path, self.altitude = path, altitude
        self.area = None
        self.area_label = None
        self.points: dict = {"start": [], "goal": []}
        self.no_fly: list = []
        self.threats: list = []
        self.rally: list = []
        self.labels: dict = {}
        self.names: dict = {"no_fly": set(), "threats": set()}

    def add_no_fly(self, item: dict, lab: str) -> None:
        item["name"] = _unique(item["name"], self.names["no_fly"])
        self.labels[item["name"]] = lab
        self.no_fly.append(item)

    def add_threat(self, f: Feature) -> None:
        name = _unique(f.name or f"threat-{len(self.threats) + 1}", self.names["threats"])
        self.labels[name] = f.label
        self.threats.append(_threat(f, name, self.path))

    def add(self, f: Feature) -> None:
        path = self.path
        if f.role is None:
            raise RoadmapError("has no role (set role to area, no-fly, start, goal, threat or "
                               "rally)", path=path, field=f.label)
        if f.kind == "line" or f.role == "node":
            raise RoadmapError(f"a {'LineString' if f.kind == 'line' else 'network node'} in "
                               f"an area file (for a drawn waypoint network use `roadmap "
                               f"import`)", path=path, field=f.label)
        if f.role in _POINT_ROLES and f.kind != "point":
            raise RoadmapError(f"a {f.role} must be a Point, got a {f.kind}", path=path,
                               field=f.label)
        if f.role == "area":
            self._area(f)
        elif f.role == "no-fly":
            self._no_fly(f)
        elif f.role == "threat":
            self.add_threat(f)
        elif f.role == "rally":
            alt = number(f.props.get("alt", self.altitude), f"{f.label}: alt", path)
            self.rally.append({"lat": f.coords[0][0], "lon": f.coords[0][1], "alt": alt})
        else:
            self.points[f.role].append(f)

    def _ring(self, pts, f: Feature) -> list:
        if not f.closed:
            raise RoadmapError("open polygon ring: the first and last positions differ "
                               "(GeoJSON rings are closed, RFC 7946 3.1.6)", path=self.path,
                               field=f.label)
        return normal_ring([[p[0], p[1]] for p in pts], f.label, self.path)

    def _area(self, f: Feature) -> None:
        if f.kind != "polygon":
            raise RoadmapError(f"an area must be a Polygon, got a {f.kind}", path=self.path,
                               field=f.label)
        if self.area is not None:
            raise RoadmapError(f"a second area polygon (the first is {self.area_label}); give "
                               f"one area", path=self.path, field=f.label)
        self.area, self.area_label = self._ring(f.coords, f), f.label
        for k, hole in enumerate(f.holes):
            self.add_no_fly({"name": f"{f.name or 'area'}-hole-{k + 1}",
                             "polygon": self._ring(hole, f)}, f.label)

    def _no_fly(self, f: Feature) -> None:
        name = f.name or f"no-fly-{len(self.no_fly) + 1}"
        if f.kind == "point":
            r = _radius(f.props, f, self.path)
            self.add_no_fly({"name": name, "circle": {"lat": f.coords[0][0],
                                                      "lon": f.coords[0][1], "radius_m": r}},
                            f.label)
            return
        if f.holes:
            raise RoadmapError("a no-fly polygon with holes is not supported (draw the "
                               "zones around the hole separately)", path=self.path,
                               field=f.label)
        self.add_no_fly({"name": name, "polygon": self._ring(f.coords, f)}, f.label)

    def one(self, role: str) -> Feature:
        pts = self.points[role]
        if not pts:
            raise RoadmapError(f"no {role} point (a Point with role {role!r})", path=self.path)
        if len(pts) > 1:
            raise RoadmapError(f"a second {role} point (the first is {pts[0].label})",
                               path=self.path, field=pts[1].label)
        return pts[0]


def _settings(raw: dict, path: str) -> dict:
    check_keys(raw, SETTING_KEYS, "settings", path)
    return dict(raw)


def _origin(settings: dict, start: Feature, path: str) -> tuple[float, float, float]:
    o = settings.get("origin")
    if o is None:
        alt = start.coords[0][2]
        return (start.coords[0][0], start.coords[0][1], 0.0 if alt is None else alt)
    if type(o) is not dict:
        raise RoadmapError(f"must be an object {{lat, lon, alt}}, got {describe(o)}", path=path,
                           field="settings.origin")
    check_keys(o, ("lat", "lon", "alt"), "settings.origin", path)
    lat = number(o.get("lat"), "settings.origin.lat", path)
    lon = number(o.get("lon"), "settings.origin.lon", path)
    if not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise RoadmapError(f"({lat:g}, {lon:g}) out of range", path=path, field="settings.origin")
    return (lat, lon, number(o.get("alt", 0.0), "settings.origin.alt", path))


def _from_features(features: list, raw_settings: dict, path: str) -> World:
    settings = _settings(raw_settings, path)
    altitude = number(settings.get("altitude", DEFAULT_ALTITUDE), "settings.altitude", path)
    col = _Collect(path, altitude)
    for f in features:
        col.add(f)
    s, g = col.one("start"), col.one("goal")
    start = {"name": s.name or "S", "lat": s.coords[0][0], "lon": s.coords[0][1], "label": s.label}
    goal = {"name": g.name or "T", "lat": g.coords[0][0], "lon": g.coords[0][1], "label": g.label}
    if goal["name"] == start["name"]:
        start["name"], goal["name"] = "S", "T"
    name = settings.get("name", os.path.splitext(os.path.basename(path))[0])
    if type(name) is not str:
        raise RoadmapError(f"must be a string, got {describe(name)}", path=path,
                           field="settings.name")
    return World(path, name, _origin(settings, s, path), altitude, start, goal, col.area,
                 col.no_fly, col.threats, col.rally, settings, col.labels)


def _circle_ring(lat: float, lon: float, radius: float, n: int = 64) -> list:
    """A circle of ``radius`` metres as an n-gon [[lat, lon], ...] (pymap3d ENU at its centre)."""
    import numpy as np

    from ..geo import local_to_geodetic

    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    la, lo = local_to_geodetic(radius * np.cos(t), radius * np.sin(t), 0.0, (lat, lon, 0.0))
    return [[a, b] for a, b in zip(la.tolist(), lo.tolist())]


def _from_plan(path: str) -> World:
    from .qgc_plan import read_plan

    plan = read_plan(path)
    if not plan.waypoints:
        raise RoadmapError("no waypoint: the last waypoint of the mission is the goal",
                           path=path, field="mission.items")
    lat, lon, alt, relative, where = plan.waypoints[-1]
    altitude = alt if relative else alt - plan.home[2]
    col = _Collect(path, altitude)
    inclusion = [(normal_ring(r, w, path), w) for r, inc, w in plan.polygons if inc]
    inclusion += [(_circle_ring(la, lo, r), w) for la, lo, r, inc, w in plan.circles if inc]
    if len(inclusion) > 1:
        raise RoadmapError(f"a second inclusion fence (the first is {inclusion[0][1]}); give "
                           f"one area", path=path, field=inclusion[1][1])
    if inclusion:
        col.area, col.area_label = inclusion[0]
    for ring, inc, w in plan.polygons:
        if not inc:
            col.add_no_fly({"name": f"no-fly-{len(col.no_fly) + 1}",
                            "polygon": normal_ring(ring, w, path)}, w)
    for la, lo, r, inc, w in plan.circles:
        if not inc:
            col.add_no_fly({"name": f"no-fly-{len(col.no_fly) + 1}",
                            "circle": {"lat": la, "lon": lo, "radius_m": r}}, w)
    col.rally = [{"lat": a, "lon": b, "alt": c} for a, b, c in plan.rally]
    start = {"name": "home", "lat": plan.home[0], "lon": plan.home[1],
             "label": "mission.plannedHomePosition"}
    goal = {"name": "goal", "lat": lat, "lon": lon, "label": where}
    name = os.path.splitext(os.path.basename(path))[0]
    return World(path, name, plan.home, altitude, start, goal, col.area, col.no_fly, [],
                 col.rally, {}, col.labels)


def read_features(path: str):
    """Features and settings of a GeoJSON or KML file (by extension; ``.json`` is GeoJSON)."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".kml":
        from .kml_file import read_kml

        return read_kml(path)
    if ext in (".geojson", ".json"):
        return read_geojson(path)
    raise RoadmapError(f"unknown file type {ext or '(none)'!r} (use .geojson, .kml or .plan)",
                       path=path)


def _add_threats(world: World, path: str) -> None:
    feats, _ = read_features(path)
    col = _Collect(path, world.altitude)
    col.names["threats"] = {t["name"] for t in world.threats}
    for f in feats:
        if f.role == "threat":
            if f.kind != "point":
                raise RoadmapError(f"a threat must be a Point, got a {f.kind}", path=path,
                                   field=f.label)
            col.add_threat(f)
    if not col.threats:
        raise RoadmapError("no threat point (a Point with role 'threat')", path=path)
    world.threats = world.threats + col.threats
    world.labels.update({k: f"{path}: {v}" for k, v in col.labels.items()})


def load_area(path, *, threats=None) -> World:
    """Read an area file (GeoJSON, KML or QGroundControl ``.plan``) into a :class:`World`.

    Parameters
    ----------
    path : str or os.PathLike
    threats : str or os.PathLike, optional
        Another GeoJSON/KML file whose threat points are added (e.g. to a ``.plan``).

    Raises
    ------
    RoadmapError
        One line naming the file, the feature (its name or index) and the problem: an open,
        self-intersecting or < 3-vertex polygon, coordinates out of range, a negative radius,
        a missing or second start/goal/area, a feature without role, a ``.plan`` of another
        type or version, a KML with no usable geometry. Geometric checks (start or goal in a
        no-fly zone or outside the area) are made by :class:`planner.world.frame.LocalWorld`.
    """
    name = os.fspath(path)
    if os.path.splitext(name)[1].lower() == ".plan":
        world = _from_plan(name)
    else:
        world = _from_features(*read_features(name), name)
    if threats is not None:
        _add_threats(world, os.fspath(threats))
    from .frame import LocalWorld

    LocalWorld(world)                                  # geometric checks
    return world
