"""One cycle of the soccer server's physics for one player and the ball.

Pure functions of a :class:`World` (the server's objects) and a
:class:`Command` (what reached the server this cycle). The order inside a
cycle and every formula follow `docs/HFO_DOMAIN.md` ("One cycle, in the
server's order"): the body command acts on state t (the dash as an
acceleration), then each object moves (rcssserver's `MPObject::_inc`: accel
cap, velocity, speed cap, noise, goal posts, position, decay), then the
ball-player collision, then stamina. The referee is not here
(`hfojax.env.referee`): the golden replay runs these functions without HFO's
episode rules, the environment runs them with.

Angles are degrees in the server's convention (0 = +x, positive = clockwise on
the monitor, i.e. towards +y); positions in metres, velocities in m/cycle.
A vector is an array [2, ...] (coordinate first, then any batch axes) and,
inside a cycle, an (x, y) pair: batched over episodes (`hfojax.env.environment`), every
quantity is one contiguous array.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from hfojax.env.xla_barrier import materialize
from hfojax.env.params import EnvParams

# Command kinds (the server's body commands, plus "no command").
DASH, TURN, KICK, TACKLE, NOOP = 0, 1, 2, 3, 4
N_COMMAND_KINDS = 5

_DEG = jnp.pi / 180.0


@struct.dataclass
class World:
    """The server's objects: one player (type 0) and the ball."""

    player_pos: jax.Array  # [2]: x, y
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
    collided_post: jax.Array  # the player or the ball hit a post
    player_post: jax.Array  # the player hit a post: its sense-body collision flag (feature 11)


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


def unit(deg):
    """(cos, sin) of an angle in degrees."""
    a = deg * _DEG
    return jnp.cos(a), jnp.sin(a)


def length(x, y):
    """|(x, y)|, with a gradient-safe zero."""
    sq = x * x + y * y
    return jnp.where(sq > 0.0, jnp.sqrt(jnp.where(sq > 0.0, sq, 1.0)), 0.0)


def norm(v):
    """Euclidean length of a vector [2, ...]."""
    return length(v[0], v[1])


def split(v):
    """A vector [2, ...] as its (x, y) pair."""
    return v[0], v[1]


def pair(x, y):
    """An (x, y) pair as a vector [2, ...]."""
    return jnp.stack([x, y])


# Uniform draws of one cycle, drawn at once: index -> use.
U_TURN, U_KICK_R, U_KICK_A, U_TACKLE, U_PLAYER_R, U_PLAYER_A, U_BALL_R, U_BALL_A = range(8)
N_DRAWS = 8


def _random_polar(u_r, u_a, max_r):
    """polar(U(0, max_r), U(-180, 180)) from two U(0, 1) draws: the server's noise vectors."""
    c, s = unit(360.0 * u_a - 180.0)
    r = u_r * max_r
    return r * c, r * s


def dash_stamina_need(power, params: EnvParams):
    """(stamina a dash of `power` asks for, the clamped power): backwards costs double."""
    power = jnp.clip(power, params.min_dash_power, params.max_dash_power)
    return jnp.where(power < 0.0, -2.0 * power, power), power


def _dash(world: World, power, direction, params: EnvParams):
    """Player::dash: (effective power, direction relative to the body, stamina left)."""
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
    return edp, jnp.where(back, direction + 180.0, direction), stamina


def _turn(world: World, moment, params: EnvParams, noise):
    """Player::turn: the new body angle; `noise` ~ U(-player_rand, player_rand)."""
    moment = jnp.clip(moment, params.min_moment, params.max_moment)
    speed = length(*split(world.player_vel))
    return normalize_angle(world.body + (1.0 + noise) * moment / (1.0 + params.inertia_moment * speed))


def _ball_relative(world: World):
    """The ball's position relative to the player, as an (x, y) pair."""
    return world.ball_pos[0] - world.player_pos[0], world.ball_pos[1] - world.player_pos[1]


def _body_frame(rx, ry, body_cos, body_sin):
    """A relative position in the player's body frame (x ahead, y to its right)."""
    return rx * body_cos + ry * body_sin, ry * body_cos - rx * body_sin


def _tackle_fail(x, y, params: EnvParams):
    """Player::tackle's failure probability for the ball at (x, y) in the body frame."""
    reach = jnp.where(x > 0.0, params.tackle_dist, params.tackle_back_dist)
    safe_reach = jnp.where(reach > 1e-6, reach, 1.0)
    p = (jnp.abs(x) / safe_reach) ** params.tackle_exponent + (
        jnp.abs(y) / params.tackle_width) ** params.tackle_exponent
    return jnp.where(reach > 1e-6, p, 1.0)


def tackle_fail_probability(world: World, params: EnvParams):
    """Player::tackle's failure probability (>= 1: the tackle cannot succeed), and the
    ball's (x, y) in the body frame."""
    x, y = _body_frame(*_ball_relative(world), *unit(world.body))
    return _tackle_fail(x, y, params), x, y


def _collide_posts(px, py, vx, vy, radius, params: EnvParams):
    """Reflect a moving circle off the goal post it would hit this cycle.

    Returns (new position, new pre-decay velocity, whether a post was hit), as
    (x, y) pairs. The path is the segment pos -> pos + vel; at first contact
    the velocity is mirrored about the contact normal and the rest of the path
    is travelled. The four posts are 14.14 m (y) and 104.9 m (x) apart, so a
    path shorter than 13.4 m can reach only the post on the side of its
    midpoint, and that one post is tested.
    """
    reach = radius + params.goal_post_radius
    post_x = params.pitch_length / 2.0 - params.goal_post_radius
    post_y = params.goal_width / 2.0 + params.goal_post_radius
    cx = jnp.where(px + 0.5 * vx >= 0.0, post_x, -post_x)
    cy = jnp.where(py + 0.5 * vy >= 0.0, post_y, -post_y)
    dx, dy = px - cx, py - cy
    a = vx * vx + vy * vy
    b = 2.0 * (dx * vx + dy * vy)
    cc = (dx * dx + dy * dy) - reach * reach
    disc = b * b - 4.0 * a * cc
    safe_a = jnp.where(a > 0.0, a, 1.0)
    s = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / (2.0 * safe_a)
    hit = (a > 0.0) & (disc > 0.0) & (s >= 0.0) & (s <= 1.0) & (cc > 0.0)
    kx, ky = px + s * vx, py + s * vy  # the contact point
    d = jnp.maximum(length(kx - cx, ky - cy), 1e-12)
    ux, uy = (kx - cx) / d, (ky - cy) / d
    along = 2.0 * (vx * ux + vy * uy)
    rx, ry = vx - along * ux, vy - along * uy
    nx = jnp.where(hit, kx + (1.0 - s) * rx, px + vx)
    ny = jnp.where(hit, ky + (1.0 - s) * ry, py + vy)
    return (nx, ny), (jnp.where(hit, rx, vx), jnp.where(hit, ry, vy)), hit


def _move(u_r, u_a, pos, vel, accel, *, accel_max, speed_max, rand, decay, radius,
          params: EnvParams):
    """MPObject::_inc on (x, y) pairs: returns (position, decayed velocity, hit a post)."""
    (px, py), (vx, vy), (ax, ay) = pos, vel, accel
    a_len = length(ax, ay)
    cap = jnp.where(a_len > accel_max, accel_max / jnp.where(a_len > 0, a_len, 1.0), 1.0)
    ax, ay = ax * cap, ay * cap
    pushed = a_len > 0.0
    vx, vy = vx + ax, vy + ay
    v_len = length(vx, vy)
    over = pushed & (v_len > speed_max)
    cap = jnp.where(over, speed_max / jnp.where(v_len > 0, v_len, 1.0), 1.0)
    vx, vy = vx * cap, vy * cap
    nx, ny = _random_polar(u_r, u_a, rand * params.noise * length(vx, vy))
    vx, vy = materialize((vx + nx, vy + ny))
    (px, py), (vx, vy), hit = _collide_posts(px, py, vx, vy, radius, params)
    return (px, py), (vx * decay, vy * decay), hit


def _collide(player, ball, player_vel, ball_vel, body_cos, body_sin, params: EnvParams):
    """Ball-player collision: push both to the collision distance about their midpoint
    and multiply both velocities by -0.1. Returns (player, ball, player_vel, ball_vel,
    collided), each vector an (x, y) pair."""
    rx, ry = ball[0] - player[0], ball[1] - player[1]
    dist = length(rx, ry)
    hit = dist < params.collision_dist
    mx, my = 0.5 * (ball[0] + player[0]), 0.5 * (ball[1] + player[1])
    safe = jnp.where(dist > 0.0, dist, 1.0)
    ux = jnp.where(dist > 0.0, rx / safe, body_cos)
    uy = jnp.where(dist > 0.0, ry / safe, body_sin)
    half = 0.5 * params.collision_dist + 1e-5

    def on_hit(new, old):
        return jnp.where(hit, new, old)

    player = (on_hit(mx - half * ux, player[0]), on_hit(my - half * uy, player[1]))
    ball = (on_hit(mx + half * ux, ball[0]), on_hit(my + half * uy, ball[1]))
    player_vel = tuple(on_hit(-0.1 * v, v) for v in player_vel)
    ball_vel = tuple(on_hit(-0.1 * v, v) for v in ball_vel)
    return player, ball, player_vel, ball_vel, hit


def update_stamina(world: World, params: EnvParams) -> World:
    """Player::updateStamina (end of cycle): recovery, effort, then stamina."""
    stamina, effort, recovery, capacity = _stamina(world.stamina, world.effort, world.recovery,
                                                   world.capacity, params)
    return world.replace(stamina=stamina, effort=effort, recovery=recovery, capacity=capacity)


def _stamina(stamina, effort, recovery, capacity, params: EnvParams):
    low_rec = stamina <= params.recover_dec_thr * params.stamina_max
    recovery = jnp.where(low_rec, jnp.maximum(params.recover_min, recovery - params.recover_dec),
                         recovery)
    low_eff = stamina <= params.effort_dec_thr * params.stamina_max
    effort = jnp.where(low_eff, jnp.maximum(params.effort_min, effort - params.effort_dec), effort)
    high = stamina >= params.effort_inc_thr * params.stamina_max
    effort = jnp.where(high, jnp.minimum(params.effort_max, effort + params.effort_inc), effort)
    inc = jnp.minimum(recovery * params.stamina_inc_max, params.stamina_max - stamina)
    limited = params.stamina_capacity >= 0.0
    inc = jnp.where(limited, jnp.minimum(inc, jnp.maximum(capacity, 0.0)), inc)
    capacity = jnp.where(limited, capacity - inc, capacity)
    return stamina + inc, effort, recovery, capacity


def cycle(u, world: World, command: Command, params: EnvParams):
    """One server cycle (no referee) with the cycle's U(0, 1) draws `u` ([N_DRAWS]
    in the order of the `U_*` indices; the golden replay sets `u[U_TACKLE]` to the
    recorded outcome).

    Every command's rule is computed and the command's kind picks one, so a
    batch of episodes runs as one program; the one acceleration direction a
    command needs is computed once for all kinds. Returns (world, Events).
    """
    free = world.frozen <= 0
    kind = jnp.where(free, command.kind, NOOP)
    is_dash, is_turn = kind == DASH, kind == TURN
    is_kick, is_tackle = kind == KICK, kind == TACKLE
    body_cos, body_sin = unit(world.body)

    # Kick and tackle both read the ball in the body frame (Player::kick, Player::tackle).
    rx, ry = _ball_relative(world)
    x, y = _body_frame(rx, ry, body_cos, body_sin)
    dist = length(rx, ry)
    dir_diff = jnp.abs(jnp.arctan2(y, x))  # |angle(ball - player) - body| in radians
    body_cos, body_sin, x, y, dist, dir_diff = materialize((body_cos, body_sin, x, y, dist,
                                                            dir_diff))
    dist_ball = dist - params.player_size - params.ball_size
    in_reach = dist_ball <= params.kickable_margin
    power = jnp.clip(command.power, params.min_kick_power, params.max_kick_power)
    kick_eff = power * params.kick_power_rate * (
        1.0 - 0.25 * dir_diff / jnp.pi - 0.25 * dist_ball / params.kickable_margin)
    pos_rate = 0.5 + 0.25 * (dir_diff / jnp.pi + dist_ball / params.kickable_margin)
    speed_rate = 0.5 + 0.5 * length(*split(world.ball_vel)) / (params.ball_speed_max *
                                                              params.ball_decay)
    kick_rnd = params.kick_rand * params.noise * jnp.abs(power) / params.max_kick_power * (
        pos_rate + speed_rate)
    p_fail = _tackle_fail(x, y, params)
    tackled = (p_fail < 1.0) & (u[U_TACKLE] >= p_fail)
    moment = jnp.clip(command.direction, params.min_moment, params.max_moment)
    tackle_eff = (params.max_back_tackle_power + (
        params.max_tackle_power - params.max_back_tackle_power) * (1.0 - jnp.abs(moment) / 180.0)
    ) * params.tackle_power_rate * (1.0 - 0.5 * dir_diff / jnp.pi)
    edp, dash_dir, dash_stamina = _dash(world, command.power, command.direction, params)

    # The acceleration of the command's object: its size, then one direction for all kinds.
    size = jnp.where(is_dash, edp, jnp.where(is_kick & in_reach, kick_eff,
                                             jnp.where(is_tackle & tackled, tackle_eff, 0.0)))
    ac, as_ = unit(world.body + jnp.where(is_dash, dash_dir, moment))
    kx, ky = _random_polar(u[U_KICK_R], u[U_KICK_A], kick_rnd)
    kick_noise = is_kick & in_reach
    ball_accel = (jnp.where(is_dash, 0.0, size * ac + jnp.where(kick_noise, kx, 0.0)),
                  jnp.where(is_dash, 0.0, size * as_ + jnp.where(kick_noise, ky, 0.0)))
    player_accel = (jnp.where(is_dash, size * ac, 0.0), jnp.where(is_dash, size * as_, 0.0))

    turn_noise = (2.0 * u[U_TURN] - 1.0) * params.player_rand * params.noise
    body = jnp.where(is_turn, _turn(world, command.direction, params, turn_noise), world.body)
    stamina = jnp.where(is_dash, dash_stamina, world.stamina)
    frozen = jnp.where(is_tackle, jnp.int32(params.tackle_cycles), world.frozen)
    ball_accel, player_accel, body, stamina, frozen = materialize((ball_accel, player_accel, body,
                                                                   stamina, frozen))

    player, player_vel, player_post = _move(
        u[U_PLAYER_R], u[U_PLAYER_A], split(world.player_pos), split(world.player_vel),
        player_accel, accel_max=params.player_accel_max, speed_max=params.player_speed_max,
        rand=params.player_rand, decay=params.player_decay, radius=params.player_size,
        params=params)
    lim_x = params.pitch_length / 2.0 + params.pitch_margin
    lim_y = params.pitch_width / 2.0 + params.pitch_margin
    player = (jnp.clip(player[0], -lim_x, lim_x), jnp.clip(player[1], -lim_y, lim_y))
    ball, ball_vel, ball_post = _move(
        u[U_BALL_R], u[U_BALL_A], split(world.ball_pos), split(world.ball_vel), ball_accel,
        accel_max=params.ball_accel_max, speed_max=params.ball_speed_max,
        rand=params.ball_rand, decay=params.ball_decay, radius=params.ball_size, params=params)
    player, player_vel, ball, ball_vel, (new_cos, new_sin) = materialize(
        (player, player_vel, ball, ball_vel, unit(body)))
    player, ball, player_vel, ball_vel, collided = _collide(player, ball, player_vel, ball_vel,
                                                            new_cos, new_sin, params)
    player = (jnp.clip(player[0], -lim_x, lim_x), jnp.clip(player[1], -lim_y, lim_y))
    player, ball, player_vel, ball_vel = materialize((player, ball, player_vel, ball_vel))
    stamina, effort, recovery, capacity = _stamina(stamina, world.effort, world.recovery,
                                                   world.capacity, params)
    world = World(player_pos=pair(*player), player_vel=pair(*player_vel), body=body,
                  stamina=stamina, effort=effort, recovery=recovery, capacity=capacity,
                  frozen=jnp.maximum(frozen - 1, 0).astype(jnp.int32), ball_pos=pair(*ball),
                  ball_vel=pair(*ball_vel))
    accepted = is_dash | is_turn | (is_kick & in_reach) | is_tackle
    kicked = (is_kick & in_reach) | (is_tackle & tackled)
    return world, Events(accepted=accepted, kicked=kicked, collided_ball=collided,
                         collided_post=player_post | ball_post, player_post=player_post)
