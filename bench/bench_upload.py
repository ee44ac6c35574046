"""Mission upload benchmark (not a test): our pymavlink uploader vs MAVSDK's, and a lossy link.

1. 1000-item upload on loopback to mavsdk's autopilot-side MissionRawServer (an independent
   vehicle), ``--repeat`` times each, our ``mission.link.mission_transfer.upload`` and MAVSDK's
   ``MissionRaw.upload_mission`` (``mission.link.mission_transfer_mavsdk``) in the same run, no verify; prints
   median/min seconds, ms per item and the ratio ours / mavsdk.
2. ``--loss-items`` items through tests/lossproxy.py's LossProxy at ``--loss`` drop each
   direction (+5 % duplicates, 5 % reordered) to the spec-following ScriptedVehicle, verify on,
   with loopback-tuned timings (0.2 s / 0.02 s; vehicle re-request 0.02 s) and, with
   ``--default-timeouts``, the protocol's defaults (1.5 s / 0.25 s; vehicle 0.25 s; slow: minutes).
   Prints seconds, retries, repeats. (MissionRawServer is not used there: it appends duplicated
   MISSION_ITEM_INTs to its mission.)
3. ``--frame-loss 0,0.1,0.2,0.3``: missions/simple.json's 9-item mission, ``--frame-trials``
   uploads (verify on) per rate to the embedded ArduPilot vehicle (``--speedup``: its 1 s
   re-request / 8 s cancel run on its clock) on tcpin behind tests/frameproxy.py's TCP proxy
   dropping whole frames both ways, with the default timers (1.5 s / 0.25 s / 5 retries, 2
   restarts) and, with ``--tuned``, loopback-tuned ones (0.1 s / 0.03 s). Prints successes,
   wall seconds per upload (median / mean / max), retries, restarts, frames dropped; each stored
   mission is checked in the vehicle's own state.

    .venv/bin/python bench/bench_upload.py [--items 1000] [--repeat 7] [--loss 0.2] [--loss-items 1000]
        [--default-timeouts] [--frame-loss 0,0.1,0.2,0.3 --frame-trials 10 --speedup 1 [--tuned]
        [--skip-loopback]]
"""

from __future__ import annotations

import argparse
import queue
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import mission.link.mission_transfer_mavsdk as tm  # noqa: E402
from mission.link.items import MissionItem  # noqa: E402
from mission.link.connection import open_link  # noqa: E402
from mission.link.mission_transfer import upload  # noqa: E402

from lossproxy import LossProxy, ScriptedVehicle, free_udp_port  # noqa: E402
from frameproxy import TcpFrameProxy  # noqa: E402


def items(n: int) -> list[MissionItem]:
    return [MissionItem(i, 6, 16, int(i == 0), 1, 0.0, 0.0, 0.0, float("nan"), 473977419 + 37 * i,
                        85455938 - 53 * i, 30.0 + (i % 10)) for i in range(n)]


def server():
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    srv = MissionRawServer(sdk.server_component())
    got: queue.Queue = queue.Queue()
    srv.subscribe_incoming_mission(lambda r, plan, ud=None: got.put((r, len(plan.mission_items))))
    return port, sdk, srv, got


def bench_loopback(n: int, repeat: int) -> None:
    tm.quiet_mavsdk()
    p1, sdk1, srv1, got1 = server()
    p2, sdk2, srv2, got2 = server()
    link = open_link(f"udpout:127.0.0.1:{p1}")
    ml = tm.open_mavsdk(f"udpout:127.0.0.1:{p2}")
    its = items(n)
    ours, theirs = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        upload(link, its, verify=False, progress=False)
        ours.append(time.perf_counter() - t0)
        assert got1.get(timeout=2)[1] == n
        t0 = time.perf_counter()
        tm.upload(ml, its, verify=False)
        theirs.append(time.perf_counter() - t0)
        assert got2.get(timeout=2)[1] == n
    link.close()
    ml.close()
    for s in (srv1, srv2):
        s.destroy()
    for s in (sdk1, sdk2):
        s.destroy()
    mo, mt = statistics.median(ours), statistics.median(theirs)
    print(f"loopback upload of {n} items to mavsdk MissionRawServer, {repeat} runs each:")
    print(f"  ours (pymavlink): median {mo:.4f} s  min {min(ours):.4f} s  ({mo / n * 1e3:.3f} ms/item)")
    print(f"  mavsdk          : median {mt:.4f} s  min {min(theirs):.4f} s  ({mt / n * 1e3:.3f} ms/item)")
    print(f"  ratio ours/mavsdk (median): {mo / mt:.2f}")


def bench_loss(n: int, loss: float, *, tuned: bool, seed: int = 1) -> None:
    vt = 0.02 if tuned else 0.25
    with ScriptedVehicle(item_timeout=vt, item_retries=100) as veh, \
            LossProxy(veh.port, drop=loss, dup=0.05, reorder=0.05, seed=seed) as proxy:
        link = open_link(proxy.url, heartbeat_timeout=10)
        kw = {"timeout": 0.2, "item_timeout": 0.02, "retries": 10} if tuned else {"retries": 10}
        t0 = time.perf_counter()
        try:
            res = upload(link, items(n), progress=False, **kw)
            dt = time.perf_counter() - t0
            print(f"  {n} items, {'loopback-tuned timeouts (0.2/0.02 s)' if tuned else 'default timeouts (1.5/0.25 s)'}: "
                  f"{dt:.2f} s incl. verify, verified={res.verified}, retries={res.retries}, repeats={res.repeats}, "
                  f"dropped up/down {proxy.stats['up'].dropped}/{proxy.stats['down'].dropped}")
        finally:
            link.close()


def bench_frame_loss(rates: list[float], trials: int, speedup: float, *, tuned: bool, seed: int = 1) -> None:
    from mission.link.items import build_mission
    from mission.link.mission_compare import compare_items
    from mission.vehicle.sim import Vehicle
    from planner.errors import TransferError
    from planner.roadmap import load_roadmap

    rm = load_roadmap(ROOT / "missions" / "simple.json")
    mission = build_mission(rm, [rm.node_index("S"), rm.node_index("T")])
    kw = {"timeout": 0.1, "item_timeout": 0.03} if tuned else {}
    label = "loopback-tuned timers 0.1/0.03 s" if tuned else "default timers 1.5/0.25 s, 5 retries, 2 restarts"
    print(f"{len(mission.items)}-item upload + verify, embedded ArduPilot vehicle x{speedup:g} behind a TCP "
          f"frame proxy, {label}:")
    for rate in rates:
        with Vehicle("tcpin:127.0.0.1:0", speedup=speedup, boot_seconds=0.05, prearm_seconds=0.05) as v, \
                TcpFrameProxy(v.port, drop=rate, seed=seed) as proxy:
            link = open_link(proxy.url, heartbeat_timeout=10)
            secs, retries, restarts, failures = [], 0, 0, []
            try:
                for _ in range(trials):
                    t0 = time.perf_counter()
                    try:
                        res = upload(link, mission, progress=False, **kw)
                        stored = [MissionItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1,
                                              i.param2, i.param3, i.param4, i.x, i.y, i.z) for i in v.mission()]
                        if compare_items(mission.items, stored, autopilot=3):
                            failures.append("stored mission differs")
                        retries, restarts = retries + res.retries, restarts + res.restarts
                    except TransferError as exc:
                        failures.append(str(exc))
                    secs.append(time.perf_counter() - t0)
            finally:
                link.close()
            up, down = proxy.stats["up"], proxy.stats["down"]
            print(f"  {rate:4.0%}: {trials - len(failures)}/{trials} ok, s/upload median "
                  f"{statistics.median(secs):.2f} mean {statistics.mean(secs):.2f} max {max(secs):.2f}; "
                  f"retries {retries}, restarts {restarts}; frames dropped up {up.dropped}/{up.received}, "
                  f"down {down.dropped}/{down.received}")
            for f in failures:
                print(f"      failed: {f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--items", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--loss", type=float, default=0.2)
    ap.add_argument("--loss-items", type=int, default=1000)
    ap.add_argument("--default-timeouts", action="store_true",
                    help="also run the lossy upload with the protocol's default timeouts (minutes)")
    ap.add_argument("--frame-loss", default="", help="comma-separated frame loss rates for part 3, e.g. 0,0.1,0.2,0.3")
    ap.add_argument("--frame-trials", type=int, default=10)
    ap.add_argument("--speedup", type=float, default=1.0, help="the embedded vehicle's clock in part 3")
    ap.add_argument("--tuned", action="store_true", help="part 3 with loopback-tuned timers instead of the defaults")
    ap.add_argument("--skip-loopback", action="store_true", help="run part 3 only")
    args = ap.parse_args(argv)
    if not args.skip_loopback:
        bench_loopback(args.items, args.repeat)
        print(f"upload through LossProxy at {args.loss:.0%} loss each direction (ScriptedVehicle):")
        bench_loss(args.loss_items, args.loss, tuned=True)
        if args.default_timeouts:
            bench_loss(args.loss_items, args.loss, tuned=False)
    if args.frame_loss:
        rates = [float(x) for x in args.frame_loss.split(",") if x.strip()]
        bench_frame_loss(rates, args.frame_trials, args.speedup, tuned=args.tuned)
    return 0


if __name__ == "__main__":
    sys.exit(main())
