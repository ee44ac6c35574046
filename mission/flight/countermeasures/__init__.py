"""Countermeasures as plugins (``fly --countermeasure NAME``): how "defend" is switched, how a
detection is made (booked or measured from telemetry), what happens at detection, what is
restored. The interface is :mod:`~mission.flight.countermeasures.base`; the stage's measured
cost components :mod:`~mission.flight.countermeasures.measure`.

Shipped: ``relay`` (default, today's behaviour: an external device reports the detection) and
``gnss-crosscheck`` (two receivers / the EKF compared, detection after a dwell, the autopilot
switched to the healthy receiver; for the ``gps-glitch`` attack).
"""

from __future__ import annotations

from typing import Any

from planner.errors import MissionError

from mission.flight.countermeasures.base import COST_COMPONENTS, Countermeasure, ParamChange
from mission.flight.countermeasures.gnss_crosscheck import GnssCrosscheck
from mission.flight.countermeasures.relay import Relay

__all__ = ["COUNTERMEASURES", "make_countermeasure", "Countermeasure", "ParamChange", "Relay",
           "GnssCrosscheck", "COST_COMPONENTS"]

#: name -> class (the ``--countermeasure`` choices)
COUNTERMEASURES: dict[str, type] = {"relay": Relay, "gnss-crosscheck": GnssCrosscheck}


def make_countermeasure(spec: Any = "relay") -> Countermeasure:
    """A countermeasure from its registered name (or an instance, returned as is).

    Raises
    ------
    MissionError
        An unknown name (one line naming the choices).
    """
    if isinstance(spec, Countermeasure):
        return spec
    cls = COUNTERMEASURES.get(str(spec))
    if cls is None:
        raise MissionError(f"--countermeasure {spec!r}: use one of {', '.join(COUNTERMEASURES)}")
    return cls()
