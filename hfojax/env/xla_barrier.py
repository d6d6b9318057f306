"""`materialize`: stop XLA's CPU fusion from recomputing a value inside each of its users.

XLA's CPU compiler fuses cheap elementwise producers into every consumer, so a
value with many users (a position after the cycle, read by each of the 59
features) is recomputed, with its whole chain of producers, once per user:
the environment's step ran tens of times slower than its arithmetic. A
reduction is a fusion root that XLA keeps (it removes
`jax.lax.optimization_barrier` before fusion on the CPU), so each array is
taken through a bitwise or of its bits with zero over a stacked axis: the
same bits (-0.0 and NaN included), computed once and stored.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_WORD = {1: jnp.uint8, 2: jnp.uint16, 4: jnp.uint32, 8: jnp.uint64}


def _kept(x: jax.Array) -> jax.Array:
    x = jnp.asarray(x)
    word = jnp.bool_ if x.dtype == jnp.bool_ else _WORD[x.dtype.itemsize]
    bits = x if word == jnp.bool_ else jax.lax.bitcast_convert_type(x, word)
    bits = jax.lax.reduce(jnp.stack([bits, jnp.zeros_like(bits)]), jnp.zeros((), word),
                          jax.lax.bitwise_or, (0,))
    return bits if word == jnp.bool_ else jax.lax.bitcast_convert_type(bits, x.dtype)


def materialize(tree):
    """The pytree `tree`, its arrays computed once and stored (the same values)."""
    return jax.tree.map(_kept, tree)
