"""A uniformly random agent never scores (the paper's premise).

    python experiments/random_agent.py --episodes 100000

Every step a uniformly random flat action (kind scores and parameters within
their bounds, `hfojax.env.actions.sample_flat`), in one vmapped, jitted run.
Prints the goal rate and the share of each outcome.
"""

import argparse
import json
import time

import jax

from hfojax import HFOEnv, make_params
from hfojax.env.actions import sample_flat
from hfojax.env.rollout import make_episodes, summary

N_KINDS = 3


def policy(_, key, obs):
    del obs
    return sample_flat(key, N_KINDS)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    params = make_params()
    run = make_episodes(HFOEnv(N_KINDS), policy, args.episodes,
                       max_episode_steps=params.frames_per_trial + 1)
    start = time.perf_counter()
    result = summary(run(jax.random.PRNGKey(args.seed), params))
    result["wall_s"] = round(time.perf_counter() - start, 1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
