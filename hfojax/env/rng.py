"""The environment's U(0, 1) draws: a counter-based hash of the step's key.

A step draws all its randoms at once from its key (`jax.random` keys of any
implementation, or the legacy uint32 pairs): the key's words are folded into
two 32-bit seeds, and draw i is MurmurHash3's 32-bit finaliser (`fmix32`,
Appleby 2011) applied to seed 0 plus i times the golden-ratio constant, then
again to that xor seed 1. It is about 15 times cheaper on XLA's
CPU than `jax.random.uniform`, whose Threefry runs as a rolled loop there;
`tests/test_rng.py` checks its uniformity and independence.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_GOLDEN = 0x9E3779B9  # 2^32 / phi, odd: i * _GOLDEN visits every residue
_M1, _M2 = 0x85EBCA6B, 0xC2B2AE35  # MurmurHash3 fmix32's multipliers
_MANTISSA = 24  # bits of a float32 draw in [0, 1)


def fmix32(x: jax.Array) -> jax.Array:
    """MurmurHash3's finaliser: a bijection of uint32 with full avalanche."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(_M1)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(_M2)
    return x ^ (x >> 16)


def words(key: jax.Array) -> jax.Array:
    """A key's uint32 words, [W, ...]: a typed `jax.random` key's data, or a legacy
    uint32 key (word axis first)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jnp.moveaxis(jax.random.key_data(key), -1, 0)
    return jnp.asarray(key).astype(jnp.uint32)


def bits(key_words: jax.Array, n: int) -> jax.Array:
    """[n, ...] uint32 words from a key's words [W, ...] (`words`)."""
    a, b = key_words[0], key_words[1]
    for extra in key_words[2:]:
        a = fmix32(a ^ extra)
    i = (jnp.arange(n, dtype=jnp.uint32) * jnp.uint32(_GOLDEN)).reshape((n,) + (1,) * a.ndim)
    return fmix32(fmix32(a + i) ^ b)


def uniform(key_words: jax.Array, n: int) -> jax.Array:
    """[n, ...] float32 draws in [0, 1), 24 bits each, from a key's words [W, ...]."""
    return (bits(key_words, n) >> (32 - _MANTISSA)).astype(jnp.float32) * (1.0 / (1 << _MANTISSA))
