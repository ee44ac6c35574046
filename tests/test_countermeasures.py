"""Countermeasures as plugins (issue 14): a measured GNSS cross-check on the embedded vehicle.

Checks: the vehicle's GNSS physics (mission.vehicle.gnss) -- a glitch of receiver 1 that the
estimate takes moves the *true* track by -offset within the controller's settling time, while
GLOBAL_POSITION_INT (the estimate) stays on the plan and SIMSTATE tells the truth; with
``--countermeasure gnss-crosscheck`` an attacked, defended stage is detected after the
documented dwell (not at once), the vehicle is switched to receiver 2 before the glitch is
cleared, and every parameter the sortie changed is back at the end -- also after Ctrl-C and
after an error before the upload. Reference values: the options' documented defaults, the
parameter table of the ArduPilot personality, and geometry computed here.
"""

from __future__ import annotations

import math
import os
import time

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from mission import fly
from mission.cli.fly import COUNTERMEASURE_NAMES
from mission.flight.countermeasures import COUNTERMEASURES, make_countermeasure
from mission.flight.countermeasures.gnss_crosscheck import DEFAULT_DWELL, DEFAULT_THRESHOLD
from mission.flight.countermeasures.measure import COST_COMPONENTS, leg_distance
from mission.flight.steps import FlightInterrupted
from mission.vehicle.gnss import GNSS_PARAMS, Gnss, GnssOptions
from mission.vehicle.params import param_table
from mission.vehicle.sim import Vehicle
from planner.errors import LinkError, MissionError
from planner.roadmap import load_roadmap
from planner.route import solve

try:
    from lowflight import low_roadmap
except ImportError:  # pragma: no cover
    from tests.lowflight import low_roadmap

pytestmark = pytest.mark.timeout(90)

SIMPLE = os.path.join(os.path.dirname(__file__), "..", "missions", "simple.json")
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
M_PER_DEG = math.pi / 180.0 * 6378137.0
CHANGED = ("SIM_GPS2_ENABLE", "GPS2_TYPE", "GPS_PRIMARY", "GPS_AUTO_SWITCH", "SIM_GPS1_GLTCH_X",
           "SIM_GPS1_GLTCH_Y")


@pytest.fixture(scope="module")
def route():
    return solve(load_roadmap(SIMPLE))


@pytest.fixture(scope="module")
def low_route():
    """The same route at 10 m (tests/lowflight.py): the same stages, attacks and detections,
    flown after a shorter climb and before a shorter descent."""
    return solve(low_roadmap(SIMPLE))


def model(north: float, east: float, **kw):
    """A Gnss on a plain parameter dict, glitch (north, east) m on receiver 1 at latitude 0."""
    params = dict(GNSS_PARAMS, SIM_GPS2_ENABLE=1.0, GPS2_TYPE=1.0)
    glitch = [0.0, 0.0, 0.0]
    g = Gnss(GnssOptions(**kw), params.get, lambda: tuple(glitch), latitude=0.0)
    return g, params, lambda: glitch.__setitem__(slice(0, 2), [north / M_PER_DEG, east / M_PER_DEG])


# ------------------------------------------------------------------------------ the physics
@settings(max_examples=25, deadline=None)
@given(north=st.floats(-60, 60), east=st.floats(-60, 60), seed=st.integers(0, 2**16))
def test_glitch_moves_true_track_by_minus_offset_within_settling_time(north, east, seed):
    o = GnssOptions(seed=seed)
    size = math.hypot(north, east)
    g, _, on = model(north, east, seed=seed)
    ref = (100.0, 50.0, 30.0)
    g.advance(10.0)
    assert np.linalg.norm(g.truth(ref)[:2] - ref[:2]) < 4 * o.noise   # on the plan before
    on()
    t_glitch = 10.0
    gate = o.gate * o.pos_noise                           # the innovation gate, metres
    # within 4 sigma of the gate noise decides which fixes pass: no clean property there
    assume(abs(size - gate) > 4 * o.noise)
    big = size > gate                                     # rejected by the innovation gate
    taken = t_glitch + (o.reject_timeout if big else 4 * o.ekf_tau) + 1.0 / o.rate_hz
    if big:                            # the EKF rejects it first: reported, the vehicle unmoved
        g.advance(t_glitch + 0.5 * o.reject_timeout)
        assert g.ratio > 1.0
        assert np.linalg.norm(g.truth(ref)[:2] - ref[:2]) < 4 * o.noise
    g.advance(taken + o.settling_time)
    want = np.asarray(ref[:2]) - (east, north)
    tol = 0.02 * size + 0.1 * size * (not big) + 4 * o.noise
    assert np.linalg.norm(g.truth(ref)[:2] - want) < tol        # moved by -offset
    assert np.linalg.norm(g.estimate(ref)[:2] - ref[:2]) < tol   # the estimate is on the plan


def test_switch_to_receiver_2_resets_the_estimate_and_the_track_returns():
    g, params, on = model(30.0, -40.0, reject_timeout=0.0)
    ref = (0.0, 0.0, 10.0)
    on()
    g.advance(1.0 + GnssOptions().settling_time)
    assert np.linalg.norm(g.truth(ref)[:2] - (40.0, -30.0)) < 2.0
    params.update(GPS_PRIMARY=1.0, GPS_AUTO_SWITCH=0.0)
    g.advance(g.t + 0.25)
    assert g.source() == 2
    assert np.linalg.norm(g.estimate(ref)[:2] - g.truth(ref)[:2]) < 2.0   # reset to receiver 2
    g.advance(g.t + GnssOptions().settling_time)
    assert np.linalg.norm(g.truth(ref)[:2]) < 1.5                          # back on the plan
    params.update(GPS_AUTO_SWITCH=2.0)                                     # blend: half of it
    assert g.source() == 3


@settings(max_examples=50, deadline=None)
@given(ax=st.floats(-100, 100), ay=st.floats(-100, 100), bx=st.floats(-100, 100),
       by=st.floats(-100, 100), s=st.floats(0, 1), off=st.floats(-50, 50))
def test_leg_distance_is_the_perpendicular_offset(ax, ay, bx, by, s, off):
    a, b = np.array([ax, ay]), np.array([bx, by])
    d = b - a
    n = np.hypot(*d)
    if n < 1e-3:
        return
    p = a + s * d + off * np.array([-d[1], d[0]]) / n
    assert leg_distance(p[None], tuple(a), tuple(b))[0] == pytest.approx(abs(off), abs=1e-6)


# ----------------------------------------------------------------- the vehicle over MAVLink
def collect(link, types, seconds):
    """The last message of each type seen in ``seconds``."""
    out = {}
    with link.subscribe(set(types)) as sub:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = sub.get(0.05)
            if m is not None:
                out[m.get_type()] = m
    return out


def offset_m(a, b):
    """(north, east) metres from message position ``b`` to ``a`` (lat/lon in 1e-7 deg)."""
    lat = a.lat / 1e7
    return ((a.lat - b.lat) / 1e7 * M_PER_DEG,
            (a.lon - b.lon) / 1e7 * M_PER_DEG * math.cos(math.radians(lat)))


def test_vehicle_reports_estimate_receivers_ekf_and_truth():
    from mission.link.connection import open_link
    from mission.link.param import set_param
    from mission.link.streams import StreamSpec, request_streams

    gnss = {"seed": 5, "reject_timeout": 2.0}
    with Vehicle("udpin:127.0.0.1:0", speedup=10, gnss=gnss, **FAST) as v:
        link = open_link(v.connect_url)
        try:
            request_streams(link, [StreamSpec(i, 10.0, False) for i in (24, 33, 124, 164, 193)],
                            arrival_timeout=1.0)
            assert "GPS2_RAW" not in collect(link, {"GPS2_RAW"}, 0.3)     # receiver 2 off
            for name in ("SIM_GPS2_ENABLE", "GPS2_TYPE"):
                set_param(link, name, 1.0)
            from mission.link.reboot import reboot     # ArduPilot finds receivers at boot
            link = reboot(link).link                   # (UDP: the same link)
            request_streams(link, [StreamSpec(i, 10.0, False) for i in (24, 33, 124, 164, 193)],
                            arrival_timeout=1.0)       # rates are lost at a reboot
            with link.subscribe({"EKF_STATUS_REPORT"}) as sub:
                set_param(link, "SIM_GPS1_GLTCH_X", 30.0 / M_PER_DEG)      # 30 m north
                m = collect(link, {"GPS_RAW_INT", "GPS2_RAW"}, 0.1)
                ratios = [x.pos_horiz_variance for x in iter(lambda: sub.get(0.01), None)]
            dn, de = offset_m(m["GPS_RAW_INT"], m["GPS2_RAW"])
            assert abs(dn - 30.0) < 3.0 and abs(de) < 3.0                  # only receiver 1
            assert max(ratios) > 1.0                                       # rejected first
            time.sleep((2.0 + 4.0 + 1.0) / 10.0)                           # reset + settling
            m = collect(link, {"GLOBAL_POSITION_INT", "SIMSTATE"}, 0.2)
            home = v.autopilot.home
            est_n = (m["GLOBAL_POSITION_INT"].lat / 1e7 - home[0]) * M_PER_DEG
            true_n = (m["SIMSTATE"].lat / 1e7 - home[0]) * M_PER_DEG
            assert abs(est_n) < 2.0 and abs(true_n + 30.0) < 2.0           # truth moved by -30 m
            assert v.navigation()["resets"] >= 1
            set_param(link, "GPS_AUTO_SWITCH", 0.0)
            set_param(link, "GPS_PRIMARY", 1.0)                            # the healthy receiver
            time.sleep((0.4 + 4.0 + 1.0) / 10.0)
            m = collect(link, {"SIMSTATE"}, 0.2)
            assert abs((m["SIMSTATE"].lat / 1e7 - home[0]) * M_PER_DEG) < 2.0
            assert v.navigation()["source"] == 2
        finally:
            link.close()
        assert v.errors == []


# ------------------------------------------------------------------------------- sorties
@pytest.fixture(scope="module")
def crosscheck_flight(low_route):
    return fly(low_route.roadmap, route=low_route, seed=1, speedup=10,
               countermeasure="gnss-crosscheck", attack_edge=("S", "T"), attack_policy="always",
               vehicle_options=FAST)


def param_history(result):
    """name -> [values in order] from the embedded vehicle's PARAM events."""
    out: dict[str, list[float]] = {}
    for e in result.vehicle_log["event_log"]:
        if e["kind"] == "PARAM":
            name, value = e["text"].split("=")
            out.setdefault(name, []).append(float(value))
    return out


def assert_all_restored(result):
    table = param_table("ardupilot")
    hist = param_history(result)
    assert {"SIM_GPS2_ENABLE", "GPS2_TYPE"} <= set(hist)
    for name, values in hist.items():
        assert values[-1] == pytest.approx(table[name], abs=1e-12), (name, values)
    assert all(c.ok for c in result.countermeasure_changes)
    assert {c.name for c in result.countermeasure_changes if c.restore} == \
        {c.name for c in result.countermeasure_changes if not c.restore}


def test_crosscheck_detects_after_the_dwell_and_switches_the_source(crosscheck_flight):
    r = crosscheck_flight
    assert r.completed, r.message
    assert r.countermeasure == "gnss-crosscheck" and r.physical_attack == "gps-glitch"
    detected = [d for d in r.stages if d.detected]
    assert detected and r.detections == len(detected)
    for d in detected:                  # measured: the dwell, not at once
        assert d.defend and d.attack
        # the dwell, less 20 ms of wall-clock jitter at x10 in the stamps it is measured from
        assert DEFAULT_DWELL - 0.02 * 10 <= d.detection_latency <= DEFAULT_DWELL + 1.0, d
        assert d.attack_start < d.detected_at <= d.attack_end + 1e-9
    for d in r.stages:                  # an attacked stage without defence is never detected
        if d.attack and not d.defend:
            assert not d.detected and math.isnan(d.detection_latency)
            assert d.undetected_seconds == pytest.approx(d.duration, rel=0.25)
    # the vehicle switched to receiver 2 before the attack was disabled
    kinds = [e.kind for e in r.events]
    assert kinds.index("MITIGATED") < kinds.index("DETECTED")
    log = [e["text"] for e in r.vehicle_log["event_log"] if e["kind"] == "PARAM"]
    i = log.index("GPS_PRIMARY=1")
    assert "SIM_GPS1_GLTCH_X=0" in log[i:]
    assert_all_restored(r)
    # the glitch that the EKF took before detection moved the true track off the leg
    assert max(d.cross_track for d in r.stages if d.attack) > 0.5 * math.hypot(30, 30)
    assert max(d.position_error for d in r.stages if d.attack) > 0.5 * math.hypot(30, 30)
    calm = [d for d in r.stages if not d.attack and d.stopped][1:]
    assert calm and all(d.cross_track < 3.0 for d in calm)
    assert len(r.truth) > 10


def test_record_json_and_recording_carry_the_measures(crosscheck_flight, tmp_path):
    from replay.flight import record_flight
    from replay.summary import summarize_rrd

    r = crosscheck_flight
    out = r.to_dict(positions=True)
    assert out["countermeasure"] == "gnss-crosscheck" and out["countermeasure_changes"]
    assert all(set(COST_COMPONENTS) <= set(s) for s in out["stages"])
    assert len(out["truth"]) == len(r.truth)
    rec = record_flight(r, rrd=tmp_path / "f.rrd")
    paths = set(summarize_rrd(rec.rrd).entity_paths)
    assert {"/flight/detection_latency_s", "/flight/cross_track_m"} <= paths


def test_ctrl_c_after_the_mitigation_restores_every_parameter(low_route):
    class Interrupt:
        def on_event(self, e):
            if e.kind == "MITIGATED":
                raise KeyboardInterrupt

    with pytest.raises(FlightInterrupted) as exc:
        fly(low_route.roadmap, route=low_route, seed=1, speedup=10,
            countermeasure="gnss-crosscheck", attack_edge=("S", "T"), attack_policy="always",
            vehicle_options=FAST, observer=Interrupt())
    r = exc.value.result
    assert r.interrupted and "GPS_PRIMARY" in param_history(r)
    assert_all_restored(r)


def test_error_before_upload_restores_and_uploads_nothing(route):
    rm = route.roadmap
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    with Vehicle("udpin:127.0.0.1:0", speedup=20, home=home, **FAST) as v:   # no second receiver
        before = v.mission()
        with pytest.raises(LinkError, match="GPS2_RAW.*reboot"):
            fly(SIMPLE, route=route, seed=2, connect=v.connect_url,
                countermeasure="gnss-crosscheck", timeout=30)
        assert v.mission() == before
        assert v.params["SIM_GPS2_ENABLE"] == 0.0 and v.params["GPS2_TYPE"] == 0.0
        assert [n for _, n, _ in v.param_log] == ["SIM_GPS2_ENABLE", "GPS2_TYPE", "GPS2_TYPE",
                                                  "SIM_GPS2_ENABLE"]


def test_registry_options_and_defaults():
    assert tuple(COUNTERMEASURES) == COUNTERMEASURE_NAMES
    assert make_countermeasure().name == "relay" and make_countermeasure().booked
    cc = make_countermeasure("gnss-crosscheck")
    assert not cc.booked and cc.physical_attack == "gps-glitch"
    assert (cc.threshold, cc.dwell) == (DEFAULT_THRESHOLD, DEFAULT_DWELL)
    with pytest.raises(MissionError, match="--countermeasure 'jammer'"):
        make_countermeasure("jammer")
    with pytest.raises(MissionError, match="dwell"):
        type(cc)(dwell=0)
    from mission.flight.options import FlightOptions

    assert FlightOptions().countermeasure == "relay"
    assert FlightOptions.from_kwargs(countermeasure="gnss-crosscheck").countermeasure == \
        "gnss-crosscheck"


def test_stage_measures_from_events_positions_and_truth():
    from types import SimpleNamespace as NS

    from mission.flight.countermeasures import Relay
    from mission.flight.records import FlightEvent

    lat0, lon0 = -35.0, 149.0
    north = lambda m: lat0 + m / M_PER_DEG                           # noqa: E731
    east = lambda m: lon0 + m / (M_PER_DEG * math.cos(math.radians(lat0)))  # noqa: E731
    item = lambda lat, lon: NS(command=16, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=50.0)  # noqa: E731
    mission = NS(items=[item(lat0, lon0), item(lat0, lon0), item(north(100.0), lon0)])
    t = np.linspace(0.0, 10.0, 51)                                   # 10 wall s, 10 m north a s
    est = [(ti, north(10 * ti), east(5.0), 50.0 + ti) for ti in t]   # the estimate 5 m east
    truth = [(ti, north(10 * ti), east(-3.0 if ti > 6 else 0.0)) for ti in t]
    events = [FlightEvent(2.0, "ATTACK", seq=2), FlightEvent(4.5, "DETECTED", seq=2)]
    host = NS(events=events, positions=est, mission=mission, now=lambda: 10.0, clock_rate=2.0)
    d = NS(missed=False, seq=2, t=0.0)
    cm = Relay(measure=True)
    cm.switches = [(1.0, True), (7.0, False)]
    cm.truth = truth
    m = cm.stage_fields(d, host)
    assert set(m) == set(COST_COMPONENTS)
    assert (m["attack_start"], m["detected_at"], m["attack_end"]) == (2.0, 4.5, 4.5)
    assert m["detection_latency"] == pytest.approx(5.0)             # 2.5 wall s at x2
    assert m["undetected_seconds"] == pytest.approx(5.0)
    assert m["on_seconds"] == pytest.approx(12.0) and m["duration"] == pytest.approx(20.0)
    assert m["cross_track"] == pytest.approx(3.0, abs=0.05)          # the truth, not the estimate
    assert m["position_error"] == pytest.approx(8.0, abs=0.05)
    assert m["climb"] == pytest.approx(10.0) and m["distance"] == pytest.approx(100.0, abs=7.0)
    assert Relay().stage_fields(d, host) == {}                      # the default: as before
    assert cm.stage_fields(NS(missed=True, seq=2, t=0.0), host) == {}
