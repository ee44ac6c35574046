"""Starting the rerun viewer ourselves: loopback only, one PID to end.

``rr.spawn`` in rerun 0.41 cannot pass ``--bind``, and a viewer started without it opens its
gRPC server on all interfaces. The ``rerun`` console script is a Python wrapper whose PID is
not the viewer's. So we run the real binary shipped in the ``rerun_cli`` package with
``--bind 127.0.0.1 --port N`` and connect the recording stream to
``rerun+http://127.0.0.1:N/proxy``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import ReplayError

__all__ = ["ViewerProcess", "rerun_binary", "free_port", "software_vulkan_env", "spawn_viewer",
           "LVP_ICD", "VULKAN_HINT"]

LVP_ICD = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"
VULKAN_HINT = "install mesa-vulkan-drivers libvulkan1"


@dataclass(frozen=True)
class ViewerProcess:
    """A viewer this process started: end it with :meth:`stop` (only this PID)."""

    pid: int
    port: int
    url: str          # rerun+http://127.0.0.1:PORT/proxy
    headless: bool

    def alive(self) -> bool:
        proc = _CHILDREN.get(self.pid)
        if proc is not None:
            return proc.poll() is None
        try:
            waited, _ = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:      # not our child (any more): probe it
            try:
                os.kill(self.pid, 0)
            except ProcessLookupError:
                return False
            return True
        return waited == 0

    def stop(self, timeout: float = 5.0) -> None:
        """SIGTERM this viewer (then SIGKILL after ``timeout`` s) and reap it."""
        _terminate(self.pid, timeout)


_CHILDREN: dict[int, subprocess.Popen] = {}


def _terminate(pid: int, timeout: float) -> None:
    proc = _CHILDREN.pop(pid, None)
    if proc is not None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            waited, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return
            waited = 0
        if waited:
            return
        time.sleep(0.02)
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def rerun_binary() -> str:
    """Path of the real rerun viewer/CLI binary (``rerun_cli/rerun`` in the venv).

    Raises
    ------
    ReplayError
        If the ``rerun_cli`` package or its binary is missing.
    """
    try:
        import rerun_cli
    except ImportError:
        raise ReplayError("rerun viewer not found: the rerun_cli package is not installed "
                          "(pip install rerun-sdk)") from None
    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if sys.platform == "darwin":
        app = Path(rerun_cli.__file__).parent / "Rerun.app" / "Contents" / "MacOS" / "Rerun"
        exe = app if app.exists() else exe
    if not exe.is_file() or not os.access(exe, os.X_OK):
        raise ReplayError(f"{exe}: rerun viewer binary missing or not executable")
    return str(exe)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def software_vulkan_env(base: dict | None = None) -> dict:
    """Environment for the viewer on Mesa's software Vulkan (lavapipe), no GPU, no display.

    Raises
    ------
    ReplayError
        If the lavapipe ICD file is missing (``install mesa-vulkan-drivers libvulkan1``).
    """
    if not os.path.isfile(LVP_ICD):
        raise ReplayError(f"{LVP_ICD}: Mesa software Vulkan driver not found ({VULKAN_HINT})")
    env = dict(os.environ if base is None else base)
    env.update(WGPU_BACKEND="vulkan", VK_ICD_FILENAMES=LVP_ICD, RUST_LOG="error")
    return env


def _wait_listening(proc: subprocess.Popen, port: int, timeout: float, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ReplayError(f"rerun viewer exited with code {proc.returncode} before listening "
                              f"on 127.0.0.1:{port}: {_first_error(log)}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    raise ReplayError(f"rerun viewer did not listen on 127.0.0.1:{port} within {timeout:g} s")


def _first_error(log: Path) -> str:
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no output"
    for ln in lines:
        if "error" in ln.lower() or "panic" in ln.lower():
            return ln[:300]
    return (lines[-1][:300] if lines else "no output")


def spawn_viewer(*, port: int | None = None, headless: bool = False, timeout: float = 20.0,
                 memory_limit: str = "75%", env: dict | None = None,
                 extra_args: Sequence[str] = ()) -> ViewerProcess:
    """Start a rerun viewer listening on 127.0.0.1 only and wait until it accepts connections.

    The viewer runs in its own session (it stays open after this process exits, like
    ``rr.spawn``); end it with ``ViewerProcess.stop()``.

    Parameters
    ----------
    port : TCP port (default: a free one).
    headless : run with ``--headless`` on Mesa's software Vulkan (tests, screenshots).
    timeout : seconds to wait for the viewer's server.
    env : environment (default: ``os.environ``, plus the software-Vulkan settings if headless).
    extra_args : more viewer arguments (e.g. ``--window-size 800x500 FILE.rrd``).

    Returns
    -------
    ViewerProcess

    Raises
    ------
    ReplayError
        No display for a windowed viewer, binary missing, or the viewer exits / never listens.
    """
    exe = rerun_binary()
    env = dict(os.environ if env is None else env)
    if headless:
        env = software_vulkan_env(env)
    elif sys.platform.startswith("linux") and not (env.get("DISPLAY")
                                                   or env.get("WAYLAND_DISPLAY")):
        raise ReplayError("cannot open the rerun viewer: no display (DISPLAY and WAYLAND_DISPLAY "
                          "unset); write a recording with --rrd FILE and open it elsewhere")
    port = free_port() if port is None else int(port)
    args = [exe, "--bind", "127.0.0.1", "--port", str(port), "--memory-limit", memory_limit,
            "--expect-data-soon", "--hide-welcome-screen"]
    if headless:
        args.append("--headless")
    args += [str(a) for a in extra_args]
    log = Path(tempfile.mkstemp(prefix="secure-route-viewer-", suffix=".log")[1])
    with open(log, "wb") as out:
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env,
                                start_new_session=True)
    try:
        _wait_listening(proc, port, timeout, log)
    finally:
        log.unlink(missing_ok=True)   # the running viewer keeps writing to the unlinked file
    _CHILDREN[proc.pid] = proc        # keep the Popen: no "still running" warning, we reap it
    return ViewerProcess(pid=proc.pid, port=port, url=f"rerun+http://127.0.0.1:{port}/proxy",
                         headless=headless)
