"""`secure-route upload | download | export | sim` as users run them (subprocesses, loopback)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavwp  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"


def cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sim():
    """`secure-route sim` in a subprocess on a free loopback port; stopped by its PID."""
    procs = []

    def start(*extra):
        port = free_udp_port()
        p = subprocess.Popen([sys.executable, "-m", "mission.cli", "sim", "--listen",
                              f"udpin:127.0.0.1:{port}", *map(str, extra)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        line = p.stderr.readline()  # the vehicle announces itself once it listens
        assert "connect with" in line, line
        return f"udpout:127.0.0.1:{port}"

    yield start
    for p in procs:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def test_upload_embedded_vehicle_json_contract():
    r = cli("upload", SIMPLE, "--seed", "3", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"path", "items", "verified", "seconds", "autopilot"} <= set(out)
    assert out["verified"] is True and out["autopilot"] == "ardupilot"
    plan = json.loads(cli("plan", SIMPLE, "--seed", "3", "--json").stdout)
    assert out["path"] == plan["sample"]  # one seed names one path everywhere
    stages = {tuple(map(str, (e["from"], e["to"]))): e["stages"] for e in plan["edges"]}
    flown = sum(stages.get((str(u), str(v)), stages.get((str(v), str(u)), 0))
                for u, v in zip(out["path"], out["path"][1:]))
    assert out["items"] == 1 + 1 + flown + 1  # home, takeoff, one waypoint per stage, land


def test_upload_px4_and_mavsdk_backend_and_bake():
    px4 = json.loads(cli("upload", SIMPLE, "--seed", "3", "--json", "--autopilot", "px4").stdout)
    ap = json.loads(cli("upload", SIMPLE, "--seed", "3", "--json").stdout)
    assert px4["verified"] and px4["autopilot"] == "px4"
    assert px4["items"] == ap["items"] - 1  # no home item on PX4
    baked = cli("upload", SIMPLE, "--seed", "3", "--json", "--backend", "mavsdk", "--bake")
    assert baked.returncode == 0, baked.stderr
    b = json.loads(baked.stdout)
    assert b["verified"] and b["backend"] == "mavsdk" and b["items"] > ap["items"]


def test_sim_upload_download_roundtrip_and_no_space(sim, tmp_path):
    url = sim("--capacity", "12")
    r = cli("upload", SIMPLE, "--seed", "3", "--connect", url, "--json")
    assert r.returncode == 0, r.stderr
    n = json.loads(r.stdout)["items"]
    out = tmp_path / "m.waypoints"
    d = cli("download", "--connect", url, "-o", out, "--json")
    assert d.returncode == 0, d.stderr
    assert json.loads(d.stdout)["count"] == n
    wp = mavwp.MAVWPLoader()
    assert wp.load(str(out)) == n
    # a baked mission does not fit in 12 items: refused with the vehicle's reason, old one kept
    r = cli("upload", SIMPLE, "--seed", "3", "--bake", "--connect", url)
    assert r.returncode != 0
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "NO_SPACE" in err[0] and "Traceback" not in r.stderr
    d = cli("download", "--connect", url, "--json")
    assert json.loads(d.stdout)["count"] == n


def test_export_plan_and_wpl(tmp_path):
    plan = tmp_path / "a.plan"
    r = cli("export", SIMPLE, "--seed", "5", "--format", "plan", "-o", plan, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(plan.read_text())
    assert data["fileType"] == "Plan"
    n_plan = len(data["mission"]["items"])
    wpl = tmp_path / "a.waypoints"
    r = cli("export", SIMPLE, "--seed", "5", "--format", "wpl", "-o", wpl)
    assert r.returncode == 0, r.stderr
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(wpl))
    assert n == n_plan + 1  # line 0 of a WPL file is home; the .plan keeps it apart
    assert f"{n} items written" in r.stdout


def test_no_heartbeat_is_a_clear_error_within_the_timeout():
    t = time.monotonic()
    r = cli("download", "--connect", f"udpout:127.0.0.1:{free_udp_port()}")
    assert time.monotonic() - t < 15
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1 and "heartbeat" in lines[0]


def test_bad_connect_url_and_bad_roadmap(tmp_path):
    r = cli("upload", SIMPLE, "--connect", "bogus://x")
    assert r.returncode != 0 and "Traceback" not in r.stderr and "bogus" in r.stderr
    f = tmp_path / "bad.json"
    f.write_text("{")
    r = cli("export", f, "-o", tmp_path / "x.plan")
    assert r.returncode == 2 and str(f) in r.stderr
    assert not (tmp_path / "x.plan").exists()
