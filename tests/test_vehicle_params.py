"""Tests of the parameter protocol and the simulated GPS glitch (mission/vehicle_params.py).

The client is raw pymavlink written here. Expected values come from the MAVLink parameter
protocol spec, ArduPilot SITL's / PX4's parameter names (the brief), the vehicle's own options
(speedup, cruise speed: inputs, not outputs) and numpy's float32 rounding, never from the
parameter server itself.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import math
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import test_vehicle
from mission.vehicle.sim import Vehicle
from mission.vehicle.params import ParamServer, param_name

pytestmark = pytest.mark.timeout(60)

REAL32 = 9
FAST = dict(boot_seconds=0.05, prearm_seconds=0.05)
NEW = ("SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y", "SIM_GPS1_GLTCH_Z")
OLD = ("SIM_GPS_GLITCH_X", "SIM_GPS_GLITCH_Y", "SIM_GPS_GLITCH_Z")


class Gcs(test_vehicle.Gcs):
    """tests/test_vehicle.py's ground station, plus the parameter list."""

    def list_params(self) -> dict[int, tuple[str, float, int, int]]:
        """index -> (name, value, type, count), until every index 0..count-1 is seen."""
        self.c.mav.param_request_list_send(1, 1)
        seen: dict[int, tuple[str, float, int, int]] = {}
        count = None
        while count is None or len(seen) < count:
            m = self.recv("PARAM_VALUE", 2.0)
            assert m is not None, f"list stopped after {len(seen)} of {count}"
            count = m.param_count if count is None else count
            assert m.param_count == count
            assert m.param_index not in seen, f"index {m.param_index} sent twice"
            seen[m.param_index] = (param_name(m.param_id), m.param_value, m.param_type,
                                   m.param_count)
        return seen

    def read(self, name: str | None = None, index: int = -1, timeout: float = 2.0):
        ident = (name or "").encode()
        self.c.mav.param_request_read_send(1, 1, ident, index)
        return self.recv("PARAM_VALUE", timeout)

    def set(self, name: str, value: float, timeout: float = 2.0):
        self.c.mav.param_set_send(1, 1, name.encode(), value, REAL32)
        return self.recv("PARAM_VALUE", timeout, lambda m: param_name(m.param_id) == name)

    def position(self, cond=None):
        return self.recv("GLOBAL_POSITION_INT", 2.0, cond)

    def close(self) -> None:
        self.c.close()


@contextmanager
def running(**kw):
    v = Vehicle("udpin:127.0.0.1:0", speedup=5, **{**FAST, **kw}).start()
    g = None
    try:
        assert v.wait(lambda s: s.system_status >= 3, 3.0)
        g = Gcs(v.connect_url)
        ack = g.command(511, 33, 50_000)  # positions at 20 Hz: ArduCopter sends none unasked
        assert ack is not None and ack.result == 0
        yield v, g
    finally:
        if g is not None:
            g.close()
        v.stop()
    assert v.errors == []


def f32(x: float) -> float:
    return float(np.float32(x))


# ------------------------------------------------------------------------------------ tests
def test_list_read_by_name_and_index_ardupilot():
    with running(cruise_speed=7.5, climb_speed=2.5) as (v, g):
        listed = g.list_params()
        count = len(listed)
        assert sorted(listed) == list(range(count))
        names = {n for n, *_ in listed.values()}
        assert set(NEW) <= names and not names & set(OLD)
        assert {"SIM_SPEEDUP", "WPNAV_SPEED"} <= names
        assert all(t == REAL32 and c == count for _, _, t, c in listed.values())
        by_name = {n: (i, val) for i, (n, val, _, _) in listed.items()}
        assert by_name["SIM_SPEEDUP"][1] == f32(5.0)
        assert by_name["WPNAV_SPEED"][1] == f32(750.0)  # cm/s
        assert all(by_name[n][1] == 0.0 for n in NEW)
        assert v.params == {n: val for n, (_, val) in by_name.items()}
        # read by name: param_index -1 -> the listed index
        m = g.read("WPNAV_SPEED")
        assert param_name(m.param_id) == "WPNAV_SPEED"
        assert m.param_index == by_name["WPNAV_SPEED"][0] and m.param_count == count
        # read by index: every index gives the listed name and value
        for i in (0, count - 1, by_name["SIM_GPS1_GLTCH_Z"][0]):
            m = g.read(index=i)
            assert (m.param_index, param_name(m.param_id), m.param_value) == (i, *listed[i][:2])


def test_glitch_offsets_reported_position_not_truth():
    with running() as (v, g):
        home_lat, home_lon, home_alt = v.autopilot.home
        before = g.position()
        assert abs(before.lat - home_lat * 1e7) <= 1 and abs(before.lon - home_lon * 1e7) <= 1

        echo = g.set("SIM_GPS1_GLTCH_X", 1e-3)
        assert echo is not None and echo.param_value == f32(1e-3) and echo.param_type == REAL32
        assert echo.param_index == list(v.params).index("SIM_GPS1_GLTCH_X")
        m = g.position(lambda m: m.lat != before.lat)
        assert m is not None
        truth = v.state()
        assert abs(truth.lat - home_lat) < 1e-9 and abs(truth.lon - home_lon) < 1e-9
        assert 9000 <= m.lat - truth.lat * 1e7 <= 11000  # 1e-3 deg = 1e4 units, +-10 %
        assert abs(m.lon - truth.lon * 1e7) <= 1

        assert g.set("SIM_GPS1_GLTCH_Y", -2e-3).param_value == f32(-2e-3)
        assert g.set("SIM_GPS1_GLTCH_Z", 7.0).param_value == 7.0
        m = g.position(lambda m: abs(m.alt - before.alt - 7000) <= 2)
        assert m is not None
        assert -22000 <= m.lon - home_lon * 1e7 <= -18000
        assert abs(m.relative_alt - before.relative_alt - 7000) <= 2
        assert abs(v.state().alt - home_alt) < 1e-6  # truth unchanged

        for n in NEW:
            assert g.set(n, 0.0).param_value == 0.0
        m = g.position(lambda m: m.alt == before.alt and m.lon == before.lon)
        assert m is not None and abs(m.lat - before.lat) <= 1

        log = v.param_log
        assert [(n, val) for _, n, val in log] == [
            ("SIM_GPS1_GLTCH_X", f32(1e-3)), ("SIM_GPS1_GLTCH_Y", f32(-2e-3)),
            ("SIM_GPS1_GLTCH_Z", 7.0), *[(n, 0.0) for n in NEW]]
        assert all(b[0] >= a[0] for a, b in zip(log, log[1:]))
        events = [e for e in v.event_log if e.kind == "PARAM"]
        assert [e.text for e in events] == ["SIM_GPS1_GLTCH_X=0.001", "SIM_GPS1_GLTCH_Y=-0.002",
                                            "SIM_GPS1_GLTCH_Z=7", "SIM_GPS1_GLTCH_X=0",
                                            "SIM_GPS1_GLTCH_Y=0", "SIM_GPS1_GLTCH_Z=0"]
        assert all(abs(e.lat - home_lat) < 1e-9 for e in events)  # true position
        assert [e.sim_time for e in events] == [t for t, _, _ in log]


def test_unknown_names_bad_index_and_nan_get_no_answer():
    with running() as (v, g):
        before = v.params
        assert g.set("NO_SUCH_PARAM", 1.0, timeout=0.5) is None
        assert g.read("NO_SUCH_PARAM", timeout=0.5) is None
        assert g.read(index=len(before), timeout=0.5) is None
        assert g.set("SIM_GPS1_GLTCH_X", math.nan, timeout=0.5) is None
        assert v.params == before and v.param_log == []
        assert g.read("SIM_SPEEDUP") is not None  # still answering


def test_legacy_glitch_names():
    with running(legacy_glitch_names=True) as (v, g):
        names = {n for n, *_ in g.list_params().values()}
        assert set(OLD) <= names and not names & set(NEW)
        assert g.set("SIM_GPS1_GLTCH_Y", 1e-3, timeout=0.5) is None
        home_lon = v.autopilot.home[1]
        assert g.set("SIM_GPS_GLITCH_Y", 1e-3).param_value == f32(1e-3)
        m = g.position(lambda m: abs(m.lon - home_lon * 1e7) > 100)
        assert m is not None and 9000 <= m.lon - v.state().lon * 1e7 <= 11000
        assert [e.text for e in v.event_log if e.kind == "PARAM"] == ["SIM_GPS_GLITCH_Y=0.001"]


def test_px4_has_no_glitch_params():
    with running(autopilot="px4", cruise_speed=8.0) as (v, g):
        listed = g.list_params()
        names = {n for n, *_ in listed.values()}
        assert not any(n.startswith("SIM_GPS") for n in names)
        assert "MPC_XY_CRUISE" in names
        assert [val for n, val, *_ in listed.values() if n == "MPC_XY_CRUISE"] == [8.0]
        for n in NEW + OLD:
            assert g.set(n, 1e-3, timeout=0.3) is None
        home_lat = v.autopilot.home[0]
        m = g.position()
        assert abs(m.lat - home_lat * 1e7) <= 1
        assert g.set("MPC_XY_CRUISE", 12.0).param_value == 12.0
        assert v.params["MPC_XY_CRUISE"] == 12.0


def test_param_name_str_bytes_and_nuls():
    assert param_name(b"SIM_GPS1_GLTCH_X") == "SIM_GPS1_GLTCH_X"
    assert param_name(b"WPNAV_SPEED\0\0\0\0\0") == "WPNAV_SPEED"
    assert param_name("WPNAV_SPEED\x00\x00") == "WPNAV_SPEED"
    assert param_name("A" * 20) == "A" * 16


class _Ap:
    class p:
        name = "ardupilot"

    class kin:
        class limits:
            horizontal, vertical = 10.0, 3.0

    sim_time = 0.0

    def event(self, *a):
        pass


class _V:
    autopilot = _Ap()
    speedup = 1.0


@settings(max_examples=60, deadline=None)
@given(lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-500, 9000),
       x=st.floats(-1e6, 1e6), y=st.floats(-1e6, 1e6), z=st.floats(-1e9, 1e9))
def test_reported_position_stays_in_mavlink_range(lat, lon, alt, x, y, z):
    ps = ParamServer(_V())
    for n, val in zip(NEW, (x, y, z)):
        ps.set(n, val)
    rlat, rlon, ralt, rrel = ps.reported(lat, lon, alt, alt - 100.0)
    assert -90 <= rlat <= 90 and -180 <= rlon < 180
    for value, scale in ((rlat, 1e7), (rlon, 1e7), (ralt, 1e3), (rrel, 1e3)):
        assert abs(int(round(value * scale))) < 2**31
    gx = float(np.float32(x))
    if abs(lat + gx) < 90:
        assert math.isclose(rlat, lat + gx, rel_tol=0, abs_tol=1e-9 * max(1.0, abs(gx)))

