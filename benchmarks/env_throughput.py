"""Environment steps per second: hfojax batched vs a NumPy server-style loop.

    python -m benchmarks.env_throughput --batches 1 256 4096 16384 65536 --json out.json

hfojax: `jax.jit(lax.scan(vmap(env.step)))` with uniformly random flat actions
(`hfojax.env.actions.sample_flat`, drawn inside the scan), default parameters
(noise on, HFO's rules), features, rewards and auto-reset included. For each
batch size the scan is compiled and run once (warm-up), then timed on further
calls with `block_until_ready`; each call continues from the previous call's
states. The number of scan steps per call is `--steps`, or by default scaled
to the batch (fewer steps for large batches), and calls are repeated until a
measurement lasts at least `--seconds` (the whole timed span counts, so
per-call dispatch is included; with `--steps` exactly one call is timed).

NumPy: `benchmarks/numpy_server.py`, the same rules one episode at a time in
a Python loop (as a server-style loop runs), `--numpy-steps` cycles once.

Vector env: Gymnasium's `make_vec("hfojax/Soccer-v0", num_envs=batch)` (with
Gymnasium installed), one `step` call per cycle of the batch, random NumPy
actions in and NumPy arrays out, for `--seconds`.

The real soccer server runs about 3,500 cycles/s for one player in
synchronous mode (`SERVER_CYCLES_PER_S`); the table gives both ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp

from benchmarks import numpy_server  # the baseline: the same rules in NumPy

from hfojax import HFOEnv, make_params
from hfojax.env.actions import sample_flat

SERVER_CYCLES_PER_S = 3500.0
DEFAULT_BATCHES = (1, 16, 256, 1024, 4096, 16384, 65536)
N_KINDS = 3


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def default_scan_steps(batch: int) -> int:
    """Scan length per call: ~2^19 env steps a call, between 8 and 1024 cycles."""
    return int(min(1024, max(8, 2 ** 19 // batch)))


def make_runner(env: HFOEnv, batch: int, steps: int):
    """`run(obs, state, key, params) -> (obs, state, reward_sum)`: `steps` cycles of `batch` envs."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    act = jax.vmap(lambda k: sample_flat(k, env.n_kinds))

    @jax.jit
    def run(obs, state, key, params):
        def body(carry, key):
            obs, state, total = carry
            k_act, k_step = jax.random.split(key)
            action = act(jax.random.split(k_act, batch))
            obs, state, reward, _, _, _ = step(jax.random.split(k_step, batch), state, action,
                                               params)
            return (obs, state, total + jnp.sum(reward)), None

        (obs, state, total), _ = jax.lax.scan(body, (obs, state, jnp.float32(0.0)),
                                              jax.random.split(key, steps))
        return obs, state, total

    return run


def bench_hfojax(batch: int, steps: int | None, seconds: float, seed: int = 0) -> dict:
    env, params = HFOEnv(N_KINDS), make_params()
    length = steps or default_scan_steps(batch)
    run = make_runner(env, batch, length)
    key = jax.random.PRNGKey(seed)
    k_reset, key = jax.random.split(key)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(k_reset, batch), params)
    t0 = time.perf_counter()
    key, k = jax.random.split(key)
    obs, state, total = jax.block_until_ready(run(obs, state, k, params))  # compile + warm-up
    compile_s = time.perf_counter() - t0
    calls, t0 = 0, time.perf_counter()
    while True:
        key, k = jax.random.split(key)
        obs, state, total = jax.block_until_ready(run(obs, state, k, params))
        calls += 1
        elapsed = time.perf_counter() - t0
        if steps or elapsed >= seconds:
            break
    env_steps = batch * length * calls
    return {"batch": batch, "scan_steps": length, "calls": calls, "env_steps": env_steps,
            "seconds": elapsed, "steps_per_s": env_steps / elapsed,
            "compile_and_first_call_s": compile_s}


def bench_vector_env(batch: int, seconds: float, seed: int = 0) -> dict | None:
    """Gymnasium's vector env `hfojax/Soccer-v0` (`gymnasium.make_vec`): one `step` per call,
    NumPy actions in (uniform within gym-soccer's bounds, drawn on the host), NumPy out;
    None without Gymnasium."""
    try:
        import gymnasium
    except ImportError:
        return None
    import numpy as np

    envs = gymnasium.make_vec("hfojax/Soccer-v0", num_envs=batch)
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)

    def action():
        return (rng.integers(0, 3, batch), rng.uniform([0, -180], [100, 180], (batch, 2)),
                rng.uniform(-180, 180, (batch, 1)), rng.uniform([0, -180], [100, 180], (batch, 2)))

    envs.step(action())  # compile
    calls, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds or calls == 0:
        envs.step(action())
        calls += 1
    elapsed = time.perf_counter() - t0
    return {"calls": calls, "seconds": elapsed, "steps_per_s": batch * calls / elapsed}


def bench_numpy(steps: int, seed: int = 0) -> dict:
    params = make_params()
    t0 = time.perf_counter()
    counts = numpy_server.run_random(params, steps, N_KINDS, seed)
    elapsed = time.perf_counter() - t0
    return {"env_steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed,
            "episodes": counts["episodes"], "goals": counts["goals"]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=list(DEFAULT_BATCHES))
    parser.add_argument("--steps", type=int, default=None,
                        help="scan steps per measurement (default: scaled to the batch, "
                             "calls repeated for --seconds)")
    parser.add_argument("--seconds", type=float, default=1.5,
                        help="minimum timed span per batch size without --steps")
    parser.add_argument("--numpy-steps", type=int, default=20_000)
    parser.add_argument("--no-vector-env", dest="vector_env", action="store_false",
                        help="skip Gymnasium's vector env (hfojax/Soccer-v0, NumPy in and out)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)

    devices = jax.devices()
    load_start = os.getloadavg()
    print(f"jax {jax.__version__}, devices: {devices}")
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores, load average "
          f"{' '.join(f'{x:.2f}' for x in load_start)}")
    print(f"NumPy baseline: {args.numpy_steps} steps ...", flush=True)
    numpy_result = bench_numpy(args.numpy_steps, args.seed)
    np_rate = numpy_result["steps_per_s"]
    print(f"  {np_rate:,.0f} steps/s ({numpy_result['seconds']:.2f} s, "
          f"{numpy_result['episodes']} episodes)", flush=True)

    rows = []
    header = (f"{'batch':>7} {'hfojax steps/s':>15} {'NumPy steps/s':>14} {'x NumPy':>9} "
              f"{'x server':>9} {'scan':>5} {'calls':>5} {'compile s':>9} {'vector env/s':>13}")
    print(header)
    print("-" * len(header))
    for batch in args.batches:
        r = bench_hfojax(batch, args.steps, args.seconds, args.seed)
        r["ratio_numpy"] = r["steps_per_s"] / np_rate
        r["ratio_server"] = r["steps_per_s"] / SERVER_CYCLES_PER_S
        r["vector_env"] = bench_vector_env(batch, args.seconds, args.seed) if args.vector_env else None
        rows.append(r)
        vector = f"{r['vector_env']['steps_per_s']:>13,.0f}" if r["vector_env"] else f"{'-':>13}"
        print(f"{batch:>7} {r['steps_per_s']:>15,.0f} {np_rate:>14,.0f} {r['ratio_numpy']:>9.1f} "
              f"{r['ratio_server']:>9.1f} {r['scan_steps']:>5} {r['calls']:>5} "
              f"{r['compile_and_first_call_s']:>9.1f} {vector}", flush=True)

    result = {
        "jax_version": jax.__version__, "devices": [str(d) for d in devices],
        "backend": jax.default_backend(), "cpu": cpu_model(), "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": os.getloadavg(), "server_cycles_per_s": SERVER_CYCLES_PER_S,
        "numpy": numpy_result, "hfojax": rows}
    return record(result, args.json, argv)


def record(result: dict, path: str | None, argv=None) -> dict:
    """`result` with the command that made it, written as JSON to `path` if one is given."""
    result["command"] = " ".join([os.path.basename(sys.argv[0])] + (argv or sys.argv[1:]))
    if path:
        with open(path, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
