"""The typed fast path for big roadmap files gives exactly the generic parse, errors included."""

from __future__ import annotations

import json

import numpy as np
import pytest

import planner.roadmap_fast as fast
from planner.errors import RoadmapError
from planner.generate import geometric_roadmap
from planner.roadmap import load_roadmap, roadmap_from_dict
from planner.roadmap_schema import FAST_MIN_BYTES

ARRAYS = ("lat", "lon", "alt", "east", "north", "up", "tail", "head", "stages", "length",
          "cost_index", "latlon_given")


@pytest.fixture(scope="module")
def big() -> dict:
    """A >= 1 MB roadmap with every kind of record: lat/lon and east/north nodes, altitudes,
    integer and string ids, given and derived stages, per-edge and time-varying stage costs."""
    d = geometric_roadmap(10_000, seed=3)
    d["stage_length"] = 150.0
    for i, n in enumerate(d["nodes"][:50]):
        n["alt"] = 30 + i
    old, d["nodes"][7]["id"] = d["nodes"][7]["id"], "seven"
    for e in d["edges"]:
        for end in ("from", "to"):
            if e[end] == old:
                e[end] = "seven"
    for e in d["edges"][::7]:
        e.pop("stages", None)
    d["edges"][3]["stage_cost"] = [[30, 30], [90, 10]]
    d["edges"][5]["stage_cost"] = [[[30, 30], [60, 10]], [[30, 30], [80, 10]]]
    d["edges"][5]["stages"] = 2
    return d


def _generic(d):
    return roadmap_from_dict(json.loads(json.dumps(d)))


def _write(tmp_path, d, text=None):
    p = tmp_path / "big.json"
    p.write_text(json.dumps(d) if text is None else text)
    assert p.stat().st_size >= FAST_MIN_BYTES
    return p


def test_fast_path_equals_the_generic_parse(big, tmp_path, monkeypatch):
    p = _write(tmp_path, big)
    assert fast.decode_roadmap(p.read_bytes()) is not None       # the fast path is taken
    a, b = load_roadmap(p), _generic(big)
    for k in ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.node_ids == b.node_ids and a.stage_length == b.stage_length
    assert [s.tolist() for s in a.stage_costs] == [s.tolist() for s in b.stage_costs]
    # without msgspec the same file goes the generic way, with the same result
    monkeypatch.setattr(fast, "msgspec", None)
    c = load_roadmap(p)
    assert np.array_equal(c.cost_index, a.cost_index) and c.node_ids == a.node_ids


@pytest.mark.parametrize("mutate", [
    lambda d: d["edges"][10].update(stages=None),          # explicit null
    lambda d: d["edges"][11].update(stages=True),          # a boolean is no integer
    lambda d: d["edges"][12].update(stages=2.5),
    lambda d: d["nodes"][13].update(colour="red"),         # unknown key
    lambda d: d["nodes"][14].update(east="1"),
    lambda d: d["nodes"][15].pop("id"),
    lambda d: d["edges"][16].update(to="nowhere"),
    lambda d: d["edges"][17].update(stages=10 ** 30),
    lambda d: d.update(detections=0),
    lambda d: d.update(stop="maybe"),
], ids=["null", "bool", "float-stages", "unknown-key", "string-coordinate", "missing-id",
        "unknown-node", "huge-int", "detections", "stop"])
def test_fast_path_errors_are_the_generic_errors(big, tmp_path, mutate):
    d = json.loads(json.dumps(big))
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(RoadmapError) as generic:
        roadmap_from_dict(json.loads(p.read_text()), path=str(p))
    with pytest.raises(RoadmapError) as loaded:
        load_roadmap(p)
    assert str(loaded.value) == str(generic.value)


def test_nan_in_a_big_file_is_named(big, tmp_path):
    text = json.dumps(big).replace("[[30, 30], [90, 10]]", "[[30, NaN], [90, 10]]", 1)
    p = _write(tmp_path, big, text)
    with pytest.raises(RoadmapError, match=r"edges\[3\]\.stage_cost: contains NaN"):
        load_roadmap(p)


def test_plan_json_of_a_big_route_is_its_dict(big):
    """``to_json`` (typed edge records) encodes exactly ``to_dict`` (the ``plan --json`` keys)."""
    from planner.route import EDGE_JSON_KEYS, solve

    route = solve(_generic(big))
    sample = route.sample(2)
    doc = json.loads(route.to_json(sample))
    assert doc == json.loads(json.dumps(route.to_dict(sample)))
    assert list(doc["edges"][0]) == list(EDGE_JSON_KEYS) and len(doc["edges"]) == len(big["edges"])


@pytest.mark.parametrize("ids", ["strings", "integers"])
def test_plan_json_streamed_in_any_chunks_is_the_document(big, ids):
    """``iter_json`` in chunks of any size (one record, a prime, more than all) joins into
    the same JSON text, which is ``to_dict``; ``write_json`` writes the pieces as one line."""
    import io

    from hypothesis import given, settings, strategies as st

    from planner.jsonio import write_json
    from planner.route import solve

    d = json.loads(json.dumps(big))
    if ids == "integers":                            # ids 10, 13, 16 ...: gathered in numpy
        new = {n["id"]: 10 + 3 * i for i, n in enumerate(d["nodes"])}
        for n in d["nodes"]:
            n["id"] = new[n["id"]]
        for e in d["edges"]:
            e["from"], e["to"] = new[e["from"]], new[e["to"]]
        for k in ("start", "goal"):
            d[k] = new[d[k]]
    route = solve(_generic(d))
    sample = route.sample(5)
    whole = route.to_json(sample)
    assert json.loads(whole) == json.loads(json.dumps(route.to_dict(sample)))

    @settings(max_examples=12, deadline=None)
    @given(st.one_of(st.integers(1, 50), st.integers(51, 3 * len(d["edges"]))))
    def chunked(chunk):
        pieces = list(route.iter_json(sample, chunk=chunk))
        assert b"".join(pieces) == whole
        assert len(pieces) == 2 + -(-len(d["edges"]) // chunk)
    chunked()
    text, binary = io.StringIO(), io.TextIOWrapper(io.BytesIO())
    write_json(route.iter_json(sample, chunk=997), text)
    write_json(route.iter_json(sample, chunk=997), binary)
    assert text.getvalue() == whole.decode() + "\n"
    assert binary.buffer.getvalue() == whole + b"\n"
