"""``secure-route replay`` as users call it: tlog -> recording, --summary, --screenshot, the
viewer (loopback only, ended with us), and one-line errors with exit code 2 for bad files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

try:
    from test_tlog import latency_agrees, record_bounds
except ImportError:  # pragma: no cover
    from tests.test_tlog import latency_agrees, record_bounds

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"
COMPARED = ("path_index", "edge", "edge_index", "stage", "seq", "detections",
            "defend_probability", "defend", "stopped", "source", "command", "ack", "attempts",
            "release", "release_ack", "closed", "attack", "detected", "cost", "note", "missed",
            "confirmed")


def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def one_line_error(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("secure-route: error: "), r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    rrd, tlog = tmp / "fly.rrd", tmp / "fly.tlog"
    r = run_cli("fly", SIMPLE, "--seed", 3, "--speedup", 100, "--rrd", rrd, "--tlog", tlog,
                "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), rrd, tlog, tmp


def test_tlog_replay_gives_the_flight_fly_reported(flown):
    live, rrd, tlog, tmp = flown
    out = tmp / "from-tlog.rrd"
    r = run_cli("replay", tlog, "--roadmap", SIMPLE, "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["rrd"] == str(out) and out.exists()
    flight = got["flight"]
    assert flight["path"] == live["path"] and len(flight["stages"]) == len(live["stages"])
    for a, b in zip(live["stages"], flight["stages"]):
        for key in COMPARED:
            if isinstance(a[key], float):
                assert b[key] == pytest.approx(a[key], rel=1e-12), key
            else:
                assert b[key] == a[key], (a["seq"], key)
    # switch latencies (JSON null: none) within test_tlog.LATENCY_TOL (see there)
    for a, b in zip(live["stages"], flight["stages"]):
        assert (a["switch_latency"] is None) == (b["switch_latency"] is None), a["seq"]
        if a["switch_latency"] is not None:
            assert latency_agrees(SimpleNamespace(**a), SimpleNamespace(**b)), \
                (a["seq"], a["switch_latency"], b["switch_latency"])
    assert flight["cost"] == pytest.approx(live["cost"])
    assert flight["completed"] == live["completed"] and flight["backend"] == "tlog"
    # the text form says what it did in one line
    r = run_cli("replay", tlog, "--roadmap", SIMPLE, "-o", tmp / "again.rrd")
    assert r.returncode == 0 and r.stdout.count("\n") == 1
    assert f"{len(live['stages'])} stages" in r.stdout and "path S -> 1 -> T" in r.stdout


def test_summary_lists_the_entities(flown):
    _, rrd, _, _ = flown
    r = run_cli("replay", rrd, "--summary")
    assert r.returncode == 0, r.stderr
    for entity in ("/world/roadmap/nodes", "/world/roadmap/edges", "/world/vehicle",
                   "/map/vehicle", "/flight/switches", "/flight/countermeasure", "/flight/cost",
                   "/events", "/policy/S-1/defend"):
        assert entity in r.stdout, entity
    assert "flight_time" in r.stdout and "stage" in r.stdout
    j = json.loads(run_cli("replay", rrd, "--summary", "--json").stdout)
    assert {"/world/vehicle", "/flight/switches"} <= {e["path"] for e in j["summary"]["entities"]}
    assert j["summary"]["complete"] is True


def test_screenshot_writes_a_non_blank_png(flown):
    _, rrd, _, tmp = flown
    png = tmp / "flight.png"
    r = run_cli("replay", rrd, "--screenshot", png, "--size", "640x400", "--time", "stage=3")
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.shape == (400, 640, 3)
    assert img.std() > 10.0 and len(np.unique(img.reshape(-1, 3), axis=0)) > 100


@pytest.mark.parametrize("kind", ["rrd-cut", "rrd-garbage", "tlog-cut", "tlog-garbage",
                                  "tlog-empty", "missing"])
def test_bad_files_are_one_line_errors(flown, kind):
    _, rrd, tlog, tmp = flown
    src = {"rrd": rrd, "tlog": tlog}.get(kind.split("-")[0])
    bad = tmp / f"bad-{kind}.{kind.split('-')[0]}"
    if kind == "tlog-cut":       # inside a record (a log cut between two records is whole)
        data = Path(src).read_bytes()
        mid = next(x for x in record_bounds(data) if x >= len(data) * 2 // 3)
        bad.write_bytes(data[: mid + 8 + 3])
    elif kind.endswith("-cut"):
        data = Path(src).read_bytes()
        bad.write_bytes(data[: len(data) * 2 // 3 + 3])
    elif kind.endswith("-garbage"):
        bad.write_bytes((b"RRF2" if kind.startswith("rrd") else b"") + os.urandom(3000))
    elif kind == "tlog-empty":
        bad.write_bytes(b"")
    extra = ["--summary"] if kind.startswith("rrd") else ["-o", tmp / "never.rrd"]
    line = one_line_error(run_cli("replay", bad, *extra))
    assert str(bad) in line
    assert not (tmp / "never.rrd").exists()


def test_option_errors(flown):
    _, rrd, tlog, tmp = flown
    r = run_cli("replay", tlog)
    assert r.returncode == 2 and "-o OUT.rrd" in r.stderr
    r = run_cli("replay", rrd, "-o", tmp / "x.rrd")
    assert r.returncode == 2 and "telemetry log" in r.stderr
    r = run_cli("replay", rrd, "--screenshot", tmp / "x.png", "--time", "stage")
    assert r.returncode == 2 and "TIMELINE=VALUE" in r.stderr


def _listening(pid: int) -> list[str]:
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:
                out.append(f[1])
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_viewer_is_loopback_only_and_ends_with_the_command(flown):
    _, rrd, _, _ = flown
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(rrd),
                             "--headless"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    viewer = None
    try:
        line = proc.stdout.readline()
        assert "viewer pid" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        viewer = int(line.split("viewer pid ")[1].split()[0])
        port = int(line.split("127.0.0.1:")[1].split("/")[0])
        socks = []
        for _ in range(50):
            socks = _listening(viewer)
            if socks:
                break
            time.sleep(0.1)
        assert socks and all(s.split(":")[0] == "0100007F" for s in socks), socks
        assert f"0100007F:{port:04X}" in socks
        assert proc.poll() is None                       # it waits for the viewer
        proc.send_signal(signal.SIGTERM)                 # our command, by its PID
        assert proc.wait(timeout=20) == 130
        for _ in range(50):
            if not _alive(viewer):
                break
            time.sleep(0.1)
        assert not _alive(viewer), "the viewer outlived the replay command"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if viewer is not None and _alive(viewer):        # only the PID this test started
            os.kill(viewer, signal.SIGKILL)
