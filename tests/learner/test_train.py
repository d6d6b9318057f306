"""The compiled train loop: finite losses, one trace, vmapped seeds, learning happens."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hfojax.env import features
from hfojax.learner import train as train_lib
from hfojax.learner.config import NOVELTY_FEATURES, make_config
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


def test_evaluate_reports_rates():
    cfg = make_config("quick", "ddpg", **PLAIN)
    state = train_lib.Learner(cfg).init(jax.random.PRNGKey(0))
    result = train_lib.evaluate(state.exploiter.actor_params, cfg, jax.random.PRNGKey(1), 20)
    assert result["episodes"] == 20
    assert 0.0 <= result["success_rate"] <= 1.0
    assert abs(sum(result["shares"].values()) - 1.0) < 1e-6


def test_evaluate_seeds_equals_one_seed_at_a_time():
    """Seeds play one after another (lax.map). Played vmapped, the quick study's
    hand-crafted rounds tested 0.922 0.534 0.879 0.794 0.790 where each alone
    gives 0.921 0.534 0.875 0.796 0.793; this tiny config agrees either way."""
    cfg = make_config("quick", "ddpg", **PLAIN)
    trainer = train_lib.Learner(cfg)
    actors = [trainer.init(jax.random.PRNGKey(s)).exploiter.actor_params for s in (0, 1)]
    keys = jnp.stack([jax.random.PRNGKey(7), jax.random.PRNGKey(8)])
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *actors)
    assert train_lib.evaluate_seeds(stacked, cfg, keys, 20) == [
        train_lib.evaluate(a, cfg, k, 20) for a, k in zip(actors, keys)]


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
    assert 0.0 <= train_lib.evaluate(trainer.policy_params(state.exploiter), cfg,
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


def test_more_predictor_updates_train_only_the_predictor():
    """predictor_updates = 3: one update round takes 3 predictor steps, the first on the
    DDPGs' batch; the exploiter and explorer are those of one step (their batch is kept)."""
    cfg = make_config("quick", "ce-rmr", **TINY)
    trainer, state, _, one = _one_update_round(cfg)
    more = train_lib.Learner(dataclasses.replace(cfg, predictor_updates=3))
    agents = (state.exploiter, state.explorer, state.predictor, state.replay)
    (*got, predictor, _), metrics = more._update_round(agents, jax.random.PRNGKey(4))
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(one)):
        np.testing.assert_array_equal(a, b)
    (_, _, single, _), single_metrics = trainer._update_round(agents, jax.random.PRNGKey(4))
    assert int(predictor.step) == int(state.predictor.step) + 3
    assert int(single.step) == int(state.predictor.step) + 1
    assert float(metrics["predictor_loss"]) == float(single_metrics["predictor_loss"])
    assert bool(metrics["finite"])
    assert not np.allclose(jax.tree.leaves(predictor.params)[0],
                           jax.tree.leaves(single.params)[0])


def test_non_episodic_explorer_bootstraps_through_episode_ends():
    """explorer_episodic=False: the explorer's update sees no terminal and no
    Monte Carlo term (beta 0: any stored return gives the same update); the
    exploiter's is unchanged."""
    cfg = make_config("quick", "ce", **{**PLAIN, "explorer_episodic": False, "batch_size": 256})
    trainer, state, batch, (exploiter, explorer) = _one_update_round(cfg)
    assert float(batch["terminal"].sum()) > 0
    hyper = dataclasses.replace(trainer.hyper, beta=0.0)
    expected, _ = train_lib.ddpg.update(
        state.explorer, {**batch, "terminal": jnp.zeros_like(batch["terminal"])},
        batch["intrinsic"], jnp.zeros_like(batch["intrinsic"]), trainer.lo, trainer.hi,
        actor=trainer.nets.actor, critic=trainer.nets.critic, hyper=hyper)
    for a, b in zip(jax.tree.leaves(explorer), jax.tree.leaves(expected)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    episodic, _ = train_lib.ddpg.update(
        state.exploiter, batch, batch["reward"], batch["mc_return"], trainer.lo, trainer.hi,
        actor=trainer.nets.actor, critic=trainer.nets.critic, hyper=trainer.hyper)
    for a, b in zip(jax.tree.leaves(exploiter), jax.tree.leaves(episodic)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_trainer_reads_every_ddpg_hyperparameter_from_the_config():
    chosen = dict(lr_actor=3e-4, lr_critic=2e-4, adam_b1=0.9, adam_b2=0.99, clip_norm=5.0,
                  tau=1e-2, gamma=0.95, beta=0.5, twin_critics=True, advantage_alpha=0.3,
                  return_bound=True)
    assert set(chosen) == {f.name for f in dataclasses.fields(train_lib.ddpg.DDPGHyper)}
    trainer = train_lib.Learner(make_config("quick", "ce", **TINY, **chosen))
    assert trainer.hyper == train_lib.ddpg.DDPGHyper(**chosen)


def test_advantage_learning_is_the_exploiters_and_the_explorer_is_paid_extrinsic():
    """advantage_alpha and return_bound reach the exploiter's update only;
    explorer_extrinsic = w pays the explorer r_int + w r, with the Monte Carlo return
    R_int + w R."""
    cfg = make_config("quick", "ce", **{**PLAIN, "reward_kind": REWARD_HAND_CRAFTED,
                                        "advantage_alpha": 0.5, "explorer_extrinsic": 3.0,
                                        "return_bound": True})
    trainer, state, batch, (exploiter, explorer) = _one_update_round(cfg)
    assert float(jnp.abs(batch["reward"]).sum()) > 0
    update = functools.partial(train_lib.ddpg.update, lo=trainer.lo, hi=trainer.hi,
                               actor=trainer.nets.actor, critic=trainer.nets.critic)
    assert trainer.hyper.advantage_alpha == 0.5 and trainer.hyper.return_bound
    plain = dataclasses.replace(trainer.hyper, advantage_alpha=0.0, return_bound=False)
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


def test_scripted_explorer_plays_the_scripted_agent_and_scores():
    # Epsilon is 1 during warm-up: every step is the scripted agent's, stored as played.
    from hfojax.env import actions, scripted

    cfg = make_config("quick", "ddpg", **{**TINY, "scripted_explorer": True,
                                          "epsilon_schedule": "paper", "warmup_iters": 200,
                                          "train_iters": 200, "untouched_time": 100,
                                          "frames_per_trial": 150})
    state, metrics = jax.jit(train_lib.make_train(cfg))(jax.random.PRNGKey(0))
    n = int(state.replay.size)
    assert n > 0
    obs, stored = state.replay.storage["obs"][:n], state.replay.storage["action"][:n]
    expected = actions.normalize(jax.vmap(lambda o: scripted.policy(None, None, o))(obs), 3)
    np.testing.assert_allclose(stored, expected, atol=1e-5)
    assert int(metrics["goals"].sum()) > 0  # the scripted agent scores (0.95 with HFO's rules)


def _who_acts(cfg, n_iters):
    """Per iteration after `cfg`'s warm-up: `explorer_acts` before and after it, the
    explorer's calls it made, and where an episode ended."""
    trainer = train_lib.Learner(cfg)

    def iteration(state, it):
        new, metrics = trainer.iteration(state, it)
        return new, (state.explorer_acts, new.explorer_acts,
                     new.explorer_calls - state.explorer_calls,
                     metrics["episode_outcome"] != train_lib.IN_GAME)

    start = trainer.learn_start
    _, out = jax.jit(lambda s: jax.lax.scan(iteration, s, jnp.arange(start + n_iters)))(
        trainer.init(jax.random.PRNGKey(5)))
    return (np.asarray(x)[start:] for x in out)


@pytest.mark.parametrize("choice", ["step", "episode"])
def test_explorer_choice_per_step_or_per_episode(choice):
    """explorer_choice "step" [P]: a fresh draw every step; "episode": the draw made at an
    episode's start holds until it ends. Either way the explorer plays a share epsilon
    (0.5 here, no anneal) of what is drawn, and `explorer_acts` is who played."""
    cfg = make_config("quick", "ddpg", **{
        **TINY, "explorer_choice": choice, "epsilon_schedule": "paper", "epsilon_start": 0.5,
        "epsilon_factor": 1.0})
    before, after, calls, done = _who_acts(cfg, 300)
    switched = before != after
    if choice == "episode":
        np.testing.assert_array_equal(calls, before.sum(-1))  # the episode's actor played
        assert not np.any(switched & ~done)  # and changes only where an episode ended
        drawn = after[done]
    else:
        np.testing.assert_array_equal(calls, after.sum(-1))
        assert np.any(switched & ~done)  # mid-episode switches
        drawn = after.reshape(-1)
    assert drawn.size > 100 and 0.35 < drawn.mean() < 0.65
