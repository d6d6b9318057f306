"""hfojax.runs.serialize streams the bytes of flax.serialization.to_bytes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from hfojax.runs import serialize
from hfojax.learner.presets import make_config
from hfojax.learner.train import Learner


def streamed(target) -> bytes:
    return b"".join(bytes(part) for part in serialize.to_chunks(target))


def test_training_state_bytes_equal_flax():
    config = make_config("quick", "ce-rmr", n_envs=4, hidden=(8,), predictor_hidden=(8,),
                         batch_size=4, replay_capacity=64, frames_per_trial=20)
    state = jax.vmap(Learner(config).init)(jax.random.split(jax.random.PRNGKey(0), 2))
    target = {"state": state, "iteration": np.int64(7), "first_goal": np.array([3, -1])}
    assert streamed(target) == serialization.to_bytes(target)


@pytest.mark.parametrize("leaf", [
    np.float32(1.5), np.int8(3), np.bool_(True),  # numpy scalars: ext type 3
    np.zeros((), np.float32),  # 16 bytes inside: fixext 16
    np.zeros((), np.int8), np.ones(3, bool), np.zeros((0, 2), np.float32),
    np.arange(60, dtype=np.int16),  # bin 8, ext 8
    np.arange(300, dtype=np.float32).reshape(3, 100),  # bin 16, ext 16
    np.arange(20_000, dtype=np.float64),  # bin 32, ext 32
    np.asfortranarray(np.arange(12.0).reshape(3, 4)),  # written in C order
    jnp.arange(5, dtype=jnp.bfloat16), jnp.ones((2, 3)),
    7, 2.5, "name", None, True,
])
def test_leaf_bytes_equal_flax(leaf):
    target = {"a": leaf, "b": {"c": leaf}}
    assert streamed(target) == serialization.to_bytes(target)


def test_chunked_array_bytes_equal_flax(monkeypatch):
    monkeypatch.setattr(serialization, "MAX_CHUNK_SIZE", 64)  # arrays over 64 bytes are chunked
    target = {"big": np.arange(50, dtype=np.float32).reshape(5, 10), "small": np.ones(4)}
    data = streamed(target)
    assert data == serialization.to_bytes(target)
    np.testing.assert_array_equal(serialization.from_bytes(target, data)["big"], target["big"])
