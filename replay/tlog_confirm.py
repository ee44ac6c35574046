"""Switch confirmation of a rebuilt flight: each stage's ``confirmed`` / ``switch_latency`` and the
``UNCONFIRMED`` events, by the live scheduler's rule on the vehicle's reports in the log.

The live scheduler (``_confirm`` / ``_flag_unconfirmed`` of :mod:`mission.flight.stages`)
keeps the vehicle's reports of the countermeasure output in a
:class:`mission.link.output_watch.OutputWatch` (which messages, fields and thresholds:
``OutputWatch.state_of``) and judges a stage by :func:`mission.link.output_watch.stage_confirmation`
when it closes, on the reports up to its close; once the flight is over (done, or its end action
started) it judges again each stage not confirmed, on the reports up to its close +
``CONFIRM_GRACE``, and a stage still not confirmed is an ``UNCONFIRMED`` event (after all the
others). A missed stage is not judged; with nothing that reports the output
(``OutputWatch.can_confirm``: PX4 with no output mapped to the actuator set) no stage is.

Here the same watch holds the log's reports (:func:`report_watch`: the vehicle's own messages,
stamped at their arrival, with the output channel mapped when the flight started) and the same
rule runs over the rebuilt stages (:func:`confirm_stages`), on the same instants, which the live
scheduler takes from the stamps the link gave the messages (the .tlog's), never from when its
loop handled them:

- the start: the first send of the stage's command; a stage without a command of ours (baked:
  the mission's DO item) at the arrival of the message that opened it (the rebuilt ``t``);
- the close: the arrival of the message that closed the stage (the end of the log for a stage
  still open); ``detected`` as booked then, and at the end for the second judgement;
- the end of the flight: the arrival of the message that ended it (``done_at``), so a report
  after it does not count.

So the live record and the rebuilt one agree however late a busy machine handles a message.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from mission.flight.stage_truth import VehicleTimeline, judge_stages, with_truth
from mission.flight.stage_truth import unconfirmed_text as truth_text
from mission.link.output_watch import (CONFIRM_GRACE, OutputWatch, stage_confirmation,
                                  unconfirmed_text)

__all__ = ["report_watch", "report_timeline", "confirm_stages", "decision_time", "UNCONFIRMED"]

UNCONFIRMED = "UNCONFIRMED"          # the event kind (as the live scheduler's)


def report_watch(msgs: list, actuator: Any, vehicle: tuple, channel: int | None,
                 t0: float = 0.0) -> OutputWatch:
    """An OutputWatch of ``actuator`` (``channel``: PX4's output mapped to its actuator set when
    the flight started) fed with the vehicle's (system, component) reports in ``msgs`` [(t,
    message)], stamped ``t - t0``, as the live link delivers them to the scheduler's watch."""
    watch = OutputWatch(actuator, channel)
    if watch.can_confirm:
        for t, m in msgs:
            if m.get_type() in watch.types and \
                    (m.get_srcSystem(), m.get_srcComponent()) == tuple(vehicle):
                watch.feed(m, now=t - t0)
    return watch


def decision_time(rb: Any, idx: int) -> float:
    """When the live scheduler decided stage ``idx`` of the rebuilder ``rb``, as near as the log
    says (module docstring): the first send of the stage's command, else the rebuilt ``t``."""
    return rb.sent.get(idx, rb.decisions[idx].t)


def confirm_stages(rb: Any, watch: OutputWatch | None, t_end: float,
                   timeline: VehicleTimeline | None = None) -> None:
    """Record ``confirmed`` and ``switch_latency`` of the rebuilder's stages (of their commanded
    state, before :func:`replay.tlog_outputs.stage_output` makes ``defend`` the flown one) and,
    if the flight is over, add the ``UNCONFIRMED`` events; ``t_end``: the end of the log."""
    if watch is None or not watch.can_confirm:
        return
    final = bool(rb.done or rb.ended)
    until = rb.done_at if rb.done_at is not None else t_end
    for idx in sorted(rb.decisions):
        d = rb.decisions[idx]
        if d.missed:
            continue
        start = decision_time(rb, idx)
        win = rb.win.get(idx)
        closed = win[1] if win is not None and win[1] is not None else t_end
        ok, latency = stage_confirmation(watch, d.defend, start, closed,
                                         rb.closed_detected.get(idx, d.detected))
        if not ok and final:             # the end of the flight: a late report counts
            end = max(closed, min(closed + CONFIRM_GRACE, until))
            ok, latency = stage_confirmation(watch, d.defend, start, end, d.detected)
        rb.decisions[idx] = replace(d, confirmed=ok, switch_latency=latency)
    if final and timeline is not None:   # the flight's end: judged in the vehicle's time
        idxs = sorted(rb.decisions)
        for idx, truth in zip(idxs, judge_stages(timeline, rb.mission,
                                                 [rb.decisions[i] for i in idxs])):
            rb.decisions[idx] = d = with_truth(rb.decisions[idx], truth)
            if d.confirmed is False:
                rb.event(UNCONFIRMED, truth_text(watch.types, d), d.seq, idx, t=until)


def report_timeline(msgs: list, actuator: Any, vehicle: tuple, channel: int | None,
                    since: float = -float("inf")) -> VehicleTimeline:
    """The vehicle's (system, component) messages of ``msgs`` [(t, message)] arriving from
    ``since`` on, in order, as the live scheduler's timeline gets them
    (:mod:`mission.flight.stage_truth`)."""
    tl = VehicleTimeline(actuator, channel)
    for t, m in msgs:
        if t >= since and (m.get_srcSystem(), m.get_srcComponent()) == tuple(vehicle):
            tl.feed(m)
    return tl
