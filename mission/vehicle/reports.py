"""What the simulated autopilot reports, as MAVLink (a mixin of :class:`mission.vehicle.sim.Vehicle`):
the :class:`mission.vehicle.autopilot.Sink` methods (STATUSTEXT, NAMED_VALUE_INT,
MISSION_ITEM_REACHED, MISSION_CURRENT, home) and the message requests the command server
serves (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, GET_HOME_POSITION).
"""

from __future__ import annotations

from typing import Any

from mission.vehicle.telemetry import GPS_GLOBAL_ORIGIN, HOME_POSITION, MISSION_CURRENT

__all__ = ["VehicleReports"]


class VehicleReports:
    """Sink of the autopilot's reports; needs the state of :class:`mission.vehicle.sim.Vehicle`."""

    mav: Any
    autopilot: Any
    personality: Any
    _telemetry: Any
    _mc_dirty: bool

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT; a text over 50 bytes goes in chunks (MAVLink 2 ``id`` /
        ``chunk_seq``, the last one shorter than 50 bytes), as PX4 sends its long ones
        (``Arming denied: Resolve system health failures first``)."""
        data = text.encode("utf-8")
        if len(data) <= 50:
            self.mav.statustext_send(severity, data)
            return
        self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # the receiver needs a short last chunk to know it is complete
        for seq, chunk in enumerate(chunks[:256]):
            self.mav.statustext_send(severity, chunk, self._text_id, seq)

    def named_int(self, name: str, value: int) -> None:
        """Send a NAMED_VALUE_INT (name up to 10 characters)."""
        self.mav.named_value_int_send(int(self.autopilot.sim_time * 1000) & 0xFFFFFFFF,
                                      name.encode("ascii")[:10], int(value))

    def item_reached(self, seq: int) -> None:
        """Send MISSION_ITEM_REACHED (once per NAV item)."""
        self.mav.mission_item_reached_send(int(seq))

    def rtl_destination(self, here: tuple[float, float]) -> tuple[float, float]:
        """Where RTL flies from ``here`` (ENU m): a rally point or home
        (:func:`mission.vehicle.fence.rtl_destination`)."""
        from mission.vehicle.fence import rtl_destination

        return rtl_destination(self, here)

    def mission_current_changed(self) -> None:
        """Queue a MISSION_CURRENT for the end of this loop iteration (if it streams)."""
        self._mc_dirty = True

    def home_changed(self) -> None:
        """Home (and the EKF origin) set: HOME_POSITION, and on ArduPilot GPS_GLOBAL_ORIGIN,
        unasked (as recorded when ArduCopter sets home and when it arms)."""
        if self.personality.name == "ardupilot":
            self._telemetry.senders[GPS_GLOBAL_ORIGIN]()
        self._telemetry.senders[HOME_POSITION]()

    def send_home(self) -> None:
        """``MAV_CMD_GET_HOME_POSITION``'s answer: HOME_POSITION (+ GPS_GLOBAL_ORIGIN, ArduPilot)."""
        self.home_changed()

    def send_mission_current(self) -> None:
        """Send MISSION_CURRENT now."""
        self._mc_dirty = False
        self._telemetry.senders[MISSION_CURRENT]()

    def set_message_interval(self, msg_id: float, interval_us: float) -> bool:
        """``MAV_CMD_SET_MESSAGE_INTERVAL`` (wall-clock interval; NaN: refused)."""
        return self._telemetry.set_interval(msg_id, interval_us)

    def get_message_interval(self, msg_id: float) -> int | None:
        """``MAV_CMD_GET_MESSAGE_INTERVAL``: µs of vehicle time, -1 not streaming, None unknown
        (:meth:`mission.vehicle.streams.StreamScheduler.get_interval`)."""
        return self._telemetry.streams.get_interval(msg_id)

    def can_send_message(self, msg_id: int) -> bool:
        """Whether ``MAV_CMD_REQUEST_MESSAGE`` can be served for ``msg_id``."""
        return msg_id in self._telemetry.senders

    def send_message_by_id(self, msg_id: int) -> None:
        """Send one message by id (REQUEST_MESSAGE)."""
        self._telemetry.senders[msg_id]()
