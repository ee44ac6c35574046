"""Errors of the replay package (rerun recordings, read-back, screenshots)."""

from __future__ import annotations

import os

from planner.errors import SecureRouteError

__all__ = ["ReplayError", "read_file_start"]


class ReplayError(SecureRouteError):
    """A recording cannot be written, read back or rendered.

    The message is one line and names the file, e.g. ``out/plan.rrd: truncated or corrupt rerun
    recording (message payload exceeds file size)``.
    """

    exit_code = 2


def read_file_start(path: str | os.PathLike, what: str, size: int = -1, *,
                    dir_what: str | None = None) -> tuple[str, bytes]:
    """``(path, its first size bytes)`` (all with -1) of a file that must exist, be a file, be
    readable and not be empty; else a one-line ReplayError naming it and ``what`` it should be
    ("a rerun recording", "a MAVLink telemetry log"; ``dir_what`` in the directory case)."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise ReplayError(f"{p}: no such file")
    if os.path.isdir(p):
        raise ReplayError(f"{p}: is a directory, not {dir_what or what}")
    try:
        with open(p, "rb") as fh:
            data = fh.read(size)
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror}") from None
    if not data:
        raise ReplayError(f"{p}: empty file, not {what}")
    return p, data
