"""The live countermeasure scheduler (mission/scheduler*.py), the defender's stage plan
(mission/stage_plan.py) and the in-flight attacker (mission/flight_attack.py).

Reference values come from the planner's edge-game solution (V_0, y_k*, z_k* of
``planner.edge_game``), from the stage cost matrices themselves, from numpy's generator read
independently, or from plain geometry; never from the scheduler. The state machine is driven with
hand-made MAVLink messages through a fake link (no timing), and end to end against the embedded
vehicle over loopback MAVLink.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections import deque
from types import SimpleNamespace

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mission.link.streams import flight_streams, request_streams
from mission.flight.attacker import equilibrium_attacker, fixed_attacker
from mission.link.command import arm, mission_start, set_mode, takeoff
from mission.flight.live_attacker import FlightAttacker
from mission.link.items import Actuator, build_mission
from mission.link.connection import mavlink, open_link
from mission.flight.scheduler import Scheduler
from mission.flight.stage_plan import (bake_decisions, decide, draw_uniforms, expected_field_cost,
                                flown_costs, stage_keys)
from mission.link.mission_transfer import upload
from mission.vehicle.sim import Vehicle
from planner.edge_game import solve_edge_game
from planner.roadmap import load_roadmap
from planner.route import solve

pytestmark = pytest.mark.timeout(60)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIMPLE = os.path.join(ROOT, "missions", "simple.json")
TWO = os.path.join(ROOT, "missions", "two-detections.json")
S_SIMPLE = np.array([[30.0, 30.0], [70.0, 10.0]])
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
ACCEPTED = "MAV_RESULT_ACCEPTED"
M = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


@pytest.fixture(scope="module")
def simple():
    return solve(load_roadmap(SIMPLE))


@pytest.fixture(scope="module")
def two():
    return solve(load_roadmap(TWO))


def path_nodes(route, *ids):
    return [route.roadmap.node_index(n) for n in ids]


# ------------------------------------------------------------------------------ fake link
class FakeSub:
    def __init__(self, link, types, predicate, callback):
        self.link, self.types, self.predicate, self.callback = link, types, predicate, callback
        self.q = deque()

    def offer(self, msg):
        if (self.types is None or msg.get_type() in self.types) and \
                (self.predicate is None or self.predicate(msg)):
            self.callback(msg) if self.callback else self.q.append(msg)

    def get(self, timeout=None):
        return self.q.popleft() if self.q else None

    def close(self):
        if self in self.link.subs:
            self.link.subs.remove(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FakeLink:
    """Just enough of mission.link.connection.Link: subscriptions, send; ACKs every COMMAND_LONG with
    ``result`` (None: never), and ``on_send`` runs after each send."""

    def __init__(self, result=0, on_send=None):
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.target_system, self.target_component = 1, 1
        self.closed, self.url = False, "fake"
        self.subs, self.sent = [], []
        self.result, self.on_send = result, on_send

    def subscribe(self, types=None, predicate=None, *, callback=None, from_target=True):
        if isinstance(types, str):
            types = {types}
        sub = FakeSub(self, None if types is None else set(types), predicate, callback)
        self.subs.append(sub)
        return sub

    def deliver(self, msg):
        for sub in list(self.subs):
            sub.offer(msg)

    def send(self, msg):
        self.sent.append(msg)
        if self.on_send is not None:
            self.on_send(msg)
        if msg.get_type() == "COMMAND_LONG" and self.result is not None:
            self.deliver(M.command_ack_encode(msg.command, self.result, 0, 0, 255, 190))

    def commands(self, cmd=None):
        return [m for m in self.sent if m.get_type() == "COMMAND_LONG"
                and (cmd is None or m.command == cmd)]


def mc(seq, state=3):
    return M.mission_current_encode(seq, 0, state, 1)


def reached(seq):
    return M.mission_item_reached_encode(seq)


def text(s):
    return M.statustext_encode(4, s.encode())


def named(name, value):
    return M.named_value_int_encode(0, name.encode(), value)


def hb(armed):
    return M.heartbeat_encode(2, 3, (128 if armed else 0) | 1, 3, 4 if armed else 3)


def feed_all(sched, link, msgs):
    for m in msgs:
        link.deliver(m)  # the callback subscription sees it (last-rx, latest MISSION_CURRENT)
        sched.feed(m)


def make(route, nodes, link=None, **kw):
    mission = build_mission(route.roadmap, nodes)
    link = link or FakeLink()
    return Scheduler(link, route, mission, **kw), mission, link


def relay_values(link):
    return [m.param2 for m in link.commands(181)]


# ------------------------------------------------------------------------------ stage plan
@settings(max_examples=60, deadline=None)
@given(st.floats(1.05, 4.0), st.floats(0.0, 0.95), st.integers(1, 6), st.integers(1, 3),
       st.floats(0.0, 1.0, exclude_max=True), st.data())
def test_decide_is_inverse_cdf_of_the_equilibrium_policy(r1, r2, K, L, u, data):
    game = solve_edge_game([[1.0, 1.0], [r1, r2]], K, detections=L)
    k = data.draw(st.integers(1, K))
    l = data.draw(st.integers(0, L - 1))
    y, _ = game.policy(k, l)  # planner's y_k*(l)
    d = decide(game, k, l, u)
    assert d.defend == (u < y[0])
    assert d.defend_probability == pytest.approx(y[0], abs=1e-12)
    assert d.action == (0 if d.defend else 1)
    stopped = decide(game, k, l, u, stopped=True)
    assert not stopped.defend and stopped.defend_probability == 0.0


def test_draw_uniforms_one_per_stage_in_flight_order(simple):
    rm = simple.roadmap
    edges = [rm.edge_index("S", 1), rm.edge_index(1, "T")]
    u = draw_uniforms(rm, edges, 42)
    assert list(u) == [(0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3)] == stage_keys(rm, edges)
    assert list(u.values()) == list(np.random.default_rng(42).random(6))  # independent read
    assert draw_uniforms(rm, edges, 42) == u and draw_uniforms(rm, edges, 43) != u


def test_bake_decisions_use_the_zero_detection_policy(simple):
    rm = simple.roadmap
    edges = [rm.edge_index("S", "T")]
    u = draw_uniforms(rm, edges, 7)
    y = simple.edge_game(edges[0]).defender_by_detections[:, 0, 0]
    assert bake_decisions(simple, edges, u) == [[u[(0, k)] < y[k - 1] for k in range(1, 7)]]


def test_flown_costs_cells_and_stopping_state():
    rm = load_roadmap(SIMPLE)
    zero, mob = solve(rm), solve(rm, stop="mobility")
    st_ = [rm.edge_index("S", "T")]
    # stage: (D, NA) 30, (ND, A) 70, (ND, NA) 10, (D, A) detection 30, then stopped
    outs = [(0, 1, True, False, False), (0, 2, False, True, False), (0, 3, False, False, False),
            (0, 4, True, True, True), (0, 5, True, True, False), (0, 6, False, False, False)]
    assert flown_costs(zero, st_, outs) == [(30.0, False), (70.0, False), (10.0, False),
                                            (30.0, False), (0.0, True), (0.0, True)]
    assert [c for c, _ in flown_costs(mob, st_, outs)] == [30, 70, 10, 30, 10, 10]  # S[ND, NA]
    # a detection implies the countermeasure was on (stale on from the previous stage)
    assert flown_costs(zero, st_, [(0, 1, False, True, True)]) == [(30.0, False)]


def test_flown_costs_two_detections(two):
    rm = two.roadmap
    e = rm.edge_index("w2", "field")  # 8 stages, L = 2
    outs = [(0, 1, True, True, True), (0, 2, False, True, False), (0, 3, True, True, True),
            (0, 4, True, True, False), (0, 5, False, False, False)]
    assert [c for c, _ in flown_costs(two, [e], outs)] == [30, 70, 30, 0, 0]


def _play(game, K, L, S, defender, attacker):
    """Exact expected cost by enumerating every action sequence; ``defender(k, l)`` and
    ``attacker(k, l)`` give P(defend) / P(attack). The cost of each sequence is charged by
    flown_costs (the scheduler's accounting)."""
    route = SimpleNamespace(roadmap=SimpleNamespace(stage_costs=(S,), cost_index=[0], stages=[K]),
                            edge_game=lambda e: game)
    total = 0.0
    for acts in itertools.product(itertools.product((True, False), repeat=2), repeat=K):
        p, l, outs = 1.0, 0, []
        for k, (d, a) in enumerate(acts, start=1):
            if l >= L:  # stopped: nobody acts
                if d or a:
                    p = 0.0
                    break
                outs.append((0, k, False, False, False))
                continue
            pd, pa = defender(k, l), attacker(k, l)
            p *= (pd if d else 1 - pd) * (pa if a else 1 - pa)
            outs.append((0, k, d, a, d and a))
            l += d and a
        if p > 0:
            total += p * sum(c for c, _ in flown_costs(route, [0], outs))
    return total


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 100.0), min_size=4, max_size=4), st.integers(1, 4),
       st.integers(1, 2), st.sampled_from(["zero", "mobility"]))
def test_flown_accounting_is_the_edge_game_no_profitable_deviation(entries, K, L, stop):
    S = np.asarray(entries).reshape(2, 2)
    game = solve_edge_game(S, K, detections=L, stop=stop)
    V0 = game.value
    tol = 1e-9 * max(1.0, abs(V0))
    Y = game.defender_by_detections
    Z = game.attacker_by_detections
    y = lambda k, l: Y[k - 1, l, 0]
    z = lambda k, l: Z[k - 1, l, 0]
    assert _play(game, K, L, S, y, z) == pytest.approx(V0, rel=1e-9, abs=1e-9)
    plans = list(itertools.product((0.0, 1.0), repeat=K * L))
    for plan in plans:  # every deterministic attacker plan a(k, l) against y*: at most V_0
        a = lambda k, l, plan=plan: plan[(k - 1) * L + l]
        assert _play(game, K, L, S, y, a) <= V0 + tol
    for plan in plans:  # every deterministic defender plan against z*: at least V_0
        d = lambda k, l, plan=plan: plan[(k - 1) * L + l]
        assert _play(game, K, L, S, d, z) >= V0 - tol


def test_expected_field_cost_matches_enumeration(simple):
    rm = simple.roadmap
    edges = [rm.edge_index("S", 1), rm.edge_index(1, "T")]
    marg = np.zeros(rm.n_edges)
    marg[edges[0]] = 0.25
    game = simple.edge_game(edges[0])
    Y, Z = game.defender_by_detections, game.attacker_by_detections
    hit = _play(game, 3, 1, S_SIMPLE, lambda k, l: Y[k - 1, l, 0], lambda k, l: Z[k - 1, l, 0])
    free = sum(Y[k, 0, 0] * 30 + (1 - Y[k, 0, 0]) * 10 for k in range(3))  # y_k*(0), column NA
    want = 0.25 * hit + 0.75 * free + free  # second edge never attacked
    assert expected_field_cost(simple, edges, marg) == pytest.approx(want, rel=1e-12)
    assert hit == pytest.approx(simple.costs.attacked[edges[0]], rel=1e-9)  # = w_e


# ------------------------------------------------------------------------------ attacker hook
def fake_vehicle():
    return SimpleNamespace(autopilot=SimpleNamespace(event_log=[]))


def test_flight_attacker_plays_its_draws_and_stops_after_detection(simple):
    rm = simple.roadmap
    mission = build_mission(rm, path_nodes(simple, "S", 1, "T"))
    att = fixed_attacker(simple, ("S", 1), "equilibrium", seed=5)
    fa = FlightAttacker(simple, mission, att)
    veh = fake_vehicle()
    fa.bind(veh)
    rng = np.random.default_rng(5)  # independent replay of the attacker's generator
    assert rng.choice(1, p=[1.0]) == 0
    u = rng.random(6)
    z = simple.edge_game(rm.edge_index("S", 1)).attacker_by_detections[:, 0, 0]
    seqs = [mission.start_seq_of_stage[(0, k)] for k in (1, 2, 3)]
    assert fa.attack_set == (rm.edge_index("S", 1),)
    assert fa(0, 0.0) is False and fa(1, 0.0) is False  # home / takeoff legs
    got = [fa(s, 1.0) for s in seqs]
    assert got == [bool(u[k] < z[k]) for k in range(3)]
    for k in (1, 2, 3):  # the unattacked edge 1-T: never
        assert fa(mission.start_seq_of_stage[(1, k)], 2.0) is False
    # a detection on S-1 (L = 1) disables the attack for the rest of that edge
    always = FlightAttacker(simple, mission, fixed_attacker(simple, ("S", 1), "always", seed=1))
    always.bind(veh)
    assert always(seqs[0], 0.0) is True
    veh.autopilot.event_log.append(SimpleNamespace(kind="DETECTED", seq=seqs[0]))
    assert [always(s, 0.0) for s in seqs[1:]] == [False, False]
    assert [d.detections for d in always.history()] == [0, 1, 1]
    never = FlightAttacker(simple, mission, fixed_attacker(simple, ("S", 1), "never", seed=1))
    assert [never(s, 0.0) for s in seqs] == [False] * 3


def test_flight_attacker_draws_sets_from_the_equilibrium(simple):
    rm = simple.roadmap
    mission = build_mission(rm, path_nodes(simple, "S", "T"))
    st_ = rm.edge_index("S", "T")
    hits = sum(st_ in FlightAttacker(simple, mission, equilibrium_attacker(simple, seed=s)).attack_set
               for s in range(2000))
    p = dict((a[0], q) for a, q in zip(simple.meta.attacks, simple.meta.attack_probabilities))[st_]
    assert abs(hits / 2000 - p) < 4 * math.sqrt(p * (1 - p) / 2000)
    a1 = FlightAttacker(simple, mission, equilibrium_attacker(simple, seed=11))
    a2 = FlightAttacker(simple, mission, equilibrium_attacker(simple, seed=11))
    seqs = sorted(mission.stage_of_seq)
    assert a1.attack_set == a2.attack_set and [a1(s, 0) for s in seqs] == [a2(s, 0) for s in seqs]


# ------------------------------------------------------------------------------ state machine
def test_stage_decisions_commands_and_end(simple):
    rm = simple.roadmap
    u = {(0, k): x for k, x in zip(range(1, 7), [0.1, 0.9, 0.2, 0.95, 0.5, 0.99])}
    sched, mission, link = make(simple, path_nodes(simple, "S", "T"), uniforms=u)
    y = simple.edge_game(rm.edge_index("S", "T")).defender_by_detections[:, 0, 0]
    msgs = [hb(True), mc(1)]
    for k in range(1, 7):
        seq = mission.start_seq_of_stage[(0, k)]
        msgs += [mc(seq), reached(seq)]
    last = len(mission) - 1
    feed_all(sched, link, msgs + [mc(last), reached(last)])
    out = sched.outcome()
    want = [u[(0, k)] < y[k - 1] for k in range(1, 7)]
    assert [d.stage for d in out.stages] == [1, 2, 3, 4, 5, 6]
    assert [d.defend for d in out.stages] == want
    assert [d.defend_probability for d in out.stages] == pytest.approx(list(y))
    assert all(d.ack == ACCEPTED and d.attempts == 1 and d.closed and d.source == "live"
               for d in out.stages)
    assert [d.cost for d in out.stages] == [30.0 if w else 10.0 for w in want]  # nothing attacked
    assert relay_values(link) == [1.0 if w else 0.0 for w in want] + [0.0]  # + end action off
    assert out.completed and sched.done and out.missed == ()
    assert any(e.kind == "END_OFF" for e in out.events)


def test_reports_before_mission_current_and_stop_after_detection(simple):
    u = {(0, k): 0.0 for k in (1, 2, 3)} | {(1, k): 0.0 for k in (1, 2, 3)}  # always defend
    sched, mission, link = make(simple, path_nodes(simple, "S", 1, "T"), uniforms=u)
    s = [mission.start_seq_of_stage[(p, k)] for p in (0, 1) for k in (1, 2, 3)]
    # the vehicle reports ATTACK/DETECTED as the leg starts, before MISSION_CURRENT
    feed_all(sched, link, [hb(True), mc(s[0]), reached(s[0]), text(f"ATTACK seq={s[1]}"),
                           named("ATTACK", s[1]), text(f"DETECTED seq={s[1]}"), named("DETECT", s[1]),
                           mc(s[1])])
    d = sched.decisions[1]
    assert d.defend and d.attack and d.detected and d.detections == 0  # l counted after deciding
    assert d.release is not None and d.release_ack == ACCEPTED  # off right after the stop
    assert relay_values(link) == [1.0, 1.0, 0.0]
    feed_all(sched, link, [reached(s[1]), mc(s[2]), reached(s[2]), mc(s[3])])
    rest = sched.decisions[2]
    assert rest.stopped and not rest.defend and rest.defend_probability == 0.0
    assert sched.decisions[3].defend and not sched.decisions[3].stopped  # next edge: fresh game
    out = sched.outcome()
    assert [x.cost for x in out.stages] == [30.0, 30.0, 0.0, 30.0]  # (D,NA), (D,A), stopped, (D,NA)
    assert out.detections == 1
    assert sum(e.kind == "ATTACK" for e in out.events) == 1  # STATUSTEXT + NAMED_VALUE_INT once
    assert [e.kind for e in out.events].count("STOP") == 1


def test_two_detections_use_the_count_then_stop(two):
    rm = two.roadmap
    nodes = path_nodes(two, "home", "w2", "field")
    e = rm.edge_index("w2", "field")
    u = {key: 0.0 for key in stage_keys(rm, [rm.edge_index("home", "w2"), e])}
    sched, mission, link = make(two, nodes, uniforms=u)
    seqs = [mission.start_seq_of_stage[(1, k)] for k in range(1, 9)]
    msgs = [hb(True)]
    for k, seq in enumerate(seqs, start=1):
        msgs += [text(f"ATTACK seq={seq}")] + ([text(f"DETECTED seq={seq}")] if k <= 2 else [])
        msgs += [mc(seq), reached(seq)]
    feed_all(sched, link, msgs)
    game = two.edge_game(e)
    got = [sched.decisions[sched.index_of[s]] for s in seqs]
    assert [d.detections for d in got] == [0, 1, 2, 2, 2, 2, 2, 2]
    assert got[0].defend_probability == pytest.approx(game.policy(1, 0)[0][0])
    assert got[1].defend_probability == pytest.approx(game.policy(2, 1)[0][0])  # y_2*(l = 1)
    assert all(d.stopped and not d.defend for d in got[2:])
    assert got[1].release is not None and got[0].release is None  # off only at the L-th


def test_missed_stages_link_loss_and_late_stage(simple):
    u = {(0, k): 0.0 for k in range(1, 7)}
    sched, mission, link = make(simple, path_nodes(simple, "S", "T"), uniforms=u, silence=0.2)
    s = [mission.start_seq_of_stage[(0, k)] for k in range(1, 7)]
    feed_all(sched, link, [hb(True), mc(s[0]), mc(s[2])])  # MISSION_CURRENT for s[1] lost
    assert sched.decisions[1].missed and "MISSION_CURRENT not received" in sched.decisions[1].note
    assert sched.decisions[1].command is None
    sched._wall_rx = sched._attach_wall = time.time() - 1.0  # silence: the last arrival 1 s ago
    sched.poll()
    assert sched.lost_at is not None and sched.events[-1].kind == "LINK_LOST"
    n_sent = len(link.sent)
    feed_all(sched, link, [mc(s[5])])  # telemetry back: stages 4, 5 flown unseen
    kinds = [e.kind for e in sched.events]
    assert "LINK_RESTORED" in kinds and sched.lost_at is None
    req = [m for m in link.sent[n_sent:] if m.get_type() == "COMMAND_LONG" and m.command == 512]
    assert req and req[0].param1 == 42  # asks for MISSION_CURRENT at once
    assert [sched.decisions[i].source for i in range(6)] == ["live", "missed", "live", "missed",
                                                             "missed", "late"]
    assert "link lost" in sched.decisions[3].note
    out = sched.outcome()
    assert out.missed == ((0, 2), (0, 4), (0, 5))
    assert len(out.link_losses) == 1 and out.link_losses[0][1] >= out.link_losses[0][0]
    assert [d.stage for d in out.stages] == [1, 2, 3, 4, 5, 6]


def test_no_ack_retries_then_timeout_and_superseded(simple):
    link = FakeLink(result=None)
    sched, mission, _ = make(simple, path_nodes(simple, "S", "T"), link=link,
                             uniforms={(0, k): 0.0 for k in range(1, 7)}, command_timeout=0.01,
                             command_retries=2)
    s1 = mission.start_seq_of_stage[(0, 1)]
    feed_all(sched, link, [mc(s1)])
    d = sched.decisions[0]
    assert d.ack == "TIMEOUT" and d.attempts == 3
    assert [m.confirmation for m in link.commands(181)] == [0, 1, 2]  # command protocol
    assert sched.events[-1].kind == "COMMAND_FAILED"
    # the vehicle moves on while we wait: no re-send into the next stage
    s2 = mission.start_seq_of_stage[(0, 2)]
    link.on_send = lambda m: setattr(sched, "_latest_mc", s2 + 1)
    feed_all(sched, link, [mc(s2)])
    assert sched.decisions[1].ack == "SUPERSEDED" and sched.decisions[1].attempts == 1


def test_refused_command_is_recorded_and_flight_goes_on(simple):
    link = FakeLink(result=4)  # MAV_RESULT_FAILED (e.g. an unconfigured relay)
    sched, mission, _ = make(simple, path_nodes(simple, "S", "T"), link=link, uniforms={
        (0, k): 0.5 for k in range(1, 7)})
    feed_all(sched, link, [mc(mission.start_seq_of_stage[(0, k)]) for k in range(1, 7)])
    assert [d.ack for d in sched.decisions.values()] == ["MAV_RESULT_FAILED"] * 6
    assert sum(e.kind == "COMMAND_FAILED" for e in sched.events) == 6


def test_baked_monitor_sends_nothing(simple):
    rm = simple.roadmap
    nodes = path_nodes(simple, "S", "T")
    edges = [rm.edge_index("S", "T")]
    u = draw_uniforms(rm, edges, 3)
    bake = bake_decisions(simple, edges, u)
    mission = build_mission(rm, nodes, bake=bake)
    link = FakeLink()
    sched = Scheduler(link, simple, mission, uniforms=u, live=False, bake=bake)
    feed_all(sched, link, [hb(True)] + [mc(mission.start_seq_of_stage[(0, k)]) for k in range(1, 7)]
             + [mc(len(mission) - 1), hb(False)])
    out = sched.outcome()
    assert link.commands() == [] and out.completed
    assert [d.defend for d in out.stages] == bake[0]
    for d in out.stages:
        item = mission.items[mission.do_seq_of_stage[(0, d.stage)]]
        assert d.source == "baked" and d.command == f"mission item {item.seq}"
        assert item.command == 181 and item.param2 == (1.0 if d.defend else 0.0)


def test_early_release_timing_from_position(simple):
    u = {(0, 1): 0.0, (0, 2): 0.99} | {(0, k): 0.99 for k in range(3, 7)}  # on, then off
    sched, mission, link = make(simple, path_nodes(simple, "S", "T"), uniforms=u, clock_rate=50.0)
    s1 = mission.start_seq_of_stage[(0, 1)]
    feed_all(sched, link, [mc(s1)])
    target = mission.items[s1]
    # 100 m short of the stage's end, due south of it, flying north at 10 m/s
    lat = target.x / 1e7 - 100.0 / (math.pi / 180 * 6378137.0)
    before = time.monotonic()
    feed_all(sched, link, [M.global_position_int_encode(60000, int(round(lat * 1e7)), target.y,
                                                        0, int(target.z * 1000), 1000, 0, 0, 0)])
    # 100 m at 10 m/s is 10 s of vehicle time, 0.2 s of wall time at x50, minus a margin
    assert 0.1 < sched.release_at - before < 0.2
    assert relay_values(link) == [1.0]
    sched.release_at = time.monotonic()
    sched.poll()
    assert relay_values(link) == [1.0, 0.0] and sched.decisions[0].release_ack == ACCEPTED
    # the next stage defends: no release planned
    u2 = {(0, k): 0.0 for k in range(1, 7)}
    sched2, mission2, link2 = make(simple, path_nodes(simple, "S", "T"), uniforms=u2, clock_rate=50.0)
    feed_all(sched2, link2, [mc(s1), M.global_position_int_encode(
        60000, int(round(lat * 1e7)), target.y, 0, int(target.z * 1000), 1000, 0, 0, 0)])
    assert sched2.release_at is None


def test_observer_errors_do_not_stop_the_scheduler(simple):
    class Broken:
        def on_stage(self, d):
            raise RuntimeError("boom")

    sched, mission, link = make(simple, path_nodes(simple, "S", "T"), observer=Broken(),
                                uniforms={(0, k): 0.0 for k in range(1, 7)})
    feed_all(sched, link, [mc(mission.start_seq_of_stage[(0, 1)])])
    assert sched.decisions[0].ack == ACCEPTED
    assert any(e.kind == "OBSERVER_ERROR" and "boom" in e.text for e in sched.events)


def test_switch_off_is_one_short_command(simple):
    link = FakeLink(result=None)
    sched, _, _ = make(simple, path_nodes(simple, "S", "T"), link=link)
    t = time.monotonic()
    assert sched.switch_off(0.05) == "TIMEOUT"
    assert len(link.commands(181)) == 1 and link.commands(181)[0].param2 == 0.0
    assert time.monotonic() - t < 0.5


# ------------------------------------------------------------------------------ over MAVLink
def fly_scheduler(route, nodes, uniforms, attack_seqs, *, actuator=None, release=True,
                  autopilot="ardupilot", speedup=50.0):
    """Embedded vehicle + link + upload + start + Scheduler.run, with a scripted attack hook."""
    mission = build_mission(route.roadmap, nodes, actuator=actuator, home_item=autopilot != "px4")
    v = Vehicle("udpin:127.0.0.1:0", speedup=speedup, home=mission.home, autopilot=autopilot,
                attack=lambda seq, t: seq in attack_seqs(mission), **FAST).start()
    try:
        link = open_link(v.connect_url, heartbeat_timeout=5.0)
        try:
            link.wait_ready(5.0)
            request_streams(link, flight_streams(mission.actuator))  # as a ground station does
            upload(link, mission)
            sched = Scheduler(link, route, mission, uniforms=uniforms, release=release,
                              clock_rate=speedup)
            if autopilot == "px4":
                arm(link, retry_interval=0.1)
                mission_start(link)
            else:
                set_mode(link, "GUIDED")
                arm(link, retry_interval=0.1)
                takeoff(link, mission.altitude)
                set_mode(link, "AUTO")
            out = sched.run(timeout=30.0)
        finally:
            link.close()
    finally:
        v.stop()
    return out, mission, v


def test_live_two_detections_stop_and_actuator_log_equals_decisions(two):
    rm = two.roadmap
    nodes = path_nodes(two, "home", "w2", "field")
    edges = [rm.edge_index("home", "w2"), rm.edge_index("w2", "field")]
    u = {key: 0.0 for key in stage_keys(rm, edges)}  # defend whenever P(defend) > 0
    out, mission, v = fly_scheduler(two, nodes, u, lambda m: {
        m.start_seq_of_stage[(1, k)] for k in range(1, 9)})
    assert out.completed, out.message
    assert [(d.path_index, d.stage) for d in out.stages] == stage_keys(rm, edges)
    second = [d for d in out.stages if d.path_index == 1]
    assert [d.detected for d in second] == [True, True] + [False] * 6
    assert all(d.stopped and not d.defend for d in second[2:])  # off for the rest of the edge
    assert [d.cost for d in second] == [30, 30] + [0] * 6
    # the vehicle's own record: per stage seq, the values it applied == the scheduler's commands
    applied: dict[int, list] = {}
    for r in v.actuator_log:
        applied.setdefault(r.seq, []).append(r.value)
        assert r.source == "command"
    for d in out.stages:
        want = [1.0 if d.defend else 0.0] + ([0.0] if d.release else [])
        assert applied[d.seq] == want, (d.path_index, d.stage)
    detected = {e.seq for e in v.event_log if e.kind == "DETECTED"}
    assert detected == {d.seq for d in out.stages if d.detected}


@pytest.mark.parametrize("release", [True, False])
def test_live_release_prevents_detection_by_previous_stage(simple, release):
    rm = simple.roadmap
    nodes = path_nodes(simple, "S", 1, "T")
    edges = [rm.edge_index("S", 1), rm.edge_index(1, "T")]
    u = {key: 0.99 for key in stage_keys(rm, edges)}
    u[(0, 3)] = 0.0  # defend S-1 stage 3 (P = 1), not 1-T stage 1; 1-T stage 1 attacked
    out, mission, v = fly_scheduler(simple, nodes, u, lambda m: {m.start_seq_of_stage[(1, 1)]},
                                    release=release)
    assert out.completed
    d3, d4 = out.stages[2], out.stages[3]
    assert d3.defend and not d4.defend and d4.attack
    if release:
        assert d3.release is not None and not d4.detected and d4.cost == 70.0  # (ND, A)
        assert not [e for e in v.event_log if e.kind == "DETECTED"]
    else:  # the countermeasure of stage 3 is still on when the attacked leg starts
        assert d4.detected and "previous stage" in d4.note and d4.cost == 30.0


def test_live_px4_actuator(simple):
    nodes = path_nodes(simple, "S", "T")
    u = {(0, k): (0.0 if k % 2 else 0.99) for k in range(1, 7)}
    out, mission, v = fly_scheduler(simple, nodes, u, lambda m: set(), autopilot="px4",
                                    actuator=Actuator("actuator", 1, 1.0, -1.0))
    assert out.completed
    assert [d.command for d in out.stages][:2] == ["DO_SET_ACTUATOR(param1=1)",
                                                   "DO_SET_ACTUATOR(param1=-1)"]
    assert [r.value for r in v.actuator_log if r.seq in {d.seq for d in out.stages}][:2] == [1.0, -1.0]
