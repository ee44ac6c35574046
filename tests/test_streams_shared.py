"""Stream rates on a telemetry channel shared with another ground station (issue 20).

MAVProxy as a router with QGroundControl beside it: the autopilot keeps one set of rates for the
channel, so ``fly`` reads each interval (MAV_CMD_GET_MESSAGE_INTERVAL / MESSAGE_INTERVAL) before
changing it and puts back what was there (mission.link.streams). The embedded vehicle's udpin
port with two peers is that channel (mission.vehicle.streams: one stream table for every peer).

Expected values come from the MAVLink message-interval protocol and the autopilots' sources
(ArduPilot ``GCS_MAVLINK::handle_command_get_message_interval``: MESSAGE_INTERVAL then the ACK,
-1 for a message not streaming, 0 + FAILED for an unknown one; PX4 ``get_message_interval``: 0
for a stream not configured), and rates from counting arrivals on the second link.
"""

from __future__ import annotations

import os
import queue
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil

from mission.link.connection import open_link
from mission.link.streams import StreamSpec, read_intervals, request_streams
from mission.vehicle.sim import Vehicle

try:
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
MAV = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
GET, SET = 510, 511
ACCEPTED, UNSUPPORTED, FAILED = 0, 3, 4


# ------------------------------------------------------------------ read-then-restore (unit)
class _Sub:
    def __init__(self, link, types, predicate, callback):
        self.link, self.types, self.predicate, self.callback = link, types, predicate, callback
        self.q: queue.SimpleQueue = queue.SimpleQueue()

    def offer(self, msg):
        if msg.get_type() in self.types and (self.predicate is None or self.predicate(msg)):
            (self.callback or self.q.put)(msg)

    def get(self, timeout=None):
        try:
            return self.q.get(timeout=timeout) if timeout else self.q.get_nowait()
        except queue.Empty:
            return None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.link.subs.remove(self)


class ScriptedLink:
    """What request_streams / read_intervals / restore use of a Link; the "vehicle" answers
    GET_MESSAGE_INTERVAL from ``table`` (id -> interval_us; absent: no MESSAGE_INTERVAL),
    ``lose`` (id -> how many of its answers are lost), ACK result ``get_result``; SET is
    ACCEPTED and the message then "arrives"."""

    target_system, target_component, autopilot_name = 1, 1, "ArduPilot"

    def __init__(self, table, *, lose=None, get_result=ACCEPTED, ack_first=False):
        self.table, self.lose = dict(table), dict(lose or {})
        self.get_result, self.ack_first = get_result, ack_first
        self.mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.subs: list[_Sub] = []
        self.sent: list = []

    def subscribe(self, types, predicate=None, *, callback=None):
        sub = _Sub(self, set([types] if isinstance(types, str) else types), predicate, callback)
        self.subs.append(sub)
        return sub

    def _deliver(self, msg):
        for sub in list(self.subs):
            sub.offer(msg)

    def send(self, msg):
        self.sent.append(msg)
        mid = int(msg.param1)
        if msg.command == GET:
            if self.lose.get(mid, 0) > 0:
                self.lose[mid] -= 1
                return
            out = [MAV.message_interval_encode(mid, self.table[mid])] if mid in self.table else []
            ack = MAV.command_ack_encode(GET, self.get_result, 0, 0, 255, 190)
            out = [ack] + out if self.ack_first else out + [ack]
        else:
            out = [MAV.command_ack_encode(SET, ACCEPTED, 0, 0, 255, 190)]
            if msg.param2 > 0:
                out.append({33: MAV.global_position_int_encode(0, 1, 1, 0, 0, 0, 0, 0, 0),
                            42: MAV.mission_current_encode(0), 1: MAV.sys_status_encode(
                                *([0] * 13))}[mid])
        for m in out:
            self._deliver(m)

    def commands(self, command):
        return [(int(m.param1), m.param2, m.confirmation) for m in self.sent if m.command == command]


SPECS = [StreamSpec(33, 10.0), StreamSpec(42, 10.0), StreamSpec(1, 1.0, False)]


@pytest.mark.parametrize("ack_first", [False, True])   # ArduPilot / PX4 order, and the other one
def test_restore_puts_back_what_was_read_and_the_default_only_where_nothing_was(ack_first):
    link = ScriptedLink({33: 500000, 42: -1, 1: 0}, ack_first=ack_first)
    rep = request_streams(link, SPECS, ack_timeout=0.2, retries=1, arrival_timeout=0.5)
    assert rep.changed == (33, 42, 1) and rep.before == {33: 500000, 42: -1, 1: 0}
    assert [m.command for m in link.sent[:3]] == [GET] * 3        # all read, in one burst, first
    rep.restore(link)
    restored = {mid: us for mid, us, _ in link.commands(SET)[3:]}
    assert restored == {33: 500000, 42: -1, 1: 0}                # 0 only where the read said 0
    assert len(rep.notes) == 1 and "SYS_STATUS (1)" in rep.notes[0] and "0 (not available)" in rep.notes[0]


def test_a_lost_answer_is_asked_again_and_an_unread_interval_goes_to_the_default():
    link = ScriptedLink({33: 200000, 42: 1000000}, lose={42: 1, 1: 99})
    t0 = time.monotonic()
    before, unread = read_intervals(link, [33, 42, 1], timeout=0.15, retries=2)
    assert time.monotonic() - t0 < 0.15 * 3 + 0.3
    assert before == {33: 200000, 42: 1000000} and set(unread) == {1}
    gets = link.commands(GET)
    assert (42, 0.0, 1) in gets and (33, 0.0, 1) not in gets     # re-sent, confirmation + 1
    assert sorted(c for mid, _, c in gets if mid == 1) == [0, 1, 2]
    rep = request_streams(ScriptedLink({33: 200000}, lose={42: 99}), SPECS[:2], ack_timeout=0.05,
                          retries=0, arrival_timeout=0.3)
    assert rep.restore_interval(33) == 200000 and rep.restore_interval(42) == 0
    assert rep.notes == ("MISSION_CURRENT (42): its interval could not be read (no MESSAGE_INTERVAL "
                         "answer); set back to the autopilot's default (interval 0) at the end",)


def test_a_vehicle_refusing_get_message_interval_costs_one_round_trip():
    link = ScriptedLink({}, get_result=UNSUPPORTED)              # firmware without the command
    t0 = time.monotonic()
    before, unread = read_intervals(link, [33, 42], timeout=0.5, retries=2)
    assert time.monotonic() - t0 < 0.2 and before == {}
    assert len(link.commands(GET)) == 2                           # not re-sent
    assert unread == {33: "GET_MESSAGE_INTERVAL UNSUPPORTED", 42: "GET_MESSAGE_INTERVAL UNSUPPORTED"}


# ------------------------------------------------------------------ the embedded vehicle's answers
def _get(link, msg_id, timeout=1.0):
    """(MESSAGE_INTERVAL.interval_us or None, ACK result, which came first)."""
    order = []
    with link.subscribe({"MESSAGE_INTERVAL", "COMMAND_ACK"},
                        lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == msg_id
                        or m.get_type() == "COMMAND_ACK" and m.command == GET) as sub:
        link.send(link.mav.command_long_encode(link.target_system, link.target_component, GET, 0,
                                               msg_id, 0, 0, 0, 0, 0, 0))
        end = time.monotonic() + timeout
        while time.monotonic() < end and not any(m.get_type() == "COMMAND_ACK" for m in order):
            m = sub.get(0.05)
            if m is not None:
                order.append(m)
        time.sleep(0.02)
        while (m := sub.get(0)) is not None:
            order.append(m)
    iv = next((m.interval_us for m in order if m.get_type() == "MESSAGE_INTERVAL"), None)
    ack = next((m.result for m in order if m.get_type() == "COMMAND_ACK"), None)
    return iv, ack, order[0].get_type() if order else None


def _set(link, msg_id, interval_us):
    with link.subscribe({"COMMAND_ACK"}, lambda a: a.command == SET) as sub:
        link.send(link.mav.command_long_encode(link.target_system, link.target_component, SET, 0,
                                               msg_id, interval_us, 0, 0, 0, 0, 0))
        ack = sub.get(1.0)
    assert ack is not None and ack.result == ACCEPTED


def test_embedded_ardupilot_answers_get_message_interval_as_arducopter():
    with Vehicle("udpin:127.0.0.1:0", speedup=5, boot_seconds=0.0) as v, open_link(v.connect_url) as link:
        assert _get(link, 33) == (-1, ACCEPTED, "MESSAGE_INTERVAL")    # streams off: "disabled"
        assert _get(link, 0)[:2] == (1000000, ACCEPTED)                # HEARTBEAT 1 Hz (vehicle time)
        assert _get(link, 12345)[:2] == (0, FAILED)                    # unknown: "not available"
        _set(link, 33, 333333)
        assert _get(link, 33)[:2] == (333000, ACCEPTED)                # whole ms, as ArduPilot
        link.send(link.mav.request_data_stream_encode(1, 1, 2, 4, 1))  # EXTENDED_STATUS at 4 Hz
        time.sleep(0.1)
        assert _get(link, 42)[:2] == (250000, ACCEPTED)                # the group's rate
        _set(link, 33, -1)
        assert _get(link, 33)[:2] == (-1, ACCEPTED)


def test_embedded_px4_answers_get_message_interval_as_px4():
    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=1, boot_seconds=0.0) as v, \
            open_link(v.connect_url) as link:
        assert _get(link, 33) == (100000, ACCEPTED, "MESSAGE_INTERVAL")  # streams by default, 10 Hz
        assert _get(link, 376)[:2] == (0, ACCEPTED)                      # not configured
        assert _get(link, 12345)[:2] == (0, ACCEPTED)
        _set(link, 33, -1)
        assert _get(link, 33)[:2] == (0, ACCEPTED)                       # stopped = not configured


# ------------------------------------------------------------------ two ground stations, one channel
class Arrivals:
    """Arrival times of some messages on a link (reader thread), and their rate in a window."""

    def __init__(self, link, types):
        self.times: dict[str, list[float]] = {t: [] for t in types}
        self._sub = link.subscribe(set(types), callback=self._seen)

    def _seen(self, msg):
        self.times[msg.get_type()].append(time.monotonic())

    def rate(self, mtype, t0, t1):
        n = sum(t0 <= t < t1 for t in self.times[mtype])
        return n / (t1 - t0)

    def close(self):
        self._sub.close()


def _second_gcs(v):
    """QGroundControl beside fly, through the router: its own component id (ACKs to it are not
    fly's), the same channel."""
    return open_link(v.connect_url, source_system=255, source_component=191)


def test_two_ground_stations_request_and_restore_on_one_link_the_other_keeps_its_rate():
    with Vehicle("udpin:127.0.0.1:0", speedup=1, boot_seconds=0.0) as v, _second_gcs(v) as qgc:
        _set(qgc, 33, 500000)                                    # QGC: GLOBAL_POSITION_INT 2 Hz
        seen = Arrivals(qgc, ["GLOBAL_POSITION_INT", "MISSION_CURRENT"])
        time.sleep(0.3)
        t0 = time.monotonic()
        time.sleep(2.0)
        before = seen.rate("GLOBAL_POSITION_INT", t0, time.monotonic())
        with open_link(v.connect_url) as gcs:                   # fly's link, 255/190
            rep = request_streams(gcs, [StreamSpec(33, 10.0), StreamSpec(42, 10.0)])
            assert rep.before == {33: 500000, 42: -1}
            t1 = time.monotonic()
            time.sleep(1.0)
            during = seen.rate("GLOBAL_POSITION_INT", t1, time.monotonic())
            rep.restore(gcs)
        time.sleep(0.3)
        t2 = time.monotonic()
        time.sleep(2.0)
        after = seen.rate("GLOBAL_POSITION_INT", t2, time.monotonic())
        current_after = seen.rate("MISSION_CURRENT", t2, time.monotonic())
        seen.close()
        print(f"GLOBAL_POSITION_INT on the second link: {before:.2f} Hz before, {during:.2f} Hz "
              f"during, {after:.2f} Hz after; MISSION_CURRENT after {current_after:.2f} Hz")
        assert 1.5 <= before <= 2.5 and 8.0 <= during <= 12.0 and 1.5 <= after <= 2.5
        assert current_after == 0 and _get(qgc, 42)[0] == -1     # set by nobody: off again
        assert _get(qgc, 33)[0] == 500000


def test_fly_ends_with_the_other_ground_stations_rates_as_they_were():
    """The real ``fly`` on the embedded vehicle (connect=), a second GCS on the same channel
    that set GLOBAL_POSITION_INT to 2 Hz and ATTITUDE to 4 Hz before; rates in vehicle time
    (the vehicle runs requested intervals at its speed-up, as SITL)."""
    from mission import fly

    speedup = 10
    rm = low_roadmap(ROOT / "missions" / "simple.json")
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    with Vehicle("udpin:127.0.0.1:0", speedup=speedup, home=home, **FAST) as v, _second_gcs(v) as qgc:
        _set(qgc, 33, 500000)                                     # 2 Hz
        _set(qgc, 30, 250000)                                     # ATTITUDE 4 Hz: fly leaves it
        seen = Arrivals(qgc, ["GLOBAL_POSITION_INT", "ATTITUDE", "MISSION_CURRENT", "SYS_STATUS"])
        time.sleep(0.3)
        t0 = time.monotonic()
        time.sleep(1.5)
        t1 = time.monotonic()
        r = fly(rm, seed=1, connect=v.connect_url, timeout=60)
        t2 = time.monotonic()
        time.sleep(0.3)
        t3 = time.monotonic()
        time.sleep(1.5)
        t4 = time.monotonic()
        seen.close()
        sim = lambda mtype, a, b: seen.rate(mtype, a, b) / speedup   # noqa: E731
        mid = (t1 + t2) / 2
        rates = {"before": sim("GLOBAL_POSITION_INT", t0, t1),
                 "during": sim("GLOBAL_POSITION_INT", mid - 0.5, mid + 0.5),
                 "after": sim("GLOBAL_POSITION_INT", t3, t4),
                 "ATTITUDE before": sim("ATTITUDE", t0, t1), "ATTITUDE after": sim("ATTITUDE", t3, t4),
                 "MISSION_CURRENT after": sim("MISSION_CURRENT", t3, t4),
                 "SYS_STATUS after": sim("SYS_STATUS", t3, t4)}
        print("second link, Hz of vehicle time:", {k: round(x, 2) for k, x in rates.items()},
              f"sortie {t2 - t1:.1f} s wall")
        reads = {m: _get(qgc, m)[0] for m in (33, 30, 42, 1, 376)}
    assert r.completed, r.message
    assert 1.6 <= rates["before"] <= 2.4 and 1.6 <= rates["after"] <= 2.4
    assert rates["during"] >= 4.0                                 # fly's 10 Hz (50 Hz wall cap)
    assert 3.4 <= rates["ATTITUDE before"] <= 4.6 and 3.4 <= rates["ATTITUDE after"] <= 4.6
    assert rates["MISSION_CURRENT after"] == 0 and rates["SYS_STATUS after"] == 0
    assert reads == {33: 500000, 30: 250000, 42: -1, 1: -1, 376: -1}  # set by nobody: default (off)
