"""After a failed upload (:func:`mission.link.mission_transfer.upload`): its one-line error, and
putting back the previous list or clearing the partial one (rule 6 of
:mod:`mission.link.mission_transfer`'s docstring: ArduPilot writes each item as it arrives, so a
failed upload leaves part of it on the vehicle).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from planner.errors import LinkError, TransferError

from mission.link.items import MissionItem
from mission.link.results import MissionResult
from mission.link.transfer_timing import Timing

if TYPE_CHECKING:
    from mission.link.connection import Link
    from mission.link.mission_protocol import Upload

__all__ = ["failure_message", "recover", "clear_list"]

_ARDUPILOT, _PX4 = 3, 12


def _what(mission_type: int) -> str:
    return {0: "mission", 1: "geofence", 2: "rally points"}.get(int(mission_type), f"mission type {mission_type}")


def failure_message(m: Upload, what: str, n: int, link: Link, diff: str) -> str:
    """The one-line error of a failed upload pass (before what was done about it)."""
    assert m.result is not None
    tail = f"; the download after it differs: {diff}" if diff else ""
    if m.result == MissionResult.TIMEOUT:
        return f"{what} upload timed out: {m.message}{tail}"
    if m.result.value >= 100:  # local outcome: protocol error, link closed...
        return f"{what} upload failed: {m.result.wire_name} ({m.message}){tail}"
    extra = "; the vehicle is still booting" if m.result == MissionResult.NO_SPACE and link.system_status == 1 else ""
    return (f"vehicle refused the {what}: {m.result.wire_name} ({m.result.description}; "
            f"{what} has {n} items{extra}){tail}")


def recover(link: Link, mission_type: int, previous: list[MissionItem] | str | None, on_failure: str,
             touched: bool, alive: bool, kw: dict) -> str:
    """Put back the previous list or clear the partial one (rule 6); the clause saying so ('' if
    nothing was needed)."""
    from mission.link.mission_transfer import upload  # the restore is an upload (no cycle at import)

    what = _what(mission_type)
    ap = int(link.autopilot)
    if on_failure == "keep" or not touched or ap == _PX4 or (ap == _ARDUPILOT and int(mission_type) == 1):
        return ""
    if not alive:
        return f"; not cleared (the vehicle was silent): it may hold a partial {what}"
    note = ""
    if isinstance(previous, list):
        try:
            upload(link, previous, mission_type=mission_type, verify=True, on_failure="keep", progress=False, **kw)
            return f"; the previous {what} ({len(previous)} items) was put back"
        except (TransferError, LinkError) as exc:
            note = f"putting the previous {what} back failed ({_code(exc)}), so "
    elif isinstance(previous, str):
        note = f"{previous}, so "
    try:
        clear_list(link, mission_type, kw)
        return f"; {note}the partial {what} was cleared"
    except (TransferError, LinkError) as exc:
        return f"; {note}clearing the partial {what} failed too ({_code(exc)}): it may hold part of this upload"


def _code(exc: Exception) -> str:
    res = getattr(exc, "result", None)
    return res.wire_name if isinstance(res, MissionResult) else type(exc).__name__


def clear_list(link: Link, mission_type: int, kw: dict) -> None:
    """Empty the vehicle's list: MISSION_COUNT 0 (ArduPilot takes it while the vehicle's side of
    an upload from us is still open), else MISSION_CLEAR_ALL. Raises TransferError / LinkError."""
    from mission.link.mission_protocol import Upload
    from mission.link.mission_transfer import clear

    m = Upload(link, [], mission_type, Timing.make(kw["timeout"], kw["item_timeout"], kw["retries"], 0, None, 1))
    m.run(None)
    if m.result != MissionResult.ACCEPTED:
        clear(link, mission_type=mission_type, timeout=kw["timeout"], retries=kw["retries"])
