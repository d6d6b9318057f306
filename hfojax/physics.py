"""One cycle of the soccer server's physics for one player and the ball.

Pure functions of a :class:`World` (the server's objects) and a
:class:`Command` (what reached the server this cycle). The order inside a
cycle and every formula follow `../shared/spec/HFO_DOMAIN.md` ("One cycle, in
the server's order") and the golden README's conventions: the body command acts
on state t (the dash as an acceleration), then each object moves
(`MPObject::_inc`: accel cap, velocity, speed cap, noise, goal posts, position,
decay), then the ball-player collision, then stamina. The referee is not here
(see `hfojax.referee`): the golden replay runs these functions without HFO's
episode rules, the environment runs them with.

Angles are degrees in the server's convention (0 = +x, positive = clockwise on
the monitor, i.e. towards +y); positions in metres, velocities in m/cycle.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from hfojax.params import EnvParams

# Command kinds (the server's body commands, plus "no command").
DASH, TURN, KICK, TACKLE, NOOP = 0, 1, 2, 3, 4
N_COMMAND_KINDS = 5

_DEG = jnp.pi / 180.0


@struct.dataclass
class World:
    """The server's objects: one player (type 0) and the ball."""

    player_pos: jax.Array  # [2]
    player_vel: jax.Array  # [2], after decay, as the server reports it
    body: jax.Array  # deg, in (-180, 180]
    stamina: jax.Array
    effort: jax.Array
    recovery: jax.Array
    capacity: jax.Array  # stamina_capacity left
    frozen: jax.Array  # int32: cycles left in a tackle's freeze
    ball_pos: jax.Array  # [2]
    ball_vel: jax.Array  # [2]


@struct.dataclass
class Command:
    """A body command: DASH(power, direction), TURN(direction = moment),
    KICK(power, direction), TACKLE(direction), or NOOP. Unused fields are ignored."""

    kind: jax.Array  # int32
    power: jax.Array  # float32
    direction: jax.Array  # float32, deg


class Events(NamedTuple):
    """What happened in a cycle (the server's per-cycle flags)."""

    accepted: jax.Array  # the command acted (not frozen, kick in reach, ...)
    kicked: jax.Array  # a kick or a successful tackle pushed the ball
    collided_ball: jax.Array
    collided_post: jax.Array


def make_world(player_pos, body, ball_pos, params: EnvParams, player_vel=(0.0, 0.0),
               ball_vel=(0.0, 0.0)) -> World:
    """A world at rest with full stamina, as after HFO's reset or a trainer's move."""
    f32 = jnp.float32
    return World(
        player_pos=jnp.asarray(player_pos, f32), player_vel=jnp.asarray(player_vel, f32),
        body=jnp.asarray(body, f32), stamina=jnp.asarray(params.stamina_max, f32),
        effort=jnp.asarray(params.effort_init, f32),
        recovery=jnp.asarray(params.recover_init, f32),
        capacity=jnp.asarray(params.stamina_capacity, f32), frozen=jnp.int32(0),
        ball_pos=jnp.asarray(ball_pos, f32), ball_vel=jnp.asarray(ball_vel, f32))


def normalize_angle(deg):
    """Wrap degrees to (-180, 180]."""
    wrapped = jnp.mod(deg + 180.0, 360.0) - 180.0
    return jnp.where(wrapped == -180.0, 180.0, wrapped)


def polar(r, deg):
    """The vector of length r in direction deg."""
    a = deg * _DEG
    return jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], axis=-1)


def angle_of(v):
    """Direction of a vector in degrees; 0 for the zero vector."""
    return jnp.arctan2(v[..., 1], v[..., 0]) / _DEG


def norm(v):
    """Euclidean length, with a gradient-safe zero."""
    sq = jnp.sum(v * v, axis=-1)
    safe = jnp.where(sq > 0.0, sq, 1.0)
    return jnp.where(sq > 0.0, jnp.sqrt(safe), 0.0)


# Uniform draws of one cycle, drawn at once (one RNG call per cycle is far
# cheaper than one per use): index -> use.
U_TURN, U_KICK_R, U_KICK_A, U_TACKLE, U_PLAYER_R, U_PLAYER_A, U_BALL_R, U_BALL_A = range(8)
N_DRAWS = 8


def draws(key) -> jax.Array:
    """The U(0, 1) draws of one cycle."""
    return jax.random.uniform(key, (N_DRAWS,))


def _random_polar(u_r, u_a, max_r):
    """polar(U(0, max_r), U(-180, 180)) from two U(0, 1) draws: the server's noise vectors."""
    return polar(u_r * max_r, 360.0 * u_a - 180.0)


def dash_stamina_need(power, params: EnvParams):
    """(stamina a dash of `power` asks for, the clamped power): backwards costs double."""
    power = jnp.clip(power, params.min_dash_power, params.max_dash_power)
    return jnp.where(power < 0.0, -2.0 * power, power), power


def dash(world: World, power, direction, params: EnvParams):
    """Player::dash: returns (player acceleration, stamina left)."""
    need, power = dash_stamina_need(power, params)
    direction = jnp.clip(direction, params.min_dash_angle, params.max_dash_angle)
    step = params.dash_angle_step
    direction = jnp.where(step > 0.0, step * jnp.round(direction / jnp.where(step > 0, step, 1.0)),
                          direction)  # jnp.round: half to even, as the server's rint
    back = power < 0.0
    need = jnp.minimum(need, world.stamina + params.extra_stamina)
    stamina = jnp.maximum(0.0, world.stamina - need)
    power = jnp.where(back, -need / 2.0, need)
    a = jnp.abs(direction)
    side, back_rate = params.side_dash_rate, params.back_dash_rate
    dir_rate = jnp.where(a > 90.0, back_rate - (back_rate - side) * (1.0 - (a - 90.0) / 90.0),
                         side + (1.0 - side) * (1.0 - a / 90.0))
    dir_rate = jnp.clip(dir_rate, 0.0, 1.0)
    edp = jnp.abs(world.effort * power * dir_rate * params.dash_power_rate)
    direction = jnp.where(back, direction + 180.0, direction)
    return polar(edp, world.body + direction), stamina


def turn(world: World, moment, params: EnvParams, noise):
    """Player::turn: the new body angle; `noise` ~ U(-player_rand, player_rand)."""
    moment = jnp.clip(moment, params.min_moment, params.max_moment)
    speed = norm(world.player_vel)
    return normalize_angle(world.body + (1.0 + noise) * moment / (1.0 + params.inertia_moment * speed))


def ball_relative(world: World):
    """(distance, direction relative to the body in deg) of the ball from the player."""
    rel = world.ball_pos - world.player_pos
    return norm(rel), normalize_angle(angle_of(rel) - world.body)


def kick(u, world: World, power, direction, params: EnvParams):
    """Player::kick: returns (ball acceleration, whether the ball was in reach)."""
    power = jnp.clip(power, params.min_kick_power, params.max_kick_power)
    direction = jnp.clip(direction, params.min_moment, params.max_moment)
    dist, rel_dir = ball_relative(world)
    dir_diff = jnp.abs(rel_dir) * _DEG
    dist_ball = dist - params.player_size - params.ball_size
    in_reach = dist_ball <= params.kickable_margin
    eff = power * params.kick_power_rate * (
        1.0 - 0.25 * dir_diff / jnp.pi - 0.25 * dist_ball / params.kickable_margin)
    accel = polar(eff, world.body + direction)
    pos_rate = 0.5 + 0.25 * (dir_diff / jnp.pi + dist_ball / params.kickable_margin)
    speed_rate = 0.5 + 0.5 * norm(world.ball_vel) / (params.ball_speed_max * params.ball_decay)
    max_rnd = params.kick_rand * params.noise * jnp.abs(power) / params.max_kick_power * (
        pos_rate + speed_rate)
    accel = accel + _random_polar(u[U_KICK_R], u[U_KICK_A], max_rnd)
    return jnp.where(in_reach, accel, 0.0), in_reach


def tackle_fail_probability(world: World, params: EnvParams):
    """Player::tackle's failure probability (>= 1: the tackle cannot succeed)."""
    rel = world.ball_pos - world.player_pos
    a = -world.body * _DEG
    x = rel[0] * jnp.cos(a) - rel[1] * jnp.sin(a)
    y = rel[0] * jnp.sin(a) + rel[1] * jnp.cos(a)
    reach = jnp.where(x > 0.0, params.tackle_dist, params.tackle_back_dist)
    safe_reach = jnp.where(reach > 1e-6, reach, 1.0)
    p = (jnp.abs(x) / safe_reach) ** params.tackle_exponent + (
        jnp.abs(y) / params.tackle_width) ** params.tackle_exponent
    return jnp.where(reach > 1e-6, p, 1.0), x, y


def tackle(world: World, direction, params: EnvParams, draw):
    """Player::tackle with the success draw `draw` ~ U(0, 1): returns (ball accel, success)."""
    p_fail, x, y = tackle_fail_probability(world, params)
    success = (p_fail < 1.0) & (draw >= p_fail)
    direction = jnp.clip(direction, params.min_moment, params.max_moment)
    eff = (params.max_back_tackle_power + (params.max_tackle_power - params.max_back_tackle_power)
           * (1.0 - jnp.abs(direction) / 180.0)) * params.tackle_power_rate
    eff = eff * (1.0 - 0.5 * jnp.abs(jnp.arctan2(y, x)) / jnp.pi)
    return jnp.where(success, polar(eff, direction + world.body), 0.0), success


def _post_centres(params: EnvParams):
    x = params.pitch_length / 2.0 - params.goal_post_radius
    y = params.goal_width / 2.0 + params.goal_post_radius
    return ((x, -y), (x, y), (-x, -y), (-x, y))


def _collide_posts(pos, vel, radius, params: EnvParams):
    """Reflect a moving circle off the goal posts it would hit this cycle.

    Returns (new position, new pre-decay velocity, whether a post was hit).
    The path is the segment pos -> pos + vel; at first contact the velocity is
    mirrored about the contact normal and the rest of the path is travelled.
    """
    hit_any = jnp.bool_(False)
    reach = radius + params.goal_post_radius
    new_pos = pos + vel
    for centre in _post_centres(params):
        c = jnp.stack([jnp.asarray(centre[0], jnp.float32), jnp.asarray(centre[1], jnp.float32)])
        d = pos - c
        a = jnp.sum(vel * vel)
        b = 2.0 * jnp.sum(d * vel)
        cc = jnp.sum(d * d) - reach * reach
        disc = b * b - 4.0 * a * cc
        safe_a = jnp.where(a > 0.0, a, 1.0)
        s = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / (2.0 * safe_a)
        hit = (~hit_any) & (a > 0.0) & (disc > 0.0) & (s >= 0.0) & (s <= 1.0) & (cc > 0.0)
        contact = pos + s * vel
        n = (contact - c) / jnp.maximum(norm(contact - c), 1e-12)
        reflected = vel - 2.0 * jnp.sum(vel * n) * n
        new_pos = jnp.where(hit, contact + (1.0 - s) * reflected, new_pos)
        vel = jnp.where(hit, reflected, vel)
        hit_any = hit_any | hit
    return new_pos, vel, hit_any


def move(u_r, u_a, pos, vel, accel, *, accel_max, speed_max, rand, decay, radius, params: EnvParams):
    """MPObject::_inc: returns (position, decayed velocity, hit a post)."""
    a_len = norm(accel)
    accel = accel * jnp.where(a_len > accel_max, accel_max / jnp.where(a_len > 0, a_len, 1.0), 1.0)
    pushed = a_len > 0.0
    vel = vel + accel
    v_len = norm(vel)
    over = pushed & (v_len > speed_max)
    vel = vel * jnp.where(over, speed_max / jnp.where(v_len > 0, v_len, 1.0), 1.0)
    vel = vel + _random_polar(u_r, u_a, rand * params.noise * norm(vel))
    pos, vel, hit = _collide_posts(pos, vel, radius, params)
    return pos, vel * decay, hit


def collide(world: World, params: EnvParams):
    """Ball-player collision: push both to the collision distance about their
    midpoint and multiply both velocities by -0.1. Returns (world, collided)."""
    rel = world.ball_pos - world.player_pos
    dist = norm(rel)
    hit = dist < params.collision_dist
    mid = 0.5 * (world.ball_pos + world.player_pos)
    unit = jnp.where(dist > 0.0, rel / jnp.where(dist > 0.0, dist, 1.0),
                     polar(1.0, world.body))
    half = 0.5 * params.collision_dist + 1e-5
    return world.replace(
        ball_pos=jnp.where(hit, mid + half * unit, world.ball_pos),
        player_pos=jnp.where(hit, mid - half * unit, world.player_pos),
        ball_vel=jnp.where(hit, -0.1 * world.ball_vel, world.ball_vel),
        player_vel=jnp.where(hit, -0.1 * world.player_vel, world.player_vel),
    ), hit


def update_stamina(world: World, params: EnvParams) -> World:
    """Player::updateStamina (end of cycle): recovery, effort, then stamina."""
    stamina, effort, recovery = world.stamina, world.effort, world.recovery
    low_rec = stamina <= params.recover_dec_thr * params.stamina_max
    recovery = jnp.where(low_rec, jnp.maximum(params.recover_min, recovery - params.recover_dec),
                         recovery)
    low_eff = stamina <= params.effort_dec_thr * params.stamina_max
    effort = jnp.where(low_eff, jnp.maximum(params.effort_min, effort - params.effort_dec), effort)
    high = stamina >= params.effort_inc_thr * params.stamina_max
    effort = jnp.where(high, jnp.minimum(params.effort_max, effort + params.effort_inc), effort)
    inc = jnp.minimum(recovery * params.stamina_inc_max, params.stamina_max - stamina)
    limited = params.stamina_capacity >= 0.0
    inc = jnp.where(limited, jnp.minimum(inc, jnp.maximum(world.capacity, 0.0)), inc)
    capacity = jnp.where(limited, world.capacity - inc, world.capacity)
    return world.replace(stamina=stamina + inc, effort=effort, recovery=recovery,
                         capacity=capacity)


def cycle(u, world: World, command: Command, params: EnvParams):
    """One server cycle (no referee) with the cycle's U(0, 1) draws `u` ([N_DRAWS],
    see `draws`; the golden replay sets `u[U_TACKLE]` to the recorded outcome).

    Returns (world, Events).
    """
    free = world.frozen <= 0
    kind = jnp.where(free, command.kind, NOOP)

    dash_accel, dash_stamina = dash(world, command.power, command.direction, params)
    turn_noise = (2.0 * u[U_TURN] - 1.0) * params.player_rand * params.noise
    turned = turn(world, command.direction, params, turn_noise)
    kick_accel, in_reach = kick(u, world, command.power, command.direction, params)
    tackle_accel, tackled = tackle(world, command.direction, params, u[U_TACKLE])

    is_dash, is_turn = kind == DASH, kind == TURN
    is_kick, is_tackle = kind == KICK, kind == TACKLE
    player_accel = jnp.where(is_dash, dash_accel, 0.0)
    ball_accel = jnp.where(is_kick, kick_accel, jnp.where(is_tackle, tackle_accel, 0.0))
    world = world.replace(
        stamina=jnp.where(is_dash, dash_stamina, world.stamina),
        body=jnp.where(is_turn, turned, world.body),
        frozen=jnp.where(is_tackle, jnp.int32(params.tackle_cycles), world.frozen),
    )

    p_pos, p_vel, p_post = move(
        u[U_PLAYER_R], u[U_PLAYER_A], world.player_pos, world.player_vel, player_accel,
        accel_max=params.player_accel_max, speed_max=params.player_speed_max,
        rand=params.player_rand, decay=params.player_decay, radius=params.player_size,
        params=params)
    limit = jnp.stack([params.pitch_length / 2.0 + params.pitch_margin,
                       params.pitch_width / 2.0 + params.pitch_margin])
    p_pos = jnp.clip(p_pos, -limit, limit)
    b_pos, b_vel, b_post = move(
        u[U_BALL_R], u[U_BALL_A], world.ball_pos, world.ball_vel, ball_accel,
        accel_max=params.ball_accel_max, speed_max=params.ball_speed_max,
        rand=params.ball_rand, decay=params.ball_decay, radius=params.ball_size, params=params)
    world = world.replace(player_pos=p_pos, player_vel=p_vel, ball_pos=b_pos, ball_vel=b_vel)
    world, collided = collide(world, params)
    world = world.replace(player_pos=jnp.clip(world.player_pos, -limit, limit))
    world = update_stamina(world, params)
    world = world.replace(frozen=jnp.maximum(world.frozen - 1, 0).astype(jnp.int32))
    accepted = is_dash | is_turn | (is_kick & in_reach) | is_tackle
    kicked = (is_kick & in_reach) | (is_tackle & tackled)
    return world, Events(accepted=accepted, kicked=kicked, collided_ball=collided,
                         collided_post=p_post | b_post)
