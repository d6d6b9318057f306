"""The paper's learning system in one compiled program (PureJaxRL style).

    train = make_train(config)          # -> train(key) -> (TrainingState, metrics)
    state, metrics = jax.jit(train)(key)
    jax.vmap(train)(keys)               # independent seeds, one program

One iteration (`Learner.iteration`), read top to bottom:
1. act: per environment, the explorer with probability epsilon (always during
   warm-up), else the exploiter's greedy action [P], drawn every step; without
   Curious Exploration the "explorer" is a uniformly random action
   (epsilon-greedy [H]); the CE explorer itself plays random with probability
   max(floor, 1 - rate * calls) [R];
2. step every environment (auto-reset inside `HFOEnv.step`);
3. intrinsic reward = the predictor's error on the new transition [R];
4. stage the transition; the one staged `window` steps ago leaves with its
   Monte Carlo returns (`hfojax.learner.staging`) and enters the replay (FIFO or RMR);
5. anneal epsilon;
6. `updates_per_iter` rounds of exploiter DDPG, explorer DDPG and predictor
   updates on replay batches, every `update_every` iterations once learning has
   started (after `warmup_iters`, and once the replay holds a batch). The
   explorer learns the intrinsic return of its episode [P][R]. With
   `positive_fraction` (not in the paper) part of the exploiter's batch comes
   from memories of positive return.

Conditions 4 and 6 depend only on the iteration number, which is the same for
every seed, so they stay real branches under `jax.vmap` (no copy of the replay).
Metrics come back stacked over iterations; `Learner.run` runs a given number of
iterations, so a host loop can write them between compiled chunks.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hfojax.env import actions, features
from hfojax.learner import curiosity, ddpg, networks, replay, schedules, staging
from hfojax.learner.config import Config
from hfojax.env.environment import EnvState, HFOEnv
from hfojax.env.params import EnvParams, make_params
from hfojax.env.referee import GOAL, IN_GAME, OUT_OF_BOUNDS, OUT_OF_TIME


@struct.dataclass
class TrainingState:
    exploiter: ddpg.AgentState
    explorer: Any  # ddpg.AgentState, or None without Curious Exploration
    predictor: Any  # curiosity.PredictorState, or None
    replay: Any
    staging: staging.StagingState
    env_state: EnvState
    obs: jax.Array  # [n_envs, 59]
    epsilon: jax.Array
    explorer_calls: jax.Array  # int32
    n_updates: jax.Array  # int32
    key: jax.Array


def env_params(config: Config) -> EnvParams:
    """The environment of a config: HFO's defaults with the config's rules and reward."""
    return make_params(reward_kind=config.reward_kind, reward_scale=config.reward_scale,
                       frames_per_trial=config.frames_per_trial,
                       untouched_time=config.untouched_time, noise=config.noise)


def to_env_action(config: Config, flat):
    """The environment's flat action from the learner's (denormalised if normalised)."""
    if config.normalized_actions:
        return actions.denormalize(flat, config.n_kinds, config.dash_power_min)
    return flat


def select_rows(mask, new, old):
    """Per row of the leading axis, `new` where `mask` [N] else `old` (pytrees of one
    structure)."""
    return jax.tree.map(
        lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


class Nets(NamedTuple):
    actor: Any
    critic: Any
    predictor: Any


def make_nets(config: Config, action_dim: int, state_dim: int) -> Nets:
    """The networks of a config; with `learner = "mp-dqn"` the actors output only the
    parameters and the critics are multi-pass (`hfojax.learner.ddpg`)."""
    mp = config.learner == "mp-dqn"
    actor_dim = actions.n_params(config.n_kinds) if mp else action_dim
    unscored = features.NOVELTY_UNSCORED[config.novelty_features]
    return Nets(
        actor=networks.make_actor(actor_dim, config.hidden, config.activation, config.init_std),
        critic=networks.make_critic(config.hidden, config.activation, config.init_std,
                                    multi_pass_kinds=config.n_kinds if mp else 0),
        predictor=networks.make_predictor(state_dim, config.predict_delta,
                                          config.predictor_hidden, config.activation,
                                          config.init_std, config.novelty, config.n_kinds,
                                          config.normalized_actions, config.dash_power_min,
                                          unscored))


class Learner:
    """Pure functions of one seed's training, built from a Config."""

    def __init__(self, config: Config):
        self.config = c = config
        self.env = HFOEnv(c.n_kinds)
        self.params = env_params(c)
        self.state_dim, self.action_dim = self.env.observation_dim, self.env.action_dim
        self.nets = make_nets(c, self.action_dim, self.state_dim)
        # Each DDPGHyper field is the Config field of its name.
        self.hyper = ddpg.DDPGHyper(**{f.name: getattr(c, f.name)
                                       for f in dataclasses.fields(ddpg.DDPGHyper)})
        self.pred_hyper = curiosity.PredictorHyper(lr=c.predictor_lr, clip_norm=c.clip_norm)
        self.lo, self.hi = actions.bounds(c.n_kinds, c.dash_power_min)
        if c.normalized_actions:
            self.lo, self.hi = -np.ones_like(self.lo), np.ones_like(self.hi)
        self.buffer = (replay.make_rmr(c.replay_capacity, c.rmr_alpha) if c.rmr
                       else replay.make_fifo(c.replay_capacity))
        self.window = c.staging_window
        # Learning starts after warm-up, once the replay holds at least one batch.
        self.learn_start = max(c.warmup_iters,
                               self.window + math.ceil(c.batch_size / c.n_envs))
        self._agent_update = partial(ddpg.update, actor=self.nets.actor, critic=self.nets.critic,
                                     hyper=self.hyper)
        # Advantage learning (Bellemare et al. 2016) is the exploiter's alone.
        self._explorer_update = partial(self._agent_update, hyper=dataclasses.replace(
            self.hyper, advantage_alpha=0.0))
        self._predictor_update = partial(curiosity.predictor_update, predictor=self.nets.predictor,
                                         hyper=self.pred_hyper)

    def policy_params(self, agent: ddpg.AgentState):
        """The parameters `greedy` reads (`ddpg.policy_params`)."""
        return ddpg.policy_params(agent, critic=self.nets.critic)

    def greedy(self, params, obs):
        """Greedy flat actions [B, A] of obs [B, 59], in the learner's units."""
        return ddpg.policy(params, obs, actor=self.nets.actor, critic=self.nets.critic)

    # --- state -------------------------------------------------------------
    def _example_transition(self):
        f32 = jnp.float32
        return {"obs": jnp.zeros(self.state_dim, f32), "action": jnp.zeros(self.action_dim, f32),
                "reward": f32(0), "intrinsic": f32(0), "next_obs": jnp.zeros(self.state_dim, f32),
                "terminal": f32(0)}

    def init(self, key) -> TrainingState:
        c = self.config
        k_exploit, k_explore, k_pred, k_env, k_run = jax.random.split(key, 5)
        agent = partial(ddpg.init, actor=self.nets.actor, critic=self.nets.critic,
                        hyper=self.hyper, state_dim=self.state_dim, action_dim=self.action_dim)
        example = self._example_transition()
        item = {**example, "mc_return": jnp.float32(0), "mc_return_int": jnp.float32(0)}
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(k_env, c.n_envs), self.params)
        return TrainingState(
            exploiter=agent(k_exploit),
            explorer=agent(k_explore) if c.curiosity else None,
            predictor=curiosity.init_predictor(
                k_pred, predictor=self.nets.predictor, hyper=self.pred_hyper,
                state_dim=self.state_dim, action_dim=self.action_dim) if c.curiosity else None,
            replay=self.buffer.init(item),
            staging=staging.init(example, c.n_envs, self.window),
            env_state=env_state, obs=obs, epsilon=jnp.float32(c.epsilon_start),
            explorer_calls=jnp.int32(0), n_updates=jnp.int32(0), key=k_run)

    # --- one iteration -----------------------------------------------------
    def _act(self, state: TrainingState, key, it):
        """Behaviour actions [n_envs, A] and where the explorer acts [n_envs]."""
        c = self.config
        k_explore, k_rand, k_random_explorer = jax.random.split(key, 3)
        n = c.n_envs
        exploit = self.greedy(self.policy_params(state.exploiter), state.obs)
        random_flat = jax.random.uniform(k_rand, (n, self.action_dim), minval=self.lo,
                                         maxval=self.hi)
        if c.curiosity:
            explore = self.greedy(self.policy_params(state.explorer), state.obs)
            if c.explorer_random:
                p_random = schedules.explorer_random_prob(
                    state.explorer_calls, c.explorer_random_rate, c.explorer_random_floor)
                plays_random = jax.random.uniform(k_random_explorer, (n,)) < p_random
                explore = jnp.where(plays_random[:, None], random_flat, explore)
        else:
            explore = random_flat
        warmup = it < self.learn_start
        use_explorer = jax.random.uniform(k_explore, (n,)) < jnp.where(warmup, 1.0, state.epsilon)
        flat = jnp.where(use_explorer[:, None], explore, exploit)
        return flat, use_explorer

    def _anneal(self, state: TrainingState, n_rewarded, n_updates):
        c = self.config
        if c.epsilon_schedule == "paper":
            return schedules.paper_epsilon(state.epsilon, n_rewarded, c.epsilon_factor,
                                           c.epsilon_floor)
        if c.epsilon_schedule == "reference":
            return schedules.reference_epsilon(state.epsilon, n_rewarded, c.epsilon_decrement,
                                               c.epsilon_floor)
        return schedules.linear_epsilon(n_updates, c.epsilon_start, c.epsilon_floor,
                                        c.epsilon_anneal_updates)

    def _update_round(self, agents, key):
        """One exploiter, explorer and predictor update on one replay batch (the exploiter's
        with `positive_fraction` of it from positive returns)."""
        c = self.config
        exploiter, explorer, predictor, replay_state = agents
        batch = self.buffer.sample(replay_state, key, c.batch_size)
        mine = self._with_positive(batch, replay_state, key) if c.positive_batch else batch
        exploiter, m = self._agent_update(exploiter, mine, mine["reward"], mine["mc_return"],
                                          self.lo, self.hi)
        metrics = {"critic_loss": m["critic_loss"], "actor_loss": m["actor_loss"], "q": m["q"],
                   "finite": m["finite"]}
        if c.curiosity:
            intrinsic = batch["intrinsic"]
            if c.intrinsic_fresh:
                intrinsic = curiosity.intrinsic_reward(
                    predictor.params, batch["obs"], batch["action"], batch["next_obs"],
                    batch["reward"], predictor=self.nets.predictor)
            mc_return_int = batch["mc_return_int"]
            if c.explorer_extrinsic:  # both returns are over the same episode, at one gamma
                intrinsic = intrinsic + c.explorer_extrinsic * batch["reward"]
                mc_return_int = mc_return_int + c.explorer_extrinsic * batch["mc_return"]
            explorer, me = self._explorer_update(explorer, batch, intrinsic, mc_return_int,
                                                 self.lo, self.hi)
            predictor, pred_loss = self._predictor_update(predictor, batch, batch["reward"])
            finite = m["finite"] & me["finite"] & jnp.isfinite(pred_loss)
            metrics.update(explorer_critic_loss=me["critic_loss"],
                           explorer_actor_loss=me["actor_loss"], predictor_loss=pred_loss,
                           finite=finite)
        return (exploiter, explorer, predictor, replay_state), metrics

    def _with_positive(self, batch, replay_state, key):
        """`batch` with its first `Config.positive_batch` memories replaced, where one is
        found, by memories of positive return (`replay.sample_positive`); its key folds from
        the round's, so the batch is the one drawn without, and stays so while none is
        stored."""
        n = self.config.positive_batch
        positive, found = replay.sample_positive(replay_state, jax.random.fold_in(key, 2), n,
                                                 self.config.positive_tries)
        head = select_rows(found, positive, jax.tree.map(lambda b: b[:n], batch))
        return jax.tree.map(lambda b, h: b.at[:n].set(h), batch, head)

    def _updates(self, agents, key):
        """`updates_per_iter` update rounds; `agents` = (exploiter, explorer, predictor, replay)."""
        agents, metrics = jax.lax.scan(self._update_round, agents,
                                       jax.random.split(key, self.config.updates_per_iter))
        metrics = {k: (jnp.all(v) if k == "finite" else jnp.mean(v)) for k, v in metrics.items()}
        return agents[:3], metrics

    def _no_updates(self, agents, key):
        metrics = jax.eval_shape(self._updates, agents, key)[1]
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metrics)
        return agents[:3], {**zeros, "finite": True}

    def iteration(self, state: TrainingState, it):
        """One iteration (module docstring); `it` is the iteration number."""
        c = self.config
        key, k_act, k_env, k_replay, k_update = jax.random.split(state.key, 5)

        flat, use_explorer = self._act(state, k_act, it)
        obs, env_state, reward, terminated, truncated, info = jax.vmap(
            self.env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, c.n_envs), state.env_state, to_env_action(c, flat),
            self.params)
        next_obs = info["final_observation"]
        done = terminated | truncated
        terminal = terminated | (truncated & c.terminal_on_timeout)
        if c.curiosity:
            intrinsic = curiosity.intrinsic_reward(state.predictor.params, state.obs, flat,
                                                   next_obs, reward, predictor=self.nets.predictor)
        else:
            intrinsic = jnp.zeros_like(reward)

        transition = {"obs": state.obs, "action": flat, "reward": reward, "intrinsic": intrinsic,
                      "next_obs": next_obs, "terminal": terminal.astype(jnp.float32)}
        emitted, returns, _ = staging.emit(state.staging, c.gamma)
        items = {**emitted, "mc_return": returns[:, 0], "mc_return_int": returns[:, 1]}
        replay_state = jax.lax.cond(
            it >= self.window, lambda r: self.buffer.add(r, items, k_replay), lambda r: r,
            state.replay)
        # The staging writes wait for the replay's add, its reader (in place, no copy).
        staged = staging.stage(state.staging, transition, jnp.stack([reward, intrinsic], axis=-1),
                               done, c.gamma, after=(replay_state.head, replay_state.size))

        learning = (it >= self.learn_start) & (it % c.update_every == 0)
        # Only what the updates read goes into the branch: an operand that is
        # updated in place elsewhere (staging, env state) would be copied.
        (exploiter, explorer, predictor), upd = jax.lax.cond(
            learning, self._updates, self._no_updates,
            (state.exploiter, state.explorer, state.predictor, replay_state), k_update)
        n_updates = state.n_updates + jnp.where(learning, c.updates_per_iter, 0).astype(jnp.int32)
        n_rewarded = jnp.sum(reward > 0.0)
        epsilon = self._anneal(state, n_rewarded, n_updates)

        new_state = state.replace(
            replay=replay_state, exploiter=exploiter, explorer=explorer, predictor=predictor,
            staging=staged, env_state=env_state, obs=obs, epsilon=epsilon.astype(jnp.float32),
            explorer_calls=state.explorer_calls + jnp.sum(use_explorer).astype(jnp.int32),
            n_updates=n_updates, key=key)
        outcome = jnp.where(done, info["outcome"], IN_GAME)
        size = self.buffer.size(replay_state)
        metrics = {
            "episodes": jnp.sum(done).astype(jnp.int32),
            "goals": jnp.sum(outcome == GOAL).astype(jnp.int32),
            "outs": jnp.sum(outcome == OUT_OF_BOUNDS).astype(jnp.int32),
            "timeouts": jnp.sum(outcome == OUT_OF_TIME).astype(jnp.int32),
            "kicks": jnp.sum(info["kicked"]).astype(jnp.int32),
            "episode_outcome": outcome.astype(jnp.int8),
            "episode_return": jnp.where(done, info["episode_return"], 0.0),
            "episode_length": jnp.where(done, info["episode_length"], 0).astype(jnp.int16),
            "epsilon": new_state.epsilon,
            "intrinsic_mean": jnp.mean(intrinsic),
            "replay_size": size,
            "updated": learning,
            **upd,
        }
        return new_state, metrics

    def _stored_returns(self, state: TrainingState):
        """(the ring's Monte Carlo returns, which slots hold a memory, how many do)."""
        size = self.buffer.size(state.replay)
        return (state.replay.storage["mc_return"],
                jnp.arange(self.config.replay_capacity) < size, size)

    def replay_mean_return(self, state: TrainingState) -> jax.Array:
        """Mean Monte Carlo return of the stored memories (what RMR keeps); read
        once per chunk by the host, not every iteration (it sums the whole replay)."""
        returns, stored, size = self._stored_returns(state)
        return jnp.sum(jnp.where(stored, returns, 0.0)) / jnp.maximum(size, 1)

    def replay_positives(self, state: TrainingState):
        """(stored memories with a positive Monte Carlo return, stored memories); read by
        the study after training."""
        returns, stored, size = self._stored_returns(state)
        return jnp.sum(stored & (returns > 0.0)), size

    # --- many iterations ---------------------------------------------------
    def run(self, state: TrainingState, start, n_iters: int):
        """`n_iters` iterations from iteration number `start`; metrics stacked."""
        return jax.lax.scan(self.iteration, state, start + jnp.arange(n_iters, dtype=jnp.int32))


def make_train(config: Config):
    """`train(key) -> (TrainingState, metrics)`: `config.train_iters` iterations, one scan."""
    trainer = Learner(config)

    def train(key):
        return trainer.run(trainer.init(key), jnp.int32(0), config.train_iters)

    return train

