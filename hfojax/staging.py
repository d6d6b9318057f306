"""Staging: Monte Carlo returns for transitions of parallel episodes, before replay.

The mixed critic target (Hausknecht and Stone 2016b) needs each transition's
return `R_t = sum_{i >= t} gamma^(i - t) r_i`, known only when its episode has
ended; episodes of different lengths end at different steps across the
parallel environments. The staging area is a per-environment delay line of
`window` slots, `window` >= the longest possible episode (`frames_per_trial` +
1 steps, see `hfojax.env`):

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


def push(state: StagingState, transition: Any, rewards: jax.Array, done: jax.Array, gamma: float):
    """Stage one transition per environment; emit the one staged `window` steps ago.

    `rewards` [n_envs, 2] (extrinsic, intrinsic), `done` [n_envs] ends the
    episode with this transition. Returns (state, emitted transitions, their
    returns [n_envs, 2], valid [n_envs]).
    """
    n_envs, window = state.k.shape
    chex.assert_shape(rewards, (n_envs, N_CHANNELS))
    chex.assert_shape(done, (n_envs,))
    slot = state.t % window
    envs = jnp.arange(n_envs)

    # Emit the transition leaving the slot: its episode has ended.
    old_total = state.totals[envs, state.episode[:, slot] % (window + 1)]
    discount = jnp.asarray(gamma, jnp.float32) ** state.k[:, slot].astype(jnp.float32)
    returns = (old_total - state.c_before[:, slot]) / discount[:, None]
    emitted = jax.tree.map(lambda s: s[:, slot], state.slots)
    valid = state.filled[:, slot]

    # Stage the new transition.
    step_discount = jnp.asarray(gamma, jnp.float32) ** state.index.astype(jnp.float32)
    running = state.running + step_discount[:, None] * rewards
    totals = state.totals.at[envs, state.episode_count % (window + 1)].set(
        jnp.where(done[:, None], running, state.totals[envs, state.episode_count % (window + 1)]))
    new_state = StagingState(
        slots=jax.tree.map(lambda s, x: s.at[:, slot].set(x), state.slots, transition),
        c_before=state.c_before.at[:, slot].set(state.running),
        k=state.k.at[:, slot].set(state.index),
        episode=state.episode.at[:, slot].set(state.episode_count),
        filled=state.filled.at[:, slot].set(True),
        running=jnp.where(done[:, None], 0.0, running),
        index=jnp.where(done, 0, state.index + 1).astype(jnp.int32),
        episode_count=(state.episode_count + done).astype(jnp.int32),
        totals=totals, t=state.t + 1)
    return new_state, emitted, returns, valid
