"""Agents in parallel: `hfojax reproduce --jobs 1` against `--jobs N` on the same work.

    python -m benchmarks.parallel_agents [--jobs 2] [--iters 1600] [--rounds 5] [--json PATH]

Runs the whole `reproduce` command (training, test episodes, table, figures)
for `--agents` with the quick preset shortened to `--iters` iterations, once
with every agent trained in turn in one process (`--jobs 1`, XLA's threads
over all cores) and once with `--jobs` worker processes, each pinned to its
share of the cores. Prints the wall times and their ratio.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time


def wall_time(jobs: int, args) -> float:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "hfojax", "reproduce", "--preset", "quick", "--out", out,
               "--jobs", str(jobs), "--rounds", str(args.rounds), "--episodes",
               str(args.episodes), "--agents", *args.agents,
               "--set", f"train_iters={args.iters}", "--set", f"chunk_iters={args.iters // 2}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        return time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--iters", type=int, default=1600, help="training iterations per agent")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=100, help="test episodes per round")
    p.add_argument("--agents", nargs="+", default=["ddpg", "ddpg-shaped"])
    p.add_argument("--json")
    args = p.parse_args()
    rows = [{"jobs": j, "agents": args.agents, "rounds": args.rounds, "iters": args.iters,
             "wall_s": wall_time(j, args)} for j in (1, args.jobs)]
    print(f"{'jobs':>5}{'wall s':>9}{'speed-up':>10}")
    for r in rows:
        print(f"{r['jobs']:>5}{r['wall_s']:>9.1f}{rows[0]['wall_s'] / r['wall_s']:>10.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
