"""Small pieces of the flight recorder (:mod:`replay.flight`): event levels, the record of what
was written, stage texts and close times."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .viewer import ViewerProcess

__all__ = ["event_level", "FlightRecording", "measured_text", "measured_scalars", "MEASURED_PATHS"]

#: entity path of each measured stage component the flight recorder plots (at the stage's end)
MEASURED_PATHS = {"detection_latency": "flight/detection_latency_s",
                  "undetected_seconds": "flight/undetected_s",
                  "cross_track": "flight/cross_track_m", "position_error": "flight/position_error_m"}

_LEVELS = {"ATTACK": "ERROR", "DETECTED": "WARN", "INCOMPLETE": "ERROR", "TIMEOUT": "ERROR",
           "INTERRUPTED": "ERROR", "MISSED": "WARN", "LINK_LOST": "WARN", "COMMAND_FAILED": "WARN",
           "RECONNECT_FAILED": "WARN", "OBSERVER_ERROR": "WARN", "DISARMED": "WARN",
           "FENCE_BREACH": "WARN", "REACHED": "DEBUG"}


def event_level(kind: str) -> str:
    """TextLog level of a :class:`mission.flight.records.FlightEvent` kind: ATTACK -> ERROR, DETECTED ->
    WARN, failures WARN/ERROR, REACHED DEBUG, everything else INFO."""
    return _LEVELS.get(str(kind), "INFO")


@dataclass(frozen=True)
class FlightRecording:
    """What a :class:`FlightRecorder` wrote."""

    rrd: str | None                  # file written (None: viewer only)
    viewer: ViewerProcess | None     # viewer started for ``spawn=True`` (end it with .stop())
    entities: tuple[str, ...]        # entity paths logged
    stages: int                      # stages logged (closed)
    switches: int                    # countermeasure switches logged (commands and releases)
    events: int
    positions: int
    seconds: float


def _finite(*v: float) -> bool:
    return all(v is not None and math.isfinite(float(x)) for x in v)


def _ui(points: float):
    return -abs(float(points))


def _edge_text(d: Any) -> str:
    u, v = d.edge_nodes
    return f"{u}-{v} k={d.stage}"


def _close_times(result: Any) -> list[float]:
    """When each stage of ``result`` closed: its REACHED (missed: MISSED) event, else the next
    stage's decision, else the end of the flight."""
    events = list(result.events)
    end = max([float(e.t) for e in events if _finite(e.t)] + [0.0])
    out = []
    stages = list(result.stages)
    for i, d in enumerate(stages):
        want = "MISSED" if d.missed else "REACHED"
        hit = [float(e.t) for e in events if e.kind == want and e.seq == d.seq
               and (not d.missed or (e.path_index, e.stage) == (d.path_index, d.stage))
               and float(e.t) >= float(d.t) - 1e-9]
        nxt = [float(s.t) for s in stages[i + 1:] if not s.missed][:1]
        out.append(hit[0] if hit else (nxt[0] if nxt else max(end, float(d.t))))
    return out


def measured_scalars(d: Any) -> list[tuple[str, float]]:
    """(entity path, value) of the stage's finite measured components (:data:`MEASURED_PATHS`;
    a record without them, e.g. an old one, gives none)."""
    out = []
    for name, path in MEASURED_PATHS.items():
        v = getattr(d, name, math.nan)
        if v is not None and math.isfinite(float(v)):
            out.append((path, float(v)))
    return out


def measured_text(d: Any) -> str:
    """The stage text's measured part: attack window, detection latency, track errors."""
    g = lambda name: getattr(d, name, math.nan)  # noqa: E731
    parts = []
    if _finite(g("attack_start"), g("attack_end")):
        parts.append(f"attack {g('attack_start'):.2f}-{g('attack_end'):.2f} s")
    if _finite(g("detection_latency")):
        parts.append(f"detected after {g('detection_latency'):.2f} s")
    if _finite(g("cross_track")):
        parts.append(f"cross-track max {g('cross_track'):.1f} m")
    if _finite(g("position_error")):
        parts.append(f"true-vs-estimated {g('position_error'):.1f} m")
    return f" [{'; '.join(parts)}]" if parts else ""
