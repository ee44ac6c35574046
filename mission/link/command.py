"""Command protocol client: ``COMMAND_LONG`` -> ``COMMAND_ACK`` with retries, and common commands.

Per the MAVLink command microservice (https://mavlink.io/en/services/command.html): the command is
re-sent after ``timeout`` seconds without an ACK, with ``confirmation`` incremented (0 on the first
send), up to ``retries`` times. ``MAV_RESULT_IN_PROGRESS`` stops the re-sending and waits (up to
``in_progress_timeout`` after each progress ACK) for the final ACK. Every other result is final;
anything but ``MAV_RESULT_ACCEPTED`` raises :class:`CommandError` naming the ``MAV_RESULT``
(unless ``check=False``). Only ACKs from the vehicle for the same command id are considered.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from planner.errors import CommandError, LinkError

from mission.link.items import Actuator
from mission.link.connection import Link, mavlink, mavutil  # mission.link.connection selects the MAVLink 2 dialect first
from mission.link.command_state import shows_airborne, shows_armed, shows_mode
from mission.link.results import CommandResult, MavResult, mav_result

__all__ = ["send_command", "command_name", "arm", "disarm", "set_mode", "takeoff", "mission_start",
           "set_message_interval", "request_message", "switch_actuator"]

NAN = float("nan")
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
_FORCE_MAGIC = 21196.0  # param2 of ARM_DISARM: bypass pre-arm checks / force disarm


def command_name(command: int) -> str:
    """``MAV_CMD_<NAME>`` for a command id (``MAV_CMD_<id>`` if the dialect does not know it)."""
    entry = mavlink.enums["MAV_CMD"].get(int(command))
    return entry.name if entry is not None and not entry.name.endswith("ENUM_END") else f"MAV_CMD_{int(command)}"


def _command_id(command: int | str) -> int:
    if isinstance(command, str):
        name = command.upper()
        if not name.startswith("MAV_CMD_"):
            name = "MAV_CMD_" + name
        value = getattr(mavlink, name, None)
        if value is None:
            raise CommandError(f"unknown command {command!r}")
        return int(value)
    return int(command)


def _params(params: Sequence[float]) -> list[float]:
    p = [float(v) for v in params]
    if len(p) > 7:
        raise CommandError(f"COMMAND_LONG takes at most 7 params, got {len(p)}")
    return p + [0.0] * (7 - len(p))


def _vehicle_said(link: Link, since: int) -> str:
    texts = list(link.statustexts)[since:]
    return f" (vehicle: {texts[-1]!r})" if texts else ""


def send_command(link: Link, command: int | str, params: Sequence[float] = (), *, timeout: float = 1.5,
                 retries: int = 5, check: bool = True, target_component: int | None = None,
                 in_progress_timeout: float | None = None,
                 verify: Callable[[Link, int], str | None] | None = None) -> CommandResult:
    """Send a ``COMMAND_LONG`` and wait for its ``COMMAND_ACK`` (MAVLink command protocol).

    Parameters
    ----------
    link : Link
    command : int or str
        MAV_CMD id or name (``"MAV_CMD_COMPONENT_ARM_DISARM"`` or ``"COMPONENT_ARM_DISARM"``).
    params : up to 7 floats (missing ones are 0)
    timeout : float
        Seconds to wait for an ACK before re-sending (confirmation + 1).
    retries : int
        Re-sends after the first attempt.
    check : bool
        Raise :class:`CommandError` unless the result is ACCEPTED (else return the result).
    target_component : int, optional
        Default: the vehicle's component.
    in_progress_timeout : float, optional
        After a ``MAV_RESULT_IN_PROGRESS`` ACK, how long to wait for the next ACK (default
        ``max(5, 4 * timeout)`` s); the command is not re-sent meanwhile.
    verify : ``verify(link, n_text) -> evidence or None``, the vehicle's own state
        (:mod:`mission.link.command_state`): a refusal of a *re-send*, or no ACK at all, is
        believed only if it says None; else the command counts as ACCEPTED (the first send
        worked and its ACK was lost), with the evidence in the result's message.

    Returns
    -------
    CommandResult

    Raises
    ------
    CommandError
        Refused (``.result`` = MavResult, named in the message) or no ACK after the retries.
    LinkError
        The link is closed or no vehicle is known yet.

    References
    ----------
    MAVLink command protocol (https://mavlink.io/en/services/command.html): "Command Long",
    "Long running commands" (IN_PROGRESS), "Timeouts and Retries" (confirmation field).
    """
    if link.closed:
        raise LinkError(f"link {link.url} is closed")
    if not link.target_system:
        raise LinkError(f"no vehicle on {link.url} yet (no heartbeat)")
    cmd = _command_id(command)
    p = _params(params)
    name = command_name(cmd)
    tc = link.target_component if target_component is None else int(target_component)
    wait_progress = max(5.0, 4.0 * timeout) if in_progress_timeout is None else float(in_progress_timeout)
    t0 = time.perf_counter()
    n_text = len(link.statustexts)
    attempts = 0
    progress: int | None = None
    result = MavResult.TIMEOUT
    ack: Any = None
    with link.subscribe({"COMMAND_ACK"}, lambda a: int(a.command) == cmd) as sub:
        for confirmation in range(int(retries) + 1):
            link.send(link.mav.command_long_encode(link.target_system, tc, cmd, min(confirmation, 255), *p))
            attempts += 1
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                ack = sub.get(left) if left > 0 else None
                if ack is None:
                    break
                r = mav_result(ack.result)
                if r == MavResult.IN_PROGRESS:
                    progress = int(ack.progress)
                    deadline = time.monotonic() + wait_progress
                    continue
                result = r
                break
            if result != MavResult.TIMEOUT or progress is not None:
                break
    note = ""
    if verify is not None and result != MavResult.ACCEPTED and (attempts > 1 or result == MavResult.TIMEOUT):
        evidence = verify(link, n_text)      # a lost ACK: the vehicle's own state decides
        if evidence:
            note = f" ({result.wire_name} to a re-send; {evidence})"
            result = MavResult.ACCEPTED
    seconds = time.perf_counter() - t0
    res = CommandResult(cmd, result, attempts, seconds, progress,
                        int(getattr(ack, "result_param2", 0) or 0) if ack is not None else 0,
                        f"{name}: {result.wire_name}{note}")
    if check and not res.ok:
        if result == MavResult.TIMEOUT:
            raise _timeout_error(link, res, timeout, wait_progress)
        raise CommandError(f"vehicle answered {result.wire_name} to {name} ({cmd}): {result.description}"
                           f"{_vehicle_said(link, n_text)}", command=cmd, result=result)
    return res


def _timeout_error(link: Link, res: CommandResult, timeout: float, wait_progress: float) -> CommandError:
    name = command_name(res.command)
    if res.progress is not None:
        why = (f"no final COMMAND_ACK for {name} ({res.command}) within {wait_progress:g} s of IN_PROGRESS "
               f"({res.progress} %)")
    else:
        why = f"no COMMAND_ACK for {name} ({res.command}) after {res.attempts} attempts {timeout:g} s apart"
    hint = link.silence_hint()
    return CommandError(why + (f" ({hint})" if hint else ""), command=res.command, result=MavResult.TIMEOUT)


_RETRY_ARM = (MavResult.TEMPORARILY_REJECTED, MavResult.FAILED, MavResult.DENIED)


def arm(link: Link, *, force: bool = False, timeout: float = 1.5, retries: int = 5, prearm_timeout: float = 30.0,
        retry_interval: float = 1.0) -> CommandResult:
    """Arm (``MAV_CMD_COMPONENT_ARM_DISARM`` param1 = 1), retrying while pre-arm checks refuse.

    ArduPilot refuses arming (FAILED, with a "PreArm: ..." STATUSTEXT) for several seconds after
    boot and PX4 (TEMPORARILY_REJECTED / DENIED) until it has a position estimate: a refusal is
    retried every ``retry_interval`` s until ``prearm_timeout`` s have passed.

    Raises
    ------
    CommandError
        Still refused after ``prearm_timeout`` (the last vehicle STATUSTEXT is quoted), another
        refusal, or no ACK.
    """
    t0 = time.monotonic()
    n_text = len(link.statustexts)
    tries = 0
    params = (1.0, _FORCE_MAGIC if force else 0.0)
    while True:
        res = send_command(link, MAV_CMD_COMPONENT_ARM_DISARM, params, timeout=timeout, retries=retries,
                           check=False, verify=shows_armed(timeout))
        tries += 1
        if res.ok:
            return res
        elapsed = time.monotonic() - t0
        if res.result not in _RETRY_ARM or elapsed + retry_interval > prearm_timeout:
            if res.result == MavResult.TIMEOUT:
                raise _timeout_error(link, res, timeout, max(5.0, 4.0 * timeout))
            raise CommandError(f"arming refused: {res.result.wire_name} after {tries} tries in {elapsed:.1f} s"
                               f"{_vehicle_said(link, n_text)}", command=MAV_CMD_COMPONENT_ARM_DISARM,
                               result=res.result)
        time.sleep(retry_interval)


def disarm(link: Link, *, force: bool = False, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """Disarm (``MAV_CMD_COMPONENT_ARM_DISARM`` param1 = 0; ``force`` even in flight).

    Raises
    ------
    CommandError
    """
    return send_command(link, MAV_CMD_COMPONENT_ARM_DISARM, (0.0, _FORCE_MAGIC if force else 0.0),
                        timeout=timeout, retries=retries)


def _mode_params(link: Link, mode: int | str) -> tuple[float, float, float]:
    if link.autopilot == 12:  # PX4: (base mode, main mode, sub mode)
        if isinstance(mode, str):
            key = mode.upper()
            if key not in mavutil.px4_map:
                raise CommandError(f"unknown PX4 mode {mode!r} (known: {', '.join(sorted(mavutil.px4_map))})")
            base, main, sub = mavutil.px4_map[key]
            return float(base), float(main), float(sub)
        custom = int(mode)
        return 1.0, float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF)
    if isinstance(mode, str):  # ArduPilot (or generic): custom mode number by vehicle type
        mapping = mavutil.mode_mapping_byname(link.vehicle_type) or mavutil.mode_mapping_byname(2)
        key = mode.upper()
        if key not in mapping:
            raise CommandError(f"unknown mode {mode!r} for this vehicle (known: {', '.join(sorted(mapping))})")
        return 1.0, float(mapping[key]), 0.0
    return 1.0, float(int(mode)), 0.0


def set_mode(link: Link, mode: int | str, *, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """Change flight mode with ``MAV_CMD_DO_SET_MODE`` (176).

    Parameters
    ----------
    mode : str or int
        A name (ArduPilot by vehicle type, e.g. "GUIDED", "AUTO", "LAND", "RTL"; PX4: "MISSION",
        "TAKEOFF", "LOITER", "RTL", "LAND", "POSCTL", "OFFBOARD"...) or the custom mode number
        (PX4: the heartbeat's ``custom_mode``, main mode in bits 16-23, sub mode in 24-31).

    Raises
    ------
    CommandError
        Unknown mode name, refused, or no ACK.
    """
    p = _mode_params(link, mode)
    if link.autopilot == 12:
        want, mask = (int(p[1]) << 16) | (int(p[2]) << 24), (0xFF << 16) | (0xFF << 24 if p[2] else 0)
    else:
        want, mask = int(p[1]), 0xFFFFFFFF
    return send_command(link, MAV_CMD_DO_SET_MODE, p, timeout=timeout, retries=retries,
                        verify=shows_mode(want, mask, str(mode), timeout))


def takeoff(link: Link, altitude: float, *, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """``MAV_CMD_NAV_TAKEOFF`` to ``altitude`` m above home (yaw, lat, lon NaN = current).

    Raises
    ------
    CommandError
    """
    return send_command(link, MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, NAN, NAN, NAN, float(altitude)),
                        timeout=timeout, retries=retries, verify=shows_airborne(timeout))


def mission_start(link: Link, first: int = 0, last: int = 0, *, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """``MAV_CMD_MISSION_START`` (300): fly the mission from item ``first`` (to ``last``; 0 = end).

    Raises
    ------
    CommandError
    """
    return send_command(link, MAV_CMD_MISSION_START, (float(first), float(last)), timeout=timeout, retries=retries)


def _message_id(message: int | str) -> int:
    if isinstance(message, str):
        value = getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}", None)
        if value is None:
            raise CommandError(f"unknown MAVLink message {message!r}")
        return int(value)
    return int(message)


def set_message_interval(link: Link, message: int | str, rate_hz: float | None, *, timeout: float = 1.5,
                         retries: int = 5) -> CommandResult:
    """Ask the vehicle to stream ``message`` at ``rate_hz`` (``MAV_CMD_SET_MESSAGE_INTERVAL``, 511).

    Parameters
    ----------
    message : message id or name (e.g. ``"RELAY_STATUS"``)
    rate_hz : float or None
        > 0: that rate; 0: stop streaming (interval -1); None: the vehicle's default (interval 0).

    Raises
    ------
    CommandError
    """
    if rate_hz is None:
        interval = 0.0
    elif rate_hz <= 0:
        interval = -1.0
    else:
        interval = 1e6 / float(rate_hz)
    return send_command(link, MAV_CMD_SET_MESSAGE_INTERVAL, (float(_message_id(message)), interval),
                        timeout=timeout, retries=retries)


def request_message(link: Link, message: int | str, *, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """Ask for one instance of ``message`` (``MAV_CMD_REQUEST_MESSAGE``, 512); subscribe first to get it.

    Raises
    ------
    CommandError
    """
    return send_command(link, MAV_CMD_REQUEST_MESSAGE, (float(_message_id(message)),), timeout=timeout,
                        retries=retries)


def switch_actuator(link: Link, actuator: Actuator, on: bool, *, timeout: float = 1.5, retries: int = 5) -> CommandResult:
    """Switch the countermeasure now (``Actuator.command``: DO_SET_RELAY / DO_SET_SERVO / DO_SET_ACTUATOR).

    NaN params of DO_SET_ACTUATOR (actuators left unchanged) are sent as NaN.

    Raises
    ------
    CommandError
        E.g. PX4 answers DO_SET_RELAY with MAV_RESULT_UNSUPPORTED.
    """
    cmd, params = actuator.command(on)
    return send_command(link, cmd, params, timeout=timeout, retries=retries)
