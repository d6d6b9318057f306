"""The referee's decisions: goals, outs and HFO's time limits.

Formulas from `docs/HFO_DOMAIN.md`, "One cycle", step 4 (the HFO
referee), with the full-pitch out test of the ordinary server for the golden
replay.
"""

from __future__ import annotations

import jax.numpy as jnp

from hfojax.env.params import EnvParams

# HFO's status codes (hfo/common.hpp); CAPTURED_BY_DEFENSE cannot happen in 1v0.
IN_GAME, GOAL, CAPTURED_BY_DEFENSE, OUT_OF_BOUNDS, OUT_OF_TIME = 0, 1, 2, 3, 4
OUTCOME_NAMES = {IN_GAME: "IN_GAME", GOAL: "GOAL", CAPTURED_BY_DEFENSE: "CAPTURED_BY_DEFENSE",
                 OUT_OF_BOUNDS: "OUT_OF_BOUNDS", OUT_OF_TIME: "OUT_OF_TIME"}


def _goal_right(prev_x, prev_y, cur_x, cur_y, params: EnvParams):
    """Did the ball cross the right goal line (x = 52.5 + ball_size) between the posts?"""
    line = params.pitch_length / 2.0 + params.ball_size
    post_y = params.goal_width / 2.0 + params.goal_post_radius
    moved = prev_x != cur_x
    crossed = (cur_x > line) & (jnp.abs(prev_x) <= line)
    s = (line - prev_x) / jnp.where(moved, cur_x - prev_x, 1.0)
    y = prev_y + s * (cur_y - prev_y)
    beside = (jnp.abs(prev_y) > post_y) & (jnp.abs(prev_x) > params.pitch_length / 2.0)
    return moved & crossed & (jnp.abs(y) <= post_y) & ~beside


def goal_side(prev, cur, params: EnvParams):
    """+1 for a goal in the right goal (the offense's), -1 in the left, else 0; positions
    are vectors [2, ...]."""
    right = _goal_right(prev[0], prev[1], cur[0], cur[1], params)
    left = _goal_right(-prev[0], prev[1], -cur[0], cur[1], params)
    return jnp.where(right, 1, jnp.where(left, -1, 0)).astype(jnp.int32)


def ball_out_of_pitch(pos, params: EnvParams):
    """The ordinary server's out: the ball wholly past a touch or goal line."""
    return (jnp.abs(pos[0]) > params.pitch_length / 2.0 + params.ball_size) | (
        jnp.abs(pos[1]) > params.pitch_width / 2.0 + params.ball_size)


def in_hfo_area(pos, params: EnvParams):
    """HFO's playing area, bounds inclusive: 0 <= x <= 52.5, |y| <= 34."""
    return (pos[0] >= 0.0) & (pos[0] <= params.pitch_length / 2.0) & (
        jnp.abs(pos[1]) <= params.pitch_width / 2.0)
