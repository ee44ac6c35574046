"""The record against the vehicle's own log over a bad link (issue 20), side by side in one run.

Each trial flies ``missions/simple.json`` (``--seed`` = the trial) against the embedded ArduCopter
on ``tcpin`` behind the loopback frame-dropping proxy of the test tree (``tests/frameproxy.py``:
whole MAVLink frames dropped both ways with the given probability), or with the link cut from the
3rd stage's start until after the landing. For every flight it counts: the upload verified, the
flight completed, stages missed, stages whose vehicle-reported state (the vehicle's actuator log,
by its REACHED times) differed from the decision for most of the stage, the record's
``confirmed`` true / false / null, and **false confirmations**: a stage called confirmed whose
real output differed from the decision anywhere between its true start + the switch allowance
and its true end - the allowance (goal: none at any loss).

    python bench/bench_bad_link.py [--trials 3] [--speedup 20] [--losses 0,0.1,0.2,0.3] [--no-cut]
    unshare --net sh -c 'ip link set lo up && .venv/bin/python bench/bench_bad_link.py \
        --sitl /path/to/arducopter --speedup 5 --trials 2'     # on SITL, audited by a monitor
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from mission import fly  # noqa: E402
from mission.flight.stage_truth import SWITCH_ALLOWANCE  # noqa: E402
from mission.vehicle.sim import Vehicle  # noqa: E402
from planner.roadmap import load_roadmap  # noqa: E402
from planner.route import solve  # noqa: E402

from frameproxy import TcpFrameProxy  # noqa: E402
from sitl import audit_claims  # noqa: E402

FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)


def value_at(acts, t: float) -> bool:
    """The embedded vehicle's countermeasure at vehicle time ``t`` (its actuator log)."""
    v = 0.0
    for a in acts:
        if a.sim_time <= t:
            v = a.value
    return v >= 0.5


def trial(route, rm, loss: float | None, seed: int, speedup: float) -> dict:
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    row = dict(verified=0, completed=0, error="")
    with Vehicle("tcpin:127.0.0.1:0", autopilot="ardupilot", speedup=speedup, home=home,
                 **FAST) as v, TcpFrameProxy(v.port, drop=loss or 0.0, seed=seed) as proxy:
        class Cut:
            done = False

            def on_stage(self, d):
                if loss is None and not self.done and d.seq == 4:      # the 3rd stage
                    self.done = True
                    t = threading.Timer(0.05, proxy.cut_for, (150.0 / speedup + 3.0,))
                    t.daemon = True
                    t.start()

            def on_event(self, ev):
                pass

        try:
            r = fly(rm, route=route, connect=proxy.url, seed=seed, silence=0.5, observer=Cut(),
                    timeout=300.0 / speedup + 60.0)
        except Exception as exc:  # noqa: BLE001 - a failed flight is a row too
            row["error"] = f"{type(exc).__name__}: {exc}"[:90]
            return row
        acts, vev = v.actuator_log, v.event_log
    row["verified"] = int(bool(r.upload and r.upload.get("verified")))
    row["completed"] = int(r.completed)
    if not r.completed:
        row["error"] = f"not completed: {r.message}"[:200]
    reached = {e.seq: e.sim_time for e in vev if e.kind == "REACHED"}
    row.update(audit_claims(r.stages, reached, lambda t: value_at(acts, t),
                            SWITCH_ALLOWANCE + 2.0 * 0.4 * speedup / 20.0))
    return row


def trial_sitl(binary: str, route, rm, loss: float | None, seed: int, speedup: float) -> dict:
    """The same flight on ArduCopter SITL (serial 0 behind the proxy), checked against the
    lossless monitor on its serial 1 (tests/sitl.py); in a loopback-only network namespace."""
    from sitl import Monitor, Sitl

    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    row = dict(verified=0, completed=0, error="")
    sitl, mon = Sitl(binary, home, speedup=speedup), []
    try:
        with TcpFrameProxy(5760, drop=loss or 0.0, seed=seed) as proxy:
            class Cut:
                done = False

                def on_stage(self, d):
                    if loss is None and not self.done and d.seq == 4:
                        self.done = True
                        t = threading.Timer(0.1, proxy.cut_for, (200.0 / speedup + 10.0,))
                        t.daemon = True
                        t.start()

                def on_event(self, ev):
                    if ev.kind == "STREAMS" and not mon:    # fly is on serial 0: SITL runs
                        mon.append(Monitor())

            try:
                r = fly(rm, route=route, connect=proxy.url, seed=seed, observer=Cut(),
                        timeout=600.0 / speedup + 120.0)
            except Exception as exc:  # noqa: BLE001 - a failed flight is a row too
                row["error"] = f"{type(exc).__name__}: {exc}"[:90]
                return row
        row["verified"] = int(bool(r.upload and r.upload.get("verified")))
        row["completed"] = int(r.completed)
        if not r.completed:
            row["error"] = f"not completed: {r.message}"[:200]
        if mon:
            row.update(mon[0].audit(r))
    finally:
        for m in mon:
            m.close()
        sitl.close()
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--losses", default="0,0.1,0.2,0.3")
    ap.add_argument("--no-cut", action="store_true")
    ap.add_argument("--sitl", metavar="ARDUCOPTER", default=None,
                    help="fly on ArduCopter SITL instead (a fresh instance per flight; run in a "
                    "loopback-only network namespace: unshare --net sh -c 'ip link set lo up && ...')")
    a = ap.parse_args()
    rm = load_roadmap(str(ROOT / "missions" / "simple.json"))
    route = solve(rm)
    cases = [float(x) for x in a.losses.split(",")] + ([] if a.no_cut else [None])
    cols = ("verified", "completed", "missed", "differ", "true", "false", "null", "false_confirmed")
    who = f"ArduCopter SITL ({a.sitl})" if a.sitl else "embedded ArduCopter"
    print(f"missions/simple.json, {who} x{a.speedup:g} behind the frame proxy, "
          f"{a.trials} flights per case")
    print(f"{'link':>16} " + " ".join(f"{c:>15}" for c in cols) + "  wall s")
    for case in cases:
        t0 = time.monotonic()
        tot = dict.fromkeys(cols, 0)
        errors = []
        for seed in range(1, a.trials + 1):
            row = (trial_sitl(a.sitl, route, rm, case, seed, a.speedup) if a.sitl
                   else trial(route, rm, case, seed, a.speedup))
            if row["error"]:
                errors.append(row["error"])
            for c in cols:
                tot[c] += row.get(c, 0)
        name = "cut 3rd->landing" if case is None else f"{100 * case:.0f} % frame loss"
        print(f"{name:>16} " + " ".join(f"{tot[c]:>15}" for c in cols)
              + f"  {time.monotonic() - t0:.1f}")
        for e in errors:
            print(f"{'':>16} error: {e}")


if __name__ == "__main__":
    main()
