"""The world of a roadmap in a recording: the operator's area, the no-fly zones (polygons and
circles), the threat sites with their circles of reach and the rally points, drawn on the map
(WGS84, ``GeoLineStrings`` / ``GeoPoints``) and in 3D (the roadmap's local ENU frame of
:mod:`planner.geo`, ``LineStrips3D`` / ``Points3D``), so a viewer sees why the route goes where
it goes.

The world is the plain dict of the roadmap file's ``"world"`` key (``roadmap.world``, validated
by the planner; see the world contract): ``area`` (a lat/lon ring or None), ``no_fly`` (entries
with a ``polygon`` ring or a ``circle`` {lat, lon, radius_m}), ``threats`` (lat, lon, radius_m,
strength) and ``rally`` (lat, lon, alt). Rings are drawn closed. Circles are drawn as
:data:`CIRCLE_VERTICES`-gons around their centre in the ENU tangent plane. In 3D every outline
lies at the roadmap's flight altitude (the median node altitude), so the zones sit in the plane
of the edges they keep the route away from. Names are labels in 3D and hover values
(``AnyValues``) on the map, whose points cannot carry labels.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from planner.geo import geodetic_to_local, local_to_geodetic

from . import entities as ent

__all__ = ["Outline", "world_of", "outlines", "log_world", "world_points", "CIRCLE_VERTICES"]

CIRCLE_VERTICES = 72


@dataclass(frozen=True)
class Outline:
    """One closed outline of the world, in both frames."""

    kind: str               # "area" | "no_fly" | "threat"
    name: str
    latlon: np.ndarray      # (n + 1, 2) degrees, first vertex repeated at the end
    en: np.ndarray          # (n + 1, 2) east/north metres of the roadmap frame
    center: np.ndarray      # (2,) east/north of the label: circle centre / polygon centroid


def world_of(roadmap: Any) -> Mapping | None:
    """The roadmap's world dict (``roadmap.world``), or None when it has none."""
    world = getattr(roadmap, "world", None)
    return world if world else None


def _closed(a: np.ndarray) -> np.ndarray:
    return a if len(a) and np.array_equal(a[0], a[-1]) else np.vstack([a, a[:1]])


def _polygon(ring, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ll = _closed(np.asarray(ring, dtype=float).reshape(-1, 2))
    e, n = geodetic_to_local(ll[:, 0], ll[:, 1], np.zeros(len(ll)), origin)
    en = np.column_stack([e, n])
    return ll, en, en[:-1].mean(axis=0)


def _circle(lat: float, lon: float, radius: float, origin) -> tuple[np.ndarray, ...]:
    e0, n0 = geodetic_to_local([lat], [lon], [0.0], origin)
    t = np.linspace(0.0, 2.0 * math.pi, CIRCLE_VERTICES + 1)
    e = e0[0] + radius * np.cos(t)
    n = n0[0] + radius * np.sin(t)
    la, lo = local_to_geodetic(e, n, np.zeros_like(e), origin)
    ll = np.column_stack([la, lo])
    ll[-1] = ll[0]
    en = np.column_stack([e, n])
    en[-1] = en[0]
    return ll, en, np.array([e0[0], n0[0]])


def outlines(world: Mapping, origin) -> list[Outline]:
    """The world's outlines (area, then no-fly zones, then threat reach circles).

    Parameters
    ----------
    world : the world dict (see the module docstring).
    origin : the roadmap origin (lat0, lon0, alt0) of the ENU frame.

    Returns
    -------
    list of :class:`Outline`, in file order within each kind.
    """
    out: list[Outline] = []
    if world.get("area"):
        out.append(Outline("area", "area", *_polygon(world["area"], origin)))
    for i, z in enumerate(world.get("no_fly") or [], start=1):
        name = str(z.get("name") or f"no-fly-{i}")
        if z.get("polygon") is not None:
            out.append(Outline("no_fly", name, *_polygon(z["polygon"], origin)))
        else:
            c = z["circle"]
            out.append(Outline("no_fly", name, *_circle(float(c["lat"]), float(c["lon"]),
                                                        float(c["radius_m"]), origin)))
    for i, t in enumerate(world.get("threats") or [], start=1):
        name = str(t.get("name") or f"threat-{i}")
        out.append(Outline("threat", name, *_circle(float(t["lat"]), float(t["lon"]),
                                                    float(t["radius_m"]), origin)))
    return out


def world_points(world: Mapping | None, origin) -> tuple[np.ndarray, np.ndarray]:
    """(lat/lon (k, 2), east/north (k, 2)) of every outline vertex and rally point: what a
    view must show besides the roadmap's nodes (map zoom, 3D eye)."""
    if not world:
        return np.zeros((0, 2)), np.zeros((0, 2))
    shapes = outlines(world, origin)
    ll = [o.latlon for o in shapes]
    en = [o.en for o in shapes]
    rally = world.get("rally") or []
    if rally:
        r = np.asarray([[float(p["lat"]), float(p["lon"])] for p in rally])
        e, n = geodetic_to_local(r[:, 0], r[:, 1], np.zeros(len(r)), origin)
        ll.append(r)
        en.append(np.column_stack([e, n]))
    if not ll:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.vstack(ll), np.vstack(en)


def _ui(points: float) -> float:
    return -abs(float(points))


_STYLE = {"area": (ent.WORLD_AREA, ent.MAP_AREA, ent.AREA_COLOR, 1.5),
          "no_fly": (ent.WORLD_NO_FLY, ent.MAP_NO_FLY, ent.NO_FLY_COLOR, 2.0),
          "threat": (ent.WORLD_THREATS, ent.MAP_THREATS, ent.THREAT_COLOR, 1.5)}


def log_world(log: Callable[..., None], world: Mapping | None, origin, *,
              up: float = 0.0) -> list[str]:
    """Log ``world`` through ``log(entity_path, *archetypes)`` (static, the caller's stream).

    Parameters
    ----------
    log : the plan recording's static logger (``replay.plan_log``).
    world : the world dict, or None (nothing is logged).
    origin : the roadmap origin (lat0, lon0, alt0) of the ENU frame.
    up : altitude (m above the origin) at which the outlines are drawn in 3D.

    Returns
    -------
    the entity paths logged: ``world/area``, ``world/no_fly``, ``world/threats`` (one closed strip
    per zone / threat, labelled with its name), ``world/threats/sites`` (the threat sites),
    ``world/rally``, and the same under ``map/``.
    """
    if not world:
        return []
    logged: list[str] = []
    shapes = outlines(world, origin)
    for kind, (w_path, m_path, color, width) in _STYLE.items():
        mine = [o for o in shapes if o.kind == kind]
        if not mine:
            continue
        names = [o.name for o in mine]
        strips = [np.column_stack([o.en, np.full(len(o.en), up)]) for o in mine]
        labels = None if kind == "area" else names
        log(w_path, rr.LineStrips3D(strips, colors=[color], radii=_ui(width), labels=labels,
                                    show_labels=kind != "area"), rr.AnyValues(name=names))
        log(m_path, rr.GeoLineStrings(lat_lon=[o.latlon for o in mine], colors=[color],
                                      radii=_ui(width)), rr.AnyValues(name=names))
        logged += [w_path, m_path]
    logged += _log_sites(log, world, origin, up)
    return logged


def _log_sites(log: Callable[..., None], world: Mapping, origin, up: float) -> list[str]:
    """Threat sites (hover: name, reach, strength) and rally points, in 3D and on the map."""
    logged: list[str] = []
    threats = world.get("threats") or []
    if threats:
        ll = np.asarray([[float(t["lat"]), float(t["lon"])] for t in threats])
        e, n = geodetic_to_local(ll[:, 0], ll[:, 1], np.zeros(len(ll)), origin)
        hover = rr.AnyValues(name=[str(t.get("name", "")) for t in threats],
                             radius_m=[float(t["radius_m"]) for t in threats],
                             strength=[float(t.get("strength", 1.0)) for t in threats])
        log(ent.WORLD_THREAT_SITES, rr.Points3D(np.column_stack([e, n, np.full(len(e), up)]),
                                                colors=[ent.THREAT_COLOR], radii=_ui(4.0)),
            hover)
        log(ent.MAP_THREAT_SITES, rr.GeoPoints(lat_lon=ll, colors=[ent.THREAT_COLOR],
                                               radii=_ui(5.0)), hover)
        logged += [ent.WORLD_THREAT_SITES, ent.MAP_THREAT_SITES]
    rally = world.get("rally") or []
    if rally:
        ll = np.asarray([[float(p["lat"]), float(p["lon"])] for p in rally])
        alt = np.asarray([float(p.get("alt", up)) for p in rally])
        e, n = geodetic_to_local(ll[:, 0], ll[:, 1], alt, origin)
        log(ent.WORLD_RALLY, rr.Points3D(np.column_stack([e, n, alt]), colors=[ent.RALLY_COLOR],
                                         radii=_ui(5.0), labels=["rally"] * len(rally),
                                         show_labels=False))
        log(ent.MAP_RALLY, rr.GeoPoints(lat_lon=ll, colors=[ent.RALLY_COLOR], radii=_ui(6.0)))
        logged += [ent.WORLD_RALLY, ent.MAP_RALLY]
    return logged
