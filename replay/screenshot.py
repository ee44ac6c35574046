"""Headless screenshots of a recording: the rerun viewer on Mesa's software Vulkan (lavapipe).

No GPU and no display are needed. ``screenshot(rrd, png)`` runs the real viewer binary
(``rerun_cli/rerun``, so that ending our child PID ends the viewer) as ``--headless --bind
127.0.0.1 --port <free> --window-size WxH FILE.rrd`` with ``WGPU_BACKEND=vulkan
VK_ICD_FILENAMES=<lvp_icd> RUST_LOG=error``, waits through the viewer's control API
(``rerun.experimental.ViewerClient``) until the recording has finished loading, optionally moves
the time cursor, and saves the screenshot; then it ends the viewer.

Why not ``--screenshot-to``: that shoots the first frame, and measured here a recording of a few
MB is often not loaded yet by then (blank panels, or a "Data source finished without loading a
recording" page), so the result depends on timing. Even after the viewer reports the load done,
chunks are fetched on demand, so we also wait until two consecutive frames are identical.

The viewer gets a private, temporary config/data directory with usage analytics disabled, so it
never asks and never touches the user's rerun settings. GL (llvmpipe) does not work for this, and
a screenshot of an Xvfb screen comes out black.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import struct
import subprocess
import tempfile
import time as _time
from dataclasses import dataclass
from pathlib import Path

from .errors import ReplayError
from .viewer import VULKAN_HINT, rerun_binary, software_vulkan_env, spawn_viewer

__all__ = ["Screenshot", "screenshot", "png_size"]

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_LIBVULKAN = ("/usr/lib/x86_64-linux-gnu/libvulkan.so.1", "/usr/lib/aarch64-linux-gnu/"
              "libvulkan.so.1", "/usr/lib64/libvulkan.so.1", "/usr/lib/libvulkan.so.1")


@dataclass(frozen=True)
class Screenshot:
    """A PNG written by :func:`screenshot`."""

    path: str
    width: int                      # pixels
    height: int
    window: tuple[int, int]         # the --window-size asked for
    time: tuple[str, float] | None  # (timeline, value) the cursor was put at, if any
    seconds: float


def _vulkan_env() -> dict:
    env = software_vulkan_env()
    if ctypes.util.find_library("vulkan") is None and not any(map(os.path.exists, _LIBVULKAN)):
        raise ReplayError(f"Vulkan loader libvulkan.so.1 not found ({VULKAN_HINT})")
    return env


def png_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk.

    Raises
    ------
    ReplayError
        Not a PNG file.
    """
    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(33)
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror}") from None
    if len(head) < 24 or not head.startswith(_PNG_SIG) or head[12:16] != b"IHDR":
        raise ReplayError(f"{p}: not a PNG file")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300] or type(exc).__name__


def _wait_loaded(client, rrd: str, deadline: float):
    """Poll the viewer until the recording is loaded and the blueprint's views exist."""
    start = _time.monotonic()
    seen_loading = False
    while _time.monotonic() < deadline:
        try:
            state = client.get_state()
        except Exception:                       # the control API is not up yet
            _time.sleep(0.1)
            continue
        waited = _time.monotonic() - start
        if state.loading:
            seen_loading = True
        elif state.active_recording is not None and state.views:
            rec = next((r for r in state.recordings if r.store_id == state.active_recording),
                       None)
            if rec is not None and (rec.timelines or waited > 3.0):   # static-only: no timelines
                return state
        elif not state.recordings and (seen_loading or waited > 5.0):
            # loading finished with nothing to show: the viewer could not read the file
            errors = [e.message for e in client.get_logs() if e.level == "ERROR"]
            why = " ".join(errors[-1].split())[:200] if errors else "nothing loaded"
            raise ReplayError(f"{rrd}: the rerun viewer could not load the recording ({why})")
        _time.sleep(0.1)
    raise ReplayError(f"{rrd}: the rerun viewer did not finish loading the recording in time")


def _wait_settled(client, deadline: float, *, settle: float = 20.0) -> None:
    """Wait until two consecutive small screenshots are identical: chunks registered with the
    viewer's catalog are fetched after the initial load (panels show loading dots until then).
    Gives up quietly after ``settle`` seconds (a view that keeps animating)."""
    stop = min(deadline - 2.0, _time.monotonic() + settle)
    prev = None
    while _time.monotonic() < stop:
        img = client.take_screenshot(max_size=400)
        if img == prev:
            return
        prev = img
        _time.sleep(0.25)


def _timeline_kind(state, timeline: str) -> str:
    for rec in state.recordings:
        if rec.store_id == state.active_recording:
            for t in rec.timelines:
                if t.name == timeline:
                    return t.time_type
            names = ", ".join(t.name for t in rec.timelines) or "none"
            raise ReplayError(f"screenshot: the recording has no timeline {timeline!r} "
                              f"(has: {names})")
    raise ReplayError("screenshot: no active recording in the viewer")


def screenshot(rrd_path: str | os.PathLike, png_path: str | os.PathLike, *,
               size: tuple[int, int] = (1600, 1000), timeout: float = 60.0,
               time: tuple[str, float] | None = None) -> Screenshot:
    """Render ``rrd_path`` in a headless rerun viewer and save a PNG.

    Parameters
    ----------
    rrd_path : recording to show (its default blueprint is used).
    png_path : PNG to write (replaced atomically).
    size : viewer window ``(width, height)`` (the PNG has this many pixels here).
    timeout : seconds for the whole run; the viewer is ended in any case.
    time : ``(timeline, value)`` to put the time cursor at first, e.g. ``("stage", 2)``
        (a sequence number, or seconds for duration/timestamp timelines). Default: the
        viewer's own choice (the end of the recording).

    Returns
    -------
    Screenshot

    Raises
    ------
    ReplayError
        Missing recording or output directory, no Vulkan driver ("install mesa-vulkan-drivers
        libvulkan1"), the viewer cannot load the file, fails or times out, no PNG written.
    """
    rrd = os.path.abspath(os.fspath(rrd_path))
    png = os.path.abspath(os.fspath(png_path))
    if not os.path.isfile(rrd):
        raise ReplayError(f"{os.fspath(rrd_path)}: no such recording")
    if not os.path.isdir(os.path.dirname(png)):
        raise ReplayError(f"{os.fspath(png_path)}: directory {os.path.dirname(png)} does not exist")
    w, h = (int(size[0]), int(size[1]))
    if w < 64 or h < 64:
        raise ReplayError(f"screenshot size must be at least 64x64, got {w}x{h}")
    exe = rerun_binary()
    env = _vulkan_env()
    t0 = _time.perf_counter()
    deadline = _time.monotonic() + float(timeout)
    with tempfile.TemporaryDirectory(prefix="secure-route-shot-") as tmp:
        home = Path(tmp)
        for sub in ("config", "data", "runtime"):
            (home / sub).mkdir(mode=0o700)
        env.update(XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"),
                   XDG_RUNTIME_DIR=str(home / "runtime"))
        subprocess.run([exe, "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30,
                       check=False)
        out = home / "shot.png"
        viewer = spawn_viewer(headless=True, env=env,
                              timeout=max(1.0, deadline - _time.monotonic()),
                              extra_args=["--window-size", f"{w}x{h}", rrd])
        try:
            from rerun.experimental import ViewerClient

            client = ViewerClient.connect(viewer.url)
            state = _wait_loaded(client, os.fspath(rrd_path), deadline)
            if time is not None:
                timeline, value = str(time[0]), time[1]
                kind = _timeline_kind(state, timeline)
                key = {"sequence": "sequence", "duration": "duration"}.get(kind, "timestamp")
                client.set_time(timeline, **{key: int(value) if key == "sequence" else value},
                                play_state="paused")
            _wait_settled(client, deadline)
            out.write_bytes(client.take_screenshot())
        except ReplayError:
            raise
        except Exception as exc:
            alive = viewer.alive()
            raise ReplayError(f"{os.fspath(rrd_path)}: rerun viewer screenshot failed"
                              f"{'' if alive else ' (the viewer exited)'}: {_one_line(exc)}"
                              + ("" if alive else f" ({VULKAN_HINT}?)")) from None
        finally:
            viewer.stop()
        if not out.exists():
            raise ReplayError(f"{os.fspath(rrd_path)}: the rerun viewer wrote no screenshot")
        width, height = png_size(out)
        shutil.move(str(out), png)
    return Screenshot(path=png, width=width, height=height, window=(w, h),
                      time=None if time is None else (str(time[0]), float(time[1])),
                      seconds=_time.perf_counter() - t0)
