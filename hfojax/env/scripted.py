"""The scripted agent: go to the ball, face the goal, kick (HFO's premise that the task is solvable).

Reads only the observation (the 59 features), as an HFO agent would. Used by
`experiments/scripted_agent.py` (its goal rate against Helios's 0.962), the
docs pictures (`hfojax.env.render`), and `experiments/exploiter_diagnosis.py` (the
critic's value of its action).
"""

import jax.numpy as jnp

from hfojax.env.actions import flat_dim
from hfojax.env.features import BALL_PROXIMITY, GOAL_PROXIMITY, KICKABLE

N_KINDS = 3


def angle(obs, sin_index):
    """Relative angle in degrees from a (sin, cos) feature pair."""
    return jnp.degrees(jnp.arctan2(obs[sin_index], obs[sin_index + 1]))


def policy(_, key, obs):
    """Kick at the goal centre when kickable; else turn to the ball, then dash.

    A flat action in physical units (`hfojax.env.actions`): scores, then dash power,
    dash direction, turn direction, kick power, kick direction.
    """
    del key
    ball, goal = angle(obs, BALL_PROXIMITY - 2), angle(obs, GOAL_PROXIMITY - 2)
    kickable = obs[KICKABLE] > 0
    kind = jnp.where(kickable, 2, jnp.where(jnp.abs(ball) > 10.0, 1, 0))
    flat = jnp.zeros(flat_dim(N_KINDS)).at[kind].set(1.0)
    return flat.at[N_KINDS:].set(jnp.stack([100.0, 0.0, ball, 100.0, goal]))
