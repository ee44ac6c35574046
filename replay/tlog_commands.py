"""The ground station's countermeasure commands in a telemetry log, as the live scheduler sent
and waited for them (a mixin of :class:`replay.tlog_stages.StageRebuilder`).

The first countermeasure ``COMMAND_LONG`` of a stage is its decision (retries: the same command
with a higher ``confirmation``), a second one its release, one after the end action started the
end's "off"; ``COMMAND_ACK`` (or the give-up: no ACK within the re-send spacing, or the stage
over) books it. While the scheduler waits it reads nothing else: the vehicle's messages that
came meanwhile are read once the wait is over (the rebuilder's backlog).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from mission.flight.progress import nominal_give_up
from mission.flight.records import FlightEvent

from .tlog_mission import SWITCH_COMMANDS, Command, ack_name

__all__ = ["CommandBook"]

_IN_PROGRESS = 5


class CommandBook:
    """Command bookkeeping of a :class:`~replay.tlog_stages.StageRebuilder` (uses its state:
    ``cmd``, ``backlog``, ``wait_idx``, ``wait_until``, ``wait_start``, ``deferred``,
    ``decisions``, ``win``, ``own_sw``, ``sent``, ``cm_on``, ``end_off``, ``now``, ...)."""

    def gcs_command(self, t: float, msg: Any) -> None:
        """A COMMAND_LONG the GCS sent (only countermeasure commands matter here)."""
        if int(msg.command) not in SWITCH_COMMANDS or self.done and self.end_off != "pending":
            return
        new = Command(t, msg, "", None, self.mission.actuator)
        c = self.cmd
        if c is not None and c.ack is None and new.key == c.key and \
                int(getattr(msg, "confirmation", 0)) > 0:
            c.sends += 1                           # a retry of the command being waited for
            c.last = t
            self.wait_until = nominal_give_up(c.t, t, c.sends, self.cmd_timeout)
            return
        if c is not None or self.wait_idx is None:
            self._end_wait(t)
        idx, role = self.open_idx, "other"
        if self.end_off == "pending" and idx is None:
            role = "end"
        elif self.wait_idx is not None:
            idx, role = self.wait_idx, "main"
        elif idx is not None and self.live:
            role = "release" if self.decisions[idx].release is None else "other"
        new.role, new.idx = role, idx
        if role in ("main", "release"):   # the live scheduler re-sends only while the vehicle
            new.mc_changed = self.latest_mc != self.seq_of[idx]    # is still on the stage
        self.cmd, self.wait_idx = new, None
        self.wait_until = nominal_give_up(t, t, 1, self.cmd_timeout)
        if self.backlog is None:
            self.backlog = []
        if self.wait_start is None:       # (a stage's own: its arrivals until now were read
            self.wait_start = t           # by a scheduler not yet waiting)

    def _ack(self, t: float, msg: Any) -> None:
        c = self.cmd
        if c is None or c.ack is not None or int(msg.command) != c.command:
            return
        if int(msg.result) == _IN_PROGRESS:          # the scheduler waits 4 timeouts more
            self.wait_until = nominal_give_up(c.t, c.last, c.sends, self.cmd_timeout, t)
            return
        c.ack, c.seconds = ack_name(int(msg.result)), t - c.t
        self._end_wait(t)

    def _end_wait(self, t: float) -> None:
        """The GCS stopped waiting (ACK, give-up, or no command came): book the command, apply
        the flags of the stage it was for, then read the messages that came meanwhile."""
        c, backlog, waited = self.cmd, self.backlog, self.wait_idx
        self.cmd, self.backlog, self.wait_idx, self.wait_start = None, None, None, None
        self.now = max(self.now, t)              # the scheduler reads on from here
        self.free_since = max(self.free_since, t)
        if c is not None:
            self._book(c)
        for idx in (waited, c.idx if c is not None and c.role == "main" else None):
            if idx is not None and idx in self.deferred:
                self.deferred.discard(idx)
                self._apply_flags(idx)
        for tm, m in backlog or ():
            self.vehicle(tm, m, replay=True)

    def _book(self, c: Command) -> None:
        if c.ack is None:
            c.ack = "SUPERSEDED" if c.mc_changed and c.sends <= self.retries else "TIMEOUT"
        t = c.t + c.seconds if math.isfinite(c.seconds) else self.now    # it took effect then
        if c.role == "main" and c.idx in self.decisions:
            self.sent.setdefault(c.idx, c.t)          # the live decision came just before
            self.decisions[c.idx] = replace(self.decisions[c.idx], command=c.text, ack=c.ack,
                                            attempts=c.sends, ack_seconds=c.seconds, defend=c.on)
            if c.idx in self.win:
                self.win[c.idx][0] = t
            if c.ack != "SUPERSEDED":
                self.cm_on = c.on
                self.own_sw.append((t, c.on))
        elif c.role == "release" and c.idx in self.decisions:
            self.decisions[c.idx] = replace(self.decisions[c.idx], release=c.text,
                                            release_ack=c.ack)
            self.cm_on = False
            self.own_sw.append((t, False))
        elif c.role == "end":
            self.cm_on, self.end_off = False, "done"
            self.own_sw.append((t, False))
            lat, lon, alt, vt = self.pos
            self.events.insert(self._end_at, FlightEvent(
                max(self.now, c.last), "END_OFF",
                f"{c.text} {c.ack}: countermeasure off for the end action", None, None, None, vt,
                lat, lon, alt))
        else:
            self.cm_on = c.on
            self.own_sw.append((t, c.on))
        if c.ack not in ("MAV_RESULT_ACCEPTED", "SUPERSEDED"):
            seq = self.decisions[c.idx].seq if c.role == "main" and c.idx in self.decisions \
                else None
            self.event("COMMAND_FAILED", f"{c.text}: {c.ack} after {c.sends} send(s)", seq,
                       t=max(self.now, c.last))
