"""HFOEnv under gymnax's own wrappers (the `gymnax` extra), as a PureJaxRL loop runs them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.environments import spaces  # noqa: E402
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper  # noqa: E402

from hfojax import HFOEnv  # noqa: E402

N_ENVS, N_STEPS = 64, 300


def test_spaces_are_gymnax_spaces():
    env = HFOEnv()
    params = env.default_params
    act, obs = env.action_space(params), env.observation_space(params)
    assert isinstance(act, spaces.Box) and act.shape == (env.num_actions,) == (8,)
    assert isinstance(obs, spaces.Box) and obs.shape == (59,)
    a = act.sample(jax.random.PRNGKey(0))
    assert a.shape == (8,) and bool(act.contains(a))
    assert env.name == "HFO-1v0"


def test_log_wrapper_vmapped_scan_counts_episodes():
    env = FlattenObservationWrapper(LogWrapper(HFOEnv()))
    params = env.default_params
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    space = env.action_space(params)

    @jax.jit
    def rollout(key):  # PureJaxRL's environment loop: one scan over vmapped steps
        key, k = jax.random.split(key)
        obs, state = reset(jax.random.split(k, N_ENVS), params)

        def body(carry, key):
            obs, state = carry
            k_act, k_step = jax.random.split(key)
            action = jax.vmap(space.sample)(jax.random.split(k_act, N_ENVS))
            obs, state, reward, terminated, truncated, info = step(
                jax.random.split(k_step, N_ENVS), state, action, params)
            done = terminated | truncated
            return (obs, state), (done, info["returned_episode"], info["returned_episode_lengths"])

        _, out = jax.lax.scan(body, (obs, state), jax.random.split(key, N_STEPS))
        return out

    done, returned, lengths = (np.asarray(x) for x in rollout(jax.random.PRNGKey(1)))
    assert done.shape == (N_STEPS, N_ENVS)
    np.testing.assert_array_equal(done, returned)
    # random actions: episodes end by the untouched limit (102 steps) or an out
    assert done.sum() >= N_ENVS
    assert np.all((lengths[done] >= 1) & (lengths[done] <= 501))


def test_step_takes_default_params_and_refuses_a_wrong_action_shape():
    env = HFOEnv()
    obs, state = env.reset(jax.random.PRNGKey(0))
    out = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.zeros(8))
    assert out[0].shape == (59,)
    from hfojax import InputError
    with pytest.raises(InputError, match=r"shape \(7,\), it must be \(8,\)"):
        env.step(jax.random.PRNGKey(1), state, jnp.zeros(7))
