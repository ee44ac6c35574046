"""Physical attacks on ArduPilot SITL (off by default): a GPS glitch while an attack is active.

The attack model of the paper is abstract: at stage k of an attacked edge the attacker attacks
(A) or not (NA). For SITL experiments ``fly --physical-attack gps-glitch`` makes each attack
physical: when the scheduler learns of an attack (``ATTACK seq=n``, reported by the embedded
vehicle's attacker or played by the GCS-side attacker of a ``--connect`` flight) the simulated
GPS fix is offset by (north, east) metres through SITL's simulation parameters -- ``SIM_GPS1_GLTCH_X``
/ ``_Y`` (ArduPilot 4.5+; latitude / longitude offsets in degrees) or, on older SITL builds,
``SIM_GPS_GLITCH_X`` / ``_Y`` -- and it is put back to 0 when the attack ends: when it is
detected (the countermeasure was on: the stopping state), when the next stage starts, and when
the flight ends for any reason (also on Ctrl-C and errors: a glitch is never left behind).

Parameter writes go through :func:`mission.link.param.set_param` (PARAM_SET, PARAM_VALUE echo,
retries) on a worker thread, so the scheduler never waits on them; the newest wanted state wins
(an "on" superseded by an "off" before it was sent is not sent). Every write is recorded
(:class:`GlitchChange`).

References
----------
ArduPilot SITL simulation parameters (SIM_GPS1_GLTCH_X/Y/Z, libraries/SITL/SIM_GPS.cpp);
MAVLink parameter protocol; S. Banik, S. D. Bopardikar, Section II (attack, detection and the
stopping state of Eq. V_k - lvl1).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from planner.errors import CommandError, LinkError, MissionError

from mission.link.param import GLITCH_NAMES, LEGACY_GLITCH_NAMES, read_param, set_param

__all__ = ["PHYSICAL_ATTACKS", "GLITCH_NAMES", "LEGACY_GLITCH_NAMES", "GLITCH_PARAMS",
           "GlitchChange", "GpsGlitch", "parse_offset"]

#: what ``--physical-attack`` accepts
PHYSICAL_ATTACKS = ("gps-glitch",)
#: the (latitude, longitude) glitch parameters a flight writes, newest naming first
GLITCH_PARAMS = (GLITCH_NAMES[:2], LEGACY_GLITCH_NAMES[:2])
_M_PER_DEG = math.pi / 180.0 * 6378137.0          # WGS84 equatorial: metres per degree of latitude
_OFF_KINDS = frozenset({"DETECTED", "STOP", "COMPLETE", "INCOMPLETE", "TIMEOUT", "INTERRUPTED"})


def parse_offset(text: str | tuple) -> tuple[float, float]:
    """``"N,E"`` metres (or a pair) -> (north, east); raises MissionError on bad input."""
    try:
        parts = [float(v) for v in (text.split(",") if isinstance(text, str) else text)]
    except (TypeError, ValueError):
        parts = []
    if len(parts) != 2 or not all(math.isfinite(v) for v in parts):
        raise MissionError(f"--glitch-offset {text!r}: give north,east in metres, e.g. 30,30")
    return parts[0], parts[1]


@dataclass(frozen=True)
class GlitchChange:
    """One write of the glitch parameters."""

    t: float                  # s since the flight's t0
    seq: int | None           # the attacked stage's item (None when switching off)
    on: bool
    lat_offset_deg: float
    lon_offset_deg: float
    attempts: int
    ok: bool
    message: str = ""

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class GpsGlitch:
    """A flight observer that mirrors the attack state onto SITL's GPS glitch parameters.

    Parameters
    ----------
    link : callable returning the current :class:`mission.link.connection.Link` (it changes on a reconnect)
    north, east : the glitch in metres; converted to degrees at ``latitude``
    latitude : degrees (the mission's home), for the east-west scale
    t0 : ``time.monotonic()`` the record's ``t`` counts from
    timeout, retries : per parameter write (:func:`mission.link.param.set_param`)
    """

    def __init__(self, link: Callable[[], Any], north: float = 30.0, east: float = 30.0, *,
                 latitude: float = 0.0, t0: float | None = None, timeout: float = 0.5,
                 retries: int = 3) -> None:
        self._link = link
        self.dlat = float(north) / _M_PER_DEG
        self.dlon = float(east) / (_M_PER_DEG * max(math.cos(math.radians(latitude)), 1e-6))
        self.t0 = time.monotonic() if t0 is None else float(t0)
        self.timeout, self.retries = float(timeout), int(retries)
        self.names: tuple[str, str] | None = None
        self.changes: list[GlitchChange] = []
        self._cv = threading.Condition()
        self._want: tuple[bool, int | None] = (False, None)
        self._have: tuple[bool, int | None] = (False, None)
        self._closing = False
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ set-up
    def probe(self) -> tuple[str, str]:
        """Find the glitch parameters on the vehicle (and zero them); returns their names.

        Raises
        ------
        CommandError
            The vehicle has neither naming (not ArduPilot SITL).
        """
        link = self._link()
        for names in GLITCH_PARAMS:
            try:
                read_param(link, names[0], timeout=self.timeout, retries=1)
            except CommandError:
                continue
            self.names = names
            self._write(False, None)
            self._thread = threading.Thread(target=self._worker, name="gps-glitch", daemon=True)
            self._thread.start()
            return names
        raise CommandError("--physical-attack gps-glitch: the vehicle has no "
                           f"{' or '.join(n[0] for n in GLITCH_PARAMS)} parameter "
                           "(only ArduPilot SITL simulates GPS glitches)")

    # ------------------------------------------------------------------ observer
    def on_plan(self, route: Any, sample: Any, mission: Any) -> None:
        pass

    def on_position(self, t: float, lat: float, lon: float, alt: float) -> None:
        pass

    def on_stage(self, decision: Any) -> None:
        if not decision.closed and self._want[0] and decision.seq != self._want[1]:
            self._set(False, None)                # a new stage: the last attack is over

    def on_event(self, event: Any) -> None:
        if event.kind == "ATTACK":
            self._set(True, event.seq)
        elif event.kind in _OFF_KINDS and self._want[0]:
            self._set(False, None)

    def on_finish(self, result: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ state
    def _set(self, on: bool, seq: int | None) -> None:
        with self._cv:
            self._want = (on, seq)
            self._cv.notify_all()

    def close(self, timeout: float = 3.0) -> None:
        """Glitch off (synchronously, best effort) and stop the worker; idempotent."""
        with self._cv:
            if self._closing:
                return
            self._closing = True
            self._want = (False, None)
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
        if self.names is not None and self._have[0]:
            self._write(False, None)

    def _worker(self) -> None:
        while True:
            with self._cv:
                while self._want == self._have and not self._closing:
                    self._cv.wait(0.5)
                want, closing = self._want, self._closing
            if want != self._have:
                self._write(*want)
            if closing and self._want == self._have:
                return

    def _write(self, on: bool, seq: int | None) -> None:
        x, y = (self.dlat, self.dlon) if on else (0.0, 0.0)
        attempts, ok, msg = 0, True, ""
        try:
            link = self._link()
            for name, value in zip(self.names, (x, y)):
                pv = set_param(link, name, value, timeout=self.timeout, retries=self.retries)
                attempts += pv.attempts
                if abs(pv.value - value) > 1e-9 + 1e-6 * abs(value):
                    ok, msg = False, f"{name} is {pv.value:g}, not {value:g}"
        except (CommandError, LinkError, OSError) as exc:
            ok, msg = False, " ".join(str(exc).split())
        self._have = (on, seq)          # also on failure: recorded, not retried forever
        self.changes.append(GlitchChange(time.monotonic() - self.t0, seq, on, x, y, attempts, ok,
                                         msg))
