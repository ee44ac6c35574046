"""The vehicle link as a sortie uses it: open (asking for a heartbeat at once), reopen after a
stream link closed (same .tlog writer), switch the countermeasure off once, close everything.

Used by :func:`mission.fly.fly` and the ``upload`` command; the link itself is
:mod:`mission.link` (connection, heartbeat, signing, tlog).
"""

from __future__ import annotations

import time
from typing import Any, Callable

from planner.errors import LinkError

from .items import Actuator

__all__ = ["open_vehicle_link", "reconnector", "switch_off_once", "shutdown"]


def open_vehicle_link(url: str, key: Any, tlog: Any, *, poke: bool, timeout: float = 10.0) -> Any:
    """Open the link; ``poke``: ask for a HEARTBEAT at once (broadcast ``MAV_CMD_REQUEST_MESSAGE``)
    instead of waiting up to a second for the embedded vehicle's next one."""
    from .link import open_link

    if not poke:
        return open_link(url, signing_key=key, tlog=tlog, heartbeat_timeout=timeout)
    link = open_link(url, signing_key=key, tlog=tlog, heartbeat_timeout=None)
    try:
        link.send(link.mav.command_long_encode(0, 0, 512, 0, 0, 0, 0, 0, 0, 0, 0))
        if not link.wait_heartbeat(timeout):
            hint = link.silence_hint()
            raise LinkError(f"no heartbeat from {url} within {timeout:.1f} s" + (f" ({hint})" if hint else ""))
        end = time.monotonic() + timeout
        while link.system_status in (1, 2) and time.monotonic() < end:  # booting: ask again soon
            time.sleep(0.02)
            link.send(link.mav.command_long_encode(link.target_system, link.target_component, 512,
                                                   0, 0, 0, 0, 0, 0, 0, 0))
            link.wait("HEARTBEAT", timeout=0.1)
    except BaseException:
        link.close()
        raise
    return link


def reconnector(url: str, key: Any, tlog: Any = None) -> Callable[[], Any]:
    """Reopen a stream link (TCP, serial) that closed; it writes on to the same ``tlog``
    (a shared :class:`mission.link_io.Tlog`)."""
    def reconnect() -> Any:   # ask for a heartbeat at once instead of waiting for the next one
        try:
            return open_vehicle_link(url, key, tlog, poke=True, timeout=1.0)
        except OSError as exc:          # closed again at once (e.g. refused mid-cut)
            raise LinkError(f"reconnect to {url}: {exc}") from None
    return reconnect


def switch_off_once(link: Any, actuator: Actuator) -> str:
    """One "off" command with a short timeout (Ctrl-C before the scheduler runs); the ACK name,
    or the exception's type name (never raises)."""
    from .command import switch_actuator

    try:
        return switch_actuator(link, actuator, False, timeout=0.5, retries=0).result.wire_name
    except Exception as exc:  # noqa: BLE001 - Ctrl-C path: report, never raise
        return type(exc).__name__


def shutdown(links: tuple, vehicle: Any, tlog: Any = None) -> None:
    """Close every link the flight opened (the first and a reconnected one), the .tlog last."""
    for link in dict.fromkeys(x for x in links if x is not None):
        link.close()
    if tlog is not None:
        tlog.close()
    if vehicle is not None:
        vehicle.stop()
