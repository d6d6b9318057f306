"""Rewards: the paper's binary goal reward and Hausknecht and Stone's hand-crafted one.

Binary (the paper, Sec. 4): `r = reward_scale * I_goal` (scale 5 in the paper's
text, 1 in the authors' code).

Hand-crafted (Hausknecht and Stone 2016, as in their dqn-hfo code):
`r = d_{t-1}(a,b) - d_t(a,b) + I_kick + 3 (d_{t-1}(b,g) - d_t(b,g)) + reward_scale * I_goal`
with distances in feature units (2 d / maxD), I_kick = 1 the first time in an
episode that the kickable feature turns on, the ball-to-goal term only once the
agent has been within the kickable area this episode, and no distance deltas
on an episode's first and terminal steps.
"""

from __future__ import annotations

import jax.numpy as jnp

from hfojax.env import physics
from hfojax.env.params import REWARD_HAND_CRAFTED, EnvParams


def distances(world: physics.World, params: EnvParams):
    """(agent-ball, ball-goal-centre) distances in feature units, 2 d / maxD."""
    scale = 2.0 / params.feature_max_dist
    return (scale * physics.norm(world.ball_pos - world.player_pos),
            scale * physics.length(world.ball_pos[0] - params.pitch_length / 2.0,
                                   world.ball_pos[1]))


def reward(prev: physics.World, cur: physics.World, *, goal, kick_bonus, touched, first, done,
           params: EnvParams):
    """The step's reward of the kind `params.reward_kind`."""
    binary = params.reward_scale * goal.astype(jnp.float32)
    ab_prev, bg_prev = distances(prev, params)
    ab, bg = distances(cur, params)
    deltas = (ab_prev - ab) + 3.0 * jnp.where(touched, bg_prev - bg, 0.0)
    shaped = jnp.where(first | done, 0.0, deltas) + kick_bonus.astype(jnp.float32) + binary
    return jnp.where(params.reward_kind == REWARD_HAND_CRAFTED, shaped, binary)
