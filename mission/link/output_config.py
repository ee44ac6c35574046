"""Which output channel shows a PX4 actuator-set countermeasure, and making one show it.

PX4 moves an output for ``MAV_CMD_DO_SET_ACTUATOR`` only when the output's function parameter
(``PWM_MAIN_FUNCn``) is "Offboard Actuator Set i" (300 + i); otherwise the command is ACCEPTED and
nothing moves (field notes). :func:`find_output_channel` reads ``PWM_MAIN_FUNC1..`` to find the
channel already mapped; :func:`configure_output` maps channel ``n`` (``fly --configure-output n``)
at run time (no reboot needed on PX4) and returns what restores the previous function at the
end of the sortie. Integer parameters travel byte-wise in PARAM_SET's float field
(:func:`mission.link.param.set_param` with ``MAV_PARAM_TYPE_INT32``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.errors import CommandError, LinkError, MissionError

__all__ = ["OutputChange", "find_output_channel", "configure_output", "ACTUATOR_SET_FUNCTION",
           "MAX_CHANNELS"]

#: PX4 output function of "Offboard Actuator Set 1" (set i is 300 + i).
ACTUATOR_SET_FUNCTION = 300
MAX_CHANNELS = 16


def _func_name(channel: int) -> str:
    return f"PWM_MAIN_FUNC{channel}"


@dataclass
class OutputChange:
    """A function parameter ``fly`` changed, and its value before (restored at the end)."""

    name: str
    previous: float
    value: float
    restored: bool = False

    def restore(self, link: Any) -> str:
        """Put the previous function back; '' or one line saying why it failed (never raises)."""
        from mission.link.param import MAV_PARAM_TYPE_INT32, set_param

        if self.restored:
            return ""
        try:
            set_param(link, self.name, self.previous, type=MAV_PARAM_TYPE_INT32, timeout=0.3, retries=3)
            self.restored = True
            return ""
        except (CommandError, LinkError, OSError) as exc:
            return f"could not restore {self.name} = {self.previous:g}: {exc}"

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def find_output_channel(link: Any, actuator: Any, *, channels: int = 8,
                        timeout: float = 0.2) -> int | None:
    """The first channel whose ``PWM_MAIN_FUNCn`` is "Offboard Actuator Set ``actuator.index``",
    None if none is (or the vehicle has no such parameters: the first unanswered read stops)."""
    from mission.link.param import read_param

    want = ACTUATOR_SET_FUNCTION + int(actuator.index)
    for ch in range(1, channels + 1):
        try:
            value = read_param(link, _func_name(ch), timeout=timeout, retries=1).value
        except (CommandError, LinkError):
            return None
        if int(round(value)) == want:
            return ch
    return None


def configure_output(link: Any, actuator: Any, channel: int) -> OutputChange:
    """Map output ``channel`` to the actuator's set (PWM_MAIN_FUNC``channel`` = 300 + index).

    Raises
    ------
    MissionError
        Not an actuator-set countermeasure, or a channel out of 1..16.
    CommandError, LinkError
        The vehicle has no such parameter or did not take the value.
    """
    from mission.link.param import MAV_PARAM_TYPE_INT32, read_param, set_param

    if actuator.kind != "actuator":
        raise MissionError(f"--configure-output maps a PX4 output to DO_SET_ACTUATOR's actuator set; "
                           f"the countermeasure is a {actuator.kind}")
    if not 1 <= int(channel) <= MAX_CHANNELS:
        raise MissionError(f"--configure-output {channel}: the output channel must be 1..{MAX_CHANNELS}")
    name = _func_name(int(channel))
    previous = read_param(link, name).value
    value = float(ACTUATOR_SET_FUNCTION + int(actuator.index))
    set_param(link, name, value, type=MAV_PARAM_TYPE_INT32)
    return OutputChange(name, float(previous), value)
