"""hfojax.env.rng: the environment's draws are uniform and independent, as `jax.random`'s are.

Bounds are five standard deviations of each statistic under the null
hypothesis, so a test fails by chance about once in two million runs.
"""

import jax
import jax.numpy as jnp
import numpy as np

from hfojax.env import rng

N_KEYS = 1 << 16
N_DRAWS = 16
KEYS = jax.random.split(jax.random.PRNGKey(2024), N_KEYS)  # legacy keys, as a step's
_draws = jax.jit(jax.vmap(lambda k: rng.uniform(rng.words(k), N_DRAWS)))
U = np.asarray(_draws(KEYS), np.float64)  # [N_KEYS, N_DRAWS]


def _chi2_bound(cells: int) -> float:
    dof = cells - 1
    return dof + 5.0 * np.sqrt(2.0 * dof)


def _chi2(counts: np.ndarray) -> float:
    expected = counts.sum() / counts.size
    return float(np.sum((counts - expected) ** 2) / expected)


def test_draws_lie_on_the_24_bit_grid_in_0_1():
    assert U.min() >= 0.0 and U.max() < 1.0
    np.testing.assert_array_equal(U * (1 << 24), np.round(U * (1 << 24)))


def test_each_draw_index_is_uniform():
    for i in range(N_DRAWS):
        counts = np.bincount((U[:, i] * 64).astype(int), minlength=64)
        assert _chi2(counts) < _chi2_bound(64), i


def test_pairs_of_draws_are_uniform_on_the_square():
    # within a key (draw i with i + 1) and across keys split from one (key k with k + 1)
    for a, b in ((U[:, :-1], U[:, 1:]), (U[:-1], U[1:])):
        cells = (a * 16).astype(int) * 16 + (b * 16).astype(int)
        assert _chi2(np.bincount(cells.ravel(), minlength=256)) < _chi2_bound(256)


def test_no_correlation_between_draws():
    n = U.shape[0]
    corr = np.corrcoef(U.T)  # draw index against draw index, over keys
    off = corr[~np.eye(N_DRAWS, dtype=bool)]
    assert np.max(np.abs(off)) < 5.0 / np.sqrt(n)
    across = np.corrcoef(U[:-1].ravel(), U[1:].ravel())[0, 1]  # neighbouring keys
    assert abs(across) < 5.0 / np.sqrt(U.size)


def test_moments_of_the_uniform():
    assert abs(U.mean() - 0.5) < 5.0 * np.sqrt(1 / 12 / U.size)
    assert abs(U.var() - 1 / 12) < 5.0 * np.sqrt(1 / 180 / U.size)


def test_every_word_of_a_key_changes_the_draws():
    base = jnp.asarray([1, 2, 3, 4], jnp.uint32)
    ref = np.asarray(rng.bits(base, 8))
    for i in range(4):
        other = np.asarray(rng.bits(base.at[i].add(1), 8))
        assert np.all(ref != other), i


def test_typed_and_legacy_keys_draw_alike():
    key = jax.random.PRNGKey(7)
    typed = jax.random.wrap_key_data(key)
    np.testing.assert_array_equal(rng.uniform(rng.words(key), 5),
                                  rng.uniform(rng.words(typed), 5))
    rbg = jax.random.key(7, impl="rbg")  # four words: all folded in
    assert rng.words(rbg).shape == (4,)
    assert np.all(np.isfinite(np.asarray(rng.uniform(rng.words(rbg), 5))))


def test_a_draw_does_not_depend_on_how_many_are_drawn():
    words = rng.words(jax.random.PRNGKey(3))
    np.testing.assert_array_equal(rng.uniform(words, 13)[:8], rng.uniform(words, 8))
