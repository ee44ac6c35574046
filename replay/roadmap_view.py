"""A roadmap on its own in a recording (``secure-route roadmap show ROADMAP.json --rrd FILE |
--spawn``): its nodes and edges in 3D and on the map, its world (area, no-fly zones, threat reach
circles: :mod:`replay.world_log`) and, when solving is cheap, its secure mixed route with
everything :func:`replay.recorder.record_plan` logs (Eq. MGZS-sol, Eq. V_k - lvl1).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from planner.errors import SecureRouteError

from . import entities as ent
from .blueprint import eye_3d, map_zoom
from .errors import ReplayError
from .plan_log import SHOWN_NODE_LABELS, _log_events
from .recorder import attach, check_output, record_plan
from .viewer import ViewerProcess
from .world_log import log_world, world_of, world_points

__all__ = ["RoadmapRecording", "show_roadmap", "MAX_SOLVE_EDGES"]

MAX_SOLVE_EDGES = 20000     # above this many edges the roadmap is drawn without solving it


@dataclass(frozen=True)
class RoadmapRecording:
    """What :func:`show_roadmap` wrote."""

    rrd: str | None                  # file written (None: viewer only)
    viewer: ViewerProcess | None     # viewer started for ``spawn=True`` (end it with .stop())
    entities: tuple[str, ...]        # entity paths logged
    route: Any                       # planner.route.SecureRoute, or None (not solved)
    messages: tuple[str, ...]        # the event log (why the route is missing, if it is)
    seconds: float


def _solve(roadmap: Any, solve: bool, max_edges: int) -> tuple[Any, str | None]:
    """(route, None), or (None, why there is none)."""
    if not solve:
        return None, "secure mixed route not computed (solve=False)"
    if int(roadmap.n_edges) > max_edges:
        return None, (f"secure mixed route not computed: {roadmap.n_edges} edges exceed the "
                      f"limit {max_edges} of roadmap show (use secure-route plan)")
    import planner

    try:
        return planner.solve(roadmap), None
    except SecureRouteError as exc:
        return None, f"no secure mixed route: {' '.join(str(exc).split())[:300]}"


def show_roadmap(roadmap: Any, *, rrd: str | os.PathLike | None = None, spawn: bool = False,
                 solve: bool = True, max_solve_edges: int = MAX_SOLVE_EDGES,
                 viewer: ViewerProcess | None = None) -> RoadmapRecording:
    """Record ``roadmap`` with its world, and its secure mixed route when cheap.

    Parameters
    ----------
    roadmap : planner.roadmap.Roadmap (its ``world``, if any, is drawn).
    rrd : write the recording to this ``.rrd`` file.
    spawn : start a viewer on 127.0.0.1 and stream to it.
    solve : solve the meta-game (Eq. MGZS-sol) when the roadmap has at most ``max_solve_edges``
        edges; if it cannot be solved, the roadmap is drawn alone and the event log says why.
    viewer : stream to this already running viewer instead of spawning one.

    Returns
    -------
    RoadmapRecording

    Raises
    ------
    ReplayError
        Nothing to record to, the file cannot be written, no viewer (one line each).
    """
    t0 = time.perf_counter()
    if rrd is None and not spawn and viewer is None:
        raise ReplayError("show_roadmap: nothing to record to (give rrd=FILE or spawn=True)")
    check_output(rrd)                                  # before any solving
    route, note = _solve(roadmap, solve, max_solve_edges)
    if route is not None:
        rec = record_plan(route, rrd=rrd, spawn=spawn, viewer=viewer)
        return RoadmapRecording(rrd=rec.rrd, viewer=rec.viewer, entities=rec.entities,
                                route=route, messages=rec.messages,
                                seconds=time.perf_counter() - t0)
    setup = attach(roadmap_blueprint(roadmap), rrd=rrd, spawn=spawn, viewer=viewer)
    try:
        logged, messages = log_roadmap(setup.stream, roadmap, note)
    finally:
        setup.close()
    return RoadmapRecording(rrd=setup.rrd, viewer=setup.viewer, entities=tuple(logged),
                            route=None, messages=tuple(messages),
                            seconds=time.perf_counter() - t0)


def roadmap_blueprint(roadmap: Any) -> rrb.Blueprint:
    """Layout of a roadmap without a route: 3D and map (fitted to nodes and world), events."""
    w_ll, w_en = world_points(world_of(roadmap), roadmap.origin)
    up = float(np.median(roadmap.up)) if roadmap.n_nodes else 0.0
    spatial = rrb.Vertical(
        rrb.Spatial3DView(origin=f"/{ent.WORLD}", name="roadmap (ENU, m)",
                          eye_controls=eye_3d(np.r_[roadmap.east, w_en[:, 0]],
                                              np.r_[roadmap.north, w_en[:, 1]], up)),
        rrb.MapView(origin=f"/{ent.MAP}", name="map (WGS84)",
                    zoom=map_zoom(np.r_[roadmap.lat, w_ll[:, 0]],
                                  np.r_[roadmap.lon, w_ll[:, 1]])))
    events = rrb.TextLogView(origin=f"/{ent.EVENTS}", name="events")
    return rrb.Blueprint(rrb.Horizontal(spatial, events, column_shares=[3.0, 1.0]),
                         collapse_panels=True)


def log_roadmap(stream: rr.RecordingStream, roadmap: Any,
                note: str | None = None) -> tuple[list[str], list[str]]:
    """Log the roadmap alone (nodes, edges, world, events) into ``stream``, static.

    Returns
    -------
    (entity paths logged, event messages)
    """
    rm = roadmap
    logged: list[str] = []

    def log(path: str, *what) -> None:
        stream.log(path, *what, static=True)
        logged.append(path)

    N, E = int(rm.n_nodes), int(rm.n_edges)
    enu = np.column_stack([rm.east, rm.north, rm.up]).astype(np.float64)
    latlon = np.column_stack([rm.lat, rm.lon]).astype(np.float64)
    colors = np.tile(np.asarray(ent.NODE_COLOR, dtype=np.uint8), (N, 1))
    colors[int(rm.start)] = ent.START_COLOR
    colors[int(rm.goal)] = ent.GOAL_COLOR
    tail, head = np.asarray(rm.tail, dtype=np.int64), np.asarray(rm.head, dtype=np.int64)
    edge_labels = [f"{a}-{b} K={int(k)}" for (a, b), k in
                   zip((rm.edge_nodes(e) for e in range(E)), rm.stages)]
    log(ent.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    log(ent.WORLD_NODES, rr.Points3D(enu, colors=colors, radii=-3.0,
                                     labels=[str(n) for n in rm.node_ids],
                                     show_labels=N <= SHOWN_NODE_LABELS))
    log(ent.MAP_NODES, rr.GeoPoints(lat_lon=latlon, colors=colors, radii=-4.0))
    log(ent.WORLD_EDGES, rr.LineStrips3D(np.stack([enu[tail], enu[head]], axis=1),
                                         colors=[ent.USE_LOW], radii=-1.0, labels=edge_labels,
                                         show_labels=False))
    log(ent.MAP_EDGES, rr.GeoLineStrings(lat_lon=np.stack([latlon[tail], latlon[head]], axis=1),
                                         colors=[ent.USE_LOW], radii=-1.0))
    ids = rm.node_ids
    log(ent.WORLD_LABELS, rr.Points3D(enu[[int(rm.start), int(rm.goal)]],
                                      colors=[ent.START_COLOR, ent.GOAL_COLOR], radii=-1.5,
                                      labels=[f"start {ids[rm.start]}", f"goal {ids[rm.goal]}"],
                                      show_labels=True))
    world = world_of(rm)
    log_world(log, world, rm.origin, up=float(np.median(rm.up)) if N else 0.0)
    messages = [f"roadmap '{rm.name}': {N} nodes, {E} edges, {ids[rm.start]} -> {ids[rm.goal]}"]
    if world:
        messages.append(f"world: {'an area, ' if world.get('area') else ''}"
                        f"{len(world.get('no_fly') or [])} no-fly zone(s), "
                        f"{len(world.get('threats') or [])} threat(s)")
    if note:
        messages.append(note)
    _log_events(stream, messages)
    logged.append(ent.EVENTS)
    return logged, messages
