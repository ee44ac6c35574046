"""The vehicle's own state as the judge of a command whose ACK was lost.

The MAVLink command protocol re-sends a command when its ``COMMAND_ACK`` does not come, with
``confirmation`` counted up. When only the ACK was lost, the first send already worked and the
re-send is answered as a new command would be in the new state: ArduCopter answers a second
``MAV_CMD_NAV_TAKEOFF`` while airborne ``MAV_RESULT_FAILED`` ("Takeoff: already flying"), an
arm of an armed vehicle may be refused by a pre-arm check. QGroundControl believes the vehicle's
state over such an answer. So here, after a re-send (or when no ACK came at all), a refusal is
checked against what the vehicle itself reports before it is believed:

- arm: the next ``HEARTBEAT`` has ``MAV_MODE_FLAG_SAFETY_ARMED``;
- mode: the next ``HEARTBEAT``'s ``custom_mode`` is the one asked for (PX4: main and sub mode);
- takeoff: armed, and ``GLOBAL_POSITION_INT`` shows it off the ground (relative altitude over
  :data:`AIRBORNE_ALT` m) or climbing (over :data:`CLIMB_RATE` m/s), or the vehicle said
  "already flying" since the command.

Each check returns the evidence in a few words (for the record), or None.
"""

from __future__ import annotations

from typing import Any, Callable

__all__ = ["shows_armed", "shows_mode", "shows_airborne", "AIRBORNE_ALT", "CLIMB_RATE"]

AIRBORNE_ALT = 1.0     # m above home
CLIMB_RATE = 0.5       # m/s up
_ARMED = 128


def _heartbeat(link: Any, timeout: float) -> Any:
    return link.wait("HEARTBEAT", timeout=timeout)


def shows_armed(timeout: float = 1.5) -> Callable[[Any, int], str | None]:
    """Check: the vehicle's next HEARTBEAT says armed."""
    def check(link: Any, n_text: int) -> str | None:
        hb = _heartbeat(link, timeout)
        base = int(hb.base_mode) if hb is not None else int(getattr(link, "base_mode", 0))
        return "HEARTBEAT shows it armed" if base & _ARMED else None
    return check


def shows_mode(custom: int, mask: int = 0xFFFFFFFF, name: str = "",
               timeout: float = 1.5) -> Callable[[Any, int], str | None]:
    """Check: the vehicle's next HEARTBEAT has ``custom_mode & mask == custom & mask``."""
    def check(link: Any, n_text: int) -> str | None:
        hb = _heartbeat(link, timeout)
        mode = int(hb.custom_mode) if hb is not None else int(getattr(link, "custom_mode", -1))
        return f"HEARTBEAT shows {name or custom}" if (mode & mask) == (custom & mask) else None
    return check


def shows_airborne(timeout: float = 1.5) -> Callable[[Any, int], str | None]:
    """Check: armed and off the ground or climbing, or "already flying" said since the command."""
    def check(link: Any, n_text: int) -> str | None:
        texts = list(getattr(link, "statustexts", ()))[n_text:]
        if any("already flying" in t.lower() for t in texts):
            return f"the vehicle said {next(t for t in texts if 'already flying' in t.lower())!r}"
        if not int(getattr(link, "base_mode", 0)) & _ARMED:
            return None
        pos = link.wait("GLOBAL_POSITION_INT", timeout=timeout)
        if pos is None:
            return None
        alt, vz = pos.relative_alt / 1000.0, pos.vz / 100.0
        if alt > AIRBORNE_ALT or -vz > CLIMB_RATE:
            return f"GLOBAL_POSITION_INT shows it airborne ({alt:.1f} m, climbing {-vz:.1f} m/s)"
        return None
    return check
