"""Monte Carlo returns across episode boundaries in the parallel staging."""

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.learner import staging


def reference_returns(rewards, dones, gamma):
    """Backwards over each finished episode: R_t = r_t + gamma R_{t+1}, reset at ends."""
    out = np.zeros_like(rewards, dtype=np.float64)
    running = np.zeros(rewards.shape[1:], np.float64)
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + gamma * np.where(dones[t][..., None], 0.0, running)
        out[t] = running
    return out


def test_returns_ids_and_order_across_boundaries():
    rng = np.random.default_rng(0)
    n_envs, window, steps, gamma = 3, 7, 60, 0.9
    # Episodes of random lengths 1..window per environment; every one ends by t = steps - window.
    dones = np.zeros((steps, n_envs), bool)
    for e in range(n_envs):
        t = -1
        while True:
            t += rng.integers(1, window + 1)
            if t >= steps:
                break
            dones[t, e] = True
    dones[steps - window - 1:] = True  # force ends so all emitted episodes are finished
    rewards = rng.normal(size=(steps, n_envs, 2)).astype(np.float32)
    ids = np.arange(steps * n_envs, dtype=np.int32).reshape(steps, n_envs)

    state = staging.init({"id": jnp.int32(0)}, n_envs, window)
    push = jax.jit(staging.push, static_argnums=4)
    got_ids, got_returns = [], []
    for t in range(steps):
        state, emitted, returns, valid = push(state, {"id": jnp.asarray(ids[t])},
                                              jnp.asarray(rewards[t]), jnp.asarray(dones[t]),
                                              gamma)
        assert bool(np.all(np.asarray(valid) == (t >= window)))
        if t >= window:
            got_ids.append(np.asarray(emitted["id"]))
            got_returns.append(np.asarray(returns))
    got_ids, got_returns = np.stack(got_ids), np.stack(got_returns)
    # Each transition leaves exactly window steps after it was staged, once, in order.
    np.testing.assert_array_equal(got_ids, ids[: steps - window])
    expected = reference_returns(rewards.astype(np.float64), dones, gamma)[: steps - window]
    np.testing.assert_allclose(got_returns, expected, rtol=1e-4, atol=1e-4)


def test_binary_reward_returns_are_exact_powers():
    n_envs, window, gamma = 1, 12, 0.99
    state = staging.init({"x": jnp.float32(0)}, n_envs, window)
    length = 10
    out = []
    for t in range(length + window):
        r = 5.0 if t == length - 1 else 0.0
        done = t in (length - 1, length + 5)
        state, _, returns, valid = staging.push(
            state, {"x": jnp.float32(t)}, jnp.asarray([[r, 0.0]]), jnp.asarray([done]), gamma)
        if bool(valid[0]):
            out.append(float(returns[0, 0]))
    expected = [5.0 * gamma ** (length - 1 - k) for k in range(length)]
    np.testing.assert_allclose(out[:length], expected, rtol=1e-6)
