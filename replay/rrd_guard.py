"""Reading a rerun recording in a child process: rerun's native reader can abort on bad bytes.

rerun 0.41's reader (``rerun.chunk.RrdReader``, Rust) panics on some damaged files, e.g. one
flipped byte inside a chunk (``thread '<unnamed>' panicked at ... arrow-buffer ...
immutable.rs:299:9``, or ``arrow-schema ... ffi.rs:174:40`` when a chunk is handed to pyarrow);
the panic happens on a reader thread and aborts the whole process (SIGABRT), with no Python
exception to catch. ``rerun rrd verify`` (the CLI) checks the decoding but not the hand-over to
pyarrow that our reader does, so the file is read here exactly as :mod:`replay.summary` reads it,
in a child process (``python -m replay.rrd_guard FILE``) with a timeout: a crash, a signal, a hang
or rerun's own log output stay in the child, and the parent turns them into one
:class:`~replay.errors.ReplayError` line naming the file (exit code 2 in the CLI).

The child prints the summary as one JSON line; :func:`guarded_summary` rebuilds the
:class:`~replay.summary.RrdSummary` from it (the same values as an in-process read). Results are
cached per file (path, size, modification time, strictness), so checking a file before reading
it in-process costs one child per file.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from .errors import ReplayError

__all__ = ["guarded_summary", "child_timeout", "main", "CHILD_MODULE"]

CHILD_MODULE = "replay.rrd_guard"
"""The module the child runs (``python -m CHILD_MODULE --strict|--lenient FILE``)."""

_ROOT = str(Path(__file__).resolve().parents[1])
_CACHE: dict[tuple, object] = {}
_PANIC = re.compile(r"panicked at (?:.*/)?([\w.-]+/src/[^:\s]+:\d+:\d+):?\s*\n?(.*)")


def child_timeout(size: int) -> float:
    """Seconds the child may take for a file of ``size`` bytes (60 s + 10 s per 100 MB)."""
    return 60.0 + 10.0 * size / 1e8


def guarded_summary(path: str, strict: bool, timeout: float | None = None):
    """:func:`replay.summary.summarize_here` of ``path``, run in a child process.

    Parameters
    ----------
    path : an existing file that starts like a rerun recording (checked by the caller).
    strict : a file without footer, or whose chunks stop before its footer's, is an error.
    timeout : seconds (default :func:`child_timeout` of the file size).

    Returns
    -------
    replay.summary.RrdSummary

    Raises
    ------
    ReplayError
        The reader found the file truncated or corrupt, crashed (native panic, signal) or did
        not finish in time: one line naming the file.
    """
    st = os.stat(path)
    key = (os.path.realpath(path), st.st_size, st.st_mtime_ns, bool(strict))
    if key not in _CACHE:
        if len(_CACHE) > 256:
            _CACHE.clear()
        _CACHE[key] = _run_child(path, strict, child_timeout(st.st_size) if timeout is None
                                 else timeout)
    found = _CACHE[key]
    if isinstance(found, ReplayError):
        raise ReplayError(str(found))
    return found


def _run_child(path: str, strict: bool, timeout: float):
    """The child's summary, or the ReplayError it ended with (cached like a summary)."""
    env = dict(os.environ, RUST_BACKTRACE="0",
               PYTHONPATH=os.pathsep.join([_ROOT, *filter(None, [os.environ.get("PYTHONPATH")])]))
    cmd = [sys.executable, "-m", CHILD_MODULE, "--strict" if strict else "--lenient", path]
    try:
        r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                           errors="replace", env=env, timeout=timeout)
    except subprocess.TimeoutExpired:        # subprocess.run has killed the child (ours)
        return ReplayError(f"{path}: corrupt rerun recording? rerun's reader did not finish in "
                           f"{timeout:.0f} s")
    reply = _reply(r.stdout)
    if r.returncode == 0 and "summary" in reply:
        return _summary_from_dict(reply["summary"])
    if r.returncode == 2 and "error" in reply:
        return ReplayError(" ".join(str(reply["error"]).split()))
    return ReplayError(f"{path}: corrupt rerun recording (rerun's reader {_crash(r)})")


def _summary_from_dict(d: dict):
    """An :class:`~replay.summary.RrdSummary` from its ``dataclasses.asdict`` form."""
    from .summary import EntitySummary, RrdSummary, TimeRange

    ents = tuple(EntitySummary(**{**e, "columns": tuple(e["columns"]),
                                  "timelines": tuple(e["timelines"])}) for e in d["entities"])
    times = tuple(TimeRange(**t) for t in d["timelines"])
    return RrdSummary(**{**d, "entities": ents, "timelines": times})


def _reply(stdout: str) -> dict:
    lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
    try:
        out = json.loads(lines[-1]) if lines else {}
    except ValueError:
        return {}
    return out if isinstance(out, dict) else {}


def _crash(r: subprocess.CompletedProcess) -> str:
    """How the child ended: the panic's source location and message, the signal, or the code."""
    m = _PANIC.search(r.stderr or "")
    if m:
        what = " ".join(m.group(2).split())[:160]
        return f"crashed: panicked at {m.group(1)}" + (f": {what}" if what else "")
    if r.returncode < 0:
        try:
            name = signal.Signals(-r.returncode).name
        except ValueError:
            name = f"signal {-r.returncode}"
        return f"was killed by {name}"
    tail = " ".join((r.stderr or "").split())[-160:]
    return f"failed with exit code {r.returncode}" + (f": {tail}" if tail else "")


def main(argv: list[str] | None = None) -> int:
    """Child entry point: ``python -m replay.rrd_guard --strict|--lenient FILE``; prints
    ``{"summary": ...}`` (exit 0) or ``{"error": ...}`` (exit 2) as one JSON line."""
    import dataclasses

    from .summary import summarize_here

    mode, path = list(sys.argv[1:] if argv is None else argv)
    strict = mode != "--lenient"
    try:
        s = summarize_here(path, strict=strict)
    except ReplayError as exc:
        print(json.dumps({"error": str(exc)}), flush=True)
        return 2
    print(json.dumps({"summary": dataclasses.asdict(s)}), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover - the child process
    sys.exit(main())
