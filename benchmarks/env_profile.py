"""Where the environment step's time goes, by part of the code.

    python -m benchmarks.env_profile --batch 8192 --steps 32 --json out.json

Runs the loop of `benchmarks/env_throughput.py` (random flat actions,
`jit(lax.scan(vmap(env.step)))`, default parameters passed as an argument) at
one batch size, times it, then traces one more call with `jax.profiler` and
gives each XLA kernel's time to the part of hfojax its operations come from:
the innermost frame of the `hfojax` package in each operation's stack trace
(the compiled program's stack frame tables), the kernel split among parts by
its operations' count. Parts: the draws (`rng`, or `jax.random`), the
actions' rewrite (`actions`), the physics cycle (`physics`), the referee, the
rewards, the features, the step's own code (`env`: the reset, the
auto-reset's selects, the batch's layout) and the benchmark's loop
(`driver`: the random actions' and the steps' keys). The traced run's total
is larger than the timed one by the profiler's cost per kernel, so the shares
are the figures to read.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import shutil
import tempfile
import time

import jax

from benchmarks import env_throughput  # the loop it times, and the CPU's name

from hfojax import HFOEnv, make_params


def _tables(hlo: str):
    """(frame id -> (file, function, parent id)) from the HLO text's stack frame tables."""
    def section(name):
        m = re.search(rf"^{name}\n(.*?)(?:\n\n|\Z)", hlo, re.S | re.M)
        return m.group(1).splitlines() if m else []

    files = dict(re.match(r'(\d+) "(.*)"', x).groups() for x in section("FileNames"))
    funcs = dict(re.match(r'(\d+) "(.*)"', x).groups() for x in section("FunctionNames"))
    locs = {}
    for x in section("FileLocations"):
        m = re.match(r"(\d+) \{file_name_id=(\d+) function_name_id=(\d+)", x)
        locs[m.group(1)] = (files[m.group(2)], funcs[m.group(3)])
    frames = {}
    for x in section("StackFrames"):
        m = re.match(r"(\d+) \{file_location_id=(\d+)(?: parent_frame_id=(\d+))?", x)
        frames[m.group(1)] = (*locs[m.group(2)], m.group(3))
    return frames


def _part(frame_id: str, frames) -> str:
    """The part of a stack: the first hfojax module below the step's own frames (`env`),
    or `env`; frames outside hfojax only are the benchmark's own loop (`driver`: the
    keys of the actions and steps, the scan)."""
    stack, seen = [], set()
    while frame_id in frames and frame_id not in seen:
        seen.add(frame_id)
        path, _, frame_id = frames[frame_id]
        stack.append(path)
    modules = [os.path.splitext(os.path.basename(p))[0] for p in reversed(stack)
               if "/hfojax/" in p and not p.endswith("barrier.py")]
    if not modules:
        return "driver" if stack else "other"
    return next((m for m in modules if m != "env"), "env")


def _kernel_parts(hlo: str) -> dict[str, collections.Counter]:
    """kernel name -> Counter(part -> operations) from the compiled HLO text."""
    frames = _tables(hlo)
    computations = {}
    for m in re.finditer(r"\n(%?[\w.\-]+) \([^\n]*\{\n(.*?)\n\}", hlo, re.S):
        computations[m.group(1).lstrip("%")] = m.group(2)
    out = {}
    for m in re.finditer(r"\n\s+%([\w.\-]+) = [^\n]*", hlo):
        name, line = m.group(1), m.group(0)
        called = re.search(r"calls=%([\w.\-]+)", line)
        body = computations.get(called.group(1), "") if called else line
        counts = collections.Counter(_part(f, frames)
                                     for f in re.findall(r"stack_frame_id=(\d+)", body))
        if counts:
            out[name] = counts
    return out


def _trace_kernels(trace_dir: str) -> collections.Counter:
    (path,) = glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    with gzip.open(path) as f:
        events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    us = collections.Counter()
    for e in events:  # the thunks, not the executor's or Python's spans
        name = e.get("name", "")
        if e.get("ph") == "X" and not name.startswith(("$", "ThunkExecutor", "while", "end: ",
                                                       "PjitFunction", "Common")):
            us[name] += e.get("dur", 0)
    return us


def profile(batch: int, steps: int, seed: int = 0) -> dict:
    env, params = HFOEnv(env_throughput.N_KINDS), make_params()
    run = env_throughput.make_runner(env, batch, steps)
    key = jax.random.PRNGKey(seed)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(key, batch), params)
    obs, state, _ = jax.block_until_ready(run(obs, state, key, params))  # compile
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 2.0:
        obs, state, _ = jax.block_until_ready(run(obs, state, key, params))
        calls += 1
    timed_ms = 1e3 * (time.perf_counter() - t0) / calls / steps
    trace_dir = tempfile.mkdtemp()
    try:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            jax.block_until_ready(run(obs, state, key, params))
        kernel_us = _trace_kernels(trace_dir)
    finally:
        shutil.rmtree(trace_dir, ignore_errors=True)
    parts = _kernel_parts(run.lower(obs, state, key, params).compile().as_text())
    ms, kernels = collections.Counter(), collections.Counter()
    for name, us in kernel_us.items():
        counts = parts.get(name, collections.Counter({"other": 1}))
        total = sum(counts.values())
        for part, n in counts.items():
            ms[part] += us / 1e3 / steps * n / total
        kernels[counts.most_common(1)[0][0]] += 1
    traced = sum(ms.values())
    rows = [{"part": p, "ms_per_step": t, "share": t / traced, "kernels": kernels[p]}
            for p, t in ms.most_common()]
    return {"batch": batch, "steps": steps, "timed_ms_per_step": timed_ms,
            "steps_per_s": batch / (timed_ms / 1e3), "traced_ms_per_step": traced,
            "kernels_per_step": sum(kernels.values()) / 1, "parts": rows}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--steps", type=int, default=32, help="scan steps per call")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__}; CPU: {env_throughput.cpu_model()}, {os.cpu_count()} cores, "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    r = profile(args.batch, args.steps)
    print(f"batch {r['batch']}: {r['timed_ms_per_step']:.3f} ms per step timed "
          f"({r['steps_per_s']:,.0f} steps/s), {r['traced_ms_per_step']:.3f} traced, "
          f"{r['kernels_per_step']:.0f} kernels")
    print(f"{'part':<24}{'ms/step':>9}{'share':>8}{'kernels':>9}")
    for row in r["parts"]:
        print(f"{row['part']:<24}{row['ms_per_step']:>9.3f}{row['share']:>8.1%}{row['kernels']:>9}")
    r["cpu"], r["jax_version"] = env_throughput.cpu_model(), jax.__version__
    return env_throughput.record(r, args.json, argv)


if __name__ == "__main__":
    main()
