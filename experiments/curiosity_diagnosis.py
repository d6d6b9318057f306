"""Why Curious Exploration does not take off: what the predictor's error rewards.

    python experiments/curiosity_diagnosis.py --iters 2000 --reports 3 [--noise off]

Trains one DDPG + CE seed of the `quick` preset (with any `--set FIELD=VALUE`)
and, after every `--iters` iterations, samples the replay and prints
- the predictor's squared error per feature (the largest ten): what is novel;
- the stored intrinsic reward by the kind of action taken (dash, turn, kick):
  what the explorer is paid for;
- the kinds of action the explorer's greedy policy picks now, how often the
  replay holds a kickable ball, and the intrinsic reward of kicks taken then.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.learner import curiosity
from hfojax.env.actions import KICK, KIND_NAMES
from hfojax.cli import parse_override
from hfojax.learner.presets import make_config
from hfojax.env.features import KICKABLE
from hfojax.learner.train import Learner


def _kind(k: int) -> str:
    return KIND_NAMES[k].lower()


def report(trainer: Learner, state, key, samples: int) -> dict:
    batch = trainer.buffer.sample(state.replay, key, samples)
    err = np.asarray(curiosity.prediction_error(
        state.predictor.params, batch["obs"], batch["action"], batch["next_obs"], batch["reward"],
        predictor=trainer.nets.predictor))
    per_feature = (err ** 2).mean(axis=0)
    top = np.argsort(-per_feature)[:10]
    n_kinds = trainer.config.n_kinds
    kind = np.asarray(batch["action"][:, :n_kinds]).argmax(axis=1)
    intrinsic = np.asarray(batch["intrinsic"])
    kickable = np.asarray(batch["obs"])[:, KICKABLE] > 0
    greedy = np.asarray(trainer.greedy(trainer.policy_params(state.explorer), state.obs))
    return {
        "squared_error": round(float(per_feature.sum()), 3),
        "top_features": {int(i): round(float(per_feature[i]), 3) for i in top},
        "intrinsic_by_kind": {_kind(k): round(float(intrinsic[kind == k].mean()), 3)
                              for k in range(n_kinds) if (kind == k).any()},
        "replay_kind_share": {_kind(k): round(float((kind == k).mean()), 3)
                              for k in range(n_kinds)},
        "explorer_greedy_kinds": {_kind(k): int(c) for k, c in enumerate(
            np.bincount(greedy[:, :n_kinds].argmax(axis=1), minlength=n_kinds))},
        "kickable_share": round(float(kickable.mean()), 5),
        "intrinsic_kickable_kick": (round(float(intrinsic[kickable & (kind == KICK)].mean()), 3)
                                    if (kickable & (kind == KICK)).any() else None),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iters", type=int, default=2000, help="iterations between reports")
    parser.add_argument("--reports", type=int, default=3)
    parser.add_argument("--samples", type=int, default=20_000, help="replay samples per report")
    parser.add_argument("--noise", choices=("on", "off"), default="on")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], type=parse_override,
                        metavar="FIELD=VALUE")
    args = parser.parse_args()
    overrides = {**dict(args.set), "noise": args.noise == "on"}
    config = make_config("quick", "ce", **overrides)
    trainer = Learner(config)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(args.seed))
    run = jax.jit(trainer.run, static_argnums=2, donate_argnums=0)
    for r in range(args.reports):
        state, metrics = run(state, jnp.int32(r * args.iters), args.iters)
        line = {"iteration": (r + 1) * args.iters,
                "predictor_loss": round(float(np.mean(metrics["predictor_loss"][-500:])), 3),
                "kicks": int(metrics["kicks"].sum()), "goals": int(metrics["goals"].sum()),
                **report(trainer, state, jax.random.PRNGKey(r), args.samples)}
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
