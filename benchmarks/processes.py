"""What one run costs over 2 processes (JAX's multi-controller runtime, CPU collectives
over gloo) against 1 process with the same 4 devices, on this machine.

    python -m benchmarks.processes [--seeds 4 1] [--iters 300] [--chunk 50] [--repeats 2]
                                   [--json PATH]

Each case is `hfojax train` of the quick preset's CE + RMR (`warmup_iters=0`, so every
iteration updates) into a fresh directory: 1 process of 4 fake CPU devices, or 2
processes of 2 on localhost. Its speed is iterations per second after the first chunk
(which compiles), from metrics.csv's wall_s. With 4 seeds the seeds are sharded and only
the chunk's read-back crosses processes (`process_allgather`); with 1 seed the
environments are, and every iteration's transitions are gathered into the replicated
replay by collectives, through gloo across processes. Cases alternate, so a change in the
machine's load falls on both.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import socket
import subprocess
import sys
import tempfile


def _env(devices: int) -> dict:
    return {**os.environ, "JAX_PLATFORMS": "cpu",
            "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one(processes: int, seeds: int, iters: int, chunk: int) -> dict:
    out = tempfile.mkdtemp(prefix="hfojax-processes-")
    cmd = [sys.executable, "-m", "hfojax", "train", "--preset", "quick", "--agent", "ce-rmr",
           "--seeds", str(seeds), "--out", os.path.join(out, "run"), "--devices", "all",
           "--set", f"train_iters={iters}", "--set", f"chunk_iters={chunk}",
           "--set", "warmup_iters=0"]
    if processes == 1:
        procs = [subprocess.Popen(cmd, env=_env(4), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)]
    else:
        coordinator = f"127.0.0.1:{_port()}"
        procs = [subprocess.Popen(cmd + ["--coordinator", coordinator, "--num-processes",
                                         str(processes), "--process-id", str(i)],
                                  env=_env(4 // processes), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True) for i in range(processes)]
    errors = [p.communicate()[1] for p in procs]
    if any(p.returncode for p in procs):
        return {"processes": processes, "seeds": seeds,
                "error": next(e for e, p in zip(errors, procs) if p.returncode)[-300:]}
    with open(os.path.join(out, "run", "metrics.csv")) as f:
        walls = sorted({(int(r["iteration"]), float(r["wall_s"])) for r in csv.DictReader(f)})
    (i0, w0), (i1, w1) = walls[0], walls[-1]
    return {"processes": processes, "seeds": seeds, "devices": 4,
            "iters_per_s": (i1 - i0) / (w1 - w0), "first_chunk_s": w0}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[4, 1])
    parser.add_argument("--iters", type=int, default=300)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args()
    rows = [{"repeat": k, **one(p, s, args.iters, args.chunk)}
            for k in range(args.repeats) for s in args.seeds for p in (1, 2)]
    print(f"{'seeds':>6}{'processes':>11}{'iterations/s':>14}{'vs 1 process':>14}")
    for r in rows:
        if "error" in r:
            print(f"{r['seeds']:>6}{r['processes']:>11}  error: {r['error']}")
            continue
        base = next(b for b in rows if (b["repeat"], b["seeds"], b["processes"])
                    == (r["repeat"], r["seeds"], 1))  # the same repeat's 1 process
        if "error" in base:
            continue
        print(f"{r['seeds']:>6}{r['processes']:>11}{r['iters_per_s']:>14.2f}"
              f"{r['iters_per_s'] / base['iters_per_s']:>14.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"iters": args.iters, "chunk_iters": args.chunk, "rows": rows}, f,
                      indent=1)


if __name__ == "__main__":
    main()
