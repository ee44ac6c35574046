"""The vehicle's reports as the flight reads them: attacks and detections, and its other texts.

The embedded vehicle reports an attack on stage ``n`` as ``STATUSTEXT "ATTACK seq=n"`` and
``NAMED_VALUE_INT ATTACK=n``, a detection as ``DETECTED seq=n`` / ``DETECT=n``
(:mod:`mission.vehicle.execution`). Every other STATUSTEXT is a text of the flight's event log,
its chunks joined (:class:`mission.link.statustext.TextChunks`). The live scheduler and the .tlog
rebuild (:mod:`replay.tlog_stages`) read them through the same :class:`ReportReader`.
"""

from __future__ import annotations

import re
from typing import Any

from mission.link.statustext import TextChunks

__all__ = ["ReportReader"]

_REPORT = re.compile(r"^(ATTACK|DETECTED) seq=(\d+)")
_NAMED = {"ATTACK": "ATTACK", "DETECT": "DETECTED"}


class ReportReader:
    """Feed it every STATUSTEXT and NAMED_VALUE_INT of the vehicle, in arrival order."""

    def __init__(self) -> None:
        self._texts = TextChunks()

    def feed(self, msg: Any) -> list[tuple[str, Any]]:
        """What ``msg`` completes: ``("ATTACK", n)``, ``("DETECTED", n)`` or ``("STATUSTEXT",
        text)`` items, in order (none while a long text is still coming in)."""
        if msg.get_type() == "NAMED_VALUE_INT":
            name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else msg.name
            kind = _NAMED.get(name.rstrip("\x00"))
            return [] if kind is None else [(kind, int(msg.value))]
        out: list[tuple[str, Any]] = []
        for text in self._texts.feed(msg):
            hit = _REPORT.match(text)
            out.append((hit.group(1), int(hit.group(2))) if hit else ("STATUSTEXT", text))
        return out
