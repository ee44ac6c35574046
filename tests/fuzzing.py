"""Shared pieces of the fuzz tests (tests/test_fuzz.py: the readers of user files;
tests/test_fuzz_recordings.py: damaged recordings through the CLI): hypothesis settings, the
value strategies, mutation and byte damage, and the one-line-error check."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, settings, strategies as st

from planner.errors import SecureRouteError
from planner.roadmap_schema import MAX_INT, MAX_STAGES

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
SIMPLE = MISSIONS / "simple.json"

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
    st.integers(50, 1200).map(lambda depth: nested(depth)))


def nested(depth: int) -> list:
    v: list = []
    for _ in range(depth):
        v = [v]
    return v


def paths_of(obj, prefix=()):
    """Every path (tuple of keys/indices) into a JSON-like value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from paths_of(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield prefix + (i,)
            yield from paths_of(v, prefix + (i,))


def mutate(data, doc, known: dict[str, tuple]):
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
        paths = list(paths_of(doc))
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


def damage(data, raw: bytes, *, stamps: list[int] | None = None) -> bytes:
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


def one_line(exc: SecureRouteError, path: str, code: int = 2) -> None:
    msg = str(exc)
    assert "\n" not in msg and msg.startswith(path), msg
    assert exc.exit_code == code
