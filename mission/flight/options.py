"""How a sortie is flown: :class:`FlightOptions`, grouped by concern (link, attacker, recording,
timing, embedded vehicle), for :func:`mission.flight.fly.fly`.

``fly(roadmap, seed=7, connect="tcp:127.0.0.1:5760", physical_attack="gps-glitch")`` keeps the
flat keyword form for scripts: :meth:`FlightOptions.from_kwargs` puts each keyword in its group
(:data:`KEYWORDS`), and an unknown keyword is a ``TypeError`` as for any Python function.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable

__all__ = ["MAX_SPEEDUP", "MAX_RUNS", "FlightOptions", "LinkOptions", "AttackOptions",
           "RecordingOptions", "TimingOptions",
           "EmbeddedOptions", "KEYWORDS"]


#: the fastest simulated clock a vehicle accepts (a larger one is a typo, and overflows time
#: fields); the embedded vehicle's own limit, ``mission.vehicle.sim.MAX_SPEEDUP``, is the same
MAX_SPEEDUP = 1e6
#: the most sorties one ``simulate`` / batch job runs
MAX_RUNS = 100_000_000


@dataclass(frozen=True)
class LinkOptions:
    """The vehicle link. ``connect``: MAVLink URL (None: start the embedded vehicle);
    ``signing_key``: MAVLink 2 signing (file or 32 bytes); ``backend``: "pymavlink" | "mavsdk"
    upload; ``configure_output``: PX4 output channel to map to the actuator set for the sortie;
    ``via``: tests, callable(vehicle) -> URL reaching the embedded vehicle (e.g. a loss proxy)."""

    connect: str | None = None
    signing_key: str | os.PathLike | bytes | None = None
    backend: str = "pymavlink"
    configure_output: int | None = None
    via: Callable[[Any], str] | None = None


@dataclass(frozen=True)
class AttackOptions:
    """The attacker (:func:`mission.flight.live_attacker.attacker_model`): a fixed edge (u, v) and/or a
    per-stage policy "equilibrium" | "always" | "never", its seed, and the physical attack
    ("gps-glitch") with its (north, east) offset in metres."""

    attack_edge: tuple | None = None
    attack_policy: str | None = None
    attacker_seed: int | None = None
    physical_attack: str | None = None
    glitch_offset: Any = (30.0, 30.0)


@dataclass(frozen=True)
class RecordingOptions:
    """What is recorded: a rerun ``rrd`` (written by ``recorder(result, rrd)``, which the caller
    supplies: :func:`mission.flight.fly` gives replay's flight recorder), a ``tlog`` of all traffic,
    and a live ``observer`` (:class:`mission.flight.records.FlightObserver`)."""

    rrd: str | os.PathLike | None = None
    tlog: str | os.PathLike | None = None
    observer: Any = None
    recorder: Callable[[Any, Any], None] | None = None


@dataclass(frozen=True)
class TimingOptions:
    """Clocks and patience: the embedded vehicle's ``speedup``; the flight's wall ``timeout``
    (None: generous for the embedded vehicle, none with ``connect``); ``silence`` s before the
    link counts as lost; the scheduler's ACK wait / re-sends; the early release."""

    speedup: float | None = None
    timeout: float | None = None
    silence: float = 2.0
    command_timeout: float = 0.3
    command_retries: int = 3
    release: bool = True


@dataclass(frozen=True)
class EmbeddedOptions:
    """The embedded vehicle (no ``connect``): its personality and extra
    :class:`mission.vehicle.sim.Vehicle` options (``boot_seconds``, ``prearm_seconds``, ...)."""

    autopilot: str = "ardupilot"
    vehicle_options: dict | None = None


@dataclass(frozen=True)
class FlightOptions:
    """Everything :func:`mission.flight.fly.fly` needs besides the roadmap.

    ``seed``: the defender's seed (path, decisions; None draws one); ``solver`` / ``route``: the
    meta-game solver or an already solved route; ``bake``: decisions baked into the mission;
    ``end``: "land" | "rtl" | "loiter"; ``actuator``: the countermeasure output (``relay:0``,
    ...); ``countermeasure``: the countermeasure plugin's name ("relay", "gnss-crosscheck";
    :mod:`mission.flight.countermeasures`) or an instance; ``no_reboot``: never reboot the
    autopilot for the countermeasure (``--no-reboot``: gnss-crosscheck then refuses in one line,
    before changing anything, when ArduPilot needs a reboot for a new receiver); ``fence``:
    upload the roadmap world's geofence and rally points after the mission (``--no-fence``: False);
    ``defend_policy``: None (the equilibrium y_k*) or a fixed "always" / "never" for every
    stage (``--defend-policy``; calibration flights force the stage condition with it, and
    the stopping state still switches off after the L-th detection); ``on_abort``: "rtl" |
    "land", what an airborne vehicle is told when the sortie must be abandoned (after the
    countermeasure is switched off; ``--on-abort``).
    """

    seed: int | None = None
    solver: str = "auto"
    route: Any = None
    bake: bool = False
    end: str = "land"
    actuator: Any = None
    countermeasure: Any = "relay"
    no_reboot: bool = False
    fence: bool = True
    defend_policy: str | None = None
    on_abort: str = "rtl"
    link: LinkOptions = field(default_factory=LinkOptions)
    attack: AttackOptions = field(default_factory=AttackOptions)
    recording: RecordingOptions = field(default_factory=RecordingOptions)
    timing: TimingOptions = field(default_factory=TimingOptions)
    embedded: EmbeddedOptions = field(default_factory=EmbeddedOptions)

    @classmethod
    def from_kwargs(cls, base: "FlightOptions | None" = None, **kwargs: Any) -> "FlightOptions":
        """``base`` (default: all defaults) with the flat keywords of :data:`KEYWORDS` applied."""
        opts = base if base is not None else cls()
        groups: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for key, value in kwargs.items():
            group = KEYWORDS.get(key)
            if group is None:
                raise TypeError(f"fly() got an unexpected keyword argument {key!r}")
            if group == "":
                top[key] = value
            else:
                groups.setdefault(group, {})[key] = value
        for group, values in groups.items():
            top[group] = replace(getattr(opts, group), **values)
        return replace(opts, **top)


def _keywords() -> dict[str, str]:
    out = {f.name: "" for f in fields(FlightOptions) if f.name not in
           ("link", "attack", "recording", "timing", "embedded")}
    for group, kind in (("link", LinkOptions), ("attack", AttackOptions),
                        ("recording", RecordingOptions), ("timing", TimingOptions),
                        ("embedded", EmbeddedOptions)):
        out.update({f.name: group for f in fields(kind)})
    return out


#: flat keyword of ``fly()`` -> its group in :class:`FlightOptions` ("" = top level)
KEYWORDS: dict[str, str] = _keywords()
