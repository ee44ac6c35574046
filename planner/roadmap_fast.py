"""The fast path for big roadmap files: msgspec decodes them straight into typed records.

A 10^6-node roadmap holds 3.4 million node and edge objects. Decoding them into dicts and
reading each column back out of the dicts costs more than the rest of the parse together;
``msgspec`` decodes the file into typed structs (checking in C that every record is an object
with known keys and JSON types of the right kind), and :class:`RecordTable` hands the
validation in :mod:`planner.roadmap_parse` whole columns by attribute. Whatever msgspec
refuses (a wrong type, an unknown key, an explicit ``null``, ``NaN``, a huge integer) goes the
generic way (:func:`planner.jsonio.loads` and the dict validation), which names the field: the
fast path only ever accepts files the generic path accepts, with the same result.
"""

from typing import Any, Union

from .roadmap_columns import RecordTable
from .roadmap_schema import FAST_MIN_BYTES

try:
    import msgspec
    import msgspec.json  # noqa: F401  (the submodule)
except ImportError:  # pragma: no cover - exercised only without msgspec
    msgspec = None

__all__ = ["decode_roadmap", "FAST_MIN_BYTES"]

_DECODER = None


def _decoder():
    """The typed decoder (built at first use: plain roadmaps never pay for it)."""
    global _DECODER
    if _DECODER is None:
        U, Id, unset = msgspec.UnsetType, Union[str, int], msgspec.UNSET
        opt = (lambda name, kind: (name, Union[kind, U], unset))
        Node = msgspec.defstruct("Node", [("id", Id)] + [opt(k, float) for k in
                                 ("lat", "lon", "east", "north", "alt")],
                                 forbid_unknown_fields=True, gc=False)
        Edge = msgspec.defstruct("Edge", [("tail", Id, msgspec.field(name="from")), ("to", Id),
                                          opt("stages", int), opt("stage_cost", list)],
                                 forbid_unknown_fields=True, gc=False)
        top = [opt(k, Any) for k in ("name", "origin", "altitude", "stage_length",
                                     "stage_cost", "detections", "attack_budget", "stop",
                                     "directed", "start", "goal", "world")]
        File = msgspec.defstruct("RoadmapFile", [("nodes", list[Node]), ("edges", list[Edge])]
                                 + top, forbid_unknown_fields=True)
        # gc=False: the millions of records hold no cycles, so the collector need never scan them
        _DECODER = msgspec.json.Decoder(File)
    return _DECODER


_NODE_NAMES = {k: k for k in ("id", "lat", "lon", "east", "north", "alt")}
_EDGE_NAMES = {"from": "tail", "to": "to", "stages": "stages", "stage_cost": "stage_cost"}
#: the keys the typed records have no default for: never absent, no scan for UNSET
_NODE_REQUIRED, _EDGE_REQUIRED = frozenset({"id"}), frozenset({"from", "to"})


def decode_roadmap(raw: bytes) -> dict | None:
    """The roadmap object of ``raw`` with nodes and edges as :class:`RecordTable`, or None when
    msgspec is missing, the file is small, or it does not fit the typed schema (the generic
    path then parses it and explains what is wrong)."""
    if msgspec is None or len(raw) < FAST_MIN_BYTES:
        return None
    try:
        f = _decoder().decode(raw)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    data = {k: getattr(f, k) for k in f.__struct_fields__
            if k not in ("nodes", "edges") and getattr(f, k) is not msgspec.UNSET}
    data["nodes"] = RecordTable(f.nodes, _NODE_NAMES, msgspec.UNSET, _NODE_REQUIRED)
    data["edges"] = RecordTable(f.edges, _EDGE_NAMES, msgspec.UNSET, _EDGE_REQUIRED)
    return data
