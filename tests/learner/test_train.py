"""The compiled train loop: finite losses, one trace, vmapped seeds, learning happens."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import features
from hfojax.learner import evaluation
from hfojax.learner import train as train_lib
from hfojax.learner.config import NOVELTY_FEATURES
from hfojax.learner.presets import make_config
from hfojax.env.params import REWARD_HAND_CRAFTED

TINY = dict(n_envs=8, hidden=(32,), predictor_hidden=(32,), batch_size=16,
            replay_capacity=4000, frames_per_trial=30, untouched_time=20, warmup_iters=40,
            updates_per_iter=2, train_iters=120, chunk_iters=60)


@pytest.fixture(scope="module")
def tiny_run():
    cfg = make_config("quick", "ce-rmr", **TINY)
    traces = []

    def counted(key):
        traces.append(1)
        return train_lib.make_train(cfg)(key)

    train = jax.jit(counted)
    out = train(jax.random.PRNGKey(0))
    out2 = train(jax.random.PRNGKey(1))
    return cfg, out, out2, traces


def test_tiny_config_trains_with_finite_losses(tiny_run):
    cfg, (state, metrics), _, _ = tiny_run
    assert metrics["critic_loss"].shape == (cfg.train_iters,)
    updated = np.asarray(metrics["updated"])
    assert updated.sum() > 0
    for name in ("critic_loss", "actor_loss", "explorer_critic_loss", "predictor_loss"):
        assert np.all(np.isfinite(np.asarray(metrics[name])[updated])), name
    assert bool(np.all(metrics["finite"]))
    assert int(metrics["episodes"].sum()) > 0
    assert int(state.n_updates) == int(updated.sum()) * cfg.updates_per_iter
    assert int(metrics["replay_size"][-1]) == (cfg.train_iters - cfg.staging_window) * cfg.n_envs


def test_train_compiles_once(tiny_run):
    _, (_, m1), (_, m2), traces = tiny_run
    assert len(traces) == 1
    assert not np.allclose(np.asarray(m1["intrinsic_mean"]), np.asarray(m2["intrinsic_mean"]))


def test_vmap_over_three_seeds_matches_single_runs():
    cfg = make_config("quick", "ddpg", **{**TINY, "train_iters": 60})
    train = train_lib.make_train(cfg)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    _, batched = jax.jit(jax.vmap(train))(keys)
    _, single = jax.jit(train)(keys[1])
    assert batched["critic_loss"].shape == (3, 60)
    np.testing.assert_allclose(batched["critic_loss"][1], single["critic_loss"], rtol=1e-4,
                               atol=1e-6)
    np.testing.assert_array_equal(batched["episodes"][1], single["episodes"])


def test_chunks_equal_one_scan():
    cfg = make_config("quick", "ce", **{**TINY, "train_iters": 80})
    trainer = train_lib.Learner(cfg)
    run = jax.jit(trainer.run, static_argnums=2)
    state = trainer.init(jax.random.PRNGKey(5))
    whole, m_whole = run(state, jnp.int32(0), 80)
    half, m1 = run(state, jnp.int32(0), 40)
    half, m2 = run(half, jnp.int32(40), 40)
    np.testing.assert_array_equal(np.concatenate([m1["episodes"], m2["episodes"]]),
                                  m_whole["episodes"])
    for a, b in zip(jax.tree.leaves(whole.exploiter), jax.tree.leaves(half.exploiter)):
        np.testing.assert_array_equal(a, b)


def test_critic_moves_toward_monte_carlo_returns():
    """On the hand-crafted reward (dense), Q(s, a) on replayed transitions gets closer
    to their Monte Carlo returns than at initialisation: learning, not only shapes."""
    cfg = make_config("quick", "ddpg-shaped", **{**TINY, "hidden": (64, 64), "train_iters": 400,
                                                 "updates_per_iter": 8, "beta": 1.0,
                                                 "lr_critic": 3e-3})
    assert cfg.reward_kind == REWARD_HAND_CRAFTED
    trainer = train_lib.Learner(cfg)
    state0 = trainer.init(jax.random.PRNGKey(0))
    state, _ = jax.jit(trainer.run, static_argnums=2)(state0, jnp.int32(0), cfg.train_iters)
    batch = trainer.buffer.sample(state.replay, jax.random.PRNGKey(1), 2000)
    critic = trainer.nets.critic

    def mse(agent):
        q = critic.apply(agent.critic_params, batch["obs"], batch["action"])
        return float(jnp.mean((q - batch["mc_return"]) ** 2))

    assert float(jnp.std(batch["mc_return"])) > 0.0
    before, after = mse(state0.exploiter), mse(state.exploiter)
    assert after < 0.5 * before, (before, after)


# The quick preset's learner with the paper's P-DDPG and none of the extensions: the tests
# that recompute an update by hand, or pass an actor's parameters as the policy.
PLAIN = {**TINY, "learner": "p-ddpg", "advantage_alpha": 0.0, "explorer_extrinsic": 0.0,
         "positive_fraction": 0.0}


@pytest.mark.parametrize("agent", ["ce-rmr", "ddpg"])
def test_compiled_iteration_copies_no_staged_or_replay_array(agent):
    """The carried delay line and replay are updated in place: XLA's compiled
    loop holds no `copy` of an array that large (a missing data dependency, or
    an operand passed needlessly into a branch, made it copy them every step)."""
    cfg = make_config("quick", agent, **TINY)
    trainer = train_lib.Learner(cfg)
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    hlo = jax.jit(trainer.run, static_argnums=2, donate_argnums=0).lower(
        state, jnp.int32(0), 4).compile().as_text()
    staged = f"{cfg.n_envs},{cfg.staging_window}"
    copies = [line for line in hlo.splitlines() if " copy(" in line
              and (f"[{staged}" in line or f"[{cfg.replay_capacity}" in line)]
    assert not copies, copies[:3]


@pytest.mark.parametrize("choice", NOVELTY_FEATURES)
def test_novelty_features_choose_the_unscored_features(choice):
    nets = train_lib.make_nets(make_config("quick", "ce-rmr", novelty_features=choice), 6, 59)
    assert nets.predictor.unscored == features.NOVELTY_UNSCORED[choice]


@pytest.mark.parametrize("agent,overrides", [
    ("ce-rnd-rmr", {"novelty": "rnd"}), ("ce-rmr", {"novelty": "icm", "novelty_features": "all"}),
    ("ce-rmr", {"novelty_features": "unrotated"})])
def test_novelty_agent_trains_with_finite_losses(agent, overrides):
    cfg = make_config("quick", agent, **{**TINY, "train_iters": 60, **overrides})
    _, metrics = jax.jit(train_lib.make_train(cfg))(jax.random.PRNGKey(0))
    updated = np.asarray(metrics["updated"])
    assert updated.sum() > 0 and bool(np.all(metrics["finite"]))
    assert float(np.asarray(metrics["intrinsic_mean"]).mean()) > 0.0


def test_mp_dqn_learner_trains_and_plays_the_critics_kind():
    cfg = make_config("quick", "ce-rmr", **{**TINY, "train_iters": 60, "learner": "mp-dqn"})
    trainer = train_lib.Learner(cfg)
    state, metrics = jax.jit(trainer.run, static_argnums=2)(
        trainer.init(jax.random.PRNGKey(0)), jnp.int32(0), cfg.train_iters)
    updated = np.asarray(metrics["updated"])
    assert updated.sum() > 0 and bool(np.all(metrics["finite"]))
    # The actors output the 5 parameters; the greedy flat action is a one-hot kind, then them.
    for agent in (state.exploiter, state.explorer):
        params = trainer.policy_params(agent)
        x = trainer.nets.actor.apply(params["actor"], state.obs)
        assert x.shape == (cfg.n_envs, trainer.action_dim - cfg.n_kinds)
        flat = trainer.greedy(params, state.obs)
        q = trainer.nets.critic.apply(params["critic"], state.obs, x, method="per_kind")
        np.testing.assert_array_equal(flat[:, :cfg.n_kinds],
                                      jax.nn.one_hot(jnp.argmax(q, -1), cfg.n_kinds))
    assert 0.0 <= evaluation.evaluate(trainer.policy_params(state.exploiter), cfg,
                                      jax.random.PRNGKey(1), 4)["success_rate"] <= 1.0


def _one_update_round(cfg):
    """A Learner, its state after 100 iterations, a replay batch, and the exploiter and
    explorer after one `_update_round` on that batch."""
    trainer = train_lib.Learner(cfg)
    state, _ = jax.jit(trainer.run, static_argnums=2)(
        trainer.init(jax.random.PRNGKey(2)), jnp.int32(0), 100)
    key = jax.random.PRNGKey(4)
    agents = (state.exploiter, state.explorer, state.predictor, state.replay)
    (exploiter, explorer, _, _), _ = trainer._update_round(agents, key)
    return trainer, state, trainer.buffer.sample(state.replay, key, cfg.batch_size), (
        exploiter, explorer)


def test_trainer_reads_every_ddpg_hyperparameter_from_the_config():
    chosen = dict(lr_actor=3e-4, lr_critic=2e-4, adam_b1=0.9, adam_b2=0.99, clip_norm=5.0,
                  tau=1e-2, gamma=0.95, beta=0.5, advantage_alpha=0.3)
    assert set(chosen) == {f.name for f in dataclasses.fields(train_lib.ddpg.DDPGHyper)}
    trainer = train_lib.Learner(make_config("quick", "ce", **TINY, **chosen))
    assert trainer.hyper == train_lib.ddpg.DDPGHyper(**chosen)


def test_advantage_learning_is_the_exploiters_and_the_explorer_is_paid_extrinsic():
    """advantage_alpha reaches the exploiter's update only;
    explorer_extrinsic = w pays the explorer r_int + w r, with the Monte Carlo return
    R_int + w R."""
    cfg = make_config("quick", "ce", **{**PLAIN, "reward_kind": REWARD_HAND_CRAFTED,
                                        "advantage_alpha": 0.5, "explorer_extrinsic": 3.0})
    trainer, state, batch, (exploiter, explorer) = _one_update_round(cfg)
    assert float(jnp.abs(batch["reward"]).sum()) > 0
    update = functools.partial(train_lib.ddpg.update, lo=trainer.lo, hi=trainer.hi,
                               actor=trainer.nets.actor, critic=trainer.nets.critic)
    assert trainer.hyper.advantage_alpha == 0.5
    plain = dataclasses.replace(trainer.hyper, advantage_alpha=0.0)
    expected = {
        "exploiter": update(state.exploiter, batch, batch["reward"], batch["mc_return"],
                            hyper=trainer.hyper)[0],
        "explorer": update(state.explorer, batch, batch["intrinsic"] + 3.0 * batch["reward"],
                           batch["mc_return_int"] + 3.0 * batch["mc_return"], hyper=plain)[0]}
    for got, want in ((exploiter, expected["exploiter"]), (explorer, expected["explorer"])):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_positive_fraction_feeds_the_exploiter_positive_returns_only():
    """positive_fraction: the exploiter's batch starts with Config.positive_batch
    memories of positive return (stored ones), the rest is the round's batch; the
    explorer keeps the round's batch; with none stored, the update is the plain one."""
    cfg = make_config("quick", "ce", **{**TINY, "reward_kind": REWARD_HAND_CRAFTED,
                                        "positive_fraction": 0.25})
    trainer, state, batch, (exploiter, explorer) = _one_update_round(cfg)
    assert cfg.positive_batch == 4
    key = jax.random.PRNGKey(4)
    mine = trainer._with_positive(batch, state.replay, key)
    assert np.all(np.asarray(mine["mc_return"][:4]) > 0)
    for a, b in zip(jax.tree.leaves(mine), jax.tree.leaves(batch)):
        np.testing.assert_array_equal(a[4:], b[4:])
    update = functools.partial(train_lib.ddpg.update, lo=trainer.lo, hi=trainer.hi,
                               actor=trainer.nets.actor, critic=trainer.nets.critic)
    want = update(state.exploiter, mine, mine["reward"], mine["mc_return"],
                  hyper=trainer.hyper)[0]
    plain = train_lib.Learner(dataclasses.replace(cfg, positive_fraction=0.0))
    agents = (state.exploiter, state.explorer, state.predictor, state.replay)
    (_, plain_explorer, _, _), _ = plain._update_round(agents, key)
    for got, expected in ((exploiter, want), (explorer, plain_explorer)):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    storage = state.replay.storage
    none_stored = state.replay.replace(storage={
        **storage, "mc_return": jnp.minimum(storage["mc_return"], 0.0)})
    agents = agents[:3] + (none_stored,)
    for a, b in zip(jax.tree.leaves(trainer._update_round(agents, key)),
                    jax.tree.leaves(plain._update_round(agents, key))):
        np.testing.assert_array_equal(a, b)


def _who_acts(cfg, n_iters):
    """Per iteration after `cfg`'s warm-up: where the explorer plays (the iteration's own
    draw, `Learner._act` with the key `iteration` gives it), the explorer's calls the
    iteration made, and where an episode ended."""
    trainer = train_lib.Learner(cfg)

    def iteration(state, it):
        _, explorer_plays = trainer._act(state, jax.random.split(state.key, 5)[1], it)
        new, metrics = trainer.iteration(state, it)
        return new, (explorer_plays, new.explorer_calls - state.explorer_calls,
                     metrics["episode_outcome"] != train_lib.IN_GAME)

    start = trainer.learn_start
    _, out = jax.jit(lambda s: jax.lax.scan(iteration, s, jnp.arange(start + n_iters)))(
        trainer.init(jax.random.PRNGKey(5)))
    return (np.asarray(x)[start:] for x in out)


def test_who_acts_is_drawn_every_step():
    """A fresh draw every step [P]: the explorer plays a share epsilon (0.5 here, no
    anneal) of the steps, switching mid-episode."""
    cfg = make_config("quick", "ddpg", **{
        **TINY, "epsilon_schedule": "paper", "epsilon_start": 0.5, "epsilon_factor": 1.0})
    plays, calls, done = _who_acts(cfg, 300)
    np.testing.assert_array_equal(calls, plays.sum(-1))
    assert np.any((plays[:-1] != plays[1:]) & ~done[:-1])  # mid-episode switches
    assert plays.size > 100 and 0.35 < plays.mean() < 0.65
