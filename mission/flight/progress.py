"""How vehicle progress moves a flight's stage bookkeeping: the rules shared by the live
scheduler (:mod:`mission.flight.stages`) and the .tlog rebuild (``replay.tlog_stages``), so a
rebuilt record follows the same rules; and :class:`ScheduleOutcome`, what a schedule returns.

Pure bookkeeping: no link, no I/O (replay may import it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["ScheduleOutcome", "ProgressRules", "noticed_silence", "nominal_give_up", "MISSION_COMPLETE",
           "landed_at_goal", "DISARM_WAIT"]


@dataclass(frozen=True)
class ScheduleOutcome:
    """What :meth:`Scheduler.run` returns (the parts of :class:`mission.flight.records.FlightResult` it
    knows): closed stages in flight order, events, (t, lat, lon, alt) positions, missed
    (path_index, stage), (t_lost, t_restored) link losses, detections, whether the end action
    completed, a one-line message, and the last commanded countermeasure state."""

    stages: tuple
    events: tuple
    positions: tuple
    missed: tuple
    link_losses: tuple
    detections: int
    completed: bool
    message: str
    cm_on: bool | None


#: MISSION_CURRENT.mission_state of a finished mission (MAVLink MISSION_STATE_COMPLETED).
MISSION_COMPLETE = 5


def noticed_silence(last: float | None, now: float, silence: float, free_since: float,
                    wait_since: float | None) -> float | None:
    """When the scheduler noticed a silence from ``last`` to ``now`` (message arrivals), or None.

    A gap over ``silence`` s is a link loss if the scheduler could see it: it notices at
    ``tau = max(last + silence, free_since)`` (the end of its last ACK wait), unless it was in
    an ACK wait (since ``wait_since``) from before ``tau`` until ``now``. The live scheduler and
    the .tlog reconstruction apply this same rule on the same clock.
    """
    if last is None or now - last <= silence:
        return None
    tau = max(last + silence, free_since)
    return tau if tau < (wait_since if wait_since is not None else now) else None


def nominal_give_up(first: float, last: float, sends: int, timeout: float,
                    in_progress_at: float | None = None) -> float:
    """When an ACK wait ends without an ACK, on the .tlog's clock, from the send stamps alone:
    one re-send spacing after the last of ``sends`` sends (``timeout`` while there is one), or 4
    spacings after an IN_PROGRESS answer at ``in_progress_at``. The live scheduler and the .tlog
    reconstruction judge link silences against this same end."""
    step = (last - first) / (sends - 1) if sends > 1 else timeout
    return in_progress_at + 4 * step if in_progress_at is not None else last + step


#: metres (horizontal) and metres above home within which a disarmed vehicle is "landed at the
#: goal" (ArduCopter lands within a metre or two of its NAV_LAND point in SITL)
GOAL_RADIUS, GROUND_ALT = 15.0, 3.0
#: s after a disarm with stages unseen that a position may take to arrive (then: incomplete)
DISARM_WAIT = 3.0


def landed_at_goal(mission, lat: float, lon: float, alt: float) -> bool:
    """The position ``lat, lon`` (deg), ``alt`` (m above home) is on the ground at the landing
    point of ``mission`` (its last item, a NAV_LAND with a position; False for other ends)."""
    import math

    last = mission.items[-1] if mission.items else None
    if last is None or last.command != 21 or not (last.x or last.y) or not math.isfinite(lat):
        return False
    dn = (last.x / 1e7 - lat) * 111319.49
    de = (last.y / 1e7 - lon) * 111319.49 * math.cos(math.radians(lat))
    return math.hypot(dn, de) <= GOAL_RADIUS and alt <= GROUND_ALT


class ProgressRules:
    """How vehicle progress moves the stage bookkeeping: shared by the live scheduler and the
    tlog reconstruction (``replay.tlog_stages``), so a rebuilt record follows the same rules.

    Uses the host's ``index_of``, ``next_idx``, ``loss_since_mc``, ``last_seq``, ``armed_seen``,
    ``disarmed_at`` (a disarm seen with stages unseen: the next position decides),
    ``ended``, ``flags``, ``mission``, ``keys``, ``seq_of``, ``decisions`` and its ``_start``,
    ``_close``, ``_miss``, ``_new_decision``, ``event``, ``_start_end``, ``_finish``.
    """

    def _edge_game(self, p: int):
        """The edge-game of the path's p-th edge (None when no route is known)."""
        return None if self.route is None else self.route.edge_game(self.mission.edges[p])

    def _on_stop(self, idx: int) -> None:
        """Hook: the edge-game stopped (L detections) during stage ``idx``."""

    def _flaggable(self, idx: int) -> bool:
        """Hook: may a report be applied to stage ``idx`` now (else when the stage opens)."""
        return True

    def _on_report(self, kind: str, seq: int) -> None:
        """An ATTACK / DETECTED report about item ``seq`` (kept per seq; applied to its stage
        if that has opened)."""
        flag = "attack" if kind == "ATTACK" else "detected"
        if flag in self.flags[seq]:
            return
        self.flags[seq].add(flag)
        idx = self.index_of.get(seq)
        self.event("ATTACK" if flag == "attack" else "DETECTED", f"{kind} seq={seq}", seq, idx)
        if idx is not None and idx in self.decisions and self._flaggable(idx):
            self._flag(idx, flag)

    def _close_path(self) -> bool:
        """The end action started: close the open stage, mark the unseen ones missed; False if
        that happened already."""
        if self.ended:
            return False
        self.ended = True
        if self.open_idx is not None:
            self._close(self.open_idx)
        for j in range(self.next_idx, len(self.keys)):
            self._miss(j)
        self.next_idx = len(self.keys)
        return True

    def _apply_flags(self, idx: int) -> None:
        for flag in sorted(self.flags.get(self.seq_of[idx], ())):
            self._flag(idx, flag)

    def _flag(self, idx: int, flag: str) -> None:
        """An ATTACK / DETECTED report for stage ``idx``: the stopping state after L detections."""
        d = self.decisions[idx]
        if flag == "attack" and not d.attack:
            self.decisions[idx] = replace(d, attack=True)
        elif flag == "detected" and not d.detected:
            note = d.note
            if not d.defend and not d.missed:
                note = "detected by the previous stage's countermeasure (still on at the leg start)"
            self.decisions[idx] = d = replace(d, detected=True, note=note)
            p = d.path_index
            self.l[p] += 1
            game = self._edge_game(p)
            if game is not None and self.l[p] >= int(game.detections) and not self.stopped[p]:
                self.stopped[p] = True
                self.event("STOP", f"edge-game over after {self.l[p]} detection(s): countermeasure "
                           "off for the rest of the edge", d.seq, idx)
                self._on_stop(idx)

    def _on_heartbeat(self, armed: bool) -> None:
        if armed and not self.armed_seen:
            self.armed_seen = True
            self.event("ARMED")
        elif not armed and self.armed_seen and not self.done and self.disarmed_at is None:
            if self.next_idx == 0 and not any(p[3] > GROUND_ALT for p in self.positions):
                # never off the ground: ArduCopter's own disarm after a lost takeoff command
                # (DISARM_DELAY); the sortie arms it again
                self.armed_seen = False
                self.event("DISARMED", "before the take-off: waiting for it to arm again")
                return
            self.event("DISARMED")
            done = self.next_idx >= len(self.keys)
            if done:
                self._start_end()
                self._finish(True, "landed and disarmed")
            else:       # stages unseen: where did it land? (the next position tells)
                self.disarmed_at = self.msg_arrival()

    def msg_arrival(self) -> float:
        """Hook: the arrival (s, the host's record clock) of the message being handled."""
        return 0.0

    def _landed_position(self, lat: float, lon: float, alt: float) -> None:
        """A position after a disarm with stages unseen (the link was down): landed at the
        goal of a mission that ends with a landing means the vehicle flew it all (the unseen
        stages are booked missed); anywhere else it did not."""
        if self.disarmed_at is None or self.done:
            return
        unseen = len(self.keys) - self.next_idx
        if landed_at_goal(self.mission, lat, lon, alt):
            self._start_end()
            self._finish(True, f"landed at the goal and disarmed; {unseen} stage(s) flown while "
                               "the link was down (missed)")
        else:
            self._disarmed_short()

    def _disarmed_short(self) -> None:
        """A disarm with stages unseen and no sign of the goal (position elsewhere, or none
        came in time): the mission was not completed."""
        if self.done:
            return
        if self.open_idx is not None:
            self._close(self.open_idx)
        self._finish(False, "the vehicle disarmed before the end of the mission")

    def _on_current(self, seq: int, state: int) -> None:
        idx = self.index_of.get(seq)
        if idx is not None:
            if idx >= self.next_idx:
                self._start(idx, late=self.loss_since_mc)
        elif seq > self.last_seq and (self.armed_seen or self.next_idx > 0):
            self._start_end()
        elif self.next_idx > 0:      # a step back (ArduCopter's reset to item 1 after landing):
            return                   # it tells nothing of the stages flown while unheard
        self.loss_since_mc = False
        if state == MISSION_COMPLETE and self.armed_seen and self.mission.end == "loiter" \
                and self.next_idx >= len(self.keys):
            self._start_end()
            self._finish(True, "mission complete (loitering at the goal)")

    def _miss(self, j: int) -> None:
        reason = "link lost" if self.loss_since_mc else "MISSION_CURRENT not received"
        self.decisions[j] = self._new_decision(j, "missed", f"stage started unseen ({reason})")
        self._apply_flags(j)
        self.event("MISSED", f"no command sent ({reason})", self.seq_of[j], j)
        self._close(j)
