"""Commands that survive lost ACKs, and an airborne vehicle never just abandoned (issue 20).

The embedded ArduCopter behind a loopback UDP proxy that drops chosen COMMAND_ACKs: the first
send of a command works on the vehicle, its ACK never arrives, the re-send (confirmation 1) is
answered as real ArduCopter answers it ("Takeoff: already flying": FAILED), and the ground must
believe the vehicle's own state (its HEARTBEAT, its position) over that answer. A sortie that
must end while the vehicle is armed leaves it switched off and returning, and says so.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil

from mission import fly
from mission.vehicle.sim import Vehicle
from planner.route import solve

try:
    from lossproxy import LossProxy
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lossproxy import LossProxy
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(90)

SIMPLE = Path(__file__).resolve().parents[1] / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
TAKEOFF, ARM, SET_MODE = 22, 400, 176


class DropAcks(LossProxy):
    """Drops the first ``n`` COMMAND_ACKs of each command in ``drop`` on their way down (and
    the first ``n`` sends of each command in ``drop_up`` on their way up)."""

    def __init__(self, vehicle_port: int, drop: dict[int, int], drop_up: dict[int, int] | None = None):
        self.left = dict(drop)
        self.left_up = dict(drop_up or {})
        self.dropped: list[tuple[int, int]] = []
        self._parser = mavutil.mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        super().__init__(vehicle_port)

    def _send(self, direction: str, data: bytes) -> None:
        mtype, left = ("COMMAND_LONG", self.left_up) if direction == "up" else ("COMMAND_ACK", self.left)
        if left:
            try:
                msgs = self._parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - not ours to judge: forward
                msgs = []
            for m in msgs:
                if m.get_type() == mtype and left.get(int(m.command), 0) > 0:
                    left[int(m.command)] -= 1
                    self.dropped.append((int(m.command), int(m.result) if direction == "down" else -1))
                    return
        super()._send(direction, data)


@pytest.fixture(scope="module")
def route():
    return solve(low_roadmap(SIMPLE))


def test_lost_takeoff_and_arm_acks_do_not_abort_the_flight(route):
    """The takeoff's and the arm's ACKs lost: the re-sent takeoff is FAILED ('already
    flying'), yet the vehicle is airborne, so the sortie goes on and completes; the record
    says what happened (ACK_LOST)."""
    proxies = []

    def via(vehicle):
        proxies.append(DropAcks(vehicle.port, {TAKEOFF: 1, ARM: 1}))
        return proxies[0].url

    try:
        r = fly(route.roadmap, route=route, seed=1, speedup=10, via=via, vehicle_options=FAST,
                timeout=60)
    finally:
        for p in proxies:
            p.close()
    assert (TAKEOFF, 0) in proxies[0].dropped and (ARM, 0) in proxies[0].dropped
    assert r.completed, r.message
    lost = [e.text for e in r.events if e.kind == "ACK_LOST"]
    assert lost and "MAV_CMD_NAV_TAKEOFF" in lost[0] and "re-send" in lost[0]
    assert "already flying" in lost[0] or "airborne" in lost[0]
    assert any("already flying" in e.text for e in r.events if e.kind in ("ACK_LOST", "STATUSTEXT"))


def test_a_lost_takeoff_command_that_ardu_copter_answers_by_disarming(route):
    """The takeoff command itself lost: ArduCopter waits armed on the ground, disarms by
    itself after DISARM_DELAY (10 s of vehicle time, before the re-send at x10), and answers the
    re-sent takeoff FAILED; the sortie sees it disarmed, arms again and takes off, and the
    flight completes (flightlogs/arducopter-6)."""
    proxies, vev = [], []

    def via(vehicle):
        proxies.append(DropAcks(vehicle.port, {}, {TAKEOFF: 1}))
        vev.append(vehicle)
        return proxies[0].url

    try:
        r = fly(route.roadmap, route=route, seed=1, speedup=10, via=via, vehicle_options=FAST,
                timeout=60)
        log = vev[0].event_log
    finally:
        for p in proxies:
            p.close()
    assert (TAKEOFF, -1) in proxies[0].dropped
    assert r.completed, r.message
    assert any(e.kind == "DISARMED" and e.text == "DISARM_DELAY" for e in log)
    retry = [e.text for e in r.events if e.kind == "TAKEOFF_RETRY"]
    assert len(retry) == 1 and "disarmed itself" in retry[0]
    kinds = [e.kind for e in r.events]
    assert kinds.count("ARMED") == 2 and "INCOMPLETE" not in kinds


def test_an_armed_vehicle_is_told_to_return_when_the_sortie_gives_up(route):
    """A sortie that times out in the air: countermeasure off, RTL (``on_abort`` default),
    and the message says what was done and what the vehicle reported; ``on_abort="land"``
    lands where it is."""
    for on_abort, mode in (("rtl", "RTL"), ("land", "LAND")):
        rm = route.roadmap
        home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
        with Vehicle("udpin:127.0.0.1:0", speedup=10, home=home, **FAST) as v:
            r = fly(rm, route=route, seed=1, connect=v.connect_url, timeout=2.5,
                    on_abort=on_abort)
            st = v.state()
        assert not r.completed and "timed out" in r.message
        assert st.mode == mode and st.armed, st
        assert f"{mode}" in r.message and "countermeasure off" in r.message, r.message
        assert "vehicle reports mode " + mode in r.message, r.message
        assert [e.kind for e in r.events].count("ABORT") == 1
        assert st.actuators["relay"][0] == 0.0          # the countermeasure was left off
