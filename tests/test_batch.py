"""Batches: the TOML model (sweeps, repeats, errors), the runner (workers, failures, resume after
a kill, dask), the paper's batch files, `secure-route plot` and the example script."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mission.batch.files import Job, job_key, jobs_from, load_batch, parse_batch
from mission.batch.results import VOLATILE, read_rows
from mission.batch.runner import BatchInterrupted, run_batch
from planner.edge_game import solve_edge_game
from planner.errors import BatchError

try:
    from lowflight import write_low
except ImportError:  # pragma: no cover
    from tests.lowflight import write_low

ROOT = Path(__file__).resolve().parents[1]


def _ctrl_c_default() -> None:
    """In the child: Ctrl-C as a terminal's (a pytest started in the background inherits
    SIGINT ignored, and the child would fly on)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
MISSIONS = ROOT / "missions"
SIMPLE = MISSIONS / "simple.json"
# W_NE and L_SEA of the paper's simple network (test_cli_plan: attacker indifference by hand)
W_SIMPLE, L_SIMPLE = 86.648285585169, 127.75981735886

# `secure-route` with the batch commands (cli.COMMAND_MODULES gets mission.cli.batch from the
# lead; until then this adds it). `-c` has no main file for the worker processes to re-import.
BOOT = ("import sys\nfrom mission import cli\n"
        "if 'mission.cli.batch' not in cli.COMMAND_MODULES:\n"
        "    cli.COMMAND_MODULES = cli.COMMAND_MODULES + ('mission.cli.batch',)\n"
        "sys.exit(cli.main(sys.argv[1:]))\n")


def cli(*args, cwd=ROOT, timeout=120):
    return subprocess.run([sys.executable, "-c", BOOT, *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def stable(rows):
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


def edge_gain(r1: float, r2: float, K: int, s11: float = 30.0) -> float:
    """w_e - m_e of one edge-game (Eq. V_k - lvl1), independent of the meta-game."""
    S = s11 * np.array([[1.0, 1.0], [r1, r2]])
    return solve_edge_game(S, K).value - K * S[1, 1]


# --- the file model ---------------------------------------------------------------------------

def test_sweep_expands_to_cartesian_product_with_names(tmp_path):
    b = write(tmp_path / "b.toml", f"""
[defaults]
roadmap = "{SIMPLE}"
[[job]]
name = "s"
seed = 5
repeat = 2
[job.sweep]
r1 = [1.5, 2.0, 3]
r2 = [0.2, 0.5]
stages."S-T" = [4, 8]
""")
    jobs = load_batch(b)
    assert len(jobs) == 3 * 2 * 2 * 2
    assert jobs[0].name == "s[r1=1.5,r2=0.2,stages.S-T=4,seed=5]"
    assert jobs[1].name == "s[r1=1.5,r2=0.2,stages.S-T=4,seed=6]"
    assert jobs[-1].name == "s[r1=3,r2=0.5,stages.S-T=8,seed=6]"
    combos = {(j.params["r1"], j.params["r2"], j.params["stages"]["S-T"], j.params["seed"])
              for j in jobs}
    assert len(combos) == 24 and len({j.key for j in jobs}) == 24
    assert [j.index for j in jobs] == list(range(24))
    assert all(j.action == "plan" and j.base == "s" for j in jobs)


@settings(max_examples=25, deadline=None)
@given(st.dictionaries(st.sampled_from(["r1", "r2", "s11", "seed", "detections"]),
                       st.lists(st.integers(1, 9), min_size=1, max_size=4, unique=True),
                       min_size=1, max_size=4),
       st.integers(1, 3))
def test_sweep_size_names_and_keys_property(sweep, repeat):
    jobs = parse_batch({"job": [{"name": "p", "roadmap": "x.json", "sweep": sweep,
                                 "repeat": repeat}]})
    assert len(jobs) == math.prod(len(v) for v in sweep.values()) * repeat
    assert len({j.name for j in jobs}) == len(jobs)
    for j in jobs:
        for k, v in j.sweep.items():
            want = v + (j.params["seed"] - j.sweep["seed"] if k == "seed" else 0)
            assert j.params[k] == want and f"{k}={v}" in j.name
    # the key is a function of what is computed, not of the name or the position
    same = parse_batch({"job": [{"name": "other", "roadmap": "x.json", "sweep": sweep,
                                 "repeat": repeat}]})
    assert [j.key for j in same] == [j.key for j in jobs]


def test_generate_sweep_repeat_seeds_and_defaults_merge():
    jobs = parse_batch({"defaults": {"generate": {"kind": "sparse", "stage_scale": 5},
                                     "seed": 10},
                        "job": [{"name": "g", "generate": {"degree": [2, 3]}, "repeat": 3,
                                 "sweep": {"generate": {"n": [4, 6]}}},
                                {"name": "file", "roadmap": "simple.json"}]})
    assert len(jobs) == 7
    g = jobs[:6]
    assert [(j.params["generate"]["n"], j.params["seed"]) for j in g] == \
        [(4, 10), (4, 11), (4, 12), (6, 10), (6, 11), (6, 12)]
    assert all(j.params["generate"]["seed"] == j.params["seed"] for j in g)
    assert all(j.params["generate"]["stage_scale"] == 5 and j.params["generate"]["degree"]
               == [2, 3] for j in g)
    assert "generate" not in jobs[6].params and jobs[6].params["roadmap"] == "simple.json"


BAD = [
    ("[[job]\nroadmap = 'a.json'\n", "invalid TOML"),
    ("[[job]]\nroadmap = 'a.json'\nrunz = 3\n", "job 1: runz: unknown key (did you mean 'runs'?)"),
    ("[[job]]\nname = 'x'\nroadmap = 'a.json'\n[job.sweep]\nr1 = [1, 'a']\n",
     "job 1 ('x'): sweep.r1[1]: must be a finite number, got string 'a'"),
    ("[[job]]\nname = 'x'\nroadmap = 'a.json'\n[job.sweep]\nr1 = 2\n",
     "job 1 ('x'): sweep.r1: must be a non-empty list"),
    ("[[job]]\nroadmap = 'a.json'\n[[job]]\nname = 'two'\nroadmap = 'a.json'\n"
     "generate = {kind = 'sparse', n = 5}\n", "job 2 ('two'): roadmap: give either"),
    ("[[job]]\nname = 'x'\nroadmap = 'a.json'\nstage_cost = [[30, 30], [70, 10]]\nr1 = 2\n",
     "job 1 ('x'): stage_cost: give either stage_cost or r1/r2/s11"),
    ("[[job]]\nname = 'x'\nroadmap = 'a.json'\naction = 'fli'\n",
     "job 1 ('x'): action: must be one of 'plan', 'simulate', 'fly'"),
    ("[[job]]\nname = 'g'\ngenerate = {kind = 'sparse', n = 5, k = 3}\n",
     "job 1 ('g'): generate.k: only for kind 'geometric'"),
    ("[[job]]\nname = 'x'\nroadmap = 'a.json'\nstage_cost = [[1, 2], [3]]\n",
     "job 1 ('x'): stage_cost: row 1 has 1 entries, expected 2"),
    ("[defaults]\nseed = -1\n[[job]]\nroadmap = 'a.json'\n", "defaults: seed: must be >= 0"),
    ("jobs = 1\n", "jobs: unknown key (did you mean 'job'?)"),
    ("name = 'empty'\n", "job: no [[job]] tables"),
    ("[[job]]\nname = 'x'\n", "job 1 ('x'): roadmap: missing"),
]


@pytest.mark.parametrize("text, expected", BAD)
def test_toml_errors_are_one_line_naming_file_job_and_key(tmp_path, text, expected):
    b = write(tmp_path / "bad.toml", text)
    with pytest.raises(BatchError) as exc:
        load_batch(b)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{b}: ")
    assert expected in msg


def test_cli_bad_batch_is_exit_2_one_line(tmp_path):
    b = write(tmp_path / "bad.toml", "[[job]]\nname = 'x'\nroadmap = 'a.json'\nsolver = 'lp'\n")
    r = cli("batch", b, "--out", tmp_path / "o")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "job 1 ('x'): solver: must be one of" in r.stderr
    r = cli("batch", tmp_path / "nope.toml")
    assert r.returncode == 2 and "nope.toml: file not found" in r.stderr


# --- running ----------------------------------------------------------------------------------

def mixed_batch(tmp_path: Path, *, fly: bool = False) -> Path:
    flights = """
[[job]]
name = "flight"
action = "fly"
speedup = 100
repeat = 2
""" if fly else ""
    return write(tmp_path / "mixed.toml", flights + f"""
[defaults]
roadmap = "{SIMPLE}"

[[job]]
name = "sens"
track = ["S", "T"]
[job.sweep]
r1 = [1.5, 2.0, 2.3333333333333335, 3.0, 4.0]
r2 = [0.0, 0.2, 0.3333333333333333, 0.5]

[[job]]
name = "sim"
action = "simulate"
runs = 4000
[job.sweep]
seed = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]

[[job]]
name = "rand"
generate = {{kind = "sparse", n = 8}}
repeat = 20

[[job]]
name = "broken"
roadmap = "missing-roadmap.json"

[[job]]
name = "bad-edge"
stages = {{"S-Q" = 3}}
""")


def test_batch_of_54_jobs_every_row_present_broken_ones_failed(tmp_path):
    jobs = load_batch(mixed_batch(tmp_path, fly=True))
    assert len(jobs) == 54
    res = run_batch(jobs, out=tmp_path / "out", workers=2)
    assert res.jobs == len(res.rows) == 54 and res.ok == 52 and res.failed == 2
    flights = [r for r in res.rows if r["action"] == "fly"]
    assert len(flights) == 2 and all(r["status"] == "ok" and r["flown_stages"] == 6
                                     for r in flights)
    assert [r["name"] for r in res.rows] == [j.name for j in jobs]
    by = {r["name"]: r for r in res.rows}
    broken = by["broken"]
    assert broken["status"] == "failed" and "missing-roadmap.json: file not found" in \
        broken["error"] and "\n" not in broken["error"]
    assert by["bad-edge"]["status"] == "failed"
    assert "stages.S-Q: no edge 'S-Q' in the roadmap" in by["bad-edge"]["error"]
    # the paper's point, by hand (test_cli_plan) and by the edge-games alone
    paper = by["sens[r1=2.3333333333333335,r2=0.3333333333333333]"]
    assert paper["value"] == pytest.approx(W_SIMPLE, rel=1e-9)
    assert paper["heuristic_value"] == pytest.approx(L_SIMPLE, rel=1e-9)
    for r in res.rows:
        if r["job"] == "sens":
            d3, d6 = edge_gain(r["r1"], r["r2"], 3), edge_gain(r["r1"], r["r2"], 6)
            assert r["value"] == pytest.approx(180 * r["r2"] + d3 * d6 / (d3 + d6), rel=1e-9)
            assert r["p_track"] == pytest.approx(d3 / (d3 + d6), rel=1e-9)
        if r["action"] == "simulate":
            assert r["runs"] == 4000 and abs(r["mean_cost"] - W_SIMPLE) < 6 * r["stderr"]
        if r["job"] == "rand":
            assert r["status"] == "ok" and r["ratio"] <= 1 + 1e-9 and r["n_nodes"] == 8
    assert len({r["mean_cost"] for r in res.rows if r["action"] == "simulate"}) == 10
    files = [read_rows(tmp_path / "out" / "results.jsonl"),
             read_rows(tmp_path / "out" / "results.csv")]
    for rows in files:
        assert [r["name"] for r in rows] == [j.name for j in jobs]
        assert [r["status"] for r in rows] == [r["status"] for r in res.rows]
    assert files[1][0]["value"] == res.rows[0]["value"]            # CSV keeps full precision
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "out" / "results.parquet").num_rows == 54


def test_results_identical_whatever_the_number_of_workers(tmp_path):
    jobs = [j for j in load_batch(mixed_batch(tmp_path)) if j.base in ("sim", "rand", "broken")]
    jobs = jobs[:16] + jobs[-1:]
    one = run_batch(jobs, out=tmp_path / "w1", workers=1)
    two = run_batch(jobs, out=tmp_path / "w2", workers=2)
    inline = run_batch(jobs, workers=0)
    assert stable(one.rows) == stable(two.rows) == stable(inline.rows)
    assert one.workers == 1 and two.workers == 2 and inline.engine == "inline"
    assert stable(read_rows(tmp_path / "w1")) == stable(read_rows(tmp_path / "w2"))


def crash_or_value(job, rrd_dir):
    """A test runner: a job named 'crash' kills its worker process."""
    if job.base == "crash":
        os._exit(3)
    time.sleep(0.05)
    return {"value": float(job.params["seed"])}


def test_a_worker_that_dies_fails_only_its_own_job(tmp_path):
    tables = [{"name": "ok", "roadmap": "x.json", "sweep": {"seed": list(range(6))}},
              {"name": "crash", "roadmap": "x.json"},
              {"name": "after", "roadmap": "x.json", "sweep": {"seed": [7, 8, 9]}}]
    res = run_batch(tables, workers=2, runner=crash_or_value)
    by = {r["name"]: r for r in res.rows}
    assert res.jobs == len(res.rows) == 10
    assert by["crash"]["status"] == "failed" and "worker process died" in by["crash"]["error"]
    assert res.ok == 9
    assert [r["value"] for r in res.rows if r["status"] == "ok"] == \
        [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 8.0, 9.0]


def slow_batch(tmp_path: Path, n: int = 20) -> Path:
    return write(tmp_path / "slow.toml", f"""
[[job]]
name = "slow"
roadmap = "{SIMPLE}"
action = "simulate"
runs = 300000
[job.sweep]
seed = {list(range(n))}
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL],
                         ids=["ctrl-c", "sigterm", "sigkill"])
def test_resume_after_kill_does_no_finished_job_twice(tmp_path, sig):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) and SIGTERM stop
    cleanly (exit 130, rows saved); SIGKILL leaves the appended rows and a cut last line."""
    batch, out = slow_batch(tmp_path), tmp_path / "out"
    journal = out / "results.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", BOOT, "batch", str(batch), "--out", str(out),
                             "--workers", "2"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_ctrl_c_default)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if journal.exists() and journal.read_text().count("\n") >= 4:
                break
            time.sleep(0.01)
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=30)   # the pipes close when the workers are gone too
    finally:
        try:  # nothing of ours left behind, whatever happened above
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if sig != signal.SIGKILL:
        assert proc.returncode == 130 and "interrupted" in err and "--resume" in err
    before = {r["key"]: r for r in read_rows(journal) if r["status"] == "ok"}
    assert 4 <= len(before) < 20
    with open(journal, "a") as f:     # a row cut short by the kill
        f.write('{"index": 19, "name": "slow[seed=19]", "status": "o')
    res = run_batch(batch, out=out, workers=2, resume=True)
    assert res.ok == 20 and res.reused == len(before) and res.ran == 20 - len(before)
    runs_before = {r["run"] for r in before.values()}
    for row in res.rows:
        if row["key"] in before:          # not executed again: the row of the first run
            assert row["run"] in runs_before and row["started"] == before[row["key"]]["started"]
        else:
            assert row["run"] not in runs_before
    final = read_rows(out / "results.csv")
    assert [r["name"] for r in final] == [f"slow[seed={i}]" for i in range(20)]
    again = run_batch(batch, out=out, workers=2, resume=True)
    assert again.ran == 0 and again.reused == 20


def test_interrupt_saves_what_finished(tmp_path):
    calls = []

    def runner(job, rrd_dir):
        calls.append(job.name)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return {"value": 1.0}

    jobs = parse_batch({"job": [{"name": "i", "roadmap": "x.json",
                                 "sweep": {"seed": list(range(10))}}]})
    with pytest.raises(BatchInterrupted) as exc:
        run_batch(jobs, out=tmp_path / "o", workers=0, runner=runner)
    r = exc.value.result
    assert r.interrupted and r.ok == 3 and r.missing == 7
    assert [x["name"] for x in read_rows(tmp_path / "o" / "results.csv")] == \
        ["i[seed=0]", "i[seed=1]", "i[seed=2]"]


def test_rrd_writes_one_recording_per_job(tmp_path):
    jobs = parse_batch({"job": [{"name": "r", "roadmap": str(SIMPLE),
                                 "sweep": {"r1": [2.0, 3.0]}}]})
    res = run_batch(jobs, out=tmp_path / "o", workers=0, rrd=True)
    assert res.ok == 2
    paths = [Path(r["rrd"]) for r in res.rows]
    assert len(set(paths)) == 2
    for p in paths:
        assert p.parent == tmp_path / "o" / "rrd" and p.stat().st_size > 1000


def test_dask_engine_same_rows_as_processes(tmp_path):
    from distributed import LocalCluster

    jobs = [j for j in load_batch(mixed_batch(tmp_path)) if j.base in ("sens", "sim", "broken")]
    ref = run_batch(jobs, workers=0)
    # in-process workers (inproc:// transport: no sockets at all)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        res = run_batch(jobs, out=tmp_path / "d", engine="dask",
                        scheduler=cluster.scheduler_address)
    assert res.engine == "dask" and res.jobs == len(jobs)
    assert stable(res.rows) == stable(ref.rows)


def test_cli_dask_engine_local_cluster_on_loopback(tmp_path):
    b = write(tmp_path / "d.toml", f"""
[[job]]
name = "d"
roadmap = "{SIMPLE}"
[job.sweep]
r1 = [1.5, 2.3333333333333335, 3.0]
""")
    r = cli("batch", b, "--out", tmp_path / "o", "--engine", "dask", "--workers", "2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["engine"] == "dask" and out["ok"] == 3
    rows = read_rows(tmp_path / "o")
    assert rows[1]["value"] == pytest.approx(W_SIMPLE, rel=1e-9)
    r = cli("batch", b, "--scheduler", "tcp://127.0.0.1:1")
    assert r.returncode == 2 and "--scheduler needs --engine dask" in r.stderr


# --- fly jobs ---------------------------------------------------------------------------------

def test_batch_fly_jobs_fly_or_fail_cleanly(tmp_path):
    """Real flights on the embedded vehicle, seeded per job."""
    jobs = parse_batch({"job": [{"name": "f", "roadmap": str(SIMPLE), "action": "fly",
                                 "speedup": 100, "repeat": 2},
                                {"name": "p", "roadmap": str(SIMPLE)}]})
    res = run_batch(jobs, out=tmp_path / "o", workers=2)
    assert res.jobs == 3 and res.rows[2]["status"] == "ok"
    flights = res.rows[:2]
    for r in flights:
        assert r["status"] == "ok", r["error"]
        assert r["expected_cost"] == pytest.approx(W_SIMPLE, rel=1e-9)
        assert r["path"] in ("S -> T", "S -> 1 -> T") and r["cost"] >= 0
        assert isinstance(r["detections"], int) and r["flown_stages"] == 6
    assert [r["seed"] for r in flights] == [0, 1]


def test_batch_fly_unavailable_is_a_failed_row(monkeypatch):
    monkeypatch.setitem(sys.modules, "mission.flight.fly", None)       # import mission.flight.fly -> error
    jobs = parse_batch({"job": [{"name": "f", "roadmap": str(SIMPLE), "action": "fly"},
                                {"name": "p", "roadmap": str(SIMPLE)}]})
    res = run_batch(jobs, workers=0)
    assert res.rows[0]["status"] == "failed"
    assert res.rows[0]["error"].startswith("fly is not available: ")
    assert res.rows[1]["status"] == "ok" and res.rows[1]["value"] == pytest.approx(W_SIMPLE)


def interval(job, rrd_dir):
    t0 = time.time()
    time.sleep(0.3)
    return {"value": t0, "cost": time.time()}


def test_batch_fly_jobs_on_one_vehicle_run_one_at_a_time():
    jobs = parse_batch({"defaults": {"roadmap": "x.json"},
                        "job": [{"name": "f", "action": "fly", "repeat": 3},
                                {"name": "p", "repeat": 3}]},
                       connect="udpout:127.0.0.1:14550")
    assert all(j.params["connect"] == "udpout:127.0.0.1:14550" for j in jobs[:3])
    assert all("connect" not in j.params for j in jobs[3:])
    res = run_batch(jobs, workers=3, runner=interval)
    spans = sorted((r["value"], r["cost"]) for r in res.rows if r["action"] == "fly")
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))    # no two flights overlap
    plans = [(r["value"], r["cost"]) for r in res.rows if r["action"] == "plan"]
    assert any(p[0] < f[1] and f[0] < p[1] for p in plans for f in spans)  # others in parallel


# --- the paper's batches, plot, example -------------------------------------------------------

def test_tables_batch_expands_and_a_subset_matches_between_solvers():
    jobs = load_batch(MISSIONS / "batch-tables.toml")
    assert len(jobs) == 2 * 6 * 2 * 100
    count: dict = {}
    for j in jobs:
        g = j.params["generate"]
        k = (g["kind"], g["n"], j.params["solver"])
        count[k] = count.get(k, 0) + 1
        assert g["seed"] == j.params["seed"] and j.action == "plan"
    assert set(count.values()) == {100}
    assert {k[1] for k in count} == {4, 6, 8, 10, 12, 14}
    assert {k[0] for k in count} == {"sparse", "complete"}
    assert {k[2] for k in count} == {"enumerate", "double-oracle"}
    subset = [j for j in jobs if j.params["seed"] < 2 and j.params["generate"]["n"] <= 8]
    res = run_batch(subset, workers=0)
    assert res.ok == len(subset) == 24
    pairs: dict = {}
    for r in res.rows:
        assert r["solver"] == r["requested_solver"] and r["ratio"] <= 1 + 1e-9
        pairs.setdefault((r["kind"], r["n"], r["seed"]), []).append(r["value"])
    for vals in pairs.values():
        assert len(vals) == 2 and vals[0] == pytest.approx(vals[1], rel=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.floats(1.05, 6.0), st.floats(0.0, 0.95))
def test_sensitivity_rows_are_equilibria_of_the_simple_network(r1, r2):
    """No unilateral deviation: both paths cost 60 nominally, so the defender must make the
    attacker indifferent between S-T and the detour (p d6 = (1 - p) d3) and vice versa."""
    jobs = parse_batch({"job": [{"name": "e", "roadmap": str(SIMPLE), "r1": r1, "r2": r2,
                                 "track": ["S", "T"]}]})
    row = run_batch(jobs, workers=0).rows[0]
    d3, d6 = edge_gain(r1, r2, 3), edge_gain(r1, r2, 6)
    p = d3 / (d3 + d6)
    assert row["p_track"] == pytest.approx(p, rel=1e-9, abs=1e-12)
    assert row["p_attack_track"] == pytest.approx(p, rel=1e-9, abs=1e-12)
    gains = (row["p_track"] * d6, (1 - row["p_track"]) * d3)      # attacker: hit S-T / detour
    assert abs(gains[0] - gains[1]) <= 1e-9 * max(1.0, row["value"])
    assert row["value"] == pytest.approx(180 * r2 + gains[0], rel=1e-9)   # m = 6 s22


def test_sensitivity_batch_expands_and_the_paper_point_is_in_it():
    jobs = load_batch(MISSIONS / "batch-sensitivity.toml")
    by = {}
    for j in jobs:
        by.setdefault(j.base, []).append(j)
    assert {k: len(v) for k, v in by.items()} == {"fig-r1": 48, "fig-r2": 33, "fig-stages": 60}
    st_jobs = [j for j in by["fig-stages"] if j.params["stages"] == {"S-T": 6, "S-1,1-T": 3}]
    res = run_batch(st_jobs, workers=0)
    assert res.rows[0]["value"] == pytest.approx(W_SIMPLE, rel=1e-9)
    d3, d6 = edge_gain(7 / 3, 1 / 3, 3), edge_gain(7 / 3, 1 / 3, 6)
    assert res.rows[0]["p_track"] == pytest.approx(d3 / (d3 + d6), rel=1e-9)   # ~0.39


def test_demo_batch_parses_with_fly_jobs_and_connect_override():
    jobs = load_batch(MISSIONS / "batch-demo.toml", connect="udpout:127.0.0.1:14550")
    actions = [j.action for j in jobs]
    assert {"plan", "simulate", "fly"} <= set(actions) and actions.count("fly") == 2
    assert all(j.params["connect"] == "udpout:127.0.0.1:14550" for j in jobs
               if j.action == "fly")
    plain = load_batch(MISSIONS / "batch-demo.toml")
    assert [j.key for j in plain if j.action != "fly"] == \
        [j.key for j in jobs if j.action != "fly"]
    assert [j.key for j in plain if j.action == "fly"] != \
        [j.key for j in jobs if j.action == "fly"]


def test_cli_batch_json_dry_run_and_plot_pngs(tmp_path):
    b = write(tmp_path / "small.toml", f"""
[defaults]
roadmap = "{SIMPLE}"
[[job]]
name = "fig"
track = ["S", "T"]
[job.sweep]
r1 = [1.5, 2.5, 4.0]
r2 = [0.2, 0.5]
[[job]]
name = "gen"
generate = {{kind = "complete", n = 5}}
repeat = 3
[job.sweep]
solver = ["enumerate", "flow"]
""")
    r = cli("batch", b, "--dry-run", "--json")
    assert r.returncode == 0 and len(json.loads(r.stdout)["jobs"]) == 12
    out = tmp_path / "res"
    r = cli("batch", b, "--out", out, "--workers", "2", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["ok"] == 12 and summary["failed"] == 0 and set(summary["files"]) >= \
        {"csv", "jsonl"}
    r = cli("plot", out / "results.csv", "-o", tmp_path / "figs")
    assert r.returncode == 0, r.stderr
    assert "fig: 6 jobs, x = r1, lines: r2" in r.stdout
    assert "solvers enumerate vs flow: max |W_NE difference|" in r.stdout
    pngs = sorted((tmp_path / "figs").glob("*.png"))
    assert [p.name for p in pngs] == ["fig.png"]      # "gen" sweeps no number: a table only
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    r = cli("batch", write(tmp_path / "f.toml", "[[job]]\nroadmap = 'nope.json'\n"), "--out",
            tmp_path / "f", "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["failures"][0]["error"].endswith(
        "nope.json: file not found")


def test_example_script_runs():
    r = subprocess.run([sys.executable, str(MISSIONS / "example_script.py")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "W_NE = 86.6483" in r.stdout and "L_SEA = 127.7598" in r.stdout
    assert "10^4 sorties" in r.stdout and r.stdout.count("\n") >= 13


def test_jobs_from_accepts_jobs_and_tables_but_not_a_mixture():
    jobs = jobs_from([{"roadmap": "a.json"}, {"roadmap": "b.json"}])
    assert [j.name for j in jobs] == ["a-plan", "b-plan"] and isinstance(jobs[0], Job)
    again = jobs_from(list(reversed(jobs)))
    assert [j.index for j in again] == [0, 1] and again[0].name == "b-plan"
    assert jobs[0].key == job_key("plan", jobs[0].params, jobs[0].roadmap_path())
    with pytest.raises(BatchError, match="only Job objects or only job tables"):
        jobs_from([jobs[0], {"roadmap": "a.json"}])
    with pytest.raises(BatchError, match="resume needs an output folder"):
        run_batch(jobs, resume=True)



def test_attacker_keys_sweep_fixed_attackers_against_the_equilibrium(tmp_path):
    # against fixed, non-equilibrium attackers the secure mixed route costs <= W_NE (+ noise)
    b = write(tmp_path / "attackers.toml", f"""
[[job]]
name = "fixed"
action = "simulate"
roadmap = "{SIMPLE}"
runs = 20000
seed = 3
attack_edge = "S,T"
sweep = {{ attack_policy = ["always", "never"] }}

[[job]]
name = "eq"
action = "simulate"
roadmap = "{SIMPLE}"
runs = 20000
seed = 3
attack_policy = "equilibrium"
""")
    jobs = load_batch(b)
    assert [j.params.get("attack_policy") for j in jobs] == ["always", "never", "equilibrium"]
    assert [j.params.get("attack_edge") for j in jobs] == ["S,T", "S,T", None]
    res = run_batch(jobs, out=tmp_path / "out", workers=0)
    assert res.ok == 3, res.rows
    for r in res.rows:
        assert r["mean_cost"] <= W_SIMPLE + 3 * r["stderr"]
    by = {r["name"]: r for r in res.rows}
    eq = by["eq"]
    assert abs(eq["mean_cost"] - W_SIMPLE) <= 3 * eq["stderr"]
    always, never = ([r for name, r in by.items() if p in name][0] for p in ("always", "never"))
    assert always["mean_cost"] != never["mean_cost"]                # the keys take effect


@pytest.mark.parametrize("line, needle", [
    ('attack_edge = "S"', "attack_edge: must be two node ids"),
    ('attack_policy = "sometimes"', "attack_policy: must be one of"),
    ('physical_attack = "jam"', "physical_attack: must be one of"),
])
def test_attacker_keys_bad_values_are_one_line(tmp_path, line, needle):
    b = write(tmp_path / "bad.toml",
              f'[[job]]\nname = "x"\naction = "fly"\nroadmap = "{SIMPLE}"\n{line}\n')
    with pytest.raises(BatchError) as info:
        load_batch(b)
    msg = str(info.value)
    assert needle in msg and msg.startswith(f"{b}: ") and "\n" not in msg


def test_sitl_batch_flies_with_gps_glitches_on_a_vehicle_given_by_connect(tmp_path):
    # missions/batch-sitl.toml against the embedded vehicle (ArduPilot personality, SITL's
    # glitch parameters) given with --connect, as a user without SITL would run it
    from mission.vehicle.sim import Vehicle
    from planner.roadmap import load_roadmap

    rm = load_roadmap(SIMPLE)
    home = (float(rm.lat[rm.start]), float(rm.lon[rm.start]), float(rm.origin[2]))
    jobs = load_batch(MISSIONS / "batch-sitl.toml")
    assert len(jobs) == 5 and all(j.action == "fly" and j.params["physical_attack"] == "gps-glitch"
                                  for j in jobs)
    # the shipped file as it is, beside its roadmap at 10 m (tests/lowflight.py): the same jobs,
    # stages and attacks, a shorter climb and descent in each of the five sorties
    batch = tmp_path / "batch-sitl.toml"
    batch.write_text((MISSIONS / "batch-sitl.toml").read_text())
    write_low(SIMPLE, tmp_path)
    with Vehicle("udpin:127.0.0.1:0", speedup=40, home=home, boot_seconds=0.05,
                 prearm_seconds=0.05) as v:
        res = run_batch(batch, out=tmp_path / "out", workers=2, connect=v.connect_url)
        params = v.params
        log = v.param_log
    assert res.ok == 5, [r.get("error") for r in res.rows]
    assert all(r["fly_completed"] for r in res.rows)
    # glitches were written during the flights and every one was cleared
    glitch = [(t, name, value) for t, name, value in log if "GLTCH" in name]
    assert any(value != 0 for _, _, value in glitch)
    assert all(value == 0 for name, value in params.items() if "GLTCH" in name)
    never = [r for r in res.rows if r["name"].endswith("attack_policy=never]")]
    assert len(never) == 1 and never[0]["detections"] == 0
