"""A sortie's take-off that survives lost ACKs, and an airborne vehicle never just abandoned.

- :func:`take_off` (ArduPilot: GUIDED -> arm -> takeoff): each command's refusal after a lost
  ACK is checked against the vehicle's own state (:mod:`mission.link.command_state`). A lost
  take-off command leaves ArduCopter armed on the ground, and it disarms by itself after
  ``DISARM_DELAY`` (10 s of vehicle time; recorded in ``flightlogs/arducopter-6``): the re-sent
  take-off then gets FAILED. Where the vehicle shows itself disarmed after a refused take-off,
  it is armed again and the take-off sent again (up to ``attempts`` times, each an event).
- :func:`abandon` (a sortie that must end early while the vehicle is armed: an error, a timeout):
  the countermeasure is switched off, the vehicle is told to return (``on_abort`` "rtl":
  ArduPilot/PX4 RTL) or to land where it is ("land"), and what was done and what the vehicle
  then reported (its mode from HEARTBEAT, its altitude) is said in one line, for the error
  message and the record's ``ABORT`` event.
"""

from __future__ import annotations

from typing import Any, Callable

from planner.errors import CommandError, LinkError

__all__ = ["take_off", "abandon", "abandon_sortie", "ON_ABORT", "vehicle_armed"]

ON_ABORT = ("rtl", "land")
_ARMED = 128


def vehicle_armed(link: Any, timeout: float = 1.5) -> bool | None:
    """The vehicle's armed flag from its next HEARTBEAT (the last one known if none comes;
    None without a usable link)."""
    if link is None or getattr(link, "closed", True):
        return None
    try:
        hb = link.wait("HEARTBEAT", timeout=timeout)
    except (LinkError, OSError):
        hb = None
    base = int(hb.base_mode) if hb is not None else int(getattr(link, "base_mode", 0))
    return bool(base & _ARMED)


def take_off(link: Any, altitude: float, event: Callable[[str, str], None], *,
             attempts: int = 3) -> None:
    """ArduPilot: GUIDED -> arm -> takeoff, armed again and sent again where a refused take-off
    left the vehicle disarmed (module docstring)."""
    from mission.link.command import arm, set_mode, takeoff

    set_mode(link, "GUIDED")
    for attempt in range(1, attempts + 1):
        arm(link, retry_interval=0.25, prearm_timeout=90.0)
        try:
            res = takeoff(link, altitude)
        except CommandError as exc:
            if attempt == attempts or vehicle_armed(link) is not False:
                raise
            event("TAKEOFF_RETRY", f"take-off not taken ({exc}); the vehicle disarmed itself: "
                                   f"arming again (attempt {attempt + 1} of {attempts})")
            continue
        if "re-send" in res.message:
            event("ACK_LOST", res.message)
        return


def abandon(link: Any, on_abort: str, switch_off: Callable[[], str]) -> str | None:
    """Leave an armed vehicle safely (module docstring); the one-line account, or None when
    the vehicle is not armed (or the link is gone: then nothing can be done or known)."""
    from mission.link.command import set_mode

    armed = vehicle_armed(link)
    if not armed:
        return None if armed is False else "the link is down: nothing could be sent to the vehicle"
    off = switch_off()
    mode = "RTL" if on_abort == "rtl" else "LAND"
    try:
        said = set_mode(link, mode).message
    except (CommandError, LinkError) as exc:
        said = f"{mode} refused: {exc}"
    report = _report(link)
    return f"the vehicle was armed: countermeasure off ({off}); {said}; vehicle reports {report}"


def _report(link: Any) -> str:
    from mission.link.connection import mavutil

    try:
        hb = link.wait("HEARTBEAT", timeout=1.5)
        pos = link.wait("GLOBAL_POSITION_INT", timeout=1.5)
    except (LinkError, OSError):
        return "nothing (link lost)"
    parts = []
    if hb is not None:
        parts.append(f"mode {mavutil.mode_string_v10(hb)}, {'armed' if hb.base_mode & _ARMED else 'disarmed'}")
    if pos is not None:
        parts.append(f"{pos.relative_alt / 1000.0:.1f} m above home")
    return ", ".join(parts) or "no telemetry"


def abandon_sortie(sortie: Any) -> str | None:
    """:func:`abandon` for a :class:`mission.flight.steps.Sortie` (its current link, its
    scheduler's switch-off, its ``on_abort``); the account, also an ``ABORT`` event."""
    from mission.flight.session import switch_off_once

    s = sortie
    link = s.sched.link if s.sched is not None else s.link
    if link is None or s.mission is None:
        return None
    off = ((lambda: s.sched.switch_off(0.5)) if s.sched is not None
           else (lambda: switch_off_once(link, s.mission.actuator)))
    try:
        said = abandon(link, s.o.on_abort, off)
    except Exception as exc:  # noqa: BLE001 - the original error is the one to report
        said = f"abandoning failed: {type(exc).__name__}: {exc}"
    if said:
        s.early("ABORT", said)
    return said
