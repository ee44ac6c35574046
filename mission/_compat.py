"""Old flat module paths (``mission.scheduler``, ``mission.vehicle_types``, ...) of the release
before the rooms, importable for one more release with a ``DeprecationWarning``.

A meta-path finder aliases each old name to its new module (the same module object, so
``isinstance`` and monkeypatching keep working). ``mission.fly`` also loads replay's flight
recorder, as its ``fly(rrd=...)`` did.
"""

from __future__ import annotations

import importlib
import sys
from importlib.machinery import ModuleSpec
import warnings

#: old module -> new module (the rooms: link, vehicle, flight, batch, cli)
OLD_PATHS = {
    "link_io": "link.io", "link_url": "link.url", "link_streams": "link.streams",
    "transfer": "link.mission_transfer", "transfer_protocol": "link.mission_protocol",
    "transfer_mavsdk": "link.mission_transfer_mavsdk", "command": "link.command",
    "param": "link.param", "results": "link.results", "items": "link.items",
    "storage": "link.storage", "files": "link.files", "plan_file": "link.plan_file",
    "output_watch": "link.output_watch", "output_config": "link.output_config",
    "vehicle_access": "vehicle.access", "vehicle_actuators": "vehicle.actuators",
    "vehicle_address": "vehicle.address", "vehicle_autopilot": "vehicle.autopilot",
    "vehicle_cli": "vehicle.run", "vehicle_commands": "vehicle.commands",
    "vehicle_execution": "vehicle.execution", "vehicle_kinematics": "vehicle.kinematics",
    "vehicle_mission": "vehicle.mission_server", "vehicle_params": "vehicle.params",
    "vehicle_prearm": "vehicle.prearm", "vehicle_reports": "vehicle.reports",
    "vehicle_streams": "vehicle.streams", "vehicle_telemetry": "vehicle.telemetry",
    "vehicle_types": "vehicle.personality",
    "scheduler": "flight.scheduler", "scheduler_stages": "flight.stages",
    "stage_plan": "flight.stage_plan", "attacker": "flight.attacker",
    "flight_attack": "flight.live_attacker", "physical_attack": "flight.physical_attack",
    "edge_play": "flight.edge_play", "sortie": "flight.simulate", "fly": "flight.fly",
    "fly_options": "flight.options", "fly_steps": "flight.steps", "link_session": "flight.session",
    "batch_job": "batch.job", "batch_results": "batch.results", "batch_run": "batch.runner",
    "batch_schema": "batch.schema", "plot": "batch.plot",
    "cmd_batch": "cli.batch", "cmd_fly": "cli.fly", "cmd_link": "cli.link",
    "cmd_plan": "cli.plan", "cmd_replay": "cli.replay",
}


class _Alias:
    """Meta-path finder and loader of the old names (duck-typed: importing ``importlib.abc``
    would add ~15 ms to every command's start-up)."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, tail = fullname.partition(".")
        if head != "mission" or tail not in OLD_PATHS:
            return None
        return ModuleSpec(fullname, self)

    def create_module(self, spec):
        new = "mission." + OLD_PATHS[spec.name.partition(".")[2]]
        warnings.warn(f"{spec.name} moved to {new} (the old path goes in the next release)",
                      DeprecationWarning, stacklevel=4)
        module = importlib.import_module(new)
        if spec.name == "mission.fly":
            importlib.import_module("replay.flight")   # fly(rrd=...) records as before
        return module

    def exec_module(self, module):
        """Nothing to run: the new module is already imported."""


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.append(_Alias())
