"""HFOEnv: reset distribution, referee endings with auto-reset, time limits, rewards,
determinism, invalid actions, and compilation behaviour.

Expectations are hand-computed from HFO_DOMAIN.md ("Episodes", "One cycle" step 4,
"Rewards") and the departures `hfojax.env.environment` states in its docstring (no extra
cycles after an ending or a reset: the untouched limit ends an episode after
`untouched_time` + 1 steps, `frames_per_trial` after `frames_per_trial` + 1).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import actions, physics, referee
from hfojax.env.actions import DASH, KICK, NOOP, TACKLE, TURN, Action
from hfojax.env.environment import AGENT_OFFSETS, HFOEnv
from hfojax.env.params import REWARD_HAND_CRAFTED, make_params

ENV = HFOEnv()
P = make_params(noise=False)
P_NOISE = ENV.default_params  # HFO's defaults (make_params()): noise on, library on, binary reward 5
MAX_D = math.hypot(52.5, 68.0)
U = 2.0 / MAX_D  # one metre in the hand-crafted reward's feature units

# One compiled step and reset for the whole module: every EnvParams below has the
# same pytree structure and leaf types, so these compile once.
STEP = jax.jit(ENV.step)
RESET = jax.jit(ENV.reset)
N_RESET = 4096


def act(kind, power=0.0, direction=0.0):
    return Action(kind=jnp.int32(kind), power=jnp.float32(power), direction=jnp.float32(direction))


NOOP_A = act(NOOP)


def start(player_pos, body, ball_pos, params=P, player_vel=(0.0, 0.0), ball_vel=(0.0, 0.0),
          time=0):
    """A fresh-episode state (from reset) with a hand-placed world."""
    _, s = RESET(jax.random.PRNGKey(123), params)
    w = physics.make_world(player_pos, body, ball_pos, params, player_vel=player_vel,
                           ball_vel=ball_vel)
    return s.replace(world=w, time=jnp.int32(time))


def step(state, action, params=P, key=0):
    return STEP(jax.random.PRNGKey(key), state, action, params)


@pytest.fixture(scope="module")
def reset_batch():
    keys = jax.random.split(jax.random.PRNGKey(2024), N_RESET)
    obs, state = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))(keys, P_NOISE)
    return keys, obs, state


# --- reset ----------------------------------------------------------------

def test_reset_distribution(reset_batch):
    _, obs, s = reset_batch
    w = jax.tree.map(np.asarray, s.world)
    bx, by = w.ball_pos[:, 0], w.ball_pos[:, 1]
    ax, ay = w.player_pos[:, 0], w.player_pos[:, 1]
    assert np.all((bx >= 0.0) & (bx <= 10.5)) and np.all(np.abs(by) <= 27.2 + 1e-4)
    assert np.all((ax >= -0.1 - 1e-6) & (ax <= 52.5)) and np.all(np.abs(ay) <= 27.2 + 1e-4)
    # the ranges are covered, not just respected
    assert bx.min() < 0.5 and bx.max() > 10.0 and by.min() < -26.0 and by.max() > 26.0
    assert ay.min() == pytest.approx(-27.2, abs=1e-4) and ay.max() == pytest.approx(27.2, abs=1e-4)
    assert ax.min() == pytest.approx(-0.1, abs=1e-5)  # the clamp is reached
    np.testing.assert_array_equal(w.player_vel, 0.0)
    np.testing.assert_array_equal(w.ball_vel, 0.0)
    np.testing.assert_array_equal(w.stamina, 8000.0)
    np.testing.assert_array_equal(w.effort, 1.0)
    np.testing.assert_array_equal(w.recovery, 1.0)
    np.testing.assert_array_equal(w.frozen, 0)
    assert np.all(np.abs(w.body) <= 180.0) and np.std(w.body) > 90.0
    np.testing.assert_array_equal(np.asarray(s.time), 0)
    np.testing.assert_array_equal(np.asarray(s.untouched), 0)
    assert not np.any(np.asarray(s.last_sent))
    o = np.asarray(obs)
    assert o.shape == (N_RESET, 59) and np.all(np.abs(o) <= 1.0)
    np.testing.assert_array_equal(o[:, 58], -1.0)  # first observation: no command sent
    np.testing.assert_array_equal(o[:, 7], 1.0)  # full stamina


def test_reset_agent_offsets(reset_batch):
    """Unclamped agents sit at ball + 10.5 (u + o), u in [0, 1)^2, o one of HFO's ten offsets."""
    _, _, s = reset_batch
    w = jax.tree.map(np.asarray, s.world)
    rel = (w.player_pos - w.ball_pos) / 10.5
    inside = (w.player_pos[:, 0] > -0.1 + 1e-3) & (w.player_pos[:, 0] < 52.5 - 1e-3) & (
        np.abs(w.player_pos[:, 1]) < 27.2 - 1e-3)
    assert inside.sum() > N_RESET // 4
    off = np.floor(rel[inside] + 1e-6)
    allowed = {tuple(o) for o in AGENT_OFFSETS}
    found = {tuple(int(v) for v in o) for o in off}
    assert found <= allowed
    assert len(found) >= 8  # most offsets occur


# --- goal and auto-reset ----------------------------------------------------

@pytest.mark.parametrize("scale", [5.0, 1.0])
def test_goal_terminates_and_auto_resets(scale):
    params = make_params(reward_scale=scale)  # noise on: the ball's noise is <= 0.05 m
    _, s = RESET(jax.random.PRNGKey(7), params)
    s = s.replace(time=jnp.int32(12), untouched=jnp.int32(12), world=s.world.replace(
        ball_pos=jnp.asarray([52.4, 0.0], jnp.float32),
        ball_vel=jnp.asarray([1.0, 0.0], jnp.float32)))
    body = float(s.world.body)
    obs, ns, reward, term, trunc, info = step(s, NOOP_A, params, key=3)
    assert bool(term) and not bool(trunc)
    assert int(info["outcome"]) == referee.GOAL
    assert float(reward) == scale
    assert float(info["episode_return"]) == scale
    assert int(info["episode_length"]) == 13
    final = np.asarray(info["final_observation"])
    assert not np.allclose(final, np.asarray(obs))
    # the final observation is of the goal state: ball past the line, moving +x
    assert final[56] == pytest.approx(0.0, abs=0.1) and final[57] == pytest.approx(1.0, abs=0.01)
    # the new episode
    assert int(ns.time) == 0 and int(ns.untouched) == 0
    assert float(ns.episode_return) == 0.0
    assert float(ns.world.body) == pytest.approx(body, abs=1e-5)  # carried over
    b = math.radians(body)
    np.testing.assert_allclose(np.asarray(obs[5:7]), [math.sin(b), math.cos(b)], atol=1e-5)
    assert float(obs[58]) == -1.0
    np.testing.assert_array_equal(np.asarray(ns.world.ball_vel), 0.0)
    np.testing.assert_array_equal(np.asarray(ns.world.player_vel), 0.0)
    assert 0.0 <= float(ns.world.ball_pos[0]) <= 10.5
    assert float(ns.world.stamina) == 8000.0
    assert not bool(ns.touched) and not bool(ns.kick_rewarded) and not bool(ns.last_sent)


def test_goal_binary_reward_zero_otherwise():
    s = start((20.0, 0.0), 0.0, (30.0, 5.0))
    _, _, reward, term, trunc, info = step(s, act(DASH, 100.0, 0.0))
    assert float(reward) == 0.0 and not bool(term) and not bool(trunc)
    assert int(info["outcome"]) == referee.IN_GAME


def test_resting_ball_just_past_the_line_then_crossing_is_a_goal():
    # 52.55 is outside the HFO area, but a ball crossing 52.585 on the next step scores
    s = start((30.0, 0.0), 0.0, (52.55, 1.0), ball_vel=(0.1, 0.0))
    _, _, reward, term, _, info = step(s, NOOP_A)
    assert int(info["outcome"]) == referee.GOAL and bool(term) and float(reward) == 5.0


def test_ball_crossing_beside_the_post_is_not_a_goal():
    s = start((30.0, 0.0), 0.0, (52.0, 10.0), ball_vel=(1.0, 0.0))
    _, s1, reward, term, _, info = step(s, NOOP_A)
    assert int(info["outcome"]) == referee.IN_GAME and not bool(term) and float(reward) == 0.0
    _, _, _, term, _, info = step(s1, NOOP_A)
    assert int(info["outcome"]) == referee.OUT_OF_BOUNDS and bool(term)


# --- out of bounds: one step late -------------------------------------------

@pytest.mark.parametrize("ball,vel", [((20.0, 33.5), (0.0, 1.0)),   # over the touchline y = 34
                                      ((20.0, -33.5), (0.0, -1.0)),  # y = -34
                                      ((0.5, 5.0), (-1.0, 0.0))])    # back over x = 0
def test_out_of_bounds_fires_one_step_late(ball, vel):
    s = start((10.0, 0.0), 0.0, ball, ball_vel=vel)
    _, s1, r1, term1, trunc1, info1 = step(s, NOOP_A)
    # the ball is out after this step, but the referee looks at the previous position
    assert not referee.in_hfo_area(s1.world.ball_pos, P)
    assert int(info1["outcome"]) == referee.IN_GAME and not bool(term1) and not bool(trunc1)
    obs2, s2, r2, term2, trunc2, info2 = step(s1, NOOP_A)
    assert int(info2["outcome"]) == referee.OUT_OF_BOUNDS
    assert bool(term2) and not bool(trunc2) and float(r2) == 0.0
    assert int(s2.time) == 0  # auto-reset


def test_ball_resting_at_52_55_is_out_on_the_next_step():
    s = start((30.0, 0.0), 0.0, (52.55, 0.0))
    _, _, reward, term, trunc, info = step(s, NOOP_A)
    assert int(info["outcome"]) == referee.OUT_OF_BOUNDS
    assert bool(term) and not bool(trunc) and float(reward) == 0.0


def test_ball_on_the_boundary_is_in():
    # bounds inclusive: x = 52.5, |y| = 34 and x = 0 are in the HFO area
    for ball in [(52.5, 0.0), (20.0, 34.0), (0.0, -34.0)]:
        s = start((30.0, 10.0), 0.0, ball)
        _, _, _, term, trunc, info = step(s, NOOP_A)
        assert int(info["outcome"]) == referee.IN_GAME, ball


# --- time limits --------------------------------------------------------------

def test_untouched_time_out_at_step_101():
    s = start((10.0, 0.0), 0.0, (30.0, 10.0))
    for k in range(1, 101):
        _, s, reward, term, trunc, info = step(s, NOOP_A, key=k)
        assert not bool(term) and not bool(trunc), k
        assert int(s.untouched) == k and int(s.time) == k
    _, s, reward, term, trunc, info = step(s, NOOP_A, key=101)
    assert bool(trunc) and not bool(term)
    assert int(info["outcome"]) == referee.OUT_OF_TIME
    assert int(info["episode_length"]) == 101 and float(reward) == 0.0
    assert int(s.time) == 0


def test_frames_per_trial_time_out_while_near_the_ball():
    params = make_params(noise=False, frames_per_trial=20)
    # the ball 0.5 m ahead: within 1.085 (the untouched counter stays 0), no collision
    s = start((10.0, 0.0), 0.0, (10.5, 0.0), params=params)
    for k in range(1, 21):
        _, s, _, term, trunc, info = step(s, NOOP_A, params, key=k)
        assert not bool(term) and not bool(trunc), k
        assert int(s.untouched) == 0
    _, s, reward, term, trunc, info = step(s, NOOP_A, params, key=21)
    assert bool(trunc) and not bool(term)
    assert int(info["outcome"]) == referee.OUT_OF_TIME
    assert int(info["episode_length"]) == 21


# --- compilation, determinism --------------------------------------------------

def test_vmapped_step_compiles_once(reset_batch):
    keys, _, state = reset_batch
    n = 64
    state = jax.tree.map(lambda x: x[:n], state)
    traces = [0]

    def counted(key, s, a, params):
        traces[0] += 1
        return ENV.step(key, s, a, params)

    vstep = jax.jit(jax.vmap(counted, in_axes=(0, 0, 0, None)))
    rng = np.random.default_rng(0)
    for i in range(3):
        a = Action(kind=jnp.asarray(rng.integers(0, 3, n), jnp.int32),
                   power=jnp.asarray(rng.uniform(0, 100, n), jnp.float32),
                   direction=jnp.asarray(rng.uniform(-180, 180, n), jnp.float32))
        ks = jax.random.split(jax.random.PRNGKey(100 + i), n)
        obs, state, reward, term, trunc, info = vstep(ks, state, a, P_NOISE)
        assert obs.shape == (n, 59) and reward.shape == (n,)
    assert traces[0] == 1


def test_vmapped_step_is_each_episode_step():
    """A vmapped step (episodes on the last axis inside, hfojax.env.environment._step_batched) gives each
    episode what its own step gives: every output, info and final state included, and with
    typed keys, flat actions, an unbatched key or batched parameters."""
    n = 64
    keys = jax.random.split(jax.random.PRNGKey(11), n)
    _, state = jax.vmap(ENV.reset, in_axes=(0, None))(keys, P_NOISE)
    state = state.replace(world=state.world.replace(  # the ball near the player: kicks happen
        ball_pos=state.world.player_pos + jnp.asarray([0.5, 0.2]), frozen=jnp.arange(n) % 3))
    flats = jax.vmap(lambda k: actions.sample_flat(k, 3))(jax.random.split(keys[0], n))

    def one(k, s, a, p):
        return STEP(k, s, a, p)

    def compare(batched, singles):
        for i, single in enumerate(singles):
            jax.tree.map(lambda b, x: np.testing.assert_allclose(
                np.asarray(b[i]), np.asarray(x), rtol=1e-6, atol=1e-6), batched, single)

    ks = jax.random.split(jax.random.PRNGKey(12), n)
    pick = lambda t, i: jax.tree.map(lambda x: x[i], t)  # noqa: E731
    compare(jax.jit(jax.vmap(ENV.step, in_axes=(0, 0, 0, None)))(ks, state, flats, P_NOISE),
            [one(ks[i], pick(state, i), flats[i], P_NOISE) for i in range(n)])
    typed = jax.random.wrap_key_data(ks)
    compare(jax.jit(jax.vmap(ENV.step, in_axes=(0, 0, 0, None)))(typed, state, flats, P_NOISE),
            [one(typed[i], pick(state, i), flats[i], P_NOISE) for i in range(n)])
    compare(jax.jit(jax.vmap(ENV.step, in_axes=(None, 0, 0, None)))(ks[0], state, flats, P_NOISE),
            [one(ks[0], pick(state, i), flats[i], P_NOISE) for i in range(n)])
    params = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * n), P_NOISE)
    params = params.replace(noise=jnp.arange(n) % 2 == 0)
    compare(jax.jit(jax.vmap(ENV.step))(ks, state, flats, params),
            [one(ks[i], pick(state, i), flats[i], pick(params, i)) for i in range(n)])


@jax.jit
@jax.vmap
def _sample_actions(k):
    flat = actions.sample_flat(k, 3)
    return flat, actions.from_flat(flat, 3)


def trajectory(key, params=P_NOISE, n=30):
    k_reset, k_act, k_steps = jax.random.split(key, 3)
    obs, s = RESET(k_reset, params)
    flats, acts = _sample_actions(jax.random.split(k_act, n))
    lo, hi = actions.bounds(3)
    assert np.all(np.asarray(flats) >= lo) and np.all(np.asarray(flats) <= hi)
    out = [np.asarray(obs)]
    for i, k in enumerate(jax.random.split(k_steps, n)):
        a = jax.tree.map(lambda x: x[i], acts)
        obs, s, r, term, trunc, _ = STEP(k, s, a, params)
        out.append(np.concatenate([np.asarray(obs), [float(r), float(term), float(trunc)]]))
    return out, s


def test_same_key_same_trajectory_different_key_different():
    t1, s1 = trajectory(jax.random.PRNGKey(5))
    t2, s2 = trajectory(jax.random.PRNGKey(5))
    t3, _ = trajectory(jax.random.PRNGKey(6))
    for a, b in zip(t1, t2):
        np.testing.assert_array_equal(a, b)
    jax.tree.map(np.testing.assert_array_equal, s1, s2)
    assert not np.allclose(t1[-1][:59], t3[-1][:59])


def test_noise_depends_on_the_step_key_only_when_on():
    s = start((10.0, 0.0), 0.0, (30.0, 10.0), player_vel=(0.5, 0.0))
    a = act(DASH, 100.0, 0.0)
    p_on = [step(s, a, P_NOISE, key=k)[1].world.player_pos for k in (1, 2)]
    p_off = [step(s, a, P, key=k)[1].world.player_pos for k in (1, 2)]
    assert not np.allclose(np.asarray(p_on[0]), np.asarray(p_on[1]))
    np.testing.assert_array_equal(np.asarray(p_off[0]), np.asarray(p_off[1]))
    # no noise: vel 0.5 + 0.6 capped to 1.05
    np.testing.assert_allclose(np.asarray(p_off[0]), [11.05, 0.0], atol=1e-5)


# --- invalid actions -----------------------------------------------------------

@pytest.mark.parametrize("bad", [act(DASH, float("nan"), 0.0), act(KICK, 50.0, float("inf")),
                                 act(TURN, 0.0, float("nan")), act(7, 50.0, 0.0)])
def test_invalid_action_is_a_noop_for_the_player(bad):
    s = start((10.0, 0.0), 30.0, (10.6, 0.3), P_NOISE, player_vel=(0.3, 0.1),
              ball_vel=(0.5, -0.2))
    s = s.replace(last_sent=jnp.bool_(True))
    obs_b, s_b, r_b, term_b, trunc_b, info_b = step(s, bad, P_NOISE, key=9)
    obs_n, s_n, r_n, term_n, trunc_n, info_n = step(s, NOOP_A, P_NOISE, key=9)
    jax.tree.map(np.testing.assert_array_equal, s_b, s_n)
    np.testing.assert_array_equal(np.asarray(obs_b), np.asarray(obs_n))
    assert np.all(np.isfinite(np.asarray(obs_b)))
    assert float(obs_b[58]) == -1.0
    assert int(info_b["invalid_action"]) == 1 and int(info_n["invalid_action"]) == 0
    # positions evolved as for NOOP: the player drifted with its velocity
    assert not np.allclose(np.asarray(s_b.world.player_pos), [10.0, 0.0])


def test_invalid_flat_scores_are_a_noop():
    flat = jnp.asarray([float("nan"), 0.5, 0.2, 100.0, 0.0, 30.0, 100.0, 0.0], jnp.float32)
    s = start((10.0, 0.0), 0.0, (10.7, 0.0))
    obs, s1, _, _, _, info = step(s, actions.from_flat(flat, 3))
    assert int(info["invalid_action"]) == 1 and float(obs[58]) == -1.0
    np.testing.assert_array_equal(np.asarray(s1.world.ball_pos), np.asarray(s.world.ball_pos))
    np.testing.assert_array_equal(np.asarray(s1.world.player_pos), np.asarray(s.world.player_pos))


def test_last_action_feature_after_sent_and_unsent_commands():
    s = start((10.0, 0.0), 0.0, (11.05, 0.0))
    obs, _, _, _, _, info = step(s, act(TURN, 0.0, 10.0))
    assert float(obs[58]) == 1.0 and int(info["invalid_action"]) == 0
    # a KICK with the ball at 1.05 m: not kickable by the library, not sent, no effect
    obs, s1, _, _, _, info = step(s, act(KICK, 100.0, 0.0))
    assert float(obs[58]) == -1.0 and int(info["invalid_action"]) == 0
    assert not bool(info["kicked"])
    np.testing.assert_allclose(np.asarray(s1.world.ball_pos), [11.05, 0.0], atol=1e-6)


# --- event features through the environment -------------------------------------

def test_ball_collision_event_feature_9():
    # 0.3 m apart (< 0.385): the cycle pushes them apart and flags the collision
    s = start((10.0, 0.0), 0.0, (10.3, 0.0))
    obs, s1, *_ = step(s, NOOP_A)
    assert float(obs[9]) == 1.0 and float(obs[11]) == -1.0 and float(obs[10]) == -1.0
    d = float(jnp.linalg.norm(s1.world.ball_pos - s1.world.player_pos))
    assert d == pytest.approx(0.385, abs=1e-4)
    np.testing.assert_allclose(float(s1.world.ball_pos[0] + s1.world.player_pos[0]) / 2, 10.15,
                               atol=1e-5)
    obs, *_ = step(s1, NOOP_A)
    assert float(obs[9]) == -1.0  # an event, cleared the next cycle


def test_post_collision_event_feature_11():
    # the player runs into the bottom post circle (52.44, 7.07), reach 0.06 + 0.3
    s = start((51.9, 7.07), 0.0, (30.0, 0.0), player_vel=(1.0, 0.0))
    obs, s1, _, term, _, info = step(s, NOOP_A)
    assert float(obs[11]) == 1.0 and float(obs[9]) == -1.0
    assert not bool(term) and int(info["outcome"]) == referee.IN_GAME
    assert float(s1.world.player_vel[0]) < 0.0  # reflected
    obs, *_ = step(s1, NOOP_A)
    assert float(obs[11]) == -1.0


def test_ball_only_post_hit_sets_no_feature_11():
    # the server's sense-body flag is the player's own collision: a ball that runs into
    # the bottom post circle (52.44, 7.07), reach 0.06 + 0.085, sets nothing
    s = start((30.0, 0.0), 0.0, (52.0, 7.07), ball_vel=(1.0, 0.0))
    obs, s1, _, term, _, info = step(s, NOOP_A)
    assert float(s1.world.ball_vel[0]) < 0.0  # reflected
    assert float(obs[11]) == -1.0 and float(obs[9]) == -1.0
    assert not bool(term) and int(info["outcome"]) == referee.IN_GAME


def test_tackle_freeze_features_and_blocked_commands():
    # the ball behind the player: the tackle fails, the freeze happens anyway
    s = start((10.0, 0.0), 0.0, (9.0, 0.0))
    obs, s, *_ = step(s, act(TACKLE, 0.0, 0.0))
    assert float(obs[8]) == 1.0 and float(obs[58]) == 1.0  # the tackle was sent
    for k in range(2, 11):
        obs, s, *_ = step(s, act(DASH, 100.0, 0.0), key=k)
        # frozen for the 9 observations after the tackle; nothing is sent meanwhile
        assert float(obs[8]) == (1.0 if k <= 9 else -1.0), k
        assert float(obs[58]) == -1.0, k
        np.testing.assert_allclose(np.asarray(s.world.player_pos), [10.0, 0.0], atol=1e-6)
    obs, s, *_ = step(s, act(DASH, 100.0, 0.0), key=11)
    assert float(obs[58]) == 1.0 and float(obs[8]) == -1.0
    np.testing.assert_allclose(np.asarray(s.world.player_pos), [10.6, 0.0], atol=1e-5)


# --- rewards -------------------------------------------------------------------

P_HC = make_params(noise=False, reward_kind=REWARD_HAND_CRAFTED)


def test_hand_crafted_reward_sequence():
    # player at (10, 0) facing the ball at (11.5, 0), 1.5 m away: not kickable
    s = start((10.0, 0.0), 0.0, (11.5, 0.0), P_HC)
    # 1: DASH 100: the player moves 0.6 -> 0.9 m from the ball: kickable (<= 1.03).
    # First step: no distance delta, only I_kick = 1
    _, s, r, *_ = step(s, act(DASH, 100.0, 0.0), P_HC)
    assert float(r) == pytest.approx(1.0, abs=1e-6)
    assert bool(s.kick_rewarded) and bool(s.touched)
    # 2: DASH -100 (back): vel 0.24 - 0.6 = -0.36 -> x 10.24, 1.26 m: not kickable
    _, s, r, *_ = step(s, act(DASH, -100.0, 0.0), P_HC)
    np.testing.assert_allclose(np.asarray(s.world.player_pos), [10.24, 0.0], atol=1e-5)
    assert float(r) == pytest.approx(U * (0.9 - 1.26), abs=1e-5)
    # 3: DASH 100: vel -0.144 + 0.6 = 0.456 -> x 10.696, 0.804 m: kickable again, no bonus
    _, s, r, *_ = step(s, act(DASH, 100.0, 0.0), P_HC)
    np.testing.assert_allclose(np.asarray(s.world.player_pos), [10.696, 0.0], atol=1e-5)
    assert float(r) == pytest.approx(U * (1.26 - 0.804), abs=1e-5)
    # 4: KICK 100 straight: dist_ball = 0.804 - 0.385 = 0.419,
    # eff = 100 * 0.027 * (1 - 0.25 * 0.419 / 0.7) -> ball x 11.5 + eff; player 10.696 + 0.1824
    eff = 2.7 * (1.0 - 0.25 * 0.419 / 0.7)
    ball_x, player_x = 11.5 + eff, 10.696 + 0.456 * 0.4
    _, s, r, *_ = step(s, act(KICK, 100.0, 0.0), P_HC)
    np.testing.assert_allclose(float(s.world.ball_pos[0]), ball_x, atol=1e-4)
    d_ab = ball_x - player_x
    expected = U * ((0.804 - d_ab) + 3.0 * ((52.5 - 11.5) - (52.5 - ball_x)))
    assert float(r) == pytest.approx(expected, abs=1e-4)
    assert float(r) > 0.1
    total = 1.0 + U * (0.9 - 1.26) + U * (1.26 - 0.804) + expected
    assert float(s.episode_return) == pytest.approx(total, abs=1e-4)


def test_hand_crafted_first_step_has_no_delta():
    s = start((10.0, 0.0), 0.0, (20.0, 0.0), P_HC)
    _, s1, r, *_ = step(s, act(DASH, 100.0, 0.0), P_HC)
    assert float(r) == 0.0  # moved 0.6 m towards the ball, but it is the first step
    _, _, r, *_ = step(s1, act(DASH, 100.0, 0.0), P_HC)
    # second dash: vel 0.24 + 0.6 = 0.84 -> 0.84 m closer
    assert float(r) == pytest.approx(U * 0.84, abs=1e-5)


def test_hand_crafted_ball_goal_term_needs_a_touch():
    # the ball rolls towards the goal, the player never came near it: only d(a,b) counts
    s = start((10.0, 0.0), 0.0, (30.0, 0.0), P_HC, ball_vel=(1.0, 0.0), time=5)
    _, s1, r, *_ = step(s, NOOP_A, P_HC)
    assert not bool(s1.touched)
    assert float(r) == pytest.approx(U * (20.0 - 21.0), abs=1e-5)


@pytest.mark.parametrize("scale", [5.0, 1.0])
def test_hand_crafted_goal_adds_reward_scale(scale):
    params = make_params(noise=False, reward_kind=REWARD_HAND_CRAFTED, reward_scale=scale)
    s = start((30.0, 0.0), 0.0, (52.4, 0.0), params, ball_vel=(1.0, 0.0), time=10)
    s = s.replace(touched=jnp.bool_(True), kick_rewarded=jnp.bool_(True))
    _, _, r, term, _, info = step(s, NOOP_A, params)
    assert int(info["outcome"]) == referee.GOAL and bool(term)
    # terminal step: no distance deltas; the goal adds reward_scale
    assert float(r) == pytest.approx(scale, abs=1e-6)
