"""Entity paths, timelines and colours of secure-route recordings, in one place.

Everything that writes a recording (``replay.recorder`` for plans, the flight recorder for
sorties) and everything that reads one back (``replay.summary``, tests) names entities through
this module, so the layout of a recording is defined once:

=============================  ====================================================================
``world/roadmap/nodes``        Points3D, local ENU metres, labels = node ids
``world/roadmap/edges``        LineStrips3D, colour/width = defender's P(use), label P(use)/P(att)
``world/roadmap/attacks``      Points3D at edge midpoints, size = attacker's P(attack)
``world/roadmap/heuristic``    LineStrips3D, Algorithm 1's path (L_SEA)
``world/roadmap/sampled``      LineStrips3D, the path drawn to fly (+ ``/waypoints``: stage points)
``world/roadmap/labels``       Points3D, the only labels shown: flown path's nodes, P(att) of the
                               attacked edges; every other label is for hover only
``world/area``, ``/no_fly``    LineStrips3D, the world's area and no-fly zones (replay.world_log)
``world/threats``              LineStrips3D, threat reach circles (+ ``/sites``); ``world/rally``
``map/...``                    the same as GeoPoints / GeoLineStrings (WGS84)
``route/paths``                BarChart, P(path) of the secure mixed route (Eq. MGZS-sol)
``route/attacks``              BarChart, P(attack set)
``route/legend``               TextDocument: which bar is which path / attack set
``policy/<u>-<v>/defend``      Scalars on the ``stage`` timeline: y_k*[D], k = 1..K_e
``policy/<u>-<v>/attack``      Scalars: z_k*[A], k = 1..K_e
``policy/<u>-<v>/value``       Scalars: V_k, k = 0..K_e (Eq. V_k - lvl1)
``events``                     TextLog (flights: every FlightEvent, ATTACK = ERROR, DETECTED = WARN)
=============================  ====================================================================

Flight recordings (``replay.flight``) add, on the ``flight_time`` (duration s) and ``stage``
(global stage counter along the flown path, 1 = first stage) timelines:

================================  =================================================================
``world/vehicle``                 Points3D, the vehicle (ENU m; ``/trail/<n>``: LineStrips3D pieces)
``world/flight/stage``            LineStrips3D, the stage leg being flown, label edge + k
``world/flight/attacks``          Points3D, where attacks were reported (``/detections`` likewise)
``map/vehicle``, ``map/flight/…`` the same as GeoPoints / GeoLineStrings
``flight/defend``                 Scalars, P(defend) of the policy in force, y_k*(l)
``flight/countermeasure``         Scalars 0/1, each countermeasure switch commanded
``flight/switches``               TextLog, each switch: command and ack
``flight/stages``                 TextLog, each stage: edge, k, P(defend), decision, outcome, cost
``flight/cost``                   Scalars, running cost (field accounting)
``flight/summary``                TextDocument, the flight's result
``simulation/...``                Monte Carlo (``replay.simulation``), ``sortie`` timeline
================================  =================================================================
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "STAGE_TIMELINE", "FLIGHT_TIMELINE", "APPLICATION_ID",
    "WORLD", "WORLD_NODES", "WORLD_EDGES", "WORLD_ATTACKS", "WORLD_HEURISTIC", "WORLD_SAMPLED",
    "WORLD_WAYPOINTS", "WORLD_VEHICLE", "WORLD_LABELS", "WORLD_AREA", "WORLD_NO_FLY",
    "WORLD_THREATS", "WORLD_THREAT_SITES", "WORLD_RALLY", "MAP_AREA", "MAP_NO_FLY", "MAP_THREATS",
    "MAP_THREAT_SITES", "MAP_RALLY", "AREA_COLOR", "NO_FLY_COLOR", "THREAT_COLOR", "RALLY_COLOR",
    "MAP", "MAP_NODES", "MAP_EDGES", "MAP_ATTACKS", "MAP_HEURISTIC", "MAP_SAMPLED",
    "MAP_WAYPOINTS", "MAP_VEHICLE",
    "ROUTE", "ROUTE_PATHS", "ROUTE_ATTACKS", "ROUTE_LEGEND", "POLICY", "EVENTS", "FLIGHT",
    "POLICY_SERIES", "edge_names", "policy_entity",
    "WORLD_TRAIL", "MAP_TRAIL", "WORLD_STAGE", "MAP_STAGE", "WORLD_FLIGHT_ATTACKS",
    "WORLD_FLIGHT_DETECTIONS", "MAP_FLIGHT_ATTACKS", "MAP_FLIGHT_DETECTIONS", "FLIGHT_DEFEND",
    "FLIGHT_SWITCH", "FLIGHT_SWITCH_REPORTED", "FLIGHT_SWITCH_LATENCY", "FLIGHT_SWITCHES", "FLIGHT_STAGES", "FLIGHT_COST", "FLIGHT_SUMMARY",
    "SORTIE_TIMELINE", "SIMULATION", "SIM_HISTOGRAM", "SIM_EMPIRICAL", "SIM_WE", "SIM_COSTS",
    "SIM_MEAN", "SIM_SUMMARY", "trail_entity", "VEHICLE_COLOR", "DETECT_COLOR", "SWITCH_COLOR",
    "COST_COLOR",
    "color_ramp", "USE_LOW", "USE_HIGH", "ATTACK_COLOR", "HEURISTIC_COLOR", "SAMPLED_COLOR",
    "NODE_COLOR", "START_COLOR", "GOAL_COLOR", "DEFEND_COLOR", "VALUE_COLOR",
]

APPLICATION_ID = "secure-route"
STAGE_TIMELINE = "stage"              # sequence k of an edge-game (k = 0..K_e)
FLIGHT_TIMELINE = "flight_time"       # duration since take-off (flight recorder)

WORLD = "world"
WORLD_NODES = "world/roadmap/nodes"
WORLD_EDGES = "world/roadmap/edges"
WORLD_ATTACKS = "world/roadmap/attacks"
WORLD_HEURISTIC = "world/roadmap/heuristic"
WORLD_SAMPLED = "world/roadmap/sampled"
WORLD_WAYPOINTS = "world/roadmap/sampled/waypoints"
WORLD_VEHICLE = "world/vehicle"
WORLD_LABELS = "world/roadmap/labels"
WORLD_AREA = "world/area"
WORLD_NO_FLY = "world/no_fly"
WORLD_THREATS = "world/threats"
WORLD_THREAT_SITES = "world/threats/sites"
WORLD_RALLY = "world/rally"

MAP = "map"
MAP_NODES = "map/roadmap/nodes"
MAP_EDGES = "map/roadmap/edges"
MAP_ATTACKS = "map/roadmap/attacks"
MAP_HEURISTIC = "map/roadmap/heuristic"
MAP_SAMPLED = "map/roadmap/sampled"
MAP_WAYPOINTS = "map/roadmap/sampled/waypoints"
MAP_VEHICLE = "map/vehicle"
MAP_AREA = "map/area"
MAP_NO_FLY = "map/no_fly"
MAP_THREATS = "map/threats"
MAP_THREAT_SITES = "map/threats/sites"
MAP_RALLY = "map/rally"

ROUTE = "route"
ROUTE_PATHS = "route/paths"
ROUTE_ATTACKS = "route/attacks"
ROUTE_LEGEND = "route/legend"
POLICY = "policy"
EVENTS = "events"
FLIGHT = "flight"                     # root of the flight recorder's panels

POLICY_SERIES = ("defend", "attack", "value")

# -- flight recordings (replay.flight) ----------------------------------------------------------
WORLD_TRAIL = "world/vehicle/trail"
MAP_TRAIL = "map/vehicle/trail"
WORLD_STAGE = "world/flight/stage"
MAP_STAGE = "map/flight/stage"
WORLD_FLIGHT_ATTACKS = "world/flight/attacks"
WORLD_FLIGHT_DETECTIONS = "world/flight/detections"
MAP_FLIGHT_ATTACKS = "map/flight/attacks"
MAP_FLIGHT_DETECTIONS = "map/flight/detections"
FLIGHT_DEFEND = "flight/defend"
FLIGHT_SWITCH = "flight/countermeasure"
#: the countermeasure state the vehicle itself reported (RELAY_STATUS / SERVO_OUTPUT_RAW), at
#: the first report of each stage's commanded state, and that stage's measured switch latency
FLIGHT_SWITCH_REPORTED = "flight/countermeasure_reported"
FLIGHT_SWITCH_LATENCY = "flight/switch_latency_ms"
FLIGHT_SWITCHES = "flight/switches"
FLIGHT_STAGES = "flight/stages"
FLIGHT_COST = "flight/cost"
FLIGHT_SUMMARY = "flight/summary"

# -- simulation recordings (replay.simulation) --------------------------------------------------
SORTIE_TIMELINE = "sortie"            # sortie number 1..N of a Monte Carlo batch
SIMULATION = "simulation"
SIM_HISTOGRAM = "simulation/cost_histogram"
SIM_EMPIRICAL = "simulation/edges/empirical"
SIM_WE = "simulation/edges/w_e"
SIM_COSTS = "simulation/sortie_cost"
SIM_MEAN = "simulation/running_mean"
SIM_SUMMARY = "simulation/summary"


def trail_entity(root: str, piece: int) -> str:
    """``<root>/<piece>`` (zero-padded): one piece of the vehicle's trail (``WORLD_TRAIL`` or
    ``MAP_TRAIL``). Pieces hold a bounded number of points, so a trail is never re-logged whole."""
    return f"{root}/{int(piece):05d}"

# -- colours (RGBA, sRGB) -------------------------------------------------------------------------
USE_LOW = (90, 90, 100, 255)          # an edge the defender never uses
USE_HIGH = (40, 200, 255, 255)        # an edge on every path of the mix
ATTACK_COLOR = (255, 60, 40, 200)
HEURISTIC_COLOR = (255, 170, 0, 255)
SAMPLED_COLOR = (230, 60, 230, 255)
NODE_COLOR = (230, 230, 230, 255)
START_COLOR = (60, 220, 90, 255)
GOAL_COLOR = (255, 215, 0, 255)
DEFEND_COLOR = (40, 200, 255, 255)
VALUE_COLOR = (200, 200, 200, 255)
VEHICLE_COLOR = (255, 255, 255, 255)
DETECT_COLOR = (255, 200, 0, 230)
SWITCH_COLOR = (40, 220, 120, 255)
COST_COLOR = (255, 140, 60, 255)
AREA_COLOR = (110, 200, 120, 255)     # the world's area (inclusion polygon)
NO_FLY_COLOR = (255, 70, 70, 255)     # no-fly zones
THREAT_COLOR = (170, 130, 255, 255)   # threat reach circles and sites
RALLY_COLOR = (60, 220, 90, 255)


def _escape(part: str) -> str:
    import rerun as rr

    return str(rr.escape_entity_path_part(part))


def edge_names(roadmap, edges: Sequence[int] | None = None) -> tuple[str, ...]:
    """Entity-path part ``"<u>-<v>"`` of edges of ``roadmap``, escaped for rerun.

    Node ids are written as in the roadmap file (``str(id)``); characters rerun reserves
    (``/``, spaces, ``:`` ...) are escaped. Two edges whose names would coincide (ids that
    themselves contain ``-``) get ``~<edge index>`` appended, so every name is unique.

    Parameters
    ----------
    roadmap : planner.roadmap.Roadmap
    edges : edge indices (default: every edge, file order).

    Returns
    -------
    tuple of str, one per requested edge.
    """
    ids = roadmap.node_ids
    tail = np.asarray(roadmap.tail)
    head = np.asarray(roadmap.head)
    sel = range(len(tail)) if edges is None else [int(e) for e in edges]

    def raw(e: int) -> str:
        return f"{ids[int(tail[e])]}-{ids[int(head[e])]}"

    clash: set[str] = set()
    if any("-" in str(n) for n in ids):          # only then can two names coincide
        seen: set[str] = set()
        for e in range(len(tail)):
            name = raw(e)
            (clash if name in seen else seen).add(name)
    out = []
    for e in sel:
        name = raw(e)
        out.append(_escape(f"{name}~{e}" if name in clash else name))
    return tuple(out)


def policy_entity(edge_name: str, series: str) -> str:
    """``policy/<u>-<v>/<series>`` for a name from :func:`edge_names`.

    ``series`` is ``"defend"`` (y_k*[D]), ``"attack"`` (z_k*[A]) or ``"value"`` (V_k).
    """
    if series not in POLICY_SERIES:
        raise ValueError(f"policy series must be one of {POLICY_SERIES}, got {series!r}")
    return f"{POLICY}/{edge_name}/{series}"


def color_ramp(values: Sequence[float] | np.ndarray, *, low: Sequence[int] = USE_LOW,
               high: Sequence[int] = USE_HIGH, vmin: float = 0.0,
               vmax: float = 1.0) -> np.ndarray:
    """Linear RGBA colour ramp from ``low`` (at ``vmin``) to ``high`` (at ``vmax``).

    Values outside ``[vmin, vmax]`` are clipped; NaN maps to ``low``.

    Parameters
    ----------
    values : (N,) numbers, e.g. the defender's edge usage P(e on the flown path).
    low, high : RGBA (or RGB) 0..255.
    vmin, vmax : the values mapped to ``low`` and ``high``.

    Returns
    -------
    (N, 4) uint8 array.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    span = float(vmax) - float(vmin)
    t = np.zeros_like(v) if span <= 0 else (v - float(vmin)) / span
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)[:, None]
    lo = np.asarray(tuple(low) + (255,) * (4 - len(low)), dtype=float)
    hi = np.asarray(tuple(high) + (255,) * (4 - len(high)), dtype=float)
    return np.rint(lo + t * (hi - lo)).astype(np.uint8)
