"""Sharded over fake CPU devices = unsharded, with the same keys (float tolerance)."""

import jax
import numpy as np
import pytest

from hfojax.learner.presets import make_config
from hfojax.runs.run import Run


needs_devices = pytest.mark.skipif(jax.device_count() < 4, reason="needs 4 (fake) devices: "
                                   "XLA_FLAGS=--xla_force_host_platform_device_count=4")


def metrics_of(tmp_path, name, seeds, devices):
    cfg = make_config("tiny", "ce-rmr", chunk_iters=80)
    run = Run(cfg, str(tmp_path / name), seeds, seed=0, devices=devices)
    state = run.fresh_state()
    state, metrics = run._chunk(state, jax.numpy.int32(0), cfg.train_iters)
    return state, jax.device_get(metrics)


def assert_same(a, b):
    for key in ("episodes", "goals", "replay_size", "episode_outcome"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("critic_loss", "predictor_loss", "intrinsic_mean", "explorer_critic_loss"):
        np.testing.assert_allclose(a[key], b[key], rtol=2e-3, atol=1e-5, err_msg=key)


@needs_devices
@pytest.mark.parametrize("seeds", [4, 1], ids=["seeds-axis", "environments-axis"])
def test_sharded_over_four_devices_equals_unsharded(tmp_path, seeds):
    """4 seeds shard over the seeds axis; 1 seed shards its environments."""
    state, sharded = metrics_of(tmp_path, "sharded", seeds=seeds, devices=4)
    assert len(state.obs.sharding.device_set) == 4
    _, single = metrics_of(tmp_path, "single", seeds=seeds, devices=1)
    assert_same(sharded, single)


def test_device_count_is_checked():
    cfg = make_config("tiny", "ddpg")
    with pytest.raises(ValueError, match="--devices"):
        Run(cfg, "unused", 1, devices=10_000)
