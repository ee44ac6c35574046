"""The default layout (rerun blueprint) of a secure-route recording.

A recording opens ready to read: the roadmap in 3D (ENU metres) and on the map (explicit zoom:
map tiles may not load, points must still be in view), the per-stage policies and values of the
edge-games (Eq. V_k - lvl1) on the ``stage`` timeline, the secure mixed route's bar charts
(Eq. MGZS-sol) with their legend, and the event log. The flight recorder passes extra panels
(:func:`flight_panels`: P(defend) in force and the countermeasure, running cost, stage and switch
log); a flight without a roadmap (a tlog replayed alone) gets :func:`flight_blueprint`; a Monte
Carlo batch adds :func:`simulation_panels`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import rerun.blueprint as rrb

from . import entities as ent
from .world_log import world_of, world_points

__all__ = ["build_blueprint", "map_zoom", "eye_3d", "shown_policy_edges", "MAX_SHOWN_POLICIES",
           "flight_panels", "flight_blueprint", "simulation_panels"]

MAX_SHOWN_POLICIES = 12     # edges whose series the default policy views show


def map_zoom(lat: np.ndarray, lon: np.ndarray, *, width_px: float = 360.0,
             height_px: float = 220.0) -> float:
    """OpenStreetMap zoom level at which the box around ``lat``/``lon`` fits a view.

    Web Mercator: at zoom z the world is 256 * 2**z pixels wide. The default view size is a
    little smaller than the map panel of a 1600 x 1000 window, for a margin. Clipped to
    [1, 18]; a single point (or none) gives 16.
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    if lat.size == 0:
        return 16.0
    dlon = float(np.ptp(lon))
    dlat = float(np.ptp(lat))
    coslat = max(math.cos(math.radians(float(np.mean(lat)))), 1e-6)
    zooms = []
    if dlon > 0:
        zooms.append(math.log2(width_px * 360.0 / (256.0 * dlon)))
    if dlat > 0:
        zooms.append(math.log2(height_px * 360.0 * coslat / (256.0 * dlat)))
    if not zooms:
        return 16.0
    return float(np.clip(min(zooms) - 0.3, 1.0, 18.0))


def eye_3d(east: np.ndarray, north: np.ndarray, up: float) -> rrb.EyeControls3D:
    """An orbit eye looking at the box around ``east``/``north`` (ENU m) at altitude ``up`` from
    the south, about 50 degrees above the horizon, far enough for the box to fill the view."""
    east = np.asarray(east, dtype=float)
    north = np.asarray(north, dtype=float)
    if east.size == 0:
        return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital)
    cx, cy = 0.5 * (east.min() + east.max()), 0.5 * (north.min() + north.max())
    size = max(float(np.ptp(east)), float(np.ptp(north)), 50.0)
    cy -= 0.06 * size                      # the near (south) edge looms larger: keep it in view
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, look_target=[cx, cy, up],
                             position=[cx, cy - 0.72 * size, up + 0.9 * size], eye_up=[0, 0, 1])


def shown_policy_edges(route, logged: Sequence[int], limit: int = MAX_SHOWN_POLICIES) -> list[int]:
    """Edges whose policy series the default views show: all logged ones if few, else the
    ``limit`` edges with the largest max(P(use), P(attack)) (ties: file order)."""
    logged = [int(e) for e in logged]
    if len(logged) <= limit:
        return logged
    use = np.asarray(route.meta.edge_usage, dtype=float)[logged]
    att = np.asarray(route.meta.attack_marginals, dtype=float)[logged]
    order = np.lexsort((np.arange(len(logged)), -np.maximum(use, att)))[:limit]
    return sorted(logged[i] for i in order)


def _value_range(route, edges: Sequence[int]) -> tuple[float, float]:
    """y-range of the V_k view (explicit: the viewer's first frame does not auto-fit)."""
    vals = [np.asarray(route.edge_game(int(e)).values, dtype=float) for e in edges]
    if not vals:
        return (0.0, 1.0)
    lo = min(0.0, min(float(v.min()) for v in vals))
    hi = max(float(v.max()) for v in vals)
    pad = 0.05 * max(hi - lo, 1e-9)
    return (lo - pad, hi + pad)


def build_blueprint(route, *, policy_edges: Sequence[int] | None = None,
                    flight_panels: Sequence[rrb.Container | rrb.View] = (),
                    names: Mapping[int, str] | None = None) -> rrb.Blueprint:
    """Default blueprint of a plan (and flight) recording.

    Parameters
    ----------
    route : planner.route.SecureRoute
    policy_edges : edges whose per-stage series were logged (default: all edges).
    flight_panels : extra views/containers (the flight recorder's), put in a third column.
    names : ``{edge: name}`` (``entities.edge_names``) for the policy edges, computed if not given.

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    rm = route.roadmap
    logged = range(rm.n_edges) if policy_edges is None else policy_edges
    shown = shown_policy_edges(route, logged)
    if names is None:
        names = dict(zip(shown, ent.edge_names(rm, shown)))
    probs = [f"+ /{ent.policy_entity(names[e], s)}" for e in shown for s in ("defend", "attack")]
    values = [f"+ /{ent.policy_entity(names[e], 'value')}" for e in shown]
    more = "" if len(shown) == len(list(logged)) else f" ({len(shown)} most used/attacked edges)"
    w_ll, w_en = world_points(world_of(rm), rm.origin)     # the world's zones are in view too
    up = float(np.median(rm.up)) if rm.n_nodes else 0.0
    spatial = rrb.Vertical(
        rrb.Spatial3DView(origin=f"/{ent.WORLD}", name="roadmap (ENU, m)",
                          eye_controls=eye_3d(np.r_[rm.east, w_en[:, 0]],
                                              np.r_[rm.north, w_en[:, 1]], up)),
        rrb.MapView(origin=f"/{ent.MAP}", name="map (WGS84)",
                    zoom=map_zoom(np.r_[rm.lat, w_ll[:, 0]], np.r_[rm.lon, w_ll[:, 1]])),
        row_shares=[1.6, 1.0])                             # 3D: the labels need room
    policy = rrb.Vertical(
        rrb.TimeSeriesView(origin=f"/{ent.POLICY}", contents=probs or "$origin/**",
                           name=f"stage policy P(defend), P(attack){more}",
                           axis_y=rrb.ScalarAxis(range=(-0.03, 1.08))),
        rrb.TimeSeriesView(origin=f"/{ent.POLICY}", contents=values or "$origin/**",
                           name=f"edge-game value V_k{more}",
                           axis_y=rrb.ScalarAxis(range=_value_range(route, shown))),
        rrb.Horizontal(rrb.BarChartView(origin=f"/{ent.ROUTE_PATHS}",
                                        name="P(path), bar i = path i of 'bars'"),
                       rrb.BarChartView(origin=f"/{ent.ROUTE_ATTACKS}",
                                        name="P(attack set), bar i = set i of 'bars'")),
        rrb.Horizontal(rrb.TextDocumentView(origin=f"/{ent.ROUTE_LEGEND}",
                                            name="bars: paths and attack sets"),
                       rrb.TextLogView(origin=f"/{ent.EVENTS}", name="events")),
        row_shares=[1.0, 1.0, 1.0, 1.0])
    columns: list = [spatial, policy]
    if flight_panels:
        columns.append(rrb.Vertical(*flight_panels))
    shares = [1.2] + [1.0] * (len(columns) - 1)        # the roadmap views get the most room
    return rrb.Blueprint(rrb.Horizontal(*columns, column_shares=shares), collapse_panels=True)


def flight_panels() -> list:
    """The flight recorder's views (third column of :func:`build_blueprint`).

    P(defend) of the policy in force (y_k*(l), Eq. V_k - lvl1) with the countermeasure state
    commanded, the running cost, and the per-stage / per-switch log. Plotted against the
    timeline selected in the viewer (``flight_time`` or the global ``stage`` counter).
    """
    return [
        rrb.TimeSeriesView(origin=f"/{ent.FLIGHT}",
                           contents=[f"+ /{ent.FLIGHT_DEFEND}", f"+ /{ent.FLIGHT_SWITCH}",
                                     f"+ /{ent.FLIGHT_SWITCH_REPORTED}"],
                           name="P(defend) in force, countermeasure (commanded, reported)",
                           axis_y=rrb.ScalarAxis(range=(-0.05, 1.1))),
        rrb.TimeSeriesView(origin=f"/{ent.FLIGHT}", contents=[f"+ /{ent.FLIGHT_SWITCH_LATENCY}"],
                           name="switch latency (stage start -> output reported, ms)"),
        rrb.TimeSeriesView(origin=f"/{ent.FLIGHT}", contents=[f"+ /{ent.FLIGHT_COST}"],
                           name="running cost"),
        rrb.TextLogView(origin=f"/{ent.FLIGHT}",
                        contents=[f"+ /{ent.FLIGHT_STAGES}", f"+ /{ent.FLIGHT_SWITCHES}"],
                        name="stages and switches"),
        rrb.TextDocumentView(origin=f"/{ent.FLIGHT_SUMMARY}", name="flight"),
    ]


def flight_blueprint(lat: np.ndarray, lon: np.ndarray,
                     panels: Sequence[rrb.Container | rrb.View] = ()) -> rrb.Blueprint:
    """Layout of a flight recording without a roadmap (``replay FLIGHT.tlog`` alone).

    Parameters
    ----------
    lat, lon : degrees of the points the map must show (mission waypoints, positions).
    panels : views of the second column (default :func:`flight_panels`).

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    spatial = rrb.Vertical(
        rrb.Spatial3DView(origin=f"/{ent.WORLD}", name="flight (ENU from home, m)"),
        rrb.MapView(origin=f"/{ent.MAP}", name="map (WGS84)", zoom=map_zoom(lat, lon)),
        row_shares=[1.0, 1.0])
    side = rrb.Vertical(*(list(panels) or flight_panels()),
                        rrb.TextLogView(origin=f"/{ent.EVENTS}", name="events"))
    return rrb.Blueprint(rrb.Horizontal(spatial, side), collapse_panels=True)


def simulation_panels() -> list:
    """Views of a Monte Carlo recording (``simulate --rrd``): the cost histogram, per-edge
    empirical attacked cost next to w_e (Eq. edge_weight), and the per-sortie cost series with
    its running mean (to compare with W_NE, Eq. MGZS-sol)."""
    return [
        rrb.BarChartView(origin=f"/{ent.SIM_HISTOGRAM}", name="sortie cost histogram"),
        rrb.Horizontal(rrb.BarChartView(origin=f"/{ent.SIM_EMPIRICAL}",
                                        name="mean attacked cost (empirical)"),
                       rrb.BarChartView(origin=f"/{ent.SIM_WE}", name="w_e (edge-game V_0)")),
        rrb.TimeSeriesView(origin=f"/{ent.SIMULATION}",
                           contents=[f"+ /{ent.SIM_COSTS}", f"+ /{ent.SIM_MEAN}"],
                           name="cost per sortie, running mean"),
        rrb.TextDocumentView(origin=f"/{ent.SIM_SUMMARY}", name="simulation"),
    ]
