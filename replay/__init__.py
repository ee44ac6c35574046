"""Rerun recordings of plans and flights, the .tlog rebuild, the reader, viewer and screenshots.

Public API (lazy): :func:`record_plan` (``replay.recorder``), :func:`record_flight`
(``replay.flight``), :func:`show_roadmap` (``replay.roadmap_view``: a roadmap with its world). May import: :mod:`planner`, and of :mod:`mission` only the record types it
reads (``mission.flight.records``, the shared progress rules ``mission.flight.progress``, the
mission model ``mission.link.items`` / ``files`` / ``plan_file``, ``mission.link.output_watch``).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {"record_plan": ".recorder", "record_flight": ".flight", "FlightRecorder": ".flight",
            "show_roadmap": ".roadmap_view"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'replay' has no attribute {name!r}")
    return getattr(importlib.import_module(mod, __name__), name)
