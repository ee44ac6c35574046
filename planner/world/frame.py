"""A :class:`World` in the roadmap's local ENU metres frame (pymap3d via :mod:`planner.geo`).

Polygons are projected vertex by vertex with :func:`planner.geo.geodetic_to_local` at the
world's origin and altitude; a no-fly circle becomes the regular polygon *circumscribing* it
(so an edge that misses the polygon also misses the circle). When the file gave no area, the
working area is the bounding box of the start, goal, no-fly zones and threat sites grown by a
tenth of its diagonal (at least 200 m); it is not written as a fence.

Construction checks what needs metres: start and goal inside the area and outside every no-fly
zone (RoadmapError naming the file, the point's feature and the zone's).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box

from ..errors import RoadmapError
from ..geo import geodetic_to_local, local_to_geodetic

__all__ = ["LocalWorld", "CIRCLE_SEGMENTS"]

CIRCLE_SEGMENTS = 32
"""Vertices of the polygon that stands for a no-fly circle."""


class LocalWorld:
    """Area, no-fly zones, threats, start and goal as shapely/numpy geometry in metres.

    Attributes
    ----------
    area : shapely.Polygon
    no_fly : list of shapely.Polygon (circles circumscribed), ``no_fly_names`` their names
    tree : shapely.STRtree over ``no_fly`` (None when there are none)
    threat_xy : (T, 2) ndarray; ``threat_radius``, ``threat_strength`` (T,)
    start_xy, goal_xy : (2,) ndarray
    """

    def __init__(self, world):
        self.world = world
        self.origin = tuple(float(v) for v in world.origin)
        self.altitude = float(world.altitude)
        self.start_xy = self.project([[world.start["lat"], world.start["lon"]]])[0]
        self.goal_xy = self.project([[world.goal["lat"], world.goal["lon"]]])[0]
        self.no_fly, self.no_fly_names = [], []
        for z in world.no_fly:
            self.no_fly.append(self._zone(z))
            self.no_fly_names.append(z["name"])
        self.tree = shapely.STRtree(self.no_fly) if self.no_fly else None
        t = world.threats
        self.threat_xy = self.project([[x["lat"], x["lon"]] for x in t]) if t else \
            np.zeros((0, 2))
        self.threat_radius = np.array([x["radius_m"] for x in t], dtype=float)
        self.threat_strength = np.array([x["strength"] for x in t], dtype=float)
        self.area_given = world.area is not None
        self.area = Polygon(self.project(world.area)) if self.area_given else self._bbox()
        shapely.prepare(self.area)
        for zone in self.no_fly:
            shapely.prepare(zone)
        self._check_terminals()

    def project(self, latlon) -> np.ndarray:
        """(N, 2) east/north metres of ``[[lat, lon], ...]`` at the world's altitude."""
        a = np.asarray(latlon, dtype=float).reshape(-1, 2)
        e, n = geodetic_to_local(a[:, 0], a[:, 1], np.full(len(a), self.altitude), self.origin)
        return np.column_stack([e, n])

    def unproject(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and longitude arrays of east/north points ``xy`` (N, 2)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return local_to_geodetic(xy[:, 0], xy[:, 1], np.full(len(xy), self.altitude),
                                 self.origin)

    def _zone(self, z: dict) -> Polygon:
        if "polygon" in z:
            return Polygon(self.project(z["polygon"]))
        c = z["circle"]
        centre = self.project([[c["lat"], c["lon"]]])[0]
        r = c["radius_m"] / math.cos(math.pi / CIRCLE_SEGMENTS)      # circumscribed
        t = np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS, endpoint=False) + math.pi / CIRCLE_SEGMENTS
        return Polygon(np.column_stack([centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)]))

    def _bbox(self) -> Polygon:
        pts = [self.start_xy, self.goal_xy, *self.threat_xy]
        geoms = [Point(p) for p in pts] + list(self.no_fly)
        x0, y0, x1, y1 = shapely.total_bounds(geoms)
        grow = max(200.0, 0.1 * math.hypot(x1 - x0, y1 - y0))
        return box(x0 - grow, y0 - grow, x1 + grow, y1 + grow)

    @property
    def blocked(self):
        """Union of the no-fly zones (empty geometry when there are none)."""
        if "_blocked" not in self.__dict__:
            self._blocked = shapely.union_all(self.no_fly) if self.no_fly else Polygon()
            shapely.prepare(self._blocked)
        return self._blocked

    @property
    def free(self):
        """The flyable region: area minus the no-fly zones."""
        if "_free" not in self.__dict__:
            self._free = self.area.difference(self.blocked) if self.no_fly else self.area
            shapely.prepare(self._free)
        return self._free

    def in_no_fly(self, xy) -> np.ndarray:
        """Mask of points (N, 2) inside or on a no-fly zone."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.zeros(len(xy), dtype=bool)
        if self.tree is None or not len(xy):
            return out
        pts = shapely.points(xy)
        hit = self.tree.query(pts, predicate="intersects")
        out[hit[0]] = True
        return out

    def in_area(self, xy) -> np.ndarray:
        """Mask of points (N, 2) inside the area or on its boundary."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return shapely.intersects_xy(self.area, xy[:, 0], xy[:, 1])

    def _check_terminals(self) -> None:
        path = self.world.path
        for role, xy, p in (("start", self.start_xy, self.world.start),
                            ("goal", self.goal_xy, self.world.goal)):
            where = f"{p['label']}"
            if self.area_given and not self.in_area(xy)[0]:
                raise RoadmapError(f"the {role} lies outside the area", path=path, field=where)
            if self.tree is not None:
                hit = self.tree.query(Point(xy), predicate="intersects")
                if len(hit):
                    z = self.no_fly_names[int(hit[0])]
                    raise RoadmapError(f"the {role} lies inside no-fly zone {z!r}", path=path,
                                       field=where)
