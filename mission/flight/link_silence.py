"""Link silences of the live scheduler (a mixin of :class:`mission.flight.scheduler.Scheduler`).

A silence of the vehicle over ``silence`` s is a link loss when the scheduler could have seen it,
i.e. was not in one ACK wait all along (:func:`mission.flight.progress.noticed_silence`, the rule
the .tlog rebuild applies). It is judged at each arrival on the reader thread (:meth:`_on_any`),
on the stamp the link gave the message (the .tlog's), against the ACK-wait state that
:mod:`mission.flight.switching` keeps under ``_wait_lock``; the loop notices a silence that goes
on (:meth:`_check_link`) against the link's stamp of the vehicle's last message, taken before
any subscriber runs. A loss runs from the arrival before the silence to the one that ended it.
A closed TCP link is reopened through ``reconnect``.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from planner.errors import LinkError

from mission.flight.progress import noticed_silence
from mission.link.io import arrival_time

if TYPE_CHECKING:
    from mission.flight.scheduler import Scheduler

    _Base = Scheduler
else:
    _Base = object

__all__ = ["LinkSilence"]

_IN_PROGRESS = 5     # MAV_RESULT_IN_PROGRESS: the command runs on, the wait goes on
_NAN = math.nan


class LinkSilence(_Base):
    """The scheduler's link-loss bookkeeping (uses its ``link``, ``silence``, ``lost_at``,
    ``link_losses``, ``loss_since_mc``, ACK-wait and event attributes)."""

    def _on_any(self, msg: Any) -> None:  # reader thread: keep it tiny
        """Every arrival: a silence over ``silence`` s before it is a link loss if the scheduler
        could have seen it, i.e. was not in one ACK wait all along (the rule the .tlog
        reconstruction applies, on the same clock; the loop's own check may come too late on
        a busy machine)."""
        t = arrival_time(msg)   # the stamp its .tlog record has
        a, self._wall_rx = self._wall_rx, t
        self._last_rx = time.monotonic()
        mtype = msg.get_type()
        if a is not None and t - a > self.silence:
            self._silence_end = (a, t)       # where any loss of this silence ends (the restore)
        with self._wait_lock:
            if self.lost_at is None:
                waiting, free = self._wait_since, self._free_since
                end = self._ack_wall if self._ack_wall is not None else self._wait_deadline
                if waiting is not None and end is not None and t > end:
                    waiting, free = None, max(free, end)   # the wait was over (ACK or give-up)
                tau = noticed_silence(a, t, self.silence, free, waiting)
                if tau is not None:
                    self._gap = (a, t, tau)
            if mtype == "COMMAND_ACK" and self._wait_since is not None and \
                    int(msg.command) == self._wait_command and int(msg.result) != _IN_PROGRESS:
                self._ack_wall = t
        if mtype == "MISSION_CURRENT":
            self._latest_mc = int(msg.seq)
            msg._rx_t = t - self._wall_t0   # arrival, to order it against a link loss
        if self.timeline is not None:       # (after the silence rule: it is the time-critical part)
            self.timeline.feed(msg)

    def _book_silences(self) -> None:
        """Before a message is handled: book the link loss its arrival rule noticed (a silence
        the loop did not see live), or the end of the loss the loop declared."""
        gap, self._gap = self._gap, None
        if gap is not None and self.lost_at is None:   # a silence the loop did not see live
            a, t, tau = gap
            self.loss_since_mc = True
            self.link_losses.append([a - self._wall_t0, t - self._wall_t0])
            self.event("LINK_LOST", f"no message from the vehicle for {tau - a:.1f} s")
            self.event("LINK_RESTORED", f"telemetry back after {t - a:.1f} s of silence")
            self._request_current()
        if self.lost_at is not None and self._last_rx > self.lost_at:  # telemetry is back
            end, start = self._silence_end, self.link_losses[-1][0]
            # at the arrival that ended the silence the loss began with (else: now)
            same = end is not None and abs(end[0] - self._wall_t0 - start) < 1e-6
            self.link_losses[-1][1] = end[1] - self._wall_t0 if same else self.now()
            silent = self.link_losses[-1][1] - self.link_losses[-1][0]
            self.event("LINK_RESTORED", f"telemetry back after {silent:.1f} s of silence")
            self.lost_at = None
            self._request_current()

    def _last_arrival(self) -> float:
        """The wall stamp of the vehicle's last message: the link's, taken the moment it stamped
        the message (before its subscribers run), else the last one :meth:`_on_any` saw, and
        not before the link was attached."""
        stamps = (getattr(self.link, "last_rx_wall", None), self._wall_rx, self._attach_wall)
        return max(x for x in stamps if x is not None)

    def _check_link(self) -> None:
        now, wall = time.monotonic(), time.time()
        last = self._last_arrival()
        # not before the last wait's nominal end: a message stamped before it was read in the
        # wait (the rule _on_any applies to each arrival, and the .tlog rebuild too)
        if self.lost_at is None and wall - last > self.silence and wall > self._free_since:
            self.lost_at = now
            self.loss_since_mc = True
            self.link_losses.append([last - self._wall_t0, _NAN])
            self.event("LINK_LOST", f"no message from the vehicle for {wall - last:.1f} s")
        if self.lost_at is not None:
            if self.link.closed and self.reconnect is not None and now >= self._next_reconnect:
                self._next_reconnect = now + 1.0
                try:
                    self.attach(self.reconnect())
                    self.event("RECONNECTED", str(self.link.url))
                except (LinkError, OSError) as exc:
                    self.event("RECONNECT_FAILED", " ".join(str(exc).split()))

    def _request_current(self) -> None:
        """Ask for MISSION_CURRENT now (``MAV_CMD_REQUEST_MESSAGE``, not waiting for the ACK), so
        the stages flown while the link was silent are known at once."""
        link = self.link
        try:
            link.send(link.mav.command_long_encode(link.target_system, link.target_component, 512, 0,
                                                   42, 0, 0, 0, 0, 0, 0))
        except (LinkError, OSError):
            pass
