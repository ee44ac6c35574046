"""``--countermeasure relay`` (the default): today's behaviour.

Defend = the countermeasure output (relay 0 on ArduPilot, actuator 1 on PX4, or ``--actuator``)
switched on for the stage. Detection is *booked*: an external device reports it -- the embedded
vehicle says ``DETECTED seq=n`` the moment the output is on while the leg is attacked, and with
``--connect`` the ground-station attacker does the same (:meth:`~mission.flight.live_attacker.
FlightAttacker.stage_reports`). No parameter is changed and no telemetry is asked for beyond
the scheduler's own, and the record is exactly the previous one (so a .tlog rebuilds it):
the stage's cost components (:mod:`mission.flight.countermeasures.measure`, from the events
and GLOBAL_POSITION_INT) are filled in only with ``Relay(measure=True)`` (e.g. for a
calibration flight: ``fly(..., countermeasure=Relay(measure=True))``).
"""

from __future__ import annotations

from typing import Any

from mission.flight.countermeasures.base import Countermeasure

__all__ = ["Relay"]


class Relay(Countermeasure):
    """The booked relay countermeasure (module docstring)."""

    name = "relay"
    booked = True

    def __init__(self, measure: bool = False):
        super().__init__()
        self.measure = bool(measure)

    def stage_fields(self, decision: Any, host: Any) -> dict:
        """The measured cost components with ``measure``, else none (the record as before)."""
        return super().stage_fields(decision, host) if self.measure else {}
