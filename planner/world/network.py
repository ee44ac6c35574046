"""Drawn waypoint networks (``.plan``, GeoJSON, KML) read into a roadmap dict.

- GeoJSON / KML: Points are nodes (``id`` property, else the name, else a number; role
  ``start`` / ``goal`` mark the ends, exactly one each); each LineString is a chain of edges
  between consecutive vertices. A LineString with ``from``/``to`` properties naming two nodes is
  that edge (and keeps its ``stages`` / ``stage_cost``); otherwise each vertex snaps to the
  nearest node within ``tolerance`` metres, or becomes a new node. Polygons and Points with
  the roles ``area``, ``no-fly``, ``threat``, ``rally`` become the roadmap's ``world``. The
  collection's properties (KML: Document ExtendedData) give the roadmap settings (as written
  by :mod:`planner.world.export`, so export -> import gives back the same roadmap).
- ``.plan``: ``plannedHomePosition`` is the start, every positional mission item a node
  (snapped as above, so a mission that revisits a point makes a network), consecutive items
  edges, the last one the goal; the geofence and rally points become the ``world``.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import RoadmapError
from ..roadmap_schema import check_keys, number
from .areas import DEFAULT_ALTITUDE, _Collect, _origin, read_features
from .exposure import DEFAULT_STAGE_LENGTH

__all__ = ["import_network", "NETWORK_KEYS", "DEFAULT_TOLERANCE"]

NETWORK_KEYS = ("name", "origin", "altitude", "stage_length", "stage_cost", "detections",
                "attack_budget", "stop", "directed", "value")
DEFAULT_TOLERANCE = 5.0
"""Metres within which a polyline vertex snaps to a node."""
_WORLD_ROLES = ("area", "no-fly", "threat", "rally")


class _Nodes:
    """Nodes in ENU metres with snapping (brute force over numpy: drawn networks are small)."""

    def __init__(self, origin, altitude, tolerance):
        from ..geo import geodetic_to_local

        self._enu = geodetic_to_local
        self.origin, self.altitude, self.tol = origin, altitude, tolerance
        self.ids: list = []
        self.recs: list = []
        self.xy = np.zeros((0, 2))
        self.index: dict = {}
        self._auto = 1

    def _xy(self, lat, lon):
        e, n = self._enu(np.array([lat]), np.array([lon]), np.array([self.altitude]),
                         self.origin)
        return np.array([e[0], n[0]])

    def add(self, nid, lat, lon, alt=None, where=None, path=None):
        if nid is None:
            while self._auto in self.index:
                self._auto += 1
            nid = self._auto
        if nid in self.index:
            raise RoadmapError(f"duplicate node id {nid!r}", path=path, field=where)
        rec = {"id": nid, "lat": lat, "lon": lon}
        if alt is not None and alt != self.altitude:
            rec["alt"] = alt
        self.index[nid] = len(self.ids)
        self.ids.append(nid)
        self.recs.append(rec)
        self.xy = np.vstack([self.xy, self._xy(lat, lon)])
        return nid

    def snap(self, lat, lon, alt=None):
        """The id of the node within tolerance of (lat, lon), else a new node's."""
        if len(self.ids):
            d = np.hypot(*(self.xy - self._xy(lat, lon)).T)
            k = int(np.argmin(d))
            if d[k] <= self.tol:
                return self.ids[k]
        return self.add(None, lat, lon, alt)


def _node_id(f, path):
    nid = f.props.get("id", f.name)
    if nid is not None and type(nid) not in (str, int):
        raise RoadmapError(f"node id must be a string or integer, got {nid!r}", path=path,
                           field=f.label)
    return nid


def _edge(edges: dict, a, b, extra: dict, directed: bool) -> None:
    if a == b:
        return
    key = (a, b) if directed else tuple(sorted((a, b), key=repr))
    if key not in edges:
        edges[key] = {"from": a, "to": b, **extra}


def _from_features(path: str, tolerance: float, stage_length) -> dict:
    feats, settings = read_features(path)
    check_keys(settings, NETWORK_KEYS, "settings", path)
    altitude = number(settings.get("altitude", DEFAULT_ALTITUDE), "settings.altitude", path)
    col = _Collect(path, altitude)
    points, lines, ends = [], [], {"start": [], "goal": []}
    for f in feats:
        if f.role in _WORLD_ROLES:
            col.add(f)
        elif f.kind == "line":
            lines.append(f)
        elif f.kind == "point":
            points.append(f)
            if f.role in ends:
                ends[f.role].append(f)
        else:
            raise RoadmapError("a Polygon without role area or no-fly", path=path, field=f.label)
    for role, fs in ends.items():
        if len(fs) != 1:
            raise RoadmapError(f"needs exactly one Point with role {role!r}, found {len(fs)}",
                               path=path, field=fs[1].label if fs else None)
    origin = _origin(settings, ends["start"][0], path)
    nodes = _Nodes(origin, altitude, tolerance)
    fid = {}
    for f in points:
        la, lo, _ = f.coords[0]
        alt = f.props.get("alt")
        fid[id(f)] = nodes.add(_node_id(f, path), la, lo,
                               None if alt is None else number(alt, f"{f.label}: alt", path),
                               f.label, path)
    directed = settings.get("directed", False) is True
    edges: dict = {}
    for f in lines:
        a, b = f.props.get("from"), f.props.get("to")
        if len(f.coords) == 2 and a in nodes.index and b in nodes.index:
            extra = {k: f.props[k] for k in ("stages", "stage_cost") if k in f.props}
            _edge(edges, a, b, extra, directed)
            continue
        if len(f.coords) < 2:
            raise RoadmapError("a LineString needs at least 2 positions", path=path,
                               field=f.label)
        chain = [nodes.snap(la, lo) for la, lo, _ in f.coords]
        for u, v in zip(chain, chain[1:]):
            _edge(edges, u, v, {}, directed)
    out = {"name": settings.get("name", os.path.splitext(os.path.basename(path))[0]),
           "origin": {"lat": origin[0], "lon": origin[1], "alt": origin[2]},
           "altitude": altitude}
    out.update({k: settings[k] for k in ("stage_length", "stage_cost", "detections",
                                         "attack_budget", "stop", "directed") if k in settings})
    if stage_length is not None or "stage_length" not in out:
        out["stage_length"] = DEFAULT_STAGE_LENGTH if stage_length is None else stage_length
    out.update(start=fid[id(ends["start"][0])], goal=fid[id(ends["goal"][0])],
               nodes=nodes.recs, edges=list(edges.values()))
    if col.area is not None or col.no_fly or col.threats or col.rally:
        out["world"] = {"area": col.area, "no_fly": col.no_fly, "threats": col.threats,
                        "rally": col.rally}
    return out


def _from_plan(path: str, tolerance: float, stage_length) -> dict:
    from .areas import _from_plan as plan_world
    from .qgc_plan import read_plan

    plan = read_plan(path)
    world = plan_world(path)
    nodes = _Nodes(plan.home, world.altitude, tolerance)
    nodes.add("home", plan.home[0], plan.home[1])
    chain = ["home"]
    for lat, lon, alt, relative, _ in plan.waypoints:
        chain.append(nodes.snap(lat, lon, alt if relative else alt - plan.home[2]))
    edges: dict = {}
    for u, v in zip(chain, chain[1:]):
        _edge(edges, u, v, {}, False)
    if chain[-1] == "home":
        raise RoadmapError("the last waypoint is at home: no goal to plan to", path=path,
                           field="mission.items")
    out = {"name": world.name,
           "origin": {"lat": plan.home[0], "lon": plan.home[1], "alt": plan.home[2]},
           "altitude": world.altitude,
           "stage_length": DEFAULT_STAGE_LENGTH if stage_length is None else stage_length,
           "start": "home", "goal": chain[-1], "nodes": nodes.recs, "edges": list(edges.values())}
    c = world.contract()
    if c["area"] is not None or c["no_fly"] or c["rally"]:
        out["world"] = c
    return out


def import_network(path, *, tolerance: float = DEFAULT_TOLERANCE, stage_length=None) -> dict:
    """A drawn waypoint network (``.plan``, ``.geojson``, ``.kml``) as a roadmap dict.

    Parameters
    ----------
    path : str or os.PathLike
    tolerance : float
        Metres within which a polyline vertex snaps to a node.
    stage_length : float, optional
        Metres per stage for edges without ``stages`` (default: the file's, else 100).

    Returns
    -------
    dict
        A roadmap dict (validate it with :func:`planner.roadmap_from_dict`).

    Raises
    ------
    RoadmapError
        Bad file (as :func:`planner.world.load_area`), no or several start/goal points,
        duplicate node ids, a LineString of one position.
    """
    name = os.fspath(path)
    tol = number(tolerance, "--tolerance", None)
    if tol < 0:
        raise RoadmapError(f"must be >= 0, got {tol:g}", field="--tolerance")
    if stage_length is not None:
        stage_length = number(stage_length, "--stage-length", None, positive=True)
    if os.path.splitext(name)[1].lower() == ".plan":
        return _from_plan(name, tol, stage_length)
    return _from_features(name, tol, stage_length)
