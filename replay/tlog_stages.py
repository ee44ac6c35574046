"""Stage-by-stage reconstruction of a flight from its telemetry: the scheduler's bookkeeping,
replayed on what the tlog saw.

:class:`StageRebuilder` follows the same rules as the live scheduler
(:class:`mission.flight.scheduler.Scheduler`), in the order the GCS received and sent the messages:
``MISSION_CURRENT`` starts the stage whose leg ends at that seq (stages jumped over are missed),
``MISSION_ITEM_REACHED`` closes it; the first countermeasure ``COMMAND_LONG`` of a stage is its
decision (retries: the same command with a higher ``confirmation``), a second one its release;
``COMMAND_ACK`` gives the ack; ``ATTACK seq=n`` / ``DETECTED seq=n`` (STATUSTEXT or
NAMED_VALUE_INT) flag stage n, and after L detections on an edge the edge-game is over (stopping
state, Eq. V_k - lvl1). While the live scheduler waits for an ACK it reads nothing else, so
vehicle messages that arrive meanwhile are handled after the ACK, as it did.

Only our own ground station's commands are stage decisions. Whether a stage was flown defended
is then the output's state during it (:class:`replay.tlog_outputs.OutputTrack`): the decision,
our release, another station's accepted switch, and the vehicle's own report of the output,
which wins over commands. A stage missed meanwhile keeps the state the output had. Whether
the vehicle's report showed each stage's commanded state (``confirmed``, ``switch_latency``,
``UNCONFIRMED`` events) follows the live scheduler's rule (:mod:`replay.tlog_confirm`). The
commands and their ACKs are booked by :class:`replay.tlog_commands.CommandBook`.
"""

from __future__ import annotations

import collections
import math
from dataclasses import replace
from typing import Any

import numpy as np

from mission.flight.records import FlightEvent, StageDecision
from mission.flight.vehicle_reports import ReportReader
from mission.link.items import NAV_LOITER_UNLIM
from mission.flight.progress import DISARM_WAIT, ProgressRules, noticed_silence

from .tlog_commands import CommandBook
from .tlog_confirm import confirm_stages
from .tlog_mission import Command, off_leg
from .tlog_outputs import EXTERNAL_SWITCH, stage_output

__all__ = ["StageRebuilder"]

_ARMED = 128
_NAN = math.nan
OFF_LEG_NOTE = 50.0        # m: as the live scheduler, a note when a stage starts off its leg


class StageRebuilder(CommandBook, ProgressRules):
    """Replays the scheduler's bookkeeping on a tlog's messages (module docstring).

    Parameters
    ----------
    mission : mission.link.items.Mission (seq -> stage map of the flown path)
    names : node names along the path (``edge_nodes`` of the stages)
    route : planner.route.SecureRoute or None (P(defend), stopping state, costs)
    t0 : tlog time (s since the epoch) of the record's t = 0; every ``t`` given to the methods
        is relative to it
    silence : seconds without a vehicle message that count as a link loss
    retries : command re-sends the GCS makes before giving up (live scheduler: 3)
    command_timeout : seconds the GCS waits for an ACK after a send it does not repeat (the
        live scheduler's is read from the spacing of its re-sends; unknown: generous)
    command_wait : seconds from a stage's start to its command, at most
    track : :class:`~replay.tlog_outputs.OutputTrack` of the countermeasure output (None: the
        stages' states are the decisions)
    watch : :class:`mission.link.output_watch.OutputWatch` holding the vehicle's reports of the output
        (:func:`replay.tlog_confirm.report_watch`): confirms the stages' switches (None: nothing
        reports the output, ``confirmed`` stays None)
    """

    def __init__(self, mission: Any, names: tuple, route: Any, t0: float, *,
                 silence: float = 2.0, retries: int = 3, command_timeout: float = 1.5,
                 command_wait: float = 0.5, track: Any = None, watch: Any = None,
                 timeline: Any = None):
        self.mission, self.names, self.route, self.t0 = mission, names, route, float(t0)
        self.silence, self.retries = float(silence), int(retries)
        self.cmd_timeout, self.cmd_wait = float(command_timeout), float(command_wait)
        self.live = not mission.baked
        self.keys = sorted(mission.start_seq_of_stage, key=lambda k: mission.start_seq_of_stage[k])
        self.seq_of = [int(mission.start_seq_of_stage[k]) for k in self.keys]
        self.index_of = {s: i for i, s in enumerate(self.seq_of)}
        self.last_seq = max(self.seq_of) if self.seq_of else -1
        self.decisions: dict[int, StageDecision] = {}
        self.flags: dict[int, set] = collections.defaultdict(set)
        self._reports = ReportReader()                  # attacks, detections, texts
        self.l = [0] * len(mission.edges)
        self.stopped = [False] * len(mission.edges)
        self.next_idx, self.open_idx = 0, None
        self.cm_on: bool | None = None
        self.events: list[FlightEvent] = []
        self.positions: list[tuple] = []
        self.pos = (_NAN, _NAN, _NAN, _NAN)
        self.armed_seen = self.done = self.completed = self.ended = False
        self.message = "the telemetry log ends before the end of the mission"
        self.loss_since_mc = False
        self.link_losses: list[list[float]] = []
        self.last_rx: float | None = None         # the last vehicle message's arrival
        self.free_since = -math.inf               # the GCS's last wait ended then
        self.wait_start: float | None = None      # the GCS's ACK wait began (its first send)
        self.latest_mc = -1                       # seq of the last MISSION_CURRENT that arrived
        self.restore_at: float | None = None      # LINK_RESTORED when this arrival is read
        self.now = 0.0
        self.cmd: Command | None = None
        self.backlog: list | None = None          # vehicle messages while the GCS waits
        self.wait_idx: int | None = None          # the stage whose command is awaited
        self.wait_until = 0.0                     # ... until this time at the latest
        self.deferred: set[int] = set()           # live stages whose flags wait for the command
        self.end_off: str | None = None           # "pending": the end action's "off" is due
        self._end_at = 0
        self.track = track
        self.msg_t = 0.0                          # arrival of the message being read
        self.win: dict[int, list] = {}            # stage -> [decision in effect, closed, start]
        self.miss_t: dict[int, float] = {}        # missed stage -> when it was booked
        self.own_sw: list[tuple] = []             # (t, on) of our own booked switches
        self.watch = watch
        self.timeline = timeline
        self.sent: dict[int, float] = {}          # stage -> first send of its command
        self.closed_detected: dict[int, bool] = {}    # stage -> detected when it closed
        self.done_at: float | None = None         # the scheduler was done then
        self.disarmed_at: float | None = None     # a disarm with stages unseen (arrival)

    # -------------------------------------------------------------------------- bookkeeping
    def event(self, kind: str, text: str = "", seq: int | None = None,
              idx: int | None = None, t: float | None = None) -> None:
        p = k = None
        if idx is not None:
            p, k = self.keys[idx]
        lat, lon, alt, vt = self.pos
        self.events.append(FlightEvent(self.now if t is None else t, kind, text, seq, p, k, vt,
                                       lat, lon, alt))

    def _defend_probability(self, p: int, k: int) -> float:
        game = self._edge_game(p)
        if game is None:
            return _NAN
        Y = np.asarray(game.defender_by_detections, dtype=float)
        if not self.live:                    # baked: y_k*(0), decided before the flight
            return float(1.0 - Y[k - 1, 0, -1])
        if self.stopped[p]:
            return 0.0
        return float(1.0 - Y[k - 1, min(self.l[p], Y.shape[1] - 1), -1])

    def _new_decision(self, idx: int, source: str, note: str = "") -> StageDecision:
        p, k = self.keys[idx]
        lat, lon, alt, vt = self.pos
        defend = bool(self.cm_on) if source == "missed" else False
        if source == "missed":
            self.miss_t[idx] = self.msg_t
        if source == "baked":
            do = self.mission.do_seq_of_stage.get((p, k))
            if do is not None:
                it = self.mission.items[do]
                defend = self.mission.actuator.is_on(it.param2 if it.command != 187 else
                                                     it.params[self.mission.actuator.index - 1])
        off = off_leg(self.mission.items, self.seq_of[idx], self.pos[:3])
        if off > OFF_LEG_NOTE and source != "missed":
            note = "; ".join(x for x in (note, f"position {off:.0f} m off the stage's leg") if x)
        return StageDecision(p, int(self.mission.edges[p]), (self.names[p], self.names[p + 1]), k,
                             self.seq_of[idx], self.now, vt, lat, lon, alt, self.l[p],
                             self._defend_probability(p, k), _NAN, bool(defend), self.stopped[p],
                             source, off_leg=off, note=note)

    def _start(self, idx: int, late: bool) -> None:
        if self.open_idx is not None:
            self._close(self.open_idx)
        for j in range(self.next_idx, idx):
            self._miss(j)
        self.next_idx, self.open_idx = idx + 1, idx
        self.win[idx] = [self.msg_t, None, self.msg_t]
        source = "baked" if not self.live else ("late" if late else "live")
        dec = self._new_decision(idx, source, "commanded after a link loss" if late else "")
        if not self.live:
            do = self.mission.do_seq_of_stage.get(self.keys[idx])
            dec = replace(dec, command=f"mission item {do}" if do is not None else None)
            self.cm_on = dec.defend
            self.own_sw.append((self.msg_t, dec.defend))     # the mission's DO item
        self.decisions[idx] = dec
        if self.live:                        # the scheduler sends the command now, waits for
            self.deferred.add(idx)           # its ACK, and only then reads on (flags included)
            self.wait_idx, self.wait_until, self.backlog = idx, self.now + self.cmd_wait, []
            self.wait_start = None           # its ACK wait starts at the send (gcs_command)
        else:
            self._apply_flags(idx)

    def _close(self, idx: int) -> None:
        d = self.decisions[idx]
        if self.live and d.command is None and d.source != "missed":   # never commanded
            self.decisions[idx] = replace(d, source="missed", defend=bool(self.cm_on),
                                          note="no countermeasure command in the log")
        if idx in self.deferred:
            self.deferred.discard(idx)
            self._apply_flags(idx)
        d = self.decisions[idx]
        self.closed_detected.setdefault(idx, d.detected)
        if idx in self.win and self.win[idx][1] is None:
            self.win[idx][1] = self.msg_t
        if not d.closed:
            self.decisions[idx] = replace(d, closed=True)
        if self.open_idx == idx:
            self.open_idx = None

    def _start_end(self) -> None:
        if not self._close_path():
            return
        if self.live and self.cm_on is not False:    # the scheduler switches it off now
            self.end_off, self._end_at = "pending", len(self.events)

    def msg_arrival(self) -> float:
        return self.msg_t

    def _finish(self, completed: bool, message: str) -> None:
        self.done, self.completed, self.message = True, bool(completed), message
        self.done_at = self.now
        self.event("COMPLETE" if completed else "INCOMPLETE", message)

    # -------------------------------------------------------------------------- telemetry
    def vehicle(self, t: float, msg: Any, *, replay: bool = False) -> None:
        """A message from the vehicle, in the order the GCS received it (``replay``: read now,
        after a wait, but it arrived earlier)."""
        if self.done:
            return
        if self.disarmed_at is not None and t > self.disarmed_at + DISARM_WAIT:
            self._disarmed_short()                 # no position in time: not at the goal
            return
        if self.backlog is not None and t > self.wait_until:
            self._end_wait(self.wait_until)        # it gave up before this message came
            if self.done:
                return
        self.msg_t = t
        if not replay:
            self._arrival(t)
        mtype = msg.get_type()
        if mtype == "MISSION_CURRENT" and not replay:
            self.latest_mc = int(msg.seq)          # as the live link keeps it, at arrival
        if self.backlog is not None:               # the GCS is waiting (command or ACK)
            c = self.cmd
            if c is not None and mtype == "COMMAND_ACK" and int(msg.command) == c.command:
                self._ack(t, msg)
                return
            if c is not None and mtype == "MISSION_CURRENT" and c.idx is not None and \
                    int(msg.seq) != self.seq_of[c.idx]:
                c.mc_changed = True
            self.backlog.append((t, msg))
            return
        self.now = max(self.now, t)
        if self.restore_at is not None and t >= self.restore_at:
            lost, back = self.link_losses[-1]
            self.event("LINK_RESTORED", f"telemetry back after {back - lost:.1f} s of silence")
            self.restore_at = None
        if mtype == "GLOBAL_POSITION_INT":
            self.pos = (msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                        msg.time_boot_ms / 1000.0)
            if self.disarmed_at is not None:
                self._landed_position(*self.pos[:3])
            self.positions.append((t, self.pos[0], self.pos[1], self.pos[2]))
        elif mtype == "MISSION_CURRENT":
            self._on_current(int(msg.seq), int(getattr(msg, "mission_state", 0) or 0))
        elif mtype == "MISSION_ITEM_REACHED":
            self._on_reached(int(msg.seq))
        elif mtype in ("STATUSTEXT", "NAMED_VALUE_INT"):   # read as the live scheduler does
            for kind, value in self._reports.feed(msg):
                if kind == "STATUSTEXT":
                    self.event("STATUSTEXT", value)
                else:
                    self._on_report(kind, value)
        elif mtype == "HEARTBEAT":
            self._on_heartbeat(bool(msg.base_mode & _ARMED))
        elif mtype == "COMMAND_ACK":
            self._ack(t, msg)

    def _arrival(self, t: float) -> None:
        """Link check at each arrival: a silence longer than ``silence`` counts as a loss only
        if the scheduler could see it, i.e. was not waiting for an ACK all along."""
        a, self.last_rx = self.last_rx, t
        tau = noticed_silence(a, t, self.silence, self.free_since,
                              self.wait_start if self.backlog is not None else None)
        if tau is None:
            return
        self.link_losses.append([a, t])
        self.event("LINK_LOST", f"no message from the vehicle for {tau - a:.1f} s", t=tau)
        self.loss_since_mc, self.restore_at = True, t

    def _on_reached(self, seq: int) -> None:
        idx = self.index_of.get(seq)
        self.event("REACHED", f"item {seq}", seq, idx)
        if idx is not None and idx in self.decisions:
            self._close(idx)
        if seq == len(self.mission.items) - 1 and seq > self.last_seq:
            self._start_end()
            loiter = self.mission.items[-1].command == NAV_LOITER_UNLIM
            self._finish(True, "loitering at the goal" if loiter else
                         f"{self.mission.end} complete")

    def _flaggable(self, idx: int) -> bool:
        return idx not in self.deferred        # the GCS reads it after the command's ACK

    def external(self, sw: Any) -> None:
        """Another station's switch command was answered (an EXTERNAL_SWITCH event)."""
        idx = self.open_idx
        self.event(EXTERNAL_SWITCH, sw.describe(), self.seq_of[idx] if idx is not None else None,
                   idx, t=sw.t)

    # -------------------------------------------------------------------------- outcome
    def finish(self, t_end: float) -> list[StageDecision]:
        """End of the log: book a pending command, close the open stage; the stages with their
        field-accounting costs (:func:`mission.flight.stage_plan.flown_costs`), in flight order."""
        while self.backlog is not None:
            self._end_wait(t_end)
        if self.disarmed_at is not None:
            self._disarmed_short()
        self.msg_t = max(self.msg_t, t_end)
        if self.open_idx is not None:
            self._close(self.open_idx)
        for idx in sorted(self.deferred):
            self._close(idx)
        confirm_stages(self, self.watch, self.msg_t, self.timeline)   # of the commanded states
        if self.track is not None:               # flown defended or not: the output's state
            for i, d in self.decisions.items():
                self.decisions[i] = stage_output(self.track, d, self.win.get(i),
                                                 self.miss_t.get(i), self.own_sw)
        idxs = sorted(self.decisions)
        stages = [self.decisions[i] for i in idxs]
        if self.route is not None:
            from mission.flight.stage_plan import flown_costs
            from mission.flight.stage_truth import applied_cell

            outs = [(d.path_index, d.stage, applied_cell(d), d.attack, d.detected) for d in stages]
            costs = flown_costs(self.route, self.mission.edges, outs)
            stages = [replace(d, cost=float(c)) for d, (c, _) in zip(stages, costs)]
        return stages
