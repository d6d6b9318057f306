"""A scripted agent: go to the ball, face the goal, kick (HFO's premise that the task is solvable).

    python experiments/scripted_agent.py --episodes 1000

The policy is `hfojax.env.scripted`. Prints the goal rate and the mean steps per
goal (the Helios champion agent: 0.962, 72).
"""

import argparse
import json

import jax

from hfojax import HFOEnv, make_params
from hfojax.env.rollout import make_episodes, summary
from hfojax.env.scripted import N_KINDS, policy


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deterministic", action="store_true", help="noise off")
    args = parser.parse_args()
    params = make_params(noise=not args.deterministic)
    run = make_episodes(HFOEnv(N_KINDS), policy, args.episodes,
                       max_episode_steps=params.frames_per_trial + 1)
    result = summary(run(jax.random.PRNGKey(args.seed), params))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
