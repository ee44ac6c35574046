"""mission.link.command: COMMAND_LONG / COMMAND_ACK with retries against scripted vehicles."""

from __future__ import annotations

import math
import threading
import time

import pytest

from mission.link.command import (arm, command_name, disarm, mission_start, request_message, send_command,
                             set_message_interval, set_mode, switch_actuator, takeoff)
from mission.link.items import Actuator
from mission.link.connection import open_link
from mission.link.results import MavResult
from mission.link.mission_transfer import upload
from planner.errors import CommandError

try:
    from lossproxy import ScriptedVehicle
except ImportError:  # pragma: no cover
    from tests.lossproxy import ScriptedVehicle

from pymavlink import mavutil  # noqa: E402


def _script(*per_attempt):
    """A command handler answering the k-th COMMAND_LONG with per_attempt[k] (the last one repeats)."""
    def handler(vehicle, msg):
        k = len(vehicle.commands) - 1
        return per_attempt[min(k, len(per_attempt) - 1)]
    return handler


def _vehicle_link(handler=None, **kw):
    v = ScriptedVehicle(command_handler=handler, **kw)
    return v, open_link(v.url, heartbeat_timeout=2)


def test_accepted_first_time():
    v, link = _vehicle_link()
    try:
        res = send_command(link, "MAV_CMD_MISSION_START", (1, 5))
        assert res.ok and res.attempts == 1 and res.result == MavResult.ACCEPTED and res.command == 300
        time.sleep(0.02)
        c = v.commands[0]
        assert (c.command, c.confirmation, c.param1, c.param2, c.target_system) == (300, 0, 1.0, 5.0, 1)
    finally:
        link.close()
        v.close()


def test_lost_acks_are_retried_with_increasing_confirmation():
    v, link = _vehicle_link(_script([], [], [(0, 0)]))
    try:
        res = send_command(link, 400, (1,), timeout=0.1, retries=5)
        assert res.ok and res.attempts == 3
        assert [c.confirmation for c in v.commands] == [0, 1, 2]
    finally:
        link.close()
        v.close()


def test_no_ack_times_out_after_the_retries():
    v, link = _vehicle_link(_script([]))
    try:
        t0 = time.perf_counter()
        with pytest.raises(CommandError, match=r"^no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM \(400\) after "
                                               r"4 attempts 0.1 s apart$") as ei:
            arm(link, timeout=0.1, retries=3)
        assert 0.38 <= time.perf_counter() - t0 <= 1.0
        assert ei.value.result == MavResult.TIMEOUT and ei.value.command == 400
        res = send_command(link, 400, (1,), timeout=0.05, retries=1, check=False)
        assert res.result == MavResult.TIMEOUT and not res.ok and res.attempts == 2
    finally:
        link.close()
        v.close()


def test_in_progress_waits_without_resending():
    v, link = _vehicle_link(_script([(5, 10), (5, 60), (0, 100)]))
    try:
        res = send_command(link, 241, (0, 0, 1), timeout=0.1)
        assert res.ok and res.progress == 60 and res.attempts == 1
    finally:
        link.close()
        v.close()
    v, link = _vehicle_link(_script([(5, 30)]))
    try:
        t0 = time.perf_counter()
        with pytest.raises(CommandError, match=r"no final COMMAND_ACK .* within 0.3 s of IN_PROGRESS \(30 %\)"):
            send_command(link, 241, timeout=0.1, in_progress_timeout=0.3)
        assert time.perf_counter() - t0 < 1.0
        time.sleep(0.05)
        assert len(v.commands) == 1                        # not re-sent while in progress
    finally:
        link.close()
        v.close()


@pytest.mark.parametrize("code", [1, 2, 3, 4, 6, 7, 8])
def test_refusals_name_the_mav_result(code):
    v, link = _vehicle_link(_script([(code, 0)]))
    try:
        with pytest.raises(CommandError) as ei:
            send_command(link, 183, (9, 1900))
        # names from MAVLink common.xml (CANCELLED = 6 is newer than pymavlink 2.4.50's dialect)
        wire = {1: "MAV_RESULT_TEMPORARILY_REJECTED", 2: "MAV_RESULT_DENIED", 3: "MAV_RESULT_UNSUPPORTED",
                4: "MAV_RESULT_FAILED", 6: "MAV_RESULT_CANCELLED", 7: "MAV_RESULT_COMMAND_LONG_ONLY",
                8: "MAV_RESULT_COMMAND_INT_ONLY"}[code]
        dialect = mavutil.mavlink.enums["MAV_RESULT"].get(code)
        assert dialect is None or dialect.name == wire
        assert ei.value.result == MavResult(code) and ei.value.command == 183
        assert str(ei.value).startswith(f"vehicle answered {wire} to MAV_CMD_DO_SET_SERVO (183): ")
        assert len(v.commands) == 1                        # a refusal is final: no retries
        assert send_command(link, 183, (9, 1900), check=False).result == MavResult(code)
    finally:
        link.close()
        v.close()


def test_ack_for_another_command_is_ignored():
    def handler(vehicle, msg):
        vehicle.send(vehicle.conn.mav.command_ack_encode(999, 4, 0, 0, 255, 190))  # unrelated ACK first
        return [(0, 0)]
    v, link = _vehicle_link(handler)
    try:
        assert send_command(link, 400, (1,)).ok
    finally:
        link.close()
        v.close()


def test_arm_retries_prearm_refusals_then_succeeds():
    def handler(vehicle, msg):
        if len(vehicle.commands) <= 3:
            vehicle.statustext("PreArm: Need Position Estimate")
            return [(4, 0)]
        return [(0, 0)]
    v, link = _vehicle_link(handler)
    try:
        res = arm(link, retry_interval=0.05, prearm_timeout=5)
        assert res.ok and len(v.commands) == 4 and all(c.param1 == 1.0 for c in v.commands)
    finally:
        link.close()
        v.close()


def test_arm_gives_up_quoting_the_vehicle():
    def handler(vehicle, msg):
        vehicle.statustext("PreArm: Gyros inconsistent")
        return [(1, 0)]
    v, link = _vehicle_link(handler)
    try:
        t0 = time.perf_counter()
        with pytest.raises(CommandError, match=r"^arming refused: MAV_RESULT_TEMPORARILY_REJECTED after \d+ tries "
                                               r"in .* s \(vehicle: 'PreArm: Gyros inconsistent'\)$") as ei:
            arm(link, retry_interval=0.05, prearm_timeout=0.4)
        assert time.perf_counter() - t0 < 1.5 and ei.value.result == MavResult.TEMPORARILY_REJECTED
        assert len(v.commands) >= 3
    finally:
        link.close()
        v.close()


def test_helpers_send_the_right_params():
    v, link = _vehicle_link()
    try:
        set_mode(link, "GUIDED")
        takeoff(link, 25.0)
        mission_start(link)
        set_message_interval(link, "RELAY_STATUS", 2.0)
        set_message_interval(link, 33, 0)
        set_message_interval(link, "GLOBAL_POSITION_INT", None)
        request_message(link, "AUTOPILOT_VERSION")
        disarm(link, force=True)
        switch_actuator(link, Actuator("relay", 0, 1, 0), True)
        time.sleep(0.05)
        c = v.commands
        assert (c[0].command, c[0].param1, c[0].param2) == (176, 1.0, 4.0)       # ArduCopter GUIDED = 4
        assert c[1].command == 22 and c[1].param7 == 25.0 and math.isnan(c[1].param4)
        assert (c[2].command, c[2].param1, c[2].param2) == (300, 0.0, 0.0)
        assert (c[3].command, c[3].param1, c[3].param2) == (511, 376.0, 500000.0)
        assert (c[4].param1, c[4].param2) == (33.0, -1.0) and c[5].param2 == 0.0
        assert (c[6].command, c[6].param1) == (512, 148.0)
        assert (c[7].command, c[7].param1, c[7].param2) == (400, 0.0, 21196.0)
        assert (c[8].command, c[8].param1, c[8].param2) == (181, 0.0, 1.0)
        with pytest.raises(CommandError, match="unknown mode 'WARP'"):
            set_mode(link, "WARP")
        with pytest.raises(CommandError, match="unknown MAVLink message 'NOPE'"):
            set_message_interval(link, "NOPE", 1)
        assert command_name(400) == "MAV_CMD_COMPONENT_ARM_DISARM" and command_name(54321) == "MAV_CMD_54321"
    finally:
        link.close()
        v.close()


def test_px4_mode_and_actuator():
    v, link = _vehicle_link(autopilot=12)
    try:
        set_mode(link, "MISSION")
        set_mode(link, (4 << 16) | (3 << 24))          # AUTO.LOITER as a heartbeat custom_mode
        switch_actuator(link, Actuator("actuator", 2, 1.0, -1.0), False)
        time.sleep(0.05)
        c = v.commands
        assert (c[0].param1, c[0].param2, c[0].param3) == (29.0, 4.0, 4.0)       # PX4 AUTO.MISSION
        assert (c[1].param2, c[1].param3) == (4.0, 3.0)
        assert c[2].command == 187 and c[2].param2 == -1.0 and math.isnan(c[2].param1) and c[2].param7 == 0.0
    finally:
        link.close()
        v.close()


def test_commands_and_upload_share_one_link():
    v, link = _vehicle_link()
    errors: list = []

    def commands():
        try:
            for _ in range(30):
                assert send_command(link, 511, (33, 1e5), timeout=0.5).ok
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    try:
        t = threading.Thread(target=commands)
        t.start()
        res = upload(link, [_wp(i) for i in range(300)], progress=False)
        t.join()
        assert res.verified and not errors and len(v.commands) == 30
    finally:
        link.close()
        v.close()


def _wp(i):
    from mission.link.items import MissionItem

    return MissionItem(i, 6, 16, int(i == 0), 1, 0.0, 0.0, 0.0, 0.0, 470000000 + i, 80000000, 30.0)
