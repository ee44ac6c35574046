"""Relays, servo outputs and DO_SET_ACTUATOR outputs of the simulated vehicle.

Each setting returns a ``MAV_RESULT`` (as ArduPilot / PX4 would answer the command) and,
when accepted, calls ``on_set(kind, index, value, previous, source, item_seq)`` so the
autopilot can log it and check for a detection.

References
----------
MAVLink ``MAV_CMD_DO_SET_RELAY`` (181: param1 instance from 0, param2 0/1 [2 = toggle]),
``MAV_CMD_DO_SET_SERVO`` (183: param1 channel from 1, param2 PWM),
``MAV_CMD_DO_SET_ACTUATOR`` (187: param1..6 = actuators 1..6 in -1..1, NaN = unchanged,
param7 = actuator set index); field notes: PX4 answers 181/183 UNSUPPORTED, ArduPilot
answers FAILED for an unconfigured relay (relay numbers from 0); PX4 moves a DO_SET_ACTUATOR
output only where ``PWM_MAIN_FUNCn`` maps "Offboard Actuator Set k" (:func:`px4_outputs`).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

from mission.vehicle.personality import (
    DO_SET_RELAY, DO_SET_SERVO, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED, Countermeasure, Personality,
)

OnSet = Callable[[str, int, float, "float | None", str, "int | None"], None]

SERVO_CHANNELS = range(1, 17)
MOTOR_CHANNELS = range(1, 5)  # quad: outputs 1-4 drive the motors


class ActuatorBank:
    """State of every output the simulation knows, plus the setting rules."""

    def __init__(self, personality: Personality, on_set: OnSet, relay_count: int | None = None):
        self.personality = personality
        count = personality.relay_count if relay_count is None else int(relay_count)
        self.relays: dict[int, float] = {i: 0.0 for i in range(count)}
        self.servos: dict[int, float] = {}
        self.actuators: dict[int, float] = {}
        self._on_set = on_set

    def value(self, kind: str, index: int) -> float | None:
        """Current value of an output (None if never set / not present)."""
        table = {"relay": self.relays, "servo": self.servos, "actuator": self.actuators}[kind]
        return table.get(index)

    def is_on(self, countermeasure: Countermeasure) -> bool:
        """Whether the countermeasure output is on."""
        return countermeasure.is_on(self.value(countermeasure.kind, countermeasure.index))

    def snapshot(self) -> dict:
        """Plain copy of all outputs: ``{"relay": {...}, "servo": {...}, "actuator": {...}}``."""
        return {"relay": dict(self.relays), "servo": dict(self.servos),
                "actuator": dict(self.actuators)}

    def set_relay(self, index: float, setting: float, source: str, item_seq: int | None = None) -> int:
        """``MAV_CMD_DO_SET_RELAY``; returns the MAV_RESULT."""
        if DO_SET_RELAY in self.personality.unsupported_commands:
            return MAV_RESULT_UNSUPPORTED
        if not _is_int(index) or int(index) not in self.relays:
            return MAV_RESULT_FAILED
        if not _is_int(setting) or int(setting) not in (0, 1, 2):
            return MAV_RESULT_DENIED
        i = int(index)
        previous = self.relays[i]
        value = (1.0 - previous) if int(setting) == 2 else float(int(setting))
        self.relays[i] = value
        self._on_set("relay", i, value, previous, source, item_seq)
        return MAV_RESULT_ACCEPTED

    def set_servo(self, channel: float, pwm: float, source: str, item_seq: int | None = None) -> int:
        """``MAV_CMD_DO_SET_SERVO``; returns the MAV_RESULT."""
        if DO_SET_SERVO in self.personality.unsupported_commands:
            return MAV_RESULT_UNSUPPORTED
        if not _is_int(channel) or int(channel) not in SERVO_CHANNELS or int(channel) in MOTOR_CHANNELS:
            return MAV_RESULT_FAILED
        if not math.isfinite(pwm) or not 0 <= pwm <= 65535:
            return MAV_RESULT_DENIED
        c = int(channel)
        previous = self.servos.get(c)
        self.servos[c] = float(round(pwm))
        self._on_set("servo", c, self.servos[c], previous, source, item_seq)
        return MAV_RESULT_ACCEPTED

    def set_actuators(self, values: Sequence[float], set_index: float, source: str,
                      item_seq: int | None = None) -> int:
        """``MAV_CMD_DO_SET_ACTUATOR``: ``values`` = param1..6 (NaN = leave), ``set_index`` = param7."""
        base = 0 if not math.isfinite(set_index) else int(set_index)
        if base < 0 or not _is_int(set_index if math.isfinite(set_index) else 0):
            return MAV_RESULT_DENIED
        if any(math.isfinite(v) and not -1.0 <= v <= 1.0 for v in values):
            return MAV_RESULT_DENIED
        for i, v in enumerate(values):
            if math.isfinite(v):
                index = base * 6 + i + 1
                previous = self.actuators.get(index)
                self.actuators[index] = float(v)
                self._on_set("actuator", index, float(v), previous, source, item_seq)
        return MAV_RESULT_ACCEPTED


def _is_int(v: float) -> bool:
    return math.isfinite(v) and float(v) == int(v)


# --------------------------------------------------------------------------- PX4 output mapping
PX4_OUTPUTS = 16                   # SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS channels (SIH)
PX4_MOTOR_FUNCTIONS = range(101, 113)      # PWM_MAIN_FUNCn "Motor 1".."Motor 12"
PX4_OFFBOARD_FUNCTIONS = range(301, 307)   # "Offboard Actuator Set 1".."6" (DO_SET_ACTUATOR p1..p6)
PX4_DISARMED_PWM, PX4_MOTOR_PWM = 900, 1500


def px4_outputs(functions: Sequence[int], armed: bool, actuators: dict[int, float]) -> list[int]:
    """PWM (µs) of PX4's outputs 1..16 (field notes, PX4 SIH): disarmed every output at its
    disarmed value 900; armed, a motor output (function 101..112) at 1500 (hover), an output
    mapped to "Offboard Actuator Set k" (function 300 + k) at ``1500 + 500 * value`` of
    DO_SET_ACTUATOR param k (+1 -> 2000, -1 -> 1000; never set -> 900), anything else 900.

    ``functions`` are ``PWM_MAIN_FUNC1..n`` (outputs past them are unmapped)."""
    out = []
    for ch in range(1, PX4_OUTPUTS + 1):
        func = int(functions[ch - 1]) if ch <= len(functions) else 0
        pwm = PX4_DISARMED_PWM
        if armed and func in PX4_MOTOR_FUNCTIONS:
            pwm = PX4_MOTOR_PWM
        elif armed and func in PX4_OFFBOARD_FUNCTIONS:
            value = actuators.get(func - 300)
            if value is not None and math.isfinite(value):
                pwm = int(round(1500 + 500 * min(1.0, max(-1.0, value))))
        out.append(pwm)
    return out
