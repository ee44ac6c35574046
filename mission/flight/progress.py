"""How vehicle progress moves a flight's stage bookkeeping: the rules shared by the live
scheduler (:mod:`mission.flight.stages`) and the .tlog rebuild (``replay.tlog_stages``), so a
rebuilt record follows the same rules; and :class:`ScheduleOutcome`, what a schedule returns.

Pure bookkeeping: no link, no I/O (replay may import it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["ScheduleOutcome", "ProgressRules", "noticed_silence", "nominal_give_up", "MISSION_COMPLETE"]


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


class ProgressRules:
    """How vehicle progress moves the stage bookkeeping: shared by the live scheduler and the
    tlog reconstruction (``replay.tlog_stages``), so a rebuilt record follows the same rules.

    Uses the host's ``index_of``, ``next_idx``, ``loss_since_mc``, ``last_seq``, ``armed_seen``,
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
        elif not armed and self.armed_seen and not self.done:
            self.event("DISARMED")
            done = self.next_idx >= len(self.keys)
            if done:
                self._start_end()
            elif self.open_idx is not None:
                self._close(self.open_idx)
            self._finish(done, "landed and disarmed" if done else
                         "the vehicle disarmed before the end of the mission")

    def _on_current(self, seq: int, state: int) -> None:
        idx = self.index_of.get(seq)
        if idx is not None:
            if idx >= self.next_idx:
                self._start(idx, late=self.loss_since_mc)
        elif seq > self.last_seq and (self.armed_seen or self.next_idx > 0):
            self._start_end()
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
