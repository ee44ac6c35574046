"""Reading a rerun recording in a child process: rerun's native reader can abort on bad bytes.

rerun 0.41's reader (``rerun.chunk.RrdReader``, Rust) panics on some damaged files, e.g. one
flipped byte inside a chunk (``thread '<unnamed>' panicked at ... arrow-buffer ...
immutable.rs:299:9``, or ``arrow-schema ... ffi.rs:174:40`` when a chunk is handed to pyarrow);
the panic happens on a reader thread and aborts the whole process (SIGABRT), with no Python
exception to catch. ``rerun rrd verify`` (the CLI) checks the decoding but not the hand-over to
pyarrow that our reader does, so the file is read here exactly as :mod:`replay.summary` reads it,
in a child process (``python -m replay.rrd_guard --serve``, one per parent process, started again
after a crash) with a timeout: a crash, a signal, a hang or rerun's own log output stay in the
child, and the parent turns them into one :class:`~replay.errors.ReplayError` line naming the
file (exit code 2 in the CLI).

The child answers each request with the summary as one JSON line; :func:`guarded_summary` rebuilds the
:class:`~replay.summary.RrdSummary` from it (the same values as an in-process read). Results are
cached per file (path, size, modification time, strictness), so checking a file before reading
it in-process costs one child per file.
"""

from __future__ import annotations

import atexit
import json
import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from .errors import ReplayError

__all__ = ["guarded_summary", "child_timeout", "main", "CHILD_MODULE"]

CHILD_MODULE = "replay.rrd_guard"
"""The module the child runs (``python -m CHILD_MODULE --serve``: requests on stdin)."""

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
    with _LOCK:
        reply, crash = _worker().ask(path, strict, timeout)
    if crash is not None:
        return ReplayError(crash)
    if "summary" in reply:
        return _summary_from_dict(reply["summary"])
    return ReplayError(" ".join(str(reply.get("error", "no answer")).split()))


class _Worker:
    """One child process that reads recordings for the parent, one request per line.

    Starting Python and rerun costs ~0.7 s; a worker pays it once for every file a process
    checks (a batch's recordings, a test session), and is started again after a crash. The
    child's stderr goes to a temporary file, from which a crash is explained.
    """

    def __init__(self, module: str, pythonpath: str):
        self.key = (module, pythonpath)
        env = dict(os.environ, RUST_BACKTRACE="0", PYTHONPATH=pythonpath)
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([sys.executable, "-m", module, "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.err, env=env)
        self.buf = b""

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def ask(self, path: str, strict: bool, timeout: float) -> tuple[dict, str | None]:
        """(reply, None), or ({}, the one-line error) when the child crashed or hung."""
        start = self.err.seek(0, os.SEEK_END)
        try:
            self.proc.stdin.write((json.dumps({"path": path, "strict": bool(strict)}) + "\n")
                                  .encode())
            self.proc.stdin.flush()
        except OSError:
            pass                                   # it died: read why below
        deadline = time.monotonic() + timeout
        while True:
            line, _, rest = self.buf.partition(b"\n")
            if _:
                self.buf = rest
                if line.startswith(b"{"):
                    return _reply(line.decode(errors="replace")), None
                continue                           # rerun's own chatter on stdout
            left = deadline - time.monotonic()
            ready = select.select([self.proc.stdout], [], [], max(0.0, left))[0] if left > 0 \
                else []
            if not ready:
                self.close()
                return {}, (f"{path}: corrupt rerun recording? rerun's reader did not finish in "
                            f"{timeout:.0f} s")
            chunk = os.read(self.proc.stdout.fileno(), 1 << 16)
            if not chunk:                          # EOF: the child ended (a panic, a signal)
                code = self.proc.wait()
                self.err.seek(start)
                err = self.err.read().decode(errors="replace")
                return {}, (f"{path}: corrupt rerun recording (rerun's reader "
                            f"{_crash(code, err)})")
            self.buf += chunk

    def close(self) -> None:
        if self.alive:
            self.proc.kill()                       # our own child, by its handle
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.err):
            try:
                f.close()
            except OSError:
                pass


_LOCK = threading.Lock()
_WORKERS: list[_Worker] = []


def _worker() -> _Worker:
    """The live worker for the current CHILD_MODULE and PYTHONPATH (started when needed)."""
    pythonpath = os.pathsep.join([_ROOT, *filter(None, [os.environ.get("PYTHONPATH")])])
    key = (CHILD_MODULE, pythonpath)
    if _WORKERS and (_WORKERS[0].key != key or not _WORKERS[0].alive):
        _WORKERS.pop().close()
    if not _WORKERS:
        _WORKERS.append(_Worker(*key))
    return _WORKERS[0]


@atexit.register
def _stop_workers() -> None:
    while _WORKERS:                                # the child keeps no state: end it now
        _WORKERS.pop().close()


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


def _crash(returncode: int, stderr: str) -> str:
    """How the child ended: the panic's source location and message, the signal, or the code."""
    m = _PANIC.search(stderr or "")
    if m:
        what = " ".join(m.group(2).split())[:160]
        return f"crashed: panicked at {m.group(1)}" + (f": {what}" if what else "")
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"was killed by {name}"
    tail = " ".join((stderr or "").split())[-160:]
    return f"failed with exit code {returncode}" + (f": {tail}" if tail else "")


def _answer(path: str, strict: bool) -> dict:
    import dataclasses

    from .summary import summarize_here

    try:
        return {"summary": dataclasses.asdict(summarize_here(path, strict=strict))}
    except ReplayError as exc:
        return {"error": str(exc)}


def main(argv: list[str] | None = None) -> int:
    """Child entry point. ``python -m replay.rrd_guard --serve``: one JSON request
    ``{"path", "strict"}`` per stdin line, one ``{"summary": ...}`` or ``{"error": ...}`` line
    back, until EOF. ``--strict|--lenient FILE``: one answer (exit 0, or 2 for an error)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args == ["--serve"]:
        for line in sys.stdin:
            req = json.loads(line)
            print(json.dumps(_answer(req["path"], bool(req["strict"]))), flush=True)
        return 0
    mode, path = args
    out = _answer(path, mode != "--lenient")
    print(json.dumps(out), flush=True)
    return 2 if "error" in out else 0


if __name__ == "__main__":  # pragma: no cover - the child process
    sys.exit(main())
