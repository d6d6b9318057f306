"""What a run's replay holds at its last checkpoint, per seed: failures, and how far before a goal.

    python experiments/replay_composition.py RUN_DIR [RUN_DIR ...] [--bands 30 60 100]

With the binary reward, a memory's stored Monte Carlo return is R = reward_scale *
gamma^k when it came k steps before a goal of its episode, and 0 when the episode did
not score (`hfojax.learner.staging`). So k = log(R / reward_scale) / log(gamma). Prints one JSON
line per run and seed: the memories stored, the share of failures (R = 0), the share of
all stored memories in each band of k (`--bands 30 60 100`: k < 30, 30 to 59, 60 to 99,
100 or more) and the goal memories' mean R. It also counts the goal episodes stored (one
memory with k = 0 each) beside the training goals of the chunks (metrics.csv) that
overlap the `replay_capacity / n_envs` iterations whose memories a full FIFO ring holds,
which end `staging_window` iterations ago (a memory enters replay that much after its
step): a FIFO ring holds no goal episode from outside those, so what RMR's ring holds
beyond that count it kept from earlier. RMR forgets a memory with probability
exp(-rmr_alpha R), so it keeps the last steps before a goal longest (RESULTS.md, section
"RMR's replay at the setting"). `exploiter_diagnosis.py` reports the positive share too,
beside the critic's values and greedy episodes; this reads the replay alone, in seconds.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from hfojax.env.params import REWARD_BINARY
from hfojax.errors import RunError
from hfojax.study.report import read_metrics
from hfojax.runs.run import Run


def composition(run_dir: str, bands: list[int]) -> list[dict]:
    run = Run.open(run_dir)
    c = run.config
    if c.reward_kind != REWARD_BINARY:
        raise RunError(f"{run_dir}: reward_kind {c.reward_kind}: only a binary-reward run's "
                       "returns say how far before a goal a memory came")
    state, iteration, _ = run.load()
    edges = [0, *bands, np.inf]
    # a full FIFO ring holds the memories of the steps in (newest - window, newest]: a
    # memory enters replay staging_window iterations after its step
    window = c.replay_capacity / c.n_envs
    newest = iteration - c.staging_window
    metrics = read_metrics(run_dir)
    out = []
    for seed in range(run.seeds):
        replay = jax.tree.map(lambda x: x[seed], state.replay)
        ret = run.learner.buffer.contents(replay)["mc_return"]  # numpy, oldest first
        size = ret.size
        goal = ret[ret > 0]
        k = np.log(goal / c.reward_scale) / np.log(c.gamma)
        counts = np.histogram(k, edges)[0]
        rows = [r for r in metrics.get(seed, []) if int(r["iteration"]) <= iteration]
        ends = [int(r["iteration"]) for r in rows]
        recent = [r for r, start, end in zip(rows, [0, *ends], ends)  # chunks that overlap it
                  if end > newest - window and start < newest]
        out.append({
            "run": run_dir, "seed": seed, "iteration": iteration, "stored": size,
            "failures": round(float(np.mean(ret <= 0)), 4) if size else None,
            "steps_before_goal": {f"{a}-{b - 1}" if np.isfinite(b) else f"{a}+":
                                  round(int(n) / max(size, 1), 4)
                                  for a, b, n in zip(edges, edges[1:], counts)},
            "goal_mean_return": round(float(goal.mean()), 4) if goal.size else None,
            "goal_episodes": int(np.sum(np.round(k) == 0)),
            "goals_in_window": sum(int(r["goals"]) for r in recent),
            "window_iterations": round(window)})
    return out


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--bands", type=int, nargs="+", default=[30, 60, 100], metavar="K",
                        help="edges of the bands of steps before the goal")
    args = parser.parse_args(argv)
    if args.bands != sorted(set(args.bands)) or args.bands[0] < 1:
        parser.error(f"--bands: {args.bands} must be increasing integers >= 1")
    try:
        lines = [line for d in args.run_dirs for line in composition(d, args.bands)]
    except RunError as exc:  # a missing run, a corrupt checkpoint, a hand-crafted reward
        parser.exit(2, f"replay_composition: error: {exc}\n")
    for line in lines:
        print(json.dumps(line))
    return lines


if __name__ == "__main__":
    main()
