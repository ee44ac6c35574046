"""Set-up pieces of a flight recording (:mod:`replay.flight`): the stream of a flight without a
roadmap (a telemetry log replayed alone: no plan content, :func:`replay.blueprint.flight_blueprint`)
and the flight's summary text.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .blueprint import flight_blueprint
from .recorder import RecordingSetup, attach
from .viewer import ViewerProcess

__all__ = ["flight_only_setup", "summary_text"]


def summary_text(r: Any) -> str:
    """Markdown summary of a FlightResult (the recording's ``flight/summary``)."""
    state = "completed" if r.completed else "NOT completed"
    lines = [f"## Flight over '{r.roadmap}': {state}", "",
             f"path {' -> '.join(map(str, r.path))}, {len(r.stages)} stages, "
             f"{len(r.missed)} missed, {r.detections} detection(s)", "",
             f"- cost incurred (field accounting): {r.cost:g}"]
    for label, v in (("expected on this path (field)", r.expected_field_cost),
                     ("W_NE (Eq. MGZS-sol)", r.expected_cost)):
        if np.isfinite(v):
            lines.append(f"- {label}: {v:.6g}")
    lines += [f"- autopilot {r.autopilot or '?'}, countermeasure {r.actuator or '?'}"
             f"{', baked' if r.baked else ''}, end {r.end}",
             f"- attacker: {r.attacker or '?'}", f"- {r.message}"]
    return "\n".join(lines)


def flight_only_setup(rrd: Any, spawn: bool, viewer: ViewerProcess | None,
                       mission: Any) -> RecordingSetup:
    """A recording stream with sinks for a flight without a roadmap (no plan content)."""
    lat = np.asarray([it.lat for it in mission.items if it.x or it.y] if mission else [])
    lon = np.asarray([it.lon for it in mission.items if it.x or it.y] if mission else [])
    return attach(flight_blueprint(lat, lon), rrd=rrd, spawn=spawn, viewer=viewer)
