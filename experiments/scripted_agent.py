"""A scripted agent: go to the ball, face the goal, kick (HFO's premise that the task is solvable).

    python experiments/scripted_agent.py --episodes 1000

Reads only the observation (the 59 features), as an HFO agent would. Prints the
goal rate and the mean steps per goal (the Helios champion agent: 0.962, 72).
"""

import argparse
import json

import jax
import jax.numpy as jnp

from hfojax import HFOEnv, make_params
from hfojax.actions import flat_dim
from hfojax.features import BALL_PROXIMITY, GOAL_PROXIMITY, KICKABLE
from hfojax.rollout import make_rollout, summary

N_KINDS = 3


def angle(obs, sin_index):
    """Relative angle in degrees from a (sin, cos) feature pair."""
    return jnp.degrees(jnp.arctan2(obs[sin_index], obs[sin_index + 1]))


def policy(_, key, obs):
    """Kick at the goal centre when kickable; else turn to the ball, then dash."""
    del key
    ball, goal = angle(obs, BALL_PROXIMITY - 2), angle(obs, GOAL_PROXIMITY - 2)
    kickable = obs[KICKABLE] > 0
    kind = jnp.where(kickable, 2, jnp.where(jnp.abs(ball) > 10.0, 1, 0))
    flat = jnp.zeros(flat_dim(N_KINDS)).at[kind].set(1.0)
    # params: dash power, dash dir, turn dir, kick power, kick dir
    return flat.at[N_KINDS:].set(jnp.stack([100.0, 0.0, ball, 100.0, goal]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deterministic", action="store_true", help="noise off")
    args = parser.parse_args()
    params = make_params(noise=not args.deterministic)
    run = make_rollout(HFOEnv(N_KINDS), policy, args.episodes,
                       max_episode_steps=params.frames_per_trial + 1)
    result = summary(run(jax.random.PRNGKey(args.seed), params))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
