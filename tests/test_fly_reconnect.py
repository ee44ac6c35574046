"""``fly`` over TCP when the link is cut mid-flight (issue: "Link cut for a few seconds
mid-flight: the scheduler reconnects, the flight finishes, the missed stages are reported").

The embedded vehicle listens on ``tcpin``; a loopback TCP proxy (tests/tcpproxy.py) sits in
front of it and, shortly after stage 1 of the first edge starts, closes both TCP connections and
refuses new clients for 2.5 s. ``fly(connect="tcp:...")`` must notice the closed link, retry the
connection once per second (failing during the cut), reconnect after it, finish the flight and
report the stages that started while it was away as missed. Reference facts come from the
vehicle's own logs (REACHED times, actuator settings) and the proxy's counters, not from the
scheduler's record.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest

from mission import fly
from mission.vehicle.sim import Vehicle
from planner.route import solve

try:
    from lowflight import low_roadmap
    from tcpproxy import TcpProxy
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap
    from tests.tcpproxy import TcpProxy

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
ACCEPTED = "MAV_RESULT_ACCEPTED"
S = [[30.0, 30.0], [70.0, 10.0]]  # missions/simple.json stage_cost: rows D, ND; columns A, NA
SPEEDUP = 5.0  # a stage leg is ~5.5 s of flight (~1.1 s wall); the outage (~3-4 s) spans ~3 legs
CUT = 2.5  # > 2 reconnect periods (1 s) + silence: the attempts at +0.5 s and +1.5 s must fail


def stage_list(roadmap, path):
    """(path_index, stage) of every stage of ``path``, from the roadmap's stage counts."""
    out = []
    for p, (a, b) in enumerate(zip(path[:-1], path[1:])):
        out += [(p, k) for k in range(1, int(roadmap.stages[roadmap.edge_index(a, b)]) + 1)]
    return out


def value_at(actuator_log, sim_time):
    """The countermeasure value in effect at vehicle time ``sim_time`` (0 before any setting)."""
    v = 0.0
    for a in actuator_log:
        if a.sim_time <= sim_time:
            v = a.value
    return v


@pytest.fixture(scope="module")
def route():
    """missions/simple.json flown at 10 m (tests/lowflight.py): the same stages, a shorter
    take-off and landing."""
    return solve(low_roadmap(SIMPLE))


# seed 1: path S-T, no release around the cut; seed 13: path S-T, stage 1 defends and stage 2
# does not, so the early "off" of stage 1 falls in the cut and cannot be sent
@pytest.mark.parametrize("seed", [1, 13])
def test_tcp_link_cut_reconnects_and_reports_missed_stages(route, seed, tmp_path):
    rm = route.roadmap
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    marks: dict[str, float] = {}  # vehicle sim time of: cut, reconnected, restored
    timers: list[threading.Timer] = []
    t_start = time.monotonic()
    with Vehicle("tcpin:127.0.0.1:0", autopilot="ardupilot", speedup=SPEEDUP, home=home,
                 **FAST) as v, TcpProxy(v.port) as proxy:

        def do_cut():
            marks["cut"] = v.state().sim_time
            proxy.cut(CUT)
            marks["cut_end"] = v.state().sim_time + CUT * SPEEDUP

        class CutDuringStage1:
            """Cut shortly after the first edge's stage 1 was commanded (the timer lets the
            scheduler send its command and get the ACK first: about 1 ms on loopback)."""

            def on_stage(self, d):
                if (d.path_index, d.stage) == (0, 1) and not d.closed and not timers:
                    timers.append(threading.Timer(0.1, do_cut))
                    timers[0].start()

            def on_event(self, ev):
                if ev.kind in ("RECONNECTED", "LINK_RESTORED") and ev.kind not in marks:
                    marks[ev.kind] = v.state().sim_time

        try:
            r = fly(rm, route=route, connect=proxy.url, seed=seed, silence=0.5,
                    observer=CutDuringStage1(), timeout=50, tlog=tmp_path / "cut.tlog")
        finally:
            for t in timers:
                t.cancel()
        acts = v.actuator_log
        vev = v.event_log
        errors = list(v.errors)
    seconds = time.monotonic() - t_start

    # the flight finished, after one cut that was noticed and recovered from
    assert r.completed, r.message
    kinds = [e.kind for e in r.events]
    assert [k for k in kinds if k != "UNCONFIRMED"][-1] == "COMPLETE"
    # the vehicle's reports flag only a stage switched late after the outage (never a live one)
    for d in r.stages:
        if d.confirmed is False:
            assert d.source == "late" and d.late and d.state_fraction < 1.0, d
    assert kinds.count("UNCONFIRMED") == sum(d.confirmed is False for d in r.stages)
    assert proxy.cuts == 1 and proxy.connections >= 2, (proxy.cuts, proxy.connections)
    assert proxy.refused >= 1  # a reconnect attempt during the cut was turned away...
    assert "RECONNECT_FAILED" in kinds  # ...and reported
    i_lost = kinds.index("LINK_LOST")
    i_rec = kinds.index("RECONNECTED")
    assert i_lost < i_rec < kinds.index("LINK_RESTORED") < kinds.index("COMPLETE")
    assert kinds.count("LINK_LOST") == kinds.count("RECONNECTED") == 1
    assert all(i_lost < i < i_rec for i, k in enumerate(kinds) if k == "RECONNECT_FAILED")
    assert r.events[i_rec].text == proxy.url
    assert len(r.link_losses) == 1
    lost, restored = r.link_losses[0]
    assert CUT - 0.1 < restored - lost < CUT + 3.0  # the cut + retries 1 s apart + heartbeat wait
    assert not errors, errors  # the vehicle took the second TCP client without complaint

    # every stage of the flown path once, in order; the missed ones are those started unseen
    assert [(d.path_index, d.stage) for d in r.stages] == stage_list(rm, r.path)
    assert r.missed == tuple((d.path_index, d.stage) for d in r.stages if d.missed)
    reached = {e.seq: e.sim_time for e in vev if e.kind == "REACHED"}
    legs = {}  # seq -> (leg start, leg end) in vehicle time, from the vehicle's REACHED events
    for prev, d in zip(r.stages[:-1], r.stages[1:]):
        legs[d.seq] = (reached[prev.seq], reached[d.seq])
    cut, back = marks["cut"], marks["RECONNECTED"]
    assert marks["cut"] < marks["cut_end"] <= back + 0.5 * SPEEDUP
    during = [d for d in r.stages if d.seq in legs and cut < legs[d.seq][0] and legs[d.seq][1] < back]
    assert during, (marks, legs)  # the outage is >= 12.5 s of flight: a whole 5.5 s leg
    for d in r.stages:
        start = legs.get(d.seq, (-1.0, -1.0))[0]
        if start < cut:  # decided before the cut: commanded live
            assert not d.missed and d.source == "live" and d.ack == ACCEPTED, d
        elif d in during:  # started and ended while the link was down
            assert d.missed and d.source == "missed" and d.command is None, d
            assert "link lost" in d.note
            # nothing sent: the countermeasure kept the state the vehicle really had
            assert d.defend == (value_at(acts, start) == 1.0)
        elif start > marks["LINK_RESTORED"] + 0.2 * SPEEDUP:  # well after: live again
            assert not d.missed and d.source == "live" and d.ack == ACCEPTED, d
        else:  # in flight when the link came back: commanded late (or missed if it just ended)
            assert d.missed or (d.source == "late" and d.ack == ACCEPTED), d
    after = [d for d in r.stages if d.seq in legs and legs[d.seq][0] > marks["LINK_RESTORED"]]
    assert after and not any(d.missed for d in after)

    # the vehicle's own actuator log agrees with the non-missed decisions
    applied: dict[int, list] = {}
    for a in acts:
        assert a.source == "command"
        applied.setdefault(a.seq, []).append(a.value)
    for d in r.stages:
        if d.missed:
            assert d.seq not in applied  # nothing reached the vehicle for a missed stage
            continue
        released = d.release is not None and d.release_ack == ACCEPTED
        assert applied.get(d.seq) == [1.0 if d.defend else 0.0] + ([0.0] if released else []), d
    assert acts[-1].value == 0.0  # off at the end
    for d in r.stages:  # an "off" that could not be sent is reported as such, not as done
        if d.release_ack is not None and d.release_ack.startswith("LINK_ERROR"):
            assert "closed" in d.release_ack and d.defend
            nxt = r.stages[r.stages.index(d) + 1]
            assert nxt.missed or nxt.source == "late"

    # no attacker on an external vehicle: the costs are S[D or ND][NA]
    assert not any(d.attack or d.detected for d in r.stages)
    assert [d.cost for d in r.stages] == [S[0 if d.defend else 1][1] for d in r.stages]
    assert r.to_dict()["missed"] == [{"path_index": p, "stage": k} for p, k in r.missed]
    assert seconds < 60

    # the .tlog goes on after the reconnect: both connections' traffic, up to the landing
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "cut.tlog"))
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps)
    last_item = len(r.mission.items) - 1
    assert any(m.get_type() == "MISSION_ITEM_REACHED" and m.seq == last_item for m in msgs)
    heard = [m._timestamp for m in msgs if m.get_srcSystem() == 1]      # from the vehicle
    gap = max(b - a for a, b in zip(heard[:-1], heard[1:]))
    assert 2.0 < gap < 6.0                      # the cut, and traffic on both sides of it


def test_link_cut_until_after_landing_is_a_completed_flight(route, tmp_path):
    """Cut from the second stage until the vehicle has landed and disarmed (issue 20): the
    vehicle flies the mission on its own; when telemetry comes back the flight is reported
    completed (landed at the goal), every stage is in the record, the unseen ones missed with
    their decision and no claim about the output, and the .tlog rebuild says the same."""
    from replay.tlog import tlog_to_flight

    rm = route.roadmap
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    with Vehicle("tcpin:127.0.0.1:0", autopilot="ardupilot", speedup=20.0, home=home,
                 **FAST) as v, TcpProxy(v.port) as proxy:
        cut: list[float] = []

        class CutAtStage2:
            def on_stage(self, d):
                if d.stage == 2 and d.path_index == 0 and not cut:   # after its command went
                    cut.append(v.state().sim_time)
                    timer = threading.Timer(0.05, proxy.cut, (60.0 / 20.0 + 2.0,))
                    timer.daemon = True               # longer than the rest of the flight
                    timer.start()

            def on_event(self, ev):
                pass

        r = fly(rm, route=route, connect=proxy.url, seed=1, silence=0.5, observer=CutAtStage2(),
                timeout=40, tlog=tmp_path / "cut.tlog")
        vev = v.event_log
    assert cut and r.completed, r.message
    assert "landed at the goal" in r.message and "link was down" in r.message
    landed = [e.sim_time for e in vev if e.kind == "LANDED"]
    assert landed and landed[0] > cut[0]
    assert [(d.path_index, d.stage) for d in r.stages] == stage_list(rm, r.path)
    unseen = [d for d in r.stages if d.missed]
    assert unseen and r.missed == tuple((d.path_index, d.stage) for d in unseen)
    for d in unseen:
        assert d.confirmed is None and d.decided is not None and "link lost" in d.note
        assert d.command is None
    j = r.to_dict()
    assert j["completed"] is True and len(j["missed"]) == len(unseen)
    rebuilt = tlog_to_flight(str(tmp_path / "cut.tlog"), rm)
    assert rebuilt.completed and rebuilt.message == r.message
    assert rebuilt.missed == r.missed
