"""Switching the countermeasure over the command protocol (a mixin of
:class:`mission.flight.scheduler.Scheduler`): one ``COMMAND_LONG`` per switch, the ``COMMAND_ACK``
awaited and the command re-sent with ``confirmation`` + 1, never once the stage is over
(``SUPERSEDED``); the ACK wait is bracketed for the link-silence rule (``_wait_since`` /
``_free_since``, :func:`mission.flight.progress.noticed_silence`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from planner.errors import LinkError

from mission.flight.progress import nominal_give_up
from mission.link.command import command_name
from mission.link.io import arrival_time
from mission.link.results import MavResult, mav_result

if TYPE_CHECKING:
    from mission.flight.scheduler import Scheduler

    _Base = Scheduler
else:
    _Base = object

__all__ = ["Switching"]


class Switching(_Base):
    """The scheduler's commands (uses its ``mission``, ``link``, timing and event attributes)."""

    def _command(self, on: bool, valid_seq: int | None = None) -> tuple[str, str, int, float]:
        """Switch the countermeasure; (command text, ack name, sends, seconds). Re-sends only
        while the vehicle is still on ``valid_seq`` (when given)."""
        act = self.mission.actuator
        cmd, params = act.command(on)
        args = (f"{params[0]:g}, {params[1]:g}" if act.kind != "actuator"
                else f"param{act.index}={params[act.index - 1]:g}")
        text = f"{command_name(cmd).replace('MAV_CMD_', '')}({args})"
        link, t_start = self.link, time.monotonic()
        with self._wait_lock:
            self._ack_wall, self._wait_deadline, self._wait_command = None, None, int(cmd)
            self._wait_since, self._first_send = time.time(), None
        try:
            out = self._command_wait(link, cmd, params, text, valid_seq, t_start)
            cm = getattr(self, "countermeasure", None)
            if cm is not None and out[2] and out[1] != "SUPERSEDED":
                cm.switch(on, self.now())
            return out
        finally:   # the wait ended when the ACK arrived, or at the nominal give-up
            with self._wait_lock:
                end = self._ack_wall if self._ack_wall is not None else self._wait_deadline
                self._wait_since, self._wait_deadline = None, None
                self._free_since = end if end is not None else time.time()

    def _nominal_give_up(self, sent: list[float], after: float | None = None) -> None:
        """The wait's give-up as the .tlog rebuild infers it (:func:`nominal_give_up`): judging
        the link's silence against it, not against when a busy loop really woke, lets a rebuilt
        record notice the same losses as the live one."""
        end = nominal_give_up(sent[0], sent[-1], len(sent), self.command_timeout, after)
        with self._wait_lock:
            self._wait_deadline = end

    def _command_wait(self, link: Any, cmd: int, params: Any, text: str, valid_seq: int | None,
                      t_start: float) -> tuple[str, str, int, float]:
        sends, result = 0, MavResult.TIMEOUT
        try:
            with link.subscribe({"COMMAND_ACK"}, lambda a: int(a.command) == cmd) as sub:
                sent: list[float] = []
                for confirmation in range(self.command_retries + 1):
                    if confirmation and valid_seq is not None and self._latest_mc != valid_seq:
                        return text, "SUPERSEDED", sends, time.monotonic() - t_start
                    msg = link.mav.command_long_encode(link.target_system, link.target_component,
                                                       cmd, confirmation, *params)
                    link.send(msg)
                    sends += 1
                    sent.append(getattr(msg, "_tx_wall", None) or time.time())
                    if sends == 1:
                        self._first_send = sent[0]
                    self._nominal_give_up(sent)
                    deadline = time.monotonic() + self.command_timeout
                    ack = None
                    while (left := deadline - time.monotonic()) > 0:
                        ack = sub.get(left)
                        if ack is None or mav_result(ack.result) != MavResult.IN_PROGRESS:
                            break
                        deadline = time.monotonic() + 4 * self.command_timeout
                        self._nominal_give_up(sent, arrival_time(ack))
                    if ack is not None:
                        result = mav_result(ack.result)
                        break
        except (LinkError, OSError) as exc:
            return text, f"LINK_ERROR ({' '.join(str(exc).split())})", sends, time.monotonic() - t_start
        seconds = time.monotonic() - t_start
        if result == MavResult.ACCEPTED:
            self.rtt = 0.8 * self.rtt + 0.2 * (seconds / max(1, sends))
        name = result.wire_name
        if result != MavResult.ACCEPTED:
            self.event("COMMAND_FAILED", f"{text}: {name} after {sends} send(s)", valid_seq)
        return text, name, sends, seconds

    def _believe(self, on: bool, ack: str, sends: int) -> None:
        """What the countermeasure is now, after a switch to ``on`` answered ``ack``: that
        state once the vehicle ACCEPTED it; unknown (None: either way) after sends it never
        acknowledged (a lost ACK, or a lost command: only the vehicle's report can tell);
        unchanged when nothing was sent. ``cm_acked`` keeps the last state acknowledged."""
        if ack == MavResult.ACCEPTED.wire_name:
            self.cm_on = self.cm_acked = bool(on)
        elif sends and self.cm_on is not bool(on):
            self.cm_on = None

    def switch_off(self, timeout: float = 0.5) -> str:
        """One "off" command with a short timeout (Ctrl-C, end of flight); returns the ACK name."""
        saved = self.command_timeout, self.command_retries
        self.command_timeout, self.command_retries = float(timeout), 0
        try:
            _, ack, _, _ = self._command(False)
        finally:
            self.command_timeout, self.command_retries = saved
        if ack == MavResult.ACCEPTED.wire_name:
            self.cm_on = self.cm_acked = False
        return ack

