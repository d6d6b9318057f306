"""Batched episodes of a fixed policy: `jit(lax.scan(vmap(step)))`, with outcome counts.

Used by the random and scripted agents and the environment benchmark.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from hfojax.env import referee
from hfojax.errors import require_int
from hfojax.env.environment import HFOEnv
from hfojax.env.params import EnvParams

Policy = Callable[[Any, jax.Array, jax.Array], jax.Array]  # (policy_params, key, obs [59]) -> flat action


def make_episodes(env: HFOEnv, policy: Policy, episodes: int, max_envs: int = 8192,
                 max_episode_steps: int = 501):
    """`run(key, params, policy_params=None) -> counts` for exactly `episodes` episodes.

    min(episodes, max_envs) lanes run in parallel, each counting its first
    quota of episodes (quotas differ by at most one); the scan lasts long
    enough for every quota to finish. `counts` has the number of episodes per
    outcome ([5], HFO's status codes), the summed length of goal episodes and
    the number of invalid actions.
    """
    episodes = require_int("episodes", episodes, 1)
    n_envs = min(episodes, require_int("max_envs", max_envs, 1))
    quota = jnp.asarray([episodes // n_envs + (i < episodes % n_envs) for i in range(n_envs)],
                        jnp.int32)
    n_steps = -(-episodes // n_envs) * max_episode_steps
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    act = jax.vmap(policy, in_axes=(None, 0, 0))

    @jax.jit
    def run(key, params: EnvParams, policy_params=None):
        def body(carry, key):
            obs, state, finished, counts, goal_steps, invalid = carry
            k_act, k_step = jax.random.split(key)
            action = act(policy_params, jax.random.split(k_act, n_envs), obs)
            obs, state, _, terminated, truncated, info = step(
                jax.random.split(k_step, n_envs), state, action, params)
            live = finished < quota
            done = (terminated | truncated) & live
            counts = counts.at[info["outcome"]].add(done.astype(jnp.int32))
            goal_steps += jnp.sum(jnp.where(done & (info["outcome"] == referee.GOAL),
                                            info["episode_length"], 0))
            invalid += jnp.sum(jnp.where(live, info["invalid_action"], 0))
            finished += done.astype(jnp.int32)
            return (obs, state, finished, counts, goal_steps, invalid), None

        k_reset, k_run = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n_envs),
                                                             params)
        init = (obs, state, jnp.zeros(n_envs, jnp.int32), jnp.zeros(5, jnp.int32), jnp.int32(0),
                jnp.int32(0))
        (_, _, _, counts, goal_steps, invalid), _ = jax.lax.scan(
            body, init, jax.random.split(k_run, n_steps))
        return {"outcomes": counts, "goal_steps": goal_steps, "invalid_actions": invalid}

    return run


def summary(counts) -> dict:
    """Goal rate, outcome shares and mean steps per goal from `run`'s counts."""
    outcomes = jax.device_get(counts["outcomes"])
    total = int(outcomes.sum())
    goals = int(outcomes[referee.GOAL])
    return {
        "episodes": total,
        "goal_rate": goals / max(total, 1),
        "shares": {referee.OUTCOME_NAMES[k]: int(outcomes[k]) / max(total, 1)
                   for k in (referee.GOAL, referee.OUT_OF_BOUNDS, referee.OUT_OF_TIME)},
        "steps_per_goal": int(counts["goal_steps"]) / max(goals, 1),
        "invalid_actions": int(counts["invalid_actions"]),
    }
