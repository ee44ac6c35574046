"""The countermeasure output as the vehicle really had it, rebuilt from a telemetry log.

A stage's *decision* is our scheduler's own command (:mod:`replay.tlog_stages`); the *state* of
the output is what the vehicle did. :class:`OutputTrack` reads it from the whole log:

- switch commands from anyone (``COMMAND_LONG`` / ``COMMAND_INT`` DO_SET_RELAY / SERVO /
  ACTUATOR, any source system/component: another ground station, e.g. MAVProxy's
  ``relay set 0 1``), each counted only once the vehicle ACCEPTED it: the ``COMMAND_ACK``
  addressed back to that sender (its ``target_system`` / ``target_component``). A command sets
  what its params say for this countermeasure: relay on/off (2 = toggle), servo PWM nearer the
  on or the off PWM, actuator value nearer on or off; commands for another relay, channel or
  actuator are not switches of it;
- the vehicle's own report of the output, where the log has one: ``RELAY_STATUS.on`` bit n for
  relay n (with its ``present`` bit), ``SERVO_OUTPUT_RAW.servo{c}_raw`` for servo channel c, and
  for a PX4 actuator the output channel c mapped to it (``PARAM_VALUE PWM_MAIN_FUNCc`` = 300 + i
  in the log): ``SERVO_OUTPUT_RAW.servo{c}_raw`` or ``ACTUATOR_OUTPUT_STATUS.actuator[c-1]``
  (PWM: "on" past the 1000..2000 µs midpoint; a normalized value: nearer on or off).

The report wins over commands: it is the state the vehicle had (an ACCEPTED ack is no proof,
field notes). Within a stage (:meth:`OutputTrack.window`) each switch (the stage's decision, our
release, another station's accepted command) holds until the next one; the reports between them
confirm it (a first report still showing the old state is the switch latency; for the stage's
last switch a report up to ``LATE_REPORT`` s after the stage, before the next switch, counts
too), or, when none shows the switched state, say it did not take. A switch with no report
before the next one (a pulse shorter than the stream period) stands as commanded: no report
contradicts it. A stage missed while the link was silent has the state the output had then
(:meth:`OutputTrack.state_at`).
"""

from __future__ import annotations

import bisect
import math
import struct
from dataclasses import dataclass, replace
from typing import Any, Sequence

from mission.link.items import DO_SET_ACTUATOR, DO_SET_RELAY, DO_SET_SERVO
from mission.link.output_watch import output_state

from .tlog_mission import SWITCH_COMMANDS, ack_name, command_params, command_text

__all__ = ["OutputTrack", "Switch", "own_gcs", "switch_value", "addressed_to", "stage_output",
           "REPORT_TYPES", "EXTERNAL_SWITCH"]

REPORT_TYPES = frozenset({"RELAY_STATUS", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS"})
EXTERNAL_SWITCH = "EXTERNAL_SWITCH"       # the event kind of another station's switch command
_OWN_DEFAULT = (255, 190)                 # what ``fly`` uses (MAV_COMP_ID_MISSIONPLANNER)
_POKES = (511, 512)                       # SET_MESSAGE_INTERVAL, REQUEST_MESSAGE
_ACCEPTED, _IN_PROGRESS = 0, 5
_ACTUATOR_SET_FUNCTION = 300              # PX4 "Offboard Actuator Set 1" is 301
_INT_TYPES = (1, 2, 3, 4, 5, 6)           # MAV_PARAM_TYPE_(U)INT8..INT32
LATE_REPORT = 1.0          # s after a stage a report still confirms its last switch (latency)
_PREVIOUS_ON = "detected by the previous stage's countermeasure (still on at the leg start)"


@dataclass(frozen=True)
class Switch:
    """A switch command of another station and what the vehicle answered (``t``: its ACK)."""

    t: float
    on: bool | None          # what it set (None: refused, nothing set)
    sender: tuple
    text: str
    ack: str

    @property
    def accepted(self) -> bool:
        return self.ack == "MAV_RESULT_ACCEPTED"

    @property
    def label(self) -> str:
        return f"{self.text} from {self.sender[0]}/{self.sender[1]} {self.ack}"

    def describe(self) -> str:
        what = ("countermeasure on" if self.on else "countermeasure off") if self.accepted \
            else "nothing switched"
        return f"{self.label}: {what}"


def addressed_to(msg: Any, who: tuple) -> bool:
    """The message is broadcast or addressed to ``who`` = (system, component)."""
    ts = int(getattr(msg, "target_system", 0) or 0)
    tc = int(getattr(msg, "target_component", 0) or 0)
    return ts in (0, who[0]) and tc in (0, who[1])


def own_gcs(msgs: list, vsys: int) -> tuple:
    """(system, component) of our ground station: the uploader of the mission, else the sender
    of the first flight command, else 255/190."""
    first_cmd = None
    for _t, m in msgs:
        src = m.get_srcSystem()
        if src == vsys:
            continue
        mtype = m.get_type()
        if mtype == "MISSION_COUNT" and int(getattr(m, "mission_type", 0) or 0) == 0:
            return src, m.get_srcComponent()
        if first_cmd is None and mtype in ("COMMAND_LONG", "COMMAND_INT") and \
                int(m.command) not in _POKES:
            first_cmd = (src, m.get_srcComponent())
    return first_cmd or _OWN_DEFAULT


def switch_value(command: int, params: Sequence[float], actuator: Any,
                 current: bool | None) -> bool | None:
    """What a switch command sets the countermeasure ``actuator`` to (None: not a switch of it)."""
    p = [float(x) for x in params]
    if command == DO_SET_RELAY and actuator.kind == "relay":
        if not math.isfinite(p[0]) or int(p[0]) != actuator.index:
            return None
        return (not current) if p[1] == 2.0 else (bool(p[1] == 1.0) if p[1] in (0.0, 1.0) else None)
    if command == DO_SET_SERVO and actuator.kind == "servo":
        if not math.isfinite(p[0]) or int(p[0]) != actuator.index or not math.isfinite(p[1]):
            return None
        return bool(actuator.is_on(p[1]))
    if command == DO_SET_ACTUATOR and actuator.kind == "actuator":
        group = 0 if not math.isfinite(p[6]) else int(p[6])
        value = p[actuator.index - 1]
        return bool(actuator.is_on(value)) if group == 0 and math.isfinite(value) else None
    return None


def _param_int(msg: Any) -> int | None:
    """An integer PARAM_VALUE, sent as a plain float or byte-wise (PX4 INT32)."""
    v = float(msg.param_value)
    if math.isfinite(v) and v == int(v) and abs(v) < 1e7:
        return int(v)
    if int(msg.param_type) in _INT_TYPES:
        return struct.unpack("<i", struct.pack("<f", v))[0]
    return None


class OutputTrack:
    """Switch commands of other stations and the vehicle's reports of one countermeasure output
    (module docstring), read from the whole log in file order.

    Attributes
    ----------
    reports : (t, on) of every report that says something about the output
    external : :class:`Switch` of every answered switch command of another station
    mapped : (t, channel) of every change of the output channel that reports the output (PX4:
        ``PWM_MAIN_FUNCn``), after the one it starts with (:meth:`channel_at`)
    (``t`` in seconds from ``t0``, the log's time of the record's t = 0)
    """

    def __init__(self, msgs: list, actuator: Any, vehicle: tuple, own: tuple, t0: float = 0.0):
        self.actuator, self.vehicle, self.own = actuator, tuple(vehicle), tuple(own)
        self.reports: list[tuple[float, bool]] = []
        self.external: list[Switch] = []
        self.channel = actuator.index if actuator.kind == "servo" else None
        self._channel0, self.mapped = self.channel, []
        self._state: bool | None = None
        pending: dict[tuple, tuple] = {}
        for t, m in msgs:
            self._feed(t - t0, m, pending)
        self._times = [t for t, _ in self.reports]

    # -------------------------------------------------------------------------- reading
    def _feed(self, t: float, m: Any, pending: dict) -> None:
        mtype, src = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
        if src[0] == self.vehicle[0]:
            if mtype == "COMMAND_ACK" and int(m.command) in SWITCH_COMMANDS:
                self._ack(t, m, pending)
            elif mtype in REPORT_TYPES:
                on = self.state_of(m)
                if on is not None:
                    self.reports.append((t, on))
                    self._state = on
            elif mtype == "PARAM_VALUE":
                before = self.channel
                self._mapping(m)
                if self.channel != before:
                    self.mapped.append((t, self.channel))
        elif mtype in ("COMMAND_LONG", "COMMAND_INT") and \
                int(m.command) in SWITCH_COMMANDS and addressed_to(m, self.vehicle):
            pending[src + (int(m.command),)] = (t, command_params(m))

    def _ack(self, t: float, m: Any, pending: dict) -> None:
        cmd, ts, tc = int(m.command), int(m.target_system or 0), int(m.target_component or 0)
        keys = [k for k in pending if k[2] == cmd and (ts == 0 or k[0] == ts)
                and (tc == 0 or k[1] == tc)]
        if not keys or int(m.result) == _IN_PROGRESS:
            return
        key = min(keys, key=lambda k: pending[k][0])
        _t, params = pending.pop(key)
        ok = int(m.result) == _ACCEPTED
        on = switch_value(cmd, params, self.actuator, self._state)
        if on is None:
            return                                  # not a switch of this countermeasure
        if ok:
            self._state = on                        # (for a toggle: what it toggles)
        if key[:2] == self.own:
            return                                  # ours: the stage decisions
        self.external.append(Switch(t, on if ok else None, key[:2],
                                    command_text(cmd, params, self.actuator),
                                    ack_name(int(m.result))))

    def _mapping(self, m: Any) -> None:
        """PX4: the output channel whose function is this actuator's "Offboard Actuator Set"."""
        if self.actuator.kind != "actuator":
            return
        name = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else m.param_id
        name = name.split("\0", 1)[0]
        if not name.startswith("PWM_MAIN_FUNC") or not name[13:].isdigit():
            return
        ch = int(name[13:])
        if _param_int(m) == _ACTUATOR_SET_FUNCTION + self.actuator.index:
            self.channel = ch
        elif self.channel == ch:
            self.channel = None

    def state_of(self, msg: Any) -> bool | None:
        """The on/off state a report shows for the output (the live watch's rule), or None."""
        return output_state(msg, self.actuator, self.channel)

    # -------------------------------------------------------------------------- questions
    def channel_at(self, t: float) -> int | None:
        """The output channel that reported the output at time ``t`` (None: none)."""
        return next((ch for tc, ch in reversed(self.mapped) if tc <= t), self._channel0)

    def _reports_in(self, a: float, b: float) -> list:
        i, j = bisect.bisect_right(self._times, a), bisect.bisect_right(self._times, b)
        return self.reports[i:j]

    def window(self, w0: float, w1: float, s0: bool, own: Sequence[tuple],
               start: float | None = None) -> tuple:
        """(on at any time in the stage's window (w0, w1], why) from the decision ``s0`` taken
        at ``w0``, our own switches ``own`` [(t, on)] and the log's switches and reports;
        ``why`` is '' when nothing but our own commands, as commanded, said so. Other
        stations' commands since the stage's ``start`` that set nothing here are named too."""
        start = w0 if start is None else start
        later = [t for t, _ in own if t > w1] + [s.t for s in self.external if s.t > w1]
        horizon = min(later + [w1 + LATE_REPORT])    # the next switch after the stage
        steps = [(w0, bool(s0), None)] + [(t, bool(v), None) for t, v in own if w0 < t <= w1]
        steps += [(s.t, bool(s.on), s) for s in self.external if s.accepted and w0 < s.t <= w1]
        steps.sort(key=lambda x: x[0])
        why = [f"another station: {s.describe()}" + ("" if not s.accepted else
                                                     " (before this stage's command)")
               for s in self.external if start < s.t <= w1 and (not s.accepted or s.t <= w0)]
        on_any = False
        for i, (t, v, sw) in enumerate(steps):
            last = i + 1 == len(steps)
            reps = self._reports_in(t, w1 if last else steps[i + 1][0])
            look = self._reports_in(t, horizon) if last else reps   # a late report confirms
            first = next((j for j, (_r, rv) in enumerate(reps) if rv == v), len(reps))
            taken = not look or any(rv == v for _r, rv in look)
            seg = ({v} | {rv for _r, rv in reps[first:]}) if taken else {not v}
            said = "off" if v else "on"
            if sw is not None:
                why.append(f"switched {'on' if v else 'off'} by another station "
                           f"({sw.describe()})" if taken else
                           f"{sw.label} did not take: the vehicle reported it {said}")
            elif not taken:                            # never shown: it did not take
                why.append(f"the vehicle reported it {said} after the command")
            if len(seg) > 1:
                why.append(f"the vehicle reported it {said} with no command in the log")
            on_any = on_any or True in seg
        return on_any, "; ".join(why)

    def state_at(self, t: float, own_on: bool, own_t: float) -> tuple:
        """(state at ``t``, why): the latest of our own last switch (``own_on`` at ``own_t``)
        and the accepted switches of others, unless a report after it says otherwise."""
        on, since, why = bool(own_on), own_t, ""
        for s in self.external:
            if s.accepted and since < s.t <= t:
                on, since, why = bool(s.on), s.t, f"switched by another station ({s.describe()})"
        reps = self._reports_in(since, t)
        if reps and reps[-1][1] != on:
            on, why = reps[-1][1], f"the vehicle reported it {'on' if reps[-1][1] else 'off'}"
        return on, why


def stage_output(track: OutputTrack, d: Any, win: list | None, missed_at: float | None,
                 own: Sequence[tuple]) -> Any:
    """The StageDecision ``d`` with ``defend`` = the output's state during the stage: over its
    window ``win`` = [decision in effect, closed, start] (:meth:`OutputTrack.window`), or, for
    a stage missed (booked at ``missed_at``), the state then (:meth:`OutputTrack.state_at`);
    a note says why when it is not simply the decision."""
    if missed_at is not None:
        own_t = max((t for t, _ in own if t <= missed_at), default=-math.inf)
        on, why = track.state_at(missed_at, d.defend, own_t)
    elif win is not None and win[1] is not None:
        on, why = track.window(win[0], win[1], d.defend, own, win[2])
    else:
        return d
    if bool(on) == d.defend and not why:
        return d
    notes = [x for x in d.note.split("; ") if x and not (on and x == _PREVIOUS_ON)]
    if bool(on) != d.defend:
        why = f"flown {'defended' if on else 'undefended'}: {why}"
    return replace(d, defend=bool(on), note="; ".join(notes + [why] if why else notes))
