"""Tests of replay.tlog_confirm: a rebuilt stage's ``confirmed`` / ``switch_latency`` and the
``UNCONFIRMED`` events follow the live scheduler's rule (mission.link.output_watch.stage_confirmation).

References: (a) a real flight on the embedded vehicle through a proxy that makes RELAY_STATUS
keep showing the relay off (a relay that is not wired: the vehicle accepts DO_SET_RELAY, its own
report never changes): the live record and the rebuilt one say the same; (b) a scripted tlog with
the answers worked out by hand from the script.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

import planner
from mission.link.items import build_mission
from replay.tlog import tlog_to_flight

try:
    from lossproxy import LossProxy
    from test_tlog import KINDS, Script
except ImportError:  # pragma: no cover
    from tests.lossproxy import LossProxy
    from tests.test_tlog import KINDS, Script

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
NEVER_ON = "RELAY_STATUS showed the countermeasure off for 100% of the stage's samples"
NEVER_OFF = "RELAY_STATUS showed the countermeasure on for 100% of the stage's samples"


@pytest.fixture(scope="module")
def route():
    return planner.solve(planner.load_roadmap(str(SIMPLE)))


def unconfirmed(flight) -> list:
    return [(e.seq, e.path_index, e.stage, e.text) for e in flight.events
            if e.kind == "UNCONFIRMED"]


# -- (a) a real flight whose relay report never changes --------------------------------------------
class StuckRelay(LossProxy):
    """A loopback proxy that rewrites the vehicle's RELAY_STATUS to show every relay off."""

    def __init__(self, vehicle_port: int):
        super().__init__(vehicle_port)
        self._parser = mavutil.mavlink.MAVLink(None)
        self.rewritten = 0

    def _send(self, direction: str, data: bytes) -> None:
        if direction == "down":
            data = self._rewrite(data)
        super()._send(direction, data)

    def _rewrite(self, data: bytes) -> bytes:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - not ours to judge: forward as it came
            return data
        if not any(m.get_type() == "RELAY_STATUS" for m in msgs):
            return data
        out = b""
        for m in msgs:
            if m.get_type() == "RELAY_STATUS":
                enc = mavutil.mavlink.MAVLink(None, srcSystem=m.get_srcSystem(),
                                              srcComponent=m.get_srcComponent())
                enc.seq = m.get_seq()
                out += enc.relay_status_encode(m.time_boot_ms, 0, m.present).pack(enc)
                self.rewritten += 1
            else:
                out += bytes(m.get_msgbuf())
        return out


def test_a_switch_the_vehicle_never_shows_is_unconfirmed_live_and_rebuilt(route, tmp_path):
    """Every defended stage: confirmed False and an UNCONFIRMED event, live and rebuilt alike;
    the undefended ones are confirmed (the report shows "off")."""
    from mission import fly

    proxies = []

    def via(vehicle):
        proxies.append(StuckRelay(vehicle.port))
        return proxies[0].url

    tlog = tmp_path / "stuck.tlog"
    try:
        live = fly(SIMPLE, route=route, seed=5, speedup=50, via=via, tlog=tlog,
                   attack_policy="never", vehicle_options=FAST)
    finally:
        for p in proxies:
            p.close()
    assert live.completed, live.message
    assert proxies[0].rewritten > 10
    assert any(d.defend for d in live.stages) and not any(d.detected for d in live.stages)
    assert [d.confirmed for d in live.stages] == [not d.defend for d in live.stages]
    want = [(d.seq, d.path_index, d.stage, NEVER_ON) for d in live.stages if d.defend]
    assert unconfirmed(live) == want
    rebuilt = tlog_to_flight(tlog, SIMPLE, route=route)
    assert [d.confirmed for d in rebuilt.stages] == [d.confirmed for d in live.stages]
    assert unconfirmed(rebuilt) == want
    for a, b in zip(live.stages, rebuilt.stages):
        assert math.isnan(a.switch_latency) == math.isnan(b.switch_latency) == bool(a.defend)
        assert (a.command, a.ack) == (b.command, b.ack)
    # the events in the live order: UNCONFIRMED after the flight's end
    key = lambda r: [(e.kind, e.seq) for e in r.events if e.kind in KINDS]  # noqa: E731
    assert key(rebuilt) == key(live) and key(live)[-1][0] == "UNCONFIRMED"
    # the rebuild says more: the output was off, so those stages were flown undefended
    assert not any(d.defend for d in rebuilt.stages)


# -- (b) a scripted tlog ------------------------------------------------------------------------
# our commands (on?) per stage seq; each sent 10 ms after the stage's MISSION_CURRENT (at seq - 1
# s), ACCEPTED 10 ms later; the stage closes at seq s (MISSION_ITEM_REACHED)
PLAN = {2: True, 3: False, 4: True, 5: True, 6: False, 7: False}
# the relay as the vehicle reports it (RELAY_STATUS, relay 0)
REPORTS = [(0.5, False), (1.05, True),                    # 2: shown 40 ms after the command
           (2.05, True), (2.5, True), (2.95, True),       # 3: "off" never shown
           (3.05, True),                                  # 4: still on: shown at once
           (4.05, False), (4.5, False), (4.95, False),    # 5: on too briefly, DETECTED
           (5.05, True), (5.5, True), (6.05, False),      # 6: shown 50 ms after its close
           (6.2, False), (7.2, False)]                    # 7


def write_confirm_script(path: Path, rm, *, end: bool = True) -> None:
    nodes = [rm.node_index("S"), rm.node_index(1), rm.node_index("T")]
    mission = build_mission(rm, nodes, end="land")
    s = Script(path)
    s.put(0.0, "v", "heartbeat", 2, 3, 0, 0, 3)
    s.put(0.0, "g", "heartbeat", 6, 8, 0, 0, 4)
    s.put(0.1, "g", "mission_count", 1, 1, len(mission.items), 0)
    for it in mission.items:
        s.put(0.11, "g", "mission_item_int", 1, 1, it.seq, it.frame, it.command, it.current,
              it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0)
    s.put(0.2, "v", "mission_ack", 255, 190, 0, 0)
    s.cmd(0.3, 400, 1.0)
    s.ack(0.31, 400)
    s.put(0.4, "v", "heartbeat", 2, 3, 128 | 25, 3, 4)
    lat, lon = rm.lat[nodes[0]], rm.lon[nodes[0]]
    last = 8.0 if end else 6.9
    for t in np.arange(0.5, last + 0.01, 0.5):
        s.put(float(t), "v", "global_position_int", int(t * 1000), int(lat * 1e7),
              int(lon * 1e7), int(634e3), 50000, 0, 0, 0, 0)
    for t, on in REPORTS:
        if t <= last:
            s.put(t, "v", "relay_status", int(t * 1000), int(on), 0b1)
    for seq, on in PLAN.items():
        s.put(seq - 1.0, "v", "mission_current", seq, 8, 3, 1)
        s.cmd(seq - 0.99, 181, 0.0, float(on))
        s.ack(seq - 0.98, 181)
        if seq < 7 or end:
            s.put(float(seq), "v", "mission_item_reached", seq)
    s.put(4.3, "v", "statustext", 4, b"DETECTED seq=5", 0, 0)
    if end:
        s.put(7.0, "v", "mission_current", 8, 8, 3, 1)
        s.put(8.0, "v", "mission_item_reached", 8)
    s.close()


def test_scripted_confirmation_stage_by_stage(route, tmp_path):
    """Once the flight is over, stages are judged in the vehicle's time (mission.flight.
    stage_truth): with one MISSION_CURRENT per 1 s stage and reports 0.5 s apart, a stage's
    vehicle-time window is known only to a second, less than its switch allowance, so nothing
    is claimed of the switches (None, the note says why; no UNCONFIRMED on no evidence), except
    the defended stage whose DETECTED shows the countermeasure on (seq 5); the first stage has
    no MISSION_CURRENT before it (its start unknown)."""
    path = tmp_path / "confirm.tlog"
    write_confirm_script(path, route.roadmap)
    r = tlog_to_flight(path, route.roadmap, route=route)
    assert [d.seq for d in r.stages] == list(PLAN) and r.completed
    assert [d.confirmed for d in r.stages] == [None, None, None, True, None, None]
    assert "start is unknown" in r.stages[0].note
    assert all("no output report" in r.stages[i].note and "allowance" in r.stages[i].note
               for i in (1, 2, 4, 5))
    assert all(math.isnan(d.switch_latency) for d in r.stages)   # only a confirmed switch has one
    assert unconfirmed(r) == []
    # defend is the flown state: the report's (stage 3 on, though commanded off)
    assert [d.command for d in r.stages][1] == "DO_SET_RELAY(0, 0)" and r.stages[1].defend


def test_before_the_end_only_the_close_counts(route, tmp_path):
    """A log that ends during the last stage: each stage judged at its close only (no grace,
    no UNCONFIRMED events: the live scheduler flags them once the flight is over)."""
    path = tmp_path / "cut.tlog"
    write_confirm_script(path, route.roadmap, end=False)
    r = tlog_to_flight(path, route.roadmap, route=route)
    assert not r.completed and [d.seq for d in r.stages] == list(PLAN)
    assert [d.confirmed for d in r.stages] == [True, False, True, True, False, True]
    assert unconfirmed(r) == []
