"""``secure-route fly`` / ``simulate`` and mission.flight.fly.fly against the embedded vehicle.

Checks (issue 4): a flight on the paper's network completes with every stage of the flown path
once, in order; the vehicle's own actuator record equals the scheduler's decisions; detections
stop defending on that edge; a link cut mid-flight is survived and the missed stages reported; the
same seeds give the same decisions and costs; Ctrl-C switches the countermeasure off and exits 130.
Reference numbers: W_NE of the simple network (86.648285585169, as in tests/test_cli_plan.py), the
stage cost matrix of missions/simple.json, numpy's generator read independently, and the
vehicle's own logs.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from pymavlink import mavutil

from mission.cli.app import main
from mission import fly
from mission.vehicle.sim import Vehicle
from planner.roadmap import load_roadmap
from planner.route import solve

try:
    from lossproxy import LossProxy
    from lowflight import low_roadmap, write_low
except ImportError:  # pragma: no cover
    from tests.lossproxy import LossProxy
    from tests.lowflight import low_roadmap, write_low

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[1]


def _ctrl_c_default() -> None:
    """In the child: Ctrl-C as a terminal's (a pytest started in the background inherits
    SIGINT ignored, and the child would fly on)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
SIMPLE = ROOT / "missions" / "simple.json"
W_NE = 86.648285585169
S = [[30.0, 30.0], [70.0, 10.0]]  # missions/simple.json: rows D, ND; columns A, NA
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
ACCEPTED = "MAV_RESULT_ACCEPTED"
CONTRACT = {"path", "stages", "cost", "expected_cost", "detections", "seconds"}
STAGE_KEYS = {"edge", "stage", "defend_probability", "defend", "attack", "detected", "cost"}


@pytest.fixture(scope="module")
def route():
    return solve(load_roadmap(SIMPLE))


def run_cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def stage_list(route, path):
    """(path_index, stage) of every stage of ``path``, from the roadmap's stage counts."""
    rm = route.roadmap
    out = []
    for p, (a, b) in enumerate(zip(path[:-1], path[1:])):
        out += [(p, k) for k in range(1, int(rm.stages[rm.edge_index(a, b)]) + 1)]
    return out


def independent_costs(result):
    """Stage costs from the record alone: S[D or ND][A or NA], 0 after the L = 1 detection."""
    out, stopped = [], set()
    for d in result.stages:
        if d.path_index in stopped:
            out.append(0.0)
            continue
        row = 0 if (d.defend or d.detected) else 1
        out.append(S[row][0 if d.attack else 1])
        if d.detected:
            stopped.add(d.path_index)
    return out


def check_flight(result, route):
    """The issue's checks on one completed embedded flight."""
    assert result.completed, result.message
    # every stage of the flown path once, in order
    assert [(d.path_index, d.stage) for d in result.stages] == stage_list(route, result.path)
    # the vehicle's own actuator record equals the scheduler's decisions (per stage leg)
    log = result.vehicle_log
    applied: dict[int, list] = {}
    for r in log["actuator_log"]:
        applied.setdefault(r["seq"], []).append(r["value"])
    for d in result.stages:
        if d.missed:
            continue
        assert d.ack == ACCEPTED
        assert applied.get(d.seq) == [1.0 if d.defend else 0.0] + ([0.0] if d.release else [])
    assert log["actuator_log"][-1]["value"] == 0.0  # off at the end
    # attacks and detections are what the vehicle reported
    ev = log["event_log"]
    assert {d.seq for d in result.stages if d.attack} == {e["seq"] for e in ev if e["kind"] == "ATTACK"}
    detected = {e["seq"] for e in ev if e["kind"] == "DETECTED"}
    assert {d.seq for d in result.stages if d.detected} == detected
    assert result.detections == len(detected)
    for d in result.stages:  # a detection is a defended stage (no stale countermeasure)
        assert not d.detected or d.defend
    # detections stop defending on that edge (L = 1)
    for d in result.stages:
        later = [x for x in result.stages if x.path_index == d.path_index and x.stage > d.stage]
        if d.detected:
            assert all(x.stopped and not x.defend and x.defend_probability == 0 for x in later)
    # costs: the S^k entries actually incurred
    want = independent_costs(result)
    assert [d.cost for d in result.stages] == want
    assert result.cost == pytest.approx(sum(want))
    assert sum(result.edge_costs) == pytest.approx(result.cost)
    assert result.expected_cost == pytest.approx(W_NE, rel=1e-9)


# ------------------------------------------------------------------------------------ flights
@pytest.mark.parametrize("seed,attack", [(3, None), (5, ("1", "T")), (4, ("S", "T"))])
def test_fly_embedded_simple_network(route, seed, attack):
    r = fly(SIMPLE, route=route, seed=seed, speedup=60, attack_edge=attack, vehicle_options=FAST)
    check_flight(r, route)
    assert r.attack_set is not None and r.attacker
    if attack is not None:
        assert [tuple(map(str, e)) for e in r.attack_set] == [attack]
        on_path = [d for d in r.stages if tuple(map(str, d.edge_nodes)) == attack]
        # "always": every stage until the detection is attacked
        for d in on_path:
            assert d.attack == (not d.stopped)
    d = r.to_dict()
    json.dumps(d)
    assert CONTRACT <= set(d) and all(STAGE_KEYS <= set(s) for s in d["stages"])
    assert d["path"] == list(r.path) and d["stages"][0]["edge"] == list(r.stages[0].edge_nodes)


def test_same_seeds_same_decisions_and_costs(route):
    a = fly(SIMPLE, route=route, seed=8, attacker_seed=2, speedup=60, vehicle_options=FAST)
    b = fly(SIMPLE, route=route, seed=8, attacker_seed=2, speedup=60, vehicle_options=FAST)
    key = lambda r: [(d.edge, d.stage, d.draw, d.defend, d.attack, d.detected, d.cost)
                     for d in r.stages]
    assert key(a) == key(b) and a.cost == b.cost and a.path == b.path
    assert a.attack_set == b.attack_set
    assert a.path == route.sample(8).nodes  # the same path as `plan --seed 8`
    # the draws are numpy's, one per stage in flight order from SeedSequence(seed).spawn(3)[1]
    ss = np.random.SeedSequence(8).spawn(3)
    assert [d.draw for d in a.stages] == list(np.random.default_rng(ss[1]).random(len(a.stages)))


def test_link_cut_mid_flight_missed_stages_reported(route):
    proxies = []

    def via(vehicle):
        proxies.append(LossProxy(vehicle.port))
        return proxies[0].url

    class CutAtStage2:
        def on_stage(self, d):
            if d.path_index == 0 and d.stage == 2 and not d.closed and not proxies[0].cut:
                proxies[0].cut = True
                threading.Timer(2.5, lambda: setattr(proxies[0], "cut", False)).start()

    low = low_roadmap(SIMPLE)   # at 10 m (tests/lowflight.py): the same stages, a shorter climb
    try:
        r = fly(low, route=solve(low), seed=1, speedup=10, via=via, observer=CutAtStage2(),
                silence=1.0, vehicle_options=FAST)
    finally:
        for p in proxies:
            p.close()
    assert proxies[0].stats["down"].cut > 0
    assert r.completed, r.message
    assert [(d.path_index, d.stage) for d in r.stages] == stage_list(route, r.path)
    kinds = [e.kind for e in r.events]
    assert "LINK_LOST" in kinds and kinds.index("LINK_LOST") < kinds.index("LINK_RESTORED")
    assert len(r.link_losses) == 1 and r.link_losses[0][1] - r.link_losses[0][0] > 1.5
    assert r.missed  # 2.5 s at x10 is 25 s of flight: several 5-6 s stages
    for d in r.stages:
        assert d.missed == ((d.path_index, d.stage) in r.missed)
        if d.missed:
            assert d.command is None and "link lost" in d.note
    assert r.to_dict()["missed"] == [{"path_index": p, "stage": k} for p, k in r.missed]
    # what was commanded got there: commanded stages' values appear in the vehicle's record
    applied = {(a["seq"], a["value"]) for a in r.vehicle_log["actuator_log"]}
    for d in r.stages:
        if d.ack == ACCEPTED:
            assert (d.seq, 1.0 if d.defend else 0.0) in applied


def test_baked_mission_record_from_the_mission(route):
    r = fly(SIMPLE, route=route, seed=4, bake=True, attack_edge=("S", "T"), speedup=60,
            vehicle_options=FAST)
    assert r.completed and r.baked
    log = r.vehicle_log["actuator_log"]
    assert log and all(a["source"] == "mission" for a in log)  # no live command at all
    rm = route.roadmap
    ys = {e: route.edge_game(e).defender_by_detections[:, 0, 0] for e in r.edges}
    u = np.random.default_rng(np.random.SeedSequence(4).spawn(3)[1]).random(len(r.stages))
    assert [d.defend for d in r.stages] == [bool(x < ys[d.edge][d.stage - 1])
                                            for x, d in zip(u, r.stages)]
    items = r.mission.items
    for d in r.stages:
        assert d.source == "baked" and d.command.startswith("mission item ")
        item = items[int(d.command.split()[-1])]
        assert item.command == 181 and item.param2 == (1.0 if d.defend else 0.0)
    assert [d.cost for d in r.stages] == independent_costs(r)
    assert rm.name == r.roadmap


def test_px4_mavsdk_rtl_and_servo_loiter(route):
    r = fly(SIMPLE, route=route, seed=2, autopilot="px4", backend="mavsdk", end="rtl", speedup=60,
            vehicle_options=FAST)
    assert r.completed and r.autopilot == "PX4" and r.upload["backend"] == "mavsdk"
    assert r.actuator == "actuator:1" and r.upload["verified"]
    assert all(d.command.startswith("DO_SET_ACTUATOR(param1=") for d in r.stages)
    assert {a["kind"] for a in r.vehicle_log["actuator_log"]} == {"actuator"}
    assert "LANDED" in [e["kind"] for e in r.vehicle_log["event_log"]]
    r2 = fly(SIMPLE, route=route, seed=2, end="loiter", actuator="servo:9:1900:1100", speedup=60,
             vehicle_options=FAST)
    assert r2.completed and "loiter" in r2.message
    vals = [(a["kind"], a["index"], a["value"]) for a in r2.vehicle_log["actuator_log"]]
    assert set(vals) <= {("servo", 9, 1900.0), ("servo", 9, 1100.0)}
    assert vals[0][2] == (1900.0 if r2.stages[0].defend else 1100.0)


def test_connect_to_a_running_vehicle_and_observer(route):
    rm = route.roadmap
    start = rm.start
    home = (float(rm.lat[start]), float(rm.lon[start]), float(rm.origin[2]))

    class Recorder:
        def __init__(self):
            self.calls = []

        def __getattr__(self, name):
            if not name.startswith("on_"):
                raise AttributeError(name)
            return lambda *a: self.calls.append((name, a))

    rec = Recorder()
    with Vehicle("udpin:127.0.0.1:0", speedup=60, home=home, **FAST) as v:
        r = fly(SIMPLE, route=route, seed=6, connect=v.connect_url, observer=rec, timeout=30)
    assert r.completed and r.attack_set is None and r.vehicle_log is None
    assert r.connect == v.connect_url and not any(d.attack for d in r.stages)
    names = [c[0] for c in rec.calls]
    assert names.count("on_plan") == 1 and names[-1] == "on_finish"
    assert names.count("on_stage") == 2 * len(r.stages)  # decided, then closed
    closed = [c[1][0] for c in rec.calls if c[0] == "on_stage" and c[1][0].closed]
    # as closed; the vehicle-time judgement (confirmed, state_fraction, ...) is the result's
    key = lambda d: (d.seq, d.defend, d.command, d.ack, d.attack, d.detected)  # noqa: E731
    assert [key(d) for d in closed] == [key(d) for d in r.stages]
    pos = [c[1] for c in rec.calls if c[0] == "on_position"]
    assert len(pos) == len(r.positions) > 20 and r.positions.shape[1] == 4
    assert np.allclose(np.asarray(pos), r.positions)
    assert all(b >= a for a, b in zip(r.positions[:-1, 0], r.positions[1:, 0]))
    assert [c[1][0] for c in rec.calls if c[0] == "on_event"] == list(r.events)
    assert [c[1][0] for c in rec.calls if c[0] == "on_finish"] == [r]
    # positions stay near the flown legs' altitude band (takeoff to the roadmap's 50 m)
    assert r.positions[:, 3].max() == pytest.approx(50.0, abs=0.5)


# ------------------------------------------------------------------------------------ CLI
def tlog_messages(path):
    m = mavutil.mavlink_connection(str(path))
    out = []
    while (x := m.recv_match()) is not None:
        out.append(x)
    return out


def test_cli_fly_json_and_tlog(tmp_path):
    tlog = tmp_path / "f.tlog"
    r = run_cli("fly", SIMPLE, "--json", "--seed", 3, "--speedup", 60, "--tlog", tlog)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert CONTRACT <= set(out) and out["completed"] and out["seed"] == 3
    assert out["expected_cost"] == pytest.approx(W_NE, rel=1e-9)
    assert all(STAGE_KEYS <= set(s) for s in out["stages"])
    assert out["cost"] == pytest.approx(sum(s["cost"] for s in out["stages"]))
    msgs = tlog_messages(tlog)
    ours = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 181]
    sent = sum(1 + (s["release"] is not None) for s in out["stages"])
    assert len(ours) in (sent, sent + 1)  # + the end action's off when the last stage defended
    assert sum(m.get_type() == "COMMAND_ACK" and m.command == 181 and m.result == 0
               for m in msgs) == len(ours)
    assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "MISSION_ITEM_INT", "MISSION_CURRENT",
                                            "GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED"}


def test_cli_fly_ctrl_c_switches_off_and_exits_130(tmp_path):
    tlog = tmp_path / "i.tlog"
    low = write_low(SIMPLE, tmp_path)  # at 10 m (tests/lowflight.py): a 0.15 s climb at x20
    p = subprocess.Popen([sys.executable, "-m", "mission.cli", "fly", str(low), "--seed", "3",
                          "--speedup", "20", "--tlog", str(tlog)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=_ctrl_c_default)
    try:
        deadline = time.monotonic() + 30
        for line in p.stdout:  # wait until the first stage is over
            if line.lstrip().startswith("stage ") or time.monotonic() > deadline:
                break
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "interrupted" in lines[0] and f"countermeasure off ({ACCEPTED})" in lines[0]
    msgs = tlog_messages(tlog)
    relay = [i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG" and m.command == 181]
    assert relay and msgs[relay[-1]].param2 == 0.0
    assert any(m.get_type() == "COMMAND_ACK" and m.command == 181 and m.result == 0
               for m in msgs[relay[-1]:])


def test_cli_simulate_json_and_text(capsys):
    assert main(["simulate", str(SIMPLE), "--runs", "20000", "--seed", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"runs", "mean_cost", "stderr", "expected_cost", "edges"} <= set(out)
    assert out["runs"] == 20000 and out["expected_cost"] == pytest.approx(W_NE, rel=1e-9)
    assert abs(out["mean_cost"] - W_NE) < 4 * out["stderr"]
    for e in out["edges"]:
        assert {"from", "to", "attacked_runs", "mean_attacked_cost", "attacked_cost"} <= set(e)
        if e["attacked_runs"] > 100:
            assert abs(e["mean_attacked_cost"] - e["attacked_cost"]) < 4 * e["stderr"]
    assert main(["simulate", str(SIMPLE), "--runs", "4000", "--attack-edge", "1,T"]) == 0
    text = capsys.readouterr().out
    assert "95% CI" in text and f"{W_NE:.6g}" in text and "fixed 1-T always" in text
    row = [ln for ln in text.splitlines() if ln.strip().startswith("1-T")]
    assert row and "73.9216" in row[0]  # w_e of 1-T (tests/test_cli_plan.py)
    assert main(["simulate", str(SIMPLE), "--runs", "3000", "--accounting", "field", "--json",
                 "--attack-policy", "never"]) == 0
    assert json.loads(capsys.readouterr().out)["accounting"] == "field"


@pytest.mark.parametrize("args,needle", [
    (["fly", str(SIMPLE), "--connect", "udpin:127.0.0.1:1", "--speedup", "3"], "--speedup"),
    (["fly", str(SIMPLE), "--actuator", "laser:1"], "--actuator"),
    (["fly", str(SIMPLE), "--attack-edge", "S,Q"], "unknown node 'Q'"),
    (["simulate", str(SIMPLE), "--runs", "0"], "--runs"),
])
def test_cli_bad_input_exit_2(capsys, args, needle):
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert needle in err and len([x for x in err.splitlines() if "error" in x]) == 1


def test_fly_rrd_written(tmp_path, route):
    rrd = tmp_path / "f.rrd"
    r = fly(SIMPLE, route=route, seed=3, speedup=80, rrd=rrd, vehicle_options=FAST)
    assert r.completed and rrd.stat().st_size > 1000
    assert math.isfinite(r.expected_field_cost) and r.expected_field_cost > 0
