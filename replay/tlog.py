"""MAVLink telemetry logs (.tlog) -> flight records and rerun recordings, stage by stage.

A .tlog (what ``secure-route fly --tlog`` writes, and what QGroundControl and MAVProxy write) is a
sequence of records: an 8-byte big-endian microsecond timestamp, then one raw MAVLink packet, in
both directions. :func:`tlog_to_flight` checks the framing (a cut or damaged file is a
:class:`~replay.errors.ReplayError`, one line), reads the packets with pymavlink
(``mavutil.mavlink_connection`` on the file, MAVLink 2 dialect), and rebuilds:

- the vehicle (the first HEARTBEAT of a flight controller) and the uploaded mission (the GCS's
  ``MISSION_COUNT`` + ``MISSION_ITEM_INT``/``MISSION_ITEM`` items accepted by a ``MISSION_ACK``;
  the vehicle's download if no upload was logged);
- with a roadmap, its path: the waypoints matched to the roadmap's stage boundaries
  (:mod:`replay.tlog_mission`), so edges and stages are named as in the live recording; without
  one, every waypoint leg is a stage;
- positions (``GLOBAL_POSITION_INT``), mission progress (``MISSION_CURRENT``,
  ``MISSION_ITEM_REACHED``), our ground station's countermeasure commands (``COMMAND_LONG``
  DO_SET_RELAY / SERVO / ACTUATOR) and their ``COMMAND_ACK`` (only the vehicle's messages
  addressed to us or broadcast are read, as the live link does), attack and detection reports
  (STATUSTEXT ``ATTACK seq=n`` / ``DETECTED seq=n``, NAMED_VALUE_INT ``ATTACK`` / ``DETECT``),
  stage by stage as the live scheduler books them (:mod:`replay.tlog_stages`);
- the countermeasure output's real state per stage (:mod:`replay.tlog_outputs`): switches by
  any station accepted by the vehicle (another station's are ``EXTERNAL_SWITCH`` events) and
  the vehicle's own report of the output (RELAY_STATUS, SERVO_OUTPUT_RAW,
  ACTUATOR_OUTPUT_STATUS), which wins over commands;
- whether that report showed each stage's commanded state (``confirmed``, ``switch_latency``,
  ``UNCONFIRMED`` events), by the live scheduler's rule (:mod:`replay.tlog_confirm`).

The result is a :class:`mission.flight.records.FlightResult`, so it compares field by field with the
live record and :func:`replay.flight.record_flight` records it (:func:`convert_tlog`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mission.flight.records import FlightResult
from mission.link.items import TRANSFER_MESSAGES
from .errors import ReplayError
from .tlog_confirm import report_timeline, report_watch
from .tlog_mission import (MATCH_TOLERANCE, SWITCH_COMMANDS, command_params, infer_actuator,
                           mission_from_items, parse_actuator_spec)
from .tlog_outputs import OutputTrack, addressed_to, own_gcs
from .tlog_read import check_tlog, find_vehicle, is_rrd, mission_item, read_messages
from .tlog_stages import StageRebuilder

__all__ = ["tlog_to_flight", "convert_tlog", "check_tlog", "TlogConversion", "is_rrd"]

_TRANSFER = TRANSFER_MESSAGES
_POKES = (511, 512)              # SET_MESSAGE_INTERVAL, REQUEST_MESSAGE: not flight commands
_PX4 = 12
_AUTOPILOTS = {0: "generic", 3: "ArduPilot", 12: "PX4"}


def _first_command(msgs: list, vsys: int, after: int = 0) -> int:
    """Index of the GCS's first flight command (COMMAND_LONG other than link pokes)."""
    for j in range(after, len(msgs)):
        m = msgs[j][1]
        if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() != vsys and \
                int(m.command) not in _POKES:
            return j
    return len(msgs)


def _mission_file(mission: Any, home_item: bool) -> list:
    """Items of a Mission, a sequence of MissionItem, or a .plan / QGC WPL file."""
    from mission.link.items import Mission

    if isinstance(mission, Mission):
        return list(mission.items)
    if isinstance(mission, (list, tuple)):
        return list(mission)
    from mission.link.files import read_plan, read_wpl

    p = os.fspath(mission)
    return read_plan(p, home_item=home_item) if p.lower().endswith(".plan") else \
        read_wpl(p, home_item=home_item)


def _mission(msgs: list, vsys: int, path: str) -> tuple[list, int, float]:
    """The mission flown: (items, index after its transfer, time of the accepted upload)."""
    uploads, downloads = [], []
    up = down = None
    first_arm = next((i for i, (_t, m) in enumerate(msgs) if m.get_type() == "HEARTBEAT"
                      and m.get_srcSystem() == vsys and m.base_mode & 128), len(msgs))
    for i, (t, m) in enumerate(msgs):
        mtype = m.get_type()
        if mtype not in _TRANSFER or int(getattr(m, "mission_type", 0) or 0) != 0:
            continue
        from_v = m.get_srcSystem() == vsys
        if mtype == "MISSION_COUNT":
            if from_v:
                down = {"count": int(m.count), "items": {}}
            elif getattr(m, "target_system", vsys) in (0, vsys):
                up = {"count": int(m.count), "items": {}, "t": t}
        elif mtype in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            box = down if from_v else up
            if box is not None:
                box["items"][int(m.seq)] = mission_item(m)
                if from_v and len(box["items"]) == box["count"]:
                    downloads.append((i, [box["items"][k] for k in range(box["count"])]))
                    down = None
        elif mtype == "MISSION_ACK" and from_v and up is not None:
            if int(m.type) == 0 and len(up["items"]) == up["count"] and \
                    set(up["items"]) == set(range(up["count"])):
                uploads.append((i, [up["items"][k] for k in range(up["count"])], t))
            up = None
    if uploads:
        before = [u for u in uploads if u[0] < first_arm]
        i, items, t = (before or uploads)[-1]
    elif downloads:
        i, items = downloads[-1]
        t = msgs[i][0]
    else:
        return [], _first_command(msgs, vsys), float("nan")
    # the scheduler starts after the transfer (verification download included), before the
    # first flight command of the GCS
    start = i + 1
    for j in range(i + 1, _first_command(msgs, vsys, i + 1)):
        if msgs[j][1].get_type() in _TRANSFER:
            start = j + 1
    return items, start, t


@dataclass(frozen=True)
class TlogConversion:
    """What :func:`convert_tlog` did."""

    tlog: str
    rrd: str | None
    flight: FlightResult
    recording: Any            # replay.flight.FlightRecording
    seconds: float


def tlog_to_flight(path: str | os.PathLike, roadmap: Any = None, *, mission: Any = None,
                   actuator: Any = None, silence: float = 2.0, strict: bool = True,
                   solver: str = "auto", route: Any = None,
                   tolerance: float = MATCH_TOLERANCE) -> FlightResult:
    """Rebuild the flight record of a telemetry log, stage by stage.

    Parameters
    ----------
    path : the .tlog file.
    roadmap : planner.roadmap.Roadmap or its file: name the mission's edges and stages (its
        secure mixed route is solved for P(defend), the stopping state and the stage costs).
        None: every waypoint leg is a stage (``edge = -1``).
    mission : the mission flown, when the log has no upload (e.g. ``fly --backend mavsdk``
        uploads on its own connection): a .plan / QGC WPL file, a Mission or its items.
    actuator : the countermeasure (``relay:N`` | ``servo:CH:ON:OFF`` | ``actuator:N`` or an
        Actuator); default: inferred from the commands (relay 1/0, servo 1900/1100, actuator +-1).
    silence : seconds without a vehicle message that count as a link loss (as ``fly``).
    strict : a truncated or damaged file is an error (False: read what parses).
    solver, route : how the route is solved (or the route itself).
    tolerance : metres between a waypoint and the roadmap's stage boundary it stands for.

    Returns
    -------
    mission.flight.records.FlightResult
        As :func:`mission.flight.fly.fly` returns it: ``stages`` (StageDecision, ``draw`` NaN: the
        scheduler's uniforms are not on the wire), ``events``, ``positions`` (t from the first
        record of the log), ``cost`` (field accounting; NaN without a roadmap), ``route``,
        ``sample``, ``mission``; ``backend`` = "tlog", ``connect`` = the file.

    Raises
    ------
    ReplayError
        Unreadable, truncated or corrupt log; no vehicle; no mission; waypoints that do not
        follow the roadmap.
    RoadmapError
        Bad roadmap file.

    References
    ----------
    Eq. (V_k - lvl1) (policies y_k*(l), stopping state after L detections), Eq. (MGZS-sol)
    (W_NE), Section III (stages of an edge).
    """
    t_start = time.perf_counter()
    p = os.fspath(path)
    msgs = read_messages(p, strict)
    if not msgs:
        raise ReplayError(f"{p}: no MAVLink messages of a flight in the telemetry log")
    vsys, vcomp, autopilot = find_vehicle(msgs, p)
    own = own_gcs(msgs, vsys)
    items, start, t_up = _mission(msgs, vsys, p)
    if mission is not None:
        items = _mission_file(mission, autopilot != _PX4)
    elif not items:
        raise ReplayError(f"{p}: no mission in the telemetry log (no accepted upload, no "
                          "download; uploaded over another connection?): give the mission file "
                          "(--mission FILE.plan)")
    act = parse_actuator_spec(actuator) or _infer_actuator(msgs, vsys, own)
    rm = None
    if roadmap is not None:
        from planner.roadmap import Roadmap, load_roadmap

        rm = roadmap if isinstance(roadmap, Roadmap) else load_roadmap(roadmap)
        if route is None:
            from planner.route import solve

            route = solve(rm, solver=solver)
    mission, names = mission_from_items(items, roadmap=rm, home_item=autopilot != _PX4,
                                        actuator=act, tolerance=tolerance, source=p)
    t0 = msgs[0][0]
    track = OutputTrack(msgs, mission.actuator, (vsys, vcomp), own, t0)
    t_fly = msgs[min(start, len(msgs) - 1)][0] - t0       # the output's channel then (PX4)
    watch = report_watch(msgs, mission.actuator, (vsys, vcomp), track.channel_at(t_fly), t0)
    timeline = (report_timeline(msgs[start:], mission.actuator, (vsys, vcomp),
                                track.channel_at(t_fly)) if watch.can_confirm else None)
    rb = StageRebuilder(mission, names, route, t0, silence=silence, track=track, watch=watch,
                        timeline=timeline)
    if np.isfinite(t_up):
        rb.event("UPLOADED", f"{len(items)} items accepted", t=t_up - t0)
    _replay(rb, msgs[start:], t0, vsys, own, _AUTOPILOTS.get(autopilot, f"autopilot {autopilot}"),
            list(track.external))
    stages = rb.finish(msgs[-1][0] - t0)
    return _result(p, rm, route, mission, names, rb, stages, autopilot,
                   _AUTOPILOTS.get(autopilot, f"autopilot {autopilot}"), len(items),
                   time.perf_counter() - t_start, msgs[-1][0] - t0)


def _infer_actuator(msgs: list, vsys: int, own: tuple) -> Any:
    """The countermeasure our station's first switch command drives (any station's if ours
    sent none); None when no command says."""
    switches = [m for _t, m in msgs if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and
                m.get_srcSystem() != vsys and int(m.command) in SWITCH_COMMANDS]
    first = next((m for m in switches if (m.get_srcSystem(), m.get_srcComponent()) == own),
                 switches[0] if switches else None)
    return None if first is None else infer_actuator(int(first.command), command_params(first))


def _replay(rb: StageRebuilder, msgs: list, t0: float, vsys: int, own: tuple, name: str,
            external: list) -> None:
    """Feed the flight's messages to the rebuilder as our ground station saw them: the
    vehicle's messages addressed to us (or broadcast), our own commands; the other stations'
    answered switch commands as events."""
    pending: dict[int, Any] = {}
    for t, m in msgs:
        tr = t - t0
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src[0] == vsys:
            while external and external[0].t <= tr:
                rb.external(external.pop(0))
            if not addressed_to(m, own):
                continue                       # e.g. the ACK of another station's command
            if m.get_type() == "COMMAND_ACK" and int(m.command) in pending and \
                    int(m.result) == 0:
                _flight_command(rb, pending.pop(int(m.command)), name, tr)
            rb.vehicle(tr, m)
        elif src == own and m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and \
                getattr(m, "target_system", 0) in (0, vsys):
            if int(m.command) not in SWITCH_COMMANDS and m.get_type() == "COMMAND_LONG":
                pending[int(m.command)] = m
            rb.gcs_command(tr, m)
        if rb.done and rb.backlog is None and rb.end_off != "pending":
            break


def _flight_command(rb: StageRebuilder, m: Any, autopilot: str, t: float) -> None:
    """TAKEOFF / MISSION_START events from the GCS's accepted commands (as ``fly`` logs them)."""
    cmd = int(m.command)
    if cmd == 22:
        rb.event("TAKEOFF", f"to {float(m.param7):g} m", t=t)
    elif cmd == 300 or (cmd == 176 and autopilot == "ArduPilot" and float(m.param2) == 3.0):
        rb.event("MISSION_START", autopilot, t=t)


def _result(p: str, rm: Any, route: Any, mission: Any, names: tuple, rb: StageRebuilder,
            stages: list, autopilot: int, name: str, n_items: int, seconds: float,
            duration: float) -> FlightResult:
    edge_costs = [0.0] * len(mission.edges)
    for s in stages:
        edge_costs[s.path_index] += float(s.cost)
    sample = None
    if rm is not None:
        sample = _sample(route, mission)
    a = mission.actuator
    spec = f"servo:{a.index}:{a.on:g}:{a.off:g}" if a.kind == "servo" else f"{a.kind}:{a.index}"
    events = rb.events                # in the order the scheduler would have learnt them
    return FlightResult(
        roadmap=rm.name if rm is not None else os.path.basename(p), path=tuple(names),
        edges=tuple(mission.edges), stages=tuple(stages), cost=float(sum(edge_costs)),
        edge_costs=tuple(edge_costs),
        expected_cost=float(route.value) if route is not None else float("nan"),
        expected_field_cost=float("nan"), detections=sum(bool(d.detected) for d in stages),
        seconds=float(duration), missed=tuple((d.path_index, d.stage) for d in stages if d.missed),
        link_losses=tuple(tuple(x) for x in rb.link_losses), events=tuple(events),
        positions=np.asarray(rb.positions, dtype=float).reshape(-1, 4), completed=rb.completed,
        attacker="unknown (from a telemetry log)", baked=bool(mission.baked), end=mission.end,
        autopilot=name, actuator=spec, connect=p, backend="tlog",
        upload={"items": n_items, "verified": None, "seconds": float("nan"), "backend": "tlog",
                "message": f"{n_items} items from the telemetry log ({seconds:.3f} s to read)"},
        message=rb.message, route=route, sample=sample, mission=mission)


def _sample(route: Any, mission: Any):
    from planner.route import SampledPath

    nodes = tuple(int(i) for i in mission.path)
    k, prob = -1, 0.0
    for j, pth in enumerate(route.meta.paths):
        if tuple(int(i) for i in pth) == nodes:
            k, prob = j, float(route.meta.path_probabilities[j])
    ids = route.roadmap.node_ids
    return SampledPath(nodes=tuple(ids[i] for i in nodes), node_indices=nodes,
                       edges=tuple(int(e) for e in mission.edges),
                       reversed=tuple(bool(r) for r in mission.reversed), probability=prob,
                       route_index=k)


def convert_tlog(path: str | os.PathLike, rrd: str | os.PathLike | None = None,
                 roadmap: Any = None, *, spawn: bool = False, viewer: Any = None,
                 **options: Any) -> TlogConversion:
    """``secure-route replay FLIGHT.tlog [--roadmap R] -o FILE.rrd``: a recording of a tlog.

    Parameters
    ----------
    path, roadmap, options : as :func:`tlog_to_flight`.
    rrd : the recording to write; spawn : stream it to a new viewer on 127.0.0.1; viewer : or
        to this running one (``replay.viewer.spawn_viewer``).

    Returns
    -------
    TlogConversion

    Raises
    ------
    ReplayError
        As :func:`tlog_to_flight`, or the recording cannot be written.
    """
    from .flight import record_flight

    t0 = time.perf_counter()
    flight = tlog_to_flight(path, roadmap, **options)
    rec = record_flight(flight, rrd=rrd, spawn=spawn, viewer=viewer)
    return TlogConversion(tlog=os.fspath(path), rrd=rec.rrd, flight=flight, recording=rec,
                          seconds=time.perf_counter() - t0)

