"""Rerun recordings of flights: live through the observer protocol, or after the fact.

:class:`FlightRecorder` implements :class:`mission.flight.records.FlightObserver` (``on_plan``,
``on_position``, ``on_stage``, ``on_event``, ``on_finish``): given to :func:`mission.flight.fly.fly` it
logs the flight as it goes (``--spawn``: into a loopback viewer). :func:`record_flight` makes the
same recording from a finished :class:`mission.flight.records.FlightResult` (``fly --rrd``) or from what
:func:`replay.tlog.tlog_to_flight` rebuilt from a telemetry log.

Everything is logged on two timelines: ``flight_time`` (duration, seconds since the flight
started) and ``stage`` (the global stage counter along the flown path, 1 = first stage; 0 before
it). With a route, the recording also holds everything :func:`replay.recorder.record_plan` logs
(roadmap, route, policies). Entity paths are in :mod:`replay.entities`, panels in
:func:`replay.blueprint.flight_panels`.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
import rerun as rr

from planner.geo import geodetic_to_local

from . import entities as ent
from .blueprint import flight_panels
from .errors import ReplayError
from .flight_setup import flight_only_setup, summary_text
from .recorder import RecordingSetup, log_plan, recording_for
from .flight_text import measured_scalars, measured_text
from .flight_text import (FlightRecording, _close_times, _edge_text, _finite, _ui,  # noqa: F401
                          event_level)
from .viewer import ViewerProcess

__all__ = ["FlightRecorder", "FlightRecording", "record_flight", "event_level", "TRAIL_PIECE"]

TRAIL_PIECE = 100          # points per trail piece (entity), so the trail is never re-logged whole
_TRAIL_STEP = 0.25         # m: a trail point only when the vehicle moved this far
class FlightRecorder:
    """Log a flight into a rerun recording (a :class:`mission.flight.records.FlightObserver`).

    Parameters
    ----------
    route : planner.route.SecureRoute, optional
        The plan (its roadmap gives the ENU origin and the plan content). None: set up at
        :meth:`on_plan` (the route ``fly`` solved), or a flight without a roadmap (a tlog).
    rrd : write the recording to this file.
    spawn : start a viewer on 127.0.0.1 and stream to it (``replay.viewer``).
    viewer : an already running viewer to stream to.

    :meth:`on_finish` closes the recording; if the flight ends otherwise (an exception, Ctrl-C),
    call :meth:`close` so that the file gets its footer.

    Raises
    ------
    ReplayError
        Nothing to record to, the file cannot be written, no display for ``spawn``.

    References
    ----------
    Eq. (V_k - lvl1): the policy in force y_k*(l) and the stopping state after L detections;
    Eq. (MGZS-sol): the plan content (via :func:`replay.recorder.log_plan`).
    """

    def __init__(self, route: Any = None, *, rrd: str | os.PathLike | None = None,
                 spawn: bool = False, viewer: ViewerProcess | None = None):
        if rrd is None and not spawn and viewer is None:
            raise ReplayError("FlightRecorder: nothing to record to (give rrd=FILE or spawn=True)")
        self._rrd, self._spawn, self._viewer = rrd, bool(spawn), viewer
        self._t0 = time.perf_counter()
        self.route = route
        self.setup: RecordingSetup | None = None
        self.recording: FlightRecording | None = None
        self._logged: set[str] = set()
        self._origin: tuple[float, float, float] | None = None
        self._up0 = 0.0
        self._stage_no: dict[tuple[int, int], int] = {}
        self._legs: dict[tuple[int, int], tuple] = {}
        self._stage_n = 0
        self._now = 0.0
        self._cost = 0.0
        self._stop_t: dict[tuple[int, int], float] = {}
        self._trail: list[np.ndarray] = []
        self._trail_geo: list[tuple[float, float]] = []
        self._piece = 0
        self._marks: dict[str, list] = {"attack": [], "detect": []}
        self._counts = {"stages": 0, "switches": 0, "events": 0, "positions": 0}
        if route is not None:
            self._open(route, None)

    # -- set-up -------------------------------------------------------------------------------
    def _open(self, route: Any, mission: Any) -> None:
        if route is not None:
            self.setup = recording_for(route, rrd=self._rrd, spawn=self._spawn,
                                       viewer=self._viewer, flight_panels=flight_panels())
            self._origin = tuple(float(x) for x in route.roadmap.origin)
        else:
            self.setup = flight_only_setup(self._rrd, self._spawn, self._viewer, mission)
        self.stream = self.setup.stream
        self.stream.set_log_time_enabled(False)
        self.stream.set_log_tick_enabled(False)

    def _log(self, path: str, *what: Any, t: float | None = None, n: int | None = None) -> None:
        t = self._now if t is None else float(t)
        self.stream.set_time(ent.FLIGHT_TIMELINE, duration=max(0.0, t))
        self.stream.set_time(ent.STAGE_TIMELINE, sequence=int(self._stage_n if n is None else n))
        self.stream.log(path, *what)
        self._logged.add(path)

    def _tick(self, t: float) -> None:
        if _finite(t):
            self._now = max(self._now, float(t))

    # -- observer protocol ----------------------------------------------------------------------
    def on_plan(self, route: Any, sample: Any, mission: Any) -> None:
        """The plan is known: log it (roadmap, route, policies) and the mission's stage map."""
        if self.setup is None:
            self.route = route
            self._open(route, mission)
        if route is not None:
            logged, _, _ = log_plan(self.stream, route, sample=sample,
                                    policy_edges=self.setup.policy_edges)
            self._logged.update(logged)
        if mission is not None:
            self._map_mission(mission)
        for path, color, name in ((ent.FLIGHT_DEFEND, ent.DEFEND_COLOR, "P(defend) in force"),
                                  (ent.FLIGHT_SWITCH, ent.SWITCH_COLOR, "countermeasure on"),
                                  (ent.FLIGHT_SWITCH_REPORTED, ent.DETECT_COLOR,
                                   "reported by the vehicle"),
                                  (ent.FLIGHT_SWITCH_LATENCY, ent.SWITCH_COLOR, "switch latency"),
                                  (ent.FLIGHT_COST, ent.COST_COLOR, "running cost")):
            self.stream.log(path, rr.SeriesLines(colors=[color], names=[name]), static=True)

    def _map_mission(self, mission: Any) -> None:
        """Global stage numbers and the leg (start, end) of every stage, from the mission."""
        items = mission.items
        keys = sorted(mission.start_seq_of_stage.items(), key=lambda kv: kv[1])
        if self._origin is None:
            self._origin = (float(mission.home[0]), float(mission.home[1]), float(mission.home[2]))
        self._up0 = float(mission.home[2]) - self._origin[2]
        prev = None
        for s, it in enumerate(items):                  # the takeoff point starts the first leg
            if it.command == 22:
                prev = (it.lat, it.lon, float(it.z))
        for n, (key, seq) in enumerate(keys, start=1):
            it = items[seq]
            here = (it.lat, it.lon, float(it.z))
            self._stage_no[tuple(key)] = n
            if prev is not None:
                self._legs[tuple(key)] = (prev, here)
            prev = here

    def _number(self, d: Any) -> int:
        key = (int(d.path_index), int(d.stage))
        if key not in self._stage_no:
            self._stage_no[key] = max(self._stage_no.values(), default=0) + 1
        return self._stage_no[key]

    def _enu(self, lat: float, lon: float, alt: float) -> np.ndarray:
        if self._origin is None:
            self._origin = (float(lat), float(lon), 0.0)
        e, n = geodetic_to_local([lat], [lon], [alt + self._up0], self._origin)
        return np.array([e[0], n[0], alt + self._up0], dtype=np.float32)

    def on_position(self, t: float, lat: float, lon: float, alt: float) -> None:
        """Vehicle position: a point + trail in ENU (``world/vehicle``) and on the map."""
        if self.setup is None or not _finite(lat, lon, alt):
            return
        self._tick(t)
        p = self._enu(lat, lon, alt)
        if not self._counts["positions"]:              # styles once (static), points per row
            self._style(ent.WORLD_VEHICLE, rr.Points3D, ent.VEHICLE_COLOR, 6)
            self._style(ent.MAP_VEHICLE, rr.GeoPoints, ent.VEHICLE_COLOR, 7)
        self._counts["positions"] += 1
        self._log(ent.WORLD_VEHICLE, rr.Points3D([p]), t=t)
        self._log(ent.MAP_VEHICLE, rr.GeoPoints(lat_lon=[[lat, lon]]), t=t)
        if self._trail and float(np.linalg.norm(p - self._trail[-1])) < _TRAIL_STEP:
            return
        world, geo = (ent.trail_entity(ent.WORLD_TRAIL, self._piece),
                      ent.trail_entity(ent.MAP_TRAIL, self._piece))
        if len(self._trail) <= 1:                      # a new piece
            self._style(world, rr.LineStrips3D, ent.SAMPLED_COLOR, 1.5)
            self._style(geo, rr.GeoLineStrings, ent.SAMPLED_COLOR, 1.5)
        self._trail.append(p)
        self._trail_geo.append((float(lat), float(lon)))
        self._log(world, rr.LineStrips3D([np.asarray(self._trail)]), t=t)
        self._log(geo, rr.GeoLineStrings(lat_lon=[np.asarray(self._trail_geo)]), t=t)
        if len(self._trail) >= TRAIL_PIECE:         # next piece starts where this one ends
            self._piece += 1
            self._trail, self._trail_geo = self._trail[-1:], self._trail_geo[-1:]

    def _style(self, path: str, archetype: Any, color: tuple, radius: float) -> None:
        self.stream.log(path, archetype.from_fields(colors=[color], radii=[_ui(radius)]),
                        static=True)

    def on_stage(self, decision: Any) -> None:  # noqa: D102 - see the class docstring
        """A stage was decided (``closed`` False) or is over (``closed`` True)."""
        if self.setup is None:
            return
        if decision.closed:
            self._close_stage(decision, None)
        else:
            self._open_stage(decision)

    def _open_stage(self, d: Any) -> None:
        self._tick(d.t)
        n = self._stage_n = self._number(d)
        self._defend(d, n)
        if not d.missed:
            self._log(ent.FLIGHT_SWITCH, rr.Scalars(1.0 if d.defend else 0.0), t=d.t)
        leg = self._legs.get((int(d.path_index), int(d.stage)))
        if leg is not None:
            a, b = leg
            label = f"stage {n}: {_edge_text(d)}"
            self._log(ent.WORLD_STAGE, rr.LineStrips3D([[self._enu(*a), self._enu(*b)]],
                                                       colors=[ent.HEURISTIC_COLOR],
                                                       radii=_ui(4), labels=[label]), t=d.t)
            self._log(ent.MAP_STAGE, rr.GeoLineStrings(lat_lon=[[a[:2], b[:2]]],
                                                       colors=[ent.HEURISTIC_COLOR],
                                                       radii=_ui(4)), t=d.t)

    def _defend(self, d: Any, n: int) -> None:
        if _finite(d.defend_probability):              # (NaN: a tlog without its roadmap)
            self._log(ent.FLIGHT_DEFEND, rr.Scalars(float(d.defend_probability)), t=d.t, n=n)

    def _close_stage(self, d: Any, t: float | None) -> None:
        if t is not None:
            self._tick(t)
        tc = self._now
        n = self._number(d)
        key = (int(d.path_index), int(d.stage))
        if d.missed:                                   # never opened: log its policy now
            self._defend(d, n)
        what = "missed" if d.missed else ("defend" if d.defend else "off")
        self._counts["stages"] += 1
        cost = float(d.cost)
        p = d.defend_probability
        text = (f"stage {n}: {_edge_text(d)} (seq {d.seq})"
                f"{f', P(defend) {p:.4f}' if _finite(p) else ''}"
                f"{f' draw {d.draw:.4f}' if _finite(d.draw) else ''} -> {what} [{d.source}]"
                f"; attack {'yes' if d.attack else 'no'}, detected "
                f"{'yes' if d.detected else 'no'}"
                f"{f', cost {cost:g}' if _finite(cost) else ''}"
                + (f" ({d.note})" if d.note else ""))
        applied, frac = getattr(d, "applied", None), getattr(d, "state_fraction", math.nan)
        if getattr(d, "confirmed", None) is False and _finite(frac):   # what the vehicle did
            text += (f"; the vehicle reported it {'on' if applied else 'off'} for most of the "
                     f"stage ({frac:.0%} of its samples as decided)")
        text += measured_text(d)
        self._log(ent.FLIGHT_STAGES, rr.TextLog(
            text, level="WARN" if d.attack or getattr(d, "confirmed", None) is False else "INFO"),
            t=d.t, n=n)
        if applied is not None and applied != d.defend:     # the output as flown, not as decided
            self._log(ent.FLIGHT_SWITCH_REPORTED, rr.Scalars(1.0 if applied else 0.0), t=tc, n=n)
        for path, value in measured_scalars(d):    # the stage's measured cost components
            self._log(path, rr.Scalars(value), t=tc, n=n)
        if d.command is not None:
            self._counts["switches"] += 1
            ok = d.ack in (None, "MAV_RESULT_ACCEPTED") and getattr(d, "confirmed", None) is not False
            sends = f", {d.attempts} send(s)" if d.attempts else ""
            self._log(ent.FLIGHT_SWITCHES, rr.TextLog(
                f"stage {n} {_edge_text(d)}: {d.command} -> {d.ack or 'no ack (mission item)'}"
                f"{sends} [{'on' if d.defend else 'off'}]",
                level="INFO" if ok else "WARN"), t=d.t, n=n)
        if getattr(d, "confirmed", None) and _finite(d.switch_latency):
            tr = d.t + float(d.switch_latency)
            self._log(ent.FLIGHT_SWITCH_REPORTED, rr.Scalars(1.0 if d.defend else 0.0), t=tr, n=n)
            self._log(ent.FLIGHT_SWITCH_LATENCY, rr.Scalars(1000.0 * float(d.switch_latency)),
                      t=tr, n=n)
        if d.release is not None:
            tr = self._stop_t.get(key, tc)
            self._counts["switches"] += 1
            self._log(ent.FLIGHT_SWITCH, rr.Scalars(0.0), t=tr, n=n)
            self._log(ent.FLIGHT_SWITCHES, rr.TextLog(
                f"stage {n} {_edge_text(d)} release: {d.release} -> {d.release_ack} [off]",
                level="INFO" if d.release_ack == "MAV_RESULT_ACCEPTED" else "WARN"), t=tr, n=n)
        if _finite(cost):
            self._cost += cost
            self._log(ent.FLIGHT_COST, rr.Scalars(self._cost), t=tc, n=n)

    def on_event(self, event: Any) -> None:
        """A FlightEvent: a TextLog entry (ATTACK ERROR, DETECTED WARN); attacks and detections
        also get a marker in 3D and on the map where they happened."""
        if self.setup is None:
            return
        self._tick(event.t)
        n = self._stage_n
        where = ""
        if event.path_index is not None and event.stage is not None:
            n = self._stage_no.get((int(event.path_index), int(event.stage)), n)
            where = f" [stage {n}]"
        if event.kind == "STOP" and event.path_index is not None:
            self._stop_t[(int(event.path_index), int(event.stage))] = float(event.t)
        self._counts["events"] += 1
        text = f"{event.kind}{where}" + (f": {event.text}" if event.text else "")
        self._log(ent.EVENTS, rr.TextLog(text, level=event_level(event.kind)), t=event.t, n=n)
        if event.kind in ("ATTACK", "DETECTED") and _finite(event.lat, event.lon, event.alt):
            which = "attack" if event.kind == "ATTACK" else "detect"
            marks = self._marks[which]
            marks.append((float(event.lat), float(event.lon), float(event.alt),
                          f"{event.kind} stage {n}"))
            pts = np.asarray([self._enu(a, b, c) for a, b, c, _ in marks])
            color = ent.ATTACK_COLOR if which == "attack" else ent.DETECT_COLOR
            w, m = ((ent.WORLD_FLIGHT_ATTACKS, ent.MAP_FLIGHT_ATTACKS) if which == "attack"
                    else (ent.WORLD_FLIGHT_DETECTIONS, ent.MAP_FLIGHT_DETECTIONS))
            self._log(w, rr.Points3D(pts, colors=[color], radii=_ui(9 if which == "attack" else 6),
                                     labels=[x[3] for x in marks]), t=event.t, n=n)
            self._log(m, rr.GeoPoints(lat_lon=[[a, b] for a, b, _, _ in marks], colors=[color],
                                      radii=_ui(9 if which == "attack" else 6)), t=event.t, n=n)

    def on_finish(self, result: Any) -> None:
        """The flight is over: log its summary and close the recording (file footer written)."""
        if self.setup is None:
            return
        if _finite(result.cost):
            self._log(ent.FLIGHT_COST, rr.Scalars(float(result.cost)))
        for path in (ent.WORLD_STAGE, ent.MAP_STAGE):      # no stage in force after the flight
            if path in self._logged:
                self._log(path, rr.Clear(recursive=False))
        self._log(ent.FLIGHT_SUMMARY, rr.TextDocument(summary_text(result),
                                                      media_type=rr.MediaType.MARKDOWN))
        self.close()

    def close(self) -> FlightRecording:
        """Flush and close the recording (idempotent); the :class:`FlightRecording`."""
        if self.recording is None:
            if self.setup is not None:
                self.setup.close()
            s = self.setup
            self.recording = FlightRecording(
                rrd=None if s is None else s.rrd, viewer=None if s is None else s.viewer,
                entities=tuple(sorted(self._logged)), seconds=time.perf_counter() - self._t0,
                **self._counts)
        return self.recording


def record_flight(result: Any, route: Any = None, *, rrd: str | os.PathLike | None = None,
                  spawn: bool = False, viewer: ViewerProcess | None = None) -> FlightRecording:
    """Record a finished flight (``secure-route fly --rrd FILE``) from its FlightResult.

    The result's positions, stage decisions and events are replayed into a
    :class:`FlightRecorder` in time order, so the file is what a live recording would be.

    Parameters
    ----------
    result : mission.flight.records.FlightResult (or the record :func:`replay.tlog.tlog_to_flight` makes)
    route : planner.route.SecureRoute (default ``result.route``; None: no plan content)
    rrd, spawn, viewer : where to record (see :class:`FlightRecorder`).

    Returns
    -------
    FlightRecording

    Raises
    ------
    ReplayError
        Nothing to record to, or the file / viewer cannot be written.

    References
    ----------
    Eq. (V_k - lvl1) (policies in force, stopping state), Eq. (MGZS-sol) (the plan).
    """
    route = result.route if route is None else route
    rec = FlightRecorder(route, rrd=rrd, spawn=spawn, viewer=viewer)
    try:
        rec.on_plan(route, result.sample, result.mission)
        items: list[tuple] = []
        for i, e in enumerate(result.events):
            items.append((float(e.t), 0, i, rec.on_event, (e,)))
        for i, (d, tc) in enumerate(zip(result.stages, _close_times(result))):
            if not d.missed:
                items.append((float(d.t), 2, i, rec._open_stage, (d,)))
            items.append((tc, 1, i, rec._close_stage, (d, tc)))
        for i, row in enumerate(np.asarray(result.positions, dtype=float).reshape(-1, 4)):
            items.append((float(row[0]), 3, i, rec.on_position, tuple(float(x) for x in row)))
        items.sort(key=lambda x: (x[0] if _finite(x[0]) else 0.0, x[1], x[2]))
        for _t, _p, _i, fn, args in items:
            fn(*args)
        rec.on_finish(result)
    finally:
        rec.close()
    return rec.recording


def _register() -> None:
    """``fly(rrd=...)`` records with :func:`record_flight` (the flight room cannot import us)."""
    import mission.flight.records as records

    records.default_recorder = lambda result, rrd: record_flight(result, rrd=rrd)


_register()
