"""Wall time and peak memory of `secure-route plan`, start-up included (not a test).

Everything is measured side by side in one run, as medians of ``--runs`` child processes:

* start-up: ``python -c "import numpy"`` (the yardstick), ``secure-route --help``, each command's
  ``--help``, an error on a missing file, and ``plan missions/simple.json --json``;
* big roadmaps (k-nearest-neighbour geometric roadmaps from planner.generate, generated once
  into --dir): ``plan FILE`` (text), ``plan FILE --json``, ``plan FILE --solver algorithm1``, and
  the solve alone in this process (load + solve, no start-up, no output), and the load alone
  (``load_roadmap``: read, parse, validate) timed inside fresh children. Peak RSS per child
  comes from wait4's rusage.

    .venv/bin/python bench/bench_plan_cli.py --sizes 10000 100000 1000000
Targets (issue 12): simple.json --json <= 1.5x import numpy; --help and errors <= 0.3 s;
plan --json <= 1.3x plan (text) at every size; 10^5 --json <= 3 s; 10^6 <= 15 s and <= 2 GB;
loading a 10^6-node file <= 3 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
EXE = str(Path(sys.executable).with_name("secure-route"))


def ensure_file(n: int, directory: Path) -> Path:
    path = directory / f"geometric-{n}.json"
    if not path.exists():
        from planner.generate import geometric_roadmap
        from planner.roadmap import save_roadmap

        t = time.perf_counter()
        save_roadmap(geometric_roadmap(n, seed=1), path)
        print(f"generated {path} ({path.stat().st_size / 1e6:.0f} MB) in "
              f"{time.perf_counter() - t:.1f} s", flush=True)
    return path


def child(cmd: list[str], ok=(0,)) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one child process running ``cmd``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace").strip()
    p.stderr.close()
    if p.returncode not in ok:
        raise SystemExit(f"{' '.join(cmd)} -> exit {p.returncode}: {err}")
    return wall, usage.ru_maxrss / 1024.0


def median(cmd: list[str], runs: int, ok=(0,)) -> tuple[float, float]:
    res = [child(cmd, ok) for _ in range(runs)]
    return statistics.median(r[0] for r in res), max(r[1] for r in res)


def startup(runs: int) -> None:
    child([EXE, "plan", str(ROOT / "missions/simple.json"), "--json"])   # warm the .pyc cache
    numpy, _ = median([sys.executable, "-c", "import numpy"], runs)
    rows = [("python -c 'import numpy'", numpy),
            ("plan missions/simple.json --json",
             median([EXE, "plan", str(ROOT / "missions/simple.json"), "--json"], runs)[0]),
            ("plan missing.json (error)",
             median([EXE, "plan", "/nonexistent/missing.json"], runs, ok=(2,))[0]),
            ("secure-route --help", median([EXE, "--help"], runs)[0])]
    from mission.cli.app import COMMANDS

    rows += [(f"{c} --help", median([EXE, c, "--help"], runs)[0]) for c in COMMANDS]
    print(f"{'start-up':<36} {'wall ms':>8} {'/numpy':>7}")
    for name, wall in rows:
        print(f"{name:<36} {wall * 1e3:>8.0f} {wall / numpy:>7.2f}", flush=True)
    print()


def in_process(path: Path) -> float:
    from planner.roadmap import load_roadmap
    from planner.route import solve

    t = time.perf_counter()
    solve(load_roadmap(path))
    return time.perf_counter() - t


LOAD = ("import sys, time; sys.path.insert(0, sys.argv[2]); from planner.roadmap import "
        "load_roadmap; t = time.perf_counter(); load_roadmap(sys.argv[1]); "
        "print(time.perf_counter() - t)")


def load_seconds(path: Path, runs: int) -> float:
    """Median seconds of ``load_roadmap`` (read, parse, validate) in fresh child processes,
    as the first thing a ``plan`` does after its imports."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return statistics.median(
        float(subprocess.run([sys.executable, "-c", LOAD, str(path), str(ROOT)], env=env,
                             check=True, capture_output=True, text=True).stdout)
        for _ in range(runs))


def big(sizes: list[int], directory: Path, runs: int) -> None:
    numpy, _ = median([sys.executable, "-c", "import numpy"], runs)
    print(f"{'nodes':>9} {'load s':>7} {'solve s':>8} {'text s':>7} {'json s':>7} {'A1 s':>6} "
          f"{'json/text':>9} {'json/solve':>10} {'json/numpy':>10} {'peak MB':>8}")
    for n in sizes:
        path = ensure_file(n, directory)
        reps = runs if n <= 100_000 else 1
        load = load_seconds(path, max(3, reps))
        solve = min(in_process(path) for _ in range(reps))
        text, _ = median([EXE, "plan", str(path)], reps)
        js, peak = median([EXE, "plan", str(path), "--json"], reps)
        a1, _ = median([EXE, "plan", str(path), "--solver", "algorithm1"], reps)
        print(f"{n:>9} {load:>7.2f} {solve:>8.2f} {text:>7.2f} {js:>7.2f} {a1:>6.2f} {js / text:>9.2f} "
              f"{js / solve:>10.2f} {js / numpy:>10.1f} {peak:>8.0f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--dir", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")))
    ap.add_argument("--runs", type=int, default=5, help="children per start-up median")
    ap.add_argument("--no-startup", action="store_true")
    args = ap.parse_args()
    if not args.no_startup:
        startup(args.runs)
    if args.sizes:
        big(args.sizes, args.dir, max(1, args.runs // 2))


if __name__ == "__main__":
    main()
