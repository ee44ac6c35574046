"""Mission protocol client (GCS side) on a :class:`mission.link.connection.Link`: upload, download, clear, set current.

Implements the MAVLink mission microservice (https://mavlink.io/en/services/mission.html):

- upload: ``MISSION_COUNT`` -> the vehicle requests each item (``MISSION_REQUEST_INT``, or the
  legacy ``MISSION_REQUEST`` id 40 that ArduPilot and PX4 still send: both are answered with
  ``MISSION_ITEM_INT``) -> ``MISSION_ACK``. Requests are answered on the link's reader thread
  the moment they arrive (no polling). Repeated or out-of-order requests are answered again. On a
  timeout (``timeout`` after MISSION_COUNT, ``item_timeout`` after an item) the last message is
  re-sent, up to ``retries`` times without progress. ``MAV_MISSION_INVALID_SEQUENCE`` keeps the
  transfer open (ArduPilot does, and re-requests); every other refusal ends it with a
  :class:`TransferError` naming the ``MAV_MISSION_RESULT``. If the final ACK is lost but every
  item was delivered, a verifying upload reads the mission back and succeeds if it matches.
- download: ``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` per item
  (re-requested on loss) -> ``MISSION_ACK``.
- verify: download after upload and :func:`compare_items`: on ArduPilot / PX4 against what the
  autopilot stores (:mod:`mission.link.storage`: NAV_LAND's param4 kept as its sign, dropped params
  read back 0, frames 6->3 / 3->6, ...), otherwise tolerant to float32/cm rounding, frame variants
  (6<->3, 5<->0, 11<->10), NaN params read back as 0; ArduPilot's item 0 (home) is skipped.

``opaque_id`` (the plan id in newer MAVLink's MISSION_ACK / MISSION_COUNT extensions) is read from
the raw payload: pymavlink 2.4.50's dialects predate the field; ``link.plan_ids`` keeps the last one.

Re-sending the last item when the next request does not come is what lets a spec-following
vehicle recover a lost request at once (it drops the out-of-sequence repeat and re-requests the
item it expects); ArduPilot answers the repeat with INVALID_SEQUENCE and re-requests on its own
timer. mavsdk 4.1's MissionRawServer, however, appends every MISSION_ITEM_INT it receives
without checking ``seq``: on a lossy link (or with duplicated datagrams) its mission gets
corrupted whoever the client is; ``verify`` catches that (VERIFY_FAILED).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

from planner.errors import LinkError, TransferError

from mission.link.items import MissionItem, check_capacity, is_nav_command, mission_items
from mission.link.connection import Link
from mission.link.results import MissionResult, TransferResult, mission_result
from mission.link.storage import ARDUPILOT, PX4, StorageError, keeps_position, stored_form
from mission.link.mission_protocol import Download, ProgressBar, Upload, item_to_message, message_to_item, opaque_id

__all__ = ["upload", "download", "clear", "set_current", "compare_items", "item_to_message",
           "message_to_item", "CurrentResult", "ProgressBar"]

_FRAME_NORMAL = {3: 6, 0: 5, 10: 11}  # non-_INT frame -> _INT twin
_ARDUPILOT = 3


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
             retries: int = 5, progress: bool | Callable[[int, int], None] | None = None) -> list[MissionItem]:
    """Read the vehicle's mission (MAVLink mission protocol, download sequence).

    Parameters
    ----------
    link : Link
    mission_type : int
        MAV_MISSION_TYPE (0 mission, 1 fence, 2 rally).
    timeout, item_timeout : float
        Seconds to wait for MISSION_COUNT / for each item before re-sending the request.
    retries : int
        Re-sends without progress before giving up.
    progress : None (tqdm bar on a tty after 1 s), bool, or callable(done, total)

    Returns
    -------
    list of MissionItem
        As the vehicle reports them (ArduPilot: item 0 is the current home, AMSL).

    Raises
    ------
    TransferError
        Timeout after the retries, or the vehicle refused (``.result`` says which).

    References
    ----------
    MAVLink mission protocol, "Download a Mission from the Vehicle"
    (https://mavlink.io/en/services/mission.html#download_mission).
    """
    _check_link(link)
    m = Download(link, mission_type, timeout, item_timeout, retries)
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
           retries: int = 5, progress: bool | Callable[[int, int], None] | None = None, verify: bool = True,
           capacity: int | None = None, ready_timeout: float = 30.0) -> TransferResult:
    """Upload mission items (MAVLink mission protocol, upload sequence), then optionally verify.

    Parameters
    ----------
    link : Link
    items : Mission or sequence of MissionItem
        Renumbered to ``seq`` = position; ``mission_type`` is set on every item.
    mission_type : int
        MAV_MISSION_TYPE (0 mission, 1 fence, 2 rally).
    timeout : float
        Seconds to wait for the first request after MISSION_COUNT before re-sending it.
    item_timeout : float
        Seconds to wait for the next request (or the ACK) after an item before re-sending it.
    retries : int
        Re-sends without progress before giving up (per phase, reset on each new request).
    progress : None (tqdm bar on a tty when it takes over 1 s), bool, or callable(done, total)
    verify : bool
        Download afterwards and compare (:func:`compare_items`).
    capacity : int, optional
        Refuse before sending anything if there are more items (:func:`mission.link.items.check_capacity`).
    ready_timeout : float
        Wait this long for a booting vehicle (MAV_STATE_BOOT) to reach STANDBY first.

    Returns
    -------
    TransferResult

    Raises
    ------
    TransferError
        The vehicle refused (``.result`` = the MAV_MISSION_RESULT, named in the message), timeout,
        protocol error, or the read-back differs (VERIFY_FAILED).
    LinkError
        The link is closed or the vehicle is still booting after ``ready_timeout``.

    References
    ----------
    MAVLink mission protocol, "Upload a Mission to the Vehicle", "Timeouts and Retries"
    (https://mavlink.io/en/services/mission.html#uploading_mission).
    """
    _check_link(link)
    items = mission_items(items)
    items = [replace(it, seq=i, mission_type=mission_type) if (it.seq != i or it.mission_type != mission_type)
             else it for i, it in enumerate(items)]
    check_capacity(items, capacity)
    link.wait_ready(ready_timeout)
    t0 = time.perf_counter()
    m = Upload(link, items, mission_type, timeout, item_timeout, retries)
    bar = ProgressBar(progress, "upload")
    try:
        m.run(bar)
    finally:
        bar.close()
    n = len(items)
    what = _what(mission_type)
    assert m.result is not None
    accepted = m.result == MissionResult.ACCEPTED
    if not accepted and not (m.ack_missing and verify):
        if m.result == MissionResult.TIMEOUT:
            raise TransferError(f"{what} upload timed out: {m.message}", result=m.result, mission_type=mission_type)
        if m.result.value >= 100:  # local outcome: protocol error, link closed...
            raise TransferError(f"{what} upload failed: {m.result.wire_name} ({m.message})", result=m.result,
                                mission_type=mission_type)
        extra = ""
        if m.result == MissionResult.NO_SPACE and link.system_status == 1:
            extra = "; the vehicle is still booting"
        raise TransferError(f"vehicle refused the {what}: {m.result.wire_name} ({m.result.description}; "
                            f"{what} has {n} items{extra})", result=m.result, mission_type=mission_type)
    retries_used = m.total_retries
    if accepted:
        link.plan_ids[int(mission_type)] = m.opaque_id
    message = f"{n} items accepted" if accepted else f"{n} items delivered, {m.message}"
    verified = False
    if verify:
        try:
            got = download(link, mission_type=mission_type, timeout=timeout, item_timeout=item_timeout,
                           retries=retries, progress=False)
        except TransferError as exc:
            raise TransferError(f"{what} upload {'accepted' if accepted else 'unconfirmed'} but verify failed: {exc}",
                                result=exc.result, mission_type=mission_type) from None
        diffs = compare_items(items, got, autopilot=link.autopilot,
                              skip_home=None if int(mission_type) == 0 else False)  # home: missions only
        if diffs:
            more = f" (+{len(diffs) - 1} more)" if len(diffs) > 1 else ""
            raise TransferError(f"{what} verify failed: {diffs[0]}{more}", result=MissionResult.VERIFY_FAILED,
                                mission_type=mission_type)
        verified = True
        message += ", verified by download" if accepted else "; the download matches"
    return TransferResult(ok=True, verified=verified, items=n, seconds=time.perf_counter() - t0,
                          retries=retries_used, autopilot=link.autopilot, result=MissionResult.ACCEPTED,
                          message=message, opaque_id=m.opaque_id, backend="pymavlink", mission_type=mission_type,
                          repeats=m.repeats, legacy_requests=m.legacy)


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


# --------------------------------------------------------------------------------------------
def _close(a: float, b: float, *, nan_as_zero: bool) -> bool:
    if math.isnan(a):
        return math.isnan(b) or (nan_as_zero and b == 0.0)
    if math.isnan(b):
        return False
    return abs(a - b) <= 1e-6 * max(1.0, abs(a))  # float32 on the wire


def _z_close(a: float, b: float, *, nan_as_zero: bool) -> bool:
    if math.isnan(a):
        return math.isnan(b) or (nan_as_zero and b == 0.0)
    return abs(a - b) <= 0.01  # altitude stored in cm


def _stored(item: MissionItem, autopilot: int) -> MissionItem | None:
    """The autopilot's stored form of ``item`` (:mod:`mission.link.storage`), None where it has no model."""
    if int(autopilot) not in (ARDUPILOT, PX4):
        return None  # generic: the tolerant comparison
    try:
        return stored_form(item, autopilot)
    except StorageError:
        return None


def _item_diffs(i: int, e: MissionItem, a: MissionItem, s: MissionItem | None, located: bool) -> list[str]:
    """Differences of one item: read-back ``a`` against uploaded ``e`` or its stored form ``s``.

    Without a stored form (generic autopilot, unmodelled command) the tolerances are the generic
    ones (a NaN param read back as 0 on NAV items, a NaN z as 0); with one, a field must equal
    what was uploaded or what the autopilot stores (float32 / cm rounding aside).
    """
    out: list[str] = []
    nan0 = s is None and is_nav_command(e.command)

    def ok(pe: float, pa: float, ps: float | None, close: Callable[..., bool], nan_as_zero: bool) -> bool:
        return close(pe, pa, nan_as_zero=nan_as_zero) or (ps is not None and close(ps, pa, nan_as_zero=False))

    if located and _FRAME_NORMAL.get(e.frame, e.frame) != _FRAME_NORMAL.get(a.frame, a.frame) \
            and (s is None or s.frame != a.frame):
        out.append(f"item {i}: frame {e.frame} uploaded, {a.frame} read back")
    if e.autocontinue != a.autocontinue and (s is None or s.autocontinue != a.autocontinue):
        out.append(f"item {i}: autocontinue {e.autocontinue} uploaded, {a.autocontinue} read back")
    if e.mission_type != a.mission_type:
        out.append(f"item {i}: mission_type {e.mission_type} uploaded, {a.mission_type} read back")
    sp = s.params if s is not None else (None,) * 4
    for k, (pe, pa, ps) in enumerate(zip(e.params, a.params, sp), start=1):
        if not ok(pe, pa, ps, _close, nan0):
            out.append(f"item {i}: param{k} {pe!r} uploaded, {pa!r} read back")
    def near(r: MissionItem) -> bool:
        return abs(r.x - a.x) <= 1 and abs(r.y - a.y) <= 1  # 1e-7 deg

    if not (near(e) or (s is not None and near(s))):
        out.append(f"item {i}: x/y {e.x}/{e.y} uploaded, {a.x}/{a.y} read back")
    if not ok(e.z, a.z, s.z if s is not None else None, _z_close, s is None):
        out.append(f"item {i}: z {e.z!r} uploaded, {a.z!r} read back")
    return out


def compare_items(expected: Sequence[MissionItem], actual: Sequence[MissionItem], *, autopilot: int = 0,
                  skip_home: bool | None = None) -> list[str]:
    """Differences between an uploaded and a read-back mission, one line each ([] = same).

    ArduPilot (``autopilot`` = 3) and PX4 (12): each read-back field must equal the uploaded
    one or the autopilot's stored form of it (:func:`mission.link.storage.stored_form`, from
    AP_Mission.cpp ``mavlink_int_to_mission_cmd`` / ``mission_cmd_to_mavlink_int`` and PX4
    mavlink_mission.cpp ``parse_mavlink_mission_item`` / ``format_mavlink_mission_item``), within
    float32 rounding, 0.01 m of altitude (cm) and 1e-7 deg: e.g. ArduPilot's NAV_LAND param4 NaN
    read back as +-1, dropped params read back 0, integers truncated, frames without ``_INT``;
    PX4's yaw wrapped to 0..360. The frame is compared where the position is stored. A
    position, altitude, command, DO value or stored param that differs is reported.

    Generic autopilot (0) and commands the model does not cover: float32 rounding of params,
    altitude stored in cm (|dz| <= 0.01 m), lat/lon +-1e-7 deg, frame written without/with
    ``_INT`` (6<->3, 5<->0, 11<->10), the frame of non-positional (DO/condition) items, a NaN
    param read back as 0 on NAV items (on DO items NaN means "unchanged" and 0 would not).

    Always: the ``current`` flag is not compared (PX4 reports it unreliably) and, on ArduPilot
    (``autopilot`` = 3, or ``skip_home``), item 0 (home: replaced by the vehicle) is skipped.
    """
    if skip_home is None:
        skip_home = int(autopilot) == _ARDUPILOT
    diffs: list[str] = []
    if len(expected) != len(actual):
        diffs.append(f"item count: uploaded {len(expected)}, read back {len(actual)}")
        return diffs
    for i, (e, a) in enumerate(zip(expected, actual)):
        if skip_home and i == 0:
            continue
        if e.command != a.command:
            diffs.append(f"item {i}: command {e.command} uploaded, {a.command} read back")
            continue
        s = _stored(e, autopilot)
        located = is_nav_command(e.command) if s is None else keeps_position(e, autopilot)
        diffs.extend(_item_diffs(i, e, a, s, located))
    return diffs
