"""Numerical health and determinism: a non-finite quantity stops a run before its chunk is
written, keeping the last good checkpoint; the same key gives the same numbers, and a run
records the platform that moves them."""

from __future__ import annotations

import os
import platform
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.learner import ddpg
from hfojax.learner import train as train_lib
from hfojax.learner.presets import make_config
from hfojax.runs import config_record
from hfojax.runs.files import CONFIG
from hfojax.runs.metrics import LOSSES
from hfojax.runs.run import Run
from tests.runs.helpers import read_rows, tiny_config
from tests.tiny_runs import TINY


NON_FINITE = re.compile(r"error: non-finite (\w+) at iteration (\d+) \(seed (\d+)\); stopped, "
                        r"the last good checkpoint \(iteration (\d+)\) is kept")


def _finite_tree(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def _stopped_run(run_dir, config):
    logs = []
    code = Run(config, run_dir, 1).train(log=logs.append)
    errors = [line for line in logs if line.startswith("error:")]
    return code, logs, errors


def test_injected_nan_stops_with_3_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    """critic_loss NaN from the 51st update on (the 91st iteration, counted as the
    checkpoint counts completed iterations, inside the chunk (80, 120]): exit code 3, the
    message names it, checkpoint and metrics stop at 80."""
    original = ddpg.update
    bad_step = 50

    def poisoned(state, batch, reward, mc_return, lo, hi, **kw):
        new, metrics = original(state, batch, reward, mc_return, lo, hi, **kw)
        poison = state.step >= bad_step
        metrics = {**metrics, "critic_loss": jnp.where(poison, jnp.nan, metrics["critic_loss"])}
        metrics["finite"] = metrics["finite"] & ~poison
        return new, metrics

    monkeypatch.setattr(ddpg, "update", poisoned)
    config = tiny_config("ddpg", train_iters=160)
    run_dir = str(tmp_path / "run")
    code, logs, errors = _stopped_run(run_dir, config)
    assert code == 3
    assert len(errors) == 1, logs
    m = NON_FINITE.match(errors[0])
    assert m, errors[0]
    quantity, bad_it, seed, kept_it = m.group(1), int(m.group(2)), int(m.group(3)), int(m.group(4))
    learn_start = Run(config, run_dir, 1).learner.learn_start
    assert (quantity, bad_it, seed, kept_it) == ("critic_loss", learn_start + bad_step + 1, 0,
                                                 80)
    state, it, _ = Run(config, run_dir, 1).load()
    assert it == kept_it < bad_it
    assert _finite_tree(state.exploiter)
    assert max(int(r["iteration"]) for r in read_rows(run_dir)) == kept_it


@pytest.fixture(scope="module")
def diverged_run(tmp_path_factory):
    """A real divergence: lr_critic = 1e30 blows the critic up at the first update."""
    config = tiny_config("ddpg", lr_critic=1e30, train_iters=120)
    run_dir = str(tmp_path_factory.mktemp("diverged") / "run")
    code, logs, errors = _stopped_run(run_dir, config)
    return config, run_dir, code, logs, errors


def test_real_divergence_is_caught(diverged_run):
    config, run_dir, code, logs, errors = diverged_run
    assert code == 3
    assert len(errors) == 1, logs
    m = NON_FINITE.match(errors[0])
    assert m, errors[0]
    quantity, bad_it, kept_it = m.group(1), int(m.group(2)), int(m.group(4))
    assert quantity in LOSSES
    learn_start = Run(config, run_dir, 1).learner.learn_start
    assert bad_it >= learn_start
    state, it, _ = Run(config, run_dir, 1).load()
    assert it == kept_it and it <= bad_it  # the checkpoint holds no bad iteration
    assert _finite_tree(state.exploiter)
    rows = read_rows(run_dir)
    assert rows and max(int(r["iteration"]) for r in rows) == kept_it
    for r in rows:
        assert all(np.isfinite(float(r[k])) for k in ("critic_loss", "actor_loss", "q"))


def test_reported_bad_iteration_is_after_the_checkpoint(diverged_run):
    _, _, code, _, errors = diverged_run
    m = NON_FINITE.match(errors[0])
    assert int(m.group(4)) < int(m.group(2))


def test_a_non_finite_metric_stops_the_run_before_its_row(tmp_path):
    """Any quantity of a chunk, not only a loss: here the replay's mean return."""
    run_dir = str(tmp_path / "run")
    run = Run(tiny_config("ddpg"), run_dir, 2)
    run._replay_mean_return = lambda state: np.array([0.0, np.nan], np.float32)
    logs = []
    assert run.train(log=logs.append) == 3
    assert [line for line in logs if line.startswith("error:")] == [
        f"error: non-finite replay_mean_return at iteration 40 (seed 1); stopped, nothing was "
        f"checkpointed ({run_dir} holds its config only)"]
    assert sorted(os.listdir(run_dir)) == [CONFIG]


@pytest.mark.slow
def test_a_diverging_run_stops_before_it_writes_a_non_finite_row(tmp_path):
    """init_std 1e30: the predictor's error, the explorer's pay, overflows at once."""
    run_dir = str(tmp_path / "run")
    logs = []
    code = Run(tiny_config("ce", init_std=1e30, train_iters=40), run_dir, 1).train(
        log=logs.append)
    assert code == 3
    assert [line for line in logs if line.startswith("error:")] == [
        f"error: non-finite intrinsic_mean at iteration 1 (seed 0); stopped, nothing was "
        f"checkpointed ({run_dir} holds its config only)"]
    assert sorted(os.listdir(run_dir)) == [CONFIG]


def test_same_key_same_metrics_different_key_different():
    config = tiny_config("ce-rmr")
    train = jax.jit(train_lib.make_train(config))
    get = lambda key: jax.device_get(train(jax.random.PRNGKey(key)))  # noqa: E731
    (s1, m1), (s2, m2), (_, m3) = get(0), get(0), get(1)
    assert set(m1) == set(m2)
    for name in m1:
        np.testing.assert_array_equal(m1[name], m2[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(a, b)
    differ = [k for k in m1 if not np.array_equal(m1[k], m3[k])]
    assert {"critic_loss", "actor_loss", "intrinsic_mean", "predictor_loss"} <= set(differ), \
        differ


def test_fewer_seeds_share_the_first_keys_of_more(tmp_path):
    # `train --help`: seed i of N trains from split(PRNGKey(SEED), N)[i], so a 2-seed run
    # repeats the keys of reproduce's first 2 rounds, and --seed 1 is another key.
    config = make_config("quick", "ce", **TINY)
    keys = {(n, s): np.asarray(Run(config, str(tmp_path), n, s).keys()) for n, s in
            ((5, 0), (2, 0), (2, 1))}
    np.testing.assert_array_equal(keys[2, 0], keys[5, 0][:2])
    assert not np.array_equal(keys[2, 1][0], keys[5, 0][1])


@pytest.mark.parametrize("cpuinfo, kind", [
    ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 1\n"
     "flags\t\t: fpu sse2 avx avx2 fma\n\nprocessor\t: 1\nvendor_id\t: other\n",
     "AuthenticAMD family 25 model 1 avx2"),
    ("vendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel\t\t: 85\nflags\t\t: avx2 avx512f\n",
     "GenuineIntel family 6 model 85 avx512f"),
    ("processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd\n", None),
    (None, None),
])
def test_a_run_records_the_cpu_kind_that_moves_its_numbers(cpuinfo, kind, tmp_path):
    # AVX2 and AVX-512 hosts compute other numbers from the same run (RESULTS.md): a run's
    # config.json names the kind (config_record.platform); without x86's fields, the
    # machine's name.
    path = tmp_path / "cpuinfo"
    if cpuinfo is not None:
        path.write_text(cpuinfo)
    assert config_record.cpu_kind(str(path)) == (kind or platform.machine())
    cores = len(os.sched_getaffinity(0))
    assert config_record.platform().endswith(f":{config_record.cpu_kind()}:{cores} cores:jax "
                                             f"{jax.__version__}")
