"""Thread-safe read accessors of :class:`mission.vehicle.sim.Vehicle` (a mixin): logs, parameters,
state snapshots, the stored mission, waiting on a condition, JSON logs.

Each takes the vehicle's lock and returns copies, so a test or the GCS-side code can read them
while the vehicle's thread flies.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, Callable

from mission.vehicle.personality import ActuatorRecord, StoredItem, VehicleEvent, VehicleState

__all__ = ["VehicleAccessors"]


class VehicleAccessors:
    """Read accessors; needs the state of :class:`mission.vehicle.sim.Vehicle`."""

    _lock: Any
    autopilot: Any
    param_server: Any
    personality: Any
    speedup: float
    _telemetry: Any
    _mission: Any

    @property
    def actuator_log(self) -> list[ActuatorRecord]:
        """Every relay/servo/actuator setting executed, in order (a copy)."""
        with self._lock:
            return list(self.autopilot.actuator_log)

    @property
    def event_log(self) -> list[VehicleEvent]:
        """Every event (ARMED, REACHED, ATTACK, DETECTED, LANDED, ...), in order (a copy)."""
        with self._lock:
            return list(self.autopilot.event_log)

    @property
    def params(self) -> dict[str, float]:
        """Parameter values by name, in index order (a copy; :mod:`mission.vehicle.params`)."""
        with self._lock:
            return dict(self.param_server.values)

    def navigation(self) -> dict | None:
        """With ``gnss``: sim time, reference / true / estimated / receiver ENU positions (m),
        the EKF test ratio, the source in use and the estimate resets; None without it."""
        with self._lock:
            g = getattr(self, "gnss", None)
            if g is None:
                return None
            ref = self.autopilot.kin.position
            vec = lambda v: tuple(float(x) for x in v)  # noqa: E731
            return {"t": self.autopilot.sim_time, "reference": vec(ref),
                    "truth": vec(g.truth(ref)), "estimate": vec(g.estimate(ref)),
                    "receiver1": vec(g.receiver(1, ref)), "receiver2": vec(g.receiver(2, ref)),
                    "ratio": float(g.ratio), "source": g.source(), "resets": g.resets}

    @property
    def param_log(self) -> list[tuple[float, str, float]]:
        """Every parameter change as ``(sim_time, name, value)``, in order (a copy)."""
        with self._lock:
            return list(self.param_server.log)

    def state(self) -> VehicleState:
        """A snapshot of mode, arming, position, mission progress and outputs."""
        with self._lock:
            ap = self.autopilot
            lat, lon, alt, rel = ap.position()
            return VehicleState(ap.sim_time, ap.mode.name, ap.armed, self._telemetry.system_status(),
                                lat, lon, alt, rel, tuple(ap.kin.velocity), ap.on_ground,
                                ap.current, len(ap.items), ap.mission_state(),
                                ap.outputs.snapshot())

    def mission(self) -> list[StoredItem]:
        """The stored mission as a download would show it."""
        with self._lock:
            return self._mission.download_items()

    def wait(self, predicate: Callable[[VehicleState], bool], timeout: float) -> bool:
        """Poll :meth:`state` until ``predicate`` holds; False after ``timeout`` wall seconds."""
        end = time.monotonic() + timeout
        while True:
            if predicate(self.state()):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.005)

    def logs(self) -> dict:
        """Actuator and event logs as JSON-ready data."""
        with self._lock:
            return {"autopilot": self.personality.name, "speedup": self.speedup,
                    "home": list(self.autopilot.home),
                    "countermeasure": {"kind": self.autopilot.countermeasure.kind,
                                       "index": self.autopilot.countermeasure.index},
                    "actuator_log": [r.to_dict() for r in self.autopilot.actuator_log],
                    "event_log": [e.to_dict() for e in self.autopilot.event_log]}

    def dump_logs(self, path: str | os.PathLike) -> None:
        """Write :meth:`logs` to a JSON file."""
        with open(path, "w", encoding="utf-8") as f:
            json.dump(self.logs(), f, indent=1)
