"""Stage judgement in the vehicle's time (mission.flight.stage_truth): a synthetic vehicle whose
relay history is known, its messages lost at random, and the record's claims checked against
that history (issue: "the record must never claim what the vehicle did not do")."""

from __future__ import annotations

import math
import os
import random

os.environ["MAVLINK20"] = "1"

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from mission.flight.stage_truth import SWITCH_ALLOWANCE, VehicleTimeline, judge
from mission.link.items import parse_actuator

RELAY = parse_actuator("relay:0")
DT = 0.1          # the vehicle's stream period (s of vehicle time)


def stream(stage_starts: list[float], relay: list[tuple[float, bool]], t_end: float,
           drop: float = 0.0, seed: int = 0) -> list:
    """The vehicle's messages, in send order: every DT a GLOBAL_POSITION_INT, a MISSION_CURRENT
    (seq 2 + the stage index) and a RELAY_STATUS (state from ``relay``: (t, on) switches),
    MISSION_ITEM_REACHED at each stage change; each message lost with probability ``drop``."""
    rng = random.Random(seed)
    out, t, k = [], 0.0, -1          # k = -1: the take-off (item 1) before the first stage
    state = lambda x: [on for s, on in [(-1.0, False)] + relay if s <= x][-1]  # noqa: E731
    while t < t_end:
        while k + 1 < len(stage_starts) and stage_starts[k + 1] <= t:
            k += 1
            out.append(mav.MAVLink_mission_item_reached_message(1 + k))
        ms = int(round(t * 1000))
        out.append(mav.MAVLink_global_position_int_message(ms, 0, 0, 0, 50000, 0, 0, 0, 0))
        out.append(mav.MAVLink_mission_current_message(2 + k))
        out.append(mav.MAVLink_relay_status_message(ms, int(state(t)), 1))
        t = round(t + DT, 6)
    return [m for m in out if rng.random() >= drop]


def timeline(msgs) -> VehicleTimeline:
    tl = VehicleTimeline(RELAY)
    for m in msgs:
        tl.feed(m)
    return tl


def judged(tl, seq, defend, **kw):
    return judge(tl, defend, tl.transition(seq, seq - 1), tl.transition(seq + 1, seq), **kw)


STARTS = [2.0, 10.0, 20.0, 30.0]     # stages seq 2, 3, 4, 5 (and 5 runs to 40 s)


def test_clean_link_confirms_a_prompt_switch():
    msgs = stream(STARTS, [(2.3, True), (10.2, False), (30.25, True)], 40.0)
    tl = timeline(msgs)
    assert tl.transition(3, 2) == pytest.approx((9.9, 10.0), abs=1e-9)  # last MC 2, then REACHED
    for seq, defend in ((2, True), (3, False), (4, False), (5, True)):
        t = judged(tl, seq, defend)
        assert t.confirmed is True and t.state_fraction == 1.0 and t.late is False, (seq, t)
        assert t.applied == defend


def test_switch_in_the_next_stage_is_not_confirmed():
    """The issue's case: stage seq 4 decided on, the relay switched on only during seq 5."""
    msgs = stream(STARTS, [(21.0 + 13.0, True)], 40.0, drop=0.3, seed=4)
    tl = timeline(msgs)
    t4 = judged(tl, 4, True)
    assert t4.confirmed is False and t4.state_fraction == 0.0 and t4.applied is False
    assert "off for" in t4.note
    t5 = judged(tl, 5, True)
    assert t5.confirmed is False and t5.late is True and 0.0 < t5.state_fraction < 1.0


def test_late_switch_is_flagged_and_no_report_claims_nothing():
    tl = timeline(stream(STARTS, [(13.0, True)], 40.0))
    t = judged(tl, 3, True)
    assert t.late is True and t.confirmed is False
    assert t.state_fraction == pytest.approx(7.0 / 9.0, abs=0.05)
    quiet = timeline([m for m in stream(STARTS, [], 40.0) if m.get_type() != "RELAY_STATUS"])
    t = judged(quiet, 3, False)
    assert t.confirmed is None and t.applied is None and math.isnan(t.state_fraction)
    assert "no output report" in t.note


def test_a_detection_switch_off_is_judged_up_to_it():
    tl = timeline(stream(STARTS, [(10.05, True), (10.08, False)], 40.0))  # on for 30 ms only
    assert judged(tl, 3, True).confirmed is False                      # no detection: not shown
    t = judged(tl, 3, True, switched_off=True, detected=True)
    assert t.confirmed is True and "detection" in t.note


@settings(max_examples=80, deadline=None)
@given(st.floats(0.0, 0.6), st.integers(0, 10 ** 6),
       st.lists(st.tuples(st.floats(0.0, 40.0), st.booleans()), max_size=6),
       st.sampled_from([2, 3, 4, 5]), st.booleans())
def test_never_a_false_confirmed_at_any_loss(drop, seed, switches, seq, defend):
    """Whatever is lost, the judged window covers the vehicle's true stage (so a sample the
    vehicle sent in it cannot escape), and a stage called confirmed had the decided state in
    every report the vehicle sent from its true start + the allowance to its true end - it."""
    switches = sorted(switches)
    msgs = stream(STARTS, switches, 40.0, drop=drop, seed=seed)
    tl = timeline(msgs)
    t = judged(tl, seq, defend)
    lo, hi = STARTS[seq - 2], (STARTS + [40.0])[seq - 1]
    if math.isfinite(t.window[0]):
        assert t.window[0] <= lo + 1e-9 and t.window[1] >= hi - DT - 1e-9, (t.window, lo, hi)
    if t.confirmed is not True:
        return
    a = SWITCH_ALLOWANCE + 2.0 * tl.report_period()
    sent = [(m.time_boot_ms / 1000.0, bool(m.on & 1)) for m in msgs if m.get_type() == "RELAY_STATUS"]
    assert all(on == defend for x, on in sent if lo + a <= x <= hi - a), (t, switches)
