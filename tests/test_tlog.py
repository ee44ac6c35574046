"""Tests of replay.tlog (+ tlog_read, tlog_mission, tlog_stages): telemetry log -> flight record.

Two kinds of reference: (1) flights on the embedded vehicle with ``fly(..., tlog=...)`` whose live
FlightResult the reconstruction must equal field by field; (2) a tlog written here with pymavlink
(a scripted GCS and vehicle), whose expected stage records are written out by hand from the
script, with P(defend) from an independent 2x2 solution of the edge-game recursion.
"""

from __future__ import annotations

import math
import os
import re
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner
from mission.link.items import build_mission
from replay.errors import ReplayError
from replay.summary import summarize_rrd
from replay.tlog import check_tlog, convert_tlog, tlog_to_flight

try:
    from lossproxy import LossProxy
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lossproxy import LossProxy
    from tests.lowflight import low_roadmap

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
FIELDS = ("path_index", "edge", "edge_nodes", "stage", "seq", "detections", "defend_probability",
          "defend", "stopped", "source", "command", "ack", "attempts", "release", "release_ack",
          "closed", "attack", "detected", "cost", "note", "confirmed")
KINDS = ("ATTACK", "DETECTED", "STOP", "MISSED", "REACHED", "COMPLETE", "INCOMPLETE",
         "COMMAND_FAILED", "END_OFF", "LINK_LOST", "LINK_RESTORED", "ARMED", "DISARMED",
         "UNCONFIRMED")
#: switch_latency, live against rebuilt: the same to a microsecond. Both sides judge on the same
#: instants, the stamps the link gave the messages on its reader thread, which the .tlog records
#: hold (the stage's command's first send, the reports' arrivals), never on when a loop handled
#: a message; only the float subtraction from another origin differs.
LATENCY_TOL = 1e-6
_SWITCHES = (181, 183, 187)          # DO_SET_RELAY, DO_SET_SERVO, DO_SET_ACTUATOR


def output_reports(tlog: str, actuator: str) -> tuple[list, list]:
    """Independent reading of a tlog: (t, on) of the vehicle's reports of the countermeasure
    (``relay:N``: RELAY_STATUS bit N with its present bit; ``servo:C:ON:OFF``: SERVO_OUTPUT_RAW
    servoC nearer ON) and the times our station (255) sent a switch command; t from the first
    message the rebuild reads (its t = 0)."""
    from replay.tlog_read import read_messages

    msgs = read_messages(tlog)
    t0, kind, spec = msgs[0][0], actuator.split(":")[0], actuator.split(":")[1:]
    reports, sends = [], []
    for t, m in msgs:
        mtype = m.get_type()
        if mtype == "RELAY_STATUS" and kind == "relay" and m.present >> int(spec[0]) & 1:
            reports.append((t - t0, bool(m.on >> int(spec[0]) & 1)))
        elif mtype == "SERVO_OUTPUT_RAW" and kind == "servo":
            pwm, on, off = getattr(m, f"servo{spec[0]}_raw"), float(spec[1]), float(spec[2])
            reports.append((t - t0, abs(pwm - on) < abs(pwm - off)))
        elif mtype == "COMMAND_LONG" and m.get_srcSystem() == 255 and m.command in _SWITCHES:
            sends.append(t - t0)
    return reports, sends


def latency_agrees(live, rebuilt) -> bool:
    """The live and the rebuilt switch_latency of a stage agree within LATENCY_TOL."""
    return abs(live.switch_latency - rebuilt.switch_latency) <= LATENCY_TOL


@pytest.fixture(scope="module")
def route():
    return planner.solve(planner.load_roadmap(str(SIMPLE)))


def assert_same_flight(live, rebuilt, tlog: str | None = None):
    """The reconstruction equals the live record on everything the wire carries (with the
    ``tlog``: the switch latencies too, see LATENCY_TOL)."""
    assert rebuilt.path == live.path and rebuilt.edges == live.edges
    assert len(rebuilt.stages) == len(live.stages)
    for a, b in zip(live.stages, rebuilt.stages):
        for f in FIELDS:
            va, vb = getattr(a, f), getattr(b, f)
            if isinstance(va, float) and isinstance(vb, float):
                assert va == pytest.approx(vb, rel=1e-12, abs=1e-12, nan_ok=True), (a.seq, f)
            else:
                assert va == vb, (a.seq, f, va, vb)
        assert b.off_leg == pytest.approx(a.off_leg, abs=1e-3, nan_ok=True)
        assert math.isnan(b.draw)                    # the scheduler's uniforms are not on the wire
        assert math.isnan(b.switch_latency) == math.isnan(a.switch_latency), a.seq
    if tlog is not None:
        bad = [(a.seq, a.switch_latency, b.switch_latency)
               for a, b in zip(live.stages, rebuilt.stages)
               if math.isfinite(a.switch_latency) and not latency_agrees(a, b)]
        assert not bad, bad
    key = lambda r: [(e.kind, e.seq, e.path_index, e.stage) for e in r.events if e.kind in KINDS]
    assert key(rebuilt) == key(live)
    assert rebuilt.cost == pytest.approx(live.cost)
    assert rebuilt.missed == live.missed and rebuilt.detections == live.detections
    assert rebuilt.completed == live.completed and rebuilt.message == live.message
    assert rebuilt.expected_cost == pytest.approx(live.expected_cost)
    assert len(rebuilt.positions) == len(live.positions)
    assert np.allclose(rebuilt.positions[:, 1:], live.positions[:, 1:])
    assert [(it.seq, it.command, it.x, it.y) for it in rebuilt.mission.items] == \
        [(it.seq, it.command, it.x, it.y) for it in live.mission.items]


@pytest.fixture(scope="module")
def flights(route, tmp_path_factory):
    """A few flights with their tlogs: default, baked, PX4 (DO_SET_ACTUATOR), servo."""
    from mission import fly

    tmp = tmp_path_factory.mktemp("tlog")
    out = {}
    for name, kw in (("default", dict(seed=3)), ("baked", dict(seed=8, bake=True)),
                     ("px4", dict(seed=1, autopilot="px4")),
                     ("servo", dict(seed=2, actuator="servo:9:1900:1100"))):
        tlog = tmp / f"{name}.tlog"
        r = fly(SIMPLE, route=route, speedup=20, tlog=tlog, rrd=tmp / f"{name}.rrd",
                vehicle_options=FAST, **kw)
        assert r.completed, r.message
        out[name] = (r, str(tlog), str(tmp / f"{name}.rrd"))
    return out


@pytest.mark.parametrize("name", ["default", "baked", "px4", "servo"])
def test_reconstruction_equals_the_live_record(flights, route, name):
    live, tlog, _ = flights[name]
    rebuilt = tlog_to_flight(tlog, SIMPLE)
    assert_same_flight(live, rebuilt, tlog)
    assert rebuilt.backend == "tlog" and rebuilt.sample.nodes == live.sample.nodes
    assert rebuilt.actuator == live.actuator and rebuilt.baked == live.baked
    if name == "px4":                # no output mapped to actuator set 1: nothing can confirm
        assert all(d.confirmed is None for d in rebuilt.stages)
    else:                            # the vehicle's report showed every switch
        assert all(d.confirmed for d in rebuilt.stages)
        assert any(math.isfinite(d.switch_latency) for d in rebuilt.stages)
    assert "UNCONFIRMED" not in {e.kind for e in rebuilt.events}
    if name == "baked":
        assert all(d.source == "baked" and d.command.startswith("mission item")
                   for d in rebuilt.stages)


def test_recording_of_the_tlog_matches_the_live_recording(flights, tmp_path):
    try:
        from test_flight_recorder import rows
    except ImportError:  # pragma: no cover
        from tests.test_flight_recorder import rows

    from replay import entities as ent

    live, tlog, live_rrd = flights["default"]
    conv = convert_tlog(tlog, tmp_path / "from-tlog.rrd", SIMPLE)
    assert conv.rrd == str(tmp_path / "from-tlog.rrd") and summarize_rrd(conv.rrd).complete
    a = set(summarize_rrd(live_rrd).entity_paths)
    b = set(summarize_rrd(conv.rrd).entity_paths)
    assert a == b
    for entity in (ent.FLIGHT_SWITCHES, ent.FLIGHT_STAGES):
        strip = lambda rs: [(x["stage"], re.sub(r" draw [0-9.]+", "", x["text"][0])) for x in rs]
        assert strip(rows(conv.rrd, entity)) == strip(rows(live_rrd, entity))
    attacks = lambda p: [(x["stage"], x["level"]) for x in rows(p, ent.EVENTS)
                         if x["text"][0].startswith(("ATTACK", "DETECTED"))]
    assert attacks(conv.rrd) == attacks(live_rrd) and attacks(live_rrd)


@pytest.mark.parametrize("speedup, cut", [(25, 1.2), (10, 2.5)])
def test_link_loss_missed_and_late_stages(tmp_path, speedup, cut):
    """A cut of the link at stage 2: the stages flown meanwhile are missed. Whether the scheduler
    notices the silence depends on whether it was waiting for an ACK all along; the rebuilt
    record must say the same as the live one either way."""
    from mission import fly

    proxies = []

    def via(vehicle):
        proxies.append(LossProxy(vehicle.port))
        return proxies[0].url

    class CutAtStage2:
        def on_stage(self, d):
            if d.path_index == 0 and d.stage == 2 and not d.closed and not proxies[0].cut:
                proxies[0].cut = True
                threading.Timer(cut, lambda: setattr(proxies[0], "cut", False)).start()

    tlog = tmp_path / "loss.tlog"
    low = low_roadmap(SIMPLE)    # at 10 m (tests/lowflight.py): the same stages, a shorter climb
    try:
        live = fly(low, route=planner.solve(low), seed=1, speedup=speedup, via=via,
                   observer=CutAtStage2(), silence=0.5, tlog=tlog, vehicle_options=FAST)
    finally:
        for p in proxies:
            p.close()
    assert live.missed, "the cut produced no missed stage"
    rebuilt = tlog_to_flight(tlog, low, silence=0.5)
    assert_same_flight(live, rebuilt, str(tlog))
    assert len(rebuilt.link_losses) == len(live.link_losses)
    for (a, b), (c, d) in zip(live.link_losses, rebuilt.link_losses):
        # both from the arrival before the silence to the one that ended it (the .tlog stamps)
        assert d - c > 0.5 and d - c == pytest.approx(b - a, abs=1e-6)


def test_without_roadmap_every_leg_is_a_stage(flights):
    live, tlog, _ = flights["default"]
    r = tlog_to_flight(tlog)
    assert len(r.stages) == len(live.stages) and r.route is None
    legs = [it.seq for it in live.mission.items if it.command == 16 and it.seq > 1]
    assert [d.seq for d in r.stages] == legs
    assert r.path == tuple(f"wp{s}" for s in [1] + legs)
    assert all(d.edge == -1 and d.stage == 1 for d in r.stages)
    assert [d.edge_nodes for d in r.stages] == list(zip(r.path[:-1], r.path[1:]))
    for a, b in zip(live.stages, r.stages):
        assert (a.command, a.ack, a.release, a.defend, a.attack, a.detected) == \
            (b.command, b.ack, b.release, b.defend, b.attack, b.detected)
        assert math.isnan(b.cost) and math.isnan(b.defend_probability)


def test_mavsdk_upload_needs_the_mission_file(route, tmp_path):
    from mission.link.files import write_plan
    from mission import fly

    tlog = tmp_path / "mavsdk.tlog"
    live = fly(SIMPLE, route=route, seed=6, speedup=100, backend="mavsdk", tlog=tlog,
               vehicle_options=FAST)
    with pytest.raises(ReplayError) as info:
        tlog_to_flight(tlog, SIMPLE)
    assert "no mission" in str(info.value) and "--mission" in str(info.value)
    plan = tmp_path / "flown.plan"
    write_plan(live.mission, plan)
    rebuilt = tlog_to_flight(tlog, SIMPLE, mission=plan)
    key = lambda r: [(d.seq, d.command, d.ack, d.attack, d.detected, d.cost) for d in r.stages]
    assert key(rebuilt) == key(live) and rebuilt.cost == pytest.approx(live.cost)


# -- a tlog written here with pymavlink ----------------------------------------------------------
class Script:
    """A tlog of a scripted GCS (255/190) and vehicle (1/1)."""

    def __init__(self, path: Path, t0: float = 1.7e9):
        path.write_bytes(b"")
        self.f = mavutil.mavlogfile(str(path), write=True)
        self.v = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.g = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.t0 = t0
        self.out: list[tuple] = []

    def put(self, t: float, who: str, name: str, *args) -> None:
        """Queue a message at time t; the file is written in time order on close."""
        enc = self.v if who == "v" else self.g
        msg = getattr(enc, f"{name}_encode")(*args)
        self.out.append((t, len(self.out), msg.pack(enc)))

    def cmd(self, t: float, command: int, *params: float, conf: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.put(t, "g", "command_long", 1, 1, command, conf, *p)

    def ack(self, t: float, command: int, result: int = 0) -> None:
        self.put(t, "v", "command_ack", command, result, 0, 0, 255, 190)

    def close(self) -> None:
        for t, _, buf in sorted(self.out):
            self.f.write(struct.pack(">Q", int(round((self.t0 + t) * 1e6))) + buf)
        self.f.close()


def _y_defend(S: np.ndarray, K: int) -> list[float]:
    """Independent reference: P(defend) per stage of the edge-game with one detection ending the
    game (value 0 after), by backward recursion with the 2x2 saddle / equalizer solution."""
    V, out = 0.0, []
    for _ in range(K):
        M = np.array([[S[0, 0], S[0, 1] + V], [S[1, 0] + V, S[1, 1] + V]])
        minimax = min(M[0].max(), M[1].max())
        maximin = max(M[:, 0].min(), M[:, 1].min())
        if abs(minimax - maximin) < 1e-12:             # saddle point
            row = 0 if M[0].max() <= M[1].max() else 1
            y, V = (1.0 if row == 0 else 0.0), minimax
        else:
            den = M[0, 0] - M[0, 1] - M[1, 0] + M[1, 1]
            y = (M[1, 1] - M[1, 0]) / den
            V = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) / den
        out.append(float(y))
    return out[::-1]


def write_scripted(path: Path, rm, *, float_items: bool = False) -> None:
    ids = rm.node_ids
    nodes = [rm.node_index("S"), rm.node_index(1), rm.node_index("T")]
    mission = build_mission(rm, nodes, end="land")
    s = Script(path)
    s.put(0.0, "v", "heartbeat", 2, 3, 0, 0, 3)
    s.put(0.0, "g", "heartbeat", 6, 8, 0, 0, 4)
    s.put(0.1, "g", "mission_count", 1, 1, len(mission.items), 0)
    for it in mission.items:
        if float_items:
            s.put(0.11, "g", "mission_item", 1, 1, it.seq, it.frame, it.command, it.current,
                  it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.lat, it.lon,
                  it.z, 0)
        else:
            s.put(0.11, "g", "mission_item_int", 1, 1, it.seq, it.frame, it.command, it.current,
                  it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0)
    s.put(0.2, "v", "mission_ack", 255, 190, 0, 0)
    s.put(0.21, "v", "statustext", 6, b"Flight plan received", 0, 0)
    s.cmd(0.3, 400, 1.0)
    s.ack(0.31, 400)
    s.put(0.4, "v", "heartbeat", 2, 3, 128 | 25, 3, 4)
    lat, lon = rm.lat[nodes[0]], rm.lon[nodes[0]]
    for t in np.arange(0.5, 9.6, 0.5):                # telemetry every 0.5 s (no link loss)
        s.put(float(t), "v", "global_position_int", int(t * 1000), int(lat * 1e7),
              int(lon * 1e7), int(634e3), 50000, 0, 0, 0, 0)
    s.put(1.0, "v", "mission_current", 2, 8, 3, 1)
    s.cmd(1.01, 181, 0.0, 1.0)
    s.put(1.015, "v", "statustext", 2, b"ATTACK seq=2", 0, 0)
    s.cmd(1.3, 181, 0.0, 1.0, conf=1)                 # retry, then the ACK
    s.ack(1.31, 181)
    s.put(1.4, "v", "statustext", 4, b"DETECTED seq=2", 0, 0)
    s.cmd(1.41, 181, 0.0, 0.0)                        # release: the edge-game is over
    s.ack(1.42, 181)
    s.put(2.0, "v", "mission_item_reached", 2)
    s.put(2.0, "v", "mission_current", 3, 8, 3, 1)
    s.cmd(2.01, 181, 0.0, 0.0)
    s.ack(2.02, 181)
    s.put(3.0, "v", "mission_current", 5, 8, 3, 1)    # seq 4 never reported: missed
    for i, t in enumerate((3.01, 3.31, 3.61, 3.91)):  # four sends, no ACK: TIMEOUT
        s.cmd(t, 181, 0.0, 0.0, conf=i)
    s.put(6.0, "v", "mission_current", 6, 8, 3, 1)
    s.cmd(6.01, 181, 0.0, 1.0)
    s.ack(6.02, 181, 4)                               # FAILED
    s.put(7.0, "v", "mission_current", 7, 8, 3, 1)
    s.cmd(7.01, 181, 0.0, 0.0)
    s.ack(7.02, 181)
    s.put(7.5, "v", "named_value_int", 7500, b"ATTACK", 7)
    s.put(8.0, "v", "mission_item_reached", 7)
    s.put(8.0, "v", "mission_current", 8, 8, 3, 1)
    s.put(9.0, "v", "mission_item_reached", 8)
    s.close()
    assert ids[nodes[1]] == 1


def test_scripted_tlog_stage_by_stage(route, tmp_path):
    rm = route.roadmap
    path = tmp_path / "scripted.tlog"
    write_scripted(path, rm)
    r = tlog_to_flight(path, rm, route=route)
    y = _y_defend(np.asarray(rm.stage_costs[0], dtype=float), 3)
    assert y == pytest.approx([9 / 17, 2 / 3, 1.0])
    on, off = "DO_SET_RELAY(0, 1)", "DO_SET_RELAY(0, 0)"
    ok, failed = "MAV_RESULT_ACCEPTED", "MAV_RESULT_FAILED"
    expected = [  # seq, source, l, stopped, P(defend), defend, command, ack, attempts, release,
        #            attack, detected, cost (S = [[30, 30], [70, 10]], stop zero)
        (2, "live", 0, False, y[0], True, on, ok, 2, off, True, True, 30.0),
        (3, "live", 1, True, 0.0, False, off, ok, 1, None, False, False, 0.0),
        (4, "missed", 1, True, 0.0, False, None, None, 0, None, False, False, 0.0),
        (5, "live", 0, False, y[0], False, off, "TIMEOUT", 4, None, False, False, 10.0),
        (6, "live", 0, False, y[1], True, on, failed, 1, None, False, False, 30.0),
        (7, "live", 0, False, y[2], False, off, ok, 1, None, True, False, 70.0)]
    got = [(d.seq, d.source, d.detections, d.stopped, d.defend_probability, d.defend, d.command,
            d.ack, d.attempts, d.release, d.attack, d.detected, d.cost) for d in r.stages]
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g[:4] == e[:4] and g[4] == pytest.approx(e[4]) and g[5:] == e[5:], (g, e)
    assert [(d.path_index, d.stage, d.edge_nodes) for d in r.stages] == \
        [(0, 1, ("S", 1)), (0, 2, ("S", 1)), (0, 3, ("S", 1)),
         (1, 1, (1, "T")), (1, 2, (1, "T")), (1, 3, (1, "T"))]
    assert r.stages[2].note == "stage started unseen (MISSION_CURRENT not received)"
    assert r.cost == pytest.approx(140.0) and r.completed and r.message == "land complete"
    assert r.missed == ((0, 3),) and r.detections == 1 and r.link_losses == ()
    ev = [(e.kind, e.seq, e.path_index, e.stage) for e in r.events if e.kind in KINDS]
    assert ev == [("ARMED", None, None, None), ("ATTACK", 2, 0, 1), ("DETECTED", 2, 0, 1),
                  ("STOP", 2, 0, 1), ("REACHED", 2, 0, 1), ("MISSED", 4, 0, 3),
                  ("COMMAND_FAILED", 5, None, None), ("COMMAND_FAILED", 6, None, None),
                  ("ATTACK", 7, 1, 3), ("REACHED", 7, 1, 3), ("REACHED", 8, None, None),
                  ("COMPLETE", None, None, None)]
    # no RELAY_STATUS in this log: as live, nothing is claimed of the switches the vehicle never
    # reported (None, said in the note; seq 2 defended and its DETECTED says the countermeasure
    # was on; seq 4 was missed), and no stage is flagged UNCONFIRMED on no evidence
    assert [d.confirmed for d in r.stages] == [True, None, None, None, None, None]
    assert all("no output report" in r.stages[i].note for i in (1, 3, 4, 5))
    assert all(d.applied is None and math.isnan(d.state_fraction) for d in r.stages[1:])
    assert all(math.isnan(d.switch_latency) for d in r.stages)
    failed = [e.text for e in r.events if e.kind == "COMMAND_FAILED"]
    assert failed == [f"{off}: TIMEOUT after 4 send(s)", f"{on}: MAV_RESULT_FAILED after 1 send(s)"]
    # positions from the scheduler's start to the end of the mission (t = 0.5 .. 9.0 s)
    assert r.positions[0, 0] == pytest.approx(0.5) and len(r.positions) == 18
    assert sorted(r.positions[:, 0]) == pytest.approx(np.arange(0.5, 9.01, 0.5))


def test_float_mission_items_are_matched_too(route, tmp_path):
    path = tmp_path / "float.tlog"
    write_scripted(path, route.roadmap, float_items=True)
    r = tlog_to_flight(path, route.roadmap, route=route)
    assert [d.seq for d in r.stages] == [2, 3, 4, 5, 6, 7] and r.path == ("S", 1, "T")


def test_wrong_roadmap_is_a_clear_error(route, tmp_path):
    path = tmp_path / "scripted.tlog"
    write_scripted(path, route.roadmap)
    data = planner.load_roadmap(str(SIMPLE)).to_dict()
    data["nodes"][1]["lat"] += 0.0005              # node 1 moved ~55 m: stages no longer match
    moved = planner.roadmap_from_dict(data)
    for rm, what in ((planner.load_roadmap(str(ROOT / "missions" / "sparse10.json")),
                      "nearest node"), (moved, "do not follow")):
        with pytest.raises(ReplayError) as info:
            tlog_to_flight(path, rm)
        msg = str(info.value)
        assert "\n" not in msg and str(path) in msg and rm.name in msg and what in msg, msg


def test_truncated_and_corrupt_tlogs_are_one_line_errors(flights, tmp_path):
    _, tlog, _ = flights["default"]
    data = Path(tlog).read_bytes()
    n = check_tlog(tlog)
    assert n > 100
    mid = next(x for x in record_bounds(data) if x >= len(data) // 2)
    # cut inside a record (a log cut between two records is a whole log: the next test)
    cases = {"cut": data[: mid + 8 + 5], "empty": b"", "text": b"hello world\n" * 40,
             "flipped": data[:3000] + bytes(b ^ 0x5A for b in data[3000:3300]) + data[3300:]}
    crc = bytearray(data)
    crc[8 + 10 + 3] ^= 0xFF                  # one payload byte of the first packet: bad CRC
    cases["crc"] = bytes(crc)
    for name, blob in cases.items():
        p = tmp_path / f"{name}.tlog"
        p.write_bytes(blob)
        with pytest.raises(ReplayError) as info:
            tlog_to_flight(p, SIMPLE)
        msg = str(info.value)
        assert "\n" not in msg and str(p) in msg, (name, msg)
        assert info.value.exit_code == 2
    with pytest.raises(ReplayError, match="truncated"):
        check_tlog(tmp_path / "cut.tlog")
    with pytest.raises(ReplayError, match="no such file"):
        tlog_to_flight(tmp_path / "none.tlog")
    # lenient: what is there of a log cut during the flight (the first stages)
    live = flights["default"][0]
    bounds = record_bounds(data)
    mav = mavutil.mavlink.MAVLink(None)
    third = next(a for a, b in zip(bounds, bounds[1:])          # MISSION_CURRENT of stage 3
                 if any(m.get_type() == "MISSION_CURRENT" and m.seq == live.stages[2].seq
                        for m in mav.parse_buffer(data[a + 8:b]) or ()))
    p = tmp_path / "late-cut.tlog"
    p.write_bytes(data[: third + 12])
    with pytest.raises(ReplayError, match="truncated"):
        tlog_to_flight(p, SIMPLE)
    part = tlog_to_flight(p, SIMPLE, strict=False)
    assert not part.completed and "ends before the end" in part.message
    assert len(part.stages) == 2
    assert [d.command for d in part.stages] == [d.command for d in live.stages[:len(part.stages)]]


def record_bounds(data: bytes) -> list[int]:
    """Byte offsets where the records of a tlog start (and its end), from the packet lengths."""
    bounds, off = [0], 0
    while off < len(data):
        mlen = data[off + 9]
        size = 8 + (12 + mlen + (13 if data[off + 10] & 1 else 0) if data[off + 8] == 0xFD
                    else 8 + mlen)
        off += size
        bounds.append(off)
    return bounds


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
def test_check_tlog_accepts_exactly_the_record_boundaries(flights, tmp_path, frac):
    """Property: a prefix of a valid tlog passes iff it ends on a record boundary (boundaries
    computed here from the pymavlink packet lengths), with that many records."""
    _, tlog, _ = flights["default"]
    data = Path(tlog).read_bytes()
    bounds = record_bounds(data)
    cut = int(frac * len(data))
    p = tmp_path / "prefix.tlog"
    p.write_bytes(data[:cut])
    if cut == 0:
        with pytest.raises(ReplayError, match="empty"):
            check_tlog(p)
    elif cut in bounds:
        assert check_tlog(p) == bounds.index(cut)
    else:
        with pytest.raises(ReplayError, match="truncated"):
            check_tlog(p)
