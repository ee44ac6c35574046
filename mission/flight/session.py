"""The vehicle link as a sortie uses it: open (asking for a heartbeat at once), reopen after a
stream link closed (same .tlog writer), switch the countermeasure off once, close everything.

Used by :func:`mission.flight.fly.fly` and the ``upload`` command; the link itself is
:mod:`mission.link.connection` (connection, heartbeat, signing, tlog).
"""

from __future__ import annotations

import time
from typing import Any, Callable

from planner.errors import LinkError

from mission.link.items import Actuator

__all__ = ["open_vehicle_link", "reconnector", "switch_off_once", "shutdown", "prepare_telemetry"]


def open_vehicle_link(url: str, key: Any, tlog: Any, *, poke: bool, timeout: float = 10.0) -> Any:
    """Open the link; ``poke``: ask for a HEARTBEAT at once (broadcast ``MAV_CMD_REQUEST_MESSAGE``)
    instead of waiting up to a second for the embedded vehicle's next one."""
    from mission.link.connection import open_link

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


def reconnector(url: str, key: Any, tlog: Any = None, streams: Any = None) -> Callable[[], Any]:
    """Reopen a stream link (TCP, serial) that closed; it writes on to the same ``tlog``
    (a shared :class:`mission.link.io.Tlog`) and asks again for the ``streams`` (the
    :class:`~mission.link.streams.StreamSpec` list of the first link: a vehicle that does not
    stream unasked, as ArduPilot, needs it on every new connection)."""
    def reconnect() -> Any:   # ask for a heartbeat at once instead of waiting for the next one
        from mission.link.streams import request_streams

        try:
            link = open_vehicle_link(url, key, tlog, poke=True, timeout=1.0)
        except OSError as exc:          # closed again at once (e.g. refused mid-cut)
            raise LinkError(f"reconnect to {url}: {exc}") from None
        if streams:
            try:
                request_streams(link, streams, ack_timeout=0.3, retries=1, arrival_timeout=1.0)
            except BaseException:
                link.close()
                raise
        return link
    return reconnect


def switch_off_once(link: Any, actuator: Actuator) -> str:
    """One "off" command with a short timeout (Ctrl-C before the scheduler runs); the ACK name,
    or the exception's type name (never raises)."""
    from mission.link.command import switch_actuator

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


def prepare_telemetry(link: Any, actuator: Any, *, configure_output: int | None = None,
                      arrival_timeout: float = 3.0) -> tuple:
    """What a sortie needs from the vehicle before the upload: the countermeasure's output
    report (PX4: the channel mapped to the actuator set, mapped now with ``configure_output``;
    :mod:`mission.link.output_config`) and the telemetry streams the scheduler reads, checked to
    arrive (:func:`mission.link.streams.request_streams`).

    Returns
    -------
    (StreamReport, OutputWatch, OutputChange or None, notes: list of one-line warnings)
    """
    from mission.link.streams import flight_streams, request_streams
    from mission.link.output_config import configure_output as map_output, find_output_channel
    from mission.link.output_watch import OutputWatch

    notes: list[str] = []
    change, channel = None, None
    if actuator.kind == "actuator":
        if configure_output is not None:
            change = map_output(link, actuator, configure_output)
            channel = int(configure_output)
        else:
            channel = find_output_channel(link, actuator)
            if channel is None:
                notes.append(f"no output is mapped to Offboard Actuator Set {actuator.index} "
                             "(PWM_MAIN_FUNCn = 30x): DO_SET_ACTUATOR is acked but no switch can be "
                             "confirmed; map one with --configure-output N")
    watch = OutputWatch(actuator, channel)
    specs = flight_streams(actuator) if watch.can_confirm else [
        s for s in flight_streams(actuator) if s.msg_id not in (36, 375, 376)]
    try:
        report = request_streams(link, specs, arrival_timeout=arrival_timeout)
    except BaseException:
        if change is not None:
            change.restore(link)
        raise
    for s in report.streams:
        if not s.arrived:
            notes.append(f"{s.name} not received after asking for it ({s.ack}): "
                         + ("switches cannot be confirmed by the vehicle" if s.msg_id in (36, 375, 376)
                            else "not needed to fly"))
    return report, watch, change, notes
