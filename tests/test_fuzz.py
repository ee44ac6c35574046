"""Fuzzing the readers of user files: no input may end in "internal error", a traceback, a native
abort or a hang (issue 12, "Bad input found by fuzzing").

- roadmaps: random mutations of the shipped ``missions/*.json`` (values replaced by huge
  integers, non-finite floats, strings, nulls, nested or deeply nested lists, keys deleted or
  added), in memory and as files; an accepted roadmap is solved and its result encoded as JSON;
- batch files: mutations of the shipped ``missions/batch-*.toml``, random batch structures and
  byte damage of the TOML text;
- ``.plan`` (``tests/data/plans``) and WPL files: value mutations and byte damage.

Damaged recordings (.tlog, .rrd) through the CLI are in tests/test_fuzz_recordings.py; the
strategies and checks both use are in tests/fuzzing.py. Examples are derandomized (the same
cases in every run).
"""

from __future__ import annotations

import copy
import io
import json
import tomllib
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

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

try:
    from fuzzing import (FAST, MISSIONS, ROOT, SIMPLE, VALUE, damage, mutate, nested,
                         one_line)
except ImportError:  # pragma: no cover
    from tests.fuzzing import (FAST, MISSIONS, ROOT, SIMPLE, VALUE, damage, mutate, nested,
                               one_line)

pytestmark = pytest.mark.timeout(300)

ROADMAPS = [json.loads(p.read_text()) for p in sorted(MISSIONS.glob("*.json"))]
SIMPLE_DOC = json.loads(SIMPLE.read_text())
BATCH_FILES = sorted(MISSIONS.glob("batch-*.toml"))
PLANS = sorted((ROOT / "tests" / "data" / "plans").glob("*.plan"))

@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """One folder for the files the hypothesis examples write (each overwrites the last)."""
    return tmp_path_factory.mktemp("fuzz")


# --- roadmaps -----------------------------------------------------------------------------------

ROADMAP_KEYS = {"": TOP_KEYS, "nodes": NODE_KEYS, "edges": EDGE_KEYS}


def _check_roadmap(doc, path: str = "m.json"):
    """A RoadmapError of one line naming the file, or a roadmap whose numbers are in range."""
    try:
        r = roadmap_from_dict(doc, path=path)
    except RoadmapError as exc:
        one_line(exc, path)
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
    mutate(data, doc, ROADMAP_KEYS)
    r = _check_roadmap(doc)
    if r is not None and r.stages.max() <= 50 and r.detections <= 50 and len(r.tail) <= 60:
        try:
            route = solve(r)
        except SecureRouteError:
            return
        doc = json.loads(dumps(route.to_dict()))     # the --json encoders take every value
        assert json.loads(route.to_json()) == doc


@pytest.mark.parametrize("where,value,field", [
    ("stages", 10**30, "edges[0].stages"), ("stages", 2**63, "edges[0].stages"),
    ("stages", -2**63 - 1, "edges[0].stages"), ("detections", 10**30, "detections"),
    ("detections", 2**31, "detections"), ("attack_budget", 2**63, "attack_budget"),
    ("altitude", 10**400, "altitude"), ("lat", 10**400, "nodes[0].lat"),
    ("id", 2**63, "nodes[1].id"), ("stage_cost", [[2**63, 10**400], [1, 2]], "stage_cost"),
    ("altitude", nested(1000), "altitude"), ("edge_cost", nested(1000), "edges[0].stage_cost"),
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
    f.write_bytes(damage(data, raw))
    try:
        load_roadmap(f)
    except RoadmapError as exc:
        one_line(exc, str(f))


# --- batch files --------------------------------------------------------------------------------

BATCHES = [tomllib.loads(p.read_text()) for p in BATCH_FILES]
BATCH_KEYS = {"": BATCH_TOP_KEYS + ("defaults",), "job": JOB_KEYS, "defaults": JOB_KEYS}
_LIMITS = {"runs": MAX_RUNS, "repeat": MAX_JOBS, "detections": MAX_STAGES, "speedup": MAX_SPEEDUP,
           "attack_budget": MAX_INT}


def _check_batch(doc, path: str, base_dir: Path) -> None:
    try:
        jobs = parse_batch(doc, path=path, base_dir=base_dir)
    except BatchError as exc:
        one_line(exc, path)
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
    mutate(data, doc, BATCH_KEYS)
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
    f.write_bytes(damage(data, src.read_bytes()))
    try:
        load_batch(f)
    except BatchError as exc:
        one_line(exc, str(f))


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
            one_line(exc, str(f))


@FAST
@given(st.data())
def test_mutated_and_damaged_plans_are_plans_or_one_line_errors(scratch, data):
    i = data.draw(st.integers(0, len(PLANS) - 1), label="plan")
    doc = copy.deepcopy(PLAN_DOCS[i])
    mutate(data, doc, {"": ("version", "fileType", "geoFence", "rallyPoints")})
    f = scratch / "m.plan"
    try:
        f.write_text(json.dumps(doc))
    except RecursionError:
        return
    _check_plan(f)
    f.write_bytes(damage(data, PLANS[i].read_bytes()))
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
        raw = damage(data, raw)
    f = scratch / "m.waypoints"
    f.write_bytes(raw)
    for home_item in (False, True):
        try:
            _check_items(read_wpl(f, home_item=home_item))
        except MissionError as exc:
            one_line(exc, str(f))

