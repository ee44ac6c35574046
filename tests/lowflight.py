"""Low-altitude copies of the shipped roadmaps, for flight tests that check the stages.

A copy has the same nodes, edges, stage counts, stage costs and route as the shipped file; only
its ``altitude`` (m above the origin, the mission's cruise height) is lower, and a node's own
``alt`` by as much (the climbs between nodes stay as they are). The embedded vehicle
climbs and descends at 3 m/s of simulated time, so the shipped 50 m cost ~17 s of take-off and
~17 s of landing per sortie (3.3 wall s in all at x10); at 10 m, 3.3 s each (0.7 wall s at x10). The stages are the
horizontal legs between the waypoints: their lengths, timing and everything a test checks about
them are the same, only the vertical legs before the first stage and after the last are shorter.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["LOW_ALTITUDE", "low_doc", "low_roadmap", "write_low"]

#: m above the origin: the embedded vehicle's take-off and landing take 3.3 s of simulated time
LOW_ALTITUDE = 10.0


def low_doc(path: str | Path, altitude: float = LOW_ALTITUDE) -> dict:
    """The roadmap file's JSON document at ``altitude``; a node with its own ``alt`` is moved
    down as much as the cruise height (and stays at or above ``altitude``)."""
    doc = json.loads(Path(path).read_text())
    down = float(doc["altitude"]) - float(altitude)
    assert down >= 0, f"{path}: already below {altitude} m"
    nodes = [{**n, "alt": float(n["alt"]) - down} if "alt" in n else n for n in doc["nodes"]]
    assert all(n.get("alt", altitude) >= altitude for n in nodes), f"{path}: a node below the rest"
    return {**doc, "altitude": float(altitude), "nodes": nodes}


def low_roadmap(path: str | Path, altitude: float = LOW_ALTITUDE):
    """The :class:`planner.roadmap.Roadmap` of :func:`low_doc` (named by the original file)."""
    from planner.roadmap import roadmap_from_dict

    return roadmap_from_dict(low_doc(path, altitude), path=str(path))


def write_low(path: str | Path, folder: str | Path, altitude: float = LOW_ALTITUDE) -> Path:
    """Write :func:`low_doc` to ``folder`` under the original's name (for the CLI and every API
    that takes a roadmap file); returns the new file."""
    out = Path(folder) / Path(path).name
    out.write_text(json.dumps(low_doc(path, altitude)))
    return out
