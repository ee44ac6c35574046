"""Wall time and peak memory of `secure-route plan` on big roadmap files (not a test).

Generates k-nearest-neighbour geometric roadmaps (planner.generate.geometric_roadmap) of the given
sizes once into --dir, then times the whole command as a user runs it — process start, imports,
JSON parsing and validation, edge-games, the exact solver and Algorithm 1, output — with
``--solver algorithm1`` on the same file for the ratio. Peak RSS comes from getrusage of the child.

    .venv/bin/python bench/bench_plan_cli.py --sizes 100000 1000000
Targets (issue 2): 10^5 nodes <= 3 s wall; 10^6 nodes <= 30 s and <= 4 GB peak.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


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


def run(path: Path, solver: str) -> tuple[float, float, str]:
    exe = str(Path(sys.executable).with_name("secure-route"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t = time.perf_counter()
    r = subprocess.run([exe, "plan", str(path), "--solver", solver], capture_output=True,
                       text=True)
    wall = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if r.returncode != 0:
        raise SystemExit(f"plan failed: {r.stderr.strip()}")
    solver_line = next((ln for ln in r.stdout.splitlines() if ln.startswith("solver")), "")
    return wall, max(peak, before) / 1024.0, solver_line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--dir", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")))
    ap.add_argument("--solver", default="auto")
    args = ap.parse_args()
    print(f"{'nodes':>9} {'plan wall s':>12} {'A1 wall s':>10} {'ratio':>6} {'peak MB':>9}  solver")
    for n in args.sizes:
        path = ensure_file(n, args.dir)
        a1, _, _ = run(path, "algorithm1")
        wall, peak, line = run(path, args.solver)
        print(f"{n:>9} {wall:>12.2f} {a1:>10.2f} {wall / a1:>6.2f} {peak:>9.0f}  {line}",
              flush=True)


if __name__ == "__main__":
    main()
