"""``python -m mission.cli ARGS`` many times without paying its imports each time: a fork server.

:class:`CliForks` starts one server process (this file, run as a script in the project folder)
that imports the given modules once and then, for each :meth:`CliForks.run`, forks a child
that runs ``mission.cli`` exactly as ``python -m mission.cli ARGS`` does (``runpy`` as
``__main__``, so ``sys.exit(main())``; the interpreter's own exit: atexit handlers, flushed
output, the exit status; an uncaught exception prints its traceback and exits 1), with stdin
from /dev/null, stdout and stderr in files and the caller's environment. Each run is its own
process: a crash, a signal or a hang ends that child only; the server reports the exit status
(``-N`` for signal N, as :mod:`subprocess`) or kills the child after the timeout
(:class:`subprocess.TimeoutExpired`, as ``subprocess.run``), and is started again after it
died. What is saved: the interpreter start and the imports (about 1 s for ``replay``).
"""

from __future__ import annotations

import io
import json
import locale
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["CliForks"]


class CliForks:
    """A fork server for ``mission.cli`` (see the module docstring).

    Parameters
    ----------
    cwd : the folder the children run in (the project's, as ``python -m`` needs)
    preload : modules the server imports before any fork
    """

    def __init__(self, cwd: str | Path, preload: tuple[str, ...] = ()):
        self.cwd, self.preload = str(cwd), tuple(preload)
        self.proc: subprocess.Popen | None = None
        self.ready = False

    def start(self) -> CliForks:
        """Start the server (it imports while the caller goes on); again if it died."""
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen([sys.executable, __file__, *self.preload], cwd=self.cwd,
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            self.ready = False
        return self

    def _server(self) -> subprocess.Popen:
        p = self.start().proc
        if not self.ready:
            assert p.stdout.readline().strip() == "ready", "the fork server did not start"
            self.ready = True
        return p

    def run(self, *args: object, timeout: float = 120.0) -> subprocess.CompletedProcess:
        """``python -m mission.cli ARGS`` (text output, undecodable bytes replaced), as
        ``subprocess.run(..., capture_output=True, text=True, errors="replace")``."""
        argv = [str(a) for a in args]
        with tempfile.TemporaryDirectory(prefix="cli-fork-") as tmp:
            out, err = os.path.join(tmp, "out"), os.path.join(tmp, "err")
            p = self._server()
            p.stdin.write(json.dumps({"argv": argv, "out": out, "err": err, "timeout": timeout,
                                      "env": dict(os.environ)}) + "\n")
            p.stdin.flush()
            line = p.stdout.readline()
            assert line, f"the fork server died (exit {p.wait()})"
            status = json.loads(line)
            if status["timeout"]:
                raise subprocess.TimeoutExpired([sys.executable, "-m", "mission.cli", *argv],
                                                timeout)
            return subprocess.CompletedProcess([sys.executable, "-m", "mission.cli", *argv],
                                               status["returncode"], _text(out), _text(err))

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(10)
        self.proc = None


def _text(path: str) -> str:
    """A child's output as ``subprocess`` decodes it with ``text=True, errors="replace"``."""
    with open(path, "rb") as f:
        data = f.read()
    return io.TextIOWrapper(io.BytesIO(data), encoding=locale.getpreferredencoding(False),
                            errors="replace").read()


# ------------------------------------------------------------------------------- the server
def _serve(preload: list[str]) -> None:
    """Import ``preload``, then fork one child per request line; answer each with its status.
    Returns (in the child) only to run ``mission.cli`` as the main module."""
    import importlib

    for name in preload:
        importlib.import_module(name)
    answer = os.fdopen(os.dup(1), "w")
    answer.write("ready\n")
    answer.flush()
    for line in sys.stdin:
        req = json.loads(line)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            answer.close()
            _child(req)
            return
        answer.write(json.dumps(_wait(pid, req["timeout"])) + "\n")
        answer.flush()


def _child(req: dict) -> None:
    """In the forked child: stdin /dev/null, stdout/stderr to the request's files, its
    environment and argv; then the caller runs ``mission.cli`` as ``__main__``."""
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    for fd, path in ((1, req["out"]), (2, req["err"])):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(f, fd)
        os.close(f)
    os.close(null)
    sys.stdin = open(0, closefd=False)
    os.environ.clear()
    os.environ.update(req["env"])
    sys.argv = ["-m", *req["argv"]]


def _wait(pid: int, timeout: float) -> dict:
    """The child's exit status (``-N``: killed by signal N), or killed after ``timeout`` s."""
    end = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return {"timeout": False, "returncode": os.waitstatus_to_exitcode(status)}
        if time.monotonic() > end:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return {"timeout": True, "returncode": None}
        time.sleep(0.005)


if __name__ == "__main__":
    sys.path.insert(0, os.getcwd())          # as ``python -m``: the project folder first
    sys.path.remove(os.path.dirname(os.path.abspath(__file__)))
    _serve(sys.argv[1:])
    if sys.argv[0] == "-m":                  # only the forked child gets here with its argv
        import runpy

        runpy.run_module("mission.cli", run_name="__main__", alter_sys=True)
