"""Does a change leave every number as it was? A tiny `hfojax train` (ce-rmr, 2 seeds, 120
iterations) and a tiny `hfojax reproduce` (2 rounds, --jobs 2, 64 test episodes) in a git
worktree of REV and in this checkout, their metrics.csv rows (all but wall_s) and each
agent's test results in table1.json (all but train_wall_s) compared.

    python experiments/same_numbers.py REV [--out DIR] [--before DIR]

`--before DIR`: REV's outputs as an earlier call wrote them under DIR/before (not run
again). It runs the command line, so any revision with today's `hfojax train` and
`hfojax reproduce` flags compares. Exit status 0 when every file is the same.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

# The `tiny` preset's sizes as `quick` overrides, spelled out: REV may predate the preset.
TINY = {"n_envs": 8, "hidden": [16], "predictor_hidden": [16], "batch_size": 16,
        "replay_capacity": 2000, "frames_per_trial": 30, "untouched_time": 20,
        "warmup_iters": 40, "updates_per_iter": 1, "train_iters": 120, "chunk_iters": 40}


def sets(values):
    """Config fields as `--set name=JSON` arguments."""
    out = []
    for k, v in values.items():
        out += ["--set", f"{k}={json.dumps(v)}"]
    return out


def run(tree, args):
    """`python -m hfojax ARGS` of the source tree `tree`."""
    env = {**os.environ, "PYTHONPATH": tree}
    subprocess.run([sys.executable, "-m", "hfojax", *args], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL)


def rows(path):
    """metrics.csv's lines without the wall_s column."""
    with open(path) as f:
        lines = f.read().splitlines()
    wall = lines[0].split(",").index("wall_s")
    return [",".join(c for i, c in enumerate(r.split(",")) if i != wall) for r in lines]


def outputs(tree, out):
    """The compared outputs of `tree`'s tiny runs written under `out` (tree None: read
    those already there)."""
    train, study = os.path.join(out, "train"), os.path.join(out, "study")
    if tree is not None:
        _runs(tree, train, study)
    return _read(train, study)


def _runs(tree, train, study):
    run(tree, ["train", "--agent", "ce-rmr", "--preset", "quick", "--seeds", "2", "--out", train,
               *sets(TINY)])
    run(tree, ["reproduce", "--preset", "quick", "--rounds", "2", "--jobs", "2", "--episodes", "64",
               "--out", study, *sets(TINY)])


def _read(train, study):
    found = {"train/metrics.csv": rows(os.path.join(train, "metrics.csv"))}
    with open(os.path.join(study, "table1.json")) as f:
        table = json.load(f)
    for agent in sorted(os.listdir(study)):
        metrics = os.path.join(study, agent, "metrics.csv")
        if os.path.exists(metrics):
            found[f"study/{agent}/metrics.csv"] = rows(metrics)
    for agent, result in table["agents"].items():
        found[f"study/table1.json {agent}"] = json.dumps(
            {k: v for k, v in result.items() if k != "train_wall_s"}, sort_keys=True)
    return found


def main():
    p = argparse.ArgumentParser()
    p.add_argument("rev")
    p.add_argument("--out", default=None, help="where both outputs go (default: a temp dir)")
    p.add_argument("--before", default=None, help="reuse REV's outputs under DIR/before")
    a = p.parse_args()
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True).stdout.strip()
    out = a.out or tempfile.mkdtemp()
    if a.before:
        before = outputs(None, os.path.join(a.before, "before"))
    else:
        old = os.path.join(out, "tree")
        subprocess.run(["git", "-C", root, "worktree", "add", "--detach", "-q", old, a.rev],
                       check=True)
        try:
            before = outputs(old, os.path.join(out, "before"))
        finally:
            subprocess.run(["git", "-C", root, "worktree", "remove", "--force", old], check=True)
    after = outputs(root, os.path.join(out, "after"))
    same = True
    for name in sorted(set(before) | set(after)):
        ok = before.get(name) == after.get(name)
        same &= ok
        print(("same     " if ok else "DIFFERS  ") + name)
    print("all the same" if same else "differences found")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
