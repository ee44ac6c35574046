"""The countermeasure plugin interface (``fly --countermeasure NAME``).

The game's "defend" (D) is a countermeasure switched on for a stage; "detected" is the stopping
state (Eq. V_k - lvl1): the attack is found and disabled. A :class:`Countermeasure` says how
both happen on a vehicle:

``switch(on, t)``
    The sortie's countermeasure output was just commanded on / off through the link: the
    scheduler's ``COMMAND_LONG`` of the stage (DO_SET_RELAY / DO_SET_SERVO / DO_SET_ACTUATOR,
    :class:`mission.link.items.Actuator`; ACK-checked, re-sent and confirmed by the vehicle's
    output report as before). ``t`` is the flight's clock (wall s since its start). A plugin
    arms or disarms its detector here (and may send more over ``link`` itself).
``types`` / ``feed(msg, host)``
    The detector: every telemetry message of ``types`` (besides what the scheduler reads) is
    fed with ``host``, the :class:`~mission.flight.scheduler.Scheduler` (its open stage,
    ``cm_on``, clock). ``feed`` returns ``[("DETECTED", seq), ...]``: detections with the stage
    they belong to, applied by the rule the .tlog rebuild shares
    (:class:`mission.flight.progress.ProgressRules`); the detection's time is the event's.
    ``booked`` True: the detection is not measured but reported by an external device (the
    embedded vehicle or the GCS-side attacker, at once when the output is on while attacked).
``mitigate(seq, host)``
    What happens at detection (the stopping state), before the attack is disabled.
``restore(link)``
    Put back every parameter and stream rate the sortie changed (called by the sortie's
    teardown, :meth:`mission.flight.steps.Sortie.close`: at the end, on errors, on Ctrl-C);
    idempotent, never raises; returns one line per failure.
``stage_fields(decision, host)``
    The stage's measured cost components (:data:`COST_COMPONENTS`,
    :func:`mission.flight.countermeasures.measure.stage_measures`), stored on the closed
    :class:`~mission.flight.records.StageDecision`.

``vehicle_options(seed)`` are the embedded vehicle's options the plugin needs (e.g. the GNSS
physics, :mod:`mission.vehicle.gnss`); ``physical_attack`` the attack it is meant for, made
physical by default (``gps-glitch``); ``prepare(link)`` checks and configures the vehicle
before the upload (a refusal leaves it as it was).

``configure(link, reboot=True)`` runs first, before the sortie asks for any stream: parameters
the autopilot reads only at boot (ArduPilot's second GNSS receiver). It returns the one line
saying why the autopilot must now reboot (the sortie reboots it, :func:`mission.link.reboot.reboot`,
and goes on with the link that comes back, asking for its streams after the reboot), or None;
with ``reboot`` False (``--no-reboot``) it refuses in one line before changing anything.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

from planner.errors import CommandError, LinkError

from mission.flight.countermeasures.measure import COST_COMPONENTS, stage_measures

__all__ = ["Countermeasure", "ParamChange", "COST_COMPONENTS"]


@dataclass(frozen=True)
class ParamChange:
    """One parameter write of a countermeasure (``restore`` True: putting it back)."""

    t: float
    name: str
    value: float
    previous: float
    ok: bool
    restore: bool = False
    message: str = ""

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class Countermeasure:
    """Base class: the booked relay behaviour with no detector (module docstring)."""

    name = "base"
    booked = True
    physical_attack: str | None = None
    types: frozenset = frozenset()

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.on = False
        self.switches: list[tuple[float, bool]] = []
        self.changes: list[ParamChange] = []
        self.truth: list[tuple[float, float, float]] = []    # (t, lat, lon) from SIMSTATE
        self._original: dict[str, float] = {}
        self._detected: set[int] = set()
        self._lock = threading.Lock()
        self._restored = False
        self.link: Any = None
        self.glitch: Any = None          # the physical attack (its ``changes``), if any

    # ------------------------------------------------------------------ set-up
    def bind(self, link: Any, t0: float) -> "Countermeasure":
        """The callable giving the current link (it changes on a reconnect) and the clock."""
        self.link, self.t0 = link, float(t0)
        return self

    def vehicle_options(self, seed: int | None) -> dict:
        """Options the embedded vehicle needs for this countermeasure."""
        return {}

    def configure(self, link: Any, *, reboot: bool = True) -> str | None:
        """Boot-time parameters, before any stream is asked for; why a reboot is needed now (one
        line) or None (module docstring)."""
        return None

    def prepare(self, link: Any) -> list[tuple[str, str]]:
        """Check / configure the vehicle before the upload; ``(event kind, text)`` to report."""
        return []

    # ------------------------------------------------------------------ flight
    def switch(self, on: bool, t: float) -> None:
        """The output was commanded ``on`` at flight time ``t`` (module docstring)."""
        self.on = bool(on)
        self.switches.append((float(t), bool(on)))

    def feed(self, msg: Any, host: Any) -> list[tuple[str, int]]:
        """One telemetry message; the detections it completes."""
        return []

    def mitigate(self, seq: int, host: Any) -> None:
        """At detection of the attack on item ``seq`` (the stopping state)."""

    def detected_seqs(self) -> set[int]:
        """Items whose attack this countermeasure detected (a copy; thread-safe)."""
        with self._lock:
            return set(self._detected)

    def stage_fields(self, decision: Any, host: Any) -> dict:
        """The measured cost components of a closing stage (:data:`COST_COMPONENTS`)."""
        return stage_measures(decision, host, self.switches, self.truth, self.glitch)

    # ------------------------------------------------------------------ parameters
    def _now(self) -> float:
        return time.monotonic() - self.t0

    def set_param(self, link: Any, name: str, value: float, *, restore: bool = False) -> bool:
        """Write ``name`` (echo-checked), remembering its first value for :meth:`restore`."""
        from mission.link.param import read_param, set_param

        try:
            if not restore and name not in self._original:
                self._original[name] = read_param(link, name, timeout=0.5, retries=2).value
            prev = self._original.get(name, float("nan"))
            pv = set_param(link, name, value, timeout=0.5, retries=3)
            ok, msg = abs(pv.value - value) <= 1e-6 * max(1.0, abs(value)), ""
            if not ok:
                msg = f"{name} is {pv.value:g}, not {value:g}"
        except (CommandError, LinkError, OSError) as exc:
            prev, ok, msg = self._original.get(name, float("nan")), False, " ".join(str(exc).split())
        self.changes.append(ParamChange(self._now(), name, float(value), float(prev), ok, restore,
                                        msg))
        return ok

    def restore(self, link: Any) -> list[str]:
        """Every parameter :meth:`set_param` changed back to its first value (last first)."""
        if self._restored or link is None:
            return []
        self._restored = True
        bad = []
        for name, value in reversed(list(self._original.items())):
            if not self.set_param(link, name, value, restore=True):
                bad.append(f"{name} not restored to {value:g}: {self.changes[-1].message}")
        return bad
