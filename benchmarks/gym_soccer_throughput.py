"""Steps per second of gym-soccer's ids through Gymnasium: the single env and the vector env, with
gym-soccer's tuple actions and its flat ones (MP-DQN's 7-number `pad_action`).

    python -m benchmarks.gym_soccer_throughput --batches 256 4096 32768 --json after.json

One env (`gymnasium.make`, its default wrappers included) steps one episode per call; the vector
env (`gymnasium.make_vec`) `batch` of them in one jitted call, NumPy in and out. Actions are
drawn before the clock starts (a pool of `POOL` uniformly random actions within gym-soccer's
bounds, cycled); each measurement lasts at least `--seconds` after one untimed warm-up call,
and the action formats alternate `--repeats` times, the best rate of each kept. A format the
checkout does not take (flat actions, at 862069c) is reported as refused, so the same file
times an older tree: copy it there and run it from that tree's root (the printed path says
which hfojax ran), e.g. before and after this change:

    mkdir -p /tmp/hfojax-862069c && git archive 862069c | tar -x -C /tmp/hfojax-862069c
    cp benchmarks/gym_soccer_throughput.py /tmp/hfojax-862069c/benchmarks/
    (cd /tmp/hfojax-862069c && python -m benchmarks.gym_soccer_throughput --json /tmp/before.json)
    python -m benchmarks.gym_soccer_throughput --json /tmp/after.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from benchmarks.env_throughput import cpu_model

ENV_ID = "hfojax/Soccer-v0"
POOL = 16
FORMATS = ("tuple", "flat")


def actions(fmt: str, batch: int | None, rng: np.random.Generator) -> list:
    """`POOL` random gym-soccer actions of one format, each for one env or a batch."""
    n = 1 if batch is None else batch
    pool = []
    for _ in range(POOL):
        kind = rng.integers(0, 3, n)
        dash = rng.uniform([0, -180], [100, 180], (n, 2)).astype(np.float32)
        turn = rng.uniform(-180, 180, (n, 1)).astype(np.float32)
        kick = rng.uniform([0, -180], [100, 180], (n, 2)).astype(np.float32)
        if fmt == "tuple":
            parts = (kind, dash, turn, kick)
            pool.append(tuple(p[0] for p in parts) if batch is None else parts)
        else:  # pad_action's layout: kind, dash (2), turn, kick (2), tackle
            flat = np.concatenate([kind[:, None], dash, turn, kick, np.zeros((n, 1))], axis=1)
            pool.append(flat[0] if batch is None else flat)
    return pool


def rate(step, pool: list, per_call: int, seconds: float) -> float | None:
    """Env steps per second of `step(action)` over the pool, or None if the format is refused."""
    try:
        step(pool[0])  # warm-up (and the compile, on a first call)
    except ValueError:
        return None
    calls, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds or calls == 0:
        step(pool[calls % POOL])
        calls += 1
    return per_call * calls / elapsed


def measure(batch: int | None, seconds: float, repeats: int, seed: int) -> dict:
    """Best steps/s of each action format on one env (`batch` None) or a vector env."""
    import gymnasium

    import hfojax  # noqa: F401  (registers the ids)

    if batch is None:
        env = gymnasium.make(ENV_ID)
        env.reset(seed=seed)

        def step(action):  # gym-soccer's loop: reset when an episode ends
            if any(env.step(action)[2:4]):
                env.reset()
    else:
        env = gymnasium.make_vec(ENV_ID, num_envs=batch)
        env.reset(seed=seed)
        step = env.step
    rng = np.random.default_rng(seed)
    pools = {fmt: actions(fmt, batch, rng) for fmt in FORMATS}
    best: dict[str, float | None] = {}
    for _ in range(repeats):
        for fmt in FORMATS:
            r = rate(step, pools[fmt], batch or 1, seconds)
            best[fmt] = None if r is None else max(r, best.get(fmt) or 0.0)
    env.close()
    return {"batch": batch, **{f"{fmt}_steps_per_s": best[fmt] for fmt in FORMATS}}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[256, 4096, 32768],
                        help="vector env sizes (the single env is always timed first)")
    parser.add_argument("--seconds", type=float, default=2.0, help="minimum span of a measurement")
    parser.add_argument("--repeats", type=int, default=3, help="alternations of the two formats")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)

    import hfojax

    print(f"hfojax from {os.path.dirname(hfojax.__file__)}; CPU: {cpu_model()}, "
          f"{os.cpu_count()} logical cores, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'env':>12} {'tuple steps/s':>15} {'flat steps/s':>15} {'flat / tuple':>13}")
    rows = []
    for batch in [None] + args.batches:
        row = measure(batch, args.seconds, args.repeats, args.seed)
        rows.append(row)
        t, f = row["tuple_steps_per_s"], row["flat_steps_per_s"]
        print(f"{'single' if batch is None else f'vector {batch}':>12} {t:>15,.0f} "
              f"{'refused' if f is None else f'{f:,.0f}':>15} "
              f"{'-' if f is None else f'{f / t:.3f}':>13}", flush=True)
    result = {"hfojax": os.path.dirname(hfojax.__file__), "cpu": cpu_model(),
              "cpu_count": os.cpu_count(), "load_average_end": os.getloadavg(), "rows": rows,
              "command": " ".join([os.path.basename(sys.argv[0])] + (argv or sys.argv[1:]))}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
