"""Roadmap files: read (JSON, with the typed fast path for big files) and write.

:func:`load_roadmap` reads and validates a file into a :class:`planner.roadmap.Roadmap`;
:func:`save_roadmap` writes one node or edge per line. Both are re-exported by
:mod:`planner.roadmap` and the package root.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING

from . import jsonio
from .errors import RoadmapError
from .roadmap_schema import FAST_MIN_BYTES, no_gc

if TYPE_CHECKING:
    from .roadmap import Roadmap

__all__ = ["load_roadmap", "save_roadmap", "read_bytes"]


def load_roadmap(path) -> Roadmap:
    """Read and validate a roadmap JSON file.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file.

    Returns
    -------
    Roadmap

    Raises
    ------
    RoadmapError
        File not found or unreadable, malformed JSON (with line and column), or any validation
        problem (one line naming the file and field).

    References
    ----------
    Section II of the paper (roadmap G, edge stages K_e).
    """
    from .roadmap import roadmap_from_dict   # (planner.roadmap re-exports this module)

    name = os.fspath(path)
    raw = read_bytes(name, directory="is a directory, not a roadmap file")
    return roadmap_from_dict(_parse_json(raw, name), path=name)


def read_bytes(name: str, *, directory: str = "is a directory") -> bytes:
    """The bytes of file ``name``; a one-line RoadmapError naming it when it cannot be read."""
    try:
        with open(name, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise RoadmapError("file not found", path=name) from None
    except IsADirectoryError:
        raise RoadmapError(directory, path=name) from None
    except OSError as err:
        raise RoadmapError(f"cannot read file: {err.strerror}", path=name) from None


def _parse_json(raw: bytes, name: str):
    """The JSON value in ``raw``, or a one-line RoadmapError naming where it is broken."""
    if len(raw) >= FAST_MIN_BYTES:        # big, well-formed files: typed records (fast path)
        from .roadmap_fast import decode_roadmap

        with no_gc():
            data = decode_roadmap(raw)
        if data is not None:
            return data
    try:
        with no_gc():
            return jsonio.loads(raw)
    except jsonio.JSONDecodeError as err:
        raise RoadmapError(f"malformed JSON at line {err.lineno} column {err.colno}: {err.msg}",
                           path=name) from None
    except UnicodeDecodeError as err:
        raise RoadmapError(f"not UTF-8 text ({err.reason} at byte {err.start})",
                           path=name) from None
    except ValueError as err:   # json.loads: an integer of more than 4300 digits
        raise RoadmapError(f"malformed JSON: {str(err).split(':')[0]}",
                           path=name) from None
    except RecursionError:
        raise RoadmapError("malformed JSON: nested too deeply", path=name) from None


def save_roadmap(roadmap_or_dict, path, *, validate: bool = True) -> None:
    """Write a roadmap (a :class:`Roadmap` or a dict in the file format) as JSON.

    The file has one node or edge per line. A dict is validated first (``validate=False``
    skips that, e.g. for generator output already known to be valid).

    Parameters
    ----------
    roadmap_or_dict : Roadmap or dict
    path : str or os.PathLike

    Raises
    ------
    RoadmapError
        If the dict is not a valid roadmap (nothing is written then).
    """
    from .roadmap import Roadmap, roadmap_from_dict

    name = os.fspath(path)
    if isinstance(roadmap_or_dict, Roadmap):
        data = roadmap_or_dict.to_dict()
    else:
        data = roadmap_or_dict
        if validate:
            roadmap_from_dict(data, path=name)
    head = {k: v for k, v in data.items() if k not in ("nodes", "edges")}
    enc = json.JSONEncoder(separators=(", ", ": "), allow_nan=False, ensure_ascii=False)
    parts = ["{"]
    for k, v in head.items():
        parts.append(f"  {enc.encode(k)}: {enc.encode(v)},")
    for k in ("nodes", "edges"):
        if k in data:
            items = enc.encode(data[k])
            # '}, {"' cannot occur inside a JSON string (its quote would be escaped), and node
            # and edge objects hold no nested objects: so this splits exactly between records.
            items = items.replace('}, {"', '},\n    {"')
            if items != "[]":
                items = "[\n    " + items[1:-1] + "\n  ]"
            parts.append(f"  {enc.encode(k)}: {items},")
    parts[-1] = parts[-1].rstrip(",")
    parts.append("}\n")
    tmp = name + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("\n".join(parts))
    os.replace(tmp, name)
