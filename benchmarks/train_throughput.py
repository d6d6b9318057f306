"""Environment steps per second of the whole compiled training loop.

    python -m benchmarks.train_throughput [--json PATH] [--quick-envs 64 256 ...]

Acting, staging, replay and updates included (`Learner.run`, vmapped over
seeds), timed after learning has started. Each configuration runs in its own
subprocess, so its peak memory (ru_maxrss) is its own; beside it, the training
state's size computed from its arrays (replay included). Reports
- the quick preset as the number of parallel environments grows (one seed),
- the quick preset with 1, 5 and 15 vmapped seeds: the cost of 15 runs against
  15 times the cost of one,
- a slice of the paper preset (its networks, 64 updates per iteration).

One configuration alone, with Config fields changed (`hfojax train --set`'s syntax),
e.g. the MP-DQN learner with advantage learning:
    python -m benchmarks.train_throughput --one quick ce-rmr 128 5 100 learner=mp-dqn advantage_alpha=0.9
With --profile DIR, one more call of the same length runs under `jax.profiler.trace` (its
trace in DIR), and the ms per iteration of each kind of XLA operation (the name without
its number: `dot`, a fusion's kind) is printed before the JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def op_kinds(trace_dir: str, iters: int) -> list[tuple[str, float, float]]:
    """(kind, ms per iteration, calls per iteration) of the XLA operations in a perfetto
    trace, costliest first: a kind is an operation's name without its number."""
    import glob
    import gzip
    import re
    from collections import Counter

    (path,) = glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    with gzip.open(path) as f:
        events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    us, calls = Counter(), Counter()
    for e in events:  # complete events of the thunks, not the executor's or Python's spans
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(("$", "ThunkExecutor", "while", "end: ")):
            continue
        kind = re.sub(r"[.\d]+$", "", name)
        us[kind] += e.get("dur", 0)
        calls[kind] += 1
    return [(k, t / 1e3 / iters, calls[k] / iters) for k, t in us.most_common()]


def measure(preset: str, agent: str, n_envs: int, seeds: int, iters: int, profile=None,
            **sets) -> dict:
    import jax
    import jax.numpy as jnp

    from hfojax.learner.presets import make_config
    from hfojax.learner.train import Learner

    cfg = make_config(preset, agent, **{
        "n_envs": n_envs, "warmup_iters": 0,
        "replay_capacity": max(make_config(preset, agent).replay_capacity, n_envs), **sets})
    trainer = Learner(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    shapes = jax.eval_shape(jax.vmap(trainer.init), keys)
    state_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))
    replay_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes.replay))
    state = jax.jit(jax.vmap(trainer.init))(keys)
    run = jax.jit(jax.vmap(trainer.run, in_axes=(0, None, None)), static_argnums=2,
                  donate_argnums=0)
    start = trainer.learn_start
    t0 = time.perf_counter()
    state, m = run(state, jnp.int32(start), iters)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, m = run(state, jnp.int32(start + iters), iters)
    jax.block_until_ready(m)
    dt = time.perf_counter() - t0
    assert bool(m["updated"].all())
    if profile:
        with jax.profiler.trace(profile, create_perfetto_trace=True):
            state, m = run(state, jnp.int32(start + 2 * iters), iters)
            jax.block_until_ready(m)
        kinds = op_kinds(profile, iters)
        print(f"{'XLA operation kind':<32}{'ms/iter':>9}{'calls/iter':>11}")
        for kind, ms, n in kinds[:15]:
            print(f"{kind:<32}{ms:>9.2f}{n:>11.1f}")
        print(f"{'all':<32}{sum(ms for _, ms, _ in kinds):>9.2f}")
    return {"preset": preset, "agent": agent, "sets": sets, "n_envs": n_envs,
            "seeds": seeds, "iters": iters, "ms_per_iter": 1e3 * dt / iters,
            "env_steps_per_s": iters * n_envs * seeds / dt, "iters_per_s": iters / dt,
            "updates_per_s": iters * cfg.updates_per_iter * seeds / dt,
            "first_call_s": compile_s, "state_mb": state_bytes / 2**20,
            "replay_mb": replay_bytes / 2**20,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_one(preset, agent, n_envs, seeds, iters) -> dict:
    out = subprocess.run([sys.executable, __file__, "--one", preset, agent, str(n_envs),
                          str(seeds), str(iters)], capture_output=True, text=True)
    if out.returncode != 0:
        return {"preset": preset, "agent": agent, "n_envs": n_envs, "seeds": seeds,
                "error": out.stderr.strip().splitlines()[-1][:200]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--one", nargs="+", help=argparse.SUPPRESS)
    parser.add_argument("--agent", default="ce-rmr")
    parser.add_argument("--quick-envs", type=int, nargs="+", default=[64, 256, 1024, 4096, 16384])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 5, 15])
    parser.add_argument("--paper-envs", type=int, nargs="+", default=[64])
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--json")
    parser.add_argument("--profile", metavar="DIR", help="with --one: a trace, and the time "
                        "per kind of XLA operation")
    args = parser.parse_args()
    if args.one:
        from hfojax.cli import parse_override

        preset, agent, n_envs, seeds, iters, *sets = args.one
        print(json.dumps(measure(preset, agent, int(n_envs), int(seeds), int(iters),
                                 args.profile, **dict(parse_override(s) for s in sets))))
        return
    import jax
    print(f"jax {jax.__version__} on {jax.devices()}; {os.cpu_count()} cores; "
          f"load {os.getloadavg()[0]:.1f}")
    rows = []
    for n in args.quick_envs:
        rows.append(run_one("quick", args.agent, n, 1, args.iters))
    for s in args.seeds:
        rows.append(run_one("quick", args.agent, 128, s, args.iters))
    for n in args.paper_envs:
        rows.append(run_one("paper", args.agent, n, 1, max(2, args.iters // 10)))
    print(f"{'preset':<7}{'envs':>7}{'seeds':>6}{'env steps/s':>13}{'updates/s':>11}"
          f"{'state MB':>10}{'replay MB':>10}{'peak RSS MB':>12}")
    for r in rows:
        if "error" in r:
            print(f"{r['preset']:<7}{r['n_envs']:>7}{r['seeds']:>6}  error: {r['error']}")
            continue
        print(f"{r['preset']:<7}{r['n_envs']:>7}{r['seeds']:>6}{r['env_steps_per_s']:>13.0f}"
              f"{r['updates_per_s']:>11.0f}{r['state_mb']:>10.0f}{r['replay_mb']:>10.0f}"
              f"{r['peak_rss_mb']:>12.0f}")
    by_seeds = {r["seeds"]: r for r in rows if r.get("n_envs") == 128 and "error" not in r}
    if 1 in by_seeds:
        one = 1.0 / by_seeds[1]["iters_per_s"]
        for s, r in sorted(by_seeds.items()):
            cost = (1.0 / r["iters_per_s"]) / one
            print(f"{s} vmapped seeds cost {cost:.2f}x one seed (vs {s}x for {s} separate runs)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"load": os.getloadavg()[0], "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
