"""Staging: Monte Carlo returns for transitions of parallel episodes, before replay.

The mixed critic target (Hausknecht and Stone 2016b) needs each transition's
return `R_t = sum_{i >= t} gamma^(i - t) r_i`, known only when its episode has
ended; episodes of different lengths end at different steps across the
parallel environments. The staging area is a per-environment delay line of
`window` slots, `window` >= the longest possible episode (`frames_per_trial` +
1 steps, see `hfojax.env.environment`):

* every step, each environment writes its new transition into slot
  `t mod window`, after taking out the transition that was there, written
  `window` steps ago;
* that transition's episode has certainly ended (it would otherwise be longer
  than `window` steps), so its return is known, and it is emitted to the
  replay: exactly one transition per environment per step, a fixed shape, each
  emitted once (no transition lost, none twice, none before its return is
  known). Nothing is emitted during the first `window` steps, while the slots
  still hold nothing (`valid` is False).

The return is computed in closed form, with no backward pass: for in-episode
index k, `C_k = sum_{i < k} gamma^i r_i` is stored with the transition, the
episode's total `T = C_L` is recorded when it ends (per environment, in a ring
of `window + 1` episode totals: at most `window` episodes end within a window,
so the total is still there at emission), and `R_k = (T - C_k) / gamma^k`. This
is exact for the binary reward (C_k = 0 before the goal) and within float32
rounding otherwise (relative error ~ 1e-7 * sum |r| / gamma^k). Two reward
channels are staged: the extrinsic reward and the intrinsic reward of Curious
Exploration (the explorer's own return).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

N_CHANNELS = 2  # extrinsic, intrinsic


@struct.dataclass
class StagingState:
    slots: Any  # pytree, leaves [n_envs, window, ...]: the staged transitions
    c_before: jax.Array  # [n_envs, window, 2]: C_k of each staged transition
    k: jax.Array  # [n_envs, window] int32: in-episode index
    episode: jax.Array  # [n_envs, window] int32: episode number
    filled: jax.Array  # [n_envs, window] bool
    running: jax.Array  # [n_envs, 2]: C of the current episode so far
    index: jax.Array  # [n_envs] int32: in-episode index of the next transition
    episode_count: jax.Array  # [n_envs] int32: number of the current episode
    totals: jax.Array  # [n_envs, window + 1, 2]: T of finished episodes
    t: jax.Array  # int32: steps pushed


def init(example: Any, n_envs: int, window: int) -> StagingState:
    """Empty staging for `n_envs` environments; `example` is one transition (no batch axis)."""
    zeros = lambda x: jnp.zeros((n_envs, window) + jnp.shape(x), jnp.asarray(x).dtype)
    f32 = jnp.float32
    return StagingState(
        slots=jax.tree.map(zeros, example),
        c_before=jnp.zeros((n_envs, window, N_CHANNELS), f32),
        k=jnp.zeros((n_envs, window), jnp.int32), episode=jnp.zeros((n_envs, window), jnp.int32),
        filled=jnp.zeros((n_envs, window), bool), running=jnp.zeros((n_envs, N_CHANNELS), f32),
        index=jnp.zeros((n_envs,), jnp.int32), episode_count=jnp.zeros((n_envs,), jnp.int32),
        totals=jnp.zeros((n_envs, window + 1, N_CHANNELS), f32), t=jnp.int32(0))


def _after(x: jax.Array, after: Any) -> jax.Array:
    """`x` unchanged, made data-dependent on the arrays of `after`.

    The delay line reads a slot (`emit`) and overwrites it in place (`stage`)
    in the same step. XLA orders the two only through a data dependency;
    without one it copies each whole staged array every step (10x at 1024
    environments). An exact zero computed from `after` gives the dependency.
    (`optimization_barrier` is dropped before XLA's copy insertion on CPU, so
    it does not serve.)
    """
    total = sum(jnp.sum(leaf, dtype=jnp.float32) for leaf in jax.tree.leaves(after))
    zero = 0 * jnp.nan_to_num(total)
    return x ^ (zero != 0) if x.dtype == bool else x + zero.astype(x.dtype)


def emit(state: StagingState, gamma: float):
    """The transitions staged `window` steps ago, one per environment: their
    episodes have ended. Returns (transitions, returns [n_envs, 2], valid [n_envs])."""
    n_envs, window = state.k.shape
    slot = state.t % window
    read = lambda s: jax.lax.dynamic_index_in_dim(s, slot, axis=1, keepdims=False)
    old_total = state.totals[jnp.arange(n_envs), read(state.episode) % (window + 1)]
    discount = jnp.asarray(gamma, jnp.float32) ** read(state.k).astype(jnp.float32)
    returns = (old_total - read(state.c_before)) / discount[:, None]
    return jax.tree.map(read, state.slots), returns, read(state.filled)


def stage(state: StagingState, transition: Any, rewards: jax.Array, done: jax.Array,
          gamma: float, after: Any) -> StagingState:
    """Write this step's transitions into the slots `emit` read, in place.

    `rewards` [n_envs, 2] (extrinsic, intrinsic), `done` [n_envs] ends the
    episode with this transition. `after`: arrays computed from what `emit`
    returned, everything that reads it (the writes wait for them).
    """
    n_envs, window = state.k.shape
    chex.assert_shape(rewards, (n_envs, N_CHANNELS))
    chex.assert_shape(done, (n_envs,))
    slot = state.t % window
    envs = jnp.arange(n_envs)

    def write(s, x):  # x [n_envs, ...] (or broadcastable) into slot `slot` of s
        x = jnp.broadcast_to(_after(jnp.asarray(x, s.dtype), after), s.shape[:1] + s.shape[2:])
        return jax.lax.dynamic_update_index_in_dim(s, x, slot, axis=1)
    step_discount = jnp.asarray(gamma, jnp.float32) ** state.index.astype(jnp.float32)
    running = state.running + step_discount[:, None] * rewards
    current = state.episode_count % (window + 1)
    totals = state.totals.at[envs, current].set(_after(
        jnp.where(done[:, None], running, state.totals[envs, current]), after))
    return StagingState(
        slots=jax.tree.map(write, state.slots, transition),
        c_before=write(state.c_before, state.running),
        k=write(state.k, state.index),
        episode=write(state.episode, state.episode_count),
        filled=write(state.filled, jnp.ones((n_envs,), bool)),
        running=jnp.where(done[:, None], 0.0, running),
        index=jnp.where(done, 0, state.index + 1).astype(jnp.int32),
        episode_count=(state.episode_count + done).astype(jnp.int32),
        totals=totals, t=state.t + 1)


def push(state: StagingState, transition: Any, rewards: jax.Array, done: jax.Array, gamma: float):
    """`emit` then `stage`: stage one transition per environment and emit the
    one staged `window` steps ago. Returns (state, emitted transitions, their
    returns [n_envs, 2], valid [n_envs]). Where the emitted transitions are
    consumed later (e.g. inside a `lax.cond`), call `emit` and `stage` with
    `after` = that consumer's result instead, so the writes stay in place.
    """
    emitted = emit(state, gamma)
    return stage(state, transition, rewards, done, gamma, after=emitted), *emitted
