"""Tests of replay.tlog_outputs: the countermeasure state of a rebuilt flight is what the vehicle
really had, whoever switched it (another ground station's COMMAND_LONG / COMMAND_INT, counted
once the vehicle ACCEPTED it in the COMMAND_ACK addressed back to that sender), and the
vehicle's own report of the output (RELAY_STATUS, SERVO_OUTPUT_RAW) wins over commands.

References: (a) a real flight on the embedded vehicle during which a second ground station
(254/1) switches the relay on in an undefended stage, checked against the vehicle's own actuator
log; (b) scripted tlogs with the answers written out by hand; (c) recorded SITL flights
(``tests/data/flightlogs``): ``arducopter-3-streams-requested.tlog`` copied unchanged from
``/work/shared/flightlogs``, checked against its RELAY_STATUS independently;
``px4-sih-simple-flight.tlog`` a slice of ``px4-sih-simple.tlog`` (2.9 MB -> 51 kB): byte for byte
with their timestamps every HEARTBEAT, MISSION_*, COMMAND_LONG / COMMAND_ACK and STATUSTEXT, and
GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW at most one per 0.5 s each, made with::

    log = mavutil.mavlink_connection("/work/shared/flightlogs/px4-sih-simple.tlog")
    last, out = {}, bytearray()
    while (m := log.recv_match(blocking=False)) is not None:
        t, ts = m.get_type(), m._timestamp
        keep = t in {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "STATUSTEXT"} \\
            or t.startswith("MISSION_")
        if t in ("GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW") and ts - last.get(t, -1e9) >= 0.5:
            keep, last[t] = True, ts
        if keep:
            out += struct.pack(">Q", int(round(ts * 1e6))) + bytes(m.get_msgbuf())
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import planner
from mission.link.items import Actuator, build_mission
from mission.flight.stage_plan import flown_costs
from replay import entities as ent
from replay.tlog import convert_tlog, tlog_to_flight
from replay.tlog_outputs import OutputTrack, own_gcs, switch_value

try:
    from lowflight import low_roadmap
    from test_flight_recorder import rows
    from test_tlog import Script, output_reports
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap
    from tests.test_flight_recorder import rows
    from tests.test_tlog import Script, output_reports

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
LOGS = ROOT / "tests" / "data" / "flightlogs"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
REPORT_IDS = (36, 375, 376)          # SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS, RELAY_STATUS
ON, OFF = "DO_SET_RELAY(0, 1)", "DO_SET_RELAY(0, 0)"
OK = "MAV_RESULT_ACCEPTED"


@pytest.fixture(scope="module")
def route():
    return planner.solve(planner.load_roadmap(str(SIMPLE)))


# -- tlog records ---------------------------------------------------------------------------------
def records(path: Path) -> list[tuple[int, bytes]]:
    """(timestamp µs, packet) of each record of a tlog."""
    data, off, out = Path(path).read_bytes(), 0, []
    while off < len(data):
        n = 12 + data[off + 9] + (13 if data[off + 10] & 1 else 0) if data[off + 8] == 0xFD \
            else 8 + data[off + 9]
        out.append((struct.unpack(">Q", data[off:off + 8])[0], data[off + 8:off + 8 + n]))
        off += 8 + n
    return out


def msg_id(pkt: bytes) -> int:
    return pkt[7] | pkt[8] << 8 | pkt[9] << 16 if pkt[0] == 0xFD else pkt[5]


def write_records(path: Path, recs) -> Path:
    Path(path).write_bytes(b"".join(struct.pack(">Q", t) + p for t, p in recs))
    return Path(path)


def without_reports(src: Path, dst: Path) -> Path:
    """A copy of a tlog without the vehicle's reports of its outputs."""
    return write_records(dst, [r for r in records(src) if msg_id(r[1]) not in REPORT_IDS])


# -- (b) scripted tlogs ---------------------------------------------------------------------------
class Stations(Script):
    """A scripted tlog with other ground stations beside ours (255/190) and the vehicle (1/1)."""

    def __init__(self, path: Path):
        super().__init__(path)
        self.enc = {}

    def put_from(self, t: float, sysid: int, compid: int, name: str, *args) -> None:
        enc = self.enc.setdefault((sysid, compid), mavutil.mavlink.MAVLink(
            None, srcSystem=sysid, srcComponent=compid))
        self.out.append((t, len(self.out), getattr(enc, f"{name}_encode")(*args).pack(enc)))

    def ack_to(self, t: float, command: int, result: int, sysid: int, compid: int) -> None:
        self.put(t, "v", "command_ack", command, result, 0, 0, sysid, compid)


# the relay as the vehicle reports it (RELAY_STATUS.on bit 0), by time
REPORTED = [(0.0, 0), (2.55, 1), (4.03, 0), (5.55, 1), (6.06, 0)]


def write_stations(path: Path, rm, reports: bool = True) -> None:
    """Stages seq 2..7 (S -> 1 -> T), each commanded by us and ACCEPTED 10 ms later; other
    stations switch the relay in stages 3, 5 (254/1 COMMAND_LONG), 6 (250/190 COMMAND_INT) and 7
    (254/1, FAILED, its ACK arriving while we wait for ours)."""
    nodes = [rm.node_index("S"), rm.node_index(1), rm.node_index("T")]
    mission = build_mission(rm, nodes, end="land")
    s = Stations(path)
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
    for t in np.arange(0.5, 8.6, 0.5):
        s.put(float(t), "v", "global_position_int", int(t * 1000), int(lat * 1e7),
              int(lon * 1e7), int(634e3), 50000, 0, 0, 0, 0)
    if reports:
        for t in np.arange(0.45, 8.6, 0.1):
            on = [v for t0, v in REPORTED if t0 <= t][-1]
            s.put(float(t), "v", "relay_status", int(t * 1000), on, 0b111111)
    for seq, on in zip(range(2, 8), (1.0, 0.0, 1.0, 0.0, 0.0, 0.0)):
        s.put(seq - 1.0, "v", "mission_current", seq, 8, 3, 1)
        s.cmd(seq - 0.99, 181, 0.0, on)
        if seq != 7:
            s.ack(seq - 0.98, 181)
        s.put(float(seq), "v", "mission_item_reached", seq)
    s.put_from(2.5, 254, 1, "command_long", 1, 1, 181, 0, 0.0, 1.0, 0, 0, 0, 0, 0)
    s.ack_to(2.51, 181, 0, 254, 1)
    s.put_from(4.5, 254, 1, "command_long", 1, 1, 181, 0, 0.0, 1.0, 0, 0, 0, 0, 0)
    s.ack_to(4.51, 181, 0, 254, 1)          # ACCEPTED, but the relay stays off (reports)
    s.put_from(5.5, 250, 190, "command_int", 1, 1, 0, 181, 0, 0, 0.0, 1.0, 0, 0, 0, 0, 0.0)
    s.ack_to(5.51, 181, 0, 250, 190)
    s.put_from(6.005, 254, 1, "command_long", 1, 1, 181, 0, 0.0, 1.0, 0, 0, 0, 0, 0)
    s.ack_to(6.015, 181, 4, 254, 1)         # FAILED, addressed to 254/1: not our ACK
    s.ack(6.05, 181)                        # ours
    s.put(7.0, "v", "mission_current", 8, 8, 3, 1)
    s.put(8.0, "v", "mission_item_reached", 8)
    s.close()


def output_note(note: str) -> str:
    """A stage's note without the position cross-check (the script's positions stay at S) and
    the vehicle-time judgement's notes (tests/test_stage_truth.py: one MISSION_CURRENT per
    stage here, so nothing is claimed of the switches)."""
    return "; ".join(x for x in note.split("; ") if not x.endswith("off the stage's leg")
                     and not x.startswith(("the vehicle's time of", "no output report",
                                           "the vehicle reported the countermeasure",
                                           "cost from the vehicle-reported")))


def test_reports_win_and_other_stations_switch(route, tmp_path):
    """(b) RELAY_STATUS against ACCEPTED commands: the report wins (ours in stage 2, another
    station's in stage 5); what another station switched on counts (stage 3 COMMAND_LONG,
    stage 6 COMMAND_INT) and is not booked as our release; an ACK to another station is not
    ours."""
    path = tmp_path / "stations.tlog"
    write_stations(path, route.roadmap)
    r = tlog_to_flight(path, route.roadmap, route=route)
    assert [d.seq for d in r.stages] == [2, 3, 4, 5, 6, 7]
    assert [d.defend for d in r.stages] == [False, True, True, False, True, False]
    assert [d.cost for d in r.stages] == [10.0, 30.0, 30.0, 10.0, 30.0, 10.0]
    assert r.cost == pytest.approx(120.0) and r.completed and r.message == "land complete"
    # our decisions and their ACKs are unchanged; no other station's command became a release
    assert [(d.command, d.ack, d.release, d.attempts) for d in r.stages] == \
        [(c, OK, None, 1) for c in (ON, OFF, ON, OFF, OFF, OFF)]
    assert r.stages[5].ack_seconds == pytest.approx(0.04, abs=1e-6)    # 6.01 -> 6.05, not 6.015
    assert not [e for e in r.events if e.kind == "COMMAND_FAILED"]
    notes = [output_note(d.note) for d in r.stages]
    assert notes[0] == "flown undefended: the vehicle reported it off after the command"
    assert notes[1].startswith("flown defended: switched on by another station (DO_SET_RELAY"
                               "(0, 1) from 254/1 MAV_RESULT_ACCEPTED: countermeasure on)")
    assert notes[2] == ""
    assert notes[3] == f"{ON} from 254/1 {OK} did not take: the vehicle reported it off"
    assert "from 250/190" in notes[4] and notes[4].startswith("flown defended")
    assert notes[5] == f"another station: {ON} from 254/1 MAV_RESULT_FAILED: nothing switched"
    ext = [(e.seq, e.text) for e in r.events if e.kind == "EXTERNAL_SWITCH"]
    assert [seq for seq, _ in ext] == [3, 5, 6, 7]
    assert ext[0][1] == f"{ON} from 254/1 {OK}: countermeasure on"
    assert ext[2][1] == f"{ON} from 250/190 {OK}: countermeasure on"
    assert ext[3][1] == f"{ON} from 254/1 MAV_RESULT_FAILED: nothing switched"


def test_without_reports_accepted_commands_set_the_state(route, tmp_path):
    """No report in the log: every ACCEPTED switch counts, whoever sent it; a FAILED one not."""
    path = tmp_path / "no-reports.tlog"
    write_stations(path, route.roadmap, reports=False)
    r = tlog_to_flight(path, route.roadmap, route=route)
    assert [d.defend for d in r.stages] == [True, True, True, True, True, False]
    assert r.cost == pytest.approx(160.0)
    notes = [output_note(d.note) for d in r.stages]
    assert [n.startswith("flown defended: switched on by another station") for n in notes] == \
        [False, True, False, True, True, False]
    assert notes[0] == notes[2] == ""


def test_switch_values_of_commands():
    relay, servo = Actuator("relay", 2, 1.0, 0.0), Actuator("servo", 9, 1900.0, 1100.0)
    act = Actuator("actuator", 1, 1.0, -1.0)
    nan = float("nan")
    assert switch_value(181, (2, 1, 0, 0, 0, 0, 0), relay, None) is True
    assert switch_value(181, (2, 0, 0, 0, 0, 0, 0), relay, True) is False
    assert switch_value(181, (2, 2, 0, 0, 0, 0, 0), relay, True) is False       # toggle
    assert switch_value(181, (2, 2, 0, 0, 0, 0, 0), relay, False) is True
    assert switch_value(181, (0, 1, 0, 0, 0, 0, 0), relay, None) is None        # other relay
    assert switch_value(183, (9, 1800, 0, 0, 0, 0, 0), relay, None) is None     # not a relay
    assert switch_value(183, (9, 1800, 0, 0, 0, 0, 0), servo, None) is True
    assert switch_value(183, (9, 1200, 0, 0, 0, 0, 0), servo, None) is False
    assert switch_value(183, (8, 1900, 0, 0, 0, 0, 0), servo, None) is None
    assert switch_value(187, (1, nan, nan, nan, nan, nan, 0), act, None) is True
    assert switch_value(187, (nan, 1, nan, nan, nan, nan, 0), act, None) is None   # actuator 2
    assert switch_value(187, (-1, nan, nan, nan, nan, nan, 1), act, None) is None  # set 2


def test_toggles_and_other_relays_of_other_stations():
    """A toggle sets the opposite of the state before (our own accepted command included); a
    command for another relay, or one never answered, is no switch of the countermeasure."""
    mav = {s: mavutil.mavlink.MAVLink(None, srcSystem=s[0], srcComponent=s[1])
           for s in ((1, 1), (255, 190), (254, 1))}
    parse = mavutil.mavlink.MAVLink(None)

    def msg(t, who, name, *args):
        return t, parse.parse_char(getattr(mav[who], f"{name}_encode")(*args).pack(mav[who]))

    msgs = [msg(1.0, (255, 190), "command_long", 1, 1, 181, 0, 0, 1, 0, 0, 0, 0, 0),
            msg(1.01, (1, 1), "command_ack", 181, 0, 0, 0, 255, 190),
            msg(2.0, (254, 1), "command_long", 1, 1, 181, 0, 0, 2, 0, 0, 0, 0, 0),   # toggle
            msg(2.01, (1, 1), "command_ack", 181, 0, 0, 0, 254, 1),
            msg(3.0, (254, 1), "command_long", 1, 1, 181, 0, 3, 1, 0, 0, 0, 0, 0),   # relay 3
            msg(3.01, (1, 1), "command_ack", 181, 0, 0, 0, 254, 1),
            msg(4.0, (254, 1), "command_long", 1, 1, 181, 0, 0, 1, 0, 0, 0, 0, 0)]   # no ACK
    tr = OutputTrack(msgs, Actuator("relay", 0, 1.0, 0.0), (1, 1), (255, 190))
    assert [(s.t, s.on, s.sender, s.text, s.accepted) for s in tr.external] == \
        [(2.01, False, (254, 1), "DO_SET_RELAY(0, 2)", True)]
    assert tr.window(1.01, 5.0, True, [(1.01, True)]) == (True, "switched off by another "
                                                          "station (DO_SET_RELAY(0, 2) from 254/1 "
                                                          "MAV_RESULT_ACCEPTED: countermeasure "
                                                          "off)")
    assert tr.window(2.5, 5.0, False, []) == (False, "")
    assert tr.state_at(5.0, True, 1.01) == (False, "switched by another station (DO_SET_RELAY"
                                                   "(0, 2) from 254/1 MAV_RESULT_ACCEPTED: "
                                                   "countermeasure off)")


def test_relay_status_needs_the_present_bit():
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parse = mavutil.mavlink.MAVLink(None)
    msgs = [(t, parse.parse_char(mav.relay_status_encode(int(t), on, present).pack(mav)))
            for t, on, present in ((1.0, 0b100, 0b100), (2.0, 0b100, 0b000), (3.0, 0, 0b101))]
    tr = OutputTrack(msgs, Actuator("relay", 2, 1.0, 0.0), (1, 1), (255, 190))
    assert tr.reports == [(1.0, True), (3.0, False)]        # relay 2 absent at t = 2: nothing
    assert OutputTrack(msgs, Actuator("relay", 0, 1.0, 0.0), (1, 1), (255, 190)).reports == \
        [(3.0, False)]
    assert own_gcs(msgs, 1) == (255, 190)


# -- (c) recorded SITL flights --------------------------------------------------------------------
def relay_by_stage(path: Path) -> dict[int, bool]:
    """Independent reference: per stage (from the vehicle's first MISSION_CURRENT seq = n to its
    first MISSION_ITEM_REACHED n), the state most RELAY_STATUS messages show (relay 0)."""
    log = mavutil.mavlink_connection(str(path))
    start, end, reports = {}, {}, []
    while (m := log.recv_match(blocking=False)) is not None:
        t = m.get_type()
        if t == "MISSION_CURRENT" and m.get_srcSystem() == 1:
            start.setdefault(int(m.seq), m._timestamp)
        elif t == "MISSION_ITEM_REACHED":
            end.setdefault(int(m.seq), m._timestamp)
        elif t == "RELAY_STATUS":
            reports.append((m._timestamp, bool(m.on & 1)))
    out = {}
    for seq, a in start.items():
        b = end.get(seq)
        inside = [on for t, on in reports if b is not None and a < t <= b]
        if inside:
            out[seq] = sum(inside) * 2 > len(inside)
    return out


def test_arducopter_stages_follow_relay_status(route, tmp_path):
    """(c) ArduCopter 4.7 SITL, RELAY_STATUS at 10 Hz: every stage's defended state is what the
    vehicle reported; the same without the reports (every command ACCEPTED and shown)."""
    path = LOGS / "arducopter-3-streams-requested.tlog"
    truth = relay_by_stage(path)
    r = tlog_to_flight(path, SIMPLE, route=route)
    assert [d.seq for d in r.stages] == [2, 3, 4, 5, 6, 7]
    assert {d.seq: d.defend for d in r.stages} == {s: truth[s] for s in range(2, 8)}
    assert [truth[s] for s in range(2, 8)] == [False, False, True, True, True, True]
    outs = [(d.path_index, d.stage, truth[d.seq], d.attack, d.detected) for d in r.stages]
    assert [d.cost for d in r.stages] == [c for c, _ in flown_costs(route, r.edges, outs)]
    assert r.cost == pytest.approx(140.0) and r.completed
    assert all(d.note == "" for d in r.stages)
    # every switch confirmed, its latency from our command's send to the first RELAY_STATUS
    # showing the commanded state (independent reading of the log)
    reports, sends = output_reports(str(path), "relay:0")
    assert all(d.confirmed for d in r.stages)
    for d in r.stages:
        sent = min(t for t in sends if t >= d.t)
        shown = min(t for t, on in reports if t >= sent and on == truth[d.seq])
        assert d.switch_latency == pytest.approx(shown - sent, abs=1e-6), d.seq
        assert 0 < d.switch_latency < 0.2
    bare = tlog_to_flight(without_reports(path, tmp_path / "bare.tlog"), SIMPLE, route=route)
    assert [(d.defend, d.cost) for d in bare.stages] == [(d.defend, d.cost) for d in r.stages]


def px4_variant(tmp_path: Path, name: str, mapped: bool, follow: bool) -> Path:
    """The PX4 slice, optionally with the vehicle's PARAM_VALUE PWM_MAIN_FUNC6 = 301 ("Offboard
    Actuator Set 1", INT32 byte-wise as PX4 sends it) at the start, and SERVO_OUTPUT_RAW servo6
    rewritten to 2000 / 1000 µs after each DO_SET_ACTUATOR +1 / -1 was ACCEPTED (``follow``)."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parse = mavutil.mavlink.MAVLink(None)
    recs, out, pwm, last = records(LOGS / "px4-sih-simple-flight.tlog"), [], 900, None
    if mapped:
        wire = struct.unpack("<f", struct.pack("<i", 301))[0]
        out.append((recs[0][0], mav.param_value_encode(b"PWM_MAIN_FUNC6", wire, 6, 901, 200)
                    .pack(mav)))
    for t, pkt in recs:
        m = parse.parse_char(pkt)
        if m is None:
            continue
        if m.get_type() == "COMMAND_LONG" and m.command == 187:
            last = m.param1
        elif m.get_type() == "COMMAND_ACK" and m.command == 187 and m.result == 0:
            pwm = 2000 if last > 0 else 1000
        elif m.get_type() == "SERVO_OUTPUT_RAW" and follow:
            raw = [getattr(m, f"servo{i}_raw") for i in range(1, 17)]
            raw[5] = pwm
            mav.seq = pkt[4]
            pkt = mav.servo_output_raw_encode(m.time_usec, m.port, *raw).pack(mav)
        out.append((t, pkt))
    return write_records(tmp_path / name, out)


def test_px4_actuator_output_report(route, tmp_path):
    """(c) PX4 SIH: DO_SET_ACTUATOR is ACCEPTED though no output is mapped to actuator set 1;
    SERVO_OUTPUT_RAW then says nothing of the countermearure and the commands stand. Where the
    log maps output 6 to it, output 6's PWM is the state: 900 µs (not moved) undefends every
    stage; following the commands, it gives the commands' states."""
    commanded = [False, False, True, True, True, True]
    r = tlog_to_flight(LOGS / "px4-sih-simple-flight.tlog", SIMPLE, route=route)
    assert [d.seq for d in r.stages] == [1, 2, 3, 4, 5, 6] and r.completed
    assert [d.defend for d in r.stages] == commanded and r.cost == pytest.approx(140.0)
    stuck = tlog_to_flight(px4_variant(tmp_path, "stuck.tlog", True, False), SIMPLE, route=route)
    assert [d.defend for d in stuck.stages] == [False] * 6
    assert stuck.cost == pytest.approx(60.0)
    assert [output_note(d.note) for d in stuck.stages if output_note(d.note)] == \
        ["flown undefended: the vehicle reported it off after the command"] * 4
    moved = tlog_to_flight(px4_variant(tmp_path, "moved.tlog", True, True), SIMPLE, route=route)
    assert [d.defend for d in moved.stages] == commanded
    assert all(d.note == "" for d in moved.stages)
    unmapped = tlog_to_flight(px4_variant(tmp_path, "unmapped.tlog", False, True), SIMPLE,
                              route=route)
    assert [d.defend for d in unmapped.stages] == commanded
    # the switches confirmed by output 6's report, as the live scheduler judges them; without
    # an output mapped to the actuator set nothing can confirm (None, no event)
    assert [d.confirmed for d in r.stages] == [d.confirmed for d in unmapped.stages] == [None] * 6
    assert [d.confirmed for d in stuck.stages] == [not c for c in commanded]
    assert [(e.seq, e.text) for e in stuck.events if e.kind == "UNCONFIRMED"] == [
        (d.seq, "ACTUATOR_OUTPUT_STATUS/SERVO_OUTPUT_RAW showed the countermeasure off for "
         "100% of the stage's samples") for d, c in zip(stuck.stages, commanded) if c]
    assert all(d.confirmed and d.switch_latency > 0 for d in moved.stages)
    assert not [e for f in (r, moved, unmapped) for e in f.events if e.kind == "UNCONFIRMED"]


# -- (a) a real flight with a second ground station ------------------------------------------------
def merge_sent(main: Path, sent: list, dst: Path) -> Path:
    """The main tlog with what the other station sent ((µs before sending, packet)), in time
    order: what a router that sees both stations (e.g. MAVProxy with an output) logs."""
    return write_records(dst, sorted(records(main) + list(sent), key=lambda r: r[0]))


def vehicle_defended(log: list, seqs: list) -> dict[int, bool]:
    """Per stage seq, from the vehicle's own actuator log (relay 0): on at any setting made
    while flying to that item; a stage with none keeps the state it started with."""
    state, out = False, {}
    for seq in seqs:
        sets = [r.value >= 1.0 for r in log if r.kind == "relay" and r.index == 0 and r.seq == seq]
        out[seq] = any(sets) if sets else state
        state = sets[-1] if sets else state
    return out


class SecondStation:
    """Opens a second GCS link (254/1) to the embedded vehicle, asks for RELAY_STATUS and, in
    the first undefended live stage that is not the last, switches the relay on (as MAVProxy's
    ``relay set 0 1``) ``delay`` s after our own station's command was acknowledged."""

    def __init__(self, delay: float = 0.1):
        self.delay, self.sent = delay, []
        self.link = self.vehicle = self.stage = self.ack = None
        self.last_seq = -1
        self.done = threading.Event()

    def via(self, vehicle):
        from mission.link.connection import open_link

        self.vehicle = vehicle
        self.link = link = open_link(vehicle.connect_url, source_system=254, source_component=1,
                                     heartbeat_timeout=None)
        self._send(link.mav.command_long_encode(1, 1, 511, 0, 376, 50000, 0, 0, 0, 0, 0))
        return vehicle.connect_url

    def on_plan(self, route, sample, mission):
        self.last_seq = max(mission.start_seq_of_stage.values())

    def on_stage(self, d):           # called before our station sends the stage's command
        if self.stage is None and not d.closed and d.source == "live" and not d.defend \
                and d.seq != self.last_seq:
            self.stage = d.seq
            ours = lambda a: int(a.command) == 181 and int(a.target_system) == 255  # noqa: E731
            sub = self.link.subscribe({"COMMAND_ACK"}, ours, from_target=False)
            threading.Thread(target=self._switch, args=(sub,), daemon=True).start()

    def _switch(self, ours):
        link = self.link
        with ours:
            ours.get(2.0)
        threading.Event().wait(self.delay)
        want = lambda a: int(a.command) == 181 and int(a.target_system) == 254  # noqa: E731
        with link.subscribe({"COMMAND_ACK"}, want, from_target=False) as sub:
            self._send(link.mav.command_long_encode(1, 1, 181, 0, 0, 1, 0, 0, 0, 0, 0))
            ack = sub.get(2.0)
        self.ack = None if ack is None else int(ack.result)
        self.done.set()

    def _send(self, msg):
        t = int(time.time() * 1e6)
        self.link.send(msg)
        self.sent.append((t, bytes(msg.get_msgbuf())))


def test_second_station_switches_the_relay_in_flight(tmp_path):
    """(a) Another station switches the relay on during an undefended stage of a real flight:
    the rebuilt stages' defended state and costs follow the vehicle's actuator log, from the
    merged log (the other station's command with its ACK, and the RELAY_STATUS reports), from
    its command alone (reports removed) and from the reports alone (our own link's log); with
    neither, the rebuild is the live record (the ACK to 254/1 is not ours)."""
    from mission import fly

    low = low_roadmap(SIMPLE)    # at 10 m (tests/lowflight.py): the same stages, a shorter climb
    route = planner.solve(low)
    st = SecondStation()
    main = tmp_path / "main.tlog"
    try:
        live = fly(low, route=route, seed=4, speedup=10, tlog=main, via=st.via, observer=st,
                   attack_policy="never", vehicle_options=FAST)
        assert st.done.wait(5.0)
    finally:
        if st.link is not None:
            st.link.close()
    assert live.completed, live.message
    assert st.stage is not None, "no undefended stage to switch in"
    assert st.ack == 0, st.ack
    seqs = [d.seq for d in live.stages]
    truth = vehicle_defended(st.vehicle.actuator_log, seqs)
    k = seqs.index(st.stage)
    assert truth[st.stage] and not live.stages[k].defend     # the vehicle had it on, live: off
    merged = merge_sent(main, st.sent, tmp_path / "merged.tlog")
    outs = [(d.path_index, d.stage, truth[d.seq], d.attack, d.detected) for d in live.stages]
    want_costs = [c for c, _ in flown_costs(route, live.edges, outs)]
    assert sum(want_costs) > sum(30.0 if d.defend else 10.0 for d in live.stages)  # S[.][NA]
    # the live record costs what the vehicle did too (issue 20): its reports showed the relay on
    assert live.cost == pytest.approx(sum(want_costs))
    assert live.stages[k].applied is True and live.stages[k].confirmed is False
    assert "cost from the vehicle-reported state" in live.stages[k].note
    for name, path in (("merged", merged),
                       ("command", without_reports(merged, tmp_path / "command.tlog")),
                       ("reports", main)):
        r = tlog_to_flight(path, low, route=route)
        assert [d.seq for d in r.stages] == seqs, name
        assert {d.seq: d.defend for d in r.stages} == truth, name
        assert [d.cost for d in r.stages] == pytest.approx(want_costs), name
        assert r.cost == pytest.approx(sum(want_costs)), name
        assert [(d.command, d.ack, d.release) for d in r.stages] == \
            [(d.command, d.ack, d.release) for d in live.stages], name
        assert output_note(r.stages[k].note).startswith("flown defended"), (name, r.stages[k].note)
        if name != "command":      # the vehicle showed our commands (before the other's switch)
            assert [d.confirmed for d in r.stages] == [d.confirmed for d in live.stages], name
        ext = [e for e in r.events if e.kind == "EXTERNAL_SWITCH"]
        if name == "reports":                 # our link never saw the other station's command
            assert not ext and "no command in the log" in r.stages[k].note
        else:
            assert [(e.seq, e.text) for e in ext] == \
                [(st.stage, f"{ON} from 254/1 {OK}: countermeasure on")], name
    bare = tlog_to_flight(without_reports(main, tmp_path / "bare.tlog"), low, route=route)
    key = lambda f: [(d.seq, d.defend, d.command, d.ack, d.release) for d in f.stages]
    # with neither the reports nor the other's command, only our decisions are known: their cost
    assert key(bare) == key(live) and all(d.applied is None for d in bare.stages)
    assert bare.cost == pytest.approx(sum(30.0 if d.defend else 10.0 for d in live.stages))
    # the rebuilt recording logs the other station's switch among its events
    conv = convert_tlog(merged, tmp_path / "merged.rrd", low, route=route)
    texts = [x["text"][0] for x in rows(conv.rrd, ent.EVENTS)]
    assert [t for t in texts if t.startswith("EXTERNAL_SWITCH")] == [
        t for t in texts if t.endswith(f": {ON} from 254/1 {OK}: countermeasure on")]
    assert len([t for t in texts if t.startswith("EXTERNAL_SWITCH")]) == 1
