"""Learning throughput: full updates per second, hfojax (jitted) vs PyTorch eager.

One FULL UPDATE is what the CE agent does per learning step: an exploiter
DDPG update (extrinsic reward, its Monte Carlo return), an explorer DDPG
update (a second agent, intrinsic reward, its return) and a predictor update,
from the same batch. In hfojax it is ``hfojax.learner.ddpg.update`` twice plus
``hfojax.learner.curiosity.predictor_update`` inside ONE jitted function; the PyTorch
baseline (``benchmarks/torch_reference.py``) is the same update written the
way the paper's authors wrote it: eager, one network at a time.

Measured for each network config (the paper's 1024-512-256-128 leaky ReLU,
and ``--quick-hidden``, default 256-256) and each batch size:

- ``hfojax scan``: K updates inside one ``jax.lax.scan``, one compiled call
  (AOT-compiled before timing), timed to ``block_until_ready``;
- ``hfojax per-call``: one update per jitted call, K calls from Python
  (dispatch included; blocked once at the end, so dispatch can overlap work
  the way it does in a training loop);
- ``torch eager``: K iterations of ``FullUpdate.step`` after a warm-up, with
  torch's default floating-point mode (subnormals kept, as the authors ran it);
- ``torch eager, FTZ``: the same with ``torch.set_flush_denormal(True)``.
  XLA:CPU flushes subnormals to zero by default, and the paper's N(0, 0.01)
  init makes gradients and Adam's second moments small enough to go
  subnormal, where x86 arithmetic is many times slower; this column shows how
  much of the gap that is (``--torch-ftz``).

Batches are random (fixed seed): obs and next obs ~ U(-1, 1), actions
uniform within ``hfojax.env.actions.bounds(3)``, binary rewards, random returns,
terminal flags; a pool of ``--pool`` distinct batches is generated before
any timing and cycled through. Each measurement is repeated ``--repeats``
times, the modes interleaved; the headline rate is the best repeat (on a
shared machine noise only slows things down), the median is reported too.

``--check`` (on by default) first runs a few full updates of both
implementations from identical parameters on identical batches and reports
the largest parameter difference, so that the two sides are known to compute
the same update (the torch predictor uses the paper's summed squared error
for this check; for timing it uses the authors' ``mse_loss``, same cost).

Usage::

    python -m benchmarks.learn_throughput                     # paper + quick nets, batch 32 and 256
    python -m benchmarks.learn_throughput --batches 32 --updates 50 --json /tmp/lt.json
    python -m benchmarks.learn_throughput --skip-torch        # hfojax only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import jax
import jax.numpy as jnp

from hfojax.env import actions
from hfojax.learner import curiosity, ddpg, networks

STATE_DIM = 59
N_KINDS = 3
ACTION_DIM = actions.flat_dim(N_KINDS)  # 8 = 3 scores + 5 parameters


# --------------------------------------------------------------------------- data


def make_batches(seed: int, pool: int, batch: int) -> dict[str, np.ndarray]:
    """``pool`` random batches, each leaf ``[pool, batch, ...]`` float32."""
    rng = np.random.default_rng(seed)
    lo, hi = actions.bounds(N_KINDS)
    f32 = np.float32
    shape = (pool, batch)
    return {
        "obs": rng.uniform(-1, 1, shape + (STATE_DIM,)).astype(f32),
        "action": rng.uniform(lo, hi, shape + (ACTION_DIM,)).astype(f32),
        "next_obs": rng.uniform(-1, 1, shape + (STATE_DIM,)).astype(f32),
        "terminal": (rng.random(shape) < 0.05).astype(f32),
        "reward": (rng.random(shape) < 0.05).astype(f32),
        "mc_return": rng.uniform(0, 1, shape).astype(f32),
        "intrinsic_reward": rng.uniform(0, 1, shape).astype(f32),
        "intrinsic_return": rng.uniform(0, 20, shape).astype(f32),
    }


def take(pool: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    return {k: v[i] for k, v in pool.items()}


# --------------------------------------------------------------------------- hfojax


class HfojaxUpdate:
    """The three networks of the CE agent and one jittable full update."""

    def __init__(self, hidden: tuple[int, ...], seed: int = 0):
        self.actor = networks.make_actor(ACTION_DIM, hidden=hidden)
        self.critic = networks.make_critic(hidden=hidden)
        # The authors' predictor is a plain MLP -> (s', r); predicting s' - s
        # (hfojax's default) only adds one elementwise add.
        self.predictor = networks.make_predictor(STATE_DIM, predict_delta=False, hidden=hidden)
        self.hyper = ddpg.DDPGHyper()
        self.phyper = curiosity.PredictorHyper()
        lo, hi = actions.bounds(N_KINDS)
        self.lo, self.hi = jnp.asarray(lo), jnp.asarray(hi)
        self.seed = seed

    def init(self):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(self.seed), 3)
        kw = dict(actor=self.actor, critic=self.critic, hyper=self.hyper,
                  state_dim=STATE_DIM, action_dim=ACTION_DIM)
        return (ddpg.init(k1, **kw), ddpg.init(k2, **kw),
                curiosity.init_predictor(k3, predictor=self.predictor, hyper=self.phyper,
                                         state_dim=STATE_DIM, action_dim=ACTION_DIM))

    def full_update(self, carry, batch):
        exploiter, explorer, pred = carry
        kw = dict(actor=self.actor, critic=self.critic, hyper=self.hyper)
        exploiter, m1 = ddpg.update(exploiter, batch, batch["reward"], batch["mc_return"],
                                    self.lo, self.hi, **kw)
        explorer, m2 = ddpg.update(explorer, batch, batch["intrinsic_reward"],
                                   batch["intrinsic_return"], self.lo, self.hi, **kw)
        pred, p_loss = curiosity.predictor_update(pred, batch, batch["reward"],
                                                  predictor=self.predictor, hyper=self.phyper)
        losses = jnp.stack([m1["critic_loss"], m2["critic_loss"], p_loss])
        return (exploiter, explorer, pred), losses

    def scan_fn(self, n_updates: int):
        """(carry, pool) -> (carry, losses [n_updates, 3]); cycles through the pool."""

        def run(carry, pool):
            n_pool = jax.tree.leaves(pool)[0].shape[0]

            def body(c, i):
                b = jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, i % n_pool, 0, False), pool)
                return self.full_update(c, b)

            return jax.lax.scan(body, carry, jnp.arange(n_updates, dtype=jnp.int32))

        return run


# --------------------------------------------------------------------------- helpers


def machine_info(torch_mod) -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or "unknown"
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    import flax
    import optax
    return {
        "cpu": cpu,
        "os_cpu_count": os.cpu_count(),
        "usable_cores": affinity,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "flax": flax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
        "torch": None if torch_mod is None else torch_mod.__version__,
        "torch_threads": None if torch_mod is None else torch_mod.get_num_threads(),
        "load_average_start": load_average(),
    }


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def flops_of(compiled) -> float | None:
    try:
        ca = compiled.cost_analysis()
        if isinstance(ca, (list, tuple)):
            ca = ca[0]
        return float(ca["flops"])
    except Exception:  # cost analysis is best effort
        return None


def block(tree):
    jax.tree.map(lambda x: x.block_until_ready(), tree)


# --------------------------------------------------------------------------- check


def _dense_layers(params) -> list[dict]:
    """Flax MLP Dense layers in order (``params['params']['MLP_0']['Dense_i']``)."""
    mlp = params["params"]["MLP_0"]
    return [mlp[f"Dense_{i}"] for i in range(len(mlp))]


def _linear_layers(module) -> list:
    import torch
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def _copy_into_torch(params, module):
    import torch
    with torch.no_grad():
        for dense, lin in zip(_dense_layers(params), _linear_layers(module), strict=True):
            lin.weight.copy_(torch.from_numpy(np.asarray(dense["kernel"]).T.copy()))
            lin.bias.copy_(torch.from_numpy(np.asarray(dense["bias"]).copy()))


def _max_diff(params, module) -> float:
    worst = 0.0
    for dense, lin in zip(_dense_layers(params), _linear_layers(module), strict=True):
        worst = max(worst,
                    float(np.max(np.abs(np.asarray(dense["kernel"]).T - lin.weight.detach().numpy()))),
                    float(np.max(np.abs(np.asarray(dense["bias"]) - lin.bias.detach().numpy()))))
    return worst


def consistency_check(hidden, n_updates: int, batch: int, seed: int) -> dict:
    """Same initial parameters, same batches: hfojax vs torch after n full updates."""
    import torch
    from benchmarks import torch_reference as tr

    hj = HfojaxUpdate(tuple(hidden), seed)
    carry = hj.init()
    lo, hi = actions.bounds(N_KINDS)
    tf = tr.FullUpdate(STATE_DIM, ACTION_DIM, hidden, lo, hi, predictor_loss="sum", seed=seed)
    for agent_j, agent_t in ((carry[0], tf.exploiter), (carry[1], tf.explorer)):
        _copy_into_torch(agent_j.actor_params, agent_t.actor)
        _copy_into_torch(agent_j.critic_params, agent_t.critic)
    for agent_t in (tf.exploiter, tf.explorer):
        agent_t.target_actor.load_state_dict(agent_t.actor.state_dict())
        agent_t.target_critic.load_state_dict(agent_t.critic.state_dict())
    _copy_into_torch(carry[2].params, tf.predictor.net)

    pool = make_batches(seed + 1, n_updates, batch)
    step = jax.jit(hj.full_update)
    losses_j, losses_t = [], []
    for i in range(n_updates):
        b = take(pool, i)
        carry, lj = step(carry, jax.tree.map(jnp.asarray, b))
        losses_j.append(np.asarray(lj).tolist())
        losses_t.append(list(tf.step({k: torch.from_numpy(v) for k, v in b.items()})))
    diffs = {}
    for tag, agent_j, agent_t in (("exploiter", carry[0], tf.exploiter), ("explorer", carry[1], tf.explorer)):
        diffs[f"{tag}.actor"] = _max_diff(agent_j.actor_params, agent_t.actor)
        diffs[f"{tag}.critic"] = _max_diff(agent_j.critic_params, agent_t.critic)
        diffs[f"{tag}.target_actor"] = _max_diff(agent_j.target_actor_params, agent_t.target_actor)
        diffs[f"{tag}.target_critic"] = _max_diff(agent_j.target_critic_params, agent_t.target_critic)
    diffs["predictor"] = _max_diff(carry[2].params, tf.predictor.net)
    lj, lt = np.asarray(losses_j), np.asarray(losses_t)
    rel_loss = float(np.max(np.abs(lj - lt) / np.maximum(np.abs(lt), 1e-12)))
    lr = ddpg.DDPGHyper().lr_actor
    worst = max(diffs.values())
    return {
        "hidden": list(hidden), "batch": batch, "updates": n_updates,
        "max_param_diff": worst, "param_diff_over_lr": worst / lr,
        "max_rel_loss_diff": rel_loss, "per_network": diffs,
        # Each Adam step moves a parameter by about lr; 1 % of that is far
        # above float32 rounding and far below any real discrepancy.
        "ok": bool(worst < 0.01 * lr and rel_loss < 1e-3),
    }


# --------------------------------------------------------------------------- benchmark


def bench_config(name, hidden, batch, args, torch_mod) -> dict:
    hidden = tuple(hidden)
    k = args.updates
    pool_np = make_batches(args.seed, args.pool, batch)
    hj = HfojaxUpdate(hidden, args.seed)

    # hfojax, K updates in one scan: AOT compile, one warm-up run, then time.
    pool_dev = jax.tree.map(jnp.asarray, pool_np)
    carry = hj.init()
    t0 = time.perf_counter()
    scan_c = jax.jit(hj.scan_fn(k), donate_argnums=0).lower(carry, pool_dev).compile()
    compile_scan = time.perf_counter() - t0
    carry, out = scan_c(carry, pool_dev)
    block((carry, out))

    # hfojax, one update per call.
    batches_dev = [jax.tree.map(jnp.asarray, take(pool_np, i)) for i in range(args.pool)]
    carry_c = hj.init()
    t0 = time.perf_counter()
    step_c = jax.jit(hj.full_update, donate_argnums=0).lower(carry_c, batches_dev[0]).compile()
    compile_call = time.perf_counter() - t0
    flops = flops_of(step_c)
    for i in range(3):
        carry_c, out_c = step_c(carry_c, batches_dev[i % args.pool])
    block((carry_c, out_c))

    # torch, eager.
    tf = None
    if torch_mod is not None:
        from benchmarks import torch_reference as tr
        lo, hi = actions.bounds(N_KINDS)
        batches_t = [{kk: torch_mod.from_numpy(v[i].copy()) for kk, v in pool_np.items()}
                     for i in range(args.pool)]
        torch_modes = {"off": [("torch", False)], "on": [("torch_ftz", True)],
                       "both": [("torch", False), ("torch_ftz", True)]}[args.torch_ftz]
        tf = {}
        for mode, ftz in torch_modes:
            torch_mod.set_flush_denormal(ftz)
            tf[mode] = (tr.FullUpdate(STATE_DIM, ACTION_DIM, hidden, lo, hi, seed=args.seed), ftz)
            for i in range(3):
                tf[mode][0].step(batches_t[i % args.pool])
        torch_mod.set_flush_denormal(False)

    times = {"hfojax_scan": [], "hfojax_call": [], "torch": [], "torch_ftz": []}
    last = {}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        carry, out = scan_c(carry, pool_dev)
        block((carry, out))
        times["hfojax_scan"].append(time.perf_counter() - t0)
        last["hfojax_scan"] = np.asarray(out[-1]).tolist()

        t0 = time.perf_counter()
        for i in range(k):
            carry_c, out_c = step_c(carry_c, batches_dev[i % args.pool])
        block((carry_c, out_c))
        times["hfojax_call"].append(time.perf_counter() - t0)
        last["hfojax_call"] = np.asarray(out_c).tolist()

        for mode, (full, ftz) in (tf or {}).items():
            torch_mod.set_flush_denormal(ftz)
            t0 = time.perf_counter()
            for i in range(k):
                lt = full.step(batches_t[i % args.pool])
            times[mode].append(time.perf_counter() - t0)
            torch_mod.set_flush_denormal(False)
            last[mode] = list(lt)

    res = {"net": name, "hidden": list(hidden), "batch": batch, "updates": k,
           "repeats": args.repeats, "flops_per_update": flops,
           "compile_s": {"hfojax_scan": compile_scan, "hfojax_call": compile_call},
           "last_losses": last, "seconds": times}
    for mode, ts in times.items():
        if not ts:
            res[mode] = None
            continue
        res[mode] = {"updates_per_s": k / min(ts), "updates_per_s_median": k / statistics.median(ts),
                     "ms_per_update": 1e3 * min(ts) / k}
        if flops:
            res[mode]["gflops_per_s"] = flops * k / min(ts) / 1e9
    finite = all(np.all(np.isfinite(v)) for v in last.values())
    res["finite"] = bool(finite)
    for tmode in ("torch", "torch_ftz"):
        if not res[tmode]:
            continue
        for jmode, short in (("hfojax_scan", "scan"), ("hfojax_call", "call")):
            res[f"ratio_{short}_over_{tmode}"] = (res[jmode]["updates_per_s"]
                                                  / res[tmode]["updates_per_s"])
            res[f"ratio_{short}_over_{tmode}_median"] = (res[jmode]["updates_per_s_median"]
                                                         / res[tmode]["updates_per_s_median"])
    return res


def print_row(r):
    def fmt(m):
        if not r.get(m):
            return f"{'-':>22}"
        return f"{r[m]['updates_per_s']:9.1f} ({r[m]['updates_per_s_median']:8.1f})  "

    ratio = ""
    for tmode in ("torch", "torch_ftz"):
        if r.get(tmode):
            ratio += f"  x{r[f'ratio_scan_over_{tmode}']:6.2f} x{r[f'ratio_call_over_{tmode}']:6.2f}"
        else:
            ratio += f"  {'-':>7} {'-':>7}"
    gf = ""
    if r.get("flops_per_update"):
        gf = f"  {r['flops_per_update'] / 1e9:6.2f} GF ({r['hfojax_scan']['gflops_per_s']:5.1f} GF/s)"
    print(f"{r['net']:>6} {'-'.join(map(str, r['hidden'])):>18} {r['batch']:>5} "
          f"{fmt('hfojax_scan')}{fmt('hfojax_call')}{fmt('torch')}{fmt('torch_ftz')}{ratio}{gf}"
          f"{'' if r['finite'] else '  NON-FINITE'}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[32, 256],
                   help="batch sizes (default 32 256)")
    p.add_argument("--updates", type=int, default=50,
                   help="K: full updates per timed measurement (default 50)")
    p.add_argument("--repeats", type=int, default=3,
                   help="timed measurements per mode (default 3; best and median reported)")
    p.add_argument("--pool", type=int, default=16,
                   help="distinct pre-generated batches, cycled (default 16)")
    p.add_argument("--hidden", type=int, nargs="+", default=list(networks.PAPER_HIDDEN),
                   help="the paper networks' hidden widths (default 1024 512 256 128)")
    p.add_argument("--quick-hidden", type=int, nargs="*", default=[256, 256],
                   help="the quick networks' hidden widths (default 256 256; give none to skip)")
    p.add_argument("--skip-torch", action="store_true",
                   help="hfojax only (also automatic when torch is missing)")
    p.add_argument("--torch-ftz", choices=("both", "off", "on"), default="both",
                   help="torch with subnormals kept (off: torch's default), flushed (on), "
                        "or both (default)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch.set_num_threads (default os.cpu_count(); 1 shows how much a loaded "
                        "machine's thread contention costs the eager baseline)")
    p.add_argument("--no-check", action="store_true",
                   help="skip the hfojax-vs-torch consistency check")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write all figures to this JSON file")
    args = p.parse_args(argv)

    torch_mod = None
    if not args.skip_torch:
        try:
            import torch as torch_mod
        except ImportError:
            print("NOTE: torch is not installed, so the PyTorch baseline is skipped "
                  "(pip install torch==2.13.0, or the 'bench' extra). hfojax rates only.")
    else:
        print("NOTE: --skip-torch: PyTorch baseline skipped, hfojax rates only.")
    if torch_mod is not None:
        torch_mod.set_num_threads(args.torch_threads or os.cpu_count())

    info = machine_info(torch_mod)
    print(f"machine: {info['cpu']}; os.cpu_count() = {info['os_cpu_count']}, "
          f"usable cores = {info['usable_cores']}, load average {info['load_average_start']} "
          f"(other work on the machine slows every column)")
    print(f"python {info['python']}, jax {info['jax']} "
          f"({info['jax_backend']}: {', '.join(info['jax_devices'])}), flax {info['flax']}, "
          f"optax {info['optax']}, numpy {info['numpy']}")
    if torch_mod is not None:
        print(f"torch {info['torch']}, torch.set_num_threads({args.torch_threads or os.cpu_count()}) -> "
              f"torch.get_num_threads() = {info['torch_threads']}")
    print(f"full update = exploiter DDPG + explorer DDPG + predictor; state {STATE_DIM}, "
          f"action {ACTION_DIM}, predictor out {STATE_DIM + 1}; K = {args.updates} updates per measurement, "
          f"{args.repeats} repeats, pool of {args.pool} batches", flush=True)

    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    out = {"machine": info, "settings": settings, "check": None, "results": []}

    if torch_mod is not None and not args.no_check:
        chk = consistency_check(args.quick_hidden or args.hidden, n_updates=3, batch=32,
                                seed=args.seed)
        out["check"] = chk
        print(f"check (hidden {chk['hidden']}, batch {chk['batch']}, {chk['updates']} full "
              f"updates from the same parameters): max |param_hfojax - param_torch| = "
              f"{chk['max_param_diff']:.2e} "
              f"({chk['param_diff_over_lr']:.2e} x lr), max rel. loss diff {chk['max_rel_loss_diff']:.1e} -> "
              f"{'OK' if chk['ok'] else 'MISMATCH'}", flush=True)

    configs = [("paper", args.hidden)]
    if args.quick_hidden:
        configs.append(("quick", args.quick_hidden))
    print("\nfull updates / s: best of repeats (median)")
    print(f"{'net':>6} {'hidden':>18} {'batch':>5} {'hfojax scan':>22}{'hfojax per-call':>22}"
          f"{'torch eager':>22}{'torch eager FTZ':>22}  {'scan/tor':>7} {'call/tor':>7}  "
          f"{'scan/FTZ':>7} {'call/FTZ':>7}"
          f"  flops/update (scan rate)")
    for name, hidden in configs:
        for batch in args.batches:
            r = bench_config(name, hidden, batch, args, torch_mod)
            out["results"].append(r)
            print_row(r)

    out["machine"]["load_average_end"] = load_average()
    print(f"\nload average at the end: {out['machine']['load_average_end']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
