"""Timers of the mission transfers (:mod:`mission.link.mission_protocol`): round-trip estimate,
backed-off waits, restart budget, whole-transfer deadline.

The rules, and where the numbers come from, are written once, in the docstring of
:mod:`mission.link.mission_transfer` ("Timeouts and retries"); this module only computes them.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

__all__ = ["RoundTrip", "Timing", "Machine", "default_deadline", "ACK_TIMEOUT", "RETRY_TIMEOUT", "MAX_RETRIES",
           "RESTARTS", "MAVSDK_TIMEOUT", "ARDUPILOT_REREQUEST", "ARDUPILOT_UPLOAD_TIMEOUT"]

#: QGroundControl ``PlanManager::_ackTimeoutMilliseconds`` (1500): wait for MISSION_COUNT's
#: first request / REQUEST_LIST's MISSION_COUNT; also the cap of a backed-off item wait
ACK_TIMEOUT = 1.5
#: QGroundControl ``PlanManager::_retryTimeoutMilliseconds`` (250): first wait for an item's answer
RETRY_TIMEOUT = 0.25
#: QGroundControl ``PlanManager::_maxRetryCount`` and MAVSDK ``MavlinkMissionTransferClient::retries`` (5)
MAX_RETRIES = 5
#: fresh MISSION_COUNT / MISSION_REQUEST_LIST after a stall (neither QGC nor MAVSDK restart)
RESTARTS = 2
#: MAVSDK ``Mavsdk::set_timeout_s`` default (0.5 s, one timeout for every wait)
MAVSDK_TIMEOUT = 0.5
#: ArduPilot ``MissionItemProtocol::update``: a missing item re-requested after 1000 ms (vehicle time)
ARDUPILOT_REREQUEST = 1.0
#: ArduPilot ``MissionItemProtocol::upload_timeout_ms``: an upload with no accepted item for 8 s is cancelled
ARDUPILOT_UPLOAD_TIMEOUT = 8.0


def default_deadline(items: int, timeout: float, item_timeout: float, retries: int, restarts: int) -> float:
    """The whole-transfer deadline when none is given: each attempt (the first and every
    restart) may spend its whole opening budget plus 8 item timeouts per item (an item takes
    about 2 item timeouts on average at 30 % frame loss with ArduCopter's re-requests)."""
    return (restarts + 1) * ((retries + 1) * timeout + 8.0 * item_timeout * max(1, items))


class RoundTrip:
    """The link's round trip from answers to messages sent once (Karn: the answer to a re-sent
    message is ambiguous and not sampled): ``rto`` = twice the median of the last 16 samples.

    Not RFC 6298's mean and deviation: here an answer can also come late because *it* was lost
    and the vehicle's own timer sent it again (ArduCopter re-requests after 1 s), which makes
    upward outliers at the loss rate; the median ignores them up to half the samples, while a
    link that is slow for every message moves it."""

    WINDOW = 16

    def __init__(self) -> None:
        self.recent: list[float] = []
        self.samples = 0

    def sample(self, rtt: float) -> None:
        self.recent.append(max(0.0, float(rtt)))
        del self.recent[:-self.WINDOW]
        self.samples += 1

    @property
    def median(self) -> float | None:
        if not self.recent:
            return None
        s = sorted(self.recent)
        k = len(s) // 2
        return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])

    @property
    def rto(self) -> float:
        """Twice the median round trip (0 before the first sample)."""
        med = self.median
        return 0.0 if med is None else 2.0 * med


@dataclass
class Timing:
    """One transfer's timer state.

    ``wait(kind)`` is the next wait: ``"count"`` (MISSION_COUNT / MISSION_REQUEST_LIST) waits
    ``max(timeout, rto)``; ``"item"`` waits ``base = max(item_timeout, rto)`` for the first send
    and the first re-send (one timeout is taken as one lost frame), then doubles per further
    consecutive timeout (``misses``: a slow or cut link), capped at ``max(timeout, 2 rto)``.
    """

    timeout: float
    item_timeout: float
    retries: int
    restarts: int
    deadline: float
    rtt: RoundTrip = field(default_factory=RoundTrip)
    misses: int = 0
    t0: float = field(default_factory=time.monotonic)
    auto: bool = False          # ``deadline`` is the default one: :meth:`fit` it to the item count

    @classmethod
    def make(cls, timeout: float, item_timeout: float, retries: int, restarts: int,
             deadline: float | None, items: int) -> "Timing":
        """Timers for ``items`` items; ``deadline`` None: :func:`default_deadline`."""
        auto = deadline is None
        dl = default_deadline(items, timeout, item_timeout, retries, restarts) if auto else float(deadline)
        return cls(float(timeout), float(item_timeout), int(retries), int(restarts), dl, auto=auto)

    def fit(self, items: int) -> None:
        """The item count became known (a download's MISSION_COUNT): a default deadline grows to it."""
        if self.auto:
            self.deadline = max(self.deadline, default_deadline(items, self.timeout, self.item_timeout,
                                                                self.retries, self.restarts))

    def wait(self, kind: str) -> float:
        rto = self.rtt.rto
        if kind == "count":
            return max(self.timeout, rto)
        base = max(self.item_timeout, rto)
        return min(base * 2.0 ** max(0, self.misses - 1), max(self.timeout, 2.0 * rto, base))

    @property
    def ends(self) -> float:
        """Monotonic time of the whole-transfer deadline."""
        return self.t0 + self.deadline

    def describe(self, kind: str) -> str:
        """The waits one stall of ``kind`` went through, e.g. ``0.25, 0.5, 1, 1.5, 1.5, 1.5 s``."""
        saved, waits = self.misses, []
        try:
            for k in range(self.retries + 1):
                self.misses = k if kind == "item" else 0
                waits.append(self.wait(kind))
        finally:
            self.misses = saved
        if len(set(waits)) == 1:
            return f"{waits[0]:g} s apart"
        return "waits " + ", ".join(f"{w:.3g}" for w in waits) + " s"


class Machine:
    """Timer/retry half of a transfer: the reader thread drives the protocol (``on_msg``); the
    caller's thread sleeps until done or until the deadline, then re-sends the last message
    (backed off), restarts the transfer after a stall, or gives up.

    Subclasses define ``types``, ``start`` (send the opening message with :meth:`arm`),
    ``reset`` (forget the attempt before a restart), ``on_msg``, ``on_timeout`` and
    ``where`` (a phrase for the deadline message)."""

    types: frozenset[str] = frozenset()
    verb = "transfer"

    def __init__(self, link, timing: Timing, mission_type: int):
        self.link = link
        self.t = timing
        self.retries = int(timing.retries)
        self.left = int(timing.retries)
        self.total_retries = 0
        self.restarts_done = 0
        self.mission_type = int(mission_type)
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.wake = threading.Event()   # the deadline moved earlier, or done: the waiter re-reads it
        self.deadline = 0.0
        self.kind = "count"
        self.last_send = None
        self.sent_at = 0.0
        self.ambiguous = False      # the message now awaited was sent more than once (Karn)
        self.heard = 0.0            # monotonic time of the vehicle's last message of this transfer
        self.progress_t = time.monotonic()
        self.result = None
        self.message = ""
        self.opaque_id = 0

    # ------------------------------------------------------------------ timers (lock held)
    def arm(self, msg, kind: str, fresh: bool = True) -> None:
        """Send ``msg`` (a message, or a callable sending one) and expect an answer within the
        ``kind`` wait ("count" or "item"); ``fresh`` False: a repeat, its answer is not sampled."""
        send = msg if callable(msg) else (lambda: self.link.send(msg))
        self.last_send, self.kind = send, kind
        self.sent_at, self.ambiguous = time.monotonic(), not fresh
        deadline, self.deadline = self.deadline, self.sent_at + self.t.wait(kind)
        if self.deadline < deadline:
            self.wake.set()
        send()

    def progressed(self) -> None:
        """A new request / item arrived: sample the round trip, reset the retries and backoff."""
        now = time.monotonic()
        if not self.ambiguous:
            self.t.rtt.sample(now - self.sent_at)
        self.t.misses, self.left, self.progress_t = 0, self.retries, now

    def resend(self) -> None:
        self.left -= 1
        self.total_retries += 1
        self.t.misses += 1
        self.ambiguous = True
        self.deadline = time.monotonic() + self.t.wait(self.kind)
        self.last_send()

    def alive(self) -> bool:
        """The vehicle was heard (this transfer's messages or a heartbeat) since the last progress."""
        return max(self.heard, float(getattr(self.link, "last_heartbeat", 0.0))) > self.progress_t

    def can_restart(self) -> bool:
        return self.restarts_done < self.t.restarts and self.alive()

    def restart(self) -> None:
        """A fresh opening message (MISSION_COUNT / MISSION_REQUEST_LIST), new retry budget."""
        self.restarts_done += 1
        self.t.misses, self.left, self.progress_t = 0, self.retries, time.monotonic()
        self.reset()
        self.start()

    def finish(self, result, message: str = "") -> None:
        if not self.done.is_set():
            self.result, self.message = result, message
            self.done.set()
            self.wake.set()

    def silence(self) -> str:
        """'; nothing heard from the vehicle for X s' when it fell silent, else ''."""
        if self.alive():
            return ""
        last = max(self.heard, float(getattr(self.link, "last_heartbeat", 0.0)))
        return f"; nothing heard from the vehicle for {time.monotonic() - last:.1f} s" if last else ""

    def restarted(self, opening: str) -> str:
        n = self.restarts_done
        return f"; {n} restart{'s' if n != 1 else ''} with a fresh {opening}" if n else ""

    # ------------------------------------------------------------------ caller's thread
    def run(self, bar=None) -> None:
        from mission.link.results import MissionResult

        sub = self.link.subscribe(self.types, callback=self.on_msg)
        self.attach(sub)
        try:
            with self.lock:
                self.t.t0 = time.monotonic()
                self.progress_t = self.t.t0
                self.start()
            while not self.done.is_set():
                if self.link.closed:
                    why = f" ({self.link.lost})" if self.link.lost else ""
                    self.finish(MissionResult.NO_SYSTEM, f"link {self.link.url} closed{why}")
                    break
                now = time.monotonic()
                with self.lock:
                    dl = min(self.deadline, self.t.ends)
                if now < dl:
                    self.wake.wait(min(dl - now, 0.1))
                    self.wake.clear()
                    if bar is not None:
                        bar.update(*self.progress())
                    continue
                with self.lock:
                    now = time.monotonic()
                    if self.done.is_set() or now < min(self.deadline, self.t.ends):
                        continue
                    if now >= self.t.ends:
                        self.finish(MissionResult.TIMEOUT, f"{self.verb} not done within its {self.t.deadline:.3g} s "
                                                           f"deadline ({self.where()})")
                        break
                    if self.left > 0 and not self.give_up():
                        self.resend()
                    elif not self.give_up() and self.can_restart():
                        self.restart()
                    else:
                        self.on_timeout()
                        break
        finally:
            self.detach()
            sub.close()
            if bar is not None:
                bar.update(*self.progress())

    # ------------------------------------------------------------------ hooks
    def progress(self) -> tuple[int, int]:
        return 0, 0

    def give_up(self) -> bool:
        """Whether to end at a deadline without re-sending or restarting (the vehicle is at fault)."""
        return False

    def wrong_type(self, msg) -> bool:
        return int(getattr(msg, "mission_type", 0)) != self.mission_type

    def attach(self, sub) -> None:
        """Hook for fast handlers (after subscribing, before the first send)."""

    def detach(self) -> None:
        """Undo :meth:`attach`."""

    def where(self) -> str:
        return ""

    def reset(self) -> None:
        """Forget the abandoned attempt (before :meth:`restart` sends the opening message again)."""

    def start(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def on_msg(self, msg) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def on_timeout(self) -> None:
        from mission.link.results import MissionResult

        self.finish(MissionResult.TIMEOUT, "timeout")
