"""HFO's 59 low-level features for one player with no teammates or opponents.

Order and encoding from `docs/HFO_DOMAIN.md`, "Low-level features,
1v0" (HFO's `LowLevelFeatureExtractor`, full state: every valid flag is +1).
All values lie in [-1, 1].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hfojax.env import physics
from hfojax.env.xla_barrier import materialize
from hfojax.env.params import EnvParams

N_FEATURES = 59
KICKABLE = 12  # index of the kickable feature
BALL_PROXIMITY = 53
GOAL_PROXIMITY = 15
# The (sin, cos) pairs of angles relative to the body: the player's velocity (2-3), the 11
# landmarks (13-45, each pair before its proximity) and the ball (51-52). A turn rotates
# all 26 by its angle; the body's global angle (5-6) is the one pair it rotates alone.
BODY_RELATIVE_ANGLES = (2, 3, *(13 + 3 * i + j for i in range(11) for j in (0, 1)), 51, 52)
BODY_ANGLE = (5, 6)
TURNED = tuple(sorted((*BODY_RELATIVE_ANGLES, *BODY_ANGLE)))  # every feature a turn changes
# Config.novelty_features: each choice and the features it leaves out of the forward model's error
NOVELTY_UNSCORED = {"all": (), "unrotated": BODY_RELATIVE_ANGLES, "unturned": TURNED}

# Landmarks of features 13-45, (x, y) in metres (goal centre, posts, penalty
# box, centre, corners of the HFO half); the posts use goal_width / 2.
LANDMARK_NAMES = ("goal_centre", "post_top", "post_bottom", "box_centre", "box_top", "box_bottom",
              "centre", "corner_0_top", "corner_52_top", "corner_52_bottom", "corner_0_bottom")
PENALTY_BOX_X, PENALTY_BOX_HALF_WIDTH = 36.0, 20.16
BALL_SPEED_MAX_FEATURE = 5.0
PLAYER_SPEED_MAX_FEATURE = 0.46


def landmarks(params: EnvParams) -> tuple[tuple, ...]:
    """The 11 landmark positions in feature order, as (x, y) pairs."""
    gx, gy = params.pitch_length / 2.0, params.goal_width / 2.0
    w = params.pitch_width / 2.0
    return ((gx, 0.0), (gx, -gy), (gx, gy), (PENALTY_BOX_X, 0.0),
            (PENALTY_BOX_X, -PENALTY_BOX_HALF_WIDTH), (PENALTY_BOX_X, PENALTY_BOX_HALF_WIDTH),
            (0.0, 0.0), (0.0, -w), (gx, -w), (gx, w), (0.0, w))


def _flag(b):
    return jnp.where(b, 1.0, -1.0)


def _unit_norm(v, lo, hi):
    return jnp.clip(2.0 * (v - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def proximity(dist, params: EnvParams):
    """2 (1 - clip(d / maxD, 0, 1)) - 1."""
    return 2.0 * (1.0 - jnp.clip(dist / params.feature_max_dist, 0.0, 1.0)) - 1.0


def _unit(x, y):
    """((x, y) / |(x, y)|, |(x, y)|), and ((1, 0), 0) for the zero vector (whose angle is 0).

    The vector is first scaled by its largest component, so tiny vectors (whose
    squares XLA's CPU flushes to zero) still give a unit vector.
    """
    scale = jnp.maximum(jnp.abs(x), jnp.abs(y))
    nonzero = scale > 0.0
    inv = 1.0 / jnp.where(nonzero, scale, 1.0)
    wx, wy = x * inv, y * inv
    sq = wx * wx + wy * wy  # >= 1 where nonzero
    r = jax.lax.rsqrt(jnp.where(nonzero, sq, 1.0))
    return (jnp.where(nonzero, wx * r, 1.0), jnp.where(nonzero, wy * r, 0.0)), scale * sq * r


def _sin_cos_relative(x, y, body_cos, body_sin):
    """(sin, cos) of angle((x, y)) - body, by vector algebra (no atan2), each clipped
    to [-1, 1] (the products may round one float32 step past 1)."""
    (ux, uy), size = _unit(x, y)
    return (jnp.clip(body_cos * uy - body_sin * ux, -1.0, 1.0),
            jnp.clip(ux * body_cos + uy * body_sin, -1.0, 1.0)), size


def library_kickable(world: physics.World, params: EnvParams):
    """The agent library's kickable test: ball within kickable_area - 0.055 m."""
    dist = physics.norm(world.ball_pos - world.player_pos)
    return dist <= params.kickable_area - params.library_kickable_margin


def features(world: physics.World, collided_ball, collided_post, last_sent, params: EnvParams):
    """The 59 features of one player's observation, float32 in [-1, 1]."""
    one, minus = jnp.float32(1.0), jnp.float32(-1.0)
    px, py = physics.split(world.player_pos)
    bc, bs = materialize(physics.unit(world.body))
    vx, vy = physics.split(world.player_vel)
    (vel_sin, vel_cos), speed = _sin_cos_relative(vx, vy, bc, bs)
    out = [one, one,                                               # 0-1
           -vel_sin, vel_cos,                                      # 2-3: of body - angle(vel)
           _unit_norm(speed, 0.0, PLAYER_SPEED_MAX_FEATURE),       # 4
           bs, bc,                                                 # 5-6
           _unit_norm(world.stamina, 0.0, params.stamina_max),     # 7
           _flag(world.frozen > 0),                                # 8
           _flag(collided_ball), minus, _flag(collided_post),      # 9-11
           _flag(library_kickable(world, params))]                 # 12
    for lx, ly in landmarks(params):                               # 13-45
        sin_cos, dist = _sin_cos_relative(lx - px, ly - py, bc, bs)
        out += [*sin_cos, proximity(dist, params)]
    half_l, half_w = params.pitch_length / 2.0, params.pitch_width / 2.0
    for d, scale in ((px, 1.1 * half_l), (half_l - px, 1.1 * half_l),       # 46-49
                     (half_w + py, 1.05 * params.pitch_width), (half_w - py, 1.05 * params.pitch_width)):
        out.append(1.0 - 2.0 * jnp.clip(d / scale, 0.0, 1.0))
    bx, by = physics.split(world.ball_pos)
    (ball_ux, ball_uy), ball_speed = _unit(*physics.split(world.ball_vel))
    ball_sin_cos, ball_dist = _sin_cos_relative(bx - px, by - py, bc, bs)
    out += [one,                                                   # 50
            *ball_sin_cos,                                         # 51-52
            proximity(ball_dist, params),                          # 53
            one,                                                   # 54
            _unit_norm(ball_speed, 0.0, BALL_SPEED_MAX_FEATURE),   # 55
            jnp.clip(ball_uy, -1.0, 1.0), jnp.clip(ball_ux, -1.0, 1.0),  # 56-57
            _flag(last_sent)]                                      # 58
    return jnp.stack([jnp.broadcast_to(jnp.asarray(v, jnp.float32), px.shape) for v in out])
