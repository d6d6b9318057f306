"""Greedy test episodes of the exploiter: the paper's evaluation [P] and the reference
code's model selection [R] play them.

    evaluate(policy_params, config, key, episodes)          # one seed -> result
    evaluate_seeds(policy_params, config, keys, episodes)   # N seeds -> [result] * N

A result has the keys of a run's evaluation.json (`RESULT_KEYS`): success_rate,
steps_to_goal, shares and episodes.
"""

from __future__ import annotations

import functools

import jax

from hfojax.env.environment import HFOEnv
from hfojax.env.rollout import make_episodes, summary
from hfojax.learner import ddpg
from hfojax.learner.config import Config
from hfojax.learner.train import env_params, make_nets, to_env_action

# A result's key for each of `hfojax.env.rollout.summary`'s that it keeps: the rollout
# counts goals of any policy, a result is the paper's success rate [P] of the exploiter.
RESULT_KEYS = {"goal_rate": "success_rate", "steps_per_goal": "steps_to_goal",
               "shares": "shares", "episodes": "episodes"}


def greedy_policy(config: Config):
    """`policy(params, key, obs) -> env action` of one observation (`hfojax.env.rollout`'s
    convention): the exploiter's greedy action, `params` from `Learner.policy_params`."""
    env = HFOEnv(config.n_kinds)
    nets = make_nets(config, env.action_dim, env.observation_dim)

    def policy(params, _, obs):
        flat = ddpg.policy(params, obs[None], actor=nets.actor, critic=nets.critic)[0]
        return to_env_action(config, flat)

    return policy


@functools.lru_cache(maxsize=16)
def evaluation_episodes(config: Config, episodes: int):
    """`run(key, env_params, policy_params) -> counts` of `episodes` greedy episodes (rollout)."""
    return make_episodes(HFOEnv(config.n_kinds), greedy_policy(config), episodes,
                         max_episode_steps=config.frames_per_trial + 1)


@functools.lru_cache(maxsize=16)
def seeds_episodes(config: Config, episodes: int, one_by_one: bool = False):
    """`evaluation_episodes` over seeds: `run(keys [N], env_params, policy_params [N, ...])`.

    vmapped (selection, inside training's vmapped seeds), or `one_by_one` with
    `lax.map`: each seed then plays exactly as it would alone (`evaluate`), where
    the batched matmuls of vmap round differently and flip a rare greedy action.
    """
    rollout = evaluation_episodes(config, episodes)
    if one_by_one:
        return jax.jit(lambda keys, env, actors: jax.lax.map(
            lambda ka: rollout(ka[0], env, ka[1]), (keys, actors)))
    return jax.jit(jax.vmap(rollout, in_axes=(0, None, 0)))


def result_of(counts) -> dict:
    """A result (`RESULT_KEYS`) of one seed's counts (`evaluation_episodes`, or any rollout's
    counts of the same form)."""
    rollout = summary(counts)
    return {mine: rollout[theirs] for theirs, mine in RESULT_KEYS.items()}


def evaluate(policy_params, config: Config, key, episodes: int) -> dict:
    """Greedy exploiter episodes in parallel: success rate, steps to goal, outcome shares.
    `policy_params`: `Learner.policy_params` (P-DDPG: the actor's parameters)."""
    return result_of(evaluation_episodes(config, episodes)(key, env_params(config),
                                                           policy_params))


def evaluate_seeds(policy_params, config: Config, keys, episodes: int) -> list[dict]:
    """`evaluate` of N seeds' exploiters (leading axis N) in one program, seed s with
    keys[s]: the same numbers as `evaluate` of each seed alone."""
    counts = seeds_episodes(config, episodes, one_by_one=True)(keys, env_params(config),
                                                                policy_params)
    return [result_of(jax.tree.map(lambda x: x[s], counts)) for s in range(keys.shape[0])]
