"""Fuzzing the readers of user files: no input may end in "internal error", a traceback, a native
abort or a hang (issue 12, "Bad input found by fuzzing").

- roadmaps: random mutations of the shipped ``missions/*.json`` (values replaced by huge
  integers, non-finite floats, strings, nulls, nested or deeply nested lists, keys deleted or
  added), in memory and as files; an accepted roadmap is solved and its result encoded as JSON;
- batch files: mutations of the shipped ``missions/batch-*.toml``, random batch structures and
  byte damage of the TOML text;
- ``.plan`` (``tests/data/plans``) and WPL files: value mutations and byte damage;
- a real ``.tlog`` and ``.rrd`` (``fly --rrd --tlog`` of ``missions/simple.json``, recorded once
  per session) with bytes flipped, timestamps damaged or the file cut short, through the CLI in a
  child process: exit 0 or 2, at most one line on stderr, no signal, no hang.

Examples are derandomized (the same cases in every run) and few for the CLI cases. Each CLI case
is its own ``python -m mission.cli`` process, forked from a server that imported the CLI's
modules once (tests/cli_forks.py): ~0.2-0.9 s a case instead of ~1-1.5 s.
"""

from __future__ import annotations

import copy
import io
import json
import subprocess
import sys
import tomllib
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from mission.batch.files import load_batch, parse_batch
from mission.batch.schema import (JOB_KEYS, MAX_JOBS, MAX_NODES, MAX_RUNS, MAX_SPEEDUP,
                                  TOP_KEYS as BATCH_TOP_KEYS)
from mission.cli.app import main
from mission.link.files import load_plan, read_wpl
from planner.errors import BatchError, MissionError, RoadmapError, SecureRouteError
from planner.jsonio import dumps
from planner.roadmap import load_roadmap, roadmap_from_dict
from planner.roadmap_schema import EDGE_KEYS, MAX_INT, MAX_STAGES, NODE_KEYS, TOP_KEYS
from planner.route import solve
from replay import rrd_guard
from replay.errors import ReplayError
from replay.summary import summarize_rrd

try:
    from cli_forks import CliForks
except ImportError:  # pragma: no cover
    from tests.cli_forks import CliForks

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
SIMPLE = MISSIONS / "simple.json"
ROADMAPS = [json.loads(p.read_text()) for p in sorted(MISSIONS.glob("*.json"))]
SIMPLE_DOC = json.loads(SIMPLE.read_text())
BATCH_FILES = sorted(MISSIONS.glob("batch-*.toml"))
PLANS = sorted((ROOT / "tests" / "data" / "plans").glob("*.plan"))

FAST = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))
CLI_CASES = settings(max_examples=10, deadline=None, derandomize=True, database=None,
                     suppress_health_check=list(HealthCheck))

HUGE = st.sampled_from([10**30, 2**63, -2**63 - 1, 2**64, 10**400, -10**400, 2**31, -2**31 - 1,
                        MAX_STAGES + 1, MAX_INT + 1])
LEAF = st.one_of(st.none(), st.booleans(), st.integers(), HUGE, st.text(max_size=6),
                 st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([1e308, -1e308, 5e-324, 0.0, -0.0]))
VALUE = st.one_of(
    st.recursive(LEAF, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                              st.dictionaries(st.text(max_size=4), kids,
                                                              max_size=3)), max_leaves=10),
    st.integers(50, 1200).map(lambda depth: _nested(depth)))


def _nested(depth: int) -> list:
    v: list = []
    for _ in range(depth):
        v = [v]
    return v


def _paths(obj, prefix=()):
    """Every path (tuple of keys/indices) into a JSON-like value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


def _mutate(data, doc, known: dict[str, tuple]):
    """1-3 mutations of ``doc`` in place: replace a value, delete a key, or set a known key
    (``known``: where -> keys, where being "" for the top level or a list key such as "nodes")."""
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        op = data.draw(st.sampled_from(["replace", "delete", "set"]), label="op")
        if op == "set":
            where = data.draw(st.sampled_from(sorted(known)), label="where")
            target = doc if where == "" else doc.get(where)
            if isinstance(target, list) and target and isinstance(target[0], dict):
                target = target[data.draw(st.integers(0, len(target) - 1))]
            if isinstance(target, dict):
                target[data.draw(st.sampled_from(known[where]), label="key")] = data.draw(VALUE)
            continue
        paths = list(_paths(doc))
        if not paths:
            return
        path = data.draw(st.sampled_from(paths), label="path")
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        if op == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = data.draw(VALUE, label="value")


def _damage(data, raw: bytes, *, stamps: list[int] | None = None) -> bytes:
    """Bytes flipped, a range zeroed, timestamp bytes changed (``stamps``: record offsets of a
    tlog) and/or the file cut short."""
    b = bytearray(raw)
    kinds = ["flip", "zero", "cut", "flip+cut"] + (["stamp", "stamp"] if stamps else [])
    kind = data.draw(st.sampled_from(kinds), label="damage")
    if "flip" in kind:
        for _ in range(data.draw(st.integers(1, 4))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
    if kind == "zero":
        i = data.draw(st.integers(0, len(b) - 1))
        n = data.draw(st.integers(1, 256))
        b[i:i + n] = bytes(len(b[i:i + n]))
    if kind == "stamp":
        for _ in range(data.draw(st.integers(1, 2))):
            off = data.draw(st.sampled_from(stamps)) + data.draw(st.integers(0, 7))
            b[off] = data.draw(st.integers(0, 255))
    if "cut" in kind:
        b = b[:data.draw(st.integers(0, len(b) - 1))]
    return bytes(b)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """One folder for the files the hypothesis examples write (each overwrites the last)."""
    return tmp_path_factory.mktemp("fuzz")


def _one_line(exc: SecureRouteError, path: str, code: int = 2) -> None:
    msg = str(exc)
    assert "\n" not in msg and msg.startswith(path), msg
    assert exc.exit_code == code


# --- roadmaps -----------------------------------------------------------------------------------

ROADMAP_KEYS = {"": TOP_KEYS, "nodes": NODE_KEYS, "edges": EDGE_KEYS}


def _check_roadmap(doc, path: str = "m.json"):
    """A RoadmapError of one line naming the file, or a roadmap whose numbers are in range."""
    try:
        r = roadmap_from_dict(doc, path=path)
    except RoadmapError as exc:
        _one_line(exc, path)
        return None
    assert 1 <= r.detections <= MAX_STAGES and 1 <= r.attack_budget <= MAX_INT
    assert ((r.stages >= 1) & (r.stages <= MAX_STAGES)).all()
    assert all(-MAX_INT <= i <= MAX_INT for i in r.node_ids if type(i) is int)
    assert np.isfinite(r.east).all() and np.isfinite(r.north).all() and np.isfinite(r.alt).all()
    return r


@FAST
@given(st.data())
def test_mutated_roadmaps_are_roadmaps_or_one_line_errors(data):
    doc = copy.deepcopy(data.draw(st.sampled_from(ROADMAPS), label="roadmap"))
    _mutate(data, doc, ROADMAP_KEYS)
    r = _check_roadmap(doc)
    if r is not None and r.stages.max() <= 50 and r.detections <= 50 and len(r.tail) <= 60:
        try:
            route = solve(r)
        except SecureRouteError:
            return
        json.loads(dumps(route.to_dict()))         # the --json encoder takes every value


@pytest.mark.parametrize("where,value,field", [
    ("stages", 10**30, "edges[0].stages"), ("stages", 2**63, "edges[0].stages"),
    ("stages", -2**63 - 1, "edges[0].stages"), ("detections", 10**30, "detections"),
    ("detections", 2**31, "detections"), ("attack_budget", 2**63, "attack_budget"),
    ("altitude", 10**400, "altitude"), ("lat", 10**400, "nodes[0].lat"),
    ("id", 2**63, "nodes[1].id"), ("stage_cost", [[2**63, 10**400], [1, 2]], "stage_cost"),
    ("altitude", _nested(1000), "altitude"), ("edge_cost", _nested(1000), "edges[0].stage_cost"),
])
def test_huge_and_nested_values_name_their_field(tmp_path, capsys, where, value, field):
    doc = copy.deepcopy(SIMPLE_DOC)
    if where == "stages":
        doc["edges"][0]["stages"] = value
    elif where == "edge_cost":
        doc["edges"][0]["stage_cost"] = value
    elif where == "lat":
        doc["nodes"][0]["lat"] = value
    elif where == "id":
        doc["nodes"][1]["id"] = value
        doc["edges"][0]["to"] = doc["edges"][1]["from"] = value
    else:
        doc[where] = value
    with pytest.raises(RoadmapError) as info:
        roadmap_from_dict(doc, path="m.json")
    assert info.value.field == field and "\n" not in str(info.value)
    f = tmp_path / "huge.json"
    try:
        f.write_text(json.dumps(doc))
    except RecursionError:            # json.dumps cannot write it: the in-memory case above
        return
    assert main(["plan", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and "internal error" not in err[0]


@FAST
@given(st.data())
def test_damaged_roadmap_files_are_one_line_errors(scratch, data):
    raw = SIMPLE.read_bytes()
    f = scratch / "damaged.json"
    f.write_bytes(_damage(data, raw))
    try:
        load_roadmap(f)
    except RoadmapError as exc:
        _one_line(exc, str(f))


# --- batch files --------------------------------------------------------------------------------

BATCHES = [tomllib.loads(p.read_text()) for p in BATCH_FILES]
BATCH_KEYS = {"": BATCH_TOP_KEYS + ("defaults",), "job": JOB_KEYS, "defaults": JOB_KEYS}
_LIMITS = {"runs": MAX_RUNS, "repeat": MAX_JOBS, "detections": MAX_STAGES, "speedup": MAX_SPEEDUP,
           "attack_budget": MAX_INT}


def _check_batch(doc, path: str, base_dir: Path) -> None:
    try:
        jobs = parse_batch(doc, path=path, base_dir=base_dir)
    except BatchError as exc:
        _one_line(exc, path)
        return
    assert 0 < len(jobs) <= MAX_JOBS
    for j in jobs:
        for key, limit in _LIMITS.items():
            assert j.params.get(key, 1) <= limit, (key, j.params[key])
        assert j.params.get("generate", {}).get("n", 2) <= MAX_NODES
        st_ = j.params.get("stages", 1)
        assert all(1 <= k <= MAX_STAGES for k in (st_.values() if isinstance(st_, dict) else [st_]))


@FAST
@given(st.data())
def test_mutated_batches_are_jobs_or_one_line_errors(scratch, data):
    doc = copy.deepcopy(data.draw(st.sampled_from(BATCHES), label="batch"))
    _mutate(data, doc, BATCH_KEYS)
    _check_batch(doc, "b.toml", scratch)


JOB_TABLE = st.dictionaries(st.sampled_from(JOB_KEYS), VALUE, max_size=5)


@FAST
@given(st.fixed_dictionaries({}, optional={"defaults": JOB_TABLE, "name": VALUE,
                                           "job": st.one_of(st.lists(JOB_TABLE, max_size=3),
                                                            VALUE)}))
def test_random_batch_structures_are_jobs_or_one_line_errors(scratch, doc):
    _check_batch(doc, "b.toml", scratch)


@FAST
@given(st.data())
def test_damaged_batch_files_are_one_line_errors(scratch, data):
    src = data.draw(st.sampled_from(BATCH_FILES), label="file")
    f = scratch / src.name
    f.write_bytes(_damage(data, src.read_bytes()))
    try:
        load_batch(f)
    except BatchError as exc:
        _one_line(exc, str(f))


# --- .plan and WPL ------------------------------------------------------------------------------

PLAN_DOCS = [json.loads(p.read_text()) for p in PLANS]


def _check_items(items) -> None:
    for it in items:
        assert abs(it.x) < 2**31 and abs(it.y) < 2**31
        assert 0 <= it.command <= 0xFFFF and 0 <= it.frame <= 0xFF


def _check_plan(f: Path) -> None:
    for home_item in (False, True):
        try:
            _check_items(load_plan(f, home_item=home_item).items)
        except MissionError as exc:
            _one_line(exc, str(f))


@FAST
@given(st.data())
def test_mutated_and_damaged_plans_are_plans_or_one_line_errors(scratch, data):
    i = data.draw(st.integers(0, len(PLANS) - 1), label="plan")
    doc = copy.deepcopy(PLAN_DOCS[i])
    _mutate(data, doc, {"": ("version", "fileType", "geoFence", "rallyPoints")})
    f = scratch / "m.plan"
    try:
        f.write_text(json.dumps(doc))
    except RecursionError:
        return
    _check_plan(f)
    f.write_bytes(_damage(data, PLANS[i].read_bytes()))
    _check_plan(f)


@pytest.fixture(scope="module")
def wpl(tmp_path_factory) -> bytes:
    f = tmp_path_factory.mktemp("wpl") / "simple.waypoints"
    with redirect_stdout(io.StringIO()):
        assert main(["export", str(SIMPLE), "--seed", "1", "--format", "wpl", "-o", str(f)]) == 0
    assert len(read_wpl(f)) > 3
    return f.read_bytes()


TOKENS = st.sampled_from(["nan", "inf", "-inf", "1e400", "9" * 30, "-1", "1e30", "x", "", "0x10",
                          "65536", "256", "-2147483649", "1" * 5000])


@FAST
@given(data=st.data())
def test_mutated_and_damaged_wpl_files_are_missions_or_one_line_errors(scratch, wpl, data):
    lines = wpl.decode().split("\n")
    for _ in range(data.draw(st.integers(1, 3))):
        n = data.draw(st.integers(0, len(lines) - 1))
        cols = lines[n].split("\t")
        cols[data.draw(st.integers(0, len(cols) - 1))] = data.draw(TOKENS)
        lines[n] = "\t".join(cols)
    raw = "\n".join(lines).encode()
    if data.draw(st.booleans()):
        raw = _damage(data, raw)
    f = scratch / "m.waypoints"
    f.write_bytes(raw)
    for home_item in (False, True):
        try:
            _check_items(read_wpl(f, home_item=home_item))
        except MissionError as exc:
            _one_line(exc, str(f))


# --- recordings through the CLI -----------------------------------------------------------------

def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, errors="replace", timeout=timeout)


def _record_offsets(data: bytes) -> list[int]:
    """Byte offsets of the records of a tlog (8-byte timestamp + MAVLink 1/2 packet)."""
    out, off = [], 0
    while off + 10 <= len(data):
        out.append(off)
        if data[off + 8] == 0xFD:
            off += 8 + 12 + data[off + 9] + (13 if data[off + 10] & 1 else 0)
        else:
            off += 8 + 8 + data[off + 9]
    return out


#: what ``replay FLIGHT.tlog --roadmap R -o FILE.rrd`` and ``replay FILE.rrd --summary`` import
TLOG_MODULES = ("mission.cli.app", "mission.cli.replay", "replay.tlog", "replay.flight",
                "planner.route", "planner.maxflow")
SUMMARY_MODULES = ("mission.cli.app", "mission.cli.replay", "replay.summary", "replay.rrd_guard")


@pytest.fixture(scope="module")
def tlog_cli():
    """``python -m mission.cli`` for tlog replays: one forked process a call (run_cli's result).
    Asked for before ``flown``: the server imports while the flight is flown."""
    forks = CliForks(ROOT, TLOG_MODULES).start()
    yield forks.run
    forks.close()


@pytest.fixture(scope="module")
def summary_cli():
    """``python -m mission.cli`` for rrd summaries: one forked process a call."""
    forks = CliForks(ROOT, SUMMARY_MODULES).start()
    yield forks.run
    forks.close()


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A real flight of missions/simple.json on the embedded vehicle: its .rrd and .tlog."""
    tmp = tmp_path_factory.mktemp("flown")
    rrd, tlog = tmp / "fly.rrd", tmp / "fly.tlog"
    r = run_cli("fly", SIMPLE, "--seed", 3, "--speedup", 100, "--rrd", rrd, "--tlog", tlog)
    assert r.returncode == 0, r.stderr
    return rrd, tlog, tmp


def assert_clean_end(r, bad: Path, out: Path | None = None) -> None:
    """Exit 0 or 2 (no signal), at most one line on stderr; on 2 our one line naming the file
    and nothing written."""
    text = r.stderr + r.stdout
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-3000:])
    for word in ("internal error", "Traceback", "panicked"):
        assert word not in text, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) <= 1, r.stderr[-3000:]
    if r.returncode == 2:
        assert lines and lines[0].startswith("secure-route: error: ") and str(bad) in lines[0]
        assert out is None or not out.exists()


@CLI_CASES
@given(data=st.data())
def test_damaged_tlog_replay_exits_cleanly(tlog_cli, flown, data):
    _rrd, tlog, tmp = flown
    raw = tlog.read_bytes()
    bad, out = tmp / "damaged.tlog", tmp / "damaged-out.rrd"
    bad.write_bytes(_damage(data, raw, stamps=_record_offsets(raw)))
    out.unlink(missing_ok=True)
    assert_clean_end(tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out), bad, out)


@pytest.mark.parametrize("byte,value,lenient_ok", [(0, 0x7F, True), (2, 0x00, True)])
def test_a_damaged_timestamp_is_a_one_line_error(tlog_cli, flown, byte, value, lenient_ok):
    """The stamp of one record far beyond 2100 (once: OverflowError in rerun's flight_time) or
    days away from its neighbours: strict is exit 2 naming it; --lenient drops or keeps it."""
    _rrd, tlog, tmp = flown
    raw = bytearray(tlog.read_bytes())
    offsets = _record_offsets(bytes(raw))
    raw[offsets[len(offsets) // 2] + byte] = value
    bad, out = tmp / f"stamp{byte}.tlog", tmp / f"stamp{byte}.rrd"
    bad.write_bytes(bytes(raw))
    r = tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out)
    assert_clean_end(r, bad, out)
    assert r.returncode == 2 and "timestamp" in r.stderr
    r = tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out, "--lenient")
    assert_clean_end(r, bad, out)
    assert (r.returncode == 0) == lenient_ok and out.exists() == lenient_ok


@CLI_CASES
@given(data=st.data())
def test_damaged_rrd_summary_exits_cleanly(flown, summary_cli, data):
    rrd, _tlog, tmp = flown
    bad = tmp / "damaged.rrd"
    bad.write_bytes(_damage(data, rrd.read_bytes()))
    lenient = ["--lenient"] if data.draw(st.booleans(), label="lenient") else []
    assert_clean_end(summary_cli("replay", bad, "--summary", *lenient), bad)


def test_a_good_recording_summarises_as_before(flown, summary_cli):
    """The guarded summary (child process) equals the in-process read, and the CLI prints it."""
    from replay.summary import format_summary, summarize_here

    rrd = flown[0]
    assert summarize_rrd(rrd) == summarize_here(rrd)
    r = summary_cli("replay", rrd, "--summary")
    assert r.returncode == 0 and r.stdout.strip() == format_summary(summarize_here(rrd))


# --- the guard itself: a reader that aborts, hangs or talks --------------------------------------

FAKE_READERS = {
    "panic": ("import os, sys\nsys.stderr.write(\"thread '<unnamed>' panicked at /r/src/index/"
              "arrow-schema-58.3.0/src/ffi.rs:174:40:\\nbad schema\\n\")\nsys.stderr.flush()\n"
              "os.abort()\n", "crashed: panicked at arrow-schema-58.3.0/src/ffi.rs:174:40: bad"),
    "abort": ("import os\nos.abort()\n", "killed by SIGABRT"),
    "hang": ("import time\ntime.sleep(60)\n", "did not finish in 1 s"),
    "noise": ("print('not json')\n", "failed with exit code 0"),
}


@pytest.mark.parametrize("kind", sorted(FAKE_READERS))
def test_a_reader_crash_is_a_one_line_error(flown, tmp_path, monkeypatch, capsys, kind):
    source, expected = FAKE_READERS[kind]
    (tmp_path / f"fake_{kind}.py").write_text(source)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setattr(rrd_guard, "CHILD_MODULE", f"fake_{kind}")
    monkeypatch.setattr(rrd_guard, "child_timeout", lambda size: 1.0)
    bad = tmp_path / f"{kind}.rrd"
    bad.write_bytes(flown[0].read_bytes())
    with pytest.raises(ReplayError) as info:
        summarize_rrd(bad)
    _one_line(info.value, str(bad))
    assert expected in str(info.value)
    assert main(["replay", str(bad), "--summary"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]
