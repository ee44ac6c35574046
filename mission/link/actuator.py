"""The countermeasure switch (:class:`Actuator`): which DO command drives it, and its defaults.

Baked missions (:func:`mission.link.items.build_mission`) and the live scheduler switch the
countermeasure with ``MAV_CMD_DO_SET_RELAY``, ``MAV_CMD_DO_SET_SERVO`` or ``MAV_CMD_DO_SET_ACTUATOR``;
:func:`parse_actuator` reads the ``--actuator`` forms and :func:`default_actuator` picks one per
autopilot. Re-exported by :mod:`mission.link.items`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.errors import MissionError

# MAVLink numbers used here (common.xml); kept as plain ints so this module needs no pymavlink.
DO_SET_RELAY = 181
DO_SET_SERVO = 183
DO_SET_ACTUATOR = 187
AUTOPILOT_ARDUPILOT = 3
AUTOPILOT_PX4 = 12

_ACTUATOR_KINDS = ("relay", "servo", "actuator")


@dataclass(frozen=True)
class Actuator:
    """The countermeasure switch and how to drive it.

    ``relay``: ``MAV_CMD_DO_SET_RELAY`` (param1 = relay instance, 0 = RELAY1 on ArduPilot;
    param2 = 1/0). ``servo``: ``MAV_CMD_DO_SET_SERVO`` (param1 = output channel, param2 = PWM,
    e.g. 1900 on / 1100 off). ``actuator``: ``MAV_CMD_DO_SET_ACTUATOR`` (187; ``param{index}`` =
    value in -1..1, the other actuator params NaN = unchanged, param7 = 0 = actuator set 1; PX4).
    """

    kind: str
    index: int
    on: float
    off: float

    def __post_init__(self) -> None:
        if self.kind not in _ACTUATOR_KINDS:
            raise MissionError(f"actuator kind must be one of {', '.join(_ACTUATOR_KINDS)}, got {self.kind!r}")
        if int(self.index) != self.index or self.index < 0:
            raise MissionError(f"actuator index must be a non-negative integer, got {self.index!r}")
        if self.kind == "actuator":
            if not 1 <= self.index <= 6:
                raise MissionError(f"DO_SET_ACTUATOR index must be 1..6, got {self.index}")
            for name, v in (("on", self.on), ("off", self.off)):
                if not -1.0 <= v <= 1.0:
                    raise MissionError(f"DO_SET_ACTUATOR {name} value must be in -1..1, got {v}")
        if self.kind == "servo" and self.index < 1:
            raise MissionError(f"servo channel must be >= 1, got {self.index}")

    def command(self, on: bool) -> tuple[int, tuple[float, float, float, float, float, float, float]]:
        """The ``(MAV_CMD id, (param1..param7))`` that switches the countermeasure on or off."""
        value = float(self.on if on else self.off)
        if self.kind == "relay":
            return DO_SET_RELAY, (float(self.index), value, 0.0, 0.0, 0.0, 0.0, 0.0)
        if self.kind == "servo":
            return DO_SET_SERVO, (float(self.index), value, 0.0, 0.0, 0.0, 0.0, 0.0)
        params = [math.nan] * 6 + [0.0]
        params[self.index - 1] = value
        return DO_SET_ACTUATOR, tuple(params)  # type: ignore[return-value]

    def is_on(self, value: float) -> bool:
        """Whether an actuator reading ``value`` counts as "on" (closer to ``on`` than to ``off``)."""
        return abs(value - self.on) < abs(value - self.off)


def parse_actuator(text: str | Actuator | None) -> Actuator | None:
    """``relay:N`` | ``servo:CH:ON_PWM:OFF_PWM`` | ``actuator:N`` -> :class:`Actuator`.

    Raises
    ------
    MissionError
        Not one of these forms.
    """
    if text is None or isinstance(text, Actuator):
        return text
    parts = str(text).strip().split(":")
    try:
        if parts[0] == "relay" and len(parts) == 2:
            return Actuator("relay", int(parts[1]), 1.0, 0.0)
        if parts[0] == "servo" and len(parts) in (2, 4):
            on, off = (float(parts[2]), float(parts[3])) if len(parts) == 4 else (1900.0, 1100.0)
            return Actuator("servo", int(parts[1]), on, off)
        if parts[0] == "actuator" and len(parts) == 2:
            return Actuator("actuator", int(parts[1]), 1.0, -1.0)
    except ValueError:
        pass
    raise MissionError(f"--actuator {text!r}: use relay:N, servo:CH:ON_PWM:OFF_PWM or actuator:N")


def default_actuator(autopilot: int) -> Actuator:
    """The default countermeasure: PX4 (12) -> actuator 1 (+1 on, -1 off); otherwise relay 0.

    ArduPilot (3) relay 0 is RELAY1 (needs ``RELAY1_FUNCTION=1`` and a pin); PX4 answers relay and
    servo commands UNSUPPORTED but accepts ``DO_SET_ACTUATOR`` (see the field notes).
    """
    if int(autopilot) == AUTOPILOT_PX4:
        return Actuator("actuator", 1, 1.0, -1.0)
    return Actuator("relay", 0, 1.0, 0.0)
