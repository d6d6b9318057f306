"""Shapes, initialisation and output space of hfojax.learner.networks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.learner import networks

S, A, B = 59, 8, 5
SMALL = (16, 8)


@jax.jit
def _inputs(key):
    k1, k2 = jax.random.split(jax.random.PRNGKey(key))
    return jax.random.normal(k1, (B, S)), jax.random.normal(k2, (B, A))


def _kernels_and_biases(params):
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    kernels = {jax.tree_util.keystr(p): v for p, v in flat if "kernel" in jax.tree_util.keystr(p)}
    biases = [v for p, v in flat if "bias" in jax.tree_util.keystr(p)]
    return kernels, biases


def test_output_shapes():
    obs, act = _inputs(0)
    actor = networks.make_actor(A, hidden=SMALL)
    critic = networks.make_critic(hidden=SMALL)
    pred = networks.make_predictor(S, hidden=SMALL)
    key = jax.random.PRNGKey(1)
    shapes = jax.eval_shape(
        lambda: (
            actor.apply(actor.init(key, obs), obs),
            critic.apply(critic.init(key, obs, act), obs, act),
            pred.apply(pred.init(key, obs, act), obs, act),
        )
    )
    assert [x.shape for x in shapes] == [(B, A), (B,), (B, S + 1)]


def test_paper_init_std_and_zero_biases():
    actor = networks.make_actor(A)  # 1024-512-256-128, N(0, 0.01)
    params = jax.jit(actor.init)(jax.random.PRNGKey(0), jnp.zeros((1, S)))
    kernels, biases = _kernels_and_biases(params)
    shapes = sorted(k.shape for k in kernels.values())
    assert (1024, 512) in shapes and (S, 1024) in shapes and (128, A) in shapes
    big = next(k for k in kernels.values() if k.shape == (1024, 512))
    assert abs(float(jnp.std(big)) - 0.01) < 2e-4
    assert abs(float(jnp.mean(big))) < 1e-4
    for k in kernels.values():  # the output layer too
        assert abs(float(jnp.std(k)) - 0.01) < 2e-3
    assert len(biases) == 5 and all(bool(jnp.all(b == 0)) for b in biases)


def test_lecun_init_when_std_not_positive():
    mlp = networks.MLP(hidden=(1024,), out_dim=512, activation="relu", init_std=0.0)
    params = jax.jit(mlp.init)(jax.random.PRNGKey(0), jnp.zeros((1, 1024)))
    kernels, biases = _kernels_and_biases(params)
    second = next(k for k in kernels.values() if k.shape == (1024, 512))
    # LeCun normal: variance 1 / fan_in.
    assert abs(float(jnp.std(second)) - 1024 ** -0.5) < 2e-3
    assert all(bool(jnp.all(b == 0)) for b in biases)


def test_activations():
    x = jnp.array([-1.0, 2.0])
    np.testing.assert_allclose(networks.ACTIVATIONS["leaky_relu"](x), [-0.01, 2.0], rtol=1e-6)
    np.testing.assert_allclose(networks.ACTIVATIONS["relu"](x), [0.0, 2.0])
    np.testing.assert_allclose(networks.ACTIVATIONS["tanh"](x), np.tanh([-1.0, 2.0]), rtol=1e-6)
    with pytest.raises(ValueError):
        networks.MLP((4,), 1, activation="gelu").init(jax.random.PRNGKey(0), jnp.zeros((1, 3)))


def test_predict_delta_returns_target_space():
    obs, act = _inputs(0)
    delta = networks.make_predictor(S, predict_delta=True, hidden=SMALL)
    plain = networks.make_predictor(S, predict_delta=False, hidden=SMALL)
    params = jax.jit(delta.init)(jax.random.PRNGKey(3), obs, act)
    diff = jax.jit(lambda p: delta.apply(p, obs, act) - plain.apply(p, obs, act))(params)
    expected = jnp.concatenate([obs, jnp.zeros((B, 1))], axis=-1)
    np.testing.assert_allclose(diff, expected, atol=1e-5)
