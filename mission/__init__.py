"""secure-route's MAVLink side, one room per concern (``ls mission/``):

- :mod:`mission.link`: the ground-station side (connection, streams, mission transfer, command,
  parameters; the mission model and its files);
- :mod:`mission.vehicle`: the embedded simulated vehicle;
- :mod:`mission.flight`: the sortie (scheduler, attackers, ``fly``, ``simulate``, the records);
- :mod:`mission.batch`: batch files and runners;
- :mod:`mission.cli`: the ``secure-route`` command (the top: imports everything).

Rooms import downwards only: planner <- link <- vehicle <- flight <- replay <- batch <- cli
(tests/test_rooms.py walks the imports). The public API, imported from here lazily:
:func:`fly` (with ``rrd=`` recorded by replay's flight recorder), :func:`simulate`,
:func:`run_batch`.
"""

from __future__ import annotations

from typing import Any

from mission import _compat
from mission._lazy import lazy

_compat.install()
__getattr__, __dir__ = lazy(__name__, {"simulate": ".flight.simulate", "run_batch": ".batch.files"})
__all__ = ["fly", "simulate", "run_batch"]


def fly(roadmap_or_path: Any, options: Any = None, **kwargs: Any) -> Any:
    """:func:`mission.flight.fly.fly`, with replay's flight recorder loaded for ``rrd=`` (the
    recording of the flown sortie, ``replay.flight.record_flight``)."""
    from mission.flight.fly import fly as _fly

    rec = getattr(options, "recording", None)
    if kwargs.get("rrd") is not None or getattr(rec, "rrd", None) is not None:
        import replay.flight  # noqa: F401 - registers the default recorder of fly(rrd=...)
    return _fly(roadmap_or_path, options, **kwargs)
