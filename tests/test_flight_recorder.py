"""Tests of replay.flight (FlightRecorder, record_flight) and replay.simulation.

A sortie is flown on the embedded vehicle (mission.flight.fly.fly with rrd=, and a live FlightRecorder
as the observer); the .rrd files are read back with rerun's own reader (replay.summary.iter_chunks)
and compared with the FlightResult: every countermeasure switch and attack/detection event at its
stage, positions covering the flight (checked against an independent pymap3d conversion of the
roadmap's nodes), the roadmap. A hand-made FlightResult checks the bookkeeping that needs no
vehicle (missed stages, release times, trail pieces).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner
from mission.flight.records import FlightEvent, FlightResult, StageDecision
from replay import entities as ent
from replay.errors import ReplayError
from replay.flight import TRAIL_PIECE, FlightRecorder, event_level, record_flight
from replay.summary import iter_chunks, read_scalars, summarize_rrd

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)


def rows(path, entity: str) -> list[dict]:
    """Rows of ``entity`` (static first): {"stage": int|None, "flight_time": s|None, component
    columns by their last name part (``text``, ``level``, ``positions``, ``scalars``...)}."""
    out = []
    for chunk in iter_chunks(path):
        if chunk.entity_path != "/" + entity.strip("/"):
            continue
        b = chunk.to_record_batch()
        n = b.num_rows
        cols = {}
        for name in b.schema.names:
            col = b.column(name)
            if name == ent.FLIGHT_TIMELINE:
                cols[name] = [None if v is None else v / 1e9 for v in col.cast("int64").to_pylist()]
            elif name == ent.STAGE_TIMELINE:
                cols[name] = col.to_pylist()
            elif ":" in name:
                cols[name.split(":")[-1]] = col.to_pylist()
        for i in range(n):
            r = {k: v[i] for k, v in cols.items()}
            r.setdefault("stage", None)
            r.setdefault("flight_time", None)
            out.append(r)
    out.sort(key=lambda r: (r["flight_time"] is not None, r["flight_time"] or 0.0))
    return out


def enu(route, lat, lon, alt):
    lat0, lon0, alt0 = route.roadmap.origin
    e, n, _ = pymap3d.geodetic2enu(lat, lon, alt0 + alt, lat0, lon0, alt0)
    return np.array([e, n, alt])


@pytest.fixture(scope="module")
def route():
    return planner.solve(planner.load_roadmap(str(SIMPLE)))


@pytest.fixture(scope="module")
def flown(route, tmp_path_factory):
    """A flight with at least one attack, a detection and a release (first seed that has them),
    recorded after the fact (rrd=) and live (observer=FlightRecorder)."""
    from mission import fly

    tmp = tmp_path_factory.mktemp("flight")
    for seed in (3, 11, 17, 23, 29):
        live = FlightRecorder(rrd=tmp / f"live{seed}.rrd")
        r = fly(SIMPLE, route=route, seed=seed, speedup=20, rrd=tmp / f"after{seed}.rrd",
                observer=live, vehicle_options=FAST)
        if r.completed and any(d.attack for d in r.stages) and r.detections and \
                any(d.release for d in r.stages):
            return r, str(tmp / f"after{seed}.rrd"), str(tmp / f"live{seed}.rrd"), live
    pytest.fail("no seed gave a flight with an attack, a detection and a release")


def stage_numbers(r) -> dict:
    return {(d.path_index, d.stage): n for n, d in enumerate(r.stages, start=1)}


def test_every_switch_is_logged_at_its_stage_with_command_and_ack(flown):
    r, path, _, _ = flown
    log = rows(path, ent.FLIGHT_SWITCHES)
    num = stage_numbers(r)
    expected = []
    for d in r.stages:
        if d.command is not None:
            expected.append((num[(d.path_index, d.stage)], d.command, d.ack))
        if d.release is not None:
            expected.append((num[(d.path_index, d.stage)], d.release, d.release_ack))
    got = [(x["stage"], x["text"][0]) for x in log]
    assert len(got) == len(expected)
    for n, command, ack in expected:
        assert any(s == n and command in t and ack in t for s, t in got), (n, command, ack)
    # the 0/1 series: each commanded stage's state at its decision time, 0 at each release
    t, v = read_scalars(path, ent.FLIGHT_SWITCH, timeline=ent.FLIGHT_TIMELINE)
    on = [(d.t, 1.0 if d.defend else 0.0) for d in r.stages if not d.missed]
    for td, want in on:
        hit = np.flatnonzero(np.abs(t - td) < 1e-6)
        assert hit.size and want in v[hit]
    assert np.count_nonzero(v == 0.0) >= sum(d.release is not None for d in r.stages)
    assert len(v) == len(on) + sum(d.release is not None for d in r.stages)


def test_attacks_and_detections_logged_with_level_stage_and_marker(flown, route):
    r, path, _, _ = flown
    num = stage_numbers(r)
    log = rows(path, ent.EVENTS)
    for kind, level, world in (("ATTACK", "ERROR", ent.WORLD_FLIGHT_ATTACKS),
                               ("DETECTED", "WARN", ent.WORLD_FLIGHT_DETECTIONS)):
        evs = [e for e in r.events if e.kind == kind]
        assert evs
        hits = [x for x in log if x["text"][0].startswith(kind)]
        assert len(hits) == len(evs)
        for e, x in zip(evs, hits):
            assert x["level"] == [level]
            assert x["stage"] == num[(e.path_index, e.stage)]
            assert f"seq={e.seq}" in x["text"][0]
            assert x["flight_time"] == pytest.approx(e.t, abs=1e-6)
        marks = rows(path, world)[-1]["positions"]
        assert len(marks) == len(evs)
        for e, p in zip(evs, marks):       # where it happened, independent ENU conversion
            assert np.allclose(p, enu(route, e.lat, e.lon, e.alt), atol=0.05)
    # every other event is in the log too
    assert len([x for x in log if x["flight_time"] is not None]) == len(r.events)


def test_positions_cover_the_flight(flown, route):
    r, path, _, _ = flown
    rm = route.roadmap
    pts = [x for x in rows(path, ent.WORLD_VEHICLE) if x["flight_time"] is not None]
    style = [x for x in rows(path, ent.WORLD_VEHICLE) if x["flight_time"] is None]
    assert len(style) == 1 and style[0]["colors"] and "positions" not in style[0]
    assert len(pts) == len(r.positions) >= 20
    times = [x["flight_time"] for x in pts]
    assert times == sorted(times)
    assert times[0] == pytest.approx(r.positions[0, 0], abs=1e-6)
    assert times[-1] == pytest.approx(r.positions[-1, 0], abs=1e-6)
    start = enu(route, rm.lat[rm.start], rm.lon[rm.start], 0.0)
    goal = enu(route, rm.lat[rm.goal], rm.lon[rm.goal], 0.0)
    first = np.asarray(pts[0]["positions"][0])
    last = np.asarray(pts[-1]["positions"][0])
    assert np.linalg.norm(first[:2] - start[:2]) < 3.0
    assert np.linalg.norm(last[:2] - goal[:2]) < 3.0
    geo = rows(path, ent.MAP_VEHICLE)
    assert np.allclose(geo[-1]["positions"][0], r.positions[-1, 1:3], atol=1e-7)
    # the trail: pieces join up and hold the whole flight
    pieces = sorted({e.path for e in summarize_rrd(path).entities
                     if e.path.startswith("/" + ent.WORLD_TRAIL + "/")})
    assert pieces
    ends = [rows(path, p.strip("/"))[-1]["strips"][0] for p in pieces]
    for a, b in zip(ends, ends[1:]):
        assert np.allclose(a[-1], b[0])
    assert np.linalg.norm(np.asarray(ends[-1][-1])[:2] - goal[:2]) < 3.0


def test_roadmap_and_policies_are_in_the_flight_recording(flown, route):
    r, path, _, _ = flown
    rm = route.roadmap
    paths = set(summarize_rrd(path).entity_paths)
    labels = rows(path, ent.WORLD_NODES)[0]["labels"]
    assert labels == [str(n) for n in rm.node_ids]
    strips = rows(path, ent.WORLD_EDGES)[0]["strips"]
    assert len(strips) == rm.n_edges
    for e in range(rm.n_edges):
        u, v = rm.edge_nodes(e)
        for s in ("defend", "attack", "value"):
            assert f"/policy/{u}-{v}/{s}" in paths
    # P(defend) in force at each stage, and the running cost ending at the flight's cost
    num = stage_numbers(r)
    k, p = read_scalars(path, ent.FLIGHT_DEFEND, timeline=ent.STAGE_TIMELINE)
    assert list(k) == [num[(d.path_index, d.stage)] for d in r.stages]
    assert np.allclose(p, [d.defend_probability for d in r.stages])
    _, c = read_scalars(path, ent.FLIGHT_COST, timeline=ent.FLIGHT_TIMELINE)
    assert c[-1] == pytest.approx(r.cost)
    assert np.all(np.diff(c[:-1]) >= 0)
    assert np.cumsum([d.cost for d in r.stages])[-1] == pytest.approx(r.cost)
    text = rows(path, ent.FLIGHT_SUMMARY)[0]["text"][0]
    assert f"{r.cost:g}" in text and "completed" in text


def test_live_recorder_writes_what_record_flight_writes(flown):
    r, after, live, rec = flown
    a = {e.path: e.rows for e in summarize_rrd(after).entities}
    b = {e.path: e.rows for e in summarize_rrd(live).entities}
    assert a == b
    assert rec.recording.stages == len(r.stages)
    assert rec.recording.positions == len(r.positions)
    assert [x["text"] for x in rows(after, ent.FLIGHT_SWITCHES)] == \
        [x["text"] for x in rows(live, ent.FLIGHT_SWITCHES)]


def _decision(p, e, nodes, k, seq, t, **kw):
    base = dict(vehicle_time=t, lat=-35.0 + 1e-5 * seq, lon=149.0, alt=50.0, detections=0,
                defend_probability=0.5, draw=0.25, defend=True, stopped=False, source="live",
                closed=True, cost=1.0)
    base.update(kw)
    return StageDecision(p, e, nodes, k, seq, t, **base)


def _result(stages, events, positions):
    return FlightResult(roadmap="hand", path=("A", "B"), edges=(0,), stages=tuple(stages),
                        cost=float(sum(d.cost for d in stages)), edge_costs=(0.0,),
                        expected_cost=math.nan, expected_field_cost=math.nan, detections=1,
                        seconds=10.0, events=tuple(events), positions=np.asarray(positions),
                        completed=True, message="done")


def test_record_flight_of_a_constructed_result(tmp_path):
    """No vehicle: a missed stage has no switch, a release is logged at the STOP event's time,
    stage numbers follow flight order, and the recording needs no route."""
    s = [_decision(0, 0, ("A", "B"), 1, 2, 1.0, command="DO_SET_RELAY(0, 1)",
                   ack="MAV_RESULT_ACCEPTED", attempts=1, release="DO_SET_RELAY(0, 0)",
                   release_ack="MAV_RESULT_ACCEPTED", attack=True, detected=True),
         _decision(0, 0, ("A", "B"), 2, 3, 2.0, source="missed", defend=False, cost=0.0),
         _decision(0, 0, ("A", "B"), 3, 4, 3.0, command="DO_SET_RELAY(0, 0)",
                   ack="MAV_RESULT_TIMEOUT", attempts=4, defend=False, cost=2.0)]
    ev = [FlightEvent(1.1, "ATTACK", "ATTACK seq=2", 2, 0, 1, lat=-35.0, lon=149.0, alt=50.0),
          FlightEvent(1.2, "DETECTED", "DETECTED seq=2", 2, 0, 1, lat=-35.0, lon=149.0, alt=50.0),
          FlightEvent(1.25, "STOP", "edge-game over", 2, 0, 1),
          FlightEvent(1.9, "REACHED", "item 2", 2, 0, 1),
          FlightEvent(2.0, "MISSED", "no command sent", 3, 0, 2),
          FlightEvent(3.5, "REACHED", "item 4", 4, 0, 3)]
    pos = [[0.5 + 0.01 * i, -35.0 + 1e-5 * i, 149.0, 50.0] for i in range(250)]
    out = tmp_path / "hand.rrd"
    rec = record_flight(_result(s, ev, pos), rrd=out)
    assert rec.rrd == str(out) and rec.stages == 3 and rec.switches == 3 and rec.positions == 250
    sw = rows(out, ent.FLIGHT_SWITCHES)
    assert [(x["stage"], x["flight_time"]) for x in sw] == [(1, 1.0), (1, 1.25), (3, 3.0)]
    assert "release" in sw[1]["text"][0] and sw[2]["level"] == ["WARN"]
    st_log = rows(out, ent.FLIGHT_STAGES)
    assert [x["stage"] for x in st_log] == [1, 2, 3] and "missed" in st_log[1]["text"][0]
    t, v = read_scalars(out, ent.FLIGHT_SWITCH, timeline=ent.FLIGHT_TIMELINE)
    assert list(zip(t, v)) == [(1.0, 1.0), (1.25, 0.0), (3.0, 0.0)]
    _, c = read_scalars(out, ent.FLIGHT_COST, timeline=ent.STAGE_TIMELINE)
    assert c[-1] == pytest.approx(3.0)
    # 250 positions 1.1 m apart: pieces of TRAIL_PIECE points, each starting where the last ended
    pieces = sorted(p for p in summarize_rrd(out).entity_paths if "/vehicle/trail/" in p
                    and p.startswith("/world"))
    assert len(pieces) == math.ceil((250 - 1) / (TRAIL_PIECE - 1))
    strips = [rows(out, p.strip("/"))[-1]["strips"][0] for p in pieces]
    assert all(len(x) <= TRAIL_PIECE for x in strips)
    assert sum(len(x) for x in strips) - (len(strips) - 1) == 250


def test_the_recording_shows_what_the_vehicle_did(tmp_path):
    """A stage decided on whose vehicle reported the countermeasure off (issue 20): the stage's
    text says so (WARN) and the reported series shows it off, beside the decided switch."""
    s = [_decision(0, 0, ("A", "B"), 1, 2, 1.0, command="DO_SET_RELAY(0, 1)",
                   ack="MAV_RESULT_ACCEPTED", attempts=1, confirmed=False, state_fraction=0.1,
                   applied=False, cost=3.0, note="cost from the vehicle-reported state"),
         _decision(0, 0, ("A", "B"), 2, 3, 2.0, command="DO_SET_RELAY(0, 1)",
                   ack="MAV_RESULT_ACCEPTED", attempts=1, confirmed=True, state_fraction=1.0,
                   applied=True, switch_latency=0.05)]
    pos = [[0.5 + 0.01 * i, -35.0 + 1e-5 * i, 149.0, 50.0] for i in range(50)]
    out = tmp_path / "did.rrd"
    record_flight(_result(s, [], pos), rrd=out)
    st_log = rows(out, ent.FLIGHT_STAGES)
    assert "the vehicle reported it off for most of the stage (10% of its samples as decided)" \
        in st_log[0]["text"][0] and st_log[0]["level"] == ["WARN"]
    assert "vehicle reported" not in st_log[1]["text"][0] and st_log[1]["level"] == ["INFO"]
    _, v = read_scalars(out, ent.FLIGHT_SWITCH_REPORTED, timeline=ent.FLIGHT_TIMELINE)
    assert list(v) == [0.0, 1.0]            # stage 1 flown off, stage 2 reported on as decided


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.6, 1.7]), min_size=1, max_size=260))
def test_trail_keeps_every_move_longer_than_the_step(tmp_path, steps):
    """Property: the trail's pieces, joined, are the positions that moved >= 0.25 m from the
    previous trail point (a reference walk computed here), split in pieces of <= TRAIL_PIECE.
    Steps are multiples of 0.1 m, never near the 0.25 m threshold."""
    lat0, lon0 = -35.0, 149.0
    north = np.cumsum(steps)
    rec = FlightRecorder(rrd=tmp_path / f"trail{len(steps)}.rrd")
    rec.on_plan(None, None, None)
    kept = []
    for i, n in enumerate(north):
        lat, lon, _ = pymap3d.enu2geodetic(0.0, n, 0.0, lat0, lon0, 0.0)
        rec.on_position(0.1 * i, float(lat), float(lon), 0.0)
        if not kept or abs(n - kept[-1]) >= 0.25:
            kept.append(n)
    rec.close()
    path = rec.recording.rrd
    pieces = sorted(p for p in summarize_rrd(path).entity_paths if p.startswith("/world/vehicle/"
                                                                               "trail/"))
    joined = []
    for p in pieces:
        strip = np.asarray(rows(path, p.strip("/"))[-1]["strips"][0])
        assert len(strip) <= TRAIL_PIECE
        joined.extend(strip[1:] if joined else strip)
    assert np.allclose(np.asarray(joined)[:, 1], np.asarray(kept) - north[0], atol=0.01)


def test_event_levels_and_recorder_errors(tmp_path):
    assert event_level("ATTACK") == "ERROR" and event_level("DETECTED") == "WARN"
    assert event_level("LINK_LOST") == "WARN" and event_level("UPLOADED") == "INFO"
    assert event_level("FENCE_BREACH") == "WARN" and event_level("FENCE_UPLOADED") == "INFO"
    with pytest.raises(ReplayError, match="nothing to record to"):
        FlightRecorder()
    bad = tmp_path / "nope" / "x.rrd"
    rec = FlightRecorder(rrd=bad)
    with pytest.raises(ReplayError) as info:
        rec.on_plan(None, None, None)
    assert str(bad) in str(info.value) and "\n" not in str(info.value)
    assert info.value.exit_code == 2


def test_record_simulation_histogram_bars_and_series(route, tmp_path):
    from mission.flight.simulate import simulate
    from replay.simulation import record_simulation

    sim = simulate(route, 3000, seed=2)
    out = tmp_path / "sim.rrd"
    rec = record_simulation(sim, route, out, max_sorties=500)
    assert rec.sorties == 500
    h = rows(out, ent.SIM_HISTOGRAM)[0]
    counts, centers = (np.asarray(h[k][0]["buffer"]) for k in ("values", "abscissa"))
    widths = np.asarray(h["widths"])
    assert counts.sum() == sim.runs
    lo, hi = centers - widths / 2, centers + widths / 2
    for i in range(len(counts)):                     # recount each bin by hand
        last = i == len(counts) - 1
        inside = (sim.costs >= lo[i] - 1e-9) & ((sim.costs <= hi[i] + 1e-9) if last
                                                 else (sim.costs < hi[i] - 1e-9))
        assert int(inside.sum()) == int(counts[i])
    emp = rows(out, ent.SIM_EMPIRICAL)[0]["values"][0]["buffer"]
    w_e = rows(out, ent.SIM_WE)[0]["values"][0]["buffer"]
    assert np.allclose(emp, [0.0 if math.isnan(e.mean_attacked_cost) else e.mean_attacked_cost
                             for e in sim.edges])
    assert np.allclose(w_e, [route.costs.attacked[e.edge] for e in sim.edges])
    k, c = read_scalars(out, ent.SIM_COSTS, timeline=ent.SORTIE_TIMELINE)
    assert list(k) == list(range(1, 501)) and np.allclose(c, sim.costs[:500])
    _, m = read_scalars(out, ent.SIM_MEAN, timeline=ent.SORTIE_TIMELINE)
    assert m[-1] == pytest.approx(float(np.mean(sim.costs[:500])))
    assert "/world/roadmap/nodes" in summarize_rrd(out).entity_paths
