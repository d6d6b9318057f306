"""Rewards: the paper's binary goal reward, Hausknecht and Stone's hand-crafted one, and the
shaped rewards of gym-soccer's two tasks.

Binary (the paper, Sec. 4): `r = reward_scale * I_goal` (scale 5 in the paper's
text, 1 in the authors' code).

Hand-crafted (Hausknecht and Stone 2016, as in their dqn-hfo code):
`r = d_{t-1}(a,b) - d_t(a,b) + I_kick + 3 (d_{t-1}(b,g) - d_t(b,g)) + reward_scale * I_goal`
with distances in feature units (2 d / maxD), I_kick = 1 the first time in an
episode that the kickable feature turns on, the ball-to-goal term only once the
agent has been within the kickable area this episode, and no distance deltas
on an episode's first and terminal steps.

gym-soccer's, each its namesake's `_get_reward` step for step (`hfojax.env.wrappers.gymnasium`
serves them under the same ids):

- Empty goal (openai/gym-soccer at dff2419, gym_soccer/envs/soccer_empty_goal.py):
  `r = d_{t-1}(a,b) - d_t(a,b) + I_kick + 0.6 (d_{t-1}(b,g) - d_t(b,g)) + reward_scale * I_goal`,
  the ball-to-goal term from the first step on.
- Score goal (cycraig/gym-soccer at a65f514, gym_soccer/envs/soccer_score_goal.py): the
  hand-crafted formula. Its `playerOnBall()` tests read as the hand-crafted reward reads
  dqn-hfo's: in 1v0 no other player can hold the ball, so the approach term always counts,
  and the agent holds it once it has been within the kickable area (`touched`); its
  0.2-weighted ball-to-goal term (after I_kick, before holding) cannot occur, since I_kick
  needs the ball closer than the kickable area.

Both differ from the hand-crafted reward in three ways: an episode's first step pays 0
in all (its kickable feature turning on is neither paid nor counted as paid); the
distance terms count on the terminal step too (a goal pays 5 and the step's distance
terms); the distances are those the features give, 1 - proximity with the proximity's
clip at maxD (features 53 and 15), the ball-to-goal one by the law of cosines over the
ball's and the goal centre's directions (features 51-52 and 13-14).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hfojax.env import physics
from hfojax.env.params import (REWARD_BINARY, REWARD_EMPTY_GOAL, REWARD_HAND_CRAFTED,
                               REWARD_SCORE_GOAL, EnvParams)


def distances(world: physics.World, params: EnvParams):
    """(agent-ball, ball-goal-centre) distances in feature units, 2 d / maxD."""
    scale = 2.0 / params.feature_max_dist
    return (scale * physics.norm(world.ball_pos - world.player_pos),
            scale * physics.length(world.ball_pos[0] - params.pitch_length / 2.0,
                                   world.ball_pos[1]))


def feature_distances(world: physics.World, params: EnvParams):
    """(agent-ball, ball-goal-centre) distances as gym-soccer computes them from the features:
    1 - proximity = 2 min(d, maxD) / maxD for the ball and the goal centre, and between them
    the law of cosines' distance, here the length of the difference of the two directions
    each at its clipped length (the same value, without the cancellation of squares)."""
    scale = 2.0 / params.feature_max_dist
    to_ball = world.ball_pos - world.player_pos
    to_goal = physics.pair(params.pitch_length / 2.0 - world.player_pos[0], -world.player_pos[1])

    def clipped(v):  # (v at its clipped length in feature units, that length)
        d = physics.norm(v)
        length = scale * jnp.minimum(d, params.feature_max_dist)
        return v * (length / jnp.where(d > 0.0, d, 1.0)), length

    ball, ball_dist = clipped(to_ball)
    goal, _ = clipped(to_goal)
    return ball_dist, physics.norm(ball - goal)


def kick_bonus(kickable, was_kickable, rewarded, first, params: EnvParams):
    """I_kick: the kickable feature turns on, once an episode; gym-soccer's rewards (kinds
    2 and 3) pay nothing on an episode's first step, so they neither pay nor count it there."""
    gym_soccer = params.reward_kind >= REWARD_EMPTY_GOAL
    return kickable & ~was_kickable & ~rewarded & ~(first & gym_soccer)


def reward(prev: physics.World, cur: physics.World, *, goal, kick_bonus, touched, first, done,
           params: EnvParams):
    """The step's reward of the kind `params.reward_kind`: only that kind is computed where
    the kind is one scalar (`lax.switch`, which `vmap` keeps a branch where the kind is not
    batched); a kind per episode computes all four and selects."""
    binary = params.reward_scale * goal.astype(jnp.float32)
    kick = kick_bonus.astype(jnp.float32)

    def hand_crafted():
        ab_prev, bg_prev = distances(prev, params)
        ab, bg = distances(cur, params)
        deltas = (ab_prev - ab) + 3.0 * jnp.where(touched, bg_prev - bg, 0.0)
        return jnp.where(first | done, 0.0, deltas) + kick + binary

    def gym_soccer(goal_weight, from_touch):
        # ball_prox_delta and -ball_dist_goal_delta of the namesakes' code
        fab_prev, fbg_prev = feature_distances(prev, params)
        fab, fbg = feature_distances(cur, params)
        to_goal = fbg_prev - fbg
        if from_touch:
            to_goal = jnp.where(touched, to_goal, 0.0)
        return jnp.where(first, 0.0, (fab_prev - fab) + kick + goal_weight * to_goal + binary)

    branches = {REWARD_BINARY: lambda: binary, REWARD_HAND_CRAFTED: hand_crafted,
                REWARD_EMPTY_GOAL: lambda: gym_soccer(0.6, False),
                REWARD_SCORE_GOAL: lambda: gym_soccer(3.0, True)}
    kind = params.reward_kind
    if jnp.ndim(kind) == 0:
        return jax.lax.switch(kind, [branches[k] for k in sorted(branches)])
    # a kind per episode (`HFOEnv.step` over a batch of params)
    return jnp.select([kind == k for k in sorted(branches)], [branches[k]() for k in sorted(branches)])
