"""Property-based tests (hypothesis) of the environment and the replay buffers.

Profiles: "default" (small, derandomised: the same examples on every run) and
"stress" (many random examples), chosen with the environment variable
HFOJAX_HYPOTHESIS_PROFILE (default "default"). Every property is collected
twice: `test_x` under the selected profile (in the default run) and
`test_x_stress` marked `stress` under the stress profile (`pytest -m stress`).
The profiles are applied per test here and not loaded globally, so other test
modules are not affected.

Speed: every jitted function below is compiled once per module with fixed
shapes and dtypes; hypothesis values reach it as array arguments (states,
actions, keys as raw uint32[2], EnvParams with array leaves), never as
constants, so no example recompiles anything.
"""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from hfojax.env import actions, features, physics, referee, rng
from hfojax.learner import replay
from hfojax.env.actions import DASH, KICK, NOOP, TACKLE, Action
from hfojax.env.environment import EnvState, HFOEnv, observe
from hfojax.env.params import make_params

# --- hypothesis profiles ------------------------------------------------------

_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
settings.register_profile("default", max_examples=30, deadline=None, derandomize=True,
                          database=None, suppress_health_check=_HEALTH, print_blob=True)
settings.register_profile("stress", max_examples=600, deadline=None,
                          suppress_health_check=_HEALTH, print_blob=True)
PROFILE = os.environ.get("HFOJAX_HYPOTHESIS_PROFILE", "default")
QUICK = settings.get_profile(PROFILE)
STRESS = settings.get_profile("stress")


def properties(**strategies):
    """Turn `check(**values)` into (test under QUICK, test under STRESS marked stress)."""

    def wrap(check):
        quick = settings(QUICK)(given(**strategies)(check))
        stress = pytest.mark.stress(settings(STRESS)(given(**strategies)(check)))
        return quick, stress

    return wrap


# --- strategies ---------------------------------------------------------------

NASTY = [math.nan, math.inf, -math.inf, 1e30, -1e30, 1e-30, -1e-30, 1e-45, -1e-45, 1e-40,
         -1e-40, 0.0, -0.0, 3.4028235e38, -3.4028235e38, 100.0, -100.0, 180.0, -180.0, 45.0,
         22.5, -22.5, 1e5, -1e5]
any_float = st.one_of(st.floats(-250.0, 250.0, width=32), st.sampled_from(NASTY),
                      st.floats(width=32))
seeds = st.integers(0, 2**32 - 1)
noises = st.booleans()

HALF_L, HALF_W, MARGIN = 52.5, 34.0, 5.0
LIM_X, LIM_Y = HALF_L + MARGIN, HALF_W + MARGIN  # 57.5, 39
P_SPEED, B_SPEED = 1.05, 3.0


def f32(lo, hi):
    """Floats of float32 in [lo, hi] (bounds rounded to float32)."""
    return st.floats(float(np.float32(lo)), float(np.float32(hi)), width=32)


def velocity(cap):
    """A velocity of speed up to `cap` (polar draw), sometimes exactly zero."""
    speed = st.one_of(st.just(0.0), f32(0.0, cap), st.sampled_from([cap, cap / 3.0]))
    return st.tuples(speed, f32(-180.0, 180.0)).map(
        lambda ra: (np.float32(ra[0] * math.cos(math.radians(ra[1]))),
                    np.float32(ra[0] * math.sin(math.radians(ra[1])))))


@st.composite
def states(draw, ball_x=None, time_max=500, untouched_max=100, speed_factor=3.0):
    """A valid EnvState: positions within the pitch plus margin, speeds up to
    `speed_factor` x the caps, any body angle, stamina in [0, 8000], frozen 0..10.

    The ball is anywhere, or near the player (kicks and collisions happen), or
    near the goal mouth (goals happen); the player is often not frozen.
    """
    vec = lambda x, y: np.asarray([x, y], np.float32)  # noqa: E731
    player = vec(draw(f32(-LIM_X, LIM_X)), draw(f32(-LIM_Y, LIM_Y)))
    region = draw(st.sampled_from(["anywhere", "near player", "goal mouth"]))
    if ball_x is not None:
        ball = vec(draw(ball_x), draw(f32(-LIM_Y, LIM_Y)))
    elif region == "near player":
        r, a = draw(f32(0.0, 1.2)), math.radians(draw(f32(-180.0, 180.0)))
        ball = np.clip(player + vec(r * math.cos(a), r * math.sin(a)), [-LIM_X, -LIM_Y],
                       [LIM_X, LIM_Y]).astype(np.float32)
    elif region == "goal mouth":
        ball = vec(draw(f32(48.0, 52.585)), draw(f32(-7.5, 7.5)))
    else:
        ball = vec(draw(f32(-LIM_X, LIM_X)), draw(f32(-LIM_Y, LIM_Y)))
    world = physics.World(
        player_pos=player,
        player_vel=vec(*draw(velocity(speed_factor * P_SPEED))),
        body=np.float32(draw(f32(-180.0, 180.0))),
        stamina=np.float32(draw(st.one_of(st.sampled_from([0.0, 8000.0]), f32(0.0, 8000.0)))),
        effort=np.float32(draw(f32(0.6, 1.0))),
        recovery=np.float32(draw(f32(0.5, 1.0))),
        capacity=np.float32(draw(st.one_of(st.just(0.0), f32(0.0, 130600.0)))),
        frozen=np.int32(draw(st.one_of(st.just(0), st.integers(0, 10)))),
        ball_pos=ball,
        ball_vel=vec(*draw(velocity(speed_factor * B_SPEED))))
    b = lambda: np.bool_(draw(st.booleans()))  # noqa: E731
    return EnvState(world=world, time=np.int32(draw(st.integers(0, time_max))),
                    untouched=np.int32(draw(st.integers(0, untouched_max))),
                    last_sent=b(), collided_ball=b(), collided_post=b(), touched=b(),
                    kick_rewarded=b(), episode_return=np.float32(draw(f32(-10.0, 10.0))))


@st.composite
def any_actions(draw):
    """Any kind in [-3, 8] (mostly a valid one) with any float parameters."""
    kind = draw(st.one_of(st.integers(DASH, TACKLE), st.integers(-3, 8)))
    return Action(kind=np.int32(kind), power=np.float32(draw(any_float)),
                  direction=np.float32(draw(any_float)))


def raw_key(seed: int) -> np.ndarray:
    """A legacy PRNG key as a plain uint32[2] array (no jax call per example)."""
    return np.asarray([seed // 2**16, seed % 2**16], np.uint32)


# --- compiled environment functions (one compile each) -------------------------

ENV = HFOEnv(3)
_as_arrays = lambda p: jax.tree.map(jnp.asarray, p)  # noqa: E731
PARAMS = {False: _as_arrays(make_params(noise=False)), True: _as_arrays(make_params(noise=True))}
DEFAULT = make_params()


def _step_and_cycle(key, state, action, params):
    """env.step, its cycle's world before the auto-reset (the same key split and
    command as env.step), and a second step with NOOP from the returned state."""
    obs, nxt, reward, term, trunc, info = ENV.step(key, state, action, params)
    if not isinstance(action, Action):
        action = actions.from_flat(action, ENV.n_kinds)
    command, _, _ = actions.to_command(state.world, action, params)
    # the cycle's events from the step's own draws (hfojax.env.rng: the first N_DRAWS of its key)
    _, events = physics.cycle(rng.uniform(rng.words(key), physics.N_DRAWS), state.world, command,
                              params)
    final = info["final_state"]
    world = final.world
    noop = Action(kind=jnp.int32(NOOP), power=jnp.float32(0), direction=jnp.float32(0))
    _, _, _, term2, _, info2 = ENV.step(jax.random.fold_in(key, 7), nxt, noop, params)
    return dict(obs=obs, next=nxt, reward=reward, term=term, trunc=trunc,
                outcome=info["outcome"], final=info["final_observation"],
                invalid=info["invalid_action"], world=world, command_kind=command.kind,
                collided=final.collided_ball, post=events.collided_post,
                obs_of_next=observe(nxt, params),
                term2=term2, outcome2=info2["outcome"],
                kickable=features.library_kickable(state.world, params),
                in_area=referee.in_hfo_area(state.world.ball_pos, params))


STEP = jax.jit(_step_and_cycle)


def run_step(state, action, noise, seed):
    out = STEP(raw_key(seed), state, action, PARAMS[noise])
    return jax.tree.map(np.asarray, out)


POST_SLACK = 1.0 + 1e-5  # float32 rounding of the mirror image


def speed(v):
    return float(np.hypot(np.float64(v[0]), np.float64(v[1])))


# --- environment properties ---------------------------------------------------

def _check_features(o, mask=None, what="obs", bound=1.0):
    assert o.shape == (features.N_FEATURES,)
    assert np.all(np.isfinite(o)), f"{what}: non-finite features at {np.where(~np.isfinite(o))}"
    bad = np.abs(o) > bound
    if mask is not None:
        bad &= ~mask
    assert not bad.any(), f"{what}: features outside [-1, 1]: {dict(zip(*np.where(bad), o[bad]))}"


def _check_reset_state(s, body, what):
    """A state of HFO's reset distribution (hfojax.env.environment.reset_world) with `body` carried over."""
    w = s.world
    assert 0.0 <= w.ball_pos[0] <= 10.5 + 1e-5 and abs(w.ball_pos[1]) <= 27.2 + 1e-4, what
    assert -0.1 - 1e-6 <= w.player_pos[0] <= 52.5 + 1e-5, what
    assert abs(w.player_pos[1]) <= 27.2 + 1e-4, what
    np.testing.assert_array_equal(w.player_vel, 0.0)
    np.testing.assert_array_equal(w.ball_vel, 0.0)
    assert w.stamina == DEFAULT.stamina_max and w.effort == DEFAULT.effort_init, what
    assert w.recovery == DEFAULT.recover_init and w.capacity == DEFAULT.stamina_capacity, what
    assert w.frozen == 0 and s.time == 0 and s.untouched == 0, what
    assert not (s.last_sent or s.collided_ball or s.collided_post or s.touched
                or s.kick_rewarded), what
    assert s.episode_return == 0.0, what
    assert w.body == body, f"{what}: the body angle is not carried over"


def _expected_invalid(a: Action) -> bool:
    kind, power, direction = int(a.kind), float(a.power), float(a.direction)
    if not DASH <= kind <= NOOP:
        return True
    uses_power = kind in (DASH, KICK)
    uses_dir = kind <= TACKLE
    return (uses_power and not math.isfinite(power)) or (uses_dir and not math.isfinite(direction))


def check_step(state, action, noise, seed):
    r = run_step(state, action, noise, seed)
    prev, w, nxt = state.world, r["world"], r["next"]
    done = bool(r["term"] or r["trunc"])
    p = DEFAULT
    event(f"outcome {referee.OUTCOME_NAMES[int(r['outcome'])]}")
    event(f"command {actions.KIND_NAMES[int(r['command_kind'])]}")
    if r["collided"]:
        event("ball collision")
    # features: finite and in [-1, 1]
    _check_features(r["final"], what="final_observation")
    _check_features(r["obs"], what="obs")
    np.testing.assert_array_equal(r["obs"], r["obs_of_next"])
    assert np.isfinite(r["reward"])
    # outcome bookkeeping
    outcome = int(r["outcome"])
    assert bool(r["term"]) == (outcome in (referee.GOAL, referee.OUT_OF_BOUNDS))
    assert bool(r["trunc"]) == (outcome == referee.OUT_OF_TIME)
    assert not (r["term"] and r["trunc"])
    # invalid actions are reported and become NOOP
    if isinstance(action, Action):
        assert bool(r["invalid"]) == _expected_invalid(action)
        if r["invalid"]:
            assert int(r["command_kind"]) == NOOP
    # the cycle's world is the one env.step returns when the episode goes on
    if not done:
        for name in ("player_pos", "player_vel", "body", "stamina", "ball_pos", "ball_vel"):
            np.testing.assert_allclose(getattr(nxt.world, name), getattr(w, name), rtol=1e-6,
                                       atol=1e-6, err_msg=name)
    # the player stays within the pitch plus margin (a ball collision after the
    # clamp can push it up to collision_dist / 2 further: test_collision_at_the_margin)
    slack = 0.0
    assert abs(w.player_pos[0]) <= LIM_X + slack and abs(w.player_pos[1]) <= LIM_Y + slack, \
        w.player_pos
    assert np.all(np.isfinite(w.player_pos)) and np.all(np.isfinite(w.ball_pos))
    # speeds: the cap applies in a cycle whose acceleration is non-zero; the
    # movement noise (up to rand * |v|, added after the cap) can add to it.
    # A goal-post reflection gains up to ~0.3% speed (test_post_reflection_keeps_the_speed):
    # allowed here so that the cap itself is still tested in post cycles.
    post = POST_SLACK if r["post"] else 1.0
    for vel0, vel1, cap, rand, decay in (
            (prev.player_vel, w.player_vel, p.player_speed_max, p.player_rand, p.player_decay),
            (prev.ball_vel, w.ball_vel, p.ball_speed_max, p.ball_rand, p.ball_decay)):
        grow = (1.0 + rand * noise) * decay * post
        assert speed(vel1) <= max(cap, speed(vel0)) * grow * (1 + 1e-5) + 1e-5, (vel0, vel1)
    free = prev.frozen == 0 and not _expected_invalid(action)
    if free and int(action.kind) == DASH and abs(float(action.power)) >= 1e-3:
        bound = p.player_speed_max * (1.0 + p.player_rand * noise) * p.player_decay * post
        assert speed(w.player_vel) <= bound + 1e-5, ("dash", prev.player_vel, w.player_vel)
    if free and int(action.kind) == KICK and float(action.power) >= 1e-3 and r["kickable"]:
        bound = p.ball_speed_max * (1.0 + p.ball_rand * noise) * p.ball_decay * post
        assert speed(w.ball_vel) <= bound + 1e-5, ("kick", prev.ball_vel, w.ball_vel)
    # stamina
    assert 0.0 <= w.stamina <= p.stamina_max and 0.0 <= nxt.world.stamina <= p.stamina_max
    # the referee: a ball outside the HFO area ends the episode, one step late
    if not r["in_area"]:
        assert r["term"], "the ball was outside the HFO area, the episode goes on"
    ball_out = not (0.0 <= w.ball_pos[0] <= HALF_L and abs(w.ball_pos[1]) <= HALF_W)
    if ball_out and not done:
        assert r["term2"], f"the ball left the area ({w.ball_pos}) and the next step goes on"
    beyond_margin = abs(w.ball_pos[0]) > LIM_X or abs(w.ball_pos[1]) > LIM_Y
    if beyond_margin:
        assert r["term"] or r["term2"], "the ball is beyond the pitch margin, the episode goes on"
    # time limits: a state that goes on is within both limits
    if not done:
        assert nxt.time == state.time + 1 and nxt.time <= p.frames_per_trial
        assert nxt.untouched <= p.untouched_time
    # auto-reset: a fresh state of the reset distribution
    if done:
        _check_reset_state(nxt, w.body, f"auto-reset after outcome {outcome}")


def plain_state(player_pos, body, ball_pos, player_vel=(0.0, 0.0), ball_vel=(0.0, 0.0),
                time=0, frozen=0, stamina=8000.0):
    """An EnvState of numpy leaves with the dtypes of `states()` (no jax call)."""
    vec = lambda v: np.asarray(v, np.float32)  # noqa: E731
    world = physics.World(
        player_pos=vec(player_pos), player_vel=vec(player_vel), body=np.float32(body),
        stamina=np.float32(stamina), effort=np.float32(1.0), recovery=np.float32(1.0),
        capacity=np.float32(130600.0), frozen=np.int32(frozen), ball_pos=vec(ball_pos),
        ball_vel=vec(ball_vel))
    f = np.bool_(False)
    return EnvState(world=world, time=np.int32(time), untouched=np.int32(0), last_sent=f,
                    collided_ball=f, collided_post=f, touched=f, kick_rewarded=f,
                    episode_return=np.float32(0.0))


def act(kind, power=0.0, direction=0.0):
    return Action(kind=np.int32(kind), power=np.float32(power), direction=np.float32(direction))


# Hand-picked cases, run first: a huge dash with a NaN direction (invalid), a
# fast ball kicked at the goal line, the ball at the pitch corner, the player at
# the margin's edge dashing outwards, a frozen player, a ball resting just past
# the goal line.
STEP_EXAMPLES = [
    (plain_state((10.0, 3.0), 17.0, (20.0, 5.0)), act(DASH, 1e30, math.nan)),
    (plain_state((52.0, 0.0), 0.0, (52.4, 0.0), ball_vel=(8.9, 0.0)), act(KICK, 100.0, 0.0)),
    (plain_state((57.5, 39.0), 45.0, (57.5, 38.9), player_vel=(3.0, 1.0)), act(DASH, 100, 0)),
    (plain_state((-57.5, -39.0), -135.0, (0.0, 0.0)), act(DASH, -100.0, 0.0)),
    (plain_state((30.0, 0.0), 0.0, (30.5, 0.0), frozen=5), act(TACKLE, 0.0, 1e-40)),
    (plain_state((50.0, 0.0), 0.0, (52.55, 0.0), stamina=0.0), act(DASH, 100.0, 180.0)),
]


def _with_examples(check, cases, **fixed):
    for state, action in cases:
        check = example(state=state, action=action, **fixed)(check)
    return check


def check_step_invariants(state, action, noise, seed):
    check_step(state, action, noise, seed)


test_step_invariants, test_step_invariants_stress = properties(
    state=states(), action=any_actions(), noise=noises, seed=seeds)(
    _with_examples(check_step_invariants, STEP_EXAMPLES, noise=False, seed=0))


@st.composite
def capped_states(draw):
    """Initial speeds within the caps (so the cap bounds every cycle's speed)."""
    return draw(states(speed_factor=1.0))


def check_capped_speeds(state, action, noise, seed):
    r = run_step(state, action, noise, seed)
    w, p = r["world"], DEFAULT
    post = POST_SLACK if r["post"] else 1.0
    assert speed(w.player_vel) <= p.player_speed_max * (1 + p.player_rand * noise) \
        * p.player_decay * post + 1e-5
    assert speed(w.ball_vel) <= p.ball_speed_max * (1 + p.ball_rand * noise) * p.ball_decay \
        * post + 1e-5


test_speeds_within_caps, test_speeds_within_caps_stress = properties(
    state=capped_states(), action=any_actions(), noise=noises, seed=seeds)(check_capped_speeds)


@st.composite
def dash_or_kick(draw):
    kind = draw(st.sampled_from([DASH, KICK]))
    power = draw(st.one_of(f32(1e-3, 100.0), st.sampled_from([100.0, 1e30])))
    if kind == DASH and draw(st.booleans()):
        power = -power
    return Action(kind=np.int32(kind), power=np.float32(power),
                  direction=np.float32(draw(st.one_of(f32(-180.0, 180.0), st.sampled_from(
                      [1e30, -1e30, 1e-40]))))), kind


@st.composite
def pushed_cases(draw):
    """A free player (not frozen) with a DASH, or a KICK with the ball kickable."""
    state = draw(states(speed_factor=3.0))
    action, kind = draw(dash_or_kick())
    w = state.world.replace(frozen=np.int32(0))
    if kind == KICK:  # put the ball within the library's kickable distance (1.03 m)
        r, a = draw(f32(0.0, 1.0)), draw(f32(-180.0, 180.0))
        ball = w.player_pos + np.asarray([r * math.cos(math.radians(a)),
                                          r * math.sin(math.radians(a))], np.float32)
        w = w.replace(ball_pos=ball.astype(np.float32))
    return state.replace(world=w), action


def check_cap_after_acceleration(case, noise, seed):
    """speed <= speed_max * decay after a cycle with a non-zero acceleration, whatever
    the speed before (the movement noise adds at most rand * |v|)."""
    state, action = case
    r = run_step(state, action, noise, seed)
    w, p = r["world"], DEFAULT
    post = POST_SLACK if r["post"] else 1.0
    if int(action.kind) == DASH:
        bound = p.player_speed_max * (1 + p.player_rand * noise) * p.player_decay * post
        assert speed(w.player_vel) <= bound + 1e-5, (state.world.player_vel, w.player_vel)
    else:
        assert r["kickable"]
        bound = p.ball_speed_max * (1 + p.ball_rand * noise) * p.ball_decay * post
        assert speed(w.ball_vel) <= bound + 1e-5, (state.world.ball_vel, w.ball_vel)


test_cap_after_acceleration, test_cap_after_acceleration_stress = properties(
    case=pushed_cases(), noise=noises, seed=seeds)(check_cap_after_acceleration)


@st.composite
def flat_actions(draw):
    return np.asarray(draw(st.lists(any_float, min_size=ENV.action_dim,
                                    max_size=ENV.action_dim)), np.float32)


def check_flat_action(state, flat, noise, seed):
    """A flat actor output of arbitrary floats: the same invariants; non-finite
    scores are an invalid action."""
    r = run_step(state, flat, noise, seed)
    _check_features(r["final"], what="final_observation")
    _check_features(r["obs"], what="obs")
    if not np.all(np.isfinite(flat[:ENV.n_kinds])):
        assert r["invalid"] == 1
    slack = 0.0
    assert abs(r["world"].player_pos[0]) <= LIM_X + slack
    assert abs(r["world"].player_pos[1]) <= LIM_Y + slack


test_flat_actions, test_flat_actions_stress = properties(
    state=states(), flat=flat_actions(), noise=noises, seed=seeds)(check_flat_action)


def check_auto_reset(state, action, noise, seed):
    """A ball outside the HFO area ends the episode; the returned state is a fresh one."""
    r = run_step(state, action, noise, seed)
    assert r["term"] and int(r["outcome"]) in (referee.OUT_OF_BOUNDS, referee.GOAL)
    _check_reset_state(r["next"], r["world"].body, "auto-reset")
    _check_features(r["obs"], None, "obs of the new episode")
    assert r["obs"][58] == -1.0  # nothing sent yet in the new episode


outside_x = st.one_of(f32(-LIM_X, -1e-3), f32(HALF_L + 1e-3, LIM_X))
test_auto_reset, test_auto_reset_stress = properties(
    state=states(ball_x=outside_x), action=any_actions(), noise=noises, seed=seeds)(
    check_auto_reset)

# --- whole episodes: every episode ends within frames_per_trial + 1 steps ---------

FPT = 40
N_EPISODE_STEPS = 3 * (FPT + 1)


def _episodes(key, action, params):
    k_reset, k_steps = jax.random.split(key)
    _, state = ENV.reset(k_reset, params)

    def body(s, k):
        _, s, _, term, trunc, info = ENV.step(k, s, action, params)
        return s, (term | trunc, s.time, info["episode_length"])

    _, (done, time, length) = jax.lax.scan(body, state, jax.random.split(k_steps,
                                                                         N_EPISODE_STEPS))
    return done, time, length


EPISODES = jax.jit(_episodes)


def check_episodes_end(action, noise, untouched, seed):
    params = _as_arrays(make_params(noise=noise, frames_per_trial=FPT, untouched_time=untouched))
    done, time, length = jax.tree.map(np.asarray, EPISODES(raw_key(seed), action, params))
    assert done[:FPT + 1].any(), "no episode end within frames_per_trial + 1 steps"
    ends = np.flatnonzero(done)
    gaps = np.diff(np.concatenate([[-1], ends, [N_EPISODE_STEPS - 1]]))
    assert gaps.max() <= FPT + 1, f"an episode lasted {gaps.max()} > {FPT + 1} steps"
    assert np.all(length[done] <= FPT + 1)
    assert np.all(length[done] >= 1)
    assert np.all(time <= FPT) and np.all(time[done] == 0)


test_episodes_end, test_episodes_end_stress = properties(
    action=any_actions(), noise=noises, untouched=st.integers(1, 200), seed=seeds)(
    check_episodes_end)


def test_collision_at_the_margin_keeps_the_player_inside():
    state = plain_state((57.5, 39.0), 45.0, (57.5, 38.9), player_vel=(3.0, 1.0))
    r = run_step(state, act(DASH, 100.0, 0.0), False, 0)
    assert r["collided"]
    w = r["world"]
    assert abs(w.player_pos[0]) <= LIM_X and abs(w.player_pos[1]) <= LIM_Y, w.player_pos


def test_features_within_one_exactly():
    state = plain_state((0.0, 0.0), 0.0, (0.0, 0.0), stamina=0.0)
    state = state.replace(world=state.world.replace(capacity=np.float32(0.0)))
    r = run_step(state, act(1, 0.0, 1.0), True, 0)
    _check_features(r["final"], None, "final_observation", bound=1.0)


def test_post_reflection_keeps_the_speed():
    state = plain_state((20.0, 0.0), 0.0, (51.479946, 9.977766),
                        ball_vel=(0.9662553, -2.8401322))
    r = run_step(state, act(NOOP), False, 0)
    assert r["post"]
    p = DEFAULT
    assert speed(r["world"].ball_vel) <= p.ball_speed_max * p.ball_decay + 1e-5


# --- unit vectors of tiny vectors (XLA flushes subnormal squares) --------------------------------

_FEATURES = jax.jit(lambda w: features.features(w, False, False, False, PARAMS[False]))


def test_unit_vector_features_of_tiny_vectors():
    vel = np.asarray([1.3e-19 * math.cos(math.radians(30.0)),
                      1.3e-19 * math.sin(math.radians(30.0))], np.float32)
    w = physics.make_world((10.0, 3.0), 17.0, (20.0, 5.0), DEFAULT, player_vel=vel,
                           ball_vel=vel)
    o = np.asarray(_FEATURES(w))
    assert np.all(np.abs(o) <= 1.0), {int(i): float(o[i]) for i in np.flatnonzero(np.abs(o) > 1)}


def test_features_stay_in_range_while_the_speed_decays():
    params = PARAMS[False]
    state = plain_state((20.0, 0.0), 0.0, (40.0, 10.0), player_vel=(0.8, 0.45))
    turn = act(1, 0.0, 1.0)
    step = jax.jit(ENV.step)
    bad = []
    for t in range(60):
        obs, state, _, term, trunc, _ = step(raw_key(t), state, turn, params)
        assert not (term or trunc)
        o = np.asarray(obs)
        if np.any(np.abs(o) > 1.0):
            bad.append((t, float(np.max(np.abs(state.world.player_vel))), float(np.max(np.abs(o)))))
    assert not bad, bad


# --- replay buffers -----------------------------------------------------------

CAP = 32
EXAMPLE = {"id": jnp.int32(0), "payload": jnp.float32(0), "mc_return": jnp.float32(0)}
FIFO = replay.make_fifo(CAP)
RMR = replay.make_rmr(CAP, alpha=1.0)
RMR0 = replay.make_rmr(CAP, alpha=0.0)  # f = exp(0 * ret): NaN for +-inf returns
W, PASSES = 8, 3
RMR_SMALL = replay.make_rmr(CAP, alpha=1.0, window=W, max_passes=PASSES)
FIFO_ADD, RMR_ADD, RMR0_ADD = jax.jit(FIFO.add), jax.jit(RMR.add), jax.jit(RMR0.add)
RMR_DRAWS_ADD = jax.jit(RMR_SMALL.add_with_draws)

RETURNS = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, -1e30, 1e30, 3.4028235e38,
           -3.4028235e38, 1e-30, 1e-45, 0.1, 0.5, 1.0, 2.0, 5.0, 100.0, 1e4]
returns = st.one_of(st.sampled_from(RETURNS), st.floats(width=32))
batch_sizes = st.sampled_from([1, 4, 8])


@st.composite
def streams(draw, max_batches=14, ret=returns):
    """A stream of (returns of one batch) lists; ids are given in order of arrival."""
    n = draw(st.integers(1, max_batches))
    return [draw(st.lists(ret, min_size=k, max_size=k)) for k in
            [draw(batch_sizes) for _ in range(n)]]


def items(ids, rets):
    ids = np.asarray(ids, np.int32)
    return {"id": ids, "payload": (2.0 * ids + 0.5).astype(np.float32),
            "mc_return": np.asarray(rets, np.float32)}


def _check_buffer(buf, state, added_ids, added_rets):
    """Pointers, capacity, uniqueness, provenance and item integrity."""
    head, size = int(state.head), int(state.size)
    total = len(added_ids)
    assert 0 <= head < CAP and 0 <= size <= CAP
    assert size == min(total, CAP)
    if total < CAP:
        assert head == 0  # documented: while not full, head is 0 and slots [0, size) are used
    got = buf.contents(state)
    ids = [int(i) for i in got["id"]]
    assert len(ids) == size == len(set(ids)), f"duplicates: {ids}"
    assert set(ids) <= set(added_ids), f"unknown ids: {set(ids) - set(added_ids)}"
    # each stored item is intact: payload and return are those it was added with
    np.testing.assert_array_equal(got["payload"], (2.0 * got["id"] + 0.5).astype(np.float32))
    ret_of = dict(zip(added_ids, np.asarray(added_rets, np.float32)))
    np.testing.assert_array_equal(got["mc_return"], [ret_of[i] for i in ids])  # NaN == NaN
    return ids


def _check_keeps_newest(buffer, add, stream, seed):
    """Feed `stream` to `buffer`: after every batch it must hold exactly the
    newest min(total, CAP) items, oldest first, as a FIFO does, and have
    forgotten exactly the oldest ones. Returns the final state."""
    state = buffer.init(EXAMPLE)
    added, rets = [], []
    for b, batch_rets in enumerate(stream):
        ids = list(range(len(added), len(added) + len(batch_rets)))
        state = add(state, items(ids, batch_rets), raw_key(seed + b))
        added += ids
        rets += batch_rets
        stored = _check_buffer(buffer, state, added, rets)
        assert stored == added[-CAP:], stored
        forgotten = sorted(set(added) - set(stored))
        assert forgotten == added[:len(added) - len(stored)]
    return state


def check_fifo(stream, seed):
    _check_keeps_newest(FIFO, FIFO_ADD, stream, seed)


test_fifo_stream, test_fifo_stream_stress = properties(stream=streams(), seed=seeds)(check_fifo)


def check_rmr(stream, seed):
    state = RMR.init(EXAMPLE)
    added, rets, fallbacks = [], [], 0
    for b, batch_rets in enumerate(stream):
        ids = list(range(len(added), len(added) + len(batch_rets)))
        before = set(RMR.contents(state)["id"].tolist())
        state = RMR_ADD(state, items(ids, batch_rets), raw_key(seed + b))
        added += ids
        rets += batch_rets
        stored = _check_buffer(RMR, state, added, rets)
        now = set(stored)
        # forgotten = added - stored, counted; nothing forgotten comes back
        forgotten_now = (before | set(ids)) - now
        assert now <= before | set(ids)
        assert len(forgotten_now) == max(0, len(before) + len(ids) - CAP)
        assert int(state.n_forgotten) == len(added) - len(stored)
        assert 0 <= int(state.n_forced) <= int(state.n_forgotten)
        fallbacks_now = int(state.n_fallbacks)
        assert fallbacks <= fallbacks_now <= fallbacks + 1
        fallbacks = fallbacks_now
        # memories with f = 0 (return +inf or huge) leave only through the fallback
        if int(state.n_forced) == 0:
            keep = {i for i, r in zip(added, np.asarray(rets, np.float32)) if r >= 200.0}
            assert keep <= now, f"f = 0 memories forgotten without a fallback: {keep - now}"


test_rmr_stream, test_rmr_stream_stress = properties(stream=streams(), seed=seeds)(check_rmr)

# returns whose forget probability is 1: <= 0, -inf, NaN (documented: NaN -> f = 1)
forgettable = st.sampled_from([math.nan, -math.inf, 0.0, -0.0, -1.0, -1e30, -3.4028235e38])


def check_rmr_forgettable_is_fifo(stream, seed):
    """With f = 1 for every memory (returns <= 0, -inf, NaN), RMR is FIFO exactly."""
    state = _check_keeps_newest(RMR, RMR_ADD, stream, seed)
    assert int(state.n_fallbacks) == 0 and int(state.n_forced) == 0


test_rmr_nan_and_nonpositive_is_fifo, test_rmr_nan_and_nonpositive_is_fifo_stress = properties(
    stream=streams(ret=forgettable), seed=seeds)(check_rmr_forgettable_is_fifo)


def check_rmr_nan_f_is_one(stream, seed):
    """alpha = 0: f = exp(-0 * ret) is 1, or NaN for +-inf returns (documented: f = 1)."""
    state = _check_keeps_newest(RMR0, RMR0_ADD, stream, seed)
    assert int(state.n_fallbacks) == 0


test_rmr_nan_forget_probability, test_rmr_nan_forget_probability_stress = properties(
    stream=streams(), seed=seeds)(check_rmr_nan_f_is_one)


def _forget_prob(ret, alpha=1.0):
    with np.errstate(all="ignore"):
        f = np.exp(-alpha * np.float32(ret))
    if np.isnan(f):
        return 1.0
    # XLA:CPU flushes subnormal results to zero: exp(-100) is 0 there, not 3.7e-44
    return 0.0 if f < np.finfo(np.float32).tiny else float(np.clip(f, 0.0, 1.0))


def _sequential_rmr(queue, ids, rets, draws):
    """The paper's one-at-a-time queue (oldest first) with the documented bounded fallback."""
    flat = iter(np.asarray(draws, np.float32).ravel().tolist())
    forced = 0
    for item in zip(ids, rets):
        if len(queue) == CAP:
            while True:
                old = queue.pop(0)
                u = next(flat, None)
                if u is None:
                    forced += 1
                    break
                if u < _forget_prob(old[1]):
                    break
                queue.append(old)
        queue.append(item)
    return forced


uniform = st.one_of(st.sampled_from([0.0, 0.3, 0.5, 0.9, 0.99999994]),
                    f32(0.0, 0.99999994))


@st.composite
def streams_with_draws(draw):
    stream = draw(streams(max_batches=12))
    return [(rets, draw(st.lists(uniform, min_size=PASSES * W, max_size=PASSES * W)))
            for rets in stream]


def check_rmr_equals_sequential(stream):
    """Given the same draws, the vectorised RMR equals the sequential algorithm for any
    returns (NaN, +-inf, huge, subnormal), including its fallback counters."""
    state = RMR_SMALL.init(EXAMPLE)
    queue, added, rets, forced_total = [], [], [], 0
    for batch_rets, draws in stream:
        ids = list(range(len(added), len(added) + len(batch_rets)))
        draws = np.asarray(draws, np.float32).reshape(PASSES, W)
        state = RMR_DRAWS_ADD(state, items(ids, batch_rets), draws)
        forced_total += _sequential_rmr(queue, ids, np.asarray(batch_rets, np.float32), draws)
        added += ids
        rets += batch_rets
        stored = _check_buffer(RMR_SMALL, state, added, rets)
        assert stored == [i for i, _ in queue]
        assert int(state.n_forced) == forced_total


test_rmr_equals_sequential, test_rmr_equals_sequential_stress = properties(
    stream=streams_with_draws())(check_rmr_equals_sequential)


def test_compiled_once():
    """The property tests above did not recompile per example (one shape each)."""
    assert STEP._cache_size() <= 2  # Action and flat-array actions
    assert EPISODES._cache_size() <= 1
    assert RMR_DRAWS_ADD._cache_size() <= 3 and FIFO_ADD._cache_size() <= 3
