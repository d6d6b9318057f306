"""Replay buffers as pure, jittable functions: FIFO and Return-based Memory Restoration.

Both buffers follow the flashbax style: ``make_*`` returns an immutable bundle
of functions, and the buffer state is a ``flax.struct.dataclass`` pytree (ring
storage with a leading ``capacity`` axis plus int32 pointers and counters), so
it can be jitted, carried through ``jax.lax.scan`` and ``jax.vmap``-ed over
independent buffers.

Items are pytrees with a leading batch axis. They must carry a floating
``mc_return`` field, one scalar per item: ``items["mc_return"]`` for a Mapping,
``items.mc_return`` otherwise (e.g. a ``flax.struct.dataclass``). Added items
are cast to the dtypes of the example item given to ``init``.

Layout. Slot ``head`` holds the oldest item and the queue order is ring order
from ``head``. While the buffer is not full, ``head == 0`` and the stored items
are exactly slots ``[0, size)``, so ``sample`` draws uniform slot indices in
``[0, size)``. On an empty buffer ``sample`` returns copies of slot 0 (the
zeros written by ``init``); only sample after a warm-up. ``add``, ``sample``
(``batch_size`` static: ``jax.jit(buf.sample, static_argnums=2)``) and ``size``
are jittable; ``contents`` (oldest first, numpy) is not. ``sample_positive`` draws from
the memories with a positive return only, from the state of either buffer. A batch larger than
``capacity`` raises ``InputError`` (a ``ValueError``) at trace time.

Return-based Memory Restoration (the paper, "Return-based Memory Restoration";
``docs/ALGORITHM.md``). One at a time: a new memory goes to the tail of
the queue; when the queue is full, the oldest memory is popped first and
forgotten with probability ``f = exp(-alpha * return)``; if not forgotten it is
put back at the tail and the next oldest is examined, until one is forgotten.
Here ``f`` is clipped to ``[0, 1]``: a return ``<= 0`` or ``-inf`` gives
``f = 1`` (forgotten whenever examined), ``+inf`` gives ``f = 0`` (only the
fallback below removes it), and a NaN return (or a NaN ``f``) gives ``f = 1``.
An examination with uniform draw ``u`` in ``[0, 1)`` forgets iff ``u < f``.

The vectorised pass. Putting the popped oldest memory back at the tail of a
full ring is just ``head += 1``: no data moves. So examining the oldest
memories at queue positions ``0, 1, ..., j`` in order, forgetting those at
positions ``j_1 < j_2 < ... < j_N = j`` and keeping the others, leaves the
queue (sequential algorithm)::

    q[j+1:], kept(q[0:j_1]), new_1, kept(q[j_1+1:j_2]), new_2, ..., new_N

which is the ring with ``new_i`` written into the slot at position ``j_i`` and
``head`` advanced by ``j + 1``. A pass therefore draws ``u`` for a window of
the ``W <= capacity`` oldest positions, takes the first forgotten positions
(``cumsum`` + ``searchsorted``) as the slots of the pending new items, writes
them there, and advances ``head``. Within one pass no memory is examined twice,
exactly as in the sequential algorithm: a memory examined (kept or replaced) at
position ``p`` is next reached at position ``p + capacity >= W``. If the window
forgets fewer memories than there are pending items, the sequential algorithm
has examined the whole window, i.e. ``head += W``, and the next pass continues
from there on the updated ring (items written in earlier passes can be
examined, and forgotten, again, as sequentially). Examination number ``e`` of
one ``add`` call uses draw ``draws.ravel()[e]``, so given the same draws the
result equals the one-at-a-time algorithm exactly (tests/test_replay.py checks
this). The passes run in a ``lax.while_loop`` (usually one pass) that carries
only the N target slots; returns of this call's items met again are looked up
from those targets, and one scatter at the end writes the items (an item
forgotten again within the call is dropped from it).

Bounded fallback: after ``max_passes`` passes, each item still pending forgets
the oldest memory whatever its return (plain FIFO, ``f`` forced to 1). The
state counts the ``add`` calls where this fired (``n_fallbacks``) and the
memories it removed (``n_forced``); ``n_forgotten`` counts all forgotten
memories. While the buffer is not full, new items are appended without any
examination, also within one batch (the first ``capacity - size`` items).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hfojax.errors import InputError, require_int

RETURN_FIELD = "mc_return"


@struct.dataclass
class FifoState:
    """Ring storage; ``head``: slot of the oldest item; ``size``: items stored."""

    storage: Any
    head: jax.Array
    size: jax.Array


@struct.dataclass
class RmrState:
    """FIFO fields plus counters: forgotten memories, fallback calls, forced forgets."""

    storage: Any
    head: jax.Array
    size: jax.Array
    n_forgotten: jax.Array
    n_fallbacks: jax.Array
    n_forced: jax.Array


# RmrState's counters: its fields beyond FifoState's, each from zero in `init` and `as_rmr`
_COUNTERS = tuple(f.name for f in dataclasses.fields(RmrState)
                  if f.name not in {g.name for g in dataclasses.fields(FifoState)})


class FifoBuffer(NamedTuple):
    """Functions of a FIFO ring buffer (see module docstring)."""

    capacity: int
    init: Callable[[Any], FifoState]
    add: Callable[..., FifoState]
    sample: Callable[[Any, jax.Array, int], Any]
    contents: Callable[[Any], Any]
    size: Callable[[Any], jax.Array]


class RmrBuffer(NamedTuple):
    """Functions of an RMR buffer; ``add_with_draws`` takes explicit uniform draws."""

    capacity: int
    alpha: float
    window: int | None
    max_passes: int
    init: Callable[[Any], RmrState]
    add: Callable[[RmrState, Any, jax.Array], RmrState]
    add_with_draws: Callable[[RmrState, Any, jax.Array], RmrState]
    sample: Callable[[Any, jax.Array, int], Any]
    contents: Callable[[Any], Any]
    size: Callable[[Any], jax.Array]


def _returns(tree):
    """The ``mc_return`` leaf of an item pytree (Mapping key or attribute)."""
    if isinstance(tree, Mapping):
        if RETURN_FIELD not in tree:
            raise InputError(f"items must have a '{RETURN_FIELD}' key")
        return tree[RETURN_FIELD]
    if not hasattr(tree, RETURN_FIELD):
        raise InputError(f"items must have a '{RETURN_FIELD}' attribute")
    return getattr(tree, RETURN_FIELD)


def _zero():
    """A fresh int32 zero (distinct buffers, so a state can be donated)."""
    return jnp.zeros((), jnp.int32)


def _init_storage(capacity, example_item):
    example_item = jax.tree.map(jnp.asarray, example_item)
    ret = _returns(example_item)
    if ret.shape != () or not jnp.issubdtype(ret.dtype, jnp.floating):
        raise InputError(
            f"example_item['{RETURN_FIELD}'] must be a float scalar, "
            f"got shape {ret.shape} dtype {ret.dtype}"
        )
    return jax.tree.map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), example_item)


def _prepare(storage, items, capacity):
    """Check ``items`` against the storage; return them cast to its dtypes, and N."""
    chex.assert_trees_all_equal_structs(items, storage)
    ret = _returns(items)
    chex.assert_rank(ret, 1)
    n = ret.shape[0]
    if n > capacity:
        raise InputError(f"items: batch size {n} exceeds capacity {capacity}")
    items = jax.tree.map(lambda x, s: jnp.asarray(x, s.dtype), items, storage)
    jax.tree.map(lambda x, s: chex.assert_shape(x, (n,) + s.shape[1:]), items, storage)
    return items, n


def _scatter(storage, slots, items):
    """Write item i to slot ``slots[i]``; slots equal to capacity are dropped."""
    return jax.tree.map(lambda s, x: s.at[slots].set(x, mode="drop"), storage, items)


def _latest(targets, slots):
    """Per slot, the largest item index k with ``targets[k] == slot``, else -1."""
    order = jnp.argsort(targets, stable=True).astype(jnp.int32)
    sorted_targets = targets[order]
    i = jnp.maximum(jnp.searchsorted(sorted_targets, slots, side="right") - 1, 0)
    return jnp.where(sorted_targets[i] == slots, order[i], -1)


def _sample(state, key, batch_size):
    batch_size = require_int("batch_size", batch_size, 1)  # static: it is a shape
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda s: s[idx], state.storage)


def sample_positive(state, key: jax.Array, batch_size: int, tries: int):
    """``batch_size`` items drawn uniformly from the stored memories whose return is > 0,
    and ``found`` [batch_size] (bool). Each item is the first of ``tries`` uniform draws
    from the buffer that has a positive return: uniform among those memories, as the
    first success of independent uniform draws is. Where none of its draws has one
    (probability ``(1 - p) ** tries`` for a share ``p`` of such memories), ``found`` is
    False and the item is a draw of any return, not to be used. Jittable, with
    ``batch_size`` and ``tries`` static; its cost does not grow with the capacity."""
    batch_size = require_int("batch_size", batch_size, 1)
    tries = require_int("tries", tries, 1)
    draws = jax.random.randint(key, (batch_size, tries), 0, jnp.maximum(state.size, 1))
    positive = _returns(state.storage)[draws] > 0
    first = jnp.argmax(positive, axis=1)
    idx = jnp.take_along_axis(draws, first[:, None], axis=1)[:, 0]
    return jax.tree.map(lambda s: s[idx], state.storage), jnp.any(positive, axis=1)


def _contents(state):
    """Stored items, oldest first, as numpy arrays (not jittable)."""
    capacity = jax.tree.leaves(state.storage)[0].shape[0]
    idx = (int(state.head) + np.arange(int(state.size))) % capacity
    return jax.tree.map(lambda s: np.asarray(s)[idx], state.storage)


def _size(state):
    return state.size


def as_fifo(state: RmrState) -> FifoState:
    """The FIFO buffer an RMR buffer is while every memory it examined was forgotten.

    Forgetting the memory examined is FIFO's overwrite of the oldest, so until RMR first
    keeps one the two hold the same items in the same slots. That lasts at least until
    the first memory with a return > 0 is examined (`first_examination`).
    """
    return FifoState(storage=state.storage, head=state.head, size=state.size)


def as_rmr(state: FifoState) -> RmrState:
    """An RMR buffer over what a FIFO buffer holds, the same items in the same slots; from
    here on a memory examined is kept or forgotten by RMR's rule, and the counters count
    from zero (shaped as ``head``: one per seed in a vmapped state)."""
    return RmrState(storage=state.storage, head=state.head, size=state.size,
                    **{n: jnp.zeros_like(state.head) for n in _COUNTERS})


def read_as(state, rmr: bool):
    """A FIFO or RMR buffer `state` read as the buffer `rmr` names (`as_rmr`, `as_fifo`),
    or itself where it is that buffer already."""
    if rmr == isinstance(state, RmrState):
        return state
    return as_rmr(state) if rmr else as_fifo(state)


def first_examination(capacity: int, batch: int) -> int:
    """Add calls of `batch` items each from the one that stores an item to the first that
    can examine it: ``capacity // batch``.

    An item stored in call i sits at stream position at least ``i * batch``; a full FIFO
    ring forgets, in call x, the positions below ``(x + 1) * batch - capacity``, so
    the item is examined in call ``x >= i + capacity // batch`` at the soonest, the
    same whether the ring was full when the item came or filled after it.
    """
    return require_int("capacity", capacity, 1) // require_int("batch", batch, 1)


def make_fifo(capacity: int) -> FifoBuffer:
    """A FIFO ring buffer of ``capacity`` items; ``add`` ignores its key."""
    capacity = require_int("capacity", capacity, 1)

    def init(example_item):
        return FifoState(storage=_init_storage(capacity, example_item), head=_zero(), size=_zero())

    def add(state, items, key=None):
        del key
        items, n = _prepare(state.storage, items, capacity)
        slots = (state.head + state.size + jnp.arange(n, dtype=jnp.int32)) % capacity
        overflow = jnp.maximum(state.size + n - capacity, 0)
        return state.replace(
            storage=_scatter(state.storage, slots, items),
            head=(state.head + overflow) % capacity,
            size=jnp.minimum(state.size + n, capacity),
        )

    return FifoBuffer(capacity, init, add, _sample, _contents, _size)


def make_rmr(
    capacity: int, alpha: float = 1.0, window: int | None = None, max_passes: int = 4
) -> RmrBuffer:
    """An RMR buffer (see module docstring).

    ``window``: examinations per vectorised pass, at most ``capacity``; default
    ``min(capacity, max(4 * N, 128))`` for a batch of N. ``max_passes``: passes
    before the FIFO fallback. ``add`` draws ``(max_passes, window)`` uniforms.
    """
    capacity = require_int("capacity", capacity, 1)
    alpha = float(alpha)
    if not (math.isfinite(alpha) and alpha >= 0):
        raise InputError(f"alpha must be finite and >= 0, got {alpha!r}")
    if window is not None:
        window = require_int("window", window, 1)
        if window > capacity:
            raise InputError(f"window={window} must be <= capacity={capacity}")
    max_passes = require_int("max_passes", max_passes, 1)

    def forget_prob(ret):
        f = jnp.exp(-alpha * ret)
        return jnp.where(jnp.isnan(f), 1.0, jnp.clip(f, 0.0, 1.0))

    def init(example_item):
        return RmrState(
            storage=_init_storage(capacity, example_item),
            head=_zero(), size=_zero(), **{n: _zero() for n in _COUNTERS},
        )

    def add_with_draws(state, items, draws):
        """``add`` with explicit uniforms ``draws[pass, position]`` in ``[0, 1)``."""
        items, n = _prepare(state.storage, items, capacity)
        chex.assert_rank(draws, 2)
        passes, w = draws.shape
        if not 1 <= w <= capacity:
            raise InputError(f"draws: window {w} must be in [1, capacity={capacity}]")
        new_ret = _returns(items)
        k = jnp.arange(n, dtype=jnp.int32)
        n_append = jnp.minimum(n, capacity - state.size)
        n_rmr = n - n_append  # items that each make one memory forgotten
        rank = k - n_append  # order of item k among those (negative: appended)
        targets = jnp.where(k < n_append, (state.head + state.size + k) % capacity, capacity)
        old_ret = _returns(state.storage)
        positions = jnp.arange(w, dtype=jnp.int32)

        def pending(carry):
            p, _, placed, _ = carry
            return (p < passes) & (placed < n_rmr)

        def one_pass(carry):
            p, head, placed, targets = carry
            slots = (head + positions) % capacity
            latest = _latest(targets, slots)  # items of this call examined again
            ret = jnp.where(latest >= 0, new_ret[latest], old_ret[slots])
            forget = draws[p] < forget_prob(ret)
            cum = jnp.cumsum(forget, dtype=jnp.int32)
            todo = n_rmr - placed
            got = jnp.minimum(todo, cum[-1])
            r = rank - placed
            here = (r >= 0) & (r < got)
            slot = (head + jnp.searchsorted(cum, r + 1).astype(jnp.int32)) % capacity
            targets = jnp.where(here, slot, targets)
            last = jnp.searchsorted(cum, got).astype(jnp.int32)
            advance = jnp.where(got == todo, last + 1, w)
            return p + 1, (head + advance) % capacity, placed + got, targets

        _, head, placed, targets = jax.lax.while_loop(
            pending, one_pass, (_zero(), state.head, _zero(), targets)
        )
        # Fallback: each item still pending forgets the oldest memory.
        forced = n_rmr - placed
        r = rank - placed
        targets = jnp.where(r >= 0, (head + r) % capacity, targets)
        head = (head + forced) % capacity
        # A slot written twice (a new item forgotten again later in this call)
        # keeps the later item; the scatter then has no duplicate indices.
        targets = jnp.where(_latest(targets, targets) == k, targets, capacity)
        return state.replace(
            storage=_scatter(state.storage, targets, items),
            head=head,
            size=jnp.minimum(state.size + n, capacity),
            n_forgotten=state.n_forgotten + n_rmr,
            n_fallbacks=state.n_fallbacks + (forced > 0).astype(jnp.int32),
            n_forced=state.n_forced + forced,
        )

    def add(state, items, key):
        n = _returns(items).shape[0]
        w = window if window is not None else min(capacity, max(4 * n, 128))
        return add_with_draws(state, items, jax.random.uniform(key, (max_passes, w)))

    return RmrBuffer(
        capacity, alpha, window, max_passes,
        init, add, add_with_draws, _sample, _contents, _size,
    )
