"""When Curious Exploration takes off, per seed, from run directories' metrics.

    python experiments/take_off.py RUN_DIR [RUN_DIR ...] [--kicks 300] [--since M] [--until N]

The explorer "takes off" when it heads for the ball and kicks it: the first
chunk whose accepted kicks (`kicks` in metrics.csv) reach `--kicks` (about 10
to 60 per chunk of 1,000 iterations before, 1,500 to 7,000 after; RESULTS.md).
Prints one JSON line per run and seed: that iteration, the first training goal,
the training goals, the goals of the last chunk, epsilon and the replay's mean
stored return at the end, and the greedy selection success (last, best and
mean), all up to iteration `--until`, and the selection's collapses: the chunks, after
the first whose selection reaches 0.5, whose selection falls below 0.1 (an
exploiter that scored half its greedy episodes scoring almost none a chunk or
more later; RESULTS.md). With `--since M`, the goals, kicks and
selection are those of the chunks after iteration M (a branch's own, when M
is its branch point); the take-off is looked for over the whole run.
"""

from __future__ import annotations

import argparse
import json

from hfojax.study.report import read_metrics


def collapses(iterations: list[int], selection: list[float], rise: float = 0.5,
              fall: float = 0.1) -> tuple[int | None, list[int]]:
    """The first iteration whose selection reaches `rise`, and the later ones below `fall`."""
    first = next((i for i, s in zip(iterations, selection) if s >= rise), None)
    if first is None:
        return None, []
    return first, [i for i, s in zip(iterations, selection) if i > first and s < fall]


def take_off(run_dir: str, kicks: int, until: int | None = None, since: int = 0) -> list[dict]:
    out = []
    for seed, rows in sorted(read_metrics(run_dir).items()):
        rows = [r for r in rows if until is None or int(r["iteration"]) <= until]
        off = next((int(r["iteration"]) for r in rows if int(r["kicks"]) >= kicks), None)
        rows = [r for r in rows if int(r["iteration"]) > since]
        if not rows:
            upto = "" if until is None else f" up to iteration {until}"
            raise SystemExit(f"{run_dir}: no metrics rows after iteration {since}{upto}")
        first_goal = int(rows[-1]["first_goal_iteration"])
        selected = [r for r in rows if r["select_success"] != ""]
        selection = [float(r["select_success"]) for r in selected]
        half, fell = collapses([int(r["iteration"]) for r in selected], selection)
        out.append({
            "run": run_dir, "seed": seed, "iterations": int(rows[-1]["iteration"]),
            "take_off_iteration": off, "first_goal_iteration": first_goal if first_goal >= 0
            else None, "goals": sum(int(r["goals"]) for r in rows),
            "goals_last_chunk": int(rows[-1]["goals"]), "epsilon": float(rows[-1]["epsilon"]),
            "replay_mean_return": float(rows[-1]["replay_mean_return"]),
            "select_last": selection[-1] if selection else None,
            "select_best": max(selection) if selection else None,
            "select_mean": round(sum(selection) / len(selection), 4) if selection else None,
            "select_first_half_iteration": half, "select_collapses": fell,
            "kicks": [int(r["kicks"]) for r in rows]})
    return out


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--kicks", type=int, default=300,
                        help="accepted kicks in a chunk that mark the take-off")
    parser.add_argument("--since", type=int, default=0, metavar="M",
                        help="count goals, kicks and selection after iteration M")
    parser.add_argument("--until", type=int, default=None, metavar="N",
                        help="read the metrics up to iteration N")
    args = parser.parse_args(argv)
    if args.kicks < 1:
        parser.error(f"--kicks: {args.kicks} must be >= 1")
    if args.since < 0:
        parser.error(f"--since: {args.since} must be >= 0")
    lines = [line for d in args.run_dirs
             for line in take_off(d, args.kicks, args.until, args.since)]
    for line in lines:
        print(json.dumps(line))
    return lines


if __name__ == "__main__":
    main()
