"""What the countermeasure output really was during each stage, from the vehicle's own reports,
judged in the vehicle's time.

A ground station cannot see when a stage begins on the vehicle: it hears ``MISSION_CURRENT``
(streamed, no time stamp) and ``MISSION_ITEM_REACHED`` some time later, and frames get lost. A
stage's switch judged on the ground's clock (report arrival against the stage's
``MISSION_CURRENT`` arrival) can therefore "confirm" a switch that came during the next stage (a
late ``MISSION_CURRENT`` opens the window late and a lost one closes it late). So here every stage
is judged on the vehicle's clock:

- **Vehicle time of a message without a stamp.** Over one ordered link (TCP, a serial port,
  loopback UDP) a message was sent after every message that arrived before it and before every
  message that arrived after it. The vehicle's stamped messages (``time_boot_ms``:
  GLOBAL_POSITION_INT, ATTITUDE, RELAY_STATUS, NAMED_VALUE_INT, SYSTEM_TIME, ...) bracket it:
  it was sent in ``[lb, ub]``, the stamp of the last stamped message before it and of the first
  after it (:class:`VehicleTimeline`).
- **A stage's bounds.** Stage ``s`` (the leg flown while ``MISSION_CURRENT == s``) began after
  the last message that showed the vehicle before it (``MISSION_CURRENT < s``) and before the first
  that showed it there or beyond (``MISSION_CURRENT >= s``, or ``MISSION_ITEM_REACHED`` of the
  item it starts from, which the vehicle sends as it reaches the item: within
  :data:`REACHED_DELAY` after the message before it); it ended likewise at item ``s``. The *possible* stage is ``[start_lo,
  end_hi]``: wider than the real one, never narrower.
- **The judged window** is the possible stage less the switch allowance at both ends: ``[start_lo
  + a, end_hi - a]`` with ``a = SWITCH_ALLOWANCE + 2 x`` the vehicle-time period of its
  ``MISSION_CURRENT`` report (a ground executor cannot switch before it hears the stage begin;
  a baked DO item switches at once): 0.7 s at ArduCopter SITL's 10 Hz at x1, 1.3 s on the
  embedded vehicle at x20 (its streams are capped at 50 Hz wall). Every output report (RELAY_STATUS bit n by its
  ``time_boot_ms``, SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS by ``time_usec``) in it is a
  sample of the stage.
- **The claim** (:func:`judge`): ``confirmed`` True when the window has samples and every one
  shows the decided state, False when one does not, None when no sample fell in it (the note
  says why); a defended stage whose countermeasure was switched off during it (after the L-th
  detection, or the early release before the next undefended leg) is judged up to that switch.
  ``state_fraction`` is the share of the window's samples in the decided state; ``late`` a
  switch to the decided state that the vehicle reported more than ``a`` after the earliest
  possible start; ``applied`` the state most of the window's samples show (the cost is taken
  from it where it differs from the decision, :func:`applied_cell`).

Because the window is the widest the messages allow, a claim of ``confirmed`` can only be wrong
if the vehicle's report itself was (or an output changed and changed back between two of its
samples); it may err the other way (not confirmed) when frames were lost around a stage's ends.
The live scheduler and the .tlog rebuild feed the same arrivals in the same order, so they
judge alike.
"""

from __future__ import annotations

import bisect
import math
import statistics
from dataclasses import dataclass
from typing import Any, Sequence

from mission.link.output_watch import output_state

__all__ = ["VehicleTimeline", "StageTruth", "judge", "judge_stages", "SWITCH_ALLOWANCE",
           "applied_cell", "with_truth", "unconfirmed_text"]

#: vehicle seconds a switch may take after the stage's earliest possible start (plus two periods
#: of the vehicle's MISSION_CURRENT report), and the same before its latest possible end
SWITCH_ALLOWANCE = 0.5
#: vehicle seconds from reaching an item to sending its MISSION_ITEM_REACHED, at most (ArduPilot
#: sends it from the next GCS update, a loop of 2.5 ms at 400 Hz)
REACHED_DELAY = 0.05


@dataclass(frozen=True)
class StageTruth:
    """The vehicle-time judgement of one stage (module docstring)."""

    confirmed: bool | None
    state_fraction: float
    late: bool | None
    applied: bool | None
    samples: int
    window: tuple          # (start_lo, end_hi) vehicle seconds, +-inf where unknown
    note: str = ""


class VehicleTimeline:
    """The vehicle's messages in arrival order, as far as the judgement needs them.

    Parameters
    ----------
    actuator, channel : the countermeasure output (:func:`mission.link.output_watch.output_state`)
    """

    def __init__(self, actuator: Any, channel: int | None = None):
        self.actuator, self.channel = actuator, channel
        self.n = 0
        self._stamp_n: list[int] = []       # arrival index of each stamped message
        self._stamp_v: list[float] = []     # ... and its vehicle time (s), kept non-decreasing
        self.progress: list[tuple] = []     # (arrival index, "MC" | "REACHED", seq)
        self.samples: list[tuple] = []      # (vehicle time, state)

    def feed(self, msg: Any) -> None:
        """One message from the vehicle (in arrival order)."""
        i = self.n
        self.n += 1
        mtype = msg.get_type()
        if mtype == "MISSION_CURRENT":
            self.progress.append((i, "MC", int(msg.seq)))
        elif mtype == "MISSION_ITEM_REACHED":
            self.progress.append((i, "REACHED", int(msg.seq)))
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            v = float(tb) / 1000.0
            if self._stamp_v and v < self._stamp_v[-1]:
                v = self._stamp_v[-1]          # a reboot or a wrap: never step back
            self._stamp_n.append(i)
            self._stamp_v.append(v)
        if mtype in ("RELAY_STATUS", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS"):
            state = output_state(msg, self.actuator, self.channel)
            if state is not None:
                t = tb / 1000.0 if tb is not None else float(getattr(msg, "time_usec", 0)) / 1e6
                self.samples.append((float(t), bool(state)))

    def lb(self, i: int) -> float:
        """Vehicle time at or before which message ``i`` was sent, at the latest: the stamp of
        the last stamped message that arrived before it (-inf if none)."""
        j = bisect.bisect_right(self._stamp_n, i) - 1
        return self._stamp_v[j] if j >= 0 else -math.inf

    def ub(self, i: int) -> float:
        """Vehicle time by which message ``i`` had been sent: the stamp of the first stamped
        message that arrived after it (+inf if none yet)."""
        j = bisect.bisect_left(self._stamp_n, i)
        return self._stamp_v[j] if j < len(self._stamp_v) else math.inf

    def report_period(self) -> float:
        """Median vehicle-time spacing of MISSION_CURRENT (0 if unknown)."""
        ts = [self.lb(i) for i, kind, _ in self.progress if kind == "MC"]
        gaps = [b - a for a, b in zip(ts[:-1], ts[1:]) if b > a and math.isfinite(a)]
        return float(statistics.median(gaps)) if gaps else 0.0

    def transition(self, seq: int, before: int) -> tuple[float, float]:
        """Vehicle-time bounds ``(lo, hi)`` of the moment the vehicle moved onto item ``seq``
        (from the nav item ``before``): after the last message showing it short of ``seq``,
        before the first showing it at ``seq`` or beyond. Progress counts up to the first
        message past it only (ArduCopter resets MISSION_CURRENT to 1 after landing)."""
        lo_i, hi_i, top = None, None, -1
        for i, kind, s in self.progress:
            if s >= 65535:                       # ArduCopter's "no item" REACHED stream
                continue
            if kind == "MC" and s < top:         # a step back: reset after landing (or a new
                break                            # mission): nothing after it tells of this one
            there = s >= seq if kind == "MC" else s >= before
            if there:
                hi_i = i
                break
            if kind == "MC":
                lo_i, top = i, max(top, s)
        lo = self.lb(lo_i) if lo_i is not None else -math.inf
        hi = self.ub(hi_i) if hi_i is not None else math.inf
        if hi_i is not None and self.progress_kind(hi_i) == "REACHED":
            lo = max(lo, self.lb(hi_i) - REACHED_DELAY)   # sent as the item was reached
        return lo, hi

    def progress_kind(self, i: int) -> str | None:
        """The kind of progress message ``i`` ("MC", "REACHED"), None if it is none."""
        j = bisect.bisect_left(self.progress, (i,))
        return self.progress[j][1] if j < len(self.progress) and self.progress[j][0] == i else None


def applied_cell(d: Any) -> bool:
    """The countermeasure row a stage's cost is taken from: the state the vehicle reported
    for most of the stage where known, else the decision."""
    applied = getattr(d, "applied", None)
    return bool(d.defend if applied is None else applied)


def judge(timeline: VehicleTimeline, defend: bool, start: tuple, end: tuple, *,
          switched_off: bool = False, detected: bool = False,
          allowance: float | None = None) -> StageTruth:
    """Judge one stage decided ``defend`` whose start / end lie in the vehicle-time bounds
    ``start`` / ``end`` (``(lo, hi)`` each); ``switched_off``: the countermeasure was switched
    off during a defended stage (stopping state, early release): judged up to that switch;
    ``detected``: the vehicle reported a detection (the countermeasure was on then)."""
    a = allowance if allowance is not None else SWITCH_ALLOWANCE + 2.0 * timeline.report_period()
    s_lo, e_hi = start[0], end[1]
    if not math.isfinite(e_hi):     # its end never seen: judged up to the last sign it went on
        e_hi = end[0] + a if math.isfinite(end[0]) else (
            max(timeline.samples[-1][0], s_lo) + a if timeline.samples else math.inf)
    window = (s_lo, e_hi)
    if not math.isfinite(s_lo):
        if defend and detected:
            return StageTruth(True, math.nan, None, True, 0, window,
                              "the vehicle's detection shows the countermeasure on")
        return StageTruth(None, math.nan, None, None, 0, window,
                          "the vehicle's time of the stage's start is unknown")
    stage = [(t, s) for t, s in timeline.samples if s_lo <= t <= e_hi]
    judged = [(t, s) for t, s in stage if s_lo + a <= t <= e_hi - a]
    if defend and switched_off:      # on, then off for the rest: judged up to the switch-off
        seen_on = detected           # (after a detection the "on" may be shorter than a sample)
        for k, (t, s) in enumerate(judged):
            if s:
                seen_on = True
            elif seen_on:
                judged = judged[:k]
                break
    late = None
    first = next((k for k, (t, s) in enumerate(stage) if s == defend), None)
    if stage:
        late = bool(first is not None and first > 0 and stage[first][0] - s_lo > a
                    and any(s != defend for _, s in stage[:first]))
    if not judged:
        if defend and detected:
            return StageTruth(True, math.nan, late, True, 0, window,
                              "the vehicle's detection shows the countermeasure on")
        why = (f"no output report in the stage's vehicle-time window "
               f"[{s_lo:.2f}, {e_hi:.2f}] s less the {a:.2f} s switch allowance at each end")
        return StageTruth(None, math.nan, late, None, 0, window, why)
    good = sum(s == defend for _, s in judged)
    frac = good / len(judged)
    applied = defend if 2 * good >= len(judged) else (not defend)
    note = ""
    if good < len(judged):
        note = (f"the vehicle reported the countermeasure {'off' if defend else 'on'} for "
                f"{len(judged) - good} of {len(judged)} samples of the stage")
    return StageTruth(good == len(judged), frac, late, applied, len(judged), window, note)


def judge_stages(timeline: VehicleTimeline, mission: Any, stages: Sequence[Any]) -> list:
    """:func:`judge` every stage of ``stages`` (StageDecision-like: ``seq``, ``defend``,
    ``missed``, ``detected``, ``release``), on the bounds the timeline's progress messages give
    in ``mission``; a missed stage is not judged (None)."""
    from mission.link.items import is_nav_command

    items = mission.items
    navs = [it.seq for it in items if is_nav_command(it.command)]

    def prev_nav(seq: int) -> int:
        j = bisect.bisect_left(navs, seq) - 1
        return navs[j] if j >= 0 else 0

    def next_nav(seq: int) -> int:
        j = bisect.bisect_right(navs, seq)
        return navs[j] if j < len(navs) else seq + 1

    a = SWITCH_ALLOWANCE + 2.0 * timeline.report_period()
    out = []
    for d in stages:
        if d.missed:
            out.append(None)
            continue
        start = timeline.transition(d.seq, prev_nav(d.seq))
        end = timeline.transition(next_nav(d.seq), d.seq)
        off = bool(d.defend and (d.release is not None))
        out.append(judge(timeline, d.defend, start, end, switched_off=off,
                         detected=bool(d.detected), allowance=a))
    return out


def with_truth(d: Any, truth: StageTruth | None) -> Any:
    """Stage ``d`` (a StageDecision) with the judgement ``truth`` recorded: ``confirmed``,
    ``state_fraction``, ``late``, ``applied`` and a note where the vehicle did not do what was
    decided or nothing can tell; ``switch_latency`` only stands for a confirmed stage."""
    from dataclasses import replace

    if truth is None:
        return replace(d, confirmed=None, switch_latency=math.nan)
    notes = [d.note] if d.note else []
    if truth.note and (truth.confirmed is not True or truth.applied != d.defend):
        notes.append(truth.note)
    if truth.applied is not None and truth.applied != d.defend:
        notes.append(f"cost from the vehicle-reported state (countermeasure "
                     f"{'on' if truth.applied else 'off'}), not the decision")
    if truth.late:
        notes.append("switch reported late")
    lat = d.switch_latency if truth.confirmed else math.nan
    return replace(d, confirmed=truth.confirmed, state_fraction=truth.state_fraction,
                   late=truth.late, applied=truth.applied, switch_latency=lat,
                   note="; ".join(dict.fromkeys(notes)))


def unconfirmed_text(types: frozenset, d: Any) -> str:
    """The ``UNCONFIRMED`` event's text of a judged stage ``d`` (``confirmed`` False)."""
    wrong = "off" if d.defend else "on"
    share = 1.0 - d.state_fraction if math.isfinite(d.state_fraction) else 1.0
    return (f"{'/'.join(sorted(types))} showed the countermeasure {wrong} for {share:.0%} of the "
            f"stage's samples" + ("; the switch came late" if d.late else ""))
