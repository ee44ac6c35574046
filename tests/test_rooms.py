"""The house's rooms import downwards only (no cycles), replay reads only the planner and the
record types, and ``secure-route plan`` loads neither the vehicle, batches nor rerun."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what each room may import (the rooms below it); mission._lazy is shared plumbing
ALLOWED = {
    "planner": set(),
    "mission.link": {"planner"},
    "mission.vehicle": {"planner", "mission.link"},
    "mission.flight": {"planner", "mission.link", "mission.vehicle"},
    "replay": {"planner", "mission.link", "mission.flight"},
    "mission.batch": {"planner", "mission.link", "mission.flight", "replay"},
    "mission.cli": {"planner", "mission.link", "mission.vehicle", "mission.flight", "replay",
                    "mission.batch", "mission"},
}
#: the only modules of other rooms that replay reads: the records, the rules shared with the live
#: scheduler (progress, the stage costs of stage_plan, the vehicle's reports), the mission model and
#: its files
REPLAY_READS = {"mission.flight.records", "mission.flight.progress", "mission.flight.stage_plan",
                "mission.link.items", "mission.flight.vehicle_reports", "mission.flight.stage_truth",
                "mission.link.files", "mission.link.plan_file", "mission.link.output_watch"}


def room_of(module: str) -> str | None:
    for room in sorted(ALLOWED, key=len, reverse=True):
        if module == room or module.startswith(room + "."):
            return room
    return "mission" if module == "mission" or module.startswith("mission.") else None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports (function-level imports too), made absolute."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def house() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for top in ("planner", "mission", "replay"):
        for path in (ROOT / top).rglob("*.py"):
            graph[module_name(path)] = imports_of(path)
    return graph


def violations(graph: dict[str, set[str]]) -> tuple[list[str], dict[str, set[str]]]:
    """Upward imports (and replay reading more than REPLAY_READS), and the room graph."""
    bad: list[str] = []
    edges: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        src = room_of(mod)
        if src in (None, "mission"):       # the root (public API, compat) is above every room
            continue
        for dep in deps:
            if dep not in graph and dep.rpartition(".")[0] in graph:
                dep = dep.rpartition(".")[0]   # ``from mission.link.items import X``
            dst = room_of(dep)
            if dst is None or dst == src or dep in ("mission", "mission._lazy"):
                continue
            edges.setdefault(src, set()).add(dst)
            if dst not in ALLOWED[src]:
                bad.append(f"{mod} imports {dep} ({src} -> {dst})")
            if src == "replay" and dep not in REPLAY_READS and dst != "planner":
                bad.append(f"{mod} imports {dep}: replay reads only {sorted(REPLAY_READS)}")
    return bad, edges


def cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """A cycle in the room graph (as a list of rooms), or None."""
    done: set[str] = set()

    def visit(room: str, stack: list[str]) -> list[str] | None:
        if room in stack:
            return stack[stack.index(room):] + [room]
        if room in done:
            return None
        for dst in sorted(edges.get(room, ())):
            found = visit(dst, stack + [room])
            if found:
                return found
        done.add(room)
        return None

    for room in sorted(edges):
        found = visit(room, [])
        if found:
            return found
    return None


def test_rooms_import_downwards_only_and_there_is_no_cycle():
    bad, edges = violations(house())
    assert not bad, "\n".join(sorted(bad))
    assert cycle(edges) is None
    assert "mission.link" in edges.get("mission.flight", set())   # the walker sees real imports


def test_the_walker_catches_an_upward_import_and_a_cycle():
    graph = house()
    graph["mission.flight.fly"] = graph["mission.flight.fly"] | {"replay.flight"}
    graph["mission.link.items"] = graph["mission.link.items"] | {"mission.flight.records"}
    graph["replay.tlog"] = graph["replay.tlog"] | {"mission.flight.scheduler"}
    bad, edges = violations(graph)
    text = "\n".join(bad)
    assert "mission.flight.fly imports replay.flight (mission.flight -> replay)" in text
    assert "mission.link.items imports mission.flight.records (mission.link -> mission.flight)" in text
    assert "replay.tlog imports mission.flight.scheduler: replay reads only" in text
    found = cycle(edges)
    assert found is not None and found[0] == found[-1]


def test_plan_imports_no_vehicle_batch_or_rerun():
    code = ("import sys, json\nfrom mission.cli.app import main\nrc = main(sys.argv[1:])\n"
            "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\nsys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, "plan", str(ROOT / "missions" / "simple.json"),
                        "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    loaded = set(json.loads(p.stderr.strip().splitlines()[-1]))
    assert "mission.cli.plan" in loaded and "planner.route" in loaded
    heavy = sorted(m for m in loaded if m == "numpy.ma" or m.startswith((
        "mission.vehicle", "mission.batch", "rerun", "pymavlink", "mavsdk", "scipy", "numpy.ma.")))
    # scipy too: a small roadmap's solve is pure Python (0.4 s saved); numpy.ma, which
    # np.unique's first call imports (planner._arrays.sorted_unique instead)
    assert heavy == []


def test_old_module_paths_still_import_with_a_deprecation_warning():
    import mission.flight.scheduler as new

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sys.modules.pop("mission.scheduler", None)
        import mission.scheduler as old
    assert old is new
    assert any(issubclass(w.category, DeprecationWarning) and "mission.flight.scheduler" in str(w.message)
               for w in caught)


@pytest.mark.parametrize("name", ["fly", "simulate", "run_batch"])
def test_public_api_from_the_package_root(name):
    import mission

    assert callable(getattr(mission, name))
    import planner
    import replay

    assert callable(planner.load_roadmap) and callable(planner.solve)
    assert callable(replay.record_plan) and callable(replay.record_flight)
