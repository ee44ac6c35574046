"""Physical attacks (``fly --physical-attack gps-glitch``): SITL's GPS glitch while attacked.

Against the embedded vehicle with ArduPilot SITL's glitch parameters (mission.vehicle.params):
the glitch is written (PARAM_SET, echoed) when an attack starts and cleared when it is detected,
when the next stage starts and at the end; the reported positions are off the flown legs by the
glitch exactly while it is on; with ``--connect`` the GCS-side attacker plays the same model;
a vehicle without the parameters is refused before anything is uploaded.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import numpy as np
import pymap3d
import pytest

from mission import fly
from mission.flight.physical_attack import parse_offset
from mission.vehicle.sim import Vehicle
from planner.errors import CommandError, MissionError
from planner.roadmap import load_roadmap
from planner.route import seed_streams, solve

try:
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(90)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
NORTH = 60.0


@pytest.fixture(scope="module")
def route():
    return solve(load_roadmap(SIMPLE))


@pytest.fixture(scope="module")
def low_route():
    """The same route at 10 m (tests/lowflight.py): the same legs and attacks, flown after a
    shorter climb and before a shorter descent."""
    return solve(low_roadmap(SIMPLE))


def first_edge(route, seed):
    """The first edge of the path ``fly --seed`` draws (the path stream of seed_streams)."""
    sample = route.sample(np.random.default_rng(seed_streams(seed)[0]))
    return tuple(str(n) for n in sample.nodes[:2])


def off_track(result, route):
    """Metres between each reported position and the nearest flown leg (ENU at the origin)."""
    rm = route.roadmap
    lat0, lon0 = float(rm.origin[0]), float(rm.origin[1])
    pts = [pymap3d.geodetic2enu(float(rm.lat[rm.node_index(n)]), float(rm.lon[rm.node_index(n)]),
                                0.0, lat0, lon0, 0.0)[:2] for n in result.path]
    out = []
    for t, lat, lon, _ in result.positions:
        e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, lat0, lon0, 0.0)
        best = math.inf
        for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
            dx, dy = bx - ax, by - ay
            s = max(0.0, min(1.0, ((e - ax) * dx + (n - ay) * dy) / (dx * dx + dy * dy)))
            best = min(best, math.hypot(e - ax - s * dx, n - ay - s * dy))
        out.append((t, best))
    return out


def check_glitch(result, north=NORTH):
    ch = result.physical_changes
    assert result.physical_attack == "gps-glitch" and ch and all(c.ok for c in ch)
    assert not ch[-1].on and ch[-1].lat_offset_deg == 0.0          # never left behind
    on = [c for c in ch if c.on]
    attacked = {d.seq for d in result.stages if d.attack}
    assert on and {c.seq for c in on} <= attacked
    assert all(c.lat_offset_deg == pytest.approx(north / 111319.49, rel=1e-6) for c in on)
    for a, b in zip(ch[:-1], ch[1:]):    # off -> off only at the start; on -> on = next stage
        assert a.on or b.on or a is ch[0]
        assert not (a.on and b.on) or b.seq != a.seq
    return on


def test_embedded_flight_glitch_follows_the_attacks(route, low_route):
    edge = first_edge(route, 1)           # seed 1: three attacked stages, then a detection
    rm = route.roadmap
    a, b = (pymap3d.geodetic2enu(float(rm.lat[rm.node_index(n)]), float(rm.lon[rm.node_index(n)]),
                                 0.0, float(rm.origin[0]), float(rm.origin[1]), 0.0)[:2]
            for n in edge)
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    north, east = (NORTH * (b[0] - a[0]) / length, -NORTH * (b[1] - a[1]) / length)  # across it
    r = fly(low_route.roadmap, route=low_route, seed=1, speedup=5, attack_edge=edge,
            attack_policy="always", physical_attack="gps-glitch", glitch_offset=(north, east),
            vehicle_options=FAST)
    assert r.completed, r.message
    check_glitch(r, north)
    # the vehicle got the writes: its event log has them, ending at 0
    params = [e for e in r.vehicle_log["event_log"] if e["kind"] == "PARAM"]
    assert params and params[-1]["text"].endswith("=0") or params[-1]["text"].endswith("=0.0")
    # physics: reported positions are ~NORTH m off the legs while the glitch is on, ~0 otherwise
    windows, start = [], None
    for c in r.physical_changes:
        if c.on and start is None:
            start = c.t
        elif not c.on and start is not None:
            windows.append((start, c.t))
            start = None
    dev = off_track(r, route)
    inside = [d for t, d in dev if any(a + 0.3 < t < b - 0.05 for a, b in windows)]
    outside = [d for t, d in dev if all(t < a - 0.05 or t > b + 0.3 for a, b in windows)]
    assert inside and outside
    assert np.median(inside) > 0.6 * NORTH and np.median(outside) < 5.0
    json.dumps(r.to_dict())


def test_connect_gcs_side_attacker_and_glitch(route, low_route):
    rm = route.roadmap
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    edge = first_edge(route, 2)
    with Vehicle("udpin:127.0.0.1:0", speedup=20, home=home, **FAST) as v:
        r = fly(low_route.roadmap, route=low_route, seed=2, connect=v.connect_url,
                attack_edge=edge, attack_policy="always", physical_attack="gps-glitch",
                glitch_offset=(NORTH, 0.0), timeout=60)
        params = v.params
    assert r.completed, r.message
    assert [tuple(map(str, e)) for e in r.attack_set] == [edge]
    on_edge = [d for d in r.stages if tuple(map(str, d.edge_nodes)) == edge]
    for d in on_edge:                      # "always" until detected (L = 1), then stopped
        assert d.attack == (not d.stopped)
        assert d.detected == (d.attack and d.defend)
    assert r.detections == sum(d.detected for d in r.stages)
    on = check_glitch(r)
    # an attack detected at once (countermeasure already on) is cleared before it is written
    assert {d.seq for d in r.stages if d.attack and not d.detected} <= {c.seq for c in on}
    assert all(abs(params[name]) < 1e-12 for name in params if "GLTCH" in name or "GLITCH" in name)


def test_refused_without_glitch_parameters_before_upload(route):
    rm = route.roadmap
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    with Vehicle("udpin:127.0.0.1:0", autopilot="px4", speedup=20, home=home, **FAST) as v:
        before = v.mission()
        with pytest.raises(CommandError, match="SIM_GPS1_GLTCH_X"):
            fly(SIMPLE, route=route, seed=2, connect=v.connect_url,
                physical_attack="gps-glitch", timeout=30)
        assert v.mission() == before                # nothing was uploaded


def test_bad_options():
    with pytest.raises(MissionError, match="--glitch-offset"):
        parse_offset("30")
    assert parse_offset("10,-5") == (10.0, -5.0)
    with pytest.raises(MissionError, match="--physical-attack"):
        fly(SIMPLE, physical_attack="jamming")
    p = subprocess.run([sys.executable, "-m", "mission.cli", "fly", str(SIMPLE),
                        "--physical-attack", "gps-glitch", "--autopilot", "px4"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "SIM_GPS1_GLTCH_X" in p.stderr
