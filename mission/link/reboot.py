"""Reboot the autopilot over the link and wait until it is back and ready (``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN``).

What a reboot looks like from the ground (ArduPilot, ``GCS_MAVLINK::handle_preflight_reboot``;
field notes): ``COMMAND_ACK`` ACCEPTED, about 200 ms later the autopilot restarts; the link is
quiet for a while (ArduPilot SITL: about 3 s wall at x1), a TCP connection is closed (SITL's
port closes with the process), a UDP link simply goes quiet; then HEARTBEAT again, first with
``system_status`` MAV_STATE_BOOT, then STANDBY. Refused: MAV_RESULT_FAILED while armed,
UNSUPPORTED unless param1 is 1 (or 3, into the bootloader). Volatile state is gone afterwards
(stream rates back to the defaults: ask again); parameters, the mission, fence and rally points
are stored and stay.

:func:`reboot` follows that: param1 = 1, re-sent per the command protocol (``confirmation`` + 1
after ``ack_timeout``), but never once the vehicle shows that it reboots (heartbeat gap, a
MAV_STATE_BOOT heartbeat, the TCP link closed): a lost ACK must not reboot it twice. Then it
waits for the vehicle to be back (UDP: a heartbeat after the gap; TCP / serial: ``reopen()``
until it connects again, the old link closed) and ready (``system_status`` >= STANDBY,
:meth:`mission.link.connection.Link.wait_ready`), and returns a :class:`RebootResult` with the
link to use from then on. Every failure is one line: :class:`~planner.errors.CommandError`
(refused, no ACK and no reboot), :class:`~planner.errors.LinkError` (never went quiet, never
came back, not ready).

The quiet gap is told from the vehicle's own heartbeat period, measured first: a gap is more
than ``max(2.5 periods, 0.15 s)`` without a heartbeat (a reboot is at least the restart of the
process; SITL at speed-up S beats at S Hz).

References
----------
MAVLink ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` (246), command protocol (mavlink.io/en/services/command.html),
heartbeat / MAV_STATE; ArduPilot ``libraries/GCS_MAVLink/GCS_Common.cpp``.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from planner.errors import CommandError, LinkError

from mission.link.results import MavResult, mav_result

__all__ = ["reboot", "RebootResult", "MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN"]

MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
_BOOTING = (1, 2)                 # MAV_STATE_BOOT, MAV_STATE_CALIBRATING
_ARMED = 128                      # MAV_MODE_FLAG_SAFETY_ARMED
_NAME = f"MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN ({MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN})"


@dataclass(frozen=True)
class RebootResult:
    """A reboot done: ``link`` is the one to use from now on (the same on UDP, a new one after a
    TCP / serial reconnect, ``reopened``); ``attempts`` the commands sent, ``ack_lost`` True when
    no ACK came but the vehicle rebooted; ``quiet`` wall s from the ACK (or the last send) to the
    first sign of the new boot, ``seconds`` from the first send to ready."""

    link: Any
    reopened: bool
    attempts: int
    ack_lost: bool
    quiet: float
    seconds: float
    message: str


class _Beats:
    """The vehicle's heartbeats, watched on the reader thread: after ``mark`` (the first send), a
    heartbeat after a silence longer than ``gap``, or one saying MAV_STATE_BOOT, is the vehicle
    back from a reboot (``quiet_from``: when the silence began; ``back``: that heartbeat)."""

    def __init__(self, link: Any):
        self.lock = threading.Lock()
        self.times: list[float] = []
        self.gap, self.mark = 1.0, float("inf")
        self.quiet_from: float | None = None
        self.back: float | None = None
        if link.last_heartbeat:                    # the last one before we watched
            self.times.append(float(link.last_heartbeat))
        self.sub = link.subscribe({"HEARTBEAT"}, callback=self._on)

    def _on(self, msg: Any) -> None:
        if msg.autopilot == 8:                     # MAV_AUTOPILOT_INVALID: not the flight controller
            return
        now = time.monotonic()
        with self.lock:
            prev = self.times[-1] if self.times else self.mark
            self.times.append(now)
            if now < self.mark or self.back is not None:
                return
            start = max(prev, self.mark)
            if now - start > self.gap or int(msg.system_status) in _BOOTING:
                if self.quiet_from is None:
                    self.quiet_from = start
                self.back = now

    def last(self) -> float:
        """The last heartbeat's arrival, but not before ``mark``."""
        with self.lock:
            return max(self.times[-1], self.mark) if self.times else self.mark

    def silent(self, now: float) -> float | None:
        """When the vehicle went quiet (after ``mark``), None while it is not."""
        with self.lock:
            if self.quiet_from is None:
                start = max(self.times[-1], self.mark) if self.times else self.mark
                if now - start > self.gap:
                    self.quiet_from = start
            return self.quiet_from


def _period(beats: _Beats, wait: float) -> float:
    """The vehicle's heartbeat period: the next interval seen within ``wait`` s (1 s if none)."""
    end = time.monotonic() + wait
    while time.monotonic() < end:
        with beats.lock:
            if len(beats.times) >= 2:
                return beats.times[-1] - beats.times[-2]
        time.sleep(0.005)
    return 1.0


def reboot(link: Any, *, reopen: Callable[[], Any] | None = None, ack_timeout: float = 1.0,
           retries: int = 3, gone_timeout: float = 5.0, back_timeout: float = 30.0,
           ready_timeout: float = 30.0, heartbeat_period: float | None = None) -> RebootResult:
    """Reboot the autopilot (param1 = 1) and wait until it is back and ready (module docstring).

    Parameters
    ----------
    link : :class:`mission.link.connection.Link`
    reopen : callable returning a new Link, optional
        Reconnects a stream link (TCP, serial) the reboot closed (the sortie's: same signing key
        and .tlog writer, :func:`mission.flight.session.reconnector`); default
        :func:`mission.link.connection.open_link` on the same URL (unsigned, no .tlog).
    ack_timeout, retries : the command protocol's ACK wait and re-sends
    gone_timeout : s after the ACK within which the vehicle must go quiet
    back_timeout, ready_timeout : s to be heard again / to leave MAV_STATE_BOOT
    heartbeat_period : the vehicle's (default: measured, one interval)

    Returns
    -------
    RebootResult

    Raises
    ------
    CommandError
        Refused (MAV_RESULT_FAILED while armed, ...), or no ACK and no sign of a reboot.
    LinkError
        The link is closed, the vehicle never went quiet, never came back or never got ready.
    """
    if link.closed:
        raise LinkError(f"reboot: link {link.url} is closed")
    if not link.target_system:
        raise LinkError(f"reboot: no vehicle on {link.url} yet (no heartbeat)")
    if link.base_mode & _ARMED:
        raise CommandError(f"reboot refused: vehicle {link.target_system} is armed (ArduPilot answers "
                           f"MAV_RESULT_FAILED to {_NAME} while armed)",
                           command=MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, result=MavResult.FAILED)
    t0 = time.monotonic()
    beats = _Beats(link)
    try:
        period = float(heartbeat_period) if heartbeat_period else _period(beats, 2.5)
        beats.gap = max(2.5 * period, 0.15)
        attempts, ack_lost = _command(link, beats, ack_timeout, retries)
        quiet_from = _gone(link, beats, gone_timeout)
        new, reopened, back = _back(link, beats, reopen, back_timeout)
    finally:
        beats.sub.close()
    try:
        new.wait_ready(ready_timeout)
    except LinkError as exc:
        raise LinkError(f"reboot: vehicle back but not ready: {exc}") from None
    seconds = time.monotonic() - t0
    quiet = max(0.0, back - quiet_from)
    how = "reconnected" if reopened else "same link"
    return RebootResult(new, reopened, attempts, ack_lost, quiet, seconds,
                        f"rebooted: quiet {quiet:.1f} s, ready after {seconds:.1f} s "
                        f"({how}{', ACK lost' if ack_lost else ''})")


def _quiet(link: Any, beats: _Beats) -> float | None:
    """When the vehicle went quiet after the first send (link closed, or no heartbeat for a gap,
    or a heartbeat back from a boot), None while it talks on."""
    if link.closed:
        with beats.lock:
            if beats.quiet_from is None:
                beats.quiet_from = max(beats.times[-1], beats.mark) if beats.times else beats.mark
    return beats.silent(time.monotonic())


def _said(link: Any, since: int) -> str:
    texts = list(link.statustexts)[since:]
    return f" (vehicle: {texts[-1]!r})" if texts else ""


def _command(link: Any, beats: _Beats, ack_timeout: float, retries: int) -> tuple[int, bool]:
    """Send the command until ACKed or the vehicle reboots; (attempts, ACK lost)."""
    n_text = len(link.statustexts)
    acks: list[Any] = []
    sub = link.subscribe({"COMMAND_ACK"}, lambda a: int(a.command) == MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                         callback=acks.append)
    attempts = 0
    try:
        for confirmation in range(int(retries) + 1):
            sent = time.monotonic()
            with beats.lock:
                beats.mark = min(beats.mark, sent)
            try:
                link.send(link.mav.command_long_encode(link.target_system, link.target_component,
                                                       MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                                       min(confirmation, 255), 1, 0, 0, 0, 0, 0, 0))
            except LinkError:
                if attempts:                       # closed after a send: it reboots
                    return attempts, True
                raise
            attempts += 1
            end = sent + ack_timeout
            while time.monotonic() < end:
                for ack in list(acks):
                    r = mav_result(ack.result)
                    if r == MavResult.ACCEPTED:
                        return attempts, False
                    if r != MavResult.IN_PROGRESS:
                        hint = " (ArduPilot refuses it while armed)" if r == MavResult.FAILED else ""
                        raise CommandError(f"reboot refused: vehicle answered {r.wire_name} to {_NAME}: "
                                           f"{r.description}{hint}{_said(link, n_text)}",
                                           command=MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, result=r)
                if _quiet(link, beats) is not None:   # the ACK was lost, the vehicle reboots
                    return attempts, True
                time.sleep(0.005)
        end = time.monotonic() + beats.gap + 0.1       # no ACK at all: a gap still tells
        while time.monotonic() < end:
            if _quiet(link, beats) is not None:
                return attempts, True
            time.sleep(0.005)
    finally:
        sub.close()
    raise CommandError(f"no COMMAND_ACK for {_NAME} after {attempts} attempts {ack_timeout:g} s apart, "
                       "and the vehicle did not go quiet", command=MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                       result=MavResult.TIMEOUT)


def _gone(link: Any, beats: _Beats, timeout: float) -> float:
    """Wait until the vehicle goes quiet; when the silence began."""
    end = time.monotonic() + timeout
    while True:
        when = _quiet(link, beats)
        if when is not None:
            return when
        if time.monotonic() > end:
            raise LinkError(f"reboot: vehicle {link.target_system} acknowledged {_NAME} but its "
                            f"heartbeat never stopped within {timeout:g} s")
        time.sleep(0.005)


def _back(link: Any, beats: _Beats, reopen: Callable[[], Any] | None,
          timeout: float) -> tuple[Any, bool, float]:
    """Wait until the vehicle is heard again: a heartbeat on the same link, or (the link closed,
    TCP / serial) a new link; (link, reopened, when)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if link.closed:
            return _reconnect(link, reopen, end), True, time.monotonic()
        with beats.lock:
            back = beats.back
        if back is not None:
            return link, False, back
        time.sleep(0.005)
    raise LinkError(f"reboot: no heartbeat from vehicle {link.target_system} on {link.url} within "
                    f"{timeout:g} s of the reboot")


def _reconnect(old: Any, reopen: Callable[[], Any] | None, end: float) -> Any:
    """A new link once the vehicle listens again (the old one closed)."""
    old.close()
    if reopen is None:
        from mission.link.connection import open_link

        url = old.url.original
        reopen = lambda: open_link(url, heartbeat_timeout=1.0)  # noqa: E731
    why = "not reachable"
    while time.monotonic() < end:
        if old.url.kind == "tcp" and not _listening(old.url.host, old.url.port):
            why = "connection refused"          # still restarting (pymavlink would print and sleep 1 s)
            time.sleep(0.05)
            continue
        try:
            return reopen()
        except (LinkError, OSError) as exc:
            why = " ".join(str(exc).split())
            time.sleep(0.1)
    raise LinkError(f"reboot: could not reconnect to {old.url} after the reboot ({why})")


def _listening(host: str, port: int) -> bool:
    """Whether a TCP server accepts on (host, port) again (a probe connection, closed at once)."""
    try:
        socket.create_connection((host, port), timeout=0.5).close()
    except OSError:
        return False
    return True
