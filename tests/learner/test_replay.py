"""Tests of hfojax.learner.replay: FIFO ring buffer and Return-based Memory Restoration."""

from collections import Counter, deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from hfojax.learner import replay

EXAMPLE = {"id": jnp.int32(0), "mc_return": jnp.float32(0.0)}
LEVELS = np.array([0.0, 0.1, 0.5, 1.0, 2.0], np.float32)
CHI2_DF4_P001 = 18.467  # chi-square critical value, 4 degrees of freedom, p = 0.001


def batch(ids, rets):
    return {"id": jnp.asarray(ids, jnp.int32), "mc_return": jnp.asarray(rets, jnp.float32)}


def stored_ids(buf, state):
    return [int(i) for i in buf.contents(state)["id"]]


def ref_forget_prob(ret, alpha):
    """f = exp(-alpha * ret) clipped to [0, 1]; NaN -> 1 (as documented in replay)."""
    with np.errstate(all="ignore"):
        f = np.exp(-alpha * np.float64(ret))
    return 1.0 if np.isnan(f) else float(np.clip(f, 0.0, 1.0))


class SequentialRMR:
    """The paper's one-at-a-time RMR queue, in plain Python.

    ``add`` takes ``draw()``: the next uniform in [0, 1), or None when the
    examination budget is spent (then the oldest memory is forgotten: the
    documented fallback).
    """

    def __init__(self, capacity, alpha):
        self.capacity, self.alpha = capacity, alpha
        self.queue = deque()  # (id, return), oldest first
        self.n_forgotten = self.n_fallbacks = self.n_forced = 0

    def add(self, ids, rets, draw):
        forced = 0
        for item in zip(ids, rets):
            if len(self.queue) == self.capacity:
                while True:
                    old = self.queue.popleft()
                    u = draw()
                    if u is None:
                        forced += 1
                        break
                    if u < ref_forget_prob(old[1], self.alpha):
                        break
                    self.queue.append(old)
                self.n_forgotten += 1
            self.queue.append(item)
        self.n_forced += forced
        self.n_fallbacks += forced > 0

    def ids(self):
        return [i for i, _ in self.queue]


def flat_draws(draws):
    """``draw()`` over one add call's draws in examination order, then None."""
    it = iter(np.asarray(draws).ravel().tolist())
    return lambda: next(it, None)


# ---------------------------------------------------------------- FIFO


def test_fifo_ring_order_wraparound_and_capacity():
    buf = replay.make_fifo(5)
    add = jax.jit(buf.add)
    state = buf.init(EXAMPLE)
    expected = deque(maxlen=5)
    next_id = 0
    for n in [2, 2, 3, 1, 5, 4, 2, 3]:
        ids = list(range(next_id, next_id + n))
        next_id += n
        state = add(state, batch(ids, np.zeros(n)))
        expected.extend(ids)
        assert int(buf.size(state)) == len(expected) <= 5
        assert stored_ids(buf, state) == list(expected)
    assert add._cache_size() == 5  # one per distinct batch size, none per call


def test_fifo_sample_only_stored_items():
    buf = replay.make_fifo(10)
    sample = jax.jit(buf.sample, static_argnums=2)
    state = buf.init(EXAMPLE)
    empty = sample(state, jax.random.key(0), 4)
    np.testing.assert_array_equal(empty["id"], np.zeros(4))  # documented: slot 0 (zeros)
    state = buf.add(state, batch([7, 8, 9], np.zeros(3)))
    got = np.asarray(sample(state, jax.random.key(1), 300)["id"])
    assert set(got.tolist()) == {7, 8, 9}
    state = buf.add(state, batch(np.arange(100, 109), np.zeros(9)))  # wraps
    got = np.asarray(sample(state, jax.random.key(2), 500)["id"])
    assert set(got.tolist()) == set(stored_ids(buf, state))


def test_fifo_scan_and_vmap_over_three_states():
    cap, n, steps = 6, 4, 5
    buf = replay.make_fifo(cap)
    ids = np.arange(3 * steps * n, dtype=np.int32).reshape(3, steps, n)

    def run(ids_one):
        def step(state, x):
            return buf.add(state, batch(x, jnp.zeros(n))), None

        return jax.lax.scan(step, buf.init(EXAMPLE), ids_one)[0]

    states = jax.jit(jax.vmap(run))(jnp.asarray(ids))
    for b in range(3):
        one = jax.tree.map(lambda x: x[b], states)
        assert int(one.size) == cap
        assert stored_ids(buf, one) == ids[b].ravel()[-cap:].tolist()


def test_sample_positive_is_uniform_over_positive_returns_of_either_buffer():
    """Only stored memories of return > 0, each as often (chi-square); `found` False
    where the buffer holds none; RMR's state samples alike."""
    rets = np.where(np.arange(40) % 8 == 3, 1.0, 0.0)  # 5 positive of 40
    for buf in (replay.make_fifo(32), replay.make_rmr(32)):
        state = buf.init(EXAMPLE)
        sample = jax.jit(replay.sample_positive, static_argnums=(2, 3))
        _, found = sample(buf.add(state, batch(np.arange(8), np.zeros(8)), jax.random.key(0)),
                          jax.random.key(1), 16, 64)
        assert not np.any(found)
        if isinstance(buf, replay.RmrBuffer):
            state = buf.add(state, batch(np.arange(32), rets[:32]), jax.random.key(2))  # fills
            positive = {3, 11, 19, 27}
        else:  # wraps: ids 8 to 39 stored, the positive of ids 0 to 7 overwritten
            state = buf.add(buf.add(state, batch(np.arange(8), rets[:8])),
                            batch(np.arange(8, 40), rets[8:]))
            positive = {11, 19, 27, 35}
        items, found = sample(state, jax.random.key(3), 4000, 256)
        assert np.all(found)  # (1 - 1/8) ** 256 < 1e-14 per item
        counts = Counter(np.asarray(items["id"]).tolist())
        assert set(counts) == positive
        observed = np.array([counts[i] for i in sorted(positive)])
        assert ((observed - 1000.0) ** 2 / 1000.0).sum() < 16.266  # 3 df, p = 0.001


def test_fifo_rejects_batch_larger_than_capacity():
    buf = replay.make_fifo(3)
    with pytest.raises(ValueError, match="items"):
        jax.jit(buf.add)(buf.init(EXAMPLE), batch(np.arange(4), np.zeros(4)))
    with pytest.raises(ValueError, match="capacity"):
        replay.make_fifo(0)


# ---------------------------------------------------------------- RMR


@pytest.mark.parametrize(
    "capacity, n, window, passes, pool",
    [
        (20, 3, 20, 2, [0.0, 0.1, 0.5, 1.0, 2.0]),  # window = whole queue
        (16, 4, 4, 3, [0.5, 1.0, 2.0, 5.0]),  # several passes, some fallbacks
        (10, 4, 6, 1, [0.0, 0.5, 3.0]),  # batches straddle the not-full/full boundary
        (7, 7, 7, 2, [0.5, 3.0, np.inf, np.nan, -1.0, -np.inf]),  # N = capacity
    ],
)
def test_rmr_equals_sequential_given_same_draws(capacity, n, window, passes, pool):
    buf = replay.make_rmr(capacity, alpha=1.0)
    add = jax.jit(buf.add_with_draws)
    ref = SequentialRMR(capacity, 1.0)
    state = buf.init(EXAMPLE)
    rng = np.random.default_rng(capacity)
    for t in range(60):
        ids = np.arange(t * n, (t + 1) * n)
        rets = rng.choice(np.asarray(pool, np.float32), n)
        # Draws on a grid of 1/64: none lies within float error of an f value.
        draws = ((rng.integers(0, 64, (passes, window)) + 0.5) / 64).astype(np.float32)
        state = add(state, batch(ids, rets), jnp.asarray(draws))
        ref.add(ids.tolist(), rets.tolist(), flat_draws(draws))
        assert stored_ids(buf, state) == ref.ids()
        assert (int(state.n_forgotten), int(state.n_fallbacks), int(state.n_forced)) == (
            ref.n_forgotten, ref.n_fallbacks, ref.n_forced)
    assert add._cache_size() == 1


def test_rmr_invariants_with_random_keys():
    capacity, n = 50, 8
    buf = replay.make_rmr(capacity, alpha=1.0)
    add = jax.jit(buf.add)
    state = buf.init(EXAMPLE)
    rng = np.random.default_rng(0)
    pool = np.array([0.0, -1.0, 0.3, 1.0, 2.0, 4.0, np.nan, np.inf], np.float32)
    added = []
    for t in range(40):
        ids = list(range(t * n, (t + 1) * n))
        before = Counter(stored_ids(buf, state))
        state = add(state, batch(ids, rng.choice(pool, n)), jax.random.key(t))
        added += ids
        now = Counter(stored_ids(buf, state))
        forgotten = before + Counter(ids) - now
        assert sum(now.values()) == int(state.size) == min(len(added), capacity)
        assert max(now.values()) == 1  # no duplicates
        assert not (now - before - Counter(ids))  # nothing appears from nowhere
        assert sum(forgotten.values()) == max(0, sum(before.values()) + n - capacity)
        assert int(state.n_forgotten) == len(added) - int(state.size)
        assert 0 <= int(state.head) < capacity
    assert add._cache_size() == 1


def test_rmr_nonpositive_and_nan_returns_forgotten_when_examined():
    buf = replay.make_rmr(8, alpha=1.0)
    add = jax.jit(buf.add_with_draws)
    state = buf.add_with_draws(
        buf.init(EXAMPLE),
        batch(np.arange(8), [1, 0, 1, -2, 1, np.nan, 1, -np.inf]),
        jnp.zeros((1, 8)),
    )
    almost_one = jnp.full((1, 8), np.nextafter(np.float32(1), np.float32(0)))
    # Returns of 1 (f = 0.37) are kept and re-queued; 0, -2, NaN are forgotten.
    state = add(state, batch([8, 9, 10], [1, 1, 1]), almost_one)
    assert stored_ids(buf, state) == [6, 7, 0, 8, 2, 9, 4, 10]
    state = add(state, batch([11], [1]), almost_one)  # 6 kept, 7 (-inf) forgotten
    assert stored_ids(buf, state) == [0, 8, 2, 9, 4, 10, 6, 11]
    # All kept for one pass, so the fallback forgets the 3 oldest; NaN items go in.
    state = add(state, batch([12, 13, 14], [np.nan] * 3), almost_one)
    assert stored_ids(buf, state) == [9, 4, 10, 6, 11, 12, 13, 14]
    assert int(state.n_fallbacks) == 1 and int(state.n_forced) == 3
    # Returns of 1 kept, then the NaN item 12 is forgotten when examined.
    state = add(state, batch([15], [1]), almost_one)
    assert stored_ids(buf, state) == [13, 14, 9, 4, 10, 6, 11, 15]
    assert 0 <= int(state.head) < 8 and int(state.size) == 8


def test_rmr_with_zero_returns_is_fifo():
    cap, n = 12, 5
    rmr, fifo = replay.make_rmr(cap, alpha=1.0), replay.make_fifo(cap)
    s_rmr, s_fifo = rmr.init(EXAMPLE), fifo.init(EXAMPLE)
    for t in range(9):
        items = batch(np.arange(t * n, (t + 1) * n), np.zeros(n))
        s_rmr = jax.jit(rmr.add)(s_rmr, items, jax.random.key(t))
        s_fifo = fifo.add(s_fifo, items)
        assert stored_ids(rmr, s_rmr) == stored_ids(fifo, s_fifo)
    assert int(s_rmr.n_fallbacks) == 0


@pytest.mark.parametrize("t", [2, 10])  # the ring not yet full (it fills in call 6), full
def test_rmr_is_fifo_until_a_returning_memory_can_be_examined(t):
    cap, n = 50, 8
    rmr, fifo = replay.make_rmr(cap, alpha=1.0), replay.make_fifo(cap)
    s_rmr, s_fifo = rmr.init(EXAMPLE), fifo.init(EXAMPLE)
    first = replay.first_examination(cap, n)
    assert first == 6
    for call in range(t + first + 1):
        rets = np.zeros(n)
        rets[0] = 30.0 if call == t else 0.0  # f = exp(-30): kept when examined
        items = batch(np.arange(call * n, (call + 1) * n), rets)
        s_rmr = rmr.add(s_rmr, items, jax.random.key(call))
        s_fifo = fifo.add(s_fifo, items)
        as_fifo = replay.as_fifo(s_rmr)
        same = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), as_fifo, s_fifo)
        # the same state up to call t + first - 1; in call t + first the memory is kept
        assert all(jax.tree.leaves(same)) == (call < t + first), call


def test_a_fifo_ring_read_as_rmr_keeps_what_fifo_forgets():
    cap, n = 12, 5
    rmr, fifo = replay.make_rmr(cap, alpha=1.0), replay.make_fifo(cap)
    s_fifo = fifo.init(EXAMPLE)
    for t in range(4):  # ids 8 to 19 stored, the ring wrapped; 8, the oldest, returns
        ids = np.arange(t * n, (t + 1) * n)
        s_fifo = fifo.add(s_fifo, batch(ids, np.where(ids == 8, 30.0, 0.0)))
    s_rmr = replay.as_rmr(s_fifo)
    assert stored_ids(rmr, s_rmr) == stored_ids(fifo, s_fifo) == list(range(8, 20))
    assert [int(c) for c in (s_rmr.n_forgotten, s_rmr.n_fallbacks, s_rmr.n_forced)] == [0] * 3
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)),
                                            replay.as_fifo(s_rmr), s_fifo)))
    items = batch(np.arange(20, 25), np.zeros(n))
    s_rmr, s_fifo = rmr.add(s_rmr, items, jax.random.key(0)), fifo.add(s_fifo, items)
    assert 8 in stored_ids(rmr, s_rmr) and 8 not in stored_ids(fifo, s_fifo)
    assert int(s_rmr.n_forgotten) == n


def test_rmr_fallback_fires_and_is_counted():
    cap, n, passes = 32, 8, 4
    buf = replay.make_rmr(cap, alpha=1.0, window=16, max_passes=passes)
    add = jax.jit(buf.add)
    ref = SequentialRMR(cap, 1.0)
    state = buf.init(EXAMPLE)
    for t in range(10):
        ids = np.arange(t * n, (t + 1) * n)
        rets = np.where(ids % 2 == 0, 1e4, np.inf).astype(np.float32)  # f = 0
        state = add(state, batch(ids, rets), jax.random.key(t))
        budget = iter([0.5] * (passes * 16))
        ref.add(ids.tolist(), rets.tolist(), lambda: next(budget, None))
        assert stored_ids(buf, state) == ref.ids()
    full_adds = 10 - cap // n
    assert int(state.n_fallbacks) == ref.n_fallbacks == full_adds
    assert int(state.n_forced) == int(state.n_forgotten) == n * full_adds


def test_rmr_scan_and_vmap_match_single_runs():
    cap, n, steps = 30, 6, 12
    buf = replay.make_rmr(cap, alpha=1.0)
    rng = np.random.default_rng(3)
    rets = rng.choice(LEVELS, (3, steps, n))
    ids = np.arange(3 * steps * n).reshape(3, steps, n)
    keys = jax.random.split(jax.random.key(5), (3, steps))

    def run(ids_one, rets_one, keys_one):
        def step(state, x):
            i, r, k = x
            return buf.add(state, batch(i, r), k), None

        return jax.lax.scan(step, buf.init(EXAMPLE), (ids_one, rets_one, keys_one))[0]

    states = jax.jit(jax.vmap(run))(jnp.asarray(ids), jnp.asarray(rets), keys)
    add = jax.jit(buf.add)
    for b in range(3):
        single = buf.init(EXAMPLE)
        for t in range(steps):
            single = add(single, batch(ids[b, t], rets[b, t]), keys[b, t])
        vmapped = jax.tree.map(lambda x: x[b], states)
        assert stored_ids(buf, vmapped) == stored_ids(buf, single)
        assert int(vmapped.n_forgotten) == int(single.n_forgotten)
        sample = jax.jit(buf.sample, static_argnums=2)(vmapped, jax.random.key(b), 64)
        assert set(np.asarray(sample["id"]).tolist()) <= set(stored_ids(buf, vmapped))


def test_rmr_distribution_matches_sequential():
    """Survival counts by return level: vectorised RMR vs the paper's loop."""
    cap, n, steps, seeds = 200, 8, 500, 16
    buf = replay.make_rmr(cap, alpha=1.0)
    level_idx = np.stack(
        [np.random.default_rng(s).integers(0, len(LEVELS), (steps, n)) for s in range(seeds)]
    ).astype(np.int32)

    def run(lv, key):
        def step(state, x):
            idx, k = x
            return buf.add(state, {"id": idx, "mc_return": jnp.asarray(LEVELS)[idx]}, k), None

        keys = jax.random.split(key, steps)
        return jax.lax.scan(step, buf.init(EXAMPLE), (lv, keys))[0]

    keys = jax.random.split(jax.random.key(0), seeds)
    states = jax.jit(jax.vmap(run))(jnp.asarray(level_idx), keys)
    assert int(states.n_fallbacks.sum()) == 0
    # Here "id" holds the level index; the buffers are full, so count every slot.
    vec = np.bincount(np.asarray(states.storage["id"]).ravel(), minlength=len(LEVELS))

    seq = np.zeros(len(LEVELS), int)
    fifo = np.zeros(len(LEVELS), int)
    for s in range(seeds):
        ref, rng = SequentialRMR(cap, 1.0), np.random.default_rng(1000 + s)
        for t in range(steps):
            ref.add(level_idx[s, t].tolist(), LEVELS[level_idx[s, t]].tolist(), rng.random)
        seq += np.bincount(ref.ids(), minlength=len(LEVELS))
        fifo += np.bincount(level_idx[s].ravel()[-cap:], minlength=len(LEVELS))

    def chi2(a, b):
        table = np.stack([a, b]).astype(float)
        expected = table.sum(1, keepdims=True) * table.sum(0, keepdims=True) / table.sum()
        return float(((table - expected) ** 2 / expected).sum())

    assert chi2(vec, seq) < CHI2_DF4_P001, (vec, seq)
    assert chi2(fifo, seq) > 10 * CHI2_DF4_P001, (fifo, seq)  # the test can tell


def test_rmr_no_recompile_and_fixed_dtypes():
    buf = replay.make_rmr(16, alpha=1.0)
    add = jax.jit(buf.add)
    state = buf.init(EXAMPLE)
    spec = jax.tree.map(lambda x: (x.dtype, x.weak_type, x.shape), state)
    for t in range(6):
        state = add(state, batch(np.arange(5) + 5 * t, np.full(5, 0.5)), jax.random.key(t))
    assert jax.tree.map(lambda x: (x.dtype, x.weak_type, x.shape), state) == spec
    assert add._cache_size() == 1


def test_dataclass_items():
    @struct.dataclass
    class Transition:
        obs: jax.Array
        mc_return: jax.Array

    for buf in [replay.make_fifo(4), replay.make_rmr(4, alpha=1.0)]:
        state = buf.init(Transition(obs=jnp.zeros(3), mc_return=jnp.float32(0)))
        for t in range(3):
            items = Transition(obs=jnp.full((3, 3), t, jnp.float32), mc_return=jnp.zeros(3))
            state = jax.jit(buf.add)(state, items, jax.random.key(t))
        got = buf.contents(state)
        assert isinstance(got, Transition) and got.obs.shape == (4, 3)
        np.testing.assert_array_equal(got.obs[:, 0], [1, 2, 2, 2])


def test_rmr_argument_errors():
    with pytest.raises(ValueError, match="alpha"):
        replay.make_rmr(10, alpha=-1.0)
    with pytest.raises(ValueError, match="window"):
        replay.make_rmr(10, alpha=1.0, window=11)
    buf = replay.make_rmr(4, alpha=1.0)
    state = buf.init(EXAMPLE)
    with pytest.raises(ValueError, match="items"):
        buf.add(state, batch(np.arange(5), np.zeros(5)), jax.random.key(0))
    with pytest.raises(ValueError, match="draws"):
        buf.add_with_draws(state, batch([1], [0]), jnp.zeros((1, 5)))
    with pytest.raises(ValueError, match="mc_return"):
        buf.init({"id": jnp.int32(0)})
