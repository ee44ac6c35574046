"""One exception hierarchy for everything users can get wrong.

The CLI turns any :class:`SecureRouteError` into one line on stderr and a documented
exit code (see ``mission/cli.py``); ``--json`` errors are JSON objects ``{"error": ...}``.
"""

from __future__ import annotations


class SecureRouteError(Exception):
    """Base class of every error this project raises on purpose."""

    exit_code = 1


class RoadmapError(SecureRouteError, ValueError):
    """A roadmap file or roadmap object is invalid.

    The message names the file (when known), the field and what is wrong, e.g.
    ``missions/x.json: edges[3].to: unknown node 'Q'``.
    """

    exit_code = 2

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None):
        self.path = path
        self.field = field
        self.problem = message
        parts = [p for p in (path, field) if p]
        super().__init__(": ".join(parts + [message]))


class GameError(SecureRouteError, ValueError):
    """A stage game or edge-game is ill-posed (NaN entries, bad shape, bad option)."""

    exit_code = 2


class MetaGameError(SecureRouteError):
    """The meta-game cannot be solved as asked (unreachable goal, solver refused...)."""

    exit_code = 3


class SolverLimitError(MetaGameError):
    """A solver refuses a problem past its documented size limit (e.g. path enumeration)."""

    exit_code = 3


# --- mission side (MAVLink); added by the mission-link helper (D1) -----------------------------
# They live here so the CLI maps one hierarchy to exit codes; ``planner`` itself never raises them.


class MissionError(SecureRouteError, ValueError):
    """Mission items cannot be built or read: bad path, bake vector, end action or mission file."""

    exit_code = 2


class LinkError(SecureRouteError):
    """The MAVLink connection failed: bad URL, no vehicle heartbeat, signing mismatch, link closed."""

    exit_code = 1


class TransferError(SecureRouteError):
    """A mission transfer failed or was refused.

    ``result`` is a :class:`mission.link.results.MissionResult` (wire ``MAV_MISSION_RESULT`` codes
    plus local ones such as ``TIMEOUT``); ``mission_type`` is the ``MAV_MISSION_TYPE``.
    """

    exit_code = 1

    def __init__(self, message: str, *, result=None, mission_type: int = 0):
        self.result = result
        self.mission_type = mission_type
        super().__init__(message)


class CommandError(SecureRouteError):
    """A COMMAND_LONG was refused or never acknowledged.

    ``command`` is the MAV_CMD id; ``result`` a :class:`mission.link.results.MavResult`
    (``MAV_RESULT`` codes plus ``TIMEOUT``).
    """

    exit_code = 1

    def __init__(self, message: str, *, command: int | None = None, result=None):
        self.command = command
        self.result = result
        super().__init__(message)


class VehicleError(SecureRouteError, ValueError):
    """The embedded simulated vehicle (``mission.vehicle.sim``) cannot start as asked: bad listen URL
    (not loopback, not a listening form), port in use, bad option (personality, speedup, key)."""

    exit_code = 2


# --- batches (``secure-route batch``); added by the batch helper (I) ----------------------------


class BatchError(SecureRouteError, ValueError):
    """A batch file (TOML) or a job list is invalid.

    The message names the file, the job (its ``[[job]]`` number and name) and the key, e.g.
    ``missions/batch-x.toml: job 3 ('fig-r1'): sweep.r1[1]: must be a number, got string 'x'``.
    """

    exit_code = 2

    def __init__(self, message: str, *, path: str | None = None, job: str | None = None,
                 key: str | None = None):
        self.path = path
        self.job = job
        self.key = key
        self.problem = message
        parts = [p for p in (path, job, key) if p]
        super().__init__(": ".join(parts + [message]))
