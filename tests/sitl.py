"""ArduCopter SITL for opt-in tests and benchmarks: one instance in its own directory (home at
a roadmap's origin, relay 1 configured, ended by its PID), and a lossless monitor on its serial
1 (TCP 5762) that records the vehicle's MISSION_ITEM_REACHED and RELAY_STATUS in its own time.

SITL listens on every interface: :class:`Sitl` refuses to start outside a network namespace that
has only loopback (``unshare --net sh -c 'ip link set lo up && ...'``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from mission.flight.stage_truth import SWITCH_ALLOWANCE

__all__ = ["Sitl", "Monitor", "audit_claims", "only_loopback", "HOST", "SitlError"]

HOST = "127.0.0.1"


class SitlError(RuntimeError):
    """SITL cannot run here (not a loopback-only network namespace, no binary)."""


def only_loopback() -> bool:
    """This network namespace has no interface but loopback (/proc/net/dev is per namespace)."""
    lines = Path("/proc/net/dev").read_text().splitlines()[2:]
    return {ln.split(":")[0].strip() for ln in lines} <= {"lo"}


class Sitl:
    """One ArduCopter SITL instance in its own directory (ended by its PID)."""

    def __init__(self, binary: str, home: tuple, extra: dict | None = None,
                 speedup: float = 5.0):
        if not only_loopback():
            raise SitlError("SITL listens on every interface: run in a network namespace with "
                            "only loopback (unshare --net sh -c 'ip link set lo up && ...')")
        binary = Path(binary)
        defaults = Path(os.environ.get("SECURE_ROUTE_SITL_DEFAULTS", binary.parent / "copter.parm"))
        self.dir = Path(tempfile.mkdtemp(prefix="sitl-"))
        params = {"RELAY1_FUNCTION": 1, "RELAY1_PIN": 13, **(extra or {})}
        (self.dir / "extra.parm").write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        cmd = [str(binary), "--model", "+", "--speedup", f"{speedup:g}", "-I0",
               "--defaults", f"{defaults},{self.dir / 'extra.parm'}",
               "--home", ",".join(f"{x:.7f}" for x in home[:3]) + ",0"]
        self.log = open(self.dir / "sitl.log", "wb")
        self.proc = subprocess.Popen(cmd, cwd=self.dir, stdout=self.log, stderr=subprocess.STDOUT)
        end = time.monotonic() + 30
        while time.monotonic() < end:
            with socket.socket() as s:
                if s.connect_ex((HOST, 5760)) == 0:
                    break
            time.sleep(0.2)
        # (that probe connection was serial 0's first client; SITL serves the next one after it)

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


class Monitor:
    """Serial 1 (TCP 5762): the vehicle's REACHED items and relay 0 in its own time, lossless."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection(f"tcp:{HOST}:5762", source_system=250)
        self.reached: dict[int, float] = {}
        self.relay: list[tuple[float, bool]] = []
        self.t = 0.0
        self._stop = threading.Event()
        self.conn.wait_heartbeat(timeout=60)
        for msg_id in (33, 376, 42):        # its own channel: its own rates
            self.conn.mav.command_long_send(1, 1, 511, 0, msg_id, 100000, 0, 0, 0, 0, 0)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if hasattr(m, "time_boot_ms"):
                self.t = m.time_boot_ms / 1000.0
            if m.get_type() == "RELAY_STATUS" and m.present & 1:
                self.relay.append((m.time_boot_ms / 1000.0, bool(m.on & 1)))
            elif m.get_type() == "MISSION_ITEM_REACHED" and m.seq not in self.reached:
                self.reached[int(m.seq)] = self.t

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()

    def state_at(self, t: float) -> bool:
        """Relay 0 as the vehicle reported it last at or before vehicle time ``t``."""
        on = False
        for ts, x in self.relay:
            if ts > t:
                break
            on = x
        return on

    def audit(self, r, allowance: float | None = None) -> dict:
        """:func:`audit_claims` of flight ``r`` against what this monitor saw."""
        a = SWITCH_ALLOWANCE + 2 * 0.1 + 0.2 if allowance is None else allowance  # 10 Hz + its spacing
        return audit_claims(r.stages, self.reached, self.state_at, a)


def audit_claims(stages, reached: dict, state_at, allowance: float) -> dict:
    """The record's claims against the vehicle's own history: ``reached`` (seq -> vehicle time
    the item was reached) gives each stage's true interval, ``state_at(t)`` the output's real
    state. Counts missed stages, stages whose real output differed from the decision for most
    of the stage (``differ``), ``confirmed`` true / false / null, and ``false_confirmed``: a
    stage called confirmed whose real output differed from the decision anywhere between its
    true start + ``allowance`` and its true end - it (a defended stage whose decision switched
    off inside it, the early release or the stopping state, judged up to that switch, as the
    record is). ``bad`` lists those stages."""
    seqs = [d.seq for d in stages]
    first = min(seqs) - 1 if seqs else 1          # the take-off item
    out = dict(missed=0, differ=0, true=0, false=0, null=0, false_confirmed=0, bad=[])
    for d in stages:
        out["missed"] += d.missed
        out[{True: "true", False: "false", None: "null"}[d.confirmed]] += 1
        prev = d.seq - 1 if d.seq - 1 in reached else first
        if prev not in reached or d.seq not in reached:
            continue
        a, b = reached[prev], reached[d.seq]
        grid = [a + (b - a) * i / 200 for i in range(201)]
        on = [state_at(t) for t in grid]
        if sum(x == d.defend for x in on) < len(on) / 2:
            out["differ"] += 1
        if d.confirmed:
            inner = [x for t, x in zip(grid, on) if a + allowance <= t <= b - allowance]
            if d.defend and (d.release is not None or d.detected):
                k = next((i for i, x in enumerate(inner)
                          if not x and (d.detected or any(inner[:i]))), len(inner))
                inner = inner[:k]
            if any(x != d.defend for x in inner):
                out["false_confirmed"] += 1
                out["bad"].append(d.seq)
    return out
