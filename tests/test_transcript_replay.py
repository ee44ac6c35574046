"""Replay the first seconds of recorded real transcripts against the embedded vehicle.

Recordings (``tests/data/flightlogs/``, see its README; srcSystem 255 = the ground station
that recorded them, 1 = the vehicle):

- ``arducopter-2-verify-relaxed-no-streams.tlog``: ArduCopter 4.7 SITL (speedup 5) on a link
  that asks for no streams: upload, read-back, GUIDED, arming refused until the EKF uses GPS,
  NAV_TAKEOFF, AUTO (first 5 s).
- ``arducopter-3-streams-requested.tlog``: the same with SET_MESSAGE_INTERVAL for six messages
  on connect (first 4 s).
- ``px4-sih-simple-first3s.tlog``: PX4 SIH SITL (speedup 1), every message of the first 3 s:
  upload (legacy MISSION_REQUEST first), read-back, ARM, MISSION_START; then the flight's
  DO_SET_ACTUATOR commands from ``px4-sih-simple-flight.tlog`` (every COMMAND_LONG/_ACK kept).

A :class:`mission.vehicle.sim.Vehicle` with the matching personality, the recorded HOME_POSITION as
home, the recorded speed-up and its *real* pre-arm timeline (nothing shortened: the replay
starts when the embedded vehicle's simulated clock reads what the real one's did at the first
recorded message, from its TIMESYNC or ``time_boot_ms``) gets the ground station's messages of
the window byte for byte from a raw pymavlink UDP socket (sysid 255, comp 190) at their
recorded times. Mission-protocol answers also wait for what they answered (an item for the
vehicle's request of its seq, MISSION_REQUEST_LIST for the upload's MISSION_ACK, a read-back
request for the previous item), as the recorded ground station did. Compared with what the real
vehicle sent in the same window:

(a) the message types, but for :data:`NOT_SIMULATED` (each asserted to be in the recording);
(b) the read-back (``compare_items(recorded, replayed, autopilot=...) == []``; item 0 on
    ArduPilot = the home given), the vehicle's item requests (legacy / ``_INT``, in order), the
    MISSION_ACK types and ArduPilot's MIS_TOTAL announcements;
(c) every COMMAND_ACK result in order, and the STATUSTEXTs (severity and text, in order:
    ``Arm: ...`` refusals, ``Arming motors``, ``Mission: 1 Takeoff``, PX4's ``Executing Mission``).

Documented, asserted exceptions (timing, not behaviour):

- :data:`PRE_CONNECT`: what ArduCopter had queued for a TCP port without a client and sent the
  moment the ground station connected, before its first message (arducopter-2: SYS_STATUS,
  HOME_POSITION, GPS_GLOBAL_ORIGIN, TIMESYNC, HEARTBEATs). The embedded vehicle listens on UDP
  and cannot send before the first datagram: the compared window starts there.
- ArduPilot repeats a failing pre-arm check (``PreArm: ...``) every 30 s on its own schedule (at
  30.4 and 26.4 s of simulated time in the two logs), the embedded one 30 s after boot: their
  number is compared, not their place among the other texts.
- An ARM attempt the real vehicle got less than :data:`JITTER` before the embedded vehicle's
  pre-arm checks pass (arducopter-2: at 4.212 s, 15 ms before; listed in the case and asserted)
  may arrive after that moment: then ACCEPTED, without its refusal text.
- UNKNOWN_* messages (ids pymavlink 2.4.50's dialect lacks: PX4's events 410/411, 380, 8) are
  not decoded from the recording and not compared.
- PX4's DO_SET_ACTUATOR commands (34-113 s into the flight, only HEARTBEATs between) are sent
  one after another (each after the previous ACK) right after the window: their ACK does not
  depend on the flight (ACCEPTED even with no output mapped, field notes).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable

import pytest
from pymavlink import mavutil

from mission.link.mission_transfer import compare_items, message_to_item
from mission.vehicle.sim import Vehicle

pytestmark = pytest.mark.timeout(90)

LOGS = Path(__file__).parent / "data" / "flightlogs"
JITTER = 0.05            # s wall: how late a replayed message may reach the vehicle
TRIGGER_TIMEOUT = 3.0    # s wall: how long an answer waits for what it answers
ARM, ACCEPTED = 400, 0
#: message types the embedded vehicle does not simulate (each is in the recording)
NOT_SIMULATED = {
    "ardupilot": frozenset(),
    "px4": frozenset({   # PX4's default streams: attitude, estimator and controller state ...
        "ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "LOCAL_POSITION_NED",
        "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT", "ESTIMATOR_STATUS",
        # ... sensors, battery, HUD, Remote ID and the mode-service message
        "ALTITUDE", "SCALED_PRESSURE", "DISTANCE_SENSOR", "BATTERY_STATUS", "VFR_HUD",
        "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM", "CURRENT_MODE"}),
}
#: what ArduCopter sends a TCP client the moment it connects (queued while nobody listened)
PRE_CONNECT = frozenset({"HEARTBEAT", "SYS_STATUS", "GPS_GLOBAL_ORIGIN", "HOME_POSITION",
                         "TIMESYNC"})
MISSION_REQUESTS = ("MISSION_REQUEST", "MISSION_REQUEST_INT")
MISSION_ITEMS = ("MISSION_ITEM_INT", "MISSION_ITEM")


@dataclass(frozen=True)
class Case:
    log: str
    autopilot: str
    speedup: float
    window: float                          # s of the transcript replayed
    boundary_arms: tuple[float, ...] = ()  # ARM attempts less than JITTER before "ready"


CASES = [
    Case("arducopter-2-verify-relaxed-no-streams.tlog", "ardupilot", 5.0, 5.0, (4.212,)),
    Case("arducopter-3-streams-requested.tlog", "ardupilot", 5.0, 4.0),
    Case("px4-sih-simple-first3s.tlog", "px4", 1.0, 3.0),
]
IDS = [c.log.split(".")[0] for c in CASES]


# ------------------------------------------------------------------------------------ transcripts
def read(name: str) -> list[tuple[float, object]]:
    """Every decoded message of a tlog as (seconds since its first message, message)."""
    log = mavutil.mavlink_connection(str(LOGS / name))
    out, t0 = [], None
    while (m := log.recv_match()) is not None:
        t0 = m._timestamp if t0 is None else t0
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_"):
            out.append((m._timestamp - t0, m))
    return out


def src(msgs, sysid: int, start: float = 0.0, end: float = float("inf")) -> list:
    return [(t, m) for t, m in msgs if m.get_srcSystem() == sysid and start <= t <= end]


def vehicle_clock(msgs, speedup: float) -> float:
    """The real vehicle's simulated clock (s since boot) at the transcript's first message:
    from its first TIMESYNC request (``ts1`` ns) or ``time_boot_ms``."""
    for t, m in src(msgs, 1):
        if m.get_type() == "TIMESYNC" and m.tc1 == 0:
            return m.ts1 / 1e9 - speedup * t
        if hasattr(m, "time_boot_ms"):
            return m.time_boot_ms / 1e3 - speedup * t
    raise AssertionError("no vehicle clock in the transcript")


def home_of(msgs) -> tuple[float, float, float]:
    m = next(m for _, m in src(msgs, 1) if m.get_type() == "HOME_POSITION")
    return m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3


# ------------------------------------------------------------------------------------ replay
@dataclass
class Step:
    t: float
    msg: object
    trigger: Callable[[object], bool] | None = None


def _is(types: str | tuple, seq: int | None = None) -> Callable[[object], bool]:
    types = (types,) if isinstance(types, str) else types
    return lambda m: m.get_type() in types and (seq is None or m.seq == seq)


def script(gcs: list) -> list[Step]:
    """The ground station's messages; mission-protocol answers wait for what they answer."""
    steps, count, uploading = [], 0, False
    for t, m in gcs:
        kind, trigger = m.get_type(), None
        if kind in MISSION_ITEMS:
            trigger = _is(MISSION_REQUESTS, m.seq)
        elif kind == "MISSION_REQUEST_LIST" and uploading:
            trigger = _is("MISSION_ACK")
        elif kind in MISSION_REQUESTS:
            trigger = _is("MISSION_COUNT") if m.seq == 0 else _is(MISSION_ITEMS, m.seq - 1)
            count = max(count, m.seq + 1)
        elif kind == "MISSION_ACK":
            trigger = _is(MISSION_ITEMS, count - 1)
        uploading = uploading or kind == "MISSION_COUNT"
        steps.append(Step(t, m, trigger))
    return steps


@dataclass
class Replay:
    """A raw pymavlink ground station (255/190) sending :class:`Step` s on a replay clock."""

    url: str
    zero: float                                   # monotonic time of transcript time 0
    received: list = field(default_factory=list)  # (replay time, message) from the vehicle

    def __post_init__(self):
        self.c = mavutil.mavlink_connection(self.url, source_system=255, source_component=190)
        self._cursor = 0

    def now(self) -> float:
        return time.monotonic() - self.zero

    def _triggered(self, step: Step) -> bool:
        if step.trigger is None:
            return True
        for i in range(self._cursor, len(self.received)):
            if step.trigger(self.received[i][1]):
                self._cursor = i + 1
                return True
        return False

    def _receive(self, until: float) -> None:
        m = self.c.recv_match(blocking=True, timeout=max(0.0005, min(0.005, until - self.now())))
        while m is not None:
            if m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
                self.received.append((self.now(), m))
            m = self.c.recv_match(blocking=False)

    def run(self, steps: list[Step], end: float) -> None:
        """Send every step at its time (once its trigger came), receive until ``end``."""
        i, waiting_since = 0, None
        while i < len(steps) or self.now() < end:
            if i < len(steps) and self.now() >= steps[i].t:
                if self._triggered(steps[i]):
                    self.c.write(bytes(steps[i].msg.get_msgbuf()))
                    i, waiting_since = i + 1, None
                    continue
                waiting_since = waiting_since or self.now()
                assert self.now() - waiting_since < TRIGGER_TIMEOUT, \
                    f"the vehicle never sent what {steps[i].msg} answers"
            self._receive(steps[i].t if i < len(steps) else end)

    def command(self, m, timeout: float = 2.0) -> None:
        """Send a recorded COMMAND_LONG and wait for its COMMAND_ACK."""
        start, end = len(self.received), self.now() + timeout
        self.c.write(bytes(m.get_msgbuf()))
        while not any(a.get_type() == "COMMAND_ACK" and a.command == m.command
                      for _, a in self.received[start:]):
            assert self.now() < end, f"no COMMAND_ACK for {m}"
            self._receive(end)


def vehicle_epoch(v: Vehicle, samples: int = 40) -> float:
    """Monotonic time at which the vehicle's simulated clock read 0. A state read is at most one
    loop iteration stale, so each ``now - sim_time / speedup`` is an upper bound: the least of a
    few is exact to a fraction of a millisecond."""
    best = float("inf")
    for _ in range(samples):
        sim = v.state().sim_time
        best = min(best, time.monotonic() - sim / v.speedup)
        time.sleep(0.002)
    return best


@lru_cache(maxsize=None)
def px4_actuator_commands() -> tuple[list, list]:
    """The flight's DO_SET_ACTUATOR commands and the real vehicle's (command, result) for them."""
    msgs = read("px4-sih-simple-flight.tlog")
    cmds = [m for _, m in src(msgs, 255) if m.get_type() == "COMMAND_LONG" and m.command == 187]
    return cmds, [a for a in acks(src(msgs, 1)) if a[0] == 187]


@dataclass
class Compared:
    case: Case
    recorded: list          # the real vehicle's messages in the window (from the GCS's first)
    pre_connect: list       # ... before the ground station's first message
    gcs: list               # the ground station's messages in the window
    replayed: list          # the embedded vehicle's messages in the window
    extra: list             # ... after it (PX4's DO_SET_ACTUATOR commands)
    home: tuple
    ready_at: float         # transcript time at which the embedded vehicle may arm


_REPLAYS: dict[Case, Future] = {}


def compared(case: Case) -> Compared:
    """``case`` replayed (once per session) next to its recording.

    The first call starts every case's replay at once, each on its own thread with its own
    vehicle and ground station: a replay is paced by the recorded clock and mostly waits (for
    the vehicle's boot timeline to reach the log's, and between the recorded messages; about
    15 % of one core for the three), so together they take as long as the longest one instead
    of the sum. Each keeps its own recorded pacing and JITTER; none shares anything with another.
    """
    if not _REPLAYS:
        logs = {c: read(c.log) for c in CASES}      # parsed first: no replay waits for a parse
        px4_actuator_commands()
        pool = ThreadPoolExecutor(max_workers=len(CASES), thread_name_prefix="replay")
        _REPLAYS.update({c: pool.submit(replay_case, c, logs[c]) for c in CASES})
        pool.shutdown(wait=False)
    return _REPLAYS[case].result()


def replay_case(case: Case, msgs: list) -> Compared:
    """Replay ``case`` (its log read: ``msgs``) against a new embedded vehicle and put it next
    to its recording."""
    gcs = src(msgs, 255, 0.0, case.window)
    clock0, home = vehicle_clock(msgs, case.speedup), home_of(msgs)
    v = Vehicle("udpin:127.0.0.1:0", autopilot=case.autopilot, speedup=case.speedup,
                home=home).start()
    try:
        zero = vehicle_epoch(v) + clock0 / case.speedup
        assert zero > time.monotonic() + 0.1, "the vehicle's clock is already past the log's"
        r = Replay(v.connect_url, zero)
        try:
            time.sleep(max(0.0, zero - time.monotonic() - 0.02))
            r.run(script(gcs), case.window)
            cut = len(r.received)
            if case.autopilot == "px4":
                for m in px4_actuator_commands()[0]:
                    r.command(m)
        finally:
            r.c.close()
    finally:
        v.stop()
    assert v.errors == []
    first = gcs[0][0]
    return Compared(case, src(msgs, 1, first, case.window),
                    [(t, m) for t, m in src(msgs, 1) if t < first], gcs,
                    [(t, m) for t, m in r.received[:cut] if t <= case.window], r.received[cut:],
                    home, (v.autopilot.prearm_seconds - clock0) / case.speedup)


# ------------------------------------------------------------------------------------ comparisons
def types(msgs) -> set[str]:
    return {m.get_type() for _, m in msgs}


def acks(msgs) -> list[tuple[int, int]]:
    return [(m.command, m.result) for _, m in msgs if m.get_type() == "COMMAND_ACK"]


def texts(msgs, periodic: bool = False) -> list[tuple[int, str]]:
    """STATUSTEXTs in order (``periodic``: only ArduPilot's repeated ``PreArm: ...`` ones)."""
    return [(m.severity, m.text) for _, m in msgs if m.get_type() == "STATUSTEXT"
            and m.text.startswith("PreArm: ") == periodic]


def requests(msgs) -> list[tuple[str, int]]:
    return [(m.get_type(), m.seq) for _, m in msgs if m.get_type() in MISSION_REQUESTS]


def mission_acks(msgs) -> list[int]:
    return [m.type for _, m in msgs if m.get_type() == "MISSION_ACK"]


def readback(msgs) -> list:
    return [message_to_item(m) for _, m in msgs if m.get_type() == "MISSION_ITEM_INT"]


def mis_total(msgs) -> list[float]:
    return [m.param_value for _, m in msgs
            if m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TOTAL"]


def arm_attempts(c: Compared) -> list[float]:
    return [t for t, m in c.gcs
            if m.get_type() == "COMMAND_LONG" and m.command == ARM and m.param1 == 1]


def boundary(c: Compared) -> list[float]:
    """ARM attempts less than JITTER before the embedded vehicle's checks pass."""
    return [t for t in arm_attempts(c) if c.ready_at - JITTER < t < c.ready_at]


def expected_acks_and_texts(c: Compared) -> tuple[list, list]:
    """The recorded COMMAND_ACKs and texts; a boundary attempt the replayed vehicle accepted
    is expected ACCEPTED and without its ``Arm: ...`` refusal texts (module docstring)."""
    want_acks, msgs = acks(c.recorded), list(c.recorded)
    arm_acks = [i for i, (cmd, _) in enumerate(want_acks) if cmd == ARM]
    got = [res for cmd, res in acks(c.replayed) if cmd == ARM]
    attempts = arm_attempts(c) + [float("inf")]
    for k, t in enumerate(attempts[:-1]):
        if t in boundary(c) and got[k] == ACCEPTED:
            want_acks[arm_acks[k]] = (ARM, ACCEPTED)
            msgs = [(tm, m) for tm, m in msgs if not (m.get_type() == "STATUSTEXT"
                    and m.text.startswith("Arm: ") and t <= tm < attempts[k + 1])]
    return want_acks, texts(msgs)


# ------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_message_types(case):
    c = compared(case)
    real, ours, skipped = types(c.recorded), types(c.replayed), NOT_SIMULATED[case.autopilot]
    assert skipped <= real, f"stale NOT_SIMULATED entries: {skipped - real}"
    assert not (real - skipped) - ours, f"missing: {(real - skipped) - ours}"
    assert not ours - real, f"unexpected: {ours - real}"
    assert types(c.pre_connect) <= PRE_CONNECT       # queued for a TCP client (docstring)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_mission_transfer(case):
    c = compared(case)
    ap = 3 if case.autopilot == "ardupilot" else 12
    real, ours = readback(c.recorded), readback(c.replayed)
    assert real and compare_items(real, ours, autopilot=ap) == []
    if ap == 3:   # item 0 = home: the recorded HOME_POSITION the vehicle was given
        lat, lon, _ = c.home
        assert (ours[0].x, ours[0].y) == (round(lat * 1e7), round(lon * 1e7))
        assert (ours[0].x, ours[0].y) == (real[0].x, real[0].y)
        assert ours[0].z == pytest.approx(real[0].z, abs=0.01)
    assert requests(c.replayed) == requests(c.recorded)        # ArduPilot: legacy, PX4: first
    assert mission_acks(c.replayed) == mission_acks(c.recorded) == [0]
    assert mis_total(c.replayed) == mis_total(c.recorded)      # ArduPilot: 2..9; PX4: none
    assert mis_total(c.recorded) == ([float(n) for n in range(2, 10)] if ap == 3 else [])


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_command_results_and_texts(case):
    c = compared(case)
    assert [round(t, 3) for t in boundary(c)] == list(case.boundary_arms)
    want_acks, want_texts = expected_acks_and_texts(c)
    assert acks(c.replayed) == want_acks
    assert texts(c.replayed) == want_texts
    assert len(texts(c.replayed, periodic=True)) == len(texts(c.recorded, periodic=True))
    if case.autopilot == "px4":
        commands, results = px4_actuator_commands()
        assert len(commands) == len(results) == 7
        assert acks(c.extra) == results == [(187, ACCEPTED)] * 7
