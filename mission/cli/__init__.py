"""``secure-route``, the command line: the top of the house, the only room that imports all of
:mod:`planner`, :mod:`mission` and :mod:`replay` (each command module lazily, so ``plan`` loads
neither pymavlink nor the vehicle nor rerun).

- :mod:`~mission.cli.app`: the parser, dispatch, one-line errors and exit codes;
- one module per command family: :mod:`~mission.cli.plan`, :mod:`~mission.cli.link` (upload,
  download, export, sim), :mod:`~mission.cli.fly` (fly, simulate), :mod:`~mission.cli.batch`,
  :mod:`~mission.cli.replay`.
"""

from mission._lazy import lazy

_EXPORTS = {name: ".app" for name in ("main", "build_parser", "error_line", "COMMAND_MODULES")}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
