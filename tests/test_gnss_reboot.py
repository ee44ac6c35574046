"""Issue 20: a second GNSS receiver needs a reboot on ArduPilot, and ``fly --countermeasure
gnss-crosscheck`` reboots the autopilot when (and only when) it needs one.

Reference behaviour (field notes, ArduCopter 4.7 SITL; ArduPilot source): ``SIM_GPS2_ENABLE`` /
``GPS2_TYPE`` set live take effect only after a reboot, and until then arming is refused for as
long as one retries (``AP_Arming``: "Arm: GPS 2 still configuring this GPS", ``AP_GPS``: "GPS 2:
was not found"); ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` param1 = 1 is ACCEPTED (FAILED while
armed, ``GCS_MAVLINK::handle_preflight_reboot``), the link goes quiet and comes back (TCP:
reconnect), parameters and the mission are kept, stream rates are not. Checked here on the
embedded ArduPilot personality (which reboots like that) and through the ground side
(:func:`mission.link.reboot.reboot`, the sortie, the CLI).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"

import pytest

from mission import fly
from mission.link.command import arm, request_message, send_command
from mission.link.connection import open_link
from mission.link.param import set_param
from mission.link.reboot import reboot
from mission.link.streams import StreamSpec, request_streams
from mission.vehicle.gnss import GPS2_NOT_FOUND
from mission.vehicle.params import param_table
from mission.vehicle.sim import Vehicle
from planner.errors import CommandError
from planner.roadmap import load_roadmap
from planner.route import solve

try:
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(90)

ROOT = os.path.join(os.path.dirname(__file__), "..")
SIMPLE = os.path.join(ROOT, "missions", "simple.json")
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
GNSS = {"seed": 4}
SECOND = {"SIM_GPS2_ENABLE": 1.0, "GPS2_TYPE": 1.0}


@pytest.fixture(scope="module")
def low_route():
    return solve(low_roadmap(SIMPLE))


def home_of(route):
    rm = route.roadmap
    return float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2])


def heard(link, msg_id: int, name: str, wait: float = 0.3) -> bool:
    """Whether the vehicle sends ``name`` when asked once (MAV_CMD_REQUEST_MESSAGE)."""
    with link.subscribe({name}) as sub:
        request_message(link, msg_id, timeout=0.5)
        return sub.get(wait) is not None


def streaming(link, name: str, seconds: float = 0.4) -> bool:
    return link.wait(name, timeout=seconds) is not None


def kinds(result):
    return [e["kind"] for e in result.vehicle_log["event_log"]]


def param_history(result):
    out: dict[str, list[float]] = {}
    for e in result.vehicle_log["event_log"]:
        if e["kind"] == "PARAM":
            name, value = e["text"].split("=")
            out.setdefault(name, []).append(float(value))
    return out


# ------------------------------------------------------------------- the vehicle (d)
def test_live_receiver_refuses_arming_until_a_reboot_then_flies():
    with Vehicle("udpin:127.0.0.1:0", speedup=10, gnss=GNSS, **FAST) as v:
        link = open_link(v.connect_url)
        try:
            for name, value in SECOND.items():
                set_param(link, name, value)
            assert not heard(link, 124, "GPS2_RAW")                  # not found: none
            t0 = time.monotonic()
            with pytest.raises(CommandError, match="GPS 2"):         # (the last text it heard)
                arm(link, retry_interval=0.1, prearm_timeout=1.0)   # for as long as one retries
            assert time.monotonic() - t0 < 3.0
            end = time.monotonic() + 1.0
            while not set(GPS2_NOT_FOUND) <= set(link.statustexts) and time.monotonic() < end:
                time.sleep(0.01)
            assert set(GPS2_NOT_FOUND) <= set(link.statustexts)   # both, at every attempt
            assert not v.state().armed
            r = reboot(link)
            assert r.link is link and not r.reopened and v.reboots == 1
            assert heard(link, 124, "GPS2_RAW")                      # found at boot
            assert arm(link, retry_interval=0.1, prearm_timeout=5.0).ok
            ack = send_command(link, 246, [1], check=False)          # refused while armed
            assert ack.result.wire_name == "MAV_RESULT_FAILED" and v.reboots == 1
            assert link.wait("HEARTBEAT", lambda m: m.base_mode & 128, timeout=1.0) is not None
            with pytest.raises(CommandError, match="is armed"):      # known armed: not even sent
                reboot(link)
            assert v.reboots == 1
        finally:
            link.close()
        assert v.errors == []


def test_receiver_off_is_live_and_arming_works_again():
    """GPS2_TYPE 0 switches the instance off at once (no reboot to remove it)."""
    with Vehicle("udpin:127.0.0.1:0", speedup=10, gnss=GNSS, params=SECOND, **FAST) as v:
        link = open_link(v.connect_url)
        try:
            assert heard(link, 124, "GPS2_RAW")
            set_param(link, "GPS2_TYPE", 0.0)
            assert not heard(link, 124, "GPS2_RAW")
            assert arm(link, retry_interval=0.1, prearm_timeout=5.0).ok
        finally:
            link.close()
    assert v.reboots == 0


@pytest.mark.parametrize("kind", ["udpin", "tcpin"])
def test_reboot_keeps_stored_state_and_resets_volatile_state(kind):
    from mission.link.items import build_mission
    from mission.link.mission_transfer import download, upload

    route = solve(load_roadmap(SIMPLE))
    mission = build_mission(route.roadmap, route.sample(__import__("numpy").random.default_rng(1)))
    with Vehicle(f"{kind}:127.0.0.1:0", speedup=10, gnss=GNSS, home=home_of(route), **FAST) as v:
        link = open_link(v.connect_url)
        try:
            upload(link, mission, verify=True)
            before = v.mission()
            set_param(link, "WPNAV_SPEED", 750.0)
            request_streams(link, [StreamSpec(24, 5.0, True)], arrival_timeout=1.0)
            assert streaming(link, "GPS_RAW_INT")
            r = reboot(link)
            link = r.link
            assert r.reopened == (kind == "tcpin") and v.reboots == 1
            assert 0.25 <= r.quiet < 2.0 and r.seconds < 5.0, r
            statuses = [e for e in v.event_log if e.kind in ("REBOOT", "BOOT")]
            assert [e.kind for e in statuses] == ["REBOOT", "BOOT"]
            assert link.system_status == 3                          # STANDBY again
            assert not streaming(link, "GPS_RAW_INT")                # rates back to the defaults
            assert v.params["WPNAV_SPEED"] == 750.0                  # stored
            assert v.mission() == before                             # stored
            assert len(download(link)) == len(before)             # and downloads as before
        finally:
            link.close()
        assert v.errors == []


def test_lost_ack_reboots_once():
    with Vehicle("udpin:127.0.0.1:0", speedup=10, **FAST) as v:
        dropped = []
        send_ack = v._commands._ack

        def ack(peer, command, result):              # the ACCEPTED ACK of the reboot is lost
            if command == 246 and not dropped:
                dropped.append(result)
                return
            send_ack(peer, command, result)

        v._commands._ack = ack
        link = open_link(v.connect_url)
        try:
            r = reboot(link, ack_timeout=1.0)
        finally:
            link.close()
        assert dropped == [0] and r.ack_lost and r.attempts == 1 and v.reboots == 1


def test_px4_personality_keeps_no_reboot():
    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=10, **FAST) as v:
        link = open_link(v.connect_url)
        try:
            ack = send_command(link, 246, [1], check=False)
        finally:
            link.close()
    assert ack.result.wire_name == "MAV_RESULT_UNSUPPORTED" and v.reboots == 0


# ------------------------------------------------------------------- sorties (a), (c)
@pytest.fixture(scope="module")
def rebooted_flight(low_route):
    return fly(low_route.roadmap, route=low_route, seed=1, speedup=10,
               countermeasure="gnss-crosscheck", attack_edge=("S", "T"), attack_policy="always",
               vehicle_options=dict(FAST))


def test_crosscheck_reboots_once_for_the_receiver_and_flies(rebooted_flight):
    r = rebooted_flight
    assert r.completed, r.message
    told = [e for e in r.events if e.kind == "REBOOT"]
    assert len(told) == 1
    assert "SIM_GPS2_ENABLE 1 and GPS2_TYPE 1" in told[0].text and "reboot" in told[0].text
    k = kinds(r)
    assert k.count("REBOOT") == 1 and k.count("BOOT") == 1
    log = [e["text"] if e["kind"] == "PARAM" else e["kind"] for e in r.vehicle_log["event_log"]]
    # set, rebooted, back, and only then the upload and the flight
    assert (log.index("SIM_GPS2_ENABLE=1") < log.index("GPS2_TYPE=1") < log.index("REBOOT")
            < log.index("BOOT") < log.index("MISSION_UPLOADED") < log.index("ARMED"))
    detected = [d for d in r.stages if d.detected]
    assert detected and r.detections == len(detected)         # the cross-check measured them
    assert "MITIGATED" in [e.kind for e in r.events]
    table = param_table("ardupilot")
    for name, values in param_history(r).items():              # all put back, no second reboot
        assert values[-1] == pytest.approx(table[name], abs=1e-12), (name, values)
    assert all(c.ok for c in r.countermeasure_changes)
    cm_line = [e.text for e in r.events if e.kind == "COUNTERMEASURE"][0]
    assert "no second reboot" in cm_line


def test_receiver_at_boot_is_not_rebooted(low_route):
    r = fly(low_route.roadmap, route=low_route, seed=1, speedup=10,
            countermeasure="gnss-crosscheck", attack_edge=("S", "T"), attack_policy="always",
            vehicle_options=dict(FAST, params=SECOND))
    assert r.completed, r.message
    assert "REBOOT" not in [e.kind for e in r.events] and "REBOOT" not in kinds(r)
    assert "GPS2_TYPE" not in param_history(r) and "SIM_GPS2_ENABLE" not in param_history(r)
    assert r.detections >= 1


def test_tcp_link_is_reconnected_and_the_sortie_goes_on(low_route):
    """A vehicle on TCP (as SITL's port 5760): its port closes at the reboot, the sortie
    reconnects and flies on the new link."""
    with Vehicle("tcpin:127.0.0.1:0", speedup=10, home=home_of(low_route), gnss=GNSS,
                 booked_detection=False, **FAST) as v:
        r = fly(low_route.roadmap, route=low_route, seed=1, connect=v.connect_url,
                countermeasure="gnss-crosscheck", attack_edge=("S", "T"), attack_policy="always",
                timeout=60)
        params = v.params
    assert r.completed, r.message
    assert v.reboots == 1 and [e.kind for e in r.events].count("REBOOT") == 1
    assert r.detections >= 1
    assert params["SIM_GPS2_ENABLE"] == 0.0 and params["GPS2_TYPE"] == 0.0


# ------------------------------------------------------------------- the CLI (b)
def test_cli_no_reboot_refuses_up_front_and_changes_nothing(low_route):
    with Vehicle("udpin:127.0.0.1:0", speedup=10, home=home_of(low_route), gnss=GNSS,
                 booked_detection=False, **FAST) as v:
        before = (v.params, v.mission())
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "mission.cli", "fly", SIMPLE, "--connect",
                            v.connect_url, "--seed", "2", "--countermeasure", "gnss-crosscheck",
                            "--no-reboot", "--timeout", "30"], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
        seconds = time.monotonic() - t0
        after = (v.params, v.mission())
        assert p.returncode == 2, (p.stdout, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "--no-reboot" in lines[0] and "reboot" in lines[0], lines
        assert "GPS2_TYPE" in lines[0]
        assert seconds < 15.0                                   # no 90 s arming loop
        assert after == before and v.param_log == [] and v.reboots == 0
        assert not [e for e in v.event_log if e.kind in ("ARMED", "MISSION_UPLOADED")]


def test_receiver_set_live_but_never_rebooted_asks_for_the_reboot():
    """Both parameters already 1 (set live by hand) but the receiver not found: GPS2_RAW tells."""
    from mission.flight.countermeasures import GnssCrosscheck
    from planner.errors import MissionError

    with Vehicle("udpin:127.0.0.1:0", speedup=10, gnss=GNSS, **FAST) as v:
        link = open_link(v.connect_url)
        try:
            for name, value in SECOND.items():
                set_param(link, name, value)
            n = len(v.param_log)
            with pytest.raises(MissionError, match="no GPS2_RAW.*--no-reboot"):
                GnssCrosscheck().configure(link, reboot=False)
            why = GnssCrosscheck().configure(link)
            assert "no GPS2_RAW" in why and "reboot" in why and len(v.param_log) == n
            link = reboot(link).link
            assert GnssCrosscheck().configure(link) is None       # found now: no second reboot
        finally:
            link.close()
        assert v.reboots == 1
