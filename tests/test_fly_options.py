"""fly() as a small composition: FlightOptions grouped by concern, the flat keywords still work,
and the steps of a sortie (mission.flight.steps.Sortie) run one by one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mission.flight.fly import FlightOptions, Sortie, fly
from mission.flight.options import KEYWORDS, LinkOptions
from planner.errors import MissionError
from planner.route import seed_streams, solve
from planner.roadmap import load_roadmap

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)


def test_flat_keywords_land_in_their_groups():
    o = FlightOptions.from_kwargs(seed=3, connect="tcp:127.0.0.1:5760", speedup=5, rrd="x.rrd",
                                  attack_edge=("S", "T"), vehicle_options=FAST, end="rtl")
    assert (o.seed, o.end) == (3, "rtl")
    assert o.link.connect == "tcp:127.0.0.1:5760" and o.timing.speedup == 5
    assert o.recording.rrd == "x.rrd" and o.attack.attack_edge == ("S", "T")
    assert o.embedded.vehicle_options == FAST
    # every keyword of the old 27-argument fly() still has a home
    old = {"connect", "seed", "attacker_seed", "speedup", "rrd", "tlog", "observer", "bake", "end",
           "signing_key", "backend", "attack_edge", "attack_policy", "actuator", "autopilot",
           "solver", "route", "timeout", "silence", "command_timeout", "command_retries",
           "release", "via", "vehicle_options", "physical_attack", "glitch_offset",
           "configure_output"}
    assert old <= set(KEYWORDS)
    with pytest.raises(TypeError, match="unexpected keyword argument 'sped_up'"):
        FlightOptions.from_kwargs(sped_up=3)
    base = FlightOptions(link=LinkOptions(connect="udpin:127.0.0.1:14550"))
    assert FlightOptions.from_kwargs(base, seed=1).link.connect == "udpin:127.0.0.1:14550"


def test_bad_options_refused_before_anything_starts():
    with pytest.raises(MissionError, match="--backend 'serial'"):
        fly(SIMPLE, backend="serial")
    with pytest.raises(MissionError, match="autopilot 'inav'"):
        fly(SIMPLE, autopilot="inav")


def test_plan_step_alone_draws_the_path_plan_seed_draws():
    route = solve(load_roadmap(SIMPLE))
    s = Sortie(SIMPLE, FlightOptions.from_kwargs(seed=7, route=route))
    s.plan()
    expected = route.sample(np.random.default_rng(seed_streams(7)[0]))
    assert s.sample.nodes == expected.nodes and s.seed == 7
    m = s.build(3)
    assert m.n_stages == sum(int(route.roadmap.stages[e]) for e in s.sample.edges)
    assert s.vehicle is None and s.link is None            # nothing opened by planning


def test_steps_in_order_fly_the_sortie():
    route = solve(load_roadmap(SIMPLE))
    s = Sortie(SIMPLE, FlightOptions.from_kwargs(seed=2, route=route, speedup=60,
                                                 vehicle_options=FAST))
    s.plan()
    try:
        s.open_link()
        assert s.link is not None and s.vehicle is not None
        s.prepare()
        assert s.streams.arrived(42) and s.watch.can_confirm
        s.upload()
        assert s.upload_info["verified"]
        s.start()
        s.schedule()
    finally:
        s.close()
    r = s.result()
    assert r.completed and r.seed == 2 and len(r.stages) == s.mission.n_stages
    assert s.streams.restored and s.vehicle.state().armed is False


def test_speed_limits_agree_across_rooms():
    """The vehicle (a lower room) keeps its own copy of the speed-up limit: the same value."""
    from mission.flight.options import MAX_SPEEDUP
    from mission.vehicle import sim

    assert sim.MAX_SPEEDUP == MAX_SPEEDUP
