"""The vehicle's own report of the countermeasure output: a switch is confirmed by the vehicle,
not only by its COMMAND_ACK.

PX4 answers ``DO_SET_ACTUATOR`` with ACCEPTED even when no output is mapped to actuator set 1,
and a relay that is not wired (ArduPilot ``RELAYn_FUNCTION``) changes nothing either. So the
scheduler watches what the vehicle reports of the output itself:

- relay ``n`` (ArduPilot ``DO_SET_RELAY``): bit ``n`` of ``RELAY_STATUS.on`` (id 376);
- servo channel ``c`` (``DO_SET_SERVO``): ``SERVO_OUTPUT_RAW.servo{c}_raw``, "on" when nearer the
  actuator's on PWM than its off PWM;
- actuator set 1 index ``i`` (PX4 ``DO_SET_ACTUATOR``): the output channel ``c`` whose function
  is "Offboard Actuator Set i" (``PWM_MAIN_FUNCc`` = 300 + i; :mod:`mission.link.output_config` finds
  or sets it): ``SERVO_OUTPUT_RAW.servo{c}_raw`` or ``ACTUATOR_OUTPUT_STATUS.actuator[c-1]``,
  "on" above the 1000..2000 µs midpoint when ``on > off`` (below it otherwise). Without such a
  channel nothing can confirm the switch.

:class:`OutputWatch` keeps every change of the reported state with its arrival time, the stamp
the link gave the message on its reader thread (``_rx_wall``, the time its .tlog record has:
:func:`mission.link.io.tlog_time`), so that the live scheduler and the .tlog rebuild judge a stage
on the very same instants; :meth:`OutputWatch.confirm` answers "when did the vehicle first report
the state ``on`` in ``[start, end]``" for a stage, from which the scheduler records the measured
switch latency (stage start -> output reported). :func:`stage_confirmation` is the rule that
turns it into a stage's ``confirmed`` / ``switch_latency`` (the live scheduler's and the .tlog
rebuild's, :mod:`replay.tlog_confirm`), :func:`unconfirmed_text` the ``UNCONFIRMED`` event's text.
"""

from __future__ import annotations

import bisect
import math
import threading
from typing import Any

from mission.link.io import arrival_time

__all__ = ["OutputWatch", "output_state", "output_value_on", "report_types", "stage_confirmation",
           "unconfirmed_text",
           "CONFIRM_GRACE"]

#: s after a stage's close within which a report still confirms it, once the flight is over
#: (a report that arrived just after a short stage closed)
CONFIRM_GRACE = 0.1


def report_types(actuator: Any, channel: int | None = None) -> frozenset:
    """Message types that report ``actuator``'s output ({} when none can)."""
    if actuator.kind == "relay":
        return frozenset({"RELAY_STATUS"})
    if actuator.kind == "servo":
        return frozenset({"SERVO_OUTPUT_RAW"})
    if channel is None:
        return frozenset()
    return frozenset({"SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS"})



_PWM_MID = 1500.0   # us: an actuator's PWM past it (towards ``on``) is on

def output_state(msg: Any, actuator: Any, channel: int | None) -> bool | None:
    """The on/off state report ``msg`` shows for ``actuator`` (output ``channel``), or None.

    ``RELAY_STATUS``: bit ``index`` of ``on`` (where ``present`` has it). ``SERVO_OUTPUT_RAW``:
    ``servo{c}_raw`` of the message's ``port`` (8 channels per port; 0 and 65535 = unused).
    ``ACTUATOR_OUTPUT_STATUS`` (PX4): ``actuator[c-1]`` where ``c <= active``, PX4 sending the
    *number* of outputs in ``active`` (``actuator_outputs.noutputs``), not a bitmask. The live
    watch and the .tlog rebuild (:class:`replay.tlog_outputs.OutputTrack`) both read reports so.
    """
    mtype, a = msg.get_type(), actuator
    if mtype == "RELAY_STATUS":
        if a.kind != "relay" or not int(msg.present) >> a.index & 1:
            return None
        return bool(int(msg.on) >> a.index & 1)
    if channel is None or a.kind == "relay":
        return None
    if mtype == "SERVO_OUTPUT_RAW":
        field = channel - 8 * int(getattr(msg, "port", 0) or 0)
        pwm = getattr(msg, f"servo{field}_raw", None) if 1 <= field <= 16 else None
        return None if pwm in (None, 0, 65535) else output_value_on(a, float(pwm))
    if mtype == "ACTUATOR_OUTPUT_STATUS":
        values = list(msg.actuator)
        if channel > min(int(msg.active), len(values)) or not math.isfinite(values[channel - 1]):
            return None
        return output_value_on(a, float(values[channel - 1]))
    return None


def output_value_on(actuator: Any, value: float) -> bool:
    """Whether an output reading ``value`` is "on": a servo PWM or a -1..1 value nearer ``on``
    than ``off``; an actuator's PWM past the 1500 us midpoint in the direction of ``on``."""
    a = actuator
    if a.kind == "servo" or abs(value) <= 1.0 + 1e-6:
        return bool(a.is_on(value))
    return value > _PWM_MID if a.on > a.off else value < _PWM_MID


class OutputWatch:
    """Follow the reported state of one countermeasure output (module docstring).

    Parameters
    ----------
    actuator : mission.link.items.Actuator
    channel : for an ``actuator`` countermeasure, the output channel (1-based) mapped to its
        actuator set function; None when no output is mapped (nothing can confirm)
    """

    def __init__(self, actuator: Any, channel: int | None = None):
        self.actuator = actuator
        self.channel = channel if actuator.kind == "actuator" else (
            actuator.index if actuator.kind == "servo" else None)
        self.types = report_types(actuator, channel)
        self._lock = threading.Lock()
        self._times: list[float] = []    # arrival of each report that changed the state
        self._states: list[bool] = []
        self.reports = 0
        self.last: bool | None = None
        self._sub = None

    @property
    def can_confirm(self) -> bool:
        """Some message reports this output."""
        return bool(self.types)

    def attach(self, link: Any) -> None:
        """(Re)subscribe on ``link`` (callback on its reader thread)."""
        if self._sub is not None:
            self._sub.close()
        self._sub = link.subscribe(self.types, callback=self.feed) if self.types else None

    def close(self) -> None:
        if self._sub is not None:
            self._sub.close()
            self._sub = None

    def state_of(self, msg: Any) -> bool | None:
        """The on/off state ``msg`` reports for the output, None if it says nothing of it."""
        return output_state(msg, self.actuator, self.channel)

    def feed(self, msg: Any, now: float | None = None) -> None:
        """One report (the reader thread calls this; tests may too), stamped ``now``, else at
        its arrival (``msg._rx_wall``), else now (:func:`mission.link.io.tlog_time`)."""
        state = self.state_of(msg)
        if state is None:
            return
        t = float(now) if now is not None else arrival_time(msg)
        with self._lock:
            self.reports += 1
            self._times.append(t)
            self._states.append(state)
            self.last = state

    def confirm(self, on: bool, start: float, end: float | None = None) -> float | None:
        """The first report time in ``[start, end]`` showing state ``on``, or None."""
        with self._lock:
            i = bisect.bisect_left(self._times, start)
            for t, s in zip(self._times[i:], self._states[i:]):
                if end is not None and t > end:
                    return None
                if s == on:
                    return t
        return None


def stage_confirmation(watch: OutputWatch, on: bool, start: float, end: float,
                       detected: bool) -> tuple[bool, float]:
    """``(confirmed, switch_latency)`` of a stage commanded ``on`` at ``start`` (its decision),
    judged on the reports ``watch`` has up to ``end`` (its close; + :data:`CONFIRM_GRACE` once
    the flight is over).

    Confirmed, with the latency ``t - start``, when a report at ``t`` in ``[start, end]`` shows
    the state ``on``; else confirmed (latency NaN) when the stage defended (``on``) and the
    vehicle reported a detection during it (``detected``): the countermeasure was on too briefly
    for the stream; else not confirmed (NaN). The caller records it only where ``watch``
    can confirm and the stage was not missed, and does not judge a confirmed stage again.
    """
    at = watch.confirm(on, start, end)
    if at is not None:
        return True, at - start
    return (True, math.nan) if on and detected else (False, math.nan)


def unconfirmed_text(types: frozenset, on: bool) -> str:
    """The ``UNCONFIRMED`` event's text: the report ``types`` never showed the state ``on``."""
    return (f"{'/'.join(sorted(types))} never showed the countermeasure {'on' if on else 'off'} "
            "during the stage")
