"""A plain NumPy, one-episode-at-a-time HFO 1v0 loop: the benchmark's baseline.

BENCHMARK BASELINE ONLY, not part of the library. It answers "how fast is
the same environment as a server-style loop?": a Python loop over cycles, one
episode at a time, on NumPy scalars and 2-vectors (float64), with the same
rules as `hfojax` (dash / turn / kick / tackle, `_inc` with its caps, noise,
post collisions and decay, the ball-player collision, stamina, the agent
library's command rewrite, the HFO referee, the 59 features, the rewards and
the auto-reset). It is a straightforward scalar port that mirrors
`hfojax.env.physics`, `hfojax.env.actions`, `hfojax.env.referee`, `hfojax.env.features`,
`hfojax.env.rewards` and `hfojax.env.environment` function by function (same names, same
order), with `if` where `hfojax` computes every branch and selects.

`tests/test_numpy_server.py` checks it against `hfojax` (noise off, and noise
on with shared draws), so the throughput comparison is between equal work.

Random numbers come from a `numpy.random.Generator`: one call for the eight
U(0, 1) draws of a cycle (in the order of `physics.U_*`), so with noise on the two
implementations follow the same distributions but not the same streams.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hfojax.env.params import REWARD_HAND_CRAFTED, EnvParams

DASH, TURN, KICK, TACKLE, NOOP = 0, 1, 2, 3, 4
U_TURN, U_KICK_R, U_KICK_A, U_TACKLE, U_PLAYER_R, U_PLAYER_A, U_BALL_R, U_BALL_A = range(8)
N_DRAWS = 8
IN_GAME, GOAL, CAPTURED_BY_DEFENSE, OUT_OF_BOUNDS, OUT_OF_TIME = 0, 1, 2, 3, 4
N_FEATURES = 59
PENALTY_BOX_X, PENALTY_BOX_HALF_WIDTH = 36.0, 20.16
BALL_SPEED_MAX_FEATURE = 5.0
PLAYER_SPEED_MAX_FEATURE = 0.46
AGENT_OFFSETS = ((-1, -1), (-1, 1), (1, 1), (1, -1), (0, 2), (0, -2), (-2, -2), (-2, 2),
                 (2, 2), (2, -2))
AGENT_SPREAD = 10.5
AGENT_X_RANGE = (-0.1, 52.5)
AGENT_Y_MAX = 27.2
_PARAM_INDEX = {DASH: (0, 1), TURN: (-1, 2), KICK: (3, 4), TACKLE: (-1, 5)}


# ----------------------------------------------------------------------------- physics

@dataclasses.dataclass
class World:
    player_pos: np.ndarray
    player_vel: np.ndarray
    body: float
    stamina: float
    effort: float
    recovery: float
    capacity: float
    frozen: int
    ball_pos: np.ndarray
    ball_vel: np.ndarray

    def replace(self, **kw) -> World:
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass
class Command:
    kind: int
    power: float
    direction: float


def make_world(player_pos, body, ball_pos, p: EnvParams, player_vel=(0.0, 0.0),
               ball_vel=(0.0, 0.0)) -> World:
    return World(player_pos=np.asarray(player_pos, float), player_vel=np.asarray(player_vel, float),
                 body=float(body), stamina=float(p.stamina_max), effort=float(p.effort_init),
                 recovery=float(p.recover_init), capacity=float(p.stamina_capacity), frozen=0,
                 ball_pos=np.asarray(ball_pos, float), ball_vel=np.asarray(ball_vel, float))


def normalize_angle(deg: float) -> float:
    wrapped = (deg + 180.0) % 360.0 - 180.0
    return 180.0 if wrapped == -180.0 else wrapped


def polar(r: float, deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([r * math.cos(a), r * math.sin(a)])


def angle_of(v) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def norm(v) -> float:
    return math.hypot(v[0], v[1])


def clip(x, lo, hi):
    return min(max(x, lo), hi)


def _random_polar(u_r, u_a, max_r):
    return polar(u_r * max_r, 360.0 * u_a - 180.0)


def dash(w: World, power, direction, p: EnvParams):
    power = clip(power, p.min_dash_power, p.max_dash_power)
    direction = clip(direction, p.min_dash_angle, p.max_dash_angle)
    if p.dash_angle_step > 0.0:
        direction = p.dash_angle_step * round(direction / p.dash_angle_step)  # half to even
    back = power < 0.0
    need = -2.0 * power if back else power
    need = min(need, w.stamina + p.extra_stamina)
    stamina = max(0.0, w.stamina - need)
    power = -need / 2.0 if back else need
    a = abs(direction)
    side, back_rate = p.side_dash_rate, p.back_dash_rate
    if a > 90.0:
        dir_rate = back_rate - (back_rate - side) * (1.0 - (a - 90.0) / 90.0)
    else:
        dir_rate = side + (1.0 - side) * (1.0 - a / 90.0)
    dir_rate = clip(dir_rate, 0.0, 1.0)
    edp = abs(w.effort * power * dir_rate * p.dash_power_rate)
    if back:
        direction += 180.0
    return polar(edp, w.body + direction), stamina


def turn(w: World, moment, p: EnvParams, noise):
    moment = clip(moment, p.min_moment, p.max_moment)
    speed = norm(w.player_vel)
    return normalize_angle(w.body + (1.0 + noise) * moment / (1.0 + p.inertia_moment * speed))


def ball_relative(w: World):
    rel = w.ball_pos - w.player_pos
    return norm(rel), normalize_angle(angle_of(rel) - w.body)


def kick(u, w: World, power, direction, p: EnvParams):
    power = clip(power, p.min_kick_power, p.max_kick_power)
    direction = clip(direction, p.min_moment, p.max_moment)
    dist, rel_dir = ball_relative(w)
    dir_diff = math.radians(abs(rel_dir))
    dist_ball = dist - p.player_size - p.ball_size
    if dist_ball > p.kickable_margin:
        return np.zeros(2), False
    eff = power * p.kick_power_rate * (
        1.0 - 0.25 * dir_diff / math.pi - 0.25 * dist_ball / p.kickable_margin)
    accel = polar(eff, w.body + direction)
    pos_rate = 0.5 + 0.25 * (dir_diff / math.pi + dist_ball / p.kickable_margin)
    speed_rate = 0.5 + 0.5 * norm(w.ball_vel) / (p.ball_speed_max * p.ball_decay)
    max_rnd = p.kick_rand * float(p.noise) * abs(power) / p.max_kick_power * (pos_rate + speed_rate)
    return accel + _random_polar(u[U_KICK_R], u[U_KICK_A], max_rnd), True


def tackle_fail_probability(w: World, p: EnvParams):
    rel = w.ball_pos - w.player_pos
    a = math.radians(-w.body)
    x = rel[0] * math.cos(a) - rel[1] * math.sin(a)
    y = rel[0] * math.sin(a) + rel[1] * math.cos(a)
    reach = p.tackle_dist if x > 0.0 else p.tackle_back_dist
    if reach <= 1e-6:
        return 1.0, x, y
    return (abs(x) / reach) ** p.tackle_exponent + (abs(y) / p.tackle_width) ** p.tackle_exponent, x, y


def tackle(w: World, direction, p: EnvParams, draw):
    p_fail, x, y = tackle_fail_probability(w, p)
    if not (p_fail < 1.0 and draw >= p_fail):
        return np.zeros(2), False
    direction = clip(direction, p.min_moment, p.max_moment)
    eff = (p.max_back_tackle_power + (p.max_tackle_power - p.max_back_tackle_power)
           * (1.0 - abs(direction) / 180.0)) * p.tackle_power_rate
    eff = eff * (1.0 - 0.5 * abs(math.atan2(y, x)) / math.pi)
    return polar(eff, direction + w.body), True


def _post_centres(p: EnvParams):
    x = p.pitch_length / 2.0 - p.goal_post_radius
    y = p.goal_width / 2.0 + p.goal_post_radius
    return ((x, -y), (x, y), (-x, -y), (-x, y))


def _collide_posts(pos, vel, radius, p: EnvParams):
    """The first post the segment pos -> pos + vel hits reflects the velocity."""
    reach = radius + p.goal_post_radius
    a = float(vel @ vel)
    if a > 0.0:
        for cx, cy in _post_centres(p):
            d = pos - np.array([cx, cy])
            b = 2.0 * float(d @ vel)
            cc = float(d @ d) - reach * reach
            disc = b * b - 4.0 * a * cc
            if disc <= 0.0 or cc <= 0.0:
                continue
            s = (-b - math.sqrt(disc)) / (2.0 * a)
            if 0.0 <= s <= 1.0:
                contact = pos + s * vel
                n = (contact - np.array([cx, cy])) / reach
                reflected = vel - 2.0 * float(vel @ n) * n
                return contact + (1.0 - s) * reflected, reflected, True
    return pos + vel, vel, False


def move(u_r, u_a, pos, vel, accel, *, accel_max, speed_max, rand, decay, radius, p: EnvParams):
    """MPObject::_inc."""
    a_len = norm(accel)
    if a_len > accel_max:
        accel = accel * (accel_max / a_len)
    vel = vel + accel
    v_len = norm(vel)
    if a_len > 0.0 and v_len > speed_max:
        vel = vel * (speed_max / v_len)
    if p.noise:
        vel = vel + _random_polar(u_r, u_a, rand * norm(vel))
    pos, vel, hit = _collide_posts(pos, vel, radius, p)
    return pos, vel * decay, hit


def collide(w: World, p: EnvParams):
    rel = w.ball_pos - w.player_pos
    dist = norm(rel)
    if not dist < p.collision_dist:
        return w, False
    mid = 0.5 * (w.ball_pos + w.player_pos)
    unit = rel / dist if dist > 0.0 else polar(1.0, w.body)
    half = 0.5 * p.collision_dist + 1e-5
    return w.replace(ball_pos=mid + half * unit, player_pos=mid - half * unit,
                     ball_vel=-0.1 * w.ball_vel, player_vel=-0.1 * w.player_vel), True


def update_stamina(w: World, p: EnvParams) -> World:
    stamina, effort, recovery = w.stamina, w.effort, w.recovery
    if stamina <= p.recover_dec_thr * p.stamina_max:
        recovery = max(p.recover_min, recovery - p.recover_dec)
    if stamina <= p.effort_dec_thr * p.stamina_max:
        effort = max(p.effort_min, effort - p.effort_dec)
    if stamina >= p.effort_inc_thr * p.stamina_max:
        effort = min(p.effort_max, effort + p.effort_inc)
    inc = min(recovery * p.stamina_inc_max, p.stamina_max - stamina)
    capacity = w.capacity
    if p.stamina_capacity >= 0.0:
        inc = min(inc, max(capacity, 0.0))
        capacity = capacity - inc
    return w.replace(stamina=stamina + inc, effort=effort, recovery=recovery, capacity=capacity)


def cycle(u, w: World, command: Command, p: EnvParams):
    """One server cycle (no referee). Returns (world, (accepted, kicked, collided_ball,
    collided_post, player_post)): a post hit by either, and by the player (feature 11)."""
    kind = command.kind if w.frozen <= 0 else NOOP
    player_accel = np.zeros(2)
    ball_accel = np.zeros(2)
    in_reach = tackled = False
    if kind == DASH:
        player_accel, stamina = dash(w, command.power, command.direction, p)
        w = w.replace(stamina=stamina)
    elif kind == TURN:
        noise = (2.0 * u[U_TURN] - 1.0) * p.player_rand * float(p.noise)
        w = w.replace(body=turn(w, command.direction, p, noise))
    elif kind == KICK:
        ball_accel, in_reach = kick(u, w, command.power, command.direction, p)
    elif kind == TACKLE:
        ball_accel, tackled = tackle(w, command.direction, p, u[U_TACKLE])
        w = w.replace(frozen=int(p.tackle_cycles))

    p_pos, p_vel, p_post = move(
        u[U_PLAYER_R], u[U_PLAYER_A], w.player_pos, w.player_vel, player_accel,
        accel_max=p.player_accel_max, speed_max=p.player_speed_max, rand=p.player_rand,
        decay=p.player_decay, radius=p.player_size, p=p)
    lx = p.pitch_length / 2.0 + p.pitch_margin
    ly = p.pitch_width / 2.0 + p.pitch_margin
    p_pos = np.array([clip(p_pos[0], -lx, lx), clip(p_pos[1], -ly, ly)])
    b_pos, b_vel, b_post = move(
        u[U_BALL_R], u[U_BALL_A], w.ball_pos, w.ball_vel, ball_accel,
        accel_max=p.ball_accel_max, speed_max=p.ball_speed_max, rand=p.ball_rand,
        decay=p.ball_decay, radius=p.ball_size, p=p)
    w = w.replace(player_pos=p_pos, player_vel=p_vel, ball_pos=b_pos, ball_vel=b_vel)
    w, collided = collide(w, p)
    w = update_stamina(w, p)
    w = w.replace(frozen=max(w.frozen - 1, 0))
    accepted = kind in (DASH, TURN, TACKLE) or (kind == KICK and in_reach)
    kicked = (kind == KICK and in_reach) or (kind == TACKLE and tackled)
    return w, (accepted, kicked, collided, p_post or b_post, p_post)


# ----------------------------------------------------------------------------- referee

def _goal_right(prev, cur, p: EnvParams) -> bool:
    line = p.pitch_length / 2.0 + p.ball_size
    post_y = p.goal_width / 2.0 + p.goal_post_radius
    if prev[0] == cur[0] or not (cur[0] > line and abs(prev[0]) <= line):
        return False
    s = (line - prev[0]) / (cur[0] - prev[0])
    y = prev[1] + s * (cur[1] - prev[1])
    beside = abs(prev[1]) > post_y and abs(prev[0]) > p.pitch_length / 2.0
    return abs(y) <= post_y and not beside


def goal_side(prev, cur, p: EnvParams) -> int:
    if _goal_right(prev, cur, p):
        return 1
    flip = np.array([-1.0, 1.0])
    return -1 if _goal_right(prev * flip, cur * flip, p) else 0


def in_hfo_area(pos, p: EnvParams) -> bool:
    return 0.0 <= pos[0] <= p.pitch_length / 2.0 and abs(pos[1]) <= p.pitch_width / 2.0


# ----------------------------------------------------------------------------- features

def landmarks(p: EnvParams) -> np.ndarray:
    gx, gy, w = p.pitch_length / 2.0, p.goal_width / 2.0, p.pitch_width / 2.0
    return np.array([(gx, 0.0), (gx, -gy), (gx, gy), (PENALTY_BOX_X, 0.0),
                     (PENALTY_BOX_X, -PENALTY_BOX_HALF_WIDTH),
                     (PENALTY_BOX_X, PENALTY_BOX_HALF_WIDTH), (0.0, 0.0), (0.0, -w), (gx, -w),
                     (gx, w), (0.0, w)])


def _flag(b) -> float:
    return 1.0 if b else -1.0


def _unit_norm(v, lo, hi) -> float:
    return clip(2.0 * (v - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def proximity(dist, p: EnvParams):
    return 2.0 * (1.0 - np.clip(dist / p.feature_max_dist, 0.0, 1.0)) - 1.0


def _unit(v) -> np.ndarray:
    length = norm(v)
    return v / length if length > 0.0 else np.array([1.0, 0.0])


def _sin_cos_relative(v, body_unit):
    u = _unit(v)
    return (body_unit[0] * u[1] - body_unit[1] * u[0], body_unit[0] * u[0] + body_unit[1] * u[1])


def library_kickable(w: World, p: EnvParams) -> bool:
    return norm(w.ball_pos - w.player_pos) <= p.kickable_area - p.library_kickable_margin


def features(w: World, collided_ball, collided_post, last_sent, p: EnvParams,
             lms: np.ndarray | None = None) -> np.ndarray:
    """The 59 features (float32 like hfojax's); `lms` = landmarks(p), cached by the env."""
    lms = landmarks(p) if lms is None else lms
    out = np.empty(N_FEATURES)
    body_unit = polar(1.0, w.body)
    s, c = _sin_cos_relative(w.player_vel, body_unit)
    out[0:2] = 1.0
    out[2], out[3] = -s, c
    out[4] = _unit_norm(norm(w.player_vel), 0.0, PLAYER_SPEED_MAX_FEATURE)
    out[5], out[6] = body_unit[1], body_unit[0]
    out[7] = _unit_norm(w.stamina, 0.0, p.stamina_max)
    out[8] = _flag(w.frozen > 0)
    out[9], out[10], out[11] = _flag(collided_ball), -1.0, _flag(collided_post)
    out[12] = _flag(library_kickable(w, p))
    rel = lms - w.player_pos  # [11, 2]: the landmarks in one small-array step
    dist = np.sqrt(np.sum(rel * rel, axis=1))
    safe = np.where(dist > 0.0, dist, 1.0)[:, None]
    unit = np.where(dist[:, None] > 0.0, rel / safe, np.array([1.0, 0.0]))
    lm = out[13:46].reshape(11, 3)
    lm[:, 0] = body_unit[0] * unit[:, 1] - body_unit[1] * unit[:, 0]
    lm[:, 1] = unit @ body_unit
    lm[:, 2] = proximity(dist, p)
    x, y = w.player_pos
    half_l, half_w = p.pitch_length / 2.0, p.pitch_width / 2.0
    d_lines = np.array([x, half_l - x, half_w + y, half_w - y])
    scale = np.array([1.1 * half_l, 1.1 * half_l, 1.05 * p.pitch_width, 1.05 * p.pitch_width])
    out[46:50] = 1.0 - 2.0 * np.clip(d_lines / scale, 0.0, 1.0)
    out[50] = 1.0
    ball_rel = w.ball_pos - w.player_pos
    out[51], out[52] = _sin_cos_relative(ball_rel, body_unit)
    out[53] = proximity(norm(ball_rel), p)
    out[54] = 1.0
    out[55] = _unit_norm(norm(w.ball_vel), 0.0, BALL_SPEED_MAX_FEATURE)
    bu = _unit(w.ball_vel)
    out[56], out[57] = bu[1], bu[0]
    out[58] = _flag(last_sent)
    return out.astype(np.float32)


# ----------------------------------------------------------------------------- actions

def from_flat(flat, n_kinds: int) -> Command:
    flat = np.asarray(flat, np.float64)
    scores, prm = flat[:n_kinds], flat[n_kinds:]
    kind = int(np.argmax(scores)) if np.all(np.isfinite(scores)) else -1
    power = direction = 0.0
    if kind in _PARAM_INDEX:
        p_i, d_i = _PARAM_INDEX[kind]
        power = float(prm[p_i]) if p_i >= 0 else 0.0
        direction = float(prm[d_i])
    return Command(kind, power, direction)


def is_valid(a: Command) -> bool:
    if not DASH <= a.kind <= NOOP:
        return False
    if a.kind in (DASH, KICK) and not math.isfinite(a.power):
        return False
    return not (a.kind != NOOP and not math.isfinite(a.direction))


def to_command(w: World, a: Command, p: EnvParams):
    """(command reaching the server, sent, invalid), with the librcsc rewrite."""
    valid = is_valid(a)
    kind = a.kind if valid else NOOP
    power = a.power if valid and math.isfinite(a.power) else 0.0
    direction = a.direction if valid and math.isfinite(a.direction) else 0.0
    if p.agent_library:
        if kind == TURN:
            direction = clip(direction * (1.0 + p.inertia_moment * norm(w.player_vel)),
                             p.min_moment, p.max_moment)
        elif kind == KICK:
            power = clip(power, 0.0, 100.0)
        if (kind == KICK and not library_kickable(w, p)) or w.frozen > 0:
            kind = NOOP
    sent = kind != NOOP and w.frozen <= 0
    return Command(kind, power, direction), sent, not valid


# ----------------------------------------------------------------------------- rewards

def distances(w: World, p: EnvParams):
    scale = 2.0 / p.feature_max_dist
    return (scale * norm(w.ball_pos - w.player_pos),
            scale * math.hypot(w.ball_pos[0] - p.pitch_length / 2.0, w.ball_pos[1]))


def reward(prev: World, cur: World, *, goal, kick_bonus, touched, first, done, p: EnvParams):
    binary = p.reward_scale * float(goal)
    if p.reward_kind != REWARD_HAND_CRAFTED:
        return binary
    ab_prev, bg_prev = distances(prev, p)
    ab, bg = distances(cur, p)
    deltas = (ab_prev - ab) + (3.0 * (bg_prev - bg) if touched else 0.0)
    return (0.0 if first or done else deltas) + float(kick_bonus) + binary


# ----------------------------------------------------------------------------- environment

@dataclasses.dataclass
class EnvState:
    world: World
    time: int = 0
    untouched: int = 0
    last_sent: bool = False
    collided_ball: bool = False
    collided_post: bool = False
    touched: bool = False
    kick_rewarded: bool = False
    episode_return: float = 0.0


def reset_world(rng: np.random.Generator, p: EnvParams, body) -> World:
    half_l, half_w = p.pitch_length / 2.0, p.pitch_width / 2.0
    ball = np.array([rng.uniform(p.ball_x_min, p.ball_x_max) * half_l,
                     rng.uniform(-p.ball_y_max, p.ball_y_max) * half_w])
    offset = np.asarray(AGENT_OFFSETS[rng.integers(0, 10)], float)
    agent = ball + AGENT_SPREAD * (rng.random(2) + offset)
    agent = np.array([clip(agent[0], *AGENT_X_RANGE), clip(agent[1], -AGENT_Y_MAX, AGENT_Y_MAX)])
    return make_world(agent, body, ball, p)


class NumpyHFO:
    """HFO 1v0 one episode at a time: `reset()` and `step(flat_action)` (auto-reset)."""

    def __init__(self, params: EnvParams, n_kinds: int = 3, seed: int = 0):
        self.p = params
        self.n_kinds = n_kinds
        self.rng = np.random.default_rng(seed)
        self.lms = landmarks(params)
        self.state: EnvState | None = None

    def observe(self, s: EnvState) -> np.ndarray:
        return features(s.world, s.collided_ball, s.collided_post, s.last_sent, self.p, self.lms)

    def reset(self, body: float | None = None) -> np.ndarray:
        if body is None:
            body = self.rng.uniform(-180.0, 180.0)
        self.state = EnvState(world=reset_world(self.rng, self.p, body))
        return self.observe(self.state)

    def set_state(self, state: EnvState) -> np.ndarray:
        self.state = state
        return self.observe(state)

    def step(self, flat, u=None):
        """One cycle; `u` = the cycle's 8 U(0, 1) draws (default: from the generator).

        Returns (obs, reward, terminated, truncated, info) like `HFOEnv.step`.
        """
        p, s = self.p, self.state
        if u is None:
            u = self.rng.random(N_DRAWS)
        action = flat if isinstance(flat, Command) else from_flat(flat, self.n_kinds)
        prev = s.world
        command, sent, invalid = to_command(prev, action, p)
        world, (_, kicked, collided_ball, _, collided_post) = cycle(u, prev, command, p)

        goal = goal_side(prev.ball_pos, world.ball_pos, p) == 1
        out = not goal and not in_hfo_area(prev.ball_pos, p)
        time = s.time + 1
        near = norm(world.ball_pos - world.player_pos) < p.kickable_area
        untouched = 0 if near else s.untouched + 1
        timeout = not goal and not out and (untouched > p.untouched_time
                                            or time > p.frames_per_trial)
        outcome = GOAL if goal else OUT_OF_BOUNDS if out else OUT_OF_TIME if timeout else IN_GAME
        done = outcome != IN_GAME

        kick_bonus = (library_kickable(world, p) and not library_kickable(prev, p)
                      and not s.kick_rewarded)
        touched = s.touched or near
        r = reward(prev, world, goal=goal, kick_bonus=kick_bonus, touched=touched,
                   first=s.time == 0, done=done, p=p)
        stepped = EnvState(world=world, time=time, untouched=untouched, last_sent=sent,
                           collided_ball=collided_ball, collided_post=collided_post,
                           touched=touched, kick_rewarded=s.kick_rewarded or kick_bonus,
                           episode_return=s.episode_return + r)
        final_obs = self.observe(stepped)
        info = {"final_observation": final_obs, "outcome": outcome, "episode_length": time,
                "episode_return": stepped.episode_return, "invalid_action": int(invalid),
                "kicked": kicked, "stepped_state": stepped}
        if done:
            self.state = EnvState(world=reset_world(self.rng, p, world.body))
            obs = self.observe(self.state)
        else:
            self.state = stepped
            obs = final_obs
        return obs, r, goal or out, timeout, info


def flat_bounds(n_kinds: int, dash_power_min: float = 0.0):
    """`hfojax.env.actions.bounds`: (lo, hi) of the flat action."""
    lo = [-1.0] * n_kinds + [dash_power_min, -180.0, -180.0, 0.0, -180.0, -180.0]
    hi = [1.0] * n_kinds + [100.0, 180.0, 180.0, 100.0, 180.0, 180.0]
    size = n_kinds + (5 if n_kinds == 3 else 6)
    return np.asarray(lo[:size]), np.asarray(hi[:size])


def run_random(params: EnvParams, steps: int, n_kinds: int = 3, seed: int = 0) -> dict:
    """`steps` cycles of uniformly random flat actions (drawn in the loop, like
    `actions.sample_flat`), one episode after another. Returns counts."""
    env = NumpyHFO(params, n_kinds, seed)
    lo, hi = flat_bounds(n_kinds)
    rng = env.rng
    env.reset()
    episodes = goals = 0
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(rng.uniform(lo, hi))
        if terminated or truncated:
            episodes += 1
            goals += info["outcome"] == GOAL
    return {"steps": steps, "episodes": episodes, "goals": goals}
