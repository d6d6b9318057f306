"""hfojax/Soccer-v0, hfojax/SoccerEmptyGoal-v0 and hfojax/SoccerScoreGoal-v0 through Gymnasium
(the `gymnasium` extra): Gymnasium's checker, gym-soccer's spaces, the vector env's goal rate
against the JAX env's, and clear errors for bad actions (gym-soccer's flat actions, status
and rewards: tests/env/test_gym_soccer.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from hfojax import HFOEnv, make_params  # noqa: E402
from hfojax.env import scripted  # noqa: E402
from hfojax.env.referee import GOAL  # noqa: E402
from hfojax.env.wrappers.gymnasium import SoccerEnv, to_action  # noqa: E402

IDS = ("hfojax/Soccer-v0", "hfojax/SoccerEmptyGoal-v0", "hfojax/SoccerScoreGoal-v0")
N_ENVS, N_STEPS = 256, 400


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker_passes(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped)
    space = env.action_space
    assert isinstance(space, gymnasium.spaces.Tuple) and space[0].n == 3
    np.testing.assert_array_equal(space[1].low, [0, -180])
    np.testing.assert_array_equal(space[1].high, [100, 180])
    np.testing.assert_array_equal(space[2].low, [-180])
    np.testing.assert_array_equal(space[3].high, [100, 180])
    assert env.observation_space.shape == (59,)


def _flat_to_soccer(flat: np.ndarray):
    """A flat hfojax action [N, 8] (scores, then dash power and direction, turn
    direction, kick power and direction) as gym-soccer's tuple."""
    return (np.argmax(flat[:, :3], axis=1), flat[:, 3:5], flat[:, 5:6], flat[:, 6:8])


def _jax_goal_rate(policy_flat, key):
    """Goals per ended episode of the JAX env over the same steps, noise on."""
    env, params = HFOEnv(3), make_params(reward_scale=1.0)
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    @jax.jit
    def run(key):
        obs, state = reset(jax.random.split(key, N_ENVS), params)

        def body(carry, key):
            obs, state = carry
            k_act, k_step = jax.random.split(key)
            flat = jax.vmap(policy_flat)(jax.random.split(k_act, N_ENVS), obs)
            obs, state, _, term, trunc, info = step(jax.random.split(k_step, N_ENVS), state,
                                                    flat, params)
            return (obs, state), (term | trunc, info["outcome"] == GOAL)

        return jax.lax.scan(body, (obs, state), jax.random.split(key, N_STEPS))[1]

    done, goal = (np.asarray(x) for x in run(key))
    return goal.sum(), done.sum()


def _vector_goal_rate(policy_flat, seed):
    envs = gymnasium.make_vec("hfojax/Soccer-v0", num_envs=N_ENVS)
    obs, _ = envs.reset(seed=seed)
    policy = jax.jit(jax.vmap(policy_flat))
    key = jax.random.PRNGKey(seed)
    goals = episodes = 0
    for _ in range(N_STEPS):
        key, k = jax.random.split(key)
        flat = np.asarray(policy(jax.random.split(k, N_ENVS), jnp.asarray(obs)))
        obs, reward, term, trunc, info = envs.step(_flat_to_soccer(flat))
        done = term | trunc
        np.testing.assert_array_equal(reward, (info["outcome"] == GOAL).astype(np.float32))
        assert np.all(info["final_obs"][done] >= -1) and np.all(info["final_obs"][done] <= 1)
        goals += int(reward.sum())
        episodes += int(done.sum())
    return goals, episodes


def _random(key, obs):
    return jnp.concatenate([jax.random.uniform(key, (3,)),
                            jax.random.uniform(key, (5,)) * jnp.asarray([100, 360, 360, 100, 360])
                            - jnp.asarray([0, 180, 180, 0, 180])])


@pytest.mark.parametrize("policy", [scripted.policy, lambda _, key, obs: _random(key, obs)],
                         ids=["scripted", "random"])
def test_vector_env_goal_rate_matches_the_jax_env(policy):
    flat = lambda key, obs: policy(None, key, obs)  # noqa: E731
    g_jax, n_jax = _jax_goal_rate(flat, jax.random.PRNGKey(5))
    g_vec, n_vec = _vector_goal_rate(flat, 6)
    assert n_jax > N_ENVS and n_vec > N_ENVS
    p = (g_jax + g_vec) / (n_jax + n_vec)
    spread = np.sqrt(max(p * (1 - p), 1e-4) * (1 / n_jax + 1 / n_vec))
    assert abs(g_jax / n_jax - g_vec / n_vec) < 5 * spread, (g_jax, n_jax, g_vec, n_vec)


def test_single_env_episode_ends_and_resets():
    env = SoccerEnv()
    obs, _ = env.reset(seed=3)
    a = (2, np.zeros(2, np.float32), np.zeros(1, np.float32), np.zeros(2, np.float32))
    term = trunc = False
    steps = 0
    while not (term or trunc) and steps < 600:  # a kick at air: the untouched limit ends it
        obs, reward, term, trunc, info = env.step(a)
        steps += 1
    assert trunc and not term and reward == 0.0 and info["episode_length"] == steps
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(env.reset(seed=3)[0], obs2)  # same seed, same start


@pytest.mark.parametrize("bad, message", [
    ((5, [0.0, 0.0], [0.0], [0.0, 0.0]), "outside 0 \\(DASH\\)"),
    ((-1, [0.0, 0.0], [0.0], [0.0, 0.0]), "outside 0 \\(DASH\\)"),
    ((0, [float("nan"), 0.0], [0.0], [0.0, 0.0]), "must be finite"),
    ((0, [1.0], [0.0], [0.0, 0.0]), "dash parameters: shape \\(2,\\)"),
    ((0.5, [0.0, 0.0], [0.0], [0.0, 0.0]), "action kind"),
    ([0, [0.0, 0.0]], "gym-soccer action is a tuple"),
    (np.zeros(5), "or a flat array of shape \\(>= 6,\\)"),
    ([0.0, 0.0, 0.0, 0.0], "or a flat array"),
    ("dash", "or a flat array"),
    (np.array([3.0, 0, 0, 0, 0, 0]), "outside 0 \\(DASH\\)"),
    (np.array([0.5, 0, 0, 0, 0, 0]), "action kind"),
    (np.array([2.0, 0, 0, 0, 0, float("nan")]), "must be finite"),
])
def test_bad_actions_are_refused_in_one_line(bad, message):
    with pytest.raises(ValueError, match=message) as err:
        to_action(bad)
    assert "\n" not in str(err.value)
    env = SoccerEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(bad)


def test_a_nan_in_a_kind_not_chosen_is_not_read():
    action = to_action((1, [float("nan"), 0.0], [30.0], [float("inf"), 0.0]))
    assert int(action.kind) == 1 and float(action.direction) == 30.0


def test_vector_env_refuses_a_wrong_batch():
    envs = gymnasium.make_vec("hfojax/Soccer-v0", num_envs=4)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="shape \\(4,\\)"):
        envs.step((np.zeros(3, int), np.zeros((3, 2)), np.zeros((3, 1)), np.zeros((3, 2))))
    for flat in (np.zeros((3, 7)), np.zeros((4, 5)), np.zeros(7)):
        with pytest.raises(ValueError, match="flat array of shape \\(4, >= 6\\)"):
            envs.step(flat)
