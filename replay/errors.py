"""Errors of the replay package (rerun recordings, read-back, screenshots)."""

from __future__ import annotations

from planner.errors import SecureRouteError

__all__ = ["ReplayError"]


class ReplayError(SecureRouteError):
    """A recording cannot be written, read back or rendered.

    The message is one line and names the file, e.g. ``out/plan.rrd: truncated or corrupt rerun
    recording (message payload exceeds file size)``.
    """

    exit_code = 2
