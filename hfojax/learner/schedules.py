"""Exploration schedules, as pure functions of small carried scalars.

Epsilon is the probability that the explorer (CE) or a uniformly random
action (plain DDPG) acts instead of the exploiter. The carried state of the
reward-driven schedules is epsilon itself, a float32 scalar (or an array of
them, e.g. one per seed: everything here is elementwise). ``n_rewarded`` is
the number of rewarded steps since the last call (with vectorised
environments, the count within one batched step), and the per-step rule is
applied n times in closed form. Outputs are float32 whatever the input
dtypes, so carried leaves keep a fixed dtype.
"""

from __future__ import annotations

import chex
import jax.numpy as jnp

REFERENCE_DECREMENT = 1e-3
REFERENCE_FLOOR = 0.1
REFERENCE_WARMUP_STEPS = 1000
LINEAR_START = 1.0
LINEAR_END = 0.1
LINEAR_UPDATES = 10_000
EXPLORER_RANDOM_RATE = 3e-5
EXPLORER_RANDOM_FLOOR = 0.1


def paper_epsilon(
    epsilon: chex.Numeric,
    n_rewarded: chex.Numeric,
    factor: float,
    floor: float = REFERENCE_FLOOR,
) -> chex.Array:
    """The paper: epsilon is multiplied by a constant ``factor`` on every
    rewarded step, i.e. max(floor, epsilon * factor ** n_rewarded). The paper
    gives neither factor nor floor; the default floor is the reference code's.
    """
    eps = jnp.asarray(epsilon, jnp.float32)
    n = jnp.asarray(n_rewarded, jnp.float32)
    return jnp.maximum(jnp.float32(floor), eps * jnp.power(jnp.float32(factor), n))


def reference_epsilon(
    epsilon: chex.Numeric,
    n_rewarded: chex.Numeric,
    decrement: float = REFERENCE_DECREMENT,
    floor: float = REFERENCE_FLOOR,
) -> chex.Array:
    """The authors' code: epsilon starts at 1.0 and loses ``decrement``
    (0.001) per rewarded step, floor 0.1:
    max(floor, epsilon - decrement * n_rewarded)."""
    eps = jnp.asarray(epsilon, jnp.float32)
    n = jnp.asarray(n_rewarded, jnp.float32)
    return jnp.maximum(jnp.float32(floor), eps - jnp.float32(decrement) * n)


def warmup_epsilon(
    epsilon: chex.Numeric,
    env_steps: chex.Numeric,
    warmup_steps: int = REFERENCE_WARMUP_STEPS,
) -> chex.Array:
    """The authors' code: the explorer always acts during the first
    ``warmup_steps`` (1000) environment steps (no training then); returns the
    acting probability, 1.0 while ``env_steps < warmup_steps``, else epsilon.
    ``env_steps`` is the trainer's step counter before this step."""
    eps = jnp.asarray(epsilon, jnp.float32)
    return jnp.where(jnp.asarray(env_steps) < warmup_steps, jnp.float32(1.0), eps)


def linear_epsilon(
    n_updates: chex.Numeric,
    start: float = LINEAR_START,
    end: float = LINEAR_END,
    n_anneal: int = LINEAR_UPDATES,
) -> chex.Array:
    """Plain DDPG (Hausknecht & Stone 2016): epsilon annealed linearly from
    1.0 to 0.1 over the first 10,000 updates, then constant."""
    frac = jnp.minimum(jnp.asarray(n_updates, jnp.float32) / n_anneal, 1.0)
    return jnp.float32(start) + (jnp.float32(end) - jnp.float32(start)) * frac


def explorer_random_prob(
    explorer_calls: chex.Numeric,
    rate: float = EXPLORER_RANDOM_RATE,
    floor: float = EXPLORER_RANDOM_FLOOR,
) -> chex.Array:
    """The authors' code: probability that the explorer itself plays a
    uniformly random action, max(0.1, 1 - 3e-5 * explorer_calls), where
    ``explorer_calls`` counts the explorer's calls including this one."""
    calls = jnp.asarray(explorer_calls, jnp.float32)
    return jnp.maximum(jnp.float32(floor), 1.0 - jnp.float32(rate) * calls)
