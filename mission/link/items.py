"""Mission items from a sampled path, with the map from item ``seq`` to (edge, stage).

A path drawn from the secure mixed route (node indices of a :class:`planner.roadmap.Roadmap`) is
flown as one MAVLink mission of ``MISSION_ITEM_INT`` items:

====================  ==========================================================================
item                  what
====================  ==========================================================================
home (optional)       ``NAV_WAYPOINT`` at the start node, ``MAV_FRAME_GLOBAL_INT`` (AMSL); ArduPilot
                      treats item 0 as home and ignores what is uploaded there (``home_item=False``
                      for PX4, where item 0 is a normal item)
takeoff               ``NAV_TAKEOFF`` at the start node to the mission altitude
stage ends            per path edge ``e``: one ``NAV_WAYPOINT`` at the end of each of its ``K_e``
                      equally spaced stages; the leg flown *to* that item is stage ``k`` of ``e``
end action            ``NAV_LAND`` / ``NAV_RETURN_TO_LAUNCH`` (no position: frame 2, ``MAV_FRAME_MISSION``,
                      the only one PX4 takes it in) / ``NAV_LOITER_UNLIM`` at the goal
====================  ==========================================================================

With ``bake`` (one defend/no-defend boolean per stage), a DO item switching the countermeasure
(:class:`Actuator`) is inserted right before the flight leg of each stage, and an "off" item after
the last stage of every edge (so the last one also switches it off before the end action).

Altitudes: frame ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`` (6) is relative to home. Home is on the
ground at the start node and the terrain is taken flat at the roadmap origin altitude, so a
waypoint's relative altitude is the roadmap's "metres above the origin" and home is at the origin
altitude AMSL (the roadmap's geodesy convention, see :mod:`planner.geo`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

from planner.errors import MissionError, RoadmapError, TransferError

from mission.link.actuator import (AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4, DO_SET_ACTUATOR,  # noqa: F401
                                   DO_SET_RELAY, DO_SET_SERVO, Actuator, default_actuator,
                                   parse_actuator)

__all__ = [
    "MissionItem", "StageRef", "Actuator", "Mission", "build_mission", "check_capacity",
    "default_actuator", "END_ACTIONS", "FRAME_GLOBAL", "FRAME_GLOBAL_INT", "FRAME_MISSION", "FRAME_RELATIVE_ALT_INT",
    "NAV_WAYPOINT", "NAV_TAKEOFF", "NAV_LAND", "NAV_RTL", "NAV_LOITER_UNLIM", "DO_SET_RELAY",
    "DO_SET_SERVO", "DO_SET_ACTUATOR", "is_nav_command",
]

# MAVLink numbers used here (common.xml); kept as plain ints so this module needs no pymavlink.
FRAME_GLOBAL = 0
FRAME_GLOBAL_INT = 5
FRAME_MISSION = 2
FRAME_RELATIVE_ALT_INT = 6
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
#: the mission protocol's messages (a transfer, its verification download)
TRANSFER_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK",
                               "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST"})
NAV_RTL = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_LAST = 95

END_ACTIONS = {"land": NAV_LAND, "rtl": NAV_RTL, "loiter": NAV_LOITER_UNLIM}
NAN = float("nan")


def is_nav_command(command: int) -> bool:
    """True for ``MAV_CMD_NAV_*`` commands (ids below ``MAV_CMD_NAV_LAST`` = 95): they have a position."""
    return 0 < int(command) < NAV_LAST


@dataclass(frozen=True)
class MissionItem:
    """One ``MISSION_ITEM_INT`` (fields as in MAVLink; ``x``/``y`` are degrees * 1e7).

    NaN parameters mean "unchanged / default" (e.g. yaw), as in MAVLink; compare items with
    :func:`mission.link.mission_transfer.compare_items`, not ``==`` (NaN != NaN).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    @property
    def lat(self) -> float:
        """Latitude in degrees (``x / 1e7``)."""
        return self.x / 1e7

    @property
    def lon(self) -> float:
        """Longitude in degrees (``y / 1e7``)."""
        return self.y / 1e7

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)


@dataclass(frozen=True)
class StageRef:
    """Stage ``stage`` (1-based) of roadmap edge ``edge``, the ``path_index``-th edge of the path."""

    edge: int
    stage: int
    path_index: int


@dataclass(frozen=True)
class Mission:
    """A mission built from a path, and where each stage of the path sits in it.

    Attributes
    ----------
    items : the ``MISSION_ITEM_INT`` items, ``seq`` = index
    stage_of_seq : seq of the NAV_WAYPOINT that ENDS stage k of edge e -> StageRef (the leg flown
        while ``MISSION_CURRENT == seq`` is that stage; ``MISSION_ITEM_REACHED seq`` ends it)
    start_seq_of_stage : (path_index, stage) -> seq of the item whose flight leg is that stage
    do_seq_of_stage : (path_index, stage) -> seq of the baked DO item before that leg (baked only)
    path, edges, reversed : node indices, edge indices and per-edge direction (flown head -> tail)
    home : (lat, lon, alt AMSL) of home; altitude : takeoff altitude (m above home)
    end : "land" | "rtl" | "loiter"; actuator : the countermeasure; baked : DO items present
    """

    items: tuple[MissionItem, ...]
    stage_of_seq: dict[int, StageRef]
    start_seq_of_stage: dict[tuple[int, int], int]
    path: tuple[int, ...]
    edges: tuple[int, ...]
    home: tuple[float, float, float]
    altitude: float
    end: str
    actuator: Actuator
    baked: bool
    home_item: bool = True
    reversed: tuple[bool, ...] = ()
    do_seq_of_stage: dict[tuple[int, int], int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.items)

    @property
    def n_stages(self) -> int:
        return len(self.stage_of_seq)


def _path_nodes(path: Any) -> list[int]:
    nodes = getattr(path, "node_indices", path)
    try:
        out = [int(v) for v in nodes]
    except (TypeError, ValueError) as exc:
        raise MissionError(f"path must be a sequence of node indices, got {path!r}") from exc
    return out


def _deg7(v: float) -> int:
    return int(round(float(v) * 1e7))


def _path_edges(roadmap: Any, nodes: list[int]) -> tuple[list[int], list[bool]]:
    """The roadmap edges a walk of node indices takes, and whether each is flown head -> tail."""
    if len(nodes) < 2:
        raise MissionError(f"path needs at least two nodes (start and goal), got {len(nodes)}")
    n_nodes = len(roadmap.node_ids)
    for i, v in enumerate(nodes):
        if not 0 <= v < n_nodes:
            raise MissionError(f"path[{i}]: node index {v} out of range (roadmap has {n_nodes} nodes)")
    ids = roadmap.node_ids
    edges: list[int] = []
    rev: list[bool] = []
    for i, (u, v) in enumerate(zip(nodes[:-1], nodes[1:])):
        try:
            e = int(roadmap.edge_index(ids[u], ids[v]))
        except (RoadmapError, KeyError, ValueError, IndexError) as exc:
            raise MissionError(f"path[{i}]->path[{i + 1}]: no edge from node {ids[u]!r} to {ids[v]!r}") from exc
        edges.append(e)
        rev.append(int(roadmap.tail[e]) != u)
    return edges, rev


def _checked_bake(roadmap: Any, edges: list[int], bake: Sequence[Sequence[bool]]) -> list[list]:
    """``bake`` as lists, refused unless it has one entry of K_e decisions per path edge."""
    bake = [list(b) for b in bake]
    if len(bake) != len(edges):
        raise MissionError(f"bake has {len(bake)} entries, the path has {len(edges)} edges")
    for p, (e, b) in enumerate(zip(edges, bake)):
        if len(b) != int(roadmap.stages[e]):
            raise MissionError(f"bake[{p}] (edge {e}) has {len(b)} stages, the edge has {int(roadmap.stages[e])}")
    return bake


def build_mission(roadmap: Any, path: Any, *, end: str = "land", actuator: Actuator | None = None,
                  bake: Sequence[Sequence[bool]] | None = None, home_item: bool = True,
                  altitude: float | None = None, autopilot: int = AUTOPILOT_ARDUPILOT) -> Mission:
    """Mission items flying ``path`` over ``roadmap`` stage by stage.

    Parameters
    ----------
    roadmap : planner.roadmap.Roadmap
        Uses ``node_ids, lat, lon, alt, origin, stages, tail, head, directed, edge_index,
        stage_waypoints``.
    path : sequence of int or planner.route.SampledPath
        Node indices from start to goal (a ``SampledPath``'s ``node_indices`` are used).
    end : {"land", "rtl", "loiter"}
        Action at the goal: ``NAV_LAND`` there, ``NAV_RETURN_TO_LAUNCH``, or ``NAV_LOITER_UNLIM``.
    actuator : Actuator, optional
        The countermeasure switched by baked DO items; default :func:`default_actuator`.
    bake : sequence (one per path edge) of sequences of K_e booleans, optional
        Per-stage defend decisions y_k (e.g. drawn from the edge-game's equilibrium policy, Eq.
        (V_k - lvl1)); each becomes a DO item before the stage's leg, plus "off" after each edge.
    home_item : bool
        Put home as item 0 (ArduPilot). False for PX4.
    altitude : float, optional
        Takeoff altitude above home; default the start node's altitude above the origin.
    autopilot : int
        Only used to choose the default actuator (3 ArduPilot, 12 PX4).

    Returns
    -------
    Mission

    Raises
    ------
    MissionError
        Unknown end action, a path that is not a walk on the roadmap, a bad ``bake`` shape.

    References
    ----------
    The stages are those of the edge-game (Section III, "stages" K_e of an edge): stage k of edge
    e is the k-th of K_e equal parts of the edge, flown between two consecutive waypoints.
    """
    if end not in END_ACTIONS:
        raise MissionError(f"end action must be one of {', '.join(END_ACTIONS)}, got {end!r}")
    nodes = _path_nodes(path)
    edges, rev = _path_edges(roadmap, nodes)
    if actuator is None:
        actuator = default_actuator(autopilot)
    if bake is not None:
        bake = _checked_bake(roadmap, edges, bake)

    origin_alt = float(roadmap.origin[2])
    start, goal = nodes[0], nodes[-1]
    s_lat, s_lon = float(roadmap.lat[start]), float(roadmap.lon[start])
    takeoff_alt = float(roadmap.alt[start]) if altitude is None else float(altitude)
    items: list[MissionItem] = []

    def add(frame: int, command: int, p: Sequence[float], x: int = 0, y: int = 0, z: float = 0.0) -> int:
        seq = len(items)
        items.append(MissionItem(seq, frame, command, 1 if seq == 0 else 0, 1, float(p[0]), float(p[1]),
                                 float(p[2]), float(p[3]), int(x), int(y), float(z)))
        return seq

    def add_do(on: bool) -> int:
        cmd, p = actuator.command(on)
        return add(FRAME_MISSION, cmd, p[:4], 0, 0, p[6])

    if home_item:
        add(FRAME_GLOBAL_INT, NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), _deg7(s_lat), _deg7(s_lon), origin_alt)
    add(FRAME_RELATIVE_ALT_INT, NAV_TAKEOFF, (0.0, 0.0, 0.0, NAN), _deg7(s_lat), _deg7(s_lon), takeoff_alt)
    stage_of_seq: dict[int, StageRef] = {}
    start_seq: dict[tuple[int, int], int] = {}
    do_seq: dict[tuple[int, int], int] = {}
    for p, (e, r) in enumerate(zip(edges, rev)):
        lat, lon, alt = roadmap.stage_waypoints(e, reverse=r)
        k_e = int(roadmap.stages[e])
        if len(lat) != k_e + 1:
            raise MissionError(f"edge {e}: stage_waypoints gave {len(lat)} points, expected K_e + 1 = {k_e + 1}")
        for k in range(1, k_e + 1):
            if bake is not None:
                do_seq[(p, k)] = add_do(bool(bake[p][k - 1]))
            seq = add(FRAME_RELATIVE_ALT_INT, NAV_WAYPOINT, (0.0, 0.0, 0.0, NAN),
                      _deg7(lat[k]), _deg7(lon[k]), float(alt[k]))
            stage_of_seq[seq] = StageRef(e, k, p)
            start_seq[(p, k)] = seq
        if bake is not None:
            add_do(False)
    g_lat, g_lon, g_alt = float(roadmap.lat[goal]), float(roadmap.lon[goal]), float(roadmap.alt[goal])
    if end == "land":
        add(FRAME_RELATIVE_ALT_INT, NAV_LAND, (0.0, 0.0, 0.0, NAN), _deg7(g_lat), _deg7(g_lon), 0.0)
    elif end == "rtl":  # no position: MAV_FRAME_MISSION, the only frame PX4 takes it in
        add(FRAME_MISSION, NAV_RTL, (0.0, 0.0, 0.0, 0.0))
    else:
        add(FRAME_RELATIVE_ALT_INT, NAV_LOITER_UNLIM, (0.0, 0.0, 0.0, NAN), _deg7(g_lat), _deg7(g_lon), g_alt)
    return Mission(tuple(items), stage_of_seq, start_seq, tuple(nodes), tuple(edges),
                   (s_lat, s_lon, origin_alt), takeoff_alt, end, actuator, bake is not None,
                   home_item, tuple(rev), do_seq)


def check_capacity(mission: Mission | Sequence[MissionItem], capacity: int | None) -> None:
    """Refuse, before any upload, a mission with more items than the vehicle holds.

    Parameters
    ----------
    mission : Mission or sequence of MissionItem
    capacity : int or None
        Items the vehicle stores (ArduPilot SITL about 650, less on some boards; PX4 65534).
        None: no check.

    Raises
    ------
    TransferError
        ``result`` = ``MissionResult.NO_SPACE``; the message names both numbers.
    """
    if capacity is None:
        return
    items = mission.items if isinstance(mission, Mission) else mission
    n = len(items)
    if n > int(capacity):
        from mission.link.results import MissionResult

        hint = ""
        if isinstance(mission, Mission):
            n_do = sum(1 for it in items if not is_nav_command(it.command))
            hint = (f"; {mission.n_stages} stages"
                    + (f" and {n_do} baked DO items" if n_do else "")
                    + ": use longer stages (stage_length)" + (" or fly without baking" if n_do else ""))
        raise TransferError(f"mission has {n} items; the vehicle holds at most {int(capacity)} "
                            f"(MAV_MISSION_NO_SPACE before upload{hint})", result=MissionResult.NO_SPACE)


def mission_items(mission: Mission | Sequence[MissionItem]) -> list[MissionItem]:
    """The items of a Mission, or the sequence itself, as a list (helper for the transfer code)."""
    if isinstance(mission, Mission):
        return list(mission.items)
    return list(mission)


def renumber(items: Sequence[MissionItem], *, mission_type: int | None = None) -> list[MissionItem]:
    """Items with ``seq`` = position (and ``mission_type`` replaced when given)."""
    from dataclasses import replace

    out = []
    for i, it in enumerate(items):
        kw: dict[str, Any] = {}
        if it.seq != i:
            kw["seq"] = i
        if mission_type is not None and it.mission_type != mission_type:
            kw["mission_type"] = mission_type
        out.append(replace(it, **kw) if kw else it)
    return out
