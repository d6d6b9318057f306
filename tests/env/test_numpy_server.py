"""The NumPy benchmark baseline does the same work as hfojax (so the throughput
comparison is honest): same physics on a fixed command sequence, same
features, referee, rewards and library rewrite over whole episodes."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax import HFOEnv, make_params
from hfojax.env import actions, physics, referee, scripted
from hfojax.env.params import REWARD_HAND_CRAFTED

from benchmarks import numpy_server as ns
from tests.policies import two_arg


D, T, K, X = physics.DASH, physics.TURN, physics.KICK, physics.TACKLE
# (kind, power, direction): chase and kick the ball, back-dash, side-dash, a
# kick out of reach, a tackle (and commands during its freeze), a run into the
# ball (collision), turns at speed.
COMMANDS = (
    [(K, 20.0, 0.0)] + [(D, 100.0, 0.0)] * 3 + [(K, 40.0, 30.0), (T, 0.0, 40.0), (D, 100.0, 0.0),
                                                (D, 100.0, 90.0), (D, -60.0, 0.0), (K, 50.0, 0.0)]
    + [(T, 0.0, -25.0), (D, 100.0, 45.0), (D, 100.0, 0.0), (X, 0.0, 20.0), (D, 100.0, 0.0),
       (T, 0.0, 90.0)] + [(D, 100.0, 0.0)] * 8 + [(T, 0.0, -170.0), (D, 100.0, 0.0)] * 3
    + [(D, 100.0, 180.0), (D, 100.0, -135.0), (T, 0.0, 180.0)] + [(D, 100.0, 0.0)] * 17
)
assert len(COMMANDS) >= 50


def to_np_world(w: physics.World) -> "ns.World":
    w = jax.device_get(w)
    f = lambda x: float(np.asarray(x))  # noqa: E731
    return ns.World(player_pos=np.asarray(w.player_pos, float), player_vel=np.asarray(w.player_vel, float),
                    body=f(w.body), stamina=f(w.stamina), effort=f(w.effort), recovery=f(w.recovery),
                    capacity=f(w.capacity), frozen=int(w.frozen), ball_pos=np.asarray(w.ball_pos, float),
                    ball_vel=np.asarray(w.ball_vel, float))


def assert_worlds_close(jw, nw, where="", rtol=0.0):
    jw = jax.device_get(jw)
    for name in ("player_pos", "player_vel", "ball_pos", "ball_vel"):
        np.testing.assert_allclose(np.asarray(getattr(jw, name)), getattr(nw, name), atol=1e-4,
                                   rtol=rtol, err_msg=f"{name} {where}")
    np.testing.assert_allclose(float(jw.body), nw.body, atol=1e-3, err_msg=f"body {where}")
    for name in ("stamina", "effort", "recovery", "capacity"):
        np.testing.assert_allclose(float(getattr(jw, name)), getattr(nw, name), rtol=1e-6,
                                   atol=1e-4, err_msg=f"{name} {where}")
    assert int(jw.frozen) == nw.frozen, where


_cycle = jax.jit(physics.cycle)


def run_both(params, world0, commands, draws, rtol=0.0):
    """Feed the same commands and the same draws to both; compare every cycle."""
    jw, nw = world0, to_np_world(world0)
    seen = {"kicked": 0, "collided_ball": 0, "collided_post": 0, "frozen": 0}
    for t, ((kind, power, direction), u) in enumerate(zip(commands, draws)):
        jcmd = physics.Command(kind=jnp.int32(kind), power=jnp.float32(power),
                               direction=jnp.float32(direction))
        jw, ev = _cycle(jnp.asarray(u, jnp.float32), jw, jcmd, params)
        nw, (acc, kicked, coll_b, coll_p, _) = ns.cycle(np.asarray(u, float), nw,
                                                     ns.Command(kind, power, direction), params)
        assert_worlds_close(jw, nw, where=f"at cycle {t}", rtol=rtol)
        assert (bool(ev.accepted), bool(ev.kicked), bool(ev.collided_ball),
                bool(ev.collided_post)) == (acc, kicked, coll_b, coll_p), f"events at cycle {t}"
        seen["kicked"] += kicked
        seen["collided_ball"] += coll_b
        seen["collided_post"] += coll_p
        seen["frozen"] += nw.frozen > 0
    return seen


def test_physics_matches_hfojax_noise_off():
    params = make_params(noise=False)
    world0 = physics.make_world([10.0, 0.0], 0.0, [10.8, 0.1], params)
    draws = np.full((len(COMMANDS), physics.N_DRAWS), 0.5)  # tackle draw 0.5; no noise
    seen = run_both(params, world0, COMMANDS, draws)
    # the sequence exercises them
    assert seen["kicked"] == 2 and seen["collided_ball"] == 1 and seen["frozen"] == 9, seen


def test_physics_matches_hfojax_noise_on_with_shared_draws():
    params = make_params()  # noise on: the same U(0, 1) draws go to both
    world0 = physics.make_world([10.0, 0.0], 0.0, [10.8, 0.1], params)
    draws = np.random.default_rng(1).random((len(COMMANDS), physics.N_DRAWS))
    run_both(params, world0, COMMANDS, draws)


def test_collisions_with_ball_and_post():
    params = make_params(noise=False)
    # The ball rolls into the upper post; the player runs onto a resting ball.
    world0 = physics.make_world([30.0, 0.0], 0.0, [31.2, 0.0], params,
                                ball_vel=[0.0, 0.0])
    post = physics.make_world([20.0, 20.0], 0.0, [50.44, -7.0], params,
                              ball_vel=[2.0, 0.0])
    # An oblique bounce magnifies float32 rounding (hfojax) at x ~ 50 m: ~1e-4 m.
    seen = run_both(params, post, [(physics.NOOP, 0.0, 0.0)] * 5, np.zeros((5, 8)), rtol=1e-5)
    assert seen["collided_post"] == 1, seen
    seen = run_both(params, world0, [(D, 100.0, 0.0)] * 6, np.zeros((6, 8)))
    assert seen["collided_ball"] >= 1, seen


def to_np_state(s) -> "ns.EnvState":
    s = jax.device_get(s)
    return ns.EnvState(world=to_np_world(s.world), time=int(s.time), untouched=int(s.untouched),
                       last_sent=bool(s.last_sent), collided_ball=bool(s.collided_ball),
                       collided_post=bool(s.collided_post), touched=bool(s.touched),
                       kick_rewarded=bool(s.kick_rewarded), episode_return=float(s.episode_return))


ENV = HFOEnv(3)
_env_step = jax.jit(ENV.step)  # compiled once for both episodes


@pytest.mark.parametrize("agent", ["scripted", "random"])
def test_env_step_matches_hfojax_over_an_episode(agent):
    """Whole episodes (noise off): obs, reward, flags and outcome of every step,
    with the library rewrite and the hand-crafted reward on."""
    params = make_params(noise=False, reward_kind=REWARD_HAND_CRAFTED)
    env = ENV
    step = _env_step
    policy = jax.jit(two_arg(scripted.policy) if agent == "scripted"
                     else lambda k, o: actions.sample_flat(k, 3))
    key = jax.random.PRNGKey(3)
    obs, state = env.reset(key, params)
    nenv = ns.NumpyHFO(params, 3)
    nobs = nenv.set_state(to_np_state(state))
    np.testing.assert_allclose(nobs, np.asarray(obs), atol=1e-5)
    for t in range(params.frames_per_trial + 1):
        key, k_act, k_step = jax.random.split(key, 3)
        flat = policy(k_act, obs)
        obs, state, r, term, trunc, info = step(k_step, state, flat, params)
        nobs, nr, nterm, ntrunc, ninfo = nenv.step(np.asarray(flat, float),
                                                   u=np.zeros(physics.N_DRAWS))
        np.testing.assert_allclose(ninfo["final_observation"], np.asarray(info["final_observation"]),
                                   atol=1e-4, err_msg=f"step {t}")
        assert (bool(term), bool(trunc), int(info["outcome"])) == (nterm, ntrunc, ninfo["outcome"])
        np.testing.assert_allclose(nr, float(r), atol=1e-4)
        assert ninfo["invalid_action"] == int(info["invalid_action"])
        if nterm or ntrunc:
            break
    expected = referee.GOAL if agent == "scripted" else referee.OUT_OF_TIME
    assert ninfo["outcome"] == expected and ninfo["episode_length"] == t + 1


def test_random_loop_runs_and_resets():
    counts = ns.run_random(make_params(), 600, seed=0)
    assert counts["steps"] == 600 and counts["episodes"] >= 1
