"""HFO's 59 low-level features for one player with no teammates or opponents.

Order and encoding from `../shared/spec/HFO_DOMAIN.md`, "Low-level features,
1v0" (HFO's `LowLevelFeatureExtractor`, full state: every valid flag is +1).
All values lie in [-1, 1].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hfojax import physics
from hfojax.params import EnvParams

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


def landmarks(params: EnvParams) -> jax.Array:
    """[11, 2] landmark positions in feature order."""
    gx, gy = params.pitch_length / 2.0, params.goal_width / 2.0
    w = params.pitch_width / 2.0
    pts = [(gx, 0.0), (gx, -gy), (gx, gy), (PENALTY_BOX_X, 0.0),
           (PENALTY_BOX_X, -PENALTY_BOX_HALF_WIDTH), (PENALTY_BOX_X, PENALTY_BOX_HALF_WIDTH),
           (0.0, 0.0), (0.0, -w), (gx, -w), (gx, w), (0.0, w)]
    return jnp.stack([jnp.stack([jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)])
                      for x, y in pts])


def _flag(b):
    return jnp.where(b, 1.0, -1.0)


def _unit_norm(v, lo, hi):
    return jnp.clip(2.0 * (v - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def proximity(dist, params: EnvParams):
    """2 (1 - clip(d / maxD, 0, 1)) - 1."""
    return 2.0 * (1.0 - jnp.clip(dist / params.feature_max_dist, 0.0, 1.0)) - 1.0


def _unit(v):
    """v / |v|, and (1, 0) for the zero vector (whose angle is 0).

    v is first scaled by its largest component, so tiny vectors (whose squares
    XLA's CPU flushes to zero) still give a unit vector.
    """
    scale = jnp.max(jnp.abs(v), axis=-1, keepdims=True)
    w = v / jnp.where(scale > 0.0, scale, 1.0)
    length = physics.norm(w)[..., None]
    return jnp.where(scale > 0.0, w / jnp.where(length > 0.0, length, 1.0),
                     jnp.asarray([1.0, 0.0], jnp.float32))


def _sin_cos_relative(v, body_unit):
    """(sin, cos) of angle(v) - body, by vector algebra (no atan2)."""
    u = _unit(v)
    cross = body_unit[0] * u[..., 1] - body_unit[1] * u[..., 0]
    return jnp.stack([cross, jnp.sum(u * body_unit, axis=-1)], axis=-1)


def library_kickable(world: physics.World, params: EnvParams):
    """The agent library's kickable test: ball within kickable_area - 0.055 m."""
    dist = physics.norm(world.ball_pos - world.player_pos)
    return dist <= params.kickable_area - params.library_kickable_margin


def features(world: physics.World, collided_ball, collided_post, last_sent, params: EnvParams):
    """The 59 features of one player's observation, float32 in [-1, 1]."""
    one = jnp.ones((), jnp.float32)
    body_unit = physics.polar(1.0, world.body)
    speed = physics.norm(world.player_vel)
    vel_rel = _sin_cos_relative(world.player_vel, body_unit)
    rel = landmarks(params) - world.player_pos
    lm_feats = jnp.concatenate([_sin_cos_relative(rel, body_unit),
                                proximity(physics.norm(rel), params)[:, None]], axis=-1).reshape(-1)
    x, y = world.player_pos[0], world.player_pos[1]
    half_l, half_w = params.pitch_length / 2.0, params.pitch_width / 2.0
    d_lines = jnp.stack([x, half_l - x, half_w + y, half_w - y])
    scale = jnp.stack([1.1 * half_l, 1.1 * half_l, 1.05 * params.pitch_width,
                       1.05 * params.pitch_width])
    lines = 1.0 - 2.0 * jnp.clip(d_lines / scale, 0.0, 1.0)
    ball_rel = world.ball_pos - world.player_pos
    ball_speed = physics.norm(world.ball_vel)
    out = jnp.concatenate([
        jnp.stack([one, one]),                                     # 0-1
        vel_rel * jnp.asarray([-1.0, 1.0]),                        # 2-3: of body - angle(vel)
        _unit_norm(speed, 0.0, PLAYER_SPEED_MAX_FEATURE)[None],    # 4
        body_unit[::-1],                                           # 5-6
        _unit_norm(world.stamina, 0.0, params.stamina_max)[None],  # 7
        _flag(world.frozen > 0)[None],                             # 8
        jnp.stack([_flag(collided_ball), -one, _flag(collided_post)]),  # 9-11
        _flag(library_kickable(world, params))[None],              # 12
        lm_feats,                                                  # 13-45
        lines,                                                     # 46-49
        one[None],                                                 # 50
        _sin_cos_relative(ball_rel, body_unit),                    # 51-52
        proximity(physics.norm(ball_rel), params)[None],           # 53
        one[None],                                                 # 54
        _unit_norm(ball_speed, 0.0, BALL_SPEED_MAX_FEATURE)[None],  # 55
        _unit(world.ball_vel)[::-1],                               # 56-57
        _flag(last_sent)[None],                                    # 58
    ]).astype(jnp.float32)
    return jnp.clip(out, -1.0, 1.0)  # sin / cos may round one float32 step past 1
