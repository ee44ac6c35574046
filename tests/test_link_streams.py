"""The link behaves like a ground station: it asks for the streams a sortie reads, checks they
arrive, falls back to REQUEST_DATA_STREAM, names what is missing, and restores what it changed
(to what was read before; tests/test_streams_shared.py has two ground stations on one channel);
a switch is confirmed by the vehicle's own report of the output (mission.link.output_watch).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil

from mission.link.items import Actuator
from mission.flight.session import open_vehicle_link
from mission.link.connection import open_link
from mission.link.streams import StreamSpec, flight_streams, request_streams
from mission.link.output_watch import OutputWatch
from mission.vehicle.sim import Vehicle
from planner.errors import LinkError

try:
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
MAV = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


class FakeAutopilot:
    """A loopback vehicle that streams nothing, refuses or ignores SET_MESSAGE_INTERVAL, and
    (``data_streams``) starts GLOBAL_POSITION_INT / MISSION_CURRENT on REQUEST_DATA_STREAM."""

    def __init__(self, *, interval_result: int | None, data_streams: bool):
        self.interval_result, self.data_streams = interval_result, data_streams
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.peer = None
        self.streaming: set[int] = set()
        self.received: list = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def send(self, msg):
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)

    def run(self):
        next_hb = 0.0
        while not self.stop.is_set():
            try:
                data, self.peer = self.sock.recvfrom(2048)
                for m in self.mav.parse_buffer(data) or []:
                    self.handle(m)
            except socket.timeout:
                pass
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.2
                self.send(self.mav.heartbeat_encode(2, 3, 1, 0, 3))
            if 6 in self.streaming:
                self.send(self.mav.global_position_int_encode(0, 1, 1, 0, 0, 0, 0, 0, 0))
            if 2 in self.streaming:
                self.send(self.mav.mission_current_encode(0))

    def handle(self, m):
        self.received.append(m)
        if m.get_type() == "COMMAND_LONG" and m.command == 511 and self.interval_result is not None:
            self.send(self.mav.command_ack_encode(511, self.interval_result, 0, 0, 255, 190))
        elif m.get_type() == "REQUEST_DATA_STREAM" and self.data_streams and m.start_stop:
            self.streaming.add(int(m.req_stream_id))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


NEEDED = [StreamSpec(33, 10.0, True, "positions"), StreamSpec(42, 10.0, True, "stages")]


def test_fallback_to_request_data_stream_when_the_interval_is_refused():
    with FakeAutopilot(interval_result=3, data_streams=True) as fake:   # 3 = UNSUPPORTED
        with open_link(f"udpout:127.0.0.1:{fake.port}") as link:
            rep = request_streams(link, NEEDED, ack_timeout=0.2, retries=0, arrival_timeout=2.0)
        asked = {int(m.req_stream_id) for m in fake.received if m.get_type() == "REQUEST_DATA_STREAM"}
    assert asked == {2, 6}                       # EXTENDED_STATUS (MISSION_CURRENT), POSITION
    assert [(s.name, s.method, s.ack, s.arrived) for s in rep.streams] == [
        ("GLOBAL_POSITION_INT", "data_stream", "UNSUPPORTED", True),
        ("MISSION_CURRENT", "data_stream", "UNSUPPORTED", True)]
    assert rep.changed == ()                     # nothing to restore


def test_a_required_stream_that_never_arrives_is_a_one_line_error_naming_it():
    with FakeAutopilot(interval_result=0, data_streams=False) as fake:  # ACCEPTED, sends nothing
        with open_link(f"udpout:127.0.0.1:{fake.port}") as link:
            t0 = time.monotonic()
            with pytest.raises(LinkError) as info:
                request_streams(link, NEEDED, ack_timeout=0.2, arrival_timeout=0.6)
            assert time.monotonic() - t0 < 3.0
            time.sleep(0.1)
        restored = [m for m in fake.received if m.get_type() == "COMMAND_LONG" and m.command == 511
                    and m.param2 == 0]
    text = str(info.value)
    assert "\n" not in text and "GLOBAL_POSITION_INT (33)" in text and "MISSION_CURRENT" in text
    assert "ACCEPTED" in text and "positions" in text
    # what we changed, set back; to the default (0): GET_MESSAGE_INTERVAL is never answered here
    assert sorted(int(m.param1) for m in restored) == [33, 42]


def test_vehicle_streams_at_the_requested_rate_and_restore_puts_back_what_was_read():
    with Vehicle("udpin:127.0.0.1:0", speedup=1, boot_seconds=0.0) as v:
        # opened as fly opens the embedded vehicle: a HEARTBEAT asked for, not waited up to 1 s for
        with open_vehicle_link(v.connect_url, None, None, poke=True) as link:
            rep = request_streams(link, [StreamSpec(376, 20.0, True, "relay")])
            assert rep.arrived(376) and rep.changed == (376,)
            assert rep.before == {376: -1} and rep.notes == ()   # read first: ArduPilot's "off"
            with link.subscribe({"RELAY_STATUS"}) as sub:
                t0 = time.monotonic()
                n = 0
                while time.monotonic() - t0 < 1.0:
                    n += sub.get(0.2) is not None
            assert 12 <= n <= 28                       # ~20 Hz
            rep.restore(link)
            time.sleep(0.3)
            assert link.wait("RELAY_STATUS", timeout=0.5) is None   # off again (-1, as read)


def test_flight_streams_follow_the_countermeasure_kind():
    ids = lambda a: {s.msg_id for s in flight_streams(a)}  # noqa: E731
    assert ids(Actuator("relay", 0, 1, 0)) == {33, 42, 1, 376}
    assert ids(Actuator("servo", 9, 1900, 1100)) == {33, 42, 1, 36}
    assert ids(Actuator("actuator", 1, 1, -1)) == {33, 42, 1, 36, 375}
    assert 46 not in ids(Actuator("relay", 0, 1, 0))  # MISSION_ITEM_REACHED is never asked for


# --------------------------------------------------------------------------- output watch
def _relay(on, present=1):
    return MAV.relay_status_encode(0, on, present)


def test_output_watch_relay_confirms_the_first_report_in_the_stage():
    w = OutputWatch(Actuator("relay", 1, 1, 0))
    w.feed(_relay(0b00, 0b11), now=1.0)
    w.feed(_relay(0b10, 0b11), now=2.0)
    w.feed(_relay(0b01, 0b11), now=3.0)          # relay 0 changed, relay 1 off
    w.feed(_relay(0b10, 0b01), now=3.5)          # relay 1 not present: ignored
    assert w.confirm(True, 1.5) == 2.0 and w.confirm(True, 2.5) is None
    assert w.confirm(False, 0.0) == 1.0 and w.confirm(False, 2.5) == 3.0
    assert w.confirm(True, 1.5, end=1.9) is None and w.reports == 3


def test_output_watch_servo_and_px4_actuator_channel():
    servo = OutputWatch(Actuator("servo", 9, 1900, 1100))
    raw = lambda ch, pwm: MAV.servo_output_raw_encode(0, 0, *([1500] * 8), *(  # noqa: E731
        [pwm if c == ch else 0 for c in range(9, 17)]))
    servo.feed(raw(9, 1880), now=1.0)
    servo.feed(raw(9, 1110), now=2.0)
    assert servo.confirm(True, 0.0) == 1.0 and servo.confirm(False, 1.5) == 2.0
    unmapped = OutputWatch(Actuator("actuator", 1, 1, -1), channel=None)
    assert not unmapped.can_confirm and unmapped.types == frozenset()
    act = OutputWatch(Actuator("actuator", 1, 1, -1), channel=6)
    vals = [900.0] * 32
    vals[5] = 2000.0
    act.feed(MAV.actuator_output_status_encode(0, 8, vals), now=1.0)
    vals[5] = 1000.0
    act.feed(MAV.actuator_output_status_encode(0, 8, vals), now=2.0)
    act.feed(MAV.actuator_output_status_encode(0, 5, vals), now=3.0)   # only 5 outputs
    assert act.confirm(True, 0.0) == 1.0 and act.confirm(False, 0.0) == 2.0 and act.reports == 2


# ----------------------------------------------------------------------------- flights
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)


@pytest.mark.parametrize("name,seed", [("simple", 1), ("sparse10", 2), ("timevarying", 4),
                                       ("two-detections", 5)])
def test_embedded_ardupilot_flights_every_stage_switched_and_confirmed(name, seed):
    from mission import fly

    # the shipped roadmap at 10 m (tests/lowflight.py): its stages, a shorter climb and descent
    r = fly(low_roadmap(ROOT / "missions" / f"{name}.json"), seed=seed, speedup=15,
            vehicle_options=FAST)
    assert r.completed, r.message
    assert r.stages and all(d.confirmed for d in r.stages), [
        (d.stage, d.defend, d.confirmed, d.note) for d in r.stages]
    live = [d.switch_latency for d in r.stages if d.switch_latency == d.switch_latency]
    assert live and all(0 <= x < 0.5 for x in live)
    kinds = [e.kind for e in r.events]
    assert "STREAMS" in kinds and "UNCONFIRMED" not in kinds
    # the vehicle's actuator log agrees with every confirmed stage's commanded state
    log = r.vehicle_log["actuator_log"]
    assert any(rec["value"] == 1.0 for rec in log) == any(d.defend for d in r.stages)


def test_cli_fly_connect_accepts_a_fixed_attacker(tmp_path):
    """--attack-edge / --attack-policy with --connect: the attacker plays on the GCS side."""
    with Vehicle("tcpin:127.0.0.1:0", speedup=40, **FAST) as v:
        p = subprocess.run([sys.executable, "-m", "mission.cli", "fly", str(ROOT / "missions" / "simple.json"),
                            "--connect", f"tcp:127.0.0.1:{v.port}", "--seed", "1", "--attack-edge", "S,T",
                            "--attack-policy", "always", "--json", "--timeout", "60"],
                           cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert p.returncode in (0, 1), p.stderr
    out = json.loads(p.stdout)
    assert out["attacker"].startswith("fixed") or "S" in json.dumps(out["attack_set"]), out["attacker"]
    st = [s for s in out["stages"] if tuple(s["edge"]) == ("S", "T")]
    assert st, "seed 1 flies S-T"
    # "always" attacks every stage of S-T until the first detection (the stopping state)
    first = next((i for i, s in enumerate(st) if s["detected"]), len(st) - 1)
    assert all(s["attack"] for s in st[:first + 1])
    assert not any(s["attack"] for s in out["stages"] if tuple(s["edge"]) != ("S", "T"))
    assert "applies to the embedded vehicle only" not in p.stderr
