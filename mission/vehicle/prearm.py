"""Pre-arm checks of the simulated vehicle, on *simulated* time (scaled by the speedup).

A real autopilot refuses to arm until its estimator is ready, and says why. The timelines
below are the recorded ones (simulated seconds since boot; ``/work/shared/flightlogs``):

ArduCopter 4.7 SITL (``arducopter-4-gps-glitch.tlog`` from 11.7 s, ``-2-``/``-3-`` from
~20 s): every refused ``COMPONENT_ARM_DISARM`` gets ``COMMAND_ACK`` FAILED and these
STATUSTEXTs (severity CRITICAL):

====================  ==================================================================
until 13.5 s          ``Arm: Accels inconsistent``, ``Arm: AHRS: waiting for home``
until 20.0 s          ``Arm: Gyros inconsistent``, ``Arm: AHRS: waiting for home``
until 23.0 s          ``Arm: Gyros inconsistent``, ``Arm: Need Position Estimate``
until 41.6 s          ``Arm: Need Position Estimate``
====================  ==================================================================

and, unasked: at 20.0 s the EKF origin and home are set (GPS_GLOBAL_ORIGIN, HOME_POSITION,
``EKF3 IMU0 origin set``, ``Field Elevation Set: 584m``, ``EKF3 IMU1 origin set``); at ~30 s
``PreArm: Need Position Estimate`` (ArduPilot repeats a failing pre-arm check every 30 s); at
41.6 s ``EKF3 IMU0 is using GPS`` / ``EKF3 IMU1 is using GPS``, and arming is accepted from then
on (first accepted attempt in the logs: 42.1 s).

PX4 (field notes): ``MAV_RESULT_TEMPORARILY_REJECTED`` for ~5 s after start, then accepted;
the refusal text is PX4's commander one, ``Arming denied: Resolve system health failures first``.

The ``seconds`` option (:class:`mission.vehicle.sim.Vehicle` ``prearm_seconds``, simulated seconds;
default the personality's real value, 41.6 / 5.0) scales the whole timeline, so a test can
shorten it and keep the sequence. ``boot_at`` (simulated s) starts the timeline at a later
boot: after ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN`` the vehicle makes a new :class:`PreArm` and
the pre-arm wait starts again (:mod:`mission.vehicle.sim`).

``checks``: more pre-arm checks, each a callable returning its refusal texts (empty: passes),
asked at every arming attempt after the boot and by :meth:`PreArm.ready` (SYS_STATUS's
pre-arm bit), e.g. ArduPilot's second receiver configured but not found at boot
(:func:`mission.vehicle.gnss.second_receiver_refusal`: ``Arm: GPS 2 still configuring this
GPS``, ``GPS 2: was not found``), which no waiting cures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from mission.vehicle.personality import SEV_CRITICAL, SEV_INFO, Personality

__all__ = ["PreArm", "PrearmEvent", "ARDUPILOT_PHASES", "PX4_PHASES", "PREARM_REPEAT"]

#: (until, refusal texts) in simulated seconds at the real timeline (module docstring)
ARDUPILOT_PHASES = (
    (13.5, ("Arm: Accels inconsistent", "Arm: AHRS: waiting for home")),
    (20.0, ("Arm: Gyros inconsistent", "Arm: AHRS: waiting for home")),
    (23.0, ("Arm: Gyros inconsistent", "Arm: Need Position Estimate")),
    (41.6, ("Arm: Need Position Estimate",)),
)
PX4_PHASES = ((5.0, ("Arming denied: Resolve system health failures first",)),)
ARDUPILOT_HOME_AT = 20.0
PREARM_REPEAT = 30.0   # ArduPilot shows a failing pre-arm check every 30 s ("PreArm: ...")


@dataclass(frozen=True)
class PrearmEvent:
    """Something the vehicle reports by itself at ``time``: ``kind`` ``"text"`` (a STATUSTEXT
    with ``severity``) or ``"home"`` (home and EKF origin set: HOME_POSITION, GPS_GLOBAL_ORIGIN)."""

    time: float
    kind: str
    severity: int = SEV_INFO
    text: str = ""


class PreArm:
    """The pre-arm state of one vehicle (module docstring).

    Parameters
    ----------
    personality : Personality
    seconds : float, optional
        Simulated seconds until arming is possible (default ``personality.prearm_seconds``).
    home_alt : float
        Home altitude AMSL (m), for ArduPilot's "Field Elevation Set" text.
    boot_at : float
        Simulated time of the boot the timeline starts at (0: the first; later after a reboot).
    checks : iterable of callables ``() -> tuple[str, ...]``
        More pre-arm checks (module docstring).
    """

    def __init__(self, personality: Personality, seconds: float | None = None,
                 home_alt: float = 0.0, *, boot_at: float = 0.0,
                 checks: Iterable[Callable[[], tuple[str, ...]]] = ()):
        real = float(personality.prearm_seconds)
        self.seconds = real if seconds is None else max(0.0, float(seconds))
        self.boot_at = b = float(boot_at)
        self.checks = list(checks)
        scale = self.seconds / real if real > 0 else 0.0
        ardupilot = personality.name == "ardupilot"
        phases = ARDUPILOT_PHASES if ardupilot else PX4_PHASES
        self.phases = tuple((b + until * scale, texts) for until, texts in phases)
        self.home_at = b + (ARDUPILOT_HOME_AT if ardupilot else real) * scale
        self.home_set = False
        self._events = list(self._timeline(ardupilot, scale, home_alt))
        self._next = 0

    def _timeline(self, ardupilot: bool, scale: float, home_alt: float):
        yield PrearmEvent(self.home_at, "home")
        if not ardupilot:
            return
        yield PrearmEvent(self.home_at, "text", SEV_INFO, "EKF3 IMU0 origin set")
        yield PrearmEvent(self.home_at, "text", SEV_INFO, f"Field Elevation Set: {home_alt:.0f}m")
        yield PrearmEvent(self.home_at, "text", SEV_INFO, "EKF3 IMU1 origin set")
        t = PREARM_REPEAT * scale
        while 0 < t < self.seconds:
            yield PrearmEvent(self.boot_at + t, "text", SEV_CRITICAL, "PreArm: Need Position Estimate")
            t += PREARM_REPEAT * scale
        for imu in (0, 1):
            yield PrearmEvent(self.boot_at + self.seconds, "text", SEV_INFO,
                              f"EKF3 IMU{imu} is using GPS")

    def _timeline_ready(self, sim_time: float) -> bool:
        return sim_time >= self.boot_at + self.seconds

    def _failed_checks(self) -> tuple[str, ...]:
        return tuple(text for check in self.checks for text in check())

    def ready(self, sim_time: float) -> bool:
        """Whether the checks pass at ``sim_time`` (simulated seconds; the timeline counts from
        :attr:`boot_at`), the extra ``checks`` included."""
        return self._timeline_ready(sim_time) and not self._failed_checks()

    def refusal(self, sim_time: float) -> tuple[str, ...]:
        """The STATUSTEXTs of an arming attempt refused at ``sim_time`` (empty when ready): the
        timeline's phase, then every failing extra check (ArduPilot reports each failing check)."""
        texts: tuple[str, ...] = ()
        if not self._timeline_ready(sim_time):
            texts = self.phases[-1][1]
            for until, phase in self.phases:
                if sim_time < until:
                    texts = phase
                    break
        return texts + self._failed_checks()

    def first_refusal(self) -> tuple[str, ...]:
        """The texts of the earliest phase (an attempt while the vehicle still boots)."""
        return self.phases[0][1]

    def due(self, sim_time: float) -> list[PrearmEvent]:
        """The events that became due up to ``sim_time``, each once, in order."""
        out = []
        while self._next < len(self._events) and self._events[self._next].time <= sim_time:
            ev = self._events[self._next]
            self._next += 1
            if ev.kind == "home":
                self.home_set = True
            out.append(ev)
        return out
