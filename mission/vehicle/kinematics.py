"""Point-mass kinematics of the simulated multicopter in local ENU (metres, sim seconds).

The vehicle flies straight lines between targets at a horizontal and a vertical speed
limit; a leg of horizontal length ``h`` and climb ``dz`` takes
``max(h / v_h, |dz| / v_v)`` and is flown at constant velocity, so it ends *exactly* on
its target whatever the step size (``step`` carries the time left over after an arrival
into the next activity). No MAVLink here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Hashable

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SpeedLimits:
    """Cruise speeds in m/s of simulated time."""

    horizontal: float = 10.0
    vertical: float = 3.0

    def __post_init__(self) -> None:
        if not (self.horizontal > 0 and self.vertical > 0):
            raise ValueError(f"speeds must be > 0, got {self.horizontal}, {self.vertical}")


def leg_duration(start: Vec3, end: Vec3, limits: SpeedLimits) -> float:
    """Time to fly the straight leg ``start -> end`` within both speed limits.

    Parameters
    ----------
    start, end : (east, north, up) in metres
    limits : SpeedLimits

    Returns
    -------
    float
        ``max(horizontal distance / v_h, |climb| / v_v)`` in seconds (0 for a null leg).
    """
    h = math.hypot(end[0] - start[0], end[1] - start[1])
    return max(h / limits.horizontal, abs(end[2] - start[2]) / limits.vertical)


class Kinematics:
    """Position and the current activity (a leg, a hold, or nothing).

    ``on_done(tag)`` is called when a leg ends or a timed hold expires; it may start the
    next activity, which then gets the rest of the step.
    """

    MAX_ACTIVITIES_PER_STEP = 10000

    def __init__(self, position: Vec3 = (0.0, 0.0, 0.0), limits: SpeedLimits | None = None):
        self.position: Vec3 = tuple(float(v) for v in position)  # type: ignore[assignment]
        self.velocity: Vec3 = (0.0, 0.0, 0.0)
        self.limits = limits or SpeedLimits()
        self.heading = 0.0  # degrees from north, last direction of horizontal motion
        self.time = 0.0  # simulated seconds; at an ``on_done`` call: the exact end time
        self._leg: tuple[Vec3, Vec3, float, float] | None = None  # start, end, duration, elapsed
        self._hold: float | None = None  # seconds left; math.inf = forever
        self._tag: Hashable | None = None

    @property
    def tag(self) -> Hashable | None:
        """Tag of the current activity (None when idle)."""
        return self._tag

    @property
    def target(self) -> Vec3 | None:
        """End of the current leg, or None."""
        return self._leg[1] if self._leg else None

    def goto(self, end: Vec3, tag: Hashable) -> None:
        """Start a straight leg from the current position to ``end``."""
        end = tuple(float(v) for v in end)  # type: ignore[assignment]
        self._leg = (self.position, end, leg_duration(self.position, end, self.limits), 0.0)
        self._hold = None
        self._tag = tag
        self._set_velocity()

    def hold(self, seconds: float | None, tag: Hashable) -> None:
        """Stay in place for ``seconds`` (None = until told otherwise)."""
        self._leg = None
        self._hold = math.inf if seconds is None else max(0.0, float(seconds))
        self._tag = tag
        self.velocity = (0.0, 0.0, 0.0)

    def stop(self) -> None:
        """Drop the current activity (stand still, no callbacks)."""
        self._leg = None
        self._hold = None
        self._tag = None
        self.velocity = (0.0, 0.0, 0.0)

    def set_limits(self, limits: SpeedLimits) -> None:
        """Change speeds; a leg in progress continues from here at the new speeds."""
        self.limits = limits
        if self._leg is not None:
            self.goto(self._leg[1], self._tag)

    def _set_velocity(self) -> None:
        start, end, duration, _ = self._leg  # type: ignore[misc]
        if duration <= 0:
            self.velocity = (0.0, 0.0, 0.0)
            return
        self.velocity = tuple((e - s) / duration for s, e in zip(start, end))  # type: ignore[assignment]
        if math.hypot(self.velocity[0], self.velocity[1]) > 1e-9:
            self.heading = math.degrees(math.atan2(self.velocity[0], self.velocity[1])) % 360.0

    def step(self, dt: float, on_done: Callable[[Hashable], None]) -> int:
        """Advance ``dt`` seconds; returns how many activities ended.

        During ``on_done`` callbacks ``self.time`` is the exact time the activity ended.
        """
        ended = 0
        remaining = max(0.0, float(dt))
        while ended < self.MAX_ACTIVITIES_PER_STEP:
            if self._leg is not None:
                start, end, duration, elapsed = self._leg
                left = max(duration - elapsed, 0.0)
                if left > remaining:
                    elapsed += remaining
                    f = elapsed / duration
                    self.position = tuple(s + (e - s) * f for s, e in zip(start, end))  # type: ignore[assignment]
                    self._leg = (start, end, duration, elapsed)
                    break
                remaining -= left
                self.time += left
                self.position = end
                tag = self._tag
                self._leg, self._tag = None, None
                self.velocity = (0.0, 0.0, 0.0)
                ended += 1
                on_done(tag)
                continue
            if self._hold is not None:
                if self._hold > remaining:
                    self._hold -= remaining
                    break
                remaining -= self._hold
                self.time += self._hold
                tag = self._tag
                self._hold, self._tag = None, None
                ended += 1
                on_done(tag)
                continue
            break
        self.time += remaining
        return ended
