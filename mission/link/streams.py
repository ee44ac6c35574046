"""Telemetry streams as a ground station asks for them (MAVLink message-interval protocol).

ArduCopter's stream rates default to 0: on a fresh link it sends only HEARTBEAT, HOME_POSITION,
GPS_GLOBAL_ORIGIN, TIMESYNC, STATUSTEXT and the mission protocol's replies until a ground station
asks (QGroundControl and MAVProxy ask on connect); PX4 streams by default. So before a sortie we
ask for every message the scheduler reads, at the rate it needs, and check that each arrives:

- ``MAV_CMD_SET_MESSAGE_INTERVAL`` (511) per message (param1 = id, param2 = interval in µs),
  waiting for its COMMAND_ACK (re-sent with ``confirmation`` + 1 on a timeout);
- where that is refused (UNSUPPORTED / DENIED / FAILED / no ACK), the older ``REQUEST_DATA_STREAM``
  of the ArduPilot stream group holding the message (:data:`DATA_STREAM_OF`, from
  :mod:`mission.link.stream_groups`);
- then the messages must *arrive*: a required one that does not within ``arrival_timeout`` s is a
  one-line :class:`~planner.errors.LinkError` naming it (not a later "disarmed before the end").

What we restore: what was there before. Another ground station may share the channel (MAVProxy
as a router, QGroundControl beside it: the autopilot keeps its rates per channel, ArduPilot per
serial port, PX4 per MAVLink instance, and a router is one channel), so before changing anything
:func:`read_intervals` asks ``MAV_CMD_GET_MESSAGE_INTERVAL`` (510, param1 = id) for every
message in one burst and collects the ``MESSAGE_INTERVAL`` (244) answers (ArduPilot and PX4 send
it from the command handler, then the COMMAND_ACK; either order is taken), re-sending the
unanswered ones like the SETs. :meth:`StreamReport.restore` sets each interval we changed back to
what was read: ``interval_us`` > 0 (ArduPilot reports a message of a ``REQUEST_DATA_STREAM`` group
at its group's rate) or -1 (disabled; ArduPilot's answer for a message it does not stream); the
default (interval 0) only where the answer was 0 ("not available": PX4 for a stream it has not
configured, ArduPilot for a message it does not know) or nothing could be read (no answer, or
the command refused), each such message named in :attr:`StreamReport.notes`. Rates are volatile
(ArduPilot loses them at reboot). We never ask for MISSION_ITEM_REACHED: ArduPilot sends it
when an item is reached, and an interval for it makes ArduCopter stream ``seq = 65535`` at that
rate (seen in ``flightlogs/arducopter-3-streams-requested.tlog``).

References
----------
MAVLink message-interval protocol (mavlink.io/en/services/message_interval.html); ArduPilot
``GCS_MAVLINK::handle_command_set_message_interval`` / ``handle_command_get_message_interval``
(``libraries/GCS_MAVLink/GCS_Common.cpp``) and the stream groups of ``ArduCopter/GCS_Mavlink.cpp``;
PX4 ``MavlinkReceiver::get_message_interval`` (``src/modules/mavlink/mavlink_receiver.cpp``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Iterable

from planner.errors import LinkError

from mission.link.stream_groups import ARDUPILOT_GROUPS, EXTENDED_STATUS, RC_CHANNELS, message_groups

__all__ = ["StreamSpec", "StreamState", "StreamReport", "request_streams", "read_intervals",
           "flight_streams", "output_report_ids", "DATA_STREAM_OF", "MSG_NAMES"]

CMD_GET_MESSAGE_INTERVAL, CMD_SET_MESSAGE_INTERVAL = 510, 511
MSG_NAMES = {1: "SYS_STATUS", 24: "GPS_RAW_INT", 30: "ATTITUDE", 33: "GLOBAL_POSITION_INT",
             36: "SERVO_OUTPUT_RAW", 74: "VFR_HUD",
             42: "MISSION_CURRENT", 124: "GPS2_RAW", 193: "EKF_STATUS_REPORT", 230: "ESTIMATOR_STATUS",
             164: "SIMSTATE", 245: "EXTENDED_SYS_STATE", 375: "ACTUATOR_OUTPUT_STATUS",
             376: "RELAY_STATUS"}

#: What a ground station asks for by group besides :data:`~mission.link.stream_groups.ARDUPILOT_GROUPS`:
#: RELAY_STATUS, on firmware that has it, also in EXTENDED_STATUS (asked in both EXTENDED_STATUS and
#: EXTRA3 to be sure); ACTUATOR_OUTPUT_STATUS (PX4's, not in ArduCopter's groups) with RC_CHANNELS.
_GCS_ALSO = {EXTENDED_STATUS: (376,), RC_CHANNELS: (375,)}
#: The REQUEST_DATA_STREAM group(s) (MAV_DATA_STREAM) of each message, the ground station's view:
#: EXTENDED_STATUS (2) SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, GPS2_RAW, RELAY_STATUS; POSITION (6)
#: GLOBAL_POSITION_INT; RC_CHANNELS (3) SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS; EXTRA1 (10)
#: ATTITUDE, SIMSTATE; EXTRA2 (11) VFR_HUD; EXTRA3 (12) EKF_STATUS_REPORT, RELAY_STATUS.
DATA_STREAM_OF: dict[int, tuple[int, ...]] = message_groups(ARDUPILOT_GROUPS, _GCS_ALSO)
_REFUSED = {1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}


@dataclass(frozen=True)
class StreamSpec:
    """One message a command needs: id, rate (Hz), whether the command cannot work without it,
    and why it is needed (for the error text)."""

    msg_id: int
    rate_hz: float
    required: bool = True
    why: str = ""

    @property
    def name(self) -> str:
        return MSG_NAMES.get(self.msg_id, f"message {self.msg_id}")


@dataclass(frozen=True)
class StreamState:
    """How one stream was obtained: ``method`` ``"interval"`` (SET_MESSAGE_INTERVAL accepted) or
    ``"data_stream"`` (REQUEST_DATA_STREAM fallback); ``ack`` the 511 result name; ``arrived``
    and the wall seconds to the first message after the request (NaN if none)."""

    msg_id: int
    name: str
    rate_hz: float
    required: bool
    method: str
    ack: str
    arrived: bool
    first_seconds: float

    def to_dict(self) -> dict:
        import math

        d = dict(self.__dict__)
        d["first_seconds"] = None if not math.isfinite(self.first_seconds) else self.first_seconds
        return d


@dataclass
class StreamReport:
    """What :func:`request_streams` did; ``changed``: the ids whose interval we set;
    ``before``: id -> the ``interval_us`` read before (absent: not read), ``unread``: id -> why
    it could not be read (:func:`read_intervals`)."""

    streams: tuple = ()
    changed: tuple = ()
    specs: tuple = ()
    restored: bool = field(default=False)
    before: dict = field(default_factory=dict)
    unread: dict = field(default_factory=dict)

    @property
    def missing(self) -> tuple:
        """Names of the streams that never arrived."""
        return tuple(s.name for s in self.streams if not s.arrived)

    def arrived(self, msg_id: int) -> bool:
        return any(s.msg_id == msg_id and s.arrived for s in self.streams)

    def restore_interval(self, msg_id: int) -> int:
        """The interval :meth:`restore` sets ``msg_id`` back to: the one read (> 0, or -1 for
        disabled), else 0 (the autopilot's default: read as 0 "not available", or not read)."""
        us = self.before.get(msg_id)
        return int(us) if us is not None and (us > 0 or us == -1) else 0

    @property
    def notes(self) -> tuple:
        """One line per changed interval that goes back to the default (interval 0) rather than
        to a value read before: why (read as 0, or not read and why)."""
        out = []
        for msg_id in self.changed:
            if self.restore_interval(msg_id) != 0:
                continue
            name = f"{MSG_NAMES.get(msg_id, 'message')} ({msg_id})"
            why = ("read as 0 (not available)" if self.before.get(msg_id) == 0
                   else f"its interval could not be read ({self.unread.get(msg_id, 'no answer')})")
            out.append(f"{name}: {why}; set back to the autopilot's default (interval 0) at the end")
        return tuple(out)

    def restore(self, link: Any) -> None:
        """Set every interval we changed back to what was read before (:meth:`restore_interval`);
        one send each, no ACK wait (end of sortie, also on Ctrl-C); never raises."""
        if self.restored or link is None:
            return
        self.restored = True
        for msg_id in self.changed:
            try:
                link.send(link.mav.command_long_encode(link.target_system, link.target_component,
                                                       CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                       self.restore_interval(msg_id), 0, 0, 0, 0, 0))
            except Exception:  # noqa: BLE001 - best effort at the end of a sortie
                return


def output_report_ids(actuator: Any) -> tuple[int, ...]:
    """The vehicle's own report of a countermeasure output: RELAY_STATUS for a relay,
    SERVO_OUTPUT_RAW for a servo, SERVO_OUTPUT_RAW and ACTUATOR_OUTPUT_STATUS for an actuator
    (PX4 reports an actuator set on the output mapped to it)."""
    kind = getattr(actuator, "kind", "relay")
    return {"relay": (376,), "servo": (36,), "actuator": (36, 375)}.get(kind, ())


def flight_streams(actuator: Any, *, position_hz: float = 10.0, current_hz: float = 10.0,
                   output_hz: float = 20.0) -> list[StreamSpec]:
    """What ``fly`` reads: GLOBAL_POSITION_INT (positions, early release), MISSION_CURRENT
    (which stage is flown), the countermeasure output's report (switch confirmation, at
    ``output_hz`` so the measured switch latency is not the stream's period) and SYS_STATUS."""
    specs = [StreamSpec(33, position_hz, True, "positions and the early release"),
             StreamSpec(42, current_hz, True, "which stage is being flown"),
             StreamSpec(1, 1.0, False, "health")]
    for msg_id in output_report_ids(actuator):
        specs.append(StreamSpec(msg_id, output_hz, False, "the countermeasure switch confirmation"))
    return specs


def _set_interval(link: Any, msg_id: int, interval_us: float, timeout: float,
                  retries: int) -> str:
    """One SET_MESSAGE_INTERVAL with its ACK (re-sent with confirmation + 1); the result name."""
    want = lambda a: int(a.command) == CMD_SET_MESSAGE_INTERVAL  # noqa: E731
    with link.subscribe({"COMMAND_ACK"}, want) as sub:
        for confirmation in range(retries + 1):
            link.send(link.mav.command_long_encode(link.target_system, link.target_component,
                                                   CMD_SET_MESSAGE_INTERVAL, confirmation,
                                                   msg_id, interval_us, 0, 0, 0, 0, 0))
            ack = sub.get(timeout)
            if ack is not None:
                return "ACCEPTED" if int(ack.result) == 0 else _REFUSED.get(int(ack.result),
                                                                             f"RESULT_{ack.result}")
    return "TIMEOUT"


#: s between re-asks for a stream that has not arrived yet (while ``arrival_timeout`` runs)
REASK = 0.5


def _reask(link: Any, specs: list, fallback: dict) -> None:
    """Ask once more, without waiting, for streams that have not arrived: the interval
    command again (its ACK judged by the arrival), or the data stream of a fallback one."""
    for s in specs:
        if s.msg_id in fallback:
            _data_streams(link, DATA_STREAM_OF[s.msg_id], fallback[s.msg_id])
        else:
            link.send(link.mav.command_long_encode(link.target_system, link.target_component,
                                                   CMD_SET_MESSAGE_INTERVAL, 0, s.msg_id,
                                                   1e6 / s.rate_hz, 0, 0, 0, 0, 0))


def read_intervals(link: Any, msg_ids: Iterable[int], *, timeout: float = 0.5,
                   retries: int = 2) -> tuple[dict[int, int], dict[int, str]]:
    """``MAV_CMD_GET_MESSAGE_INTERVAL`` for every id in one burst, the ``MESSAGE_INTERVAL``
    answers collected (module docstring).

    A round ends when every id is answered, after ``timeout`` s, or shortly after as many
    COMMAND_ACKs as requests arrived; the unanswered ids are asked again (``confirmation`` + 1)
    up to ``retries`` times, unless every ACK of the round refused the command.

    Returns
    -------
    (read, unread) : id -> ``interval_us`` as answered; id -> why not (for the notes)
    """
    ids = list(dict.fromkeys(int(i) for i in msg_ids))
    wanted = set(ids)
    read: dict[int, int] = {}
    refusals: list[str] = []

    def answer(msg: Any) -> None:   # reader thread
        mid = int(msg.message_id)
        if mid in wanted and mid not in read:
            read[mid] = int(msg.interval_us)

    want_ack = lambda a: int(a.command) == CMD_GET_MESSAGE_INTERVAL  # noqa: E731
    with link.subscribe({"MESSAGE_INTERVAL"}, callback=answer), \
            link.subscribe({"COMMAND_ACK"}, want_ack) as acks:
        for confirmation in range(retries + 1):
            pending = [i for i in ids if i not in read]
            if not pending:
                break
            for msg_id in pending:
                link.send(link.mav.command_long_encode(link.target_system, link.target_component,
                                                       CMD_GET_MESSAGE_INTERVAL, confirmation,
                                                       msg_id, 0, 0, 0, 0, 0, 0))
            n_acks, refusals = 0, []
            deadline = time.monotonic() + timeout
            while any(i not in read for i in pending):
                ack = acks.get(max(0.0, min(0.01, deadline - time.monotonic())))
                if ack is not None:
                    n_acks += 1
                    if int(ack.result) != 0:
                        refusals.append(_REFUSED.get(int(ack.result), f"RESULT_{ack.result}"))
                    if n_acks == len(pending):   # all answered: an interval sent after its ACK
                        deadline = min(deadline, time.monotonic() + min(0.05, timeout))
                elif time.monotonic() >= deadline:
                    break
            if n_acks >= len(pending) and len(refusals) == n_acks and \
                    not {"TEMPORARILY_REJECTED"} & set(refusals):
                break                            # the vehicle does not serve the command
    why = f"GET_MESSAGE_INTERVAL {refusals[0]}" if refusals else "no MESSAGE_INTERVAL answer"
    return dict(read), {i: why for i in ids if i not in read}


def _data_streams(link: Any, groups: Iterable[int], rate_hz: float) -> None:
    for g in sorted(set(groups)):
        link.send(link.mav.request_data_stream_encode(link.target_system, link.target_component,
                                                      g, max(1, int(round(rate_hz))), 1))


def request_streams(link: Any, specs: Iterable[StreamSpec], *, ack_timeout: float = 0.5,
                    retries: int = 2, arrival_timeout: float = 3.0) -> StreamReport:
    """Ask the vehicle for ``specs`` and check that they arrive (module docstring).

    The intervals are read first (:func:`read_intervals`, with ``ack_timeout`` and
    ``retries``), so that :meth:`StreamReport.restore` puts back what was there.

    Returns
    -------
    StreamReport
        One :class:`StreamState` per spec; ``changed`` lists the intervals we set, ``before``
        what they were.

    Raises
    ------
    LinkError
        A required message did not arrive within ``arrival_timeout`` s of the request
        (one line naming it, how it was asked for and what the vehicle answered).
    """
    specs = list(specs)
    before, unread = read_intervals(link, [s.msg_id for s in specs], timeout=ack_timeout,
                                    retries=retries)
    names = {MSG_NAMES.get(s.msg_id, "") for s in specs} - {""}
    first: dict[int, float] = {}
    t0 = time.monotonic()

    def seen(msg: Any) -> None:   # reader thread
        mid = msg.get_msgId()
        if mid not in first:
            first[mid] = time.monotonic()

    with link.subscribe(names, callback=seen):
        acks, changed, fallback = {}, [], {}
        for s in specs:
            acks[s.msg_id] = _set_interval(link, s.msg_id, 1e6 / s.rate_hz, ack_timeout, retries)
            if acks[s.msg_id] == "ACCEPTED":
                changed.append(s.msg_id)
            elif s.msg_id in DATA_STREAM_OF:
                fallback[s.msg_id] = s.rate_hz
        if fallback:
            _data_streams(link, (g for m in fallback for g in DATA_STREAM_OF[m]), max(fallback.values()))
        deadline = time.monotonic() + arrival_timeout
        again = time.monotonic() + REASK
        while time.monotonic() < deadline and any(s.msg_id not in first for s in specs):
            time.sleep(0.01)
            if time.monotonic() >= again:     # a lossy link: the request (or its ACK) was lost
                again = time.monotonic() + REASK
                _reask(link, [s for s in specs if s.msg_id not in first], fallback)
        for s in specs:          # asked again and arrived: the interval was changed after all
            if s.msg_id in first and acks[s.msg_id] == "TIMEOUT" and s.msg_id not in fallback:
                changed.append(s.msg_id)
    states = tuple(StreamState(s.msg_id, s.name, s.rate_hz, s.required,
                               "data_stream" if s.msg_id in fallback else "interval",
                               acks[s.msg_id], s.msg_id in first,
                               first.get(s.msg_id, float("nan")) - t0 if s.msg_id in first
                               else float("nan"))
                   for s in specs)
    report = StreamReport(states, tuple(changed), tuple(specs), before=before,
                          unread={m: w for m, w in unread.items() if m in changed})
    missing = [st for st, s in zip(states, specs) if s.required and not st.arrived]
    if missing:
        report.restore(link)
        m, s = missing[0], next(sp for sp in specs if sp.msg_id == missing[0].msg_id)
        how = f"MAV_CMD_SET_MESSAGE_INTERVAL {m.ack}"
        if m.method == "data_stream":
            how += ", then REQUEST_DATA_STREAM"
        more = f" (also missing: {', '.join(x.name for x in missing[1:])})" if len(missing) > 1 else ""
        raise LinkError(f"vehicle {link.target_system} ({link.autopilot_name}) sends no {m.name} "
                        f"({m.msg_id}) within {arrival_timeout:g} s of asking for it at "
                        f"{m.rate_hz:g} Hz ({how}); it is needed for {s.why}{more}")
    return report
