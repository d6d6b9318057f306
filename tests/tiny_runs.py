"""The tiny config the CLI tests train, as `--set` arguments, and a run's metrics rows."""

import json
import os

from hfojax.runs.files import METRICS

TINY = {"n_envs": 8, "hidden": [16], "predictor_hidden": [16], "batch_size": 16,
        "replay_capacity": 2000, "frames_per_trial": 30, "untouched_time": 20,
        "warmup_iters": 40, "updates_per_iter": 1, "train_iters": 80, "chunk_iters": 40}


def sets(values):
    out = []
    for k, v in values.items():
        out += ["--set", f"{k}={json.dumps(v)}"]
    return out


def metrics_without_wall_time(run_dir):
    with open(os.path.join(run_dir, METRICS)) as f:
        return [",".join(r.split(",")[:-1]) for r in f.read().splitlines()]
