"""WAITR's warm time against a revision's: `python bench/bench_planner_versus.py --against REV`.

Checks REV out into a temporary git worktree and times the default plan_waitr of both trees on
bench_planner's scales (each tree's own build_problem, seed 0), in separate processes that take
turns, ROUNDS times; each line keeps the best of every run (other processes on a shared machine
only ever add time). One JSON line per scale: both times in ms and this tree's ratio to REV's.
The peer is the other revision, measured in the same run.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPEATS = {"paper": 60, "paper+lattice0.5": 60, "paper+lattice0.25": 40, "medium": 15, "large": 3}


def child(scale_name: str, repeats: int) -> None:
    """Print the best warm ms of this tree's default WAITR on one scale (run inside the tree)."""
    from bench_planner import SCALES, build_problem

    from app.planner.waitr import plan_waitr

    scale = next(s for s in SCALES if s.name == scale_name)
    problem = build_problem(scale)
    plan_waitr(problem)  # warm: the reach tables and matrices are cached from here on
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        plan_waitr(problem)
        best = min(best, time.perf_counter() - started)
    print(best * 1000.0)


def measure(tree: Path, scale: str, repeats: int) -> float:
    """One child run in a tree: its best warm ms."""
    # The tree's app and bench_planner first; this file's directory only for this module.
    paths = [str(tree), str(tree / "bench"), str(ROOT / "bench")]
    code = (
        f"import sys; sys.path[:0] = {paths!r}; "
        f"import bench_planner_versus as v; v.child({scale!r}, {repeats})"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tree, capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    """Time both trees in turns and print a line per scale."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="a git revision, e.g. main or 51d9d3f")
    parser.add_argument("--scales", nargs="*", default=list(REPEATS), choices=list(REPEATS))
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="waitr-versus-") as tmp:
        other = Path(tmp) / "tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(other), args.against],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        try:
            for scale in args.scales:
                best = {"this": float("inf"), "against": float("inf")}
                for _ in range(args.rounds):
                    for name, tree in (("against", other), ("this", ROOT)):
                        best[name] = min(best[name], measure(tree, scale, REPEATS[scale]))
                record = {
                    "bench": "planner_versus",
                    "scale": scale,
                    "against": args.against,
                    "against_ms": round(best["against"], 3),
                    "this_ms": round(best["this"], 3),
                    "ratio": round(best["this"] / best["against"], 3),
                }
                print(json.dumps(record), flush=True)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, check=False
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
