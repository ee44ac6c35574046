"""The mission transfer API of :mod:`mission.link.mission_transfer` on MAVSDK (``mavsdk`` 4.x, in-process C++).

A second, independent implementation of the mission protocol client: ``mavsdk.asyncio``'s
``Mavsdk`` with a ``GROUND_STATION`` configuration, ``first_autopilot`` and
``MissionRawAsync(system).upload_mission / download_mission / clear_mission``. Results map to the
same :class:`TransferResult` / :class:`TransferError` (``MissionRawResult`` -> :class:`MissionResult`).

Functions are synchronous (each runs a private event loop, or a worker thread when called from
inside a running loop); the ``*_async`` variants can be awaited directly. MAVSDK's coloured stdout
logging is routed to the ``mavsdk`` Python logger instead (``mavsdk.log_subscribe``).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import replace
from typing import Any, Callable, Coroutine, Sequence

from planner.errors import LinkError, TransferError

from mission.link.items import MissionItem, check_capacity, mission_items
from mission.link.connection import parse_url
from mission.link.results import MissionResult, TransferResult
from mission.link.mission_transfer import compare_items

__all__ = ["MavsdkLink", "open_mavsdk", "open_mavsdk_async", "upload", "download", "clear",
           "upload_async", "download_async", "clear_async", "map_result", "quiet_mavsdk"]

_log = logging.getLogger("mavsdk")
_quiet_done = False
_quiet_lock = threading.Lock()


def quiet_mavsdk() -> None:
    """Route MAVSDK's C++ log lines to the ``mavsdk`` logger (DEBUG/INFO/WARNING/ERROR), not stdout."""
    global _quiet_done
    with _quiet_lock:
        if _quiet_done:
            return
        import mavsdk

        levels = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

        def _swallow(level: Any, message: str, file: str | None, line: int) -> bool:
            _log.log(levels.get(int(level), logging.INFO), "%s", message)
            return True

        mavsdk.log_subscribe(_swallow)
        _quiet_done = True


def map_result(result: Any) -> MissionResult:
    """:class:`MissionResult` for a ``mavsdk.plugins.mission_raw.MissionRawResult``."""
    name = getattr(result, "name", str(result))
    return {
        "SUCCESS": MissionResult.ACCEPTED,
        "ERROR": MissionResult.ERROR,
        "TOO_MANY_MISSION_ITEMS": MissionResult.NO_SPACE,
        "BUSY": MissionResult.BUSY,
        "TIMEOUT": MissionResult.TIMEOUT,
        "INVALID_ARGUMENT": MissionResult.INVALID,
        "UNSUPPORTED": MissionResult.UNSUPPORTED,
        "NO_MISSION_AVAILABLE": MissionResult.ERROR,
        "TRANSFER_CANCELLED": MissionResult.OPERATION_CANCELLED,
        "NO_SYSTEM": MissionResult.NO_SYSTEM,
        "DENIED": MissionResult.DENIED,
        "MISSION_TYPE_NOT_CONSISTENT": MissionResult.INVALID,
        "INVALID_SEQUENCE": MissionResult.INVALID_SEQUENCE,
        "CURRENT_INVALID": MissionResult.INVALID,
        "PROTOCOL_ERROR": MissionResult.PROTOCOL_ERROR,
        "INT_MESSAGES_NOT_SUPPORTED": MissionResult.UNSUPPORTED,
    }.get(name, MissionResult.UNKNOWN)


_AUTOPILOT = {"PX4": 12, "ARDUPILOT": 3}


class MavsdkLink:
    """A MAVSDK ground-station connection to the first autopilot on ``url`` (see :func:`open_mavsdk`)."""

    def __init__(self, sdk: Any, system: Any, url: str, autopilot: int):
        self.sdk = sdk
        self.system = system
        self.url = url
        self.autopilot = autopilot
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        self.mission = MissionRawAsync(system)
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.mission.destroy()
            finally:
                self.sdk.destroy()

    def __enter__(self) -> "MavsdkLink":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _run(coro: Coroutine) -> Any:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return asyncio.run(coro)
    box: dict[str, Any] = {}

    def worker() -> None:
        try:
            box["value"] = asyncio.run(coro)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=worker, name="mavsdk-sync")
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box.get("value")


async def open_mavsdk_async(url: str, *, timeout: float = 5.0) -> MavsdkLink:
    """Async :func:`open_mavsdk`."""
    from mavsdk import ComponentType
    from mavsdk.asyncio import Configuration, Mavsdk

    quiet_mavsdk()
    murl = parse_url(url).mavsdk() if "://" not in url else url
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await sdk.add_any_connection(murl)
    except Exception as exc:  # MavsdkConnectionError
        sdk.destroy()
        raise LinkError(f"cannot open {url} with mavsdk: {exc}") from None
    system = await sdk.first_autopilot(timeout_s=timeout)
    if system is None:
        sdk.destroy()
        raise LinkError(f"no heartbeat from {url} within {timeout:.1f} s (mavsdk)")
    ap = await system.autopilot_type()
    return MavsdkLink(sdk, system, url, _AUTOPILOT.get(getattr(ap, "name", ""), 0))


def open_mavsdk(url: str, *, timeout: float = 5.0) -> MavsdkLink:
    """Connect with MAVSDK as a ground station and wait for the first autopilot.

    Parameters
    ----------
    url : str
        Any URL :func:`mission.link.connection.parse_url` accepts (converted to MAVSDK's form).
    timeout : float
        Seconds to wait for an autopilot heartbeat.

    Raises
    ------
    LinkError
        Bad URL, connection refused, or no autopilot within ``timeout``.
    """
    return _run(open_mavsdk_async(url, timeout=timeout))


def _to_mavsdk(items: Sequence[MissionItem]) -> list:
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return [RawItem(it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                    it.param3, it.param4, it.x, it.y, it.z, it.mission_type) for it in items]


def _from_mavsdk(raw: Sequence[Any]) -> list[MissionItem]:
    return [MissionItem(int(r.seq), int(r.frame), int(r.command), int(r.current), int(r.autocontinue),
                        float(r.param1), float(r.param2), float(r.param3), float(r.param4), int(r.x),
                        int(r.y), float(r.z), int(r.mission_type)) for r in raw]


def _raise(exc: Any, what: str, n: int | None = None) -> None:
    code = map_result(getattr(exc, "_result", None) or getattr(exc, "result", None))
    extra = f"; mission has {n} items" if n is not None else ""
    if code in (MissionResult.TIMEOUT, MissionResult.NO_SYSTEM, MissionResult.BUSY, MissionResult.PROTOCOL_ERROR,
                MissionResult.UNKNOWN):
        raise TransferError(f"{what} failed (mavsdk): {code.wire_name} ({code.description}{extra})", result=code) from None
    raise TransferError(f"vehicle refused the {what.split()[-1]} (mavsdk): {code.wire_name} "
                        f"({code.description}{extra})", result=code) from None


async def _with_link(link: MavsdkLink | str, fn: Callable[[MavsdkLink], Coroutine]) -> Any:
    if isinstance(link, MavsdkLink):
        if link.closed:
            raise LinkError(f"mavsdk link {link.url} is closed")
        return await fn(link)
    ml = await open_mavsdk_async(str(link))
    try:
        return await fn(ml)
    finally:
        ml.close()


async def download_async(link: MavsdkLink | str, *, mission_type: int = 0) -> list[MissionItem]:
    """Async :func:`download`."""
    from mavsdk.plugins.mission_raw import MissionRawError

    async def go(ml: MavsdkLink) -> list[MissionItem]:
        fn = {0: ml.mission.download_mission, 1: ml.mission.download_geofence, 2: ml.mission.download_rallypoints}
        try:
            return _from_mavsdk(await fn[int(mission_type)]())
        except MissionRawError as exc:
            _raise(exc, "mission download")
            raise  # pragma: no cover

    return await _with_link(link, go)


async def upload_async(link: MavsdkLink | str, items: Any, *, mission_type: int = 0, verify: bool = True,
                       capacity: int | None = None,
                       progress: Callable[[int, int], None] | None = None) -> TransferResult:
    """Async :func:`upload`."""
    from mavsdk.plugins.mission_raw import MissionPlan, MissionRawError

    its = mission_items(items)
    its = [MissionItem(i, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
                       it.param4, it.x, it.y, it.z, mission_type) for i, it in enumerate(its)]
    if its:  # MAVSDK refuses a plan without exactly one current item (CURRENT_INVALID)
        first = next((i for i, it in enumerate(its) if it.current), 0)
        its = [it if int(it.current) == int(i == first) else replace(it, current=int(i == first))
               for i, it in enumerate(its)]
    check_capacity(its, capacity)

    async def go(ml: MavsdkLink) -> TransferResult:
        t0 = time.perf_counter()
        raw = _to_mavsdk(its)
        try:
            if mission_type == 0 and progress is not None:
                async for _result, data in ml.mission.upload_mission_with_progress(MissionPlan(raw)):
                    p = getattr(data, "progress", None)
                    if p is not None:
                        progress(int(round(float(p) * len(its))), len(its))
            else:
                fn = {0: ml.mission.upload_mission, 1: ml.mission.upload_geofence,
                      2: ml.mission.upload_rally_points}[int(mission_type)]
                await fn(raw)
        except MissionRawError as exc:
            _raise(exc, "mission upload", len(its))
        verified = False
        if verify:
            got = await download_async(ml, mission_type=mission_type)
            diffs = compare_items(its, got, autopilot=ml.autopilot,
                                  skip_home=False if int(mission_type) else None)
            if diffs:
                more = f" (+{len(diffs) - 1} more)" if len(diffs) > 1 else ""
                raise TransferError(f"mission verify failed (mavsdk): {diffs[0]}{more}",
                                    result=MissionResult.VERIFY_FAILED)
            verified = True
        return TransferResult(ok=True, verified=verified, items=len(its), seconds=time.perf_counter() - t0,
                              retries=0, autopilot=ml.autopilot, result=MissionResult.ACCEPTED,
                              message=f"{len(its)} items accepted" + (", verified by download" if verified else ""),
                              opaque_id=0, backend="mavsdk", mission_type=mission_type)

    return await _with_link(link, go)


async def clear_async(link: MavsdkLink | str) -> TransferResult:
    """Async :func:`clear`."""
    from mavsdk.plugins.mission_raw import MissionRawError

    async def go(ml: MavsdkLink) -> TransferResult:
        t0 = time.perf_counter()
        try:
            await ml.mission.clear_mission()
        except MissionRawError as exc:
            _raise(exc, "mission clear")
        return TransferResult(True, False, 0, time.perf_counter() - t0, 0, ml.autopilot, MissionResult.ACCEPTED,
                              "cleared", 0, "mavsdk")

    return await _with_link(link, go)


def upload(link: MavsdkLink | str, items: Any, *, mission_type: int = 0, verify: bool = True,
           capacity: int | None = None, progress: Callable[[int, int], None] | None = None) -> TransferResult:
    """Upload mission items with MAVSDK's ``MissionRaw`` (same contract as :func:`mission.link.mission_transfer.upload`).

    Parameters
    ----------
    link : MavsdkLink or URL (a temporary connection is opened and closed)
    items : Mission or sequence of MissionItem
    mission_type : 0 mission, 1 geofence, 2 rally points
    verify : download afterwards and :func:`mission.link.mission_transfer.compare_items`
    capacity : refuse before upload if there are more items
    progress : callable(done, total) (mission type 0 only)

    MAVSDK refuses a plan unless exactly one item has ``current`` = 1 (CURRENT_INVALID): the first
    flagged item (or item 0) keeps the flag, the others lose it (autopilots ignore the flag on
    upload; :func:`compare_items` does not compare it).

    Returns
    -------
    TransferResult (``backend="mavsdk"``; MAVSDK does its own retries and does not report them)

    Raises
    ------
    TransferError
        ``MissionRawResult`` mapped to :class:`MissionResult` (e.g. TOO_MANY_MISSION_ITEMS -> NO_SPACE).
    """
    return _run(upload_async(link, items, mission_type=mission_type, verify=verify, capacity=capacity,
                             progress=progress))


def download(link: MavsdkLink | str, *, mission_type: int = 0) -> list[MissionItem]:
    """Download the vehicle's mission with MAVSDK (same contract as :func:`mission.link.mission_transfer.download`).

    Raises
    ------
    TransferError
    """
    return _run(download_async(link, mission_type=mission_type))


def clear(link: MavsdkLink | str) -> TransferResult:
    """Clear the vehicle's mission with MAVSDK.

    Raises
    ------
    TransferError
    """
    return _run(clear_async(link))
