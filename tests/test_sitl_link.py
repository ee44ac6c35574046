"""Opt-in: issue 20 against real ArduCopter SITL, through a lossy and a cut link, with an
independent monitor on SITL's second serial port.

Enabled by ``SECURE_ROUTE_SITL=/path/to/arducopter`` (``SECURE_ROUTE_SITL_DEFAULTS``: its
``copter.parm``, default beside the binary). SITL listens on every interface, so these tests run
only in a network namespace that has nothing but loopback, e.g.::

    unshare --net sh -c 'ip link set lo up && SECURE_ROUTE_SITL=/opt/sitl/arducopter \\
        .venv/bin/python -m pytest -q tests/test_sitl_link.py'

Each test starts its own SITL (``-I0``, home at the roadmap's origin, ``RELAY1_FUNCTION 1`` /
``RELAY1_PIN 13`` so the relay exists, speed-up 5) in a fresh directory and ends it by its PID.
``fly`` reaches serial 0 (TCP 5760) through the loopback frame-dropping proxy
(``tests/frameproxy.py``); the monitor reads serial 1 (TCP 5762, its own channel and stream
rates) without loss and records the vehicle's MISSION_ITEM_REACHED and RELAY_STATUS in the
vehicle's time: the reference every claim of the record is checked against.
"""

from __future__ import annotations

import os
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil

from mission import fly
from mission.flight.stage_truth import SWITCH_ALLOWANCE
from planner.roadmap import load_roadmap
from planner.route import solve

try:
    from frameproxy import TcpFrameProxy
    from sitl import HOST, Monitor, Sitl as _Sitl, SitlError
except ImportError:  # pragma: no cover
    from tests.frameproxy import TcpFrameProxy
    from tests.sitl import HOST, Monitor, Sitl as _Sitl, SitlError

SITL = os.environ.get("SECURE_ROUTE_SITL")
pytestmark = [pytest.mark.skipif(not SITL, reason="opt-in: set SECURE_ROUTE_SITL=/path/to/arducopter"),
              pytest.mark.timeout(600)]
SIMPLE = Path(__file__).resolve().parents[1] / "missions" / "simple.json"
SPEEDUP = 5.0


def Sitl(home: tuple, extra: dict | None = None):
    """The opt-in SITL at the test speed-up; a clear failure outside a loopback-only namespace."""
    try:
        return _Sitl(SITL, home, extra, speedup=SPEEDUP)
    except SitlError as exc:
        pytest.fail(str(exc))


@pytest.fixture(scope="module")
def route():
    return solve(load_roadmap(str(SIMPLE)))


def _home(rm):
    return (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))


def test_upload_and_flight_at_30_percent_frame_loss(route):
    """Five verified uploads and a completed flight through 30 % frame loss both ways; no stage
    is called confirmed against what the monitor saw."""
    from mission.link.connection import open_link
    from mission.link.items import build_mission
    from mission.link.mission_transfer import upload

    rm = route.roadmap
    sitl = Sitl(_home(rm))
    mon = None
    try:
        with TcpFrameProxy(5760, drop=0.3, seed=4) as proxy:
            link = open_link(proxy.url, heartbeat_timeout=60)
            mon = Monitor()
            link.wait_ready(60)
            mission = build_mission(rm, route.sample(__import__("numpy").random.default_rng(1)),
                                    end="land")
            for _ in range(5):
                res = upload(link, mission, verify=True)
                assert res.verified, res.message
            link.close()
            time.sleep(1.0)             # serial 0 serves the next client once this one is gone
            r = fly(rm, route=route, connect=proxy.url, seed=1, timeout=400)
        assert r.completed, r.message
        assert mon.audit(r)["bad"] == []
        assert all(d.confirmed is not None or d.missed or "no output report" in d.note
                   for d in r.stages)
    finally:
        if mon is not None:
            mon.close()
        sitl.close()


def test_cut_from_the_third_stage_to_landing_is_completed(route):
    """The link cut from the 3rd stage until after the landing: the record is completed, the
    unseen stages missed, and the flight exits as completed."""
    rm = route.roadmap
    sitl = Sitl(_home(rm))
    mon = None
    try:
        with TcpFrameProxy(5760, seed=1) as proxy:
            class Cut:
                done = False

                def on_stage(self, d):
                    if d.seq == 4 and not self.done:
                        self.done = True
                        t = threading.Timer(0.1, proxy.cut_for, (60.0,))
                        t.daemon = True
                        t.start()

                def on_event(self, ev):
                    pass

            def start_monitor():
                nonlocal mon
                time.sleep(2.0)
                mon = Monitor()

            threading.Thread(target=start_monitor, daemon=True).start()
            r = fly(rm, route=route, connect=proxy.url, seed=1, observer=Cut(), timeout=400)
        assert r.completed, r.message
        assert "landed at the goal" in r.message
        assert r.missed and all(d.confirmed is None for d in r.stages if d.missed)
        if mon is not None:
            assert mon.audit(r)["bad"] == []
    finally:
        if mon is not None:
            mon.close()
        sitl.close()


def test_gnss_crosscheck_reboots_sitl_for_the_second_receiver(route):
    """No second receiver at boot: one reboot, then the sortie flies (no 90 s arming loop)."""
    rm = route.roadmap
    sitl = Sitl(_home(rm), {"SIM_GPS2_ENABLE": 0, "GPS2_TYPE": 0})
    try:
        t0 = time.monotonic()
        r = fly(rm, route=route, connect=f"tcp:{HOST}:5760", seed=1,
                countermeasure="gnss-crosscheck", timeout=400)
        assert r.completed, r.message
        assert [e.kind for e in r.events].count("REBOOT") == 1
        assert time.monotonic() - t0 < 300
    finally:
        sitl.close()
