"""The tiny config the CLI tests train, as `--set` arguments, and a run's metrics rows."""

import json
import os

from hfojax.learner.presets import PRESETS
from hfojax.runs.files import METRICS

# The `tiny` preset as `quick` overrides: the tests pass them with --preset quick.
TINY = {k: v for k, v in PRESETS["tiny"].items() if PRESETS["quick"].get(k) != v}


def sets(values):
    out = []
    for k, v in values.items():
        out += ["--set", f"{k}={json.dumps(v)}"]
    return out


def metrics_without_wall_time(run_dir):
    with open(os.path.join(run_dir, METRICS)) as f:
        return [",".join(r.split(",")[:-1]) for r in f.read().splitlines()]
