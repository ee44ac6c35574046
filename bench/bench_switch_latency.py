"""Countermeasure switch latency on the embedded vehicle (not a test): stage start -> output reported.

Flies ``--flights`` sorties of ``--roadmap`` (default missions/sparse10.json) against the
embedded ArduPilot vehicle (strict: no streams until asked; RELAY_STATUS asked at 20 Hz) at each
``--speedups`` value, side by side in one run, and prints p50 / p99 / max of

- ``gcs``: the scheduler's measured ``StageDecision.switch_latency``: from the first send of
  the stage's command (right after the ground station learns of the stage, MISSION_CURRENT) to
  the arrival of the first RELAY_STATUS showing the commanded state;
- ``end-to-end``: from the vehicle's own start of the stage's leg (its wall clock when it
  reached the previous waypoint, from the vehicle's event log) to that same report.

Target (issue 10): p99 <= 100 ms at speedup 1 on loopback.

    .venv/bin/python bench/bench_switch_latency.py [--speedups 1 10] [--flights 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class StageClock:
    """Observer: the wall time at which each stage was opened (decided)."""

    def __init__(self):
        self.opened: dict[tuple[int, int], float] = {}

    def on_stage(self, d) -> None:
        if not d.closed:
            self.opened.setdefault((d.path_index, d.stage), time.time())


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(math.ceil(q * len(xs))) - 1)]


def one_flight(roadmap: Path, seed: int, speedup: float) -> tuple[list[float], list[float], int]:
    from mission import fly

    clock = StageClock()
    r = fly(roadmap, seed=seed, speedup=speedup, observer=clock,
            vehicle_options=dict(boot_seconds=0.05, prearm_seconds=0.05))
    reached = sorted((ev["seq"], ev["wall_time"]) for ev in r.vehicle_log["event_log"]
                     if ev["kind"] == "REACHED" and ev["seq"] is not None)
    gcs, e2e, unconfirmed = [], [], 0
    for d in r.stages:
        if not d.confirmed:
            unconfirmed += 1
            continue
        if not math.isfinite(d.switch_latency):
            continue
        gcs.append(d.switch_latency)
        prev = [w for s, w in reached if s < d.seq]
        opened = clock.opened.get((d.path_index, d.stage))
        if prev and opened is not None:
            e2e.append(opened + d.switch_latency - prev[-1])
    return gcs, e2e, unconfirmed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roadmap", type=Path, default=ROOT / "missions" / "sparse10.json")
    ap.add_argument("--speedups", type=float, nargs="+", default=[1.0, 10.0])
    ap.add_argument("--flights", type=int, default=3)
    args = ap.parse_args()
    print(f"switch latency, {args.roadmap.name}, {args.flights} flight(s) per speed-up "
          "(ms: p50 / p99 / max)")
    for speedup in args.speedups:
        gcs, e2e, bad = [], [], 0
        for i in range(args.flights):
            g, e, u = one_flight(args.roadmap, 100 + i, speedup)
            gcs += g
            e2e += e
            bad += u
        ms = lambda xs: " / ".join(f"{1000 * f(xs):6.1f}" for f in  # noqa: E731
                                   (lambda x: pct(x, .5), lambda x: pct(x, .99), max))
        print(f"  speedup {speedup:4g}: {len(gcs)} stages confirmed, {bad} unconfirmed | gcs "
              f"{ms(gcs)} | end-to-end {ms(e2e)} | p99 end-to-end <= 100 ms: "
              f"{'yes' if pct(e2e, .99) <= 0.1 else 'NO'}")


if __name__ == "__main__":
    main()
