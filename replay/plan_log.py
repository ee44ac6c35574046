"""The plan's content in a recording: the roadmap in 3D and on the map coloured by the
defender's edge usage and marked with the attacker's marginals (Eq. MGZS-sol), Algorithm 1's
path, the sampled path, the bar charts of the mixed strategies and, per edge, the stage policies
y_k*[D], z_k*[A] and values V_k of its edge-game (Eq. V_k - lvl1), and the roadmap's world
(:mod:`replay.world_log`). Only the labels that matter are shown in 3D (``world/roadmap/labels``:
the flown path's nodes, P(att) of the attacked edges); every node and edge keeps its label for
hover. Used by :mod:`replay.recorder` (plans), :mod:`replay.flight` and :mod:`replay.simulation`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import rerun as rr

from . import entities as ent
from .world_log import log_world, world_of

__all__ = ["log_plan", "policy_edges", "MAX_POLICY_EDGES", "MAX_LABELS",
           "SHOWN_NODE_LABELS"]

MAX_POLICY_EDGES = 2000   # above this many edges, policies only for used/attacked edges
MAX_LABELS = 5000         # above this many nodes/edges, labels only where the mix lives
SHOWN_NODE_LABELS = 30    # above this many nodes, node ids are hover-only (start/goal shown)
_EPS = 1e-12


def policy_edges(route, *, max_edges: int = MAX_POLICY_EDGES) -> tuple[int, ...]:
    """Edges whose per-stage policies (Eq. V_k - lvl1) are logged.

    Parameters
    ----------
    route : planner.route.SecureRoute
    max_edges : roadmaps with up to this many edges get every edge.

    Returns
    -------
    tuple of edge indices: all edges, or (huge roadmaps) only those with non-zero P(use) or
    P(attack) under the equilibrium (Eq. MGZS-sol).
    """
    E = int(route.roadmap.n_edges)
    if E <= max_edges:
        return tuple(range(E))
    use = np.asarray(route.meta.edge_usage, dtype=float)
    att = np.asarray(route.meta.attack_marginals, dtype=float)
    return tuple(int(e) for e in np.flatnonzero((use > _EPS) | (att > _EPS)))


def _fmt_path(nodes, limit: int | None = None) -> str:
    """``a -> b -> c``; with ``limit``, long paths keep their ends: ``a -> ... -> z (N nodes)``."""
    nodes = [str(n) for n in nodes]
    if limit is not None and len(nodes) > limit:
        k = max(1, limit // 2)
        return " -> ".join(nodes[:k] + ["..."] + nodes[-k:]) + f" ({len(nodes)} nodes)"
    return " -> ".join(nodes)


def _ui(points: float | np.ndarray):
    """Radii in UI points (negative = screen-space in rerun)."""
    return -np.abs(np.asarray(points, dtype=np.float32))


def log_plan(stream: rr.RecordingStream, route, *, sample=None,
             policy_edges: Sequence[int] | None = None,
             max_labels: int = MAX_LABELS) -> tuple[list[str], list[str], bool]:
    """Log the plan content of ``route`` into ``stream`` (no sinks, no blueprint).

    Parameters
    ----------
    stream : the recording stream (sinks already set by the caller).
    route : planner.route.SecureRoute
    sample : planner.route.SampledPath, optional.
    policy_edges : edges whose stage policies are logged (default: all).
    max_labels : label every node/edge only up to this many nodes and edges.

    Returns
    -------
    (entity paths logged, event messages, whether every node and edge got a label)

    References
    ----------
    Eq. (MGZS-sol): ``meta.edge_usage``, ``meta.attack_marginals``, path/attack mixes;
    Eq. (V_k - lvl1): per-stage y_k*[D], z_k*[A], V_k; Algorithm 1: the heuristic path.
    """
    rm = route.roadmap
    meta = route.meta
    E, N = int(rm.n_edges), int(rm.n_nodes)
    use = np.asarray(meta.edge_usage, dtype=float)
    att = np.asarray(meta.attack_marginals, dtype=float)
    enu = np.column_stack([rm.east, rm.north, rm.up]).astype(np.float64)
    latlon = np.column_stack([rm.lat, rm.lon]).astype(np.float64)
    logged: list[str] = []

    def log(path: str, *what) -> None:
        stream.log(path, *what, static=True)
        logged.append(path)

    labels = N <= max_labels and E <= max_labels
    log(ent.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP)          # ENU
    _log_nodes(log, rm, meta, enu, latlon, max_labels)
    _log_edges(log, rm, use, att, enu, latlon, max_labels)
    _log_key_labels(log, route, sample, att, enu)
    log_world(log, world_of(rm), rm.origin, up=float(np.median(rm.up)) if N else 0.0)
    _log_heuristic(log, route, meta, enu, latlon)
    if sample is not None:
        _log_sample(log, rm, sample, enu)
    _log_mixes(log, route)

    # per-edge stage policies (Eq. V_k - lvl1) on the stage timeline, in bulk
    edges = list(range(E)) if policy_edges is None else [int(e) for e in policy_edges]
    for e, name in zip(edges, ent.edge_names(rm, edges)):
        _log_policy(stream, route, e, name, logged)

    messages = _plan_messages(route, sample, len(edges), labels, max_labels)
    _log_events(stream, messages)
    logged.append(ent.EVENTS)
    return logged, messages, labels


def _log_nodes(log, rm, meta, enu: np.ndarray, latlon: np.ndarray, max_labels: int) -> None:
    """Roadmap nodes in 3D and on the map; start/goal coloured, labels within the limit."""
    N = int(rm.n_nodes)
    ids = rm.node_ids
    colors = np.tile(np.asarray(ent.NODE_COLOR, dtype=np.uint8), (N, 1))
    colors[int(rm.start)] = ent.START_COLOR
    colors[int(rm.goal)] = ent.GOAL_COLOR
    if N <= max_labels:
        node_labels = [str(n) for n in ids]
    else:
        keep = {int(rm.start), int(rm.goal)}
        for p in meta.paths:
            keep.update(int(i) for i in p)
        node_labels = [str(ids[i]) if i in keep else "" for i in range(N)]
    shrink = min(1.0, math.sqrt(100.0 / max(N, 1)))       # dense roadmaps: smaller dots
    log(ent.WORLD_NODES, rr.Points3D(enu, colors=colors, radii=_ui(max(1.0, 4.0 * shrink)),
                                     labels=node_labels, show_labels=N <= SHOWN_NODE_LABELS))
    log(ent.MAP_NODES, rr.GeoPoints(lat_lon=latlon, colors=colors,
                                    radii=_ui(max(1.0, 5.0 * shrink))))


def _log_edges(log, rm, use: np.ndarray, att: np.ndarray, enu: np.ndarray,
               latlon: np.ndarray, max_labels: int) -> None:
    """Edges coloured/widened by P(use), labelled P(use)/P(att); attack markers at midpoints
    (Eq. MGZS-sol: ``meta.edge_usage``, ``meta.attack_marginals``)."""
    E = int(rm.n_edges)
    tail = np.asarray(rm.tail, dtype=np.int64)
    head = np.asarray(rm.head, dtype=np.int64)
    ecolors = ent.color_ramp(use)
    ewidth = _ui(1.0 + 4.0 * np.clip(use, 0, 1))
    strips = np.stack([enu[tail], enu[head]], axis=1)
    geo = np.stack([latlon[tail], latlon[head]], axis=1)
    edge_labels = None
    if E <= max_labels:
        edge_labels = [f"{rm.edge_nodes(e)[0]}-{rm.edge_nodes(e)[1]} P(use)={use[e]:.3f} "
                       f"P(att)={att[e]:.3f}" for e in range(E)]
    log(ent.WORLD_EDGES, rr.LineStrips3D(strips, colors=ecolors, radii=ewidth, labels=edge_labels,
                                         show_labels=False))     # hover; key ones: labels
    log(ent.MAP_EDGES, rr.GeoLineStrings(lat_lon=geo, colors=ecolors, radii=ewidth))
    hit = np.flatnonzero(att > _EPS)
    mid = 0.5 * (enu[tail[hit]] + enu[head[hit]])
    mid_geo = 0.5 * (latlon[tail[hit]] + latlon[head[hit]])
    hit_labels = [f"P(att)={att[e]:.3f}" for e in hit]
    log(ent.WORLD_ATTACKS, rr.Points3D(mid, colors=np.tile(ent.ATTACK_COLOR, (len(hit), 1)),
                                       radii=_ui(3.0 + 9.0 * att[hit]), labels=hit_labels,
                                       show_labels=False))
    log(ent.MAP_ATTACKS, rr.GeoPoints(lat_lon=mid_geo, colors=np.tile(ent.ATTACK_COLOR,
                                      (len(hit), 1)), radii=_ui(3.0 + 9.0 * att[hit])))


def label_points(a: np.ndarray, b: np.ndarray, fractions=(0.5, 0.3, 0.7, 0.2, 0.8)) -> np.ndarray:
    """Where to label each segment ``a[i]``-``b[i]``: at its midpoint unless a label already placed
    is nearer than a third of the median segment length; then the first of ``fractions`` along
    it that keeps that distance (else the farthest one), so labels of adjacent edges (which
    share an end) do not sit on each other."""
    a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
    if len(a) == 0:
        return a
    gap = float(np.median(np.linalg.norm(b - a, axis=1))) / 3.0
    out = np.empty_like(a)
    if not gap > 0:
        out[:] = 0.5 * (a + b)
        return out
    grid: dict[tuple, list] = {}            # placed labels by cell of side ``gap``

    def nearest(p: np.ndarray) -> float:
        cx, cy, cz = (int(c) for c in np.floor(p / gap))
        near = [q for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                for q in grid.get((cx + dx, cy + dy, cz + dz), ())]
        return min((float(np.linalg.norm(p - q)) for q in near), default=np.inf)

    for i in range(len(a)):
        best, best_d = None, -1.0
        for f in fractions:
            p = a[i] + f * (b[i] - a[i])
            d = nearest(p)
            if d >= gap:
                best = p
                break
            if d > best_d:
                best, best_d = p, d
        out[i] = best
        grid.setdefault(tuple(int(c) for c in np.floor(best / gap)), []).append(best)
    return out


def _log_key_labels(log, route, sample, att: np.ndarray, enu: np.ndarray) -> None:
    """The labels shown in 3D (``world/roadmap/labels``): the ids of the nodes of the path to
    fly (when node ids are hover-only, i.e. more than ``SHOWN_NODE_LABELS`` nodes), and P(att) at
    the midpoint of each attacked edge (Eq. MGZS-sol's marginals). Every other label
    (P(use)/P(att) of every edge, node ids) stays for hover only, so big roadmaps stay readable."""
    rm = route.roadmap
    ids = rm.node_ids
    pts, labels, colors = [], [], []
    if rm.n_nodes > SHOWN_NODE_LABELS:
        path = ([int(i) for i in sample.node_indices] if sample is not None
                else [int(i) for i in route.meta.heuristic_path])
        for i in dict.fromkeys([int(rm.start)] + path + [int(rm.goal)]):
            what = "start " if i == rm.start else ("goal " if i == rm.goal else "")
            pts.append(enu[i])
            labels.append(f"{what}{ids[i]}")
            colors.append(ent.START_COLOR if i == rm.start else
                          ent.GOAL_COLOR if i == rm.goal else ent.SAMPLED_COLOR)
    hit = np.flatnonzero(att > _EPS)
    for e, at in zip(hit.tolist(), label_points(enu[rm.tail[hit]], enu[rm.head[hit]])):
        pts.append(at)
        labels.append(f"P(att)={att[e]:.2f}")          # which edge: hover, the bars' list
        colors.append(ent.ATTACK_COLOR)
    log(ent.WORLD_LABELS, rr.Points3D(np.asarray(pts, dtype=float).reshape(-1, 3),
                                      colors=np.asarray(colors, dtype=np.uint8).reshape(-1, 4),
                                      radii=_ui(1.5), labels=labels, show_labels=True))


def _log_heuristic(log, route, meta, enu: np.ndarray, latlon: np.ndarray) -> None:
    """Algorithm 1's path in 3D (labelled with L_SEA) and on the map."""
    h = np.asarray(meta.heuristic_path, dtype=np.int64)
    h_label = (f"Algorithm 1: {_fmt_path(route.heuristic_path, 12)} "
               f"(L_SEA={route.heuristic_value:.6g})")
    log(ent.WORLD_HEURISTIC, rr.LineStrips3D([enu[h]], colors=[ent.HEURISTIC_COLOR],
                                             radii=_ui(2.0), labels=[h_label],
                                             show_labels=False))
    log(ent.MAP_HEURISTIC, rr.GeoLineStrings(lat_lon=[latlon[h]], colors=[ent.HEURISTIC_COLOR],
                                             radii=_ui(2.0)))


def _log_mixes(log, route) -> None:
    """The mixed strategies (Eq. MGZS-sol): bar charts of the path/attack mixes + legend."""
    routes = route.routes
    attacks = route.attacks
    log(ent.ROUTE_PATHS, rr.BarChart(np.asarray([q for _, q in routes], dtype=float),
                                     color=ent.USE_HIGH))
    log(ent.ROUTE_ATTACKS, rr.BarChart(np.asarray([q for _, q in attacks], dtype=float),
                                       color=ent.ATTACK_COLOR))
    log(ent.ROUTE_LEGEND, rr.TextDocument(_legend(route, routes, attacks),
                                          media_type=rr.MediaType.MARKDOWN))


def _plan_messages(route, sample, n_policy: int, labels: bool, max_labels: int) -> list[str]:
    """The plan's event messages: summary, Algorithm 1, policy coverage, labels, sample."""
    rm, meta = route.roadmap, route.meta
    E, N = int(rm.n_edges), int(rm.n_nodes)
    ids = rm.node_ids
    messages = [f"plan '{rm.name}': {N} nodes, {E} edges, {ids[rm.start]} -> {ids[rm.goal]}; "
                f"W_NE = {route.value:.10g} (solver {route.solver}), attack budget "
                f"{meta.budget}",
                f"Algorithm 1: {_fmt_path(route.heuristic_path, 12)}, L_SEA = "
                f"{route.heuristic_value:.10g}"]
    if n_policy == E:
        messages.append(f"stage policies logged for all {E} edges")
    else:
        messages.append(f"stage policies logged for {n_policy} of {E} edges (those with "
                        "non-zero use or attack probability; the roadmap has more than "
                        "the per-edge logging limit)")
    if not labels:
        messages.append(f"labels only on nodes of the mixed route ({N} nodes / {E} edges exceed "
                        f"the label limit {max_labels})")
    if sample is not None:
        messages.append(f"sampled path: {_fmt_path(sample.nodes, 12)} "
                        f"(P = {sample.probability:.6g})")
    return messages


def _log_events(stream: rr.RecordingStream, messages: list[str]) -> None:
    """The messages as INFO text logs at stage 0 of the stage timeline (bulk, so the stream's
    own clock is left alone)."""
    stream.send_columns(ent.EVENTS, indexes=[rr.TimeColumn(ent.STAGE_TIMELINE,
                                                           sequence=[0] * len(messages))],
                        columns=rr.TextLog.columns(text=messages, level=["INFO"] * len(messages)))


def _log_sample(log, rm, sample, enu: np.ndarray) -> None:
    nodes = np.asarray(sample.node_indices, dtype=np.int64)
    label = f"sampled: {_fmt_path(sample.nodes, 12)} (P={sample.probability:.4g})"
    log(ent.WORLD_SAMPLED, rr.LineStrips3D([enu[nodes]], colors=[ent.SAMPLED_COLOR],
                                           radii=_ui(2.5), labels=[label], show_labels=False))
    pts, geo = [], []
    for j, (e, rev) in enumerate(zip(sample.edges, sample.reversed)):
        a, b = (int(rm.head[e]), int(rm.tail[e])) if rev else (int(rm.tail[e]), int(rm.head[e]))
        K = int(rm.stages[e])
        t = np.linspace(0.0, 1.0, K + 1)[:, None]
        seg = enu[a] + t * (enu[b] - enu[a])
        lat, lon, _alt = rm.stage_waypoints(int(e), reverse=bool(rev))
        ll = np.column_stack([np.asarray(lat, float), np.asarray(lon, float)])
        start = 0 if j == 0 else 1          # shared node between consecutive edges once
        pts.append(seg[start:])
        geo.append(ll[start:])
    pts_a = np.concatenate(pts) if pts else np.zeros((0, 3))
    geo_a = np.concatenate(geo) if geo else np.zeros((0, 2))
    log(ent.MAP_SAMPLED, rr.GeoLineStrings(lat_lon=[geo_a], colors=[ent.SAMPLED_COLOR],
                                           radii=_ui(2.5)))
    log(ent.WORLD_WAYPOINTS, rr.Points3D(pts_a, colors=[ent.SAMPLED_COLOR], radii=_ui(2.0)))
    log(ent.MAP_WAYPOINTS, rr.GeoPoints(lat_lon=geo_a, colors=[ent.SAMPLED_COLOR],
                                        radii=_ui(3.0)))


def _legend(route, routes, attacks) -> str:
    # the bar charts' names (rerun 0.41's BarChart has none): first a list, which wraps in a
    # narrow panel, then the tables with every digit
    lines = [f"**Secure mixed route: W_NE = {route.value:.6g}**", "",
             "**P(path)**, bar = path:", ""]
    lines += [f"- **{i}**: P={q:.3f}, {_fmt_path(p, 16).replace(' -> ', ' → ')}"
              for i, (p, q) in enumerate(routes)]
    lines += ["", "**P(attack set)**, bar = attacked edges:", ""]
    lines += [f"- **{i}**: P={q:.3f}, {', '.join(f'{u}-{v}' for u, v in a)}"
              for i, (a, q) in enumerate(attacks)]
    lines += ["", "### route/paths (defender): bar = path", "", "| bar | path | P(path) |",
              "|---|---|---|"]
    lines += [f"| {i} | {_fmt_path(p)} | {q:.6f} |" for i, (p, q) in enumerate(routes)]
    lines += ["", "### route/attacks (attacker): bar = attacked edges", "",
              "| bar | attacked edges | P(attack) |", "|---|---|---|"]
    lines += [f"| {i} | {', '.join(f'{u}-{v}' for u, v in a)} | {q:.6f} |"
              for i, (a, q) in enumerate(attacks)]
    lines += ["", f"Exact: W_NE = {route.value:.10g}; Algorithm 1: "
              f"{_fmt_path(route.heuristic_path)}, L_SEA = {route.heuristic_value:.10g}"]
    return "\n".join(lines)


def _log_policy(stream: rr.RecordingStream, route, e: int, name: str, logged: list[str]) -> None:
    g = route.edge_game(e)
    K = int(g.stages)
    u, v = route.roadmap.edge_nodes(e)
    stages = rr.TimeColumn(ent.STAGE_TIMELINE, sequence=np.arange(1, K + 1, dtype=np.int64))
    for series, data, color, label in (
            ("defend", g.defend, ent.DEFEND_COLOR, "P(defend)"),
            ("attack", g.attack, ent.ATTACK_COLOR, "P(attack)"),
            ("value", g.values, ent.VALUE_COLOR, "V_k")):
        path = ent.policy_entity(name, series)
        index = stages if series != "value" else rr.TimeColumn(
            ent.STAGE_TIMELINE, sequence=np.arange(0, K + 1, dtype=np.int64))
        stream.log(path, rr.SeriesLines(colors=[color], names=[f"{u}-{v} {label}"]), static=True)
        stream.send_columns(path, indexes=[index],
                            columns=rr.Scalars.columns(scalars=np.asarray(data, dtype=float)))
        logged.append(path)
