"""Checkpoint writes: flax's `to_bytes` then one write, against `serialize.to_chunks` streamed.

    python -m benchmarks.checkpoint_write [--agent ce-rmr] [--seeds 5] [--repeats 3] [--json PATH]

Builds the training state of `--seeds` seeds of the `quick` preset (the
replay is most of it) and writes it as `Run.save` does (temp file, fsync,
rename), alternately the old way and the streamed way, in one process, in a
temporary directory under the current one (the disk that runs write to).
Prints the best and median seconds of each, their ratio, and whether the two
files are the same bytes.
"""

import argparse
import hashlib
import json
import os
import statistics
import tempfile
import time

from flax import serialization

from hfojax.runs import serialize
from hfojax.learner.presets import make_config
from hfojax.runs.files import atomic_write
from hfojax.runs.run import Run

WAYS = {"flax to_bytes": serialization.to_bytes, "streamed": serialize.to_chunks}


def digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 24):
            h.update(block)
    return h.hexdigest()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default="ce-rmr")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(dir=os.getcwd()) as out:
        run = Run(make_config("quick", args.agent), out, args.seeds)
        target = {"state": run.fresh_state()}
        times = {way: [] for way in WAYS}
        for _ in range(args.repeats):
            for way, fn in WAYS.items():
                t0 = time.perf_counter()
                atomic_write(os.path.join(out, way), fn(target))
                times[way].append(time.perf_counter() - t0)
        size = os.path.getsize(os.path.join(out, "streamed"))
        same = len({digest(os.path.join(out, way)) for way in WAYS}) == 1
    row = {"agent": args.agent, "seeds": args.seeds, "gb": round(size / 1e9, 3),
           "same_bytes": same, **{f"{way} best s": round(min(t), 2) for way, t in times.items()},
           **{f"{way} median s": round(statistics.median(t), 2) for way, t in times.items()}}
    row["ratio (median)"] = round(row["flax to_bytes median s"] / row["streamed median s"], 2)
    print(json.dumps(row, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()
