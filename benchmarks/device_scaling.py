"""Scaling of the training loop over 1, 2, 4 (fake CPU) devices with jax.sharding.

    python -m benchmarks.device_scaling [--devices 1 2 4] [--seeds 4] [--json PATH]

Each device count runs in its own process with
`XLA_FLAGS=--xla_force_host_platform_device_count=N`: `--seeds` seeds of the
quick preset, sharded over the seeds axis (`hfojax.runs.sharding`). On one CPU the
fake devices share the same cores, so this shows the sharded program's
overhead, not a speed-up; on real devices it is the multi-device path.
"""

import argparse
import json
import os
import subprocess
import sys
import time


def one(seeds: int, devices: int, iters: int) -> dict:
    import jax
    import jax.numpy as jnp

    from hfojax.learner.presets import make_config
    from hfojax.runs.run import Run

    cfg = make_config("quick", "ce-rmr", warmup_iters=0)
    run = Run(cfg, "unused", seeds, devices=devices)
    state = run.fresh_state()
    start = run.learner.learn_start
    state, m = run._chunk(state, jnp.int32(start), iters)
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    state, m = run._chunk(state, jnp.int32(start + iters), iters)
    jax.block_until_ready(m)
    dt = time.perf_counter() - t0
    return {"devices": devices, "seeds": seeds, "iters_per_s": iters / dt,
            "env_steps_per_s": iters * cfg.n_envs * seeds / dt,
            "state_devices": len(jax.tree.leaves(state)[0].sharding.device_set)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--one", nargs=3, type=int, help=argparse.SUPPRESS)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--json")
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(*args.one)))
        return
    rows = []
    for d in args.devices:
        env = {**os.environ, "JAX_PLATFORMS": "cpu",
               "XLA_FLAGS": f"--xla_force_host_platform_device_count={d}"}
        out = subprocess.run([sys.executable, __file__, "--one", str(args.seeds), str(d),
                              str(args.iters)], capture_output=True, text=True, env=env)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0
                    else {"devices": d, "error": out.stderr.strip().splitlines()[-1][:200]})
    base = rows[0].get("env_steps_per_s")
    print(f"{'devices':>8}{'env steps/s':>13}{'vs 1 device':>13}")
    for r in rows:
        if "error" in r:
            print(f"{r['devices']:>8}  error: {r['error']}")
        else:
            print(f"{r['devices']:>8}{r['env_steps_per_s']:>13.0f}{r['env_steps_per_s'] / base:>13.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
