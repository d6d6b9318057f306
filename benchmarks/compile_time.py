"""Compile time of the tests' tiny training program: XLA's CPU options and the persistent cache.

Each variant runs in a fresh process (XLA reads its flags once per process): trace and
lower, compile, then run 80 iterations of 2 vmapped tiny CE + RMR seeds (the tests'
config, the `tiny` preset), printing the seconds of each part and a digest of the
metrics, so that the variants' numbers can be compared too.

    python -m benchmarks.compile_time --json benchmarks/results/compile_time.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, time, jax, jax.numpy as jnp
from hfojax.learner.presets import make_config
from hfojax.learner.train import Learner
c = make_config("tiny", "ce-rmr", chunk_iters=80)
tr = Learner(c)
chunk = jax.jit(jax.vmap(tr.run, in_axes=(0, None, None)), static_argnums=2)
state = jax.jit(jax.vmap(tr.init))(jax.random.split(jax.random.PRNGKey(0), 2))
t0 = time.perf_counter()
lowered = chunk.lower(state, jnp.int32(0), 80)
t1 = time.perf_counter()
compiled = lowered.compile()
t2 = time.perf_counter()
_, m = jax.block_until_ready(compiled(state, jnp.int32(0)))
t3 = time.perf_counter()
print(json.dumps({"lower_s": t1 - t0, "compile_s": t2 - t1, "run_s": t3 - t2,
                  "critic_loss_sum": float(m["critic_loss"].sum()),
                  "kicks": int(m["kicks"].sum())}))
"""

DEVICES = "--xla_force_host_platform_device_count=4"
VARIANTS = {  # name: (XLA_FLAGS, use the warm persistent cache)
    "default": (DEVICES, False),
    "optimisation level 0": (f"{DEVICES} --xla_backend_optimization_level=0", False),
    "default, persistent cache warm": (DEVICES, True),
}


def measure(flags: str, cache_dir: str | None) -> dict:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": flags}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir:
        env.update(JAX_COMPILATION_CACHE_DIR=cache_dir,
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="hfojax-xla-") as cache:
        measure(DEVICES, cache)  # fill the cache (not timed)
        for name, (flags, warm) in VARIANTS.items():
            results[name] = measure(flags, cache if warm else None)
    base = results["default"]["compile_s"]
    print("| variant | trace + lower s | compile s | x default | run 80 iterations s | "
          "critic loss sum | kicks |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in results.items():
        print(f"| {name} | {r['lower_s']:.1f} | {r['compile_s']:.1f} | "
              f"{base / max(r['compile_s'], 1e-9):.1f} | {r['run_s']:.2f} | "
              f"{r['critic_loss_sum']:.6f} | {r['kicks']} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
