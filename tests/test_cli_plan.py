"""`secure-route plan` / `edge-game` as users call them: JSON contract, numbers, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = ROOT / "missions" / "simple.json"


def run_cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_plan_json_simple_network_matches_paper_values():
    r = run_cli("plan", SIMPLE, "--json", "--seed", "3")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"value", "solver", "routes", "attacks", "edges", "heuristic", "sample"} <= set(out)
    assert out["value"] == pytest.approx(86.648285585169, rel=1e-9)
    assert out["heuristic"]["value"] == pytest.approx(127.75981735886, rel=1e-9)
    assert out["heuristic"]["path"] == ["S", "T"]
    assert sum(r["probability"] for r in out["routes"]) == pytest.approx(1.0, abs=1e-9)
    assert sum(a["probability"] for a in out["attacks"]) == pytest.approx(1.0, abs=1e-9)
    paths = {tuple(r["path"]): r["probability"] for r in out["routes"]}
    # attacker indifference: 60 + 67.76 p = 60 + 43.92 (1 - p)  (field notes: p ~ 0.39)
    gain_direct, gain_detour = 127.75981735886 - 60, 73.92156862745 - 30
    assert paths[("S", "T")] == pytest.approx(gain_detour / (gain_direct + gain_detour), rel=1e-6)
    edges = {(str(e["from"]), str(e["to"])): e for e in out["edges"]}
    assert edges[("S", "T")]["stages"] == 6
    assert edges[("S", "T")]["attacked_cost"] == pytest.approx(127.75981735886, rel=1e-9)
    assert edges[("S", "T")]["nominal_cost"] == pytest.approx(60.0)
    assert edges[("S", "1")]["attacked_cost"] == pytest.approx(73.92156862745, rel=1e-9)
    assert tuple(out["sample"]) in paths
    for e in out["attacks"]:
        assert all(len(pair) == 2 for pair in e["edges"])


@pytest.mark.parametrize("solver", ["enumerate", "flow", "double-oracle"])
def test_plan_every_exact_solver_same_value(solver):
    r = run_cli("plan", SIMPLE, "--json", "--solver", solver)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["solver"] == solver
    assert out["value"] == pytest.approx(86.648285585169, rel=1e-9)


def test_plan_same_seed_same_sample_and_text_table():
    a = json.loads(run_cli("plan", SIMPLE, "--json", "--seed", "11").stdout)["sample"]
    b = json.loads(run_cli("plan", SIMPLE, "--json", "--seed", "11").stdout)["sample"]
    assert a == b
    r = run_cli("plan", SIMPLE, "--seed", "11")
    assert r.returncode == 0, r.stderr
    assert "W_NE" in r.stdout and "L_SEA" in r.stdout and "86.64828559" in r.stdout
    assert "S -> T" in r.stdout


def test_edge_game_json_reference_values():
    r = run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "6", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["value"] == pytest.approx(127.75981735886, rel=1e-9)
    assert len(out["values"]) == 7 and out["values"][-1] == 0.0
    assert out["values"][0] == pytest.approx(out["value"])
    assert len(out["defend"]) == 6 and len(out["attack"]) == 6
    assert all(0.0 <= p <= 1.0 for p in out["defend"] + out["attack"])
    # final stage: V_K = 0 and the stage matrix has a pure saddle at (D, A) -> defend surely
    assert out["defend"][-1] == pytest.approx(1.0)
    r3 = run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "3", "--json")
    assert json.loads(r3.stdout)["value"] == pytest.approx(73.92156862745, rel=1e-9)


def test_edge_game_options_change_the_value():
    base = json.loads(run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "6",
                              "--json").stdout)["value"]
    two = json.loads(run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "6",
                             "--detections", "2", "--json").stdout)["value"]
    mob = json.loads(run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "6",
                             "--stop", "mobility", "--json").stdout)["value"]
    assert two > base  # the attack survives a first detection: the attacker gains
    assert mob > base  # stopped stages still cost mobility


def _one_line_error(r, *needles):
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_plan_bad_inputs_one_line_errors(tmp_path):
    good = json.loads(SIMPLE.read_text())
    cases = []
    bad = dict(good, goal="Z")
    cases.append((bad, ["goal", "Z"]))
    bad = json.loads(json.dumps(good))
    bad["edges"][0]["to"] = "Q"
    cases.append((bad, ["edges[0].to", "Q"]))
    bad = json.loads(json.dumps(good))
    bad["edges"][0]["stages"] = 0
    cases.append((bad, ["edges[0].stages"]))
    bad = json.loads(json.dumps(good))
    bad["edges"][1]["stages"] = -2
    cases.append((bad, ["edges[1].stages"]))
    bad = dict(good, stage_cost=[[30, float("nan")], [70, 10]])
    cases.append((bad, ["stage_cost"]))
    for i, (data, needles) in enumerate(cases):
        f = tmp_path / f"bad{i}.json"
        f.write_text(json.dumps(data))
        _one_line_error(run_cli("plan", f), str(f), *needles)
    f = tmp_path / "malformed.json"
    f.write_text('{"name": "x", "nodes": [')
    _one_line_error(run_cli("plan", f), str(f))
    _one_line_error(run_cli("plan", tmp_path / "missing.json"), "missing.json")


def test_plan_unreachable_goal(tmp_path):
    data = json.loads(SIMPLE.read_text())
    data["nodes"].append(dict(data["nodes"][0], id="island"))
    data["goal"] = "island"
    f = tmp_path / "island.json"
    f.write_text(json.dumps(data))
    r = run_cli("plan", f)
    line = _one_line_error(r, "island")
    assert "reach" in line


def test_plan_json_error_is_json(tmp_path):
    r = run_cli("plan", tmp_path / "nope.json", "--json")
    assert r.returncode != 0
    assert "error" in json.loads(r.stdout)


def test_edge_game_bad_matrix():
    _one_line_error(run_cli("edge-game", "--stage-cost", "30,30;70", "--stages", "3"),
                    "--stage-cost")
    _one_line_error(run_cli("edge-game", "--stage-cost", "30,30;70,10", "--stages", "0"),
                    "stages")
