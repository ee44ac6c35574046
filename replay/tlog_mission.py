"""The mission a telemetry log flew, rebuilt from its items, stage by stage.

``mission_from_items(items, roadmap=...)`` matches the mission's waypoints to the roadmap's stage
waypoints (:meth:`planner.roadmap.Roadmap.stage_waypoints`: the K_e + 1 boundaries of each edge,
in either direction on undirected roadmaps), so that every leg gets the same (path_index, edge,
stage) as in :func:`mission.link.items.build_mission` and the live recording. Without a roadmap every
waypoint leg is one stage of its own pseudo-edge (``edge = -1``, nodes ``wp<seq>``).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from mission.link.items import (DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO, NAV_LAND,
                           NAV_LOITER_UNLIM, NAV_RTL, NAV_TAKEOFF, NAV_WAYPOINT, Actuator, Mission,
                           MissionItem, StageRef, is_nav_command)
from mission.link.items import FRAME_GLOBAL_INT
from planner.geo import geodetic_to_local

from .errors import ReplayError

__all__ = ["mission_from_items", "infer_actuator", "parse_actuator_spec", "SWITCH_COMMANDS",
           "MATCH_TOLERANCE", "Command", "command_text", "command_params", "ack_name", "off_leg"]

SWITCH_COMMANDS = (DO_SET_RELAY, DO_SET_SERVO, DO_SET_ACTUATOR)
MATCH_TOLERANCE = 2.5           # m, waypoint to stage boundary (float MISSION_ITEM: ~1 m)
ALT_TOLERANCE = 2.0             # m, altitude (relative frames only)
_NAV_SPLINE = 82
_RELATIVE_FRAMES = (3, 6)       # MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)
_GLOBAL_FRAMES = (0, 5)         # MAV_FRAME_GLOBAL(_INT): AMSL
_ENDS = {NAV_LAND: "land", NAV_RTL: "rtl", NAV_LOITER_UNLIM: "loiter"}
_RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
            5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
            9: "COMMAND_UNSUPPORTED_MAV_FRAME"}
_NAMES = {DO_SET_RELAY: "DO_SET_RELAY", DO_SET_SERVO: "DO_SET_SERVO",
          DO_SET_ACTUATOR: "DO_SET_ACTUATOR"}
_DEG = math.pi / 180.0 * 6378137.0


def parse_actuator_spec(spec: str | Actuator | None) -> Actuator | None:
    """``relay:N`` | ``servo:CH[:ON:OFF]`` | ``actuator:N`` -> Actuator (as ``fly --actuator``).

    Raises
    ------
    ReplayError
        Not one of these forms.
    """
    from mission.link.items import parse_actuator

    try:
        return parse_actuator(spec)
    except Exception as exc:  # MissionError from the parser or Actuator's own checks
        raise ReplayError(" ".join(str(exc).split())) from None


def infer_actuator(command: int, params: Sequence[float]) -> Actuator:
    """The countermeasure a DO_SET_RELAY / DO_SET_SERVO / DO_SET_ACTUATOR drives, with the
    default on/off values of ``fly --actuator`` (relay 1/0, servo 1900/1100, actuator +1/-1)."""
    if command == DO_SET_RELAY:
        return Actuator("relay", max(0, int(params[0])), 1.0, 0.0)
    if command == DO_SET_SERVO:
        return Actuator("servo", max(1, int(params[0])), 1900.0, 1100.0)
    index = next((i + 1 for i, v in enumerate(params[:6]) if np.isfinite(v)), 1)
    return Actuator("actuator", index, 1.0, -1.0)


def _stage_items(items: Sequence[MissionItem], home_item: bool) -> tuple[Any, list]:
    """(the point the first leg starts from, the waypoints that end legs)."""
    nav = [it for it in items if it.command in (NAV_WAYPOINT, _NAV_SPLINE)]
    takeoff = next((it for it in items if it.command == NAV_TAKEOFF), None)
    if takeoff is not None:
        return takeoff, [it for it in nav if it.seq > takeoff.seq]
    if home_item and items:
        return items[0], [it for it in nav if it.seq > 0]
    return (nav[0], nav[1:]) if nav else (None, [])


def _do_items(items: Sequence[MissionItem], keys: dict) -> dict:
    """(path_index, stage) -> seq of the countermeasure DO item right before its waypoint."""
    out = {}
    for key, seq in keys.items():
        if seq > 0 and items[seq - 1].command in SWITCH_COMMANDS:
            out[key] = seq - 1
    return out


def mission_from_items(items: Sequence[MissionItem], *, roadmap: Any = None,
                       home_item: bool = True, actuator: Actuator | None = None,
                       tolerance: float = MATCH_TOLERANCE, source: str = "tlog"
                       ) -> tuple[Mission, tuple]:
    """A :class:`mission.link.items.Mission` (with its seq -> (edge, stage) map) from uploaded items.

    Parameters
    ----------
    items : the mission's items, seq = index.
    roadmap : planner.roadmap.Roadmap to match the waypoints against (None: legs are stages).
    home_item : item 0 is home (ArduPilot), not a leg.
    actuator : the countermeasure (default: inferred from the mission's DO items, else relay 0).
    tolerance : metres between a waypoint and the stage boundary it stands for.
    source : file name for error messages.

    Returns
    -------
    (Mission, node names along the path)

    Raises
    ------
    ReplayError
        No waypoints; with a roadmap, waypoints that do not follow its stage boundaries.

    References
    ----------
    Section III (stages K_e of an edge: K_e equal parts flown between consecutive waypoints).
    """
    items = tuple(items)
    first, wps = _stage_items(items, home_item)
    if first is None or not wps:
        raise ReplayError(f"{source}: the mission has no waypoints to fly (no stages)")
    dos = [it for it in items if it.command in SWITCH_COMMANDS]
    if actuator is None:
        actuator = (infer_actuator(dos[0].command, dos[0].params) if dos
                    else Actuator("relay", 0, 1.0, 0.0))
    end = _ENDS.get(items[-1].command, "none")
    origin_alt = float(roadmap.origin[2]) if roadmap is not None else (
        float(items[0].z) if home_item and items[0].frame in _GLOBAL_FRAMES else 0.0)
    home = (items[0].lat, items[0].lon, origin_alt) if home_item else (first.lat, first.lon,
                                                                      origin_alt)
    altitude = float(first.z) if first.command == NAV_TAKEOFF else 0.0
    if roadmap is None:
        names = tuple(f"wp{it.seq}" for it in [first] + wps)
        stage_of = {it.seq: StageRef(-1, 1, p) for p, it in enumerate(wps)}
        keys = {(p, 1): it.seq for p, it in enumerate(wps)}
        path, edges, rev = tuple(range(len(wps) + 1)), tuple([-1] * len(wps)), (False,) * len(wps)
    else:
        path, edges, rev, seqs = _match(roadmap, first, wps, tolerance, source)
        names = tuple(roadmap.node_ids[i] for i in path)
        stage_of, keys = {}, {}
        j = 0
        for p, e in enumerate(edges):
            for k in range(1, int(roadmap.stages[e]) + 1):
                stage_of[seqs[j]] = StageRef(int(e), k, p)
                keys[(p, k)] = seqs[j]
                j += 1
    mission = Mission(items, stage_of, keys, tuple(path), tuple(edges), home, altitude, end,
                      actuator, bool(dos), home_item, tuple(rev), _do_items(items, keys))
    return mission, names


def _match(rm: Any, first: MissionItem, wps: list, tol: float, source: str):
    """Walk the roadmap from the node at ``first``: each edge must consume its K_e waypoints."""
    origin = tuple(float(x) for x in rm.origin)
    lat = np.array([it.lat for it in wps])
    lon = np.array([it.lon for it in wps])
    we, wn = geodetic_to_local(lat, lon, np.zeros_like(lat), origin)
    walt = np.array([_rel_alt(it, origin[2]) for it in wps])
    starts = _start_nodes(rm, first, tol, source, origin)
    found, (i, node) = _walk_stages(_roadmap_adjacency(rm), _boundary_cache(rm, origin),
                                    (we, wn, walt), tol, starts)
    if found is not None:
        s, steps = found
        path = [s] + [n for _, _, n in steps]
        edges = [e for e, _, _ in steps]
        rev = [r for _, r, _ in steps]
        return path, edges, rev, [it.seq for it in wps]
    it = wps[min(i, len(wps) - 1)]
    raise ReplayError(f"{source}: the mission's waypoints do not follow roadmap '{rm.name}': "
                      f"waypoint seq {it.seq} ({it.lat:.7f}, {it.lon:.7f}) is no stage boundary "
                      f"of an edge from node {rm.node_ids[node]!r} (tolerance {tol:g} m)")


def _start_nodes(rm: Any, first: MissionItem, tol: float, source: str, origin: tuple) -> list:
    """Roadmap nodes within ``tol`` of the first waypoint, nearest first (else ReplayError)."""
    ne, nn = geodetic_to_local(np.asarray(rm.lat), np.asarray(rm.lon),
                               np.zeros(rm.n_nodes), origin)
    fe, fn = geodetic_to_local([first.lat], [first.lon], [0.0], origin)
    d0 = np.hypot(ne - fe[0], nn - fn[0])
    starts = [int(i) for i in np.argsort(d0) if d0[i] <= tol]
    if not starts:
        i = int(np.argmin(d0))
        raise ReplayError(f"{source}: the mission starts at ({first.lat:.7f}, {first.lon:.7f}), "
                          f"{d0[i]:.1f} m from the nearest node {rm.node_ids[i]!r} of roadmap "
                          f"'{rm.name}' (tolerance {tol:g} m): not a mission over this roadmap")
    return starts


def _roadmap_adjacency(rm: Any) -> dict[int, list]:
    """``node -> [(edge, reversed, next node)]``; both directions on undirected roadmaps."""
    adj: dict[int, list] = {}
    for e in range(rm.n_edges):
        a, b = int(rm.tail[e]), int(rm.head[e])
        adj.setdefault(a, []).append((e, False, b))
        if not rm.directed:
            adj.setdefault(b, []).append((e, True, a))
    return adj


def _boundary_cache(rm: Any, origin: tuple):
    """``(edge, reversed) -> (east, north, alt)`` of its K_e stage ends (start dropped), cached."""
    out: dict[tuple[int, bool], tuple] = {}

    def boundaries(e: int, r: bool):
        if (e, r) not in out:
            la, lo, al = rm.stage_waypoints(e, reverse=r)
            ee, nn_ = geodetic_to_local(la, lo, np.zeros_like(la), origin)
            out[(e, r)] = (ee[1:], nn_[1:], np.asarray(al)[1:])
        return out[(e, r)]
    return boundaries


def _walk_stages(adj: dict, boundaries, wpts: tuple, tol: float, starts: list):
    """Depth-first match of the waypoints to stage boundaries, from each start node in turn.

    Returns ``((start, [(edge, reversed, next node), ...]), deepest)`` on success, else
    ``(None, deepest)`` with ``deepest = [waypoint index, node]`` of the furthest partial match.
    """
    we, wn, walt = wpts
    n = len(we)
    deepest = [0, starts[0]]
    dead: set[tuple[int, int]] = set()
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 4 * n + 100))

    def walk(node: int, i: int) -> list | None:
        if i == n:
            return []
        if (node, i) in dead:
            return None
        if i >= deepest[0]:
            deepest[:] = [i, node]
        for e, r, nxt in adj.get(node, []):
            be, bn, ba = boundaries(e, r)
            K = len(be)
            if i + K > n:
                continue
            ok = np.hypot(we[i:i + K] - be, wn[i:i + K] - bn) <= tol
            alt_ok = np.isnan(walt[i:i + K]) | (np.abs(walt[i:i + K] - ba) <= ALT_TOLERANCE)
            if ok.all() and alt_ok.all():
                rest = walk(nxt, i + K)
                if rest is not None:
                    return [(e, r, nxt)] + rest
        dead.add((node, i))
        return None

    for s in starts:
        steps = walk(s, 0)
        if steps is not None:
            return (s, steps), deepest
    return None, deepest


def _rel_alt(it: MissionItem, origin_alt: float) -> float:
    """Altitude above the roadmap origin (= above home), NaN if the frame does not say."""
    if it.frame in _RELATIVE_FRAMES:
        return float(it.z)
    if it.frame in _GLOBAL_FRAMES:
        return float(it.z) - origin_alt
    return float("nan")


# -- countermeasure commands as the scheduler books them -------------------------------------------
def ack_name(code: int) -> str:
    """``MAV_RESULT_<NAME>`` of a wire code (as ``mission.link.results.MavResult.wire_name``)."""
    return f"MAV_RESULT_{_RESULTS[int(code)]}" if int(code) in _RESULTS else "UNKNOWN"


def command_text(command: int, params: tuple, actuator: Any) -> str:
    """``DO_SET_RELAY(0, 1)`` / ``DO_SET_ACTUATOR(param1=1)``: the scheduler's text of a
    countermeasure command."""
    name = _NAMES.get(int(command), f"MAV_CMD_{int(command)}")
    if int(command) == 187:
        i = actuator.index if actuator.kind == "actuator" else next(
            (j + 1 for j, v in enumerate(params[:6]) if np.isfinite(v)), 1)
        return f"{name}(param{i}={params[i - 1]:g})"
    return f"{name}({params[0]:g}, {params[1]:g})"


def command_params(msg: Any) -> tuple:
    """param1..param7 of a COMMAND_LONG, or of a COMMAND_INT (param1..4, x, y, z)."""
    if msg.get_type() == "COMMAND_INT":
        return tuple(float(v) for v in (msg.param1, msg.param2, msg.param3, msg.param4, msg.x,
                                        msg.y, msg.z))
    return tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8))


class Command:
    """A countermeasure command the GCS sent (with its retries) and what came of it."""

    def __init__(self, t: float, msg: Any, role: str, idx: int | None, actuator: Any):
        self.t, self.role, self.idx = t, role, idx
        self.command = int(msg.command)
        self.params = command_params(msg)
        self.key = (self.command, tuple(np.round(np.nan_to_num(self.params, nan=-9e9), 4)))
        self.text = command_text(self.command, self.params, actuator)
        value = self.params[actuator.index - 1] if self.command == 187 and \
            actuator.kind == "actuator" else self.params[1]
        self.on = bool(actuator.is_on(value))
        self.sends, self.last = 1, t
        self.ack: str | None = None
        self.seconds = math.nan
        self.mc_changed = False


def off_leg(items: Sequence[MissionItem], seq: int, pos: Sequence[float]) -> float:
    """Distance (m) from ``pos`` (lat, lon, alt relative) to the leg that ends at item ``seq``
    (previous NAV item with a position -> item ``seq``): the live scheduler's cross-check of
    MISSION_CURRENT against GLOBAL_POSITION_INT; NaN if unknown."""
    lat, lon, alt = (float(x) for x in pos[:3])
    prev = next((it for it in reversed(items[:seq]) if is_nav_command(it.command)
                 and (it.x or it.y)), None)
    if prev is None or not math.isfinite(lat):
        return math.nan
    b = items[seq]
    coslat = math.cos(math.radians(lat))

    def enu(it: MissionItem, z: float) -> tuple:
        return ((it.y / 1e7 - lon) * _DEG * coslat, (it.x / 1e7 - lat) * _DEG, z - alt)

    A = enu(prev, prev.z if prev.frame != FRAME_GLOBAL_INT else alt)
    B = enu(b, b.z)
    AB = [y - x for x, y in zip(A, B)]
    n2 = sum(c * c for c in AB)
    t = 0.0 if n2 == 0 else max(0.0, min(1.0, -sum(a * c for a, c in zip(A, AB)) / n2))
    return math.sqrt(sum((a + t * c) ** 2 for a, c in zip(A, AB)))
