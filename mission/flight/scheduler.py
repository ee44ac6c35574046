"""The live countermeasure scheduler: follows the vehicle stage by stage and switches the
countermeasure by the edge-game equilibrium.

It watches the vehicle over a :class:`mission.link.connection.Link`: ``MISSION_CURRENT`` (with the uploaded
mission's seq -> (edge, stage) map, :class:`mission.link.items.Mission`) says which stage leg is being
flown, ``MISSION_ITEM_REACHED`` ends it, ``GLOBAL_POSITION_INT`` gives the position (recorded with
every decision, and used to time the early release below). At the start of stage k of edge e it
plays y_k*(l) (l = detections so far on e) with the stage's own uniform
(:mod:`mission.flight.stage_plan`: one per (path_index, stage), drawn up front from the scheduler's seeded
generator, so decisions do not depend on timing) and switches the countermeasure on or off with a
``COMMAND_LONG`` (``DO_SET_RELAY`` / ``DO_SET_SERVO`` / ``DO_SET_ACTUATOR``, :class:`Actuator`),
waiting for the ``COMMAND_ACK`` and re-sending with ``confirmation`` + 1 (command protocol), but
never once the stage is over (``SUPERSEDED``).

Stopping state (Eq. V_k - lvl1): a detection is the vehicle's ``DETECTED seq=n`` (STATUSTEXT, or
NAMED_VALUE_INT ``DETECT``), i.e. the countermeasure was on while the attack was active. It moves l
to l + 1; at l = L the edge-game is over: the countermeasure goes off at once and stays off for
the rest of the edge. With L > 1 the next stages use y_k*(l).

Early release: the vehicle starts the next leg the moment it reaches a waypoint, before the
scheduler can hear of it. When the countermeasure is on and the next stage will not defend, the
scheduler switches it off shortly before the waypoint (predicted from position, ground speed and
the vehicle's clock rate), so an attack starting on the next leg is not "detected" by the previous
stage's countermeasure. (Detection is immediate in the model, so defending the rest of the leg
would change nothing.)

Link loss: with no message from the vehicle for ``silence`` s the link is marked lost (TCP links
that closed are reopened through ``reconnect``); the vehicle flies on by itself. When telemetry
resumes, the stages that started meanwhile (a jump of MISSION_CURRENT) are recorded as missed
(nothing sent; the countermeasure kept its state), and the stage being flown is commanded late.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import replace
from typing import Any, Callable

from mission.flight.records import FlightEvent, StageDecision, notify
from mission.flight.vehicle_reports import ReportReader
from mission.link.io import arrival_time, tlog_time
from mission.link.items import NAV_LOITER_UNLIM
from mission.flight.link_silence import LinkSilence
from mission.flight.progress import DISARM_WAIT
from mission.flight.stages import ScheduleOutcome, StageBook
from mission.flight.stage_truth import VehicleTimeline
from mission.flight.switching import Switching
from mission.flight.stage_plan import decide, draw_uniforms, stage_keys

__all__ = ["Scheduler", "ScheduleOutcome"]

#: what the scheduler reads (a caller buffering them before the scheduler exists: :meth:`backfill`)
TYPES = _TYPES = frozenset({"MISSION_CURRENT", "MISSION_ITEM_REACHED", "GLOBAL_POSITION_INT", "STATUSTEXT",
                    "NAMED_VALUE_INT", "HEARTBEAT"})
_ARMED = 128
_NAN = math.nan
_DEG = math.pi / 180.0 * 6378137.0


class Scheduler(LinkSilence, Switching, StageBook):
    """Follow one uploaded mission and play the defender's equilibrium live (module docstring).

    Parameters
    ----------
    link : mission.link.connection.Link (vehicle heartbeat already seen)
    route : planner.route.SecureRoute; mission : mission.link.items.Mission (the uploaded one)
    rng : the scheduler's randomness (Generator / seed); or ``uniforms`` drawn up front
    live : False for a baked mission: only watch and record (the DO items switch)
    bake : the baked decisions (per path edge, K_e booleans) when ``live`` is False
    observer : a :class:`mission.flight.records.FlightObserver`
    t0 : ``time.monotonic()`` the record's ``t`` counts from
    command_timeout, command_retries : ACK wait per send (s) and re-sends of a stage command
    silence : seconds without any message from the vehicle before the link counts as lost
    release : do the early release (see the module docstring)
    reconnect : callable returning a new Link, used when a stream link closed
    clock_rate : vehicle seconds per wall second, until measured (the embedded speed-up)
    vehicle_events : callable returning the embedded vehicle's event log, to fill in attacks and
        detections of missed stages after the flight
    stage_hook : ``hook(decision, countermeasure_on) -> [(kind, seq), ...]`` called once a live
        stage has been commanded; its ATTACK / DETECTED reports count as the vehicle's (the
        GCS-side attacker of :meth:`mission.flight.live_attacker.FlightAttacker.stage_reports`)
    watch : a :class:`mission.link.output_watch.OutputWatch`: the vehicle's report of the output
        confirms each stage's switch (``StageDecision.confirmed``, ``switch_latency``)
    countermeasure : a :class:`mission.flight.countermeasures.base.Countermeasure`: told of every
        switch, fed its telemetry (its DETECTED reports count as the vehicle's) and asked for
        each closing stage's measured cost components; None: none of that (as before)
    defend_policy : None (y_k*, the equilibrium) or a fixed "always" / "never" (calibration
        flights force the stage condition; :func:`mission.flight.stage_plan.decide`)
    """

    def __init__(self, link: Any, route: Any, mission: Any, *, rng: Any = None,
                 uniforms: dict | None = None, live: bool = True, bake: Any = None,
                 observer: Any = None, t0: float | None = None, command_timeout: float = 0.3,
                 command_retries: int = 3, silence: float = 2.0, release: bool = True,
                 reconnect: Callable[[], Any] | None = None, clock_rate: float = 1.0,
                 vehicle_events: Callable[[], list] | None = None,
                 stage_hook: Callable[[Any, bool], list] | None = None, watch: Any = None,
                 countermeasure: Any = None, defend_policy: str | None = None):
        self.route, self.mission, self.rm = route, mission, route.roadmap
        self.watch, self._unconfirmed_flagged = watch, False
        # every vehicle message in arrival order: the stages judged in the vehicle's time
        self.timeline = (VehicleTimeline(watch.actuator, watch.channel)
                         if watch is not None and watch.can_confirm else None)
        # the switch-confirmation window of each stage, on the clock of the .tlog stamps (the
        # watch's): opened at its command's first send (else the opening message's arrival),
        # closed at the closing message's arrival; the flight over at the last one's arrival
        self._opened_at: dict[int, float] = {}
        self._closed_at: dict[int, float] = {}
        self._msg_wall = tlog_time()                    # arrival of the message being handled
        self._done_wall: float | None = None
        self._first_send: float | None = None           # the last command's first send
        self._skip_n = 0   # .tlog records up to this one were handled by backfill()
        self._reports = ReportReader()                  # attacks, detections, texts
        self.stage_hook = stage_hook
        self.live, self.bake, self.observer = bool(live), bake, observer
        self.t0 = time.monotonic() if t0 is None else float(t0)
        self.command_timeout, self.command_retries = float(command_timeout), int(command_retries)
        self.silence, self.release_enabled, self.reconnect = float(silence), bool(release), reconnect
        self.vehicle_events = vehicle_events
        self.keys = stage_keys(self.rm, mission.edges)
        self.u = uniforms if uniforms is not None else draw_uniforms(self.rm, mission.edges, rng)
        self.seq_of = [int(mission.start_seq_of_stage[key]) for key in self.keys]
        self.index_of = {s: i for i, s in enumerate(self.seq_of)}
        self.last_seq = max(self.seq_of) if self.seq_of else -1
        self.decisions: dict[int, StageDecision] = {}
        self.flags: dict[int, set[str]] = collections.defaultdict(set)
        self.l = [0] * len(mission.edges)
        self.stopped = [False] * len(mission.edges)
        self.next_idx, self.open_idx = 0, None
        self.cm_on: bool | None = None      # the countermeasure as believed (None: unknown)
        self.cm_acked = False               # ... as the vehicle last acknowledged it
        self.events: list[FlightEvent] = []
        self.positions: list[tuple[float, float, float, float]] = []
        self.pos = (_NAN, _NAN, _NAN, _NAN, 0.0, 0.0, 0.0)  # lat, lon, rel alt, vehicle t, vn, ve, vd
        self._clock: collections.deque = collections.deque(maxlen=60)
        self.clock_rate = float(clock_rate)
        self.rtt = 0.002
        self.release_at: float | None = None
        self.armed_seen, self.done, self.completed, self.ended = False, False, False, False
        self.message = ""
        self.disarmed_at: float | None = None     # a disarm with stages unseen (arrival)
        self.lost_at: float | None = None
        self.loss_since_mc = False
        self.link_losses: list[list[float]] = []
        self._last_rx = time.monotonic()
        # silences judged at arrival, on the wall clock the .tlog stamps (see _on_any)
        self._wall_rx: float | None = None
        self._attach_wall = time.time()
        # the ACK-wait state below is written by the scheduler's thread and judged on the
        # reader's (_on_any): one lock, so an arrival never sees half of a wait's end
        self._wait_lock = threading.Lock()
        self._wall_t0 = time.time() - (time.monotonic() - self.t0)
        self._wait_since: float | None = None       # in an ACK wait since (wall)
        self._free_since = -math.inf                # the last ACK wait ended (wall)
        self._gap: tuple[float, float, float] | None = None
        self._silence_end: tuple[float, float] | None = None   # the last silence: (a, t) arrivals
        self._ack_wall: float | None = None         # the awaited command's final ACK came (wall)
        self._wait_deadline: float | None = None    # the wait's nominal give-up (wall)
        self._wait_command = -1
        self._latest_mc = -1
        self._next_reconnect = 0.0
        self.link, self._sub, self._rx = None, None, None
        self.countermeasure = countermeasure
        self.defend_policy = defend_policy
        self.attach(link)

    # ------------------------------------------------------------------ plumbing
    def attach(self, link: Any) -> None:
        """(Re)subscribe on ``link`` (a new one after a reconnect)."""
        for s in (self._sub, self._rx):
            if s is not None:
                s.close()
        self.link = link
        # the callback first: it has judged a message's silence before the loop can read it
        self._rx = link.subscribe(None, callback=self._on_any)
        cm = self.countermeasure
        self._sub = link.subscribe(_TYPES | (cm.types if cm is not None else frozenset()))
        if self.watch is not None:
            self.watch.attach(link)
        self._last_rx, self._attach_wall = time.monotonic(), time.time()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def event(self, kind: str, text: str = "", seq: int | None = None, idx: int | None = None) -> None:
        p = k = None
        if idx is not None:
            p, k = self.keys[idx]
        lat, lon, alt, vt = self.pos[:4]
        ev = FlightEvent(self.now(), kind, text, seq, p, k, vt, lat, lon, alt)
        self.events.append(ev)
        self._notify("on_event", ev)

    def _notify(self, method: str, *args: Any) -> None:
        err = notify(self.observer, method, *args)
        if err is not None and method != "on_event":
            self.event("OBSERVER_ERROR", err)

    # ------------------------------------------------------------------ telemetry
    def _on_position(self, m: Any) -> None:
        wall = time.monotonic()
        vt = m.time_boot_ms / 1000.0
        self.pos = (m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1000.0, vt,
                    m.vx / 100.0, m.vy / 100.0, m.vz / 100.0)
        t = wall - self.t0
        if self.disarmed_at is not None:
            self._landed_position(*self.pos[:3])
        self.positions.append((t, self.pos[0], self.pos[1], self.pos[2]))
        self._notify("on_position", t, self.pos[0], self.pos[1], self.pos[2])
        self._clock.append((wall, vt))
        w0, v0 = self._clock[0]
        if wall - w0 > 0.2 and vt > v0:
            self.clock_rate = (vt - v0) / (wall - w0)
        self._plan_release(wall)

    def _plan_release(self, wall: float) -> None:
        idx = self.open_idx
        if not (self.live and self.release_enabled and idx is not None and self.cm_on
                and idx + 1 < len(self.keys)) or self.decisions[idx].release is not None:
            self.release_at = None
            return
        p2, k2 = self.keys[idx + 1]
        game = self.route.edge_game(self.mission.edges[p2])
        nxt = decide(game, k2, self.l[p2], self.u[(p2, k2)], stopped=self.stopped[p2],
                     policy=self.defend_policy)
        if nxt.defend:
            self.release_at = None
            return
        it = self.mission.items[self.seq_of[idx]]
        lat, lon, alt, _, vn, ve, vd = self.pos
        dn = (it.x / 1e7 - lat) * _DEG
        de = (it.y / 1e7 - lon) * _DEG * math.cos(math.radians(lat))
        dist, speed = math.sqrt(dn * dn + de * de + (it.z - alt) ** 2), math.sqrt(vn * vn + ve * ve + vd * vd)
        if speed < 0.2:
            return
        margin = 0.02 + 2.0 * self.rtt  # wall s; releasing early costs nothing (detection is immediate)
        self.release_at = wall + dist / speed / max(self.clock_rate, 1e-3) - margin

    def _release(self) -> None:
        idx = self.open_idx
        self.release_at = None
        if idx is None or self._latest_mc != self.seq_of[idx] or not self.cm_on:
            return
        text, ack, sends, _ = self._command(False, self.seq_of[idx])
        self._believe(False, ack, sends)
        self.decisions[idx] = replace(self.decisions[idx], release=text, release_ack=ack)

    def backfill(self, messages: Any, after_n: int) -> None:
        """Messages that arrived before the scheduler subscribed: those after the .tlog record
        ``after_n`` (the last mission-transfer message, where the .tlog rebuild starts its
        record) are handled now, in order, and not again when the subscription delivers them."""
        for m in messages:
            n = getattr(m, "_tlog_n", None)
            if n is not None and n > after_n and n > self._skip_n:
                self._handle(m)
                self._skip_n = n

    def feed(self, m: Any) -> None:
        """Process one message from the vehicle now (what :meth:`run` does with each one; for
        replaying a recorded flight or driving the scheduler in tests)."""
        self._handle(m)

    def poll(self) -> None:
        """Check for link loss / reconnect and a due early release (once per :meth:`run` turn)."""
        self._check_link()
        if self.release_at is not None and time.monotonic() >= self.release_at:
            self._release()

    def _handle(self, m: Any) -> None:
        self._msg_wall = arrival_time(m)
        self._book_silences()
        t = m.get_type()
        if t == "GLOBAL_POSITION_INT":
            self._on_position(m)
        elif t == "MISSION_CURRENT":
            # one that arrived before the loss the loop declared since is judged as before it
            stale = (self.link_losses and self.loss_since_mc
                     and getattr(m, "_rx_t", math.inf) <= self.link_losses[-1][0])
            loss, self.loss_since_mc = self.loss_since_mc, (False if stale else self.loss_since_mc)
            self._on_current(int(m.seq), int(getattr(m, "mission_state", 0) or 0))
            if stale:
                self.loss_since_mc = loss
        elif t == "MISSION_ITEM_REACHED":
            seq = int(m.seq)
            idx = self.index_of.get(seq)
            self.event("REACHED", f"item {seq}", seq, idx)
            if idx is not None and idx in self.decisions:
                self._close(idx)
            if seq == len(self.mission.items) - 1 and seq > self.last_seq:  # the end action is done
                self._start_end()
                loiter = self.mission.items[-1].command == NAV_LOITER_UNLIM
                self._finish(True, "loitering at the goal" if loiter else f"{self.mission.end} complete")
        elif t in ("STATUSTEXT", "NAMED_VALUE_INT"):
            for kind, value in self._reports.feed(m):
                if kind == "STATUSTEXT":
                    self.event("STATUSTEXT", value)
                else:
                    self._on_report(kind, value)
        elif t == "HEARTBEAT":
            self._on_heartbeat(bool(m.base_mode & _ARMED))
        if self.countermeasure is not None and t in self.countermeasure.types:
            for kind, seq in self.countermeasure.feed(m, self):   # a measured detection
                self._on_report(kind, seq)

    def msg_arrival(self) -> float:
        return self._msg_wall

    def _finish(self, completed: bool, message: str) -> None:
        if self.done:
            return
        self.done, self.completed, self.message = True, bool(completed), message
        self._done_wall = self._msg_wall
        self.event("COMPLETE" if completed else "INCOMPLETE", message)

    # ------------------------------------------------------------------ main loop
    def run(self, timeout: float | None = None, stop: threading.Event | None = None) -> ScheduleOutcome:
        """Follow the flight until the end action completes (or ``timeout`` wall s, or ``stop``).

        A KeyboardInterrupt propagates (the caller switches the countermeasure off, see
        :meth:`switch_off`); :meth:`outcome` still gives the record so far.
        """
        deadline = None if timeout is None else time.monotonic() + float(timeout)
        while not self.done:
            if deadline is not None and time.monotonic() > deadline:
                self._msg_wall = tlog_time()
                self._finish(False, f"timed out after {timeout:g} s")
                break
            if stop is not None and stop.is_set():
                self._msg_wall = tlog_time()
                self._finish(False, "stopped")
                break
            self._check_link()
            if self.disarmed_at is not None and tlog_time() > self.disarmed_at + DISARM_WAIT:
                self._msg_wall = tlog_time()
                self._disarmed_short()
                break
            wait = 0.05
            if self.release_at is not None:
                wait = max(0.0, min(wait, self.release_at - time.monotonic()))
            m = self._sub.get(wait) if wait > 0 else self._sub.get(0)
            if m is not None and getattr(m, "_tlog_n", self._skip_n + 1) > self._skip_n:
                self._handle(m)
            if self.release_at is not None and time.monotonic() >= self.release_at:
                self._release()
        return self.outcome()
