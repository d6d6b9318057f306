"""Spaces of `HFOEnv` in gymnax's terms, without gymnax as a dependency.

`box(low, high, shape)` is gymnax's own `spaces.Box` where gymnax is installed
(so its wrappers, which test `isinstance(space, spaces.Box)`, take it), and
otherwise `Box`, a class with the same fields and methods.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


class Box:
    """An array-shaped space: `low`, `high`, `shape`, `dtype`, `sample(key)`, `contains(x)`."""

    def __init__(self, low: Any, high: Any, shape: tuple[int, ...], dtype: Any = jnp.float32):
        self.low, self.high, self.shape, self.dtype = low, high, tuple(shape), dtype

    def __repr__(self) -> str:
        return f"Box(low={self.low}, high={self.high}, shape={self.shape}, dtype={np.dtype(self.dtype).name})"

    def sample(self, key: jax.Array) -> jax.Array:
        """A uniform draw within the bounds."""
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(self.dtype)

    def contains(self, x: jax.Array) -> jax.Array:
        """Whether every entry of `x` lies within the bounds."""
        return jnp.logical_and(jnp.all(x >= self.low), jnp.all(x <= self.high))


@functools.cache
def _gymnax_box():
    try:
        from gymnax.environments import spaces
    except ImportError:
        return Box
    return spaces.Box


def box(low: Any, high: Any, shape: tuple[int, ...], dtype: Any = jnp.float32):
    """A Box space: gymnax's where it is installed, else `Box`."""
    return _gymnax_box()(low, high, tuple(shape), dtype)
