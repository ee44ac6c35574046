"""Mission protocol client (GCS side) on a :class:`mission.link.connection.Link`: upload, download, clear, set current.

Implements the MAVLink mission microservice (https://mavlink.io/en/services/mission.html):

- upload: ``MISSION_COUNT`` -> the vehicle requests each item (``MISSION_REQUEST_INT``, or the
  legacy ``MISSION_REQUEST`` id 40 that ArduPilot and PX4 still send: both are answered with
  ``MISSION_ITEM_INT``) -> ``MISSION_ACK``. Requests are answered on the link's reader thread
  the moment they arrive (no polling); repeated or out-of-order requests are answered again.
- download: ``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` per item -> ``MISSION_ACK``.
- verify: download after upload and :func:`compare_items` (:mod:`mission.link.mission_compare`):
  on ArduPilot / PX4 against what the autopilot stores (:mod:`mission.link.storage`), otherwise
  tolerant to float32/cm rounding and frame variants; ArduPilot's item 0 (home) is skipped.

Timeouts and retries (one place for the rules; :mod:`mission.link.transfer_timing` computes them)
--------------------------------------------------------------------------------------------
Defaults are QGroundControl's (``PlanManager``: ``_ackTimeoutMilliseconds`` 1500,
``_retryTimeoutMilliseconds`` 250, ``_maxRetryCount`` 5; MAVSDK's ``MavlinkMissionTransferClient``
also retries 5 times, with one 0.5 s timeout). ArduCopter re-requests a missing item about once a
second of *its* time and cancels an upload with no accepted item for 8 s (``MissionItemProtocol``:
``wp_recv_timeout_ms`` 1000, ``upload_timeout_ms`` 8000); at 30 % frame loss both ways a station
that gives up after ~1.25 s of silence, or MAVSDK's 0.5 s, fails half the time or more (field notes).

1. Opening message (``MISSION_COUNT`` / ``MISSION_REQUEST_LIST``): re-sent every
   ``max(timeout, rto)`` (1.5 s), up to ``retries`` (5) times.
2. Items: every request is answered at once. After an item (upload) or a request (download) the
   wait is ``max(item_timeout, rto)`` (0.25 s); one timeout is taken as one lost frame (same wait
   again), each further consecutive one as a slow or cut link (the wait doubles: 0.25, 0.25, 0.5,
   1, 1.5, 1.5 s, capped at ``max(timeout, 2 rto)``); each timeout re-sends the last message
   (a spec vehicle then re-requests at once; ArduPilot answers a repeat with INVALID_SEQUENCE and
   re-requests on its own timer). ``rto`` = twice the median of the last 16 round trips (sampled
   on answers to messages sent once, as Karn's rule; the median, not RFC 6298's mean, because an
   answer the vehicle itself had to re-send arrives late at the loss rate), so a slow link waits
   longer, never shorter than the configured timeouts. Progress (a new request / item) resets
   the backoff and the retries.
3. Stall: ``retries`` re-sends without progress. If the vehicle was heard meanwhile (its messages
   or a heartbeat) and ``restarts`` (2) are left, the whole transfer starts over with a fresh
   ``MISSION_COUNT`` (ArduPilot and PX4 restart an upload on a new count from the same station)
   or ``MISSION_REQUEST_LIST`` (a download keeps the items it has if the count is the same);
   a silent vehicle (a cut link) ends the transfer at once.
4. Whole-transfer deadline: ``deadline`` s (default :func:`~mission.link.transfer_timing.default_deadline`:
   for each attempt its opening budget plus 8 item timeouts per item: 81 s for 9 items at the
   defaults); then TIMEOUT, whatever is left.
5. Upload answers: ``INVALID_SEQUENCE`` keeps the transfer open (ArduPilot sends it for an item it
   already has, even in successful uploads; QGC ignores it too), named if the upload times out.
   ``OPERATION_CANCELLED`` (ArduPilot's idle timeout) or ``ERROR`` mid-transfer: restart (rule 3;
   with no restart left, a refusal). Either one in answer to the first ``MISSION_COUNT`` is a
   refusal at once; before the first request of a restarted attempt, a late answer to the
   abandoned one (ignored). ``ERROR`` after the last item went out is ArduPilot's answer to a
   stray item: it comes when the vehicle stored the mission and its ACCEPTED was lost (flightlog
   arducopter-5) as well as for a refused last item. Only a download tells, so one is made (with
   ``verify`` or not): a matching mission is success, a different one starts the upload over
   while restarts are left, else a refusal. No ACK at all after the last item: the same download
   decides. Any other refusal ends the upload (named ``MAV_MISSION_*``). A download ignores
   ``ERROR`` / ``INVALID_SEQUENCE`` before its ``MISSION_COUNT``: ArduCopter's answers to items
   re-sent by the upload just before (its verify); any other refusal ends the download.
6. A failed upload: ArduPilot writes each item as it arrives (and truncates the list at
   ``MISSION_COUNT``), so a failed upload leaves a partial mission or rally list there (field
   notes: 2-8 of 9 items, the previous mission gone); generic autopilots are treated alike.
   ``on_failure="clear"`` (default) then sends ``MISSION_COUNT`` 0 (taken even while the
   vehicle's side of our upload is still open; ``MISSION_CLEAR_ALL`` is refused then, so it is only
   the fallback); ``"restore"`` downloads the previous list before uploading and puts it back
   (clearing if that fails); ``"keep"`` leaves it. The error message says which, in its one line.
   Nothing is done where nothing was touched (a refused ``MISSION_COUNT``), where the autopilot
   keeps its old list until an upload completes (PX4; ArduPilot's geofence), or when the vehicle
   was not heard at the end (the message says the list may be partial).

``opaque_id`` (the plan id in newer MAVLink's MISSION_ACK / MISSION_COUNT extensions) is read from
the raw payload: pymavlink 2.4.50's dialects predate the field; ``link.plan_ids`` keeps the last one.
mavsdk 4.1's MissionRawServer appends every MISSION_ITEM_INT it receives without checking ``seq``:
on a lossy link its mission gets corrupted whoever the client is; ``verify`` catches that.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Callable

from planner.errors import LinkError, TransferError

from mission.link.items import MissionItem, check_capacity, mission_items
from mission.link.connection import Link
from mission.link.mission_compare import compare_items
from mission.link.results import MissionResult, TransferResult, mission_result
from mission.link.mission_protocol import Download, ProgressBar, Upload, item_to_message, message_to_item, opaque_id
from mission.link.transfer_timing import RESTARTS, Timing
from mission.link.transfer_recovery import failure_message, recover

__all__ = ["upload", "download", "clear", "set_current", "compare_items", "item_to_message",
           "message_to_item", "CurrentResult", "ProgressBar", "ON_FAILURE"]

ON_FAILURE = ("clear", "restore", "keep")


@dataclass(frozen=True)
class CurrentResult:
    """Outcome of :func:`set_current`: the seq the vehicle confirmed, how, and how long it took."""

    seq: int
    method: str
    seconds: float
    retries: int


# --------------------------------------------------------------------------------------------
def _check_link(link: Link) -> None:
    if link.closed:
        raise LinkError(f"link {link.url} is closed" + (f" ({link.lost})" if link.lost else ""))
    if not link.target_system:
        raise TransferError("no vehicle on the link yet (no heartbeat)", result=MissionResult.NO_SYSTEM)


def _what(mission_type: int) -> str:
    return {0: "mission", 1: "geofence", 2: "rally points"}.get(int(mission_type), f"mission type {mission_type}")


def download(link: Link, *, mission_type: int = 0, timeout: float = 1.5, item_timeout: float = 0.25,
             retries: int = 5, restarts: int = RESTARTS, deadline: float | None = None,
             progress: bool | Callable[[int, int], None] | None = None) -> list[MissionItem]:
    """Read the vehicle's mission (MAVLink mission protocol, download sequence).

    Parameters
    ----------
    link : Link
    mission_type : int
        MAV_MISSION_TYPE (0 mission, 1 fence, 2 rally).
    timeout, item_timeout, retries, restarts, deadline
        The timers of the module docstring ("Timeouts and retries"): seconds to wait for
        MISSION_COUNT / for each item before re-sending (backed off), re-sends without progress
        before a restart, restarts with a fresh MISSION_REQUEST_LIST, whole-transfer seconds.
    progress : None (tqdm bar on a tty after 1 s), bool, or callable(done, total)

    Returns
    -------
    list of MissionItem
        As the vehicle reports them (ArduPilot: item 0 is the current home, AMSL).

    Raises
    ------
    TransferError
        Timeout after the retries / restarts / deadline, or the vehicle refused (``.result``).

    References
    ----------
    MAVLink mission protocol, "Download a Mission from the Vehicle"
    (https://mavlink.io/en/services/mission.html#download_mission).
    """
    _check_link(link)
    m = Download(link, mission_type, Timing.make(timeout, item_timeout, retries, restarts, deadline, 1))
    bar = ProgressBar(progress, "download")
    try:
        m.run(bar)
    finally:
        bar.close()
    if m.result == MissionResult.ACCEPTED:
        link.plan_ids[int(mission_type)] = m.opaque_id
    else:
        assert m.result is not None
        detail = m.message if m.result == MissionResult.TIMEOUT else m.result.description
        raise TransferError(f"{_what(mission_type)} download failed: {m.result.wire_name} ({detail})",
                            result=m.result, mission_type=mission_type)
    return m.items


def upload(link: Link, items: Any, *, mission_type: int = 0, timeout: float = 1.5, item_timeout: float = 0.25,
           retries: int = 5, restarts: int = RESTARTS, deadline: float | None = None,
           progress: bool | Callable[[int, int], None] | None = None, verify: bool = True,
           capacity: int | None = None, ready_timeout: float = 30.0, on_failure: str = "clear") -> TransferResult:
    """Upload mission items (MAVLink mission protocol, upload sequence), then optionally verify.

    Parameters
    ----------
    link : Link
    items : Mission or sequence of MissionItem
        Renumbered to ``seq`` = position; ``mission_type`` is set on every item.
    mission_type : int
        MAV_MISSION_TYPE (0 mission, 1 fence, 2 rally).
    timeout, item_timeout, retries, restarts, deadline
        The timers of the module docstring ("Timeouts and retries"): seconds to wait for the
        first request after MISSION_COUNT / for the next request (or the ACK) after an item
        before re-sending it (backed off), re-sends without progress before a restart, restarts
        with a fresh MISSION_COUNT, seconds for the whole upload (None: the default one).
    progress : None (tqdm bar on a tty when it takes over 1 s), bool, or callable(done, total)
    verify : bool
        Download afterwards and compare (:func:`compare_items`). An upload whose ACK never came
        is checked by a download whatever ``verify`` says.
    capacity : int, optional
        Refuse before sending anything if there are more items (:func:`mission.link.items.check_capacity`).
    ready_timeout : float
        Wait this long for a booting vehicle (MAV_STATE_BOOT) to reach STANDBY first.
    on_failure : {"clear", "restore", "keep"}
        What to do with the partial list a failed upload leaves (rule 6 of the module docstring).

    Returns
    -------
    TransferResult

    Raises
    ------
    TransferError
        The vehicle refused (``.result`` = the MAV_MISSION_RESULT, named in the message), timeout,
        protocol error, or the read-back differs (VERIFY_FAILED); the message ends with what was
        done about a partial list.
    LinkError
        The link is closed or the vehicle is still booting after ``ready_timeout``.
    ValueError
        An unknown ``on_failure``.

    References
    ----------
    MAVLink mission protocol, "Upload a Mission to the Vehicle", "Timeouts and Retries"
    (https://mavlink.io/en/services/mission.html#uploading_mission).
    """
    if on_failure not in ON_FAILURE:
        raise ValueError(f"on_failure must be one of {', '.join(ON_FAILURE)}, not {on_failure!r}")
    _check_link(link)
    items = mission_items(items)
    items = [replace(it, seq=i, mission_type=mission_type) if (it.seq != i or it.mission_type != mission_type)
             else it for i, it in enumerate(items)]
    check_capacity(items, capacity)
    link.wait_ready(ready_timeout)
    t0 = time.perf_counter()
    n, what = len(items), _what(mission_type)
    kw = dict(timeout=timeout, item_timeout=item_timeout, retries=retries)
    previous: list[MissionItem] | str | None = None
    if on_failure == "restore":
        try:
            previous = download(link, mission_type=mission_type, progress=False, **kw)
        except TransferError as exc:
            previous = f"the previous {what} could not be read first ({exc.result.wire_name})"
    bar = ProgressBar(progress, "upload")
    try:
        m, got, diff, st = _passes(link, items, mission_type,
                                   Timing.make(timeout, item_timeout, retries, restarts, deadline, n), bar, kw)
    finally:
        bar.close()
    assert m.result is not None
    accepted = m.result == MissionResult.ACCEPTED
    confirmed = got is not None and not diff
    if not (accepted or confirmed):
        touched = st["touched"] or m.result == MissionResult.TIMEOUT
        raise TransferError(failure_message(m, what, n, link, diff)
                            + recover(link, mission_type, previous, on_failure, touched, m.alive(), kw),
                            result=m.result, mission_type=mission_type)
    if accepted:
        link.plan_ids[int(mission_type)] = m.opaque_id
        message = f"{n} items accepted"
    else:
        why = "no ACCEPTED" if m.result == MissionResult.TIMEOUT else "MAV_MISSION_ERROR to a re-sent item"
        message = f"{n} items delivered, {why}; the download matches"
    verified = confirmed
    if verify and not confirmed:
        try:
            got = download(link, mission_type=mission_type, restarts=restarts, progress=False, **kw)
        except TransferError as exc:
            raise TransferError(f"{what} upload accepted but verify failed: {exc}",
                                result=exc.result, mission_type=mission_type) from None
        diffs = compare_items(items, got, autopilot=link.autopilot, skip_home=_skip_home(mission_type))
        if diffs:
            more = f" (+{len(diffs) - 1} more)" if len(diffs) > 1 else ""
            raise TransferError(f"{what} verify failed: {diffs[0]}{more}", result=MissionResult.VERIFY_FAILED,
                                mission_type=mission_type)
        verified = True
        message += ", verified by download"
    return TransferResult(ok=True, verified=verified, items=n, seconds=time.perf_counter() - t0,
                          retries=st["retries"], autopilot=link.autopilot, result=MissionResult.ACCEPTED,
                          message=message, opaque_id=m.opaque_id, backend="pymavlink", mission_type=mission_type,
                          repeats=st["repeats"], legacy_requests=st["legacy"], restarts=st["restarts"])


def _skip_home(mission_type: int) -> bool | None:
    return None if int(mission_type) == 0 else False  # home: missions only


def _passes(link: Link, items: list[MissionItem], mission_type: int, timing: Timing, bar: ProgressBar,
            kw: dict) -> tuple[Upload, list[MissionItem] | None, str, dict]:
    """Run the upload: one pass, or another when no ACCEPTED came and the download differs while
    restarts are left (rule 5). Returns the last pass, the confirming download (None if none was
    needed or it failed), what differs ('' = nothing) and counts over all passes."""
    ends = time.monotonic() + timing.deadline
    left = timing.restarts
    st = {"retries": 0, "repeats": 0, "legacy": 0, "restarts": 0, "touched": False}
    while True:
        t = replace(timing, restarts=left, deadline=max(0.0, ends - time.monotonic()), misses=0)
        m = Upload(link, items, mission_type, t)
        m.run(bar)
        for key, value in (("retries", m.total_retries), ("repeats", m.repeats), ("legacy", m.legacy),
                           ("restarts", m.restarts_done)):
            st[key] += value
        st["touched"] = st["touched"] or m.ever_requested
        if not m.ack_missing:
            return m, None, "", st
        try:  # every item went out and no ACCEPTED came: only a download tells
            got: list[MissionItem] | None = download(link, mission_type=mission_type, restarts=left,
                                                     progress=False, **kw)
        except TransferError as exc:
            return m, None, f"no download to tell ({exc})", st
        diffs = compare_items(items, got, autopilot=link.autopilot, skip_home=_skip_home(mission_type))
        if not diffs:
            return m, got, "", st
        if m.result != MissionResult.ERROR or left <= m.restarts_done or time.monotonic() >= ends:
            return m, got, diffs[0], st
        left -= m.restarts_done + 1     # the vehicle ended its side before it stored it all: again
        st["restarts"] += 1


def clear(link: Link, *, mission_type: int = 0, timeout: float = 1.5, retries: int = 5) -> TransferResult:
    """Delete the vehicle's mission (``MISSION_CLEAR_ALL`` -> ``MISSION_ACK``).

    Raises
    ------
    TransferError
        Refused (``.result``) or no ACK after the retries.

    References
    ----------
    MAVLink mission protocol, "Clear Missions" (https://mavlink.io/en/services/mission.html#clear_mission).
    """
    _check_link(link)
    t0 = time.perf_counter()
    ln = link
    msg = ln.mav.mission_clear_all_encode(ln.target_system, ln.target_component, mission_type)
    tries = 0
    with ln.subscribe({"MISSION_ACK"}, lambda a: int(getattr(a, "mission_type", 0)) == mission_type) as sub:
        for tries in range(retries + 1):
            ln.send(msg)
            ack = sub.get(timeout)
            if ack is not None:
                code = mission_result(ack.type)
                if code != MissionResult.ACCEPTED:
                    raise TransferError(f"vehicle refused to clear the {_what(mission_type)}: {code.wire_name} "
                                        f"({code.description})", result=code, mission_type=mission_type)
                return TransferResult(True, False, 0, time.perf_counter() - t0, tries, ln.autopilot,
                                      code, "cleared", opaque_id(ack), "pymavlink", mission_type)
    hint = ln.silence_hint()
    raise TransferError(f"no MISSION_ACK to MISSION_CLEAR_ALL ({retries + 1} tries)" + (f" ({hint})" if hint else ""),
                        result=MissionResult.TIMEOUT, mission_type=mission_type)


def set_current(link: Link, seq: int, *, timeout: float = 1.5, retries: int = 5) -> CurrentResult:
    """Make mission item ``seq`` the current one.

    Sends ``MISSION_SET_CURRENT`` and waits for ``MISSION_CURRENT`` with that seq (ArduPilot, PX4,
    mavsdk's server); if none confirms it, tries ``MAV_CMD_DO_SET_MISSION_CURRENT`` (224) once.

    Raises
    ------
    TransferError
        Neither way was confirmed (``result`` TIMEOUT) or the command was refused.

    References
    ----------
    MAVLink mission protocol, "Set Current Mission Item"
    (https://mavlink.io/en/services/mission.html#current_mission_item).
    """
    _check_link(link)
    t0 = time.perf_counter()
    seq = int(seq)
    ln = link
    msg = ln.mav.mission_set_current_encode(ln.target_system, ln.target_component, seq)
    tries = 0
    with ln.subscribe({"MISSION_CURRENT"}, lambda c: int(c.seq) == seq) as sub:
        for tries in range(retries + 1):
            ln.send(msg)
            if sub.get(timeout) is not None:
                return CurrentResult(seq, "MISSION_SET_CURRENT", time.perf_counter() - t0, tries)
    from mission.link.command import send_command  # local import: command imports nothing from here

    res = send_command(ln, 224, (float(seq), 0, 0, 0, 0, 0, 0), timeout=timeout, retries=1, check=False)
    if res.ok:
        return CurrentResult(seq, "MAV_CMD_DO_SET_MISSION_CURRENT", time.perf_counter() - t0, tries + res.attempts)
    raise TransferError(f"vehicle did not confirm mission item {seq} as current (MISSION_SET_CURRENT: no "
                        f"MISSION_CURRENT; MAV_CMD_DO_SET_MISSION_CURRENT: {res.result.wire_name})",
                        result=MissionResult.TIMEOUT)

